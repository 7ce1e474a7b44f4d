//! The file's schema resolved into a [`Plan`]: presets and overrides merged, every value checked
//! against its range, games looked up, sequential stages expanded, sources named. Pure: the
//! files a plan names are checked by [`super::sources`].

use std::path::{Path, PathBuf};

use super::file::{CurriculumFile, EvalGames, HeadKind, InitFile, StageFile, overlay};
use super::{
    Budget, Ctx, EvalTarget, EvaluatePlan, OnHeadMismatch, PartInit, Plan, Schedule, Source,
    StagePlan,
};
use crate::Result;
use crate::agent::DqnConfig;
use crate::env::{EnvConfig, GameSpec, games};
use crate::model::{EncoderKind, QNetworkConfig};
use crate::problems::Problems;

/// Everything of the file that every stage starts from.
struct Defaults {
    dqn: DqnConfig,
    /// The file's `[env]` over ALE's defaults.
    env: EnvConfig,
    /// The file's `[env]` as written, laid over MinAtar's defaults for MinAtar stages.
    env_table: Option<toml::Table>,
    encoder: EncoderKind,
}

impl Defaults {
    /// The file's `[env]` over the defaults of `games`' family ([`EnvConfig::defaults_for`]).
    fn env_for(&self, games: &[GameSpec]) -> std::result::Result<EnvConfig, String> {
        let base = EnvConfig::defaults_for(games);
        if base == EnvConfig::default() {
            return Ok(self.env.clone());
        }
        overlay(&base, self.env_table.as_ref(), "env")
    }
}

/// Resolves a read file into a plan; `scale` multiplies every budget.
pub(super) fn resolve(file: &CurriculumFile, ctx: &Ctx, scale: f64) -> Result<Plan> {
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(ctx.err(&[], format!("--scale must be a positive number, not {scale}")));
    }
    let mut p = Problems::default();
    p.unit("eval_epsilon", file.eval_epsilon);
    p.at_least_one("eval_episodes", file.eval_episodes as u64);
    p.at_least_one("eval_max_frames", file.eval_max_frames.into());
    if let Some(m) = p.0.first() {
        return Err(ctx.err(&["eval_"], m.clone()));
    }
    if file.stages.is_empty() {
        return Err(
            ctx.err(&[], "a curriculum needs at least one [[stage]] with games and a budget")
        );
    }
    let name = plan_name(file, ctx)?;
    let defaults = Defaults {
        dqn: overlay(&DqnConfig::preset(file.preset), file.agent.as_ref(), "agent")
            .map_err(|m| ctx.err(&["[agent]"], m))?,
        env: overlay(&EnvConfig::default(), file.env.as_ref(), "env")
            .map_err(|m| ctx.err(&["[env]"], m))?,
        env_table: file.env.clone(),
        encoder: file.network.encoder,
    };
    let device = file.device.clone().unwrap_or_else(|| "flex".into());
    crate::agent::device(&device).map_err(|e| ctx.err(&["device"], e.to_string()))?;

    let mut stages: Vec<StagePlan> = Vec::new();
    for (si, st) in file.stages.iter().enumerate() {
        let plan = resolve_stage(si, st, &stages, &defaults, ctx, scale)?;
        let schedule = st.schedule.unwrap_or(file.schedule);
        let expanded = if schedule == Schedule::Sequential && plan.games.len() > 1 {
            sequential(plan, stages.len())
        } else {
            vec![plan]
        };
        for mut plan in expanded {
            if let Some(r) = &st.rehearse {
                plan.rehearse = rehearsal(r, &plan, &stages, ctx)?;
            }
            stages.push(plan);
        }
    }
    let mut names: Vec<&str> = stages.iter().map(|s| s.name.as_str()).collect();
    names.sort();
    if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
        return Err(ctx.err(
            &[&format!("\"{}\"", w[0])],
            format!("two stages are named `{}`; stage names must be unique", w[0]),
        ));
    }
    let network = resolve_network(file, &stages, ctx)?;
    let evaluate = match &file.evaluate {
        None => None,
        Some(e) => Some(resolve_evaluate(e, &defaults, ctx)?),
    };
    let evaluated = evaluate.iter().flat_map(|e| &e.games);
    check_observations(file, stages.iter().flat_map(|s| &s.games).chain(evaluated), ctx)?;
    let all =
        file.eval_games.unwrap_or(if stages.len() > 1 { EvalGames::All } else { EvalGames::Stage });
    let eval_targets = match all {
        EvalGames::Stage => Vec::new(),
        EvalGames::All => eval_targets(&stages, evaluate.as_ref()),
    };
    let mut plan = Plan {
        name,
        seed: file.seed,
        device,
        network,
        checkpoint_every: file.checkpoint_every,
        save_replay: file.save_replay,
        eval_every: file.eval_every,
        eval_episodes: file.eval_episodes,
        eval_epsilon: file.eval_epsilon,
        eval_max_frames: file.eval_max_frames,
        eval_after_stages: !eval_targets.is_empty(),
        eval_targets,
        stages,
        evaluate,
        source_file: Some(ctx.path.to_path_buf()),
    };
    plan.cap_evaluations(file.eval_max_frames);
    Ok(plan)
}

