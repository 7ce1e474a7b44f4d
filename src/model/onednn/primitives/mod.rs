//! The oneDNN objects both encoders are built from: owned descriptors and primitives
//! ([`objects`]), buffers ([`buffers`]), float32 or bfloat16 operands ([`precision`]), the
//! host's passes between oneDNN's calls ([`passes`]), [`Layer`], one convolution or inner
//! product ([`layer`]), and the weights as the layers read them ([`kept`]).

mod buffers;
mod kept;
mod layer;
mod objects;
mod passes;
mod precision;

pub use buffers::{Buf, Spare, per_batch};
pub use kept::{Copies, KeptWeights, Sink, Step};
pub use layer::{
    Arrange, Geometry, GradientOut, InputGradient, Layer, Moves, Output, Shape, Weight, Weights,
    next_version,
};
pub use objects::{
    Clock, Md, Pd, Prim, api, clock, dnnl, exec, md, prim, query, reference_kernels, size_of,
};
pub use passes::{add_masked, by_sample, each, frames_nhwc, relu_into, relu_mask, row_as, shares};
pub use precision::{
    Compute, Input, add_masked_bf16, bf16, frames_nhwc_bf16, input, input_in, par_bf16_into,
    positive_bf16, relu_bf16_into, relu_mask_bf16, relu_mask_bf16_into,
};
