//! Throughput: the toy games' frames per second, the whole training loop's agent steps per
//! second (against PyTorch's, given `torch`), and ale-py's vector env stepped by uga against
//! ale-py's own `AtariVectorEnv`.

use std::time::Instant;

use rand::{Rng, SeedableRng};

use super::{BenchConfig, Figure, median_min, torch};
use crate::Result;
use crate::agent::Precision;
use crate::env::{self, EnvConfig, toy::ToyGame};
use crate::evaluation::stats::mean;
use crate::train::{self, LoopTime};

pub(super) fn toy_figures(cfg: &BenchConfig, report: &mut impl FnMut(&Figure)) -> Result<()> {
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

pub(super) fn train_figure(cfg: &BenchConfig, report: &mut impl FnMut(&Figure)) -> Result<()> {
    let spec = env::games::resolve(&cfg.game)?;
    let (mut ours, mut theirs) = (Vec::new(), Vec::new());
    // The oneDNN bfloat16 learner beside, where it runs on this CPU's bfloat16 kernels.
    let bf16 = crate::model::onednn::Onednn::get().is_ok_and(|d| d.runs_bf16_kernels());
    let mut ours_bf16 = Vec::new();
    for _ in 0..if cfg.torch { 2 } else { 1 } {
        ours.push(train_sps(&spec.name, cfg.train_steps, Precision::F32)?);
        if bf16 {
            ours_bf16.push(train_sps(&spec.name, cfg.train_steps, Precision::Bf16)?);
        }
        if cfg.torch {
            theirs.push(torch::train_sps(&spec.id, cfg.train_steps, cfg.threads)?);
        }
    }
    let sps = |runs: &[(f64, LoopTime)]| -> Vec<f64> { runs.iter().map(|r| r.0).collect() };
    let mut fields = vec![
        ("game", spec.id.clone()),
        ("envs", "8".into()),
        ("steps", cfg.train_steps.to_string()),
        ("preset", "paper".into()),
        ("uga", format!("{:.1}", mean(&sps(&ours)))),
    ];
    if bf16 {
        fields.push(("uga_bf16", format!("{:.1}", mean(&sps(&ours_bf16)))));
    }
    if cfg.torch {
        // Each round's ratio: uga's run over PyTorch's after it.
        let ratio = |runs: &[(f64, LoopTime)]| {
            mean(&sps(runs).iter().zip(&theirs).map(|(o, t)| o / t).collect::<Vec<_>>())
        };
        fields.push(("torch", format!("{:.1}", mean(&theirs))));
        fields.push(("ratio", format!("{:.2}", ratio(&ours))));
        if bf16 {
            fields.push(("ratio_bf16", format!("{:.2}", ratio(&ours_bf16))));
        }
        fields.push(("rounds", theirs.len().to_string()));
    }
    let mut figure = Figure::new("train_sps", &fields);
    // Where uga's loop spent its time, each precision's phases over its rounds.
    for (prefix, runs) in [("", &ours), ("bf16_", &ours_bf16)] {
        if runs.is_empty() {
            continue;
        }
        for (k, phase) in ["act", "env", "learn"].iter().enumerate() {
            let share = mean(&runs.iter().map(|r| r.1.shares()[k]).collect::<Vec<_>>());
            figure.fields.push((format!("{prefix}share_{phase}"), format!("{share:.2}")));
        }
    }
    report(&figure);
    Ok(())
}

pub(super) fn env_figure(cfg: &BenchConfig, report: &mut impl FnMut(&Figure)) -> Result<()> {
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

/// Agent steps per second of the whole training loop (acting, env steps, memory, updates) with
/// the `paper` preset on 8 envs, one update per vector step and learning from step 1,000: the
/// settings of bench/torch/torch_dqn_train.py. Timed as that script times itself: the loop,
/// from the environments' reset to the last step (not building the agent or envs, nor writing
/// the final checkpoint). With it, where the loop's time went.
pub fn train_sps(game: &str, steps: u64, precision: Precision) -> Result<(f64, LoopTime)> {
    use crate::curriculum;
    use crate::run_dir::RunDir;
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
    /// Keeps the loop's own steps/s and phase times, reported after every vector step.
    struct LoopRate(f64, LoopTime);
    impl train::Observer for LoopRate {
        fn progress(&mut self, p: &train::Progress) {
            (self.0, self.1) = (p.steps_per_s, p.loop_time);
        }
    }
    let mut rate = LoopRate(0.0, LoopTime::default());
    let result =
        train::train(&plan, &run_dir, &mut rate, &std::sync::atomic::AtomicBool::new(false));
    let _ = std::fs::remove_dir_all(&dir);
    result?;
    Ok((rate.0, rate.1))
}
