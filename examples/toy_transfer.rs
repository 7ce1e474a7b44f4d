//! The library API end to end, on the toy games: train a shared encoder on ToyCatch and
//! ToyDodge, evaluate it zero-shot on the held-out ToyShoot, then fine-tune it there and
//! compare against training from scratch at the same budget.
//!
//! `cargo run --release --example toy_transfer` (a few minutes on a 2-core CPU).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use uga::curriculum;
use uga::evaluation::evaluate;
use uga::run_dir::RunDir;
use uga::train;

fn main() -> anyhow::Result<()> {
    // A curriculum is a file; `parse` validates text the same way `load` validates a file.
    let plan = curriculum::load(Path::new("curricula/toy_transfer.toml"), 1.0)?;
    print!("{}", plan.describe());

    let out = std::env::temp_dir().join(format!("uga-toy-transfer-{}", std::process::id()));
    let run_dir = RunDir::create_at(&out, &plan)?;
    let summary = train::train(&plan, &run_dir, &mut train::Quiet, &AtomicBool::new(false))?;

    // Load any stage's agent and play with it.
    let device = uga::agent::device("flex")?;
    let shoot = uga::env::games::resolve("ToyShoot")?;
    let env = plan.stages[0].env.clone();
    for (stage, checkpoint) in plan.stages.iter().zip(&summary.stage_checkpoints) {
        let mut agent = uga::checkpoint::Checkpoint::read(checkpoint)?.restore(&device)?;
        let r = evaluate(&mut agent, &shoot, &env, 16, 0.05, 7)?;
        println!("{:<16} on ToyShoot: {:.2} +- {:.2}", stage.name, r.mean, r.std);
    }

    // Transfer metrics of the fine-tuned stage against scratch, from the episode logs.
    println!("{}", uga::reporting::write_report(std::slice::from_ref(&out), &out.join("report"))?);
    println!("run directory: {}", out.display());
    Ok(())
}
