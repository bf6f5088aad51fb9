//! [`Progress`]: how far a long step is (a full render, a reconstruction, hole filling),
//! shared with another thread that shows it (a progress bar) and may cancel the step.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// How far a long step is, for a progress bar on another thread: `done` of `total` units
/// of its current stage, the stage's name, and a cancel flag the step looks at between
/// units. A full render counts ray passes (2 per pixel with a ray; both 0 while shading).
#[derive(Debug, Default)]
pub struct Progress {
    /// Units of the current stage finished.
    pub done: AtomicUsize,
    /// Units of the current stage; 0 until it starts.
    pub total: AtomicUsize,
    stage: Mutex<&'static str>,
    cancelled: Arc<AtomicBool>,
}

impl Progress {
    /// Fraction done, 0..1, or `None` before the stage's units start (while shading).
    pub fn fraction(&self) -> Option<f64> {
        let total = self.total.load(Ordering::Relaxed);
        (total > 0).then(|| (self.done.load(Ordering::Relaxed) as f64 / total as f64).min(1.0))
    }

    /// Starts stage `name` of `total` units, none done.
    pub fn begin(&self, name: &'static str, total: usize) {
        if let Ok(mut s) = self.stage.lock() {
            *s = name;
        }
        self.done.store(0, Ordering::Relaxed);
        self.total.store(total, Ordering::Relaxed);
    }

    /// `n` more units of the stage are done.
    pub fn advance(&self, n: usize) {
        self.done.fetch_add(n, Ordering::Relaxed);
    }

    /// The current stage's name ("" before the first).
    pub fn stage(&self) -> &'static str {
        self.stage.lock().map(|s| *s).unwrap_or("")
    }

    /// Asks the step to stop at its next look (it then returns its cancelled error).
    pub fn cancel(&self) {
        self.cancelled.store(true, Ordering::Relaxed);
    }

    /// True once [`Progress::cancel`] was called (or the flag of
    /// [`Progress::cancel_flag`] set).
    pub fn is_cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }

    /// The cancel flag itself, for what sets it from elsewhere (a signal handler).
    pub fn cancel_flag(&self) -> Arc<AtomicBool> {
        self.cancelled.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_count_from_zero_and_cancel_sticks() {
        let p = Progress::default();
        assert_eq!((p.fraction(), p.stage()), (None, ""));
        p.begin("inserting frames", 4);
        p.advance(1);
        assert_eq!((p.fraction(), p.stage()), (Some(0.25), "inserting frames"));
        p.begin("filling holes", 2);
        assert_eq!((p.fraction(), p.stage()), (Some(0.0), "filling holes"));
        p.advance(5);
        assert_eq!(p.fraction(), Some(1.0), "capped at 1");
        assert!(!p.is_cancelled());
        p.cancel();
        p.begin("next", 1);
        assert!(p.is_cancelled(), "a new stage does not clear a cancel");
    }
}
