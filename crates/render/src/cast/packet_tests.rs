//! Packets against the cast of one ray, bit for bit: eight neighbouring rays (random
//! origins and directions, partly outside the volume, grazing its faces, steps too long
//! for the lanes, rays of no samples, fewer than eight rays), under
//! faint, B-mode-like and nearly opaque transfer functions, over, additive and MIP,
//! compiled for this CPU's best instruction set and for the baseline; and on volumes of
//! constant and extreme values.

use proptest::prelude::*;

use super::{packets_pay, PacketCast};
use crate::cast::{cast_pixel, ScalarScene};
use crate::composite::CompositeMode;
use crate::lanes::LANES;
use crate::phantom::speckle_volume;
use crate::scalar::{visibility, BlockRanges, FixedRay, Sampler, ScalarTable};
use crate::tf::TransferFunction;

const DIMS: [usize; 3] = [37, 29, 23];

fn tfs() -> [TransferFunction; 4] {
    let ramp = |lo: f32, a: f32| TransferFunction {
        opacity: vec![[0.0, 0.0], [lo, 0.0], [255.0, a]],
        color: vec![[0.0, 0.1, 0.5, 0.9], [255.0, 1.0, 0.8, 0.2]],
        opacity_unit_mm: None,
    };
    // Visible from value 0 (a lane outside its span must read nothing), a B-mode-like
    // threshold (hidden blocks the packet computes), faint everywhere, and nearly opaque
    // (lanes stop at different samples, with some transmittance left: what a sample past
    // the stop would add shows).
    let from_zero = TransferFunction { opacity: vec![[0.0, 0.05], [255.0, 0.3]], ..ramp(0.0, 0.1) };
    [from_zero, ramp(40.0, 0.6), ramp(0.0, 0.1), ramp(5.0, 0.9)]
}

/// Sample counts as a render gives them (the samples up to where the ray leaves the
/// volume; `extra[j]` more, up to 3, or, past 3, `extra[j]` itself: a count the lanes
/// cannot take, cast on its own), for rays that start inside or just outside.
fn counts(data: &[u8], rays: &[FixedRay; LANES], extra: &[u32; LANES]) -> [u32; LANES] {
    let s = Sampler::new(data, DIMS).expect("sampler");
    std::array::from_fn(|j| {
        if extra[j] > 3 {
            return extra[j];
        }
        let Some(first) = (0..4).find(|&k| s.inside(&rays[j], k, k)) else { return extra[j] };
        let last = (first..2000).take_while(|&k| s.inside(&rays[j], k, k)).last().unwrap_or(first);
        last + 1 + extra[j]
    })
}

/// The packet of `rays` (`n` samples each, the first `m` used) equals each ray cast on
/// its own, in both modes, under every transfer function, on both instruction sets.
fn check(data: &[u8], rays: &[FixedRay; LANES], n: &[u32; LANES], m: usize) -> Result<(), TestCaseError> {
    let sampler = Sampler::new(data, DIMS).expect("sampler");
    let ranges = BlockRanges::new(data, DIMS);
    for tf in tfs() {
        let table = ScalarTable::new(&tf, 0.5, 1.0);
        let visible = visibility(&ranges, &table);
        let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
        for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
            let packet = PacketCast { scene: &scene, mode, rays, n, m };
            let (best, base) = (pulp::Arch::new().dispatch(packet), pulp::Arch::Scalar.dispatch(packet));
            prop_assert!(best == base, "{mode:?}: {best:?} != {base:?} (best instruction set, baseline)");
            for j in 0..m {
                let one = cast_pixel(&scene, mode, &rays[j], n[j]);
                prop_assert!(best[j] == one, "{mode:?} lane {j} n {}: {:?} != {one:?} ({:?})", n[j], best[j], rays[j]);
            }
        }
    }
    Ok(())
}

/// Eight rays from `u0` (lane j shifted by `j * lane_du` in voxels) along `du` (lane j
/// tilted by `j * tilt`).
fn neighbours(u0: [f64; 3], du: [f64; 3], lane_du: [f64; 3], tilt: [f64; 3]) -> [FixedRay; LANES] {
    std::array::from_fn(|j| {
        let j = j as f64;
        FixedRay::new(
            [u0[0] + j * lane_du[0], u0[1] + j * lane_du[1], u0[2] + j * lane_du[2]],
            [du[0] + j * tilt[0], du[1] + j * tilt[1], du[2] + j * tilt[2]],
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 192, ..ProptestConfig::default() })]

    #[test]
    fn packets_equal_rays_cast_on_their_own(
        u0 in prop::array::uniform3(-3.0f64..40.0),
        dir in prop::array::uniform3(-1.0f64..1.0),
        step in prop_oneof![Just(0.5), Just(1.0), 0.01f64..3.0, Just(130.0)],
        lane_du in prop::array::uniform3(-1.5f64..1.5),
        tilt in prop::array::uniform3(-0.02f64..0.02),
        extra in prop::array::uniform8(prop_oneof![4 => 0u32..4, 1 => Just(0u32), 1 => 4u32..200]),
        m in 1usize..=LANES,
        seed in 0u64..4,
    ) {
        let len = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt().max(1e-6);
        let du = dir.map(|d| d / len * step);
        let (data, rays) = (speckle_volume(DIMS, seed), neighbours(u0, du, lane_du, tilt));
        check(&data, &rays, &counts(&data, &rays, &extra), m)?;
    }
}

