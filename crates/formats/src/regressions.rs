//! Regression tests for inputs that used to be read silently wrong (the hardening issue):
//! each is now an error that names the file and the field.

use std::path::Path;

use crate::{
    read_metaimage_bytes, read_nrrd_bytes, read_sequence_bytes, read_tracker_sequence_bytes, FormatError, PlusConfig,
};

fn sequence(dims: &str, status: &str, pixels: usize) -> Vec<u8> {
    let mut h = format!("ObjectType = Image\nNDims = 3\nDimSize = {dims}\nElementType = MET_UCHAR\n");
    h += "Seq_Frame0000_ProbeToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1\n";
    h += &format!("Seq_Frame0000_ProbeToTrackerTransformStatus = {status}\nElementDataFile = LOCAL\n");
    let mut b = h.into_bytes();
    b.extend(std::iter::repeat_n(7u8, pixels));
    b
}

fn field_of(e: &FormatError) -> String {
    e.to_string()
}

#[test]
fn sequence_with_a_zero_dimension_is_refused() {
    let e = read_sequence_bytes(&sequence("0 616 21", "OK", 0), Path::new("z.igs.mha")).unwrap_err();
    let m = field_of(&e);
    assert!(m.contains("z.igs.mha") && m.contains("DimSize") && m.contains("no frame"), "{m}");
}

#[test]
fn misspelt_transform_status_is_refused_not_taken_as_ok() {
    let e = read_sequence_bytes(&sequence("2 2 1", "BOGUS", 4), Path::new("s.igs.mha")).unwrap_err();
    let m = field_of(&e);
    assert!(m.contains("ProbeToTrackerTransformStatus") && m.contains("BOGUS"), "{m}");
    // The statuses PLUS writes still read, UNKNOWN included.
    for ok in ["OK", "INVALID", "UNKNOWN", "MISSING"] {
        assert!(read_sequence_bytes(&sequence("2 2 1", ok, 4), Path::new("s")).is_ok(), "{ok}");
    }
}

#[test]
fn metaimage_with_more_data_than_its_dims_is_refused() {
    let mut h =
        b"ObjectType = Image\nNDims = 2\nDimSize = 2 2\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n".to_vec();
    h.extend_from_slice(&[1, 2, 3, 4, 5, 6]);
    let m = field_of(&read_metaimage_bytes(&h, Path::new("v.mha")).unwrap_err());
    assert!(m.contains("v.mha") && m.contains("6 bytes") && m.contains("promises 4"), "{m}");
    // Compressed: the data inflate to more than the sizes promise.
    let z = crate::metaimage::deflate(&[9u8; 10], Path::new("v.mha")).expect("deflate");
    let mut c = format!(
        "ObjectType = Image\nNDims = 2\nDimSize = 2 2\nElementType = MET_UCHAR\nCompressedData = True\nCompressedDataSize = {}\nElementDataFile = LOCAL\n",
        z.len()
    )
    .into_bytes();
    c.extend_from_slice(&z);
    let m = field_of(&read_metaimage_bytes(&c, Path::new("c.mha")).unwrap_err());
    assert!(m.contains("c.mha") && m.contains("more than"), "{m}");
}

#[test]
fn nrrd_with_more_data_than_its_sizes_is_refused() {
    let mut b = b"NRRD0004\ntype: uint8\ndimension: 2\nsizes: 2 2\nencoding: raw\n\n".to_vec();
    b.extend_from_slice(&[1, 2, 3, 4, 5]);
    let m = field_of(&read_nrrd_bytes(&b, Path::new("v.nrrd")).unwrap_err());
    assert!(m.contains("v.nrrd") && m.contains("5 bytes"), "{m}");
}

fn config(body: &str) -> Result<PlusConfig, FormatError> {
    PlusConfig::from_bytes(format!("<PlusConfiguration version=\"2.1\">{body}").as_bytes(), Path::new("c.xml"))
}

#[test]
fn xml_without_its_closing_root_tag_is_refused() {
    let m = field_of(&config("<VolumeReconstruction OutputSpacing=\"1 1 1\"/>").unwrap_err());
    assert!(m.contains("c.xml") && m.contains("PlusConfiguration") && m.contains("truncated"), "{m}");
    assert!(config("<VolumeReconstruction OutputSpacing=\"1 1 1\"/></PlusConfiguration>").is_ok());
}

#[test]
fn clip_rectangles_out_of_range_are_refused() {
    let vr = |a: &str| config(&format!("<VolumeReconstruction {a}/></PlusConfiguration>"));
    for bad in ["ClipRectangleSize=\"-5 40\"", "ClipRectangleSize=\"4294967295 10\"", "ClipRectangleOrigin=\"-1 0\""] {
        let m = field_of(&vr(bad).unwrap_err());
        assert!(m.contains("c.xml") && m.contains("ClipRectangle"), "{bad}: {m}");
    }
    // PLUS's "no clipping" stays valid.
    assert!(vr("ClipRectangleSize=\"0 0\"").is_ok());
}

