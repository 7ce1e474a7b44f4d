//! The Nature network on oneDNN with its strided convolutions computed two ways, side by side
//! in alternating rounds ([`Forms`]): `conv1_rearranged_ms`, conv1 on the frames as they are
//! (`direct`) against rearranged space-to-depth; `strided_folded_ms`, conv2 and conv1 (where
//! the precision computes it direct) as themselves (`plain`) against on their inputs' columns
//! folded into channels, conv1 otherwise in the precision's form. Each for an update's forward
//! and backward at each batch size and for acting on 16 observations, in float32 and (where
//! the CPU has the kernels) bfloat16: the figures [`Forms::for_compute`]'s choices stand on.

use rand_pcg::Pcg64;

use super::learner::NetSitting;
use super::{BenchConfig, Figure, median_min, onednn_pass, time_ms};
use crate::model::QNetworkConfig;
use crate::model::onednn::{Compute, Conv1, Forms, Net, Weights, next_version};
use crate::model::params::NamedParams;

/// Rounds of each form, alternating: the machine's drift falls on both.
const ROUNDS: usize = 3;

/// One comparison: the figure's name, the two forms' names, and the forms in `compute`.
struct Comparison {
    figure: &'static str,
    names: (&'static str, &'static str),
    forms: fn(Compute) -> (Forms, Forms),
    /// The default's name, as the figure reports it.
    default: fn(Compute) -> String,
}

const COMPARISONS: [Comparison; 2] = [
    Comparison {
        figure: "conv1_rearranged_ms",
        names: ("direct", "rearranged"),
        forms: |c| {
            let f = Forms::for_compute(c);
            (Forms { conv1: Conv1::Direct, ..f }, Forms { conv1: Conv1::Rearranged, ..f })
        },
        default: |c| format!("{:?}", Forms::for_compute(c).conv1).to_lowercase(),
    },
    Comparison {
        figure: "strided_folded_ms",
        names: ("plain", "folded"),
        forms: |c| {
            let f = Forms::for_compute(c);
            (Forms { folded: false, ..f }, Forms { folded: true, ..f })
        },
        default: |c| if Forms::for_compute(c).folded { "folded" } else { "plain" }.into(),
    },
];

pub(super) fn figures(s: &NetSitting, rng: &mut Pcg64, report: &mut impl FnMut(&Figure)) {
    let (cfg, replay) = (s.cfg, s.replay);
    let mut computes = vec![Compute::F32];
    if s.onednn.runs_bf16_kernels() {
        computes.push(Compute::Bf16);
    }
    let mut passes = Vec::new();
    for &batch in &cfg.batches {
        if let Some(sample) = replay.sample(batch, 0.4, rng) {
            passes.push(("forward_backward", batch, sample.states));
        }
    }
    if let Some(sample) = replay.sample(16, 0.4, rng) {
        passes.push(("act", 16, sample.states));
    }
    let config = QNetworkConfig::new();
    for c in &COMPARISONS {
        for &compute in &computes {
            let (a, b) = (c.forms)(compute);
            let nets = (Net::with_forms(&config, compute, a), Net::with_forms(&config, compute, b));
            let (Ok(a), Ok(b)) = nets else { continue };
            for (pass, batch, states) in &passes {
                let (ta, (tb, tb_min)) = side_by_side(cfg, s.params, (&a, &b), pass, states);
                let fields = [
                    ("pass", pass.to_string()),
                    ("batch", batch.to_string()),
                    ("precision", if compute == Compute::F32 { "f32" } else { "bf16" }.into()),
                    (&format!("{}_median", c.names.0), format!("{ta:.2}")),
                    (&format!("{}_median", c.names.1), format!("{tb:.2}")),
                    (&format!("{}_min", c.names.1), format!("{tb_min:.2}")),
                    ("ratio", format!("{:.2}", tb / ta)),
                    ("default", (c.default)(compute)),
                ];
                report(&Figure::new(c.figure, &fields));
            }
        }
    }
}

/// `nets`' times for `pass` on `states` (`act`: a forward on weights reordered once, as
/// between two updates; else an update's forward and backward on new weights every repeat, as
/// training has them), taking turns for [`ROUNDS`] rounds: the first's median, the second's
/// median and minimum.
fn side_by_side(
    cfg: &BenchConfig,
    params: &NamedParams,
    nets: (&Net, &Net),
    pass: &str,
    states: &[u8],
) -> (f64, (f64, f64)) {
    let batch = states.len() / crate::env::OBS_BYTES;
    let time = |net: &Net| {
        if pass == "act" {
            let w = Weights { params, version: Some(next_version()) };
            return time_ms(2, cfg.iters, || drop(net.forward(w, states, batch)));
        }
        time_ms(2, cfg.iters, || {
            let w = Weights { params, version: Some(next_version()) };
            onednn_pass(net, w, states, batch)
        })
    };
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        a.extend(time(nets.0));
        b.extend(time(nets.1));
    }
    (median_min(a).0, median_min(b))
}
