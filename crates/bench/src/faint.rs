//! `bench full-render`'s faint-speckle and scale cases: the speckle volume under a
//! transfer function that keeps most of the value range faintly visible (opacity 0.004 at
//! value 35 rising to 0.1 at 255, as the comparison with VTK's CPU ray caster used: few
//! blocks are empty and rays rarely terminate early), 256^3 into 512^2, and the scale
//! case, a 512^3 speckle volume into 1024^2; step 0.5, over and MIP, 2 threads. Each line
//! reports the samples inside the volume, those interpolated and skipped, and nanoseconds
//! per interpolated sample per core; a scale line also its time over the 512^2 case's.
//!
//! The scale target is a ratio of two times, and this machine's speed drifts by more than
//! the margin from one minute to the next; so a scale case renders the two volumes in
//! turn, five pairs, and its figure is the median of the pairs' ratios (each pair within a
//! second or two of the machine), beside the ratio of the two cases' best renders. The
//! 512^2 render of a pair follows an untimed one, so that its volume is in the last level
//! cache as in a run of its own (after the scale render it is not: 25-40 % slower).

use render::{render_direct_timed, sample_counts, CompositeMode, RenderSettings, Shading, VolumeView};

use crate::full_render::{faint_tf, median, settings};

/// Renders of a case that alternates with the scale case (pairs) or stands alone.
const RUNS_ALONE: usize = 3;
/// Pairs of renders (512^2 case, then the scale case) a scale figure is made of.
const PAIRS: usize = 5;

/// One of the two volumes: the speckle-faint case's or the scale case's.
struct Case {
    scene: &'static str,
    n: usize,
    size: usize,
    grid: geom::Grid,
    data: Vec<u8>,
}

impl Case {
    fn new(scene: &'static str, n: usize, size: usize, pool: &rayon::ThreadPool) -> anyhow::Result<Self> {
        let s = 200.0 / n as f64;
        let grid = geom::Grid::new(geom::Vec3::ZERO, geom::Vec3::new(s, s, s), [n; 3])?;
        let data = pool.install(|| render::phantom::speckle_volume([n; 3], 1));
        Ok(Case { scene, n, size, grid, data })
    }

    fn name(&self, mode: CompositeMode) -> String {
        format!("{} {} {}", self.scene, self.size, mode.name())
    }

    fn view(&self) -> VolumeView<'_> {
        VolumeView { grid: self.grid, data: render::Scalars::U8(&self.data) }
    }

    fn settings(&self, mode: CompositeMode) -> RenderSettings {
        RenderSettings { tf: faint_tf(), ..settings(&self.grid, self.size, mode, Shading::Value, 0.5) }
    }
}

/// A render's total (shading and cast) and cast times, ms.
fn render_ms(pool: &rayon::ThreadPool, case: &Case, st: &RenderSettings) -> (f64, f64) {
    let vol = case.view();
    let (_, shade_ms, cast_ms) = pool.install(|| render_direct_timed(st, &vol));
    (shade_ms + cast_ms, cast_ms)
}

/// A scale case's time over the 512^2 case's: the median of the pairs' ratios, the
/// ratio of the best renders, and each pair's.
struct Ratio {
    median: f64,
    best: f64,
    pairs: Vec<f64>,
}

/// Runs the cases `only` selects (names "speckle-faint 512 MODE" and "scale 1024 MODE").
/// A scale case runs its speckle-faint case with it, render by render in turn, and reports
/// its time as a multiple of it (`times_the_512_case`, the target's figure).
pub fn run(json: bool, only: Option<&str>) -> anyhow::Result<()> {
    let pool = &crate::full_render::pool()?;
    let selected = |name: &str| only.is_none_or(|o| name.contains(o));
    let (mut faint, mut scale): (Option<Case>, Option<Case>) = (None, None);
    for mode in [CompositeMode::Over, CompositeMode::Mip] {
        let with_scale = selected(&format!("scale 1024 {}", mode.name()));
        if !with_scale && !selected(&format!("speckle-faint 512 {}", mode.name())) {
            continue;
        }
        if faint.is_none() {
            faint = Some(Case::new("speckle-faint", 256, 512, pool)?);
        }
        if with_scale && scale.is_none() {
            scale = Some(Case::new("scale", 512, 1024, pool)?);
        }
        let Some(small) = faint.as_ref() else { continue };
        let large = scale.as_ref().filter(|_| with_scale);
        let small_st = small.settings(mode);
        let large_st = large.map(|c| c.settings(mode));
        let (mut small_ms, mut large_ms) = (Vec::new(), Vec::new());
        for _ in 0..if large.is_some() { PAIRS } else { RUNS_ALONE } {
            if large.is_some() {
                // The scale render before has pushed the 256^3 volume out of the last
                // level cache, where it stays when rendered on its own: one render
                // untimed brings it back, so a pair times what separate runs time.
                render_ms(pool, small, &small_st);
            }
            small_ms.push(render_ms(pool, small, &small_st));
            if let (Some(c), Some(st)) = (large, &large_st) {
                large_ms.push(render_ms(pool, c, st));
            }
        }
        report(json, pool, small, &small_st, &small_ms, None)?;
        if let (Some(c), Some(st)) = (large, &large_st) {
            let pairs: Vec<f64> = small_ms.iter().zip(&large_ms).map(|(s, l)| l.0 / s.0.max(1e-9)).collect();
            let best = |v: &[(f64, f64)]| v.iter().map(|t| t.0).fold(f64::INFINITY, f64::min);
            let ratio =
                Ratio { median: median(pairs.clone()), best: best(&large_ms) / best(&small_ms).max(1e-9), pairs };
            report(json, pool, c, st, &large_ms, Some(&ratio))?;
        }
    }
    Ok(())
}

