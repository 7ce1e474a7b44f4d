//! The oneDNN learner computes what the host learner computes: float32 Q-values and gradients
//! within float rounding, bfloat16 within bfloat16's tolerance, frozen parts left out the same
//! way; a checkpoint moves between the two; a oneDNN that cannot load leaves the host
//! learner with one notice. oneDNN is installed from PyPI on first use, as ale-py is.

mod common;

use std::collections::BTreeMap;

use uga::agent::{Agent, Batch, DqnConfig, GameHead, LearnerKind, Precision, Preset, Replay};
use uga::env::{self, EnvConfig, OBS_BYTES, toy::ToyGame};
use uga::model::QNetworkConfig;

/// A replay of a few hundred real ToyShoot transitions and a batch from it.
fn batch(n: usize) -> (Batch, Vec<u8>) {
    let spec = ToyGame::Shoot.spec();
    let mut e = env::make(&spec, &EnvConfig { num_envs: 4, ..Default::default() }).unwrap();
    let obs = e.reset(0).unwrap().to_vec();
    let mut r = Replay::new(uga::env::ObsShape::ATARI, 2000, &[0; 4], false, 0.6, 0.99, 1);
    for i in 0..4 {
        r.push_start(i, &obs[i * OBS_BYTES..(i + 1) * OBS_BYTES]);
    }
    let mut last = obs.clone();
    for t in 0..80u32 {
        let a: Vec<u32> = (0..4).map(|i| (t * 7 + i) % 6).collect();
        let s = e.step(&a).unwrap();
        for (i, o) in s.obs.chunks_exact(OBS_BYTES).enumerate() {
            if s.reset[i] {
                r.push_start(i, o)
            } else {
                r.push_step(i, o, spec.actions.canonical(a[i] as usize), s.rewards[i], false)
            }
        }
        last.copy_from_slice(s.obs);
    }
    let mut rng = rand_pcg::Pcg64::new(5, 5);
    (r.sample(n, 1.0, &mut rng).unwrap(), last)
}

/// The reference learner (the host learner, or Burn's autodiff for a network it does not run)
/// and the oneDNN learner, from the same weights.
fn agents(net: QNetworkConfig, dqn: DqnConfig, precision: Precision) -> Option<(Agent, Agent)> {
    let device = uga::agent::device("flex").unwrap();
    let host = Agent::with_learner(net.clone(), dqn.clone(), &device, 3, LearnerKind::Host);
    let dnnl = Agent::with_learner(net, dqn, &device, 3, LearnerKind::Onednn(precision));
    if dnnl.learner() != LearnerKind::Onednn(precision) {
        eprintln!("skipped: oneDNN gave {:?} here", dnnl.learner());
        return None;
    }
    Some((host, dnnl))
}

/// Each parameter's gradient error relative to the reference `b`: `|a - b| / |b|` (L2 norms
/// over the parameter), by path; both must hold the same paths.
fn compare(a: &BTreeMap<String, Vec<f32>>, b: &BTreeMap<String, Vec<f32>>) -> Vec<(String, f32)> {
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "the same parameters");
    a.iter()
        .map(|(k, x)| {
            let y = &b[k];
            let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|e| e * e).sum::<f64>().sqrt();
            let diff = norm(&mut x.iter().zip(y).map(|(p, q)| f64::from(p - q)));
            let size = norm(&mut y.iter().map(|&q| f64::from(q))).max(1e-20);
            eprintln!("{k}: relative error {:.2e}", diff / size);
            (k.clone(), (diff / size) as f32)
        })
        .collect()
}

/// IMPALA's residual encoder at its default channels, with a small head.
fn impala() -> QNetworkConfig {
    use uga::model::EncoderKind;
    QNetworkConfig::new()
        .with_encoder(Some(EncoderKind::Impala))
        .with_channels(EncoderKind::Impala.default_channels())
        .with_hidden(64)
}

