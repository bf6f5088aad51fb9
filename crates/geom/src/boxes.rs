//! Axis-aligned boxes: `Aabb` in millimetres (reference frame) and `VoxelBox`, an
//! inclusive range of voxel indices used for dirty regions.

use crate::Vec3;

/// An axis-aligned box in millimetres. Empty when any `min > max`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Minimum corner.
    pub min: Vec3,
    /// Maximum corner.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box (the identity of `union`).
    pub const EMPTY: Aabb = Aabb {
        min: Vec3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY),
        max: Vec3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY),
    };

    /// Smallest box holding all `points`.
    pub fn from_points(points: impl IntoIterator<Item = Vec3>) -> Self {
        points.into_iter().fold(Self::EMPTY, |b, p| b.including(p))
    }

    /// This box grown to include `p`.
    pub fn including(self, p: Vec3) -> Self {
        Aabb { min: self.min.min(p), max: self.max.max(p) }
    }

    /// True when the box holds no point.
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    /// Smallest box holding both.
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb { min: self.min.min(o.min), max: self.max.max(o.max) }
    }
}

/// An inclusive box of voxel indices `[lo, hi]` per axis. Empty when any `lo > hi`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct VoxelBox {
    /// First voxel index per axis.
    pub lo: [i64; 3],
    /// Last voxel index per axis (inclusive).
    pub hi: [i64; 3],
}

impl Default for VoxelBox {
    /// The empty box.
    fn default() -> Self {
        VoxelBox::EMPTY
    }
}

impl VoxelBox {
    /// The empty box (the identity of `union`).
    pub const EMPTY: VoxelBox = VoxelBox { lo: [i64::MAX; 3], hi: [i64::MIN; 3] };

    /// The whole grid of `dims` voxels.
    pub fn whole(dims: [usize; 3]) -> Self {
        VoxelBox { lo: [0; 3], hi: dims.map(|d| d as i64 - 1) }
    }

    /// True when the box holds no voxel.
    pub fn is_empty(&self) -> bool {
        (0..3).any(|a| self.lo[a] > self.hi[a])
    }

    /// Grows the box to include voxel `v`.
    pub fn include(&mut self, v: [i64; 3]) {
        for a in 0..3 {
            self.lo[a] = self.lo[a].min(v[a]);
            self.hi[a] = self.hi[a].max(v[a]);
        }
    }

    /// Smallest box holding both.
    pub fn union(&self, o: &VoxelBox) -> VoxelBox {
        VoxelBox { lo: [0, 1, 2].map(|a| self.lo[a].min(o.lo[a])), hi: [0, 1, 2].map(|a| self.hi[a].max(o.hi[a])) }
    }

    /// The overlap of both (possibly empty).
    pub fn intersect(&self, o: &VoxelBox) -> VoxelBox {
        VoxelBox { lo: [0, 1, 2].map(|a| self.lo[a].max(o.lo[a])), hi: [0, 1, 2].map(|a| self.hi[a].min(o.hi[a])) }
    }

    /// The box grown by `margin` voxels on every side, then clipped to `dims`.
    pub fn dilate_within(&self, margin: i64, dims: [usize; 3]) -> VoxelBox {
        if self.is_empty() {
            return *self;
        }
        VoxelBox { lo: self.lo.map(|l| l - margin), hi: self.hi.map(|h| h + margin) }.intersect(&VoxelBox::whole(dims))
    }

    /// Number of voxels, without overflow (saturates at `u64::MAX`).
    pub fn voxel_count(&self) -> u64 {
        if self.is_empty() {
            return 0;
        }
        (0..3).fold(1u64, |n, a| n.saturating_mul((self.hi[a] - self.lo[a] + 1) as u64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voxel_box_algebra() {
        let mut b = VoxelBox::EMPTY;
        assert!(b.is_empty());
        assert_eq!(b.voxel_count(), 0);
        b.include([1, 2, 3]);
        b.include([4, 0, 3]);
        assert_eq!(b, VoxelBox { lo: [1, 0, 3], hi: [4, 2, 3] });
        assert_eq!(b.voxel_count(), 12);
        let d = b.dilate_within(2, [5, 5, 5]);
        assert_eq!(d, VoxelBox { lo: [0, 0, 1], hi: [4, 4, 4] });
        let huge = VoxelBox::whole([1 << 40, 1 << 40, 1 << 40]);
        assert_eq!(huge.voxel_count(), u64::MAX);
    }

    #[test]
    fn aabb_from_points() {
        let b = Aabb::from_points([Vec3::new(1.0, -1.0, 0.0), Vec3::new(-2.0, 3.0, 0.5)]);
        assert_eq!(b.min, Vec3::new(-2.0, -1.0, 0.0));
        assert_eq!(b.max, Vec3::new(1.0, 3.0, 0.5));
        assert!(Aabb::EMPTY.is_empty());
    }
}
