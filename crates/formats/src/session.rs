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

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use geom::Mat4;
use mcap::sans_io::LinearReaderOptions;
use mcap::write::NoSeek;
use serde::{Deserialize, Serialize};

use crate::error::{check_output, read_file, FormatError};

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

/// A file that counts the bytes written through it.
struct Counting {
    file: BufWriter<File>,
    bytes: Arc<AtomicU64>,
}

impl Write for Counting {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.bytes.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

/// Channel ids of a session file.
#[derive(Clone, Copy)]
struct Channels {
    header: u16,
    frame: u16,
    tracker: u16,
    settings: u16,
    update: u16,
    status: u16,
}

/// Appends a session to an MCAP file.
pub struct SessionWriter {
    writer: Option<mcap::Writer<NoSeek<Counting>>>,
    sync_handle: File,
    path: PathBuf,
    channels: Channels,
    sequence: u32,
    bytes: Arc<AtomicU64>,
}

/// Nanoseconds of a time in seconds (MCAP's `log_time`); negative and non-finite are 0.
fn nanos(secs: f64) -> u64 {
    if secs.is_finite() && secs > 0.0 {
        (secs * 1e9).min(u64::MAX as f64) as u64
    } else {
        0
    }
}

impl SessionWriter {
    /// Creates `path` (it must not exist: a recording never replaces a file) and writes
    /// the header (`format_version` is added to it) as the first, flushed record.
    pub fn create(
        path: &Path,
        header: &serde_json::Value,
        compression: SessionCompression,
    ) -> Result<Self, FormatError> {
        check_output(path)?;
        let file = std::fs::OpenOptions::new().write(true).create_new(true).open(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                FormatError::Output {
                    path: path.to_path_buf(),
                    message: "exists; a recording never replaces a file (choose another name)".into(),
                }
            } else {
                FormatError::io(path, e)
            }
        })?;
        let sync_handle = file.try_clone().map_err(|e| FormatError::io(path, e))?;
        let bytes = Arc::new(AtomicU64::new(0));
        let sink = Counting { file: BufWriter::with_capacity(1 << 20, file), bytes: bytes.clone() };
        let mcap_err = |e: mcap::McapError| FormatError::data(path, format!("MCAP: {e}"));
        let mut writer = mcap::WriteOptions::new()
            .profile(SESSION_PROFILE)
            .library(format!("echo3d {}", env!("CARGO_PKG_VERSION")))
            .compression(match compression {
                SessionCompression::None => None,
                SessionCompression::Zstd => Some(mcap::Compression::Zstd),
            })
            .compression_level(1)
            .compression_threads(0)
            .disable_seeking(true)
            .create(NoSeek::new(sink))
            .map_err(mcap_err)?;
        let none = BTreeMap::new();
        let mut add = |topic: &str, encoding: &str| writer.add_channel(0, topic, encoding, &none).map_err(mcap_err);
        let channels = Channels {
            header: add(topics::HEADER, "json")?,
            frame: add(topics::FRAME, FRAME_ENCODING)?,
            tracker: add(topics::TRACKER, "json")?,
            settings: add(topics::SETTINGS, "json")?,
            update: add(topics::UPDATE, "json")?,
            status: add(topics::STATUS, "json")?,
        };
        let mut w =
            SessionWriter { writer: Some(writer), sync_handle, path: path.to_path_buf(), channels, sequence: 0, bytes };
        let mut header = header.clone();
        if let Some(o) = header.as_object_mut() {
            o.insert("format_version".into(), SESSION_FORMAT_VERSION.into());
        }
        let text = serde_json::to_vec(&header).map_err(|e| FormatError::data(path, format!("header: {e}")))?;
        w.write(channels.header, 0.0, 0.0, &text)?;
        w.flush()?;
        Ok(w)
    }

    fn write(&mut self, channel: u16, log_secs: f64, publish_secs: f64, data: &[u8]) -> Result<(), FormatError> {
        let path = &self.path;
        let w = self.writer.as_mut().ok_or_else(|| FormatError::data(path, "the recording is finished"))?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: nanos(log_secs),
            publish_time: nanos(publish_secs),
        };
        w.write_to_known_channel(&header, data).map_err(|e| mcap_write_error(path, e))
    }

    fn json<T: Serialize>(&mut self, channel: u16, secs: f64, value: &T) -> Result<(), FormatError> {
        let text = serde_json::to_vec(value).map_err(|e| FormatError::data(&self.path, e.to_string()))?;
        self.write(channel, secs, secs, &text)
    }

    /// Appends a frame (`pixels.len()` must be `width * height`).
    pub fn frame(&mut self, meta: &FrameMeta, pixels: &[u8]) -> Result<(), FormatError> {
        if meta.width.checked_mul(meta.height) != Some(pixels.len()) {
            return Err(FormatError::data(
                &self.path,
                format!("frame {}: {} pixels for {} x {}", meta.number, pixels.len(), meta.width, meta.height),
            ));
        }
        let text = serde_json::to_vec(meta).map_err(|e| FormatError::data(&self.path, e.to_string()))?;
        let mut data = Vec::with_capacity(4 + text.len() + pixels.len());
        data.extend_from_slice(&(text.len() as u32).to_le_bytes());
        data.extend_from_slice(&text);
        data.extend_from_slice(pixels);
        self.write(self.channels.frame, meta.acquired_secs, meta.received_secs, &data)
    }

    /// Appends a tracker sample.
    pub fn tracker(&mut self, t: &TrackerRecord) -> Result<(), FormatError> {
        self.json(self.channels.tracker, t.time_secs, t)
    }

    /// Appends a settings change.
    pub fn settings(&mut self, s: &SettingsRecord) -> Result<(), FormatError> {
        self.json(self.channels.settings, s.time_secs, s)
    }

    /// Appends a merge boundary.
    pub fn update(&mut self, u: &UpdateBoundary) -> Result<(), FormatError> {
        self.json(self.channels.update, u.time_secs, u)
    }

    /// Appends the recorder's counters.
    pub fn status(&mut self, s: &RecorderStatus) -> Result<(), FormatError> {
        self.json(self.channels.status, s.time_secs, s)
    }

    /// Closes the chunk under way and hands it to the operating system: everything
    /// written so far survives the process being killed.
    pub fn flush(&mut self) -> Result<(), FormatError> {
        let path = &self.path;
        match self.writer.as_mut() {
            Some(w) => w.flush().map_err(|e| mcap_write_error(path, e)),
            None => Ok(()),
        }
    }

    /// [`flush`](Self::flush), then asks the disk to store it (survives a power cut).
    pub fn sync(&mut self) -> Result<(), FormatError> {
        self.flush()?;
        self.sync_handle.sync_data().map_err(|e| FormatError::io(&self.path, e))
    }

    /// Bytes written to the file so far.
    pub fn bytes_written(&self) -> u64 {
        self.bytes.load(Ordering::Relaxed)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Stops writing without the summary and footer, as a crash would (tests).
    #[cfg(test)]
    pub(crate) fn abandon(mut self) {
        if let Some(w) = self.writer.take() {
            std::mem::forget(w);
        }
    }

    /// Writes the summary and footer and syncs; returns the file's size.
    pub fn finish(mut self) -> Result<u64, FormatError> {
        let path = self.path.clone();
        if let Some(mut w) = self.writer.take() {
            w.finish().map_err(|e| mcap_write_error(&path, e))?;
            let mut sink = w.into_inner().into_inner();
            sink.flush().map_err(|e| FormatError::io(&path, e))?;
        }
        self.sync_handle.sync_data().map_err(|e| FormatError::io(&path, e))?;
        Ok(self.bytes_written())
    }
}

