//! The Nature CNN on oneDNN: its three convolutions forward, backward-data and
//! backward-weights as oneDNN primitives (float32, or bfloat16 inputs with float32
//! accumulation and outputs), activations channels-last (`nhwc`) in float32 between them; the
//! head's hidden layer as a oneDNN inner product, its small output layer and the ReLUs on the
//! host. Weights come
//! in and gradients go out in the parameters' own layout and names ([`NamedParams`]), so the
//! optimizer, checkpoints and transfer are the host learner's; tests/onednn.rs holds both
//! equal. Primitives are built once per batch size (oneDNN compiles a kernel for each).

use std::collections::HashMap;
use std::ffi::c_void;
use std::sync::{Arc, Mutex};

use super::ffi::{self, Handle};
use super::{Onednn, Precision, check};
use crate::env::{FRAME_SIDE, STACK};
use crate::model::QNetworkConfig;
use crate::model::host::{self, Frozen, gemm as mm};
use crate::model::params::{HostTensor, NamedParams};

/// One convolution's geometry.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    side_in: usize,
    side_out: usize,
}

fn geometries(c: [usize; 3]) -> [Geometry; 3] {
    let g = |cin, cout, k, stride, side_in: usize| Geometry {
        cin,
        cout,
        k,
        stride,
        side_in,
        side_out: (side_in - k) / stride + 1,
    };
    let g1 = g(STACK, c[0], 8, 4, FRAME_SIDE);
    let g2 = g(c[0], c[1], 4, 2, g1.side_out);
    let g3 = g(c[1], c[2], 3, 1, g2.side_out);
    [g1, g2, g3]
}

/// An owned memory descriptor.
struct Md(Handle);
/// An owned primitive descriptor.
struct Pd(Handle);
/// An owned primitive.
struct Prim(Handle);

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

fn api() -> &'static ffi::Api {
    &Onednn::get().expect("oneDNN is loaded before any of its objects exist").api
}

fn dnnl() -> &'static Onednn {
    Onednn::get().expect("oneDNN is loaded")
}

