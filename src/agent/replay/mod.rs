//! Replay memory that stores each frame once (an 84x84 Atari frame, or MinAtar's planes) and
//! rebuilds stacks (four Atari frames, one MinAtar frame) when sampling.
//!
//! The memory is split into streams, one per environment, each a ring of entries in time order.
//! Entry `k` holds the newest frame of observation `o_k`, and, unless `o_k` starts an episode,
//! the transition that led to it: `o_{k-1} --action--> o_k` with its reward and terminal flag.
//! A stack for entry `j` is frames `j-3..=j`, with zeros before an episode's first frame (as
//! ALE's frame stack does). Streams carry their game, so one batch can mix games.
//! Prioritized sampling draws from a [`SumTree`]; [`file`] is the memory's file format (for
//! resumes and rehearsal).

use std::mem::MaybeUninit;

use rand::Rng;
use rayon::prelude::*;

use crate::agent::optim::Threads;
use crate::env::ObsShape;

mod file;
mod sum_tree;

pub use sum_tree::SumTree;

/// A batch ready for the learner. States are raw u8 stacks, `[B, 4, 84, 84]` (or the memory's
/// [`ObsShape`]) flattened: the
/// network scales them while it builds its input, so no f32 copy of the batch is made here.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    pub states: Vec<u8>,
    pub next_states: Vec<u8>,
    /// Head index of the action taken.
    pub actions: Vec<i64>,
    /// n-step discounted (clipped) reward.
    pub rewards: Vec<f32>,
    /// `gamma^m` for a bootstrapped target, 0 where the episode terminated.
    pub discounts: Vec<f32>,
    /// Game index of each sample (selects its action mask).
    pub games: Vec<u16>,
    /// Importance-sampling weights (all 1 for uniform sampling).
    pub weights: Vec<f32>,
    /// Memory indices, for priority updates.
    pub indices: Vec<usize>,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// No samples, its buffers kept for the next ([`Replay::sample_into`]).
    pub fn clear(&mut self) {
        let Batch { states, next_states, actions, rewards, discounts, games, weights, indices } =
            self;
        states.clear();
        next_states.clear();
        actions.clear();
        rewards.clear();
        discounts.clear();
        games.clear();
        weights.clear();
        indices.clear();
    }
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

struct Stream {
    game: u16,
    frames: Vec<u8>,
    action: Vec<u8>,
    reward: Vec<f32>,
    terminal: Vec<bool>,
    start: Vec<bool>,
    /// Entries ever written; slot of entry `e` is `e % cap`.
    written: u64,
}

/// The replay memory.
pub struct Replay {
    shape: ObsShape,
    streams: Vec<Stream>,
    cap: usize,
    tree: Option<SumTree>,
    max_priority: f64,
    alpha: f32,
    gamma: f32,
    n_step: usize,
}

impl Replay {
    /// `capacity` transitions of `shape`d observations shared evenly by one stream per entry of
    /// `stream_games`.
    pub fn new(
        shape: ObsShape,
        capacity: usize,
        stream_games: &[u16],
        prioritized: bool,
        alpha: f32,
        gamma: f32,
        n_step: usize,
    ) -> Self {
        let cap = Self::stream_capacity(shape, capacity, stream_games.len(), n_step);
        let frame = shape.frame_bytes();
        let streams = stream_games
            .iter()
            .map(|&game| Stream {
                game,
                frames: vec![0; cap * frame],
                action: vec![0; cap],
                reward: vec![0.0; cap],
                terminal: vec![false; cap],
                start: vec![true; cap],
                written: 0,
            })
            .collect();
        Self {
            shape,
            streams,
            cap,
            tree: prioritized.then(|| SumTree::new(cap * stream_games.len())),
            max_priority: 1.0,
            alpha,
            gamma,
            n_step,
        }
    }

