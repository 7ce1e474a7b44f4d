//! What several integration tests share: the binary under test, the small toy curricula they
//! train in seconds ([`Toy`]), a Slurm check and pinned-install helpers.
// Each test crate compiles this module and uses its own part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The `uga` binary this test crate was built with.
pub fn uga() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uga"))
}

/// The small curricula the tests train, built from one set of fast DQN settings that each
/// test changes only where it differs: `preset = "nature"`, batches of 16 from step 64 every 8
/// steps, a 4,000-transition memory, epsilon over 500 steps, a hard target update every 10
/// updates, 4 environments a game. Keys set again replace the default; `tables` (stages,
/// `[evaluate]`, `[network]`) go after `[agent]` and `[env]` as written.
pub struct Toy {
    top: Vec<(String, String)>,
    agent: Vec<(String, String)>,
    env: Vec<(String, String)>,
    tables: String,
}

/// `text` as a TOML string.
fn quoted(text: &str) -> String {
    toml::Value::String(text.to_string()).to_string()
}

fn set(keys: &mut Vec<(String, String)>, key: &str, value: &str) {
    match keys.iter_mut().find(|(k, _)| k == key) {
        Some(kv) => kv.1 = value.to_string(),
        None => keys.push((key.to_string(), value.to_string())),
    }
}

impl Toy {
    pub fn new(name: &str) -> Self {
        let kv = |k: &str, v: &str| (k.to_string(), v.to_string());
        Self {
            top: vec![kv("name", &quoted(name)), kv("preset", "\"nature\"")],
            agent: vec![
                kv("batch_size", "16"),
                kv("learning_starts", "64"),
                kv("update_every", "8"),
                kv("replay_capacity", "4000"),
                kv("epsilon_decay_steps", "500"),
                kv("target_update", "{ kind = \"hard\", every = 10 }"),
            ],
            env: vec![kv("num_envs", "4")],
            tables: String::new(),
        }
    }
    /// A top-level key (`seed`, `schedule`, `eval_every`, ...), its value as TOML.
    pub fn top(mut self, key: &str, value: &str) -> Self {
        set(&mut self.top, key, value);
        self
    }
    /// An `[agent]` key, its value as TOML.
    pub fn agent(mut self, key: &str, value: &str) -> Self {
        set(&mut self.agent, key, value);
        self
    }
    /// An `[env]` key, its value as TOML.
    pub fn env(mut self, key: &str, value: &str) -> Self {
        set(&mut self.env, key, value);
        self
    }
    /// Tables after `[agent]` and `[env]`, as TOML text.
    pub fn tables(mut self, text: &str) -> Self {
        self.tables.push_str(text.trim_start_matches('\n'));
        self
    }
    /// One `[[stage]]` of `games` (TOML strings) for `budget` (`steps = 400`, `episodes = 2`).
    pub fn stage(self, name: &str, games: &[&str], budget: &str) -> Self {
        let games: Vec<String> = games.iter().map(|g| quoted(g)).collect();
        let text = format!(
            "[[stage]]\nname = {}\ngames = [{}]\nbudget = {{ {budget} }}\n",
            quoted(name),
            games.join(", ")
        );
        self.tables(&text)
    }
    pub fn toml(&self) -> String {
        let lines = |keys: &[(String, String)]| -> String {
            keys.iter().map(|(k, v)| format!("{k} = {v}\n")).collect()
        };
        format!(
            "{}[agent]\n{}[env]\n{}{}",
            lines(&self.top),
            lines(&self.agent),
            lines(&self.env),
            self.tables
        )
    }
}

/// A ToyDodge run of `steps` agent steps under `seed` with the small settings; `extra` goes
/// at the top level (e.g. `checkpoint_every = 200`), and `update_every` sets how often it
/// learns.
pub fn toy_dodge(name: &str, seed: u64, steps: u64, update_every: u64, extra: &str) -> String {
    let toy = Toy::new(name)
        .top("seed", &seed.to_string())
        .agent("update_every", &update_every.to_string())
        .stage("dodge", &["ToyDodge"], &format!("steps = {steps}"))
        .toml();
    format!("{extra}\n{toy}")
}

