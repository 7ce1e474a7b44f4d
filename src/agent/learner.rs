//! One DQN update: the (Double) DQN target from the target network over the next state's legal
//! actions, Huber loss weighted by importance weights, a fused Adam step, then the target
//! network follows (soft or hard).

use std::collections::BTreeMap;

use burn::prelude::*;

use super::config::TargetUpdate;
use super::optim::{Follow, HostStep, Threads};
use super::replay::Batch;
use super::{Agent, GameHead, Networks};
use crate::model::{Input, greedy, host, mask_bias, onednn, params};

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

fn states(data: &[u8], net: &crate::model::QNetworkConfig, device: &Device) -> Input {
    let patches = crate::model::takes_patches(net.encoder_kind(), device);
    Input::from_u8(data, net.input(), net.frame_difference, patches, device)
}

/// The (Double) DQN target `r + gamma^m * Q_target(s', a*)`, `a*` the greedy legal action of
/// the online network's `online_next` (Double DQN) or of the target's own `qt`.
fn td_targets(
    batch: &Batch,
    qt: &[f32],
    online_next: Option<&[f32]>,
    masks: &[bool],
    a: usize,
) -> Vec<f32> {
    let pick = greedy(online_next.unwrap_or(qt), masks, a);
    (0..batch.len()).map(|i| batch.rewards[i] + batch.discounts[i] * qt[i * a + pick[i]]).collect()
}

/// The host learners' loss gradient: sample `i`'s importance-weighted Huber gradient on its
/// taken action, the batch mean included.
fn huber_grad<'a>(
    batch: &'a Batch,
    y: &'a [f32],
    delta: f32,
) -> impl Fn(usize, &[f32], &mut [f32]) + Sync + 'a {
    let b = y.len() as f32;
    move |i, q, dq| {
        let act = batch.actions[i] as usize;
        dq[act] = batch.weights[i] * (q[act] - y[i]).clamp(-delta, delta) / b;
    }
}

/// What a host-weights update measured: TD errors of the taken actions against `y`, the
/// importance-weighted Huber loss, the mean Q-value (`grad_norm` is the optimizer's to fill).
fn td_stats(q: &[f32], y: &[f32], batch: &Batch, a: usize, delta: f32) -> UpdateStats {
    let b = y.len();
    let td_errors: Vec<f32> = (0..b).map(|i| q[i * a + batch.actions[i] as usize] - y[i]).collect();
    let loss = td_errors
        .iter()
        .zip(&batch.weights)
        .map(|(&td, &w)| w * huber_value(td, delta))
        .sum::<f32>()
        / b as f32;
    let mean_q = q.iter().sum::<f32>() / q.len() as f32;
    UpdateStats { loss, td_errors, grad_norm: 0.0, mean_q }
}

/// Gradients on the host by parameter path.
pub type Grads = BTreeMap<String, Vec<f32>>;

impl Agent {
    /// One gradient step on `batch`; `heads[g]` gives game `g`'s legal actions. With anchors
    /// from earlier stages (elastic weight consolidation) their penalty's gradient joins the
    /// TD loss's before the optimizer sees it.
    pub fn update(&mut self, batch: &Batch, heads: &[GameHead]) -> UpdateStats {
        let ewc = self.dqn.ewc.as_ref().map(|c| c.lambda).filter(|_| !self.ewc.by_path.is_empty());
        let (mut stats, grads) = self.gradients(batch, heads, ewc);
        stats.grad_norm = match self.nets {
            Networks::Host { .. } => self.step_host(grads),
            Networks::Modules { .. } => self.step_modules(grads),
        };
        self.counters.updates += 1;
        self.follow_target();
        self.recent_losses.push(stats.loss);
        if self.recent_losses.len() > 10 {
            self.recent_losses.remove(0);
        }
        stats
    }

    /// The threads the host's passes of its updates run on: oneDNN's OpenMP team on the
    /// oneDNN learner, Rayon's pool otherwise. A trainer gathers its batches on them too
    /// ([`crate::agent::Replay::sample_into`]).
    pub fn host_threads(&self) -> Threads {
        if self.onednn.is_some() { Threads::OpenMp } else { Threads::Rayon }
    }

