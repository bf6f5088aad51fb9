//! MetaImage (`.mha` with data LOCAL, `.mhd` with a separate raw file), the format PLUS and
//! ITK write and 3D Slicer opens. Reads uncompressed, zlib and gzip data; writes
//! uncompressed or zlib. `Offset` is the first voxel's centre, as VTK and ITK read it.

use std::io::Read;
use std::path::Path;

use crate::error::{read_file, write_file_safely, FormatError};
use crate::image::{ElementType, RawImage};

/// One `Key = Value` header line.
#[derive(Clone, Debug)]
pub(crate) struct HeaderLine {
    pub line: usize,
    pub key: String,
    pub value: String,
}

/// Splits a MetaImage header into lines and finds where the data start.
pub(crate) fn parse_header(bytes: &[u8], path: &Path) -> Result<(Vec<HeaderLine>, usize), FormatError> {
    let mut lines = Vec::new();
    let mut pos = 0usize;
    let mut line_no = 0usize;
    while pos < bytes.len() {
        line_no += 1;
        let end = bytes[pos..].iter().position(|&b| b == b'\n').map(|e| pos + e);
        let line_end = end.unwrap_or(bytes.len());
        let raw = &bytes[pos..line_end];
        pos = end.map(|e| e + 1).unwrap_or(bytes.len());
        let text = std::str::from_utf8(raw).map_err(|_| {
            FormatError::field(path, line_no, "?", "header line is not text (is this a MetaImage file?)")
        })?;
        let text = text.trim_end_matches('\r');
        if text.trim().is_empty() {
            continue;
        }
        let Some((k, v)) = text.split_once('=') else {
            return Err(FormatError::field(path, line_no, text.trim(), "expected `Key = Value`"));
        };
        let key = k.trim().to_string();
        let value = v.trim().to_string();
        let is_data = key == "ElementDataFile";
        lines.push(HeaderLine { line: line_no, key, value });
        if is_data {
            return Ok((lines, pos));
        }
        if line_no > 1_000_000 {
            break;
        }
    }
    Err(FormatError::field(path, 0, "ElementDataFile", "missing (header never ends)"))
}

pub(crate) fn parse_numbers<T: std::str::FromStr>(
    path: &Path,
    h: &HeaderLine,
    count: Option<usize>,
) -> Result<Vec<T>, FormatError> {
    let vals: Result<Vec<T>, _> = h.value.split_whitespace().map(str::parse::<T>).collect();
    let vals =
        vals.map_err(|_| FormatError::field(path, h.line, &h.key, format!("`{}` is not a list of numbers", h.value)))?;
    if let Some(n) = count {
        if vals.len() != n {
            return Err(FormatError::field(path, h.line, &h.key, format!("expected {n} values, found {}", vals.len())));
        }
    }
    Ok(vals)
}

/// Largest origin coordinate a volume may have, mm (a kilometre: no scan is farther from
/// its reference; beyond it the renderer's single-precision positions lose the voxels).
pub const MAX_ORIGIN_MM: f64 = 1e6;

/// Every value of header line `h` satisfies `ok`, or an error naming the field.
pub(crate) fn check_each(
    path: &Path,
    h: &HeaderLine,
    values: &[f64],
    what: &str,
    ok: impl Fn(f64) -> bool,
) -> Result<(), FormatError> {
    match values.iter().find(|v| !ok(**v)) {
        Some(v) => Err(FormatError::field(path, h.line, &h.key, format!("{v} is not {what}"))),
        None => Ok(()),
    }
}

fn parse_bool(path: &Path, h: &HeaderLine) -> Result<bool, FormatError> {
    match h.value.to_ascii_lowercase().as_str() {
        "true" | "1" | "yes" => Ok(true),
        "false" | "0" | "no" => Ok(false),
        _ => Err(FormatError::field(path, h.line, &h.key, format!("`{}` is not True or False", h.value))),
    }
}

/// Decompresses zlib or gzip data (by magic number) up to `expected` bytes.
pub(crate) fn inflate(path: &Path, compressed: &[u8], expected: usize) -> Result<Vec<u8>, FormatError> {
    let mut out = Vec::new();
    out.try_reserve_exact(expected)
        .map_err(|e| FormatError::data(path, format!("{expected} bytes could not be allocated: {e}")))?;
    let limit = expected as u64 + 1;
    let result = if compressed.starts_with(&[0x1f, 0x8b]) {
        flate2::read::GzDecoder::new(compressed).take(limit).read_to_end(&mut out)
    } else {
        flate2::read::ZlibDecoder::new(compressed).take(limit).read_to_end(&mut out)
    };
    result.map_err(|e| FormatError::data(path, format!("cannot decompress: {e}")))?;
    if out.len() < expected {
        return Err(FormatError::data(path, format!("decompressed {} bytes, header promises {expected}", out.len())));
    }
    if out.len() > expected {
        return Err(FormatError::data(
            path,
            format!("the data decompress to more than the {expected} bytes the header's sizes promise"),
        ));
    }
    Ok(out)
}

