//! IMPALA's residual encoder on oneDNN (the network of [`crate::model::ImpalaEncoder`]): its
//! fifteen 3x3 convolutions forward, backward-data and backward-weights as oneDNN primitives
//! (float32, or bfloat16 inputs with float32 accumulation) and its three max-poolings
//! ([`super::pooling`]), activations channels-last in float32 between them; the ReLU after
//! each residual block's first convolution a oneDNN post-op, and its residual sum too (the
//! second convolution adds into the block's input buffer as it writes); the other ReLUs on the
//! host (elementwise: their inputs are also needed without them; the backward adds the skip's
//! gradient in the ReLU's masking pass); the head as the Nature network's ([`super::head`]).
//! In bfloat16 each activation a convolution reads is copied to bfloat16 once, when it is
//! made, and the copy serves the forward and the weight gradient; the ReLU before each
//! residual block's first convolution writes only that copy (its backward masks by it), not a
//! float32 output as well. A stage's residual convolutions share two sets of primitives, the
//! blocks' first convolutions (with the ReLU) and their second (with the sum): each pair has
//! one geometry, and the weights come in at each call. Burn's autodiff computes the same
//! network, and tests/onednn.rs holds the two equal.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::head::{Head, flatten, flatten_as};
use super::library::Onednn;
use super::pooling::{MaxPool, Workspace};
use super::primitives::{
    Compute, Geometry, GradientOut, Input, InputGradient, KeptWeights, Layer, Output, Spare,
    Weights, add_masked, add_masked_bf16, bf16, frames_nhwc, frames_nhwc_bf16, input_in, per_batch,
    relu_bf16_into, relu_into, relu_mask, relu_mask_bf16_into,
};
use crate::env::{FRAME_SIDE, STACK};
use crate::model::Precision;
use crate::model::host::Frozen;
use crate::model::params::{HostTensor, NamedParams};
use crate::model::{EncoderKind, QNetworkConfig};

/// Whether [`Net`] computes `config`'s network: the IMPALA encoder on raw stacked frames.
pub fn supports(config: &QNetworkConfig) -> bool {
    config.encoder_kind() == EncoderKind::Impala && !config.frame_difference
}

/// A stage's two geometries: its first convolution at the stage's input size, and its residual
/// blocks' at the pooled size ([`POOL`]: 84 -> 42 -> 21 -> 11).
fn geometries(c: [usize; 3]) -> [(Geometry, Geometry); 3] {
    let mut side = FRAME_SIDE;
    let mut cin = STACK;
    c.map(|cout| {
        let conv = Geometry::new(cin, cout, 3, 1, 1, side);
        let (k, stride, pad) = POOL;
        side = (side + 2 * pad - k) / stride + 1;
        cin = cout;
        (conv, Geometry::new(cout, cout, 3, 1, 1, side))
    })
}

/// IMPALA's max-pooling after each stage's first convolution: 3x3, stride 2, padding 1.
const POOL: (usize, usize, usize) = (3, 2, 1);

/// A convolution's weight and bias paths: `encoder.stageS.conv` (`block` None) or
/// `encoder.stageS.resB.convK`.
fn paths(stage: usize, block: Option<(usize, usize)>) -> (String, String) {
    let prefix = match block {
        None => format!("encoder.stage{}.conv", stage + 1),
        Some((b, k)) => format!("encoder.stage{}.res{}.conv{}", stage + 1, b + 1, k + 1),
    };
    (format!("{prefix}.weight"), format!("{prefix}.bias"))
}

/// A stage's residual blocks' two convolutions, one set of primitives each for its two
/// blocks.
struct Residual {
    /// `relu(conv1(a))`, the ReLU a post-op.
    conv1: Layer,
    /// `x + conv2(r)`, added into the block's input `x` as oneDNN writes it (a post-op).
    conv2: Layer,
}

/// One batch size's primitives.
struct Layers {
    /// Each stage's first convolution and its residual blocks'.
    convs: [(Layer, Residual); 3],
    /// Each stage's pooling, after its first convolution.
    pools: [MaxPool; 3],
    /// The head's hidden layer.
    fc: Layer,
}

// SAFETY: as for the Nature network's: oneDNN primitives are immutable once created, every
// execution goes through the one stream under its mutex.
unsafe impl Send for Layers {}
unsafe impl Sync for Layers {}

