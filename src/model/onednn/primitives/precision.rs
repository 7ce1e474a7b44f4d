//! What a layer's products run in ([`Compute`]: float32, bfloat16, or bfloat16 emulated on
//! float32 kernels) and the bfloat16 copies of what they read ([`Input`]).

use std::ffi::c_void;

use super::passes::{by_sample, nhwc_sample, shares};
use crate::model::Precision;
use crate::simd::multiversion;

/// What a layer's products run in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compute {
    F32,
    /// oneDNN's bfloat16 kernels: bfloat16 operands, float32 accumulation and outputs.
    Bf16,
    /// The same numbers on float32 kernels: every operand (input, weight, output gradient)
    /// rounded to bfloat16 first, so the products are exact and only the summation order can
    /// differ from [`Compute::Bf16`]'s. For checking bfloat16's numerics on a CPU without
    /// bfloat16 kernels ([`crate::model::onednn::library::emulate_bf16`]); float32's kernels, not bfloat16's speed.
    Bf16Emulated,
}

impl Compute {
    /// `precision` on this process's kernels: bfloat16 emulated where asked for.
    pub fn new(precision: Precision) -> Self {
        match precision {
            Precision::F32 => Compute::F32,
            Precision::Bf16 if crate::model::onednn::library::bf16_emulated() => {
                Compute::Bf16Emulated
            }
            Precision::Bf16 => Compute::Bf16,
        }
    }

    /// As notices name it.
    pub fn name(self) -> &'static str {
        match self {
            Compute::F32 => "float32",
            Compute::Bf16 => "bfloat16",
            Compute::Bf16Emulated => "bfloat16 emulated on float32",
        }
    }

    /// Whether layers whose output only a bfloat16 layer reads can write it in bfloat16
    /// ([`super::Output::ReluBf16`]): on bfloat16's kernels, not on the emulation's float32
    /// ones.
    pub fn bf16_outputs(self) -> bool {
        self == Compute::Bf16
    }

    pub fn precision(self) -> Precision {
        match self {
            Compute::F32 => Precision::F32,
            Compute::Bf16 | Compute::Bf16Emulated => Precision::Bf16,
        }
    }
}

/// bfloat16 of `x`, rounded to nearest even (branch-free so that it vectorizes; activations
/// and gradients are finite, the learner stops on a non-finite loss).
pub fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// Whether a bfloat16 (a ReLU's output) is positive: not zero, not negative (-0 included), the
/// one test every mask of a bfloat16 output makes.
#[inline(always)]
pub fn positive_bf16(v: u16) -> bool {
    v as i16 > 0
}

/// [`bf16`] of every element, on every core.
pub fn to_bf16(x: &[f32]) -> Vec<u16> {
    let mut out = vec![0u16; x.len()];
    par_bf16_into(x, &mut out);
    out
}

/// [`bf16`] of every element of `x` into `out` (of the same length), on every core.
pub fn par_bf16_into(x: &[f32], out: &mut [u16]) {
    shares(out, 1, |at, out| bf16_into(&x[at..at + out.len()], out));
}

/// [`bf16`] of `max(x, 0)` into `out`, on every core: a ReLU's output as the next layer reads
/// it in bfloat16, without a float32 copy.
pub fn relu_bf16_into(x: &[f32], out: &mut [u16]) {
    shares(out, 1, |at, out| {
        out.iter_mut().zip(&x[at..]).for_each(|(o, &v)| *o = bf16(v.max(0.0)));
    });
}

/// `y += dh` where the ReLU's bfloat16 output `h` is positive: [`super::add_masked`] from
/// [`relu_bf16_into`]'s copy (positive where the float32 output is, but for values below
/// bfloat16's smallest, which round to zero).
pub fn add_masked_bf16(y: &mut [f32], dh: &[f32], h: &[u16]) {
    shares(y, 1, |at, y| plus_masked_bf16(y, &dh[at..], &h[at..]));
}

multiversion! {
    fn plus_masked_bf16(y: &mut [f32], dh: &[f32], h: &[u16]) {
        for ((y, &d), &v) in y.iter_mut().zip(dh).zip(h) {
            *y += if positive_bf16(v) { d } else { 0.0 };
        }
    }
}

/// `dh` zeroed where the ReLU's bfloat16 output `h` is not positive (as [`add_masked_bf16`]
/// reads it), into its bfloat16 copy `out`, `dh` left as it is: the backward's next layers
/// read only the copy.
pub fn relu_mask_bf16_into(dh: &[f32], h: &[u16], out: &mut [u16]) {
    shares(out, 1, |at, out| masked_bf16(&dh[at..at + out.len()], &h[at..], out));
}

multiversion! {
    fn masked_bf16(dh: &[f32], h: &[u16], out: &mut [u16]) {
        for ((o, &d), &v) in out.iter_mut().zip(dh).zip(h) {
            *o = if positive_bf16(v) { bf16(d) } else { 0 };
        }
    }
}

/// `dh` (bfloat16) zeroed in place where the ReLU's bfloat16 output `h` is not positive (as
/// [`relu_mask_bf16_into`] reads it): the mask of a gradient oneDNN wrote in bfloat16.
pub fn relu_mask_bf16(dh: &mut [u16], h: &[u16]) {
    shares(dh, 1, |at, dh| mask_bf16(dh, &h[at..]));
}

multiversion! {
    fn mask_bf16(dh: &mut [u16], h: &[u16]) {
        for (d, &v) in dh.iter_mut().zip(h) {
            *d = if positive_bf16(v) { *d } else { 0 };
        }
    }
}

