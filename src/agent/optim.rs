//! Adam / AdamW (with optional AMSGrad) or RMSProp, with gradient clipping, fused into one host
//! loop per parameter, with state keyed by parameter path so that checkpoints hold it by name and a
//! frozen parameter (no gradient) never gets any.

use std::collections::BTreeMap;

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::Gradients;
use rayon::prelude::*;

use crate::agent::config::{DqnConfig, Optimizer};
use crate::model::onednn::{Copies, Sink};
use crate::model::params::NamedParams;
use crate::simd::multiversion;

/// Per-parameter moments (RMSProp: `m` the gradients' running mean, `v` their squares').
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Moments {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    /// Running max of `v` (AMSGrad); empty otherwise.
    pub v_max: Vec<f32>,
}

/// Optimizer state (Adam's, or RMSProp's when the config asks for it).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Adam {
    pub step: u64,
    pub moments: BTreeMap<String, Moments>,
}

struct GradsByPath<'a> {
    grads: &'a Gradients,
    stack: Vec<String>,
    out: BTreeMap<String, Vec<f32>>,
}
impl ModuleVisitor for GradsByPath<'_> {
    fn enter_module(&mut self, name: &str, container: &str) {
        crate::model::params::enter(&mut self.stack, name, container);
    }
    fn exit_module(&mut self, _: &str, container: &str) {
        crate::model::params::exit(&mut self.stack, container);
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = param.val().grad(self.grads) {
            let g = g.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 gradient");
            self.out.insert(self.stack.join("."), g);
        }
    }
}

struct Apply<'a> {
    opt: &'a mut Adam,
    cfg: &'a DqnConfig,
    clip: Clip,
    grads: BTreeMap<String, Vec<f32>>,
    stack: Vec<String>,
}
impl ModuleMapper for Apply<'_> {
    fn enter_module(&mut self, name: &str, container: &str) {
        crate::model::params::enter(&mut self.stack, name, container);
    }
    fn exit_module(&mut self, _: &str, container: &str) {
        crate::model::params::exit(&mut self.stack, container);
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.stack.join(".");
        let Some(g) = self.grads.remove(&path) else {
            return param;
        };
        let (id, tensor, mapper) = param.consume();
        let shape = tensor.shape();
        let device = tensor.device();
        let mut p: Vec<f32> = tensor
            .inner()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("f32 parameter");
        self.opt.apply(path, &mut p, &g, self.cfg, self.clip);
        let t = Tensor::<D>::from_data(TensorData::new(p, shape), &device).require_grad();
        Param::from_mapped_value(id, t, mapper)
    }
}

/// The gradients of `module`'s parameters in `grads`, on the host by parameter path (a frozen
/// parameter has none).
pub fn grads_by_path<M: Module>(module: &M, grads: &Gradients) -> BTreeMap<String, Vec<f32>> {
    let mut by_path = GradsByPath { grads, stack: Vec::new(), out: BTreeMap::new() };
    module.visit(&mut by_path);
    by_path.out
}

impl Adam {
    /// One step on every parameter of `module` that has a gradient. Returns the module and the
    /// gradients' global norm before clipping.
    pub fn step<M: Module>(&mut self, module: M, grads: &Gradients, cfg: &DqnConfig) -> (M, f32) {
        let grads = grads_by_path(&module, grads);
        self.step_by_path(module, grads, cfg)
    }

    /// [`Adam::step`] with the gradients already on the host by path.
    pub fn step_by_path<M: Module>(
        &mut self,
        module: M,
        grads: BTreeMap<String, Vec<f32>>,
        cfg: &DqnConfig,
    ) -> (M, f32) {
        let norm = norm_of(&grads);
        let clip = self.begin_step(cfg, norm);
        let module = module.map(&mut Apply { opt: self, cfg, clip, grads, stack: Vec::new() });
        (module, norm)
    }

    /// The same step on host parameters: every path of `grads` is updated in `params`.
    pub fn step_host(
        &mut self,
        params: &mut NamedParams,
        grads: NamedParams,
        cfg: &DqnConfig,
    ) -> f32 {
        let grads: BTreeMap<String, Vec<f32>> =
            grads.into_iter().map(|(k, t)| (k, t.data)).collect();
        let plain = HostStep { follow: None, threads: Threads::Rayon, copies: &Copies::default() };
        self.step_host_by_path(params, grads, cfg, plain)
    }

