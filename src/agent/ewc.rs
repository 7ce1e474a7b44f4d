//! Elastic weight consolidation (Kirkpatrick et al. 2017) against forgetting: when a stage
//! ends, the diagonal Fisher information of its TD loss (squared per-batch gradients, averaged
//! over batches of its memory) and the weights it ended with become an anchor, and later
//! stages add `lambda / 2 * sum_i F_i (theta_i - theta*_i)^2` to their loss.
//!
//! Plain EWC keeps one quadratic per finished stage; their sum is again one quadratic,
//! `sum_t F_t (theta - theta*_t)^2 = F theta^2 - 2 G theta + C` with `F = sum_t F_t`,
//! `G = sum_t F_t theta*_t` and `C = sum_t F_t theta*_t^2`, so the anchors are three numbers per
//! weight whatever the number of stages. Online EWC (Schwarz et al. 2018) keeps one running
//! Fisher, `F = decay * F + F_new`, anchored at the newest weights. The penalty's gradient,
//! `lambda (F theta - G)`, is added to the TD loss's gradient by parameter path before the
//! optimizer step on the host learners; Burn's autodiff learner adds the penalty itself to
//! its loss on its device ([`DeviceAnchors`]), so that the gradient comes out of the same
//! backward pass.

use std::collections::BTreeMap;

use burn::module::{ModuleVisitor, Param};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// `agent.ewc = { lambda = 500.0, fisher_batches = 100 }` (and `online = true, decay = 0.99`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EwcConfig {
    /// Strength of the penalty.
    pub lambda: f32,
    /// Batches of the finished stage's memory whose squared gradients estimate the Fisher.
    #[serde(default = "default_fisher_batches")]
    pub fisher_batches: usize,
    /// One running Fisher anchored at the newest weights, instead of one anchor per stage.
    #[serde(default)]
    pub online: bool,
    /// Online EWC: the old Fisher's weight when a new one is added.
    #[serde(default = "default_decay")]
    pub decay: f32,
}

fn default_fisher_batches() -> usize {
    100
}
fn default_decay() -> f32 {
    1.0
}

impl EwcConfig {
    /// Range problems, each naming its key.
    pub(crate) fn check(&self, p: &mut crate::problems::Problems) {
        p.non_negative("ewc.lambda", self.lambda);
        p.at_least_one("ewc.fisher_batches", self.fisher_batches as u64);
        p.check("ewc.decay", self.decay, self.decay > 0.0 && self.decay <= 1.0, "in (0, 1]");
    }
}

/// One anchor term per parameter path: `F`, `G` and `C` of the module docs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Anchor {
    pub fisher: Vec<f32>,
    /// `sum_t F_t theta*_t`.
    pub weighted: Vec<f32>,
    /// `sum_t F_t theta*_t^2`, summed over the tensor.
    pub constant: f64,
}

impl Anchor {
    /// Whether it anchors a parameter of `len` values: one anchored under another shape (a
    /// checkpoint's, in a network of another size) holds nothing, on either learner.
    pub fn fits(&self, len: usize) -> bool {
        self.fisher.len() == len
    }
}

/// The anchors of every parameter a finished stage trained.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Anchors {
    pub by_path: BTreeMap<String, Anchor>,
}

impl Anchors {
    /// Adds a finished stage's Fisher `fisher` (by path) at its final weights `theta`.
    pub fn consolidate(
        &mut self,
        fisher: BTreeMap<String, Vec<f32>>,
        theta: impl Fn(&str) -> Option<Vec<f32>>,
        cfg: &EwcConfig,
    ) {
        for (path, f_new) in fisher {
            let Some(t) = theta(&path) else { continue };
            let a = self.by_path.entry(path).or_default();
            if a.fisher.len() != f_new.len() {
                *a = Anchor { fisher: vec![0.0; f_new.len()], ..Default::default() };
            }
            if cfg.online {
                a.fisher.iter_mut().zip(&f_new).for_each(|(f, n)| *f = cfg.decay * *f + n);
                a.weighted = a.fisher.iter().zip(&t).map(|(f, t)| f * t).collect();
                a.constant = a.fisher.iter().zip(&t).map(|(f, t)| f64::from(f * t * t)).sum();
            } else {
                if a.weighted.len() != f_new.len() {
                    a.weighted = vec![0.0; f_new.len()];
                }
                for i in 0..f_new.len() {
                    a.fisher[i] += f_new[i];
                    a.weighted[i] += f_new[i] * t[i];
                    a.constant += f64::from(f_new[i] * t[i] * t[i]);
                }
            }
        }
    }

