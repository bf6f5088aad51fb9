//! The one owned frame type of the live pipeline: a source makes it, sync gives it its
//! pose, the worker reconstructs from it (through `recon::Frame`, a borrowed view) and the
//! UI shows the last one — shared by `Arc`, never copied on the way.

use geom::{Mat4, Vec3};

/// One B-mode frame with what is known of it.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Frame number from the source (also in errors, logs and the age buffer).
    pub number: u64,
    /// Capture time, seconds on the session clock.
    pub time_secs: f64,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// 8-bit B-mode samples, row after row (pixel (i, j) at `j * width + i`).
    pub pixels: Vec<u8>,
    /// Pixel (i, j, 0) to reference mm. A recorded source knows it; for a tracked live
    /// source it is `None` until sync has found the pose at the frame's time.
    pub reference_from_image: Option<Mat4>,
}

impl Frame {
    /// The frame's four corners (pixel-centre extremes) in reference mm: top-left,
    /// top-right, bottom-right, bottom-left; `None` while the frame has no pose.
    pub fn corners_mm(&self) -> Option<[Vec3; 4]> {
        let m = self.reference_from_image?;
        let (w, h) = ((self.width.max(1) - 1) as f64, (self.height.max(1) - 1) as f64);
        Some([(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)].map(|(x, y)| m.transform_point(Vec3::new(x, y, 0.0))))
    }
}
