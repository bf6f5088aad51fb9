//! `acquire` and `arm-sim` through the binary: the simulated rig in one process, and the
//! virtual arm in another process serving `acquire --source serial:PATH`.

use std::process::{Command, Stdio};
use std::time::Duration;

fn echo3d() -> Command {
    Command::new(env!("CARGO_BIN_EXE_echo3d"))
}

fn summary(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let last = text.lines().last().expect("a summary line");
    serde_json::from_str(last).expect("json")
}

fn check_counts(s: &serde_json::Value, min_inserted: u64) {
    assert_eq!(s["summary"], true);
    let n = |k: &str| s[k].as_u64().unwrap_or(u64::MAX);
    assert!(n("inserted") >= min_inserted, "{s}");
    assert_eq!(n("inserted"), n("accepted"), "no accepted frame lost: {s}");
    assert_eq!(n("frames"), n("accepted") + n("gated") + n("rejected") + n("overflow"), "{s}");
    assert!(s["latency_ms"]["p50"].as_f64().is_some_and(|v| v > 0.0));
    // Tracked sources report their reader's counters (docs/protocol.md).
    if !s["reader"].is_null() {
        assert!(s["reader"]["good"].as_u64().is_some_and(|g| g > 0), "{s}");
    }
}

#[test]
fn acquire_sim_runs_the_live_pipeline_headless() {
    let out = echo3d()
        .args([
            "acquire",
            "--source",
            "sim",
            // Enough frames to reach the phantom's visible structures: an update whose
            // slab crosses only hidden space samples no ray.
            "--frames",
            "40",
            "--seconds",
            "90",
            "--width",
            "64",
            "--height",
            "48",
            "--spacing",
            "2",
            "--json",
        ])
        .output()
        .expect("acquire");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&out.stdout);
    check_counts(&s, 40);
    assert!(s["pose_samples"].as_u64().is_some_and(|v| v > 20), "{s}");
    // The latency's parts and the simulated scanner's cost, reported apart.
    for part in ["sync", "queue", "update"] {
        assert!(s["latency_split_ms"][part]["p50"].as_f64().is_some_and(|v| v >= 0.0), "{part}: {s}");
    }
    assert!(s["latency_split_ms"]["update"]["p50"].as_f64().is_some_and(|v| v > 0.0), "{s}");
    // The update's stages: every one reported, the reconstruction taking time.
    let stages = &s["latency_split_ms"]["update_stages_p50"];
    for stage in ["recon", "shade", "clip", "sample", "composite", "other"] {
        assert!(stages[stage].as_f64().is_some_and(|v| v >= 0.0), "{stage}: {s}");
    }
    assert!(stages["recon"].as_f64().is_some_and(|v| v > 0.0), "{s}");
    assert!(s["scanner"]["frames"].as_u64().is_some_and(|n| n >= 40), "{s}");
    assert!(s["scanner"]["ms_per_frame"].as_f64().is_some_and(|v| v > 0.0), "{s}");
    // Each update line says how much it resampled; the sweep resamples something.
    let updates: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["summary"].is_null())
        .collect();
    assert!(!updates.is_empty());
    for u in &updates {
        assert!(u["rays"].as_u64().is_some() && u["samples"].as_u64().is_some(), "{u}");
    }
    assert!(
        updates.iter().any(|u| u["rays"].as_u64() > Some(0) && u["samples"].as_u64() > Some(0)),
        "no update resampled"
    );
}

