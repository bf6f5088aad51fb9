//! Sessions end to end through the binary: a recording killed with SIGKILL keeps every
//! frame but the last half second, byte for byte (the simulated frames are formed again
//! from their recorded times); a live recording replays to the same volume; export/import
//! round trips; the shared spine data exported from a session reconstructs to PLUS's
//! reference; and independent readers (Python `mcap`, SimpleITK, pynrrd, installed by
//! `.ci/run`) read what we write.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

use acquire::{default_sweep, ArmCalibration, Clock, ScannerModel, SimScanner};
use bench::data::plus_file;
use engine::session::open_session;
use formats::session::{read_session, FrameOutcome};

fn echo3d() -> Command {
    Command::new(env!("CARGO_BIN_EXE_echo3d"))
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("echo3d-sessions-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run echo3d");
    assert!(out.status.success(), "{:?} failed: {}", cmd, String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn last_json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout.lines().last().expect("a line")).expect("json")
}

/// Records the simulated rig for `seconds` (small render, coarse grid: the recording is
/// what is tested), writing the final volume too.
fn record_sim(dir: &Path, seconds: &str) -> (PathBuf, PathBuf, serde_json::Value) {
    let (session, volume) = (dir.join("live.mcap"), dir.join("live.mha"));
    let out = run_ok(
        echo3d().args(["acquire", "--source", "sim", "--seconds", seconds, "--width", "48", "--height", "48"]).args([
            "--spacing",
            "2",
            "--json",
            "--record",
            session.to_str().expect("path"),
            "--out-volume",
            volume.to_str().expect("path"),
        ]),
    );
    (session, volume, last_json(&out))
}

fn python(args: &[&str]) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/support/session_readers.py");
    let out = Command::new("python3")
        .arg(script)
        .args(args)
        .output()
        .expect("python3 runs the independent readers (pip install mcap SimpleITK pynrrd)");
    assert!(out.status.success(), "session_readers.py {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("json")
}

