//! Every DQN hyperparameter, named and documented in one place, with the two presets.
//!
//! `paper` is the seed paper's setting. Its values are those of the PyTorch DQN tutorial it
//! cites, and where the paper is silent the tutorial's choices are kept (AdamW with amsgrad,
//! gradient values clipped at 100, one update per environment step, a 10,000-transition memory).
//! `nature` is Mnih et al. (2015) with Dopamine's Adam. `minatar` is the DQN in MinAtar's own
//! repository. docs/deviations.md lists where each departs from its source.

use serde::{Deserialize, Serialize};

use crate::problems::Problems;

/// A named starting point for [`DqnConfig`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    #[default]
    Paper,
    Nature,
    /// MinAtar's DQN (Young & Tian 2019, its `examples/dqn.py`): centered RMSProp, a
    /// 100,000-transition memory, an update every step, the target copied every 1,000.
    Minatar,
}

/// How epsilon falls from `start` to `end`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EpsilonDecay {
    /// `end + (start - end) * exp(-steps / decay_steps)` (the paper, the PyTorch tutorial).
    Exponential,
    /// Straight line reaching `end` after `decay_steps` (Nature DQN).
    Linear,
}

/// How the target network follows the online one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind", deny_unknown_fields)]
pub enum TargetUpdate {
    /// `target = tau * online + (1 - tau) * target` after every update.
    Soft { tau: f32 },
    /// Copy the online network every `every` updates.
    Hard { every: u64 },
}

/// The update rule of the online network's weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Optimizer {
    /// Adam, or AdamW with `weight_decay` (the presets' choice).
    #[default]
    Adam,
    /// RMSProp as PyTorch defines it, without momentum: Nature DQN's family, and what MinAtar's
    /// DQN uses (centered, `rmsprop_alpha` 0.95, `rmsprop_eps` 0.01).
    Rmsprop,
}

/// Which code computes the learner's forward and backward passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LearnerChoice {
    /// On the CPU: the host learner for the Nature CNN in float32 (oneDNN's float32 is no
    /// faster there), oneDNN for IMPALA's encoder (several times Burn's autodiff) and in
    /// bfloat16; Burn's autodiff for the other networks and on a GPU device
    /// (docs/performance.md).
    #[default]
    Auto,
    /// oneDNN's kernels (installed on first use) for the Nature and IMPALA encoders; the host
    /// learner (IMPALA: Burn's autodiff) if it cannot load.
    Onednn,
    /// The network written out on host memory (`model::host`).
    Host,
    /// Burn's autodiff on Burn modules (any backend).
    Autodiff,
}

pub use crate::model::Precision;

/// The DQN learner's hyperparameters. Steps are agent steps: one action of one environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DqnConfig {
    /// Transitions per learning batch.
    pub batch_size: usize,
    /// Discount factor.
    pub gamma: f32,
    /// `adam` or `rmsprop`.
    pub optimizer: Optimizer,
    /// The optimizer's learning rate.
    pub learning_rate: f32,
    /// Adam's beta1, beta2.
    pub adam_betas: [f32; 2],
    /// Adam's epsilon.
    pub adam_eps: f32,
    /// Decoupled weight decay (AdamW); 0 is plain Adam. PyTorch's AdamW default is 0.01.
    pub weight_decay: f32,
    /// AMSGrad: divide by the running maximum of the second moment.
    pub amsgrad: bool,
    /// RMSProp's smoothing constant of the squared gradients (PyTorch's `alpha`).
    pub rmsprop_alpha: f32,
    /// RMSProp's epsilon, added to the root of the (centered) second moment.
    pub rmsprop_eps: f32,
    /// Centered RMSProp: divide by the gradients' running standard deviation, not their root
    /// mean square.
    pub rmsprop_centered: bool,
    /// Clip every gradient element to [-v, v] (PyTorch's `clip_grad_value_`).
    pub grad_clip_value: Option<f32>,
    /// Rescale gradients whose global L2 norm exceeds this.
    pub grad_clip_norm: Option<f32>,
    /// Target network update rule.
    pub target_update: TargetUpdate,
    /// Epsilon at step 0.
    pub epsilon_start: f32,
    /// Epsilon once decayed.
    pub epsilon_end: f32,
    /// Decay constant (exponential) or length (linear), in agent steps.
    pub epsilon_decay_steps: f32,
    pub epsilon_decay: EpsilonDecay,
    /// Agent steps before the first update (the memory fills with at least this many).
    pub learning_starts: u64,
    /// One update per this many agent steps (1 = one update per environment step).
    pub update_every: u32,
    /// Replay memory size in transitions.
    pub replay_capacity: usize,
    /// Prioritized replay (Schaul et al. 2016): sample in proportion to |TD error|^alpha.
    pub prioritized: bool,
    pub priority_alpha: f32,
    /// Importance-sampling exponent at the start; annealed linearly to 1.
    pub priority_beta_start: f32,
    /// Agent steps over which beta reaches 1.
    pub priority_beta_steps: u64,
    /// Added to |TD error| so no transition gets priority zero.
    pub priority_eps: f32,
    /// Double DQN: the online network picks the next action, the target network values it.
    pub double_dqn: bool,
    /// Multi-step returns.
    pub n_step: usize,
    /// Huber loss threshold (1.0 is smooth L1).
    pub huber_delta: f32,
    /// Learner sees clipped rewards (sign, as in Nature DQN). Raw scores are always logged.
    pub clip_rewards: bool,
    /// Elastic weight consolidation against forgetting earlier stages (none by default).
    pub ewc: Option<super::ewc::EwcConfig>,
    /// Which code learns: `auto`, `onednn`, `host` or `autodiff`.
    pub learner: LearnerChoice,
    /// `f32` or `bf16` (oneDNN's products).
    pub precision: Precision,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self::preset(Preset::Paper)
    }
}

