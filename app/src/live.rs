//! `acquire` (the live pipeline without a window) and `arm-sim` (the virtual tracking arm
//! on a pseudo-terminal).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use acquire::{
    default_sweep, ArmCalibration, Clock, Faults, RawFrame, ReaderConfig, ReplaySource, ScannerModel, SimScanner,
};
use anyhow::{bail, Context};
use engine::sim::{start_sim, sweep_bounds, SimConfig};
use engine::{Engine, EngineConfig, Sources};
use formats::PlusConfig;
use geom::{Mat4, Vec3};
use recon::{Grid, ImageMask, Method, OctahedralKernel, ReconParams, UpdatePolicy};

use crate::pipeline::{frame_poses, plus_grid, recon_params, MethodArg, SkipCounts};
use crate::render_cmd::{percentile, ViewArgs};

/// Where `acquire` takes frames from.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceArg {
    /// Simulated scanner + virtual arm over a pty.
    Sim,
    /// A tracking arm (real or `echo3d arm-sim --link PATH`) at PATH, with the simulated scanner.
    Serial(PathBuf),
    /// A PLUS sequence replayed at recorded speed.
    Replay(PathBuf),
    /// A V4L2 capture device (feature `v4l2`) with the tracking arm at the serial path.
    V4l2 {
        /// The video device.
        device: PathBuf,
        /// The arm's serial port.
        arm: PathBuf,
    },
}

/// Parses `sim`, `serial:PATH`, `replay:FILE`.
pub fn parse_source(s: &str) -> Result<SourceArg, String> {
    if s == "sim" {
        return Ok(SourceArg::Sim);
    }
    if let Some(p) = s.strip_prefix("serial:") {
        return Ok(SourceArg::Serial(PathBuf::from(p)));
    }
    if let Some(p) = s.strip_prefix("replay:") {
        return Ok(SourceArg::Replay(PathBuf::from(p)));
    }
    if let Some(rest) = s.strip_prefix("v4l2:") {
        let (device, arm) = rest.split_once(',').ok_or("v4l2:DEVICE,ARM_SERIAL_PATH")?;
        return Ok(SourceArg::V4l2 { device: device.into(), arm: arm.into() });
    }
    if s.starts_with("igtl:") {
        return Err("igtl: OpenIGTLink sources are not built yet".into());
    }
    Err(format!("`{s}`: expected sim, serial:PATH, replay:FILE or v4l2:DEVICE,ARM_PATH"))
}

/// Options of `acquire`.
pub struct AcquireOptions<'a> {
    /// The source.
    pub source: SourceArg,
    /// PLUS config (replay only).
    pub config: Option<&'a Path>,
    /// Stop after this many inserted frames.
    pub frames: Option<u64>,
    /// Stop after this many seconds.
    pub seconds: Option<f64>,
    /// Reconstruction method (default: backward mapping for live sources — it keeps up with
    /// 30 frames/s on 2 cores, the octahedral kernel does not yet — the config's for replay).
    pub method: Option<MethodArg>,
    /// Grid spacing for live sources, mm.
    pub spacing_mm: f64,
    /// Replay as fast as frames are taken instead of at recorded speed.
    pub max_speed: bool,
    /// Camera and renderer.
    pub view: &'a ViewArgs,
    /// Keep the undersampling overlay up to date (as the GUI does when it is shown).
    pub overlay: bool,
    /// JSON lines.
    pub json: bool,
}

fn live_grid(cal: &ArmCalibration, scanner: &ScannerModel, spacing: f64) -> anyhow::Result<Grid> {
    let b = sweep_bounds(cal, scanner);
    let dims = [0, 1, 2].map(|a| ((b.max.get(a) - b.min.get(a)) / spacing).round() as usize + 1);
    Ok(Grid::new(b.min, Vec3::new(spacing, spacing, spacing), dims)?)
}

/// What must stay alive while an engine runs on a source (the simulated rig's threads,
/// the serial reader); dropping it stops them.
#[derive(Default)]
pub struct SourceGuard {
    _rig: Option<engine::sim::SimRig>,
    _serial: Option<StopOnDrop>,
}

