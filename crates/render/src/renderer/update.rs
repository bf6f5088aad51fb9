//! An update: the dirty voxels' sampling state (block ranges and visibility, normals; or
//! the shade buffer), the region whose samples can have changed, the screen footprint of
//! the blocks it shows before or after (rays outside it are not sampled), then the
//! resample of that region.

use super::*;

impl IncrementalRenderer {
    /// Applies one volume change incrementally (the first update after a full render on
    /// the scalar path samples every ray into the new cache).
    pub fn update(&mut self, vol: &VolumeView<'_>, change: &VolumeChange) -> StageTimings {
        let mut t = StageTimings::default();
        if change.voxels.is_empty() {
            return t;
        }
        if self.cells.is_none() {
            // The volume image changes and nothing keeps the shown one in step.
            self.shown_synced = false;
        }
        let reshade = change.voxels.dilate_within(1, self.grid.dims);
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
        // Rays that cross the region only through blocks hidden before and after the
        // update are not sampled (scalar path, over / additive, rays clipped to the
        // region): their leaves there are skipped or classify as transparent, and stay so.
        // A transfer-function edit recomposites only when it hides a superset of what the
        // table hid (`recomposite_for_tf`; with Phong it casts anew), so such leaves never
        // show.
        // After a direct cast the cache starts empty: a ray it does not hold yet keeps the
        // cast's pixel until sampled, and is then sampled whole (the first update after a
        // full render costs what any update costs, not a cast of every ray).
        let lazy = self.cache.is_none() && self.scalar_path && self.complete && self.scalar.is_some();
        let cull = self.scalar_path
            && self.settings.mode != CompositeMode::Mip
            && self.settings.clipping != Clipping::None
            && (self.cache.is_some() || lazy);
        let mut footprint_ms = 0.0;
        let s0 = Instant::now();
        if self.scalar_path {
            match &mut self.scalar {
                Some(st) => {
                    let (w, h) = (self.spans.width, self.spans.height);
                    let whole = change.voxels.intersect(&VoxelBox::whole(self.grid.dims));
                    if cull && !whole.is_empty() {
                        // Before: the blocks the region meets; after: those the change rewrote.
                        let f0 = Instant::now();
                        let near = blocks_in(&bounds, &self.grid, &st.ranges);
                        self.footprint.begin(w, h);
                        self.footprint.add_visible(
                            &st.visible,
                            &st.ranges,
                            &self.grid,
                            near,
                            &region,
                            &self.settings.camera,
                        );
                        footprint_ms += ms(f0);
                        st.ranges.update(u8_data(vol), &change.voxels);
                        update_visibility(&mut st.visible, &st.ranges, &st.table, &change.voxels);
                        let f1 = Instant::now();
                        let (clo, chi) = st.ranges.blocks_of(&whole);
                        let changed =
                            ([0, 1, 2].map(|a| near.0[a].max(clo[a])), [0, 1, 2].map(|a| near.1[a].min(chi[a])));
                        if (0..3).all(|a| changed.0[a] <= changed.1[a]) {
                            let grid = &self.grid;
                            self.footprint.add_visible(
                                &st.visible,
                                &st.ranges,
                                grid,
                                changed,
                                &region,
                                &self.settings.camera,
                            );
                        }
                        self.cull = true;
                        footprint_ms += ms(f1);
                    } else {
                        st.ranges.update(u8_data(vol), &change.voxels);
                        update_visibility(&mut st.visible, &st.ranges, &st.table, &change.voxels);
                    }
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
        t.shade_ms = ms(s0) - footprint_ms;
        if lazy {
            self.begin_partial_cache(vol);
        } else if self.cache.is_none() {
            // No cache and no cast to start from: sample everything into a new one.
            self.cull = false;
            self.resample(vol, Rays::All, &mut t);
            self.redraw_live_objects(&mut t);
            return t;
        }
        self.resample(vol, Rays::Region(&region), &mut t);
        t.clip_ms += footprint_ms;
        self.redraw_live_objects(&mut t);
        t
    }
}
