//! `uga sweep` end to end: the local launcher (N at a time, a failing run beside healthy ones,
//! Ctrl-C, continuing a half-finished sweep) and the Slurm launcher against a real Slurm
//! (`scripts/slurm-single-node.sh start`; CI sets UGA_REQUIRE_SLURM=1 so that it must run).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::uga;

use uga::run_dir::read_log;
use uga::sweep::slurm::array_spec;
use uga::sweep::{GridAxis, Sweep, SweepSpec, expand};

/// A ToyDodge run of `steps` agent steps that checkpoints every 200.
fn write_curriculum(dir: &Path, steps: u64) -> PathBuf {
    let text = common::toy_dodge("sw", 4, steps, 16, "checkpoint_every = 200");
    common::write_curriculum(dir, "sw", &text)
}

fn text(out: &Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn assert_log_is_whole(run: &Path) {
    let records = read_log(&run.join("episodes.jsonl")).unwrap();
    let episodes: Vec<u64> = records.iter().map(|r| r.episode).collect();
    let expected: Vec<u64> = (1..=episodes.len() as u64).collect();
    assert!(!episodes.is_empty(), "{}: no episodes", run.display());
    assert_eq!(episodes, expected, "{}: episodes duplicated or missing", run.display());
    assert!(records.windows(2).all(|w| w[0].agent_steps <= w[1].agent_steps));
}

fn wait_until(what: &str, limit: Duration, mut ready: impl FnMut() -> bool) {
    let t = Instant::now();
    while !ready() {
        assert!(t.elapsed() < limit, "{what}: not after {limit:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn grid_and_seeds_expand_in_order_with_readable_directories() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SweepSpec {
        curriculum: write_curriculum(dir.path(), 2400),
        seeds: Some(vec![0, 1]),
        grid: vec![
            GridAxis::parse("agent.learning_rate=1e-3,3e-4").unwrap(),
            GridAxis::parse("agent.n_step=1,3").unwrap(),
        ],
        overrides: vec!["agent.batch_size=8".into()],
        scale: 1.0,
        quick: false,
    };
    let (name, runs) = expand(&spec).unwrap();
    assert_eq!(name, "sw");
    assert_eq!(runs.len(), 8);
    let (first, plan) = &runs[0];
    assert_eq!(first.dir, Path::new("runs/000-learning_rate=1e-3-n_step=1-s0"));
    assert_eq!((plan.seed, plan.stages[0].dqn.batch_size), (0, 8));
    let (last, plan) = &runs[7];
    assert_eq!(last.setting_label(), "agent.learning_rate=3e-4 agent.n_step=3");
    assert_eq!((last.seed, plan.stages[0].dqn.n_step), (1, 3));
    assert!((plan.stages[0].dqn.learning_rate - 3e-4).abs() < 1e-9);
    assert!(std::fs::read_dir(dir.path()).unwrap().count() == 1, "expanding writes nothing");
}

#[test]
fn slurm_array_specs_compress_runs() {
    assert_eq!(array_spec(&[0, 1, 2], None), "0-2");
    assert_eq!(array_spec(&[0, 1, 2, 5, 7, 8], Some(2)), "0-2,5,7-8%2");
    assert_eq!(array_spec(&[3], None), "3");
}

#[test]
fn a_bad_sweep_writes_nothing_and_another_sweep_in_the_same_directory_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path(), 2400);
    let out_dir = dir.path().join("sweep");
    let out = uga()
        .arg("sweep")
        .arg(&file)
        .args(["--grid", "agent.gamma=0.99,2.0", "--out"])
        .arg(&out_dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(!out_dir.exists(), "nothing is written for a sweep that does not validate");
    // A sweep of one finished run, then another sweep asked into the same directory.
    let out = uga()
        .arg("sweep")
        .arg(&file)
        .args(["--set", "stage.*.budget.steps=200", "--out"])
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let out =
        uga().arg("sweep").arg(&file).args(["--seeds", "0-1", "--out"]).arg(&out_dir).output();
    let out = out.unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("holds another sweep"), "{}", text(&out));
}

