//! The Q-network, split into named parts so that transfer loads, freezes and replaces by name:
//! `encoder` (a choice, [`encoder`]: the paper's Nature CNN or IMPALA's residual encoder) and
//! `head` (two linear layers).
//!
//! The code is device-agnostic (tensor ops only): the same network runs on flex (CPU, the
//! default), cuda and wgpu.

pub mod encoder;
pub mod host;
pub mod im2col;
pub mod onednn;
pub mod params;

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde::{Deserialize, Serialize};

pub use encoder::{Encoder, EncoderKind};

use crate::env::{FRAME_PIXELS, ObsShape, STACK};

/// Numeric precision of the learner's products (oneDNN only; the others compute in float32).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    /// bfloat16 inputs and weights into float32 accumulation: master weights, Adam's state,
    /// the loss and every gradient stay float32, as mixed-precision training does. On a CPU
    /// without bfloat16 instructions, float32 with a notice.
    Bf16,
}

/// Shape of the Q-network. The defaults are the paper's (and Nature DQN's) network.
#[derive(Config, Debug, PartialEq)]
pub struct QNetworkConfig {
    /// Q-values the head emits: 18 for the canonical ALE actions (masked per game), or the
    /// size of one game's minimal action set.
    #[config(default = 18)]
    pub num_actions: usize,
    /// The pixel encoder; `None` (what plans and checkpoints written before the choice
    /// existed hold) is the Nature CNN.
    pub encoder: Option<EncoderKind>,
    /// Output channels of the encoder's three layers (Nature: the convolutions 8x8 s4, 4x4 s2,
    /// 3x3 s1; IMPALA: its stages).
    #[config(default = "[32, 64, 64]")]
    pub channels: [usize; 3],
    /// Width of the head's hidden layer (curricula default it by encoder: 512, MinAtar's 128).
    #[config(default = 512)]
    pub hidden: usize,
    /// Dueling head: Q = V + A - mean(A).
    #[config(default = false)]
    pub dueling: bool,
    /// The paper's frame-difference input: frames 1..3 replaced by their differences to the
    /// previous frame, so motion is explicit.
    #[config(default = false)]
    pub frame_difference: bool,
}

/// Q-value head: features -> hidden (ReLU) -> actions; with a value stream when dueling.
#[derive(Module, Debug)]
pub struct Head {
    pub fc: Linear,
    pub out: Linear,
    pub value: Option<Linear>,
}

/// The whole Q-network.
#[derive(Module, Debug)]
pub struct QNetwork {
    pub encoder: Encoder,
    pub head: Head,
    #[module(skip)]
    frame_difference: bool,
}

impl QNetworkConfig {
    pub fn encoder_kind(&self) -> EncoderKind {
        self.encoder.unwrap_or_default()
    }

    /// The observations the network takes.
    pub fn input(&self) -> ObsShape {
        self.encoder_kind().input()
    }

    /// Features the encoder emits (3136 for the paper's).
    pub fn features(&self) -> usize {
        self.encoder_kind().features(self.channels)
    }

    /// Trainable parameters (weights and biases) of the network this config builds.
    pub fn num_params(&self) -> usize {
        let linear = |i: usize, o: usize| i * o + o;
        let value = if self.dueling { linear(self.hidden, 1) } else { 0 };
        self.encoder_kind().num_params(self.channels)
            + linear(self.features(), self.hidden)
            + linear(self.hidden, self.num_actions)
            + value
    }

    /// The shared 18-action network.
    pub fn canonical() -> Self {
        Self::new()
    }

    pub fn init(&self, device: &Device) -> QNetwork {
        let features = self.features();
        QNetwork {
            encoder: self.encoder_kind().init(self.channels, device),
            head: Head {
                fc: LinearConfig::new(features, self.hidden).init(device),
                out: LinearConfig::new(self.hidden, self.num_actions).init(device),
                value: self.dueling.then(|| LinearConfig::new(self.hidden, 1).init(device)),
            },
            frame_difference: self.frame_difference,
        }
    }
}

impl Head {
    pub fn forward(&self, features: Tensor<2>) -> Tensor<2> {
        let h = relu(self.fc.forward(features));
        let a = self.out.forward(h.clone());
        match &self.value {
            Some(v) => {
                let mean = a.clone().mean_dim(1);
                v.forward(h) + a - mean
            }
            None => a,
        }
    }
    pub fn num_actions(&self) -> usize {
        self.out.weight.dims()[1]
    }
}

impl QNetwork {
    /// Q-values for a batch of `[B, 4, 84, 84]` observations (MinAtar's encoder:
    /// `[B, 10, 10, 10]`) scaled to [0, 1].
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = if self.frame_difference { frame_difference(x) } else { x };
        self.head.forward(self.encoder.forward(x))
    }

    /// Q-values for raw u8 observations (`[B, 4, 84, 84]`, flattened).
    pub fn q_values(&self, obs: &[u8], device: &Device) -> Tensor<2> {
        let kind = self.encoder.kind();
        let patches = takes_patches(kind, device);
        let input = Input::from_u8(obs, kind.input(), self.frame_difference, patches, device);
        self.forward_input(input)
    }

    /// Q-values for an input built by [`Input`].
    pub fn forward_input(&self, input: Input) -> Tensor<2> {
        match input {
            Input::Frames(x) => self.forward(x),
            Input::Patches { patches, batch } => self.forward_patches(patches, batch),
        }
    }

    pub fn num_actions(&self) -> usize {
        self.head.num_actions()
    }
}

