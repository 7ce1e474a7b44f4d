//! `uga check FILE`: the curriculum validated, its resolved plan and memory estimate shown.

use std::path::PathBuf;
use std::process::ExitCode;

use uga::curriculum;

#[derive(clap::Args)]
pub struct CheckArgs {
    curriculum: PathBuf,
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
}

pub fn run(args: CheckArgs) -> anyhow::Result<ExitCode> {
    let plan = curriculum::load(&args.curriculum, args.scale)?;
    plan.check_feasible()?;
    let memory = curriculum::resources::check_memory(&plan)?;
    println!("{}: ok", args.curriculum.display());
    print!("{}", plan.describe());
    println!(
        "  memory: about {} at most (stage {}: {})",
        uga::error::gib(memory.total()),
        memory.stage + 1,
        memory.detail()
    );
    Ok(ExitCode::SUCCESS)
}