/// What a name may hold, for messages.
const NAME_RULE: &str = "use ASCII letters, digits and `._+-`, starting with a letter or a digit, at most 64 characters";

/// The curriculum's name: `name`, else the file's stem. It names run and sweep directories and
/// Slurm jobs, so it must be a safe name ([`crate::names`]).
fn plan_name(file: &CurriculumFile, ctx: &Ctx) -> Result<String> {
    if let Some(name) = &file.name {
        if let Some(why) = crate::names::unsafe_name(name) {
            return Err(
                ctx.err(&["name"], format!("`name = {name:?}` is refused: {why}; {NAME_RULE}"))
            );
        }
        return Ok(name.clone());
    }
    let stem = ctx.path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    match crate::names::unsafe_name(&stem) {
        None => Ok(stem),
        Some(why) => Err(ctx.err(
            &[],
            format!(
                "the curriculum has no `name`, and its file name {stem:?} cannot stand for one ({why}); add `name = \"...\"` to the file ({NAME_RULE})"
            ),
        )),
    }
}

/// Every game of the curriculum once, in the order stages first train it, then the held-out
/// games not trained by any stage.
fn eval_targets(stages: &[StagePlan], evaluate: Option<&EvaluatePlan>) -> Vec<EvalTarget> {
    let mut targets: Vec<EvalTarget> = Vec::new();
    let trained =
        stages.iter().flat_map(|s| s.games.iter().map(move |g| EvalTarget::new(g, &s.env, true)));
    let held_out = evaluate
        .into_iter()
        .flat_map(|e| e.games.iter().map(move |g| EvalTarget::new(g, &e.env, false)));
    for t in trained.chain(held_out) {
        if !targets.iter().any(|have| have.label == t.label) {
            targets.push(t);
        }
    }
    targets
}

fn resolve_game(name: &str, ctx: &Ctx) -> Result<GameSpec> {
    games::resolve(name).map_err(|e| ctx.err(&[&format!("\"{name}\"")], e.to_string()))
}

/// One `[[stage]]` table, before a sequential stage of several games is expanded.
fn resolve_stage(
    si: usize,
    st: &StageFile,
    earlier: &[StagePlan],
    defaults: &Defaults,
    ctx: &Ctx,
    scale: f64,
) -> Result<StagePlan> {
    if let Some(why) = st.name.as_deref().and_then(crate::names::unsafe_name) {
        let name = st.name.as_deref().unwrap_or_default();
        return Err(ctx.err(
            &["[[stage]]"],
            format!("[[stage]] {}: `name = {name:?}` is refused: {why}; {NAME_RULE}", si + 1),
        ));
    }
    let label = st.name.clone().unwrap_or_else(|| format!("stage {}", si + 1));
    let here =
        |m: String| ctx.err(&[&format!("name = \"{label}\"")], format!("[[stage]] `{label}`: {m}"));
    if st.games.is_empty() {
        return Err(here("`games` is empty; list at least one game".into()));
    }
    let specs: Vec<GameSpec> =
        st.games.iter().map(|g| resolve_game(g, ctx)).collect::<Result<_>>()?;
    let dqn = overlay(&defaults.dqn, st.agent.as_ref(), "stage.agent").map_err(here)?;
    if let Some(p) = dqn.problems().first() {
        return Err(ctx.err(&["[agent]", "agent"], format!("`{label}`: agent.{p}")));
    }
    let base = defaults.env_for(&specs).map_err(|m| ctx.err(&["[env]"], m))?;
    let env = overlay(&base, st.env.as_ref(), "stage.env").map_err(here)?;
    if let Some(p) = env.problems().first() {
        return Err(ctx.err(&["[env]", "env"], format!("`{label}`: env.{p}")));
    }
    if specs.iter().any(|s| s.kind == crate::env::GameKind::MinAtar)
        && let Some(p) = env.minatar_problems().first()
    {
        return Err(ctx.err(&["[env]", "env"], format!("`{label}`: env.{p}")));
    }
    for s in &specs {
        s.check_flavour(env.mode, env.difficulty).map_err(|e| here(e.to_string()))?;
    }
    let budget = resolve_budget(&st.budget, scale).map_err(here)?;
    let weights = resolve_weights(st.weights.as_deref(), specs.len()).map_err(here)?;
    let dir = ctx.path.parent().unwrap_or(Path::new("."));
    let init = &st.init;
    let (source, import_encoder) = resolve_source(si, init, earlier, dir).map_err(here)?;
    let freeze_layers = resolve_freeze(init, defaults.encoder).map_err(here)?;
    Ok(StagePlan {
        name: label,
        games: specs,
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
        rehearse: None,
    })
}

