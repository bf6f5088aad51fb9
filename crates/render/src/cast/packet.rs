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
//! lanes do, so the maximum, and the pixel, are the one-ray cast's); it computes every
//! sample of its span, where the cast of one ray steps over blocks whose maximum cannot
//! raise its own, and the packet ends when every lane is at full scale or past its span.
//!
//! Packets pay where blocks are seldom hidden and rays seldom stop early (every lane runs
//! until the packet's longest ray ends); [`packets_pay`] chooses them for a scene.

use crate::composite::EARLY_TERMINATION_ALPHA;
use crate::lanes::{self, CellRows, LaneRay, Lanes, LANES};
use crate::scalar::{march_max_with, FixedRay, Sampler, Visibility, SKIPPED, VALUE_ONE};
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
    mode: CompositeMode,
    rays: &[FixedRay; LANES],
    n: &[u32; LANES],
    m: usize,
    taken: &mut impl FnMut(usize),
) -> [Rgba; LANES] {
    let s = &scene.sampler;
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
    let end = match mode {
        CompositeMode::Over => composite::<true, O>(o, scene, rays, (&lo, &hi), &mut front),
        CompositeMode::Additive => composite::<false, O>(o, scene, rays, (&lo, &hi), &mut front),
        CompositeMode::Mip => maximum(o, scene, rays, (&lo, &hi), &mut best),
    };
    for j in (0..LANES).filter(|&j| in_packet(j)) {
        taken((hi[j].min(end) - lo[j] + 1).max(0) as usize);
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
/// one sample of every lane a step, over (`OVER`) or additive; returns the last step.
#[inline(always)]
fn composite<const OVER: bool, O: Lanes>(
    o: O,
    scene: &ScalarScene<'_>,
    rays: &[FixedRay; LANES],
    (lo, hi): (&[i32; LANES], &[i32; LANES]),
    front: &mut [Front; LANES],
) -> i32 {
    let Some(table) = scene.table.over_padded() else { return -1 };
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
    k.min(last)
}

/// Raises each lane's `best` to the largest value of its samples `lo[j]..=hi[j]` (inside
/// the volume), one sample of every lane a step, until every lane is at full scale or
/// past its span; returns the last step.
#[inline(always)]
fn maximum<O: Lanes>(
    o: O,
    scene: &ScalarScene<'_>,
    rays: &[FixedRay; LANES],
    (lo, hi): (&[i32; LANES], &[i32; LANES]),
    best: &mut [u32; LANES],
) -> i32 {
    let Steps { first, last, mut p, dp, lo_v, hi_v, rows, nx, nxy } = Steps::new(o, &scene.sampler, rays, (lo, hi));
    // Values are at most full scale, 255 << 10: they fit i32.
    let ceiling = o.splat((255 * VALUE_ONE) as i32);
    let mut top = o.load(best.map(|b| b as i32));
    let mut k = first;
    let mut value = lanes::values_at(o, &rows, nx, nxy, p);
    while k <= last {
        p = [o.add(p[0], dp[0]), o.add(p[1], dp[1]), o.add(p[2], dp[2])];
        let next = lanes::values_at(o, &rows, nx, nxy, p);
        let kv = o.splat(k);
        let active = o.andnot(o.or(o.gt(lo_v, kv), o.gt(kv, hi_v)), o.splat(-1));
        top = o.select(o.and(active, o.gt(value, top)), value, top);
        value = next;
        // Every lane at full scale or past its span: the packet is done.
        if k % 8 == 7 && o.none(o.and(o.gt(ceiling, top), o.gt(hi_v, kv))) {
            break;
        }
        k += 1;
    }
    let top = o.store(top);
    for j in (0..LANES).filter(|&j| lo[j] <= hi[j]) {
        best[j] = top[j] as u32;
    }
    k.min(last)
}

/// [`cast_packet`] as a dispatch runs it (compiled for an instruction set), for the tests.
#[cfg(test)]
#[derive(Clone, Copy)]
pub(crate) struct PacketCast<'a, 'b> {
    pub scene: &'a ScalarScene<'b>,
    pub mode: CompositeMode,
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
        cast_packet(ops, self.scene, self.mode, self.rays, self.n, self.m, &mut |_| {})
    }
}

#[cfg(test)]
#[path = "packet_tests.rs"]
mod tests;
