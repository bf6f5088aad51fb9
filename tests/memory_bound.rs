//! Every reader through the binary, on files whose header numbers are drawn from the
//! extremes (0, -1, 2^31, 2^32 + 1, 1e308, NaN, inf, ...), run under an address-space
//! limit (`ulimit -v`, 2 GiB) with a memory budget of 256 MB: each run ends (within 60 s)
//! with success or an error, never a panic or an abort. An allocation sized by input that
//! the budget does not cover aborts there ("memory allocation of N bytes failed"), so a
//! pass means every such allocation is checked against the budget or fallible.

use std::path::{Path, PathBuf};
use std::process::Command;

use proptest::prelude::*;

/// The address-space limit the runs get, KiB.
const LIMIT_KIB: u64 = 2 << 20;

fn temp(name: &str) -> PathBuf {
    crate::scratch::dir("memory-bound").join(name)
}

/// Header numbers from the extremes.
const EXTREMES: [&str; 18] = [
    "0",
    "1",
    "2",
    "3",
    "-1",
    "0.5",
    "1e-300",
    "255",
    "65536",
    "600",
    "2147483647",
    "4294967297",
    "18446744073709551617",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "",
];

/// A header field: its usual value, or (`Some(i)`) extreme `i`.
type Field = Option<usize>;

