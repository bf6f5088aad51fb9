//! Numerical and behavioural tests across the methods: tiny weights, 10^5 hits of one
//! voxel, far-away poses, coincident and crossing slices, 1-voxel grids, bad poses,
//! dirty regions that cover every change, and the update policies on a re-sweep.

use geom::{Mat4, Vec3};

use crate::*;

fn grid(dims: [usize; 3], spacing: f64) -> Grid {
    Grid::new(Vec3::ZERO, Vec3::new(spacing, spacing, spacing), dims).expect("grid")
}

/// A frame of `w` x `h` pixels of `pitch` mm: image x along `x_axis`, y along `y_axis`,
/// pixel (0, 0) at `origin`.
fn pose(origin: Vec3, x_axis: Vec3, y_axis: Vec3, pitch: f64) -> Mat4 {
    let n = x_axis.cross(y_axis).normalized();
    Mat4::from_axes(x_axis.normalized() * pitch, y_axis.normalized() * pitch, n * pitch, origin)
}

fn frame<T>(number: u64, w: usize, h: usize, pixels: &[T], m: Mat4) -> Frame<'_, T> {
    Frame { number, width: w, height: h, pixels, reference_from_image: m }
}

fn methods() -> Vec<Method> {
    let mut v = Vec::new();
    for interpolation in [Interpolation::NearestNeighbor, Interpolation::Linear] {
        for optimization in [Optimization::None, Optimization::Partial, Optimization::Full] {
            for compounding in [Compounding::Mean, Compounding::Latest, Compounding::Maximum] {
                v.push(Method::Plus(PlusPaste { interpolation, optimization, compounding, ..Default::default() }));
            }
        }
    }
    v.push(Method::Octahedral(OctahedralKernel::default()));
    v.push(Method::Octahedral(OctahedralKernel { size_mm: [1.0, 1.0, 2.0], pixel_stride: 1 }));
    v.push(Method::BACKWARD);
    v
}

fn params(method: Method, policy: UpdatePolicy) -> ReconParams {
    ReconParams { method, mask: ImageMask::default(), policy, threads: 2 }
}

/// Uniform numbers in [0, 1) from a xorshift generator seeded with `seed` (not 0).
pub(crate) fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
    move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn xy_frame_at_z(z: f64) -> Mat4 {
    pose(Vec3::new(0.5, 0.5, z), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), 0.5)
}

#[test]
fn far_away_poses_touch_nothing_and_do_not_fail() {
    let px = vec![200u8; 16 * 16];
    for m in methods() {
        let mut r = Reconstructor::<u8>::new(grid([10, 10, 10], 1.0), params(m, UpdatePolicy::default())).expect("rec");
        for far in [1e6, -1e9, 1e15, 1e300] {
            let f = frame(1, 16, 16, &px, xy_frame_at_z(far));
            let out = r.insert(&f).expect("far pose is valid, only outside");
            assert!(out.dirty.is_none(), "{m:?} at {far}");
        }
        assert!(r.buffer().values.iter().all(|&v| v == 0), "{m:?}");
        assert_eq!(r.buffer().coverage().reached, 0);
    }
}

#[test]
fn nan_and_sheared_poses_are_rejected_and_change_nothing() {
    let px = vec![200u8; 16 * 16];
    for m in methods() {
        let mut r = Reconstructor::<u8>::new(grid([10, 10, 10], 1.0), params(m, UpdatePolicy::default())).expect("rec");
        let mut nan = xy_frame_at_z(3.0);
        nan.m[0][3] = f64::NAN;
        let e = r.insert(&frame(7, 16, 16, &px, nan)).unwrap_err();
        assert!(e.to_string().contains("frame 7") && e.to_string().contains("non-finite"), "{e}");
        let sheared = pose(Vec3::new(0.5, 0.5, 3.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 0.0), 0.5);
        let e = r.insert(&frame(8, 16, 16, &px, sheared)).unwrap_err();
        assert!(matches!(e, ReconError::BadPose { frame: 8, .. }), "{e}");
        let short = r.insert(&frame(9, 16, 16, &px[..10], xy_frame_at_z(3.0))).unwrap_err();
        assert!(matches!(short, ReconError::FrameSize { .. }));
        assert!(r.buffer().values.iter().all(|&v| v == 0), "{m:?}");
        assert_eq!(r.inserted(), 0);
    }
}

