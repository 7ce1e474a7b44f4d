//! `uga results` on a toy study whose transfers load alike from two sources, and one source in
//! two ways: each such two are held against each other, seed by seed, beside each one against
//! scratch.

mod common;

use common::{Toy, uga, write_curriculum};

/// ToyShoot and ToyDodge from scratch, then ToyCatch from scratch, under each one's frozen
/// encoder, and under ToyDodge's fine-tuned: one pair of stages loads alike from two sources,
/// one loads ToyDodge's encoder in two ways. ToyCatch's stages are long enough for each of
/// the two environments to end an episode, so that they have training curves.
fn curriculum() -> String {
    let init = |from: &str, encoder: &str| {
        format!("init = {{ from = \"stage:{from}\", encoder = \"{encoder}\", head = \"fresh\" }}\n")
    };
    Toy::new("two_sources")
        .top("seed", "1")
        .top("eval_episodes", "2")
        .env("num_envs", "2")
        .stage("shoot", &["ToyShoot"], "steps = 300")
        .stage("dodge", &["ToyDodge"], "steps = 300")
        .stage("catch_scratch", &["ToyCatch"], "steps = 600")
        .stage("catch_from_shoot", &["ToyCatch"], "steps = 600")
        .tables(&init("shoot", "load+freeze"))
        .stage("catch_from_dodge", &["ToyCatch"], "steps = 600")
        .tables(&init("dodge", "load+freeze"))
        .stage("catch_from_dodge_tuned", &["ToyCatch"], "steps = 600")
        .tables(&init("dodge", "load"))
        .toml()
}

/// `uga ARGS`, which must succeed.
fn run(args: &[&str]) {
    let out = uga().args(args).output().unwrap();
    assert!(out.status.success(), "uga {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn transfers_from_two_sources_or_loaded_two_ways_are_held_against_each_other() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path(), "two_sources", &curriculum());
    let study = dir.path().join("study");
    let sweep = study.join("two_sources");
    let (file, sweep) = (file.to_str().unwrap(), sweep.to_str().unwrap());
    run(&["sweep", file, "--seeds", "1-2", "--jobs", "2", "--out", sweep]);
    run(&["results", study.to_str().unwrap()]);

    let results = study.join("results");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(results.join("results.json")).unwrap())
            .unwrap();
    // Only the two frozen stages load alike from different sources; the fine-tuned one loads
    // otherwise, and nothing is paired with a stage of its own source.
    let pairs = json["source_pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 1, "{pairs:?}");
    let pair = &pairs[0];
    assert_eq!(
        (pair["stage"].as_str(), pair["against"].as_str()),
        (Some("catch_from_shoot"), Some("catch_from_dodge"))
    );
    assert_eq!(pair["game"], "ToyCatch");
    assert_eq!(pair["source"], "stage `shoot`");
    assert_eq!(pair["against_source"], "stage `dodge`");
    let difference = &pair["difference"];
    assert_eq!(difference["n"], 2);
    assert!(pair["ahead"].as_u64().unwrap() <= 2);

    // Over the same seeds, the mean of the differences is the difference of the means that
    // the transfer table gives for each stage.
    let final_of = |stage: &str| {
        let row = json["transfer"].as_array().unwrap().iter().find(|r| r["stage"] == stage);
        row.unwrap()["final_transfer"]["mean"].as_f64().unwrap()
    };
    let want = final_of("catch_from_shoot") - final_of("catch_from_dodge");
    assert!((difference["mean"].as_f64().unwrap() - want).abs() < 1e-9, "{pair} against {want}");
    let (low, high) = (difference["low"].as_f64().unwrap(), difference["high"].as_f64().unwrap());
    assert!(low <= want && want <= high, "{pair}");

    // Its total-reward ratio is over the seeds' curves, one a seed.
    assert_eq!(pair["area_ratio"]["n"], 2, "{pair}");

    // ToyDodge's encoder frozen against fine-tuned: the one pair that loads one source two
    // ways (the frozen stages of two sources load alike).
    let loading = json["loading_pairs"].as_array().unwrap();
    assert_eq!(loading.len(), 1, "{loading:?}");
    let pair = &loading[0];
    assert_eq!(
        (pair["stage"].as_str(), pair["against"].as_str()),
        (Some("catch_from_dodge"), Some("catch_from_dodge_tuned"))
    );
    assert_eq!(
        (pair["source"].as_str(), pair["against_source"].as_str()),
        (Some("stage `dodge`"), Some("stage `dodge`"))
    );
    assert_eq!(pair["init"], "encoder load+freeze, head fresh");
    assert_eq!(pair["against_init"], "encoder load, head fresh");
    let want = final_of("catch_from_dodge") - final_of("catch_from_dodge_tuned");
    assert!((pair["difference"]["mean"].as_f64().unwrap() - want).abs() < 1e-9, "{pair}");

    let md = std::fs::read_to_string(results.join("results.md")).unwrap();
    assert!(md.contains("## One source against another"), "{md}");
    assert!(
        md.contains("| two_sources | ToyCatch | catch_from_shoot | stage `shoot` | encoder load+freeze, head fresh | catch_from_dodge | stage `dodge` | encoder load+freeze, head fresh |"),
        "{md}"
    );
    assert!(md.contains("## One loading against another"), "{md}");
    assert!(
        md.contains("| two_sources | ToyCatch | catch_from_dodge | stage `dodge` | encoder load+freeze, head fresh | catch_from_dodge_tuned | stage `dodge` | encoder load, head fresh |"),
        "{md}"
    );
}
