//! The client against a scripted loopback server: a sweep arrives complete and in order;
//! a bad CRC, an oversized BODY_SIZE, a truncated body and a server that goes away and
//! comes back each end in a reset and a reconnect, never a crash; unknown types are
//! skipped; a slow consumer loses the oldest frames, counted.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use geom::{Mat4, Vec3};

use super::wire::{encode, image_content, transform_content, HEADER_SIZE};
use super::*;
use crate::arm::Clock;
use crate::scanner::FrameSource;

fn pose(k: usize) -> Mat4 {
    Mat4::from_axes(
        Vec3::new(0.2, 0.0, 0.0),
        Vec3::new(0.0, 0.2, 0.0),
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(0.0, 0.0, k as f64),
    )
}

fn image(k: usize) -> Vec<u8> {
    let px: Vec<u8> = (0..16 * 12).map(|i| (i + k) as u8).collect();
    encode("IMAGE", "Image_Reference", 100.0 + k as f64 * 0.05, &image_content(16, 12, &px, &pose(k)))
}

/// The next frame within `within`, polling the client's queue.
fn next(src: &mut IgtlSource, within: Duration) -> Option<crate::frame::Frame> {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if let Ok(f) = src.frames.try_recv() {
            return Some(f);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    None
}

#[test]
fn faults_reset_the_connection_and_every_good_frame_arrives_in_order() {
    let server = TestServer::new().expect("server");
    let address = server.address.clone();
    let script = std::thread::Builder::new()
        .name("igtl-test-server".into())
        .spawn(move || {
            let mut k = 0;
            // 1: five frames, an unknown type, then a corrupted CRC.
            let mut c = server.accept().expect("client 1");
            for _ in 0..5 {
                c.write_all(&image(k)).expect("send");
                k += 1;
            }
            c.write_all(&encode("POLYDATA", "Model", 0.0, &[0u8; 40])).expect("send");
            let mut bad = image(99);
            bad[HEADER_SIZE + 100] ^= 0x55;
            c.write_all(&bad).expect("send");
            // 2: three frames, then a header claiming 2^40 bytes.
            let mut c = server.accept().expect("client 2");
            for _ in 0..3 {
                c.write_all(&image(k)).expect("send");
                k += 1;
            }
            let mut huge = image(98)[..HEADER_SIZE].to_vec();
            huge[42..50].copy_from_slice(&(1u64 << 40).to_be_bytes());
            c.write_all(&huge).expect("send");
            // 3: two frames, then half a message and the server goes away.
            let mut c = server.accept().expect("client 3");
            for _ in 0..2 {
                c.write_all(&image(k)).expect("send");
                k += 1;
            }
            let half = image(97);
            c.write_all(&half[..half.len() / 2]).expect("send");
            drop(c);
            std::thread::sleep(Duration::from_millis(300));
            // 4: back again: two frames.
            let mut c = server.accept().expect("client 4");
            for _ in 0..2 {
                c.write_all(&image(k)).expect("send");
                k += 1;
            }
            std::thread::sleep(Duration::from_millis(500));
            k
        })
        .expect("thread");
    let mut src = IgtlSource::start(IgtlConfig::new(address), Clock::new(), None).expect("client");
    let mut got = Vec::new();
    while got.len() < 12 {
        match next(&mut src, Duration::from_secs(10)) {
            Some(f) => got.push(f),
            None => break,
        }
    }
    let sent = script.join().expect("server script");
    assert_eq!(sent, 12);
    assert_eq!(got.len(), 12, "every good frame arrives");
    for (k, f) in got.iter().enumerate() {
        assert_eq!(f.number, k as u64, "in order");
        assert_eq!((f.width, f.height, f.pixels[0]), (16, 12, k as u8));
        let m = f.reference_from_image.expect("the IMAGE's own pose");
        assert!((m.m[2][3] - k as f64).abs() < 1e-5, "pose of frame {k}: {m:?}");
    }
    let c = &src.counters;
    assert_eq!(c.bad_crc.load(Ordering::Relaxed), 1);
    assert_eq!(c.malformed.load(Ordering::Relaxed), 1, "the oversized header");
    assert_eq!(c.skipped.load(Ordering::Relaxed), 1, "the unknown type");
    assert_eq!(c.reconnects.load(Ordering::Relaxed), 3);
    assert_eq!(c.images.load(Ordering::Relaxed), 12);
}

#[test]
fn a_slow_consumer_drops_the_oldest_frames_and_counts_them() {
    let server = TestServer::new().expect("server");
    let address = server.address.clone();
    let n = 3 * FRAME_QUEUE;
    let script = std::thread::Builder::new()
        .name("igtl-test-server".into())
        .spawn(move || {
            let mut c = server.accept().expect("client");
            for k in 0..n {
                c.write_all(&image(k)).expect("send");
            }
            std::thread::sleep(Duration::from_millis(800));
        })
        .expect("thread");
    let mut src = IgtlSource::start(IgtlConfig::new(address), Clock::new(), None).expect("client");
    // Nobody reads until the server has sent everything.
    let t0 = Instant::now();
    while src.counters.images.load(Ordering::Relaxed) < n as u64 && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut got = Vec::new();
    while let Some(f) = next(&mut src, Duration::from_millis(200)) {
        got.push(f.number);
    }
    script.join().expect("server");
    assert_eq!(got.len(), FRAME_QUEUE, "the queue holds {FRAME_QUEUE}");
    assert_eq!(got.last().copied(), Some(n as u64 - 1), "the newest frame is kept");
    assert_eq!(src.counters.dropped.load(Ordering::Relaxed), (n - FRAME_QUEUE) as u64);
}

#[test]
fn the_named_transform_poses_frames_through_the_tracker_channel() {
    let server = TestServer::new().expect("server");
    let address = server.address.clone();
    let script = std::thread::Builder::new()
        .name("igtl-test-server".into())
        .spawn(move || {
            let mut c = server.accept().expect("client");
            for k in 0..4 {
                let t = 50.0 + k as f64 * 0.1;
                c.write_all(&encode("TRANSFORM", "ProbeToTracker", t, &transform_content(&pose(k)))).expect("send");
                c.write_all(&encode("TRANSFORM", "StylusToTracker", t, &transform_content(&Mat4::IDENTITY)))
                    .expect("send");
                let px = vec![k as u8; 8 * 8];
                c.write_all(&encode("IMAGE", "Image", t, &image_content(8, 8, &px, &Mat4::IDENTITY))).expect("send");
            }
            std::thread::sleep(Duration::from_millis(500));
        })
        .expect("thread");
    let (tx, rx) = crossbeam_channel::bounded(64);
    let mut config = IgtlConfig::new(address);
    config.transform_device = Some("ProbeToTracker".into());
    let mut src = IgtlSource::start(config, Clock::new(), Some(tx)).expect("client");
    let mut frames = Vec::new();
    while frames.len() < 4 {
        match next(&mut src, Duration::from_secs(5)) {
            Some(f) => frames.push(f),
            None => break,
        }
    }
    script.join().expect("server");
    assert_eq!(frames.len(), 4);
    assert!(frames.iter().all(|f| f.reference_from_image.is_none()), "sync poses them");
    let samples: Vec<_> = rx.try_iter().collect();
    assert_eq!(samples.len(), 4, "only the named device");
    for (k, (s, f)) in samples.iter().zip(&frames).enumerate() {
        assert!((s.tracker_from_probe.m[2][3] - k as f64).abs() < 1e-6);
        assert!((s.time_secs - f.time_secs).abs() < 1e-6, "same stamp, same session time");
    }
    assert!((samples[1].time_secs - samples[0].time_secs - 0.1).abs() < 1e-6, "relative timing kept");
    let _ = src.next_frame(&AtomicBool::new(true));
}

/// Messages packed by pyigtl (an independent implementation; the fuzz seed corpus) parse
/// to what pyigtl was given.
#[test]
fn pyigtl_packed_messages_parse() {
    use super::wire::{parse_body, parse_header, Body};
    let parse = |bytes: &[u8]| {
        let h = parse_header(bytes[..HEADER_SIZE].try_into().expect("58"), 1 << 20).expect("header");
        (h.clone(), parse_body(&h, &bytes[HEADER_SIZE..]).expect("body"))
    };
    let (h, b) = parse(include_bytes!("../../../../fuzz/corpus/igtl_message/image_u8"));
    assert_eq!((h.device.as_str(), h.timestamp_secs), ("Image_Reference", 1000.5));
    let Body::Image(im) = b else { panic!("an image") };
    assert_eq!((im.width, im.height), (16, 12));
    assert_eq!(im.pixels, (0..16 * 12).map(|v| v as u8).collect::<Vec<_>>());
    // pyigtl placed pixel (0, 0) at the origin with 0.2 mm spacing; the centre convention
    // brings it back.
    let m = im.reference_from_image;
    assert!(m.m[0][3].abs() < 1e-6 && m.m[1][3].abs() < 1e-6, "{m:?}");
    assert!((m.m[0][0] - 0.2).abs() < 1e-7 && (m.m[1][1] - 0.2).abs() < 1e-7);
    let (_, b) = parse(include_bytes!("../../../../fuzz/corpus/igtl_message/image_f32"));
    let Body::Image(im) = b else { panic!("an image") };
    assert_eq!((im.width, im.height, im.scalar), (8, 4, super::wire::Scalar::F32));
    assert_eq!((im.pixels[0], im.pixels[31]), (0, 255), "float samples clamped to 0..255");
    let (h, b) = parse(include_bytes!("../../../../fuzz/corpus/igtl_message/transform"));
    assert_eq!((h.kind.as_str(), b), ("TRANSFORM", Body::Transform(Mat4::IDENTITY)));
    let (h, b) = parse(include_bytes!("../../../../fuzz/corpus/igtl_message/string"));
    assert_eq!((h.kind.as_str(), b), ("STRING", Body::Other));
}
