//! Curricula and flags written by someone else: names and values with newlines, quotes,
//! `$(...)`, backticks, `;`, `..` and very long text go through every command and launcher.
//! Each is refused with exit 2 before anything is written, or carried as data: nothing runs
//! (no `PWNED` file appears) and nothing is written outside the run or sweep directory.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::uga;

const PWNED: &str = "PWNED";

/// A one-stage toy curriculum with `name` at the top and `stage` as its stage's name.
fn curriculum(name: &str, stage: &str) -> String {
    format!(
        "name = {}\npreset = \"nature\"\n[agent]\nbatch_size = 8\nlearning_starts = 16\nreplay_capacity = 500\n[env]\nnum_envs = 2\n[[stage]]\nname = {}\ngames = [\"ToyCatch\"]\nbudget = {{ steps = 40 }}\n",
        toml_string(name),
        toml_string(stage)
    )
}

/// `text` as a TOML basic string (escapes, so the file itself parses).
fn toml_string(text: &str) -> String {
    toml::Value::String(text.to_string()).to_string()
}

/// Hostile names, each of which would break out of a file name or a script line.
fn hostile_names() -> Vec<String> {
    let mut names: Vec<String> = [
        "x\ntouch PWNED\n#",
        "$(touch PWNED)",
        "`touch PWNED`",
        "a;touch PWNED",
        "a'b\"c",
        "../../escape",
        "..",
        "a b",
        "-rf",
        "x\r\ntouch PWNED",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    names.push("n".repeat(300));
    names
}

/// Every file and directory under `root`, relative to it.
fn tree(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![root.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            out.push(p.strip_prefix(root).unwrap().to_path_buf());
            if p.is_dir() {
                todo.push(p);
            }
        }
    }
    out.sort();
    out
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// Runs `uga args` in `cwd` and asserts it was refused as bad input, wrote nothing in `cwd`
/// but what was there, and ran nothing.
fn assert_refused(cwd: &Path, args: &[&str], says: &str) {
    let before = tree(cwd);
    let out = uga().args(args).current_dir(cwd).output().unwrap();
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "uga {args:?} should exit 2:\n{all}");
    assert!(all.contains(says), "uga {args:?} should say `{says}`:\n{all}");
    assert_eq!(tree(cwd), before, "uga {args:?} wrote something:\n{all}");
    assert!(!cwd.join(PWNED).exists() && !cwd.parent().unwrap().join(PWNED).exists());
}

/// The injection found by hand: a top-level name with a newline went onto its own line of
/// `sweep.sbatch`, and Slurm ran it. Now every command refuses the name before work starts,
/// on every launcher, whether or not Slurm is installed.
#[test]
fn the_slurm_job_name_injection_is_refused_everywhere() {
    let dir = tempfile::tempdir().unwrap();
    let cwd = dir.path().join("work");
    std::fs::create_dir(&cwd).unwrap();
    std::fs::write(cwd.join("c.toml"), curriculum("x\ntouch PWNED\n#", "s")).unwrap();
    let commands: [&[&str]; 5] = [
        &["sweep", "c.toml", "--seeds", "0-1", "--launcher", "slurm"],
        &["sweep", "c.toml", "--seeds", "0-1", "--launcher", "local"],
        &["train", "c.toml", "--no-estimate"],
        &["train", "c.toml", "--seeds", "0-1", "--no-estimate"],
        &["check", "c.toml"],
    ];
    for args in commands {
        assert_refused(&cwd, args, "is refused");
    }
}

/// Every hostile name, as the curriculum's name and as a stage's, through check, train and
/// both sweep launchers.
#[test]
fn hostile_curriculum_and_stage_names_are_refused_by_every_command() {
    let dir = tempfile::tempdir().unwrap();
    let cwd = dir.path().join("work");
    std::fs::create_dir(&cwd).unwrap();
    for name in hostile_names() {
        for (top, stage) in [(name.as_str(), "s"), ("fine", name.as_str())] {
            std::fs::write(cwd.join("c.toml"), curriculum(top, stage)).unwrap();
            for args in [
                &["check", "c.toml"][..],
                &["train", "c.toml", "--no-estimate"],
                &["sweep", "c.toml", "--seeds", "0-1", "--launcher", "local"],
                &["sweep", "c.toml", "--seeds", "0-1", "--launcher", "slurm"],
            ] {
                assert_refused(&cwd, args, "is refused");
            }
            // `--set` reaches the same check.
            std::fs::write(cwd.join("c.toml"), curriculum("fine", "s")).unwrap();
            let set = format!("name={}", toml_string(&name));
            assert_refused(
                &cwd,
                &["train", "c.toml", "--no-estimate", "--set", &set],
                "is refused",
            );
            std::fs::remove_file(cwd.join("c.toml")).unwrap();
        }
    }
}

