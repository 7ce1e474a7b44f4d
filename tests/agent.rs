//! The learner: checkpoints round-trip exactly, frozen parts stay put, encoders transfer by name,
//! and the CPU host learner computes what Burn's autodiff computes.

mod common;

use rand::{Rng, SeedableRng};
use uga::agent::{Agent, DqnConfig, GameHead, LearnerKind, Preset, Replay, TargetUpdate};
use uga::checkpoint::{self, Checkpoint};
use uga::env::{EnvConfig, OBS_BYTES, toy::ToyGame};
use uga::model::{QNetworkConfig, params};

fn small_dqn() -> DqnConfig {
    DqnConfig { batch_size: 8, ..DqnConfig::preset(Preset::Paper) }
}

/// A replay with a few hundred real toy transitions.
fn filled_replay(game: ToyGame) -> (Replay, Vec<u8>) {
    common::toy_replay(game, 2000, true, 60)
}

fn train_a_little(agent: &mut Agent, replay: &Replay, heads: &[GameHead], updates: usize) {
    let mut rng = rand_pcg::Pcg64::new(1, 1);
    for _ in 0..updates {
        let b = replay.sample(agent.dqn.batch_size, 0.4, &mut rng).unwrap();
        let s = agent.update(&b, heads);
        assert!(s.loss.is_finite());
    }
}

#[test]
fn a_checkpoint_round_trip_gives_identical_q_values_and_counters() {
    let device = uga::agent::device("flex").unwrap();
    let mut agent = Agent::new(QNetworkConfig::new(), small_dqn(), &device, 3);
    let (replay, obs) = filled_replay(ToyGame::Catch);
    let heads = [GameHead::new(&ToyGame::Catch.spec(), 18).unwrap()];
    train_a_little(&mut agent, &replay, &heads, 3);
    agent.counters.agent_steps = 1234;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.safetensors");
    checkpoint::save(&agent, serde_json::json!({"stage": 0}), &path).unwrap();
    let restored = Checkpoint::read(&path).unwrap().restore(&device).unwrap();
    assert_eq!(agent.q_values(&obs), restored.q_values(&obs), "bit-identical Q-values");
    assert_eq!(restored.counters, agent.counters);
    assert_eq!(restored.optim, agent.optim, "optimizer moments survive");
    assert_eq!(restored.target_params(), agent.target_params());
    // A truncated file is a clear error naming it, not a panic.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = Checkpoint::read(&path).err().unwrap().to_string();
    assert!(err.contains("a.safetensors") && err.contains("truncated"), "{err}");
}

#[test]
fn a_frozen_encoder_is_bit_identical_after_training() {
    let device = uga::agent::device("flex").unwrap();
    let mut agent = Agent::new(QNetworkConfig::new(), small_dqn(), &device, 4);
    agent.freeze(3, false);
    let before = agent.online_params();
    let (replay, _) = filled_replay(ToyGame::Dodge);
    let heads = [GameHead::new(&ToyGame::Dodge.spec(), 18).unwrap()];
    train_a_little(&mut agent, &replay, &heads, 3);
    let after = agent.online_params();
    for (k, v) in &before {
        if k.starts_with("encoder.") {
            assert_eq!(v, &after[k], "{k} moved");
        } else {
            assert_ne!(v, &after[k], "{k} did not train");
        }
    }
    assert!(
        agent.optim.moments.keys().all(|k| k.starts_with("head.")),
        "no optimizer state for frozen parameters"
    );
}

#[test]
fn an_encoder_loads_into_a_network_with_another_action_count() {
    let device = uga::agent::device("flex").unwrap();
    let source = Agent::new(QNetworkConfig::new().with_num_actions(6), small_dqn(), &device, 5);
    let target = Agent::new(QNetworkConfig::new().with_num_actions(4), small_dqn(), &device, 6);
    let src = source.online_params();
    let (net, loaded) = params::load_matching(target.online(), &src, &["encoder"]).unwrap();
    assert_eq!(loaded.len(), 6);
    let got = params::collect(&net);
    assert_eq!(got["encoder.conv2.weight"], src["encoder.conv2.weight"]);
    assert_eq!(got["head.out.weight"].shape, vec![512, 4]);
    // The head does not fit, and says why.
    let err = params::load_matching(net, &src, &["head"]).unwrap_err();
    assert!(err.contains("head.out"), "{err}");
}

