//! The binary's commands, one file each (as cargo keeps one module per command): each holds
//! its clap arguments, their conversion into the library's types, and what it reports.
//! [`end`] holds the exit-code contract shared by work that can be interrupted, [`observe`]
//! what the terminal and a log file show while training.

mod bench;
mod check;
mod end;
mod eval;
mod export_encoder;
mod games;
mod observe;
mod record;
mod report;
mod results;
mod resume;
mod sweep;
mod train;
mod zero_shot;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "uga", version, about = "Universal game agent: DQN transfer across Atari games")]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train one agent across a curriculum of games.
    Train(train::TrainArgs),
    /// Evaluate the latest trained agent (or --checkpoint) on a game it never saw.
    ZeroShot(zero_shot::ZeroShotArgs),
    /// Evaluate a checkpoint on a game.
    Eval(eval::EvalArgs),
    /// Continue a run from its newest checkpoint.
    Resume(resume::ResumeArgs),
    /// List every game: toy games, MinAtar's and the ROMs ale-py ships.
    Games,
    /// Validate a curriculum and print the resolved plan.
    Check(check::CheckArgs),
    /// Plots, tables and transfer metrics of one or more runs, from their episode logs
    /// (several runs on one game are laid side by side; the first scratch curve is the baseline).
    Report(report::ReportArgs),
    /// The results tables of a study (a directory of sweeps, as bench/paper/run.sh makes):
    /// scratch against random play, transfer against scratch, zero-shot, cost; across seeds.
    Results(results::ResultsArgs),
    /// Measure update, acting, replay and environment speed (ratios against ale-py in the same run).
    Bench(bench::BenchArgs),
    /// Record a GIF of an agent playing one episode, with the score.
    Record(record::RecordArgs),
    /// Write a checkpoint's encoder as safetensors with PyTorch names.
    ExportEncoder(export_encoder::ExportEncoderArgs),
    /// Many runs of one curriculum (seeds x grid values), on this machine or as a Slurm job
    /// array: `uga sweep FILE --seeds 0-4 --grid agent.learning_rate=1e-3,3e-4`.
    Sweep(Box<sweep::SweepArgs>),
}

pub use end::end_quietly_on_closed_pipe;

/// Runs the command; errors go back to `main`, which picks the exit code.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Train(args) => train::run(args),
        Command::ZeroShot(args) => zero_shot::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Resume(args) => resume::run(args),
        Command::Games => games::run(),
        Command::Check(args) => check::run(args),
        Command::Report(args) => report::run(args),
        Command::Results(args) => results::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Record(args) => record::run(args),
        Command::ExportEncoder(args) => export_encoder::run(args),
        Command::Sweep(args) => sweep::run(*args),
    }
}

/// How `train` and `sweep` make a plan of the curriculum file.
#[derive(clap::Args)]
struct PlanArgs {
    /// Multiply every stage budget (episodes, steps or frames) by F; nothing else changes:
    /// updates per step and evaluations stay as the file says, so a small F still trains
    /// at full cost per step (see --quick).
    #[arg(long, value_name = "F")]
    scale: Option<f64>,
    /// A quick look at the whole pipeline (a few minutes on 2 cores for shooters.toml):
    /// budgets x0.001 unless --scale is given, 2 envs a game, batches of at most 32 every
    /// 32 agent steps, one evaluation episode per game of at most 18,000 frames (two for
    /// the zero-shot games). Learning is not meant to show.
    #[arg(long)]
    quick: bool,
    /// Override a key of the file: `--set agent.batch_size=32 --set stage.*.env.num_envs=2`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

impl PlanArgs {
    /// `--scale`, or the quick look's when only `--quick` is given.
    fn scale(&self) -> f64 {
        self.scale.unwrap_or(if self.quick { uga::curriculum::quick::SCALE } else { 1.0 })
    }
}

/// Where runs go unless `--out` says otherwise.
fn checkpoints_root() -> PathBuf {
    PathBuf::from("checkpoints")
}

fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

fn probability(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        Ok(p) => Err(format!("must be in [0, 1], not {p}")),
        Err(e) => Err(e.to_string()),
    }
}
