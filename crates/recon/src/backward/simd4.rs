//! The four-lane f64 (and f32) arithmetic of the first pass ([`super::lanes`]), per
//! instruction set: [`Wide4`] (`wide::f64x4` / `f32x4`, whose instructions are chosen
//! when `wide` is compiled: two SSE2 halves on x86-64, whatever the dispatch) and
//! [`Avx2x4`] (one 256-bit register, through `pulp`'s safe wrappers of the intrinsics).
//! Both are the same IEEE operations lane by lane (no fused multiply-add; the comparisons
//! ordered), so the same bits. A mask is an f64 vector whose lanes are all ones or zero.

use wide::{f32x4, f64x4};

/// Lanes a vector holds.
pub(super) const LANES: usize = 4;

/// Four f64 and four f32 lanes' arithmetic, as one instruction set does it.
pub(super) trait Lanes4: Copy {
    /// Four f64 lanes (or a mask).
    type D: Copy;
    /// Four f32 lanes.
    type S: Copy;
    /// The lanes of `a`.
    fn load(self, a: [f64; LANES]) -> Self::D;
    /// The lanes as an array.
    fn store(self, v: Self::D) -> [f64; LANES];
    /// The lanes' bits.
    fn bits(self, v: Self::D) -> [u64; LANES];
    /// Every lane `v`.
    fn splat(self, v: f64) -> Self::D;
    /// `a + b`.
    fn add(self, a: Self::D, b: Self::D) -> Self::D;
    /// `a - b`.
    fn sub(self, a: Self::D, b: Self::D) -> Self::D;
    /// `a * b`.
    fn mul(self, a: Self::D, b: Self::D) -> Self::D;
    /// `a / b`.
    fn div(self, a: Self::D, b: Self::D) -> Self::D;
    /// `|a|` (the sign bit cleared).
    fn abs(self, a: Self::D) -> Self::D;
    /// The mask of lanes where `a <= b`.
    fn le(self, a: Self::D, b: Self::D) -> Self::D;
    /// The mask of lanes where `a < b`.
    fn lt(self, a: Self::D, b: Self::D) -> Self::D;
    /// The mask of lanes where `a > b`.
    fn gt(self, a: Self::D, b: Self::D) -> Self::D;
    /// The mask of lanes where `a >= b`.
    fn ge(self, a: Self::D, b: Self::D) -> Self::D;
    /// The mask of lanes where `a == b`.
    fn eq(self, a: Self::D, b: Self::D) -> Self::D;
    /// `a & b`.
    fn and(self, a: Self::D, b: Self::D) -> Self::D;
    /// `a | b`.
    fn or(self, a: Self::D, b: Self::D) -> Self::D;
    /// `!a & b`.
    fn andnot(self, a: Self::D, b: Self::D) -> Self::D;
    /// `a` where `mask` is set, `b` elsewhere.
    fn select(self, mask: Self::D, a: Self::D, b: Self::D) -> Self::D;
    /// Bit `l` set where lane `l` of `mask` is.
    fn bitmask(self, mask: Self::D) -> u32;
    /// Each lane rounded to f32 (`as f32`).
    fn narrow(self, v: Self::D) -> Self::S;
    /// Each lane widened to f64 (exact).
    fn widen(self, v: Self::S) -> Self::D;
    /// The lanes of `a`.
    fn sload(self, a: [f32; LANES]) -> Self::S;
    /// The lanes as an array.
    fn sstore(self, v: Self::S) -> [f32; LANES];
    /// Every lane `v`.
    fn ssplat(self, v: f32) -> Self::S;
    /// `a + b`.
    fn sadd(self, a: Self::S, b: Self::S) -> Self::S;
    /// `a - b`.
    fn ssub(self, a: Self::S, b: Self::S) -> Self::S;
    /// `a * b`.
    fn smul(self, a: Self::S, b: Self::S) -> Self::S;
    /// Each lane's two bytes (`b0 | b1 << 8`) as f32: `[b0, b1]` of every lane.
    fn bytes(self, pairs: [u32; LANES]) -> [Self::S; 2];
}

/// [`Lanes4`] in `wide`'s vectors: every instruction set.
#[derive(Clone, Copy)]
pub(super) struct Wide4;

