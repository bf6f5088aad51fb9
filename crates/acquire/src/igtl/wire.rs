//! The OpenIGTLink wire format (protocol v1-v3): the 58-byte big-endian header, the CRC-64
//! (ECMA-182) of the body, the v2/v3 extended header and metadata (tolerated and
//! skipped), and the bodies echo3d reads: `IMAGE` (8-bit, 16-bit and float samples, the
//! 12-float matrix with spacing whose position is the image *centre*), `TRANSFORM`,
//! `POSITION` and `STATUS`. Parsing takes bytes and returns typed errors; no size from a
//! header is trusted before it is checked against the caller's limit. Also the encoder
//! the tests' and the benchmark's servers use.

use geom::{Mat4, Vec3};

/// Header bytes.
pub const HEADER_SIZE: usize = 58;

/// Bytes of the v2/v3 extended header.
pub const EXTENDED_HEADER_SIZE: usize = 12;

/// Bytes of an IMAGE body's own header (image header version 1).
pub const IMAGE_HEADER_SIZE: usize = 72;

/// Why bytes are not an OpenIGTLink message we can use.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WireError {
    /// The header's body size is above the configured limit.
    #[error("{kind} message of {size} bytes exceeds the limit of {limit} bytes")]
    TooLarge {
        /// Message type.
        kind: String,
        /// BODY_SIZE from the header.
        size: u64,
        /// The limit.
        limit: u64,
    },
    /// The body's CRC-64 differs from the header's.
    #[error("{kind} message from `{device}`: CRC mismatch (header {expected:016x}, body {actual:016x})")]
    Crc {
        /// Message type.
        kind: String,
        /// Device name.
        device: String,
        /// CRC in the header.
        expected: u64,
        /// CRC of the body.
        actual: u64,
    },
    /// A field is out of range or the body is shorter than its fields need.
    #[error("{kind} message: {message}")]
    Malformed {
        /// Message type.
        kind: String,
        /// What is wrong.
        message: String,
    },
    /// The header version is not 1, 2 or 3.
    #[error("unsupported header version {0}")]
    Version(u16),
}

fn malformed(kind: &str, message: impl Into<String>) -> WireError {
    WireError::Malformed { kind: kind.to_string(), message: message.into() }
}

/// CRC-64 as OpenIGTLink computes it: ECMA-182 polynomial 0x42F0E1EBA9EA3693, not
/// reflected, initial value 0, no final xor.
pub fn crc64(data: &[u8]) -> u64 {
    const POLY: u64 = 0x42F0_E1EB_A9EA_3693;
    static TABLE: std::sync::OnceLock<[u64; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut t = [0u64; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = (i as u64) << 56;
            for _ in 0..8 {
                c = if c & (1 << 63) != 0 { (c << 1) ^ POLY } else { c << 1 };
            }
            *e = c;
        }
        t
    });
    data.iter().fold(0u64, |crc, &b| table[((crc >> 56) as u8 ^ b) as usize] ^ (crc << 8))
}

/// A message header.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Header version (1 for protocol v1/v2, 2 for v3 with extended header).
    pub version: u16,
    /// Message type, e.g. `IMAGE`.
    pub kind: String,
    /// Device name, e.g. `Image_Reference`.
    pub device: String,
    /// Sender's time stamp, seconds since 1970 (0 when the sender sent none).
    pub timestamp_secs: f64,
    /// Bytes of the body.
    pub body_size: u64,
    /// CRC-64 of the body.
    pub crc: u64,
}

fn text(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

fn be_u16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

fn be_u32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn be_u64(b: &[u8], at: usize) -> u64 {
    u64::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3], b[at + 4], b[at + 5], b[at + 6], b[at + 7]])
}

fn be_f32(b: &[u8], at: usize) -> f32 {
    f32::from_bits(be_u32(b, at))
}