fn check(net: QNetworkConfig, dqn: DqnConfig, precision: Precision, freeze: usize, tol: f32) {
    let Some((mut host, mut dnnl)) = agents(net, dqn.clone(), precision) else { return };
    host.freeze(freeze, false);
    dnnl.freeze(freeze, false);
    let (b, obs) = batch(dqn.batch_size);
    let heads = [GameHead::new(&ToyGame::Shoot.spec(), host.num_actions()).unwrap()];
    let (qh, qd) = (host.q_values(&obs), dnnl.q_values(&obs));
    let qscale = qh.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for (x, y) in qh.iter().zip(&qd) {
        assert!((x - y).abs() <= tol * qscale, "{precision:?}: Q {y} vs host {x}");
    }
    let (sh, gh) = host.td_gradients(&b, &heads);
    let (sd, gd) = dnnl.td_gradients(&b, &heads);
    assert!(
        (sh.loss - sd.loss).abs() <= tol * sh.loss.abs().max(1e-6),
        "loss {} vs {}",
        sd.loss,
        sh.loss
    );
    for (k, d) in compare(&gd, &gh) {
        assert!(d <= tol, "{precision:?}, {freeze} frozen: `{k}` differs by {d} of its scale");
    }
    let layers = host.net.encoder_kind().layers();
    for prefix in &layers[..freeze] {
        assert!(!gd.keys().any(|k| k.starts_with(prefix)), "{prefix} is frozen");
    }
    for prefix in &layers[freeze..] {
        assert!(gd.keys().any(|k| k.starts_with(prefix)), "{prefix} has gradients");
    }
}

#[test]
fn float32_q_values_and_gradients_equal_the_host_learners() {
    let dqn = DqnConfig { batch_size: 7, ..DqnConfig::preset(Preset::Nature) };
    check(QNetworkConfig::new(), dqn.clone(), Precision::F32, 0, 2e-4);
    // Dueling, double DQN, and the encoder frozen in part: what transfer stages train.
    let dqn = DqnConfig { double_dqn: true, ..dqn };
    check(QNetworkConfig::new().with_dueling(true), dqn.clone(), Precision::F32, 1, 2e-4);
    check(QNetworkConfig::new(), dqn, Precision::F32, 3, 2e-4);
}

/// IMPALA's residual encoder on oneDNN against Burn's autodiff (its only other CPU learner):
/// poolings, residual sums and padded convolutions, a stage frozen or none.
#[test]
fn impala_q_values_and_gradients_equal_burns_autodiff() {
    let net = impala();
    let dqn = DqnConfig { batch_size: 5, double_dqn: true, ..DqnConfig::preset(Preset::Nature) };
    check(net.clone(), dqn.clone(), Precision::F32, 0, 2e-4);
    check(net.with_dueling(true), dqn, Precision::F32, 1, 2e-4);
}

/// bfloat16 on this CPU's bfloat16 kernels, or where it has none emulated (the same rounding
/// on float32 kernels), so that every CPU checks what bfloat16 does to the numbers.
fn bf16_here() {
    use uga::model::onednn::{Onednn, emulate_bf16};
    if Onednn::get().is_ok_and(|d| !d.has_bf16()) {
        eprintln!("no bfloat16 kernels here: bfloat16 emulated");
        emulate_bf16();
    }
}

#[test]
fn bfloat16_gradients_are_the_host_learners_within_bfloat16_rounding() {
    // bfloat16 keeps 8 bits of mantissa (relative rounding 2^-9 = 0.2% per operand); the
    // gradients of conv1 pass through three bfloat16 backward products (measured on AMX:
    // 2-6% for the convolutions, 0.02-2% for the head), and stay within 8%
    // of float32's (L2 over each parameter).
    bf16_here();
    let dqn = DqnConfig { batch_size: 32, ..DqnConfig::preset(Preset::Nature) };
    check(QNetworkConfig::new(), dqn.clone(), Precision::Bf16, 0, 0.08);
    // IMPALA's fifteen convolutions against autodiff's float32.
    check(impala(), dqn, Precision::Bf16, 0, 0.08);
}

