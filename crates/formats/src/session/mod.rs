//! Session files (`.mcap`): the raw stream of a scan appended to an MCAP file while it is
//! made, and read back with everything complete that a crash or a full disk left.
//!
//! Layout (format version [`SESSION_FORMAT_VERSION`], MCAP profile [`SESSION_PROFILE`]),
//! one channel per kind of record, JSON unless said otherwise:
//! - [`topics::HEADER`]: one message first: the settings in effect when recording began
//!   (grid, reconstruction, render, calibrations, gate; the engine's own vocabulary,
//!   opaque here) with `format_version`.
//! - [`topics::FRAME`]: every frame the source delivered, encoding [`FRAME_ENCODING`]:
//!   a little-endian `u32` length, that many bytes of JSON ([`FrameMeta`]: number,
//!   acquired and received times, size, outcome, pose, named transforms), then the
//!   pixels (8-bit, row after row).
//! - [`topics::TRACKER`]: every tracker sample ([`TrackerRecord`]: time, pose, raw counts).
//! - [`topics::SETTINGS`]: every settings change with the number of frames inserted when
//!   it took effect ([`SettingsRecord`]).
//! - [`topics::UPDATE`]: the worker's merge boundaries ([`UpdateBoundary`]).
//! - [`topics::STATUS`]: the recorder's own counters ([`RecorderStatus`]), when they change.
//!
//! MCAP closes a chunk on every [`SessionWriter::flush`]; a reader recovers every record
//! of every complete chunk, so a writer that flushes every 0.25 s loses at most that much
//! to `kill -9`. [`read_session_bytes`] returns the recovered prefix and a [`Recovery`]
//! report; it never panics and never allocates by a length it has not checked against
//! the bytes it has.

use geom::Mat4;
use serde::{Deserialize, Serialize};

mod read;
mod write;

pub use read::{read_session, read_session_bytes, Recovery, Session};
pub use write::SessionWriter;

/// The session format this code writes (and the newest it reads).
pub const SESSION_FORMAT_VERSION: u32 = 1;

/// The MCAP profile of session files.
pub const SESSION_PROFILE: &str = "echo3d-session";

/// Message encoding of frame messages: `u32` LE JSON length, JSON [`FrameMeta`], pixels.
pub const FRAME_ENCODING: &str = "echo3d.frame.v1";

/// Largest record a reader accepts, bytes (a frame of 16 M pixels with its JSON; a
/// chunk's declared uncompressed size beyond this is refused before it is allocated).
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// The channels' topics.
pub mod topics {
    /// The session header (one message, first).
    pub const HEADER: &str = "/echo3d/header";
    /// Frames.
    pub const FRAME: &str = "/echo3d/frame";
    /// Tracker samples.
    pub const TRACKER: &str = "/echo3d/tracker";
    /// Settings changes.
    pub const SETTINGS: &str = "/echo3d/settings";
    /// Merge boundaries of the live worker.
    pub const UPDATE: &str = "/echo3d/update";
    /// The recorder's counters.
    pub const STATUS: &str = "/echo3d/status";
}

/// What became of a frame in the live pipeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FrameOutcome {
    /// Posed and passed the motion gate: handed to the worker.
    Accepted,
    /// Posed, but held back by the motion gate.
    Gated,
    /// No pose (tracker gap) or a bad one.
    Rejected,
}

/// A named transform of a frame, as a PLUS sequence carries it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordedTransform {
    /// PLUS name without the `Transform` suffix, e.g. `ProbeToTracker`.
    pub name: String,
    /// The matrix, row-major.
    pub matrix: [f64; 16],
    /// PLUS status string (`OK`, `INVALID`, ...); `None` when the sequence had none.
    pub status: Option<String>,
}

/// Everything about a frame but its pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameMeta {
    /// The source's frame number.
    pub number: u64,
    /// Capture time on the session clock, seconds.
    pub acquired_secs: f64,
    /// Time the engine received it, seconds (same clock).
    pub received_secs: f64,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// What the pipeline did with it.
    pub outcome: FrameOutcome,
    /// The pose it was inserted with (pixel to reference mm), when it had one.
    pub reference_from_image: Option<Mat4>,
    /// Named transforms (the tracker's pose at the frame's time, or a PLUS frame's own).
    #[serde(default)]
    pub transforms: Vec<RecordedTransform>,
    /// PLUS `ImageStatus` is OK.
    #[serde(default = "yes")]
    pub image_ok: bool,
    /// Other per-frame fields of an imported PLUS sequence, in file order.
    #[serde(default)]
    pub fields: Vec<(String, String)>,
}

fn yes() -> bool {
    true
}

/// A frame read back.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionFrame {
    /// Its description.
    pub meta: FrameMeta,
    /// 8-bit samples, `width * height`, row after row.
    pub pixels: Vec<u8>,
}

/// One tracker sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackerRecord {
    /// Host time, seconds on the session clock.
    pub time_secs: f64,
    /// ProbeToTracker.
    pub tracker_from_probe: Mat4,
    /// The arm's raw encoder counts, when the tracker is the arm.
    pub raw_counts: Option<[u16; 3]>,
}

/// A settings change.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SettingsRecord {
    /// Frames the worker had handed to the reconstruction (inserted or refused) when the
    /// change took effect.
    pub after_frames: u64,
    /// When, seconds on the session clock.
    pub time_secs: f64,
    /// The change (the engine's command, in its serialised vocabulary).
    pub change: serde_json::Value,
}

/// One update of the live worker: the frames it inserted together.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateBoundary {
    /// When the update was published, seconds on the session clock.
    pub time_secs: f64,
    /// Frame numbers inserted, in order.
    pub frames: Vec<u64>,
}

/// The recorder's counters (written when they change and at the end).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RecorderStatus {
    /// When, seconds on the session clock.
    pub time_secs: f64,
    /// Records written so far.
    pub written: u64,
    /// Records the recorder could not take (its queue was full): lost to the recording,
    /// never to the volume.
    pub dropped: u64,
    /// The last write error, if any.
    pub error: Option<String>,
}

/// Chunk compression of a recording.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SessionCompression {
    /// Chunks stored as they are (the least CPU).
    None,
    /// zstd, level 1: the default (B-mode frames shrink 2.3-2.9x for 0.2-1 ms of CPU per
    /// frame on one core; latency unchanged: docs/performance.md).
    #[default]
    Zstd,
}

impl std::str::FromStr for SessionCompression {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(SessionCompression::None),
            "zstd" => Ok(SessionCompression::Zstd),
            _ => Err(format!("unknown session compression `{s}` (expected none or zstd)")),
        }
    }
}

#[cfg(test)]
mod tests;