/// A stage's batch shares, one positive weight per game, normalized (none: equal shares).
fn resolve_weights(weights: Option<&[f32]>, games: usize) -> std::result::Result<Vec<f32>, String> {
    match weights {
        None => Ok(vec![1.0 / games as f32; games]),
        Some(w) if w.len() != games || w.iter().any(|&x| !x.is_finite() || x <= 0.0) => {
            Err(format!("`weights` needs one positive number per game ({games} games)"))
        }
        Some(w) => {
            let s: f32 = w.iter().sum();
            Ok(w.iter().map(|x| x / s).collect())
        }
    }
}

/// Where stage `si` loads from (`init.from`, relative paths from the curriculum's folder
/// `dir`) and the PyTorch encoder it imports; refuses loads with nothing to load from, a
/// source nothing is loaded from, and a head from an imported encoder.
fn resolve_source(
    si: usize,
    init: &InitFile,
    earlier: &[StagePlan],
    dir: &Path,
) -> std::result::Result<(Source, Option<PathBuf>), String> {
    let source = match init.from.as_deref() {
        None => Source::Fresh,
        Some("previous") if si == 0 => {
            return Err(
                "`init.from = \"previous\"` in the first stage: there is no previous stage".into(),
            );
        }
        Some("previous") => Source::Stage(earlier.len() - 1),
        Some(s) if s.starts_with("stage:") => {
            let want = &s["stage:".len()..];
            match earlier.iter().position(|p| p.name == want) {
                Some(i) => Source::Stage(i),
                None => {
                    return Err(format!(
                        "`init.from = \"{s}\"`: no earlier stage is named `{want}`"
                    ));
                }
            }
        }
        Some(p) => Source::Checkpoint(dir.join(p)),
    };
    let import_encoder = init.import_encoder.as_ref().map(|p| dir.join(p));
    let has_source = source != Source::Fresh || import_encoder.is_some();
    if !has_source && (init.encoder != PartInit::Fresh || init.head != PartInit::Fresh) {
        return Err(
            "`init.encoder` or `init.head` loads, but `init.from` names nothing to load from"
                .into(),
        );
    }
    if has_source && init.encoder == PartInit::Fresh && init.head == PartInit::Fresh {
        return Err("`init.from` is set but both encoder and head are fresh; set `encoder = \"load\"` or `\"load+freeze\"`".into());
    }
    if import_encoder.is_some() && init.head != PartInit::Fresh && source == Source::Fresh {
        return Err("an imported PyTorch encoder has no head; use `head = \"fresh\"`".into());
    }
    Ok((source, import_encoder))
}

/// How many of the encoder's layers (in input order: Nature's convolutions, IMPALA's stages) a
/// `load+freeze` stage freezes: all by default, `init.freeze_layers` if given.
fn resolve_freeze(init: &InitFile, encoder: EncoderKind) -> std::result::Result<usize, String> {
    let layers = encoder.layers().len();
    match (init.encoder, init.freeze_layers) {
        (PartInit::LoadFreeze, None) => Ok(layers),
        (PartInit::LoadFreeze, Some(k)) if (1..=layers).contains(&k) => Ok(k),
        (PartInit::LoadFreeze, Some(k)) => Err(format!(
            "`init.freeze_layers` must be 1 to {layers} (the {} encoder's layers), not {k}",
            encoder.name()
        )),
        (_, Some(_)) => {
            Err("`init.freeze_layers` freezes a loaded encoder: set `encoder = \"load+freeze\"`"
                .into())
        }
        (_, None) => Ok(0),
    }
}

