//! Picking: the 3-D point under a pixel of the current view. With over or additive
//! compositing it is where the ray's accumulated opacity (composited front to back) first
//! reaches half of the pixel's own opacity (the ray's total: 0.5 on an opaque surface;
//! lower on the faint tissue of a B-mode transfer function), interpolated between the two
//! samples around that depth, and nothing where the pixel's opacity is below
//! [`MIN_PICK_OPACITY`]; with
//! MIP it is the sample of the ray's largest value (the first of equals). A ray the ray
//! cache holds is answered from its cached samples, without resampling; any other ray is
//! sampled along its span at the view's step. Objects (cutaways, polygons) are not
//! considered: the point is the volume's.

use super::*;
use crate::tf::corrected_opacity;

/// The fraction of the pixel's opacity at which a pick stops.
pub const PICK_OPACITY: f32 = 0.5;

/// A pixel less opaque than this shows nothing to pick.
pub const MIN_PICK_OPACITY: f32 = 0.01;

/// What a pick found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pick {
    /// The point, reference frame, mm.
    pub point_mm: Vec3,
    /// Its distance along the ray from the ray's origin, mm.
    pub depth_mm: f64,
    /// True when the ray cache answered (no sample was taken).
    pub from_cache: bool,
}

/// The depth (in samples from the ray's entry) where opacity accumulated over `alphas`
/// first reaches [`PICK_OPACITY`] of its total, interpolated between that sample and the
/// one before; `None` when the total is below [`MIN_PICK_OPACITY`].
fn opacity_depth(alphas: &[f32]) -> Option<f64> {
    let total = alphas.iter().fold(0.0f32, |acc, a| acc + (1.0 - acc) * a.clamp(0.0, 1.0));
    if total < MIN_PICK_OPACITY {
        return None;
    }
    let target = PICK_OPACITY * total;
    let mut acc = 0.0f32;
    for (k, a) in alphas.iter().enumerate() {
        let next = acc + (1.0 - acc) * a.clamp(0.0, 1.0);
        if next >= target {
            let t = if next > acc { ((target - acc) / (next - acc)) as f64 } else { 1.0 };
            return Some(k as f64 - 1.0 + t);
        }
        acc = next;
    }
    None
}

/// Trilinear value at voxel coordinates `u` (clamped into the grid).
fn trilinear(data: &Scalars<'_>, dims: [usize; 3], u: [f64; 3]) -> f64 {
    let mut b = [0usize; 3];
    let mut f = [0f64; 3];
    for a in 0..3 {
        let c = u[a].clamp(0.0, (dims[a] - 1) as f64);
        b[a] = (c as usize).min(dims[a].saturating_sub(2));
        f[a] = if dims[a] == 1 { 0.0 } else { c - b[a] as f64 };
    }
    let at = |i: usize, j: usize, k: usize| {
        let x = (b[0] + i).min(dims[0] - 1);
        let y = (b[1] + j).min(dims[1] - 1);
        let z = (b[2] + k).min(dims[2] - 1);
        let idx = (z * dims[1] + y) * dims[0] + x;
        match data {
            Scalars::U8(v) => v[idx] as f64,
            Scalars::F32(v) => v[idx] as f64,
        }
    };
    let lx = |j, k| at(0, j, k) + (at(1, j, k) - at(0, j, k)) * f[0];
    let ly = |k| lx(0, k) + (lx(1, k) - lx(0, k)) * f[1];
    ly(0) + (ly(1) - ly(0)) * f[2]
}

impl IncrementalRenderer {
    /// True when the ray cache holds pixel `p`'s ray.
    fn cache_holds(&self, p: usize) -> bool {
        self.cache.is_some() && (self.unfilled.is_empty() || self.unfilled[p / 64] >> (p % 64) & 1 == 0)
    }

    /// The cached samples' opacities of pixel `p` (the cache holds its ray).
    fn cached_alphas(&self, p: usize) -> Option<Vec<f32>> {
        let c = self.cache.as_ref()?;
        let n = *c.count.get(p)? as usize;
        match c.leaves {
            Leaves::Rgba => Some(c.data[c.node_offset[p]..c.node_offset[p] + n].iter().map(|s| s[3]).collect()),
            Leaves::Index => {
                let table = &self.scalar.as_ref()?.table;
                let leaves = &c.index[c.index_offset[p]..c.index_offset[p] + n];
                Some(leaves.iter().map(|&i| if i == SKIPPED { 0.0 } else { table.over_at(i as usize)[3] }).collect())
            }
        }
    }

