//! Sampling into the ray cache and compositing from it: the resample of an update (or of
//! every ray), a transfer-function edit recomposited from the cache, and the cache made
//! ahead of need.

use super::*;
use crate::cache::{changes_leaves, LeafWriter, PixelCache};
use crate::cast::{cast_pixel, fixed_ray_with, IndexFill};
use crate::lanes;

use super::clip_rays::{Clipped, Ranges};

/// What sampling and compositing one ray of a resample reads.
#[derive(Clone, Copy)]
struct RayJob<'a> {
    /// Per pixel its ranges.
    ranges: &'a [Ranges],
    /// Bits of the rays sampled whole.
    whole: &'a [u64],
    /// A cache filled from scratch: every ray is recomposited.
    fresh: bool,
    /// The scalar path's state and sampler (none on the shaded path).
    scalar: Option<(&'a ScalarState, Sampler<'a>)>,
    /// The shade buffer (shaded path).
    shade: Option<&'a ShadeBuffer>,
    /// MIP on the scalar path.
    mip_scalar: bool,
    /// Phong on the scalar path (RGBA leaves).
    phong_scalar: bool,
    spans: &'a RaySpans,
    origin: Vec3,
    inv_s: [f64; 3],
    mode: CompositeMode,
}

impl RayJob<'_> {
    /// Samples ray `p`'s ranges into its leaves; says whether any leaf changed.
    #[inline]
    fn sample(&self, p: usize, pc: &mut PixelCache<'_>) -> bool {
        let r = self.ranges[p];
        let mut changed = self.fresh || self.whole.get(p / 64).is_some_and(|w| w >> (p % 64) & 1 != 0);
        match (self.scalar, self.shade) {
            (Some((st, sampler)), _) if self.phong_scalar && !self.mip_scalar => {
                let ray = fixed_ray_with(self.spans, p, self.origin, self.inv_s);
                let scene = st.scene(sampler);
                let leaves = pc.leaves();
                for &(a, b) in r.iter().filter(|(a, b)| a <= b) {
                    let mut w = LeafWriter::new(&mut *leaves, a as usize, [0.0; 4]);
                    march_visible(&sampler, &st.visible, &ray, a, b, |k, v, l| {
                        w.set(k as usize, scene.sample(v, l));
                        true
                    });
                    changed |= w.finish(b as usize);
                }
            }
            (Some((_, sampler)), _) if self.phong_scalar => {
                // MIP with Phong settings: RGBA leaves holding the table index.
                let ray = fixed_ray_with(self.spans, p, self.origin, self.inv_s);
                let leaves = pc.leaves();
                for &(a, b) in r.iter().filter(|(a, b)| a <= b) {
                    let mut w = LeafWriter::new(&mut *leaves, a as usize, [0.0; 4]);
                    march_all(&sampler, &ray, a, b, |k, v| w.set(k as usize, [table_index(v) as f32, 0.0, 0.0, 0.0]));
                    changed |= w.finish(b as usize);
                }
            }
            (Some((st, sampler)), _) => {
                let ray = fixed_ray_with(self.spans, p, self.origin, self.inv_s);
                let index = pc.indices();
                for &(a, b) in r.iter().filter(|(a, b)| a <= b) {
                    let mut w = LeafWriter::new(&mut *index, a as usize, SKIPPED);
                    // MIP keeps every sample (the root's largest index is classified).
                    let visible = (!self.mip_scalar).then_some(&st.visible);
                    lanes::dispatch(IndexFill { s: &sampler, visible, ray: &ray, a, b, w: &mut w });
                    changed |= w.finish(b as usize);
                }
            }
            (None, Some(shade)) => {
                let (u0, du) =
                    voxel_ray(&self.spans.rays[p], self.spans.t_enter[p], self.spans.step_mm, self.origin, self.inv_s);
                let leaves = pc.leaves();
                for &(a, b) in r.iter().filter(|(a, b)| a <= b) {
                    changed |= changes_leaves::<_, KEEP>(leaves, a as usize, b as usize, |leaves| {
                        shade.march(u0, du, a, b, true, |k, v| leaves[k as usize] = v);
                    });
                }
            }
            (None, None) => changed = true,
        }
        if changed {
            // The refresh runs after the rest of the row is sampled: time for its tree
            // to arrive.
            if let Some((lo, hi)) = touched_span(r) {
                pc.prefetch_refresh(lo as usize, hi as usize);
            }
        }
        changed
    }

    /// Recomposites ray `p` over its touched span; its colour (`None`: nothing touched).
    #[inline]
    fn composite(&self, p: usize, pc: &mut PixelCache<'_>) -> Option<Rgba> {
        let r = self.ranges[p];
        let (lo, hi) = touched_span(r)?;
        match self.scalar {
            Some((st, _)) if self.mip_scalar => {
                // Index leaves as [index, 0, 0, 0] (RGBA leaves already hold that).
                let root = pc.refresh_with(self.mode, lo as usize, hi as usize, |i| [i as f32, 0.0, 0.0, 0.0]);
                Some(if pc.is_empty() { [0.0; 4] } else { st.table.mip_at(root[0] as usize) })
            }
            Some(_) if self.phong_scalar => Some(pc.refresh(self.mode, lo as usize, hi as usize)),
            Some((st, _)) => {
                Some(pc.refresh_with(self.mode, lo as usize, hi as usize, |i| st.table.over_at(i as usize)))
            }
            None => Some(pc.refresh(self.mode, lo as usize, hi as usize)),
        }
    }
}

