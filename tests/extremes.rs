//! The numerical extremes suite: every case of docs/testing.md's "Numerical extremes"
//! table that crosses crates, each asserting the bound stated beside it (the cases that
//! live in one crate's unit tests are named in the same table). Measured figures are
//! printed (`cargo test extremes -- --nocapture`).

use engine::Incremental;
use geom::{Grid, Mat4, Vec3};
use recon::{
    Compounding, Frame, ImageMask, Interpolation, Method, OctahedralKernel, Optimization, PlusPaste, ReconParams,
    Reconstructor, Sample, UpdatePolicy,
};
use render::{
    render_direct, render_scalar_reference, CacheKind, Camera, Clipping, CompositeMode, Projection, RenderSettings,
    Rgba, Sampling, Scalars, Shading, TransferFunction, VolumeView,
};

fn pose(origin: Vec3, x: Vec3, y: Vec3, pitch: f64) -> Mat4 {
    let n = x.cross(y).normalized();
    Mat4::from_axes(x.normalized() * pitch, y.normalized() * pitch, n * pitch, origin)
}

fn unit_grid(dims: [usize; 3]) -> Grid {
    Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid")
}

/// A flat transfer function: opacity `a` per unit length and one colour everywhere.
fn flat_tf(a: f32, rgb: [f32; 3]) -> TransferFunction {
    TransferFunction {
        opacity: vec![[0.0, a], [255.0, a]],
        color: vec![[0.0, rgb[0], rgb[1], rgb[2]], [255.0, rgb[0], rgb[1], rgb[2]]],
        opacity_unit_mm: None,
    }
}

fn settings(camera: Camera, tf: TransferFunction, mode: CompositeMode, step_voxels: f64) -> RenderSettings {
    RenderSettings {
        camera,
        tf,
        shading: Shading::Value,
        mode,
        step_voxels,
        clipping: Clipping::DBuffer,
        cache: CacheKind::default(),
        sampling: Sampling::Scalar,
    }
}

/// An orthographic camera looking along `dir` at `target`, `height_mm` tall.
fn ortho(target: Vec3, dir: Vec3, up: Vec3, height_mm: f64, w: usize, h: usize) -> Camera {
    Camera {
        eye: target - dir * 100_000.0,
        target,
        up,
        projection: Projection::Orthographic { height_mm },
        width: w,
        height: h,
    }
}

/// Largest channel difference and PSNR (peak 1) of two images.
fn error(a: &[Rgba], b: &[Rgba]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let (mut worst, mut se) = (0f64, 0f64);
    for (x, y) in a.iter().zip(b) {
        for c in 0..4 {
            let e = (x[c] as f64 - y[c] as f64).abs();
            worst = worst.max(e);
            se += e * e;
        }
    }
    let mse = se / (4 * a.len()).max(1) as f64;
    (worst, if mse == 0.0 { f64::INFINITY } else { -10.0 * mse.log10() })
}

/// Opacity correction at the extremes of the step, on both sampling paths: a homogeneous
/// medium of opacity `a` per mm, 100 mm deep, rendered with steps from 0.01 to 150 voxels.
/// A ray takes N = floor(L / step) + 1 samples, each with a' = 1 - (1 - a)^step, so its
/// opacity is exactly 1 - (1 - a)^(N step): asserted within 2e-5 absolute plus 1e-3
/// relative (f32 compositing of up to 10^4 samples). That is the physical answer
/// 1 - (1 - a)^L lengthened by less than one step: as the step goes to 0 the error goes
/// to 0 (at 0.01 voxels within 1e-4 of the continuous integral for every a), and for
/// steps longer than the volume one sample carries the whole correction. Colour stays
/// the premultiplied colour times that opacity.
#[test]
fn opacity_correction_from_tiny_to_huge_steps() {
    let grid = unit_grid([6, 6, 101]);
    let data = vec![200u8; grid.voxel_count()];
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let cam = ortho(Vec3::new(2.5, 2.5, 50.0), Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 1.0, 0.0), 2.0, 4, 4);
    let length_mm = 100.0f64;
    let rgb = [0.2f32, 0.5, 0.8];
    let (mut worst_discrete, mut worst_continuous_at_fine) = (0f64, 0f64);
    for sampling in [Sampling::Scalar, Sampling::Shaded] {
        for &a in &[1e-6f32, 0.02, 0.5, 1.0] {
            for &step in &[0.01f64, 0.1, 0.5, 1.0, 2.0, 4.0, 8.0, 25.0, 150.0] {
                let s = RenderSettings { sampling, ..settings(cam, flat_tf(a, rgb), CompositeMode::Over, step) };
                let img = render_direct(&s, &vol);
                let n = (length_mm / step + 1e-9).floor() + 1.0;
                let keep = 1.0 - a as f64;
                let discrete = 1.0 - keep.powf(n * step);
                let continuous = 1.0 - keep.powf(length_mm);
                let longer = 1.0 - keep.powf(length_mm + step);
                for p in &img {
                    let alpha = p[3] as f64;
                    let e = (alpha - discrete).abs();
                    worst_discrete = worst_discrete.max(e / discrete.clamp(1e-30, 1.0));
                    assert!(
                        e <= 2e-5 + 1e-3 * discrete,
                        "{sampling:?} a={a} step={step}: alpha {alpha}, 1-(1-a)^(N step) = {discrete}"
                    );
                    assert!(
                        alpha >= continuous * (1.0 - 1e-3) - 2e-5 && alpha <= longer * (1.0 + 1e-3) + 2e-5,
                        "{sampling:?} a={a} step={step}: {alpha} outside [{continuous}, {longer}]"
                    );
                    if step == 0.01 {
                        let ec = (alpha - continuous).abs();
                        worst_continuous_at_fine = worst_continuous_at_fine.max(ec);
                        assert!(ec <= 1e-4 + 1e-3 * continuous, "{sampling:?} a={a}: {alpha} vs {continuous}");
                    }
                    for c in 0..3 {
                        let want = rgb[c] as f64 * alpha;
                        assert!((p[c] as f64 - want).abs() <= 1e-5 + 1e-4 * want, "{sampling:?} a={a} step={step}");
                    }
                }
            }
        }
    }
    eprintln!(
        "opacity correction: worst relative error against 1-(1-a)^(N step) {worst_discrete:.2e}; \
         at step 0.01 against the continuous integral {worst_continuous_at_fine:.2e}"
    );
}