fn md(dims: &[usize], dt: i32, tag: i32) -> Result<Md, String> {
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
fn query(pd: &Pd, what: i32) -> Result<Md, String> {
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

fn prim(pd: &Pd) -> Result<Prim, String> {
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

fn size_of(m: &Md) -> usize {
    // SAFETY: a valid descriptor.
    unsafe { (api().memory_desc_get_size)(m.0) }
}

/// Runs `p` on oneDNN's stream with `args` (argument, descriptor, data) and waits.
fn exec(p: &Prim, args: &[(i32, &Md, *mut c_void)]) -> Result<(), String> {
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

struct Buf(Vec<Line>);
impl Buf {
    fn new(bytes: usize) -> Self {
        Buf(vec![Line([0; 64]); bytes.div_ceil(64)])
    }
    fn ptr(&mut self) -> *mut c_void {
        self.0.as_mut_ptr().cast()
    }
}

/// bfloat16 of `x`, rounded to nearest even (branch-free so that it vectorizes; activations
/// and gradients are finite, the learner stops on a non-finite loss).
fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// [`bf16`] of every element, on every core.
fn to_bf16(x: &[f32]) -> Vec<u16> {
    use rayon::prelude::*;
    let mut out = vec![0u16; x.len()];
    out.par_chunks_mut(1 << 14).zip(x.par_chunks(1 << 14)).for_each(|(o, i)| {
        o.iter_mut().zip(i).for_each(|(o, &v)| *o = bf16(v));
    });
    out
}

/// A float32 buffer as oneDNN reads it for `precision`: borrowed as it is, or a bfloat16 copy.
enum Input<'a> {
    F32(&'a [f32]),
    Bf16(Vec<u16>),
    Bf16Of(&'a [u16]),
}

impl Input<'_> {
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
fn bf16_into(x: &[f32], out: &mut [u16]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = bf16(v));
}

fn input(x: &[f32], precision: Precision) -> Input<'_> {
    match precision {
        Precision::F32 => Input::F32(x),
        Precision::Bf16 => Input::Bf16(to_bf16(x)),
    }
}

/// One layer's three primitives (forward, backward-data, backward-weights) for one batch size,
/// the weight layouts they chose, and the reorders between those and the parameters' own
/// layout: what a convolution and an inner product share.
struct Layer {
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
    bwd_w: Prim,
    diff_w: Md,
    from_diff_w: Prim,
    /// Floats in the weights and in the bias.
    sizes: (usize, usize),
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
        precision: Precision,
    ) -> Result<Self, String> {
        let dt = match precision {
            Precision::F32 => ffi::F32,
            Precision::Bf16 => ffi::BF16,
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
    fn from(d: Descriptors, f: Pd, bd: Pd, bw: Pd, sizes: (usize, usize)) -> Result<Self, String> {
        let fwd_w = query(&f, ffi::QUERY_WEIGHTS_MD)?;
        let bwd_data_w = query(&bd, ffi::QUERY_WEIGHTS_MD)?;
        let diff_w = query(&bw, ffi::QUERY_DIFF_WEIGHTS_MD)?;
        Ok(Layer {
            to_fwd_w: reorder(&d.user_w, &fwd_w)?,
            to_bwd_data_w: reorder(&d.user_w, &bwd_data_w)?,
            from_diff_w: reorder(&diff_w, &d.user_w)?,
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
        })
    }

    /// A convolution of geometry `g` on `n` samples, channels-last.
    fn conv(g: Geometry, n: usize, precision: Precision) -> Result<Self, String> {
        let d = Descriptors::new(
            &[n, g.cin, g.side_in, g.side_in],
            &[n, g.cout, g.side_out, g.side_out],
            &[g.cout, g.cin, g.k, g.k],
            ffi::TAG_ACDB,
            ffi::TAG_ABCD,
            precision,
        )?;
        let (e, null) = (dnnl().engine, std::ptr::null_mut());
        let s = [g.stride as i64, g.stride as i64];
        let zero = [0i64; 2];
        let (mut f, mut bd, mut bw) = (null, null, null);
        // SAFETY: valid descriptors, engine, 2-d strides/dilations/paddings; no attributes.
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
                    zero.as_ptr(),
                    zero.as_ptr(),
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
                    zero.as_ptr(),
                    zero.as_ptr(),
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
                    zero.as_ptr(),
                    zero.as_ptr(),
                    f.0,
                    null,
                ),
                "convolution_backward_weights_primitive_desc_create",
            )?;
            let sizes = (g.cout * g.cin * g.k * g.k, g.cout);
            Layer::from(d, f, bd, Pd(bw), sizes)
        }
    }

    /// The head's hidden layer (`[in, out]` as Burn stores it) on `n` samples.
    fn inner_product(n: usize, ic: usize, oc: usize, precision: Precision) -> Result<Self, String> {
        let d =
            Descriptors::new(&[n, ic], &[n, oc], &[oc, ic], ffi::TAG_AB, ffi::TAG_BA, precision)?;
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
            Layer::from(d, f, bd, Pd(bw), (oc * ic, oc))
        }
    }

    /// `w` (the parameters' layout) in the layout `to` reorders it into.
    fn weights(&self, w: &[f32], to: &Prim, layout: &Md) -> Result<Buf, String> {
        let mut out = Buf::new(size_of(layout));
        let src = w.as_ptr() as *mut c_void;
        exec(to, &[(ffi::ARG_SRC, &self.user_w, src), (ffi::ARG_DST, layout, out.ptr())])?;
        Ok(out)
    }

    /// `y = layer(x) + b`.
    fn forward(&self, x: &Input, w: &[f32], b: &[f32], y: &mut [f32]) -> Result<(), String> {
        let mut wf = self.weights(w, &self.to_fwd_w, &self.fwd_w)?;
        exec(
            &self.fwd,
            &[
                (ffi::ARG_SRC, &self.src, x.ptr()),
                (ffi::ARG_WEIGHTS, &self.fwd_w, wf.ptr()),
                (ffi::ARG_BIAS, &self.bias, b.as_ptr() as *mut c_void),
                (ffi::ARG_DST, &self.dst, y.as_mut_ptr().cast()),
            ],
        )
    }

    /// The input gradient `dx` (float32) of the output gradient `dy`.
    fn backward_data(&self, dy: &Input, w: &[f32], dx: &mut [f32]) -> Result<(), String> {
        let mut wb = self.weights(w, &self.to_bwd_data_w, &self.bwd_data_w)?;
        exec(
            &self.bwd_data,
            &[
                (ffi::ARG_DIFF_DST, &self.diff_dst, dy.ptr()),
                (ffi::ARG_WEIGHTS, &self.bwd_data_w, wb.ptr()),
                (ffi::ARG_DIFF_SRC, &self.diff_src, dx.as_mut_ptr().cast()),
            ],
        )
    }

    /// Weight (the parameters' layout) and bias gradients from input `x` and output gradient
    /// `dy`.
    fn backward_weights(&self, x: &Input, dy: &Input) -> Result<(Vec<f32>, Vec<f32>), String> {
        let (weights, bias) = self.sizes;
        let mut dw = Buf::new(size_of(&self.diff_w));
        let mut db = vec![0.0f32; bias];
        exec(
            &self.bwd_w,
            &[
                (ffi::ARG_SRC, &self.src, x.ptr()),
                (ffi::ARG_DIFF_DST, &self.diff_dst, dy.ptr()),
                (ffi::ARG_DIFF_WEIGHTS, &self.diff_w, dw.ptr()),
                (ffi::ARG_DIFF_BIAS, &self.bias, db.as_mut_ptr().cast()),
            ],
        )?;
        let mut w = vec![0.0f32; weights];
        let to = (ffi::ARG_DST, &self.user_w, w.as_mut_ptr().cast());
        exec(&self.from_diff_w, &[(ffi::ARG_SRC, &self.diff_w, dw.ptr()), to])?;
        Ok((w, db))
    }
}

