//! The eight-lane arithmetic of the second pass ([`super::write`]), per instruction set:
//! [`Plain`] (arrays, lane by lane: every CPU) and [`Avx2`] (one 256-bit register, through
//! `pulp`'s safe wrappers of the intrinsics). Both are the same IEEE f32 and wrapping u32
//! operations lane by lane (no fused multiply-add), so the same bits.

/// Lanes a vector holds.
pub(super) const LANES: usize = 8;

/// Eight u32 and eight f32 lanes' arithmetic, as one instruction set does it. A mask is a
/// u32 vector whose lanes are all ones (set) or zero.
pub(super) trait Lanes: Copy {
    /// Eight u32 lanes (or a mask).
    type U: Copy;
    /// Eight f32 lanes.
    type F: Copy;
    /// The lanes of `a`.
    fn load(self, a: &[u32; LANES]) -> Self::U;
    /// The lanes as an array.
    fn store(self, v: Self::U) -> [u32; LANES];
    /// Every lane `v`.
    fn splat(self, v: u32) -> Self::U;
    /// The mask of lanes where `a == b`.
    fn eq(self, a: Self::U, b: Self::U) -> Self::U;
    /// The mask of lanes where `a > b`, unsigned.
    fn gt(self, a: Self::U, b: Self::U) -> Self::U;
    /// `a - b`, wrapping.
    fn sub(self, a: Self::U, b: Self::U) -> Self::U;
    /// `a & b`.
    fn and(self, a: Self::U, b: Self::U) -> Self::U;
    /// `!a & b`.
    fn andnot(self, a: Self::U, b: Self::U) -> Self::U;
    /// `a` where `mask` is set, `b` elsewhere.
    fn select(self, mask: Self::U, a: Self::U, b: Self::U) -> Self::U;
    /// Bit `l` set where lane `l` of `mask` is.
    fn bits(self, mask: Self::U) -> u32;
    /// The lanes of `a`.
    fn fload(self, a: &[f32; LANES]) -> Self::F;
    /// The lanes as an array.
    fn fstore(self, v: Self::F) -> [f32; LANES];
    /// Every lane `v`.
    fn fsplat(self, v: f32) -> Self::F;
    /// `a + b`.
    fn fadd(self, a: Self::F, b: Self::F) -> Self::F;
    /// `a * b`.
    fn fmul(self, a: Self::F, b: Self::F) -> Self::F;
    /// `a / b`.
    fn fdiv(self, a: Self::F, b: Self::F) -> Self::F;
    /// The mask of lanes where `a > b` (false where either is NaN).
    fn fgt(self, a: Self::F, b: Self::F) -> Self::U;
    /// `a` where `mask` is set, `b` elsewhere.
    fn fselect(self, mask: Self::U, a: Self::F, b: Self::F) -> Self::F;
    /// Each lane rounded to the nearest integer in `[0, max]`, halves up, NaN to 0:
    /// `((q as f64).clamp(0.0, max) + 0.5) as u32` for a `max` below 2^24.
    fn nearest(self, q: Self::F, max: f32) -> Self::U;
}

/// `((q as f64).clamp(0.0, max) + 0.5)` truncated, in f32: the clamped value's integer
/// part, plus one where its fraction (exact: `c - trunc(c)`) is at least a half. The f64
/// sum is exact (a 24-bit value plus a half), so its truncation is that integer.
#[inline(always)]
fn nearest_one(q: f32, max: f32) -> u32 {
    let c = if q.is_nan() { 0.0 } else { q.clamp(0.0, max) };
    let i = c as u32;
    i + u32::from(c - i as f32 >= 0.5)
}

/// [`Lanes`] on arrays, lane by lane: every instruction set.
#[derive(Clone, Copy)]
pub(super) struct Plain;

