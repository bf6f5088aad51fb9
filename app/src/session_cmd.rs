//! Sessions on the command line: `session info`, `export` (session <-> PLUS sequence) and
//! `replay` of a recorded session through the incremental core.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use engine::recorder::SettingsChange;
use engine::session::{open_session, LoadedSession, Step};
use engine::sources::is_session;
use engine::Incremental;
use formats::session::{FrameOutcome, SessionCompression};
use recon::Reconstructor;

use crate::render_cmd::{percentile, write_png, write_volume, ViewArgs};

/// Gaps in a session: time jumps over twice the median frame interval, and frame numbers
/// that skip (frames the source numbered but the recording lacks).
fn gaps(s: &LoadedSession) -> (Vec<serde_json::Value>, u64) {
    let f = &s.session.frames;
    let mut dt: Vec<f64> = f.windows(2).map(|w| w[1].meta.acquired_secs - w[0].meta.acquired_secs).collect();
    dt.sort_by(f64::total_cmp);
    let median = percentile(&dt, 0.5);
    let mut out = Vec::new();
    let mut missing_numbers = 0u64;
    for w in f.windows(2) {
        let (a, b) = (&w[0].meta, &w[1].meta);
        let d = b.acquired_secs - a.acquired_secs;
        let skipped = b.number.saturating_sub(a.number + 1);
        missing_numbers += skipped;
        if (median > 0.0 && d > 2.0 * median) || skipped > 0 {
            out.push(serde_json::json!({"after_frame": a.number, "at_secs": a.acquired_secs - s.header.started_secs,
                "seconds": d, "frames_missing": skipped}));
        }
    }
    (out, missing_numbers)
}

/// `echo3d session info FILE [--json]`.
pub fn info(path: &Path, json: bool) -> anyhow::Result<()> {
    let s = open_session(path)?;
    let h = &s.header;
    let f = &s.session.frames;
    let count = |o: FrameOutcome| f.iter().filter(|x| x.meta.outcome == o).count();
    let (gap_list, missing_numbers) = gaps(&s);
    let r = &s.session.recovery;
    let v = serde_json::json!({
        "file": path.display().to_string(),
        "format_version": h.format_version,
        "source": h.source.name,
        "created_unix_secs": h.created_unix_secs,
        "duration_secs": s.session.duration_secs(),
        // Wall-clock times of the first and last frame recorded (seconds since 1970).
        "first_frame_unix_secs": f.first().map(|x| h.created_unix_secs + x.meta.acquired_secs - h.started_secs),
        "last_frame_unix_secs": f.last().map(|x| h.created_unix_secs + x.meta.acquired_secs - h.started_secs),
        "frames": f.len(),
        "accepted": count(FrameOutcome::Accepted),
        "gated": count(FrameOutcome::Gated),
        "rejected": count(FrameOutcome::Rejected),
        "tracker_samples": s.session.tracker.len(),
        "updates": s.session.updates.len(),
        "settings_changes": s.session.settings.len(),
        "inserted_before": h.inserted_before,
        "frame_size": f.first().map(|x| [x.meta.width, x.meta.height]),
        "grid": {"dims": h.grid.dims, "origin_mm": h.grid.origin_mm.to_array(), "spacing_mm": h.grid.spacing_mm.to_array()},
        "method": h.recon.method.name(),
        "render": {"width": h.render.camera.width, "height": h.render.camera.height, "mode": h.render.mode.to_string(),
            "shading": h.render.shading.to_string(), "step_voxels": h.render.step_voxels},
        "objects": h.geometry.objects.iter().map(|o| o.name.clone()).collect::<Vec<_>>(),
        "gaps": gap_list,
        "frame_numbers_missing": missing_numbers,
        "recovery": r,
        "recovered": r.is_partial(),
    });
    if json {
        println!("{v}");
        return Ok(());
    }
    println!("{}: echo3d session, format {}", path.display(), h.format_version);
    println!(
        "  source {}, {:.2} s, {} frames ({} accepted, {} gated, {} rejected), {} tracker samples",
        h.source.name,
        s.session.duration_secs(),
        f.len(),
        count(FrameOutcome::Accepted),
        count(FrameOutcome::Gated),
        count(FrameOutcome::Rejected),
        s.session.tracker.len()
    );
    println!(
        "  grid {:?} at {:?} mm, method {}, {} updates, {} settings changes",
        h.grid.dims,
        h.grid.spacing_mm.to_array(),
        h.recon.method.name(),
        s.session.updates.len(),
        s.session.settings.len()
    );
    if h.inserted_before > 0 {
        println!("  recording began with {} frames already in the volume", h.inserted_before);
    }
    if !h.geometry.objects.is_empty() {
        let names: Vec<&str> = h.geometry.objects.iter().map(|o| o.name.as_str()).collect();
        println!("  objects drawn when recording began: {}", names.join(", "));
    }
    println!("  gaps: {} ({} frame numbers missing)", v["gaps"].as_array().map_or(0, Vec::len), missing_numbers);
    if r.is_partial() {
        println!("  recovered: {}", r.describe(f.len(), s.session.duration_secs()));
    } else {
        println!("  complete");
    }
    Ok(())
}

