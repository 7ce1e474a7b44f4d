//! The oneDNN objects both encoders are built from: owned descriptors and primitives, one
//! execution on the process's stream, 64-byte aligned buffers, bfloat16 conversion, and
//! [`Layer`], a convolution's or inner product's three primitives (forward, backward data,
//! backward weights) for one batch size, weights passed in at each call in the parameters' own
//! layout ([`Weights`]) and reordered into the primitives' once per version of them.

use std::collections::HashMap;
use std::ffi::c_void;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use super::ffi::{self, Handle};
use super::{Onednn, Precision, check};
use crate::env::{FRAME_SIDE, STACK};
use crate::model::params::NamedParams;

/// One convolution's geometry.
#[derive(Debug, Clone, Copy)]
pub(super) struct Geometry {
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub stride: usize,
    /// Zeros added on every side (IMPALA's "same" 3x3 convolutions: 1).
    pub pad: usize,
    pub side_in: usize,
    pub side_out: usize,
}

impl Geometry {
    pub fn new(
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad: usize,
        side_in: usize,
    ) -> Self {
        let side_out = (side_in + 2 * pad - k) / stride + 1;
        Geometry { cin, cout, k, stride, pad, side_in, side_out }
    }
}

/// What a layer's products run in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Compute {
    F32,
    /// oneDNN's bfloat16 kernels: bfloat16 operands, float32 accumulation and outputs.
    Bf16,
    /// The same numbers on float32 kernels: every operand (input, weight, output gradient)
    /// rounded to bfloat16 first, so the products are exact and only the summation order can
    /// differ from [`Compute::Bf16`]'s. For checking bfloat16's numerics on a CPU without
    /// bfloat16 kernels ([`super::emulate_bf16`]); float32's kernels, not bfloat16's speed.
    Bf16Emulated,
}

impl Compute {
    /// `precision` on this process's kernels: bfloat16 emulated where asked for.
    pub fn new(precision: Precision) -> Self {
        match precision {
            Precision::F32 => Compute::F32,
            Precision::Bf16 if super::bf16_emulated() => Compute::Bf16Emulated,
            Precision::Bf16 => Compute::Bf16,
        }
    }

    pub fn precision(self) -> Precision {
        match self {
            Compute::F32 => Precision::F32,
            Compute::Bf16 | Compute::Bf16Emulated => Precision::Bf16,
        }
    }
}

/// An owned memory descriptor.
pub(super) struct Md(pub Handle);
/// An owned primitive descriptor.
pub(super) struct Pd(pub Handle);
/// An owned primitive.
pub(super) struct Prim(Handle);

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
        unsafe { (api().primitive_destroy)(self.0) };
    }
}

pub(super) fn api() -> &'static ffi::Api {
    &Onednn::get().expect("oneDNN is loaded before any of its objects exist").api
}

/// The loaded oneDNN, its threads set to the learner's (`--threads`, RAYON_NUM_THREADS) for
/// the calling thread: OpenMP would otherwise start one per core whatever a Slurm task was
/// given. Every creation and execution comes through here, since OpenMP keeps the setting per
/// calling thread and oneDNN fixes a primitive's threads when it creates it.
pub(super) fn dnnl() -> &'static Onednn {
    let d = Onednn::get().expect("oneDNN is loaded");
    if let Some(set) = d.api.omp_set_num_threads {
        // SAFETY: takes any positive count.
        unsafe { set(rayon::current_num_threads() as i32) };
    }
    d
}