/// Parses a header and checks its body size against `limit` bytes.
pub fn parse_header(b: &[u8; HEADER_SIZE], limit: u64) -> Result<Header, WireError> {
    let version = be_u16(b, 0);
    if !(1..=3).contains(&version) {
        return Err(WireError::Version(version));
    }
    let kind = text(&b[2..14]);
    let seconds = be_u32(b, 34) as f64;
    let fraction = be_u32(b, 38) as f64 / 4_294_967_296.0;
    let h = Header {
        version,
        device: text(&b[14..34]),
        timestamp_secs: seconds + fraction,
        body_size: be_u64(b, 42),
        crc: be_u64(b, 50),
        kind,
    };
    if h.body_size > limit {
        return Err(WireError::TooLarge { kind: h.kind, size: h.body_size, limit });
    }
    Ok(h)
}

/// Pixel type of an IMAGE.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scalar {
    /// uint8 (type 3).
    U8,
    /// uint16 (type 5).
    U16,
    /// float32 (type 10).
    F32,
}

impl Scalar {
    fn from_code(code: u8) -> Option<Self> {
        match code {
            3 => Some(Scalar::U8),
            5 => Some(Scalar::U16),
            10 => Some(Scalar::F32),
            _ => None,
        }
    }

    fn code(self) -> u8 {
        match self {
            Scalar::U8 => 3,
            Scalar::U16 => 5,
            Scalar::F32 => 10,
        }
    }

    /// Bytes per sample.
    pub fn size(self) -> usize {
        match self {
            Scalar::U8 => 1,
            Scalar::U16 => 2,
            Scalar::F32 => 4,
        }
    }
}

/// A 2-D frame from an IMAGE message, as 8-bit samples.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// The sender's pixel type (samples are converted to 8 bits: uint16 and float32
    /// values are clamped to 0..255, first component only).
    pub scalar: Scalar,
    /// Components per pixel in the message.
    pub components: usize,
    /// 8-bit samples, row after row.
    pub pixels: Vec<u8>,
    /// Pixel (i, j, 0) to the sender's frame, mm: the message's matrix with its centre
    /// position moved to pixel (0, 0).
    pub reference_from_image: Mat4,
}

/// A message body, parsed.
#[derive(Clone, Debug, PartialEq)]
pub enum Body {
    /// A 2-D image.
    Image(Image),
    /// A rigid (or affine) 4x4 transform.
    Transform(Mat4),
    /// A position and orientation (quaternion x, y, z, w), as a transform.
    Position(Mat4),
    /// A status: code, subcode, error name, message.
    Status {
        /// Status code (1 = OK).
        code: u16,
        /// Device-specific subcode.
        subcode: i64,
        /// Error name.
        name: String,
        /// Status text.
        message: String,
    },
    /// A type echo3d does not read (skipped).
    Other,
}

