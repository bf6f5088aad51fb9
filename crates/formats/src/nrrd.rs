//! NRRD (`.nrrd`, attached data; raw or gzip encoding), as 3D Slicer reads and writes it.
//! Geometry comes from `space directions` / `space origin` (or `spacings`); `key:=value`
//! pairs are kept as fields, which is how PLUS stores per-frame data in `.igs.nrrd`.

use std::path::Path;

use crate::error::{read_file, write_file_safely, FormatError};
use crate::image::{ElementType, RawImage};
use crate::metaimage::inflate;

/// A NRRD header as read: `field: value` lines with their line numbers, `key:=value`
/// pairs, and where the header ended.
struct Header {
    fields: Vec<(usize, String, String)>,
    kv: Vec<(String, String)>,
    /// A blank line ended it (attached data follow).
    done: bool,
    /// Offset of the first byte after it.
    pos: usize,
    /// Lines read.
    line_no: usize,
}

impl Header {
    /// Reads the header lines after the magic line.
    fn read(bytes: &[u8], path: &Path) -> Result<Self, FormatError> {
        let mut h = Header { fields: Vec::new(), kv: Vec::new(), done: false, pos: 0, line_no: 0 };
        while h.pos < bytes.len() {
            h.line_no += 1;
            let end = bytes[h.pos..].iter().position(|&b| b == b'\n').map(|e| h.pos + e);
            let raw = &bytes[h.pos..end.unwrap_or(bytes.len())];
            h.pos = end.map(|e| e + 1).unwrap_or(bytes.len());
            let text = std::str::from_utf8(raw)
                .map_err(|_| FormatError::field(path, h.line_no, "?", "header line is not text"))?
                .trim_end_matches('\r');
            if h.line_no == 1 || text.starts_with('#') {
                continue;
            }
            if text.is_empty() {
                h.done = true;
                break;
            }
            if let Some((k, v)) = text.split_once(":=") {
                h.kv.push((k.to_string(), v.to_string()));
            } else if let Some((k, v)) = text.split_once(": ") {
                h.fields.push((h.line_no, k.trim().to_string(), v.trim().to_string()));
            } else {
                return Err(FormatError::field(path, h.line_no, text, "expected `field: value` or `key:=value`"));
            }
        }
        Ok(h)
    }

    /// A field's line and value.
    fn get(&self, k: &str) -> Option<(usize, &str)> {
        self.fields.iter().find(|(_, key, _)| key == k).map(|(l, _, v)| (*l, v.as_str()))
    }

    /// A field that must be there.
    fn need(&self, k: &str, path: &Path) -> Result<(usize, &str), FormatError> {
        self.get(k).ok_or_else(|| FormatError::field(path, 0, k, "missing"))
    }
}

/// Parses a NRRD from bytes; `path` names the source in errors and resolves a detached
/// `data file`.
pub fn read_nrrd_bytes(bytes: &[u8], path: &Path) -> Result<RawImage, FormatError> {
    if !bytes.starts_with(b"NRRD000") {
        return Err(FormatError::field(path, 1, "magic", "file does not start with NRRD000x"));
    }
    let h = Header::read(bytes, path)?;
    let (tl, tv) = h.need("type", path)?;
    let element = ElementType::from_nrrd(tv)
        .ok_or_else(|| FormatError::field(path, tl, "type", format!("unsupported `{tv}`")))?;
    let (dl, dv) = h.need("dimension", path)?;
    let ndims: usize = dv
        .parse()
        .ok()
        .filter(|&n| (1..=16).contains(&n))
        .ok_or_else(|| FormatError::field(path, dl, "dimension", format!("`{dv}` is not 1..16")))?;
    let (sl, sv) = h.need("sizes", path)?;
    let sizes: Vec<usize> = sv
        .split_whitespace()
        .map(str::parse)
        .collect::<Result<_, _>>()
        .map_err(|_| FormatError::field(path, sl, "sizes", format!("`{sv}` is not a list of sizes")))?;
    if sizes.len() != ndims {
        return Err(FormatError::field(path, sl, "sizes", format!("expected {ndims} sizes, found {}", sizes.len())));
    }
    // A leading non-spatial axis of a few samples (kinds RGB-color, vector, ...) is channels.
    let kinds: Vec<String> =
        h.get("kinds").map(|(_, v)| v.split_whitespace().map(str::to_string).collect()).unwrap_or_default();
    let channel_axis = kinds.first().is_some_and(|k| {
        matches!(
            k.as_str(),
            "RGB-color" | "RGBA-color" | "vector" | "covariant-vector" | "3-color" | "4-color" | "complex"
        )
    });
    let (channels, dims) = if channel_axis { (sizes[0], sizes[1..].to_vec()) } else { (1, sizes.clone()) };
    let mut image = RawImage::new(dims, channels, element, Vec::new());
    read_geometry(&h, channel_axis, &mut image, path)?;
    image.fields = h.kv.clone();
    let expected =
        image.expected_bytes().ok_or_else(|| FormatError::field(path, sl, "sizes", "image size overflows"))?;
    geom::check_budget("the data its sizes promise", expected as u64)
        .map_err(|e| FormatError::field(path, sl, "sizes", e.to_string()))?;
    image.data = read_payload(&h, bytes, expected, path)?;
    if h.get("endian").is_some_and(|(_, v)| v == "big") {
        image.swap_bytes();
    }
    Ok(image)
}

