//! What several integration tests share: the binary under test, and a one-game toy curriculum
//! that trains, checkpoints and finishes in seconds.
// Each test crate compiles this module and uses its own part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The `uga` binary this test crate was built with.
pub fn uga() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uga"))
}

/// A ToyDodge run of `steps` agent steps under `seed` on 4 environments with small, fast DQN
/// settings; `extra` goes at the top level (e.g. `checkpoint_every = 200`), and `update_every`
/// sets how often it learns.
pub fn toy_dodge(name: &str, seed: u64, steps: u64, update_every: u64, extra: &str) -> String {
    format!(
        r#"name = "{name}"
seed = {seed}
preset = "nature"
{extra}
[agent]
batch_size = 16
learning_starts = 64
update_every = {update_every}
replay_capacity = 4000
epsilon_decay_steps = 500
target_update = {{ kind = "hard", every = 10 }}
[env]
num_envs = 4
[[stage]]
name = "dodge"
games = ["ToyDodge"]
budget = {{ steps = {steps} }}
"#
    )
}

/// Writes `text` as `dir/NAME.toml`, returning the path.
pub fn write_curriculum(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}