/// Checks the body's CRC, drops the v2/v3 extended header and metadata, and parses the
/// content of the types echo3d reads.
pub fn parse_body(h: &Header, body: &[u8]) -> Result<Body, WireError> {
    if body.len() as u64 != h.body_size {
        return Err(malformed(&h.kind, format!("body has {} bytes, header says {}", body.len(), h.body_size)));
    }
    let actual = crc64(body);
    if actual != h.crc {
        return Err(WireError::Crc { kind: h.kind.clone(), device: h.device.clone(), expected: h.crc, actual });
    }
    let content = if h.version >= 2 {
        if body.len() < EXTENDED_HEADER_SIZE {
            return Err(malformed(&h.kind, "body shorter than the extended header"));
        }
        let ext = be_u16(body, 0) as usize;
        let meta_header = be_u16(body, 2) as usize;
        let meta = be_u32(body, 4) as usize;
        let end = body.len().checked_sub(meta_header + meta).filter(|&e| ext <= e && ext >= EXTENDED_HEADER_SIZE);
        match end {
            Some(end) => &body[ext..end],
            None => return Err(malformed(&h.kind, "extended header and metadata sizes exceed the body")),
        }
    } else {
        body
    };
    match h.kind.as_str() {
        "IMAGE" => parse_image(content).map(Body::Image),
        "TRANSFORM" => {
            if content.len() < 48 {
                return Err(malformed("TRANSFORM", format!("{} bytes, 48 needed", content.len())));
            }
            let f: Vec<f64> = (0..12).map(|i| be_f32(content, 4 * i) as f64).collect();
            if f.iter().any(|v| !v.is_finite()) {
                return Err(malformed("TRANSFORM", "non-finite element"));
            }
            Ok(Body::Transform(columns(
                Vec3::new(f[0], f[1], f[2]),
                Vec3::new(f[3], f[4], f[5]),
                Vec3::new(f[6], f[7], f[8]),
                Vec3::new(f[9], f[10], f[11]),
            )))
        }
        "POSITION" => {
            if content.len() < 12 {
                return Err(malformed("POSITION", format!("{} bytes, at least 12 needed", content.len())));
            }
            let f: Vec<f64> = (0..content.len().min(28) / 4).map(|i| be_f32(content, 4 * i) as f64).collect();
            let (x, y, z, w) = if f.len() >= 7 { (f[3], f[4], f[5], f[6]) } else { (0.0, 0.0, 0.0, 1.0) };
            if f.iter().any(|v| !v.is_finite()) || (x * x + y * y + z * z + w * w) < 1e-12 {
                return Err(malformed("POSITION", "non-finite element or zero quaternion"));
            }
            let q = glam::DQuat::from_xyzw(x, y, z, w).normalize();
            let r = glam::DMat3::from_quat(q);
            let c = |v: glam::DVec3| Vec3::new(v.x, v.y, v.z);
            Ok(Body::Position(columns(c(r.x_axis), c(r.y_axis), c(r.z_axis), Vec3::new(f[0], f[1], f[2]))))
        }
        "STATUS" => {
            if content.len() < 30 {
                return Err(malformed("STATUS", format!("{} bytes, at least 30 needed", content.len())));
            }
            Ok(Body::Status {
                code: be_u16(content, 0),
                subcode: be_u64(content, 2) as i64,
                name: text(&content[10..30]),
                message: text(&content[30..]),
            })
        }
        _ => Ok(Body::Other),
    }
}

fn columns(x: Vec3, y: Vec3, z: Vec3, t: Vec3) -> Mat4 {
    Mat4::from_axes(x, y, z, t)
}

