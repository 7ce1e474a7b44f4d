//! `uga games`: every game, its observation, actions, modes and difficulties.

use std::process::ExitCode;

pub fn run() -> anyhow::Result<ExitCode> {
    let games = uga::env::games::all()?;
    println!(
        "{:<22} {:<16} {:>7}  {:<28} actions",
        "game", "observation", "actions", "modes / difficulties"
    );
    let list = |v: &[u32]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",");
    for g in &games {
        let observation = uga::env::games::observation(g);
        let flavours = format!("{} / {}", list(&g.modes), list(&g.difficulties));
        let flavours = if flavours.len() > 28 {
            format!("{} modes / {} difficulties", g.modes.len(), g.difficulties.len())
        } else {
            flavours
        };
        let actions = g.actions.names().join(" ");
        let n = g.actions.len();
        println!("{:<22} {observation:<16} {n:>7}  {flavours:<28} {actions}", g.name);
    }
    Ok(ExitCode::SUCCESS)
}
