//! Training a [`Plan`]: stage after stage, the loop reads top to bottom.
//!
//! A run directory holds `plan.json` (the resolved curriculum), `episodes.jsonl`, a checkpoint
//! per stage (`stage-N.safetensors`), `latest` (the newest checkpoint's file name), and after
//! training `zero_shot.json` and `report.md`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{PartInit, Plan, Source, StagePlan, OnHeadMismatch};
use crate::agent::{Agent, Batch, GameHead, Replay};
use crate::checkpoint::{self, Checkpoint};
use crate::env::{self, OBS_BYTES, VecEnv};
use crate::evaluation::{self, EvalResult};
use crate::model::params;
use burn::module::Module;
use crate::reporting::{EpisodeLog, EpisodeRecord};
use crate::{Error, Result};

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

/// Where a stage stands.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    pub stage: usize,
    pub stage_name: String,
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
}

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
}

/// The outcome of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub run_dir: PathBuf,
    pub stage_checkpoints: Vec<PathBuf>,
    pub zero_shot: Vec<EvalResult>,
}

/// A run's directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub path: PathBuf,
}

fn civil_date(secs: u64) -> String {
    // Days since 1970-01-01 to y-m-d (Howard Hinnant's algorithm).
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    let t = secs % 86_400;
    format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}", t / 3600, t / 60 % 60, t % 60)
}

impl RunDir {
    /// Makes `root/<name>-<date>-s<seed>` and writes the resolved plan into it.
    pub fn create(root: &Path, plan: &Plan) -> Result<Self> {
        let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        let mut path = root.join(format!("{}-{}-s{}", plan.name, civil_date(secs), plan.seed));
        let mut k = 1;
        while path.exists() {
            k += 1;
            path = root.join(format!("{}-{}-s{}-{k}", plan.name, civil_date(secs), plan.seed));
        }
        Self::create_at(&path, plan)
    }

    /// Uses `path` (which must not hold a run yet) as the run directory.
    pub fn create_at(path: &Path, plan: &Plan) -> Result<Self> {
        if path.join("plan.json").exists() {
            return Err(Error::Invalid(format!("{} already holds a run; resume it with `uga resume {}` or pick another --out", path.display(), path.display())));
        }
        std::fs::create_dir_all(path).map_err(|e| Error::io(path, e))?;
        let json = serde_json::to_string_pretty(plan).expect("plan serializes");
        crate::fsutil::write_atomic(&path.join("plan.json"), json.as_bytes())?;
        if let Some(src) = &plan.source_file
            && let Ok(text) = std::fs::read(src)
        {
            crate::fsutil::write_atomic(&path.join("curriculum.toml"), &text)?;
        }
        Ok(Self { path: path.to_path_buf() })
    }

    /// Opens an existing run directory and its plan.
    pub fn open(path: &Path) -> Result<(Self, Plan)> {
        let plan_path = path.join("plan.json");
        let text = std::fs::read_to_string(&plan_path).map_err(|e| Error::io(&plan_path, e))?;
        let plan: Plan = serde_json::from_str(&text).map_err(|e| Error::Invalid(format!("{}: unreadable plan: {e}", plan_path.display())))?;
        Ok((Self { path: path.to_path_buf() }, plan))
    }

    pub fn stage_checkpoint(&self, stage: usize) -> PathBuf {
        self.path.join(format!("stage-{}.safetensors", stage + 1))
    }
    fn progress_checkpoint(&self) -> PathBuf {
        self.path.join("in-progress.safetensors")
    }
    pub fn episodes_log(&self) -> PathBuf {
        self.path.join("episodes.jsonl")
    }
    /// The newest checkpoint, if any.
    pub fn latest(&self) -> Option<PathBuf> {
        let name = std::fs::read_to_string(self.path.join("latest")).ok()?;
        let p = self.path.join(name.trim());
        p.exists().then_some(p)
    }
    fn set_latest(&self, checkpoint: &Path) -> Result<()> {
        let name = checkpoint.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        crate::fsutil::write_atomic(&self.path.join("latest"), name.as_bytes())?;
        if let Some(root) = self.path.parent() {
            let dir = self.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            crate::fsutil::write_atomic(&root.join("LATEST"), dir.as_bytes())?;
        }
        Ok(())
    }
}

