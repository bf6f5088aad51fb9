//! Direct (uncached) casting on the scalar path: every ray sampled and composited in
//! one pass, the image in bands of 8 rows walked in 8 x 8 tiles (neighbouring rays share
//! cache lines of the volume), over / additive with empty-block skipping and early ray
//! termination, MIP as the largest scalar classified once; the same lanes fill a
//! value-shaded or MIP ray's index leaves of the ray cache. Also the f64 reference the scalar
//! path is measured against. A render can be cancelled between bands; a cancelled
//! render returns nothing.

use std::sync::atomic::{AtomicBool, Ordering};

use geom::{Grid, Vec3};
use rayon::prelude::*;

use crate::cache::LeafWriter;
use crate::composite::{CompositeMode, EARLY_TERMINATION_ALPHA};
use crate::lanes::{self, LaneRay, Lanes, LanesFn};
use crate::normals::PhongTable;
use crate::scalar::{
    march_all, march_max_with, march_visible, table_index, BlockRanges, FixedRay, Located, Sampler, ScalarTable,
    Visibility,
};
use crate::shade::Material;
use crate::shade::Rgba;
use crate::spans::RaySpans;
use crate::tf::{corrected_opacity, TransferFunction};
use geom::Progress;

mod counts;
mod packet;

pub(crate) use counts::count_samples;

/// Rows per band (and the tile side).
const TILE: usize = 8;

/// What a scalar-path ray needs besides its span.
#[derive(Clone, Copy)]
pub(crate) struct ScalarScene<'a> {
    pub sampler: Sampler<'a>,
    pub table: &'a ScalarTable,
    pub visible: &'a Visibility,
    pub ranges: &'a BlockRanges,
    /// Phong: the normal codes per voxel and the factors per code.
    pub phong: Option<(&'a [u16], &'a PhongTable)>,
}

impl ScalarScene<'_> {
    /// The classified (and, with Phong, shaded) premultiplied sample of value `v` at `l`.
    #[inline(always)]
    pub fn sample(&self, v: u32, l: &Located) -> Rgba {
        match self.phong {
            None => self.table.over(v),
            Some((codes, pt)) => {
                let (c, a) = self.table.color_alpha(v);
                if a == 0.0 {
                    return [0.0; 4];
                }
                let [d, sp] = self.sampler.interpolate2(l, |i| pt.factors[codes[i] as usize]);
                let m = pt.material;
                let shade = m.ambient + m.diffuse * d;
                let ch = |c: f32| (c * shade + m.specular * sp).min(1.0) * a;
                [ch(c[0]), ch(c[1]), ch(c[2]), a]
            }
        }
    }
}

/// A ray's first sample and per-sample step in continuous voxel coordinates (every path
/// samples at `u0 + k * du`).
#[inline(always)]
pub(crate) fn voxel_ray(
    ray: &crate::camera::Ray,
    t_enter: f64,
    step_mm: f64,
    origin: Vec3,
    inv_s: [f64; 3],
) -> ([f64; 3], [f64; 3]) {
    let o = ray.at(t_enter);
    let u0 = [(o.x - origin.x) * inv_s[0], (o.y - origin.y) * inv_s[1], (o.z - origin.z) * inv_s[2]];
    let du = [ray.dir.x * step_mm * inv_s[0], ray.dir.y * step_mm * inv_s[1], ray.dir.z * step_mm * inv_s[2]];
    (u0, du)
}

/// The fixed-point ray of pixel `p`, from the grid's origin and reciprocal spacing
/// (`1 / mm` per axis, made once for many rays).
#[inline(always)]
pub(crate) fn fixed_ray_with(spans: &RaySpans, p: usize, origin: Vec3, inv_s: [f64; 3]) -> FixedRay {
    let (u0, du) = voxel_ray(&spans.rays[p], spans.t_enter[p], spans.step_mm, origin, inv_s);
    FixedRay::new(u0, du)
}

