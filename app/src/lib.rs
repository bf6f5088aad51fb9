//! The `echo3d` application: command-line subcommands over the library crates. The binary
//! (`main.rs`) only parses arguments, installs logging and calls [`run`].

pub mod gui;
pub mod live;
pub mod render_cmd;
pub mod session_cmd;

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use engine::SourceSpec;
use formats::session::SessionCompression;
use recon::MethodKind;

/// echo3d: live 3D freehand ultrasound.
#[derive(Debug, Parser)]
#[command(name = "echo3d", version, about)]
pub struct Cli {
    /// The subcommand; none starts the GUI.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The live GUI on the simulated scanner and virtual arm (the default).
    Gui {
        /// Where the frames come from.
        #[command(flatten)]
        from: SourceArgs,
        /// Save the window as PNG after `--after-frames` slices, then exit.
        #[arg(long)]
        screenshot: Option<PathBuf>,
        /// Slices to wait for before the screenshot or the latency report.
        #[arg(long, default_value_t = 30)]
        after_frames: u64,
        /// After `--after-frames` slices, print the live latency with the window open (p50,
        /// p99 of the last 256 frames; window frames drawn; image pixels uploaded) as one
        /// JSON line, then exit.
        #[arg(long)]
        latency_json: bool,
        /// Record the session to this new file (.mcap) from the first frame.
        #[arg(long)]
        record: Option<PathBuf>,
        /// The views: the 3-D view alone, 2 x 2 with three slice views, or 1 + 3.
        #[arg(long, value_enum, default_value = "3d")]
        layout: gui::slices::Layout,
        /// Render the 3-D view at --width x --height, not at the view's own pixel size.
        #[arg(long)]
        fixed_size: bool,
        /// Camera and renderer settings.
        #[command(flatten)]
        view: render_cmd::ViewArgs,
    },
    /// Reconstruct a PLUS sequence into a volume (.mha / .nrrd).
    Reconstruct {
        /// PLUS configuration XML with a VolumeReconstruction element.
        #[arg(long)]
        config: PathBuf,
        /// A calibration whose transforms replace the config's (`calibrate spatial --out`).
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Tracked frames (.igs.mha or .igs.nrrd).
        #[arg(long)]
        seq: PathBuf,
        /// Output volume (.mha, .mhd or .nrrd).
        #[arg(long)]
        out: PathBuf,
        /// Method (nn, linear, octahedral, backward); default: the config's (PLUS's paste).
        #[arg(long)]
        method: Option<MethodKind>,
        /// Threads per frame (0 = all cores). Results do not depend on it.
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Print one JSON line with counts, grid and timings.
        #[arg(long)]
        json: bool,
    },
    /// Render a volume to PNG.
    Render {
        /// The volume (.mha, .mhd, .nrrd).
        #[arg(long)]
        volume: PathBuf,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
        /// Camera and renderer settings.
        #[command(flatten)]
        view: render_cmd::ViewArgs,
        /// Render this many times and report min/median (1..10000).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=10_000))]
        repeat: u32,
        /// Print one JSON line.
        #[arg(long)]
        json: bool,
    },
    /// A plane through a volume (.mha / .nrrd) to PNG (windowed) or MetaImage (its values).
    Slice(SliceArgs),
    /// Replay a PLUS sequence or a recorded session through the incremental pipeline
    /// (reconstruct + render).
    Replay(ReplayArgs),
    /// The live pipeline without a window.
    Acquire(AcquireArgs),
    /// Convert between a session (.mcap) and a PLUS sequence (.igs.mha / .igs.nrrd).
    Export {
        /// A session or a PLUS sequence.
        input: PathBuf,
        /// The output: a PLUS sequence (from a session) or a session.
        #[arg(long)]
        to: PathBuf,
        /// PLUS config: written with an exported sequence; read for an imported one.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Chunk compression of a session written: zstd or none.
        #[arg(long, default_value = "zstd")]
        compression: SessionCompression,
    },
    /// Recorded sessions.
    Session {
        /// What to do.
        #[command(subcommand)]
        command: SessionCommand,
    },
    /// Calibrate the rig: `temporal` (the tracker's lag), `segment` (N-wires), `spatial`.
    Calibrate {
        /// Which calibration.
        #[command(subcommand)]
        command: CalibrateCommand,
    },
    /// A virtual tracking arm serving the board protocol on a pseudo-terminal.
    ArmSim {
        /// Make this path a link to the pseudo-terminal.
        #[arg(long)]
        link: Option<PathBuf>,
        /// Stop after this many seconds (default: run until interrupted).
        #[arg(long, value_parser = parse_seconds)]
        seconds: Option<f64>,
        /// Inject this many garbage bytes before every reply (at most 65536).
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=65_536))]
        garbage: u32,
        /// Corrupt the checksum of every N-th sample.
        #[arg(long, default_value_t = 0)]
        bad_checksum_every: u64,
        /// Leave every N-th poll unanswered.
        #[arg(long, default_value_t = 0)]
        drop_every: u64,
    },
    /// Benchmarks: `recon`, `table1`, `w2`, `full-render`, `view-change`, `igtl`, `record`,
    /// `tradeoff`, `spans`, `slices`.
    Bench {
        /// Which benchmark.
        name: String,
        /// Print JSON lines.
        #[arg(long)]
        json: bool,
        /// Minimum seconds per case, 0..3600 (`record`: seconds per run, at least 5).
        #[arg(long, default_value_t = 1.0, value_parser = parse_min_secs)]
        min_secs: f64,
        /// Run only the cases whose name contains this (recon: "SET METHOD", e.g. "w2 backward";
        /// table1: the configuration; w2: "hrc" or "lrc"; full-render:
        /// "SCENE SIZE MODE SHADING STEP PATH", e.g. "speckle 512 over value 0.5"; view-change:
        /// "SCENE SIZE STEP SHADING").
        #[arg(long)]
        only: Option<String>,
        /// `tradeoff`: also write one plot per knob (error against time, Pareto front
        /// marked) into this folder.
        #[arg(long)]
        plots: Option<PathBuf>,
    },
}

