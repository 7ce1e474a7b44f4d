//! A network's weights as its primitives read them, kept across calls and batch sizes
//! ([`KeptWeights`]): reordered from the parameters' layout once per version of them, or
//! written straight into those layouts by the optimizer's pass as it steps the weights
//! ([`Sink`]), where oneDNN's reorder would read them from memory again.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, MutexGuard};

use super::buffers::Buf;
use super::layer::next_version;
use super::objects::{Md, same};
use super::precision::{Compute, bf16, widen};
use crate::simd::multiversion;

/// Every weight of one network's layers in its primitives' layouts, by parameter path and
/// layout: the layers of every batch size share them (acting's and the update's primitives
/// mostly choose the same layouts), and so do the online and the target network (two
/// versions at a time, [`Laid`]).
#[derive(Default)]
pub struct KeptWeights {
    by_path: Mutex<HashMap<String, Vec<Arc<Mutex<Laid>>>>>,
}

/// One weight in one layout: two buffers, since the online network's and the target
/// network's versions both stay while neither changes (a target copied from the online
/// network every few thousand updates); a version not kept goes into the buffer that was not
/// read last, so the target's read at every update (a soft update changes it each time)
/// leaves the online network's kept.
pub struct Laid {
    layout: Md,
    /// The version each buffer holds (None while being rewritten, or for weights read without
    /// a version, which never match).
    slots: [(Option<u64>, Option<Buf>); 2],
    /// The slot read last.
    last: usize,
    /// Where each parameter element goes in the layout (None: the reorder writes every
    /// version).
    scatter: Option<Arc<Scatter>>,
}

// SAFETY: the descriptor is immutable once made and oneDNN's descriptors may be used from any
// thread; the buffers are owned.
unsafe impl Send for Laid {}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl KeptWeights {
    /// The entry of `path` in `layout`, made on first use (`scatter` then says where its
    /// elements go).
    pub fn entry(
        &self,
        path: &str,
        layout: &Md,
        scatter: impl FnOnce() -> Option<Scatter>,
    ) -> Result<Arc<Mutex<Laid>>, String> {
        let mut by_path = lock(&self.by_path);
        // Looked up by `&str`: a layer reads its weights at every call, a new path is rare.
        if !by_path.contains_key(path) {
            by_path.insert(path.to_string(), Vec::new());
        }
        let entries = by_path.get_mut(path).expect("inserted above");
        if let Some(e) = entries.iter().find(|e| same(&lock(e).layout, layout)) {
            return Ok(e.clone());
        }
        let laid = Laid {
            layout: layout.duplicate()?,
            slots: Default::default(),
            last: 0,
            scatter: scatter().map(Arc::new),
        };
        let e = Arc::new(Mutex::new(laid));
        entries.push(e.clone());
        Ok(e)
    }

    /// Before one optimizer step on the network whose weights are `online_paths` (the
    /// target's the same): the step's new versions named, the buffers its pass writes them
    /// into taken ([`Step::copies`]: the online weights `stepped` and, where `old` has a
    /// target version, all of the soft-updated target's, wherever their last versions
    /// `old` were read), and the online weights the step leaves as they are (frozen) named
    /// with the new version. The network's layers must not run before [`Step::done`].
    pub fn step<'a>(
        &'a self,
        online_paths: impl IntoIterator<Item = &'a str>,
        stepped: impl Fn(&str) -> bool,
        (old_online, old_target): (u64, Option<u64>),
    ) -> Step {
        let versions = (next_version(), old_target.map(|_| next_version()));
        let mut copies = Copies::default();
        let by_path = lock(&self.by_path);
        // Most weights have none (oneDNN reorders them): only the ones written go in.
        let put = |to: &mut BTreeMap<String, Vec<Sink>>, path: &str, old| {
            let sinks = rewrite(by_path.get(path), old);
            if !sinks.is_empty() {
                to.insert(path.to_string(), sinks);
            }
        };
        for path in online_paths {
            if stepped(path) {
                put(&mut copies.online, path, old_online);
            } else {
                retag(by_path.get(path), old_online, versions.0);
            }
            if let Some(old) = old_target {
                put(&mut copies.target, path, old);
            }
        }
        Step { copies, versions }
    }

    /// Whether a buffer of `path` holds `version` (a layer reading it reorders nothing).
    #[cfg(test)]
    fn holds(&self, path: &str, version: u64) -> bool {
        let by_path = lock(&self.by_path);
        let mut entries = by_path.get(path).into_iter().flatten();
        entries.any(|e| lock(e).slots.iter().any(|(v, _)| *v == Some(version)))
    }
}

