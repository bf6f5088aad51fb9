//! Sessions read back: the typed header, the deterministic replay plan (the frames the
//! live worker inserted, in its merge boundaries, with the settings changes where they
//! took effect), the frames for the engine's replay source, and conversion to and from
//! PLUS sequences (`.igs.mha` / `.igs.nrrd` with the config XML that reconstructs them).
//!
//! Determinism: the reconstruction inserts frame after frame whatever the merges, so the
//! volume depends only on which frames were inserted, in which order, and where the
//! reconstruction settings changed; the plan follows the recorded boundaries as well, so
//! the image after each step is also the live one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use acquire::Frame;
use formats::session::{
    FrameMeta, FrameOutcome, RecordedTransform, Session, SessionCompression, SessionFrame, SessionWriter,
    UpdateBoundary,
};
use formats::{FrameFields, PlusConfig, Sequence, SequenceFrame, TransformName, TransformStatus};
use geom::{Grid, Mat4};
use recon::ReconParams;
use render::{Camera, RenderSettings};

use crate::change::SettingsChange;
use crate::header::{PipelineSettings, SessionHeader, SourceInfo};

/// Why a session could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// Reading or writing a file.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// PLUS's grid or poses.
    #[error(transparent)]
    Plus(#[from] plus::PlusError),
    /// The header does not describe a usable session.
    #[error("{path}: header: {message}")]
    Header {
        /// The session file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The session cannot be converted as asked.
    #[error("{path}: {message}")]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// Why not.
        message: String,
    },
}

/// A session with its typed header.
#[derive(Clone, Debug)]
pub struct LoadedSession {
    /// The records as read (with the recovery report).
    pub session: Session,
    /// The header.
    pub header: SessionHeader,
    /// Settings changes whose JSON this build does not read (counted, skipped).
    pub unreadable_changes: usize,
    changes: Vec<(u64, SettingsChange)>,
}

/// A gap in a session's frames.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Gap {
    /// The frame before it.
    pub after_frame: u64,
    /// When, seconds into the session.
    pub at_secs: f64,
    /// How long, seconds.
    pub seconds: f64,
    /// Frame numbers skipped.
    pub frames_missing: u64,
}

