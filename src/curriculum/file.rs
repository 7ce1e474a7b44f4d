//! The curriculum file as written: its schema (serde, unknown keys refused) and the reading of
//! TOML text into it. Nothing here checks values or touches the disk; [`super::resolve`] does
//! the first, [`super::sources`] the second.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::Preset;
use crate::model::EncoderKind;
use crate::{Error, Result};

/// How a stage's games are scheduled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Schedule {
    /// One game after another.
    #[default]
    Sequential,
    /// The stage's games step together and every batch mixes them.
    Interleaved,
}

/// How long a stage trains: exactly one of the three.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Budget {
    /// Emulator frames (agent steps x frame skip).
    pub frames: Option<u64>,
    /// Agent steps (one action of one environment).
    pub steps: Option<u64>,
    /// Finished episodes (the paper counts these).
    pub episodes: Option<u64>,
}

/// Where a part of the network comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum PartInit {
    #[default]
    #[serde(rename = "fresh")]
    Fresh,
    #[serde(rename = "load")]
    Load,
    #[serde(rename = "load+freeze")]
    LoadFreeze,
}

/// What a head does when the source head's action count does not fit the stage's games.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OnHeadMismatch {
    /// Start a fresh head of the right size.
    #[default]
    Reinit,
    Error,
}

/// How a stage's network starts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct InitFile {
    /// `"previous"`, `"stage:NAME"`, or a checkpoint path (relative to the curriculum file).
    pub from: Option<String>,
    /// A PyTorch Nature-CNN encoder (safetensors) to load instead of a uga checkpoint's.
    pub import_encoder: Option<String>,
    #[serde(default)]
    pub encoder: PartInit,
    #[serde(default)]
    pub head: PartInit,
    /// Freeze only the first k convolutions of a loaded encoder (1..=3).
    pub freeze_layers: Option<usize>,
    #[serde(default)]
    pub on_head_mismatch: OnHeadMismatch,
}

/// One `[[stage]]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageFile {
    pub name: Option<String>,
    pub games: Vec<String>,
    /// Interleaved: share of each game in every batch (default equal).
    pub weights: Option<Vec<f32>>,
    pub schedule: Option<Schedule>,
    pub budget: Budget,
    #[serde(default)]
    pub init: InitFile,
    /// Overrides of the curriculum's `[env]` for this stage (mode, difficulty, sticky actions...).
    pub env: Option<toml::Table>,
    /// Overrides of the curriculum's `[agent]` for this stage.
    pub agent: Option<toml::Table>,
    /// Replay of earlier games' memories in every batch, against forgetting.
    pub rehearse: Option<RehearseFile>,
}

/// `rehearse = { games = "previous", share = 0.25, capacity = 50000 }`: each batch of the stage
/// draws `share` of its transitions from memories kept of games trained before it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RehearseFile {
    /// `"previous"` (every game an earlier stage trained) or a list of such games.
    #[serde(default = "previous_games")]
    pub games: RehearseGames,
    /// Share of every batch drawn from the kept memories, split evenly between their games.
    pub share: f32,
    /// Transitions kept of each earlier game: the newest, when the stage training it ends.
    pub capacity: usize,
}

/// Which earlier games a stage rehearses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RehearseGames {
    /// `"previous"`.
    Word(String),
    List(Vec<String>),
}

fn previous_games() -> RehearseGames {
    RehearseGames::Word("previous".into())
}

/// The `[evaluate]` table: zero-shot evaluation on held-out games after training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluateFile {
    pub games: Vec<String>,
    pub episodes: usize,
    pub epsilon: f32,
    pub env: Option<toml::Table>,
}

impl Default for EvaluateFile {
    fn default() -> Self {
        Self { games: Vec::new(), episodes: 10, epsilon: 0.05, env: None }
    }
}

/// The network's shape as the file gives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkFile {
    /// `"canonical"`: one 18-action head with per-game legal masks; `"minimal"`: a head over
    /// the first game's minimal action set.
    pub head: HeadKind,
    /// `"nature"` (the paper's CNN), `"impala"` (IMPALA's residual encoder) or `"minatar"`
    /// (MinAtar's DQN, for MinAtar's games).
    pub encoder: EncoderKind,
    /// Output channels of the encoder's three layers; unset: the encoder's own
    /// ([32, 64, 64] Nature, [16, 32, 32] IMPALA, [16, 0, 0] MinAtar's one convolution).
    pub channels: Option<[usize; 3]>,
    /// Width of the head's hidden layer; unset: the encoder's own (512, MinAtar's 128).
    pub hidden: Option<usize>,
    pub dueling: bool,
    pub frame_difference: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum HeadKind {
    #[default]
    Canonical,
    Minimal,
}

