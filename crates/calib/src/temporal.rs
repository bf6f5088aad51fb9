//! Temporal calibration: how late the tracker's poses are against the images, found as
//! PLUS's `vtkPlusTemporalCalibrationAlgo` finds it. The probe moves up and down over a
//! flat reflector; each image gives the reflector's depth ([`crate::line`]), each pose the
//! probe's position along its principal axis of motion; both signals, normalised, are
//! compared over candidate lags (the tracker's signal interpolated at the image times
//! plus the lag) and the lag of the best alignment wins: coarse steps of one image period
//! over +-`max_lag_secs`, then `resolution_secs` steps over +-3 periods around the best,
//! refined between samples by a parabola.
//!
//! Sign convention (PLUS's `TrackerLagSec`): the tracker's signal at `t + lag` matches the
//! images' at `t`. The principal axis has no sign, so both signs of the tracker's signal
//! are tried and the better alignment is kept (PLUS keeps the smaller lag of the two).

use crate::line::{find_line, ClipRect};
use crate::CalibError;

/// How the lag is searched.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TemporalParams {
    /// Largest lag tried either way, s (PLUS: 0.5).
    pub max_lag_secs: f64,
    /// The fine search's step, s (PLUS: 0.001).
    pub resolution_secs: f64,
    /// Where the reflector is looked for in the images (`None`: the whole image).
    pub clip: Option<ClipRect>,
}

impl Default for TemporalParams {
    fn default() -> Self {
        TemporalParams { max_lag_secs: 0.5, resolution_secs: 0.001, clip: None }
    }
}

/// The images: each frame's time, s, and pixels (u8, `width` x `height`, MF).
pub struct VideoInput<'a> {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// (time s, pixels) per frame, in time order.
    pub frames: Vec<(f64, &'a [u8])>,
}

/// The tracker: each sample's time, s, and the probe's position in the reference frame, mm.
pub struct TrackerInput {
    /// (time s, position mm) per sample with a valid pose, in time order.
    pub samples: Vec<(f64, [f64; 3])>,
}

/// The result and how good it is.
#[derive(Clone, Debug, PartialEq)]
pub struct TemporalResult {
    /// The tracker's lag, s, in PLUS's convention (tracker at `t + lag` matches video at `t`).
    pub tracker_lag_secs: f64,
    /// Correlation of the two signals at that lag (1: identical shapes).
    pub correlation: f64,
    /// RMS of the tracker's position about its best linear fit to the reflector's depth at
    /// that lag, mm.
    pub residual_rms_mm: f64,
    /// The tracker's signal was inverted for the best alignment.
    pub inverted: bool,
    /// Video frames in the common time range, and those whose line was found.
    pub video_frames: usize,
    /// Video frames whose line was found.
    pub frames_segmented: usize,
    /// Tracker samples in the common time range.
    pub tracker_samples: usize,
    /// Peak-to-peak of the reflector's depth, pixels, and of the tracker's position along
    /// its principal axis, mm.
    pub video_swing_px: f64,
    /// See `video_swing_px`.
    pub tracker_swing_mm: f64,
    /// The reflector's depth per segmented frame: (time s, y px at the clip's middle).
    pub video_signal: Vec<(f64, f64)>,
}

/// The tracker must swing at least this much along its principal axis, mm (PLUS: 8).
pub const MIN_TRACKER_SWING_MM: f64 = 8.0;
/// The reflector's depth must swing at least this much, pixels (PLUS: 30).
pub const MIN_VIDEO_SWING_PX: f64 = 30.0;
/// Fewest segmented frames the lag is computed from.
pub const MIN_FRAMES: usize = 10;

/// The reflector's depth in each frame (time s, y px at the clip's middle), for frames
/// whose line was found.
pub fn video_signal(video: &VideoInput<'_>, clip: Option<ClipRect>) -> Vec<(f64, f64)> {
    let clip = clip.unwrap_or(ClipRect::whole(video.width, video.height));
    let middle = clip.origin[0] as f64 + 0.5 * clip.size[0] as f64;
    video
        .frames
        .iter()
        .filter_map(|&(t, px)| {
            let line = find_line(px, video.width, video.height, clip)?;
            Some((t, line.y_at(middle).abs()))
        })
        .collect()
}