    /// `lambda / 2 * sum (F theta^2 - 2 G theta + C)` over the anchored paths that `theta`
    /// gives values for (summed in f64: near the anchor the terms nearly cancel).
    pub fn penalty<'a>(&self, lambda: f32, theta: impl Fn(&str) -> Option<&'a [f32]>) -> f64 {
        let mut sum = 0.0f64;
        for (path, a) in &self.by_path {
            let Some(t) = theta(path).filter(|t| a.fits(t.len())) else { continue };
            let q: f64 = t
                .iter()
                .zip(&a.fisher)
                .zip(&a.weighted)
                .map(|((&t, &f), &g)| {
                    let (t, f, g) = (f64::from(t), f64::from(f), f64::from(g));
                    f * t * t - 2.0 * g * t
                })
                .sum();
            sum += q + a.constant;
        }
        // A sum of squares; rounding in the stored G and C can leave it a hair below zero.
        0.5 * f64::from(lambda) * sum.max(0.0)
    }

    /// Adds the penalty's gradient `lambda (F theta - G)` to every gradient in `grads` (the
    /// parameters being trained); `theta` gives a parameter's current values.
    pub fn add_gradient<'a>(
        &self,
        lambda: f32,
        grads: &mut BTreeMap<String, Vec<f32>>,
        theta: impl Fn(&str) -> Option<&'a [f32]>,
    ) {
        for (path, g) in grads.iter_mut() {
            let Some(a) = self.by_path.get(path) else { continue };
            let Some(t) = theta(path).filter(|t| a.fits(t.len())) else { continue };
            for (((g, &t), &f), &w) in g.iter_mut().zip(t).zip(&a.fisher).zip(&a.weighted) {
                *g += lambda * (f * t - w);
            }
        }
    }
}

/// The anchors' `F` and `G` as constant tensors on the autodiff learner's device, made once
/// whenever the anchors change. That learner adds [`DeviceAnchors::penalty`] to its TD loss
/// there, so the penalty's gradient `lambda (F theta - G)` comes out of the loss's own
/// backward pass: no copy of the weights to the host per update, as a GPU wants.
pub struct DeviceAnchors {
    by_path: BTreeMap<String, (Tensor<1>, Tensor<1>)>,
}

impl DeviceAnchors {
    /// `anchors` on `device` (the learner's autodiff device).
    pub fn new(anchors: &Anchors, device: &Device) -> Self {
        let tensor =
            |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), device);
        let by_path = anchors
            .by_path
            .iter()
            .map(|(path, a)| (path.clone(), (tensor(&a.fisher), tensor(&a.weighted))))
            .collect();
        Self { by_path }
    }

    /// `lambda / 2 * sum (F theta^2 - 2 G theta)` over `module`'s anchored parameters, a
    /// tensor of one element in the module's graph: the penalty of [`Anchors::penalty`] less
    /// its constant `C`, which has no gradient (so not a value to report: near the anchor the
    /// terms nearly cancel, which the host sums in f64). None where nothing is anchored.
    pub fn penalty<M: Module>(&self, module: &M, lambda: f32) -> Option<Tensor<1>> {
        struct Sum<'a> {
            anchors: &'a DeviceAnchors,
            stack: Vec<String>,
            sum: Option<Tensor<1>>,
        }
        impl ModuleVisitor for Sum<'_> {
            fn enter_module(&mut self, name: &str, container: &str) {
                crate::model::params::enter(&mut self.stack, name, container);
            }
            fn exit_module(&mut self, _: &str, container: &str) {
                crate::model::params::exit(&mut self.stack, container);
            }
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let Some((f, g)) = self.anchors.by_path.get(&self.stack.join(".")) else { return };
                let theta = param.val();
                let n = theta.shape().num_elements();
                if f.dims()[0] != n {
                    return; // anchored under another shape: [`Anchor::fits`] on the device
                }
                let theta: Tensor<1> = theta.reshape([n]);
                let term =
                    (f.clone() * theta.clone() * theta.clone() - g.clone() * theta * 2.0).sum();
                self.sum = Some(match self.sum.take() {
                    Some(s) => s + term,
                    None => term,
                });
            }
        }
        let mut sum = Sum { anchors: self, stack: Vec::new(), sum: None };
        module.visit(&mut sum);
        sum.sum.map(|s| s * (0.5 * lambda))
    }
}

