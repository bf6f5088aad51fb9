//! The one source opener: the simulated rig, the tracking arm on a serial port with the
//! simulated scanner, a V4L2 capture device (feature `v4l2`) with the arm, a PLUS
//! sequence replayed with its config, and an OpenIGTLink server (PlusServer, 3D Slicer).
//! Each comes with the grid, reconstruction and gate that suit it, and starts the
//! [`Engine`] on itself. The rig's and the arm's threads live in [`sim`], the
//! OpenIGTLink source's set-up in `igtl`.

mod igtl;
pub mod sim;

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use acquire::{default_sweep, ArmCalibration, Clock, Frame, ReplayControl, ReplaySource, ScannerModel, SimScanner};
use formats::PlusConfig;
use geom::{Aabb, Grid, Mat4, Vec3};
use recon::{Method, MethodKind, ReconParams};
use render::RenderSettings;

use sim::{read_arm_at, Helpers};
pub use sim::{start_sim, ArmSim, SimConfig, SimRig};

use crate::header::{PipelineSettings, SimSweep, SourceInfo};
use crate::{Engine, EngineConfig, EngineError, Sources};

/// Tracker samples the reader can have waiting for sync.
const POSE_QUEUE: usize = 8192;

/// Motion gate of live sources: 0.5 mm or 0.5 degree.
pub const LIVE_GATE: (f64, f64) = (0.5, 0.5);

/// Largest gap between two tracker samples a live frame's pose is interpolated across, s.
pub const POSE_TOLERANCE_SECS: f64 = 0.05;

/// Why a source could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// A pseudo-terminal, serial port or device could not be opened.
    #[error("{what}: {error}")]
    Io {
        /// What was being opened.
        what: String,
        /// Cause (in the message, not a `source()`, so chains do not repeat it).
        error: std::io::Error,
    },
    /// A replay's file could not be read.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// A replay's grid could not be formed.
    #[error(transparent)]
    Plus(#[from] plus::PlusError),
    /// The live grid is unusable (spacing).
    #[error(transparent)]
    Grid(#[from] geom::GridError),
    /// A V4L2 device could not be opened.
    #[cfg(feature = "v4l2")]
    #[error(transparent)]
    V4l2(#[from] acquire::v4l2::V4l2Error),
    /// A session file could not be used.
    #[error(transparent)]
    Session(Box<crate::session::SessionError>),
    /// The source cannot be used as asked.
    #[error("{0}")]
    Unsupported(String),
}

/// True for a session file (`.mcap`), false for a PLUS sequence.
pub fn is_session(path: &std::path::Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> SourceError {
    let what = what.into();
    move |error| SourceError::Io { what, error }
}

/// Where frames come from.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceSpec {
    /// Simulated scanner + virtual arm over a pty.
    Sim,
    /// A tracking arm (real or `echo3d arm-sim --link PATH`) at PATH, with the simulated scanner.
    Serial(PathBuf),
    /// A PLUS sequence replayed with its config, or a recorded session (`.mcap`).
    Replay(PathBuf),
    /// A V4L2 capture device (feature `v4l2`) with the tracking arm at the serial path.
    V4l2 {
        /// The video device.
        device: PathBuf,
        /// The arm's serial port.
        arm: PathBuf,
    },
    /// An OpenIGTLink server (PlusServer, 3D Slicer).
    Igtl(IgtlSpec),
}

/// Which OpenIGTLink server, and what to take from it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IgtlSpec {
    /// `HOST:PORT` (PlusServer's default port is 18944).
    pub address: String,
    /// Take IMAGEs of this device only (any when `None`).
    pub image_device: Option<String>,
    /// Pose frames by this TRANSFORM (e.g. `ProbeToTracker`, chained with the config's
    /// ImageToProbe) instead of the IMAGE's own matrix.
    pub transform: Option<String>,
}

impl SourceSpec {
    /// True for a live source (frames posed by the tracker and motion-gated); false for a
    /// replay, whose frames carry their poses and are all used, as PLUS uses them.
    pub fn is_live(&self) -> bool {
        !matches!(self, SourceSpec::Replay(_))
    }
}

impl FromStr for SourceSpec {
    type Err = String;
    /// Parses `sim`, `serial:PATH`, `replay:FILE`, `v4l2:DEVICE,ARM_PATH`.
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "sim" {
            return Ok(SourceSpec::Sim);
        }
        if let Some(p) = s.strip_prefix("serial:") {
            return Ok(SourceSpec::Serial(PathBuf::from(p)));
        }
        if let Some(p) = s.strip_prefix("replay:") {
            return Ok(SourceSpec::Replay(PathBuf::from(p)));
        }
        if let Some(rest) = s.strip_prefix("v4l2:") {
            let (device, arm) = rest.split_once(',').ok_or("v4l2:DEVICE,ARM_SERIAL_PATH")?;
            return Ok(SourceSpec::V4l2 { device: device.into(), arm: arm.into() });
        }
        if let Some(address) = s.strip_prefix("igtl:") {
            let port_ok = address.rsplit_once(':').is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok());
            if !port_ok {
                return Err(format!("`{s}`: expected igtl:HOST:PORT, e.g. igtl:localhost:18944"));
            }
            return Ok(SourceSpec::Igtl(IgtlSpec {
                address: address.to_string(),
                image_device: None,
                transform: None,
            }));
        }
        Err(format!("`{s}`: expected sim, serial:PATH, replay:FILE, v4l2:DEVICE,ARM_PATH or igtl:HOST:PORT"))
    }
}