fn parse_image(c: &[u8]) -> Result<Image, WireError> {
    let bad = |m: String| malformed("IMAGE", m);
    if c.len() < IMAGE_HEADER_SIZE {
        return Err(bad(format!("{} bytes, the image header needs {IMAGE_HEADER_SIZE}", c.len())));
    }
    // The image header's own version (OpenIGTLink defines version 1 only).
    let image_version = be_u16(c, 0);
    if image_version != 1 {
        return Err(bad(format!("image header version {image_version}; only version 1 is defined")));
    }
    let components = c[2] as usize;
    let scalar =
        Scalar::from_code(c[3]).ok_or_else(|| bad(format!("scalar type {} is not uint8, uint16 or float32", c[3])))?;
    let big_endian = match c[4] {
        1 => true,
        2 => false,
        e => return Err(bad(format!("endianness {e} is neither 1 (big) nor 2 (little)"))),
    };
    let size = [be_u16(c, 6), be_u16(c, 8), be_u16(c, 10)].map(usize::from);
    let f: Vec<f64> = (0..12).map(|i| be_f32(c, 12 + 4 * i) as f64).collect();
    if f.iter().any(|v| !v.is_finite()) {
        return Err(bad("non-finite matrix element".into()));
    }
    let axis = |i: usize| Vec3::new(f[3 * i], f[3 * i + 1], f[3 * i + 2]);
    let centre = axis(3);
    let sub_start = [be_u16(c, 60), be_u16(c, 62), be_u16(c, 64)];
    let sub_size = [be_u16(c, 66), be_u16(c, 68), be_u16(c, 70)].map(usize::from);
    if sub_start != [0, 0, 0] || sub_size != size {
        return Err(bad(format!("sub-volumes are not read (start {sub_start:?}, size {sub_size:?} of {size:?})")));
    }
    if components == 0 {
        return Err(bad("0 components".into()));
    }
    // A frame is the plane of the two axes with more than one pixel: (i, j) when k has
    // one slice (PLUS), (j, k) when i has one (a 2-D array sent by pyigtl).
    let (width, height, ax_w, ax_h, ax_n) = match size {
        [w, h, 1] => (w, h, 0, 1, 2),
        [1, w, h] => (w, h, 1, 2, 0),
        s => return Err(bad(format!("size {s:?} is a volume, not a frame"))),
    };
    if width == 0 || height == 0 {
        return Err(bad(format!("size {size:?} has no pixels")));
    }
    let n = width * height;
    let need = n * components * scalar.size();
    if c.len() - IMAGE_HEADER_SIZE < need {
        return Err(bad(format!(
            "{} pixel bytes, {size:?} x {components} x {} needs {need}",
            c.len() - IMAGE_HEADER_SIZE,
            scalar.size()
        )));
    }
    let data = &c[IMAGE_HEADER_SIZE..IMAGE_HEADER_SIZE + need];
    let stride = components * scalar.size();
    let pixels: Vec<u8> = match scalar {
        Scalar::U8 => data.iter().step_by(components).copied().collect(),
        Scalar::U16 => data
            .chunks_exact(stride)
            .map(|p| {
                let v = if big_endian { u16::from_be_bytes([p[0], p[1]]) } else { u16::from_le_bytes([p[0], p[1]]) };
                v.min(255) as u8
            })
            .collect(),
        Scalar::F32 => data
            .chunks_exact(stride)
            .map(|p| {
                let b = [p[0], p[1], p[2], p[3]];
                let v = if big_endian { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) };
                if v.is_nan() {
                    0
                } else {
                    v.clamp(0.0, 255.0) as u8
                }
            })
            .collect(),
    };
    let (u, v) = (axis(ax_w), axis(ax_h));
    let normal = axis(ax_n);
    let normal = if normal.length() > 1e-12 { normal } else { u.cross(v).normalized() * u.length().min(v.length()) };
    // The message gives the centre (size - 1) / 2 along each axis.
    let origin = centre - u * ((width - 1) as f64 / 2.0) - v * ((height - 1) as f64 / 2.0);
    Ok(Image { width, height, scalar, components, pixels, reference_from_image: columns(u, v, normal, origin) })
}

/// One whole message (header version 1) with `content` as its body.
pub fn encode(kind: &str, device: &str, timestamp_secs: f64, content: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_SIZE + content.len());
    out.extend_from_slice(&1u16.to_be_bytes());
    let mut name = [0u8; 12];
    let k = kind.as_bytes();
    name[..k.len().min(12)].copy_from_slice(&k[..k.len().min(12)]);
    out.extend_from_slice(&name);
    let mut dev = [0u8; 20];
    let d = device.as_bytes();
    dev[..d.len().min(20)].copy_from_slice(&d[..d.len().min(20)]);
    out.extend_from_slice(&dev);
    let secs = timestamp_secs.max(0.0).floor();
    let frac = ((timestamp_secs.max(0.0) - secs) * 4_294_967_296.0) as u32;
    out.extend_from_slice(&(secs as u32).to_be_bytes());
    out.extend_from_slice(&frac.to_be_bytes());
    out.extend_from_slice(&(content.len() as u64).to_be_bytes());
    out.extend_from_slice(&crc64(content).to_be_bytes());
    out.extend_from_slice(content);
    out
}

fn push_f32s(out: &mut Vec<u8>, v: &[f64]) {
    for x in v {
        out.extend_from_slice(&(*x as f32).to_be_bytes());
    }
}

/// The content of a TRANSFORM message for `m` (upper 3 x 4, column by column).
pub fn transform_content(m: &Mat4) -> Vec<u8> {
    let mut out = Vec::with_capacity(48);
    for c in 0..4 {
        push_f32s(&mut out, &[m.m[0][c], m.m[1][c], m.m[2][c]]);
    }
    out
}

