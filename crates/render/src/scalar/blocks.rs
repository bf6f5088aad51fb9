//! Min/max blocks of a u8 volume (4^3 cells, with coarse maxima per 16^3 and 64^3 cells)
//! and which of them a classification table shows: what the scalar path's rays skip and
//! leap over.

use geom::VoxelBox;
use rayon::prelude::*;

use super::{ScalarTable, BLOCK, COARSE};

/// Per block of 4^3 cells (voxels `[4b, 4b + 4]` per axis, clipped) the smallest and the
/// largest voxel value: every trilinear sample in the block lies in that range.
#[derive(Clone, Debug)]
pub struct BlockRanges {
    /// Voxels per axis.
    pub dims: [usize; 3],
    /// Blocks per axis.
    pub block_dims: [usize; 3],
    /// `[min, max]` per block, x fastest.
    pub range: Vec<[u8; 2]>,
    /// Coarse blocks per axis.
    pub coarse_dims: [usize; 3],
    /// Largest value per coarse block.
    pub coarse_max: Vec<u8>,
    /// Top blocks (4^3 coarse blocks) per axis.
    pub top_dims: [usize; 3],
    /// Largest value per top block.
    pub top_max: Vec<u8>,
}

impl BlockRanges {
    /// The ranges of a whole volume (`data` of `dims` voxels, each at least 2).
    pub fn new(data: &[u8], dims: [usize; 3]) -> Self {
        let block_dims = dims.map(|d| (d.max(2) - 1).div_ceil(BLOCK));
        let coarse_dims = block_dims.map(|b| b.div_ceil(COARSE));
        let top_dims = coarse_dims.map(|b| b.div_ceil(COARSE));
        let mut r = BlockRanges {
            dims,
            block_dims,
            range: vec![[0, 0]; block_dims.iter().product()],
            coarse_dims,
            coarse_max: vec![0; coarse_dims.iter().product()],
            top_dims,
            top_max: vec![0; top_dims.iter().product()],
        };
        r.update(data, &VoxelBox::whole(dims));
        r
    }

    /// The blocks (inclusive, per axis) that hold a voxel of `v` (not empty, in the grid).
    pub(crate) fn blocks_of(&self, v: &VoxelBox) -> ([usize; 3], [usize; 3]) {
        let bd = self.block_dims;
        // Voxel i lies in blocks (i - 1) / 4 ..= i / 4.
        let lo = [0, 1, 2].map(|a| ((v.lo[a] as usize).saturating_sub(1) / BLOCK).min(bd[a] - 1));
        let hi = [0, 1, 2].map(|a| (v.hi[a] as usize / BLOCK).min(bd[a] - 1));
        (lo, hi)
    }

    /// Calls `f(coarse index, its fine block indices)` for each coarse block over the
    /// blocks `[lo, hi]`.
    fn each_coarse(&self, lo: [usize; 3], hi: [usize; 3], f: impl FnMut(usize, &[usize])) {
        groups(lo, hi, self.block_dims, self.coarse_dims, f);
    }

    /// Calls `f(top index, its coarse block indices)` for each top block over the
    /// blocks `[lo, hi]`.
    fn each_top(&self, lo: [usize; 3], hi: [usize; 3], f: impl FnMut(usize, &[usize])) {
        let c = |b: [usize; 3]| b.map(|v| v / COARSE);
        groups(c(lo), c(hi), self.coarse_dims, self.top_dims, f);
    }

    /// Recomputes the blocks that hold a voxel of `voxels`.
    pub fn update(&mut self, data: &[u8], voxels: &VoxelBox) {
        let v = voxels.intersect(&VoxelBox::whole(self.dims));
        if v.is_empty() {
            return;
        }
        let bd = self.block_dims;
        let (lo, hi) = self.blocks_of(&v);
        let (d, plane) = (self.dims, bd[0] * bd[1]);
        // Per row of blocks: the elementwise range of its 5 x 5 voxel rows (loops the
        // compiler vectorises), then each block's 5 columns of that.
        let last = |b: usize, a: usize| (b * BLOCK + BLOCK).min(d[a] - 1);
        let (x0, x1) = (lo[0] * BLOCK, last(hi[0], 0));
        self.range[lo[2] * plane..(hi[2] + 1) * plane].par_chunks_mut(plane).enumerate().for_each(|(dz, blocks)| {
            let bz = lo[2] + dz;
            let (mut mn, mut mx) = (vec![0u8; x1 - x0 + 1], vec![0u8; x1 - x0 + 1]);
            for by in lo[1]..=hi[1] {
                mn.fill(u8::MAX);
                mx.fill(u8::MIN);
                for k in bz * BLOCK..=last(bz, 2) {
                    for j in by * BLOCK..=last(by, 1) {
                        let row = (k * d[1] + j) * d[0];
                        for ((a, b), &v) in mn.iter_mut().zip(mx.iter_mut()).zip(&data[row + x0..=row + x1]) {
                            *a = (*a).min(v);
                            *b = (*b).max(v);
                        }
                    }
                }
                for bx in lo[0]..=hi[0] {
                    let (c0, c1) = (bx * BLOCK - x0, last(bx, 0) - x0);
                    let lo_v = mn[c0..=c1].iter().copied().fold(u8::MAX, u8::min);
                    let hi_v = mx[c0..=c1].iter().copied().fold(u8::MIN, u8::max);
                    blocks[by * bd[0] + bx] = [lo_v, hi_v];
                }
            }
        });
        let mut coarse = std::mem::take(&mut self.coarse_max);
        self.each_coarse(lo, hi, |c, blocks| coarse[c] = blocks.iter().map(|&b| self.range[b][1]).max().unwrap_or(0));
        let mut top = std::mem::take(&mut self.top_max);
        self.each_top(lo, hi, |t, cs| top[t] = cs.iter().map(|&c| coarse[c]).max().unwrap_or(0));
        (self.coarse_max, self.top_max) = (coarse, top);
    }
}

