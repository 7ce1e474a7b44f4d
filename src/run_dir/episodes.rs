//! The per-episode log, `episodes.jsonl`: one record per finished episode, append-only, a
//! torn last line (a crash mid-write) dropped on open.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// One line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// `train` for training episodes, `eval` for evaluation episodes.
    pub kind: String,
    pub stage: String,
    pub game: String,
    /// Episode number within the stage, from 1.
    pub episode: u64,
    /// Agent steps of the whole run when the episode ended.
    pub agent_steps: u64,
    /// Emulator frames of the whole run when the episode ended.
    pub frames: u64,
    pub raw_return: f64,
    pub clipped_return: f64,
    /// Episode length in agent steps and in frames.
    pub length_steps: u64,
    pub length_frames: u64,
    pub truncated: bool,
    /// Mean loss of the updates since training episodes last ended (None before learning
    /// starts and for evaluation episodes).
    pub mean_loss: Option<f32>,
    /// The elastic-weight-consolidation penalty at the weights when the episode ended, on the
    /// TD loss's scale (runs with `agent.ewc`, after a stage has anchored; absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ewc_penalty: Option<f32>,
    pub epsilon: f32,
    /// Seconds since the run (or resume) started.
    pub wall_s: f64,
    /// Agent steps per second over the stage so far.
    pub steps_per_s: f64,
    /// An evaluation taken at the end of `stage` (a row of the evaluation matrix), rather
    /// than every `eval_every` steps within it.
    #[serde(default)]
    pub stage_end: bool,
}

/// Append-only episode log. A torn last line (a crash mid-write) is dropped on open.
pub struct EpisodeLog {
    path: PathBuf,
    file: std::fs::File,
    count: u64,
}

impl EpisodeLog {
    /// Opens (or creates) the log, keeping only its first `keep` records when given (a resume
    /// drops what came after its checkpoint).
    pub fn open(path: &Path, keep: Option<u64>) -> Result<Self> {
        let mut records = if path.exists() { read_log(path)? } else { Vec::new() };
        if let Some(k) = keep {
            records.truncate(k as usize);
        }
        let mut text = String::new();
        for r in &records {
            text.push_str(&serde_json::to_string(r).expect("record serializes"));
            text.push('\n');
        }
        crate::fsutil::write_atomic(path, text.as_bytes())?;
        let file =
            std::fs::OpenOptions::new().append(true).open(path).map_err(|e| Error::io(path, e))?;
        Ok(Self { path: path.to_path_buf(), file, count: records.len() as u64 })
    }
    pub fn append(&mut self, r: &EpisodeRecord) -> Result<()> {
        let mut line = serde_json::to_string(r).expect("record serializes");
        line.push('\n');
        self.file.write_all(line.as_bytes()).map_err(|e| Error::io(&self.path, e))?;
        self.count += 1;
        Ok(())
    }
    pub fn flush(&mut self) -> Result<()> {
        self.file.sync_data().map_err(|e| Error::io(&self.path, e))
    }
    /// Records written so far.
    pub fn count(&self) -> u64 {
        self.count
    }
}

/// Reads an episode log, skipping a torn final line.
pub fn read_log(path: &Path) -> Result<Vec<EpisodeRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::unreadable(path, e))?;
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, l) in lines.iter().enumerate() {
        match serde_json::from_str(l) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() => break,
            Err(e) => {
                return Err(Error::input(
                    path,
                    format!("line {} is not an episode record: {e}", i + 1),
                ));
            }
        }
    }
    Ok(out)
}
