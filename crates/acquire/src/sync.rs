//! Pose/frame synchronisation and gating (paper section 1.3). Tracker samples are kept in
//! a short time-ordered buffer; a frame's pose is interpolated at its capture time minus
//! the tracker latency (SLERP for rotation, linear for translation). A frame with no
//! samples around that time within `tolerance_secs` is rejected; an accepted frame must
//! have moved more than a threshold (mm or degrees) since the last accepted one.

use std::collections::VecDeque;

use geom::{Mat4, Vec3};
use glam::{DMat3, DQuat, DVec3};

/// One tracker sample: host time and ProbeToTracker.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseSample {
    /// Host time, seconds (same clock as frame timestamps).
    pub time_secs: f64,
    /// ProbeToTracker.
    pub tracker_from_probe: Mat4,
    /// The arm's raw encoder counts this pose came from (`None` for other trackers).
    pub raw_counts: Option<[u16; 3]>,
}

fn to_quat(m: &Mat4) -> (DQuat, DVec3) {
    let c = |i: usize| DVec3::new(m.m[0][i], m.m[1][i], m.m[2][i]);
    (DQuat::from_mat3(&DMat3::from_cols(c(0), c(1), c(2))).normalize(), c(3))
}

fn from_quat(q: DQuat, t: DVec3) -> Mat4 {
    let r = DMat3::from_quat(q);
    let v = |d: DVec3| Vec3::new(d.x, d.y, d.z);
    Mat4::from_axes(v(r.x_axis), v(r.y_axis), v(r.z_axis), v(t))
}

/// Interpolates between two rigid poses: SLERP of rotation, linear translation.
pub fn interpolate_pose(a: &Mat4, b: &Mat4, s: f64) -> Mat4 {
    let (qa, ta) = to_quat(a);
    let (qb, tb) = to_quat(b);
    from_quat(qa.slerp(qb, s), ta.lerp(tb, s))
}

/// Rotation angle between two poses, degrees.
pub fn rotation_deg(a: &Mat4, b: &Mat4) -> f64 {
    let (qa, _) = to_quat(a);
    let (qb, _) = to_quat(b);
    qa.angle_between(qb).to_degrees()
}

/// Time-ordered tracker samples.
#[derive(Clone, Debug)]
pub struct PoseBuffer {
    samples: VecDeque<PoseSample>,
    capacity: usize,
}

impl PoseBuffer {
    /// Keeps up to `capacity` recent samples (older ones are dropped first).
    pub fn new(capacity: usize) -> Self {
        PoseBuffer { samples: VecDeque::with_capacity(capacity), capacity: capacity.max(2) }
    }

    /// Adds a sample; one older than the newest is inserted in order.
    pub fn push(&mut self, s: PoseSample) {
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        let at = self.samples.partition_point(|x| x.time_secs <= s.time_secs);
        self.samples.insert(at, s);
    }

    /// Number of samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Time of the newest sample.
    pub fn newest_secs(&self) -> Option<f64> {
        self.samples.back().map(|s| s.time_secs)
    }

    /// The pose at `t`: interpolated between the two samples around it when they are at
    /// most `tolerance_secs` apart; `None` when `t` is outside the samples or in a gap.
    pub fn at(&self, t: f64, tolerance_secs: f64) -> Option<Mat4> {
        let i = self.samples.partition_point(|x| x.time_secs <= t);
        if i == 0 || i == self.samples.len() {
            // Exactly on the newest sample counts.
            return self.samples.back().filter(|s| (s.time_secs - t).abs() <= 1e-9).map(|s| s.tracker_from_probe);
        }
        let (a, b) = (&self.samples[i - 1], &self.samples[i]);
        if b.time_secs - a.time_secs > tolerance_secs {
            return None;
        }
        let span = b.time_secs - a.time_secs;
        let s = if span > 0.0 { (t - a.time_secs) / span } else { 0.0 };
        Some(interpolate_pose(&a.tracker_from_probe, &b.tracker_from_probe, s))
    }
}

