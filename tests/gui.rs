//! The real app in `egui_kittest` on a CPU wgpu adapter (Mesa lavapipe): it streams from
//! the simulated scanner, the 3-D image changes as slices arrive, the controls, the mouse
//! (orbit, TF points) and the shortcuts reach the worker, the volume exports, and a replay
//! of real PLUS data ends in a fixed window (snapshot).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use echo3d::gui::slices::{Layout, Pane};
use echo3d::gui::{EchoApp, StartOptions};
use eframe::egui;
use egui_kittest::kittest::Queryable;
use egui_kittest::{Harness, SnapshotOptions};
use engine::SourceSpec;
use render::ViewSpec;

/// How long a test waits for the app before it fails: only a hang (or a broken app)
/// reaches it, on any machine and under any load; never a measure.
const PATIENCE: Duration = Duration::from_secs(180);

/// Steps the app until `done` holds (false after [`PATIENCE`]).
fn wait_until(h: &mut Harness<'_, Gui>, mut done: impl FnMut(&EchoApp) -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < PATIENCE {
        h.step();
        if done(h.state()) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

fn settings(a: &EchoApp) -> Option<&render::RenderSettings> {
    a.output().settings.as_ref()
}

/// Drags with the primary button from `from` by `by` points, in small moves.
fn drag(h: &mut Harness<'_, Gui>, from: egui::Pos2, by: egui::Vec2) {
    h.hover_at(from);
    h.step();
    h.drag_at(from);
    h.step();
    for k in 1..=4 {
        h.hover_at(from + by * (k as f32 / 4.0));
        h.step();
    }
    h.drop_at(from + by);
    h.step();
}

/// A click with the primary button at `at` (pointer down and up without moving).
fn click(h: &mut Harness<'_, Gui>, at: egui::Pos2) {
    h.hover_at(at);
    h.step();
    h.drag_at(at);
    h.step();
    h.drop_at(at);
    h.step();
}

/// Two clicks at `at` on consecutive passes (within egui's double-click delay when the
/// harness steps its clock by less than a tenth of a second).
fn double_click(h: &mut Harness<'_, Gui>, at: egui::Pos2) {
    h.hover_at(at);
    h.step();
    for _ in 0..2 {
        for pressed in [true, false] {
            let button = egui::PointerButton::Primary;
            h.event(egui::Event::PointerButton { pos: at, button, pressed, modifiers: Default::default() });
        }
        h.step();
    }
    // Past the double-click delay: the next click is a single one again.
    h.run_steps(12);
}

/// The app in a harness: made on the harness's first frame, with its context, then one
/// `EchoApp::show` a frame (what eframe's `App::ui` does).
struct Gui {
    app: Option<EchoApp>,
    make: Option<MakeApp>,
}

/// Makes the app with the harness's context.
type MakeApp = Box<dyn FnOnce(&egui::Context) -> EchoApp>;

impl std::ops::Deref for Gui {
    type Target = EchoApp;
    fn deref(&self) -> &EchoApp {
        self.app.as_ref().expect("the app is made on the first frame")
    }
}

impl std::ops::DerefMut for Gui {
    fn deref_mut(&mut self) -> &mut EchoApp {
        self.app.as_mut().expect("the app is made on the first frame")
    }
}

/// A `size` harness on the CPU wgpu adapter running the app `make` returns.
fn harness(size: [f32; 2], make: impl FnOnce(&egui::Context) -> EchoApp + 'static) -> Harness<'static, Gui> {
    harness_with_dt(size, 0.25, make)
}

/// [`harness`] whose every pass advances egui's clock by `step_secs` (egui_kittest's
/// default is 0.25 s, longer than egui's 0.3 s double-click delay spans in two clicks).
fn harness_with_dt(
    size: [f32; 2],
    step_secs: f32,
    make: impl FnOnce(&egui::Context) -> EchoApp + 'static,
) -> Harness<'static, Gui> {
    let gui = Gui { app: None, make: Some(Box::new(make)) };
    Harness::builder().with_size(size).with_step_dt(step_secs).wgpu().build_ui_state(
        |ui, gui: &mut Gui| {
            if let Some(make) = gui.make.take() {
                gui.app = Some(make(ui.ctx()));
            }
            if let Some(app) = gui.app.as_mut() {
                app.show(ui);
            }
        },
        gui,
    )
}

fn sim_app(size: [f32; 2]) -> Harness<'static, Gui> {
    let view = ViewSpec { width: 96, height: 72, ..ViewSpec::default() };
    harness(size, move |ctx| EchoApp::new(ctx, &view))
}

