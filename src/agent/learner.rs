//! One DQN update: the (Double) DQN target from the target network over the next state's legal
//! actions, Huber loss weighted by importance weights, a fused Adam step, then the target
//! network follows (soft or hard).

use burn::prelude::*;

use super::config::TargetUpdate;
use super::replay::Batch;
use super::{Agent, GameHead};
use crate::model::{Input, mask_bias, params};

/// What one update measured.
#[derive(Debug, Clone, PartialEq)]
pub struct UpdateStats {
    pub loss: f32,
    /// Per-sample TD errors (for priorities).
    pub td_errors: Vec<f32>,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    pub mean_q: f32,
}

fn states(data: &[u8], frame_difference: bool, device: &Device) -> Input {
    Input::from_u8(data, frame_difference, device)
}

impl Agent {
    /// One gradient step on `batch`; `heads[g]` gives game `g`'s legal actions.
    pub fn update(&mut self, batch: Batch, heads: &[GameHead]) -> UpdateStats {
        let b = batch.len();
        let a = self.online.num_actions();
        let device = self.device().clone();
        let train_device = device.clone().autodiff();
        let masks: Vec<bool> = batch.games.iter().flat_map(|&g| heads[g as usize].mask.iter().copied()).collect();
        let bias = mask_bias(&masks, a, &device);

        // Target: r + gamma^m * Q_target(s', argmax over legal actions).
        let fd = self.online.frame_difference();
        let next = states(&batch.next_states, fd, &device);
        let q_next_target = self.target.forward_input(next.clone()) + bias.clone();
        let q_next = if self.dqn.double_dqn {
            let pick = (self.online.valid().forward_input(next) + bias).argmax(1);
            q_next_target.gather(1, pick)
        } else {
            q_next_target.max_dim(1)
        };
        let q_next: Vec<f32> = q_next.into_data().convert::<f32>().try_into_vec().expect("f32");
        let y: Vec<f32> = (0..b).map(|i| batch.rewards[i] + batch.discounts[i] * q_next[i]).collect();
        let y = Tensor::<2>::from_data(TensorData::new(y, [b, 1]), &train_device);

        let q = self.online.forward_input(states(&batch.states, fd, &train_device));
        let actions = Tensor::<2, Int>::from_data(TensorData::new(batch.actions, [b, 1]), &train_device);
        let q_sa = q.clone().gather(1, actions);
        let td = q_sa - y;
        let weights = Tensor::<2>::from_data(TensorData::new(batch.weights, [b, 1]), &train_device);
        let loss = (huber(td.clone(), self.dqn.huber_delta) * weights).mean();

        let loss_value: f32 = loss.clone().into_data().convert::<f32>().try_into_vec::<f32>().expect("f32")[0];
        let td_errors: Vec<f32> = td.inner().into_data().convert::<f32>().try_into_vec().expect("f32");
        let mean_q: f32 = q.inner().mean().into_data().convert::<f32>().try_into_vec::<f32>().expect("f32")[0];

        let grads = loss.backward();
        let (online, grad_norm) = self.optim.step(self.online.clone(), &grads, &self.dqn);
        self.online = online;
        self.counters.updates += 1;
        self.follow_target();
        self.recent_losses.push(loss_value);
        if self.recent_losses.len() > 10 {
            self.recent_losses.remove(0);
        }
        UpdateStats { loss: loss_value, td_errors, grad_norm, mean_q }
    }

    fn follow_target(&mut self) {
        match self.dqn.target_update {
            TargetUpdate::Soft { tau } => {
                let online = params::tensors(&self.online.valid());
                let target = std::mem::replace(&mut self.target, self.online.valid());
                self.target = params::map_params(target, |path, t| {
                    online.get(path).map(|o| t.mul_scalar(1.0 - tau) + o.clone().mul_scalar(tau))
                });
            }
            TargetUpdate::Hard { every } => {
                if self.counters.updates.is_multiple_of(every) {
                    self.target = self.online.valid();
                }
            }
        }
    }
}

/// Huber loss per element: quadratic within `delta`, linear beyond.
fn huber(x: Tensor<2>, delta: f32) -> Tensor<2> {
    let abs = x.abs();
    let quad = abs.clone().clamp_max(delta);
    let lin = abs - quad.clone();
    quad.clone() * quad * 0.5 + lin * delta
}