/// One pixel of the scalar path, direct. A value-shaded or MIP ray samples the run of
/// its samples that need no clamping in runs of eight ([`crate::lanes`]) and the few
/// before and after it one by one, carrying the composite across: the same pixel bit for
/// bit. Compiled for the best instruction set this CPU has ([`lanes::dispatch`]); a band
/// of rows of a direct cast calls [`cast_pixel_simd`] inside one dispatch instead.
pub(crate) fn cast_pixel(scene: &ScalarScene<'_>, mode: CompositeMode, ray: &FixedRay, n: u32) -> Rgba {
    lanes::dispatch(PixelCast { scene, mode, ray, n })
}

/// [`cast_pixel`] with the lanes of the instruction set `simd` stands for (inside
/// [`lanes::dispatch`]): the same pixel.
#[inline(always)]
pub(crate) fn cast_pixel_simd<S: pulp::Simd>(
    simd: S,
    scene: &ScalarScene<'_>,
    mode: CompositeMode,
    ray: &FixedRay,
    n: u32,
) -> Rgba {
    lanes::with_lanes(simd, PixelCast { scene, mode, ray, n })
}

/// One pixel's cast, as a dispatch runs it: compiled for an instruction set
/// (`pulp::WithSimd`, through [`cast_pixel_simd`]) and in its lanes ([`lanes::LanesFn`]).
#[derive(Clone, Copy)]
pub(crate) struct PixelCast<'a, 'b> {
    pub scene: &'a ScalarScene<'b>,
    pub mode: CompositeMode,
    pub ray: &'a FixedRay,
    pub n: u32,
}

impl pulp::WithSimd for PixelCast<'_, '_> {
    type Output = Rgba;
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) -> Rgba {
        lanes::with_lanes(simd, self)
    }
}

impl LanesFn<Rgba> for PixelCast<'_, '_> {
    #[inline(always)]
    fn call<O: Lanes>(self, ops: O) -> Rgba {
        cast_pixel_counted(ops, self.scene, self.mode, self.ray, self.n, |_| {})
    }
}

/// Samples `[a, b]` of a value-shaded or MIP ray into its index leaves: the samples that
/// need no clamping in runs of eight ([`crate::lanes`]), the few at either end one by one;
/// the leaves of the one-by-one march, bit for bit. With `visible` (over / additive) a
/// sample in a hidden block is `SKIPPED`; without (MIP) every sample is kept. Compiled for
/// the best instruction set this CPU has ([`lanes::dispatch`]).
pub(crate) struct IndexFill<'a, 'b, 'w> {
    pub s: &'a Sampler<'b>,
    pub visible: Option<&'a Visibility>,
    pub ray: &'a FixedRay,
    pub a: u32,
    pub b: u32,
    pub w: &'a mut LeafWriter<'w, u16>,
}

impl pulp::WithSimd for IndexFill<'_, '_, '_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        lanes::with_lanes(simd, self)
    }
}

impl LanesFn<()> for IndexFill<'_, '_, '_> {
    #[inline(always)]
    fn call<O: Lanes>(self, ops: O) {
        let IndexFill { s, visible, ray, a, b, w } = self;
        let Some((lr, (lo, hi))) =
            LaneRay::new(ops, s, ray).and_then(|lr| Some((lr, lanes::inside_span(s, ray, a, b)?)))
        else {
            fill_one_by_one(s, visible, ray, a, b, w);
            return;
        };
        if lo > a {
            fill_one_by_one(s, visible, ray, a, lo - 1, w);
        }
        match visible {
            Some(visible) => lanes::march_indices(s, visible, &lr, lo, hi, |k, n, index, block| {
                for j in 0..n {
                    if visible.block[block[j] as usize] != 0 {
                        w.set(k as usize + j, index[j] as u16);
                    }
                }
                true
            }),
            None => lanes::march_all_indices(s, &lr, lo, hi, |k, n, index| {
                for j in 0..n {
                    w.set(k as usize + j, index[j] as u16);
                }
            }),
        }
        if hi < b {
            fill_one_by_one(s, visible, ray, hi + 1, b, w);
        }
    }
}

