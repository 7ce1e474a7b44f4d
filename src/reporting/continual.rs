//! The evaluation matrix and continual-learning metrics of a run, written where users look:
//! `eval_matrix.csv` and `cl_metrics.json` in the run directory, a section of `report.md`.

use std::path::Path;

use super::plot::Heatmap;
use crate::Result;
use crate::evaluation::continual::{self, GameMetrics, Matrix, Metrics};
use crate::evaluation::stats::{Aggregate, Interval, interval};
use crate::run_dir::{RunDir, read_log};

/// A run's plan, episode log and evaluation matrix.
fn load(
    run_dir: &Path,
) -> Result<(crate::curriculum::Plan, Vec<crate::run_dir::EpisodeRecord>, Matrix)> {
    let (run, plan) = RunDir::open(run_dir)?;
    let log = run.episodes_log();
    let records = if log.exists() { read_log(&log)? } else { Vec::new() };
    let matrix = Matrix::from_log(&plan, &records);
    Ok((plan, records, matrix))
}

/// Per column, the largest absolute mean score in any of `matrices`: the scale of games
/// without a human reference.
fn column_scales(matrices: &[Matrix]) -> Vec<f64> {
    let columns = matrices.first().map_or(0, |m| m.games.len());
    (0..columns)
        .map(|c| {
            let cells = matrices
                .iter()
                .flat_map(|m| m.rows.iter().filter_map(move |r| r.cells[c].as_ref()));
            cells.fold(0.0f64, |a, x| a.max(x.mean.abs()))
        })
        .collect()
}

/// A cell on one scale across games: human-normalized where a reference exists, otherwise the
/// mean over the column's `scale`.
fn normalized(cell: &crate::evaluation::continual::Cell, scale: f64) -> f64 {
    cell.human_normalized.unwrap_or(if scale > 0.0 { cell.mean / scale } else { 0.0 })
}

/// Writes the run's matrix and metrics beside its log; the markdown for its report, or `None`
/// when the run has no evaluations yet.
pub fn write(run_dir: &Path) -> Result<Option<String>> {
    let (plan, records, matrix) = load(run_dir)?;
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
    write_figure(
        &figures,
        "eval_over_run",
        over_run_figure(&plan.name, std::slice::from_ref(&matrix)),
    )?;
    Ok(Some(continual::markdown(&matrix, &metrics)))
}

