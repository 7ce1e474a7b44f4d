//! MinAtar through uga: its games as the installed package defines them (planes, minimal
//! actions), played through the vector interface exactly as the package plays them (same seed,
//! same trajectory, sticky actions and episode ends included), its install path, and a short
//! training run that learns.

mod common;

use std::process::Command;

use uga::agent::GameHead;
use uga::env::minatar::{GAMES, PLANES};
use uga::env::{self, EnvConfig, GameKind, games};

fn python() -> Command {
    uga::env::python::minatar::ensure_minatar().unwrap();
    let mut c = Command::new(uga::env::python::python_executable());
    c.env("PYTHONPATH", uga::env::python::python_dir());
    c
}

fn run_python(script: &str, args: &[String]) -> String {
    let out = python().arg("-c").arg(script).args(args).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn the_table_is_what_the_installed_package_defines() {
    let script = r#"
import logging; logging.disable(logging.WARNING)
from minatar import Environment
for g in ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]:
    e = Environment(g)
    print(g, e.state_shape()[2], ",".join(map(str, e.minimal_action_set())), e.num_actions())
"#;
    let text = run_python(script, &[]);
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(rows.len(), GAMES.len());
    for (g, row) in GAMES.iter().zip(rows) {
        let minimal = g.minimal.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(",");
        assert_eq!(row, format!("{} {} {minimal} 6", g.module, g.planes), "{}", g.module);
        assert!(g.planes <= PLANES);
    }
}

#[test]
fn names_and_legal_masks_follow_the_18_action_head() {
    for typed in ["MinAtar/Breakout", "minatar:breakout", "MinAtar/Breakout-v1"] {
        let spec = games::resolve(typed).unwrap();
        assert_eq!((spec.name.as_str(), spec.kind), ("MinAtar/Breakout", GameKind::MinAtar));
        let head = GameHead::new(&spec, 18).unwrap();
        let legal: Vec<usize> = (0..18).filter(|&a| head.mask[a]).collect();
        // NOOP, RIGHT, LEFT in ALE's numbering; everything else masked.
        assert_eq!(legal, [0, 3, 4], "{typed}");
        assert_eq!(head.to_env[4], Some(1), "LEFT is the game's second minimal action");
    }
    let seaquest = games::resolve("MinAtar/Seaquest").unwrap();
    assert_eq!(GameHead::new(&seaquest, 18).unwrap().mask.iter().filter(|&&m| m).count(), 6);
}

/// What uga's vector env saw over `steps` steps of `actions`, one line a step.
fn uga_trace(game: &str, sticky: f32, seed: u64, actions: &[u32]) -> Vec<String> {
    let spec = games::resolve(game).unwrap();
    let config =
        EnvConfig { num_envs: 1, repeat_action_probability: sticky, ..EnvConfig::minatar() };
    let mut env = env::make(&spec, &config).unwrap();
    let first = env.reset(seed).unwrap().to_vec();
    let mut lines = vec![format!("start {}", planes(&first))];
    for &a in actions {
        let s = env.step(&[a]).unwrap();
        let kind = if s.reset[0] { "reset" } else { "step" };
        let end = s.finished.first().map(|e| format!(" end {} {}", e.raw_return, e.steps));
        lines.push(format!(
            "{kind} {} {} {}{}",
            s.rewards[0],
            u8::from(s.terminated[0]),
            planes(s.obs),
            end.unwrap_or_default()
        ));
    }
    lines
}

/// The set cells of one observation, `plane:row:col`, as MinAtar's own state would list them.
fn planes(obs: &[u8]) -> String {
    let set: Vec<String> = (0..obs.len())
        .filter(|&i| obs[i] == 255)
        .map(|i| format!("{}:{}:{}", i / 100, i / 10 % 10, i % 10))
        .collect();
    assert!(obs.iter().all(|&b| b == 0 || b == 255), "planes are 0 or 255");
    set.join(",")
}

/// The same steps on the package's own `Environment` (uga autoresets the step after an end).
fn package_trace(game: &str, sticky: f32, seed: u64, actions: &[usize]) -> Vec<String> {
    let script = r#"
import sys, logging; logging.disable(logging.WARNING)
from minatar import Environment
game, sticky, seed = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
actions = [int(a) for a in sys.argv[4].split(",")]
env = Environment(game, sticky_action_prob=sticky)
env.seed(seed); env.reset()
def cells():
    s = env.state()
    return ",".join(f"{c}:{y}:{x}" for c in range(s.shape[2]) for y in range(10) for x in range(10) if s[y, x, c])
print("start", cells())
done, ret, steps = False, 0.0, 0
for a in actions:
    if done:
        env.reset(); done, ret, steps = False, 0.0, 0
        print("reset 0", 0, cells())
        continue
    r, done = env.act(a)
    ret += r; steps += 1
    end = f" end {ret:g} {steps}" if done else ""
    print("step", f"{r:g}", int(done), cells() + end)
"#;
    let list = actions.iter().map(|a| a.to_string()).collect::<Vec<_>>().join(",");
    let module = game
        .trim_start_matches("MinAtar/")
        .to_lowercase()
        .replace("spaceinvaders", "space_invaders");
    run_python(script, &[module, sticky.to_string(), seed.to_string(), list])
        .lines()
        .map(str::to_string)
        .collect()
}