/// Calls `f(parent index, its child indices)` for each parent (4^3 children) over the
/// children `[lo, hi]` of a grid of `child_dims` grouped into `parent_dims`.
fn groups(
    lo: [usize; 3],
    hi: [usize; 3],
    child_dims: [usize; 3],
    parent_dims: [usize; 3],
    mut f: impl FnMut(usize, &[usize]),
) {
    let (bd, cd) = (child_dims, parent_dims);
    let mut children = [0usize; COARSE * COARSE * COARSE];
    for cz in lo[2] / COARSE..=hi[2] / COARSE {
        for cy in lo[1] / COARSE..=hi[1] / COARSE {
            for cx in lo[0] / COARSE..=hi[0] / COARSE {
                let span = |ci: usize, a: usize| ci * COARSE..((ci + 1) * COARSE).min(bd[a]);
                let mut n = 0;
                for bz in span(cz, 2) {
                    for by in span(cy, 1) {
                        for bx in span(cx, 0) {
                            children[n] = (bz * bd[1] + by) * bd[0] + bx;
                            n += 1;
                        }
                    }
                }
                f((cz * cd[1] + cy) * cd[0] + cx, &children[..n]);
            }
        }
    }
}

/// Which blocks can hold a sample of non-zero opacity under a table: per fine block
/// and per coarse block (1 = visible).
#[derive(Clone, Debug)]
pub struct Visibility {
    /// Per fine block.
    pub block: Vec<u8>,
    /// Per coarse block: 1 when one of its fine blocks is visible.
    pub coarse: Vec<u8>,
    /// Per top block: 1 when one of its coarse blocks is visible.
    pub top: Vec<u8>,
}

/// The visibility of every block of `ranges` under `table`.
pub fn visibility(ranges: &BlockRanges, table: &ScalarTable) -> Visibility {
    let block: Vec<u8> = ranges.range.par_iter().map(|r| u8::from(table.any_visible(r[0], r[1]))).collect();
    let mut v = Visibility { block, coarse: vec![0; ranges.coarse_max.len()], top: vec![0; ranges.top_max.len()] };
    let last = ranges.block_dims.map(|b| b - 1);
    coarsen(&mut v, ranges, [0; 3], last);
    v
}

fn coarsen(v: &mut Visibility, ranges: &BlockRanges, lo: [usize; 3], hi: [usize; 3]) {
    let (block, coarse, top) = (&v.block, &mut v.coarse, &mut v.top);
    ranges.each_coarse(lo, hi, |c, blocks| coarse[c] = u8::from(blocks.iter().any(|&b| block[b] != 0)));
    ranges.each_top(lo, hi, |t, cs| top[t] = u8::from(cs.iter().any(|&c| coarse[c] != 0)));
}

/// Recomputes `visible` for the blocks of `ranges` that hold a voxel of `voxels`.
pub fn update_visibility(visible: &mut Visibility, ranges: &BlockRanges, table: &ScalarTable, voxels: &VoxelBox) {
    let v = voxels.intersect(&VoxelBox::whole(ranges.dims));
    if v.is_empty() {
        return;
    }
    let bd = ranges.block_dims;
    let (lo, hi) = ranges.blocks_of(&v);
    for bz in lo[2]..=hi[2] {
        for by in lo[1]..=hi[1] {
            for bx in lo[0]..=hi[0] {
                let b = (bz * bd[1] + by) * bd[0] + bx;
                let r = ranges.range[b];
                visible.block[b] = u8::from(table.any_visible(r[0], r[1]));
            }
        }
    }
    coarsen(visible, ranges, lo, hi);
}
