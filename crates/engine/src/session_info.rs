//! `echo3d session info`: what a session holds, as one JSON object or as text: duration,
//! frames by outcome, tracker samples, the grid and method, objects and measurements,
//! gaps, and what a recovery lost.

use std::path::Path;

use formats::session::FrameOutcome;

use crate::session::LoadedSession;

/// The session's report: the JSON object (`--json`) and its text.
pub fn report(s: &LoadedSession, path: &Path) -> (serde_json::Value, String) {
    use std::fmt::Write as _;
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
    let mut out = String::new();
    let _ = writeln!(out, "{}: echo3d session, format {}", path.display(), h.format_version);
    let _ = writeln!(
        out,
        "  source {}, {:.2} s, {} frames ({} accepted, {} gated, {} rejected), {} tracker samples",
        h.source.name,
        s.session.duration_secs(),
        f.len(),
        count(FrameOutcome::Accepted),
        count(FrameOutcome::Gated),
        count(FrameOutcome::Rejected),
        s.session.tracker.len()
    );
    let _ = writeln!(
        out,
        "  grid {:?} at {:?} mm, method {}, {} updates, {} settings changes",
        h.settings.grid.dims,
        h.settings.grid.spacing_mm.to_array(),
        h.settings.recon.method.name(),
        s.session.updates.len(),
        s.session.settings.len()
    );
    if h.inserted_before > 0 {
        let _ = writeln!(out, "  recording began with {} frames already in the volume", h.inserted_before);
    }
    if !h.settings.geometry.objects.is_empty() {
        let names: Vec<&str> = h.settings.geometry.objects.iter().map(|o| o.name.as_str()).collect();
        let _ = writeln!(out, "  objects drawn when recording began: {}", names.join(", "));
    }
    for r in s.rulers() {
        let _ = writeln!(
            out,
            "  measurement {}: {:.2} mm from {:?} to {:?}",
            r.name,
            r.length_mm(),
            r.points_mm[0],
            r.points_mm[1]
        );
    }
    let _ = writeln!(out, "  gaps: {} ({} frame numbers missing)", gap_list.len(), missing_numbers);
    if r.is_partial() {
        let _ = writeln!(out, "  recovered: {}", r.describe(f.len(), s.session.duration_secs()));
    } else {
        let _ = writeln!(out, "  complete");
    }
    (v, out)
}