pub(super) fn md(dims: &[usize], dt: i32, tag: i32) -> Result<Md, String> {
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
pub(super) fn query(pd: &Pd, what: i32) -> Result<Md, String> {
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

pub(super) fn prim(pd: &Pd) -> Result<Prim, String> {
    let mut h: Handle = std::ptr::null_mut();
    // SAFETY: a valid primitive descriptor.
    check(unsafe { (api().primitive_create)(&mut h, pd.0) }, "primitive_create")?;
    Ok(Prim(h))
}

fn reorder(from: &Md, to: &Md) -> Result<Prim, String> {
    let e = dnnl().engine;
    let mut pd: Handle = std::ptr::null_mut();
    // SAFETY: valid descriptors and engine; no attributes.
    check(
        unsafe {
            (api().reorder_primitive_desc_create)(&mut pd, from.0, e, to.0, e, std::ptr::null_mut())
        },
        "reorder_primitive_desc_create",
    )?;
    prim(&Pd(pd))
}

/// Whether `a` and `b` describe the same layout (a reorder between them would be a copy).
fn same(a: &Md, b: &Md) -> bool {
    // SAFETY: valid descriptors.
    unsafe { (api().memory_desc_equal)(a.0, b.0) != 0 }
}

pub(super) fn size_of(m: &Md) -> usize {
    // SAFETY: a valid descriptor.
    unsafe { (api().memory_desc_get_size)(m.0) }
}

/// Runs `p` on oneDNN's stream with `args` (argument, descriptor, data) and waits.
pub(super) fn exec(p: &Prim, args: &[(i32, &Md, *mut c_void)]) -> Result<(), String> {
    let d = dnnl();
    let stream = d.stream.lock().unwrap_or_else(|e| e.into_inner());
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
        let s = (d.api.primitive_execute)(p.0, *stream, exec_args.len() as i32, exec_args.as_ptr());
        if s == ffi::SUCCESS { (d.api.stream_wait)(*stream) } else { s }
    };
    for m in mems {
        // SAFETY: created above, destroyed once.
        unsafe { (d.api.memory_destroy)(m) };
    }
    check(status, "primitive_execute")
}

/// Bytes aligned to 64 (oneDNN's blocked weight formats are read with aligned loads).
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Line([u8; 64]);

pub(super) struct Buf(Vec<Line>);
impl Buf {
    pub fn new(bytes: usize) -> Self {
        Buf(vec![Line([0; 64]); bytes.div_ceil(64)])
    }
    pub fn ptr(&mut self) -> *mut c_void {
        self.0.as_mut_ptr().cast()
    }

    /// Its first `len` floats.
    fn floats(&mut self, len: usize) -> &mut [f32] {
        assert!(len * 4 <= self.0.len() * 64, "{len} floats in a buffer of {} lines", self.0.len());
        // SAFETY: in bounds (above); 64-byte lines are aligned for f32, any bits are a float.
        unsafe { std::slice::from_raw_parts_mut(self.ptr().cast(), len) }
    }
}

/// bfloat16 of `x`, rounded to nearest even (branch-free so that it vectorizes; activations
/// and gradients are finite, the learner stops on a non-finite loss).
fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// [`bf16`] of every element, on every core.
pub(super) fn to_bf16(x: &[f32]) -> Vec<u16> {
    let mut out = vec![0u16; x.len()];
    par_bf16_into(x, &mut out);
    out
}

/// [`bf16`] of every element of `x` into `out` (of the same length), on every core.
pub(super) fn par_bf16_into(x: &[f32], out: &mut [u16]) {
    shares(out, 1, |at, out| bf16_into(&x[at..at + out.len()], out));
}

/// A float32 buffer as oneDNN reads it for `precision`: borrowed as it is, or a bfloat16 copy.
pub(super) enum Input<'a> {
    F32(&'a [f32]),
    Bf16(Vec<u16>),
    Bf16Of(&'a [u16]),
}

impl Input<'_> {
    /// Where a layer computing in `compute` reads it: as it is, or (emulated bfloat16) widened
    /// back to float32 into `wide`.
    fn read(&self, compute: Compute, wide: &mut Vec<f32>) -> *mut c_void {
        let bits: &[u16] = match self {
            Input::Bf16(b) if compute == Compute::Bf16Emulated => b,
            Input::Bf16Of(b) if compute == Compute::Bf16Emulated => b,
            _ => return self.ptr(),
        };
        *wide = bits.iter().map(|&b| widen(b)).collect();
        wide.as_mut_ptr().cast()
    }

    /// For oneDNN's source arguments, which it only reads.
    fn ptr(&self) -> *mut c_void {
        match self {
            Input::F32(x) => x.as_ptr() as *mut c_void,
            Input::Bf16(x) => x.as_ptr() as *mut c_void,
            Input::Bf16Of(x) => x.as_ptr() as *mut c_void,
        }
    }
}

/// [`bf16`] of `x` into `out` (of the same length).
pub(super) fn bf16_into(x: &[f32], out: &mut [u16]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = bf16(v));
}

