//! One stage's training loop, in Nature DQN's order: act in every game and let all of them
//! step at once, store what they return, learn, then report and checkpoint.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::world::{Acted, World, sample_mixed};
use super::{LoopTime, Observer, Progress, Trainer};
use crate::agent::Agent;
use crate::curriculum::StagePlan;
use crate::run_dir::EpisodeRecord;
use crate::{Error, Result};

impl Trainer<'_> {
    /// The training loop of one stage, in Nature DQN's order: act in every game and let all
    /// of them step at once, store what they return, learn, then report and checkpoint.
    pub(super) fn train_stage(
        &mut self,
        index: usize,
        mut agent: Agent,
        observer: &mut dyn Observer,
        stop: &AtomicBool,
    ) -> Result<Agent> {
        let stage = &self.plan.stages[index];
        let mut world = self.set_up_world(index, &agent, observer)?;
        let mut meter = StageMeter::new(self.state.stage_steps);
        while self.budget_done(stage) < 1.0 {
            if stop.load(Ordering::Relaxed) {
                self.save(&agent, &self.run.progress_checkpoint(), world.own_replays())?;
                return Err(Error::Interrupted);
            }
            let steps_before = self.state.stage_steps;
            let started = Instant::now();
            let acted = world.act_and_send(&mut agent)?;
            let sent = Instant::now();
            self.receive_and_store(index, &mut agent, &mut world, &acted, &mut meter, observer)?;
            let stored = Instant::now();
            self.learn(index, &mut agent, &mut world, &mut meter)?;
            meter.count_phases([started, sent, stored, Instant::now()]);
            observer.progress(&self.progress(index, &agent, &meter));
            if crossed(steps_before, self.state.stage_steps, self.plan.eval_every) {
                match self.evaluate_all(index, &mut agent, false, observer, stop) {
                    Err(Error::Interrupted) => {
                        observer.notice("evaluation interrupted: its point is left out of the run");
                        self.save(&agent, &self.run.progress_checkpoint(), world.own_replays())?;
                        return Err(Error::Interrupted);
                    }
                    r => r?,
                }
            }
            if crossed(steps_before, self.state.stage_steps, self.plan.checkpoint_every) {
                self.save(&agent, &self.run.progress_checkpoint(), world.own_replays())?;
            }
        }
        self.keep_for_rehearsal(index, &world)?;
        self.consolidate(index, &mut agent, &world)?;
        Ok(agent)
    }

    /// The environments' steps into memory; every count advances, every finished episode is
    /// logged.
    fn receive_and_store(
        &mut self,
        index: usize,
        agent: &mut Agent,
        world: &mut World,
        acted: &[Acted],
        meter: &mut StageMeter,
        observer: &mut dyn Observer,
    ) -> Result<()> {
        let stage = &self.plan.stages[index];
        let mut any_finished = false;
        // Measured once for the episodes that end together (a pass over every weight).
        let mut ewc_penalty = None;
        for (g, act) in acted.iter().enumerate() {
            let bytes = world.replays[g].shape().bytes();
            let step = world.envs[g].recv()?;
            for (i, frame) in step.obs.chunks_exact(bytes).enumerate().take(act.picks.len()) {
                if step.reset[i] {
                    world.replays[g].push_start(i, frame);
                    continue;
                }
                let reward = if stage.dqn.clip_rewards {
                    step.rewards[i].clamp(-1.0, 1.0)
                } else {
                    step.rewards[i]
                };
                let terminal =
                    step.terminated[i] || (stage.env.terminal_on_life_loss && step.life_lost[i]);
                world.replays[g].push_step(i, frame, act.picks[i] as u8, reward, terminal);
            }
            world.obs[g].copy_from_slice(step.obs);
            self.state.advance(&mut agent.counters, act.picks.len() as u64, world.frame_skip);
            for end in step.finished {
                self.state.stage_episodes += 1;
                agent.counters.episodes += 1;
                meter.returns.push(end.raw_return);
                self.episode_steps = (self.episode_steps.0 + end.steps, self.episode_steps.1 + 1);
                if !any_finished {
                    ewc_penalty = agent.ewc_penalty().map(|p| p as f32);
                }
                let record = EpisodeRecord {
                    mean_loss: meter.mean_loss(),
                    ewc_penalty,
                    steps_per_s: meter.steps_per_s(self.state.stage_steps),
                    ..self.record(
                        "train",
                        stage,
                        &stage.games[g].name,
                        self.state.stage_episodes,
                        end,
                        act.epsilon,
                    )
                };
                self.log_episode(record, observer)?;
                any_finished = true;
            }
        }
        if any_finished {
            meter.reset_losses();
        }
        Ok(())
    }

    /// `update_every` agent steps per update, once every memory holds its share of a batch.
    fn learn(
        &mut self,
        index: usize,
        agent: &mut Agent,
        world: &mut World,
        meter: &mut StageMeter,
    ) -> Result<()> {
        let stage = &self.plan.stages[index];
        let dqn = &stage.dqn;
        let ready = agent.counters.agent_steps >= dqn.learning_starts
            && world
                .replays
                .iter()
                .zip(&world.batch_sizes)
                .all(|(r, &b)| b == 0 || r.len() >= b.max(1));
        while world.pending_updates >= 1.0 {
            world.pending_updates -= 1.0;
            if !ready {
                continue;
            }
            let beta = dqn.priority_beta(agent.counters.agent_steps);
            let into = (&mut world.batch, agent.host_threads());
            let Some(spans) =
                sample_mixed(&world.replays, &world.batch_sizes, beta, &mut agent.rng, into)
            else {
                continue;
            };
            let stats = agent.update(&world.batch, &world.heads);
            if !stats.loss.is_finite() {
                return Err(Error::Diverged {
                    stage: stage.name.clone(),
                    step: self.state.stage_steps,
                    loss: stats.loss,
                    recent: agent.recent_losses().to_vec(),
                });
            }
            for (g, (lo, hi)) in spans.iter().enumerate() {
                world.replays[g].update_priorities(
                    &world.batch.indices[*lo..*hi],
                    &stats.td_errors[*lo..*hi],
                    dqn.priority_eps,
                );
            }
            meter.add_loss(stats.loss);
        }
        Ok(())
    }

    fn progress(&self, index: usize, agent: &Agent, meter: &StageMeter) -> Progress {
        let stage = &self.plan.stages[index];
        Progress {
            stage: index,
            steps: self.state.stage_steps,
            frames: self.state.stage_frames,
            episodes: self.state.stage_episodes,
            done: self.budget_done(stage).min(1.0),
            steps_per_s: meter.steps_per_s(self.state.stage_steps),
            mean_return: meter.mean_return(),
            epsilon: agent.epsilon(),
            loss: meter.last_loss,
            run_done: self.run_done(index),
            loop_time: meter.loop_time,
        }
    }

    /// The whole run's fraction done, stages weighted by their agent steps: step and frame
    /// budgets are known, episode budgets are estimated from the mean length of this session's
    /// training episodes (none until one has finished).
    fn run_done(&self, index: usize) -> Option<f64> {
        let (sum, n) = self.episode_steps;
        let mean_len = (n > 0).then(|| sum as f64 / n as f64);
        let steps = |s: &StagePlan| s.agent_steps(mean_len);
        // Called every vector step: sums, no allocation.
        let stages = &self.plan.stages;
        let total: f64 = stages.iter().map(steps).sum::<Option<f64>>()?;
        let before: f64 = stages[..index].iter().map(steps).sum::<Option<f64>>()?;
        let done = before + steps(&stages[index])? * self.budget_done(&stages[index]).min(1.0);
        (total > 0.0).then(|| (done / total).clamp(0.0, 1.0))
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
}