#[test]
fn one_voxel_grid_takes_every_method() {
    let px = vec![123u8; 4 * 4];
    for m in methods() {
        let mut r = Reconstructor::<u8>::new(grid([1, 1, 1], 1.0), params(m, UpdatePolicy::default())).expect("rec");
        // Pixel (2, 2) of a 0.5 mm pitch sits on the voxel centre.
        let f = frame(
            0,
            4,
            4,
            &px,
            pose(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), 0.5),
        );
        r.insert(&f).expect("insert");
        assert_eq!(r.buffer().values[0], 123, "{m:?}");
        assert_eq!(r.buffer().coverage().reached, 1, "{m:?}");
    }
}

#[test]
fn coincident_and_crossing_slices_stay_finite() {
    let w = 40;
    let px: Vec<f32> = (0..w * w).map(|i| (i % 251) as f32).collect();
    let crossing = pose(Vec3::new(10.0, 0.5, -5.0), Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 1.0, 0.0), 0.5);
    let tilted = pose(Vec3::new(0.5, 0.5, 2.0), Vec3::new(1.0, 0.0, 0.3), Vec3::new(0.0, 1.0, 0.0), 0.5);
    for m in methods() {
        let mut r =
            Reconstructor::<f32>::new(grid([20, 20, 20], 1.0), params(m, UpdatePolicy::default())).expect("rec");
        for (n, p) in
            [xy_frame_at_z(5.0), xy_frame_at_z(5.0), crossing, tilted, xy_frame_at_z(5.0)].into_iter().enumerate()
        {
            let out = r.insert(&frame(n as u64, w, w, &px, p)).expect("insert");
            assert!(out.dirty.is_some(), "{m:?} frame {n}");
        }
        let v = &r.buffer().values;
        assert!(v.iter().all(|x| x.is_finite() && *x >= 0.0 && *x <= 255.0), "{m:?}");
        assert!(v.iter().any(|&x| x > 0.0), "{m:?}");
    }
}

#[test]
fn tiny_kernel_weights_give_finite_exact_values() {
    // A single pixel whose kernel only grazes voxels: elevation offsets leave weights
    // from 1e-2 down to ~1e-9 at the octahedron's tip.
    let kernel = OctahedralKernel { size_mm: [3.0, 3.0, 6.0], pixel_stride: 1 };
    for dz in [2.97, 2.9999, 2.999_999_99] {
        let mut r = Reconstructor::<f32>::new(
            grid([1, 1, 8], 1.0),
            params(Method::Octahedral(kernel), UpdatePolicy::default()),
        )
        .expect("rec");
        let px = [200.0f32];
        r.insert(&frame(0, 1, 1, &px, xy_frame_at_z(-dz).mul_mat(&Mat4::translation(Vec3::new(-1.0, -1.0, 0.0)))))
            .expect("insert");
        let b = r.buffer();
        let w0 = b.weight[0];
        assert!((0.0..0.02).contains(&w0), "tip weight {w0} at {dz}");
        for (v, w) in b.values.iter().zip(&b.weight) {
            assert!(v.is_finite());
            if *w > kernel::MIN_WEIGHT {
                assert!((v - 200.0).abs() < 1e-3, "value {v} from weight {w}");
            } else {
                assert_eq!(*v, 0.0);
            }
        }
    }
}

