//! The GPU path on a real Burn GPU backend: wgpu, run in CI on Mesa's lavapipe (a Vulkan driver
//! on the CPU, `scripts/lavapipe.sh`). Burn's autodiff learner on the wgpu device computes what
//! the host learner computes on the CPU, a toy curriculum trains there end to end, and its
//! checkpoint plays the same on both devices. Built only with `--features wgpu`:
//! `cargo test --profile gpu-test --features wgpu --test wgpu` (with `VK_ICD_FILENAMES` naming
//! lavapipe's ICD where the machine lists other drivers, as .ci/run does).
#![cfg(feature = "wgpu")]

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;

use common::Toy;
use uga::agent::{Agent, DqnConfig, GameHead, LearnerKind, Preset, Replay};
use uga::checkpoint::Checkpoint;
use uga::env::{EnvConfig, toy::ToyGame};
use uga::model::QNetworkConfig;
use uga::run_dir::RunDir;
use uga::train;

fn wgpu() -> burn::prelude::Device {
    uga::agent::device("wgpu").expect("this build has the wgpu device")
}

/// A few hundred real ToyCatch transitions, and the last observations of its 4 envs.
fn filled_replay() -> (Replay, Vec<u8>) {
    common::toy_replay(ToyGame::Catch, 2000, true, 60)
}

fn close(x: f32, y: f32, rel: f32, floor: f32) -> bool {
    (x - y).abs() <= rel * y.abs().max(floor)
}

#[test]
fn the_autodiff_learner_on_wgpu_matches_the_host_learner() {
    // The paper's update: AdamW + AMSGrad, gradient clipping, soft target, prioritized weights.
    let dqn = DqnConfig { batch_size: 8, ..DqnConfig::preset(Preset::Paper) };
    let net = QNetworkConfig::new().with_hidden(64);
    let cpu = uga::agent::device("flex").unwrap();
    let mut host = Agent::with_learner(net.clone(), dqn.clone(), &cpu, 11, LearnerKind::Host);
    let mut gpu = Agent::with_learner(net, dqn, &wgpu(), 11, LearnerKind::Autodiff);
    assert_eq!(gpu.learner(), LearnerKind::Autodiff);
    gpu.set_params(host.online_params(), host.target_params());
    assert!(gpu.online_params() == host.online_params(), "the same weights on both devices");
    let (replay, obs) = filled_replay();
    let heads = [GameHead::new(&ToyGame::Catch.spec(), host.num_actions()).unwrap()];
    let (qh, qg) = (host.q_values(&obs), gpu.q_values(&obs));
    for (x, y) in qh.iter().zip(&qg) {
        assert!(close(*y, *x, 1e-4, 1e-2), "Q before training: wgpu {y} vs host {x}");
    }
    let mut rng = rand_pcg::Pcg64::new(3, 3);
    for step in 0..4 {
        let b = replay.sample(8, 0.4, &mut rng).unwrap();
        let (sh, sg) = (host.update(&b, &heads), gpu.update(&b, &heads));
        assert!(
            close(sg.loss, sh.loss, 1e-4, 1e-3),
            "step {step}: loss {} vs {}",
            sg.loss,
            sh.loss
        );
        assert!(
            close(sg.grad_norm, sh.grad_norm, 1e-3, 1e-3),
            "step {step}: gradient norm {} vs {}",
            sg.grad_norm,
            sh.grad_norm
        );
        for (x, y) in sh.td_errors.iter().zip(&sg.td_errors) {
            assert!(close(*y, *x, 1e-3, 1e-2), "step {step}: TD error {y} vs {x}");
        }
    }
    // Adam scales each step by the gradient's own size: a weight whose gradient is rounding
    // noise may step by up to the learning rate either way.
    let tolerance = 0.05 * host.dqn.learning_rate;
    let (k, d) = common::max_abs_diff(&gpu.online_params(), &host.online_params());
    assert!(d < tolerance, "online `{k}` differs by {d}");
    let (k, d) = common::max_abs_diff(&gpu.target_params(), &host.target_params());
    assert!(d < tolerance, "target `{k}` differs by {d}");
    let (qh, qg) = (host.q_values(&obs), gpu.q_values(&obs));
    for (x, y) in qh.iter().zip(&qg) {
        assert!(close(*y, *x, 1e-3, 1e-2), "Q after training: wgpu {y} vs host {x}");
    }
}

