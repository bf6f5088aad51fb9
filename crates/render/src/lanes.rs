//! Eight samples of a ray at once: the scalar path's direct cast of value-shaded over /
//! additive rays and of MIP rays, on runs of samples that need no clamping. Positions,
//! cells, weights, voxel and block indices and the trilinear blend are computed in eight
//! i32 lanes ([`crate::simd::Lanes`]: one AVX2 register inside the AVX2 dispatch,
//! `wide::i32x8` elsewhere); the eight corner pairs of each lane are read as `u16` pairs (one
//! load per two voxels of a row, blended in x by one multiply-add of their bytes,
//! `Lanes::madd16`: the same integers) and the table lookup and compositing stay in order,
//! sample by sample, so every sample's value and classification, and the pixel, are
//! those of the one-sample loops ([`crate::scalar::march_visible`] with the same
//! compositing) bit for bit.
//!
//! Over / additive visit every sample of a run whose first sample lies in a visible
//! coarse block (a sample in a hidden fine block classifies as transparent, so computing
//! it changes nothing) but for runs inside one hidden fine block, and leap over hidden
//! coarse and top blocks as the one-sample loop does. MIP first takes a lower bound of the ray's maximum, the largest block minimum at
//! every eighth sample (every sample of a block is at least its minimum), so that the
//! blocks in front of the brightest one are stepped over as soon as the ray starts;
//! a run of eight is interpolated only when one of its samples' blocks can raise the
//! maximum, coarse and top blocks that cannot are leapt over, and the ray stops at full
//! scale.
//!
//! [`indices_at`] is the same sampling at eight absolute positions: the packets of
//! `cast::packet`, one sample of eight rays a step.

pub(crate) use crate::simd::{with_lanes, Lanes, LanesFn, Wide, LANES};

use crate::scalar::{BlockRanges, FixedRay, Sampler, Visibility, POS_FRAC, TABLE_LEN, VALUE_ONE, WEIGHT_BITS};

/// The shift from a position's fraction to a weight, as the lanes' shift count.
const TO_WEIGHT: i32 = (POS_FRAC - WEIGHT_BITS) as i32;
const FRAC_MASK: i64 = (1 << POS_FRAC) - 1;

/// Lane offsets.
const STEPS: [i32; LANES] = [0, 1, 2, 3, 4, 5, 6, 7];

/// Runs `op` compiled for the best instruction set this CPU has (AVX-512, AVX2 or the
/// x86-64 baseline; [`geom::simd::arch`], which `ECHO3D_SIMD=baseline` keeps at the
/// baseline): everything `op` inlines is compiled for it.
#[inline(always)]
pub(crate) fn dispatch<Op: pulp::WithSimd>(op: Op) -> Op::Output {
    geom::simd::arch().dispatch(op)
}

/// The instruction set the sampling loops run on here: "avx512" (x86-64-v4), "avx2"
/// (x86-64-v3) or "baseline".
pub fn simd_level() -> &'static str {
    geom::simd::level()
}

/// What the lanes of one ray share: its step per lane, in i32.
#[derive(Clone, Copy)]
pub(crate) struct LaneRay<O: Lanes = Wide> {
    ray: FixedRay,
    /// `j * dp` per axis for lanes j = 0..7.
    offsets: [O::V; 3],
    ops: O,
}

/// One run's lanes: each lane's cell (linear index of its lowest corner), block (linear
/// index) and weights.
struct Run<V> {
    voxel: [i32; LANES],
    w: [V; 3],
    block: [i32; LANES],
}

impl<O: Lanes> LaneRay<O> {
    /// The lanes of `ray` for sampler `s`, in `ops`; `None` when a position offset or a
    /// voxel index could leave i32 (steps of 2^27 / 2^20 = 128 voxels or more, grids of
    /// 2^31 voxels or more), where the one-sample loops run instead.
    #[inline(always)]
    pub(crate) fn new(ops: O, s: &Sampler<'_>, ray: &FixedRay) -> Option<Self> {
        let limit = 1i64 << 27;
        if ray.dp.iter().any(|d| d.abs() >= limit) || s.data().len() >= 1 << 31 {
            return None;
        }
        let off = |a: usize| ops.mul(ops.load(STEPS), ops.splat(ray.dp[a] as i32));
        Some(LaneRay { ray: *ray, offsets: [off(0), off(1), off(2)], ops })
    }