#[test]
fn one_voxel_hit_a_hundred_thousand_times() {
    // Octahedral, plain mean (infinite half-life): the f32 accumulators against an f64
    // reference. Measured: |error| < 0.02 grey levels after 10^5 hits (f32 sums of ~10^7).
    let kernel = OctahedralKernel { size_mm: [3.0, 3.0, 6.0], pixel_stride: 1 };
    let policy = UpdatePolicy::WeightedAverage { half_life_frames: f32::INFINITY };
    let mut r =
        Reconstructor::<f32>::new(grid([1, 1, 1], 1.0), params(Method::Octahedral(kernel), policy)).expect("rec");
    let (mut sw, mut swv) = (0f64, 0f64);
    let mut seed = 12345u64;
    for n in 0..100_000u64 {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let v = ((seed >> 33) % 256) as f32;
        let off = ((seed >> 20) % 1000) as f64 / 1000.0; // 0..1 mm off the voxel in elevation
        let m = xy_frame_at_z(-off).mul_mat(&Mat4::translation(Vec3::new(-1.0, -1.0, 0.0)));
        r.insert(&frame(n, 1, 1, &[v], m)).expect("insert");
        let w = 1.0 - off / 3.0;
        sw += w;
        swv += w * v as f64;
    }
    let got = r.buffer().values[0] as f64;
    let want = swv / sw;
    assert!((got - want).abs() < 0.02, "got {got}, f64 reference {want}");
    assert_eq!(r.buffer().acc[0], 65535, "hit counter saturates, no wrap");

    // PLUS NN MEAN on u8: exact floor-mean for 255 hits, then the accumulator saturates
    // and PLUS's update becomes out = trunc(in/256 + out*255/256). Its truncation only
    // ever lowers the value, so alternating 100/200 (true mean 150) slides down to the
    // smaller input: 100 after 10^5 hits, an error of -50. PLUS warns of accumulator
    // overflow here; our octahedral kernel (above) has no such bias.
    for optimization in [Optimization::None, Optimization::Full] {
        let paste = PlusPaste { optimization, ..Default::default() };
        let mut r =
            Reconstructor::<u8>::new(grid([1, 1, 1], 1.0), params(Method::Plus(paste), UpdatePolicy::default()))
                .expect("rec");
        for n in 0..100_000u64 {
            let v = if n % 2 == 0 { 100u8 } else { 200 };
            r.insert(&frame(n, 1, 1, &[v], xy_frame_at_z(0.0).mul_mat(&Mat4::translation(Vec3::new(-1.0, -1.0, 0.0)))))
                .expect("insert");
        }
        let got = r.buffer().values[0];
        assert_eq!(got, 100, "{optimization:?}");
        assert_eq!(r.buffer().acc[0], 65280, "255 hits of 256, then PLUS stops counting");
    }
}

#[test]
fn dirty_region_covers_every_changed_voxel() {
    let w = 30;
    let px: Vec<u8> = (0..w * w).map(|i| (i * 7 % 200 + 20) as u8).collect();
    let poses = [
        xy_frame_at_z(3.0),
        xy_frame_at_z(4.2),
        pose(Vec3::new(2.0, 0.5, 2.0), Vec3::new(1.0, 0.0, 0.4), Vec3::new(0.0, 1.0, 0.1), 0.5),
        pose(Vec3::new(8.0, 0.5, 0.0), Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 1.0, 0.0), 0.5),
    ];
    for m in methods() {
        let mut r = Reconstructor::<u8>::new(grid([16, 16, 12], 1.0), params(m, UpdatePolicy::default())).expect("rec");
        for (n, p) in poses.iter().enumerate() {
            let before = r.buffer().values.clone();
            let out = r.insert(&frame(n as u64, w, w, &px, *p)).expect("insert");
            let g = *r.grid();
            for (o, (a, b)) in before.iter().zip(&r.buffer().values).enumerate() {
                if a != b {
                    let v = [o % g.dims[0], o / g.dims[0] % g.dims[1], o / (g.dims[0] * g.dims[1])].map(|x| x as i64);
                    let d = out.dirty.expect("changed, so dirty").voxels;
                    assert!((0..3).all(|a| v[a] >= d.lo[a] && v[a] <= d.hi[a]), "{m:?}: voxel {v:?} outside {d:?}");
                }
            }
        }
    }
}

