//! # uga: universal game agent
//!
//! Deep Q-network agents on real Atari games (through ale-py) and on pure-Rust toy games,
//! built on Burn, made for reusing what an agent learned: train a shared pixel encoder across
//! a curriculum of games, play an unseen game zero-shot, or transfer within and across games.
//!
//! Where things live:
//! - [`env`]: environments (ALE vector env, toy games), game names, action sets.
//! - [`model`]: the Q-network (`encoder`, `head`) and parameters by name.
//! - [`agent`]: the DQN agent: config and presets, replay memory, learner, optimizer.
//! - [`checkpoint`]: saving, resuming and partial loading (transfer), encoder export.
//! - [`curriculum`]: the TOML format and its validation into a plan (text -> [`curriculum::Plan`]).
//! - [`run_dir`]: run directories and their files (the episode log, seed groups), which the
//!   layers above share.
//! - [`evaluation`]: playing an agent for scores, human-normalized scores, the evaluation
//!   matrix's metrics, statistics.
//! - [`train`]: the trainer, stage after stage, in named phases.
//! - [`reporting`]: tables, figures, transfer metrics and TensorBoard files from run directories.
//! - [`names`]: names from files and flags checked, values quoted, before they reach a file
//!   name or a script.
//! - [`sweep`]: many runs (seeds x grid values) launched locally or as a Slurm job array.
//! - [`bench`]: `uga bench`'s measurements.
//!
//! Each layer imports only the ones listed before it (`bench` aside, which measures them
//! all); `src/cli/` is the binary's, one file per command.

pub mod agent;
pub mod bench;
pub mod checkpoint;
pub mod curriculum;
pub mod env;
pub mod error;
pub mod evaluation;
pub(crate) mod fsutil;
pub mod model;
pub mod names;
pub(crate) mod problems;
pub mod reporting;
pub mod run_dir;
mod simd;
pub mod sweep;
pub mod train;

pub use error::{Error, Result};

use std::path::PathBuf;

/// Where uga keeps what it installs and caches: `$UGA_HOME`, else `.uga` in the project
/// directory uga was built from.
pub fn uga_home() -> PathBuf {
    match std::env::var_os("UGA_HOME") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".uga"),
    }
}
