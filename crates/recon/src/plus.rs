//! PLUS-compatible slice pasting (`vtkIGSIOPasteSliceIntoVolume`): nearest-neighbour and
//! trilinear splat, compounding LATEST / MEAN / MAXIMUM, clip rectangle, fan mask, pixel
//! rejection, in PLUS's three arithmetics (NONE and PARTIAL in f64, FULL in 14-bit fixed
//! point). The arithmetic is PLUS's to the bit (`shared/notes/plus-reconstruction.md`
//! sections 3-6), so our volumes equal PLUS's reference volumes voxel for voxel.
//!
//! Threads: PLUS splits a frame's rows between threads that race on shared voxels. We
//! split the *volume* into z-slabs instead; each thread walks every pixel in PLUS's order
//! but writes only its own slab, so every voxel sees the same updates in the same order
//! and the result does not depend on the thread count.

use rayon::prelude::*;

use crate::sample::{plus_ceil, plus_floor, plus_round, round_ties_even};
use crate::{DirtyRegion, Frame, ReconBuffer, ReconError, Sample};

pub use geom::paste::{Compounding, Interpolation, Optimization};

/// The fan-shaped mask of a curvilinear probe, in pixels of the MF-oriented frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FanMask {
    /// Angles from +y towards +x, degrees.
    pub angles_deg: [f64; 2],
    /// Apex, pixels.
    pub origin_pixel: [f64; 2],
    /// Inner radius, pixels.
    pub radius_start_pixel: f64,
    /// Outer radius, pixels.
    pub radius_stop_pixel: f64,
}

/// An [`ImageMask`] with its clip extent and fan slopes computed once, for per-pixel use.
#[derive(Clone, Copy, Debug)]
pub struct PreparedMask {
    clip: [i64; 4],
    fan: Option<(FanMask, f64, f64)>,
}

impl PreparedMask {
    /// Prepares `mask` for frames of `width x height`.
    pub fn new(mask: &ImageMask, width: usize, height: usize) -> Self {
        PreparedMask {
            clip: mask.clip_extent(width, height),
            fan: mask.enabled_fan().map(|f| {
                let (l, r) = f.slopes();
                (f, l, r)
            }),
        }
    }

    /// The clip extent `[x0, x1, y0, y1]`.
    pub fn clip(&self) -> [i64; 4] {
        self.clip
    }

    /// True when a fan is switched on.
    pub fn has_fan(&self) -> bool {
        self.fan.is_some()
    }

    /// The fan part of [`PreparedMask::contains`] (true when no fan is on).
    #[inline]
    pub fn in_fan(&self, i: i64, j: i64) -> bool {
        match &self.fan {
            None => true,
            Some((f, tl, tr)) => in_fan(f, *tl, *tr, i, j),
        }
    }

    /// PLUS's per-pixel (NONE) test: inside the clip rectangle and the fan.
    #[inline]
    pub fn contains(&self, i: i64, j: i64) -> bool {
        let c = self.clip;
        if i < c[0] || i > c[1] || j < c[2] || j > c[3] {
            return false;
        }
        match &self.fan {
            None => true,
            Some((f, tl, tr)) => in_fan(f, *tl, *tr, i, j),
        }
    }
}

impl FanMask {
    /// PLUS turns the fan on iff tan of either angle is non-zero.
    pub fn is_enabled(&self) -> bool {
        let t = self.angles_deg.map(|a| (a * std::f64::consts::PI / 180.0).tan());
        t[0] != 0.0 || t[1] != 0.0
    }

    fn slopes(&self) -> (f64, f64) {
        // Pixel spacing is 1 in both directions, so |sy/sx| = 1.
        let t = self.angles_deg.map(|a| (a * std::f64::consts::PI / 180.0).tan());
        (t[0].min(t[1]), t[0].max(t[1]))
    }
}

