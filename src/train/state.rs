//! What a checkpoint records to resume a run ([`TrainerState`]), and the trainer's files
//! beside each checkpoint: the replay memories (`<checkpoint>.replay`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::Trainer;
use crate::agent::{Agent, Replay};
use crate::checkpoint;
use crate::{Error, Result};

/// What a checkpoint records about the run, to resume it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainerState {
    pub stage: usize,
    pub stage_finished: bool,
    pub stage_steps: u64,
    pub stage_frames: u64,
    pub stage_episodes: u64,
    pub run_steps: u64,
    pub run_frames: u64,
    pub episodes_logged: u64,
    /// The stage's training is done and its checkpoint written, its stage-end evaluation not
    /// yet: a resume evaluates, then goes on to the next stage.
    #[serde(default)]
    pub evaluation_pending: bool,
}

impl TrainerState {
    /// `steps` agent steps of `frame_skip` frames each: the stage's, the run's and the agent's
    /// counts move together.
    pub(super) fn advance(
        &mut self,
        agent: &mut crate::agent::Counters,
        steps: u64,
        frame_skip: u64,
    ) {
        let frames = steps * frame_skip;
        self.stage_steps += steps;
        self.stage_frames += frames;
        self.run_steps += steps;
        self.run_frames += frames;
        agent.agent_steps += steps;
        agent.frames += frames;
    }

    /// The state at the start of the stage after this one.
    pub(super) fn next_stage(&self) -> Self {
        Self {
            stage: self.stage + 1,
            stage_finished: false,
            evaluation_pending: false,
            stage_steps: 0,
            stage_frames: 0,
            stage_episodes: 0,
            ..self.clone()
        }
    }
}

pub(super) fn replay_path(checkpoint: &Path) -> PathBuf {
    let mut p = checkpoint.as_os_str().to_owned();
    p.push(".replay");
    PathBuf::from(p)
}

impl Trainer<'_> {
    /// The episode log flushed, TensorBoard's file brought up to date, the memories (when the
    /// plan saves them) and the checkpoint written, `latest` pointed at it.
    pub(super) fn save(&mut self, agent: &Agent, path: &Path, replays: &[Replay]) -> Result<()> {
        self.log.flush()?;
        self.state.episodes_logged = self.log.count();
        self.events.append(&std::mem::take(&mut self.unsaved))?;
        if self.plan.save_replay && !replays.is_empty() {
            // Written first: a checkpoint never points at a memory from another moment.
            crate::fsutil::write_atomic_with(&replay_path(path), |w| {
                w.write_all(&(replays.len() as u64).to_le_bytes())?;
                replays.iter().try_for_each(|r| r.write_to(w))
            })?;
        }
        checkpoint::save(
            agent,
            serde_json::to_value(&self.state).expect("state serializes"),
            path,
        )?;
        self.run.set_latest(path)
    }

    pub(super) fn load_replays(path: &Path, games: usize) -> Result<Vec<Replay>> {
        let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut r = std::io::BufReader::with_capacity(1 << 22, f);
        let mut n = [0u8; 8];
        std::io::Read::read_exact(&mut r, &mut n).map_err(|e| Error::io(path, e))?;
        let n = u64::from_le_bytes(n) as usize;
        if n != games {
            return Err(Error::checkpoint(
                path,
                format!("holds {n} memories, the stage has {games} games"),
            ));
        }
        (0..n)
            .map(|_| {
                Replay::read_from(&mut r)
                    .map_err(|e| Error::checkpoint(path, format!("unreadable replay memory: {e}")))
            })
            .collect()
    }
}
