//! Learning is shown on a toy game in about a minute: DQN on ToyCatch (10 falling objects,
//! +1 a catch, -1 a miss) from pixels, 6,400 agent steps (8 envs, batch 16, one update per 8
//! steps, 3-step double DQN). Random play scores about -6; the trained greedy agent must beat
//! it by at least 4 points over 16 episodes (measured on the 2-core dev machine: trained
//! 7.12 +- 2.23 against random -5.88 +- 3.28, 35-75 s).

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;

use uga::curriculum;
use uga::evaluation::evaluate;
use uga::run_dir::RunDir;
use uga::train;

#[test]
fn dqn_learns_toy_catch_well_above_random() {
    let dir = tempfile::tempdir().unwrap();
    let plan =
        curriculum::parse(&common::toy_catch_learning(""), Path::new("learn_catch.toml"), 1.0)
            .unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let summary = train::train(&plan, &rd, &mut train::Quiet, &AtomicBool::new(false)).unwrap();
    let ck = uga::checkpoint::Checkpoint::read(&summary.stage_checkpoints[0]).unwrap();
    let mut agent = ck.restore(&uga::agent::device("flex").unwrap()).unwrap();
    let spec = uga::env::toy::ToyGame::Catch.spec();
    let env = plan.stages[0].env.clone();
    let trained = evaluate(&mut agent, &spec, &env, 16, 0.0, 99).unwrap();
    let random = evaluate(&mut agent, &spec, &env, 16, 1.0, 99).unwrap();
    eprintln!(
        "trained {:.2} +- {:.2}, random {:.2} +- {:.2}",
        trained.mean, trained.std, random.mean, random.std
    );
    assert!(random.mean < -3.0, "random play should lose most objects: {}", random.mean);
    assert!(
        trained.mean > random.mean + 4.0,
        "trained {:.2} vs random {:.2}",
        trained.mean,
        random.mean
    );
}