fn mcap_write_error(path: &Path, e: mcap::McapError) -> FormatError {
    match e {
        mcap::McapError::Io(error) => FormatError::io(path, error),
        other => FormatError::data(path, format!("MCAP: {other}")),
    }
}

/// What reading a session recovered, and what it could not.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Recovery {
    /// The file ends with its MCAP footer: the recording was finished.
    pub complete: bool,
    /// Why reading stopped early (a truncated or damaged record), when it did.
    pub error: Option<String>,
    /// File size, bytes.
    pub file_bytes: u64,
    /// Bytes after the last whole top-level record (a chunk cut off by a crash).
    pub unreadable_bytes: u64,
    /// Frames estimated in the unreadable bytes (from the mean frame record size).
    pub frames_lost_estimate: u64,
    /// Records the recorder itself reported dropped (its queue was full).
    pub dropped_by_recorder: u64,
}

impl Recovery {
    /// True when something was lost or the file was not finished.
    pub fn is_partial(&self) -> bool {
        !self.complete || self.error.is_some() || self.unreadable_bytes > 0 || self.dropped_by_recorder > 0
    }

    /// One line for a notice: what was recovered and what was lost.
    pub fn describe(&self, frames: usize, seconds: f64) -> String {
        let mut s = format!("{frames} frames over {seconds:.2} s");
        if !self.complete {
            s += "; the recording was not finished (no footer: the writer crashed or was killed)";
        }
        if self.unreadable_bytes > 0 {
            s += &format!(
                "; {} bytes at the end could not be read (about {} frames lost)",
                self.unreadable_bytes, self.frames_lost_estimate
            );
        }
        if let Some(e) = &self.error {
            s += &format!("; reading stopped at a damaged record: {e}");
        }
        if self.dropped_by_recorder > 0 {
            s += &format!("; the recorder dropped {} records (disk too slow)", self.dropped_by_recorder);
        }
        s
    }
}

