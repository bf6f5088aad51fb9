//! The live pipeline (DESIGN "Threads and data flow"): named acquisition threads (frame
//! source, arm reader) feed bounded channels; a sync thread interpolates each frame's pose
//! and gates it; the worker reconstructs and renders incrementally and publishes the
//! latest image and metrics, waking the UI through a callback.
//!
//! ```text
//! frame-source --RawFrame (bounded 64, try_send)----+
//! arm-reader  --PoseSample (bounded 8192, try_send)-+--> sync --TrackedFrame (bounded 256)--> worker
//!                                                      (pose at t - latency, gate)          |
//!   UI <-- Output {RGBA image, Metrics} (mutex, replaced per update) <-- on_update() <------+
//! ```
//!
//! Queue policies: live sources never block (a full queue is counted as overflow, which
//! the sizes make practically impossible since sync only moves data); recorded sources
//! (`FrameSource::can_wait`, a replay at full speed) wait for room instead; sync never drops an
//! accepted frame (if the worker's queue is full it holds frames in its own backlog); the
//! worker takes every waiting frame at once, inserts each into the volume and renders once
//! (a merge), so it falls behind gracefully.

pub mod glue;
pub mod overlay;
mod pipeline;
pub mod sim;
mod worker;

pub use pipeline::{
    Command, Engine, EngineConfig, EngineError, LiveFrame, Metrics, Output, Overlay, Sources, UpdateRecord,
    VolumeSnapshot, WorkerResult,
};

#[cfg(test)]
mod tests;
