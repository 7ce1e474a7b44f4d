//! Area-averaging resize of a grayscale frame, as OpenCV's `INTER_AREA` computes it, so that
//! frames preprocessed in Rust match those of ale-py's C++ vector env.

/// One source span's share of a destination cell: `(source index, destination index, weight)`.
fn area_table(src: usize, dst: usize) -> Vec<(usize, usize, f32)> {
    // OpenCV derives the scale from the inverse ratio; the same double keeps weights identical.
    let scale = 1.0 / (dst as f64 / src as f64);
    let mut tab = Vec::new();
    for dx in 0..dst {
        let fsx1 = dx as f64 * scale;
        let fsx2 = fsx1 + scale;
        let cell = scale.min(src as f64 - fsx1);
        let sx2 = (fsx2.floor() as usize).min(src - 1);
        let sx1 = (fsx1.ceil() as usize).min(sx2);
        if sx1 as f64 - fsx1 > 1e-3 {
            tab.push((sx1 - 1, dx, ((sx1 as f64 - fsx1) / cell) as f32));
        }
        for sx in sx1..sx2 {
            tab.push((sx, dx, (1.0 / cell) as f32));
        }
        if fsx2 - sx2 as f64 > 1e-3 {
            tab.push((sx2, dx, ((fsx2 - sx2 as f64).min(1.0).min(cell) / cell) as f32));
        }
    }
    tab
}

/// Precomputed tables for one source and destination size.
pub struct AreaResize {
    src_w: usize,
    dst_w: usize,
    dst_h: usize,
    xtab: Vec<(usize, usize, f32)>,
    ytab: Vec<(usize, usize, f32)>,
}

impl AreaResize {
    pub fn new(src_h: usize, src_w: usize, dst_h: usize, dst_w: usize) -> Self {
        Self { src_w, dst_w, dst_h, xtab: area_table(src_w, dst_w), ytab: area_table(src_h, dst_h) }
    }

    /// Resizes `src` (`src_h x src_w`, row-major) into `dst` (`dst_h x dst_w`).
    pub fn apply(&self, src: &[u8], dst: &mut [u8]) {
        let mut sum = vec![0.0f32; self.dst_w];
        let mut row = vec![0.0f32; self.dst_w];
        let mut k = 0;
        for dy in 0..self.dst_h {
            sum.iter_mut().for_each(|s| *s = 0.0);
            while k < self.ytab.len() && self.ytab[k].1 == dy {
                let (sy, _, beta) = self.ytab[k];
                row.iter_mut().for_each(|r| *r = 0.0);
                let s = &src[sy * self.src_w..(sy + 1) * self.src_w];
                for &(sx, dx, alpha) in &self.xtab {
                    row[dx] += s[sx] as f32 * alpha;
                }
                for (acc, &r) in sum.iter_mut().zip(&row) {
                    *acc += beta * r;
                }
                k += 1;
            }
            for (d, &s) in dst[dy * self.dst_w..(dy + 1) * self.dst_w].iter_mut().zip(&sum) {
                *d = s.round_ties_even().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flat_frame_stays_flat_and_integer_factors_average_blocks() {
        let r = AreaResize::new(210, 160, 84, 84);
        let src = vec![77u8; 210 * 160];
        let mut dst = vec![0u8; 84 * 84];
        r.apply(&src, &mut dst);
        assert!(dst.iter().all(|&p| p == 77));
        // 4x4 -> 2x2 averages 2x2 blocks exactly.
        let r = AreaResize::new(4, 4, 2, 2);
        let src = [0, 4, 8, 8, 4, 0, 8, 8, 1, 1, 2, 2, 1, 1, 2, 2];
        let mut dst = [0u8; 4];
        r.apply(&src, &mut dst);
        assert_eq!(dst, [2, 8, 1, 2]);
    }
}
