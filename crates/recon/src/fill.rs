//! Hole filling after reconstruction (`vtkIGSIOFillHolesInVolume`): a voxel no pixel
//! reached (accumulator 0) takes a value from known neighbours. Elements are tried in
//! order; the first that succeeds wins; if none does the voxel is 0. One pass reads only
//! the unfilled volume, so the result does not depend on the visiting order.

use rayon::prelude::*;

use crate::{Grid, ReconError, Sample};
use geom::Progress;

/// A hole-filling method with its parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HoleFill {
    /// Interpolate along the best of 13 line directions (sticks) through the hole.
    Stick {
        /// Longest stick, voxels.
        length_limit: usize,
        /// How many of the best sticks are averaged (ties all count).
        sticks_to_use: usize,
    },
    /// Gaussian-weighted mean of known voxels in a cube.
    Gaussian {
        /// Cube width (odd).
        size: usize,
        /// Standard deviation, voxels.
        stdev: f64,
        /// Known fraction that must be exceeded.
        min_known_ratio: f64,
        /// Also weight by the accumulator (GAUSSIAN_ACCUMULATION).
        by_accumulation: bool,
    },
    /// 1/r weighted mean of known voxels in a cube.
    DistanceWeightInverse {
        /// Cube width (odd).
        size: usize,
        /// Known fraction that must be exceeded.
        min_known_ratio: f64,
    },
    /// Plain mean of the smallest cube (half-width 1, 2, ...) that has a known voxel.
    NearestNeighbor {
        /// Largest cube width (odd).
        size: usize,
        /// Known fraction that must be exceeded (of `size`^3).
        min_known_ratio: f64,
    },
}

const STICKS: [[i64; 3]; 13] = [
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [1, 1, 0],
    [1, 0, 1],
    [0, 1, 1],
    [1, -1, 0],
    [1, 0, -1],
    [0, 1, -1],
    [1, 1, 1],
    [-1, 1, 1],
    [1, -1, 1],
    [-1, -1, 1],
];

struct View<'a, T> {
    dims: [i64; 3],
    values: &'a [T],
    acc: &'a [u16],
}