/// A session read back.
#[derive(Clone, Debug)]
pub struct Session {
    /// The file.
    pub path: PathBuf,
    /// The header (the engine's settings; `format_version` in it).
    pub header: serde_json::Value,
    /// Frames, in file order.
    pub frames: Vec<SessionFrame>,
    /// Tracker samples.
    pub tracker: Vec<TrackerRecord>,
    /// Settings changes.
    pub settings: Vec<SettingsRecord>,
    /// Merge boundaries.
    pub updates: Vec<UpdateBoundary>,
    /// The recorder's last counters.
    pub status: Option<RecorderStatus>,
    /// What was recovered and lost.
    pub recovery: Recovery,
}

impl Session {
    /// Seconds from the first frame to the last (0 with fewer than two).
    pub fn duration_secs(&self) -> f64 {
        match (self.frames.first(), self.frames.last()) {
            (Some(a), Some(b)) => (b.meta.acquired_secs - a.meta.acquired_secs).max(0.0),
            _ => 0.0,
        }
    }
}

/// The MCAP magic that starts and ends a file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// The end of each whole record (opcode, u64 length, body) in `bytes` from `at`, up to the
/// first that does not fit.
fn record_ends(bytes: &[u8], mut at: usize) -> impl Iterator<Item = (u8, usize, usize)> + '_ {
    std::iter::from_fn(move || {
        let head = bytes.get(at..at.checked_add(9)?)?;
        let len = u64::from_le_bytes(head[1..9].try_into().ok()?);
        let end = (at as u64).checked_add(9)?.checked_add(len)?;
        if end > bytes.len() as u64 {
            return None;
        }
        let start = at;
        at = end as usize;
        Some((head[0], start, at))
    })
}

/// An uncompressed chunk's records must fit it exactly (the MCAP crate's reader trusts
/// them: an inner length past the chunk makes it overflow, found by fuzzing). Compressed
/// chunks are checked by the reader against their declared sizes.
fn chunk_is_sound(body: &[u8]) -> bool {
    let Some(c) = body.get(28..32).and_then(|b| <[u8; 4]>::try_from(b).ok()) else { return false };
    let compression_len = u32::from_le_bytes(c) as usize;
    let Some(after) = 32usize.checked_add(compression_len) else { return false };
    let Some(records_len) = body.get(after..after + 8).and_then(|b| <[u8; 8]>::try_from(b).ok()) else {
        return false;
    };
    let records_len = u64::from_le_bytes(records_len);
    let records = &body[after + 8..];
    if records_len > records.len() as u64 {
        return false;
    }
    if compression_len > 0 {
        return true;
    }
    let records = &records[..records_len as usize];
    record_ends(records, 0).last().map_or(0, |(_, _, end)| end) == records.len()
}

