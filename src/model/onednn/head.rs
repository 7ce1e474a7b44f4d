//! The Q head on oneDNN, shared by the encoders: its hidden layer (features -> hidden, ReLU) an
//! inner product, its small output layer (and the dueling value stream) on the host.

use super::primitives::{GradientOut, Input, Layer, Weights, input, positive_bf16, relu_mask};
use crate::model::Precision;
use crate::model::host::{self, gemm as mm};
use crate::model::params::{HostTensor, NamedParams};

/// The head's sizes.
#[derive(Debug, Clone, Copy)]
pub(super) struct Head {
    /// Encoder features in (PyTorch's flatten order: channel, row, column).
    pub features: usize,
    pub hidden: usize,
    pub actions: usize,
    pub dueling: bool,
}

impl Head {
    /// `config`'s head on `features` encoder features.
    pub fn new(config: &crate::model::QNetworkConfig, features: usize) -> Self {
        let (hidden, actions, dueling) = (config.hidden, config.num_actions, config.dueling);
        Head { features, hidden, actions, dueling }
    }

    /// Q-values `q` (`[n, actions]`) and the hidden layer's output `h` (`[n, hidden]`, after
    /// its ReLU) of features `x`.
    pub fn forward(
        &self,
        fc: &Layer,
        p: Weights,
        x: &Input,
        h: &mut [f32],
        q: &mut [f32],
    ) -> Result<(), String> {
        let n = h.len() / self.hidden;
        // `fc` is made with its ReLU (`Output::Relu`).
        fc.forward(x, p.weight("head.fc.weight"), p.get("head.fc.bias"), h)?;
        mm(n, self.actions, self.hidden, q, h, false, p.get("head.out.weight"), false);
        host::add_bias(q, p.get("head.out.bias"));
        if self.dueling {
            let (vw, vb) = (p.get("head.value.weight"), p.get("head.value.bias"));
            host::dueling_combine(q, h, vw, vb, self.actions);
        }
        Ok(())
    }

    /// The backward of [`Head::forward`] from `loss_grad` (sample, its Q-values, their
    /// gradient out): the head's weight gradients into `grads` unless `frozen`, and the
    /// features' gradient (flatten order) into `features_grad` if given (in the type `fc`
    /// writes it in).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        fc: &Layer,
        p: Weights,
        (x, h, q): (&Input, &[f32], &[f32]),
        loss_grad: impl Fn(usize, &[f32], &mut [f32]),
        precision: Precision,
        (frozen, features_grad): (bool, Option<GradientOut>),
        grads: &mut NamedParams,
    ) -> Result<(), String> {
        let (f, hd, a) = (self.features, self.hidden, self.actions);
        let n = h.len() / hd;
        let mut da = vec![0.0f32; n * a];
        let mut dv = vec![0.0f32; n];
        for (j, (q, d)) in q.chunks_exact(a).zip(da.chunks_exact_mut(a)).enumerate() {
            loss_grad(j, q, d);
        }
        host::dueling_split(&mut da, &mut dv, a, self.dueling);
        let mut put = |path: &str, shape: Vec<usize>, data: Vec<f32>| {
            grads.insert(path.to_string(), HostTensor { shape, data });
        };
        let mut dh = vec![0.0f32; n * hd];
        mm(n, hd, a, &mut dh, &da, false, p.get("head.out.weight"), true);
        if self.dueling {
            let vw = p.get("head.value.weight");
            for (drow, &v) in dh.chunks_exact_mut(hd).zip(&dv) {
                drow.iter_mut().zip(vw).for_each(|(d, &w)| *d += v * w);
            }
        }
        relu_mask(&mut dh, h);
        let dh_in = input(&dh, precision);
        if !frozen {
            let (fc_w, fc_b) = fc.backward_weights(x, &dh_in)?;
            put("head.fc.weight", vec![f, hd], fc_w);
            put("head.fc.bias", vec![hd], fc_b);
            let mut out_w = vec![0.0f32; hd * a];
            mm(hd, a, n, &mut out_w, h, true, &da, false);
            put("head.out.weight", vec![hd, a], out_w);
            let mut out_b = vec![0.0f32; a];
            host::col_sums(&da, &mut out_b);
            put("head.out.bias", vec![a], out_b);
            if self.dueling {
                let mut vw = vec![0.0f32; hd];
                for (hrow, &v) in h.chunks_exact(hd).zip(&dv) {
                    vw.iter_mut().zip(hrow).for_each(|(g, &x)| *g += x * v);
                }
                put("head.value.weight", vec![hd, 1], vw);
                put("head.value.bias", vec![1], vec![dv.iter().sum()]);
            }
        }
        if let Some(dx) = features_grad {
            fc.backward_data(&dh_in, p.weight("head.fc.weight"), dx)?;
        }
        Ok(())
    }
}

/// Channels-last features (`[pos, c]` a sample) into PyTorch's flatten order (`[c, pos]`),
/// or (`back`) the other way; `features` a sample, `c` channels.
pub(super) fn flatten(src: &[f32], dst: &mut [f32], features: usize, c: usize, back: bool) {
    flatten_as(src, dst, (features, c), back, |v| v);
}

/// [`flatten`] with each value `as_t` of it, in the same pass: the head's input as its inner
/// product reads it (a bfloat16 copy, the last ReLU too) with no float32 copy.
pub(super) fn flatten_as<S: Copy + Sync, T: Send>(
    src: &[S],
    dst: &mut [T],
    (features, c): (usize, usize),
    back: bool,
    as_t: impl Fn(S) -> T + Sync,
) {
    let pos = features / c;
    super::primitives::shares(dst, features, |at, dst| {
        let src = &src[at..at + dst.len()];
        for (s, d) in src.chunks_exact(features).zip(dst.chunks_exact_mut(features)) {
            for q in 0..pos {
                for ch in 0..c {
                    let (last, flat) = (q * c + ch, ch * pos + q);
                    if back {
                        d[last] = as_t(s[flat]);
                    } else {
                        d[flat] = as_t(s[last]);
                    }
                }
            }
        }
    });
}

/// The features' gradient `src` (flatten order, bfloat16) back channels-last into `dst`, zeroed
/// where the encoder's last ReLU output `h` (channels-last, bfloat16) is not positive:
/// [`flatten`] back and that ReLU's backward in one pass.
pub(super) fn unflatten_masked_bf16(
    src: &[u16],
    h: &[u16],
    dst: &mut [u16],
    (features, c): (usize, usize),
) {
    let pos = features / c;
    super::primitives::shares(dst, features, |at, dst| {
        let (src, h) = (&src[at..at + dst.len()], &h[at..at + dst.len()]);
        let samples = src.chunks_exact(features).zip(h.chunks_exact(features));
        for ((s, h), d) in samples.zip(dst.chunks_exact_mut(features)) {
            for q in 0..pos {
                for ch in 0..c {
                    let last = q * c + ch;
                    d[last] = if positive_bf16(h[last]) { s[ch * pos + q] } else { 0 };
                }
            }
        }
    });
}
