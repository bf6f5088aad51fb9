//! Ray clipping to the region an update must resample (paper section 3.1): a convex
//! polyhedron (the hull of the slab's corners grown by the reconstruction reach and the
//! shading/trilinear margins, cut by the dirty box and the volume box). Two ways to get
//! each ray's interval: Cyrus-Beck (every ray against every plane) and the D-buffer
//! (scan-convert the polyhedron's closed faces into per-pixel sorted distance lists, with
//! distances by exact back-projection onto the face plane, paired by parity).
//!
//! Scan conversion is watertight: faces share exactly computed vertices (edge/plane
//! intersections are computed from canonically ordered endpoints) and pixel centres on an
//! edge belong to the face to the edge's left only when the edge is a top or left edge.

use geom::{Aabb, Slab, Vec3};

use crate::camera::{Camera, Ray};

mod dbuffer;
pub use dbuffer::{DBuffer, Within};

/// A half-space `n . x <= d` (n unit length).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Outward unit normal.
    pub n: Vec3,
    /// Offset.
    pub d: f64,
}

/// A convex region: the intersection of half-spaces.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvexRegion {
    /// The half-spaces.
    pub planes: Vec<Plane>,
}

fn box_planes(b: &Aabb) -> [Plane; 6] {
    let e = |x: f64, y: f64, z: f64| Vec3::new(x, y, z);
    [
        Plane { n: e(-1.0, 0.0, 0.0), d: -b.min.x },
        Plane { n: e(1.0, 0.0, 0.0), d: b.max.x },
        Plane { n: e(0.0, -1.0, 0.0), d: -b.min.y },
        Plane { n: e(0.0, 1.0, 0.0), d: b.max.y },
        Plane { n: e(0.0, 0.0, -1.0), d: -b.min.z },
        Plane { n: e(0.0, 0.0, 1.0), d: b.max.z },
    ]
}

