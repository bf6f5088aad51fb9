//! The live pipeline end to end: virtual arm over a pty -> reader -> sync -> worker, on
//! the simulated scanner; the reconstruction against the scene's ground truth; a slowed
//! worker that must merge without losing an accepted frame.

use std::time::{Duration, Instant};

use acquire::{ArmCalibration, Clock, ScannerModel};
use geom::Vec3;
use recon::{Grid, ImageMask, Method, OctahedralKernel, ReconParams, UpdatePolicy};
use render::{CacheKind, Camera, Clipping, CompositeMode, RenderSettings, Shading, TransferFunction};

use crate::sources::{start_sim, sweep_bounds, SimConfig, SimRig};
use crate::*;

fn small_arm() -> ArmCalibration {
    let mut cal = ArmCalibration::default_arm();
    cal.image.width = 96;
    cal.image.pixel_mm = [1.2, 1.2];
    cal
}

fn config(cal: &ArmCalibration, scanner: &ScannerModel, delay: Duration) -> EngineConfig {
    let b = sweep_bounds(cal, scanner);
    let spacing = 1.5;
    let dims = [0, 1, 2].map(|a| ((b.max.get(a) - b.min.get(a)) / spacing) as usize + 1);
    let grid = Grid::new(b.min, Vec3::new(spacing, spacing, spacing), dims).expect("grid");
    let camera = Camera::framing(&b, 64, 48);
    EngineConfig {
        settings: PipelineSettings {
            grid,
            recon: ReconParams {
                method: Method::Octahedral(OctahedralKernel::default()),
                mask: ImageMask::default(),
                policy: UpdatePolicy::default(),
                threads: 2,
            },
            render: RenderSettings {
                camera,
                tf: TransferFunction::default(),
                shading: Shading::Value,
                mode: CompositeMode::Over,
                step_voxels: 1.0,
                clipping: Clipping::DBuffer,
                cache: CacheKind::Hierarchical { arity: 4 },
                sampling: Default::default(),
            },
            probe_from_image: cal.probe_from_image(),
            reference_from_tracker: geom::Mat4::IDENTITY,
            latency_secs: 0.0,
            pose_tolerance_secs: 0.05,
            gate_mm: 1.0,
            gate_deg: 1.0,
            geometry: Default::default(),
        },
        worker_delay: delay,
        source: Default::default(),
        record: None,
    }
}

/// How long a test waits for an event before it fails: long enough that only a hang (or
/// a broken pipeline) reaches it, on any machine and under any load; never a measure.
const PATIENCE: Duration = Duration::from_secs(180);

/// The engine's `on_update` hook as a channel: each published output wakes a waiting test.
fn updates_channel() -> (Box<dyn Fn() + Send>, crossbeam_channel::Receiver<()>) {
    let (tx, rx) = crossbeam_channel::bounded(1);
    (
        Box::new(move || {
            let _ = tx.try_send(());
        }),
        rx,
    )
}

/// Waits until `done` holds for the engine's output, woken by every output it publishes
/// (and rechecking now and then, for state that changes without one); fails naming
/// `what` only after [`PATIENCE`].
fn wait_for(
    engine: &Engine,
    updates: &crossbeam_channel::Receiver<()>,
    what: &str,
    mut done: impl FnMut(&Output) -> bool,
) -> Output {
    let t0 = Instant::now();
    loop {
        let o = engine.output();
        if done(&o) {
            return o;
        }
        assert!(t0.elapsed() < PATIENCE, "no {what} within {PATIENCE:?}: {:?}", o.metrics);
        let _ = updates.recv_timeout(Duration::from_millis(50));
    }
}

/// The engine on the small simulated rig (96 x 90 frames at 25/s, 6 s sweeps), with a
/// worker that spends `delay` extra per update, and the channel its outputs wake.
struct Small {
    engine: Engine,
    rig: SimRig,
    updates: crossbeam_channel::Receiver<()>,
}

impl Small {
    /// Waits until `done` holds (see [`wait_for`]).
    fn wait(&self, what: &str, done: impl FnMut(&Output) -> bool) -> Output {
        wait_for(&self.engine, &self.updates, what, done)
    }
}

fn start_small(delay: Duration) -> Small {
    let cal = small_arm();
    let scanner = ScannerModel { fps: 25.0, height: 90, ..ScannerModel::default() };
    let clock = Clock::new();
    let sim = SimConfig { sweep_period_secs: 6.0, scanner, ..SimConfig::default() };
    let (sources, rig) = start_sim(&cal, &sim, clock).expect("sim rig");
    let (on_update, updates) = updates_channel();
    let engine = Engine::start(config(&cal, &scanner, delay), sources, clock, on_update).expect("engine");
    Small { engine, rig, updates }
}

/// An empty scratch directory `echo3d-{name}-{pid}` under the system's temp dir.
fn fresh_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("echo3d-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    dir
}

/// A small sim engine (updates `delay` apart) that records into `path` until `frames`
/// frames are written and `accepted` more were accepted; the engine is returned still
/// running.
fn record_small(
    path: &std::path::Path,
    delay: Duration,
    frames: u64,
    accepted: u64,
) -> (Small, crate::recorder::RecordingStatus) {
    let small = start_small(delay);
    small.engine.start_recording(path, Default::default()).expect("recording starts");
    let before = small.engine.output().metrics.accepted;
    let engine = &small.engine;
    small.wait("recorded frames", |o| {
        o.metrics.accepted >= before + accepted && engine.recording().is_some_and(|r| r.frames >= frames)
    });
    let status = small.engine.stop_recording().expect("a recording ran");
    (small, status)
}

/// Runs the small rig until `done` holds for its output and rig, then stops it.
fn run_until(
    delay: Duration,
    what: &str,
    mut done: impl FnMut(&Output, &SimRig) -> bool,
) -> (Output, recon::Reconstructor<u8>, SimRig) {
    let Small { engine, rig, updates } = start_small(delay);
    wait_for(&engine, &updates, what, |o| done(o, &rig));
    let (out, result) = engine.stop();
    (out, result.expect("worker returns the volume").recon, rig)
}