#[test]
fn octahedral_kernel_rotates_with_the_slice() {
    // One bright pixel; the kernel's long (6 mm) axis follows the slice normal.
    let kernel = OctahedralKernel { size_mm: [2.0, 2.0, 6.0], pixel_stride: 1 };
    let along = |m: Mat4| {
        let mut r = Reconstructor::<f32>::new(
            grid([21, 21, 21], 0.5),
            params(Method::Octahedral(kernel), UpdatePolicy::default()),
        )
        .expect("rec");
        r.insert(&frame(0, 1, 1, &[100.0], m)).expect("insert");
        let b = r.buffer();
        let reach = |axis: usize| {
            (0..21)
                .filter(|&t| {
                    let mut p = [10usize; 3];
                    p[axis] = t;
                    b.weight[b.grid.index(p[0], p[1], p[2])] > 0.0
                })
                .count()
        };
        [reach(0), reach(1), reach(2)]
    };
    let centre = Vec3::new(5.0, 5.0, 5.0);
    // Slice in the x-y plane: normal = z.
    assert_eq!(along(pose(centre, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), 0.5)), [3, 3, 11]);
    // Slice in the y-z plane: normal = x.
    assert_eq!(along(pose(centre, Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 1.0, 0.0), 0.5)), [11, 3, 3]);
}

#[test]
fn backward_interpolates_linearly_between_slices() {
    let w = 24;
    let a = vec![0u8; w * w];
    let b = vec![100u8; w * w];
    let mut r = Reconstructor::<u8>::new(
        grid([10, 10, 12], 1.0),
        params(Method::Backward { max_gap_mm: 20.0 }, UpdatePolicy::default()),
    )
    .expect("rec");
    r.insert(&frame(0, w, w, &a, xy_frame_at_z(0.0))).expect("a");
    r.insert(&frame(1, w, w, &b, xy_frame_at_z(10.0))).expect("b");
    let v = &r.buffer().values;
    let g = r.grid();
    for k in 0..=10 {
        assert_eq!(v[g.index(4, 4, k)], (10 * k) as u8, "z = {k}");
    }
    assert_eq!(v[g.index(4, 4, 11)], 0, "beyond the slab");
}

#[test]
fn update_policies_on_a_resweep() {
    let w = 24;
    let first = vec![50u8; w * w];
    let second = vec![100u8; w * w];
    let run = |policy| {
        let mut r = Reconstructor::<u8>::new(
            grid([10, 10, 10], 1.0),
            params(Method::Octahedral(OctahedralKernel::default()), policy),
        )
        .expect("rec");
        let mut n = 0;
        for pass in [&first, &second] {
            for z in 0..10 {
                r.insert(&frame(n, w, w, pass, xy_frame_at_z(z as f64))).expect("insert");
                n += 1;
            }
        }
        r.buffer().values[r.grid().index(4, 4, 5)]
    };
    assert_eq!(run(UpdatePolicy::CompleteReplace { stale_after_frames: 5 }), 100);
    assert_eq!(run(UpdatePolicy::WeightedAverage { half_life_frames: f32::INFINITY }), 75);
    let recent = run(UpdatePolicy::WeightedAverage { half_life_frames: 2.0 });
    assert!(recent > 95 && recent < 100, "{recent}");
}

