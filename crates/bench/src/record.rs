//! `echo3d bench record`: what recording a session costs at 30 frames/s — MB/s written,
//! the recorder thread's CPU per frame, and live latency with recording off, on, and on
//! with zstd chunks — for the simulated rig's 256^2 frames and for 820 x 616 frames (the
//! spine sequence's frames, cycled and replayed at 30 frames/s).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use acquire::{Clock, Frame, ReplaySource};
use engine::sources::{self, SourceOptions, SourceSpec};
use engine::{Engine, Sources};
use formats::session::SessionCompression;

use crate::data::plus_file;
use engine::stats::percentile;
use render::ViewSpec;

/// CPU seconds (user + system) of this process's thread named `name`, if it runs.
fn thread_cpu_secs(name: &str) -> Option<f64> {
    let ticks = 100.0; // USER_HZ on Linux
    for t in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        if comm.trim() != name {
            continue;
        }
        let stat = std::fs::read_to_string(t.path().join("stat")).ok()?;
        // Fields after the parenthesised name: state is field 3; utime 14, stime 15.
        let rest = &stat[stat.rfind(')')? + 2..];
        let f: Vec<&str> = rest.split_whitespace().collect();
        let (u, s): (f64, f64) = (f.get(11)?.parse().ok()?, f.get(12)?.parse().ok()?);
        return Some((u + s) / ticks);
    }
    None
}

/// One run's figures.
struct Run {
    frames: u64,
    inserted: u64,
    merged: u64,
    latency: Vec<f64>,
    bytes: u64,
    dropped: u64,
    recorder_cpu_secs: f64,
    seconds: f64,
}

fn run_engine(engine: Engine, seconds: f64) -> anyhow::Result<Run> {
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let cpu = thread_cpu_secs("recorder").unwrap_or(0.0);
    let elapsed = t0.elapsed().as_secs_f64();
    let (out, result, recording) = engine.stop_all();
    let records = result?.records;
    let mut latency: Vec<f64> = records.iter().flat_map(|r| r.latency_ms.iter().copied()).collect();
    latency.sort_by(f64::total_cmp);
    let m = out.metrics;
    Ok(Run {
        frames: m.acquired,
        inserted: m.inserted,
        merged: m.merged,
        latency,
        bytes: recording.as_ref().map_or(0, |r| r.bytes),
        dropped: recording.as_ref().map_or(0, |r| r.dropped),
        recorder_cpu_secs: cpu,
        seconds: elapsed,
    })
}

/// The spine sequence's frames, posed, cycled to `n` frames 1/30 s apart.
fn spine_frames(n: usize) -> anyhow::Result<(Vec<Frame>, geom::Grid, recon::ReconParams)> {
    let config = formats::PlusConfig::read(&plus_file("SpinePhantom_NN_MEAN.xml")?)?;
    let seq = formats::read_sequence(&plus_file("SpinePhantomFreehand.igs.mha")?)?;
    let (frames, grid) = engine::sequence::replay_frames(&config, &seq)?;
    let posed: Vec<Frame> = frames.into_iter().filter(|f| f.reference_from_image.is_some()).collect();
    anyhow::ensure!(!posed.is_empty(), "no posed frame in the spine sequence");
    let out = (0..n)
        .map(|i| {
            let mut f = posed[i % posed.len()].clone();
            f.number = i as u64;
            f.time_secs = i as f64 / 30.0;
            f
        })
        .collect();
    Ok((out, grid, plus::recon_params(&config, None, 2)))
}

fn case_label(c: Option<SessionCompression>) -> &'static str {
    match c {
        None => "off",
        Some(SessionCompression::None) => "none",
        Some(SessionCompression::Zstd) => "zstd",
    }
}