#[test]
fn pty_end_to_end_reconstructs_the_doll() {
    let (out, recon, rig) = run_until(Duration::ZERO, "60 accepted frames and 100 tracker reads", |o, rig| {
        o.metrics.accepted >= 60 && rig.reader.good.load(std::sync::atomic::Ordering::Relaxed) > 100
    });
    let m = &out.metrics;
    assert!(m.accepted >= 40, "{m:?}");
    assert_eq!(m.inserted, m.accepted, "every accepted frame reaches the volume");
    assert_eq!(m.acquired, m.accepted + m.gated + m.rejected + m.overflow, "{m:?}");
    assert_eq!(m.overflow, 0);
    assert!(rig.reader.good.load(std::sync::atomic::Ordering::Relaxed) > 100);
    // Ground truth: the scene's echo level (no speckle), over voxels a frame reached,
    // inside the half of the sweep one pass covered.
    let b = recon.buffer();
    let g = b.grid;
    let (mut se, mut n, mut sa, mut sb, mut sab, mut saa, mut sbb) = (0f64, 0usize, 0f64, 0f64, 0f64, 0f64, 0f64);
    for k in 0..g.dims[2] {
        for j in 0..g.dims[1] {
            for i in 0..g.dims[0] {
                let o = g.index(i, j, k);
                if b.weight[o] < 0.5 {
                    continue;
                }
                let truth = rig.scene.reflectivity(g.voxel_centre(i, j, k)) as f64;
                let v = b.values[o] as f64;
                se += (v - truth).powi(2);
                n += 1;
                sa += v;
                sb += truth;
                sab += v * truth;
                saa += v * v;
                sbb += truth * truth;
            }
        }
    }
    assert!(n > 10_000, "covered voxels {n}");
    let nf = n as f64;
    let rmse = (se / nf).sqrt();
    let cov = sab / nf - (sa / nf) * (sb / nf);
    let ncc = cov / ((saa / nf - (sa / nf).powi(2)).sqrt() * (sbb / nf - (sb / nf).powi(2)).sqrt());
    eprintln!("doll vs ground truth over {n} voxels: RMSE {rmse:.1} grey levels, NCC {ncc:.3}");
    // Justification: Rayleigh speckle has a standard deviation of 52% of the level; the
    // 3 x 3 x 6 mm kernel averages roughly 20 independent speckle cells (-> ~12%, i.e.
    // ~12-20 grey levels on tissue at 100-170), plus partial volume at boundaries (the 1.5 mm
    // grid, 3 mm slice thickness) and the residual TGC gain error (-0.02 dB/mm, <20% at depth).
    assert!(rmse < 35.0, "RMSE {rmse}");
    assert!(ncc > 0.8, "NCC {ncc}");
}

#[test]
fn slowed_worker_merges_and_loses_no_accepted_frame() {
    let (out, _recon, _rig) = run_until(Duration::from_millis(120), "merged updates", |o, _| {
        o.metrics.merged > 0 && o.metrics.inserted >= 20
    });
    let m = &out.metrics;
    assert!(m.merged > 0, "a worker slower than the frame rate merges: {m:?}");
    assert_eq!(m.inserted, m.accepted, "{m:?}");
    assert!(m.updates < m.inserted);
    assert_eq!(m.overflow, 0);
}

#[test]
fn live_views_follow_the_volume() {
    let Small { engine, rig: _rig, updates } = start_small(Duration::ZERO);
    engine.send(Command::Overlay(true)).expect("queued");
    let wait = |what: &str, done: &dyn Fn(&Output) -> bool| wait_for(&engine, &updates, what, done);
    let o =
        wait("frames and overlay", &|o| o.metrics.inserted >= 40 && o.overlay.is_some() && o.metrics.coverage > 0.0);
    // The latest frame is the one last inserted, with its pose inside the grid's reach.
    let f = o.frame.as_ref().expect("latest frame");
    assert_eq!((f.width, f.height, f.pixels.len()), (96, 90, 96 * 90));
    let g = o.grid.expect("grid");
    let c = f.corners_mm().expect("the inserted frame has its pose")[0];
    assert!((0..3).all(|a| c.get(a) > g.origin_mm.get(a) - 100.0), "{c:?}");
    // Histogram: reached voxels only (partly covered, so fewer than all voxels).
    let reached: u64 = o.histogram.iter().sum();
    assert!(reached > 0 && reached < g.voxel_count() as u64, "{reached}");
    // Overlay: half resolution; a partly swept volume is partly undersampled.
    let ov = o.overlay.as_ref().expect("overlay");
    assert_eq!((ov.width, ov.height), (32, 24));
    assert!(ov.fraction.iter().any(|&v| v > 0) && ov.fraction.iter().any(|&v| v < 255));
    // A snapshot is the whole volume.
    let (tx, rx) = crossbeam_channel::bounded(1);
    engine.send(Command::Snapshot(tx)).expect("queued");
    let snap = rx.recv_timeout(PATIENCE).expect("snapshot");
    assert_eq!(snap.values.len(), g.voxel_count());
    assert!(snap.inserted >= 40 && snap.values.iter().any(|&v| v > 0));
    // Regrid: a coarser grid over the same box, cleared.
    let coarse = Grid::new(g.origin_mm, Vec3::new(3.0, 3.0, 3.0), g.dims.map(|d| d / 2 + 1)).expect("grid");
    engine.send(SettingsChange::Regrid(Box::new(coarse))).expect("queued");
    let o = wait("regrid", &|o| o.grid.is_some_and(|g| g.spacing_mm.x == 3.0) && !o.rendering);
    assert_eq!(o.grid.map(|g| g.dims), Some(coarse.dims));
    assert_eq!(engine.render_progress(), Some(1.0), "the full render after the regrid finished its rays");
    // Pause is reported back.
    engine.send(SettingsChange::Pause(true)).expect("queued");
    wait("pause", &|o| o.paused);
    // A refused command is reported as a typed error, and the old settings stay.
    let bad = ReconParams {
        method: Method::Octahedral(OctahedralKernel { size_mm: [0.0, 3.0, 6.0], pixel_stride: 0 }),
        ..o.recon.expect("recon settings")
    };
    engine.send(SettingsChange::Recon(Box::new(bad))).expect("queued");
    let o = wait("the refusal", &|o| o.error.is_some());
    assert!(
        matches!(o.error, Some(CommandError::Recon(recon::ReconError::BadParameter { name: "kernel size", .. }))),
        "{:?}",
        o.error
    );
    assert!(matches!(o.recon.map(|p| p.method), Some(Method::Octahedral(k)) if k.size_mm[0] == 3.0));
    let _ = engine.stop();
}

#[test]
fn undersampling_overlay_extremes() {
    let grid = Grid::new(Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 1.0), [8, 8, 8]).expect("grid");
    let mut buf = recon::ReconBuffer::<u8>::new(grid).expect("buffer");
    let b = geom::Aabb { min: Vec3::new(0.0, 0.0, 0.0), max: Vec3::new(7.0, 7.0, 7.0) };
    let cam = Camera::framing(&b, 16, 12);
    // Nothing reached: every ray through the grid is fully undersampled; rays that miss are 0.
    let empty = crate::overlay::undersampling(&cam, &buf, None, 1);
    assert_eq!((empty.width, empty.height), (16, 12));
    assert!(empty.fraction.iter().all(|&v| v == 0 || v == 255));
    let hit = empty.fraction.iter().filter(|&&v| v == 255).count();
    assert!(hit > 16 * 12 / 4, "{hit} of {} pixels see the grid", 16 * 12);
    // Everything reached: nothing undersampled.
    buf.acc.fill(256);
    let full = crate::overlay::undersampling(&cam, &buf, None, 1);
    assert!(full.fraction.iter().all(|&v| v == 0));
    // Reached only by kernel tails counts as undersampled for the kernel method.
    buf.weight = vec![0.01; grid.voxel_count()];
    let weak = crate::overlay::undersampling(&cam, &buf, Some(crate::overlay::WEAK_WEIGHT), 1);
    assert_eq!(weak.fraction, empty.fraction);
    // Downscaled: ceil(16/3) x ceil(12/3).
    let small = crate::overlay::undersampling(&cam, &buf, None, 3);
    assert_eq!((small.width, small.height), (6, 4));
    // Histogram counts reached voxels only.
    buf.acc.fill(0);
    buf.acc[0] = 1;
    buf.values[0] = 77;
    let h = crate::overlay::histogram(&buf);
    assert_eq!((h[77], h.iter().sum::<u64>()), (1, 1));
}

