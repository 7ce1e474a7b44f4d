//! What a run leaves to look at: the per-episode log ([`log`]), learning curves and transfer
//! metrics ([`curves`]), the report's figures and tables ([`report`]), the evaluation matrix
//! and forgetting ([`continual`]), a sweep's settings side by side ([`sweep`]) and
//! TensorBoard event files ([`tensorboard`]). Figures are drawn by [`plot`].

pub mod continual;
mod curves;
mod log;
pub mod plot;
mod report;
pub mod sweep;
pub mod tensorboard;

pub use curves::{
    Curve, TransferMetrics, across_seeds, curves, moving_average, moving_band, transfer_metrics,
};
pub use log::{EpisodeLog, EpisodeRecord, read_log};
pub use report::{write_report, write_seed_curves};
