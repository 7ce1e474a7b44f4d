//! `uga record CHECKPOINT GAME`: a GIF of one episode, with the score.

use std::path::PathBuf;
use std::process::ExitCode;

use super::{at_least_one, probability};

#[derive(clap::Args)]
pub struct RecordArgs {
    checkpoint: PathBuf,
    game: String,
    #[arg(long, default_value = "play.gif")]
    out: PathBuf,
    #[arg(long, default_value_t = 0.05, value_parser = probability)]
    epsilon: f32,
    /// Stop after this many agent steps.
    #[arg(long, default_value_t = 2000, value_parser = at_least_one)]
    max_steps: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(args: RecordArgs) -> anyhow::Result<ExitCode> {
    let spec = uga::env::games::resolve(&args.game)?;
    let mut agent = uga::checkpoint::Checkpoint::read(&args.checkpoint)?
        .restore(&uga::agent::device("flex")?)?;
    let config = uga::env::EnvConfig::defaults_for(std::slice::from_ref(&spec));
    let score = uga::evaluation::record::record(
        &mut agent,
        &spec,
        &config,
        args.epsilon,
        args.max_steps,
        args.seed,
        &args.out,
    )?;
    println!("{}: score {score:.0}, recorded to {}", spec.name, args.out.display());
    Ok(ExitCode::SUCCESS)
}
