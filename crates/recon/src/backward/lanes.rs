//! Four candidates of a slab row at once (the lanes of [`super::simd4`]): the plane
//! distances and their tests, the two projections, the bilinear samples of points inside
//! both images and the quotient's division. Each lane does the operations of
//! [`PairRow::voxel`] in their order (no fused multiply-add), so the volume is the same
//! bit for bit; a chunk with a point on or off an image's last column or row, or a pixel
//! the frame lacks, goes one voxel at a time.

use super::simd4::Lanes4;
pub(super) use super::simd4::LANES;
use super::{PairRow, Projector};
use crate::Sample;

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
fn sums<L: Lanes4>(lanes: L, c: &[f64], t: usize, row: &[(f64, f64, f64); 3], r: usize) -> L::D {
    let c = &c[t..t + LANES];
    let c = lanes.load([c[0], c[1], c[2], c[3]]);
    lanes.add(lanes.add(lanes.add(c, lanes.splat(row[r].0)), lanes.splat(row[r].1)), lanes.splat(row[r].2))
}

/// Whether every lane of `sel` lies where [`Projector::sample_xy`] takes its four
/// neighbours at fixed offsets (inside the image, off its last column and row).
#[inline(always)]
fn interior<T, L: Lanes4>(lanes: L, p: &Projector<'_, T>, x: L::D, y: L::D, sel: L::D) -> bool {
    let zero = lanes.splat(0.0);
    let ok = lanes.and(
        lanes.and(lanes.ge(x, zero), lanes.ge(y, zero)),
        lanes.and(lanes.lt(x, lanes.splat(p.last_xy[0])), lanes.lt(y, lanes.splat(p.last_xy[1]))),
    );
    lanes.bitmask(lanes.andnot(ok, sel)) == 0
}

/// 2^52: adding it to a non-negative f64 below 2^51 rounds it to an integer held in the
/// low mantissa bits.
const ROUND: f64 = 4_503_599_627_370_496.0;

/// Each lane truncated (x >= 0, below 2^51): the nearest integer less one where it lies
/// above x.
#[inline(always)]
fn trunc<L: Lanes4>(lanes: L, x: L::D) -> L::D {
    let r = lanes.sub(lanes.add(x, lanes.splat(ROUND)), lanes.splat(ROUND));
    lanes.sub(r, lanes.select(lanes.gt(r, x), lanes.splat(1.0), lanes.splat(0.0)))
}

/// The bilinear samples of [`Projector::sample_xy`] at points inside the image (as
/// [`interior`] tests), or `None` if a lane's pixels lie past the frame's.
#[inline(always)]
fn samples<T: Sample, L: Lanes4>(lanes: L, p: &Projector<'_, T>, x: L::D, y: L::D) -> Option<L::S> {
    // x, y >= 0: truncation floors.
    let (xt, yt) = (trunc(lanes, x), trunc(lanes, y));
    let (fx, fy) = (lanes.narrow(lanes.sub(x, xt)), lanes.narrow(lanes.sub(y, yt)));
    let w = p.width;
    // The pixel offset, an integer below 2^51, exact in f64; its bits above 2^52.
    let o = lanes.bits(lanes.add(lanes.add(lanes.mul(yt, lanes.splat(w as f64)), xt), lanes.splat(ROUND)));
    let o = o.map(|o| (o - ROUND.to_bits()) as usize);
    let [c00, c10, c01, c11] = match T::as_bytes(p.pixels) {
        // Each row's two pixels in one load.
        Some(px) => {
            let mut pairs = [[0u32; LANES]; 2];
            for l in 0..LANES {
                let q = px.get(o[l]..o[l] + w + 2)?;
                let pair = |s: &[u8]| s.first_chunk::<2>().map(|b| u32::from(u16::from_le_bytes(*b)));
                pairs[0][l] = pair(q)?;
                pairs[1][l] = pair(&q[w..])?;
            }
            let ([c00, c10], [c01, c11]) = (lanes.bytes(pairs[0]), lanes.bytes(pairs[1]));
            [c00, c10, c01, c11]
        }
        None => {
            let mut corners = [[0f32; LANES]; 4];
            for l in 0..LANES {
                let q = p.pixels.get(o[l]..o[l] + w + 2)?;
                corners[0][l] = q[0].to_f32();
                corners[1][l] = q[1].to_f32();
                corners[2][l] = q[w].to_f32();
                corners[3][l] = q[w + 1].to_f32();
            }
            corners.map(|c| lanes.sload(c))
        }
    };
    let one = lanes.ssplat(1.0);
    let (gx, gy) = (lanes.ssub(one, fx), lanes.ssub(one, fy));
    let top = lanes.sadd(lanes.smul(c00, gx), lanes.smul(c10, fx));
    let bottom = lanes.sadd(lanes.smul(c01, gx), lanes.smul(c11, fx));
    Some(lanes.sadd(lanes.smul(top, gy), lanes.smul(bottom, fy)))
}