/// Which pixels of a frame carry image: PLUS's clip rectangle and fan mask. Used by every
/// reconstruction method, not only PLUS's.
#[derive(Clone, Copy, Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ImageMask {
    /// `ClipRectangleOrigin` (pixels).
    pub clip_origin: [i64; 2],
    /// `ClipRectangleSize` (pixels; 0 in either = whole image). Both ends are inclusive.
    pub clip_size: [i64; 2],
    /// Fan mask, if any (used only when [`FanMask::is_enabled`]).
    pub fan: Option<FanMask>,
}

impl ImageMask {
    /// The inclusive pixel rectangle `[x0, x1, y0, y1]` inside the clip rectangle.
    pub fn clip_extent(&self, width: usize, height: usize) -> [i64; 4] {
        let (w, h) = (width as i64, height as i64);
        if self.clip_size[0] > 0 && self.clip_size[1] > 0 {
            let [cx, cy] = self.clip_origin;
            let [cw, ch] = self.clip_size;
            [cx.max(0), (cx + cw).min(w - 1), cy.max(0), (cy + ch).min(h - 1)]
        } else {
            [0, w - 1, 0, h - 1]
        }
    }

    /// The fan, when it is switched on.
    pub fn enabled_fan(&self) -> Option<FanMask> {
        self.fan.filter(FanMask::is_enabled)
    }

    /// Per-pixel test (PLUS's NONE semantics): inside the clip rectangle and the fan.
    pub fn contains(&self, width: usize, height: usize, i: i64, j: i64) -> bool {
        let c = self.clip_extent(width, height);
        i >= c[0] && i <= c[1] && j >= c[2] && j <= c[3] && self.enabled_fan().is_none_or(|f| in_fan_none(&f, i, j))
    }
}

/// Everything PLUS's paste needs besides the frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlusPaste {
    /// Interpolation.
    pub interpolation: Interpolation,
    /// Arithmetic.
    pub optimization: Optimization,
    /// Compounding.
    pub compounding: Compounding,
    /// Valid pixels.
    pub mask: ImageMask,
    /// Pixels darker than this are skipped.
    pub pixel_rejection_threshold: Option<f64>,
}

impl Default for PlusPaste {
    fn default() -> Self {
        PlusPaste {
            interpolation: Interpolation::NearestNeighbor,
            optimization: Optimization::Full,
            compounding: Compounding::Mean,
            mask: ImageMask::default(),
            pixel_rejection_threshold: None,
        }
    }
}

/// Up to two inclusive x segments of one row (PARTIAL/FULL: PLUS's per-row fan clipping).
fn row_segments(p: &ImageMask, clip: [i64; 4], width: usize, j: i64) -> [(i64, i64); 2] {
    const EMPTY: (i64, i64) = (0, -1);
    if j < clip[2] || j > clip[3] {
        return [EMPTY; 2];
    }
    let (mut xs, mut xe) = (0i64, width as i64 - 1);
    let mut skip: Option<(i64, i64)> = None;
    if let Some(fan) = p.enabled_fan() {
        let (tl, tr) = fan.slopes();
        let [fx, fy] = fan.origin_pixel;
        let y = j as f64 - fy;
        xs = xs.max(plus_ceil(tl * y + fx + 1.0));
        xe = xe.min(plus_floor(tr * y + fx - 1.0));
        let q = fan.radius_stop_pixel * fan.radius_stop_pixel - y * y;
        if q < 0.0 {
            return [EMPTY; 2];
        }
        let dx = q.sqrt();
        xs = xs.max(plus_ceil(fx - dx + 1.0));
        xe = xe.min(plus_floor(fx + dx - 1.0));
        let qs = fan.radius_start_pixel * fan.radius_start_pixel - y * y;
        if qs > 0.0 {
            let ds = qs.sqrt();
            skip = Some((plus_ceil(fx - ds + 1.0), plus_floor(fx + ds - 1.0)));
        }
    }
    xs = xs.max(clip[0]);
    xe = xe.min(clip[1]);
    if xs > xe {
        return [EMPTY; 2];
    }
    match skip {
        None => [(xs, xe), EMPTY],
        Some((ss, se)) => {
            if ss < xs {
                [(xs.max(se + 1), xe), EMPTY]
            } else if se > xe {
                [(xs, xe.min(ss - 1)), EMPTY]
            } else {
                [(xs, ss - 1), (se + 1, xe)]
            }
        }
    }
}

