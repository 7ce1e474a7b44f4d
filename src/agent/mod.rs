//! The DQN agent: a Q-network with its target, the optimizer, and epsilon-greedy acting over
//! per-game legal actions. [`replay`] holds its memory, [`learner`] its update.

pub mod config;
pub mod ewc;
pub mod learner;
pub mod optim;
pub mod replay;

use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

pub use config::{
    DqnConfig, EpsilonDecay, LearnerChoice, Optimizer, Precision, Preset, TargetUpdate,
};
pub use learner::UpdateStats;
pub use replay::{Batch, Replay};

use crate::env::{GameSpec, NUM_CANONICAL};
use crate::model::params::{self, NamedParams};
use crate::model::{QNetwork, QNetworkConfig, greedy, host, is_cpu_flex, onednn};
use crate::{Error, Result};

/// How a head's outputs map onto one game's actions.
#[derive(Debug, Clone, PartialEq)]
pub struct GameHead {
    pub game: String,
    /// Legal head outputs.
    pub mask: Vec<bool>,
    /// Env action (index in the game's minimal set) of each head output.
    pub to_env: Vec<Option<u32>>,
}

impl GameHead {
    /// An 18-wide head acts through ALE's canonical ids; a head as wide as the game's
    /// minimal set acts on it directly.
    pub fn new(spec: &GameSpec, num_actions: usize) -> Result<Self> {
        let n = spec.actions.len();
        if num_actions == NUM_CANONICAL {
            let to_env: Vec<Option<u32>> = (0..NUM_CANONICAL as u8)
                .map(|c| spec.actions.index_of(c).map(|i| i as u32))
                .collect();
            Ok(Self {
                game: spec.name.clone(),
                mask: to_env.iter().map(|a| a.is_some()).collect(),
                to_env,
            })
        } else if num_actions == n {
            Ok(Self {
                game: spec.name.clone(),
                mask: vec![true; n],
                to_env: (0..n as u32).map(Some).collect(),
            })
        } else {
            Err(Error::Invalid(format!(
                "a head of {num_actions} actions cannot act in {}, which has {n} actions; use the 18-action canonical head or a fresh head",
                spec.name
            )))
        }
    }
    pub fn num_actions(&self) -> usize {
        self.mask.len()
    }
    fn random_action(&self, rng: &mut impl Rng) -> usize {
        let legal: Vec<usize> = (0..self.mask.len()).filter(|&i| self.mask[i]).collect();
        legal[rng.random_range(0..legal.len())]
    }
}

/// Running totals that a resumed run continues from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    pub agent_steps: u64,
    pub updates: u64,
    pub episodes: u64,
    pub frames: u64,
}

/// Where training runs.
pub fn device(name: &str) -> Result<Device> {
    match name {
        "flex" | "cpu" => Ok(Device::flex()),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(0)),
        #[cfg(feature = "wgpu")]
        "wgpu" => wgpu_device(),
        other => Err(Error::Invalid(format!(
            "device `{other}` is not available in this build; use `flex`{}",
            if cfg!(any(feature = "cuda", feature = "wgpu")) {
                " or a GPU backend enabled at build time"
            } else {
                " (build with --features cuda or wgpu for GPUs)"
            }
        ))),
    }
}

/// The wgpu device, its runtime started once a process. Started lazily, a machine without a
/// graphics adapter (no Vulkan, Metal or DX12 driver) would panic at the first tensor; started
/// here, it gets one line that says what to install.
#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device> {
    static WGPU: std::sync::OnceLock<std::result::Result<Device, String>> =
        std::sync::OnceLock::new();
    let started = WGPU.get_or_init(|| Device::wgpu_options().init().map_err(|e| e.to_string()));
    started.clone().map_err(|cause| {
        Error::Invalid(format!(
            "device `wgpu`: no graphics adapter could be started ({cause}); install the GPU's \
             Vulkan driver (on a machine without a GPU, Mesa's lavapipe: scripts/lavapipe.sh) \
             or use device = \"flex\""
        ))
    })
}

/// glibc returns the learner's large per-update buffers to the kernel and page-faults them in
/// again every update; keeping them (no trimming, a high mmap threshold) made updates about
/// 1.8x faster at batch 128 on flex (docs/performance.md, step 0).
fn tune_allocator() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    ONCE.call_once(|| unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    });
}

