//! A grid plane's voxels blended over its normal axis once, for a full reslice: every row
//! of such a plane shares the normal coordinate, so the blend over that axis is the same
//! image for all of them, and each row then reads two of its rows (contiguous) instead of
//! four strided runs of the volume. The rows blend in the same order and with the same
//! `f32` operations whether they read this image or the volume (what a live update does),
//! so both give the same bits.

use std::ops::RangeInclusive;

use rayon::prelude::*;

/// The blend over the normal axis of the voxels `u` x `v` (grid axes `u_axis`, `v_axis`)
/// between the normal's voxels `cell`.
pub(super) struct NormalBlend {
    /// The normal's lower and upper voxel and the upper's weight it was blended at.
    pub cell: (usize, usize, f32),
    /// The voxels along the row axis it holds, from `u_lo`.
    pub u_lo: usize,
    u_len: usize,
    /// The voxels along the column axis it holds, from `v_lo`.
    v_lo: usize,
    v_len: usize,
    values: Vec<f32>,
}

impl NormalBlend {
    /// Blends `data` (a grid of `dims`, x fastest) over `normal` at `cell` for the voxels
    /// `u` along `u_axis` and `v` along `v_axis`, one row of `v` per task, into `values`
    /// (a buffer to reuse; see [`NormalBlend::into_values`]).
    pub fn new<T: Copy + Into<f32> + Sync>(
        mut values: Vec<f32>,
        data: &[T],
        dims: [usize; 3],
        (u_axis, v_axis, normal): (usize, usize, usize),
        cell: (usize, usize, f32),
        u: RangeInclusive<usize>,
        v: RangeInclusive<usize>,
    ) -> Option<Self> {
        let stride = [1, dims[0], dims[0] * dims[1]];
        let (u_lo, v_lo) = (*u.start(), *v.start());
        let (u_len, v_len) = (u.end().checked_sub(u_lo)? + 1, v.end().checked_sub(v_lo)? + 1);
        values.clear();
        values.try_reserve_exact(u_len * v_len).ok()?;
        values.resize(u_len * v_len, 0.0);
        let (b, n, f) = cell;
        let su = stride[u_axis];
        values.par_chunks_mut(u_len).enumerate().for_each(|(k, row)| {
            let base = (v_lo + k) * stride[v_axis] + u_lo * su;
            let (lo, hi) = (base + b * stride[normal], base + n * stride[normal]);
            let run = |at: usize| data[at..=at + (u_len - 1) * su].iter().step_by(su);
            for (out, (&a, &c)) in row.iter_mut().zip(run(lo).zip(run(hi))) {
                *out = lerp(a.into(), c.into(), f);
            }
        });
        Some(NormalBlend { cell, u_lo, u_len, v_lo, v_len, values })
    }

    /// Its buffer, for the next blend.
    pub fn into_values(self) -> Vec<f32> {
        self.values
    }

    /// Row `v` (a voxel along the column axis), voxels `u` of the row axis; `None` where
    /// the blend does not hold them.
    pub fn row(&self, v: usize, u: RangeInclusive<usize>) -> Option<&[f32]> {
        if v < self.v_lo || v >= self.v_lo + self.v_len || *u.start() < self.u_lo {
            return None;
        }
        let (a, b) = (u.start() - self.u_lo, u.end() - self.u_lo);
        if b >= self.u_len || a > b {
            return None;
        }
        let row = (v - self.v_lo) * self.u_len;
        Some(&self.values[row + a..=row + b])
    }
}

/// `a` to `c` by `t`, as every trilinear step of a grid plane takes it.
#[inline]
pub(super) fn lerp(a: f32, c: f32, t: f32) -> f32 {
    a + (c - a) * t
}
