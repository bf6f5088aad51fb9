//! The calibrations from files, as `echo3d calibrate` runs them: the inputs read, the
//! result with its quality as JSON and as text.

use std::path::Path;

use quick_xml::events::Event;

use crate::inputs::{tracker_positions, video_frames};
use crate::line::ClipRect;
use crate::plus_xml::{point_frames, read_phantom, read_results};
use crate::spatial::{Errors, SpatialResult};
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

/// Where a temporal calibration's images and poses come from.
#[derive(Clone, Debug)]
pub enum TemporalSource {
    /// A PLUS video buffer and tracker buffer (`.igs.mha`).
    Buffers {
        /// The images.
        video: std::path::PathBuf,
        /// The poses.
        tracker: std::path::PathBuf,
    },
    /// An echo3d session (`.mcap`): its frames and its tracker's samples.
    Session(std::path::PathBuf),
}

impl TemporalSource {
    /// The session when given, else the two buffers (as the command line names them).
    pub fn of(
        session: Option<std::path::PathBuf>,
        video: Option<std::path::PathBuf>,
        tracker: Option<std::path::PathBuf>,
    ) -> Self {
        match session {
            Some(s) => TemporalSource::Session(s),
            None => TemporalSource::Buffers { video: video.unwrap_or_default(), tracker: tracker.unwrap_or_default() },
        }
    }
}

/// `echo3d calibrate temporal` as run from the command line: the clip rectangle `clip`,
/// else the config's, else the whole image; the result as JSON and as text.
pub fn temporal_command(
    source: &TemporalSource,
    config: Option<&Path>,
    clip: Option<ClipRect>,
    max_lag_secs: f64,
) -> Result<(serde_json::Value, String), CalibError> {
    let config_clip = config.map(config_clip).transpose()?.flatten();
    let params = TemporalParams { max_lag_secs, clip: clip.or(config_clip), ..Default::default() };
    let r = temporal_from(source, &params)?;
    Ok((r.to_json(&params), r.summary()))
}