/// `echo3d session ...`.
#[derive(Debug, Subcommand)]
pub enum SessionCommand {
    /// Duration, frames, tracker samples, settings, gaps, and what a recovery lost.
    Info {
        /// The session (.mcap).
        file: PathBuf,
        /// One JSON line.
        #[arg(long)]
        json: bool,
    },
}

/// `echo3d calibrate ...`.
#[derive(Debug, Subcommand)]
pub enum CalibrateCommand {
    /// The tracker's lag from a sweep up and down over a flat reflector (PLUS's sign).
    Temporal {
        /// The images: a PLUS video buffer (.igs.mha).
        #[arg(long, requires = "tracker", required_unless_present = "session")]
        video: Option<PathBuf>,
        /// The poses: a PLUS tracker buffer (.igs.mha; ProbeToTracker, ReferenceToTracker).
        #[arg(long, requires = "video")]
        tracker: Option<PathBuf>,
        /// Or both from a recorded session (.mcap): its frames and tracker samples.
        #[arg(long, conflicts_with_all = ["video", "tracker"])]
        session: Option<PathBuf>,
        /// A PLUS config whose vtkTemporalCalibrationAlgo clip rectangle to use.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where the reflector is looked for: X,Y,W,H pixels (default: the config's, or all).
        #[arg(long)]
        clip: Option<calib::line::ClipRect>,
        /// Largest lag tried either way, seconds.
        #[arg(long, default_value_t = 0.5, value_parser = parse_seconds)]
        max_lag: f64,
        /// One JSON line.
        #[arg(long)]
        json: bool,
    },
    /// The N-wire points of each frame of a sequence, with a status per frame.
    Segment {
        /// The phantom images (.igs.mha).
        #[arg(long)]
        seq: PathBuf,
        /// The PLUS config with the Segmentation parameters and the phantom.
        #[arg(long)]
        config: PathBuf,
        /// One JSON line.
        #[arg(long)]
        json: bool,
    },
    /// Image -> Probe from N-wire phantom points and poses (PLUS's probe calibration).
    Spatial {
        /// The PLUS config of the phantom (its PhantomDefinition and PhantomToReference).
        #[arg(long)]
        config: PathBuf,
        /// The points and poses: a PLUS calibration results file, or a sweep to segment (--seq).
        #[arg(long, alias = "seq")]
        points: PathBuf,
        /// Write the result as a PLUS config fragment (a Transform element From="Image" To="Probe").
        #[arg(long)]
        out: Option<PathBuf>,
        /// One JSON line.
        #[arg(long)]
        json: bool,
    },
}

