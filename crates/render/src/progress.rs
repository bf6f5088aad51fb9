//! [`Progress`]: how far a full render is, shared with another thread (a progress bar).

use std::sync::atomic::{AtomicUsize, Ordering};

/// How far a full render is, for a progress bar on another thread: `done` of `total`
/// ray passes (every pixel is sampled, then composited); both 0 while shading.
#[derive(Debug, Default)]
pub struct Progress {
    /// Ray passes finished.
    pub done: AtomicUsize,
    /// Ray passes of this render (2 per pixel with a ray); 0 until the rays start.
    pub total: AtomicUsize,
}

impl Progress {
    /// Fraction done, 0..1, or `None` before the rays start (while shading).
    pub fn fraction(&self) -> Option<f64> {
        let total = self.total.load(Ordering::Relaxed);
        (total > 0).then(|| (self.done.load(Ordering::Relaxed) as f64 / total as f64).min(1.0))
    }
}
