//! The trainer: a [`Plan`] trained stage after stage, each stage's loop in named phases, as
//! Dopamine's runner reads. The files follow the calls:
//! - here: the API ([`train`], [`resume`]), what observers see, and the run from stage to stage;
//! - [`initial`]: a stage's agent, fresh or from earlier weights, frozen as the stage says;
//! - [`world`]: what a stage trains in (environments, memories, heads) and its mixed batches;
//! - [`stage`]: one stage's loop: act and send, receive and store, learn, report, checkpoint;
//! - [`stage_end`]: at a stage's end, memories kept for rehearsal and EWC's anchors;
//! - [`evaluate`]: evaluations during and after training into the episode log, and the records;
//! - [`state`]: what a checkpoint records to resume, and the files beside it;
//! - [`group`]: one run per seed of a plan.

mod evaluate;
pub mod group;
mod initial;
mod stage;
mod stage_end;
mod state;
mod world;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::agent::Agent;
use crate::checkpoint::Checkpoint;
use crate::curriculum::{Plan, StagePlan};
use crate::evaluation::EvalResult;
use crate::reporting::tensorboard::EventWriter;
use crate::run_dir::{EpisodeLog, EpisodeRecord, RunDir};
use crate::{Error, Result};

pub use group::train_group;
pub use state::TrainerState;
pub(crate) use world::sample_mixed;

/// Hooks for whoever runs training (the CLI draws progress bars; the library never prints).
pub trait Observer {
    fn stage_started(&mut self, _index: usize, _stage: &StagePlan) {}
    fn progress(&mut self, _p: &Progress) {}
    fn episode(&mut self, _r: &EpisodeRecord) {}
    fn stage_finished(&mut self, _index: usize, _checkpoint: &Path) {}
    fn evaluated(&mut self, _r: &EvalResult) {}
    fn notice(&mut self, _message: &str) {}
}

/// An observer that ignores everything.
pub struct Quiet;
impl Observer for Quiet {}

/// Where a stage stands (its name is `plan.stages[stage].name`).
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    pub stage: usize,
    pub steps: u64,
    pub frames: u64,
    pub episodes: u64,
    /// Fraction of the stage's budget done, 0..=1.
    pub done: f64,
    pub steps_per_s: f64,
    /// Mean raw return of the last 100 episodes of the stage.
    pub mean_return: Option<f64>,
    pub epsilon: f32,
    pub loss: Option<f32>,
    /// Fraction of the whole curriculum done, stages weighted by their agent steps (episode
    /// budgets estimated from the run's mean episode length; `None` until one has finished).
    pub run_done: Option<f64>,
    /// Where the stage's loop spent its time so far.
    pub loop_time: LoopTime,
}

/// Seconds a stage's loop (this session of it) spent in each of its phases: acting in every
/// game and sending the actions; the environments' steps (waiting for them) into memory, with
/// the records of the episodes they end; and learning (sampling, updates, priorities).
/// Progress reports, evaluations and checkpoints are in none of them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LoopTime {
    pub act_s: f64,
    pub env_s: f64,
    pub learn_s: f64,
}

impl LoopTime {
    /// Each phase's share of the three together (zeros before any time is counted).
    pub fn shares(&self) -> [f64; 3] {
        let total = self.act_s + self.env_s + self.learn_s;
        let share = |s: f64| if total > 0.0 { s / total } else { 0.0 };
        [share(self.act_s), share(self.env_s), share(self.learn_s)]
    }
}

/// The outcome of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub run_dir: PathBuf,
    pub stage_checkpoints: Vec<PathBuf>,
    pub zero_shot: Vec<EvalResult>,
}

/// Trains every stage of `plan` in `run`, then evaluates zero-shot as the plan says.
pub fn train(
    plan: &Plan,
    run: &RunDir,
    observer: &mut dyn Observer,
    stop: &AtomicBool,
) -> Result<RunSummary> {
    plan.check_feasible()?;
    let log = EpisodeLog::open(&run.episodes_log(), Some(0))?;
    Trainer::new(plan, run, log, TrainerState::default())?.run(None, observer, stop)
}

/// Continues a run from its newest checkpoint.
pub fn resume(run: &RunDir, observer: &mut dyn Observer, stop: &AtomicBool) -> Result<RunSummary> {
    let (_, plan) = RunDir::open(&run.path)?;
    resume_plan(run, &plan, observer, stop)
}