#[test]
fn constant_sweep_reconstructs_constant_interior() {
    let w = 40;
    let px = vec![77u8; w * w];
    for m in [Method::Octahedral(OctahedralKernel::default()), Method::BACKWARD] {
        let mut r = Reconstructor::<u8>::new(grid([12, 12, 12], 1.0), params(m, UpdatePolicy::default())).expect("rec");
        for (n, z) in (0..12).map(|z| z as f64 * 1.7).enumerate() {
            r.insert(&frame(n as u64, w, w, &px, xy_frame_at_z(z))).expect("insert");
        }
        let g = *r.grid();
        for k in 1..11 {
            assert_eq!(r.buffer().values[g.index(5, 5, k)], 77, "{m:?} z {k}");
        }
        assert!(r.buffer().coverage().fraction() > 0.6, "{m:?}: {}", r.buffer().coverage().fraction());
    }
}

/// Backward mapping visiting only each row's candidate voxels gives exactly what visiting
/// the whole bounding box gives: random sweeps with tilts up to 90 degrees (slices parallel
/// to the rows, slopes of opposite sign), jumps beyond the gap, coincident slices, and
/// slices grazing the grid.
#[test]
fn backward_row_ranges_equal_the_full_box() {
    use crate::backward::{backward_frame, KeptFrame};
    let mut rnd = uniform(0x9e37_79b9_7f4a_7c15);
    let g = Grid::new(Vec3::new(-3.0, 1.0, 2.0), Vec3::new(1.1, 0.9, 1.3), [23, 19, 17]).expect("grid");
    let (w, h) = (20, 16);
    let mut cases = 0;
    for sweep in 0..24 {
        let mut a = ReconBuffer::<u8>::new(g).expect("buffer");
        let mut b = ReconBuffer::<u8>::new(g).expect("buffer");
        a.ensure_kernel_buffers().expect("kernel buffers");
        b.ensure_kernel_buffers().expect("kernel buffers");
        let mut prev: Option<KeptFrame<u8>> = None;
        let gap = [2.0, 10.0, 40.0][sweep % 3];
        for n in 0..8u64 {
            let tilt = (rnd() - 0.5) * std::f64::consts::PI;
            let yaw = (rnd() - 0.5) * std::f64::consts::PI;
            let (x_axis, y_axis) = match sweep % 4 {
                // Slices containing the row direction (slope 0 along x).
                0 => (Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, tilt.cos(), tilt.sin())),
                _ => (
                    Vec3::new(yaw.cos(), yaw.sin(), 0.0),
                    Vec3::new(-yaw.sin() * tilt.cos(), yaw.cos() * tilt.cos(), tilt.sin()),
                ),
            };
            let jump = if n == 5 { 25.0 } else { 0.0 };
            let origin = Vec3::new(-6.0 + 30.0 * rnd(), -2.0 + 5.0 * rnd() + jump, 2.0 * n as f64 + rnd());
            let m = if n == 3 && sweep % 2 == 0 {
                prev.as_ref().map(|p| p.reference_from_image).unwrap_or(Mat4::IDENTITY)
            } else {
                pose(origin, x_axis, y_axis, 1.0 + rnd())
            };
            let px: Vec<u8> = (0..w * h).map(|_| (rnd() * 255.0) as u8).collect();
            let f = frame(n, w, h, &px, m);
            let mask = ImageMask::default();
            let decay = crate::kernel::Decay::new(UpdatePolicy::default());
            let ra = backward_frame(&mut a, prev.as_ref(), &f, &mask, &decay, gap, 2, true);
            let rb = backward_frame(&mut b, prev.as_ref(), &f, &mask, &decay, gap, 2, false);
            assert_eq!(ra, rb, "sweep {sweep} frame {n}: touched box and reach");
            assert_eq!(a.values, b.values, "sweep {sweep} frame {n}");
            assert_eq!((&a.acc, &a.age), (&b.acc, &b.age));
            assert!(a.weight.iter().zip(&b.weight).all(|(x, y)| x.to_bits() == y.to_bits()));
            if !ra.0.is_empty() {
                cases += 1;
            }
            prev = Some(KeptFrame::from_frame(&f));
        }
    }
    assert!(cases > 60, "only {cases} frames touched the grid");
}