/// A sweep's incremental core on a 20 x 18 x 16 grid of speckle, `frames` inserted.
fn core_after(settings: &RenderSettings, frames: &[Mat4]) -> Incremental {
    let grid = unit_grid([20, 18, 16]);
    let params = ReconParams {
        method: Method::Plus(PlusPaste::default()),
        mask: ImageMask::default(),
        policy: UpdatePolicy::default(),
        threads: 2,
    };
    let rec = Reconstructor::<u8>::new(grid, params).expect("rec");
    let mut core = Incremental::new(rec, settings.clone());
    core.full();
    let w = 40;
    for (n, m) in frames.iter().enumerate() {
        let px: Vec<u8> = (0..w * w).map(|i| ((i * 37 + n * 91) % 230 + 20) as u8).collect();
        let f = Frame { number: n as u64, width: w, height: w, pixels: &px, reference_from_image: *m };
        core.insert(&f).expect("insert");
    }
    core
}

/// Opacities exactly 0 and exactly 1, every compositing mode and sampling path, in a full
/// render and after incremental updates: opacity 0 everywhere leaves every pixel exactly
/// (0, 0, 0, 0); opacity 1 everywhere makes every ray that meets the volume exactly its
/// first sample, (r, g, b, 1) bit for bit ("over" and MIP). Bound: exact.
#[test]
fn opacities_exactly_zero_and_one() {
    let grid = unit_grid([20, 18, 16]);
    let rgb = [0.25f32, 0.5, 0.75];
    let slices = [
        pose(Vec3::new(0.5, 0.5, 4.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), 0.5),
        pose(Vec3::new(9.0, 0.5, 0.5), Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.1, 1.0, 0.0), 0.5),
    ];
    let mut hits = 0usize;
    for sampling in [Sampling::Scalar, Sampling::Shaded] {
        for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
            let cam = Camera::framing(&grid.bounds(), 24, 20);
            let zero = RenderSettings { sampling, ..settings(cam, flat_tf(0.0, rgb), mode, 0.7) };
            let core = core_after(&zero, &slices);
            assert!(core.renderer().image().iter().all(|p| *p == [0.0; 4]), "{sampling:?} {mode:?}: opacity 0");
            assert!(render_direct(&zero, &core.view()).iter().all(|p| *p == [0.0; 4]));
            if mode == CompositeMode::Additive {
                continue;
            }
            let one = RenderSettings { sampling, ..settings(cam, flat_tf(1.0, rgb), mode, 0.7) };
            let core = core_after(&one, &slices);
            let want = [rgb[0], rgb[1], rgb[2], 1.0];
            for img in [core.renderer().image().to_vec(), render_direct(&one, &core.view())] {
                for p in &img {
                    assert!(*p == want || *p == [0.0; 4], "{sampling:?} {mode:?}: opacity 1 gives {p:?}");
                    hits += (*p == want) as usize;
                }
            }
        }
    }
    assert!(hits > 1000, "the volume fills most of the view: {hits}");
}