    /// The lanes of the run from sample `k` (its first `n` lanes are samples k.., the
    /// others repeat the last one).
    #[inline(always)]
    fn run(&self, s: &Sampler<'_>, k: u32, n: usize) -> Run<O::V> {
        let o = self.ops;
        let p = self.ray.at(k);
        let mut cell0 = [0usize; 3];
        let mut d = [o.splat(0); 3];
        let mut w = [o.splat(0); 3];
        for a in 0..3 {
            // p = cell << FRAC + frac; lane j at cell + ((frac + j dp) >> FRAC).
            cell0[a] = (p[a] >> POS_FRAC) as usize;
            let frac = (p[a] & FRAC_MASK) as i32;
            let off = if n == LANES {
                self.offsets[a]
            } else {
                o.mul(o.min(o.load(STEPS), o.splat(n as i32 - 1)), o.splat(self.ray.dp[a] as i32))
            };
            let q = o.add(o.splat(frac), off);
            d[a] = o.shr::<{ POS_FRAC as i32 }>(q);
            w[a] = o.and(o.shr::<TO_WEIGHT>(q), o.splat(VALUE_ONE as i32 - 1));
        }
        let (nx, nxy) = (s.row_len() as i32, s.slice_len() as i32);
        let base = cell0[0] + cell0[1] * s.row_len() + cell0[2] * s.slice_len();
        // Absolute indices: the volume has fewer than 2^31 voxels.
        let rel = o.add(o.add(d[0], o.mul(d[1], o.splat(nx))), o.mul(d[2], o.splat(nxy)));
        let voxel = o.store(o.add(o.splat(base as i32), rel));
        // Blocks of the lanes' absolute cells.
        const SHIFT: i32 = crate::scalar::BLOCK.trailing_zeros() as i32;
        let [bx, bxy] = s.block_strides().map(|v| v as i32);
        let cell = |a: usize| o.shr::<SHIFT>(o.add(o.splat(cell0[a] as i32), d[a]));
        let block = o.store(o.add(o.add(cell(0), o.mul(cell(1), o.splat(bx))), o.mul(cell(2), o.splat(bxy))));
        Run { voxel, w, block }
    }
}

/// The volume as four views of equal length, offset by the four rows of a cell's corners
/// (`0`, `nx`, `nxy`, `nxy + nx`): a cell's corner pairs are the same two bytes of each,
/// so one index, clamped once to their last pair, reads all four unchecked.
#[derive(Clone, Copy)]
pub(crate) struct CellRows<'a> {
    rows: [&'a [u8]; 4],
}

impl<'a> CellRows<'a> {
    /// The views of `s`'s volume.
    #[inline(always)]
    pub(crate) fn new(s: &Sampler<'a>) -> Self {
        let (data, nx, nxy) = (s.data(), s.row_len(), s.slice_len());
        // Every axis has two voxels at least: the last view ends at the volume's end.
        let len = data.len() - (nxy + nx);
        // All four of one length (the same value), so the compiler merges their checks.
        let view = |off: usize| &data[off..][..len];
        CellRows { rows: [view(0), view(nx), view(nxy), view(nxy + nx)] }
    }

    /// The corner pairs (low byte the lower x) of the cell at voxel `i`, per row.
    #[inline(always)]
    fn pairs(&self, i: usize) -> [i32; 4] {
        let [r0, r1, r2, r3] = self.rows;
        // The views hold two voxels at least (every axis has two); an index past their
        // end (none, for a run inside the volume) is clamped, so no access is checked.
        let Some(last) = r0.len().checked_sub(2) else { return [0; 4] };
        let i = i.min(last);
        // One 16-bit load (two byte loads let the vectoriser build the row from bytes).
        let pair = |r: &[u8]| i32::from(r[i..].first_chunk::<2>().map_or(0, |b| u16::from_le_bytes(*b)));
        [pair(r0), pair(r1), pair(r2), pair(r3)]
    }
}

/// The interpolated values (8.10 fixed) of lanes whose cells start at `voxel` with
/// weights `w`: the arithmetic of [`Sampler::value`] lane by lane.
#[inline(always)]
fn values<O: Lanes>(o: O, rows: &CellRows<'_>, voxel: &[i32; LANES], w: [O::V; 3]) -> O::V {
    // Each row's pairs stored lane by lane, then loaded as one vector. A lane's index as
    // u32 (zero-extended, not sign-extended; a negative one, of a lane not used, is past
    // the end and clamped).
    let mut pairs = [[0i32; LANES]; 4];
    for j in 0..LANES {
        let p = rows.pairs(voxel[j] as u32 as usize);
        for row in 0..4 {
            pairs[row][j] = p[row];
        }
    }
    let [wx, wy, wz] = w;
    const W: i32 = WEIGHT_BITS as i32;
    // `(a << W) + (c - a) wx` of a row's pair (a, c) is `a (ONE - wx) + c wx`: one
    // multiply-add of the pair's bytes as i16 halves with the weights (ONE - wx, wx)
    // (the pair's bytes spread to the halves; every product and sum fits).
    let weights = o.or(o.sub(o.splat(VALUE_ONE as i32), wx), o.shl::<16>(wx));
    let x = |row: usize| o.madd16(o.spread_bytes(o.load(pairs[row])), weights);
    let lerp = |a: O::V, c: O::V, t: O::V| o.add(a, o.shr::<W>(o.mul(o.sub(c, a), t)));
    let y0 = lerp(x(0), x(1), wy);
    let y1 = lerp(x(2), x(3), wy);
    lerp(y0, y1, wz)
}