/// Leaves per range compared before and after an update's sampling (longer ranges count
/// as changed).
const KEEP: usize = 64;

/// Rays a cache made ahead of need fills between two looks at the cancel flag (a few
/// milliseconds of sampling here at W2).
const FILL_CHUNK: usize = 8192;

impl IncrementalRenderer {
    /// Whether a transfer-function edit to `settings` is answered from the ray cache
    /// ([`IncrementalRenderer::reconfigure`] then recomposites the rays the cache holds
    /// and casts only the [`IncrementalRenderer::cache_unfilled`] others): on the scalar
    /// path, when only the transfer function changed, the cache keeps table indices and
    /// the new function shows no value the old one hid (but for MIP). Builds the new
    /// classification table to tell.
    pub fn recomposites_tf_edit(&self, settings: &RenderSettings) -> bool {
        self.scalar_path && self.tf_edit_table(settings).is_some()
    }

    /// The classification table a transfer-function edit to `settings` recomposites the
    /// ray cache with, when it can (see [`IncrementalRenderer::recomposites_tf_edit`]).
    fn tf_edit_table(&self, settings: &RenderSettings) -> Option<ScalarTable> {
        let only_tf = settings.tf != self.settings.tf
            && RenderSettings { tf: settings.tf.clone(), ..self.settings.clone() } == *settings;
        self.cache.as_ref().filter(|c| only_tf && c.leaves == Leaves::Index)?;
        let st = self.scalar.as_ref().filter(|st| st.phong.is_none())?;
        let table = ScalarTable::new(&settings.tf, self.spans.step_mm, self.grid.min_spacing_mm());
        // Skipped leaves, and the leaves of rays an update left unsampled, classify as
        // transparent under the old table: they may only be recomposited under a table
        // that hides at least as much (entry by entry, not only block by block: a block
        // already shown can hold skipped leaves of values the new table would show).
        (settings.mode == CompositeMode::Mip || table.shows_within(&st.table)).then_some(table)
    }

