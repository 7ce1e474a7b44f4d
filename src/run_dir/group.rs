//! A seed group's directory: one run directory per seed of the same plan (`GROUP/s0`,
//! `GROUP/s1`, ...), `group.json` naming them and `group_plan.json` the plan they share.
//! `train::train_group` trains them.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::curriculum::Plan;
use crate::{Error, Result};

/// `group.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Group {
    pub name: String,
    pub seeds: Vec<u64>,
    #[serde(skip)]
    pub path: PathBuf,
}

/// Seeds as users write them: `0-4`, `0,3,7`, or both (`0-2,9`).
pub fn parse_seeds(spec: &str) -> Result<Vec<u64>> {
    let bad = || {
        Error::Usage(format!(
            "--seeds `{spec}`: write a range and/or a list of seeds, e.g. 0-4 or 0,3,7"
        ))
    };
    let mut seeds = Vec::new();
    for part in spec.split(',').map(str::trim) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (u64, u64) =
                    (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?);
                if a > b {
                    return Err(bad());
                }
                seeds.extend(a..=b);
            }
            None => seeds.push(part.parse().map_err(|_| bad())?),
        }
    }
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != seeds.len() {
        return Err(Error::Usage(format!("--seeds `{spec}` names a seed twice")));
    }
    Ok(seeds)
}

impl Group {
    /// Makes the group directory `path` (which must not hold a group or run yet).
    pub fn create(path: &Path, plan: &Plan, seeds: &[u64]) -> Result<Self> {
        if path.join("group.json").exists() || path.join("plan.json").exists() {
            return Err(Error::Usage(format!(
                "{} already holds a run; resume it with `uga resume {}` or pick another --out",
                path.display(),
                path.display()
            )));
        }
        std::fs::create_dir_all(path).map_err(|e| Error::io(path, e))?;
        let group =
            Self { name: plan.name.clone(), seeds: seeds.to_vec(), path: path.to_path_buf() };
        let plan_json = serde_json::to_string_pretty(plan).expect("a plan serializes");
        crate::fsutil::write_atomic(&path.join("group_plan.json"), plan_json.as_bytes())?;
        let json = serde_json::to_string_pretty(&group).expect("a group serializes");
        crate::fsutil::write_atomic(&path.join("group.json"), json.as_bytes())?;
        Ok(group)
    }

    /// Opens `path` if it is a group directory.
    pub fn open(path: &Path) -> Result<Option<Self>> {
        let file = path.join("group.json");
        if !file.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&file).map_err(|e| Error::unreadable(&file, e))?;
        let mut group: Group = serde_json::from_str(&text)
            .map_err(|e| Error::input(&file, format!("is not a seed group uga can read ({e})")))?;
        group.path = path.to_path_buf();
        Ok(Some(group))
    }

    /// The plan every seed's run trains (its seed aside).
    pub fn plan(&self) -> Result<Plan> {
        let file = self.path.join("group_plan.json");
        let text = std::fs::read_to_string(&file).map_err(|e| Error::unreadable(&file, e))?;
        serde_json::from_str(&text)
            .map_err(|e| Error::input(&file, format!("is not a plan uga can read ({e})")))
    }

    /// The run directory of one seed.
    pub fn run_dir(&self, seed: u64) -> PathBuf {
        self.path.join(format!("s{seed}"))
    }

    /// `ROOT/LATEST` (beside the group) names the newest run of the group, so that
    /// `uga zero-shot` finds it; the group directory's own `LATEST` names the run too.
    pub(crate) fn point_latest_at(&self, seed: u64) -> Result<()> {
        let (Some(root), Some(name)) = (self.path.parent(), self.path.file_name()) else {
            return Ok(());
        };
        let latest = format!("{}/s{seed}", name.to_string_lossy());
        crate::fsutil::write_atomic(&root.join("LATEST"), latest.as_bytes())
    }

    /// The run directories that exist, in seed order.
    pub fn runs(&self) -> Vec<PathBuf> {
        self.seeds
            .iter()
            .map(|&s| self.run_dir(s))
            .filter(|p| p.join("plan.json").exists())
            .collect()
    }
}