/// The eye exactly on a face of the volume (the nearest a ray can start: t = 0 is its
/// entry), at a corner of the box and just either side of the face: against the f64
/// reference within the scalar path's bound (70 dB PSNR, 2e-3 per channel), and moving
/// the eye 1e-9 mm across the face changes no channel by more than 1e-4 (no jump at the
/// boundary).
#[test]
fn eye_on_the_volume_face_and_corner() {
    let dims = [24, 22, 20];
    let grid = unit_grid(dims);
    let data = render::phantom::speckle_volume(dims, 5);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let tf = TransferFunction {
        opacity: vec![[0.0, 0.0], [40.0, 0.0], [255.0, 0.3]],
        color: vec![[0.0, 0.2, 0.3, 0.9], [255.0, 1.0, 0.8, 0.4]],
        opacity_unit_mm: None,
    };
    let b = grid.bounds();
    let centre = (b.min + b.max) * 0.5;
    let render_from = |eye: Vec3, target: Vec3, mode: CompositeMode| {
        let cam = Camera {
            eye,
            target,
            up: Vec3::new(0.0, 1.0, 0.0),
            projection: Projection::Perspective { fov_deg: 60.0 },
            width: 32,
            height: 28,
        };
        let s = settings(cam, tf.clone(), mode, 0.6);
        let img = render_direct(&s, &vol);
        let spans = render::spans::RaySpans::new(&s.camera, &b, 0.6 * grid.min_spacing_mm());
        let reference = render_scalar_reference(&data, &grid, &spans, &tf, mode, None);
        (img, reference)
    };
    let mut worst_jump = 0f64;
    for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
        let on_face = Vec3::new(centre.x, centre.y, b.min.z);
        let cases = [
            ("on the face", on_face, centre + Vec3::new(0.0, 0.0, 5.0)),
            ("at a corner", b.min, b.max),
            ("on an edge", Vec3::new(centre.x, b.min.y, b.min.z), centre),
        ];
        for (name, eye, target) in cases {
            let (img, reference) = render_from(eye, target, mode);
            let (worst, psnr) = error(&img, &reference);
            assert!(worst <= 2e-3 && psnr >= 70.0, "{mode:?} eye {name}: max {worst}, {psnr} dB");
        }
        let (at, _) = render_from(on_face, on_face + Vec3::new(0.0, 0.0, 10.0), mode);
        for dz in [-1e-9, 1e-9] {
            let eye = on_face + Vec3::new(0.0, 0.0, dz);
            let (moved, _) = render_from(eye, eye + Vec3::new(0.0, 0.0, 10.0), mode);
            let (jump, _) = error(&at, &moved);
            worst_jump = worst_jump.max(jump);
            assert!(jump <= 1e-4, "{mode:?}: moving the eye {dz} mm across the face changes a channel by {jump}");
        }
    }
    eprintln!("eye on the face: largest change for 1e-9 mm across it {worst_jump:.2e}");
}

/// Incremental == full (1e-4 per channel, the suite's equivalence bound) for every
/// clipping, cache and sampling path over the slices that stress the clipping: a slice
/// edge-on to the view (its slab's faces parallel to the rays), one crossing the others,
/// the same pose twice with zero gap (same pixels, then new ones), one through the voxel
/// lattice exactly. The D-buffer's and Cyrus-Beck's images equal each other to the same
/// bound, and orthographic rays through voxel corners (lattice points, integer
/// coordinates) and along the box's faces equal the f64 reference (2e-3).
#[test]
fn slices_edge_on_crossing_repeated_and_rays_through_voxel_corners() {
    let grid = unit_grid([20, 18, 16]);
    let x = Vec3::new(1.0, 0.0, 0.0);
    let y = Vec3::new(0.0, 1.0, 0.0);
    let z = Vec3::new(0.0, 0.0, 1.0);
    // Orthographic along +x with every ray on a lattice line (y, z integers): the view
    // is 8 mm tall over 8 pixels, centred half a voxel off the lattice.
    let corner_cam = ortho(Vec3::new(9.5, 8.5, 8.5), x, z, 8.0, 8, 8);
    // The slab of a y-z slice at x = 6 is edge-on to a view along y.
    let edge_on_cam = ortho(Vec3::new(9.5, 8.5, 7.5), y, z, 14.0, 24, 16);
    let slices = [
        pose(Vec3::new(0.5, 0.5, 4.0), x, y, 0.5),
        pose(Vec3::new(6.0, 0.0, 0.0), y, z, 0.5),
        pose(Vec3::new(6.0, 0.0, 0.0), y, z, 0.5),
        pose(Vec3::new(10.0, 0.3, 0.2), Vec3::new(0.0, 0.3, 1.0), Vec3::new(1.0, 0.0, 0.0), 0.5),
        pose(Vec3::new(0.0, 9.0, 0.0), x, z, 1.0),
        pose(Vec3::new(0.0, 9.0, 0.0), x, z, 1.0),
    ];
    let tf = TransferFunction {
        opacity: vec![[0.0, 0.0], [30.0, 0.0], [255.0, 0.6]],
        color: vec![[0.0, 0.1, 0.2, 0.9], [255.0, 1.0, 0.9, 0.3]],
        opacity_unit_mm: None,
    };
    let (mut worst, mut cases) = (0f32, 0usize);
    for cam in [corner_cam, edge_on_cam, Camera::framing(&grid.bounds(), 30, 24)] {
        for sampling in [Sampling::Scalar, Sampling::Shaded] {
            for cache in [CacheKind::Linear, CacheKind::Hierarchical { arity: 4 }] {
                let mut images = Vec::new();
                for clipping in [Clipping::DBuffer, Clipping::CyrusBeck, Clipping::None] {
                    let s = RenderSettings {
                        sampling,
                        cache,
                        clipping,
                        ..settings(cam, tf.clone(), CompositeMode::Over, 0.5)
                    };
                    // After every slice, not only the last.
                    for k in 1..=slices.len() {
                        let core = core_after(&s, &slices[..k]);
                        let full = render_direct(&s, &core.view());
                        for (a, b) in core.renderer().image().iter().zip(&full) {
                            for c in 0..4 {
                                worst = worst.max((a[c] - b[c]).abs());
                            }
                        }
                        assert!(worst <= 1e-4, "{sampling:?} {cache:?} {clipping:?} after {k} slices: {worst}");
                        cases += 1;
                        if k == slices.len() {
                            images.push(core.renderer().image().to_vec());
                        }
                    }
                }
                let (d, _) = error(&images[0], &images[1]);
                assert!(d <= 1e-4, "D-buffer vs Cyrus-Beck: {d}");
            }
        }
    }
    // The lattice rays and face rays against the f64 reference.
    let dims = [20, 18, 16];
    let data = render::phantom::speckle_volume(dims, 9);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let b = grid.bounds();
    let face_cam = ortho(Vec3::new(9.5, b.max.y / 2.0, b.max.z / 2.0), x, z, b.max.z, 8, 8);
    for (name, cam) in [("voxel corners", corner_cam), ("box faces", face_cam)] {
        let s = settings(cam, tf.clone(), CompositeMode::Over, 1.0);
        let img = render_direct(&s, &vol);
        let spans = render::spans::RaySpans::new(&s.camera, &b, 1.0);
        let reference = render_scalar_reference(&data, &grid, &spans, &tf, CompositeMode::Over, None);
        let (e, psnr) = error(&img, &reference);
        assert!(e <= 2e-3, "{name}: {e} ({psnr} dB)");
        assert!(spans.count.iter().all(|&n| n > 0), "{name}: every ray meets the volume");
    }
    eprintln!("edge-on / crossing / repeated slices: {cases} updates, worst incremental vs full {worst:.2e}");
}