/// `[f0, f1, f2, f3]` -> `[f0, f1 - f0, f2 - f1, f3 - f2]`.
fn frame_difference(x: Tensor<4>) -> Tensor<4> {
    let first = x.clone().narrow(1, 0, 1);
    let prev = x.clone().narrow(1, 0, STACK - 1);
    let next = x.narrow(1, 1, STACK - 1);
    Tensor::cat(vec![first, next - prev], 1)
}

/// A batch of observations as the network takes it: on CPU (flex) conv1's patch matrix built
/// on the host (the fast path), elsewhere the frames themselves. Cloning shares the tensor.
#[derive(Clone)]
pub enum Input {
    Frames(Tensor<4>),
    Patches { patches: Tensor<2>, batch: usize },
}

/// Whether `device` is the CPU backend (flex), where the Nature encoder has its fast paths.
pub fn is_cpu_flex(device: &Device) -> bool {
    format!("{device:?}").to_ascii_lowercase().contains("flex")
}

/// Whether an encoder takes its first convolution's host-built patches on `device` (the
/// Nature CNN and MinAtar's on flex: burn-flex's `Conv2d` is several times a GEMM's time).
pub fn takes_patches(encoder: EncoderKind, device: &Device) -> bool {
    matches!(encoder, EncoderKind::Nature | EncoderKind::Minatar) && is_cpu_flex(device)
}

impl Input {
    /// From stacked u8 observations of `shape`, scaled to [0, 1] while the first
    /// convolution's patches are gathered when `patches` ([`takes_patches`]).
    pub fn from_u8(
        obs: &[u8],
        shape: ObsShape,
        frame_difference: bool,
        patches: bool,
        device: &Device,
    ) -> Self {
        if patches && !frame_difference {
            let b = obs.len() / shape.bytes();
            let scale = |p: u8| p as f32 * (1.0 / 255.0);
            return Self::patches(im2col::first_patches(obs, shape, b, scale), b, device);
        }
        let f: Vec<f32> = obs.iter().map(|&p| p as f32 * (1.0 / 255.0)).collect();
        Self::from_f32_shaped(f, shape, frame_difference, patches, device)
    }

    fn patches((patches, columns): (Vec<f32>, usize), batch: usize, device: &Device) -> Self {
        let rows = patches.len() / columns;
        let patches = Tensor::from_data(TensorData::new(patches, [rows, columns]), device);
        Input::Patches { patches, batch }
    }

    /// From stacked Atari observations already scaled to [0, 1].
    pub fn from_f32(obs: Vec<f32>, frame_difference: bool, patches: bool, device: &Device) -> Self {
        Self::from_f32_shaped(obs, ObsShape::ATARI, frame_difference, patches, device)
    }

    fn from_f32_shaped(
        mut obs: Vec<f32>,
        shape: ObsShape,
        frame_difference: bool,
        patches: bool,
        device: &Device,
    ) -> Self {
        let b = obs.len() / shape.bytes();
        if patches {
            // Frame differences need stacked frames; curricula refuse them elsewhere.
            if frame_difference && shape == ObsShape::ATARI {
                difference_in_place(&mut obs);
            }
            Self::patches(im2col::first_patches(&obs, shape, b, |p| p), b, device)
        } else {
            // frame_difference is applied by the network on this path.
            Input::Frames(Tensor::from_data(
                TensorData::new(obs, [b, shape.planes(), shape.side, shape.side]),
                device,
            ))
        }
    }
}

/// `[f0, f1, f2, f3]` -> `[f0, f1 - f0, f2 - f1, f3 - f2]` per observation, on the host.
pub(crate) fn difference_in_place(obs: &mut [f32]) {
    for o in obs.chunks_mut(STACK * FRAME_PIXELS) {
        for k in (1..STACK).rev() {
            let (prev, next) = o.split_at_mut(k * FRAME_PIXELS);
            let prev = &prev[(k - 1) * FRAME_PIXELS..];
            for (n, p) in next[..FRAME_PIXELS].iter_mut().zip(prev) {
                *n -= p;
            }
        }
    }
}

/// Additive mask: 0 for legal actions, a large negative number for illegal ones, `[B, A]`.
pub fn mask_bias(masks: &[bool], num_actions: usize, device: &Device) -> Tensor<2> {
    let b = masks.len() / num_actions;
    let data: Vec<f32> = masks.iter().map(|&m| if m { 0.0 } else { -1e9 }).collect();
    Tensor::from_data(TensorData::new(data, [b, num_actions]), device)
}

/// Greedy legal action per row of host Q-values.
pub fn greedy(q: &[f32], masks: &[bool], num_actions: usize) -> Vec<usize> {
    q.chunks(num_actions)
        .zip(masks.chunks(num_actions))
        .map(|(row, mask)| {
            let mut best = usize::MAX;
            for (i, (&v, &m)) in row.iter().zip(mask).enumerate() {
                if m && (best == usize::MAX || v > row[best]) {
                    best = i;
                }
            }
            best
        })
        .collect()
}
