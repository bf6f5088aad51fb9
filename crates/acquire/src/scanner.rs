//! Frame sources behind one trait: the simulated B-mode scanner over an analytic scene,
//! and replay of a recorded sequence. The simulated scanner images the scene at the true
//! probe pose of the shared trajectory; the pose it reports is the tracker's, found later
//! by synchronisation — so the whole tracking path is exercised.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use geom::{Mat4, Vec3};

use crate::arm::{sleep_unless, Clock, Trajectory};
use crate::calibration::ArmCalibration;
use crate::frame::Frame;
use crate::phantom::Scene;

/// A source of frames. `next_frame` blocks until a frame is ready; `None` ends the stream.
pub trait FrameSource: Send {
    /// The next frame, or `None` when the source has ended or `stop` was set.
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Frame>;

    /// True for recorded sources: they can wait for room in a full queue instead of
    /// dropping a frame (a live scanner cannot wait: its next frame is already coming).
    fn can_wait(&self) -> bool {
        false
    }
}

/// The simulated scanner's image formation, with only what the scene needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScannerModel {
    /// Frames per second.
    pub fps: f64,
    /// Image height (rows), pixels; width and pixel size come from the arm calibration.
    pub height: usize,
    /// Slice thickness (elevation beam width), mm: echoes are averaged across it.
    pub elevation_mm: f64,
    /// Round-trip attenuation, dB per mm of depth.
    pub attenuation_db_per_mm: f64,
    /// Time-gain compensation, dB per mm (usually a little under the attenuation).
    pub tgc_db_per_mm: f64,
}

impl Default for ScannerModel {
    fn default() -> Self {
        ScannerModel { fps: 30.0, height: 256, elevation_mm: 3.0, attenuation_db_per_mm: 0.1, tgc_db_per_mm: 0.08 }
    }
}

/// What forming the simulated images has cost so far: wall time inside
/// [`SimScanner::image`] on the scanner's thread, shared with whoever reports it (the
/// scanner competes with the worker for the same cores, so its cost is reported apart).
#[derive(Debug, Default)]
pub struct FormationCost {
    nanos: AtomicU64,
    frames: AtomicU64,
}

impl FormationCost {
    fn add(&self, d: Duration) {
        self.nanos.fetch_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX), Ordering::Relaxed);
        self.frames.fetch_add(1, Ordering::Relaxed);
    }

    /// Frames formed.
    pub fn frames(&self) -> u64 {
        self.frames.load(Ordering::Relaxed)
    }

    /// Time spent forming them, seconds.
    pub fn total_secs(&self) -> f64 {
        self.nanos.load(Ordering::Relaxed) as f64 * 1e-9
    }

    /// Mean time per frame, ms (0 before the first).
    pub fn ms_per_frame(&self) -> f64 {
        let n = self.frames();
        if n == 0 {
            0.0
        } else {
            self.total_secs() * 1e3 / n as f64
        }
    }
}

/// Pixels of an image row that share one cut of the scene ([`SimScanner::image`]).
const PIXELS_PER_RUN: usize = 16;

/// The simulated B-mode scanner.
pub struct SimScanner {
    /// The scene, in the tracker frame.
    pub scene: Scene,
    /// The arm (image mount and kinematics).
    pub calibration: ArmCalibration,
    /// The motion the arm follows.
    pub trajectory: Trajectory,
    /// Session clock.
    pub clock: Clock,
    /// Image formation.
    pub model: ScannerModel,
    /// What image formation has cost (shared: clone the `Arc` before the scanner moves to
    /// its thread).
    pub cost: Arc<FormationCost>,
    index: u64,
    next_secs: f64,
}

impl SimScanner {
    /// A scanner starting now.
    pub fn new(
        scene: Scene,
        calibration: ArmCalibration,
        trajectory: Trajectory,
        clock: Clock,
        model: ScannerModel,
    ) -> Self {
        SimScanner {
            scene,
            calibration,
            trajectory,
            clock,
            model,
            cost: Arc::default(),
            index: 0,
            next_secs: clock.now_secs(),
        }
    }

    /// ImageToTracker at time `t` (the truth).
    pub fn tracker_from_image_at(&self, t: f64) -> Mat4 {
        let (x, y, h) = (self.trajectory)(t);
        self.calibration.tracker_from_probe_at(x, y, h).mul_mat(&self.calibration.probe_from_image())
    }