/// The largest number of runs the launcher's lines say ran at once.
fn most_at_once(stderr: &str) -> usize {
    let (mut now, mut most) = (0usize, 0usize);
    for line in stderr.lines() {
        if line.contains(" started (log ") {
            now += 1;
            most = most.max(now);
        } else if line.starts_with("run ") && (line.contains(" done") || line.contains(" failed")) {
            now -= 1;
        }
    }
    most
}

#[test]
fn local_runs_go_n_at_a_time_and_a_failed_run_does_not_stop_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path(), 1200);
    let sweep_dir = dir.path().join("sweep");
    // A learning rate of 1e30 diverges within a few updates: runs 2 and 3 fail while working.
    let args = ["--seeds", "0-1", "--grid", "agent.learning_rate=1e-3,1e30", "--jobs", "2"];
    let out = uga().arg("sweep").arg(&file).args(args).arg("--out").arg(&sweep_dir).output();
    let out = out.unwrap();
    let all = text(&out);
    assert_eq!(out.status.code(), Some(1), "{all}");
    assert!(all.contains("2 of 4 runs failed") && all.contains("logs/002.log"), "{all}");
    assert_eq!(most_at_once(&String::from_utf8_lossy(&out.stderr)), 2, "{all}");
    let sweep = Sweep::open(&sweep_dir).unwrap().unwrap();
    for i in [0, 1] {
        assert!(uga::run_dir::is_finished(&sweep.run_dir(i)), "{all}");
        assert_log_is_whole(&sweep.run_dir(i));
    }
    let log = std::fs::read_to_string(sweep.log_path(0)).unwrap();
    assert!(log.contains("1 thread"), "each of 2 runs gets 1 of the 2 cores:\n{log}");
    let status = uga().args(["sweep", "status"]).arg(&sweep_dir).output().unwrap();
    let st = text(&status);
    assert!(status.status.success() && st.contains("2 done") && st.contains("2 failed"), "{st}");
    assert!(st.contains("diverged"), "a failed run says why: {st}");
    // Resuming retries the failed runs only.
    let out = uga().args(["sweep", "resume"]).arg(&sweep_dir).output().unwrap();
    let all = text(&out);
    assert_eq!(out.status.code(), Some(1), "{all}");
    assert!(all.contains("run 2 started") && !all.contains("run 0 started"), "{all}");
    let report = uga().arg("report").arg(&sweep_dir).output().unwrap();
    let md = text(&report);
    assert!(report.status.success(), "{md}");
    assert!(md.contains("| agent.learning_rate=1e-3 | 2 |"), "{md}");
    assert!(sweep_dir.join("report/sweep.json").exists());
}

#[test]
fn ctrl_c_checkpoints_every_run_and_the_same_command_continues_the_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path(), 4000);
    let sweep_dir = dir.path().join("sweep");
    let command = |stderr: Stdio| {
        uga()
            .arg("sweep")
            .arg(&file)
            .args(["--seeds", "0-2", "--jobs", "2", "--out"])
            .arg(&sweep_dir)
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .unwrap()
    };
    let mut child = command(Stdio::piped());
    let checkpointed = |i: usize| {
        Sweep::open(&sweep_dir)
            .ok()
            .flatten()
            .is_some_and(|s| s.run_dir(i).join("in-progress.safetensors").exists())
    };
    wait_until("both first runs checkpoint", Duration::from_secs(120), || {
        assert!(child.try_wait().unwrap().is_none(), "the sweep ended before its checkpoints");
        checkpointed(0) && checkpointed(1)
    });
    // A second process for a run that is training is refused before it touches the run.
    let twice = uga().args(["sweep", "run"]).arg(&sweep_dir).arg("0").output().unwrap();
    assert_eq!(twice.status.code(), Some(2), "{}", text(&twice));
    assert!(text(&twice).contains("already running"), "{}", text(&twice));
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    let all = text(&out);
    assert_eq!(out.status.code(), Some(130), "{all}");
    assert!(all.contains("uga sweep resume"), "{all}");
    let status = text(&uga().args(["sweep", "status"]).arg(&sweep_dir).output().unwrap());
    assert!(status.contains("2 interrupted") && status.contains("1 pending"), "{status}");
    // The same command again: the interrupted runs resume, the pending one starts.
    let out = command(Stdio::piped()).wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let sweep = Sweep::open(&sweep_dir).unwrap().unwrap();
    for i in 0..3 {
        assert!(uga::run_dir::is_finished(&sweep.run_dir(i)));
        assert_log_is_whole(&sweep.run_dir(i));
    }
    let log = std::fs::read_to_string(sweep.log_path(0)).unwrap();
    assert!(log.contains("resuming from"), "{log}");
}

