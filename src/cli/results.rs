//! `uga results DIR`: the results tables of a study, every sweep in DIR side by side.

use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct ResultsArgs {
    /// A directory of sweeps (bench/paper/run.sh OUT STEPS makes one).
    dir: PathBuf,
    /// Where to write results.md, results.json and the figures (default: DIR/results).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: ResultsArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.unwrap_or_else(|| args.dir.join("results"));
    println!("{}", uga::study::write(&args.dir, &out)?);
    eprintln!("written to {}", out.display());
    Ok(ExitCode::SUCCESS)
}
