//! Sweeps: one curriculum trained under every combination of seeds and grid values, each
//! combination its own run directory inside the sweep's, launched on this machine
//! ([`local`]) or as a Slurm job array ([`slurm`]). Every launcher runs the same
//! `uga sweep run DIR INDEX` ([`run_one`]), which trains a run or resumes it, so a sweep can
//! move between a laptop and a cluster and back.
//!
//! A sweep directory holds:
//! - `sweep.json`: what was asked ([`SweepSpec`]) and every run's seed, settings and directory;
//! - `runs/NNN-.../`: one run directory per run, with its `plan.json` from the start and, while
//!   and after it runs, `status.json` ([`status`]);
//! - `logs/NNN.log`: each run's output, whoever launched it;
//! - `sweep.sbatch`: the array job of the latest Slurm submission.

pub mod local;
pub mod report;
pub mod slurm;
pub mod status;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use serde::{Deserialize, Serialize};

use crate::curriculum::{self, Plan, resources};
use crate::run_dir::{self, RunDir};
use crate::train::{self, Observer};
use crate::{Error, Result};

/// One key of the grid and the values it takes: `--grid agent.learning_rate=1e-3,3e-4`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridAxis {
    pub key: String,
    pub values: Vec<String>,
}

impl GridAxis {
    /// `KEY=V1,V2,...`: values are TOML scalars, as for `--set`.
    pub fn parse(spec: &str) -> Result<Self> {
        let bad = |why: &str| Error::Usage(format!("--grid `{spec}`: {why}; write KEY=V1,V2"));
        let (key, values) = spec.split_once('=').ok_or_else(|| bad("no `=`"))?;
        let key = key.trim();
        if key.is_empty() {
            return Err(bad("no key before `=`"));
        }
        let values: Vec<String> = values.split(',').map(|v| v.trim().to_string()).collect();
        if values.iter().any(String::is_empty) {
            return Err(bad("an empty value"));
        }
        let mut unique = values.clone();
        unique.sort();
        unique.dedup();
        if unique.len() != values.len() {
            return Err(bad("a value named twice"));
        }
        Ok(Self { key: key.to_string(), values })
    }
}

/// What the user asked for; every run's plan is made from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    /// The curriculum file, as an absolute path (runs may start from another directory).
    pub curriculum: PathBuf,
    /// `None`: the curriculum's own seed.
    pub seeds: Option<Vec<u64>>,
    pub grid: Vec<GridAxis>,
    /// `--set KEY=VALUE` for every run, applied before the grid's values.
    pub overrides: Vec<String>,
    pub scale: f64,
    pub quick: bool,
}

/// One grid value of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Setting {
    pub key: String,
    pub value: String,
}

/// One run of the sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEntry {
    pub index: usize,
    pub seed: u64,
    pub settings: Vec<Setting>,
    /// The run directory, relative to the sweep's.
    pub dir: PathBuf,
}

impl RunEntry {
    /// The grid values as one label (`learning_rate=0.001`; `-` for no grid), which the
    /// seeds of one setting share.
    pub fn setting_label(&self) -> String {
        if self.settings.is_empty() {
            return "-".into();
        }
        let parts: Vec<String> =
            self.settings.iter().map(|s| format!("{}={}", s.key, s.value)).collect();
        parts.join(" ")
    }
}

/// A submission of the sweep to a launcher.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Launch {
    /// `local` or `slurm`.
    pub launcher: String,
    /// Slurm's job id.
    pub job_id: Option<String>,
    /// Seconds since the Unix epoch.
    pub at: u64,
    /// The runs it was asked to run (the unfinished ones then).
    pub runs: Vec<usize>,
}

/// `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    /// The curriculum's name.
    pub name: String,
    pub spec: SweepSpec,
    pub runs: Vec<RunEntry>,
    #[serde(default)]
    pub launches: Vec<Launch>,
    #[serde(skip)]
    pub path: PathBuf,
}

const FILE: &str = "sweep.json";

