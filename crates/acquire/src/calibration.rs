//! Arm calibration (assets/arm/default.json, docs/protocol.md): per-channel gain and offset
//! turn 12-bit counts into joint angles; the planar arm's kinematics (shoulder and elbow
//! links, wrist rotation) give the probe's x, y and heading; the probe hangs from the wrist
//! with its image plane vertical. `tracker_from_probe` is ProbeToTracker; the image's
//! pixel-to-probe map (`probe_from_image`) is the scanner's calibration.

use geom::{Mat4, Vec3};
use serde::{Deserialize, Serialize};

/// One potentiometer: angle_rad = gain_rad_per_count * counts + offset_rad.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChannelCalibration {
    /// Radians per count.
    pub gain_rad_per_count: f64,
    /// Radians at count 0.
    pub offset_rad: f64,
}

/// Where the image sits on the probe: pixel (i, j) is at lateral
/// `(i - width/2) * pixel_mm[0] + lateral_offset_mm` and depth
/// `j * pixel_mm[1] + depth_offset_mm` below the wrist.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageMount {
    /// Pixel size (lateral, axial), mm.
    pub pixel_mm: [f64; 2],
    /// Image width, pixels (the lateral centre is at width / 2).
    pub width: usize,
    /// Lateral offset of the image centre from the wrist axis, mm.
    pub lateral_offset_mm: f64,
    /// Depth of the first image row below the wrist, mm.
    pub depth_offset_mm: f64,
}

/// A calibrated 3-DOF planar arm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmCalibration {
    /// Shoulder, elbow, wrist.
    pub channels: [ChannelCalibration; 3],
    /// Shoulder-to-elbow and elbow-to-wrist lengths, mm.
    pub link_mm: [f64; 2],
    /// Height of the arm's plane in the tracker frame, mm.
    pub plane_height_mm: f64,
    /// The image on the probe.
    pub image: ImageMount,
}

/// Why a calibration is unusable.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// Not valid JSON of the expected shape.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// What is wrong.
        message: String,
    },
}

impl ArmCalibration {
    /// Parses and checks a calibration file's text.
    pub fn from_json(text: &str, file: &str) -> Result<Self, CalibrationError> {
        let c: ArmCalibration = serde_json::from_str(text)
            .map_err(|e| CalibrationError::Parse { file: file.into(), message: e.to_string() })?;
        let bad = |m: &str| CalibrationError::Parse { file: file.into(), message: m.into() };
        if c.link_mm.iter().any(|l| !(l.is_finite() && *l > 0.0)) {
            return Err(bad("link_mm must be positive"));
        }
        if c.channels
            .iter()
            .any(|ch| !(ch.gain_rad_per_count.is_finite() && ch.gain_rad_per_count != 0.0 && ch.offset_rad.is_finite()))
        {
            return Err(bad("channel gains must be finite and non-zero"));
        }
        if c.image.pixel_mm.iter().any(|p| !(p.is_finite() && *p > 0.0)) || c.image.width == 0 {
            return Err(bad("image.pixel_mm must be positive and image.width at least 1"));
        }
        Ok(c)
    }

    /// The calibration shipped in `assets/arm/default.json`.
    pub fn default_arm() -> Self {
        // The asset is compiled in; its test keeps the two the same.
        Self::from_json(include_str!("../../../assets/arm/default.json"), "assets/arm/default.json").unwrap_or_else(
            |_| ArmCalibration {
                channels: [ChannelCalibration { gain_rad_per_count: 0.0011504, offset_rad: -2.356 }; 3],
                link_mm: [250.0, 250.0],
                plane_height_mm: 250.0,
                image: ImageMount { pixel_mm: [0.5, 0.5], width: 256, lateral_offset_mm: 0.0, depth_offset_mm: 5.0 },
            },
        )
    }

    /// Joint angles (rad) of counts.
    pub fn angles(&self, counts: [u16; 3]) -> [f64; 3] {
        [0, 1, 2].map(|c| self.channels[c].gain_rad_per_count * counts[c] as f64 + self.channels[c].offset_rad)
    }