/// A worker busy for seconds (here: a deliberately slow update) must not block the
/// caller of `send` (the UI thread): once the queue is full, commands are refused.
/// New views on a large image are previewed at half resolution, then refined; views
/// sent faster than they render cancel the stale ones. What stays is the newest view at
/// full quality, equal to a direct render of the volume — no preview, no partial image.
#[test]
fn previews_are_refined_and_stale_views_cancelled() {
    let Small { engine, rig: _rig, updates } = start_small(Duration::ZERO);
    wait_for(&engine, &updates, "20 inserted frames", |o| o.metrics.inserted >= 20);
    // Paused: frames are dropped, the volume stays as it is.
    engine.send(SettingsChange::Pause(true)).expect("queued");
    wait_for(&engine, &updates, "the pause", |o| o.paused);
    let base = engine.output().settings.expect("settings");
    let mut last = base.clone();
    for n in 0..6 {
        let mut s = base.clone();
        s.camera.width = 320;
        s.camera.height = 256;
        let r = geom::Mat4::rotation(s.camera.up, (7.0 * n as f64).to_radians());
        s.camera.eye = s.camera.target + r.transform_vector(s.camera.eye - s.camera.target);
        engine.send(SettingsChange::Render(Box::new(s.clone()))).expect("queued");
        last = s;
    }
    let out = wait_for(&engine, &updates, "the last view refined", |o| {
        o.settings.as_ref() == Some(&last) && !o.preview && !o.rendering
    });
    assert!(out.metrics.preview_ms > 0.0, "a preview was shown first");
    assert_eq!((out.width, out.height), (320, 256));
    let (tx, rx) = crossbeam_channel::bounded(1);
    engine.send(Command::Snapshot(tx)).expect("queued");
    let snap = rx.recv_timeout(PATIENCE).expect("snapshot");
    let vol = render::VolumeView { grid: snap.grid, data: render::Scalars::U8(&snap.values) };
    let direct: Vec<u8> =
        render::render_direct(&last, &vol).iter().flat_map(|p| render::composite::to_rgba8(*p)).collect();
    assert!(out.image == direct, "the published image is the direct render of the newest view");
    let _ = engine.stop();
}

#[test]
fn send_never_blocks_on_a_busy_worker() {
    let Small { engine, rig: _rig, updates } = start_small(Duration::from_secs(3));
    // The worker has taken the first frames and sleeps through its slow update.
    let begun = || engine.shared.updates_begun.load(std::sync::atomic::Ordering::SeqCst);
    wait_for(&engine, &updates, "the first update to begin", |_| begun() >= 1);
    let results: Vec<_> = (0..3 * COMMAND_QUEUE).map(|_| engine.send(SettingsChange::Pause(false))).collect();
    // Every send returned while the worker was still in that update: none waited for it.
    assert_eq!((begun(), engine.output().metrics.updates), (1, 0), "the sends waited for the worker");
    assert!(results.iter().any(|r| matches!(r, Err(SendError::Busy(_)))), "a full queue refuses");
    assert!(results.iter().filter(|r| r.is_ok()).count() >= COMMAND_QUEUE / 2);
}

/// Dropping the engine while a long full render runs stops that render where it is (the
/// cancel flag `Drop` sets), instead of waiting for it: the render's progress is left
/// short of its total. (Before the abandoned flag the worker redid the cancelled render
/// to its end, ~5 s here, and this failed with done == total.)
#[test]
fn dropping_the_engine_stops_the_full_render_in_flight() {
    let Small { engine, rig: _rig, updates } = start_small(Duration::ZERO);
    let mut s =
        wait_for(&engine, &updates, "5 inserted frames", |o| o.metrics.inserted >= 5).settings.expect("settings");
    let small_passes = 2 * s.camera.width * s.camera.height;
    // ~2 M rays at 1/500 voxel a step, against the moment between seeing its rays start
    // and the drop.
    (s.camera.width, s.camera.height, s.step_voxels) = (1600, 1200, 0.002);
    let progress = engine.shared.progress.clone();
    engine.send(SettingsChange::Render(Box::new(s))).expect("queued");
    // The big render's rays have started (its total is more than any small render's). A
    // counter, not an output: watched with yields, since a wait woken every 50 ms saw it
    // late, at 14-87 % of the render.
    let t0 = Instant::now();
    while progress.total.load(std::sync::atomic::Ordering::Relaxed) <= small_passes {
        assert!(t0.elapsed() < PATIENCE, "the big render never started its rays");
        std::thread::yield_now();
    }
    drop(engine);
    let (done, total) = [&progress.done, &progress.total].map(|a| a.load(std::sync::atomic::Ordering::Relaxed)).into();
    eprintln!("dropped at {done} of {total} passes");
    assert!(done < total, "the render ran to its end ({done} of {total} passes) before the drop returned");
}

/// A worker that panicked while holding the output's lock must not blank the UI: the
/// last output published whole is still returned.
#[test]
fn output_survives_a_poisoned_lock() {
    let Small { engine, rig: _rig, .. } = start_small(Duration::ZERO);
    let before = engine.output();
    assert!(before.version > 0 && !before.image.is_empty(), "the first full render was published");
    let shared = engine.output_handle();
    let _ = std::thread::Builder::new()
        .name("poisoner".into())
        .spawn(move || {
            let _held = shared.lock();
            panic!("a worker dying mid-publish");
        })
        .expect("thread")
        .join();
    let after = engine.output();
    assert!(after.version >= before.version, "{} < {}", after.version, before.version);
    assert_eq!(after.image.len(), before.image.len());
    assert!(engine.output_if_newer(0).is_some());
    let _ = engine.stop();
}

