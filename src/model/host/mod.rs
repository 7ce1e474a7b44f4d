//! The Q-network's forward and backward written out on host memory: the CPU learner.
//!
//! On a CPU, Burn's autodiff graph, per-op allocations and gemm's own threading cost more than
//! the arithmetic (docs/performance.md). Here each core takes a contiguous share of the batch
//! and runs the whole network on it (forward, loss gradient, backward) with single-threaded
//! GEMMs on its own buffers; the shares' weight gradients are summed at the end. The layers are
//! the ones of [`super::im2col`]: conv1 by host patches in 8-pixel runs whose rows are ordered
//! so that its output is conv2's space-to-depth input, conv2 and conv3 by row gathers. Every
//! convolution's patches are built a few samples at a time into a per-thread buffer that stays
//! in cache, and built again for the backward rather than kept ([`Patches`]). Parameters stay
//! in the Burn modules' layout and names ([`NamedParams`]), so checkpoints, transfer and the optimizer are shared with the Burn path; both paths are tested
//! equal (tests/model.rs, tests/agent.rs).

use std::borrow::Cow;
use std::cell::RefCell;

use rayon::prelude::*;

use super::QNetworkConfig;
use super::params::{HostTensor, NamedParams};
use crate::env::{FRAME_PIXELS, STACK};
use crate::simd::multiversion;

mod kernels;

pub(crate) use kernels::{add_bias, col_sums, dueling_combine, dueling_split, gemm, patches};
use kernels::{gather, gemm_into, gemm_t, sum_parts, transpose};

const O1: usize = 20;
const B1: usize = 10; // conv1's output in 2x2 blocks: 10 x 10
const O2: usize = 9;
const O3: usize = 7;
const P1: usize = STACK * 64; // conv1 patch width
/// Samples whose conv1 patches are built at a time: 2 x 400 x 256 floats = 800 KB, in L2.
const PATCH_CHUNK: usize = 2;

/// Samples whose conv2/conv3 patches are gathered at a time: 4 x 81 x 512 floats = 664 KB, in L2.
const GATHER_CHUNK: usize = 4;

/// Runs `f` on this thread's scratch buffer of `len` floats (allocated once per worker thread
/// rather than on every forward and backward; never held across calls).
fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    thread_local! {
        static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    }
    SCRATCH.with_borrow_mut(|buf| {
        if buf.len() < len {
            buf.resize(len, 0.0);
        }
        f(&mut buf[..len])
    })
}

/// Patch rows of `rows` per sample and `width` floats, built by `build(first, count, dst)`
/// for `chunk` samples at a time into [`with_scratch`]'s buffer: a whole share's patches would
/// go out to memory and back, a chunk's stay in L2. The backward builds them again.
struct Patches<F> {
    chunk: usize,
    rows: usize,
    width: usize,
    build: F,
}

impl<F: Fn(usize, usize, &mut [f32])> Patches<F> {
    /// The convolution `y = patches w` (`w` is `[width, cout]`, `y` `[n * rows, cout]`).
    fn conv(&self, n: usize, w: &[f32], y: &mut [f32]) {
        let cout = w.len() / self.width;
        self.each_chunk(n, |j, m, cols| {
            gemm(
                m * self.rows,
                cout,
                self.width,
                &mut y[j * self.rows * cout..],
                cols,
                false,
                w,
                false,
            )
        });
    }

    /// The weight gradient `patches^T dy` as `[width, cout]`, accumulated column-major.
    fn weight_grad(&self, n: usize, dy: &[f32]) -> Vec<f32> {
        let cout = dy.len() / (n * self.rows);
        let mut t = vec![0.0; self.width * cout];
        self.each_chunk(n, |j, m, cols| {
            gemm_into(
                self.width,
                cout,
                m * self.rows,
                &mut t,
                true,
                j > 0,
                cols,
                true,
                &dy[j * self.rows * cout..],
                false,
            )
        });
        transpose(&t, self.width, cout)
    }

