//! Rehearsal and elastic weight consolidation against forgetting, measured as users measure it:
//! the toy sequential curricula (`curricula/toy_sequential{,_rehearsal,_ewc}.toml`) on ToyDodge
//! then ToyShoot, every game evaluated after every stage, over five seeds at equal budget. The
//! first game's forgetting (its score after its own stage minus its final score) must fall with
//! either remedy by a margin.
//!
//! The runs narrow the files' Nature CNN (channels [16, 32, 32], a 256-unit hidden layer: about
//! a third of its arithmetic) to afford seeds: the margins over two seeds of the full network
//! were thin (plain 4.03 against the bar of 3.0, AMD EPYC). Measured narrow on the 2-core AMD
//! EPYC, ToyDodge's forgetting by seed 0-5, plain / rehearsal / EWC: 8.19 / 6.12 / 3.19,
//! 1.62 / -2.25 / -3.81, 4.31 / 0.88 / 5.62, 1.00 / -0.12 / -1.56, 12.81 / 0.25 / -1.06,
//! 6.81 / -0.81 / -0.69; the means over seeds 0-4: 5.59 / 0.98 / 0.48. Two seeds narrow took
//! 109-118 s and two at full width 330 s (release builds, the three curricula at once), so five
//! narrow seeds cost about 0.85x what two full-width seeds did.
//!
//! ToyDodge is the first game here, not ToyCatch: ToyCatch's objects and ToyDodge's rocks look
//! the same, so one network cannot both catch and dodge them; no remedy undoes that conflict
//! (docs/curricula.md has the numbers).

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;

use uga::curriculum;
use uga::run_dir::RunDir;
use uga::train;

use common::Toy;

/// The two games, and the narrowed network.
const OVERRIDES: [&str; 3] = [
    r#"stage.*.games=["ToyDodge","ToyShoot"]"#,
    "network.channels=[16,32,32]",
    "network.hidden=256",
];
const SCALE: f64 = 0.75;
const SEEDS: [u64; 5] = [0, 1, 2, 3, 4];

/// ToyDodge's forgetting in one run of `file` under `seed`.
fn forgetting(file: &str, seed: u64) -> f64 {
    let overrides = OVERRIDES.map(String::from);
    let mut plan = curriculum::load_with(Path::new(file), SCALE, &overrides).expect("a curriculum");
    plan.seed = seed;
    assert_eq!((plan.network.channels, plan.network.hidden), ([16, 32, 32], 256));
    let dir = tempfile::tempdir().unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    train::train(&plan, &rd, &mut train::Quiet, &AtomicBool::new(false)).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rd.path.join("cl_metrics.json")).unwrap())
            .unwrap();
    let dodge = &json["metrics"]["games"][0];
    assert_eq!(dodge["game"], "ToyDodge");
    let after = dodge["after_own_training"].as_f64().unwrap();
    assert!(after > 5.0, "{file} seed {seed}: ToyDodge is learned first ({after})");
    // With EWC, every training episode after the first stage logs the penalty it trains
    // under, and none before (nothing is anchored yet).
    let ewc = plan.stages[0].dqn.ewc.is_some();
    let records = uga::run_dir::read_log(&rd.path.join("episodes.jsonl")).unwrap();
    let train: Vec<_> = records.iter().filter(|r| r.kind == "train").collect();
    for r in &train {
        let anchored = ewc && r.stage != plan.stages[0].name;
        assert_eq!(r.ewc_penalty.is_some(), anchored, "{file}: {} episode {}", r.stage, r.episode);
    }
    if ewc {
        assert!(train.iter().filter_map(|r| r.ewc_penalty).any(|p| p > 0.0 && p.is_finite()));
    }
    dodge["forgetting"].as_f64().unwrap()
}

fn mean_forgetting(file: &str) -> f64 {
    SEEDS.iter().map(|&s| forgetting(file, s)).sum::<f64>() / SEEDS.len() as f64
}

