//! The plan: a curriculum resolved into the work it describes, every value checked. Training,
//! evaluation and reports read a plan, never the file.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::{Budget, OnHeadMismatch, PartInit};
use crate::agent::{DqnConfig, LearnerKind};
use crate::env::{EnvConfig, GameSpec};
use crate::model::QNetworkConfig;

/// Where a stage's network comes from, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Source {
    Fresh,
    /// An earlier stage of this plan (index).
    Stage(usize),
    Checkpoint(PathBuf),
}

/// A game as evaluations play it: the flavour (mode, difficulty) and settings of the first
/// stage that trains it, or of `[evaluate]` for a held-out game.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalTarget {
    /// The game's name, with its mode and difficulty where they are not the default:
    /// `Breakout`, `Breakout (mode 4)`.
    pub label: String,
    pub game: GameSpec,
    pub env: EnvConfig,
    /// Whether a stage trains it (false: held out).
    pub trained: bool,
}

impl EvalTarget {
    pub fn new(game: &GameSpec, env: &EnvConfig, trained: bool) -> Self {
        Self { label: env.label(&game.name), game: game.clone(), env: env.clone(), trained }
    }
}

/// An earlier game a stage rehearses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RehearsedGame {
    /// As an evaluation labels it: the name, with mode and difficulty where not the default.
    pub label: String,
    pub game: GameSpec,
    /// The stage whose memory of it is kept: the last one before that trains it.
    pub from_stage: usize,
    /// Its environments there (one replay stream each).
    pub num_envs: usize,
}

/// Replay of earlier games in a stage's batches, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rehearsal {
    pub games: Vec<RehearsedGame>,
    /// Transitions of every batch drawn from the kept memories (the rest from the stage's
    /// own games), split evenly between them.
    pub batch: usize,
    pub share: f32,
    /// Transitions kept of each game.
    pub capacity: usize,
}

/// A validated stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StagePlan {
    pub name: String,
    pub games: Vec<GameSpec>,
    /// Batch share per game (sums to 1).
    pub weights: Vec<f32>,
    pub budget: Budget,
    pub env: EnvConfig,
    pub dqn: DqnConfig,
    pub source: Source,
    pub import_encoder: Option<PathBuf>,
    pub encoder: PartInit,
    pub head: PartInit,
    /// Convolutions that get no gradient.
    pub freeze_layers: usize,
    pub on_head_mismatch: OnHeadMismatch,
    #[serde(default)]
    pub rehearse: Option<Rehearsal>,
}

impl StagePlan {
    /// The agent steps its budget means: frames over the frame skip, steps as they are,
    /// episodes at `episode_steps` agent steps each (None when that is not known yet). Every
    /// environment starts an episode at once, so a budget of fewer episodes than environments
    /// still plays about one episode's length on each of them: `max(episodes, envs)` lengths.
    pub fn agent_steps(&self, episode_steps: Option<f64>) -> Option<f64> {
        let b = &self.budget;
        let envs = (self.env.num_envs * self.games.len()) as f64;
        match (b.frames, b.steps, b.episodes) {
            (Some(f), _, _) => Some(f as f64 / self.env.frame_skip.max(1) as f64),
            (_, Some(steps), _) => Some(steps as f64),
            (_, _, Some(e)) => episode_steps.map(|l| (e as f64).max(envs) * l),
            _ => None,
        }
    }

    /// The agent steps its budget must reach for elastic weight consolidation's Fisher estimate
    /// (batches of the stage's own memory at its end: every game's share of the steps must
    /// hold a batch, and each environment's first frame is no transition); None without EWC.
    pub fn ewc_min_steps(&self) -> Option<u64> {
        self.dqn.ewc.as_ref()?;
        let games = self.games.len() as u64;
        Some(games * (self.dqn.batch_size as u64 + self.env.num_envs as u64))
    }

    /// Whether it loads nothing (the baseline transfer is measured against).
    pub fn is_scratch(&self) -> bool {
        self.source == Source::Fresh && self.import_encoder.is_none()
    }

    /// `30000 steps`, `500 episodes`, `1000000 frames`.
    pub fn budget_text(&self) -> String {
        match (self.budget.frames, self.budget.steps, self.budget.episodes) {
            (Some(f), _, _) => format!("{f} frames"),
            (_, Some(n), _) => format!("{n} steps"),
            (_, _, Some(e)) => format!("{e} episodes"),
            _ => "?".into(),
        }
    }

