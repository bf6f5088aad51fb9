//! The incremental renderer (paper figure 4): a fixed view, the volume's sampling state
//! (the shade buffer on the shaded path; block tables, and normals for Phong, on the
//! scalar path: `state`), a ray cache per pixel. `full` renders everything (on the scalar
//! path a direct cast, `direct`); `reconfigure` takes new settings keeping what stays
//! valid; `update` takes a reconstruction's dirty region, reshades only the dirty voxels
//! (plus the gradient margin), clips every ray to the region whose samples can have
//! changed, resamples only there and recomposites only touched rays (`resample`).
//!
//! Invariant that makes incremental == full: a sample is resampled iff its 8 trilinear
//! neighbours may include a reshaded voxel; reshaded voxels are the dirty box grown by one;
//! the dirty region's `reach_mm` bounds how far from the slab a changed voxel can lie.

use std::borrow::Cow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use geom::{Aabb, Grid, Slab, Vec3, VoxelBox};

use rayon::prelude::*;

use crate::cache::{CacheKind, Leaves, RayCache};
use crate::camera::Camera;
use crate::cast::{cast_image, voxel_ray, ScalarScene};
use crate::cells::SpanCells;
use crate::clip::{merge, ConvexRegion, DBuffer, ResampleRegion};
use crate::composite::{to_rgba8, CompositeMode};
use crate::footprint::{blocks_in, Footprint};
use crate::geometry::Geometry;
use crate::normals::{NormalBuffer, PhongTable};
use crate::scalar::{
    march_all, march_visible, table_index, update_visibility, visibility, BlockRanges, Sampler, ScalarTable,
    Visibility, SKIPPED,
};
use crate::shade::{Rgba, ShadeBuffer, Shading};
use crate::spans::RaySpans;
use crate::tf::{Classifier, TransferFunction};
use crate::volume::{Scalars, VolumeView};

mod clip_rays;
mod direct;
mod objects;
mod pick;
mod resample;
mod state;
mod update;

pub use crate::composite::EARLY_TERMINATION_ALPHA;
pub use direct::{render_direct, render_direct_timed, sample_counts, SampleCounts};
pub use geom::Progress;
pub use pick::{Pick, MIN_PICK_OPACITY, PICK_OPACITY};
pub use state::uses_scalar_path;
use state::{step_mm, u8_data, ScalarState};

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

/// Everything that defines an image (changing any of it means a full render).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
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
    /// Rays recomposited: the resampled rays whose leaves changed (the others keep their
    /// tree and pixel).
    pub recomposited: usize,
    /// Rays the clip found crossing the resample region outside the footprint of its
    /// visible blocks, so not sampled (see `footprint`). Cyrus-Beck tests every ray; the
    /// D-buffer scans only the footprint's row spans and counts only the rays there.
    pub culled: usize,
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
    /// The shade buffer (shaded path only; made on first use).
    shade: Option<ShadeBuffer>,
    /// Whether this renderer samples the scalar volume.
    scalar_path: bool,
    /// The scalar path's tables and blocks (made by the first full render or update).
    scalar: Option<ScalarState>,
    /// The ray cache. A full render, a view or a transfer-function change on the scalar
    /// path casts directly and leaves none; the next update makes it empty (all of it
    /// allocated) and it is filled ray by ray: by the updates that sample a ray (the
    /// whole ray then), by [`IncrementalRenderer::fill_cache_step`] and by
    /// [`IncrementalRenderer::prepare_cache`].
    cache: Option<RayCache>,
    /// One bit per pixel whose ray the cache does not hold yet (its pixel is the direct
    /// cast's); empty when the cache holds every ray.
    unfilled: Vec<u64>,
    /// Pixels with their bit set in `unfilled`.
    unfilled_count: usize,
    /// One D-buffer per convex piece of the resample region.
    dbuffers: [DBuffer; 2],
    /// Per pixel up to two sample-index ranges to resample (empty = (1, 0)).
    ranges: Vec<[(u32, u32); 2]>,
    /// Pixels whose `ranges` entry is not empty.
    live: Vec<u32>,
    /// The pixels of `live` the last resample recomposited (whose leaves changed).
    recomposited: Vec<u32>,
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
    /// Objects drawn with the volume (see [`crate::geometry`]).
    geometry: Geometry,
    /// The geometry's span cells for this view (`None` without enabled objects).
    cells: Option<SpanCells>,
    /// The image with the geometry (valid while `cells` is set; `image` stays the
    /// volume's own, so removing every object gives it back bit for bit).
    shown: Vec<Rgba>,
    /// Scratch D-buffer the objects are scan-converted in (made on first use).
    cell_db: Option<DBuffer>,
    /// Cells no longer shown, kept for their allocations.
    spare_cells: Option<SpanCells>,
    /// `shown` equals `image` at every pixel without cells (all pixels when there are
    /// none): a toggle then rewrites only the pixels whose cells change.
    shown_synced: bool,
    /// The screen footprint of the blocks the update's region shows before or after it.
    footprint: Footprint,
    /// Set by `update` for the next `resample`: rays outside `footprint` are not sampled.
    cull: bool,
}

