//! The report of one or more run directories: paper-style figures and tables per stage and
//! game, curves of one game side by side, and transfer metrics against scratch.

use std::path::{Path, PathBuf};

use super::{Curve, across_seeds, against_scratch, curves, plot};
use crate::evaluation::stats::{moving_average, moving_band};
use crate::fsutil::slug;
use crate::{Error, Result};

/// Writes the plots, tables and transfer metrics of `run_dirs` into `out` and returns the
/// markdown summary. Paper-style figures per stage and game (reward, duration, loss with the
/// 100-episode moving average), one figure per game laying all its curves side by side, the
/// reward-at-episode table (markdown and CSV), and transfer metrics of every curve against the
/// first scratch curve of the same game.
pub fn write_report(run_dirs: &[PathBuf], out: &Path) -> Result<String> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let mut all = Vec::new();
    for d in run_dirs {
        all.extend(curves(d)?);
    }
    let mut md = returns_at_episodes(&all, out)?;
    for c in &all {
        write_curve_figures(c, out)?;
    }
    md.push_str(&transfer_against_scratch(&all, out)?);
    crate::fsutil::write_atomic(&out.join("report.md"), md.as_bytes())?;
    Ok(md)
}

/// The moving-average return of every curve at episodes 100..500 and at its end, as markdown
/// (returned) and as `rewards.csv`.
fn returns_at_episodes(all: &[Curve], out: &Path) -> Result<String> {
    let at = [100usize, 200, 300, 400, 500];
    let mut md =
        String::from("## Moving-average (100) raw return at episode\n\n| run | stage | game |");
    let mut csv = String::from("run,stage,game");
    for e in at {
        md.push_str(&format!(" ep {e} |"));
        csv.push_str(&format!(",ep{e}"));
    }
    md.push_str(" last |\n|---|---|---|");
    md.push_str(&"---|".repeat(at.len() + 1));
    md.push('\n');
    csv.push_str(",last\n");
    for c in all {
        let ma = moving_average(&c.returns, 100);
        md.push_str(&format!("| {} | {} | {} |", c.run, c.stage, c.game));
        csv.push_str(&format!("{},{},{}", c.run, c.stage, c.game));
        for e in at.iter().map(|e| ma.get(e - 1)).chain([ma.last()]) {
            md.push_str(&e.map_or(" - |".into(), |v| format!(" {v:.2} |")));
            csv.push_str(&e.map_or(",".into(), |v| format!(",{v:.4}")));
        }
        md.push('\n');
        csv.push('\n');
    }
    crate::fsutil::write_atomic(&out.join("rewards.csv"), csv.as_bytes())?;
    Ok(md)
}

/// A curve's paper-style figures: reward, duration and loss by episode, each with its
/// 100-episode moving average and 95% band.
fn write_curve_figures(c: &Curve, out: &Path) -> Result<()> {
    let base = format!("{}_{}", slug(&c.stage), slug(&c.game));
    for (what, values, label) in [
        ("reward", &c.returns, "raw return"),
        ("duration", &c.lengths, "agent steps"),
        ("loss", &c.losses, "mean loss"),
    ] {
        let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
        let series = [
            plot::Series {
                label: what.into(),
                values: finite.clone(),
                colour: plot::PALETTE[0].into(),
                faint: true,
                band: None,
            },
            plot::Series {
                label: "moving average (100), 95% CI".into(),
                values: moving_average(&finite, 100),
                colour: plot::PALETTE[1].into(),
                faint: false,
                band: Some(moving_band(&finite, 100)),
            },
        ];
        let title = format!("{}: {} ({})", c.game, what, c.stage);
        write_line_figure(out, &format!("{base}_{what}"), &title, label, &series)?;
    }
    Ok(())
}

