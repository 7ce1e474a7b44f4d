//! The Slurm launcher: the sweep's unfinished runs as one array job, written to
//! `DIR/sweep.sbatch` (shown to the user, editable, resubmittable by hand) and submitted with
//! `sbatch --parsable`. Each array task runs `uga sweep run DIR INDEX`, which trains or resumes
//! its run; a signal before the time limit or at preemption checkpoints it, and the task
//! requeues itself when the time limit was the cause.

use std::path::Path;
use std::process::Command;

use super::Sweep;
use crate::{Error, Result};

/// The array job's resources, as `sbatch` options.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    /// `HH:MM:SS` (or anything `--time` takes).
    pub time: Option<String>,
    pub cpus_per_task: usize,
    /// `--mem`, e.g. `8G`.
    pub mem: Option<String>,
    /// `--gres`, e.g. `gpu:1`.
    pub gres: Option<String>,
    /// Array tasks running at once (`%K`).
    pub max_parallel: Option<usize>,
    /// Passed to sbatch as they are, one `#SBATCH` line each (no white space or control
    /// characters: [`check_options`]).
    pub extra: Vec<String>,
    /// Seconds before the time limit that Slurm warns the task.
    pub signal_lead_s: u32,
}

/// Slurm's array spec for `runs`: `0-2,5,7-8`, with `%K`.
pub fn array_spec(runs: &[usize], max_parallel: Option<usize>) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < runs.len() {
        let mut j = i;
        while j + 1 < runs.len() && runs[j + 1] == runs[j] + 1 {
            j += 1;
        }
        parts.push(if i == j { runs[i].to_string() } else { format!("{}-{}", runs[i], runs[j]) });
        i = j + 1;
    }
    let mut spec = parts.join(",");
    if let Some(k) = max_parallel {
        spec.push_str(&format!("%{k}"));
    }
    spec
}

fn quote(path: &Path) -> String {
    crate::names::shell_quote(&path.display().to_string())
}

/// Refuses what the batch script could not carry as written: a sweep name that is not a safe
/// name (`sweep.json` may come from elsewhere), a directory that a `#SBATCH` line cannot hold,
/// an option value with white space, quotes or a control character, an extra option on more
/// than one line. Nothing a user passes may become a command of the script.
fn check(sweep: &Sweep, dir: &Path, options: &SlurmOptions) -> Result<()> {
    if let Some(why) = crate::names::unsafe_name(&sweep.name) {
        return Err(Error::Usage(format!(
            "sweep {}: its name {:?} cannot be a Slurm job name ({why})",
            sweep.path.display(),
            sweep.name
        )));
    }
    check_options(dir, options)
}

/// The part of [`check`] that needs no sweep yet: the sweep directory `dir` (made absolute as
/// the script will write it) and the options.
pub fn check_options(dir: &Path, options: &SlurmOptions) -> Result<()> {
    let dir = std::path::absolute(dir).unwrap_or_else(|_| dir.to_path_buf());
    if let Some(why) = crate::names::unsafe_script_path(&dir) {
        return Err(Error::Usage(format!(
            "the sweep directory {dir:?} cannot be written into a #SBATCH line ({why}); pick an --out of plain characters"
        )));
    }
    for (flag, value) in [
        ("partition", &options.partition),
        ("time", &options.time),
        ("mem", &options.mem),
        ("gres", &options.gres),
    ] {
        let Some(v) = value else { continue };
        let bad =
            v.chars().find(|&c| c.is_whitespace() || c.is_control() || "'\"`$;\\".contains(c));
        if v.is_empty() || bad.is_some() {
            let why = bad.map_or("it is empty".to_string(), |c| format!("it holds {c:?}"));
            return Err(Error::Usage(format!("--{flag} {v:?} is refused: {why}")));
        }
    }
    for arg in &options.extra {
        if let Some(why) = crate::names::unsafe_script_line(arg) {
            return Err(Error::Usage(format!(
                "--sbatch-arg {arg:?} is refused: {why}; pass one option per --sbatch-arg"
            )));
        }
        if arg.chars().any(char::is_whitespace) {
            return Err(Error::Usage(format!(
                "--sbatch-arg {arg:?} is refused: sbatch splits a #SBATCH line at white space"
            )));
        }
        if !arg.starts_with('-') {
            return Err(Error::Usage(format!(
                "--sbatch-arg {arg:?} is refused: an sbatch option starts with `-` (--sbatch-arg=--account=rl)"
            )));
        }
    }
    Ok(())
}

