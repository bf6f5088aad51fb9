//! The eight-lane i32 arithmetic of [`crate::lanes`], per instruction set: [`Wide`]
//! (`wide::i32x8`, whose instructions are chosen when `wide` is compiled: two SSE2 halves
//! on x86-64, whatever the dispatch) and [`Avx2`] (one 256-bit register, through `pulp`'s
//! safe wrappers of the intrinsics), and [`with_lanes`], which picks the one that the
//! code `pulp` dispatched to was compiled for. Both are the same wrapping i32 operations
//! lane by lane, and the same IEEE f32 operations (no fused multiply-add) for the packets'
//! compositing ([`crate::cast`]): the same bits.

use wide::i32x8;

use crate::scalar::PADDED_LEN;
use crate::shade::Rgba;

/// Lanes a vector holds: the samples a run of [`crate::lanes`] computes at once.
pub(crate) const LANES: usize = 8;

/// Eight i32 lanes' arithmetic, as one instruction set does it.
pub(crate) trait Lanes: Copy {
    /// Eight i32 lanes.
    type V: Copy;
    /// Every lane `v`.
    fn splat(self, v: i32) -> Self::V;
    /// The lanes of `a`.
    fn load(self, a: [i32; LANES]) -> Self::V;
    /// The lanes as an array.
    fn store(self, v: Self::V) -> [i32; LANES];
    /// `a + b` (wrapping).
    fn add(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a - b` (wrapping).
    fn sub(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a * b` (the low 32 bits).
    fn mul(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a & b`.
    fn and(self, a: Self::V, b: Self::V) -> Self::V;
    /// The smaller of `a` and `b`.
    fn min(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a >> N` (arithmetic).
    fn shr<const N: i32>(self, a: Self::V) -> Self::V;
    /// `a << N`.
    fn shl<const N: i32>(self, a: Self::V) -> Self::V;
    /// `a | b`.
    fn or(self, a: Self::V, b: Self::V) -> Self::V;
    /// `!a & b`.
    fn andnot(self, a: Self::V, b: Self::V) -> Self::V;
    /// All ones in the lanes where `a > b`, zero elsewhere.
    fn gt(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a` in the lanes where `mask` (all ones or zero per lane) is set, `b` elsewhere.
    fn select(self, mask: Self::V, a: Self::V, b: Self::V) -> Self::V;
    /// True when no lane of `mask` is set.
    fn none(self, mask: Self::V) -> bool;
    /// Each lane's two i16 halves times those of `b`, summed: `a.lo * b.lo + a.hi * b.hi`.
    fn madd16(self, a: Self::V, b: Self::V) -> Self::V;
    /// Each lane's two low bytes moved to the low bytes of its i16 halves (`b0 | b1 << 16`);
    /// its two high bytes dropped.
    fn spread_bytes(self, a: Self::V) -> Self::V;

    /// Eight f32 lanes.
    type F: Copy;
    /// Every lane `v`.
    fn fsplat(self, v: f32) -> Self::F;
    /// The lanes as an array.
    fn fstore(self, v: Self::F) -> [f32; LANES];
    /// The lanes of `a`.
    fn fload(self, a: [f32; LANES]) -> Self::F;
    /// `a + b`.
    fn fadd(self, a: Self::F, b: Self::F) -> Self::F;
    /// `a - b`.
    fn fsub(self, a: Self::F, b: Self::F) -> Self::F;
    /// `a * b` (rounded once: never fused with an add).
    fn fmul(self, a: Self::F, b: Self::F) -> Self::F;
    /// All ones in the lanes where `a >= b`, as i32 lanes.
    fn fge(self, a: Self::F, b: Self::F) -> Self::V;
    /// The red, green, blue and opacity of `table[index & (PADDED_LEN - 1)]` of each lane.
    fn entries(self, table: &[Rgba; PADDED_LEN], index: Self::V) -> [Self::F; 4];
}

/// [`Lanes`] in `wide::i32x8`: every instruction set.
#[derive(Clone, Copy)]
pub(crate) struct Wide;

impl Lanes for Wide {
    type V = i32x8;
    #[inline(always)]
    fn splat(self, v: i32) -> i32x8 {
        i32x8::splat(v)
    }
    #[inline(always)]
    fn load(self, a: [i32; LANES]) -> i32x8 {
        i32x8::from_array(a)
    }
    #[inline(always)]
    fn store(self, v: i32x8) -> [i32; LANES] {
        v.to_array()
    }
    #[inline(always)]
    fn add(self, a: i32x8, b: i32x8) -> i32x8 {
        a + b
    }
    #[inline(always)]
    fn sub(self, a: i32x8, b: i32x8) -> i32x8 {
        a - b
    }
    #[inline(always)]
    fn mul(self, a: i32x8, b: i32x8) -> i32x8 {
        a * b
    }
    #[inline(always)]
    fn and(self, a: i32x8, b: i32x8) -> i32x8 {
        a & b
    }
    #[inline(always)]
    fn min(self, a: i32x8, b: i32x8) -> i32x8 {
        a.min(b)
    }
    #[inline(always)]
    fn shr<const N: i32>(self, a: i32x8) -> i32x8 {
        a >> N
    }
    #[inline(always)]
    fn shl<const N: i32>(self, a: i32x8) -> i32x8 {
        a << N
    }
    #[inline(always)]
    fn or(self, a: i32x8, b: i32x8) -> i32x8 {
        a | b
    }
    #[inline(always)]
    fn andnot(self, a: i32x8, b: i32x8) -> i32x8 {
        !a & b
    }
    #[inline(always)]
    fn gt(self, a: i32x8, b: i32x8) -> i32x8 {
        a.simd_gt(b)
    }
    #[inline(always)]
    fn select(self, mask: i32x8, a: i32x8, b: i32x8) -> i32x8 {
        mask.select(a, b)
    }
    #[inline(always)]
    fn none(self, mask: i32x8) -> bool {
        mask.none()
    }
    #[inline(always)]
    fn madd16(self, a: i32x8, b: i32x8) -> i32x8 {
        let (a, b) = (a.to_array(), b.to_array());
        let half = |v: i32, h: u32| i32::from((v >> (16 * h)) as i16);
        i32x8::from_array(std::array::from_fn(|j| {
            // Wrapping, as the instruction: only (-2^15)^2 * 2 overflows.
            (half(a[j], 0) * half(b[j], 0)).wrapping_add(half(a[j], 1) * half(b[j], 1))
        }))
    }
    #[inline(always)]
    fn spread_bytes(self, a: i32x8) -> i32x8 {
        (a & i32x8::splat(0xff)) | ((a & i32x8::splat(0xff00)) << 8)
    }

    type F = [f32; LANES];
    #[inline(always)]
    fn fsplat(self, v: f32) -> Self::F {
        [v; LANES]
    }
    #[inline(always)]
    fn fstore(self, v: Self::F) -> [f32; LANES] {
        v
    }
    #[inline(always)]
    fn fload(self, a: [f32; LANES]) -> Self::F {
        a
    }
    #[inline(always)]
    fn fadd(self, a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|j| a[j] + b[j])
    }
    #[inline(always)]
    fn fsub(self, a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|j| a[j] - b[j])
    }
    #[inline(always)]
    fn fmul(self, a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|j| a[j] * b[j])
    }
    #[inline(always)]
    fn fge(self, a: Self::F, b: Self::F) -> i32x8 {
        i32x8::from_array(std::array::from_fn(|j| -i32::from(a[j] >= b[j])))
    }
    #[inline(always)]
    fn entries(self, table: &[Rgba; PADDED_LEN], index: i32x8) -> [Self::F; 4] {
        let index = index.to_array();
        let e: [Rgba; LANES] = std::array::from_fn(|j| table[index[j] as usize & (PADDED_LEN - 1)]);
        std::array::from_fn(|c| std::array::from_fn(|j| e[j][c]))
    }
}

/// [`Lanes`] in AVX2's 256-bit registers, through `pulp`'s safe wrappers of the
/// intrinsics; only inside code `pulp` compiled for AVX2 (the token proves the CPU has it).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
pub(crate) struct Avx2(pub pulp::x86::V3);

#[cfg(target_arch = "x86_64")]
impl Lanes for Avx2 {
    type V = core::arch::x86_64::__m256i;
    #[inline(always)]
    fn splat(self, v: i32) -> Self::V {
        self.0.avx._mm256_set1_epi32(v)
    }
    #[inline(always)]
    fn load(self, a: [i32; LANES]) -> Self::V {
        pulp::bytemuck::cast(a)
    }
    #[inline(always)]
    fn store(self, v: Self::V) -> [i32; LANES] {
        pulp::bytemuck::cast(v)
    }
    #[inline(always)]
    fn add(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_add_epi32(a, b)
    }
    #[inline(always)]
    fn sub(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_sub_epi32(a, b)
    }
    #[inline(always)]
    fn mul(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_mullo_epi32(a, b)
    }
    #[inline(always)]
    fn and(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_and_si256(a, b)
    }
    #[inline(always)]
    fn min(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_min_epi32(a, b)
    }
    #[inline(always)]
    fn shr<const N: i32>(self, a: Self::V) -> Self::V {
        self.0.avx2._mm256_srai_epi32::<N>(a)
    }
    #[inline(always)]
    fn shl<const N: i32>(self, a: Self::V) -> Self::V {
        self.0.avx2._mm256_slli_epi32::<N>(a)
    }
    #[inline(always)]
    fn or(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_or_si256(a, b)
    }
    #[inline(always)]
    fn andnot(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_andnot_si256(a, b)
    }
    #[inline(always)]
    fn gt(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_cmpgt_epi32(a, b)
    }
    #[inline(always)]
    fn select(self, mask: Self::V, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_blendv_epi8(b, a, mask)
    }
    #[inline(always)]
    fn none(self, mask: Self::V) -> bool {
        self.0.avx._mm256_testz_si256(mask, mask) != 0
    }
    #[inline(always)]
    fn madd16(self, a: Self::V, b: Self::V) -> Self::V {
        self.0.avx2._mm256_madd_epi16(a, b)
    }
    #[inline(always)]
    fn spread_bytes(self, a: Self::V) -> Self::V {
        // Per i32 lane, bytes [0, 1, 2, 3] -> [0, zero, 1, zero] (Z: a zero byte); the
        // shuffle indexes within each 128-bit half, so both halves take the same control.
        const Z: u8 = 0x80;
        const HALF: [u8; 16] = [0, Z, 1, Z, 4, Z, 5, Z, 8, Z, 9, Z, 12, Z, 13, Z];
        let control: [[u8; 16]; 2] = [HALF, HALF];
        self.0.avx2._mm256_shuffle_epi8(a, pulp::bytemuck::cast(control))
    }

    type F = core::arch::x86_64::__m256;
    #[inline(always)]
    fn fsplat(self, v: f32) -> Self::F {
        self.0.avx._mm256_set1_ps(v)
    }
    #[inline(always)]
    fn fstore(self, v: Self::F) -> [f32; LANES] {
        pulp::bytemuck::cast(v)
    }
    #[inline(always)]
    fn fload(self, a: [f32; LANES]) -> Self::F {
        pulp::bytemuck::cast(a)
    }
    #[inline(always)]
    fn fadd(self, a: Self::F, b: Self::F) -> Self::F {
        self.0.avx._mm256_add_ps(a, b)
    }
    #[inline(always)]
    fn fsub(self, a: Self::F, b: Self::F) -> Self::F {
        self.0.avx._mm256_sub_ps(a, b)
    }
    #[inline(always)]
    fn fmul(self, a: Self::F, b: Self::F) -> Self::F {
        self.0.avx._mm256_mul_ps(a, b)
    }
    #[inline(always)]
    fn fge(self, a: Self::F, b: Self::F) -> Self::V {
        // Ordered, non-signalling `>=`.
        const GE_OQ: i32 = 0x1d;
        self.0.avx._mm256_castps_si256(self.0.avx._mm256_cmp_ps::<GE_OQ>(a, b))
    }
    #[inline(always)]
    fn entries(self, table: &[Rgba; PADDED_LEN], index: Self::V) -> [Self::F; 4] {
        let avx = self.0.avx;
        let index: [i32; LANES] = pulp::bytemuck::cast(index);
        let e = |j: usize| -> core::arch::x86_64::__m128 {
            pulp::bytemuck::cast(table[index[j] as usize & (PADDED_LEN - 1)])
        };
        // Lanes j and j + 4 in one register, then a 4 x 4 transpose in each half.
        let pair = |j: usize| avx._mm256_set_m128(e(j + 4), e(j));
        let (a, b, c, d) = (pair(0), pair(1), pair(2), pair(3));
        let (ab_lo, ab_hi) = (avx._mm256_unpacklo_ps(a, b), avx._mm256_unpackhi_ps(a, b));
        let (cd_lo, cd_hi) = (avx._mm256_unpacklo_ps(c, d), avx._mm256_unpackhi_ps(c, d));
        [
            avx._mm256_shuffle_ps::<0x44>(ab_lo, cd_lo),
            avx._mm256_shuffle_ps::<0xee>(ab_lo, cd_lo),
            avx._mm256_shuffle_ps::<0x44>(ab_hi, cd_hi),
            avx._mm256_shuffle_ps::<0xee>(ab_hi, cd_hi),
        ]
    }
}

/// Runs `f` with the [`Lanes`] of the instruction set `simd` stands for: [`Avx2`] where
/// `pulp` dispatched to AVX2 or AVX-512, [`Wide`] elsewhere (decided when `f` is
/// compiled for `S`, not per call).
#[inline(always)]
pub(crate) fn with_lanes<S: pulp::Simd, R>(simd: S, f: impl LanesFn<R>) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        let any: &dyn std::any::Any = &simd;
        if let Some(v3) = any.downcast_ref::<pulp::x86::V3>() {
            return f.call(Avx2(*v3));
        }
        if let Some(v4) = any.downcast_ref::<pulp::x86::V4>() {
            return f.call(Avx2(**v4));
        }
    }
    let _ = simd;
    f.call(Wide)
}

/// A computation generic over the [`Lanes`] it runs on (what [`with_lanes`] calls).
pub(crate) trait LanesFn<R> {
    /// Runs on `lanes`.
    fn call<O: Lanes>(self, lanes: O) -> R;
}