    /// The optimizer's step on host weights; returns the gradients' norm. A soft target
    /// follows in the same pass, on the learner's threads, and on oneDNN the pass writes both
    /// networks' new weights into the layouts oneDNN read their last versions in too
    /// ([`onednn::KeptWeights::step`]).
    fn step_host(&mut self, grads: Grads) -> f32 {
        let threads = self.host_threads();
        let Networks::Host { online, target } = &mut self.nets else { unreachable!("host") };
        let tau = match self.dqn.target_update {
            TargetUpdate::Soft { tau } => Some(tau),
            TargetUpdate::Hard { .. } => None,
        };
        let old = (self.online_version, tau.map(|_| self.target_version));
        let kept = self.onednn.as_deref().map(|net| {
            net.kept().step(online.keys().map(String::as_str), |p| grads.contains_key(p), old)
        });
        let none = onednn::Copies::default();
        let copies = kept.as_ref().map_or(&none, |step| &step.copies);
        let follow = tau.map(|tau| Follow { target, tau });
        let how = HostStep { follow, threads, copies };
        let norm = self.optim.step_host_by_path(online, grads, &self.dqn, how);
        let versions = match kept {
            Some(step) => step.done(),
            None => (onednn::next_version(), tau.map(|_| onednn::next_version())),
        };
        self.online_changed_to(versions.0);
        if let Some(v) = versions.1 {
            self.target_version = v;
        }
        norm
    }

    /// The optimizer's step on Burn modules; returns the gradients' norm.
    fn step_modules(&mut self, grads: Grads) -> f32 {
        let Networks::Modules { online, .. } = &mut self.nets else { unreachable!("modules") };
        let (new_online, norm) = self.optim.step_by_path(online.clone(), grads, &self.dqn);
        *online = new_online;
        self.online_changed();
        norm
    }

    /// The TD loss's gradients on `batch` by parameter path, and what the loss measured
    /// (`grad_norm` is left for the optimizer step to fill in). Nothing changes.
    pub fn td_gradients(&mut self, batch: &Batch, heads: &[GameHead]) -> (UpdateStats, Grads) {
        self.gradients(batch, heads, None)
    }

    /// [`Self::td_gradients`], with elastic weight consolidation's penalty at `ewc` (its
    /// lambda) when given: the autodiff learner adds it to its loss on its device, the host
    /// learners add its gradient on the host. What the loss measured stays the TD loss's.
    fn gradients(
        &mut self,
        batch: &Batch,
        heads: &[GameHead],
        ewc: Option<f32>,
    ) -> (UpdateStats, Grads) {
        let masks: Vec<bool> =
            batch.games.iter().flat_map(|&g| heads[g as usize].mask.iter().copied()).collect();
        let Networks::Host { .. } = self.nets else {
            return self.gradients_modules(batch, &masks, ewc);
        };
        let (stats, mut grads) = if self.onednn.is_some() {
            self.gradients_onednn(batch, &masks)
        } else {
            self.gradients_host(batch, &masks)
        };
        if let (Some(lambda), Networks::Host { online, .. }) = (ewc, &self.nets) {
            self.ewc.add_gradient(lambda, &mut grads, |p| online.get(p).map(|t| t.data.as_slice()));
        }
        (stats, grads)
    }

    /// The diagonal Fisher information of the TD loss: the mean of the squared gradients of
    /// `batches`, by parameter path.
    pub fn fisher(
        &mut self,
        batches: impl IntoIterator<Item = Batch>,
        heads: &[GameHead],
    ) -> Grads {
        let mut sum = Grads::new();
        let mut n = 0usize;
        for batch in batches {
            let (_, grads) = self.td_gradients(&batch, heads);
            super::ewc::accumulate_squares(&mut sum, &grads);
            n += 1;
        }
        let scale = 1.0 / n.max(1) as f32;
        sum.values_mut().for_each(|v| v.iter_mut().for_each(|x| *x *= scale));
        sum
    }

