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

/// The learning test's ToyCatch curriculum (tests/learning.rs): 6,400 agent steps on 8
/// environments, batch 16, one update per 8 steps, 3-step double DQN; `agent_extra` adds
/// `[agent]` lines (e.g. `precision = "bf16"`).
pub fn toy_catch_learning(agent_extra: &str) -> String {
    format!(
        r#"name = "learn_catch"
seed = 1
preset = "nature"
[agent]
batch_size = 16
learning_rate = 1e-3
learning_starts = 500
update_every = 8
replay_capacity = 20000
epsilon_start = 1.0
epsilon_end = 0.05
epsilon_decay_steps = 2000
n_step = 3
double_dqn = true
target_update = {{ kind = "hard", every = 50 }}
{agent_extra}
[env]
num_envs = 8
repeat_action_probability = 0.0
[[stage]]
name = "catch"
games = ["ToyCatch"]
budget = {{ steps = 6400 }}
"#
    )
}

/// Whether a Slurm cluster answers here (`sbatch --version`); without one a Slurm test says it
/// is skipped, unless `UGA_REQUIRE_SLURM` is set (CI starts one), where that is a failure.
pub fn slurm_here() -> bool {
    let has_slurm =
        Command::new("sbatch").arg("--version").output().is_ok_and(|o| o.status.success());
    if !has_slurm {
        assert!(
            std::env::var_os("UGA_REQUIRE_SLURM").is_none(),
            "UGA_REQUIRE_SLURM is set but sbatch is missing: run scripts/slurm-single-node.sh start"
        );
        eprintln!("skipped: no sbatch here (scripts/slurm-single-node.sh start makes a cluster)");
    }
    has_slurm
}
