//! The learner's figures: an update at each batch size on every learner this machine runs
//! (host, oneDNN float32 and bfloat16 where it loads, Burn's autodiff if asked), acting on 16
//! observations, and replay sampling; with PyTorch's in the same sitting, given `torch`.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use super::{
    BenchConfig, Figure, costs, in_onednn, learner_name, median_min, onednn_pass, onednn_shares,
    time_ms, time_updates_in_onednn, torch,
};
use crate::Result;
use crate::agent::{Agent, DqnConfig, GameHead, LearnerKind, Precision, Preset, Replay};
use crate::env::{self, EnvConfig, OBS_BYTES, toy::ToyGame};
use crate::model::QNetworkConfig;
use crate::model::onednn::{self, Onednn};
use crate::model::params::NamedParams;

/// The learners measured at one batch size each.
type Agents = Vec<(usize, LearnerKind, Agent)>;

/// What the rounds measured, by agent (the `Agents` order).
#[derive(Default)]
struct Timings {
    rounds: usize,
    /// Every timed update, ms.
    updates: Vec<Vec<f64>>,
    /// The time those updates spent in oneDNN's calls.
    in_onednn: Vec<onednn::Clock>,
    /// Each round's median over PyTorch's in the same precision, and PyTorch's median.
    ratios: Vec<Vec<f64>>,
    torch_medians: Vec<Vec<f64>>,
    /// The host actor on 16 observations: every timing, and per round against PyTorch's.
    act: Vec<f64>,
    act_ratios: Vec<f64>,
    torch_act: Vec<f64>,
}

/// What the oneDNN network figures run on: the bench's settings, the loaded library, the
/// Nature network's weights (the actor's: an update reorders the convolutions' as often as
/// these figures do) and a replay to sample their batches from.
pub(super) struct NetSitting<'a> {
    pub cfg: &'a BenchConfig,
    pub onednn: &'a Onednn,
    pub params: &'a NamedParams,
    pub replay: &'a Replay,
}

pub(super) fn figures(cfg: &BenchConfig, report: &mut impl FnMut(&Figure)) -> Result<()> {
    let device = crate::agent::device("flex")?;
    let spec = ToyGame::Catch.spec();
    let head = GameHead::new(&spec, 18)?;
    let mut rng = Pcg64::seed_from_u64(0);
    let (replay, obs) = toy_replay(&mut rng)?;
    let onednn = Onednn::get().ok();
    let mut agents: Agents = Vec::new();
    for &batch in &cfg.batches {
        for learner in learners(cfg, onednn) {
            let dqn = DqnConfig { batch_size: batch, ..DqnConfig::preset(Preset::Paper) };
            let agent = Agent::with_learner(QNetworkConfig::new(), dqn, &device, 0, learner);
            agents.push((batch, learner, agent));
        }
    }
    let mut actor = Agent::new(QNetworkConfig::new(), DqnConfig::default(), &device, 0);
    let timings = time_rounds(cfg, &replay, &head, &obs, &mut agents, &mut actor, &mut rng)?;
    report_updates(&agents, &timings, onednn, report);
    if let Some(onednn) = onednn {
        let params = actor.online_params();
        let sitting = NetSitting { cfg, onednn, params: &params, replay: &replay };
        if !onednn.has_bf16() {
            bf16_kernels_without_instructions(&sitting, &mut rng, report);
        }
        super::forms::figures(&sitting, &mut rng, report);
    }
    for &batch in &cfg.batches {
        let times = time_ms(0, cfg.iters, || {
            replay.sample(batch, 0.4, &mut rng);
        });
        let (med, min) = median_min(times);
        let fields = [
            ("batch", batch.to_string()),
            ("median", format!("{med:.2}")),
            ("min", format!("{min:.2}")),
        ];
        report(&Figure::new("replay_sample_ms", &fields));
    }
    costs::rehearsal_figures(cfg, &replay, &timings.updates, &agents, report);
    costs::ewc_figures(cfg, &replay, &head, report);
    costs::encoder_figures(cfg, &replay, &head, &timings.updates, &agents, report);
    report_acting(cfg, &mut agents, &timings, &obs, &head, report);
    Ok(())
}

