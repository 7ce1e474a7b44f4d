//! Environments: real Atari games through ale-py's native vector env ([`python::ale`]),
//! MinAtar's games ([`python::minatar`]) and a family of pure-Rust toy games ([`toy`]) behind
//! one batched interface, [`VecEnv`].
//!
//! Atari and toy games emit 84x84 grayscale frames stacked four deep (`[n, 4, 84, 84]` u8);
//! MinAtar games emit their 10x10 object planes, padded to 10 channels (`[n, 10, 10, 10]`, 0 or
//! 255): [`ObsShape`] says which. Every environment takes actions as indices into its game's
//! minimal action set. Autoreset follows ALE's `NextStep` mode: the step after an episode ends
//! returns the next episode's first observation with `reset` set and no reward, and the action
//! sent for that env is ignored.

pub mod actions;
pub mod games;
pub mod minatar;
pub mod python;
pub mod resize;
pub mod spec;
pub mod toy;

use serde::{Deserialize, Serialize};

pub use actions::{ActionSet, NUM_CANONICAL};
pub use spec::{GameKind, GameSpec, ToyGame};

/// Side of a preprocessed frame.
pub const FRAME_SIDE: usize = 84;
/// Pixels in one preprocessed frame.
pub const FRAME_PIXELS: usize = FRAME_SIDE * FRAME_SIDE;
/// Frames stacked into one observation.
pub const STACK: usize = 4;
/// Bytes in one stacked observation.
pub const OBS_BYTES: usize = STACK * FRAME_PIXELS;

/// What one observation is: `stack` frames, each `channels` planes of `side x side` bytes,
/// frame-major (`[stack, channels, side, side]`). The replay memory stores frames once and
/// rebuilds stacks; the network takes `stack * channels` input planes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObsShape {
    pub stack: usize,
    pub channels: usize,
    pub side: usize,
}

impl ObsShape {
    /// Atari and toy games: four 84x84 grayscale frames.
    pub const ATARI: ObsShape = ObsShape { stack: STACK, channels: 1, side: FRAME_SIDE };
    /// MinAtar: one frame of 10 object planes on its 10x10 grid (no frame stacking, as MinAtar's
    /// DQN).
    pub const MINATAR: ObsShape =
        ObsShape { stack: 1, channels: minatar::PLANES, side: minatar::SIDE };

    /// Bytes in one frame.
    pub const fn frame_bytes(self) -> usize {
        self.channels * self.side * self.side
    }
    /// Bytes in one stacked observation.
    pub const fn bytes(self) -> usize {
        self.stack * self.frame_bytes()
    }
    /// Input planes the network sees.
    pub const fn planes(self) -> usize {
        self.stack * self.channels
    }
}

/// How an environment is built: the Machado et al. (2018) protocol knobs plus the game flavour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Parallel environments stepped together.
    pub num_envs: usize,
    /// C++ threads ale-py uses to step them (0: one per core).
    pub num_threads: usize,
    /// Sticky actions: probability that the previous action repeats (ALE v5: 0.25; the paper: 0).
    pub repeat_action_probability: f32,
    /// Game mode (`None`: the game's default). Within-game transfer moves between modes.
    pub mode: Option<u32>,
    /// Game difficulty (`None`: the game's default).
    pub difficulty: Option<u32>,
    /// Emulator frames per agent step; the last two are max-pooled.
    pub frame_skip: u32,
    /// Up to this many no-op steps at the start of each episode.
    pub noop_max: u32,
    /// Press FIRE on reset in games that need it to start.
    pub fire_on_reset: bool,
    /// Learner sees a life loss as terminal (the episode itself goes on).
    pub terminal_on_life_loss: bool,
    /// Episodes are truncated after this many emulator frames.
    pub max_episode_frames: u32,
    /// Act over all 18 ALE actions instead of the game's minimal set.
    pub full_action_space: bool,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            num_envs: 8,
            num_threads: 0,
            repeat_action_probability: 0.25,
            mode: None,
            difficulty: None,
            frame_skip: 4,
            noop_max: 30,
            fire_on_reset: true,
            terminal_on_life_loss: false,
            max_episode_frames: 108_000,
            full_action_space: false,
        }
    }
}

impl EnvConfig {
    /// MinAtar's own protocol: sticky actions with its probability 0.1, one frame an agent step,
    /// no no-op starts, no FIRE to start, no lives.
    pub fn minatar() -> Self {
        Self {
            repeat_action_probability: 0.1,
            frame_skip: 1,
            noop_max: 0,
            fire_on_reset: false,
            ..Self::default()
        }
    }

