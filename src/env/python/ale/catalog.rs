//! Games as ale-py's ROMs describe them: ids, minimal action sets, modes and difficulties.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use pyo3::prelude::*;

use super::{ALE_PY_VERSION, ensure_ready, py_err};
use crate::env::actions::{ActionSet, canonical_id};
use crate::env::spec::{GameKind, GameSpec, display_name};
use crate::{Error, Result};

static SPECS: OnceLock<Mutex<HashMap<String, GameSpec>>> = OnceLock::new();
static ROM_IDS: OnceLock<Vec<String>> = OnceLock::new();

/// Every ROM id ale-py ships, snake_case.
pub fn rom_ids() -> Result<Vec<String>> {
    if let Some(ids) = ROM_IDS.get() {
        return Ok(ids.clone());
    }
    ensure_ready()?;
    let ids: Vec<String> =
        Python::attach(|py| py.import("ale_py.roms")?.call_method0("get_all_rom_ids")?.extract())
            .map_err(py_err("listing ROMs"))?;
    Ok(ROM_IDS.get_or_init(|| ids).clone())
}

/// Loads a ROM once to read its minimal action set, modes and difficulties.
pub fn game_spec(id: &str) -> Result<GameSpec> {
    let cache = SPECS.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(s) = cache.lock().unwrap().get(id) {
        return Ok(s.clone());
    }
    ensure_ready()?;
    let spec = Python::attach(|py| -> PyResult<Option<GameSpec>> {
        let ale_py = py.import("ale_py")?;
        let path = py.import("ale_py.roms")?.call_method1("get_rom_path", (id,))?;
        let ale = ale_py.getattr("ALEInterface")?.call0()?;
        // Loading an unsupported ROM makes ALE exit the process; ask first.
        if !ale.call_method1("isSupportedROM", (&path,))?.is_truthy()? {
            return Ok(None);
        }
        ale.call_method1("loadROM", (&path,))?;
        let mut actions = Vec::new();
        for a in ale.call_method0("getMinimalActionSet")?.try_iter()? {
            let name: String = a?.getattr("name")?.extract()?;
            actions.push(canonical_id(&name).unwrap_or(0));
        }
        Ok(Some(GameSpec {
            id: id.to_string(),
            name: display_name(id),
            kind: GameKind::Atari,
            actions: ActionSet::new(actions),
            modes: ale.call_method0("getAvailableModes")?.extract()?,
            difficulties: ale.call_method0("getAvailableDifficulties")?.extract()?,
        }))
    })
    .map_err(py_err(format!("loading the ROM of {}", display_name(id))))?
    .ok_or_else(|| {
        Error::Invalid(format!(
            "{} ships with ale-py but ALE cannot run it (unsupported ROM)",
            display_name(id)
        ))
    })?;
    cache.lock().unwrap().insert(id.to_string(), spec.clone());
    Ok(spec)
}

/// Every playable Atari game, cached on disk after the first listing (loading 100 ROMs takes a
/// while).
pub fn catalog() -> Result<Vec<GameSpec>> {
    let cache = crate::uga_home().join(format!("catalog-ale-{ALE_PY_VERSION}.json"));
    if let Ok(text) = std::fs::read_to_string(&cache)
        && let Ok(specs) = serde_json::from_str::<Vec<GameSpec>>(&text)
    {
        return Ok(specs);
    }
    let mut specs = Vec::new();
    for id in rom_ids()? {
        if let Ok(s) = game_spec(&id) {
            specs.push(s);
        }
    }
    if let Ok(text) = serde_json::to_string(&specs) {
        let _ = crate::fsutil::write_atomic(&cache, text.as_bytes());
    }
    Ok(specs)
}
