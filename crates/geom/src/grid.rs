//! The regular voxel grid shared by reconstruction and rendering: an axis-aligned box in
//! the reference frame. Voxel (i, j, k) sits at `origin_mm + (i, j, k) * spacing_mm`
//! (MetaImage `Offset` = the first voxel's centre), x fastest in memory.

use crate::{Aabb, Mat4, Vec3, VoxelBox};

/// Largest grid we allocate, in voxels (2^31: 2 GiB of u8 plus its accumulators).
pub const MAX_VOXELS: u64 = 1 << 31;

/// Smallest voxel spacing accepted, mm (a nanometre: anything finer is a broken header).
pub const MIN_SPACING_MM: f64 = 1e-6;

/// Largest voxel spacing accepted, mm (a kilometre).
pub const MAX_SPACING_MM: f64 = 1e6;

/// Why a grid could not be made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("bad grid: {0}")]
pub struct GridError(pub String);

/// A regular grid of voxels in the reference frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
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
    pub fn new(origin_mm: Vec3, spacing_mm: Vec3, dims: [usize; 3]) -> Result<Self, GridError> {
        if !origin_mm.is_finite() {
            return Err(GridError(format!("origin {origin_mm:?} is not finite")));
        }
        let s = spacing_mm.to_array();
        if s.iter().any(|v| !(v.is_finite() && (MIN_SPACING_MM..=MAX_SPACING_MM).contains(v))) {
            return Err(GridError(format!(
                "spacing {s:?} mm must be finite and within {MIN_SPACING_MM:e}..{MAX_SPACING_MM:e} mm"
            )));
        }
        if dims.contains(&0) {
            return Err(GridError(format!("dims {dims:?} must all be at least 1")));
        }
        let n = dims.iter().try_fold(1u64, |n, &d| n.checked_mul(d as u64));
        match n {
            Some(n) if n <= MAX_VOXELS => Ok(Grid { origin_mm, spacing_mm, dims }),
            Some(n) => Err(GridError(format!("{dims:?} = {n} voxels exceeds the limit of {MAX_VOXELS}"))),
            None => Err(GridError(format!("{dims:?} overflows a 64-bit voxel count"))),
        }
    }

    /// A grid covering `bounds` at an isotropic `spacing_mm` (dims = round(extent /
    /// spacing) + 1 per axis, origin at `bounds.min`).
    pub fn covering(bounds: &Aabb, spacing_mm: f64) -> Result<Self, GridError> {
        if !(spacing_mm.is_finite() && spacing_mm > 0.0) {
            return Err(GridError(format!("spacing {spacing_mm} mm must be positive and finite")));
        }
        let mut dims = [0usize; 3];
        for (a, d) in dims.iter_mut().enumerate() {
            let n = ((bounds.max.get(a) - bounds.min.get(a)) / spacing_mm).round();
            if !(n.is_finite() && (0.0..4.0e9).contains(&n)) {
                return Err(GridError(format!("{n} voxels along axis {a} is out of range")));
            }
            *d = n as usize + 1;
        }
        Grid::new(bounds.min, Vec3::new(spacing_mm, spacing_mm, spacing_mm), dims)
    }

    /// This grid's box at an isotropic `spacing_mm` (from the same origin; the box grows to
    /// a whole number of voxels, so it covers at least what this grid covers).
    pub fn respaced(&self, spacing_mm: f64) -> Result<Self, GridError> {
        if !(spacing_mm.is_finite() && spacing_mm > 0.0) {
            return Err(GridError(format!("spacing {spacing_mm} mm must be positive and finite")));
        }
        let dims = [0, 1, 2].map(|a| {
            let extent_mm = (self.dims[a].max(1) - 1) as f64 * self.spacing_mm.get(a);
            (extent_mm / spacing_mm).ceil() as usize + 1
        });
        Grid::new(self.origin_mm, Vec3::new(spacing_mm, spacing_mm, spacing_mm), dims)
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

    /// The box spanned by the voxel centres (where trilinear sampling is defined), mm.
    pub fn bounds(&self) -> Aabb {
        let max = self.voxel_centre(self.dims[0].max(1) - 1, self.dims[1].max(1) - 1, self.dims[2].max(1) - 1);
        Aabb { min: self.origin_mm, max }
    }

    /// Smallest spacing, mm.
    pub fn min_spacing_mm(&self) -> f64 {
        self.spacing_mm.x.min(self.spacing_mm.y).min(self.spacing_mm.z)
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_and_huge_grids() {
        let g = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [1, 1, 1]).expect("1 voxel");
        assert_eq!(g.voxel_count(), 1);
        assert_eq!(g.bounds(), Aabb { min: Vec3::ZERO, max: Vec3::ZERO });
        let e = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [1 << 21, 1 << 21, 1 << 21]).unwrap_err();
        assert!(e.to_string().contains("exceeds"), "{e}");
        let e = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [usize::MAX, usize::MAX, 2]).unwrap_err();
        assert!(e.to_string().contains("overflows"), "{e}");
        assert!(Grid::new(Vec3::ZERO, Vec3::new(0.0, 1.0, 1.0), [2, 2, 2]).is_err());
        assert!(Grid::new(Vec3::new(f64::NAN, 0.0, 0.0), Vec3::new(1.0, 1.0, 1.0), [2, 2, 2]).is_err());
    }

    #[test]
    fn bounds_span_the_voxel_centres() {
        let g = Grid::new(Vec3::new(-1.5, 2.0, 3.0), Vec3::new(0.5, 0.5, 2.0), [5, 4, 3]).expect("grid");
        assert_eq!(g.bounds(), Aabb { min: Vec3::new(-1.5, 2.0, 3.0), max: Vec3::new(0.5, 3.5, 7.0) });
        assert_eq!(g.min_spacing_mm(), 0.5);
    }

    #[test]
    fn covering_a_box() {
        let b = Aabb { min: Vec3::new(0.0, 0.0, 0.0), max: Vec3::new(10.0, 4.6, 0.2) };
        let g = Grid::covering(&b, 1.0).expect("grid");
        assert_eq!(g.dims, [11, 6, 1]);
        assert!(Grid::covering(&b, 0.0).is_err());
        assert!(Grid::covering(&b, f64::NAN).is_err());
    }

    #[test]
    fn respacing_keeps_the_box() {
        let g = Grid::new(Vec3::new(-10.0, 5.0, 2.0), Vec3::new(1.0, 1.0, 1.0), [101, 51, 31]).expect("grid");
        let c = g.respaced(2.0).expect("coarser");
        assert_eq!(c.dims, [51, 26, 16]);
        assert_eq!(c.origin_mm, g.origin_mm);
        let f = g.respaced(0.75).expect("finer");
        // ceil(100 / 0.75) + 1 = 135: the box grows to a whole number of voxels.
        assert_eq!(f.dims, [135, 68, 41]);
        assert!(g.respaced(1e-4).is_err(), "an absurd grid is refused, not allocated");
        assert!(g.respaced(0.0).is_err() && g.respaced(f64::NAN).is_err());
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
