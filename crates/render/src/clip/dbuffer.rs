//! The D-buffer (paper section 3.1): the region's faces scan-converted per pixel (pixel
//! centres, top-left rule), up to four distances along each pixel's ray, paired by parity
//! into the ray's intervals; scanned in bands of rows, optionally only in given row spans.

use geom::Vec3;

use super::{clip_polygon, ConvexRegion, Plane};
use crate::camera::{Camera, Projection, Ray};
use crate::spans::{ceil_inline, floor_inline, RaySpans};

use rayon::prelude::*;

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
    fn raster(
        &mut self,
        pts: &[(f64, f64)],
        rows: (usize, usize),
        rays: &[Ray],
        face: (Plane, Option<f64>),
        within: Within,
    ) {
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
        // Of the rows to scan (`rows`), those the polygon may cover.
        let row0 = (floor_inline(ymin - 0.5).max(rows.0 as f64)) as usize;
        let row1 = ceil_inline(ymax - 0.5).min(rows.1 as f64);
        if row1 < rows.0 as f64 {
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
            let mut x0 = (floor_inline(xl - 0.5) as i64).clamp(0, w - 1);
            let mut x1 = (ceil_inline(xr - 0.5) as i64).clamp(0, w - 1);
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
        // The rows to scan: those `within` leaves any pixel of (all when `None`).
        let rows = match within {
            None => (0, camera.height.saturating_sub(1)),
            Some(limits) => {
                let open = |&(lo, hi): &(u32, u32)| lo < hi;
                match (limits.iter().position(open), limits.iter().rposition(open)) {
                    (Some(first), Some(last)) => (first, last.min(camera.height.saturating_sub(1))),
                    _ => return,
                }
            }
        };
        let scan_band = |(b, (lists, n)): (usize, (&mut [[f64; 4]], &mut [u8]))| {
            let mut band = Band { row0: b * band_rows, width, lists, n, touched: Vec::new() };
            for f in faces {
                debug_assert!(spans.width == width, "spans of another image");
                debug_assert!(
                    f.from_eye.is_none() || spans.rays.first().is_none_or(|r| r.origin == eye),
                    "spans of another camera"
                );
                band.raster(&f.pts, rows, &spans.rays, (f.plane, f.from_eye), within);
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