/// The eye inside the volume with slices through it: the resample region contains the
/// eye (the D-buffer's faces are cut by the near plane and a ray's first distance is its
/// exit), a slice whose plane passes exactly through the eye, and one just behind it.
/// Incremental == full (1e-4) for the D-buffer, Cyrus-Beck and no clipping, both caches.
#[test]
fn eye_inside_the_volume_on_the_plane_of_a_slice() {
    let eye = Vec3::new(9.5, 9.0, 6.0);
    let x = Vec3::new(1.0, 0.0, 0.0);
    let z = Vec3::new(0.0, 0.0, 1.0);
    let slices = [
        // Through the eye (its plane is y = 9), then just behind, then oblique across it.
        pose(Vec3::new(0.0, 9.0, 0.0), x, z, 0.5),
        pose(Vec3::new(0.0, 8.5, 0.0), x, z, 0.5),
        pose(Vec3::new(0.0, 12.0, 0.0), Vec3::new(1.0, -0.3, 0.0), z, 0.5),
    ];
    let tf = TransferFunction {
        opacity: vec![[0.0, 0.0], [30.0, 0.0], [255.0, 0.4]],
        color: vec![[0.0, 0.1, 0.2, 0.9], [255.0, 1.0, 0.9, 0.3]],
        opacity_unit_mm: None,
    };
    let cam = Camera {
        eye,
        target: eye + Vec3::new(0.0, 5.0, 0.0),
        up: z,
        projection: Projection::Perspective { fov_deg: 70.0 },
        width: 30,
        height: 24,
    };
    let mut worst = 0f64;
    for sampling in [Sampling::Scalar, Sampling::Shaded] {
        for cache in [CacheKind::Linear, CacheKind::Hierarchical { arity: 4 }] {
            for clipping in [Clipping::DBuffer, Clipping::CyrusBeck, Clipping::None] {
                let s =
                    RenderSettings { sampling, cache, clipping, ..settings(cam, tf.clone(), CompositeMode::Over, 0.5) };
                for k in 1..=slices.len() {
                    let core = core_after(&s, &slices[..k]);
                    let (e, _) = error(core.renderer().image(), &render_direct(&s, &core.view()));
                    worst = worst.max(e);
                    assert!(e <= 1e-4, "{sampling:?} {cache:?} {clipping:?} after {k}: {e}");
                    assert!(core.renderer().image().iter().any(|p| p[3] > 0.05), "the slices show");
                }
            }
        }
    }
    eprintln!("eye inside, slice through the eye: worst incremental vs full {worst:.2e}");
}