impl Lanes4 for Wide4 {
    type D = f64x4;
    type S = f32x4;
    #[inline(always)]
    fn load(self, a: [f64; LANES]) -> f64x4 {
        f64x4::from(a)
    }
    #[inline(always)]
    fn store(self, v: f64x4) -> [f64; LANES] {
        v.to_array()
    }
    #[inline(always)]
    fn bits(self, v: f64x4) -> [u64; LANES] {
        v.to_bits().to_array()
    }
    #[inline(always)]
    fn splat(self, v: f64) -> f64x4 {
        f64x4::splat(v)
    }
    #[inline(always)]
    fn add(self, a: f64x4, b: f64x4) -> f64x4 {
        a + b
    }
    #[inline(always)]
    fn sub(self, a: f64x4, b: f64x4) -> f64x4 {
        a - b
    }
    #[inline(always)]
    fn mul(self, a: f64x4, b: f64x4) -> f64x4 {
        a * b
    }
    #[inline(always)]
    fn div(self, a: f64x4, b: f64x4) -> f64x4 {
        a / b
    }
    #[inline(always)]
    fn abs(self, a: f64x4) -> f64x4 {
        a.abs()
    }
    #[inline(always)]
    fn le(self, a: f64x4, b: f64x4) -> f64x4 {
        a.simd_le(b)
    }
    #[inline(always)]
    fn lt(self, a: f64x4, b: f64x4) -> f64x4 {
        a.simd_lt(b)
    }
    #[inline(always)]
    fn gt(self, a: f64x4, b: f64x4) -> f64x4 {
        a.simd_gt(b)
    }
    #[inline(always)]
    fn ge(self, a: f64x4, b: f64x4) -> f64x4 {
        a.simd_ge(b)
    }
    #[inline(always)]
    fn eq(self, a: f64x4, b: f64x4) -> f64x4 {
        a.simd_eq(b)
    }
    #[inline(always)]
    fn and(self, a: f64x4, b: f64x4) -> f64x4 {
        a & b
    }
    #[inline(always)]
    fn or(self, a: f64x4, b: f64x4) -> f64x4 {
        a | b
    }
    #[inline(always)]
    fn andnot(self, a: f64x4, b: f64x4) -> f64x4 {
        !a & b
    }
    #[inline(always)]
    fn select(self, mask: f64x4, a: f64x4, b: f64x4) -> f64x4 {
        mask.select(a, b)
    }
    #[inline(always)]
    fn bitmask(self, mask: f64x4) -> u32 {
        mask.to_bitmask()
    }
    #[inline(always)]
    fn narrow(self, v: f64x4) -> f32x4 {
        f32x4::from(v.to_array().map(|v| v as f32))
    }
    #[inline(always)]
    fn widen(self, v: f32x4) -> f64x4 {
        f64x4::from(v.to_array().map(f64::from))
    }
    #[inline(always)]
    fn sload(self, a: [f32; LANES]) -> f32x4 {
        f32x4::from(a)
    }
    #[inline(always)]
    fn sstore(self, v: f32x4) -> [f32; LANES] {
        v.to_array()
    }
    #[inline(always)]
    fn ssplat(self, v: f32) -> f32x4 {
        f32x4::splat(v)
    }
    #[inline(always)]
    fn sadd(self, a: f32x4, b: f32x4) -> f32x4 {
        a + b
    }
    #[inline(always)]
    fn ssub(self, a: f32x4, b: f32x4) -> f32x4 {
        a - b
    }
    #[inline(always)]
    fn smul(self, a: f32x4, b: f32x4) -> f32x4 {
        a * b
    }
    #[inline(always)]
    fn bytes(self, pairs: [u32; LANES]) -> [f32x4; 2] {
        [0, 8].map(|shift| f32x4::from(pairs.map(|p| ((p >> shift) & 0xff) as f32)))
    }
}

/// [`Lanes4`] in AVX's 256-bit registers (f64) and SSE's 128-bit ones (f32), through
/// `pulp`'s safe wrappers; only inside code `pulp` compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
pub(super) struct Avx2x4(pub pulp::x86::V3);

/// `_mm256_cmp_pd`'s ordered, non-signalling predicates.
#[cfg(target_arch = "x86_64")]
mod cmp {
    pub const EQ_OQ: i32 = 0x00;
    pub const LT_OQ: i32 = 0x11;
    pub const LE_OQ: i32 = 0x12;
    pub const GE_OQ: i32 = 0x1d;
    pub const GT_OQ: i32 = 0x1e;
}

