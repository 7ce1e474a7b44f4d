//! The Nature CNN on oneDNN: its three convolutions forward, backward-data and
//! backward-weights as oneDNN primitives (float32, or bfloat16 inputs with float32
//! accumulation; on bfloat16's kernels the outputs and input gradients written in bfloat16),
//! activations channels-last (`nhwc`) between them (in bfloat16 the first convolution as the
//! 2x2 one it equals on the frames rearranged space-to-depth, [`Conv1`]; by default,
//! [`Forms`], the second, and the first where not rearranged, as the convolutions they equal
//! on their inputs' columns folded into channels, the same memory, [`super::columns`]); the
//! head's hidden layer as a oneDNN inner product;
//! each of the four with its ReLU as a oneDNN post-op; the small output layer on the host.
//! Weights come in and gradients go out in the parameters' own layout and names
//! ([`NamedParams`]), so the optimizer, checkpoints and transfer are the host learner's;
//! tests/onednn.rs holds both equal. Primitives are built once per batch size (oneDNN
//! compiles a kernel for each).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::columns;
use super::head::{Head, flatten, flatten_as, unflatten_masked_bf16};
use super::library::Onednn;
use super::primitives::{
    Arrange, Compute, Geometry, GradientOut, Input, InputGradient, KeptWeights, Layer, Output,
    Shape, Weight, Weights, bf16, frames_nhwc, frames_nhwc_bf16, input_in, par_bf16_into,
    per_batch, relu_mask, relu_mask_bf16,
};
use super::space_to_depth::{self, KERNEL, STRIDE};
use crate::env::{FRAME_SIDE, STACK};
use crate::model::Precision;
use crate::model::QNetworkConfig;
use crate::model::host::Frozen;
use crate::model::params::{HostTensor, NamedParams};

/// conv2's kernel side and stride.
const CONV2: (usize, usize) = (4, 2);

fn geometries(c: [usize; 3]) -> [Geometry; 3] {
    let g = |cin, cout, k, stride, side_in| Geometry::new(cin, cout, k, stride, 0, side_in);
    let g1 = g(STACK, c[0], KERNEL, STRIDE, FRAME_SIDE);
    let g2 = g(c[0], c[1], CONV2.0, CONV2.1, g1.side_out);
    let g3 = g(c[1], c[2], 3, 1, g2.side_out);
    [g1, g2, g3]
}

/// The three convolutions and the head's hidden layer for one batch size.
struct Layers([Conv; 3], Layer);

/// One convolution: its geometry and weight and bias paths (the parameters'), and its layer,
/// which may compute a rearranged or folded form of it ([`Net::form`]): then how the
/// parameter's weights go in and their gradient comes back (each of the values and the first
/// dimension).
struct Conv {
    g: Geometry,
    paths: (&'static str, &'static str),
    layer: Layer,
    arranged: Option<(Arrange, Arrange)>,
}

impl Conv {
    /// Its weights as its primitives read them.
    fn weight<'a>(&self, p: Weights<'a>) -> Weight<'a> {
        let w = p.weight(self.paths.0);
        match self.arranged {
            Some((arrange, _)) => w.arranged(arrange),
            None => w,
        }
    }
}

// SAFETY: oneDNN primitives and descriptors are immutable once created and may be used from
// any thread; every execution goes through the one stream under its mutex.
unsafe impl Send for Layers {}
unsafe impl Sync for Layers {}

/// The Nature Q-network on oneDNN for one network configuration and precision.
pub struct Net {
    c: [usize; 3],
    head: Head,
    compute: Compute,
    layers: Mutex<HashMap<usize, Arc<Layers>>>,
    /// Spare activation buffers by batch size.
    pool: Mutex<HashMap<usize, Vec<Activations>>>,
    forms: Forms,
    /// The layers' weights in their layouts, for every batch size.
    kept: Arc<KeptWeights>,
}

/// How the Nature network computes conv1 (8x8, stride 4, 4 input channels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Conv1 {
    /// On the frames channels-last, as they are (its primitives fold their columns into
    /// channels, the same memory: [`super::columns`]).
    Direct,
    /// As the 2x2 convolution it equals on 64 input channels, the frames rearranged
    /// space-to-depth ([`super::space_to_depth`]): the same products.
    Rearranged,
}

