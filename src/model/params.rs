//! Parameters by name (`encoder.conv1.weight`, `head.out.bias`): the one mechanism behind
//! checkpoints, transfer (load or freeze a part by name), the target network's soft update and
//! the optimizer's state.

use std::collections::BTreeMap;

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;

/// One parameter's values on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Parameters by dotted path.
pub type NamedParams = BTreeMap<String, HostTensor>;

fn path_of(stack: &[String]) -> String {
    stack.join(".")
}

/// Enters a module level of a parameter path, for every visitor and mapper that names
/// parameters. An enum's variant is no level: the paths of `encoder: Encoder::Nature(..)` are
/// `encoder.conv1.weight`, not `encoder.Nature.conv1...`, so that a path names the part,
/// whichever encoder holds it.
pub(crate) fn enter(stack: &mut Vec<String>, name: &str, container: &str) {
    if !container.starts_with("Enum:") {
        stack.push(name.to_string());
    }
}

pub(crate) fn exit(stack: &mut Vec<String>, container: &str) {
    if !container.starts_with("Enum:") {
        stack.pop();
    }
}

/// Copies every float parameter of `module` to the host, by path.
pub fn collect<M: Module>(module: &M) -> NamedParams {
    struct Collect {
        stack: Vec<String>,
        out: NamedParams,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, container: &str) {
            enter(&mut self.stack, name, container);
        }
        fn exit_module(&mut self, _: &str, container: &str) {
            exit(&mut self.stack, container);
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val();
            let shape = t.dims().to_vec();
            let data = t.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 parameter");
            self.out.insert(path_of(&self.stack), HostTensor { shape, data });
        }
    }
    let mut c = Collect { stack: Vec::new(), out: NamedParams::new() };
    module.visit(&mut c);
    c.out
}

/// Draws every parameter of a freshly built module now. Burn initialises parameters lazily, on
/// their first use: a seeded init must draw them before another thread's init draws from the
/// same generator.
pub fn materialize<M: Module>(module: &M) {
    struct Touch;
    impl ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    module.visit(&mut Touch);
}

/// Names and shapes of a module's parameters.
pub fn shapes<M: Module>(module: &M) -> BTreeMap<String, Vec<usize>> {
    struct Shapes {
        stack: Vec<String>,
        out: BTreeMap<String, Vec<usize>>,
    }
    impl ModuleVisitor for Shapes {
        fn enter_module(&mut self, name: &str, container: &str) {
            enter(&mut self.stack, name, container);
        }
        fn exit_module(&mut self, _: &str, container: &str) {
            exit(&mut self.stack, container);
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.out.insert(path_of(&self.stack), param.val().dims().to_vec());
        }
    }
    let mut s = Shapes { stack: Vec::new(), out: BTreeMap::new() };
    module.visit(&mut s);
    s.out
}

/// Every float parameter as a flat device tensor, by path (no copy to the host).
pub fn tensors<M: Module>(module: &M) -> BTreeMap<String, Tensor<1>> {
    struct Tensors {
        stack: Vec<String>,
        out: BTreeMap<String, Tensor<1>>,
    }
    impl ModuleVisitor for Tensors {
        fn enter_module(&mut self, name: &str, container: &str) {
            enter(&mut self.stack, name, container);
        }
        fn exit_module(&mut self, _: &str, container: &str) {
            exit(&mut self.stack, container);
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val();
            let n = t.shape().num_elements();
            self.out.insert(path_of(&self.stack), t.reshape([n]));
        }
    }
    let mut s = Tensors { stack: Vec::new(), out: BTreeMap::new() };
    module.visit(&mut s);
    s.out
}