    /// Wrist x, y (mm) and heading (rad) from joint angles.
    pub fn forward(&self, angles: [f64; 3]) -> (f64, f64, f64) {
        let [t1, t2, t3] = angles;
        let [l1, l2] = self.link_mm;
        (l1 * t1.cos() + l2 * (t1 + t2).cos(), l1 * t1.sin() + l2 * (t1 + t2).sin(), t1 + t2 + t3)
    }

    /// Joint angles for a wrist position and heading (elbow-down), if reachable.
    pub fn inverse(&self, x: f64, y: f64, heading: f64) -> Option<[f64; 3]> {
        let [l1, l2] = self.link_mm;
        let c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        if !(-1.0..=1.0).contains(&c2) {
            return None;
        }
        let t2 = c2.acos();
        let t1 = y.atan2(x) - (l2 * t2.sin()).atan2(l1 + l2 * t2.cos());
        Some([t1, t2, heading - t1 - t2])
    }

    /// Counts that encode joint angles (rounded, clamped to 12 bits).
    pub fn counts(&self, angles: [f64; 3]) -> [u16; 3] {
        [0, 1, 2].map(|c| {
            let ch = self.channels[c];
            ((angles[c] - ch.offset_rad) / ch.gain_rad_per_count).round().clamp(0.0, 4095.0) as u16
        })
    }

    /// ProbeToTracker for a wrist pose: probe x along the heading (lateral), probe y
    /// straight down (depth), probe z = x cross y (elevation, horizontal).
    pub fn tracker_from_probe_at(&self, x: f64, y: f64, heading: f64) -> Mat4 {
        let lat = Vec3::new(heading.cos(), heading.sin(), 0.0);
        let down = Vec3::new(0.0, 0.0, -1.0);
        Mat4::from_axes(lat, down, lat.cross(down), Vec3::new(x, y, self.plane_height_mm))
    }

    /// ProbeToTracker from counts.
    pub fn tracker_from_probe(&self, counts: [u16; 3]) -> Mat4 {
        let (x, y, h) = self.forward(self.angles(counts));
        self.tracker_from_probe_at(x, y, h)
    }

    /// ImageToProbe: pixel (i, j, 0) to probe mm.
    pub fn probe_from_image(&self) -> Mat4 {
        let m = &self.image;
        Mat4::from_axes(
            Vec3::new(m.pixel_mm[0], 0.0, 0.0),
            Vec3::new(0.0, m.pixel_mm[1], 0.0),
            Vec3::new(0.0, 0.0, m.pixel_mm[0]),
            Vec3::new(m.lateral_offset_mm - m.width as f64 * 0.5 * m.pixel_mm[0], m.depth_offset_mm, 0.0),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn asset_parses_and_kinematics_invert() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/arm/default.json"))
            .expect("asset");
        let c = ArmCalibration::from_json(&text, "default.json").expect("parse");
        assert_eq!(c, ArmCalibration::default_arm());
        for (x, y, h) in [(300.0, 100.0, 0.3), (200.0, -150.0, -1.0), (350.0, 20.0, 1.2)] {
            let a = c.inverse(x, y, h).expect("reachable");
            let (fx, fy, fh) = c.forward(a);
            assert!((fx - x).abs() < 1e-9 && (fy - y).abs() < 1e-9 && (fh - h).abs() < 1e-9);
            // Through 12-bit counts: within the arm's quantisation (~0.3 mm here).
            let (qx, qy, _) = c.forward(c.angles(c.counts(a)));
            assert!(((qx - x).powi(2) + (qy - y).powi(2)).sqrt() < 0.6, "{qx},{qy}");
        }
        assert!(c.inverse(2000.0, 0.0, 0.0).is_none());
        c.tracker_from_probe(c.counts([0.2, 1.0, -0.5])).check_rigid(1e-9).expect("rigid");
        assert!(ArmCalibration::from_json("{}", "x.json").unwrap_err().to_string().contains("x.json"));
    }
}