/// How the Nature network computes its strided convolutions: conv1's form, and whether conv1
/// (where it is direct) and conv2 run on their inputs' columns folded into channels
/// ([`super::columns`], the default) or as themselves. `uga bench` times both on every CPU
/// (`strided_folded_ms`, `conv1_rearranged_ms`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Forms {
    pub conv1: Conv1,
    pub folded: bool,
}

impl Forms {
    /// The forms a network computing in `compute` takes: [`Conv1::for_compute`], folded.
    pub fn for_compute(compute: Compute) -> Self {
        Forms { conv1: Conv1::for_compute(compute), folded: true }
    }
}

impl Conv1 {
    /// The form a network computing in `compute` takes: bfloat16's rearranged, float32's
    /// direct. On the AVX512-BF16 EPYC the rearranged weight gradient ran faster in bfloat16
    /// and the rearranged forward slower in float32: a bfloat16 forward and backward 0.91-1.02x
    /// as long (median 0.965), a float32 one 1.00-1.10x, against the direct form before it was
    /// folded; folded, its float32 passes took 0.93-0.94x as long, its bfloat16 ones as long as
    /// the rearranged (docs/performance.md). `uga bench` times both on every CPU
    /// (`conv1_rearranged_ms`).
    pub fn for_compute(compute: Compute) -> Self {
        match compute {
            Compute::F32 => Conv1::Direct,
            // The emulation follows the kernels' form: the same numbers to check.
            Compute::Bf16 | Compute::Bf16Emulated => Conv1::Rearranged,
        }
    }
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

/// Activations of one forward pass, float32 `nhwc`, kept for the backward; allocated once per
/// batch size and reused ([`Net::take`]), since fresh zeroed buffers every pass cost more than
/// the bfloat16 convolutions.
struct Activations {
    /// The frames (float32 only: bfloat16 makes their copy in `bf` at once).
    x0: Vec<f32>,
    /// Whether the convolutions write their outputs in bfloat16 ([`Net::bf16_outputs`]).
    bf16_outputs: bool,
    /// conv1-3's outputs (none where the convolutions write bfloat16: `bf` and `h3_bf`).
    h: [Vec<f32>; 3],
    /// conv3's output in bfloat16, channels-last, where the convolutions write bfloat16.
    h3_bf: Vec<u16>,
    /// The flattened features (float32 only, as `x0`).
    x4: Vec<f32>,
    h4: Vec<f32>,
    q: Vec<f32>,
    /// bfloat16 copies of the inputs of conv1, conv2, conv3 and fc (bfloat16 only): the
    /// forward and the weight gradients read the same ones.
    bf: [Vec<u16>; 4],
    /// The backward's gradients of conv1-3's outputs (`h`'s sizes), each written whole, and
    /// their bfloat16 copies (bfloat16 only); where the convolutions write bfloat16 their
    /// backward-data writes the bfloat16 ones itself (no float32 `dh`).
    dh: [Vec<f32>; 3],
    dh_bf: [Vec<u16>; 3],
    /// The features' gradient (flatten order) as the head's backward-data writes it: float32,
    /// or bfloat16 where the convolutions write bfloat16 (then `dx4` is empty).
    dx4: Vec<f32>,
    dx4_bf: Vec<u16>,
}

impl Activations {
    fn new(net: &Net, n: usize) -> Self {
        let [g1, g2, g3] = geometries(net.c);
        let side = |g: Geometry| n * g.side_out * g.side_out * g.cout;
        let frames = n * g1.side_in * g1.side_in * g1.cin;
        let f = net.features();
        // In bfloat16 the frames and the features go straight into their bfloat16 copies: no
        // float32 `x0` and `x4`.
        let (x0, x4, bf) = match net.precision() {
            Precision::F32 => (vec![0.0; frames], vec![0.0; n * f], Default::default()),
            Precision::Bf16 => (
                Vec::new(),
                Vec::new(),
                [vec![0; frames], vec![0; side(g1)], vec![0; side(g2)], vec![0; n * f]],
            ),
        };
        let floats = || [vec![0.0; side(g1)], vec![0.0; side(g2)], vec![0.0; side(g3)]];
        let dh_bf = match net.precision() {
            Precision::F32 => Default::default(),
            Precision::Bf16 => [vec![0; side(g1)], vec![0; side(g2)], vec![0; side(g3)]],
        };
        // Convolutions writing bfloat16 write it into `bf` (conv1-2) and `h3_bf` (conv3), and
        // their gradients into `dh_bf` and `dx4_bf`.
        let (h, h3_bf, dh, dx4, dx4_bf) = match net.bf16_outputs() {
            true => {
                (Default::default(), vec![0; side(g3)], Default::default(), vec![], vec![0; n * f])
            }
            false => (floats(), Vec::new(), floats(), vec![0.0; n * f], vec![]),
        };
        Activations {
            x0,
            bf16_outputs: net.bf16_outputs(),
            h,
            h3_bf,
            dh,
            dx4,
            dx4_bf,
            x4,
            h4: vec![0.0; n * net.head.hidden],
            q: vec![0.0; n * net.head.actions],
            bf,
            dh_bf,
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
                    par_bf16_into(src, &mut self.bf[k]);
                }
                Input::Bf16Of(&self.bf[k])
            }
        }
    }

    /// Where conv `l` writes its output when the convolutions write bfloat16: the next
    /// layer's input (conv1-2), or conv3's own buffer (the flatten reads it).
    fn bf16_output(&mut self, l: usize) -> &mut Vec<u16> {
        if l < 2 { &mut self.bf[l + 1] } else { &mut self.h3_bf }
    }

    /// Conv `l`'s output gradient masked by its ReLU (zero where its output is not positive)
    /// as the layer's backward reads it in `precision`: `dy` itself, or its copy made in
    /// `dy_bf`, masked in place first. Where the convolutions write bfloat16 the gradient is
    /// `dy_bf` as oneDNN wrote it (`dy` is empty), masked in place by that output (conv3's came
    /// masked out of [`unflatten_masked_bf16`]).
    fn masked<'a>(
        &mut self,
        l: usize,
        dy: &'a mut [f32],
        precision: Precision,
        dy_bf: &'a mut [u16],
    ) -> Input<'a> {
        if self.bf16_outputs {
            if l < 2 {
                relu_mask_bf16(dy_bf, self.bf16_output(l));
            }
            return Input::Bf16Of(dy_bf);
        }
        relu_mask(dy, &self.h[l]);
        input_in(dy, precision, dy_bf)
    }
}