    /// [`Adam::step_host`] with the gradients by path, as `how` says: on its threads; with its
    /// `follow`, the target network's soft update too, of every parameter (those without
    /// gradient included); the new values written into its `copies` too. The gradients' norm,
    /// the step, the target's update and the copies run in one pass over memory, block by
    /// block (see [`BLOCK`]); clipping by norm needs the norm first, one pass more.
    pub fn step_host_by_path(
        &mut self,
        params: &mut NamedParams,
        grads: BTreeMap<String, Vec<f32>>,
        cfg: &DqnConfig,
        how: HostStep,
    ) -> f32 {
        let HostStep { follow, threads, copies } = how;
        let norm_first = cfg.grad_clip_norm.map(|_| norm_of(&grads));
        let clip = self.begin_step(cfg, norm_first.unwrap_or(0.0));
        let rule = self.rule(cfg, clip);
        for (path, g) in &grads {
            assert!(params.contains_key(path), "a gradient for unknown parameter `{path}`");
            self.moments_for(path, g.len(), cfg);
        }
        let tau = follow.as_ref().map(|f| f.tau);
        let mut blocks = blocks(params, &grads, &mut self.moments, follow, copies);
        let pass = Pass { rule, squares: norm_first.is_none(), tau };
        match threads {
            Threads::OpenMp => crate::model::onednn::each(&mut blocks, |b| pass.run(b)),
            Threads::Rayon => blocks.par_iter_mut().for_each(|b| pass.run(b)),
        }
        norm_first.unwrap_or_else(|| blocks.iter().map(|b| b.squares).sum::<f64>().sqrt() as f32)
    }

    /// Counts the step; returns the clipping every gradient gets in the step's pass: clamped to
    /// `cfg`'s value, then scaled down to its norm (`norm`, the gradients' before clipping).
    fn begin_step(&mut self, cfg: &DqnConfig, norm: f32) -> Clip {
        let mut clip = Clip { value: cfg.grad_clip_value.unwrap_or(f32::INFINITY), scale: 1.0 };
        if let Some(max) = cfg.grad_clip_norm
            && norm > max
        {
            clip.scale = max / (norm + 1e-6);
        }
        self.step += 1;
        clip
    }

    /// This step's rule and constants.
    fn rule(&self, cfg: &DqnConfig, clip: Clip) -> Rule {
        if cfg.optimizer == Optimizer::Rmsprop {
            return Rule::Rmsprop(RmsHyper {
                alpha: cfg.rmsprop_alpha,
                lr: cfg.learning_rate,
                eps: cfg.rmsprop_eps,
                centered: cfg.rmsprop_centered,
                clip,
            });
        }
        let t = self.step as i32;
        let [b1, b2] = cfg.adam_betas;
        let h = AdamHyper {
            b1,
            b2,
            step: cfg.learning_rate / (1.0 - b1.powi(t)),
            bc2: (1.0 - b2.powi(t)).sqrt(),
            decay: 1.0 - cfg.learning_rate * cfg.weight_decay,
            eps: cfg.adam_eps,
            clip,
        };
        if cfg.amsgrad { Rule::AmsGrad(h) } else { Rule::Adam(h) }
    }

    /// `path`'s moments, zero at its first step.
    fn moments_for(&mut self, path: &str, len: usize, cfg: &DqnConfig) -> &mut Moments {
        if !self.moments.contains_key(path) {
            let v_max = if cfg.amsgrad { vec![0.0; len] } else { Vec::new() };
            let zeros = Moments { m: vec![0.0; len], v: vec![0.0; len], v_max };
            self.moments.insert(path.to_string(), zeros);
        }
        self.moments.get_mut(path).expect("just inserted")
    }

