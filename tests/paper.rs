//! The paper's experiments as `bench/paper/run.sh` runs them, at a tiny scale on real ALE (a
//! couple of episodes a stage, the CLI's quick look, evaluation episodes cut at 2,000 frames),
//! two seeds: every sweep finishes, and `uga results` fills every table of docs/results.md from
//! them, so the page can always be regenerated. Running the script again continues (nothing
//! left to train) and gives the same tables.

use std::path::Path;
use std::process::Command;

const SEEDS: u64 = 2;

fn run_script(out: &Path) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/paper/run.sh");
    let run = Command::new("bash")
        .arg(&script)
        .arg(out)
        .arg("1500")
        .args(["--quick", "--seeds", "0-1", "--uga", env!("CARGO_BIN_EXE_uga")])
        .args(["--", "--set", "eval_max_frames=2000"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    stdout
}

#[test]
fn the_paper_study_runs_end_to_end_into_its_results_tables() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("study");
    let printed = run_script(&out);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results/results.json")).unwrap())
            .unwrap();
    let n = |e: &serde_json::Value| e["n"].as_u64().unwrap_or(0);

    // Scratch baselines: the transfer sweep's SpaceInvaders (both modes) and Assault, the
    // universal agent's first game, DemonAttack; each scored by every seed at its stage's end.
    let scratch: Vec<(&str, &str)> = json["scratch"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["stage"].as_str().unwrap(), r["game"].as_str().unwrap()))
        .collect();
    for want in [
        ("space_invaders", "SpaceInvaders"),
        ("si_mode1_scratch", "SpaceInvaders (mode 1)"),
        ("assault", "Assault"),
        ("demon_attack", "DemonAttack"),
    ] {
        assert!(scratch.contains(&want), "{want:?} in {scratch:?}");
    }
    for r in json["scratch"].as_array().unwrap() {
        assert_eq!(n(&r["final_score"]), SEEDS, "{r}");
        assert!(r["random"].is_number(), "random play's score beside it: {r}");
    }

    // Every transfer of the paper against the scratch stage of its own game (and mode).
    let transfer = json["transfer"].as_array().unwrap();
    let pairs: Vec<(&str, &str)> = transfer
        .iter()
        .map(|r| (r["stage"].as_str().unwrap(), r["baseline"].as_str().unwrap()))
        .collect();
    assert_eq!(
        pairs,
        [
            ("si_frozen_encoder", "space_invaders"),
            ("si_mode1_finetune", "si_mode1_scratch"),
            ("assault_frozen_encoder", "assault"),
            ("assault_last_layer", "assault"),
            ("assault_finetune", "assault"),
        ]
    );
    // The paper's measure beside ours: at this scale no stage reaches episode 100 on every
    // seed, so the key may hold no estimate, but every row carries it.
    for r in json["scratch"].as_array().unwrap().iter().chain(transfer) {
        assert!(r.get("train_return_ep100").is_some(), "{r}");
    }
    for r in transfer {
        for key in ["final_transfer", "final_scratch", "final_gain"] {
            assert_eq!(n(&r[key]), SEEDS, "{key} over every seed: {r}");
        }
        // The curve metrics need a finished training episode in both stages, which a stage
        // this short may not have on every seed (a seed without one is left out, not zero).
        for key in ["jumpstart", "area_ratio"] {
            assert!((1..=SEEDS).contains(&n(&r[key])), "{key}: {r}");
        }
        let e = &r["final_gain"];
        assert!(
            e["low"].as_f64() <= e["mean"].as_f64() && e["mean"].as_f64() <= e["high"].as_f64()
        );
        assert!(r["pretraining"].as_str().unwrap().ends_with("steps"), "{r}");
        assert!(out.join("results").join(r["figure"].as_str().unwrap()).exists());
    }

    // The universal agent's zero-shot DemonAttack, against random play and the scratch agent.
    let zero = &json["zero_shot"][0];
    assert_eq!(zero["game"], "DemonAttack");
    assert_eq!(n(&zero["score"]), SEEDS);
    assert!(zero["random"].is_number());
    assert!(
        zero["scratch"][0].as_str().unwrap().starts_with("scratch_demon_attack / demon_attack")
    );
    let cost = json["cost"].as_array().unwrap();
    assert_eq!(cost.len(), 3);
    assert!(cost.iter().all(|c| c["runs"] == SEEDS && c["missing"] == 0), "{cost:?}");

    let md = std::fs::read_to_string(out.join("results/results.md")).unwrap();
    for heading in
        ["## Scratch baselines", "## Transfer against scratch", "## Zero-shot", "## Cost"]
    {
        assert!(md.contains(heading) && printed.contains(heading), "{heading}");
    }
    // Each sweep has its own report across seeds too.
    for sweep in ["transfer_from_space_invaders", "shooters", "scratch_demon_attack"] {
        assert!(out.join(sweep).join("report/sweep.md").exists(), "{sweep}");
    }

    // Again: every run is finished, so nothing trains and the tables are the same.
    let again = run_script(&out);
    assert!(again.contains("## Transfer against scratch"));
    let md_again = std::fs::read_to_string(out.join("results/results.md")).unwrap();
    assert_eq!(md, md_again);
}
