//! What a run leaves to look at: the per-episode log (JSONL, append-only with recovery),
//! moving averages, the paper's reward-at-episode tables and transfer metrics.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// One line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// `train` for training episodes, `eval` for evaluation episodes.
    pub kind: String,
    pub stage: String,
    pub game: String,
    /// Episode number within the stage, from 1.
    pub episode: u64,
    /// Agent steps of the whole run when the episode ended.
    pub agent_steps: u64,
    /// Emulator frames of the whole run when the episode ended.
    pub frames: u64,
    pub raw_return: f64,
    pub clipped_return: f64,
    /// Episode length in agent steps and in frames.
    pub length_steps: u64,
    pub length_frames: u64,
    pub truncated: bool,
    /// Mean loss of the updates since the previous episode (None before learning starts).
    pub mean_loss: Option<f32>,
    pub epsilon: f32,
    /// Seconds since the run (or resume) started.
    pub wall_s: f64,
    /// Agent steps per second over the stage so far.
    pub steps_per_s: f64,
    /// An evaluation taken at the end of `stage` (a row of the evaluation matrix), rather
    /// than every `eval_every` steps within it.
    #[serde(default)]
    pub stage_end: bool,
}

/// Append-only episode log. A torn last line (a crash mid-write) is dropped on open.
pub struct EpisodeLog {
    path: PathBuf,
    file: std::fs::File,
    count: u64,
}

impl EpisodeLog {
    /// Opens (or creates) the log, keeping only its first `keep` records when given (a resume
    /// drops what came after its checkpoint).
    pub fn open(path: &Path, keep: Option<u64>) -> Result<Self> {
        let mut records = if path.exists() { read_log(path)? } else { Vec::new() };
        if let Some(k) = keep {
            records.truncate(k as usize);
        }
        let mut text = String::new();
        for r in &records {
            text.push_str(&serde_json::to_string(r).expect("record serializes"));
            text.push('\n');
        }
        crate::fsutil::write_atomic(path, text.as_bytes())?;
        let file =
            std::fs::OpenOptions::new().append(true).open(path).map_err(|e| Error::io(path, e))?;
        Ok(Self { path: path.to_path_buf(), file, count: records.len() as u64 })
    }
    pub fn append(&mut self, r: &EpisodeRecord) -> Result<()> {
        let mut line = serde_json::to_string(r).expect("record serializes");
        line.push('\n');
        self.file.write_all(line.as_bytes()).map_err(|e| Error::io(&self.path, e))?;
        self.count += 1;
        Ok(())
    }
    pub fn flush(&mut self) -> Result<()> {
        self.file.sync_data().map_err(|e| Error::io(&self.path, e))
    }
    /// Records written so far.
    pub fn count(&self) -> u64 {
        self.count
    }
}

/// Reads an episode log, skipping a torn final line.
pub fn read_log(path: &Path) -> Result<Vec<EpisodeRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::unreadable(path, e))?;
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, l) in lines.iter().enumerate() {
        match serde_json::from_str(l) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() => break,
            Err(e) => {
                return Err(Error::input(
                    path,
                    format!("line {} is not an episode record: {e}", i + 1),
                ));
            }
        }
    }
    Ok(out)
}

