//! `uga bench`: the figures that speed and memory targets are checked with, each as a ratio
//! measured in the same run where there is a reference. Medians over repeats; machines are
//! shared and noisy, so nothing here is a pass/fail test.

use std::time::Instant;

use rand::{Rng, SeedableRng};

use crate::Result;
use crate::agent::{Agent, Batch, DqnConfig, GameHead, LearnerKind, Precision, Preset, Replay};
use crate::env::{self, EnvConfig, OBS_BYTES, toy::ToyGame};
use crate::model::QNetworkConfig;

/// One measured figure: a machine-readable line and its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub name: String,
    /// `key=value` pairs, in order.
    pub fields: Vec<(String, String)>,
}

impl Figure {
    fn new(name: &str, fields: &[(&str, String)]) -> Self {
        Self {
            name: name.into(),
            fields: fields.iter().map(|(k, v)| (k.to_string(), v.clone())).collect(),
        }
    }
    /// `bench NAME k=v k=v ...`
    pub fn line(&self) -> String {
        let mut s = format!("bench {}", self.name);
        for (k, v) in &self.fields {
            s.push_str(&format!(" {k}={v}"));
        }
        s
    }
}

fn median_min(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (v[v.len() / 2], v[0])
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    pub iters: usize,
    pub batches: Vec<usize>,
    pub game: String,
    pub envs: usize,
    pub threads: usize,
    pub seconds: f64,
    pub skip_atari: bool,
    /// Agent steps of the whole-training comparison (`train_sps`); 0 skips it.
    pub train_steps: u64,
    /// Run the PyTorch reference scripts (bench/torch/) in the same sitting; torch is
    /// installed into `.uga/torch` on first use (a few GB).
    pub torch: bool,
    /// Also time Burn's autodiff learner (the GPU path) on this CPU.
    pub autodiff: bool,
    /// Only these parts; empty runs all.
    pub only: Vec<Part>,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            iters: 10,
            batches: vec![32, 128],
            game: "SpaceInvaders".into(),
            envs: 32,
            threads: 2,
            seconds: 5.0,
            skip_atari: false,
            train_steps: 4000,
            torch: false,
            autodiff: false,
            only: Vec::new(),
        }
    }
}

/// Groups of figures that `uga bench --only` picks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// `update_ms`, `act16_ms`, `replay_sample_ms` (with PyTorch's, given `torch`).
    Learner,
    /// `replay_bytes`.
    Memory,
    /// `toy_fps`.
    Toy,
    /// `train_sps` (against torch_dqn_train.py, given `torch`).
    Train,
    /// `env_fps` against ale-py's `AtariVectorEnv`.
    Env,
}

impl std::str::FromStr for Part {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s {
            "learner" => Part::Learner,
            "memory" => Part::Memory,
            "toy" => Part::Toy,
            "train" => Part::Train,
            "env" => Part::Env,
            other => {
                return Err(crate::Error::Usage(format!(
                    "no benchmark part `{other}`: use learner, memory, toy, train or env"
                )));
            }
        })
    }
}

/// Runs the benchmarks `cfg` asks for, calling `report` with each figure as it is measured.
pub fn run(cfg: &BenchConfig, mut report: impl FnMut(&Figure)) -> Result<()> {
    let wants = |p: Part| cfg.only.is_empty() || cfg.only.contains(&p);
    if wants(Part::Learner) {
        learner_figures(cfg, &mut report)?;
    }
    if wants(Part::Memory) {
        let r = Replay::new(crate::env::ObsShape::ATARI, 1_000_000, &[0; 8], false, 0.6, 0.99, 1);
        report(&Figure::new(
            "replay_bytes",
            &[
                ("transitions", "1000000".into()),
                ("bytes", r.bytes().to_string()),
                ("gb", format!("{:.2}", r.bytes() as f64 / 1e9)),
            ],
        ));
        drop(r);
    }
    if wants(Part::Toy) {
        toy_figures(cfg, &mut report)?;
    }
    if wants(Part::Train) && !cfg.skip_atari && cfg.train_steps > 0 {
        train_figure(cfg, &mut report)?;
    }
    if wants(Part::Env) && !cfg.skip_atari {
        env_figure(cfg, &mut report)?;
    }
    Ok(())
}

