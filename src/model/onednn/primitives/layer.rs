//! [`Layer`]: a convolution's or inner product's three primitives (forward, backward data,
//! backward weights) for one batch size, weights passed in at each call in the parameters' own
//! layout ([`Weights`]) and reordered into the primitives' once per version of them
//! ([`KeptWeights`]).

use std::collections::HashMap;
use std::ffi::c_void;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use super::buffers::{Buf, written_whole};
use super::kept::{KeptWeights, Scatter};
use super::objects::{
    Attr, Md, Pd, PostOp, Prim, after, api, dnnl, exec, implementation, is_reference, md, prim,
    query, reorder, same, size_of,
};
use super::precision::{Compute, Input, round_to_bf16};
use crate::model::onednn::ffi;
use crate::model::onednn::library::check;
use crate::model::params::{HostTensor, NamedParams};

/// What a layer's forward does to its output as it writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    Linear,
    /// ReLU, as a oneDNN post-op: no pass of its own over the output. The backward reads its
    /// mask off the output (positive where the input was).
    Relu,
    /// [`Output::Relu`] written in bfloat16 ([`Layer::forward_bf16`], bfloat16's kernels
    /// only): where the next layer reads the output's bfloat16 copy and nothing its float32.
    ReluBf16,
    /// Linear, added to what the output buffer holds as it is written (a oneDNN post-op): a
    /// residual sum `y += layer(x)` with no pass of its own.
    Sum,
}

impl Output {
    /// The attributes that ask oneDNN for it (none for `Linear`).
    fn attr(self) -> Result<Option<Attr>, String> {
        match self {
            Output::Linear => Ok(None),
            Output::Relu | Output::ReluBf16 => after(PostOp::Relu).map(Some),
            Output::Sum => after(PostOp::Sum).map(Some),
        }
    }
}

/// What a layer's backward-data writes the input gradient in: float32, or (bfloat16's kernels
/// only) bfloat16 where only a bfloat16 layer reads it (the Nature network's: each layer's
/// output gradient is masked and read by bfloat16 kernels, so no float32 copy is written and
/// read again).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputGradient {
    F32,
    Bf16,
}

/// An input gradient's buffer for [`Layer::backward_data`], in the type its layer writes.
pub enum GradientOut<'a> {
    F32(&'a mut [f32]),
    Bf16(&'a mut [u16]),
}

impl GradientOut<'_> {
    /// Where it starts, and its size in bytes.
    fn raw(&mut self) -> (*mut c_void, usize) {
        match self {
            GradientOut::F32(x) => (x.as_mut_ptr().cast(), size_of_val(*x)),
            GradientOut::Bf16(x) => (x.as_mut_ptr().cast(), size_of_val(*x)),
        }
    }
}

/// What a layer computes in, what its forward writes, and what its backward-data writes.
pub type Kinds = (Compute, Output, InputGradient);

/// One convolution's geometry.
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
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

/// A convolution as its primitives compute it: a network's [`Geometry`], or the convolution
/// with the same products that a rearrangement makes of one (kernel, stride and sides as
/// `[height, width]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    pub cin: usize,
    pub cout: usize,
    pub k: [usize; 2],
    pub stride: [usize; 2],
    pub pad: usize,
    pub side_in: [usize; 2],
    pub side_out: [usize; 2],
}

impl From<Geometry> for Shape {
    fn from(g: Geometry) -> Self {
        Shape {
            cin: g.cin,
            cout: g.cout,
            k: [g.k; 2],
            stride: [g.stride; 2],
            pad: g.pad,
            side_in: [g.side_in; 2],
            side_out: [g.side_out; 2],
        }
    }
}