    fn each_chunk(&self, n: usize, mut f: impl FnMut(usize, usize, &[f32])) {
        with_scratch(self.chunk * self.rows * self.width, |cols| {
            for j in (0..n).step_by(self.chunk) {
                let m = self.chunk.min(n - j);
                let cols = &mut cols[..m * self.rows * self.width];
                (self.build)(j, m, cols);
                f(j, m, cols);
            }
        });
    }
}

/// conv1's patches of a share's observations, [`PATCH_CHUNK`] samples at a time.
fn conv1_patches<'a>(obs: &'a Obs, from: usize) -> Patches<impl Fn(usize, usize, &mut [f32]) + 'a> {
    Patches {
        chunk: PATCH_CHUNK,
        rows: O1 * O1,
        width: P1,
        build: move |j, m, dst: &mut [f32]| obs.patches(from + j, m, dst),
    }
}

/// The `k x k` patches of a `side x side` map of `ch` channels (`x`, `[n * side^2, ch]`) for
/// an `out x out` output, [`GATHER_CHUNK`] samples at a time.
fn gathered(
    x: &[f32],
    side: usize,
    k: usize,
    out: usize,
    ch: usize,
) -> Patches<impl Fn(usize, usize, &mut [f32]) + '_> {
    Patches {
        chunk: GATHER_CHUNK,
        rows: out * out,
        width: k * k * ch,
        build: move |j, m, dst: &mut [f32]| {
            gather(&x[j * side * side * ch..], m, side, k, out, ch, dst)
        },
    }
}

/// Which parameters get gradients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Frozen {
    /// Leading convolutions without gradient (0..=3).
    pub conv_layers: usize,
    pub head: bool,
}

/// The network's weights arranged for GEMMs, borrowed from [`NamedParams`] where the layout
/// already fits (the head) and copied where it does not (the convolutions, ~80K floats).
pub struct Net<'a> {
    c: [usize; 3],
    hidden: usize,
    actions: usize,
    frame_difference: bool,
    conv: Cow<'a, ConvWeights>,
    b: [&'a [f32]; 3],
    fc_w: &'a [f32], // [3136, hidden], rows (c, y, x) as PyTorch flattens
    fc_b: &'a [f32],
    out_w: &'a [f32], // [hidden, A]
    out_b: &'a [f32],
    value: Option<(&'a [f32], &'a [f32])>,
}

fn get<'a>(p: &'a NamedParams, path: &str) -> &'a [f32] {
    &p.get(path).unwrap_or_else(|| panic!("network parameters lack `{path}`")).data
}

/// Index of conv1's `[o, c, ky, kx]` weight in the GEMM layout `(sy, c, dy4, kx) x o`.
fn w1_index(o: usize, c: usize, ky: usize, kx: usize, c1: usize) -> usize {
    ((ky / 4) * 128 + c * 32 + (ky % 4) * 8 + kx) * c1 + o
}
/// Index of conv2's `[o, c, ky, kx]` weight in `(ty, tx, dy, dx, c) x o`.
fn w2_index(o: usize, c: usize, ky: usize, kx: usize, c1: usize, c2: usize) -> usize {
    ((((ky / 2) * 2 + kx / 2) * 4 + (ky % 2) * 2 + kx % 2) * c1 + c) * c2 + o
}
/// Index of conv3's `[o, c, ky, kx]` weight in `(ky, kx, c) x o`.
fn w3_index(o: usize, c: usize, ky: usize, kx: usize, c2: usize, c3: usize) -> usize {
    ((ky * 3 + kx) * c2 + c) * c3 + o
}

/// Visits every `[o, c, k, k]` weight index: `f(torch index, o, c, ky, kx)`.
fn each_conv_weight(
    o: usize,
    c: usize,
    k: usize,
    mut f: impl FnMut(usize, usize, usize, usize, usize),
) {
    let mut i = 0;
    for oo in 0..o {
        for cc in 0..c {
            for ky in 0..k {
                for kx in 0..k {
                    f(i, oo, cc, ky, kx);
                    i += 1;
                }
            }
        }
    }
}