/// Every run of `spec`, each with its validated plan: the grid's cartesian product (first
/// axis slowest), each setting under every seed. Nothing is written.
pub fn expand(spec: &SweepSpec) -> Result<(String, Vec<(RunEntry, Plan)>)> {
    let mut settings: Vec<Vec<Setting>> = vec![Vec::new()];
    for axis in &spec.grid {
        if spec.grid.iter().filter(|a| a.key == axis.key).count() > 1 {
            return Err(Error::Usage(format!("--grid names `{}` twice", axis.key)));
        }
        settings = settings
            .into_iter()
            .flat_map(|s| {
                axis.values.iter().map(move |v| {
                    let mut s = s.clone();
                    s.push(Setting { key: axis.key.clone(), value: v.clone() });
                    s
                })
            })
            .collect();
    }
    let mut runs = Vec::new();
    let mut name = String::new();
    for setting in settings {
        let mut overrides = spec.overrides.clone();
        overrides.extend(setting.iter().map(|s| format!("{}={}", s.key, s.value)));
        let base = curriculum::load_with(&spec.curriculum, spec.scale, &overrides)?;
        name = base.name.clone();
        let seeds = spec.seeds.clone().unwrap_or_else(|| vec![base.seed]);
        for seed in seeds {
            let mut plan = Plan { seed, ..base.clone() };
            if spec.quick {
                plan.quick_look();
            }
            plan.check_feasible()?;
            let index = runs.len();
            let mut dir = format!("{index:03}");
            for s in &setting {
                let short = s.key.rsplit('.').next().unwrap_or(&s.key);
                dir.push_str(&format!(
                    "-{}",
                    crate::fsutil::file_name_safe(&format!("{short}={}", s.value))
                ));
            }
            dir.push_str(&format!("-s{seed}"));
            let entry = RunEntry {
                index,
                seed,
                settings: setting.clone(),
                dir: PathBuf::from("runs").join(dir),
            };
            runs.push((entry, plan));
        }
    }
    Ok((name, runs))
}

/// Refuses a sweep whose `parallel` largest runs at once would not fit in the available memory.
pub fn check_memory(plans: &[&Plan], parallel: usize) -> Result<u64> {
    let (plan, largest) = plans
        .iter()
        .map(|p| (p, resources::estimate(p)))
        .max_by_key(|(_, e)| e.total())
        .expect("a sweep has runs");
    let needed = largest.total() * parallel.min(plans.len()) as u64;
    if let Some(available) = resources::available_memory()
        && needed > available
    {
        return Err(Error::TooBig {
            what: format!(
                "{} runs of `{}` at once (the largest: stage `{}`)",
                parallel.min(plans.len()),
                plan.name,
                plan.stages[largest.stage].name
            ),
            needed,
            available,
            detail: format!("{} each: {}", crate::error::gib(largest.total()), largest.detail()),
        });
    }
    Ok(needed)
}

/// Where a sweep's runs go: child processes on this machine, or one Slurm array job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Launcher {
    /// At most `jobs` at once (default: one per core).
    Local {
        jobs: Option<usize>,
    },
    Slurm,
}

impl Launcher {
    /// How many of `runs` runs share this machine's memory at once: the local launcher's
    /// jobs; one for Slurm, whose tasks each get their own memory (`--mem`).
    pub fn runs_at_once(self, runs: usize) -> usize {
        match self {
            Self::Local { jobs } => local::LocalOptions::for_machine(jobs, runs).jobs,
            Self::Slurm => 1,
        }
    }
}

/// What [`Sweep::create_or_continue`] found.
pub enum Opened {
    Created(Sweep),
    /// `path` already held this sweep: only its unfinished runs are left to do.
    Continued(Sweep),
}

impl Sweep {
    /// Makes the sweep directory `path` for `spec` and every run's directory with its plan;
    /// if `path` already holds the same sweep, opens it instead. `plans` come from [`expand`].
    pub fn create_or_continue(
        path: &Path,
        spec: &SweepSpec,
        name: &str,
        plans: &[(RunEntry, Plan)],
    ) -> Result<Opened> {
        if let Some(existing) = Self::open(path)? {
            if existing.spec == *spec {
                return Ok(Opened::Continued(existing));
            }
            return Err(Error::Usage(format!(
                "{} holds another sweep (of {}); continue it with `uga sweep resume {}` or pick another --out",
                path.display(),
                existing.spec.curriculum.display(),
                path.display()
            )));
        }
        if path.join("plan.json").exists() || path.join("group.json").exists() {
            return Err(Error::Usage(format!(
                "{} already holds a run; pick another --out",
                path.display()
            )));
        }
        for (entry, plan) in plans {
            RunDir::create_at(&path.join(&entry.dir), plan)?;
        }
        let logs = path.join("logs");
        std::fs::create_dir_all(&logs).map_err(|e| Error::io(&logs, e))?;
        let sweep = Self {
            name: name.to_string(),
            spec: spec.clone(),
            runs: plans.iter().map(|(e, _)| e.clone()).collect(),
            launches: Vec::new(),
            path: path.to_path_buf(),
        };
        sweep.save()?;
        Ok(Opened::Created(sweep))
    }