/// A grid 30,000 voxels long and 2 wide, viewed along its length (59,999 samples a ray
/// at step 0.5: positions, sample counts and cache offsets far past 16 bits): the scalar
/// path equals the f64 reference (2e-3), and an update through the hierarchical cache
/// equals a full render (1e-4). The 1-voxel grid takes every method (recon's unit tests)
/// and renders finite pixels; grids over the voxel limit, over 64-bit counts and over the
/// memory budget are errors naming the grid (geom's unit tests and the CLI below).
#[test]
fn very_long_and_one_voxel_grids() {
    let dims = [30_000, 2, 2];
    let grid = unit_grid(dims);
    let data: Vec<u8> = (0..grid.voxel_count()).map(|i| ((i / 4 * 7919) % 251) as u8).collect();
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let tf = TransferFunction {
        opacity: vec![[0.0, 0.0], [200.0, 0.0], [255.0, 0.002]],
        color: vec![[0.0, 0.2, 0.3, 0.9], [255.0, 1.0, 0.8, 0.4]],
        opacity_unit_mm: None,
    };
    let cam = ortho(Vec3::new(15_000.0, 0.5, 0.5), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 1.0), 0.8, 2, 2);
    for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
        let s = settings(cam, tf.clone(), mode, 0.5);
        let img = render_direct(&s, &vol);
        let spans = render::spans::RaySpans::new(&s.camera, &grid.bounds(), 0.5);
        assert!(spans.count.iter().all(|&n| n == 59_999), "{:?}", spans.count);
        let reference = render_scalar_reference(&data, &grid, &spans, &tf, mode, None);
        let (e, _) = error(&img, &reference);
        let scale = reference.iter().flatten().fold(1f32, |m, &v| m.max(v)) as f64;
        // f32 compositing loses about an ulp a sample: 1e-7 per sample on top of the
        // scalar path's 2e-3 (8e-3 over these 59,999 samples).
        let bound = (2e-3 + 1e-7 * 59_999.0) * scale;
        eprintln!("{mode:?} along 59,999 samples: {e:.2e} against the f64 reference (bound {bound:.1e})");
        assert!(e <= bound, "{mode:?}: {e} (largest channel {scale})");
    }
    // Through the incremental core: a slice across the far end, then a full render.
    let params = ReconParams {
        method: Method::Plus(PlusPaste::default()),
        mask: ImageMask::default(),
        policy: UpdatePolicy::default(),
        threads: 2,
    };
    let s = RenderSettings {
        cache: CacheKind::Hierarchical { arity: 16 },
        ..settings(cam, tf.clone(), CompositeMode::Over, 0.5)
    };
    let mut core = Incremental::new(Reconstructor::<u8>::new(grid, params).expect("rec"), s.clone());
    core.full();
    let px = vec![250u8; 16];
    for (n, xmm) in [29_000.0, 100.0, 15_000.0].into_iter().enumerate() {
        let m = pose(Vec3::new(xmm, -0.5, -0.5), Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 0.0, 1.0), 0.5);
        core.insert(&Frame { number: n as u64, width: 4, height: 4, pixels: &px, reference_from_image: m })
            .expect("insert");
        let (e, _) = error(core.renderer().image(), &render_direct(&s, &core.view()));
        assert!(e <= 1e-4, "after slice {n}: {e}");
    }
    // One voxel: the shaded fallback renders it, finite.
    let one = unit_grid([1, 1, 1]);
    let v = [180u8];
    let vol = VolumeView { grid: one, data: Scalars::U8(&v) };
    let s = settings(Camera::framing(&one.bounds(), 8, 8), tf, CompositeMode::Over, 1.0);
    assert!(render_direct(&s, &vol).iter().flatten().all(|c| c.is_finite() && (0.0..=1.0).contains(c)));
}

/// HRC == linear cache at 4097 samples a ray with mixed opacities along each ray
/// (0, 1e-7, 0.5, 1 - 1e-7 and 1 by value band), every arity 2..16 and compositing mode,
/// after incremental updates: within 1e-5 relative (1e-7 absolute).
#[test]
fn hierarchical_equals_linear_at_4096_samples_with_mixed_opacities() {
    let grid = unit_grid([2, 2, 2049]);
    let tf = TransferFunction {
        opacity: vec![
            [0.0, 0.0],
            [50.0, 0.0],
            [50.5, 1e-7],
            [100.0, 1e-7],
            [100.5, 0.5],
            [150.0, 0.5],
            [150.5, 1.0 - 1e-7],
            [200.0, 1.0 - 1e-7],
            [200.5, 1.0],
        ],
        color: vec![[0.0, 0.2, 0.3, 0.9], [255.0, 1.0, 0.8, 0.4]],
        opacity_unit_mm: None,
    };
    let cam = ortho(Vec3::new(0.5, 0.5, 1024.0), Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 1.0, 0.0), 0.8, 2, 2);
    let params = ReconParams {
        method: Method::Plus(PlusPaste::default()),
        mask: ImageMask::default(),
        policy: UpdatePolicy::default(),
        threads: 2,
    };
    // Slices across the ray (every 16 mm), mostly transparent values with the opaque
    // bands far back, so that every band reaches the image.
    let frames: Vec<(Mat4, u8)> = (0..128)
        .map(|k| {
            let zmm = 16.0 * k as f64 + 3.0;
            let value = [20u8, 70, 20, 120, 20, 70, 170, 20][k % 8];
            let value = if k > 120 { 230 } else { value };
            (pose(Vec3::new(-0.5, -0.5, zmm), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), 0.5), value)
        })
        .collect();
    let mut worst = 0f64;
    for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
        let mut images = Vec::new();
        for cache in std::iter::once(CacheKind::Linear).chain((2..=16).map(|arity| CacheKind::Hierarchical { arity })) {
            let s = RenderSettings { cache, ..settings(cam, tf.clone(), mode, 0.5) };
            let mut core = Incremental::new(Reconstructor::<u8>::new(grid, params).expect("rec"), s.clone());
            core.full();
            assert!(core.renderer().spans().count.iter().all(|&n| n == 4097));
            for (n, (m, value)) in frames.iter().enumerate() {
                let px = vec![*value; 16];
                core.insert(&Frame { number: n as u64, width: 4, height: 4, pixels: &px, reference_from_image: *m })
                    .expect("insert");
            }
            images.push(core.renderer().image().to_vec());
        }
        let linear = &images[0];
        for (k, img) in images.iter().enumerate().skip(1) {
            for (a, b) in img.iter().zip(linear) {
                for c in 0..4 {
                    let (h, l) = (a[c] as f64, b[c] as f64);
                    let d = (h - l).abs();
                    worst = worst.max(d / l.abs().max(1e-7));
                    assert!(d <= 1e-5 * l.abs() + 1e-7, "{mode:?} arity {}: {h} vs linear {l}", k + 1);
                }
            }
        }
        assert!(linear.iter().any(|p| p[3] > 0.1), "{mode:?}: the rays see the bands");
    }
    eprintln!("HRC vs linear at 4096 samples: worst relative difference {worst:.2e}");
}

