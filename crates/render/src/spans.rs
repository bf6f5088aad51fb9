//! Per-pixel ray spans through the volume box: the ray enters at `t_enter` and carries
//! `count` samples at `t_enter + k * step_mm`. The span is fixed while the view is, so an
//! incremental update writes each new sample at its depth index k (the ray cache).

use geom::Aabb;

use crate::camera::{Camera, Ray};

/// Ray spans for every pixel of a camera, row-major, row 0 at the top.
#[derive(Clone, Debug)]
pub struct RaySpans {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Sample spacing along rays, mm.
    pub step_mm: f64,
    /// Each pixel's ray.
    pub rays: Vec<Ray>,
    /// Entry distance into the box, mm.
    pub t_enter: Vec<f64>,
    /// Samples per ray (0 when the ray misses the box).
    pub count: Vec<u32>,
    /// Prefix sums of `count` (len = pixels + 1): pixel p's samples are
    /// `offset[p]..offset[p + 1]` of a linear cache.
    pub offset: Vec<usize>,
}

/// Entry and exit distances of `ray` through `b` (slab method), clamped to t >= 0.
pub fn ray_box(ray: &Ray, b: &Aabb) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        let (o, d) = (ray.origin.get(a), ray.dir.get(a));
        let (lo, hi) = (b.min.get(a), b.max.get(a));
        if d == 0.0 {
            if o < lo || o > hi {
                return None;
            }
            continue;
        }
        let (mut ta, mut tb) = ((lo - o) / d, (hi - o) / d);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
    }
    (t0 <= t1).then_some((t0, t1))
}

impl RaySpans {
    /// Spans of `camera`'s rays through `bounds` with samples `step_mm` apart.
    pub fn new(camera: &Camera, bounds: &Aabb, step_mm: f64) -> Self {
        let (w, h) = (camera.width, camera.height);
        let mut rays = Vec::with_capacity(w * h);
        let mut t_enter = Vec::with_capacity(w * h);
        let mut count = Vec::with_capacity(w * h);
        for py in 0..h {
            for px in 0..w {
                let ray = camera.ray(px, py);
                let (t, n) = match ray_box(&ray, bounds) {
                    Some((t0, t1)) => (t0, ((t1 - t0) / step_mm + 1e-9).floor() as u32 + 1),
                    None => (0.0, 0),
                };
                rays.push(ray);
                t_enter.push(t);
                count.push(n);
            }
        }
        let mut offset = Vec::with_capacity(w * h + 1);
        let mut acc = 0usize;
        offset.push(0);
        for &n in &count {
            acc += n as usize;
            offset.push(acc);
        }
        RaySpans { width: w, height: h, step_mm, rays, t_enter, count, offset }
    }

    /// Total samples over all rays.
    pub fn total_samples(&self) -> usize {
        self.offset.last().copied().unwrap_or(0)
    }

    /// Sample indices `[lo, hi]` of pixel `p` that lie inside `[ta, tb]` (mm), if any.
    #[inline]
    pub fn index_range(&self, p: usize, ta: f64, tb: f64) -> Option<(u32, u32)> {
        let n = self.count[p];
        if n == 0 || tb < ta {
            return None;
        }
        let t0 = self.t_enter[p];
        let lo = ((ta - t0) / self.step_mm).ceil().max(0.0);
        let hi = ((tb - t0) / self.step_mm).floor().min((n - 1) as f64);
        (lo <= hi).then_some((lo as u32, hi as u32))
    }
}
