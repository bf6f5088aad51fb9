//! Sessions on the command line: `session info` and `export` (session <-> PLUS sequence,
//! or a damaged session rewritten). Their replay is `render_cmd::replay_session`.

use std::path::Path;

use anyhow::{bail, Context};
use engine::session::open_session;
use engine::sources::is_session;
use formats::session::{FrameOutcome, SessionCompression};

use crate::render_cmd::warn_recovered;

/// `echo3d session info FILE [--json]`.
pub fn info(path: &Path, json: bool) -> anyhow::Result<()> {
    let s = open_session(path)?;
    let h = &s.header;
    let f = &s.session.frames;
    let count = |o: FrameOutcome| f.iter().filter(|x| x.meta.outcome == o).count();
    let (gap_list, missing_numbers) = s.gaps();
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
        "grid": {"dims": h.settings.grid.dims, "origin_mm": h.settings.grid.origin_mm.to_array(), "spacing_mm": h.settings.grid.spacing_mm.to_array()},
        "method": h.settings.recon.method.name(),
        "render": {"width": h.settings.render.camera.width, "height": h.settings.render.camera.height, "mode": h.settings.render.mode.to_string(),
            "shading": h.settings.render.shading.to_string(), "step_voxels": h.settings.render.step_voxels},
        "objects": h.settings.geometry.objects.iter().map(|o| o.name.clone()).collect::<Vec<_>>(),
        "measurements": s.rulers().iter().map(|r| serde_json::json!({"name": r.name, "points_mm": r.points_mm, "length_mm": r.length_mm()})).collect::<Vec<_>>(),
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
        h.settings.grid.dims,
        h.settings.grid.spacing_mm.to_array(),
        h.settings.recon.method.name(),
        s.session.updates.len(),
        s.session.settings.len()
    );
    if h.inserted_before > 0 {
        println!("  recording began with {} frames already in the volume", h.inserted_before);
    }
    if !h.settings.geometry.objects.is_empty() {
        let names: Vec<&str> = h.settings.geometry.objects.iter().map(|o| o.name.as_str()).collect();
        println!("  objects drawn when recording began: {}", names.join(", "));
    }
    for r in s.rulers() {
        println!("  measurement {}: {:.2} mm from {:?} to {:?}", r.name, r.length_mm(), r.points_mm[0], r.points_mm[1]);
    }
    println!("  gaps: {} ({} frame numbers missing)", gap_list.len(), missing_numbers);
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
            warn_recovered(input, &s);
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