/// Offset just past the last whole, sound top-level record after the leading magic (a
/// malformed chunk ends the readable part, with the reason); the records themselves are
/// checked by the MCAP reader.
fn whole_records_end(bytes: &[u8]) -> (usize, Option<String>) {
    let mut end = MAGIC.len().min(bytes.len());
    for (opcode, start, stop) in record_ends(bytes, end) {
        if opcode == 0x06 && !chunk_is_sound(&bytes[start + 9..stop]) {
            return (start, Some(format!("the chunk at byte {start} is malformed")));
        }
        end = stop;
    }
    (end, None)
}

/// Reads a session file, recovering every complete record of a truncated or damaged one.
pub fn read_session(path: &Path) -> Result<Session, FormatError> {
    // The file and the frames copied out of it are held at once.
    let len = std::fs::metadata(path).map_err(|e| FormatError::io(path, e))?.len();
    geom::check_budget(format!("reading session {}", path.display()), len.saturating_mul(2))
        .map_err(|e| FormatError::data(path, e.to_string()))?;
    let bytes = read_file(path)?;
    read_session_bytes(&bytes, path)
}

fn parse_json<T: for<'de> Deserialize<'de>>(data: &[u8], what: &str) -> Result<T, String> {
    serde_json::from_slice(data).map_err(|e| format!("{what}: {e}"))
}

/// What the MCAP reader gave, owned (so a panic inside it can be caught between calls).
enum Event {
    End,
    Error(String),
    Read(usize),
    Record(u8, Vec<u8>),
}

/// MCAP opcodes read here.
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;

/// A little-endian integer of `N` bytes at `at`, or an error naming `what`.
fn le<const N: usize>(data: &[u8], at: usize, what: &str) -> Result<[u8; N], String> {
    data.get(at..at + N).and_then(|b| b.try_into().ok()).ok_or_else(|| format!("{what}: record too short"))
}

/// An MCAP Channel record: its id and topic (a `u32` length-prefixed string, checked
/// against the record before it is copied).
fn parse_channel(data: &[u8]) -> Result<(u16, String), String> {
    let id = u16::from_le_bytes(le(data, 0, "channel id")?);
    let len = u32::from_le_bytes(le(data, 4, "channel topic")?) as usize;
    let topic = data.get(8..8usize.saturating_add(len)).ok_or("channel topic runs past the record")?;
    Ok((id, String::from_utf8_lossy(topic).into_owned()))
}

/// An MCAP Message record: channel id, sequence and payload.
fn parse_message(data: &[u8]) -> Result<(u16, u32, &[u8]), String> {
    let channel = u16::from_le_bytes(le(data, 0, "message channel")?);
    let sequence = u32::from_le_bytes(le(data, 2, "message sequence")?);
    let payload = data.get(22..).ok_or("message record too short")?;
    Ok((channel, sequence, payload))
}

fn parse_frame(data: &[u8]) -> Result<SessionFrame, String> {
    let len = data.get(..4).ok_or("frame record shorter than its length field")?;
    let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
    let json = data.get(4..4usize.saturating_add(len)).ok_or("frame header runs past the record")?;
    let meta: FrameMeta = parse_json(json, "frame header")?;
    let pixels = &data[4 + len..];
    if meta.width.checked_mul(meta.height) != Some(pixels.len()) {
        return Err(format!(
            "frame {}: {} pixel bytes for {} x {}",
            meta.number,
            pixels.len(),
            meta.width,
            meta.height
        ));
    }
    Ok(SessionFrame { meta, pixels: pixels.to_vec() })
}

