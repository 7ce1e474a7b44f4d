//! Curriculum files: every shipped one validates; bad input is refused before any work, with
//! the file, the line and the key.

use std::path::Path;

use uga::Error;
use uga::curriculum::{self, PartInit, Source};

#[test]
fn every_shipped_curriculum_validates() {
    let mut n = 0;
    for entry in std::fs::read_dir("curricula").unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let plan =
                curriculum::load(&path, 1.0).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            plan.check_feasible().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            // What `--quick` runs must be feasible too.
            let mut quick = curriculum::load(&path, curriculum::quick::SCALE).unwrap();
            quick.quick_look();
            quick.check_feasible().unwrap_or_else(|e| panic!("{} --quick: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 10, "only {n} curricula");
}

#[test]
fn shooters_is_the_universal_agent() {
    let plan = curriculum::load(Path::new("curricula/shooters.toml"), 0.001).unwrap();
    let games: Vec<&str> = plan.stages.iter().map(|s| s.games[0].name.as_str()).collect();
    assert_eq!(games, ["SpaceInvaders", "JourneyEscape", "Phoenix"]);
    assert_eq!(plan.network.num_actions, 18);
    // Sequential: each game continues from the one before; --scale shrinks the budgets.
    assert_eq!(plan.stages[1].source, Source::Stage(0));
    assert_eq!(plan.stages[1].encoder, PartInit::Load);
    assert_eq!(plan.stages[0].budget.episodes, Some(1));
    assert_eq!(plan.evaluate.as_ref().unwrap().games[0].name, "DemonAttack");
    assert_eq!(plan.stages[0].dqn.batch_size, 128);
    let inter = curriculum::load(Path::new("curricula/shooters_interleaved.toml"), 1.0).unwrap();
    assert_eq!(inter.stages.len(), 1);
    assert_eq!(inter.stages[0].games.len(), 3);
    // The paper's curricula and MinAtar's evaluate every game after every stage out of the box
    // (an interleaved one, of one stage, too: its row is what compares with sequential).
    for p in [
        "shooters.toml",
        "shooters_interleaved.toml",
        "minatar_sequential.toml",
        "minatar_interleaved.toml",
        "cross_space_invaders_to_assault.toml",
        "cross_assault_to_space_invaders.toml",
    ] {
        let plan = curriculum::load(&Path::new("curricula").join(p), 1.0).unwrap();
        assert!(plan.eval_after_stages, "{p}");
    }
    let labels: Vec<&str> = plan.eval_targets.iter().map(|t| t.label.as_str()).collect();
    assert_eq!(labels, ["SpaceInvaders", "JourneyEscape", "Phoenix", "DemonAttack"]);
}

#[test]
fn within_game_transfer_freezes_the_encoder() {
    let plan = curriculum::load(Path::new("curricula/within_breakout.toml"), 1.0).unwrap();
    let s = &plan.stages[1];
    assert_eq!((s.encoder, s.head, s.freeze_layers), (PartInit::LoadFreeze, PartInit::Fresh, 3));
    assert!(plan.describe().contains("encoder load+freeze, head fresh"));
}

/// The plan's summary names the learner each file trains on here (no oneDNN loaded to say so).
#[test]
fn the_summary_names_the_learner() {
    let learner = |file: &str| {
        let plan = curriculum::load(Path::new(file), 1.0).unwrap();
        plan.describe().lines().next().unwrap().to_string()
    };
    assert!(learner("curricula/shooters.toml").contains("  learner host  "));
    assert!(learner("curricula/shooters_impala.toml").contains("  learner onednn_f32  "));
}

/// Where `auto` keeps the host learner over oneDNN the summary says why, and only there.
#[test]
fn the_summary_says_why_auto_keeps_the_host_learner() {
    let why = "learner auto: the host learner, as oneDNN's float32 update was no faster";
    let summary = |file: &str, set: &[&str]| {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        curriculum::load_with(Path::new(file), 1.0, &set).unwrap().describe()
    };
    let plan = summary("curricula/shooters.toml", &[]);
    assert!(plan.contains(why));
    // And the faster bfloat16 learner, where this CPU has its instructions: Linux's account
    // of the CPU (AVX512-BF16, which AMX CPUs have too), not the code's own test of it.
    if let Ok(cpuinfo) = std::fs::read_to_string("/proc/cpuinfo") {
        let flags = cpuinfo.lines().find(|l| l.starts_with("flags")).unwrap_or_default();
        let bf16 = flags.split_whitespace().any(|f| f == "avx512_bf16");
        let hint = "this CPU has bfloat16 instructions: agent.precision = \"bf16\" trains on";
        assert_eq!(plan.contains(hint), bf16, "the bfloat16 hint where the CPU has bfloat16");
    }
    for set in [&["agent.learner=host"][..], &["agent.learner=onednn"], &["agent.precision=bf16"]] {
        assert!(!summary("curricula/shooters.toml", set).contains(why), "{set:?}");
    }
    assert!(!summary("curricula/shooters_impala.toml", &[]).contains(why));
}

fn bad(text: &str) -> Error {
    curriculum::parse(text, Path::new("bad.toml"), 1.0).expect_err("should be refused")
}

const OK_STAGE: &str =
    "[[stage]]\nname = \"a\"\ngames = [\"ToyCatch\"]\nbudget = { steps = 100 }\n";

#[test]
fn malformed_curricula_name_the_file_line_and_key() {
    let cases: &[(&str, &str)] = &[
        (&format!("sed = 1\n{OK_STAGE}"), "unknown field `sed`"),
        (&format!("seed = \"one\"\n{OK_STAGE}"), "seed"),
        ("[[stage]]\ngames = [\"ToyCatch\"]\nbudget = { steps = 0 }\n", "positive"),
        (
            "[[stage]]\ngames = [\"ToyCatch\"]\nbudget = { steps = 10, episodes = 3 }\n",
            "exactly one",
        ),
        ("[[stage]]\ngames = [\"ToyCatch\"]\nbudget = { hours = 3 }\n", "unknown field `hours`"),
        ("[[stage]]\ngames = [\"ToyCatchh\"]\nbudget = { steps = 10 }\n", "did you mean ToyCatch"),
        (&format!("[agent]\nbatch_sise = 3\n{OK_STAGE}"), "batch_sise"),
        (&format!("[agent]\nbatch_size = 0\n{OK_STAGE}"), "batch_size"),
        (&format!("[env]\nnum_envs = 0\n{OK_STAGE}"), "num_envs"),
        (
            "[[stage]]\ngames = [\"ToyCatch\"]\nbudget = { steps = 10 }\ninit = { from = \"missing.safetensors\", encoder = \"load\" }\n",
            "does not exist",
        ),
        (
            "[[stage]]\ngames = [\"ToyCatch\"]\nbudget = { steps = 10 }\ninit = { encoder = \"load+freeze\" }\n",
            "names nothing to load",
        ),
        (
            "[[stage]]\ngames = [\"ToyCatch\"]\nbudget = { steps = 10 }\ninit = { from = \"previous\", encoder = \"load\" }\n",
            "no previous stage",
        ),
        (
            &format!(
                "{OK_STAGE}[[stage]]\nname = \"b\"\ngames = [\"ToyDodge\"]\nbudget = {{ steps = 10 }}\ninit = {{ from = \"previous\", encoder = \"load\", freeze_layers = 2 }}\n"
            ),
            "freeze_layers",
        ),
        (
            &format!(
                "{OK_STAGE}[[stage]]\nname = \"a\"\ngames = [\"ToyDodge\"]\nbudget = {{ steps = 10 }}\n"
            ),
            "unique",
        ),
        ("", "at least one [[stage]]"),
    ];
    for (text, want) in cases {
        let e = bad(text);
        let msg = e.to_string();
        assert!(matches!(e, Error::Config { .. }), "{msg}");
        assert!(msg.starts_with("bad.toml"), "message names the file: {msg}");
        assert!(msg.contains(want), "expected `{want}` in: {msg}\n--- for:\n{text}");
    }
    // Parse errors carry the line.
    let msg = bad(&format!("{OK_STAGE}\n\nbogus = 1\n")).to_string();
    assert!(msg.starts_with("bad.toml:"), "{msg}");
}

#[test]
fn the_binary_refuses_a_bad_curriculum_with_exit_status_2() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("typo.toml");
    std::fs::write(&path, format!("seeed = 3\n{OK_STAGE}")).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_uga"))
        .arg("train")
        .arg(&path)
        .arg("--out")
        .arg(dir.path().join("run"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("typo.toml") && err.contains("seeed"), "{err}");
    assert!(!dir.path().join("run").exists(), "nothing is written before validation passes");
}

#[test]
fn a_checkpoint_that_does_not_fit_is_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let device = uga::agent::device("flex").unwrap();
    let small = uga::agent::Agent::new(
        uga::model::QNetworkConfig::new().with_channels([32, 32, 32]),
        Default::default(),
        &device,
        0,
    );
    uga::checkpoint::save(&small, serde_json::Value::Null, &dir.path().join("small.safetensors"))
        .unwrap();
    let text = "[[stage]]\nname = \"t\"\ngames = [\"ToyShoot\"]\nbudget = { steps = 10 }\ninit = { from = \"small.safetensors\", encoder = \"load\" }\n";
    let path = dir.path().join("t.toml");
    std::fs::write(&path, text).unwrap();
    let msg = curriculum::load(&path, 1.0).unwrap_err().to_string();
    assert!(
        msg.contains("small.safetensors")
            && msg.contains("encoder.conv2.")
            && msg.contains("shape"),
        "{msg}"
    );
    // A checkpoint with the right shapes passes.
    let fits =
        uga::agent::Agent::new(uga::model::QNetworkConfig::new(), Default::default(), &device, 0);
    uga::checkpoint::save(&fits, serde_json::Value::Null, &dir.path().join("small.safetensors"))
        .unwrap();
    curriculum::load(&path, 1.0).unwrap();
}

/// The shipped EWC curriculum's quick look used to train its first stage, then fail (exit 1)
/// for too little memory for the Fisher estimate; now the quick look gives each EWC stage the
/// steps it needs and the whole run finishes. A budget the plan can see is too small is
/// refused before work starts (exit 2).
#[test]
fn the_ewc_curriculum_runs_its_quick_look_and_a_too_small_budget_is_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_uga"))
        .args(["train", "curricula/toy_sequential_ewc.toml", "--quick", "--no-estimate", "--out"])
        .arg(dir.path().join("run"))
        .output()
        .unwrap();
    let all =
        format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{all}");
    assert!(uga::run_dir::is_finished(&dir.path().join("run")), "{all}");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_uga"))
        .args([
            "train",
            "curricula/toy_sequential_ewc.toml",
            "--scale",
            "0.001",
            "--no-estimate",
            "--out",
        ])
        .arg(dir.path().join("small"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("Fisher estimate") && err.contains("at least"), "{err}");
    assert!(!dir.path().join("small").exists(), "refused before the run directory");
}

#[test]
fn evaluations_end_at_their_frame_cap_and_the_cap_is_the_users() {
    let text = |extra: &str, games: &str| {
        format!(
            "name = \"cap\"\n{extra}\n[[stage]]\nname = \"a\"\ngames = [\"ToyCatch\"]\nbudget = {{ steps = 100 }}\n[[stage]]\nname = \"b\"\ngames = [\"ToyDodge\"]\nbudget = {{ steps = 100 }}\n[evaluate]\ngames = [{games}]\n"
        )
    };
    let parse = |t: &str| curriculum::parse(t, Path::new("cap.toml"), 1.0).unwrap();
    // Default: five minutes of play, for the matrix and the zero-shot games alike; training
    // keeps the 30-minute cap.
    let plan = parse(&text("", "\"ToyShoot\""));
    assert_eq!(plan.eval_max_frames, curriculum::EVAL_MAX_FRAMES);
    assert_eq!(curriculum::EVAL_MAX_FRAMES, 18_000);
    assert!(plan.eval_targets.iter().all(|t| t.env.max_episode_frames == 18_000));
    assert_eq!(plan.evaluate.as_ref().unwrap().env.max_episode_frames, 18_000);
    assert_eq!(plan.stages[0].env.max_episode_frames, 108_000);
    // Set by the user; a stage's own evaluations (no matrix) are capped too.
    let plan = parse(&text("eval_max_frames = 4000\neval_games = \"stage\"", "\"ToyShoot\""));
    assert!(plan.eval_targets.is_empty());
    assert_eq!(plan.evaluation_targets(1)[0].env.max_episode_frames, 4000);
    assert_eq!(plan.evaluate.as_ref().unwrap().env.max_episode_frames, 4000);
    // A lower training cap stays the lower.
    let plan =
        parse(&text("eval_max_frames = 50000\n[env]\nmax_episode_frames = 2000", "\"ToyShoot\""));
    assert!(plan.eval_targets.iter().all(|t| t.env.max_episode_frames == 2000));
    let err = bad(&text("eval_max_frames = 0", "\"ToyShoot\"")).to_string();
    assert!(err.contains("eval_max_frames") && err.contains("bad.toml"), "{err}");
}
