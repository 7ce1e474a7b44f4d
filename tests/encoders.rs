//! Encoders as a seam: IMPALA's residual encoder, the second one, names its parts by path,
//! trains on Burn's autodiff learner on the CPU, freezes by layer, round-trips through
//! checkpoints and exports; a toy curriculum trains it and transfers it.

use uga::agent::{Agent, DqnConfig, GameHead, LearnerKind, Preset, Replay};
use uga::checkpoint::{self, Checkpoint};
use uga::env::{self, EnvConfig, OBS_BYTES, toy::ToyGame};
use uga::model::{EncoderKind, QNetworkConfig, params};

fn impala() -> QNetworkConfig {
    QNetworkConfig::new()
        .with_encoder(Some(EncoderKind::Impala))
        .with_channels(EncoderKind::Impala.default_channels())
}

fn replay_of(game: ToyGame) -> Replay {
    let spec = game.spec();
    let mut e = env::make(&spec, &EnvConfig { num_envs: 4, ..Default::default() }).unwrap();
    let obs = e.reset(0).unwrap().to_vec();
    let mut r = Replay::new(1000, &[0; 4], false, 0.6, 0.99, 1);
    for (i, o) in obs.chunks_exact(OBS_BYTES).enumerate() {
        r.push_start(i, o);
    }
    for t in 0..40u32 {
        let a: Vec<u32> = (0..4).map(|i| (t + i) % 6).collect();
        let s = e.step(&a).unwrap();
        for (i, o) in s.obs.chunks_exact(OBS_BYTES).enumerate() {
            let action = spec.actions.canonical(a[i] as usize);
            if s.reset[i] {
                r.push_start(i, o)
            } else {
                r.push_step(i, o, action, s.rewards[i], s.terminated[i])
            }
        }
    }
    r
}

#[test]
fn impala_names_its_parts_and_counts_its_parameters() {
    let device = uga::agent::device("flex").unwrap();
    let net = impala();
    let shapes = params::shapes(&uga::agent::init_network(&net, &device, Some(0)));
    for path in [
        "encoder.stage1.conv.weight",
        "encoder.stage1.res1.conv1.weight",
        "encoder.stage3.res2.conv2.bias",
        "head.fc.weight",
    ] {
        assert!(shapes.contains_key(path), "{path} in {:?}", shapes.keys().collect::<Vec<_>>());
    }
    assert_eq!(shapes["encoder.stage1.conv.weight"], [16, 4, 3, 3]);
    assert_eq!(shapes["head.fc.weight"], [32 * 11 * 11, 512], "84 -> 42 -> 21 -> 11");
    let total: usize = shapes.values().map(|s| s.iter().product::<usize>()).sum();
    assert_eq!(total, net.num_params());
    // The Nature CNN's paths are as they were (checkpoints written before the seam load).
    let nature = params::shapes(&uga::agent::init_network(&QNetworkConfig::new(), &device, None));
    assert_eq!(nature["encoder.conv1.weight"], [32, 4, 8, 8]);
    assert_eq!(nature.len(), 10);
}

#[test]
fn impala_trains_on_autodiff_freezes_by_stage_and_round_trips() {
    let device = uga::agent::device("flex").unwrap();
    let dqn = DqnConfig { batch_size: 8, ..DqnConfig::preset(Preset::Paper) };
    // Asked for the host learner, a network it does not run trains on autodiff.
    let mut agent = Agent::with_learner(impala(), dqn, &device, 1, LearnerKind::Host);
    assert_eq!(agent.learner(), LearnerKind::Autodiff);
    agent.freeze(1, false);
    let before = agent.online_params();
    let replay = replay_of(ToyGame::Catch);
    let heads = [GameHead::new(&ToyGame::Catch.spec(), 18).unwrap()];
    let mut rng = rand_pcg::Pcg64::new(1, 1);
    for _ in 0..3 {
        let s = agent.update(replay.sample(8, 0.4, &mut rng).unwrap(), &heads);
        assert!(s.loss.is_finite());
    }
    let after = agent.online_params();
    for (path, t) in &after {
        let moved = t.data != before[path].data;
        assert_eq!(moved, !params::under(path, "encoder.stage1"), "{path}");
    }

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("impala.safetensors");
    checkpoint::save(&agent, serde_json::Value::Null, &path).unwrap();
    let back = Checkpoint::read(&path).unwrap().restore(&device).unwrap();
    assert_eq!(back.frozen_conv_layers, 1);
    assert_eq!(back.online_params(), after);
    let obs = vec![7u8; 2 * OBS_BYTES];
    assert_eq!(back.q_values(&obs), agent.q_values(&obs));

    // Export writes the encoder under its own names; import reads them back for IMPALA.
    let out = dir.path().join("encoder.safetensors");
    checkpoint::export_encoder(&path, &out).unwrap();
    let imported = checkpoint::import_encoder(&out, EncoderKind::Impala).unwrap();
    let encoder: Vec<&String> = after.keys().filter(|k| k.starts_with("encoder.")).collect();
    assert_eq!(imported.keys().collect::<Vec<_>>(), encoder);
    assert_eq!(
        imported["encoder.stage2.res1.conv2.weight"],
        after["encoder.stage2.res1.conv2.weight"]
    );
}
