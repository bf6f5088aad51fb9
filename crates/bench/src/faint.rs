//! `bench full-render`'s faint-speckle and scale cases: the speckle volume under a
//! transfer function that keeps most of the value range faintly visible (opacity 0.004 at
//! value 35 rising to 0.1 at 255, as the comparison with VTK's CPU ray caster used: few
//! blocks are empty and rays rarely terminate early), 256^3 into 512^2, and the scale
//! case, a 512^3 speckle volume into 1024^2; step 0.5, over and MIP, 2 threads, median of
//! 3. Each line reports the samples inside the volume, those interpolated and skipped, and
//! nanoseconds per interpolated sample per core; a scale line also its time over the
//! 512^2 case's of the same run.

use render::{render_direct_timed, sample_counts, CompositeMode, Shading};

use crate::full_render::{faint_tf, median, settings};

/// Runs the cases `only` selects (names "speckle-faint 512 MODE" and "scale 1024 MODE").
/// A scale case runs its speckle-faint case first, in the same minute of the machine,
/// and reports its time as a multiple of it (`times_the_512_case`, the target's figure).
pub fn run(json: bool, only: Option<&str>) -> anyhow::Result<()> {
    let pool = &crate::full_render::pool()?;
    let selected = |name: &str| only.is_none_or(|o| name.contains(o));
    // The 512^2 total of each mode, for the scale case of the same mode.
    let mut faint_ms: Vec<(CompositeMode, f64)> = Vec::new();
    for (scene, n, size) in [("speckle-faint", 256usize, 512usize), ("scale", 512, 1024)] {
        let wanted = |mode: CompositeMode| {
            let name = |scene: &str, size: usize| format!("{scene} {size} {}", mode.name());
            selected(&name(scene, size)) || (scene == "speckle-faint" && selected(&name("scale", 1024)))
        };
        if ![CompositeMode::Over, CompositeMode::Mip].into_iter().any(wanted) {
            continue;
        }
        let s = 200.0 / n as f64;
        let grid = geom::Grid::new(geom::Vec3::ZERO, geom::Vec3::new(s, s, s), [n; 3])?;
        let data = pool.install(|| render::phantom::speckle_volume([n; 3], 1));
        let vol = render::VolumeView { grid, data: render::Scalars::U8(&data) };
        for mode in [CompositeMode::Over, CompositeMode::Mip] {
            let name = format!("{scene} {size} {}", mode.name());
            if !wanted(mode) {
                continue;
            }
            let st = render::RenderSettings { tf: faint_tf(), ..settings(&grid, size, mode, Shading::Value, 0.5) };
            let (mut total, mut cast) = (Vec::new(), Vec::new());
            for _ in 0..3 {
                let (_, shade_ms, cast_ms) = pool.install(|| render_direct_timed(&st, &vol));
                total.push(shade_ms + cast_ms);
                cast.push(cast_ms);
            }
            let (total, cast) = (median(total), median(cast));
            let times_the_512_case = match scene {
                "scale" => faint_ms.iter().find(|(m, _)| *m == mode).map(|&(_, ms)| total / ms.max(1e-9)),
                _ => {
                    faint_ms.push((mode, total));
                    None
                }
            };
            let counts = pool.install(|| sample_counts(&st, &vol)).unwrap_or_default();
            let ns = cast * 1e6 * 2.0 / counts.taken.max(1) as f64;
            let skipped = counts.in_box - counts.taken;
            // Memory: the renderer's state and, for the incremental renderer, its ray cache
            // (`render::budget`'s estimate), against the machine's budget.
            let (direct_bytes, cached_bytes) = render::budget::estimate_bytes(&st, &grid);
            let budget = geom::budget::memory_budget_bytes().unwrap_or(0);
            let volume_bytes = data.len() as u64;
            let per_voxel = (volume_bytes + direct_bytes) as f64 / grid.voxel_count() as f64;
            let per_cached_sample = (cached_bytes - direct_bytes) as f64 / counts.in_box.max(1) as f64;
            let line = serde_json::json!({
                "bench": "full-render", "scene": scene, "volume": [n, n, n], "image": [size, size], "threads": 2,
                "mode": mode.name(), "shading": "value", "step_voxels": 0.5, "sampling": "scalar", "tf": "faint", "simd": render::simd_level(),
                "total_ms": total, "raycast_ms": cast, "runs": 3, "samples_in_box": counts.in_box,
                "samples_taken": counts.taken, "samples_skipped": skipped, "ns_per_sample_per_core": ns,
                "volume_bytes": volume_bytes, "state_bytes_direct": direct_bytes, "state_bytes_with_cache": cached_bytes,
                "bytes_per_voxel": per_voxel, "bytes_per_cached_sample": per_cached_sample,
                "memory_budget_bytes": budget, "within_budget_with_cache": volume_bytes + cached_bytes <= budget,
                "times_the_512_case": times_the_512_case,
            });
            if json {
                crate::emit!("{line}");
            } else {
                let times = times_the_512_case.map(|x| format!(", {x:.2}x the 512^2 case")).unwrap_or_default();
                crate::emit!(
                    "{name}: {total:.1} ms (cast {cast:.1}{times}); {} M samples taken of {} M in the volume ({:.0} % skipped), {ns:.1} ns a sample a core; {:.0} MB with the ray cache ({per_voxel:.2} B a voxel, {per_cached_sample:.2} B a cached sample; budget {:.0} MB)",
                    counts.taken / 1_000_000,
                    counts.in_box / 1_000_000,
                    100.0 * skipped as f64 / counts.in_box.max(1) as f64,
                    (volume_bytes + cached_bytes) as f64 / 1e6,
                    budget as f64 / 1e6
                );
            }
        }
    }
    Ok(())
}
