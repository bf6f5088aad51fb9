//! `echo3d bench tradeoff`: what each speed/accuracy knob costs and buys, one knob at a
//! time with the others at their defaults, on the doll phantom with its analytic ground
//! truth (the speckled echo field the frames sample, fixed in space).
//!
//! Workload: 100 slices of 256 x 256 pixels (0.39 mm) 1 mm apart through the central
//! 100 mm cube of the doll, a slight wobble as a hand gives; the grid covers that cube.
//! Per point: `ms_per_slice` (insert + incremental render update, mean over the sweep),
//! `full_render_ms` (median of 3), `rmse` of the reconstruction against the echo field at
//! the voxel centres over the voxels some frame reached, `coverage` (that fraction),
//! `psnr_db` of the final image against the f64 reference render (trilinear, step 0.1 of
//! a 0.5 mm voxel) of the ground truth on a 0.5 mm grid with the same camera and transfer
//! function (so it is the error a user sees: reconstruction and rendering together),
//! `render_psnr_db` against the same reference render of the reconstructed volume itself
//! (the rendering's own error), and `bytes` (volume buffers + ray cache).

use std::time::Instant;

use acquire::phantom::Scene;
use engine::Incremental;
use geom::{Aabb, Grid, Mat4, Vec3};
use recon::{Frame, HoleFill, Method, OctahedralKernel, ReconParams, Reconstructor, UpdatePolicy};
use render::spans::RaySpans;
use render::{CacheKind, Camera, RenderSettings, Rgba, Sampling, TransferFunction};

/// One knob setting.
struct Point {
    knob: &'static str,
    value: String,
    recon: ReconParams,
    spacing_mm: f64,
    settings: RenderSettings,
    /// PLUS hole filling after the sweep (the error then counts every voxel it filled).
    fill: Option<HoleFill>,
}

fn sweep_poses(n: usize, size: usize) -> Vec<Mat4> {
    let pitch = 100.0 / size as f64;
    (0..n)
        .map(|s| {
            let y = 50.5 + s as f64 * (99.0 / (n - 1) as f64);
            let tilt = 0.03 * ((s as f64) * 0.7).sin();
            let x_axis = Vec3::new(1.0, tilt, 0.0).normalized() * pitch;
            let y_axis = Vec3::new(0.0, -0.02, -1.0).normalized() * pitch;
            let n = x_axis.cross(y_axis).normalized() * pitch;
            Mat4::from_axes(x_axis, y_axis, n, Vec3::new(50.0, y, 150.0))
        })
        .collect()
}

fn psnr_db(a: &[Rgba], b: &[Rgba]) -> f64 {
    let n = (a.len() * 4).max(1) as f64;
    let mse: f64 =
        a.iter().zip(b).map(|(x, y)| (0..4).map(|c| ((x[c] - y[c]) as f64).powi(2)).sum::<f64>()).sum::<f64>() / n;
    if mse <= 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / mse).log10()
    }
}

/// The sweep every point reconstructs: the doll, its central cube, the slices.
struct Workload {
    scene: Scene,
    cube: Aabb,
    size: usize,
    poses: Vec<Mat4>,
    images: Vec<Vec<u8>>,
}