impl Net {
    /// Builds (and tries) the primitives for `config` computing in `compute`, its strided
    /// convolutions as `forms` says; the error says what oneDNN could not do (e.g. bfloat16 on
    /// a CPU it has no kernel for).
    pub fn new(config: &QNetworkConfig, compute: Compute, forms: Forms) -> Result<Self, String> {
        Onednn::get()?;
        let c = config.channels;
        let [.., g3] = geometries(c);
        let head = Head::new(config, c[2] * g3.side_out * g3.side_out);
        let net = Net {
            c,
            head,
            compute,
            layers: Mutex::new(HashMap::new()),
            pool: Mutex::new(HashMap::new()),
            forms,
            kept: Arc::default(),
        };
        net.layers(1)?;
        Ok(net)
    }

    fn layers(&self, n: usize) -> Result<Arc<Layers>, String> {
        per_batch(&self.layers, n, || {
            let [g1, g2, g3] = geometries(self.c);
            // Where the convolutions write bfloat16, bfloat16 kernels read every gradient too:
            // conv2-3 and fc write their input gradients in it (conv1's is never computed).
            let (out, dx) = match self.bf16_outputs() {
                true => (Output::ReluBf16, InputGradient::Bf16),
                false => (Output::Relu, InputGradient::F32),
            };
            let conv = |l, g| {
                let (shape, arranged) = self.form(l, g);
                let dx = if l == 0 { InputGradient::F32 } else { dx };
                let layer = Layer::conv(shape, n, (self.compute, out, dx), &self.kept)?;
                Ok::<_, String>(Conv { g, paths: CONV_PATHS[l], layer, arranged })
            };
            Ok(Layers(
                [conv(0, g1)?, conv(1, g2)?, conv(2, g3)?],
                Layer::inner_product(
                    n,
                    (self.features(), self.head.hidden),
                    (self.compute, Output::Relu, dx),
                    &self.kept,
                )?,
            ))
        })
    }

