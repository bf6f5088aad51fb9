//! The screen footprint of an update's visible blocks: the pixels whose rays can meet, inside
//! the resample region, a min/max block that the transfer function shows before or after
//! the update. A ray outside it crosses the region only through blocks hidden both times:
//! resampling it would write skipped leaves over leaves that classify as transparent, so it
//! keeps its leaves, tree and pixel unsampled (see `renderer::resample`).
//!
//! Conservative by construction: each run of visible blocks along x that may meet a region
//! piece (no piece plane has the whole run outside it) is grown by a hundredth of a voxel,
//! projected corner by corner, and its bounding rectangle of pixel centres (grown by a
//! hundredth of a pixel) is marked. A corner behind the eye marks every pixel.

use geom::{Aabb, Grid, Vec3};

use crate::camera::Camera;
use crate::clip::ResampleRegion;
use crate::scalar::{BlockRanges, Visibility, BLOCK};

/// How far (voxels) a block's box is grown: covers the fixed-point sample positions and
/// the clamping of positions on the volume's faces.
const GROW_VOXELS: f64 = 0.01;
/// How far (pixels) a projected rectangle is grown.
const GROW_PIXELS: f64 = 0.01;

/// Pixels marked with the current generation (no clearing between updates).
#[derive(Debug, Default)]
pub(crate) struct Footprint {
    stamp: Vec<u32>,
    /// Per row the marked pixels' span `[lo, hi)` (empty: `lo >= hi`).
    rows: Vec<(u32, u32)>,
    generation: u32,
    width: usize,
    height: usize,
    /// Every pixel is covered (a box reached behind the eye).
    all: bool,
}

impl Footprint {
    /// Starts an empty footprint for a `width` x `height` image.
    pub(crate) fn begin(&mut self, width: usize, height: usize) {
        if self.stamp.len() != width * height || self.generation == u32::MAX {
            self.stamp.clear();
            self.stamp.resize(width * height, 0);
            self.generation = 0;
        }
        self.generation += 1;
        (self.width, self.height, self.all) = (width, height, false);
        self.rows.clear();
        self.rows.resize(height, (u32::MAX, 0));
    }

    /// Per image row the span of pixels `[lo, hi)` holding every covered one, `None` when
    /// every pixel is covered.
    pub(crate) fn rows(&self) -> Option<&[(u32, u32)]> {
        (!self.all).then_some(&self.rows[..])
    }

    /// Whether pixel `p`'s ray may meet a marked block.
    #[inline(always)]
    pub(crate) fn covers(&self, p: usize) -> bool {
        self.all || self.stamp[p] == self.generation
    }

    /// Marks the footprint of the blocks visible under `visible` among the blocks
    /// `[lo, hi]` (inclusive, per axis) that may meet a piece of `region`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn add_visible(
        &mut self,
        visible: &Visibility,
        ranges: &BlockRanges,
        grid: &Grid,
        (lo, hi): ([usize; 3], [usize; 3]),
        region: &ResampleRegion,
        camera: &Camera,
    ) {
        if self.all {
            return;
        }
        let bd = ranges.block_dims;
        let last = ranges.dims.map(|d| d.max(2) - 1);
        let proj = camera.rays();
        let (o, s) = (grid.origin_mm, grid.spacing_mm);
        // Block b spans voxels [4b, 4b + 4] per axis (the last block to the last voxel).
        let span = |a: usize, b0: usize, b1: usize| {
            let v0 = (b0 * BLOCK) as f64 - GROW_VOXELS;
            let v1 = ((b1 * BLOCK + BLOCK).min(last[a])) as f64 + GROW_VOXELS;
            (o.get(a) + v0 * s.get(a), o.get(a) + v1 * s.get(a))
        };
        let meets = |b: &Aabb| region.pieces.iter().any(|piece| piece.planes.iter().all(|pl| box_min(b, pl.n) <= pl.d));
        for bz in lo[2]..=hi[2] {
            let z = span(2, bz, bz);
            for by in lo[1]..=hi[1] {
                let y = span(1, by, by);
                let row = (bz * bd[1] + by) * bd[0];
                let mut bx = lo[0];
                while bx <= hi[0] {
                    let in_run = |bx: usize| {
                        visible.block[row + bx] != 0 && {
                            let x = span(0, bx, bx);
                            meets(&Aabb { min: Vec3::new(x.0, y.0, z.0), max: Vec3::new(x.1, y.1, z.1) })
                        }
                    };
                    if !in_run(bx) {
                        bx += 1;
                        continue;
                    }
                    let b0 = bx;
                    while bx < hi[0] && in_run(bx + 1) {
                        bx += 1;
                    }
                    let x = span(0, b0, bx);
                    self.mark_box(&proj, [x, y, z]);
                    if self.all {
                        return;
                    }
                    bx += 1;
                }
            }
        }
    }

    /// Marks the bounding rectangle of the projected corners of the box `[lo, hi]` per axis.
    fn mark_box(&mut self, proj: &crate::camera::RayMaker, axes: [(f64, f64); 3]) {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..8 {
            let pick = |a: usize| if i >> a & 1 == 0 { axes[a].0 } else { axes[a].1 };
            let Some((x, y)) = proj.project(Vec3::new(pick(0), pick(1), pick(2))) else {
                self.all = true;
                return;
            };
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        if ![x0, x1, y0, y1].iter().all(|v| v.is_finite()) {
            self.all = true;
            return;
        }
        // Pixel c's centre is c + 0.5: the pixels whose centres lie in [x0, x1].
        let first = |v: f64, n: usize| (v - GROW_PIXELS - 0.5).ceil().clamp(0.0, n as f64) as usize;
        let past = |v: f64, n: usize| ((v + GROW_PIXELS - 0.5).floor() + 1.0).clamp(0.0, n as f64) as usize;
        let (cx0, cx1) = (first(x0, self.width), past(x1, self.width));
        let (cy0, cy1) = (first(y0, self.height), past(y1, self.height));
        if cx0 >= cx1 {
            return;
        }
        let g = self.generation;
        for y in cy0..cy1 {
            self.stamp[y * self.width + cx0..y * self.width + cx1].fill(g);
            let r = &mut self.rows[y];
            *r = (r.0.min(cx0 as u32), r.1.max(cx1 as u32));
        }
    }
}

/// The smallest `n . x` over the box `b`.
#[inline]
fn box_min(b: &Aabb, n: Vec3) -> f64 {
    let pick = |n: f64, lo: f64, hi: f64| if n >= 0.0 { n * lo } else { n * hi };
    pick(n.x, b.min.x, b.max.x) + pick(n.y, b.min.y, b.max.y) + pick(n.z, b.min.z, b.max.z)
}

/// The blocks (inclusive, per axis) whose samples can lie in `bounds` (mm).
pub(crate) fn blocks_in(bounds: &Aabb, grid: &Grid, ranges: &BlockRanges) -> ([usize; 3], [usize; 3]) {
    let bd = ranges.block_dims;
    let to_block = |a: usize, mm: f64, grow: f64| {
        let v = (mm - grid.origin_mm.get(a)) / grid.spacing_mm.get(a) + grow;
        ((v / BLOCK as f64).floor().max(0.0) as usize).min(bd[a] - 1)
    };
    let lo = [0, 1, 2].map(|a| to_block(a, bounds.min.get(a), -GROW_VOXELS));
    let hi = [0, 1, 2].map(|a| to_block(a, bounds.max.get(a), GROW_VOXELS));
    (lo, hi)
}
