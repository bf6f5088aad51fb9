//! Four candidates of a slab row at once (`wide::f64x4` / `f32x4` lanes): the plane
//! distances and their tests, the two projections, the bilinear samples of points inside
//! both images and the quotient's division. Each lane does the operations of
//! [`PairRow::voxel`] in their order (no fused multiply-add), so the volume is the same
//! bit for bit; a chunk with a point on or off an image's last column or row, or a pixel
//! the frame lacks, goes one voxel at a time.

use wide::{f32x4, f64x4};

use super::{PairRow, Projector};
use crate::Sample;

/// Candidates a chunk takes.
pub(super) const LANES: usize = 4;

/// What a chunk of [`LANES`] candidates gives.
pub(super) enum Chunk {
    /// No candidate passes the distance tests.
    Empty,
    /// Each lane's value (its quotient rounded to f32) and distance to the nearer plane;
    /// bit `l` of `written` is set when lane `l` is written.
    Lanes { value: [f32; LANES], near: [f64; LANES], written: u32 },
    /// A lane needs [`PairRow::voxel`].
    OneByOne,
}

/// [`super::sum_at`] for candidates `t..t + LANES`: `((c + row.0) + row.1) + row.2`.
#[inline(always)]
fn sums(c: &[f64], t: usize, row: &[(f64, f64, f64); 3], r: usize) -> f64x4 {
    let c = &c[t..t + LANES];
    let c = f64x4::from([c[0], c[1], c[2], c[3]]);
    ((c + f64x4::splat(row[r].0)) + f64x4::splat(row[r].1)) + f64x4::splat(row[r].2)
}

/// Whether every lane of `sel` lies where [`Projector::sample_xy`] takes its four
/// neighbours at fixed offsets (inside the image, off its last column and row).
#[inline(always)]
fn interior<T>(p: &Projector<'_, T>, x: f64x4, y: f64x4, sel: f64x4) -> bool {
    let zero = f64x4::ZERO;
    let ok = x.simd_ge(zero)
        & y.simd_ge(zero)
        & x.simd_lt(f64x4::splat(p.last_xy[0]))
        & y.simd_lt(f64x4::splat(p.last_xy[1]));
    (sel & !ok).none()
}

/// Each lane's f64 rounded to f32 (`as f32`).
#[inline(always)]
fn narrow(v: f64x4) -> f32x4 {
    f32x4::from(v.to_array().map(|v| v as f32))
}

/// Each lane's f32 widened to f64 (exact).
#[inline(always)]
fn widen(v: f32x4) -> f64x4 {
    f64x4::from(v.to_array().map(f64::from))
}

/// 2^52: adding it to a non-negative f64 below 2^51 rounds it to an integer held in the
/// low mantissa bits.
const ROUND: f64 = 4_503_599_627_370_496.0;

/// Each lane truncated (x >= 0, below 2^51): the nearest integer less one where it lies
/// above x.
#[inline(always)]
fn trunc(x: f64x4) -> f64x4 {
    let r = (x + f64x4::splat(ROUND)) - f64x4::splat(ROUND);
    r - r.simd_gt(x).select(f64x4::splat(1.0), f64x4::ZERO)
}

/// The bilinear samples of [`Projector::sample_xy`] at points inside the image (as
/// [`interior`] tests), or `None` if a lane's pixels lie past the frame's.
#[inline(always)]
fn samples<T: Sample>(p: &Projector<'_, T>, x: f64x4, y: f64x4) -> Option<f32x4> {
    // x, y >= 0: truncation floors.
    let (xt, yt) = (trunc(x), trunc(y));
    let (fx, fy) = (narrow(x - xt), narrow(y - yt));
    let w = p.width;
    // The pixel offset, an integer below 2^51, exact in f64; its bits above 2^52.
    let o = ((yt * f64x4::splat(w as f64) + xt) + f64x4::splat(ROUND)).to_bits().to_array();
    let mut corners = [[0f32; LANES]; 4];
    for l in 0..LANES {
        let o = (o[l] - ROUND.to_bits()) as usize;
        let q = p.pixels.get(o..o + w + 2)?;
        corners[0][l] = q[0].to_f32();
        corners[1][l] = q[1].to_f32();
        corners[2][l] = q[w].to_f32();
        corners[3][l] = q[w + 1].to_f32();
    }
    let [c00, c10, c01, c11] = corners.map(f32x4::from);
    let one = f32x4::splat(1.0);
    let top = c00 * (one - fx) + c10 * fx;
    let bottom = c01 * (one - fx) + c11 * fx;
    Some(top * (one - fy) + bottom * fy)
}

