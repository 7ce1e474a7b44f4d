//! A memory's file format, `UGARPL01`: the shape, the streams and their rings, the sum tree
//! and the sampling settings, so a resumed run samples as the interrupted one would have.

use super::{Replay, Stream, SumTree};
use crate::env::ObsShape;

const MAGIC: &[u8; 8] = b"UGARPL01";

fn put(w: &mut (impl std::io::Write + ?Sized), bytes: &[u8]) -> std::io::Result<()> {
    w.write_all(&(bytes.len() as u64).to_le_bytes())?;
    w.write_all(bytes)
}

fn get(r: &mut impl std::io::Read) -> std::io::Result<Vec<u8>> {
    let mut n = [0u8; 8];
    r.read_exact(&mut n)?;
    let n = u64::from_le_bytes(n) as usize;
    if n > 1 << 40 {
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, "implausible length"));
    }
    let mut v = vec![0u8; n];
    r.read_exact(&mut v)?;
    Ok(v)
}

impl Replay {
    /// Writes the whole memory (frames, transitions, priorities) for an exact resume.
    pub fn write_to(&self, w: &mut (impl std::io::Write + ?Sized)) -> std::io::Result<()> {
        w.write_all(MAGIC)?;
        let header = [
            self.cap as u64,
            self.streams.len() as u64,
            self.n_step as u64,
            u64::from(self.tree.is_some()),
            self.shape.stack as u64,
            self.shape.channels as u64,
            self.shape.side as u64,
        ];
        put(w, &header.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())?;
        put(w, &[self.alpha.to_le_bytes(), self.gamma.to_le_bytes()].concat())?;
        put(w, &self.max_priority.to_le_bytes())?;
        for s in &self.streams {
            put(w, &[s.game.to_le_bytes().as_slice(), &s.written.to_le_bytes()].concat())?;
            put(w, &s.frames)?;
            put(w, &s.action)?;
            put(w, &s.reward.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())?;
            put(w, &s.terminal.iter().map(|&b| b as u8).collect::<Vec<u8>>())?;
            put(w, &s.start.iter().map(|&b| b as u8).collect::<Vec<u8>>())?;
        }
        if let Some(t) = &self.tree {
            put(w, &t.leaves().iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())?;
        }
        Ok(())
    }

    /// Reads a memory written by [`Replay::write_to`].
    pub fn read_from(r: &mut impl std::io::Read) -> std::io::Result<Self> {
        let bad = |m: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, m.to_string());
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)?;
        if &magic != MAGIC {
            return Err(bad("not a uga replay file"));
        }
        let u64s = |b: Vec<u8>| -> Vec<u64> {
            b.chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().unwrap())).collect()
        };
        let h = u64s(get(r)?);
        // Files written before MinAtar hold Atari frames and a 4-number header.
        let (cap, n, n_step, prioritized, shape) = match h[..] {
            [cap, n, n_step, prioritized] => (cap, n, n_step, prioritized, ObsShape::ATARI),
            [cap, n, n_step, prioritized, stack, channels, side] if stack * channels * side > 0 => {
                let (stack, channels, side) = (stack as usize, channels as usize, side as usize);
                (cap, n, n_step, prioritized, ObsShape { stack, channels, side })
            }
            _ => return Err(bad("bad header")),
        };
        let f = get(r)?;
        let (alpha, gamma) = (
            f32::from_le_bytes(f[0..4].try_into().unwrap()),
            f32::from_le_bytes(f[4..8].try_into().unwrap()),
        );
        let max_priority =
            f64::from_le_bytes(get(r)?[..8].try_into().map_err(|_| bad("bad priority"))?);
        let cap = cap as usize;
        let mut streams = Vec::new();
        for _ in 0..n {
            let g = get(r)?;
            let game = u16::from_le_bytes([g[0], g[1]]);
            let written = u64::from_le_bytes(g[2..10].try_into().unwrap());
            let frames = get(r)?;
            let action = get(r)?;
            let reward = get(r)?
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect::<Vec<f32>>();
            let terminal = get(r)?.into_iter().map(|b| b != 0).collect::<Vec<bool>>();
            let start = get(r)?.into_iter().map(|b| b != 0).collect::<Vec<bool>>();
            if frames.len() != cap * shape.frame_bytes()
                || action.len() != cap
                || reward.len() != cap
                || terminal.len() != cap
                || start.len() != cap
            {
                return Err(bad("stream sizes do not match the capacity"));
            }
            streams.push(Stream { game, frames, action, reward, terminal, start, written });
        }
        let tree = if prioritized == 1 {
            let leaves: Vec<f64> = get(r)?
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect();
            let mut t = SumTree::new(cap * n as usize);
            for (i, &p) in leaves.iter().enumerate().take(cap * n as usize) {
                t.set(i, p);
            }
            Some(t)
        } else {
            None
        };
        Ok(Self { shape, streams, cap, tree, max_priority, alpha, gamma, n_step: n_step as usize })
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::obs_with;
    use super::*;

    #[test]
    fn a_memory_round_trips_through_its_file_format() {
        let mut r = Replay::new(ObsShape::ATARI, 64, &[0, 1], true, 0.6, 0.99, 3);
        r.push_start(0, &obs_with(10));
        r.push_step(0, &obs_with(11), 1, 1.0, false);
        r.push_start(1, &obs_with(20));
        r.push_step(1, &obs_with(21), 2, -1.0, true);
        r.update_priorities(&[1], &[3.0], 1e-6);
        let mut bytes = Vec::new();
        r.write_to(&mut bytes).unwrap();
        let back = Replay::read_from(&mut bytes.as_slice()).unwrap();
        let mut again = Vec::new();
        back.write_to(&mut again).unwrap();
        assert_eq!(bytes, again);
        assert!(
            Replay::read_from(&mut &bytes[..bytes.len() / 2]).is_err(),
            "a truncated file is an error"
        );
    }
}