#[test]
fn the_encoder_exports_under_pytorch_names_and_imports_back() {
    let device = uga::agent::device("flex").unwrap();
    let agent = Agent::new(QNetworkConfig::new(), small_dqn(), &device, 7);
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("c.safetensors");
    checkpoint::save(&agent, serde_json::Value::Null, &ck).unwrap();
    let out = dir.path().join("enc.safetensors");
    checkpoint::export_encoder(&ck, &out).unwrap();
    let imported = checkpoint::import_encoder(&out, uga::model::EncoderKind::Nature).unwrap();
    let own = agent.online_params();
    for k in ["encoder.conv1.weight", "encoder.conv1.bias", "encoder.conv3.weight"] {
        assert_eq!(imported[k], own[k], "{k}");
    }
    assert_eq!(
        imported["encoder.conv1.weight"].shape,
        vec![32, 4, 8, 8],
        "PyTorch's [out, in, kh, kw]"
    );
}

#[test]
fn acting_follows_every_change_of_the_weights() {
    // The host path keeps the online network's arranged weights between acting steps: they
    // must never outlive an update or a change of networks.
    let device = uga::agent::device("flex").unwrap();
    let mut agent = Agent::new(QNetworkConfig::new(), small_dqn(), &device, 4);
    let (replay, obs) = filled_replay(ToyGame::Catch);
    let heads = [GameHead::new(&ToyGame::Catch.spec(), 18).unwrap()];
    let fresh = |agent: &Agent| {
        let mut twin = Agent::new(QNetworkConfig::new(), small_dqn(), &device, 99);
        twin.set_networks(agent.online(), agent.target());
        twin.q_values(&obs)
    };
    let before = agent.q_values(&obs);
    assert_eq!(before, agent.q_values(&obs), "acting twice on the same weights");
    train_a_little(&mut agent, &replay, &heads, 2);
    let after = agent.q_values(&obs);
    assert_ne!(before, after, "an update changes the Q-values");
    assert_eq!(after, fresh(&agent), "acting after updates uses the updated weights");
    let other = Agent::new(QNetworkConfig::new(), small_dqn(), &device, 5);
    agent.set_networks(other.online(), other.target());
    assert_eq!(
        agent.q_values(&obs),
        other.q_values(&obs),
        "acting after set_networks uses the new weights"
    );
}

#[test]
fn updates_move_q_values_towards_their_targets() {
    // A bandit: reward 1 for action 3, 0 for action 5, no bootstrapping. After some updates
    // Q(s, 3) must be near 1 and above Q(s, 5).
    let device = uga::agent::device("flex").unwrap();
    let dqn = DqnConfig {
        batch_size: 16,
        learning_rate: 1e-3,
        grad_clip_value: None,
        ..DqnConfig::preset(Preset::Nature)
    };
    let mut agent = Agent::new(QNetworkConfig::new(), dqn, &device, 8);
    let (replay, obs) = filled_replay(ToyGame::Catch);
    let mut rng = rand_pcg::Pcg64::new(2, 2);
    let heads = [GameHead::new(&ToyGame::Catch.spec(), 18).unwrap()];
    for _ in 0..60 {
        let mut b = replay.sample(16, 1.0, &mut rng).unwrap();
        for i in 0..b.len() {
            b.actions[i] = if i % 2 == 0 { 3 } else { 11 };
            b.rewards[i] = if i % 2 == 0 { 1.0 } else { 0.0 };
            b.discounts[i] = 0.0;
        }
        agent.update(&b, &heads);
    }
    let q = agent.q_values(&obs[..OBS_BYTES]);
    assert!((q[3] - 1.0).abs() < 0.15, "Q(s, RIGHT) = {}", q[3]);
    assert!(q[11].abs() < 0.15, "Q(s, RIGHTFIRE) = {}", q[11]);
}

