//! `uga eval CHECKPOINT GAME`: a checkpoint's scores on a game.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use uga::env::{EnvConfig, GameSpec};

use super::observe::print_eval;
use super::{at_least_one, probability};

#[derive(clap::Args)]
pub struct EvalArgs {
    checkpoint: PathBuf,
    game: String,
    #[command(flatten)]
    play: PlayArgs,
}

/// How an evaluation plays.
#[derive(clap::Args, Clone, Copy)]
pub struct PlayArgs {
    #[arg(long, default_value_t = 10, value_parser = at_least_one)]
    episodes: usize,
    #[arg(long, default_value_t = 0.05, value_parser = probability)]
    epsilon: f32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// End each episode after this many emulator frames (108,000: 30 minutes of play).
    #[arg(long, default_value_t = 108_000, value_parser = clap::value_parser!(u32).range(1..))]
    max_frames: u32,
}

impl PlayArgs {
    /// The game's own environment defaults, at most 8 episodes at once, capped as asked.
    fn env_config(&self, spec: &GameSpec) -> EnvConfig {
        EnvConfig {
            num_envs: self.episodes.min(8),
            max_episode_frames: self.max_frames,
            ..EnvConfig::defaults_for(std::slice::from_ref(spec))
        }
    }
}

pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    evaluate(&args.checkpoint, &args.game, &args.play)
}

pub fn evaluate(checkpoint: &Path, game: &str, play: &PlayArgs) -> anyhow::Result<ExitCode> {
    let spec = uga::env::games::resolve(game)?;
    let ck = uga::checkpoint::Checkpoint::read(checkpoint)?;
    let mut agent = ck.restore(&uga::agent::device("flex")?)?;
    let config = play.env_config(&spec);
    let r = uga::evaluation::evaluate(
        &mut agent,
        &spec,
        &config,
        play.episodes,
        play.epsilon,
        play.seed,
    )?;
    print_eval(&r);
    Ok(ExitCode::SUCCESS)
}
