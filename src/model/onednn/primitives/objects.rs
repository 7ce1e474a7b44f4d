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
        // SAFETY: created by `relu_after`, destroyed once.
        unsafe { (api().primitive_attr_destroy)(self.0) };
    }
}

/// Attributes that have a forward primitive apply ReLU to its output as it writes it (a
/// post-op): one pass over the output fewer than a ReLU after it.
pub fn relu_after() -> Result<Attr, String> {
    let a = api();
    let (mut attr, mut ops): (Handle, Handle) = (std::ptr::null_mut(), std::ptr::null_mut());
    // SAFETY: out-pointers to locals; the attributes keep their own copy of the post-ops.
    unsafe {
        check((a.primitive_attr_create)(&mut attr), "primitive_attr_create")?;
        let attr = Attr(attr);
        check((a.post_ops_create)(&mut ops), "post_ops_create")?;
        let appended = (a.post_ops_append_eltwise)(ops, ffi::ELTWISE_RELU, 0.0, 0.0);
        let set = (a.primitive_attr_set_post_ops)(attr.0, ops);
        (a.post_ops_destroy)(ops);
        check(appended, "post_ops_append_eltwise")?;
        check(set, "primitive_attr_set_post_ops")?;
        Ok(attr)
    }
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
        let mut h: Handle = std::ptr::null_mut();
        check((api().memory_desc_clone)(&mut h, q), "memory_desc_clone")?;
        Ok(Md(h))
    }
}

pub fn prim(pd: &Pd) -> Result<Prim, String> {
    create(pd, false)
}

fn create(pd: &Pd, reorder: bool) -> Result<Prim, String> {
    let mut h: Handle = std::ptr::null_mut();
    // SAFETY: a valid primitive descriptor.
    check(unsafe { (api().primitive_create)(&mut h, pd.0) }, "primitive_create")?;
    Ok(Prim { handle: h, reorder })
}

pub(super) fn reorder(from: &Md, to: &Md) -> Result<Prim, String> {
    let e = dnnl().engine;
    let mut pd: Handle = std::ptr::null_mut();
    // SAFETY: valid descriptors and engine; no attributes.
    check(
        unsafe {
            (api().reorder_primitive_desc_create)(&mut pd, from.0, e, to.0, e, std::ptr::null_mut())
        },
        "reorder_primitive_desc_create",
    )?;
    create(&Pd(pd), true)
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
