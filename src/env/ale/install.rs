//! ale-py and the other Python packages uga uses, installed into its own directory on first
//! use with the interpreter pyo3 was linked against, under a file lock.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use pyo3::prelude::*;
use pyo3::types::PyList;

use super::{NOTICE, PYTHON, format_py_err, python_dir};
use crate::{Error, Result};

/// The ale-py release uga is built and tested against.
pub const ALE_PY_VERSION: &str = "0.12.1";

static READY: OnceLock<std::result::Result<(), String>> = OnceLock::new();

fn install_command(dir: &std::path::Path) -> String {
    format!("{PYTHON} -m pip install --target {} ale-py=={ALE_PY_VERSION}", dir.display())
}

/// Installs the pinned ale-py into [`python_dir`] unless it is there, then puts that directory
/// first on the embedded interpreter's `sys.path`.
pub fn ensure_ready() -> Result<()> {
    let dir = python_dir();
    READY
        .get_or_init(|| {
            let marker = dir.join(format!("ale_py-{ALE_PY_VERSION}.dist-info"));
            // Runs of a sweep start together: one installs, the others wait for it.
            let _lock = if marker.exists() { None } else { Some(install_lock(&dir)?) };
            if !marker.exists() {
                if let Some(n) = NOTICE.get() {
                    n(&format!(
                        "installing ale-py {ALE_PY_VERSION} into {} (first use only)",
                        dir.display()
                    ));
                }
                pip(&dir, &[&format!("ale-py=={ALE_PY_VERSION}")])?;
                if !marker.exists() {
                    return Err(format!("pip ran but {} is missing", marker.display()));
                }
            }
            Python::attach(|py| -> PyResult<()> {
                let sys = py.import("sys")?;
                let path = sys.getattr("path")?.cast_into::<PyList>()?;
                path.insert(0, dir.to_string_lossy().as_ref())?;
                let ale = py.import("ale_py")?;
                ale.getattr("ALEInterface")?.call_method1(
                    "setLoggerMode",
                    (ale.getattr("LoggerMode")?.getattr("Error")?,),
                )?;
                Ok(())
            })
            .map_err(|e| Python::attach(|py| format_py_err(py, &e)))
        })
        .clone()
        .map_err(|reason| Error::AleSetup { reason, command: install_command(&dir) })
}

/// An exclusive lock on `DIR.lock` beside an install directory, held while the value lives
/// (closing the file releases it).
pub(crate) fn install_lock(dir: &Path) -> std::result::Result<std::fs::File, String> {
    use std::os::fd::AsRawFd;
    let mut path = dir.as_os_str().to_owned();
    path.push(".lock");
    let path = PathBuf::from(path);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| format!("{}: {e}", parent.display()))?;
    }
    let file = std::fs::File::create(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    // SAFETY: flock on a descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) } != 0 {
        return Err(format!("{}: {}", path.display(), std::io::Error::last_os_error()));
    }
    Ok(file)
}

/// ale-py's Python `AtariVectorEnv` (the reference side of the benchmarks) needs gymnasium.
pub fn ensure_gymnasium() -> Result<()> {
    ensure_ready()?;
    let dir = python_dir();
    if !dir.join("gymnasium").exists() {
        pip_install(&dir, "gymnasium")?;
    }
    Ok(())
}

/// `python -m pip install --target DIR SPEC` with uga's interpreter.
pub fn pip_install(dir: &Path, spec: &str) -> Result<()> {
    pip_install_all(dir, &[spec])
}

/// Several packages in one `pip install`, so that pip resolves them together.
pub fn pip_install_all(dir: &Path, specs: &[&str]) -> Result<()> {
    pip(dir, specs).map_err(|reason| Error::AleSetup {
        reason,
        command: format!("{PYTHON} -m pip install --target {} {}", dir.display(), specs.join(" ")),
    })
}

/// `pip install --target DIR SPEC`, each line pip prints (what it collects, downloads and
/// installs) passed on to the notice handler as it comes, so that a long install shows where it
/// is.
fn pip(dir: &Path, specs: &[&str]) -> std::result::Result<(), String> {
    pip_into("--target", dir, specs)
}

/// `pip install --prefix DIR SPEC...` (a package whose files go beside `lib/`, as oneDNN's
/// shared library does, which `--target` drops), its lines reported as [`pip`]'s are.
pub(crate) fn pip_prefix(dir: &Path, specs: &[&str]) -> std::result::Result<(), String> {
    pip_into("--prefix", dir, specs)
}

fn pip_into(flag: &str, dir: &Path, specs: &[&str]) -> std::result::Result<(), String> {
    use std::io::BufRead;
    let mut child = std::process::Command::new(PYTHON)
        .args([
            "-m",
            "pip",
            "install",
            "--progress-bar",
            "off",
            "--disable-pip-version-check",
            "--no-warn-script-location",
            flag,
        ])
        .arg(dir)
        .args(specs)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| format!("could not run {PYTHON}: {e}"))?;
    let stderr = child.stderr.take().expect("piped");
    let errors = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let stdout = child.stdout.take().expect("piped");
    for line in std::io::BufReader::new(stdout).lines().map_while(|l| l.ok()) {
        let line = line.trim();
        let worth_saying = ["Collecting", "Downloading", "Installing", "Successfully"];
        if let Some(n) = NOTICE.get()
            && worth_saying.iter().any(|w| line.starts_with(w))
        {
            n(&format!("pip: {line}"));
        }
    }
    let status = child.wait().map_err(|e| format!("pip did not finish: {e}"))?;
    let errors = errors.join().unwrap_or_default();
    if !status.success() {
        return Err(format!("pip failed:\n{}", errors.trim()));
    }
    Ok(())
}

/// Says, before a long install starts, what it installs, where and roughly how big it is.
pub fn announce_install(what: &str) {
    if let Some(n) = NOTICE.get() {
        n(what);
    }
}
