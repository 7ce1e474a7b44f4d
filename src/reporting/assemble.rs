//! The reports as assembled: one run's (`report.md` beside `report/`, what the trainer writes
//! after each stage and `uga report RUN` rewrites), and `uga report`'s over several runs and
//! seed groups.

use std::path::{Path, PathBuf};

use crate::Result;
use crate::evaluation::EvalResult;
use crate::run_dir::{Group, RunDir};

/// Figures and tables of one run into `RUN/report/`, its TensorBoard file, and `RUN/report.md`
/// with the evaluation matrix and the zero-shot results; returns `report.md`'s text.
pub fn write_run_report(run: &RunDir, name: &str) -> Result<String> {
    let body = super::write_report(std::slice::from_ref(&run.path), &run.path.join("report"))?;
    let mut text = format!(
        "# Run `{name}`\n\nFigures: `report/*.svg`; table as CSV: `report/rewards.csv`.\n\n{body}"
    );
    if let Some(section) = super::continual::write(&run.path)? {
        text.push('\n');
        text.push_str(&section);
    }
    if let Ok(t) = std::fs::read_to_string(run.zero_shot_file())
        && let Ok(results) = serde_json::from_str::<Vec<EvalResult>>(&t)
    {
        text.push_str(&zero_shot_table(&results));
    }
    crate::fsutil::write_atomic(&run.path.join("report.md"), text.as_bytes())?;
    Ok(text)
}

fn zero_shot_table(results: &[EvalResult]) -> String {
    let mut text = String::from(
        "\n## Zero-shot\n\n| game | episodes | mean | std | human-normalized |\n|---|---|---|---|---|\n",
    );
    for r in results {
        let hns =
            r.human_normalized.map(|h| format!("{h:.3}")).unwrap_or_else(|| "no reference".into());
        text.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} | {hns} |\n",
            r.game, r.episodes, r.mean, r.std
        ));
    }
    text
}

/// `uga report DIR...` for runs and seed groups (a sweep has its own,
/// `sweep::report::write`): one run alone gets its run report; several are laid side
/// by side in `out` (default: the first one's `report/`), a seed group stands for its runs
/// and adds the figures across seeds, several runs of one curriculum count as seeds too, and
/// `baseline` (a scratch run) adds forward transfer. Returns the text to show and where the
/// files went.
pub fn report_runs(
    dirs: &[PathBuf],
    out: Option<&Path>,
    baseline: Option<&Path>,
) -> Result<(String, PathBuf)> {
    let default_out = dirs[0].join("report");
    let out = out.map_or(default_out.clone(), Path::to_path_buf);
    let mut run_dirs = Vec::new();
    let mut groups = Vec::new();
    for d in dirs {
        match Group::open(d)? {
            Some(g) => {
                run_dirs.extend(g.runs());
                groups.push(g);
            }
            None => run_dirs.push(d.clone()),
        }
    }
    let one_run = groups.is_empty() && run_dirs.len() == 1 && out == default_out;
    let mut text = if one_run {
        let (dir, plan) = RunDir::open(&run_dirs[0])?;
        super::tensorboard::write(&dir.path)?;
        write_run_report(&dir, &plan.name)?
    } else {
        side_by_side(&run_dirs, &out)?
    };
    for g in &groups {
        let section = super::continual::write_seeds(&g.path, &g.path.join("report"), &g.runs())?;
        text.push_str(&format!("\n# Seed group {}\n\n{section}", g.path.display()));
    }
    if groups.is_empty() && run_dirs.len() > 1 {
        let names: Vec<String> =
            run_dirs.iter().map(|d| RunDir::open(d).map(|(_, p)| p.name)).collect::<Result<_>>()?;
        if names.iter().all(|n| *n == names[0]) {
            let section = super::continual::write_seeds(&out, &out, &run_dirs)?;
            text.push_str(&format!("\n# {} runs of `{}`\n\n{section}", run_dirs.len(), names[0]));
        }
    }
    if let Some(b) = baseline {
        text.push('\n');
        text.push_str(&super::continual::forward_transfer_section(&run_dirs, b)?);
    }
    Ok((text, out))
}

/// Several runs' curves in one report in `out`, then each run's evaluation matrix.
fn side_by_side(run_dirs: &[PathBuf], out: &Path) -> Result<String> {
    let mut text = super::write_report(run_dirs, out)?;
    for dir in run_dirs {
        super::tensorboard::write(dir)?;
        if let Some(section) = super::continual::write(dir)? {
            text.push_str(&format!("\n# {}\n\n{section}", dir.display()));
        }
    }
    Ok(text)
}
