//! What the engine's threads share: the counters and flags of [`Shared`] (no lock), the
//! output behind its lock, and the frames queued for the worker.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use acquire::Frame;

use crate::recorder::{Item, Tap};
use crate::types::{Metrics, Output};

/// The output behind its lock; a worker that panicked while holding it leaves the last
/// whole output (fields are replaced one by one, each a valid value), so it is taken back.
pub(crate) fn lock(output: &Mutex<Output>) -> MutexGuard<'_, Output> {
    output.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Counters the acquisition threads keep (no lock).
#[derive(Default)]
pub(crate) struct Shared {
    /// The worker's full renders report here.
    pub(crate) progress: Arc<render::Progress>,
    /// Set when new render settings are sent: the worker's full render in flight (a
    /// refinement of a preview) stops and publishes nothing.
    pub(crate) cancel: Arc<AtomicBool>,
    /// Set when the engine is dropped: nothing the worker makes is read any more, so it
    /// neither redoes a cancelled render nor drains the queue; it returns at once.
    pub(crate) abandoned: AtomicBool,
    pub(crate) source_finished: AtomicBool,
    pub(crate) acquired: AtomicU64,
    pub(crate) overflow: AtomicU64,
    pub(crate) accepted: AtomicU64,
    pub(crate) gated: AtomicU64,
    pub(crate) rejected: AtomicU64,
    pub(crate) pose_samples: AtomicU64,
    /// Updates the worker has begun (one more than `Metrics::updates` while one runs).
    pub(crate) updates_begun: AtomicU64,
    /// The recording's tap while one runs (sync and the worker offer it records).
    pub(crate) recorder: Mutex<Option<Tap>>,
    /// The calibration a `SettingsChange::Calibration` set (Image -> Probe, latency s),
    /// for the sync thread, which takes it when `calibration_version` moves.
    pub(crate) calibration: Mutex<Option<(geom::Mat4, f64)>>,
    /// Counts the calibrations set.
    pub(crate) calibration_version: AtomicU64,
}

impl Shared {
    /// Clears the cancel flag before a full render; false when the engine was dropped (the
    /// render is not to start). Abandoning sets its flag before the cancel flag, so either
    /// this sees it, or the cleared flag is set again and the render stops at its first check.
    pub(crate) fn begin_full_render(&self) -> bool {
        self.cancel.store(false, Ordering::SeqCst);
        !self.abandoned.load(Ordering::SeqCst)
    }

    /// Hands the sync thread a new calibration (see [`Shared::calibration`]).
    pub(crate) fn set_calibration(&self, probe_from_image: geom::Mat4, latency_secs: f64) {
        *self.calibration.lock().unwrap_or_else(std::sync::PoisonError::into_inner) =
            Some((probe_from_image, latency_secs));
        self.calibration_version.fetch_add(1, Ordering::SeqCst);
    }

    /// The calibration set after `seen` (a [`Shared::calibration_version`]), if any: the
    /// new version and the calibration.
    pub(crate) fn calibration_since(&self, seen: u64) -> Option<(u64, (geom::Mat4, f64))> {
        let v = self.calibration_version.load(Ordering::SeqCst);
        if v == seen {
            return None;
        }
        let c = (*self.calibration.lock().unwrap_or_else(std::sync::PoisonError::into_inner))?;
        Some((v, c))
    }

    /// True once the engine was dropped (see [`Shared::abandoned`]).
    pub(crate) fn is_abandoned(&self) -> bool {
        self.abandoned.load(Ordering::SeqCst)
    }

    /// Offers the recording a record made by `make` (only called while one runs).
    pub(crate) fn record(&self, make: impl FnOnce() -> Item) {
        let tap = self.recorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(t) = tap.as_ref() {
            t.offer(make());
        }
    }

    /// True while a recording runs.
    pub(crate) fn recording(&self) -> bool {
        self.recorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner).is_some()
    }

    /// Copies the acquisition-side counters into `m` (`bad_pose`: frames the
    /// reconstruction refused, counted as rejected too).
    pub(crate) fn fill(&self, m: &mut Metrics, bad_pose: u64) {
        m.acquired = self.acquired.load(Ordering::Relaxed);
        m.accepted = self.accepted.load(Ordering::Relaxed);
        m.gated = self.gated.load(Ordering::Relaxed);
        m.rejected = self.rejected.load(Ordering::Relaxed) + bad_pose;
        m.overflow = self.overflow.load(Ordering::Relaxed);
        m.pose_samples = self.pose_samples.load(Ordering::Relaxed);
    }
}

/// A frame with its pose (`reference_from_image` is set), waiting for the worker.
pub(crate) struct Queued {
    /// The frame, owned; the worker shares the last inserted one with the UI.
    pub(crate) frame: Frame,
    /// When the frame reached the engine (latency is measured from here).
    pub(crate) arrived_secs: f64,
    /// When its pose was resolved (the tracker had passed its time) and it was accepted.
    pub(crate) resolved_secs: f64,
}
