//! PLUS tracked-frame sequences (`.igs.mha`, `.igs.nrrd`): a W x H x N image whose
//! per-frame fields `Seq_FrameNNNN_<Name>` carry transforms (`...Transform` with
//! `...TransformStatus`), `Timestamp` and `ImageStatus`. Frames are converted to the MF
//! orientation on read, as PLUS does (UF mirrors x, MN mirrors y, UN both).

use std::path::Path;

use geom::Mat4;

use crate::error::{read_file, write_file_safely, FormatError};
use crate::image::{ElementType, RawImage};
use crate::metaimage::{header_text, read_metaimage_bytes};
use crate::nrrd::{nrrd_bytes, read_nrrd_bytes};
use crate::transforms::{TransformName, TransformStatus};

/// `UltrasoundImageOrientation`: the first letter says whether image x runs along the
/// transducer's marked (M) or unmarked (U) side, the second whether image y runs to the
/// far (F) or near (N) end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageOrientation {
    /// Marked, far: the orientation reconstruction works in.
    Mf,
    /// Unmarked, far: x mirrored.
    Uf,
    /// Marked, near: y mirrored.
    Mn,
    /// Unmarked, near: both mirrored.
    Un,
}

impl ImageOrientation {
    /// Parses the two leading letters (a third letter, A or D, describes volumes only).
    pub fn parse(s: &str) -> Option<Self> {
        let s = s.trim().to_ascii_uppercase();
        Some(match s.get(..2)? {
            "MF" => ImageOrientation::Mf,
            "UF" => ImageOrientation::Uf,
            "MN" => ImageOrientation::Mn,
            "UN" => ImageOrientation::Un,
            _ => return None,
        })
    }
}

/// Per-frame fields of one tracked frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameFields {
    /// Transforms present in this frame: name, matrix, and status (`None` when the
    /// `...TransformStatus` field is missing, which makes PLUS reject the frame).
    pub transforms: Vec<(TransformName, Mat4, Option<TransformStatus>)>,
    /// `Timestamp`, seconds.
    pub timestamp_secs: Option<f64>,
    /// `ImageStatus` is OK (or absent).
    pub image_ok: bool,
    /// Every other field, in file order.
    pub other: Vec<(String, String)>,
}

/// One frame: its fields; pixels live in [`Sequence::pixels`].
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceFrame {
    /// Frame number in the file.
    pub index: usize,
    /// Its fields.
    pub fields: FrameFields,
}

/// A tracked-frame sequence, pixels in MF orientation.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Samples per pixel.
    pub channels: usize,
    /// Sample type.
    pub element: ElementType,
    /// Orientation the file was stored in (pixels have been converted to MF).
    pub stored_orientation: ImageOrientation,
    /// The frames.
    pub frames: Vec<SequenceFrame>,
    /// Fields that are not per frame (other than geometry), in file order.
    pub global_fields: Vec<(String, String)>,
    /// All frames' samples, frame after frame, MF orientation.
    pub pixels: Vec<u8>,
}

impl Sequence {
    /// Bytes per frame.
    pub fn frame_bytes(&self) -> usize {
        self.width * self.height * self.channels * self.element.size()
    }

    /// Samples of frame `i` (MF orientation; pixel (x, y) at `(y * width + x) * channels`).
    pub fn frame_pixels(&self, i: usize) -> &[u8] {
        let n = self.frame_bytes();
        &self.pixels[i * n..(i + 1) * n]
    }
}

fn parse_frame_key(key: &str) -> Option<(usize, &str)> {
    let rest = key.strip_prefix("Seq_Frame")?;
    let digits = rest.find('_')?;
    let idx: usize = rest[..digits].parse().ok()?;
    Some((idx, &rest[digits + 1..]))
}

fn line_of(bytes: &[u8], key: &str) -> usize {
    let needle = key.as_bytes();
    let mut line = 1;
    let head = &bytes[..bytes.len().min(64 << 20)];
    for (i, &b) in head.iter().enumerate() {
        if b == b'\n' {
            line += 1;
            if head[i + 1..].starts_with(needle) {
                return line;
            }
        }
    }
    0
}