/// Accepts a frame only when the probe moved enough since the last accepted frame.
#[derive(Clone, Debug)]
pub struct MotionGate {
    /// Translation threshold, mm.
    pub min_mm: f64,
    /// Rotation threshold, degrees.
    pub min_deg: f64,
    last: Option<Mat4>,
}

impl MotionGate {
    /// A gate with thresholds (0, 0 accepts every frame that moved at all... or not).
    pub fn new(min_mm: f64, min_deg: f64) -> Self {
        MotionGate { min_mm, min_deg, last: None }
    }

    /// True (and remembers the pose) when `pose` moved more than a threshold; the first
    /// pose always passes.
    pub fn accept(&mut self, pose: &Mat4) -> bool {
        let pass = match &self.last {
            None => true,
            Some(l) => (pose.column(3) - l.column(3)).length() > self.min_mm || rotation_deg(l, pose) > self.min_deg,
        };
        if pass {
            self.last = Some(*pose);
        }
        pass
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t: f64) -> Mat4 {
        // Known motion: 20 mm/s along x and 10 deg/s about z.
        Mat4::translation(Vec3::new(20.0 * t, 5.0, 0.0))
            * Mat4::rotation(Vec3::new(0.0, 0.0, 1.0), (10.0 * t).to_radians())
    }

    #[test]
    fn interpolated_poses_follow_known_motion_with_latency() {
        let mut b = PoseBuffer::new(1000);
        // Tracker samples at 100 Hz stamped on time; frames stamped 30 ms late.
        let latency = 0.030;
        for i in 0..200 {
            let t = i as f64 * 0.01;
            b.push(PoseSample { time_secs: t, tracker_from_probe: pose(t), raw_counts: None });
        }
        let mut worst = (0f64, 0f64);
        for k in 10..150 {
            let frame_stamp = k as f64 * 0.0123 + latency;
            let got = b.at(frame_stamp - latency, 0.02).expect("covered");
            let want = pose(frame_stamp - latency);
            worst.0 = worst.0.max((got.column(3) - want.column(3)).length());
            worst.1 = worst.1.max(rotation_deg(&got, &want));
        }
        // Linear motion and constant-rate rotation are interpolated exactly (up to
        // rounding; acos near 1 limits the angle check): 1e-9 mm and 1e-5 degrees.
        assert!(worst.0 < 1e-9 && worst.1 < 1e-5, "{worst:?}");
        assert!(b.at(5.0, 0.02).is_none(), "after the last sample");
        assert!(b.at(-1.0, 0.02).is_none(), "before the first");
    }

    #[test]
    fn gaps_reject_and_out_of_order_samples_sort() {
        let mut b = PoseBuffer::new(10);
        b.push(PoseSample { time_secs: 0.0, tracker_from_probe: pose(0.0), raw_counts: None });
        b.push(PoseSample { time_secs: 1.0, tracker_from_probe: pose(1.0), raw_counts: None });
        assert!(b.at(0.5, 0.1).is_none(), "a 1 s gap is not interpolated across");
        b.push(PoseSample { time_secs: 0.45, tracker_from_probe: pose(0.45), raw_counts: None });
        b.push(PoseSample { time_secs: 0.40, tracker_from_probe: pose(0.40), raw_counts: None });
        assert!(b.at(0.42, 0.1).is_some(), "out-of-order samples are sorted in");
        assert!(b.at(0.7, 0.1).is_none());
        for i in 0..20 {
            b.push(PoseSample { time_secs: 2.0 + i as f64, tracker_from_probe: pose(0.0), raw_counts: None });
        }
        assert_eq!(b.len(), 10);
    }

    #[test]
    fn gate_thresholds() {
        let mut g = MotionGate::new(1.0, 2.0);
        assert!(g.accept(&pose(0.0)));
        assert!(!g.accept(&pose(0.04)), "0.8 mm, 0.4 deg");
        assert!(g.accept(&pose(0.06)), "1.2 mm");
        let turned = pose(0.06) * Mat4::rotation(Vec3::new(1.0, 0.0, 0.0), 3f64.to_radians());
        assert!(g.accept(&turned), "3 degrees");
    }
}
