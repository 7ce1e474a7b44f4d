//! `conv1_rearranged_ms`: the Nature network on oneDNN with its conv1 computed on the frames as
//! they are (`direct`, its columns folded into channels) and rearranged space-to-depth
//! ([`Conv1`]), side by side in alternating rounds: an update's
//! forward and backward at each batch size, and acting on 16 observations, in float32 and
//! (where the CPU has the kernels) bfloat16: the figures [`Conv1::for_compute`]'s choice
//! stands on.

use rand_pcg::Pcg64;

use super::{BenchConfig, Figure, median_min, onednn_pass, time_ms};
use crate::agent::Replay;
use crate::model::QNetworkConfig;
use crate::model::onednn::{Compute, Conv1, Net, Onednn, Weights, next_version};
use crate::model::params::NamedParams;

/// Rounds of each form, alternating: the machine's drift falls on both.
const ROUNDS: usize = 3;

pub(super) fn figures(
    cfg: &BenchConfig,
    d: &Onednn,
    params: &NamedParams,
    replay: &Replay,
    rng: &mut Pcg64,
    report: &mut impl FnMut(&Figure),
) {
    let mut computes = vec![Compute::F32];
    if d.runs_bf16_kernels() {
        computes.push(Compute::Bf16);
    }
    let config = QNetworkConfig::new();
    for compute in computes {
        let nets = (
            Net::with_conv1(&config, compute, Conv1::Direct),
            Net::with_conv1(&config, compute, Conv1::Rearranged),
        );
        let (Ok(direct), Ok(rearranged)) = nets else { continue };
        let mut passes = Vec::new();
        for &batch in &cfg.batches {
            if let Some(sample) = replay.sample(batch, 0.4, rng) {
                passes.push(("forward_backward", batch, sample.states));
            }
        }
        if let Some(sample) = replay.sample(16, 0.4, rng) {
            passes.push(("act", 16, sample.states));
        }
        for (pass, batch, states) in passes {
            let time = |net: &Net| {
                if pass == "act" {
                    // Weights the same between updates: reordered once.
                    let w = Weights { params, version: Some(next_version()) };
                    return time_ms(2, cfg.iters, || drop(net.forward(w, &states, batch)));
                }
                time_ms(2, cfg.iters, || {
                    // New weights every update, as training has them.
                    let w = Weights { params, version: Some(next_version()) };
                    onednn_pass(net, w, &states, batch)
                })
            };
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for _ in 0..ROUNDS {
                a.extend(time(&direct));
                b.extend(time(&rearranged));
            }
            let ((a, _), (b, b_min)) = (median_min(a), median_min(b));
            let fields = [
                ("pass", pass.to_string()),
                ("batch", batch.to_string()),
                ("precision", if compute == Compute::F32 { "f32" } else { "bf16" }.into()),
                ("direct_median", format!("{a:.2}")),
                ("rearranged_median", format!("{b:.2}")),
                ("rearranged_min", format!("{b_min:.2}")),
                ("ratio", format!("{:.2}", b / a)),
                ("default", format!("{:?}", Conv1::for_compute(compute)).to_lowercase()),
            ];
            report(&Figure::new("conv1_rearranged_ms", &fields));
        }
    }
}