impl fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SourceSpec::Sim => write!(f, "sim"),
            SourceSpec::Serial(p) => write!(f, "serial:{}", p.display()),
            SourceSpec::Replay(p) => write!(f, "replay:{}", p.display()),
            SourceSpec::V4l2 { device, arm } => write!(f, "v4l2:{},{}", device.display(), arm.display()),
            SourceSpec::Igtl(spec) => write!(f, "igtl:{}", spec.address),
        }
    }
}

/// How to open a source.
#[derive(Clone, Debug)]
pub struct SourceOptions {
    /// PLUS config (replay: its calibration and reconstruction settings).
    pub config: Option<PathBuf>,
    /// Grid spacing of live sources, mm.
    pub spacing_mm: f64,
    /// Reconstruction method; default: the backward mapping for live sources (it keeps
    /// up with 30 frames/s on 2 cores, the octahedral kernel does not yet), the config's
    /// for a replay.
    pub method: Option<MethodKind>,
    /// Replay as fast as frames are taken instead of at recorded speed.
    pub max_speed: bool,
    /// Replay: deliver the first this many frames at once, then go on at the replay's pace
    /// (a seek on the timeline).
    pub start_at: usize,
    /// OpenIGTLink without a grid in the config: how long opening waits for the first
    /// IMAGE to place the grid (a run bounded shorter waits no longer than its bound).
    pub first_frame_wait: Duration,
}

/// How long opening an OpenIGTLink source waits for its first frame by default.
pub const FIRST_FRAME_WAIT: Duration = Duration::from_secs(10);

impl Default for SourceOptions {
    fn default() -> Self {
        SourceOptions {
            config: None,
            spacing_mm: 1.0,
            method: None,
            max_speed: false,
            start_at: 0,
            first_frame_wait: FIRST_FRAME_WAIT,
        }
    }
}

/// Reconstruction settings for live sources: `method` with its default parameters, the
/// backward mapping when none is asked for.
pub fn live_recon_params(method: Option<MethodKind>, threads: usize) -> ReconParams {
    let method = method.map_or(Method::BACKWARD, |k| k.with_defaults(recon::PlusPaste::default()));
    ReconParams::with_method(method, threads)
}

/// Threads per frame for reconstruction: every core.
fn all_cores() -> usize {
    crate::stats::available_threads()
}

/// What must stay alive while an engine runs on a source (the simulated rig's threads,
/// the serial reader); dropping it stops them.
#[derive(Default)]
pub struct SourceGuard {
    _rig: Option<SimRig>,
    _serial: Option<Helpers>,
    reader: Option<Arc<acquire::ReaderCounters>>,
    igtl: Option<Arc<acquire::igtl::IgtlCounters>>,
    replay: Option<Arc<ReplayControl>>,
    scanner: Option<Arc<acquire::FormationCost>>,
    notice: Option<String>,
    rulers: Vec<formats::markups::Ruler>,
}

