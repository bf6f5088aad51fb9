//! The incremental renderer (paper figure 4): a fixed view, a shade buffer in the
//! reference frame, a ray cache per pixel. `full` renders everything (view, transfer
//! function or shading change); `update` takes a reconstruction's dirty region, reshades
//! only the dirty voxels (plus the gradient margin), clips every ray to the region whose
//! samples can have changed, resamples only there and recomposites only touched rays.
//!
//! Invariant that makes incremental == full: a sample is resampled iff its 8 trilinear
//! neighbours may include a reshaded voxel; reshaded voxels are the dirty box grown by one;
//! the dirty region's `reach_mm` bounds how far from the slab a changed voxel can lie.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

use geom::{Aabb, Grid, Slab, Vec3, VoxelBox};

use rayon::prelude::*;

use crate::cache::{CacheKind, Leaves, RayCache};
use crate::camera::Camera;
use crate::cast::{cast_image, fixed_ray, voxel_ray, ScalarScene};
use crate::clip::{merge, ConvexRegion, DBuffer, ResampleRegion};
use crate::composite::{to_rgba8, CompositeMode};
use crate::normals::{NormalBuffer, PhongTable};
use crate::scalar::{
    march_all, march_visible, table_index, update_visibility, visibility, BlockRanges, Sampler, ScalarTable,
    Visibility, SKIPPED,
};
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

/// Where ray samples come from (`scalar` or `shaded`; the default is `scalar`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sampling {
    /// Post-classification: trilinear samples of the u8 scalar volume classified by a
    /// table of the transfer function, empty blocks skipped; MIP of the scalar (the fast
    /// path; used for value shading of u8 volumes, otherwise `shaded` is used).
    #[default]
    Scalar,
    /// Pre-classification: trilinear samples of the shade buffer (colour and opacity per
    /// voxel, paper section 2.2); MIP per channel of the classified samples. The
    /// reference path, and the one Phong shading and float volumes use.
    Shaded,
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
    /// Where samples come from.
    pub sampling: Sampling,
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

/// The scalar path's per-volume and per-transfer-function state.
struct ScalarState {
    table: ScalarTable,
    ranges: BlockRanges,
    visible: Visibility,
    /// Phong only: the normal codes (per volume) and the factor table (per light).
    normals: Option<NormalBuffer>,
    phong: Option<PhongTable>,
}

impl ScalarState {
    /// Everything for `settings` over the whole volume.
    fn new(settings: &RenderSettings, vol: &VolumeView<'_>, light: Vec3) -> Self {
        let data = u8_data(vol);
        let table = ScalarTable::new(&settings.tf, step_mm(settings, &vol.grid), vol.grid.min_spacing_mm());
        let ranges = BlockRanges::new(data, vol.grid.dims);
        let visible = visibility(&ranges, &table);
        let mut st = ScalarState { table, ranges, visible, normals: None, phong: None };
        st.set_shading(settings, vol, light);
        st
    }

    /// Makes the normals and the factor table `settings`' shading needs (dropped for
    /// value shading; MIP is not shaded); the normals are kept across lights and
    /// materials.
    fn set_shading(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>, light: Vec3) {
        match settings.shading {
            Shading::Phong(_) if settings.mode == CompositeMode::Mip => self.phong = None,
            Shading::Value => (self.normals, self.phong) = (None, None),
            Shading::Phong(m) => {
                let normals = self.normals.get_or_insert_with(|| NormalBuffer::new(vol.grid.dims, vol.grid.spacing_mm));
                normals.ensure(u8_data(vol), &self.visible.block, None);
                let l = [light.x as f32, light.y as f32, light.z as f32];
                if self.phong.as_ref().is_none_or(|p| p.material != m || p.light != l) {
                    self.phong = Some(PhongTable::new(light, m));
                }
            }
        }
    }

    /// The scene a cast samples.
    fn scene<'a>(&'a self, sampler: Sampler<'a>) -> ScalarScene<'a> {
        let phong = match (&self.normals, &self.phong) {
            (Some(n), Some(p)) => Some((&n.code[..], p)),
            _ => None,
        };
        ScalarScene { sampler, table: &self.table, visible: &self.visible, ranges: &self.ranges, phong }
    }
}