/// The batch script of an array job over `runs` of `sweep`, run by `program` (an absolute path
/// to `uga`, which every node must see, as it must see the sweep directory). Refuses (exit 2)
/// names, paths and options that the script could not carry as data ([`check`]).
pub fn script(
    sweep: &Sweep,
    runs: &[usize],
    options: &SlurmOptions,
    program: &Path,
) -> Result<String> {
    let dir = sweep.path.canonicalize().unwrap_or_else(|_| sweep.path.clone());
    check(sweep, &dir, options)?;
    let logs = dir.join("logs");
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!("#SBATCH --job-name=uga-{}\n", sweep.name));
    s.push_str(&format!("#SBATCH --array={}\n", array_spec(runs, options.max_parallel)));
    s.push_str(&format!("#SBATCH --cpus-per-task={}\n", options.cpus_per_task.max(1)));
    for (flag, value) in [
        ("partition", &options.partition),
        ("time", &options.time),
        ("mem", &options.mem),
        ("gres", &options.gres),
    ] {
        if let Some(v) = value {
            s.push_str(&format!("#SBATCH --{flag}={v}\n"));
        }
    }
    s.push_str("#SBATCH --requeue\n");
    // B: the signal goes to this script (uga below), not only to job steps, which an array
    // task without srun does not have.
    s.push_str(&format!("#SBATCH --signal=B:USR1@{}\n", options.signal_lead_s));
    // Append: a requeued task's log goes on where the last session's stopped.
    s.push_str(&format!(
        "#SBATCH --output={}/%3a.log\n#SBATCH --open-mode=append\n",
        logs.display()
    ));
    for arg in &options.extra {
        s.push_str(&format!("#SBATCH {arg}\n"));
    }
    s.push_str(&format!(
        r#"
# Written by `uga sweep` for the sweep in {dir}; edit and resubmit with `sbatch` as you like.
# USR1 comes {lead} s before the time limit: uga checkpoints, and this task requeues itself to go
# on. TERM (preemption, `scancel --signal=TERM`) checkpoints and exits; with --requeue Slurm
# requeues a preempted task, and `scontrol requeue` does it by hand.
set -u
threads=${{SLURM_CPUS_PER_TASK:-1}}
export RAYON_NUM_THREADS=$threads
echo "uga sweep: task $SLURM_ARRAY_TASK_ID of job $SLURM_ARRAY_JOB_ID on $(hostname), session ${{SLURM_RESTART_COUNT:-0}}, $(date -Is)"
{program} sweep run {dir_q} "$SLURM_ARRAY_TASK_ID" --threads "$threads" &
pid=$!
timeout=0
trap 'timeout=1; kill -TERM $pid' USR1
trap 'kill -TERM $pid' TERM
wait $pid; rc=$?
# A trap returns wait early: wait until uga has written its checkpoint and exited.
while kill -0 $pid 2>/dev/null; do wait $pid; rc=$?; done
if [ "$timeout" = 1 ] && [ "$rc" = 130 ]; then
    scontrol requeue "${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
fi
exit $rc
"#,
        dir = dir.display(),
        lead = options.signal_lead_s,
        program = quote(program),
        dir_q = quote(&dir),
    ));
    Ok(s)
}

/// Writes `DIR/sweep.sbatch` for the unfinished runs and submits it; returns the script and
/// Slurm's job id, recorded in `sweep.json`.
pub fn submit(
    sweep: &mut Sweep,
    options: &SlurmOptions,
    program: &Path,
) -> Result<(String, String)> {
    let runs = sweep.unfinished();
    if runs.is_empty() {
        return Err(Error::Usage(format!("every run of {} has finished", sweep.path.display())));
    }
    let text = script(sweep, &runs, options, program)?;
    let file = sweep.path.join("sweep.sbatch");
    crate::fsutil::write_atomic(&file, text.as_bytes())?;
    let out = Command::new("sbatch").arg("--parsable").arg(&file).output().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            Error::Usage(
                "sbatch is not on PATH: the slurm launcher needs a Slurm cluster (or run with --launcher local)"
                    .into(),
            )
        } else {
            Error::io(Path::new("sbatch"), e)
        }
    })?;
    if !out.status.success() {
        return Err(Error::Invalid(format!(
            "sbatch refused {}: {}",
            file.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    // `--parsable` prints `JOBID` or `JOBID;CLUSTER`.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let job = stdout.trim().split(';').next().unwrap_or_default().to_string();
    sweep.record_launch("slurm", Some(job.clone()), runs)?;
    Ok((text, job))
}