/// The table indices ([`crate::scalar::table_index`], at most the table's last) of the
/// values [`values`] interpolates.
#[inline(always)]
fn index_lanes<O: Lanes>(o: O, rows: &CellRows<'_>, voxel: &[i32; LANES], w: [O::V; 3]) -> O::V {
    let half = 1 << (WEIGHT_BITS - 5);
    let last = TABLE_LEN as i32 - 1;
    let v = o.add(values(o, rows, voxel, w), o.splat(half));
    o.min(o.shr::<{ WEIGHT_BITS as i32 - 4 }>(v), o.splat(last))
}

/// The table indices of samples at the absolute fixed-point positions `p` (voxels <<
/// [`POS_FRAC`], each lane's inside the volume where it is used; the others read a
/// clamped cell) of a volume of rows of `nx` and slices of `nxy` voxels: the indices a
/// run's lanes or the one-sample loops give at those positions.
#[inline(always)]
pub(crate) fn indices_at<O: Lanes>(o: O, rows: &CellRows<'_>, nx: O::V, nxy: O::V, p: [O::V; 3]) -> O::V {
    let (voxel, w) = cells_at(o, nx, nxy, p);
    index_lanes(o, rows, &voxel, w)
}

/// The interpolated values (8.10 fixed) at the positions `p`, as [`indices_at`] reads
/// them: the values a run's lanes or the one-sample loops give at those positions.
#[inline(always)]
pub(crate) fn values_at<O: Lanes>(o: O, rows: &CellRows<'_>, nx: O::V, nxy: O::V, p: [O::V; 3]) -> O::V {
    let (voxel, w) = cells_at(o, nx, nxy, p);
    values(o, rows, &voxel, w)
}

/// The cells (linear index of the lowest corner) and weights of the positions `p`.
#[inline(always)]
fn cells_at<O: Lanes>(o: O, nx: O::V, nxy: O::V, p: [O::V; 3]) -> ([i32; LANES], [O::V; 3]) {
    // Axis by axis (`array::map` is a call here, out of the dispatch's instruction set).
    let cell = |a: usize| o.shr::<{ POS_FRAC as i32 }>(p[a]);
    let weight = |a: usize| o.and(o.shr::<TO_WEIGHT>(p[a]), o.splat(VALUE_ONE as i32 - 1));
    let (cx, cy, cz) = (cell(0), cell(1), cell(2));
    let w = [weight(0), weight(1), weight(2)];
    (o.store(o.add(o.add(cx, o.mul(cy, nx)), o.mul(cz, nxy))), w)
}

/// Calls `f(k, n, table indices, blocks)` for runs of `n` samples `k..k + n` of `[a, b]`
/// (all inside the volume, as [`inside_span`] tells) in runs of eight, leaping over hidden
/// coarse and top blocks and stepping over runs inside one hidden fine block; stops when
/// `f` returns false. The other samples of a run in hidden fine blocks are passed too (they
/// classify as transparent; `blocks` holds each sample's fine block).
#[inline(always)]
pub(crate) fn march_indices<O: Lanes>(
    s: &Sampler<'_>,
    visible: &Visibility,
    lr: &LaneRay<O>,
    a: u32,
    b: u32,
    mut f: impl FnMut(u32, usize, &[i32; LANES], &[i32; LANES]) -> bool,
) {
    let rows = CellRows::new(s);
    let mut inv_dp: Option<[f64; 3]> = None;
    let mut k = a;
    while k <= b {
        let l = s.locate_inside(lr.ray.at(k));
        if visible.block[l.block] == 0 && visible.coarse[s.coarse(&l)] == 0 {
            let cells = s.leap_cells(&l, |t| visible.top[t] == 0);
            let inv = inv_dp.get_or_insert_with(|| lr.ray.inv_dp());
            k = s.leave(&lr.ray, inv, k, &l, cells);
            continue;
        }
        let n = ((b - k) as usize + 1).min(LANES);
        let run = lr.run(s, k, n);
        // A run whose ends lie in one hidden block lies in it whole (a block is convex):
        // every sample is transparent, none is computed.
        let (first, end) = (run.block[0] as usize, run.block[n - 1] as usize);
        if first == end && visible.block[first] == 0 {
            k += n as u32;
            continue;
        }
        let index = indices(lr.ops, &rows, &run);
        if !f(k, n, &index, &run.block) {
            return;
        }
        k += n as u32;
    }
}