/// [`IndexFill`] one sample at a time (what it does at a ray's clamped ends, and what the
/// cache was filled with before the lanes).
#[inline(always)]
pub(crate) fn fill_one_by_one(
    s: &Sampler<'_>,
    visible: Option<&Visibility>,
    ray: &FixedRay,
    a: u32,
    b: u32,
    w: &mut LeafWriter<'_, u16>,
) {
    match visible {
        Some(visible) => march_visible(s, visible, ray, a, b, |k, v, _| {
            w.set(k as usize, table_index(v) as u16);
            true
        }),
        None => march_all(s, ray, a, b, |k, v| w.set(k as usize, table_index(v) as u16)),
    }
}

/// [`cast_pixel`] in the lanes `ops`, calling `taken(m)` for every `m` samples it
/// interpolates (the benchmarks' counts).
#[inline(always)]
pub(crate) fn cast_pixel_counted<O: Lanes>(
    ops: O,
    scene: &ScalarScene<'_>,
    mode: CompositeMode,
    ray: &FixedRay,
    n: u32,
    mut taken: impl FnMut(usize),
) -> Rgba {
    if n == 0 {
        return [0.0; 4];
    }
    let s = &scene.sampler;
    let lanes = (scene.phong.is_none() || mode == CompositeMode::Mip)
        .then(|| LaneRay::new(ops, s, ray))
        .flatten()
        .and_then(|lr| Some((lr, lanes::inside_span(s, ray, 0, n - 1)?)));
    // Samples [0, lo) one by one, [lo, hi] in lanes, (hi, n) one by one.
    let (lo, hi) = lanes.as_ref().map_or((n, n - 1), |(_, r)| *r);
    match mode {
        CompositeMode::Mip => {
            let mut best = if lo > 0 { march_max_with(s, scene.ranges, ray, 0, lo - 1, || taken(1)) } else { 0 };
            if let Some((lr, _)) = &lanes {
                best = best.max(lanes::march_max(s, scene.ranges, lr, lo, hi, &mut taken));
            }
            if hi + 1 < n {
                best = best.max(march_max_with(s, scene.ranges, ray, hi + 1, n - 1, || taken(1)));
            }
            scene.table.mip(best)
        }
        CompositeMode::Additive | CompositeMode::Over => {
            let over = mode == CompositeMode::Over;
            let mut front = Front::EMPTY;
            if lo > 0 {
                front = one_by_one(scene, over, ray, front, 0, lo - 1, &mut taken);
            }
            if let Some((lr, _)) = &lanes {
                if !front.done(over) {
                    front = cast_lanes(scene, over, lr, front, lo, hi, &mut taken);
                }
            }
            if hi + 1 < n && !front.done(over) {
                front = one_by_one(scene, over, ray, front, hi + 1, n - 1, &mut taken);
            }
            front.acc
        }
    }
}

/// `front` continued over the samples `[a, b]` of `ray` one by one (over or additive),
/// calling `taken(1)` for each sample computed.
#[inline(always)]
fn one_by_one(
    scene: &ScalarScene<'_>,
    over: bool,
    ray: &FixedRay,
    mut front: Front,
    a: u32,
    b: u32,
    taken: &mut impl FnMut(usize),
) -> Front {
    march_visible(&scene.sampler, scene.visible, ray, a, b, |_, v, l| {
        taken(1);
        front.add(scene.sample(v, l), over)
    });
    front
}

/// A ray's composite so far, front to back, and for "over" the transmittance left (the
/// product of one minus the opacity of its samples so far): an "over" sample adds
/// `t * sample` and multiplies `t` by one minus its opacity, so consecutive samples
/// depend on each other through one multiply (and one add), where the composite's own
/// opacity (`acc += (1 - acc.a) * sample`) chains a subtract, a multiply and an add.
#[derive(Clone, Copy)]
struct Front {
    acc: Rgba,
    t: f32,
}

