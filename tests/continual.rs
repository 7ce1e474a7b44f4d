//! The evaluation matrix and the continual-learning metrics: formulas on hand-made logs with
//! known answers, and a sequential toy curriculum in which forgetting really happens.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use uga::curriculum;
use uga::evaluation::continual::{Matrix, Metrics};
use uga::run_dir::{EpisodeRecord, RunDir};
use uga::train;

const THREE: &str = r#"
name = "three"
schedule = "sequential"
preset = "nature"
[agent]
batch_size = 16
learning_starts = 100
replay_capacity = 2000
[env]
num_envs = 2
[[stage]]
name = "s"
games = ["ToyCatch", "ToyDodge", "ToyShoot"]
budget = { steps = 100 }
[evaluate]
games = ["ToyCatch", "Breakout"]
"#;

fn eval(stage: &str, game: &str, steps: u64, score: f64, stage_end: bool) -> EpisodeRecord {
    EpisodeRecord {
        kind: "eval".into(),
        stage: stage.into(),
        game: game.into(),
        episode: 1,
        agent_steps: steps,
        frames: steps * 4,
        raw_return: score,
        clipped_return: score.clamp(-1.0, 1.0),
        length_steps: 10,
        length_frames: 40,
        truncated: false,
        mean_loss: None,
        ewc_penalty: None,
        epsilon: 0.0,
        wall_s: 0.0,
        steps_per_s: 0.0,
        stage_end,
    }
}

#[test]
fn a_multi_stage_curriculum_evaluates_every_game_in_curriculum_order() {
    let plan = curriculum::parse(THREE, Path::new("three.toml"), 1.0).unwrap();
    let labels: Vec<&str> = plan.eval_targets.iter().map(|t| t.label.as_str()).collect();
    // Trained games in the order stages train them, then the held-out game not trained.
    assert_eq!(labels, ["ToyCatch", "ToyDodge", "ToyShoot", "Breakout"]);
    assert!(plan.eval_after_stages);
    let single = THREE.replace("schedule = \"sequential\"", "schedule = \"interleaved\"");
    let one = curriculum::parse(&single, Path::new("one.toml"), 1.0).unwrap();
    assert!(!one.eval_after_stages && one.eval_targets.is_empty(), "one stage: as before");
    let forced = format!("eval_games = \"all\"\n{single}");
    assert!(curriculum::parse(&forced, Path::new("f.toml"), 1.0).unwrap().eval_after_stages);
    let stage = format!("eval_games = \"stage\"\n{THREE}");
    assert!(!curriculum::parse(&stage, Path::new("s.toml"), 1.0).unwrap().eval_after_stages);
}

