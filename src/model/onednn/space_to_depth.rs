//! The Nature CNN's first convolution (8x8, stride 4, on 84x84 frames of 4 channels) as the
//! 2x2 stride-1 convolution it equals on the frames rearranged space-to-depth: each 4x4 block
//! of pixels one position of 64 channels (21x21x64). The products are the same. On 4 input
//! channels oneDNN's bfloat16 weight gradient ran no faster than its float32 one; on 64 it
//! took 0.72x the time at batch 128 (the AVX512-BF16 EPYC, docs/performance.md). The frames
//! go straight into the rearranged layout as they become floats (0.23-0.25 ms for 128
//! observations in bfloat16 there, against 0.17 into plain channels-last); the weights are
//! rearranged when a layer reorders them (once per version, [`super::primitives::Weights`])
//! and the weight gradient back, 8,192 floats each, on the host.

use std::sync::Arc;

use super::primitives::{Geometry, Moves, bf16, by_sample, row_as};
use crate::env::{FRAME_SIDE, STACK};
use crate::simd::multiversion;

/// conv1's kernel side and stride.
pub const KERNEL: usize = 8;
pub const STRIDE: usize = 4;

/// The rearranged convolution's geometry for conv1's `g` (kernel [`KERNEL`], stride
/// [`STRIDE`], no padding, on [`FRAME_SIDE`] frames): the same output.
pub fn geometry(g: Geometry) -> Geometry {
    assert!(g.k == KERNEL && g.stride == STRIDE && g.pad == 0 && g.side_in == FRAME_SIDE);
    let s =
        Geometry::new(g.cin * STRIDE * STRIDE, g.cout, KERNEL / STRIDE, 1, 0, g.side_in / STRIDE);
    debug_assert_eq!(s.side_out, g.side_out);
    s
}

/// Stacked u8 frames `[n, 4, 84, 84]` as the rearranged convolution's input, each pixel's
/// float in [0, 1]: `[n, 21, 21, 64]` channels-last, channel `(c, dy, dx)` of position `(y, x)`
/// the pixel `(4 y + dy, 4 x + dx)` of frame `c`.
pub fn frames(obs: &[u8], out: &mut [f32]) {
    by_sample(obs, out, sample_f32);
}

/// [`frames`] as bfloat16, in the same pass.
pub fn frames_bf16(obs: &[u8], out: &mut [u16]) {
    by_sample(obs, out, sample_bf16);
}

/// One observation `o` into `xs`, a row of a frame at a time: the row's pixels to floats,
/// then its blocks of 4 to their positions' channels.
#[inline(always)]
fn sample<T: Copy + Default>(o: &[u8], xs: &mut [T], as_t: impl Fn(f32) -> T) {
    let (px, side) = (FRAME_SIDE * FRAME_SIDE, FRAME_SIDE / STRIDE);
    let block = STACK * STRIDE * STRIDE;
    let mut row = [T::default(); FRAME_SIDE];
    for (y, band) in xs.chunks_exact_mut(side * block).enumerate() {
        let (band, _) = band.as_chunks_mut::<STRIDE>();
        for c in 0..STACK {
            for dy in 0..STRIDE {
                row_as(
                    &o[c * px + (y * STRIDE + dy) * FRAME_SIDE..][..FRAME_SIDE],
                    &mut row,
                    &as_t,
                );
                // Channels (c, dy, 0..4) of each position: every 16th group of 4 in the band.
                let channel = c * STRIDE + dy;
                let (pixels, _) = row.as_chunks::<STRIDE>();
                for (to, from) in band[channel..].iter_mut().step_by(block / STRIDE).zip(pixels) {
                    *to = *from;
                }
            }
        }
    }
}

multiversion! {
    fn sample_f32(o: &[u8], xs: &mut [f32]) {
        sample(o, xs, |v| v)
    }
}

multiversion! {
    fn sample_bf16(o: &[u8], xs: &mut [u16]) {
        sample(o, xs, bf16)
    }
}

/// Each conv1 weight's index in the parameters' `[o, c, ky, kx]` paired with its index in the
/// rearranged convolution's `[o, (c, dy, dx), by, bx]` (`ky = 4 by + dy`, `kx = 4 bx + dx`),
/// for weights of `len` floats: worked out once for each size ([`Moves::of`]).
fn moves(len: usize) -> Arc<Moves> {
    Moves::of(("space-to-depth", [len, 0, 0, 0]), || {
        let (k, s, k2) = (KERNEL, STRIDE, KERNEL / STRIDE);
        (0..len).map(move |at| {
            let (o_c, ky, kx) = (at / (k * k), at / k % k, at % k);
            let channel = (o_c * s + ky % s) * s + kx % s;
            (at, (channel * k2 + ky / s) * k2 + kx / s)
        })
    })
}

