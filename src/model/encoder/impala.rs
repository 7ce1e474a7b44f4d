//! IMPALA's residual encoder (Espeholt et al. 2018, the "deep" network of its figure 3):
//! three stages, each conv 3x3 (same padding), max-pool 3x3 stride 2, then two residual blocks
//! `x + conv(relu(conv(relu(x))))`; ReLU before flattening. Channels 16, 32, 32 by default.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use crate::env::STACK;

fn conv3x3(cin: usize, cout: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(device)
}

#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub conv1: Conv2d,
    pub conv2: Conv2d,
}

impl ResidualBlock {
    fn new(channels: usize, device: &Device) -> Self {
        Self {
            conv1: conv3x3(channels, channels, device),
            conv2: conv3x3(channels, channels, device),
        }
    }
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let h = self.conv1.forward(relu(x.clone()));
        let h = self.conv2.forward(relu(h));
        x + h
    }
}

/// One of the three stages: the path prefix `encoder.stageN` that freezing counts.
#[derive(Module, Debug)]
pub struct ImpalaStage {
    pub conv: Conv2d,
    pub pool: MaxPool2d,
    pub res1: ResidualBlock,
    pub res2: ResidualBlock,
}

impl ImpalaStage {
    fn new(cin: usize, cout: usize, device: &Device) -> Self {
        Self {
            conv: conv3x3(cin, cout, device),
            pool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            res1: ResidualBlock::new(cout, device),
            res2: ResidualBlock::new(cout, device),
        }
    }
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = self.pool.forward(self.conv.forward(x));
        self.res2.forward(self.res1.forward(x))
    }
}

#[derive(Module, Debug)]
pub struct ImpalaEncoder {
    pub stage1: ImpalaStage,
    pub stage2: ImpalaStage,
    pub stage3: ImpalaStage,
}

impl ImpalaEncoder {
    pub fn new([c1, c2, c3]: [usize; 3], device: &Device) -> Self {
        Self {
            stage1: ImpalaStage::new(STACK, c1, device),
            stage2: ImpalaStage::new(c1, c2, device),
            stage3: ImpalaStage::new(c2, c3, device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = self.stage3.forward(self.stage2.forward(self.stage1.forward(x)));
        relu(x).flatten(1, 3)
    }
}
