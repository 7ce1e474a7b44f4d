//! What rehearsal, elastic weight consolidation and the IMPALA encoder add to an update,
//! each beside the host learner's update at the same batch size.

use rand::SeedableRng;

use super::{
    BenchConfig, Figure, learner_name, median_min, onednn_shares, time_ms, time_updates,
    time_updates_in_onednn,
};
use crate::agent::{Agent, Batch, DqnConfig, GameHead, LearnerKind, Preset, Replay};
use crate::model::QNetworkConfig;

/// IMPALA's residual encoder on the learner `auto` gives it (oneDNN where it loads, else
/// Burn's autodiff: the host learner runs the Nature CNN only), on autodiff too if asked, and
/// on oneDNN in bfloat16 where the Nature CNN's bfloat16 update was timed (the CPU runs
/// bfloat16 kernels, `learners`): its update beside the Nature
/// CNN's on the host learner at each batch size (and, in bfloat16, beside the Nature CNN's
/// bfloat16 update), and its acting step on 16 observations. About 6x the Nature CNN's
/// arithmetic per sample.
pub(super) fn encoder_figures(
    cfg: &BenchConfig,
    replay: &Replay,
    head: &GameHead,
    update_times: &[Vec<f64>],
    agents: &[(usize, LearnerKind, Agent)],
    report: &mut impl FnMut(&Figure),
) {
    let device = agents[0].2.device().clone();
    let net = QNetworkConfig::new()
        .with_encoder(Some(crate::model::EncoderKind::Impala))
        .with_channels(crate::model::EncoderKind::Impala.default_channels());
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let iters = cfg.iters.clamp(1, 5);
    // The default learner (None: what `auto` gives it) and autodiff if asked.
    let mut learners = vec![None];
    if cfg.autodiff {
        learners.push(Some(LearnerKind::Autodiff));
    }
    let bf16 = LearnerKind::Onednn(crate::model::Precision::Bf16);
    if agents.iter().any(|(_, l, _)| *l == bf16) {
        learners.push(Some(bf16));
    }
    for &batch in &cfg.batches {
        for learner in &learners {
            let dqn = DqnConfig { batch_size: batch, ..DqnConfig::preset(Preset::Paper) };
            let mut agent = match learner {
                Some(l) => Agent::with_learner(net.clone(), dqn, &device, 0, *l),
                None => Agent::new(net.clone(), dqn, &device, 0),
            };
            let (times, in_onednn) =
                time_updates_in_onednn(&mut agent, replay, head, batch, (1, iters), &mut rng);
            let (med, min) = median_min(times.clone());
            let mut fields = vec![
                ("batch", batch.to_string()),
                ("learner", learner_name(agent.learner()).into()),
                ("median", format!("{med:.1}")),
                ("min", format!("{min:.1}")),
            ];
            // Against the Nature CNN's update on the host learner, and in bfloat16 against
            // its bfloat16 update too.
            let mut against = vec![(LearnerKind::Host, "nature_host_median", "ratio")];
            if agent.learner() == bf16 {
                against.push((bf16, "nature_bf16_median", "ratio_bf16"));
            }
            for (kind, median_key, ratio_key) in against {
                let Some(k) = agents.iter().position(|(b, l, _)| *b == batch && *l == kind) else {
                    continue;
                };
                let (nature_med, _) = median_min(update_times[k].clone());
                fields.push((median_key, format!("{nature_med:.1}")));
                fields.push((ratio_key, format!("{:.2}", med / nature_med)));
            }
            if matches!(agent.learner(), LearnerKind::Onednn(_)) {
                fields.extend(onednn_shares(&times, &in_onednn));
            }
            report(&Figure::new("impala_update_ms", &fields));
            if batch == cfg.batches[0] {
                let obs = replay.sample(16, 0.4, &mut rng).expect("replay holds enough").states;
                let times = time_ms(1, iters, || {
                    agent.act(&obs, head, 0.0);
                });
                let (med, min) = median_min(times);
                report(&Figure::new(
                    "impala_act16_ms",
                    &[
                        ("learner", learner_name(agent.learner()).into()),
                        ("median", format!("{med:.2}")),
                        ("min", format!("{min:.2}")),
                    ],
                ));
            }
        }
    }
}