/// Which code trains the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LearnerKind {
    /// Burn's autodiff on Burn modules: any backend (the GPU path).
    Autodiff,
    /// The network's forward and backward written out on host memory ([`host`]): the fast
    /// float32 path on CPU, the default on flex.
    Host,
    /// The convolutions on oneDNN's kernels ([`crate::model::onednn`]), weights on the host as
    /// for [`LearnerKind::Host`]: the Nature CNN and IMPALA's encoder.
    Onednn(Precision),
}

impl LearnerKind {
    /// Its name in reports and benchmarks: `host`, `autodiff`, `onednn_f32`, `onednn_bf16`.
    pub fn name(self) -> &'static str {
        match self {
            LearnerKind::Host => "host",
            LearnerKind::Autodiff => "autodiff",
            LearnerKind::Onednn(Precision::F32) => "onednn_f32",
            LearnerKind::Onednn(Precision::Bf16) => "onednn_bf16",
        }
    }

    /// The default for a network on a device: [`LearnerKind::Host`] on flex for the networks
    /// it supports ([`host::supports`]), Burn's autodiff for everything else.
    pub fn for_network(net: &QNetworkConfig, device: &Device) -> Self {
        if is_cpu_flex(device) && host::supports(net) { Self::Host } else { Self::Autodiff }
    }

    /// What `dqn.learner` and `dqn.precision` ask for on `device`. `auto` for the Nature CNN
    /// in float32 is [`LearnerKind::for_network`] (oneDNN's float32 is no faster than the host
    /// learner on the CPUs measured); `auto` in bfloat16 is oneDNN, the only bfloat16 learner,
    /// which is no slower than the host learner's float32; `auto` for IMPALA's encoder on the
    /// CPU is oneDNN, several times Burn's autodiff there (docs/performance.md).
    pub fn from_config(net: &QNetworkConfig, dqn: &DqnConfig, device: &Device) -> Self {
        let cpu = is_cpu_flex(device) && onednn::supports(net);
        let bf16 = dqn.precision == Precision::Bf16;
        match dqn.learner {
            LearnerChoice::Autodiff => Self::Autodiff,
            LearnerChoice::Onednn if cpu => Self::Onednn(dqn.precision),
            LearnerChoice::Auto if cpu && (bf16 || !host::supports(net)) => {
                Self::Onednn(dqn.precision)
            }
            _ => Self::for_network(net, device),
        }
    }

    /// Why `dqn.learner = "auto"` trains on the host learner rather than oneDNN, where it
    /// does ([`LearnerKind::from_config`]'s float32 rule), and on a CPU with bfloat16
    /// instructions what would be faster: the plan prints it.
    pub fn why_auto_keeps_host(
        net: &QNetworkConfig,
        dqn: &DqnConfig,
        device: &Device,
    ) -> Option<String> {
        let host =
            dqn.learner == LearnerChoice::Auto && Self::from_config(net, dqn, device) == Self::Host;
        if !host {
            return None;
        }
        let mut why = "the host learner, as oneDNN's float32 update was no faster on any CPU \
                       measured (docs/performance.md); agent.learner = \"onednn\" asks for oneDNN"
            .to_string();
        if cpu_has_bf16() {
            why.push_str(
                "; this CPU has bfloat16 instructions: agent.precision = \"bf16\" trains on \
                 oneDNN's bfloat16 kernels, 1.3-1.6x the float32 update's speed on an \
                 AVX512-BF16 EPYC, where it learned SpaceInvaders as float32 did",
            );
        }
        Some(why)
    }

    /// What an agent made now with this kind for `net` would train on, told without making
    /// one: oneDNN's fallbacks as the agent takes them (float32 where bfloat16 has no kernels
    /// and is not emulated; the host learner, or Burn's autodiff, where oneDNN cannot load),
    /// each of which the agent names in a notice. Where oneDNN is not installed yet (it is on
    /// first use) this is the kind itself: finding out would install it.
    pub fn as_it_runs(self, net: &QNetworkConfig) -> Self {
        let LearnerKind::Onednn(precision) = self else { return self };
        if !onednn::supports(net) {
            return without_onednn(net);
        }
        if !onednn::installed() {
            return self;
        }
        match onednn::Onednn::get() {
            Err(_) => without_onednn(net),
            Ok(d) if precision == Precision::Bf16 && !bf16_runs(d) => Self::Onednn(Precision::F32),
            Ok(_) => self,
        }
    }
}

