//! `echo3d bench full-render` and `bench view-change`: what a full render, a view change
//! and a transfer-function edit cost on two 256^3 scenes — `speckle` (nested shapes under
//! noise: no empty space, low opacity, what ultrasound looks like) and `doll` (the analytic
//! phantom, mostly empty) — with the median of runs in one process. One JSON line per case.

use std::time::Instant;

use anyhow::Context;
use render::{
    render_direct_timed, Camera, Clipping, CompositeMode, IncrementalRenderer, Material, RenderSettings, Sampling,
    Scalars, Shading, TransferFunction, VolumeChange, VolumeView,
};

/// Voxels per axis of both scenes.
pub(crate) const N: usize = 256;

/// A benchmark volume.
pub(crate) struct Scene {
    pub(crate) name: &'static str,
    pub(crate) data: Vec<u8>,
    pub(crate) grid: geom::Grid,
}

impl Scene {
    pub(crate) fn view(&self) -> VolumeView<'_> {
        VolumeView { grid: self.grid, data: Scalars::U8(&self.data) }
    }
}

pub(crate) fn scenes() -> anyhow::Result<Vec<Scene>> {
    let s = 200.0 / N as f64;
    let grid = geom::Grid::new(geom::Vec3::ZERO, geom::Vec3::new(s, s, s), [N; 3])?;
    let doll = acquire::phantom::Scene::doll(geom::Vec3::new(100.0, 100.0, 100.0));
    Ok(vec![
        Scene { name: "speckle", data: render::phantom::speckle_volume([N; 3], 1), grid },
        Scene { name: "doll", data: doll.volume([N; 3], geom::Vec3::ZERO, geom::Vec3::new(s, s, s)), grid },
    ])
}

/// The faint transfer function: every value from 35 up faintly visible.
pub fn faint_tf() -> TransferFunction {
    TransferFunction {
        opacity: vec![[0.0, 0.0], [35.0, 0.004], [255.0, 0.1]],
        color: vec![[0.0, 0.0, 0.0, 0.0], [35.0, 0.3, 0.3, 0.3], [255.0, 1.0, 1.0, 1.0]],
        opacity_unit_mm: None,
    }
}

pub(crate) fn median(v: Vec<f64>) -> f64 {
    engine::stats::median(&v)
}

/// Resident set now and at its peak, MB (Linux; `None` elsewhere).
fn resident_mb() -> Option<(f64, f64)> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| -> Option<f64> {
        let line = status.lines().find(|l| l.starts_with(name))?;
        let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kb / 1024.0)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

fn shading_name(s: Shading) -> &'static str {
    if matches!(s, Shading::Value) {
        "value"
    } else {
        "phong"
    }
}

pub(crate) fn settings(
    grid: &geom::Grid,
    size: usize,
    mode: CompositeMode,
    shading: Shading,
    step: f64,
) -> RenderSettings {
    RenderSettings {
        camera: Camera::framing(&grid.bounds(), size, size),
        tf: TransferFunction::default(),
        shading,
        mode,
        step_voxels: step,
        clipping: Clipping::DBuffer,
        cache: render::CacheKind::default(),
        sampling: Sampling::default(),
    }
}

pub(crate) fn pool() -> anyhow::Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .thread_name(|i| format!("bench-worker-{i}"))
        .build()
        .context("building the benchmark thread pool")
}

