//! oneDNN's objects as Rust owns them: memory descriptors, primitive descriptors and
//! primitives destroyed on drop, their creation, and one execution on the process's stream.

use std::ffi::c_void;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::model::onednn::ffi::{self, Handle};
use crate::model::onednn::library::{Onednn, check};

/// An owned memory descriptor.
pub struct Md(pub Handle);
/// An owned primitive descriptor.
pub struct Pd(pub Handle);
/// An owned primitive.
pub struct Prim {
    handle: Handle,
    /// Whether it is a reorder (the [`Clock`] keeps them apart).
    reorder: bool,
}

/// Owned primitive attributes.
pub struct Attr(pub Handle);

impl Drop for Attr {
    fn drop(&mut self) {
        // SAFETY: created by `after`, destroyed once.
        unsafe { (api().primitive_attr_destroy)(self.0) };
    }
}

/// What a forward primitive does to its output as it writes it (a post-op): one pass over the
/// output fewer than doing it after.
#[derive(Debug, Clone, Copy)]
pub enum PostOp {
    Relu,
    /// Adds the result to what the output buffer holds (a residual sum in place).
    Sum,
}

/// Attributes that have a forward primitive apply `op` to its output.
pub fn after(op: PostOp) -> Result<Attr, String> {
    let a = api();
    let (mut attr, mut ops): (Handle, Handle) = (std::ptr::null_mut(), std::ptr::null_mut());
    // SAFETY: out-pointers to locals; the attributes keep their own copy of the post-ops.
    unsafe {
        check((a.primitive_attr_create)(&mut attr), "primitive_attr_create")?;
        let attr = Attr(attr);
        check((a.post_ops_create)(&mut ops), "post_ops_create")?;
        let appended = match op {
            PostOp::Relu => (a.post_ops_append_eltwise)(ops, ffi::ELTWISE_RELU, 0.0, 0.0),
            // Scale 1, no zero point, the output read as its own type.
            PostOp::Sum => (a.post_ops_append_sum)(ops, 1.0, 0, ffi::UNDEF),
        };
        let set = (a.primitive_attr_set_post_ops)(attr.0, ops);
        (a.post_ops_destroy)(ops);
        check(appended, "post_ops_append")?;
        check(set, "primitive_attr_set_post_ops")?;
        Ok(attr)
    }
}

impl Md {
    /// An owned copy.
    pub fn duplicate(&self) -> Result<Md, String> {
        // SAFETY: a valid descriptor.
        unsafe { clone_md(self.0) }
    }
}

/// An owned copy of the descriptor `h`.
///
/// # Safety
/// `h` is a valid memory descriptor.
unsafe fn clone_md(h: Handle) -> Result<Md, String> {
    let mut out: Handle = std::ptr::null_mut();
    // SAFETY: `h` is valid (the caller's promise); the clone is ours.
    check(unsafe { (api().memory_desc_clone)(&mut out, h) }, "memory_desc_clone")?;
    Ok(Md(out))
}

impl Drop for Md {
    fn drop(&mut self) {
        // SAFETY: created or cloned by this module, destroyed once.
        unsafe { (api().memory_desc_destroy)(self.0) };
    }
}
impl Drop for Pd {
    fn drop(&mut self) {
        // SAFETY: as for Md.
        unsafe { (api().primitive_desc_destroy)(self.0) };
    }
}
impl Drop for Prim {
    fn drop(&mut self) {
        // SAFETY: as for Md.
        unsafe { (api().primitive_destroy)(self.handle) };
    }
}

pub fn api() -> &'static ffi::Api {
    &Onednn::get().expect("oneDNN is loaded before any of its objects exist").api
}