/// A replay memory of real toy transitions: `steps` vector steps of 4 environments of `game`
/// under a fixed action pattern, into a memory of `capacity` (`prioritized` or not); and the
/// environments' last observations.
pub fn toy_replay(
    game: uga::env::toy::ToyGame,
    capacity: usize,
    prioritized: bool,
    steps: u32,
) -> (uga::agent::Replay, Vec<u8>) {
    use uga::env::{self, EnvConfig, OBS_BYTES};
    let spec = game.spec();
    let mut e = env::make(&spec, &EnvConfig { num_envs: 4, ..Default::default() }).unwrap();
    let mut obs = e.reset(0).unwrap().to_vec();
    let mut r =
        uga::agent::Replay::new(env::ObsShape::ATARI, capacity, &[0; 4], prioritized, 0.6, 0.99, 1);
    for (i, o) in obs.chunks_exact(OBS_BYTES).enumerate() {
        r.push_start(i, o);
    }
    for t in 0..steps {
        let a: Vec<u32> = (0..4).map(|i| (t + i) % 6).collect();
        let s = e.step(&a).unwrap();
        for (i, o) in s.obs.chunks_exact(OBS_BYTES).enumerate() {
            if s.reset[i] {
                r.push_start(i, o)
            } else {
                let action = spec.actions.canonical(a[i] as usize);
                r.push_step(i, o, action, s.rewards[i], s.terminated[i])
            }
        }
        obs.copy_from_slice(s.obs);
    }
    (r, obs)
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
    let mut toy = Toy::new("learn_catch")
        .top("seed", "1")
        .agent("learning_rate", "1e-3")
        .agent("learning_starts", "500")
        .agent("replay_capacity", "20000")
        .agent("epsilon_start", "1.0")
        .agent("epsilon_end", "0.05")
        .agent("epsilon_decay_steps", "2000")
        .agent("n_step", "3")
        .agent("double_dqn", "true")
        .agent("target_update", "{ kind = \"hard\", every = 50 }")
        .env("num_envs", "8")
        .env("repeat_action_probability", "0.0");
    for line in agent_extra.lines().filter(|l| !l.trim().is_empty()) {
        let (k, v) = line.split_once('=').expect("agent_extra holds `key = value` lines");
        toy = toy.agent(k.trim(), v.trim());
    }
    toy.stage("catch", &["ToyCatch"], "steps = 6400").toml()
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

/// Builds the test wheel (no network needed) `uga_probe-1.0-py3-none-any.whl` in `dir` and returns its path and sha256.
pub fn probe_wheel(dir: &Path) -> (PathBuf, String) {
    let script = r#"
import base64, hashlib, sys, zipfile
out = sys.argv[1] + "/uga_probe-1.0-py3-none-any.whl"
files = {
    "uga_probe/__init__.py": b"VALUE = 42\n",
    "uga_probe-1.0.dist-info/METADATA": b"Metadata-Version: 2.1\nName: uga-probe\nVersion: 1.0\n",
    "uga_probe-1.0.dist-info/WHEEL": b"Wheel-Version: 1.0\nGenerator: uga-test\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
}
record = []
with zipfile.ZipFile(out, "w") as z:
    for name, data in files.items():
        z.writestr(name, data)
        digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        record.append(f"{name},sha256={digest},{len(data)}")
    record.append("uga_probe-1.0.dist-info/RECORD,,")
    z.writestr("uga_probe-1.0.dist-info/RECORD", "\n".join(record) + "\n")
print(hashlib.sha256(open(out, "rb").read()).hexdigest())
"#;
    let out = std::process::Command::new(uga::env::python::python_executable())
        .args(["-c", script])
        .arg(dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let hash = String::from_utf8(out.stdout).unwrap().trim().to_string();
    (dir.join("uga_probe-1.0-py3-none-any.whl"), hash)
}

/// A lock of one `[group]` holding the test wheel under `hash`.
pub fn probe_lock(group: &str, hash: &str) -> String {
    format!("# a test lock\n[{group}]\nuga-probe==1.0 --hash=sha256:{hash}\n")
}

/// Runs `cmd` with `UGA_HOME = dir/home` under a lock whose `group` pins the test wheel at a
/// wrong sha256, pip seeing only a local wheel directory (no network): the first install of
/// `group` must be refused.
pub fn run_with_doctored_lock(dir: &Path, group: &str, cmd: &mut Command) -> std::process::Output {
    let wheels = dir.join("wheels");
    std::fs::create_dir(&wheels).unwrap();
    let (_, good) = probe_wheel(&wheels);
    let wrong: String = good.chars().rev().collect();
    let lock = dir.join("python.lock");
    std::fs::write(&lock, probe_lock(group, &wrong)).unwrap();
    cmd.env("UGA_HOME", dir.join("home"))
        .env("UGA_PYTHON_LOCK", &lock)
        .env("PIP_NO_INDEX", "1")
        .env("PIP_FIND_LINKS", &wheels)
        .output()
        .unwrap()
}

/// The largest elementwise difference between two sets of parameters, and where.
pub fn max_abs_diff(
    a: &uga::model::params::NamedParams,
    b: &uga::model::params::NamedParams,
) -> (String, f32) {
    let mut worst = (String::new(), 0.0f32);
    for (k, x) in a {
        let y = &b[k];
        assert_eq!(x.shape, y.shape, "{k}");
        let d = x.data.iter().zip(&y.data).fold(0.0f32, |m, (p, q)| m.max((p - q).abs()));
        if d > worst.1 {
            worst = (k.clone(), d);
        }
    }
    worst
}

/// Elastic weight consolidation on Burn's autodiff learner on `device` (its penalty computed
/// there) against the host learner on the CPU: the same Fisher from the same batches, the same
/// losses and penalized updates, which differ from unpenalized ones. Returns the host agent,
/// anchored and trained.
pub fn ewc_learners_agree(device: &burn::prelude::Device) -> uga::agent::Agent {
    use uga::agent::ewc::EwcConfig;
    use uga::agent::{Agent, DqnConfig, GameHead, LearnerKind, Preset};
    use uga::env::toy::ToyGame;
    let cpu = uga::agent::device("flex").unwrap();
    let ewc = EwcConfig { lambda: 1e5, fisher_batches: 3, online: false, decay: 1.0 };
    let dqn = DqnConfig { batch_size: 6, ewc: Some(ewc), ..DqnConfig::preset(Preset::Nature) };
    let net = uga::model::QNetworkConfig::new().with_hidden(64);
    let mut host = Agent::with_learner(net.clone(), dqn.clone(), &cpu, 5, LearnerKind::Host);
    let mut auto = Agent::with_learner(net.clone(), dqn.clone(), device, 5, LearnerKind::Autodiff);
    let mut free = Agent::with_learner(net, dqn, &cpu, 5, LearnerKind::Host);
    assert_eq!(auto.learner(), LearnerKind::Autodiff);
    host.set_networks(auto.online(), auto.target());
    free.set_networks(auto.online(), auto.target());
    let (replay, _) = toy_replay(ToyGame::Catch, 2000, true, 60);
    let heads = [GameHead::new(&ToyGame::Catch.spec(), host.num_actions()).unwrap()];
    let mut rng = rand_pcg::Pcg64::new(7, 7);
    let batches: Vec<_> = (0..3).map(|_| replay.sample(6, 1.0, &mut rng).unwrap()).collect();
    let (fh, fa) = (host.fisher(batches.clone(), &heads), auto.fisher(batches, &heads));
    assert_eq!(fh.keys().collect::<Vec<_>>(), fa.keys().collect::<Vec<_>>());
    for (path, h) in &fh {
        let scale = h.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-12);
        let d = h.iter().zip(&fa[path]).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(d <= 1e-3 * scale, "Fisher of `{path}` differs by {d} (largest {scale})");
        assert!(h.iter().all(|&x| x >= 0.0));
    }
    host.consolidate(fh);
    auto.consolidate(fa);
    for step in 0..6 {
        let b = replay.sample(6, 0.4, &mut rng).unwrap();
        let (sh, sa) = (host.update(&b, &heads), auto.update(&b, &heads));
        free.update(&b, &heads);
        let near = |x: f32, y: f32| (x - y).abs() <= 1e-3 * y.abs().max(1e-3);
        assert!(near(sh.loss, sa.loss), "step {step}: TD loss {} vs {}", sh.loss, sa.loss);
        assert!(
            near(sh.grad_norm, sa.grad_norm),
            "step {step}: grad norm {} vs {}",
            sh.grad_norm,
            sa.grad_norm
        );
    }
    let tolerance = 0.02 * host.dqn.learning_rate;
    let (k, d) = max_abs_diff(&host.online_params(), &auto.online_params());
    assert!(d < tolerance, "online `{k}` differs by {d}");
    let (_, moved) = max_abs_diff(&host.online_params(), &free.online_params());
    assert!(moved > 10.0 * tolerance, "the penalty changes the steps ({moved})");
    host
}
