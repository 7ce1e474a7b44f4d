//! The checks of a plan that touch the disk: every checkpoint and encoder file a stage loads
//! from exists, and what it loads fits the plan's network, found now rather than mid-run.

use std::path::Path;

use super::{Ctx, OnHeadMismatch, PartInit, Plan, Source};
use crate::Result;

/// Checks the files `plan` loads from (`ctx` locates errors in the curriculum text).
pub(super) fn check(plan: &Plan, ctx: &Ctx) -> Result<()> {
    let dir = ctx.path.parent().unwrap_or(Path::new("."));
    // The needle for an error's line: the path as the file wrote it.
    let written = |p: &Path| p.strip_prefix(dir).unwrap_or(p).to_string_lossy().into_owned();
    for s in &plan.stages {
        if let Source::Checkpoint(p) = &s.source
            && !p.exists()
        {
            return Err(ctx.err(
                &[&written(p)],
                format!(
                    "`{}`: checkpoint `{}` does not exist; train it first or fix the path",
                    s.name,
                    p.display()
                ),
            ));
        }
        if let Some(p) = &s.import_encoder
            && !p.exists()
        {
            return Err(ctx.err(
                &[&written(p)],
                format!("`{}`: encoder file `{}` does not exist", s.name, p.display()),
            ));
        }
    }
    for (index, s) in plan.stages.iter().enumerate() {
        let Source::Checkpoint(p) = &s.source else { continue };
        let want = crate::model::params::shapes(&crate::agent::init_network(
            &plan.stage_network(index),
            &burn::prelude::Device::flex(),
            None,
        ));
        let ck = crate::checkpoint::Checkpoint::read(p)
            .map_err(|e| ctx.err(&[&written(p)], format!("`{}`: {e}", s.name)))?;
        let have = ck.online();
        let mut parts = Vec::new();
        if s.encoder != PartInit::Fresh && s.import_encoder.is_none() {
            parts.push("encoder.");
        }
        if s.head != PartInit::Fresh && s.on_head_mismatch == OnHeadMismatch::Error {
            parts.push("head.");
        }
        for (name, shape) in want.iter().filter(|(n, _)| parts.iter().any(|p| n.starts_with(p))) {
            match have.get(name) {
                Some(t) if &t.shape == shape => {}
                Some(t) => {
                    return Err(ctx.err(
                        &["from"],
                        format!("`{}`: {} has `{name}` of shape {:?}, this curriculum's network needs {:?}", s.name, p.display(), t.shape, shape),
                    ));
                }
                None => {
                    return Err(ctx
                        .err(&["from"], format!("`{}`: {} has no `{name}`", s.name, p.display())));
                }
            }
        }
    }
    Ok(())
}
