//! What a render will hold in memory, estimated before anything is allocated, and checked
//! against the machine's budget (`geom::budget`): the shade buffer, the image, the ray
//! spans and, for the incremental renderer, the ray cache (sampled over at most 64k
//! pixels: exact for the box, within a few percent for the sum), and the span cells of
//! the objects drawn with the volume (an upper bound from their projected rectangles).

use geom::{Grid, Vec3};

use crate::cache::{index_group, tree_nodes, CacheKind};
use crate::shade::Rgba;
use crate::spans::ray_box;
use crate::{Camera, RenderError, RenderSettings, Sampling, Shading};

/// Bytes a renderer for `settings` over `grid` holds: with the ray cache when `cached`
/// (the incremental renderer), without it for the direct full render.
pub fn estimate_bytes(settings: &RenderSettings, grid: &Grid) -> (u64, u64) {
    let cam = &settings.camera;
    let (w, h) = (cam.width as u64, cam.height as u64);
    let px = w * h;
    let rgba = std::mem::size_of::<Rgba>() as u64;
    // The scalar path (value shading of a u8 volume, assumed) keeps block tables instead
    // of a shade buffer, and table indices in its cache.
    let scalar = settings.sampling == Sampling::Scalar && matches!(settings.shading, Shading::Value);
    let volume_state = if scalar { grid.voxel_count() as u64 / 16 } else { grid.voxel_count() as u64 * rgba };
    // Shade buffer or blocks, image, spans (ray, entry, count, offset) and per-pixel clip
    // ranges.
    let fixed = volume_state + px * (rgba + 48 + 8 + 4 + 8 + 16 + 32);
    let step_mm = settings.step_voxels.max(1e-3) * grid.min_spacing_mm();
    let bounds = grid.bounds();
    // Samples and cache bytes over a sub-grid of pixels, scaled to all of them.
    let per_ray = |n: usize| -> u64 {
        let nodes = |n: usize, k: usize| tree_nodes(n, k.clamp(2, 16)) as u64 * rgba;
        match (settings.cache, scalar) {
            (CacheKind::Linear, false) => n as u64 * rgba,
            (CacheKind::Linear, true) => n as u64 * 2,
            (CacheKind::Hierarchical { arity }, false) => nodes(n, arity),
            (CacheKind::Hierarchical { arity }, true) => n as u64 * 2 + nodes(n.div_ceil(index_group(arity)), arity),
        }
    };
    let stride = ((px as f64 / 65_536.0).sqrt().ceil() as usize).max(1);
    let (mut cache, mut traced) = (0f64, 0u64);
    for py in (0..cam.height).step_by(stride) {
        for px_i in (0..cam.width).step_by(stride) {
            traced += 1;
            if let Some((t0, t1)) = ray_box(&cam.ray(px_i, py), &bounds) {
                cache += per_ray(((t1 - t0) / step_mm).floor() as usize + 1) as f64;
            }
        }
    }
    let cache = (cache * px as f64 / traced.max(1) as f64) as u64;
    (fixed, fixed + cache)
}

/// Checks the estimate (with the cache when `cached`) against the memory budget.
pub fn check_budget(settings: &RenderSettings, grid: &Grid, cached: bool) -> Result<u64, RenderError> {
    let (direct, incremental) = estimate_bytes(settings, grid);
    let bytes = if cached { incremental } else { direct };
    let what = format!(
        "rendering {} x {} pixels over {:?} voxels at step {} voxel{}",
        settings.camera.width,
        settings.camera.height,
        grid.dims,
        settings.step_voxels,
        if cached { " with the ray cache" } else { "" }
    );
    geom::check_budget(what, bytes)
        .map_err(|e| RenderError::BadSetting { name: "image size", message: e.to_string() })?;
    Ok(bytes)
}

