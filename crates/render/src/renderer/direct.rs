//! Full renders with no cache: the reference (shaded path) and the direct cast (scalar
//! path), as `echo3d render` runs them.

use super::*;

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

/// What a direct render of the scalar path samples: the samples on its rays inside the
/// volume box, and those it interpolates (the others are in blocks the transfer function
/// hides, leapt over, past an "over" ray's early termination, or, for MIP, in blocks
/// whose maximum cannot raise the ray's; rays cast in packets count every sample their
/// lanes compute). Counted by a pass of their own, so the render's loops carry no
/// counter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SampleCounts {
    /// Samples inside the volume box.
    pub in_box: u64,
    /// Samples interpolated.
    pub taken: u64,
}

/// The [`SampleCounts`] of `render_direct(settings, vol)`; `None` off the scalar path.
pub fn sample_counts(settings: &RenderSettings, vol: &VolumeView<'_>) -> Option<SampleCounts> {
    if !uses_scalar_path(settings, vol) {
        return None;
    }
    let (f, _, _) = settings.camera.basis();
    let st = ScalarState::new(settings, vol, -f);
    let spans = RaySpans::new(&settings.camera, &vol.grid.bounds(), step_mm(settings, &vol.grid));
    let sampler = Sampler::new(u8_data(vol), vol.grid.dims)?;
    let scene = st.scene(sampler);
    let (in_box, taken) = crate::cast::count_samples(&scene, &spans, &vol.grid, settings.mode);
    Some(SampleCounts { in_box, taken })
}