#[test]
fn app_streams_and_applies_controls() {
    let mut h = sim_app([1100.0, 800.0]);
    assert!(wait_until(&mut h, |a| a.output().version >= 1), "the first (empty) image");
    let empty = h.state().output().image.clone();
    assert!(wait_until(&mut h, |a| a.output().metrics.inserted >= 5), "frames reach the volume");
    // The sweep starts in water at one end of the doll; the image changes once it is reached.
    assert!(wait_until(&mut h, |a| a.output().image != empty), "the 3-D image changes as slices arrive");
    let before = h.state().output().image.clone();
    let n0 = h.state().output().metrics.inserted;
    assert!(wait_until(&mut h, |a| a.output().metrics.inserted >= n0 + 15 && a.output().image != before));
    let m = &h.state().output().metrics;
    assert!(m.acquired >= m.inserted && m.pose_samples > 0, "{m:?}");
    assert!(h.state().output().frame.is_some(), "the live B-mode frame");

    h.get_by_label("MIP").click();
    assert!(
        wait_until(&mut h, |a| settings(a).is_some_and(|s| s.mode == render::CompositeMode::Mip)),
        "the worker renders MIP"
    );
    h.get_by_label("Linear").click();
    assert!(
        wait_until(&mut h, |a| settings(a).is_some_and(|s| s.cache == render::CacheKind::Linear)),
        "the worker switched to the linear cache"
    );
    h.get_by_label("D-buffer").click();
    h.get_by_label("Cyrus-Beck").click();
    assert!(wait_until(&mut h, |a| settings(a).is_some_and(|s| s.clipping == render::Clipping::CyrusBeck)));
    // Keyboard: 1 = over compositing.
    h.key_press(egui::Key::Num1);
    assert!(wait_until(&mut h, |a| settings(a).is_some_and(|s| s.mode == render::CompositeMode::Over)));

    // A TF point dragged up: the worker gets the new TF and the image changes.
    let tf0 = settings(h.state()).expect("settings").tf.clone();
    let img0 = h.state().output().image.clone();
    let p = h.get_by_label("opacity point 2").rect().center();
    drag(&mut h, p, egui::vec2(0.0, -40.0));
    assert!(
        wait_until(&mut h, |a| settings(a).is_some_and(|s| s.tf.opacity[2][1] > tf0.opacity[2][1] + 0.1)),
        "the dragged opacity point reaches the worker"
    );
    assert!(wait_until(&mut h, |a| a.output().image != img0), "a more opaque TF changes the image");

    // Orbit: dragging the 3-D view turns the camera about its target; a full render follows.
    let cam0 = settings(h.state()).expect("settings").camera;
    let centre = egui::pos2(550.0, 400.0);
    drag(&mut h, centre, egui::vec2(60.0, 0.0));
    assert!(
        wait_until(&mut h, |a| settings(a).is_some_and(|s| s.camera.eye != cam0.eye)),
        "the worker renders the orbited view"
    );
    let cam1 = settings(h.state()).expect("settings").camera;
    assert!((cam1.target - cam0.target).length() < 1e-9);
    let (d0, d1) = ((cam0.eye - cam0.target).length(), (cam1.eye - cam1.target).length());
    assert!((d0 - d1).abs() < 1e-6 * d0, "orbit keeps the distance: {d0} vs {d1}");

    // A reconstruction slider is sent when let go: the worker gets the dragged max gap.
    let gap = |a: &EchoApp| match a.output().recon.map(|p| p.method) {
        Some(recon::Method::Backward { max_gap_mm }) => max_gap_mm,
        _ => f64::NAN,
    };
    assert_eq!(gap(h.state()), 10.0);
    // The slider and its number box share the label: the slider is the wider one.
    let r = h
        .get_all_by_label("max gap (mm)")
        .map(|n| n.rect())
        .max_by(|a, b| a.width().total_cmp(&b.width()))
        .expect("the max gap slider");
    drag(&mut h, egui::pos2(r.left() + 0.2 * r.width(), r.center().y), egui::vec2(0.5 * r.width(), 0.0));
    assert!(wait_until(&mut h, |a| gap(a) > 11.0), "max gap after the drag: {}", gap(h.state()));

    // Reconstruction method from its combo box: the worker restarts the volume with it.
    h.get_by_label("method").click();
    h.run_steps(3);
    h.get_by_label("Octahedral kernel").click();
    assert!(
        wait_until(&mut h, |a| a.output().recon.is_some_and(|p| matches!(p.method, recon::Method::Octahedral(_)))),
        "the worker reconstructs with the octahedral kernel"
    );

    // Undersampling overlay (U) and pause (Space).
    h.key_press(egui::Key::U);
    assert!(wait_until(&mut h, |a| a.output().overlay.is_some()), "overlay computed");
    h.key_press(egui::Key::Space);
    assert!(wait_until(&mut h, |a| a.output().paused), "paused");

    // Export: the worker's volume is written off the UI thread and reads back.
    let path = std::env::temp_dir().join(format!("echo3d-gui-export-{}.nrrd", std::process::id()));
    h.state_mut().export_volume(path.clone());
    assert!(
        wait_until(&mut h, |a| a.message().is_some_and(|(m, err)| !err && m.contains("saved"))),
        "export reported: {:?}",
        h.state().message()
    );
    let vol = formats::read_image(&path).expect("exported volume reads back");
    let g = h.state().output().grid.expect("grid");
    assert_eq!(vol.dims, g.dims.to_vec());
    let _ = std::fs::remove_file(&path);
}

