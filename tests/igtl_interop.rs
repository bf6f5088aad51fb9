//! OpenIGTLink against an independent implementation: pyigtl (installed by `.ci/run`)
//! streams the real spine sequence (frames posed by numpy's own ImageToReference chain, a
//! STRING message first) and echo3d's client takes it — library-level, compared frame by
//! frame and volume by volume with reconstructing the file directly, and through
//! `echo3d acquire --source igtl:` end to end.
//!
//! Why not bit-equal volumes: OpenIGTLink carries the pose as float32 and the image
//! *centre* (not the first pixel), so each received pose differs from the file's f64 pose
//! by float32 rounding (~1e-5 mm at these 200 mm coordinates). PLUS's nearest-neighbour
//! paste rounds voxel coordinates, so a pixel within that distance of a voxel boundary
//! lands in the neighbour; the margins below are measured, not guessed.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use acquire::igtl::{IgtlConfig, IgtlSource};
use acquire::FrameSource;
use bench::data::plus_file;

struct Server {
    child: Child,
    port: u16,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts the pyigtl server on the spine sequence; fails (it does not skip) when python3
/// or pyigtl is missing, since `.ci/run` installs them.
fn pyigtl_server() -> Server {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/support/pyigtl_server.py");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let cfg = plus_file("SpinePhantom_NN_MEAN.xml").expect("data");
    let mut child = Command::new("python3")
        .arg(script)
        .arg("--seq")
        .arg(&seq)
        .arg("--config")
        .arg(&cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("python3 (with pyigtl: pip install pyigtl) runs the reference server");
    let stdout = child.stdout.take().expect("stdout");
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).expect("the server's first line");
    let port = line
        .strip_prefix("PORT ")
        .and_then(|p| p.trim().parse().ok())
        .unwrap_or_else(|| panic!("pyigtl server did not start (is pyigtl installed?): {line:?}"));
    Server { child, port }
}

#[test]
fn pyigtl_stream_equals_the_file_frame_by_frame_and_volume_within_margin() {
    let server = pyigtl_server();
    let mut src = IgtlSource::start(IgtlConfig::new(format!("127.0.0.1:{}", server.port)), acquire::Clock::new(), None)
        .expect("client");
    let config = formats::PlusConfig::read(&plus_file("SpinePhantom_NN_MEAN.xml").expect("data")).expect("config");
    let seq = formats::read_sequence(&plus_file("SpinePhantomFreehand.igs.mha").expect("data")).expect("sequence");
    let mut skips = plus::SkipCounts::default();
    let poses = plus::frame_poses(&config, &seq, &mut skips, &mut Vec::new());
    let expected: Vec<_> = poses.iter().enumerate().filter(|(_, p)| p.reference_from_image.is_some()).collect();
    // Receive every frame (a stop flag the test sets after a deadline ends the wait).
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let timer = std::thread::Builder::new()
        .name("igtl-test-deadline".into())
        .spawn(move || {
            std::thread::sleep(Duration::from_secs(90));
            s.store(true, std::sync::atomic::Ordering::Relaxed);
        })
        .expect("timer");
    let t0 = Instant::now();
    let mut got = Vec::new();
    while got.len() < expected.len() {
        match src.next_frame(&stop) {
            Some(f) => got.push(f),
            None => break,
        }
    }
    drop(timer);
    assert_eq!(got.len(), expected.len(), "every frame arrives ({:.1} s)", t0.elapsed().as_secs_f64());
    assert_eq!(src.counters.skipped.load(std::sync::atomic::Ordering::Relaxed), 1, "the STRING message is skipped");
    let n = seq.width * seq.height;
    let mut worst_mm = 0f64;
    for (f, (i, p)) in got.iter().zip(&expected) {
        assert_eq!((f.width, f.height), (seq.width, seq.height));
        assert!(f.pixels == seq.pixels[i * n..(i + 1) * n], "frame {i}: pixels identical");
        let (ours, file) = (f.reference_from_image.expect("IMAGE pose"), p.reference_from_image.expect("pose"));
        for r in 0..3 {
            for c in 0..4 {
                worst_mm = worst_mm.max((ours.m[r][c] - file.m[r][c]).abs());
            }
        }
    }
    eprintln!("OpenIGTLink poses vs the file's: largest element difference {worst_mm:e}");
    assert!(worst_mm < 1e-3, "float32 transport and the centre convention: {worst_mm}");
    // The volume from the stream against the volume from the file, same grid and paste.
    let grid = plus::output_grid(&config, seq.width, seq.height, &poses).expect("grid");
    let params = plus::recon_params(&config, None, 2);
    let mut from_file = recon::Reconstructor::<u8>::new(grid, params).expect("recon");
    for frame in plus::posed_frames(&seq, &seq.pixels, &poses, 1) {
        from_file.insert(&frame).expect("insert");
    }
    let mut from_stream = recon::Reconstructor::<u8>::new(grid, params).expect("recon");
    for f in &got {
        let view = recon::Frame {
            number: f.number,
            width: f.width,
            height: f.height,
            pixels: &f.pixels,
            reference_from_image: f.reference_from_image.expect("pose"),
        };
        from_stream.insert(&view).expect("insert");
    }
    let (a, b) = (&from_file.buffer().values, &from_stream.buffer().values);
    let differing = a.iter().zip(b).filter(|(x, y)| x != y).count();
    let reached = from_file.buffer().acc.iter().filter(|&&c| c > 0).count();
    let fraction = differing as f64 / reached.max(1) as f64;
    eprintln!("volume from the stream vs from the file: {differing} of {reached} reached voxels differ ({fraction:e})");
    assert!(reached > 100_000, "{reached}");
    assert!(fraction < 1e-3, "{differing} of {reached} voxels differ");
}

#[test]
fn acquire_takes_a_pyigtl_stream_end_to_end() {
    let server = pyigtl_server();
    let out = Command::new(env!("CARGO_BIN_EXE_echo3d"))
        .args(["acquire", "--source", &format!("igtl:127.0.0.1:{}", server.port)])
        // The client keeps reconnecting after the server leaves: stop by time.
        .args(["--seconds", "8", "--spacing", "1", "--width", "64", "--height", "48", "--json"])
        .output()
        .expect("echo3d acquire");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let s: serde_json::Value = serde_json::from_str(text.lines().last().expect("summary")).expect("json");
    let n = |k: &str| s[k].as_u64().unwrap_or(u64::MAX);
    // Every frame of the spine sequence has a valid pose; pyigtl sends all 21.
    assert_eq!(s["igtl"]["images"], 21, "{s}");
    assert_eq!(s["igtl"]["dropped"], 0, "a 30 frames/s stream is taken whole: {s}");
    assert_eq!(n("frames"), 21, "{s}");
    assert_eq!(n("inserted") + n("gated"), 21, "every frame posed; the live gate may hold some back: {s}");
    assert_eq!(n("rejected"), 0, "{s}");
    assert!(n("inserted") >= 10, "{s}");
    assert_eq!(s["igtl"]["skipped"], 1, "{s}");
    assert_eq!(s["igtl"]["bad_crc"], 0, "{s}");
}