/// The paper's backward rule for one voxel centre `p` between slices `prev` and `cur`,
/// evaluated on its own (every voxel, no row ranges, no split passes): the value the
/// voxel takes, if any. Projections are summed in the kernel's order; the mask is PLUS's
/// per-pixel test on the pixel nearest to the projection.
fn backward_reference(
    p: Vec3,
    (prev, prev_px): (&Mat4, &[u8]),
    (cur, cur_px): (&Mat4, &[u8]),
    (w, h): (usize, usize),
    mask: &ImageMask,
    half_voxel: f64,
    max_gap_mm: f64,
) -> Option<f32> {
    let image_from = |pose: &Mat4| {
        let n = crate::kernel::slice_axes(pose)[2];
        Mat4::from_axes(pose.column(0), pose.column(1), n, pose.column(3)).inverse().expect("invertible")
    };
    let project = |m: &Mat4, r: usize| ((m.m[r][0] * p.x + m.m[r][1] * p.y) + m.m[r][2] * p.z) + m.m[r][3];
    let sample = |m: &Mat4, px: &[u8]| -> Option<f32> {
        let (x, y) = (project(m, 0), project(m, 1));
        if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64) {
            return None;
        }
        if !mask.contains(w, h, (x + 0.5).floor() as i64, (y + 0.5).floor() as i64) {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let at = |i: usize, j: usize| f32::from(px[j * w + i]);
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    };
    let (mc, mp) = (image_from(cur), image_from(prev));
    let (dc, dp) = (project(&mc, 2), project(&mp, 2));
    let (ac, ap) = (dc.abs(), dp.abs());
    if ac > half_voxel && (dp * dc > 0.0 || ap + ac > max_gap_mm) {
        return None;
    }
    let vc = sample(&mc, cur_px)?;
    match (ap + ac <= max_gap_mm).then(|| sample(&mp, prev_px)).flatten() {
        Some(vp) if !(dp * dc > 0.0 || ap + ac == 0.0) => Some(((ac * vp as f64 + ap * vc as f64) / (ap + ac)) as f32),
        Some(_) => Some(vc),
        None => (ac <= half_voxel).then_some(vc),
    }
}

/// Runs the backward kernel from a fresh buffer over the slab between two slices and
/// compares every voxel with [`backward_reference`]. Returns the voxels written and left.
fn check_backward_against_reference(
    g: Grid,
    poses: [Mat4; 2],
    images: [&[u8]; 2],
    (w, h): (usize, usize),
    mask: &ImageMask,
    gap: f64,
    case: usize,
) -> (usize, usize) {
    use crate::backward::{backward_frame, KeptFrame};
    let half_voxel = 0.5 * g.spacing_mm.x.max(g.spacing_mm.y).max(g.spacing_mm.z);
    let prev = KeptFrame::from_frame(&frame(0, w, h, images[0], poses[0]));
    let mut buf = ReconBuffer::<u8>::new(g).expect("buffer");
    buf.ensure_kernel_buffers().expect("kernel buffers");
    let decay = crate::kernel::Decay::new(UpdatePolicy::default());
    backward_frame(&mut buf, Some(&prev), &frame(1, w, h, images[1], poses[1]), mask, &decay, gap, 2, true);
    let (mut written, mut left) = (0, 0);
    for k in 0..g.dims[2] {
        for j in 0..g.dims[1] {
            for i in 0..g.dims[0] {
                let expected = backward_reference(
                    g.voxel_centre(i, j, k),
                    (&poses[0], images[0]),
                    (&poses[1], images[1]),
                    (w, h),
                    mask,
                    half_voxel,
                    gap,
                );
                let o = g.index(i, j, k);
                let got = (buf.weight[o] > 0.0).then_some(buf.sum[o]);
                assert_eq!(
                    got.map(f32::to_bits),
                    expected.map(f32::to_bits),
                    "case {case}, voxel ({i}, {j}, {k}): {got:?} != {expected:?}"
                );
                assert_eq!(buf.values[o], expected.map_or(0, u8::from_f32_nearest), "case {case}");
                if expected.is_some() {
                    written += 1;
                } else {
                    left += 1;
                }
            }
        }
    }
    (written, left)
}