/// Per game: its curves side by side (`compare_GAME`), and the transfer metrics of every
/// curve against the first scratch curve of the game.
fn transfer_against_scratch(all: &[Curve], out: &Path) -> Result<String> {
    let mut games: Vec<&str> = all.iter().map(|c| c.game.as_str()).collect();
    games.sort();
    games.dedup();
    let mut md = String::from(
        "\n## Transfer against scratch (Taylor and Stone 2009)\n\n| game | curve | baseline | jumpstart | asymptotic gain | total-reward ratio | time-to-threshold speed-up |\n|---|---|---|---|---|---|---|\n",
    );
    for game in games {
        let same: Vec<&Curve> = all.iter().filter(|c| c.game == game).collect();
        if same.len() > 1 {
            let series: Vec<plot::Series> = same
                .iter()
                .enumerate()
                .map(|(k, c)| plot::Series {
                    label: format!("{} / {}", c.run, c.stage),
                    values: moving_average(&c.returns, 100),
                    colour: plot::PALETTE[k % plot::PALETTE.len()].into(),
                    faint: false,
                    band: Some(moving_band(&c.returns, 100)),
                })
                .collect();
            let title = format!("{game}: moving-average (100) return, 95% CI");
            let stem = format!("compare_{}", slug(game));
            write_line_figure(out, &stem, &title, "raw return", &series)?;
        }
        let Some(scratch) = same.iter().find(|c| c.scratch) else { continue };
        for c in same.iter().filter(|c| !std::ptr::eq(**c, *scratch)) {
            let m = against_scratch(c, scratch);
            let speed =
                m.time_to_threshold_speedup.map_or("never reached".into(), |s| format!("{s:.2}x"));
            md.push_str(&format!(
                "| {game} | {} / {} | {} | {:+.2} | {:+.2} | {:.3} | {speed} |\n",
                c.run, c.stage, scratch.stage, m.jumpstart, m.asymptotic_gain, m.total_reward_ratio
            ));
        }
    }
    Ok(md)
}

/// A line figure as `STEM.svg` and `STEM.png` in `dir`, against episode.
fn write_line_figure(
    dir: &Path,
    stem: &str,
    title: &str,
    y_label: &str,
    series: &[plot::Series],
) -> Result<()> {
    let (svg, png) = plot::line_plot(title, "episode", y_label, series);
    crate::fsutil::write_atomic(&dir.join(format!("{stem}.svg")), svg.as_bytes())?;
    crate::fsutil::write_atomic(&dir.join(format!("{stem}.png")), &png)
}

/// Bootstrap resamples per episode of the across-seed bands.
const SEED_BAND_REPS: usize = 2_000;

/// One figure per stage and game of several seeds of one curriculum
/// (`seeds_STAGE_GAME_reward.svg|png` in `dir`): each seed's moving average (100) faint, their
/// mean bold with its 95% bootstrap interval over the seeds shaded. Returns the figures' stems.
pub fn write_seed_curves(dir: &Path, runs: &[PathBuf]) -> Result<Vec<String>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let per_run: Vec<Vec<Curve>> = runs.iter().map(|r| curves(r)).collect::<Result<_>>()?;
    let Some(first) = per_run.first() else { return Ok(Vec::new()) };
    let mut stems = Vec::new();
    for c in first {
        let same: Vec<&Curve> = per_run
            .iter()
            .filter_map(|cs| cs.iter().find(|x| x.stage == c.stage && x.game == c.game))
            .collect();
        if same.len() < 2 {
            continue;
        }
        let returns: Vec<&[f64]> = same.iter().map(|x| x.returns.as_slice()).collect();
        let (mean, band) = across_seeds(&returns, 100, SEED_BAND_REPS);
        let mut series: Vec<plot::Series> = same
            .iter()
            .map(|x| plot::Series {
                label: format!("{} (moving average)", x.run),
                values: moving_average(&x.returns, 100),
                colour: plot::PALETTE[0].into(),
                faint: true,
                band: None,
            })
            .collect();
        // One legend entry for the seeds' lines.
        for s in series.iter_mut().skip(1) {
            s.label.clear();
        }
        series[0].label = format!("each of {} seeds (moving average 100)", same.len());
        series.push(plot::Series {
            label: "mean over seeds, 95% bootstrap CI".into(),
            values: mean,
            colour: plot::PALETTE[1].into(),
            faint: false,
            band: Some(band),
        });
        let stem = format!("seeds_{}_{}_reward", slug(&c.stage), slug(&c.game));
        let title = format!("{}: return across {} seeds ({})", c.game, same.len(), c.stage);
        write_line_figure(dir, &stem, &title, "raw return", &series)?;
        stems.push(stem);
    }
    Ok(stems)
}