fn start(
    scene: &str,
    record: Option<(PathBuf, SessionCompression)>,
    seconds: f64,
) -> anyhow::Result<(Engine, Option<sources::SourceGuard>)> {
    let view = ViewSpec::default();
    if scene == "sim" {
        let mut opened = sources::open(&SourceSpec::Sim, &SourceOptions::default())?;
        opened.record = record;
        let render = view.to_settings_within_budget(&opened.grid, true)?;
        let (e, g) = opened.start(render, Box::new(|| {}))?;
        return Ok((e, Some(g)));
    }
    let (frames, grid, recon) = spine_frames((seconds * 30.0) as usize + 30)?;
    let clock = Clock::new();
    let render = view.to_settings_within_budget(&grid, true)?;
    let config = engine::EngineConfig {
        settings: engine::PipelineSettings {
            grid,
            recon,
            render,
            probe_from_image: geom::Mat4::IDENTITY,
            reference_from_tracker: geom::Mat4::IDENTITY,
            latency_secs: 0.0,
            pose_tolerance_secs: sources::POSE_TOLERANCE_SECS,
            gate_mm: -1.0,
            gate_deg: -1.0,
            geometry: Default::default(),
        },
        worker_delay: Duration::ZERO,
        source: Default::default(),
        record,
    };
    let source = ReplaySource::starting_at(frames, clock, 1.0, 0);
    let e = Engine::start(config, Sources { frames: Box::new(source), poses: None }, clock, Box::new(|| {}))?;
    Ok((e, None))
}

/// `bench record [--json] [--only SCENE]` (SCENE: sim, spine).
pub fn record(json: bool, only: Option<&str>, seconds: f64) -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("echo3d-bench-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = (|| -> anyhow::Result<()> {
        for scene in ["sim", "spine"] {
            if only.is_some_and(|o| !scene.contains(o)) {
                continue;
            }
            for compression in [None, Some(SessionCompression::None), Some(SessionCompression::Zstd)] {
                let path = dir.join(format!("{scene}-{}.mcap", case_label(compression)));
                let _ = std::fs::remove_file(&path);
                let (engine, _guard) = start(scene, compression.map(|c| (path.clone(), c)), seconds)?;
                let r = run_engine(engine, seconds)?;
                let size = frame_size(&path);
                let line = serde_json::json!({
                    "bench": "record", "scene": scene, "recording": compression.is_some(),
                    "compression": compression.map(|c| case_label(Some(c))),
                    "frame_size": size, "seconds": r.seconds, "frames": r.frames, "inserted": r.inserted,
                    "merged": r.merged, "frames_per_s": r.frames as f64 / r.seconds,
                    "mb_written": r.bytes as f64 / 1e6, "mb_per_s": r.bytes as f64 / 1e6 / r.seconds,
                    "bytes_per_frame": r.bytes.checked_div(r.frames).unwrap_or(0),
                    "recorder_cpu_ms_per_frame": if r.frames > 0 { r.recorder_cpu_secs * 1e3 / r.frames as f64 } else { 0.0 },
                    "recorder_cpu_percent": 100.0 * r.recorder_cpu_secs / r.seconds,
                    "dropped": r.dropped,
                    "latency_ms": {"p50": percentile(&r.latency, 0.5), "p99": percentile(&r.latency, 0.99),
                        "max": r.latency.last().copied().unwrap_or(0.0)},
                });
                if json {
                    crate::emit!("{line}");
                } else {
                    crate::emit!(
                        "record {scene:>5} {:>8}: {:.1} MB/s, recorder {:.2} ms CPU/frame, latency p50 {:.1} p99 {:.1} ms, {} dropped",
                        case_label(compression),
                        line["mb_per_s"].as_f64().unwrap_or(0.0),
                        line["recorder_cpu_ms_per_frame"].as_f64().unwrap_or(0.0),
                        percentile(&r.latency, 0.5),
                        percentile(&r.latency, 0.99),
                        r.dropped
                    );
                }
                let _ = std::fs::remove_file(&path);
            }
        }
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// The recorded frame size, from the session (null when not recorded).
fn frame_size(path: &Path) -> serde_json::Value {
    formats::session::read_session(path)
        .ok()
        .and_then(|s| s.frames.first().map(|f| serde_json::json!([f.meta.width, f.meta.height])))
        .unwrap_or(serde_json::Value::Null)
}
