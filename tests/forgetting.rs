//! Rehearsal and elastic weight consolidation against forgetting, measured as users measure it:
//! the toy sequential curricula (`curricula/toy_sequential{,_rehearsal,_ewc}.toml`) on ToyDodge
//! then ToyShoot, every game evaluated after every stage, over two seeds at equal budget. The
//! first game's forgetting (its score after its own stage minus its final score) must fall with
//! either remedy by a margin.
//!
//! ToyDodge is the first game here, not ToyCatch: ToyCatch's objects and ToyDodge's rocks look
//! the same, so one network cannot both catch and dodge them; no remedy undoes that conflict
//! (docs/curricula.md has the numbers).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use uga::curriculum::{self, run};

const GAMES: &str = r#"stage.*.games=["ToyDodge","ToyShoot"]"#;
const SCALE: f64 = 0.75;
const SEEDS: [u64; 2] = [0, 1];

/// ToyDodge's forgetting in one run of `file` under `seed`.
fn forgetting(file: &str, seed: u64) -> f64 {
    let mut plan =
        curriculum::load_with(Path::new(file), SCALE, &[GAMES.to_string()]).expect("a curriculum");
    plan.seed = seed;
    let dir = tempfile::tempdir().unwrap();
    let rd = run::RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    run::train(&plan, &rd, &mut run::Quiet, &AtomicBool::new(false)).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rd.path.join("cl_metrics.json")).unwrap())
            .unwrap();
    let dodge = &json["metrics"]["games"][0];
    assert_eq!(dodge["game"], "ToyDodge");
    let after = dodge["after_own_training"].as_f64().unwrap();
    assert!(after > 5.0, "{file} seed {seed}: ToyDodge is learned first ({after})");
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
