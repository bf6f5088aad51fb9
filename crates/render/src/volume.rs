//! A read-only view of a scalar volume in the reference frame, as the renderer sees it:
//! the shared [`Grid`] geometry and the samples.

use geom::Grid;

/// Voxel samples.
#[derive(Clone, Copy, Debug)]
pub enum Scalars<'a> {
    /// 8-bit.
    U8(&'a [u8]),
    /// 32-bit float.
    F32(&'a [f32]),
}

/// A scalar volume: voxel (i, j, k) at `grid.origin_mm + (i, j, k) * grid.spacing_mm`, x
/// fastest.
#[derive(Clone, Copy, Debug)]
pub struct VolumeView<'a> {
    /// Where the voxels are.
    pub grid: Grid,
    /// Samples, `grid.voxel_count()` of them.
    pub data: Scalars<'a>,
}

impl VolumeView<'_> {
    /// Value of voxel (i, j, k) as f32.
    #[inline]
    pub fn value(&self, i: usize, j: usize, k: usize) -> f32 {
        let o = self.grid.index(i, j, k);
        match self.data {
            Scalars::U8(d) => d[o] as f32,
            Scalars::F32(d) => d[o],
        }
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.grid.voxel_count()
    }

    /// True when there are no voxels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