/// The backward kernel (row ranges, fast interior samples, the edge and mask paths out
/// of line, values divided in a second pass) gives exactly what the rule evaluated voxel
/// by voxel gives, with a clip rectangle and a fan that cut into the images: on random
/// slice pairs (tilted, crossing, coincident), and on slices aligned with the grid whose
/// voxel centres project exactly onto pixel centres, the last column and row included.
#[test]
fn backward_kernel_equals_the_rule_voxel_by_voxel_under_masks() {
    let mut rnd = uniform(0x2545_f491_4f6c_dd1d);
    let g = Grid::new(Vec3::new(-2.0, -1.0, 0.5), Vec3::new(0.7, 0.6, 0.8), [26, 22, 20]).expect("grid");
    let (w, h) = (21, 17);
    let masks = [
        ImageMask::default(),
        ImageMask { clip_origin: [3, 2], clip_size: [12, 11], fan: None },
        ImageMask {
            clip_origin: [0, 0],
            clip_size: [0, 0],
            fan: Some(crate::plus::FanMask {
                angles_deg: [-35.0, 40.0],
                origin_pixel: [10.0, -4.0],
                radius_start_pixel: 5.0,
                radius_stop_pixel: 19.0,
            }),
        },
    ];
    let (mut written, mut left) = (0usize, 0usize);
    for case in 0..36 {
        let mut poses = [Mat4::IDENTITY; 2];
        for p in &mut poses {
            let tilt = (rnd() - 0.5) * 1.2;
            let yaw = (rnd() - 0.5) * 1.2;
            let x_axis = Vec3::new(yaw.cos(), yaw.sin(), 0.0);
            let y_axis = Vec3::new(-yaw.sin() * tilt.cos(), yaw.cos() * tilt.cos(), tilt.sin());
            let origin = Vec3::new(-1.0 + 4.0 * rnd(), 2.0 + 8.0 * rnd(), 1.0 + 4.0 * rnd());
            *p = pose(origin, x_axis, y_axis, 0.6 + 0.5 * rnd());
        }
        if case % 6 == 5 {
            poses[1] = poses[0];
        }
        let images: Vec<Vec<u8>> = (0..2).map(|_| (0..w * h).map(|_| (rnd() * 255.0) as u8).collect()).collect();
        let (a, b) = check_backward_against_reference(
            g,
            poses,
            [&images[0], &images[1]],
            (w, h),
            &masks[case % 3],
            [3.0, 12.0][case % 2],
            case,
        );
        written += a;
        left += b;
    }
    assert!(written > 5_000 && left > 5_000, "{written} written, {left} left");
    // Grid-aligned: spacing and pitch 0.5 mm, every coordinate exact, the images' last
    // column and row on voxel centres (the edge path).
    let g = Grid::new(Vec3::ZERO, Vec3::new(0.5, 0.5, 0.5), [24, 20, 8]).expect("grid");
    let images: Vec<Vec<u8>> = (0..2).map(|_| (0..w * h).map(|_| (rnd() * 255.0) as u8).collect()).collect();
    let at_z = |z: f64| pose(Vec3::new(1.0, 0.5, z), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), 0.5);
    for (case, mask) in masks.iter().enumerate() {
        let (a, _) = check_backward_against_reference(
            g,
            [at_z(1.0), at_z(2.5)],
            [&images[0], &images[1]],
            (w, h),
            mask,
            3.0,
            case,
        );
        assert!(a > 300, "aligned case {case}: {a} written");
    }
}