impl Front {
    const EMPTY: Front = Front { acc: [0.0; 4], t: 1.0 };

    /// Adds sample `x` behind (over) or to (additive) the composite; false once an
    /// "over" ray is opaque to [`EARLY_TERMINATION_ALPHA`].
    #[inline(always)]
    fn add(&mut self, x: Rgba, over: bool) -> bool {
        if over {
            self.behind(x);
            !self.done(true)
        } else {
            self.acc = [self.acc[0] + x[0], self.acc[1] + x[1], self.acc[2] + x[2], self.acc[3] + x[3]];
            true
        }
    }

    /// Adds sample `x` behind the composite ("over"), whatever its opacity. The
    /// composite's opacity never falls (it gains `t * x.a >= 0`).
    #[inline(always)]
    fn behind(&mut self, x: Rgba) {
        let t = self.t;
        self.acc = [self.acc[0] + t * x[0], self.acc[1] + t * x[1], self.acc[2] + t * x[2], self.acc[3] + t * x[3]];
        self.t = t * (1.0 - x[3]);
    }

    /// True when an "over" ray can stop.
    #[inline(always)]
    fn done(&self, over: bool) -> bool {
        over && self.acc[3] >= EARLY_TERMINATION_ALPHA as f32
    }
}

/// The value-shaded over (or additive) composite `front` continued over the samples
/// `[a, b]` in runs of eight: the one-by-one loop's arithmetic, sample by sample.
#[inline(always)]
fn cast_lanes<O: Lanes>(
    scene: &ScalarScene<'_>,
    over: bool,
    lr: &LaneRay<O>,
    front: Front,
    a: u32,
    b: u32,
    taken: impl FnMut(usize),
) -> Front {
    if over {
        lanes_composite::<true, O>(scene, lr, front, a, b, taken)
    } else {
        lanes_composite::<false, O>(scene, lr, front, a, b, taken)
    }
}

/// [`cast_lanes`] for one mode (`OVER` or additive).
#[inline(always)]
fn lanes_composite<const OVER: bool, O: Lanes>(
    scene: &ScalarScene<'_>,
    lr: &LaneRay<O>,
    front: Front,
    a: u32,
    b: u32,
    mut taken: impl FnMut(usize),
) -> Front {
    let Some(table) = scene.table.over_padded() else { return front };
    let mask = table.len() - 1;
    let mut front = front;
    // Each run composited in locals (kept in registers), the state stored once a run.
    lanes::march_indices(&scene.sampler, scene.visible, lr, a, b, |_, n, index, _| {
        taken(n);
        if OVER {
            // The run composited without a look at the opacity: the opacity never falls
            // as samples are added, so when the run ends below the threshold no sample of
            // it reached it, and these are the bits of the sample-by-sample loop below
            // (which redoes the run when it does not).
            let mut f = front;
            for &i in &index[..n] {
                f.behind(table[i as usize & mask]);
            }
            if !f.done(true) {
                front = f;
                return true;
            }
        }
        let mut f = front;
        for &i in &index[..n] {
            if !f.add(table[i as usize & mask], OVER) {
                front = f;
                return false;
            }
        }
        front = f;
        true
    });
    front
}

/// One band of rows of a direct cast, as [`lanes::dispatch`] runs it (compiled for each
/// instruction set: everything it calls is inlined into it).
struct Band<'a, 'b> {
    scene: &'a ScalarScene<'b>,
    spans: &'a RaySpans,
    mode: CompositeMode,
    origin: Vec3,
    inv_s: [f64; 3],
    rows: &'a mut [Rgba],
    y0: usize,
    band_h: usize,
    /// Eight rays at once ([`packet::packets_pay`]).
    packets: bool,
    /// What MIP packets leap by.
    mip_bound: Option<&'a packet::MipBound>,
}

