//! Image slices as quadrilaterals in the reference frame, and the slab between two
//! consecutive slices (paper section 2.2: rendering work is confined to that slab).

use crate::{Aabb, Vec3};

/// A planar image rectangle in the reference frame: corners in order
/// (i0,j0), (i1,j0), (i1,j1), (i0,j1) of the (clipped) pixel rectangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quad {
    /// The four corners, mm, reference frame.
    pub corners: [Vec3; 4],
}

impl Quad {
    /// Unit normal of the plane (by the right-hand rule on the corner order).
    pub fn normal(&self) -> Vec3 {
        let [a, b, _, d] = self.corners;
        (b - a).cross(d - a).normalized()
    }

    /// Centre of the quad.
    pub fn centre(&self) -> Vec3 {
        let s = self.corners.iter().fold(Vec3::ZERO, |acc, &c| acc + c);
        s * 0.25
    }

    /// Bounding box.
    pub fn bounds(&self) -> Aabb {
        Aabb::from_points(self.corners)
    }
}

/// The region swept between the previous and the current slice: the polyhedron whose
/// vertices are both quads' corners, with side faces joining corresponding edges. When the
/// slices cross, the polyhedron is not convex; `is_convex` reports it so the renderer can
/// split it (paper figure 6b). With no previous slice, `prev == curr` (a flat slab).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slab {
    /// The earlier slice.
    pub prev: Quad,
    /// The newest slice.
    pub curr: Quad,
}

impl Slab {
    /// Bounding box of all eight vertices.
    pub fn bounds(&self) -> Aabb {
        self.prev.bounds().union(&self.curr.bounds())
    }

    /// True when the two slices do not cross: all corners of each quad lie on one side
    /// (or on) the other's plane, so the hull of the eight corners is the slab.
    pub fn is_convex(&self) -> bool {
        let side = |q: &Quad, of: &Quad| {
            let n = of.normal();
            let o = of.corners[0];
            let d: Vec<f64> = q.corners.iter().map(|&c| (c - o).dot(n)).collect();
            let eps = 1e-9;
            d.iter().all(|&x| x >= -eps) || d.iter().all(|&x| x <= eps)
        };
        side(&self.prev, &self.curr) && side(&self.curr, &self.prev)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad(z0: f64, z1: f64) -> Quad {
        Quad {
            corners: [
                Vec3::new(0.0, 0.0, z0),
                Vec3::new(10.0, 0.0, z0),
                Vec3::new(10.0, 10.0, z1),
                Vec3::new(0.0, 10.0, z1),
            ],
        }
    }

    #[test]
    fn parallel_slab_is_convex_crossing_is_not() {
        let s = Slab { prev: quad(0.0, 0.0), curr: quad(2.0, 2.0) };
        assert!(s.is_convex());
        assert_eq!(s.bounds().max.z, 2.0);
        let crossing = Slab { prev: quad(0.0, 0.0), curr: quad(-2.0, 2.0) };
        assert!(!crossing.is_convex());
        assert!((s.curr.normal().z.abs() - 1.0).abs() < 1e-12);
    }
}
