//! Hostile input, second round: a regression per root cause, written from its repro. Each
//! used to hang, panic, replace an input, render a flat black picture or pass a present
//! but unusable value as a default; each now gives a clear error naming the file, field or
//! flag, or a correct result.

use std::path::{Path, PathBuf};
use std::process::Command;

use bench::data::plus_file;
use formats::{ElementType, RawImage};

use crate::cli_hardening::{echo3d, fails};

fn temp(name: &str) -> PathBuf {
    crate::scratch::dir("hostile").join(name)
}

/// A 16^3 float volume: a ball bright at its centre, dimming to the dark box around it,
/// `nan_every`-th voxel NaN (0: none).
fn float_volume(path: &Path, nan_every: usize) {
    let n = 16usize;
    let mut bytes = Vec::with_capacity(n * n * n * 4);
    for i in 0..n * n * n {
        let (x, y, z) = (i % n, i / n % n, i / (n * n));
        let d = [x, y, z].iter().map(|&c| (c as f64 - 7.5).powi(2)).sum::<f64>().sqrt();
        let v = if nan_every > 0 && i % nan_every == 0 { f32::NAN } else { (220.0 - 30.0 * d).max(5.0) as f32 };
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let image = RawImage::new(vec![n, n, n], 1, ElementType::F32, bytes);
    formats::write_image(path, &image).expect("write volume");
}

/// A FIFO, a directory and `/dev/zero` as inputs are refused at once (a FIFO blocked
/// forever; `/dev/zero` grew to gigabytes), naming the file.
#[test]
fn inputs_are_opened_only_as_regular_files() {
    let fifo = temp("pipe.xml");
    let _ = std::fs::remove_file(&fifo);
    assert!(Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success()), "mkfifo");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let e = fails(
        echo3d().args(["reconstruct", "--config"]).arg(&fifo).arg("--seq").arg(&seq).arg("--out").arg(temp("o.mha")),
    );
    assert!(e.contains("pipe.xml") && e.contains("not a regular file"), "{e}");
    for input in [PathBuf::from("/dev/zero"), std::env::temp_dir()] {
        let e = fails(echo3d().args(["render", "--volume"]).arg(&input).arg("--out").arg(temp("o.png")));
        assert!(e.contains(&input.display().to_string()) && e.contains("not a regular file"), "{e}");
    }
    // The transfer function and polygons files too.
    let vol = temp("ball.mha");
    float_volume(&vol, 0);
    for flag in ["--tf", "--polygons"] {
        let e =
            fails(echo3d().args(["render", "--volume"]).arg(&vol).arg("--out").arg(temp("o.png")).arg(flag).arg(&fifo));
        assert!(e.contains(flag) && e.contains("not a regular file"), "{flag}: {e}");
    }
}

