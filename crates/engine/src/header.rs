//! The session vocabulary: what a session's header says of the run (the source, the
//! settings in effect when recording began). Written by the recorder, read by
//! [`session`](crate::session); the changes after the header are
//! [`SettingsChange`](crate::change::SettingsChange)s.

use acquire::ArmCalibration;
use geom::{Grid, Mat4};
use recon::ReconParams;
use render::RenderSettings;
use serde::{Deserialize, Serialize};

/// Where a source's frames come from, for the session header.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SourceInfo {
    /// The source as the command line names it (`sim`, `serial:PATH`, ...).
    pub name: String,
    /// The tracking arm's calibration, for arm-tracked sources.
    pub arm_calibration: Option<ArmCalibration>,
    /// The PLUS config a replayed or imported sequence came with (its XML text).
    pub plus_config_xml: Option<String>,
    /// The simulated rig's ground truth: the default sweep of this period started at this
    /// session-clock time, imaged by the default scanner (so every frame can be formed
    /// again from its time).
    #[serde(default)]
    pub sim_sweep: Option<SimSweep>,
}

/// The simulated rig's trajectory: `acquire::default_sweep(period_secs)(t - start_secs)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimSweep {
    /// Seconds per back-and-forth sweep.
    pub period_secs: f64,
    /// Session-clock time the sweep started.
    pub start_secs: f64,
}

/// The first record of a session: every setting in effect when recording began.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionHeader {
    /// The session format (written by `formats::session`).
    #[serde(default)]
    pub format_version: u32,
    /// Where the frames came from.
    pub source: SourceInfo,
    /// Wall-clock time recording began, seconds since 1970.
    pub created_unix_secs: f64,
    /// Session clock time recording began, seconds (frame and tracker times are on it).
    pub started_secs: f64,
    /// Frames already in the volume when recording began (0: the recording holds every
    /// frame of the volume, and replay reproduces it).
    pub inserted_before: u64,
    /// The pipeline's settings when recording began.
    #[serde(flatten)]
    pub settings: PipelineSettings,
}

/// The settings a run's pipeline works with: what the engine starts with
/// ([`EngineConfig::settings`](crate::EngineConfig::settings)) and what a session's header
/// records of the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PipelineSettings {
    /// Reconstruction grid.
    pub grid: Grid,
    /// Reconstruction settings.
    pub recon: ReconParams,
    /// Render settings.
    pub render: RenderSettings,
    /// ImageToProbe (the probe calibration).
    pub probe_from_image: Mat4,
    /// ReferenceFromTracker.
    pub reference_from_tracker: Mat4,
    /// Frame timestamps lag the tracker's by this much, seconds.
    pub latency_secs: f64,
    /// Largest tracker gap a pose is interpolated across, seconds.
    pub pose_tolerance_secs: f64,
    /// Motion gate, mm (negative: off).
    pub gate_mm: f64,
    /// Motion gate, degrees (negative: off).
    pub gate_deg: f64,
    /// Cutaways, highlights and polygons drawn when recording began (none in older files).
    #[serde(default)]
    pub geometry: render::geometry::Geometry,
}