/// [`PairRow::voxel`] for candidates `t..t + LANES`.
#[inline(always)]
pub(super) fn pair_chunk<T: Sample>(row: &PairRow<'_, T>, t: usize) -> Chunk {
    let (cur_at, prev_at) = (row.cur_at, row.prev_at);
    let zero = f64x4::ZERO;
    let dc = sums(cur_at.e, t, &cur_at.row, 2);
    let dp = sums(prev_at.e, t, &prev_at.row, 2);
    let (ac, ap) = (dc.abs(), dp.abs());
    let near_cur = ac.simd_le(f64x4::splat(row.half_voxel));
    let same_side = (dp * dc).simd_gt(zero);
    let gap = ap + ac;
    let in_gap = gap.simd_le(f64x4::splat(row.max_gap_mm));
    let written = near_cur | (in_gap & !same_side);
    if written.none() {
        return Chunk::Empty;
    }
    let (xc, yc) = (sums(cur_at.x, t, &cur_at.row, 0), sums(cur_at.y, t, &cur_at.row, 1));
    let with_prev = written & in_gap;
    let (xp, yp) = (sums(prev_at.x, t, &prev_at.row, 0), sums(prev_at.y, t, &prev_at.row, 1));
    if !interior(row.cur, xc, yc, written) || !interior(row.prev, xp, yp, with_prev) {
        return Chunk::OneByOne;
    }
    // Lanes that are not sampled read pixel (0, 0).
    let cur = samples(row.cur, written.select(xc, zero), written.select(yc, zero));
    let prev = samples(row.prev, with_prev.select(xp, zero), with_prev.select(yp, zero));
    let (Some(vc), Some(vp)) = (cur, prev) else { return Chunk::OneByOne };
    let (vc, vp) = (widen(vc), widen(vp));
    // Inside both images every lane of `written` has its current sample, and those of
    // `with_prev` the previous one too: the match of `PairRow::voxel` as blends.
    let mix = with_prev & !(same_side | gap.simd_eq(zero));
    let (num, den) = (mix.select(ac * vp + ap * vc, vc), mix.select(gap, f64x4::splat(1.0)));
    Chunk::Lanes {
        value: narrow(num / den).to_array(),
        near: mix.select(ap.simd_lt(ac).select(ap, ac), ac).to_array(),
        written: written.to_bitmask(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backward::RowAt;
    use crate::plus::ImageMask;
    use geom::{Mat4, Vec3};

    /// Random rows straddling both images' edges (points on, inside and off the last
    /// column and row, at 0 and below), distances at 0, at the half voxel and at the gap,
    /// same and opposite sides: every chunk the lanes take gives each lane what
    /// [`PairRow::voxel`] gives, bit for bit, and the lanes take most chunks.
    #[test]
    fn chunks_equal_the_one_voxel_path() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (w, h) = (13usize, 9usize);
        let px: [Vec<u8>; 2] = [0, 1].map(|_| (0..w * h).map(|_| (rnd() * 255.0) as u8).collect());
        let pose =
            Mat4::from_axes(Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 0.0, 1.0), Vec3::ZERO);
        let mask = ImageMask::default();
        let cur = Projector::new(&pose, w, h, &px[0], &mask).expect("invertible");
        let prev = Projector::new(&pose, w, h, &px[1], &mask).expect("invertible");
        let (half_voxel, max_gap_mm) = (0.5, 2.0);
        let (mut lanes, mut chunks) = (0, 0);
        for case in 0..400 {
            let n = 16;
            // Half the rows keep their points inside (the lanes' case), half put points on
            // and past the edges.
            let edges = case % 2 == 0;
            let mut coord = |last: f64| -> Vec<f64> {
                (0..n)
                    .map(|_| match if edges { (rnd() * 7.0) as u32 } else { 6 } {
                        0 => last,
                        1 => 0.0,
                        2 => (rnd() * last).floor(),
                        3 => -rnd() * 2.0,
                        4 => last + rnd(),
                        5 => rnd() * last,
                        _ => 0.01 + rnd() * (last - 0.02),
                    })
                    .collect()
            };
            let (xc, yc, xp, yp) =
                (coord((w - 1) as f64), coord((h - 1) as f64), coord((w - 1) as f64), coord((h - 1) as f64));
            let mut dist = || -> Vec<f64> {
                (0..n)
                    .map(|_| match (rnd() * 5.0) as u32 {
                        0 => 0.0,
                        1 => half_voxel * if rnd() < 0.5 { 1.0 } else { -1.0 },
                        2 => max_gap_mm * (rnd() - 0.5),
                        _ => (rnd() - 0.5) * 3.0 * max_gap_mm,
                    })
                    .collect()
            };
            let (ec, ep) = (dist(), dist());
            // Row constants: none (the points above exactly), or small ones (the sums'
            // order counts).
            let mut consts = || -> [(f64, f64, f64); 3] {
                if case % 4 < 2 {
                    [(0.0, 0.0, 0.0); 3]
                } else {
                    [0, 1, 2].map(|_| (1e-3 * (rnd() - 0.5), 1e-3 * (rnd() - 0.5), 1e-3 * (rnd() - 0.5)))
                }
            };
            let cur_at = RowAt { x: &xc, y: &yc, e: &ec, row: consts() };
            let prev_at = RowAt { x: &xp, y: &yp, e: &ep, row: consts() };
            let row = PairRow { cur: &cur, cur_at: &cur_at, prev: &prev, prev_at: &prev_at, half_voxel, max_gap_mm };
            for t in (0..n).step_by(LANES) {
                chunks += 1;
                match pair_chunk(&row, t) {
                    Chunk::Empty => assert!((t..t + LANES).all(|u| row.voxel(u).is_none())),
                    Chunk::OneByOne => {}
                    Chunk::Lanes { value, near, written } => {
                        lanes += 1;
                        for l in 0..LANES {
                            let lane = (written & (1 << l) != 0).then(|| (value[l], near[l]));
                            let one = row.voxel(t + l).map(|(num, den, near)| ((num / den) as f32, near));
                            let bits = |v: Option<(f32, f64)>| v.map(|(a, b)| (a.to_bits(), b.to_bits()));
                            assert_eq!(bits(lane), bits(one), "lane {l} of {t}");
                        }
                    }
                }
            }
        }
        assert!(lanes * 4 > chunks, "the lanes took {lanes} of {chunks} chunks");
    }
}
