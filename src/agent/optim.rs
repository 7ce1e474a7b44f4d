//! Adam / AdamW (with optional AMSGrad and gradient clipping) fused into one host loop per
//! parameter, with state keyed by parameter path so that checkpoints hold it by name and a
//! frozen parameter (no gradient) never gets any.

use std::collections::BTreeMap;

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::Gradients;

use crate::agent::config::DqnConfig;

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
        let cfg = self.cfg;
        let mo = self.opt.moments.entry(path).or_insert_with(|| Moments {
            m: vec![0.0; p.len()],
            v: vec![0.0; p.len()],
            v_max: if cfg.amsgrad { vec![0.0; p.len()] } else { Vec::new() },
        });
        let t = self.opt.step as i32;
        let [b1, b2] = cfg.adam_betas;
        let step = cfg.learning_rate / (1.0 - b1.powi(t));
        let bc2 = (1.0 - b2.powi(t)).sqrt();
        let decay = 1.0 - cfg.learning_rate * cfg.weight_decay;
        let eps = cfg.adam_eps;
        let amsgrad = cfg.amsgrad;
        let update = |p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], vmax: &mut [f32]| {
            for i in 0..p.len() {
                let gi = g[i];
                m[i] = b1 * m[i] + (1.0 - b1) * gi;
                v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                let vv = if amsgrad {
                    vmax[i] = vmax[i].max(v[i]);
                    vmax[i]
                } else {
                    v[i]
                };
                p[i] = p[i] * decay - step * m[i] / (vv.sqrt() / bc2 + eps);
            }
        };
        if p.len() >= 1 << 16 {
            let h = p.len() / 2;
            let (p0, p1) = p.split_at_mut(h);
            let (g0, g1) = g.split_at(h);
            let (m0, m1) = mo.m.split_at_mut(h);
            let (v0, v1) = mo.v.split_at_mut(h);
            let (x0, x1) = if amsgrad { mo.v_max.split_at_mut(h) } else { (&mut [][..], &mut [][..]) };
            rayon::join(|| update(p0, g0, m0, v0, x0), || update(p1, g1, m1, v1, x1));
        } else {
            update(&mut p, &g, &mut mo.m, &mut mo.v, &mut mo.v_max);
        }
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
        let norm = grads.values().flat_map(|g| g.iter()).map(|&x| (x as f64) * (x as f64)).sum::<f64>().sqrt() as f32;
        if let Some(c) = cfg.grad_clip_value {
            grads.values_mut().for_each(|g| g.iter_mut().for_each(|x| *x = x.clamp(-c, c)));
        }
        if let Some(max) = cfg.grad_clip_norm
            && norm > max
        {
            let s = max / (norm + 1e-6);
            grads.values_mut().for_each(|g| g.iter_mut().for_each(|x| *x *= s));
        }
        self.step += 1;
        let module = module.map(&mut Apply { opt: self, cfg, grads, stack: Vec::new() });
        (module, norm)
    }
}