    /// The image at a pose: elevation-averaged speckled echoes, attenuated with depth and
    /// compensated by TGC.
    pub fn image(&self, tracker_from_image: &Mat4) -> Vec<u8> {
        let w = self.calibration.image.width;
        let h = self.model.height;
        let pitch = self.calibration.image.pixel_mm[1];
        let normal = tracker_from_image.column(2).normalized();
        let offsets = [-0.4, 0.0, 0.4].map(|f| normal * (f * self.model.elevation_mm));
        let net_db = self.model.tgc_db_per_mm - self.model.attenuation_db_per_mm;
        // Only the shapes the image (and its elevation offsets) can reach; a millimetre of
        // margin covers the rounding of the per-pixel transform.
        let corners = [(0.0, 0.0), ((w - 1) as f64, 0.0), (0.0, (h - 1) as f64), ((w - 1) as f64, (h - 1) as f64)];
        let reached = geom::Aabb::from_points(corners.iter().flat_map(|&(i, j)| {
            let p = tracker_from_image.transform_point(Vec3::new(i, j, 0.0));
            offsets.iter().map(move |o| p + *o)
        }));
        let one = Vec3::new(1.0, 1.0, 1.0);
        let scene = self.scene.region(&geom::Aabb { min: reached.min - one, max: reached.max + one });
        // Each run of pixels tests only the shapes that may reach it (the same margin).
        let mut run_scene = scene.clone();
        // `transform_point` of pixel (i, j, 0) is `((m[r][0] i + m[r][1] j) + m[r][2] 0) + m[r][3]`
        // per output r: the products of i once per column, of j and 0 once per row, and the
        // same sums in the same order per pixel (so the same bits).
        let m = &tracker_from_image.m;
        let columns: Vec<[f64; 3]> = (0..w).map(|i| [0, 1, 2].map(|r| m[r][0] * i as f64)).collect();
        let pixel_at = |c: &[f64; 3], row: &[(f64, f64, f64); 3]| {
            Vec3::new(
                ((c[0] + row[0].0) + row[0].1) + row[0].2,
                ((c[1] + row[1].0) + row[1].1) + row[1].2,
                ((c[2] + row[2].0) + row[2].1) + row[2].2,
            )
        };
        let mut out = Vec::with_capacity(w * h);
        for j in 0..h {
            let gain = 10f64.powf(net_db * (j as f64 * pitch + self.calibration.image.depth_offset_mm) / 20.0) as f32;
            let row = [0, 1, 2].map(|r| (m[r][1] * j as f64, m[r][2] * 0.0, m[r][3]));
            for run_columns in columns.chunks(PIXELS_PER_RUN) {
                let ends = [run_columns[0], run_columns[run_columns.len() - 1]];
                let run = geom::Aabb::from_points(ends.iter().flat_map(|c| {
                    let p = pixel_at(c, &row);
                    offsets.iter().map(move |o| p + *o)
                }));
                scene.cut_into(&geom::Aabb { min: run.min - one, max: run.max + one }, &mut run_scene);
                for c in run_columns {
                    let p = pixel_at(c, &row);
                    let e: f32 = offsets.iter().map(|o| run_scene.echo(p + *o)).sum::<f32>() / offsets.len() as f32;
                    out.push((e * gain).clamp(0.0, 255.0) as u8);
                }
            }
        }
        out
    }
}

impl FrameSource for SimScanner {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Frame> {
        let now = self.clock.now_secs();
        if self.next_secs > now {
            sleep_unless(stop, Duration::try_from_secs_f64(self.next_secs - now).unwrap_or_default());
        }
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        let t = self.clock.now_secs();
        self.next_secs = self.next_secs.max(t - 1.0) + 1.0 / self.model.fps;
        let formed = std::time::Instant::now();
        let pixels = self.image(&self.tracker_from_image_at(t));
        self.cost.add(formed.elapsed());
        self.index += 1;
        Some(Frame {
            number: self.index - 1,
            time_secs: t,
            width: self.calibration.image.width,
            height: self.model.height,
            pixels,
            reference_from_image: None,
        })
    }
}

/// What the user controls of a replay while it runs (the timeline): pause, speed, and
/// where it is. Shared between the replay source and the UI; every field is atomic.
#[derive(Debug)]
pub struct ReplayControl {
    paused: AtomicBool,
    /// Speed factor x 1000 (0 = as fast as frames are taken).
    speed_milli: AtomicU64,
    /// Frames delivered so far.
    position: AtomicUsize,
    /// Frames in the replay.
    total: usize,
    /// Recorded time of the last frame, seconds from the first.
    duration_secs: f64,
}

impl ReplayControl {
    /// Pauses (true) or resumes the replay.
    pub fn set_paused(&self, paused: bool) {
        self.paused.store(paused, Ordering::Relaxed);
    }

    /// True while paused.
    pub fn paused(&self) -> bool {
        self.paused.load(Ordering::Relaxed)
    }

    /// Recorded speed times `factor` (0 or less: as fast as frames are taken).
    pub fn set_speed(&self, factor: f64) {
        let milli = if factor.is_finite() && factor > 0.0 { (factor * 1000.0).round().max(1.0) as u64 } else { 0 };
        self.speed_milli.store(milli, Ordering::Relaxed);
    }