/// What `stage` rehearses of the games the `earlier` stages trained (`None`: nothing yet, as
/// in a sequential stage's first game).
fn rehearsal(
    r: &super::RehearseFile,
    stage: &StagePlan,
    earlier: &[StagePlan],
    ctx: &Ctx,
) -> Result<Option<super::Rehearsal>> {
    let here = |m: String| ctx.err(&["rehearse"], format!("`{}`: rehearse.{m}", stage.name));
    let mut p = Problems::default();
    p.fraction_open("share", r.share);
    p.at_least_one("capacity", r.capacity as u64);
    if let Some(m) = p.0.first() {
        return Err(here(m.clone()));
    }
    let batch = (r.share * stage.dqn.batch_size as f32).round() as usize;
    if batch == 0 || batch >= stage.dqn.batch_size {
        return Err(here(format!(
            "share: {} of a batch of {} is {batch} transitions; it must leave at least one for the stage's own games and take at least one",
            r.share, stage.dqn.batch_size
        )));
    }
    // Every game an earlier stage trained, by label, kept from the last stage that trains it.
    let mut trained: Vec<super::RehearsedGame> = Vec::new();
    for (si, s) in earlier.iter().enumerate() {
        for g in &s.games {
            let label = EvalTarget::new(g, &s.env, true).label;
            trained.retain(|t| t.label != label);
            trained.push(super::RehearsedGame {
                label,
                game: g.clone(),
                from_stage: si,
                num_envs: s.env.num_envs,
            });
        }
    }
    let own: Vec<String> =
        stage.games.iter().map(|g| EvalTarget::new(g, &stage.env, true).label).collect();
    let games: Vec<super::RehearsedGame> = match &r.games {
        super::RehearseGames::Word(w) if w == "previous" => {
            trained.into_iter().filter(|t| !own.contains(&t.label)).collect()
        }
        super::RehearseGames::Word(w) => {
            return Err(here(format!("games: write \"previous\" or a list of games, not \"{w}\"")));
        }
        super::RehearseGames::List(names) => {
            let mut out = Vec::new();
            for name in names {
                let spec = resolve_game(name, ctx)?;
                let found = trained.iter().rev().find(|t| t.game.name == spec.name);
                match found {
                    Some(t) if !own.contains(&t.label) => out.push(t.clone()),
                    Some(_) => {
                        return Err(here(format!("games: `{name}` is this stage's own game")));
                    }
                    None => {
                        return Err(here(format!(
                            "games: no stage before this one trains `{name}`"
                        )));
                    }
                }
            }
            out
        }
    };
    if games.is_empty() {
        return Ok(None);
    }
    Ok(Some(super::Rehearsal { games, batch, share: r.share, capacity: r.capacity }))
}

/// Exactly one positive budget, scaled (never below 1).
fn resolve_budget(b: &Budget, scale: f64) -> std::result::Result<Budget, String> {
    let set = [b.frames, b.steps, b.episodes];
    if set.iter().filter(|b| b.is_some()).count() != 1 {
        return Err("`budget` needs exactly one of frames, steps or episodes, e.g. budget = { episodes = 500 }".into());
    }
    if set.contains(&Some(0)) {
        return Err("a budget must be positive".into());
    }
    let scaled = |v: Option<u64>| v.map(|b| ((b as f64 * scale).ceil() as u64).max(1));
    Ok(Budget { frames: scaled(b.frames), steps: scaled(b.steps), episodes: scaled(b.episodes) })
}

/// A sequential stage of several games as one stage per game, each continuing from the one
/// before; `first` is the index the first of them gets.
fn sequential(plan: StagePlan, first: usize) -> Vec<StagePlan> {
    let games = plan.games.clone();
    games
        .iter()
        .enumerate()
        .map(|(gi, g)| {
            let mut p = plan.clone();
            p.name = format!("{}/{}", plan.name, g.name);
            p.games = vec![g.clone()];
            p.weights = vec![1.0];
            if gi > 0 {
                p.source = Source::Stage(first + gi - 1);
                p.import_encoder = None;
                p.encoder = PartInit::Load;
                p.head = PartInit::Load;
                p.freeze_layers = 0;
            }
            p
        })
        .collect()
}