/// NONE: PLUS's per-pixel fan test.
fn in_fan_none(fan: &FanMask, i: i64, j: i64) -> bool {
    let (tl, tr) = fan.slopes();
    in_fan(fan, tl, tr, i, j)
}

#[inline]
fn in_fan(fan: &FanMask, tl: f64, tr: f64, i: i64, j: i64) -> bool {
    let x = i as f64 - fan.origin_pixel[0];
    let y = j as f64 - fan.origin_pixel[1];
    if y < 0.0 || x / y < tl || x / y > tr {
        return false;
    }
    let d2 = x * x + y * y;
    !(d2 < fan.radius_start_pixel * fan.radius_start_pixel || d2 > fan.radius_stop_pixel * fan.radius_stop_pixel)
}

/// floor(a / b) for b != 0.
#[inline]
fn floor_div(a: i64, b: i64) -> i64 {
    let q = a / b;
    if a % b != 0 && ((a < 0) != (b < 0)) {
        q - 1
    } else {
        q
    }
}

/// The integers i with lo <= base + i d <= hi, as an inclusive range (empty: lo > hi).
#[inline]
fn affine_range(base: i64, d: i64, (lo, hi): (i64, i64)) -> (i64, i64) {
    const ALL: (i64, i64) = (i64::MIN / 4, i64::MAX / 4);
    if lo > hi {
        return (0, -1);
    }
    match d.signum() {
        0 if (lo..=hi).contains(&base) => ALL,
        0 => (0, -1),
        1 => (-floor_div(base - lo, d), floor_div(hi - base, d)),
        _ => (-floor_div(hi - base, -d), floor_div(base - lo, -d)),
    }
}

/// A z-range of the volume owned by one thread.
struct Part<'a, T> {
    z0: i64,
    z1: i64,
    values: &'a mut [T],
    acc: &'a mut [u16],
}

struct Ctx<'a, T> {
    p: &'a PlusPaste,
    dims: [i64; 3],
    /// voxel_from_pixel in f64 (NONE / PARTIAL).
    m: [[f64; 4]; 4],
    /// voxel_from_pixel in 14-bit fixed point (FULL).
    q: [[i64; 4]; 4],
    clip: [i64; 4],
    width: usize,
    height: usize,
    pixels: &'a [T],
}

const ONE: i64 = 1 << 14;

/// [`Compounding`] as const generic parameters.
const LATEST: u8 = 0;
const MEAN: u8 = 1;
const MAXIMUM: u8 = 2;

#[inline]
const fn compounding(mode: u8) -> Compounding {
    match mode {
        LATEST => Compounding::Latest,
        MEAN => Compounding::Mean,
        _ => Compounding::Maximum,
    }
}

#[inline]
fn fixed_mul(a: i64, b: i64) -> i64 {
    (a * b + 8192) >> 14
}