impl DqnConfig {
    pub fn preset(preset: Preset) -> Self {
        match preset {
            Preset::Paper => Self {
                batch_size: 128,
                gamma: 0.99,
                optimizer: Optimizer::Adam,
                learning_rate: 1e-4,
                adam_betas: [0.9, 0.999],
                adam_eps: 1e-8,
                weight_decay: 0.01,
                amsgrad: true,
                rmsprop_alpha: 0.95,
                rmsprop_eps: 0.01,
                rmsprop_centered: true,
                grad_clip_value: Some(100.0),
                grad_clip_norm: None,
                target_update: TargetUpdate::Soft { tau: 0.005 },
                epsilon_start: 0.9,
                epsilon_end: 0.05,
                epsilon_decay_steps: 1000.0,
                epsilon_decay: EpsilonDecay::Exponential,
                learning_starts: 128,
                update_every: 1,
                replay_capacity: 10_000,
                prioritized: true,
                priority_alpha: 0.6,
                priority_beta_start: 0.4,
                priority_beta_steps: 1_000_000,
                priority_eps: 1e-6,
                double_dqn: false,
                n_step: 1,
                huber_delta: 1.0,
                clip_rewards: true,
                ewc: None,
                learner: LearnerChoice::Auto,
                precision: Precision::F32,
            },
            Preset::Nature => Self {
                batch_size: 32,
                gamma: 0.99,
                optimizer: Optimizer::Adam,
                learning_rate: 1e-4,
                adam_betas: [0.9, 0.999],
                adam_eps: 1.5e-4,
                weight_decay: 0.0,
                amsgrad: false,
                rmsprop_alpha: 0.95,
                rmsprop_eps: 0.01,
                rmsprop_centered: true,
                grad_clip_value: None,
                grad_clip_norm: None,
                target_update: TargetUpdate::Hard { every: 8_000 },
                epsilon_start: 1.0,
                epsilon_end: 0.01,
                epsilon_decay_steps: 250_000.0,
                epsilon_decay: EpsilonDecay::Linear,
                learning_starts: 20_000,
                update_every: 4,
                replay_capacity: 1_000_000,
                prioritized: false,
                priority_alpha: 0.6,
                priority_beta_start: 0.4,
                priority_beta_steps: 1_000_000,
                priority_eps: 1e-6,
                double_dqn: false,
                n_step: 1,
                huber_delta: 1.0,
                clip_rewards: true,
                ewc: None,
                learner: LearnerChoice::Auto,
                precision: Precision::F32,
            },
            Preset::Minatar => Self {
                batch_size: 32,
                optimizer: Optimizer::Rmsprop,
                learning_rate: 2.5e-4,
                target_update: TargetUpdate::Hard { every: 1_000 },
                epsilon_start: 1.0,
                epsilon_end: 0.1,
                // The reference plays at random for its first 5,000 steps, then anneals over
                // 100,000: both reach 0.1 at step 105,000.
                epsilon_decay_steps: 105_000.0,
                learning_starts: 5_000,
                update_every: 1,
                replay_capacity: 100_000,
                prioritized: false,
                clip_rewards: false,
                ..Self::preset(Preset::Nature)
            },
        }
    }

