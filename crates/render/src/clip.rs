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

use crate::camera::{Camera, Projection, Ray};
use crate::spans::RaySpans;

use rayon::prelude::*;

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

/// The plane just in front of a perspective eye that faces are clipped to (none for an
/// orthographic view).
fn near_plane(camera: &Camera) -> Option<Plane> {
    let (f, _, _) = camera.basis();
    match camera.projection {
        Projection::Perspective { .. } => Some(Plane { n: -f, d: -(f.dot(camera.eye) + 1e-6) }),
        Projection::Orthographic { .. } => None,
    }
}

/// A projected polygon edge: start, end, and whether pixel centres exactly on it belong to
/// the polygon.
type ScreenEdge = ((f64, f64), (f64, f64), bool);

/// From this many pixels up the D-buffer scans bands of rows in parallel (one per thread);
/// below, a thread's start costs more than it saves.
const PARALLEL_SCAN_PIXELS: usize = 512 * 256;

/// One face made ready for scan conversion: clipped to the near plane, projected.
struct ScreenFace {
    pts: Vec<(f64, f64)>,
    plane: Plane,
    /// Perspective rays all start at the eye: the numerator is the face's, made once (the
    /// same f64 operations, so the same distances).
    from_eye: Option<f64>,
}

impl ScreenFace {
    fn new(poly: &[Vec3], plane: Plane, camera: &Camera, near: Option<&Plane>) -> Option<Self> {
        let mut cap = Vec::new();
        let poly = match near {
            Some(nearp) => clip_polygon(poly, nearp, 0.0, &mut cap),
            None => poly.to_vec(),
        };
        if poly.len() < 3 {
            return None;
        }
        let pts = poly.iter().map(|v| camera.project(*v)).collect::<Option<Vec<(f64, f64)>>>()?;
        let from_eye = near.is_some().then(|| plane.d - plane.n.dot(camera.eye));
        Some(ScreenFace { pts, plane, from_eye })
    }
}

/// The D-buffer's rows from `row0` (as many as `n` holds), owned by one scanning thread.
struct Band<'a> {
    row0: usize,
    width: usize,
    lists: &'a mut [[f64; 4]],
    n: &'a mut [u8],
    touched: Vec<u32>,
}

impl Band<'_> {
    /// Rasterises one projected convex polygon over this band's rows (pixel centres,
    /// top-left rule on the edges), recording for each covered pixel the distance along
    /// its ray (`rays`, row after row) to `plane`; `from_eye` is the numerator shared by
    /// rays that all start at the eye.
    fn raster(&mut self, pts: &[(f64, f64)], height: usize, rays: &[Ray], face: (Plane, Option<f64>), within: Within) {
        let (plane, from_eye) = face;
        let n = pts.len();
        let mut area = 0.0;
        for i in 0..n {
            let (a, b) = (pts[i], pts[(i + 1) % n]);
            area += a.0 * b.1 - b.0 * a.1;
        }
        if area.abs() < 1e-12 {
            return;
        }
        let ordered: Vec<(f64, f64)> = if area > 0.0 { pts.to_vec() } else { pts.iter().rev().copied().collect() };
        // Edge i from ordered[i] to ordered[i+1]; inside when e(p) = cross(b-a, p-a) > 0
        // (positive area), or e == 0 on an edge going down the screen (the polygon's right
        // boundary) or going left (its bottom boundary). Reversed edges get the opposite.
        let edges: Vec<ScreenEdge> = (0..n)
            .map(|i| {
                let (a, b) = (ordered[i], ordered[(i + 1) % n]);
                let (dx, dy) = (b.0 - a.0, b.1 - a.1);
                let owns = (dy == 0.0 && dx < 0.0) || dy > 0.0;
                (a, b, owns)
            })
            .collect();
        let inside = |x: f64, y: f64| {
            edges.iter().all(|&(a, b, tl)| {
                let e = (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
                e > 0.0 || (e == 0.0 && tl)
            })
        };
        let (ymin, ymax) = ordered.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
        let row0 = ((ymin - 0.5).floor().max(0.0)) as usize;
        let row1 = ((ymax - 0.5).ceil().min(height as f64 - 1.0)).max(-1.0);
        if row1 < 0.0 {
            return;
        }
        // This band's rows only.
        let band_end = self.row0 + self.n.len() / self.width.max(1);
        let (row0, row1) = (row0.max(self.row0), (row1 as usize).min(band_end.saturating_sub(1)));
        if band_end == 0 || row0 > row1 {
            return;
        }
        let w = self.width as i64;
        for py in row0..=row1 {
            let limit = within.map(|rows| rows[py]);
            if limit.is_some_and(|(lo, hi)| lo >= hi) {
                continue;
            }
            let y = py as f64 + 0.5;
            // Analytic x-range of the convex polygon on this scanline.
            let (mut xl, mut xr) = (f64::MIN, f64::MAX);
            for &(a, b, _) in &edges {
                let (dx, dy) = (b.0 - a.0, b.1 - a.1);
                if dy == 0.0 {
                    continue;
                }
                let xc = a.0 + dx * (y - a.1) / dy;
                if dy > 0.0 {
                    xr = xr.min(xc);
                } else {
                    xl = xl.max(xc);
                }
            }
            if xl > xr + 1.0 {
                continue;
            }
            let mut x0 = ((xl - 0.5).floor() as i64).clamp(0, w - 1);
            let mut x1 = ((xr - 0.5).ceil() as i64).clamp(0, w - 1);
            // Exact per-pixel test at the ends.
            while x0 <= x1 && !inside(x0 as f64 + 0.5, y) {
                x0 += 1;
            }
            while x1 >= x0 && !inside(x1 as f64 + 0.5, y) {
                x1 -= 1;
            }
            // Every pixel between the exact ends is inside (a convex polygon's scanline).
            if let Some((lo, hi)) = limit {
                (x0, x1) = (x0.max(lo as i64), x1.min(hi as i64 - 1));
            }
            if x0 > x1 {
                continue;
            }
            // This row's covered pixels as slices: no index arithmetic or bounds check
            // per pixel; the two numerator cases apart, so the loop does not test which.
            let (x0, x1) = (x0 as usize, x1 as usize);
            let p0 = py * self.width;
            let q0 = p0 - self.row0 * self.width;
            let row = Row {
                p0: p0 + x0,
                rays: &rays[p0 + x0..=p0 + x1],
                n: &mut self.n[q0 + x0..=q0 + x1],
                lists: &mut self.lists[q0 + x0..=q0 + x1],
                touched: &mut self.touched,
            };
            match from_eye {
                Some(num) => row.record(|r| (num, plane.n.dot(r.dir))),
                None => row.record(|r| (plane.d - plane.n.dot(r.origin), plane.n.dot(r.dir))),
            }
        }
    }
}