/// The three convolutions (with their geometry) and the head's hidden layer for one batch
/// size.
struct Layers([(Geometry, Layer); 3], Layer);

// SAFETY: oneDNN primitives and descriptors are immutable once created and may be used from
// any thread; every execution goes through the one stream under its mutex ([`exec`]).
unsafe impl Send for Layers {}
unsafe impl Sync for Layers {}

/// The Nature Q-network on oneDNN for one network configuration and precision.
pub struct Net {
    c: [usize; 3],
    hidden: usize,
    actions: usize,
    dueling: bool,
    pub precision: Precision,
    layers: Mutex<HashMap<usize, Arc<Layers>>>,
    /// Spare activation buffers by batch size.
    pool: Mutex<HashMap<usize, Vec<Activations>>>,
}

/// Whether [`Net`] computes `config`'s network: the Nature encoder on raw stacked frames.
pub fn supports(config: &QNetworkConfig) -> bool {
    crate::model::host::supports(config) && !config.frame_difference
}

/// Each convolution's weight and bias paths.
const CONV_PATHS: [(&str, &str); 3] = [
    ("encoder.conv1.weight", "encoder.conv1.bias"),
    ("encoder.conv2.weight", "encoder.conv2.bias"),
    ("encoder.conv3.weight", "encoder.conv3.bias"),
];

fn get<'a>(p: &'a NamedParams, path: &str) -> &'a [f32] {
    &p.get(path).unwrap_or_else(|| panic!("parameter {path} missing")).data
}

/// Activations of one forward pass, float32 `nhwc`, kept for the backward; allocated once per
/// batch size and reused ([`Net::take`]), since fresh zeroed buffers every pass cost more than
/// the bfloat16 convolutions.
struct Activations {
    x0: Vec<f32>,
    h: [Vec<f32>; 3],
    x4: Vec<f32>,
    h4: Vec<f32>,
    q: Vec<f32>,
    /// bfloat16 copies of the inputs of conv1, conv2, conv3 and fc (bfloat16 only): the
    /// forward and the weight gradients read the same ones.
    bf: [Vec<u16>; 4],
}

impl Activations {
    fn new(net: &Net, n: usize) -> Self {
        let [g1, g2, g3] = geometries(net.c);
        let side = |g: Geometry| n * g.side_out * g.side_out * g.cout;
        let x0 = vec![0.0; n * g1.side_in * g1.side_in * g1.cin];
        let f = net.features();
        let bf = match net.precision {
            Precision::F32 => Default::default(),
            Precision::Bf16 => {
                [vec![0; x0.len()], vec![0; side(g1)], vec![0; side(g2)], vec![0; n * f]]
            }
        };
        Activations {
            x0,
            h: [vec![0.0; side(g1)], vec![0.0; side(g2)], vec![0.0; side(g3)]],
            x4: vec![0.0; n * f],
            h4: vec![0.0; n * net.hidden],
            q: vec![0.0; n * net.actions],
            bf,
        }
    }

    /// Layer `k`'s input (0: the frames, 1-2: conv1-2's outputs, 3: the flattened features)
    /// as oneDNN reads it, converted to bfloat16 first if `convert`.
    fn input(&mut self, k: usize, precision: Precision, convert: bool) -> Input<'_> {
        let src: &[f32] = match k {
            0 => &self.x0,
            1 | 2 => &self.h[k - 1],
            _ => &self.x4,
        };
        match precision {
            Precision::F32 => Input::F32(src),
            Precision::Bf16 => {
                if convert {
                    bf16_into(src, &mut self.bf[k]);
                }
                Input::Bf16Of(&self.bf[k])
            }
        }
    }
}

