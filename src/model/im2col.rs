//! The network's convolutions as one matrix product each, channels-last.
//!
//! burn-flex's `Conv2d` is several times slower than a GEMM of the same work on this network
//! (docs/performance.md). Here conv1's patches are gathered on the host while the batch is
//! assembled (its input needs no gradient), and conv2's and conv3's by one row `select` each,
//! whose backward is one scatter-add. Weights keep PyTorch's `[out, in, kh, kw]` layout, so
//! checkpoints, transfer and export see the same parameters on either path; the outputs match
//! `Conv2d` to float rounding (tested).

use burn::prelude::*;
use burn::tensor::activation::relu;
use rayon::prelude::*;

use super::{Encoder, QNetwork};
use crate::env::{FRAME_PIXELS, FRAME_SIDE, STACK};

const K1: usize = 8;
const S1: usize = 4;
/// conv1's output side: (84 - 8) / 4 + 1.
const O1: usize = 20;
/// conv2's output side: (20 - 4) / 2 + 1.
const O2: usize = 9;
/// conv3's output side: 9 - 3 + 1.
const O3: usize = 7;

/// conv1's patch matrix `[B * 400, 4 * 8 * 8]`, rows `(b, y, x)`, columns `(c, ky, kx)`,
/// built from stacked observations by `pixel(i)` (u8 or f32 input).
pub fn conv1_patches<T: Copy + Sync>(obs: &[T], batch: usize, pixel: impl Fn(T) -> f32 + Sync) -> Vec<f32> {
    let row = STACK * K1 * K1;
    let mut out = vec![0.0f32; batch * O1 * O1 * row];
    out.par_chunks_mut(O1 * O1 * row).enumerate().for_each(|(b, dst)| {
        let src = &obs[b * STACK * FRAME_PIXELS..(b + 1) * STACK * FRAME_PIXELS];
        for oy in 0..O1 {
            for ox in 0..O1 {
                let r = &mut dst[(oy * O1 + ox) * row..(oy * O1 + ox + 1) * row];
                for c in 0..STACK {
                    for ky in 0..K1 {
                        let s = c * FRAME_PIXELS + (S1 * oy + ky) * FRAME_SIDE + S1 * ox;
                        let d = (c * K1 + ky) * K1;
                        for kx in 0..K1 {
                            r[d + kx] = pixel(src[s + kx]);
                        }
                    }
                }
            }
        }
    });
    out
}

/// Row indices that gather a `k x k`, stride `s` convolution's patches from a channels-last
/// map `[B * side * side, C]`: output rows `(b, oy, ox)`, each `k * k` input rows `(ky, kx)`.
fn patch_rows(batch: usize, side: usize, k: usize, s: usize, out_side: usize, device: &Device) -> Tensor<1, Int> {
    let mut idx = Vec::with_capacity(batch * out_side * out_side * k * k);
    for b in 0..batch {
        for oy in 0..out_side {
            for ox in 0..out_side {
                for ky in 0..k {
                    for kx in 0..k {
                        idx.push((b * side * side + (s * oy + ky) * side + s * ox + kx) as i64);
                    }
                }
            }
        }
    }
    let n = idx.len();
    Tensor::from_data(TensorData::new(idx, [n]), device)
}

/// `[out, in, kh, kw]` -> `[kh * kw * in, out]`, matching patch columns `(ky, kx, c)`.
fn gemm_weight_hwc(w: Tensor<4>) -> Tensor<2> {
    let [o, i, kh, kw] = w.dims();
    w.permute([0, 2, 3, 1]).reshape([o, kh * kw * i]).transpose()
}

fn bias_row(conv: &burn::nn::conv::Conv2d) -> Tensor<2> {
    let b = conv.bias.as_ref().expect("convolutions have biases").val();
    let n = b.dims()[0];
    b.reshape([1, n])
}

impl Encoder {
    /// The encoder on conv1's patch matrix (see [`conv1_patches`]); `[B, features]` in
    /// PyTorch's flatten order `(c, y, x)`, as [`Encoder::forward`].
    pub fn forward_patches(&self, patches: Tensor<2>, batch: usize) -> Tensor<2> {
        let device = patches.device();
        let w1 = self.conv1.weight.val();
        let [c1, _, _, _] = w1.dims();
        let w1 = w1.reshape([c1, STACK * K1 * K1]).transpose();
        let h1 = relu(patches.matmul(w1) + bias_row(&self.conv1)); // [B*400, c1]

        let w2 = self.conv2.weight.val();
        let [c2, _, k2, _] = w2.dims();
        let cols2 = h1.select(0, patch_rows(batch, O1, k2, 2, O2, &device)).reshape([batch * O2 * O2, k2 * k2 * c1]);
        let h2 = relu(cols2.matmul(gemm_weight_hwc(w2)) + bias_row(&self.conv2)); // [B*81, c2]

        let w3 = self.conv3.weight.val();
        let [c3, _, k3, _] = w3.dims();
        let cols3 = h2.select(0, patch_rows(batch, O2, k3, 1, O3, &device)).reshape([batch * O3 * O3, k3 * k3 * c2]);
        let h3 = relu(cols3.matmul(gemm_weight_hwc(w3)) + bias_row(&self.conv3)); // [B*49, c3]

        h3.reshape([batch, O3 * O3, c3]).swap_dims(1, 2).reshape([batch, c3 * O3 * O3])
    }
}

impl QNetwork {
    /// Q-values from conv1's patch matrix.
    pub fn forward_patches(&self, patches: Tensor<2>, batch: usize) -> Tensor<2> {
        self.head.forward(self.encoder.forward_patches(patches, batch))
    }
}