/// A stage's running figures for progress lines and episode records.
struct StageMeter {
    started: Instant,
    start_steps: u64,
    returns: Vec<f64>,
    last_loss: Option<f32>,
    /// Losses of the updates since training episodes last ended, for the next ones that end.
    loss_sum: f64,
    loss_n: u64,
    loop_time: LoopTime,
}

impl StageMeter {
    fn new(start_steps: u64) -> Self {
        Self {
            started: Instant::now(),
            start_steps,
            returns: Vec::new(),
            last_loss: None,
            loss_sum: 0.0,
            loss_n: 0,
            loop_time: LoopTime::default(),
        }
    }
    /// One vector step's phases, from the times they began and the last ended.
    fn count_phases(&mut self, [started, sent, stored, learned]: [Instant; 4]) {
        let t = &mut self.loop_time;
        t.act_s += (sent - started).as_secs_f64();
        t.env_s += (stored - sent).as_secs_f64();
        t.learn_s += (learned - stored).as_secs_f64();
    }
    fn reset_losses(&mut self) {
        (self.loss_sum, self.loss_n) = (0.0, 0);
    }
    fn add_loss(&mut self, loss: f32) {
        self.loss_sum += loss as f64;
        self.loss_n += 1;
        self.last_loss = Some(loss);
    }
    fn mean_loss(&self) -> Option<f32> {
        (self.loss_n > 0).then(|| (self.loss_sum / self.loss_n as f64) as f32)
    }
    /// Agent steps per second of the stage so far; 0 in its first half second, when a rate
    /// over a few steps would mean nothing.
    fn steps_per_s(&self, stage_steps: u64) -> f64 {
        let elapsed = self.started.elapsed().as_secs_f64();
        if elapsed < 0.5 { 0.0 } else { (stage_steps - self.start_steps) as f64 / elapsed }
    }
    /// Mean raw return of the stage's last 100 episodes.
    fn mean_return(&self) -> Option<f64> {
        let recent = &self.returns[self.returns.len().saturating_sub(100)..];
        (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64)
    }
}

/// Whether a count going from `before` to `after` passed a multiple of `every` (0: never).
fn crossed(before: u64, after: u64, every: u64) -> bool {
    every > 0 && after / every > before / every
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_episodes_mean_loss_covers_every_update_since_the_last_episodes_ended() {
        let mut meter = StageMeter::new(0);
        assert_eq!(meter.mean_loss(), None, "no update yet");
        // Two learning phases (vector steps) before an episode ends: both count.
        meter.add_loss(1.0);
        meter.add_loss(2.0);
        meter.add_loss(6.0);
        assert_eq!(meter.mean_loss(), Some(3.0));
        assert_eq!(meter.last_loss, Some(6.0));
        meter.reset_losses();
        assert_eq!(meter.mean_loss(), None, "the next episode starts a new mean");
        meter.add_loss(4.0);
        assert_eq!(meter.mean_loss(), Some(4.0));
    }

    #[test]
    fn counts_cross_a_period_once() {
        assert!(crossed(99, 100, 100) && crossed(99, 250, 100));
        assert!(!crossed(100, 199, 100) && !crossed(5, 500, 0));
    }
}