    pub fn precision(&self) -> Precision {
        self.compute.precision()
    }

    pub(super) fn compute(&self) -> Compute {
        self.compute
    }

    pub(super) fn kept(&self) -> &KeptWeights {
        &self.kept
    }

    fn features(&self) -> usize {
        self.head.features
    }

    /// Whether the convolutions write their outputs in bfloat16 (the next layer reads only
    /// that): no float32 outputs, no pass making their copies.
    fn bf16_outputs(&self) -> bool {
        self.compute.bf16_outputs()
    }

    fn rearranged(&self) -> bool {
        self.forms.conv1 == Conv1::Rearranged
    }

    /// Convolution `l` of geometry `g` as its primitives compute it, as [`Forms`] say: its
    /// shape and, for a rearranged or folded form, how the weights go in and their gradient
    /// comes back. conv1 rearranged ([`space_to_depth`]) or folded, conv2 folded
    /// ([`columns`]), conv3 as itself.
    fn form(&self, l: usize, g: Geometry) -> (Shape, Option<(Arrange, Arrange)>) {
        match l {
            0 if self.rearranged() => (
                space_to_depth::geometry(g).into(),
                Some((space_to_depth::weights, space_to_depth::weight_gradient)),
            ),
            0 if self.forms.folded => (
                columns::shape(g),
                Some((
                    columns::weights::<KERNEL, STRIDE>,
                    columns::weight_gradient::<KERNEL, STRIDE>,
                )),
            ),
            1 if self.forms.folded => (
                columns::shape(g),
                Some((
                    columns::weights::<{ CONV2.0 }, { CONV2.1 }>,
                    columns::weight_gradient::<{ CONV2.0 }, { CONV2.1 }>,
                )),
            ),
            _ => (g.into(), None),
        }
    }

    fn take(&self, n: usize) -> Activations {
        let mut pool = self.pool.lock().unwrap_or_else(|e| e.into_inner());
        pool.get_mut(&n).and_then(Vec::pop).unwrap_or_else(|| Activations::new(self, n))
    }

    fn give_back(&self, n: usize, acts: Activations) {
        let mut pool = self.pool.lock().unwrap_or_else(|e| e.into_inner());
        pool.entry(n).or_default().push(acts);
    }

    fn forward_acts(&self, p: Weights, obs: &[u8], n: usize) -> Result<Activations, String> {
        let layers = self.layers(n)?;
        let mut acts = self.take(n);
        match self.precision() {
            Precision::F32 if self.rearranged() => space_to_depth::frames(obs, &mut acts.x0),
            Precision::Bf16 if self.rearranged() => {
                space_to_depth::frames_bf16(obs, &mut acts.bf[0])
            }
            Precision::F32 => frames_nhwc(obs, &mut acts.x0),
            Precision::Bf16 => frames_nhwc_bf16(obs, &mut acts.bf[0]),
        }
        for (l, c) in layers.0.iter().enumerate() {
            let (w, bias, conv) = (c.weight(p), p.get(c.paths.1), &c.layer);
            if self.bf16_outputs() {
                // Each writes the next one's bfloat16 input itself.
                let mut y = std::mem::take(acts.bf16_output(l));
                conv.forward_bf16(&Input::Bf16Of(&acts.bf[l]), w, bias, &mut y)?;
                *acts.bf16_output(l) = y;
            } else {
                let mut y = std::mem::take(&mut acts.h[l]);
                // The frames' bfloat16 copy is made above; the layers' below, from their outputs.
                conv.forward(&acts.input(l, self.precision(), l > 0), w, bias, &mut y)?;
                acts.h[l] = y;
            }
        }
        // Flattened into the head's input, or straight into its bfloat16 copy.
        let shape = (self.features(), self.c[2]);
        match self.precision() {
            Precision::F32 => flatten_as(&acts.h[2], &mut acts.x4, shape, false, |v| v),
            Precision::Bf16 if self.bf16_outputs() => {
                flatten_as(&acts.h3_bf, &mut acts.bf[3], shape, false, |v| v)
            }
            Precision::Bf16 => flatten_as(&acts.h[2], &mut acts.bf[3], shape, false, bf16),
        }
        let (mut h4, mut q) = (std::mem::take(&mut acts.h4), std::mem::take(&mut acts.q));
        self.head.forward(
            &layers.1,
            p,
            &acts.input(3, self.precision(), false),
            &mut h4,
            &mut q,
        )?;
        (acts.h4, acts.q) = (h4, q);
        Ok(acts)
    }