/// What rehearsal adds to an update: a batch drawn from the stage's memory against one drawn
/// three quarters from it and a quarter from two kept memories of earlier games, next to the
/// host learner's update at that batch size.
pub(super) fn rehearsal_figures(
    cfg: &BenchConfig,
    replay: &Replay,
    update_times: &[Vec<f64>],
    agents: &[(usize, LearnerKind, Agent)],
    report: &mut impl FnMut(&Figure),
) {
    // The stage's memory (a copy) and two kept memories of earlier games.
    let memories: Vec<Replay> = (0..=2u16)
        .map(|g| {
            let mut k = replay.keep_newest(if g == 0 { 20_000 } else { 10_000 });
            k.set_game(g);
            k
        })
        .collect();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    // Refilling one kept batch, as the trainer does (the host learner's threads).
    let mut kept = crate::agent::Batch::default();
    let mut time = |memories: &[Replay], sizes: &[usize]| {
        let times = time_ms(0, cfg.iters.max(5), || {
            let into = (&mut kept, crate::agent::optim::Threads::Rayon);
            let spans = crate::train::sample_mixed(memories, sizes, 0.4, &mut rng, into);
            std::hint::black_box(spans.expect("the memories hold enough"));
        });
        median_min(times).0
    };
    for &batch in &cfg.batches {
        let rehearsed = (batch as f32 * 0.25).round() as usize;
        let plain = time(&memories[..1], &[batch]);
        let mixed = time(&memories, &[batch - rehearsed, rehearsed / 2, rehearsed - rehearsed / 2]);
        let update = agents
            .iter()
            .zip(update_times)
            .find(|((b, l, _), _)| *b == batch && *l == LearnerKind::Host)
            .map(|(_, t)| median_min(t.clone()).0);
        let mut fields = vec![
            ("batch", batch.to_string()),
            ("rehearsed", rehearsed.to_string()),
            ("plain_ms", format!("{plain:.2}")),
            ("mixed_ms", format!("{mixed:.2}")),
        ];
        if let Some(u) = update {
            fields.push(("update_ms", format!("{u:.1}")));
            fields.push(("extra_of_update", format!("{:.3}", (mixed - plain) / u)));
        }
        report(&Figure::new("rehearsal_batch_ms", &fields));
    }
}

/// What elastic weight consolidation adds to an update on the host learner: the same update
/// with every parameter anchored, against none.
pub(super) fn ewc_figures(
    cfg: &BenchConfig,
    replay: &Replay,
    head: &GameHead,
    report: &mut impl FnMut(&Figure),
) {
    let Ok(device) = crate::agent::device("flex") else { return };
    let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
    let ewc =
        crate::agent::ewc::EwcConfig { lambda: 1e6, fisher_batches: 4, online: false, decay: 1.0 };
    for &batch in &cfg.batches {
        let dqn = DqnConfig { batch_size: batch, ..DqnConfig::preset(Preset::Paper) };
        let mut plain =
            Agent::with_learner(QNetworkConfig::new(), dqn.clone(), &device, 0, LearnerKind::Host);
        let dqn = DqnConfig { ewc: Some(ewc.clone()), ..dqn };
        let mut anchored =
            Agent::with_learner(QNetworkConfig::new(), dqn, &device, 0, LearnerKind::Host);
        let batches: Vec<Batch> =
            (0..4).filter_map(|_| replay.sample(batch, 1.0, &mut rng)).collect();
        let fisher = anchored.fisher(batches, std::slice::from_ref(head));
        anchored.consolidate(fisher);
        let time = |agent: &mut Agent, rng: &mut rand_pcg::Pcg64| {
            median_min(time_updates(agent, replay, head, batch, 2, cfg.iters, rng)).0
        };
        let (p, e) = (time(&mut plain, &mut rng), time(&mut anchored, &mut rng));
        report(&Figure::new(
            "ewc_update_ms",
            &[
                ("batch", batch.to_string()),
                ("plain", format!("{p:.1}")),
                ("ewc", format!("{e:.1}")),
                ("ratio", format!("{:.3}", e / p)),
            ],
        ));
    }
}
