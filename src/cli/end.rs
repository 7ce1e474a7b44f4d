//! How interruptible work ends: SIGINT and SIGTERM set [`STOP`], which the library polls and
//! answers with a checkpoint; the result becomes an exit code.

use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

pub static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

pub fn install_signal_handlers() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// `uga ... | head` ends quietly, as other command-line tools do, when the reader closes the
/// pipe: Rust ignores SIGPIPE, so every later print would panic on the broken pipe instead.
pub fn end_quietly_on_closed_pipe() {
    // SAFETY: restoring a signal's default disposition.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

pub fn stopped() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Reports how a run (or a seed group) in `run_dir` ended.
pub fn finish_run<T>(result: uga::Result<T>, run_dir: &Path) -> anyhow::Result<ExitCode> {
    let interrupted = format!(
        "interrupted; checkpoint written. Continue with:\n  uga resume {}",
        run_dir.display()
    );
    report_end(result, &format!("run finished: {}", run_dir.display()), &interrupted)
}

/// The exit-code contract for work that can be interrupted: `finished` on stdout and 0, the
/// `interrupted` line on stderr and 130, or the error (1 or 2, decided in `main`).
pub fn report_end<T>(
    result: uga::Result<T>,
    finished: &str,
    interrupted: &str,
) -> anyhow::Result<ExitCode> {
    match result {
        Ok(_) => {
            println!("{finished}");
            Ok(ExitCode::SUCCESS)
        }
        Err(uga::Error::Interrupted) => {
            eprintln!("{interrupted}");
            Ok(ExitCode::from(130))
        }
        Err(e) => Err(e.into()),
    }
}
