//! Aggregates across seeds with confidence intervals, as Agarwal et al. (2021) recommend and
//! their `rliable` library computes: mean, median and interquartile mean (IQM) of a score
//! table `scores[run][task]`, with percentile intervals from the stratified bootstrap (runs
//! resampled with replacement independently within each task). tests/stats.rs checks the
//! figures against `rliable` itself.

use rand::{Rng, SeedableRng};

/// A point estimate and its confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Interval {
    pub point: f64,
    pub low: f64,
    pub high: f64,
}

/// Mean of all scores.
pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() { f64::NAN } else { x.iter().sum::<f64>() / x.len() as f64 }
}

/// Median (the mean of the two middle values for an even count).
pub fn median(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

/// Interquartile mean: the mean of the middle half, `int(n / 4)` values cut from each end
/// (scipy's `trim_mean(x, 0.25)`, which rliable uses).
pub fn iqm(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    mean(&v[cut..v.len() - cut])
}

/// Which aggregate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Aggregate {
    Mean,
    Median,
    Iqm,
}

impl Aggregate {
    pub const ALL: [Aggregate; 3] = [Aggregate::Mean, Aggregate::Median, Aggregate::Iqm];

    /// The aggregate of a table `scores[run][task]`, as rliable defines it: the mean of all
    /// scores, the median of the per-task means, the IQM of all scores.
    pub fn of(self, scores: &[Vec<f64>]) -> f64 {
        let flat: Vec<f64> = scores.iter().flatten().copied().collect();
        match self {
            Aggregate::Mean => mean(&flat),
            Aggregate::Median => {
                let tasks = scores.first().map_or(0, Vec::len);
                let per_task: Vec<f64> = (0..tasks)
                    .map(|t| mean(&scores.iter().map(|r| r[t]).collect::<Vec<f64>>()))
                    .collect();
                median(&per_task)
            }
            Aggregate::Iqm => iqm(&flat),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Aggregate::Mean => "mean",
            Aggregate::Median => "median",
            Aggregate::Iqm => "IQM",
        }
    }
}

/// The aggregate of `scores[run][task]`, with a `confidence` (0.95)
/// percentile interval from `reps` stratified bootstrap resamples.
pub fn interval(
    scores: &[Vec<f64>],
    aggregate: Aggregate,
    reps: usize,
    confidence: f64,
    seed: u64,
) -> Interval {
    let point = aggregate.of(scores);
    let runs = scores.len();
    let tasks = scores.first().map_or(0, Vec::len);
    if runs < 2 || reps == 0 {
        return Interval { point, low: point, high: point };
    }
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut sample = vec![vec![0.0; tasks]; runs];
    let mut stats: Vec<f64> = (0..reps)
        .map(|_| {
            for t in 0..tasks {
                for row in sample.iter_mut() {
                    row[t] = scores[rng.random_range(0..runs)][t];
                }
            }
            aggregate.of(&sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    let tail = (1.0 - confidence) / 2.0;
    Interval { point, low: percentile(&stats, tail), high: percentile(&stats, 1.0 - tail) }
}

/// The `q` quantile of sorted values, linearly interpolated (numpy's default).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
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

/// The 95% normal interval of the mean of each trailing window of [`moving_average`]:
/// mean +- 1.96 s / sqrt(n), s the window's sample standard deviation (a one-value window:
/// the value itself). What the band around a single run's moving average shows.
pub fn moving_band(x: &[f64], window: usize) -> Vec<(f64, f64)> {
    let window = window.max(1);
    let (mut sum, mut sq) = (0.0, 0.0);
    let mut out = Vec::with_capacity(x.len());
    for i in 0..x.len() {
        sum += x[i];
        sq += x[i] * x[i];
        if i >= window {
            sum -= x[i - window];
            sq -= x[i - window] * x[i - window];
        }
        let n = (i + 1).min(window) as f64;
        let mean = sum / n;
        let half = if n > 1.0 {
            let var = ((sq - n * mean * mean) / (n - 1.0)).max(0.0);
            1.96 * (var / n).sqrt()
        } else {
            0.0
        };
        out.push((mean - half, mean + half));
    }
    out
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
    fn bands_hold_the_window_mean_and_widen_with_spread() {
        let flat = vec![3.0; 50];
        assert!(
            moving_band(&flat, 10)
                .iter()
                .all(|&(l, h)| (l - 3.0).abs() < 1e-9 && (h - 3.0).abs() < 1e-9)
        );
        let noisy: Vec<f64> = (0..200).map(|i| if i % 2 == 0 { 0.0 } else { 10.0 }).collect();
        let band = moving_band(&noisy, 100);
        let ma = moving_average(&noisy, 100);
        // Window of 100 alternating 0/10: mean 5, s = sqrt(2500/99) ~ 5.03, half 1.96 s / 10.
        let (l, h) = band[199];
        assert!((ma[199] - 5.0).abs() < 1e-9 && l < 5.0 && 5.0 < h);
        assert!(((h - l) / 2.0 - 1.96 * (2500.0f64 / 99.0).sqrt() / 10.0).abs() < 1e-9);
        assert_eq!(band[0], (0.0, 0.0), "one value: no spread");
    }

    #[test]
    fn aggregates_with_known_answers() {
        let x = [5.0, 1.0, 3.0, 2.0, 4.0, 100.0, 0.0, 6.0];
        assert_eq!(mean(&x), 121.0 / 8.0);
        assert_eq!(median(&x), 3.5);
        // 8 values: 2 cut from each end of 0 1 2 3 4 5 6 100 -> mean of 2 3 4 5.
        assert_eq!(iqm(&x), 3.5);
        assert_eq!(iqm(&[1.0, 2.0, 3.0]), 2.0, "3 values: nothing cut");
        assert_eq!(percentile(&[0.0, 10.0], 0.25), 2.5);
    }

    #[test]
    fn one_run_has_no_interval_and_spread_widens_it() {
        let one = interval(&[vec![1.0, 2.0]], Aggregate::Mean, 100, 0.95, 0);
        assert_eq!((one.low, one.high), (1.5, 1.5));
        let tight = interval(&[vec![1.0], vec![1.1], vec![0.9]], Aggregate::Mean, 2000, 0.95, 0);
        let wide = interval(&[vec![1.0], vec![5.0], vec![-3.0]], Aggregate::Mean, 2000, 0.95, 0);
        assert!(tight.low <= 1.0 && 1.0 <= tight.high && tight.high - tight.low < 0.25);
        assert!(wide.high - wide.low > 4.0);
    }
}