fn is_sequence(p: &Path) -> bool {
    let n = p.to_string_lossy().to_ascii_lowercase();
    n.ends_with(".igs.mha") || n.ends_with(".igs.nrrd") || n.ends_with(".mha") || n.ends_with(".nrrd")
}

/// `echo3d export IN --to OUT [--config XML]`: session -> PLUS sequence (and `--config`,
/// the PLUS config that reconstructs it), PLUS sequence (with `--config`, its config) ->
/// session, or session -> session (the recovered records of a damaged file, rewritten).
pub fn export(input: &Path, to: &Path, config: Option<&Path>, compression: SessionCompression) -> anyhow::Result<()> {
    formats::check_not_input(to, &[input])?;
    match (is_session(input), is_session(to)) {
        (true, false) => {
            if !is_sequence(to) {
                bail!("{}: export to a PLUS sequence needs .igs.mha or .igs.nrrd", to.display());
            }
            let s = open_session(input)?;
            if s.session.recovery.is_partial() {
                eprintln!(
                    "{}: recovered {}",
                    input.display(),
                    s.session.recovery.describe(s.session.frames.len(), s.session.duration_secs())
                );
            }
            let seq = engine::session::to_sequence(&s)?;
            formats::write_sequence(to, &seq)?;
            if let Some(c) = config {
                formats::check_not_input(c, &[input, to])?;
                formats::write_file_safely(c, engine::session::plus_config_xml(&s).as_bytes())?;
            }
            println!(
                "{}: {} frames{}",
                to.display(),
                seq.frames.len(),
                config.map(|c| format!(", config {}", c.display())).unwrap_or_default()
            );
        }
        (false, true) => {
            let c = config.context("importing a PLUS sequence needs --config CFG.xml (its calibration and grid)")?;
            let bytes = engine::session::import_sequence(input, c, to, compression)?;
            println!("{}: session of {} bytes", to.display(), bytes);
        }
        (true, true) => {
            let s = open_session(input)?;
            let n = engine::session::rewrite(&s, to, compression)?;
            println!("{}: {n} records rewritten from {}", to.display(), input.display());
        }
        (false, false) => bail!("export: IN or OUT must be a session (.mcap); the other a session or a PLUS sequence"),
    }
    Ok(())
}

/// Options of `echo3d replay` of a session.
pub struct SessionReplay<'a> {
    /// The session.
    pub path: &'a Path,
    /// Where images go.
    pub out_dir: Option<&'a Path>,
    /// Write every N-th image (and always the last).
    pub every: usize,
    /// Where the final volume goes.
    pub out_volume: Option<&'a Path>,
    /// Use these camera/TF flags instead of the recorded render settings.
    pub own_view: Option<&'a ViewArgs>,
    /// Cutaways, highlights and polygons drawn with the volume.
    pub geometry: render::geometry::Geometry,
    /// Recorded speed times this (0: as fast as possible).
    pub speed: f64,
    /// Start here: the steps before it are merged into one update (a seek).
    pub from_frame: Option<u64>,
    /// ... or at this many seconds into the session.
    pub from_secs: Option<f64>,
    /// JSON lines.
    pub json: bool,
}

