//! The host's passes between oneDNN's calls (the frames' layout, ReLUs and their masks,
//! the residual backward's sums), run on oneDNN's own OpenMP threads ([`shares`]).

use std::ffi::c_void;

use super::objects::dnnl;
use crate::env::{FRAME_SIDE, STACK};
use crate::model::onednn::ffi;
use crate::simd::multiversion;

/// Elements below which a pass between oneDNN's calls stays on the calling thread.
const SHARE_MIN: usize = 1 << 15;

/// One parallel region's work: `f` on a thread's share of `len` elements at `ptr`.
struct Region<'a, T, F> {
    ptr: *mut T,
    len: usize,
    unit: usize,
    f: &'a F,
    gomp: ffi::Gomp,
}

/// Each OpenMP thread's share of a [`Region`]: whole `unit`s, the last thread's to the end.
unsafe extern "C" fn share<T, F: Fn(usize, &mut [T]) + Sync>(data: *mut c_void) {
    // SAFETY: `data` is the `Region` that `shares` keeps alive until the team has joined; the
    // threads' ranges are disjoint and inside its slice.
    unsafe {
        let r = &*(data as *const Region<T, F>);
        let (t, nt) = ((r.gomp.thread_num)() as usize, (r.gomp.num_threads)().max(1) as usize);
        let units = r.len / r.unit;
        let from = units * t / nt * r.unit;
        let to = if t + 1 == nt { r.len } else { units * (t + 1) / nt * r.unit };
        if from < to {
            (r.f)(from, std::slice::from_raw_parts_mut(r.ptr.add(from), to - from));
        }
    }
}

/// `f(offset, part)` over disjoint parts of `x` (cut at multiples of `unit` elements) on
/// oneDNN's own OpenMP threads, a part each: the host's passes between oneDNN's calls (ReLUs,
/// layouts, bfloat16 copies) then use every core as the kernels do. On Rayon's threads they
/// got slower instead (OpenMP's workers spin for a while after each call, on the same cores).
/// Small passes, and a oneDNN on another threading runtime, run on the calling thread. `f`
/// must not panic (a panic cannot unwind out of an OpenMP thread: the process aborts).
pub fn shares<T: Send, F: Fn(usize, &mut [T]) + Sync>(x: &mut [T], unit: usize, f: F) {
    team(x, unit, SHARE_MIN, f)
}

/// `f` on every item of `items` on oneDNN's OpenMP threads, a run of consecutive items each,
/// however few they are (tasks of similar size: the optimizer's blocks); on the calling
/// thread under another threading runtime. `f` must not panic.
pub fn each<T: Send>(items: &mut [T], f: impl Fn(&mut T) + Sync) {
    team(items, 1, 2, |_, part| part.iter_mut().for_each(&f))
}

/// [`shares`] from `min` elements up.
fn team<T: Send, F: Fn(usize, &mut [T]) + Sync>(x: &mut [T], unit: usize, min: usize, f: F) {
    let d = dnnl();
    match d.api.gomp {
        Some(gomp) if x.len() >= min && x.len() >= 2 * unit => {
            let region = Region { ptr: x.as_mut_ptr(), len: x.len(), unit, f: &f, gomp };
            let data = &region as *const Region<T, F> as *mut c_void;
            // SAFETY: `share` reads `region` (alive until this returns, when the team has
            // joined) and hands each thread a disjoint part of `x`, borrowed mutably here.
            unsafe { (gomp.parallel)(share::<T, F>, data, 0, 0) };
        }
        _ => f(0, x),
    }
}

/// Stacked u8 frames `[n, 4, 84, 84]` as float `[n, 84, 84, 4]` (channels-last) in [0, 1].
pub fn frames_nhwc(obs: &[u8], x: &mut [f32]) {
    by_sample(obs, x, nhwc_f32);
}

multiversion! {
    fn nhwc_f32(o: &[u8], xs: &mut [f32]) {
        nhwc_sample(o, xs, |v| v)
    }
}

/// `sample(observation, its part of out)` on each of the stacked u8 frames `obs`, on every
/// core: how the frames become a network's input.
pub fn by_sample<T: Send>(obs: &[u8], out: &mut [T], sample: fn(&[u8], &mut [T])) {
    let size = FRAME_SIDE * FRAME_SIDE * STACK;
    shares(out, size, |at, out| {
        let obs = &obs[at..at + out.len()];
        out.chunks_exact_mut(size).zip(obs.chunks_exact(size)).for_each(|(x, o)| sample(o, x));
    });
}

/// One row of a frame's pixels `src` as floats in [0, 1], each `as_t` of it, into `row`: a
/// loop the compiler vectorizes (the frames' passes convert a row, then place it).
#[inline(always)]
pub fn row_as<T>(src: &[u8], row: &mut [T], as_t: impl Fn(f32) -> T) {
    for (r, &p) in row.iter_mut().zip(src) {
        *r = as_t(f32::from(p) * (1.0 / 255.0));
    }
}

/// One observation `o` (`[4, 84, 84]`) as channels-last `xs` (`[84, 84, 4]`), each float
/// `as_t` of it: a row of the four frames at a time, converted, then interleaved.
#[inline(always)]
pub(super) fn nhwc_sample<T: Copy + Default>(o: &[u8], xs: &mut [T], as_t: impl Fn(f32) -> T) {
    let px = FRAME_SIDE * FRAME_SIDE;
    let mut rows = [[T::default(); FRAME_SIDE]; STACK];
    for (y, out) in xs.chunks_exact_mut(FRAME_SIDE * STACK).enumerate() {
        for (c, row) in rows.iter_mut().enumerate() {
            row_as(&o[c * px + y * FRAME_SIDE..][..FRAME_SIDE], row, &as_t);
        }
        for (i, pixel) in out.chunks_exact_mut(STACK).enumerate() {
            for (c, v) in pixel.iter_mut().enumerate() {
                *v = rows[c][i];
            }
        }
    }
}

/// `y += dh` where the ReLU's output `h` is positive: a residual block's input gradient, the
/// skip's `y` and the gradient `dh` through the ReLU, in one pass.
pub fn add_masked(y: &mut [f32], dh: &[f32], h: &[f32]) {
    shares(y, 1, |at, y| plus_masked(y, &dh[at..], &h[at..]));
}

multiversion! {
    fn plus_masked(y: &mut [f32], dh: &[f32], h: &[f32]) {
        for ((y, &d), &v) in y.iter_mut().zip(dh).zip(h) {
            *y += if v > 0.0 { d } else { 0.0 };
        }
    }
}

/// `out = max(x, 0)`.
pub fn relu_into(x: &[f32], out: &mut [f32]) {
    shares(out, 1, |at, out| {
        out.iter_mut().zip(&x[at..]).for_each(|(o, &v)| *o = v.max(0.0));
    });
}

/// `dh` zeroed where the ReLU's output `h` is: the ReLU's backward.
pub fn relu_mask(dh: &mut [f32], h: &[f32]) {
    shares(dh, 1, |at, dh| {
        dh.iter_mut().zip(&h[at..]).for_each(|(d, &v)| {
            if v <= 0.0 {
                *d = 0.0
            }
        })
    });
}