/// The loaded oneDNN, its threads set to the learner's (`--threads`, RAYON_NUM_THREADS) for
/// the calling thread: OpenMP would otherwise start one per core whatever a Slurm task was
/// given. Every creation and execution comes through here, since OpenMP keeps the setting per
/// calling thread and oneDNN fixes a primitive's threads when it creates it.
pub fn dnnl() -> &'static Onednn {
    let d = Onednn::get().expect("oneDNN is loaded");
    if let Some(set) = d.api.omp_set_num_threads {
        // SAFETY: takes any positive count.
        unsafe { set(rayon::current_num_threads() as i32) };
    }
    d
}

pub fn md(dims: &[usize], dt: i32, tag: i32) -> Result<Md, String> {
    let d: Vec<i64> = dims.iter().map(|&x| x as i64).collect();
    let mut h: Handle = std::ptr::null_mut();
    // SAFETY: `d` holds `dims.len()` dims.
    check(
        unsafe { (api().memory_desc_create_with_tag)(&mut h, d.len() as i32, d.as_ptr(), dt, tag) },
        "memory_desc_create_with_tag",
    )?;
    Ok(Md(h))
}

/// An owned copy of the descriptor a primitive descriptor chose for `what`.
pub fn query(pd: &Pd, what: i32) -> Result<Md, String> {
    // SAFETY: the queried descriptor lives as long as `pd`; the clone is ours.
    unsafe {
        let q = (api().primitive_desc_query_md)(pd.0, what, 0);
        if q.is_null() {
            return Err(format!("oneDNN has no descriptor for query {what}"));
        }
        clone_md(q)
    }
}

/// The primitive of `pd`, which computes `what` (for [`reference_kernels`]).
pub fn prim(pd: &Pd, what: &str) -> Result<Prim, String> {
    create(pd, false, what)
}

fn create(pd: &Pd, reorder: bool, what: &str) -> Result<Prim, String> {
    let mut h: Handle = std::ptr::null_mut();
    // SAFETY: a valid primitive descriptor.
    check(unsafe { (api().primitive_create)(&mut h, pd.0) }, "primitive_create")?;
    let prim = Prim { handle: h, reorder };
    let implementation = implementation(pd);
    if is_reference(&implementation) {
        on_reference(what, &implementation);
    }
    Ok(prim)
}

/// oneDNN's name for the code it chose for `pd`: `brgconv:avx2`, `jit:avx2`, `gemm:jit`, or
/// for its reference code `ref:any`.
pub fn implementation(pd: &Pd) -> String {
    let mut name: *const std::ffi::c_char = std::ptr::null();
    // SAFETY: the query writes a pointer to a string that lives as long as `pd`.
    let status = unsafe {
        (api().primitive_desc_query)(pd.0, ffi::QUERY_IMPL_INFO_STR, 0, (&raw mut name).cast())
    };
    if status != ffi::SUCCESS || name.is_null() {
        return String::new();
    }
    // SAFETY: a NUL-terminated string oneDNN owns, copied before `pd` goes.
    unsafe { std::ffi::CStr::from_ptr(name) }.to_string_lossy().into_owned()
}

/// Whether `implementation` is oneDNN's reference code: correct, but plain loops that it
/// falls back to, without a word, where no optimized kernel takes a primitive's layouts or
/// data types; tens to hundreds of times slower (a backward convolution took 1.9 s a call
/// where its JIT kernel takes milliseconds, docs/performance.md).
pub fn is_reference(implementation: &str) -> bool {
    implementation.starts_with("ref")
}