impl<T: Sample> View<'_, T> {
    #[inline]
    fn at(&self, p: [i64; 3]) -> Option<usize> {
        if (0..3).all(|a| p[a] >= 0 && p[a] < self.dims[a]) {
            Some(((p[2] * self.dims[1] + p[1]) * self.dims[0] + p[0]) as usize)
        } else {
            None
        }
    }

    fn stick(&self, p: [i64; 3], limit: usize, use_n: usize) -> Option<T> {
        let limit = limit as i64;
        let mut values = [0f64; 13];
        let mut weights = [0f64; 13];
        for (s, d) in STICKS.iter().enumerate() {
            let find = |sign: i64, max_steps: i64| -> Option<(i64, T)> {
                for j in 1..=max_steps {
                    let q = [0, 1, 2].map(|a| p[a] + sign * j * d[a]);
                    let o = self.at(q)?;
                    if self.acc[o] != 0 {
                        return Some((j, self.values[o]));
                    }
                }
                None
            };
            let Some((fwd, fwd_val)) = find(1, limit - 1) else { continue };
            let Some((rvs, rvs_val)) = find(-1, limit - 1 - fwd) else { continue };
            let total = (fwd + rvs + 1) as f64;
            let weight_fwd = (rvs + 1) as f64 / total;
            let weight_rvs = 1.0 - weight_fwd;
            let len = ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64).sqrt();
            weights[s] = 1.0 / (total * len);
            // PLUS stores the stick's value in the voxel type (truncating).
            values[s] = T::from_f64_trunc(weight_rvs * rvs_val.to_f64() + weight_fwd * fwd_val.to_f64()).to_f64();
        }
        let (mut used, mut sum_v, mut sum_w) = (0usize, 0f64, 0f64);
        while used < use_n {
            let max = weights.iter().cloned().fold(0.0, f64::max);
            if max == 0.0 {
                break;
            }
            for s in 0..13 {
                if weights[s] == max {
                    sum_v += values[s] * weights[s];
                    sum_w += weights[s];
                    used += 1;
                    weights[s] = 0.0;
                }
            }
        }
        (sum_w != 0.0).then(|| T::from_f64_trunc(sum_v / sum_w))
    }

    fn kernel(&self, p: [i64; 3], size: usize, min_ratio: f64, weight: impl Fn([i64; 3], u16) -> f64) -> Option<T> {
        let h = (size as i64 - 1) / 2;
        let (mut sv, mut sw, mut known) = (0f64, 0f64, 0usize);
        for dz in -h..=h {
            for dy in -h..=h {
                for dx in -h..=h {
                    let Some(o) = self.at([p[0] + dx, p[1] + dy, p[2] + dz]) else { continue };
                    if self.acc[o] == 0 {
                        continue;
                    }
                    let w = weight([dx, dy, dz], self.acc[o]);
                    sv += self.values[o].to_f64() * w;
                    sw += w;
                    known += 1;
                }
            }
        }
        if sw == 0.0 {
            return None;
        }
        ((known as f64 / (size * size * size) as f64) > min_ratio).then(|| T::from_f64_trunc(sv / sw))
    }

    fn nearest(&self, p: [i64; 3], size: usize, min_ratio: f64) -> Option<T> {
        let max_h = (size as i64 - 1) / 2;
        for h in 1..=max_h {
            let (mut sv, mut known) = (0f64, 0usize);
            for dz in -h..=h {
                for dy in -h..=h {
                    for dx in -h..=h {
                        let Some(o) = self.at([p[0] + dx, p[1] + dy, p[2] + dz]) else { continue };
                        if self.acc[o] != 0 {
                            sv += self.values[o].to_f64();
                            known += 1;
                        }
                    }
                }
            }
            if known > 0 {
                let ok = (known as f64 / (size * size * size) as f64) > min_ratio;
                return ok.then(|| T::from_f64_trunc(sv / known as f64));
            }
        }
        None
    }

    fn fill_one(&self, p: [i64; 3], elements: &[HoleFill]) -> T {
        for e in elements {
            let r = match *e {
                HoleFill::Stick { length_limit, sticks_to_use } => self.stick(p, length_limit, sticks_to_use),
                HoleFill::Gaussian { size, stdev, min_known_ratio, by_accumulation } => {
                    let s2 = (2.0 * stdev * stdev) as f32;
                    let norm = ((2.0 * std::f64::consts::PI).powf(1.5) * stdev.powi(3)) as f32;
                    self.kernel(p, size, min_known_ratio, |d, acc| {
                        let r2 = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f32;
                        let g = ((-r2 / s2).exp() / norm) as f64;
                        if by_accumulation {
                            g * acc as f64
                        } else {
                            g
                        }
                    })
                }
                HoleFill::DistanceWeightInverse { size, min_known_ratio } => {
                    self.kernel(p, size, min_known_ratio, |d, _| {
                        let r = ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f32).sqrt();
                        if r == 0.0 {
                            0.0
                        } else {
                            (1.0 / r) as f64
                        }
                    })
                }
                HoleFill::NearestNeighbor { size, min_known_ratio } => self.nearest(p, size, min_known_ratio),
            };
            if let Some(v) = r {
                return v;
            }
        }
        T::default()
    }
}

/// Fills the holes (accumulator 0) of `values`, reading only the unfilled volume; returns
/// the filled copy and how many holes got a non-default value. With `progress`, reports
/// stage "filling holes" a z-plane a unit, and stops with [`ReconError::Cancelled`] within
/// a row of voxels once it is cancelled.
pub fn fill_holes<T: Sample>(
    grid: &Grid,
    values: &[T],
    acc: &[u16],
    elements: &[HoleFill],
    progress: Option<&Progress>,
) -> Result<(Vec<T>, u64), ReconError> {
    let view = View { dims: grid.dims.map(|d| d as i64), values, acc };
    let (row, plane) = (grid.dims[0], grid.dims[0] * grid.dims[1]);
    let mut out = Vec::new();
    out.try_reserve_exact(values.len()).map_err(|_| {
        ReconError::BadGrid(format!(
            "hole filling needs a copy of the volume: {} bytes could not be reserved",
            std::mem::size_of_val(values)
        ))
    })?;
    out.extend_from_slice(values);
    let cancelled = || progress.is_some_and(|p| p.is_cancelled());
    if let Some(p) = progress {
        p.begin("filling holes", grid.dims[2]);
    }
    let filled: u64 = out
        .par_chunks_mut(plane)
        .enumerate()
        .map(|(k, slice)| {
            let mut n = 0u64;
            for (y, voxels) in slice.chunks_mut(row).enumerate() {
                if cancelled() {
                    return n;
                }
                for (x, v) in voxels.iter_mut().enumerate() {
                    if acc[k * plane + y * row + x] != 0 {
                        continue;
                    }
                    *v = view.fill_one([x as i64, y as i64, k as i64], elements);
                    n += (*v != T::default()) as u64;
                }
            }
            if let Some(p) = progress {
                p.advance(1);
            }
            n
        })
        .sum();
    if cancelled() {
        return Err(ReconError::Cancelled("hole filling"));
    }
    Ok((out, filled))
}

#[cfg(test)]
mod tests {
    use super::*;
    use geom::Vec3;
    use std::sync::atomic::Ordering;

