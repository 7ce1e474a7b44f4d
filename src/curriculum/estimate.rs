//! How long a plan will take on this machine, estimated before training from a few measured
//! environment steps, actions and updates of each stage: what `uga train` prints first.
//!
//! Every game the plan plays is stepped with random actions for a moment (its vector env as
//! the plan configures it), which also gives the random policy's episode length; each stage's
//! fresh network then acts on those frames and learns from them for a few batches of the
//! stage's size. A stage's time is its vector steps times (step + act), its updates times an
//! update, and its evaluations' episodes at the measured length. Episode budgets and
//! evaluations are counted at the random policy's episode length, which trained agents often
//! exceed; where a random episode outlasted its probe, the estimate is a lower bound.

use std::collections::BTreeMap;
use std::time::Instant;

use rand::{Rng, SeedableRng};

use super::{Plan, StagePlan};
use crate::Result;
use crate::agent::{Agent, GameHead, Replay};
use crate::env::{self, EnvConfig, GameSpec};

/// How long each game's vector env is stepped at most, and in how many vector steps.
const PROBE_SECONDS: f64 = 0.3;
const PROBE_MAX_STEPS: usize = 200;
/// How long one environment may play for a random episode's length (an ALE episode takes
/// 0.2-1 s here).
const LENGTH_PROBE_SECONDS: f64 = 2.0;
/// Updates timed per stage, after one that warms the learner up; the median counts (a mean of
/// three gave stages of one network 1.6x apart from one run to the next on a quiet machine).
const TIMED_UPDATES: usize = 5;

/// What was measured of one game's vector env.
#[derive(Debug, Clone, PartialEq)]
struct Probe {
    /// Creating and resetting the env.
    make_s: f64,
    /// One vector step of all its environments.
    step_s: f64,
    num_envs: usize,
    /// Agent steps of a random episode (None: none ended in time).
    episode_steps: Option<f64>,
    /// Steps that one environment played looking for it.
    length_probe_steps: f64,
    /// Frames seen, to act and learn on.
    frames: Vec<u8>,
}

impl Probe {
    /// A vector step of `n` environments: the probe's, in proportion to the count.
    fn step_s(&self, n: usize) -> f64 {
        self.step_s * n.max(1) as f64 / self.num_envs.max(1) as f64
    }
}

/// A stage's estimated wall-clock time.
#[derive(Debug, Clone, PartialEq)]
pub struct StageTime {
    pub name: String,
    pub seconds: f64,
    /// Whether an episode budget or evaluation was counted at the random policy's episode
    /// length (trained agents' episodes are often longer).
    pub random_lengths: bool,
    /// Whether a random episode did not end within the probe: then at least this long.
    pub lower_bound: bool,
    /// Seconds more if every evaluation episode lasted to its frame cap (an agent that idles
    /// without losing does).
    pub evaluations_to_cap_s: f64,
}

/// The plan's estimated wall-clock time, by stage.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeEstimate {
    pub stages: Vec<StageTime>,
    /// The zero-shot evaluation after training (at the random policy's episode lengths).
    pub zero_shot_s: f64,
    pub zero_shot_lower_bound: bool,
    /// Seconds more if every zero-shot episode lasted to its frame cap.
    pub zero_shot_to_cap_s: f64,
    /// What measuring took.
    pub measured_in_s: f64,
}

impl TimeEstimate {
    pub fn total_s(&self) -> f64 {
        self.stages.iter().map(|s| s.seconds).sum::<f64>() + self.zero_shot_s
    }
    /// Whether some part was counted at the random policy's episode length.
    pub fn random_lengths(&self) -> bool {
        self.zero_shot_s > 0.0 || self.stages.iter().any(|s| s.random_lengths)
    }
    /// The total if every evaluation episode lasted to its frame cap: what an agent that
    /// neither scores nor loses (a greedy agent that never fires) costs.
    pub fn to_cap_s(&self) -> f64 {
        self.total_s()
            + self.zero_shot_to_cap_s
            + self.stages.iter().map(|s| s.evaluations_to_cap_s).sum::<f64>()
    }
    /// Whether the total is a lower bound (a random episode outlasted its probe).
    pub fn lower_bound(&self) -> bool {
        self.zero_shot_lower_bound || self.stages.iter().any(|s| s.lower_bound)
    }

