//! `uga bench`: the figures that speed and memory targets are checked with, each as a ratio
//! measured in the same run where there is a reference. Medians over repeats; machines are
//! shared and noisy, so nothing here is a pass/fail test.

//!
//! The parts, a file each: [`learner`] (updates and acting, with PyTorch's beside; [`forms`]
//! the Nature network's strided convolutions computed two ways), [`costs`]
//! (what rehearsal, EWC and the IMPALA encoder add to an update), [`throughput`] (toy and Atari
//! environments, the whole training loop) and [`torch`] (the PyTorch reference scripts);
//! before them [`cores`], how many cores' work the machine's threads do at the moment.

mod cores;
mod costs;
mod forms;
mod learner;
mod throughput;
mod torch;

use std::time::Instant;

use crate::Result;
use crate::agent::{Agent, GameHead, LearnerKind, Replay};
use crate::model::onednn;

pub use throughput::train_sps;

/// One measured figure: a machine-readable line and its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub name: String,
    /// `key=value` pairs, in order.
    pub fields: Vec<(String, String)>,
}

impl Figure {
    pub(super) fn new(name: &str, fields: &[(&str, String)]) -> Self {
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

pub(super) fn median_min(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (v[v.len() / 2], v[0])
}

/// `f` timed `warmup + iters` times, the first `warmup` left out: milliseconds each.
pub(super) fn time_ms(warmup: usize, iters: usize, mut f: impl FnMut()) -> Vec<f64> {
    let mut times = Vec::with_capacity(iters);
    for i in 0..warmup + iters {
        let t = Instant::now();
        f();
        if i >= warmup {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times
}

/// `iters` updates on batches from `replay`, after `warmup` left out: ms each (sampling not
/// counted).
pub(super) fn time_updates(
    agent: &mut Agent,
    replay: &Replay,
    head: &GameHead,
    batch: usize,
    warmup: usize,
    iters: usize,
    rng: &mut rand_pcg::Pcg64,
) -> Vec<f64> {
    let mut times = Vec::with_capacity(iters);
    for i in 0..warmup + iters {
        let b = replay.sample(batch, 0.4, rng).expect("replay holds enough");
        let t = Instant::now();
        agent.update(&b, std::slice::from_ref(head));
        if i >= warmup {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times
}

/// One forward and backward of the oneDNN network `net` on `batch` stacked `states` with
/// weights `w`, nothing frozen, a fixed output gradient (the pass's cost does not depend on
/// it): what an update asks of the network, to time.
pub(super) fn onednn_pass(net: &onednn::Net, w: onednn::Weights, states: &[u8], batch: usize) {
    let frozen = crate::model::host::Frozen { conv_layers: 0, head: false };
    let grad = |_: usize, q: &[f32], g: &mut [f32]| g.copy_from_slice(q);
    drop(net.forward_backward(w, states, batch, frozen, grad));
}

/// What `f` returns, and the time it spent in oneDNN's calls.
pub(super) fn in_onednn<T>(f: impl FnOnce() -> T) -> (T, onednn::Clock) {
    let before = onednn::clock();
    let out = f();
    (out, onednn::clock().since(before))
}

/// [`time_updates`], and the time its timed updates spent in oneDNN's calls.
pub(super) fn time_updates_in_onednn(
    agent: &mut Agent,
    replay: &Replay,
    head: &GameHead,
    batch: usize,
    (warmup, iters): (usize, usize),
    rng: &mut rand_pcg::Pcg64,
) -> (Vec<f64>, onednn::Clock) {
    time_updates(agent, replay, head, batch, warmup, 0, rng);
    in_onednn(|| time_updates(agent, replay, head, batch, 0, iters, rng))
}

/// Where updates timed at `times` (ms) went, given the `in_onednn` they spent in oneDNN's
/// calls: the shares of oneDNN's kernels, of its reorders and of the rest (the host's glue
/// around them: ReLUs, layouts, the loss, Adam), and oneDNN's calls an update.
pub(super) fn onednn_shares(
    times: &[f64],
    in_onednn: &onednn::Clock,
) -> Vec<(&'static str, String)> {
    let total: f64 = times.iter().sum();
    let share = |d: std::time::Duration| d.as_secs_f64() * 1e3 / total;
    let (kernels, reorders) = (share(in_onednn.kernels), share(in_onednn.reorders));
    vec![
        ("share_kernels", format!("{kernels:.2}")),
        ("share_reorders", format!("{reorders:.2}")),
        ("share_host", format!("{:.2}", 1.0 - kernels - reorders)),
        ("onednn_calls", format!("{:.0}", in_onednn.calls as f64 / times.len() as f64)),
    ]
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
    // First, so that every run says which state of a shared machine its timings are from.
    report(&cores::figure(cfg.threads, 5, cores::WORK));
    if wants(Part::Learner) {
        learner::figures(cfg, &mut report)?;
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
        throughput::toy_figures(cfg, &mut report)?;
    }
    if wants(Part::Train) && !cfg.skip_atari && cfg.train_steps > 0 {
        throughput::train_figure(cfg, &mut report)?;
    }
    if wants(Part::Env) && !cfg.skip_atari {
        throughput::env_figure(cfg, &mut report)?;
    }
    Ok(())
}

pub(super) fn learner_name(l: LearnerKind) -> &'static str {
    l.name()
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
    fn figures_print_as_one_machine_readable_line() {
        let f = Figure::new("update_ms", &[("batch", "32".into()), ("median", "27.4".into())]);
        assert_eq!(f.line(), "bench update_ms batch=32 median=27.4");
    }
}
