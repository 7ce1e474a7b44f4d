//! A stage's end, for the stages after it: the newest memories of the games a later stage
//! rehearses, kept beside the checkpoints, and elastic weight consolidation's anchors; and,
//! at a rehearsing stage's start, those kept memories added to its world.

use super::world::{World, batch_shares, mixed_batch};
use super::{Observer, Trainer};
use crate::agent::{Agent, Batch, GameHead};
use crate::curriculum::{EvalTarget, Rehearsal};
use crate::{Error, Result};

impl Trainer<'_> {
    /// At the end of stage `index`, the newest transitions of each of its games that a later
    /// stage rehearses, written beside the checkpoints (before the stage's own, so that a
    /// resume after it finds them).
    pub(super) fn keep_for_rehearsal(&self, index: usize, world: &World) -> Result<()> {
        let stage = &self.plan.stages[index];
        for (g, game) in stage.games.iter().enumerate() {
            let label = EvalTarget::new(game, &stage.env, true).label;
            let capacity = self
                .plan
                .stages
                .iter()
                .filter_map(|s| s.rehearse.as_ref())
                .filter(|r| r.games.iter().any(|k| k.from_stage == index && k.label == label))
                .map(|r| r.capacity)
                .max();
            if let Some(capacity) = capacity {
                let kept = world.replays[g].keep_newest(capacity);
                let path = self.run.kept_memory(index, &label);
                crate::fsutil::write_atomic_with(&path, |w| {
                    w.write_all(&1u64.to_le_bytes())?;
                    kept.write_to(w)
                })?;
            }
        }
        Ok(())
    }

    /// The kept memories of the games a stage rehearses, after its own games: each one more
    /// head (its legal actions) and an even part of the batch's rehearsal share.
    pub(super) fn add_rehearsal(
        &self,
        r: &Rehearsal,
        batch_size: usize,
        agent: &Agent,
        world: &mut World,
        observer: &mut dyn Observer,
    ) -> Result<()> {
        let shares = batch_shares(r.batch, &vec![1.0 / r.games.len() as f32; r.games.len()]);
        for (kept, share) in r.games.iter().zip(shares) {
            let path = self.run.kept_memory(kept.from_stage, &kept.label);
            let mut memory = Self::load_replays(&path, 1)?.pop().expect("one memory");
            memory.set_game(world.heads.len() as u16);
            world.heads.push(GameHead::new(&kept.game, agent.num_actions())?);
            world.replays.push(memory);
            world.batch_sizes.push(share);
        }
        observer.notice(&format!(
            "rehearsing {} ({} of every {} transitions a batch)",
            r.games.iter().map(|g| g.label.as_str()).collect::<Vec<_>>().join(", "),
            r.batch,
            batch_size
        ));
        Ok(())
    }

    /// Elastic weight consolidation at the end of stage `index`: the Fisher information of
    /// its TD loss over `fisher_batches` batches of its own memories anchors the weights it
    /// ended with (saved with the stage's checkpoint).
    pub(super) fn consolidate(&self, index: usize, agent: &mut Agent, world: &World) -> Result<()> {
        let Some(cfg) = &self.plan.stages[index].dqn.ewc else { return Ok(()) };
        let own = world.own_replays();
        let sizes = &world.batch_sizes[..own.len()];
        let mut rng = <rand_pcg::Pcg64 as rand::SeedableRng>::seed_from_u64(
            self.plan.seed.wrapping_add(31 * index as u64),
        );
        let batches: Vec<Batch> = (0..cfg.fisher_batches)
            .filter_map(|_| mixed_batch(own, sizes, 1.0, &mut rng).map(|(b, _)| b))
            .collect();
        if batches.is_empty() {
            return Err(Error::Invalid(format!(
                "stage `{}` ended with too little memory for elastic weight consolidation's Fisher estimate; raise its budget",
                self.plan.stages[index].name
            )));
        }
        let fisher = agent.fisher(batches, &world.heads);
        agent.consolidate(fisher);
        Ok(())
    }
}