/// Spacing, axis directions and origin from `space directions` (or `spacings`) and
/// `space origin`. A direction that is not a finite, non-zero vector is refused (it would
/// leave the axis's spacing silently at 1).
fn read_geometry(h: &Header, channel_axis: bool, image: &mut RawImage, path: &Path) -> Result<(), FormatError> {
    let n = image.dims.len();
    if let Some((l, v)) = h.get("space directions") {
        let mut spatial = 0usize;
        let mut dirs: Vec<Vec<f64>> = Vec::new();
        for tok in split_vectors(v) {
            if tok == "none" {
                dirs.push(Vec::new());
                continue;
            }
            let comps: Vec<f64> = tok
                .trim_matches(|c| c == '(' || c == ')')
                .split(',')
                .map(|s| s.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| FormatError::field(path, l, "space directions", format!("bad vector `{tok}`")))?;
            spatial = comps.len();
            dirs.push(comps);
        }
        let dirs: Vec<Vec<f64>> = if channel_axis && dirs.len() == n + 1 { dirs[1..].to_vec() } else { dirs };
        if dirs.len() != n {
            return Err(FormatError::field(
                path,
                l,
                "space directions",
                format!("expected {n} vectors, found {}", dirs.len()),
            ));
        }
        for (axis, d) in dirs.iter().enumerate() {
            if d.is_empty() {
                continue;
            }
            let len = d.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !(len.is_finite() && len > 0.0) {
                let m = format!("axis {axis}: {d:?} is not a finite, non-zero vector (its length is the spacing)");
                return Err(FormatError::field(path, l, "space directions", m));
            }
            image.spacing_mm[axis] = len;
            for c in 0..spatial.min(n) {
                image.direction[axis * n + c] = d[c] / len;
            }
        }
    } else if let Some((l, v)) = h.get("spacings") {
        let sp: Vec<f64> = v
            .split_whitespace()
            .map(|s| if s == "nan" { Ok(1.0) } else { s.parse::<f64>() })
            .collect::<Result<_, _>>()
            .map_err(|_| FormatError::field(path, l, "spacings", format!("`{v}` is not a list of numbers")))?;
        let sp = if channel_axis && sp.len() == n + 1 { sp[1..].to_vec() } else { sp };
        for (axis, s) in sp.iter().enumerate().take(n) {
            image.spacing_mm[axis] = *s;
        }
    }
    if let Some((l, v)) = h.get("space origin") {
        let comps: Vec<f64> = v
            .trim()
            .trim_matches(|c| c == '(' || c == ')')
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| FormatError::field(path, l, "space origin", format!("bad vector `{v}`")))?;
        if let Some(c) = comps.iter().find(|c| !(c.is_finite() && c.abs() <= crate::metaimage::MAX_ORIGIN_MM)) {
            let m = format!("{c} is not finite and within +-{:e} mm", crate::metaimage::MAX_ORIGIN_MM);
            return Err(FormatError::field(path, l, "space origin", m));
        }
        for (axis, c) in comps.iter().enumerate().take(n) {
            image.origin_mm[axis] = *c;
        }
    }
    Ok(())
}

/// The data: attached after the header or in a detached `data file`, raw or gzip, of
/// exactly the `expected` bytes.
fn read_payload(h: &Header, bytes: &[u8], expected: usize, path: &Path) -> Result<Vec<u8>, FormatError> {
    let detached;
    let payload: &[u8] = match h.get("data file").or_else(|| h.get("datafile")) {
        Some((_, f)) => {
            detached = read_file(&path.parent().unwrap_or(Path::new(".")).join(f))?;
            &detached
        }
        None => {
            if !h.done {
                return Err(FormatError::field(path, h.line_no, "header", "no blank line ends the header"));
            }
            &bytes[h.pos..]
        }
    };
    match h.get("encoding").map(|(_, v)| v).unwrap_or("raw") {
        "raw" => {
            if payload.len() != expected {
                return Err(FormatError::data(
                    path,
                    format!("{} bytes of data, header (sizes x type) promises {expected}", payload.len()),
                ));
            }
            Ok(payload.to_vec())
        }
        "gzip" | "gz" => inflate(path, payload, expected),
        other => {
            let l = h.get("encoding").map(|(l, _)| l).unwrap_or(0);
            Err(FormatError::field(path, l, "encoding", format!("unsupported `{other}` (raw and gzip are)")))
        }
    }
}