/// `igtl:HOST:PORT` with `--transform ProbeToTracker` and a config: frames are posed by
/// the TRANSFORM at their time stamp chained with the config's ImageToProbe, on the
/// config's live grid; the spellings and the missing pieces are errors that say what to do.
#[test]
fn igtl_source_poses_frames_by_the_named_transform_and_the_configs_calibration() {
    use std::io::Write;

    use acquire::igtl::wire::{encode, image_content, transform_content};
    use acquire::igtl::TestServer;

    use crate::sources::{self, IgtlSpec, SourceOptions, SourceSpec};

    assert!("igtl:localhost".parse::<SourceSpec>().is_err());
    assert!("igtl::18944".parse::<SourceSpec>().is_err());
    let parsed: SourceSpec = "igtl:localhost:18944".parse().expect("spec");
    assert_eq!(parsed.to_string(), "igtl:localhost:18944");

    let dir = fresh_dir("igtl");
    let cfg = dir.join("live.xml");
    std::fs::write(
        &cfg,
        r#"<PlusConfiguration version="2.1"><CoordinateDefinitions>
             <Transform From="Image" To="Probe" Matrix="0.2 0 0 -5  0 0.2 0 1  0 0 0.2 0  0 0 0 1"/>
           </CoordinateDefinitions>
           <VolumeReconstruction OutputSpacing="1 1 1" OutputOrigin="-20 -20 -20" OutputExtent="0 40 0 40 0 40"/>
           </PlusConfiguration>"#,
    )
    .expect("config");
    let server = TestServer::new().expect("server");
    let address = server.address.clone();
    let probe_to_tracker = |k: usize| geom::Mat4::translation(Vec3::new(0.0, 0.0, -10.0 + 2.0 * k as f64));
    // The server keeps the connection open until the test has what it checks.
    let (done_tx, done_rx) = crossbeam_channel::bounded::<()>(1);
    let script = std::thread::Builder::new()
        .name("igtl-test-server".into())
        .spawn(move || {
            let mut c = server.accept().expect("client");
            for k in 0..10 {
                let t = 10.0 + k as f64 * 0.04;
                let m = encode("TRANSFORM", "ProbeToTracker", t, &transform_content(&probe_to_tracker(k)));
                c.write_all(&m).expect("send");
                let px = vec![(100 + k) as u8; 40 * 30];
                c.write_all(&encode("IMAGE", "Image", t, &image_content(40, 30, &px, &geom::Mat4::IDENTITY)))
                    .expect("send");
                std::thread::sleep(Duration::from_millis(40));
            }
            // One more sample after the last frame.
            let m = encode("TRANSFORM", "ProbeToTracker", 10.4, &transform_content(&probe_to_tracker(10)));
            c.write_all(&m).expect("send");
            let _ = done_rx.recv_timeout(PATIENCE);
        })
        .expect("thread");
    let spec = SourceSpec::Igtl(IgtlSpec { address, image_device: None, transform: Some("ProbeToTracker".into()) });
    // Without a config the transform cannot place the image.
    let e = sources::open(&spec, &SourceOptions::default()).err().expect("needs a config");
    assert!(e.to_string().contains("--config"), "{e}");
    let options = SourceOptions { config: Some(cfg.clone()), ..SourceOptions::default() };
    let opened = sources::open(&spec, &options).expect("opens");
    assert_eq!(opened.grid.dims, [41, 41, 41]);
    assert_eq!(opened.grid.origin_mm, Vec3::new(-20.0, -20.0, -20.0));
    let render = RenderSettings {
        camera: Camera::framing(&opened.grid.bounds(), 32, 24),
        tf: TransferFunction::default(),
        shading: Shading::Value,
        mode: CompositeMode::Over,
        step_voxels: 1.0,
        clipping: Clipping::DBuffer,
        cache: CacheKind::Linear,
        sampling: Default::default(),
    };
    let (on_update, updates) = updates_channel();
    let (engine, guard) = opened.start(render, on_update).expect("engine");
    let out = wait_for(&engine, &updates, "10 frames handled", |o| {
        o.metrics.inserted + o.metrics.rejected + o.metrics.gated >= 10
    });
    assert_eq!(out.metrics.inserted, 10, "every frame posed and inserted: {:?}", out.metrics);
    assert_eq!(out.metrics.rejected, 0, "{:?}", out.metrics);
    let f = out.frame.as_ref().expect("a frame");
    let k = (f.pixels[0] - 100) as f64;
    let m = f.reference_from_image.expect("posed");
    // ProbeToTracker(k) * ImageToProbe: x spacing 0.2, origin (-5, 1, -10 + 2k).
    assert!((m.m[0][0] - 0.2).abs() < 1e-6 && (m.m[0][3] + 5.0).abs() < 1e-5, "{m:?}");
    assert!((m.m[2][3] - (-10.0 + 2.0 * k)).abs() < 1e-3, "frame {k}: {m:?}");
    assert!(guard.igtl().is_some_and(|c| c.transforms.load(std::sync::atomic::Ordering::Relaxed) >= 10));
    let _ = done_tx.send(());
    script.join().expect("server");
    let _ = engine.stop();
    let _ = std::fs::remove_dir_all(&dir);
}

/// A frame source that panics on its third frame.
struct PanickingSource(u64);

impl acquire::FrameSource for PanickingSource {
    fn next_frame(&mut self, _stop: &std::sync::atomic::AtomicBool) -> Option<acquire::Frame> {
        self.0 += 1;
        assert!(self.0 < 3, "a source that breaks");
        Some(posed_frame(self.0, 50.0 + self.0 as f64))
    }
}

/// Frame `number`, 8 x 8 pixels of 100, 30 ms after the one before, posed at height `y_mm`.
fn posed_frame(number: u64, y_mm: f64) -> acquire::Frame {
    acquire::Frame {
        number,
        time_secs: number as f64 * 0.03,
        width: 8,
        height: 8,
        pixels: vec![100; 64],
        reference_from_image: Some(geom::Mat4::translation(Vec3::new(300.0, y_mm, 100.0))),
    }
}

/// A pipeline thread that dies ends the wait at once and is reported by `stop` as an
/// error naming the thread (it used to look like a source that ended, or hang).
#[test]
fn a_dying_frame_source_is_reported_not_waited_for() {
    let cal = small_arm();
    let scanner = ScannerModel { fps: 25.0, height: 90, ..ScannerModel::default() };
    let sources = Sources { frames: Box::new(PanickingSource(0)), poses: None };
    let engine =
        Engine::start(config(&cal, &scanner, Duration::ZERO), sources, Clock::new(), Box::new(|| {})).expect("engine");
    let ended = engine.wait(Some(1000), Some(PATIENCE.as_secs_f64()));
    assert_eq!(ended, WaitEnd::SourceEnded, "the wait ends when the source dies");
    assert_died(engine, "frame-source", "a source that breaks");
}

/// Stops `engine` and checks it reports the death of thread `thread` with a panic message
/// holding `says`.
fn assert_died(engine: Engine, thread: &str, says: &str) {
    match engine.stop().1 {
        Err(EngineError::Died { name, message }) => {
            assert_eq!(name, thread);
            assert!(message.contains(says), "{message}");
        }
        other => panic!("expected the death of {thread}, got {:?}", other.map(|r| r.records.len())),
    }
}

/// A frame source that never ends, its frames posed at eight heights 1 mm apart in turn.
struct EndlessSource(u64);

impl acquire::FrameSource for EndlessSource {
    fn next_frame(&mut self, stop: &std::sync::atomic::AtomicBool) -> Option<acquire::Frame> {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return None;
        }
        self.0 += 1;
        Some(posed_frame(self.0, 50.0 + (self.0 % 8) as f64))
    }
}