/// Cancels a Slurm job when the test ends, however it ends.
struct CancelOnDrop(String);
impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        let _ = Command::new("scancel").arg(&self.0).status();
    }
}

fn squeue_state(task: &str) -> String {
    let out = Command::new("squeue").args(["-h", "-j", task, "-o", "%T"]).output().unwrap();
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

#[test]
fn a_slurm_array_survives_sigterm_and_requeue() {
    if !common::slurm_here() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = write_curriculum(dir.path(), 4800);
    let sweep_dir = dir.path().join("sweep");
    let out = uga()
        .arg("sweep")
        .arg(&file)
        .args(["--seeds", "0-2", "--launcher", "slurm", "--cpus-per-task", "1", "--out"])
        .arg(&sweep_dir)
        .output()
        .unwrap();
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(all.contains("#SBATCH --array=0-2") && all.contains("submitted job"), "{all}");
    let sweep = Sweep::open(&sweep_dir).unwrap().unwrap();
    let job = sweep.launches.last().and_then(|l| l.job_id.clone()).expect("a job id");
    let _cancel = CancelOnDrop(job.clone());
    let task = format!("{job}_0");
    let run0 = sweep.run_dir(0);
    wait_until("task 0 checkpoints", Duration::from_secs(180), || {
        run0.join("in-progress.safetensors").exists()
    });
    std::thread::sleep(Duration::from_millis(500));
    // What a preemption does: TERM to the batch script, which passes it to uga.
    let ok = Command::new("scancel").args(["--full", "--signal=TERM", &task]).status().unwrap();
    assert!(ok.success());
    wait_until("task 0 stops", Duration::from_secs(60), || {
        !matches!(squeue_state(&task).as_str(), "RUNNING" | "COMPLETING")
    });
    let status = text(&uga().args(["sweep", "status"]).arg(&sweep_dir).output().unwrap());
    assert!(status.lines().nth(1).is_some_and(|l| l.contains("interrupted")), "{status}");
    let ok = Command::new("scontrol").args(["requeue", &task]).status().unwrap();
    assert!(ok.success(), "scontrol requeue {task}");
    // Slurm holds a requeued task for about two minutes; a test need not wait for that.
    let _ = Command::new("scontrol")
        .args(["update", &format!("JobId={task}"), "StartTime=now"])
        .status();
    wait_until("every run finishes", Duration::from_secs(420), || {
        (0..3).all(|i| uga::run_dir::is_finished(&sweep.run_dir(i)))
    });
    for i in 0..3 {
        assert_log_is_whole(&sweep.run_dir(i));
    }
    let log = std::fs::read_to_string(sweep.log_path(0)).unwrap();
    assert!(log.contains("session 1") && log.contains("resuming from"), "{log}");
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run0.join("status.json")).unwrap()).unwrap();
    assert_eq!(st["sessions"], 1, "task 0 ran twice: {st}");
    let status = text(&uga().args(["sweep", "status"]).arg(&sweep_dir).output().unwrap());
    assert!(status.contains("3 done") && status.contains(&format!("job: {job}")), "{status}");
    let report = uga().arg("report").arg(&sweep_dir).output().unwrap();
    let md = text(&report);
    assert!(report.status.success() && md.contains("3 runs (3 done)"), "{md}");
}