/// Buffers of `entries` (one path's) that hold version `old` and can take the next one
/// written in place ([`Sink::write`]), each marked unread (no version) until [`Step::done`].
fn rewrite(entries: Option<&Vec<Arc<Mutex<Laid>>>>, old: u64) -> Vec<Sink> {
    let mut sinks = Vec::new();
    for e in entries.into_iter().flatten() {
        let mut laid = lock(e);
        let Some(scatter) = laid.scatter.clone() else { continue };
        let Some(i) = laid.slots.iter().position(|(v, _)| *v == Some(old)) else { continue };
        let (version, buf) = &mut laid.slots[i];
        let Some(buf) = buf else { continue };
        *version = None;
        sinks.push(Sink { entry: e.clone(), slot: i, at: buf.ptr().cast(), scatter });
    }
    sinks
}

/// `entries`' buffers (one path's) holding version `old` hold `new`: its values did not
/// change.
fn retag(entries: Option<&Vec<Arc<Mutex<Laid>>>>, old: u64, new: u64) {
    for e in entries.into_iter().flatten() {
        for (v, _) in lock(e).slots.iter_mut().filter(|(v, _)| *v == Some(old)) {
            *v = Some(new);
        }
    }
}

/// Where one optimizer step's pass writes the new weights besides the parameters, by path:
/// the online network's and the soft-updated target's buffers in oneDNN's layouts, written
/// while a block's values are in cache, where a reorder would read them from memory again at
/// their next use.
#[derive(Default)]
pub struct Copies {
    pub online: BTreeMap<String, Vec<Sink>>,
    pub target: BTreeMap<String, Vec<Sink>>,
}

/// One optimizer step on a network's kept weights ([`KeptWeights::step`]).
pub struct Step {
    pub copies: Copies,
    /// The online weights' new version and, under a soft update, the target's.
    pub versions: (u64, Option<u64>),
}

impl Step {
    /// After the step's pass has written every copy: the buffers written hold the new
    /// versions, which this returns (online, target).
    pub fn done(self) -> (u64, Option<u64>) {
        let (online, target) = self.versions;
        let label = |sinks: BTreeMap<String, Vec<Sink>>, v: u64| {
            for s in sinks.into_values().flatten() {
                lock(&s.entry).slots[s.slot].0 = Some(v);
            }
        };
        label(self.copies.online, online);
        if let Some(v) = target {
            label(self.copies.target, v);
        }
        self.versions
    }
}

impl Laid {
    /// The buffer of `version` (`size` bytes), `fill`ed first unless it holds that version
    /// already (never for no version): into the buffer another version had, so no
    /// allocation per update.
    pub fn buffer(
        &mut self,
        version: Option<u64>,
        size: usize,
        fill: impl FnOnce(&mut Buf) -> Result<(), String>,
    ) -> Result<&mut Buf, String> {
        let held = self.slots.iter().position(|(v, _)| v.is_some() && *v == version);
        let i = held.unwrap_or(1 - self.last);
        self.last = i;
        let (v, buf) = &mut self.slots[i];
        let buf = buf.get_or_insert_with(|| Buf::new(size));
        if held.is_none() {
            *v = None;
            fill(buf)?;
            *v = version;
        }
        Ok(buf)
    }
}

/// The shortest mean run of consecutive places a scatter is kept for: a convolution's
/// blocked weights scatter element by element (the channels' blocks go innermost, the
/// kernel's positions outside them), plain scalar stores where oneDNN's reorder of those
/// small weights is vector code (0.23 ms an update for all three); the head's hidden layer's
/// go in runs of 32 to 64.
const MIN_RUN: usize = 16;

/// What one layout's elements are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Elem {
    Bf16,
    F32,
    /// float32 holding bfloat16's values (the emulation).
    F32Rounded,
}

/// Where a parameter's elements go in one layout: element `(i, j)` of the parameter seen as
/// `rows x cols` (its first dimension by the rest) at `row[i] + col[j]` (a blocked layout's
/// offset is a sum over dimensions; where a rearrangement mixes them, one row of `n`), in
/// runs of columns that are consecutive there. Where pairs of rows interleave (bfloat16's
/// `2b` blocks: rows `i` and `i + 1` side by side), a pair is written as 32-bit words, `col`
/// counting in elements still.
pub struct Scatter {
    elem: Elem,
    cols: usize,
    row: Vec<usize>,
    col: Vec<usize>,
    /// Column runs `(first, len)` consecutive in the layout (in words of a row pair where
    /// `paired`).
    runs: Vec<(usize, usize)>,
    paired: bool,
    /// Subnormal floats become zero, as in the reorder.
    flush: bool,
}