impl<T: Sample> Ctx<'_, T> {
    fn rejected(&self, v: T) -> bool {
        self.p.pixel_rejection_threshold.is_some_and(|t| v.to_f64() < t)
    }

    /// Walks pixels in PLUS's order (rows ascending, x ascending) and calls `f(i, j, v)`
    /// with the continuous voxel coordinate `v` (f64, or fixed point in `vq`). FULL visits
    /// only the pixels whose fixed-point coordinates lie within `lim` (inclusive, per
    /// axis): each row's range is solved exactly from its affine coordinates, so the
    /// pixels skipped are exactly those `f` would have refused, and a thread walks only
    /// the pixels that reach its slab.
    fn for_each_pixel(&self, lim: [(i64, i64); 3], mut f: impl FnMut(i64, i64, [f64; 3], [i64; 3])) {
        let m = &self.m;
        let q = &self.q;
        match self.p.optimization {
            Optimization::None => {
                let mask = PreparedMask::new(&self.p.mask, self.width, self.height);
                let fan = mask.has_fan();
                for j in self.clip[2]..=self.clip[3] {
                    for i in self.clip[0]..=self.clip[1] {
                        if fan && !mask.contains(i, j) {
                            continue;
                        }
                        let (x, y) = (i as f64, j as f64);
                        let v = [0, 1, 2].map(|r| ((m[r][0] * x + m[r][1] * y) + m[r][2] * 0.0) + m[r][3]);
                        f(i, j, v, [0; 3]);
                    }
                }
            }
            Optimization::Partial => {
                for j in 0..self.height as i64 {
                    for (xs, xe) in row_segments(&self.p.mask, self.clip, self.width, j) {
                        let y = j as f64;
                        let base = [0, 1, 2].map(|r| (m[r][3] + 0.0 * m[r][2]) + y * m[r][1]);
                        for i in xs..=xe {
                            let x = i as f64;
                            let v = [0, 1, 2].map(|r| base[r] + x * m[r][0]);
                            f(i, j, v, [0; 3]);
                        }
                    }
                }
            }
            Optimization::Full => self.full_segments(lim, |j, xs, xe, base| {
                for i in xs..=xe {
                    let vq = [0, 1, 2].map(|r| base[r] + i * q[r][0]);
                    f(i, j, [0.0; 3], vq);
                }
            }),
        }
    }

    /// FULL's row segments in PLUS's order, each cut to the pixels whose fixed-point
    /// coordinates lie within `lim` (solved exactly from the row's affine coordinates):
    /// `f(j, xs, xe, base)` with `xs <= xe` and `base[r] = q[r][3] + j q[r][1]` (pixel i's
    /// coordinate r is `base[r] + i q[r][0]`).
    fn full_segments(&self, lim: [(i64, i64); 3], mut f: impl FnMut(i64, i64, i64, [i64; 3])) {
        let q = &self.q;
        for j in 0..self.height as i64 {
            for (xs, xe) in row_segments(&self.p.mask, self.clip, self.width, j) {
                let base = [0, 1, 2].map(|r| q[r][3] + j * q[r][1]);
                let (mut xs, mut xe) = (xs, xe);
                for r in 0..3 {
                    let (a, b) = affine_range(base[r], q[r][0], lim[r]);
                    (xs, xe) = (xs.max(a), xe.min(b));
                }
                if xs <= xe {
                    f(j, xs, xe, base);
                }
            }
        }
    }

    fn paste_nn(&self, part: &mut Part<'_, T>) {
        let [nx, ny, _] = self.dims;
        let full = self.p.optimization == Optimization::Full;
        let none = self.p.optimization == Optimization::None;
        let mode = self.p.compounding;
        let w = self.width as i64;
        // (vq + 8192) >> 14 in [lo, hi)  <=>  lo * ONE - 8192 <= vq <= hi * ONE - 8193.
        let lim = [(0, nx), (0, ny), (part.z0, part.z1)].map(|(lo, hi)| (lo * ONE - 8192, hi * ONE - 8193));
        if full {
            match mode {
                Compounding::Latest => self.paste_nn_full::<LATEST>(part, lim),
                Compounding::Mean => self.paste_nn_full::<MEAN>(part, lim),
                Compounding::Maximum => self.paste_nn_full::<MAXIMUM>(part, lim),
            }
            return;
        }
        self.for_each_pixel(lim, |i, j, v, vq| {
            let idx = if full { vq.map(|c| (c + 8192) >> 14) } else { v.map(plus_round) };
            if idx[2] < part.z0 || idx[2] >= part.z1 {
                return;
            }
            if idx[0] < 0 || idx[0] >= nx || idx[1] < 0 || idx[1] >= ny {
                return;
            }
            let input = self.pixels[(j * w + i) as usize];
            if self.rejected(input) {
                return;
            }
            let o = (((idx[2] - part.z0) * ny + idx[1]) * nx + idx[0]) as usize;
            nn_update(mode, none, input, &mut part.values[o], &mut part.acc[o]);
        });
    }

    /// FULL nearest neighbour: every pixel walked lies inside this thread's part (the
    /// ranges are exact); one copy per compounding mode. Each row segment goes in two
    /// passes: the first steps the fixed-point coordinates by the pixel's column of `q`
    /// (integers: the same values as `base + i q`) and cuts the segment into runs of
    /// pixels that hit one voxel (branch-free: a run's entry is rewritten until the voxel
    /// changes); the second loads each run's voxel once and folds the run's pixels into it
    /// in order ([`nn_run`]), so the updates and their order are the per-pixel walk's and
    /// consecutive hits of one voxel do not wait on its store and reload.
    fn paste_nn_full<const MODE: u8>(&self, part: &mut Part<'_, T>, lim: [(i64, i64); 3]) {
        let [nx, ny, _] = self.dims;
        let w = self.width as i64;
        let q = self.q;
        let step = [q[0][0], q[1][0], q[2][0]];
        let threshold = self.p.pixel_rejection_threshold;
        let (z0, values, acc) = (part.z0, &mut *part.values, &mut *part.acc);
        // (voxel, first pixel) of each run, and one spare entry the first pass writes.
        let mut runs: Vec<(usize, usize)> = vec![(0, 0); self.width + 1];
        self.full_segments(lim, |j, xs, xe, base| {
            let Some(row) = self.pixels.get((j * w + xs) as usize..=(j * w + xe) as usize) else { return };
            // Rounding offset folded in, z0 taken off the z coordinate in fixed point (a
            // multiple of ONE, so the shift gives idx - z0 exactly).
            let mut vq = [0, 1, 2].map(|r| base[r] + xs * step[r] + 8192);
            vq[2] -= z0 * ONE;
            let (mut n_runs, mut last) = (0, usize::MAX);
            for k in 0..row.len() {
                let o = (((vq[2] >> 14) * ny + (vq[1] >> 14)) * nx + (vq[0] >> 14)) as usize;
                vq = [vq[0] + step[0], vq[1] + step[1], vq[2] + step[2]];
                // n_runs <= k < runs.len() - 1.
                if let Some(run) = runs.get_mut(n_runs) {
                    *run = (o, k);
                }
                n_runs += usize::from(o != last);
                last = o;
            }
            for r in 0..n_runs {
                let (o, start) = runs[r];
                let end = runs.get(r + 1).filter(|_| r + 1 < n_runs).map_or(row.len(), |next| next.1);
                if let (Some(v), Some(a), Some(inputs)) = (values.get_mut(o), acc.get_mut(o), row.get(start..end)) {
                    nn_run::<T, MODE>(inputs, threshold, v, a);
                }
            }
        });
    }

    fn paste_linear(&self, part: &mut Part<'_, T>) {
        let [nx, ny, nz] = self.dims;
        let full = self.p.optimization == Optimization::Full;
        let mode = self.p.compounding;
        let w = self.width as i64;
        // The cell's corners i0 = vq >> 14 >= 0 and i1 = ceil(vq / ONE) < n:
        // 0 <= vq <= (n - 1) ONE; in z also i1 >= z0 and i0 < z1.
        let lim = [
            (0, (nx - 1) * ONE),
            (0, (ny - 1) * ONE),
            (((part.z0 - 1) * ONE + 1).max(0), ((nz - 1) * ONE).min(part.z1 * ONE - 1)),
        ];
        if full {
            // One copy of the loop per compounding mode, so the update has no branch on it.
            match self.p.compounding {
                Compounding::Latest => self.paste_linear_full::<LATEST>(part, lim),
                Compounding::Mean => self.paste_linear_full::<MEAN>(part, lim),
                Compounding::Maximum => self.paste_linear_full::<MAXIMUM>(part, lim),
            }
            return;
        }
        self.for_each_pixel(lim, |i, j, v, vq| {
            // Cell corner, fraction (f64 or fixed) per axis.
            let (i0, ff, fq) = if full {
                (vq.map(|c| c >> 14), [0.0; 3], vq.map(|c| c & (ONE - 1)))
            } else {
                let i0 = v.map(plus_floor);
                (i0, [0, 1, 2].map(|a| v[a] - i0[a] as f64), [0; 3])
            };
            let i1 = if full {
                [0, 1, 2].map(|a| i0[a] + (fq[a] != 0) as i64)
            } else {
                [0, 1, 2].map(|a| i0[a] + (ff[a] != 0.0) as i64)
            };
            if i0[0] < 0 || i0[1] < 0 || i0[2] < 0 || i1[0] >= nx || i1[1] >= ny || i1[2] >= nz {
                return;
            }
            if i1[2] < part.z0 || i0[2] >= part.z1 {
                return;
            }
            let input = self.pixels[(j * w + i) as usize];
            if self.rejected(input) {
                return;
            }
            for c in (0..8).rev() {
                let b = [(c >> 2) & 1, (c >> 1) & 1, c & 1];
                let z = i0[2] + b[2] as i64;
                if z < part.z0 || z >= part.z1 {
                    continue;
                }
                let o = (((z - part.z0) * ny + i0[1] + b[1] as i64) * nx + i0[0] + b[0] as i64) as usize;
                if full {
                    let fac = [0, 1, 2].map(|a| if b[a] == 1 { fq[a] } else { ONE - fq[a] });
                    let wq = fixed_mul(fac[0], fixed_mul(fac[1], fac[2]));
                    if wq == 0 {
                        continue;
                    }
                    self.update_linear_fixed(mode, input, wq, &mut part.values[o], &mut part.acc[o]);
                } else {
                    let fac = [0, 1, 2].map(|a| if b[a] == 1 { ff[a] } else { 1.0 - ff[a] });
                    let wf = fac[0] * (fac[1] * fac[2]);
                    if wf == 0.0 {
                        continue;
                    }
                    update_linear_f64(mode, input, wf, &mut part.values[o], &mut part.acc[o]);
                }
            }
        });
    }

    /// FULL trilinear splat: every pixel walked has its whole cell inside the grid and
    /// part of it in this thread's slab (the ranges are exact); the corner weights are
    /// PLUS's, fixed_mul(x, fixed_mul(y, z)), with the y-z products made once per pixel.
    fn paste_linear_full<const MODE: u8>(&self, part: &mut Part<'_, T>, lim: [(i64, i64); 3]) {
        let [nx, ny, _] = self.dims;
        let mode = compounding(MODE);
        let w = self.width as i64;
        let plane = nx * ny;
        self.for_each_pixel(lim, |i, j, _, vq| {
            let input = self.pixels[(j * w + i) as usize];
            if self.rejected(input) {
                return;
            }
            let i0 = vq.map(|c| c >> 14);
            let f = vq.map(|c| c & (ONE - 1));
            let (fx, fy, fz) = ([ONE - f[0], f[0]], [ONE - f[1], f[1]], [ONE - f[2], f[2]]);
            let base = ((i0[2] - part.z0) * ny + i0[1]) * nx + i0[0];
            // PLUS's corner order (z fastest, descending) does not matter: the corners are
            // distinct voxels.
            for bz in 0..2 {
                let z = i0[2] + bz as i64;
                if fz[bz] == 0 || z < part.z0 || z >= part.z1 {
                    continue;
                }
                for by in 0..2 {
                    let yz = fixed_mul(fy[by], fz[bz]);
                    for bx in 0..2 {
                        let wq = fixed_mul(fx[bx], yz);
                        if wq == 0 {
                            continue;
                        }
                        let o = (base + bz as i64 * plane + by as i64 * nx + bx as i64) as usize;
                        self.update_linear_fixed(mode, input, wq, &mut part.values[o], &mut part.acc[o]);
                    }
                }
            }
        });
    }

    #[inline]
    fn update_linear_fixed(&self, mode: Compounding, input: T, wq: i64, out: &mut T, acc: &mut u16) {
        match mode {
            Compounding::Maximum | Compounding::Latest => {
                if wq >= ONE / 8 && (mode == Compounding::Latest || input > *out) {
                    *out = input;
                    *acc = ((wq + 32) >> 6).min(65535) as u16;
                }
            }
            Compounding::Mean => {
                let a = *acc as i64;
                if T::INTEGER {
                    let num = wq * (input.to_f64() as i64) + 64 * a * (out.to_f64() as i64);
                    let den = wq + 64 * a;
                    let q = round_ties_even(16384.0 * (num as f64 / den as f64)) as i64;
                    *out = T::from_i64((q + 8192) >> 14);
                } else {
                    let wf = wq as f32 / ONE as f32;
                    let r = a as f32 / 256.0;
                    let s = wf + r;
                    *out = T::from_f64_trunc(((wf * input.to_f32() + r * out.to_f32()) / s) as f64);
                }
                *acc = (a + ((wq + 32) >> 6)).min(65535) as u16;
            }
        }
    }
}

