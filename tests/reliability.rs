//! Training survives interrupts and kills, and the same seed gives the same run.

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

mod common;
use common::uga;

use uga::curriculum;
use uga::run_dir::{RunDir, read_log};
use uga::train;

/// A ToyDodge run of 2,400 agent steps that checkpoints every 200.
fn write_curriculum(dir: &Path) -> std::path::PathBuf {
    let text = common::toy_dodge("rely", 4, 2400, 16, "checkpoint_every = 200");
    common::write_curriculum(dir, "rely", &text)
}

fn wait_for_checkpoint(run: &Path, child: &mut std::process::Child) {
    let t = Instant::now();
    while !run.join("in-progress.safetensors").exists() {
        assert!(child.try_wait().unwrap().is_none(), "training ended before its first checkpoint");
        assert!(t.elapsed() < Duration::from_secs(120), "no checkpoint after 2 minutes");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
}

fn assert_log_is_whole(run: &Path) {
    let records = read_log(&run.join("episodes.jsonl")).unwrap();
    let episodes: Vec<u64> = records.iter().map(|r| r.episode).collect();
    let expected: Vec<u64> = (1..=episodes.len() as u64).collect();
    assert_eq!(episodes, expected, "episodes duplicated or missing");
    assert!(records.windows(2).all(|w| w[0].agent_steps <= w[1].agent_steps));
}

#[test]
fn interrupt_writes_a_checkpoint_and_resume_finishes() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path());
    let run = dir.path().join("run");
    let mut child = uga()
        .arg("train")
        .arg(&file)
        .arg("--out")
        .arg(&run)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_checkpoint(&run, &mut child);
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("uga resume"));
    let out = uga().arg("resume").arg(&run).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(run.join("stage-1.safetensors").exists());
    assert_log_is_whole(&run);
}

#[test]
fn kill_9_then_resume_continues_from_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path());
    let run = dir.path().join("run");
    let mut child = uga()
        .arg("train")
        .arg(&file)
        .arg("--out")
        .arg(&run)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_checkpoint(&run, &mut child);
    child.kill().unwrap();
    child.wait().unwrap();
    let ck = uga::checkpoint::Checkpoint::read(&run.join("in-progress.safetensors")).unwrap();
    let steps_at_checkpoint = ck.meta.counters.agent_steps;
    assert!(steps_at_checkpoint > 0);
    let out = uga().arg("resume").arg(&run).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("resuming from"));
    let done = uga::checkpoint::Checkpoint::read(&run.join("stage-1.safetensors")).unwrap();
    assert!(
        done.meta.counters.agent_steps >= 2400,
        "resumed counters continue: {}",
        done.meta.counters.agent_steps
    );
    assert!(done.meta.counters.agent_steps < 2400 + 16, "no steps counted twice");
    assert_log_is_whole(&run);
}

#[test]
fn the_same_seed_gives_the_same_returns_and_losses() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path());
    let plan = curriculum::load(&file, 0.5).unwrap();
    let mut runs = Vec::new();
    for k in 0..2 {
        let rd = RunDir::create_at(&dir.path().join(format!("r{k}")), &plan).unwrap();
        train::train(&plan, &rd, &mut train::Quiet, &std::sync::atomic::AtomicBool::new(false))
            .unwrap();
        runs.push(read_log(&rd.episodes_log()).unwrap());
    }
    let key = |r: &uga::run_dir::EpisodeRecord| {
        (r.raw_return, r.length_steps, r.mean_loss, r.agent_steps)
    };
    assert!(runs[0].len() >= 4);
    assert_eq!(
        runs[0].iter().map(key).collect::<Vec<_>>(),
        runs[1].iter().map(key).collect::<Vec<_>>()
    );
    assert!(runs[0].iter().any(|r| r.mean_loss.is_some()), "learning happened");
}

#[test]
fn an_unwritable_run_directory_is_a_clear_error() {
    // Tests run as root here, which ignores permission bits; a file standing where the run
    // directory should go fails the same way a read-only disk does.
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path());
    let blocker = dir.path().join("blocked");
    std::fs::write(&blocker, "not a directory").unwrap();
    let out = uga().arg("train").arg(&file).arg("--out").arg(blocker.join("run")).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("blocked/run") && !err.contains("panicked"), "{err}");
}

#[test]
fn a_diverging_loss_stops_with_a_diagnostic_and_keeps_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path());
    let run = dir.path().join("run");
    // A learning rate this large blows the network up within a few updates.
    let out = uga()
        .arg("train")
        .arg(&file)
        .arg("--out")
        .arg(&run)
        .args([
            "--set",
            "agent.learning_rate=1e30",
            "--set",
            "checkpoint_every=64",
            "--set",
            "agent.learning_starts=256",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("diverged in stage `dodge`") && err.contains("last losses"), "{err}");
    let kept = uga::checkpoint::Checkpoint::read(&run.join("in-progress.safetensors")).unwrap();
    let q = kept.online().values().flat_map(|t| t.data.iter().copied()).all(f32::is_finite);
    assert!(q, "the checkpoint kept is from before the divergence");
}

