//! Per-pixel ray spans through the volume box: the ray enters at `t_enter` and carries
//! `count` samples at `t_enter + k * step_mm`. The span is fixed while the view is, so an
//! incremental update writes each new sample at its depth index k (the ray cache).

use geom::Aabb;

use rayon::prelude::*;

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
        let mut s = RaySpans {
            width: 0,
            height: 0,
            step_mm,
            rays: Vec::new(),
            t_enter: Vec::new(),
            count: Vec::new(),
            offset: Vec::new(),
        };
        s.remake(camera, bounds, step_mm);
        s
    }

    /// Makes these the spans of `camera` (as [`RaySpans::new`] does), reusing the
    /// allocations (a view change makes no new pages to fault in).
    pub fn remake(&mut self, camera: &Camera, bounds: &Aabb, step_mm: f64) {
        let (w, h) = (camera.width, camera.height);
        let maker = camera.rays();
        let none = Ray { origin: camera.eye, dir: camera.eye };
        self.rays.resize(w * h, none);
        self.t_enter.resize(w * h, 0.0);
        self.count.resize(w * h, 0);
        // Rows in parallel; each pixel's ray, entry and sample count.
        if w > 0 {
            let rows =
                self.rays.par_chunks_mut(w).zip(self.t_enter.par_chunks_mut(w)).zip(self.count.par_chunks_mut(w));
            rows.enumerate().for_each(|(py, ((rays, t_enter), count))| {
                for px in 0..w {
                    let ray = maker.ray(px, py);
                    rays[px] = ray;
                    (t_enter[px], count[px]) = match ray_box(&ray, bounds) {
                        Some((t0, t1)) => (t0, ((t1 - t0) / step_mm + 1e-9).floor() as u32 + 1),
                        None => (0.0, 0),
                    };
                }
            });
        }
        self.offset.clear();
        self.offset.reserve(w * h + 1);
        let mut acc = 0usize;
        self.offset.push(0);
        for &n in &self.count {
            acc += n as usize;
            self.offset.push(acc);
        }
        (self.width, self.height, self.step_mm) = (w, h, step_mm);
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
        let lo = ceil_inline((ta - t0) / self.step_mm).max(0.0);
        let hi = floor_inline((tb - t0) / self.step_mm).min((n - 1) as f64);
        (lo <= hi).then_some((lo as u32, hi as u32))
    }
}

/// Magnitude from which every f64 is an integer (2^52).
const INTEGRAL_FROM: f64 = 4_503_599_627_370_496.0;

/// `x.ceil()` inlined (the x86-64 baseline has no rounding instruction, so `ceil` is a
/// library call per ray); the same value for every input but the sign of a zero result.
#[inline(always)]
pub(crate) fn ceil_inline(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= INTEGRAL_FROM {
        return x; // integral already, infinite or NaN
    }
    let t = x as i64 as f64;
    if t < x {
        t + 1.0
    } else {
        t
    }
}

/// `x.floor()` inlined; see [`ceil_inline`].
#[inline(always)]
pub(crate) fn floor_inline(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= INTEGRAL_FROM {
        return x;
    }
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

#[cfg(test)]
mod rounding_tests {
    use super::{ceil_inline, floor_inline};

    /// Equal to the library's ceil and floor (up to the sign of zero) at the extremes and
    /// around every integer the sample indices meet.
    #[test]
    fn inline_rounding_equals_the_library() {
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1e-300,
            -1e-300,
            f64::MIN_POSITIVE,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            9.3e18,
            -9.3e18,
            1e300,
            -1e300,
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for i in -3000i64..3000 {
            let x = i as f64;
            xs.extend([x, x + 0.5, x.next_up(), x.next_down(), x * 1e6 + 0.25, x * 1e13 + 0.5]);
        }
        for x in xs {
            assert!(ceil_inline(x) == x.ceil(), "ceil {x}: {} vs {}", ceil_inline(x), x.ceil());
            assert!(floor_inline(x) == x.floor(), "floor {x}: {} vs {}", floor_inline(x), x.floor());
        }
        assert!(ceil_inline(f64::NAN).is_nan() && floor_inline(f64::NAN).is_nan());
    }
}