/// One step of a replay.
#[derive(Clone, Debug)]
pub enum Step<'a> {
    /// Insert these frames in one update (as the live worker merged them).
    Insert(Vec<&'a SessionFrame>),
    /// Apply a recorded change.
    Change(&'a SettingsChange),
}

/// Opens a session file: the recovered records and the header, checked (grid and
/// reconstruction settings valid). A truncated file opens with what it has; see
/// `session.recovery`.
pub fn open_session(path: &Path) -> Result<LoadedSession, SessionError> {
    LoadedSession::new(formats::session::read_session(path)?)
}

impl LoadedSession {
    /// Types and checks `session`'s header and changes.
    pub fn new(session: Session) -> Result<Self, SessionError> {
        let path = session.path.clone();
        let bad = |message: String| SessionError::Header { path: path.clone(), message };
        let header: SessionHeader = serde_json::from_value(session.header.clone()).map_err(|e| bad(e.to_string()))?;
        let g = header.settings.grid;
        Grid::new(g.origin_mm, g.spacing_mm, g.dims).map_err(|e| bad(format!("grid: {e}")))?;
        // The same checks as the command line's: a recorded step of 0 or an arity of 1000 is
        // refused here, not rendered.
        header.settings.render.validate().map_err(|e| bad(format!("render: {e}")))?;
        let mut changes = Vec::new();
        let mut unreadable_changes = 0;
        for s in &session.settings {
            match serde_json::from_value::<SettingsChange>(s.change.clone()) {
                Ok(c) => {
                    if let SettingsChange::Render(r) = &c {
                        let after = s.after_frames;
                        r.validate().map_err(|e| bad(format!("settings change after frame {after}: render: {e}")))?;
                    }
                    changes.push((s.after_frames, c));
                }
                Err(e) => {
                    unreadable_changes += 1;
                    tracing::warn!("{}: settings change after frame {}: {e}", path.display(), s.after_frames);
                }
            }
        }
        Ok(LoadedSession { session, header, unreadable_changes, changes })
    }

    /// The reconstruction settings a replay starts with (`threads` per frame).
    pub fn recon_params(&self, threads: usize) -> ReconParams {
        ReconParams { threads: threads.max(1), ..self.header.settings.recon }
    }

    /// The recorded changes with the number of frames taken before each.
    pub fn changes(&self) -> &[(u64, SettingsChange)] {
        &self.changes
    }

    /// The distance measurements at the end of the session (its last recorded list).
    pub fn rulers(&self) -> Vec<formats::markups::Ruler> {
        self.changes
            .iter()
            .rev()
            .find_map(|(_, c)| match c {
                SettingsChange::Rulers(r) => Some(r.clone()),
                _ => None,
            })
            .unwrap_or_default()
    }

    /// The replay: the frames the live worker took, in its merge boundaries, with each
    /// recorded change before the first update that followed it. A boundary naming a frame
    /// the recording lacks (dropped or cut off) skips that frame; accepted frames after
    /// the last one a boundary names (the recording stopped before the worker took them)
    /// and, without any boundary (an imported sequence, or none survived), every accepted
    /// frame are one step each.
    /// Returns the steps and the number of frames named but missing.
    pub fn plan(&self) -> (Vec<Step<'_>>, usize) {
        let frames = &self.session.frames;
        let mut by_number: HashMap<u64, &SessionFrame> = HashMap::with_capacity(frames.len());
        for f in frames {
            by_number.entry(f.meta.number).or_insert(f);
        }
        // Accepted frames after the last one a boundary names (recording stopped before
        // the worker took them; or no boundary at all) are one step each.
        let named_up_to = self.session.updates.iter().flat_map(|b| b.frames.iter().copied()).max();
        let mut boundaries: Vec<UpdateBoundary> = self.session.updates.clone();
        boundaries.extend(
            frames
                .iter()
                .filter(|f| f.meta.outcome == FrameOutcome::Accepted && named_up_to.is_none_or(|n| f.meta.number > n))
                .map(|f| UpdateBoundary { time_secs: f.meta.received_secs, frames: vec![f.meta.number] }),
        );
        let mut steps = Vec::with_capacity(boundaries.len() + self.changes.len());
        let (mut taken, mut missing, mut next_change) = (0u64, 0usize, 0usize);
        for b in &boundaries {
            while next_change < self.changes.len() && self.changes[next_change].0 <= taken {
                steps.push(Step::Change(&self.changes[next_change].1));
                next_change += 1;
            }
            let batch: Vec<&SessionFrame> = b.frames.iter().filter_map(|n| by_number.get(n).copied()).collect();
            missing += b.frames.len() - batch.len();
            taken += b.frames.len() as u64;
            if !batch.is_empty() {
                steps.push(Step::Insert(batch));
            }
        }
        steps.extend(self.changes[next_change..].iter().map(|(_, c)| Step::Change(c)));
        (steps, missing)
    }

    /// Gaps in the session: time jumps over twice the median frame interval, and frame
    /// numbers that skip (frames the source numbered but the recording lacks); with the
    /// frame numbers missing in all.
    pub fn gaps(&self) -> (Vec<Gap>, u64) {
        let f = &self.session.frames;
        let dt: Vec<f64> = f.windows(2).map(|w| w[1].meta.acquired_secs - w[0].meta.acquired_secs).collect();
        let median = crate::stats::median(&dt);
        let mut out = Vec::new();
        let mut missing_numbers = 0u64;
        for w in f.windows(2) {
            let (a, b) = (&w[0].meta, &w[1].meta);
            let d = b.acquired_secs - a.acquired_secs;
            let skipped = b.number.saturating_sub(a.number.saturating_add(1));
            missing_numbers = missing_numbers.saturating_add(skipped);
            if (median > 0.0 && d > 2.0 * median) || skipped > 0 {
                out.push(Gap {
                    after_frame: a.number,
                    at_secs: a.acquired_secs - self.header.started_secs,
                    seconds: d,
                    frames_missing: skipped,
                });
            }
        }
        (out, missing_numbers)
    }

    /// The frames a replay inserts, in order, as the engine's source takes them (times
    /// from the first, poses as recorded).
    pub fn replay_frames(&self) -> Vec<Frame> {
        let (steps, _) = self.plan();
        let mut out = Vec::new();
        for s in steps {
            if let Step::Insert(batch) = s {
                out.extend(batch.into_iter().map(to_frame));
            }
        }
        let t0 = out.first().map_or(0.0, |f| f.time_secs);
        let mut last = 0.0f64;
        for f in &mut out {
            // Recorded times only go forwards; clamp anything odd rather than wait on it.
            let t = f.time_secs - t0;
            last = if t.is_finite() && t >= last { t.min(last + crate::sequence::MAX_REPLAY_GAP_SECS) } else { last };
            f.time_secs = last;
        }
        out
    }
}

fn to_frame(f: &SessionFrame) -> Frame {
    Frame {
        number: f.meta.number,
        time_secs: f.meta.acquired_secs,
        width: f.meta.width,
        height: f.meta.height,
        pixels: f.pixels.clone(),
        reference_from_image: f.meta.reference_from_image,
    }
}

/// The default render settings for a volume in `bounds`: the camera framing them at
/// `width` x `height`, every other setting its default (what a session gets that
/// recorded none).
pub fn default_render(bounds: &geom::Aabb, width: usize, height: usize) -> RenderSettings {
    RenderSettings {
        camera: Camera::framing(bounds, width, height),
        tf: Default::default(),
        shading: Default::default(),
        mode: Default::default(),
        step_voxels: RenderSettings::DEFAULT_STEP_VOXELS,
        clipping: Default::default(),
        cache: Default::default(),
        sampling: Default::default(),
    }
}

/// Formats a matrix as PLUS writes one (16 numbers, row-major; shortest exact form).
/// The PLUS sequence of a session: every frame with its named transforms (a live frame's
/// `ProbeToTracker`; a frame with a pose but no transform gets `ImageToReference`),
/// `Timestamp` = acquisition time, `ImageStatus` INVALID for frames the motion gate held
/// back (PLUS skips them as the live pipeline did).
pub fn to_sequence(s: &LoadedSession) -> Result<Sequence, SessionError> {
    let frames = &s.session.frames;
    let first = frames.first().ok_or_else(|| SessionError::Unsupported {
        path: s.session.path.clone(),
        message: "the session has no frames to export".into(),
    })?;
    let (width, height) = (first.meta.width, first.meta.height);
    let mut pixels = Vec::with_capacity(width * height * frames.len());
    let mut out = Vec::with_capacity(frames.len());
    for (index, f) in frames.iter().enumerate() {
        if (f.meta.width, f.meta.height) != (width, height) {
            return Err(SessionError::Unsupported {
                path: s.session.path.clone(),
                message: format!(
                    "frame {} is {} x {} but the first is {width} x {height}: a PLUS sequence has one frame size",
                    f.meta.number, f.meta.width, f.meta.height
                ),
            });
        }
        pixels.extend_from_slice(&f.pixels);
        let mut transforms = Vec::new();
        for t in &f.meta.transforms {
            let name = TransformName::parse(&t.name).ok_or_else(|| SessionError::Unsupported {
                path: s.session.path.clone(),
                message: format!("frame {}: transform name `{}` is not FromToTo", f.meta.number, t.name),
            })?;
            transforms.push((name, Mat4::from_row_major(t.matrix), t.status.as_deref().map(TransformStatus::parse)));
        }
        if f.meta.transforms.is_empty() {
            let (m, status) = match f.meta.reference_from_image {
                Some(m) => (m, TransformStatus::Ok),
                None => (Mat4::IDENTITY, TransformStatus::Invalid),
            };
            transforms.push((TransformName::new("Image", "Reference"), m, Some(status)));
        }
        out.push(SequenceFrame {
            index,
            fields: FrameFields {
                transforms,
                timestamp_secs: Some(f.meta.acquired_secs),
                image_ok: f.meta.image_ok && f.meta.outcome != FrameOutcome::Gated,
                other: f.meta.fields.clone(),
            },
        });
    }
    Ok(Sequence {
        width,
        height,
        channels: 1,
        element: formats::ElementType::U8,
        stored_orientation: formats::ImageOrientation::Mf,
        frames: out,
        global_fields: Vec::new(),
        pixels,
    })
}

/// The PLUS config that reconstructs [`to_sequence`]'s output: the imported config as it
/// was, or for a live session ImageToProbe and TrackerToReference from the header and a
/// `<VolumeReconstruction>` on the session's grid (PLUS's paste in the session's
/// interpolation; the paper's methods, which PLUS lacks, as LINEAR).
pub fn plus_config_xml(s: &LoadedSession) -> String {
    if let Some(xml) = &s.header.source.plus_config_xml {
        return xml.clone();
    }
    let h = &s.header;
    let g = h.settings.grid;
    // PLUS pastes in its own ways only: the paper's methods are exported as PLUS's linear
    // MEAN paste, the nearest of them.
    let (interpolation, compounding) = match h.settings.recon.method {
        recon::Method::Plus(p) => (p.interpolation, p.compounding),
        _ => (recon::Interpolation::Linear, recon::Compounding::Mean),
    };
    let o = g.origin_mm;
    let extent = |d: usize| d as i64 - 1;
    let config = PlusConfig {
        transforms: vec![
            (TransformName::new("Image", "Probe"), h.settings.probe_from_image),
            (TransformName::new("Tracker", "Reference"), h.settings.reference_from_tracker),
        ],
        volume_reconstruction: formats::VolumeReconstructionConfig {
            output_spacing_mm: g.spacing_mm.to_array(),
            output_origin_mm: Some([o.x, o.y, o.z]),
            output_extent: Some([0, extent(g.dims[0]), 0, extent(g.dims[1]), 0, extent(g.dims[2])]),
            interpolation,
            optimization: recon::Optimization::None,
            compounding,
            number_of_threads: 1,
            ..Default::default()
        },
        has_volume_reconstruction: true,
        warnings: Vec::new(),
    };
    config.to_xml(Some(&format!("Exported by echo3d from {} ({})", s.session.path.display(), h.source.name)))
}

/// A PLUS sequence (with its config) as a session: every frame with its named transforms
/// as the sequence has them and the pose PLUS's transform chain gives it; one update per
/// frame PLUS reconstructs (its skip interval honoured), so replaying the session inserts
/// what `echo3d reconstruct` inserts, in the same order.
pub fn import_sequence(
    seq_path: &Path,
    config_path: &Path,
    out: &Path,
    compression: SessionCompression,
) -> Result<u64, SessionError> {
    let config = PlusConfig::read(config_path)?;
    let seq = formats::read_sequence(seq_path)?;
    if seq.element != formats::ElementType::U8 || seq.channels != 1 {
        return Err(SessionError::Unsupported {
            path: seq_path.to_path_buf(),
            message: "only 8-bit single-channel frames can be imported".into(),
        });
    }
    let (frames, grid) = crate::sequence::replay_frames(&config, &seq)?;
    let threads = crate::stats::available_threads();
    let header = SessionHeader {
        format_version: 0,
        source: SourceInfo {
            name: format!("import:{}", seq_path.display()),
            arm_calibration: None,
            plus_config_xml: Some(formats::read_text(config_path)?),
            sim_sweep: None,
        },
        created_unix_secs: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64()),
        started_secs: 0.0,
        inserted_before: 0,
        settings: PipelineSettings {
            grid,
            recon: plus::recon_params(&config, None, threads),
            render: default_render(&grid.bounds(), 256, 256),
            probe_from_image: Mat4::IDENTITY,
            reference_from_tracker: Mat4::IDENTITY,
            latency_secs: 0.0,
            pose_tolerance_secs: 0.0,
            gate_mm: -1.0,
            gate_deg: -1.0,
            geometry: Default::default(),
        },
    };
    let value = serde_json::to_value(&header)
        .map_err(|e| SessionError::Header { path: out.to_path_buf(), message: e.to_string() })?;
    write_whole(out, |tmp| {
        let mut w = SessionWriter::create(tmp, &value, compression)?;
        let skip = config.volume_reconstruction.skip_interval.max(1);
        let mut used = 0usize;
        for (i, (f, sf)) in frames.iter().zip(&seq.frames).enumerate() {
            let posed = f.reference_from_image.is_some();
            let outcome = match (posed, i % skip == 0) {
                (false, _) => FrameOutcome::Rejected,
                (true, true) => FrameOutcome::Accepted,
                (true, false) => FrameOutcome::Gated,
            };
            let meta = FrameMeta {
                number: f.number,
                acquired_secs: sf.fields.timestamp_secs.unwrap_or(f.time_secs),
                received_secs: f.time_secs,
                width: f.width,
                height: f.height,
                outcome,
                reference_from_image: f.reference_from_image,
                transforms: sf
                    .fields
                    .transforms
                    .iter()
                    .map(|(name, m, status)| RecordedTransform {
                        name: name.to_string(),
                        matrix: m.to_row_major(),
                        status: status.map(|s| s.as_str().to_string()),
                    })
                    .collect(),
                image_ok: sf.fields.image_ok,
                fields: sf.fields.other.clone(),
            };
            w.frame(&meta, &f.pixels)?;
            if outcome == FrameOutcome::Accepted {
                used += 1;
                w.update(&UpdateBoundary { time_secs: f.time_secs, frames: vec![f.number] })?;
            }
        }
        tracing::info!("imported {} frames ({used} reconstructed) from {}", frames.len(), seq_path.display());
        Ok(w.finish()?)
    })
}