/// The float32 value of a bfloat16 (exact).
fn widen(b: u16) -> f32 {
    f32::from_bits(u32::from(b) << 16)
}

/// `x` rounded to bfloat16's precision in place ([`Compute::Bf16Emulated`]'s weights).
fn round_to_bf16(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = widen(bf16(*v)));
}

pub(super) fn input(x: &[f32], precision: Precision) -> Input<'_> {
    match precision {
        Precision::F32 => Input::F32(x),
        Precision::Bf16 => Input::Bf16(to_bf16(x)),
    }
}

/// One layer's three primitives (forward, backward-data, backward-weights) for one batch size,
/// the weight layouts they chose, and the reorders between those and the parameters' own
/// layout: what a convolution and an inner product share.
pub(super) struct Layer {
    src: Md,
    dst: Md,
    diff_dst: Md,
    diff_src: Md,
    bias: Md,
    user_w: Md,
    fwd: Prim,
    fwd_w: Md,
    to_fwd_w: Prim,
    bwd_data: Prim,
    bwd_data_w: Md,
    to_bwd_data_w: Prim,
    /// Backward-data reads the forward's layout (the inner product's does on AVX2), so it
    /// reads the forward's kept weights: one reorder a version, not two.
    bwd_data_reads_fwd_w: bool,
    bwd_w: Prim,
    diff_w: Md,
    /// None where the weight gradient comes out in the parameters' layout already.
    from_diff_w: Option<Prim>,
    /// Floats in the weights and in the bias.
    sizes: (usize, usize),
    compute: Compute,
    /// The weights in `fwd_w`'s and `bwd_data_w`'s layouts by parameter path ([`Kept`]).
    reordered: [Mutex<HashMap<String, Kept>>; 2],
}

/// One weight's buffers in one primitive's layout, two of them: the online network's and the
/// target network's versions both stay while neither changes (a target copied from the online
/// network every few thousand updates), and a version not kept goes into the buffer that was
/// not read last, so the target's read at every update (a soft update changes it each time)
/// leaves the online network's kept. Allocated at first use, then reused.
#[derive(Default)]
struct Kept {
    /// The version each buffer holds (None while being rewritten, or for weights read without
    /// a version, which never match).
    slots: [(Option<u64>, Option<Buf>); 2],
    /// The slot read last.
    last: usize,
}

/// A network's parameters by path as its layers read them, and the version that names these
/// values while they stay the same ([`next_version`]): each layer reorders a weight into its
/// primitives' layouts once per version and keeps it (acting between two updates, the
/// update's passes; two versions at a time, the online and the target network's), where
/// `None` reorders at every call.
#[derive(Clone, Copy)]
pub struct Weights<'a> {
    pub params: &'a NamedParams,
    pub version: Option<u64>,
}

/// A version no other parameters in this process had: take one whenever weights change.
pub fn next_version() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// One weight of [`Weights`], with its path and version.
#[derive(Clone, Copy)]
pub(super) struct Weight<'a> {
    path: &'a str,
    data: &'a [f32],
    version: Option<u64>,
}

impl<'a> Weights<'a> {
    /// The values of `path`.
    pub(super) fn get(&self, path: &str) -> &'a [f32] {
        let t = self.params.get(path).unwrap_or_else(|| panic!("parameter {path} missing"));
        &t.data
    }

    /// The weight at `path`, for a layer to reorder (or find reordered).
    pub(super) fn weight<'b>(&self, path: &'b str) -> Weight<'b>
    where
        'a: 'b,
    {
        Weight { path, data: self.get(path), version: self.version }
    }
}

