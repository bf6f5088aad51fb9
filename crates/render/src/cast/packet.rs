//! Eight rays at once: the direct cast of a tile's row of value-shaded over / additive
//! rays and of MIP rays, one sample of each ray a step, each ray in one lane
//! ([`crate::simd::Lanes`]).
//! A lane holds its ray's fixed-point position, steps by its own `dp`, and composites in
//! f32 lanes with the table's entries transposed into red, green, blue and opacity
//! vectors, so the per-sample work a run of [`crate::lanes`] does for one ray (position,
//! cell, weights, blend, classification) serves eight rays, and the compositing of eight
//! samples is a few vector operations instead of eight dependent ones.
//!
//! Each ray is the same pixel, bit for bit, as [`super::cast_pixel`] makes it: its
//! samples outside its inside span ([`crate::lanes::inside_span`]) are taken one by one
//! before and after the packet, each lane composites exactly the operations of
//! [`super::Front::behind`] (no fused multiply-add) and stops after the sample that
//! takes it past the early termination, and the samples the packet computes in hidden
//! blocks (it steps over none) are transparent: the cast of one ray steps over them,
//! and adding a transparent sample changes no bit. A lane outside its span, or stopped,
//! reads the table's transparent entry.
//!
//! A MIP lane keeps the largest value of its samples (interpolated exactly as a run's
//! lanes do, so the maximum, and the pixel, are the one-ray cast's). It starts from a
//! lower bound, the largest minimum of the blocks of every eighth sample, and the packet
//! leaps eight steps where no lane's [`MipBound`] (its coarse block's neighbourhood, which
//! holds the eight steps) exceeds the lane's maximum: only samples that cannot raise a
//! maximum are left out. It ends when every lane is at full scale or past its span.
//!
//! Packets pay where blocks are seldom hidden and rays seldom stop early (every lane runs
//! until the packet's longest ray ends); [`packets_pay`] chooses them for a scene.

use crate::composite::EARLY_TERMINATION_ALPHA;
use crate::lanes::{self, CellRows, LaneRay, Lanes, LANES};
use crate::scalar::{
    march_max_with, BlockRanges, FixedRay, Sampler, Visibility, BLOCK, COARSE_CELLS, POS_FRAC, SKIPPED, VALUE_ONE,
    WEIGHT_BITS,
};
use crate::shade::Rgba;

use super::{cast_pixel_counted, one_by_one, CompositeMode, Front, ScalarScene};

/// The smallest share of visible fine blocks at which a direct cast of value-shaded over /
/// additive rays runs in packets (docs/performance.md has the measurements behind it).
const PACKETS_FROM_VISIBLE: f64 = 0.5;

/// True when the direct cast of `scene` in `mode` runs in packets: MIP (never shaded), or
/// over or additive with value shading; a volume whose fixed-point positions fit i32
/// lanes, and at least [`PACKETS_FROM_VISIBLE`] of its fine blocks visible (for MIP a
/// stand-in for how little of the volume its rays can step over: measured on the faint
/// and B-mode speckle scenes, docs/performance.md).
pub(crate) fn packets_pay(scene: &ScalarScene<'_>, mode: CompositeMode) -> bool {
    (mode == CompositeMode::Mip || scene.phong.is_none())
        && scene.sampler.positions_fit_i32()
        && visible_share(scene.visible) >= PACKETS_FROM_VISIBLE
}

/// The share of fine blocks that are visible.
fn visible_share(v: &Visibility) -> f64 {
    let shown = v.block.iter().filter(|&&b| b != 0).count();
    shown as f64 / v.block.len().max(1) as f64
}