/// Compresses `data` into `out` (zlib for MetaImage, gzip for NRRD) and returns `out`; any
/// error of the encoder or of `out` is returned, never a short payload.
pub(crate) fn compress<W: std::io::Write>(out: W, data: &[u8], gzip: bool) -> std::io::Result<W> {
    use std::io::Write;
    let level = flate2::Compression::fast();
    if gzip {
        let mut enc = flate2::write::GzEncoder::new(out, level);
        enc.write_all(data)?;
        enc.finish()
    } else {
        let mut enc = flate2::write::ZlibEncoder::new(out, level);
        enc.write_all(data)?;
        enc.finish()
    }
}

/// `data` zlib-compressed for the file at `path` (named in the error).
pub(crate) fn deflate(data: &[u8], path: &Path) -> Result<Vec<u8>, FormatError> {
    compress(Vec::with_capacity(data.len() / 4), data, false).map_err(|e| FormatError::io(path, e))
}

/// Header fields interpreted as geometry; the rest go to `RawImage::fields`.
const KNOWN: &[&str] = &[
    "ObjectType",
    "NDims",
    "DimSize",
    "ElementType",
    "ElementSpacing",
    "ElementSize",
    "Offset",
    "Origin",
    "Position",
    "TransformMatrix",
    "Rotation",
    "Orientation",
    "ElementNumberOfChannels",
    "BinaryData",
    "BinaryDataByteOrderMSB",
    "ElementByteOrderMSB",
    "CompressedData",
    "CompressedDataSize",
    "ElementDataFile",
    "HeaderSize",
];

/// Parses a MetaImage from bytes. `path` names the source in errors and resolves a
/// detached data file (`.mhd`).
pub fn read_metaimage_bytes(bytes: &[u8], path: &Path) -> Result<RawImage, FormatError> {
    let (header, data_start) = parse_header(bytes, path)?;
    let get = |k: &str| header.iter().find(|h| h.key == k);
    let ndims_h = get("NDims").ok_or_else(|| FormatError::field(path, 0, "NDims", "missing"))?;
    let ndims: usize =
        ndims_h.value.parse().ok().filter(|&n| (1..=16).contains(&n)).ok_or_else(|| {
            FormatError::field(path, ndims_h.line, "NDims", format!("`{}` is not 1..16", ndims_h.value))
        })?;
    let dims_h = get("DimSize").ok_or_else(|| FormatError::field(path, 0, "DimSize", "missing"))?;
    let dims: Vec<usize> = parse_numbers(path, dims_h, Some(ndims))?;
    let et_h = get("ElementType").ok_or_else(|| FormatError::field(path, 0, "ElementType", "missing"))?;
    let element = ElementType::from_met(&et_h.value)
        .ok_or_else(|| FormatError::field(path, et_h.line, "ElementType", format!("unsupported `{}`", et_h.value)))?;
    let channels = match get("ElementNumberOfChannels") {
        Some(h) => h
            .value
            .parse::<usize>()
            .ok()
            .filter(|c| (1..=64).contains(c))
            .ok_or_else(|| FormatError::field(path, h.line, &h.key, format!("`{}` is not 1..64", h.value)))?,
        None => 1,
    };
    let mut image = RawImage::new(dims, channels, element, Vec::new());
    // Present geometry must be usable: a NaN direction or an origin light-years away is an
    // error naming the field, never a silent default or a black picture.
    if let Some(h) = get("ElementSpacing").or_else(|| get("ElementSize")) {
        image.spacing_mm = parse_numbers(path, h, Some(ndims))?;
        check_each(path, h, &image.spacing_mm, "a positive, finite spacing", |v| v.is_finite() && v > 0.0)?;
    }
    if let Some(h) = get("Offset").or_else(|| get("Origin")).or_else(|| get("Position")) {
        image.origin_mm = parse_numbers(path, h, Some(ndims))?;
        let within = format!("finite and within +-{MAX_ORIGIN_MM:e} mm");
        check_each(path, h, &image.origin_mm, &within, |v| v.is_finite() && v.abs() <= MAX_ORIGIN_MM)?;
    }
    if let Some(h) = get("TransformMatrix").or_else(|| get("Rotation")).or_else(|| get("Orientation")) {
        image.direction = parse_numbers(path, h, Some(ndims * ndims))?;
        check_each(path, h, &image.direction, "finite", f64::is_finite)?;
    }
    let msb = match get("BinaryDataByteOrderMSB").or_else(|| get("ElementByteOrderMSB")) {
        Some(h) => parse_bool(path, h)?,
        None => false,
    };
    let compressed = match get("CompressedData") {
        Some(h) => parse_bool(path, h)?,
        None => false,
    };
    if let Some(h) = get("BinaryData") {
        if !parse_bool(path, h)? {
            return Err(FormatError::field(path, h.line, "BinaryData", "ASCII pixel data are not supported"));
        }
    }
    for h in &header {
        if !KNOWN.contains(&h.key.as_str()) {
            image.fields.push((h.key.clone(), h.value.clone()));
        }
    }
    let expected = image
        .expected_bytes()
        .ok_or_else(|| FormatError::field(path, dims_h.line, "DimSize", "image size overflows"))?;
    geom::check_budget("the data DimSize promises", expected as u64)
        .map_err(|e| FormatError::field(path, dims_h.line, "DimSize", e.to_string()))?;
    let df = get("ElementDataFile").ok_or_else(|| FormatError::field(path, 0, "ElementDataFile", "missing"))?;
    let detached;
    let payload: &[u8] = if df.value == "LOCAL" {
        &bytes[data_start..]
    } else if df.value.trim().is_empty() {
        return Err(FormatError::field(path, df.line, "ElementDataFile", "empty: give LOCAL or the data file's name"));
    } else if df.value.starts_with("LIST") || df.value.contains('%') {
        return Err(FormatError::field(path, df.line, "ElementDataFile", "multi-file data are not supported"));
    } else {
        let data_path = path.parent().unwrap_or(Path::new(".")).join(&df.value);
        detached = read_file(&data_path)?;
        &detached
    };
    let mut data = if compressed {
        let payload = match get("CompressedDataSize") {
            Some(h) => {
                let n: usize = h
                    .value
                    .parse()
                    .map_err(|_| FormatError::field(path, h.line, &h.key, format!("`{}` is not a size", h.value)))?;
                if n > payload.len() {
                    return Err(FormatError::data(
                        path,
                        format!("CompressedDataSize {n} exceeds the {} bytes present", payload.len()),
                    ));
                }
                &payload[..n]
            }
            None => payload,
        };
        inflate(path, payload, expected)?
    } else {
        if payload.len() != expected {
            return Err(FormatError::data(
                path,
                format!(
                    "{} bytes of pixel data, header (DimSize x channels x type) promises {expected}",
                    payload.len()
                ),
            ));
        }
        payload.to_vec()
    };
    std::mem::swap(&mut image.data, &mut data);
    if msb {
        image.swap_bytes();
    }
    Ok(image)
}