multiversion! {
    fn add_bias_relu(x: &mut [f32], bias: &[f32]) {
        for row in x.chunks_exact_mut(bias.len()) {
            for (v, &b) in row.iter_mut().zip(bias) {
                *v = (*v + b).max(0.0);
            }
        }
    }
}

multiversion! {
    /// `dz = dh * (h > 0)` in place, and the bias gradient `sum over rows`.
    fn relu_back(dh: &mut [f32], h: &[f32], db: &mut [f32]) {
        let n = db.len();
        for (drow, hrow) in dh.chunks_exact_mut(n).zip(h.chunks_exact(n)) {
            for ((d, &hv), g) in drow.iter_mut().zip(hrow).zip(db.iter_mut()) {
                if hv <= 0.0 {
                    *d = 0.0;
                }
                *g += *d;
            }
        }
    }
}

multiversion! {
    fn patches_u8(obs: &[u8], n: usize, out: &mut [f32]) {
        patches(obs, n, &|p: u8| p as f32 * (1.0 / 255.0), out)
    }
}

multiversion! {
    /// The adjoint of [`gather`]: adds patch gradients back onto the map.
    fn scatter_add(dcols: &[f32], n: usize, side: usize, k: usize, out: usize, ch: usize, dx: &mut [f32]) {
        let w = k * k * ch;
        for b in 0..n {
            for oy in 0..out {
                for ox in 0..out {
                    let s = &dcols[((b * out + oy) * out + ox) * w..][..w];
                    for ky in 0..k {
                        for kx in 0..k {
                            let d = (b * side + oy + ky) * side + ox + kx;
                            for (v, &g) in dx[d * ch..(d + 1) * ch].iter_mut().zip(&s[(ky * k + kx) * ch..][..ch]) {
                                *v += g;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The network's sizes, per sample.
#[derive(Clone, Copy)]
struct Dims {
    c: [usize; 3],
    hidden: usize,
    actions: usize,
}

macro_rules! workspace {
    ($($name:ident: $per:expr;)*) => {
        /// Activation and gradient buffers for a batch, kept between updates: fresh buffers of
        /// this size would be zeroed and page-faulted in on every update.
        #[derive(Default)]
        pub struct Workspace {
            $($name: Vec<f32>,)*
        }

        /// One thread's rows of every buffer.
        struct Share<'w> {
            from: usize,
            n: usize,
            $($name: &'w mut [f32],)*
        }

        impl Workspace {
            /// Disjoint per-share views of buffers sized for `ranges`' batch.
            fn shares(&mut self, d: Dims, ranges: &[(usize, usize)]) -> Vec<Share<'_>> {
                let batch = ranges.last().map_or(0, |r| r.1);
                $(
                    let per: usize = $per(d);
                    if self.$name.len() < batch * per {
                        self.$name.resize(batch * per, 0.0);
                    }
                    let mut rest: &mut [f32] = &mut self.$name[..batch * per];
                    let mut $name = Vec::with_capacity(ranges.len());
                    for &(lo, hi) in ranges {
                        let (part, tail) = std::mem::take(&mut rest).split_at_mut((hi - lo) * per);
                        $name.push(part);
                        rest = tail;
                    }
                    let mut $name = $name.into_iter();
                )*
                ranges.iter().map(|&(lo, hi)| Share { from: lo, n: hi - lo, $($name: $name.next().expect("one view per share"),)* }).collect()
            }
        }
    };
}

workspace! {
    h1: |d: Dims| O1 * O1 * d.c[0];
    h2: |d: Dims| O2 * O2 * d.c[1];
    h3: |d: Dims| O3 * O3 * d.c[2];
    x4: |d: Dims| O3 * O3 * d.c[2];
    h4: |d: Dims| d.hidden;
    q: |d: Dims| d.actions;
    da: |d: Dims| d.actions;
    dv: |_: Dims| 1;
    dh4: |d: Dims| d.hidden;
    dx4: |d: Dims| O3 * O3 * d.c[2];
    dh3: |d: Dims| O3 * O3 * d.c[2];
    dh2: |d: Dims| O2 * O2 * d.c[1];
    dh1: |d: Dims| O1 * O1 * d.c[0];
}

/// One share's gradients of the convolutions (GEMM layout) and of the head's biases.
#[derive(Default)]
struct ShareGrads {
    w: [Vec<f32>; 3],
    b: [Vec<f32>; 3],
    fc_b: Vec<f32>,
}

/// Splits `batch` samples into one contiguous share per worker thread.
fn shares(batch: usize) -> Vec<(usize, usize)> {
    let k = rayon::current_num_threads().clamp(1, batch.max(1));
    (0..k).map(|i| (i * batch / k, (i + 1) * batch / k)).filter(|(a, b)| b > a).collect()
}

/// Observations as the network reads them: raw u8, or f32 frame differences.
enum Obs<'a> {
    U8(&'a [u8]),
    F32(Vec<f32>),
}

impl Obs<'_> {
    fn new(obs: &[u8], frame_difference: bool) -> Obs<'_> {
        if !frame_difference {
            return Obs::U8(obs);
        }
        let mut f: Vec<f32> = obs.iter().map(|&p| p as f32 * (1.0 / 255.0)).collect();
        super::difference_in_place(&mut f);
        Obs::F32(f)
    }
    fn patches(&self, from: usize, n: usize, out: &mut [f32]) {
        let o = from * STACK * FRAME_PIXELS;
        match self {
            Obs::U8(x) => patches_u8(&x[o..], n, out),
            Obs::F32(x) => patches(&x[o..], n, &|p: f32| p, out),
        }
    }
}

/// Whether the host learner runs `net`: the Nature encoder is the one written out here; on the
/// CPU IMPALA's trains on oneDNN, every other network on Burn's autodiff learner.
pub fn supports(net: &QNetworkConfig) -> bool {
    net.encoder_kind() == super::EncoderKind::Nature
}

/// The convolutions' weights in their GEMM layouts: conv1 `[256, c1]` with rows (sy, c, dy4,
/// kx), conv2 `[16 c1, c2]` with rows (ty, tx, dy, dx, c), conv3 `[9 c2, c3]` with rows
/// (ky, kx, c). Arranging them took 0.18 ms here, a tenth of an acting step on 16
/// observations, so an agent keeps them while its weights stay the same.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ConvWeights([Vec<f32>; 3]);

impl ConvWeights {
    /// Arranges the convolution weights of `params` for `config`'s network.
    pub fn arrange(params: &NamedParams, config: &QNetworkConfig) -> Self {
        let [c1, c2, c3] = config.channels;
        let (w1t, w2t, w3t) = (
            get(params, "encoder.conv1.weight"),
            get(params, "encoder.conv2.weight"),
            get(params, "encoder.conv3.weight"),
        );
        let mut w1 = vec![0.0; w1t.len()];
        each_conv_weight(c1, STACK, 8, |i, o, c, ky, kx| w1[w1_index(o, c, ky, kx, c1)] = w1t[i]);
        let mut w2 = vec![0.0; w2t.len()];
        each_conv_weight(c2, c1, 4, |i, o, c, ky, kx| w2[w2_index(o, c, ky, kx, c1, c2)] = w2t[i]);
        let mut w3 = vec![0.0; w3t.len()];
        each_conv_weight(c3, c2, 3, |i, o, c, ky, kx| w3[w3_index(o, c, ky, kx, c2, c3)] = w3t[i]);
        Self([w1, w2, w3])
    }
}

impl<'a> Net<'a> {
    /// Arranges `params` (paths and shapes of [`super::QNetwork`]) for `config`'s network.
    pub fn new(params: &'a NamedParams, config: &QNetworkConfig) -> Self {
        Self::build(params, config, Cow::Owned(ConvWeights::arrange(params, config)))
    }

    /// [`Net::new`] with the convolution weights already arranged from the same `params`.
    pub fn with_conv(
        params: &'a NamedParams,
        config: &QNetworkConfig,
        conv: &'a ConvWeights,
    ) -> Self {
        Self::build(params, config, Cow::Borrowed(conv))
    }

    fn build(params: &'a NamedParams, config: &QNetworkConfig, conv: Cow<'a, ConvWeights>) -> Self {
        Self {
            c: config.channels,
            hidden: config.hidden,
            actions: config.num_actions,
            frame_difference: config.frame_difference,
            conv,
            b: [
                get(params, "encoder.conv1.bias"),
                get(params, "encoder.conv2.bias"),
                get(params, "encoder.conv3.bias"),
            ],
            fc_w: get(params, "head.fc.weight"),
            fc_b: get(params, "head.fc.bias"),
            out_w: get(params, "head.out.weight"),
            out_b: get(params, "head.out.bias"),
            value: config
                .dueling
                .then(|| (get(params, "head.value.weight"), get(params, "head.value.bias"))),
        }
    }

    fn dims(&self) -> Dims {
        Dims { c: self.c, hidden: self.hidden, actions: self.actions }
    }

    fn features(&self) -> usize {
        self.c[2] * O3 * O3
    }

    fn forward_share(&self, obs: &Obs, s: &mut Share) {
        let [c1, c2, c3] = self.c;
        let (h, a, n) = (self.hidden, self.actions, s.n);
        // conv1 by chunks of samples whose patches stay in cache (they are rebuilt for the
        // weight gradient rather than kept: a whole share's would be tens of MB).
        conv1_patches(obs, s.from).conv(n, &self.conv.0[0], s.h1);
        add_bias_relu(s.h1, self.b[0]);

        gathered(s.h1, B1, 2, O2, 4 * c1).conv(n, &self.conv.0[1], s.h2);
        add_bias_relu(s.h2, self.b[1]);

        gathered(s.h2, O2, 3, O3, c2).conv(n, &self.conv.0[2], s.h3);
        add_bias_relu(s.h3, self.b[2]);

        // PyTorch's flatten order (c, y, x): the head's weights are shared with the Burn path.
        let f = self.features();
        for b in 0..n {
            for p in 0..O3 * O3 {
                for c in 0..c3 {
                    s.x4[b * f + c * O3 * O3 + p] = s.h3[(b * O3 * O3 + p) * c3 + c];
                }
            }
        }
        gemm(n, h, f, s.h4, s.x4, false, self.fc_w, false);
        add_bias_relu(s.h4, self.fc_b);
        gemm(n, a, h, s.q, s.h4, false, self.out_w, false);
        add_bias(s.q, self.out_b);
        if let Some((vw, vb)) = self.value {
            dueling_combine(s.q, s.h4, vw, vb, a);
        }
    }

    /// Backward through one share, from its `da` (and `dv`) to the convolutions' gradients;
    /// leaves `dh4` (the head's hidden-layer gradient) for the batch-wide head gradients.
    fn backward_share(&self, obs: &Obs, s: &mut Share, frozen: Frozen) -> ShareGrads {
        let [c1, c2, c3] = self.c;
        let (h, a, f, n) = (self.hidden, self.actions, self.features(), s.n);
        let mut g = ShareGrads { fc_b: vec![0.0; h], ..Default::default() };
        gemm(n, h, a, s.dh4, s.da, false, self.out_w, true);
        if let Some((vw, _)) = self.value {
            for (drow, &v) in s.dh4.chunks_exact_mut(h).zip(s.dv.iter()) {
                drow.iter_mut().zip(vw).for_each(|(d, &w)| *d += v * w);
            }
        }
        relu_back(s.dh4, s.h4, &mut g.fc_b);
        if frozen.conv_layers >= 3 {
            return g;
        }
        gemm_t(n, f, h, s.dx4, s.dh4, false, self.fc_w, true); // dx4 as [f, n]
        for b in 0..n {
            for p in 0..O3 * O3 {
                for c in 0..c3 {
                    s.dh3[(b * O3 * O3 + p) * c3 + c] = s.dx4[(c * O3 * O3 + p) * n + b];
                }
            }
        }
        g.b[2] = vec![0.0; c3];
        relu_back(s.dh3, s.h3, &mut g.b[2]);
        g.w[2] = gathered(s.h2, O2, 3, O3, c2).weight_grad(n, s.dh3);
        if frozen.conv_layers >= 2 {
            return g;
        }
        g.b[1] = input_grad(s.dh3, &self.conv.0[2], n, O2, 3, O3, c2, s.dh2, s.h2);
        g.w[1] = gathered(s.h1, B1, 2, O2, 4 * c1).weight_grad(n, s.dh2);
        if frozen.conv_layers >= 1 {
            return g;
        }
        // conv1's output gradient as the 4 c1-wide rows of its 2x2 blocks; bias sums per c1.
        let db = input_grad(s.dh2, &self.conv.0[1], n, B1, 2, O2, 4 * c1, s.dh1, s.h1);
        g.b[0] = db.chunks_exact(c1).fold(vec![0.0; c1], |mut acc, part| {
            acc.iter_mut().zip(part).for_each(|(a, &x)| *a += x);
            acc
        });
        g.w[0] = conv1_patches(obs, s.from).weight_grad(n, s.dh1);
        g
    }

    /// Q-values `[B, A]` of `batch` stacked u8 observations `[B, 4, 84, 84]`.
    pub fn forward(&self, ws: &mut Workspace, obs: &[u8], batch: usize) -> Vec<f32> {
        let obs = Obs::new(obs, self.frame_difference);
        let ranges = shares(batch);
        ws.shares(self.dims(), &ranges).par_iter_mut().for_each(|s| self.forward_share(&obs, s));
        ws.q[..batch * self.actions].to_vec()
    }

    /// Forward and backward over a batch. `loss_grad(i, q_i, dq_i)` writes sample `i`'s loss
    /// gradient with respect to its Q-values (the mean over the batch included). Returns the
    /// Q-values `[B, A]` and the gradient of every parameter that is not frozen, by path, in
    /// the parameters' own layout.
    pub fn forward_backward(
        &self,
        ws: &mut Workspace,
        obs: &[u8],
        batch: usize,
        frozen: Frozen,
        loss_grad: impl Fn(usize, &[f32], &mut [f32]) + Sync,
    ) -> (Vec<f32>, NamedParams) {
        let (a, dueling) = (self.actions, self.value.is_some());
        let obs = Obs::new(obs, self.frame_difference);
        let ranges = shares(batch);
        let parts: Vec<ShareGrads> = ws
            .shares(self.dims(), &ranges)
            .into_par_iter()
            .map(|mut s| {
                self.forward_share(&obs, &mut s);
                s.da.fill(0.0);
                for (j, (q, d)) in s.q.chunks_exact(a).zip(s.da.chunks_exact_mut(a)).enumerate() {
                    loss_grad(s.from + j, q, d);
                }
                dueling_split(s.da, s.dv, a, dueling);
                self.backward_share(&obs, &mut s, frozen)
            })
            .collect();

        let mut grads = NamedParams::new();
        let mut put = |path: &str, shape: Vec<usize>, data: Vec<f32>| {
            grads.insert(path.to_string(), HostTensor { shape, data });
        };
        if !frozen.head {
            self.head_grads(ws, &parts, batch, &mut put);
        }
        self.encoder_grads(&parts, frozen.conv_layers, &mut put);
        (ws.q[..batch * a].to_vec(), grads)
    }

    /// The head's gradients over the whole batch at once, one well-shaped GEMM a weight, from
    /// what the shares' backward left in `ws` and their bias sums, each given to `put`.
    fn head_grads(&self, ws: &Workspace, parts: &[ShareGrads], batch: usize, put: &mut Put) {
        let (a, h, f) = (self.actions, self.hidden, self.features());
        let dueling = self.value.is_some();
        let par = gemm::Parallelism::Rayon(rayon::current_num_threads());
        let mut fc_w = vec![0.0; f * h];
        // SAFETY: as in `gemm`: x4 is [B, f], dh4 [B, h], fc_w [f, h], all row-major.
        unsafe {
            gemm::gemm(
                f,
                h,
                batch,
                fc_w.as_mut_ptr(),
                1,
                h as isize,
                false,
                ws.x4.as_ptr(),
                f as isize,
                1,
                ws.dh4.as_ptr(),
                1,
                h as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                par,
            );
        }
        put("head.fc.weight", vec![f, h], fc_w);
        put("head.fc.bias", vec![h], sum_parts(parts.iter().map(|g| &g.fc_b)));
        let mut out_w = vec![0.0; h * a];
        gemm(h, a, batch, &mut out_w, &ws.h4, true, &ws.da, false);
        put("head.out.weight", vec![h, a], out_w);
        let mut out_b = vec![0.0; a];
        col_sums(&ws.da[..batch * a], &mut out_b);
        put("head.out.bias", vec![a], out_b);
        if dueling {
            let mut vw = vec![0.0; h];
            for (hrow, &v) in ws.h4.chunks_exact(h).zip(&ws.dv[..batch]) {
                vw.iter_mut().zip(hrow).for_each(|(g, &x)| *g += x * v);
            }
            put("head.value.weight", vec![h, 1], vw);
            put("head.value.bias", vec![1], vec![ws.dv[..batch].iter().sum()]);
        }
    }

    /// The unfrozen convolutions' gradients: the shares' sums, from the GEMM layout back to
    /// `[out, in, k, k]`, each given to `put`.
    fn encoder_grads(&self, parts: &[ShareGrads], frozen_layers: usize, put: &mut Put) {
        let [c1, c2, c3] = self.c;
        let convs: [(usize, usize, usize); 3] = [(c1, STACK, 8), (c2, c1, 4), (c3, c2, 3)];
        for (layer, &(o, c, k)) in convs.iter().enumerate().skip(frozen_layers) {
            let gw = sum_parts(parts.iter().map(|g| &g.w[layer]));
            let mut w = vec![0.0; gw.len()];
            each_conv_weight(o, c, k, |i, oo, cc, ky, kx| {
                w[i] = gw[match layer {
                    0 => w1_index(oo, cc, ky, kx, c1),
                    1 => w2_index(oo, cc, ky, kx, c1, c2),
                    _ => w3_index(oo, cc, ky, kx, c2, c3),
                }]
            });
            put(&format!("encoder.conv{}.weight", layer + 1), vec![o, c, k, k], w);
            put(
                &format!("encoder.conv{}.bias", layer + 1),
                vec![o],
                sum_parts(parts.iter().map(|g| &g.b[layer])),
            );
        }
    }
}

/// Where a weight gradient goes: its parameter path, shape and values.
type Put<'p> = dyn FnMut(&str, Vec<usize>, Vec<f32>) + 'p;

/// Backward through a convolution done as gather + GEMM: `dy` (`[n * out^2, cout]`) times its
/// GEMM weight `w` (`[k*k*ch, cout]`) gives patch gradients, a chunk of samples at a time,
/// scattered back onto the input map `dx` (`[n * side^2, ch]`), then masked by that map's ReLU
/// `x`. Returns the sums over rows of `dx`: the bias gradient of the layer that produced `x`.
#[allow(clippy::too_many_arguments)]
fn input_grad(
    dy: &[f32],
    w: &[f32],
    n: usize,
    side: usize,
    k: usize,
    out: usize,
    ch: usize,
    dx: &mut [f32],
    x: &[f32],
) -> Vec<f32> {
    let (width, cout) = (k * k * ch, dy.len() / (n * out * out));
    dx.fill(0.0);
    with_scratch(GATHER_CHUNK * out * out * width, |dcols| {
        for j in (0..n).step_by(GATHER_CHUNK) {
            let m = GATHER_CHUNK.min(n - j);
            gemm(m * out * out, width, cout, dcols, &dy[j * out * out * cout..], false, w, true);
            scatter_add(dcols, m, side, k, out, ch, &mut dx[j * side * side * ch..]);
        }
    });
    let mut db = vec![0.0; ch];
    relu_back(dx, x, &mut db);
    db
}