/// A source opened, with the grid and reconstruction that suit it.
pub struct OpenedSource {
    /// Frames and poses for the engine.
    pub sources: Sources,
    /// Reconstruction grid (the sweep's box for live sources, PLUS's grid for replay).
    pub grid: Grid,
    /// Reconstruction settings.
    pub recon: ReconParams,
    /// ImageToProbe for tracked sources (identity for replay: frames carry their pose).
    pub probe_from_image: Mat4,
    /// Motion gate (mm, degrees); `None` for a replay: every frame with a pose is used,
    /// as PLUS uses them.
    pub gate: Option<(f64, f64)>,
    /// Keeps the source's helper threads running.
    pub guard: SourceGuard,
}

/// Opens `source`: the simulated rig, the simulated scanner with the arm at a serial path,
/// a V4L2 device, or a PLUS sequence (with its `config`) replayed at recorded speed (or
/// as fast as frames are taken with `max_speed`). `spacing_mm` sets live grids.
pub fn open_source(
    source: &SourceArg,
    config: Option<&Path>,
    spacing_mm: f64,
    method: Option<MethodArg>,
    max_speed: bool,
    clock: Clock,
) -> anyhow::Result<OpenedSource> {
    let cal = ArmCalibration::default_arm();
    let scanner = ScannerModel::default();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2);
    let live_recon = |m: Option<MethodArg>| live_recon_params(m, threads);
    let mut guard = SourceGuard::default();
    let (sources, grid, recon, probe_from_image) = match source {
        SourceArg::Sim => {
            let (sources, rig) = start_sim(&cal, &SimConfig::default(), clock)?;
            guard._rig = Some(rig);
            (sources, live_grid(&cal, &scanner, spacing_mm)?, live_recon(method), cal.probe_from_image())
        }
        SourceArg::V4l2 { device, arm } => {
            #[cfg(feature = "v4l2")]
            {
                let (rx, serial) = read_arm(arm, &cal, clock)?;
                guard._serial = Some(serial);
                let frames = acquire::v4l2::V4l2Source::open(&device.to_string_lossy(), 640, 480, clock)?;
                (
                    Sources { frames: Box::new(frames), poses: Some(rx) },
                    live_grid(&cal, &scanner, spacing_mm)?,
                    live_recon(method),
                    cal.probe_from_image(),
                )
            }
            #[cfg(not(feature = "v4l2"))]
            {
                let _ = (device, arm);
                bail!("this build has no V4L2 support: build with `--features v4l2` (needs libclang)")
            }
        }
        SourceArg::Serial(path) => {
            let (rx, serial) = read_arm(path, &cal, clock)?;
            guard._serial = Some(serial);
            let frames =
                SimScanner::new(acquire::scanner::live_scene(), cal.clone(), default_sweep(12.0), clock, scanner);
            (
                Sources { frames: Box::new(frames), poses: Some(rx) },
                live_grid(&cal, &scanner, spacing_mm)?,
                live_recon(method),
                cal.probe_from_image(),
            )
        }
        SourceArg::Replay(file) => {
            let cfg_path = config.context("replay:FILE needs --config CFG.xml (the ImageToProbe calibration)")?;
            let config = PlusConfig::read(cfg_path)?;
            let seq = formats::read_sequence(file)?;
            if seq.element != formats::ElementType::U8 || seq.channels != 1 {
                bail!("{}: only 8-bit single-channel frames are replayed", file.display());
            }
            let mut skips = SkipCounts::default();
            let mut warnings = Vec::new();
            let poses = frame_poses(&config, &seq, &mut skips, &mut warnings);
            let grid = plus_grid(&config, &seq, &poses)?;
            let n = seq.width * seq.height;
            let t0 = seq.frames.first().and_then(|f| f.fields.timestamp_secs).unwrap_or(0.0);
            let frames: Vec<RawFrame> = poses
                .iter()
                .enumerate()
                .map(|(i, p)| RawFrame {
                    index: p.index as u64,
                    time_secs: seq.frames[i].fields.timestamp_secs.unwrap_or(t0 + i as f64 / 30.0) - t0,
                    width: seq.width,
                    height: seq.height,
                    pixels: seq.pixels[i * n..(i + 1) * n].to_vec(),
                    // No pose (invalid transform): sync rejects and counts it.
                    reference_from_image: p.reference_from_image,
                })
                .collect();
            (
                Sources { frames: Box::new(ReplaySource::new(frames, clock, !max_speed)), poses: None },
                grid,
                recon_params(&config, method, threads),
                Mat4::IDENTITY,
            )
        }
    };
    let gate = if matches!(source, SourceArg::Replay(_)) { None } else { Some(LIVE_GATE) };
    Ok(OpenedSource { sources, grid, recon, probe_from_image, gate, guard })
}