impl SourceGuard {
    /// The tracking arm reader's counters, for a tracked source (sim, serial, V4L2).
    pub fn reader(&self) -> Option<&acquire::ReaderCounters> {
        self.reader.as_deref()
    }

    /// The OpenIGTLink client's counters, for an OpenIGTLink source.
    pub fn igtl(&self) -> Option<&acquire::igtl::IgtlCounters> {
        self.igtl.as_deref()
    }

    /// What forming the simulated images costs, for a simulated scanner (sim, serial).
    pub fn scanner(&self) -> Option<&acquire::FormationCost> {
        self.scanner.as_deref()
    }

    /// A replay's timeline (pause, speed, position), for a replayed sequence or session.
    pub fn replay(&self) -> Option<&ReplayControl> {
        self.replay.as_deref()
    }

    /// The distance measurements a replayed session ended with (empty for other sources).
    pub fn rulers(&self) -> &[formats::markups::Ruler] {
        &self.rulers
    }

    /// What the user should be told about the source once (a session recovered from a
    /// truncated file, and what it lost).
    pub fn notice(&self) -> Option<&str> {
        self.notice.as_deref()
    }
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
    /// Motion gate (mm, degrees); `None` for a replay: every frame with a pose is used.
    pub gate: Option<(f64, f64)>,
    /// The clock the source stamps frames with (the engine measures latency on it).
    pub clock: Clock,
    /// Keeps the source's helper threads running.
    pub guard: SourceGuard,
    /// What a session header says of the source.
    pub source: SourceInfo,
    /// Record the session to this new file from the first frame (set before `start`).
    pub record: Option<(PathBuf, formats::session::SessionCompression)>,
    /// Cutaways, highlights and polygons drawn with the volume from the start.
    pub geometry: render::geometry::Geometry,
}

impl OpenedSource {
    /// The engine settings for this source rendered with `render`.
    pub fn engine_config(&self, render: RenderSettings) -> EngineConfig {
        // The gate's thresholds are strict, so a negative one passes even a repeated pose.
        let (gate_mm, gate_deg) = self.gate.unwrap_or((-1.0, -1.0));
        EngineConfig {
            settings: PipelineSettings {
                grid: self.grid,
                recon: self.recon,
                render,
                probe_from_image: self.probe_from_image,
                reference_from_tracker: Mat4::IDENTITY,
                latency_secs: 0.0,
                pose_tolerance_secs: POSE_TOLERANCE_SECS,
                gate_mm,
                gate_deg,
                geometry: self.geometry.clone(),
            },
            worker_delay: Duration::ZERO,
            source: self.source.clone(),
            record: self.record.clone(),
        }
    }

    /// Starts the engine on this source; `on_update` is called after every new image.
    /// Keep the guard as long as the engine runs.
    pub fn start(
        self,
        render: RenderSettings,
        on_update: Box<dyn Fn() + Send>,
    ) -> Result<(Engine, SourceGuard), EngineError> {
        let config = self.engine_config(render);
        Ok((Engine::start(config, self.sources, self.clock, on_update)?, self.guard))
    }
}

/// Opens `spec` with `options` on a new clock.
pub fn open(spec: &SourceSpec, options: &SourceOptions) -> Result<OpenedSource, SourceError> {
    let clock = Clock::new();
    let threads = all_cores();
    match spec {
        SourceSpec::Sim | SourceSpec::Serial(_) | SourceSpec::V4l2 { .. } => open_arm_tracked(spec, options, clock),
        SourceSpec::Igtl(igtl_spec) => {
            let o = igtl::open(igtl_spec, options, clock)?;
            let source = SourceInfo { name: format!("igtl:{}", igtl_spec.address), ..Default::default() };
            let guard = SourceGuard { igtl: Some(o.counters), ..Default::default() };
            let recon = live_recon_params(options.method, threads);
            Ok(OpenedSource {
                probe_from_image: o.probe_from_image,
                gate: Some(LIVE_GATE),
                ..OpenedSource::new(o.sources, o.grid, recon, clock, guard, source)
            })
        }
        SourceSpec::Replay(file) if is_session(file) => open_session_replay(spec, file, options, clock),
        SourceSpec::Replay(file) => open_sequence_replay(spec, file, options, clock),
    }
}

