//! Adam / AdamW (with optional AMSGrad and gradient clipping) fused into one host loop per
//! parameter, with state keyed by parameter path so that checkpoints hold it by name and a
//! frozen parameter (no gradient) never gets any.

use std::collections::BTreeMap;

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::Gradients;

use crate::agent::config::DqnConfig;
use crate::model::params::NamedParams;
use crate::simd::multiversion;

/// Per-parameter moments.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Moments {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    /// Running max of `v` (AMSGrad); empty otherwise.
    pub v_max: Vec<f32>,
}

/// Optimizer state.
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
    fn enter_module(&mut self, name: &str, _: &str) {
        self.stack.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.stack.pop();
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
    grads: BTreeMap<String, Vec<f32>>,
    stack: Vec<String>,
}
impl ModuleMapper for Apply<'_> {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.stack.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.stack.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.stack.join(".");
        let Some(g) = self.grads.remove(&path) else {
            return param;
        };
        let (id, tensor, mapper) = param.consume();
        let shape = tensor.shape();
        let device = tensor.device();
        let mut p: Vec<f32> = tensor.inner().into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 parameter");
        self.opt.apply(path, &mut p, &g, self.cfg);
        let t = Tensor::<D>::from_data(TensorData::new(p, shape), &device).require_grad();
        Param::from_mapped_value(id, t, mapper)
    }
}

impl Adam {
    /// One step on every parameter of `module` that has a gradient. Returns the module and the
    /// gradients' global norm before clipping.
    pub fn step<M: Module>(&mut self, module: M, grads: &Gradients, cfg: &DqnConfig) -> (M, f32) {
        let mut by_path = GradsByPath { grads, stack: Vec::new(), out: BTreeMap::new() };
        module.visit(&mut by_path);
        let mut grads = by_path.out;
        let norm = self.begin_step(&mut grads, cfg);
        let module = module.map(&mut Apply { opt: self, cfg, grads, stack: Vec::new() });
        (module, norm)
    }

    /// The same step on host parameters: every path of `grads` is updated in `params`.
    pub fn step_host(&mut self, params: &mut NamedParams, grads: NamedParams, cfg: &DqnConfig) -> f32 {
        let mut grads: BTreeMap<String, Vec<f32>> = grads.into_iter().map(|(k, t)| (k, t.data)).collect();
        let norm = self.begin_step(&mut grads, cfg);
        for (path, g) in grads {
            let p = &mut params.get_mut(&path).unwrap_or_else(|| panic!("a gradient for unknown parameter `{path}`")).data;
            self.apply(path, p, &g, cfg);
        }
        norm
    }

    /// Counts the step, clips the gradients; returns their global norm before clipping.
    fn begin_step(&mut self, grads: &mut BTreeMap<String, Vec<f32>>, cfg: &DqnConfig) -> f32 {
        let norm = grads.values().map(|g| sum_squares(g)).sum::<f64>().sqrt() as f32;
        if let Some(c) = cfg.grad_clip_value {
            grads.values_mut().for_each(|g| clamp_all(g, c));
        }
        if let Some(max) = cfg.grad_clip_norm
            && norm > max
        {
            let s = max / (norm + 1e-6);
            grads.values_mut().for_each(|g| g.iter_mut().for_each(|x| *x *= s));
        }
        self.step += 1;
        norm
    }

    /// Adam(W) on one parameter, in place; large tensors are split over two threads.
    fn apply(&mut self, path: String, p: &mut [f32], g: &[f32], cfg: &DqnConfig) {
        let mo = self.moments.entry(path).or_insert_with(|| Moments {
            m: vec![0.0; p.len()],
            v: vec![0.0; p.len()],
            v_max: if cfg.amsgrad { vec![0.0; p.len()] } else { Vec::new() },
        });
        let t = self.step as i32;
        let [b1, b2] = cfg.adam_betas;
        let h = AdamHyper {
            b1,
            b2,
            step: cfg.learning_rate / (1.0 - b1.powi(t)),
            bc2: (1.0 - b2.powi(t)).sqrt(),
            decay: 1.0 - cfg.learning_rate * cfg.weight_decay,
            eps: cfg.adam_eps,
        };
        let amsgrad = cfg.amsgrad;
        let update = |p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], vmax: &mut [f32]| {
            if amsgrad { adam_amsgrad(p, g, m, v, vmax, h) } else { adam(p, g, m, v, h) }
        };
        if p.len() >= 1 << 16 {
            let half = p.len() / 2;
            let (p0, p1) = p.split_at_mut(half);
            let (g0, g1) = g.split_at(half);
            let (m0, m1) = mo.m.split_at_mut(half);
            let (v0, v1) = mo.v.split_at_mut(half);
            let (x0, x1) = if amsgrad { mo.v_max.split_at_mut(half) } else { (&mut [][..], &mut [][..]) };
            rayon::join(|| update(p0, g0, m0, v0, x0), || update(p1, g1, m1, v1, x1));
        } else {
            update(p, g, &mut mo.m, &mut mo.v, &mut mo.v_max);
        }
    }
}

/// One step's constants: betas, bias-corrected step size, the second moment's bias
/// correction, decoupled weight decay factor and epsilon.
#[derive(Clone, Copy)]
struct AdamHyper {
    b1: f32,
    b2: f32,
    step: f32,
    bc2: f32,
    decay: f32,
    eps: f32,
}

multiversion! {
    fn adam(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], h: AdamHyper) {
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = h.b1 * *m + (1.0 - h.b1) * g;
            *v = h.b2 * *v + (1.0 - h.b2) * g * g;
            *p = *p * h.decay - h.step * *m / (v.sqrt() / h.bc2 + h.eps);
        }
    }
}

multiversion! {
    fn adam_amsgrad(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], vmax: &mut [f32], h: AdamHyper) {
        for ((((p, &g), m), v), vmax) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()).zip(vmax.iter_mut()) {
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
    fn clamp_all(g: &mut [f32], c: f32) {
        g.iter_mut().for_each(|x| *x = x.clamp(-c, c));
    }
}
