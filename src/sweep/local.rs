//! The local launcher: the sweep's unfinished runs as child processes, `jobs` at a time, each
//! `uga sweep run DIR INDEX` limited to its share of the cores so that the runs together do
//! not oversubscribe the machine.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::Sweep;
use crate::{Error, Result};

/// How many runs at once and the threads each gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LocalOptions {
    pub jobs: usize,
    pub threads: usize,
}

impl LocalOptions {
    /// `jobs` runs (default: one per core, at most the runs left) sharing this machine's
    /// cores evenly, one thread each at least.
    pub fn for_machine(jobs: Option<usize>, runs: usize) -> Self {
        let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        let jobs = jobs.unwrap_or(cores).clamp(1, runs.max(1));
        Self { jobs, threads: (cores / jobs).max(1) }
    }
}

/// What the launcher tells its caller as it goes.
#[derive(Debug)]
pub enum Event<'a> {
    Started { index: usize, log: &'a Path },
    Finished { index: usize, outcome: ChildOutcome, log: &'a Path },
}

/// How a child run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChildOutcome {
    Done,
    /// Interrupted with a checkpoint written (exit 130).
    Interrupted,
    /// Any other exit: the code, or `None` if a signal killed it.
    Failed(Option<i32>),
}

/// What a launch did.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Summary {
    pub done: Vec<usize>,
    /// Failed runs with their logs.
    pub failed: Vec<(usize, PathBuf)>,
    /// Runs stopped by the interrupt, and runs not started because of it.
    pub interrupted: Vec<usize>,
}

/// Runs the unfinished runs of `sweep` with `program` (the `uga` binary), `options.jobs` at a
/// time. A failed run is reported and the others go on. When `stop` is set every child is sent
/// SIGTERM (each writes a checkpoint) and no new one starts.
pub fn launch(
    sweep: &Sweep,
    program: &Path,
    options: LocalOptions,
    on_event: &mut dyn FnMut(Event),
    stop: &AtomicBool,
) -> Result<Summary> {
    let mut queue: std::collections::VecDeque<usize> = sweep.unfinished().into();
    let mut running: Vec<(usize, Child, PathBuf)> = Vec::new();
    let mut summary = Summary::default();
    let mut signalled = false;
    while !queue.is_empty() || !running.is_empty() {
        if stop.load(Ordering::Relaxed) {
            if !signalled {
                for (_, child, _) in &running {
                    // SAFETY: sends a signal to a child this process started.
                    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
                }
                summary.interrupted.extend(queue.drain(..));
                signalled = true;
            }
        } else {
            while running.len() < options.jobs
                && let Some(index) = queue.pop_front()
            {
                let log = sweep.log_path(index);
                let child = spawn(sweep, program, index, options.threads, &log)?;
                on_event(Event::Started { index, log: &log });
                running.push((index, child, log));
            }
        }
        let mut still = Vec::with_capacity(running.len());
        for (index, mut child, log) in running {
            match child.try_wait().map_err(|e| Error::io(&log, e))? {
                None => still.push((index, child, log)),
                Some(status) => {
                    let outcome = match status.code() {
                        Some(0) => ChildOutcome::Done,
                        Some(130) => ChildOutcome::Interrupted,
                        code => ChildOutcome::Failed(code),
                    };
                    match outcome {
                        ChildOutcome::Done => summary.done.push(index),
                        ChildOutcome::Interrupted => summary.interrupted.push(index),
                        ChildOutcome::Failed(_) => summary.failed.push((index, log.clone())),
                    }
                    on_event(Event::Finished { index, outcome, log: &log });
                }
            }
        }
        running = still;
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(summary)
}

fn spawn(sweep: &Sweep, program: &Path, index: usize, threads: usize, log: &Path) -> Result<Child> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(|e| Error::io(log, e))?;
    let err = file.try_clone().map_err(|e| Error::io(log, e))?;
    Command::new(program)
        .arg("sweep")
        .arg("run")
        .arg(&sweep.path)
        .arg(index.to_string())
        .arg("--threads")
        .arg(threads.to_string())
        // The learner's thread pool, as `--threads` caps the environments'.
        .env("RAYON_NUM_THREADS", threads.to_string())
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(err)
        // Its own process group: a Ctrl-C reaches the launcher, which stops each child once.
        .process_group(0)
        .spawn()
        .map_err(|e| Error::io(program, e))
}