/// Trains the same agent with both learners on the same batches; online and target
/// parameters, optimizer moments and losses must agree to float rounding.
fn learners_agree(net: QNetworkConfig, dqn: DqnConfig, freeze: (usize, bool), game: ToyGame) {
    let device = uga::agent::device("flex").unwrap();
    let mut host = Agent::with_learner(net.clone(), dqn.clone(), &device, 11, LearnerKind::Host);
    let mut auto = Agent::with_learner(net, dqn, &device, 11, LearnerKind::Autodiff);
    assert_eq!((host.learner(), auto.learner()), (LearnerKind::Host, LearnerKind::Autodiff));
    // Burn's initialisers share one generator per device with the tests running beside this one.
    host.set_networks(auto.online(), auto.target());
    assert!(host.online_params() == auto.online_params(), "same initial weights");
    host.freeze(freeze.0, freeze.1);
    auto.freeze(freeze.0, freeze.1);
    let (replay, obs) = filled_replay(game);
    let heads = [GameHead::new(&game.spec(), host.num_actions()).unwrap()];
    let mut rng = rand_pcg::Pcg64::new(3, 3);
    for step in 0..4 {
        let b = replay.sample(host.dqn.batch_size, 0.4, &mut rng).unwrap();
        let (sh, sa) = (host.update(&b, &heads), auto.update(&b, &heads));
        assert!(
            (sh.loss - sa.loss).abs() <= 1e-5 * sa.loss.abs().max(1e-3),
            "step {step}: loss {} vs {}",
            sh.loss,
            sa.loss
        );
        assert!(
            (sh.grad_norm - sa.grad_norm).abs() <= 1e-4 * sa.grad_norm.max(1e-3),
            "step {step}: grad norm {} vs {}",
            sh.grad_norm,
            sa.grad_norm
        );
        for (x, y) in sh.td_errors.iter().zip(&sa.td_errors) {
            assert!((x - y).abs() <= 1e-4 * y.abs().max(1e-2), "step {step}: TD error {x} vs {y}");
        }
    }
    // Adam divides by the gradient's own scale, so a weight whose gradient is float noise on
    // both sides may step by up to the learning rate either way: compare against that.
    let tolerance = 0.02 * host.dqn.learning_rate;
    let (k, d) = common::max_abs_diff(&host.online_params(), &auto.online_params());
    assert!(d < tolerance, "online `{k}` differs by {d}");
    let (k, d) = common::max_abs_diff(&host.target_params(), &auto.target_params());
    assert!(d < tolerance, "target `{k}` differs by {d}");
    assert_eq!(
        host.optim.moments.keys().collect::<Vec<_>>(),
        auto.optim.moments.keys().collect::<Vec<_>>(),
        "moments for the same parameters"
    );
    let (qh, qa) = (host.q_values(&obs), auto.q_values(&obs));
    for (x, y) in qh.iter().zip(&qa) {
        assert!((x - y).abs() <= 1e-4 * y.abs().max(1e-2), "Q {x} vs {y}");
    }
}

#[test]
fn the_host_learner_matches_autodiff_with_the_paper_preset() {
    // AdamW + AMSGrad, gradient value clipping, soft target update, prioritized weights.
    learners_agree(
        QNetworkConfig::new(),
        DqnConfig { batch_size: 6, ..DqnConfig::preset(Preset::Paper) },
        (0, false),
        ToyGame::Catch,
    );
}

#[test]
fn the_host_learner_matches_autodiff_with_double_dqn_dueling_and_frame_differences() {
    let dqn = DqnConfig {
        batch_size: 5,
        double_dqn: true,
        grad_clip_norm: Some(0.5),
        target_update: TargetUpdate::Hard { every: 2 },
        ..DqnConfig::preset(Preset::Nature)
    };
    let net = QNetworkConfig::new()
        .with_dueling(true)
        .with_frame_difference(true)
        .with_channels([8, 16, 16])
        .with_hidden(32);
    learners_agree(net, dqn, (0, false), ToyGame::Shoot);
}

#[test]
fn the_host_learner_matches_autodiff_with_frozen_parts() {
    let dqn = DqnConfig { batch_size: 4, ..DqnConfig::preset(Preset::Paper) };
    learners_agree(QNetworkConfig::new().with_hidden(64), dqn.clone(), (2, false), ToyGame::Dodge);
    learners_agree(QNetworkConfig::new().with_hidden(64), dqn, (1, true), ToyGame::Dodge);
}

/// The fused host Adam(W) against burn's AdamW (same betas, epsilon, decay, AMSGrad) over
/// three steps on the same gradients.
fn fused_adam_matches_burn(weight_decay: f32, amsgrad: bool) {
    use burn::optim::{AdamWConfig, GradientsParams};
    use burn::prelude::*;
    let device = Device::flex().autodiff();
    let cfg = QNetworkConfig::new().with_channels([8, 16, 16]).with_hidden(32);
    let start = uga::agent::init_network(&cfg, &Device::flex(), Some(3));
    let dqn = DqnConfig {
        learning_rate: 1e-3,
        adam_eps: 1e-8,
        weight_decay,
        amsgrad,
        grad_clip_value: None,
        grad_clip_norm: None,
        ..DqnConfig::preset(Preset::Paper)
    };
    let mut burn_adam = AdamWConfig::new()
        .with_epsilon(1e-8)
        .with_weight_decay(weight_decay)
        .with_amsgrad(amsgrad)
        .init();
    let mut ours = uga::agent::optim::Adam::default();
    let (mut a, mut b) = (start.clone(), start);
    for step in 0..3 {
        let x: Vec<f32> =
            (0..2 * 4 * 84 * 84).map(|i| ((i * 31 + step * 7) % 97) as f32 / 97.0).collect();
        let loss = |net: &uga::model::QNetwork| {
            let q = net.forward(Tensor::<4>::from_data(
                TensorData::new(x.clone(), [2, 4, 84, 84]),
                &device,
            ));
            (q.clone() * q).sum()
        };
        let ga = loss(&a).backward();
        a = ours.step(a, &ga, &dqn).0;
        let gb = loss(&b).backward();
        let gp = GradientsParams::from_grads(gb, &b);
        b = burn_adam.step(dqn.learning_rate as f64, b, gp);
    }
    let (k, d) = common::max_abs_diff(&params::collect(&a), &params::collect(&b));
    assert!(d < 0.02 * dqn.learning_rate, "`{k}` differs from burn's AdamW by {d}");
}