impl Net {
    /// Builds (and tries) the primitives for `config` at `precision`; the error says what
    /// oneDNN could not do (e.g. bfloat16 on a CPU it has no kernel for).
    pub fn new(config: &QNetworkConfig, precision: Precision) -> Result<Self, String> {
        Onednn::get()?;
        let net = Net {
            c: config.channels,
            hidden: config.hidden,
            actions: config.num_actions,
            dueling: config.dueling,
            precision,
            layers: Mutex::new(HashMap::new()),
            pool: Mutex::new(HashMap::new()),
        };
        net.layers(1)?;
        Ok(net)
    }

    fn layers(&self, n: usize) -> Result<Arc<Layers>, String> {
        let mut cache = self.layers.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(l) = cache.get(&n) {
            return Ok(l.clone());
        }
        let [g1, g2, g3] = geometries(self.c);
        let conv = |g| Ok::<_, String>((g, Layer::conv(g, n, self.precision)?));
        let l = Arc::new(Layers(
            [conv(g1)?, conv(g2)?, conv(g3)?],
            Layer::inner_product(n, self.features(), self.hidden, self.precision)?,
        ));
        cache.insert(n, l.clone());
        Ok(l)
    }

    fn features(&self) -> usize {
        let [.., g3] = geometries(self.c);
        self.c[2] * g3.side_out * g3.side_out
    }

    fn take(&self, n: usize) -> Activations {
        let mut pool = self.pool.lock().unwrap_or_else(|e| e.into_inner());
        pool.get_mut(&n).and_then(Vec::pop).unwrap_or_else(|| Activations::new(self, n))
    }

    fn give_back(&self, n: usize, acts: Activations) {
        let mut pool = self.pool.lock().unwrap_or_else(|e| e.into_inner());
        pool.entry(n).or_default().push(acts);
    }

    fn forward_acts(&self, p: &NamedParams, obs: &[u8], n: usize) -> Result<Activations, String> {
        let layers = self.layers(n)?;
        let (h, a, f) = (self.hidden, self.actions, self.features());
        let mut acts = self.take(n);
        // u8 [n, 4, 84, 84] -> float [n, 84, 84, 4] in [0, 1].
        let px = FRAME_SIDE * FRAME_SIDE;
        for (xs, o) in acts.x0.chunks_exact_mut(px * STACK).zip(obs.chunks_exact(px * STACK)) {
            for (i, pixel) in xs.chunks_exact_mut(STACK).enumerate() {
                for (c, v) in pixel.iter_mut().enumerate() {
                    *v = f32::from(o[c * px + i]) * (1.0 / 255.0);
                }
            }
        }
        for (l, (_, conv)) in layers.0.iter().enumerate() {
            let (w, bias) = (get(p, CONV_PATHS[l].0), get(p, CONV_PATHS[l].1));
            let mut y = std::mem::take(&mut acts.h[l]);
            conv.forward(&acts.input(l, self.precision, true), w, bias, &mut y)?;
            y.iter_mut().for_each(|v| *v = v.max(0.0));
            acts.h[l] = y;
        }
        // PyTorch's flatten order (c, y, x) from channels-last.
        let (c3, pos) = (self.c[2], f / self.c[2]);
        for b in 0..n {
            for q in 0..pos {
                for c in 0..c3 {
                    acts.x4[b * f + c * pos + q] = acts.h[2][(b * pos + q) * c3 + c];
                }
            }
        }
        let (fc_w, fc_b) = (get(p, "head.fc.weight"), get(p, "head.fc.bias"));
        let mut h4 = std::mem::take(&mut acts.h4);
        layers.1.forward(&acts.input(3, self.precision, true), fc_w, fc_b, &mut h4)?;
        h4.iter_mut().for_each(|v| *v = v.max(0.0));
        acts.h4 = h4;
        mm(n, a, h, &mut acts.q, &acts.h4, false, get(p, "head.out.weight"), false);
        host::add_bias(&mut acts.q, get(p, "head.out.bias"));
        if self.dueling {
            let (vw, vb) = (get(p, "head.value.weight"), get(p, "head.value.bias"));
            host::dueling_combine(&mut acts.q, &acts.h4, vw, vb, a);
        }
        Ok(acts)
    }

    /// Q-values `[B, A]` of `batch` stacked u8 observations `[B, 4, 84, 84]`.
    pub fn forward(&self, p: &NamedParams, obs: &[u8], batch: usize) -> Result<Vec<f32>, String> {
        let acts = self.forward_acts(p, obs, batch)?;
        let q = acts.q.clone();
        self.give_back(batch, acts);
        Ok(q)
    }

