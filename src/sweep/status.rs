//! Where each run of a sweep stands, read from its run directory whatever launched it: a run
//! that runs writes `status.json` every few seconds ([`Recorder`]); `finished.json` says it
//! is done.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::Sweep;
use crate::curriculum::{Plan, StagePlan};
use crate::evaluation::EvalResult;
use crate::run_dir::{self, EpisodeRecord};
use crate::train::{Observer, Progress};
use crate::{Error, Result};

/// A run's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Not started.
    Pending,
    Running,
    Done,
    /// Stopped by an error; `uga sweep resume` tries it again.
    Failed,
    /// Stopped by a signal (checkpoint written) or killed; the next launch resumes it.
    Interrupted,
}

impl State {
    pub fn name(self) -> &'static str {
        match self {
            State::Pending => "pending",
            State::Running => "running",
            State::Done => "done",
            State::Failed => "failed",
            State::Interrupted => "interrupted",
        }
    }
}

/// `status.json` in a run directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusFile {
    pub state: State,
    pub pid: u32,
    pub host: String,
    /// Seconds since the Unix epoch of the last write.
    pub updated: u64,
    pub stage: usize,
    pub stages: usize,
    /// Fraction of the whole run done.
    pub done: f64,
    pub steps_per_s: f64,
    pub mean_return: Option<f64>,
    /// Sessions this run has had (a resume, a Slurm requeue) before this one.
    pub sessions: u32,
    pub error: Option<String>,
}

const FILE: &str = "status.json";
/// How often a running run rewrites its status (a heartbeat).
const EVERY: Duration = Duration::from_secs(2);
/// A running status older than this from another host is taken as a lost run.
const STALE_S: u64 = 600;

/// This machine's host name.
pub fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname NUL-terminates within it.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let end = buf.iter().position(|&b| b == 0).unwrap_or(0);
    if ok { String::from_utf8_lossy(&buf[..end]).into_owned() } else { String::new() }
}

fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    let r = unsafe { libc::kill(pid as libc::pid_t, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// The pid of another process of this host that is running the run in `dir` now, if any: its
/// status says `running` here and that process is alive and is uga (a reused pid is not).
pub fn running_here(dir: &Path) -> Option<u32> {
    let f = read_file(dir)?;
    let own = std::process::id();
    let is_uga = || {
        std::fs::read(format!("/proc/{}/cmdline", f.pid))
            .map_or(true, |c| String::from_utf8_lossy(&c).contains("uga"))
    };
    (f.state == State::Running && f.host == hostname() && f.pid != own && alive(f.pid) && is_uga())
        .then_some(f.pid)
}

fn read_file(dir: &Path) -> Option<StatusFile> {
    let text = std::fs::read_to_string(dir.join(FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

/// One run's line of `uga sweep status`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunStatus {
    pub index: usize,
    pub dir: PathBuf,
    pub state: State,
    /// Fraction of the run done, where a session has reported it.
    pub done: Option<f64>,
    pub steps_per_s: Option<f64>,
    pub mean_return: Option<f64>,
    pub error: Option<String>,
}

/// The state of run `index` of `sweep`.
pub fn of_run(sweep: &Sweep, index: usize) -> RunStatus {
    let dir = sweep.run_dir(index);
    let file = read_file(&dir);
    let mut state = match &file {
        _ if run_dir::is_finished(&dir) => State::Done,
        None => State::Pending,
        Some(f) => f.state,
    };
    if let Some(f) = &file
        && state == State::Running
    {
        // A run killed without a word (SIGKILL, a dead node) leaves `running` behind.
        let lost = if f.host == hostname() {
            !alive(f.pid)
        } else {
            crate::fsutil::unix_now() > f.updated + STALE_S
        };
        if lost {
            state = State::Interrupted;
        }
    }
    RunStatus {
        index,
        dir,
        state,
        done: if state == State::Done { Some(1.0) } else { file.as_ref().map(|f| f.done) },
        steps_per_s: file.as_ref().map(|f| f.steps_per_s).filter(|s| *s > 0.0),
        mean_return: file.as_ref().and_then(|f| f.mean_return),
        error: file.and_then(|f| f.error),
    }
}

/// Every run's state.
pub fn read(sweep: &Sweep) -> Vec<RunStatus> {
    (0..sweep.runs.len()).map(|i| of_run(sweep, i)).collect()
}

/// An observer that keeps `status.json` up to date and passes everything on to `inner`. A
/// heartbeat thread rewrites the file every [`EVERY`] whatever the run is doing (training, an
/// evaluation whose episode runs 108,000 frames, a checkpoint), so that a status goes stale only
/// when its process is gone.
pub struct Recorder<'a> {
    dir: PathBuf,
    status: Arc<Mutex<StatusFile>>,
    heartbeat: Option<(Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
    inner: &'a mut dyn Observer,
}

impl<'a> Recorder<'a> {
    /// Marks the run in `dir` running.
    pub fn start(dir: &Path, plan: &Plan, inner: &'a mut dyn Observer) -> Result<Self> {
        let sessions = read_file(dir).map(|f| f.sessions + 1).unwrap_or(0);
        let status = StatusFile {
            state: State::Running,
            pid: std::process::id(),
            host: hostname(),
            updated: crate::fsutil::unix_now(),
            stage: 0,
            stages: plan.stages.len(),
            done: 0.0,
            steps_per_s: 0.0,
            mean_return: None,
            sessions,
            error: None,
        };
        let status = Arc::new(Mutex::new(status));
        write(dir, &status)?;
        let (quit, shared, path) =
            (Arc::new(AtomicBool::new(false)), status.clone(), dir.to_owned());
        let beating = quit.clone();
        let thread = std::thread::spawn(move || {
            while !beating.load(Ordering::Relaxed) {
                std::thread::park_timeout(EVERY);
                // A status that cannot be written must not stop training; the next beat tries.
                let _ = write(&path, &shared);
            }
        });
        Ok(Self { dir: dir.to_path_buf(), status, heartbeat: Some((quit, thread)), inner })
    }

    fn update(&self, change: impl FnOnce(&mut StatusFile)) {
        change(&mut self.status.lock().unwrap_or_else(|e| e.into_inner()));
    }

    /// Records how the session ended.
    pub fn finish<T>(&mut self, result: &Result<T>) -> Result<()> {
        self.stop_heartbeat();
        self.update(|s| {
            s.state = match result {
                Ok(_) => State::Done,
                Err(Error::Interrupted) => State::Interrupted,
                Err(_) => State::Failed,
            };
            if let Err(e) = result
                && !matches!(e, Error::Interrupted)
            {
                s.error = Some(e.to_string());
            }
            if s.state == State::Done {
                s.done = 1.0;
            }
        });
        write(&self.dir, &self.status)
    }

    fn stop_heartbeat(&mut self) {
        if let Some((quit, thread)) = self.heartbeat.take() {
            quit.store(true, Ordering::Relaxed);
            thread.thread().unpark();
            let _ = thread.join();
        }
    }
}

impl Drop for Recorder<'_> {
    fn drop(&mut self) {
        self.stop_heartbeat();
    }
}

fn write(dir: &Path, status: &Mutex<StatusFile>) -> Result<()> {
    let json = {
        let mut s = status.lock().unwrap_or_else(|e| e.into_inner());
        s.updated = crate::fsutil::unix_now();
        serde_json::to_string_pretty(&*s).expect("a status serializes")
    };
    crate::fsutil::write_atomic(&dir.join(FILE), json.as_bytes())
}

impl Observer for Recorder<'_> {
    fn stage_started(&mut self, index: usize, stage: &StagePlan) {
        self.update(|s| s.stage = index);
        self.inner.stage_started(index, stage);
    }
    fn progress(&mut self, p: &Progress) {
        self.update(|s| {
            s.done = p.run_done.unwrap_or((p.stage as f64 + p.done) / s.stages.max(1) as f64);
            s.steps_per_s = p.steps_per_s;
            s.mean_return = p.mean_return;
        });
        self.inner.progress(p);
    }
    fn episode(&mut self, r: &EpisodeRecord) {
        self.inner.episode(r);
    }
    fn stage_finished(&mut self, index: usize, checkpoint: &Path) {
        self.inner.stage_finished(index, checkpoint);
    }
    fn evaluated(&mut self, r: &EvalResult) {
        self.inner.evaluated(r);
    }
    fn notice(&mut self, message: &str) {
        self.inner.notice(message);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_heartbeat_rewrites_the_status_while_nothing_reports_progress() {
        let text = "name = \"hb\"\n[[stage]]\nname = \"a\"\ngames = [\"ToyDodge\"]\nbudget = { steps = 10 }\n";
        let plan = crate::curriculum::parse(text, Path::new("hb.toml"), 1.0).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut quiet = crate::train::Quiet;
        let mut recorder = Recorder::start(dir.path(), &plan, &mut quiet).unwrap();
        let first = read_file(dir.path()).unwrap().updated;
        std::thread::sleep(EVERY * 2 + Duration::from_millis(200));
        let later = read_file(dir.path()).unwrap();
        assert!(later.updated > first && later.state == State::Running, "{first} {later:?}");
        assert_eq!(running_here(dir.path()), None, "this process's own run is not another's");
        recorder.finish(&Ok(())).unwrap();
        assert_eq!(read_file(dir.path()).unwrap().state, State::Done);
    }
}
