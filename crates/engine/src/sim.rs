//! The simulated rig: a virtual arm serving the board protocol on a pseudo-terminal, the
//! serial reader on the other end, and the simulated scanner imaging the live scene along
//! the same trajectory. With it the whole serial path runs with no hardware.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use acquire::{
    default_sweep, spawn_reader, ArmCalibration, Clock, Faults, PortOpener, ReaderConfig, ReaderCounters, ScannerModel,
    SimScanner, VirtualArm,
};
use crossbeam_channel::bounded;
use geom::{Aabb, Vec3};

use crate::pipeline::Sources;

/// The running arm and reader (stopped on drop).
pub struct SimRig {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    /// Reader counters.
    pub reader: Arc<ReaderCounters>,
    /// What the virtual arm sent.
    pub arm: Arc<acquire::arm::ArmStats>,
    /// The scene's ground truth.
    pub scene: acquire::phantom::Scene,
}

impl Drop for SimRig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Settings of the simulated rig.
#[derive(Clone, Copy, Debug)]
pub struct SimConfig {
    /// Seconds per back-and-forth sweep.
    pub sweep_period_secs: f64,
    /// Scanner.
    pub scanner: ScannerModel,
    /// Tracker polling.
    pub reader: ReaderConfig,
    /// Injected faults.
    pub faults: Faults,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            sweep_period_secs: 12.0,
            scanner: ScannerModel::default(),
            reader: ReaderConfig::default(),
            faults: Faults::default(),
        }
    }
}

/// The region the default sweep images (tracker frame), for the reconstruction grid.
pub fn sweep_bounds(cal: &ArmCalibration, scanner: &ScannerModel) -> Aabb {
    let half_w = cal.image.width as f64 * cal.image.pixel_mm[0] * 0.5;
    let depth = cal.image.depth_offset_mm + scanner.height as f64 * cal.image.pixel_mm[1];
    Aabb {
        min: Vec3::new(300.0 - half_w, 5.0, cal.plane_height_mm - depth),
        max: Vec3::new(300.0 + half_w, 195.0, cal.plane_height_mm - cal.image.depth_offset_mm),
    }
}

/// Starts the virtual arm on a pty pair and the reader on the other side; returns the
/// engine's sources and the rig.
pub fn start_sim(cal: &ArmCalibration, config: &SimConfig, clock: Clock) -> std::io::Result<(Sources, SimRig)> {
    // The sweep starts at its beginning (y = 10 mm) now, so every run images the doll in
    // the same order; arm and scanner share this trajectory.
    let base = default_sweep(config.sweep_period_secs);
    let t0 = clock.now_secs();
    let trajectory: acquire::Trajectory = Arc::new(move |t: f64| base(t - t0));
    let stop = Arc::new(AtomicBool::new(false));
    let (mut master, slave) = serialport::TTYPort::pair().map_err(std::io::Error::other)?;
    serialport::SerialPort::set_timeout(&mut master, Duration::from_millis(5)).map_err(std::io::Error::other)?;
    let mut arm = VirtualArm::new(cal.clone(), trajectory.clone(), clock, config.faults);
    let arm_stats = arm.stats.clone();
    let s = stop.clone();
    let mut threads = vec![std::thread::Builder::new().name("virtual-arm".into()).spawn(move || {
        if let Err(e) = arm.serve(&mut master, &s) {
            // At shutdown the reader closes its end first; that is not worth a warning.
            if s.load(Ordering::Relaxed) {
                tracing::debug!("virtual arm stopped: {e}");
            } else {
                tracing::warn!("virtual arm stopped: {e}");
            }
        }
    })?];
    let slot = Arc::new(Mutex::new(Some(slave)));
    let opener: PortOpener = Box::new(move || {
        slot.lock()
            .ok()
            .and_then(|mut s| s.take())
            .map(|p| Box::new(p) as Box<dyn serialport::SerialPort>)
            .ok_or_else(|| std::io::Error::other("the virtual arm's port was closed"))
    });
    let (tx, rx) = bounded(8192);
    let counters = Arc::new(ReaderCounters::default());
    threads.push(spawn_reader(opener, config.reader, cal.clone(), clock, tx, counters.clone(), stop.clone())?);
    let scene = acquire::scanner::live_scene();
    let scanner = SimScanner::new(scene.clone(), cal.clone(), trajectory, clock, config.scanner);
    Ok((
        Sources { frames: Box::new(scanner), poses: Some(rx) },
        SimRig { stop, threads, reader: counters, arm: arm_stats, scene },
    ))
}
