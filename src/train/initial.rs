//! A stage's initial agent: fresh, then parts loaded by name from earlier weights (an earlier
//! stage, a checkpoint, an exported encoder) and frozen as the stage says.

use std::path::PathBuf;

use super::Trainer;
use crate::agent::Agent;
use crate::checkpoint::{self, Checkpoint};
use crate::curriculum::{OnHeadMismatch, PartInit, Source};
use crate::model::params;
use crate::{Error, Result};

impl Trainer<'_> {
    /// Builds a stage's agent: fresh, then loads and freezes parts as the stage says.
    pub(super) fn stage_agent(
        &self,
        index: usize,
        device: &burn::prelude::Device,
    ) -> Result<Agent> {
        let stage = &self.plan.stages[index];
        let net = self.plan.stage_network(index);
        let seed = self.plan.seed.wrapping_mul(1_000).wrapping_add(index as u64);
        let mut agent = Agent::new(net, stage.dqn.clone(), device, seed);
        let source: Option<(PathBuf, params::NamedParams)> = match &stage.source {
            Source::Fresh => None,
            Source::Stage(j) => {
                let p = self.run.stage_checkpoint(*j);
                let ck = Checkpoint::read(&p)?;
                // What the stages before anchored goes on with the weights they trained.
                if stage.dqn.ewc.is_some() {
                    agent.set_anchors(ck.ewc_anchors());
                }
                Some((p, ck.online()))
            }
            Source::Checkpoint(p) => Some((p.clone(), Checkpoint::read(p)?.online())),
        };
        let mut online = agent.online_params();
        if let Some(p) = &stage.import_encoder {
            let enc = checkpoint::import_encoder(p, self.plan.network.encoder_kind())?;
            params::merge_matching(&mut online, &enc, &["encoder"])
                .map_err(|m| Error::checkpoint(p, m))?;
        }
        if let Some((path, src)) = &source {
            if stage.encoder != PartInit::Fresh && stage.import_encoder.is_none() {
                params::merge_matching(&mut online, src, &["encoder"])
                    .map_err(|m| Error::checkpoint(path, m))?;
            }
            if stage.head != PartInit::Fresh {
                // A head that does not fit is refused whole: the fresh one stays.
                match params::merge_matching(&mut online, src, &["head"]) {
                    Ok(_) => {}
                    Err(m) if stage.on_head_mismatch == OnHeadMismatch::Error => {
                        return Err(Error::checkpoint(
                            path,
                            format!("head does not fit `{}`: {m}", stage.name),
                        ));
                    }
                    Err(_) => {}
                }
            }
        }
        agent.set_params(online.clone(), online);
        agent.freeze(stage.freeze_layers, false);
        Ok(agent)
    }
}