    /// Anchors the current weights with `fisher` for the stages that follow
    /// ([`super::ewc::Anchors::consolidate`]); a no-op without `agent.ewc`.
    pub fn consolidate(&mut self, fisher: Grads) {
        let Some(cfg) = self.dqn.ewc.clone() else { return };
        let theta = self.online_params();
        self.ewc.consolidate(fisher, |p| theta.get(p).map(|t| t.data.clone()), &cfg);
        self.anchors_changed();
    }

    /// The CPU learner: the network's own forward and backward on host memory.
    fn gradients_host(&mut self, batch: &Batch, masks: &[bool]) -> (UpdateStats, Grads) {
        let Networks::Host { online, target } = &mut self.nets else {
            unreachable!("host networks")
        };
        let ws = &mut *self.workspace.lock().unwrap_or_else(|e| e.into_inner());
        let (b, a) = (batch.len(), self.net.num_actions);
        let frozen = host::Frozen { conv_layers: self.frozen_conv_layers, head: self.frozen_head };

        let delta = self.dqn.huber_delta;
        // The online weights change in this update: their arrangement from the last acting
        // step serves it once more, then goes.
        let conv = self
            .online_conv
            .get_mut()
            .unwrap_or_else(|e| e.into_inner())
            .take()
            .unwrap_or_else(|| host::ConvWeights::arrange(online, &self.net));
        let (q, y, grads) = {
            // The online network's GEMM layout serves the Double DQN pick and the update.
            let o = host::Net::with_conv(online, &self.net, &conv);
            // Target: r + gamma^m * Q_target(s', argmax over legal actions).
            let qt = host::Net::new(target, &self.net).forward(ws, &batch.next_states, b);
            let online_next = self.dqn.double_dqn.then(|| o.forward(ws, &batch.next_states, b));
            let y = td_targets(batch, &qt, online_next.as_deref(), masks, a);
            let grad = huber_grad(batch, &y, delta);
            let (q, grads) = o.forward_backward(ws, &batch.states, b, frozen, grad);
            (q, y, grads)
        };
        let grads: Grads = grads.into_iter().map(|(k, t)| (k, t.data)).collect();
        (td_stats(&q, &y, batch, a, delta), grads)
    }

    /// The host-held weights' passes on oneDNN ([`crate::model::onednn::Net`]): the
    /// same target, loss and gradients as [`Self::gradients_host`].
    fn gradients_onednn(&mut self, batch: &Batch, masks: &[bool]) -> (UpdateStats, Grads) {
        let Networks::Host { online, target } = &self.nets else { unreachable!("host networks") };
        let net = self.onednn.as_ref().expect("a oneDNN learner").clone();
        let (b, a) = (batch.len(), self.net.num_actions);
        let frozen = host::Frozen { conv_layers: self.frozen_conv_layers, head: self.frozen_head };
        let delta = self.dqn.huber_delta;
        let fail = |e: String| -> ! { panic!("oneDNN learner: {e}") };
        let forward = |p| net.forward(p, &batch.next_states, b).unwrap_or_else(|e| fail(e));
        let qt = forward(onednn::Weights { params: target, version: Some(self.target_version) });
        let online = onednn::Weights { params: online, version: Some(self.online_version) };
        let online_next = self.dqn.double_dqn.then(|| forward(online));
        let y = td_targets(batch, &qt, online_next.as_deref(), masks, a);
        let grad = huber_grad(batch, &y, delta);
        let (q, grads) = net
            .forward_backward(online, &batch.states, b, frozen, grad)
            .unwrap_or_else(|e| fail(e));
        let grads: Grads = grads.into_iter().map(|(k, t)| (k, t.data)).collect();
        (td_stats(&q, &y, batch, a, delta), grads)
    }

