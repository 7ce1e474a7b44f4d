//! Nature DQN's encoder (Mnih et al. 2015), the paper's. Besides this module it has a fast
//! path on CPU: conv1 from host-built patches ([`crate::model::im2col`]) and the host learner
//! ([`crate::model::host`]), both tested equal to this module.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use crate::env::STACK;

/// Conv 8x8 s4, conv 4x4 s2, conv 3x3 s1, each followed by ReLU.
#[derive(Module, Debug)]
pub struct NatureEncoder {
    pub conv1: Conv2d,
    pub conv2: Conv2d,
    pub conv3: Conv2d,
}

impl NatureEncoder {
    pub fn new([c1, c2, c3]: [usize; 3], device: &Device) -> Self {
        Self {
            conv1: Conv2dConfig::new([STACK, c1], [8, 8]).with_stride([4, 4]).init(device),
            conv2: Conv2dConfig::new([c1, c2], [4, 4]).with_stride([2, 2]).init(device),
            conv3: Conv2dConfig::new([c2, c3], [3, 3]).init(device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = relu(self.conv1.forward(x));
        let x = relu(self.conv2.forward(x));
        let x = relu(self.conv3.forward(x));
        x.flatten(1, 3)
    }
}
