//! The tracked sources' helpers: the simulated rig (a virtual arm serving the board
//! protocol on a pseudo-terminal, the serial reader on the other end, the simulated
//! scanner imaging the live scene along the same trajectory), the one arm-reader setup of
//! every tracked source, and the virtual arm alone for `echo3d arm-sim`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use acquire::{
    default_sweep, spawn_reader, ArmCalibration, Clock, Faults, PortOpener, PoseSample, ReaderConfig, ReaderCounters,
    ScannerModel, SimScanner, VirtualArm,
};
use crossbeam_channel::{bounded, Receiver};

use super::{io, SourceError, POSE_QUEUE};
use crate::Sources;

/// Helper threads that stop (and are joined) on drop.
pub(super) struct Helpers {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Drop for Helpers {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Starts the serial reader thread on `opener` (the one arm-reader setup of every
/// tracked source); its samples arrive on the receiver.
fn start_reader(
    opener: PortOpener,
    reader: ReaderConfig,
    cal: &ArmCalibration,
    clock: Clock,
    helpers: &mut Helpers,
) -> Result<(Receiver<PoseSample>, Arc<ReaderCounters>), SourceError> {
    let (tx, rx) = bounded(POSE_QUEUE);
    let counters = Arc::new(ReaderCounters::default());
    let t = spawn_reader(opener, reader, cal.clone(), clock, tx, counters.clone(), helpers.stop.clone())
        .map_err(io("starting the arm reader"))?;
    helpers.threads.push(t);
    Ok((rx, counters))
}

/// The reader on the arm at `path` (reopened by path after a disconnect).
pub(super) fn read_arm_at(
    path: &Path,
    cal: &ArmCalibration,
    clock: Clock,
) -> Result<(Receiver<PoseSample>, Helpers, Arc<ReaderCounters>), SourceError> {
    let p = path.to_string_lossy().into_owned();
    let open = move || serialport::new(&p, 115_200).timeout(Duration::from_millis(2)).open();
    // The first open is tried here, so a missing path, a regular file or /dev/null is an
    // error naming it instead of a run in which every frame is rejected; later reopens
    // (after the arm went away) are the reader's, with backoff.
    drop(open().map_err(|e| SourceError::Io {
        what: format!("opening the arm's serial port {}", path.display()),
        error: e.into(),
    })?);
    let opener: PortOpener = Box::new(move || open().map_err(std::io::Error::other));
    let mut helpers = Helpers { stop: Arc::new(AtomicBool::new(false)), threads: Vec::new() };
    let (rx, counters) = start_reader(opener, ReaderConfig::default(), cal, clock, &mut helpers)?;
    Ok((rx, helpers, counters))
}

/// The running arm and reader of the simulated rig (stopped on drop).
pub struct SimRig {
    _helpers: Helpers,
    /// Reader counters.
    pub reader: Arc<ReaderCounters>,
    /// What the virtual arm sent.
    pub arm: Arc<acquire::arm::ArmStats>,
    /// The scene's ground truth.
    pub scene: acquire::phantom::Scene,
    /// What the simulated scanner's image formation costs.
    pub scanner: Arc<acquire::FormationCost>,
    /// Session-clock time the sweep started (the trajectory is `default_sweep(period)(t - this)`).
    pub sweep_start_secs: f64,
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

/// Starts the virtual arm on a pty pair and the reader on the other side; returns the
/// engine's sources and the rig.
pub fn start_sim(cal: &ArmCalibration, config: &SimConfig, clock: Clock) -> Result<(Sources, SimRig), SourceError> {
    // The sweep starts at its beginning (y = 10 mm) now, so every run images the doll in
    // the same order; arm and scanner share this trajectory.
    let base = default_sweep(config.sweep_period_secs);
    let t0 = clock.now_secs();
    let trajectory: acquire::Trajectory = Arc::new(move |t: f64| base(t - t0));
    let mut helpers = Helpers { stop: Arc::new(AtomicBool::new(false)), threads: Vec::new() };
    let (mut master, slave) = serialport::TTYPort::pair()
        .map_err(|e| SourceError::Io { what: "creating a pseudo-terminal".into(), error: e.into() })?;
    serialport::SerialPort::set_timeout(&mut master, Duration::from_millis(5))
        .map_err(|e| SourceError::Io { what: "setting the pseudo-terminal's timeout".into(), error: e.into() })?;
    let mut arm = VirtualArm::new(cal.clone(), trajectory.clone(), clock, config.faults);
    let arm_stats = arm.stats.clone();
    let s = helpers.stop.clone();
    let t = std::thread::Builder::new()
        .name("virtual-arm".into())
        .spawn(move || {
            if let Err(e) = arm.serve(&mut master, &s) {
                // At shutdown the reader closes its end first; that is not worth a warning.
                if s.load(Ordering::Relaxed) {
                    tracing::debug!("virtual arm stopped: {e}");
                } else {
                    tracing::warn!("virtual arm stopped: {e}");
                }
            }
        })
        .map_err(io("starting the virtual arm"))?;
    helpers.threads.push(t);
    let slot = Arc::new(Mutex::new(Some(slave)));
    let opener: PortOpener = Box::new(move || {
        slot.lock()
            .ok()
            .and_then(|mut s| s.take())
            .map(|p| Box::new(p) as Box<dyn serialport::SerialPort>)
            .ok_or_else(|| std::io::Error::other("the virtual arm's port was closed"))
    });
    let (rx, counters) = start_reader(opener, config.reader, cal, clock, &mut helpers)?;
    let scene = acquire::scanner::live_scene();
    let scanner = SimScanner::new(scene.clone(), cal.clone(), trajectory, clock, config.scanner);
    let cost = scanner.cost.clone();
    Ok((
        Sources { frames: Box::new(scanner), poses: Some(rx) },
        SimRig { _helpers: helpers, reader: counters, arm: arm_stats, scene, scanner: cost, sweep_start_secs: t0 },
    ))
}

/// The virtual arm alone, serving the board protocol on a new pseudo-terminal
/// (`echo3d arm-sim`), following the default sweep.
pub struct ArmSim {
    arm: VirtualArm,
    master: serialport::TTYPort,
    // Kept open so the pty stays up while no client is connected.
    _slave: serialport::TTYPort,
    name: String,
    link: Option<PathBuf>,
}

impl ArmSim {
    /// Opens the pseudo-terminal; with `link`, makes that path a symbolic link to it until
    /// the arm is dropped. A dangling symbolic link at `link` (a killed arm's) is
    /// replaced; anything else there (a live link, a file) is refused, never deleted.
    pub fn open(link: Option<&Path>, faults: Faults) -> Result<ArmSim, SourceError> {
        let pty = |what: &str| {
            let what = what.to_string();
            move |e: serialport::Error| SourceError::Io { what, error: e.into() }
        };
        let (mut master, slave) = serialport::TTYPort::pair().map_err(pty("creating a pseudo-terminal"))?;
        serialport::SerialPort::set_timeout(&mut master, Duration::from_millis(5))
            .map_err(pty("setting the pseudo-terminal's timeout"))?;
        let name = serialport::SerialPort::name(&slave)
            .ok_or_else(|| SourceError::Unsupported("the pseudo-terminal has no name".into()))?;
        if let Some(l) = link {
            match std::fs::symlink_metadata(l) {
                // A dangling link (a killed arm's, its pseudo-terminal gone) is replaced.
                Ok(m) if m.file_type().is_symlink() && std::fs::metadata(l).is_err() => {
                    std::fs::remove_file(l).map_err(io(format!("replacing the old link {}", l.display())))?;
                }
                Ok(m) if m.file_type().is_symlink() => {
                    return Err(SourceError::Unsupported(format!(
                        "{} is a link to {} that exists (another arm's, or a file): refusing to replace it (give another --link path)",
                        l.display(),
                        std::fs::read_link(l).map(|t| t.display().to_string()).unwrap_or_default()
                    )))
                }
                Ok(_) => {
                    return Err(SourceError::Unsupported(format!(
                        "{} exists and is not a link: refusing to replace it (give another --link path)",
                        l.display()
                    )))
                }
                Err(_) => {}
            }
            std::os::unix::fs::symlink(&name, l).map_err(io(format!("linking {} to {name}", l.display())))?;
        }
        let arm = VirtualArm::new(ArmCalibration::default_arm(), default_sweep(12.0), Clock::new(), faults);
        Ok(ArmSim { arm, master, _slave: slave, name, link: link.map(Path::to_path_buf) })
    }

    /// The pseudo-terminal's path.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Serves until `seconds` have passed (forever with `None`) or `stop` is set (the
    /// app sets it on SIGINT / SIGTERM, so the link is removed on the way out).
    pub fn run(&mut self, seconds: Option<f64>, stop: &AtomicBool) -> Result<(), SourceError> {
        let t0 = std::time::Instant::now();
        while !stop.load(Ordering::Relaxed) {
            match self.arm.serve_for(&mut self.master, stop, Duration::from_millis(200)) {
                // A signal interrupted a read: the loop looks at `stop` again.
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                r => r.map_err(io("virtual arm"))?,
            }
            if seconds.is_some_and(|s| t0.elapsed().as_secs_f64() >= s) {
                break;
            }
        }
        Ok(())
    }
}

impl Drop for ArmSim {
    fn drop(&mut self) {
        // Only our own link: never a file someone put there since.
        if let Some(l) = &self.link {
            if std::fs::read_link(l).is_ok_and(|t| t == Path::new(&self.name)) {
                let _ = std::fs::remove_file(l);
            }
        }
    }
}
