//! `bench w2`: the live update at W2 without the clock — the simulated scanner's 300
//! frames through the incremental core as fast as it goes, with the live render settings
//! at 512 x 512, once with the hierarchical and once with the linear ray cache.

use std::time::Instant;

use recon::Frame;
use render::CacheKind;

use crate::pipeline::{w2_frames, W2Frames};
use engine::stats::percentile;
use engine::Incremental;
use render::ViewSpec;

/// Per-update figures of one run: recon, shade, clip, sample, composite, total (ms), rays,
/// samples, rays recomposited.
type Update = [f64; 9];

/// Median of column `c` of `updates`.
fn median(updates: &[Update], c: usize) -> f64 {
    let v: Vec<f64> = updates.iter().map(|u| u[c]).collect();
    engine::stats::median(&v)
}

/// `echo3d bench w2`: per configuration ("hrc", "lrc"; `only` picks by name) the medians per
/// stage of the 299 updates after the first frame, p50 / p99 of the update, from the run
/// (of at least one, and `min_secs`, the configurations taking turns) with the smallest
/// median update; then the hierarchical cache's compositing speed-up over the linear one.
/// What `acquire --source sim --width 512 --height 512 --spacing 0.5` does per frame, less
/// the acquisition threads and the waiting for frames: the update's own cost.
pub fn w2(json: bool, min_secs: f64, only: Option<&str>) -> anyhow::Result<()> {
    let W2Frames { grid, width, height, frames } = w2_frames()?;
    let view = ViewSpec { width: 512, height: 512, ..ViewSpec::default() };
    let base = view.to_settings_within_budget(&grid, true)?;
    let configs: Vec<(&str, CacheKind)> = [("hrc", base.cache), ("lrc", CacheKind::Linear)]
        .into_iter()
        .filter(|(name, _)| only.is_none_or(|o| name.contains(o)))
        .collect();
    let mut best: Vec<Option<Vec<Update>>> = vec![None; configs.len()];
    let t0 = Instant::now();
    let mut runs = 0;
    while runs < 1 || t0.elapsed().as_secs_f64() < min_secs {
        runs += 1;
        for ((_, cache), best) in configs.iter().zip(&mut best) {
            let settings = render::RenderSettings { cache: *cache, ..base.clone() };
            let rec = recon::Reconstructor::<u8>::new(grid, engine::sources::live_recon_params(None, 2))?;
            let mut core = Incremental::new(rec, settings);
            core.full();
            // The ray cache made whole first (live, an idle worker fills it between frames).
            core.prepare_cache();
            let mut updates = Vec::with_capacity(frames.len());
            for (i, (pose, pixels)) in frames.iter().enumerate() {
                let frame = Frame { number: i as u64, width, height, pixels, reference_from_image: *pose };
                let t = core.insert(&frame)?;
                let s = t.stages;
                if i > 0 {
                    updates.push([
                        t.recon_ms,
                        s.shade_ms,
                        s.clip_ms,
                        s.sample_ms,
                        s.composite_ms,
                        t.total_ms,
                        s.rays as f64,
                        s.samples as f64,
                        s.recomposited as f64,
                    ]);
                }
            }
            if best.as_ref().is_none_or(|b| median(&updates, 5) < median(b, 5)) {
                *best = Some(updates);
            }
        }
    }
    let mut composite = Vec::new();
    for ((name, cache), updates) in configs.iter().zip(&best) {
        let Some(u) = updates else { continue };
        let mut total: Vec<f64> = u.iter().map(|u| u[5]).collect();
        total.sort_by(f64::total_cmp);
        let m = |c| median(u, c);
        composite.push(m(4));
        if json {
            crate::emit!(
                "{}",
                serde_json::json!({
                    "bench": "w2", "config": name, "cache": format!("{cache:?}"), "updates": u.len(), "runs": runs,
                    "image": [512, 512], "grid": grid.dims,
                    "median_ms": {"reconstruction": m(0), "shading": m(1), "ray_clipping": m(2), "ray_sampling": m(3),
                        "ray_compositing": m(4), "total": m(5)},
                    "update_ms": {"p50": percentile(&total, 0.5), "p99": percentile(&total, 0.99)},
                    "rays_per_update": m(6), "samples_per_update": m(7), "recomposited_per_update": m(8),
                })
            );
        } else {
            crate::emit!(
                "w2 {name}: recon {:5.2}  shade {:5.2}  clip {:5.2}  sample {:5.2}  composite {:5.2}  update p50 {:5.2} p99 {:5.2} ms ({:.0} rays, {:.0} recomposited, {:.0} samples; {runs} runs)",
                m(0),
                m(1),
                m(2),
                m(3),
                m(4),
                percentile(&total, 0.5),
                percentile(&total, 0.99),
                m(6),
                m(8),
                m(7)
            );
        }
    }
    if let [hrc, lrc] = composite[..] {
        let speedup = lrc / hrc.max(1e-9);
        if json {
            crate::emit!(
                "{}",
                serde_json::json!({"bench": "w2", "summary": true, "hrc_vs_lrc_composite_speedup": speedup})
            );
        } else {
            crate::emit!("w2: HRC vs LRC compositing {speedup:.2}x");
        }
    }
    Ok(())
}
