//! `cores`: how many cores' work the machine's threads do at the moment. A shared VM's second
//! core can be all but gone for minutes (docs/performance.md measured a learner's two threads
//! doing one core's work for at least a quarter of an hour, then two); this figure, taken at
//! the start of every `uga bench`, says which state a run's timings come from.

use std::hint::black_box;

use super::{Figure, median_min, time_ms};

/// Multiply-adds a thread does in one measurement of `uga bench`: tens of milliseconds on one
/// core of the machines here, short enough to repeat, long enough to span scheduler slices.
pub(super) const WORK: u64 = 40_000_000;

/// A compute-bound loop (eight independent chains on a few stack slots, so it runs at the
/// core's floating-point rate and reads no shared memory): what each thread does.
fn spin(work: u64) -> f32 {
    let mut acc = [1.0f32, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7];
    for _ in 0..work / 8 {
        for a in acc.iter_mut() {
            *a = black_box(*a).mul_add(0.999_999, 1e-7);
        }
    }
    acc.iter().sum()
}

/// `threads` threads each doing `work` at once, until the last is done.
fn together(threads: usize, work: u64) {
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(move || black_box(spin(work)));
        }
    });
}

/// The figure: one thread's time for `work` multiply-adds, `threads` threads' time for as
/// much each (medians of `repeats` alternating rounds), and `cores`, how many cores' work
/// they did: `threads` times the first over the second.
pub(super) fn figure(threads: usize, repeats: usize, work: u64) -> Figure {
    let threads = threads.max(1);
    let (mut one, mut all) = (Vec::new(), Vec::new());
    for _ in 0..repeats.max(1) {
        one.extend(time_ms(0, 1, || together(1, work)));
        all.extend(time_ms(0, 1, || together(threads, work)));
    }
    let ((one, _), (all, _)) = (median_min(one), median_min(all));
    Figure::new(
        "cores",
        &[
            ("threads", threads.to_string()),
            ("one_thread_ms", format!("{one:.1}")),
            ("all_threads_ms", format!("{all:.1}")),
            ("cores", format!("{:.2}", threads as f64 * one / all)),
        ],
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_figure_names_its_threads_and_a_positive_count_of_cores() {
        let f = super::figure(2, 1, 1_000_000);
        let keys: Vec<&str> = f.fields.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, ["threads", "one_thread_ms", "all_threads_ms", "cores"]);
        assert_eq!(f.fields[0].1, "2");
        // A count, not a timing to hold the machine to: finite and positive.
        let cores: f64 = f.fields[3].1.parse().unwrap();
        assert!(cores.is_finite() && cores > 0.0, "{}", f.line());
    }
}
