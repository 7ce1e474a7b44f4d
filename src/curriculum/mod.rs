//! Curricula: one TOML format for multi-game training and every transfer mode, validated into a
//! [`Plan`] before any work starts. [`run`] trains a plan.
//!
//! A curriculum is a list of stages. A stage trains on one game, or on several stepped
//! together (`schedule = "interleaved"`, each batch mixing them by `weights`); with
//! `schedule = "sequential"` a stage listing several games runs them one after another. Each
//! stage starts its network fresh, from the previous stage, from another stage or from a
//! checkpoint file, and chooses per part what to load and what to freeze: within-game and
//! cross-game transfer are stages whose `init` says so. docs/curricula.md documents every key.

pub mod run;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::agent::{DqnConfig, Preset};
use crate::env::{EnvConfig, GameSpec, games};
use crate::model::QNetworkConfig;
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
    pub channels: [usize; 3],
    pub hidden: usize,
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
        let n = QNetworkConfig::new();
        Self { head: HeadKind::Canonical, channels: n.channels, hidden: n.hidden, dueling: false, frame_difference: false }
    }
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

/// Where a stage's network comes from, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Source {
    Fresh,
    /// An earlier stage of this plan (index).
    Stage(usize),
    Checkpoint(PathBuf),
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
    pub stages: Vec<StagePlan>,
    pub evaluate: Option<EvaluatePlan>,
    /// The file it came from.
    pub source_file: Option<PathBuf>,
}

/// Locates a key or value in the source for error messages: `:LINE`.
fn line_of(source: &str, needles: &[&str]) -> String {
    for needle in needles {
        if let Some(pos) = source.find(needle) {
            return format!(":{}", source[..pos].lines().count().max(1));
        }
    }
    String::new()
}

struct Ctx<'a> {
    path: &'a Path,
    source: &'a str,
}

impl Ctx<'_> {
    fn err(&self, needles: &[&str], message: impl Into<String>) -> Error {
        Error::Config { path: self.path.to_path_buf(), location: line_of(self.source, needles), message: message.into() }
    }
}

/// Applies a TOML table of overrides onto a serde struct, refusing unknown keys.
fn overlay<T: Serialize + for<'de> Deserialize<'de>>(base: &T, over: Option<&toml::Table>, table: &str) -> std::result::Result<T, String> {
    let Some(over) = over else { return Ok(serde_json::from_value(serde_json::to_value(base).unwrap()).unwrap()) };
    let mut merged = toml::Table::try_from(base).map_err(|e| e.to_string())?;
    for (k, v) in over {
        merged.insert(k.clone(), v.clone());
    }
    toml::Value::Table(merged).try_into().map_err(|e: toml::de::Error| format!("[{table}]: {}", e.message()))
}

/// Reads and validates a curriculum file. `scale` multiplies every budget.
pub fn load(path: &Path, scale: f64) -> Result<Plan> {
    load_with(path, scale, &[])
}

/// [`load`] with `KEY=VALUE` overrides applied to the file first (`agent.batch_size=32`,
/// `env.num_envs=2`, `stage.*.budget.episodes=1`; `*` means every stage). Values are TOML
/// (`true`, `3`, `"text"`); a bare word is taken as a string.
pub fn load_with(path: &Path, scale: f64, overrides: &[String]) -> Result<Plan> {
    let source = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    if overrides.is_empty() {
        return parse(&source, path, scale);
    }
    let mut doc: toml::Table = toml::from_str(&source).map_err(|e| Error::Config {
        path: path.to_path_buf(),
        location: String::new(),
        message: e.message().to_string(),
    })?;
    for o in overrides {
        apply_override(&mut doc, o).map_err(|m| Error::Config { path: path.to_path_buf(), location: String::new(), message: format!("--set {o}: {m}") })?;
    }
    parse(&toml::to_string(&doc).expect("a TOML table serializes"), path, scale)
}