/// Q-values and gradients (by path) of `net` on `b`'s states for a fixed loss: each Q-value's
/// gradient is the Q-value less a target that differs by action.
fn fixed_loss(
    net: &uga::model::onednn::Net,
    params: &uga::model::params::NamedParams,
    b: &Batch,
) -> (Vec<f32>, BTreeMap<String, Vec<f32>>) {
    use uga::model::host::Frozen;
    use uga::model::onednn::{Weights, next_version};
    let w = Weights { params, version: Some(next_version()) };
    let frozen = Frozen { conv_layers: 0, head: false };
    let (q, grads) = net
        .forward_backward(w, &b.states, b.len(), frozen, |_, q, g| {
            for (a, (g, q)) in g.iter_mut().zip(q).enumerate() {
                *g = q - 0.1 * a as f32;
            }
        })
        .unwrap();
    (q, grads.into_iter().map(|(k, t)| (k, t.data)).collect())
}

/// The largest difference between `a` and `b` relative to `b`'s largest magnitude.
fn gap(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// Emulated bfloat16 (float32 kernels on operands rounded to bfloat16) is near the numbers of
/// oneDNN's own bfloat16 kernels, on the Nature and IMPALA networks: far nearer than either
/// is to float32, where an operand left unrounded puts it beyond bfloat16's own error (the
/// weights unrounded: 1.3 times it on the Q-values). Measured on an AVX-512 CPU without
/// bfloat16 instructions (oneDNN's kernels emulate them there): 0.5-6% of bfloat16's own
/// error on the Nature network, up to 18% on IMPALA's; on AVX512-BF16's instructions 0.02%
/// on the Nature network and up to 12% on IMPALA's (float32's order of additions, amplified
/// by the roundings of its fifteen layer inputs: docs/performance.md). Where oneDNN has no
/// bfloat16 kernel (a CPU with neither AVX-512 nor AVX2-VNNI-2) there is nothing to hold the
/// emulation to.
#[test]
fn emulated_bfloat16_gives_the_numbers_of_onednns_bfloat16_kernels() {
    use uga::model::onednn::{Compute, Net};
    let device = uga::agent::device("flex").unwrap();
    let dqn = DqnConfig { batch_size: 32, ..DqnConfig::preset(Preset::Nature) };
    let (b, _) = batch(dqn.batch_size);
    for config in [QNetworkConfig::new(), impala()] {
        let kernels = match Net::with_compute(&config, Compute::Bf16) {
            Ok(net) => net,
            Err(e) => return eprintln!("skipped: no bfloat16 kernels in oneDNN here ({e})"),
        };
        let agent = Agent::with_learner(config.clone(), dqn.clone(), &device, 3, LearnerKind::Host);
        let params = agent.online_params();
        let run = |compute: Compute| {
            let own;
            let net = if compute == Compute::Bf16 {
                &kernels
            } else {
                own = Net::with_compute(&config, compute).unwrap();
                &own
            };
            fixed_loss(net, &params, &b)
        };
        let (q32, g32) = run(Compute::F32);
        let (qk, gk) = run(Compute::Bf16);
        let (qe, ge) = run(Compute::Bf16Emulated);
        let (q_emulated, q_rounding) = (gap(&qe, &qk), gap(&qk, &q32));
        eprintln!(
            "Q: emulated against the kernels {q_emulated:.2e}, kernels against f32 {q_rounding:.2e}"
        );
        assert!(q_emulated < 0.4 * q_rounding, "Q {q_emulated} apart, bf16 itself {q_rounding}");
        let rounding: BTreeMap<_, _> = compare(&gk, &g32).into_iter().collect();
        for (k, d) in compare(&ge, &gk) {
            assert!(
                d < 0.4 * rounding[&k],
                "`{k}`: emulated {d} from the kernels', bfloat16's own error {}",
                rounding[&k]
            );
        }
    }
}

/// The Nature network's conv1 rearranged space-to-depth (a 2x2 convolution on 64 channels)
/// computes what conv1 computes: in float32 the same Q-values and gradients within float
/// rounding (every gradient, conv1's back in its own layout), in bfloat16 (the kernels, or
/// emulated where there are none) far nearer the direct form than either is to float32.
#[test]
fn the_rearranged_conv1_computes_what_conv1_does() {
    use uga::model::onednn::{Conv1, Forms};
    let direct = |c| Forms { conv1: Conv1::Direct, ..Forms::for_compute(c) };
    let rearranged = |c| Forms { conv1: Conv1::Rearranged, ..Forms::for_compute(c) };
    forms_agree(direct, rearranged, "conv1 rearranged");
}

/// The strided convolutions folded (conv1 direct, conv2: their inputs' columns as channels)
/// compute what they compute unfolded, as the rearranged conv1 does.
#[test]
fn the_folded_convolutions_compute_what_they_fold() {
    use uga::model::onednn::{Conv1, Forms};
    let plain = |_| Forms { conv1: Conv1::Direct, folded: false };
    let folded = |_| Forms { conv1: Conv1::Direct, folded: true };
    forms_agree(plain, folded, "folded");
}

/// The Nature network in `second`'s forms against `first`'s: float32 Q-values and gradients
/// within float rounding (every gradient back in its parameter's layout), bfloat16 (the
/// kernels, or emulated where there are none) far nearer `first`'s than either is to float32.
fn forms_agree(
    first: impl Fn(uga::model::onednn::Compute) -> uga::model::onednn::Forms,
    second: impl Fn(uga::model::onednn::Compute) -> uga::model::onednn::Forms,
    what: &str,
) {
    use uga::model::onednn::{Compute, Net, Onednn};
    let Ok(d) = Onednn::get() else { return eprintln!("skipped: oneDNN does not load here") };
    let device = uga::agent::device("flex").unwrap();
    let dqn = DqnConfig { batch_size: 32, ..DqnConfig::preset(Preset::Nature) };
    let (b, _) = batch(dqn.batch_size);
    let config = QNetworkConfig::new();
    let agent = Agent::with_learner(config.clone(), dqn.clone(), &device, 3, LearnerKind::Host);
    let params = agent.online_params();
    let run = |compute: Compute, forms: &dyn Fn(Compute) -> uga::model::onednn::Forms| {
        let net = Net::with_forms(&config, compute, forms(compute)).unwrap();
        fixed_loss(&net, &params, &b)
    };
    let (q, g) = run(Compute::F32, &first);
    let (qr, gr) = run(Compute::F32, &second);
    assert_close(&qr, &q, 1e-5, &format!("float32, {what}"));
    assert_eq!(gr["encoder.conv1.weight"].len(), 32 * 4 * 8 * 8);
    assert_eq!(gr["encoder.conv2.weight"].len(), 64 * 32 * 4 * 4);
    for (k, e) in compare(&gr, &g) {
        assert!(e < 1e-5, "float32: `{k}` {what} {e} from the other");
    }
    let bf16 = if d.has_bf16() { Compute::Bf16 } else { Compute::Bf16Emulated };
    let (qb, gb) = run(bf16, &first);
    let (qbr, gbr) = run(bf16, &second);
    let (apart, rounding) = (gap(&qbr, &qb), gap(&qb, &q));
    assert!(apart < 0.4 * rounding, "{bf16:?}: Q {what} {apart} apart, bf16 itself {rounding}");
    let rounding: BTreeMap<_, _> = compare(&gb, &g).into_iter().collect();
    for (k, e) in compare(&gbr, &gb) {
        assert!(e < 0.4 * rounding[&k], "{bf16:?}: `{k}` {what} {e} apart, bf16 {}", rounding[&k]);
    }
}

/// `q` equals `reference` within `tol` of the reference's largest magnitude.
fn assert_close(q: &[f32], reference: &[f32], tol: f32, what: &str) {
    let scale = reference.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for (x, y) in q.iter().zip(reference) {
        assert!((x - y).abs() <= tol * scale, "{what}: Q {x} vs {y}");
    }
}

/// The oneDNN learner keeps its online weights reordered into oneDNN's layouts while they stay
/// the same: after every update, and after weights are set from outside, its Q-values are
/// those of its weights as they are now (the reference learner on a copy of them), on the
/// Nature network and on IMPALA's, whose residual convolutions share one layer.
#[test]
fn kept_weight_layouts_follow_every_change_of_the_weights() {
    let dqn = DqnConfig { batch_size: 8, ..DqnConfig::preset(Preset::Paper) };
    let device = uga::agent::device("flex").unwrap();
    for net in [QNetworkConfig::new(), impala()] {
        let Some((mut reference, mut dnnl)) = agents(net.clone(), dqn.clone(), Precision::F32)
        else {
            return;
        };
        let heads = [GameHead::new(&ToyGame::Shoot.spec(), dnnl.num_actions()).unwrap()];
        let (b, obs) = batch(8);
        // Acting reorders the weights for this batch size and keeps them.
        let mut before = dnnl.q_values(&obs);
        for update in 1..=3 {
            assert!(dnnl.update(&b, &heads).loss.is_finite());
            let q = dnnl.q_values(&obs);
            reference.set_params(dnnl.online_params(), dnnl.target_params());
            assert_close(&q, &reference.q_values(&obs), 1e-4, &format!("after update {update}"));
            let moved = q.iter().zip(&before).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
            let scale = q.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            eprintln!("update {update} moved Q by {moved} of {scale}");
            assert!(moved > 1e-2 * scale, "update {update} moved Q by only {moved} of {scale}");
            before = q;
        }
        let other = Agent::with_learner(net, dqn.clone(), &device, 11, LearnerKind::Host);
        dnnl.set_params(other.online_params(), other.target_params());
        assert_close(&dnnl.q_values(&obs), &other.q_values(&obs), 1e-4, "after set_params");
    }
}

/// The target network's weights are kept reordered between their changes too: under a hard
/// target update (a copy of the online network every 2 updates here) and a soft one (a change
/// at every update), each update's TD errors are those the reference learner computes from
/// the same online and target weights as they are.
#[test]
fn kept_target_layouts_follow_every_change_of_the_target() {
    use uga::agent::TargetUpdate;
    let soft = DqnConfig { batch_size: 8, ..DqnConfig::preset(Preset::Paper) };
    let hard = DqnConfig { target_update: TargetUpdate::Hard { every: 2 }, ..soft.clone() };
    for dqn in [hard, soft] {
        let what = format!("{:?}", dqn.target_update);
        let Some((mut reference, mut dnnl)) = agents(QNetworkConfig::new(), dqn, Precision::F32)
        else {
            return;
        };
        let heads = [GameHead::new(&ToyGame::Shoot.spec(), dnnl.num_actions()).unwrap()];
        let (b, _) = batch(8);
        for update in 1..=5 {
            reference.set_params(dnnl.online_params(), dnnl.target_params());
            let expected = reference.update(&b, &heads).td_errors;
            let td = dnnl.update(&b, &heads).td_errors;
            assert_close(&td, &expected, 1e-4, &format!("{what}, update {update}"));
        }
    }
}

/// The optimizer's pass writes each update's new weights (online and target) straight into
/// the layouts oneDNN read the last ones in: acting, the TD targets and the gradients after
/// each update are the bits a oneDNN learner computes from the same weights reordered anew.
#[test]
fn weights_the_optimizer_wrote_in_place_give_the_reorders_bits() {
    let dqn = DqnConfig { batch_size: 8, ..DqnConfig::preset(Preset::Paper) };
    let device = uga::agent::device("flex").unwrap();
    bf16_here();
    for (net, precision) in [
        (QNetworkConfig::new(), Precision::F32),
        (QNetworkConfig::new(), Precision::Bf16),
        (impala(), Precision::Bf16),
    ] {
        let Some((_, mut dnnl)) = agents(net.clone(), dqn.clone(), precision) else { return };
        let kind = LearnerKind::Onednn(precision);
        let mut fresh = Agent::with_learner(net, dqn.clone(), &device, 3, kind);
        let heads = [GameHead::new(&ToyGame::Shoot.spec(), dnnl.num_actions()).unwrap()];
        let (b, obs) = batch(8);
        dnnl.q_values(&obs);
        for update in 1..=3 {
            assert!(dnnl.update(&b, &heads).loss.is_finite());
            fresh.set_params(dnnl.online_params(), dnnl.target_params());
            let what = format!("{precision:?}, update {update}");
            assert_eq!(dnnl.q_values(&obs), fresh.q_values(&obs), "acting, {what}");
            let (ours, grads) = dnnl.td_gradients(&b, &heads);
            let (theirs, expected) = fresh.td_gradients(&b, &heads);
            assert_eq!(ours.td_errors, theirs.td_errors, "TD errors, {what}");
            assert!(grads == expected, "gradients, {what}");
        }
    }
}

/// Training on one learner and continuing on the other: a checkpoint holds weights by name,
/// whoever computed them.
#[test]
fn a_checkpoint_trained_on_onednn_continues_on_the_host_learner() {
    let dqn = DqnConfig { batch_size: 8, ..DqnConfig::preset(Preset::Paper) };
    let Some((_, mut dnnl)) = agents(QNetworkConfig::new(), dqn.clone(), Precision::F32) else {
        return;
    };
    let heads = [GameHead::new(&ToyGame::Shoot.spec(), dnnl.num_actions()).unwrap()];
    let (b, obs) = batch(8);
    for _ in 0..3 {
        assert!(dnnl.update(&b, &heads).loss.is_finite());
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.safetensors");
    uga::checkpoint::save(&dnnl, serde_json::Value::Null, &path).unwrap();
    let ck = uga::checkpoint::Checkpoint::read(&path).unwrap();
    let mut back = ck.restore(&uga::agent::device("flex").unwrap()).unwrap();
    assert_eq!(back.learner(), LearnerKind::Host, "the default learner for f32");
    let (qa, qb) = (dnnl.q_values(&obs), back.q_values(&obs));
    let scale = qa.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for (x, y) in qa.iter().zip(&qb) {
        assert!((x - y).abs() <= 2e-4 * scale, "Q {y} vs {x}");
    }
    assert!(back.update(&b, &heads).loss.is_finite());
}

#[test]
fn the_onednn_clock_counts_an_updates_kernels_and_reorders() {
    let dqn = DqnConfig { batch_size: 8, ..DqnConfig::preset(Preset::Paper) };
    let Some((_, mut dnnl)) = agents(QNetworkConfig::new(), dqn, Precision::F32) else { return };
    let heads = [GameHead::new(&ToyGame::Shoot.spec(), dnnl.num_actions()).unwrap()];
    let (b, _) = batch(8);
    let before = uga::model::onednn::clock();
    assert!(dnnl.update(&b, &heads).loss.is_finite());
    let spent = uga::model::onednn::clock().since(before);
    // Lower bounds only: other tests of this process may run oneDNN at the same time. An
    // update runs at least three convolutions and the head's layer forward (online and
    // target) and backward, and reorders new weights into the primitives' layouts.
    assert!(spent.calls >= 4 * 4, "{} oneDNN calls", spent.calls);
    assert!(
        spent.kernels > std::time::Duration::ZERO && spent.reorders > std::time::Duration::ZERO
    );
}

/// Every primitive of both encoders, float32 and bfloat16 (on this CPU's bfloat16 kernels
/// where it has them), forward and backward, runs on an optimized kernel: a layout that
/// leaves oneDNN only its reference code (tens of times slower, and it says nothing) fails
/// here, on whatever CPU runs it.
#[test]
fn neither_encoder_runs_on_onednns_reference_code() {
    let dqn = DqnConfig { batch_size: 8, double_dqn: true, ..DqnConfig::preset(Preset::Nature) };
    let (b, _) = batch(8);
    for net in [QNetworkConfig::new(), impala()] {
        for precision in [Precision::F32, Precision::Bf16] {
            let Some((_, mut dnnl)) = agents(net.clone(), dqn.clone(), precision) else { continue };
            let heads = [GameHead::new(&ToyGame::Shoot.spec(), dnnl.num_actions()).unwrap()];
            assert!(dnnl.update(&b, &heads).loss.is_finite());
        }
    }
    let on_reference = uga::model::onednn::reference_kernels();
    assert!(on_reference.is_empty(), "on oneDNN's reference code: {on_reference:?}");
}

/// The learning test's ToyCatch curriculum on the oneDNN learner (`agent.learner` and
/// `agent.precision` as a user sets them).
fn catch(precision: &str) -> String {
    common::toy_catch_learning(&format!("learner = \"onednn\"\nprecision = \"{precision}\""))
}

/// bfloat16 learns as float32 does: tests/learning.rs's bar (4 points over random play on
/// ToyCatch after 6,400 steps), on the oneDNN learner in the precision the CPU runs.
#[test]
fn the_onednn_learner_learns_toy_catch_in_bfloat16() {
    use std::sync::atomic::AtomicBool;
    use uga::curriculum;
    use uga::run_dir::RunDir;
    use uga::train;
    bf16_here();
    let dir = tempfile::tempdir().unwrap();
    let plan = curriculum::parse(&catch("bf16"), std::path::Path::new("catch.toml"), 1.0).unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let summary = train::train(&plan, &rd, &mut train::Quiet, &AtomicBool::new(false)).unwrap();
    let ck = uga::checkpoint::Checkpoint::read(&summary.stage_checkpoints[0]).unwrap();
    let mut agent = ck.restore(&uga::agent::device("flex").unwrap()).unwrap();
    let spec = ToyGame::Catch.spec();
    let env = plan.stages[0].env.clone();
    let trained = uga::evaluation::evaluate(&mut agent, &spec, &env, 16, 0.0, 99).unwrap();
    let random = uga::evaluation::evaluate(&mut agent, &spec, &env, 16, 1.0, 99).unwrap();
    eprintln!("bf16: trained {:.2} +- {:.2}, random {:.2}", trained.mean, trained.std, random.mean);
    assert!(trained.mean > random.mean + 4.0, "trained {} vs random {}", trained.mean, random.mean);
}

/// A oneDNN that cannot load (here `UGA_ONEDNN_LIB` names a missing file) leaves the host
/// learner and says so once, though the time estimate makes an agent before the run does; the
/// plan's header names the learner that trains; the run finishes.
#[test]
fn a_onednn_that_cannot_load_leaves_the_host_learner_with_one_notice() {
    let dir = tempfile::tempdir().unwrap();
    let text = catch("f32").replace("budget = { steps = 6400 }", "budget = { steps = 300 }");
    // IMPALA's encoder, which the host learner does not run, falls back to Burn's autodiff.
    let impala = "[network]\nencoder = \"impala\"\nchannels = [4, 8, 8]\n";
    let runs = [("catch", text.clone(), "the host learner"), ("impala", text + impala, "autodiff")];
    for (name, text, instead) in runs {
        let file = dir.path().join(format!("{name}.toml"));
        std::fs::write(&file, text).unwrap();
        let run = dir.path().join(name);
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_uga"))
            .args(["train", "--out"])
            .arg(&run)
            .arg(&file)
            .env("UGA_ONEDNN_LIB", dir.path().join("missing/libdnnl.so.3"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        let notices = err.matches("oneDNN learner unavailable").count();
        assert!(notices == 1 && err.contains("missing/libdnnl.so.3"), "{err}");
        assert!(err.contains(instead), "{name}: {err}");
        let header = String::from_utf8_lossy(&out.stdout);
        let learner = if name == "catch" { "  learner host  " } else { "  learner autodiff  " };
        assert!(header.contains(learner), "{name}: {header}");
        assert!(uga::run_dir::is_finished(&run), "{err}");
    }
}

/// bfloat16 is oneDNN's: `auto` takes it, `host` and `autodiff` refuse it before work starts.
#[test]
fn bf16_picks_the_onednn_learner_and_the_others_refuse_it() {
    let text = catch("bf16").replace("learner = \"onednn\"\n", "learner = \"host\"\n");
    let err = uga::curriculum::parse(&text, std::path::Path::new("c.toml"), 1.0).unwrap_err();
    assert!(err.to_string().contains("set learner = \"onednn\" or \"auto\""), "{err}");
    let device = uga::agent::device("flex").unwrap();
    let dqn = DqnConfig { precision: Precision::Bf16, ..DqnConfig::preset(Preset::Nature) };
    let agent = Agent::new(QNetworkConfig::new(), dqn, &device, 1);
    assert!(matches!(agent.learner(), LearnerKind::Onednn(_)), "{:?}", agent.learner());
    let f32 = Agent::new(QNetworkConfig::new(), DqnConfig::default(), &device, 1);
    assert_eq!(f32.learner(), LearnerKind::Host, "auto in f32 keeps the host learner");
    // IMPALA's encoder: auto takes oneDNN on the CPU (several times autodiff there).
    let impala = QNetworkConfig::new()
        .with_encoder(Some(uga::model::EncoderKind::Impala))
        .with_channels([4, 8, 8]);
    let chosen = LearnerKind::from_config(&impala, &DqnConfig::default(), &device);
    assert_eq!(chosen, LearnerKind::Onednn(Precision::F32));
    let asked = DqnConfig { learner: uga::agent::LearnerChoice::Autodiff, ..DqnConfig::default() };
    assert_eq!(LearnerKind::from_config(&impala, &asked, &device), LearnerKind::Autodiff);
}

/// `precision = "bf16"` on a CPU without bfloat16 kernels trains in float32 and says so once
/// (the time estimate's agent included), its plan's header naming `onednn_f32`; with
/// `UGA_ONEDNN_BF16=emulate` it trains in emulated bfloat16 and says that instead; on a CPU
/// with them, neither notice. A value of `UGA_ONEDNN_BF16` uga does not know is named in one
/// notice and changes nothing else. The run finishes each way.
#[test]
fn bf16_without_bfloat16_kernels_trains_in_f32_with_one_notice() {
    let native = uga::model::onednn::Onednn::get().is_ok_and(|d| d.has_bf16());
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("catch.toml");
    let text = catch("bf16").replace("budget = { steps = 6400 }", "budget = { steps = 300 }");
    std::fs::write(&file, text).unwrap();
    for setting in [None, Some("emulate"), Some("emulated")] {
        let run = dir.path().join(format!("bf16_{}", setting.unwrap_or("unset")));
        let mut uga = std::process::Command::new(env!("CARGO_BIN_EXE_uga"));
        uga.args(["train", "--out"]).arg(&run).arg(&file);
        match setting {
            Some(value) => uga.env("UGA_ONEDNN_BF16", value),
            None => uga.env_remove("UGA_ONEDNN_BF16"),
        };
        let out = uga.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        let notices = (
            err.matches("training in f32").count(),
            err.matches("bf16 emulated").count(),
            err.matches("UGA_ONEDNN_BF16=\"emulated\" is not understood").count(),
        );
        let emulate = setting == Some("emulate");
        let unknown = usize::from(setting == Some("emulated"));
        let expected = match (emulate, native) {
            (true, _) => (0, 1, 0),
            (false, true) => (0, 0, unknown),
            (false, false) => (1, 0, unknown),
        };
        assert_eq!(notices, expected, "UGA_ONEDNN_BF16 {setting:?}, native bf16 {native}: {err}");
        let learner = if emulate || native { "onednn_bf16" } else { "onednn_f32" };
        let header = String::from_utf8_lossy(&out.stdout);
        assert!(header.contains(&format!("  learner {learner}  ")), "{setting:?}: {header}");
        assert!(uga::run_dir::is_finished(&run), "{err}");
    }
}