impl Lanes for Plain {
    type U = [u32; LANES];
    type F = [f32; LANES];
    #[inline(always)]
    fn load(self, a: &[u32; LANES]) -> Self::U {
        *a
    }
    #[inline(always)]
    fn store(self, v: Self::U) -> [u32; LANES] {
        v
    }
    #[inline(always)]
    fn splat(self, v: u32) -> Self::U {
        [v; LANES]
    }
    #[inline(always)]
    fn eq(self, a: Self::U, b: Self::U) -> Self::U {
        std::array::from_fn(|l| if a[l] == b[l] { u32::MAX } else { 0 })
    }
    #[inline(always)]
    fn gt(self, a: Self::U, b: Self::U) -> Self::U {
        std::array::from_fn(|l| if a[l] > b[l] { u32::MAX } else { 0 })
    }
    #[inline(always)]
    fn sub(self, a: Self::U, b: Self::U) -> Self::U {
        std::array::from_fn(|l| a[l].wrapping_sub(b[l]))
    }
    #[inline(always)]
    fn and(self, a: Self::U, b: Self::U) -> Self::U {
        std::array::from_fn(|l| a[l] & b[l])
    }
    #[inline(always)]
    fn andnot(self, a: Self::U, b: Self::U) -> Self::U {
        std::array::from_fn(|l| !a[l] & b[l])
    }
    #[inline(always)]
    fn select(self, mask: Self::U, a: Self::U, b: Self::U) -> Self::U {
        std::array::from_fn(|l| if mask[l] != 0 { a[l] } else { b[l] })
    }
    #[inline(always)]
    fn bits(self, mask: Self::U) -> u32 {
        (0..LANES).fold(0, |b, l| b | (u32::from(mask[l] != 0) << l))
    }
    #[inline(always)]
    fn fload(self, a: &[f32; LANES]) -> Self::F {
        *a
    }
    #[inline(always)]
    fn fstore(self, v: Self::F) -> [f32; LANES] {
        v
    }
    #[inline(always)]
    fn fsplat(self, v: f32) -> Self::F {
        [v; LANES]
    }
    #[inline(always)]
    fn fadd(self, a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|l| a[l] + b[l])
    }
    #[inline(always)]
    fn fmul(self, a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|l| a[l] * b[l])
    }
    #[inline(always)]
    fn fdiv(self, a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|l| a[l] / b[l])
    }
    #[inline(always)]
    fn fgt(self, a: Self::F, b: Self::F) -> Self::U {
        std::array::from_fn(|l| if a[l] > b[l] { u32::MAX } else { 0 })
    }
    #[inline(always)]
    fn fselect(self, mask: Self::U, a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|l| if mask[l] != 0 { a[l] } else { b[l] })
    }
    #[inline(always)]
    fn nearest(self, q: Self::F, max: f32) -> Self::U {
        std::array::from_fn(|l| nearest_one(q[l], max))
    }
}

/// [`Lanes`] in AVX2's 256-bit registers, through `pulp`'s safe wrappers of the
/// intrinsics; only inside code `pulp` compiled for AVX2 (the token proves the CPU has it).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
pub(super) struct Avx2(pub pulp::x86::V3);

