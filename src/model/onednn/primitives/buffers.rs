//! Where the layers' data lives: 64-byte aligned buffers, outputs a primitive writes whole,
//! one set of primitives per batch size, and buffers kept across passes.

use std::collections::HashMap;
use std::ffi::c_void;
use std::sync::{Arc, Mutex};

/// Bytes aligned to 64 (oneDNN's blocked weight formats are read with aligned loads).
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Line([u8; 64]);

pub struct Buf(Vec<Line>);
impl Buf {
    pub fn new(bytes: usize) -> Self {
        Buf(vec![Line([0; 64]); bytes.div_ceil(64)])
    }
    pub fn ptr(&mut self) -> *mut c_void {
        self.0.as_mut_ptr().cast()
    }

    /// Its first `len` floats.
    pub(super) fn floats(&mut self, len: usize) -> &mut [f32] {
        assert!(len * 4 <= self.0.len() * 64, "{len} floats in a buffer of {} lines", self.0.len());
        // SAFETY: in bounds (above); 64-byte lines are aligned for f32, any bits are a float.
        unsafe { std::slice::from_raw_parts_mut(self.ptr().cast(), len) }
    }
}

/// `len` floats that `fill` has a oneDNN primitive write whole (an output it fills, such as
/// a gradient), not zeroed first: the head's weight gradient is 6.4 MB an update.
pub fn written_whole(
    len: usize,
    fill: impl FnOnce(*mut c_void) -> Result<(), String>,
) -> Result<Vec<f32>, String> {
    let mut v = Vec::<f32>::with_capacity(len);
    fill(v.as_mut_ptr().cast())?;
    // SAFETY: `fill` returned Ok, so the primitive wrote all `len` floats of the allocation.
    unsafe { v.set_len(len) };
    Ok(v)
}

/// The entry of `cache` for batch size `n`, built on first use: oneDNN compiles a kernel per
/// batch size, so a network keeps one set of primitives for each.
pub fn per_batch<T>(
    cache: &Mutex<HashMap<usize, Arc<T>>>,
    n: usize,
    build: impl FnOnce() -> Result<T, String>,
) -> Result<Arc<T>, String> {
    let mut cache = cache.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(l) = cache.get(&n) {
        return Ok(l.clone());
    }
    let l = Arc::new(build()?);
    cache.insert(n, l.clone());
    Ok(l)
}

/// Buffers (of floats, or of their bfloat16 copies) kept across passes by length. A pass of
/// the IMPALA network at batch 128 makes tens of MB of activations; fresh ones cost a zeroing
/// or the kernel's page faults at every pass. What [`Spare::take`] gives holds an earlier
/// pass's values: for outputs written whole.
pub struct Spare<T>(Mutex<HashMap<usize, Vec<Vec<T>>>>);

impl<T> Default for Spare<T> {
    fn default() -> Self {
        Spare(Mutex::default())
    }
}

impl<T: Clone + Default> Spare<T> {
    pub fn take(&self, len: usize) -> Vec<T> {
        let mut spare = self.0.lock().unwrap_or_else(|e| e.into_inner());
        spare.get_mut(&len).and_then(Vec::pop).unwrap_or_else(|| vec![T::default(); len])
    }

    pub fn give(&self, buffers: impl IntoIterator<Item = Vec<T>>) {
        let mut spare = self.0.lock().unwrap_or_else(|e| e.into_inner());
        // Empty ones (a float32 pass's absent bfloat16 copies) are nothing to keep.
        for b in buffers.into_iter().filter(|b| !b.is_empty()) {
            spare.entry(b.len()).or_default().push(b);
        }
    }
}