/// The pixels of `rays[..m]` (`n[j]` samples each) in `mode`: each the pixel
/// [`super::cast_pixel`] gives its ray. Rays the lanes cannot take (steps too long, no
/// inside span) are cast on their own. `taken(k)` is called for samples computed: each
/// lane's samples of its span up to the packet's last step, and those taken one by one.
#[inline(always)]
pub(crate) fn cast_packet<O: Lanes>(
    o: O,
    scene: &ScalarScene<'_>,
    how: PacketMode<'_>,
    rays: &[FixedRay; LANES],
    n: &[u32; LANES],
    m: usize,
    taken: &mut impl FnMut(usize),
) -> [Rgba; LANES] {
    let s = &scene.sampler;
    let mode = how.mode;
    let (over, mip) = (mode == CompositeMode::Over, mode == CompositeMode::Mip);
    let mut out = [[0f32; 4]; LANES];
    let mut front = [Front::EMPTY; LANES];
    // MIP: each lane's largest value so far.
    let mut best = [0u32; LANES];
    // Each lane's span in the packet; an empty one (1 > 0): not in the packet.
    let (mut lo, mut hi) = ([1i32; LANES], [0i32; LANES]);
    for j in 0..m.min(LANES) {
        if n[j] == 0 {
            continue;
        }
        // Spans whose ends fit the lanes' i32 sample numbers.
        let span = LaneRay::new(o, s, &rays[j])
            .and_then(|_| lanes::inside_span(s, &rays[j], 0, n[j] - 1))
            .filter(|&(_, b)| b < i32::MAX as u32);
        let Some((a, b)) = span else {
            out[j] = cast_pixel_counted(o, scene, mode, &rays[j], n[j], &mut *taken);
            continue;
        };
        if mip {
            if a > 0 {
                best[j] = march_max_with(s, scene.ranges, &rays[j], 0, a - 1, || taken(1));
            }
        } else if a > 0 {
            front[j] = one_by_one(scene, over, &rays[j], front[j], 0, a - 1, taken);
        }
        if !mip && front[j].done(over) {
            out[j] = front[j].acc;
            continue;
        }
        (lo[j], hi[j]) = (a as i32, b as i32);
    }
    let in_packet = |j: usize| lo[j] <= hi[j];
    if !(0..LANES).any(in_packet) {
        return out;
    }
    let computed = match mode {
        CompositeMode::Over => composite::<true, O>(o, scene, rays, (&lo, &hi), &mut front),
        CompositeMode::Additive => composite::<false, O>(o, scene, rays, (&lo, &hi), &mut front),
        CompositeMode::Mip => maximum(o, scene, how.mip_bound, rays, (&lo, &hi), &mut best),
    };
    for j in (0..LANES).filter(|&j| in_packet(j)) {
        taken(computed[j].max(0) as usize);
        let after = hi[j] as u32 + 1;
        if mip {
            if after < n[j] {
                best[j] = best[j].max(march_max_with(s, scene.ranges, &rays[j], after, n[j] - 1, || taken(1)));
            }
            out[j] = scene.table.mip(best[j]);
            continue;
        }
        if after < n[j] && !front[j].done(over) {
            front[j] = one_by_one(scene, over, &rays[j], front[j], after, n[j] - 1, taken);
        }
        out[j] = front[j].acc;
    }
    out
}

/// What the packet loops start from: the steps the lanes' spans cover, each lane's position
/// at the first and its step, the spans as lanes, and the volume's corner rows and strides.
struct Steps<'a, O: Lanes> {
    first: i32,
    last: i32,
    p: [O::V; 3],
    dp: [O::V; 3],
    lo_v: O::V,
    hi_v: O::V,
    rows: CellRows<'a>,
    nx: O::V,
    nxy: O::V,
}

impl<'a, O: Lanes> Steps<'a, O> {
    #[inline(always)]
    fn new(o: O, s: &Sampler<'a>, rays: &[FixedRay; LANES], (lo, hi): (&[i32; LANES], &[i32; LANES])) -> Self {
        let in_span = |j: usize| lo[j] <= hi[j];
        let first = (0..LANES).filter(|&j| in_span(j)).map(|j| lo[j]).min().unwrap_or(0);
        let last = (0..LANES).filter(|&j| in_span(j)).map(|j| hi[j]).max().unwrap_or(-1);
        // Positions of sample `first` (at most 3: a span starts within a ray's first four
        // samples; `p0` and `dp` are at most 1e15, so the i64 sum cannot overflow). The
        // lanes' i32 arithmetic wraps, and is exact for the samples a lane takes: they lie
        // inside the volume, whose positions fit i32.
        let axis =
            |a: usize| o.load(std::array::from_fn(|j| (rays[j].p0[a] + i64::from(first) * rays[j].dp[a]) as i32));
        Steps {
            first,
            last,
            p: [axis(0), axis(1), axis(2)],
            dp: [0, 1, 2].map(|a| o.load(std::array::from_fn(|j| rays[j].dp[a] as i32))),
            lo_v: o.load(*lo),
            hi_v: o.load(*hi),
            rows: CellRows::new(s),
            nx: o.splat(s.row_len() as i32),
            nxy: o.splat(s.slice_len() as i32),
        }
    }
}

