//! Run directories and the files in them, the layer that training, evaluation, reporting and
//! sweeps all build on. A run's directory holds `plan.json` (the resolved curriculum),
//! `curriculum.toml` (the file as written), `episodes.jsonl` ([`episodes`]), a checkpoint per
//! stage (`stage-N.safetensors`), `in-progress.safetensors`, `latest` (the newest checkpoint's
//! file name), `rehearsal/` (memories kept for later stages), and after training
//! `zero_shot.json`, `report.md` and `finished.json`. `checkpoints/LATEST` names the newest run.
//! A seed group's directory ([`group`]) holds one run directory per seed.

pub mod episodes;
pub mod group;

use std::path::{Path, PathBuf};

use crate::curriculum::Plan;
use crate::{Error, Result};

pub use episodes::{EpisodeLog, EpisodeRecord, read_log};
pub use group::{Group, parse_seeds};

/// Written into a run directory when its run has finished: the trainer's summary.
const FINISHED: &str = "finished.json";

/// Whether the run in `dir` trained every stage and evaluated as its plan says.
pub fn is_finished(dir: &Path) -> bool {
    dir.join(FINISHED).exists()
}

/// A run's directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub path: PathBuf,
}

fn civil_date(secs: u64) -> String {
    // Days since 1970-01-01 to y-m-d (Howard Hinnant's algorithm).
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    let t = secs % 86_400;
    format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}", t / 3600, t / 60 % 60, t % 60)
}

impl RunDir {
    /// `<name>-<date>`, the stem of a new run's (or seed group's) directory name.
    pub fn dated_name(name: &str) -> String {
        format!("{name}-{}", civil_date(crate::fsutil::unix_now()))
    }

    /// Makes `root/<name>-<date>-s<seed>` and writes the resolved plan into it.
    pub fn create(root: &Path, plan: &Plan) -> Result<Self> {
        let stem = format!("{}-s{}", Self::dated_name(&plan.name), plan.seed);
        let mut path = root.join(&stem);
        let mut k = 1;
        while path.exists() {
            k += 1;
            path = root.join(format!("{stem}-{k}"));
        }
        Self::create_at(&path, plan)
    }

    /// Uses `path` (which must not hold a run yet) as the run directory.
    pub fn create_at(path: &Path, plan: &Plan) -> Result<Self> {
        if path.join("plan.json").exists() {
            return Err(Error::Usage(format!(
                "{} already holds a run; resume it with `uga resume {}` or pick another --out",
                path.display(),
                path.display()
            )));
        }
        std::fs::create_dir_all(path).map_err(|e| Error::io(path, e))?;
        let json = serde_json::to_string_pretty(plan).expect("plan serializes");
        crate::fsutil::write_atomic(&path.join("plan.json"), json.as_bytes())?;
        if let Some(src) = &plan.source_file
            && let Ok(text) = std::fs::read(src)
        {
            crate::fsutil::write_atomic(&path.join("curriculum.toml"), &text)?;
        }
        Ok(Self { path: path.to_path_buf() })
    }

    /// Opens an existing run directory and its plan.
    pub fn open(path: &Path) -> Result<(Self, Plan)> {
        if !path.is_dir() {
            let why =
                if path.exists() { "is a file, not a run directory" } else { "does not exist" };
            return Err(Error::input(
                path,
                format!("{why}; a run directory is what `uga train` makes under checkpoints/"),
            ));
        }
        let plan_path = path.join("plan.json");
        if !plan_path.exists() {
            return Err(Error::input(
                path,
                "is not a uga run directory (it has no plan.json); `uga train` makes one",
            ));
        }
        let text =
            std::fs::read_to_string(&plan_path).map_err(|e| Error::unreadable(&plan_path, e))?;
        let plan: Plan = serde_json::from_str(&text).map_err(|e| Error::input(&plan_path, format!("is not a plan uga can read ({e}); it may be from another uga version or damaged")))?;
        Ok((Self { path: path.to_path_buf() }, plan))
    }

    pub fn stage_checkpoint(&self, stage: usize) -> PathBuf {
        self.path.join(format!("stage-{}.safetensors", stage + 1))
    }
    pub(crate) fn progress_checkpoint(&self) -> PathBuf {
        self.path.join("in-progress.safetensors")
    }
    pub(crate) fn finished_file(&self) -> PathBuf {
        self.path.join(FINISHED)
    }
    pub fn zero_shot_file(&self) -> PathBuf {
        self.path.join("zero_shot.json")
    }
    /// Where the memory of game `label` kept when stage `from_stage` ended lives.
    pub(crate) fn kept_memory(&self, from_stage: usize, label: &str) -> PathBuf {
        let safe = crate::fsutil::file_name_safe(label);
        self.path.join("rehearsal").join(format!("stage-{}-{safe}.replay", from_stage + 1))
    }
    pub fn episodes_log(&self) -> PathBuf {
        self.path.join("episodes.jsonl")
    }
    /// The newest checkpoint, if any.
    pub fn latest(&self) -> Option<PathBuf> {
        let name = std::fs::read_to_string(self.path.join("latest")).ok()?;
        let p = self.path.join(name.trim());
        p.exists().then_some(p)
    }
    pub(crate) fn set_latest(&self, checkpoint: &Path) -> Result<()> {
        let name =
            checkpoint.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        crate::fsutil::write_atomic(&self.path.join("latest"), name.as_bytes())?;
        if let Some(root) = self.path.parent() {
            let dir =
                self.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            crate::fsutil::write_atomic(&root.join("LATEST"), dir.as_bytes())?;
        }
        Ok(())
    }
}

/// The newest run under `root` (from `root/LATEST`).
pub fn latest_run(root: &Path) -> Option<PathBuf> {
    let name = std::fs::read_to_string(root.join("LATEST")).ok()?;
    let p = root.join(name.trim());
    p.is_dir().then_some(p)
}

/// The newest checkpoint of the newest run under `root`: the trained agent that commands
/// without `--checkpoint` play.
pub fn latest_checkpoint(root: &Path) -> Result<PathBuf> {
    let run = latest_run(root).ok_or_else(|| {
        Error::Usage(format!(
            "no trained agent under {}/; train one first: uga train curricula/shooters.toml",
            root.display()
        ))
    })?;
    RunDir { path: run.clone() }.latest().ok_or_else(|| {
        Error::Usage(format!("{} has no checkpoint yet; train or resume it first", run.display()))
    })
}