/// One layer's three primitives (forward, backward-data, backward-weights) for one batch size,
/// the weight layouts they chose, and the reorders between those and the parameters' own
/// layout: what a convolution and an inner product share.
pub struct Layer {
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
    /// Where the weight gradient comes out before that reorder: kept, not zeroed and
    /// page-faulted in again at every update (6.4 MB for the Nature head's, where no
    /// optimized kernel writes it in the parameters' layout).
    diff_w_out: Mutex<Option<Buf>>,
    /// Floats in the weights and in the bias.
    sizes: (usize, usize),
    compute: Compute,
    /// The weights in `fwd_w`'s and `bwd_data_w`'s layouts, kept with the network's other
    /// layers'.
    kept: Arc<KeptWeights>,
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

/// A layer's weights made from a parameter's ([`Weight::arranged`]), or a parameter's
/// gradient from the layer's, given the parameter's first dimension.
pub type Arrange = fn(&[f32], usize) -> Vec<f32>;

/// Where each element of a rearrangement's input goes (`to[at]`): an [`Arrange`]'s
/// permutation, worked out once for its kind and size ([`Moves::of`]) and kept. Rearranging
/// runs a few times an update (each new version of conv1's and conv2's weights, their
/// gradients back); working the indices out every time took ~0.4 ms of a batch-32 update on
/// the calling thread, the other one waiting (docs/performance.md).
pub struct Moves(Vec<u32>);

impl Moves {
    /// The moves for `key` (the rearrangement's name and sizes), from `pairs` (each element's
    /// `(at, to)`, a permutation of the indices) the first time it is asked for.
    pub fn of<I: Iterator<Item = (usize, usize)>>(
        key: (&'static str, [usize; 4]),
        pairs: impl FnOnce() -> I,
    ) -> Arc<Moves> {
        type Table = HashMap<(&'static str, [usize; 4]), Arc<Moves>>;
        static KEPT: OnceLock<Mutex<Table>> = OnceLock::new();
        let mut kept = KEPT.get_or_init(Mutex::default).lock().unwrap_or_else(|e| e.into_inner());
        let moves = kept.entry(key).or_insert_with(|| {
            let mut to = Vec::new();
            for (at, t) in pairs() {
                if to.len() <= at {
                    to.resize(at + 1, u32::MAX);
                }
                to[at] = u32::try_from(t).expect("a weight index within u32");
            }
            Arc::new(Moves(to))
        });
        moves.clone()
    }

    /// `x` with each element moved to where it goes: the weights in.
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        assert_eq!(x.len(), self.0.len(), "as many values as moves");
        let mut out = vec![0.0; x.len()];
        x.iter().zip(&self.0).for_each(|(&v, &to)| out[to as usize] = v);
        out
    }

    /// `y` with each element brought back from where it went: a gradient back.
    pub fn back(&self, y: &[f32]) -> Vec<f32> {
        assert_eq!(y.len(), self.0.len(), "as many values as moves");
        self.0.iter().map(|&to| y[to as usize]).collect()
    }
}

/// One weight of [`Weights`], with its path and version.
#[derive(Clone, Copy)]
pub struct Weight<'a> {
    path: &'a str,
    data: &'a [f32],
    /// The parameter's first dimension.
    rows: usize,
    version: Option<u64>,
    /// What the layer's weights are of the parameter's (none: the parameter itself), applied
    /// when it reorders them.
    arrange: Option<Arrange>,
}

impl Weight<'_> {
    /// The layer's weights are `arrange` of the parameter's, made when the layer reorders them
    /// (once per version): the rearranged conv1 and conv2 of [`crate::model::onednn::nature`].
    pub fn arranged(self, arrange: Arrange) -> Self {
        Weight { arrange: Some(arrange), ..self }
    }
}

impl<'a> Weights<'a> {
    /// The values of `path`.
    pub fn get(&self, path: &str) -> &'a [f32] {
        &self.tensor(path).data
    }

    fn tensor(&self, path: &str) -> &'a HostTensor {
        self.params.get(path).unwrap_or_else(|| panic!("parameter {path} missing"))
    }

    /// The weight at `path`, for a layer to reorder (or find reordered).
    pub fn weight<'b>(&self, path: &'b str) -> Weight<'b>
    where
        'a: 'b,
    {
        let t = self.tensor(path);
        let rows = t.shape.first().copied().unwrap_or(1);
        Weight { path, data: &t.data, rows, version: self.version, arrange: None }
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
        (compute, output, dx): Kinds,
    ) -> Result<Self, String> {
        let dt = match compute {
            Compute::F32 | Compute::Bf16Emulated => ffi::F32,
            Compute::Bf16 => ffi::BF16,
        };
        let dst_dt = match output {
            Output::ReluBf16 if compute.bf16_outputs() => ffi::BF16,
            Output::ReluBf16 => return Err(format!("a bfloat16 output on {}", compute.name())),
            Output::Linear | Output::Relu | Output::Sum => ffi::F32,
        };
        let diff_src_dt = match dx {
            InputGradient::Bf16 if compute.bf16_outputs() => ffi::BF16,
            InputGradient::Bf16 => {
                return Err(format!("a bfloat16 input gradient on {}", compute.name()));
            }
            InputGradient::F32 => ffi::F32,
        };
        Ok(Descriptors {
            src: md(src, dt, act_tag)?,
            dst: md(dst, dst_dt, act_tag)?,
            diff_dst: md(dst, dt, act_tag)?,
            diff_src: md(src, diff_src_dt, act_tag)?,
            any_w: md(w, dt, ffi::TAG_ANY)?,
            any_dw: md(w, ffi::F32, ffi::TAG_ANY)?,
            user_w: md(w, ffi::F32, user_tag)?,
            bias: md(&[w[0]], ffi::F32, ffi::TAG_A)?,
        })
    }
}