/// The tracker's positions projected on their principal axis of motion (the covariance's
/// largest eigenvector), with their times.
pub fn tracker_signal(tracker: &TrackerInput) -> Vec<(f64, f64)> {
    let axis = principal_axis(tracker.samples.iter().map(|s| s.1));
    tracker.samples.iter().map(|&(t, p)| (t, p[0] * axis[0] + p[1] * axis[1] + p[2] * axis[2])).collect()
}

/// The unit eigenvector of the largest eigenvalue of the points' covariance (power
/// iteration; x when the points do not spread).
fn principal_axis(points: impl Iterator<Item = [f64; 3]> + Clone) -> [f64; 3] {
    let n = points.clone().count().max(1) as f64;
    let mut mean = [0.0; 3];
    for p in points.clone() {
        (0..3).for_each(|a| mean[a] += p[a] / n);
    }
    let mut c = [[0.0; 3]; 3];
    for p in points {
        let d = [p[0] - mean[0], p[1] - mean[1], p[2] - mean[2]];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] += d[i] * d[j] / n;
            }
        }
    }
    // Start from the column of largest norm, so the start is never orthogonal to the axis.
    let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let mut v =
        (0..3).map(|j| [c[0][j], c[1][j], c[2][j]]).fold([0.0; 3], |b, v| if norm(v) > norm(b) { v } else { b });
    for _ in 0..200 {
        let w = [0, 1, 2].map(|i| c[i][0] * v[0] + c[i][1] * v[1] + c[i][2] * v[2]);
        let l = norm(w);
        if l == 0.0 {
            return [1.0, 0.0, 0.0];
        }
        v = w.map(|x| x / l);
    }
    v
}

/// `signal` (time order) linearly interpolated at `t`, or `None` outside its times.
fn interpolate(signal: &[(f64, f64)], t: f64) -> Option<f64> {
    let (first, last) = (signal.first()?, signal.last()?);
    if !(t >= first.0 && t <= last.0) {
        return None;
    }
    // The first sample at or after `t` (one exists: `t <= last`).
    let i = signal.partition_point(|s| s.0 < t);
    if i == 0 {
        return Some(first.1);
    }
    let (a, b) = (signal[i - 1], signal[i]);
    let f = if b.0 > a.0 { (t - a.0) / (b.0 - a.0) } else { 0.0 };
    Some(a.1 + (b.1 - a.1) * f)
}

/// The correlation of `fixed` with `moving` interpolated at the fixed times plus `lag`.
fn correlation(fixed: &[(f64, f64)], moving: &[(f64, f64)], lag: f64) -> Option<f64> {
    let pairs: Vec<(f64, f64)> = fixed.iter().filter_map(|&(t, v)| Some((v, interpolate(moving, t + lag)?))).collect();
    pearson(&pairs)
}

/// Pearson's correlation of the pairs, `None` for fewer than 3 or a constant side.
fn pearson(pairs: &[(f64, f64)]) -> Option<f64> {
    let n = pairs.len() as f64;
    if pairs.len() < 3 {
        return None;
    }
    let (ma, mb) = (pairs.iter().map(|p| p.0).sum::<f64>() / n, pairs.iter().map(|p| p.1).sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for &(a, b) in pairs {
        let (da, db) = (a - ma, b - mb);
        (sab, saa, sbb) = (sab + da * db, saa + da * da, sbb + db * db);
    }
    (saa > 0.0 && sbb > 0.0).then(|| sab / (saa * sbb).sqrt())
}

fn swing(signal: &[(f64, f64)]) -> f64 {
    let (lo, hi) = signal.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| (lo.min(s.1), hi.max(s.1)));
    if hi >= lo {
        hi - lo
    } else {
        0.0
    }
}

/// The best lag in `lo..=hi` by `step` of `score`, and its score.
fn best_of(lo: f64, hi: f64, step: f64, score: &impl Fn(f64) -> Option<f64>) -> Option<(f64, f64)> {
    let n = ((hi - lo) / step).round().max(0.0) as usize;
    (0..=n)
        .filter_map(|k| {
            let lag = lo + k as f64 * step;
            Some((lag, score(lag)?))
        })
        .fold(None, |b: Option<(f64, f64)>, c| if b.is_none_or(|b| c.1 > b.1) { Some(c) } else { b })
}

