//! oneDNN, the CPU kernel library under PyTorch and TensorFlow, as the learner's convolutions:
//! it compiles its kernels at run time for the CPU it finds (AMX, AVX512-BF16, AVX-512, AVX2).
//!
//! Installed on first use from PyPI into `$UGA_HOME/onednn` (the Python lock's `onednn` group:
//! the `onednn-cpu-gomp` wheel, 39 MB, pinned by version and sha256, under the same file lock
//! and pip as ale-py) and loaded with
//! libloading through [`ffi`] (`library.rs`): `cargo build` stays pure Rust. `UGA_ONEDNN_LIB` names another
//! `libdnnl.so.3` to load instead. [`Onednn::get`] loads it once per process and says what
//! failed if it cannot; the learner then keeps the host learner (the agent's `Learner`).
//!
//! [`Net`] runs a Q-network's convolutions and the head's hidden layer (forward, backward
//! data, backward weights) on it in float32 or bfloat16 with float32 accumulation,
//! activations channels-last: the Nature CNN ([`nature`]) or IMPALA's residual encoder
//! ([`impala`]), built from the objects of `primitives/`. Where a CPU has no bfloat16 kernels,
//! bfloat16 can be emulated on float32 ones ([`emulate_bf16`]), to check its numbers there.

mod columns;
pub mod ffi;
mod head;
pub mod impala;
mod library;
pub mod nature;
mod pooling;
mod primitives;
mod space_to_depth;

pub use library::{
    ONEDNN_WHEEL, Onednn, bf16_emulated, bf16_env, emulate_bf16, install_dir, installed,
};
pub use nature::{Conv1, Forms};
pub use primitives::{
    Clock, Compute, Copies, KeptWeights, Sink, Step, Weights, clock, each, next_version,
    reference_kernels, shares,
};

pub use super::Precision;
use crate::model::host::Frozen;
use crate::model::params::NamedParams;

/// A Q-network on oneDNN: the encoders it computes, each with the head of `head.rs`.
pub enum Net {
    Nature(nature::Net),
    Impala(impala::Net),
}

/// Whether oneDNN computes `config`'s network (the Nature or IMPALA encoder on raw frames).
pub fn supports(config: &crate::model::QNetworkConfig) -> bool {
    nature::supports(config) || impala::supports(config)
}

impl Net {
    /// Builds (and tries) the primitives for `config`'s encoder at `precision`, bfloat16
    /// emulated where this process asks for it ([`emulate_bf16`]).
    pub fn new(
        config: &crate::model::QNetworkConfig,
        precision: Precision,
    ) -> Result<Self, String> {
        Self::with_compute(config, Compute::new(precision))
    }

    /// The same computing in `compute` whatever the process asks for: oneDNN's bfloat16
    /// kernels and their emulation side by side, say.
    pub fn with_compute(
        config: &crate::model::QNetworkConfig,
        compute: Compute,
    ) -> Result<Self, String> {
        Self::with_forms(config, compute, Forms::for_compute(compute))
    }

    /// The same with the Nature encoder's strided convolutions computed as `forms` says, not
    /// as `compute`'s default ([`Forms::for_compute`]); IMPALA's convolutions (3x3, stride 1)
    /// are computed as themselves.
    pub fn with_forms(
        config: &crate::model::QNetworkConfig,
        compute: Compute,
        forms: Forms,
    ) -> Result<Self, String> {
        if impala::supports(config) {
            return Ok(Net::Impala(impala::Net::new(config, compute)?));
        }
        if !nature::supports(config) {
            return Err(format!(
                "oneDNN computes the Nature and IMPALA encoders on raw frames, not the `{}` encoder{}",
                config.encoder_kind().name(),
                if config.frame_difference { " on frame differences" } else { "" }
            ));
        }
        Ok(Net::Nature(nature::Net::new(config, compute, forms)?))
    }

    pub fn precision(&self) -> Precision {
        self.compute().precision()
    }

    /// Whether its bfloat16 is emulated on float32 kernels (fixed when it was made).
    pub fn emulated(&self) -> bool {
        self.compute() == primitives::Compute::Bf16Emulated
    }

    /// Its weights as its layers read them, which the optimizer's pass can write
    /// ([`KeptWeights::step`]).
    pub fn kept(&self) -> &KeptWeights {
        match self {
            Net::Nature(n) => n.kept(),
            Net::Impala(n) => n.kept(),
        }
    }

    fn compute(&self) -> primitives::Compute {
        match self {
            Net::Nature(n) => n.compute(),
            Net::Impala(n) => n.compute(),
        }
    }

    /// Q-values `[B, A]` of `batch` stacked u8 observations `[B, 4, 84, 84]`.
    pub fn forward(&self, p: Weights, obs: &[u8], batch: usize) -> Result<Vec<f32>, String> {
        match self {
            Net::Nature(n) => n.forward(p, obs, batch),
            Net::Impala(n) => n.forward(p, obs, batch),
        }
    }

    /// The Q-values of `obs` and the gradients of every parameter that is not frozen, by
    /// path, from `loss_grad` (sample, its Q-values, their gradient out), as
    /// [`crate::model::host::Net::forward_backward`] computes them.
    pub fn forward_backward(
        &self,
        p: Weights,
        obs: &[u8],
        n: usize,
        frozen: Frozen,
        loss_grad: impl Fn(usize, &[f32], &mut [f32]),
    ) -> Result<(Vec<f32>, NamedParams), String> {
        match self {
            Net::Nature(net) => net.forward_backward(p, obs, n, frozen, loss_grad),
            Net::Impala(net) => net.forward_backward(p, obs, n, frozen, loss_grad),
        }
    }
}
