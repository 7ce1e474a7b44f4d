//! Transfer on the toy family beats scratch at equal budget: an encoder learned on ToyDodge and
//! ToyShoot, under a fresh head, learns ToyCatch faster than a network from scratch
//! (`curricula/toy_transfer.toml`, 3,200 ToyCatch steps each). Measured on the 2-core dev
//! machine, greedy over 32 episodes with this test's seed: scratch -4.19 +- 2.75, transferred
//! encoder -0.50 +- 3.24 (margin 3.7, about 5 standard errors; 94 s with the host learner); on
//! the 2-core AMD EPYC of 2026-12-22, -4.56 +- 2.30 against -0.69 +- 2.53 (margin 3.9). With
//! `uga eval`'s seed: -3.9 +- 2.2 against -0.8 +- 3.0, and keeping the source head as well gave
//! -7.8 +- 2.0, since ToyDodge's head learned to avoid what ToyCatch must catch. The test asks
//! for a margin of 1.5, and leaves out the file's fourth stage (that kept head): the scores are
//! the same without it, in 0.84x the time (3 pairs of runs, AMD EPYC: 35.7 against 42.0 s).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use uga::curriculum;
use uga::evaluation::evaluate;
use uga::run_dir::RunDir;
use uga::train;

#[test]
fn a_transferred_encoder_beats_scratch_at_equal_budget() {
    let mut plan = curriculum::load(Path::new("curricula/toy_transfer.toml"), 1.0).unwrap();
    let names: Vec<&str> = plan.stages.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["source", "catch_scratch", "catch_encoder", "catch_encoder_head"]);
    assert_eq!(plan.stages[1].budget, plan.stages[2].budget, "equal budgets");
    // The kept-head stage: for users to look at, unasserted (the header has its score).
    plan.stages.truncate(3);
    let dir = tempfile::tempdir().unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let summary = train::train(&plan, &rd, &mut train::Quiet, &AtomicBool::new(false)).unwrap();
    let device = uga::agent::device("flex").unwrap();
    let catch = uga::env::toy::ToyGame::Catch.spec();
    let score = |stage: usize| {
        let mut agent = uga::checkpoint::Checkpoint::read(&summary.stage_checkpoints[stage])
            .unwrap()
            .restore(&device)
            .unwrap();
        evaluate(&mut agent, &catch, &plan.stages[stage].env, 32, 0.0, 1234).unwrap()
    };
    let (scratch, transfer) = (score(1), score(2));
    eprintln!(
        "scratch {:.2} +- {:.2}, transferred encoder {:.2} +- {:.2}",
        scratch.mean, scratch.std, transfer.mean, transfer.std
    );
    assert!(
        transfer.mean > scratch.mean + 1.5,
        "transfer {:.2} vs scratch {:.2}",
        transfer.mean,
        scratch.mean
    );
    // The report measures the same against the scratch curve.
    let report = std::fs::read_to_string(rd.path.join("report.md")).unwrap();
    assert!(report.contains("| ToyCatch | run / catch_encoder | catch_scratch |"), "{report}");
}