#[test]
fn switching_source_keeps_the_users_choices() {
    let mut h = sim_app([1100.0, 800.0]);
    assert!(wait_until(&mut h, |a| a.output().metrics.inserted >= 3), "the sim streams");
    h.get_by_label("Additive").click();
    assert!(wait_until(&mut h, |a| settings(a).is_some_and(|s| s.mode == render::CompositeMode::Additive)));
    let ctx = h.ctx.clone();
    h.state_mut().open_source(
        &ctx,
        SourceSpec::Replay(data("plus/SpinePhantomFreehand.igs.mha")),
        Some(data("plus/SpinePhantom_NN_MEAN.xml")),
    );
    assert!(
        wait_until(&mut h, |a| a.output().metrics.inserted == 21
            && a.output().frame.as_ref().is_some_and(|f| f.width == 820)),
        "the replay's 21 frames of 820 x 616: {:?}",
        h.state().output().metrics
    );
    // PLUS's grid for the sequence, the config's method, the user's compositing.
    assert_eq!(h.state().output().grid.map(|g| g.dims), Some([147, 106, 105]));
    assert!(matches!(h.state().output().recon.map(|p| p.method), Some(recon::Method::Plus(_))));
    assert!(wait_until(&mut h, |a| settings(a).is_some_and(|s| s.mode == render::CompositeMode::Additive)));
    // The replay has ended; its volume can still be viewed another way.
    assert!(wait_until(&mut h, |a| a.source_finished()));
    h.get_by_label("MIP").click();
    assert!(
        wait_until(&mut h, |a| settings(a).is_some_and(|s| s.mode == render::CompositeMode::Mip)),
        "a finished replay still renders new settings"
    );
    assert_eq!(h.state().output().metrics.inserted, 21);
    // The volume the GUI built from the replay is, voxel for voxel, what the offline
    // reconstruction (same PLUS paste, same order, before hole filling) gives.
    let path = std::env::temp_dir().join(format!("echo3d-gui-replay-{}.mha", std::process::id()));
    h.state_mut().export_volume(path.clone());
    assert!(wait_until(&mut h, |a| a.message().is_some_and(|(m, err)| !err && m.contains("saved"))));
    let exported = formats::read_image(&path).expect("exported volume");
    let _ = std::fs::remove_file(&path);
    let offline = offline_volume("plus/SpinePhantomFreehand.igs.mha", "plus/SpinePhantom_NN_MEAN.xml");
    assert_eq!(exported.dims, offline.grid().dims.to_vec());
    let differing = exported.data.iter().zip(&offline.buffer().values).filter(|(a, b)| a != b).count();
    assert_eq!(differing, 0, "voxels differing between the GUI's replay and the offline reconstruction");
    // A sequence that is not there: the error names the file; the app stays up.
    let missing = std::env::temp_dir().join("echo3d-no-such-sequence.igs.mha");
    h.state_mut().open_source(&ctx, SourceSpec::Replay(missing.clone()), Some(data("plus/SpinePhantom_NN_MEAN.xml")));
    assert!(wait_until(&mut h, |a| !a.is_starting()));
    let e = h.state().error().expect("an error").to_string();
    assert!(e.contains("echo3d-no-such-sequence.igs.mha"), "{e}");
    h.run_steps(2);
}

/// The sequence reconstructed frame by frame in file order with the config's settings,
/// without hole filling.
fn offline_volume(seq: &str, cfg: &str) -> recon::Reconstructor<u8> {
    let config = formats::PlusConfig::read(&data(cfg)).expect("config");
    let seq = formats::read_sequence(&data(seq)).expect("sequence");
    let mut skips = plus::SkipCounts::default();
    let mut warnings = Vec::new();
    let poses = plus::frame_poses(&config, &seq, &mut skips, &mut warnings);
    let grid = plus::output_grid(&config, seq.width, seq.height, &poses).expect("grid");
    let mut rec = recon::Reconstructor::<u8>::new(grid, plus::recon_params(&config, None, 2)).expect("recon");
    // Every frame with a pose, as the live replay takes them (no SkipInterval).
    for frame in plus::posed_frames(&seq, &seq.pixels, &poses, 1) {
        rec.insert(&frame).expect("insert");
    }
    rec
}

fn data(rel: &str) -> PathBuf {
    bench::data::data_dir().expect("../shared/data (or $ECHO3D_DATA)").join(rel)
}

