//! The second pass of a slab row: each written candidate's value added to its
//! accumulators and its value made final, [`LANES`] neighbouring candidates at a time, in
//! the lanes of [`super::simd`] (AVX2's where `geom::simd::avx2` has them) and in the
//! order [`RowOut::write`] does its operations (the same bits). A chunk with an age the
//! decay table does not hold, and the row's last candidates, go one voxel at a time.

use super::simd::{Lanes, Plain, LANES};
use super::{RowOut, RowScratch};
use crate::kernel::{Decay, DecayLanes, MIN_WEIGHT};
use crate::Sample;

/// The accumulators of one chunk of candidates.
struct ChunkOut<'a, T> {
    sum: &'a mut [f32; LANES],
    weight: &'a mut [f32; LANES],
    age: &'a mut [u32; LANES],
    acc: &'a mut [u16; LANES],
    values: &'a mut [T; LANES],
}

/// The first [`LANES`] items of `s` as an array (`s` holds at least that many).
#[inline(always)]
fn lanes_of<X>(s: &mut [X]) -> Option<&mut [X; LANES]> {
    s.first_chunk_mut::<LANES>()
}

/// The accumulators of candidates `t..t + LANES` (`None` past the row's end).
#[inline(always)]
fn chunk_at<'a, T>(out: &'a mut RowOut<'_, T>, t: usize) -> Option<ChunkOut<'a, T>> {
    Some(ChunkOut {
        sum: lanes_of(&mut out.sum[t..])?,
        weight: lanes_of(&mut out.weight[t..])?,
        age: lanes_of(&mut out.age[t..])?,
        acc: lanes_of(&mut out.acc[t..])?,
        values: lanes_of(&mut out.values[t..])?,
    })
}

/// Writes the candidates of `range` that the first pass marked in `scratch`
/// ([`RowOut::write`] for each, in their order).
#[inline(always)]
pub(super) fn write_all<T: Sample>(
    scratch: &RowScratch,
    range: std::ops::Range<usize>,
    out: &mut RowOut<'_, T>,
    decay: &Decay,
    tag: u32,
) {
    let mut t = range.start;
    let lanes = decay.lanes();
    let avx2 = geom::simd::avx2();
    while t + LANES <= range.end {
        let value = scratch.value[t..t + LANES].first_chunk::<LANES>();
        let written = scratch.written[t..t + LANES].first_chunk::<LANES>();
        let done = match (value, written, chunk_at(out, t)) {
            (Some(value), Some(written), Some(chunk)) => match avx2 {
                #[cfg(target_arch = "x86_64")]
                Some(v3) => write_chunk(super::simd::Avx2(v3), value, written, chunk, lanes, tag),
                _ => write_chunk(Plain, value, written, chunk, lanes, tag),
            },
            _ => false,
        };
        if !done {
            write_one_by_one(scratch, t..t + LANES, out, decay, tag);
        }
        t += LANES;
    }
    write_one_by_one(scratch, t..range.end, out, decay, tag);
}

/// [`RowOut::write`] of each marked candidate of `range`.
#[inline(always)]
fn write_one_by_one<T: Sample>(
    scratch: &RowScratch,
    range: std::ops::Range<usize>,
    out: &mut RowOut<'_, T>,
    decay: &Decay,
    tag: u32,
) {
    for u in range {
        if scratch.written[u] != 0 {
            out.write(u, decay, tag, scratch.value[u]);
        }
    }
}