/// At most how many span cells `geometry` makes in an image of `camera`: per object, the
/// pixels of its projected bounding rectangle (the whole image when a corner lies behind
/// the eye), times two for a polyhedron (where a ray enters and leaves it), one for a
/// polygon.
pub fn span_cells_upper_bound(geometry: &crate::geometry::Geometry, camera: &Camera) -> u64 {
    use crate::geometry::{Item, Shape};
    let (w, h) = (camera.width as f64, camera.height as f64);
    let rays = camera.rays();
    let area = |corners: &[Vec3]| -> u64 {
        let mut lo = (f64::INFINITY, f64::INFINITY);
        let mut hi = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for &c in corners {
            let Some((x, y)) = rays.project(c) else { return (w * h) as u64 };
            lo = (lo.0.min(x), lo.1.min(y));
            hi = (hi.0.max(x), hi.1.max(y));
        }
        let span = |a: f64, b: f64, n: f64| (b.min(n) - a.max(0.0) + 1.0).clamp(0.0, n);
        (span(lo.0, hi.0, w) * span(lo.1, hi.1, h)) as u64
    };
    let v3 = |a: [f64; 3]| Vec3::new(a[0], a[1], a[2]);
    geometry
        .objects
        .iter()
        .filter(|o| o.enabled)
        .map(|o| match &o.item {
            Item::Polygon { vertices_mm, .. } => area(&vertices_mm.iter().map(|v| v3(*v)).collect::<Vec<_>>()),
            Item::Polyhedron { shape: Shape::Box { min_mm, max_mm }, .. } => {
                let (a, b) = (v3(*min_mm), v3(*max_mm));
                let corners: Vec<Vec3> = (0..8)
                    .map(|k| Vec3::new([a.x, b.x][k & 1], [a.y, b.y][k >> 1 & 1], [a.z, b.z][k >> 2 & 1]))
                    .collect();
                2 * area(&corners)
            }
            // An oriented box or a set of planes: the whole image (cut by the volume's box
            // when drawn, so a bound from the planes alone could be unbounded).
            Item::Polyhedron { .. } => 2 * (w * h) as u64,
        })
        .fold(0u64, u64::saturating_add)
}

/// Bytes the span cells of `geometry` may take at most (a cell and its pixel while they
/// are built, and the cell kept).
pub fn span_cell_bytes(geometry: &crate::geometry::Geometry, camera: &Camera) -> u64 {
    span_cells_upper_bound(geometry, camera).saturating_mul(48)
}

/// Checks that the span cells of `geometry` in `settings`' image fit the memory budget
/// (each object scan-converted into per-pixel cells; 20,000 large triangles took
/// gigabytes); the error names the objects and the image.
pub fn check_geometry_budget(
    settings: &RenderSettings,
    geometry: &crate::geometry::Geometry,
) -> Result<u64, RenderError> {
    let bytes = span_cell_bytes(geometry, &settings.camera);
    let what = format!(
        "the span cells of {} objects over {} x {} pixels",
        geometry.objects.len(),
        settings.camera.width,
        settings.camera.height
    );
    geom::check_budget(what, bytes).map_err(|e| RenderError::Geometry(e.to_string()))?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use geom::Vec3;

    use super::*;
    use crate::{Camera, RenderSettings, TransferFunction};

    #[test]
    fn the_estimate_matches_a_real_cache_and_refuses_the_absurd() {
        let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [40, 30, 20]).expect("grid");
        let mut s = RenderSettings {
            camera: Camera::framing(&grid.bounds(), 64, 48),
            tf: TransferFunction::default(),
            shading: Default::default(),
            mode: Default::default(),
            step_voxels: 0.5,
            clipping: Default::default(),
            cache: CacheKind::Linear,
            // The shaded path makes its cache in the full render.
            sampling: crate::Sampling::Shaded,
        };
        let data = vec![0u8; grid.voxel_count()];
        let vol = crate::VolumeView { grid, data: crate::Scalars::U8(&data) };
        let mut r = crate::IncrementalRenderer::new(s.clone(), &vol);
        r.full(&vol);
        let (direct, est) = estimate_bytes(&s, &grid);
        let real = r.cache_bytes() as u64;
        let est_cache = est - direct;
        assert!((est_cache as f64 - real as f64).abs() <= 0.05 * real as f64, "estimate {est_cache} vs {real}");
        // The scalar path's cache (made by the first update), linear and hierarchical.
        for cache in [CacheKind::Linear, CacheKind::default()] {
            let scalar = RenderSettings { sampling: crate::Sampling::Scalar, cache, ..s.clone() };
            let mut r = crate::IncrementalRenderer::new(scalar.clone(), &vol);
            r.full(&vol);
            let change =
                crate::VolumeChange { voxels: geom::VoxelBox::whole(grid.dims), slabs: Vec::new(), reach_mm: 0.0 };
            r.update(&vol, &change);
            let (direct, est) = estimate_bytes(&scalar, &grid);
            let (real, est_cache) = (r.cache_bytes() as u64, est - direct);
            assert!(real > 0);
            assert!((est_cache as f64 - real as f64).abs() <= 0.05 * real as f64, "{cache:?}: {est_cache} vs {real}");
            let samples = r.spans().total_samples() as u64;
            assert!(real <= 4 * samples, "{cache:?}: {real} B for {samples} samples");
        }
        s.camera.width = 8192;
        s.camera.height = 8192;
        let big = Grid::new(Vec3::ZERO, Vec3::new(0.5, 0.5, 0.5), [512, 512, 512]).expect("grid");
        let e = check_budget(&s, &big, true).unwrap_err().to_string();
        assert!(e.contains("8192 x 8192") && e.contains("budget"), "{e}");
    }
}