#[test]
fn arm_sim_in_another_process_serves_acquire_over_serial() {
    let link = std::env::temp_dir().join(format!("echo3d-arm-{}", std::process::id()));
    let mut arm = echo3d()
        .arg("arm-sim")
        .arg("--link")
        .arg(&link)
        .args(["--seconds", "120", "--bad-checksum-every", "50"])
        .stdout(Stdio::null())
        .spawn()
        .expect("arm-sim");
    let t0 = std::time::Instant::now();
    while !link.exists() && t0.elapsed() < Duration::from_secs(180) {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(link.exists(), "arm-sim made its link");
    let out = echo3d()
        .arg("acquire")
        .arg("--source")
        .arg(format!("serial:{}", link.display()))
        .args(["--frames", "15", "--seconds", "90", "--width", "64", "--height", "48", "--spacing", "2", "--json"])
        .output()
        .expect("acquire");
    let _ = arm.kill();
    let _ = arm.wait();
    let _ = std::fs::remove_file(&link);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    check_counts(&summary(&out.stdout), 15);
}

#[test]
fn bad_sources_are_refused_clearly() {
    let out = echo3d().args(["acquire", "--source", "banana"]).output().expect("acquire");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected sim, serial:PATH, replay:FILE"));
}

/// `acquire --source replay:SEQ --config CFG --max-speed` on the shared PLUS data: the
/// summary line.
fn replay_at_full_speed(seq: &str, cfg: &str) -> serde_json::Value {
    let seq = bench::data::plus_file(seq).expect("data");
    let cfg = bench::data::plus_file(cfg).expect("data");
    let out = echo3d()
        .arg("acquire")
        .arg("--source")
        .arg(format!("replay:{}", seq.display()))
        .arg("--config")
        .arg(cfg)
        .args(["--max-speed", "--seconds", "60", "--width", "48", "--height", "48", "--json"])
        .output()
        .expect("acquire");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    summary(&out.stdout)
}

#[test]
fn acquire_replays_a_plus_sequence_with_its_own_poses() {
    let s = replay_at_full_speed("SpinePhantomFreehand.igs.mha", "SpinePhantom_NN_MEAN.xml");
    assert_eq!(s["frames"], 21, "{s}");
    check_counts(&s, 1);
    // A replay uses every frame with a pose, as PLUS does: no motion gate.
    assert_eq!((s["inserted"].as_u64(), s["gated"].as_u64()), (Some(21), Some(0)), "{s}");
}

#[test]
fn replay_takes_every_frame_of_a_slow_sweep() {
    // NwirePhantom moves little between frames: the live motion gate held back ~30% of
    // them; a replay must not.
    let s = replay_at_full_speed("NwirePhantomFreehand.igs.mha", "NwirePhantomFreehand_LN_MEAN.xml");
    check_counts(&s, 1);
    assert_eq!(s["gated"], 0, "{s}");
    let n = |k: &str| s[k].as_u64().unwrap_or(u64::MAX);
    assert_eq!(n("inserted") + n("rejected"), n("frames"), "{s}");
}

/// Replay of a sequence whose time stamps include `inf` and a jump to 1e12 s: those frames
/// are rejected and counted, the rest are inserted, and the run ends (it used to panic the
/// frame-source thread, then hang or exit 0 with a few frames).
#[test]
fn replay_with_bad_time_stamps_rejects_those_frames_and_finishes() {
    let seq = bench::data::plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let cfg = bench::data::plus_file("SpinePhantom_NN_MEAN.xml").expect("data");
    let bytes = std::fs::read(&seq).expect("read");
    let split = bytes.windows(24).position(|w| w == b"ElementDataFile = LOCAL\n").expect("header end") + 24;
    let header = String::from_utf8_lossy(&bytes[..split]).into_owned();
    let mut edited = String::new();
    for line in header.lines() {
        match line.split_once(" = ") {
            Some(("Seq_Frame0005_Timestamp", _)) => edited += "Seq_Frame0005_Timestamp = inf\n",
            Some(("Seq_Frame0009_Timestamp", _)) => edited += "Seq_Frame0009_Timestamp = 1e12\n",
            _ => {
                edited += line;
                edited += "\n";
            }
        }
    }
    let mut out = edited.into_bytes();
    out.extend_from_slice(&bytes[split..]);
    let path = std::env::temp_dir().join(format!("echo3d-bad-stamps-{}.igs.mha", std::process::id()));
    std::fs::write(&path, out).expect("write");
    let run = echo3d()
        .args(["acquire", "--source"])
        .arg(format!("replay:{}", path.display()))
        .arg("--config")
        .arg(&cfg)
        .args(["--max-speed", "--frames", "21", "--seconds", "60", "--width", "48", "--height", "32", "--json"])
        .output()
        .expect("run");
    let _ = std::fs::remove_file(&path);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let s = summary(&run.stdout);
    assert_eq!(s["frames"], 21, "{s}");
    assert_eq!(s["rejected"], 2, "the two bad stamps: {s}");
    assert_eq!(s["inserted"], 19, "{s}");
    assert_eq!(s["stopped"], "source_ended", "it ends with its source, not at --seconds: {s}");
}