/// [`RowOut::write`] of the marked lanes of one chunk, in lanes of `L`; false (nothing
/// changed) when a lane's age lies past the decay table.
#[inline(always)]
fn write_chunk<T: Sample, L: Lanes>(
    lanes: L,
    value: &[f32; LANES],
    written: &[u32; LANES],
    out: ChunkOut<'_, T>,
    decay: DecayLanes<'_>,
    tag: u32,
) -> bool {
    let w = lanes.load(written);
    let age = lanes.load(out.age);
    let tag_v = lanes.splat(tag);
    // First touched by this frame, and of those the ones written before: `accumulate`'s
    // tests. `dt` is `tag.saturating_sub(age)`.
    let fresh = lanes.andnot(lanes.eq(age, tag_v), w);
    let old = lanes.andnot(lanes.eq(age, lanes.splat(0)), fresh);
    let dt = lanes.select(lanes.gt(age, tag_v), lanes.splat(0), lanes.sub(tag_v, age));
    let (mut sum, mut weight) = (lanes.fload(out.sum), lanes.fload(out.weight));
    match decay {
        DecayLanes::None => {}
        DecayLanes::Stale(stale) => {
            let clear = lanes.and(old, lanes.gt(dt, lanes.splat(stale)));
            sum = lanes.fselect(clear, lanes.fsplat(0.0), sum);
            weight = lanes.fselect(clear, lanes.fsplat(0.0), weight);
        }
        DecayLanes::Table(table) => {
            if lanes.bits(old) != 0 {
                // Lanes not aged read entry 0; their sums are kept.
                let dt = lanes.store(lanes.select(old, dt, lanes.splat(0)));
                let mut factor = [0f32; LANES];
                for l in 0..LANES {
                    match table.get(dt[l] as usize) {
                        Some(f) => factor[l] = *f,
                        None => return false,
                    }
                }
                let factor = lanes.fload(&factor);
                sum = lanes.fselect(old, lanes.fmul(sum, factor), sum);
                weight = lanes.fselect(old, lanes.fmul(weight, factor), weight);
            }
        }
    }
    // `accumulate` with weight 1: `sum += 1 * value`, `weight += 1`.
    let one = lanes.fsplat(1.0);
    sum = lanes.fselect(w, lanes.fadd(sum, lanes.fmul(one, lanes.fload(value))), sum);
    weight = lanes.fselect(w, lanes.fadd(weight, one), weight);
    *out.sum = lanes.fstore(sum);
    *out.weight = lanes.fstore(weight);
    *out.age = lanes.store(lanes.select(fresh, tag_v, age));
    let fresh = lanes.bits(fresh);
    for l in 0..LANES {
        out.acc[l] = out.acc[l].saturating_add(((fresh >> l) & 1) as u16);
    }
    // `normalised`: a voxel below the weight floor keeps its value.
    let set = lanes.bits(lanes.and(w, lanes.fgt(weight, lanes.fsplat(MIN_WEIGHT))));
    let q = lanes.fdiv(sum, weight);
    if T::INTEGER && T::MAX_F64 < f64::from(1u32 << 24) {
        let v = lanes.store(lanes.nearest(q, T::MAX_F64 as f32));
        for l in 0..LANES {
            out.values[l] = if (set >> l) & 1 != 0 { T::from_i64(i64::from(v[l])) } else { out.values[l] };
        }
    } else {
        let q = lanes.fstore(q);
        for l in 0..LANES {
            out.values[l] = if (set >> l) & 1 != 0 { T::from_f32_nearest(q[l]) } else { out.values[l] };
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::UpdatePolicy;

    /// A chunk's sums, weights, ages, counts and values.
    type State = ([f32; LANES], [f32; LANES], [u32; LANES], [u16; LANES], [u8; LANES]);

    /// The chunk's lanes give what [`RowOut::write`] gives lane by lane, bit for bit, in
    /// both instruction sets: random accumulators (weights at and around the floor, zero,
    /// large), ages never written, this frame's, recent, past the decay table and after
    /// the frame, counts at saturation, each update policy; a chunk it refuses is left
    /// as it was, and holds an age past the table.
    #[test]
    fn chunks_equal_the_one_voxel_write() {
        let mut rnd = crate::tests::uniform(0x9e37_79b9_7f4a_7c15);
        let policies = [
            UpdatePolicy::WeightedAverage { half_life_frames: 64.0 },
            UpdatePolicy::WeightedAverage { half_life_frames: f32::INFINITY },
            UpdatePolicy::CompleteReplace { stale_after_frames: 3 },
        ];
        let (mut vector, mut refused) = (0, 0);
        for (p, policy) in policies.iter().enumerate() {
            let decay = Decay::new(*policy);
            for case in 0..3000 {
                // Now and then a tag past 2^31 (the lanes' compares are unsigned).
                let base = if case % 10 == 9 { 1u32 << 31 } else { 0 };
                let tag = base + 2 + (rnd() * 3000.0) as u32;
                let mut r = || rnd();
                let weight: [f32; LANES] = std::array::from_fn(|_| match (r() * 6.0) as u32 {
                    0 => 0.0,
                    1 => MIN_WEIGHT,
                    2 => MIN_WEIGHT * (0.5 + r() as f32),
                    3 => 1e6 * r() as f32,
                    _ => 4.0 * r() as f32,
                });
                let sum: [f32; LANES] = std::array::from_fn(|l| weight[l] * 255.0 * r() as f32);
                let age: [u32; LANES] = std::array::from_fn(|_| match (r() * 8.0) as u32 {
                    0 => 0,
                    6 => u32::MAX - (r() * 3.0) as u32,
                    1 => tag,
                    2 => tag - 1,
                    3 => tag.saturating_sub(1 + (r() * 2000.0) as u32),
                    4 => tag + 1 + (r() * 5.0) as u32,
                    _ => tag.saturating_sub(1 + (r() * 10.0) as u32),
                });
                let acc: [u16; LANES] = std::array::from_fn(|_| if r() < 0.2 { u16::MAX } else { (r() * 9.0) as u16 });
                let values: [u8; LANES] = std::array::from_fn(|_| (r() * 256.0) as u8);
                let value: [f32; LANES] = std::array::from_fn(|_| (r() * 255.0) as f32);
                let written: [u32; LANES] =
                    std::array::from_fn(|_| if case % 5 == 0 || r() < 0.7 { u32::MAX } else { 0 });
                let mut want = (sum, weight, age, acc, values);
                let mut one = RowOut {
                    sum: &mut want.0,
                    weight: &mut want.1,
                    age: &mut want.2,
                    acc: &mut want.3,
                    values: &mut want.4,
                };
                for l in 0..LANES {
                    if written[l] != 0 {
                        one.write(l, &decay, tag, value[l]);
                    }
                }
                let bits = |s: &State| (s.0.map(f32::to_bits), s.1.map(f32::to_bits), s.2, s.3, s.4);
                let mut run = |lanes: &dyn Fn(ChunkOut<'_, u8>) -> bool| {
                    let mut got = (sum, weight, age, acc, values);
                    let out = ChunkOut {
                        sum: &mut got.0,
                        weight: &mut got.1,
                        age: &mut got.2,
                        acc: &mut got.3,
                        values: &mut got.4,
                    };
                    if lanes(out) {
                        vector += 1;
                        assert_eq!(bits(&got), bits(&want), "policy {p}, case {case}");
                    } else {
                        refused += 1;
                        assert_eq!(bits(&got), bits(&(sum, weight, age, acc, values)), "policy {p}, case {case}");
                        let past = |l: usize| written[l] != 0 && age[l] != 0 && tag.saturating_sub(age[l]) >= 1024;
                        assert!((0..LANES).any(past), "policy {p}, case {case} refused");
                    }
                };
                run(&|out| write_chunk(Plain, &value, &written, out, decay.lanes(), tag));
                #[cfg(target_arch = "x86_64")]
                if let Some(v3) = pulp::x86::V3::try_new() {
                    run(&|out| write_chunk(crate::backward::simd::Avx2(v3), &value, &written, out, decay.lanes(), tag));
                }
            }
        }
        assert!(vector > 10 * refused.max(1), "{vector} chunks in lanes, {refused} refused");
    }
}
