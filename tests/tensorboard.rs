//! A run's TensorBoard event file read back by TensorBoard's own reader (the `tensorboard`
//! Python package, installed into `.uga/tensorboard` on first use): every scalar the episode
//! log implies, with the same steps and values.

use std::process::Command;

mod common;

use uga::run_dir::read_log;

/// Prints every scalar tag's `[step, value]` pairs as JSON, through TensorBoard's
/// `EventAccumulator` keeping all of them.
const READER: &str = r#"
import json, sys
from tensorboard.backend.event_processing import event_accumulator as ea
acc = ea.EventAccumulator(sys.argv[1], size_guidance={ea.SCALARS: 0})
acc.Reload()
print(json.dumps({t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}))
"#;

#[test]
fn tensorboard_reads_back_the_episode_log() {
    let dir = tempfile::tempdir().unwrap();
    let text = common::toy_dodge("tb", 5, 1200, 4, "eval_every = 600\neval_episodes = 3");
    let file = common::write_curriculum(dir.path(), "tb", &text);
    let run = dir.path().join("run");
    let out = common::uga().arg("train").arg(&file).arg("--out").arg(&run).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let events = run.join("tb/events.out.tfevents.uga");
    assert!(events.exists());

    let site = uga::uga_home().join("tensorboard");
    if !site.join("tensorboard").exists() {
        uga::env::python::ensure_ready().unwrap();
        uga::env::python::install_group("tensorboard", &site, uga::env::python::Location::Target)
            .unwrap();
    }
    let script = dir.path().join("read_tb.py");
    std::fs::write(&script, READER).unwrap();
    let out = Command::new(uga::env::python::python_executable())
        .arg(&script)
        .arg(run.join("tb"))
        .env("PYTHONPATH", &site)
        .output()
        .unwrap();
    assert!(out.status.success(), "TensorBoard failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let theirs: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let scalars = |tag: &str| -> Vec<(u64, f64)> {
        theirs[tag]
            .as_array()
            .unwrap_or_else(|| {
                panic!(
                    "no `{tag}` in {:?}",
                    theirs.as_object().map(|o| o.keys().collect::<Vec<_>>())
                )
            })
            .iter()
            .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap()))
            .collect()
    };
    let records = read_log(&run.join("episodes.jsonl")).unwrap();
    let train: Vec<(u64, f64)> = records
        .iter()
        .filter(|r| r.kind == "train")
        .map(|r| (r.agent_steps, f64::from(r.raw_return as f32)))
        .collect();
    assert!(train.len() > 5);
    assert_eq!(scalars("train/ToyDodge/return"), train, "every training return, at its step");
    let lengths: Vec<f64> = scalars("train/ToyDodge/length").iter().map(|p| p.1).collect();
    let want: Vec<f64> =
        records.iter().filter(|r| r.kind == "train").map(|r| r.length_steps as f64).collect();
    assert_eq!(lengths, want);
    let losses = scalars("train/loss");
    let want: Vec<(u64, f64)> =
        records.iter().filter_map(|r| r.mean_loss.map(|l| (r.agent_steps, f64::from(l)))).collect();
    assert!(!want.is_empty() && losses == want, "losses: {losses:?} vs {want:?}");
    let evals = scalars("eval/ToyDodge/mean_return");
    assert_eq!(evals.len(), 2, "evaluations at 600 and 1200 steps: {evals:?}");
    let first: Vec<f64> = records
        .iter()
        .filter(|r| r.kind == "eval" && r.agent_steps == evals[0].0)
        .map(|r| r.raw_return)
        .collect();
    let mean = first.iter().sum::<f64>() / first.len() as f64;
    assert!((evals[0].1 - mean).abs() < 1e-5, "{} vs {mean}", evals[0].1);
}