fn methods() -> Vec<(&'static str, Method)> {
    let plus = |interpolation, compounding| {
        Method::Plus(PlusPaste { interpolation, optimization: Optimization::Full, compounding, ..Default::default() })
    };
    vec![
        ("PLUS NN mean", plus(Interpolation::NearestNeighbor, Compounding::Mean)),
        ("PLUS linear mean", plus(Interpolation::Linear, Compounding::Mean)),
        ("PLUS linear maximum", plus(Interpolation::Linear, Compounding::Maximum)),
        ("octahedral", Method::Octahedral(OctahedralKernel { size_mm: [2.0, 2.0, 3.0], pixel_stride: 1 })),
        ("backward", Method::Backward { max_gap_mm: 6.0 }),
    ]
}

/// Values and accumulator of a reconstruction of `frames`.
fn reconstruct<T: Sample>(method: Method, frames: &[(Mat4, Vec<T>)], w: usize) -> (Vec<f64>, Vec<u16>) {
    let params = ReconParams { method, mask: ImageMask::default(), policy: UpdatePolicy::default(), threads: 2 };
    let mut r = Reconstructor::<T>::new(unit_grid([24, 20, 18]), params).expect("rec");
    for (n, (m, px)) in frames.iter().enumerate() {
        r.insert(&Frame { number: n as u64, width: w, height: w, pixels: px, reference_from_image: *m })
            .expect("insert");
    }
    (r.buffer().values.iter().map(|v| v.to_f64()).collect(), r.buffer().acc.clone())
}

