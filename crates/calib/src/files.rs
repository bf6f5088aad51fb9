//! The calibrations from files, as `echo3d calibrate` runs them: the inputs read, the
//! result with its quality as JSON and as text.

use std::path::Path;

use quick_xml::events::Event;

use crate::inputs::{tracker_positions, video_frames};
use crate::line::ClipRect;
use crate::temporal::{calibrate, TemporalParams, TemporalResult};
use crate::CalibError;

/// The clip rectangle of a PLUS config's `<vtkTemporalCalibrationAlgo>` (or
/// `<vtkPlusTemporalCalibrationAlgo>`) element, if it has one.
pub fn config_clip(path: &Path) -> Result<Option<ClipRect>, CalibError> {
    let text = formats::read_text(path)?;
    let mut reader = quick_xml::Reader::from_str(&text);
    let bad = |what: String| CalibError::Input(format!("{}: {what}", path.display()));
    loop {
        let e = match reader.read_event() {
            Ok(Event::Start(e) | Event::Empty(e)) => e,
            Ok(Event::Eof) => return Ok(None),
            Ok(_) => continue,
            Err(e) => return Err(bad(format!("XML at byte {}: {e}", reader.buffer_position()))),
        };
        let name = e.name();
        if !matches!(name.as_ref(), b"vtkTemporalCalibrationAlgo" | b"vtkPlusTemporalCalibrationAlgo") {
            continue;
        }
        let attr = |key: &str| -> Result<Option<[usize; 2]>, CalibError> {
            let Some(a) = e.try_get_attribute(key).map_err(|e| bad(e.to_string()))? else { return Ok(None) };
            let v = String::from_utf8_lossy(&a.value).into_owned();
            let n: Vec<usize> = v.split_whitespace().filter_map(|x| x.parse().ok()).collect();
            match n.as_slice() {
                [a, b] if v.split_whitespace().count() == 2 => Ok(Some([*a, *b])),
                _ => Err(bad(format!(
                    "<{}> {key}=\"{v}\": expected two whole numbers",
                    String::from_utf8_lossy(name.as_ref())
                ))),
            }
        };
        return match (attr("ClipRectangleOrigin")?, attr("ClipRectangleSize")?) {
            (Some(origin), Some(size)) => Ok(Some(ClipRect { origin, size })),
            _ => Ok(None),
        };
    }
}

/// `echo3d calibrate temporal`: the tracker's lag from a video buffer and a tracker buffer
/// (the probe's pose `probe` to `reference`).
pub fn temporal_files(
    video_path: &Path,
    tracker_path: &Path,
    probe: &str,
    reference: &str,
    params: &TemporalParams,
) -> Result<TemporalResult, CalibError> {
    let video_seq = formats::read_sequence(video_path)?;
    let tracker_seq = formats::read_tracker_sequence(tracker_path)?;
    let video = video_frames(&video_seq, &video_path.display().to_string())?;
    let tracker = tracker_positions(&tracker_seq, probe, reference, &tracker_path.display().to_string())?;
    calibrate(&video, &tracker, params)
}

impl TemporalResult {
    /// One JSON object: the lag (PLUS's sign convention) and its quality.
    pub fn to_json(&self, params: &TemporalParams) -> serde_json::Value {
        serde_json::json!({
            "calibration": "temporal",
            "tracker_lag_secs": self.tracker_lag_secs,
            "sign_convention": "PLUS TrackerLagSec: the tracker at t + lag matches the images at t",
            "correlation": self.correlation,
            "residual_rms_mm": self.residual_rms_mm,
            "tracker_inverted": self.inverted,
            "video_frames": self.video_frames,
            "frames_segmented": self.frames_segmented,
            "tracker_samples": self.tracker_samples,
            "video_swing_px": self.video_swing_px,
            "tracker_swing_mm": self.tracker_swing_mm,
            "max_lag_secs": params.max_lag_secs,
            "resolution_secs": params.resolution_secs,
            "clip": params.clip.map(|c| serde_json::json!({"origin": c.origin, "size": c.size})),
        })
    }

    /// The result as text.
    pub fn summary(&self) -> String {
        format!(
            "tracker lag {:+.4} s (PLUS TrackerLagSec); correlation {:.4}, residual {:.2} mm RMS; line found in {} of {} frames; {} tracker samples",
            self.tracker_lag_secs,
            self.correlation,
            self.residual_rms_mm,
            self.frames_segmented,
            self.video_frames,
            self.tracker_samples
        )
    }
}