impl Scatter {
    /// The scatter of a parameter of `n` elements and `rows` rows into a layout of `size`
    /// bytes in `compute`, found by reordering its elements' indices (base-256 digits, each
    /// exact in bfloat16) with `reorder` and reading where each landed. None where that does
    /// not give each element one place (the reorder then writes every version).
    pub fn find(
        n: usize,
        rows: usize,
        size: usize,
        compute: Compute,
        reorder: impl Fn(&[f32], &mut Buf) -> Result<(), String>,
    ) -> Option<Self> {
        let elem = match compute {
            Compute::Bf16 => Elem::Bf16,
            Compute::F32 => Elem::F32,
            Compute::Bf16Emulated => Elem::F32Rounded,
        };
        let places = size / if elem == Elem::Bf16 { 2 } else { 4 };
        if n >= 1 << 24 || rows == 0 || !n.is_multiple_of(rows) {
            return None;
        }
        // Each place's source element, digit by digit (a digit d as d + 1: 0 is padding).
        let mut buf = Buf::new(size);
        let mut index: Vec<Option<usize>> = vec![Some(0); places];
        for digit in 0..3 {
            let shift = 8 * digit;
            let image: Vec<f32> = (0..n).map(|e| ((e >> shift) & 255) as f32 + 1.0).collect();
            reorder(&image, &mut buf).ok()?;
            for (p, at) in index.iter_mut().enumerate() {
                match (read(&mut buf, elem, p), *at) {
                    (0.0, _) if digit == 0 => *at = None,
                    (0.0, None) => {}
                    (v, Some(e)) if v != 0.0 => *at = Some(e + ((v as usize - 1) << shift)),
                    _ => return None,
                }
            }
        }
        let mut table = vec![usize::MAX; n];
        for (p, e) in index.iter().enumerate().filter_map(|(p, e)| Some((p, (*e)?))) {
            if e >= n || table[e] != usize::MAX {
                return None;
            }
            table[e] = p;
        }
        if table.contains(&usize::MAX) {
            return None;
        }
        // Whether the reorder's conversion flushes a subnormal float to zero (the bfloat16
        // conversion instructions do): the pass's then does too.
        let tiny = f32::from_bits(0x000a_e398);
        reorder(&vec![tiny; n], &mut buf).ok()?;
        let flush = elem != Elem::F32 && read(&mut buf, elem, table[0]) == 0.0;
        Self::from_table(elem, rows, table, flush)
    }

    /// The compact form of `table` (each element's place) for `rows` rows; None where its
    /// runs are too short for vector code ([`MIN_RUN`]).
    fn from_table(elem: Elem, rows: usize, table: Vec<usize>, flush: bool) -> Option<Self> {
        let cols = table.len() / rows;
        let row: Vec<usize> = (0..rows).map(|i| table[i * cols]).collect();
        let col: Vec<usize> = (0..cols).map(|j| table[j] - table[0]).collect();
        let separable = table.iter().enumerate().all(|(e, &p)| p == row[e / cols] + col[e % cols]);
        let (rows, row, col) = if separable { (rows, row, col) } else { (1, vec![0], table) };
        let cols = col.len();
        let paired = elem == Elem::Bf16
            && rows.is_multiple_of(2)
            && col.iter().all(|c| c.is_multiple_of(2))
            && row.chunks_exact(2).all(|r| r[0].is_multiple_of(2) && r[1] == r[0] + 1);
        let unit = if paired { 2 } else { 1 };
        let mut runs: Vec<(usize, usize)> = Vec::new();
        for j in 0..cols {
            match runs.last_mut() {
                Some((first, len)) if col[*first] + *len * unit == col[j] => *len += 1,
                _ => runs.push((j, 1)),
            }
        }
        if cols < MIN_RUN * runs.len() {
            return None;
        }
        Some(Scatter { elem, cols, row, col, runs, paired, flush })
    }
}

/// Element `p` of a layout's buffer, as a float.
fn read(buf: &mut Buf, elem: Elem, p: usize) -> f32 {
    let at = buf.ptr();
    // SAFETY: `p` is within the buffer (`size` bytes of `elem`s).
    unsafe {
        match elem {
            Elem::Bf16 => widen(*at.cast::<u16>().add(p)),
            Elem::F32 | Elem::F32Rounded => *at.cast::<f32>().add(p),
        }
    }
}

