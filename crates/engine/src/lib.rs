//! The live pipeline: a source opener
//! ([`sources`]), named acquisition threads (frame source, arm reader) feeding bounded
//! channels, a sync thread that gives each frame its pose and gates it, and a worker that
//! reconstructs and renders incrementally through the one [`Incremental`] core and
//! publishes the latest image and metrics, waking the UI through a callback.
//!
//! ```text
//! frame-source --Frame (bounded 64, try_send)-------+
//! arm-reader  --PoseSample (bounded 8192, try_send)-+--> sync --Frame + pose (bounded 256)--> worker
//!        (sync and worker, while recording: records --bounded 512, try_send--> recorder --> .mcap)
//!                                                      (pose at t - latency, gate)          |
//!   UI <-- Output {RGBA image, Metrics, Arc<Frame>} (mutex, replaced per update) <-- on_update()
//!   UI --Command (bounded 64, try_send: refused when full, never blocks)--> worker
//! ```
//!
//! Queue policies: live sources never block (a full queue is counted as overflow, which
//! the sizes make practically impossible since sync only moves data); recorded sources
//! (`FrameSource::can_wait`, a replay at full speed) wait for room instead; sync never drops an
//! accepted frame (if the worker's queue is full it holds frames in its own backlog); the
//! worker takes every waiting frame at once, inserts each into the volume and renders once
//! (a merge), so it falls behind gracefully.
//!
//! Modules: [`types`] (settings, commands, output, errors), `engine` (the threads),
//! `sync`, `worker`, [`overlay`] (histogram and undersampling), [`incremental`] (the core),
//! [`sources`] (opening sim, serial, V4L2 and replay sources), [`recorder`] (the
//! `recorder` thread appending the session to an MCAP file) and [`session`] (reading a
//! session back: replay plans, PLUS export and import; [`session_info`] its report); [`progress_bar`] runs a long
//! offline step with a bar on the terminal and Ctrl-C as its cancel; [`compute_pool`] makes
//! the compute threads' pool, each worker held to one CPU.

pub mod change;
pub mod compute_pool;
mod engine;
pub mod header;
pub mod incremental;
pub mod overlay;
pub mod presets;
pub mod progress_bar;
pub mod recorder;
pub mod replay;
pub mod sequence;
pub mod session;
pub mod session_info;
mod shared;
pub mod slices;
pub mod sources;
pub mod stats;
mod sync;
pub mod types;
pub mod volume_io;
mod worker;

pub use change::{apply, Redraw, Scene, SettingsChange};
pub use engine::{Engine, WaitEnd};
pub use header::{PipelineSettings, SessionHeader};
pub use incremental::{volume_change, volume_view, BatchOutcome, Incremental, UpdateTimings};
pub use slices::{SliceImage, SliceViews};
pub use sources::{IgtlSpec, OpenedSource, SourceError, SourceGuard, SourceOptions, SourceSpec};
pub use types::{
    Command, CommandError, EngineConfig, EngineError, Metrics, Output, Overlay, SendError, Sources, UpdateRecord,
    VolumeSnapshot, WorkerResult, COMMAND_QUEUE, SLICE_RGBA,
};

#[cfg(test)]
mod tests;