fn sha256_hex(bytes: &[u8]) -> String {
    // Checked against Python's hashlib: the two must agree on what was written.
    let out = Command::new("python3")
        .args(["-c", "import sys,hashlib;print(hashlib.sha256(sys.stdin.buffer.read()).hexdigest())"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .and_then(|mut c| {
            use std::io::Write;
            c.stdin.take().expect("stdin").write_all(bytes)?;
            c.wait_with_output()
        })
        .expect("python3");
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

#[test]
fn a_killed_recording_keeps_every_frame_but_the_last_half_second() {
    let dir = temp_dir("kill");
    let session = dir.join("killed.mcap");
    let mut child = echo3d()
        .args(["acquire", "--source", "sim", "--seconds", "60", "--width", "48", "--height", "48", "--spacing", "2"])
        .arg("--record")
        .arg(&session)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("acquire");
    let t0 = Instant::now();
    // Record until the file on disk holds 40 frames (several flushes), then SIGKILL.
    let on_disk = || read_session(&session).map_or(0, |s| s.frames.len());
    while on_disk() < 40 {
        assert!(t0.elapsed() < Duration::from_secs(180), "the recording never grew");
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().expect("SIGKILL");
    let killed_unix_secs = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).expect("clock").as_secs_f64();
    let _ = child.wait();

    let s = read_session(&session).expect("a killed recording opens");
    assert!(!s.recovery.complete, "no footer after SIGKILL: {:?}", s.recovery);
    let loaded = engine::session::LoadedSession::new(s.clone()).expect("header");
    let h = &loaded.header;
    let sweep = h.source.sim_sweep.expect("the sim rig records its trajectory");
    // Every frame from the first on is there, in order, none missing in between.
    let numbers: Vec<u64> = s.frames.iter().map(|f| f.meta.number).collect();
    assert!(numbers.len() > 30, "{} frames", numbers.len());
    assert_eq!(numbers, (0..numbers.len() as u64).collect::<Vec<_>>(), "frames 0.. without a gap");
    // The last frame recovered is at most 0.5 s older than the kill.
    let last = s.frames.last().expect("frames").meta.acquired_secs;
    let last_unix = h.created_unix_secs + (last - h.started_secs);
    assert!(
        killed_unix_secs - last_unix <= 0.5,
        "lost {:.3} s before the kill (recovery: {:?})",
        killed_unix_secs - last_unix,
        s.recovery
    );
    // Byte-identical to what the scanner formed: the same image from the same time.
    let base = default_sweep(sweep.period_secs);
    let trajectory: acquire::Trajectory = std::sync::Arc::new(move |t: f64| base(t - sweep.start_secs));
    let scanner = SimScanner::new(
        acquire::scanner::live_scene(),
        ArmCalibration::default_arm(),
        trajectory,
        Clock::new(),
        ScannerModel::default(),
    );
    for f in s.frames.iter().step_by(7).chain(s.frames.last()) {
        let formed = scanner.image(&scanner.tracker_from_image_at(f.meta.acquired_secs));
        assert!(formed == f.pixels, "frame {} differs from what the scanner formed", f.meta.number);
    }
    // `session info` reports the recovery.
    let info = last_json(&run_ok(echo3d().args(["session", "info", "--json"]).arg(&session)));
    assert_eq!(info["recovered"], true, "{info}");
    assert_eq!(info["frames"].as_u64(), Some(numbers.len() as u64), "{info}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_live_recording_replays_to_the_same_volume() {
    let dir = temp_dir("replay");
    let (session, live_volume, summary) = record_sim(&dir, "3");
    let inserted = summary["inserted"].as_u64().expect("inserted");
    assert!(inserted > 20, "{summary}");
    let rec = &summary["recording"];
    assert_eq!(rec["dropped"], 0, "{summary}");
    assert_eq!(rec["frames"], summary["frames"], "every acquired frame recorded: {summary}");
    let replayed = dir.join("replayed.mha");
    let out = run_ok(echo3d().arg("replay").arg(&session).arg("--out-volume").arg(&replayed).arg("--json"));
    let r = last_json(&out);
    assert_eq!(r["frames"].as_u64(), Some(inserted), "{r}");
    assert_eq!(r["missing"], 0, "{r}");
    let (a, b) = (formats::read_image(&live_volume).expect("live"), formats::read_image(&replayed).expect("replay"));
    assert_eq!(
        (a.dims.clone(), a.spacing_mm.clone(), a.origin_mm.clone()),
        (b.dims.clone(), b.spacing_mm, b.origin_mm)
    );
    let differing = a.data.iter().zip(&b.data).filter(|(x, y)| x != y).count();
    assert_eq!(differing, 0, "replay == live, voxel for voxel ({} voxels)", a.data.len());
    assert!(a.data.iter().any(|&v| v > 0), "the volume has content");
    // A seek (the first half merged) ends in the same volume too.
    let half = dir.join("half.mha");
    run_ok(echo3d().arg("replay").arg(&session).args(["--from-secs", "1.5", "--out-volume"]).arg(&half));
    assert_eq!(formats::read_image(&half).expect("seek").data, a.data, "a seek changes only the updates");

    // The Python `mcap` package reads the session: counts, channels, frame checksums.
    let py = python(&["mcap", session.to_str().expect("path")]);
    let s = read_session(&session).expect("ours");
    assert_eq!(py["profile"], "echo3d-session", "{py}");
    assert_eq!(py["counts"]["/echo3d/frame"].as_u64(), Some(s.frames.len() as u64), "{py}");
    assert_eq!(py["counts"]["/echo3d/tracker"].as_u64(), Some(s.tracker.len() as u64), "{py}");
    assert_eq!(py["counts"]["/echo3d/update"].as_u64(), Some(s.updates.len() as u64), "{py}");
    assert_eq!(py["counts"]["/echo3d/header"], 1, "{py}");
    for topic in ["/echo3d/frame", "/echo3d/header", "/echo3d/settings", "/echo3d/tracker", "/echo3d/update"] {
        assert!(py["channels"].as_array().expect("channels").iter().any(|c| c == topic), "{topic}: {py}");
    }
    let all: Vec<u8> = s.frames.iter().flat_map(|f| f.pixels.iter().copied()).collect();
    assert_eq!(py["all_frames_sha256"].as_str(), Some(sha256_hex(&all).as_str()), "{py}");
    assert_eq!(py["first_frame"]["sha256"].as_str(), Some(sha256_hex(&s.frames[0].pixels).as_str()));
    // SimpleITK reads the volumes we wrote: geometry and voxels.
    for v in [&live_volume, &replayed] {
        let py = python(&["volume", v.to_str().expect("path")]);
        assert_eq!(py["dims"], serde_json::json!(a.dims), "{py}");
        assert_eq!(py["spacing"], serde_json::json!(a.spacing_mm), "{py}");
        for (k, o) in a.origin_mm.iter().enumerate() {
            assert!((py["origin"][k].as_f64().expect("origin") - o).abs() < 1e-9, "{py}");
        }
        assert_eq!(py["sha256"].as_str(), Some(sha256_hex(&a.data).as_str()), "{py}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn export_and_import_round_trip_frames_and_poses() {
    let dir = temp_dir("roundtrip");
    let (session, _, _) = record_sim(&dir, "2");
    let original = open_session(&session).expect("session");
    for ext in ["igs.mha", "igs.nrrd"] {
        let seq = dir.join(format!("exported.{ext}"));
        let cfg = dir.join(format!("exported-{ext}.xml"));
        run_ok(echo3d().arg("export").arg(&session).arg("--to").arg(&seq).arg("--config").arg(&cfg));
        let back = dir.join(format!("imported-{ext}.mcap"));
        run_ok(echo3d().arg("export").arg(&seq).arg("--to").arg(&back).arg("--config").arg(&cfg));
        let imported = open_session(&back).expect("imported");
        assert_eq!(imported.session.frames.len(), original.session.frames.len(), "{ext}");
        for (a, b) in original.session.frames.iter().zip(&imported.session.frames) {
            assert_eq!(a.pixels, b.pixels, "{ext}: frame {} pixels", a.meta.number);
            if !a.meta.transforms.is_empty() {
                assert_eq!(a.meta.transforms, b.meta.transforms, "{ext}: frame {} transforms", a.meta.number);
            }
            if a.meta.outcome == FrameOutcome::Accepted {
                // PLUS's chain from the exported ProbeToTracker and config: the same pose, bit for bit.
                assert_eq!(a.meta.reference_from_image, b.meta.reference_from_image, "{ext}: frame {}", a.meta.number);
                assert_eq!(b.meta.outcome, FrameOutcome::Accepted);
            } else {
                // Frames the gate held back are marked ImageStatus INVALID for PLUS.
                assert!(!b.meta.image_ok || b.meta.outcome != FrameOutcome::Accepted, "{ext}: frame {}", a.meta.number);
            }
        }
        if ext == "igs.nrrd" {
            // pynrrd reads the exported sequence: W x H x N, kinds domain domain list.
            let py = python(&["sequence", seq.to_str().expect("path")]);
            let f0 = &original.session.frames[0].meta;
            let n = original.session.frames.len() as u64;
            assert_eq!(py["sizes"], serde_json::json!([f0.width, f0.height, n]), "{py}");
            assert_eq!(py["kinds"], serde_json::json!(["domain", "domain", "list"]), "{py}");
            let all: Vec<u8> = original.session.frames.iter().flat_map(|f| f.pixels.iter().copied()).collect();
            assert_eq!(py["sha256"].as_str(), Some(sha256_hex(&all).as_str()), "{py}");
            assert!(py["first_transform"].is_string(), "{py}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn spine_data_through_a_session_reconstructs_to_plus_reference() {
    let dir = temp_dir("spine");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let cfg = plus_file("SpinePhantom_NN_MEAN.xml").expect("data");
    let reference = formats::read_image(&plus_file("ref/SpinePhantom_NN_MEAN.mha").expect("data")).expect("reference");
    let session = dir.join("spine.mcap");
    run_ok(echo3d().arg("export").arg(&seq).arg("--to").arg(&session).arg("--config").arg(&cfg));
    let (exported, exported_cfg) = (dir.join("spine.igs.mha"), dir.join("spine.xml"));
    run_ok(echo3d().arg("export").arg(&session).arg("--to").arg(&exported).arg("--config").arg(&exported_cfg));
    let volume = dir.join("spine.mha");
    run_ok(
        echo3d()
            .arg("reconstruct")
            .arg("--config")
            .arg(&exported_cfg)
            .arg("--seq")
            .arg(&exported)
            .arg("--out")
            .arg(&volume),
    );
    let ours = formats::read_image(&volume).expect("ours");
    assert_eq!(ours.dims, reference.dims);
    let differing = ours.data.iter().zip(&reference.data).filter(|(a, b)| a != b).count();
    assert_eq!(differing, 0, "voxel for voxel with PLUS ({} voxels)", ours.data.len());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_session_input_is_an_error_naming_the_file_and_nothing_is_replaced() {
    let dir = temp_dir("bad");
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").expect("write");
    for args in [vec!["session", "info"], vec!["replay"]] {
        let out = echo3d().args(&args).arg(&junk).output().expect("run");
        assert!(!out.status.success());
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(e.contains("junk.mcap") && e.contains("MCAP"), "{args:?}: {e}");
    }
    // A recording never replaces an existing file.
    let out = echo3d()
        .args(["acquire", "--source", "sim", "--frames", "5", "--seconds", "20", "--record"])
        .arg(&junk)
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("exists"));
    assert_eq!(std::fs::read(&junk).expect("kept"), b"not an mcap file");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Settings changed while recording (a new method, a reset, a new grid, a pause) replay
/// where they took effect: the replayed volume equals the live one.
#[test]
fn settings_changed_while_recording_replay_to_the_same_volume() {
    use engine::sources::{self, SourceOptions, SourceSpec};
    use engine::SettingsChange;
    let dir = temp_dir("changes");
    let session = dir.join("changes.mcap");
    let mut opened =
        sources::open(&SourceSpec::Sim, &SourceOptions { spacing_mm: 2.0, ..SourceOptions::default() }).expect("sim");
    opened.record = Some((session.clone(), formats::session::SessionCompression::None));
    let view = render::ViewSpec { width: 32, height: 32, ..render::ViewSpec::default() };
    let render = view.to_settings(&opened.grid).expect("settings");
    let grid = opened.grid;
    // Each published output wakes a wait (which rechecks now and then for state that
    // changes without one).
    let (updated_tx, updated) = crossbeam_channel::bounded::<()>(1);
    let on_update = Box::new(move || {
        let _ = updated_tx.try_send(());
    });
    let (engine, _guard) = opened.start(render, on_update).expect("engine");
    let wait = |what: &str, done: &dyn Fn() -> bool| {
        let t0 = Instant::now();
        while !done() {
            assert!(t0.elapsed() < Duration::from_secs(180), "no {what}");
            let _ = updated.recv_timeout(Duration::from_millis(50));
        }
    };
    let wait_inserted = |n: u64| wait("frames arriving", &|| engine.output().metrics.inserted >= n);
    wait_inserted(15);
    let mut p = engine.output().recon.expect("recon");
    p.method = recon::MethodKind::Nn.with_defaults(recon::PlusPaste::default());
    engine.send(SettingsChange::Recon(Box::new(p))).expect("send");
    wait_inserted(15);
    // A cutaway of everything, kept through the reset and the new grid below.
    let cut = render::geometry::Geometry::parse_cutaway("box:-1e4,-1e4,-1e4,1e4,1e4,1e4").expect("cutaway");
    engine.send(SettingsChange::Geometry(Box::new(render::geometry::Geometry { objects: vec![cut] }))).expect("send");
    engine.send(SettingsChange::Reset).expect("send");
    wait_inserted(10);
    engine.send(SettingsChange::Regrid(Box::new(grid.respaced(3.0).expect("grid")))).expect("send");
    wait_inserted(10);
    engine.send(SettingsChange::Pause(true)).expect("send");
    // Paused while frames go on arriving (they are dropped, and recorded as such).
    let paused_at = engine.acquired();
    wait("pause taking effect", &|| engine.output().paused && engine.acquired() >= paused_at + 5);
    engine.send(SettingsChange::Pause(false)).expect("send");
    wait_inserted(20);
    let shown = engine.output();
    assert!(shown.metrics.inserted > 0 && shown.geometry.objects.len() == 1);
    assert!(shown.image.chunks(4).all(|p| p[..3] == [0, 0, 0]), "the cutaway survives the reset and the regrid");
    let (_, result, recording) = engine.stop_all();
    let live = result.expect("worker").recon;
    assert_eq!(recording.expect("recorded").dropped, 0);
    let replayed = dir.join("replayed.mha");
    run_ok(echo3d().arg("replay").arg(&session).arg("--out-volume").arg(&replayed));
    let b = formats::read_image(&replayed).expect("replayed");
    assert_eq!(b.dims, live.grid().dims.to_vec(), "the regridded volume");
    assert_eq!(b.data, live.buffer().values, "replay == live after method, reset, grid and pause changes");
    let s = open_session(&session).expect("session");
    assert!(s.changes().len() >= 6, "{:?}", s.changes());
    assert!(s.changes().iter().any(|(_, c)| matches!(c, engine::SettingsChange::Geometry(_))), "the cutaway");
    let _ = std::fs::remove_dir_all(&dir);
}

fn pngs(dir: &Path) -> Vec<Vec<u8>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir).expect("dir").map(|e| e.expect("entry").path()).collect();
    paths.sort();
    paths.iter().map(|p| image::open(p).expect("png").to_rgb8().into_raw()).collect()
}

/// Objects drawn while recording belong to the session: the header holds those in effect
/// when recording began, each change is a settings record, and a replay draws them (a
/// cutaway of everything: every image black) unless it is given objects of its own.
#[test]
fn objects_drawn_while_recording_replay_with_the_session() {
    let dir = temp_dir("objects");
    let session = dir.join("objects.mcap");
    let everything = "box:-1e4,-1e4,-1e4,1e4,1e4,1e4";
    run_ok(
        echo3d()
            .args(["acquire", "--source", "sim", "--frames", "90", "--width", "32", "--height", "24"])
            .args(["--cutaway", everything, "--record"])
            .arg(&session),
    );
    let s = open_session(&session).expect("session");
    assert_eq!(s.header.settings.geometry.objects.len(), 1, "{:?}", s.header.settings.geometry);
    let info: serde_json::Value =
        serde_json::from_str(&run_ok(echo3d().args(["session", "info", "--json"]).arg(&session))).expect("json");
    assert_eq!(info["objects"], serde_json::json!(["cutaway"]), "{info}");
    run_ok(echo3d().arg("replay").arg(&session).arg("--out-dir").arg(dir.join("cut")).args(["--every", "30"]));
    let cut = pngs(&dir.join("cut"));
    assert!(cut.len() >= 3 && cut.iter().all(|img| img.iter().all(|&v| v == 0)), "the recorded cutaway");
    let own = ["--highlight", &format!("{everything}:1,0,0,1")];
    run_ok(
        echo3d().arg("replay").arg(&session).arg("--out-dir").arg(dir.join("own")).args(["--every", "30"]).args(own),
    );
    let last = pngs(&dir.join("own")).pop().expect("an image");
    assert!(last.chunks(3).any(|p| p[0] > 30) && last.chunks(3).all(|p| p[1] == 0 && p[2] == 0), "its own highlight");
    let _ = std::fs::remove_dir_all(&dir);
}