    /// Transitions held (an upper bound on what can be sampled: entries that start an
    /// episode are skipped when drawn).
    pub fn len(&self) -> usize {
        self.streams.iter().map(|s| (s.written as usize).min(self.cap).saturating_sub(1)).sum()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// What its observations are.
    pub fn shape(&self) -> ObsShape {
        self.shape
    }

    /// Bytes held by the memory's buffers.
    pub fn bytes(&self) -> usize {
        Self::slot_bytes(self.shape, self.streams.len(), self.cap)
            + self.tree.as_ref().map_or(0, SumTree::bytes)
    }

    /// Bytes that [`Replay::new`] with these arguments will hold, without allocating them.
    pub fn bytes_for(
        shape: ObsShape,
        capacity: usize,
        streams: usize,
        prioritized: bool,
        n_step: usize,
    ) -> usize {
        let cap = Self::stream_capacity(shape, capacity, streams, n_step);
        let tree = if prioritized { SumTree::node_count(cap * streams) * 8 } else { 0 };
        Self::slot_bytes(shape, streams, cap) + tree
    }

    fn stream_capacity(shape: ObsShape, capacity: usize, streams: usize, n_step: usize) -> usize {
        (capacity / streams.max(1)).max(shape.stack + n_step + 1)
    }

    fn slot_bytes(shape: ObsShape, streams: usize, cap: usize) -> usize {
        let per_slot = shape.frame_bytes() + 1 + 4 + 2;
        streams * cap * per_slot
    }

    fn write(
        &mut self,
        stream: usize,
        obs: &[u8],
        start: bool,
        action: u8,
        reward: f32,
        terminal: bool,
    ) {
        let (cap, frame, bytes) = (self.cap, self.shape.frame_bytes(), self.shape.bytes());
        let s = &mut self.streams[stream];
        let slot = (s.written % cap as u64) as usize;
        // Newest frame of the stacked observation.
        s.frames[slot * frame..(slot + 1) * frame].copy_from_slice(&obs[bytes - frame..bytes]);
        s.start[slot] = start;
        s.action[slot] = action;
        s.reward[slot] = reward;
        s.terminal[slot] = terminal;
        s.written += 1;
        if let Some(tree) = &mut self.tree {
            tree.set(stream * cap + slot, if start { 0.0 } else { self.max_priority });
        }
    }

    /// The newest `capacity` transitions, shared evenly by the streams as [`Replay::new`]
    /// shares them: what rehearsal keeps of a game when its stage ends. Each stream keeps its
    /// newest entries in order; the oldest kept entry becomes an episode start, since what led
    /// to it is gone. Priorities come along.
    pub fn keep_newest(&self, capacity: usize) -> Replay {
        let n = self.streams.len();
        let cap = Self::stream_capacity(self.shape, capacity, n, self.n_step).min(self.cap);
        let frame = self.shape.frame_bytes();
        let mut leaves: Vec<(usize, f64)> = Vec::new();
        let streams = self
            .streams
            .iter()
            .enumerate()
            .map(|(si, s)| {
                let keep = (s.written as usize).min(self.cap).min(cap);
                let first = s.written - keep as u64;
                let mut out = Stream {
                    game: s.game,
                    frames: vec![0; cap * frame],
                    action: vec![0; cap],
                    reward: vec![0.0; cap],
                    terminal: vec![false; cap],
                    start: vec![true; cap],
                    written: keep as u64,
                };
                for k in 0..keep {
                    let old = ((first + k as u64) % self.cap as u64) as usize;
                    out.frames[k * frame..(k + 1) * frame]
                        .copy_from_slice(&s.frames[old * frame..(old + 1) * frame]);
                    out.action[k] = s.action[old];
                    out.reward[k] = s.reward[old];
                    out.terminal[k] = s.terminal[old];
                    out.start[k] = k == 0 || s.start[old];
                    if let Some(t) = &self.tree {
                        let p = if out.start[k] { 0.0 } else { t.get(si * self.cap + old) };
                        leaves.push((si * cap + k, p));
                    }
                }
                out
            })
            .collect();
        let tree = self.tree.as_ref().map(|_| {
            let mut t = SumTree::new(cap * n);
            leaves.into_iter().for_each(|(i, p)| t.set(i, p));
            t
        });
        Replay {
            shape: self.shape,
            streams,
            cap,
            tree,
            max_priority: self.max_priority,
            alpha: self.alpha,
            gamma: self.gamma,
            n_step: self.n_step,
        }
    }

    /// Tags every transition with `game` (its index among the heads of the stage that samples
    /// it).
    pub fn set_game(&mut self, game: u16) {
        self.streams.iter_mut().for_each(|s| s.game = game);
    }

    /// Records `obs` (one env's stacked observation) as the first of an episode.
    pub fn push_start(&mut self, stream: usize, obs: &[u8]) {
        self.write(stream, obs, true, 0, 0.0, false);
    }

    /// Records the transition that led to `obs`.
    pub fn push_step(
        &mut self,
        stream: usize,
        obs: &[u8],
        action: u8,
        reward: f32,
        terminal: bool,
    ) {
        self.write(stream, obs, false, action, reward, terminal);
    }

    /// Whether entry `e` of stream `s` (absolute count) can be sampled as a transition: it is
    /// written, is not an episode start, and the state's stack does not reach back past the
    /// oldest entry still held.
    fn valid(&self, s: &Stream, e: u64) -> bool {
        let cap = self.cap as u64;
        let oldest = s.written.saturating_sub(cap);
        if e >= s.written || e <= oldest || s.start[(e % cap) as usize] {
            return false;
        }
        let mut j = e - 1;
        for _ in 1..self.shape.stack {
            if s.start[(j % cap) as usize] {
                return true;
            }
            if j == oldest {
                return false;
            }
            j -= 1;
        }
        true
    }

    /// Writes the stack ending at entry `e` into `out`.
    fn stack_into(&self, s: &Stream, e: u64, out: &mut [MaybeUninit<u8>]) {
        let cap = self.cap as u64;
        let (stack, frame) = (self.shape.stack, self.shape.frame_bytes());
        assert_eq!(out.len(), stack * frame, "a stack's bytes");
        let mut present = true;
        for t in 0..stack {
            let dst = &mut out[(stack - 1 - t) * frame..(stack - t) * frame];
            if present {
                let slot = ((e - t as u64) % cap) as usize;
                dst.write_copy_of_slice(&s.frames[slot * frame..(slot + 1) * frame]);
                present = !s.start[slot];
            } else {
                dst.fill(MaybeUninit::new(0));
            }
        }
    }

    /// Stream and absolute entry number living at a memory index, if written.
    fn locate(&self, index: usize) -> Option<(usize, u64)> {
        let (stream, slot) = (index / self.cap, (index % self.cap) as u64);
        let w = self.streams[stream].written;
        let last = w.checked_sub(1)?;
        let cap = self.cap as u64;
        let back = (last % cap + cap - slot) % cap;
        Some((stream, last.checked_sub(back)?))
    }

    /// Samples `batch` transitions, uniformly or by priority.
    pub fn sample(&self, batch: usize, beta: f32, rng: &mut impl Rng) -> Option<Batch> {
        let mut out = Batch::default();
        self.sample_into(&mut out, batch, beta, rng, Threads::Rayon).then_some(out)
    }

    /// [`Replay::sample`] appended to `out` (cleared by the caller for a batch of its own),
    /// its observations gathered on `threads`: a trainer keeps one batch and refills it, so
    /// the 7 MB of a batch-128 update's observations are neither zeroed nor faulted in again
    /// at every update (~0.3 ms each), and a oneDNN learner's gather runs on OpenMP's threads
    /// beside its spinning worker (on Rayon's, ~0.5 ms slower; docs/performance.md). False,
    /// `out` as it was, where the memory has too few entries or no valid ones.
    pub fn sample_into(
        &self,
        out: &mut Batch,
        batch: usize,
        beta: f32,
        rng: &mut impl Rng,
        threads: Threads,
    ) -> bool {
        if self.len() < batch {
            return false;
        }
        let total = self.streams.len() * self.cap;
        let mut picks: Vec<(usize, f32)> = Vec::with_capacity(batch);
        let mut tries = 0;
        while picks.len() < batch {
            tries += 1;
            if tries > batch * 1000 {
                return false;
            }
            let (index, prob) = match &self.tree {
                Some(tree) => {
                    let seg = tree.total() / batch as f64;
                    let k = picks.len() as f64;
                    let u = (k + rng.random::<f64>()) * seg;
                    let i = tree.find(u);
                    (i, (tree.get(i) / tree.total()) as f32)
                }
                None => (rng.random_range(0..total), 1.0 / total as f32),
            };
            if let Some((stream, e)) = self.locate(index)
                && self.valid(&self.streams[stream], e)
            {
                picks.push((index, prob));
            }
        }
        // Importance weights, appended to `out`'s and scaled there by this sample's largest.
        let (n, first) = (self.len() as f32, out.weights.len());
        match self.tree {
            Some(_) => {
                out.weights.extend(picks.iter().map(|&(_, p)| (n * p.max(1e-12)).powf(-beta)))
            }
            None => out.weights.resize(first + batch, 1.0),
        }
        let weights = &mut out.weights[first..];
        let wmax = weights.iter().cloned().fold(0.0f32, f32::max).max(1e-12);
        weights.iter_mut().for_each(|w| *w /= wmax);
        out.indices.extend(picks.iter().map(|p| p.0));
        let (mut states, mut nexts) = (Vec::with_capacity(batch), Vec::with_capacity(batch));
        for &(index, _) in &picks {
            let (stream, e) = self.locate(index).expect("picked entries are written");
            let s = &self.streams[stream];
            let cap = self.cap as u64;
            let (mut ret, mut disc, mut last) = (0.0f32, 1.0f32, e);
            for j in 0..self.n_step as u64 {
                let slot = ((e + j) % cap) as usize;
                ret += disc * s.reward[slot];
                disc *= self.gamma;
                last = e + j;
                if s.terminal[slot] {
                    disc = 0.0;
                    break;
                }
                let next = e + j + 1;
                if next >= s.written || s.start[(next % cap) as usize] {
                    break;
                }
            }
            out.actions.push(s.action[(e % cap) as usize] as i64);
            out.rewards.push(ret);
            out.discounts.push(disc);
            out.games.push(s.game);
            states.push((stream, e - 1));
            nexts.push((stream, last));
        }
        self.gather(&mut out.states, &states, threads);
        self.gather(&mut out.next_states, &nexts, threads);
        true
    }

    /// The stacks of `entries` (stream, entry) appended to `out`, written straight into its
    /// spare capacity (no zeroing first), on `threads`.
    fn gather(&self, out: &mut Vec<u8>, entries: &[(usize, u64)], threads: Threads) {
        let bytes = self.shape.bytes();
        let (len, added) = (out.len(), entries.len() * bytes);
        out.reserve(added);
        let spare = &mut out.spare_capacity_mut()[..added];
        let fill = |at: usize, part: &mut [MaybeUninit<u8>]| {
            for (slot, &(stream, e)) in part.chunks_exact_mut(bytes).zip(&entries[at / bytes..]) {
                self.stack_into(&self.streams[stream], e, slot);
            }
        };
        match threads {
            Threads::OpenMp => crate::model::onednn::shares(spare, bytes, fill),
            Threads::Rayon => {
                spare.par_chunks_mut(bytes).enumerate().for_each(|(k, slot)| fill(k * bytes, slot))
            }
        }
        // SAFETY: every slot of `bytes` in the `added` bytes after `len` was written whole
        // (`stack_into` writes each of its frames, copied or zero).
        unsafe { out.set_len(len + added) };
    }

    /// Sets priorities from the batch's TD errors.
    pub fn update_priorities(&mut self, indices: &[usize], td_errors: &[f32], eps: f32) {
        if let Some(tree) = &mut self.tree {
            for (&i, &td) in indices.iter().zip(td_errors) {
                let p = ((td.abs() + eps) as f64).powf(self.alpha as f64);
                self.max_priority = self.max_priority.max(p);
                tree.set(i, p);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{FRAME_PIXELS, OBS_BYTES, STACK};
    use rand::SeedableRng;

    pub(super) fn obs_with(v: u8) -> Vec<u8> {
        let mut o = vec![0u8; OBS_BYTES];
        o[(STACK - 1) * FRAME_PIXELS..].fill(v);
        o
    }

    /// A batch refilled in place, on either learner's threads, is the batch sampled afresh:
    /// its earlier contents gone, every stack written (episode starts' zeros included).
    #[test]
    fn a_batch_refilled_on_either_threads_is_a_fresh_sample() {
        let mut r = Replay::new(ObsShape::ATARI, 64, &[0, 0], true, 0.6, 0.99, 1);
        for env in 0..2 {
            r.push_start(env, &obs_with(1 + env as u8));
            // Episodes of 13 frames, each ending terminal, the next starting afresh.
            for v in 2..=40u8 {
                let o = obs_with(v + 100 * env as u8);
                match v % 13 {
                    0 => r.push_start(env, &o),
                    k => r.push_step(env, &o, v % 4, v as f32, k == 12),
                }
            }
        }
        let fresh = |seed| r.sample(12, 0.5, &mut rand_pcg::Pcg64::seed_from_u64(seed)).unwrap();
        let mut threads = vec![Threads::Rayon];
        if crate::model::onednn::Onednn::get().is_ok() {
            threads.push(Threads::OpenMp); // its gather runs on oneDNN's OpenMP threads
        }
        for t in threads {
            let mut kept = fresh(7);
            kept.states.iter_mut().for_each(|b| *b = 0xAB);
            for seed in [3, 4] {
                kept.clear();
                let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
                assert!(r.sample_into(&mut kept, 12, 0.5, &mut rng, t));
                let want = fresh(seed);
                assert!(kept.states == want.states, "{t:?}: the states differ");
                assert!(kept.next_states == want.next_states, "{t:?}: the next states differ");
                assert_eq!((&kept.actions, &kept.indices), (&want.actions, &want.indices));
                assert_eq!((&kept.weights, &kept.discounts), (&want.weights, &want.discounts));
            }
            assert!(kept.states.contains(&0), "an episode's first stack has zeros");
            assert!(!kept.states.contains(&0xAB), "nothing of the earlier contents is left");
        }
    }

    #[test]
    fn keeping_the_newest_transitions_keeps_them_in_order_and_drops_the_rest() {
        let mut r = Replay::new(ObsShape::ATARI, 20, &[0], true, 0.6, 0.99, 1);
        r.push_start(0, &obs_with(1));
        for v in 2..=30 {
            r.push_step(0, &obs_with(v), v % 4, v as f32, false);
        }
        let mut kept = r.keep_newest(8);
        kept.set_game(3);
        assert!(kept.bytes() < r.bytes());
        let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..60 {
            let b = kept.sample(4, 1.0, &mut rng).unwrap();
            for i in 0..b.len() {
                let next = b.next_states[i * OBS_BYTES + (STACK - 1) * FRAME_PIXELS];
                assert_eq!(b.rewards[i], f32::from(next));
                assert_eq!(b.actions[i] as u8, next % 4);
                assert_eq!(b.games[i], 3);
                seen.insert(next);
            }
        }
        // Frames 23..=30 are kept; 23 starts the kept memory, so no transition leads to it.
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), (24..=30).collect::<Vec<u8>>());
    }

    /// An episode cut by a time limit (the trainer pushes its last step with `terminal =
    /// false`, then the next episode's start) bootstraps from its last state; a terminated one
    /// does not. With 3-step returns, a transition two steps before the end takes two rewards.
    #[test]
    fn a_cut_episode_bootstraps_and_a_terminated_one_does_not() {
        for terminated in [false, true] {
            let mut r = Replay::new(ObsShape::ATARI, 64, &[0], false, 0.6, 0.9, 3);
            r.push_start(0, &obs_with(10));
            for v in 11..=14 {
                r.push_step(0, &obs_with(v), 0, 1.0, terminated && v == 14);
            }
            r.push_start(0, &obs_with(20));
            r.push_step(0, &obs_with(21), 0, 1.0, false);
            let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
            let mut checked = 0;
            for _ in 0..50 {
                let b = r.sample(2, 1.0, &mut rng).unwrap();
                for i in 0..b.len() {
                    let next = b.next_states[i * OBS_BYTES + (STACK - 1) * FRAME_PIXELS];
                    let first = b.states[i * OBS_BYTES + (STACK - 1) * FRAME_PIXELS];
                    if first != 12 {
                        continue;
                    }
                    // 12 -> 13 -> 14, then the episode ends: two rewards, next state 14.
                    checked += 1;
                    assert_eq!(next, 14);
                    assert!((b.rewards[i] - 1.9).abs() < 1e-6, "{}", b.rewards[i]);
                    let want = if terminated { 0.0 } else { 0.81 };
                    assert!((b.discounts[i] - want).abs() < 1e-6, "{}", b.discounts[i]);
                }
            }
            assert!(checked > 0, "the transition from frame 12 was drawn");
        }
    }

    #[test]
    fn stacks_never_cross_episode_starts() {
        let mut r = Replay::new(ObsShape::ATARI, 64, &[0], false, 0.6, 0.99, 1);
        // Episode A: frames 10, 11, 12 (terminal). Episode B: frames 20, 21, 22, 23.
        r.push_start(0, &obs_with(10));
        r.push_step(0, &obs_with(11), 1, 1.0, false);
        r.push_step(0, &obs_with(12), 2, 1.0, true);
        r.push_start(0, &obs_with(20));
        for (v, a) in [(21, 3), (22, 4), (23, 5)] {
            r.push_step(0, &obs_with(v), a, 0.0, false);
        }
        let mut rng = rand_pcg::Pcg64::seed_from_u64(0);
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..40 {
            let b = r.sample(4, 1.0, &mut rng).unwrap();
            for i in 0..b.len() {
                let frame = |s: &[u8], k: usize| s[i * OBS_BYTES + k * FRAME_PIXELS];
                let state: Vec<u8> = (0..STACK).map(|k| frame(&b.states, k)).collect();
                let next: Vec<u8> = (0..STACK).map(|k| frame(&b.next_states, k)).collect();
                // Frames of one stack all come from one episode, zeros before its start.
                for st in [&state, &next] {
                    let nonzero: Vec<u8> = st.iter().copied().filter(|&f| f != 0).collect();
                    assert!(
                        nonzero.iter().all(|&f| f / 10 == nonzero[0] / 10),
                        "mixed episodes in {st:?}"
                    );
                    assert!(
                        nonzero.windows(2).all(|w| w[1] == w[0] + 1),
                        "not consecutive: {st:?}"
                    );
                }
                assert_eq!(next[3], state[3] + 1);
                assert_eq!(
                    b.actions[i] as u8,
                    if next[3] < 20 { next[3] - 10 } else { next[3] - 18 }
                );
                if next[3] == 12 {
                    assert_eq!(b.discounts[i], 0.0);
                } else {
                    assert!((b.discounts[i] - 0.99).abs() < 1e-6);
                }
                seen.insert(next[3]);
            }
        }
        assert_eq!(
            seen.into_iter().collect::<Vec<_>>(),
            vec![11, 12, 21, 22, 23],
            "every transition, and only those, is drawn"
        );
    }
}