#[test]
fn a_seeded_game_plays_exactly_as_the_package_plays_it_sticky_actions_and_ends_included() {
    use rand::{Rng, SeedableRng};
    for (game, sticky) in [("MinAtar/Breakout", 0.1f32), ("MinAtar/SpaceInvaders", 0.5)] {
        let spec = games::resolve(game).unwrap();
        let minimal: Vec<usize> =
            uga::env::minatar::GAMES.iter().find(|g| g.id() == spec.id).unwrap().minimal.to_vec();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let actions: Vec<u32> =
            (0..600).map(|_| rng.random_range(0..spec.actions.len() as u32)).collect();
        let theirs: Vec<usize> = actions.iter().map(|&a| minimal[a as usize]).collect();
        let ours = uga_trace(game, sticky, 7, &actions);
        assert_eq!(ours, package_trace(game, sticky, 7, &theirs), "{game}");
        assert!(ours.iter().filter(|l| l.contains(" end ")).count() >= 2, "{game}: episodes end");
        assert_eq!(ours, uga_trace(game, sticky, 7, &actions), "{game}: same seed, same trace");
        assert_ne!(ours, uga_trace(game, sticky, 8, &actions), "{game}: another seed differs");
        let stickier = uga_trace(game, 0.9, 7, &actions);
        assert_ne!(ours, stickier, "{game}: sticky actions change the trajectory");
    }
}

#[test]
fn many_environments_step_together_and_end_their_own_episodes() {
    let spec = games::resolve("MinAtar/Freeway").unwrap();
    let config = EnvConfig { num_envs: 4, ..EnvConfig::minatar() };
    let mut env = env::make(&spec, &config).unwrap();
    assert_eq!(env.reset(1).unwrap().len(), 4 * 1000);
    // Freeway's timer (2,500) ends the episode when it goes below zero, on frame 2,501,
    // whatever the agent does.
    let (mut ends, mut steps) = (Vec::new(), 0);
    while ends.len() < 4 && steps < 3000 {
        let s = env.step(&[0, 1, 2, 1]).unwrap();
        ends.extend(s.finished.iter().map(|e| (e.env, e.steps, e.truncated)));
        steps += 1;
    }
    ends.sort();
    assert_eq!(ends, [(0, 2501, false), (1, 2501, false), (2, 2501, false), (3, 2501, false)]);
    let capped = EnvConfig { num_envs: 1, max_episode_frames: 100, ..EnvConfig::minatar() };
    let mut env = env::make(&spec, &capped).unwrap();
    env.reset(1).unwrap();
    let ended: Vec<_> =
        (0..100).filter_map(|_| env.step(&[0]).unwrap().finished.first().cloned()).collect();
    assert_eq!(ended.len(), 1);
    assert!(ended[0].truncated && ended[0].steps == 100, "{ended:?}");
}

/// A MinAtar curriculum refuses what MinAtar does not have, before any work.
#[test]
fn minatar_curricula_refuse_atari_only_settings_with_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let base = "[[stage]]\nname = \"b\"\ngames = [\"MinAtar/Breakout\"]\nbudget = { steps = 10 }\n";
    let cases = [
        ("", "set [network] encoder = \"minatar\""),
        ("[network]\nencoder = \"minatar\"\n[env]\nframe_skip = 4\n", "frame_skip has no meaning"),
        ("[network]\nencoder = \"minatar\"\nframe_difference = true\n", "frame_difference"),
    ];
    for (i, (extra, want)) in cases.iter().enumerate() {
        let path =
            common::write_curriculum(tmp.path(), &format!("bad{i}"), &format!("{extra}{base}"));
        let out = common::uga().arg("check").arg(&path).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(want), "{want}: {err}");
    }
    let atari = "[network]\nencoder = \"minatar\"\n[[stage]]\ngames = [\"ToyCatch\"]\nbudget = { steps = 10 }\n";
    let path = common::write_curriculum(tmp.path(), "toy_on_minatar", atari);
    let out = common::uga().arg("check").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("84x84 frames"));
}