/// The content of an IMAGE message: a `width` x `height` uint8 frame (size `[w, h, 1]`,
/// little-endian samples) placed by `reference_from_image` (pixel (i, j, 0) to mm), sent
/// with its centre position as the protocol wants.
pub fn image_content(width: usize, height: usize, pixels: &[u8], reference_from_image: &Mat4) -> Vec<u8> {
    let mut out = Vec::with_capacity(IMAGE_HEADER_SIZE + pixels.len());
    out.extend_from_slice(&1u16.to_be_bytes());
    out.extend_from_slice(&[1, Scalar::U8.code(), 2, 2]);
    for s in [width, height, 1] {
        out.extend_from_slice(&(s as u16).to_be_bytes());
    }
    let m = reference_from_image;
    let col = |c: usize| Vec3::new(m.m[0][c], m.m[1][c], m.m[2][c]);
    let centre = m.transform_point(Vec3::new((width - 1) as f64 / 2.0, (height - 1) as f64 / 2.0, 0.0));
    for v in [col(0), col(1), col(2), centre] {
        push_f32s(&mut out, &v.to_array());
    }
    for s in [0, 0, 0, width, height, 1] {
        out.extend_from_slice(&(s as u16).to_be_bytes());
    }
    out.extend_from_slice(pixels);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(bytes: &[u8]) -> Header {
        let h: &[u8; HEADER_SIZE] = bytes[..HEADER_SIZE].try_into().expect("58 bytes");
        parse_header(h, 1 << 26).expect("header")
    }

    #[test]
    fn crc64_matches_the_ecma_182_check_value() {
        // The standard check value of CRC-64/ECMA-182 for "123456789".
        assert_eq!(crc64(b"123456789"), 0x6C40_DF5F_0B49_7347);
        assert_eq!(crc64(b""), 0);
    }

    #[test]
    fn image_and_transform_round_trip() {
        let pose = Mat4::from_axes(
            Vec3::new(0.0, 0.25, 0.0),
            Vec3::new(0.0, 0.0, -0.25),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(10.0, -20.0, 30.5),
        );
        let px: Vec<u8> = (0..6 * 4).map(|i| i as u8 * 7).collect();
        let msg = encode("IMAGE", "Image_Reference", 1234.5, &image_content(6, 4, &px, &pose));
        let h = header(&msg);
        assert_eq!(
            (h.kind.as_str(), h.device.as_str(), h.body_size),
            ("IMAGE", "Image_Reference", msg.len() as u64 - 58)
        );
        assert!((h.timestamp_secs - 1234.5).abs() < 1e-6);
        let Body::Image(im) = parse_body(&h, &msg[HEADER_SIZE..]).expect("body") else { panic!("not an image") };
        assert_eq!((im.width, im.height, im.pixels.clone()), (6, 4, px));
        for r in 0..3 {
            for c in 0..4 {
                assert!((im.reference_from_image.m[r][c] - pose.m[r][c]).abs() < 1e-5, "{r},{c}");
            }
        }
        let t = encode("TRANSFORM", "ProbeToTracker", 0.0, &transform_content(&pose));
        let h = header(&t);
        assert_eq!(parse_body(&h, &t[HEADER_SIZE..]), Ok(Body::Transform(pose)));
    }

    #[test]
    fn bad_messages_are_errors() {
        let msg = encode("TRANSFORM", "T", 0.0, &transform_content(&Mat4::IDENTITY));
        let mut bad = msg.clone();
        bad[HEADER_SIZE + 3] ^= 1;
        let h = header(&bad);
        assert!(matches!(parse_body(&h, &bad[HEADER_SIZE..]), Err(WireError::Crc { .. })));
        let h: &[u8; HEADER_SIZE] = msg[..HEADER_SIZE].try_into().expect("58");
        assert!(matches!(parse_header(h, 10), Err(WireError::TooLarge { size: 48, limit: 10, .. })));
        let mut v9 = msg.clone();
        v9[1] = 9;
        let h9: &[u8; HEADER_SIZE] = v9[..HEADER_SIZE].try_into().expect("58");
        assert_eq!(parse_header(h9, 1 << 20), Err(WireError::Version(9)));
        // A short TRANSFORM body (with a matching CRC) is malformed, not a panic.
        let short = encode("TRANSFORM", "T", 0.0, &[0u8; 20]);
        assert!(matches!(parse_body(&header(&short), &short[HEADER_SIZE..]), Err(WireError::Malformed { .. })));
        // Unknown types are skipped.
        let other = encode("POLYDATA", "P", 0.0, &[1, 2, 3]);
        assert_eq!(parse_body(&header(&other), &other[HEADER_SIZE..]), Ok(Body::Other));
        // An IMAGE whose pixels are fewer than its size says.
        let pose = Mat4::IDENTITY;
        let mut content = image_content(8, 8, &[0u8; 64], &pose);
        content.truncate(IMAGE_HEADER_SIZE + 10);
        let m = encode("IMAGE", "I", 0.0, &content);
        assert!(matches!(parse_body(&header(&m), &m[HEADER_SIZE..]), Err(WireError::Malformed { .. })));
        // An IMAGE whose own image header is not version 1 is malformed (it was read as 1).
        let mut content = image_content(8, 8, &[0u8; 64], &pose);
        content[1] = 2;
        let m = encode("IMAGE", "I", 0.0, &content);
        let e = parse_body(&header(&m), &m[HEADER_SIZE..]);
        assert!(matches!(&e, Err(WireError::Malformed { message, .. }) if message.contains("version 2")), "{e:?}");
    }

    proptest::proptest! {
        /// Arbitrary bytes as a header and a body: an error or a message, never a panic.
        #[test]
        fn arbitrary_bytes_never_panic(head in proptest::collection::vec(proptest::num::u8::ANY, HEADER_SIZE),
                                       body in proptest::collection::vec(proptest::num::u8::ANY, 0..400)) {
            let h: &[u8; HEADER_SIZE] = head[..].try_into().expect("58");
            let _ = parse_header(h, 1 << 20);
            // Every type and header version over the same body (CRC made to match, so the
            // content parsers see it).
            for version in 1..=3 {
                for kind in ["IMAGE", "TRANSFORM", "POSITION", "STATUS", "OTHER"] {
                    let h = Header { version, kind: kind.into(), device: String::new(), timestamp_secs: 0.0,
                                     body_size: body.len() as u64, crc: crc64(&body) };
                    let _ = parse_body(&h, &body);
                }
            }
        }

        /// A valid IMAGE with any bytes changed and the CRC fixed up: never a panic, and
        /// an image that parses has as many pixels as its size.
        #[test]
        fn mutated_images_never_panic(edits in proptest::collection::vec((0usize..200, proptest::num::u8::ANY), 1..8),
                                      version in 1u16..=3) {
            let px = vec![7u8; 10 * 6];
            let mut content = image_content(10, 6, &px, &Mat4::IDENTITY);
            for (at, v) in &edits {
                let i = at % content.len();
                content[i] = *v;
            }
            let h = Header { version, kind: "IMAGE".into(), device: "d".into(), timestamp_secs: 0.0,
                             body_size: content.len() as u64, crc: crc64(&content) };
            if let Ok(Body::Image(im)) = parse_body(&h, &content) {
                proptest::prop_assert_eq!(im.pixels.len(), im.width * im.height);
            }
        }
    }

    #[test]
    fn extended_header_and_metadata_are_skipped() {
        let content = transform_content(&Mat4::translation(Vec3::new(1.0, 2.0, 3.0)));
        let metadata_header = [0u8, 0]; // no entries
        let mut body = Vec::new();
        body.extend_from_slice(&(EXTENDED_HEADER_SIZE as u16).to_be_bytes());
        body.extend_from_slice(&(metadata_header.len() as u16).to_be_bytes());
        body.extend_from_slice(&0u32.to_be_bytes());
        body.extend_from_slice(&7u32.to_be_bytes());
        body.extend_from_slice(&content);
        body.extend_from_slice(&metadata_header);
        let mut msg = encode("TRANSFORM", "T", 0.0, &body);
        msg[1] = 2; // header version 2
        let h = header(&msg);
        assert_eq!(
            parse_body(&h, &msg[HEADER_SIZE..]),
            Ok(Body::Transform(Mat4::translation(Vec3::new(1.0, 2.0, 3.0))))
        );
    }
}