fn learner_figures(cfg: &BenchConfig, report: &mut impl FnMut(&Figure)) -> Result<()> {
    let device = crate::agent::device("flex")?;
    let spec = ToyGame::Catch.spec();
    let head = GameHead::new(&spec, 18)?;

    // A replay of real toy frames to sample learning batches from.
    let mut e = env::make(
        &spec,
        &EnvConfig { num_envs: 16, repeat_action_probability: 0.0, ..Default::default() },
    )?;
    let first = e.reset(0)?.to_vec();
    let mut replay = Replay::new(crate::env::ObsShape::ATARI, 20_000, &[0; 16], true, 0.6, 0.99, 1);
    for i in 0..16 {
        replay.push_start(i, &first[i * OBS_BYTES..(i + 1) * OBS_BYTES]);
    }
    let mut rng = rand_pcg::Pcg64::seed_from_u64(0);
    let mut obs = first.clone();
    for _ in 0..1000 {
        let a: Vec<u32> = (0..16).map(|_| rng.random_range(0..6)).collect();
        let s = e.step(&a)?;
        for (i, o) in s.obs.chunks_exact(OBS_BYTES).enumerate() {
            if s.reset[i] {
                replay.push_start(i, o)
            } else {
                replay.push_step(
                    i,
                    o,
                    spec.actions.canonical(a[i] as usize),
                    s.rewards[i],
                    s.terminated[i],
                )
            }
        }
        obs.copy_from_slice(s.obs);
    }

    // With PyTorch, the two sides alternate in rounds so that drifting machine load hits both
    // alike; a ratio is the median of the rounds' ratios.
    let rounds = if cfg.torch { 3 } else { 1 };
    let mut learners = vec![LearnerKind::Host];
    if cfg.autodiff {
        learners.push(LearnerKind::Autodiff);
    }
    // oneDNN beside the host learner in the same sitting, where it loads (first use installs it).
    let onednn = crate::model::onednn::Onednn::get().ok();
    if let Some(d) = onednn {
        learners.push(LearnerKind::Onednn(Precision::F32));
        if d.has_bf16() {
            learners.push(LearnerKind::Onednn(Precision::Bf16));
        }
    }
    let mut agents: Vec<(usize, LearnerKind, Agent)> = Vec::new();
    for &batch in &cfg.batches {
        for &learner in &learners {
            let dqn = DqnConfig { batch_size: batch, ..DqnConfig::preset(Preset::Paper) };
            agents.push((
                batch,
                learner,
                Agent::with_learner(QNetworkConfig::new(), dqn, &device, 0, learner),
            ));
        }
    }
    let mut actor = Agent::new(QNetworkConfig::new(), DqnConfig::default(), &device, 0);
    let mut ours: Vec<Vec<f64>> = vec![Vec::new(); agents.len()];
    let mut act_times = Vec::new();
    let mut ratios: Vec<Vec<f64>> = vec![Vec::new(); agents.len()];
    let (mut torch_medians, mut act_ratios, mut torch_act): (Vec<Vec<f64>>, Vec<f64>, Vec<f64>) =
        (vec![Vec::new(); agents.len()], Vec::new(), Vec::new());
    for _ in 0..rounds {
        let torch = if cfg.torch { Some(torch_update(cfg, false)?) } else { None };
        let bf16 = LearnerKind::Onednn(Precision::Bf16);
        let torch_bf16 = if cfg.torch && learners.contains(&bf16) {
            Some(torch_update(cfg, true)?)
        } else {
            None
        };
        for (k, (batch, learner, agent)) in agents.iter_mut().enumerate() {
            let mut times = Vec::new();
            for i in 0..cfg.iters + 2 {
                let b = replay.sample(*batch, 0.4, &mut rng).expect("replay holds enough");
                let t = Instant::now();
                agent.update(b, std::slice::from_ref(&head));
                if i >= 2 {
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            let (med, _) = median_min(times.clone());
            ours[k].extend(times);
            // Each learner against PyTorch in its own precision.
            let reference = match learner {
                LearnerKind::Autodiff => None,
                l if *l == bf16 => torch_bf16.as_ref(),
                _ => torch.as_ref(),
            };
            if let Some(&(tm, _, _)) = reference.and_then(|t| t.get(batch)) {
                ratios[k].push(med / tm);
                torch_medians[k].push(tm);
            }
        }
        let mut times = Vec::new();
        for i in 0..cfg.iters + 2 {
            let t = Instant::now();
            actor.act(&obs, &head, 0.0);
            if i >= 2 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (med, _) = median_min(times.clone());
        act_times.extend(times);
        if let Some(&(_, _, act)) = torch.as_ref().and_then(|t| t.values().next()) {
            act_ratios.push(med / act);
            torch_act.push(act);
        }
    }
    let host_median = |batch: usize| {
        let k = agents.iter().position(|(b, l, _)| *b == batch && *l == LearnerKind::Host)?;
        Some(median_min(ours[k].clone()).0)
    };
    for (k, (batch, learner, _)) in agents.iter().enumerate() {
        let (med, min) = median_min(ours[k].clone());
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
        }
        if !ratios[k].is_empty() {
            let bf16 = *learner == LearnerKind::Onednn(Precision::Bf16);
            fields.push(("torch", if bf16 { "bf16_autocast" } else { "f32" }.into()));
            fields.push(("torch_median", format!("{:.1}", median_min(torch_medians[k].clone()).0)));
            fields.push(("ratio", format!("{:.2}", median_min(ratios[k].clone()).0)));
            fields.push(("rounds", rounds.to_string()));
        }
        report(&Figure::new("update_ms", &fields));
    }
    for &batch in &cfg.batches {
        let mut times = Vec::new();
        for _ in 0..cfg.iters {
            let t = Instant::now();
            replay.sample(batch, 0.4, &mut rng);
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let (med, min) = median_min(times);
        report(&Figure::new(
            "replay_sample_ms",
            &[
                ("batch", batch.to_string()),
                ("median", format!("{med:.2}")),
                ("min", format!("{min:.2}")),
            ],
        ));
    }
    rehearsal_figures(cfg, &replay, &ours, &agents, report);
    ewc_figures(cfg, &replay, &head, report);
    encoder_figures(cfg, &replay, &head, &ours, &agents, report);
    let (med, min) = median_min(act_times);
    let mut fields = vec![("median", format!("{med:.2}")), ("min", format!("{min:.2}"))];
    if !act_ratios.is_empty() {
        fields.push(("torch_median", format!("{:.2}", median_min(torch_act).0)));
        fields.push(("ratio", format!("{:.2}", median_min(act_ratios).0)));
    }
    report(&Figure::new("act16_ms", &fields));
    // Acting on oneDNN: the learner's own forward over the 16 observations.
    for (_, learner, agent) in agents
        .iter_mut()
        .filter(|(b, l, _)| matches!(l, LearnerKind::Onednn(_)) && *b == cfg.batches[0])
    {
        let mut times = Vec::new();
        for i in 0..cfg.iters + 2 {
            let t = Instant::now();
            agent.act(&obs, &head, 0.0);
            if i >= 2 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (m, min) = median_min(times);
        report(&Figure::new(
            "act16_ms",
            &[
                ("learner", learner_name(*learner).into()),
                ("median", format!("{m:.2}")),
                ("min", format!("{min:.2}")),
                ("vs_host", format!("{:.2}", m / med)),
            ],
        ));
    }
    Ok(())
}

/// IMPALA's residual encoder, which trains on Burn's autodiff learner (the host learner runs
/// the Nature CNN only): its update beside the Nature CNN's on the host learner at each batch
/// size, and its acting step on 16 observations. A GPU-first encoder: about 6x the Nature
/// CNN's arithmetic per sample.
fn encoder_figures(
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
    for &batch in &cfg.batches {
        let dqn = DqnConfig { batch_size: batch, ..DqnConfig::preset(Preset::Paper) };
        let mut agent = Agent::new(net.clone(), dqn, &device, 0);
        let mut times = Vec::new();
        for i in 0..=iters {
            let b = replay.sample(batch, 0.4, &mut rng).expect("replay holds enough");
            let t = Instant::now();
            agent.update(b, std::slice::from_ref(head));
            if i > 0 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (med, min) = median_min(times);
        let mut fields = vec![
            ("batch", batch.to_string()),
            ("learner", learner_name(agent.learner()).into()),
            ("median", format!("{med:.1}")),
            ("min", format!("{min:.1}")),
        ];
        let nature = agents.iter().position(|(b, l, _)| *b == batch && *l == LearnerKind::Host);
        if let Some(k) = nature {
            let (nature_med, _) = median_min(update_times[k].clone());
            fields.push(("nature_host_median", format!("{nature_med:.1}")));
            fields.push(("ratio", format!("{:.2}", med / nature_med)));
        }
        report(&Figure::new("impala_update_ms", &fields));
        if batch == cfg.batches[0] {
            let obs = replay.sample(16, 0.4, &mut rng).expect("replay holds enough").states;
            let mut times = Vec::new();
            for i in 0..=iters {
                let t = Instant::now();
                agent.act(&obs, head, 0.0);
                if i > 0 {
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            let (med, min) = median_min(times);
            report(&Figure::new(
                "impala_act16_ms",
                &[("median", format!("{med:.2}")), ("min", format!("{min:.2}"))],
            ));
        }
    }
}

/// What rehearsal adds to an update: a batch drawn from the stage's memory against one drawn
/// three quarters from it and a quarter from two kept memories of earlier games, next to the
/// host learner's update at that batch size.
fn rehearsal_figures(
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
    let mut time = |memories: &[Replay], sizes: &[usize]| {
        let mut times = Vec::new();
        for _ in 0..cfg.iters.max(5) {
            let t = Instant::now();
            let batch = crate::train::sample_mixed(memories, sizes, 0.4, &mut rng);
            std::hint::black_box(batch.expect("the memories hold enough"));
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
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
fn ewc_figures(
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
            let mut times = Vec::new();
            for i in 0..cfg.iters + 2 {
                let b = replay.sample(batch, 0.4, rng).expect("replay holds enough");
                let t = Instant::now();
                agent.update(b, std::slice::from_ref(head));
                if i >= 2 {
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            median_min(times).0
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

fn toy_figures(cfg: &BenchConfig, report: &mut impl FnMut(&Figure)) -> Result<()> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    for game in ToyGame::ALL {
        let n = 32;
        let mut e = env::make(&game.spec(), &EnvConfig { num_envs: n, ..Default::default() })?;
        e.reset(0)?;
        let t = Instant::now();
        let mut steps = 0;
        while t.elapsed().as_secs_f64() < cfg.seconds.min(2.0) {
            let a: Vec<u32> = (0..n).map(|_| rng.random_range(0..6)).collect();
            e.step(&a)?;
            steps += n;
        }
        let fps = steps as f64 * 4.0 / t.elapsed().as_secs_f64();
        report(&Figure::new(
            "toy_fps",
            &[
                ("game", game.id().into()),
                ("envs", n.to_string()),
                ("threads", "1".into()),
                ("fps", format!("{fps:.0}")),
            ],
        ));
    }
    Ok(())
}

fn train_figure(cfg: &BenchConfig, report: &mut impl FnMut(&Figure)) -> Result<()> {
    let spec = env::games::resolve(&cfg.game)?;
    let (mut ours, mut theirs, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    // The oneDNN bfloat16 learner beside, where this CPU has bfloat16 instructions.
    let bf16 = crate::model::onednn::Onednn::get().is_ok_and(|d| d.has_bf16());
    let mut ours_bf16 = Vec::new();
    for _ in 0..if cfg.torch { 2 } else { 1 } {
        ours.push(train_sps(&spec.name, cfg.train_steps, Precision::F32)?);
        if bf16 {
            ours_bf16.push(train_sps(&spec.name, cfg.train_steps, Precision::Bf16)?);
        }
        if cfg.torch {
            theirs.push(torch_train_sps(&spec.id, cfg.train_steps, cfg.threads)?);
            ratios.push(ours[ours.len() - 1] / theirs[theirs.len() - 1]);
        }
    }
    let ours = ours.iter().sum::<f64>() / ours.len() as f64;
    let mut fields = vec![
        ("game", spec.id.clone()),
        ("envs", "8".into()),
        ("steps", cfg.train_steps.to_string()),
        ("preset", "paper".into()),
        ("uga", format!("{ours:.1}")),
    ];
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    if bf16 {
        fields.push(("uga_bf16", format!("{:.1}", mean(&ours_bf16))));
    }
    if cfg.torch {
        fields.push(("torch", format!("{:.1}", mean(&theirs))));
        fields.push(("ratio", format!("{:.2}", mean(&ratios))));
        if bf16 {
            let r: Vec<f64> = ours_bf16.iter().zip(&theirs).map(|(o, t)| o / t).collect();
            fields.push(("ratio_bf16", format!("{:.2}", mean(&r))));
        }
        fields.push(("rounds", ratios.len().to_string()));
    }
    report(&Figure::new("train_sps", &fields));
    Ok(())
}

fn env_figure(cfg: &BenchConfig, report: &mut impl FnMut(&Figure)) -> Result<()> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
    let spec = env::games::resolve(&cfg.game)?;
    let config = EnvConfig { num_envs: cfg.envs, num_threads: cfg.threads, ..Default::default() };
    // Both sides play the same games (same seeds, same actions) and take turns in blocks of a
    // few steps, so that drifting machine load hits both alike: a round's ratio is the time
    // ale-py took for its blocks over the time uga took for the same blocks.
    let mut e = env::make(&spec, &config)?;
    e.reset(0)?;
    let mut reference = env::python::ReferenceVectorEnv::new(&spec.id, cfg.envs, cfg.threads, 0)?;
    let k = spec.actions.len() as u32;
    const BLOCK: usize = 10;
    let mut block = |rng: &mut rand_pcg::Pcg64| -> Result<(f64, f64)> {
        let actions: Vec<u32> = (0..BLOCK * cfg.envs).map(|_| rng.random_range(0..k)).collect();
        let t = Instant::now();
        for a in actions.chunks_exact(cfg.envs) {
            e.step(a)?;
        }
        let ours = t.elapsed().as_secs_f64();
        Ok((ours, reference.step_for(&actions)?))
    };
    block(&mut rng)?; // warm-up
    let rounds = 5;
    let (mut ours_runs, mut ref_runs, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rounds {
        let (mut ours_s, mut ref_s, mut blocks) = (0.0, 0.0, 0usize);
        let round = Instant::now();
        while round.elapsed().as_secs_f64() < 2.0 * cfg.seconds / rounds as f64 {
            let (o, r) = block(&mut rng)?;
            ours_s += o;
            ref_s += r;
            blocks += 1;
        }
        let frames = (blocks * BLOCK * cfg.envs * config.frame_skip as usize) as f64;
        ours_runs.push(frames / ours_s);
        ref_runs.push(frames / ref_s);
        ratios.push(ref_s / ours_s);
    }
    let (ours, _) = median_min(ours_runs);
    let (reference, _) = median_min(ref_runs);
    let (ratio, _) = median_min(ratios);
    report(&Figure::new(
        "env_fps",
        &[
            ("game", spec.id.clone()),
            ("envs", cfg.envs.to_string()),
            ("threads", cfg.threads.to_string()),
            ("uga", format!("{ours:.0}")),
            ("ale", format!("{reference:.0}")),
            ("ratio", format!("{ratio:.3}")),
            ("rounds", rounds.to_string()),
        ],
    ));
    Ok(())
}

fn learner_name(l: LearnerKind) -> &'static str {
    match l {
        LearnerKind::Host => "host",
        LearnerKind::Autodiff => "autodiff",
        LearnerKind::Onednn(Precision::F32) => "onednn_f32",
        LearnerKind::Onednn(Precision::Bf16) => "onednn_bf16",
    }
}

/// Agent steps per second of the whole training loop (acting, env steps, memory, updates) with
/// the `paper` preset on 8 envs, one update per vector step and learning from step 1,000: the
/// settings of bench/torch/torch_dqn_train.py. Timed as that script times itself: the loop,
/// from the environments' reset to the last step (not building the agent or envs, nor writing
/// the final checkpoint).
pub fn train_sps(game: &str, steps: u64, precision: Precision) -> Result<f64> {
    use crate::curriculum;
    use crate::run_dir::RunDir;
    use crate::train;
    let precision = match precision {
        Precision::F32 => "f32",
        Precision::Bf16 => "bf16",
    };
    let toml = format!(
        "name = \"bench_train\"\npreset = \"paper\"\n[agent]\nupdate_every = 8\nlearning_starts = 1000\nreplay_capacity = 50000\nprecision = \"{precision}\"\n\
         [env]\nnum_envs = 8\nrepeat_action_probability = 0.0\n[[stage]]\nname = \"train\"\ngames = [\"{game}\"]\nbudget = {{ steps = {steps} }}\n"
    );
    let plan = curriculum::parse(&toml, std::path::Path::new("<bench>"), 1.0)?;
    let dir = std::env::temp_dir().join(format!("uga-bench-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run_dir = RunDir::create_at(&dir, &plan)?;
    /// Keeps the loop's own steps/s, reported after every vector step.
    struct LoopRate(f64);
    impl train::Observer for LoopRate {
        fn progress(&mut self, p: &train::Progress) {
            self.0 = p.steps_per_s;
        }
    }
    let mut rate = LoopRate(0.0);
    let result =
        train::train(&plan, &run_dir, &mut rate, &std::sync::atomic::AtomicBool::new(false));
    let _ = std::fs::remove_dir_all(&dir);
    result?;
    Ok(rate.0)
}

/// The PyTorch reference scripts, shipped in bench/torch/.
fn torch_script(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench").join("torch").join(name)
}

/// Runs a reference script with torch (installed into `.uga/torch` if missing) and ale-py.
fn run_torch(script: &str, args: &[String]) -> Result<String> {
    use crate::env::python;
    python::ensure_gymnasium()?;
    let torch_dir = crate::uga_home().join("torch");
    let path = std::env::join_paths([torch_dir.clone(), python::python_dir()])
        .map_err(|e| crate::Error::Invalid(e.to_string()))?;
    let python = python::python_executable();
    let has_torch = std::process::Command::new(python)
        .args(["-c", "import torch"])
        .env("PYTHONPATH", &path)
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_torch {
        python::announce_install(&format!(
            "installing PyTorch (CPU, about 5 GB with its libraries; several minutes) into {} for the side-by-side benchmark (first use only)",
            torch_dir.display()
        ));
        python::install_group("torch", &torch_dir, python::Location::Target)?;
    }
    let out = std::process::Command::new(python)
        .arg(torch_script(script))
        .args(args)
        .env("PYTHONPATH", &path)
        .output()
        .map_err(|e| crate::Error::io(torch_script(script), e))?;
    if !out.status.success() {
        return Err(crate::Error::Invalid(format!(
            "{script} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn field(line: &str, key: &str) -> Option<f64> {
    line.split_whitespace().find_map(|w| w.strip_prefix(key)?.strip_prefix('=')?.parse().ok())
}

/// PyTorch's update (median, min) and act16 median in ms, by batch size; `bf16`: its forward
/// passes under bfloat16 autocast.
fn torch_update(
    cfg: &BenchConfig,
    bf16: bool,
) -> Result<std::collections::BTreeMap<usize, (f64, f64, f64)>> {
    let mut args = vec![
        "--threads".to_string(),
        cfg.threads.to_string(),
        "--iters".into(),
        cfg.iters.max(10).to_string(),
        "--batch".into(),
    ];
    args.extend(cfg.batches.iter().map(|b| b.to_string()));
    if bf16 {
        args.push("--bf16".into());
    }
    let out = run_torch("torch_dqn_update.py", &args)?;
    let m = parse_torch_update(&out, if bf16 { "torch_bf16 update_ms" } else { "torch update_ms" });
    if m.len() != cfg.batches.len() {
        return Err(crate::Error::Invalid(format!(
            "torch_dqn_update.py printed no figure for some batch sizes:\n{out}"
        )));
    }
    Ok(m)
}

/// `torch update_ms batch=32 median=40.6 min=39.8 | act16_ms median=4.6` lines (`prefix`
/// names the figure), by batch.
fn parse_torch_update(
    out: &str,
    prefix: &str,
) -> std::collections::BTreeMap<usize, (f64, f64, f64)> {
    let mut m = std::collections::BTreeMap::new();
    for line in out.lines().filter(|l| l.starts_with(prefix)) {
        let (upd, act) = line.split_once('|').unwrap_or((line, ""));
        if let (Some(b), Some(med), Some(min), Some(a)) =
            (field(upd, "batch"), field(upd, "median"), field(upd, "min"), field(act, "median"))
        {
            m.insert(b as usize, (med, min, a));
        }
    }
    m
}

fn torch_train_sps(game_id: &str, steps: u64, threads: usize) -> Result<f64> {
    let args = [
        "--game",
        game_id,
        "--envs",
        "8",
        "--steps",
        &steps.to_string(),
        "--preset",
        "paper",
        "--threads",
        &threads.to_string(),
    ]
    .map(String::from);
    let out = run_torch("torch_dqn_train.py", &args)?;
    out.lines()
        .rev()
        .find(|l| l.starts_with("torch_dqn_train"))
        .and_then(|l| field(l, "sps"))
        .ok_or_else(|| {
            crate::Error::Invalid(format!("torch_dqn_train.py printed no result:\n{out}"))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_are_named_on_the_command_line_and_unknown_ones_list_the_choices() {
        assert_eq!("env".parse::<Part>().unwrap(), Part::Env);
        assert_eq!("learner".parse::<Part>().unwrap(), Part::Learner);
        let err = "gpu".parse::<Part>().unwrap_err().to_string();
        assert!(
            err.contains("`gpu`") && err.contains("learner, memory, toy, train or env"),
            "{err}"
        );
    }

    #[test]
    fn the_pytorch_scripts_output_is_read_by_field() {
        let out = "warming up\ntorch update_ms batch=32 median=40.6 min=39.8 | act16_ms median=4.6\ntorch update_ms batch=128 median=90.1 min=85.0 | act16_ms median=4.9\n";
        let m = parse_torch_update(out, "torch update_ms");
        assert_eq!(m.len(), 2);
        assert_eq!(m[&32], (40.6, 39.8, 4.6));
        assert_eq!(m[&128], (90.1, 85.0, 4.9));
        let bf16 = "torch_bf16 update_ms batch=32 median=18.1 min=17.0 | act16_ms median=2.0\n";
        assert_eq!(parse_torch_update(bf16, "torch_bf16 update_ms")[&32], (18.1, 17.0, 2.0));
        assert!(parse_torch_update(bf16, "torch update_ms").is_empty());
        let train = "steps=4000 sps=80.0\ntorch_dqn_train game=space_invaders preset=paper envs=8 steps=4000 sps=88.6 updates=375";
        let last = train.lines().rev().find(|l| l.starts_with("torch_dqn_train")).unwrap();
        assert_eq!(field(last, "sps"), Some(88.6));
        assert_eq!(field(last, "missing"), None);
    }

    #[test]
    fn figures_print_as_one_machine_readable_line() {
        let f = Figure::new("update_ms", &[("batch", "32".into()), ("median", "27.4".into())]);
        assert_eq!(f.line(), "bench update_ms batch=32 median=27.4");
    }
}
