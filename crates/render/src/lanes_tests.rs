//! The eight-lane direct cast against the one-sample loops, bit for bit: over, additive
//! and MIP, compiled for this CPU's best instruction set and for the baseline, rays at
//! random positions and steps (grazing faces, partly outside, runs
//! shorter than eight, steps too long for the lanes), on speckle and on a volume of
//! constant and of extreme values. The ray cache's index leaves filled in lanes against
//! those filled one sample at a time, the same way.

use proptest::prelude::*;

use crate::cache::LeafWriter;
use crate::cast::{cast_pixel, fill_one_by_one, IndexFill, PixelCast, ScalarScene};
use crate::composite::{CompositeMode, EARLY_TERMINATION_ALPHA};
use crate::phantom::speckle_volume;
use crate::scalar::{
    march_all, march_visible, visibility, BlockRanges, FixedRay, Sampler, ScalarTable, Visibility, SKIPPED,
};
use crate::shade::Rgba;
use crate::tf::TransferFunction;

/// The pixel of the one-sample loops (what the direct cast was before the lanes).
fn one_by_one(scene: &ScalarScene<'_>, mode: CompositeMode, ray: &FixedRay, n: u32) -> Rgba {
    if n == 0 {
        return [0.0; 4];
    }
    let s = &scene.sampler;
    match mode {
        CompositeMode::Mip => {
            let mut best = 0;
            march_all(s, ray, 0, n - 1, |_, v| best = best.max(v));
            scene.table.mip(best)
        }
        _ => {
            // Front to back with the transmittance left (`t`), as the direct cast does.
            let (mut acc, mut t) = ([0f32; 4], 1f32);
            let stop = EARLY_TERMINATION_ALPHA as f32;
            march_visible(s, scene.visible, ray, 0, n - 1, |_, v, l| {
                let x = scene.sample(v, l);
                if mode == CompositeMode::Over {
                    for c in 0..4 {
                        acc[c] += t * x[c];
                    }
                    t *= 1.0 - x[3];
                    acc[3] < stop
                } else {
                    for c in 0..4 {
                        acc[c] += x[c];
                    }
                    true
                }
            });
            acc
        }
    }
}

fn tfs() -> [TransferFunction; 3] {
    let ramp = |lo: f32, a: f32| TransferFunction {
        opacity: vec![[0.0, 0.0], [lo, 0.0], [255.0, a]],
        color: vec![[0.0, 0.1, 0.5, 0.9], [255.0, 1.0, 0.8, 0.2]],
        opacity_unit_mm: None,
    };
    // Faint everywhere, a B-mode-like threshold, and nearly opaque (rays stop early).
    [ramp(0.0, 0.1), ramp(40.0, 0.6), ramp(5.0, 1.0)]
}

/// The index leaves of samples `[a, b]` of `ray` written over `old` (`arch`: in lanes,
/// compiled for it; `None`: one sample at a time; `visible`: over / additive, else MIP's
/// every sample), and whether any leaf changed.
fn fill(
    s: &Sampler<'_>,
    visible: Option<&Visibility>,
    ray: &FixedRay,
    (a, b): (u32, u32),
    old: &[u16],
    arch: Option<pulp::Arch>,
) -> (Vec<u16>, bool) {
    let mut leaves = old.to_vec();
    let mut w = LeafWriter::new(&mut leaves, a as usize, SKIPPED);
    match arch {
        Some(arch) => arch.dispatch(IndexFill { s, visible, ray, a, b, w: &mut w }),
        None => fill_one_by_one(s, visible, ray, a, b, &mut w),
    }
    let changed = w.finish(b as usize);
    (leaves, changed)
}

/// Rays from `u0` with step `du`, `n` samples, on `data`: the lanes' pixel equals the
/// one-sample loops' under every transfer function and mode.
fn check(data: &[u8], dims: [usize; 3], u0: [f64; 3], du: [f64; 3], n: u32) -> Result<(), TestCaseError> {
    let sampler = Sampler::new(data, dims).expect("sampler");
    let ranges = BlockRanges::new(data, dims);
    let ray = FixedRay::new(u0, du);
    for tf in tfs() {
        let table = ScalarTable::new(&tf, 0.5, 1.0);
        let visible = visibility(&ranges, &table);
        let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
        for mode in CompositeMode::ALL {
            let (fast, slow) = (cast_pixel(&scene, mode, &ray, n), one_by_one(&scene, mode, &ray, n));
            prop_assert!(fast == slow, "{mode:?} u0 {u0:?} du {du:?} n {n}: {fast:?} != {slow:?}");
            // Compiled for this CPU's best instruction set (as the cast runs) and for the
            // baseline: the same bits.
            let pixel = PixelCast { scene: &scene, mode, ray: &ray, n };
            let (best, base) = (pulp::Arch::new().dispatch(pixel), pulp::Arch::Scalar.dispatch(pixel));
            prop_assert!(best == base && best == fast, "{mode:?} u0 {u0:?} du {du:?} n {n}: {best:?} != {base:?}");
        }
        // The cache's index leaves (over / additive, and MIP's) of the whole ray and of
        // its last two thirds, over leaves that differ and over the leaves the fill
        // writes (nothing changes).
        for (span, vis) in [(0, n - 1), (n / 3, n - 1)].into_iter().flat_map(|s| [(s, Some(&visible)), (s, None)]) {
            let stale = vec![7u16; n as usize];
            let slow = fill(&sampler, vis, &ray, span, &stale, None);
            for old in [&stale, &slow.0] {
                let expected = fill(&sampler, vis, &ray, span, old, None);
                for arch in [pulp::Arch::new(), pulp::Arch::Scalar] {
                    let fast = fill(&sampler, vis, &ray, span, old, Some(arch));
                    let mip = vis.is_none();
                    prop_assert!(
                        fast == expected,
                        "fill {span:?} mip {mip} u0 {u0:?} du {du:?} n {n}: {fast:?} != {expected:?}"
                    );
                }
            }
        }
    }
    Ok(())
}

const DIMS: [usize; 3] = [37, 29, 23];

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn lanes_equal_the_one_sample_loops(
        u0 in prop::array::uniform3(-3.0f64..40.0),
        dir in prop::array::uniform3(-1.0f64..1.0),
        step in prop_oneof![Just(0.5), Just(1.0), 0.01f64..3.0, Just(130.0)],
        n in prop_oneof![1u32..9, 9u32..200],
        seed in 0u64..4,
    ) {
        let len = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt().max(1e-6);
        let du = dir.map(|d| d / len * step);
        check(&speckle_volume(DIMS, seed), DIMS, u0, du, n)?;
    }
}

#[test]
fn lanes_on_extreme_and_flat_volumes() {
    let len = DIMS.iter().product();
    let volumes = [vec![255u8; len], vec![0u8; len], (0..len).map(|i| if i % 2 == 0 { 255 } else { 0 }).collect()];
    for data in &volumes {
        // Along each axis, on voxel centres, through cell corners and along the far faces.
        for (u0, du) in [
            ([0.0, 0.0, 0.0], [0.5, 0.0, 0.0]),
            ([0.0, 0.0, 0.0], [0.0, 0.0, 0.5]),
            ([0.0, 28.0, 22.0], [0.5, 0.0, 0.0]),
            ([36.0, 28.0, 0.0], [0.0, 0.0, 0.25]),
            ([0.1, 0.2, 0.3], [0.7, 0.55, 0.41]),
            ([36.0, 28.0, 22.0], [-0.7, -0.55, -0.41]),
        ] {
            check(data, DIMS, u0, du, 120).expect("lanes equal the one-sample loops");
        }
    }
}