    /// The step on one parameter with its clipped gradient, in place, on Rayon's threads.
    fn apply(&mut self, path: String, p: &mut [f32], g: &[f32], cfg: &DqnConfig, clip: Clip) {
        let rule = self.rule(cfg, clip);
        let mut blocks = Vec::new();
        let arrays = (Some(g), Some(self.moments_for(&path, p.len(), cfg)), &mut [][..]);
        push_blocks(&mut blocks, p, arrays, (&[], &[]));
        let pass = Pass { rule, squares: false, tau: None };
        blocks.par_iter_mut().for_each(|b| pass.run(b));
    }
}

/// The gradients' global norm, summed over [`BLOCK`]s in order (the same on any thread count).
fn norm_of(grads: &BTreeMap<String, Vec<f32>>) -> f32 {
    let blocks = grads.values().flat_map(|g| g.chunks(BLOCK));
    blocks.map(sum_squares).sum::<f64>().sqrt() as f32
}

/// The threads the host's passes of an update run on (the optimizer's step, the replay's
/// gather of a batch): the learner's own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    /// Rayon's pool: the host learner's.
    Rayon,
    /// oneDNN's OpenMP team: the oneDNN learner's. Its workers spin on the cores for a while
    /// after each oneDNN call, where Rayon's would contend with them.
    OpenMp,
}

/// How a host step runs: on which threads, and what its pass updates besides the parameters.
pub struct HostStep<'a> {
    /// The target network, following the online one (a soft update), if it does.
    pub follow: Option<Follow<'a>>,
    pub threads: Threads,
    /// Where the new values of some parameters go besides (oneDNN's layouts).
    pub copies: &'a Copies,
}

/// The target network following the online one in the optimizer's pass:
/// `target = (1 - tau) target + tau online`, the online weights just stepped.
pub struct Follow<'a> {
    pub target: &'a mut NamedParams,
    pub tau: f32,
}

/// Elements of a parameter one task of a host step takes: its slices of up to six arrays
/// (parameter, gradient, moments, target) stay in the core's cache between the step's
/// kernels, so the norm, the step and the target's update read memory once.
const BLOCK: usize = 8192;

/// One task of a host step: a [`BLOCK`] of a parameter and of its arrays (empty where
/// unused: `v_max` without AMSGrad, `target` without [`Follow`]).
struct Block<'a> {
    p: &'a mut [f32],
    /// None for a parameter without gradient (frozen): only its target follows it.
    g: Option<&'a [f32]>,
    m: &'a mut [f32],
    v: &'a mut [f32],
    v_max: &'a mut [f32],
    target: &'a mut [f32],
    /// The block's first element in its parameter, and where its new values go besides
    /// (the online weights', the target's: [`Copies`]).
    first: usize,
    copies: (&'a [Sink], &'a [Sink]),
    /// The gradient's sum of squares, when the pass takes it.
    squares: f64,
}

/// Every parameter of `params` cut into [`Block`]s: those with a gradient in `grads` (and
/// moments in `moments`), and with `follow` the others too, for the target alone; each with
/// its parameter's `copies`.
fn blocks<'a>(
    params: &'a mut NamedParams,
    grads: &'a BTreeMap<String, Vec<f32>>,
    moments: &'a mut BTreeMap<String, Moments>,
    follow: Option<Follow<'a>>,
    copies: &'a Copies,
) -> Vec<Block<'a>> {
    let mut out = Vec::new();
    let mut moments = moments.iter_mut().filter(|(k, _)| grads.contains_key(*k));
    let mut targets = follow.map(|f| f.target.iter_mut());
    for (path, param) in params.iter_mut() {
        let target = targets.as_mut().map(|t| {
            let (at, t) = t.next().expect("the target network has the online's parameters");
            assert_eq!(at, path, "the target network has the online's parameters");
            &mut t.data[..]
        });
        let g = grads.get(path).map(|g| &g[..]);
        if g.is_none() && target.is_none() {
            continue;
        }
        let mo = g.map(|_| moments.next().expect("moments for every gradient").1);
        let of = |c: &'a BTreeMap<String, Vec<Sink>>| c.get(path).map_or(&[][..], |s| &s[..]);
        let arrays = (g, mo, target.unwrap_or_default());
        push_blocks(&mut out, &mut param.data, arrays, (of(&copies.online), of(&copies.target)));
    }
    out
}

