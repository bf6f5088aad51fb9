//! Our PLUS-compatible reconstruction of real tracked freehand data (PLUS toolkit test
//! data, BSD-3) against PLUS's own reference volumes: same grid, and voxel for voxel
//! identical. The comparison (grid check, differing voxels, NCC, Dice) is written here,
//! independent of the reconstruction code it checks; files are read with `formats`.

use std::path::PathBuf;

use bench::data::plus_file;
use formats::{read_metaimage, ElementType, PlusConfig, RawImage};
use plus::reconstruct;

/// Figures of one comparison.
#[derive(Debug)]
struct Agreement {
    differing: usize,
    max_abs_diff: u8,
    ncc: f64,
    dice: f64,
}

fn compare(ours: &[u8], reference: &[u8]) -> Agreement {
    assert_eq!(ours.len(), reference.len());
    let mut differing = 0;
    let mut max_abs_diff = 0u8;
    let (mut inter, mut a_n, mut b_n) = (0usize, 0usize, 0usize);
    let mut pairs = Vec::new();
    for (&a, &b) in ours.iter().zip(reference) {
        if a != b {
            differing += 1;
            max_abs_diff = max_abs_diff.max(a.abs_diff(b));
        }
        a_n += (a != 0) as usize;
        b_n += (b != 0) as usize;
        inter += (a != 0 && b != 0) as usize;
        if a != 0 || b != 0 {
            pairs.push((a as f64, b as f64));
        }
    }
    let n = pairs.len() as f64;
    let (ma, mb) = pairs.iter().fold((0.0, 0.0), |(x, y), (a, b)| (x + a / n, y + b / n));
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (a, b) in &pairs {
        sab += (a - ma) * (b - mb);
        saa += (a - ma) * (a - ma);
        sbb += (b - mb) * (b - mb);
    }
    Agreement { differing, max_abs_diff, ncc: sab / (saa * sbb).sqrt(), dice: 2.0 * inter as f64 / (a_n + b_n) as f64 }
}

/// PLUS prints header numbers with 6 significant digits.
fn same_to_6_digits(ours: f64, printed: f64) -> bool {
    let scale = if printed == 0.0 { 1.0 } else { 10f64.powf(printed.abs().log10().floor() - 5.0) };
    (ours - printed).abs() <= 0.5 * scale + 1e-12
}

fn check_against_reference(config: &str, reference: &str) -> Agreement {
    let cfg = PlusConfig::read(&plus_file(config).expect("data")).expect("config");
    let seq = formats::read_sequence(&plus_file("SpinePhantomFreehand.igs.mha").expect("data")).expect("sequence");
    let (ours, report) = reconstruct(&cfg, &seq, None, 2, None).expect("reconstruct");
    let refv: RawImage = read_metaimage(&plus_file(reference).expect("data")).expect("reference");
    assert_eq!(report.frames_used, 21, "all frames of the spine sequence are valid");
    assert_eq!(ours.element, ElementType::U8);
    assert_eq!(ours.dims, refv.dims, "dims");
    assert_eq!(ours.spacing_mm, refv.spacing_mm, "spacing");
    for a in 0..3 {
        assert!(
            same_to_6_digits(ours.origin_mm[a], refv.origin_mm[a]),
            "origin {:?} vs {:?}",
            ours.origin_mm,
            refv.origin_mm
        );
    }
    let agreement = compare(&ours.data, &refv.data);
    eprintln!("{config} vs {reference}: {agreement:?}");
    agreement
}

#[test]
fn spine_nn_mean_stick_equals_plus_voxel_for_voxel() {
    let a = check_against_reference("SpinePhantom_NN_MEAN.xml", "ref/SpinePhantom_NN_MEAN.mha");
    assert_eq!((a.differing, a.max_abs_diff), (0, 0), "{a:?}");
    assert!(a.ncc > 0.999_999 && a.dice == 1.0, "{a:?}");
}

#[test]
fn spine_linear_maximum_equals_plus_voxel_for_voxel() {
    let a = check_against_reference("SpinePhantom_LN_MAXI.xml", "ref/SpinePhantom_LN_MAXI.mha");
    assert_eq!((a.differing, a.max_abs_diff), (0, 0), "{a:?}");
    assert!(a.ncc > 0.999_999 && a.dice == 1.0, "{a:?}");
}

#[test]
fn reconstruction_is_thread_count_independent() {
    let cfg = PlusConfig::read(&plus_file("SpinePhantom_LN_MAXI.xml").expect("data")).expect("config");
    let seq = formats::read_sequence(&plus_file("SpinePhantomFreehand.igs.mha").expect("data")).expect("sequence");
    for method in [recon::MethodKind::Nn, recon::MethodKind::Linear] {
        let (one, _) = reconstruct(&cfg, &seq, Some(method), 1, None).expect("1 thread");
        let (three, _) = reconstruct(&cfg, &seq, Some(method), 3, None).expect("3 threads");
        assert!(one.data == three.data, "{method:?}");
    }
}