#[test]
fn rehearsal_and_ewc_each_forget_less_than_plain_sequential_training() {
    let [plain, rehearsal, ewc] = std::thread::scope(|s| {
        let runs = [
            "curricula/toy_sequential.toml",
            "curricula/toy_sequential_rehearsal.toml",
            "curricula/toy_sequential_ewc.toml",
        ]
        .map(|file| s.spawn(move || mean_forgetting(file)));
        runs.map(|r| r.join().unwrap())
    });
    eprintln!(
        "ToyDodge forgetting over {SEEDS:?}: plain {plain:.2}, rehearsal {rehearsal:.2}, EWC {ewc:.2}"
    );
    assert!(plain > 3.0, "plain sequential training forgets ToyDodge ({plain})");
    assert!(rehearsal < plain - 2.0, "rehearsal forgets less: {rehearsal} vs {plain}");
    assert!(ewc < plain - 2.0, "EWC forgets less: {ewc} vs {plain}");
}

/// ToyDodge, then ToyShoot from it with EWC and rehearsal both on.
fn both() -> String {
    Toy::new("both")
        .top("seed", "3")
        .agent("epsilon_decay_steps", "300")
        .agent("ewc", "{ lambda = 1e6, fisher_batches = 4 }")
        .stage("dodge", &["ToyDodge"], "steps = 400")
        .stage("shoot", &["ToyShoot"], "steps = 800")
        .tables("init = { from = \"previous\", encoder = \"load\", head = \"load\" }\nrehearse = { share = 0.25, capacity = 200 }\n")
        .toml()
}

/// Stops the run a little way into its second stage and keeps the notices.
struct StopInSecondStage<'a> {
    stop: &'a AtomicBool,
    notices: Vec<String>,
}

impl train::Observer for StopInSecondStage<'_> {
    fn progress(&mut self, p: &train::Progress) {
        if p.stage == 1 && p.steps > 200 {
            self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
    fn notice(&mut self, message: &str) {
        self.notices.push(message.to_string());
    }
}

#[test]
fn an_interrupted_stage_resumes_with_its_kept_memories_and_anchors() {
    let plan = curriculum::parse(&both(), Path::new("both.toml"), 1.0).unwrap();
    let rehearse = plan.stages[1].rehearse.as_ref().expect("the second stage rehearses");
    assert_eq!((rehearse.games[0].label.as_str(), rehearse.batch), ("ToyDodge", 4));
    let dir = tempfile::tempdir().unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let stop = AtomicBool::new(false);
    let mut first = StopInSecondStage { stop: &stop, notices: Vec::new() };
    let err = train::train(&plan, &rd, &mut first, &stop).unwrap_err();
    assert!(matches!(err, uga::Error::Interrupted), "{err}");
    let kept = rd.path.join("rehearsal/stage-1-ToyDodge.replay");
    assert!(kept.exists(), "the first stage kept ToyDodge's memory");
    let stage1 = uga::checkpoint::Checkpoint::read(&rd.stage_checkpoint(0)).unwrap();
    assert!(!stage1.ewc_anchors().by_path.is_empty(), "the first stage anchored its weights");
    let paused = uga::checkpoint::Checkpoint::read(&rd.path.join("in-progress.safetensors"));
    assert!(paused.unwrap().ewc_anchors() == stage1.ewc_anchors(), "anchors kept mid-stage");
    let calm = AtomicBool::new(false);
    let mut second = StopInSecondStage { stop: &AtomicBool::new(false), notices: Vec::new() };
    train::resume(&rd, &mut second, &calm).unwrap();
    assert!(uga::run_dir::is_finished(&rd.path));
    for notices in [&first.notices, &second.notices] {
        assert!(notices.iter().any(|n| n.starts_with("rehearsing ToyDodge")), "{notices:?}");
    }
    let end = uga::checkpoint::Checkpoint::read(&rd.stage_checkpoint(1)).unwrap().ewc_anchors();
    let start = stage1.ewc_anchors();
    let path = "encoder.conv1.weight";
    let (a, b) = (&end.by_path[path].fisher, &start.by_path[path].fisher);
    assert!(a.iter().zip(b).all(|(x, y)| x >= y), "plain EWC adds the second stage's Fisher");
    assert!(a.iter().zip(b).any(|(x, y)| x > y));
}