/// One parameter's [`Block`]s: `p` with its gradient, moments and target's values.
fn push_blocks<'a>(
    out: &mut Vec<Block<'a>>,
    mut p: &'a mut [f32],
    (mut g, mo, mut target): (Option<&'a [f32]>, Option<&'a mut Moments>, &'a mut [f32]),
    copies: (&'a [Sink], &'a [Sink]),
) {
    let (mut m, mut v, mut v_max): (&mut [f32], &mut [f32], &mut [f32]) = match mo {
        Some(mo) => (&mut mo.m, &mut mo.v, &mut mo.v_max),
        None => (&mut [], &mut [], &mut []),
    };
    let mut first = 0;
    while !p.is_empty() {
        let n = BLOCK.min(p.len());
        let g_n = g.map(|x| {
            let (a, b) = x.split_at(n);
            g = Some(b);
            a
        });
        out.push(Block {
            p: take(&mut p, n),
            g: g_n,
            m: take(&mut m, n),
            v: take(&mut v, n),
            v_max: take(&mut v_max, n),
            target: take(&mut target, n),
            first,
            copies,
            squares: 0.0,
        });
        first += n;
    }
}

/// The first `n` elements of `x` (all of it if shorter: an unused empty array), `x` the rest.
fn take<'a>(x: &mut &'a mut [f32], n: usize) -> &'a mut [f32] {
    let n = n.min(x.len());
    let (head, rest) = std::mem::take(x).split_at_mut(n);
    *x = rest;
    head
}

/// The optimizer's rule and this step's constants.
#[derive(Clone, Copy)]
enum Rule {
    Adam(AdamHyper),
    AmsGrad(AdamHyper),
    Rmsprop(RmsHyper),
}

/// What a host step does on each [`Block`]: the gradient's sum of squares if `squares`, the
/// step by `rule`, then the target's update with `tau`, each network's new values written
/// into the block's copies.
struct Pass {
    rule: Rule,
    squares: bool,
    tau: Option<f32>,
}

impl Pass {
    fn run(&self, b: &mut Block) {
        if let Some(g) = b.g {
            if self.squares {
                b.squares = sum_squares(g);
            }
            match self.rule {
                Rule::Adam(h) => adam(b.p, g, b.m, b.v, h),
                Rule::AmsGrad(h) => adam_amsgrad(b.p, g, b.m, b.v, b.v_max, h),
                Rule::Rmsprop(h) => rmsprop(b.p, g, b.m, b.v, h),
            }
            b.copies.0.iter().for_each(|c| c.write(b.first, b.p));
        }
        if let Some(tau) = self.tau {
            soft_update(b.target, b.p, tau);
            b.copies.1.iter().for_each(|c| c.write(b.first, b.target));
        }
    }
}

/// Gradient clipping, applied as Adam reads each gradient (one pass over memory, not three):
/// clamp to `±value`, then multiply by `scale` (clip-by-norm). `INFINITY` and 1 leave a
/// gradient exactly as it is.
#[derive(Clone, Copy)]
struct Clip {
    value: f32,
    scale: f32,
}

/// One step's constants: betas, bias-corrected step size, the second moment's bias
/// correction, decoupled weight decay factor, epsilon and the gradients' clipping.
#[derive(Clone, Copy)]
struct AdamHyper {
    b1: f32,
    b2: f32,
    step: f32,
    bc2: f32,
    decay: f32,
    eps: f32,
    clip: Clip,
}

/// One RMSProp step's constants.
#[derive(Clone, Copy)]
struct RmsHyper {
    alpha: f32,
    lr: f32,
    eps: f32,
    centered: bool,
    clip: Clip,
}

multiversion! {
    /// PyTorch's `RMSprop` without momentum or weight decay: `v = a v + (1 - a) g^2`, centered
    /// `m = a m + (1 - a) g` and `p -= lr g / (sqrt(v - m^2) + eps)`.
    fn rmsprop(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], h: RmsHyper) {
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g = g.clamp(-h.clip.value, h.clip.value) * h.clip.scale;
            *v = h.alpha * *v + (1.0 - h.alpha) * g * g;
            let var = if h.centered {
                *m = h.alpha * *m + (1.0 - h.alpha) * g;
                *v - *m * *m
            } else {
                *v
            };
            *p -= h.lr * g / (var.max(0.0).sqrt() + h.eps);
        }
    }
}

