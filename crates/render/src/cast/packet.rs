//! Eight rays at once: the direct cast of a tile's row of value-shaded over / additive
//! rays, one sample of each ray a step, each ray in one lane ([`crate::simd::Lanes`]).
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
//! Packets pay where blocks are seldom hidden and rays seldom stop early (every lane runs
//! until the packet's longest ray ends); [`packets_pay`] chooses them for a scene.

use crate::composite::EARLY_TERMINATION_ALPHA;
use crate::lanes::{self, CellRows, LaneRay, Lanes, LANES};
use crate::scalar::{FixedRay, Visibility, SKIPPED};
use crate::shade::Rgba;

use super::{cast_pixel_counted, one_by_one, CompositeMode, Front, ScalarScene};

/// The smallest share of visible fine blocks at which a direct cast of value-shaded over /
/// additive rays runs in packets (docs/performance.md has the measurements behind it).
const PACKETS_FROM_VISIBLE: f64 = 0.5;

/// True when the direct cast of `scene` in `mode` runs in packets: value shading, over or
/// additive, a volume whose fixed-point positions fit i32 lanes, and at least
/// [`PACKETS_FROM_VISIBLE`] of its fine blocks visible.
pub(crate) fn packets_pay(scene: &ScalarScene<'_>, mode: CompositeMode) -> bool {
    mode != CompositeMode::Mip
        && scene.phong.is_none()
        && scene.sampler.positions_fit_i32()
        && visible_share(scene.visible) >= PACKETS_FROM_VISIBLE
}

/// The share of fine blocks that are visible.
fn visible_share(v: &Visibility) -> f64 {
    let shown = v.block.iter().filter(|&&b| b != 0).count();
    shown as f64 / v.block.len().max(1) as f64
}

/// The pixels of `rays[..m]` (`n[j]` samples each), over (`over`) or additive: each the
/// pixel [`super::cast_pixel`] gives its ray. Rays the lanes cannot take (steps too long,
/// no inside span) are cast on their own.
#[inline(always)]
pub(crate) fn cast_packet<O: Lanes>(
    o: O,
    scene: &ScalarScene<'_>,
    over: bool,
    rays: &[FixedRay; LANES],
    n: &[u32; LANES],
    m: usize,
) -> [Rgba; LANES] {
    let s = &scene.sampler;
    let mode = if over { CompositeMode::Over } else { CompositeMode::Additive };
    let mut out = [[0f32; 4]; LANES];
    let mut front = [Front::EMPTY; LANES];
    // Each lane's span in the packet; an empty one (1 > 0): not in the packet.
    let (mut lo, mut hi) = ([1i32; LANES], [0i32; LANES]);
    let mut none = |_: usize| {};
    for j in 0..m.min(LANES) {
        if n[j] == 0 {
            continue;
        }
        // Spans whose ends fit the lanes' i32 sample numbers.
        let span = LaneRay::new(o, s, &rays[j])
            .and_then(|_| lanes::inside_span(s, &rays[j], 0, n[j] - 1))
            .filter(|&(_, b)| b < i32::MAX as u32);
        let Some((a, b)) = span else {
            out[j] = cast_pixel_counted(o, scene, mode, &rays[j], n[j], none);
            continue;
        };
        if a > 0 {
            front[j] = one_by_one(scene, over, &rays[j], front[j], 0, a - 1, &mut none);
        }
        if front[j].done(over) {
            out[j] = front[j].acc;
            continue;
        }
        (lo[j], hi[j]) = (a as i32, b as i32);
    }
    let in_packet = |j: usize| lo[j] <= hi[j];
    if !(0..LANES).any(in_packet) {
        return out;
    }
    if over {
        composite::<true, O>(o, scene, rays, (&lo, &hi), &mut front);
    } else {
        composite::<false, O>(o, scene, rays, (&lo, &hi), &mut front);
    }
    for j in (0..LANES).filter(|&j| in_packet(j)) {
        let after = hi[j] as u32 + 1;
        if after < n[j] && !front[j].done(over) {
            front[j] = one_by_one(scene, over, &rays[j], front[j], after, n[j] - 1, &mut none);
        }
        out[j] = front[j].acc;
    }
    out
}

/// Continues each lane's `front` over its samples `lo[j]..=hi[j]` (inside the volume),
/// one sample of every lane a step, over (`OVER`) or additive.
#[inline(always)]
fn composite<const OVER: bool, O: Lanes>(
    o: O,
    scene: &ScalarScene<'_>,
    rays: &[FixedRay; LANES],
    (lo, hi): (&[i32; LANES], &[i32; LANES]),
    front: &mut [Front; LANES],
) {
    let Some(table) = scene.table.over_padded() else { return };
    let s = &scene.sampler;
    let in_span = |j: usize| lo[j] <= hi[j];
    let first = (0..LANES).filter(|&j| in_span(j)).map(|j| lo[j]).min().unwrap_or(0);
    let last = (0..LANES).filter(|&j| in_span(j)).map(|j| hi[j]).max().unwrap_or(-1);
    // Positions of sample `first` (at most 3: a span starts within a ray's first four
    // samples; `p0` and `dp` are at most 1e15, so the i64 sum cannot overflow). The lanes'
    // i32 arithmetic wraps, and is exact for the samples a lane takes: they lie inside
    // the volume, whose positions fit i32.
    let axis = |a: usize| o.load(std::array::from_fn(|j| (rays[j].p0[a] + i64::from(first) * rays[j].dp[a]) as i32));
    let mut p = [axis(0), axis(1), axis(2)];
    let dp = [0, 1, 2].map(|a| o.load(std::array::from_fn(|j| rays[j].dp[a] as i32)));
    let (lo_v, hi_v) = (o.load(*lo), o.load(*hi));
    let channel = |c: usize| o.fload(std::array::from_fn(|j| front[j].acc[c]));
    let (mut r, mut g, mut b, mut alpha) = (channel(0), channel(1), channel(2), channel(3));
    let mut t = o.fload(std::array::from_fn(|j| front[j].t));
    let (one, stop) = (o.fsplat(1.0), o.fsplat(EARLY_TERMINATION_ALPHA as f32));
    let skipped = o.splat(i32::from(SKIPPED));
    let rows = CellRows::new(s);
    let (nx, nxy) = (o.splat(s.row_len() as i32), o.splat(s.slice_len() as i32));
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
    for j in (0..LANES).filter(|&j| in_span(j)) {
        front[j] = Front { acc: [r[j], g[j], b[j], alpha[j]], t: t[j] };
    }
}

/// [`cast_packet`] as a dispatch runs it (compiled for an instruction set), for the tests.
#[cfg(test)]
#[derive(Clone, Copy)]
pub(crate) struct PacketCast<'a, 'b> {
    pub scene: &'a ScalarScene<'b>,
    pub over: bool,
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
        cast_packet(ops, self.scene, self.over, self.rays, self.n, self.m)
    }
}

#[cfg(test)]
#[path = "packet_tests.rs"]
mod tests;