/// [`PairRow::voxel`] for candidates `t..t + LANES`, in lanes of `L`.
#[inline(always)]
pub(super) fn pair_chunk<T: Sample, L: Lanes4>(lanes: L, row: &PairRow<'_, T>, t: usize) -> Chunk {
    let (cur_at, prev_at) = (row.cur_at, row.prev_at);
    let zero = lanes.splat(0.0);
    let dc = sums(lanes, cur_at.e, t, &cur_at.row, 2);
    let dp = sums(lanes, prev_at.e, t, &prev_at.row, 2);
    let (ac, ap) = (lanes.abs(dc), lanes.abs(dp));
    let near_cur = lanes.le(ac, lanes.splat(row.half_voxel));
    let same_side = lanes.gt(lanes.mul(dp, dc), zero);
    let gap = lanes.add(ap, ac);
    let in_gap = lanes.le(gap, lanes.splat(row.max_gap_mm));
    let written = lanes.or(near_cur, lanes.andnot(same_side, in_gap));
    if lanes.bitmask(written) == 0 {
        return Chunk::Empty;
    }
    let (xc, yc) = (sums(lanes, cur_at.x, t, &cur_at.row, 0), sums(lanes, cur_at.y, t, &cur_at.row, 1));
    let with_prev = lanes.and(written, in_gap);
    let (xp, yp) = (sums(lanes, prev_at.x, t, &prev_at.row, 0), sums(lanes, prev_at.y, t, &prev_at.row, 1));
    if !interior(lanes, row.cur, xc, yc, written) || !interior(lanes, row.prev, xp, yp, with_prev) {
        return Chunk::OneByOne;
    }
    // Lanes that are not sampled read pixel (0, 0).
    let cur = samples(lanes, row.cur, lanes.select(written, xc, zero), lanes.select(written, yc, zero));
    let prev = samples(lanes, row.prev, lanes.select(with_prev, xp, zero), lanes.select(with_prev, yp, zero));
    let (Some(vc), Some(vp)) = (cur, prev) else { return Chunk::OneByOne };
    let (vc, vp) = (lanes.widen(vc), lanes.widen(vp));
    // Inside both images every lane of `written` has its current sample, and those of
    // `with_prev` the previous one too: the match of `PairRow::voxel` as blends.
    let mix = lanes.andnot(lanes.or(same_side, lanes.eq(gap, zero)), with_prev);
    let num = lanes.select(mix, lanes.add(lanes.mul(ac, vp), lanes.mul(ap, vc)), vc);
    let den = lanes.select(mix, gap, lanes.splat(1.0));
    let near = lanes.select(mix, lanes.select(lanes.lt(ap, ac), ap, ac), ac);
    Chunk::Lanes {
        value: lanes.sstore(lanes.narrow(lanes.div(num, den))),
        near: lanes.store(near),
        written: lanes.bitmask(written),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backward::simd4::Wide4;
    use crate::backward::RowAt;
    use crate::plus::ImageMask;
    use geom::{Mat4, Vec3};

    /// Random rows straddling both images' edges (points on, inside and off the last
    /// column and row, at 0 and below), distances at 0, at the half voxel and at the gap,
    /// same and opposite sides: every chunk the lanes take gives each lane what
    /// [`PairRow::voxel`] gives, bit for bit, and the lanes take most chunks; u8 images
    /// (each row's pixel pair read in one load) and u16 ones (pixel by pixel), in both
    /// instruction sets.
    #[test]
    fn chunks_equal_the_one_voxel_path() {
        chunks_of::<u8>(255.0);
        chunks_of::<u16>(65535.0);
    }

    fn chunks_of<T: Sample>(max: f64) {
        let mut rnd = crate::tests::uniform(0x2545_f491_4f6c_dd1d);
        let (w, h) = (13usize, 9usize);
        let px: [Vec<T>; 2] = [0, 1].map(|_| (0..w * h).map(|_| T::from_f64_trunc(rnd() * max)).collect());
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
            let mut check = |chunk: &dyn Fn(usize) -> Chunk, t: usize| {
                chunks += 1;
                match chunk(t) {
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
            };
            for t in (0..n).step_by(LANES) {
                check(&|t| pair_chunk(Wide4, &row, t), t);
                #[cfg(target_arch = "x86_64")]
                if let Some(v3) = pulp::x86::V3::try_new() {
                    check(&|t| pair_chunk(crate::backward::simd4::Avx2x4(v3), &row, t), t);
                }
            }
        }
        assert!(lanes * 4 > chunks, "the lanes took {lanes} of {chunks} chunks");
    }
}
