//! The PyTorch reference scripts (bench/torch/), run with torch installed into `.uga/torch` on
//! first use, and their output read back.

use super::BenchConfig;
use crate::Result;

/// The PyTorch reference scripts, shipped in bench/torch/.
fn torch_script(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench").join("torch").join(name)
}

/// Runs a reference script with torch (installed into `.uga/torch` if missing) and ale-py.
fn run_torch(script: &str, args: &[String]) -> Result<String> {
    use crate::env::python;
    python::ensure_gymnasium()?;
    let torch_dir = crate::uga_home().join("torch");
    let path = std::env::join_paths([torch_dir.clone(), python::python_dir()])
        .map_err(|e| crate::Error::Invalid(e.to_string()))?;
    let python = python::python_executable();
    let has_torch = std::process::Command::new(python)
        .args(["-c", "import torch"])
        .env("PYTHONPATH", &path)
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_torch {
        python::announce_install(&format!(
            "installing PyTorch (CPU, about 5 GB with its libraries; several minutes) into {} for the side-by-side benchmark (first use only)",
            torch_dir.display()
        ));
        python::install_group("torch", &torch_dir, python::Location::Target)?;
    }
    let out = std::process::Command::new(python)
        .arg(torch_script(script))
        .args(args)
        .env("PYTHONPATH", &path)
        .output()
        .map_err(|e| crate::Error::io(torch_script(script), e))?;
    if !out.status.success() {
        return Err(crate::Error::Invalid(format!(
            "{script} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn field(line: &str, key: &str) -> Option<f64> {
    line.split_whitespace().find_map(|w| w.strip_prefix(key)?.strip_prefix('=')?.parse().ok())
}

/// PyTorch's update (median, min) and act16 median in ms, by batch size; `bf16`: its forward
/// passes under bfloat16 autocast.
pub(super) fn update(
    cfg: &BenchConfig,
    bf16: bool,
) -> Result<std::collections::BTreeMap<usize, (f64, f64, f64)>> {
    let mut args = vec![
        "--threads".to_string(),
        cfg.threads.to_string(),
        "--iters".into(),
        cfg.iters.max(10).to_string(),
        "--batch".into(),
    ];
    args.extend(cfg.batches.iter().map(|b| b.to_string()));
    if bf16 {
        args.push("--bf16".into());
    }
    let out = run_torch("torch_dqn_update.py", &args)?;
    let m = parse_torch_update(&out, if bf16 { "torch_bf16 update_ms" } else { "torch update_ms" });
    if m.len() != cfg.batches.len() {
        return Err(crate::Error::Invalid(format!(
            "torch_dqn_update.py printed no figure for some batch sizes:\n{out}"
        )));
    }
    Ok(m)
}

/// `torch update_ms batch=32 median=40.6 min=39.8 | act16_ms median=4.6` lines (`prefix`
/// names the figure), by batch.
fn parse_torch_update(
    out: &str,
    prefix: &str,
) -> std::collections::BTreeMap<usize, (f64, f64, f64)> {
    let mut m = std::collections::BTreeMap::new();
    for line in out.lines().filter(|l| l.starts_with(prefix)) {
        let (upd, act) = line.split_once('|').unwrap_or((line, ""));
        if let (Some(b), Some(med), Some(min), Some(a)) =
            (field(upd, "batch"), field(upd, "median"), field(upd, "min"), field(act, "median"))
        {
            m.insert(b as usize, (med, min, a));
        }
    }
    m
}

pub(super) fn train_sps(game_id: &str, steps: u64, threads: usize) -> Result<f64> {
    let args = [
        "--game",
        game_id,
        "--envs",
        "8",
        "--steps",
        &steps.to_string(),
        "--preset",
        "paper",
        "--threads",
        &threads.to_string(),
    ]
    .map(String::from);
    let out = run_torch("torch_dqn_train.py", &args)?;
    out.lines()
        .rev()
        .find(|l| l.starts_with("torch_dqn_train"))
        .and_then(|l| field(l, "sps"))
        .ok_or_else(|| {
            crate::Error::Invalid(format!("torch_dqn_train.py printed no result:\n{out}"))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pytorch_scripts_output_is_read_by_field() {
        let out = "warming up\ntorch update_ms batch=32 median=40.6 min=39.8 | act16_ms median=4.6\ntorch update_ms batch=128 median=90.1 min=85.0 | act16_ms median=4.9\n";
        let m = parse_torch_update(out, "torch update_ms");
        assert_eq!(m.len(), 2);
        assert_eq!(m[&32], (40.6, 39.8, 4.6));
        assert_eq!(m[&128], (90.1, 85.0, 4.9));
        let bf16 = "torch_bf16 update_ms batch=32 median=18.1 min=17.0 | act16_ms median=2.0\n";
        assert_eq!(parse_torch_update(bf16, "torch_bf16 update_ms")[&32], (18.1, 17.0, 2.0));
        assert!(parse_torch_update(bf16, "torch update_ms").is_empty());
        let train = "steps=4000 sps=80.0\ntorch_dqn_train game=space_invaders preset=paper envs=8 steps=4000 sps=88.6 updates=375";
        let last = train.lines().rev().find(|l| l.starts_with("torch_dqn_train")).unwrap();
        assert_eq!(field(last, "sps"), Some(88.6));
        assert_eq!(field(last, "missing"), None);
    }
}
