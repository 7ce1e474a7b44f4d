//! The evaluation matrix and continual-learning metrics of a run, written where users look:
//! `eval_matrix.csv` and `cl_metrics.json` in the run directory, a section of `report.md`.

use std::path::Path;

use super::plot::Heatmap;
use super::read_log;
use crate::Result;
use crate::curriculum::run::RunDir;
use crate::evaluation::continual::{self, Matrix, Metrics};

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
    let figures = run_dir.join("report");
    std::fs::create_dir_all(&figures).map_err(|e| crate::Error::io(&figures, e))?;
    let map = heatmap(&plan.name, &matrix);
    crate::fsutil::write_atomic(&figures.join("eval_matrix.svg"), map.svg().as_bytes())?;
    crate::fsutil::write_atomic(&figures.join("eval_matrix.png"), &map.png())?;
    Ok(Some(continual::markdown(&matrix, &metrics)))
}

/// The matrix as a heatmap: colour by human-normalized score where a reference exists, else by
/// the score over the column's largest absolute score; the mean written in each cell.
fn heatmap(name: &str, matrix: &Matrix) -> Heatmap {
    let scale: Vec<f64> = (0..matrix.games.len())
        .map(|c| {
            matrix
                .rows
                .iter()
                .filter_map(|r| r.cells[c].as_ref())
                .fold(0.0f64, |m, x| m.max(x.mean.abs()))
        })
        .collect();
    let colour = matrix
        .rows
        .iter()
        .map(|r| {
            r.cells
                .iter()
                .enumerate()
                .map(|(c, cell)| {
                    cell.as_ref().map(|x| {
                        x.human_normalized.unwrap_or(if scale[c] > 0.0 {
                            x.mean / scale[c]
                        } else {
                            0.0
                        })
                    })
                })
                .collect()
        })
        .collect();
    let text = matrix
        .rows
        .iter()
        .map(|r| {
            r.cells
                .iter()
                .map(|c| c.as_ref().map(|x| format!("{:.1}", x.mean)).unwrap_or_else(|| "-".into()))
                .collect()
        })
        .collect();
    Heatmap {
        title: format!("{name}: evaluation after every stage"),
        subtitle: "mean raw score; colour: human-normalized score, or score / the column's largest |score| (blue above 0, red below)".into(),
        rows: matrix.rows.iter().map(|r| r.label()).collect(),
        columns: matrix.games.clone(),
        colour,
        text,
    }
}
