//! The one incremental core (paper sections 2-3): a reconstruction and a renderer kept in
//! step. Each insert merges frames into the volume and renders what they changed, and
//! returns the timings; the live worker, `echo3d replay`, the benchmarks and the tests all
//! go through it, so the insert -> volume change -> render update loop exists once.

use std::sync::Arc;
use std::time::Instant;

use geom::VoxelBox;
use recon::{DirtyRegion, Frame, ReconBuffer, ReconError, Reconstructor};
use render::geometry::Geometry;
use render::{IncrementalRenderer, Progress, RenderSettings, Scalars, StageTimings, VolumeChange, VolumeView};

/// The renderer's view of a u8 reconstruction buffer.
pub fn volume_view(buffer: &ReconBuffer<u8>) -> VolumeView<'_> {
    VolumeView { grid: buffer.grid, data: Scalars::U8(&buffer.values) }
}

/// The renderer's view of a reconstruction's dirty region.
pub fn volume_change(d: &DirtyRegion) -> VolumeChange {
    VolumeChange { voxels: d.voxels, slabs: vec![d.slab], reach_mm: d.reach_mm }
}

/// What one update cost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateTimings {
    /// Inserting the frames into the volume, ms.
    pub recon_ms: f64,
    /// The render stages of the one update that followed.
    pub stages: StageTimings,
    /// Everything, ms.
    pub total_ms: f64,
}

/// What a merged update did.
#[derive(Debug, Default)]
pub struct BatchOutcome {
    /// Frames merged into the volume.
    pub inserted: usize,
    /// Frames refused, by number, and why (the volume is unchanged by them).
    pub rejected: Vec<(u64, ReconError)>,
    /// Its cost.
    pub timings: UpdateTimings,
    /// Every voxel the frames may have changed (empty when none was inserted).
    pub voxels: VoxelBox,
}

/// A reconstruction and its incremental rendering.
pub struct Incremental {
    recon: Reconstructor<u8>,
    renderer: IncrementalRenderer,
    progress: Option<Arc<Progress>>,
    cancel: Option<Arc<std::sync::atomic::AtomicBool>>,
}

impl Incremental {
    /// The core for `recon`'s volume rendered with `settings` (nothing is rendered yet:
    /// call [`full`](Self::full)).
    pub fn new(recon: Reconstructor<u8>, settings: RenderSettings) -> Self {
        let renderer = IncrementalRenderer::new(settings, &volume_view(recon.buffer()));
        Incremental { recon, renderer, progress: None, cancel: None }
    }

    /// Draws `geometry` (cutaways, highlights, polygons) with the volume from now on,
    /// recompositing only the pixels it changes (see
    /// [`IncrementalRenderer::set_geometry`]).
    pub fn set_geometry(&mut self, geometry: Geometry) -> StageTimings {
        self.renderer.set_geometry(geometry, &volume_view(self.recon.buffer()))
    }

    /// Takes `geometry` without drawing it: it shows from the next full render on.
    pub fn keep_geometry(&mut self, geometry: Geometry) {
        self.renderer.keep_geometry(geometry);
    }

    /// The objects drawn with the volume.
    pub fn geometry(&self) -> &Geometry {
        self.renderer.geometry()
    }

    /// Full renders (and reconfigurations) report their progress into `p` from now on.
    pub fn set_progress(&mut self, p: Arc<Progress>) {
        self.renderer.set_progress(p.clone());
        self.progress = Some(p);
    }

    /// The reconstruction.
    pub fn recon(&self) -> &Reconstructor<u8> {
        &self.recon
    }

    /// The renderer (its image and settings).
    pub fn renderer(&self) -> &IncrementalRenderer {
        &self.renderer
    }