    /// The defaults for a stage of `games`: MinAtar's protocol when they are MinAtar games,
    /// else ALE's (Machado et al. 2018).
    pub fn defaults_for(games: &[GameSpec]) -> Self {
        if !games.is_empty() && games.iter().all(|g| g.kind == GameKind::MinAtar) {
            Self::minatar()
        } else {
            Self::default()
        }
    }

    /// Keys set to something MinAtar's games do not have (its frame is the agent step).
    pub fn minatar_problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        let unset = |key: &str, want: &str| {
            format!(
                "{key} has no meaning for MinAtar games (one agent step is one frame, no lives, no FIRE to start): leave it unset or {want}"
            )
        };
        if self.frame_skip != 1 {
            p.push(unset("frame_skip", "1"));
        }
        if self.noop_max != 0 {
            p.push(unset("noop_max", "0"));
        }
        if self.fire_on_reset {
            p.push(unset("fire_on_reset", "false"));
        }
        if self.terminal_on_life_loss {
            p.push(unset("terminal_on_life_loss", "false"));
        }
        p
    }

    /// The mode and difficulty where they are set: `["mode 4", "difficulty 1"]`.
    pub fn flavour(&self) -> Vec<String> {
        [self.mode.map(|m| format!("mode {m}")), self.difficulty.map(|d| format!("difficulty {d}"))]
            .into_iter()
            .flatten()
            .collect()
    }

    /// A game played under these settings as evaluations and curves label it: the name, with
    /// the mode and difficulty where they are set (`Breakout (mode 4)`).
    pub fn label(&self, game: &str) -> String {
        let flavour = self.flavour();
        if flavour.is_empty() {
            game.to_string()
        } else {
            format!("{game} ({})", flavour.join(", "))
        }
    }

    /// Problems with the values, each naming its key.
    pub fn problems(&self) -> Vec<String> {
        let mut p = crate::problems::Problems::default();
        p.at_least_one("num_envs", self.num_envs as u64);
        p.unit("repeat_action_probability", self.repeat_action_probability);
        p.at_least_one("frame_skip", self.frame_skip.into());
        p.at_least_one("max_episode_frames", self.max_episode_frames.into());
        p.0
    }
}

/// One finished episode, with its raw (unclipped) game score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEnd {
    pub env: usize,
    pub raw_return: f64,
    pub clipped_return: f64,
    /// Agent steps (decisions) taken in the episode.
    pub steps: u64,
    /// Emulator frames the episode lasted.
    pub frames: u64,
    /// Ended by the frame cap rather than by game over.
    pub truncated: bool,
}

/// What one batched step returned; borrowed from the environment's own buffers.
#[derive(Debug)]
pub struct StepView<'a> {
    /// `[n, 4, 84, 84]` stacked observations after the step (MinAtar: `[n, 10, 10, 10]`).
    pub obs: &'a [u8],
    /// Raw game reward of the step (clip it for learning).
    pub rewards: &'a [f32],
    /// The episode ended by game over.
    pub terminated: &'a [bool],
    /// The episode was cut by the frame cap.
    pub truncated: &'a [bool],
    /// A life was lost this step (the episode may go on).
    pub life_lost: &'a [bool],
    /// The env was reset: `obs` is a new episode's first observation and no transition happened.
    pub reset: &'a [bool],
    /// Episodes that ended this step.
    pub finished: &'a [EpisodeEnd],
}

/// A batch of environments of one game, stepped together.
pub trait VecEnv {
    fn spec(&self) -> &GameSpec;
    fn num_envs(&self) -> usize;
    /// Resets every env (seeded) and returns the first observations ([`GameSpec::obs_shape`]).
    fn reset(&mut self, seed: u64) -> crate::Result<&[u8]>;
    /// Starts a step; `actions` index the game's minimal action set. Lets the caller work while
    /// the emulators run.
    fn send(&mut self, actions: &[u32]) -> crate::Result<()>;
    /// Waits for the step started by [`VecEnv::send`].
    fn recv(&mut self) -> crate::Result<StepView<'_>>;
    /// Env `i`'s current screen as RGB (`width, height, bytes`), for recordings.
    fn rgb_frame(&self, i: usize) -> crate::Result<(usize, usize, Vec<u8>)> {
        let _ = i;
        Err(crate::Error::Invalid(format!("{} cannot show its RGB screen", self.spec().name)))
    }
    /// `send` then `recv`.
    fn step(&mut self, actions: &[u32]) -> crate::Result<StepView<'_>> {
        self.send(actions)?;
        self.recv()
    }
}