/// Reads a `.mha` or `.mhd` file.
pub fn read_metaimage(path: &Path) -> Result<RawImage, FormatError> {
    let bytes = read_file(path)?;
    read_metaimage_bytes(&bytes, path)
}

/// How to write a MetaImage.
#[derive(Clone, Copy, Debug)]
pub struct MetaWriteOptions {
    /// zlib-compress the pixel data.
    pub compress: bool,
}

fn join<T: std::fmt::Display>(v: &[T]) -> String {
    v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(" ")
}

/// Builds the header text up to (not including) `ElementDataFile`.
pub(crate) fn header_text(image: &RawImage, compressed_size: Option<usize>) -> String {
    let mut h = String::new();
    let n = image.dims.len();
    h += "ObjectType = Image\n";
    h += &format!("NDims = {n}\n");
    h += "BinaryData = True\nBinaryDataByteOrderMSB = False\n";
    match compressed_size {
        Some(s) => h += &format!("CompressedData = True\nCompressedDataSize = {s}\n"),
        None => h += "CompressedData = False\n",
    }
    h += &format!("TransformMatrix = {}\n", join(&image.direction));
    h += &format!("Offset = {}\n", join(&image.origin_mm));
    h += &format!("ElementSpacing = {}\n", join(&image.spacing_mm));
    h += &format!("DimSize = {}\n", join(&image.dims));
    if image.channels != 1 {
        h += &format!("ElementNumberOfChannels = {}\n", image.channels);
    }
    h += &format!("ElementType = {}\n", image.element.met_name());
    for (k, v) in &image.fields {
        h += &format!("{k} = {v}\n");
    }
    h
}