/// Continues each lane's `front` over its samples `lo[j]..=hi[j]` (inside the volume),
/// one sample of every lane a step, over (`OVER`) or additive; returns the samples each
/// lane computed (those of its span up to the packet's last step).
#[inline(always)]
fn composite<const OVER: bool, O: Lanes>(
    o: O,
    scene: &ScalarScene<'_>,
    rays: &[FixedRay; LANES],
    (lo, hi): (&[i32; LANES], &[i32; LANES]),
    front: &mut [Front; LANES],
) -> [i32; LANES] {
    let Some(table) = scene.table.over_padded() else { return [0; LANES] };
    let Steps { first, last, mut p, dp, lo_v, hi_v, rows, nx, nxy } = Steps::new(o, &scene.sampler, rays, (lo, hi));
    let channel = |c: usize| o.fload(std::array::from_fn(|j| front[j].acc[c]));
    let (mut r, mut g, mut b, mut alpha) = (channel(0), channel(1), channel(2), channel(3));
    let mut t = o.fload(std::array::from_fn(|j| front[j].t));
    let (one, stop) = (o.fsplat(1.0), o.fsplat(EARLY_TERMINATION_ALPHA as f32));
    let skipped = o.splat(i32::from(SKIPPED));
    // Lanes not yet stopped (all ones).
    let mut live = o.splat(-1);
    let mut k = first;
    let mut index = lanes::indices_at(o, &rows, nx, nxy, p);
    while k <= last {
        // The next step's indices first: their loads and multiplies overlap this step's
        // compositing (a lane past the volume reads a clamped cell, and is not used).
        p = [o.add(p[0], dp[0]), o.add(p[1], dp[1]), o.add(p[2], dp[2])];
        let next = lanes::indices_at(o, &rows, nx, nxy, p);
        let kv = o.splat(k);
        let active = o.andnot(o.or(o.gt(lo_v, kv), o.gt(kv, hi_v)), live);
        let [xr, xg, xb, xa] = o.entries(table, o.select(active, index, skipped));
        index = next;
        if OVER {
            r = o.fadd(r, o.fmul(t, xr));
            g = o.fadd(g, o.fmul(t, xg));
            b = o.fadd(b, o.fmul(t, xb));
            alpha = o.fadd(alpha, o.fmul(t, xa));
            t = o.fmul(t, o.fsub(one, xa));
            live = o.andnot(o.fge(alpha, stop), live);
            // Every lane stopped or past its span: the packet is done.
            if k % 8 == 7 && o.none(o.and(live, o.gt(hi_v, kv))) {
                break;
            }
        } else {
            (r, g, b, alpha) = (o.fadd(r, xr), o.fadd(g, xg), o.fadd(b, xb), o.fadd(alpha, xa));
        }
        k += 1;
    }
    let (r, g, b, alpha, t) = (o.fstore(r), o.fstore(g), o.fstore(b), o.fstore(alpha), o.fstore(t));
    for j in (0..LANES).filter(|&j| lo[j] <= hi[j]) {
        front[j] = Front { acc: [r[j], g[j], b[j], alpha[j]], t: t[j] };
    }
    let end = k.min(last);
    std::array::from_fn(|j| hi[j].min(end) - lo[j] + 1)
}

