//! Appending a session: [`SessionWriter`] over the `mcap` crate's writer, one chunk per
//! flush.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use mcap::write::NoSeek;
use serde::Serialize;

use super::{
    topics, FrameMeta, RecorderStatus, SessionCompression, SettingsRecord, TrackerRecord, UpdateBoundary,
    FRAME_ENCODING, SESSION_FORMAT_VERSION, SESSION_PROFILE,
};
use crate::error::{check_output, FormatError};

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