/// Parses a session from bytes (see [`read_session`]). Errors only when the bytes are no
/// session at all (no MCAP magic, no header record, a newer format version); otherwise
/// the recovered prefix, with [`Session::recovery`] saying what was lost.
pub fn read_session_bytes(bytes: &[u8], path: &Path) -> Result<Session, FormatError> {
    if !bytes.starts_with(MAGIC) {
        return Err(FormatError::data(path, "not an MCAP file (no leading magic)"));
    }
    let (end, malformed) = whole_records_end(bytes);
    // A finished file: its last whole record is the footer, then the closing magic.
    let complete = bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC) && mcap::read::footer(bytes).is_ok();
    let mut recovery = Recovery {
        complete,
        file_bytes: bytes.len() as u64,
        unreadable_bytes: if complete && malformed.is_none() { 0 } else { (bytes.len() - end) as u64 },
        error: malformed,
        ..Recovery::default()
    };
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(true)
        .with_validate_chunk_crcs(true)
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(MAX_RECORD_BYTES);
    let mut header = None;
    let (mut frames, mut tracker, mut settings, mut updates) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut status: Option<RecorderStatus> = None;
    let mut frame_bytes = 0u64;
    // The MCAP crate's framing, chunk and CRC checks (sans-io), with our own bounds-checked
    // parse of the two record kinds we read: its record parser allocates a string by its
    // length prefix before checking it against the record (found by fuzzing).
    let mut topics_by_id: BTreeMap<u16, String> = BTreeMap::new();
    let mut reader = mcap::sans_io::LinearReader::new_with_options(options);
    let mut rest = &bytes[..end];
    // A panic inside the MCAP crate on a malformed file (a bug of its, like the two fuzzing
    // found) ends reading like a damaged record: what was read is kept.
    loop {
        let event = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match reader.next_event() {
            None => Event::End,
            Some(Err(e)) => Event::Error(e.to_string()),
            Some(Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need))) => Event::Read(need),
            Some(Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data })) => Event::Record(opcode, data.to_vec()),
        }));
        let (opcode, data) = match event {
            Ok(Event::Read(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
                continue;
            }
            Ok(Event::Record(opcode, data)) => (opcode, data),
            Ok(Event::End) => break,
            Ok(Event::Error(e)) => {
                recovery.error.get_or_insert(e);
                break;
            }
            Err(_) => {
                recovery.error.get_or_insert_with(|| "the MCAP reader failed on a malformed record".into());
                break;
            }
        };
        let data = data.as_slice();
        let parsed: Result<(), String> = match opcode {
            OP_CHANNEL => parse_channel(data).map(|(id, topic)| {
                topics_by_id.insert(id, topic);
            }),
            OP_MESSAGE => parse_message(data).and_then(|(channel, sequence, payload)| {
                let topic = topics_by_id.get(&channel).map(String::as_str).unwrap_or("");
                let parsed = match topic {
                    topics::HEADER if header.is_none() => parse_json(payload, "header").map(|h| header = Some(h)),
                    topics::FRAME => parse_frame(payload).map(|f| {
                        frame_bytes += payload.len() as u64;
                        frames.push(f)
                    }),
                    topics::TRACKER => parse_json(payload, "tracker sample").map(|t| tracker.push(t)),
                    topics::SETTINGS => parse_json(payload, "settings change").map(|s| settings.push(s)),
                    topics::UPDATE => parse_json(payload, "update").map(|u| updates.push(u)),
                    topics::STATUS => parse_json(payload, "recorder status").map(|s| status = Some(s)),
                    // Channels of a newer writer (or unknown ids) are skipped.
                    _ => Ok(()),
                };
                parsed.map_err(|e| format!("message {sequence} on {topic}: {e}"))
            }),
            // Everything else (header, schemas, indexes, statistics, summary) is not needed.
            _ => Ok(()),
        };
        if let Err(e) = parsed {
            recovery.error.get_or_insert(e);
            break;
        }
    }
    let header: serde_json::Value = header.ok_or_else(|| {
        FormatError::data(
            path,
            format!(
                "no session header record{}",
                recovery.error.as_ref().map(|e| format!(" ({e})")).unwrap_or_default()
            ),
        )
    })?;
    let version = header.get("format_version").and_then(|v| v.as_u64()).unwrap_or(0);
    if version == 0 || version > SESSION_FORMAT_VERSION as u64 {
        return Err(FormatError::data(
            path,
            format!("header: format_version {version} is not one this build reads (1..={SESSION_FORMAT_VERSION})"),
        ));
    }
    if !frames.is_empty() {
        recovery.frames_lost_estimate = recovery.unreadable_bytes / (frame_bytes / frames.len() as u64).max(1);
    }
    recovery.dropped_by_recorder = status.as_ref().map_or(0, |s| s.dropped);
    Ok(Session { path: path.to_path_buf(), header, frames, tracker, settings, updates, status, recovery })
}

#[cfg(test)]
#[path = "session_tests.rs"]
mod tests;
