//! The binary end to end on a toy curriculum: train writes its run directory, zero-shot reads
//! the checkpoint, resume continues.

mod common;

use common::{Toy, uga};

/// Interleaved ToyCatch + ToyDodge, then ToyShoot from its frozen encoder and from scratch,
/// then ToyShoot zero-shot.
fn curriculum() -> String {
    Toy::new("tiny")
        .top("seed", "2")
        .top("schedule", "\"interleaved\"")
        .top("eval_every", "800")
        .top("eval_episodes", "2")
        .agent("learning_starts", "100")
        .agent("update_every", "16")
        // ToyCatch and ToyDodge end within 1,000 frames; ToyShoot only when its shots are
        // fired, at the cap for an agent that rarely fires (most of this test's time at 4,000).
        .env("max_episode_frames", "1200")
        .stage("source", &["ToyCatch", "ToyDodge"], "steps = 1600")
        .stage("shoot", &["ToyShoot"], "episodes = 2")
        .tables("init = { from = \"previous\", encoder = \"load+freeze\", head = \"fresh\" }\n")
        .stage("shoot_scratch", &["ToyShoot"], "episodes = 2")
        .tables("[evaluate]\ngames = [\"ToyShoot\"]\nepisodes = 4\n")
        .toml()
}

#[test]
fn train_then_zero_shot_then_resume() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("tiny.toml");
    std::fs::write(&file, curriculum()).unwrap();
    let run = dir.path().join("run");
    let out = uga().arg("train").arg(&file).arg("--out").arg(&run).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("seed 2"), "{stdout}");
    assert!(stdout.contains("ToyShoot: mean raw score"), "{stdout}");
    // Each stage's last line says where its loop's time went.
    let stderr = String::from_utf8_lossy(&out.stderr);
    let done = stderr.lines().find(|l| l.starts_with("stage 1 done: ")).expect(&stderr);
    for part in ["(its loop: learning ", "%, acting ", "%, environments "] {
        assert!(done.contains(part), "{done}");
    }
    // The estimate comes before training, by stage, with the zero-shot evaluation.
    let time = stdout.lines().find(|l| l.trim_start().starts_with("time: ")).expect(&stdout);
    for part in ["on this machine", "source ", "shoot ", "shoot_scratch ", "zero-shot "] {
        assert!(time.contains(part), "{time}");
    }
    assert!(stdout.find("time: ") < stdout.find("ToyShoot: mean raw score"), "{stdout}");
    for f in [
        "plan.json",
        "curriculum.toml",
        "episodes.jsonl",
        "stage-1.safetensors",
        "stage-2.safetensors",
        "stage-3.safetensors",
        "latest",
        "zero_shot.json",
        "report.md",
        "report/rewards.csv",
        "report/shoot_toyshoot_reward.svg",
        "report/shoot_toyshoot_loss.svg",
        "report/source_toycatch_duration.svg",
        "report/compare_toyshoot.svg",
        "report/compare_toyshoot.png",
        "report/shoot_toyshoot_reward.png",
    ] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let records = uga::run_dir::read_log(&run.join("episodes.jsonl")).unwrap();
    assert!(
        records.iter().any(|r| r.game == "ToyCatch")
            && records.iter().any(|r| r.game == "ToyDodge")
    );
    let train =
        |stage: &str| records.iter().filter(|r| r.kind == "train" && r.stage == stage).count();
    assert_eq!(train("shoot"), 2, "the episode budget is exact");
    let evals: Vec<_> = records.iter().filter(|r| r.kind == "eval").collect();
    assert!(
        evals.iter().any(|r| r.game == "ToyCatch") && evals.iter().any(|r| r.game == "ToyDodge"),
        "evaluations during training are logged"
    );
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(
        report.contains("| ToyShoot | run / shoot | shoot_scratch |"),
        "transfer against scratch: {report}"
    );
    assert!(report.contains("## Zero-shot") && report.contains("no reference"), "{report}");
    let svg = std::fs::read_to_string(run.join("report/shoot_toyshoot_reward.svg")).unwrap();
    assert!(svg.contains("<polyline") && svg.contains("moving average (100)"));
    let png = std::fs::read(run.join("report/shoot_toyshoot_reward.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "a PNG file");
    let zs: Vec<uga::evaluation::EvalResult> =
        serde_json::from_str(&std::fs::read_to_string(run.join("zero_shot.json")).unwrap())
            .unwrap();
    assert_eq!(zs[0].scores.len(), 4);
    // Every agent step of the four episodes is one action of ToyShoot's set, counted once.
    let names: Vec<&str> = zs[0].actions.iter().map(|a| a.action.as_str()).collect();
    assert_eq!(names, ["NOOP", "FIRE", "RIGHT", "LEFT", "RIGHTFIRE", "LEFTFIRE"]);
    let steps: u64 = zs[0].episode_ends(4).iter().map(|e| e.steps).sum();
    assert_eq!(zs[0].actions.iter().map(|a| a.count).sum::<u64>(), steps);

    let out = uga()
        .args(["eval"])
        .arg(run.join("stage-1.safetensors"))
        .args(["ToyShoot", "--episodes", "3"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("over 3 episodes") && stdout.contains("; actions "), "{stdout}");

    let gif = dir.path().join("play.gif");
    let out = uga()
        .arg("record")
        .arg(run.join("stage-2.safetensors"))
        .args(["ToyShoot", "--max-steps", "40", "--out"])
        .arg(&gif)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&gif).unwrap();
    assert!(bytes.starts_with(b"GIF89a") && bytes.len() > 1000, "a GIF with frames");

    // Resuming a finished run re-evaluates and keeps the log as it was.
    let out = uga().arg("resume").arg(&run).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(uga::run_dir::read_log(&run.join("episodes.jsonl")).unwrap(), records);

    // A missing checkpoint is a clear error.
    let out = uga().args(["eval", "nope.safetensors", "ToyShoot"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope.safetensors"));
}

/// `uga ... | head` closes the pipe early: uga ends quietly (by SIGPIPE, as other tools do)
/// rather than panicking on its next print.
#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    let dir = tempfile::tempdir().unwrap();
    let file = common::write_curriculum(dir.path(), "tiny", &curriculum());
    let mut child = uga()
        .arg("check")
        .arg(&file)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(out.status.success() || out.status.signal() == Some(libc::SIGPIPE), "{:?}", out.status);
}
