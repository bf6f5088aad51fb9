use std::path::{Path, PathBuf};

use proptest::prelude::*;

use super::read::{record_ends, MAGIC};
use super::*;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("echo3d-session-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    dir.join("s.mcap")
}

fn meta(number: u64, w: usize, h: usize) -> FrameMeta {
    FrameMeta {
        number,
        acquired_secs: number as f64 / 30.0,
        received_secs: number as f64 / 30.0 + 0.001,
        width: w,
        height: h,
        outcome: FrameOutcome::Accepted,
        reference_from_image: Some(Mat4::IDENTITY),
        transforms: vec![RecordedTransform {
            name: "ProbeToTracker".into(),
            matrix: [0.5; 16],
            status: Some("OK".into()),
        }],
        image_ok: true,
        fields: vec![],
    }
}

fn pixels(number: u64, n: usize) -> Vec<u8> {
    (0..n).map(|i| (i as u64 * 7 + number * 13) as u8).collect()
}

/// A small session: `n` frames of 16 x 8, a tracker sample and a boundary per frame,
/// flushed after every frame when `flush_each`.
fn write_small(path: &Path, n: u64, compression: SessionCompression, flush_each: bool, finish: bool) {
    let header = serde_json::json!({"source": "test"});
    let mut w = SessionWriter::create(path, &header, compression).expect("create");
    for k in 0..n {
        w.frame(&meta(k, 16, 8), &pixels(k, 128)).expect("frame");
        w.tracker(&TrackerRecord {
            time_secs: k as f64 / 30.0,
            tracker_from_probe: Mat4::IDENTITY,
            raw_counts: Some([1, 2, 3]),
        })
        .expect("tracker");
        w.update(&UpdateBoundary { time_secs: k as f64 / 30.0, frames: vec![k] }).expect("update");
        if flush_each {
            w.flush().expect("flush");
        }
    }
    w.settings(&SettingsRecord { after_frames: n, time_secs: 1.0, change: serde_json::json!({"reset": true}) })
        .expect("settings");
    if finish {
        w.status(&RecorderStatus { time_secs: 2.0, written: 3 * n, dropped: 0, error: None }).expect("status");
        w.finish().expect("finish");
    } else {
        w.flush().expect("flush");
        w.abandon();
    }
}

#[test]
fn roundtrip_plain_and_zstd() {
    for c in [SessionCompression::None, SessionCompression::Zstd] {
        let p = temp(&format!("rt-{c:?}"));
        write_small(&p, 20, c, false, true);
        let s = read_session(&p).expect("read");
        assert!(s.recovery.complete && !s.recovery.is_partial(), "{:?}", s.recovery);
        assert_eq!(s.header["source"], "test");
        assert_eq!(s.header["format_version"], SESSION_FORMAT_VERSION);
        assert_eq!(s.frames.len(), 20);
        for (k, f) in s.frames.iter().enumerate() {
            assert_eq!(f.meta, meta(k as u64, 16, 8));
            assert_eq!(f.pixels, pixels(k as u64, 128));
        }
        assert_eq!((s.tracker.len(), s.updates.len(), s.settings.len()), (20, 20, 1));
        assert_eq!(s.tracker[3].raw_counts, Some([1, 2, 3]));
        let _ = std::fs::remove_dir_all(p.parent().expect("dir"));
    }
}

#[test]
fn a_recording_never_replaces_a_file() {
    let p = temp("exists");
    std::fs::write(&p, b"keep me").expect("write");
    let e = SessionWriter::create(&p, &serde_json::json!({}), SessionCompression::None).err().expect("refused");
    assert!(e.to_string().contains("exists"), "{e}");
    assert_eq!(std::fs::read(&p).expect("read"), b"keep me");
    let _ = std::fs::remove_dir_all(p.parent().expect("dir"));
}

#[test]
fn every_truncation_recovers_the_flushed_prefix() {
    let p = temp("trunc");
    write_small(&p, 12, SessionCompression::None, true, false);
    let bytes = std::fs::read(&p).expect("read");
    let full = read_session_bytes(&bytes, &p).expect("whole");
    assert!(!full.recovery.complete);
    assert_eq!(full.frames.len(), 12);
    let mut last = usize::MAX;
    // Cutting anywhere after the header keeps every frame of every complete chunk, in order.
    let header_end = {
        let mut cut = 0;
        for len in (8..bytes.len()).step_by(1) {
            if read_session_bytes(&bytes[..len], &p).is_ok() {
                cut = len;
                break;
            }
        }
        cut
    };
    assert!(header_end > 0, "the header alone is a session");
    for len in (header_end..bytes.len()).rev() {
        let s = read_session_bytes(&bytes[..len], &p).expect("recovered prefix");
        assert!(s.frames.len() <= last.min(12));
        last = s.frames.len();
        for (k, f) in s.frames.iter().enumerate() {
            assert_eq!(f.pixels, pixels(k as u64, 128));
        }
        assert!(!s.recovery.complete);
    }
    // Flushed after each frame: a cut inside the last chunk loses that chunk only.
    let s = read_session_bytes(&bytes[..bytes.len() - 1], &p).expect("cut");
    assert!(s.frames.len() >= 11, "{}", s.frames.len());
    assert!(s.recovery.unreadable_bytes > 0 && s.recovery.is_partial(), "{:?}", s.recovery);
    let _ = std::fs::remove_dir_all(p.parent().expect("dir"));
}