fn split_vectors(v: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut depth = 0;
    for ch in v.chars() {
        match ch {
            '(' => {
                depth += 1;
                cur.push(ch);
            }
            ')' => {
                depth -= 1;
                cur.push(ch);
            }
            c if c.is_whitespace() && depth == 0 => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
            c => cur.push(c),
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Reads a `.nrrd` file.
pub fn read_nrrd(path: &Path) -> Result<RawImage, FormatError> {
    let bytes = read_file(path)?;
    read_nrrd_bytes(&bytes, path)
}

/// Header text of a NRRD with attached data. `list_axes` trailing axes are written as
/// `list` kinds with no space direction (sequence frames).
pub(crate) fn nrrd_header(image: &RawImage, gzip: bool, list_axes: usize) -> String {
    let n = image.dims.len();
    let spatial = n - list_axes.min(n);
    let mut sizes: Vec<String> = Vec::new();
    let mut kinds: Vec<&str> = Vec::new();
    let mut dirs: Vec<String> = Vec::new();
    if image.channels > 1 {
        sizes.push(image.channels.to_string());
        kinds.push("vector");
        dirs.push("none".into());
    }
    for axis in 0..n {
        sizes.push(image.dims[axis].to_string());
        if axis < spatial {
            kinds.push("domain");
            let v: Vec<String> =
                (0..spatial).map(|c| (image.direction[axis * n + c] * image.spacing_mm[axis]).to_string()).collect();
            dirs.push(format!("({})", v.join(",")));
        } else {
            kinds.push("list");
            dirs.push("none".into());
        }
    }
    let mut h = String::from(
        "NRRD0004\n# Complete NRRD file format specification at:\n# http://teem.sourceforge.net/nrrd/format.html\n",
    );
    h += &format!("type: {}\n", image.element.nrrd_name());
    h += &format!("dimension: {}\n", sizes.len());
    if spatial == 3 {
        h += "space: left-posterior-superior\n";
    } else {
        h += &format!("space dimension: {spatial}\n");
    }
    h += &format!("sizes: {}\n", sizes.join(" "));
    h += &format!("space directions: {}\n", dirs.join(" "));
    h += &format!("kinds: {}\n", kinds.join(" "));
    h += "endian: little\n";
    h += &format!("encoding: {}\n", if gzip { "gzip" } else { "raw" });
    let o: Vec<String> = image.origin_mm.iter().take(spatial).map(|v| v.to_string()).collect();
    h += &format!("space origin: ({})\n", o.join(","));
    for (k, v) in &image.fields {
        h += &format!("{k}:={v}\n");
    }
    h += "\n";
    h
}

/// The whole `.nrrd` file for `path` (named in a compression error).
pub(crate) fn nrrd_bytes(image: &RawImage, gzip: bool, list_axes: usize, path: &Path) -> Result<Vec<u8>, FormatError> {
    let bytes = nrrd_header(image, gzip, list_axes).into_bytes();
    if gzip {
        crate::metaimage::compress(bytes, &image.data, true).map_err(|e| FormatError::io(path, e))
    } else {
        let mut bytes = bytes;
        bytes.extend_from_slice(&image.data);
        Ok(bytes)
    }
}

/// Writes a `.nrrd` with attached data (gzip or raw).
pub fn write_nrrd(path: &Path, image: &RawImage, gzip: bool) -> Result<(), FormatError> {
    if image.expected_bytes() != Some(image.data.len()) {
        return Err(FormatError::data(path, "pixel buffer size does not match dims"));
    }
    write_file_safely(path, &nrrd_bytes(image, gzip, 0, path)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_raw_and_gzip() {
        let data: Vec<u8> = (0..(5 * 4 * 3 * 4)).map(|v| (v * 7) as u8).collect();
        let mut im = RawImage::new(vec![5, 4, 3], 1, ElementType::F32, data);
        im.spacing_mm = vec![0.5, 0.75, 2.0];
        im.origin_mm = vec![1.5, -2.0, 30.25];
        im.set_field("UltrasoundImageOrientation", "MFA");
        let dir = std::env::temp_dir().join(format!("echo3d-nrrd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        for gzip in [false, true] {
            let p = dir.join(format!("v{gzip}.nrrd"));
            write_nrrd(&p, &im, gzip).expect("write");
            assert_eq!(read_nrrd(&p).expect("read"), im);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn errors_name_the_field() {
        let e = read_nrrd_bytes(b"NRRD0004\ntype: banana\ndimension: 1\nsizes: 2\n\n", Path::new("t.nrrd"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.nrrd") && e.contains("type") && e.contains("banana"), "{e}");
        let e = read_nrrd_bytes(b"NRRD0004\ntype: uint8\ndimension: 2\nsizes: 2\n\n", Path::new("t.nrrd"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("sizes"), "{e}");
        assert!(read_nrrd_bytes(b"P6\n", Path::new("x")).is_err());
    }
}