/// Which of a layer's primitives reads the weights.
#[derive(Clone, Copy)]
enum Reader {
    Forward,
    BackwardData,
}

/// The descriptors a layer is built from: its activations and gradients as oneDNN reads them,
/// weights and weight gradients left to the primitives (`any`), and the parameters' layout.
struct Descriptors {
    src: Md,
    dst: Md,
    diff_dst: Md,
    diff_src: Md,
    any_w: Md,
    any_dw: Md,
    user_w: Md,
    bias: Md,
}

impl Descriptors {
    /// `src`/`dst` dims, the weights' dims, their tags, and the parameters' weight tag.
    fn new(
        src: &[usize],
        dst: &[usize],
        w: &[usize],
        act_tag: i32,
        user_tag: i32,
        compute: Compute,
    ) -> Result<Self, String> {
        let dt = match compute {
            Compute::F32 | Compute::Bf16Emulated => ffi::F32,
            Compute::Bf16 => ffi::BF16,
        };
        Ok(Descriptors {
            src: md(src, dt, act_tag)?,
            dst: md(dst, ffi::F32, act_tag)?,
            diff_dst: md(dst, dt, act_tag)?,
            diff_src: md(src, ffi::F32, act_tag)?,
            any_w: md(w, dt, ffi::TAG_ANY)?,
            any_dw: md(w, ffi::F32, ffi::TAG_ANY)?,
            user_w: md(w, ffi::F32, user_tag)?,
            bias: md(&[w[0]], ffi::F32, ffi::TAG_A)?,
        })
    }
}

impl Layer {
    /// The layer of `d` from its three primitive descriptors.
    fn from(
        d: Descriptors,
        (f, bd, bw): (Pd, Pd, Pd),
        sizes: (usize, usize),
        compute: Compute,
    ) -> Result<Self, String> {
        let fwd_w = query(&f, ffi::QUERY_WEIGHTS_MD)?;
        let bwd_data_w = query(&bd, ffi::QUERY_WEIGHTS_MD)?;
        let diff_w = query(&bw, ffi::QUERY_DIFF_WEIGHTS_MD)?;
        let from_diff_w =
            if same(&diff_w, &d.user_w) { None } else { Some(reorder(&diff_w, &d.user_w)?) };
        Ok(Layer {
            to_fwd_w: reorder(&d.user_w, &fwd_w)?,
            to_bwd_data_w: reorder(&d.user_w, &bwd_data_w)?,
            bwd_data_reads_fwd_w: same(&bwd_data_w, &fwd_w),
            from_diff_w,
            fwd: prim(&f)?,
            bwd_data: prim(&bd)?,
            bwd_w: prim(&bw)?,
            src: d.src,
            dst: d.dst,
            diff_dst: d.diff_dst,
            diff_src: d.diff_src,
            bias: d.bias,
            user_w: d.user_w,
            fwd_w,
            bwd_data_w,
            diff_w,
            sizes,
            compute,
            reordered: Default::default(),
        })
    }

