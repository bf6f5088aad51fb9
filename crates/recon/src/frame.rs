//! A 2-D frame to insert: pixels plus `reference_from_image`, the map from pixel
//! coordinates (i, j, 0) to reference millimetres (ImageToReference with the frame's pixel
//! spacing of 1, as PLUS uses it).

use geom::{Mat4, Quad, Vec3};

use crate::ReconError;

/// Cosine of the angle between image axes above which a pose counts as sheared.
pub const MAX_AXIS_COSINE: f64 = 0.05;

/// One frame, borrowed: the view of an owned frame (a live `acquire::Frame`, a PLUS
/// sequence's pixels) that the reconstruction reads.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a, T> {
    /// Frame number (for errors and the age buffer).
    pub number: u64,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Samples, row after row (pixel (i, j) at `j * width + i`), MF orientation.
    pub pixels: &'a [T],
    /// Pixel (i, j, 0) to reference mm.
    pub reference_from_image: Mat4,
}

impl<T> Frame<'_, T> {
    /// Checks the buffer size and the pose: finite, affine, non-singular, and with image
    /// axes orthogonal within [`MAX_AXIS_COSINE`] (a calibration may scale, not shear).
    pub fn validate(&self) -> Result<(), ReconError> {
        let expected = self.width.saturating_mul(self.height);
        if self.pixels.len() != expected || expected == 0 {
            return Err(ReconError::FrameSize {
                frame: self.number,
                width: self.width,
                height: self.height,
                expected,
                actual: self.pixels.len(),
            });
        }
        let bad = |source| ReconError::BadPose { frame: self.number, source };
        self.reference_from_image.check_affine().map_err(bad)?;
        self.reference_from_image.check_orthogonal_axes(MAX_AXIS_COSINE).map_err(bad)?;
        Ok(())
    }

    /// The rectangle of pixel centres `[x0, x1] x [y0, y1]` in the reference frame.
    pub fn quad(&self, x: [f64; 2], y: [f64; 2]) -> Quad {
        let m = &self.reference_from_image;
        Quad {
            corners: [
                m.transform_point(Vec3::new(x[0], y[0], 0.0)),
                m.transform_point(Vec3::new(x[1], y[0], 0.0)),
                m.transform_point(Vec3::new(x[1], y[1], 0.0)),
                m.transform_point(Vec3::new(x[0], y[1], 0.0)),
            ],
        }
    }

    /// The whole image's rectangle of pixel centres.
    pub fn full_quad(&self) -> Quad {
        self.quad([0.0, self.width as f64 - 1.0], [0.0, self.height as f64 - 1.0])
    }
}