    /// A transfer-function edit with the ray cache in place (a sweep under way): when the
    /// cache keeps table indices and the new function shows no value the old one hid
    /// (table entry by entry; always for MIP, whose cache keeps every sample), every ray
    /// the cache holds is recomposited from it with the new table — no sample is taken
    /// again — and the rays it does not hold yet are cast directly; the cache stays for
    /// the next update. `None` (nothing changed) otherwise.
    pub(super) fn recomposite_for_tf(
        &mut self,
        settings: &RenderSettings,
        vol: &VolumeView<'_>,
    ) -> Option<StageTimings> {
        let s0 = Instant::now();
        let table = self.tf_edit_table(settings)?;
        // The rays the cache does not hold yet are cast.
        let sampler = match self.unfilled_count {
            0 => None,
            _ => Some(Sampler::new(u8_data(vol), self.grid.dims)?),
        };
        let (cache, st) = (self.cache.as_mut()?, self.scalar.as_mut()?);
        let mut t = StageTimings::default();
        let visible = visibility(&st.ranges, &table);
        let mip = settings.mode == CompositeMode::Mip;
        (st.table, st.visible) = (table, visible);
        t.shade_ms = ms(s0);
        let c0 = Instant::now();
        let spans = &self.spans;
        let unfilled = &self.unfilled;
        let held = |p: usize| unfilled.get(p / 64).is_none_or(|w| w >> (p % 64) & 1 == 0);
        let all: Vec<u32> =
            (0..spans.count.len() as u32).filter(|&p| spans.count[p as usize] > 0 && held(p as usize)).collect();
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
        if let Some(sampler) = sampler {
            let s1 = Instant::now();
            let scene = st.scene(sampler);
            let (origin, inv_s) = (self.grid.origin_mm, inv(self.grid.spacing_mm));
            let cast: Vec<u32> =
                (0..spans.count.len() as u32).filter(|&p| spans.count[p as usize] > 0 && !held(p as usize)).collect();
            let pixels: Vec<Rgba> = cast
                .par_iter()
                .map(|&p| {
                    let p = p as usize;
                    cast_pixel(&scene, mode, &fixed_ray_with(spans, p, origin, inv_s), spans.count[p])
                })
                .collect();
            for (&p, v) in cast.iter().zip(pixels) {
                self.image[p as usize] = v;
            }
            t.sample_ms = ms(s1);
            t.rays += cast.len();
        }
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

    /// Fills the ray cache now with the rays it does not hold yet (after a view change
    /// the scalar path casts directly and the cache starts empty), so that the next
    /// transfer-function edit recomposites instead of casting; for a worker with nothing
    /// else to do. Fills in chunks of rays and stops between two once the cancel flag is
    /// set (what is filled stays; the next call goes on). True when the cache now holds
    /// every ray and did not before.
    pub fn prepare_cache(&mut self, vol: &VolumeView<'_>) -> bool {
        let flag = self.cancel.clone();
        let cancelled = || flag.as_ref().is_some_and(|c| c.load(Ordering::Relaxed));
        let filled = self.cache.is_some() && self.unfilled_count == 0;
        if !self.scalar_path || filled || self.scalar.is_none() || !self.complete || cancelled() {
            return false;
        }
        self.begin_partial_cache(vol);
        self.shown_synced = false;
        self.filling_ahead = true;
        while self.unfilled_count > 0 && !cancelled() {
            let mut t = StageTimings::default();
            self.resample(vol, Rays::Unfilled(FILL_CHUNK), &mut t);
        }
        self.filling_ahead = false;
        self.unfilled_count == 0
    }

    /// Fills up to `rays` of the rays the cache does not hold yet (for a live worker
    /// between two frames: a short step, nothing stops it). False when there was none
    /// to fill (no cache: nothing to fill either).
    pub fn fill_cache_step(&mut self, vol: &VolumeView<'_>, rays: usize) -> bool {
        if !self.scalar_path || self.cache.is_none() || self.unfilled_count == 0 || !self.complete || rays == 0 {
            return false;
        }
        self.shown_synced = false;
        let mut t = StageTimings::default();
        self.resample(vol, Rays::Unfilled(rays), &mut t);
        true
    }

    /// Fills every ray the cache does not hold yet (nothing stops it).
    pub(super) fn fill_cache(&mut self, vol: &VolumeView<'_>, t: &mut StageTimings) {
        while self.unfilled_count > 0 {
            self.resample(vol, Rays::Unfilled(usize::MAX), t);
        }
    }

    /// After a direct cast (no cache, the image complete): an empty cache that holds no
    /// ray yet, each ray's pixel the cast's until the ray is filled.
    pub(super) fn begin_partial_cache(&mut self, vol: &VolumeView<'_>) {
        if self.cache.is_some() {
            return;
        }
        let n = self.spans.count.len();
        self.unfilled.clear();
        self.unfilled.resize(n.div_ceil(64), 0);
        self.unfilled_count = 0;
        for (p, &c) in self.spans.count.iter().enumerate() {
            if c > 0 {
                self.unfilled[p / 64] |= 1 << (p % 64);
                self.unfilled_count += 1;
            }
        }
        self.cache = Some(RayCache::new(self.settings.cache, &self.spans, self.cache_leaves(vol)));
    }

    /// What the cache's leaves keep for `vol`: table indices on the scalar path (but for
    /// Phong's over / additive), shaded samples otherwise.
    fn cache_leaves(&self, vol: &VolumeView<'_>) -> Leaves {
        let scalar = self.scalar_path && self.scalar.is_some() && Sampler::new(u8_data(vol), self.grid.dims).is_some();
        let phong = self.scalar.as_ref().is_some_and(|st| st.phong.is_some());
        if scalar && !phong {
            Leaves::Index
        } else {
            Leaves::Rgba
        }
    }

    /// Resamples the rays `rays` says and recomposites those whose leaves changed.
    pub(super) fn resample(&mut self, vol: &VolumeView<'_>, rays: Rays<'_>, t: &mut StageTimings) {
        let region = match rays {
            Rays::Region(r) => Some(r),
            _ => None,
        };
        let c0 = Instant::now();
        let Clipped { ranges, filling, whole, culled } = self.clip_rays(region, rays);
        t.culled = culled;
        t.clip_ms = ms(c0);
        self.sample_and_composite(vol, rays, ranges, &filling, &whole, t);
    }

    /// Samples the live rays' ranges into the ray cache and recomposites the rays whose
    /// leaves changed, per image row (rows in parallel).
    fn sample_and_composite(
        &mut self,
        vol: &VolumeView<'_>,
        rays: Rays<'_>,
        ranges: Vec<Ranges>,
        filling: &[u32],
        whole: &[u64],
        t: &mut StageTimings,
    ) {
        let region = match rays {
            Rays::Region(r) => Some(r),
            _ => None,
        };
        let w = self.spans.width;
        let spans = &self.spans;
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
        let scalar = match (&self.scalar, Sampler::new(u8_data(vol), grid.dims)) {
            (Some(st), Some(sampler)) if self.scalar_path => Some((st, sampler)),
            _ => None,
        };
        let mip_scalar = scalar.is_some() && mode == CompositeMode::Mip;
        // Value shading keeps table indices; Phong's shaded samples depend on the light.
        let phong_scalar = scalar.is_some_and(|(st, _)| st.phong.is_some());
        let leaves = self.cache_leaves(vol);
        if matches!(rays, Rays::All) {
            // Every ray is written: the cache holds them all after this.
            (self.unfilled_count, self.unfilled) = (0, Vec::new());
        }
        let cache = self.cache.get_or_insert_with(|| RayCache::new(self.settings.cache, spans, leaves));
        // Only a cache made ahead of need stops for a newer render.
        let stop = self.cancel.as_deref().filter(|_| self.filling_ahead);
        let stopped = || stop.is_some_and(|c| c.load(Ordering::Relaxed));
        // Pass 1: sample into the cache leaves. Pass 2: recomposite touched rays. Both per
        // image row (the leaves pass 1 wrote are still in cache for pass 2); the wall time
        // is split between the stages as their times summed over threads.
        let s0 = Instant::now();
        // A ray whose leaves this update left bit for bit as they were keeps its tree
        // and pixel: it is not recomposited. (At W2 nearly every touched ray crosses the
        // slab only through blocks the transfer function hides: its leaves were skipped
        // before and are again.) A cache filled from scratch composites every ray.
        let fresh = region.is_none();
        let job = RayJob {
            ranges: &ranges,
            whole,
            fresh,
            scalar,
            shade,
            mip_scalar,
            phong_scalar,
            spans,
            origin,
            inv_s,
            mode,
        };
        let sample = |p: usize, pc: &mut PixelCache<'_>| -> bool {
            if stopped() {
                return false;
            }
            let changed = job.sample(p, pc);
            tick(p);
            if !changed {
                // Its compositing's share of the progress.
                tick(p);
            }
            changed
        };
        let composite = |p: usize, pc: &mut PixelCache<'_>| {
            if stopped() {
                return None;
            }
            tick(p);
            job.composite(p, pc)
        };
        let ([sample_secs, composite_secs], recomposited) =
            cache.par_pixels_in_two(w, &live, &mut self.image, sample, composite);
        let wall_ms = ms(s0);
        let stopped = stopped();
        if let Some(p) = progress {
            p.done.store(2 * live.len(), Ordering::Relaxed);
        }
        self.after_sampling(stopped, filling, live, recomposited, ranges);
        let share = if sample_secs + composite_secs > 0.0 { sample_secs / (sample_secs + composite_secs) } else { 0.5 };
        t.sample_ms = wall_ms * share;
        t.composite_ms = wall_ms - t.sample_ms;
        t.rays = self.live.len();
        t.recomposited = self.recomposited.len();
        t.samples = self
            .live
            .iter()
            .map(|&p| {
                self.ranges[p as usize]
                    .iter()
                    .map(|&(a, b)| if a <= b { (b - a + 1) as usize } else { 0 })
                    .sum::<usize>()
            })
            .sum();
    }

    /// Keeps what a resample leaves for the next: the rays filled leave the unfilled set
    /// (unless it was stopped: a stopped fill may have left some half written, to be
    /// filled whole); the live and recomposited rays and the ranges are kept.
    fn after_sampling(
        &mut self,
        stopped: bool,
        filling: &[u32],
        live: Vec<u32>,
        recomposited: Vec<u32>,
        ranges: Vec<Ranges>,
    ) {
        if !stopped {
            for &p in filling {
                let p = p as usize;
                if self.unfilled[p / 64] >> (p % 64) & 1 != 0 {
                    self.unfilled[p / 64] &= !(1 << (p % 64));
                    self.unfilled_count -= 1;
                }
            }
        }
        self.complete = true;
        self.live = live;
        self.recomposited = recomposited;
        self.ranges = ranges;
    }

    /// What the last resample's compositing did in the ray cache: (tree nodes rewritten,
    /// bytes read and written), counted from its recomposited rays and ranges as
    /// [`RayCache::refresh_cost`] says (for benchmarks: outside the timed update).
    pub fn last_cache_costs(&self) -> (usize, usize) {
        let Some(cache) = self.cache.as_ref() else { return (0, 0) };
        self.recomposited
            .iter()
            .filter_map(|&p| {
                let (lo, hi) = touched_span(*self.ranges.get(p as usize)?)?;
                Some(cache.refresh_cost(p as usize, lo as usize, hi as usize))
            })
            .fold((0, 0), |(a, b), (n, by)| (a + n, b + by))
    }
}

/// The leaves a pixel's compositing recomputes: the hull of its (up to two) sample-index
/// ranges, `None` when both are empty.
fn touched_span(r: [(u32, u32); 2]) -> Option<(u32, u32)> {
    match (r[0].0 <= r[0].1, r[1].0 <= r[1].1) {
        (true, true) => Some((r[0].0.min(r[1].0), r[0].1.max(r[1].1))),
        (true, false) => Some(r[0]),
        (false, true) => Some(r[1]),
        (false, false) => None,
    }
}
