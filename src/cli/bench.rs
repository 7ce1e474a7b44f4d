//! `uga bench`: update, acting, replay and environment speed, as ratios measured in one run.

use std::process::ExitCode;

use uga::bench::{BenchConfig, Part};

use super::at_least_one;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Repeats per timing.
    #[arg(long, default_value_t = 10, value_parser = at_least_one)]
    iters: usize,
    #[arg(long, default_value = "SpaceInvaders")]
    game: String,
    #[arg(long, default_value_t = 32, value_parser = at_least_one)]
    envs: usize,
    #[arg(long, default_value_t = 2, value_parser = at_least_one)]
    threads: usize,
    /// Seconds per throughput measurement.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Skip the Atari environment benchmark.
    #[arg(long)]
    no_atari: bool,
    /// Agent steps of the whole-training comparison (train_sps); 0 skips it.
    #[arg(long, default_value_t = 4000)]
    train_steps: u64,
    /// Run the PyTorch reference (bench/torch/) in the same sitting; installs torch into
    /// .uga/torch on first use (a few GB).
    #[arg(long)]
    torch: bool,
    /// Also time Burn's autodiff learner (the GPU path) on this CPU.
    #[arg(long)]
    autodiff: bool,
    /// Only some figures: learner, memory, toy, train, env (comma-separated).
    #[arg(long, value_delimiter = ',')]
    only: Vec<Part>,
}

impl From<BenchArgs> for BenchConfig {
    fn from(a: BenchArgs) -> Self {
        Self {
            iters: a.iters,
            game: a.game,
            envs: a.envs,
            threads: a.threads,
            seconds: a.seconds,
            skip_atari: a.no_atari,
            train_steps: a.train_steps,
            torch: a.torch,
            autodiff: a.autodiff,
            only: a.only,
            ..Default::default()
        }
    }
}

pub fn run(args: BenchArgs) -> anyhow::Result<ExitCode> {
    uga::bench::run(&args.into(), |f| println!("{}", f.line()))?;
    Ok(ExitCode::SUCCESS)
}