/// The newest run under `root` (from `root/LATEST`).
pub fn latest_run(root: &Path) -> Option<PathBuf> {
    let name = std::fs::read_to_string(root.join("LATEST")).ok()?;
    let p = root.join(name.trim());
    p.is_dir().then_some(p)
}

/// Trains every stage of `plan` in `run`, then evaluates zero-shot as the plan says.
pub fn train(plan: &Plan, run: &RunDir, observer: &mut dyn Observer, stop: &AtomicBool) -> Result<RunSummary> {
    let log = EpisodeLog::open(&run.episodes_log(), Some(0))?;
    Trainer::new(plan, run, log, TrainerState::default()).run(None, observer, stop)
}

/// Continues a run from its newest checkpoint.
pub fn resume(run: &RunDir, observer: &mut dyn Observer, stop: &AtomicBool) -> Result<RunSummary> {
    let (_, plan) = RunDir::open(&run.path)?;
    let Some(latest) = run.latest() else {
        let log = EpisodeLog::open(&run.episodes_log(), Some(0))?;
        return Trainer::new(&plan, run, log, TrainerState::default()).run(None, observer, stop);
    };
    let ck = Checkpoint::read(&latest)?;
    let state: TrainerState = serde_json::from_value(ck.meta.trainer.clone()).map_err(|e| Error::checkpoint(&latest, format!("no trainer state: {e}")))?;
    let log = EpisodeLog::open(&run.episodes_log(), Some(state.episodes_logged))?;
    observer.notice(&format!("resuming from {} (stage {}, {} steps into it)", latest.display(), state.stage + 1, state.stage_steps));
    let agent = if state.stage_finished { None } else { Some(ck.restore(&crate::agent::device(&plan.device)?)?) };
    let mut start = state.clone();
    if state.stage_finished {
        start = TrainerState { stage: state.stage + 1, stage_finished: false, stage_steps: 0, stage_frames: 0, stage_episodes: 0, ..state };
    }
    let mut trainer = Trainer::new(&plan, run, log, start);
    let replay = replay_path(&latest);
    if !state.stage_finished && replay.exists() {
        trainer.resume_replay = Some(replay);
    }
    trainer.run(agent, observer, stop)
}

struct Trainer<'a> {
    plan: &'a Plan,
    run: &'a RunDir,
    log: EpisodeLog,
    state: TrainerState,
    started: Instant,
    /// Replay memory saved with the checkpoint a resume starts from.
    resume_replay: Option<PathBuf>,
}

fn replay_path(checkpoint: &Path) -> PathBuf {
    let mut p = checkpoint.as_os_str().to_owned();
    p.push(".replay");
    PathBuf::from(p)
}

impl<'a> Trainer<'a> {
    fn new(plan: &'a Plan, run: &'a RunDir, log: EpisodeLog, state: TrainerState) -> Self {
        Self { plan, run, log, state, started: Instant::now(), resume_replay: None }
    }

    fn run(mut self, mut resumed: Option<Agent>, observer: &mut dyn Observer, stop: &AtomicBool) -> Result<RunSummary> {
        let device = crate::agent::device(&self.plan.device)?;
        let mut checkpoints: Vec<PathBuf> = (0..self.state.stage).map(|i| self.run.stage_checkpoint(i)).collect();
        let mut agent: Option<Agent> = None;
        for index in self.state.stage..self.plan.stages.len() {
            let stage = &self.plan.stages[index];
            let a = match resumed.take() {
                Some(a) => a,
                None => self.stage_agent(index, &device)?,
            };
            observer.stage_started(index, stage);
            let a = self.train_stage(index, a, observer, stop)?;
            let path = self.run.stage_checkpoint(index);
            self.state.stage_finished = true;
            self.save(&a, &path, &[])?;
            checkpoints.push(path.clone());
            observer.stage_finished(index, &path);
            self.write_report()?;
            agent = Some(a);
            self.state = TrainerState { stage: index + 1, stage_finished: false, stage_steps: 0, stage_frames: 0, stage_episodes: 0, ..self.state.clone() };
        }
        let mut zero_shot = Vec::new();
        if let Some(eval) = &self.plan.evaluate {
            let mut a = match agent {
                Some(a) => a,
                None => Checkpoint::read(checkpoints.last().ok_or_else(|| Error::Invalid("nothing was trained".into()))?)?.restore(&device)?,
            };
            for (gi, game) in eval.games.iter().enumerate() {
                let r = evaluation::evaluate(&mut a, game, &eval.env, eval.episodes, eval.epsilon, self.plan.seed.wrapping_add(10_000 + gi as u64))?;
                observer.evaluated(&r);
                zero_shot.push(r);
            }
            let json = serde_json::to_string_pretty(&zero_shot).expect("results serialize");
            crate::fsutil::write_atomic(&self.run.path.join("zero_shot.json"), json.as_bytes())?;
            self.write_report()?;
        }
        Ok(RunSummary { run_dir: self.run.path.clone(), stage_checkpoints: checkpoints, zero_shot })
    }