multiversion! {
    fn adam(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], h: AdamHyper) {
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g = g.clamp(-h.clip.value, h.clip.value) * h.clip.scale;
            *m = h.b1 * *m + (1.0 - h.b1) * g;
            *v = h.b2 * *v + (1.0 - h.b2) * g * g;
            *p = *p * h.decay - h.step * *m / (v.sqrt() / h.bc2 + h.eps);
        }
    }
}

multiversion! {
    fn adam_amsgrad(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], vmax: &mut [f32], h: AdamHyper) {
        for ((((p, &g), m), v), vmax) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()).zip(vmax.iter_mut()) {
            let g = g.clamp(-h.clip.value, h.clip.value) * h.clip.scale;
            *m = h.b1 * *m + (1.0 - h.b1) * g;
            *v = h.b2 * *v + (1.0 - h.b2) * g * g;
            *vmax = vmax.max(*v);
            *p = *p * h.decay - h.step * *m / (vmax.sqrt() / h.bc2 + h.eps);
        }
    }
}

multiversion! {
    /// Sum of squares in f64, in 16 fixed lanes (vectorizable, and the same on every CPU).
    fn sum_squares(g: &[f32]) -> f64 {
        let mut lanes = [0.0f64; 16];
        let mut chunks = g.chunks_exact(16);
        for c in &mut chunks {
            for (l, &x) in lanes.iter_mut().zip(c) {
                *l += (x as f64) * (x as f64);
            }
        }
        for (l, &x) in lanes.iter_mut().zip(chunks.remainder()) {
            *l += (x as f64) * (x as f64);
        }
        lanes.iter().sum()
    }
}