    /// A convolution of geometry `g` on `n` samples, channels-last.
    pub(super) fn conv(g: Geometry, n: usize, compute: Compute) -> Result<Self, String> {
        let d = Descriptors::new(
            &[n, g.cin, g.side_in, g.side_in],
            &[n, g.cout, g.side_out, g.side_out],
            &[g.cout, g.cin, g.k, g.k],
            ffi::TAG_ACDB,
            ffi::TAG_ABCD,
            compute,
        )?;
        let (e, null) = (dnnl().engine, std::ptr::null_mut());
        let s = [g.stride as i64, g.stride as i64];
        let zero = [0i64; 2];
        let pad = [g.pad as i64; 2];
        let (mut f, mut bd, mut bw) = (null, null, null);
        // SAFETY: valid descriptors, engine, 2-d strides, dilations and paddings; no attributes.
        unsafe {
            let a = api();
            check(
                (a.convolution_forward_primitive_desc_create)(
                    &mut f,
                    e,
                    ffi::FORWARD_TRAINING,
                    ffi::CONVOLUTION_DIRECT,
                    d.src.0,
                    d.any_w.0,
                    d.bias.0,
                    d.dst.0,
                    s.as_ptr(),
                    zero.as_ptr(),
                    pad.as_ptr(),
                    pad.as_ptr(),
                    null,
                ),
                "convolution_forward_primitive_desc_create",
            )?;
            let f = Pd(f);
            check(
                (a.convolution_backward_data_primitive_desc_create)(
                    &mut bd,
                    e,
                    ffi::CONVOLUTION_DIRECT,
                    d.diff_src.0,
                    d.any_w.0,
                    d.diff_dst.0,
                    s.as_ptr(),
                    zero.as_ptr(),
                    pad.as_ptr(),
                    pad.as_ptr(),
                    f.0,
                    null,
                ),
                "convolution_backward_data_primitive_desc_create",
            )?;
            let bd = Pd(bd);
            check(
                (a.convolution_backward_weights_primitive_desc_create)(
                    &mut bw,
                    e,
                    ffi::CONVOLUTION_DIRECT,
                    d.src.0,
                    d.any_dw.0,
                    d.bias.0,
                    d.diff_dst.0,
                    s.as_ptr(),
                    zero.as_ptr(),
                    pad.as_ptr(),
                    pad.as_ptr(),
                    f.0,
                    null,
                ),
                "convolution_backward_weights_primitive_desc_create",
            )?;
            let sizes = (g.cout * g.cin * g.k * g.k, g.cout);
            Layer::from(d, (f, bd, Pd(bw)), sizes, compute)
        }
    }

    /// The head's hidden layer (`[in, out]` as Burn stores it) on `n` samples.
    pub(super) fn inner_product(
        n: usize,
        ic: usize,
        oc: usize,
        compute: Compute,
    ) -> Result<Self, String> {
        let d = Descriptors::new(&[n, ic], &[n, oc], &[oc, ic], ffi::TAG_AB, ffi::TAG_BA, compute)?;
        let (e, null) = (dnnl().engine, std::ptr::null_mut());
        let (mut f, mut bd, mut bw) = (null, null, null);
        // SAFETY: valid descriptors and engine; no attributes.
        unsafe {
            let a = api();
            check(
                (a.inner_product_forward_primitive_desc_create)(
                    &mut f,
                    e,
                    ffi::FORWARD_TRAINING,
                    d.src.0,
                    d.any_w.0,
                    d.bias.0,
                    d.dst.0,
                    null,
                ),
                "inner_product_forward_primitive_desc_create",
            )?;
            let f = Pd(f);
            check(
                (a.inner_product_backward_data_primitive_desc_create)(
                    &mut bd,
                    e,
                    d.diff_src.0,
                    d.any_w.0,
                    d.diff_dst.0,
                    f.0,
                    null,
                ),
                "inner_product_backward_data_primitive_desc_create",
            )?;
            let bd = Pd(bd);
            check(
                (a.inner_product_backward_weights_primitive_desc_create)(
                    &mut bw,
                    e,
                    d.src.0,
                    d.any_dw.0,
                    d.bias.0,
                    d.diff_dst.0,
                    f.0,
                    null,
                ),
                "inner_product_backward_weights_primitive_desc_create",
            )?;
            Layer::from(d, (f, bd, Pd(bw)), (oc * ic, oc), compute)
        }
    }

