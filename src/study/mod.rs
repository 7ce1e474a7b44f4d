//! A study: the sweeps of one investigation side by side in one directory (`bench/paper/run.sh`
//! makes the paper's), read into its results tables (`uga results DIR`; docs/results.md):
//! every scratch stage's greedy score against random play, every transfer stage against the
//! scratch stage of its game in the same run (equal steps, same seed), every two transfer stages
//! of one game that load alike from different sources against each other, every zero-shot score
//! against random play and against a scratch agent of that game, and what each cost. Every
//! figure is the mean over seeds with its 95% stratified-bootstrap interval, as the seed
//! groups' reports compute them ([`crate::evaluation::stats`]).

mod tables;

use std::path::{Path, PathBuf};

use crate::curriculum::Plan;
use crate::evaluation::EvalResult;
use crate::evaluation::continual::Matrix;
use crate::reporting::Curve;
use crate::run_dir::{EpisodeRecord, RunDir};
use crate::sweep::Sweep;
use crate::{Error, Result};

/// One run of a sweep (one seed), read once.
pub(crate) struct Run {
    pub plan: Plan,
    pub records: Vec<EpisodeRecord>,
    pub matrix: Matrix,
    pub curves: Vec<Curve>,
    pub zero_shot: Vec<EvalResult>,
}

/// One sweep of the study: its directory's name and its runs that have a plan and a log.
pub(crate) struct Arm {
    pub name: String,
    pub runs: Vec<Run>,
    /// Runs of the sweep not started or without a log yet (reported, not hidden).
    pub missing: usize,
}

/// Reads every sweep under `dir` and writes `results.md`, `results.json` and the transfer
/// figures into `out`; returns the markdown.
pub fn write(dir: &Path, out: &Path) -> Result<String> {
    let arms = load(dir)?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let results = tables::Results::compute(&arms, out)?;
    let md = results.markdown(dir);
    crate::fsutil::write_atomic(&out.join("results.md"), md.as_bytes())?;
    let json = serde_json::to_string_pretty(&results).expect("results serialize");
    crate::fsutil::write_atomic(&out.join("results.json"), json.as_bytes())?;
    Ok(md)
}

/// The sweeps directly under `dir`, by name.
fn load(dir: &Path) -> Result<Vec<Arm>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::unreadable(dir, e))?;
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| Some(e.ok()?.path())).collect();
    paths.sort();
    let mut arms = Vec::new();
    for path in paths.iter().filter(|p| p.is_dir()) {
        let Some(sweep) = Sweep::open(path)? else { continue };
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let mut runs = Vec::new();
        for entry in &sweep.runs {
            let run_dir = sweep.run_dir(entry.index);
            if let Some(run) = read_run(&run_dir)? {
                runs.push(run);
            }
        }
        let missing = sweep.runs.len() - runs.len();
        arms.push(Arm { name, runs, missing });
    }
    if arms.is_empty() {
        return Err(Error::input(
            dir,
            "holds no sweep directory; bench/paper/run.sh OUT STEPS makes a study in OUT",
        ));
    }
    Ok(arms)
}

/// A run's plan, log, matrix, curves and zero-shot scores, each file read once; None before it
/// has a plan and a log.
fn read_run(dir: &Path) -> Result<Option<Run>> {
    let log = dir.join("episodes.jsonl");
    if !dir.join("plan.json").exists() || !log.exists() {
        return Ok(None);
    }
    let (run_dir, plan) = RunDir::open(dir)?;
    let records = crate::run_dir::read_log(&log)?;
    let matrix = Matrix::from_log(&plan, &records);
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let curves = crate::reporting::curves_from(&name, Some(&plan), &records);
    let zero_file = run_dir.zero_shot_file();
    let zero_shot = match std::fs::read_to_string(&zero_file) {
        Ok(t) => serde_json::from_str(&t).map_err(|e| {
            Error::input(&zero_file, format!("is not a zero-shot result uga can read ({e})"))
        })?,
        Err(_) => Vec::new(),
    };
    Ok(Some(Run { plan, records, matrix, curves, zero_shot }))
}