/// Rewrites parameters through `f(path, flat current value) -> Some(new flat value)`; the
/// parameter's id and gradient requirement are kept, `None` leaves it as it is.
pub fn map_params<M: Module>(module: M, f: impl FnMut(&str, Tensor<1>) -> Option<Tensor<1>>) -> M {
    struct Map<F> {
        stack: Vec<String>,
        f: F,
    }
    impl<F: FnMut(&str, Tensor<1>) -> Option<Tensor<1>>> ModuleMapper for Map<F> {
        fn enter_module(&mut self, name: &str, container: &str) {
            enter(&mut self.stack, name, container);
        }
        fn exit_module(&mut self, _: &str, container: &str) {
            exit(&mut self.stack, container);
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (id, tensor, mapper) = param.consume();
            let shape = tensor.shape();
            let n = shape.num_elements();
            match (self.f)(&path_of(&self.stack), tensor.clone().reshape([n])) {
                Some(new) => {
                    assert_eq!(
                        new.dims()[0],
                        n,
                        "new values for {} have the wrong size",
                        path_of(&self.stack)
                    );
                    let grad = tensor.is_require_grad();
                    let t: Tensor<D> = new.detach().reshape(shape);
                    let t = if grad { t.require_grad() } else { t };
                    Param::from_mapped_value(id, t, mapper)
                }
                None => Param::from_mapped_value(id, tensor, mapper),
            }
        }
    }
    module.map(&mut Map { stack: Vec::new(), f })
}

/// Stops gradients into every parameter whose path `frozen` picks (freezing a part by name).
pub fn no_grad_where<M: Module>(module: M, frozen: impl Fn(&str) -> bool) -> M {
    struct NoGrad<F> {
        stack: Vec<String>,
        frozen: F,
    }
    impl<F: Fn(&str) -> bool> ModuleMapper for NoGrad<F> {
        fn enter_module(&mut self, name: &str, container: &str) {
            enter(&mut self.stack, name, container);
        }
        fn exit_module(&mut self, _: &str, container: &str) {
            exit(&mut self.stack, container);
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            if (self.frozen)(&path_of(&self.stack)) { param.set_require_grad(false) } else { param }
        }
    }
    module.map(&mut NoGrad { stack: Vec::new(), frozen })
}

/// Whether `path` is `prefix` or lies under it (`encoder.conv1` holds `encoder.conv1.weight`,
/// not `encoder.conv10.weight`).
pub fn under(path: &str, prefix: &str) -> bool {
    path == prefix || path.strip_prefix(prefix).is_some_and(|rest| rest.starts_with('.'))
}

/// Whether `source` holds `path` with `shape`, the message saying which does not.
fn fits(source: &NamedParams, path: &str, shape: &[usize]) -> Result<(), String> {
    match source.get(path) {
        None => Err(format!("has no parameter `{path}`")),
        Some(t) if t.shape != shape => {
            Err(format!("`{path}` has shape {:?}, the network here needs {:?}", t.shape, shape))
        }
        _ => Ok(()),
    }
}

/// Copies the parameters of `source` whose paths lie under one of `prefixes` into `own`, on
/// the host: the one place a part is loaded by name, whichever learner holds the weights.
/// Every such path of `own` must be in `source` with its shape; returns the paths copied.
pub fn merge_matching(
    own: &mut NamedParams,
    source: &NamedParams,
    prefixes: &[&str],
) -> Result<Vec<String>, String> {
    let wanted = |p: &str| prefixes.iter().any(|pre| under(p, pre));
    for (path, t) in own.iter().filter(|(p, _)| wanted(p)) {
        fits(source, path, &t.shape)?;
    }
    let mut copied = Vec::new();
    for (path, t) in own.iter_mut().filter(|(p, _)| wanted(p)) {
        t.data.clone_from(&source[path].data);
        copied.push(path.clone());
    }
    Ok(copied)
}

/// Loads the parameters of `source` whose paths start with one of `prefixes` into `module`.
/// Shapes must match; returns the paths loaded.
pub fn load_matching<M: Module>(
    module: M,
    source: &NamedParams,
    prefixes: &[&str],
) -> Result<(M, Vec<String>), String> {
    let wanted = |p: &str| prefixes.iter().any(|pre| under(p, pre));
    for (path, shape) in shapes(&module).iter().filter(|(p, _)| wanted(p)) {
        fits(source, path, shape)?;
    }
    let mut loaded = Vec::new();
    let module = map_params(module, |path, current| {
        if wanted(path) {
            loaded.push(path.to_string());
            source.get(path).map(|t| {
                Tensor::<1>::from_data(
                    TensorData::new(t.data.clone(), [t.data.len()]),
                    &current.device(),
                )
            })
        } else {
            None
        }
    });
    Ok((module, loaded))
}