/// PLUS's nearest-neighbour updates of one voxel by a run of pixels in turn, those below
/// `reject_below` skipped: [`nn_update`] for each, where MEAN's count is whole hits
/// (a multiple of 256 below saturation, as only NN MEAN writes it) and no pixel is
/// rejected through [`Sample::nn_mean_whole_run`], the same quotients without a division
/// for u8.
#[inline]
fn nn_run<T: Sample, const MODE: u8>(inputs: &[T], reject_below: Option<f64>, out: &mut T, acc: &mut u16) {
    let (mut v, mut a) = (*out, *acc);
    let mut rest = inputs;
    if MODE == MEAN && a % 256 == 0 && reject_below.is_none() {
        // m: hits so far + 1, while the count stays below PLUS's saturation (a <= 65279).
        let m = a as u32 / 256 + 1;
        if let Some((x, taken)) = T::nn_mean_whole_run(rest, v, m) {
            v = x;
            a = ((m - 1) as usize + taken).min(255) as u16 * 256;
            rest = rest.get(taken..).unwrap_or_default();
        }
    }
    for &input in rest {
        if !reject_below.is_some_and(|t| input.to_f64() < t) {
            nn_update(compounding(MODE), false, input, &mut v, &mut a);
        }
    }
    (*out, *acc) = (v, a);
}