#[cfg(target_arch = "x86_64")]
impl Lanes4 for Avx2x4 {
    type D = core::arch::x86_64::__m256d;
    type S = core::arch::x86_64::__m128;
    #[inline(always)]
    fn load(self, a: [f64; LANES]) -> Self::D {
        pulp::bytemuck::cast(a)
    }
    #[inline(always)]
    fn store(self, v: Self::D) -> [f64; LANES] {
        pulp::bytemuck::cast(v)
    }
    #[inline(always)]
    fn bits(self, v: Self::D) -> [u64; LANES] {
        pulp::bytemuck::cast(v)
    }
    #[inline(always)]
    fn splat(self, v: f64) -> Self::D {
        self.0.avx._mm256_set1_pd(v)
    }
    #[inline(always)]
    fn add(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_add_pd(a, b)
    }
    #[inline(always)]
    fn sub(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_sub_pd(a, b)
    }
    #[inline(always)]
    fn mul(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_mul_pd(a, b)
    }
    #[inline(always)]
    fn div(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_div_pd(a, b)
    }
    #[inline(always)]
    fn abs(self, a: Self::D) -> Self::D {
        self.0.avx._mm256_andnot_pd(self.splat(-0.0), a)
    }
    #[inline(always)]
    fn le(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_cmp_pd::<{ cmp::LE_OQ }>(a, b)
    }
    #[inline(always)]
    fn lt(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_cmp_pd::<{ cmp::LT_OQ }>(a, b)
    }
    #[inline(always)]
    fn gt(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_cmp_pd::<{ cmp::GT_OQ }>(a, b)
    }
    #[inline(always)]
    fn ge(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_cmp_pd::<{ cmp::GE_OQ }>(a, b)
    }
    #[inline(always)]
    fn eq(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_cmp_pd::<{ cmp::EQ_OQ }>(a, b)
    }
    #[inline(always)]
    fn and(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_and_pd(a, b)
    }
    #[inline(always)]
    fn or(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_or_pd(a, b)
    }
    #[inline(always)]
    fn andnot(self, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_andnot_pd(a, b)
    }
    #[inline(always)]
    fn select(self, mask: Self::D, a: Self::D, b: Self::D) -> Self::D {
        self.0.avx._mm256_blendv_pd(b, a, mask)
    }
    #[inline(always)]
    fn bitmask(self, mask: Self::D) -> u32 {
        self.0.avx._mm256_movemask_pd(mask) as u32
    }
    #[inline(always)]
    fn narrow(self, v: Self::D) -> Self::S {
        // Rounded to nearest (the default mode), as `as f32`.
        self.0.avx._mm256_cvtpd_ps(v)
    }
    #[inline(always)]
    fn widen(self, v: Self::S) -> Self::D {
        self.0.avx._mm256_cvtps_pd(v)
    }
    #[inline(always)]
    fn sload(self, a: [f32; LANES]) -> Self::S {
        pulp::bytemuck::cast(a)
    }
    #[inline(always)]
    fn sstore(self, v: Self::S) -> [f32; LANES] {
        pulp::bytemuck::cast(v)
    }
    #[inline(always)]
    fn ssplat(self, v: f32) -> Self::S {
        self.0.sse._mm_set1_ps(v)
    }
    #[inline(always)]
    fn sadd(self, a: Self::S, b: Self::S) -> Self::S {
        self.0.sse._mm_add_ps(a, b)
    }
    #[inline(always)]
    fn ssub(self, a: Self::S, b: Self::S) -> Self::S {
        self.0.sse._mm_sub_ps(a, b)
    }
    #[inline(always)]
    fn smul(self, a: Self::S, b: Self::S) -> Self::S {
        self.0.sse._mm_mul_ps(a, b)
    }
    #[inline(always)]
    fn bytes(self, pairs: [u32; LANES]) -> [Self::S; 2] {
        let sse2 = self.0.sse2;
        let v: core::arch::x86_64::__m128i = pulp::bytemuck::cast(pairs);
        let low = sse2._mm_set1_epi32(0xff);
        [
            sse2._mm_cvtepi32_ps(sse2._mm_and_si128(v, low)),
            sse2._mm_cvtepi32_ps(sse2._mm_and_si128(sse2._mm_srli_epi32::<8>(v), low)),
        ]
    }
}
