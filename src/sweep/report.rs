//! A sweep's report: its grid settings side by side (each over its seeds, with 95% intervals),
//! then each setting's figures across seeds as a seed group's report has them.

use std::path::{Path, PathBuf};

use super::{Sweep, status};
use crate::Result;
use crate::evaluation::stats::{Aggregate, interval};
use crate::run_dir::read_log;

/// Training episodes per game whose mean is a run's final training return.
const LAST: usize = 100;
const REPS: usize = 10_000;

/// Per game, the mean raw return of the last [`LAST`] training episodes on it in the run.
fn final_training_returns(run: &Path) -> Result<Vec<(String, f64)>> {
    let log = run.join("episodes.jsonl");
    let records = if log.exists() { read_log(&log)? } else { Vec::new() };
    let mut games: Vec<String> = Vec::new();
    for r in records.iter().filter(|r| r.kind == "train") {
        if !games.contains(&r.game) {
            games.push(r.game.clone());
        }
    }
    Ok(games
        .into_iter()
        .map(|g| {
            let returns: Vec<f64> = records
                .iter()
                .filter(|r| r.kind == "train" && r.game == g)
                .map(|r| r.raw_return)
                .collect();
            let tail = &returns[returns.len().saturating_sub(LAST)..];
            (g, tail.iter().sum::<f64>() / tail.len() as f64)
        })
        .collect())
}

/// One grid setting's final training returns: per game, one value per seed that has episodes.
struct SettingRow {
    label: String,
    runs_with_episodes: usize,
    games: Vec<(String, Vec<f64>)>,
}

/// Every setting's row, and every game any run trained, in order of appearance.
fn setting_rows(sweep: &Sweep) -> Result<(Vec<SettingRow>, Vec<String>)> {
    let mut rows = Vec::new();
    let mut games: Vec<String> = Vec::new();
    for (label, runs) in sweep.by_setting() {
        let mut row = SettingRow { label, runs_with_episodes: 0, games: Vec::new() };
        for &i in &runs {
            let returns = final_training_returns(&sweep.run_dir(i))?;
            row.runs_with_episodes += usize::from(!returns.is_empty());
            for (g, v) in returns {
                if !games.contains(&g) {
                    games.push(g.clone());
                }
                match row.games.iter_mut().find(|(x, _)| *x == g) {
                    Some((_, vs)) => vs.push(v),
                    None => row.games.push((g, vec![v])),
                }
            }
        }
        rows.push(row);
    }
    Ok((rows, games))
}

/// The settings side by side: markdown and JSON.
fn settings_table(rows: &[SettingRow], games: &[String]) -> (String, Vec<serde_json::Value>) {
    let mut md = String::from("| setting | runs with episodes |");
    for g in games {
        md.push_str(&format!(" {g} |"));
    }
    md.push_str("\n|---|---|");
    md.push_str(&"---|".repeat(games.len()));
    md.push('\n');
    let mut json = Vec::new();
    for row in rows {
        md.push_str(&format!("| {} | {} |", row.label, row.runs_with_episodes));
        let mut cells = serde_json::Map::new();
        for g in games {
            let Some((_, values)) = row.games.iter().find(|(x, _)| x == g) else {
                md.push_str(" - |");
                continue;
            };
            let seeds: Vec<Vec<f64>> = values.iter().map(|v| vec![*v]).collect();
            let i = interval(&seeds, Aggregate::Mean, REPS, 0.95, 0);
            md.push_str(&format!(
                " {:.2} [{:.2}, {:.2}] (n={}) |",
                i.point,
                i.low,
                i.high,
                values.len()
            ));
            cells.insert(g.clone(), serde_json::json!({ "interval": i, "seeds": values }));
        }
        md.push('\n');
        json.push(serde_json::json!({
            "setting": row.label, "runs_with_episodes": row.runs_with_episodes, "games": cells,
        }));
    }
    (md, json)
}

/// Writes `out/sweep.md`, `out/sweep.json` and, where the runs evaluate after every stage,
/// each setting's across-seeds figures under `out/<setting>/`; returns the markdown.
pub fn write(sweep: &Sweep, out: &Path) -> Result<String> {
    let statuses = status::read(sweep);
    let done = statuses.iter().filter(|s| s.state == status::State::Done).count();
    let mut md = format!(
        "# Sweep `{}`\n\n{} runs ({done} done) of {}: {} grid setting(s) x {} seed(s).\n\n",
        sweep.name,
        sweep.runs.len(),
        sweep.spec.curriculum.display(),
        sweep.by_setting().len(),
        sweep.spec.seeds.as_ref().map_or(1, Vec::len),
    );
    md.push_str(&format!(
        "Final training return per game (mean raw return of its last {LAST} training episodes in a run): mean over the setting's seeds [95% stratified-bootstrap interval].\n\n"
    ));
    let (rows, games) = setting_rows(sweep)?;
    let (table, json_rows) = settings_table(&rows, &games);
    md.push_str(&table);
    std::fs::create_dir_all(out).map_err(|e| crate::Error::io(out, e))?;
    for (label, runs) in sweep.by_setting() {
        // The evaluation matrix across seeds, where the runs have one.
        let dirs: Vec<PathBuf> = runs
            .iter()
            .map(|&i| sweep.run_dir(i))
            .filter(|d| has_stage_end_evaluations(d))
            .collect();
        if dirs.is_empty() {
            continue;
        }
        let sub = out.join(if label == "-" {
            "all".into()
        } else {
            crate::fsutil::file_name_safe(&label)
        });
        let section = crate::reporting::continual::write_seeds(&sub, &sub, &dirs)?;
        md.push_str(&format!("\n# Setting {label}\n\n{section}"));
    }
    let json = serde_json::json!({
        "name": sweep.name, "runs": sweep.runs.len(), "done": done, "settings": json_rows,
    });
    let text = serde_json::to_string_pretty(&json).expect("a report serializes");
    crate::fsutil::write_atomic(&out.join("sweep.json"), text.as_bytes())?;
    crate::fsutil::write_atomic(&out.join("sweep.md"), md.as_bytes())?;
    Ok(md)
}

fn has_stage_end_evaluations(run: &Path) -> bool {
    let log = run.join("episodes.jsonl");
    log.exists() && read_log(&log).is_ok_and(|r| r.iter().any(|r| r.stage_end))
}