/// No output replaces an input of its command, by any name: the transfer-function file
/// as `--out`, a hard link to it, an `acquire` volume over its config.
#[test]
fn outputs_never_replace_an_input() {
    let vol = temp("ball-in.mha");
    float_volume(&vol, 0);
    let tf = temp("tf.png");
    std::fs::write(&tf, br#"{"opacity": [[0, 0], [255, 1]], "color": [[0, 1, 1, 1]]}"#).expect("tf");
    let before = std::fs::read(&tf).expect("read");
    let e = fails(echo3d().args(["render", "--volume"]).arg(&vol).arg("--tf").arg(&tf).arg("--out").arg(&tf));
    assert!(e.contains("input"), "{e}");
    let hard = temp("hard-link.png");
    let _ = std::fs::remove_file(&hard);
    std::fs::hard_link(&tf, &hard).expect("hard link");
    let e = fails(echo3d().args(["render", "--volume"]).arg(&vol).arg("--tf").arg(&tf).arg("--out").arg(&hard));
    assert!(e.contains("input"), "a hard link passed: {e}");
    assert_eq!(std::fs::read(&tf).expect("read"), before, "the transfer function is untouched");
    // acquire --out-volume over its --config.
    let cfg = temp("config.mha");
    std::fs::copy(plus_file("SpinePhantom_NN_MEAN.xml").expect("data"), &cfg).expect("copy");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let mut c = echo3d();
    c.args(["acquire", "--max-speed", "--frames", "3", "--source"]).arg(format!("replay:{}", seq.display()));
    c.arg("--config").arg(&cfg).arg("--out-volume").arg(&cfg);
    assert!(fails(&mut c).contains("input"));
    assert_eq!(
        std::fs::read(&cfg).expect("read"),
        std::fs::read(plus_file("SpinePhantom_NN_MEAN.xml").expect("data")).expect("read")
    );
}

/// A float volume with NaN voxels renders its ball (it rendered one flat black picture)
/// and says how many voxels were not numbers.
#[test]
fn nan_voxels_render_as_unreached() {
    let vol = temp("nan.mha");
    float_volume(&vol, 97);
    for tf in [None, Some("auto")] {
        let out = temp("nan.png");
        let mut c = echo3d();
        c.args(["render", "--volume"]).arg(&vol).arg("--out").arg(&out).args(["--width", "32", "--height", "32"]);
        if let Some(t) = tf {
            c.args(["--tf", t]);
        }
        let o = c.output().expect("render");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{err}");
        assert!(err.contains("NaN"), "the NaN voxels are reported: {err}");
        let png = image::open(&out).expect("png").to_rgb8();
        let lit = png.pixels().filter(|p| p.0.iter().any(|&c| c > 8)).count();
        assert!(lit > 20, "{tf:?}: {lit} lit pixels: the ball is not drawn");
    }
}

/// Present but unusable header values are errors naming the field: a zero NRRD axis, a
/// MetaImage origin of 1e308 or a NaN direction (they became spacing 1, a black image).
#[test]
fn unusable_header_values_are_errors() {
    let nrrd = temp("zero-axis.nrrd");
    let mut bytes = b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nspace: left-posterior-superior\nspace directions: (1,0,0) (0,0,0) (0,0,1)\n\n".to_vec();
    bytes.extend_from_slice(&[7u8; 8]);
    std::fs::write(&nrrd, bytes).expect("nrrd");
    let e = fails(echo3d().args(["render", "--volume"]).arg(&nrrd).arg("--out").arg(temp("o.png")));
    assert!(e.contains("zero-axis.nrrd") && e.contains("space directions"), "{e}");
    for (field, value) in [("Offset", "1e308 0 0"), ("TransformMatrix", "1 0 0 0 nan 0 0 0 1")] {
        let mha = temp("bad-geometry.mha");
        let text = format!(
            "ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\n{field} = {value}\nElementDataFile = LOCAL\n"
        );
        let mut bytes = text.into_bytes();
        bytes.extend_from_slice(&[7u8; 8]);
        std::fs::write(&mha, bytes).expect("mha");
        let e = fails(echo3d().args(["render", "--volume"]).arg(&mha).arg("--out").arg(temp("o.png")));
        assert!(e.contains("bad-geometry.mha") && e.contains(field), "{field}: {e}");
    }
    let empty = temp("empty-data-file.mha");
    std::fs::write(
        &empty,
        "ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\nElementDataFile = \n",
    )
    .expect("mha");
    let e = fails(echo3d().args(["render", "--volume"]).arg(&empty).arg("--out").arg(temp("o.png")));
    assert!(e.contains("empty-data-file.mha") && e.contains("ElementDataFile"), "{e}");
    let cfg = temp("tiny-spacing.xml");
    let xml = std::fs::read_to_string(plus_file("SpinePhantom_NN_MEAN.xml").expect("data")).expect("config");
    std::fs::write(&cfg, xml.replace(r#"OutputSpacing="0.5 0.5 0.5""#, r#"OutputSpacing="1e-6 1e-6 1e-6""#))
        .expect("config");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let e = fails(
        echo3d().args(["reconstruct", "--config"]).arg(&cfg).arg("--seq").arg(&seq).arg("--out").arg(temp("o.mha")),
    );
    assert!(e.contains("OutputSpacing"), "{e}");
    let e = fails(
        echo3d()
            .args(["render", "--volume"])
            .arg(temp("nan.mha"))
            .arg("--out")
            .arg(temp("o.png"))
            .args(["--ortho-height", "inf"]),
    );
    assert!(e.contains("--ortho-height"), "{e}");
}

/// Flags out of range are refused, not changed or ignored; a run that measured nothing
/// fails.
#[test]
fn flags_out_of_range_are_refused() {
    let vol = temp("ball-flags.mha");
    float_volume(&vol, 0);
    let e =
        fails(echo3d().args(["render", "--volume"]).arg(&vol).arg("--out").arg(temp("o.png")).args(["--repeat", "0"]));
    assert!(e.contains("--repeat"), "{e}");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let e = fails(echo3d().arg("replay").arg(&seq).args(["--every", "0"]));
    assert!(e.contains("--every"), "{e}");
    for v in ["NaN", "-1", "inf"] {
        let e = fails(echo3d().args(["bench", "recon", &format!("--min-secs={v}")]));
        assert!(e.contains("--min-secs"), "{v}: {e}");
    }
    let e = fails(echo3d().args(["bench", "spans", "--only", "no-such-case"]));
    assert!(e.contains("no case"), "{e}");
}

/// A session whose recorded render settings are out of range (ray step 0, an arity of
/// 1000) is refused with the checks the command line uses (it replayed with exit 0); a
/// replay speed of 1e-300 is an error, not a panic.
#[test]
fn recorded_settings_are_validated_on_replay() {
    let session = temp("small.mcap");
    let _ = std::fs::remove_file(&session);
    let mut c = echo3d();
    c.args(["acquire", "--source", "sim", "--frames", "3", "--seconds", "60", "--width", "16", "--height", "16"]);
    c.args(["--spacing", "4", "--record"]).arg(&session);
    let o = c.output().expect("acquire");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let e = fails(echo3d().arg("replay").arg(&session).args(["--speed", "1e-300"]));
    assert!(e.contains("speed"), "{e}");
    let read = formats::session::read_session(&session).expect("read");
    for (field, value) in
        [("step_voxels", serde_json::json!(0.0)), ("cache", serde_json::json!({"hierarchical": {"arity": 1000}}))]
    {
        let mut s = read.clone();
        s.header["render"][field] = value;
        let e = engine::session::LoadedSession::new(s).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("small.mcap") && e.contains("render"), "{field}: {e:?}");
    }
    let _ = std::fs::remove_file(&session);
}

/// A memory budget that is no number is an error naming the variable (it was ignored).
#[test]
fn an_unreadable_memory_budget_is_an_error() {
    let vol = temp("ball-budget.mha");
    float_volume(&vol, 0);
    for bad in ["lots", "-5", "0"] {
        let mut c = echo3d();
        c.env("ECHO3D_MEMORY_BUDGET_MB", bad).args(["render", "--volume"]).arg(&vol).arg("--out").arg(temp("o.png"));
        let e = fails(&mut c);
        assert!(e.contains("ECHO3D_MEMORY_BUDGET_MB"), "{bad}: {e}");
    }
}

/// `arm-sim --link` replaces only a dangling link: a live one (another arm's, or a
/// user's link to a file) is refused and left as it was; SIGHUP (a closed terminal)
/// removes the arm's own link as SIGINT and SIGTERM do.
#[test]
fn arm_sim_replaces_only_a_dangling_link_and_cleans_up_on_hangup() {
    let target = temp("users-file");
    std::fs::write(&target, b"keep").expect("write");
    let link = temp("users-link");
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink(&target, &link).expect("symlink");
    let e = fails(echo3d().args(["arm-sim", "--seconds", "1", "--link"]).arg(&link));
    assert!(e.contains("refusing"), "{e}");
    assert_eq!(std::fs::read_link(&link).expect("still a link"), target);
    assert_eq!(std::fs::read(&target).expect("read"), b"keep");
    // A dangling link is replaced, and the arm's link goes with SIGHUP.
    let dangling = temp("dangling-link");
    let _ = std::fs::remove_file(&dangling);
    std::os::unix::fs::symlink(temp("no-such-pty"), &dangling).expect("symlink");
    let mut child = echo3d().args(["arm-sim", "--link"]).arg(&dangling).spawn().expect("arm-sim");
    // Waits for the event (the link made), bounded so a broken build fails, not hangs.
    let t0 = std::time::Instant::now();
    while std::fs::metadata(&dangling).is_err() && t0.elapsed().as_secs() < 180 {
        std::thread::yield_now();
    }
    assert!(std::fs::metadata(&dangling).is_ok(), "the dangling link now leads to the arm's terminal");
    assert!(Command::new("kill").args(["-HUP", &child.id().to_string()]).status().is_ok_and(|s| s.success()));
    let status = child.wait().expect("arm-sim ends");
    assert!(status.success(), "{status:?}");
    assert!(std::fs::symlink_metadata(&dangling).is_err(), "the link is removed on SIGHUP");
}

/// 20,000 large triangles are refused against the memory budget before their span cells
/// are built (they aborted with a failed multi-gigabyte allocation); a few render.
#[test]
fn span_cells_are_checked_against_the_memory_budget() {
    let vol = temp("ball-cells.mha");
    float_volume(&vol, 0);
    let triangles = |n: usize| {
        let t: Vec<String> = (0..n)
            .map(|k| {
                let z = (k % 16) as f64;
                format!(r#"{{"vertices_mm": [[-5, -5, {z}], [25, -5, {z}], [-5, 25, {z}]], "rgba": [1, 0, 0, 0.01]}}"#)
            })
            .collect();
        format!("[{}]", t.join(","))
    };
    let many = temp("many.json");
    std::fs::write(&many, triangles(20_000)).expect("polygons");
    let mut c = echo3d();
    c.env("ECHO3D_MEMORY_BUDGET_MB", "512").args(["render", "--volume"]).arg(&vol).arg("--out").arg(temp("o.png"));
    let e = fails(c.arg("--polygons").arg(&many));
    assert!(e.contains("span cells") && e.contains("budget"), "{e}");
    let few = temp("few.json");
    std::fs::write(&few, triangles(3)).expect("polygons");
    let mut c = echo3d();
    c.env("ECHO3D_MEMORY_BUDGET_MB", "512").args(["render", "--volume"]).arg(&vol).arg("--out").arg(temp("o.png"));
    let o = c.arg("--polygons").arg(&few).output().expect("render");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The spine config with its stick hole filling replaced by a Gaussian of `size`, written
/// to the temporary file `name`.
fn spine_with_gaussian_filling(size: u32, name: &str) -> PathBuf {
    let original = std::fs::read_to_string(plus_file("SpinePhantom_NN_MEAN.xml").expect("data")).expect("config");
    let gaussian = format!(r#"Type="GAUSSIAN" Size="{size}" Stdev="10" MinimumKnownVoxelsRatio="0.01""#);
    let changed = original.replace(r#"Type="STICK""#, &gaussian);
    assert_ne!(changed, original, "the config's hole filling element");
    let cfg = temp(name);
    std::fs::write(&cfg, changed).expect("config");
    cfg
}

/// Hole filling whose worst case visits more voxels than its bound (a Gaussian of Size 63,
/// the largest PLUS allows, over the spine's holes: it ran for minutes) is refused at once,
/// naming the element; the config's own stick filling runs.
#[test]
fn hole_filling_past_its_bound_is_refused() {
    let cfg = spine_with_gaussian_filling(63, "big-kernel.xml");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let out = temp("filled.mha");
    let e = fails(echo3d().args(["reconstruct", "--config"]).arg(&cfg).arg("--seq").arg(&seq).arg("--out").arg(&out));
    assert!(e.contains("hole filling") && e.contains("HoleFillingElement") && e.contains("Size"), "{e}");
    assert!(!out.exists(), "nothing written");
}

/// A long reconstruction (its hole filling a Gaussian of Size 15 over the spine's 1.27
/// million holes: ~8 s) stops at Ctrl-C: SIGINT cancels it through its progress, the error
/// says so, and nothing is written. (The signal arrives early, while frames are inserted;
/// `recon`'s tests cancel a hole filling part way.)
#[test]
fn ctrl_c_cancels_a_long_reconstruction_and_writes_nothing() {
    let cfg = spine_with_gaussian_filling(15, "slow-kernel.xml");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let out = temp("cancelled.mha");
    let _ = std::fs::remove_file(&out);
    let child = echo3d()
        .args(["reconstruct", "--config"])
        .arg(&cfg)
        .arg("--seq")
        .arg(&seq)
        .arg("--out")
        .arg(&out)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("reconstruct");
    // Waits for the event (its SIGINT handler installed: bit 2 of SigCgt), bounded so a
    // broken build fails, not hangs.
    let catches_sigint = || {
        std::fs::read_to_string(format!("/proc/{}/status", child.id())).ok().is_some_and(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("SigCgt:"))
                .and_then(|m| u64::from_str_radix(m.trim(), 16).ok())
                .is_some_and(|m| m & 0b10 != 0)
        })
    };
    let t0 = std::time::Instant::now();
    while !catches_sigint() && t0.elapsed().as_secs() < 180 {
        std::thread::yield_now();
    }
    assert!(catches_sigint(), "the reconstruction catches SIGINT");
    assert!(Command::new("kill").args(["-INT", &child.id().to_string()]).status().is_ok_and(|s| s.success()));
    let o = child.wait_with_output().expect("reconstruct ends");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("cancelled"), "{:?}: {e}", o.status);
    assert!(!out.exists(), "nothing written");
}

/// A write that fails part way (the file-size limit of `ulimit -f`, with SIGXFSZ ignored,
/// stands in for a full disk: the write returns EFBIG) leaves neither the output nor its
/// temporary file, names the file, and ends with an error: for a session imported from a
/// PLUS sequence and for a reconstructed volume.
#[test]
fn a_write_cut_short_leaves_no_partial_file() {
    let dir = temp("cut-short");
    std::fs::create_dir_all(&dir).expect("dir");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let cfg = plus_file("SpinePhantom_NN_MEAN.xml").expect("data");
    let (session, volume) = (dir.join("imported.mcap"), dir.join("volume.mha"));
    let runs: [(&Path, Vec<&std::ffi::OsStr>); 2] = [
        (
            &session,
            vec![
                "export".as_ref(),
                seq.as_os_str(),
                "--config".as_ref(),
                cfg.as_os_str(),
                "--to".as_ref(),
                session.as_os_str(),
            ],
        ),
        (
            &volume,
            vec![
                "reconstruct".as_ref(),
                "--config".as_ref(),
                cfg.as_os_str(),
                "--seq".as_ref(),
                seq.as_os_str(),
                "--out".as_ref(),
                volume.as_os_str(),
            ],
        ),
    ];
    for (out, args) in runs {
        // 64 blocks (32 KiB or 64 KiB by the shell's unit): the output is megabytes.
        let o = Command::new("sh")
            .arg("-c")
            .arg(r#"trap '' XFSZ && ulimit -f 64 && exec "$0" "$@""#)
            .arg(env!("CARGO_BIN_EXE_echo3d"))
            .args(&args)
            .output()
            .expect("sh runs");
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{}: {e}", out.display());
        assert!(e.contains(&*out.file_name().expect("name").to_string_lossy()), "the error names the file: {e}");
        let left: Vec<_> = std::fs::read_dir(&dir).expect("dir").flatten().map(|e| e.file_name()).collect();
        assert!(left.is_empty(), "{}: left behind {left:?}", out.display());
    }
}

/// A recording that cannot be created is refused before the run with the OS error once
/// (a read-only folder printed it twice; a folder that is a file fails the same way, and
/// does so as root too).
#[test]
fn a_recording_that_cannot_be_created_says_so_once() {
    let file = temp("not-a-folder");
    std::fs::write(&file, b"x").expect("write");
    let e = fails(echo3d().args(["acquire", "--frames", "3", "--record"]).arg(file.join("s.mcap")));
    assert_eq!(e.matches("Not a directory").count(), 1, "{e}");
    assert!(e.contains("s.mcap"), "{e}");
}

/// An OpenIGTLink source with no server waits for its first IMAGE no longer than the run
/// is bounded (it waited 10 s whatever `--seconds` said).
#[test]
fn the_first_igtl_image_is_awaited_within_the_run_bound() {
    // A port nobody listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let e = fails(echo3d().args(["acquire", "--source", &format!("igtl:127.0.0.1:{port}"), "--seconds", "1"]));
    assert!(e.contains("no IMAGE within 1 s"), "{e}");
}

/// A run that accepted no frame fails and says why (it ended with exit 0 and
/// `accepted: 0`): here a session whose every frame the motion gate held back.
#[test]
fn a_run_that_accepts_nothing_fails() {
    use formats::session::{FrameOutcome, SessionCompression, SessionWriter};
    let recorded = temp("to-gate.mcap");
    let _ = std::fs::remove_file(&recorded);
    let mut c = echo3d();
    c.args(["acquire", "--source", "sim", "--frames", "3", "--seconds", "60", "--width", "16", "--height", "16"]);
    let o = c.args(["--spacing", "4", "--record"]).arg(&recorded).output().expect("acquire");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = formats::session::read_session(&recorded).expect("read");
    let gated = temp("all-gated.mcap");
    let _ = std::fs::remove_file(&gated);
    let mut w = SessionWriter::create(&gated, &s.header, SessionCompression::None).expect("create");
    for f in &s.frames {
        w.frame(&formats::session::FrameMeta { outcome: FrameOutcome::Gated, ..f.meta.clone() }, &f.pixels)
            .expect("frame");
    }
    w.finish().expect("finish");
    let e = fails(echo3d().args(["acquire", "--seconds", "60", "--source"]).arg(format!("replay:{}", gated.display())));
    assert!(e.contains("no frame was accepted"), "{e}");
}