    /// Epsilon after `steps` agent steps.
    pub fn epsilon(&self, steps: u64) -> f32 {
        let (s, e, d) = (self.epsilon_start, self.epsilon_end, self.epsilon_decay_steps.max(1e-9));
        match self.epsilon_decay {
            EpsilonDecay::Exponential => e + (s - e) * (-(steps as f32) / d).exp(),
            EpsilonDecay::Linear => s + (e - s) * (steps as f32 / d).min(1.0),
        }
    }

    /// Importance-sampling exponent after `steps` agent steps.
    pub fn priority_beta(&self, steps: u64) -> f32 {
        let f = (steps as f32 / self.priority_beta_steps.max(1) as f32).min(1.0);
        self.priority_beta_start + (1.0 - self.priority_beta_start) * f
    }

    /// Problems with the values, each naming its key: every float finite, every value in its
    /// range.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Problems::default();
        p.at_least_one("batch_size", self.batch_size as u64);
        if self.precision == Precision::Bf16
            && matches!(self.learner, LearnerChoice::Host | LearnerChoice::Autodiff)
        {
            let why = "precision = \"bf16\" is the oneDNN learner's: set learner = \"onednn\" or \"auto\"";
            p.0.push(why.into());
        }
        p.unit("gamma", self.gamma);
        p.positive("learning_rate", self.learning_rate);
        p.unit_open("adam_betas[0]", self.adam_betas[0]);
        p.unit_open("adam_betas[1]", self.adam_betas[1]);
        p.positive("adam_eps", self.adam_eps);
        p.non_negative("weight_decay", self.weight_decay);
        p.unit_open("rmsprop_alpha", self.rmsprop_alpha);
        p.positive("rmsprop_eps", self.rmsprop_eps);
        if self.optimizer == Optimizer::Rmsprop && (self.amsgrad || self.weight_decay > 0.0) {
            let why = "optimizer = \"rmsprop\" has no amsgrad or weight_decay: set amsgrad = false and weight_decay = 0";
            p.0.push(why.into());
        }
        if let Some(v) = self.grad_clip_value {
            p.positive("grad_clip_value", v);
        }
        if let Some(v) = self.grad_clip_norm {
            p.positive("grad_clip_norm", v);
        }
        match self.target_update {
            TargetUpdate::Soft { tau } => {
                p.check("target_update.tau", tau, tau > 0.0 && tau <= 1.0, "in (0, 1]")
            }
            TargetUpdate::Hard { every } => p.at_least_one("target_update.every", every),
        }
        p.unit("epsilon_start", self.epsilon_start);
        p.unit("epsilon_end", self.epsilon_end);
        p.positive("epsilon_decay_steps", self.epsilon_decay_steps);
        p.at_least_one("update_every", self.update_every.into());
        p.at_least_one("replay_capacity", self.replay_capacity as u64);
        if self.replay_capacity < self.batch_size {
            p.0.push(format!(
                "replay_capacity ({}) must hold at least one batch ({})",
                self.replay_capacity, self.batch_size
            ));
        }
        p.non_negative("priority_alpha", self.priority_alpha);
        p.unit("priority_beta_start", self.priority_beta_start);
        p.positive("priority_eps", self.priority_eps);
        p.at_least_one("n_step", self.n_step as u64);
        p.positive("huber_delta", self.huber_delta);
        if let Some(e) = &self.ewc {
            e.check(&mut p);
        }
        p.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_epsilon_follows_the_tutorial_formula() {
        let c = DqnConfig::preset(Preset::Paper);
        assert!((c.epsilon(0) - 0.9).abs() < 1e-6);
        let want = 0.05 + 0.85 * (-1.0f32).exp();
        assert!((c.epsilon(1000) - want).abs() < 1e-6);
        let n = DqnConfig::preset(Preset::Nature);
        assert!((n.epsilon(125_000) - 0.505).abs() < 1e-4);
        assert!((n.epsilon(10_000_000) - 0.01).abs() < 1e-6);
    }
}