/// `--seconds`: a finite, positive duration of at most a year.
fn parse_seconds(s: &str) -> Result<f64, String> {
    parse_secs(s, f64::MIN_POSITIVE, 365.0 * 24.0 * 3600.0)
}

/// `bench --min-secs`: finite, 0 to an hour per case.
fn parse_min_secs(s: &str) -> Result<f64, String> {
    parse_secs(s, 0.0, 3600.0)
}

fn parse_secs(s: &str, lo: f64, hi: f64) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|_| format!("`{s}` is not a number of seconds"))?;
    let ok = v.is_finite() && (lo..=hi).contains(&v);
    ok.then_some(v)
        .ok_or_else(|| format!("`{s}`: seconds must be finite, {} to {hi}", if lo > 0.0 { "above 0" } else { "0" }))
}

/// The source flags of `gui` and `acquire`.
#[derive(Clone, Debug, clap::Args)]
pub struct SourceArgs {
    /// Frame source: sim | serial:PATH (the tracking arm, with the simulated scanner) |
    /// replay:FILE (a PLUS sequence, with --config; or a session, .mcap) |
    /// v4l2:DEVICE,ARM_PATH | igtl:HOST:PORT (OpenIGTLink).
    #[arg(long, default_value_t = SourceSpec::Sim)]
    pub source: SourceSpec,
    /// PLUS config (for replay:FILE; for igtl: ImageToProbe and the live grid).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// OpenIGTLink: take IMAGE messages of this device only (default: any).
    #[arg(long)]
    pub image_device: Option<String>,
    /// OpenIGTLink: pose frames by this TRANSFORM device (e.g. ProbeToTracker, matched by
    /// time stamp and chained with the --config's ImageToProbe) instead of the IMAGE's own
    /// matrix.
    #[arg(long)]
    pub transform: Option<String>,
}

