//! What the UI shows beside the rendering: the histogram of reached voxels (under the
//! transfer-function editor) and the undersampling overlay (the paper asks that the user
//! be made aware of undersampling: voxels no frame reached, or reached only weakly).

use rayon::prelude::*;
use recon::ReconBuffer;
use render::Camera;

use crate::types::Overlay;

/// Kernel weight below which a voxel counts as reached only by kernel tails (the centre of
/// one octahedral kernel weighs 1).
pub const WEAK_WEIGHT: f32 = 0.25;

/// 256-bin histogram of the values of voxels some frame reached.
pub fn histogram(buffer: &ReconBuffer<u8>) -> Vec<u64> {
    // One pass over slabs in parallel (the histogram's sum is the coverage).
    const SLAB: usize = 1 << 20;
    buffer
        .values
        .par_chunks(SLAB)
        .zip(buffer.acc.par_chunks(SLAB))
        .fold(
            || vec![0u64; 256],
            |mut h, (vs, acc)| {
                for (v, a) in vs.iter().zip(acc) {
                    h[*v as usize] += u64::from(*a != 0);
                }
                h
            },
        )
        .reduce(
            || vec![0u64; 256],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    *x += y;
                }
                a
            },
        )
}

/// True when voxel `i` is undersampled: never reached, or (with `weak_weight`, for the
/// kernel method) its summed kernel weight is below it.
#[inline]
fn undersampled(buffer: &ReconBuffer<u8>, i: usize, weak_weight: Option<f32>) -> bool {
    buffer.acc[i] == 0 || weak_weight.is_some_and(|w| buffer.weight.get(i).is_some_and(|x| *x < w))
}

/// The overlay for `camera`, at `1 / downscale` of its resolution: per pixel the fraction
/// of samples (one per voxel of the smallest spacing, nearest voxel) inside the grid's
/// voxel-centre box that are undersampled.
pub fn undersampling(camera: &Camera, buffer: &ReconBuffer<u8>, weak_weight: Option<f32>, downscale: usize) -> Overlay {
    let g = &buffer.grid;
    let ds = downscale.max(1);
    let (w, h) = (camera.width.div_ceil(ds), camera.height.div_ceil(ds));
    let bounds = g.bounds();
    let (lo, hi) = (bounds.min, bounds.max.to_array());
    let step = g.min_spacing_mm();
    let mut fraction = vec![0u8; w * h];
    fraction.par_chunks_mut(w.max(1)).enumerate().for_each(|(py, row)| {
        for (px, out) in row.iter_mut().enumerate() {
            let ray = camera.ray((px * ds + ds / 2).min(camera.width - 1), (py * ds + ds / 2).min(camera.height - 1));
            // Slab test against the voxel-centre box.
            let (mut t0, mut t1) = (0f64, f64::INFINITY);
            for a in 0..3 {
                let (o, d) = (ray.origin.get(a), ray.dir.get(a));
                let (l, u) = (lo.get(a), hi[a]);
                if d.abs() < 1e-12 {
                    if o < l || o > u {
                        t1 = -1.0;
                    }
                    continue;
                }
                let (a0, a1) = ((l - o) / d, (u - o) / d);
                t0 = t0.max(a0.min(a1));
                t1 = t1.min(a0.max(a1));
            }
            if t1 < t0 {
                continue;
            }
            let (mut total, mut under) = (0u32, 0u32);
            let mut t = t0 + 0.5 * step;
            while t <= t1 {
                let p = ray.at(t);
                let idx = [0, 1, 2].map(|a| {
                    let v = ((p.get(a) - lo.get(a)) / g.spacing_mm.get(a)).round();
                    (v.max(0.0) as usize).min(g.dims[a] - 1)
                });
                total += 1;
                if undersampled(buffer, g.index(idx[0], idx[1], idx[2]), weak_weight) {
                    under += 1;
                }
                t += step;
            }
            if total > 0 {
                *out = ((under as f64 / total as f64) * 255.0).round() as u8;
            }
        }
    });
    Overlay { width: w, height: h, fraction }
}