/// True when `settings` render `vol` on the scalar path (scalar sampling of a u8 volume
/// of at least 2 voxels an axis).
pub fn uses_scalar_path(settings: &RenderSettings, vol: &VolumeView<'_>) -> bool {
    settings.sampling == Sampling::Scalar && matches!(vol.data, Scalars::U8(_)) && vol.grid.dims.iter().all(|&d| d >= 2)
}

fn step_mm(settings: &RenderSettings, grid: &Grid) -> f64 {
    settings.step_voxels.max(1e-3) * grid.min_spacing_mm()
}

fn u8_data<'a>(vol: &VolumeView<'a>) -> &'a [u8] {
    match vol.data {
        Scalars::U8(d) => d,
        Scalars::F32(_) => &[],
    }
}

/// An incremental renderer for one view of one volume grid.
pub struct IncrementalRenderer {
    settings: RenderSettings,
    classifier: Classifier,
    light: Vec3,
    spans: RaySpans,
    /// The shade buffer (shaded path only; made on first use).
    shade: Option<ShadeBuffer>,
    /// Whether this renderer samples the scalar volume.
    scalar_path: bool,
    /// The scalar path's tables and blocks (made by the first full render or update).
    scalar: Option<ScalarState>,
    /// The ray cache, made by the first update after a full render (a view or transfer
    /// function change renders directly on the scalar path and leaves it unmade).
    cache: Option<RayCache>,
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
    /// False after a cancelled full render: the image is not of the current settings.
    complete: bool,
    /// The geometry of the volumes this renderer takes.
    grid: Grid,
    /// Reported during full renders, when set.
    progress: Option<Arc<Progress>>,
    /// When set (by another thread), a direct full render stops and publishes nothing.
    cancel: Option<Arc<AtomicBool>>,
    /// True while [`IncrementalRenderer::prepare_cache`] runs (the cancel flag stops it).
    filling_ahead: bool,
    /// `prepare_cache` ran since the last direct cast.
    ahead_tried: bool,
}

fn inv(s: Vec3) -> [f64; 3] {
    [1.0 / s.x, 1.0 / s.y, 1.0 / s.z]
}

impl IncrementalRenderer {
    /// A renderer for volumes of `vol`'s geometry (nothing is rendered yet).
    pub fn new(settings: RenderSettings, vol: &VolumeView<'_>) -> Self {
        let step_mm = step_mm(&settings, &vol.grid);
        let classifier =
            Classifier::new(&settings.tf, step_mm, vol.grid.min_spacing_mm(), matches!(vol.data, Scalars::U8(_)));
        let spans = RaySpans::new(&settings.camera, &vol.grid.bounds(), step_mm);
        let (f, _, _) = settings.camera.basis();
        let (w, h) = (settings.camera.width, settings.camera.height);
        IncrementalRenderer {
            classifier,
            light: -f,
            shade: None,
            scalar_path: uses_scalar_path(&settings, vol),
            scalar: None,
            cache: None,
            dbuffers: [DBuffer::new(w, h), DBuffer::new(w, h)],
            ranges: vec![[(1, 0); 2]; w * h],
            live: Vec::new(),
            marks: Vec::new(),
            image: vec![[0.0; 4]; w * h],
            complete: true,
            spans,
            grid: vol.grid,
            settings,
            progress: None,
            cancel: None,
            filling_ahead: false,
            ahead_tried: false,
        }
    }

    /// Reports the progress of full renders (and reconfigurations) into `p`.
    pub fn set_progress(&mut self, p: Arc<Progress>) {
        self.progress = Some(p);
    }

    /// Full renders on the scalar path stop, leaving the image as it was, once `flag` is
    /// set (by another thread); the caller clears it before the next render.
    pub fn set_cancel(&mut self, flag: Arc<AtomicBool>) {
        self.cancel = Some(flag);
    }

    /// The settings.
    pub fn settings(&self) -> &RenderSettings {
        &self.settings
    }

    /// The ray spans.
    pub fn spans(&self) -> &RaySpans {
        &self.spans
    }