/// The table indices of a run's lanes: [`crate::scalar::table_index`] of their values.
#[inline(always)]
fn indices<O: Lanes>(o: O, rows: &CellRows<'_>, run: &Run<O::V>) -> [i32; LANES] {
    o.store(index_lanes(o, rows, &run.voxel, run.w))
}

/// Calls `f(k, n, table indices)` for every sample of `[a, b]` (all inside the volume, as
/// [`inside_span`] tells) in runs of eight: [`crate::scalar::march_all`]'s samples, as
/// table indices.
#[inline(always)]
pub(crate) fn march_all_indices<O: Lanes>(
    s: &Sampler<'_>,
    lr: &LaneRay<O>,
    a: u32,
    b: u32,
    mut f: impl FnMut(u32, usize, &[i32; LANES]),
) {
    let rows = CellRows::new(s);
    let mut k = a;
    while k <= b {
        let n = ((b - k) as usize + 1).min(LANES);
        f(k, n, &indices(lr.ops, &rows, &lr.run(s, k, n)));
        k += n as u32;
    }
}

/// The samples `[lo, hi]` of `[a, b]` that need no clamping, when all but a few at either
/// end do (the samples inside the volume are one run: the ray is a line).
#[inline(always)]
pub(crate) fn inside_span(s: &Sampler<'_>, ray: &FixedRay, a: u32, b: u32) -> Option<(u32, u32)> {
    const ENDS: u32 = 4;
    if a > b {
        return None;
    }
    let lo = (a..=b.min(a.saturating_add(ENDS - 1))).find(|&k| s.inside(ray, k, k))?;
    let hi = (lo.max(b.saturating_sub(ENDS - 1))..=b).rev().find(|&k| s.inside(ray, k, k))?;
    Some((lo, hi))
}

/// The largest interpolated value of samples `[a, b]` (all inside the volume), 0 when
/// none: [`crate::scalar::march_max`] in runs of eight; `on_run(n)` is called for each
/// run of `n` samples interpolated.
#[inline(always)]
pub(crate) fn march_max<O: Lanes>(
    s: &Sampler<'_>,
    ranges: &BlockRanges,
    lr: &LaneRay<O>,
    a: u32,
    b: u32,
    mut on_run: impl FnMut(usize),
) -> u32 {
    if a > b {
        return 0;
    }
    let one = VALUE_ONE as i32;
    let ceiling = 255 * one;
    // A lower bound: the largest minimum of the blocks of every eighth sample.
    let mut floor = 0u8;
    let mut k = a;
    while k <= b {
        let l = s.locate_inside(lr.ray.at(k));
        floor = floor.max(ranges.range[l.block][0]);
        k = k.saturating_add(LANES as u32);
    }
    // Values at or under `best` cannot raise the maximum (which is at least `floor`).
    let mut best = floor as i32 * one;
    if best >= ceiling {
        return best as u32;
    }
    let rows = CellRows::new(s);
    let mut inv_dp: Option<[f64; 3]> = None;
    let mut k = a;
    while k <= b {
        let l = s.locate_inside(lr.ray.at(k));
        if ranges.coarse_max[s.coarse(&l)] as i32 * one <= best {
            let cells = s.leap_cells(&l, |t| ranges.top_max[t] as i32 * one <= best);
            let inv = inv_dp.get_or_insert_with(|| lr.ray.inv_dp());
            k = s.leave(&lr.ray, inv, k, &l, cells);
            continue;
        }
        let n = ((b - k) as usize + 1).min(LANES);
        let run = lr.run(s, k, n);
        if run.block[..n].iter().any(|&bl| ranges.range[bl as usize][1] as i32 * one > best) {
            on_run(n);
            let v = lr.ops.store(values(lr.ops, &rows, &run.voxel, run.w));
            best = best.max(v[..n].iter().copied().max().unwrap_or(0));
            if best >= ceiling {
                break;
            }
        }
        k += n as u32;
    }
    // The ray's maximum is at least the bound, and a larger one was found (its block and
    // coarse block could raise `best` when the run was reached).
    best as u32
}