impl Layer {
    /// The layer of `d`, which computes `what` (its kind and shape, for
    /// [`super::reference_kernels`]), from its three primitive descriptors.
    fn from(
        d: Descriptors,
        (f, bd, bw): (Pd, Pd, Pd),
        what: &str,
        sizes: (usize, usize),
        (compute, kept): (Compute, &Arc<KeptWeights>),
    ) -> Result<Self, String> {
        let fwd_w = query(&f, ffi::QUERY_WEIGHTS_MD)?;
        let bwd_data_w = query(&bd, ffi::QUERY_WEIGHTS_MD)?;
        let diff_w = query(&bw, ffi::QUERY_DIFF_WEIGHTS_MD)?;
        let from_diff_w = if same(&diff_w, &d.user_w) {
            None
        } else {
            Some(reorder(&diff_w, &d.user_w, &format!("{what}'s weight gradient"))?)
        };
        let weights = format!("{what}'s weights");
        Ok(Layer {
            to_fwd_w: reorder(&d.user_w, &fwd_w, &weights)?,
            to_bwd_data_w: reorder(&d.user_w, &bwd_data_w, &weights)?,
            bwd_data_reads_fwd_w: same(&bwd_data_w, &fwd_w),
            from_diff_w,
            diff_w_out: Mutex::new(None),
            fwd: prim(&f, &format!("{what}, forward"))?,
            bwd_data: prim(&bd, &format!("{what}, backward data"))?,
            bwd_w: prim(&bw, &format!("{what}, backward weights"))?,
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
            kept: kept.clone(),
        })
    }

