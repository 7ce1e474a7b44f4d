//! The games' shared vocabulary: what kind a game is and what uga knows of it before it
//! starts one ([`GameSpec`]). Every family (toy, MinAtar, ALE) builds its specs from it, and
//! name resolution ([`super::games`]) finds them.

use serde::{Deserialize, Serialize};

use super::ObsShape;
use super::actions::ActionSet;
use crate::{Error, Result};

/// The toy games.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ToyGame {
    /// Catch the falling object with the paddle: +1 a catch, -1 a miss, 10 objects.
    Catch,
    /// Dodge the falling rocks: +1 a rock dodged, -1 and a life lost a rock hit; 20 rocks, 3 lives.
    Dodge,
    /// Shoot the target moving across the top: +1 a hit; 15 shots.
    Shoot,
}

/// Where a game runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum GameKind {
    /// ale-py's emulator.
    Atari,
    /// A pure-Rust toy game.
    Toy(ToyGame),
    /// One of MinAtar's games (the `minatar` package, through Python).
    MinAtar,
}

/// Everything uga knows about a game before it starts one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GameSpec {
    /// Canonical snake_case id: `space_invaders`, `toy_catch`.
    pub id: String,
    /// CamelCase display name: `SpaceInvaders`, `ToyCatch`.
    pub name: String,
    pub kind: GameKind,
    /// Minimal action set, mapped into ALE's 18 canonical actions.
    pub actions: ActionSet,
    pub modes: Vec<u32>,
    pub difficulties: Vec<u32>,
}

impl GameSpec {
    /// Refuses a mode or difficulty the game lacks, listing what it has.
    pub fn check_flavour(&self, mode: Option<u32>, difficulty: Option<u32>) -> Result<()> {
        if let Some(m) = mode
            && !self.modes.contains(&m)
        {
            return Err(Error::UnknownMode {
                game: self.name.clone(),
                mode: m,
                available: self.modes.clone(),
            });
        }
        if let Some(d) = difficulty
            && !self.difficulties.contains(&d)
        {
            return Err(Error::UnknownDifficulty {
                game: self.name.clone(),
                difficulty: d,
                available: self.difficulties.clone(),
            });
        }
        Ok(())
    }
    /// Whether a mode and difficulty are the game's defaults (ALE's first of each), which
    /// ale-py's vector env runs.
    pub fn is_default_flavour(&self, mode: Option<u32>, difficulty: Option<u32>) -> bool {
        mode.is_none_or(|m| Some(&m) == self.modes.first())
            && difficulty.is_none_or(|d| Some(&d) == self.difficulties.first())
    }

    pub fn is_toy(&self) -> bool {
        matches!(self.kind, GameKind::Toy(_))
    }

    /// What its observations are: 4 stacked 84x84 frames, or MinAtar's 10x10 planes.
    pub fn obs_shape(&self) -> ObsShape {
        match self.kind {
            GameKind::MinAtar => ObsShape::MINATAR,
            GameKind::Atari | GameKind::Toy(_) => ObsShape::ATARI,
        }
    }
}

/// `space_invaders` -> `SpaceInvaders`.
pub fn display_name(id: &str) -> String {
    id.split('_')
        .map(|w| {
            let mut c = w.chars();
            match c.next() {
                Some(f) => f.to_ascii_uppercase().to_string() + c.as_str(),
                None => String::new(),
            }
        })
        .collect()
}
