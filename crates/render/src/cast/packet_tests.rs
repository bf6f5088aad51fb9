//! Packets against the cast of one ray, bit for bit: eight neighbouring rays (random
//! origins and directions, partly outside the volume, grazing its faces, steps too long
//! for the lanes, rays of no samples, fewer than eight rays), under
//! faint, B-mode-like and nearly opaque transfer functions, over, additive and MIP,
//! compiled for this CPU's best instruction set and for the baseline; and on volumes of
//! constant and extreme values.

use proptest::prelude::*;

use super::{packets_pay, MipBound, PacketCast, PacketMode};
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
        let bound = MipBound::new(&ranges);
        let hows = [
            (CompositeMode::Over, None),
            (CompositeMode::Additive, None),
            (CompositeMode::Mip, None),
            (CompositeMode::Mip, Some(&bound)),
        ];
        for (mode, mip_bound) in hows {
            let how = PacketMode { mode, mip_bound };
            let packet = PacketCast { scene: &scene, how, rays, n, m };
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

/// The counts of samples a cast computes: in packets, every sample of every lane's span up
/// to the packet's last step (additive under the transfer function visible from 0: every
/// sample; over under the nearly opaque one: more than the rays cast on their own take,
/// which stop at their own opacity), and MIP packets leap over samples.
#[test]
fn packets_count_the_samples_they_compute() {
    use crate::camera::Camera;
    use crate::cast::{cast_pixel_counted, count_samples, fixed_ray_with};
    use crate::lanes::Wide;
    use crate::spans::RaySpans;
    use geom::{Grid, Vec3};

    // Large enough for coarse blocks a MIP ray can leap (its bound spans three a side).
    let dims = [100, 90, 80];
    let data = speckle_volume(dims, 3);
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let sampler = Sampler::new(&data, dims).expect("sampler");
    let ranges = BlockRanges::new(&data, dims);
    let spans = RaySpans::new(&Camera::framing(&grid.bounds(), 29, 23), &grid.bounds(), 0.5);
    let [from_zero, _, _, opaque] = tfs();
    let count = |tf: &TransferFunction, mode| {
        let table = ScalarTable::new(tf, 0.5, 1.0);
        let visible = visibility(&ranges, &table);
        let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
        let mut one_ray = 0u64;
        for p in 0..spans.rays.len() {
            let ray = fixed_ray_with(&spans, p, grid.origin_mm, [1.0; 3]);
            cast_pixel_counted(Wide, &scene, mode, &ray, spans.count[p], |m| one_ray += m as u64);
        }
        let (in_box, taken) = count_samples(&scene, &spans, &grid, mode);
        assert!(packets_pay(&scene, mode), "{mode:?}");
        (in_box, taken, one_ray)
    };
    let (in_box, taken, _) = count(&from_zero, CompositeMode::Additive);
    assert!(in_box > 0);
    assert_eq!(taken, in_box, "additive packets compute every sample");
    let (_, taken, one_ray) = count(&opaque, CompositeMode::Over);
    assert!(taken > one_ray, "over packets count their stopped lanes' steps: {taken} <= {one_ray}");
    let (in_box, taken, _) = count(&from_zero, CompositeMode::Mip);
    assert!(taken < in_box, "MIP packets leap: {taken} of {in_box}");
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

/// MIP packets that leap (a volume large enough for it, in the range of views a user
/// turns to) give every pixel the cast of one ray gives, bit for bit.
#[test]
fn mip_packets_that_leap_equal_rays_cast_on_their_own() {
    use crate::camera::Camera;
    use crate::cast::{cast_image, count_samples, fixed_ray_with};
    use crate::spans::RaySpans;
    use geom::{Grid, Vec3};

    let dims = [100, 90, 80];
    let grid = Grid::new(Vec3::new(-3.0, 1.0, 2.0), Vec3::new(0.9, 1.1, 1.0), dims).expect("grid");
    let s = grid.spacing_mm;
    let inv_s = [1.0 / s.x, 1.0 / s.y, 1.0 / s.z];
    for seed in [4, 5] {
        let mut data = speckle_volume(dims, seed);
        // Saturated voxels in the lowest slices: lanes at full scale beside lanes below it.
        for v in data[..dims[0] * dims[1] * 12].iter_mut().step_by(97) {
            *v = 255;
        }
        let sampler = Sampler::new(&data, dims).expect("sampler");
        let ranges = BlockRanges::new(&data, dims);
        let table = ScalarTable::new(&tfs()[0], 0.5, 1.0);
        let visible = visibility(&ranges, &table);
        let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
        assert!(packets_pay(&scene, CompositeMode::Mip));
        let (w, h) = (41, 33);
        for (i, step) in [0.5, 1.7].into_iter().enumerate() {
            let mut camera = Camera::framing(&grid.bounds(), w, h);
            let (d, a) = (camera.eye - camera.target, i as f64 * 1.3 + seed as f64);
            let turned = Vec3::new(d.x * a.cos() - d.y * a.sin(), d.x * a.sin() + d.y * a.cos(), d.z);
            camera.eye = camera.target + turned;
            let spans = RaySpans::new(&camera, &grid.bounds(), step);
            let (in_box, taken) = count_samples(&scene, &spans, &grid, CompositeMode::Mip);
            assert!(taken < in_box, "the packets leap: {taken} of {in_box}");
            let image = cast_image(&scene, &spans, &grid, CompositeMode::Mip, None, None).expect("not cancelled");
            for p in 0..w * h {
                let ray = fixed_ray_with(&spans, p, grid.origin_mm, inv_s);
                let one = cast_pixel(&scene, CompositeMode::Mip, &ray, spans.count[p]);
                assert!(image[p] == one, "seed {seed} step {step} pixel {p}: {:?} != {one:?}", image[p]);
            }
        }
    }
}

/// A MIP packet's leap is bounded by the coarse blocks around its position, not its own:
/// eight steps that start in a dim coarse block reach a bright plane two cells into the
/// next, and the maximum is the one the cast of one ray finds there.
#[test]
fn mip_packets_leap_only_where_nothing_within_reach_is_larger() {
    let dims = [40, 6, 6];
    let data: Vec<u8> = (0..dims.iter().product()).map(|i: usize| if i % dims[0] == 18 { 200 } else { 10 }).collect();
    let sampler = Sampler::new(&data, dims).expect("sampler");
    let ranges = BlockRanges::new(&data, dims);
    let table = ScalarTable::new(&tfs()[0], 0.5, 1.0);
    let visible = visibility(&ranges, &table);
    let scene = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
    let bound = MipBound::new(&ranges);
    // Along x from x = 14.9, half a voxel a step: the first eight steps start in the first
    // coarse block (cells 0..15) and pass x = 17.9, beside the plane.
    let rays: [FixedRay; LANES] =
        std::array::from_fn(|j| FixedRay::new([14.9, 1.0 + 0.4 * j as f64, 2.5], [0.5, 0.0, 0.0]));
    let n = [40; LANES];
    let how = PacketMode { mode: CompositeMode::Mip, mip_bound: Some(&bound) };
    let packet = pulp::Arch::new().dispatch(PacketCast { scene: &scene, how, rays: &rays, n: &n, m: LANES });
    for j in 0..LANES {
        let one = cast_pixel(&scene, CompositeMode::Mip, &rays[j], n[j]);
        assert!(packet[j] == one, "lane {j}: {:?} != {one:?}", packet[j]);
        let mut brute = 0u32;
        crate::scalar::march_all(&sampler, &rays[j], 0, n[j] - 1, |_, v| brute = brute.max(v));
        assert!(brute > 150 << 10 && one == scene.table.mip(brute), "the plane's sample: {one:?}");
    }
}
