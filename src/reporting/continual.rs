//! The evaluation matrix and continual-learning metrics of a run, written where users look:
//! `eval_matrix.csv` and `cl_metrics.json` in the run directory, a section of `report.md`.

use std::path::Path;

use super::read_log;
use crate::curriculum::run::RunDir;
use crate::evaluation::continual::{self, Matrix, Metrics};
use crate::Result;

/// Writes the run's matrix and metrics beside its log; the markdown for its report, or `None`
/// when the run has no evaluations yet.
pub fn write(run_dir: &Path) -> Result<Option<String>> {
    let (run, plan) = RunDir::open(run_dir)?;
    let log = run.episodes_log();
    let records = if log.exists() { read_log(&log)? } else { Vec::new() };
    let matrix = Matrix::from_log(&plan, &records);
    if matrix.rows.is_empty() {
        return Ok(None);
    }
    let metrics = Metrics::compute(&plan, &matrix, &records);
    crate::fsutil::write_atomic(&run_dir.join("eval_matrix.csv"), matrix.to_csv().as_bytes())?;
    let json = serde_json::json!({ "matrix": matrix, "metrics": metrics });
    let json = serde_json::to_string_pretty(&json).expect("metrics serialize");
    crate::fsutil::write_atomic(&run_dir.join("cl_metrics.json"), json.as_bytes())?;
    Ok(Some(continual::markdown(&matrix, &metrics)))
}