/// A curriculum without `name` is named by its file; a file name that is no safe name
/// (here not even UTF-8, where the OS allows it) is refused with what to write instead.
#[test]
fn an_unsafe_file_name_cannot_name_a_curriculum() {
    use std::os::unix::ffi::OsStrExt;
    let dir = tempfile::tempdir().unwrap();
    let cwd = dir.path().join("work");
    std::fs::create_dir(&cwd).unwrap();
    let unnamed = curriculum("x", "s").replacen("name = \"x\"\n", "", 1);
    for file in [&b"\xff\xfe.toml"[..], b"a;touch PWNED.toml", b"$(touch PWNED).toml"] {
        let name = std::ffi::OsStr::from_bytes(file);
        std::fs::write(cwd.join(name), &unnamed).unwrap();
        let before = tree(&cwd);
        let out = uga().arg("train").arg(name).arg("--no-estimate").current_dir(&cwd).output();
        let out = out.unwrap();
        assert_eq!(out.status.code(), Some(2), "{}", text(&out));
        assert!(text(&out).contains("add `name = "), "{}", text(&out));
        assert_eq!(tree(&cwd), before);
        std::fs::remove_file(cwd.join(name)).unwrap();
    }
    assert!(!cwd.join(PWNED).exists());
}

/// Slurm options that would end their `#SBATCH` line, or a sweep directory that a `#SBATCH`
/// line cannot hold, are refused before the sweep directory is made.
#[test]
fn slurm_options_and_paths_that_would_break_the_batch_script_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cwd = dir.path().join("work");
    std::fs::create_dir(&cwd).unwrap();
    std::fs::write(cwd.join("c.toml"), curriculum("fine", "s")).unwrap();
    let sweep = ["sweep", "c.toml", "--seeds", "0-1", "--launcher", "slurm"];
    let cases: &[(&[&str], &str)] = &[
        (&["--partition", "debug\ntouch PWNED"], "--partition"),
        (&["--time", "1:00:00;touch PWNED"], "--time"),
        (&["--mem", "8G $(touch PWNED)"], "--mem"),
        (&["--gres", "gpu:1`touch PWNED`"], "--gres"),
        (&["--sbatch-arg", "--account=rl\ntouch PWNED"], "--sbatch-arg"),
        (&["--sbatch-arg", "touch"], "starts with `-`"),
        (&["--sbatch-arg", "--comment=a b"], "white space"),
        (&["--out", "a dir"], "plain characters"),
        (&["--out", "x\ntouch PWNED"], "plain characters"),
    ];
    for (extra, says) in cases {
        let args: Vec<&str> = sweep.iter().chain(extra.iter()).copied().collect();
        assert_refused(&cwd, &args, says);
    }
}

/// A sweep directory can come from elsewhere: a `sweep.json` whose name is no safe name is
/// refused when a batch script would carry it.
#[test]
fn a_doctored_sweep_name_never_reaches_a_batch_script() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("c.toml");
    std::fs::write(&file, curriculum("fine", "s")).unwrap();
    let spec = uga::sweep::SweepSpec {
        curriculum: file,
        seeds: Some(vec![0, 1]),
        grid: Vec::new(),
        overrides: Vec::new(),
        scale: 1.0,
        quick: false,
    };
    let (name, runs) = uga::sweep::expand(&spec).unwrap();
    let path = dir.path().join("sweep");
    let uga::sweep::Opened::Created(mut sweep) =
        uga::sweep::Sweep::create_or_continue(&path, &spec, &name, &runs).unwrap()
    else {
        panic!("a new sweep")
    };
    let options = uga::sweep::slurm::SlurmOptions { cpus_per_task: 1, ..Default::default() };
    let program = Path::new("/usr/bin/uga");
    let script = uga::sweep::slurm::script(&sweep, &[0, 1], &options, program).unwrap();
    assert!(script.contains("#SBATCH --job-name=uga-fine\n"), "{script}");
    sweep.name = "x\ntouch PWNED\n#".into();
    let err = uga::sweep::slurm::script(&sweep, &[0, 1], &options, program).unwrap_err();
    assert!(err.to_string().contains("cannot be a Slurm job name"), "{err}");
}

