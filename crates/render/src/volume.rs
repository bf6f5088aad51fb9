//! A read-only view of a scalar volume in the reference frame, as the renderer sees it.

use geom::{Aabb, Vec3};

/// Voxel samples.
#[derive(Clone, Copy, Debug)]
pub enum Scalars<'a> {
    /// 8-bit.
    U8(&'a [u8]),
    /// 32-bit float.
    F32(&'a [f32]),
}

/// A scalar volume: voxel (i, j, k) at `origin_mm + (i, j, k) * spacing_mm`, x fastest.
#[derive(Clone, Copy, Debug)]
pub struct VolumeView<'a> {
    /// Voxels per axis.
    pub dims: [usize; 3],
    /// Centre of voxel (0, 0, 0), mm.
    pub origin_mm: Vec3,
    /// Spacing, mm.
    pub spacing_mm: Vec3,
    /// Samples.
    pub data: Scalars<'a>,
}

impl VolumeView<'_> {
    /// Value of voxel (i, j, k) as f32.
    #[inline]
    pub fn value(&self, i: usize, j: usize, k: usize) -> f32 {
        let o = (k * self.dims[1] + j) * self.dims[0] + i;
        match self.data {
            Scalars::U8(d) => d[o] as f32,
            Scalars::F32(d) => d[o],
        }
    }

    /// The box spanned by the voxel centres (where trilinear sampling is defined).
    pub fn bounds(&self) -> Aabb {
        let max = Vec3::new(
            self.origin_mm.x + (self.dims[0] - 1) as f64 * self.spacing_mm.x,
            self.origin_mm.y + (self.dims[1] - 1) as f64 * self.spacing_mm.y,
            self.origin_mm.z + (self.dims[2] - 1) as f64 * self.spacing_mm.z,
        );
        Aabb { min: self.origin_mm, max }
    }

    /// Smallest spacing, mm.
    pub fn min_spacing(&self) -> f64 {
        self.spacing_mm.x.min(self.spacing_mm.y).min(self.spacing_mm.z)
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// True when there are no voxels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
