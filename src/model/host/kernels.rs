//! The host learner's building blocks, shared with the oneDNN learner's host parts: GEMMs on
//! strided operands (gemm's single-threaded kernels), patch building and row gathers for the
//! convolutions, biases, column sums and the dueling head's combine and split.

use super::{B1, O1, P1};
use crate::env::{FRAME_PIXELS, FRAME_SIDE, STACK};

/// `C[m, n] = A[m, k] B[k, n]` on this thread; `a_t`: A is stored as `[k, m]`; `b_t`: B is
/// stored as `[n, k]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    m: usize,
    n: usize,
    k: usize,
    c: &mut [f32],
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
) {
    gemm_into(m, n, k, c, false, false, a, a_t, b, b_t)
}

/// [`gemm`] with C stored as `[n, m]` (column-major): gemm's wide microkernel then runs along
/// `m`, 1.3-3.5x faster for the backward pass's narrow-output products (measured).
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_t(
    m: usize,
    n: usize,
    k: usize,
    c_t: &mut [f32],
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
) {
    gemm_into(m, n, k, c_t, true, false, a, a_t, b, b_t)
}

#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_into(
    m: usize,
    n: usize,
    k: usize,
    c: &mut [f32],
    c_t: bool,
    accumulate: bool,
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
) {
    assert!(c.len() >= m * n && a.len() >= m * k && b.len() >= k * n, "gemm operands too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    let (a_rs, a_cs) = if a_t { (1, m as isize) } else { (k as isize, 1) };
    let (b_rs, b_cs) = if b_t { (1, k as isize) } else { (n as isize, 1) };
    let (c_rs, c_cs) = if c_t { (1, m as isize) } else { (n as isize, 1) };
    // SAFETY: the strides above address exactly the m*k, k*n and m*n elements checked above.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            c_cs,
            c_rs,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// The dueling head's `Q = V + A - mean(A)` on each row of `q` (holding `A`), with `V` from
/// the hidden rows `h4` through the value stream `vw`, `vb`.
pub(crate) fn dueling_combine(q: &mut [f32], h4: &[f32], vw: &[f32], vb: &[f32], a: usize) {
    for (row, hrow) in q.chunks_exact_mut(a).zip(h4.chunks_exact(vw.len())) {
        let v = vb[0] + hrow.iter().zip(vw).map(|(x, w)| x * w).sum::<f32>();
        let mean = row.iter().sum::<f32>() / a as f32;
        row.iter_mut().for_each(|x| *x += v - mean);
    }
}

/// From `dQ` rows in `da` to the heads' gradients: `dV = sum(dQ)` into `dv`, and with a dueling
/// head `dA = dQ - mean(dQ)` in place (Q = V + A - mean(A)).
pub(crate) fn dueling_split(da: &mut [f32], dv: &mut [f32], a: usize, dueling: bool) {
    for (row, v) in da.chunks_exact_mut(a).zip(dv.iter_mut()) {
        let sum: f32 = row.iter().sum();
        *v = sum;
        if dueling {
            row.iter_mut().for_each(|x| *x -= sum / a as f32);
        }
    }
}

pub(crate) fn add_bias(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        for (v, &b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

pub(crate) fn col_sums(d: &[f32], db: &mut [f32]) {
    let n = db.len();
    for row in d.chunks_exact(n) {
        for (g, &v) in db.iter_mut().zip(row) {
            *g += v;
        }
    }
}

/// conv1's patch rows for `n` observations into `out` (`[n * 400, 256]`), in the layout
/// [`crate::model::im2col::conv1_patches`] documents; `pixel` scales u8 or f32 input.
#[inline(always)]
pub(crate) fn patches<T: Copy>(obs: &[T], n: usize, pixel: &impl Fn(T) -> f32, out: &mut [f32]) {
    for b in 0..n {
        let src = &obs[b * STACK * FRAME_PIXELS..(b + 1) * STACK * FRAME_PIXELS];
        let dst = &mut out[b * O1 * O1 * P1..(b + 1) * O1 * O1 * P1];
        for (row, r) in dst.chunks_exact_mut(P1).enumerate() {
            let (block, sub) = (row / 4, row % 4);
            let oy = 2 * (block / B1) + sub / 2;
            let ox = 2 * (block % B1) + sub % 2;
            for sy in 0..2 {
                for c in 0..STACK {
                    for dy4 in 0..4 {
                        let s = c * FRAME_PIXELS + (4 * (oy + sy) + dy4) * FRAME_SIDE + 4 * ox;
                        let d = sy * 128 + c * 32 + dy4 * 8;
                        let from: &[T; 8] = src[s..s + 8].try_into().expect("8 pixels");
                        let to: &mut [f32; 8] = (&mut r[d..d + 8]).try_into().expect("8 columns");
                        for k in 0..8 {
                            to[k] = pixel(from[k]);
                        }
                    }
                }
            }
        }
    }
}

/// `[n * side^2, ch]` -> `[n * out^2, k*k*ch]` patches of a `k x k` stride-1 convolution.
pub(super) fn gather(
    x: &[f32],
    n: usize,
    side: usize,
    k: usize,
    out: usize,
    ch: usize,
    dst: &mut [f32],
) {
    let w = k * k * ch;
    for b in 0..n {
        for oy in 0..out {
            for ox in 0..out {
                let d = &mut dst[((b * out + oy) * out + ox) * w..][..w];
                // A kernel row's k pixels are adjacent in the map and in the patch.
                for ky in 0..k {
                    let s = (b * side + oy + ky) * side + ox;
                    d[ky * k * ch..][..k * ch].copy_from_slice(&x[s * ch..(s + k) * ch]);
                }
            }
        }
    }
}

/// `[cols, rows]` -> `[rows, cols]`.
pub(super) fn transpose(t: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut g = vec![0.0; rows * cols];
    for (c, col) in t.chunks_exact(rows).enumerate() {
        for (r, &v) in col.iter().enumerate() {
            g[r * cols + c] = v;
        }
    }
    g
}

pub(super) fn sum_parts<'a>(mut parts: impl Iterator<Item = &'a Vec<f32>>) -> Vec<f32> {
    let mut out = parts.next().cloned().unwrap_or_default();
    for p in parts {
        out.iter_mut().zip(p).for_each(|(o, &x)| *o += x);
    }
    out
}