#[test]
fn replay_of_real_data_ends_in_a_fixed_window() {
    let view = ViewSpec { width: 128, height: 128, ..ViewSpec::default() };
    let start = StartOptions {
        source: SourceSpec::Replay(data("plus/SpinePhantomFreehand.igs.mha")),
        config: Some(data("plus/SpinePhantom_NN_MEAN.xml")),
        view,
        objects: Default::default(),
        use_stored: false,
        record: None,
        layout: Some((Layout::ThreeD, false)),
    };
    let mut h = harness([1000.0, 680.0], move |ctx| EchoApp::with_options(ctx, start, None).with_timings_hidden(true));
    // All 21 frames of the sequence, then the coverage refreshed at the end.
    assert!(
        wait_until(&mut h, |a| a.output().metrics.inserted == 21 && !a.is_starting()),
        "{:?}",
        h.state().output().metrics
    );
    assert!(wait_until(&mut h, |a| a.output().metrics.coverage > 0.2));
    h.run_steps(4);
    // Timings (latency, rates, render times) differ from run to run: the app shows them as
    // dashes here, so everything (volume, frame, histogram, text, layout) must match.
    let opts = SnapshotOptions::new()
        .output_path(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/snapshots"))
        .max_failed_pixels(0);
    h.snapshot_options("replay_spine_window", &opts);
}

/// eframe storage held in memory.
#[derive(Default)]
struct MemoryStorage(std::collections::HashMap<String, String>);

impl eframe::Storage for MemoryStorage {
    fn get_string(&self, key: &str) -> Option<String> {
        self.0.get(key).cloned()
    }
    fn set_string(&mut self, key: &str, value: String) {
        self.0.insert(key.to_string(), value);
    }
    fn remove_string(&mut self, key: &str) {
        self.0.remove(key);
    }
    fn flush(&mut self) {}
}

#[test]
fn settings_are_kept_between_runs_and_home_restores_the_view() {
    // First run: MIP, then the app saves what eframe would store at exit.
    let mut h = sim_app([1100.0, 800.0]);
    assert!(wait_until(&mut h, |a| a.output().version >= 1));
    h.get_by_label("MIP").click();
    assert!(wait_until(&mut h, |a| settings(a).is_some_and(|s| s.mode == render::CompositeMode::Mip)));
    let mut storage = MemoryStorage::default();
    eframe::App::save(&mut **h.state_mut(), &mut storage);
    drop(h);
    // Second run, as plain `echo3d` starts (stored settings applied): MIP again.
    let view = ViewSpec { width: 96, height: 72, ..ViewSpec::default() };
    let start = StartOptions { use_stored: true, ..StartOptions::sim(&view) };
    let mut h = harness([1100.0, 800.0], move |ctx| EchoApp::with_options(ctx, start, Some(&storage)));
    assert!(
        wait_until(&mut h, |a| settings(a).is_some_and(|s| s.mode == render::CompositeMode::Mip)),
        "the stored compositing is applied at start"
    );
    // The home view for the image's size (the stored one, or the view's own: it frames
    // the grid for that aspect); orbit away, then H brings it back.
    let sized = |a: &EchoApp| a.applied_settings().map(|s| (s.camera.width, s.camera.height));
    assert!(wait_until(&mut h, |a| sized(a).is_some()
        && sized(a) == settings(a).map(|s| (s.camera.width, s.camera.height))));
    h.key_press(egui::Key::H);
    h.step();
    let wanted = h.state().applied_settings().expect("settings").camera;
    assert!(wait_until(&mut h, |a| settings(a).is_some_and(|s| s.camera == wanted)));
    let home = wanted;
    drag(&mut h, egui::pos2(550.0, 400.0), egui::vec2(80.0, 30.0));
    assert!(wait_until(&mut h, |a| settings(a).is_some_and(|s| s.camera.eye != home.eye)));
    h.key_press(egui::Key::H);
    assert!(
        wait_until(&mut h, |a| settings(a).is_some_and(|s| (s.camera.eye - home.eye).length() < 1e-6)),
        "H restores the home view"
    );
}

/// The app on an OpenIGTLink server (a scripted loopback server): frames arrive posed by
/// their IMAGE matrix and the left panel shows the connection and its counters.
#[test]
fn app_takes_an_openigtlink_stream_and_shows_its_counters() {
    use std::io::Write;

    use acquire::igtl::wire::{encode, image_content};
    use acquire::igtl::TestServer;

    let server = TestServer::new().expect("server");
    let address = server.address.clone();
    // The server keeps the connection open until the test has checked the panel.
    let (done_tx, done_rx) = crossbeam_channel::bounded::<()>(1);
    let script = std::thread::Builder::new()
        .name("igtl-gui-server".into())
        .spawn(move || {
            let mut c = server.accept().expect("client");
            for k in 0..30 {
                let pose = geom::Mat4::from_axes(
                    geom::Vec3::new(0.5, 0.0, 0.0),
                    geom::Vec3::new(0.0, 0.5, 0.0),
                    geom::Vec3::new(0.0, 0.0, 1.0),
                    geom::Vec3::new(0.0, 0.0, 2.0 * k as f64),
                );
                let px: Vec<u8> = (0..64 * 48).map(|i| ((i + k * 7) % 200 + 50) as u8).collect();
                if c.write_all(&encode(
                    "IMAGE",
                    "Image_Reference",
                    5.0 + k as f64 / 30.0,
                    &image_content(64, 48, &px, &pose),
                ))
                .is_err()
                {
                    return;
                }
                std::thread::sleep(Duration::from_millis(33));
            }
            let _ = done_rx.recv_timeout(PATIENCE);
        })
        .expect("thread");
    let mut h = sim_app([1100.0, 800.0]);
    let ctx = h.ctx.clone();
    let spec = format!("igtl:{address}").parse::<SourceSpec>().expect("spec");
    h.state_mut().open_source(&ctx, spec, None);
    assert!(wait_until(&mut h, |a| a.output().metrics.inserted >= 10), "frames from the server reach the volume");
    let f = h.state().output().frame.clone().expect("the live frame");
    assert_eq!((f.width, f.height), (64, 48));
    h.run_steps(2);
    h.get_by_label("OpenIGTLink");
    assert!(h.query_by_label_contains("connected,").is_some(), "the connection state and counters");
    let _ = done_tx.send(());
    drop(h);
    let _ = script.join();
}

/// Record / Stop in the status panel writes a session; opened again, it replays with a
/// timeline whose Pause holds the replay and whose slider seeks.
#[test]
fn record_button_writes_a_session_that_replays_with_a_timeline() {
    let dir = std::env::temp_dir().join(format!("echo3d-gui-record-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let mut h = sim_app([1100.0, 800.0]);
    assert!(wait_until(&mut h, |a| a.output().version >= 1), "the first image");
    h.state_mut().set_folder(dir.clone());
    h.get_by_label("Record session").click();
    assert!(wait_until(&mut h, |a| a.recording().is_some()), "recording started");
    let accepted_before = h.state().output().metrics.accepted;
    // Enough frames, and some of them accepted (posed, past the motion gate) to replay.
    assert!(
        wait_until(&mut h, |a| a.recording().is_some_and(|r| r.frames >= 20)
            && a.output().metrics.accepted >= accepted_before + 5),
        "frames recorded: {:?}, metrics {:?}",
        h.state().recording(),
        h.state().output().metrics
    );
    h.get_by_label("Stop recording").click();
    assert!(
        wait_until(&mut h, |a| a.recording().is_none() && a.message().is_some_and(|m| m.0.starts_with("recorded"))),
        "the recording is finished and reported: {:?}",
        h.state().message()
    );
    let file = std::fs::read_dir(&dir)
        .expect("dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("a session file in the folder");
    let s = formats::session::read_session(&file).expect("session");
    assert!(s.recovery.complete && s.frames.len() >= 20, "{:?}, {} frames", s.recovery, s.frames.len());
    let accepted = s.frames.iter().filter(|f| f.meta.outcome == formats::session::FrameOutcome::Accepted).count();
    assert!(accepted >= 3, "{accepted} of {} recorded frames accepted", s.frames.len());

    // A copy cut short (a crash) opens with a notice of what was recovered.
    let cut = dir.join("cut.mcap");
    let bytes = std::fs::read(&file).expect("read");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let ctx = h.ctx.clone();
    h.state_mut().open_source(&ctx, SourceSpec::Replay(cut), None);
    assert!(
        wait_until(&mut h, |a| a.message().is_some_and(|m| m.1 && m.0.contains("recovered"))),
        "a recovered session is announced: {:?}",
        h.state().message()
    );

    h.state_mut().open_source(&ctx, SourceSpec::Replay(file.clone()), None);
    assert!(
        wait_until(&mut h, |a| a.replay_control().is_some_and(|c| c.position() >= 3)),
        "the session replays: starting {}, error {:?}, message {:?}, position {:?}, version {}",
        h.state().is_starting(),
        h.state().error(),
        h.state().message(),
        h.state().replay_control().map(|c| c.position()),
        h.state().output().version
    );
    h.get_by_label("Pause replay").click();
    h.step();
    assert!(h.state().replay_control().is_some_and(|c| c.paused()));
    let at = h.state().replay_control().map(|c| c.position()).unwrap_or(0);
    // A window to watch it hold (15 frames at the recorded rate): load only makes the
    // replay slower, so this cannot fail by chance; it is no synchronisation.
    std::thread::sleep(Duration::from_millis(600));
    h.step();
    // At most the frame already waiting for its time slips through.
    assert!(h.state().replay_control().is_some_and(|c| c.position() <= at + 1), "paused replay holds");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Quality presets apply their measured combination: grid spacing, ray step, sampling.
#[test]
fn quality_presets_apply_their_settings() {
    let mut h = sim_app([1100.0, 800.0]);
    assert!(wait_until(&mut h, |a| a.output().version >= 1 && a.output().grid.is_some()), "the first image");
    h.get_by_label("Fast").click();
    assert!(
        wait_until(&mut h, |a| {
            a.output().grid.is_some_and(|g| g.spacing_mm.x == 2.0)
                && settings(a).is_some_and(|s| s.step_voxels == 2.0 && s.sampling == render::Sampling::Scalar)
        }),
        "fast: 2 mm grid, step 2"
    );
    h.get_by_label("Best").click();
    assert!(
        wait_until(&mut h, |a| {
            a.output().grid.is_some_and(|g| g.spacing_mm.x == 0.5)
                && settings(a).is_some_and(|s| s.step_voxels == 1.0 && s.sampling == render::Sampling::Shaded)
        }),
        "best: 0.5 mm grid, shade buffer"
    );
}

/// The cutaway tool: a box cut away changes the picture; switched off, the picture is the
/// volume's own again (the stream paused so that the volume holds still).
#[test]
fn cutaway_tool_cuts_and_switches_back() {
    let mut h = sim_app([1100.0, 1000.0]);
    assert!(wait_until(&mut h, |a| a.output().metrics.inserted >= 30), "frames reach the volume");
    h.get_by_label("Pause").click();
    assert!(wait_until(&mut h, |a| a.output().paused));
    h.run_steps(4);
    let before = h.state().output().image.clone();
    assert!(before.iter().any(|&v| v > 40), "the volume shows");
    h.get_by_label("+ Cutaway box").click();
    assert!(wait_until(&mut h, |a| a.output().image != before), "the cutaway shows");
    assert_eq!(h.state().objects().objects.len(), 1);
    h.get_by_label("cutaway 1").click();
    assert!(wait_until(&mut h, |a| a.output().image == before), "off again: the picture as before");
    h.get_by_label("Probe slice at its depth").click();
    assert!(wait_until(&mut h, |a| a.output().image != before), "the slice drawn at its depth");
}

fn first_box(a: &EchoApp) -> Option<([f64; 3], [f64; 3])> {
    match a.objects().objects.first().map(|o| &o.item) {
        Some(render::geometry::Item::Polyhedron { shape: render::geometry::Shape::Box { min_mm, max_mm }, .. }) => {
            Some((*min_mm, *max_mm))
        }
        _ => None,
    }
}

/// Dragging a box's face handle in the 3-D view moves that face (and only it) and the
/// worker draws the new box; the view does not orbit meanwhile.
#[test]
fn box_handles_move_faces_in_the_view() {
    let mut h = sim_app([1100.0, 1000.0]);
    // The sweep past the middle of the doll, where the highlight box sits.
    assert!(wait_until(&mut h, |a| a.output().metrics.inserted >= 120), "frames reach the volume");
    h.get_by_label("Pause").click();
    assert!(wait_until(&mut h, |a| a.output().paused));
    h.run_steps(4);
    let plain = h.state().output().image.clone();
    h.get_by_label("+ Highlight box").click();
    assert!(wait_until(&mut h, |a| a.box_handle_positions().len() == 6), "six face handles");
    assert!(wait_until(&mut h, |a| a.output().image != plain), "the highlight shows");
    let (min0, max0) = first_box(h.state()).expect("a box");
    let cam0 = h.state().output().settings.as_ref().expect("settings").camera;
    h.run_steps(4);
    let image = h.state().output().image.clone();
    // The axis the screen shows longest: its min face dragged halfway to its max face.
    let handles = h.state().box_handle_positions().to_vec();
    let at = |axis: usize, max_side: bool| {
        handles.iter().find(|&&(_, a, m, _)| a == axis && m == max_side).map(|&(.., p)| p).expect("handle")
    };
    let axis = (0..3)
        .max_by(|&a, &b| (at(a, true) - at(a, false)).length().total_cmp(&(at(b, true) - at(b, false)).length()))
        .expect("axis");
    let (p, q) = (at(axis, false), at(axis, true));
    let max_side = false;
    drag(&mut h, p, (q - p) * 0.5);
    assert!(wait_until(&mut h, |a| first_box(a) != Some((min0, max0))), "the face moved");
    let (min1, max1) = first_box(h.state()).expect("a box");
    for a in 0..3 {
        let moved = if max_side { max1[a] != max0[a] } else { min1[a] != min0[a] };
        assert_eq!(moved, a == axis, "axis {a}: {min0:?} {max0:?} -> {min1:?} {max1:?}");
        assert_eq!(if max_side { min1[a] } else { max1[a] }, if max_side { min0[a] } else { max0[a] });
    }
    assert!(wait_until(&mut h, |a| a.output().image != image), "the worker draws the new box");
    let cam1 = h.state().output().settings.as_ref().expect("settings").camera;
    assert_eq!(cam1.eye, cam0.eye, "a handle drag is not an orbit");
}

/// The 2 x 2 layout on a replay of real data: four views; the worker keeps the three
/// slices live; a click in the axial view moves the crosshair there and the coronal and
/// sagittal planes follow (the axial plane stays); a wheel step moves the axial plane by
/// one voxel; a double-click maximises the view and another brings the four back; a click
/// in the 3-D view picks a point in the volume. Ends in a fixed window (snapshot).
#[test]
fn quad_layout_links_the_slice_views() {
    use render::reslice::Orientation;
    let view = ViewSpec { width: 128, height: 128, ..ViewSpec::default() };
    let start = StartOptions {
        source: SourceSpec::Replay(data("plus/SpinePhantomFreehand.igs.mha")),
        config: Some(data("plus/SpinePhantom_NN_MEAN.xml")),
        layout: Some((Layout::Quad, false)),
        ..StartOptions::sim(&view)
    };
    let mut h = harness_with_dt([1100.0, 760.0], 1.0 / 30.0, move |ctx| {
        EchoApp::with_options(ctx, start, None).with_timings_hidden(true)
    });
    assert!(
        wait_until(&mut h, |a| a.output().metrics.inserted == 21 && a.output().slices.len() == 3),
        "{:?}",
        h.state().output().metrics
    );
    assert_eq!(h.state().layout(), Layout::Quad);
    let panes = h.state().slice_views().panes.clone();
    assert_eq!(panes.len(), 4, "{panes:?}");
    let rect = |p: Pane| panes.iter().find(|(k, _)| *k == p).map(|(_, r)| *r).expect("pane shown");
    let plane = |a: &EchoApp, o: Orientation| a.output().slices[o as usize].plane.centre_mm;
    let before = h.state().slice_views().crosshair_mm.expect("crosshair");
    let axial_at = plane(h.state(), Orientation::Axial).z;
    assert!(h.state().output().slices.iter().all(|s| s.slice.reached_count() > 0), "the sweep reaches every plane");
    // A click a quarter of the way into the axial view.
    let axial = rect(Pane::Slice(Orientation::Axial));
    let at = axial.min + axial.size() * 0.3;
    click(&mut h, at);
    let moved = h.state().slice_views().crosshair_mm.expect("crosshair");
    assert!((moved.x - before.x).abs() > 1.0 && (moved.y - before.y).abs() > 1.0, "{before:?} -> {moved:?}");
    assert_eq!(moved.z, before.z, "the axial plane stays");
    assert!(
        wait_until(&mut h, |a| {
            plane(a, Orientation::Sagittal).x == moved.x && plane(a, Orientation::Coronal).y == moved.y
        }),
        "the other two planes follow the crosshair"
    );
    assert_eq!(plane(h.state(), Orientation::Axial).z, axial_at);
    // A wheel notch up steps the axial plane one voxel.
    let dz = h.state().output().grid.expect("grid").spacing_mm.z;
    h.hover_at(at);
    h.step();
    h.event(egui::Event::MouseWheel {
        unit: egui::MouseWheelUnit::Line,
        delta: egui::vec2(0.0, 1.0),
        modifiers: Default::default(),
        phase: egui::TouchPhase::Move,
        source: egui::MouseWheelSource::Wheel,
    });
    h.step();
    assert!(wait_until(&mut h, |a| (plane(a, Orientation::Axial).z - (axial_at + dz)).abs() < 1e-9));
    // Double-click: the axial view alone, and back.
    double_click(&mut h, at);
    assert_eq!(h.state().slice_views().maximized, Some(Pane::Slice(Orientation::Axial)));
    assert_eq!(h.state().slice_views().panes.len(), 1);
    double_click(&mut h, at);
    assert_eq!(h.state().slice_views().maximized, None);
    // A click on the middle of the 3-D image picks a point inside the volume.
    let three_d = rect(Pane::ThreeD);
    click(&mut h, three_d.center());
    assert!(
        wait_until(&mut h, |a| a.message().is_some_and(|(m, _)| m.starts_with("picked"))),
        "{:?}",
        h.state().message()
    );
    let picked = h.state().slice_views().crosshair_mm.expect("crosshair");
    let b = h.state().output().grid.expect("grid").bounds();
    assert!((0..3).all(|a| picked.get(a) >= b.min.get(a) && picked.get(a) <= b.max.get(a)), "{picked:?}");
    // The planes move to the picked point (at the nearest voxel centres).
    let half = 0.5 * h.state().output().grid.expect("grid").spacing_mm.z + 1e-9;
    assert!(wait_until(&mut h, |a| (plane(a, Orientation::Axial).z - picked.z).abs() <= half));
    h.hover_at(axial.center());
    h.run_steps(4);
    let opts = SnapshotOptions::new()
        .output_path(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/snapshots"))
        .max_failed_pixels(0);
    h.snapshot_options("replay_spine_quad", &opts);
}

/// A ruler in the 2 x 2 layout on the simulated sweep: "Add ruler", then a click at each of
/// two of the phantom's features (the centres of two of its ellipsoids, taken into the
/// axial plane) in the axial view; the ruler's length is their known separation within
/// half a voxel, it is listed with its length, recorded as a settings change, and deleted.
#[test]
fn a_ruler_measures_a_known_distance_and_is_listed_and_deleted() {
    use geom::Vec3;
    use render::reslice::Orientation;
    let view = ViewSpec { width: 96, height: 96, ..ViewSpec::default() };
    let start = StartOptions { layout: Some((Layout::Quad, false)), ..StartOptions::sim(&view) };
    let mut h = harness_with_dt([1100.0, 760.0], 1.0 / 30.0, move |ctx| EchoApp::with_options(ctx, start, None));
    assert!(wait_until(&mut h, |a| a.output().slices.len() == 3 && a.output().metrics.inserted >= 20));
    let grid = h.state().output().grid.expect("grid");
    let plane = h.state().output().slices[Orientation::Axial as usize].plane;
    let rect =
        h.state().slice_views().panes.iter().find(|(p, _)| *p == Pane::Slice(Orientation::Axial)).expect("axial").1;
    let shown = echo3d::gui::slices::image_rect(rect, &plane);
    // Two ellipsoid centres of the phantom, in the axial plane and inside the view.
    let centres: Vec<Vec3> = acquire::scanner::live_scene()
        .shapes
        .iter()
        .filter_map(|s| match s {
            acquire::phantom::Shape::Ellipsoid { centre, .. } => Some(Vec3::new(centre.x, centre.y, plane.centre_mm.z)),
            _ => None,
        })
        .filter(|c| {
            let (i, j) = echo3d::gui::slices::plane_pixel(&plane, *c);
            i > 2.0 && j > 2.0 && i < plane.width as f64 - 3.0 && j < plane.height as f64 - 3.0
        })
        .collect();
    let (a, b) = (centres[0], *centres.iter().rev().find(|c| (**c - centres[0]).length() > 10.0).expect("apart"));
    let on_screen = |p: Vec3| {
        let (i, j) = echo3d::gui::slices::plane_pixel(&plane, p);
        echo3d::gui::slices::pixel_on_screen(shown, &plane, i, j)
    };
    h.get_by_label("Measure").click();
    h.run_steps(2);
    h.get_by_label("Add ruler  (M)").click();
    h.run_steps(2);
    assert_eq!(h.state().slice_views().placing, Some(Vec::new()), "placing a ruler");
    click(&mut h, on_screen(a));
    assert_eq!(h.state().slice_views().placing.as_ref().map(Vec::len), Some(1), "its first point");
    h.run_steps(12);
    click(&mut h, on_screen(b));
    h.run_steps(2);
    let rulers = h.state().slice_views().rulers.clone();
    assert_eq!(rulers.len(), 1, "{rulers:?}");
    let half = 0.5 * grid.spacing_mm.x.max(grid.spacing_mm.y);
    let err = (rulers[0].length_mm() - (b - a).length()).abs();
    assert!(err <= half, "ruler {:.3} mm against {:.3} mm", rulers[0].length_mm(), (b - a).length());
    // Listed in the Measure menu with its length, and deleted there.
    h.get_by_label("Measure").click();
    h.run_steps(2);
    h.get_by_label(&format!("L1: {:.2} mm", rulers[0].length_mm()));
    h.get_by_label("delete").click();
    h.run_steps(2);
    assert!(h.state().slice_views().rulers.is_empty());
    // The probe plane (View menu): the newest frame's plane resliced from the volume.
    h.get_by_label("View").click();
    h.run_steps(2);
    h.get_by_label("Probe plane from the volume (beside the frame)").click();
    assert!(wait_until(&mut h, |a| a.output().probe_slice.as_ref().is_some_and(|p| p.slice.reached_count() > 0)));
    let probe = h.state().output().probe_slice.clone().expect("probe plane");
    let frame = h.state().output().frame.clone().expect("frame");
    assert_eq!(Some(probe.plane), engine::slices::probe_plane(&frame));
}

/// By default the 3-D image is rendered at its view's own pixel size (not the 96 x 72 it
/// started at), and follows the window when it is resized.
#[test]
fn the_3d_image_follows_its_views_pixel_size() {
    let mut h = sim_app([1000.0, 700.0]);
    let view_px = |a: &EchoApp, ppp: f32| {
        let r = a.slice_views().panes.iter().find(|(p, _)| *p == Pane::ThreeD).map(|(_, r)| *r)?;
        Some(((r.width() * ppp).round() as usize, (r.height() * ppp).round() as usize))
    };
    let ppp = h.ctx.pixels_per_point();
    let at_size = |a: &EchoApp| {
        let shown = settings(a).map(|s| (s.camera.width, s.camera.height));
        shown.is_some() && shown == view_px(a, ppp) && shown != Some((96, 72))
    };
    assert!(
        wait_until(&mut h, at_size),
        "{:?} against {:?}",
        settings(h.state()).map(|s| s.camera),
        view_px(h.state(), ppp)
    );
    let before = view_px(h.state(), ppp);
    h.set_size(egui::vec2(1200.0, 800.0));
    assert!(wait_until(&mut h, |a| view_px(a, ppp) != before && at_size(a)), "the image follows a larger window");
}

/// The Calibration window runs both calibrations on PLUS's data in the background, shows
/// their results, and applies them to the live pipeline: Image -> Probe from the spatial
/// result and the latency from the temporal one (PLUS's lag, negated).
#[test]
fn the_calibrate_menu_runs_and_applies_calibrations() {
    let mut h = sim_app([1100.0, 800.0]);
    assert!(wait_until(&mut h, |a| a.calibration_in_use().is_some()), "the engine runs");
    let file = |name: &str| Some(bench::data::plus_file(&format!("calibration/{name}")).expect("data"));
    h.state_mut().calibration.inputs = [
        file("WaterTankBottomTranslationVideoBuffer.igs.mha"),
        file("WaterTankBottomTranslationTrackerBuffer.igs.mha"),
        file("PlusDeviceSet_fCal_Sim_SpatialCalibration_1.2.xml"),
        file("FreehandCalibration3NWires.results.xml"),
        None,
        None,
    ];
    h.get_by_label("Calibrate").click();
    h.run_steps(2);
    h.get_by_label("Calibration...").click();
    h.run_steps(2);
    h.get_by_label("Run temporal calibration").click();
    assert!(wait_until(&mut h, |a| a.calibration.temporal.is_some() || a.calibration.error.is_some()));
    assert_eq!(h.state().calibration.error, None);
    let lag = h.state().calibration.temporal.as_ref().map(|t| t.0).expect("a lag");
    assert!((lag + 0.0648).abs() < 0.005, "{lag}");
    h.get_by_label("Run spatial calibration").click();
    assert!(wait_until(&mut h, |a| a.calibration.spatial.is_some() || a.calibration.error.is_some()));
    assert_eq!(h.state().calibration.error, None);
    let m = h.state().calibration.spatial.as_ref().map(|s| s.0).expect("Image -> Probe");
    h.get_by_label("Apply to the live pipeline").click();
    assert!(
        wait_until(&mut h, |a| a.calibration_in_use().is_some_and(|(p, l)| p == m && (l + lag).abs() < 1e-12)),
        "the pipeline poses frames with the calibration"
    );
    assert_eq!(h.state().prefs_calibration(), Some((m, -lag)), "kept with the settings");
    // A calibration file's Image -> Probe (a PLUS config fragment) is taken as the result.
    let fragment = std::env::temp_dir().join(format!("echo3d-gui-fragment-{}.xml", std::process::id()));
    std::fs::write(
        &fragment,
        r#"<PlusConfiguration><CoordinateDefinitions><Transform From="Image" To="Probe" Matrix="0.1 0 0 1 0 0.1 0 2 0 0 0.1 3 0 0 0 1"/></CoordinateDefinitions></PlusConfiguration>"#,
    )
    .expect("fragment");
    h.state_mut().calibration.inputs[5] = Some(fragment.clone());
    h.run_steps(2);
    h.get_by_label("Take its Image -> Probe").click();
    h.run_steps(2);
    let taken = h.state().calibration.spatial.as_ref().map(|s| s.0).expect("taken");
    assert_eq!(taken.to_row_major()[0], 0.1);
    let _ = std::fs::remove_file(&fragment);
}