#[test]
fn the_same_seed_gives_the_same_atari_run() {
    let text = r#"
name = "si_det"
seed = 9
preset = "nature"
[agent]
batch_size = 16
learning_starts = 64
update_every = 8
replay_capacity = 2000
[env]
num_envs = 2
max_episode_frames = 400
[[stage]]
name = "si"
games = ["SpaceInvaders"]
budget = { steps = 480 }
"#;
    let dir = tempfile::tempdir().unwrap();
    let plan = curriculum::parse(text, Path::new("si_det.toml"), 1.0).unwrap();
    let mut logs = Vec::new();
    for k in 0..2 {
        let rd = RunDir::create_at(&dir.path().join(format!("r{k}")), &plan).unwrap();
        train::train(&plan, &rd, &mut train::Quiet, &std::sync::atomic::AtomicBool::new(false))
            .unwrap();
        logs.push(read_log(&rd.episodes_log()).unwrap());
    }
    let key = |r: &uga::run_dir::EpisodeRecord| {
        (r.raw_return, r.length_frames, r.mean_loss, r.agent_steps)
    };
    assert!(logs[0].len() >= 4, "episodes were truncated at 400 frames");
    assert!(logs[0].iter().any(|r| r.mean_loss.is_some()));
    assert_eq!(
        logs[0].iter().map(key).collect::<Vec<_>>(),
        logs[1].iter().map(key).collect::<Vec<_>>()
    );
}

#[test]
fn with_save_replay_a_resume_gets_its_memory_back() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path());
    let run = dir.path().join("run");
    let mut child = uga()
        .arg("train")
        .arg(&file)
        .arg("--out")
        .arg(&run)
        .args(["--set", "save_replay=true"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_checkpoint(&run, &mut child);
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(run.join("in-progress.safetensors.replay").exists());
    let out = uga().arg("resume").arg(&run).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("replay memory restored"), "{err}");
    assert_log_is_whole(&run);
}

/// Sets `stop` the moment the first stage's training reaches its budget, so that the stop
/// lands in the stage-end evaluation.
struct StopAtFirstStageEnd<'a> {
    stop: &'a std::sync::atomic::AtomicBool,
    budget: u64,
}

impl train::Observer for StopAtFirstStageEnd<'_> {
    fn progress(&mut self, p: &train::Progress) {
        if p.stage == 0 && p.steps >= self.budget {
            self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

#[test]
fn an_interrupt_in_a_stage_end_evaluation_keeps_the_stage_and_the_resume_evaluates_once() {
    let text = format!(
        "{}{}",
        common::toy_dodge("evalstop", 6, 400, 16, "eval_episodes = 2"),
        "[[stage]]\nname = \"catch\"\ngames = [\"ToyCatch\"]\nbudget = { steps = 400 }\n\
         init = { from = \"previous\", encoder = \"load\", head = \"load\" }\n"
    );
    let plan = curriculum::parse(&text, Path::new("evalstop.toml"), 1.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let mut observer = StopAtFirstStageEnd { stop: &stop, budget: 400 };
    let err = train::train(&plan, &rd, &mut observer, &stop).unwrap_err();
    assert!(matches!(err, uga::Error::Interrupted), "{err}");

    // The trained stage is on disk, its evaluation marked as still to do, none of it logged.
    let ck = uga::checkpoint::Checkpoint::read(&rd.stage_checkpoint(0)).unwrap();
    let state: train::TrainerState = serde_json::from_value(ck.meta.trainer.clone()).unwrap();
    assert!(state.stage_finished && state.evaluation_pending, "{state:?}");
    let before = read_log(&rd.path.join("episodes.jsonl")).unwrap();
    assert!(before.iter().all(|r| r.kind == "train"), "no evaluation row yet");

    train::resume(&rd, &mut train::Quiet, &std::sync::atomic::AtomicBool::new(false)).unwrap();
    let after = read_log(&rd.path.join("episodes.jsonl")).unwrap();
    let train = |stage: &str, log: &[uga::run_dir::EpisodeRecord]| {
        log.iter().filter(|r| r.kind == "train" && r.stage == stage).count()
    };
    assert_eq!(train("dodge", &after), train("dodge", &before), "the stage was not trained again");
    for game in ["ToyDodge", "ToyCatch"] {
        for stage in ["dodge", "catch"] {
            let rows = after
                .iter()
                .filter(|r| r.kind == "eval" && r.stage_end && r.stage == stage && r.game == game)
                .count();
            assert_eq!(rows, 2, "{game} after {stage}: one evaluation of 2 episodes");
        }
    }
    assert!(uga::run_dir::is_finished(&rd.path));
}