impl SourceArgs {
    /// The source, with the OpenIGTLink devices when it is an OpenIGTLink source.
    pub fn spec(&self) -> anyhow::Result<SourceSpec> {
        match self.source.clone() {
            SourceSpec::Igtl(mut spec) => {
                spec.image_device = self.image_device.clone();
                spec.transform = self.transform.clone();
                Ok(SourceSpec::Igtl(spec))
            }
            _ if self.image_device.is_some() || self.transform.is_some() => {
                anyhow::bail!("--image-device and --transform are for --source igtl:HOST:PORT")
            }
            other => Ok(other),
        }
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        None => {
            let start = gui::StartOptions { use_stored: true, ..gui::StartOptions::sim(&render::ViewSpec::default()) };
            gui::run(start, None, None)
        }
        Some(Command::Gui { from, screenshot, after_frames, latency_json, record, layout, fixed_size, view }) => {
            let (source, config) = (from.spec()?, from.config);
            let session = matches!(&source, SourceSpec::Replay(p) if engine::sources::is_session(p));
            if !source.is_live() && !session && config.is_none() {
                anyhow::bail!("gui --source replay:FILE needs --config CFG.xml (the PLUS calibration)");
            }
            if let Some(r) = &record {
                formats::check_output(r)?;
            }
            let start = gui::StartOptions {
                source,
                config,
                view: view.spec()?,
                objects: view.geometry()?,
                use_stored: false,
                record,
                layout: Some((layout, !fixed_size)),
            };
            gui::run(
                start,
                screenshot.map(|p| gui::Screenshot::new(p, after_frames)),
                latency_json.then(|| gui::LatencyReport::new(after_frames)),
            )
        }
        Some(Command::Reconstruct { config, calibration, seq, out, method, threads, json }) => {
            let threads = if threads == 0 { engine::stats::available_threads() } else { threads };
            let report = engine::progress_bar::run_with_progress_bar(|p| {
                plus::reconstruct_files(&config, calibration.as_deref(), &seq, &out, method, threads, Some(p))
            })??;
            if json {
                println!("{}", report.to_json());
            } else {
                for w in &report.warnings {
                    eprintln!("warning: {w}");
                }
                println!("{}", report.summary(&out));
            }
            Ok(())
        }
        Some(Command::Render { volume, out, view, repeat, json }) => {
            render_cmd::render_file(&volume, &out, &view, repeat as usize, json)
        }
        Some(Command::Replay(a)) => render_cmd::replay(&a),
        Some(Command::Slice(a)) => render_cmd::slice(&a),
        Some(Command::Acquire(a)) => live::acquire(&a),
        Some(Command::Export { input, to, config, compression }) => {
            session_cmd::export(&input, &to, config.as_deref(), compression)
        }
        Some(Command::Session { command: SessionCommand::Info { file, json } }) => session_cmd::info(&file, json),
        Some(Command::ArmSim { link, seconds, garbage, bad_checksum_every, drop_every }) => live::arm_sim(
            link.as_deref(),
            seconds,
            acquire::Faults { garbage_bytes_per_reply: garbage as usize, bad_checksum_every, drop_every },
        ),
        Some(Command::Calibrate { command }) => {
            let ((v, text), json) = match command {
                CalibrateCommand::Temporal { video, tracker, session, config, clip, max_lag, json } => {
                    let source = calib::files::TemporalSource::of(session, video, tracker);
                    (calib::files::temporal_command(&source, config.as_deref(), clip, max_lag)?, json)
                }
                CalibrateCommand::Segment { seq, config, json } => {
                    (calib::files::segment_command(&seq, &config)?, json)
                }
                CalibrateCommand::Spatial { config, points, out, json } => {
                    (calib::files::spatial_command(&config, &points, out.as_deref())?, json)
                }
            };
            println!("{}", if json { v.to_string() } else { text });
            Ok(())
        }
        Some(Command::Bench { name, json, min_secs, only, plots }) => {
            bench::run(&name, &bench::Options { json, min_secs, only, plots })
        }
    }
}

/// `echo3d replay`: a PLUS sequence or a session through the incremental pipeline.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The sequence (.igs.mha, .igs.nrrd, with --config) or a session (.mcap).
    pub seq: PathBuf,
    /// The PLUS config (for a sequence).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Session: render with the camera/TF flags instead of the recorded settings.
    #[arg(long)]
    pub own_view: bool,
    /// Session: recorded speed times this (0 = as fast as possible).
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// Session: start at this frame number (everything before is merged into one update).
    #[arg(long)]
    pub from_frame: Option<u64>,
    /// Session: start this many seconds into the recording.
    #[arg(long, value_parser = parse_seconds)]
    pub from_secs: Option<f64>,
    /// Reconstruction method (nn, linear, octahedral, backward; default: the config's).
    #[arg(long)]
    pub method: Option<MethodKind>,
    /// Write images here.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Write every N-th image (and always the last), N >= 1.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub every: u32,
    /// Write the final volume here.
    #[arg(long)]
    pub out_volume: Option<PathBuf>,
    /// Camera and renderer settings.
    #[command(flatten)]
    pub view: render_cmd::ViewArgs,
    /// One JSON line per slice and a summary line.
    #[arg(long)]
    pub json: bool,
}