fn apply_override(doc: &mut toml::Table, spec: &str) -> std::result::Result<(), String> {
    let (key, value) = spec.split_once('=').ok_or("expected KEY=VALUE")?;
    let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let parts: Vec<&str> = key.trim().split('.').collect();
    fn set(table: &mut toml::Table, parts: &[&str], value: &toml::Value) -> std::result::Result<(), String> {
        let (head, rest) = parts.split_first().ok_or("empty key")?;
        if rest.is_empty() {
            table.insert(head.to_string(), value.clone());
            return Ok(());
        }
        let entry = table.entry(head.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match entry {
            toml::Value::Table(t) => set(t, rest, value),
            toml::Value::Array(items) => {
                let (sel, rest) = rest.split_first().ok_or("an array needs an index or *")?;
                let picked: Vec<usize> = if *sel == "*" {
                    (0..items.len()).collect()
                } else {
                    vec![sel.parse::<usize>().map_err(|_| format!("`{sel}` is not an index or *"))?]
                };
                for i in picked {
                    match items.get_mut(i) {
                        Some(toml::Value::Table(t)) => set(t, rest, value)?,
                        _ => return Err(format!("`{head}` has no table at {i}")),
                    }
                }
                Ok(())
            }
            _ => Err(format!("`{head}` is not a table")),
        }
    }
    set(doc, &parts, &value)
}

/// Validates curriculum text (errors name `path`).
pub fn parse(source: &str, path: &Path, scale: f64) -> Result<Plan> {
    let ctx = Ctx { path, source };
    let file: CurriculumFile = toml::from_str(source).map_err(|e| {
        let (location, at) = match e.span() {
            Some(s) => {
                let line = source[..s.start].matches('\n').count() + 1;
                let text = source.lines().nth(line - 1).unwrap_or("").trim();
                (format!(":{line}"), if text.is_empty() { String::new() } else { format!(" (at `{text}`)") })
            }
            None => (String::new(), String::new()),
        };
        Error::Config { path: path.to_path_buf(), location, message: format!("{}{at}", e.message().trim()) }
    })?;
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(ctx.err(&[], format!("--scale must be a positive number, not {scale}")));
    }
    if file.stages.is_empty() {
        return Err(ctx.err(&[], "a curriculum needs at least one [[stage]] with games and a budget"));
    }
    let base_dqn = overlay(&DqnConfig::preset(file.preset), file.agent.as_ref(), "agent").map_err(|m| ctx.err(&["[agent]"], m))?;
    let base_env = overlay(&EnvConfig::default(), file.env.as_ref(), "env").map_err(|m| ctx.err(&["[env]"], m))?;
    let device = file.device.clone().unwrap_or_else(|| "flex".into());
    crate::agent::device(&device).map_err(|e| ctx.err(&["device"], e.to_string()))?;
    let dir = path.parent().unwrap_or(Path::new("."));

    let resolve_game = |name: &str| games::resolve(name).map_err(|e| ctx.err(&[&format!("\"{name}\"")], e.to_string()));

    let mut stages: Vec<StagePlan> = Vec::new();
    for (si, st) in file.stages.iter().enumerate() {
        let label = st.name.clone().unwrap_or_else(|| format!("stage {}", si + 1));
        let here = |m: String| ctx.err(&[&format!("name = \"{label}\"")], format!("[[stage]] `{label}`: {m}"));
        if st.games.is_empty() {
            return Err(here("`games` is empty; list at least one game".into()));
        }
        let specs: Vec<GameSpec> = st.games.iter().map(|g| resolve_game(g)).collect::<Result<_>>()?;
        let dqn = overlay(&base_dqn, st.agent.as_ref(), "stage.agent").map_err(here)?;
        if let Some(p) = dqn.problems().first() {
            return Err(ctx.err(&["[agent]", "agent"], format!("`{label}`: {p}")));
        }
        let env = overlay(&base_env, st.env.as_ref(), "stage.env").map_err(here)?;
        if env.num_envs == 0 {
            return Err(here("env.num_envs must be at least 1".into()));
        }
        for s in &specs {
            s.check_flavour(env.mode, env.difficulty).map_err(|e| here(e.to_string()))?;
        }
        let set = [st.budget.frames, st.budget.steps, st.budget.episodes].iter().filter(|b| b.is_some()).count();
        if set != 1 {
            return Err(here("`budget` needs exactly one of frames, steps or episodes, e.g. budget = { episodes = 500 }".into()));
        }
        if [st.budget.frames, st.budget.steps, st.budget.episodes].contains(&Some(0)) {
            return Err(here("a budget must be positive".into()));
        }
        let budget = Budget {
            frames: st.budget.frames.map(|b| ((b as f64 * scale).ceil() as u64).max(1)),
            steps: st.budget.steps.map(|b| ((b as f64 * scale).ceil() as u64).max(1)),
            episodes: st.budget.episodes.map(|b| ((b as f64 * scale).ceil() as u64).max(1)),
        };
        let weights = match &st.weights {
            None => vec![1.0 / specs.len() as f32; specs.len()],
            Some(w) if w.len() != specs.len() || w.iter().any(|&x| x.is_nan() || x <= 0.0) => {
                return Err(here(format!("`weights` needs one positive number per game ({} games)", specs.len())));
            }
            Some(w) => {
                let s: f32 = w.iter().sum();
                w.iter().map(|x| x / s).collect()
            }
        };
        let init = &st.init;
        let source = match init.from.as_deref() {
            None => Source::Fresh,
            Some("previous") if si == 0 => return Err(here("`init.from = \"previous\"` in the first stage: there is no previous stage".into())),
            Some("previous") => Source::Stage(stages.len() - 1),
            Some(s) if s.starts_with("stage:") => {
                let want = &s["stage:".len()..];
                match stages.iter().position(|p| p.name == want) {
                    Some(i) => Source::Stage(i),
                    None => return Err(here(format!("`init.from = \"{s}\"`: no earlier stage is named `{want}`"))),
                }
            }
            Some(p) => {
                let full = dir.join(p);
                if !full.exists() {
                    return Err(ctx.err(&[p], format!("`{label}`: checkpoint `{}` does not exist; train it first or fix the path", full.display())));
                }
                Source::Checkpoint(full)
            }
        };
        let import_encoder = match &init.import_encoder {
            None => None,
            Some(p) => {
                let full = dir.join(p);
                if !full.exists() {
                    return Err(ctx.err(&[p], format!("`{label}`: encoder file `{}` does not exist", full.display())));
                }
                Some(full)
            }
        };
        let has_source = source != Source::Fresh || import_encoder.is_some();
        if !has_source && (init.encoder != PartInit::Fresh || init.head != PartInit::Fresh) {
            return Err(here("`init.encoder` or `init.head` loads, but `init.from` names nothing to load from".into()));
        }
        if has_source && init.encoder == PartInit::Fresh && init.head == PartInit::Fresh {
            return Err(here("`init.from` is set but both encoder and head are fresh; set `encoder = \"load\"` or `\"load+freeze\"`".into()));
        }
        if import_encoder.is_some() && init.head != PartInit::Fresh && source == Source::Fresh {
            return Err(here("an imported PyTorch encoder has no head; use `head = \"fresh\"`".into()));
        }
        let freeze_layers = match (init.encoder, init.freeze_layers) {
            (PartInit::LoadFreeze, None) => 3,
            (PartInit::LoadFreeze, Some(k)) if (1..=3).contains(&k) => k,
            (PartInit::LoadFreeze, Some(k)) => return Err(here(format!("`init.freeze_layers` must be 1, 2 or 3, not {k}"))),
            (_, Some(_)) => return Err(here("`init.freeze_layers` freezes a loaded encoder: set `encoder = \"load+freeze\"`".into())),
            (_, None) => 0,
        };
        let schedule = st.schedule.unwrap_or(file.schedule);
        let plan = StagePlan {
            name: label.clone(),
            games: specs.clone(),
            weights,
            budget,
            env,
            dqn,
            source,
            import_encoder,
            encoder: init.encoder,
            head: init.head,
            freeze_layers,
            on_head_mismatch: init.on_head_mismatch,
        };
        if schedule == Schedule::Sequential && specs.len() > 1 {
            // One stage per game, each continuing from the one before.
            for (gi, g) in specs.iter().enumerate() {
                let mut p = plan.clone();
                p.name = format!("{label}/{}", g.name);
                p.games = vec![g.clone()];
                p.weights = vec![1.0];
                if gi > 0 {
                    p.source = Source::Stage(stages.len() - 1);
                    p.import_encoder = None;
                    p.encoder = PartInit::Load;
                    p.head = PartInit::Load;
                    p.freeze_layers = 0;
                }
                stages.push(p);
            }
        } else {
            stages.push(plan);
        }
    }
    let mut names: Vec<&str> = stages.iter().map(|s| s.name.as_str()).collect();
    names.sort();
    if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
        return Err(ctx.err(&[&format!("\"{}\"", w[0])], format!("two stages are named `{}`; stage names must be unique", w[0])));
    }

    let network = {
        let n = &file.network;
        let num_actions = match n.head {
            HeadKind::Canonical => crate::env::NUM_CANONICAL,
            HeadKind::Minimal => stages[0].games[0].actions.len(),
        };
        if n.channels.contains(&0) || n.hidden == 0 {
            return Err(ctx.err(&["[network]"], "[network] channels and hidden must be positive"));
        }
        QNetworkConfig::new()
            .with_num_actions(num_actions)
            .with_channels(n.channels)
            .with_hidden(n.hidden)
            .with_dueling(n.dueling)
            .with_frame_difference(n.frame_difference)
    };
    // Loads from checkpoint files must fit the network, checked now rather than mid-run.
    for s in &stages {
        let Source::Checkpoint(p) = &s.source else { continue };
        let num_actions = if network.num_actions == crate::env::NUM_CANONICAL { network.num_actions } else { s.games[0].actions.len() };
        let want = crate::model::params::shapes(&crate::agent::init_network(&network.clone().with_num_actions(num_actions), &burn::prelude::Device::flex(), None));
        let ck = crate::checkpoint::Checkpoint::read(p).map_err(|e| ctx.err(&[&p.to_string_lossy()], format!("`{}`: {e}", s.name)))?;
        let have = ck.online();
        let mut parts = Vec::new();
        if s.encoder != PartInit::Fresh && s.import_encoder.is_none() {
            parts.push("encoder.");
        }
        if s.head != PartInit::Fresh && s.on_head_mismatch == OnHeadMismatch::Error {
            parts.push("head.");
        }
        for (name, shape) in want.iter().filter(|(n, _)| parts.iter().any(|p| n.starts_with(p))) {
            match have.get(name) {
                Some(t) if &t.shape == shape => {}
                Some(t) => {
                    return Err(ctx.err(&["from"], format!("`{}`: {} has `{name}` of shape {:?}, this curriculum's network needs {:?}", s.name, p.display(), t.shape, shape)));
                }
                None => return Err(ctx.err(&["from"], format!("`{}`: {} has no `{name}`", s.name, p.display()))),
            }
        }
    }
    // A minimal head fits only games with the same action count, unless the stage re-inits it.
    for s in &stages {
        for g in &s.games {
            if network.num_actions != crate::env::NUM_CANONICAL
                && g.actions.len() != network.num_actions
                && s.head == PartInit::Load
                && s.on_head_mismatch == OnHeadMismatch::Error
            {
                return Err(ctx.err(&["on_head_mismatch"], format!(
                    "`{}`: the minimal head has {} actions but {} has {}; set on_head_mismatch = \"reinit\" or use head = \"canonical\"",
                    s.name, network.num_actions, g.name, g.actions.len()
                )));
            }
        }
        if network.num_actions != crate::env::NUM_CANONICAL && s.games.len() > 1 && s.games.iter().any(|g| g.actions.len() != s.games[0].actions.len()) {
            return Err(ctx.err(&["[network]"], format!("`{}` interleaves games with different action counts; use [network] head = \"canonical\"", s.name)));
        }
    }

    let evaluate = match &file.evaluate {
        None => None,
        Some(e) => {
            let env = overlay(&base_env, e.env.as_ref(), "evaluate.env").map_err(|m| ctx.err(&["[evaluate]"], m))?;
            if e.episodes == 0 {
                return Err(ctx.err(&["episodes"], "[evaluate] episodes must be at least 1"));
            }
            Some(EvaluatePlan {
                games: e.games.iter().map(|g| resolve_game(g)).collect::<Result<_>>()?,
                episodes: e.episodes,
                epsilon: e.epsilon,
                env,
            })
        }
    };
    Ok(Plan {
        name: file.name.clone().unwrap_or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or("run".into())),
        seed: file.seed,
        device,
        network,
        checkpoint_every: file.checkpoint_every,
        save_replay: file.save_replay,
        eval_every: file.eval_every,
        eval_episodes: file.eval_episodes.max(1),
        eval_epsilon: file.eval_epsilon,
        stages,
        evaluate,
        source_file: Some(path.to_path_buf()),
    })
}