/// One residual block's activations, those of `out = x + conv2(relu(conv1(relu(x))))` its
/// backward reads (`out` is written over `x`: neither is read there).
struct Block {
    /// `relu(x)` (float32 only: in bfloat16 its copy `bf[0]` is made from `x` at once).
    a: Vec<f32>,
    /// `relu(conv1(a))` (its ReLU's mask is that of `conv1(a)`: positive at the same places);
    /// none where the convolutions write bfloat16 (only its copy `bf[1]`).
    r: Vec<f32>,
    /// The bfloat16 copies of `a` and `r` (empty in float32).
    bf: [Vec<u16>; 2],
}

/// One stage's activations.
struct Stage {
    /// The bfloat16 copy of the stage's input (empty in float32).
    input_bf: Vec<u16>,
    /// Where each pooled value came from in the convolution's output.
    pooled_from: Workspace,
    blocks: [Block; 2],
    /// The stage's output, its second block's.
    out: Vec<f32>,
}

/// The head's input, `relu(stage3)` flattened: float32, or in bfloat16 only its bfloat16 copy
/// (the other empty).
type Features = (Vec<f32>, Vec<u16>);

/// A forward pass's activations, kept for the backward.
struct Pass {
    /// The frames, channels-last floats (float32 only: in bfloat16 they are stage 1's
    /// `input_bf`).
    x0: Vec<f32>,
    stages: Vec<Stage>,
    features: Features,
    /// The head's hidden layer after its ReLU.
    h: Vec<f32>,
    q: Vec<f32>,
}

/// The IMPALA Q-network on oneDNN for one network configuration and precision.
pub struct Net {
    c: [usize; 3],
    head: Head,
    compute: Compute,
    layers: Mutex<HashMap<usize, Arc<Layers>>>,
    /// Activation and gradient buffers between passes, and their bfloat16 copies.
    spare: Spare<f32>,
    spare_bf: Spare<u16>,
    /// The layers' weights in their layouts, for every batch size.
    kept: Arc<KeptWeights>,
}

