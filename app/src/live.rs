//! `acquire` (the live pipeline without a window) and `arm-sim` (the virtual tracking arm
//! on a pseudo-terminal): flags in, the engine's sources and engine called, JSON out.

use std::time::{Duration, Instant};

use engine::sources::{self, ArmSim, SourceOptions};

use engine::stats::Quantiles;

use crate::AcquireArgs;

/// `echo3d acquire`.
pub fn acquire(o: &AcquireArgs) -> anyhow::Result<()> {
    // What the run reads: no output may replace it.
    let replayed = match &o.from.source {
        engine::SourceSpec::Replay(p) => Some(p.as_path()),
        _ => None,
    };
    let inputs = o.view.inputs(&replayed.into_iter().chain(o.from.config.as_deref()).collect::<Vec<_>>());
    if let Some(v) = &o.out_volume {
        formats::check_output(v)?;
        formats::check_not_input(v, &inputs)?;
    }
    if let Some(r) = &o.record {
        formats::check_output(r)?;
        formats::check_not_input(r, &inputs)?;
        if r.exists() {
            anyhow::bail!("{}: exists; a recording never replaces a file (choose another name)", r.display());
        }
    }
    let source = o.from.spec()?;
    let options = SourceOptions {
        config: o.from.config.clone(),
        spacing_mm: o.spacing,
        method: o.method,
        max_speed: o.max_speed,
        start_at: 0,
        // A run bounded by time waits no longer than its bound for a first frame.
        first_frame_wait: o.seconds.map_or(engine::sources::FIRST_FRAME_WAIT, |s| {
            engine::sources::FIRST_FRAME_WAIT.min(Duration::from_secs_f64(s))
        }),
    };
    let mut opened = sources::open(&source, &options)?;
    opened.record = o.record.clone().map(|p| (p, o.record_compression));
    opened.geometry = o.view.geometry()?;
    let render = o.view.settings_within_budget(&opened.grid, true)?;
    render::budget::check_geometry_budget(&render, &opened.geometry)?;
    let grid = opened.grid;
    let (engine, guard) = opened.start(render, Box::new(|| {}))?;
    if o.slices {
        let middle = (grid.bounds().min + grid.bounds().max) * 0.5;
        engine.send(engine::Command::Slices(Some(engine::SliceViews::orthogonal(&grid, middle))))?;
    }
    if o.overlay {
        engine.send(engine::Command::Overlay(true))?;
    }
    if o.slice_at_depth {
        engine.send(engine::SettingsChange::SlicePolygon(Some(engine::SLICE_RGBA)))?;
    }
    let t0 = Instant::now();
    let stopped = engine.wait(o.frames, o.seconds);
    let (out, result, recording) = engine.stop_all();
    let recording = recording.map(|r| {
        serde_json::json!({"path": r.path.display().to_string(), "frames": r.frames, "written": r.written,
            "dropped": r.dropped, "bytes": r.bytes, "error": r.error, "elapsed_s": r.elapsed_secs})
    });
    if let (Some(v), Ok(w)) = (&o.out_volume, result.as_ref()) {
        engine::volume_io::write_volume(v, &w.recon)?;
    }
    let m = out.metrics;
    let records = result.as_ref().map(|r| r.records.clone()).unwrap_or_default();
    let lat: Vec<f64> = records.iter().flat_map(|r| r.latency_ms.iter().copied()).collect();
    let lat = Quantiles::of(&lat);
    if o.json {
        for r in &records {
            let s = r.stages;
            println!(
                "{}",
                serde_json::json!({"slices": r.frames, "recon_ms": r.recon_ms, "shade_ms": s.shade_ms, "clip_ms": s.clip_ms,
                    "sample_ms": s.sample_ms, "composite_ms": s.composite_ms, "total_ms": r.total_ms, "latency_ms": r.latency_ms,
                    "sync_ms": r.sync_ms, "queue_ms": r.queue_ms, "update_ms": r.update_ms,
                    "rays": s.rays, "recomposited": s.recomposited, "samples": s.samples})
            );
        }
        println!(
            "{}",
            serde_json::json!({
                "summary": true, "frames": m.acquired, "accepted": m.accepted, "inserted": m.inserted, "gated": m.gated,
                "rejected": m.rejected, "merged": m.merged, "updates": m.updates, "overflow": m.overflow,
                "pose_samples": m.pose_samples, "full_render_ms": m.full_render_ms, "coverage": m.coverage,
                "refresh_ms": m.refresh_ms, "overlay": o.overlay, "slice_views": o.slices, "cache_unfilled_rays": m.cache_unfilled_rays,
                "elapsed_s": t0.elapsed().as_secs_f64(), "stopped": stopped.name(), "grid": grid.dims,
                "igtl": guard.igtl().map(|c| c.snapshot()),
                "reader": guard.reader().map(|r| r.snapshot()),
                "scanner": guard.scanner().map(|c| serde_json::json!({"frames": c.frames(), "ms_per_frame": c.ms_per_frame(),
                    "share_of_elapsed": c.total_secs() / t0.elapsed().as_secs_f64().max(1e-9)})),
                "recording": recording,
                "latency_ms": lat,
                "latency_split_ms": engine::stats::latency_split(&records),
            })
        );
    } else {
        println!(
            "{} frames: {} accepted, {} inserted, {} gated, {} rejected, {} merged; latency p50 {:.1} ms, p99 {:.1} ms",
            m.acquired, m.accepted, m.inserted, m.gated, m.rejected, m.merged, lat.p50, lat.p99
        );
    }
    // A pipeline thread that died fails the run (after the summary of what it did).
    result?;
    // A tracked source that never gave one valid sample: say so, and fail.
    if let Some(r) = guard.reader().map(|r| r.snapshot()) {
        if m.acquired > 0 && r.good == 0 {
            anyhow::bail!(
                "{}: no valid tracker sample in the run ({} bad lines, {} bad checksums, {} polls unanswered, {} reconnects): is it the tracking arm?",
                source,
                r.bad_lines,
                r.bad_checksum,
                r.timeouts,
                r.reconnects
            );
        }
    }
    // A run that merged nothing produced nothing: say why, and fail.
    if m.accepted == 0 {
        anyhow::bail!(
            "{source}: no frame was accepted in the run ({} acquired, {} gated by the motion gate, {} rejected: no pose, or none the tracker could give at the frame's time)",
            m.acquired,
            m.gated,
            m.rejected
        );
    }
    Ok(())
}

/// `echo3d arm-sim [--link PATH]`: serves the board protocol on a new pseudo-terminal
/// until interrupted (or for `seconds`), following the default sweep.
pub fn arm_sim(link: Option<&std::path::Path>, seconds: Option<f64>, faults: acquire::Faults) -> anyhow::Result<()> {
    // The signals are caught before the link exists, so that one arriving as soon as it
    // appears still removes it. SIGHUP too: a closed terminal removes the link as Ctrl+C does.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGHUP] {
        signal_hook::flag::register(signal, stop.clone())?;
    }
    let mut arm = ArmSim::open(link, faults)?;
    println!(
        "virtual arm on {}{}",
        arm.name(),
        link.map(|l| format!(" (linked as {})", l.display())).unwrap_or_default()
    );
    arm.run(seconds, &stop)?;
    Ok(())
}
