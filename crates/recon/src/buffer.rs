//! The reconstruction buffer (paper figure 5): voxel values in the reference frame, PLUS's
//! u16 accumulator (also our hit counter, hence coverage), and for the paper's kernels a
//! weighted sum, a weight accumulator for normalisation and an age buffer (frame number
//! of the last write) that drives the update policies.

use geom::{Slab, VoxelBox};

use crate::{Grid, ReconError, Sample};

/// What an insert touched, for the renderer: only this needs re-shading and re-sampling.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DirtyRegion {
    /// Voxels whose values may have changed.
    pub voxels: VoxelBox,
    /// The slab between the previous and the current slice (reference mm).
    pub slab: Slab,
    /// Every changed voxel centre lies within this distance (mm) of the convex hull of the
    /// slab's corners: the method's reach (kernel half-size, interpolation cell).
    pub reach_mm: f64,
}

/// Voxels reached by at least one frame versus all voxels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Coverage {
    /// Voxels some frame reached.
    pub reached: u64,
    /// All voxels.
    pub total: u64,
}

impl Coverage {
    /// Reached fraction, 0..1.
    pub fn fraction(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.reached as f64 / self.total as f64
        }
    }
}

/// Voxel storage for one grid.
#[derive(Clone, Debug)]
pub struct ReconBuffer<T> {
    /// The grid.
    pub grid: Grid,
    /// Voxel values, x fastest.
    pub values: Vec<T>,
    /// PLUS accumulator: 256 per full-weight pixel, saturating at 65535; 0 = never reached.
    pub acc: Vec<u16>,
    /// Paper kernels: sum of weight * value (empty until a kernel method runs).
    pub sum: Vec<f32>,
    /// Paper kernels: sum of weights.
    pub weight: Vec<f32>,
    /// Paper kernels: 1 + number of the last frame that wrote the voxel; 0 = never.
    pub age: Vec<u32>,
}

impl<T: Sample> ReconBuffer<T> {
    /// A zeroed buffer.
    pub fn new(grid: Grid) -> Result<Self, ReconError> {
        let n = grid.voxel_count();
        // Values and PLUS's accumulator now; the kernels' sum, weight and age on first use.
        let bytes = n as u64 * (std::mem::size_of::<T>() as u64 + 2 + 4 + 4 + 4);
        geom::check_budget(format!("a {:?} voxel grid", grid.dims), bytes)
            .map_err(|e| ReconError::BadGrid(e.to_string()))?;
        Ok(ReconBuffer {
            grid,
            values: filled(n, T::default())?,
            acc: filled(n, 0)?,
            sum: Vec::new(),
            weight: Vec::new(),
            age: Vec::new(),
        })
    }

    /// Allocates the kernel accumulators (the kernel methods' reconstructors do at
    /// creation). They are written, not calloc'ed: a calloc'ed page is the shared zero
    /// page until its first write, and the kernels read a voxel before they write it, so
    /// each page would fault twice during the sweep, the second time copying and flushing
    /// every core's TLB (measured at W2: 16% of the worker's time in `do_wp_page`).
    pub(crate) fn ensure_kernel_buffers(&mut self) -> Result<(), ReconError> {
        let n = self.grid.voxel_count();
        if self.sum.len() != n {
            self.sum = filled(n, 0.0)?;
            self.weight = filled(n, 0.0)?;
            self.age = filled(n, 0)?;
        }
        Ok(())
    }

    /// Clears everything (the grid stays).
    pub fn reset(&mut self) {
        self.values.fill(T::default());
        self.acc.fill(0);
        self.sum.fill(0.0);
        self.weight.fill(0.0);
        self.age.fill(0);
    }

    /// How many voxels some frame reached.
    pub fn coverage(&self) -> Coverage {
        let reached = self.acc.iter().filter(|&&a| a != 0).count() as u64;
        Coverage { reached, total: self.acc.len() as u64 }
    }

    /// True when no frame reached voxel (i, j, k).
    pub fn is_hole(&self, i: usize, j: usize, k: usize) -> bool {
        self.acc[self.grid.index(i, j, k)] == 0
    }
}

/// The age-buffer tag of frame `number`: number + 1 (0 means never written), saturating at
/// `u32::MAX` (the buffer keeps 4 bytes a voxel; that is 4.5 years of frames at 30/s).
pub(crate) fn age_tag(number: u64) -> u32 {
    u32::try_from(number.saturating_add(1)).unwrap_or(u32::MAX)
}

/// `n` copies of `v`, or an error when the memory cannot be had (instead of an abort).
fn filled<V: Clone>(n: usize, v: V) -> Result<Vec<V>, ReconError> {
    let mut out = Vec::new();
    out.try_reserve_exact(n).map_err(|e| {
        ReconError::BadGrid(format!("{n} voxels of {} bytes could not be allocated: {e}", std::mem::size_of::<V>()))
    })?;
    out.resize(n, v);
    Ok(out)
}