    /// Forward and backward as [`crate::model::host::Net::forward_backward`] does: the same
    /// `loss_grad` contract, the gradients of every parameter that is not frozen, by path.
    pub fn forward_backward(
        &self,
        p: &NamedParams,
        obs: &[u8],
        n: usize,
        frozen: Frozen,
        loss_grad: impl Fn(usize, &[f32], &mut [f32]),
    ) -> Result<(Vec<f32>, NamedParams), String> {
        let mut acts = self.forward_acts(p, obs, n)?;
        let layers = self.layers(n)?;
        let (h, a, f) = (self.hidden, self.actions, self.features());
        let mut da = vec![0.0f32; n * a];
        let mut dv = vec![0.0f32; n];
        for (j, (q, d)) in acts.q.chunks_exact(a).zip(da.chunks_exact_mut(a)).enumerate() {
            loss_grad(j, q, d);
        }
        host::dueling_split(&mut da, &mut dv, a, self.dueling);
        let mut grads = NamedParams::new();
        let mut put = |path: &str, shape: Vec<usize>, data: Vec<f32>| {
            grads.insert(path.to_string(), HostTensor { shape, data });
        };
        let mut dh4 = vec![0.0f32; n * h];
        mm(n, h, a, &mut dh4, &da, false, get(p, "head.out.weight"), true);
        if self.dueling {
            let vw = get(p, "head.value.weight");
            for (drow, &v) in dh4.chunks_exact_mut(h).zip(&dv) {
                drow.iter_mut().zip(vw).for_each(|(d, &w)| *d += v * w);
            }
        }
        relu_mask(&mut dh4, &acts.h4);
        let dh4_in = input(&dh4, self.precision);
        if !frozen.head {
            let x4 = acts.input(3, self.precision, false);
            let (fc_w, fc_b) = layers.1.backward_weights(&x4, &dh4_in)?;
            put("head.fc.weight", vec![f, h], fc_w);
            put("head.fc.bias", vec![h], fc_b);
            let mut out_w = vec![0.0f32; h * a];
            mm(h, a, n, &mut out_w, &acts.h4, true, &da, false);
            put("head.out.weight", vec![h, a], out_w);
            let mut out_b = vec![0.0f32; a];
            host::col_sums(&da, &mut out_b);
            put("head.out.bias", vec![a], out_b);
            if self.dueling {
                let mut vw = vec![0.0f32; h];
                for (hrow, &v) in acts.h4.chunks_exact(h).zip(&dv) {
                    vw.iter_mut().zip(hrow).for_each(|(g, &x)| *g += x * v);
                }
                put("head.value.weight", vec![h, 1], vw);
                put("head.value.bias", vec![1], vec![dv.iter().sum()]);
            }
        }
        if frozen.conv_layers >= 3 {
            let q = acts.q.clone();
            self.give_back(n, acts);
            return Ok((q, grads));
        }
        let mut dx4 = vec![0.0f32; n * f];
        layers.1.backward_data(&dh4_in, get(p, "head.fc.weight"), &mut dx4)?;
        let (c3, pos) = (self.c[2], f / self.c[2]);
        let mut dy = vec![0.0f32; n * f];
        for b in 0..n {
            for q in 0..pos {
                for c in 0..c3 {
                    dy[(b * pos + q) * c3 + c] = dx4[b * f + c * pos + q];
                }
            }
        }
        // Down from conv3: each layer's output gradient masked by its ReLU, then its weight
        // gradient, then (unless the layer below is frozen) its input gradient.
        for l in (frozen.conv_layers..3).rev() {
            relu_mask(&mut dy, &acts.h[l]);
            let (g, conv) = &layers.0[l];
            let dy_in = input(&dy, self.precision);
            let (w, b) = conv.backward_weights(&acts.input(l, self.precision, false), &dy_in)?;
            put(CONV_PATHS[l].0, vec![g.cout, g.cin, g.k, g.k], w);
            put(CONV_PATHS[l].1, vec![g.cout], b);
            if l > frozen.conv_layers {
                let mut dx = vec![0.0f32; acts.h[l - 1].len()];
                let weights = get(p, CONV_PATHS[l].0);
                conv.backward_data(&dy_in, weights, &mut dx)?;
                dy = dx;
            }
        }
        let q = acts.q.clone();
        self.give_back(n, acts);
        Ok((q, grads))
    }
}

fn relu_mask(dh: &mut [f32], h: &[f32]) {
    dh.iter_mut().zip(h).for_each(|(d, &v)| {
        if v <= 0.0 {
            *d = 0.0
        }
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