#[test]
fn packets_on_extreme_and_flat_volumes() {
    let len = DIMS.iter().product();
    let volumes = [vec![255u8; len], vec![0u8; len], (0..len).map(|i| if i % 2 == 0 { 255 } else { 0 }).collect()];
    for data in &volumes {
        // Along each axis, on voxel centres, through cell corners and along the far faces;
        // neighbours a voxel apart across the ray.
        for (u0, du, lane_du) in [
            ([0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 1.0, 0.0]),
            ([0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [1.0, 0.0, 0.0]),
            ([0.0, 28.0, 22.0], [0.5, 0.0, 0.0], [0.0, -1.0, 0.0]),
            ([36.0, 28.0, 0.0], [0.0, 0.0, 0.25], [-1.0, 0.0, 0.0]),
            ([0.1, 0.2, 0.3], [0.7, 0.55, 0.41], [0.5, 0.0, 0.5]),
            ([36.0, 28.0, 22.0], [-0.7, -0.55, -0.41], [-0.5, -0.5, 0.0]),
        ] {
            let rays = neighbours(u0, du, lane_du, [0.0; 3]);
            let n = counts(data, &rays, &[0, 1, 2, 3, 0, 1, 2, 3]);
            check(data, &rays, &n, LANES).expect("packets equal rays cast on their own");
        }
    }
}

#[test]
fn packets_are_chosen_where_blocks_are_seldom_hidden() {
    let data = speckle_volume(DIMS, 1);
    let sampler = Sampler::new(&data, DIMS).expect("sampler");
    let ranges = BlockRanges::new(&data, DIMS);
    let [_, bmode, faint, _] = tfs();
    for (tf, expected) in [(faint, true), (bmode, false)] {
        let table = ScalarTable::new(&tf, 0.5, 1.0);
        let visible = visibility(&ranges, &table);
        let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
        for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
            assert_eq!(packets_pay(&scene, mode), expected, "{mode:?}");
        }
        // MIP is not shaded: its packets do not depend on the shading.
        let codes = vec![0u16; data.len()];
        let pt = crate::normals::PhongTable { factors: Vec::new(), material: Default::default(), light: [0.0; 3] };
        let phong = ScalarScene { phong: Some((&codes, &pt)), ..scene };
        assert!(!packets_pay(&phong, CompositeMode::Over));
        assert_eq!(packets_pay(&phong, CompositeMode::Mip), expected);
    }
}

/// The counts of samples a cast computes: in packets every sample of every span (additive
/// under the transfer function visible from 0, and MIP, which in packets steps over
/// nothing), where MIP's rays cast on their own (under the B-mode function, whose blocks
/// are mostly hidden) step over the blocks that cannot raise their maximum.
#[test]
fn packets_count_the_samples_they_compute() {
    use crate::camera::Camera;
    use crate::cast::count_samples;
    use crate::spans::RaySpans;
    use geom::{Grid, Vec3};

    let data = speckle_volume(DIMS, 3);
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), DIMS).expect("grid");
    let sampler = Sampler::new(&data, DIMS).expect("sampler");
    let ranges = BlockRanges::new(&data, DIMS);
    let spans = RaySpans::new(&Camera::framing(&grid.bounds(), 29, 23), &grid.bounds(), 0.5);
    let [from_zero, bmode, ..] = tfs();
    let count = |tf: &TransferFunction, mode| {
        let table = ScalarTable::new(tf, 0.5, 1.0);
        let visible = visibility(&ranges, &table);
        let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
        (packets_pay(&scene, mode), count_samples(&scene, &spans, &grid, mode))
    };
    let (packets, (in_box, taken)) = count(&from_zero, CompositeMode::Additive);
    assert!(packets && in_box > 0);
    assert_eq!(taken, in_box, "additive packets compute every sample");
    let (packets, (_, in_packets)) = count(&from_zero, CompositeMode::Mip);
    let (one_by_one, (_, on_their_own)) = count(&bmode, CompositeMode::Mip);
    assert!(packets && !one_by_one);
    assert_eq!(in_packets, in_box, "MIP packets compute every sample");
    assert!(on_their_own < in_box, "MIP rays on their own step over samples: {on_their_own} of {in_box}");
}

/// A whole image cast in packets (a width and height that leave tiles of fewer than eight
/// rays at the edges) equals every pixel cast on its own.
#[test]
fn an_image_in_packets_equals_its_pixels_cast_on_their_own() {
    use crate::camera::Camera;
    use crate::cast::{cast_image, fixed_ray_with};
    use crate::spans::RaySpans;
    use geom::{Grid, Vec3};

    let data = speckle_volume(DIMS, 2);
    let grid = Grid::new(Vec3::new(-3.0, 1.0, 2.0), Vec3::new(0.9, 1.1, 1.0), DIMS).expect("grid");
    let sampler = Sampler::new(&data, DIMS).expect("sampler");
    let ranges = BlockRanges::new(&data, DIMS);
    let (w, h) = (37, 29);
    for tf in [tfs()[0].clone(), tfs()[2].clone()] {
        let table = ScalarTable::new(&tf, 0.5, 1.0);
        let visible = visibility(&ranges, &table);
        let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
        for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
            assert!(packets_pay(&scene, mode));
            let spans = RaySpans::new(&Camera::framing(&grid.bounds(), w, h), &grid.bounds(), 0.5);
            let image = cast_image(&scene, &spans, &grid, mode, None, None).expect("not cancelled");
            let s = grid.spacing_mm;
            let inv_s = [1.0 / s.x, 1.0 / s.y, 1.0 / s.z];
            for p in 0..w * h {
                let ray = fixed_ray_with(&spans, p, grid.origin_mm, inv_s);
                let one = cast_pixel(&scene, mode, &ray, spans.count[p]);
                assert!(image[p] == one, "{mode:?} pixel {p}: {:?} != {one:?}", image[p]);
            }
        }
    }
}
