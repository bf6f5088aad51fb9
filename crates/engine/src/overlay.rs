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

/// Edge of a histogram brick, voxels (a brick's counts fit in `u16`: 16^3 = 4096).
const BRICK: usize = 16;

/// The histogram of reached voxels kept per 16^3-voxel brick, so that a refresh reads
/// only the bricks some update changed (a full pass over a 25 M-voxel grid takes ~15 ms;
/// a live update changes a thin slab of it). The total is exactly [`histogram`]'s as
/// long as every changed voxel lies in a box passed to [`mark`](Self::mark).
pub struct BrickHistogram {
    dims: [usize; 3],
    bricks: [usize; 3],
    /// Per brick, 256 bins.
    counts: Vec<[u16; 256]>,
    dirty: Vec<bool>,
    any_dirty: bool,
    total: Vec<u64>,
}

impl BrickHistogram {
    /// An empty histogram for a grid of `dims` voxels, every brick to be read.
    pub fn new(dims: [usize; 3]) -> Self {
        let bricks = dims.map(|d| d.div_ceil(BRICK));
        let n = bricks.iter().product();
        BrickHistogram {
            dims,
            bricks,
            counts: vec![[0; 256]; n],
            dirty: vec![true; n],
            any_dirty: true,
            total: vec![0; 256],
        }
    }

    /// Every brick is read again at the next refresh (the volume changed wholesale).
    pub fn mark_all(&mut self) {
        self.dirty.fill(true);
        self.any_dirty = true;
    }

    /// The bricks overlapping `voxels` are read again at the next refresh.
    pub fn mark(&mut self, voxels: &geom::VoxelBox) {
        let b = voxels.intersect(&geom::VoxelBox::whole(self.dims));
        if b.is_empty() {
            return;
        }
        let lo = b.lo.map(|v| v as usize / BRICK);
        let hi = b.hi.map(|v| v as usize / BRICK);
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                let row = (k * self.bricks[1] + j) * self.bricks[0];
                self.dirty[row + lo[0]..=row + hi[0]].fill(true);
            }
        }
        self.any_dirty = true;
    }

    /// Reads the marked bricks of `buffer` (in parallel) and returns the histogram of the
    /// whole grid.
    pub fn refresh(&mut self, buffer: &ReconBuffer<u8>) -> &[u64] {
        if buffer.grid.dims != self.dims {
            *self = BrickHistogram::new(buffer.grid.dims);
        }
        if !std::mem::replace(&mut self.any_dirty, false) {
            return &self.total;
        }
        let marked: Vec<usize> = (0..self.dirty.len()).filter(|&b| self.dirty[b]).collect();
        let (dims, bricks) = (self.dims, self.bricks);
        let fresh: Vec<[u16; 256]> = marked
            .par_iter()
            .map(|&b| {
                let (bx, by, bz) = (b % bricks[0], (b / bricks[0]) % bricks[1], b / (bricks[0] * bricks[1]));
                let x0 = bx * BRICK;
                let x1 = (x0 + BRICK).min(dims[0]);
                let mut h = [0u16; 256];
                for z in bz * BRICK..((bz + 1) * BRICK).min(dims[2]) {
                    for y in by * BRICK..((by + 1) * BRICK).min(dims[1]) {
                        let row = (z * dims[1] + y) * dims[0];
                        for (v, a) in buffer.values[row + x0..row + x1].iter().zip(&buffer.acc[row + x0..row + x1]) {
                            h[*v as usize] += u16::from(*a != 0);
                        }
                    }
                }
                h
            })
            .collect();
        for (&b, new) in marked.iter().zip(&fresh) {
            for ((t, old), new) in self.total.iter_mut().zip(&self.counts[b]).zip(new) {
                *t = *t - u64::from(*old) + u64::from(*new);
            }
            self.counts[b] = *new;
            self.dirty[b] = false;
        }
        &self.total
    }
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