    /// The volume as the renderer sees it.
    pub fn view(&self) -> VolumeView<'_> {
        volume_view(self.recon.buffer())
    }

    /// Takes the reconstruction back.
    pub fn into_recon(self) -> Reconstructor<u8> {
        self.recon
    }

    /// Full renders stop once `flag` is set (see [`IncrementalRenderer::set_cancel`]).
    pub fn set_cancel(&mut self, flag: Arc<std::sync::atomic::AtomicBool>) {
        self.renderer.set_cancel(flag.clone());
        self.cancel = Some(flag);
    }

    /// A direct render of `settings` with the current renderer's block tables (see
    /// [`IncrementalRenderer::preview`]); nothing changes.
    pub fn preview(&mut self, settings: &RenderSettings) -> Option<Vec<render::Rgba>> {
        self.renderer.preview(settings, &volume_view(self.recon.buffer()))
    }

    /// Makes the ray cache ahead of need (see [`IncrementalRenderer::prepare_cache`]).
    pub fn prepare_cache(&mut self) -> bool {
        self.renderer.prepare_cache(&volume_view(self.recon.buffer()))
    }

    /// Fills up to `rays` more of the rays the ray cache does not hold yet (see
    /// [`IncrementalRenderer::fill_cache_step`]); false when none was left.
    pub fn fill_cache_step(&mut self, rays: usize) -> bool {
        self.renderer.fill_cache_step(&volume_view(self.recon.buffer()), rays)
    }

    /// Renders everything anew: shade every voxel, sample every ray.
    pub fn full(&mut self) -> StageTimings {
        self.renderer.full(&volume_view(self.recon.buffer()))
    }

    /// A new renderer for `settings` and a full render.
    pub fn rebuild(&mut self, settings: RenderSettings) -> StageTimings {
        let geometry = self.renderer.geometry().clone();
        self.renderer = IncrementalRenderer::new(settings, &volume_view(self.recon.buffer()));
        self.renderer.keep_geometry(geometry);
        if let Some(p) = &self.progress {
            self.renderer.set_progress(p.clone());
        }
        if let Some(c) = &self.cancel {
            self.renderer.set_cancel(c.clone());
        }
        self.full()
    }

    /// New render settings: keeps the shade buffer when only the view, compositing,
    /// clipping or cache changed (bit-exact with a new renderer), else
    /// [`rebuild`](Self::rebuild)s. Returns whether the shade buffer was kept.
    pub fn reconfigure(&mut self, settings: RenderSettings) -> bool {
        if self.renderer.reconfigure(&settings, &volume_view(self.recon.buffer())).is_some() {
            return true;
        }
        self.rebuild(settings);
        false
    }

    /// Puts `recon` in place of the volume without rendering: the caller
    /// [`rebuild`](Self::rebuild)s next (the worker does, with the settings the same
    /// batch of commands left).
    pub(crate) fn set_recon_unrendered(&mut self, recon: Reconstructor<u8>) {
        self.recon = recon;
    }

    /// Clears the volume without rendering; the caller [`rebuild`](Self::rebuild)s next.
    pub(crate) fn reset_unrendered(&mut self) {
        self.recon.reset();
    }

    /// Inserts one frame and renders what it changed. A refused frame changes nothing.
    pub fn insert(&mut self, frame: &Frame<'_, u8>) -> Result<UpdateTimings, ReconError> {
        let mut out = self.insert_all(std::slice::from_ref(frame));
        match out.rejected.pop() {
            Some((_, e)) => Err(e),
            None => Ok(out.timings),
        }
    }

    /// Inserts `frames` in order and renders their changes in one update (a merge: the
    /// union of their voxel boxes, every slab), as the live worker does when it fell
    /// behind.
    pub fn insert_all(&mut self, frames: &[Frame<'_, u8>]) -> BatchOutcome {
        let t0 = Instant::now();
        let mut out = BatchOutcome::default();
        let mut change = VolumeChange { voxels: VoxelBox::EMPTY, slabs: Vec::new(), reach_mm: 0.0 };
        for f in frames {
            match self.recon.insert(f) {
                Ok(o) => {
                    out.inserted += 1;
                    if let Some(d) = o.dirty {
                        change.voxels = change.voxels.union(&d.voxels);
                        change.slabs.push(d.slab);
                        change.reach_mm = change.reach_mm.max(d.reach_mm);
                    }
                }
                Err(e) => out.rejected.push((f.number, e)),
            }
        }
        out.timings.recon_ms = t0.elapsed().as_secs_f64() * 1e3;
        out.voxels = change.voxels;
        if !change.slabs.is_empty() {
            out.timings.stages = self.renderer.update(&volume_view(self.recon.buffer()), &change);
        }
        out.timings.total_ms = t0.elapsed().as_secs_f64() * 1e3;
        out
    }
}