    /// Q-values `[B, A]` of `batch` stacked u8 observations `[B, 4, 84, 84]`.
    pub fn forward(&self, p: Weights, obs: &[u8], batch: usize) -> Result<Vec<f32>, String> {
        let acts = self.forward_acts(p, obs, batch)?;
        let q = acts.q.clone();
        self.give_back(batch, acts);
        Ok(q)
    }

    /// Forward and backward as [`crate::model::host::Net::forward_backward`] does: the same
    /// `loss_grad` contract, the gradients of every parameter that is not frozen, by path.
    pub fn forward_backward(
        &self,
        p: Weights,
        obs: &[u8],
        n: usize,
        frozen: Frozen,
        loss_grad: impl Fn(usize, &[f32], &mut [f32]),
    ) -> Result<(Vec<f32>, NamedParams), String> {
        let mut acts = self.forward_acts(p, obs, n)?;
        let layers = self.layers(n)?;
        let mut grads = NamedParams::new();
        let (h4, q) = (std::mem::take(&mut acts.h4), std::mem::take(&mut acts.q));
        let (mut dx4, mut dx4_bf) =
            (std::mem::take(&mut acts.dx4), std::mem::take(&mut acts.dx4_bf));
        let features_grad = frozen.conv_layers < 3;
        let dx4_out = features_grad.then(|| match self.bf16_outputs() {
            true => GradientOut::Bf16(&mut dx4_bf),
            false => GradientOut::F32(&mut dx4),
        });
        self.head.backward(
            &layers.1,
            p,
            (&acts.input(3, self.precision(), false), &h4, &q),
            loss_grad,
            self.precision(),
            (frozen.head, dx4_out),
            &mut grads,
        )?;
        (acts.h4, acts.q) = (h4, q);
        if features_grad {
            let shape = (self.features(), self.c[2]);
            match self.bf16_outputs() {
                true => unflatten_masked_bf16(&dx4_bf, &acts.h3_bf, &mut acts.dh_bf[2], shape),
                false => flatten(&dx4, &mut acts.dh[2], shape.0, shape.1, true),
            }
            // Down from conv3: each layer's output gradient masked by its ReLU, then its
            // weight gradient, then (unless the layer below is frozen) its input gradient.
            for l in (frozen.conv_layers..3).rev() {
                let (mut dy, mut dy_bf) =
                    (std::mem::take(&mut acts.dh[l]), std::mem::take(&mut acts.dh_bf[l]));
                let c = &layers.0[l];
                let (g, conv) = (c.g, &c.layer);
                let dy_in = acts.masked(l, &mut dy, self.precision(), &mut dy_bf);
                let x = acts.input(l, self.precision(), false);
                let (mut w, b) = conv.backward_weights(&x, &dy_in)?;
                if let Some((_, back)) = c.arranged {
                    w = back(&w, g.cout);
                }
                let mut put = |path: &str, shape: Vec<usize>, data: Vec<f32>| {
                    grads.insert(path.to_string(), HostTensor { shape, data });
                };
                put(c.paths.0, vec![g.cout, g.cin, g.k, g.k], w);
                put(c.paths.1, vec![g.cout], b);
                if l > frozen.conv_layers {
                    // Written whole: what an earlier pass left there goes.
                    let dx = match self.bf16_outputs() {
                        true => GradientOut::Bf16(&mut acts.dh_bf[l - 1]),
                        false => GradientOut::F32(&mut acts.dh[l - 1]),
                    };
                    conv.backward_data(&dy_in, c.weight(p), dx)?;
                }
                (acts.dh[l], acts.dh_bf[l]) = (dy, dy_bf);
            }
        }
        (acts.dx4, acts.dx4_bf) = (dx4, dx4_bf);
        let q = acts.q.clone();
        self.give_back(n, acts);
        Ok((q, grads))
    }
}