/// conv1's weights `[o, 4, 8, 8]` as the rearranged convolution's `[o, 64, 2, 2]` (for any
/// `_cout`: the rearrangement is within each output's weights).
pub fn weights(w: &[f32], _cout: usize) -> Vec<f32> {
    moves(w.len()).forward(w)
}

/// The rearranged convolution's weight gradient `[o, 64, 2, 2]` as conv1's `[o, 4, 8, 8]`
/// (for any `_cout`, as [`weights`]).
pub fn weight_gradient(dw: &[f32], _cout: usize) -> Vec<f32> {
    moves(dw.len()).back(dw)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// conv1 written out as its definition: `[o, 20, 20]` of one sample's frames `[4, 84, 84]`.
    fn conv1(frames: &[f32], w: &[f32], cout: usize) -> Vec<f32> {
        let (side, out_side) = (FRAME_SIDE, (FRAME_SIDE - KERNEL) / STRIDE + 1);
        let mut y = vec![0.0f64; cout * out_side * out_side];
        for o in 0..cout {
            for (oy, ox) in (0..out_side).flat_map(|a| (0..out_side).map(move |b| (a, b))) {
                let mut sum = 0.0f64;
                for (c, ky, kx) in (0..STACK).flat_map(|c| {
                    (0..KERNEL).flat_map(move |a| (0..KERNEL).map(move |b| (c, a, b)))
                }) {
                    let x = frames[(c * side + oy * STRIDE + ky) * side + ox * STRIDE + kx];
                    sum +=
                        f64::from(x) * f64::from(w[((o * STACK + c) * KERNEL + ky) * KERNEL + kx]);
                }
                y[(o * out_side + oy) * out_side + ox] = sum;
            }
        }
        y.into_iter().map(|v| v as f32).collect()
    }

    /// The rearranged 2x2 convolution on the rearranged frames `[21, 21, 64]`, written out.
    fn rearranged(x: &[f32], w: &[f32], cout: usize) -> Vec<f32> {
        let g = geometry(Geometry::new(STACK, cout, KERNEL, STRIDE, 0, FRAME_SIDE));
        let mut y = vec![0.0f64; cout * g.side_out * g.side_out];
        for o in 0..cout {
            for (oy, ox) in (0..g.side_out).flat_map(|a| (0..g.side_out).map(move |b| (a, b))) {
                let mut sum = 0.0f64;
                for (ch, by, bx) in (0..g.cin)
                    .flat_map(|c| (0..g.k).flat_map(move |a| (0..g.k).map(move |b| (c, a, b))))
                {
                    let v = x[((oy + by) * g.side_in + ox + bx) * g.cin + ch];
                    sum += f64::from(v) * f64::from(w[((o * g.cin + ch) * g.k + by) * g.k + bx]);
                }
                y[(o * g.side_out + oy) * g.side_out + ox] = sum;
            }
        }
        y.into_iter().map(|v| v as f32).collect()
    }

    #[test]
    fn the_rearranged_convolution_is_conv1() {
        if crate::model::onednn::Onednn::get().is_err() {
            return; // the frames' pass runs on oneDNN's threads
        }
        let cout = 3;
        let obs: Vec<u8> = (0..crate::env::OBS_BYTES).map(|i| (i * 7919 % 251) as u8).collect();
        let w: Vec<f32> = (0..cout * STACK * KERNEL * KERNEL)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
            .collect();
        let pixels: Vec<f32> = obs.iter().map(|&v| f32::from(v) * (1.0 / 255.0)).collect();
        let mut x = vec![0.0f32; obs.len()];
        frames(&obs, &mut x);
        let mut x_bf16 = vec![0u16; obs.len()];
        frames_bf16(&obs, &mut x_bf16);
        assert!(x_bf16.iter().zip(&x).all(|(&b, &v)| b == bf16(v)), "bfloat16: the floats rounded");
        let (want, got) = (conv1(&pixels, &w, cout), rearranged(&x, &weights(&w, cout), cout));
        assert_eq!(want.len(), cout * 20 * 20);
        let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-5, "the same products summed in f64 in another order: {worst}");
        assert!(want.iter().any(|&v| v.abs() > 1.0));
        assert_eq!(weight_gradient(&weights(&w, cout), cout), w);
    }
}