    /// A convolution of shape `g` on `n` samples, channels-last, computing and writing as
    /// `kinds` say, its weights kept in `kept`.
    pub fn conv(
        g: impl Into<Shape>,
        n: usize,
        kinds: Kinds,
        kept: &Arc<KeptWeights>,
    ) -> Result<Self, String> {
        let (compute, output, _) = kinds;
        let g: Shape = g.into();
        let d = Descriptors::new(
            &[n, g.cin, g.side_in[0], g.side_in[1]],
            &[n, g.cout, g.side_out[0], g.side_out[1]],
            &[g.cout, g.cin, g.k[0], g.k[1]],
            ffi::TAG_ACDB,
            ffi::TAG_ABCD,
            kinds,
        )?;
        let (e, null) = (dnnl().engine, std::ptr::null_mut());
        let s = g.stride.map(|s| s as i64);
        let zero = [0i64; 2];
        let pad = [g.pad as i64; 2];
        let (mut f, mut bd, mut bw) = (null, null, null);
        let attr = output.attr()?;
        let attr = attr.as_ref().map_or(null, |a| a.0);
        // SAFETY: valid descriptors, engine, 2-d strides, dilations and paddings; the forward's
        // attributes alive until it is made (it keeps a copy).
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
                    attr,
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
            let sizes = (g.cout * g.cin * g.k[0] * g.k[1], g.cout);
            let what = format!(
                "the {}x{} convolution {}->{} stride {}x{} of {n} {}x{} inputs in {}",
                g.k[0],
                g.k[1],
                g.cin,
                g.cout,
                g.stride[0],
                g.stride[1],
                g.side_in[0],
                g.side_in[1],
                compute.name(),
            );
            Layer::from(d, (f, bd, Pd(bw)), &what, sizes, (compute, kept))
        }
    }

    /// The head's hidden layer (`[in, out]` as Burn stores it) on `n` samples, computing and
    /// writing as `kinds` say, its weights kept in `kept`.
    pub fn inner_product(
        n: usize,
        (ic, oc): (usize, usize),
        kinds: Kinds,
        kept: &Arc<KeptWeights>,
    ) -> Result<Self, String> {
        let (compute, output, _) = kinds;
        let (src, dst, w) = ([n, ic], [n, oc], [oc, ic]);
        let d = Descriptors::new(&src, &dst, &w, ffi::TAG_AB, ffi::TAG_BA, kinds)?;
        let (e, null) = (dnnl().engine, std::ptr::null_mut());
        let (mut f, mut bd) = (null, null);
        let attr = output.attr()?;
        let attr = attr.as_ref().map_or(null, |a| a.0);
        // SAFETY: valid descriptors and engine; the forward's attributes alive until it is made.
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
                    attr,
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
            let backward_weights = |dw: &Md| {
                let mut bw = null;
                check(
                    (a.inner_product_backward_weights_primitive_desc_create)(
                        &mut bw,
                        e,
                        d.src.0,
                        dw.0,
                        d.bias.0,
                        d.diff_dst.0,
                        f.0,
                        null,
                    ),
                    "inner_product_backward_weights_primitive_desc_create",
                )
                .map(|()| Pd(bw))
            };
            // The weight gradient straight in the parameters' layout where an optimized kernel
            // writes it (oneDNN's gemm): no reorder of it after every backward (6.4 MB for the
            // Nature head's), for a kernel as fast in bfloat16 and a few percent slower in
            // float32 than the blocked layout's (docs/performance.md).
            let bw = match backward_weights(&d.user_w) {
                Ok(bw) if !is_reference(&implementation(&bw)) => bw,
                _ => backward_weights(&d.any_dw)?,
            };
            let what = format!("the inner product {ic}->{oc} of {n} inputs in {}", compute.name());
            Layer::from(d, (f, bd, bw), &what, (oc * ic, oc), (compute, kept))
        }
    }

    /// Runs `f` on `w` in the layout `reader` reads weights in: reordered from the parameters'
    /// layout once per version of them (unless the optimizer's pass wrote that version there)
    /// and kept, or at this call for weights with no version (into the buffer not read last,
    /// which then holds no version; the one read last stays).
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
        let reorder = |data: &[f32], out: &mut Buf| {
            let arranged = w.arrange.map(|arrange| arrange(data, w.rows));
            let src = arranged.as_deref().unwrap_or(data).as_ptr() as *mut c_void;
            exec(to, &[(ffi::ARG_SRC, &self.user_w, src), (ffi::ARG_DST, layout, out.ptr())])?;
            if self.compute == Compute::Bf16Emulated {
                // The whole buffer: a blocked layout interleaves its padding (zeros).
                round_to_bf16(out.floats(size_of(layout) / 4));
            }
            Ok::<(), String>(())
        };
        let size = size_of(layout);
        let entry = self.kept.entry(w.path, layout, || {
            Scatter::find(w.data.len(), w.rows, size, self.compute, reorder)
        })?;
        let mut laid = entry.lock().unwrap_or_else(|e| e.into_inner());
        let buf = laid.buffer(w.version, size, |out| reorder(w.data, out))?;
        f(buf.ptr())
    }

    /// `y = layer(x) + b` (`y += layer(x) + b` for a layer made with [`Output::Sum`]).
    pub fn forward(&self, x: &Input, w: Weight, b: &[f32], y: &mut [f32]) -> Result<(), String> {
        self.forward_to(x, w, b, (y.as_mut_ptr().cast(), size_of_val(y)))
    }

    /// [`Layer::forward`] into bfloat16, for a layer made with [`Output::ReluBf16`].
    pub fn forward_bf16(
        &self,
        x: &Input,
        w: Weight,
        b: &[f32],
        y: &mut [u16],
    ) -> Result<(), String> {
        self.forward_to(x, w, b, (y.as_mut_ptr().cast(), size_of_val(y)))
    }

    /// The forward into `y`, of that many bytes: the output's whole size, in its type.
    fn forward_to(
        &self,
        x: &Input,
        w: Weight,
        b: &[f32],
        y: (*mut c_void, usize),
    ) -> Result<(), String> {
        assert_eq!(y.1, size_of(&self.dst), "an output buffer of the layer's output size and type");
        let mut wide = Vec::new();
        let x = x.read(self.compute, &mut wide);
        self.with_weights(w, Reader::Forward, |wf| {
            exec(
                &self.fwd,
                &[
                    (ffi::ARG_SRC, &self.src, x),
                    (ffi::ARG_WEIGHTS, &self.fwd_w, wf),
                    (ffi::ARG_BIAS, &self.bias, b.as_ptr() as *mut c_void),
                    (ffi::ARG_DST, &self.dst, y.0),
                ],
            )
        })
    }

    /// The input gradient `dx` (of the layer's input size, in the type it was made to write:
    /// [`InputGradient`]) of the output gradient `dy`.
    pub fn backward_data(&self, dy: &Input, w: Weight, mut dx: GradientOut) -> Result<(), String> {
        let dx = dx.raw();
        assert_eq!(dx.1, size_of(&self.diff_src), "an input gradient of the layer's size and type");
        let mut wide = Vec::new();
        let dy = dy.read(self.compute, &mut wide);
        self.with_weights(w, Reader::BackwardData, |wb| {
            exec(
                &self.bwd_data,
                &[
                    (ffi::ARG_DIFF_DST, &self.diff_dst, dy),
                    (ffi::ARG_WEIGHTS, &self.bwd_data_w, wb),
                    (ffi::ARG_DIFF_SRC, &self.diff_src, dx.0),
                ],
            )
        })
    }

    /// Weight (the parameters' layout) and bias gradients from input `x` and output gradient
    /// `dy`.
    pub fn backward_weights(&self, x: &Input, dy: &Input) -> Result<(Vec<f32>, Vec<f32>), String> {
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
                let mut out = self.diff_w_out.lock().unwrap_or_else(|e| e.into_inner());
                let dw = out.get_or_insert_with(|| Buf::new(size_of(&self.diff_w)));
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::onednn::Onednn;
    use crate::model::onednn::primitives::input;

    /// The inner product's weight gradient comes out of oneDNN in the parameters' layout
    /// (`[in, out]`, no reorder after it), and is `x^T dy` there.
    #[test]
    fn the_inner_products_weight_gradient_is_written_in_the_parameters_layout() {
        let Ok(dnnl) = Onednn::get() else {
            return; // no oneDNN here
        };
        let (n, ic, oc) = (8, 96, 64);
        let x: Vec<f32> = (0..n * ic).map(|i| ((i * 37) % 19) as f32 / 8.0 - 1.0).collect();
        let dy: Vec<f32> = (0..n * oc).map(|i| ((i * 11) % 23) as f32 / 16.0 - 0.7).collect();
        for compute in [Compute::F32, Compute::Bf16Emulated, Compute::Bf16] {
            if compute == Compute::Bf16 && !dnnl.has_bf16() {
                continue; // no bfloat16 kernels on this CPU
            }
            let kept = Arc::new(KeptWeights::default());
            let kinds = (compute, Output::Linear, InputGradient::F32);
            let fc = Layer::inner_product(n, (ic, oc), kinds, &kept).unwrap();
            assert!(fc.from_diff_w.is_none(), "{}: a reorder after the gradient", compute.name());
            let p = compute.precision();
            let (dw, db) = fc.backward_weights(&input(&x, p), &input(&dy, p)).unwrap();
            // The products of the values the kernels read (bfloat16's where they read it).
            let read = |v: &[f32]| -> Vec<f32> {
                let mut v = v.to_vec();
                if compute != Compute::F32 {
                    round_to_bf16(&mut v);
                }
                v
            };
            let (xr, dyr) = (read(&x), read(&dy));
            for (i, j) in [(0, 0), (5, 63), (95, 1), (40, 33)] {
                let want: f32 = (0..n).map(|s| xr[s * ic + i] * dyr[s * oc + j]).sum();
                let got = dw[i * oc + j];
                assert!(
                    (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
                    "dw[{i}][{j}] {got} {want}"
                );
            }
            let db0: f32 = (0..n).map(|s| dyr[s * oc]).sum();
            assert!((db[0] - db0).abs() <= 1e-5 * (1.0 + db0.abs()), "db[0] {} {db0}", db[0]);
        }
    }
}