/// Parses a sequence from bytes (MetaImage or NRRD, by content).
pub fn read_sequence_bytes(bytes: &[u8], path: &Path) -> Result<Sequence, FormatError> {
    let image =
        if bytes.starts_with(b"NRRD") { read_nrrd_bytes(bytes, path)? } else { read_metaimage_bytes(bytes, path)? };
    sequence_from_image(image, path, |key| line_of(bytes, key), false)
}

/// Reads a tracker buffer: a sequence whose frames may hold no image. PLUS writes its
/// tracker buffers with `DimSize = 0 0 N` and N bytes after the header that are no image;
/// such a file's poses and time stamps are read and its bytes after the header are not
/// (its `pixels` are empty). A sequence with images reads as [`read_sequence`] reads it.
pub fn read_tracker_sequence(path: &Path) -> Result<Sequence, FormatError> {
    let bytes = read_file(path)?;
    read_tracker_sequence_bytes(&bytes, path)
}

/// [`read_tracker_sequence`] from bytes.
pub fn read_tracker_sequence_bytes(bytes: &[u8], path: &Path) -> Result<Sequence, FormatError> {
    const LOCAL: &[u8] = b"ElementDataFile = LOCAL";
    let header_end = bytes
        .windows(LOCAL.len())
        .position(|w| w == LOCAL)
        .and_then(|i| bytes[i..].iter().position(|&b| b == b'\n').map(|n| i + n + 1));
    let no_image = |header: &[u8]| {
        String::from_utf8_lossy(header).lines().any(|l| {
            l.split_once('=').is_some_and(|(k, v)| k.trim() == "DimSize" && v.split_whitespace().any(|d| d == "0"))
        })
    };
    match header_end {
        Some(end) if !bytes.starts_with(b"NRRD") && no_image(&bytes[..end]) => {
            let image = read_metaimage_bytes(&bytes[..end], path)?;
            sequence_from_image(image, path, |key| line_of(bytes, key), true)
        }
        _ => read_sequence_bytes(bytes, path),
    }
}

/// The sequence `image` holds; `poses_only`: its frames may hold no image (width or
/// height 0, no pixels).
fn sequence_from_image(
    image: RawImage,
    path: &Path,
    line: impl Fn(&str) -> usize,
    poses_only: bool,
) -> Result<Sequence, FormatError> {
    let (width, height, n) = match image.dims.as_slice() {
        [w, h] => (*w, *h, 1),
        [w, h, n] => (*w, *h, *n),
        other => {
            return Err(FormatError::field(
                path,
                line("DimSize"),
                "DimSize",
                format!("a sequence has 2 or 3 dimensions, found {}", other.len()),
            ))
        }
    };
    if n == 0 || (!poses_only && (width == 0 || height == 0)) {
        return Err(FormatError::field(
            path,
            line("DimSize"),
            "DimSize",
            format!("{width} x {height} pixels x {n} frames holds no frame"),
        ));
    }
    let mut frames: Vec<SequenceFrame> = (0..n)
        .map(|index| SequenceFrame { index, fields: FrameFields { image_ok: true, ..Default::default() } })
        .collect();
    let mut statuses: Vec<Vec<(String, TransformStatus)>> = vec![Vec::new(); n];
    let mut global_fields = Vec::new();
    let mut orientation = ImageOrientation::Mf;
    for (key, value) in &image.fields {
        if key == "UltrasoundImageOrientation" {
            orientation = ImageOrientation::parse(value).ok_or_else(|| {
                FormatError::field(
                    path,
                    line(key),
                    key,
                    format!("`{value}` is not one of MF, UF, MN, UN (with optional A/D)"),
                )
            })?;
            continue;
        }
        let Some((idx, name)) = parse_frame_key(key) else {
            global_fields.push((key.clone(), value.clone()));
            continue;
        };
        if idx >= n {
            return Err(FormatError::field(path, line(key), key, format!("frame {idx} but the file holds {n} frames")));
        }
        let f = &mut frames[idx].fields;
        if let Some(t) = name.strip_suffix("TransformStatus") {
            // PLUS would read a misspelt status as UNKNOWN, which ranks below OK and so
            // passes a chain: refuse it instead.
            let status = TransformStatus::from_name(value).ok_or_else(|| {
                FormatError::field(
                    path,
                    line(key),
                    key,
                    format!("`{value}` is not a transform status (OK, INVALID, MISSING, ...)"),
                )
            })?;
            statuses[idx].push((t.to_string(), status));
        } else if let Some(t) = name.strip_suffix("Transform") {
            let tn = TransformName::parse(t)
                .ok_or_else(|| FormatError::field(path, line(key), key, "transform name is not `AToB`"))?;
            let vals: Result<Vec<f64>, _> = value.split_whitespace().map(str::parse::<f64>).collect();
            let vals = vals.ok().filter(|v| v.len() == 16).ok_or_else(|| {
                FormatError::field(path, line(key), key, "expected 16 numbers (a row-major 4x4 matrix)")
            })?;
            let mut arr = [0.0; 16];
            arr.copy_from_slice(&vals);
            f.transforms.push((tn, Mat4::from_row_major(arr), None));
        } else if name == "Timestamp" {
            let t = value
                .trim()
                .parse::<f64>()
                .map_err(|_| FormatError::field(path, line(key), key, format!("`{value}` is not a number")))?;
            f.timestamp_secs = Some(t);
        } else if name == "ImageStatus" {
            f.image_ok = value.trim() == "OK";
        } else {
            f.other.push((name.to_string(), value.clone()));
        }
    }
    for (frame, st) in frames.iter_mut().zip(statuses) {
        for (tname, s) in st {
            if let Some(t) = frame.fields.transforms.iter_mut().find(|t| t.0.to_string() == tname) {
                t.2 = Some(s);
            }
        }
    }
    let mut seq = Sequence {
        width,
        height,
        channels: image.channels,
        element: image.element,
        stored_orientation: orientation,
        frames,
        global_fields,
        pixels: image.data,
    };
    to_mf(&mut seq);
    Ok(seq)
}

