//! # uga: universal game agent
//!
//! Deep Q-network agents on real Atari games (through ale-py) and on pure-Rust toy games,
//! built on Burn, made for reusing what an agent learned: train a shared pixel encoder across
//! a curriculum of games, play an unseen game zero-shot, or transfer within and across games.
//!
//! Where things live, in layers: each imports only the layers listed before it (tests/layers.rs
//! checks it), so no two import each other.
//! - The leaves: [`error`], `problems` (range checks naming the key), [`names`] (names from
//!   files and flags checked, values quoted, before they reach a file name or a script),
//!   `fsutil` (atomic writes, file-name-safe text), `simd`.
//! - [`env`]: environments (ALE vector env, MinAtar, toy games), game names, action sets.
//! - [`model`]: the Q-network (`encoder`, `head`) and parameters by name; the host and oneDNN
//!   learners' network code.
//! - [`agent`]: the DQN agent: config and presets, replay memory, learner, optimizer.
//! - [`checkpoint`]: saving, resuming and partial loading (transfer), encoder export.
//! - [`curriculum`]: the TOML format and its validation into a plan (text -> [`curriculum::Plan`]).
//! - [`run_dir`]: run directories and their files (the episode log, seed groups).
//! - [`evaluation`]: playing an agent for scores, human-normalized scores, the evaluation
//!   matrix's metrics, statistics.
//! - [`reporting`]: tables, figures, transfer metrics and TensorBoard files from run directories.
//! - [`train`]: the trainer, stage after stage, in named phases.
//! - [`sweep`]: many runs (seeds x grid values) launched locally or as a Slurm job array.
//! - [`study`]: the sweeps of one investigation side by side: its results tables across seeds.
//! - [`bench`]: `uga bench`'s measurements.
//!
//! `src/cli/` is the binary's: one file per command.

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
pub mod study;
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