    /// The 3-D point under pixel (`x`, `y`) of the image (row 0 at the top), by the rule
    /// of `renderer::pick`; `None` when the ray misses the volume or nothing on it
    /// is opaque enough.
    pub fn pick(&self, x: usize, y: usize, vol: &VolumeView<'_>) -> Option<Pick> {
        let spans = &self.spans;
        if x >= spans.width || y >= spans.height {
            return None;
        }
        let p = y * spans.width + x;
        let n = spans.count[p] as usize;
        if n == 0 {
            return None;
        }
        let g = &vol.grid;
        let (u0, du) = voxel_ray(&spans.rays[p], spans.t_enter[p], spans.step_mm, g.origin_mm, inv(g.spacing_mm));
        let value = |k: usize| {
            let k = k as f64;
            trilinear(&vol.data, g.dims, [u0[0] + k * du[0], u0[1] + k * du[1], u0[2] + k * du[2]])
        };
        let tf = &self.settings.tf;
        let unit = tf.opacity_unit_mm.unwrap_or(g.min_spacing_mm());
        let (k, from_cache) = if self.settings.mode == CompositeMode::Mip {
            let mut best = (0usize, f64::NEG_INFINITY);
            for k in 0..n {
                let v = value(k);
                if v > best.1 {
                    best = (k, v);
                }
            }
            (Some(best.0 as f64), false)
        } else if let Some(alphas) = self.cache_holds(p).then(|| self.cached_alphas(p)).flatten() {
            (opacity_depth(&alphas), true)
        } else {
            let alpha = |k: usize| corrected_opacity(tf.opacity_at(value(k) as f32), spans.step_mm, unit);
            (opacity_depth(&(0..n).map(alpha).collect::<Vec<_>>()), false)
        };
        let depth_mm = spans.t_enter[p] + k? * spans.step_mm;
        Some(Pick { point_mm: spans.rays[p].at(depth_mm), depth_mm, from_cache })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Projection;
    use crate::tf::TransferFunction;

    fn settings(grid: &Grid, sampling: Sampling) -> RenderSettings {
        RenderSettings {
            camera: Camera::framing(&grid.bounds(), 64, 64),
            tf: step_tf(),
            shading: Shading::Value,
            mode: CompositeMode::Over,
            step_voxels: 0.7,
            clipping: Clipping::DBuffer,
            cache: CacheKind::Hierarchical { arity: 4 },
            sampling,
        }
    }

    /// A 40^3 volume of 1 mm voxels, 0 except an opaque box (255) over voxels 20..=39 in
    /// x: its face, the iso-128 crossing, lies at x = 19.5 mm.
    fn scene() -> (Grid, Vec<u8>) {
        let grid = Grid::new(Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 1.0), [40, 40, 40]).expect("grid");
        let mut data = vec![0u8; grid.voxel_count()];
        for z in 0..40 {
            for y in 0..40 {
                for x in 20..40 {
                    data[grid.index(x, y, z)] = 255;
                }
            }
        }
        (grid, data)
    }

    /// A step transfer function: transparent below 128, opaque from it.
    fn step_tf() -> TransferFunction {
        TransferFunction {
            opacity: vec![[0.0, 0.0], [127.9, 0.0], [128.0, 1.0], [255.0, 1.0]],
            ..TransferFunction::default()
        }
    }

    /// Half of the pixel's opacity: on faint samples too; nothing on a transparent ray.
    #[test]
    fn the_pick_depth_is_where_half_the_pixels_opacity_is_reached() {
        let d = opacity_depth(&[0.0, 0.1, 0.1, 0.1, 0.0]).expect("faint but visible");
        let total = 1.0 - 0.9f64.powi(3);
        let t = (0.5 * total - 0.1) / 0.09;
        assert!((d - (1.0 + t)).abs() < 1e-5, "{d}");
        assert_eq!(opacity_depth(&[0.0, 1.0, 1.0]), Some(0.5));
        assert_eq!(opacity_depth(&[0.001; 5]), None);
        assert_eq!(opacity_depth(&[]), None);
    }

    /// The picked point lies within half a ray step of the box's face, for perspective and
    /// orthographic cameras, before and after a view change, sampled and from the cache.
    #[test]
    fn a_pick_lands_on_the_opaque_face() {
        let (grid, data) = scene();
        let vol = VolumeView { grid, data: Scalars::U8(&data) };
        let face_x = 19.5;
        let projections = [Projection::Perspective { fov_deg: 30.0 }, Projection::Orthographic { height_mm: 50.0 }];
        for (projection, sampling) in projections.into_iter().zip([Sampling::Scalar, Sampling::Shaded]) {
            let mut r: Option<IncrementalRenderer> = None;
            for eye_y in [20.0, 27.0] {
                let mut s = settings(&grid, sampling);
                s.camera.projection = projection;
                s.camera.eye = Vec3::new(-80.0, eye_y, 21.0);
                s.camera.target = Vec3::new(20.0, 20.0, 20.0);
                s.camera.up = Vec3::new(0.0, 0.0, 1.0);
                // The first view rendered in full, the second as a view change.
                let r = match r.as_mut() {
                    None => {
                        let mut fresh = IncrementalRenderer::new(s.clone(), &vol);
                        fresh.full(&vol);
                        r.insert(fresh)
                    }
                    Some(old) => {
                        assert!(old.reconfigure(&s, &vol).is_some());
                        old
                    }
                };
                let step = r.spans().step_mm;
                for (x, y) in [(32, 32), (20, 40), (45, 30)] {
                    let p = r.pick(x, y, &vol).expect("the ray hits the box");
                    // The shaded path's full render fills the cache; the scalar path's
                    // direct cast leaves none, so the ray is sampled.
                    assert_eq!(p.from_cache, sampling == Sampling::Shaded);
                    // The ray's distance to the face plane along its direction.
                    let ray = r.spans().rays[y * 64 + x];
                    let along = (p.point_mm.x - face_x) / ray.dir.x;
                    assert!(along.abs() <= 0.5 * step + 1e-9, "{projection:?} ({x}, {y}): {along} mm off");
                }
                // From the ray cache: the same rule on its samples.
                if sampling == Sampling::Scalar {
                    assert!(r.prepare_cache(&vol));
                    let p = r.pick(32, 32, &vol).expect("hit");
                    assert!(p.from_cache, "the cache holds every ray now");
                    let ray = r.spans().rays[32 * 64 + 32];
                    assert!(((p.point_mm.x - face_x) / ray.dir.x).abs() <= 0.5 * step + 1e-9);
                }
                // A ray that misses the volume picks nothing.
                s.camera.eye = Vec3::new(-80.0, 200.0, 21.0);
                s.camera.target = Vec3::new(20.0, 200.0, 20.0);
                let miss = IncrementalRenderer::new(s, &vol);
                assert_eq!(miss.pick(32, 32, &vol), None);
            }
        }
    }
}