    /// The estimate as `uga train` shows it, for `runs` runs one after another (a seed group).
    pub fn summary(&self, runs: usize) -> String {
        let stages: Vec<String> = self
            .stages
            .iter()
            .map(|s| format!("{} {}", s.name, human_duration(s.seconds)))
            .collect();
        let zero_shot = if self.zero_shot_s > 0.0 {
            format!(", zero-shot {}", human_duration(self.zero_shot_s))
        } else {
            String::new()
        };
        let runs_note =
            if runs > 1 { format!(" a run, {runs} runs one after another") } else { String::new() };
        let mut text = format!(
            "  time: {}{}{runs_note} on this machine ({}{zero_shot}; measured in {:.0} s)\n",
            if self.lower_bound() { "at least " } else { "about " },
            human_duration(self.total_s()),
            stages.join(", "),
            self.measured_in_s,
        );
        if self.random_lengths() {
            text.push_str(
                "        (episodes counted at random play's length; trained agents often play longer)\n",
            );
        }
        if self.to_cap_s() > 1.5 * self.total_s() {
            text.push_str(&format!(
                "        (up to {} if every evaluation episode plays to its frame cap, as an agent that idles does)\n",
                human_duration(self.to_cap_s())
            ));
        }
        text
    }
}

/// `45 s`, `12 min`, `3.4 h`.
pub fn human_duration(seconds: f64) -> String {
    if seconds < 90.0 {
        format!("{seconds:.0} s")
    } else if seconds < 90.0 * 60.0 {
        format!("{:.0} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

/// Measures and estimates (a few seconds: one env per game, a few updates per stage).
pub fn estimate_time(plan: &Plan) -> Result<TimeEstimate> {
    let started = Instant::now();
    let device = crate::agent::device(&plan.device)?;
    let mut probes: BTreeMap<String, Probe> = BTreeMap::new();
    let mut probe = |game: &GameSpec, env: &EnvConfig| -> Result<Probe> {
        // One probe a game as played (other env counts scale its step time), not per cap
        // such as the episode frame limit.
        let key = format!("{}|{:?}|{}", game.id, env.flavour(), env.frame_skip);
        if let Some(p) = probes.get(&key) {
            return Ok(p.clone());
        }
        let p = probe_env(game, env, plan.seed)?;
        probes.insert(key, p.clone());
        Ok(p)
    };
    let mut stages = Vec::with_capacity(plan.stages.len());
    // The last stage's acting time stands for the zero-shot evaluation's (the trained agent).
    let mut last_act_s = 0.0;
    for (index, stage) in plan.stages.iter().enumerate() {
        let game_probes: Vec<Probe> =
            stage.games.iter().map(|g| probe(g, &stage.env)).collect::<Result<_>>()?;
        let (act_s, update_s) = time_learner(plan, index, &game_probes[0].frames, &device)?;
        last_act_s = act_s;
        let (steps, mut random_lengths) = stage_steps(stage, &game_probes);
        let mut lower_bound =
            random_lengths && game_probes.iter().any(|p| p.episode_steps.is_none());
        let vector_steps = steps / (stage.env.num_envs * stage.games.len()).max(1) as f64;
        let n = stage.env.num_envs;
        let per_vector_step: f64 =
            game_probes.iter().map(|p| p.step_s(n)).sum::<f64>() + act_s * stage.games.len() as f64;
        let updates = (steps - stage.dqn.learning_starts as f64).max(0.0)
            / stage.dqn.update_every.max(1) as f64;
        let fisher = stage.dqn.ewc.as_ref().map_or(0.0, |e| e.fisher_batches as f64) * update_s;
        let mut seconds = game_probes.iter().map(|p| p.make_s).sum::<f64>()
            + vector_steps * per_vector_step
            + updates * update_s
            + fisher;

        // Evaluations: every `eval_every` steps, and after the stage when the plan asks.
        let targets = plan.evaluation_targets(index);
        let evals =
            if plan.eval_every > 0 { (steps / plan.eval_every as f64).floor() } else { 0.0 }
                + f64::from(u8::from(plan.eval_after_stages));
        let mut evaluations_to_cap_s = 0.0;
        if evals > 0.0 {
            for t in targets.iter() {
                let env = evaluation_env(&t.env, plan.eval_episodes);
                let p = probe(&t.game, &env)?;
                lower_bound |= p.episode_steps.is_none();
                let (s, to_cap) = evaluation_s(&p, &env, plan.eval_episodes, act_s);
                seconds += evals * s;
                evaluations_to_cap_s += evals * to_cap;
            }
            random_lengths = true;
        }
        let name = stage.name.clone();
        stages.push(StageTime { name, seconds, random_lengths, lower_bound, evaluations_to_cap_s });
    }
    let (mut zero_shot_s, mut zero_shot_lower_bound, mut zero_shot_to_cap_s) = (0.0, false, 0.0);
    if let Some(e) = &plan.evaluate {
        for game in &e.games {
            let env = evaluation_env(&e.env, e.episodes);
            let p = probe(game, &env)?;
            let (s, to_cap) = evaluation_s(&p, &env, e.episodes, last_act_s);
            zero_shot_s += s;
            zero_shot_to_cap_s += to_cap;
            zero_shot_lower_bound |= p.episode_steps.is_none();
        }
    }
    Ok(TimeEstimate {
        stages,
        zero_shot_s,
        zero_shot_lower_bound,
        zero_shot_to_cap_s,
        measured_in_s: started.elapsed().as_secs_f64(),
    })
}

/// Random actions on the game's vector env for a moment, then on one environment of it until
/// an episode ends (or time is up) for the random policy's episode length: one environment
/// plays an episode several times faster than a vector of them.
fn probe_env(game: &GameSpec, config: &EnvConfig, seed: u64) -> Result<Probe> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let t0 = Instant::now();
    let mut env = env::make(game, config)?;
    let n = env.num_envs();
    let mut frames = env.reset(seed)?.to_vec();
    let make_s = t0.elapsed().as_secs_f64();
    let mut steps = 0usize;
    let t1 = Instant::now();
    while steps < PROBE_MAX_STEPS && (steps < 4 || t1.elapsed().as_secs_f64() < PROBE_SECONDS) {
        let actions: Vec<u32> =
            (0..n).map(|_| rng.random_range(0..game.actions.len() as u32)).collect();
        let step = env.step(&actions)?;
        if frames.len() < 64 * game.obs_shape().bytes() {
            frames.extend_from_slice(step.obs);
        }
        steps += 1;
    }
    let step_s = t1.elapsed().as_secs_f64() / steps as f64;
    drop(env);

    let one = EnvConfig { num_envs: 1, num_threads: 1, ..config.clone() };
    let mut env = env::make(game, &one)?;
    env.reset(seed)?;
    let t2 = Instant::now();
    let (mut episode_steps, mut length_probe_steps) = (None, 0.0);
    while episode_steps.is_none() && t2.elapsed().as_secs_f64() < LENGTH_PROBE_SECONDS {
        let step = env.step(&[rng.random_range(0..game.actions.len() as u32)])?;
        episode_steps = step.finished.first().map(|e| e.steps as f64);
        length_probe_steps += 1.0;
    }
    Ok(Probe { make_s, step_s, num_envs: n, episode_steps, length_probe_steps, frames })
}

/// The agent steps a stage's budget means, and whether they were counted at the probes'
/// episode lengths. Games step together, `n` envs each, so episodes end at sum_g n / len_g per
/// vector step: an episode budget is that many episodes at the lengths' harmonic mean.
fn stage_steps(stage: &StagePlan, probes: &[Probe]) -> (f64, bool) {
    let inverse: f64 = probes.iter().map(|p| 1.0 / length_or_probe(p)).sum();
    let harmonic = (inverse > 0.0).then(|| probes.len() as f64 / inverse);
    (stage.agent_steps(harmonic).unwrap_or(0.0), stage.budget_in_episodes())
}

/// The random policy's episode length, or the steps one env played when none ended in time
/// (a lower bound).
fn length_or_probe(p: &Probe) -> f64 {
    p.episode_steps.unwrap_or(p.length_probe_steps).max(1.0)
}

/// An evaluation's environments: no more than its episodes, as `evaluation::evaluate` runs.
fn evaluation_env(env: &EnvConfig, episodes: usize) -> EnvConfig {
    EnvConfig { num_envs: env.num_envs.clamp(1, episodes.max(1)), ..env.clone() }
}

/// An evaluation of `episodes` episodes on `env` (see [`evaluation_env`]), each of its envs
/// playing its share in turn: its seconds at random play's episode length, and how many more
/// if every episode lasted to the frame cap.
fn evaluation_s(p: &Probe, env: &EnvConfig, episodes: usize, act_s: f64) -> (f64, f64) {
    let n = env.num_envs;
    let cap = env.max_episode_frames as f64 / env.frame_skip.max(1) as f64;
    let length = length_or_probe(p).min(cap);
    let rounds = episodes.div_ceil(n) as f64;
    let per_step = rounds * (p.step_s(n) + act_s);
    (p.make_s + length * per_step, (cap - length).max(0.0) * per_step)
}

/// One greedy action for a stage's environments and one update at its batch size, on a fresh
/// network of the stage's shape, learning from `frames`.
fn time_learner(
    plan: &Plan,
    index: usize,
    frames: &[u8],
    device: &burn::prelude::Device,
) -> Result<(f64, f64)> {
    let stage = &plan.stages[index];
    let net = plan.stage_network(index);
    let mut agent = Agent::new(net, stage.dqn.clone(), device, plan.seed);
    let heads: Vec<GameHead> =
        stage.games.iter().map(|g| GameHead::new(g, agent.num_actions())).collect::<Result<_>>()?;
    let n = stage.env.num_envs.max(1);
    let shape = stage.games[0].obs_shape();
    let bytes = shape.bytes();
    let available = frames.len() / bytes;
    let obs: Vec<u8> =
        (0..n).flat_map(|i| frames[(i % available) * bytes..][..bytes].iter().copied()).collect();
    let _ = agent.act(&obs, &heads[0], 0.0);
    let act_s = median(
        (0..3)
            .map(|_| {
                let t = Instant::now();
                let _ = agent.act(&obs, &heads[0], 0.0);
                t.elapsed().as_secs_f64()
            })
            .collect(),
    );

    let dqn = &stage.dqn;
    let mut replay = Replay::new(
        shape,
        dqn.batch_size.max(available) * 2,
        &[0],
        dqn.prioritized,
        dqn.priority_alpha,
        dqn.gamma,
        dqn.n_step,
    );
    let mut rng = rand_pcg::Pcg64::seed_from_u64(plan.seed);
    replay.push_start(0, &frames[..bytes]);
    while replay.len() < dqn.batch_size + dqn.n_step + 1 {
        for f in frames.chunks_exact(bytes) {
            let action = rng.random_range(0..heads[0].num_actions()) as u8;
            replay.push_step(0, f, action, rng.random_range(-1.0..=1.0), false);
        }
    }
    let mut updates = Vec::with_capacity(TIMED_UPDATES);
    for k in 0..=TIMED_UPDATES {
        let Some(batch) = replay.sample(dqn.batch_size, 0.4, &mut rng) else { break };
        let t = Instant::now();
        let _ = agent.update(&batch, &heads);
        if k > 0 {
            updates.push(t.elapsed().as_secs_f64());
        }
    }
    Ok((act_s, median(updates)))
}

/// The middle value (0 for none): one slow timing, another process's moment, does not count.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn probe(step_s: f64, num_envs: usize, episode_steps: Option<f64>) -> Probe {
        Probe {
            make_s: 0.5,
            step_s,
            num_envs,
            episode_steps,
            length_probe_steps: 300.0,
            frames: Vec::new(),
        }
    }

    #[test]
    fn episode_budgets_count_games_stepping_together() {
        let plan = crate::curriculum::parse(
            "name = \"t\"\n[env]\nnum_envs = 4\n[[stage]]\nname = \"s\"\ngames = [\"ToyCatch\", \"ToyDodge\"]\nschedule = \"interleaved\"\nbudget = { episodes = 30 }\n",
            std::path::Path::new("t.toml"),
            1.0,
        )
        .unwrap();
        let stage = &plan.stages[0];
        // Lengths 100 and 200 with 4 envs each: 4/100 + 4/200 = 0.06 episodes a vector step,
        // 500 vector steps for 30 episodes, 8 agent steps each.
        let (steps, random) =
            stage_steps(stage, &[probe(0.01, 4, Some(100.0)), probe(0.01, 4, Some(200.0))]);
        assert!(random);
        assert!((steps - 4000.0).abs() < 1e-6, "{steps}");
        // Fewer episodes than environments: each of the 8 plays about one episode first.
        let mut one = stage.clone();
        one.budget.episodes = Some(1);
        let (steps, _) =
            stage_steps(&one, &[probe(0.01, 4, Some(100.0)), probe(0.01, 4, Some(200.0))]);
        assert!((steps - 8.0 * 400.0 / 3.0).abs() < 1e-6, "{steps}");
        // None ended within the probe: counted at the steps played, a lower bound.
        let (short, _) = stage_steps(stage, &[probe(0.01, 4, None), probe(0.01, 4, None)]);
        assert!((short - 30.0 / (8.0 / 300.0) * 8.0).abs() < 1e-6, "{short}");
    }

    #[test]
    fn evaluations_play_their_share_per_env_capped_in_frames() {
        let env = EnvConfig {
            num_envs: 8,
            frame_skip: 4,
            max_episode_frames: 2_000,
            ..Default::default()
        };
        let env = evaluation_env(&env, 3);
        assert_eq!(env.num_envs, 3, "no more envs than episodes");
        // A vector step of 3 envs from a probe of 6: half of 0.02 s. One round of 500 steps
        // (the 2,000-frame cap beats the random length of 900), acting 0.001 s a step.
        let (s, to_cap) = evaluation_s(&probe(0.02, 6, Some(900.0)), &env, 3, 0.001);
        assert!((s - (0.5 + 500.0 * (0.01 + 0.001))).abs() < 1e-9, "{s}");
        assert_eq!(to_cap, 0.0, "at the cap already");
        // A random episode of 100 steps: 400 steps more to the cap, at the same cost a step.
        let (s, to_cap) = evaluation_s(&probe(0.02, 6, Some(100.0)), &env, 3, 0.001);
        assert!((s - (0.5 + 100.0 * 0.011)).abs() < 1e-9, "{s}");
        assert!((to_cap - 400.0 * 0.011).abs() < 1e-9, "{to_cap}");
        assert_eq!(human_duration(45.0), "45 s");
        assert_eq!(human_duration(600.0), "10 min");
        assert_eq!(human_duration(3.0 * 3600.0), "3.0 h");
    }

    #[test]
    fn the_summary_says_what_evaluations_to_their_cap_would_cost() {
        let stage = |evaluations_to_cap_s| StageTime {
            name: "shooters".into(),
            seconds: 100.0,
            random_lengths: true,
            lower_bound: false,
            evaluations_to_cap_s,
        };
        let mut e = TimeEstimate {
            stages: vec![stage(500.0)],
            zero_shot_s: 20.0,
            zero_shot_lower_bound: false,
            zero_shot_to_cap_s: 100.0,
            measured_in_s: 7.0,
        };
        assert_eq!(e.to_cap_s(), 720.0);
        let text = e.summary(1);
        assert!(
            text.contains("time: about 2 min on this machine (shooters 2 min, zero-shot 20 s"),
            "{text}"
        );
        assert!(
            text.contains("up to 12 min if every evaluation episode plays to its frame cap"),
            "{text}"
        );
        // Close to the estimate: no second figure.
        e.stages = vec![stage(10.0)];
        e.zero_shot_to_cap_s = 0.0;
        assert!(!e.summary(1).contains("up to"), "{}", e.summary(1));
    }
}
