//! What a run leaves to look at, read from its directory ([`crate::run_dir`]): learning curves
//! and transfer metrics ([`curves`]), the report's figures and tables ([`report`]), the
//! evaluation matrix and forgetting ([`continual`]) and TensorBoard event files
//! ([`tensorboard`]). Figures are drawn by [`plot`]. A sweep's report is the sweep's own
//! (`sweep::report`).

mod assemble;
pub mod continual;
mod curves;
pub mod plot;
mod report;
pub mod tensorboard;

pub use assemble::{report_runs, write_run_report};
pub use curves::{
    Curve, TransferMetrics, across_seeds, against_scratch, curves, curves_from, transfer_metrics,
};
pub use report::{write_report, write_seed_curves};