    fn grid(d: [usize; 3]) -> Grid {
        Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), d).expect("grid")
    }

    #[test]
    fn stick_interpolates_between_known_ends() {
        // A 1-D gap of three voxels between 10 and 50 along x.
        let g = grid([5, 1, 1]);
        let values = vec![10u8, 0, 0, 0, 50];
        let acc = vec![256u16, 0, 0, 0, 256];
        let (out, n) =
            fill_holes(&g, &values, &acc, &[HoleFill::Stick { length_limit: 9, sticks_to_use: 1 }], None).unwrap();
        // Voxel 1: fwd = 3 (to 50), rvs = 1 (to 10): total 5, weight_fwd = 2/5.
        // value = 3/5 * 10 + 2/5 * 50 = 26.
        assert_eq!(out, vec![10, 26, 34, 42, 50]);
        assert_eq!(n, 3);
        // Too short a stick finds nothing: the holes stay 0.
        let (out, _) =
            fill_holes(&g, &values, &acc, &[HoleFill::Stick { length_limit: 3, sticks_to_use: 1 }], None).unwrap();
        assert_eq!(out, vec![10, 0, 0, 0, 50]);
    }

    #[test]
    fn kernels_need_enough_known_voxels() {
        let g = grid([3, 3, 3]);
        let mut values = vec![0u8; 27];
        let mut acc = vec![0u16; 27];
        for o in [0usize, 1, 2, 3] {
            values[o] = 100;
            acc[o] = 256;
        }
        let nn = [HoleFill::NearestNeighbor { size: 3, min_known_ratio: 0.1 }];
        let (out, _) = fill_holes(&g, &values, &acc, &nn, None).unwrap();
        assert_eq!(out[13], 100, "centre sees 4/27 > 0.1");
        let strict = [HoleFill::NearestNeighbor { size: 3, min_known_ratio: 0.5 }];
        assert_eq!(fill_holes(&g, &values, &acc, &strict, None).unwrap().0[13], 0);
        let gauss = [HoleFill::Gaussian { size: 3, stdev: 1.0, min_known_ratio: 0.1, by_accumulation: true }];
        assert_eq!(fill_holes(&g, &values, &acc, &gauss, None).unwrap().0[13], 100);
        let inv = [HoleFill::DistanceWeightInverse { size: 3, min_known_ratio: 0.1 }];
        assert_eq!(fill_holes(&g, &values, &acc, &inv, None).unwrap().0[13], 100);
    }

    #[test]
    fn filling_reports_its_planes_and_stops_when_cancelled() {
        let g = grid([4, 3, 5]);
        let mut values = vec![0u8; g.voxel_count()];
        let mut acc = vec![0u16; g.voxel_count()];
        (values[0], acc[0]) = (80, 1);
        let nn = [HoleFill::NearestNeighbor { size: 3, min_known_ratio: 0.01 }];
        let progress = Progress::default();
        let (_, filled) = fill_holes(&g, &values, &acc, &nn, Some(&progress)).unwrap();
        assert!(filled > 0);
        assert_eq!(progress.stage(), "filling holes");
        assert_eq!((progress.done.load(Ordering::Relaxed), progress.total.load(Ordering::Relaxed)), (5, 5));
        progress.cancel();
        let e = fill_holes(&g, &values, &acc, &nn, Some(&progress)).unwrap_err();
        assert!(matches!(e, ReconError::Cancelled("hole filling")), "{e}");
    }

    /// Cancelled part way (once its first z-plane is done, from another thread), a long
    /// hole filling stops with the cancelled error instead of running to its end.
    #[test]
    fn filling_stops_part_way_when_cancelled() {
        let g = grid([64, 64, 64]);
        let mut values = vec![0u8; g.voxel_count()];
        let mut acc = vec![0u16; g.voxel_count()];
        (values[0], acc[0]) = (80, 1);
        // About 1e9 voxel visits: seconds, where the cancel comes after one plane of 64.
        let gauss = [HoleFill::Gaussian { size: 15, stdev: 3.0, min_known_ratio: 0.5, by_accumulation: false }];
        let progress = Progress::default();
        let result = std::thread::scope(|s| {
            s.spawn(|| {
                while progress.done.load(Ordering::Relaxed) == 0 {
                    std::thread::yield_now();
                }
                progress.cancel();
            });
            fill_holes(&g, &values, &acc, &gauss, Some(&progress))
        });
        assert!(matches!(result, Err(ReconError::Cancelled("hole filling"))), "{:?}", result.map(|r| r.1));
        assert!(progress.done.load(Ordering::Relaxed) < 64, "stopped before the last plane");
    }
}
