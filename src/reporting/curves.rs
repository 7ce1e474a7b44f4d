//! Learning curves from the episode log: a stage's training returns per game, their moving
//! averages with confidence bands, and transfer metrics of one curve against another.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::Result;
use crate::evaluation::stats::moving_average;
use crate::run_dir::{EpisodeRecord, read_log};

/// One learning curve: a stage's training episodes on one game.
#[derive(Debug, Clone)]
pub struct Curve {
    pub run: String,
    pub stage: String,
    /// The game as evaluations label it: its name, with the stage's mode and difficulty where
    /// they are not the default (`SpaceInvaders (mode 1)`), so that curves of different modes
    /// are never compared as one game.
    pub game: String,
    /// The game's name as the log records it (no mode or difficulty).
    pub name: String,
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
    Ok(curves_from(&run, plan.as_ref(), &records))
}

/// [`curves`] of a run's log and plan already read (`run` names the curves).
pub fn curves_from(
    run: &str,
    plan: Option<&crate::curriculum::Plan>,
    records: &[EpisodeRecord],
) -> Vec<Curve> {
    let stage_of = |name: &str| plan.and_then(|p| p.stages.iter().find(|s| s.name == name));
    let mut out: Vec<Curve> = Vec::new();
    for r in records.iter().filter(|r| r.kind == "train") {
        // A stage trains every game under one env: the raw name finds its curve.
        let i = match out.iter().position(|c| c.stage == r.stage && c.name == r.game) {
            Some(i) => i,
            None => {
                let stage = stage_of(&r.stage);
                out.push(Curve {
                    run: run.to_string(),
                    stage: r.stage.clone(),
                    game: stage.map_or_else(|| r.game.clone(), |s| s.env.label(&r.game)),
                    name: r.game.clone(),
                    scratch: stage.is_some_and(|s| s.is_scratch()),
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
    out
}

/// Several seeds' curves of one stage and game as one: at every episode (up to the shortest
/// seed) the mean over seeds of their moving averages, with its 95% percentile interval from
/// `reps` bootstrap resamples of the seeds (as `rliable` draws them). One seed: no band.
pub fn across_seeds(returns: &[&[f64]], window: usize, reps: usize) -> (Vec<f64>, Vec<(f64, f64)>) {
    use crate::evaluation::stats::{Aggregate, interval};
    let averages: Vec<Vec<f64>> = returns.iter().map(|r| moving_average(r, window)).collect();
    let n = averages.iter().map(Vec::len).min().unwrap_or(0);
    let mut mean = Vec::with_capacity(n);
    let mut band = Vec::with_capacity(n);
    for e in 0..n {
        let at: Vec<Vec<f64>> = averages.iter().map(|a| vec![a[e]]).collect();
        let i = interval(&at, Aggregate::Mean, reps, 0.95, e as u64);
        mean.push(i.point);
        band.push((i.low, i.high));
    }
    (mean, band)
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
    /// Episodes scratch needs to reach `threshold` (a moving average over a full window) over
    /// those transfer needs, each on its whole curve; `None` if either never reaches it.
    pub time_to_threshold_speedup: Option<f64>,
}

/// [`TransferMetrics`] of `curve` against `scratch` as the reports compute them: both cut to
/// their common number of episodes, first and last windows of a quarter of that (at most
/// 100 episodes), the threshold scratch's final moving average (its whole curve's).
pub fn against_scratch(curve: &Curve, scratch: &Curve) -> TransferMetrics {
    let window = 100.min(scratch.returns.len().min(curve.returns.len()) / 4).max(1);
    let threshold = moving_average(&scratch.returns, window).last().copied().unwrap_or(0.0);
    transfer_metrics(&curve.returns, &scratch.returns, window, threshold)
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
    // Each curve whole: at equal steps a better agent plays longer, so fewer, episodes, and
    // cut to the shorter curve scratch would not reach its own final level. Only full windows
    // count, so that one lucky early episode is not a moving average.
    let reach = |x: &[f64]| {
        let first_full = w - 1;
        let averages = moving_average(x, w);
        averages.iter().skip(first_full).position(|&v| v >= threshold).map(|i| first_full + i + 1)
    };
    TransferMetrics {
        jumpstart: first(t) - first(s),
        asymptotic_gain: last(t) - last(s),
        total_reward_ratio: if area_s != 0.0 { t.iter().sum::<f64>() / area_s } else { f64::NAN },
        time_to_threshold_speedup: match (reach(transfer), reach(scratch)) {
            (Some(a), Some(b)) => Some(b as f64 / a as f64),
            _ => None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_mean_up_to_the_shortest_with_a_bootstrap_band() {
        let a = [1.0; 20];
        let b = [3.0; 20];
        let (mean, band) = across_seeds(&[&a, &b[..15]], 5, 500);
        assert_eq!(mean.len(), 15, "up to the shortest seed");
        assert!((mean[10] - 2.0).abs() < 1e-9);
        assert!(band[10].0 >= 1.0 && band[10].1 <= 3.0 && band[10].1 - band[10].0 > 0.5);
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

    #[test]
    fn time_to_threshold_reads_each_curve_whole_and_full_windows_only() {
        let curve = |returns: Vec<f64>| Curve {
            run: "r".into(),
            stage: "s".into(),
            game: "g".into(),
            name: "g".into(),
            scratch: false,
            returns,
            lengths: vec![],
            losses: vec![],
        };
        // At equal steps transfer plays 40 (longer) episodes to scratch's 120. Window 10 (a
        // quarter of 40); scratch's final level, its last ten episodes' mean, is 28.2: it gets
        // there at episode 120, transfer (i - 4.5 at episode i + 1) at episode 34.
        let scratch: Vec<f64> = (0..120).map(|i| (i / 4) as f64).collect();
        let transfer: Vec<f64> = (0..40).map(|i| i as f64).collect();
        let m = against_scratch(&curve(transfer), &curve(scratch.clone()));
        assert!((m.time_to_threshold_speedup.unwrap() - 120.0 / 34.0).abs() < 1e-9);
        // A lucky first episode above 28.2 is not a moving average that reached it.
        let mut lucky = scratch.clone();
        lucky[0] = 30.0;
        let m = transfer_metrics(&lucky, &scratch, 10, 28.2);
        assert!((m.time_to_threshold_speedup.unwrap() - 1.0).abs() < 1e-9);
    }
}