/// 8-bit, 16-bit and float frames of the same sweep (values v, 257 v, v as f32) through
/// every method, against the float volume: 16-bit / 257 within 1 grey level everywhere;
/// 8-bit within 1 level, except PLUS's integer means: the nearest-neighbour mean
/// truncates at each of a voxel's h hits, so it is low by [0, (h + 1) / 2) levels
/// (asserted per voxel), and the linear mean rounds each weighted update to a level,
/// losing those under half a level (asserted <= 5 levels on this sweep). On the real
/// spine sweep through the PLUS pipeline (which reconstructs MET_USHORT frames): 16-bit
/// within 1 level of float, maximum compounding exactly 257 times the 8-bit volume, and
/// the 8-bit mean's truncation measured (printed; many hits a voxel there).
#[test]
fn eight_bit_sixteen_bit_and_float_frames_agree() {
    let w = 36;
    let sweep: Vec<Mat4> = (0..24)
        .map(|k| {
            let tilt = 0.05 * (k as f64 - 12.0) / 12.0;
            pose(
                Vec3::new(0.5, 0.3, 1.0 + 0.7 * k as f64),
                Vec3::new(1.0, 0.0, tilt),
                Vec3::new(0.0, 1.0, 0.02 * tilt),
                0.6,
            )
        })
        .collect();
    let u8_frames: Vec<(Mat4, Vec<u8>)> = sweep
        .iter()
        .enumerate()
        .map(|(k, m)| (*m, (0..w * w).map(|i| ((i * 131 + k * 47) % 254 + 1) as u8).collect()))
        .collect();
    let u16_frames: Vec<(Mat4, Vec<u16>)> =
        u8_frames.iter().map(|(m, px)| (*m, px.iter().map(|&v| v as u16 * 257).collect())).collect();
    let f32_frames: Vec<(Mat4, Vec<f32>)> =
        u8_frames.iter().map(|(m, px)| (*m, px.iter().map(|&v| v as f32).collect())).collect();
    for (name, method) in methods() {
        let (a, acc) = reconstruct(method, &u8_frames, w);
        let (b, _) = reconstruct(method, &u16_frames, w);
        let (c, _) = reconstruct(method, &f32_frames, w);
        let integer_mean = name == "PLUS NN mean";
        let (mut d16, mut d8, mut worst_bias) = (0f64, 0f64, 0f64);
        for (((x, y), z), &acc) in a.iter().zip(&b).zip(&c).zip(&acc) {
            d16 = d16.max((y / 257.0 - z).abs());
            if integer_mean {
                // The integer mean truncates at each of its h hits: low by [0, (h + 1) / 2).
                let hits = (acc as f64 / 256.0).round();
                let bias = z - x;
                worst_bias = worst_bias.max(bias / ((hits + 1.0) / 2.0));
                assert!(bias >= -1e-3 && bias < (hits + 1.0) / 2.0, "{name}: u8 {x}, f32 {z}, {hits} hits");
            } else {
                d8 = d8.max((x - z).abs());
            }
            // PLUS's 8-bit linear mean rounds every update to a whole level, so a pixel
            // whose weighted change is under half a level is lost (PLUS's C++ does the
            // same); the 16-bit path keeps them.
        }
        eprintln!(
            "{name}: |u16/257 - f32| <= {d16:.3}, |u8 - f32| <= {d8:.3} grey levels \
             (integer mean: worst bias {worst_bias:.2} of its bound)"
        );
        let d8_bound = if name == "PLUS linear mean" { 5.0 } else { 1.0 };
        assert!(d16 <= 1.0 && d8 <= d8_bound, "{name}: u16 {d16}, u8 {d8}");
        assert!(a.iter().filter(|&&v| v > 0.0).count() > 1000, "{name}: the sweep fills the grid");
    }
    // The real sweep, 16-bit, through the PLUS pipeline.
    let seq_path = bench::data::plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let seq = formats::read_sequence(&seq_path).expect("sequence");
    let mut seq16 = seq.clone();
    seq16.element = formats::ElementType::U16;
    seq16.pixels = seq.pixels.iter().flat_map(|&v| (v as u16 * 257).to_le_bytes()).collect();
    let mut seq32 = seq.clone();
    seq32.element = formats::ElementType::F32;
    seq32.pixels = seq.pixels.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect();
    for cfg in ["SpinePhantom_NN_MEAN.xml", "SpinePhantom_LN_MAXI.xml"] {
        let config = formats::PlusConfig::read(&bench::data::plus_file(cfg).expect("config")).expect("config");
        let (v8, _) = plus::reconstruct(&config, &seq, None, 2, None).expect("u8");
        let (v16, report) = plus::reconstruct(&config, &seq16, None, 2, None).expect("u16");
        let (v32, _) = plus::reconstruct(&config, &seq32, None, 2, None).expect("f32");
        assert_eq!(v16.element, formats::ElementType::U16);
        assert_eq!((v16.dims.clone(), report.frames_used > 0), (v8.dims.clone(), true));
        let wide: Vec<f64> =
            v16.data.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]]) as f64 / 257.0).collect();
        let float: Vec<f64> =
            v32.data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64).collect();
        let worst =
            |a: &[f64], b: &mut dyn Iterator<Item = f64>| a.iter().zip(b).fold(0f64, |m, (x, y)| m.max((x - y).abs()));
        let d16 = worst(&wide, &mut float.iter().copied());
        let d8 = worst(&float, &mut v8.data.iter().map(|&v| v as f64));
        eprintln!("spine {cfg}: |u16/257 - f32| <= {d16:.3}, |u8 - f32| <= {d8:.3} grey levels");
        assert!(d16 <= 1.0, "{cfg}: {d16}");
        if cfg.contains("MAXI") {
            assert!(wide.iter().zip(&v8.data).all(|(a, &b)| *a == b as f64), "maximum compounding is exact");
        }
    }
}

/// 10^5 inserts into one voxel with 16-bit PLUS nearest-neighbour mean (the 8-bit and
/// float accumulators are in recon's unit tests: f32 within 0.02 levels of f64; PLUS's
/// saturating u8 mean stated there): no wrap of the 16-bit product (computed in u64),
/// the accumulator saturates at 255 hits, and the value stays within the inputs' range,
/// at or below their true mean (PLUS's truncation only lowers it).
#[test]
fn a_hundred_thousand_sixteen_bit_inserts_into_one_voxel() {
    let params = ReconParams {
        method: Method::Plus(PlusPaste::default()),
        mask: ImageMask::default(),
        policy: UpdatePolicy::default(),
        threads: 1,
    };
    let mut r = Reconstructor::<u16>::new(unit_grid([1, 1, 1]), params).expect("rec");
    let m = pose(Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), 1.0);
    for n in 0..100_000u64 {
        let v = if n % 2 == 0 { 25_700u16 } else { 65_535 };
        r.insert(&Frame { number: n, width: 1, height: 1, pixels: &[v], reference_from_image: m }).expect("insert");
        let got = r.buffer().values[0];
        assert!((25_700..=65_535).contains(&got), "hit {n}: {got}");
    }
    let got = r.buffer().values[0] as f64;
    assert!(got <= (25_700.0 + 65_535.0) / 2.0, "{got}");
    assert_eq!(r.buffer().acc[0], 65280, "255 hits of 256, then PLUS stops counting");
    eprintln!("10^5 16-bit hits alternating 25700 / 65535: {got} (true mean 45617.5)");
}