#[cfg(target_arch = "x86_64")]
impl Lanes for Avx2 {
    type U = core::arch::x86_64::__m256i;
    type F = core::arch::x86_64::__m256;
    #[inline(always)]
    fn load(self, a: &[u32; LANES]) -> Self::U {
        pulp::bytemuck::cast(*a)
    }
    #[inline(always)]
    fn store(self, v: Self::U) -> [u32; LANES] {
        pulp::bytemuck::cast(v)
    }
    #[inline(always)]
    fn splat(self, v: u32) -> Self::U {
        self.0.avx._mm256_set1_epi32(v as i32)
    }
    #[inline(always)]
    fn eq(self, a: Self::U, b: Self::U) -> Self::U {
        self.0.avx2._mm256_cmpeq_epi32(a, b)
    }
    #[inline(always)]
    fn gt(self, a: Self::U, b: Self::U) -> Self::U {
        // Unsigned as signed: both with the sign bit flipped.
        let sign = self.splat(1 << 31);
        let avx2 = self.0.avx2;
        avx2._mm256_cmpgt_epi32(avx2._mm256_xor_si256(a, sign), avx2._mm256_xor_si256(b, sign))
    }
    #[inline(always)]
    fn sub(self, a: Self::U, b: Self::U) -> Self::U {
        self.0.avx2._mm256_sub_epi32(a, b)
    }
    #[inline(always)]
    fn and(self, a: Self::U, b: Self::U) -> Self::U {
        self.0.avx2._mm256_and_si256(a, b)
    }
    #[inline(always)]
    fn andnot(self, a: Self::U, b: Self::U) -> Self::U {
        self.0.avx2._mm256_andnot_si256(a, b)
    }
    #[inline(always)]
    fn select(self, mask: Self::U, a: Self::U, b: Self::U) -> Self::U {
        self.0.avx2._mm256_blendv_epi8(b, a, mask)
    }
    #[inline(always)]
    fn bits(self, mask: Self::U) -> u32 {
        let avx = self.0.avx;
        avx._mm256_movemask_ps(avx._mm256_castsi256_ps(mask)) as u32
    }
    #[inline(always)]
    fn fload(self, a: &[f32; LANES]) -> Self::F {
        pulp::bytemuck::cast(*a)
    }
    #[inline(always)]
    fn fstore(self, v: Self::F) -> [f32; LANES] {
        pulp::bytemuck::cast(v)
    }
    #[inline(always)]
    fn fsplat(self, v: f32) -> Self::F {
        self.0.avx._mm256_set1_ps(v)
    }
    #[inline(always)]
    fn fadd(self, a: Self::F, b: Self::F) -> Self::F {
        self.0.avx._mm256_add_ps(a, b)
    }
    #[inline(always)]
    fn fmul(self, a: Self::F, b: Self::F) -> Self::F {
        self.0.avx._mm256_mul_ps(a, b)
    }
    #[inline(always)]
    fn fdiv(self, a: Self::F, b: Self::F) -> Self::F {
        self.0.avx._mm256_div_ps(a, b)
    }
    #[inline(always)]
    fn fgt(self, a: Self::F, b: Self::F) -> Self::U {
        // Ordered, non-signalling `>`.
        const GT_OQ: i32 = 0x1e;
        let avx = self.0.avx;
        avx._mm256_castps_si256(avx._mm256_cmp_ps::<GT_OQ>(a, b))
    }
    #[inline(always)]
    fn fselect(self, mask: Self::U, a: Self::F, b: Self::F) -> Self::F {
        let avx = self.0.avx;
        avx._mm256_blendv_ps(b, a, avx._mm256_castsi256_ps(mask))
    }
    #[inline(always)]
    fn nearest(self, q: Self::F, max: f32) -> Self::U {
        // NaN: `max_ps` returns its second operand where either is NaN, so NaN lanes
        // take 0 first, then the clamp's upper bound cannot be NaN.
        const GE_OQ: i32 = 0x1d;
        let avx = self.0.avx;
        let c = avx._mm256_min_ps(avx._mm256_max_ps(q, self.fsplat(0.0)), self.fsplat(max));
        let i = avx._mm256_cvttps_epi32(c);
        let frac = avx._mm256_sub_ps(c, avx._mm256_cvtepi32_ps(i));
        let up = avx._mm256_castps_si256(avx._mm256_cmp_ps::<GE_OQ>(frac, self.fsplat(0.5)));
        // `up` is -1 where the fraction reaches a half.
        self.0.avx2._mm256_sub_epi32(i, up)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Sample;

    /// [`Lanes::nearest`] is `Sample::from_f32_nearest` (through f64) for u8 and u16, in
    /// both instruction sets: every f32 near each half and each integer of the range, the
    /// bounds, below and past them, infinities and NaN.
    #[test]
    fn nearest_equals_the_f64_rounding() {
        let mut qs = vec![f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, 0.0, f32::MAX, f32::MIN, 1e30, -1e-30];
        for k in -4..=(2 * 65_540) {
            let x = k as f32 * 0.5;
            let mut below = x;
            let mut above = x;
            for _ in 0..3 {
                below = below.next_down();
                above = above.next_up();
                qs.extend([below, above]);
            }
            qs.push(x);
        }
        let check = |lanes: &dyn Fn([f32; LANES], f32) -> [u32; LANES]| {
            for chunk in qs.chunks_exact(LANES) {
                let q: [f32; LANES] = chunk.try_into().expect("eight");
                let (r8, r16) = (lanes(q, 255.0), lanes(q, 65535.0));
                for l in 0..LANES {
                    assert_eq!(r8[l], u32::from(u8::from_f32_nearest(q[l])), "u8 of {}", q[l]);
                    assert_eq!(r16[l], u32::from(u16::from_f32_nearest(q[l])), "u16 of {}", q[l]);
                }
            }
        };
        check(&|q, max| Plain.store(Plain.nearest(Plain.fload(&q), max)));
        #[cfg(target_arch = "x86_64")]
        if let Some(v3) = pulp::x86::V3::try_new() {
            let a = Avx2(v3);
            check(&|q, max| a.store(a.nearest(a.fload(&q), max)));
        }
    }
}