#[test]
fn metrics_on_a_hand_made_matrix() {
    let plan = curriculum::parse(THREE, Path::new("three.toml"), 1.0).unwrap();
    let s: Vec<String> = plan.stages.iter().map(|s| s.name.clone()).collect();
    // Scores after stages 1, 2, 3 (one episode each), with a periodic evaluation in stage 2.
    let table: [(&str, [f64; 3]); 4] = [
        ("ToyCatch", [8.0, 2.0, -1.0]),
        ("ToyDodge", [-3.0, 5.0, 4.0]),
        ("ToyShoot", [0.5, 1.0, 6.0]),
        ("Breakout", [1.7, 31.7, 16.7]),
    ];
    let mut log = Vec::new();
    for (i, stage) in s.iter().enumerate() {
        if i == 1 {
            log.push(eval(stage, "ToyCatch", 150, 4.0, false));
        }
        for (game, scores) in &table {
            log.push(eval(stage, game, 100 * (i as u64 + 1), scores[i], true));
        }
    }
    let m = Matrix::from_log(&plan, &log);
    assert_eq!(m.games, ["ToyCatch", "ToyDodge", "ToyShoot", "Breakout"]);
    assert_eq!(m.rows.len(), 4, "three stage ends and one periodic row");
    assert_eq!(m.stage_ends().count(), 3);
    assert!(
        !m.rows[1].stage_end && m.rows[1].cells[1].is_none(),
        "the periodic row has ToyCatch only"
    );
    let csv = m.to_csv();
    assert_eq!(csv.lines().count(), 5);
    assert!(csv.lines().next().unwrap().contains("ToyCatch mean,ToyCatch std,ToyCatch episodes"));

    let metrics = Metrics::compute(&plan, &m, &log);
    let g = |name: &str| metrics.games.iter().find(|g| g.game == name).unwrap();
    let catch = g("ToyCatch");
    assert_eq!(catch.stages, [0]);
    assert_eq!((catch.after_own_training, catch.final_score), (Some(8.0), Some(-1.0)));
    assert_eq!(catch.forgetting, Some(9.0), "best earlier 8 minus final -1");
    // No human reference: normalized by the largest |return| seen for the game (8).
    assert_eq!(
        (catch.forgetting_normalized, catch.normalized_by),
        (Some(9.0 / 8.0), "max_abs_return")
    );
    assert_eq!(catch.zero_shot_before_training, None, "trained first");
    let dodge = g("ToyDodge");
    assert_eq!(dodge.forgetting, Some(1.0), "5 after its stage, 4 at the end");
    assert_eq!(dodge.zero_shot_before_training, Some(-3.0), "after stage 1, before its own");
    let shoot = g("ToyShoot");
    assert_eq!(shoot.forgetting, None, "trained last: nothing to forget yet");
    assert_eq!(shoot.zero_shot_before_training, Some(1.0), "the row just before its stage");
    // Breakout is held out: human-normalized with DQN Zoo's random 1.7 and human 30.5.
    let breakout = g("Breakout");
    assert!(!breakout.trained && breakout.forgetting.is_none());
    let hns = breakout.final_human_normalized.unwrap();
    assert!((hns - 15.0 / 28.8).abs() < 1e-9, "{hns}");
    let avg = metrics.average_forgetting_normalized.unwrap();
    assert!((avg - (9.0 / 8.0 + 1.0 / 5.0) / 2.0).abs() < 1e-9, "{avg}");
    assert_eq!(metrics.average_final_human_normalized, Some(hns), "only Breakout has a reference");
}

