//! The eight-lane i32 arithmetic of [`crate::lanes`], per instruction set: [`Wide`]
//! (`wide::i32x8`, whose instructions are chosen when `wide` is compiled: two SSE2 halves
//! on x86-64, whatever the dispatch) and [`Avx2`] (one 256-bit register, through `pulp`'s
//! safe wrappers of the intrinsics), and [`with_lanes`], which picks the one that the
//! code `pulp` dispatched to was compiled for. Both are the same wrapping i32 operations
//! lane by lane: the same bits.

use wide::i32x8;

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