/// `echo3d acquire`: the live pipeline without a window.
#[derive(Debug, clap::Args)]
pub struct AcquireArgs {
    /// Where the frames come from.
    #[command(flatten)]
    pub from: SourceArgs,
    /// Stop after this many inserted frames.
    #[arg(long)]
    pub frames: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_parser = parse_seconds)]
    pub seconds: Option<f64>,
    /// Reconstruction method (nn, linear, octahedral, backward; default: backward for
    /// live sources, the config's for a replay).
    #[arg(long)]
    pub method: Option<MethodKind>,
    /// Grid spacing for live sources, mm.
    #[arg(long, default_value_t = 1.0)]
    pub spacing: f64,
    /// Replay as fast as possible instead of at recorded speed.
    #[arg(long)]
    pub max_speed: bool,
    /// Keep the undersampling overlay up to date (its cost is `refresh_ms`).
    #[arg(long)]
    pub overlay: bool,
    /// Draw the probe's current slice as a translucent polygon at its depth (as the
    /// GUI's "slice at depth"; its cost is in the clip and composite stages).
    #[arg(long)]
    pub slice_at_depth: bool,
    /// Keep the grid's axial, coronal and sagittal slices through its middle up to date
    /// after every frame, as the GUI's slice views (their cost is within the latency).
    #[arg(long)]
    pub slices: bool,
    /// Record the session to this new file (.mcap) from the first frame.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Chunk compression of the recording: zstd or none.
    #[arg(long, default_value = "zstd")]
    pub record_compression: SessionCompression,
    /// Write the final volume here (.mha, .nrrd).
    #[arg(long)]
    pub out_volume: Option<PathBuf>,
    /// Camera and renderer settings.
    #[command(flatten)]
    pub view: render_cmd::ViewArgs,
    /// One JSON line per update and a summary line.
    #[arg(long)]
    pub json: bool,
}

/// `echo3d slice`: a plane through a volume.
#[derive(Debug, clap::Args)]
pub struct SliceArgs {
    /// The volume (.mha, .mhd, .nrrd).
    #[arg(long)]
    pub volume: PathBuf,
    /// The output: .png (windowed grey; unreached pixels dark purple) or .mha (the values,
    /// one voxel thick, placed in the volume's frame).
    #[arg(long)]
    pub out: PathBuf,
    /// axial | coronal | sagittal (the grid's k, j, i planes, with --at), or
    /// origin:X,Y,Z:u:UX,UY,UZ:v:VX,VY,VZ (origin at the image's centre, u along its rows,
    /// v down its columns; with --size and --spacing).
    #[arg(long)]
    pub plane: String,
    /// The plane's coordinate along its axis, mm (reference frame; default: the middle).
    #[arg(long)]
    pub at: Option<f64>,
    /// W,H pixels of an oblique plane.
    #[arg(long, default_value = "256,256")]
    pub size: String,
    /// Pixel spacing of an oblique plane, mm.
    #[arg(long, default_value_t = 0.5)]
    pub spacing: f64,
    /// nearest or linear.
    #[arg(long, default_value = "linear")]
    pub interp: render::reslice::Interpolation,
    /// A thick slab of this many mm (centred on the plane).
    #[arg(long)]
    pub slab: Option<f64>,
    /// How the slab's samples combine: mip or mean.
    #[arg(long, default_value = "mip")]
    pub slab_mode: render::reslice::SlabMode,
    /// PNG window width (default: the reached values' range).
    #[arg(long)]
    pub window: Option<f64>,
    /// PNG window centre (default: the middle of that range).
    #[arg(long)]
    pub level: Option<f64>,
    /// Print one JSON line.
    #[arg(long)]
    pub json: bool,
}