impl OpenedSource {
    /// A source with these parts; no ImageToProbe (identity), no motion gate, no
    /// recording, no objects.
    fn new(
        sources: Sources,
        grid: Grid,
        recon: ReconParams,
        clock: Clock,
        guard: SourceGuard,
        source: SourceInfo,
    ) -> Self {
        OpenedSource {
            sources,
            grid,
            recon,
            probe_from_image: Mat4::IDENTITY,
            gate: None,
            clock,
            guard,
            source,
            record: None,
            geometry: Default::default(),
        }
    }
}

/// The sources the tracking arm poses (the simulated rig, the arm on a serial port with
/// the simulated scanner, a V4L2 device with the arm), on the live grid.
fn open_arm_tracked(spec: &SourceSpec, options: &SourceOptions, clock: Clock) -> Result<OpenedSource, SourceError> {
    let cal = ArmCalibration::default_arm();
    let scanner = ScannerModel::default();
    // The grid first: a bad spacing is refused before any thread or port is opened.
    let g = live_grid(&cal, &scanner, options.spacing_mm)
        .map_err(|e| SourceError::Unsupported(format!("--spacing {} mm: {e}", options.spacing_mm)))?;
    geom::check_budget(
        format!("--spacing {} mm ({:?} voxels)", options.spacing_mm, g.dims),
        g.voxel_count() as u64 * 15,
    )
    .map_err(|e| SourceError::Unsupported(e.to_string()))?;
    let source = SourceInfo {
        name: spec.to_string(),
        arm_calibration: Some(cal.clone()),
        plus_config_xml: None,
        sim_sweep: None,
    };
    let live = |sources: Sources, guard: SourceGuard, source: SourceInfo| OpenedSource {
        probe_from_image: cal.probe_from_image(),
        gate: Some(LIVE_GATE),
        ..OpenedSource::new(sources, g, live_recon_params(options.method, all_cores()), clock, guard, source)
    };
    match spec {
        SourceSpec::Serial(path) => {
            let (poses, serial, reader) = read_arm_at(path, &cal, clock)?;
            let frames =
                SimScanner::new(acquire::scanner::live_scene(), cal.clone(), default_sweep(12.0), clock, scanner);
            let scanner = Some(frames.cost.clone());
            let guard = SourceGuard { _serial: Some(serial), reader: Some(reader), scanner, ..Default::default() };
            Ok(live(Sources { frames: Box::new(frames), poses: Some(poses) }, guard, source))
        }
        SourceSpec::V4l2 { device, arm } => {
            #[cfg(feature = "v4l2")]
            {
                let (poses, serial, reader) = read_arm_at(arm, &cal, clock)?;
                let frames = acquire::v4l2::V4l2Source::open(&device.to_string_lossy(), 640, 480, clock)?;
                let guard = SourceGuard { _serial: Some(serial), reader: Some(reader), ..Default::default() };
                Ok(live(Sources { frames: Box::new(frames), poses: Some(poses) }, guard, source))
            }
            #[cfg(not(feature = "v4l2"))]
            {
                let _ = (device, arm, live, source);
                Err(SourceError::Unsupported(
                    "this build has no V4L2 support: build with `--features v4l2` (needs libclang)".into(),
                ))
            }
        }
        _ => {
            let config = SimConfig::default();
            let (sources, rig) = start_sim(&cal, &config, clock)?;
            let reader = Some(rig.reader.clone());
            let scanner = Some(rig.scanner.clone());
            let sweep = SimSweep { period_secs: config.sweep_period_secs, start_secs: rig.sweep_start_secs };
            let guard = SourceGuard { _rig: Some(rig), reader, scanner, ..Default::default() };
            Ok(live(sources, guard, SourceInfo { sim_sweep: Some(sweep), ..source }))
        }
    }
}