/// A worker that dies ends a wait for frames at once, with no time limit (it used to wait
/// for frames that would never be counted), and `stop` reports it by name.
#[test]
fn a_dying_worker_is_reported_not_waited_for() {
    let cal = small_arm();
    let scanner = ScannerModel { fps: 25.0, height: 90, ..ScannerModel::default() };
    let sources = Sources { frames: Box::new(EndlessSource(0)), poses: None };
    let on_update = Box::new(|| panic!("an update that breaks"));
    let engine =
        Engine::start(config(&cal, &scanner, Duration::ZERO), sources, Clock::new(), on_update).expect("engine");
    assert_eq!(engine.wait(Some(u64::MAX), None), WaitEnd::WorkerEnded);
    assert_died(engine, "worker", "an update that breaks");
}

/// The brick histogram, read again only where updates changed the volume, equals a full
/// pass over the volume after every update, for every method, on a grid whose size is no
/// multiple of the brick; after a reset (every brick marked) it is empty again.
#[test]
fn brick_histogram_follows_updates_exactly() {
    use geom::Mat4;
    let grid = Grid::new(Vec3::ZERO, Vec3::new(0.5, 0.5, 0.5), [37, 21, 45]).expect("grid");
    let px: Vec<u8> = (0..40 * 40).map(|i| ((i * 37) % 251 + 3) as u8).collect();
    for kind in recon::MethodKind::ALL {
        let rec = recon::Reconstructor::new(grid, ReconParams::with_method(kind.with_defaults(Default::default()), 2))
            .expect("recon");
        let settings = RenderSettings {
            camera: Camera::framing(&grid.bounds(), 24, 20),
            tf: TransferFunction::default(),
            shading: Default::default(),
            mode: Default::default(),
            step_voxels: 1.0,
            clipping: Default::default(),
            cache: Default::default(),
            sampling: Default::default(),
        };
        let mut core = Incremental::new(rec, settings);
        core.full();
        let mut bricks = crate::overlay::BrickHistogram::new(grid.dims);
        for n in 0..12u64 {
            // Slices sweeping along y, tilting, one repeated.
            let y = 1.0 + (n.min(10) as f64) * 0.8;
            let t = 0.3 * ((n as f64) * 0.9).sin();
            let x = Vec3::new(0.5, 0.0, t * 0.5);
            let yv = Vec3::new(0.0, t * 0.2, 0.5);
            let m = Mat4::from_axes(x, yv, x.cross(yv).normalized() * 0.5, Vec3::new(0.5, y, 0.5));
            let f = recon::Frame { number: n, width: 40, height: 40, pixels: &px, reference_from_image: m };
            let out = core.insert_all(std::slice::from_ref(&f));
            bricks.mark(&out.voxels);
            let full = crate::overlay::histogram(core.recon().buffer());
            let h = bricks.refresh(core.recon().buffer());
            assert_eq!(h, &full[..], "{} after frame {n}", kind.name());
        }
        assert!(bricks.refresh(core.recon().buffer()).iter().sum::<u64>() > 0, "{}: something reached", kind.name());
        core.reset_unrendered();
        bricks.mark_all();
        assert_eq!(bricks.refresh(core.recon().buffer()).iter().sum::<u64>(), 0, "{} after a reset", kind.name());
    }
}

/// A consumer that copies only the `changed` rect of each output it takes (as the UI's
/// texture upload does) holds the worker's image exactly, through a live sweep and a view
/// change (a new size: the whole image).
#[test]
fn changed_rects_cover_every_changed_pixel() {
    let Small { engine, rig: _rig, updates } = start_small(Duration::ZERO);
    let (mut copy, mut size, mut version) = (Vec::<u8>::new(), (0, 0), 0);
    let (mut partial, mut updates_seen, mut partial_after_resize) = (0, 0, 0);
    let t0 = Instant::now();
    let mut resized = false;
    // Partial updates of the live sweep, then a view change to a new size, then partial
    // updates at that size.
    while !(size == (80, 60) && partial_after_resize >= 3) {
        assert!(t0.elapsed() < PATIENCE, "{partial} partial uploads of {updates_seen}, size {size:?}");
        if !resized && partial >= 12 {
            resized = true;
            let mut s = engine.output().settings.expect("settings");
            s.camera = Camera::framing(&engine.output().grid.expect("grid").bounds(), 80, 60);
            engine.send(SettingsChange::Render(Box::new(s))).expect("sent");
        }
        let Some(out) = engine.take_output_if_newer(version) else {
            let _ = updates.recv_timeout(Duration::from_millis(50));
            continue;
        };
        version = out.version;
        match out.changed {
            Some([x0, y0, x1, y1]) if (out.width, out.height) == size && !out.preview => {
                for y in y0..y1 {
                    let r = (y * out.width + x0) * 4..(y * out.width + x1) * 4;
                    copy[r.clone()].copy_from_slice(&out.image[r]);
                }
                partial += 1;
                if size == (80, 60) {
                    partial_after_resize += 1;
                }
            }
            _ => {
                copy = out.image.clone();
                size = (out.width, out.height);
            }
        }
        updates_seen += 1;
        assert!(copy == out.image, "version {}: the copied rects miss changed pixels", out.version);
    }
    let _ = engine.stop();
    assert!(partial > 10 && updates_seen > partial, "partial uploads {partial} of {updates_seen}");
}

#[test]
fn changed_rect_and_union() {
    let a = vec![0u8; 5 * 3 * 4];
    let mut b = a.clone();
    assert_eq!(crate::types::changed_rect(&a, &b, 5), [0; 4]);
    b[(5 + 3) * 4 + 2] = 9; // pixel (3, 1): row 1 of 5 pixels
    b[(2 * 5 + 1) * 4] = 9; // pixel (1, 2)
    assert_eq!(crate::types::changed_rect(&a, &b, 5), [1, 1, 4, 3]);
    use crate::types::union_rect;
    assert_eq!(union_rect(Some([0; 4]), Some([1, 1, 4, 3])), Some([1, 1, 4, 3]));
    assert_eq!(union_rect(Some([2, 0, 3, 1]), Some([1, 1, 4, 3])), Some([1, 0, 4, 3]));
    assert_eq!(union_rect(None, Some([1, 1, 4, 3])), None);
    assert_eq!(union_rect(Some([1, 1, 4, 3]), None), None);
}