    /// Builds a stage's agent: fresh, then loads and freezes parts as the stage says.
    fn stage_agent(&self, index: usize, device: &burn::prelude::Device) -> Result<Agent> {
        let stage = &self.plan.stages[index];
        let net = self.plan.network.clone().with_num_actions(if self.plan.network.num_actions == env::NUM_CANONICAL {
            env::NUM_CANONICAL
        } else {
            stage.games[0].actions.len()
        });
        let seed = self.plan.seed.wrapping_mul(1_000).wrapping_add(index as u64);
        let mut agent = Agent::new(net, stage.dqn.clone(), device, seed);
        let source: Option<(PathBuf, params::NamedParams)> = match &stage.source {
            Source::Fresh => None,
            Source::Stage(j) => {
                let p = self.run.stage_checkpoint(*j);
                let ck = Checkpoint::read(&p)?;
                Some((p, ck.online()))
            }
            Source::Checkpoint(p) => Some((p.clone(), Checkpoint::read(p)?.online())),
        };
        let mut online = agent.online();
        if let Some(p) = &stage.import_encoder {
            let enc = checkpoint::import_encoder(p)?;
            online = params::load_matching(online, &enc, &["encoder"]).map_err(|m| Error::checkpoint(p, m))?.0;
        }
        if let Some((path, src)) = &source {
            if stage.encoder != PartInit::Fresh && stage.import_encoder.is_none() {
                online = params::load_matching(online, src, &["encoder"]).map_err(|m| Error::checkpoint(path, m))?.0;
            }
            if stage.head != PartInit::Fresh {
                match params::load_matching(online.clone(), src, &["head"]) {
                    Ok((o, _)) => online = o,
                    Err(m) if stage.on_head_mismatch == OnHeadMismatch::Error => return Err(Error::checkpoint(path, format!("head does not fit `{}`: {m}", stage.name))),
                    Err(_) => {}
                }
            }
        }
        agent.set_networks(online.clone(), online.valid());
        agent.freeze(stage.freeze_layers, false);
        Ok(agent)
    }

    fn save(&mut self, agent: &Agent, path: &Path, replays: &[Replay]) -> Result<()> {
        self.log.flush()?;
        self.state.episodes_logged = self.log.count();
        if self.plan.save_replay && !replays.is_empty() {
            // Written first: a checkpoint never points at a memory from another moment.
            crate::fsutil::write_atomic_with(&replay_path(path), |w| {
                w.write_all(&(replays.len() as u64).to_le_bytes())?;
                replays.iter().try_for_each(|r| r.write_to(w))
            })?;
        }
        checkpoint::save(agent, serde_json::to_value(&self.state).expect("state serializes"), path)?;
        self.run.set_latest(path)
    }

    fn load_replays(path: &Path, games: usize) -> Result<Vec<Replay>> {
        let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut r = std::io::BufReader::with_capacity(1 << 22, f);
        let mut n = [0u8; 8];
        std::io::Read::read_exact(&mut r, &mut n).map_err(|e| Error::io(path, e))?;
        let n = u64::from_le_bytes(n) as usize;
        if n != games {
            return Err(Error::checkpoint(path, format!("holds {n} memories, the stage has {games} games")));
        }
        (0..n).map(|_| Replay::read_from(&mut r).map_err(|e| Error::checkpoint(path, format!("unreadable replay memory: {e}")))).collect()
    }