/// One buffer of one weight's layout that the optimizer's pass writes the weight's next
/// version into, block by block ([`Sink::write`]); the blocks of one step write disjoint
/// elements, from any threads. No layer of the network reads its weights between
/// [`KeptWeights::step`] and [`Step::done`] (the learner's update runs them in turn).
pub struct Sink {
    entry: Arc<Mutex<Laid>>,
    slot: usize,
    at: *mut u8,
    scatter: Arc<Scatter>,
}

// SAFETY: `at` points into a buffer `entry` keeps (unread until the step is done); writes
// through it go to the places of distinct elements.
unsafe impl Send for Sink {}
unsafe impl Sync for Sink {}

impl Sink {
    /// Elements `first..` of the parameter (`values`) into their places.
    pub fn write(&self, first: usize, values: &[f32]) {
        let s = &*self.scatter;
        let (end, cols) = (first + values.len(), s.cols);
        let mut e = first;
        while e < end {
            let (i, j0) = (e / cols, e % cols);
            let v = &values[e - first..];
            if s.paired && i.is_multiple_of(2) && j0 == 0 && e + 2 * cols <= end {
                self.pair(s.row[i], &v[..cols], &v[cols..2 * cols]);
                e += 2 * cols;
                continue;
            }
            let j1 = cols.min(j0 + end - e);
            let v = &v[..j1 - j0];
            if s.paired {
                // One by one: a pair of rows cut by the block's edge.
                for (j, &x) in (j0..j1).zip(v) {
                    self.one(s.row[i] + s.col[j], x);
                }
            } else {
                for &(first, len) in &s.runs {
                    let (a, b) = (first.max(j0), (first + len).min(j1));
                    if a < b {
                        self.run(s.row[i] + s.col[a], &v[a - j0..b - j0]);
                    }
                }
            }
            e += j1 - j0;
        }
    }

    /// Consecutive places from `place` on.
    fn run(&self, place: usize, v: &[f32]) {
        let flush = self.scatter.flush;
        // SAFETY: the scatter's places of this block's elements, within the buffer and
        // written by no other block.
        unsafe {
            match self.scatter.elem {
                Elem::Bf16 => {
                    let at = self.at.cast::<u16>().add(place);
                    bf16_run(std::slice::from_raw_parts_mut(at, v.len()), v, flush);
                }
                Elem::F32 => {
                    let at = self.at.cast::<f32>().add(place);
                    std::slice::from_raw_parts_mut(at, v.len()).copy_from_slice(v);
                }
                Elem::F32Rounded => {
                    let at = self.at.cast::<f32>().add(place);
                    rounded_run(std::slice::from_raw_parts_mut(at, v.len()), v, flush);
                }
            }
        }
    }

    /// One value into its place (no vector code to dispatch to).
    #[inline]
    fn one(&self, place: usize, x: f32) {
        let x = if self.scatter.flush { flushed(x) } else { x };
        // SAFETY: as in `run`.
        unsafe {
            match self.scatter.elem {
                Elem::Bf16 => *self.at.cast::<u16>().add(place) = bf16(x),
                Elem::F32 => *self.at.cast::<f32>().add(place) = x,
                Elem::F32Rounded => *self.at.cast::<f32>().add(place) = widen(bf16(x)),
            }
        }
    }

    /// Rows `a` and `b` (a pair starting at `row`) as words of their bfloat16 values.
    fn pair(&self, row: usize, a: &[f32], b: &[f32]) {
        let s = &*self.scatter;
        for &(first, len) in &s.runs {
            // SAFETY: as in `run`; `row + col` is even (a pair's first place).
            let out = unsafe {
                let at = self.at.cast::<u16>().add(row + s.col[first]).cast::<u32>();
                std::slice::from_raw_parts_mut(at, len)
            };
            let (a, b) = (&a[first..first + len], &b[first..first + len]);
            bf16_pairs(out, a, b, s.flush);
        }
    }
}

multiversion! {
    fn bf16_run(out: &mut [u16], v: &[f32], flush: bool) {
        if flush {
            out.iter_mut().zip(v).for_each(|(o, &x)| *o = bf16(flushed(x)));
        } else {
            out.iter_mut().zip(v).for_each(|(o, &x)| *o = bf16(x));
        }
    }
}

multiversion! {
    fn rounded_run(out: &mut [f32], v: &[f32], flush: bool) {
        if flush {
            out.iter_mut().zip(v).for_each(|(o, &x)| *o = widen(bf16(flushed(x))));
        } else {
            out.iter_mut().zip(v).for_each(|(o, &x)| *o = widen(bf16(x)));
        }
    }
}