#[test]
fn not_a_session_is_an_error_naming_the_file() {
    let e = read_session_bytes(b"hello", Path::new("x.mcap")).unwrap_err().to_string();
    assert!(e.contains("x.mcap") && e.contains("MCAP"), "{e}");
    let e = read_session_bytes(MAGIC, Path::new("y.mcap")).unwrap_err().to_string();
    assert!(e.contains("y.mcap") && e.contains("header"), "{e}");
}

fn small_bytes() -> Vec<u8> {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES
        .get_or_init(|| {
            let p = temp("prop");
            write_small(&p, 6, SessionCompression::None, true, true);
            let b = std::fs::read(&p).expect("read");
            let _ = std::fs::remove_dir_all(p.parent().expect("dir"));
            b
        })
        .clone()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..512)) {
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&tail);
        let _ = read_session_bytes(&b, Path::new("a.mcap"));
        let _ = read_session_bytes(&tail, Path::new("a.mcap"));
    }

    #[test]
    fn mutated_sessions_give_an_error_or_a_prefix(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in any::<usize>()) {
        let clean = small_bytes();
        let mut b = clean.clone();
        for (at, v) in edits {
            let i = at % b.len();
            b[i] = v;
        }
        let len = b.len();
        b.truncate(len - cut % (len / 2));
        if let Ok(s) = read_session_bytes(&b, Path::new("m.mcap")) {
            // Whatever is recovered is a prefix of what was written (chunk CRCs catch edits).
            prop_assert!(s.frames.len() <= 6);
            for f in &s.frames {
                if f.meta.number < 6 && f.meta == meta(f.meta.number, 16, 8) {
                    prop_assert_eq!(&f.pixels, &pixels(f.meta.number, 128));
                }
            }
        }
    }
}

/// Found by fuzzing: a record whose string claims 4 GiB made the MCAP crate's record
/// parser reserve that much before reading it. We parse the records we read ourselves.
#[test]
fn a_string_length_beyond_its_record_allocates_nothing() {
    let mut b = MAGIC.to_vec();
    for opcode in [0x01u8, 0x04] {
        b.push(opcode);
        b.extend_from_slice(&12u64.to_le_bytes());
        b.extend_from_slice(&[0, 0, 0, 0]);
        b.extend_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        b.extend_from_slice(b"abcd");
    }
    let e = read_session_bytes(&b, Path::new("huge.mcap")).unwrap_err().to_string();
    assert!(e.contains("huge.mcap") && e.contains("header"), "{e}");
}

/// Found by fuzzing: an uncompressed chunk whose inner record runs past the chunk made the
/// MCAP crate's reader overflow; such a chunk now ends the readable part, named.
#[test]
fn a_chunk_whose_records_overrun_it_ends_reading() {
    let p = temp("overrun");
    write_small(&p, 3, SessionCompression::None, true, false);
    let mut b = std::fs::read(&p).expect("read");
    // The chunk of the last frame (the very last holds the settings change): make its
    // first inner record's length one larger.
    let chunks: Vec<(usize, usize)> =
        record_ends(&b, MAGIC.len()).filter(|(op, _, _)| *op == 0x06).map(|(_, s, e)| (s, e)).collect();
    let (start, _) = chunks[chunks.len() - 2];
    let body = start + 9;
    let compression_len = u32::from_le_bytes(b[body + 28..body + 32].try_into().expect("4")) as usize;
    let first = body + 32 + compression_len + 8;
    let len = u64::from_le_bytes(b[first + 1..first + 9].try_into().expect("8"));
    b[first + 1..first + 9].copy_from_slice(&(len + 1).to_le_bytes());
    let s = read_session_bytes(&b, &p).expect("the prefix");
    assert!(s.recovery.error.as_deref().is_some_and(|e| e.contains("malformed")), "{:?}", s.recovery);
    assert_eq!(s.frames.len(), 2, "the chunks before the bad one");
    let _ = std::fs::remove_dir_all(p.parent().expect("dir"));
}

/// A flipped bit in a finished session's middle chunk: reading stops there and says so;
/// the file is not complete, the bytes from the damaged chunk on are counted unread, and
/// the frames in them are estimated lost (it was reported complete, with none lost).
#[test]
fn a_flipped_bit_in_a_finished_session_is_not_complete() {
    let p = temp("crc");
    write_small(&p, 12, SessionCompression::None, true, true);
    let mut bytes = std::fs::read(&p).expect("read");
    let whole = read_session_bytes(&bytes, &p).expect("whole");
    assert!(whole.recovery.complete && !whole.recovery.is_partial());
    // A pixel byte of a frame in the middle of the file (inside one chunk's records).
    let frame6 = pixels(6, 128);
    let at = bytes.windows(128).position(|w| w == frame6.as_slice()).expect("frame 6's pixels");
    bytes[at + 10] ^= 0x10;
    let s = read_session_bytes(&bytes, &p).expect("recovered");
    let r = &s.recovery;
    assert!(r.error.is_some() && !r.complete && r.is_partial(), "{r:?}");
    assert!(s.frames.len() < 12, "{} frames read", s.frames.len());
    assert!(r.unreadable_bytes > 0 && r.frames_lost_estimate > 0, "{r:?}");
    assert!(r.describe(s.frames.len(), 1.0).contains("damaged record"), "{}", r.describe(s.frames.len(), 1.0));
    let _ = std::fs::remove_dir_all(p.parent().expect("dir"));
}