/// PLUS's nearest-neighbour update of one voxel (`none`: NONE's saturating counter for
/// LATEST / MAXIMUM).
#[inline]
fn nn_update<T: Sample>(mode: Compounding, none: bool, input: T, out: &mut T, acc: &mut u16) {
    match mode {
        Compounding::Mean => {
            let a = *acc as u32;
            if a <= 65279 {
                let n = a + 256;
                *out = T::nn_mean(input, *out, a, n);
                *acc = if n < 65535 { n as u16 } else { 65535 };
            } else {
                *out = T::from_f64_trunc(input.to_f64() / 256.0 + out.to_f64() * 255.0 / 256.0);
            }
        }
        Compounding::Latest | Compounding::Maximum => {
            if mode == Compounding::Latest || input > *out {
                *out = input;
            }
            *acc = if none { acc.saturating_add(256) } else { 256 };
        }
    }
}

#[inline]
fn update_linear_f64<T: Sample>(mode: Compounding, input: T, w: f64, out: &mut T, acc: &mut u16) {
    match mode {
        Compounding::Maximum | Compounding::Latest => {
            if w >= 0.125 && (mode == Compounding::Latest || input > *out) {
                *out = input;
                *acc = plus_round(256.0 * w).clamp(0, 65535) as u16;
            }
        }
        Compounding::Mean => {
            let r = *acc as f64 / 256.0;
            let a = w + r;
            *out = T::from_f64_plus_round((w * input.to_f64() + r * out.to_f64()) / a);
            let a256 = 256.0 * a;
            *acc = if a256 < 65535.0 { plus_round(a256) as u16 } else { 65535 };
        }
    }
}