/// Raises each lane's `best` to the largest value of its samples `lo[j]..=hi[j]` (inside
/// the volume), one sample of every lane a step, until every lane is at full scale or
/// past its span; returns the samples each lane computed. With `bound`, each lane first
/// takes a lower bound of its maximum (the largest minimum of the blocks of every eighth
/// sample of the packet: every sample is at least its block's minimum), and eight steps
/// none of whose lanes could exceed its maximum by [`MipBound`] are stepped over.
#[inline(always)]
fn maximum<O: Lanes>(
    o: O,
    scene: &ScalarScene<'_>,
    bound: Option<&MipBound>,
    rays: &[FixedRay; LANES],
    (lo, hi): (&[i32; LANES], &[i32; LANES]),
    best: &mut [u32; LANES],
) -> [i32; LANES] {
    let s = &scene.sampler;
    let Steps { first, last, mut p, dp, lo_v, hi_v, rows, nx, nxy } = Steps::new(o, s, rays, (lo, hi));
    // Values are at most full scale, 255 << 10: they fit i32.
    let ceiling = o.splat((255 * VALUE_ONE) as i32);
    let mut top = o.load(best.map(|b| b as i32));
    // Eight steps of every lane: the positions and steps of lanes in the packet (the others
    // never read a bound) within a coarse block of the first per axis.
    let bound = bound.filter(|_| {
        let short = |j: usize| rays[j].dp.iter().all(|d| d.abs() <= MipBound::MAX_STEP);
        (0..LANES).filter(|&j| lo[j] <= hi[j]).all(short)
    });
    let dp8 = [o.shl::<3>(dp[0]), o.shl::<3>(dp[1]), o.shl::<3>(dp[2])];
    if let Some(b) = bound {
        top = b.floor(o, s, scene.ranges, (p, dp8), (lo_v, hi_v), (first, last), top);
    }
    let mut count = o.splat(0);
    // The values at `p`, when computed (not after a leap).
    let mut ahead = None;
    let mut k = first;
    while k <= last {
        let k7 = k.saturating_add(7);
        // Lanes whose span meets steps k..k + 7 and below full scale.
        let rising = o.andnot(o.or(o.gt(lo_v, o.splat(k7)), o.gt(o.splat(k), hi_v)), o.gt(ceiling, top));
        if o.none(rising) {
            break;
        }
        if let Some(b) = bound {
            if o.none(o.and(rising, o.gt(b.lanes(o, s, p), top))) {
                p = [o.add(p[0], dp8[0]), o.add(p[1], dp8[1]), o.add(p[2], dp8[2])];
                ahead = None;
                k = k.saturating_add(8);
                continue;
            }
        }
        let mut value = ahead.unwrap_or_else(|| lanes::values_at(o, &rows, nx, nxy, p));
        while k <= k7.min(last) {
            p = [o.add(p[0], dp[0]), o.add(p[1], dp[1]), o.add(p[2], dp[2])];
            let next = lanes::values_at(o, &rows, nx, nxy, p);
            let kv = o.splat(k);
            let active = o.andnot(o.or(o.gt(lo_v, kv), o.gt(kv, hi_v)), o.splat(-1));
            top = o.select(o.and(active, o.gt(value, top)), value, top);
            count = o.sub(count, active);
            value = next;
            k += 1;
        }
        ahead = Some(value);
    }
    let top = o.store(top);
    for j in (0..LANES).filter(|&j| lo[j] <= hi[j]) {
        best[j] = top[j] as u32;
    }
    o.store(count)
}

/// Per coarse block (16 cells a side), the largest voxel of it and of its 26 neighbours
/// (`render::scalar::BlockRanges::coarse_max` spread by one block): no sample within 16
/// cells per axis of a position in the block, its corners included, is larger. What MIP
/// packets leap by.
pub(crate) struct MipBound {
    max: Vec<u8>,
    dims: [usize; 3],
}

impl MipBound {
    /// The largest step per axis (fixed point) whose eight steps, and the cell beyond,
    /// stay within 16 cells: two cells.
    const MAX_STEP: i64 = 2 << POS_FRAC;

    /// The bound of a direct cast of `scene` in MIP packets (none for other casts).
    pub(crate) fn for_packets(packets: bool, mode: CompositeMode, scene: &ScalarScene<'_>) -> Option<Self> {
        (packets && mode == CompositeMode::Mip).then(|| Self::new(scene.ranges))
    }

    /// The bound of `ranges`' coarse blocks.
    pub(crate) fn new(ranges: &BlockRanges) -> Self {
        let dims = ranges.coarse_dims;
        let mut max = ranges.coarse_max.clone();
        // The largest of three neighbours along each axis in turn: of the 27 around.
        let strides = [1, dims[0], dims[0] * dims[1]];
        for a in 0..3 {
            let from = max.clone();
            for (i, m) in max.iter_mut().enumerate() {
                let c = i / strides[a] % dims[a];
                let below = if c > 0 { from[i - strides[a]] } else { 0 };
                let above = if c + 1 < dims[a] { from[i + strides[a]] } else { 0 };
                *m = (*m).max(below).max(above);
            }
        }
        MipBound { max, dims }
    }