#[test]
fn nwire_reconstructs_with_every_frame() {
    let cfg = PlusConfig::read(&plus_file("NwirePhantomFreehand_LN_MEAN.xml").expect("data")).expect("config");
    let seq = formats::read_sequence(&plus_file("NwirePhantomFreehand.igs.mha").expect("data")).expect("sequence");
    let (vol, report) = reconstruct(&cfg, &seq, None, 2, None).expect("reconstruct");
    assert_eq!(report.frames, 97);
    assert_eq!(report.frames_used, 97, "{:?}", report.skipped);
    assert!(report.reached_fraction > 0.3, "{}", report.reached_fraction);
    assert!(vol.data.iter().any(|&v| v > 0));
}

#[test]
fn cli_reconstruct_writes_the_volume_and_one_json_line() {
    let dir = std::env::temp_dir().join(format!("echo3d-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let out: PathBuf = dir.join("nn.nrrd");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_echo3d"))
        .arg("reconstruct")
        .arg("--config")
        .arg(plus_file("SpinePhantom_NN_MEAN.xml").expect("data"))
        .arg("--seq")
        .arg(plus_file("SpinePhantomFreehand.igs.mha").expect("data"))
        .arg("--out")
        .arg(&out)
        .arg("--json")
        .output()
        .expect("run echo3d");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "{stdout}");
    let v: serde_json::Value = serde_json::from_str(lines[0]).expect("json");
    assert_eq!(v["frames_used"], 21);
    assert_eq!(v["grid"]["dims"], serde_json::json!([147, 106, 105]));
    assert!(v["total_ms"].as_f64().is_some_and(|t| t > 0.0));
    let written = formats::read_nrrd(&out).expect("nrrd");
    let reference = read_metaimage(&plus_file("ref/SpinePhantom_NN_MEAN.mha").expect("data")).expect("ref");
    assert_eq!(compare(&written.data, &reference.data).differing, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_inputs_give_errors_that_name_the_file() {
    let dir = std::env::temp_dir().join(format!("echo3d-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let cfg = dir.join("bad.xml");
    std::fs::write(&cfg, "<PlusConfiguration><VolumeReconstruction OutputSpacing=\"a b c\"/></PlusConfiguration>")
        .expect("write");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_echo3d"))
        .args(["reconstruct", "--config"])
        .arg(&cfg)
        .arg("--seq")
        .arg(plus_file("SpinePhantomFreehand.igs.mha").expect("data"))
        .arg("--out")
        .arg(dir.join("x.mha"))
        .output()
        .expect("run");
    assert!(!output.status.success());
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(err.contains("bad.xml") && err.contains("OutputSpacing"), "{err}");
    assert!(!dir.join("x.mha").exists(), "nothing written on error");
    let _ = std::fs::remove_dir_all(&dir);
}

/// FNV-1a (64-bit) of a byte string: a fingerprint of a whole volume.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

/// The paper's methods on the spine sweep give, voxel for voxel, the volumes they gave
/// before the speed-ups of issue 11 (backward values normalised as they are written,
/// cast-based rounding): fingerprints and reached-voxel counts of
/// `echo3d reconstruct --method M` at commit 6786eee, at 1 and 2 threads.
#[test]
fn paper_methods_on_the_spine_are_unchanged_by_the_speed_ups() {
    let cfg = PlusConfig::read(&plus_file("SpinePhantom_NN_MEAN.xml").expect("data")).expect("config");
    let seq = formats::read_sequence(&plus_file("SpinePhantomFreehand.igs.mha").expect("data")).expect("sequence");
    for (method, fingerprint, nonzero) in [
        (recon::MethodKind::Octahedral, 0x5be3_871f_be5d_354a_u64, 560_323),
        (recon::MethodKind::Backward, 0xcd4f_109c_0f9e_16da, 450_201),
    ] {
        for threads in [1, 2] {
            let (vol, _) = reconstruct(&cfg, &seq, Some(method), threads, None).expect("reconstruct");
            let reached = vol.data.iter().filter(|&&v| v != 0).count();
            assert_eq!(
                (fnv1a(&vol.data), reached),
                (fingerprint, nonzero),
                "{method:?}, {threads} threads: the volume changed"
            );
        }
    }
}

/// The backward mapping at W2 (the `bench recon` W2 frames: 300 simulated 256 x 256 frames
/// into the live grid at 0.5 mm, whole-image mask) gives, voxel for voxel, the volume of
/// commit 0a4d245 (before its speed-ups: coordinates summed per column and row,
/// clip tested as floats, tabled decay, f32 rounding), at 1 and 2 threads.
#[test]
fn backward_mapping_at_w2_is_unchanged_by_the_speed_ups() {
    use recon::{Frame, Method, ReconParams, Reconstructor};
    let w2 = bench::pipeline::w2_frames().expect("frames");
    for threads in [1, 2] {
        let mut rec =
            Reconstructor::<u8>::new(w2.grid, ReconParams::with_method(Method::BACKWARD, threads)).expect("grid");
        for (i, (pose, pixels)) in w2.frames.iter().enumerate() {
            let frame =
                Frame { number: i as u64, width: w2.width, height: w2.height, pixels, reference_from_image: *pose };
            rec.insert(&frame).expect("insert");
        }
        assert_eq!(fnv1a(&rec.buffer().values), 0x8c26_b483_66d5_4985, "{threads} threads: the volume changed");
    }
}