multiversion! {
    /// Words of `a`'s and `b`'s bfloat16 values side by side (`a` in the low half).
    fn bf16_pairs(out: &mut [u32], a: &[f32], b: &[f32], flush: bool) {
        let word = |x: f32, y: f32| u32::from(bf16(x)) | u32::from(bf16(y)) << 16;
        let out = out.iter_mut().zip(a).zip(b);
        if flush {
            out.for_each(|((o, &x), &y)| *o = word(flushed(x), flushed(y)));
        } else {
            out.for_each(|((o, &x), &y)| *o = word(x, y));
        }
    }
}

/// `x`, or zero (its sign kept) where it is subnormal.
#[inline(always)]
fn flushed(x: f32) -> f32 {
    if x.abs() >= f32::MIN_POSITIVE { x } else { f32::from_bits(x.to_bits() & 0x8000_0000) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::onednn::Onednn;
    use crate::model::onednn::primitives::{InputGradient, Layer, Output, Weights, input};
    use crate::model::params::{HostTensor, NamedParams};

    fn params(shape: &[usize], seed: usize) -> NamedParams {
        let n: usize = shape.iter().product();
        let data = (0..n).map(|i| ((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.0 - 1.0);
        let t = HostTensor { shape: shape.to_vec(), data: data.collect() };
        NamedParams::from([("w".to_string(), t)])
    }

    /// The head's layer's forward on weights the pass wrote, in blocks (some cutting a pair of
    /// rows), gives the bits of the same weights reordered by oneDNN; a convolution's weights
    /// (elements scattered one by one) are left to the reorder.
    #[test]
    fn weights_written_in_place_are_the_reorders() {
        let Ok(dnnl) = Onednn::get() else {
            return; // no oneDNN to compare with
        };
        for compute in [Compute::F32, Compute::Bf16Emulated, Compute::Bf16] {
            if compute == Compute::Bf16 && !dnnl.has_bf16() {
                continue; // no bfloat16 kernels on this CPU
            }
            let (n, ic, oc) = (4, 96, 48);
            let kept = Arc::new(KeptWeights::default());
            let kinds = (compute, Output::Linear, InputGradient::F32);
            let fc = Layer::inner_product(n, (ic, oc), kinds, &kept).unwrap();
            let x: Vec<f32> = (0..n * ic).map(|i| (i % 17) as f32 / 8.0 - 1.0).collect();
            let bias = vec![0.5f32; oc];
            let forward = |p: &NamedParams, version| {
                let mut y = vec![0.0f32; n * oc];
                let w = Weights { params: p, version };
                fc.forward(&input(&x, compute.precision()), w.weight("w"), &bias, &mut y).unwrap();
                y
            };
            forward(&params(&[ic, oc], 1), Some(1));
            let step = kept.step(["w"], |_| true, (1, None));
            let sinks = &step.copies.online["w"];
            assert_eq!(
                sinks.len(),
                1,
                "{}: the inner product's weights written in place",
                compute.name()
            );
            let s = &sinks[0].scatter;
            eprintln!("{}: {} runs, rows paired: {}", compute.name(), s.runs.len(), s.paired);
            let next = params(&[ic, oc], 2);
            let values = &next["w"].data;
            for (k, block) in values.chunks(1000).enumerate() {
                sinks.iter().for_each(|s| s.write(k * 1000, block));
            }
            let (v, _) = step.done();
            assert!(
                kept.holds("w", v),
                "{}: the written buffer holds the new version (no reorder)",
                compute.name()
            );
            let (written, reordered) = (forward(&next, Some(v)), forward(&next, None));
            assert!(written.iter().zip(&reordered).all(|(a, b)| a.to_bits() == b.to_bits()));
            assert_ne!(written, forward(&params(&[ic, oc], 1), None), "the new weights were read");

            let g = super::super::Geometry::new(32, 64, 4, 2, 0, 20);
            let kinds = (compute, Output::Relu, InputGradient::F32);
            let conv = Layer::conv(g, n, kinds, &kept).unwrap();
            let p = params(&[64, 32, 4, 4], 3);
            let mut y = vec![0.0f32; n * 64 * 9 * 9];
            let x = vec![0.25f32; n * 32 * 20 * 20];
            let w = Weights { params: &p, version: Some(3) };
            conv.forward(&input(&x, compute.precision()), w.weight("w"), &[0.0; 64], &mut y)
                .unwrap();
            let step = kept.step(["w"], |_| true, (3, None));
            assert!(step.copies.online.is_empty(), "a convolution's weights left to the reorder");
        }
    }
}