/// The points measured: each knob's values, the others at the defaults.
fn knob_points(defaults: &RenderSettings, camera: impl Fn(usize) -> Camera) -> anyhow::Result<Vec<Point>> {
    let threads = engine::stats::available_threads();
    let recon_default = ReconParams::with_method(Method::BACKWARD, threads);
    let plus = |k: recon::MethodKind| ReconParams::with_method(k.with_defaults(recon::PlusPaste::default()), threads);
    let kernel = |size_mm: [f64; 3]| {
        ReconParams::with_method(Method::Octahedral(OctahedralKernel { size_mm, pixel_stride: 0 }), threads)
    };
    let point = |knob, value: String| Point {
        knob,
        value,
        recon: recon_default,
        spacing_mm: 1.0,
        settings: defaults.clone(),
        fill: None,
    };
    let mut points = vec![
        point("method", "backward".into()),
        Point { recon: plus(recon::MethodKind::Nn), ..point("method", "plus-nn".into()) },
        Point {
            recon: plus(recon::MethodKind::Nn),
            fill: Some(HoleFill::Stick { length_limit: 9, sticks_to_use: 1 }),
            ..point("method", "plus-nn+stick-fill".into())
        },
        Point { recon: plus(recon::MethodKind::Linear), ..point("method", "plus-linear".into()) },
        Point { recon: kernel([1.5, 1.5, 3.0]), ..point("method", "octahedral-1.5x1.5x3".into()) },
        Point { recon: kernel([3.0, 3.0, 6.0]), ..point("method", "octahedral-3x3x6".into()) },
        Point { recon: kernel([6.0, 6.0, 12.0]), ..point("method", "octahedral-6x6x12".into()) },
    ];
    for s in [0.5, 2.0] {
        points.push(Point { spacing_mm: s, ..point("spacing_mm", format!("{s}")) });
    }
    points.push(point("spacing_mm", "1".into()));
    for st in [0.25, 0.5, 1.0, 2.0] {
        points.push(Point {
            settings: RenderSettings { step_voxels: st, ..defaults.clone() },
            ..point("step_voxels", format!("{st}"))
        });
    }
    for a in [0usize, 2, 4, 8, 16] {
        let cache = CacheKind::from_arity(a).map_err(|e| anyhow::anyhow!(e))?;
        let name = if a == 0 { "linear".to_string() } else { a.to_string() };
        points.push(Point { settings: RenderSettings { cache, ..defaults.clone() }, ..point("hrc_arity", name) });
    }
    for px in [256usize, 512] {
        points.push(Point {
            settings: RenderSettings { camera: camera(px), ..defaults.clone() },
            ..point("image_px", px.to_string())
        });
    }
    for (name, sampling) in [("scalar", Sampling::Scalar), ("shaded", Sampling::Shaded)] {
        points.push(Point {
            settings: RenderSettings { sampling, ..defaults.clone() },
            ..point("sampling", name.into())
        });
    }
    for pr in engine::presets::PRESETS {
        points.push(Point {
            spacing_mm: pr.spacing_mm,
            settings: RenderSettings { step_voxels: pr.step_voxels, sampling: pr.sampling, ..defaults.clone() },
            ..point("preset", pr.name.into())
        });
    }
    for (name, policy) in [
        ("weighted-average-64", UpdatePolicy::default()),
        ("weighted-average-inf", UpdatePolicy::WeightedAverage { half_life_frames: f32::INFINITY }),
        ("complete-replace-8", UpdatePolicy::CompleteReplace { stale_after_frames: 8 }),
    ] {
        let recon = ReconParams { policy, ..kernel([3.0, 3.0, 6.0]) };
        points.push(Point { recon, ..point("update_policy (octahedral)", name.into()) });
    }
    Ok(points)
}

/// Reconstructs and renders the sweep at point `p`: its figures as one JSON line.
fn measure(
    p: &Point,
    w: &Workload,
    reference: &mut impl FnMut(usize) -> Vec<Rgba>,
) -> anyhow::Result<serde_json::Value> {
    let grid = Grid::covering(&w.cube, p.spacing_mm)?;
    let truth = w.scene.volume(grid.dims, grid.origin_mm, grid.spacing_mm);
    let rec = Reconstructor::<u8>::new(grid, p.recon)?;
    let mut core = Incremental::new(rec, p.settings.clone());
    core.full();
    let t0 = Instant::now();
    let mut inserted = 0usize;
    for (n, (pose, px)) in w.poses.iter().zip(&w.images).enumerate() {
        let f = Frame { number: n as u64, width: w.size, height: w.size, pixels: px, reference_from_image: *pose };
        if core.insert(&f).is_ok() {
            inserted += 1;
        }
    }
    let ms_per_slice = t0.elapsed().as_secs_f64() * 1e3 / inserted.max(1) as f64;
    let mut full = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        core.full();
        full.push(t.elapsed().as_secs_f64() * 1e3);
    }
    full.sort_by(f64::total_cmp);
    let buffer = core.recon().buffer();
    // Hole filling (PLUS, offline): the filled voxels count as covered from then on.
    let filled = p.fill.map(|f| core.recon().filled(&[f], None).map(|(v, _)| v)).transpose()?;
    let values = filled.as_deref().unwrap_or(&buffer.values);
    let (mut se, mut reached) = (0f64, 0u64);
    for (i, (&v, &a)) in values.iter().zip(&buffer.acc).enumerate() {
        if a != 0 || (filled.is_some() && v != 0) {
            se += (v as f64 - truth[i] as f64).powi(2);
            reached += 1;
        }
    }
    let rmse = (se / reached.max(1) as f64).sqrt();
    let coverage = reached as f64 / buffer.values.len().max(1) as f64;
    let reference = reference(p.settings.camera.width);
    // With hole filling the picture is of the filled volume.
    let image = match &filled {
        Some(v) => {
            let view = render::VolumeView { grid, data: render::Scalars::U8(v) };
            render::render_direct(&p.settings, &view)
        }
        None => core.renderer().image().to_vec(),
    };
    let psnr = psnr_db(&image, &reference);
    // The rendering's own error: against the f64 reference (step 0.1 voxel) of the same
    // reconstructed volume (the shaded path is compared with the scalar reference too:
    // what it loses by interpolating classified colours shows here).
    let own = {
        let spans = RaySpans::new(&p.settings.camera, &grid.bounds(), 0.1 * grid.min_spacing_mm());
        render::render_scalar_reference(values, &grid, &spans, &p.settings.tf, p.settings.mode, None)
    };
    let render_psnr = psnr_db(&image, &own);
    let b = core.recon().buffer();
    let volume_bytes = b.values.len() + 2 * b.acc.len() + 4 * (b.sum.len() + b.weight.len() + b.age.len());
    let bytes = volume_bytes + core.renderer().cache_bytes();
    let line = serde_json::json!({
        "bench": "tradeoff", "knob": p.knob, "value": p.value, "ms_per_slice": ms_per_slice,
        "full_render_ms": full[1], "rmse": rmse, "psnr_db": psnr, "render_psnr_db": render_psnr,
        "coverage": coverage, "bytes": bytes,
        "grid": grid.dims, "slices": inserted, "image": [p.settings.camera.width, p.settings.camera.height],
    });
    Ok(line)
}

