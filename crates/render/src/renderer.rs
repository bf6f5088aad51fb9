//! The incremental renderer (paper figure 4): a fixed view, a shade buffer in the
//! reference frame, a ray cache per pixel. `full` renders everything (view, transfer
//! function or shading change); `update` takes a reconstruction's dirty region, reshades
//! only the dirty voxels (plus the gradient margin), clips every ray to the region whose
//! samples can have changed, resamples only there and recomposites only touched rays.
//!
//! Invariant that makes incremental == full: a sample is resampled iff its 8 trilinear
//! neighbours may include a reshaded voxel; reshaded voxels are the dirty box grown by one;
//! the dirty region's `reach_mm` bounds how far from the slab a changed voxel can lie.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

use geom::{Aabb, Grid, Slab, Vec3, VoxelBox};

use rayon::prelude::*;

use crate::cache::{CacheKind, RayCache};
use crate::camera::Camera;
use crate::clip::{merge, ConvexRegion, DBuffer, ResampleRegion};
use crate::composite::{to_rgba8, CompositeMode};
use crate::shade::{Rgba, ShadeBuffer, Shading};
use crate::spans::RaySpans;
use crate::tf::{Classifier, TransferFunction};
use crate::volume::{Scalars, VolumeView};

/// Two headlight directions closer than this (unit vectors) shade alike: a zoom or pan
/// moves the view direction by rounding only.
const LIGHT_TOLERANCE: f64 = 1e-12;

/// How rays are clipped to the region an update resamples (`none`, `cyrus-beck`,
/// `d-buffer`; the default is the D-buffer).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Clipping {
    /// Resample every sample of every ray.
    None,
    /// Cyrus-Beck per ray.
    CyrusBeck,
    /// D-buffer scan conversion.
    #[default]
    DBuffer,
}

/// How far a full render is, for a progress bar on another thread: `done` of `total`
/// ray passes (every pixel is sampled, then composited); both 0 while shading.
#[derive(Debug, Default)]
pub struct Progress {
    /// Ray passes finished.
    pub done: AtomicUsize,
    /// Ray passes of this render (2 per pixel with a ray); 0 until the rays start.
    pub total: AtomicUsize,
}

impl Progress {
    /// Fraction done, 0..1, or `None` before the rays start (while shading).
    pub fn fraction(&self) -> Option<f64> {
        let total = self.total.load(Ordering::Relaxed);
        (total > 0).then(|| (self.done.load(Ordering::Relaxed) as f64 / total as f64).min(1.0))
    }
}

/// Everything that defines an image (changing any of it means a full render).
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    /// The camera and image size.
    pub camera: Camera,
    /// Transfer function.
    pub tf: TransferFunction,
    /// Shading.
    pub shading: Shading,
    /// Compositing.
    pub mode: CompositeMode,
    /// Sample step, in voxels of the smallest spacing.
    pub step_voxels: f64,
    /// Ray clipping for updates.
    pub clipping: Clipping,
    /// Ray cache.
    pub cache: CacheKind,
}

impl RenderSettings {
    /// The default ray step, voxels of the smallest spacing.
    pub const DEFAULT_STEP_VOXELS: f64 = 1.0;
}

/// What an update changed in the volume (from the reconstruction's dirty regions).
#[derive(Clone, Debug, PartialEq)]
pub struct VolumeChange {
    /// Voxels whose values may have changed.
    pub voxels: VoxelBox,
    /// The slabs of the slices merged into this update (one, unless the worker merged
    /// frames that waited).
    pub slabs: Vec<Slab>,
    /// Every changed voxel centre lies within this distance of its slab's hull, mm.
    pub reach_mm: f64,
}

/// Most slabs whose joint hull bounds a merged update; beyond this only the dirty box does.
const MAX_HULL_SLABS: usize = 8;

/// Milliseconds per stage of one update or full render.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    /// Classification and shading.
    pub shade_ms: f64,
    /// Ray clipping.
    pub clip_ms: f64,
    /// Ray sampling.
    pub sample_ms: f64,
    /// Ray compositing.
    pub composite_ms: f64,
    /// Rays resampled.
    pub rays: usize,
    /// Samples taken.
    pub samples: usize,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// An incremental renderer for one view of one volume grid.