impl pulp::WithSimd for Band<'_, '_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        if self.packets {
            lanes::with_lanes(simd, self);
            return;
        }
        let w = self.spans.width;
        for x0 in (0..w).step_by(TILE) {
            for dy in 0..self.band_h {
                for x in x0..(x0 + TILE).min(w) {
                    let p = (self.y0 + dy) * w + x;
                    let ray = fixed_ray_with(self.spans, p, self.origin, self.inv_s);
                    self.rows[dy * w + x] = cast_pixel_simd(simd, self.scene, self.mode, &ray, self.spans.count[p]);
                }
            }
        }
    }
}

impl Band<'_, '_> {
    /// How its packets composite.
    #[inline(always)]
    fn how(&self) -> packet::PacketMode<'_> {
        packet::PacketMode { mode: self.mode, mip_bound: self.mip_bound }
    }
}

/// The band in packets ([`packet`]): each tile's row of eight rays at once.
impl LanesFn<()> for Band<'_, '_> {
    #[inline(always)]
    fn call<O: Lanes>(self, ops: O) {
        let w = self.spans.width;
        for x0 in (0..w).step_by(TILE) {
            let m = TILE.min(w - x0);
            for dy in 0..self.band_h {
                let p0 = (self.y0 + dy) * w + x0;
                let at = |j: usize| (p0 + j).min(p0 + m - 1);
                let rays = std::array::from_fn(|j| fixed_ray_with(self.spans, at(j), self.origin, self.inv_s));
                let n = std::array::from_fn(|j| if j < m { self.spans.count[at(j)] } else { 0 });
                let px = packet::cast_packet(ops, self.scene, self.how(), &rays, &n, m, &mut |_| {});
                self.rows[dy * w + x0..][..m].copy_from_slice(&px[..m]);
            }
        }
    }
}

/// Casts every ray of `spans`; `None` when `cancel` was set before the last band.
pub(crate) fn cast_image(
    scene: &ScalarScene<'_>,
    spans: &RaySpans,
    grid: &Grid,
    mode: CompositeMode,
    cancel: Option<&AtomicBool>,
    progress: Option<&Progress>,
) -> Option<Vec<Rgba>> {
    let (w, h) = (spans.width, spans.height);
    let mut image = vec![[0f32; 4]; w * h];
    if let Some(p) = progress {
        p.begin("rays", w * h);
    }
    let cancelled = AtomicBool::new(false);
    let s = grid.spacing_mm;
    let inv_s = [1.0 / s.x, 1.0 / s.y, 1.0 / s.z];
    let packets = packet::packets_pay(scene, mode);
    let mip_bound = packet::MipBound::for_packets(packets, mode, scene);
    let mip_bound = mip_bound.as_ref();
    image.par_chunks_mut(w * TILE).enumerate().for_each(|(band, rows)| {
        if cancelled.load(Ordering::Relaxed) || cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            cancelled.store(true, Ordering::Relaxed);
            return;
        }
        let y0 = band * TILE;
        let band_h = rows.len() / w;
        let origin = grid.origin_mm;
        lanes::dispatch(Band { scene, spans, mode, origin, inv_s, rows, y0, band_h, packets, mip_bound });
        if let Some(pr) = progress {
            pr.advance(rows.len());
        }
    });
    (!cancelled.load(Ordering::Relaxed)).then_some(image)
}