    /// What it loads and freezes: `encoder load+freeze, head fresh`.
    pub fn init_text(&self) -> String {
        let part = |p: PartInit| match p {
            PartInit::Fresh => "fresh",
            PartInit::Load => "load",
            PartInit::LoadFreeze => "load+freeze",
        };
        let freeze = if self.freeze_layers > 0 && self.freeze_layers < 3 {
            format!(" (first {} conv frozen)", self.freeze_layers)
        } else {
            String::new()
        };
        format!("encoder {}{freeze}, head {}", part(self.encoder), part(self.head))
    }

    /// Whether its budget counts episodes (so its length in steps depends on the play).
    pub fn budget_in_episodes(&self) -> bool {
        let b = &self.budget;
        b.frames.is_none() && b.steps.is_none() && b.episodes.is_some()
    }
}

/// Zero-shot evaluation after training, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluatePlan {
    pub games: Vec<GameSpec>,
    pub episodes: usize,
    pub epsilon: f32,
    pub env: EnvConfig,
}

/// A curriculum validated into the work it describes. Nothing is trained or written until a
/// plan exists.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub name: String,
    pub seed: u64,
    pub device: String,
    pub network: QNetworkConfig,
    pub checkpoint_every: u64,
    pub save_replay: bool,
    /// Evaluations during training: every this many agent steps (0: none).
    pub eval_every: u64,
    pub eval_episodes: usize,
    pub eval_epsilon: f32,
    /// Evaluation episodes end after this many frames (plans from before the key: the
    /// training cap, 108,000).
    #[serde(default = "uncapped_evaluations")]
    pub eval_max_frames: u32,
    /// What every evaluation plays when the plan evaluates all games (the evaluation matrix's
    /// columns, in curriculum order, then the held-out games); empty: each stage's own games.
    #[serde(default)]
    pub eval_targets: Vec<EvalTarget>,
    /// Evaluate on `eval_targets` after every stage (the matrix's rows).
    #[serde(default)]
    pub eval_after_stages: bool,
    pub stages: Vec<StagePlan>,
    pub evaluate: Option<EvaluatePlan>,
    /// The file it came from.
    pub source_file: Option<PathBuf>,
}

/// Evaluation episodes' frame cap unless a curriculum sets `eval_max_frames`: five minutes of
/// play (18,000 frames), as Nature DQN evaluated.
pub const EVAL_MAX_FRAMES: u32 = 18_000;

fn uncapped_evaluations() -> u32 {
    108_000
}

/// What [`Plan::quick_look`] sets: a look at the whole pipeline in minutes on a 2-core CPU.
pub mod quick {
    /// Budgets are multiplied by this (with `--quick` and no `--scale`): one episode a game
    /// for the paper's 500-episode stages.
    pub const SCALE: f64 = 0.001;
    /// Environments per game.
    pub const NUM_ENVS: usize = 2;
    /// Transitions per update, at most.
    pub const BATCH_SIZE: usize = 32;
    /// One update per this many agent steps, at least (the paper: one per step).
    pub const UPDATE_EVERY: u32 = 32;
    /// Episodes per game of every evaluation during training, and of the zero-shot one.
    pub const EVAL_EPISODES: usize = 1;
    pub const ZERO_SHOT_EPISODES: usize = 2;
    /// Evaluation episodes end after this many emulator frames at most (5 minutes of play,
    /// whatever `eval_max_frames` says): a barely trained agent can survive DemonAttack for the
    /// full 30 minutes (108,000 frames, 90 s of emulation on 2 cores) without scoring.
    pub const EVAL_MAX_FRAMES: u32 = super::EVAL_MAX_FRAMES;
}

impl Plan {
    /// Caps the environment threads of every stage and evaluation at `threads` (a sweep
    /// run's share of the cores; 0 in a plan means one per core).
    pub fn limit_threads(&mut self, threads: usize) {
        let threads = threads.max(1);
        let cap = |env: &mut EnvConfig| {
            if env.num_threads == 0 || env.num_threads > threads {
                env.num_threads = threads;
            }
        };
        self.stages.iter_mut().for_each(|s| cap(&mut s.env));
        self.eval_targets.iter_mut().for_each(|t| cap(&mut t.env));
        if let Some(e) = &mut self.evaluate {
            cap(&mut e.env);
        }
    }