/// One scanline's covered pixels of a band, for [`Row::record`].
struct Row<'a> {
    /// Pixel index of the first.
    p0: usize,
    rays: &'a [Ray],
    n: &'a mut [u8],
    lists: &'a mut [[f64; 4]],
    touched: &'a mut Vec<u32>,
}

impl Row<'_> {
    /// Records each pixel's distance `num / denom` (`frac` gives both for its ray; none
    /// where the ray runs along the plane).
    #[inline(always)]
    fn record(self, frac: impl Fn(&Ray) -> (f64, f64)) {
        for (i, ((ray, n), list)) in self.rays.iter().zip(self.n.iter_mut()).zip(self.lists.iter_mut()).enumerate() {
            let (num, denom) = frac(ray);
            if denom == 0.0 {
                continue;
            }
            let k = *n;
            if k == 0 {
                self.touched.push((self.p0 + i) as u32);
            }
            if k < 4 {
                list[k as usize] = num / denom;
            }
            *n = k.saturating_add(1);
        }
    }
}

/// Per image row the pixels `[lo, hi)` a scan is limited to (`None`: every pixel).
pub type Within<'a> = Option<&'a [(u32, u32)]>;

/// Per-pixel intersection distances with the region's faces.
#[derive(Clone, Debug)]
pub struct DBuffer {
    width: usize,
    /// Up to four distances per pixel, unsorted until `intervals`.
    lists: Vec<[f64; 4]>,
    /// Entries per pixel (may exceed 4 in degenerate cases; extras are dropped).
    n: Vec<u8>,
    /// Pixels with at least one entry.
    touched: Vec<u32>,
}

impl DBuffer {
    /// An empty D-buffer for `width x height` pixels.
    pub fn new(width: usize, height: usize) -> Self {
        DBuffer { width, lists: vec![[0.0; 4]; width * height], n: vec![0; width * height], touched: Vec::new() }
    }

    /// True when this buffer is for `width x height` pixels.
    pub fn fits(&self, width: usize, height: usize) -> bool {
        self.width == width && self.n.len() == width * height
    }

    /// Clears the pixels the last scan touched.
    pub fn clear(&mut self) {
        for &p in &self.touched {
            self.n[p as usize] = 0;
        }
        self.touched.clear();
    }

    /// Scan-converts every face of `region` for `camera`, recording for each covered pixel
    /// the distance along its ray (`spans.rays`) to the face plane.
    pub fn scan(&mut self, region: &ConvexRegion, camera: &Camera, spans: &RaySpans) {
        self.scan_within(region, camera, spans, None);
    }

    /// [`DBuffer::scan`] of only the pixels `[lo, hi)` of each row `y` given as
    /// `within[y] = (lo, hi)` (every row when `None`): the same distances there, nothing
    /// elsewhere.
    pub fn scan_within(&mut self, region: &ConvexRegion, camera: &Camera, spans: &RaySpans, within: Within) {
        let bands = if self.n.len() >= PARALLEL_SCAN_PIXELS { rayon::current_num_threads().clamp(1, 8) } else { 1 };
        self.scan_in_bands(region, camera, spans, bands, within);
    }