pub struct IncrementalRenderer {
    settings: RenderSettings,
    classifier: Classifier,
    light: Vec3,
    spans: RaySpans,
    shade: ShadeBuffer,
    cache: RayCache,
    /// One D-buffer per convex piece of the resample region.
    dbuffers: [DBuffer; 2],
    /// Per pixel up to two sample-index ranges to resample (empty = (1, 0)).
    ranges: Vec<[(u32, u32); 2]>,
    /// Pixels whose `ranges` entry is not empty.
    live: Vec<u32>,
    /// One bit per pixel, all clear between updates: collects the D-buffer's touched
    /// pixels in ascending order without sorting them.
    marks: Vec<u64>,
    image: Vec<Rgba>,
    /// The geometry of the volumes this renderer takes.
    grid: Grid,
    /// Reported during full renders, when set.
    progress: Option<Arc<Progress>>,
}

/// A ray's first sample and per-sample step in continuous voxel coordinates (both the
/// incremental and the direct path sample at `u0 + k * du`, bit for bit the same points).
#[inline]
fn voxel_ray(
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

fn inv(s: Vec3) -> [f64; 3] {
    [1.0 / s.x, 1.0 / s.y, 1.0 / s.z]
}

impl IncrementalRenderer {
    /// A renderer for volumes of `vol`'s geometry (nothing is rendered yet).
    pub fn new(settings: RenderSettings, vol: &VolumeView<'_>) -> Self {
        let step_mm = settings.step_voxels.max(1e-3) * vol.grid.min_spacing_mm();
        let classifier =
            Classifier::new(&settings.tf, step_mm, vol.grid.min_spacing_mm(), matches!(vol.data, Scalars::U8(_)));
        let spans = RaySpans::new(&settings.camera, &vol.grid.bounds(), step_mm);
        let cache = RayCache::new(settings.cache, &spans);
        let (f, _, _) = settings.camera.basis();
        let (w, h) = (settings.camera.width, settings.camera.height);
        IncrementalRenderer {
            classifier,
            light: -f,
            shade: ShadeBuffer::new(vol.grid.dims),
            cache,
            dbuffers: [DBuffer::new(w, h), DBuffer::new(w, h)],
            ranges: vec![[(1, 0); 2]; w * h],
            live: Vec::new(),
            marks: Vec::new(),
            image: vec![[0.0; 4]; w * h],
            spans,
            grid: vol.grid,
            settings,
            progress: None,
        }
    }

    /// Reports the progress of full renders (and reconfigurations) into `p`.
    pub fn set_progress(&mut self, p: Arc<Progress>) {
        self.progress = Some(p);
    }

    /// The settings.
    pub fn settings(&self) -> &RenderSettings {
        &self.settings
    }

    /// The ray spans.
    pub fn spans(&self) -> &RaySpans {
        &self.spans
    }

    /// Bytes held by the ray cache.
    pub fn cache_bytes(&self) -> usize {
        self.cache.bytes()
    }

    /// The current image (premultiplied RGBA, row 0 at the top).
    pub fn image(&self) -> &[Rgba] {
        &self.image
    }

    /// The current image as 8-bit RGBA.
    pub fn image_rgba8(&self) -> Vec<u8> {
        self.image.iter().flat_map(|p| to_rgba8(*p)).collect()
    }

    /// Renders everything: shade all voxels, sample every ray, composite every pixel.
    pub fn full(&mut self, vol: &VolumeView<'_>) -> StageTimings {
        let mut t = StageTimings::default();
        if let Some(p) = &self.progress {
            p.total.store(0, Ordering::Relaxed);
            p.done.store(0, Ordering::Relaxed);
        }
        let s0 = Instant::now();
        self.shade.clear_occupancy();
        self.shade.update(vol, &self.classifier, self.settings.shading, self.light, &VoxelBox::whole(self.grid.dims));
        t.shade_ms = ms(s0);
        self.resample(None, &mut t);
        t
    }

    /// Takes new `settings` without re-shading when only what lies after the shade buffer
    /// changed (camera, compositing, clipping, cache): the transfer function, the ray step
    /// and the shading must be equal, and for Phong also the light (the headlight follows
    /// the view direction, so an orbit re-shades; a pan or zoom does not). Re-samples and
    /// re-composites every ray; the image equals a new renderer's full render (bit for bit
    /// with value shading; Phong keeps a light within 1e-12 of the new one). `None`, and
    /// nothing changed, when the shade buffer would change: build a new renderer.
    pub fn reconfigure(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>) -> Option<StageTimings> {
        let (f, _, _) = settings.camera.basis();
        let light = -f;
        let keeps_shade = settings.tf == self.settings.tf
            && settings.step_voxels == self.settings.step_voxels
            && settings.shading == self.settings.shading
            && (matches!(settings.shading, Shading::Value) || (light - self.light).length() < LIGHT_TOLERANCE)
            && vol.grid == self.grid;
        if !keeps_shade {
            return None;
        }
        let step_mm = settings.step_voxels.max(1e-3) * vol.grid.min_spacing_mm();
        let (w, h) = (settings.camera.width, settings.camera.height);
        self.spans = RaySpans::new(&settings.camera, &vol.grid.bounds(), step_mm);
        self.cache = RayCache::new(settings.cache, &self.spans);
        self.dbuffers = [DBuffer::new(w, h), DBuffer::new(w, h)];
        self.ranges = vec![[(1, 0); 2]; w * h];
        self.live.clear();
        self.image = vec![[0.0; 4]; w * h];
        self.settings = settings.clone();
        let mut t = StageTimings::default();
        self.resample(None, &mut t);
        Some(t)
    }

    /// Applies one volume change incrementally.
    pub fn update(&mut self, vol: &VolumeView<'_>, change: &VolumeChange) -> StageTimings {
        let mut t = StageTimings::default();
        if change.voxels.is_empty() {
            return t;
        }
        let s0 = Instant::now();
        let reshade = change.voxels.dilate_within(1, self.grid.dims);
        self.shade.update(vol, &self.classifier, self.settings.shading, self.light, &reshade);
        t.shade_ms = ms(s0);
        // Samples whose trilinear cell touches a reshaded voxel.
        let (origin_mm, spacing_mm) = (self.grid.origin_mm, self.grid.spacing_mm);
        let lo = Vec3::from_array([0, 1, 2].map(|a| origin_mm.get(a) + (reshade.lo[a] - 1) as f64 * spacing_mm.get(a)));
        let hi = Vec3::from_array([0, 1, 2].map(|a| origin_mm.get(a) + (reshade.hi[a] + 1) as f64 * spacing_mm.get(a)));
        let vb = self.grid.bounds();
        let bounds = Aabb { min: lo.max(vb.min), max: hi.min(vb.max) };
        let diag = spacing_mm.length();
        let margin = change.reach_mm + 2.0 * diag + 1e-6;
        let region = match change.slabs.as_slice() {
            [one] => ResampleRegion::around_slab(one, margin, &bounds),
            many if many.len() <= MAX_HULL_SLABS => {
                // Merged frames: one convex piece around every slice's corners.
                let pts: Vec<Vec3> =
                    many.iter().flat_map(|s| s.prev.corners.into_iter().chain(s.curr.corners)).collect();
                ResampleRegion { pieces: vec![ConvexRegion::around_points(&pts, margin, &bounds)] }
            }
            _ => ResampleRegion { pieces: vec![ConvexRegion::from_box(&bounds)] },
        };
        self.resample(Some(&region), &mut t);
        t
    }

    /// Resamples inside `region` (everything when `None`) and recomposites touched rays.
    fn resample(&mut self, region: Option<&ResampleRegion>, t: &mut StageTimings) {
        let w = self.spans.width;
        let n = w * self.spans.height;
        // Clip: per pixel up to two sample-index ranges.
        let c0 = Instant::now();
        const EMPTY: [(u32, u32); 2] = [(1, 0), (1, 0)];
        let mut ranges = std::mem::take(&mut self.ranges);
        ranges.resize(n, EMPTY);
        let spans = &self.spans;
        let to_idx = |p: usize, iv: (f64, f64)| spans.index_range(p, iv.0, iv.1).unwrap_or((1, 0));
        match (region, self.settings.clipping) {
            (None, _) | (Some(_), Clipping::None) => {
                ranges.par_iter_mut().enumerate().for_each(|(p, r)| {
                    if spans.count[p] > 0 {
                        r[0] = (0, spans.count[p] - 1);
                    }
                });
            }
            (Some(reg), Clipping::CyrusBeck) => {
                let cam = &self.settings.camera;
                ranges.par_iter_mut().enumerate().for_each(|(p, r)| {
                    let iv = reg.cyrus_beck(&spans.rays[p], Some(cam));
                    *r = [to_idx(p, iv[0]), to_idx(p, iv[1])];
                });
            }
            (Some(reg), Clipping::DBuffer) => {
                // Only the pixels set last time can hold stale ranges.
                for &p in &self.live {
                    ranges[p as usize] = EMPTY;
                }
                for (db, piece) in
                    self.dbuffers.iter_mut().zip(reg.pieces.iter().map(Some).chain(std::iter::repeat(None)))
                {
                    match piece {
                        Some(piece) => db.scan(piece, &self.settings.camera, spans),
                        None => db.clear(),
                    }
                }
                let [d0, d1] = &self.dbuffers;
                for &p in d0.touched().iter().chain(d1.touched()) {
                    let p = p as usize;
                    let iv = merge([d0.intervals(p)[0], d1.intervals(p)[0]]);
                    ranges[p] = [to_idx(p, iv[0]), to_idx(p, iv[1])];
                }
            }
        }
        self.live.clear();
        match (region, self.settings.clipping) {
            (Some(_), Clipping::DBuffer) => {
                // The touched pixels of both pieces, in ascending order and each once: set
                // their bits, then read the words back (cost ~ touched + span / 64).
                let [d0, d1] = &self.dbuffers;
                self.marks.resize(n.div_ceil(64), 0);
                let (mut lo, mut hi) = (usize::MAX, 0usize);
                for &p in d0.touched().iter().chain(d1.touched()) {
                    if ranges[p as usize] != EMPTY {
                        let w = p as usize / 64;
                        self.marks[w] |= 1 << (p % 64);
                        (lo, hi) = (lo.min(w), hi.max(w));
                    }
                }
                for w in lo..=hi.min(self.marks.len().saturating_sub(1)) {
                    let mut bits = std::mem::take(&mut self.marks[w]);
                    while bits != 0 {
                        self.live.push((w * 64) as u32 + bits.trailing_zeros());
                        bits &= bits - 1;
                    }
                }
            }
            _ => self.live.extend((0..n as u32).filter(|&p| ranges[p as usize] != EMPTY)),
        }
        t.clip_ms = ms(c0);
        let live = std::mem::take(&mut self.live);
        let progress = if region.is_none() { self.progress.as_deref() } else { None };
        if let Some(p) = progress {
            p.done.store(0, Ordering::Relaxed);
            p.total.store(2 * live.len(), Ordering::Relaxed);
        }
        // One shared counter update per 64 pixels keeps the threads off one cache line.
        let tick = |pixel: usize| {
            if let Some(p) = progress.filter(|_| pixel.is_multiple_of(64)) {
                p.done.fetch_add(64, Ordering::Relaxed);
            }
        };
        // Sample, then composite, per pixel; rows in parallel. Stage times are summed
        // over threads and scaled to wall time.
        let mode = self.settings.mode;
        let shade = &self.shade;
        let (origin, inv_s) = (self.grid.origin_mm, inv(self.grid.spacing_mm));
        let step = spans.step_mm;
        let ranges_ref = &ranges[..];
        // Pass 1: sample into the cache leaves. Pass 2: recomposite touched rays.
        let s0 = Instant::now();
        self.cache.par_pixels(w, &live, &mut self.image, |p, pc| {
            let r = ranges_ref[p];
            let (u0, du) = voxel_ray(&spans.rays[p], spans.t_enter[p], step, origin, inv_s);
            let leaves = pc.leaves();
            for &(a, b) in &r {
                if a <= b {
                    shade.march(u0, du, a, b, true, |k, v| leaves[k as usize] = v);
                }
            }
            tick(p);
            None
        });
        t.sample_ms = ms(s0);
        let c0 = Instant::now();
        self.cache.par_pixels(w, &live, &mut self.image, |p, pc| {
            let r = ranges_ref[p];
            tick(p);
            let (lo, hi) = match (r[0].0 <= r[0].1, r[1].0 <= r[1].1) {
                (true, true) => (r[0].0.min(r[1].0), r[0].1.max(r[1].1)),
                (true, false) => r[0],
                (false, true) => r[1],
                (false, false) => return None,
            };
            Some(pc.refresh(mode, lo as usize, hi as usize))
        });
        t.composite_ms = ms(c0);
        if let Some(p) = progress {
            p.done.store(2 * live.len(), Ordering::Relaxed);
        }
        self.live = live;
        t.rays = self.live.len();
        t.samples = self
            .live
            .iter()
            .map(|&p| {
                ranges[p as usize].iter().map(|&(a, b)| if a <= b { (b - a + 1) as usize } else { 0 }).sum::<usize>()
            })
            .sum();
        self.ranges = ranges;
    }
}

/// Opacity at which a direct "over" render stops a ray: what lies behind can change the
/// pixel by at most 1e-5 per channel, ten times below the incremental == full tolerance.
pub const EARLY_TERMINATION_ALPHA: f64 = 1.0 - 1e-5;

/// Renders `vol` with no cache: every ray sampled and composited front to back (f64
/// accumulation; "over" rays stop at [`EARLY_TERMINATION_ALPHA`]): the reference full render.
pub fn render_direct(settings: &RenderSettings, vol: &VolumeView<'_>) -> Vec<Rgba> {
    render_direct_timed(settings, vol).0
}

/// [`render_direct`] with the time spent shading and ray casting (ms).
pub fn render_direct_timed(settings: &RenderSettings, vol: &VolumeView<'_>) -> (Vec<Rgba>, f64, f64) {
    let t0 = Instant::now();
    let step_mm = settings.step_voxels.max(1e-3) * vol.grid.min_spacing_mm();
    let classifier =
        Classifier::new(&settings.tf, step_mm, vol.grid.min_spacing_mm(), matches!(vol.data, Scalars::U8(_)));
    let mut shade = ShadeBuffer::new(vol.grid.dims);
    let (f, _, _) = settings.camera.basis();
    shade.update(vol, &classifier, settings.shading, -f, &VoxelBox::whole(vol.grid.dims));
    let shade_ms = ms(t0);
    let t1 = Instant::now();
    let spans = RaySpans::new(&settings.camera, &vol.grid.bounds(), step_mm);
    let (origin, inv_s) = (vol.grid.origin_mm, inv(vol.grid.spacing_mm));
    let mode = settings.mode;
    let img = (0..spans.rays.len())
        .into_par_iter()
        .map(|p| {
            let ray = spans.rays[p];
            let (u0, du) = voxel_ray(&ray, spans.t_enter[p], spans.step_mm, origin, inv_s);
            let mut acc = [0f64; 4];
            if spans.count[p] > 0 {
                let ert = mode == CompositeMode::Over;
                shade.march_while(u0, du, 0, spans.count[p] - 1, false, |_, s| {
                    acc = mode.combine(acc, s.map(f64::from));
                    !(ert && acc[3] >= EARLY_TERMINATION_ALPHA)
                });
            }
            acc.map(|v| v as f32)
        })
        .collect();
    (img, shade_ms, ms(t1))
}