    /// Ends every evaluation's episodes at `max_frames` at most: the evaluation matrix's
    /// targets, `[evaluate]`'s environments and `eval_max_frames` (a stage's own games).
    pub fn cap_evaluations(&mut self, max_frames: u32) {
        let cap = |env: &mut EnvConfig| {
            env.max_episode_frames = env.max_episode_frames.min(max_frames);
        };
        self.eval_max_frames = self.eval_max_frames.min(max_frames);
        self.eval_targets.iter_mut().for_each(|t| cap(&mut t.env));
        if let Some(e) = &mut self.evaluate {
            cap(&mut e.env);
        }
    }

    /// Shrinks the plan's per-step work for a quick look at the whole pipeline (budgets are
    /// scaled separately): fewer environments, smaller and rarer updates, one evaluation
    /// episode per game. Learning is not meant to show.
    pub fn quick_look(&mut self) {
        for s in &mut self.stages {
            s.env.num_envs = s.env.num_envs.min(quick::NUM_ENVS);
            s.dqn.batch_size = s.dqn.batch_size.min(quick::BATCH_SIZE);
            s.dqn.update_every = s.dqn.update_every.max(quick::UPDATE_EVERY);
            // A quick look still consolidates: enough steps for one Fisher batch.
            if let Some(need) = s.ewc_min_steps() {
                let skip = u64::from(s.env.frame_skip.max(1));
                let b = &mut s.budget;
                if let Some(f) = &mut b.frames {
                    *f = (*f).max(need * skip);
                } else if let Some(steps) = &mut b.steps {
                    *steps = (*steps).max(need);
                }
            }
        }
        for t in &mut self.eval_targets {
            t.env.num_envs = t.env.num_envs.min(quick::NUM_ENVS);
        }
        self.eval_episodes = quick::EVAL_EPISODES;
        if let Some(e) = &mut self.evaluate {
            e.episodes = e.episodes.min(quick::ZERO_SHOT_EPISODES);
        }
        self.cap_evaluations(quick::EVAL_MAX_FRAMES);
    }

    /// Refuses (exit 2) what the plan can know will fail after work starts: a stage with
    /// elastic weight consolidation whose budget cannot fill one batch of memory for the
    /// Fisher estimate. Budgets in episodes are checked when the stage ends.
    pub fn check_feasible(&self) -> crate::Result<()> {
        for s in &self.stages {
            let (Some(need), Some(steps)) = (s.ewc_min_steps(), s.agent_steps(None)) else {
                continue;
            };
            if steps < need as f64 {
                let file = self
                    .source_file
                    .as_ref()
                    .map_or(String::new(), |f| format!("{}: ", f.display()));
                return Err(crate::Error::Usage(format!(
                    "{file}stage `{}` has a budget of {steps:.0} agent steps, too few for elastic weight consolidation's Fisher estimate, which samples batches of {} from each game's memory at the stage's end; give it at least {need} steps (or fewer envs, a smaller batch)",
                    s.name, s.dqn.batch_size
                )));
            }
        }
        Ok(())
    }

    /// Stage `index`'s network: the plan's, its head as wide as the stage's first game's
    /// actions unless the plan acts through ALE's canonical 18.
    pub fn stage_network(&self, index: usize) -> QNetworkConfig {
        let canonical = crate::env::NUM_CANONICAL;
        let actions = if self.network.num_actions == canonical {
            canonical
        } else {
            self.stages[index].games[0].actions.len()
        };
        self.network.clone().with_num_actions(actions)
    }