/// Writes the records `s` holds (a recovered prefix, say) to a new, finished session file
/// at `out`; returns the number of records written.
pub fn rewrite(s: &LoadedSession, out: &Path, compression: SessionCompression) -> Result<u64, SessionError> {
    write_whole(out, |tmp| rewrite_into(s, tmp, compression))
}

fn rewrite_into(s: &LoadedSession, out: &Path, compression: SessionCompression) -> Result<u64, SessionError> {
    let mut w = SessionWriter::create(out, &s.session.header, compression)?;
    let r = &s.session;
    for f in &r.frames {
        w.frame(&f.meta, &f.pixels)?;
    }
    for t in &r.tracker {
        w.tracker(t)?;
    }
    for c in &r.settings {
        w.settings(c)?;
    }
    for u in &r.updates {
        w.update(u)?;
    }
    w.finish()?;
    Ok((r.frames.len() + r.tracker.len() + r.settings.len() + r.updates.len()) as u64)
}

/// Writes a whole session (an export or import, not a live recording) through `write`
/// into a temporary file beside `out`, renamed to `out` once finished; on any error (a
/// full disk) the temporary file is removed, so no partial session is left behind. Like a
/// recording, it never replaces a file.
fn write_whole<T>(out: &Path, write: impl FnOnce(&Path) -> Result<T, SessionError>) -> Result<T, SessionError> {
    formats::check_output(out)?;
    if std::fs::symlink_metadata(out).is_ok() {
        return Err(formats::FormatError::Output {
            path: out.to_path_buf(),
            message: "exists; a session never replaces a file (choose another name)".into(),
        }
        .into());
    }
    formats::write_through_temp(out, write)
}