    fn budget_done(&self, stage: &StagePlan) -> f64 {
        let s = &self.state;
        let b = &stage.budget;
        match (b.frames, b.steps, b.episodes) {
            (Some(f), _, _) => s.stage_frames as f64 / f as f64,
            (_, Some(n), _) => s.stage_steps as f64 / n as f64,
            (_, _, Some(e)) => s.stage_episodes as f64 / e as f64,
            _ => 1.0,
        }
    }

    /// The training loop of one stage.
    fn train_stage(&mut self, index: usize, mut agent: Agent, observer: &mut dyn Observer, stop: &AtomicBool) -> Result<Agent> {
        let stage = &self.plan.stages[index];
        let dqn = stage.dqn.clone();
        let num_actions = agent.num_actions();
        let heads: Vec<GameHead> = stage.games.iter().map(|g| GameHead::new(g, num_actions)).collect::<Result<_>>()?;

        // Environments and a memory per game; the stage's capacity is split by batch share.
        let mut envs: Vec<Box<dyn VecEnv>> = Vec::new();
        let mut replays: Vec<Replay> = Vec::new();
        let mut obs: Vec<Vec<u8>> = Vec::new();
        for (g, game) in stage.games.iter().enumerate() {
            let mut e = env::make(game, &stage.env)?;
            let seed = self.plan.seed.wrapping_mul(7_919).wrapping_add((index * 100 + g) as u64 + self.state.stage_steps);
            let first = e.reset(seed)?.to_vec();
            let n = e.num_envs();
            let capacity = ((dqn.replay_capacity as f32 * stage.weights[g]).ceil() as usize).max(dqn.batch_size);
            let mut r = Replay::new(capacity, &vec![g as u16; n], dqn.prioritized, dqn.priority_alpha, dqn.gamma, dqn.n_step);
            for i in 0..n {
                r.push_start(i, &first[i * OBS_BYTES..(i + 1) * OBS_BYTES]);
            }
            envs.push(e);
            replays.push(r);
            obs.push(first);
        }
        if let Some(p) = self.resume_replay.take() {
            replays = Self::load_replays(&p, stage.games.len())?;
            observer.notice(&format!("replay memory restored from {}", p.display()));
            // The environments restarted: their first frames start new episodes.
            for (g, r) in replays.iter_mut().enumerate() {
                for i in 0..envs[g].num_envs() {
                    r.push_start(i, &obs[g][i * OBS_BYTES..(i + 1) * OBS_BYTES]);
                }
            }
        }
        let sizes = batch_shares(dqn.batch_size, &stage.weights);
        let frame_skip = stage.env.frame_skip.max(1) as u64;

        let stage_start = Instant::now();
        let start_steps = self.state.stage_steps;
        let mut returns: Vec<f64> = Vec::new();
        let mut last_loss = None;
        let mut pending_updates = 0.0f64;
        // Losses of the last learning phase, for the episodes that end in the next step.
        let (mut loss_sum, mut loss_n) = (0.0f64, 0u64);
        let mut since_checkpoint = 0u64;
        let mut since_eval = 0u64;

        while self.budget_done(stage) < 1.0 {
            if stop.load(Ordering::Relaxed) {
                let p = self.run.progress_checkpoint();
                self.save(&agent, &p, &replays)?;
                return Err(Error::Interrupted);
            }
            // Act in every game, then let all of them step at once (ale-py's C++ threads).
            let mut picks = Vec::with_capacity(envs.len());
            let mut epsilons = Vec::with_capacity(envs.len());
            for g in 0..envs.len() {
                let epsilon = agent.epsilon();
                let p = agent.act(&obs[g], &heads[g], epsilon);
                let actions: Vec<u32> = p.iter().map(|&a| heads[g].to_env[a].unwrap_or(0)).collect();
                envs[g].send(&actions)?;
                pending_updates += actions.len() as f64 / dqn.update_every as f64;
                picks.push(p);
                epsilons.push(epsilon);
            }

            // The environments' steps into memory.
            for g in 0..envs.len() {
                let (picks, epsilon) = (&picks[g], epsilons[g]);
                let step = envs[g].recv()?;
                let n = picks.len();
                for i in 0..n {
                    let o = &step.obs[i * OBS_BYTES..(i + 1) * OBS_BYTES];
                    if step.reset[i] {
                        replays[g].push_start(i, o);
                        continue;
                    }
                    let r = if dqn.clip_rewards { step.rewards[i].clamp(-1.0, 1.0) } else { step.rewards[i] };
                    let terminal = step.terminated[i] || (stage.env.terminal_on_life_loss && step.life_lost[i]);
                    replays[g].push_step(i, o, picks[i] as u8, r, terminal);
                }
                obs[g].copy_from_slice(step.obs);
                agent.counters.agent_steps += n as u64;
                agent.counters.frames += n as u64 * frame_skip;
                self.state.stage_steps += n as u64;
                self.state.stage_frames += n as u64 * frame_skip;
                self.state.run_steps += n as u64;
                self.state.run_frames += n as u64 * frame_skip;
                since_checkpoint += n as u64;
                since_eval += n as u64;
                let finished: Vec<env::EpisodeEnd> = step.finished.to_vec();
                for e in finished {
                    self.state.stage_episodes += 1;
                    agent.counters.episodes += 1;
                    returns.push(e.raw_return);
                    let elapsed = stage_start.elapsed().as_secs_f64().max(1e-9);
                    let record = EpisodeRecord {
                        kind: "train".into(),
                        stage: stage.name.clone(),
                        game: stage.games[g].name.clone(),
                        episode: self.state.stage_episodes,
                        agent_steps: self.state.run_steps,
                        frames: self.state.run_frames,
                        raw_return: e.raw_return,
                        clipped_return: e.clipped_return,
                        length_steps: e.steps,
                        length_frames: e.frames,
                        truncated: e.truncated,
                        mean_loss: (loss_n > 0).then(|| (loss_sum / loss_n as f64) as f32),
                        epsilon,
                        wall_s: self.started.elapsed().as_secs_f64(),
                        steps_per_s: (self.state.stage_steps - start_steps) as f64 / elapsed,
                    };
                    self.log.append(&record)?;
                    observer.episode(&record);
                }
            }

            (loss_sum, loss_n) = (0.0, 0);
            // Learn: `update_every` agent steps per update, once the memory holds enough.
            let ready = agent.counters.agent_steps >= dqn.learning_starts
                && replays.iter().zip(&sizes).all(|(r, &b)| b == 0 || r.len() >= b.max(1));
            while pending_updates >= 1.0 {
                pending_updates -= 1.0;
                if !ready {
                    continue;
                }
                let beta = dqn.priority_beta(agent.counters.agent_steps);
                let Some((mut batch, spans)) = sample_mixed(&replays, &sizes, beta, &mut agent.rng) else { continue };
                let indices = std::mem::take(&mut batch.indices);
                let stats = agent.update(batch, &heads);
                if !stats.loss.is_finite() {
                    return Err(Error::Diverged { stage: stage.name.clone(), step: self.state.stage_steps, loss: stats.loss, recent: agent.recent_losses().to_vec() });
                }
                for (g, (lo, hi)) in spans.iter().enumerate() {
                    replays[g].update_priorities(&indices[*lo..*hi], &stats.td_errors[*lo..*hi], dqn.priority_eps);
                }
                loss_sum += stats.loss as f64;
                loss_n += 1;
                last_loss = Some(stats.loss);
            }

            let elapsed = stage_start.elapsed().as_secs_f64().max(1e-9);
            let recent = &returns[returns.len().saturating_sub(100)..];
            observer.progress(&Progress {
                stage: index,
                stage_name: stage.name.clone(),
                steps: self.state.stage_steps,
                frames: self.state.stage_frames,
                episodes: self.state.stage_episodes,
                done: self.budget_done(stage).min(1.0),
                steps_per_s: (self.state.stage_steps - start_steps) as f64 / elapsed,
                mean_return: (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64),
                epsilon: agent.epsilon(),
                loss: last_loss,
            });
            if self.plan.eval_every > 0 && since_eval >= self.plan.eval_every {
                since_eval = 0;
                self.evaluate_during(index, &mut agent, observer)?;
            }
            if self.plan.checkpoint_every > 0 && since_checkpoint >= self.plan.checkpoint_every {
                since_checkpoint = 0;
                let p = self.run.progress_checkpoint();
                self.save(&agent, &p, &replays)?;
            }
        }
        Ok(agent)
    }