    /// Runs `f` on `w` in the layout `reader` reads weights in: reordered from the parameters'
    /// layout once per version of them and kept, or at this call for weights with no version
    /// (into a buffer of their own, so the online network's kept weights stay).
    fn with_weights<R>(
        &self,
        w: Weight,
        reader: Reader,
        f: impl FnOnce(*mut c_void) -> Result<R, String>,
    ) -> Result<R, String> {
        let reader = match reader {
            Reader::BackwardData if self.bwd_data_reads_fwd_w => Reader::Forward,
            r => r,
        };
        let (to, layout) = match reader {
            Reader::Forward => (&self.to_fwd_w, &self.fwd_w),
            Reader::BackwardData => (&self.to_bwd_data_w, &self.bwd_data_w),
        };
        let src = w.data.as_ptr() as *mut c_void;
        let reorder = |out: &mut Buf| {
            exec(to, &[(ffi::ARG_SRC, &self.user_w, src), (ffi::ARG_DST, layout, out.ptr())])?;
            if self.compute == Compute::Bf16Emulated {
                // The whole buffer: a blocked layout interleaves its padding (zeros).
                round_to_bf16(out.floats(size_of(layout) / 4));
            }
            Ok::<(), String>(())
        };
        let mut kept = self.reordered[reader as usize].lock().unwrap_or_else(|e| e.into_inner());
        if !kept.contains_key(w.path) {
            kept.insert(w.path.to_string(), Kept::default());
        }
        let kept = kept.get_mut(w.path).expect("inserted above");
        let held = kept.slots.iter().position(|(v, _)| v.is_some() && *v == w.version);
        let i = held.unwrap_or(1 - kept.last);
        kept.last = i;
        let (version, buf) = &mut kept.slots[i];
        let buf = buf.get_or_insert_with(|| Buf::new(size_of(layout)));
        if held.is_none() {
            // Into the buffer another version had: no allocation per update.
            *version = None;
            reorder(buf)?;
            *version = w.version;
        }
        f(buf.ptr())
    }

    /// `y = layer(x) + b`.
    pub(super) fn forward(
        &self,
        x: &Input,
        w: Weight,
        b: &[f32],
        y: &mut [f32],
    ) -> Result<(), String> {
        let mut wide = Vec::new();
        let x = x.read(self.compute, &mut wide);
        self.with_weights(w, Reader::Forward, |wf| {
            exec(
                &self.fwd,
                &[
                    (ffi::ARG_SRC, &self.src, x),
                    (ffi::ARG_WEIGHTS, &self.fwd_w, wf),
                    (ffi::ARG_BIAS, &self.bias, b.as_ptr() as *mut c_void),
                    (ffi::ARG_DST, &self.dst, y.as_mut_ptr().cast()),
                ],
            )
        })
    }

    /// The input gradient `dx` (float32) of the output gradient `dy`.
    pub(super) fn backward_data(
        &self,
        dy: &Input,
        w: Weight,
        dx: &mut [f32],
    ) -> Result<(), String> {
        let mut wide = Vec::new();
        let dy = dy.read(self.compute, &mut wide);
        self.with_weights(w, Reader::BackwardData, |wb| {
            exec(
                &self.bwd_data,
                &[
                    (ffi::ARG_DIFF_DST, &self.diff_dst, dy),
                    (ffi::ARG_WEIGHTS, &self.bwd_data_w, wb),
                    (ffi::ARG_DIFF_SRC, &self.diff_src, dx.as_mut_ptr().cast()),
                ],
            )
        })
    }

    /// Weight (the parameters' layout) and bias gradients from input `x` and output gradient
    /// `dy`.
    pub(super) fn backward_weights(
        &self,
        x: &Input,
        dy: &Input,
    ) -> Result<(Vec<f32>, Vec<f32>), String> {
        let (weights, bias) = self.sizes;
        let mut db = vec![0.0f32; bias];
        let (mut wide_x, mut wide_dy) = (Vec::new(), Vec::new());
        let x = x.read(self.compute, &mut wide_x);
        let dy = dy.read(self.compute, &mut wide_dy);
        let mut into = |dw: *mut c_void| {
            exec(
                &self.bwd_w,
                &[
                    (ffi::ARG_SRC, &self.src, x),
                    (ffi::ARG_DIFF_DST, &self.diff_dst, dy),
                    (ffi::ARG_DIFF_WEIGHTS, &self.diff_w, dw),
                    (ffi::ARG_DIFF_BIAS, &self.bias, db.as_mut_ptr().cast()),
                ],
            )
        };
        let w = written_whole(weights, |w| match &self.from_diff_w {
            None => into(w),
            // oneDNN's layout differs from the parameters': reordered into `w` after.
            Some(from) => {
                let mut dw = Buf::new(size_of(&self.diff_w));
                into(dw.ptr())?;
                exec(
                    from,
                    &[(ffi::ARG_SRC, &self.diff_w, dw.ptr()), (ffi::ARG_DST, &self.user_w, w)],
                )
            }
        })?;
        Ok((w, db))
    }
}