/// A MinAtar install that pip refuses (here: a lock whose hash does not match) ends the run with
/// exit 1 and a message naming MinAtar and the hand-install command. ale-py is already there
/// (linked from uga's own directory); no network: pip sees only a local wheel.
#[test]
fn a_broken_minatar_install_says_so_and_exits_1() {
    uga::env::python::ensure_ready().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let site = tmp.path().join("home/python");
    std::fs::create_dir_all(&site).unwrap();
    for entry in std::fs::read_dir(uga::env::python::python_dir()).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name();
        if !name.to_string_lossy().to_lowercase().starts_with("minatar") {
            std::os::unix::fs::symlink(entry.path(), site.join(name)).unwrap();
        }
    }
    let text = "[network]\nencoder = \"minatar\"\n[[stage]]\ngames = [\"MinAtar/Breakout\"]\nbudget = { steps = 10 }\n";
    let path = common::write_curriculum(tmp.path(), "m", text);
    let mut train = common::uga();
    train.arg("train").arg(&path).arg("--out").arg(tmp.path().join("run"));
    let out = common::run_with_doctored_lock(tmp.path(), "minatar", &mut train);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("could not install minatar") && err.contains("uga-probe==1.0"), "{err}");
    assert!(err.contains("pip install --require-hashes"), "the hand-install command: {err}");
}

/// MinAtar SpaceInvaders learns in well under a minute: the minatar preset with Adam (faster to
/// learn here at this budget than the reference's RMSProp), 15,000 agent steps on one
/// environment, an update every step. Measured on the 2-core Sapphire Rapids dev machine:
/// trained 20.1 +- 9.8 (epsilon 0.05, 16 episodes) against random play's 3-4, in 41 s.
#[test]
fn dqn_learns_minatar_space_invaders_well_above_random() {
    use std::sync::atomic::AtomicBool;
    use uga::curriculum;
    use uga::run_dir::RunDir;
    use uga::train;
    let text = r#"name = "learn_minatar"
seed = 1
preset = "minatar"
[network]
encoder = "minatar"
[agent]
optimizer = "adam"
adam_eps = 1.5e-4
learning_starts = 1000
epsilon_decay_steps = 5000
[env]
num_envs = 1
[[stage]]
name = "si"
games = ["MinAtar/SpaceInvaders"]
budget = { steps = 15000 }
"#;
    let dir = tempfile::tempdir().unwrap();
    let plan = curriculum::parse(text, std::path::Path::new("learn_minatar.toml"), 1.0).unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let summary = train::train(&plan, &rd, &mut train::Quiet, &AtomicBool::new(false)).unwrap();
    let ck = uga::checkpoint::Checkpoint::read(&summary.stage_checkpoints[0]).unwrap();
    let mut agent = ck.restore(&uga::agent::device("flex").unwrap()).unwrap();
    let spec = games::resolve("MinAtar/SpaceInvaders").unwrap();
    let env = plan.stages[0].env.clone();
    let trained = uga::evaluation::evaluate(&mut agent, &spec, &env, 16, 0.05, 99).unwrap();
    let random = uga::evaluation::evaluate(&mut agent, &spec, &env, 16, 1.0, 99).unwrap();
    eprintln!(
        "trained {:.2} +- {:.2}, random {:.2} +- {:.2}",
        trained.mean, trained.std, random.mean, random.std
    );
    assert!(random.mean < 6.0, "random play shoots few aliens: {}", random.mean);
    assert!(
        trained.mean > 2.0 * random.mean + 3.0,
        "trained {:.2} vs random {:.2}",
        trained.mean,
        random.mean
    );
}

/// The binary end to end: a short MinAtar run, then its agent zero-shot on a MinAtar game it
/// never saw (MinAtar's own protocol) and, refused with exit 2, on a game of 84x84 frames.
#[test]
fn a_minatar_agent_plays_zero_shot_on_minatar_and_is_refused_elsewhere() {
    let tmp = tempfile::tempdir().unwrap();
    let text = "preset = \"minatar\"\n[network]\nencoder = \"minatar\"\n[agent]\nlearning_starts = 32\n[env]\nnum_envs = 2\n[[stage]]\nname = \"b\"\ngames = [\"MinAtar/Breakout\"]\nbudget = { steps = 200 }\n";
    let path = common::write_curriculum(tmp.path(), "tiny_minatar", text);
    let run = tmp.path().join("run");
    let out = common::uga()
        .arg("train")
        .arg(&path)
        .arg("--out")
        .arg(&run)
        .arg("--no-estimate")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let ck = run.join("stage-1.safetensors");
    let zero_shot = |game: &str| {
        let out = common::uga()
            .args(["zero-shot", game, "--episodes", "2", "--checkpoint"])
            .arg(&ck)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).to_string()
            + &String::from_utf8_lossy(&out.stderr);
        (out.status.code(), text)
    };
    let (code, text) = zero_shot("MinAtar/SpaceInvaders");
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("MinAtar/SpaceInvaders: mean raw score"), "{text}");
    let (code, text) = zero_shot("ToyCatch");
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("takes 10x10x10 observations but ToyCatch gives 4x84x84"), "{text}");
}