/// Trailing moving average over `window` values (shorter windows at the start).
pub fn moving_average(x: &[f64], window: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(x.len());
    let mut sum = 0.0;
    for i in 0..x.len() {
        sum += x[i];
        if i >= window {
            sum -= x[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

/// Transfer metrics of a transfer run against its scratch baseline (Taylor and Stone 2009).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransferMetrics {
    /// Mean return of the first `window` episodes, transfer minus scratch.
    pub jumpstart: f64,
    /// Mean return of the last `window` episodes, transfer minus scratch.
    pub asymptotic_gain: f64,
    /// Area under the transfer curve over area under the scratch curve (common length).
    pub total_reward_ratio: f64,
    /// Episodes scratch needs to reach `threshold` (moving average) over those transfer
    /// needs; `None` if either never reaches it.
    pub time_to_threshold_speedup: Option<f64>,
}

/// Computes [`TransferMetrics`] from two per-episode return curves.
pub fn transfer_metrics(
    transfer: &[f64],
    scratch: &[f64],
    window: usize,
    threshold: f64,
) -> TransferMetrics {
    let n = transfer.len().min(scratch.len());
    let mean = |x: &[f64]| if x.is_empty() { 0.0 } else { x.iter().sum::<f64>() / x.len() as f64 };
    let w = window.min(n).max(1);
    let first = |x: &[f64]| mean(&x[..w.min(x.len())]);
    let last = |x: &[f64]| mean(&x[n.saturating_sub(w)..n]);
    let (t, s) = (&transfer[..n], &scratch[..n]);
    let area_s: f64 = s.iter().sum();
    let reach =
        |x: &[f64]| moving_average(x, w).iter().position(|&v| v >= threshold).map(|i| i + 1);
    TransferMetrics {
        jumpstart: first(t) - first(s),
        asymptotic_gain: last(t) - last(s),
        total_reward_ratio: if area_s != 0.0 { t.iter().sum::<f64>() / area_s } else { f64::NAN },
        time_to_threshold_speedup: match (reach(t), reach(s)) {
            (Some(a), Some(b)) => Some(b as f64 / a as f64),
            _ => None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_average_matches_a_direct_computation() {
        let x: Vec<f64> = (0..250).map(|i| ((i * 37) % 11) as f64).collect();
        let ma = moving_average(&x, 100);
        for i in [0usize, 5, 99, 100, 180, 249] {
            let lo = i.saturating_sub(99);
            let direct = x[lo..=i].iter().sum::<f64>() / (i - lo + 1) as f64;
            assert!((ma[i] - direct).abs() < 1e-9, "at {i}");
        }
    }

    #[test]
    fn transfer_metrics_on_hand_made_curves() {
        let scratch: Vec<f64> = (0..100).map(|i| i as f64).collect();
        let transfer: Vec<f64> = (0..100).map(|i| i as f64 + 10.0).collect();
        let m = transfer_metrics(&transfer, &scratch, 10, 50.0);
        assert!((m.jumpstart - 10.0).abs() < 1e-9);
        assert!((m.asymptotic_gain - 10.0).abs() < 1e-9);
        assert!((m.total_reward_ratio - (4950.0 + 1000.0) / 4950.0).abs() < 1e-9);
        // Moving average (10) of episode i (from 0) is i - 4.5 for scratch, i + 5.5 for
        // transfer: it first reaches 50 at episode 56 (i = 55) and 46 (i = 45).
        assert!((m.time_to_threshold_speedup.unwrap() - 56.0 / 46.0).abs() < 1e-9);
    }
}

pub mod continual;
pub mod plot;
pub mod sweep;
pub mod tensorboard;

/// One learning curve: a stage's training episodes on one game.
#[derive(Debug, Clone)]
pub struct Curve {
    pub run: String,
    pub stage: String,
    pub game: String,
    /// The stage trained from scratch (nothing loaded): the baseline transfer is measured against.
    pub scratch: bool,
    pub returns: Vec<f64>,
    pub lengths: Vec<f64>,
    pub losses: Vec<f64>,
}

/// Curves of a run directory, with whether each stage started from scratch.
pub fn curves(run_dir: &Path) -> Result<Vec<Curve>> {
    let records = read_log(&run_dir.join("episodes.jsonl"))?;
    let plan: Option<crate::curriculum::Plan> = std::fs::read_to_string(run_dir.join("plan.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let run = run_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut out: Vec<Curve> = Vec::new();
    for r in records.iter().filter(|r| r.kind == "train") {
        let i = match out.iter().position(|c| c.stage == r.stage && c.game == r.game) {
            Some(i) => i,
            None => {
                let scratch = plan
                    .as_ref()
                    .and_then(|p| p.stages.iter().find(|s| s.name == r.stage))
                    .is_some_and(|s| {
                        s.source == crate::curriculum::Source::Fresh && s.import_encoder.is_none()
                    });
                out.push(Curve {
                    run: run.clone(),
                    stage: r.stage.clone(),
                    game: r.game.clone(),
                    scratch,
                    returns: vec![],
                    lengths: vec![],
                    losses: vec![],
                });
                out.len() - 1
            }
        };
        let c = &mut out[i];
        c.returns.push(r.raw_return);
        c.lengths.push(r.length_steps as f64);
        c.losses.push(r.mean_loss.map_or(f64::NAN, |l| l as f64));
    }
    Ok(out)
}

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' })
        .collect()
}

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
    for c in &all {
        let ma = moving_average(&c.returns, 100);
        md.push_str(&format!("| {} | {} | {} |", c.run, c.stage, c.game));
        csv.push_str(&format!("{},{},{}", c.run, c.stage, c.game));
        for e in at.iter().map(|e| ma.get(e - 1)).chain([ma.last()]) {
            md.push_str(&e.map_or(" - |".into(), |v| format!(" {v:.2} |")));
            csv.push_str(&e.map_or(",".into(), |v| format!(",{v:.4}")));
        }
        md.push('\n');
        csv.push('\n');
        let base = format!("{}_{}", slug(&c.stage), slug(&c.game));
        for (what, values, label) in [
            ("reward", &c.returns, "raw return"),
            ("duration", &c.lengths, "agent steps"),
            ("loss", &c.losses, "mean loss"),
        ] {
            let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
            let ma = moving_average(&finite, 100);
            let series = [
                plot::Series {
                    label: what.into(),
                    values: finite,
                    colour: plot::PALETTE[0].into(),
                    faint: true,
                },
                plot::Series {
                    label: "moving average (100)".into(),
                    values: ma,
                    colour: plot::PALETTE[1].into(),
                    faint: false,
                },
            ];
            let svg = plot::line_plot(
                &format!("{}: {} ({})", c.game, what, c.stage),
                "episode",
                label,
                &series,
            );
            crate::fsutil::write_atomic(&out.join(format!("{base}_{what}.svg")), svg.as_bytes())?;
            let png = plot::line_plot_png(
                &format!("{}: {} ({})", c.game, what, c.stage),
                "episode",
                label,
                &series,
            );
            crate::fsutil::write_atomic(&out.join(format!("{base}_{what}.png")), &png)?;
        }
    }
    crate::fsutil::write_atomic(&out.join("rewards.csv"), csv.as_bytes())?;

    let mut games: Vec<&str> = all.iter().map(|c| c.game.as_str()).collect();
    games.dedup();
    games.sort();
    games.dedup();
    md.push_str("\n## Transfer against scratch (Taylor and Stone 2009)\n\n| game | curve | baseline | jumpstart | asymptotic gain | total-reward ratio | time-to-threshold speed-up |\n|---|---|---|---|---|---|---|\n");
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
                })
                .collect();
            let title = format!("{game}: moving-average (100) return");
            let svg = plot::line_plot(&title, "episode", "raw return", &series);
            crate::fsutil::write_atomic(
                &out.join(format!("compare_{}.svg", slug(game))),
                svg.as_bytes(),
            )?;
            let png = plot::line_plot_png(&title, "episode", "raw return", &series);
            crate::fsutil::write_atomic(&out.join(format!("compare_{}.png", slug(game))), &png)?;
        }
        let Some(scratch) = same.iter().find(|c| c.scratch) else { continue };
        for c in same.iter().filter(|c| !std::ptr::eq(**c, *scratch)) {
            let window = 100.min(scratch.returns.len().min(c.returns.len()) / 4).max(1);
            let threshold = moving_average(&scratch.returns, window).last().copied().unwrap_or(0.0);
            let m = transfer_metrics(&c.returns, &scratch.returns, window, threshold);
            let speed =
                m.time_to_threshold_speedup.map_or("never reached".into(), |s| format!("{s:.2}x"));
            md.push_str(&format!(
                "| {game} | {} / {} | {} | {:+.2} | {:+.2} | {:.3} | {speed} |\n",
                c.run, c.stage, scratch.stage, m.jumpstart, m.asymptotic_gain, m.total_reward_ratio
            ));
        }
    }
    crate::fsutil::write_atomic(&out.join("report.md"), md.as_bytes())?;
    Ok(md)
}