    /// Evaluates the agent on the stage's games (fresh envs, evaluation epsilon) and logs each
    /// episode as `eval`; exploration and learning state are left as they were.
    fn evaluate_during(&mut self, index: usize, agent: &mut Agent, observer: &mut dyn Observer) -> Result<()> {
        let stage = &self.plan.stages[index];
        let rng = agent.rng.clone();
        for (g, game) in stage.games.iter().enumerate() {
            let seed = self.plan.seed.wrapping_add(77_777 + self.state.stage_steps + g as u64);
            let r = evaluation::evaluate(agent, game, &stage.env, self.plan.eval_episodes, self.plan.eval_epsilon, seed)?;
            for (k, ((&score, &clipped), &frames)) in r.scores.iter().zip(&r.clipped_scores).zip(&r.lengths).enumerate() {
                let record = EpisodeRecord {
                    kind: "eval".into(),
                    stage: stage.name.clone(),
                    game: game.name.clone(),
                    episode: k as u64 + 1,
                    agent_steps: self.state.run_steps,
                    frames: self.state.run_frames,
                    raw_return: score,
                    clipped_return: clipped,
                    length_steps: frames / stage.env.frame_skip.max(1) as u64,
                    length_frames: frames,
                    truncated: false,
                    mean_loss: None,
                    epsilon: self.plan.eval_epsilon,
                    wall_s: self.started.elapsed().as_secs_f64(),
                    steps_per_s: 0.0,
                };
                self.log.append(&record)?;
                observer.episode(&record);
            }
        }
        agent.rng = rng;
        Ok(())
    }