/// EWC's penalty computed on the wgpu device (no weights copied to the host per update).
#[test]
fn elastic_weight_consolidation_on_wgpu_matches_the_host_learner() {
    common::ewc_learners_agree(&wgpu());
}

/// Without a graphics adapter (no Vulkan driver, no OpenGL), choosing the wgpu device is one line
/// and exit 2 before any work, not a panic.
#[test]
fn no_graphics_adapter_is_one_line_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let text = Toy::new("no_adapter")
        .top("device", "\"wgpu\"")
        .stage("catch", &["ToyCatch"], "steps = 100")
        .toml();
    let file = common::write_curriculum(dir.path(), "no_adapter", &text);
    let out = common::uga()
        .arg("check")
        .arg(&file)
        // No Vulkan driver, and no EGL vendor for the OpenGL fallback (Mesa's llvmpipe).
        .env("VK_ICD_FILENAMES", dir.path().join("no-driver.json"))
        .env("__EGL_VENDOR_LIBRARY_FILENAMES", dir.path().join("no-vendor.json"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("device `wgpu`") && stderr.contains("lavapipe"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn a_curriculum_trains_on_wgpu_and_its_checkpoint_plays_the_same_on_the_cpu() {
    let text = Toy::new("wgpu_catch")
        .top("seed", "3")
        .top("device", "\"wgpu\"")
        .agent("learning_starts", "100")
        .env("num_envs", "2")
        .stage("catch", &["ToyCatch"], "steps = 400")
        // A narrow network: lavapipe runs the Nature CNN's full width at 3 agent steps/s on 2
        // cores (400 steps, 2 minutes), this one at 20; the path through the device is the same.
        .tables("[network]\nchannels = [8, 16, 16]\nhidden = 64\n")
        .toml();
    let plan = uga::curriculum::parse(&text, Path::new("wgpu.toml"), 1.0).unwrap();
    assert_eq!(plan.device, "wgpu");
    let dir = tempfile::tempdir().unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let summary = train::train(&plan, &rd, &mut train::Quiet, &AtomicBool::new(false)).unwrap();
    let log = uga::run_dir::read_log(&rd.episodes_log()).unwrap();
    assert!(log.iter().any(|r| r.mean_loss.is_some_and(f32::is_finite)), "it learned: {log:?}");

    let ck = Checkpoint::read(&summary.stage_checkpoints[0]).unwrap();
    let on_gpu = ck.restore(&wgpu()).unwrap();
    let on_cpu = ck.restore(&uga::agent::device("flex").unwrap()).unwrap();
    assert_eq!(on_cpu.online_params(), on_gpu.online_params(), "one checkpoint, one network");
    let (_, obs) = filled_replay();
    let (qc, qg) = (on_cpu.q_values(&obs), on_gpu.q_values(&obs));
    for (x, y) in qc.iter().zip(&qg) {
        assert!(close(*y, *x, 1e-4, 1e-2), "Q: wgpu {y} vs cpu {x}");
    }
    // The CPU build's evaluation plays it.
    let mut agent = on_cpu;
    let spec = ToyGame::Catch.spec();
    let config = EnvConfig { num_envs: 2, ..EnvConfig::defaults_for(std::slice::from_ref(&spec)) };
    let r = uga::evaluation::evaluate(&mut agent, &spec, &config, 2, 0.05, 0).unwrap();
    assert_eq!(r.episodes, 2);
}