    /// Burn's autodiff on Burn modules (any backend); with `ewc` (its lambda) the loss that
    /// goes backward carries the anchors' penalty, computed on the device.
    fn gradients_modules(
        &mut self,
        batch: &Batch,
        masks: &[bool],
        ewc: Option<f32>,
    ) -> (UpdateStats, Grads) {
        let Networks::Modules { online, target } = &mut self.nets else {
            unreachable!("module networks")
        };
        let b = batch.len();
        let a = online.num_actions();
        let device = self.device.clone();
        let train_device = device.clone().autodiff();
        let bias = mask_bias(masks, a, &device);

        // Target: r + gamma^m * Q_target(s', argmax over legal actions).
        let net = &self.net;
        let next = states(&batch.next_states, net, &device);
        let q_next_target = target.forward_input(next.clone()) + bias.clone();
        let q_next = if self.dqn.double_dqn {
            let pick = (online.valid().forward_input(next) + bias).argmax(1);
            q_next_target.gather(1, pick)
        } else {
            q_next_target.max_dim(1)
        };
        let q_next: Vec<f32> = q_next.into_data().convert::<f32>().try_into_vec().expect("f32");
        let y: Vec<f32> =
            (0..b).map(|i| batch.rewards[i] + batch.discounts[i] * q_next[i]).collect();
        let y = Tensor::<2>::from_data(TensorData::new(y, [b, 1]), &train_device);

        let q = online.forward_input(states(&batch.states, net, &train_device));
        let actions = Tensor::<2, Int>::from_data(
            TensorData::new(batch.actions.clone(), [b, 1]),
            &train_device,
        );
        let q_sa = q.clone().gather(1, actions);
        let td = q_sa - y;
        let weights =
            Tensor::<2>::from_data(TensorData::new(batch.weights.clone(), [b, 1]), &train_device);
        let loss = (huber(td.clone(), self.dqn.huber_delta) * weights).mean();

        let loss_value: f32 =
            loss.clone().into_data().convert::<f32>().try_into_vec::<f32>().expect("f32")[0];
        let td_errors: Vec<f32> =
            td.inner().into_data().convert::<f32>().try_into_vec().expect("f32");
        let mean_q: f32 =
            q.inner().mean().into_data().convert::<f32>().try_into_vec::<f32>().expect("f32")[0];

        let penalty = ewc.and_then(|lambda| self.ewc_on_device.as_ref()?.penalty(online, lambda));
        let loss = match penalty {
            Some(p) => loss + p,
            None => loss,
        };
        let grads = super::optim::grads_by_path(online, &loss.backward());
        (UpdateStats { loss: loss_value, td_errors, grad_norm: 0.0, mean_q }, grads)
    }

    fn follow_target(&mut self) {
        let hard_copy = match self.dqn.target_update {
            TargetUpdate::Soft { .. } => false,
            TargetUpdate::Hard { every } => self.counters.updates.is_multiple_of(every),
        };
        match (&mut self.nets, self.dqn.target_update) {
            (Networks::Modules { online, target }, TargetUpdate::Soft { tau }) => {
                let online = params::tensors(&online.valid());
                *target = params::map_params(target.clone(), |path, t| {
                    online.get(path).map(|o| t.mul_scalar(1.0 - tau) + o.clone().mul_scalar(tau))
                });
            }
            // The optimizer's step moved it ([`Follow`]) and named its version.
            (Networks::Host { .. }, TargetUpdate::Soft { .. }) => return,
            (Networks::Modules { online, target }, TargetUpdate::Hard { .. }) if hard_copy => {
                *target = online.valid()
            }
            (Networks::Host { online, target }, TargetUpdate::Hard { .. }) if hard_copy => {
                target.clone_from(online)
            }
            _ => return,
        }
        self.target_version = crate::model::onednn::next_version();
    }
}

fn huber_value(x: f32, delta: f32) -> f32 {
    let abs = x.abs();
    let quad = abs.min(delta);
    0.5 * quad * quad + (abs - quad) * delta
}

/// Huber loss per element: quadratic within `delta`, linear beyond.
fn huber(x: Tensor<2>, delta: f32) -> Tensor<2> {
    let abs = x.abs();
    let quad = abs.clone().clamp_max(delta);
    let lin = abs - quad.clone();
    quad.clone() * quad * 0.5 + lin * delta
}