/// Builds the environments for a game, toy, MinAtar or Atari.
pub fn make(spec: &GameSpec, config: &EnvConfig) -> crate::Result<Box<dyn VecEnv>> {
    spec.check_flavour(config.mode, config.difficulty)?;
    Ok(match spec.kind {
        GameKind::Toy(game) => Box::new(toy::ToyVecEnv::new(game, spec.clone(), config)),
        GameKind::MinAtar => Box::new(python::MinAtarVecEnv::new(spec, config)?),
        GameKind::Atari if spec.is_default_flavour(config.mode, config.difficulty) => {
            Box::new(python::AleVecEnv::new(spec, config)?)
        }
        GameKind::Atari => Box::new(python::AleFlavourEnv::new(spec, config)?),
    })
}

/// Refuses a batch of actions of the wrong size; returns the largest action index the game
/// has, which each environment clamps to as it copies the actions (no allocation a step).
pub(crate) fn check_actions(actions: &[u32], n: usize, spec: &GameSpec) -> crate::Result<u32> {
    if actions.len() != n {
        return Err(crate::Error::Invalid(format!(
            "{} actions sent to {} environments of {}",
            actions.len(),
            n,
            spec.name
        )));
    }
    Ok(spec.actions.len() as u32 - 1)
}

/// The buffers every environment steps into and lends out as a [`StepView`].
#[derive(Debug, Clone, Default)]
pub(crate) struct StepBuffers {
    pub(crate) obs: Vec<u8>,
    pub(crate) rewards: Vec<f32>,
    pub(crate) terminated: Vec<bool>,
    pub(crate) truncated: Vec<bool>,
    pub(crate) life_lost: Vec<bool>,
    pub(crate) reset_flags: Vec<bool>,
    /// The episode ended last step: the next step resets (ALE's NextStep autoreset).
    pub(crate) needs_reset: Vec<bool>,
    pub(crate) finished: Vec<EpisodeEnd>,
    pub(crate) counters: EpisodeCounters,
}

impl StepBuffers {
    pub(crate) fn new(n: usize) -> Self {
        Self::with_shape(n, ObsShape::ATARI)
    }

    pub(crate) fn with_shape(n: usize, shape: ObsShape) -> Self {
        Self {
            obs: vec![0; n * shape.bytes()],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            life_lost: vec![false; n],
            reset_flags: vec![false; n],
            needs_reset: vec![false; n],
            finished: Vec::new(),
            counters: EpisodeCounters::new(n),
        }
    }

    /// After every environment was reset: no reset pending, fresh episode counters; returns
    /// the first observations.
    pub(crate) fn restarted(&mut self) -> &[u8] {
        self.needs_reset.fill(false);
        self.counters = EpisodeCounters::new(self.rewards.len());
        &self.obs
    }

    pub(crate) fn view(&self) -> StepView<'_> {
        StepView {
            obs: &self.obs,
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            life_lost: &self.life_lost,
            reset: &self.reset_flags,
            finished: &self.finished,
        }
    }
}

/// Per-env episode bookkeeping shared by every environment.
#[derive(Debug, Clone, Default)]
pub(crate) struct EpisodeCounters {
    pub(crate) raw: Vec<f64>,
    pub(crate) clipped: Vec<f64>,
    pub(crate) steps: Vec<u64>,
}

impl EpisodeCounters {
    pub(crate) fn new(n: usize) -> Self {
        Self { raw: vec![0.0; n], clipped: vec![0.0; n], steps: vec![0; n] }
    }
    pub(crate) fn add(&mut self, env: usize, reward: f32) {
        self.raw[env] += reward as f64;
        self.clipped[env] += reward.clamp(-1.0, 1.0) as f64;
        self.steps[env] += 1;
    }
    pub(crate) fn finish(&mut self, env: usize, frames: u64, truncated: bool) -> EpisodeEnd {
        let end = EpisodeEnd {
            env,
            raw_return: self.raw[env],
            clipped_return: self.clipped[env],
            steps: self.steps[env],
            frames,
            truncated,
        };
        self.raw[env] = 0.0;
        self.clipped[env] = 0.0;
        self.steps[env] = 0;
        end
    }
}