/// Opens `source` and starts the engine on it with `view`'s render settings, as the GUI
/// and `acquire` run it; `on_update` is called after every new image.
pub fn start_engine(
    source: &SourceArg,
    config: Option<&Path>,
    spacing_mm: f64,
    method: Option<MethodArg>,
    view: &ViewArgs,
    on_update: Box<dyn Fn() + Send>,
) -> anyhow::Result<(Engine, SourceGuard)> {
    let clock = Clock::new();
    let opened = open_source(source, config, spacing_mm, method, false, clock)?;
    let mut config = live_engine_config(opened.grid, opened.recon, view, opened.probe_from_image)?;
    set_gate(&mut config, opened.gate);
    Ok((Engine::start(config, opened.sources, clock, on_update)?, opened.guard))
}

/// Motion gate of live sources: 0.5 mm or 0.5 degree.
const LIVE_GATE: (f64, f64) = (0.5, 0.5);

/// Applies a motion gate; `None` lets every frame through (the gate's thresholds are
/// strict, so a negative one passes even a repeated pose).
fn set_gate(config: &mut EngineConfig, gate: Option<(f64, f64)>) {
    (config.gate_mm, config.gate_deg) = gate.unwrap_or((-1.0, -1.0));
}

/// Engine settings for a live source: the grid, reconstruction, the view's render
/// settings, and the gate/sync defaults (0.5 mm / 0.5 degree gate, 50 ms pose gaps).
fn live_engine_config(
    grid: Grid,
    recon: ReconParams,
    view: &ViewArgs,
    probe_from_image: Mat4,
) -> anyhow::Result<EngineConfig> {
    let placeholder = [0u8; 1];
    let probe = render::VolumeView {
        dims: grid.dims,
        origin_mm: grid.origin_mm,
        spacing_mm: grid.spacing_mm,
        data: render::Scalars::U8(&placeholder),
    };
    Ok(EngineConfig {
        render: view.settings(&probe)?,
        grid,
        recon,
        probe_from_image,
        reference_from_tracker: Mat4::IDENTITY,
        latency_secs: 0.0,
        pose_tolerance_secs: 0.05,
        gate_mm: LIVE_GATE.0,
        gate_deg: LIVE_GATE.1,
        worker_delay: Duration::ZERO,
    })
}

/// Reconstruction settings for live sources: backward mapping unless asked otherwise (it
/// keeps up with 30 frames/s on 2 cores; the octahedral kernel does not yet).
pub fn live_recon_params(method: Option<MethodArg>, threads: usize) -> ReconParams {
    ReconParams {
        method: match method {
            Some(MethodArg::Octahedral) => Method::Octahedral(OctahedralKernel::default()),
            None | Some(MethodArg::Backward) => Method::Backward { max_gap_mm: 10.0 },
            Some(MethodArg::Nn) => Method::Plus(recon::PlusPaste::default()),
            Some(MethodArg::Linear) => {
                Method::Plus(recon::PlusPaste { interpolation: recon::Interpolation::Linear, ..Default::default() })
            }
        },
        mask: ImageMask::default(),
        policy: UpdatePolicy::default(),
        threads,
    }
}

/// Starts the serial reader on the arm at `path` (reopened by path after a disconnect).
fn read_arm(
    path: &Path,
    cal: &ArmCalibration,
    clock: Clock,
) -> anyhow::Result<(crossbeam_channel::Receiver<acquire::PoseSample>, StopOnDrop)> {
    let p = path.to_string_lossy().into_owned();
    let opener: acquire::PortOpener = Box::new(move || {
        serialport::new(&p, 115_200).timeout(Duration::from_millis(2)).open().map_err(std::io::Error::other)
    });
    let (tx, rx) = crossbeam_channel::bounded(8192);
    let stop = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(acquire::ReaderCounters::default());
    let reader =
        acquire::spawn_reader(opener, ReaderConfig::default(), cal.clone(), clock, tx, counters, stop.clone())?;
    Ok((rx, StopOnDrop { stop, thread: Some(reader) }))
}