/// Pastes one frame into the buffer with PLUS's arithmetic, using up to `threads` threads
/// (the result is the same for any count). Returns the region that may have changed.
pub fn paste_frame<T: Sample>(
    buffer: &mut ReconBuffer<T>,
    frame: &Frame<'_, T>,
    params: &PlusPaste,
    threads: usize,
) -> Result<Option<DirtyRegion>, ReconError> {
    frame.validate()?;
    let grid = buffer.grid;
    let clip = params.mask.clip_extent(frame.width, frame.height);
    if clip[0] > clip[1] || clip[2] > clip[3] {
        return Ok(None);
    }
    let quad = frame.quad([clip[0] as f64, clip[1] as f64], [clip[2] as f64, clip[3] as f64]);
    let bounds = quad.bounds();
    let pad = grid.spacing_mm * 1.0;
    let voxels = grid.voxels_within(bounds.min - pad, bounds.max + pad);
    if voxels.is_empty() {
        return Ok(None);
    }
    let m = grid.voxel_from_reference().mul_mat(&frame.reference_from_image).m;
    // Far but intersecting poses: keep fixed-point products well inside i64.
    let limit = (1i64 << 40) as f64;
    if m.iter().flatten().any(|x| x.abs() * 16384.0 * (frame.width + frame.height) as f64 > limit) {
        return Err(ReconError::BadParameter {
            name: "pose",
            message: format!("frame {}: voxel coordinates exceed the fixed-point range", frame.number),
        });
    }
    let q = m.map(|row| row.map(|x| (x * 16384.0).round_ties_even() as i64));
    let dims = grid.dims.map(|d| d as i64);
    let ctx = Ctx { p: params, dims, m, q, clip, width: frame.width, height: frame.height, pixels: frame.pixels };
    let plane = grid.dims[0] * grid.dims[1];
    // Split only the z-range the frame can reach, into one slab per thread.
    let (zlo, zhi) = (voxels.lo[2].max(0) as usize, (voxels.hi[2] + 1).min(dims[2]) as usize);
    let threads = threads.max(1).min(zhi - zlo);
    let run = |part: &mut Part<'_, T>| match params.interpolation {
        Interpolation::NearestNeighbor => ctx.paste_nn(part),
        Interpolation::Linear => ctx.paste_linear(part),
    };
    if threads <= 1 {
        let mut part = Part { z0: 0, z1: dims[2], values: &mut buffer.values, acc: &mut buffer.acc };
        run(&mut part);
    } else {
        let step = (zhi - zlo).div_ceil(threads);
        let (_, values) = buffer.values.split_at_mut(zlo * plane);
        let (_, acc) = buffer.acc.split_at_mut(zlo * plane);
        let mut parts: Vec<Part<'_, T>> = values[..(zhi - zlo) * plane]
            .chunks_mut(step * plane)
            .zip(acc[..(zhi - zlo) * plane].chunks_mut(step * plane))
            .enumerate()
            .map(|(n, (v, a))| {
                let z0 = (zlo + n * step) as i64;
                Part { z0, z1: z0 + (v.len() / plane) as i64, values: v, acc: a }
            })
            .collect();
        parts.par_iter_mut().for_each(run);
    }
    let s = grid.spacing_mm;
    let reach_mm = (s.x * s.x + s.y * s.y + s.z * s.z).sqrt();
    Ok(Some(DirtyRegion { voxels, slab: geom::Slab { prev: quad, curr: quad }, reach_mm }))
}

#[cfg(test)]
#[path = "plus_tests.rs"]
mod tests;