impl Plan {
    /// A human summary: stages, games, budgets, what is loaded and frozen.
    pub fn describe(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "curriculum `{}`  seed {}  device {}  head {} actions{}", self.name, self.seed, self.device, self.network.num_actions,
            if self.network.dueling { ", dueling" } else { "" });
        for (i, st) in self.stages.iter().enumerate() {
            let games: Vec<String> = st.games.iter().zip(&st.weights).map(|(g, w)| if st.games.len() > 1 { format!("{} ({:.0}%)", g.name, w * 100.0) } else { g.name.clone() }).collect();
            let budget = match (st.budget.frames, st.budget.steps, st.budget.episodes) {
                (Some(f), _, _) => format!("{f} frames"),
                (_, Some(n), _) => format!("{n} steps"),
                (_, _, Some(e)) => format!("{e} episodes"),
                _ => "?".into(),
            };
            let from = match &st.source {
                Source::Fresh => match &st.import_encoder { Some(p) => format!("PyTorch encoder {}", p.display()), None => "scratch".into() },
                Source::Stage(j) => format!("stage `{}`", self.stages[*j].name),
                Source::Checkpoint(p) => p.display().to_string(),
            };
            let part = |p: PartInit| match p {
                PartInit::Fresh => "fresh",
                PartInit::Load => "load",
                PartInit::LoadFreeze => "load+freeze",
            };
            let freeze = if st.freeze_layers > 0 && st.freeze_layers < 3 { format!(" (first {} conv frozen)", st.freeze_layers) } else { String::new() };
            let flavour = match (st.env.mode, st.env.difficulty) {
                (None, None) => String::new(),
                (m, d) => format!("  mode {:?} difficulty {:?}", m, d),
            };
            let _ = writeln!(s, "  {}. {:<28} {:<40} {:>16}  from {}: encoder {}{}, head {}  envs {} sticky {}{}",
                i + 1, st.name, games.join(" + "), budget, from, part(st.encoder), freeze, part(st.head), st.env.num_envs, st.env.repeat_action_probability, flavour);
        }
        if let Some(e) = &self.evaluate {
            let games: Vec<&str> = e.games.iter().map(|g| g.name.as_str()).collect();
            let _ = writeln!(s, "  then zero-shot on {} ({} episodes, epsilon {})", games.join(", "), e.episodes, e.epsilon);
        }
        s
    }
}