/// Finds the tracker's lag against the images.
pub fn calibrate(
    video: &VideoInput<'_>,
    tracker: &TrackerInput,
    p: &TemporalParams,
) -> Result<TemporalResult, CalibError> {
    let check = |ok: bool, what: String| if ok { Ok(()) } else { Err(CalibError::Temporal(what)) };
    check(
        p.max_lag_secs.is_finite() && p.max_lag_secs > 0.0,
        format!("max lag {} s must be positive", p.max_lag_secs),
    )?;
    check(
        p.resolution_secs.is_finite() && p.resolution_secs >= 1e-5,
        format!("resolution {} s must be at least 1e-5 s", p.resolution_secs),
    )?;
    let span = |ts: &mut dyn Iterator<Item = f64>| {
        ts.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| (a.min(t), b.max(t)))
    };
    let (v0, v1) = span(&mut video.frames.iter().map(|f| f.0));
    let (t0, t1) = span(&mut tracker.samples.iter().map(|s| s.0));
    let (c0, c1) = (v0.max(t0), v1.min(t1));
    check(
        c0 + p.max_lag_secs < c1 - p.max_lag_secs,
        format!(
            "the images ({v0:.3}..{v1:.3} s) and the tracker ({t0:.3}..{t1:.3} s) share too short a time range for lags of +-{} s",
            p.max_lag_secs
        ),
    )?;
    // The images within the common range less the lag either way, so that every lag tried
    // reads the tracker inside its own range; the tracker over the common range.
    let frames: Vec<(f64, &[u8])> =
        video.frames.iter().copied().filter(|f| f.0 >= c0 + p.max_lag_secs && f.0 <= c1 - p.max_lag_secs).collect();
    let fixed = video_signal(&VideoInput { width: video.width, height: video.height, frames: frames.clone() }, p.clip);
    let in_range =
        TrackerInput { samples: tracker.samples.iter().copied().filter(|s| s.0 >= c0 && s.0 <= c1).collect() };
    let moving = tracker_signal(&in_range);
    check(
        fixed.len() >= MIN_FRAMES,
        format!(
            "the reflector's line was found in {} of {} frames (at least {MIN_FRAMES} needed): no flat reflector in view, or a clip rectangle off it",
            fixed.len(),
            frames.len()
        ),
    )?;
    let (video_swing_px, tracker_swing_mm) = (swing(&fixed), swing(&moving));
    check(
        tracker_swing_mm >= MIN_TRACKER_SWING_MM,
        format!("the probe moved {tracker_swing_mm:.1} mm along its main axis (at least {MIN_TRACKER_SWING_MM} mm needed): move it up and down over the reflector"),
    )?;
    check(
        video_swing_px >= MIN_VIDEO_SWING_PX,
        format!("the reflector's depth changed by {video_swing_px:.1} pixels (at least {MIN_VIDEO_SWING_PX} needed)"),
    )?;
    let period = (fixed[fixed.len() - 1].0 - fixed[0].0) / (fixed.len() - 1) as f64;
    let search = |sign: f64| -> Option<(f64, f64)> {
        let score = |lag: f64| correlation(&fixed, &moving, lag).map(|r| sign * r);
        let (coarse, _) = best_of(-p.max_lag_secs, p.max_lag_secs, period.max(p.resolution_secs), &score)?;
        let (lo, hi) = ((coarse - 3.0 * period).max(-p.max_lag_secs), (coarse + 3.0 * period).min(p.max_lag_secs));
        let (fine, r) = best_of(lo, hi, p.resolution_secs, &score)?;
        // A parabola through the best fine sample and its neighbours.
        let h = p.resolution_secs;
        let refined = match (score(fine - h), score(fine + h)) {
            (Some(a), Some(c)) if a + c - 2.0 * r < 0.0 => fine + 0.5 * h * (a - c) / (a + c - 2.0 * r),
            _ => fine,
        };
        Some((refined, score(refined).unwrap_or(r)))
    };
    let (up, down) = (search(1.0), search(-1.0));
    let ((lag, r), inverted) = match (up, down) {
        (Some(a), Some(b)) if b.1 > a.1 => (b, true),
        (Some(a), _) => (a, false),
        (None, Some(b)) => (b, true),
        (None, None) => return Err(CalibError::Temporal("the signals could not be compared at any lag".into())),
    };
    // The tracker's position about its best linear fit to the depth, at that lag.
    let pairs: Vec<(f64, f64)> = fixed.iter().filter_map(|&(t, v)| Some((v, interpolate(&moving, t + lag)?))).collect();
    let residual_rms_mm = fit_residual_rms(&pairs);
    Ok(TemporalResult {
        tracker_lag_secs: lag,
        correlation: r,
        residual_rms_mm,
        inverted,
        video_frames: frames.len(),
        frames_segmented: fixed.len(),
        tracker_samples: moving.len(),
        video_swing_px,
        tracker_swing_mm,
        video_signal: fixed,
    })
}

