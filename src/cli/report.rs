//! `uga report DIR...`: a sweep's, a seed group's or runs' tables and figures.

use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct ReportArgs {
    #[arg(required = true)]
    run_dirs: Vec<PathBuf>,
    /// Where to write (default: RUN_DIR/report of the first run).
    #[arg(long)]
    out: Option<PathBuf>,
    /// A scratch run of the same games: adds Continual World's forward transfer of every
    /// training curve against it.
    #[arg(long, value_name = "SCRATCH_RUN")]
    baseline: Option<PathBuf>,
}

pub fn run(args: ReportArgs) -> anyhow::Result<ExitCode> {
    if let [dir] = &args.run_dirs[..]
        && let Some(sweep) = uga::sweep::Sweep::open(dir)?
    {
        let out = args.out.unwrap_or_else(|| dir.join("report"));
        println!("{}", uga::sweep::report::write(&sweep, &out)?);
        eprintln!("written to {}", out.display());
        return Ok(ExitCode::SUCCESS);
    }
    let (text, out) =
        uga::reporting::report_runs(&args.run_dirs, args.out.as_deref(), args.baseline.as_deref())?;
    println!("{text}");
    eprintln!("written to {}", out.display());
    Ok(ExitCode::SUCCESS)
}