/// The primitives made in this process that run on oneDNN's reference code, each as
/// `what (implementation)`.
pub fn reference_kernels() -> Vec<String> {
    REFERENCE.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

static REFERENCE: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

/// Records a primitive on reference code and says so once: a learner that slow is a fact its
/// user needs before the hours it would take.
fn on_reference(what: &str, implementation: &str) {
    let found = format!("{what} ({implementation})");
    let mut list = REFERENCE.lock().unwrap_or_else(|e| e.into_inner());
    if list.contains(&found) {
        return;
    }
    list.push(found.clone());
    drop(list);
    let isa = Onednn::get().map_or("unknown", |d| d.isa_name());
    crate::env::python::notice(&format!(
        "oneDNN runs {found} on its reference code on this CPU (ISA {isa}): correct, but tens \
         of times slower than its optimized kernels; learner = \"host\" (the Nature CNN) or \
         \"autodiff\" trains without oneDNN"
    ));
}

/// A reorder from `from`'s layout into `to`'s, of `what`.
pub(super) fn reorder(from: &Md, to: &Md, what: &str) -> Result<Prim, String> {
    let e = dnnl().engine;
    let mut pd: Handle = std::ptr::null_mut();
    // SAFETY: valid descriptors and engine; no attributes.
    check(
        unsafe {
            (api().reorder_primitive_desc_create)(&mut pd, from.0, e, to.0, e, std::ptr::null_mut())
        },
        "reorder_primitive_desc_create",
    )?;
    create(&Pd(pd), true, what)
}

/// Whether `a` and `b` describe the same layout (a reorder between them would be a copy).
pub(super) fn same(a: &Md, b: &Md) -> bool {
    // SAFETY: valid descriptors.
    unsafe { (api().memory_desc_equal)(a.0, b.0) != 0 }
}

pub fn size_of(m: &Md) -> usize {
    // SAFETY: a valid descriptor.
    unsafe { (api().memory_desc_get_size)(m.0) }
}

/// Wall-clock time this process has spent in oneDNN's executions ([`exec`], each from its
/// arguments' creation to the stream's end): what a benchmark subtracts from an update's time
/// to see the host's share, the glue around the kernels. Two reads of an atomic a call.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Clock {
    /// Convolutions, inner products, poolings.
    pub kernels: Duration,
    /// Reorders between layouts (weights into the primitives' layouts, gradients out).
    pub reorders: Duration,
    pub calls: u64,
}

impl Clock {
    /// What was spent between `earlier` and `self`.
    pub fn since(self, earlier: Clock) -> Clock {
        Clock {
            kernels: self.kernels.saturating_sub(earlier.kernels),
            reorders: self.reorders.saturating_sub(earlier.reorders),
            calls: self.calls - earlier.calls,
        }
    }
}

impl std::ops::AddAssign for Clock {
    fn add_assign(&mut self, more: Clock) {
        self.kernels += more.kernels;
        self.reorders += more.reorders;
        self.calls += more.calls;
    }
}

/// Nanoseconds in kernels, in reorders, and executions, since the process started.
static CLOCK: [AtomicU64; 3] = [AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0)];

/// The process's [`Clock`] now.
pub fn clock() -> Clock {
    let read = |i: usize| CLOCK[i].load(Ordering::Relaxed);
    Clock {
        kernels: Duration::from_nanos(read(0)),
        reorders: Duration::from_nanos(read(1)),
        calls: read(2),
    }
}