fn to_mf(seq: &mut Sequence) {
    let (flip_x, flip_y) = match seq.stored_orientation {
        ImageOrientation::Mf => return,
        ImageOrientation::Uf => (true, false),
        ImageOrientation::Mn => (false, true),
        ImageOrientation::Un => (true, true),
    };
    let px = seq.channels * seq.element.size();
    let row = seq.width * px;
    let fb = seq.frame_bytes();
    for frame in seq.pixels.chunks_exact_mut(fb.max(1)) {
        if flip_y {
            for y in 0..seq.height / 2 {
                let (a, b) = frame.split_at_mut((seq.height - 1 - y) * row);
                a[y * row..(y + 1) * row].swap_with_slice(&mut b[..row]);
            }
        }
        if flip_x {
            for r in frame.chunks_exact_mut(row.max(1)) {
                for x in 0..seq.width / 2 {
                    let (a, b) = r.split_at_mut((seq.width - 1 - x) * px);
                    a[x * px..(x + 1) * px].swap_with_slice(&mut b[..px]);
                }
            }
        }
    }
}

/// Reads `.igs.mha` or `.igs.nrrd`.
pub fn read_sequence(path: &Path) -> Result<Sequence, FormatError> {
    let bytes = read_file(path)?;
    read_sequence_bytes(&bytes, path)
}