multiversion! {
    /// `target = (1 - tau) target + tau online`, elementwise.
    pub(crate) fn soft_update(target: &mut [f32], online: &[f32], tau: f32) {
        target.iter_mut().zip(online).for_each(|(t, &o)| *t = *t * (1.0 - tau) + o * tau);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::Preset;
    use crate::model::params::HostTensor;

    fn params(data: Vec<f32>) -> NamedParams {
        NamedParams::from([("w".to_string(), HostTensor { shape: vec![data.len()], data })])
    }

    /// Centered RMSProp against its definition (PyTorch's `torch.optim.RMSprop` docs), worked in
    /// f64 on a few steps of changing gradients.
    #[test]
    fn rmsprop_follows_pytorchs_centered_rule() {
        let cfg = DqnConfig::preset(Preset::Minatar);
        assert_eq!(cfg.optimizer, Optimizer::Rmsprop);
        let grads = [[0.5f32, -2.0, 0.0], [0.1, -1.0, 3.0], [-0.7, 0.2, 3.0], [0.0, 0.0, -1.0]];
        let mut w = params(vec![1.0, -1.0, 0.25]);
        let mut opt = Adam::default();
        let (a, lr, eps) = (0.95f64, cfg.learning_rate as f64, cfg.rmsprop_eps as f64);
        let (mut p, mut m, mut v) = ([1.0f64, -1.0, 0.25], [0.0f64; 3], [0.0f64; 3]);
        for g in grads {
            opt.step_host(&mut w, params(g.to_vec()), &cfg);
            for i in 0..3 {
                let g = g[i] as f64;
                v[i] = a * v[i] + (1.0 - a) * g * g;
                m[i] = a * m[i] + (1.0 - a) * g;
                p[i] -= lr * g / ((v[i] - m[i] * m[i]).sqrt() + eps);
            }
        }
        for (got, want) in w["w"].data.iter().zip(p) {
            assert!((*got as f64 - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert!(w["w"].data[1] > -1.0 && w["w"].data[2] < 0.25, "steps go against the gradient");
    }

    #[test]
    fn clipping_inside_the_step_equals_clipping_the_gradients_first() {
        // Large enough for the two-thread split; values well past the clip value and norm.
        let n = 1 << 17;
        let g: Vec<f32> = (0..n).map(|i| ((i * 7919 % 1000) as f32 - 500.0) * 0.01).collect();
        let norm = (g.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>()).sqrt() as f32;
        let clipped = DqnConfig {
            grad_clip_value: Some(2.0),
            grad_clip_norm: Some(10.0),
            ..DqnConfig::preset(Preset::Paper)
        };
        let plain = DqnConfig { grad_clip_value: None, grad_clip_norm: None, ..clipped.clone() };
        let by_value: Vec<f32> = g.iter().map(|x| x.clamp(-2.0, 2.0)).collect();
        let by_value_norm =
            (by_value.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>()).sqrt() as f32;
        assert!(by_value_norm < norm, "clamping shrinks the norm");
        // uga's order: the norm is taken before clipping and scales what the clamp left.
        let s = 10.0 / (norm + 1e-6);
        let pre: Vec<f32> = by_value.iter().map(|x| x * s).collect();

        let start: Vec<f32> = (0..n).map(|i| (i % 13) as f32 * 0.1).collect();
        let (mut a, mut b) = (params(start.clone()), params(start));
        let (mut opt_a, mut opt_b) = (Adam::default(), Adam::default());
        for _ in 0..3 {
            let reported = opt_a.step_host(&mut a, params(g.clone()), &clipped);
            opt_b.step_host(&mut b, params(pre.clone()), &plain);
            assert!(
                (reported - norm).abs() <= 1e-3 * norm,
                "norm before clipping: {reported} vs {norm}"
            );
        }
        assert_eq!(a, b, "fused clipping is the same arithmetic as clipping first");
    }

    /// The target's soft update and the norm inside the step's pass are the same arithmetic
    /// as the step, then the update of every target parameter (a frozen one's too), then the
    /// norm on its own.
    #[test]
    fn the_target_follows_in_the_steps_pass() {
        let cfg = DqnConfig::preset(Preset::Paper);
        assert!(cfg.grad_clip_norm.is_none() && cfg.amsgrad, "the preset the pass fuses");
        let n = 3 * BLOCK + 5;
        let wave = |k: usize| -> Vec<f32> {
            (0..n).map(|i| ((i * k % 97) as f32 - 48.0) * 0.01).collect()
        };
        let net = |a: Vec<f32>, frozen: Vec<f32>| {
            NamedParams::from([
                ("a".to_string(), HostTensor { shape: vec![n], data: a }),
                ("frozen".to_string(), HostTensor { shape: vec![3], data: frozen }),
            ])
        };
        let (mut fused, mut plain) =
            (net(wave(3), vec![1.0, 2.0, 3.0]), net(wave(3), vec![1.0, 2.0, 3.0]));
        let (mut fused_t, mut plain_t) = (net(wave(5), vec![0.0; 3]), net(wave(5), vec![0.0; 3]));
        let (mut opt_f, mut opt_p) = (Adam::default(), Adam::default());
        let tau = 0.1;
        for step in 1..4 {
            let g = BTreeMap::from([("a".to_string(), wave(7 + step))]);
            let (threads, copies) = (Threads::Rayon, &Copies::default());
            let follow = Some(Follow { target: &mut fused_t, tau });
            let how = HostStep { follow, threads, copies };
            let norm = opt_f.step_host_by_path(&mut fused, g.clone(), &cfg, how);
            opt_p.step_host_by_path(
                &mut plain,
                g.clone(),
                &cfg,
                HostStep { follow: None, threads, copies },
            );
            for (path, t) in plain_t.iter_mut() {
                soft_update(&mut t.data, &plain[path].data, tau);
            }
            let want = g["a"].iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>().sqrt();
            assert!((norm as f64 - want).abs() <= 1e-6 * want, "norm {norm} vs {want}");
            assert_eq!(norm, norm_of(&g), "the same norm in the pass and on its own");
        }
        assert_eq!(fused, plain, "the online weights");
        assert_eq!(fused_t, plain_t, "the target, the frozen parameter's included");
        assert!(fused_t["frozen"].data[0] > 0.0, "the frozen parameter's target moved");
    }
}