/// ToyCatch, then ToyDodge with one network (`curricula/toy_sequential.toml` without its third
/// game, 6,400 steps a game): ToyDodge's head learns to avoid what ToyCatch must catch.
/// Measured on the 2-core AMD EPYC, seeds 0-5: ToyCatch 4.4-9.0 after its stage, forgotten by
/// 12.8-18.6 (the file's seed 1: 6.6, 16.3). The file's three games at 4,800 steps each, as this
/// test ran before, learned ToyCatch past 2 in one seed of six, and their run took 1.28x as
/// long (`uga train`, 3 pairs).
#[test]
fn sequential_toy_training_forgets_the_first_game() {
    let games = [r#"stage.*.games=["ToyCatch","ToyDodge"]"#.to_string()];
    let plan =
        curriculum::load_with(Path::new("curricula/toy_sequential.toml"), 1.0, &games).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    train::train(&plan, &rd, &mut train::Quiet, &AtomicBool::new(false)).unwrap();
    let csv = std::fs::read_to_string(rd.path.join("eval_matrix.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2, "a header and one row per stage:\n{csv}");
    let header = csv.lines().next().unwrap();
    let (catch_col, dodge_col) = (header.find("ToyCatch mean"), header.find("ToyDodge mean"));
    assert!(catch_col.unwrap() < dodge_col.unwrap(), "columns in curriculum order: {header}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rd.path.join("cl_metrics.json")).unwrap())
            .unwrap();
    let catch = &json["metrics"]["games"][0];
    assert_eq!(catch["game"], "ToyCatch");
    let (after, forgetting) =
        (catch["after_own_training"].as_f64().unwrap(), catch["forgetting"].as_f64().unwrap());
    eprintln!("ToyCatch after its stage {after:.2}, forgetting {forgetting:.2}\n{csv}");
    assert!(after > 2.0, "ToyCatch was learned first ({after})");
    assert!(forgetting > 3.0, "and forgotten by a clear margin ({forgetting})");
    let report = std::fs::read_to_string(rd.path.join("report.md")).unwrap();
    assert!(
        report.contains("## Evaluation matrix") && report.contains("## Continual-learning metrics")
    );
    for figure in ["eval_matrix.svg", "eval_matrix.png", "eval_over_run.svg", "eval_over_run.png"] {
        assert!(rd.path.join("report").join(figure).exists(), "{figure}");
    }
}

/// Stops the run when the group moves on to the seed named.
struct StopAt<'a> {
    seed: &'a str,
    stop: &'a AtomicBool,
}

impl train::Observer for StopAt<'_> {
    fn notice(&mut self, message: &str) {
        if message.starts_with(self.seed) {
            self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

#[test]
fn a_seed_group_resumes_after_an_interrupt_and_reports_across_seeds() {
    use uga::run_dir::{Group, parse_seeds};
    assert_eq!(parse_seeds("0-2,7").unwrap(), [0, 1, 2, 7]);
    assert!(
        parse_seeds("3-1").is_err() && parse_seeds("1,1").is_err() && parse_seeds("x").is_err()
    );
    // Toy games only, one evaluation episode a game: seconds per seed.
    let tiny = THREE
        .replace("budget = { steps = 100 }", "budget = { steps = 48 }")
        .replace("games = [\"ToyCatch\", \"Breakout\"]", "games = [\"ToyShoot\"]\nepisodes = 1");
    let tiny = format!("eval_episodes = 1\n{tiny}");
    let plan = curriculum::parse(&tiny, Path::new("three.toml"), 1.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("group");
    let group = Group::create(&path, &plan, &[0, 1, 2]).unwrap();
    let stop = AtomicBool::new(false);
    let err = train::train_group(&group, &plan, &mut StopAt { seed: "seed 1", stop: &stop }, &stop)
        .unwrap_err();
    assert!(matches!(err, uga::Error::Interrupted), "{err}");
    assert!(
        uga::run_dir::is_finished(&path.join("s0")) && !uga::run_dir::is_finished(&path.join("s1"))
    );
    assert!(!path.join("s2").exists(), "the third seed had not started");

    let group = Group::open(&path).unwrap().expect("a group");
    let stop = AtomicBool::new(false);
    train::train_group(&group, &group.plan().unwrap(), &mut train::Quiet, &stop).unwrap();
    let latest = std::fs::read_to_string(dir.path().join("LATEST")).unwrap();
    assert_eq!(latest, "group/s2", "zero-shot finds the group's newest run");
    for s in ["s0", "s1", "s2"] {
        assert!(uga::run_dir::is_finished(&path.join(s)), "{s} finished");
        let plan: uga::curriculum::Plan =
            serde_json::from_str(&std::fs::read_to_string(path.join(s).join("plan.json")).unwrap())
                .unwrap();
        assert_eq!(format!("s{}", plan.seed), s, "each run has its own seed");
    }
    let md =
        uga::reporting::continual::write_seeds(&path, &path.join("report"), &group.runs()).unwrap();
    assert!(
        md.contains("3 seeds") && md.contains("| IQM |") && md.contains("| ToyCatch |"),
        "{md}"
    );
    assert!(
        md.contains("across seeds (stage-end rows)") && md.contains("| after 3. s/ToyShoot |"),
        "{md}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path.join("seeds.json")).unwrap()).unwrap();
    let band = std::fs::read_to_string(path.join("report/eval_over_run.svg")).unwrap();
    assert!(band.contains("<polygon") && band.contains("mean of 3 seeds"), "a seed band");
    assert!(std::fs::read(path.join("report/eval_over_run.png")).unwrap().starts_with(b"\x89PNG"));
    let iqm = &json["normalized_final"]["IQM"];
    assert!(iqm["low"].as_f64().unwrap() <= iqm["point"].as_f64().unwrap());
    assert!(iqm["point"].as_f64().unwrap() <= iqm["high"].as_f64().unwrap());
}

/// Records every progress report.
struct Record(Vec<train::Progress>);

impl train::Observer for Record {
    fn progress(&mut self, p: &train::Progress) {
        self.0.push(p.clone());
    }
}

/// Every progress report of [`THREE`] trained for `budget` steps a stage, learning from step
/// `learning_starts`, evaluated only at each stage's end; and the run's wall time, seconds.
fn progress_of(budget: u64, learning_starts: u64) -> (Vec<train::Progress>, f64) {
    let tiny = THREE
        .replace("budget = { steps = 100 }", &format!("budget = {{ steps = {budget} }}"))
        .replace("learning_starts = 100", &format!("learning_starts = {learning_starts}"))
        .replace("[evaluate]\ngames = [\"ToyCatch\", \"Breakout\"]", "");
    let plan =
        curriculum::parse(&format!("eval_games = \"stage\"\n{tiny}"), Path::new("p.toml"), 1.0)
            .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rd = RunDir::create_at(&dir.path().join("run"), &plan).unwrap();
    let mut seen = Record(Vec::new());
    let started = std::time::Instant::now();
    train::train(&plan, &rd, &mut seen, &AtomicBool::new(false)).unwrap();
    (seen.0, started.elapsed().as_secs_f64())
}

#[test]
fn progress_covers_the_whole_curriculum() {
    let (seen, _) = progress_of(48, 100);
    let runs: Vec<f64> = seen.iter().map(|p| p.run_done.expect("step budgets are known")).collect();
    assert!(runs.windows(2).all(|w| w[0] <= w[1] + 1e-12), "never goes back: {runs:?}");
    let end_of_first = seen.iter().rev().find(|p| p.stage == 0).and_then(|p| p.run_done).unwrap();
    assert!((end_of_first - 1.0 / 3.0).abs() < 1e-9, "three equal stages: {end_of_first}");
    assert!((runs.last().unwrap() - 1.0).abs() < 1e-9);
}

#[test]
fn progress_says_where_each_stages_loop_spent_its_time() {
    let (seen, wall) = progress_of(60, 20);
    for w in seen.windows(2).filter(|w| w[0].stage == w[1].stage) {
        let (a, b) = (w[0].loop_time, w[1].loop_time);
        assert!(a.act_s <= b.act_s && a.env_s <= b.env_s && a.learn_s <= b.learn_s, "{a:?} {b:?}");
    }
    let last = seen.last().unwrap().loop_time;
    assert!(last.act_s > 0.0 && last.env_s > 0.0 && last.learn_s > 0.0, "{last:?}");
    assert!(last.act_s + last.env_s + last.learn_s < wall, "{last:?} within {wall} s");
    let shares = last.shares();
    assert!((shares.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{shares:?}");
}

#[test]
fn forward_transfer_on_hand_made_curves() {
    use uga::evaluation::continual::forward_transfer;
    let scratch: Vec<f64> = (0..40).map(|i| i as f64 / 4.0).collect(); // 0 .. 9.75, a ramp
    assert!(forward_transfer(&scratch, &scratch).unwrap().abs() < 1e-12, "the same curve: 0");
    let best: Vec<f64> = vec![9.75; 40];
    assert!(
        (forward_transfer(&best, &scratch).unwrap() - 1.0).abs() < 1e-12,
        "at the top from the start: 1"
    );
    let worst: Vec<f64> = vec![0.0; 40];
    assert!(forward_transfer(&worst, &scratch).unwrap() < 0.0, "below scratch: negative");
    // Twice as fast: the ramp reaches the top in half the episodes, then stays.
    let fast: Vec<f64> = (0..40).map(|i| (i as f64 / 2.0).min(9.75)).collect();
    let ft = forward_transfer(&fast, &scratch).unwrap();
    assert!(ft > 0.3 && ft < 1.0, "{ft}");
    assert_eq!(forward_transfer(&[], &scratch), None);
    assert_eq!(forward_transfer(&[1.0, 1.0], &[1.0, 1.0]), None, "no variation");
    // Cut to the common length: extra episodes of the longer curve do not count.
    assert_eq!(
        forward_transfer(&fast, &scratch[..20]),
        forward_transfer(&fast[..20], &scratch[..20])
    );
}