/// RMS of `b` about its least-squares line in `a`.
fn fit_residual_rms(pairs: &[(f64, f64)]) -> f64 {
    let n = pairs.len().max(1) as f64;
    let (ma, mb) = (pairs.iter().map(|p| p.0).sum::<f64>() / n, pairs.iter().map(|p| p.1).sum::<f64>() / n);
    let (sab, saa) =
        pairs.iter().fold((0.0, 0.0), |(sab, saa), &(a, b)| (sab + (a - ma) * (b - mb), saa + (a - ma) * (a - ma)));
    let slope = if saa > 0.0 { sab / saa } else { 0.0 };
    (pairs.iter().map(|&(a, b)| (b - mb - slope * (a - ma)).powi(2)).sum::<f64>() / n).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames of 160 x 200 with a bright band at depth `60 + 50 sin(2 pi t / 1.3)` px,
    /// 12 frames/s for 12 s; the tracker at 100 Hz moving 0.1 mm a pixel along a tilted
    /// axis, `lag` s late (its sample at `t + lag` is the probe's position at `t`).
    fn rig(lag: f64) -> (Vec<(f64, Vec<u8>)>, TrackerInput) {
        let depth = |t: f64| 80.0 + 50.0 * (2.0 * std::f64::consts::PI * t / 1.3).sin();
        let (w, h) = (160usize, 200usize);
        let frames = (0..144)
            .map(|k| {
                let t = 100.0 + k as f64 / 12.0;
                let yc = depth(t);
                let mut px = vec![12u8; w * h];
                for y in 0..h {
                    let d = (y as f64 - yc).abs();
                    if d < 2.5 {
                        px[y * w..(y + 1) * w].fill((230.0 - 50.0 * d) as u8);
                    }
                }
                (t, px)
            })
            .collect();
        let axis = [0.6, 0.0, 0.8];
        let samples = (0..1300)
            .map(|k| {
                let t = 99.5 + k as f64 / 100.0;
                let s = 0.1 * depth(t - lag);
                (t, [10.0 + s * axis[0], -4.0, 30.0 + s * axis[2]])
            })
            .collect();
        (frames, TrackerInput { samples })
    }

    #[test]
    fn a_known_lag_is_recovered_within_a_millisecond() {
        for lag in [-0.0648, 0.0, 0.137] {
            let (frames, tracker) = rig(lag);
            let video =
                VideoInput { width: 160, height: 200, frames: frames.iter().map(|(t, p)| (*t, &p[..])).collect() };
            let r = calibrate(&video, &tracker, &TemporalParams::default()).expect("calibrates");
            assert!((r.tracker_lag_secs - lag).abs() < 1e-3, "lag {lag}: {r:?}");
            assert!(r.correlation > 0.999, "{r:?}");
            assert_eq!(r.frames_segmented, r.video_frames);
        }
    }

    #[test]
    fn no_reflector_and_no_motion_are_refused_by_name() {
        let (frames, tracker) = rig(0.0);
        let blank = vec![12u8; 160 * 200];
        let video =
            VideoInput { width: 160, height: 200, frames: frames.iter().map(|(t, _)| (*t, &blank[..])).collect() };
        let e = calibrate(&video, &tracker, &TemporalParams::default()).unwrap_err().to_string();
        assert!(e.contains("reflector") && e.contains("found in 0 of"), "{e}");
        let still = TrackerInput { samples: tracker.samples.iter().map(|&(t, _)| (t, [1.0, 2.0, 3.0])).collect() };
        let video = VideoInput { width: 160, height: 200, frames: frames.iter().map(|(t, p)| (*t, &p[..])).collect() };
        let e = calibrate(&video, &still, &TemporalParams::default()).unwrap_err().to_string();
        assert!(e.contains("moved 0.0 mm"), "{e}");
        let late = TrackerInput { samples: tracker.samples.iter().map(|&(t, p)| (t + 20.0, p)).collect() };
        let e = calibrate(&video, &late, &TemporalParams::default()).unwrap_err().to_string();
        assert!(e.contains("share too short a time range"), "{e}");
    }
}
