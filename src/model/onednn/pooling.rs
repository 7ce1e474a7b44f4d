//! Max-pooling on oneDNN (IMPALA's 3x3, stride 2, padding 1): forward keeping a workspace of
//! where each maximum came from, and the backward that routes each gradient there. Float32
//! and channels-last, as the convolutions' outputs it reads. Padding is never a maximum
//! (oneDNN skips it, as Burn pads with minus infinity); among equal values the first in the
//! window wins, as in Burn's, and tests/onednn.rs holds the two equal.

use std::sync::Mutex;

use super::ffi;
use super::library::check;
use super::primitives::{Buf, Md, Pd, Prim, api, dnnl, exec, md, prim, query, size_of};

/// One max-pooling's two primitives for one batch size.
pub(super) struct MaxPool {
    src: Md,
    dst: Md,
    workspace: Md,
    fwd: Prim,
    bwd: Prim,
    /// Workspaces given back after a pass, for the next.
    spare: Mutex<Vec<Workspace>>,
}

/// Where a forward pass's maxima came from, for its backward.
pub(super) struct Workspace(Buf);

impl MaxPool {
    /// A `k`x`k` pooling, stride `stride`, padding `pad` on every side, of `n` samples of `c`
    /// channels from `side_in` to `side_out`.
    pub fn new(
        n: usize,
        c: usize,
        (side_in, side_out): (usize, usize),
        (k, stride, pad): (usize, usize, usize),
    ) -> Result<Self, String> {
        let src = md(&[n, c, side_in, side_in], ffi::F32, ffi::TAG_ACDB)?;
        let dst = md(&[n, c, side_out, side_out], ffi::F32, ffi::TAG_ACDB)?;
        // The right padding that makes the output `side_out` (oneDNN checks the sum).
        let pad_r = ((side_out - 1) * stride + k) as i64 - (side_in + pad) as i64;
        let (strides, kernel, dilation) = ([stride as i64; 2], [k as i64; 2], [0i64; 2]);
        let (pad_l, pad_r) = ([pad as i64; 2], [pad_r; 2]);
        let (e, null) = (dnnl().engine, std::ptr::null_mut());
        let (mut f, mut b) = (null, null);
        // SAFETY: valid descriptors and engine, 2-d strides, kernel, dilation and paddings;
        // no attributes.
        unsafe {
            let a = api();
            check(
                (a.pooling_forward_primitive_desc_create)(
                    &mut f,
                    e,
                    ffi::FORWARD_TRAINING,
                    ffi::POOLING_MAX,
                    src.0,
                    dst.0,
                    strides.as_ptr(),
                    kernel.as_ptr(),
                    dilation.as_ptr(),
                    pad_l.as_ptr(),
                    pad_r.as_ptr(),
                    null,
                ),
                "pooling_forward_primitive_desc_create",
            )?;
            let f = Pd(f);
            check(
                (a.pooling_backward_primitive_desc_create)(
                    &mut b,
                    e,
                    ffi::POOLING_MAX,
                    src.0,
                    dst.0,
                    strides.as_ptr(),
                    kernel.as_ptr(),
                    dilation.as_ptr(),
                    pad_l.as_ptr(),
                    pad_r.as_ptr(),
                    f.0,
                    null,
                ),
                "pooling_backward_primitive_desc_create",
            )?;
            let b = Pd(b);
            let workspace = query(&f, ffi::QUERY_WORKSPACE_MD)?;
            let what = format!("the {k}x{k} max-pooling of {n} {side_in}x{side_in}x{c} inputs");
            let fwd = prim(&f, &format!("{what}, forward"))?;
            let (bwd, spare) = (prim(&b, &format!("{what}, backward"))?, Mutex::new(Vec::new()));
            Ok(MaxPool { src, dst, workspace, fwd, bwd, spare })
        }
    }

    /// A workspace for [`MaxPool::forward`] to fill: one given back, or a new one.
    pub fn workspace(&self) -> Workspace {
        let spare = self.spare.lock().unwrap_or_else(|e| e.into_inner()).pop();
        spare.unwrap_or_else(|| Workspace(Buf::new(size_of(&self.workspace))))
    }

    /// Keeps `ws` for a later pass.
    pub fn give_back(&self, ws: Workspace) {
        self.spare.lock().unwrap_or_else(|e| e.into_inner()).push(ws);
    }

    /// `y` = the maxima of `x`; `ws` records where each came from.
    pub fn forward(&self, x: &[f32], y: &mut [f32], ws: &mut Workspace) -> Result<(), String> {
        exec(
            &self.fwd,
            &[
                (ffi::ARG_SRC, &self.src, x.as_ptr() as *mut _),
                (ffi::ARG_DST, &self.dst, y.as_mut_ptr().cast()),
                (ffi::ARG_WORKSPACE, &self.workspace, ws.0.ptr()),
            ],
        )
    }

    /// The input gradient `dx` of the output gradient `dy`, each to where its maximum was.
    pub fn backward(&self, dy: &[f32], ws: &mut Workspace, dx: &mut [f32]) -> Result<(), String> {
        exec(
            &self.bwd,
            &[
                (ffi::ARG_DIFF_DST, &self.dst, dy.as_ptr() as *mut _),
                (ffi::ARG_WORKSPACE, &self.workspace, ws.0.ptr()),
                (ffi::ARG_DIFF_SRC, &self.src, dx.as_mut_ptr().cast()),
            ],
        )
    }
}