    /// What an evaluation during stage `index` plays: the evaluation matrix's columns, or the
    /// stage's own games when the plan has none.
    pub fn evaluation_targets(&self, index: usize) -> std::borrow::Cow<'_, [EvalTarget]> {
        if !self.eval_targets.is_empty() {
            return std::borrow::Cow::Borrowed(&self.eval_targets);
        }
        let stage = &self.stages[index];
        let env = self.capped(&stage.env);
        stage.games.iter().map(|g| EvalTarget::new(g, &env, true)).collect()
    }

    /// `env` as evaluations play it: episodes end at `eval_max_frames`.
    fn capped(&self, env: &EnvConfig) -> EnvConfig {
        let max_episode_frames = env.max_episode_frames.min(self.eval_max_frames);
        EnvConfig { max_episode_frames, ..env.clone() }
    }

    /// A human summary: stages, games, budgets, what is loaded and frozen.
    pub fn describe(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        // The learners the stages train on (after oneDNN's fallbacks, where it is installed),
        // one name where they agree, and why `auto` kept the host learner where it did.
        let (mut learners, why_host): (Vec<&str>, _) = match crate::agent::device(&self.device) {
            Ok(d) => {
                let kind = |st: &StagePlan| {
                    LearnerKind::from_config(&self.network, &st.dqn, &d).as_it_runs(&self.network)
                };
                let why = self
                    .stages
                    .iter()
                    .find_map(|st| LearnerKind::why_auto_keeps_host(&self.network, &st.dqn, &d));
                (self.stages.iter().map(|st| kind(st).name()).collect(), why)
            }
            Err(_) => (vec!["-"], None),
        };
        learners.dedup();
        let learner = learners.join("/");
        let _ = writeln!(
            s,
            "curriculum `{}`  seed {}  device {}  learner {learner}  encoder {} {}  head {} actions{}",
            self.name,
            self.seed,
            self.device,
            self.network.encoder_kind().name(),
            self.network.channels.map(|c| c.to_string()).join("/"),
            self.network.num_actions,
            if self.network.dueling { ", dueling" } else { "" }
        );
        // Every stage's games start in one column, however long the longest name.
        let name_width = self.stages.iter().map(|st| st.name.len()).max().unwrap_or(0).max(28);
        for (i, st) in self.stages.iter().enumerate() {
            s.push_str(&self.describe_stage(i, st, name_width));
        }
        if let Some(e) = &self.evaluate {
            let games: Vec<&str> = e.games.iter().map(|g| g.name.as_str()).collect();
            let _ = writeln!(
                s,
                "  then zero-shot on {} ({} episodes, epsilon {})",
                games.join(", "),
                e.episodes,
                e.epsilon
            );
        }
        if let Some(why) = why_host {
            let _ = writeln!(s, "  learner auto: {why}");
        }
        s
    }

    /// Where stage `i` starts from: `scratch`, `stage `NAME``, a checkpoint's path or an
    /// imported PyTorch encoder.
    pub fn source_text(&self, i: usize) -> String {
        let st = &self.stages[i];
        match &st.source {
            Source::Fresh => match &st.import_encoder {
                Some(p) => format!("PyTorch encoder {}", p.display()),
                None => "scratch".into(),
            },
            Source::Stage(j) => format!("stage `{}`", self.stages[*j].name),
            Source::Checkpoint(p) => p.display().to_string(),
        }
    }

    /// One stage's lines of [`Plan::describe`]: games, budget, where it starts from, what it
    /// loads and freezes, its envs; EWC and rehearsal when it has them. The name takes
    /// `name_width` columns.
    fn describe_stage(&self, i: usize, st: &StagePlan, name_width: usize) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let games: Vec<String> = st
            .games
            .iter()
            .zip(&st.weights)
            .map(|(g, w)| {
                if st.games.len() > 1 {
                    format!("{} ({:.0}%)", g.name, w * 100.0)
                } else {
                    g.name.clone()
                }
            })
            .collect();
        let (budget, from, init) = (st.budget_text(), self.source_text(i), st.init_text());
        let flavour: String = st.env.flavour().iter().map(|f| format!("  {f}")).collect();
        let _ = writeln!(
            s,
            "  {}. {:<name_width$} {:<40} {:>16}  from {}: {}  envs {} sticky {}{}",
            i + 1,
            st.name,
            games.join(" + "),
            budget,
            from,
            init,
            st.env.num_envs,
            st.env.repeat_action_probability,
            flavour
        );
        if let Some(e) = &st.dqn.ewc {
            let online =
                if e.online { format!(", online with decay {}", e.decay) } else { String::new() };
            let _ = writeln!(
                s,
                "     elastic weight consolidation: lambda {}, Fisher from {} batches at the stage's end{online}",
                e.lambda, e.fisher_batches
            );
        }
        if let Some(r) = &st.rehearse {
            let games: Vec<&str> = r.games.iter().map(|g| g.label.as_str()).collect();
            let _ = writeln!(
                s,
                "     rehearses {}: {} of every {} transitions a batch (newest {} kept of each)",
                games.join(", "),
                r.batch,
                st.dqn.batch_size,
                r.capacity
            );
        }
        s
    }
}