    /// The bound (8.10 fixed) of the coarse block of each lane's position `p` (clamped into
    /// the volume).
    #[inline(always)]
    fn lanes<O: Lanes>(&self, o: O, s: &Sampler<'_>, p: [O::V; 3]) -> O::V {
        const SHIFT: i32 = COARSE_CELLS.trailing_zeros() as i32;
        let index = block_index::<SHIFT, O>(o, s, p, [self.dims[0], self.dims[0] * self.dims[1]]);
        let top = |j: usize| self.max.get(index[j] as usize).map_or(255, |&m| i32::from(m));
        o.shl::<{ WEIGHT_BITS as i32 }>(o.load(std::array::from_fn(top)))
    }

    /// `top` raised to the largest minimum (8.10 fixed) of the fine blocks of every eighth
    /// step `first, first + 8, ..` of each lane's span, from the positions `p` at `first`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn floor<O: Lanes>(
        &self,
        o: O,
        s: &Sampler<'_>,
        ranges: &BlockRanges,
        (mut p, dp8): ([O::V; 3], [O::V; 3]),
        (lo_v, hi_v): (O::V, O::V),
        (first, last): (i32, i32),
        mut top: O::V,
    ) -> O::V {
        const SHIFT: i32 = BLOCK.trailing_zeros() as i32;
        let mut k = first;
        while k <= last {
            let kv = o.splat(k);
            let active = o.andnot(o.or(o.gt(lo_v, kv), o.gt(kv, hi_v)), o.splat(-1));
            let index = block_index::<SHIFT, O>(o, s, p, s.block_strides());
            let low = |j: usize| ranges.range.get(index[j] as usize).map_or(0, |r| i32::from(r[0]));
            let low = o.shl::<{ WEIGHT_BITS as i32 }>(o.load(std::array::from_fn(low)));
            top = o.select(o.and(active, o.gt(low, top)), low, top);
            p = [o.add(p[0], dp8[0]), o.add(p[1], dp8[1]), o.add(p[2], dp8[2])];
            k = k.saturating_add(8);
        }
        top
    }
}

/// The linear index of each lane's block of `1 << SHIFT` cells a side (rows of
/// `strides[0]` blocks, slices of `strides[1]`), its cell clamped into the volume as
/// [`Sampler::locate`] clamps.
#[inline(always)]
fn block_index<const SHIFT: i32, O: Lanes>(o: O, s: &Sampler<'_>, p: [O::V; 3], strides: [usize; 2]) -> [i32; LANES] {
    let max = s.max_cells();
    let zero = o.splat(0);
    let block = |a: usize| {
        let c = o.min(o.shr::<{ POS_FRAC as i32 }>(p[a]), o.splat(max[a] as i32));
        o.shr::<SHIFT>(o.select(o.gt(c, zero), c, zero))
    };
    let [row, slice] = strides.map(|v| o.splat(v as i32));
    o.store(o.add(o.add(block(0), o.mul(block(1), row)), o.mul(block(2), slice)))
}

/// How a packet composites: the mode, and for MIP the bound it leaps by (none: every
/// sample of every span).
#[derive(Clone, Copy)]
pub(crate) struct PacketMode<'a> {
    /// Over, additive or MIP.
    pub mode: CompositeMode,
    /// MIP's bound.
    pub mip_bound: Option<&'a MipBound>,
}

/// [`cast_packet`] as a dispatch runs it (compiled for an instruction set), for the tests.
#[cfg(test)]
#[derive(Clone, Copy)]
pub(crate) struct PacketCast<'a, 'b> {
    pub scene: &'a ScalarScene<'b>,
    pub how: PacketMode<'a>,
    pub rays: &'a [FixedRay; LANES],
    pub n: &'a [u32; LANES],
    pub m: usize,
}

#[cfg(test)]
impl pulp::WithSimd for PacketCast<'_, '_> {
    type Output = [Rgba; LANES];
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) -> [Rgba; LANES] {
        lanes::with_lanes(simd, self)
    }
}

#[cfg(test)]
impl crate::lanes::LanesFn<[Rgba; LANES]> for PacketCast<'_, '_> {
    #[inline(always)]
    fn call<O: Lanes>(self, ops: O) -> [Rgba; LANES] {
        cast_packet(ops, self.scene, self.how, self.rays, self.n, self.m, &mut |_| {})
    }
}

#[cfg(test)]
#[path = "packet_tests.rs"]
mod tests;
