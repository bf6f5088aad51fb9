//! Reading a session back, recovering what a crash or damage left: the MCAP crate's
//! sans-io framing (chunk sizes, CRCs) with our own bounds-checked parse of the records
//! read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::sans_io::LinearReaderOptions;
use serde::{Deserialize, Serialize};

use super::{
    topics, FrameMeta, RecorderStatus, SessionFrame, SettingsRecord, TrackerRecord, UpdateBoundary, MAX_RECORD_BYTES,
    SESSION_FORMAT_VERSION,
};
use crate::error::{read_file, FormatError};

/// What reading a session recovered, and what it could not.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Recovery {
    /// The recording was finished (the file ends with its MCAP footer) and every record of
    /// it was read (no damaged record stopped reading).
    pub complete: bool,
    /// Why reading stopped early (a truncated or damaged record), when it did.
    pub error: Option<String>,
    /// File size, bytes.
    pub file_bytes: u64,
    /// Bytes not read: after the last whole top-level record (a chunk cut off by a crash),
    /// or from the damaged record on.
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
        if !self.complete && self.error.is_none() {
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
pub(super) const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// The end of each whole record (opcode, u64 length, body) in `bytes` from `at`, up to the
/// first that does not fit.
pub(super) fn record_ends(bytes: &[u8], mut at: usize) -> impl Iterator<Item = (u8, usize, usize)> + '_ {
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
    // Bytes fed to the reader when its last record was read: reading that stops at a
    // damaged record loses what follows.
    let mut read_up_to = 0usize;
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
            Ok(Event::Record(opcode, data)) => {
                read_up_to = end - rest.len();
                (opcode, data)
            }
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
    if recovery.error.is_some() {
        // A damaged record (a CRC that fails, a malformed chunk): the file is not whole.
        recovery.complete = false;
        recovery.unreadable_bytes = recovery.unreadable_bytes.max((bytes.len() - read_up_to) as u64);
    }
    if !frames.is_empty() {
        recovery.frames_lost_estimate = recovery.unreadable_bytes / (frame_bytes / frames.len() as u64).max(1);
    }
    recovery.dropped_by_recorder = status.as_ref().map_or(0, |s| s.dropped);
    Ok(Session { path: path.to_path_buf(), header, frames, tracker, settings, updates, status, recovery })
}
