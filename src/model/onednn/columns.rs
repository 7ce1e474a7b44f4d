//! A strided convolution on channels-last input as the convolution it equals on that input's
//! columns folded into channels by the stride `s`: `s` neighbouring columns one position,
//! channel `(x % s, c)` of position `(y, x / s)`, a `k x k/s` kernel of stride `s x 1`.
//! Channels-last, the folded input is the same memory, so no pass moves the activations or
//! their gradients: only the weights are rearranged (once per version,
//! [`super::primitives::Weight::arranged`]) and the weight gradient back, on the host. The
//! products are the same. The Nature CNN's conv2 (4x4, stride 2) and its conv1 on the frames
//! as they are (8x8, stride 4) run so: oneDNN's backward passes ran faster on the folded forms
//! (stride 1 across), the forward as fast (the AVX512-BF16 EPYC, docs/performance.md).

use std::sync::Arc;

use super::primitives::{Geometry, Moves, Shape};

/// The folded convolution's shape for `g`: the same output.
pub fn shape(g: Geometry) -> Shape {
    let s = g.stride;
    let folds = g.k.is_multiple_of(s) && g.side_in.is_multiple_of(s) && g.pad == 0;
    assert!(folds, "{g:?} does not fold by {s}");
    Shape {
        cin: s * g.cin,
        cout: g.cout,
        k: [g.k, g.k / s],
        stride: [s, 1],
        pad: 0,
        side_in: [g.side_in, g.side_in / s],
        side_out: [g.side_out, g.side_in / s - g.k / s + 1],
    }
}

/// Each weight's index in the parameters' `[o, c, ky, kx]` (`K x K` kernels) paired with its
/// index in the folded convolution's `[o, (px, c), ky, bx]` (`kx = S bx + px`), for weights of
/// `len` floats and `cout` outputs: worked out once for each size ([`Moves::of`]).
fn moves<const K: usize, const S: usize>(len: usize, cout: usize) -> Arc<Moves> {
    Moves::of(("folded columns", [K, S, len, cout]), || {
        let cin = len / (cout * K * K);
        (0..cout * cin).flat_map(move |oc| {
            let (o, c) = (oc / cin, oc % cin);
            (0..K * K).map(move |k| {
                let (ky, kx) = (k / K, k % K);
                let channel = (o * S + kx % S) * cin + c;
                (oc * K * K + k, (channel * K + ky) * (K / S) + kx / S)
            })
        })
    })
}

/// Weights `[o, c, K, K]` of a convolution of stride `S` as its folded form's
/// `[o, S c, K, K / S]`.
pub fn weights<const K: usize, const S: usize>(w: &[f32], cout: usize) -> Vec<f32> {
    moves::<K, S>(w.len(), cout).forward(w)
}

/// The folded form's weight gradient `[o, S c, K, K / S]` as the convolution's `[o, c, K, K]`.
pub fn weight_gradient<const K: usize, const S: usize>(dw: &[f32], cout: usize) -> Vec<f32> {
    moves::<K, S>(dw.len(), cout).back(dw)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A convolution of `s` written out on one sample channels-last `[h, w, cin]`, weights
    /// `[o, cin, kh, kw]`: `[h', w', o]`.
    fn conv(x: &[f32], w: &[f32], s: Shape) -> Vec<f32> {
        let [oh, ow] = s.side_out;
        let mut y = vec![0.0f64; oh * ow * s.cout];
        for (oy, ox, o) in
            (0..oh).flat_map(|a| (0..ow).flat_map(move |b| (0..s.cout).map(move |o| (a, b, o))))
        {
            let mut sum = 0.0f64;
            for (c, ky, kx) in (0..s.cin)
                .flat_map(|c| (0..s.k[0]).flat_map(move |a| (0..s.k[1]).map(move |b| (c, a, b))))
            {
                let (iy, ix) = (oy * s.stride[0] + ky, ox * s.stride[1] + kx);
                let v = x[(iy * s.side_in[1] + ix) * s.cin + c];
                sum += f64::from(v) * f64::from(w[((o * s.cin + c) * s.k[0] + ky) * s.k[1] + kx]);
            }
            y[(oy * ow + ox) * s.cout + o] = sum;
        }
        y.into_iter().map(|v| v as f32).collect()
    }

    /// The folded form of `g` (kernel `K`, stride `S`) on the same memory computes `g`.
    fn folds<const K: usize, const S: usize>(g: Geometry) {
        let folded = shape(g);
        assert_eq!(folded.side_out, [g.side_out; 2]);
        let x: Vec<f32> = (0..g.side_in * g.side_in * g.cin)
            .map(|i| ((i * 7919 % 251) as f32 - 125.0) / 125.0)
            .collect();
        let w: Vec<f32> =
            (0..g.cout * g.cin * K * K).map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0).collect();
        let (want, got) = (conv(&x, &w, g.into()), conv(&x, &weights::<K, S>(&w, g.cout), folded));
        assert_eq!(want.len(), g.cout * g.side_out * g.side_out);
        let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-5, "the same products summed in f64 in another order: {worst}");
        assert!(want.iter().any(|&v| v.abs() > 1.0));
        assert_eq!(weight_gradient::<K, S>(&weights::<K, S>(&w, g.cout), g.cout), w);
    }

    #[test]
    fn the_folded_convolutions_on_the_same_memory_are_the_nature_cnns() {
        folds::<4, 2>(Geometry::new(3, 5, 4, 2, 0, 20));
        folds::<8, 4>(Geometry::new(4, 3, 8, 4, 0, 84));
    }
}
