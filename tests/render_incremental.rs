//! (a) After random sequences of slices (parallel, oblique, crossing, coincident), the
//! incremental image equals a full render of the same volume within 1e-4 per channel, for
//! every reconstruction method, compositing mode, cache and clipping — through the
//! engine's incremental core, as the live worker, replay and the benchmarks run it.

use engine::Incremental;
use geom::{Mat4, Vec3};
use recon::{
    Compounding, Grid, ImageMask, Interpolation, Method, OctahedralKernel, Optimization, PlusPaste, ReconParams,
    Reconstructor, UpdatePolicy,
};
use render::{
    render_direct, CacheKind, Camera, Clipping, CompositeMode, Material, RenderSettings, Sampling, Shading,
    TransferFunction,
};

fn pose(origin: Vec3, x: Vec3, y: Vec3, pitch: f64) -> Mat4 {
    let n = x.cross(y).normalized();
    Mat4::from_axes(x.normalized() * pitch, y.normalized() * pitch, n * pitch, origin)
}

/// Slice poses over a 24 x 20 x 16 mm grid: parallel steps, a coincident repeat, oblique
/// tilts and a slice crossing the others.
fn sequence() -> Vec<Mat4> {
    let x = Vec3::new(1.0, 0.0, 0.0);
    let y = Vec3::new(0.0, 1.0, 0.0);
    vec![
        pose(Vec3::new(1.0, 1.0, 3.0), x, y, 0.6),
        pose(Vec3::new(1.0, 1.0, 5.0), x, y, 0.6),
        pose(Vec3::new(1.0, 1.0, 5.0), x, y, 0.6),
        pose(Vec3::new(1.0, 1.0, 6.0), Vec3::new(1.0, 0.0, 0.35), Vec3::new(0.0, 1.0, 0.1), 0.6),
        pose(Vec3::new(12.0, 0.5, 1.0), Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.1, 1.0, 0.0), 0.6),
        pose(Vec3::new(1.0, 1.0, 11.0), Vec3::new(1.0, 0.0, -0.5), y, 0.6),
    ]
}

fn image(n: usize, w: usize) -> Vec<u8> {
    (0..w * w).map(|i| ((i * 37 + n * 91) % 230 + 20) as u8).collect()
}

fn methods() -> Vec<Method> {
    vec![
        Method::Plus(PlusPaste {
            interpolation: Interpolation::NearestNeighbor,
            optimization: Optimization::Full,
            compounding: Compounding::Mean,
            ..Default::default()
        }),
        Method::Plus(PlusPaste {
            interpolation: Interpolation::Linear,
            optimization: Optimization::Full,
            compounding: Compounding::Maximum,
            ..Default::default()
        }),
        Method::Octahedral(OctahedralKernel { size_mm: [2.0, 2.0, 4.0], pixel_stride: 1 }),
        Method::Backward { max_gap_mm: 8.0 },
    ]
}

#[test]
fn incremental_equals_full_render() {
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [24, 20, 16]).expect("grid");
    let w = 32;
    let tf = TransferFunction {
        opacity: vec![[0.0, 0.0], [30.0, 0.0], [255.0, 0.6]],
        color: vec![[0.0, 0.1, 0.2, 0.9], [255.0, 1.0, 0.9, 0.3]],
        opacity_unit_mm: None,
    };
    let mut worst = 0f32;
    let mut checked = 0usize;
    for (mi, method) in methods().into_iter().enumerate() {
        for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
            for cache in [
                CacheKind::Linear,
                CacheKind::Hierarchical { arity: 2 },
                CacheKind::Hierarchical { arity: 5 },
                CacheKind::Hierarchical { arity: 16 },
            ] {
                for (clipping, sampling) in [
                    (Clipping::DBuffer, Sampling::Scalar),
                    (Clipping::CyrusBeck, Sampling::Scalar),
                    (Clipping::None, Sampling::Scalar),
                    (Clipping::DBuffer, Sampling::Shaded),
                    (Clipping::None, Sampling::Shaded),
                ] {
                    let params =
                        ReconParams { method, mask: ImageMask::default(), policy: UpdatePolicy::default(), threads: 2 };
                    let rec = Reconstructor::<u8>::new(grid, params).expect("rec");
                    let mut camera = Camera::framing(&grid.bounds(), 40, 30);
                    if mi % 2 == 1 {
                        camera.projection = render::Projection::Orthographic { height_mm: 40.0 };
                    }
                    let shading = if mi == 2 { Shading::Phong(Material::default()) } else { Shading::Value };
                    let settings = RenderSettings {
                        camera,
                        tf: tf.clone(),
                        shading,
                        mode,
                        step_voxels: 0.7,
                        clipping,
                        cache,
                        sampling,
                    };
                    let mut core = Incremental::new(rec, settings.clone());
                    core.full();
                    for (n, p) in sequence().into_iter().enumerate() {
                        let px = image(n, w);
                        let f = recon::Frame {
                            number: n as u64,
                            width: w,
                            height: w,
                            pixels: &px,
                            reference_from_image: p,
                        };
                        core.insert(&f).expect("insert");
                        let full = render_direct(&settings, &core.view());
                        for (a, b) in core.renderer().image().iter().zip(&full) {
                            for c in 0..4 {
                                let e = (a[c] - b[c]).abs();
                                worst = worst.max(e);
                                assert!(
                                    e <= 1e-4,
                                    "{method:?} {mode:?} {cache:?} {clipping:?} {sampling:?} slice {n}: {a:?} vs {b:?}"
                                );
                            }
                        }
                        checked += 1;
                    }
                }
            }
        }
    }
    eprintln!("incremental vs full: {checked} images, worst channel difference {worst:e}");
}
