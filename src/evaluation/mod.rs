//! Playing an agent for scores: raw game scores over whole episodes, and human-normalized
//! scores where a random/human reference exists. docs/evaluation.md gives the protocol.

pub mod continual;
pub mod record;
pub mod stats;

use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

use crate::agent::{Agent, GameHead};
use crate::env::{self, EnvConfig, GameSpec};
use crate::{Error, Result};

/// Random-agent and human scores (DQN Zoo's table, the one the DQN literature uses).
const BASELINES: &str = include_str!("../../data/atari-baselines.csv");

/// `(random, human)` scores of a game, where published.
pub fn baseline(game_id: &str) -> Option<(f64, f64)> {
    BASELINES.lines().skip(1).find_map(|l| {
        let mut f = l.split(',');
        let (g, r, h) = (f.next()?, f.next()?, f.next()?);
        (g == game_id).then(|| Some((r.parse().ok()?, h.parse().ok()?))).flatten()
    })
}

/// Random play's mean score on a game: DQN Zoo's for Atari, uga's own measurement for MinAtar
/// (which publishes none); None for the games without either (JourneyEscape, the toys).
pub fn random_play(game_id: &str) -> Option<f64> {
    baseline(game_id)
        .map(|(random, _)| random)
        .or_else(|| env::minatar::MinAtarGame::of_id(game_id).map(|g| g.random))
}

/// Human-normalized score: 0 is random play, 1 is human play.
pub fn human_normalized(game_id: &str, score: f64) -> Option<f64> {
    baseline(game_id).map(|(r, h)| (score - r) / (h - r))
}

/// Refuses a game whose observations the agent's encoder does not take (a MinAtar agent on an
/// Atari game, or the other way round).
pub fn check_observations(agent: &Agent, spec: &GameSpec) -> Result<()> {
    let (takes, gives) = (agent.net.input(), spec.obs_shape());
    if takes == gives {
        return Ok(());
    }
    let shape = |s: env::ObsShape| format!("{}x{}x{}", s.planes(), s.side, s.side);
    Err(Error::Usage(format!(
        "this agent's {} encoder takes {} observations but {} gives {}: play it on a game of its own kind (`uga games` lists each game's observation)",
        agent.net.encoder_kind().name(),
        shape(takes),
        spec.name,
        shape(gives)
    )))
}

/// Scores of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub game: String,
    pub game_id: String,
    pub episodes: usize,
    pub epsilon: f32,
    pub scores: Vec<f64>,
    /// The same episodes' returns with rewards clipped to [-1, 1].
    pub clipped_scores: Vec<f64>,
    /// Episode lengths in emulator frames.
    pub lengths: Vec<u64>,
    /// Whether each episode was cut by the frame cap (`env.max_episode_frames`) rather than
    /// ended by the game: its score is a lower bound of the whole episode's.
    #[serde(default)]
    pub truncated: Vec<bool>,
    pub mean: f64,
    pub std: f64,
    /// `None` where no random/human reference exists.
    pub human_normalized: Option<f64>,
    /// Each of the game's actions and how many agent steps of the counted episodes took it,
    /// the epsilon-random picks included (empty in files written before it was kept).
    #[serde(default)]
    pub actions: Vec<ActionCount>,
}

/// One action of a game's set (ALE's name for it) and how often an evaluation took it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActionCount {
    pub action: String,
    pub count: u64,
}

/// The actions an evaluation took, most taken first (ties in the game's order), each with its
/// share of all steps; an action never taken is left out.
pub fn action_shares(actions: &[ActionCount]) -> Vec<(&str, f64)> {
    let total: u64 = actions.iter().map(|a| a.count).sum();
    let mut shares: Vec<(&str, f64)> = actions
        .iter()
        .filter(|a| a.count > 0)
        .map(|a| (a.action.as_str(), a.count as f64 / total as f64))
        .collect();
    shares.sort_by(|a, b| b.1.total_cmp(&a.1));
    shares
}

impl EvalResult {
    /// Each evaluation episode as an episode end (lengths in agent steps of `frame_skip`
    /// frames), cut by the frame cap where it was.
    pub fn episode_ends(&self, frame_skip: u32) -> Vec<crate::env::EpisodeEnd> {
        let skip = frame_skip.max(1) as u64;
        (0..self.scores.len())
            .map(|k| crate::env::EpisodeEnd {
                env: 0,
                raw_return: self.scores[k],
                clipped_return: self.clipped_scores[k],
                steps: self.lengths[k] / skip,
                frames: self.lengths[k],
                truncated: self.truncated.get(k).copied().unwrap_or(false),
            })
            .collect()
    }
}

