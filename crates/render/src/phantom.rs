//! A synthetic speckle-like volume, the render benchmarks' and tests' stand-in for real
//! ultrasound: nested ellipsoids (230 / 160 / 100 / 50) over a background of 10, all with
//! Gaussian-like noise of sigma 8, so there is no empty space to skip by value zero and
//! most samples lie just under a B-mode transfer function's first opacity point.

use rayon::prelude::*;

/// Value of the background and of each nested shell, outermost first.
const LEVELS: [f64; 5] = [10.0, 50.0, 100.0, 160.0, 230.0];
/// Noise standard deviation, in scalar units.
const NOISE_SIGMA: f64 = 8.0;

/// The volume of `dims` voxels (x fastest), the same for the same `seed`.
pub fn speckle_volume(dims: [usize; 3], seed: u64) -> Vec<u8> {
    let [nx, ny, nz] = dims;
    let mut out = vec![0u8; nx * ny * nz];
    if out.is_empty() {
        return out;
    }
    out.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slice)| {
        let mut rng = seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
        let mut uniform = move || {
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let c = |i: usize, n: usize| (i as f64 + 0.5) / n as f64 * 2.0 - 1.0;
        for j in 0..ny {
            for i in 0..nx {
                let (x, y, z) = (c(i, nx), c(j, ny), c(k, nz));
                // Shell s holds points inside an ellipsoid shrunk by s; offset centres so the
                // shells are not concentric spheres.
                let mut level = LEVELS[0];
                for (s, &v) in LEVELS.iter().enumerate().skip(1) {
                    let r = 1.0 - 0.2 * s as f64;
                    let (dx, dy, dz) = (x - 0.05 * s as f64, y + 0.03 * s as f64, z);
                    if (dx / (0.95 * r)).powi(2) + (dy / (0.8 * r)).powi(2) + (dz / (0.7 * r)).powi(2) <= 1.0 {
                        level = v;
                    }
                }
                // Irwin-Hall: the sum of 12 uniforms less 6 is close to a unit Gaussian.
                let g: f64 = (0..12).map(|_| uniform()).sum::<f64>() - 6.0;
                slice[j * nx + i] = (level + NOISE_SIGMA * g).round().clamp(0.0, 255.0) as u8;
            }
        }
    });
    out
}
