//! Curricula: one TOML format for multi-game training and every transfer mode, validated into a
//! [`Plan`] before any work starts; `uga::train` trains a plan.
//!
//! A curriculum is a list of stages. A stage trains on one game, or on several stepped
//! together (`schedule = "interleaved"`, each batch mixing them by `weights`); with
//! `schedule = "sequential"` a stage listing several games runs them one after another. Each
//! stage starts its network fresh, from the previous stage, from another stage or from a
//! checkpoint file, and chooses per part what to load and what to freeze: within-game and
//! cross-game transfer are stages whose `init` says so. docs/curricula.md documents every key.
//!
//! From text to plan in layers, each its own file: [`file`] reads the TOML into the file's
//! schema, [`overrides`] applies `--set KEY=VALUE` to it first, [`resolve`] checks every value
//! and resolves stages and sources into a [`Plan`] without touching the disk, and [`sources`]
//! checks the files the plan loads from. [`resources`] estimates the memory the plan will
//! need, [`estimate`] its wall-clock time.

pub mod estimate;
pub mod file;
pub mod overrides;
mod plan;
mod resolve;
pub mod resources;
mod sources;

use std::path::Path;

pub use file::{
    Budget, CurriculumFile, EvalGames, EvaluateFile, HeadKind, InitFile, NetworkFile,
    OnHeadMismatch, PartInit, RehearseFile, RehearseGames, Schedule, StageFile,
};
pub use plan::{
    EVAL_MAX_FRAMES, EvalTarget, EvaluatePlan, Plan, Rehearsal, RehearsedGame, Source, StagePlan,
    quick,
};

use crate::{Error, Result};

/// Locates a key or value in the source for error messages: `:LINE`.
fn line_of(source: &str, needles: &[&str]) -> String {
    for needle in needles {
        if let Some(pos) = source.find(needle) {
            // The line the needle starts on: one more than the line breaks before it.
            return format!(":{}", source[..pos].matches('\n').count() + 1);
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
        Error::Config {
            path: self.path.to_path_buf(),
            location: line_of(self.source, needles),
            message: message.into(),
        }
    }
}

/// Reads and validates a curriculum file. `scale` multiplies every budget.
pub fn load(path: &Path, scale: f64) -> Result<Plan> {
    load_with(path, scale, &[])
}

/// [`load`] with `KEY=VALUE` overrides applied to the file first (`agent.batch_size=32`,
/// `env.num_envs=2`, `stage.*.budget.episodes=1`; `*` means every stage). Values are TOML
/// (`true`, `3`, `"text"`); a bare word is taken as a string.
pub fn load_with(path: &Path, scale: f64, overrides: &[String]) -> Result<Plan> {
    let source = std::fs::read_to_string(path).map_err(|e| Error::unreadable(path, e))?;
    if overrides.is_empty() {
        return parse(&source, path, scale);
    }
    let mut doc: toml::Table = toml::from_str(&source).map_err(|e| Error::Config {
        path: path.to_path_buf(),
        location: String::new(),
        message: e.message().to_string(),
    })?;
    for o in overrides {
        overrides::apply(&mut doc, o).map_err(|m| Error::Config {
            path: path.to_path_buf(),
            location: String::new(),
            message: format!("--set {o}: {m}"),
        })?;
    }
    parse(&toml::to_string(&doc).expect("a TOML table serializes"), path, scale)
}

/// Validates curriculum text (errors name `path`): the file's schema, then the plan, then the
/// files the plan loads from.
pub fn parse(source: &str, path: &Path, scale: f64) -> Result<Plan> {
    let ctx = Ctx { path, source };
    let file = file::read(source, path)?;
    let plan = resolve::resolve(&file, &ctx, scale)?;
    sources::check(&plan, &ctx)?;
    Ok(plan)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_location_is_the_line_its_needle_starts_on() {
        let source = "name = \"x\"\ndevice = \"wgpu\"\n[[stage]]\n  budget = 1\n";
        assert_eq!(super::line_of(source, &["device"]), ":2", "a key at the start of a line");
        assert_eq!(super::line_of(source, &["budget"]), ":4", "an indented key");
        assert_eq!(super::line_of(source, &["name"]), ":1");
        assert_eq!(super::line_of(source, &["absent", "stage"]), ":3", "the first needle found");
        assert_eq!(super::line_of(source, &["absent"]), "");
    }
}