/// `onednn_bf16_kernels_ms`: on a CPU without bfloat16 instructions where oneDNN still has
/// bfloat16 kernels (AVX-512 ones: they emulate the instructions), the Nature network's
/// forward and backward on them against float32's, the weights reordered at each call: why
/// `precision = "bf16"` trains in float32 there. Nothing where it has none.
fn bf16_kernels_without_instructions(
    s: &NetSitting,
    rng: &mut Pcg64,
    report: &mut impl FnMut(&Figure),
) {
    use crate::model::onednn::{Compute, Net, Weights};
    let (cfg, params) = (s.cfg, s.params);
    let config = QNetworkConfig::new();
    let (Ok(kernels), Ok(f32_net)) =
        (Net::with_compute(&config, Compute::Bf16), Net::with_compute(&config, Compute::F32))
    else {
        return;
    };
    for &batch in &cfg.batches {
        let Some(sample) = s.replay.sample(batch, 0.4, rng) else { continue };
        let states = sample.states;
        let time = |net: &Net| {
            let pass = || onednn_pass(net, Weights { params, version: None }, &states, batch);
            median_min(time_ms(2, cfg.iters, pass))
        };
        let ((f, _), (b, b_min)) = (time(&f32_net), time(&kernels));
        let fields = [
            ("batch", batch.to_string()),
            ("isa", s.onednn.isa_name().into()),
            ("f32_median", format!("{f:.1}")),
            ("bf16_median", format!("{b:.1}")),
            ("bf16_min", format!("{b_min:.1}")),
            ("ratio", format!("{:.2}", b / f)),
        ];
        report(&Figure::new("onednn_bf16_kernels_ms", &fields));
    }
}

/// A replay of real toy frames (16 environments, 1,000 random steps) to sample batches from,
/// and the environments' last observations to act on.
fn toy_replay(rng: &mut Pcg64) -> Result<(Replay, Vec<u8>)> {
    let spec = ToyGame::Catch.spec();
    let config = EnvConfig { num_envs: 16, repeat_action_probability: 0.0, ..Default::default() };
    let mut e = env::make(&spec, &config)?;
    let mut obs = e.reset(0)?.to_vec();
    let mut replay = Replay::new(env::ObsShape::ATARI, 20_000, &[0; 16], true, 0.6, 0.99, 1);
    for (i, frame) in obs.chunks_exact(OBS_BYTES).enumerate() {
        replay.push_start(i, frame);
    }
    for _ in 0..1000 {
        let a: Vec<u32> = (0..16).map(|_| rng.random_range(0..6)).collect();
        let s = e.step(&a)?;
        for (i, o) in s.obs.chunks_exact(OBS_BYTES).enumerate() {
            if s.reset[i] {
                replay.push_start(i, o)
            } else {
                let action = spec.actions.canonical(a[i] as usize);
                replay.push_step(i, o, action, s.rewards[i], s.terminated[i])
            }
        }
        obs.copy_from_slice(s.obs);
    }
    Ok((replay, obs))
}

/// The host learner; Burn's autodiff if asked; oneDNN beside them where it loads (first use
/// installs it), in bfloat16 too where it runs on the CPU's bfloat16 kernels (not emulated).
fn learners(cfg: &BenchConfig, onednn: Option<&Onednn>) -> Vec<LearnerKind> {
    let mut learners = vec![LearnerKind::Host];
    if cfg.autodiff {
        learners.push(LearnerKind::Autodiff);
    }
    if let Some(d) = onednn {
        learners.push(LearnerKind::Onednn(Precision::F32));
        if d.runs_bf16_kernels() {
            learners.push(LearnerKind::Onednn(Precision::Bf16));
        }
    }
    learners
}

/// Every agent's updates and the actor's step, timed. With PyTorch, the two sides alternate
/// in rounds so that drifting machine load hits both alike; a ratio is the median of the
/// rounds' ratios.
fn time_rounds(
    cfg: &BenchConfig,
    replay: &Replay,
    head: &GameHead,
    obs: &[u8],
    agents: &mut Agents,
    actor: &mut Agent,
    rng: &mut Pcg64,
) -> Result<Timings> {
    let rounds = if cfg.torch { 3 } else { 1 };
    let n = agents.len();
    let mut t = Timings {
        rounds,
        updates: vec![Vec::new(); n],
        in_onednn: vec![onednn::Clock::default(); n],
        ratios: vec![Vec::new(); n],
        torch_medians: vec![Vec::new(); n],
        ..Default::default()
    };
    let bf16 = LearnerKind::Onednn(Precision::Bf16);
    let has_bf16 = agents.iter().any(|(_, l, _)| *l == bf16);
    for _ in 0..rounds {
        let torch = if cfg.torch { Some(torch::update(cfg, false)?) } else { None };
        let torch_bf16 = if cfg.torch && has_bf16 { Some(torch::update(cfg, true)?) } else { None };
        for (k, (batch, learner, agent)) in agents.iter_mut().enumerate() {
            let (times, spent) =
                time_updates_in_onednn(agent, replay, head, *batch, (2, cfg.iters), rng);
            t.in_onednn[k] += spent;
            let (med, _) = median_min(times.clone());
            t.updates[k].extend(times);
            // Each learner against PyTorch in its own precision.
            let reference: Option<&BTreeMap<usize, (f64, f64, f64)>> = match learner {
                LearnerKind::Autodiff => None,
                l if *l == bf16 => torch_bf16.as_ref(),
                _ => torch.as_ref(),
            };
            if let Some(&(tm, _, _)) = reference.and_then(|r| r.get(batch)) {
                t.ratios[k].push(med / tm);
                t.torch_medians[k].push(tm);
            }
        }
        let times = time_ms(2, cfg.iters, || {
            actor.act(obs, head, 0.0);
        });
        let (med, _) = median_min(times.clone());
        t.act.extend(times);
        if let Some(&(_, _, act)) = torch.as_ref().and_then(|r| r.values().next()) {
            t.act_ratios.push(med / act);
            t.torch_act.push(act);
        }
    }
    Ok(t)
}

