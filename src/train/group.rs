//! A seed group trained: one run per seed, one after another. A resume continues the group
//! where it stopped: finished runs are kept, an interrupted one resumes, the rest start.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use super::Observer;
use crate::Result;
use crate::curriculum::Plan;
use crate::run_dir::{self, Group, RunDir};

/// Trains every seed's run of `group` that is not finished: resumes one that started, starts
/// the rest with `plan` under their seed. `observer.notice` says which run is next.
pub fn train_group(
    group: &Group,
    plan: &Plan,
    observer: &mut dyn Observer,
    stop: &AtomicBool,
) -> Result<Vec<PathBuf>> {
    let mut done = Vec::new();
    for &seed in &group.seeds {
        let dir = group.run_dir(seed);
        if run_dir::is_finished(&dir) {
            done.push(dir);
            continue;
        }
        if dir.join("plan.json").exists() {
            observer.notice(&format!("seed {seed}: resuming {}", dir.display()));
            super::resume(&RunDir { path: dir.clone() }, observer, stop)?;
        } else {
            observer.notice(&format!("seed {seed}: training into {}", dir.display()));
            let plan = Plan { seed, ..plan.clone() };
            let rd = RunDir::create_at(&dir, &plan)?;
            super::train(&plan, &rd, observer, stop)?;
        }
        group.point_latest_at(seed)?;
        done.push(dir);
    }
    Ok(done)
}