/// `len` floats that `fill` has a oneDNN primitive write whole (an output it fills, such as
/// a gradient), not zeroed first: the head's weight gradient is 6.4 MB an update.
pub(super) fn written_whole(
    len: usize,
    fill: impl FnOnce(*mut c_void) -> Result<(), String>,
) -> Result<Vec<f32>, String> {
    let mut v = Vec::<f32>::with_capacity(len);
    fill(v.as_mut_ptr().cast())?;
    // SAFETY: `fill` returned Ok, so the primitive wrote all `len` floats of the allocation.
    unsafe { v.set_len(len) };
    Ok(v)
}

/// The entry of `cache` for batch size `n`, built on first use: oneDNN compiles a kernel per
/// batch size, so a network keeps one set of primitives for each.
pub(super) fn per_batch<T>(
    cache: &Mutex<HashMap<usize, Arc<T>>>,
    n: usize,
    build: impl FnOnce() -> Result<T, String>,
) -> Result<Arc<T>, String> {
    let mut cache = cache.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(l) = cache.get(&n) {
        return Ok(l.clone());
    }
    let l = Arc::new(build()?);
    cache.insert(n, l.clone());
    Ok(l)
}

/// Buffers (of floats, or of their bfloat16 copies) kept across passes by length. A pass of
/// the IMPALA network at batch 128 makes tens of MB of activations; fresh ones cost a zeroing
/// or the kernel's page faults at every pass. What [`Spare::take`] gives holds an earlier
/// pass's values: for outputs written whole.
pub(super) struct Spare<T>(Mutex<HashMap<usize, Vec<Vec<T>>>>);

impl<T> Default for Spare<T> {
    fn default() -> Self {
        Spare(Mutex::default())
    }
}

impl<T: Clone + Default> Spare<T> {
    pub fn take(&self, len: usize) -> Vec<T> {
        let mut spare = self.0.lock().unwrap_or_else(|e| e.into_inner());
        spare.get_mut(&len).and_then(Vec::pop).unwrap_or_else(|| vec![T::default(); len])
    }

    pub fn give(&self, buffers: impl IntoIterator<Item = Vec<T>>) {
        let mut spare = self.0.lock().unwrap_or_else(|e| e.into_inner());
        // Empty ones (a float32 pass's absent bfloat16 copies) are nothing to keep.
        for b in buffers.into_iter().filter(|b| !b.is_empty()) {
            spare.entry(b.len()).or_default().push(b);
        }
    }
}

/// Elements below which a pass between oneDNN's calls stays on the calling thread.
const SHARE_MIN: usize = 1 << 15;

/// One parallel region's work: `f` on a thread's share of `len` elements at `ptr`.
struct Region<'a, T, F> {
    ptr: *mut T,
    len: usize,
    unit: usize,
    f: &'a F,
    gomp: ffi::Gomp,
}

/// Each OpenMP thread's share of a [`Region`]: whole `unit`s, the last thread's to the end.
unsafe extern "C" fn share<T, F: Fn(usize, &mut [T]) + Sync>(data: *mut c_void) {
    // SAFETY: `data` is the `Region` that `shares` keeps alive until the team has joined; the
    // threads' ranges are disjoint and inside its slice.
    unsafe {
        let r = &*(data as *const Region<T, F>);
        let (t, nt) = ((r.gomp.thread_num)() as usize, (r.gomp.num_threads)().max(1) as usize);
        let units = r.len / r.unit;
        let from = units * t / nt * r.unit;
        let to = if t + 1 == nt { r.len } else { units * (t + 1) / nt * r.unit };
        if from < to {
            (r.f)(from, std::slice::from_raw_parts_mut(r.ptr.add(from), to - from));
        }
    }
}

