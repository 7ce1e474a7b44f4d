//! The README's quick look on real ALE: `uga train curricula/shooters.toml --quick` (one
//! episode a game, fewer envs and updates, the evaluation matrix), then `uga zero-shot DemonAttack`
//! reading the checkpoint it left, as a user would.

use std::process::Command;

#[test]
fn shooters_smoke_run_then_zero_shot_demon_attack() {
    let dir = tempfile::tempdir().unwrap();
    let curriculum =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("curricula/shooters.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_uga"))
        .current_dir(dir.path())
        .arg("train")
        .arg(&curriculum)
        .arg("--quick")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    for game in ["SpaceInvaders", "JourneyEscape", "Phoenix"] {
        assert!(stdout.contains(game), "{stdout}");
    }
    assert!(stdout.contains("DemonAttack: mean raw score"), "{stdout}");
    assert!(stdout.contains("human-normalized"), "{stdout}");
    let latest = std::fs::read_to_string(dir.path().join("checkpoints/LATEST")).unwrap();
    let run = dir.path().join("checkpoints").join(latest.trim());
    let records = uga::run_dir::read_log(&run.join("episodes.jsonl")).unwrap();
    let games: Vec<&str> = records.iter().map(|r| r.game.as_str()).collect();
    assert!(
        games.contains(&"SpaceInvaders")
            && games.contains(&"JourneyEscape")
            && games.contains(&"Phoenix")
    );
    assert!(records.iter().all(|r| r.raw_return.fract() == 0.0), "Atari scores are whole points");
    // The evaluation matrix: after each stage, every shooter and the held-out DemonAttack.
    let csv = std::fs::read_to_string(run.join("eval_matrix.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3, "{csv}");
    let header = csv.lines().next().unwrap();
    for game in ["SpaceInvaders", "JourneyEscape", "Phoenix", "DemonAttack"] {
        assert!(header.contains(&format!("{game} mean")), "{header}");
    }
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(report.contains("## Continual-learning metrics"), "{report}");

    let out = Command::new(env!("CARGO_BIN_EXE_uga"))
        .current_dir(dir.path())
        .args(["zero-shot", "DemonAttack", "--episodes", "2", "--max-frames", "18000"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("stage-3.safetensors"),
        "zero-shot uses the latest agent"
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("DemonAttack: mean raw score"));

    // A recording from ALE's RGB screen.
    let gif = dir.path().join("demon.gif");
    let out = Command::new(env!("CARGO_BIN_EXE_uga"))
        .arg("record")
        .arg(run.join("stage-3.safetensors"))
        .args(["DemonAttack", "--max-steps", "30", "--out"])
        .arg(&gif)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&gif).unwrap();
    assert!(bytes.starts_with(b"GIF89a"));
    assert_eq!(u16::from_le_bytes([bytes[6], bytes[7]]), 160, "ALE's screen is 160 wide");
}