/// Supporting planes of the convex hull of `points` (brute force over triples; 8 points).
pub fn hull_planes(points: &[Vec3]) -> Vec<Plane> {
    let scale = points.iter().fold(1.0f64, |m, p| m.max(p.x.abs()).max(p.y.abs()).max(p.z.abs()));
    let tol = 1e-9 * scale;
    let mut out: Vec<Plane> = Vec::new();
    let mut push = |pl: Plane| {
        if !out.iter().any(|q| (q.n - pl.n).length() < 1e-9 && (q.d - pl.d).abs() < tol * 10.0) {
            out.push(pl);
        }
    };
    for i in 0..points.len() {
        for j in i + 1..points.len() {
            for k in j + 1..points.len() {
                let n = (points[j] - points[i]).cross(points[k] - points[i]);
                if n.length() < 1e-12 * scale * scale {
                    continue;
                }
                let n = n.normalized();
                let d = n.dot(points[i]);
                let dist: Vec<f64> = points.iter().map(|p| n.dot(*p) - d).collect();
                let (lo, hi) = dist.iter().fold((0.0f64, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
                if hi <= tol {
                    push(Plane { n, d: d + hi });
                }
                if lo >= -tol {
                    push(Plane { n: -n, d: -(d + lo) });
                }
            }
        }
    }
    out
}

impl ConvexRegion {
    /// The region an update of `slab` must resample: the hull of its eight corners with
    /// every face pushed out by `margin_mm`, cut by `bounds` (dirty box and volume box).
    pub fn around_slab(slab: &Slab, margin_mm: f64, bounds: &Aabb) -> Self {
        let pts: Vec<Vec3> = slab.prev.corners.iter().chain(slab.curr.corners.iter()).copied().collect();
        let mut planes: Vec<Plane> =
            hull_planes(&pts).into_iter().map(|p| Plane { n: p.n, d: p.d + margin_mm }).collect();
        planes.extend(box_planes(bounds));
        ConvexRegion { planes }
    }

    /// The hull of `points` grown by `margin_mm`, cut by `bounds`.
    pub fn around_points(points: &[Vec3], margin_mm: f64, bounds: &Aabb) -> Self {
        let mut planes: Vec<Plane> =
            hull_planes(points).into_iter().map(|p| Plane { n: p.n, d: p.d + margin_mm }).collect();
        planes.extend(box_planes(bounds));
        ConvexRegion { planes }
    }

    /// A plain box.
    pub fn from_box(b: &Aabb) -> Self {
        ConvexRegion { planes: box_planes(b).to_vec() }
    }

    /// Cyrus-Beck: the parameter interval of `ray` inside the region, clamped to t >= 0.
    /// A ray lying exactly in a face plane is on the boundary; with `camera` given it
    /// counts as inside exactly when the D-buffer's tie rule would cover its pixel (the
    /// face's outward normal points right, or straight down, on screen), so both agree.
    pub fn cyrus_beck(&self, ray: &Ray, camera: Option<&Camera>) -> Option<(f64, f64)> {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        let mut on_boundary: Vec<Vec3> = Vec::new();
        for p in &self.planes {
            let denom = p.n.dot(ray.dir);
            let num = p.d - p.n.dot(ray.origin);
            if denom == 0.0 {
                if num < 0.0 {
                    return None;
                }
                if num == 0.0 {
                    on_boundary.push(p.n);
                }
            } else {
                let t = num / denom;
                if denom > 0.0 {
                    t1 = t1.min(t);
                } else {
                    t0 = t0.max(t);
                }
            }
            if t0 > t1 {
                return None;
            }
        }
        if let (Some(cam), false) = (camera, on_boundary.is_empty()) {
            let mid = ray.at(if t1.is_finite() { 0.5 * (t0 + t1) } else { t0 + 1.0 });
            let base = cam.project(mid)?;
            for n in on_boundary {
                let scale = (mid - ray.origin).length().max(1.0) * 1e-6;
                let (x, y) = cam.project(mid + n * scale)?;
                let (dx, dy) = (x - base.0, y - base.1);
                let tol = 1e-9 * (dx.abs() + dy.abs());
                let right = dx > tol;
                let down = dx.abs() <= tol && dy > 0.0;
                if !(right || down) {
                    return None;
                }
            }
        }
        Some((t0, t1))
    }

    /// The region's closed boundary: one convex polygon per non-empty face, each with the
    /// index of its plane. Built by clipping the box of the region's last six planes by
    /// every other plane and closing each cut with a cap polygon.
    pub fn faces(&self) -> Vec<(usize, Vec<Vec3>)> {
        let np = self.planes.len();
        if np < 6 {
            return Vec::new();
        }
        // The last six planes are a box (see `around_slab` / `from_box`).
        let b = &self.planes[np - 6..];
        let (min, max) = (Vec3::new(-b[0].d, -b[2].d, -b[4].d), Vec3::new(b[1].d, b[3].d, b[5].d));
        if min.x > max.x || min.y > max.y || min.z > max.z {
            return Vec::new();
        }
        let c = |i: usize| {
            Vec3::new(
                if i & 1 == 0 { min.x } else { max.x },
                if i & 2 == 0 { min.y } else { max.y },
                if i & 4 == 0 { min.z } else { max.z },
            )
        };
        // Box faces, counter-clockwise seen from outside.
        let quads: [(usize, [usize; 4]); 6] = [
            (np - 6, [0, 4, 6, 2]),
            (np - 5, [1, 3, 7, 5]),
            (np - 4, [0, 1, 5, 4]),
            (np - 3, [2, 6, 7, 3]),
            (np - 2, [0, 2, 3, 1]),
            (np - 1, [4, 5, 7, 6]),
        ];
        let mut faces: Vec<(usize, Vec<Vec3>)> =
            quads.iter().map(|(pi, q)| (*pi, q.iter().map(|&i| c(i)).collect())).collect();
        let scale = max.length().max(min.length()).max(1.0);
        let eps = 1e-10 * scale;
        for (pi, pl) in self.planes[..np - 6].iter().enumerate() {
            let mut cap: Vec<Vec3> = Vec::new();
            let mut next = Vec::with_capacity(faces.len() + 1);
            for (fi, poly) in faces {
                let out = clip_polygon(&poly, pl, eps, &mut cap);
                if out.len() >= 3 {
                    next.push((fi, out));
                }
            }
            faces = next;
            if let Some(capf) = order_cap(&cap, pl.n, eps) {
                faces.push((pi, capf));
            }
            if faces.is_empty() {
                break;
            }
        }
        faces
    }
}

/// The region an update resamples: one convex piece, or two when the slices cross (the
/// slab is then concave: two wedges meeting at the planes' intersection line, paper
/// figure 6b). A ray's samples to redo are the union of its intervals in the pieces.
#[derive(Clone, Debug, PartialEq)]
pub struct ResampleRegion {
    /// Convex pieces (1 or 2).
    pub pieces: Vec<ConvexRegion>,
}

impl ResampleRegion {
    /// The pieces around `slab`, each grown by `margin_mm` and cut by `bounds`.
    pub fn around_slab(slab: &Slab, margin_mm: f64, bounds: &Aabb) -> Self {
        if let Some([a, b]) = split_crossing(slab) {
            let pieces = [a, b]
                .into_iter()
                .filter(|pts| pts.len() >= 3)
                .map(|pts| {
                    let mut planes: Vec<Plane> =
                        hull_planes(&pts).into_iter().map(|p| Plane { n: p.n, d: p.d + margin_mm }).collect();
                    planes.extend(box_planes(bounds));
                    ConvexRegion { planes }
                })
                .collect::<Vec<_>>();
            if !pieces.is_empty() {
                return ResampleRegion { pieces };
            }
        }
        ResampleRegion { pieces: vec![ConvexRegion::around_slab(slab, margin_mm, bounds)] }
    }

    /// Cyrus-Beck over the pieces: up to two intervals, merged where they overlap.
    pub fn cyrus_beck(&self, ray: &Ray, camera: Option<&Camera>) -> [(f64, f64); 2] {
        let mut iv = [(1.0, 0.0); 2];
        for (i, p) in self.pieces.iter().take(2).enumerate() {
            if let Some(x) = p.cyrus_beck(ray, camera) {
                iv[i] = x;
            }
        }
        merge(iv)
    }
}

/// Sorts two intervals and merges them when they overlap or touch (empty = lo > hi).
#[inline]
pub fn merge(iv: [(f64, f64); 2]) -> [(f64, f64); 2] {
    const NONE: (f64, f64) = (1.0, 0.0);
    let [x, y] = iv;
    match (x.0 <= x.1, y.0 <= y.1) {
        (false, false) => [NONE; 2],
        (true, false) => [x, NONE],
        (false, true) => [y, NONE],
        (true, true) => {
            let (x, y) = if x.0 <= y.0 { (x, y) } else { (y, x) };
            if y.0 <= x.1 {
                [(x.0, x.1.max(y.1)), NONE]
            } else {
                [x, y]
            }
        }
    }
}

/// For crossing slices: the corner sets of the two convex wedges, split by the plane that
/// holds the slices' intersection line and stands perpendicular to their mean plane.
fn split_crossing(slab: &Slab) -> Option<[Vec<Vec3>; 2]> {
    if slab.is_convex() {
        return None;
    }
    let (na, mut nb) = (slab.prev.normal(), slab.curr.normal());
    if na.dot(nb) < 0.0 {
        nb = -nb;
    }
    let dl = na.cross(nb);
    let l2 = dl.dot(dl);
    if l2 < 1e-18 {
        return None;
    }
    let (da, db) = (na.dot(slab.prev.corners[0]), nb.dot(slab.curr.corners[0]));
    let p0 = (nb.cross(dl) * da + dl.cross(na) * db) * (1.0 / l2);
    let q = dl.cross((na + nb).normalized()).normalized();
    let cut = Plane { n: q, d: q.dot(p0) };
    let flip = Plane { n: -q, d: -q.dot(p0) };
    let mut sink = Vec::new();
    let side = |pl: &Plane, sink: &mut Vec<Vec3>| {
        let mut pts = clip_polygon(&slab.prev.corners, pl, 0.0, sink);
        pts.extend(clip_polygon(&slab.curr.corners, pl, 0.0, sink));
        pts
    };
    Some([side(&cut, &mut sink), side(&flip, &mut sink)])
}

/// Intersection of segment a-b with the plane, computed from the endpoints in a canonical
/// order so both faces sharing the edge get the identical point.
fn edge_point(a: Vec3, b: Vec3, pl: &Plane) -> Vec3 {
    let (p, q) = if (a.x, a.y, a.z) <= (b.x, b.y, b.z) { (a, b) } else { (b, a) };
    let dp = pl.n.dot(p) - pl.d;
    let dq = pl.n.dot(q) - pl.d;
    let t = dp / (dp - dq);
    p + (q - p) * t
}

fn clip_polygon(poly: &[Vec3], pl: &Plane, eps: f64, cap: &mut Vec<Vec3>) -> Vec<Vec3> {
    let mut out = Vec::with_capacity(poly.len() + 2);
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let da = pl.n.dot(a) - pl.d;
        let db = pl.n.dot(b) - pl.d;
        let a_in = da <= eps;
        if a_in {
            out.push(a);
            if da.abs() <= eps {
                cap.push(a);
            }
        }
        if (da > eps && db < -eps) || (da < -eps && db > eps) {
            let p = edge_point(a, b, pl);
            out.push(p);
            cap.push(p);
        }
    }
    out
}

/// Orders the points where faces were cut into a convex cap polygon, counter-clockwise
/// seen from outside (along `n`).
fn order_cap(points: &[Vec3], n: Vec3, eps: f64) -> Option<Vec<Vec3>> {
    let mut pts: Vec<Vec3> = Vec::new();
    for p in points {
        if !pts.iter().any(|q| (*q - *p).length() <= eps * 10.0) {
            pts.push(*p);
        }
    }
    if pts.len() < 3 {
        return None;
    }
    let centre = pts.iter().fold(Vec3::ZERO, |a, p| a + *p) * (1.0 / pts.len() as f64);
    let u = (pts[0] - centre).normalized();
    let v = n.cross(u);
    pts.sort_by(|a, b| {
        let (da, db) = (*a - centre, *b - centre);
        da.dot(v).atan2(da.dot(u)).total_cmp(&db.dot(v).atan2(db.dot(u)))
    });
    Some(pts)
}