/// `f(offset, part)` over disjoint parts of `x` (cut at multiples of `unit` elements) on
/// oneDNN's own OpenMP threads, a part each: the host's passes between oneDNN's calls (ReLUs,
/// layouts, bfloat16 copies) then use every core as the kernels do. On Rayon's threads they
/// got slower instead (OpenMP's workers spin for a while after each call, on the same cores).
/// Small passes, and a oneDNN on another threading runtime, run on the calling thread. `f`
/// must not panic (a panic cannot unwind out of an OpenMP thread: the process aborts).
pub(super) fn shares<T: Send, F: Fn(usize, &mut [T]) + Sync>(x: &mut [T], unit: usize, f: F) {
    let d = dnnl();
    match d.api.gomp {
        Some(gomp) if x.len() >= SHARE_MIN && x.len() >= 2 * unit => {
            let region = Region { ptr: x.as_mut_ptr(), len: x.len(), unit, f: &f, gomp };
            let data = &region as *const Region<T, F> as *mut c_void;
            // SAFETY: `share` reads `region` (alive until this returns, when the team has
            // joined) and hands each thread a disjoint part of `x`, borrowed mutably here.
            unsafe { (gomp.parallel)(share::<T, F>, data, 0, 0) };
        }
        _ => f(0, x),
    }
}

/// Stacked u8 frames `[n, 4, 84, 84]` as float `[n, 84, 84, 4]` (channels-last) in [0, 1].
pub(super) fn frames_nhwc(obs: &[u8], x: &mut [f32]) {
    let px = FRAME_SIDE * FRAME_SIDE;
    shares(x, px * STACK, |at, x| {
        let obs = &obs[at..at + x.len()];
        for (xs, o) in x.chunks_exact_mut(px * STACK).zip(obs.chunks_exact(px * STACK)) {
            for (i, pixel) in xs.chunks_exact_mut(STACK).enumerate() {
                for (c, v) in pixel.iter_mut().enumerate() {
                    *v = f32::from(o[c * px + i]) * (1.0 / 255.0);
                }
            }
        }
    });
}

/// `x = max(x, 0)`.
pub(super) fn relu(x: &mut [f32]) {
    shares(x, 1, |_, x| x.iter_mut().for_each(|v| *v = v.max(0.0)));
}

/// `y += x` (a residual sum).
pub(super) fn add(y: &mut [f32], x: &[f32]) {
    shares(y, 1, |at, y| y.iter_mut().zip(&x[at..]).for_each(|(y, &x)| *y += x));
}

/// `out = max(x, 0)`.
pub(super) fn relu_into(x: &[f32], out: &mut [f32]) {
    shares(out, 1, |at, out| {
        out.iter_mut().zip(&x[at..]).for_each(|(o, &v)| *o = v.max(0.0));
    });
}

/// `dh` zeroed where the ReLU's output `h` is: the ReLU's backward.
pub(super) fn relu_mask(dh: &mut [f32], h: &[f32]) {
    shares(dh, 1, |at, dh| {
        dh.iter_mut().zip(&h[at..]).for_each(|(d, &v)| {
            if v <= 0.0 {
                *d = 0.0
            }
        })
    });
}

#[cfg(test)]
mod tests {
    #[test]
    fn bfloat16_rounds_to_nearest_even() {
        use super::bf16;
        assert_eq!(bf16(1.0), 0x3f80);
        assert_eq!(bf16(-2.5), 0xc020);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: even (1.0) wins; a hair above rounds up.
        assert_eq!(bf16(1.0 + 1.0 / 256.0), 0x3f80);
        assert_eq!(bf16(f32::from_bits(0x3f80_8001)), 0x3f81);
        assert_eq!(super::to_bf16(&[0.0, -0.0, 1.0]), vec![0, 0x8000, 0x3f80]);
    }
}
