//! `uga export-encoder CHECKPOINT OUT`: the encoder as safetensors with PyTorch names.

use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct ExportEncoderArgs {
    checkpoint: PathBuf,
    out: PathBuf,
}

pub fn run(args: ExportEncoderArgs) -> anyhow::Result<ExitCode> {
    uga::checkpoint::export_encoder(&args.checkpoint, &args.out)?;
    println!("encoder written to {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
