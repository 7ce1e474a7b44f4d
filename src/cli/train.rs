//! `uga train FILE`: one run, or one run per seed into a seed group.

use std::path::PathBuf;
use std::process::ExitCode;

use uga::curriculum::{self, Plan};
use uga::run_dir::{self, Group, RunDir};

use super::end::{STOP, finish_run, install_signal_handlers};
use super::observe::Terminal;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// The curriculum file (TOML; docs/curricula.md).
    curriculum: PathBuf,
    #[command(flatten)]
    plan: super::PlanArgs,
    /// Run directory (default: checkpoints/<name>-<date>-s<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override the curriculum's seed.
    #[arg(long, conflicts_with = "seeds")]
    seed: Option<u64>,
    /// One run per seed, one after another, into one group directory
    /// (checkpoints/<name>-<date>/s0, s1, ...): `0-4`, `0,3,7`.
    #[arg(long, value_name = "SEEDS")]
    seeds: Option<String>,
    /// Train even if the plan's memory estimate exceeds the memory available.
    #[arg(long)]
    ignore_memory: bool,
    /// Start at once, without first measuring a few steps and updates to estimate the
    /// curriculum's wall-clock time.
    #[arg(long)]
    no_estimate: bool,
}

/// The file, its overrides and the flags that change the plan, resolved and checked.
fn plan(args: &TrainArgs) -> anyhow::Result<Plan> {
    let scale = args.plan.scale();
    let mut plan = curriculum::load_with(&args.curriculum, scale, &args.plan.overrides)?;
    if let Some(s) = args.seed {
        plan.seed = s;
    }
    if args.plan.quick {
        plan.quick_look();
        println!(
            "quick look: budgets x{scale}, fewer envs, smaller and rarer updates, one evaluation episode a game of at most {} frames",
            curriculum::quick::EVAL_MAX_FRAMES
        );
    }
    plan.check_feasible()?;
    if !args.ignore_memory {
        curriculum::resources::check_memory(&plan)?;
    }
    Ok(plan)
}

pub fn run(args: TrainArgs) -> anyhow::Result<ExitCode> {
    let seeds = args.seeds.as_deref().map(run_dir::parse_seeds).transpose()?;
    let plan = plan(&args)?;
    // Measured before anything is written: an estimate that fails leaves no run behind.
    let runs = seeds.as_ref().map_or(1, Vec::len);
    let estimate = match args.no_estimate {
        true => String::new(),
        false => curriculum::estimate::estimate_time(&plan)?.summary(runs),
    };
    if let Some(seeds) = seeds {
        let path = args
            .out
            .unwrap_or_else(|| super::checkpoints_root().join(RunDir::dated_name(&plan.name)));
        let group = Group::create(&path, &plan, &seeds)?;
        println!("seed group `{}` seeds {seeds:?} -> {}", plan.name, path.display());
        print!("{}{estimate}", plan.describe());
        return train_group(&group, &plan);
    }
    let run_dir = match &args.out {
        Some(p) => RunDir::create_at(p, &plan)?,
        None => RunDir::create(&super::checkpoints_root(), &plan)?,
    };
    println!("run `{}` seed {} -> {}", plan.name, plan.seed, run_dir.path.display());
    print!("{}{estimate}", plan.describe());
    install_signal_handlers();
    let result = uga::train::train(&plan, &run_dir, &mut Terminal::new(), &STOP);
    finish_run(result, &run_dir.path)
}

/// Trains (or goes on training) every seed of a group, with progress on the terminal.
pub fn train_group(group: &Group, plan: &Plan) -> anyhow::Result<ExitCode> {
    install_signal_handlers();
    let result = uga::train::train_group(group, plan, &mut Terminal::new(), &STOP);
    finish_run(result, &group.path)
}