/// A live run's timings add up: per frame, waiting for the tracker + queued + the update
/// is its latency; per update, the reconstruction and render stages fit in its total,
/// which fits in the update's span; and every accepted frame has its latency (none lost),
/// with a worker slow enough to merge.
#[test]
fn live_timings_add_up_and_no_accepted_frame_is_lost() {
    let Small { engine, rig: _rig, updates } = start_small(Duration::from_millis(120));
    wait_for(&engine, &updates, "merged updates", |o| o.metrics.merged > 0 && o.metrics.inserted >= 20);
    let (out, result) = engine.stop();
    let records = result.expect("worker result").records;
    let m = out.metrics;
    assert!(m.merged > 0, "the slowed worker merged");
    let timed: usize = records.iter().map(|r| r.latency_ms.len()).sum();
    assert_eq!(timed as u64, m.inserted, "every inserted frame has a latency");
    assert_eq!(m.inserted, m.accepted, "every accepted frame was inserted");
    for r in &records {
        let s = r.stages;
        let stages = r.recon_ms + s.shade_ms + s.clip_ms + s.sample_ms + s.composite_ms;
        assert!(stages <= r.total_ms + 1e-6, "stages {stages} > total {}", r.total_ms);
        assert!(r.total_ms <= r.update_ms + 1e-6, "total {} > update span {}", r.total_ms, r.update_ms);
        assert_eq!((r.sync_ms.len(), r.queue_ms.len()), (r.latency_ms.len(), r.latency_ms.len()));
        for ((l, sy), q) in r.latency_ms.iter().zip(&r.sync_ms).zip(&r.queue_ms) {
            assert!(*sy >= 0.0 && *q >= 0.0, "sync {sy}, queue {q}");
            assert!((sy + q + r.update_ms - l).abs() < 1e-6, "{sy} + {q} + {} != {l}", r.update_ms);
        }
    }
}

/// After the first full render the ray cache holds no ray; updates fill the rays they
/// sample and the live worker fills the rest between frames, so that during the sweep
/// the published count of unfilled rays reaches 0 (it stays above 0 without the idle
/// steps: the updates alone leave the rays that cross only hidden blocks).
#[test]
fn a_live_worker_fills_the_ray_cache_between_frames() {
    let Small { engine, rig: _rig, updates } = start_small(Duration::ZERO);
    // Fails (after PATIENCE, printing the metrics) without the idle fill steps.
    wait_for(&engine, &updates, "ray cache filled during the sweep", |o| {
        o.metrics.updates >= 5 && o.metrics.cache_unfilled_rays == 0
    });
    let (out, _) = engine.stop();
    assert_eq!(out.metrics.inserted, out.metrics.accepted, "no accepted frame lost");
}