/// Which rays a resample samples.
#[derive(Clone, Copy)]
enum Rays<'a> {
    /// Every ray, whole, into a new cache.
    All,
    /// The rays through an update's region (inside it; a ray the cache does not hold yet
    /// whole).
    Region(&'a ResampleRegion),
    /// Up to this many of the rays the cache does not hold yet, whole.
    Unfilled(usize),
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
            unfilled: Vec::new(),
            unfilled_count: 0,
            dbuffers: [DBuffer::new(w, h), DBuffer::new(w, h)],
            ranges: vec![[(1, 0); 2]; w * h],
            live: Vec::new(),
            recomposited: Vec::new(),
            marks: Vec::new(),
            image: vec![[0.0; 4]; w * h],
            complete: true,
            spans,
            grid: vol.grid,
            settings,
            progress: None,
            cancel: None,
            filling_ahead: false,
            geometry: Geometry::default(),
            cells: None,
            shown: Vec::new(),
            cell_db: None,
            spare_cells: None,
            shown_synced: false,
            footprint: Footprint::default(),
            cull: false,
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

    /// Rays the ray cache does not hold yet (their pixels are the last direct cast's).
    pub fn cache_unfilled(&self) -> usize {
        if self.cache.is_some() {
            self.unfilled_count
        } else {
            0
        }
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

    /// The current image (premultiplied RGBA, row 0 at the top), with the geometry.
    pub fn image(&self) -> &[Rgba] {
        if self.cells.is_some() {
            &self.shown
        } else {
            &self.image
        }
    }

    /// The current image as 8-bit RGBA.
    pub fn image_rgba8(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.write_rgba8(&mut out);
        out
    }

    /// The current image as 8-bit RGBA into `out` (resized; its allocation reused).
    pub fn write_rgba8(&self, out: &mut Vec<u8>) {
        let image = self.image();
        out.resize(image.len() * 4, 0);
        out.par_chunks_mut(4 * 4096).zip(image.par_chunks(4096)).for_each(|(o, px)| {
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
        self.shown_synced = false;
        let mut t = StageTimings::default();
        self.reset_progress();
        let s0 = Instant::now();
        if self.scalar_path {
            self.scalar = Some(ScalarState::new(&self.settings, vol, self.light));
            self.cache = None;
            t.shade_ms = ms(s0);
            self.cast_direct(vol, &mut t);
            self.redraw_objects(vol, &mut t);
            return t;
        }
        let dims = self.grid.dims;
        let shade = self.shade.get_or_insert_with(|| ShadeBuffer::new(dims));
        shade.clear_occupancy();
        shade.update(vol, &self.classifier, self.settings.shading, self.light, &VoxelBox::whole(dims));
        t.shade_ms = ms(s0);
        self.resample(vol, Rays::All, &mut t);
        self.redraw_objects(vol, &mut t);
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
    /// path, before the first full render, for Phong before the first Phong render, when
    /// cancelled, or while objects are drawn (a direct cast cannot show them, and a preview
    /// without the cutaway would show what the user cut away: the refinement comes next).
    pub fn preview(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>) -> Option<Vec<Rgba>> {
        if self.cells.is_some() {
            return None;
        }
        let st = self.scalar.as_mut().filter(|_| uses_scalar_path(settings, vol) && vol.grid == self.grid)?;
        let sampler = Sampler::new(u8_data(vol), self.grid.dims)?;
        let step_mm = step_mm(settings, &self.grid);
        let spans = RaySpans::new(&settings.camera, &self.grid.bounds(), step_mm);
        let same_table = settings.tf == self.settings.tf && step_mm == self.spans.step_mm;
        // The renderer's own tables when they fit (borrowed: a drag previews many times).
        let (table, visible) = if same_table {
            (Cow::Borrowed(&st.table), Cow::Borrowed(&st.visible))
        } else {
            let table = ScalarTable::new(&settings.tf, step_mm, self.grid.min_spacing_mm());
            let visible = visibility(&st.ranges, &table);
            (Cow::Owned(table), Cow::Owned(visible))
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
                    Some(p) if p.material == m && p.light == l => Cow::Borrowed(p),
                    _ => Cow::Owned(PhongTable::new(-f, m)),
                };
                Some((&normals.code[..], table))
            }
        };
        let phong_ref = phong.as_ref().map(|(c, t)| (*c, &**t));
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
        let mut t = self.reconfigure_volume(settings, vol)?;
        self.redraw_objects(vol, &mut t);
        Some(t)
    }

    /// [`IncrementalRenderer::reconfigure`] of the volume's own image.
    fn reconfigure_volume(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>) -> Option<StageTimings> {
        self.shown_synced = false;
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
        self.resample(vol, Rays::All, &mut t);
        Some(t)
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
        self.recomposited.clear();
        self.settings = settings.clone();
    }
}

#[cfg(test)]
mod objects_tests;