/// Mean and (population) standard deviation.
pub fn mean_std(x: &[f64]) -> (f64, f64) {
    if x.is_empty() {
        return (0.0, 0.0);
    }
    let m = x.iter().sum::<f64>() / x.len() as f64;
    (m, (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt())
}

/// Plays `episodes` whole episodes of `spec` epsilon-greedily and reports raw scores. Each of
/// the parallel envs plays its share of episodes, so short episodes are not over-counted.
pub fn evaluate(
    agent: &mut Agent,
    spec: &GameSpec,
    config: &EnvConfig,
    episodes: usize,
    epsilon: f32,
    seed: u64,
) -> Result<EvalResult> {
    evaluate_or_stop(agent, spec, config, episodes, epsilon, seed, &AtomicBool::new(false))
}

/// [`evaluate`], giving up with [`Error::Interrupted`] as soon as `stop` is set: an episode
/// can last 108,000 frames, too long to keep a signal waiting.
pub fn evaluate_or_stop(
    agent: &mut Agent,
    spec: &GameSpec,
    config: &EnvConfig,
    episodes: usize,
    epsilon: f32,
    seed: u64,
    stop: &AtomicBool,
) -> Result<EvalResult> {
    check_observations(agent, spec)?;
    let mut config = config.clone();
    config.num_envs = config.num_envs.clamp(1, episodes.max(1));
    let n = config.num_envs;
    let mut env = env::make(spec, &config)?;
    // The environment's own action set: all actions under `full_action_space`.
    let head = GameHead::new(env.spec(), agent.num_actions())?;
    let quota: Vec<usize> = (0..n).map(|i| episodes / n + usize::from(i < episodes % n)).collect();
    let mut done = vec![0usize; n];
    let mut scores = Vec::with_capacity(episodes);
    let mut lengths = Vec::with_capacity(episodes);
    let mut clipped = Vec::with_capacity(episodes);
    let mut truncated = Vec::with_capacity(episodes);
    let mut taken = vec![0u64; env.spec().actions.len()];
    let mut obs = env.reset(seed)?.to_vec();
    while scores.len() < episodes {
        if stop.load(Ordering::Relaxed) {
            return Err(Error::Interrupted);
        }
        let picks = agent.act(&obs, &head, epsilon);
        let actions: Vec<u32> = picks.iter().map(|&a| head.to_env[a].unwrap_or(0)).collect();
        // An env past its share of episodes plays on until the others finish: not counted.
        for (i, &a) in actions.iter().enumerate() {
            if done[i] < quota[i] {
                taken[a as usize] += 1;
            }
        }
        let step = env.step(&actions)?;
        for e in step.finished {
            if done[e.env] < quota[e.env] {
                done[e.env] += 1;
                scores.push(e.raw_return);
                clipped.push(e.clipped_return);
                lengths.push(e.frames);
                truncated.push(e.truncated);
            }
        }
        obs.copy_from_slice(step.obs);
    }
    let (mean, std) = mean_std(&scores);
    let names = env.spec().actions.names();
    let actions = names
        .iter()
        .zip(taken)
        .map(|(name, count)| ActionCount { action: (*name).into(), count })
        .collect();
    Ok(EvalResult {
        game: spec.name.clone(),
        game_id: spec.id.clone(),
        episodes,
        epsilon,
        scores,
        clipped_scores: clipped,
        lengths,
        truncated,
        mean,
        std,
        human_normalized: human_normalized(&spec.id, mean),
        actions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn human_normalized_scores_use_the_reference_table() {
        assert_eq!(baseline("space_invaders"), Some((148.0, 1668.7)));
        let hns = human_normalized("breakout", 30.5).unwrap();
        assert!((hns - 1.0).abs() < 1e-9);
        assert_eq!(human_normalized("journey_escape", 100.0), None);
    }

    #[test]
    fn action_shares_are_most_taken_first_without_the_untaken() {
        let count = |action: &str, count| ActionCount { action: action.into(), count };
        let taken = [count("NOOP", 1), count("UP", 6), count("DOWN", 0), count("FIRE", 1)];
        assert_eq!(action_shares(&taken), [("UP", 0.75), ("NOOP", 0.125), ("FIRE", 0.125)]);
        assert!(action_shares(&[]).is_empty());
    }

    #[test]
    fn random_play_covers_atari_and_minatar() {
        assert_eq!(random_play("space_invaders"), Some(148.0));
        assert_eq!(random_play("minatar_space_invaders"), Some(4.13));
        // MinAtar has random play but no human reference, so nothing is human-normalized.
        assert_eq!(human_normalized("minatar_breakout", 3.0), None);
        assert_eq!(random_play("journey_escape"), None);
        assert_eq!(random_play("toy_catch"), None);
    }
}