impl Net {
    /// Builds (and tries) the primitives for `config` computing in `compute`.
    pub fn new(config: &QNetworkConfig, compute: Compute) -> Result<Self, String> {
        Onednn::get()?;
        let c = config.channels;
        let [.., (_, g3)] = geometries(c);
        let head = Head::new(config, c[2] * g3.side_out * g3.side_out);
        let layers = Mutex::new(HashMap::new());
        let (spare, spare_bf) = (Spare::default(), Spare::default());
        let net = Net { c, head, compute, layers, spare, spare_bf, kept: Arc::default() };
        net.layers(1)?;
        Ok(net)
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

    /// `x` as the layers read it: itself in float32; in bfloat16 a copy made into `bf`, which
    /// the caller keeps (for the weight gradient) or gives back.
    fn read<'a>(&self, x: &'a [f32], bf: &'a mut Vec<u16>) -> Input<'a> {
        if self.precision() == Precision::Bf16 {
            *bf = self.spare_bf.take(x.len());
        }
        input_in(x, self.precision(), bf)
    }

    /// `x` again as [`Net::read`] gave it, its copy in `bf`.
    fn again<'a>(&self, x: &'a [f32], bf: &'a [u16]) -> Input<'a> {
        match self.precision() {
            Precision::F32 => Input::F32(x),
            Precision::Bf16 => Input::Bf16Of(bf),
        }
    }

    fn layers(&self, n: usize) -> Result<Arc<Layers>, String> {
        per_batch(&self.layers, n, || {
            // Input gradients in float32: the residual stream sums them with the skips'.
            let conv = |g, output| {
                Layer::conv(g, n, (self.compute, output, InputGradient::F32), &self.kept)
            };
            let [s1, s2, s3] = geometries(self.c);
            // A block's first convolution feeds only the second: bfloat16 out where it can.
            let relu = if self.compute.bf16_outputs() { Output::ReluBf16 } else { Output::Relu };
            let stage = |(a, b)| {
                let residual = Residual { conv1: conv(b, relu)?, conv2: conv(b, Output::Sum)? };
                Ok::<_, String>((conv(a, Output::Linear)?, residual))
            };
            let pool = |(a, b): (Geometry, Geometry)| {
                MaxPool::new(n, a.cout, (a.side_out, b.side_in), POOL)
            };
            let (features, hidden) = (self.head.features, self.head.hidden);
            let fc = Layer::inner_product(
                n,
                (features, hidden),
                (self.compute, Output::Relu, InputGradient::F32),
                &self.kept,
            )?;
            let (convs, pools) =
                ([stage(s1)?, stage(s2)?, stage(s3)?], [pool(s1)?, pool(s2)?, pool(s3)?]);
            Ok(Layers { convs, pools, fc })
        })
    }

    /// The three stages' activations and the flattened features `relu(stage3)` of `n` frames
    /// (float32, or in bfloat16 only their bfloat16 copy): `x0` in float32, or `x0_bf` in
    /// bfloat16.
    fn encode(
        &self,
        layers: &Layers,
        p: Weights,
        (x0, x0_bf): (&[f32], Vec<u16>),
        n: usize,
    ) -> Result<(Vec<Stage>, Features), String> {
        let geometry = geometries(self.c);
        let mut stages: Vec<Stage> = Vec::with_capacity(3);
        let mut input_bf = x0_bf;
        for (s, ((conv, block), (g, gb))) in layers.convs.iter().zip(geometry).enumerate() {
            let x = stages.last().map_or(x0, |st| st.out.as_slice());
            let (w, b) = paths(s, None);
            let mut y = self.spare.take(n * g.side_out * g.side_out * g.cout);
            let x_in = if input_bf.is_empty() {
                self.read(x, &mut input_bf)
            } else {
                Input::Bf16Of(&input_bf)
            };
            conv.forward(&x_in, p.weight(&w), p.get(&b), &mut y)?;
            let mut pooled = self.spare.take(n * gb.side_in * gb.side_in * g.cout);
            let mut pooled_from = layers.pools[s].workspace();
            layers.pools[s].forward(&y, &mut pooled, &mut pooled_from)?;
            self.spare.give([y]);
            let (first, x) = self.residual(block, p, pooled, s, 0)?;
            let (second, out) = self.residual(block, p, x, s, 1)?;
            let input_bf = std::mem::take(&mut input_bf);
            stages.push(Stage { input_bf, pooled_from, blocks: [first, second], out });
        }
        // relu(stage 3) flattened in one pass, into the features or their bfloat16 copy.
        let (out, shape) = (&stages[2].out, (self.head.features, self.c[2]));
        let features = match self.precision() {
            Precision::F32 => {
                let mut x = self.spare.take(out.len());
                flatten_as(out, &mut x, shape, false, |v| v.max(0.0));
                (x, Vec::new())
            }
            Precision::Bf16 => {
                let mut x = self.spare_bf.take(out.len());
                flatten_as(out, &mut x, shape, false, |v| bf16(v.max(0.0)));
                (Vec::new(), x)
            }
        };
        Ok((stages, features))
    }

    /// Residual block `k` of stage `s` on `x`: its activations, and its output written over
    /// `x`.
    fn residual(
        &self,
        conv: &Residual,
        p: Weights,
        mut x: Vec<f32>,
        s: usize,
        k: usize,
    ) -> Result<(Block, Vec<f32>), String> {
        let (mut a, mut a_bf) = (Vec::new(), Vec::new());
        match self.precision() {
            Precision::F32 => {
                a = self.spare.take(x.len());
                relu_into(&x, &mut a);
            }
            Precision::Bf16 => {
                a_bf = self.spare_bf.take(x.len());
                relu_bf16_into(&x, &mut a_bf);
            }
        }
        let ((w1, b1), (w2, b2)) = (paths(s, Some((k, 0))), paths(s, Some((k, 1))));
        let (mut r, mut r_bf) = (Vec::new(), Vec::new());
        let (a_in, (w1, b1)) = (self.again(&a, &a_bf), (p.weight(&w1), p.get(&b1)));
        let r_in = if self.compute.bf16_outputs() {
            r_bf = self.spare_bf.take(x.len());
            conv.conv1.forward_bf16(&a_in, w1, b1, &mut r_bf)?;
            Input::Bf16Of(&r_bf)
        } else {
            r = self.spare.take(x.len());
            conv.conv1.forward(&a_in, w1, b1, &mut r)?;
            self.read(&r, &mut r_bf)
        };
        conv.conv2.forward(&r_in, p.weight(&w2), p.get(&b2), &mut x)?;
        Ok((Block { a, r, bf: [a_bf, r_bf] }, x))
    }

    /// The whole forward pass of `n` observations.
    fn pass(&self, layers: &Layers, p: Weights, obs: &[u8], n: usize) -> Result<Pass, String> {
        let len = n * FRAME_SIDE * FRAME_SIDE * STACK;
        // In bfloat16 the frames go straight into stage 1's bfloat16 input: no float32 copy.
        let (mut x0, mut x0_bf) = (Vec::new(), Vec::new());
        match self.precision() {
            Precision::F32 => {
                x0 = self.spare.take(len);
                frames_nhwc(obs, &mut x0);
            }
            Precision::Bf16 => {
                x0_bf = self.spare_bf.take(len);
                frames_nhwc_bf16(obs, &mut x0_bf);
            }
        }
        let (stages, features) = self.encode(layers, p, (&x0, x0_bf), n)?;
        let (mut h, mut q) = (vec![0.0; n * self.head.hidden], vec![0.0; n * self.head.actions]);
        let x = self.again(&features.0, &features.1);
        self.head.forward(&layers.fc, p, &x, &mut h, &mut q)?;
        Ok(Pass { x0, stages, features, h, q })
    }

    /// Keeps a pass's buffers for the next.
    fn give_back(&self, layers: &Layers, pass: Pass) {
        self.spare.give([pass.x0, pass.features.0]);
        self.spare_bf.give([pass.features.1]);
        for (s, st) in pass.stages.into_iter().enumerate() {
            layers.pools[s].give_back(st.pooled_from);
            self.spare_bf.give([st.input_bf]);
            self.spare.give([st.out]);
            for b in st.blocks {
                self.spare.give([b.a, b.r]);
                self.spare_bf.give(b.bf);
            }
        }
    }

    /// Q-values `[B, A]` of `batch` stacked u8 observations `[B, 4, 84, 84]`.
    pub fn forward(&self, p: Weights, obs: &[u8], batch: usize) -> Result<Vec<f32>, String> {
        let layers = self.layers(batch)?;
        let mut pass = self.pass(&layers, p, obs, batch)?;
        let q = std::mem::take(&mut pass.q);
        self.give_back(&layers, pass);
        Ok(q)
    }

    /// Forward and backward as the Nature network's: the same `loss_grad` contract, the
    /// gradients of every parameter that is not frozen (`frozen.conv_layers` counts stages),
    /// by path.
    pub fn forward_backward(
        &self,
        p: Weights,
        obs: &[u8],
        n: usize,
        frozen: Frozen,
        loss_grad: impl Fn(usize, &[f32], &mut [f32]),
    ) -> Result<(Vec<f32>, NamedParams), String> {
        let layers = self.layers(n)?;
        let mut pass = self.pass(&layers, p, obs, n)?;
        let x = self.again(&pass.features.0, &pass.features.1);
        let mut grads = NamedParams::new();
        let features_grad = frozen.conv_layers < 3;
        let mut df = if features_grad { self.spare.take(n * self.head.features) } else { vec![] };
        self.head.backward(
            &layers.fc,
            p,
            (&x, &pass.h, &pass.q),
            loss_grad,
            self.precision(),
            (frozen.head, features_grad.then_some(GradientOut::F32(&mut df))),
            &mut grads,
        )?;
        if features_grad {
            self.encoder_backward(&layers, p, &mut pass, &df, frozen, &mut grads)?;
        }
        self.spare.give([df]);
        let q = std::mem::take(&mut pass.q);
        self.give_back(&layers, pass);
        Ok((q, grads))
    }

    /// The stages' gradients into `grads`, from the features' `df` down to the first stage not
    /// frozen.
    fn encoder_backward(
        &self,
        layers: &Layers,
        p: Weights,
        pass: &mut Pass,
        df: &[f32],
        frozen: Frozen,
        grads: &mut NamedParams,
    ) -> Result<(), String> {
        let (x0, stages) = (pass.x0.as_slice(), &mut pass.stages);
        let n = pass.h.len() / self.head.hidden;
        let mut dy = self.spare.take(df.len());
        flatten(df, &mut dy, self.head.features, self.c[2], true);
        relu_mask(&mut dy, &stages[2].out);
        let geometry = geometries(self.c);
        for s in (frozen.conv_layers..3).rev() {
            let ((conv, block), (g, _)) = (&layers.convs[s], geometry[s]);
            let st = &mut stages[s];
            for k in (0..2).rev() {
                dy = self.residual_backward(block, p, &st.blocks[k], dy, (s, k), grads)?;
            }
            let mut dconv = self.spare.take(n * g.side_out * g.side_out * g.cout);
            layers.pools[s].backward(&dy, &mut st.pooled_from, &mut dconv)?;
            let x = if s == 0 { x0 } else { &stages[s - 1].out };
            let mut dconv_bf = Vec::new();
            let dconv_in = self.read(&dconv, &mut dconv_bf);
            let x_in = self.again(x, &stages[s].input_bf);
            let (dw, db) = conv.backward_weights(&x_in, &dconv_in)?;
            let (w, b) = paths(s, None);
            grads.insert(w.clone(), HostTensor { shape: vec![g.cout, g.cin, 3, 3], data: dw });
            grads.insert(b, HostTensor { shape: vec![g.cout], data: db });
            // The stage's input gradient becomes the next stage's output gradient.
            if s > frozen.conv_layers {
                let mut dx = self.spare.take(x.len());
                conv.backward_data(&dconv_in, p.weight(&w), GradientOut::F32(&mut dx))?;
                self.spare.give([std::mem::replace(&mut dy, dx)]);
            }
            self.spare.give([dconv]);
            self.spare_bf.give([dconv_bf]);
        }
        self.spare.give([dy]);
        Ok(())
    }

    /// The backward of residual block `k` of stage `s` from its output's gradient `dout`: its
    /// two convolutions' gradients into `grads`, and its input's gradient.
    fn residual_backward(
        &self,
        conv: &Residual,
        p: Weights,
        block: &Block,
        dout: Vec<f32>,
        (s, k): (usize, usize),
        grads: &mut NamedParams,
    ) -> Result<Vec<f32>, String> {
        let c = self.c[s];
        let mut put = |(w, b): (String, String), (dw, db): (Vec<f32>, Vec<f32>)| {
            grads.insert(w, HostTensor { shape: vec![c, c, 3, 3], data: dw });
            grads.insert(b, HostTensor { shape: vec![c], data: db });
        };
        let ((w1, b1), (w2, b2)) = (paths(s, Some((k, 0))), paths(s, Some((k, 1))));
        let (a_in, r_in) = (self.again(&block.a, &block.bf[0]), self.again(&block.r, &block.bf[1]));
        let (mut dout_bf, mut dr_bf) = (Vec::new(), Vec::new());
        let dout_in = self.read(&dout, &mut dout_bf);
        put((w2.clone(), b2), conv.conv2.backward_weights(&r_in, &dout_in)?);
        let mut dr = self.spare.take(dout.len());
        conv.conv2.backward_data(&dout_in, p.weight(&w2), GradientOut::F32(&mut dr))?;
        // Masked by conv1's ReLU: on bfloat16's kernels straight into the copy conv1 reads.
        let dr_in = if self.compute.bf16_outputs() {
            dr_bf = self.spare_bf.take(dr.len());
            relu_mask_bf16_into(&dr, &block.bf[1], &mut dr_bf);
            Input::Bf16Of(&dr_bf)
        } else {
            relu_mask(&mut dr, &block.r);
            self.read(&dr, &mut dr_bf)
        };
        put((w1.clone(), b1), conv.conv1.backward_weights(&a_in, &dr_in)?);
        let mut da = self.spare.take(dout.len());
        conv.conv1.backward_data(&dr_in, p.weight(&w1), GradientOut::F32(&mut da))?;
        // dx = dout (the skip) + da through a = relu(x): x > 0 exactly where a > 0.
        let mut dx = dout;
        match self.precision() {
            Precision::F32 => add_masked(&mut dx, &da, &block.a),
            Precision::Bf16 => add_masked_bf16(&mut dx, &da, &block.bf[0]),
        }
        self.spare.give([dr, da]);
        self.spare_bf.give([dout_bf, dr_bf]);
        Ok(dx)
    }
}
