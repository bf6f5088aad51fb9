//! The instruction set the SIMD loops of the other crates run on: `pulp`'s runtime choice
//! (AVX-512, AVX2 or the x86-64 baseline), detected once and shared, so that the render
//! lanes and the reconstruction kernel run on the same one and one environment variable
//! (`ECHO3D_SIMD=baseline`, to measure what the dispatch gains) governs both; and a safe
//! prefetch hint.

/// The best instruction set this CPU has, or the baseline where `ECHO3D_SIMD=baseline` is
/// set in the environment; detected once. `dispatch` on it runs an operation compiled for it.
pub fn arch() -> pulp::Arch {
    static ARCH: std::sync::OnceLock<pulp::Arch> = std::sync::OnceLock::new();
    *ARCH.get_or_init(|| {
        if std::env::var_os("ECHO3D_SIMD").is_some_and(|v| v == "baseline") {
            pulp::Arch::Scalar
        } else {
            pulp::Arch::new()
        }
    })
}

/// The AVX2 token where [`arch`] stands for AVX2 or AVX-512 (x86-64-v3 or v4), for code
/// that picks its lanes per instruction set inside a dispatch; `None` at the baseline.
#[cfg(target_arch = "x86_64")]
pub fn avx2() -> Option<pulp::x86::V3> {
    match arch() {
        pulp::Arch::V3(v3) => Some(v3),
        pulp::Arch::V4(v4) => Some(*v4),
        _ => None,
    }
}

/// No AVX2 off x86-64.
#[cfg(not(target_arch = "x86_64"))]
pub fn avx2() -> Option<std::convert::Infallible> {
    None
}

/// The instruction set [`arch`] stands for: "avx512" (x86-64-v4), "avx2" (x86-64-v3) or
/// "baseline".
pub fn level() -> &'static str {
    match arch() {
        #[cfg(target_arch = "x86_64")]
        pulp::Arch::V4(_) => "avx512",
        #[cfg(target_arch = "x86_64")]
        pulp::Arch::V3(_) => "avx2",
        _ => "baseline",
    }
}

/// Asks the memory system to bring the cache lines of `items` into the core's L2 cache,
/// without waiting for them (a prefetch hint, `T1`: nothing is read, nothing can fault).
/// For data a loop will read after other work, at addresses the hardware prefetchers
/// cannot guess. L2, not L1: lines brought into L1 ahead of need evict what the work in
/// between reads (the ray cache's trees prefetched into L1 made a W1 update 25 % slower).
/// No effect off x86-64.
#[inline(always)]
pub fn prefetch<T>(items: &[T]) {
    #[cfg(target_arch = "x86_64")]
    if let Some(sse) = pulp::core_arch::x86::Sse::try_new() {
        use std::arch::x86_64::_MM_HINT_T1;
        let (start, bytes) = (items.as_ptr().cast::<i8>(), std::mem::size_of_val(items));
        // One byte every line's length, and the last: every line the slice touches.
        for at in (0..bytes).step_by(64) {
            sse._mm_prefetch::<_MM_HINT_T1>(start.wrapping_add(at));
        }
        if bytes > 0 {
            sse._mm_prefetch::<_MM_HINT_T1>(start.wrapping_add(bytes - 1));
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = items;
}