#[cfg(test)]
mod tests {
    use geom::{Grid, Mat4, Vec3};
    use recon::{Method, ReconParams};
    use render::{render_direct, Camera, RenderSettings, TransferFunction};

    use super::*;

    fn slice(z: f64, tilt: f64) -> Mat4 {
        let x = Vec3::new(0.6, 0.0, tilt * 0.6);
        let y = Vec3::new(0.0, 0.6, 0.0);
        Mat4::from_axes(x, y, x.cross(y).normalized() * 0.6, Vec3::new(1.0, 1.0, z))
    }

    /// Merged updates (what the worker does when it fell behind) render what a full render
    /// of the same volume shows; a refused frame is reported and changes nothing.
    #[test]
    fn merged_update_equals_full_render_and_refusals_change_nothing() {
        let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [20, 18, 14]).expect("grid");
        let rec = Reconstructor::new(grid, ReconParams::with_method(Method::BACKWARD, 2)).expect("recon");
        let settings = RenderSettings {
            camera: Camera::framing(&grid.bounds(), 32, 24),
            tf: TransferFunction::default(),
            shading: Default::default(),
            mode: Default::default(),
            step_voxels: 0.8,
            clipping: Default::default(),
            cache: Default::default(),
            sampling: Default::default(),
        };
        let mut core = Incremental::new(rec, settings.clone());
        core.full();
        let px: Vec<Vec<u8>> =
            (0..5).map(|n| (0..30 * 30).map(|i| ((i * 31 + n * 57) % 200 + 40) as u8).collect()).collect();
        let frame = |n: usize, m: Mat4| Frame {
            number: n as u64,
            width: 30,
            height: 30,
            pixels: &px[n],
            reference_from_image: m,
        };
        assert!(core.insert(&frame(0, slice(2.0, 0.0))).is_ok());
        let batch = [frame(1, slice(4.0, 0.1)), frame(2, slice(5.5, -0.2)), frame(3, slice(7.0, 0.3))];
        let out = core.insert_all(&batch);
        assert_eq!((out.inserted, out.rejected.len()), (3, 0));
        let full = render_direct(&settings, &core.view());
        let worst = core
            .renderer()
            .image()
            .iter()
            .zip(&full)
            .flat_map(|(a, b)| (0..4).map(move |c| (a[c] - b[c]).abs()))
            .fold(0f32, f32::max);
        assert!(worst <= 1e-4, "merged update vs full render: {worst}");
        // A sheared pose is refused with the frame's number; volume and image stay.
        let before = (core.recon().buffer().values.clone(), core.renderer().image().to_vec());
        let sheared =
            Mat4::from_axes(Vec3::new(0.6, 0.0, 0.0), Vec3::new(0.3, 0.6, 0.0), Vec3::new(0.0, 0.0, 0.6), Vec3::ZERO);
        let out = core.insert_all(&[frame(4, sheared)]);
        assert_eq!(out.inserted, 0);
        assert!(matches!(out.rejected.as_slice(), [(4, ReconError::BadPose { frame: 4, .. })]), "{:?}", out.rejected);
        assert_eq!((core.recon().buffer().values.clone(), core.renderer().image().to_vec()), before);
        assert!(core.insert(&frame(4, sheared)).is_err());
    }
}