/// The matrix as a heatmap: colour by human-normalized score where a reference exists, else by
/// the score over the column's largest absolute score; the mean written in each cell.
fn heatmap(name: &str, matrix: &Matrix) -> Heatmap {
    let scale = column_scales(std::slice::from_ref(matrix));
    let colour = matrix
        .rows
        .iter()
        .map(|r| {
            r.cells
                .iter()
                .zip(&scale)
                .map(|(cell, &s)| cell.as_ref().map(|x| normalized(x, s)))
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

/// The figures of a seed group across its runs: per game the final score, the score after its
/// own training and the forgetting as mean and IQM over seeds with stratified-bootstrap 95%
/// intervals, and the aggregates of every game's normalized final score (the method of
/// `rliable`). Writes `seeds.json` into `out` and the figure into `figures`; returns the
/// markdown. `runs` are the seeds of one curriculum: a group's runs, or run directories named
/// together.
pub fn write_seeds(out: &Path, figures: &Path, runs: &[std::path::PathBuf]) -> Result<String> {
    const REPS: usize = 10_000;
    let mut per_run: Vec<Metrics> = Vec::new();
    let mut matrices: Vec<Matrix> = Vec::new();
    for dir in runs {
        let (plan, records, matrix) = load(dir)?;
        if matrix.stage_ends().count() > 0 {
            per_run.push(Metrics::compute(&plan, &matrix, &records));
            matrices.push(matrix);
        }
    }
    let mut md = String::from("## Across seeds\n\n");
    let curves = super::write_seed_curves(figures, runs)?;
    if !curves.is_empty() {
        md.push_str(&format!(
            "Training return of every stage and game across the seeds, mean with a 95% bootstrap band: {}.\n\n",
            curves.iter().map(|c| format!("`{c}.png`")).collect::<Vec<_>>().join(", ")
        ));
    }
    if per_run.is_empty() {
        md.push_str("No run of the group has a stage-end evaluation yet.\n");
        return Ok(md);
    }
    if per_run.len() == 1 {
        md.push_str("A single seed: the intervals below are that seed's value, not a confidence interval.\n\n");
    }
    md.push_str(&format!("{} seeds; 95% intervals from {REPS} stratified bootstrap resamples of the seeds.\n\n| game | final: mean [95% CI] | final: IQM [95% CI] | after own training: mean [95% CI] | forgetting: mean [95% CI] |\n|---|---|---|---|---|\n", per_run.len()));
    let (games_md, json_games) = per_game_across_seeds(&per_run, REPS);
    md.push_str(&games_md);
    let (aggregates_md, json_aggregates) = aggregates_across_seeds(&per_run, REPS);
    md.push_str(&aggregates_md);
    let (cells_md, cells) = matrix_across_seeds(&matrices, REPS);
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    write_figure(figures, "eval_over_run", over_run_figure(&name, &matrices))?;
    md.push_str(&cells_md);
    let json = serde_json::json!({
        "seeds": per_run.len(), "games": json_games, "normalized_final": json_aggregates, "matrix": cells,
    });
    let text = serde_json::to_string_pretty(&json).expect("figures serialize");
    std::fs::create_dir_all(out).map_err(|e| crate::Error::io(out, e))?;
    crate::fsutil::write_atomic(&out.join("seeds.json"), text.as_bytes())?;
    Ok(md)
}

/// `point [low, high]`, or `-` where there is no interval.
fn show(i: Option<Interval>) -> String {
    match i {
        Some(i) => format!("{:.2} [{:.2}, {:.2}]", i.point, i.low, i.high),
        None => "-".into(),
    }
}

/// Per game of the first run, over the seeds: the final score (mean and IQM), the score after
/// its own training and the forgetting, as table rows and as JSON.
fn per_game_across_seeds(per_run: &[Metrics], reps: usize) -> (String, Vec<serde_json::Value>) {
    let mut md = String::new();
    let mut json = Vec::new();
    for game in per_run[0].games.iter().map(|g| g.game.as_str()) {
        // One value per seed, or none where some seed lacks it.
        let at = |pick: &dyn Fn(&GameMetrics) -> Option<f64>, a: Aggregate| {
            let table: Option<Vec<Vec<f64>>> = per_run
                .iter()
                .map(|m| m.games.iter().find(|g| g.game == game).and_then(pick).map(|v| vec![v]))
                .collect();
            table.map(|t| interval(&t, a, reps, 0.95, 0))
        };
        let final_mean = at(&|g| g.final_score, Aggregate::Mean);
        let final_iqm = at(&|g| g.final_score, Aggregate::Iqm);
        let own = at(&|g| g.after_own_training, Aggregate::Mean);
        let forgetting = at(&|g| g.forgetting, Aggregate::Mean);
        md.push_str(&format!(
            "| {game} | {} | {} | {} | {} |\n",
            show(final_mean),
            show(final_iqm),
            show(own),
            show(forgetting)
        ));
        json.push(serde_json::json!({
            "game": game, "final_mean": final_mean, "final_iqm": final_iqm,
            "after_own_training_mean": own, "forgetting_mean": forgetting,
        }));
    }
    (md, json)
}

/// Every game's final score on one scale (human-normalized where a reference exists,
/// otherwise over the largest absolute final score any seed reached on it), aggregated over
/// games and seeds by each of rliable's aggregates.
fn aggregates_across_seeds(
    per_run: &[Metrics],
    reps: usize,
) -> (String, serde_json::Map<String, serde_json::Value>) {
    let scale = |game: &str| {
        per_run
            .iter()
            .filter_map(|r| r.games.iter().find(|x| x.game == game).and_then(|x| x.final_score))
            .fold(0.0f64, |a, v| a.max(v.abs()))
    };
    let normalized: Vec<Vec<f64>> = per_run
        .iter()
        .map(|m| {
            m.games
                .iter()
                .map(|g| {
                    let s = scale(&g.game);
                    g.final_human_normalized
                        .or(g.final_score.map(|f| if s > 0.0 { f / s } else { 0.0 }))
                        .unwrap_or(0.0)
                })
                .collect()
        })
        .collect();
    let mut md = String::from(
        "\nAll games' normalized final scores (human-normalized where a reference exists, else over the largest absolute final score of any seed):\n\n| aggregate | value [95% CI] |\n|---|---|\n",
    );
    let mut json = serde_json::Map::new();
    for a in Aggregate::ALL {
        let i = interval(&normalized, a, reps, 0.95, 0);
        md.push_str(&format!("| {} | {} |\n", a.name(), show(Some(i))));
        json.insert(a.name().to_string(), serde_json::to_value(i).expect("an interval serializes"));
    }
    (md, json)
}

/// The stage-end rows of the matrix across seeds: per cell the mean score over the seeds with
/// its 95% stratified-bootstrap interval. Rows are matched by position (one plan, one row per
/// stage); a cell some seed lacks is left out.
fn matrix_across_seeds(matrices: &[Matrix], reps: usize) -> (String, serde_json::Value) {
    let Some(first) = matrices.first() else { return (String::new(), serde_json::Value::Null) };
    let ends: Vec<Vec<&crate::evaluation::continual::Row>> =
        matrices.iter().map(|m| m.stage_ends().collect()).collect();
    let rows = ends.iter().map(Vec::len).min().unwrap_or(0);
    let mut md = String::from(
        "\nThe evaluation matrix across seeds (stage-end rows): mean raw score [95% CI].\n\n| point |",
    );
    for g in &first.games {
        md.push_str(&format!(" {g} |"));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|".repeat(first.games.len()));
    md.push('\n');
    let mut json_rows = Vec::new();
    for i in 0..rows {
        md.push_str(&format!("| {} |", ends[0][i].label()));
        let mut json_cells = Vec::new();
        for c in 0..first.games.len() {
            let seeds: Option<Vec<Vec<f64>>> = ends
                .iter()
                .map(|rows| rows[i].cells.get(c).cloned().flatten().map(|x| vec![x.mean]))
                .collect();
            let cell = seeds.map(|table| interval(&table, Aggregate::Mean, reps, 0.95, 0));
            match cell {
                Some(x) => md.push_str(&format!(" {:.1} [{:.1}, {:.1}] |", x.point, x.low, x.high)),
                None => md.push_str(" - |"),
            }
            json_cells.push(serde_json::to_value(cell).expect("an interval serializes"));
        }
        md.push('\n');
        json_rows.push(serde_json::json!({ "point": ends[0][i].label(), "cells": json_cells }));
    }
    (md, serde_json::Value::Array(json_rows))
}

/// Continual World's forward transfer of every training curve of `run_dirs` against the
/// scratch curve of the same game in `baseline` (its first from-scratch stage of that game, or
/// else its first stage of it), as markdown.
pub fn forward_transfer_section(
    run_dirs: &[std::path::PathBuf],
    baseline: &Path,
) -> Result<String> {
    let base = super::curves(baseline)?;
    let mut md = format!(
        "## Forward transfer against {} (Continual World)\n\n`(AUC - AUC_scratch) / (1 - AUC_scratch)` of the training curves, returns normalized to [0, 1] over both (docs/evaluation.md).\n\n| run | stage | game | episodes compared | forward transfer |\n|---|---|---|---|---|\n",
        baseline.display()
    );
    for dir in run_dirs {
        for c in super::curves(dir)? {
            let same = base.iter().filter(|b| b.game == c.game);
            let Some(b) = same.clone().find(|b| b.scratch).or_else(|| same.clone().next()) else {
                continue;
            };
            let n = c.returns.len().min(b.returns.len());
            let ft = continual::forward_transfer(&c.returns, &b.returns)
                .map(|f| format!("{f:.3}"))
                .unwrap_or_else(|| "-".into());
            md.push_str(&format!("| {} | {} | {} | {n} | {ft} |\n", c.run, c.stage, c.game));
        }
    }
    Ok(md)
}

/// Every game's evaluation score over the whole run on one figure: human-normalized where a
/// reference exists, otherwise over the column's largest absolute score; stage ends dashed.
/// With several seeds (matrices), each point is the mean over the seeds (rows matched by
/// position, agent steps averaged) with its 95% stratified-bootstrap band.
pub fn over_run_figure(name: &str, matrices: &[Matrix]) -> Option<(String, Vec<u8>)> {
    let first = matrices.first()?;
    let rows = matrices.iter().map(|m| m.rows.len()).min().unwrap_or(0);
    if rows == 0 {
        return None;
    }
    let games = first.games.len();
    let scale = column_scales(matrices);
    let norm = |c: usize, x: &crate::evaluation::continual::Cell| normalized(x, scale[c]);
    let steps = |i: usize| {
        matrices.iter().map(|m| m.rows[i].agent_steps as f64).sum::<f64>() / matrices.len() as f64
    };
    let series = (0..games)
        .map(|c| {
            let mut points = Vec::new();
            let mut band = Vec::new();
            for i in 0..rows {
                let seeds: Option<Vec<Vec<f64>>> = matrices
                    .iter()
                    .map(|m| m.rows[i].cells[c].as_ref().map(|x| vec![norm(c, x)]))
                    .collect();
                let Some(table) = seeds else { continue };
                let ci = interval(&table, Aggregate::Mean, 2_000, 0.95, 0);
                points.push((steps(i), ci.point));
                band.push((ci.low, ci.high));
            }
            super::plot::XySeries {
                label: first.games[c].clone(),
                points,
                band: (matrices.len() > 1).then_some(band),
                colour: super::plot::PALETTE[c % super::plot::PALETTE.len()].into(),
            }
        })
        .collect::<Vec<_>>();
    let marks: Vec<f64> = (0..rows).filter(|&i| first.rows[i].stage_end).map(steps).collect();
    let seeds = if matrices.len() > 1 {
        format!(", mean of {} seeds with 95% band", matrices.len())
    } else {
        String::new()
    };
    let title = format!("{name}: every game over the run{seeds}");
    Some(super::plot::xy_plot(
        &title,
        ("agent steps (dashed: stage ends)", "normalized score"),
        &series,
        &marks,
    ))
}

fn write_figure(dir: &Path, stem: &str, figure: Option<(String, Vec<u8>)>) -> Result<()> {
    let Some((svg, png)) = figure else { return Ok(()) };
    std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    crate::fsutil::write_atomic(&dir.join(format!("{stem}.svg")), svg.as_bytes())?;
    crate::fsutil::write_atomic(&dir.join(format!("{stem}.png")), &png)
}
