//! The serial path end to end over pseudo-terminal pairs (`serialport::TTYPort::pair`):
//! virtual arm -> pty -> reader, with injected faults and a disconnect mid-sweep.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serialport::SerialPort;

use crate::*;

/// An opener that hands out the port waiting in `slot` (each once), as a device that
/// appears and disappears would.
fn take_from(slot: Arc<Mutex<Option<serialport::TTYPort>>>) -> PortOpener {
    Box::new(move || {
        slot.lock()
            .ok()
            .and_then(|mut s| s.take())
            .map(|p| Box::new(p) as Box<dyn SerialPort>)
            .ok_or_else(|| std::io::Error::other("no device"))
    })
}

/// How long a test waits for what it reads before it fails: only a hang reaches it.
const PATIENCE: Duration = Duration::from_secs(180);

/// Runs the reader on `opener` with default settings until `done` holds for what it
/// forwarded and counted (checked at every sample and every 20 ms).
fn read_until(
    opener: PortOpener,
    cal: ArmCalibration,
    clock: Clock,
    mut done: impl FnMut(&[PoseSample], &ReaderCounters) -> bool,
) -> (Vec<PoseSample>, Arc<ReaderCounters>) {
    let (tx, rx) = crossbeam_channel::bounded(100_000);
    let counters = Arc::new(ReaderCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let reader =
        spawn_reader(opener, ReaderConfig::default(), cal, clock, tx, counters.clone(), stop.clone()).expect("reader");
    let t0 = std::time::Instant::now();
    let mut samples = Vec::new();
    while !done(&samples, &counters) {
        assert!(t0.elapsed() < PATIENCE, "the reader never got there: {counters:?}");
        if let Ok(s) = rx.recv_timeout(Duration::from_millis(20)) {
            samples.push(s);
            samples.extend(rx.try_iter());
        }
    }
    stop.store(true, Ordering::Relaxed);
    reader.join().expect("reader joins");
    samples.extend(rx.try_iter());
    (samples, counters)
}

fn pair() -> (serialport::TTYPort, serialport::TTYPort) {
    let (mut master, slave) = serialport::TTYPort::pair().expect("pty pair");
    master.set_timeout(Duration::from_millis(5)).expect("timeout");
    (master, slave)
}

#[test]
fn faults_garbage_and_bad_checksums_keep_every_valid_sample() {
    let clock = Clock::new();
    let cal = ArmCalibration::default_arm();
    let faults = Faults { garbage_bytes_per_reply: 48, bad_checksum_every: 100, drop_every: 0 };
    let mut arm = VirtualArm::new(cal.clone(), default_sweep(8.0), clock, faults);
    let stats = arm.stats.clone();
    let (mut master, slave) = pair();
    let stop_arm = Arc::new(AtomicBool::new(false));
    let sa = stop_arm.clone();
    let arm_thread = std::thread::Builder::new()
        .name("test-arm".into())
        .spawn(move || {
            let _ = arm.serve(&mut master, &sa);
        })
        .expect("arm thread");
    let slot = Arc::new(Mutex::new(Some(slave)));
    let opener = take_from(slot);
    let (tx, rx) = crossbeam_channel::bounded(100_000);
    let mut kept = Vec::new();
    let counters = Arc::new(ReaderCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let config = ReaderConfig { rate_hz: 800.0, reply_timeout: Duration::from_millis(50) };
    let reader = spawn_reader(opener, config, cal, clock, tx, counters.clone(), stop.clone()).expect("reader");
    let t0 = std::time::Instant::now();
    while stats.garbage_bytes.load(Ordering::Relaxed) < 100_000 {
        assert!(t0.elapsed() < PATIENCE, "the arm never sent 100 kB of garbage");
        if let Ok(s) = rx.recv_timeout(Duration::from_millis(20)) {
            kept.push(s);
        }
    }
    stop.store(true, Ordering::Relaxed);
    reader.join().expect("reader joins");
    stop_arm.store(true, Ordering::Relaxed);
    arm_thread.join().expect("arm joins");
    let received = (kept.len() + rx.try_iter().count()) as u64;
    let good = counters.good.load(Ordering::Relaxed);
    let timeouts = counters.timeouts.load(Ordering::Relaxed);
    assert_eq!(received, good, "every forwarded sample arrives");
    assert!(stats.good_samples.load(Ordering::Relaxed) - good <= timeouts, "every valid sample sent was kept");
    // Every bad reply sent is seen, but for a reply the reader stopped waiting for.
    let bad_sent = stats.bad_samples.load(Ordering::Relaxed);
    let bad_seen = counters.bad_checksum.load(Ordering::Relaxed);
    assert!(bad_seen <= bad_sent && bad_sent - bad_seen <= timeouts, "bad sent {bad_sent}, seen {bad_seen}");
    assert!(stats.garbage_bytes.load(Ordering::Relaxed) >= 100_000);
    assert_eq!(counters.overflow.load(Ordering::Relaxed), 0);
    // A bad checksum is a gap in the sequence, counted as missing once the next good sample
    // shows it: exactly, except that the reader may stop right after a bad reply (every
    // 100th reply is bad, so at most one such reply ends the run unrevealed).
    let missing = counters.missing.load(Ordering::Relaxed);
    let bad = counters.bad_checksum.load(Ordering::Relaxed);
    assert!(missing <= bad && bad - missing <= 1, "missing {missing}, bad checksums {bad}");
}

#[test]
fn disconnect_and_reconnect_mid_sweep() {
    let clock = Clock::new();
    let cal = ArmCalibration::default_arm();
    let mut arm = VirtualArm::new(cal.clone(), default_sweep(8.0), clock, Faults::default());
    let stats = arm.stats.clone();
    let slot: Arc<Mutex<Option<serialport::TTYPort>>> = Arc::new(Mutex::new(None));
    let stop_arm = Arc::new(AtomicBool::new(false));
    let (slot_a, sa) = (slot.clone(), stop_arm.clone());
    let arm_thread = std::thread::Builder::new()
        .name("test-arm".into())
        .spawn(move || {
            for round in 0..2 {
                let (mut master, slave) = pair();
                if let Ok(mut s) = slot_a.lock() {
                    *s = Some(slave);
                }
                let round_stop = AtomicBool::new(false);
                let end = std::time::Instant::now() + Duration::from_millis(if round == 0 { 400 } else { 100_000 });
                // Serve until the round ends (then drop the master: the device is gone).
                while std::time::Instant::now() < end && !sa.load(Ordering::Relaxed) {
                    let watchdog_stop = &round_stop;
                    let _ = arm.serve_for(&mut master, watchdog_stop, Duration::from_millis(50));
                }
                drop(master);
                std::thread::sleep(Duration::from_millis(100));
                if sa.load(Ordering::Relaxed) {
                    break;
                }
            }
        })
        .expect("arm thread");
    let t_start = clock.now_secs();
    // Until samples come again after the reconnect (the device is gone at 0.4 s).
    let (samples, counters) = read_until(take_from(slot), cal, clock, |samples, c| {
        c.reconnects.load(Ordering::Relaxed) >= 1 && samples.last().is_some_and(|s| s.time_secs > t_start + 0.6)
    });
    stop_arm.store(true, Ordering::Relaxed);
    arm_thread.join().expect("arm joins");
    assert!(counters.reconnects.load(Ordering::Relaxed) >= 1, "{counters:?}");
    assert_eq!(samples.len() as u64, counters.good.load(Ordering::Relaxed));
    assert!(samples.iter().any(|s| s.time_secs > t_start + 0.6), "samples resume after the reconnect");
    let sent = stats.good_samples.load(Ordering::Relaxed);
    // At most the reply in flight when the device vanished is lost.
    assert!(sent - counters.good.load(Ordering::Relaxed) <= 1 + counters.timeouts.load(Ordering::Relaxed));
}

/// A device that stops answering while its port stays open (a hung or replaced arm) is
/// treated as lost after half a second of silence and reopened; samples resume within a
/// second of a working port being there (the reader used to stay on the silent port).
#[test]
fn a_silent_port_is_reopened_within_a_second() {
    let clock = Clock::new();
    let cal = ArmCalibration::default_arm();
    let mut arm = VirtualArm::new(cal.clone(), default_sweep(8.0), clock, Faults::default());
    let slot: Arc<Mutex<Option<serialport::TTYPort>>> = Arc::new(Mutex::new(None));
    let stop_arm = Arc::new(AtomicBool::new(false));
    let (slot_a, sa) = (slot.clone(), stop_arm.clone());
    let arm_thread = std::thread::Builder::new()
        .name("test-arm".into())
        .spawn(move || {
            let never = AtomicBool::new(false);
            // Round 0: answer for 300 ms, then fall silent with the port still open.
            let (mut first, slave) = pair();
            if let Ok(mut s) = slot_a.lock() {
                *s = Some(slave);
            }
            let t0 = std::time::Instant::now();
            while t0.elapsed() < Duration::from_millis(300) {
                let _ = arm.serve_for(&mut first, &never, Duration::from_millis(50));
            }
            std::thread::sleep(Duration::from_millis(500));
            // Round 1: a working port is there from 0.8 s on.
            let (mut second, slave) = pair();
            if let Ok(mut s) = slot_a.lock() {
                *s = Some(slave);
            }
            while !sa.load(Ordering::Relaxed) {
                let _ = arm.serve_for(&mut second, &never, Duration::from_millis(50));
            }
            drop(first);
        })
        .expect("arm thread");
    let t_start = clock.now_secs();
    // Until the samples' own time stamps reach 2.3 s (the clock the arm and reader share).
    let (samples, counters) = read_until(take_from(slot), cal, clock, |samples, _| {
        samples.last().is_some_and(|s| s.time_secs > t_start + 2.3)
    });
    stop_arm.store(true, Ordering::Relaxed);
    arm_thread.join().expect("arm joins");
    assert_eq!(counters.reconnects.load(Ordering::Relaxed), 1, "{counters:?}");
    let resumed = samples.iter().map(|s| s.time_secs - t_start).find(|&t| t > 0.8);
    assert!(resumed.is_some_and(|t| t < 1.8), "samples resume within a second of the port coming back: {resumed:?}");
}

/// A port that sends only garbage: no sample is forwarded, the garbage is counted, and
/// the silent line is reopened (the run's summary then says so and fails).
#[test]
fn a_port_sending_only_garbage_forwards_nothing_and_counts_it() {
    let (mut master, slave) = pair();
    let stop_noise = Arc::new(AtomicBool::new(false));
    let sn = stop_noise.clone();
    let noise = std::thread::Builder::new()
        .name("test-noise".into())
        .spawn(move || {
            use std::io::Write;
            while !sn.load(Ordering::Relaxed) {
                let _ = master.write_all(b"$S,garbage,*ZZ\r\n~~~~\r\n");
                std::thread::sleep(Duration::from_millis(5));
            }
        })
        .expect("noise");
    let slot = Arc::new(Mutex::new(Some(slave)));
    let (samples, counters) = read_until(take_from(slot), ArmCalibration::default_arm(), Clock::new(), |_, c| {
        c.bad_lines.load(Ordering::Relaxed) + c.bad_checksum.load(Ordering::Relaxed) > 10
            && c.bytes.load(Ordering::Relaxed) > 100
            && c.lines.load(Ordering::Relaxed) > 10
    });
    stop_noise.store(true, Ordering::Relaxed);
    noise.join().expect("noise");
    assert!(samples.is_empty());
    assert_eq!(counters.good.load(Ordering::Relaxed), 0);
    assert!(
        counters.bad_lines.load(Ordering::Relaxed) + counters.bad_checksum.load(Ordering::Relaxed) > 10,
        "{counters:?}"
    );
    assert!(
        counters.bytes.load(Ordering::Relaxed) > 100 && counters.lines.load(Ordering::Relaxed) > 10,
        "{counters:?}"
    );
}

/// The scanner images only the shapes its frame can reach; the image must be the one the
/// whole scene gives, pixel for pixel, at poses across the sweep (shapes entering and
/// leaving the frame).
#[test]
fn scanner_images_equal_the_whole_scenes() {
    let cal = ArmCalibration::default_arm();
    let scanner = SimScanner::new(
        crate::scanner::live_scene(),
        cal.clone(),
        default_sweep(12.0),
        Clock::new(),
        ScannerModel { height: 120, ..ScannerModel::default() },
    );
    let mut culled = 0;
    for n in 0..24 {
        let m = scanner.tracker_from_image_at(n as f64 * 0.5);
        let fast = scanner.image(&m);
        // The reference: every shape, for every pixel.
        let (w, h) = (cal.image.width, scanner.model.height);
        let pitch = cal.image.pixel_mm[1];
        let normal = m.column(2).normalized();
        let offsets = [-0.4, 0.0, 0.4].map(|f| normal * (f * scanner.model.elevation_mm));
        let net_db = scanner.model.tgc_db_per_mm - scanner.model.attenuation_db_per_mm;
        let mut reference = Vec::with_capacity(w * h);
        for j in 0..h {
            let gain = 10f64.powf(net_db * (j as f64 * pitch + cal.image.depth_offset_mm) / 20.0) as f32;
            for i in 0..w {
                let p = m.transform_point(geom::Vec3::new(i as f64, j as f64, 0.0));
                let e: f32 = offsets.iter().map(|o| scanner.scene.echo(p + *o)).sum::<f32>() / 3.0;
                reference.push((e * gain).clamp(0.0, 255.0) as u8);
            }
        }
        assert!(fast == reference, "frame {n}: the culled scene images differently");
        let corners = [(0.0, 0.0), (w as f64, 0.0), (0.0, h as f64), (w as f64, h as f64)];
        let frame = geom::Aabb::from_points(corners.map(|(i, j)| m.transform_point(geom::Vec3::new(i, j, 0.0))));
        let kept = scanner.scene.within(&frame).shapes.len();
        culled += usize::from(kept > 0 && kept < scanner.scene.shapes.len());
    }
    assert!(culled > 4, "only {culled} of 24 frames image part of the scene: the test does not exercise the culling");
}
