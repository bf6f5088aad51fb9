//! The calibrations' inputs from PLUS's recordings (the images of a video buffer and the
//! probe's positions of a tracker buffer, `.igs.mha`, as PLUS's fCal records them) and
//! from an echo3d session (its frames and its tracker's own samples, on one clock).

use formats::{ElementType, Sequence, TransformRepository, TransformStatus};

use crate::temporal::{TrackerInput, VideoInput};
use crate::CalibError;

/// The frames of `seq` with an image and a time stamp, as the temporal calibration takes
/// them (u8, one channel); `what` names the file in errors.
pub fn video_frames<'a>(seq: &'a Sequence, what: &str) -> Result<VideoInput<'a>, CalibError> {
    if seq.element != ElementType::U8 || seq.channels != 1 {
        return Err(CalibError::Input(format!(
            "{what}: the images must be 8-bit grey (one channel of MET_UCHAR), found {} channel(s) of {}",
            seq.channels,
            seq.element.met_name()
        )));
    }
    if seq.width == 0 || seq.height == 0 {
        return Err(CalibError::Input(format!("{what}: holds no images ({} x {} pixels)", seq.width, seq.height)));
    }
    let frames: Vec<(f64, &[u8])> = seq
        .frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.fields.image_ok)
        .filter_map(|(i, f)| Some((f.fields.timestamp_secs?, seq.frame_pixels(i))))
        .collect();
    check_times(frames.iter().map(|f| f.0), what)?;
    Ok(VideoInput { width: seq.width, height: seq.height, frames })
}

/// The probe's position (`probe` to `reference`, e.g. `Probe` to `Reference` through
/// `ProbeToTracker` and `ReferenceToTracker`) at each frame of `seq` where the chain is OK.
pub fn tracker_positions(seq: &Sequence, probe: &str, reference: &str, what: &str) -> Result<TrackerInput, CalibError> {
    let samples: Vec<(f64, [f64; 3])> = seq
        .frames
        .iter()
        .filter_map(|f| {
            let t = f.fields.timestamp_secs?;
            let mut repo = TransformRepository::new();
            for (name, m, status) in &f.fields.transforms {
                repo.set(name.clone(), *m, status.unwrap_or(TransformStatus::Ok));
            }
            let (m, status) = repo.get(probe, reference)?;
            (status == TransformStatus::Ok).then(|| (t, m.column(3).to_array()))
        })
        .collect();
    if samples.is_empty() {
        return Err(CalibError::Input(format!(
            "{what}: no frame has a valid {probe} to {reference} transform (and a time stamp)"
        )));
    }
    check_times(samples.iter().map(|s| s.0), what)?;
    Ok(TrackerInput { samples })
}

/// Time stamps must be finite and increase.
fn check_times(times: impl Iterator<Item = f64>, what: &str) -> Result<(), CalibError> {
    let mut last = f64::NEG_INFINITY;
    for (i, t) in times.enumerate() {
        if !t.is_finite() || t <= last {
            return Err(CalibError::Input(format!(
                "{what}: time stamp {t} of frame {i} is not finite or does not follow the one before ({last})"
            )));
        }
        last = t;
    }
    Ok(())
}

/// The frames (their capture times and pixels) and the tracker's samples (the probe's
/// position in the tracker frame at the tracker's own times) of a recorded session, as
/// the temporal calibration takes them; frames of another size than the first are left
/// out.
pub fn session_inputs<'a>(
    session: &'a formats::session::Session,
    what: &str,
) -> Result<(VideoInput<'a>, TrackerInput), CalibError> {
    let first =
        session.frames.first().ok_or_else(|| CalibError::Input(format!("{what}: the session holds no frame")))?;
    let (width, height) = (first.meta.width, first.meta.height);
    let frames: Vec<(f64, &[u8])> = session
        .frames
        .iter()
        .filter(|f| f.meta.image_ok && f.meta.width == width && f.meta.height == height)
        .filter(|f| f.pixels.len() == width * height)
        .map(|f| (f.meta.acquired_secs, &f.pixels[..]))
        .collect();
    let samples: Vec<(f64, [f64; 3])> =
        session.tracker.iter().map(|t| (t.time_secs, t.tracker_from_probe.column(3).to_array())).collect();
    if samples.is_empty() {
        return Err(CalibError::Input(format!(
            "{what}: the session holds no tracker sample (a replay of posed frames has none)"
        )));
    }
    check_times(frames.iter().map(|f| f.0), what)?;
    check_times(samples.iter().map(|s| s.0), what)?;
    Ok((VideoInput { width, height, frames }, TrackerInput { samples }))
}
