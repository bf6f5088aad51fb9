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
    /// Also the probe plane: the plane of each newest inserted frame resliced from the
    /// volume after its insert (what the compounding made of that plane), published as
    /// [`Output::probe_slice`](crate::Output::probe_slice).
    pub probe: bool,
}

/// The longest side of the probe plane's image, pixels (a frame larger than this is
/// resliced at a coarser pixel, covering the same area).
pub const PROBE_MAX_PX: usize = 256;

/// The plane of `frame` (its pose's image plane, centred on the image, rows along the
/// image's x; `v` made orthogonal to `u` should the pose shear them), at most
/// [`PROBE_MAX_PX`] a side; `None` without a pose or with a degenerate one.
pub fn probe_plane(frame: &acquire::Frame) -> Option<Plane> {
    let m = frame.reference_from_image?;
    let (w, h) = (frame.width.max(1), frame.height.max(1));
    let ux = m.transform_vector(geom::Vec3::new(1.0, 0.0, 0.0));
    let vy = m.transform_vector(geom::Vec3::new(0.0, 1.0, 0.0));
    let (su, sv) = (ux.length(), vy.length());
    if !(su > 1e-9 && sv > 1e-9 && su.is_finite() && sv.is_finite()) {
        return None;
    }
    let u = ux * (1.0 / su);
    let v_raw = vy - u * vy.dot(u);
    let v = v_raw * (1.0 / v_raw.length().max(1e-12));
    let k = w.max(h).div_ceil(PROBE_MAX_PX);
    let centre = m.transform_point(geom::Vec3::new(0.5 * (w - 1) as f64, 0.5 * (h - 1) as f64, 0.0));
    let plane = Plane {
        centre_mm: centre,
        u,
        v,
        spacing_mm: [su * k as f64, sv * k as f64],
        width: w.div_ceil(k),
        height: h.div_ceil(k),
    };
    plane.validate().ok().map(|()| plane)
}

impl SliceViews {
    /// The grid's axial, coronal and sagittal planes through `at_mm` (reference frame;
    /// each plane at the point's coordinate along its fixed axis), trilinear.
    pub fn orthogonal(grid: &Grid, at_mm: geom::Vec3) -> Self {
        let planes = Orientation::ALL.iter().map(|&o| Plane::of_grid(grid, o, at_mm.get(o.axes().0))).collect();
        SliceViews { planes, interp: Interpolation::Linear, probe: false }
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
    /// Whether the probe plane is asked for, and its latest image.
    probe: bool,
    pub(crate) probe_image: Option<SliceImage>,
}

impl LiveSlices {
    /// Takes new views (`None`: none) and reslices them in full.
    pub(crate) fn set(&mut self, views: Option<SliceViews>, buffer: &ReconBuffer<u8>) {
        let vol = volume_view(buffer);
        self.probe = views.as_ref().is_some_and(|v| v.probe);
        if !self.probe {
            self.probe_image = None;
        }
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
        // The views share their interpolation and have no slab: one parallel pass.
        let interp = self.live[0].interp;
        let mut jobs: Vec<_> = self.live.iter_mut().map(|l| (l.plane, &mut l.slice)).collect();
        render::reslice::reslice_many_into(&vol, Some(&buffer.acc), &mut jobs, interp, None);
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

    /// Reslices the probe plane of `frame` (the newest inserted), when asked for; returns
    /// the time, ms.
    pub(crate) fn update_probe(&mut self, buffer: &ReconBuffer<u8>, frame: &acquire::Frame) -> f64 {
        let Some(plane) = self.probe.then(|| probe_plane(frame)).flatten() else { return 0.0 };
        let t0 = Instant::now();
        let slice =
            render::reslice::reslice(&volume_view(buffer), Some(&buffer.acc), &plane, Interpolation::Linear, None);
        self.probe_image = Some(SliceImage { plane, slice: Arc::new(slice) });
        t0.elapsed().as_secs_f64() * 1e3
    }

    fn publish_all(&mut self) {
        self.images =
            self.live.iter().map(|l| SliceImage { plane: l.plane, slice: Arc::new(l.slice.clone()) }).collect();
    }
}