/// Runs `p` on oneDNN's stream with `args` (argument, descriptor, data) and waits.
pub fn exec(p: &Prim, args: &[(i32, &Md, *mut c_void)]) -> Result<(), String> {
    let d = dnnl();
    let stream = d.stream.lock().unwrap_or_else(|e| e.into_inner());
    let start = Instant::now();
    let mut mems = Vec::with_capacity(args.len());
    let mut exec_args = Vec::with_capacity(args.len());
    for &(arg, m, data) in args {
        let mut mem: Handle = std::ptr::null_mut();
        // SAFETY: `data` holds at least size_of(m) bytes for the duration of the call.
        check(unsafe { (d.api.memory_create)(&mut mem, m.0, d.engine, data) }, "memory_create")?;
        mems.push(mem);
        exec_args.push(ffi::ExecArg { arg, memory: mem });
    }
    // SAFETY: every argument the primitive needs is given, each buffer large enough.
    let status = unsafe {
        let s = (d.api.primitive_execute)(
            p.handle,
            *stream,
            exec_args.len() as i32,
            exec_args.as_ptr(),
        );
        if s == ffi::SUCCESS { (d.api.stream_wait)(*stream) } else { s }
    };
    for m in mems {
        // SAFETY: created above, destroyed once.
        unsafe { (d.api.memory_destroy)(m) };
    }
    let spent = start.elapsed().as_nanos() as u64;
    CLOCK[usize::from(p.reorder)].fetch_add(spent, Ordering::Relaxed);
    CLOCK[2].fetch_add(1, Ordering::Relaxed);
    check(status, "primitive_execute")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 8x8 stride-4 convolution forward on 8 channels-last 84x84 frames, its weights in
    /// `weights_tag` (`TAG_ANY`: oneDNN's choice).
    fn conv_forward(weights_tag: i32) -> Pd {
        let (e, null) = (dnnl().engine, std::ptr::null_mut());
        let src = md(&[8, 4, 84, 84], ffi::F32, ffi::TAG_ACDB).unwrap();
        let w = md(&[32, 4, 8, 8], ffi::F32, weights_tag).unwrap();
        let b = md(&[32], ffi::F32, ffi::TAG_A).unwrap();
        let dst = md(&[8, 32, 20, 20], ffi::F32, ffi::TAG_ACDB).unwrap();
        let (s, z) = ([4i64; 2], [0i64; 2]);
        let mut pd = null;
        // SAFETY: valid descriptors and engine, 2-d strides, dilations and paddings.
        let status = unsafe {
            (api().convolution_forward_primitive_desc_create)(
                &mut pd,
                e,
                ffi::FORWARD_TRAINING,
                ffi::CONVOLUTION_DIRECT,
                src.0,
                w.0,
                b.0,
                dst.0,
                s.as_ptr(),
                z.as_ptr(),
                z.as_ptr(),
                z.as_ptr(),
                null,
            )
        };
        check(status, "convolution_forward_primitive_desc_create").unwrap();
        Pd(pd)
    }

    /// Weights forced into the parameters' plain layout leave no optimized kernel on AVX2
    /// (measured: `ref:any` there, `brgconv:avx2` for oneDNN's own choice): what a primitive
    /// on reference code looks like, recorded and said once however often it is made.
    #[test]
    fn a_primitive_on_reference_code_is_recorded_and_said_once() {
        static SAID: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
        crate::env::python::set_notice_handler(|m| SAID.lock().unwrap().push(m.to_string()));
        Onednn::get().expect("oneDNN loads (installed on first use)");
        let chosen = conv_forward(ffi::TAG_ANY);
        let chosen_impl = implementation(&chosen);
        assert!(!chosen_impl.is_empty() && !is_reference(&chosen_impl), "{chosen_impl}");
        prim(&chosen, "oneDNN's own layout").unwrap();
        let plain = conv_forward(ffi::TAG_ABCD);
        let plain_impl = implementation(&plain);
        for _ in 0..2 {
            prim(&plain, "the plain layout").unwrap();
        }
        let recorded = reference_kernels();
        assert!(!recorded.iter().any(|r| r.starts_with("oneDNN's own layout")), "{recorded:?}");
        let said = SAID.lock().unwrap().clone();
        let about: Vec<_> = said.iter().filter(|m| m.contains("the plain layout")).collect();
        if is_reference(&plain_impl) {
            assert_eq!(recorded, [format!("the plain layout ({plain_impl})")]);
            assert_eq!(about.len(), 1, "{said:?}");
            assert!(about[0].contains("reference code") && about[0].contains("learner = "));
        } else {
            // A CPU with a kernel for that layout: nothing to say.
            assert!(recorded.is_empty() && about.is_empty(), "{plain_impl}: {recorded:?}");
        }
        let isa = Onednn::get().unwrap().isa_name();
        if isa == "avx2" {
            assert!(is_reference(&plain_impl), "on {isa}, {plain_impl}");
        }
    }
}