/// [`resume`] under `plan`, the run's own plan with what may change between sessions changed
/// (a sweep's share of the cores: [`Plan::limit_threads`]).
pub fn resume_plan(
    run: &RunDir,
    plan: &Plan,
    observer: &mut dyn Observer,
    stop: &AtomicBool,
) -> Result<RunSummary> {
    let Some(latest) = run.latest() else {
        let log = EpisodeLog::open(&run.episodes_log(), Some(0))?;
        return Trainer::new(plan, run, log, TrainerState::default())?.run(None, observer, stop);
    };
    let ck = Checkpoint::read(&latest)?;
    let state: TrainerState = serde_json::from_value(ck.meta.trainer.clone())
        .map_err(|e| Error::checkpoint(&latest, format!("no trainer state: {e}")))?;
    let log = EpisodeLog::open(&run.episodes_log(), Some(state.episodes_logged))?;
    observer.notice(&format!(
        "resuming from {} (stage {}, {} steps into it)",
        latest.display(),
        state.stage + 1,
        state.stage_steps
    ));
    let done = state.stage_finished && !state.evaluation_pending;
    let agent = if done { None } else { Some(ck.restore(&crate::agent::device(&plan.device)?)?) };
    let start = if done { state.next_stage() } else { state.clone() };
    let mut trainer = Trainer::new(plan, run, log, start)?;
    let replay = state::replay_path(&latest);
    if !state.stage_finished && replay.exists() {
        trainer.resume_replay = Some(replay);
    }
    trainer.run(agent, observer, stop)
}

struct Trainer<'a> {
    plan: &'a Plan,
    run: &'a RunDir,
    log: EpisodeLog,
    /// TensorBoard's view of the log, and the records logged since it was last brought up to
    /// date (at the next checkpoint).
    events: EventWriter,
    unsaved: Vec<EpisodeRecord>,
    state: TrainerState,
    started: Instant,
    /// Agent steps and count of this session's training episodes, for the run's progress.
    episode_steps: (u64, u64),
    /// Replay memory saved with the checkpoint a resume starts from.
    resume_replay: Option<PathBuf>,
}

impl<'a> Trainer<'a> {
    fn new(plan: &'a Plan, run: &'a RunDir, log: EpisodeLog, state: TrainerState) -> Result<Self> {
        Ok(Self {
            plan,
            run,
            log,
            events: EventWriter::open(&run.path)?,
            unsaved: Vec::new(),
            state,
            started: Instant::now(),
            episode_steps: (0, 0),
            resume_replay: None,
        })
    }

    /// Appends a finished episode to the log and shows it to the observer.
    fn log_episode(&mut self, record: EpisodeRecord, observer: &mut dyn Observer) -> Result<()> {
        self.log.append(&record)?;
        observer.episode(&record);
        self.unsaved.push(record);
        Ok(())
    }

    /// Every stage from the state's on: its agent, its training, its checkpoint and stage-end
    /// evaluation; then the zero-shot evaluation, and `finished.json`.
    fn run(
        mut self,
        mut resumed: Option<Agent>,
        observer: &mut dyn Observer,
        stop: &AtomicBool,
    ) -> Result<RunSummary> {
        let device = crate::agent::device(&self.plan.device)?;
        let mut checkpoints: Vec<PathBuf> =
            (0..self.state.stage).map(|i| self.run.stage_checkpoint(i)).collect();
        let mut agent: Option<Agent> = None;
        for index in self.state.stage..self.plan.stages.len() {
            let stage = &self.plan.stages[index];
            let a = match resumed.take() {
                Some(a) => a,
                None => self.stage_agent(index, &device)?,
            };
            // A resume can start between a stage's training and its evaluation.
            let mut a = if self.state.stage_finished {
                a
            } else {
                observer.stage_started(index, stage);
                self.train_stage(index, a, observer, stop)?
            };
            let path = self.run.stage_checkpoint(index);
            self.state.stage_finished = true;
            if self.plan.eval_after_stages {
                // The trained weights are saved first: an evaluation can take minutes, and an
                // interrupt then costs only the evaluation, which the resume repeats. Its rows
                // count as logged in the checkpoint written after it.
                if !self.state.evaluation_pending {
                    self.state.evaluation_pending = true;
                    self.save(&a, &path, &[])?;
                }
                self.evaluate_all(index, &mut a, true, observer, stop)?;
                self.state.evaluation_pending = false;
            }
            self.save(&a, &path, &[])?;
            checkpoints.push(path.clone());
            observer.stage_finished(index, &path);
            self.write_report()?;
            agent = Some(a);
            self.state = TrainerState { stage: index, ..self.state.clone() }.next_stage();
        }
        let zero_shot = match &self.plan.evaluate {
            Some(_) => self.zero_shot(agent, checkpoints.last(), &device, observer, stop)?,
            None => Vec::new(),
        };
        let summary = RunSummary {
            run_dir: self.run.path.clone(),
            stage_checkpoints: checkpoints,
            zero_shot,
        };
        let json = serde_json::to_string_pretty(&summary).expect("a summary serializes");
        crate::fsutil::write_atomic(&self.run.finished_file(), json.as_bytes())?;
        Ok(summary)
    }

    /// The run's report (figures, tables, `report.md`) brought up to date.
    fn write_report(&mut self) -> Result<()> {
        self.log.flush()?;
        crate::reporting::write_run_report(self.run, &self.plan.name).map(|_| ())
    }
}