impl Default for NetworkFile {
    fn default() -> Self {
        Self {
            head: HeadKind::Canonical,
            encoder: EncoderKind::Nature,
            channels: None,
            hidden: None,
            dueling: false,
            frame_difference: false,
        }
    }
}

/// Which games an evaluation during training plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalGames {
    /// The stage's own games, every `eval_every` agent steps.
    Stage,
    /// Every game of the curriculum (trained before, now, or later) and the `[evaluate]`
    /// games, after every stage and every `eval_every` agent steps.
    All,
}

/// A curriculum file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurriculumFile {
    pub name: Option<String>,
    pub description: Option<String>,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub schedule: Schedule,
    #[serde(default)]
    pub preset: Preset,
    /// `flex` (CPU, default), or `cuda` / `wgpu` when built with those features.
    pub device: Option<String>,
    /// Checkpoint every this many agent steps within a stage (0: only at stage ends).
    #[serde(default)]
    pub checkpoint_every: u64,
    /// Save the replay memory with every checkpoint, so a resume continues exactly.
    #[serde(default)]
    pub save_replay: bool,
    /// Evaluate on the stage's games every this many agent steps (0: never), logged as `eval`.
    #[serde(default)]
    pub eval_every: u64,
    /// Episodes per evaluation during training.
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    /// Epsilon of evaluations during training.
    #[serde(default = "default_eval_epsilon")]
    pub eval_epsilon: f32,
    /// Every evaluation's episodes (during training, the matrix, zero-shot) end after this
    /// many emulator frames: 18,000 (five minutes of play, Nature DQN's evaluation) unless
    /// set. An agent that neither scores nor loses would otherwise play to the training cap.
    #[serde(default = "default_eval_max_frames")]
    pub eval_max_frames: u32,
    /// Which games evaluations play: `all` (every game of the curriculum and the held-out
    /// ones, after every stage too: the evaluation matrix) or `stage` (the stage's own games,
    /// only every `eval_every`). Default: `all` for curricula of more than one stage.
    pub eval_games: Option<EvalGames>,
    pub agent: Option<toml::Table>,
    #[serde(default)]
    pub network: NetworkFile,
    pub env: Option<toml::Table>,
    #[serde(rename = "stage", default)]
    pub stages: Vec<StageFile>,
    pub evaluate: Option<EvaluateFile>,
}

fn default_eval_episodes() -> usize {
    8
}
fn default_eval_epsilon() -> f32 {
    0.05
}

fn default_eval_max_frames() -> u32 {
    crate::curriculum::EVAL_MAX_FRAMES
}

/// Parses curriculum text into the file's schema; errors name `path`, the line and the text
/// there.
pub fn read(source: &str, path: &Path) -> Result<CurriculumFile> {
    toml::from_str(source).map_err(|e| {
        let (location, at) = match e.span() {
            Some(s) => {
                let line = source[..s.start].matches('\n').count() + 1;
                let text = source.lines().nth(line - 1).unwrap_or("").trim();
                (
                    format!(":{line}"),
                    if text.is_empty() { String::new() } else { format!(" (at `{text}`)") },
                )
            }
            None => (String::new(), String::new()),
        };
        Error::Config {
            path: path.to_path_buf(),
            location,
            message: format!("{}{at}", e.message().trim()),
        }
    })
}

/// Applies a TOML table of overrides onto a serde struct, refusing unknown keys; an error names
/// the key at fault.
pub(super) fn overlay<T: Clone + Serialize + for<'de> Deserialize<'de>>(
    base: &T,
    over: Option<&toml::Table>,
    table: &str,
) -> std::result::Result<T, String> {
    let Some(over) = over else { return Ok(base.clone()) };
    let base = toml::Table::try_from(base).map_err(|e| e.to_string())?;
    let merge = |keys: &mut dyn Iterator<Item = (&String, &toml::Value)>| {
        let mut merged = base.clone();
        for (k, v) in keys {
            merged.insert(k.clone(), v.clone());
        }
        toml::Value::Table(merged).try_into::<T>()
    };
    merge(&mut over.iter()).map_err(|e| {
        // Name the first key that fails on its own (serde's message says what, not where).
        match over.iter().find(|kv| merge(&mut std::iter::once(*kv)).is_err()) {
            Some((k, _)) if !e.message().contains(&format!("`{k}`")) => {
                format!("[{table}] {k}: {}", e.message())
            }
            _ => format!("[{table}]: {}", e.message()),
        }
    })
}