/// Prints a case's line: its median times over `runs`, its samples, its memory and, for a
/// scale case, its ratio to the 512^2 case.
fn report(
    json: bool,
    pool: &rayon::ThreadPool,
    case: &Case,
    st: &RenderSettings,
    runs: &[(f64, f64)],
    ratio: Option<&Ratio>,
) -> anyhow::Result<()> {
    let (grid, n, size) = (case.grid, case.n, case.size);
    let total = median(runs.iter().map(|t| t.0).collect());
    let cast = median(runs.iter().map(|t| t.1).collect());
    let vol = case.view();
    let counts = pool.install(|| sample_counts(st, &vol)).unwrap_or_default();
    let ns = cast * 1e6 * 2.0 / counts.taken.max(1) as f64;
    let skipped = counts.in_box - counts.taken;
    // Memory: the renderer's state and, for the incremental renderer, its ray cache
    // (`render::budget`'s estimate), against the machine's budget.
    let (direct_bytes, cached_bytes) = render::budget::estimate_bytes(st, &grid);
    let budget = geom::budget::memory_budget_bytes().unwrap_or(0);
    let volume_bytes = case.data.len() as u64;
    let per_voxel = (volume_bytes + direct_bytes) as f64 / grid.voxel_count() as f64;
    let per_cached_sample = (cached_bytes - direct_bytes) as f64 / counts.in_box.max(1) as f64;
    let mode = st.mode;
    let line = serde_json::json!({
        "bench": "full-render", "scene": case.scene, "volume": [n, n, n], "image": [size, size], "threads": 2,
        "mode": mode.name(), "shading": "value", "step_voxels": 0.5, "sampling": "scalar", "tf": "faint", "simd": render::simd_level(),
        "total_ms": total, "raycast_ms": cast, "runs": runs.len(), "samples_in_box": counts.in_box,
        "samples_taken": counts.taken, "samples_skipped": skipped, "ns_per_sample_per_core": ns,
        "volume_bytes": volume_bytes, "state_bytes_direct": direct_bytes, "state_bytes_with_cache": cached_bytes,
        "bytes_per_voxel": per_voxel, "bytes_per_cached_sample": per_cached_sample,
        "memory_budget_bytes": budget, "within_budget_with_cache": volume_bytes + cached_bytes <= budget,
        "times_the_512_case": ratio.map(|r| r.median),
        "times_the_512_case_best": ratio.map(|r| r.best),
        "times_the_512_case_pairs": ratio.map(|r| r.pairs.clone()),
    });
    if json {
        crate::emit!("{line}");
    } else {
        let times = ratio
            .map(|r| {
                format!(", {:.2}x the 512^2 case: median of {} pairs, best {:.2}x", r.median, r.pairs.len(), r.best)
            })
            .unwrap_or_default();
        crate::emit!(
            "{}: {total:.1} ms (cast {cast:.1}{times}); {} M samples taken of {} M in the volume ({:.0} % skipped), {ns:.1} ns a sample a core; {:.0} MB with the ray cache ({per_voxel:.2} B a voxel, {per_cached_sample:.2} B a cached sample; budget {:.0} MB)",
            case.name(mode),
            counts.taken / 1_000_000,
            counts.in_box / 1_000_000,
            100.0 * skipped as f64 / counts.in_box.max(1) as f64,
            (volume_bytes + cached_bytes) as f64 / 1e6,
            budget as f64 / 1e6
        );
    }
    Ok(())
}