/// A recorded session replayed (its grid, reconstruction and poses as recorded; a
/// notice when it was recovered or holds no frame to replay).
fn open_session_replay(
    spec: &SourceSpec,
    file: &std::path::Path,
    options: &SourceOptions,
    clock: Clock,
) -> Result<OpenedSource, SourceError> {
    let threads = all_cores();
    let s = crate::session::open_session(file).map_err(|e| SourceError::Session(Box::new(e)))?;
    let frames = s.replay_frames();
    let recovered = s.session.recovery.is_partial().then(|| {
        format!("recovered {}", s.session.recovery.describe(s.session.frames.len(), s.session.duration_secs()))
    });
    // A session of gated or unposed frames only opens, but says why nothing comes.
    let empty = frames.is_empty().then(|| {
        format!(
            "no accepted frame to replay (of {} recorded, none was posed and past the motion gate)",
            s.session.frames.len()
        )
    });
    let notice = match (recovered, empty) {
        (None, None) => None,
        (a, b) => Some(format!("{}: {}", file.display(), a.into_iter().chain(b).collect::<Vec<_>>().join("; "))),
    };
    if let Some(n) = &notice {
        tracing::warn!("{n}");
    }
    let source = replay_source(frames, clock, options);
    let guard = SourceGuard { replay: Some(source.control()), notice, rulers: s.rulers(), ..Default::default() };
    let recon = match options.method {
        Some(k) => live_recon_params(Some(k), threads),
        None => s.recon_params(threads),
    };
    let info = SourceInfo { name: spec.to_string(), ..s.header.source.clone() };
    let sources = Sources { frames: Box::new(source), poses: None };
    Ok(OpenedSource::new(sources, s.header.settings.grid, recon, clock, guard, info))
}

/// A PLUS sequence replayed with its config (PLUS's poses and grid).
fn open_sequence_replay(
    spec: &SourceSpec,
    file: &std::path::Path,
    options: &SourceOptions,
    clock: Clock,
) -> Result<OpenedSource, SourceError> {
    let cfg_path = options.config.as_deref().ok_or_else(|| {
        SourceError::Unsupported("replay:FILE needs --config CFG.xml (the ImageToProbe calibration)".into())
    })?;
    let config = PlusConfig::read(cfg_path)?;
    let seq = formats::read_sequence(file)?;
    if seq.element != formats::ElementType::U8 || seq.channels != 1 {
        return Err(SourceError::Unsupported(format!(
            "{}: only 8-bit single-channel frames are replayed",
            file.display()
        )));
    }
    let (frames, grid) = crate::sequence::replay_frames(&config, &seq)?;
    let source = replay_source(frames, clock, options);
    let guard = SourceGuard { replay: Some(source.control()), ..Default::default() };
    let info = SourceInfo {
        name: spec.to_string(),
        arm_calibration: None,
        plus_config_xml: formats::read_text(cfg_path).ok(),
        sim_sweep: None,
    };
    let recon = plus::recon_params(&config, options.method, all_cores());
    let sources = Sources { frames: Box::new(source), poses: None };
    Ok(OpenedSource::new(sources, grid, recon, clock, guard, info))
}

/// A replay source at the options' pace (recorded speed, or as fast as taken), starting
/// at their seek position.
fn replay_source(frames: Vec<Frame>, clock: Clock, options: &SourceOptions) -> ReplaySource {
    let speed = if options.max_speed { 0.0 } else { 1.0 };
    ReplaySource::starting_at(frames, clock, speed, options.start_at)
}

/// The grid of live sources: the sweep's box at `spacing_mm`.
pub fn live_grid(cal: &ArmCalibration, scanner: &ScannerModel, spacing_mm: f64) -> Result<Grid, geom::GridError> {
    Grid::covering(&sweep_bounds(cal, scanner), spacing_mm)
}

/// The serial ports the system lists (for a port picker).
pub fn serial_ports() -> Result<Vec<String>, SourceError> {
    let ports = serialport::available_ports()
        .map_err(|e| SourceError::Io { what: "listing serial ports".into(), error: e.into() })?;
    Ok(ports.into_iter().map(|p| p.port_name).collect())
}

/// The region the default sweep images (tracker frame), for the reconstruction grid.
pub fn sweep_bounds(cal: &ArmCalibration, scanner: &ScannerModel) -> Aabb {
    let half_w = cal.image.width as f64 * cal.image.pixel_mm[0] * 0.5;
    let depth = cal.image.depth_offset_mm + scanner.height as f64 * cal.image.pixel_mm[1];
    Aabb {
        min: Vec3::new(300.0 - half_w, 5.0, cal.plane_height_mm - depth),
        max: Vec3::new(300.0 + half_w, 195.0, cal.plane_height_mm - cal.image.depth_offset_mm),
    }
}
