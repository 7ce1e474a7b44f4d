//! Everything that runs in the embedded Python interpreter; this folder is the only place that
//! touches pyo3. [`pip`] installs the lock's pinned packages into uga's own directory,
//! [`install`] puts ale-py there on first use and readies the interpreter, [`ale`] runs Atari
//! games through ale-py, [`minatar`] runs MinAtar's games.

pub mod ale;
mod install;
pub mod minatar;
pub mod pip;

use std::path::PathBuf;
use std::sync::OnceLock;

use pyo3::prelude::*;

pub use ale::{AleFlavourEnv, AleVecEnv, ReferenceVectorEnv, catalog, game_spec, rom_ids};
pub(crate) use install::install_lock;
pub use install::{ALE_PY_VERSION, announce_install, ensure_gymnasium, ensure_ready};
pub use minatar::MinAtarVecEnv;
pub use pip::{Location, install_group, install_group_from};

use crate::Error;

/// The Python interpreter pyo3 was linked against; pip must install for this one.
const PYTHON: &str = env!("UGA_PYTHON");

type Notice = Box<dyn Fn(&str) + Send + Sync>;
static NOTICE: OnceLock<Notice> = OnceLock::new();

/// Lets the application say something when ale-py is installed on first use (the library
/// itself never prints).
pub fn set_notice_handler(f: impl Fn(&str) + Send + Sync + 'static) {
    let _ = NOTICE.set(Box::new(f));
}

/// Passes `message` to the application's notice handler, if it set one, the first time this
/// process gives it: a fallback is one fact however many agents meet it (a run's time estimate
/// makes an agent before the run makes its own).
pub(crate) fn notice(message: &str) {
    static GIVEN: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
    let Some(n) = NOTICE.get() else { return };
    let mut given = GIVEN.lock().unwrap_or_else(|e| e.into_inner());
    if !given.iter().any(|m| m == message) {
        given.push(message.to_string());
        drop(given);
        n(message);
    }
}

/// Where uga keeps its own Python packages: `$UGA_HOME/python`, by default `.uga/python` in the
/// project directory.
pub fn python_dir() -> PathBuf {
    crate::uga_home().join("python")
}

fn format_py_err(py: Python<'_>, err: &PyErr) -> String {
    let tb = err.traceback(py).and_then(|t| t.format().ok()).unwrap_or_default();
    format!("{tb}{err}")
}

fn py_err(context: impl Into<String>) -> impl FnOnce(PyErr) -> Error {
    let context = context.into();
    move |e| Error::Python { context, message: Python::attach(|py| format_py_err(py, &e)) }
}

/// The Python interpreter uga runs ale-py in.
pub fn python_executable() -> &'static str {
    PYTHON
}
