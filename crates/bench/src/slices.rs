//! `bench slices`: the slice views and picking, 2 threads, one JSON line per case.
//! - `orthogonal-3x512-full`: three orthogonal 512 x 512 trilinear reslices through the
//!   middle of the 256^3 speckle volume (the planes cover it, 200 mm over 512 pixels),
//!   median of 9; target <= 2 ms for the three.
//! - `orthogonal-3x512-incremental-w2`: the same three slices of the W2 sweep's live grid
//!   (0.5 mm) kept up to date through its 300 frames (with the reached mask, as the live
//!   worker does), median per inserted frame; target <= 0.5 ms.
//! - `pick`: the point under a pixel of the 512^2 speckle view with the ray cache filled,
//!   median over 64 pixels across the image; target <= 1 ms.

use std::time::Instant;

use render::reslice::{reslice, reslice_into, reslice_many_into, Interpolation, LiveSlice, Orientation, Plane};

use crate::full_render::{median, pool, scenes, N};

/// Runs the cases `only` selects.
pub fn run(json: bool, only: Option<&str>) -> anyhow::Result<()> {
    let pool = pool()?;
    let wanted = |case: &str| only.is_none_or(|o| case.contains(o));
    if wanted("orthogonal-3x512-full") {
        pool.install(|| full(json))?;
    }
    if wanted("orthogonal-3x512-incremental-w2") {
        pool.install(|| incremental(json))?;
    }
    if wanted("pick") {
        pool.install(|| pick(json))?;
    }
    Ok(())
}

fn emit(json: bool, line: serde_json::Value, text: String) {
    if json {
        crate::emit!("{line}");
    } else {
        crate::emit!("{text}");
    }
}

/// The three orthogonal planes of `grid` through its middle, 512 x 512 over its longest
/// extent.
fn planes(grid: &geom::Grid) -> Vec<Plane> {
    let b = grid.bounds();
    let extent = (0..3).map(|a| b.max.get(a) - b.min.get(a)).fold(0.0, f64::max);
    Orientation::ALL
        .into_iter()
        .map(|o| {
            let p = Plane::of_grid_at(grid, o, None);
            Plane { spacing_mm: [extent / 512.0; 2], width: 512, height: 512, ..p }
        })
        .collect()
}

fn full(json: bool) -> anyhow::Result<()> {
    let case = "orthogonal-3x512-full";
    let scenes = scenes()?;
    let scene = &scenes[0];
    let vol = scene.view();
    let planes = planes(&scene.grid);
    // Into the slices' buffers in one parallel pass, as the live views reslice.
    let mut slices: Vec<_> = planes.iter().map(|p| reslice(&vol, None, p, Interpolation::Linear, None)).collect();
    let mut times = Vec::new();
    for _ in 0..9 {
        let t0 = Instant::now();
        let mut jobs: Vec<_> = planes.iter().copied().zip(slices.iter_mut()).collect();
        reslice_many_into(&vol, None, &mut jobs, Interpolation::Linear, None);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let reached: usize = slices.iter().map(|s| s.reached_count()).sum();
    let per_plane: Vec<f64> = planes
        .iter()
        .map(|p| {
            let t: Vec<f64> = (0..9)
                .map(|_| {
                    let t0 = Instant::now();
                    reslice_into(&vol, None, p, Interpolation::Linear, None, &mut slices[0]);
                    t0.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            median(t)
        })
        .collect();
    let m = median(times);
    let line = serde_json::json!({"bench": "slices", "case": case, "scene": scene.name, "volume": [N, N, N],
        "per_plane_ms": per_plane,
        "planes": 3, "size": [512, 512], "threads": 2, "median_ms": m, "reached": reached, "target_ms": 2.0});
    emit(json, line, format!("slices {case}: {m:.2} ms ({reached} pixels reached; target <= 2 ms)"));
    Ok(())
}

fn incremental(json: bool) -> anyhow::Result<()> {
    let case = "orthogonal-3x512-incremental-w2";
    let crate::pipeline::W2Frames { grid, width, height, frames } = crate::pipeline::w2_frames()?;
    let params = recon::ReconParams::with_method(recon::Method::BACKWARD, 2);
    let mut rec = recon::Reconstructor::<u8>::new(grid, params)?;
    let mut live: Vec<LiveSlice> = planes(&grid)
        .into_iter()
        .map(|p| {
            LiveSlice::new(&engine::volume_view(rec.buffer()), Some(&rec.buffer().acc), p, Interpolation::Linear, None)
        })
        .collect();
    let (mut times, mut pixels) = (Vec::new(), 0usize);
    for (i, (pose, px)) in frames.iter().enumerate() {
        let frame = recon::Frame { number: i as u64, width, height, pixels: px, reference_from_image: *pose };
        let Some(dirty) = rec.insert(&frame)?.dirty else { continue };
        let t0 = Instant::now();
        let vol = engine::volume_view(rec.buffer());
        for l in &mut live {
            pixels += l.update(&vol, Some(&rec.buffer().acc), &dirty.voxels);
        }
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let updates = times.len();
    let p99 = engine::stats::percentile(&engine::stats::sorted(times.clone()), 0.99);
    let m = median(times);
    let per_frame = pixels as f64 / updates.max(1) as f64;
    let line = serde_json::json!({"bench": "slices", "case": case, "grid": grid.dims, "planes": 3,
        "size": [512, 512], "threads": 2, "frames": updates, "median_ms": m, "p99_ms": p99,
        "pixels_per_frame": per_frame, "target_ms": 0.5});
    emit(
        json,
        line,
        format!("slices {case}: {m:.3} ms per frame (p99 {p99:.3}; {per_frame:.0} pixels resliced; target <= 0.5 ms)"),
    );
    Ok(())
}

fn pick(json: bool) -> anyhow::Result<()> {
    let case = "pick";
    let scenes = scenes()?;
    let scene = &scenes[0];
    let vol = scene.view();
    let settings =
        render::ViewSpec { width: 512, height: 512, ..render::ViewSpec::default() }.to_settings(&scene.grid)?;
    let mut r = render::IncrementalRenderer::new(settings, &vol);
    r.full(&vol);
    r.prepare_cache(&vol);
    let (mut times, mut hits, mut cached) = (Vec::new(), 0usize, 0usize);
    for k in 0..64usize {
        let (x, y) = (32 + (k % 8) * 56, 32 + (k / 8) * 56);
        let t0 = Instant::now();
        let p = r.pick(x, y, &vol);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        hits += p.is_some() as usize;
        cached += p.is_some_and(|p| p.from_cache) as usize;
    }
    let m = median(times);
    let line = serde_json::json!({"bench": "slices", "case": case, "scene": scene.name, "size": [512, 512],
        "picks": 64, "hits": hits, "from_cache": cached, "median_ms": m, "target_ms": 1.0});
    emit(json, line, format!("slices {case}: {m:.4} ms ({hits} of 64 hit, {cached} from the cache; target <= 1 ms)"));
    Ok(())
}
