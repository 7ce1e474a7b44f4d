//! `uga bench`: the figures that speed and memory targets are checked with, each as a ratio
//! measured in the same run where there is a reference. Medians over repeats; machines are
//! shared and noisy, so nothing here is a pass/fail test.

use std::time::Instant;

use rand::{Rng, SeedableRng};

use crate::agent::{Agent, DqnConfig, GameHead, Preset, Replay};
use crate::env::{self, EnvConfig, OBS_BYTES, toy::ToyGame};
use crate::model::QNetworkConfig;
use crate::Result;

/// One measured figure: a machine-readable line and its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub name: String,
    /// `key=value` pairs, in order.
    pub fields: Vec<(String, String)>,
}

impl Figure {
    fn new(name: &str, fields: &[(&str, String)]) -> Self {
        Self { name: name.into(), fields: fields.iter().map(|(k, v)| (k.to_string(), v.clone())).collect() }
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
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self { iters: 10, batches: vec![32, 128], game: "SpaceInvaders".into(), envs: 32, threads: 2, seconds: 5.0, skip_atari: false }
    }
}

/// Runs every benchmark, calling `report` with each figure as it is measured.
pub fn run(cfg: &BenchConfig, mut report: impl FnMut(&Figure)) -> Result<()> {
    let device = crate::agent::device("flex")?;
    let spec = ToyGame::Catch.spec();
    let head = GameHead::new(&spec, 18)?;

    // A replay of real toy frames to sample learning batches from.
    let mut e = env::make(&spec, &EnvConfig { num_envs: 16, repeat_action_probability: 0.0, ..Default::default() })?;
    let first = e.reset(0)?.to_vec();
    let mut replay = Replay::new(20_000, &[0; 16], true, 0.6, 0.99, 1);
    for i in 0..16 {
        replay.push_start(i, &first[i * OBS_BYTES..(i + 1) * OBS_BYTES]);
    }
    let mut rng = rand_pcg::Pcg64::seed_from_u64(0);
    let mut obs = first.clone();
    for _ in 0..1000 {
        let a: Vec<u32> = (0..16).map(|_| rng.random_range(0..6)).collect();
        let s = e.step(&a)?;
        for i in 0..16 {
            let o = &s.obs[i * OBS_BYTES..(i + 1) * OBS_BYTES];
            if s.reset[i] { replay.push_start(i, o) } else { replay.push_step(i, o, spec.actions.canonical(a[i] as usize), s.rewards[i], s.terminated[i]) }
        }
        obs.copy_from_slice(s.obs);
    }

    for &batch in &cfg.batches {
        let dqn = DqnConfig { batch_size: batch, ..DqnConfig::preset(Preset::Paper) };
        let mut agent = Agent::new(QNetworkConfig::new(), dqn, &device, 0);
        let mut times = Vec::new();
        for i in 0..cfg.iters + 2 {
            let b = replay.sample(batch, 0.4, &mut rng).expect("replay holds enough");
            let t = Instant::now();
            agent.update(b, std::slice::from_ref(&head));
            if i >= 2 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (med, min) = median_min(times);
        report(&Figure::new("update_ms", &[("batch", batch.to_string()), ("median", format!("{med:.1}")), ("min", format!("{min:.1}"))]));
        let mut times = Vec::new();
        for _ in 0..cfg.iters {
            let t = Instant::now();
            replay.sample(batch, 0.4, &mut rng);
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let (med, min) = median_min(times);
        report(&Figure::new("replay_sample_ms", &[("batch", batch.to_string()), ("median", format!("{med:.2}")), ("min", format!("{min:.2}"))]));
    }

    let mut agent = Agent::new(QNetworkConfig::new(), DqnConfig::default(), &device, 0);
    let mut times = Vec::new();
    for i in 0..cfg.iters + 2 {
        let t = Instant::now();
        agent.act(&obs, &head, 0.0);
        if i >= 2 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let (med, min) = median_min(times);
    report(&Figure::new("act16_ms", &[("median", format!("{med:.1}")), ("min", format!("{min:.1}"))]));

    let r = Replay::new(1_000_000, &[0; 8], false, 0.6, 0.99, 1);
    report(&Figure::new("replay_bytes", &[("transitions", "1000000".into()), ("bytes", r.bytes().to_string()), ("gb", format!("{:.2}", r.bytes() as f64 / 1e9))]));
    drop(r);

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
        report(&Figure::new("toy_fps", &[("game", game.id().into()), ("envs", n.to_string()), ("threads", "1".into()), ("fps", format!("{fps:.0}"))]));
    }

    if !cfg.skip_atari {
        let spec = env::games::resolve(&cfg.game)?;
        let config = EnvConfig { num_envs: cfg.envs, num_threads: cfg.threads, ..Default::default() };
        // Alternate the two sides so that drifting machine load hits both alike.
        let mut e = env::make(&spec, &config)?;
        e.reset(0)?;
        let k = spec.actions.len() as u32;
        let mut ours_runs = Vec::new();
        let mut ref_runs = Vec::new();
        let rounds = 3;
        for _ in 0..rounds {
            let t = Instant::now();
            let mut steps = 0;
            while t.elapsed().as_secs_f64() < cfg.seconds / rounds as f64 {
                let a: Vec<u32> = (0..cfg.envs).map(|_| rng.random_range(0..k)).collect();
                e.step(&a)?;
                steps += cfg.envs;
            }
            ours_runs.push(steps as f64 * 4.0 / t.elapsed().as_secs_f64());
            ref_runs.push(env::ale::reference_vector_env_fps(&spec.id, cfg.envs, cfg.threads, cfg.seconds / rounds as f64)?);
        }
        let (ours, _) = median_min(ours_runs);
        let (reference, _) = median_min(ref_runs);
        report(&Figure::new(
            "env_fps",
            &[
                ("game", spec.id.clone()),
                ("envs", cfg.envs.to_string()),
                ("threads", cfg.threads.to_string()),
                ("uga", format!("{ours:.0}")),
                ("ale", format!("{reference:.0}")),
                ("ratio", format!("{:.3}", ours / reference)),
            ],
        ));
    }
    Ok(())
}
