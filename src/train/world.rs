//! What one stage trains in ([`World`]): per game its environments, a replay memory, the
//! latest observations and a head; and the batches mixed from the games' memories.

use super::{Observer, Trainer};
use crate::Result;
use crate::agent::optim::Threads;
use crate::agent::{Agent, Batch, GameHead, Replay};
use crate::env::{self, VecEnv};

/// What one stage trains in: per game a vector env, a replay memory, the latest observations
/// and the head's action mapping.
pub(super) struct World {
    pub(super) envs: Vec<Box<dyn VecEnv>>,
    pub(super) replays: Vec<Replay>,
    pub(super) obs: Vec<Vec<u8>>,
    pub(super) heads: Vec<GameHead>,
    /// Each game's share of a batch.
    pub(super) batch_sizes: Vec<usize>,
    pub(super) frame_skip: u64,
    pub(super) update_every: u32,
    /// Updates earned and not yet done: one per `update_every` agent steps.
    pub(super) pending_updates: f64,
    /// The environment actions of one game's picks, reused every step.
    actions: Vec<u32>,
    /// The batch every update is sampled into, its buffers kept ([`sample_mixed`]).
    pub(super) batch: Batch,
}

/// What the agent chose in one game's environments this step.
pub(super) struct Acted {
    pub(super) picks: Vec<usize>,
    pub(super) epsilon: f32,
}

impl World {
    /// The memories of the stage's own games (kept memories of rehearsed games follow them
    /// and are saved once, when their stage ends).
    pub(super) fn own_replays(&self) -> &[Replay] {
        &self.replays[..self.envs.len()]
    }

    /// Acts in every game and sends the actions, so that all games' environments step at once
    /// (ale-py's C++ threads).
    pub(super) fn act_and_send(&mut self, agent: &mut Agent) -> Result<Vec<Acted>> {
        let mut acted = Vec::with_capacity(self.envs.len());
        for g in 0..self.envs.len() {
            let epsilon = agent.epsilon();
            let picks = agent.act(&self.obs[g], &self.heads[g], epsilon);
            self.actions.clear();
            self.actions.extend(picks.iter().map(|&a| self.heads[g].to_env[a].unwrap_or(0)));
            self.envs[g].send(&self.actions)?;
            self.pending_updates += picks.len() as f64 / self.update_every as f64;
            acted.push(Acted { picks, epsilon });
        }
        Ok(acted)
    }
}

impl Trainer<'_> {
    /// Environments and a memory per game (the stage's capacity split by batch share), reset
    /// and seeded; a resumed stage gets its saved memories back.
    pub(super) fn set_up_world(
        &mut self,
        index: usize,
        agent: &Agent,
        observer: &mut dyn Observer,
    ) -> Result<World> {
        let stage = &self.plan.stages[index];
        let dqn = &stage.dqn;
        let mut world = World {
            envs: Vec::new(),
            replays: Vec::new(),
            obs: Vec::new(),
            // Filled from each environment's own action set (all of them under
            // `full_action_space`), which the actions index.
            heads: Vec::new(),
            batch_sizes: batch_shares(
                dqn.batch_size - stage.rehearse.as_ref().map_or(0, |r| r.batch),
                &stage.weights,
            ),
            frame_skip: stage.env.frame_skip.max(1) as u64,
            update_every: dqn.update_every,
            pending_updates: 0.0,
            actions: Vec::new(),
            batch: Batch::default(),
        };
        for (g, game) in stage.games.iter().enumerate() {
            let mut env = env::make(game, &stage.env)?;
            world.heads.push(GameHead::new(env.spec(), agent.num_actions())?);
            let seed = self
                .plan
                .seed
                .wrapping_mul(7_919)
                .wrapping_add((index * 100 + g) as u64 + self.state.stage_steps);
            let first = env.reset(seed)?.to_vec();
            let n = env.num_envs();
            let capacity = ((dqn.replay_capacity as f32 * stage.weights[g]).ceil() as usize)
                .max(dqn.batch_size);
            world.replays.push(Replay::new(
                game.obs_shape(),
                capacity,
                &vec![g as u16; n],
                dqn.prioritized,
                dqn.priority_alpha,
                dqn.gamma,
                dqn.n_step,
            ));
            world.envs.push(env);
            world.obs.push(first);
        }
        if let Some(p) = self.resume_replay.take() {
            world.replays = Self::load_replays(&p, stage.games.len())?;
            observer.notice(&format!("replay memory restored from {}", p.display()));
        }
        // Every environment's first frame starts an episode (also after a restore: the
        // environments restarted).
        for (g, replay) in world.replays.iter_mut().enumerate() {
            for (i, frame) in world.obs[g].chunks_exact(replay.shape().bytes()).enumerate() {
                replay.push_start(i, frame);
            }
        }
        if let Some(r) = &stage.rehearse {
            self.add_rehearsal(r, dqn.batch_size, agent, &mut world, observer)?;
        }
        Ok(world)
    }
}

/// Splits a batch of `total` by `weights`, summing exactly to `total`.
pub(super) fn batch_shares(total: usize, weights: &[f32]) -> Vec<usize> {
    let mut sizes: Vec<usize> =
        weights.iter().map(|w| (w * total as f32).floor() as usize).collect();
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

/// One batch mixing the games' memories by their shares, sampled into `out` (emptied first,
/// its buffers kept), the observations gathered on `threads`; returns each game's span in it,
/// or None where a memory could not give its share.
pub(crate) fn sample_mixed(
    replays: &[Replay],
    sizes: &[usize],
    beta: f32,
    rng: &mut impl rand::Rng,
    (out, threads): (&mut Batch, Threads),
) -> Option<Vec<(usize, usize)>> {
    out.clear();
    let mut spans = Vec::with_capacity(replays.len());
    for (r, &b) in replays.iter().zip(sizes) {
        let lo = out.len();
        if b > 0 && !r.sample_into(out, b, beta, rng, threads) {
            return None;
        }
        spans.push((lo, out.len()));
    }
    Some(spans)
}

/// [`sample_mixed`] into a batch of its own, gathered on Rayon's threads.
pub(crate) fn mixed_batch(
    replays: &[Replay],
    sizes: &[usize],
    beta: f32,
    rng: &mut impl rand::Rng,
) -> Option<(Batch, Vec<(usize, usize)>)> {
    let mut out = Batch::default();
    let spans = sample_mixed(replays, sizes, beta, rng, (&mut out, Threads::Rayon))?;
    Some((out, spans))
}