    /// The speed factor (0: as fast as possible).
    pub fn speed(&self) -> f64 {
        self.speed_milli.load(Ordering::Relaxed) as f64 / 1000.0
    }

    /// Frames delivered so far.
    pub fn position(&self) -> usize {
        self.position.load(Ordering::Relaxed)
    }

    /// Frames in the replay.
    pub fn total(&self) -> usize {
        self.total
    }

    /// Recorded duration, seconds.
    pub fn duration_secs(&self) -> f64 {
        self.duration_secs
    }
}

/// Replays frames that carry their own poses, at recorded speed times a factor, or as
/// fast as they are taken; pausable (see [`ReplayControl`]). Frames before `start_at`
/// are delivered at once (a seek: the volume is built up to there, then the replay runs
/// at its pace).
pub struct ReplaySource {
    frames: std::vec::IntoIter<Frame>,
    clock: Clock,
    control: Arc<ReplayControl>,
    start_at: usize,
    /// (session clock, recorded time) the pace is measured from; reset after a pause, a
    /// speed change or the seek.
    anchor: Option<(f64, f64)>,
    anchor_speed: f64,
}

impl ReplaySource {
    /// Replays `frames` (their `time_secs` are the recorded times) at recorded speed
    /// (`realtime`) or as fast as they are taken.
    pub fn new(frames: Vec<Frame>, clock: Clock, realtime: bool) -> Self {
        Self::starting_at(frames, clock, if realtime { 1.0 } else { 0.0 }, 0)
    }

    /// Replays `frames` at `speed` times recorded speed (0: as fast as taken), delivering
    /// the first `start_at` at once.
    pub fn starting_at(frames: Vec<Frame>, clock: Clock, speed: f64, start_at: usize) -> Self {
        let duration_secs = match (frames.first(), frames.last()) {
            (Some(a), Some(b)) => (b.time_secs - a.time_secs).max(0.0),
            _ => 0.0,
        };
        let control = Arc::new(ReplayControl {
            paused: AtomicBool::new(false),
            speed_milli: AtomicU64::new(0),
            position: AtomicUsize::new(0),
            total: frames.len(),
            duration_secs,
        });
        control.set_speed(speed);
        ReplaySource { frames: frames.into_iter(), clock, control, start_at, anchor: None, anchor_speed: 0.0 }
    }

    /// The control the UI holds.
    pub fn control(&self) -> Arc<ReplayControl> {
        self.control.clone()
    }
}

impl FrameSource for ReplaySource {
    fn can_wait(&self) -> bool {
        true
    }

    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Frame> {
        let mut f = self.frames.next()?;
        let position = self.control.position();
        if position >= self.start_at {
            // Paused: wait, and measure the pace anew afterwards.
            while self.control.paused() && !stop.load(Ordering::Relaxed) {
                self.anchor = None;
                std::thread::sleep(Duration::from_millis(10));
            }
            let speed = self.control.speed();
            if speed != self.anchor_speed {
                self.anchor = None;
                self.anchor_speed = speed;
            }
            let now = self.clock.now_secs();
            let (wall0, media0) = *self.anchor.get_or_insert((now, f.time_secs));
            if speed > 0.0 {
                let due = wall0 + (f.time_secs - media0) / speed;
                if due > now {
                    // Recorded times are checked where a replay is built; never panic here.
                    sleep_unless(stop, Duration::try_from_secs_f64(due - now).unwrap_or_default());
                }
            }
        }
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        f.time_secs = self.clock.now_secs();
        self.control.position.store(position + 1, Ordering::Relaxed);
        Some(f)
    }
}

/// The live scene the default app and `acquire --source sim` use: the doll lying along
/// the sweep (y), under the arm's default sweep path.
pub fn live_scene() -> Scene {
    let mut s = Scene::doll(Vec3::ZERO);
    // Lay the doll down: its long axis (z) along y, centred under the sweep.
    let centre = Vec3::new(300.0, 100.0, 180.0);
    let lay = |p: Vec3| centre + Vec3::new(p.x * 0.9, p.z * 0.9, p.y * 0.9);
    for sh in &mut s.shapes {
        match sh {
            crate::phantom::Shape::Ellipsoid { centre: c, radii, .. } => {
                *c = lay(*c);
                *radii = Vec3::new(radii.x * 0.9, radii.z * 0.9, radii.y * 0.9);
            }
            crate::phantom::Shape::Capsule { a, b, radius, .. } => {
                *a = lay(*a);
                *b = lay(*b);
                *radius *= 0.9;
            }
        }
    }
    s
}

/// Shared stop flag type.
pub type StopFlag = Arc<AtomicBool>;