/// `bench tradeoff [--json] [--only KNOB]`.
pub fn tradeoff(json: bool, only: Option<&str>, plots: Option<&std::path::Path>) -> anyhow::Result<()> {
    let t_all = Instant::now();
    let scene = Scene::doll(Vec3::new(100.0, 100.0, 100.0));
    let cube = Aabb { min: Vec3::new(50.0, 50.0, 50.0), max: Vec3::new(150.0, 150.0, 150.0) };
    let size = 256;
    let poses = sweep_poses(100, size);
    let images: Vec<Vec<u8>> = poses.iter().map(|p| scene.slice(p, size, size)).collect();
    let w = Workload { scene, cube, size, poses, images };
    // Opacity per mm, not per voxel: images at every spacing are comparable.
    let tf = TransferFunction { opacity_unit_mm: Some(1.0), ..TransferFunction::default() };
    let camera = |px: usize| Camera::framing(&cube, px, px);
    let defaults = RenderSettings { tf: tf.clone(), ..engine::session::default_render(&cube, 256, 256) };
    let points = knob_points(&defaults, camera)?;
    // The reference: the ground truth on a 0.5 mm grid, f64, step 0.1 voxel, per image size.
    let fine = Grid::covering(&cube, 0.5)?;
    let truth_fine = w.scene.volume(fine.dims, fine.origin_mm, fine.spacing_mm);
    let mut references: Vec<(usize, Vec<Rgba>)> = Vec::new();
    let mut reference = |px: usize| -> Vec<Rgba> {
        if let Some((_, r)) = references.iter().find(|(p, _)| *p == px) {
            return r.clone();
        }
        let cam = camera(px);
        let spans = RaySpans::new(&cam, &fine.bounds(), 0.1 * fine.min_spacing_mm());
        let r = render::render_scalar_reference(&truth_fine, &fine, &spans, &tf, defaults.mode, None);
        references.push((px, r.clone()));
        r
    };
    let mut measured = Vec::new();
    for p in points.iter().filter(|p| only.is_none_or(|o| p.knob.contains(o))) {
        let line = measure(p, &w, &mut reference)?;
        let f = |k: &str| line[k].as_f64().unwrap_or(f64::NAN);
        let (ms_per_slice, psnr) = (f("ms_per_slice"), f("psnr_db"));
        measured.push(crate::plot::PlotPoint {
            knob: p.knob.to_string(),
            value: p.value.clone(),
            ms_per_slice,
            psnr_db: psnr,
        });
        if json {
            crate::emit!("{line}");
        } else {
            crate::emit!(
                "{:>28} {:>22}: {:7.2} ms/slice, full {:7.1} ms, RMSE {:6.2}, PSNR {:5.1} dB (render {:5.1}), coverage {:5.1} %, {:7.1} MB",
                p.knob,
                p.value,
                ms_per_slice,
                f("full_render_ms"),
                f("rmse"),
                psnr,
                f("render_psnr_db"),
                100.0 * f("coverage"),
                f("bytes") / 1e6
            );
        }
    }
    // Where the presets land: on the Pareto front of everything measured, or not.
    let front = crate::plot::pareto_front(&measured);
    for m in measured.iter().filter(|m| m.knob == "preset") {
        let on = front.iter().any(|f| f.knob == m.knob && f.value == m.value);
        let line = serde_json::json!({"bench": "tradeoff", "preset": m.value, "on_pareto_front": on,
            "ms_per_slice": m.ms_per_slice, "psnr_db": m.psnr_db});
        if json {
            crate::emit!("{line}");
        } else {
            crate::emit!("preset {:>8}: {}on the Pareto front", m.value, if on { "" } else { "not " });
        }
    }
    if let Some(dir) = plots {
        for f in crate::plot::plot_knobs(&measured, dir)? {
            eprintln!("wrote {}", f.display());
        }
    }
    if !json {
        crate::emit!("tradeoff: {:.0} s", t_all.elapsed().as_secs_f64());
    }
    Ok(())
}