/// Grid values become parts of run directory names: made file-name safe and short, they stay
/// inside the sweep directory; values that are not valid for their key are refused.
#[test]
fn grid_values_stay_inside_the_sweep_directory() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("c.toml");
    std::fs::write(&file, curriculum("fine", "s")).unwrap();
    let long = format!("0.001{}", "0".repeat(400));
    let spec = uga::sweep::SweepSpec {
        curriculum: file.clone(),
        seeds: Some(vec![0]),
        grid: vec![uga::sweep::GridAxis {
            key: "agent.learning_rate".into(),
            values: vec![long, "0.0003".into()],
        }],
        overrides: Vec::new(),
        scale: 1.0,
        quick: false,
    };
    let (_, runs) = uga::sweep::expand(&spec).unwrap();
    for (entry, _) in &runs {
        let parts: Vec<_> = entry.dir.components().collect();
        assert_eq!(parts.len(), 2, "{:?}", entry.dir);
        let leaf = entry.dir.file_name().unwrap().to_str().unwrap();
        assert!(leaf.len() < 200 && !leaf.starts_with('.'), "{leaf}");
    }
    let cwd = dir.path().join("work");
    std::fs::create_dir(&cwd).unwrap();
    for grid in ["device=$(touch PWNED),flex", "name=../../x,y"] {
        let f = file.display().to_string();
        assert_refused(&cwd, &["sweep", &f, "--grid", grid, "--out", "s"], "");
    }
}

/// With a real Slurm: what a user passes through `--sbatch-arg` stays one `#SBATCH` line,
/// which the shell reads as a comment: a `$(...)` in it runs nothing, and the array runs.
#[test]
fn on_a_real_slurm_an_sbatch_option_with_command_text_runs_nothing() {
    if !common::slurm_here() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cwd = dir.path().join("work");
    std::fs::create_dir(&cwd).unwrap();
    std::fs::write(cwd.join("c.toml"), curriculum("a.b+c-d_e", "s")).unwrap();
    let pwned = dir.path().join(PWNED);
    // No white space: sbatch splits `#SBATCH` lines there (uga refuses it in --sbatch-arg).
    let comment =
        format!("--comment=$(touch${{IFS}}{})`touch${{IFS}}{}`", pwned.display(), pwned.display());
    let out = uga()
        .args(["sweep", "c.toml", "--seeds", "0", "--launcher", "slurm", "--cpus-per-task", "1"])
        .arg(format!("--sbatch-arg={comment}"))
        .args(["--out", "sweep"])
        .current_dir(&cwd)
        .output()
        .unwrap();
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(all.contains("#SBATCH --job-name=uga-a.b+c-d_e\n"), "{all}");
    assert!(all.contains(&format!("#SBATCH {comment}\n")), "{all}");
    let sweep = uga::sweep::Sweep::open(&cwd.join("sweep")).unwrap().unwrap();
    let job = sweep.launches.last().and_then(|l| l.job_id.clone()).expect("a job id");
    let run = sweep.run_dir(0);
    let start = std::time::Instant::now();
    while !uga::run_dir::is_finished(&run) {
        assert!(start.elapsed().as_secs() < 180, "job {job} did not finish its run");
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
    let log = std::fs::read_to_string(sweep.log_path(0)).unwrap_or_default();
    assert!(log.contains("uga sweep: task 0 of job"), "the array task ran: {log}");
    assert!(!pwned.exists(), "the #SBATCH line ran a command");
    let outside: Vec<PathBuf> =
        tree(dir.path()).into_iter().filter(|p| !p.starts_with("work")).collect();
    assert!(outside.is_empty(), "written outside the sweep directory: {outside:?}");
}