/// A recording stopped while the worker is behind still replays every frame it holds
/// that sync accepted (those the worker had not yet merged come last, one step each).
#[test]
fn a_recording_stopped_behind_the_worker_replays_every_accepted_frame() {
    let dir = fresh_dir("engine-behind");
    let path = dir.join("behind.mcap");
    let (engine, status) = record_small(&path, Duration::from_millis(400), 20, 5);
    assert!(status.error.is_none(), "{status:?}");
    let s = crate::session::open_session(&path).expect("session");
    let accepted: Vec<u64> = s
        .session
        .frames
        .iter()
        .filter(|f| f.meta.outcome == formats::session::FrameOutcome::Accepted)
        .map(|f| f.meta.number)
        .collect();
    let named: std::collections::HashSet<u64> = s.session.updates.iter().flat_map(|b| b.frames.clone()).collect();
    assert!(
        accepted.iter().any(|n| !named.contains(n)),
        "the worker was behind when recording stopped: {} accepted, all named by a boundary",
        accepted.len()
    );
    let replayed: Vec<u64> = s.replay_frames().iter().map(|f| f.number).collect();
    assert_eq!(replayed, accepted, "every accepted frame, in order");
    drop(engine);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A session whose frames were all held back (gated) opens, replays nothing, and says why
/// in its notice; its accepted frames, once marked so again, replay and clear the notice.
#[test]
fn a_session_with_no_accepted_frame_says_why_it_replays_nothing() {
    use formats::session::{FrameOutcome, SessionCompression, SessionWriter};
    let dir = fresh_dir("engine-gated");
    let recorded = dir.join("recorded.mcap");
    let (engine, status) = record_small(&recorded, Duration::ZERO, 20, 5);
    assert!(status.error.is_none(), "{status:?}");
    drop(engine);
    let s = crate::session::open_session(&recorded).expect("session");
    assert!(s.session.frames.iter().any(|f| f.meta.outcome == FrameOutcome::Accepted), "frames were accepted");
    // The same frames, every one gated, and no merge boundary.
    let copy = |name: &str, outcome: Option<FrameOutcome>| {
        let path = dir.join(name);
        let mut w = SessionWriter::create(&path, &s.session.header, SessionCompression::None).expect("create");
        for f in &s.session.frames {
            let meta = formats::session::FrameMeta { outcome: outcome.unwrap_or(f.meta.outcome), ..f.meta.clone() };
            w.frame(&meta, &f.pixels).expect("frame");
        }
        w.finish().expect("finish");
        path
    };
    let gated = copy("gated.mcap", Some(FrameOutcome::Gated));
    let opened = sources::open(&SourceSpec::Replay(gated.clone()), &SourceOptions::default()).expect("opens");
    let notice = opened.guard.notice().expect("a notice").to_string();
    let n = s.session.frames.len();
    assert!(notice.contains(&gated.display().to_string()), "{notice}");
    assert!(notice.contains(&format!("no accepted frame to replay (of {n} recorded")), "{notice}");
    let as_recorded = copy("as-recorded.mcap", None);
    let opened = sources::open(&SourceSpec::Replay(as_recorded), &SourceOptions::default()).expect("opens");
    assert!(opened.guard.notice().is_none(), "{:?}", opened.guard.notice());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A transfer-function edit goes without the half-resolution preview only when the ray
/// cache answers it with at most a quarter of the rays left to cast: not before the cache
/// exists (after the full render), not while it holds few rays yet (the first update
/// after a view change), not for an edit that shows values the old function hid (a full
/// cast), and not with Phong; once the cache is filled, an edit that hides as much as
/// before goes without, and the renderer then indeed recomposites it (the cache kept).
#[test]
fn tf_edits_are_previewed_unless_the_ray_cache_answers_them() {
    use crate::worker::tf_edit_in_place;
    use geom::Mat4;
    let grid = Grid::new(Vec3::ZERO, Vec3::new(0.5, 0.5, 0.5), [37, 21, 45]).expect("grid");
    let px: Vec<u8> = (0..40 * 40).map(|i| ((i * 37) % 251 + 3) as u8).collect();
    let base = RenderSettings {
        camera: Camera::framing(&grid.bounds(), 40, 32),
        tf: TransferFunction::default(),
        shading: Shading::Value,
        mode: Default::default(),
        step_voxels: 1.0,
        clipping: Default::default(),
        cache: Default::default(),
        sampling: Default::default(),
    };
    // Hides at least what the default hides; shows more (its transparent range ends lower).
    let mut hides = base.tf.clone();
    hides.opacity.iter_mut().for_each(|p| p[1] *= 0.5);
    let mut shows = base.tf.clone();
    shows.opacity[1][0] = 1.0;
    let (hides, shows) = (RenderSettings { tf: hides, ..base.clone() }, RenderSettings { tf: shows, ..base.clone() });
    for shading in [Shading::Value, Shading::Phong(Default::default())] {
        let settings = RenderSettings { shading, ..base.clone() };
        let with = |s: &RenderSettings| RenderSettings { shading, ..s.clone() };
        let rec = recon::Reconstructor::new(grid, ReconParams::with_method(Method::BACKWARD, 2)).expect("recon");
        let mut core = Incremental::new(rec, settings);
        core.full();
        assert!(!tf_edit_in_place(core.renderer(), &with(&hides)), "{shading:?}: no cache yet");
        for n in 0..6u64 {
            // Slices across the grid, sweeping along y; the first covers a third of it.
            let y = 2.0 + n as f64 * 0.7;
            let (x, yv) = (Vec3::new(if n == 0 { 0.15 } else { 0.45 }, 0.0, 0.0), Vec3::new(0.0, 0.0, 0.55));
            let m = Mat4::from_axes(x, yv, x.cross(yv).normalized() * 0.5, Vec3::new(0.5, y, 0.5));
            let f = recon::Frame { number: n, width: 40, height: 40, pixels: &px, reference_from_image: m };
            core.insert(&f).expect("insert");
            let r = core.renderer();
            if n == 0 && shading == Shading::Value {
                // The first update filled only the rays through its slice.
                let rays = r.spans().count.iter().filter(|&&c| c > 0).count();
                assert!(r.cache_unfilled() * 4 > rays, "{} of {rays} rays unfilled", r.cache_unfilled());
                assert!(r.recomposites_tf_edit(&hides), "the cache could answer it");
            }
            if n == 0 {
                assert!(!tf_edit_in_place(r, &with(&hides)), "{shading:?}: most rays to cast, or a full cast");
            }
        }
        core.prepare_cache();
        assert!(!tf_edit_in_place(core.renderer(), &with(&shows)), "{shading:?}: shows more, a full cast");
        assert_eq!(tf_edit_in_place(core.renderer(), &with(&hides)), shading == Shading::Value, "{shading:?}: filled");
        if shading == Shading::Value {
            assert!(core.reconfigure(hides.clone()), "the renderer's state kept");
            assert_eq!(core.renderer().cache_unfilled(), 0);
            assert!(core.renderer().cache_bytes() > 0, "recomposited in place: the cache kept");
        }
    }
}

/// Inserts `frames` one by one into a fresh volume of `grid` by every method, keeping the
/// three orthogonal slice views (and an oblique one) live as the worker does; after every
/// frame each equals a full reslice of the volume, its unreached mask included.
fn slices_follow_every_frame(what: &str, grid: Grid, frames: &[(geom::Mat4, Vec<u8>)], width: usize, height: usize) {
    use render::reslice::{reslice, Plane};
    let centre = (grid.bounds().min + grid.bounds().max) * 0.5;
    let mut views = SliceViews::orthogonal(&grid, centre);
    let u = Vec3::new(1.0, 0.3, 0.2).normalized();
    let v = (Vec3::new(0.0, 0.2, 1.0) - u * Vec3::new(0.0, 0.2, 1.0).dot(u)).normalized();
    views.planes.push(Plane { centre_mm: centre, u, v, spacing_mm: [0.7, 0.9], width: 80, height: 70 });
    for kind in recon::MethodKind::ALL {
        let params = ReconParams::with_method(kind.with_defaults(Default::default()), 2);
        let mut rec = recon::Reconstructor::<u8>::new(grid, params).expect("recon");
        let mut live = crate::slices::LiveSlices::default();
        live.set(Some(views.clone()), rec.buffer());
        let mut reached_any = false;
        for (n, (pose, pixels)) in frames.iter().enumerate() {
            let f = recon::Frame { number: n as u64, width, height, pixels, reference_from_image: *pose };
            let Ok(out) = rec.insert(&f) else { continue };
            let Some(dirty) = out.dirty else { continue };
            live.update(rec.buffer(), &dirty.voxels);
            let vol = volume_view(rec.buffer());
            for (k, image) in live.images.iter().enumerate() {
                let full = reslice(&vol, Some(&rec.buffer().acc), &image.plane, views.interp, None);
                assert!(*image.slice == full, "{what} {}: view {k} after frame {n}", kind.name());
                reached_any |= full.reached_count() > 0;
            }
        }
        assert!(reached_any, "{what} {}: the frames reached the slices", kind.name());
        // A reset: every view resliced in full, nothing reached.
        let empty = recon::Reconstructor::<u8>::new(grid, params).expect("recon");
        live.refresh_all(empty.buffer());
        assert!(live.images.iter().all(|i| i.slice.reached_count() == 0));
    }
}

/// Incremental == full reslice after every frame: the simulated rig's sweep.
#[test]
fn live_slices_equal_a_full_reslice_after_every_sim_frame() {
    use acquire::scanner::{live_scene, SimScanner};
    let cal = ArmCalibration::default_arm();
    let model = ScannerModel::default();
    let scanner =
        SimScanner::new(live_scene(), cal.clone(), acquire::arm::default_sweep(12.0), Default::default(), model);
    let grid = crate::sources::live_grid(&cal, &model, 1.5).expect("grid");
    let frames: Vec<(geom::Mat4, Vec<u8>)> = (0..24)
        .map(|k| {
            let pose = scanner.tracker_from_image_at(k as f64 / 4.0);
            (pose, scanner.image(&pose))
        })
        .collect();
    slices_follow_every_frame("sim", grid, &frames, cal.image.width, model.height);
}

/// Incremental == full reslice after every frame: a PLUS recording (the N-wire sweep) in
/// PLUS's own output grid.
#[test]
fn live_slices_equal_a_full_reslice_after_every_plus_frame() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .map(|a| a.join("shared/data/plus"))
        .find(|p| p.is_dir())
        .expect("shared/data/plus beside an ancestor of the crate");
    let config = formats::PlusConfig::read(&dir.join("NwirePhantomFreehand_LN_MEAN.xml")).expect("config");
    let seq = formats::read_sequence(&dir.join("NwirePhantomFreehand.igs.mha")).expect("sequence");
    let (frames, grid) = crate::sequence::replay_frames(&config, &seq).expect("frames");
    let posed: Vec<(geom::Mat4, Vec<u8>)> =
        frames.iter().filter_map(|f| f.reference_from_image.map(|m| (m, f.pixels.clone()))).collect();
    assert!(posed.len() > 10, "{} posed frames", posed.len());
    slices_follow_every_frame("PLUS N-wire", grid, &posed, seq.width, seq.height);
}

/// The live worker keeps the slice views it is asked for: after a sweep and at its stop,
/// the published slices equal a full reslice of the final volume; a pick through the
/// middle of the image answers a point inside the grid or nothing.
#[test]
fn the_worker_publishes_live_slices_and_answers_picks() {
    use render::reslice::reslice;
    let small = start_small(Duration::ZERO);
    let grid = small.wait("the first image", |o| o.grid.is_some()).grid.expect("grid");
    let centre = (grid.bounds().min + grid.bounds().max) * 0.5;
    let views = SliceViews { probe: true, ..SliceViews::orthogonal(&grid, centre) };
    small.engine.send(Command::Slices(Some(views.clone()))).expect("sent");
    let o = small.wait("slices over inserted frames", |o| {
        o.slices.len() == 3 && o.probe_slice.is_some() && o.metrics.inserted >= 40
    });
    assert_eq!(o.slices.iter().map(|s| s.plane).collect::<Vec<_>>(), views.planes);
    let (tx, rx) = crossbeam_channel::bounded(1);
    small.engine.send(Command::Pick { x: 32, y: 24, reply: tx }).expect("sent");
    let pick = rx.recv_timeout(PATIENCE).expect("the worker answers a pick");
    if let Some(p) = pick {
        let b = grid.bounds();
        assert!((0..3).all(|a| p.point_mm.get(a) >= b.min.get(a) - 1e-6 && p.point_mm.get(a) <= b.max.get(a) + 1e-6));
    }
    let (out, result) = small.engine.stop();
    let rec = result.expect("volume").recon;
    let vol = volume_view(rec.buffer());
    assert!(out.slices.iter().any(|s| s.slice.reached_count() > 0), "the sweep reached a slice");
    for s in &out.slices {
        let full = reslice(&vol, Some(&rec.buffer().acc), &s.plane, views.interp, None);
        assert!(*s.slice == full, "published slice differs from a full reslice");
    }
    // The probe plane is the newest frame's plane, resliced from the volume after it.
    let probe = out.probe_slice.expect("probe plane");
    let frame = out.frame.expect("a frame");
    assert_eq!(Some(probe.plane), crate::slices::probe_plane(&frame));
    let full = reslice(&vol, Some(&rec.buffer().acc), &probe.plane, views.interp, None);
    assert!(*probe.slice == full);
    // Reached around the frame's own pixels (a pixel needs its whole trilinear cell reached,
    // so where the sweep has not yet passed beyond the frame some are not).
    assert!(full.reached_count() > 0, "the frame's own plane is reached");
}

/// The probe plane covers the frame: centred on its middle pixel, rows along the image's
/// x, pixel spacing the image's (coarser for a frame larger than 256 pixels, the same area).
#[test]
fn the_probe_plane_is_the_frames_plane() {
    let m = geom::Mat4::from_axes(
        Vec3::new(0.0, 0.3, 0.0),
        Vec3::new(0.0, 0.0, -0.4),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(10.0, 20.0, 30.0),
    );
    for (w, h, k) in [(100, 80, 1), (512, 300, 2)] {
        let f = acquire::Frame {
            number: 0,
            time_secs: 0.0,
            width: w,
            height: h,
            pixels: vec![0; w * h],
            reference_from_image: Some(m),
        };
        let p = crate::slices::probe_plane(&f).expect("plane");
        let c = m.transform_point(Vec3::new(0.5 * (w - 1) as f64, 0.5 * (h - 1) as f64, 0.0));
        assert!((p.centre_mm - c).length() < 1e-9);
        assert!(
            (p.u - Vec3::new(0.0, 1.0, 0.0)).length() < 1e-12 && (p.v - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-12
        );
        assert_eq!((p.width, p.height), (w.div_ceil(k), h.div_ceil(k)));
        assert!((p.spacing_mm[0] - 0.3 * k as f64).abs() < 1e-12 && (p.spacing_mm[1] - 0.4 * k as f64).abs() < 1e-12);
    }
    let none = acquire::Frame {
        number: 0,
        time_secs: 0.0,
        width: 4,
        height: 4,
        pixels: vec![0; 16],
        reference_from_image: None,
    };
    assert_eq!(crate::slices::probe_plane(&none), None);
}

/// Rulers are a recorded settings change: the session's last list is what it reports (a
/// ruler added, another added, the first deleted).
#[test]
fn rulers_are_recorded_with_the_session() {
    use formats::markups::Ruler;
    let dir = fresh_dir("rulers");
    let path = dir.join("rulers.mcap");
    let small = start_small(Duration::ZERO);
    small.engine.start_recording(&path, Default::default()).expect("recording starts");
    let engine = &small.engine;
    small.wait("recorded frames", |_| engine.recording().is_some_and(|r| r.frames >= 3));
    let r1 = Ruler { name: "L1".into(), points_mm: [[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]] };
    let r2 = Ruler { name: "L2".into(), points_mm: [[1.0, 1.0, 1.0], [1.0, 1.0, 9.0]] };
    for list in [vec![r1.clone()], vec![r1, r2.clone()], vec![r2.clone()]] {
        small.engine.send(SettingsChange::Rulers(list)).expect("sent");
    }
    // Commands are applied before the next update: two updates later all three are.
    let before = small.engine.output().metrics.updates;
    small.wait("two updates after the changes", |o| o.metrics.updates >= before + 2);
    small.engine.stop_recording().expect("a recording ran");
    let s = crate::session::open_session(&path).expect("session");
    assert_eq!(s.rulers(), vec![r2.clone()]);
    let recorded = s.changes().iter().filter(|(_, c)| matches!(c, SettingsChange::Rulers(_))).count();
    assert_eq!(recorded, 3);
    // Replayed, the session hands its measurements to the app with its frames.
    drop(small);
    let opened = crate::sources::open(&SourceSpec::Replay(path.clone()), &SourceOptions::default()).expect("replay");
    assert_eq!(opened.guard.rulers(), &[r2][..]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A calibration sent while running poses the frames after it (their Image -> Reference
/// takes the new pixel size) and is recorded with the session; one that cannot pose
/// frames is refused and the old one stays.
#[test]
fn a_calibration_applies_to_the_frames_after_it_and_is_recorded() {
    let dir = fresh_dir("calibration");
    let path = dir.join("calibrated.mcap");
    let small = start_small(Duration::ZERO);
    small.engine.start_recording(&path, Default::default()).expect("recording starts");
    small.wait("accepted frames", |o| o.metrics.accepted >= 3);
    let bad = SettingsChange::Calibration { probe_from_image: geom::Mat4::scale(geom::Vec3::ZERO), latency_secs: 0.0 };
    small.engine.send(bad).expect("sent");
    small.wait("the refusal", |o| o.error.as_ref().is_some_and(|e| e.to_string().contains("calibration")));
    let pixel_mm = |o: &Output| o.frame.as_ref().and_then(|f| f.reference_from_image).map(|m| m.column(0).length());
    let old = pixel_mm(&small.engine.output()).expect("a posed frame");
    assert!((old - 0.2).abs() > 0.01, "the rig's own pixel is not 0.2 mm ({old})");
    let probe_from_image = geom::Mat4::scale(geom::Vec3::new(0.2, 0.2, 0.2));
    small.engine.send(SettingsChange::Calibration { probe_from_image, latency_secs: 0.01 }).expect("sent");
    small.wait("a frame posed with the new calibration", |o| pixel_mm(o).is_some_and(|p| (p - 0.2).abs() < 1e-9));
    small.engine.stop_recording().expect("a recording ran");
    let s = crate::session::open_session(&path).expect("session");
    let recorded: Vec<_> = s
        .changes()
        .iter()
        .filter_map(|(_, c)| matches!(c, SettingsChange::Calibration { .. }).then_some(c.clone()))
        .collect();
    assert_eq!(recorded, vec![SettingsChange::Calibration { probe_from_image, latency_secs: 0.01 }]);
    drop(small);
    let _ = std::fs::remove_dir_all(&dir);
}
