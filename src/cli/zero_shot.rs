//! `uga zero-shot GAME`: the latest trained agent (or `--checkpoint`) on a game it never saw.

use std::path::PathBuf;
use std::process::ExitCode;

use super::eval::{PlayArgs, evaluate};

#[derive(clap::Args)]
pub struct ZeroShotArgs {
    game: String,
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[command(flatten)]
    play: PlayArgs,
}

pub fn run(args: ZeroShotArgs) -> anyhow::Result<ExitCode> {
    // A mistyped game is reported before anything else.
    uga::env::games::resolve(&args.game)?;
    let checkpoint = match args.checkpoint {
        Some(c) => c,
        None => uga::run_dir::latest_checkpoint(&super::checkpoints_root())?,
    };
    eprintln!("agent: {}", checkpoint.display());
    evaluate(&checkpoint, &args.game, &args.play)
}