    /// Plots and tables into `report/`, and `report.md` with the zero-shot results.
    fn write_report(&mut self) -> Result<()> {
        self.log.flush()?;
        let body = crate::reporting::write_report(std::slice::from_ref(&self.run.path), &self.run.path.join("report"))?;
        let mut text = format!("# Run `{}`\n\nFigures: `report/*.svg`; table as CSV: `report/rewards.csv`.\n\n{body}", self.plan.name);
        let zs = self.run.path.join("zero_shot.json");
        if let Ok(t) = std::fs::read_to_string(&zs)
            && let Ok(results) = serde_json::from_str::<Vec<EvalResult>>(&t)
        {
            text.push_str("\n## Zero-shot\n\n| game | episodes | mean | std | human-normalized |\n|---|---|---|---|---|\n");
            for r in results {
                let hns = r.human_normalized.map(|h| format!("{h:.3}")).unwrap_or_else(|| "no reference".into());
                text.push_str(&format!("| {} | {} | {:.1} | {:.1} | {hns} |\n", r.game, r.episodes, r.mean, r.std));
            }
        }
        crate::fsutil::write_atomic(&self.run.path.join("report.md"), text.as_bytes())
    }
}

/// Splits a batch of `total` by `weights`, summing exactly to `total`.
fn batch_shares(total: usize, weights: &[f32]) -> Vec<usize> {
    let mut sizes: Vec<usize> = weights.iter().map(|w| (w * total as f32).floor() as usize).collect();
    let mut rest = total - sizes.iter().sum::<usize>();
    let mut i = 0;
    while rest > 0 {
        let k = i % sizes.len();
        sizes[k] += 1;
        rest -= 1;
        i += 1;
    }
    sizes
}

/// One batch mixing the games' memories by their shares; returns each game's span in it.
fn sample_mixed(replays: &[Replay], sizes: &[usize], beta: f32, rng: &mut impl rand::Rng) -> Option<(Batch, Vec<(usize, usize)>)> {
    if let [replay] = replays {
        // One game: its batch as sampled, no second copy.
        let batch = replay.sample(sizes[0], beta, rng)?;
        let n = batch.len();
        return Some((batch, vec![(0, n)]));
    }
    let mut out = Batch::default();
    let mut spans = Vec::with_capacity(replays.len());
    for (r, &b) in replays.iter().zip(sizes) {
        let lo = out.len();
        if b > 0 {
            let part = r.sample(b, beta, rng)?;
            out.states.extend_from_slice(&part.states);
            out.next_states.extend_from_slice(&part.next_states);
            out.actions.extend_from_slice(&part.actions);
            out.rewards.extend_from_slice(&part.rewards);
            out.discounts.extend_from_slice(&part.discounts);
            out.games.extend_from_slice(&part.games);
            out.weights.extend_from_slice(&part.weights);
            out.indices.extend_from_slice(&part.indices);
        }
        spans.push((lo, out.len()));
    }
    Some((out, spans))
}
