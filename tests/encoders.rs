//! Encoders as a seam: IMPALA's residual encoder, the second one, names its parts by path,
//! trains on Burn's autodiff learner or on oneDNN (the CPU's default for it), freezes by
//! layer, round-trips through checkpoints and exports; a toy curriculum trains it and
//! transfers it.

mod common;

use uga::agent::{Agent, DqnConfig, GameHead, LearnerKind, Preset, Replay};
use uga::checkpoint::{self, Checkpoint};
use uga::env::{OBS_BYTES, toy::ToyGame};
use uga::model::{EncoderKind, QNetworkConfig, params};

use common::Toy;

fn impala() -> QNetworkConfig {
    QNetworkConfig::new()
        .with_encoder(Some(EncoderKind::Impala))
        .with_channels(EncoderKind::Impala.default_channels())
}

fn replay_of(game: ToyGame) -> Replay {
    common::toy_replay(game, 1000, false, 40).0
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
        let s = agent.update(&replay.sample(8, 0.4, &mut rng).unwrap(), &heads);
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
    // Restored, it continues on the CPU's default for IMPALA: oneDNN where it loads.
    let back = Checkpoint::read(&path).unwrap().restore(&device).unwrap();
    assert!(
        matches!(back.learner(), LearnerKind::Onednn(_) | LearnerKind::Autodiff),
        "{:?}",
        back.learner()
    );
    assert_eq!(back.frozen_conv_layers, 1);
    assert_eq!(back.online_params(), after);
    let obs = vec![7u8; 2 * OBS_BYTES];
    let (qa, qb) = (agent.q_values(&obs), back.q_values(&obs));
    let scale = qa.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for (a, b) in qa.iter().zip(&qb) {
        assert!((a - b).abs() <= 1e-4 * scale, "Q {b} restored against {a}");
    }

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

/// IMPALA through a curriculum: trained on ToyCatch, then carried to ToyDodge with its first
/// two stages frozen and a fresh head, on the CPU's default learner for it (oneDNN). Small
/// channels keep it to seconds here: the full-size encoder's update is 8-12x the host Nature
/// update (docs/performance.md).
fn transfer() -> String {
    Toy::new("impala_transfer")
        .top("seed", "4")
        .agent("batch_size", "8")
        .agent("learning_starts", "200")
        .agent("target_update", "{ kind = \"hard\", every = 20 }")
        .tables("[network]\nencoder = \"impala\"\nchannels = [4, 8, 8]\n")
        .stage("catch", &["ToyCatch"], "steps = 800")
        .stage("dodge", &["ToyDodge"], "steps = 400")
        .tables("init = { from = \"previous\", encoder = \"load+freeze\", freeze_layers = 2, head = \"fresh\" }\n")
        .tables("[evaluate]\ngames = [\"ToyShoot\"]\nepisodes = 2\n")
        .toml()
}

#[test]
fn a_curriculum_trains_impala_and_transfers_it_with_frozen_stages() {
    use std::sync::atomic::AtomicBool;
    use uga::curriculum;
    use uga::run_dir::RunDir;
    use uga::train;
    let dir = tempfile::tempdir().unwrap();
    let plan = curriculum::parse(&transfer(), std::path::Path::new("impala.toml"), 1.0).unwrap();
    assert_eq!(plan.network.encoder_kind(), EncoderKind::Impala);
    assert_eq!(plan.stages[1].freeze_layers, 2);
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let summary = train::train(&plan, &rd, &mut train::Quiet, &AtomicBool::new(false)).unwrap();
    let first = Checkpoint::read(&summary.stage_checkpoints[0]).unwrap().online();
    let second = Checkpoint::read(&summary.stage_checkpoints[1]).unwrap().online();
    // The weights stage one started from: the trainer seeds stage i's network with
    // seed x 1000 + i.
    let device = uga::agent::device("flex").unwrap();
    let start = uga::agent::init_network(&plan.network, &device, Some(plan.seed * 1000));
    let fresh = params::collect(&start);
    for (path, t) in &second {
        let frozen = params::under(path, "encoder.stage1") || params::under(path, "encoder.stage2");
        if frozen {
            assert_eq!(t, &first[path], "{path} was frozen");
        } else {
            assert_ne!(t, &first[path], "{path} trained on ToyDodge");
        }
        // Stage one trained every parameter away from its initialisation.
        assert_ne!(first[path].data, fresh[path].data, "{path} trained on ToyCatch");
    }
    let records = uga::run_dir::read_log(&rd.path.join("episodes.jsonl")).unwrap();
    let losses: Vec<f32> = records.iter().filter_map(|r| r.mean_loss).collect();
    assert!(!losses.is_empty() && losses.iter().all(|l| l.is_finite()), "{losses:?}");
    assert_eq!(summary.zero_shot[0].episodes, 2);
}