/// What trains `net` where oneDNN does not: the host learner where it runs the network, else
/// Burn's autodiff.
fn without_onednn(net: &QNetworkConfig) -> LearnerKind {
    if host::supports(net) { LearnerKind::Host } else { LearnerKind::Autodiff }
}

/// Whether this CPU has bfloat16 instructions, told without installing oneDNN: oneDNN's
/// word where it is installed, else the CPU's own flags (AVX512-BF16, which AMX CPUs have
/// too).
fn cpu_has_bf16() -> bool {
    if onednn::installed() {
        return onednn::Onednn::get().is_ok_and(|d| d.has_bf16());
    }
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx512bf16");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Whether bfloat16 networks run on `dnnl`: on its bfloat16 kernels, or emulated.
fn bf16_runs(dnnl: &onednn::Onednn) -> bool {
    onednn::bf16_emulated() || dnnl.has_bf16()
}

/// oneDNN's network for `net` at `precision`, or what to use instead: float32 where this CPU
/// has no bfloat16 instructions or oneDNN has no bfloat16 kernel for it, nothing (the host
/// learner, or Burn's autodiff for a network the host learner does not run) where oneDNN
/// cannot load; each with one notice.
fn onednn_net(net: &QNetworkConfig, precision: Precision) -> Option<onednn::Net> {
    use crate::env::python::notice;
    let instead = match without_onednn(net) {
        LearnerKind::Host => "the host learner",
        _ => "Burn's autodiff learner",
    };
    if !onednn::supports(net) {
        notice(&format!(
            "oneDNN learner: it computes the Nature and IMPALA encoders on raw frames only; {instead} trains this network"
        ));
        return None;
    }
    let dnnl = match onednn::Onednn::get() {
        Ok(d) => d,
        Err(e) => {
            notice(&format!("oneDNN learner unavailable, {instead} trains instead: {e}"));
            return None;
        }
    };
    if precision == Precision::Bf16 {
        if let Err(unknown) = onednn::bf16_env() {
            notice(unknown);
        }
        if bf16_runs(dnnl) {
            match onednn::Net::new(net, Precision::Bf16) {
                Ok(n) => {
                    if n.emulated() {
                        notice(
                            "bf16 emulated: bfloat16's rounding on float32 kernels (its numbers, not its speed)",
                        );
                    }
                    return Some(n);
                }
                Err(e) => {
                    notice(&format!("bf16: oneDNN has no kernel here ({e}); training in f32"))
                }
            }
        } else {
            notice(&format!(
                "bf16: this CPU has no bfloat16 instructions (oneDNN's ISA: {}); training in f32",
                dnnl.isa_name()
            ));
        }
    }
    match onednn::Net::new(net, Precision::F32) {
        Ok(n) => Some(n),
        Err(e) => {
            notice(&format!("oneDNN learner failed to start, {instead} trains instead: {e}"));
            None
        }
    }
}

/// The online and target networks, where their learner keeps them (one per agent, so the
/// variants' size difference does not matter).
#[allow(clippy::large_enum_variant)]
enum Networks {
    Modules { online: QNetwork, target: QNetwork },
    Host { online: NamedParams, target: NamedParams },
}

/// A fresh network on `device`'s autodiff device, from `seed` if given. Burn's initialisers
/// draw from one generator per process, shared by every thread: seeding and drawing hold one
/// lock, so that agents built at the same time (tests, tools) still get their seed's weights.
/// Burn draws a parameter on its first use, so the lock also covers drawing every one of them.
/// Build every network through here: an init beside it that skips the lock takes draws from
/// another thread's seed.
pub fn init_network(net: &QNetworkConfig, device: &Device, seed: Option<u64>) -> QNetwork {
    static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(seed) = seed {
        device.seed(seed);
    }
    let network = net.init(&device.clone().autodiff());
    crate::model::params::materialize(&network);
    network
}

/// Observations one acting forward pass takes at most. A forward pass holds about 1 MiB of
/// activations an observation (conv1's patches alone are 0.4 MB), so 100,000 toy environments
/// acting at once needed 70+ GB; in chunks of 256 it is about 0.25 GiB, and a batch of 256 is
/// already wide enough for the matrix products to run at full speed.
pub const ACT_CHUNK: usize = 256;

/// A DQN agent.
pub struct Agent {
    pub net: QNetworkConfig,
    pub dqn: DqnConfig,
    nets: Networks,
    pub optim: optim::Adam,
    pub counters: Counters,
    pub rng: Pcg64,
    /// Leading layers of the encoder that get no gradient (0..=3).
    pub frozen_conv_layers: usize,
    pub frozen_head: bool,
    /// What earlier stages anchored (elastic weight consolidation); empty: no penalty.
    ewc: ewc::Anchors,
    /// The anchors on the autodiff learner's device, while it trains and something is anchored.
    ewc_on_device: Option<ewc::DeviceAnchors>,
    device: Device,
    recent_losses: Vec<f32>,
    /// The host learner's buffers, kept between updates and acting steps.
    workspace: std::sync::Mutex<host::Workspace>,
    /// The online network's convolutions in GEMM layout while its weights stay the same
    /// (acting between updates, evaluation); dropped whenever they change.
    online_conv: std::sync::Mutex<Option<host::ConvWeights>>,
    /// The online weights' version for oneDNN, which keeps them reordered into its layouts
    /// while it stays ([`onednn::Weights`]); a new one whenever they change.
    online_version: u64,
    /// The target weights' version for oneDNN, likewise: a new one whenever they change (every
    /// update under a soft target update, at each copy under a hard one).
    target_version: u64,
    /// The oneDNN network when it computes the host-held weights' passes.
    onednn: Option<std::sync::Arc<onednn::Net>>,
}

impl Agent {
    /// A fresh agent trained by the learner its config asks for ([`LearnerKind::from_config`]).
    pub fn new(net: QNetworkConfig, dqn: DqnConfig, device: &Device, seed: u64) -> Self {
        let learner = LearnerKind::from_config(&net, &dqn, device);
        Self::with_learner(net, dqn, device, seed, learner)
    }

    /// A fresh agent; every learner starts from the same weights for the same seed. A network
    /// the learner asked for does not run ([`host::supports`], [`onednn::supports`], or a
    /// oneDNN that cannot load) trains on the host learner where it can, else on autodiff.
    pub fn with_learner(
        net: QNetworkConfig,
        dqn: DqnConfig,
        device: &Device,
        seed: u64,
        learner: LearnerKind,
    ) -> Self {
        tune_allocator();
        let online = init_network(&net, device, Some(seed));
        let onednn = match learner {
            LearnerKind::Onednn(precision) => onednn_net(&net, precision).map(std::sync::Arc::new),
            _ => None,
        };
        let learner = match learner {
            LearnerKind::Onednn(_) if onednn.is_some() => learner,
            LearnerKind::Autodiff => LearnerKind::Autodiff,
            LearnerKind::Host | LearnerKind::Onednn(_) => without_onednn(&net),
        };
        let nets = match learner {
            LearnerKind::Autodiff => Networks::Modules { target: online.valid(), online },
            LearnerKind::Host | LearnerKind::Onednn(_) => {
                let p = params::collect(&online);
                Networks::Host { target: p.clone(), online: p }
            }
        };
        Self {
            net,
            dqn,
            nets,
            optim: optim::Adam::default(),
            counters: Counters::default(),
            rng: Pcg64::seed_from_u64(seed),
            frozen_conv_layers: 0,
            frozen_head: false,
            device: device.clone(),
            recent_losses: Vec::new(),
            ewc: ewc::Anchors::default(),
            ewc_on_device: None,
            workspace: Default::default(),
            online_conv: Default::default(),
            online_version: onednn::next_version(),
            target_version: onednn::next_version(),
            onednn,
        }
    }

    /// The device inference runs on (no autodiff).
    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn learner(&self) -> LearnerKind {
        match (&self.nets, &self.onednn) {
            (Networks::Modules { .. }, _) => LearnerKind::Autodiff,
            (Networks::Host { .. }, Some(n)) => LearnerKind::Onednn(n.precision()),
            (Networks::Host { .. }, None) => LearnerKind::Host,
        }
    }

    /// Q-values the head emits.
    pub fn num_actions(&self) -> usize {
        self.net.num_actions
    }

    fn module_from(&self, p: &NamedParams) -> QNetwork {
        let fresh = init_network(&self.net, &self.device, None);
        params::load_matching(fresh, p, &["encoder", "head"])
            .expect("the agent's own parameters fit its network")
            .0
    }

    /// The online network as a Burn module (on the autodiff device).
    pub fn online(&self) -> QNetwork {
        match &self.nets {
            Networks::Modules { online, .. } => online.clone(),
            Networks::Host { online, .. } => self.module_from(online),
        }
    }

    /// The target network as a Burn module (no autodiff).
    pub fn target(&self) -> QNetwork {
        match &self.nets {
            Networks::Modules { target, .. } => target.clone(),
            Networks::Host { target, .. } => self.module_from(target).valid(),
        }
    }

    /// The online network's parameters by path.
    pub fn online_params(&self) -> NamedParams {
        match &self.nets {
            Networks::Modules { online, .. } => params::collect(online),
            Networks::Host { online, .. } => online.clone(),
        }
    }

    /// The target network's parameters by path.
    pub fn target_params(&self) -> NamedParams {
        match &self.nets {
            Networks::Modules { target, .. } => params::collect(target),
            Networks::Host { target, .. } => target.clone(),
        }
    }

    /// Drops what was derived from the online weights (their GEMM arrangement, their oneDNN
    /// version): call whenever they change.
    fn online_changed(&mut self) {
        self.online_changed_to(onednn::next_version());
    }

    /// [`Agent::online_changed`], the new weights named `version` ([`onednn::next_version`]).
    fn online_changed_to(&mut self, version: u64) {
        *self.online_conv.get_mut().unwrap_or_else(|e| e.into_inner()) = None;
        self.online_version = version;
    }

    /// Replaces both networks' weights by path (the paths and shapes of this agent's own, as
    /// [`params::merge_matching`] makes them): kept as they are by the host learner, loaded
    /// into its modules by autodiff. Call [`Agent::freeze`] after.
    pub fn set_params(&mut self, online: NamedParams, target: NamedParams) {
        self.online_changed();
        self.target_version = onednn::next_version();
        self.nets = match self.nets {
            Networks::Host { .. } => Networks::Host { online, target },
            Networks::Modules { .. } => {
                let target = self.module_from(&target).valid();
                Networks::Modules { online: self.module_from(&online), target }
            }
        };
    }

    /// Replaces both networks (their shapes must be this agent's); call [`Agent::freeze`] after.
    pub fn set_networks(&mut self, online: QNetwork, target: QNetwork) {
        self.online_changed();
        self.target_version = onednn::next_version();
        self.nets = match self.nets {
            Networks::Modules { .. } => Networks::Modules { online, target: target.valid() },
            Networks::Host { .. } => Networks::Host {
                online: params::collect(&online),
                target: params::collect(&target),
            },
        };
    }

    /// Stops gradients into the encoder's first `layers` layers (all of them freeze the whole
    /// encoder; [`EncoderKind::layers`] names them) and, if `head`, into the head.
    pub fn freeze(&mut self, layers: usize, head: bool) {
        let prefixes = self.net.encoder_kind().layers();
        let layers = layers.min(prefixes.len());
        if let Networks::Modules { online, .. } = &mut self.nets {
            let frozen = |path: &str| {
                prefixes[..layers].iter().any(|p| params::under(path, p))
                    || (head && params::under(path, "head"))
            };
            *online = params::no_grad_where(online.clone(), frozen);
        }
        self.frozen_conv_layers = layers;
        self.frozen_head = head;
    }

    /// Current exploration rate.
    pub fn epsilon(&self) -> f32 {
        self.dqn.epsilon(self.counters.agent_steps)
    }

    /// Bytes of one observation the network takes.
    pub fn obs_bytes(&self) -> usize {
        self.net.input().bytes()
    }

    /// Greedy Q-values of a batch of `[n, 4, 84, 84]` observations (MinAtar's:
    /// `[n, 10, 10, 10]`), [`ACT_CHUNK`] at a time (acting memory stays that of one chunk
    /// however many environments act).
    pub fn q_values(&self, obs: &[u8]) -> Vec<f32> {
        let chunk = ACT_CHUNK * self.obs_bytes();
        if obs.len() <= chunk {
            return self.q_values_of(obs);
        }
        obs.chunks(chunk).flat_map(|c| self.q_values_of(c)).collect()
    }

    /// [`Self::q_values`] in one forward pass.
    fn q_values_of(&self, obs: &[u8]) -> Vec<f32> {
        match &self.nets {
            Networks::Modules { online, .. } => online
                .valid()
                .q_values(obs, &self.device)
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("f32 Q-values"),
            Networks::Host { online, .. } if self.onednn.is_some() => {
                let net = self.onednn.as_ref().expect("checked");
                let w = onednn::Weights { params: online, version: Some(self.online_version) };
                net.forward(w, obs, obs.len() / self.obs_bytes())
                    .unwrap_or_else(|e| panic!("oneDNN forward: {e}"))
            }
            Networks::Host { online, .. } => {
                let mut ws = self.workspace.lock().unwrap_or_else(|e| e.into_inner());
                let mut conv = self.online_conv.lock().unwrap_or_else(|e| e.into_inner());
                let conv =
                    conv.get_or_insert_with(|| host::ConvWeights::arrange(online, &self.net));
                host::Net::with_conv(online, &self.net, conv).forward(
                    &mut ws,
                    obs,
                    obs.len() / self.obs_bytes(),
                )
            }
        }
    }

    /// Epsilon-greedy actions for a batch of one game's observations: one forward for the batch.
    /// Returns head indices; map them with `head.to_env`.
    pub fn act(&mut self, obs: &[u8], head: &GameHead, epsilon: f32) -> Vec<usize> {
        let n = obs.len() / self.obs_bytes();
        let explore: Vec<bool> = (0..n).map(|_| self.rng.random::<f32>() < epsilon).collect();
        let greedy_actions = if explore.iter().all(|&e| e) {
            vec![0; n]
        } else {
            let q = self.q_values(obs);
            let masks: Vec<bool> = (0..n).flat_map(|_| head.mask.iter().copied()).collect();
            greedy(&q, &masks, head.num_actions())
        };
        (0..n)
            .map(|i| if explore[i] { head.random_action(&mut self.rng) } else { greedy_actions[i] })
            .collect()
    }

    /// Losses of the last updates (for divergence reports).
    pub fn recent_losses(&self) -> &[f32] {
        &self.recent_losses
    }

    /// What earlier stages anchored (elastic weight consolidation); empty: no penalty.
    pub fn anchors(&self) -> &ewc::Anchors {
        &self.ewc
    }

    /// Replaces the anchors (a checkpoint's, when an agent is restored).
    pub fn set_anchors(&mut self, anchors: ewc::Anchors) {
        self.ewc = anchors;
        self.anchors_changed();
    }

    /// Remakes the autodiff learner's copy of the anchors on its device.
    fn anchors_changed(&mut self) {
        let on_device =
            matches!(self.nets, Networks::Modules { .. }) && !self.ewc.by_path.is_empty();
        self.ewc_on_device =
            on_device.then(|| ewc::DeviceAnchors::new(&self.ewc, &self.device.clone().autodiff()));
    }

    /// The elastic-weight-consolidation penalty `lambda / 2 * sum F (theta - theta*)^2` at the
    /// online network's weights now; None without EWC or before a stage has anchored any.
    /// Summed on the host in f64 (near the anchor its terms nearly cancel): the training loop
    /// asks for it once per logged episode, not per update.
    pub fn ewc_penalty(&self) -> Option<f64> {
        let cfg = self.dqn.ewc.as_ref()?;
        if self.ewc.by_path.is_empty() {
            return None;
        }
        let penalty = |theta: &params::NamedParams| {
            self.ewc.penalty(cfg.lambda, |p| theta.get(p).map(|t| t.data.as_slice()))
        };
        Some(match &self.nets {
            Networks::Host { online, .. } => penalty(online),
            Networks::Modules { online, .. } => penalty(&params::collect(&online.valid())),
        })
    }
}