/// `bench full-render`: `render_direct` (no cache) of both scenes, 256^2 and 512^2, over /
/// additive / MIP, value and Phong, step 0.5 and 1, 2 threads, median of 3; plus the
/// shaded (pre-classified) path on the speckle value cases for comparison.
pub fn full_render(json: bool, only: Option<&str>) -> anyhow::Result<()> {
    let pool = pool()?;
    for scene in scenes()? {
        let vol = scene.view();
        for size in [256usize, 512] {
            for mode in CompositeMode::ALL {
                for shading in [Shading::Value, Shading::Phong(Material::default())] {
                    for step in [0.5, 1.0] {
                        let base = settings(&scene.grid, size, mode, shading, step);
                        let mut samplings = vec![Sampling::Scalar];
                        if scene.name == "speckle" && matches!(shading, Shading::Value) && mode == CompositeMode::Over {
                            samplings.push(Sampling::Shaded);
                        }
                        for sampling in samplings {
                            let s = RenderSettings { sampling, ..base.clone() };
                            let path = if render::uses_scalar_path(&s, &vol) { "scalar" } else { "shaded" };
                            let name = format!(
                                "{} {size} {} {} {step} {path}",
                                scene.name,
                                mode.name(),
                                shading_name(shading)
                            );
                            if only.is_some_and(|o| !name.contains(o)) {
                                continue;
                            }
                            let (mut total, mut shade, mut cast) = (Vec::new(), Vec::new(), Vec::new());
                            for _ in 0..3 {
                                let (_, shade_ms, cast_ms) = pool.install(|| render_direct_timed(&s, &vol));
                                total.push(shade_ms + cast_ms);
                                shade.push(shade_ms);
                                cast.push(cast_ms);
                            }
                            let (total, shade, cast) = (median(total), median(shade), median(cast));
                            let (fine_pct, coarse_pct) = visible_pct(&scene, &s);
                            let (rss, peak) = resident_mb().unwrap_or((f64::NAN, f64::NAN));
                            let line = serde_json::json!({
                                "bench": "full-render", "scene": scene.name, "volume": [N, N, N], "image": [size, size],
                                "threads": 2, "mode": mode.name(), "shading": shading_name(shading), "step_voxels": step,
                                "sampling": path, "total_ms": total, "shade_ms": shade, "raycast_ms": cast, "runs": 3,
                                "cache_bytes": 0, "resident_mb": rss, "peak_resident_mb": peak,
                                "visible_blocks_pct": fine_pct, "visible_coarse_blocks_pct": coarse_pct,
                            });
                            if json {
                                crate::emit!("{line}");
                            } else {
                                crate::emit!(
                                    "{:>7} {size}^2 {:>8} {:>5} step {step} {path:>6}: {total:7.1} ms (prepare {shade:.1}, cast {cast:.1}; visible blocks {fine_pct:.0} %, coarse {coarse_pct:.0} %)",
                                    scene.name, mode.name(), shading_name(shading)
                                );
                            }
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

/// Percent of the fine and the coarse blocks that are visible under `s`'s transfer function.
fn visible_pct(scene: &Scene, s: &RenderSettings) -> (f64, f64) {
    use render::scalar::{visibility, BlockRanges, ScalarTable};
    let ranges = BlockRanges::new(&scene.data, scene.grid.dims);
    let step_mm = s.step_voxels * scene.grid.min_spacing_mm();
    let v = visibility(&ranges, &ScalarTable::new(&s.tf, step_mm, scene.grid.min_spacing_mm()));
    let pct = |f: &[u8]| 100.0 * f.iter().filter(|&&x| x != 0).count() as f64 / f.len().max(1) as f64;
    (pct(&v.block), pct(&v.coarse))
}

/// A slice-shaped change through the middle of the volume (what one frame does).
fn middle_slab(grid: &geom::Grid) -> VolumeChange {
    let b = grid.bounds();
    let z = 0.5 * (b.min.z + b.max.z);
    let quad = |z: f64| geom::Quad {
        corners: [
            geom::Vec3::new(b.min.x, b.min.y, z),
            geom::Vec3::new(b.max.x, b.min.y, z),
            geom::Vec3::new(b.max.x, b.max.y, z),
            geom::Vec3::new(b.min.x, b.max.y, z),
        ],
    };
    let k = ((z - grid.origin_mm.z) / grid.spacing_mm.z) as i64;
    VolumeChange {
        voxels: geom::VoxelBox { lo: [0, 0, k - 1], hi: [grid.dims[0] as i64 - 1, grid.dims[1] as i64 - 1, k + 1] },
        slabs: vec![geom::Slab { prev: quad(z - grid.spacing_mm.z), curr: quad(z + grid.spacing_mm.z) }],
        reach_mm: 0.0,
    }
}

/// `bench view-change`: what the GUI pays per interaction on both scenes, 256^2 and
/// 512^2, step 0.5 and 1, 2 threads, median of 5: `orbit-preview` (a 10-degree orbit at
/// half resolution, shown while the mouse moves), `orbit-refined` (the full-quality image
/// when it stops), `tf-edit` (a transfer-function edit at full resolution) and
/// `tf-edit-preview`, `first-update` (the first frame after a view change: fills the ray
/// cache), `update` (a frame after that), `tf-edit-sweep` (a TF edit with the cache in
/// place, as during a sweep: recomposited from the cache when the edit shows no skipped
/// block), `prepare-cache` (what an idle worker does after a view change) and
/// `tf-edit-idle` (a TF edit after it); Phong included. A third scene, `speckle-faint`,
/// is the speckle volume under [`faint_tf`] (most of the value range faintly visible: few
/// empty blocks, rays rarely terminate early).
pub fn view_change(json: bool, only: Option<&str>) -> anyhow::Result<()> {
    let pool = pool()?;
    let scenes = scenes()?;
    let faint = scenes.iter().filter(|s| s.name == "speckle").map(|s| ("speckle-faint", s, Some(faint_tf())));
    let cases: Vec<(&str, &Scene, Option<TransferFunction>)> =
        scenes.iter().map(|s| (s.name, s, None)).chain(faint).collect();
    for (scene_name, scene, tf) in cases {
        let vol = scene.view();
        for size in [256usize, 512] {
            for step in [0.5, 1.0] {
                for shading in [Shading::Value, Shading::Phong(Material::default())] {
                    let name = format!("{scene_name} {size} {step} {}", shading_name(shading));
                    if only.is_some_and(|o| !name.contains(o)) {
                        continue;
                    }
                    let mut base = settings(&scene.grid, size, CompositeMode::Over, shading, step);
                    if let Some(tf) = &tf {
                        base.tf = tf.clone();
                    }
                    let mut moved = base.clone();
                    let c = &mut moved.camera;
                    let r = geom::Mat4::rotation(c.up, 10f64.to_radians());
                    c.eye = c.target + r.transform_vector(c.eye - c.target);
                    let mut preview = moved.clone();
                    preview.camera.width = size / 2;
                    preview.camera.height = size / 2;
                    let mut edited = base.clone();
                    edited.tf.opacity[2][1] *= 1.5;
                    let mut edited_preview = edited.clone();
                    edited_preview.camera = preview.camera;
                    let change = middle_slab(&scene.grid);
                    let mut times: Vec<(&str, Vec<f64>)> = [
                        "orbit-preview",
                        "orbit-refined",
                        "tf-edit",
                        "tf-edit-preview",
                        "first-update",
                        "update",
                        "tf-edit-sweep",
                        "prepare-cache",
                        "tf-edit-idle",
                    ]
                    .into_iter()
                    .map(|n| (n, Vec::new()))
                    .collect();
                    let mut cache_bytes = 0usize;
                    let scalar = render::uses_scalar_path(&base, &vol);
                    pool.install(|| {
                        let mut r = IncrementalRenderer::new(base.clone(), &vol);
                        r.full(&vol);
                        for _ in 0..5 {
                            if scalar {
                                let t0 = Instant::now();
                                let _ = r.preview(&preview, &vol);
                                times[0].1.push(t0.elapsed().as_secs_f64() * 1e3);
                            }
                            let t0 = Instant::now();
                            if r.reconfigure(&moved, &vol).is_none() {
                                r = IncrementalRenderer::new(moved.clone(), &vol);
                                r.full(&vol);
                            }
                            times[1].1.push(t0.elapsed().as_secs_f64() * 1e3);
                            if scalar {
                                let t0 = Instant::now();
                                let _ = r.preview(&edited_preview, &vol);
                                times[3].1.push(t0.elapsed().as_secs_f64() * 1e3);
                                let t0 = Instant::now();
                                let _ = r.reconfigure(&edited, &vol);
                                times[2].1.push(t0.elapsed().as_secs_f64() * 1e3);
                            }
                            let t0 = Instant::now();
                            r.update(&vol, &change);
                            times[4].1.push(t0.elapsed().as_secs_f64() * 1e3);
                            let t0 = Instant::now();
                            r.update(&vol, &change);
                            times[5].1.push(t0.elapsed().as_secs_f64() * 1e3);
                            cache_bytes = r.cache_bytes();
                            if scalar {
                                // A TF edit with the cache in place (during a sweep).
                                let back = RenderSettings { tf: base.tf.clone(), ..r.settings().clone() };
                                let t0 = Instant::now();
                                let _ = r.reconfigure(&back, &vol);
                                times[6].1.push(t0.elapsed().as_secs_f64() * 1e3);
                            }
                            if scalar {
                                // An idle worker makes the cache after a view change; the
                                // next TF edit recomposites.
                                let _ = r.reconfigure(&moved, &vol);
                                let t0 = Instant::now();
                                r.prepare_cache(&vol);
                                times[7].1.push(t0.elapsed().as_secs_f64() * 1e3);
                                let t0 = Instant::now();
                                let _ = r.reconfigure(&RenderSettings { tf: edited.tf.clone(), ..moved.clone() }, &vol);
                                times[8].1.push(t0.elapsed().as_secs_f64() * 1e3);
                            }
                            // Back to the start for the next run.
                            if r.reconfigure(&base, &vol).is_none() {
                                r = IncrementalRenderer::new(base.clone(), &vol);
                                r.full(&vol);
                            }
                        }
                    });
                    let case = Case { scene: scene_name, size, step, shading, scalar, cache_bytes };
                    emit_view_change(json, &case, times);
                }
            }
        }
    }
    Ok(())
}

/// One view-change case: what its JSON lines name.
struct Case<'a> {
    scene: &'a str,
    size: usize,
    step: f64,
    shading: Shading,
    scalar: bool,
    cache_bytes: usize,
}

/// One line per change of `times` (its median), with the process's resident memory.
fn emit_view_change(json: bool, case: &Case<'_>, times: Vec<(&str, Vec<f64>)>) {
    let Case { scene, size, step, shading, scalar, cache_bytes } = *case;
    let (rss, peak) = resident_mb().unwrap_or((f64::NAN, f64::NAN));
    for (change, t) in times {
        if t.is_empty() {
            continue;
        }
        let m = median(t);
        let line = serde_json::json!({
            "bench": "view-change", "scene": scene, "volume": [N, N, N], "image": [size, size],
            "threads": 2, "mode": "over", "shading": shading_name(shading), "step_voxels": step,
            "sampling": if scalar { "scalar" } else { "shaded" }, "change": change,
            "median_ms": m, "total_ms": m, "runs": 5, "cache_bytes": cache_bytes,
            "resident_mb": rss, "peak_resident_mb": peak,
        });
        if json {
            crate::emit!("{line}");
        } else {
            crate::emit!("{scene:>13} {size}^2 step {step} {:>5} {change:>15}: {m:7.1} ms", shading_name(shading));
        }
    }
}
