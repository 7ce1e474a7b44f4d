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

#[cfg(test)]
mod tests {
    use super::*;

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