/// One `update_ms` figure per agent: median and min, oneDNN's against the host learner's, and
/// PyTorch's beside where it ran.
fn report_updates(
    agents: &Agents,
    t: &Timings,
    onednn: Option<&Onednn>,
    report: &mut impl FnMut(&Figure),
) {
    let host_median = |batch: usize| {
        let k = agents.iter().position(|(b, l, _)| *b == batch && *l == LearnerKind::Host)?;
        Some(median_min(t.updates[k].clone()).0)
    };
    for (k, (batch, learner, _)) in agents.iter().enumerate() {
        let (med, min) = median_min(t.updates[k].clone());
        let mut fields = vec![
            ("batch", batch.to_string()),
            ("learner", learner_name(*learner).into()),
            ("median", format!("{med:.1}")),
            ("min", format!("{min:.1}")),
        ];
        if let (LearnerKind::Onednn(_), Some(host), Some(d)) =
            (learner, host_median(*batch), onednn)
        {
            fields.push(("vs_host", format!("{:.2}", med / host)));
            fields.push(("isa", d.isa_name().into()));
            // Primitives on oneDNN's reference code (each named in a notice): 0, or a
            // figure that times oneDNN's fallback rather than its kernels.
            fields.push(("reference_kernels", onednn::reference_kernels().len().to_string()));
            fields.extend(onednn_shares(&t.updates[k], &t.in_onednn[k]));
        }
        if !t.ratios[k].is_empty() {
            let bf16 = *learner == LearnerKind::Onednn(Precision::Bf16);
            fields.push(("torch", if bf16 { "bf16_autocast" } else { "f32" }.into()));
            let torch = median_min(t.torch_medians[k].clone()).0;
            fields.push(("torch_median", format!("{torch:.1}")));
            fields.push(("ratio", format!("{:.2}", median_min(t.ratios[k].clone()).0)));
            fields.push(("rounds", t.rounds.to_string()));
        }
        report(&Figure::new("update_ms", &fields));
    }
}

/// `act16_ms`: the host actor (against PyTorch's, where it ran), then acting on oneDNN (the
/// learner's own forward over the 16 observations) against it.
fn report_acting(
    cfg: &BenchConfig,
    agents: &mut Agents,
    t: &Timings,
    obs: &[u8],
    head: &GameHead,
    report: &mut impl FnMut(&Figure),
) {
    let (med, min) = median_min(t.act.clone());
    let mut fields = vec![("median", format!("{med:.2}")), ("min", format!("{min:.2}"))];
    if !t.act_ratios.is_empty() {
        fields.push(("torch_median", format!("{:.2}", median_min(t.torch_act.clone()).0)));
        fields.push(("ratio", format!("{:.2}", median_min(t.act_ratios.clone()).0)));
    }
    report(&Figure::new("act16_ms", &fields));
    for (_, learner, agent) in agents
        .iter_mut()
        .filter(|(b, l, _)| matches!(l, LearnerKind::Onednn(_)) && *b == cfg.batches[0])
    {
        time_ms(2, 0, || {
            agent.act(obs, head, 0.0);
        });
        let (times, spent) = in_onednn(|| {
            time_ms(0, cfg.iters, || {
                agent.act(obs, head, 0.0);
            })
        });
        let (m, min) = median_min(times.clone());
        let mut fields = vec![
            ("learner", learner_name(*learner).into()),
            ("median", format!("{m:.2}")),
            ("min", format!("{min:.2}")),
            ("vs_host", format!("{:.2}", m / med)),
        ];
        fields.extend(onednn_shares(&times, &spent));
        report(&Figure::new("act16_ms", &fields));
    }
}