/// Stacked u8 frames as a bfloat16 network's input: [`super::frames_nhwc`]'s floats, each
/// rounded to bfloat16 ([`bf16`]), written at once.
pub fn frames_nhwc_bf16(obs: &[u8], out: &mut [u16]) {
    by_sample(obs, out, nhwc_bf16);
}

multiversion! {
    fn nhwc_bf16(o: &[u8], xs: &mut [u16]) {
        nhwc_sample(o, xs, bf16)
    }
}

/// `x` as a layer computing in `precision` reads it: itself, or its bfloat16 copy made into
/// `bf` (of `x`'s length), a buffer the caller keeps.
pub fn input_in<'a>(x: &'a [f32], precision: Precision, bf: &'a mut [u16]) -> Input<'a> {
    match precision {
        Precision::F32 => Input::F32(x),
        Precision::Bf16 => {
            par_bf16_into(x, bf);
            Input::Bf16Of(bf)
        }
    }
}

/// A float32 buffer as oneDNN reads it for `precision`: borrowed as it is, or a bfloat16 copy.
pub enum Input<'a> {
    F32(&'a [f32]),
    Bf16(Vec<u16>),
    Bf16Of(&'a [u16]),
}

impl Input<'_> {
    /// Where a layer computing in `compute` reads it: as it is, or (emulated bfloat16) widened
    /// back to float32 into `wide`.
    pub(super) fn read(&self, compute: Compute, wide: &mut Vec<f32>) -> *mut c_void {
        let floats = matches!(self, Input::F32(_));
        assert!(!(floats && compute == Compute::Bf16), "float32 input to bfloat16's kernels");
        let bits: &[u16] = match self {
            Input::Bf16(b) if compute == Compute::Bf16Emulated => b,
            Input::Bf16Of(b) if compute == Compute::Bf16Emulated => b,
            _ => return self.ptr(),
        };
        *wide = bits.iter().map(|&b| widen(b)).collect();
        wide.as_mut_ptr().cast()
    }

    /// For oneDNN's source arguments, which it only reads.
    fn ptr(&self) -> *mut c_void {
        match self {
            Input::F32(x) => x.as_ptr() as *mut c_void,
            Input::Bf16(x) => x.as_ptr() as *mut c_void,
            Input::Bf16Of(x) => x.as_ptr() as *mut c_void,
        }
    }
}

/// [`bf16`] of `x` into `out` (of the same length).
pub fn bf16_into(x: &[f32], out: &mut [u16]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = bf16(v));
}

/// The float32 value of a bfloat16 (exact).
pub(super) fn widen(b: u16) -> f32 {
    f32::from_bits(u32::from(b) << 16)
}

/// `x` rounded to bfloat16's precision in place ([`Compute::Bf16Emulated`]'s weights).
pub(super) fn round_to_bf16(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = widen(bf16(*v)));
}

pub fn input(x: &[f32], precision: Precision) -> Input<'_> {
    match precision {
        Precision::F32 => Input::F32(x),
        Precision::Bf16 => Input::Bf16(to_bf16(x)),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn bfloat16_rounds_to_nearest_even() {
        use super::bf16;
        assert_eq!(bf16(1.0), 0x3f80);
        assert_eq!(bf16(-2.5), 0xc020);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: even (1.0) wins; a hair above rounds up.
        assert_eq!(bf16(1.0 + 1.0 / 256.0), 0x3f80);
        assert_eq!(bf16(f32::from_bits(0x3f80_8001)), 0x3f81);
        assert_eq!(super::to_bf16(&[0.0, -0.0, 1.0]), vec![0, 0x8000, 0x3f80]);
    }

    #[test]
    fn a_relu_in_bfloat16_masks_its_backward_where_the_float_relu_does() {
        if crate::model::onednn::Onednn::get().is_err() {
            return; // its passes run on oneDNN's threads
        }
        let x = [-1.0, 0.0, -0.0, 2.5, 1e-30, -3e-38, 7.0];
        let mut h = [0u16; 7];
        super::relu_bf16_into(&x, &mut h);
        let widened: Vec<f32> = h.iter().map(|&b| super::widen(b)).collect();
        assert_eq!(widened[..4], [0.0, 0.0, 0.0, 2.5]);
        assert_eq!(h[6], super::bf16(7.0));
        let mut y = [10.0f32; 7];
        super::add_masked_bf16(&mut y, &[1.0; 7], &h);
        assert_eq!(y, [10.0, 10.0, 10.0, 11.0, 11.0, 10.0, 11.0]);
    }

    #[test]
    fn the_frames_are_channels_last_floats_and_their_bfloat16() {
        if crate::model::onednn::Onednn::get().is_err() {
            return; // its passes run on oneDNN's threads
        }
        let n = crate::env::OBS_BYTES;
        let obs: Vec<u8> = (0..3 * n).map(|i| (i * 7919 % 256) as u8).collect();
        let mut x = vec![0.0f32; obs.len()];
        super::super::frames_nhwc(&obs, &mut x);
        let px = crate::env::FRAME_SIDE * crate::env::FRAME_SIDE;
        for (at, &v) in x.iter().enumerate() {
            let (sample, pixel, c) = (at / n, at % n / 4, at % 4);
            assert_eq!(v, f32::from(obs[sample * n + c * px + pixel]) * (1.0 / 255.0), "at {at}");
        }
        let mut direct = vec![0u16; obs.len()];
        super::frames_nhwc_bf16(&obs, &mut direct);
        assert_eq!(direct, super::to_bf16(&x));
        assert!(direct.iter().any(|&b| b != 0) && x.iter().any(|&v| v > 0.5));
    }
}
