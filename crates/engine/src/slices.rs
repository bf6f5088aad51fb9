//! Live slice views (multiplanar reformatting): the planes the UI asks for, resliced from
//! the volume in full when they or the volume change wholesale (a new plane, a reset, a
//! regrid) and, after each inserted frame, only where the frame's changed voxels reach
//! them ([`render::reslice::LiveSlice::update`], equal to a full reslice bit for bit).
//! Voxels no frame reached (PLUS's accumulator at 0) are unreached pixels, not value 0.

use std::sync::Arc;
use std::time::Instant;

use geom::{Grid, VoxelBox};
use recon::ReconBuffer;
use render::reslice::{Interpolation, LiveSlice, Orientation, Plane, Slice};

use crate::incremental::volume_view;

/// The slice views asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct SliceViews {
    /// The planes, in the order the output lists them.
    pub planes: Vec<Plane>,
    /// How samples between voxels are taken.
    pub interp: Interpolation,
}

impl SliceViews {
    /// The grid's axial, coronal and sagittal planes through `at_mm` (reference frame;
    /// each plane at the point's coordinate along its fixed axis), trilinear.
    pub fn orthogonal(grid: &Grid, at_mm: geom::Vec3) -> Self {
        let planes = Orientation::ALL.iter().map(|&o| Plane::of_grid(grid, o, at_mm.get(o.axes().0))).collect();
        SliceViews { planes, interp: Interpolation::Linear }
    }
}

/// A published slice: its plane and its pixels as of the last update.
#[derive(Clone, Debug, PartialEq)]
pub struct SliceImage {
    /// The plane.
    pub plane: Plane,
    /// Values and reach.
    pub slice: Arc<Slice>,
}

/// The worker's live slices.
#[derive(Default)]
pub(crate) struct LiveSlices {
    live: Vec<LiveSlice>,
    /// What is published (a slice's `Arc` is replaced only when its pixels changed).
    pub(crate) images: Vec<SliceImage>,
}

impl LiveSlices {
    /// Takes new views (`None`: none) and reslices them in full.
    pub(crate) fn set(&mut self, views: Option<SliceViews>, buffer: &ReconBuffer<u8>) {
        let vol = volume_view(buffer);
        self.live = views
            .map(|v| v.planes.iter().map(|p| LiveSlice::new(&vol, Some(&buffer.acc), *p, v.interp, None)).collect())
            .unwrap_or_default();
        self.publish_all();
    }

    /// Reslices every view in full (the volume was replaced: a reset, a regrid, a new
    /// reconstruction method).
    pub(crate) fn refresh_all(&mut self, buffer: &ReconBuffer<u8>) {
        if self.live.is_empty() {
            return;
        }
        let vol = volume_view(buffer);
        for l in &mut self.live {
            *l = LiveSlice::new(&vol, Some(&buffer.acc), l.plane, l.interp, l.slab);
        }
        self.publish_all();
    }

    /// Brings every view up to date after `changed` voxels changed; returns the time, ms.
    pub(crate) fn update(&mut self, buffer: &ReconBuffer<u8>, changed: &VoxelBox) -> f64 {
        if self.live.is_empty() || changed.is_empty() {
            return 0.0;
        }
        let t0 = Instant::now();
        let vol = volume_view(buffer);
        for (l, out) in self.live.iter_mut().zip(&mut self.images) {
            if l.update(&vol, Some(&buffer.acc), changed) > 0 {
                out.slice = Arc::new(l.slice.clone());
            }
        }
        t0.elapsed().as_secs_f64() * 1e3
    }

    fn publish_all(&mut self) {
        self.images =
            self.live.iter().map(|l| SliceImage { plane: l.plane, slice: Arc::new(l.slice.clone()) }).collect();
    }
}