/// The network's shape, and the checks that its head fits every stage's games.
fn resolve_network(
    file: &CurriculumFile,
    stages: &[StagePlan],
    ctx: &Ctx,
) -> Result<QNetworkConfig> {
    let n = &file.network;
    let num_actions = match n.head {
        HeadKind::Canonical => crate::env::NUM_CANONICAL,
        HeadKind::Minimal => stages[0].games[0].actions.len(),
    };
    let channels = n.channels.unwrap_or(n.encoder.default_channels());
    let hidden = n.hidden.unwrap_or(n.encoder.default_hidden());
    let used = n.encoder.layers().len();
    if channels[..used].contains(&0) || hidden == 0 {
        return Err(ctx.err(&["[network]"], "[network] channels and hidden must be positive"));
    }
    if channels[used..].iter().any(|&c| c != 0) {
        return Err(ctx.err(
            &["channels"],
            format!(
                "[network] channels: the {} encoder has {used} layer; give [c, 0, 0]",
                n.encoder.name()
            ),
        ));
    }
    let network = QNetworkConfig::new()
        .with_num_actions(num_actions)
        .with_encoder(Some(n.encoder))
        .with_channels(channels)
        .with_hidden(hidden)
        .with_dueling(n.dueling)
        .with_frame_difference(n.frame_difference);
    if num_actions == crate::env::NUM_CANONICAL {
        return Ok(network);
    }
    // A minimal head fits only games with the same action count, unless the stage re-inits it.
    for s in stages {
        for g in &s.games {
            if g.actions.len() != num_actions
                && s.head == PartInit::Load
                && s.on_head_mismatch == OnHeadMismatch::Error
            {
                return Err(ctx.err(
                    &["on_head_mismatch"],
                    format!(
                        "`{}`: the minimal head has {num_actions} actions but {} has {}; set on_head_mismatch = \"reinit\" or use head = \"canonical\"",
                        s.name,
                        g.name,
                        g.actions.len()
                    ),
                ));
            }
        }
        if s.games.len() > 1 && s.games.iter().any(|g| g.actions.len() != s.games[0].actions.len())
        {
            return Err(ctx.err(&["[network]"], format!("`{}` interleaves games with different action counts; use [network] head = \"canonical\"", s.name)));
        }
    }
    Ok(network)
}

/// Every game's observations must be what the encoder takes: MinAtar's planes for the
/// `minatar` encoder, 84x84 frames for the others.
fn check_observations<'a>(
    file: &CurriculumFile,
    games: impl Iterator<Item = &'a GameSpec>,
    ctx: &Ctx,
) -> Result<()> {
    let want = file.network.encoder.input();
    for g in games {
        if g.obs_shape() == want {
            continue;
        }
        let why = if g.kind == crate::env::GameKind::MinAtar {
            format!(
                "{} is a MinAtar game (10x10 object planes): set [network] encoder = \"minatar\"",
                g.name
            )
        } else {
            format!(
                "{} plays on 84x84 frames, which the minatar encoder does not take: use MinAtar games or encoder = \"nature\"",
                g.name
            )
        };
        return Err(ctx.err(&["encoder", &format!("\"{}\"", g.name)], why));
    }
    if file.network.frame_difference && want.stack < 2 {
        return Err(ctx.err(
            &["frame_difference"],
            "[network] frame_difference needs stacked frames; MinAtar's observations are one frame",
        ));
    }
    Ok(())
}

fn resolve_evaluate(
    e: &super::EvaluateFile,
    defaults: &Defaults,
    ctx: &Ctx,
) -> Result<EvaluatePlan> {
    let games: Vec<GameSpec> =
        e.games.iter().map(|g| resolve_game(g, ctx)).collect::<Result<_>>()?;
    let base = defaults.env_for(&games).map_err(|m| ctx.err(&["[env]"], m))?;
    let env =
        overlay(&base, e.env.as_ref(), "evaluate.env").map_err(|m| ctx.err(&["[evaluate]"], m))?;
    if let Some(p) = env.problems().first() {
        return Err(ctx.err(&["[evaluate]"], format!("[evaluate] env.{p}")));
    }
    let mut p = Problems::default();
    p.at_least_one("[evaluate] episodes", e.episodes as u64);
    p.unit("[evaluate] epsilon", e.epsilon);
    if let Some(m) = p.0.first() {
        return Err(ctx.err(&["[evaluate]"], m.clone()));
    }
    Ok(EvaluatePlan { games, episodes: e.episodes, epsilon: e.epsilon, env })
}