fn val(f: Field, usual: &'static str) -> &'static str {
    f.map_or(usual, |i| EXTREMES[i % EXTREMES.len()])
}

/// The pixel bytes `dims` (as written in a header) need, when that is a small number.
fn bytes_for(dims: [&str; 3]) -> Option<usize> {
    let n = dims.iter().try_fold(1usize, |n, d| n.checked_mul(d.parse::<usize>().ok()?))?;
    (n <= 1 << 22).then_some(n)
}

/// Runs `echo3d args` under the limit and the budget; panics with the run's story when it
/// panicked, aborted, was killed or ran past 60 s.
fn bounded(args: &[&std::ffi::OsStr], what: &str) {
    let out = Command::new("sh")
        .arg("-c")
        .arg(format!(r#"ulimit -v {LIMIT_KIB} && exec timeout -s KILL 60 "$0" "$@""#))
        .arg(env!("CARGO_BIN_EXE_echo3d"))
        .args(args)
        .env("ECHO3D_MEMORY_BUDGET_MB", "256")
        .env("RAYON_NUM_THREADS", "2")
        .output()
        .expect("sh runs");
    let err = String::from_utf8_lossy(&out.stderr);
    let code = out.status.code();
    assert!(
        matches!(code, Some(0..=2)) && !err.contains("panicked") && !err.contains("memory allocation of"),
        "{what}: exit {code:?} (124/137: past 60 s; 134: abort)\n{err}"
    );
    if code != Some(0) {
        assert!(err.contains("error"), "{what}: a failure says why\n{err}");
    }
}

fn os(s: &str) -> &std::ffi::OsStr {
    std::ffi::OsStr::new(s)
}

/// Pixel bytes: what the header's sizes need (`None`), or so many.
type DataLen = Option<usize>;

fn pixels(path: &Path, header: String, dims: [&str; 3], data: DataLen) {
    let n = data.or(bytes_for(dims)).unwrap_or(16);
    let mut b = header.into_bytes();
    b.extend((0..n).map(|i| (i * 37 % 251) as u8));
    std::fs::write(path, b).expect("write");
}

/// A MetaImage volume (16^3 as usual) with sizes, spacing, offset and channels from the
/// extremes, its data raw or (`compressed`) claimed compressed.
fn metaimage(path: &Path, f: &[Field; 7], compressed: bool, data: DataLen) {
    let dims = [val(f[0], "16"), val(f[1], "16"), val(f[2], "16")];
    let mut h = format!(
        "ObjectType = Image\nNDims = 3\nDimSize = {} {} {}\nElementType = MET_UCHAR\nElementSpacing = {} 1 1\nOffset = {} 0 0\nElementNumberOfChannels = {}\n",
        dims[0], dims[1], dims[2], val(f[3], "1"), val(f[4], "0"), val(f[5], "1"),
    );
    if compressed {
        h += &format!("CompressedData = True\nCompressedDataSize = {}\n", val(f[6], "16"));
    }
    h += "ElementDataFile = LOCAL\n";
    pixels(path, h, dims, data);
}

/// An NRRD volume (16^3 as usual) with sizes, spacing and origin from the extremes.
fn nrrd(path: &Path, f: &[Field; 7], gzip: bool, data: DataLen) {
    let dims = [val(f[0], "16"), val(f[1], "16"), val(f[2], "16")];
    let h = format!(
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: {} {} {}\nspace: left-posterior-superior\nspace directions: ({},0,0) (0,{},0) (0,0,1)\nspace origin: ({},0,0)\nencoding: {}\n\n",
        dims[0], dims[1], dims[2], val(f[3], "1"), val(f[4], "1"), val(f[5], "0"),
        if gzip { "gzip" } else { "raw" },
    );
    pixels(path, h, dims, data);
}

/// A PLUS config whose pose, grid, clip rectangle and hole filling come from the extremes.
fn config(path: &Path, f: &[Field; 7]) {
    let x = format!(
        r#"<PlusConfiguration version="2.1"><CoordinateDefinitions><Transform From="Image" To="Probe" Matrix="{} 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"/></CoordinateDefinitions><VolumeReconstruction OutputSpacing="{} {} 1" OutputOrigin="0 0 0" OutputExtent="0 {} 0 20 0 20" ClipRectangleOrigin="{} 0" ClipRectangleSize="{} 16" FillHoles="ON"><HoleFilling><HoleFillingElement Type="GAUSSIAN" Size="{}" Stdev="1" MinimumKnownVoxelsRatio="0.1"/></HoleFilling></VolumeReconstruction></PlusConfiguration>"#,
        val(f[0], "1"),
        val(f[1], "1"),
        val(f[2], "1"),
        val(f[3], "30"),
        val(f[4], "0"),
        val(f[5], "30"),
        val(f[6], "3"),
    );
    std::fs::write(path, x).expect("write");
}

/// A tracked sequence of 3 frames of 32 x 32 as usual (sizes, spacing, poses and
/// timestamps from the extremes).
fn sequence(path: &Path, f: &[Field; 7], data: DataLen) {
    let dims = [val(f[0], "32"), val(f[1], "32"), val(f[2], "3")];
    let mut h = format!(
        "ObjectType = Image\nNDims = 3\nDimSize = {} {} {}\nElementType = MET_UCHAR\nElementSpacing = {} 1 1\n",
        dims[0],
        dims[1],
        dims[2],
        val(f[3], "1"),
    );
    for (k, usual) in ["0", "1", "2"].into_iter().enumerate() {
        h += &format!(
            "Seq_Frame{k:04}_ProbeToTrackerTransform = 1 0 0 {} 0 1 0 0 0 0 1 {} 0 0 0 1\nSeq_Frame{k:04}_ProbeToTrackerTransformStatus = OK\nSeq_Frame{k:04}_ReferenceToTrackerTransform = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\nSeq_Frame{k:04}_ReferenceToTrackerTransformStatus = OK\nSeq_Frame{k:04}_Timestamp = {}\n",
            val(f[4].map(|i| i + k), "0"), val(f[5], usual), val(f[6].map(|i| i + k), usual),
        );
    }
    h += "ElementDataFile = LOCAL\n";
    pixels(path, h, dims, data);
}

/// Each field its usual value three times in four, else one of the extremes.
fn fields() -> impl Strategy<Value = [Field; 7]> {
    let field = prop_oneof![3 => Just(None), 1 => (0usize..EXTREMES.len()).prop_map(Some)];
    proptest::array::uniform7(field)
}

/// Data lengths: what the sizes need (most often), none, or a few bytes.
fn data_len() -> impl Strategy<Value = DataLen> {
    prop_oneof![4 => Just(None), 1 => Just(Some(0usize)), 1 => (1usize..64).prop_map(Some)]
}

/// Image sizes (`--width`, `--height`): small most often, else from the extremes of the
/// flag (the renderer's buffers and ray cache scale with them).
fn image_size() -> impl Strategy<Value = (&'static str, &'static str)> {
    let side = prop_oneof![4 => Just("32"), 1 => proptest::sample::select(vec!["0", "1", "8192", "8193", "65536", "-1", "1e9"])];
    (side.clone(), side)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// MetaImage and NRRD volumes into `render` (and so into the renderer's buffers).
    #[test]
    fn volumes_with_extreme_headers_end_within_the_budget(f in fields(), packed in proptest::bool::weighted(0.2), nrrd_file: bool, data in data_len(), size in image_size()) {
        let path = temp(if nrrd_file { "v.nrrd" } else { "v.mha" });
        if nrrd_file { nrrd(&path, &f, packed, data) } else { metaimage(&path, &f, packed, data) }
        let png = temp("v.png");
        let args = [os("render"), os("--volume"), path.as_os_str(), os("--out"), png.as_os_str(), os("--width"), os(size.0), os("--height"), os(size.1)];
        bounded(&args, &format!("render {f:?} packed {packed} nrrd {nrrd_file} data {data:?} size {size:?}"));
    }

    /// PLUS configs (grid, clip rectangle, hole filling) into `reconstruct`.
    #[test]
    fn configs_with_extreme_values_end_within_the_budget(f in fields()) {
        let (cfg, seq, out) = (temp("c.xml"), temp("c-seq.igs.mha"), temp("c-out.mha"));
        config(&cfg, &f);
        sequence(&seq, &[None; 7], None);
        let args = [os("reconstruct"), os("--config"), cfg.as_os_str(), os("--seq"), seq.as_os_str(), os("--out"), out.as_os_str()];
        bounded(&args, &format!("reconstruct config {f:?}"));
    }

    /// Tracked sequences (sizes, spacing, poses, timestamps) into `reconstruct`.
    #[test]
    fn sequences_with_extreme_headers_end_within_the_budget(f in fields(), data in data_len()) {
        let (cfg, seq, out) = (temp("s.xml"), temp("s-seq.igs.mha"), temp("s-out.mha"));
        config(&cfg, &[None; 7]);
        sequence(&seq, &f, data);
        let args = [os("reconstruct"), os("--config"), cfg.as_os_str(), os("--seq"), seq.as_os_str(), os("--out"), out.as_os_str()];
        bounded(&args, &format!("reconstruct sequence {f:?} data {data:?}"));
    }
}

/// The well-formed pair the properties vary reconstructs: the runs above reach the
/// reconstruction, not only the readers' first checks.
#[test]
fn the_unvaried_config_and_sequence_reconstruct() {
    let (cfg, seq, out) = (temp("ok.xml"), temp("ok-seq.igs.mha"), temp("ok-out.mha"));
    config(&cfg, &[None; 7]);
    sequence(&seq, &[None; 7], None);
    let o = Command::new(env!("CARGO_BIN_EXE_echo3d"))
        .args([
            os("reconstruct"),
            os("--config"),
            cfg.as_os_str(),
            os("--seq"),
            seq.as_os_str(),
            os("--out"),
            out.as_os_str(),
        ])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.exists());
}