/// Writes `.mha` (data inline) or `.mhd` (data in a sibling `.raw`/`.zraw`), by extension.
pub fn write_metaimage(path: &Path, image: &RawImage, opts: &MetaWriteOptions) -> Result<(), FormatError> {
    if image.expected_bytes() != Some(image.data.len()) {
        return Err(FormatError::data(path, "pixel buffer size does not match dims"));
    }
    let payload = if opts.compress { deflate(&image.data, path)? } else { image.data.clone() };
    let mut header = header_text(image, opts.compress.then_some(payload.len()));
    let detached = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mhd"));
    if detached {
        let ext = if opts.compress { "zraw" } else { "raw" };
        let data_path = path.with_extension(ext);
        let name = data_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        write_file_safely(&data_path, &payload)?;
        header += &format!("ElementDataFile = {name}\n");
        write_file_safely(path, header.as_bytes())
    } else {
        header += "ElementDataFile = LOCAL\n";
        let mut bytes = header.into_bytes();
        bytes.extend_from_slice(&payload);
        write_file_safely(path, &bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> RawImage {
        let data: Vec<u8> = (0..(4 * 3 * 2 * 2)).map(|v| v as u8).collect();
        let mut im = RawImage::new(vec![4, 3, 2], 1, ElementType::U16, data);
        im.spacing_mm = vec![0.5, 0.25, 2.0];
        im.origin_mm = vec![-74.5217, 165.573, 29.072];
        im.set_field("UltrasoundImageOrientation", "MFA");
        im
    }

    #[test]
    fn roundtrip_mha_and_mhd_compressed_and_not() {
        let dir = std::env::temp_dir().join(format!("echo3d-mha-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        for name in ["a.mha", "b.mhd"] {
            for compress in [false, true] {
                let p = dir.join(name);
                let im = sample();
                write_metaimage(&p, &im, &MetaWriteOptions { compress }).expect("write");
                let back = read_metaimage(&p).expect("read");
                assert_eq!(back, im, "{name} compress={compress}");
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A writer that accepts `room` bytes, then fails.
    struct Full {
        room: usize,
    }

    impl std::io::Write for Full {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.room == 0 {
                return Err(std::io::Error::new(std::io::ErrorKind::StorageFull, "no room"));
            }
            let n = buf.len().min(self.room);
            self.room -= n;
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn compression_errors_are_returned_not_written_as_an_empty_payload() {
        let data: Vec<u8> = (0..200_000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 24) as u8).collect();
        for gzip in [false, true] {
            for room in [0, 10, 1000] {
                let e = compress(Full { room }, &data, gzip).map(|_| ()).unwrap_err();
                assert_eq!(e.kind(), std::io::ErrorKind::StorageFull, "gzip {gzip}, room {room}");
            }
            assert!(compress(Full { room: usize::MAX }, &data, gzip).is_ok());
        }
        let z = deflate(&data, Path::new("v.mha")).expect("deflate");
        assert!(!z.is_empty() && z.len() < data.len());
    }

    #[test]
    fn gzip_payload_is_read() {
        use std::io::Write;
        let im = sample();
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        gz.write_all(&im.data).expect("gzip");
        let gz = gz.finish().expect("gzip");
        let mut bytes = header_text(&im, Some(gz.len())).into_bytes();
        bytes.extend_from_slice(b"ElementDataFile = LOCAL\n");
        bytes.extend_from_slice(&gz);
        let back = read_metaimage_bytes(&bytes, Path::new("g.mha")).expect("read");
        assert_eq!(back.data, im.data);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let bad = b"ObjectType = Image\nNDims = 3\nDimSize = 4 x 2\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n";
        let e = read_metaimage_bytes(bad, Path::new("bad.mha")).unwrap_err().to_string();
        assert!(e.contains("bad.mha") && e.contains("line 3") && e.contains("DimSize"), "{e}");
        let short = b"NDims = 2\nDimSize = 4 4\nElementType = MET_UCHAR\nElementDataFile = LOCAL\nabc";
        let e = read_metaimage_bytes(short, Path::new("short.mha")).unwrap_err().to_string();
        assert!(e.contains("short.mha") && e.contains("promises 16"), "{e}");
        let huge = b"NDims = 3\nDimSize = 100000000000 100000000000 100000000000\nElementType = MET_FLOAT\nElementDataFile = LOCAL\n";
        let e = read_metaimage_bytes(huge, Path::new("huge.mha")).unwrap_err().to_string();
        assert!(e.contains("overflows"), "{e}");
        let noend = b"NDims = 3\n";
        assert!(read_metaimage_bytes(noend, Path::new("n.mha")).is_err());
        let binary = [0xffu8, 0xfe, 0x00, b'\n'];
        assert!(read_metaimage_bytes(&binary, Path::new("x.mha")).is_err());
    }

    #[test]
    fn big_endian_is_swapped() {
        let bytes = b"NDims = 1\nDimSize = 2\nElementType = MET_SHORT\nBinaryDataByteOrderMSB = True\nElementDataFile = LOCAL\n\x01\x02\xff\xfe";
        let im = read_metaimage_bytes(bytes, Path::new("be.mha")).expect("read");
        assert_eq!(im.samples_f64(), vec![258.0, -2.0]);
    }
}
