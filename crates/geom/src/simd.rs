//! The instruction set the SIMD loops of the other crates run on: `pulp`'s runtime choice
//! (AVX-512, AVX2 or the x86-64 baseline), detected once and shared, so that the render
//! lanes and the reconstruction kernel run on the same one and one environment variable
//! (`ECHO3D_SIMD=baseline`, to measure what the dispatch gains) governs both.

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
