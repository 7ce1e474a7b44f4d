//! MinAtar's games (Young & Tian 2019) as uga names them: five Atari analogues on a 10x10 grid,
//! each observation a stack of object planes (4 to 10 of them). The table here is what uga knows
//! without starting Python (names, planes, minimal action sets); `tests/minatar.rs` checks it
//! against the installed package. [`crate::env::python::minatar`] plays them.

use super::actions::ActionSet;
use super::spec::{GameKind, GameSpec};

/// The MinAtar release uga is built and tested against (the lock's `minatar` group).
pub const MINATAR_VERSION: &str = "1.0.15";

/// MinAtar's six actions in its own order (`n l u r d f`), as ALE canonical ids: NOOP, LEFT, UP,
/// RIGHT, DOWN, FIRE. One 18-action head with per-game masks then acts in MinAtar as in ALE.
pub const ACTIONS: [u8; 6] = [0, 4, 2, 3, 5, 1];

/// Planes every MinAtar observation is padded to (Seaquest's, the most any game has), so that
/// one encoder takes every game.
pub const PLANES: usize = 10;
/// Side of MinAtar's grid.
pub const SIDE: usize = 10;

/// One MinAtar game: its module name in the package, object planes, minimal actions (indices
/// into [`ACTIONS`]) and random play's mean score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MinAtarGame {
    pub module: &'static str,
    pub planes: usize,
    pub minimal: &'static [usize],
    /// Random play as uga's random agent plays it (uniform over the minimal actions, sticky
    /// 0.1): `bench/minatar/random_scores.py`, 300 episodes, seed 0. MinAtar publishes none.
    pub random: f64,
}

/// MinAtar 1.0.15's games, as its `environments/*.py` define them.
pub const GAMES: [MinAtarGame; 5] = [
    MinAtarGame { module: "asterix", planes: 4, minimal: &[0, 1, 2, 3, 4], random: 0.53 },
    MinAtarGame { module: "breakout", planes: 4, minimal: &[0, 1, 3], random: 0.40 },
    MinAtarGame { module: "freeway", planes: 7, minimal: &[0, 2, 4], random: 0.38 },
    MinAtarGame { module: "seaquest", planes: 10, minimal: &[0, 1, 2, 3, 4, 5], random: 0.10 },
    MinAtarGame { module: "space_invaders", planes: 6, minimal: &[0, 1, 3, 5], random: 4.13 },
];

impl MinAtarGame {
    /// uga's id: `minatar_breakout`.
    pub fn id(self) -> String {
        format!("minatar_{}", self.module)
    }

    /// What users see: `MinAtar/Breakout`, as gymnasium names it.
    pub fn display_name(self) -> String {
        format!("MinAtar/{}", super::spec::display_name(self.module))
    }

    pub fn spec(self) -> GameSpec {
        GameSpec {
            id: self.id(),
            name: self.display_name(),
            kind: GameKind::MinAtar,
            actions: ActionSet::new(self.minimal.iter().map(|&i| ACTIONS[i]).collect()),
            modes: vec![0],
            difficulties: vec![0],
        }
    }

    /// The game of a uga id (`minatar_breakout`).
    pub fn of_id(id: &str) -> Option<MinAtarGame> {
        GAMES.iter().copied().find(|g| g.id() == id)
    }
}

/// All six actions in MinAtar's order, for `full_action_space` (the reference DQN's set).
pub fn full_actions() -> ActionSet {
    ActionSet::new(ACTIONS.to_vec())
}