    /// [`DBuffer::scan_within`] in `bands` bands of rows, scanned in parallel (any count
    /// gives the same buffer).
    pub(crate) fn scan_in_bands(
        &mut self,
        region: &ConvexRegion,
        camera: &Camera,
        spans: &RaySpans,
        bands: usize,
        within: Within,
    ) {
        self.clear();
        let near = near_plane(camera);
        let faces: Vec<ScreenFace> = region
            .faces()
            .into_iter()
            .filter_map(|(pi, poly)| ScreenFace::new(&poly, region.planes[pi], camera, near.as_ref()))
            .collect();
        self.raster_faces(&faces, camera, spans, bands, within);
    }

    /// Scan-converts one planar convex polygon (`plane` its unit normal and offset),
    /// recording for each covered pixel the distance along its ray to the polygon.
    pub fn scan_polygon(&mut self, poly: &[Vec3], plane: Plane, camera: &Camera, spans: &RaySpans) {
        self.clear();
        let near = near_plane(camera);
        let faces: Vec<ScreenFace> = ScreenFace::new(poly, plane, camera, near.as_ref()).into_iter().collect();
        self.raster_faces(&faces, camera, spans, 1, None);
    }

    /// Rasterises `faces` in `bands` bands of image rows, in parallel (each band owns its
    /// rows' lists; a pixel's distances keep the faces' order).
    fn raster_faces(&mut self, faces: &[ScreenFace], camera: &Camera, spans: &RaySpans, bands: usize, within: Within) {
        if faces.is_empty() || self.width == 0 {
            return;
        }
        let (width, height) = (self.width, self.n.len() / self.width);
        let band_rows = height.div_ceil(bands).max(1);
        let chunk = band_rows * width;
        let eye = camera.eye;
        let scan_band = |(b, (lists, n)): (usize, (&mut [[f64; 4]], &mut [u8]))| {
            let mut band = Band { row0: b * band_rows, width, lists, n, touched: Vec::new() };
            for f in faces {
                debug_assert!(spans.width == width, "spans of another image");
                debug_assert!(
                    f.from_eye.is_none() || spans.rays.first().is_none_or(|r| r.origin == eye),
                    "spans of another camera"
                );
                band.raster(&f.pts, camera.height, &spans.rays, (f.plane, f.from_eye), within);
            }
            band.touched
        };
        let parts = self.lists.chunks_mut(chunk).zip(self.n.chunks_mut(chunk)).enumerate();
        let touched: Vec<Vec<u32>> = if bands > 1 && height > 1 {
            parts.collect::<Vec<_>>().into_par_iter().map(scan_band).collect()
        } else {
            parts.map(scan_band).collect()
        };
        for t in touched {
            self.touched.extend_from_slice(&t);
        }
    }

    /// Raw number of distances recorded for pixel `p`.
    pub fn count(&self, p: usize) -> usize {
        self.n[p] as usize
    }

    /// The (up to four) distances recorded for pixel `p`, in scan order; the first
    /// `count(p).min(4)` are set.
    #[cfg(test)]
    pub(crate) fn distances(&self, p: usize) -> [f64; 4] {
        self.lists[p]
    }

    /// The first distance recorded for pixel `p` (one polygon: its only one).
    pub fn distance(&self, p: usize) -> Option<f64> {
        (self.n[p] > 0).then(|| self.lists[p][0])
    }

    /// Pixels with entries.
    pub fn touched(&self) -> &[u32] {
        &self.touched
    }

    /// Up to two intervals of pixel `p`: sorted distances paired by parity (an odd count,
    /// eye inside the region, starts at 0). Clamped to t >= 0.
    #[inline(always)]
    pub fn intervals(&self, p: usize) -> [(f64, f64); 2] {
        const NONE: (f64, f64) = (1.0, 0.0);
        let k = (self.n[p] as usize).min(4);
        // The common cases (a ray through the region: entry and exit; the eye inside it:
        // exit only) without the sort.
        match k {
            0 => return [NONE; 2],
            1 => return [(0.0, self.lists[p][0]), NONE],
            2 => {
                let [a, b, ..] = self.lists[p];
                let (lo, hi) = if b.total_cmp(&a).is_lt() { (b, a) } else { (a, b) };
                return [(lo.max(0.0), hi), NONE];
            }
            _ => {}
        }
        let mut l = [0f64; 5];
        // An odd count (eye inside the region) starts at 0.
        let start = k % 2;
        l[start..start + k].copy_from_slice(&self.lists[p][..k]);
        l[start..start + k].sort_unstable_by(f64::total_cmp);
        let m = k + start;
        let mut out = [NONE; 2];
        for (i, pair) in l[..m].chunks_exact(2).take(2).enumerate() {
            out[i] = (pair[0].max(0.0), pair[1]);
        }
        out
    }
}