/// The temporal calibration of `source`.
pub fn temporal_from(source: &TemporalSource, params: &TemporalParams) -> Result<TemporalResult, CalibError> {
    match source {
        TemporalSource::Buffers { video, tracker } => temporal_files(video, tracker, "Probe", "Reference", params),
        TemporalSource::Session(path) => {
            let session = formats::session::read_session(path)?;
            let (video, tracker) = crate::inputs::session_inputs(&session, &path.display().to_string())?;
            calibrate(&video, &tracker, params)
        }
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

/// `echo3d calibrate spatial --config PHANTOM.xml --points RESULTS.xml [--out CAL.xml]`:
/// Image -> Probe from the segmented points and poses of a PLUS results file, on the
/// phantom of a PLUS config; the result (beside PLUS's own, when the file has it) as JSON
/// and as text; with `out`, a PLUS config fragment holding the transform.
pub fn spatial_command(
    config: &Path,
    points: &Path,
    out: Option<&Path>,
) -> Result<(serde_json::Value, String), CalibError> {
    if let Some(o) = out {
        formats::check_not_input(o, &[config, points])?;
        formats::check_output(o)?;
    }
    let (r, results) = spatial_from(config, points)?;
    // The image's corners (its size from the results file) mapped by PLUS's matrix and ours.
    let corners = |m: &geom::Mat4, [w, h]: [f64; 2]| -> Vec<geom::Vec3> {
        [[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]]
            .iter()
            .map(|c| m.transform_point(geom::Vec3::new(c[0], c[1], 0.0)))
            .collect()
    };
    let plus = results.plus_probe_from_image.map(|p| {
        let off: Option<Vec<f64>> = results.frame_size.map(|size| {
            corners(&p, size).iter().zip(corners(&r.probe_from_image, size)).map(|(a, b)| (*a - b).length()).collect()
        });
        serde_json::json!({"probe_from_image": p.to_row_major(), "corner_offsets_mm": off,
            "mean_3d_mm": results.plus_mean_3d_mm.map(|m| serde_json::json!({"calibration": m.0, "validation": m.1}))})
    });
    if let Some(o) = out {
        formats::write_file_safely(o, fragment(&r).as_bytes())?;
    }
    let errors = |e: &Errors| {
        serde_json::json!({"frames": e.frames, "mean_3d_mm": e.mean_3d_mm, "std_3d_mm": e.std_3d_mm,
            "max_3d_mm": e.max_3d_mm, "rms_2d_px": e.rms_2d_px, "mean_2d_px": e.mean_2d_px})
    };
    let json = serde_json::json!({
        "calibration": "spatial",
        "probe_from_image": r.probe_from_image.to_row_major(),
        "pixel_mm": r.pixel_mm,
        "axes_angle_deg": r.axes_angle_deg,
        "outlier_equations": r.outliers,
        "calibration_frames": errors(&r.calibration),
        "validation_frames": errors(&r.validation),
        "frames_read": {"calibration": results.calibration.len(), "validation": results.validation.len()},
        "plus": plus,
        "out": out.map(|o| o.display().to_string()),
    });
    let text = format!(
        "Image -> Probe: {:.4} x {:.4} mm per pixel, axes at {:.2} deg; 3-D error {:.3} mm mean (calibration, {} frames), {:.3} mm (validation, {} frames); 2-D RMS {:.2} px (validation)",
        r.pixel_mm[0],
        r.pixel_mm[1],
        r.axes_angle_deg,
        r.calibration.mean_3d_mm,
        r.calibration.frames,
        r.validation.mean_3d_mm,
        r.validation.frames,
        r.validation.rms_2d_px
    );
    Ok((json, text))
}

/// A PLUS config fragment with the Image -> Probe transform and its validation error.
pub fn fragment(r: &SpatialResult) -> String {
    let m = r.probe_from_image.m;
    let rows: Vec<String> =
        m.iter().map(|row| row.iter().map(|v| format!("{v:.9}")).collect::<Vec<_>>().join(" ")).collect();
    format!(
        "<PlusConfiguration version=\"2.1\">\n  <CoordinateDefinitions>\n    <Transform From=\"Image\" To=\"Probe\"\n      Matrix=\"\n        {}\"\n      Error=\"{:.6}\" />\n  </CoordinateDefinitions>\n</PlusConfiguration>\n",
        rows.join("\n        "),
        r.validation.mean_3d_mm
    )
}

/// `echo3d calibrate segment --seq SWEEP.igs.mha --config PHANTOM.xml`: the N-wire points
/// of each frame (its segmentation parameters and phantom from the config) with a status
/// per frame, as JSON and as text.
pub fn segment_command(seq: &Path, config: &Path) -> Result<(serde_json::Value, String), CalibError> {
    let params = crate::plus_xml::read_segmentation(config)?;
    let sequence = formats::read_sequence(seq)?;
    let video = video_frames(&sequence, &seq.display().to_string())?;
    let (w, h) = (video.width, video.height);
    let frames: Vec<serde_json::Value> = (0..sequence.frames.len())
        .map(|i| {
            let (status, points) = match crate::nwire::candidate_dots(sequence.frame_pixels(i), w, h, &params) {
                None => ("too many candidate dots", None),
                Some(dots) => match crate::nwire::find_pattern(&dots, &params) {
                    Some(p) => ("ok", Some(p.iter().map(|d| [d.x, d.y]).collect::<Vec<_>>())),
                    None => ("no pattern among the candidate dots", None),
                },
            };
            serde_json::json!({"frame": i, "status": status, "points_px": points})
        })
        .collect();
    let ok = frames.iter().filter(|f| f["status"] == "ok").count();
    let text = format!("{}: the N-wire pattern found in {ok} of {} frames", seq.display(), frames.len());
    Ok((serde_json::json!({"calibration": "segmentation", "frames": frames, "segmented": ok}), text))
}

/// Image -> Probe on the phantom of `config` from `points`: a PLUS probe calibration's
/// results file (its frames, and the file as read, with PLUS's own result) or a tracked
/// sweep of the phantom (`.igs.mha` / `.igs.nrrd`, segmented).
pub fn spatial_from(config: &Path, points: &Path) -> Result<(SpatialResult, crate::plus_xml::PlusResults), CalibError> {
    let phantom = read_phantom(config)?;
    if is_sequence(points) {
        return Ok((spatial_from_sequence(&phantom, config, points)?, crate::plus_xml::PlusResults::default()));
    }
    let results = read_results(points)?;
    let calibration = point_frames(&phantom, &results.calibration, "Probe", "Reference");
    let validation = point_frames(&phantom, &results.validation, "Probe", "Reference");
    Ok((crate::spatial::calibrate(&phantom, &calibration, &validation)?, results))
}

/// A tracked sequence (`.igs.mha` / `.igs.nrrd`) rather than a results file.
fn is_sequence(p: &Path) -> bool {
    let name = p.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    name.ends_with(".igs.mha") || name.ends_with(".igs.nrrd")
}

/// Image -> Probe from a tracked sweep of the phantom: each frame's N-wire points found
/// ([`crate::nwire`], the config's `<Segmentation>`), its pose (`Probe` to `Reference`);
/// every third frame kept apart for validation. The image's left-right and up-down order
/// of the lines against the phantom's depends on how the probe faces it: each of the
/// four is tried and the one with the smallest calibration error kept.
pub fn spatial_from_sequence(
    phantom: &crate::spatial::Phantom,
    config: &Path,
    seq_path: &Path,
) -> Result<SpatialResult, CalibError> {
    let params = crate::plus_xml::read_segmentation(config)?;
    if phantom.n_wires.len() != 2 {
        return Err(CalibError::Spatial(format!(
            "segmenting a sweep takes a phantom of two N-wires; {} has {}",
            config.display(),
            phantom.n_wires.len()
        )));
    }
    let seq = formats::read_sequence(seq_path)?;
    let what = seq_path.display().to_string();
    let video = video_frames(&seq, &what)?;
    let found: Vec<([crate::nwire::Dot; 6], geom::Mat4)> = seq
        .frames
        .iter()
        .enumerate()
        .filter_map(|(i, f)| {
            let mut repo = formats::TransformRepository::new();
            for (name, m, status) in &f.fields.transforms {
                repo.set(name.clone(), *m, status.unwrap_or(formats::TransformStatus::Ok));
            }
            let (pose, status) = repo.get("Probe", "Reference")?;
            if status != formats::TransformStatus::Ok {
                return None;
            }
            let dots = crate::nwire::candidate_dots(seq.frame_pixels(i), video.width, video.height, &params)?;
            Some((crate::nwire::find_pattern(&dots, &params)?, pose))
        })
        .collect();
    let mut best: Option<SpatialResult> = None;
    let mut last_error = None;
    for (swap_lines, reverse) in [(false, false), (false, true), (true, false), (true, true)] {
        let frames: Vec<crate::spatial::PointFrame> = found
            .iter()
            .map(|(dots, pose)| {
                let line = |k: usize| -> Vec<[f64; 2]> {
                    let mut l: Vec<[f64; 2]> = dots[3 * k..3 * k + 3].iter().map(|d| [d.x, d.y]).collect();
                    if reverse {
                        l.reverse();
                    }
                    l
                };
                let (a, b) = if swap_lines { (line(1), line(0)) } else { (line(0), line(1)) };
                crate::spatial::PointFrame { points_px: [a, b].concat(), reference_from_probe: *pose }
            })
            .collect();
        let (validation, calibration): (Vec<_>, Vec<_>) = frames.into_iter().enumerate().partition(|(i, _)| i % 3 == 2);
        let strip = |v: Vec<(usize, crate::spatial::PointFrame)>| v.into_iter().map(|x| x.1).collect::<Vec<_>>();
        match crate::spatial::calibrate(phantom, &strip(calibration), &strip(validation)) {
            Ok(r) if best.as_ref().is_none_or(|b| r.calibration.mean_3d_mm < b.calibration.mean_3d_mm) => {
                best = Some(r)
            }
            Ok(_) => {}
            Err(e) => last_error = Some(e),
        }
    }
    best.ok_or_else(|| {
        last_error
            .unwrap_or_else(|| CalibError::Spatial(format!("{what}: the N-wires were found in {} frames", found.len())))
    })
}
