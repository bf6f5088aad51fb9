//! A PLUS sequence as a replay's frames: each with its pose (PLUS's transform chain) and
//! its time from the first frame, and PLUS's output grid for them. Used by the replay
//! source, the session importer and the benchmarks.

use acquire::Frame;
use formats::PlusConfig;
use geom::Grid;

/// Largest gap between two consecutive recorded frames a replay waits out, seconds; a
/// larger jump (or a time stamp that is not finite, or runs backwards) marks the frame bad.
pub const MAX_REPLAY_GAP_SECS: f64 = 10.0;

/// A PLUS sequence's frames with their poses (PLUS's transform chain; a frame PLUS leaves
/// out has none, and sync rejects and counts it), timed from its first frame, and PLUS's
/// output grid for them. A frame whose time stamp is not finite, runs backwards or jumps
/// more than [`MAX_REPLAY_GAP_SECS`] is kept in order but loses its pose (rejected and
/// counted, never waited for), and the replay goes on at the last good time.
pub fn replay_frames(config: &PlusConfig, seq: &formats::Sequence) -> Result<(Vec<Frame>, Grid), plus::PlusError> {
    let mut skips = plus::SkipCounts::default();
    let mut warnings = Vec::new();
    let poses = plus::frame_poses(config, seq, &mut skips, &mut warnings);
    for w in &warnings {
        tracing::warn!("{w}");
    }
    let grid = plus::output_grid(config, seq.width, seq.height, &poses)?;
    let n = seq.width * seq.height;
    let stamps: Vec<Option<f64>> = seq.frames.iter().map(|f| f.fields.timestamp_secs).collect();
    let t0 = stamps.iter().flatten().copied().find(|t| t.is_finite()).unwrap_or(0.0);
    let (mut last, mut bad) = (0.0f64, Vec::new());
    let mut frames = Vec::with_capacity(poses.len());
    for (i, p) in poses.iter().enumerate() {
        let t = stamps[i].map_or(last + 1.0 / 30.0, |t| t - t0);
        let good = t.is_finite() && t >= last && t - last <= MAX_REPLAY_GAP_SECS;
        if !good {
            bad.push(p.number);
        }
        let time_secs = if good { t } else { last };
        last = time_secs;
        frames.push(Frame {
            number: p.number,
            time_secs,
            width: seq.width,
            height: seq.height,
            pixels: seq.pixels[i * n..(i + 1) * n].to_vec(),
            reference_from_image: p.reference_from_image.filter(|_| good),
        });
    }
    if !bad.is_empty() {
        tracing::warn!(
            "{} frame(s) with a bad time stamp (not finite, backwards, or a jump over {MAX_REPLAY_GAP_SECS} s) are rejected: {bad:?}",
            bad.len()
        );
    }
    Ok((frames, grid))
}
