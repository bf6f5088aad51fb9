//! The reconstruction grid: an axis-aligned box in the reference frame. Voxel (i, j, k)
//! sits at `origin + (i, j, k) * spacing` (MetaImage `Offset` = first voxel's centre).
//! Also PLUS's rule for the output extent from the frames' clipped corners.

use geom::{Mat4, Vec3, VoxelBox};

use crate::ReconError;

/// Largest grid we allocate, in voxels (2^31: 2 GiB of u8 plus its accumulators).
pub const MAX_VOXELS: u64 = 1 << 31;

/// A regular grid of voxels in the reference frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    /// Centre of voxel (0, 0, 0), mm.
    pub origin_mm: Vec3,
    /// Voxel spacing, mm (all positive).
    pub spacing_mm: Vec3,
    /// Voxels per axis (all >= 1).
    pub dims: [usize; 3],
}

impl Grid {
    /// A grid, checked: positive finite spacing, finite origin, 1 <= dims, and at most
    /// [`MAX_VOXELS`] voxels (sizes are multiplied without overflow).
    pub fn new(origin_mm: Vec3, spacing_mm: Vec3, dims: [usize; 3]) -> Result<Self, ReconError> {
        if !origin_mm.is_finite() {
            return Err(ReconError::BadGrid(format!("origin {origin_mm:?} is not finite")));
        }
        let s = spacing_mm.to_array();
        if s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(ReconError::BadGrid(format!("spacing {s:?} must be positive and finite")));
        }
        if dims.contains(&0) {
            return Err(ReconError::BadGrid(format!("dims {dims:?} must all be at least 1")));
        }
        let n = dims.iter().try_fold(1u64, |n, &d| n.checked_mul(d as u64));
        match n {
            Some(n) if n <= MAX_VOXELS => Ok(Grid { origin_mm, spacing_mm, dims }),
            Some(n) => Err(ReconError::BadGrid(format!("{dims:?} = {n} voxels exceeds the limit of {MAX_VOXELS}"))),
            None => Err(ReconError::BadGrid(format!("{dims:?} overflows a 64-bit voxel count"))),
        }
    }

    /// Total voxels.
    pub fn voxel_count(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Linear index of voxel (i, j, k), x fastest.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.dims[1] + j) * self.dims[0] + i
    }

    /// Voxel indices (continuous) from reference mm: `voxel_from_reference`.
    pub fn voxel_from_reference(&self) -> Mat4 {
        let s = self.spacing_mm;
        let o = self.origin_mm;
        Mat4::from_row_major([
            1.0 / s.x,
            0.0,
            0.0,
            -o.x / s.x,
            0.0,
            1.0 / s.y,
            0.0,
            -o.y / s.y,
            0.0,
            0.0,
            1.0 / s.z,
            -o.z / s.z,
            0.0,
            0.0,
            0.0,
            1.0,
        ])
    }

    /// Reference mm of voxel (continuous) indices: `reference_from_voxel`.
    pub fn reference_from_voxel(&self) -> Mat4 {
        Mat4::translation(self.origin_mm) * Mat4::scale(self.spacing_mm)
    }

    /// Centre of voxel (i, j, k), mm.
    pub fn voxel_centre(&self, i: usize, j: usize, k: usize) -> Vec3 {
        Vec3::new(
            self.origin_mm.x + i as f64 * self.spacing_mm.x,
            self.origin_mm.y + j as f64 * self.spacing_mm.y,
            self.origin_mm.z + k as f64 * self.spacing_mm.z,
        )
    }

    /// The voxels whose centres lie within `[min, max]` mm (possibly empty).
    pub fn voxels_within(&self, min: Vec3, max: Vec3) -> VoxelBox {
        let mut b = VoxelBox::EMPTY;
        for a in 0..3 {
            let lo = ((min.get(a) - self.origin_mm.get(a)) / self.spacing_mm.get(a)).ceil();
            let hi = ((max.get(a) - self.origin_mm.get(a)) / self.spacing_mm.get(a)).floor();
            // Clamp in f64 first so far-away poses cannot overflow the integer cast.
            let limit = self.dims[a] as f64;
            b.lo[a] = lo.clamp(-1.0, limit) as i64;
            b.hi[a] = hi.clamp(-1.0, limit) as i64;
        }
        b.intersect(&VoxelBox::whole(self.dims))
    }

    /// PLUS's output grid (IGSIO since 2024): origin = per-axis minimum of the points,
    /// extent = `round((max - min) / spacing)` rounded half away from zero, dims = extent + 1.
    pub fn plus_from_points(points: &[Vec3], spacing_mm: Vec3) -> Result<Self, ReconError> {
        if points.is_empty() {
            return Err(ReconError::BadGrid("no frame with a valid pose to take the extent from".into()));
        }
        let min = points.iter().fold(Vec3::new(f64::MAX, f64::MAX, f64::MAX), |m, &p| m.min(p));
        let max = points.iter().fold(Vec3::new(f64::MIN, f64::MIN, f64::MIN), |m, &p| m.max(p));
        let mut dims = [0usize; 3];
        for (a, d) in dims.iter_mut().enumerate() {
            let ext = ((max.get(a) - min.get(a)) / spacing_mm.get(a)).round();
            if !(ext.is_finite() && (0.0..4.0e9).contains(&ext)) {
                return Err(ReconError::BadGrid(format!("extent {ext} voxels along axis {a} is out of range")));
            }
            *d = ext as usize + 1;
        }
        Grid::new(min, spacing_mm, dims)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_and_huge_grids() {
        let g = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [1, 1, 1]).expect("1 voxel");
        assert_eq!(g.voxel_count(), 1);
        let e = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [1 << 21, 1 << 21, 1 << 21]).unwrap_err();
        assert!(e.to_string().contains("exceeds"), "{e}");
        let e = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [usize::MAX, usize::MAX, 2]).unwrap_err();
        assert!(e.to_string().contains("overflows"), "{e}");
        assert!(Grid::new(Vec3::ZERO, Vec3::new(0.0, 1.0, 1.0), [2, 2, 2]).is_err());
        assert!(Grid::new(Vec3::new(f64::NAN, 0.0, 0.0), Vec3::new(1.0, 1.0, 1.0), [2, 2, 2]).is_err());
    }

    #[test]
    fn plus_extent_rounds_half_away() {
        let pts = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(73.16, 52.655, 51.925)];
        let g = Grid::plus_from_points(&pts, Vec3::new(0.5, 0.5, 0.5)).expect("grid");
        // 146.32 -> 146, 105.31 -> 105, 103.85 -> 104 voxels of extent.
        assert_eq!(g.dims, [147, 106, 105]);
        assert_eq!(g.origin_mm, Vec3::ZERO);
    }

    #[test]
    fn voxels_within_far_away_is_empty() {
        let g = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [10, 10, 10]).expect("grid");
        assert!(g.voxels_within(Vec3::new(1e300, 0.0, 0.0), Vec3::new(f64::MAX, 5.0, 5.0)).is_empty());
        let b = g.voxels_within(Vec3::new(-5.0, 2.5, 3.0), Vec3::new(4.5, 2.6, 3.0));
        assert_eq!(b, VoxelBox { lo: [0, 3, 3], hi: [4, 2, 3] });
        assert!(b.is_empty());
    }
}
