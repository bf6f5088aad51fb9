//! Geometry with the volume (paper section 4): the renderer keeps its volume image as it
//! is and a second, shown image in which the pixels with span cells are composited from
//! the ray cache with their cells. A cutaway or highlight toggle re-scans the objects and
//! recomposites only the pixels whose cells were or are set; no ray is sampled again once
//! the cache exists (the first object on the scalar path makes it: one pass over every
//! ray). A volume update recomposites the touched rays that have cells; a view change
//! scan-converts the objects again.

use super::*;
use crate::cells::composite;

impl IncrementalRenderer {
    /// The objects drawn with the volume.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Takes `geometry` without drawing it: it shows from the next full render or
    /// reconfiguration on (for a renderer about to render everything).
    pub fn keep_geometry(&mut self, geometry: Geometry) {
        self.geometry = geometry;
        self.retire_cells();
    }

    /// Pixels with span cells (0 without objects).
    pub fn cell_pixels(&self) -> usize {
        self.cells.as_ref().map_or(0, |c| c.pixels.len())
    }

    /// Span cells in all (0 without objects).
    pub fn cell_count(&self) -> usize {
        self.cells.as_ref().map_or(0, SpanCells::len)
    }

    /// Draws `geometry` with the volume from now on (it stays through view changes and
    /// updates). Only pixels whose cells change are recomposited, from the ray cache;
    /// removing every object restores the volume's own image bit for bit. The first
    /// object after a direct cast makes the cache (one sampling pass over every ray).
    /// Timings: `clip_ms` the scan conversion, `sample_ms` a cache fill if one was
    /// needed, `composite_ms` the recomposite; `rays` the pixels recomposited.
    pub fn set_geometry(&mut self, geometry: Geometry, vol: &VolumeView<'_>) -> StageTimings {
        let mut t = StageTimings::default();
        if geometry == self.geometry {
            return t;
        }
        self.geometry = geometry;
        // The old cells' pixels back to the volume image.
        if let (Some(old), true) = (&self.cells, self.shown_synced) {
            for &p in &old.pixels {
                self.shown[p as usize] = self.image[p as usize];
            }
        }
        t.rays = self.draw_objects(vol, &mut t);
        t
    }

    /// After a full render or a reconfiguration: the objects scan-converted for the
    /// view and every pixel with cells composited into the shown image.
    pub(super) fn redraw_objects(&mut self, vol: &VolumeView<'_>, t: &mut StageTimings) {
        self.shown_synced = false;
        self.draw_objects(vol, t);
    }

    /// The current objects scan-converted and every pixel with cells composited (the
    /// shown image first made equal to the volume's where it is not); how many pixels.
    fn draw_objects(&mut self, vol: &VolumeView<'_>, t: &mut StageTimings) -> usize {
        self.retire_cells();
        if self.geometry.is_empty() || !self.complete {
            return 0;
        }
        let c0 = Instant::now();
        self.build_cells();
        t.clip_ms += ms(c0);
        self.ensure_cache(vol, t);
        if !self.shown_synced {
            self.shown.clone_from(&self.image);
            self.shown_synced = true;
        }
        let c0 = Instant::now();
        let n = self.composite_all_cells();
        t.composite_ms += ms(c0);
        n
    }

    /// No cells shown any more (kept for their allocations).
    fn retire_cells(&mut self) {
        if let Some(old) = self.cells.take() {
            self.spare_cells = Some(old);
        }
    }

    /// After an update: the touched rays (`live`) into the shown image, those with cells
    /// composited with them.
    pub(super) fn redraw_live_objects(&mut self, t: &mut StageTimings) {
        let Some(cells) = &self.cells else { return };
        let c0 = Instant::now();
        let mut with_cells = Vec::new();
        for &p in &self.live {
            if cells.of(p as usize).is_empty() {
                self.shown[p as usize] = self.image[p as usize];
            } else {
                with_cells.push(p);
            }
        }
        self.composite_cells(&with_cells);
        t.composite_ms += ms(c0);
    }

    fn build_cells(&mut self) {
        let (w, h) = (self.settings.camera.width, self.settings.camera.height);
        let db = match &mut self.cell_db {
            Some(db) if db.fits(w, h) => db,
            slot => slot.insert(DBuffer::new(w, h)),
        };
        let mut cells = self.spare_cells.take().unwrap_or_default();
        cells.rebuild(&self.geometry, &self.settings.camera, &self.spans, &self.grid.bounds(), db);
        self.cells = Some(cells);
    }

    /// Composites every pixel with cells; how many.
    fn composite_all_cells(&mut self) -> usize {
        let Some(cells) = self.cells.as_mut() else { return 0 };
        let pixels = std::mem::take(&mut cells.pixels);
        self.composite_cells(&pixels);
        let n = pixels.len();
        if let Some(cells) = self.cells.as_mut() {
            cells.pixels = pixels;
        }
        n
    }

    /// Makes the ray cache if there is none (after a direct cast), leaving the volume
    /// image as the cast made it.
    fn ensure_cache(&mut self, vol: &VolumeView<'_>, t: &mut StageTimings) {
        if self.cache.is_some() && self.unfilled_count == 0 {
            return;
        }
        let keep = std::mem::take(&mut self.image);
        self.image = vec![[0.0; 4]; keep.len()];
        // The fill's composites go to scratch: the volume image stays as the cast made it.
        let mut fill = StageTimings::default();
        if self.cache.is_some() {
            self.fill_cache(vol, &mut fill);
        } else {
            self.resample(vol, Rays::All, &mut fill);
        }
        self.image = keep;
        t.sample_ms += fill.sample_ms + fill.composite_ms;
    }

    /// Composites `pixels` (ascending, each with cells) from the cache into `shown`.
    fn composite_cells(&mut self, pixels: &[u32]) {
        let (Some(cells), Some(cache)) = (&self.cells, self.cache.as_mut()) else { return };
        let mode = self.settings.mode;
        let table = self.scalar.as_ref().filter(|_| self.scalar_path).map(|st| &st.table);
        let indexed = cache.leaves == Leaves::Index;
        let spans = &self.spans;
        let step = spans.step_mm;
        cache.par_pixels(spans.width, pixels, &mut self.shown, |p, pc| {
            let c = cells.of(p);
            let t0 = spans.t_enter[p];
            Some(match table {
                // The scalar path's MIP keeps table indices (as leaves or as [i, 0, 0, 0]).
                Some(table) if mode == CompositeMode::Mip => {
                    let root = composite(c, pc, t0, step, mode, &|i| [i as f32, 0.0, 0.0, 0.0]);
                    if pc.is_empty() {
                        [0.0; 4]
                    } else {
                        table.mip_at(root[0] as usize)
                    }
                }
                Some(table) if indexed => composite(c, pc, t0, step, mode, &|i| table.over_at(i as usize)),
                _ => composite(c, pc, t0, step, mode, &|_| [0.0; 4]),
            })
        });
    }
}