/// Adds `g * g` to `sum`, elementwise, for every path of `grads`.
pub fn accumulate_squares(
    sum: &mut BTreeMap<String, Vec<f32>>,
    grads: &BTreeMap<String, Vec<f32>>,
) {
    for (path, g) in grads {
        let s = sum.entry(path.clone()).or_insert_with(|| vec![0.0; g.len()]);
        s.iter_mut().zip(g).for_each(|(s, g)| *s += g * g);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(v: &[(&str, Vec<f32>)]) -> BTreeMap<String, Vec<f32>> {
        v.iter().map(|(k, x)| (k.to_string(), x.clone())).collect()
    }

    fn at(a: &Anchors, lambda: f32, theta: &BTreeMap<String, Vec<f32>>) -> f64 {
        a.penalty(lambda, |p| theta.get(p).map(Vec::as_slice))
    }

    #[test]
    fn the_gradient_is_the_penalty_s_derivative_and_stages_add_up() {
        let cfg = EwcConfig { lambda: 3.0, fisher_batches: 1, online: false, decay: 1.0 };
        let mut anchors = Anchors::default();
        let stage1 = map(&[("w", vec![1.0, 2.0, 0.5])]);
        let stage2 = map(&[("w", vec![-1.0, 0.0, 1.5])]);
        anchors.consolidate(map(&[("w", vec![0.5, 0.1, 2.0])]), |p| stage1.get(p).cloned(), &cfg);
        anchors.consolidate(map(&[("w", vec![0.2, 0.3, 1.0])]), |p| stage2.get(p).cloned(), &cfg);
        let theta = map(&[("w", vec![0.3, -0.7, 1.1])]);
        // Against the two quadratics written out.
        let direct: f64 = [(&stage1, [0.5, 0.1, 2.0]), (&stage2, [0.2, 0.3, 1.0])]
            .iter()
            .map(|(star, f)| {
                (0..3)
                    .map(|i| f64::from(f[i] * (theta["w"][i] - star["w"][i]).powi(2)))
                    .sum::<f64>()
            })
            .sum::<f64>()
            * 1.5;
        assert!((at(&anchors, 3.0, &theta) - direct).abs() < 1e-5, "{direct}");
        let mut grads = map(&[("w", vec![0.0; 3])]);
        anchors.add_gradient(3.0, &mut grads, |p| theta.get(p).map(Vec::as_slice));
        for (i, &analytic) in grads["w"].iter().enumerate() {
            let h = 1e-3f32;
            let mut up = theta.clone();
            up.get_mut("w").unwrap()[i] += h;
            let mut down = theta.clone();
            down.get_mut("w").unwrap()[i] -= h;
            let numeric = (at(&anchors, 3.0, &up) - at(&anchors, 3.0, &down)) / f64::from(2.0 * h);
            assert!((f64::from(analytic) - numeric).abs() < 1e-3, "{i}: {numeric}");
        }
        // At the anchor of a single stage the penalty and its gradient are zero.
        let mut one = Anchors::default();
        one.consolidate(map(&[("w", vec![0.5, 0.1, 2.0])]), |p| stage1.get(p).cloned(), &cfg);
        assert!(at(&one, 3.0, &stage1).abs() < 1e-6);
    }

    #[test]
    fn online_ewc_decays_the_old_fisher_and_anchors_at_the_newest_weights() {
        let cfg = EwcConfig { lambda: 1.0, fisher_batches: 1, online: true, decay: 0.5 };
        let mut a = Anchors::default();
        let t1 = map(&[("w", vec![1.0])]);
        let t2 = map(&[("w", vec![3.0])]);
        a.consolidate(map(&[("w", vec![2.0])]), |p| t1.get(p).cloned(), &cfg);
        a.consolidate(map(&[("w", vec![1.0])]), |p| t2.get(p).cloned(), &cfg);
        let anchor = &a.by_path["w"];
        assert_eq!(anchor.fisher, vec![2.0], "0.5 * 2 + 1");
        assert!(at(&a, 1.0, &t2).abs() < 1e-9, "anchored at the newest weights");
    }
}