/// `echo3d replay SESSION.mcap`: the recorded frames through the incremental core, in the
/// live run's merge boundaries, with its settings changes where they took effect.
pub fn replay(o: &SessionReplay<'_>) -> anyhow::Result<()> {
    if !(o.speed.is_finite() && o.speed >= 0.0) {
        bail!("--speed must be 0 (as fast as possible) or a positive factor, got {}", o.speed);
    }
    let s = open_session(o.path)?;
    let r = &s.session.recovery;
    if r.is_partial() {
        eprintln!("{}: recovered {}", o.path.display(), r.describe(s.session.frames.len(), s.session.duration_secs()));
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let grid = s.header.grid;
    let mut settings = match o.own_view {
        Some(v) => v.settings_within_budget(&grid, true)?,
        None => s.header.render.clone(),
    };
    render::budget::check_budget(&settings, &grid, true)?;
    let mut core = Incremental::new(Reconstructor::new(grid, s.recon_params(threads))?, settings.clone());
    // The recorded objects (and their changes), unless the replay was given its own.
    let own_objects = !o.geometry.objects.is_empty();
    let mut geometry = if own_objects { o.geometry.clone() } else { s.header.geometry.clone() };
    core.keep_geometry(geometry.clone());
    let t0 = Instant::now();
    core.full();
    let full_ms = t0.elapsed().as_secs_f64() * 1e3;
    if let Some(d) = o.out_dir {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let (steps, missing) = s.plan();
    if missing > 0 {
        eprintln!("{}: {missing} frames the live run inserted are not in the recording", o.path.display());
    }
    // A seek: every step before the start point is merged into one update.
    let start_secs = o.from_secs.map(|t| s.header.started_secs + t);
    let starts_here = |st: &Step<'_>| match st {
        Step::Insert(b) => {
            o.from_frame.is_some_and(|n| b.iter().any(|f| f.meta.number >= n))
                || start_secs.is_some_and(|t| b.iter().any(|f| f.meta.acquired_secs >= t))
        }
        Step::Change(_) => false,
    };
    let seek_to = if o.from_frame.is_some() || o.from_secs.is_some() {
        steps.iter().position(starts_here).unwrap_or(steps.len())
    } else {
        0
    };
    let (mut latencies, mut frames_replayed, mut rejected, mut updates) = (Vec::new(), 0usize, 0usize, 0usize);
    let mut pending: Vec<recon::Frame<'_, u8>> = Vec::new();
    let started = Instant::now();
    let mut first_secs = None;
    let (mut written, mut last_number) = (None, None);
    let own_view = o.own_view.is_some();
    for (i, st) in steps.iter().enumerate() {
        match st {
            Step::Change(c) => {
                // Pending merged frames go in first, as they did live.
                if !pending.is_empty() {
                    let out = core.insert_all(&pending);
                    rejected += out.rejected.len();
                    frames_replayed += pending.len();
                    pending.clear();
                }
                match c {
                    SettingsChange::Render(r) if !own_view => {
                        settings = (**r).clone();
                        core.reconfigure(settings.clone());
                    }
                    SettingsChange::Render(_) | SettingsChange::Pause(_) => {}
                    // The probe's slice at its depth is not redrawn by a replay.
                    SettingsChange::SlicePolygon(_) => {}
                    SettingsChange::Geometry(g) if !own_objects => {
                        geometry = (**g).clone();
                        core.set_geometry(geometry.clone());
                    }
                    SettingsChange::Geometry(_) => {}
                    SettingsChange::Recon(p) => {
                        let p = recon::ReconParams { threads, ..**p };
                        let g = *core.recon().grid();
                        core = Incremental::new(Reconstructor::new(g, p)?, settings.clone());
                        core.keep_geometry(geometry.clone());
                        core.full();
                    }
                    SettingsChange::Regrid(g) => {
                        let p = *core.recon().params();
                        core = Incremental::new(Reconstructor::new(**g, p)?, settings.clone());
                        core.keep_geometry(geometry.clone());
                        core.full();
                    }
                    SettingsChange::Reset => {
                        let (g, p) = (*core.recon().grid(), *core.recon().params());
                        core = Incremental::new(Reconstructor::new(g, p)?, settings.clone());
                        core.keep_geometry(geometry.clone());
                        core.full();
                    }
                }
            }
            Step::Insert(batch) => {
                for f in batch {
                    // The live worker refuses a frame without a pose; so does the replay.
                    let Some(m) = f.meta.reference_from_image else {
                        rejected += 1;
                        frames_replayed += 1;
                        continue;
                    };
                    pending.push(recon::Frame {
                        number: f.meta.number,
                        width: f.meta.width,
                        height: f.meta.height,
                        pixels: &f.pixels,
                        reference_from_image: m,
                    });
                }
                if i + 1 < seek_to {
                    continue;
                }
                if o.speed > 0.0 {
                    // Recorded pace: wait until this update's last frame is due.
                    let t = batch.last().map_or(0.0, |f| f.meta.acquired_secs);
                    let t_first = *first_secs.get_or_insert(t);
                    let due = Duration::from_secs_f64(((t - t_first) / o.speed).max(0.0));
                    if let Some(wait) = due.checked_sub(started.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
                let out = core.insert_all(&pending);
                let number = pending.last().map_or(0, |f| f.number);
                rejected += out.rejected.len();
                frames_replayed += pending.len();
                pending.clear();
                updates += 1;
                latencies.push(out.timings.total_ms);
                if o.json {
                    let st = out.timings.stages;
                    println!(
                        "{}",
                        serde_json::json!({"slices": batch.iter().map(|f| f.meta.number).collect::<Vec<_>>(),
                            "recon_ms": out.timings.recon_ms, "shade_ms": st.shade_ms, "clip_ms": st.clip_ms,
                            "sample_ms": st.sample_ms, "composite_ms": st.composite_ms, "total_ms": out.timings.total_ms})
                    );
                }
                last_number = Some(number);
                if let Some(d) = o.out_dir {
                    let c = core.renderer().settings().camera;
                    if updates % o.every.max(1) == 0 {
                        write_png(
                            &d.join(format!("frame_{number:04}.png")),
                            c.width,
                            c.height,
                            core.renderer().image(),
                        )?;
                        written = Some(number);
                    }
                }
            }
        }
    }
    if !pending.is_empty() {
        let out = core.insert_all(&pending);
        rejected += out.rejected.len();
        frames_replayed += pending.len();
    }
    if let (Some(d), Some(n)) = (o.out_dir, last_number) {
        // The last image is always written.
        if written != Some(n) {
            let c = core.renderer().settings().camera;
            write_png(&d.join(format!("frame_{n:04}.png")), c.width, c.height, core.renderer().image())?;
        }
    }
    if let Some(v) = o.out_volume {
        write_volume(v, core.recon())?;
    }
    latencies.sort_by(f64::total_cmp);
    let inserted = frames_replayed - rejected;
    if o.json {
        println!(
            "{}",
            serde_json::json!({"summary": true, "session": o.path.display().to_string(), "frames": frames_replayed,
                "inserted": inserted, "accepted": frames_replayed, "rejected": rejected, "gated": 0, "updates": updates,
                "merged": frames_replayed.saturating_sub(updates), "missing": missing, "recovered": r.is_partial(),
                "full_render_ms": full_ms, "elapsed_s": started.elapsed().as_secs_f64(),
                "latency_ms": {"p50": percentile(&latencies, 0.5), "p99": percentile(&latencies, 0.99), "max": latencies.last().copied().unwrap_or(0.0)}})
        );
    } else {
        println!(
            "replayed {frames_replayed} frames of {} in {updates} updates ({rejected} refused), update p50 {:.2} ms",
            o.path.display(),
            percentile(&latencies, 0.5)
        );
    }
    Ok(())
}
