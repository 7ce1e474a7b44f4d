//! The library's one error type. Every message names the file, key or game at fault and,
//! where there is one, what to do about it.

use std::path::PathBuf;

/// Everything that can go wrong in uga.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("unknown game `{name}`{suggestions}\n  (`uga games` lists every game)")]
    UnknownGame { name: String, suggestions: String },

    #[error("{game} has no mode {mode}; its modes are {available:?}")]
    UnknownMode { game: String, mode: u32, available: Vec<u32> },

    #[error("{game} has no difficulty {difficulty}; its difficulties are {available:?}")]
    UnknownDifficulty { game: String, difficulty: u32, available: Vec<u32> },

    /// A Python exception raised inside ale-py, with its traceback text.
    #[error("ale-py failed while {context}:\n{message}")]
    Python { context: String, message: String },

    #[error("could not set up ale-py: {reason}\n  install it by hand with:\n    {command}")]
    AleSetup { reason: String, command: String },

    /// A curriculum or config file that does not parse or does not validate.
    #[error("{path}{location}: {message}")]
    Config { path: PathBuf, location: String, message: String },

    #[error("checkpoint {path}: {message}")]
    Checkpoint { path: PathBuf, message: String },

    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },

    #[error(
        "training diverged in stage `{stage}` at agent step {step}: loss is {loss}; last losses {recent:?}\n  the last good checkpoint is kept; lower the learning rate or enable gradient clipping"
    )]
    Diverged { stage: String, step: u64, loss: f32, recent: Vec<f32> },

    #[error("{0}")]
    Invalid(String),

    #[error("interrupted")]
    Interrupted,
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
    pub(crate) fn checkpoint(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Checkpoint { path: path.into(), message: message.into() }
    }
}