/// Stops and joins a helper thread when dropped.
struct StopOnDrop {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// `echo3d acquire`.
pub fn acquire(o: &AcquireOptions<'_>) -> anyhow::Result<()> {
    let clock = Clock::new();
    let opened = open_source(&o.source, o.config, o.spacing_mm, o.method, o.max_speed, clock)?;
    let _guard = opened.guard;
    let (sources, grid, recon, probe_from_image) = (opened.sources, opened.grid, opened.recon, opened.probe_from_image);
    let gate = opened.gate;
    let vol_dims = grid.dims;
    let mut config = live_engine_config(grid, recon, o.view, probe_from_image)?;
    set_gate(&mut config, gate);
    let engine = Engine::start(config, sources, clock, Box::new(|| {}))?;
    if o.overlay {
        engine.send(engine::Command::Overlay(true));
    }
    let t0 = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(20));
        let m = engine.output().metrics;
        if o.frames.is_some_and(|n| m.inserted >= n) || o.seconds.is_some_and(|s| t0.elapsed().as_secs_f64() >= s) {
            break;
        }
        if o.frames.is_none() && o.seconds.is_none() && t0.elapsed().as_secs_f64() >= 10.0 {
            break;
        }
        if engine.source_finished() && m.inserted + m.rejected + m.gated + m.overflow >= engine.acquired() {
            break;
        }
    }
    let (out, result) = engine.stop();
    let m = out.metrics;
    let records = result.map(|r| r.records).unwrap_or_default();
    let mut lat: Vec<f64> = records.iter().flat_map(|r| r.latency_ms.iter().copied()).collect();
    lat.sort_by(f64::total_cmp);
    if o.json {
        for r in &records {
            let s = r.stages;
            println!(
                "{}",
                serde_json::json!({"slices": r.frames, "recon_ms": r.recon_ms, "shade_ms": s.shade_ms, "clip_ms": s.clip_ms,
                    "sample_ms": s.sample_ms, "composite_ms": s.composite_ms, "total_ms": r.total_ms, "latency_ms": r.latency_ms})
            );
        }
        println!(
            "{}",
            serde_json::json!({
                "summary": true, "frames": m.acquired, "accepted": m.accepted, "inserted": m.inserted, "gated": m.gated,
                "rejected": m.rejected, "merged": m.merged, "updates": m.updates, "overflow": m.overflow,
                "pose_samples": m.pose_samples, "full_render_ms": m.full_render_ms, "coverage": m.coverage,
                "refresh_ms": m.refresh_ms, "overlay": o.overlay,
                "elapsed_s": t0.elapsed().as_secs_f64(), "grid": vol_dims,
                "latency_ms": {"p50": percentile(&lat, 0.5), "p99": percentile(&lat, 0.99), "max": lat.last().copied().unwrap_or(0.0)},
            })
        );
    } else {
        println!(
            "{} frames: {} accepted, {} inserted, {} gated, {} rejected, {} merged; latency p50 {:.1} ms, p99 {:.1} ms",
            m.acquired,
            m.accepted,
            m.inserted,
            m.gated,
            m.rejected,
            m.merged,
            percentile(&lat, 0.5),
            percentile(&lat, 0.99)
        );
    }
    Ok(())
}

/// `echo3d arm-sim [--link PATH]`: serves the board protocol on a new pseudo-terminal
/// until interrupted (or for `seconds`), following the default sweep.
pub fn arm_sim(link: Option<&Path>, seconds: Option<f64>, faults: Faults) -> anyhow::Result<()> {
    let (mut master, slave) = serialport::TTYPort::pair().context("creating a pseudo-terminal")?;
    serialport::SerialPort::set_timeout(&mut master, Duration::from_millis(5))?;
    let name = serialport::SerialPort::name(&slave).context("the pseudo-terminal has no name")?;
    if let Some(l) = link {
        let _ = std::fs::remove_file(l);
        std::os::unix::fs::symlink(&name, l).with_context(|| format!("linking {} to {name}", l.display()))?;
    }
    println!("virtual arm on {name}{}", link.map(|l| format!(" (linked as {})", l.display())).unwrap_or_default());
    let mut arm = acquire::VirtualArm::new(ArmCalibration::default_arm(), default_sweep(12.0), Clock::new(), faults);
    let stop = AtomicBool::new(false);
    let t0 = Instant::now();
    // Keep the slave open so the pty stays up while no client is connected.
    let _slave = slave;
    loop {
        let slice = Duration::from_millis(200);
        if let Err(e) = arm.serve_for(&mut master, &stop, slice) {
            bail!("virtual arm: {e}");
        }
        if seconds.is_some_and(|s| t0.elapsed().as_secs_f64() >= s) {
            stop.store(true, Ordering::Relaxed);
            break;
        }
    }
    if let Some(l) = link {
        let _ = std::fs::remove_file(l);
    }
    Ok(())
}
