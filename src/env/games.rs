//! Game names as users type them, resolved to a [`GameSpec`]: toy and MinAtar games by table,
//! Atari games by asking ale-py which ROMs it ships.

use super::minatar;
use super::spec::{GameSpec, display_name};
use super::toy::ToyGame;
use crate::{Error, Result};

/// `ALE/SpaceInvaders-v5`, `SpaceInvadersNoFrameskip-v4`, `space_invaders`, `spaceinvaders`
/// all become `spaceinvaders`: the key names are compared by. MinAtar's keep their family:
/// `MinAtar/Breakout-v1`, `minatar:breakout` and `minatar_breakout` are `minatarbreakout`.
pub fn name_key(name: &str) -> String {
    let mut s = name.trim();
    if let Some(rest) = s.strip_prefix("ALE/").or_else(|| s.strip_prefix("ale/")) {
        s = rest;
    }
    // Gym version suffix: `-v0`, `-v4`, `-v5`.
    if let Some(pos) = s.rfind("-v")
        && s[pos + 2..].chars().all(|c| c.is_ascii_digit())
        && pos + 2 < s.len()
    {
        s = &s[..pos];
    }
    let mut key: String =
        s.chars().filter(|c| c.is_ascii_alphanumeric()).collect::<String>().to_ascii_lowercase();
    for suffix in ["noframeskip", "deterministic"] {
        if let Some(k) = key.strip_suffix(suffix) {
            key = k.to_string();
        }
    }
    key
}

/// Resolves what a user typed to a game, toy, MinAtar or Atari. Atari names need ale-py
/// (installed on first use); a MinAtar name that is not one of its games never asks ale-py.
pub fn resolve(name: &str) -> Result<GameSpec> {
    let key = name_key(name);
    if let Some(game) = ToyGame::ALL.iter().find(|g| name_key(g.id()) == key) {
        return Ok(game.spec());
    }
    if let Some(game) = minatar::GAMES.iter().find(|g| name_key(&g.id()) == key) {
        return Ok(game.spec());
    }
    if key.starts_with("minatar") {
        let ids: Vec<String> = minatar::GAMES.iter().map(|g| g.id()).collect();
        return Err(unknown_game(name, &ids));
    }
    let roms = super::python::rom_ids()?;
    match roms.iter().find(|id| name_key(id) == key) {
        Some(id) => super::python::game_spec(id),
        None => {
            let mut candidates: Vec<String> = roms.clone();
            candidates.extend(ToyGame::ALL.iter().map(|g| g.id().to_string()));
            Err(unknown_game(name, &candidates))
        }
    }
}

/// Every game uga can play: the toy games, MinAtar's, then the ROMs ale-py ships.
pub fn all() -> Result<Vec<GameSpec>> {
    let mut games: Vec<GameSpec> = ToyGame::ALL.iter().map(|g| g.spec()).collect();
    games.extend(minatar::GAMES.iter().map(|g| g.spec()));
    games.extend(super::python::catalog()?);
    Ok(games)
}

/// A game's observation as `uga games` lists it: `84x84, 4 frames`, `10x10, 4 planes`.
pub fn observation(spec: &GameSpec) -> String {
    match minatar::MinAtarGame::of_id(&spec.id) {
        Some(m) => format!("{}x{}, {} planes", minatar::SIDE, minatar::SIDE, m.planes),
        None => format!("{}x{}, {} frames", super::FRAME_SIDE, super::FRAME_SIDE, super::STACK),
    }
}

/// The error for an unknown name, with the closest known names.
pub fn unknown_game(name: &str, known_ids: &[String]) -> Error {
    let key = name_key(name);
    let mut scored: Vec<(usize, &String)> =
        known_ids.iter().map(|id| (edit_distance(&key, &name_key(id)), id)).collect();
    scored.sort();
    let close: Vec<String> = scored
        .iter()
        .take(3)
        .filter(|(d, _)| *d <= key.len().max(3) / 2 + 1)
        .map(|(_, id)| match minatar::MinAtarGame::of_id(id) {
            Some(g) => g.display_name(),
            None => display_name(id),
        })
        .collect();
    let suggestions = if close.is_empty() {
        String::new()
    } else {
        format!("; did you mean {}?", close.join(", "))
    };
    Error::UnknownGame { name: name.to_string(), suggestions }
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, &cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + usize::from(ca != cb)).min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::GameKind;

    #[test]
    fn names_users_type_share_one_key() {
        for n in [
            "SpaceInvaders",
            "ALE/SpaceInvaders-v5",
            "space_invaders",
            "SPACE-INVADERS",
            "SpaceInvadersNoFrameskip-v4",
        ] {
            assert_eq!(name_key(n), "spaceinvaders", "{n}");
        }
        assert_eq!(display_name("demon_attack"), "DemonAttack");
        for n in ["MinAtar/SpaceInvaders", "minatar:space_invaders", "MinAtar/SpaceInvaders-v1"] {
            assert_eq!(name_key(n), "minatarspaceinvaders", "{n}");
            let spec = resolve(n).unwrap();
            assert_eq!(
                (spec.name.as_str(), spec.kind),
                ("MinAtar/SpaceInvaders", GameKind::MinAtar)
            );
            assert_eq!(spec.actions.names(), ["NOOP", "LEFT", "RIGHT", "FIRE"]);
        }
        let msg = resolve("MinAtar/Breakot").unwrap_err().to_string();
        assert!(msg.contains("did you mean MinAtar/Breakout"), "{msg}");
    }

    #[test]
    fn unknown_names_suggest_close_ones() {
        let known =
            vec!["space_invaders".to_string(), "demon_attack".to_string(), "pong".to_string()];
        let msg = unknown_game("SpaceInvader", &known).to_string();
        assert!(msg.contains("did you mean SpaceInvaders"), "{msg}");
        let msg = unknown_game("zzzzzzzzzzzz", &known).to_string();
        assert!(!msg.contains("did you mean"), "{msg}");
    }
}