#[test]
fn the_fused_adam_matches_burns_adamw() {
    fused_adam_matches_burn(0.0, false);
    fused_adam_matches_burn(0.01, true);
}

/// Elastic weight consolidation on both learners (common::ewc_learners_agree), and anchors
/// that survive a checkpoint.
#[test]
fn both_learners_estimate_the_same_fisher_and_take_the_same_penalized_steps() {
    let device = uga::agent::device("flex").unwrap();
    let host = common::ewc_learners_agree(&device);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ewc.safetensors");
    checkpoint::save(&host, serde_json::Value::Null, &path).unwrap();
    let back = Checkpoint::read(&path).unwrap().restore(&device).unwrap();
    let (a, b) = (&host.anchors().by_path, &back.anchors().by_path);
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "anchored paths");
    for (path, x) in a {
        let y = &b[path];
        assert!(x.fisher == y.fisher && x.weighted == y.weighted, "`{path}` restored exactly");
        assert_eq!(x.constant, y.constant, "`{path}` constant");
    }
}

/// An evaluation episode cut by the frame cap says so (its score is only a lower bound), and
/// one the game ends does not: ToyCatch lasts 180-270 agent steps of 4 frames.
#[test]
fn evaluation_episodes_cut_by_the_frame_cap_are_marked_truncated() {
    let device = uga::agent::device("flex").unwrap();
    let spec = ToyGame::Catch.spec();
    let network = QNetworkConfig::new().with_num_actions(spec.actions.len());
    let mut agent = Agent::new(network, small_dqn(), &device, 8);
    let capped = EnvConfig {
        num_envs: 2,
        max_episode_frames: 100,
        repeat_action_probability: 0.0,
        ..Default::default()
    };
    let cut = uga::evaluation::evaluate(&mut agent, &spec, &capped, 4, 1.0, 3).unwrap();
    assert_eq!(cut.truncated, vec![true; 4], "lengths {:?}", cut.lengths);
    assert!(cut.lengths.iter().all(|&f| (100..104).contains(&f)), "{:?}", cut.lengths);
    let ends = cut.episode_ends(4);
    assert!(ends.iter().all(|e| e.truncated));
    let whole = EnvConfig { max_episode_frames: 4000, ..capped };
    let full = uga::evaluation::evaluate(&mut agent, &spec, &whole, 4, 1.0, 3).unwrap();
    assert_eq!(full.truncated, vec![false; 4], "lengths {:?}", full.lengths);
    assert!(full.episode_ends(4).iter().all(|e| !e.truncated));
}

/// Acting over more environments than one forward pass takes (in chunks, so acting memory
/// stays bounded) gives each environment the Q-values it gets alone.
#[test]
fn acting_over_many_environments_matches_acting_one_by_one() {
    let device = uga::agent::device("flex").unwrap();
    let agent = Agent::new(QNetworkConfig::new(), small_dqn(), &device, 9);
    let n = uga::agent::ACT_CHUNK + 9;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let obs: Vec<u8> = (0..n * OBS_BYTES).map(|_| rng.random::<u8>()).collect();
    let all = agent.q_values(&obs);
    let actions = all.len() / n;
    assert_eq!(all.len(), n * actions);
    for i in [0, 1, uga::agent::ACT_CHUNK - 1, uga::agent::ACT_CHUNK, n - 1] {
        let alone = agent.q_values(&obs[i * OBS_BYTES..(i + 1) * OBS_BYTES]);
        for (a, b) in all[i * actions..(i + 1) * actions].iter().zip(&alone) {
            assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "env {i}: {a} vs {b}");
        }
    }
}