    /// Opens `path` if it is a sweep directory.
    pub fn open(path: &Path) -> Result<Option<Self>> {
        let file = path.join(FILE);
        if !file.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&file).map_err(|e| Error::unreadable(&file, e))?;
        let mut sweep: Sweep = serde_json::from_str(&text)
            .map_err(|e| Error::input(&file, format!("is not a sweep uga can read ({e})")))?;
        sweep.path = path.to_path_buf();
        Ok(Some(sweep))
    }

    /// [`Sweep::open`] for a directory the user named as a sweep.
    pub fn open_required(path: &Path) -> Result<Self> {
        if !path.is_dir() {
            return Err(Error::input(
                path,
                "does not exist; `uga sweep FILE --out DIR` makes a sweep",
            ));
        }
        Self::open(path)?.ok_or_else(|| {
            Error::input(
                path,
                "is not a sweep directory (it has no sweep.json); `uga sweep FILE` makes one",
            )
        })
    }

    pub fn save(&self) -> Result<()> {
        let json = serde_json::to_string_pretty(self).expect("a sweep serializes");
        crate::fsutil::write_atomic(&self.path.join(FILE), json.as_bytes())
    }

    pub fn run_dir(&self, index: usize) -> PathBuf {
        self.path.join(&self.runs[index].dir)
    }

    pub fn log_path(&self, index: usize) -> PathBuf {
        self.path.join("logs").join(format!("{index:03}.log"))
    }

    /// The runs that have not finished, in order.
    pub fn unfinished(&self) -> Vec<usize> {
        (0..self.runs.len()).filter(|&i| !run_dir::is_finished(&self.run_dir(i))).collect()
    }

    /// Records a submission in `sweep.json`.
    pub fn record_launch(
        &mut self,
        launcher: &str,
        job_id: Option<String>,
        runs: Vec<usize>,
    ) -> Result<()> {
        let at = crate::fsutil::unix_now();
        self.launches.push(Launch { launcher: launcher.into(), job_id, at, runs });
        self.save()
    }

    /// The runs grouped by grid setting (the seeds of one setting together), in sweep order.
    pub fn by_setting(&self) -> Vec<(String, Vec<usize>)> {
        let mut groups: Vec<(String, Vec<usize>)> = Vec::new();
        for r in &self.runs {
            let label = r.setting_label();
            match groups.iter_mut().find(|(l, _)| *l == label) {
                Some((_, v)) => v.push(r.index),
                None => groups.push((label, vec![r.index])),
            }
        }
        groups
    }
}

/// How [`run_one`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunOutcome {
    Trained,
    /// It had finished before.
    AlreadyDone,
}

/// Trains run `index` of the sweep in `dir`, or resumes it from its newest checkpoint, with
/// environments on at most `threads` threads; `status.json` says how it goes. An interrupt
/// (`stop`) checkpoints and returns [`Error::Interrupted`].
pub fn run_one(
    dir: &Path,
    index: usize,
    threads: Option<usize>,
    observer: &mut dyn Observer,
    stop: &AtomicBool,
) -> Result<RunOutcome> {
    let sweep = Sweep::open_required(dir)?;
    if index >= sweep.runs.len() {
        return Err(Error::Usage(format!(
            "{} has runs 0 to {}, not {index}",
            dir.display(),
            sweep.runs.len() - 1
        )));
    }
    if let Some(t) = threads {
        // The learner's pool; fails only if something built it already, which then stays.
        let _ = rayon::ThreadPoolBuilder::new().num_threads(t).build_global();
    }
    let run_path = sweep.run_dir(index);
    if run_dir::is_finished(&run_path) {
        return Ok(RunOutcome::AlreadyDone);
    }
    if let Some(pid) = status::running_here(&run_path) {
        // Two processes training one run directory would corrupt it.
        return Err(Error::Usage(format!(
            "run {index} of {} is already running (pid {pid} on this host); let it finish or \
             stop it (kill -TERM {pid}) before launching it again",
            dir.display()
        )));
    }
    let (run_dir, mut plan) = RunDir::open(&run_path)?;
    if let Some(t) = threads {
        plan.limit_threads(t);
    }
    let entry = &sweep.runs[index];
    let threads = threads.map_or("threads as the plan says".into(), |t| format!("{t} thread(s)"));
    let setting =
        entry.settings.iter().map(|s| format!(", {}={}", s.key, s.value)).collect::<String>();
    observer.notice(&format!(
        "sweep `{}` run {index}: seed {}{setting}, {threads}",
        sweep.name, entry.seed
    ));
    let mut recorder = status::Recorder::start(&run_path, &plan, observer)?;
    let result = train::resume_plan(&run_dir, &plan, &mut recorder, stop);
    recorder.finish(&result)?;
    result.map(|_| RunOutcome::Trained)
}
