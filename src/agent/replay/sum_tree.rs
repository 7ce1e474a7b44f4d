//! A binary sum tree over priorities, for prioritized replay's proportional sampling.

/// Binary sum tree over leaf priorities: O(log n) update and prefix-sum search.
pub struct SumTree {
    leaves: usize,
    nodes: Vec<f64>,
}

impl SumTree {
    pub fn new(n: usize) -> Self {
        let leaves = n.next_power_of_two().max(1);
        Self { leaves, nodes: vec![0.0; Self::node_count(n)] }
    }
    /// Nodes a tree over `n` leaves holds.
    pub(super) fn node_count(n: usize) -> usize {
        2 * n.next_power_of_two().max(1)
    }
    /// The leaves' priorities, in leaf order (the padding to a power of two included).
    pub fn leaves(&self) -> &[f64] {
        &self.nodes[self.leaves..]
    }
    /// Memory the tree holds.
    pub fn bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<f64>()
    }
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }
    pub fn get(&self, i: usize) -> f64 {
        self.nodes[self.leaves + i]
    }
    pub fn set(&mut self, i: usize, p: f64) {
        let mut k = self.leaves + i;
        let delta = p - self.nodes[k];
        while k >= 1 {
            self.nodes[k] += delta;
            k /= 2;
        }
    }
    /// Leaf whose cumulative range contains `u` (0 <= u < total).
    pub fn find(&self, mut u: f64) -> usize {
        let mut k = 1;
        while k < self.leaves {
            let left = self.nodes[2 * k];
            if u < left || self.nodes[2 * k + 1] <= 0.0 {
                k *= 2;
            } else {
                u -= left;
                k = 2 * k + 1;
            }
        }
        k - self.leaves
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn sum_tree_samples_in_proportion_to_priority() {
        let mut t = SumTree::new(5);
        let p = [1.0, 2.0, 0.0, 3.0, 4.0];
        for (i, &v) in p.iter().enumerate() {
            t.set(i, v);
        }
        assert_eq!(t.total(), 10.0);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let mut counts = [0usize; 5];
        let draws = 200_000;
        for _ in 0..draws {
            counts[t.find(rng.random::<f64>() * t.total())] += 1;
        }
        for i in 0..5 {
            let freq = counts[i] as f64 / draws as f64;
            assert!((freq - p[i] / 10.0).abs() < 0.01, "leaf {i}: {freq} vs {}", p[i] / 10.0);
        }
    }
}