    /// True when this renderer samples the scalar volume (see [`Sampling`]).
    pub fn is_scalar_path(&self) -> bool {
        self.scalar_path
    }

    /// False when the last full render was cancelled: the image is not of the settings.
    pub fn is_complete(&self) -> bool {
        self.complete
    }

    /// Bytes held by the ray cache (0 until an update made it).
    pub fn cache_bytes(&self) -> usize {
        self.cache.as_ref().map_or(0, RayCache::bytes)
    }

    /// Bytes held by the shade buffer, or on the scalar path by its block tables.
    pub fn volume_state_bytes(&self) -> usize {
        let shade = self.shade.as_ref().map_or(0, |s| s.data.len() * std::mem::size_of::<Rgba>());
        let scalar = self.scalar.as_ref().map_or(0, |s| s.ranges.range.len() * 3);
        shade + scalar
    }

    /// The current image (premultiplied RGBA, row 0 at the top).
    pub fn image(&self) -> &[Rgba] {
        &self.image
    }

    /// The current image as 8-bit RGBA.
    pub fn image_rgba8(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.write_rgba8(&mut out);
        out
    }

    /// The current image as 8-bit RGBA into `out` (resized; its allocation reused).
    pub fn write_rgba8(&self, out: &mut Vec<u8>) {
        out.resize(self.image.len() * 4, 0);
        out.par_chunks_mut(4 * 4096).zip(self.image.par_chunks(4096)).for_each(|(o, px)| {
            for (o, p) in o.chunks_exact_mut(4).zip(px) {
                o.copy_from_slice(&to_rgba8(*p));
            }
        });
    }

    fn reset_progress(&self) {
        if let Some(p) = &self.progress {
            p.total.store(0, Ordering::Relaxed);
            p.done.store(0, Ordering::Relaxed);
        }
    }

    /// Renders everything: on the scalar path, block ranges of the whole volume and a
    /// direct cast of every ray (the ray cache is made by the next update); on the shaded
    /// path, shade all voxels, sample every ray into the cache, composite every pixel.
    pub fn full(&mut self, vol: &VolumeView<'_>) -> StageTimings {
        let mut t = StageTimings::default();
        self.reset_progress();
        let s0 = Instant::now();
        if self.scalar_path {
            self.scalar = Some(ScalarState::new(&self.settings, vol, self.light));
            self.cache = None;
            t.shade_ms = ms(s0);
            self.cast_direct(vol, &mut t);
            return t;
        }
        let dims = self.grid.dims;
        let shade = self.shade.get_or_insert_with(|| ShadeBuffer::new(dims));
        shade.clear_occupancy();
        shade.update(vol, &self.classifier, self.settings.shading, self.light, &VoxelBox::whole(dims));
        t.shade_ms = ms(s0);
        self.resample(vol, None, &mut t);
        t
    }

    /// The scalar path's direct cast of every ray into the image (kept as it was, and
    /// marked incomplete, when cancelled).
    fn cast_direct(&mut self, vol: &VolumeView<'_>, t: &mut StageTimings) {
        let s0 = Instant::now();
        let (Some(st), Some(sampler)) = (&self.scalar, Sampler::new(u8_data(vol), self.grid.dims)) else {
            return;
        };
        let scene = st.scene(sampler);
        let img = cast_image(
            &scene,
            &self.spans,
            &self.grid,
            self.settings.mode,
            self.cancel.as_deref(),
            self.progress.as_deref(),
        );
        self.complete = img.is_some();
        self.ahead_tried = false;
        if let Some(img) = img {
            self.image = img;
        }
        t.sample_ms = ms(s0);
        t.rays = self.spans.count.iter().filter(|&&n| n > 0).count();
        t.samples = self.spans.total_samples();
    }