/// Poses with NaN and infinite components, sheared (near-singular) and a rotation at
/// gimbal lock: the bad ones are refused with a count and change neither the volume nor
/// the image (bit for bit equal to a core that never saw them); the good near-degenerate
/// ones are merged. The same through the PLUS pipeline on the real sweep: corrupted
/// frames are counted as bad poses and the volume equals the one made without them,
/// voxel for voxel.
#[test]
fn nan_infinite_and_near_singular_poses_are_counted_and_never_reach_the_volume() {
    let x = Vec3::new(1.0, 0.0, 0.0);
    let y = Vec3::new(0.0, 1.0, 0.0);
    let good = |z: f64| pose(Vec3::new(0.5, 0.5, z), x, y, 0.5);
    let mut nan = good(5.0);
    nan.m[1][3] = f64::NAN;
    let mut inf = good(6.0);
    inf.m[0][0] = f64::INFINITY;
    let mut neg_inf = good(7.0);
    neg_inf.m[2][1] = f64::NEG_INFINITY;
    // Two image axes 1e-6 rad apart: a nearly singular, badly sheared matrix.
    let sheared = Mat4::from_axes(x * 0.5, (x + y * 1e-6) * 0.5, Vec3::new(0.0, 0.0, 1e-6), Vec3::new(0.5, 0.5, 8.0));
    // A rotation of 90 degrees about y computed in floating point (cos = 6e-17): valid.
    let (s, c) = std::f64::consts::FRAC_PI_2.sin_cos();
    let gimbal = pose(Vec3::new(9.0, 0.5, 0.5), Vec3::new(c, 0.0, -s), y, 0.5);
    let frames = [good(3.0), nan, gimbal, inf, neg_inf, sheared, good(9.0)];
    let refused = [1u64, 3, 4, 5];
    let s = settings(
        Camera::framing(&unit_grid([20, 18, 16]).bounds(), 24, 20),
        flat_tf(0.2, [0.5, 0.5, 0.5]),
        CompositeMode::Over,
        1.0,
    );
    let w = 40;
    let pixels: Vec<Vec<u8>> = (0..frames.len()).map(|n| vec![(40 + 30 * n) as u8; w * w]).collect();
    let views = |keep: &dyn Fn(u64) -> bool| -> Vec<Frame<'_, u8>> {
        (0..frames.len() as u64)
            .filter(|&n| keep(n))
            .map(|n| Frame {
                number: n,
                width: w,
                height: w,
                pixels: &pixels[n as usize],
                reference_from_image: frames[n as usize],
            })
            .collect()
    };
    let mut all = core_after(&s, &[]);
    let out = all.insert_all(&views(&|_| true));
    let numbers: Vec<u64> = out.rejected.iter().map(|(n, _)| *n).collect();
    assert_eq!(numbers, refused, "{:?}", out.rejected);
    assert!(out.rejected.iter().all(|(_, e)| matches!(e, recon::ReconError::BadPose { .. })));
    assert_eq!(out.inserted, frames.len() - refused.len());
    let mut clean = core_after(&s, &[]);
    clean.insert_all(&views(&|n| !refused.contains(&n)));
    assert!(all.recon().buffer().values == clean.recon().buffer().values, "the volume");
    assert!(all.recon().buffer().acc == clean.recon().buffer().acc, "the accumulator");
    assert!(all.renderer().image() == clean.renderer().image(), "the image");
    assert!(all.recon().buffer().values.contains(&(40 + 30 * 2)), "the gimbal-lock slice is merged");

    // The real sweep with four frames corrupted.
    let seq_path = bench::data::plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let config = formats::PlusConfig::read(&bench::data::plus_file("SpinePhantom_NN_MEAN.xml").expect("config"))
        .expect("config");
    let seq = formats::read_sequence(&seq_path).expect("sequence");
    let mut bad = seq.clone();
    let mut without = seq.clone();
    type Corruption = (usize, fn(&mut Mat4));
    let corrupt: [Corruption; 4] = [
        (3, |m| m.m[0][3] = f64::NAN),
        (7, |m| m.m[1][1] = f64::INFINITY),
        (11, |m| m.m[2][0] = f64::NEG_INFINITY),
        (15, |m| m.m[0][1] = m.m[0][0] * (1.0 - 1e-7)),
    ];
    for (i, f) in corrupt {
        let ok = Some(formats::TransformStatus::Ok);
        let (_, m, _) = bad.frames[i].fields.transforms.iter_mut().find(|t| t.2 == ok).expect("a valid transform");
        f(m);
        without.frames[i].fields.image_ok = false;
    }
    let (vb, rb) = plus::reconstruct(&config, &bad, None, 2, None).expect("corrupted");
    let (vw, rw) = plus::reconstruct(&config, &without, None, 2, None).expect("without");
    assert_eq!((rb.skipped.bad_pose, rw.skipped.image_status), (4, 4), "{:?} {:?}", rb.skipped, rw.skipped);
    assert_eq!(rb.frames_used, rw.frames_used);
    assert_eq!(vb.dims, vw.dims);
    assert!(vb.data == vw.data, "corrupted poses reached the volume");
}