/// The f64 reference of the scalar path: f64 trilinear scalar samples at the same points
/// (`u0 + k * du`), the transfer function evaluated exactly at each sample (opacity
/// corrected for the step), f64 compositing, no skipping, no early termination; MIP
/// classifies the largest sample with the uncorrected opacity. With `phong` (material,
/// unit vector towards the light), each sample's diffuse and specular factors are the
/// trilinear interpolation of its cell's voxels' exact factors (unquantised normals) and
/// shade the sample's colour before it is premultiplied (MIP is not shaded).
pub fn render_scalar_reference(
    data: &[u8],
    grid: &Grid,
    spans: &RaySpans,
    tf: &TransferFunction,
    mode: CompositeMode,
    phong: Option<(Material, Vec3)>,
) -> Vec<Rgba> {
    let d = grid.dims;
    let unit = tf.opacity_unit_mm.unwrap_or(grid.min_spacing_mm());
    let s = grid.spacing_mm;
    let inv_s = [1.0 / s.x, 1.0 / s.y, 1.0 / s.z];
    // Trilinear interpolation of `at` (a function of the corner offsets) at `u`.
    let trilinear = |u: [f64; 3], at: &dyn Fn([usize; 3]) -> f64| -> f64 {
        let mut i0 = [0usize; 3];
        let mut f = [0f64; 3];
        for a in 0..3 {
            let c = u[a].clamp(0.0, (d[a] - 1) as f64);
            i0[a] = (c as usize).min(d[a] - 2);
            f[a] = c - i0[a] as f64;
        }
        let at = |i: usize, j: usize, k: usize| at([i0[0] + i, i0[1] + j, i0[2] + k]);
        let lx = |j, k| at(0, j, k) + (at(1, j, k) - at(0, j, k)) * f[0];
        let ly = |k| lx(0, k) + (lx(1, k) - lx(0, k)) * f[1];
        ly(0) + (ly(1) - ly(0)) * f[2]
    };
    let value = |u: [f64; 3]| trilinear(u, &|c| data[grid.index(c[0], c[1], c[2])] as f64);
    let factor = |c: [usize; 3], which: usize| -> f64 {
        let Some((m, light)) = phong else { return 0.0 };
        let g = crate::normals::gradient(data, d, s, c[0], c[1], c[2]);
        let len = ((g[0] * g[0] + g[1] * g[1] + g[2] * g[2]) as f64).sqrt();
        if len <= 1e-6 {
            return if which == 0 { 1.0 } else { 0.0 };
        }
        let dot = ((g[0] as f64 * light.x + g[1] as f64 * light.y + g[2] as f64 * light.z) / len).abs();
        if which == 0 {
            dot
        } else {
            dot.powf(m.power as f64)
        }
    };
    let classify = |v: f64, step: Option<f64>| -> [f64; 4] {
        let c = tf.color_at(v as f32);
        let a0 = tf.opacity_at(v as f32).clamp(0.0, 1.0);
        let a = match step {
            Some(st) => corrected_opacity(a0, st, unit) as f64,
            None => a0 as f64,
        };
        [c[0] as f64 * a, c[1] as f64 * a, c[2] as f64 * a, a]
    };
    (0..spans.rays.len())
        .into_par_iter()
        .map(|p| {
            let n = spans.count[p];
            if n == 0 {
                return [0.0; 4];
            }
            let (u0, du) = voxel_ray(&spans.rays[p], spans.t_enter[p], spans.step_mm, grid.origin_mm, inv_s);
            let point = |k: u32| {
                let k = k as f64;
                [u0[0] + k * du[0], u0[1] + k * du[1], u0[2] + k * du[2]]
            };
            let shaded = |k: u32| -> [f64; 4] {
                let u = point(k);
                let c = classify(value(u), Some(spans.step_mm));
                let Some((m, _)) = phong else { return c };
                if c[3] == 0.0 {
                    return [0.0; 4];
                }
                let (dif, spec) = (trilinear(u, &|c| factor(c, 0)), trilinear(u, &|c| factor(c, 1)));
                let shade = m.ambient as f64 + m.diffuse as f64 * dif;
                let ch = |x: f64| (x / c[3] * shade + m.specular as f64 * spec).min(1.0) * c[3];
                [ch(c[0]), ch(c[1]), ch(c[2]), c[3]]
            };
            let acc = match mode {
                CompositeMode::Mip => classify((0..n).map(|k| value(point(k))).fold(0.0, f64::max), None),
                _ => (0..n).fold([0f64; 4], |acc, k| mode.combine(acc, shaded(k))),
            };
            acc.map(|v| v as f32)
        })
        .collect()
}
