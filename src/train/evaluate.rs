//! Evaluations while training (every `eval_every` steps and at each stage's end, into the
//! episode log as `eval`), the zero-shot evaluation after it, and the one place an episode
//! record is built.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use super::{Observer, Trainer};
use crate::agent::Agent;
use crate::checkpoint::Checkpoint;
use crate::curriculum::StagePlan;
use crate::env;
use crate::evaluation::{self, EvalResult};
use crate::run_dir::EpisodeRecord;
use crate::{Error, Result};

impl Trainer<'_> {
    /// Evaluates the agent (fresh envs, evaluation epsilon) on every game of the plan's
    /// evaluation matrix, or on the stage's own games when it has none, and logs each episode as
    /// `eval`; exploration and learning state are left as they were. Nothing is logged until
    /// every game is played, so an interrupt (`stop`) leaves no partial evaluation behind.
    pub(super) fn evaluate_all(
        &mut self,
        index: usize,
        agent: &mut Agent,
        stage_end: bool,
        observer: &mut dyn Observer,
        stop: &AtomicBool,
    ) -> Result<()> {
        let plan = self.plan;
        let stage = &plan.stages[index];
        let targets = plan.evaluation_targets(index);
        let rng = agent.rng.clone();
        let (episodes, epsilon) = (plan.eval_episodes, plan.eval_epsilon);
        let run_steps = self.state.run_steps;
        let played: Result<Vec<EvalResult>> = targets
            .iter()
            .enumerate()
            .map(|(g, t)| {
                let seed = plan.seed.wrapping_add(77_777 + run_steps + g as u64);
                evaluation::evaluate_or_stop(agent, &t.game, &t.env, episodes, epsilon, seed, stop)
            })
            .collect();
        agent.rng = rng;
        for (target, r) in targets.iter().zip(played?) {
            for (k, end) in r.episode_ends(target.env.frame_skip).iter().enumerate() {
                let record = EpisodeRecord {
                    stage_end,
                    ..self.record("eval", stage, &target.label, k as u64 + 1, end, epsilon)
                };
                self.log_episode(record, observer)?;
            }
        }
        Ok(())
    }

    /// The one place an episode record is built: the run's counts from the trainer, the
    /// episode's own figures from `end`.
    pub(super) fn record(
        &self,
        kind: &str,
        stage: &StagePlan,
        game: &str,
        episode: u64,
        end: &env::EpisodeEnd,
        epsilon: f32,
    ) -> EpisodeRecord {
        EpisodeRecord {
            kind: kind.into(),
            stage: stage.name.clone(),
            game: game.into(),
            episode,
            agent_steps: self.state.run_steps,
            frames: self.state.run_frames,
            raw_return: end.raw_return,
            clipped_return: end.clipped_return,
            length_steps: end.steps,
            length_frames: end.frames,
            truncated: end.truncated,
            mean_loss: None,
            ewc_penalty: None,
            epsilon,
            wall_s: self.started.elapsed().as_secs_f64(),
            steps_per_s: 0.0,
            stage_end: false,
        }
    }

    /// The plan's zero-shot evaluation after training, with `agent` (or the last stage's
    /// checkpoint on a resume that trained nothing), into `zero_shot.json` and the report.
    pub(super) fn zero_shot(
        &mut self,
        agent: Option<Agent>,
        last_checkpoint: Option<&PathBuf>,
        device: &burn::prelude::Device,
        observer: &mut dyn Observer,
        stop: &AtomicBool,
    ) -> Result<Vec<EvalResult>> {
        let Some(eval) = &self.plan.evaluate else { return Ok(Vec::new()) };
        let mut agent = match agent {
            Some(a) => a,
            None => {
                let path =
                    last_checkpoint.ok_or_else(|| Error::Invalid("nothing was trained".into()))?;
                Checkpoint::read(path)?.restore(device)?
            }
        };
        let mut results = Vec::new();
        for (gi, game) in eval.games.iter().enumerate() {
            let r = evaluation::evaluate_or_stop(
                &mut agent,
                game,
                &eval.env,
                eval.episodes,
                eval.epsilon,
                self.plan.seed.wrapping_add(10_000 + gi as u64),
                stop,
            )?;
            observer.evaluated(&r);
            results.push(r);
        }
        let json = serde_json::to_string_pretty(&results).expect("results serialize");
        crate::fsutil::write_atomic(&self.run.zero_shot_file(), json.as_bytes())?;
        self.write_report()?;
        Ok(results)
    }
}