#[test]
fn an_unbounded_hole_filling_kernel_is_refused() {
    let el = |size: &str| {
        config(&format!(
            "<VolumeReconstruction FillHoles=\"ON\"><HoleFilling><HoleFillingElement Type=\"GAUSSIAN\" Size=\"{size}\" Stdev=\"1\" MinimumKnownVoxelsRatio=\"0.5\"/></HoleFilling></VolumeReconstruction></PlusConfiguration>"
        ))
    };
    let m = field_of(&el("100001").unwrap_err());
    assert!(m.contains("Size") && m.contains("at most 63"), "{m}");
    assert!(el("5").is_ok());
}

/// A header promising far more data than memory holds is refused before any allocation.
#[test]
fn an_absurd_dim_size_is_refused_before_allocating() {
    let h = b"ObjectType = Image\nNDims = 3\nDimSize = 60000 60000 60000\nElementType = MET_FLOAT\nCompressedData = True\nElementDataFile = LOCAL\nxx";
    let m = field_of(&read_metaimage_bytes(h, Path::new("big.mha")).unwrap_err());
    assert!(m.contains("DimSize") && m.contains("budget"), "{m}");
    let n = b"NRRD0004\ntype: float\ndimension: 3\nsizes: 60000 60000 60000\nencoding: gzip\n\nxx";
    let m = field_of(&read_nrrd_bytes(n, Path::new("big.nrrd")).unwrap_err());
    assert!(m.contains("sizes") && m.contains("budget"), "{m}");
}

/// PLUS's tracker buffers (`DimSize = 0 0 N` and N bytes that are no image) read as poses
/// only; a sequence with images reads the same either way, and one without images is
/// still refused where images are needed.
#[test]
fn a_tracker_buffer_reads_as_poses_only() {
    let mut b = b"ObjectType = Image\nNDims = 3\nDimSize = 0 0 2\nElementType = MET_UCHAR\n".to_vec();
    for k in 0..2 {
        b.extend(format!("Seq_Frame000{k}_ProbeToTrackerTransform = 1 0 0 {k} 0 1 0 0 0 0 1 0 0 0 0 1\nSeq_Frame000{k}_ProbeToTrackerTransformStatus = OK\nSeq_Frame000{k}_Timestamp = {k}.5\n").bytes());
    }
    b.extend(b"ElementDataFile = LOCAL\n\x07\xb0");
    let s = read_tracker_sequence_bytes(&b, Path::new("t.igs.mha")).expect("tracker buffer");
    assert_eq!((s.width, s.height, s.frames.len(), s.pixels.len()), (0, 0, 2, 0));
    assert_eq!(s.frames[1].fields.timestamp_secs, Some(1.5));
    assert!(read_sequence_bytes(&b, Path::new("t.igs.mha")).is_err(), "no images where images are needed");
    let seq = sequence("2 2 2", "OK", 8);
    assert_eq!(read_tracker_sequence_bytes(&seq, Path::new("s")).expect("seq").pixels.len(), 8);
}

fn valid_files() -> Vec<Vec<u8>> {
    let seq = sequence("2 2 2", "OK", 8);
    let mut mha =
        b"ObjectType = Image\nNDims = 2\nDimSize = 2 2\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n".to_vec();
    mha.extend_from_slice(&[1, 2, 3, 4]);
    let mut nrrd = b"NRRD0004\ntype: uint8\ndimension: 2\nsizes: 2 2\nencoding: raw\n\n".to_vec();
    nrrd.extend_from_slice(&[1, 2, 3, 4]);
    let xml = b"<PlusConfiguration version=\"2.1\"><CoordinateDefinitions><Transform From=\"Image\" To=\"Probe\" Matrix=\"1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\"/></CoordinateDefinitions><VolumeReconstruction OutputSpacing=\"1 1 1\" ClipRectangleOrigin=\"0 0\" ClipRectangleSize=\"2 2\"/></PlusConfiguration>".to_vec();
    vec![seq, mha, nrrd, xml]
}

proptest::proptest! {
    /// Every reader on arbitrary bytes: an error or a value, never a panic.
    #[test]
    fn readers_never_panic_on_arbitrary_bytes(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
        let p = Path::new("fuzz");
        let _ = read_metaimage_bytes(&bytes, p);
        let _ = read_nrrd_bytes(&bytes, p);
        let _ = read_sequence_bytes(&bytes, p);
        let _ = read_tracker_sequence_bytes(&bytes, p);
        let _ = PlusConfig::from_bytes(&bytes, p);
    }

    /// Every reader on valid files with a few bytes changed, cut or appended.
    #[test]
    fn readers_never_panic_on_mutated_files(which in 0usize..4, edits in proptest::collection::vec((0usize..400, proptest::num::u8::ANY), 0..6),
                                            cut in 0usize..400) {
        let mut b = valid_files()[which].clone();
        for (at, v) in &edits {
            let i = at % b.len();
            b[i] = *v;
        }
        b.truncate(b.len().min(cut.max(1)));
        let p = Path::new("mutated");
        let _ = read_metaimage_bytes(&b, p);
        let _ = read_nrrd_bytes(&b, p);
        let _ = read_sequence_bytes(&b, p);
        let _ = read_tracker_sequence_bytes(&b, p);
        let _ = PlusConfig::from_bytes(&b, p);
    }
}
