//! `uga resume DIR`: a run or a seed group continued from its newest checkpoints.

use std::path::PathBuf;
use std::process::ExitCode;

use uga::run_dir::{Group, RunDir};

use super::end::{STOP, finish_run, install_signal_handlers};
use super::observe::Terminal;

#[derive(clap::Args)]
pub struct ResumeArgs {
    run_dir: PathBuf,
}

pub fn run(args: ResumeArgs) -> anyhow::Result<ExitCode> {
    let run_dir = &args.run_dir;
    if let Some(group) = Group::open(run_dir)? {
        println!(
            "resuming seed group `{}` seeds {:?} in {}",
            group.name,
            group.seeds,
            run_dir.display()
        );
        return super::train::train_group(&group, &group.plan()?);
    }
    let (dir, plan) = RunDir::open(run_dir)?;
    println!("resuming run `{}` seed {} in {}", plan.name, plan.seed, dir.path.display());
    install_signal_handlers();
    let result = uga::train::resume(&dir, &mut Terminal::new(), &STOP);
    finish_run(result, &dir.path)
}
