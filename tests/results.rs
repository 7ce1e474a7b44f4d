//! `uga results` on a toy study whose transfers load alike from two sources: the two are held
//! against each other, seed by seed, beside each one against scratch.

use std::process::Command;

const CURRICULUM: &str = r#"
name = "two_sources"
seed = 1
preset = "nature"

[env]
num_envs = 2

[[stage]]
name = "shoot"
games = ["ToyShoot"]
budget = { steps = 300 }

[[stage]]
name = "dodge"
games = ["ToyDodge"]
budget = { steps = 300 }

[[stage]]
name = "catch_scratch"
games = ["ToyCatch"]
budget = { steps = 300 }

[[stage]]
name = "catch_from_shoot"
games = ["ToyCatch"]
budget = { steps = 300 }
init = { from = "stage:shoot", encoder = "load+freeze", head = "fresh" }

[[stage]]
name = "catch_from_dodge"
games = ["ToyCatch"]
budget = { steps = 300 }
init = { from = "stage:dodge", encoder = "load+freeze", head = "fresh" }

[[stage]]
name = "catch_from_dodge_tuned"
games = ["ToyCatch"]
budget = { steps = 300 }
init = { from = "stage:dodge", encoder = "load", head = "fresh" }
"#;

fn uga(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_uga")).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "uga {args:?}: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn transfers_from_two_sources_are_held_against_each_other() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("two_sources.toml");
    std::fs::write(&file, CURRICULUM).unwrap();
    let study = dir.path().join("study");
    let sweep = study.join("two_sources");
    let (file, sweep) = (file.to_str().unwrap(), sweep.to_str().unwrap());
    uga(&[
        "sweep",
        file,
        "--seeds",
        "1-2",
        "--jobs",
        "2",
        "--set",
        "eval_episodes=2",
        "--out",
        sweep,
    ]);
    uga(&["results", study.to_str().unwrap()]);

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

    let md = std::fs::read_to_string(results.join("results.md")).unwrap();
    assert!(md.contains("## One source against another"), "{md}");
    assert!(
        md.contains("| two_sources | ToyCatch | encoder load+freeze, head fresh | catch_from_shoot | stage `shoot` | catch_from_dodge | stage `dodge` |"),
        "{md}"
    );
}