/// Writes a sequence in MF orientation: `.igs.nrrd` (gzip) or `.igs.mha` (zlib) by
/// extension.
pub fn write_sequence(path: &Path, seq: &Sequence) -> Result<(), FormatError> {
    let mut image =
        RawImage::new(vec![seq.width, seq.height, seq.frames.len()], seq.channels, seq.element, seq.pixels.clone());
    if image.expected_bytes() != Some(image.data.len()) {
        return Err(FormatError::data(path, "pixel buffer size does not match frames"));
    }
    image.fields.push(("UltrasoundImageOrientation".into(), "MFA".into()));
    image.fields.extend(seq.global_fields.iter().cloned());
    for f in &seq.frames {
        let p = format!("Seq_Frame{:04}_", f.index);
        for (name, m, status) in &f.fields.transforms {
            let vals: Vec<String> = m.to_row_major().iter().map(|v| v.to_string()).collect();
            image.fields.push((format!("{p}{name}Transform"), vals.join(" ")));
            if let Some(s) = status {
                image.fields.push((format!("{p}{name}TransformStatus"), s.as_str().into()));
            }
        }
        if let Some(t) = f.fields.timestamp_secs {
            image.fields.push((format!("{p}Timestamp"), t.to_string()));
        }
        image.fields.push((format!("{p}ImageStatus"), if f.fields.image_ok { "OK" } else { "INVALID" }.into()));
        for (k, v) in &f.fields.other {
            image.fields.push((format!("{p}{k}"), v.clone()));
        }
    }
    let name = path.to_string_lossy().to_ascii_lowercase();
    let bytes = if name.ends_with(".nrrd") {
        nrrd_bytes(&image, true, 1, path)?
    } else {
        let payload = crate::metaimage::deflate(&image.data, path)?;
        let mut b = header_text(&image, Some(payload.len())).into_bytes();
        b.extend_from_slice(b"ElementDataFile = LOCAL\n");
        b.extend_from_slice(&payload);
        b
    };
    write_file_safely(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(orientation: &str) -> Vec<u8> {
        let mut h = String::from("ObjectType = Image\nNDims = 3\nDimSize = 3 2 2\nElementType = MET_UCHAR\n");
        h += &format!("UltrasoundImageOrientation = {orientation}\n");
        h += "Seq_Frame0000_ProbeToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1\n";
        h += "Seq_Frame0000_ProbeToTrackerTransformStatus = OK\nSeq_Frame0000_Timestamp = 1.5\n";
        h += "Seq_Frame0001_ProbeToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1\n";
        h += "Seq_Frame0001_ImageStatus = OK\nElementDataFile = LOCAL\n";
        let mut b = h.into_bytes();
        b.extend_from_slice(&[0, 1, 2, 3, 4, 5, 10, 11, 12, 13, 14, 15]);
        b
    }

    #[test]
    fn fields_and_missing_status() {
        let s = read_sequence_bytes(&tiny("MF"), Path::new("t.igs.mha")).expect("read");
        assert_eq!(s.frames.len(), 2);
        assert_eq!(s.frames[0].fields.timestamp_secs, Some(1.5));
        assert_eq!(s.frames[0].fields.transforms[0].2, Some(TransformStatus::Ok));
        assert_eq!(s.frames[1].fields.transforms[0].2, None);
        assert_eq!(s.frame_pixels(1), &[10, 11, 12, 13, 14, 15]);
    }

    #[test]
    fn orientations_convert_to_mf() {
        let uf = read_sequence_bytes(&tiny("UFA"), Path::new("t")).expect("read");
        assert_eq!(uf.frame_pixels(0), &[2, 1, 0, 5, 4, 3]);
        let mn = read_sequence_bytes(&tiny("MN"), Path::new("t")).expect("read");
        assert_eq!(mn.frame_pixels(0), &[3, 4, 5, 0, 1, 2]);
        let un = read_sequence_bytes(&tiny("UN"), Path::new("t")).expect("read");
        assert_eq!(un.frame_pixels(1), &[15, 14, 13, 12, 11, 10]);
        let e = read_sequence_bytes(&tiny("XY"), Path::new("t.igs.mha")).unwrap_err().to_string();
        assert!(e.contains("UltrasoundImageOrientation") && e.contains("line 5"), "{e}");
    }

    #[test]
    fn bad_matrix_names_the_field_and_line() {
        let b = String::from_utf8_lossy(&tiny("MF")).replace(
            "1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1\nSeq_Frame0000_ProbeToTrackerTransformStatus",
            "1 0 0\nSeq_Frame0000_ProbeToTrackerTransformStatus",
        );
        let e = read_sequence_bytes(b.as_bytes(), Path::new("t.igs.mha")).unwrap_err().to_string();
        assert!(e.contains("Seq_Frame0000_ProbeToTrackerTransform") && e.contains("line 6"), "{e}");
    }

    #[test]
    fn roundtrip_mha_and_nrrd() {
        let s = read_sequence_bytes(&tiny("MF"), Path::new("t")).expect("read");
        let dir = std::env::temp_dir().join(format!("echo3d-seq-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        for name in ["a.igs.mha", "a.igs.nrrd"] {
            let p = dir.join(name);
            write_sequence(&p, &s).expect("write");
            let back = read_sequence(&p).expect("read");
            assert_eq!(back.frames, s.frames, "{name}");
            assert_eq!(back.pixels, s.pixels, "{name}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
