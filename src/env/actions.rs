//! ALE's 18 canonical actions and each game's minimal set mapped into them.
//!
//! One Q-head over the 18 canonical actions, masked per game, can act in every game; that is what
//! lets one agent train on SpaceInvaders, JourneyEscape and Phoenix and then play DemonAttack.

use serde::{Deserialize, Serialize};

/// Number of canonical ALE actions.
pub const NUM_CANONICAL: usize = 18;

/// ALE's canonical action names, in ALE's own numbering (`ale_py.Action`).
pub const CANONICAL_NAMES: [&str; NUM_CANONICAL] = [
    "NOOP",
    "FIRE",
    "UP",
    "RIGHT",
    "LEFT",
    "DOWN",
    "UPRIGHT",
    "UPLEFT",
    "DOWNRIGHT",
    "DOWNLEFT",
    "UPFIRE",
    "RIGHTFIRE",
    "LEFTFIRE",
    "DOWNFIRE",
    "UPRIGHTFIRE",
    "UPLEFTFIRE",
    "DOWNRIGHTFIRE",
    "DOWNLEFTFIRE",
];

/// The 6-action shooter layout shared by SpaceInvaders, DemonAttack and the toy games.
pub const SHOOTER_LAYOUT: [u8; 6] = [0, 1, 3, 4, 11, 12];

/// A game's minimal action set, as canonical ids in the game's own order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActionSet {
    canonical: Vec<u8>,
}

impl ActionSet {
    pub fn new(canonical: Vec<u8>) -> Self {
        debug_assert!(canonical.iter().all(|&a| (a as usize) < NUM_CANONICAL));
        Self { canonical }
    }
    /// All 18 canonical actions (ALE's `full_action_space`).
    pub fn full() -> Self {
        Self::new((0..NUM_CANONICAL as u8).collect())
    }
    pub fn len(&self) -> usize {
        self.canonical.len()
    }
    pub fn is_empty(&self) -> bool {
        self.canonical.is_empty()
    }
    /// Canonical id of the game's `index`-th action.
    pub fn canonical(&self, index: usize) -> u8 {
        self.canonical[index]
    }
    pub fn canonical_ids(&self) -> &[u8] {
        &self.canonical
    }
    /// Index in the game's minimal set of a canonical action, if the game has it.
    pub fn index_of(&self, canonical: u8) -> Option<usize> {
        self.canonical.iter().position(|&c| c == canonical)
    }
    pub fn names(&self) -> Vec<&'static str> {
        self.canonical.iter().map(|&c| CANONICAL_NAMES[c as usize]).collect()
    }
    /// Legal-action mask over the 18 canonical actions.
    pub fn canonical_mask(&self) -> [bool; NUM_CANONICAL] {
        let mut m = [false; NUM_CANONICAL];
        for &c in &self.canonical {
            m[c as usize] = true;
        }
        m
    }
}

/// Canonical id of an ALE action name (`"RIGHTFIRE"` -> 11).
pub fn canonical_id(name: &str) -> Option<u8> {
    let name = name.trim_start_matches("Action.");
    CANONICAL_NAMES.iter().position(|n| n.eq_ignore_ascii_case(name)).map(|i| i as u8)
}