    /// A direct render of `settings` (another view, image size, step or transfer
    /// function of the same volume) on the scalar path, with this renderer's block ranges
    /// and nothing of its state changed but the normals it extends to the blocks
    /// `settings` shows: the preview shown while the user drags. `None` off the scalar
    /// path, before the first full render, for Phong before the first Phong render, or when
    /// cancelled.
    pub fn preview(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>) -> Option<Vec<Rgba>> {
        let st = self.scalar.as_mut().filter(|_| uses_scalar_path(settings, vol) && vol.grid == self.grid)?;
        let sampler = Sampler::new(u8_data(vol), self.grid.dims)?;
        let step_mm = step_mm(settings, &self.grid);
        let spans = RaySpans::new(&settings.camera, &self.grid.bounds(), step_mm);
        let same_table = settings.tf == self.settings.tf && step_mm == self.spans.step_mm;
        let (table, visible) = if same_table {
            (st.table.clone(), st.visible.clone())
        } else {
            let table = ScalarTable::new(&settings.tf, step_mm, self.grid.min_spacing_mm());
            let visible = visibility(&st.ranges, &table);
            (table, visible)
        };
        let (f, _, _) = settings.camera.basis();
        if let (Shading::Phong(_), Some(normals)) = (settings.shading, &mut st.normals) {
            // The normals are a cache: extending them to the blocks this TF shows is free
            // for the refinement that follows.
            normals.ensure(u8_data(vol), &visible.block, None);
        }
        let st = &*st;
        let phong = match settings.shading {
            Shading::Phong(_) if settings.mode == CompositeMode::Mip => None,
            Shading::Value => None,
            Shading::Phong(m) => {
                let normals = st.normals.as_ref()?;
                let l = [-f.x as f32, -f.y as f32, -f.z as f32];
                let table = match &st.phong {
                    Some(p) if p.material == m && p.light == l => p.clone(),
                    _ => PhongTable::new(-f, m),
                };
                Some((&normals.code[..], table))
            }
        };
        let phong_ref = phong.as_ref().map(|(c, t)| (*c, t));
        let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &st.ranges, phong: phong_ref };
        cast_image(&scene, &spans, &self.grid, settings.mode, self.cancel.as_deref(), None)
    }

    /// Takes new `settings` without redoing what they leave valid. On the scalar path
    /// any change but the volume's geometry or the path itself is taken: the block ranges
    /// stay (a transfer-function edit only rebuilds a table and re-tests the blocks) and
    /// every ray is cast again directly. On the shaded path the shade buffer stays when
    /// only what lies after it changed (camera, compositing, clipping, cache): the transfer
    /// function, the ray step and the shading must be equal, and for Phong also the light
    /// (the headlight follows the view direction, so an orbit re-shades; a pan or zoom
    /// does not); every ray is re-sampled and re-composited. The image equals a new
    /// renderer's full render (bit for bit on the scalar path and with value shading;
    /// Phong keeps a light within 1e-12 of the new one). `None`, and nothing changed, when
    /// the kept state would be wrong: build a new renderer.
    pub fn reconfigure(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>) -> Option<StageTimings> {
        let scalar_now = uses_scalar_path(settings, vol);
        if scalar_now != self.scalar_path || vol.grid != self.grid {
            return None;
        }
        let (f, _, _) = settings.camera.basis();
        let light = -f;
        let step_mm = step_mm(settings, &vol.grid);
        if scalar_now {
            self.reset_progress();
            if let Some(t) = self.recomposite_for_tf(settings, vol) {
                return Some(t);
            }
            let st = self.scalar.as_mut()?;
            let mut t = StageTimings::default();
            let s0 = Instant::now();
            if settings.tf != self.settings.tf || step_mm != self.spans.step_mm {
                st.table = ScalarTable::new(&settings.tf, step_mm, self.grid.min_spacing_mm());
                st.visible = visibility(&st.ranges, &st.table);
            }
            st.set_shading(settings, vol, light);
            t.shade_ms = ms(s0);
            self.classifier =
                Classifier::new(&settings.tf, step_mm, vol.grid.min_spacing_mm(), matches!(vol.data, Scalars::U8(_)));
            self.light = light;
            self.reset_view(settings, vol);
            self.cache = None;
            self.cast_direct(vol, &mut t);
            return Some(t);
        }
        let keeps_shade = settings.tf == self.settings.tf
            && settings.step_voxels == self.settings.step_voxels
            && settings.shading == self.settings.shading
            && (matches!(settings.shading, Shading::Value) || (light - self.light).length() < LIGHT_TOLERANCE);
        if !keeps_shade || self.shade.is_none() {
            return None;
        }
        self.reset_view(settings, vol);
        self.image = vec![[0.0; 4]; settings.camera.width * settings.camera.height];
        self.cache = None;
        let mut t = StageTimings::default();
        self.resample(vol, None, &mut t);
        Some(t)
    }

    /// A transfer-function edit with the ray cache in place (a sweep under way): when the
    /// cache keeps table indices and no block the new function shows was skipped under
    /// the old one (its visible blocks are a subset; always for MIP, whose cache keeps
    /// every sample), every ray is recomposited from the cache with the new table — no
    /// sample is taken again and the cache stays for the next update. `None` (nothing
    /// changed) otherwise.
    fn recomposite_for_tf(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>) -> Option<StageTimings> {
        let only_tf = settings.tf != self.settings.tf
            && RenderSettings { tf: settings.tf.clone(), ..self.settings.clone() } == *settings;
        let cache = self.cache.as_mut().filter(|c| only_tf && c.leaves == Leaves::Index)?;
        let st = self.scalar.as_mut().filter(|st| st.phong.is_none())?;
        let mut t = StageTimings::default();
        let s0 = Instant::now();
        let table = ScalarTable::new(&settings.tf, self.spans.step_mm, self.grid.min_spacing_mm());
        let visible = visibility(&st.ranges, &table);
        let mip = settings.mode == CompositeMode::Mip;
        if !mip && visible.block.iter().zip(&st.visible.block).any(|(new, old)| *new > *old) {
            return None;
        }
        (st.table, st.visible) = (table, visible);
        t.shade_ms = ms(s0);
        let c0 = Instant::now();
        let spans = &self.spans;
        let all: Vec<u32> = (0..spans.count.len() as u32).filter(|&p| spans.count[p as usize] > 0).collect();
        let (table, mode) = (&st.table, settings.mode);
        cache.par_pixels(spans.width, &all, &mut self.image, |_, pc| {
            let n = pc.len();
            Some(if mip {
                let root = pc.refresh_with(mode, 0, n - 1, |i| [i as f32, 0.0, 0.0, 0.0]);
                table.mip_at(root[0] as usize)
            } else {
                pc.refresh_with(mode, 0, n - 1, |i| table.over_at(i as usize))
            })
        });
        t.composite_ms = ms(c0);
        t.rays = all.len();
        self.classifier = Classifier::new(
            &settings.tf,
            self.spans.step_mm,
            vol.grid.min_spacing_mm(),
            matches!(vol.data, Scalars::U8(_)),
        );
        self.settings = settings.clone();
        self.complete = true;
        Some(t)
    }

    /// Makes the ray cache now if the scalar path has none (after a view change), so that
    /// the next transfer-function edit recomposites instead of casting; for a worker with
    /// nothing else to do. Stops, making nothing, once the cancel flag is set. True when a
    /// cache was made.
    pub fn prepare_cache(&mut self, vol: &VolumeView<'_>) -> bool {
        let cancelled = self.cancel.as_ref().is_some_and(|c| c.load(Ordering::Relaxed));
        if !self.scalar_path || self.cache.is_some() || self.scalar.is_none() || !self.complete || cancelled {
            return false;
        }
        if std::mem::replace(&mut self.ahead_tried, true) {
            // Tried since the last full render (and stopped): wait for the next one.
            return false;
        }
        let mut t = StageTimings::default();
        self.filling_ahead = true;
        self.resample(vol, None, &mut t);
        self.filling_ahead = false;
        if self.cancel.as_ref().is_some_and(|c| c.load(Ordering::Relaxed)) {
            // Possibly partial: forget it (the image is still the last full one's).
            self.cache = None;
            return false;
        }
        true
    }

    /// New spans, clip buffers and image for `settings`' camera.
    fn reset_view(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>) {
        let step_mm = step_mm(settings, &vol.grid);
        let (w, h) = (settings.camera.width, settings.camera.height);
        self.spans.remake(&settings.camera, &vol.grid.bounds(), step_mm);
        if self.dbuffers[0].fits(w, h) {
            self.dbuffers.iter_mut().for_each(DBuffer::clear);
        } else {
            self.dbuffers = [DBuffer::new(w, h), DBuffer::new(w, h)];
        }
        self.ranges.clear();
        self.ranges.resize(w * h, [(1, 0); 2]);
        self.live.clear();
        self.settings = settings.clone();
    }

    /// Applies one volume change incrementally (the first update after a full render on
    /// the scalar path samples every ray into the new cache).
    pub fn update(&mut self, vol: &VolumeView<'_>, change: &VolumeChange) -> StageTimings {
        let mut t = StageTimings::default();
        if change.voxels.is_empty() {
            return t;
        }
        let s0 = Instant::now();
        let reshade = change.voxels.dilate_within(1, self.grid.dims);
        if self.scalar_path {
            match &mut self.scalar {
                Some(st) => {
                    st.ranges.update(u8_data(vol), &change.voxels);
                    update_visibility(&mut st.visible, &st.ranges, &st.table, &change.voxels);
                    if let Some(n) = &mut st.normals {
                        n.invalidate(&reshade);
                        n.ensure(u8_data(vol), &st.visible.block, Some(&reshade));
                    }
                }
                None => self.scalar = Some(ScalarState::new(&self.settings, vol, self.light)),
            }
        } else {
            let dims = self.grid.dims;
            let shade = self.shade.get_or_insert_with(|| ShadeBuffer::new(dims));
            shade.update(vol, &self.classifier, self.settings.shading, self.light, &reshade);
        }
        t.shade_ms = ms(s0);
        if self.cache.is_none() {
            // No cache since the last full render: sample everything into a new one.
            self.resample(vol, None, &mut t);
            return t;
        }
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
        self.resample(vol, Some(&region), &mut t);
        t
    }

    /// Resamples inside `region` (everything when `None`) and recomposites touched rays.
    fn resample(&mut self, vol: &VolumeView<'_>, region: Option<&ResampleRegion>, t: &mut StageTimings) {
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
        let shade = self.shade.as_ref();
        let grid = self.grid;
        let (origin, inv_s) = (grid.origin_mm, inv(grid.spacing_mm));
        let step = spans.step_mm;
        let ranges_ref = &ranges[..];
        let scalar = match (&self.scalar, Sampler::new(u8_data(vol), grid.dims)) {
            (Some(st), Some(sampler)) if self.scalar_path => Some((st, sampler)),
            _ => None,
        };
        let mip_scalar = scalar.is_some() && mode == CompositeMode::Mip;
        // Value shading keeps table indices; Phong's shaded samples depend on the light.
        let phong_scalar = scalar.is_some_and(|(st, _)| st.phong.is_some());
        let leaves = if scalar.is_some() && !phong_scalar { Leaves::Index } else { Leaves::Rgba };
        let cache = self.cache.get_or_insert_with(|| RayCache::new(self.settings.cache, spans, leaves));
        // Only a cache made ahead of need stops for a newer render.
        let stop = self.cancel.as_deref().filter(|_| self.filling_ahead);
        let stopped = || stop.is_some_and(|c| c.load(Ordering::Relaxed));
        // Pass 1: sample into the cache leaves. Pass 2: recomposite touched rays.
        let s0 = Instant::now();
        cache.par_pixels(w, &live, &mut self.image, |p, pc| {
            if stopped() {
                return None;
            }
            let r = ranges_ref[p];
            let leaves = pc.leaves();
            match (scalar, shade) {
                (Some((st, sampler)), _) if phong_scalar && !mip_scalar => {
                    let ray = fixed_ray(spans, p, &grid);
                    let scene = st.scene(sampler);
                    let leaves = pc.leaves();
                    for &(a, b) in &r {
                        if a <= b {
                            leaves[a as usize..=b as usize].fill([0.0; 4]);
                            march_visible(&sampler, &st.visible, &ray, a, b, |k, v, l| {
                                leaves[k as usize] = scene.sample(v, l);
                                true
                            });
                        }
                    }
                }
                (Some((_, sampler)), _) if phong_scalar => {
                    // MIP with Phong settings: RGBA leaves holding the table index.
                    let ray = fixed_ray(spans, p, &grid);
                    let leaves = pc.leaves();
                    for &(a, b) in &r {
                        march_all(&sampler, &ray, a, b, |k, v| {
                            leaves[k as usize] = [table_index(v) as f32, 0.0, 0.0, 0.0];
                        });
                    }
                }
                (Some((st, sampler)), _) => {
                    let ray = fixed_ray(spans, p, &grid);
                    let index = pc.indices();
                    for &(a, b) in &r {
                        if a > b {
                            continue;
                        }
                        if mip_scalar {
                            // MIP keeps every sample; the root's largest index is classified.
                            march_all(&sampler, &ray, a, b, |k, v| index[k as usize] = table_index(v) as u16);
                        } else {
                            index[a as usize..=b as usize].fill(SKIPPED);
                            march_visible(&sampler, &st.visible, &ray, a, b, |k, v, _| {
                                index[k as usize] = table_index(v) as u16;
                                true
                            });
                        }
                    }
                }
                (None, Some(shade)) => {
                    let (u0, du) = voxel_ray(&spans.rays[p], spans.t_enter[p], step, origin, inv_s);
                    for &(a, b) in &r {
                        if a <= b {
                            shade.march(u0, du, a, b, true, |k, v| leaves[k as usize] = v);
                        }
                    }
                }
                (None, None) => {}
            }
            tick(p);
            None
        });
        t.sample_ms = ms(s0);
        let c0 = Instant::now();
        cache.par_pixels(w, &live, &mut self.image, |p, pc| {
            if stopped() {
                return None;
            }
            let r = ranges_ref[p];
            tick(p);
            let (lo, hi) = match (r[0].0 <= r[0].1, r[1].0 <= r[1].1) {
                (true, true) => (r[0].0.min(r[1].0), r[0].1.max(r[1].1)),
                (true, false) => r[0],
                (false, true) => r[1],
                (false, false) => return None,
            };
            match scalar {
                Some((st, _)) if mip_scalar => {
                    // Index leaves as [index, 0, 0, 0] (RGBA leaves already hold that).
                    let root = pc.refresh_with(mode, lo as usize, hi as usize, |i| [i as f32, 0.0, 0.0, 0.0]);
                    Some(if pc.is_empty() { [0.0; 4] } else { st.table.mip_at(root[0] as usize) })
                }
                Some(_) if phong_scalar => Some(pc.refresh(mode, lo as usize, hi as usize)),
                Some((st, _)) => {
                    Some(pc.refresh_with(mode, lo as usize, hi as usize, |i| st.table.over_at(i as usize)))
                }
                None => Some(pc.refresh(mode, lo as usize, hi as usize)),
            }
        });
        self.complete = true;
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

/// Renders `vol` with no cache: every ray sampled and composited front to back ("over"
/// rays stop at [`EARLY_TERMINATION_ALPHA`]). On the scalar path this is the direct cast
/// the incremental renderer's full render does; on the shaded path a fresh shade buffer
/// and f64 accumulation (the reference the incremental path is tested against).
pub fn render_direct(settings: &RenderSettings, vol: &VolumeView<'_>) -> Vec<Rgba> {
    render_direct_timed(settings, vol).0
}

/// [`render_direct`] with the time spent shading and ray casting (ms).
pub fn render_direct_timed(settings: &RenderSettings, vol: &VolumeView<'_>) -> (Vec<Rgba>, f64, f64) {
    let t0 = Instant::now();
    let step_mm = step_mm(settings, &vol.grid);
    if uses_scalar_path(settings, vol) {
        // The scalar path: block ranges + table (+ normals), then a direct cast.
        let (f, _, _) = settings.camera.basis();
        let st = ScalarState::new(settings, vol, -f);
        let shade_ms = ms(t0);
        let t1 = Instant::now();
        let spans = RaySpans::new(&settings.camera, &vol.grid.bounds(), step_mm);
        let img = Sampler::new(u8_data(vol), vol.grid.dims)
            .and_then(|sampler| cast_image(&st.scene(sampler), &spans, &vol.grid, settings.mode, None, None));
        let n = settings.camera.width * settings.camera.height;
        return (img.unwrap_or_else(|| vec![[0.0; 4]; n]), shade_ms, ms(t1));
    }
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
