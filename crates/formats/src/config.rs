//! PLUS configuration XML: `CoordinateDefinitions` transforms and every attribute of
//! `<VolumeReconstruction>` (deprecated spellings mapped to their successors with a
//! warning; unknown attributes warned about, never silently dropped).

use std::path::Path;

use geom::Mat4;
use quick_xml::events::{BytesStart, Event};

use crate::error::{read_file, FormatError};
use crate::transforms::TransformName;

pub use geom::paste::{Compounding, Interpolation, Optimization};

/// `HoleFillingElement Type`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HoleFillingType {
    /// GAUSSIAN kernel over known voxels.
    Gaussian,
    /// GAUSSIAN weighted by the accumulator.
    GaussianAccumulation,
    /// STICK: interpolate along the best of 13 line directions.
    Stick,
    /// NEAREST_NEIGHBOR: mean of the smallest cube with a known voxel.
    NearestNeighbor,
    /// DISTANCE_WEIGHT_INVERSE: 1/r weighted mean.
    DistanceWeightInverse,
}

/// One `<HoleFillingElement>`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HoleFillingElement {
    /// The method.
    pub kind: HoleFillingType,
    /// Full cube width (odd), voxels.
    pub size: usize,
    /// Gaussian standard deviation, voxels.
    pub stdev: f64,
    /// Fraction of known voxels required (strictly exceeded).
    pub minimum_known_voxels_ratio: f64,
    /// Longest stick, voxels.
    pub stick_length_limit: usize,
    /// Sticks averaged.
    pub number_of_sticks_to_use: usize,
}

/// The `<VolumeReconstruction>` element.
#[derive(Clone, Debug, PartialEq)]
pub struct VolumeReconstructionConfig {
    /// `OutputSpacing`, mm.
    pub output_spacing_mm: [f64; 3],
    /// `OutputOrigin`, mm (PLUS's tool overrides it from the frames).
    pub output_origin_mm: Option<[f64; 3]>,
    /// `OutputExtent` (PLUS's tool overrides it from the frames).
    pub output_extent: Option<[i64; 6]>,
    /// `ReferenceCoordinateFrame` (default `Reference`).
    pub reference_frame: String,
    /// `ImageCoordinateFrame` (default `Image`).
    pub image_frame: String,
    /// `ClipRectangleOrigin`, pixels.
    pub clip_rectangle_origin: [i64; 2],
    /// `ClipRectangleSize`, pixels (0 = no clipping).
    pub clip_rectangle_size: [i64; 2],
    /// `FanAnglesDeg` (0 0 = no fan mask).
    pub fan_angles_deg: [f64; 2],
    /// `FanOriginPixel`.
    pub fan_origin_pixel: [f64; 2],
    /// `FanRadiusStartPixel` (default 0).
    pub fan_radius_start_pixel: f64,
    /// `FanRadiusStopPixel` (default 500).
    pub fan_radius_stop_pixel: f64,
    /// `Interpolation`.
    pub interpolation: Interpolation,
    /// `Optimization`.
    pub optimization: Optimization,
    /// `CompoundingMode` (or the deprecated `Compounding` / `Calculation`).
    pub compounding: Compounding,
    /// `PixelRejectionThreshold` (off when absent).
    pub pixel_rejection_threshold: Option<f64>,
    /// `SkipInterval` (default 1).
    pub skip_interval: usize,
    /// `NumberOfThreads` (0 = one per core).
    pub number_of_threads: usize,
    /// `FillHoles="ON"`.
    pub fill_holes: bool,
    /// `<HoleFilling>` elements, in order.
    pub hole_filling: Vec<HoleFillingElement>,
}

impl Default for VolumeReconstructionConfig {
    fn default() -> Self {
        VolumeReconstructionConfig {
            output_spacing_mm: [1.0; 3],
            output_origin_mm: None,
            output_extent: None,
            reference_frame: "Reference".into(),
            image_frame: "Image".into(),
            clip_rectangle_origin: [0; 2],
            clip_rectangle_size: [0; 2],
            fan_angles_deg: [0.0; 2],
            fan_origin_pixel: [0.0; 2],
            fan_radius_start_pixel: 0.0,
            fan_radius_stop_pixel: 500.0,
            interpolation: Interpolation::NearestNeighbor,
            optimization: Optimization::Full,
            compounding: Compounding::Mean,
            pixel_rejection_threshold: None,
            skip_interval: 1,
            number_of_threads: 0,
            fill_holes: false,
            hole_filling: Vec::new(),
        }
    }
}

/// Largest clip-rectangle coordinate accepted, pixels (frames are at most 65535 wide).
pub const MAX_CLIP_PX: i64 = 65_535;

/// Largest hole-filling kernel accepted, voxels per side.
pub const MAX_HOLE_FILL_SIZE: usize = 63;

/// What a PLUS config says about reconstruction.
#[derive(Clone, Debug, PartialEq)]
pub struct PlusConfig {
    /// `CoordinateDefinitions` transforms.
    pub transforms: Vec<(TransformName, Mat4)>,
    /// The `<VolumeReconstruction>` element (defaults when absent).
    pub volume_reconstruction: VolumeReconstructionConfig,
    /// True when the file has a `<VolumeReconstruction>` element.
    pub has_volume_reconstruction: bool,
    /// Warnings: unknown or deprecated attributes, defaults applied.
    pub warnings: Vec<String>,
}

fn xml_err(path: &Path, position: Option<u64>, message: impl Into<String>) -> FormatError {
    FormatError::Xml { path: path.to_path_buf(), position, message: message.into() }
}

/// Most attributes an element may have (PLUS's `<VolumeReconstruction>` has about 25;
/// the XML reader's duplicate check costs the square of the count).
pub const MAX_ATTRIBUTES: usize = 256;

fn attrs(path: &Path, e: &BytesStart<'_>, pos: u64) -> Result<Vec<(String, String)>, FormatError> {
    let mut out = Vec::new();
    for a in e.attributes() {
        if out.len() == MAX_ATTRIBUTES {
            let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
            return Err(xml_err(path, Some(pos), format!("<{name}> has more than {MAX_ATTRIBUTES} attributes")));
        }
        let a = a.map_err(|err| xml_err(path, Some(pos), format!("bad attribute: {err}")))?;
        let key = String::from_utf8_lossy(a.key.as_ref()).into_owned();
        let value =
            a.unescape_value().map_err(|err| xml_err(path, Some(pos), format!("attribute {key}: {err}")))?.into_owned();
        out.push((key, value));
    }
    Ok(out)
}

struct AttrParser<'a> {
    path: &'a Path,
    element: &'a str,
    pos: u64,
}

impl AttrParser<'_> {
    fn err(&self, key: &str, value: &str, what: &str) -> FormatError {
        xml_err(self.path, Some(self.pos), format!("<{}> attribute {key}=\"{value}\": {what}", self.element))
    }
    fn floats<const N: usize>(&self, key: &str, value: &str) -> Result<[f64; N], FormatError> {
        let v: Vec<f64> = value
            .split_whitespace()
            .map(|s| s.parse::<f64>().ok().filter(|f| f.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| self.err(key, value, "not a list of finite numbers"))?;
        v.try_into().map_err(|_| self.err(key, value, &format!("expected {N} numbers")))
    }
    fn ints<const N: usize>(&self, key: &str, value: &str) -> Result<[i64; N], FormatError> {
        let v: Vec<i64> = value
            .split_whitespace()
            .map(|s| {
                // PLUS writes some integers as decimals ("820.0"): whole, finite ones pass.
                s.parse::<i64>().ok().or_else(|| {
                    let f = s.parse::<f64>().ok()?;
                    (f.is_finite() && f.fract() == 0.0 && f.abs() < 9.0e15).then_some(f as i64)
                })
            })
            .collect::<Option<_>>()
            .ok_or_else(|| self.err(key, value, "not a list of whole, finite numbers"))?;
        v.try_into().map_err(|_| self.err(key, value, &format!("expected {N} integers")))
    }
    fn float(&self, key: &str, value: &str) -> Result<f64, FormatError> {
        Ok(self.floats::<1>(key, value)?[0])
    }
    fn uint(&self, key: &str, value: &str) -> Result<usize, FormatError> {
        value.trim().parse::<usize>().map_err(|_| self.err(key, value, "not a non-negative integer"))
    }
}

/// Which paste attributes a `<VolumeReconstruction>` element set (the defaults PLUS
/// assumes for the others are warned about).
#[derive(Default)]
struct Seen {
    compounding: bool,
    interpolation: bool,
    optimization: bool,
    deprecated_compounding: Option<bool>,
    deprecated_calculation: Option<Compounding>,
}

fn parse_volume_reconstruction(
    p: &AttrParser<'_>,
    attrs: &[(String, String)],
    warnings: &mut Vec<String>,
) -> Result<VolumeReconstructionConfig, FormatError> {
    let mut c = VolumeReconstructionConfig::default();
    let mut seen = Seen::default();
    for (k, v) in attrs {
        let (k, v) = (k.as_str(), v.as_str());
        if !geometry_attribute(p, &mut c, k, v, warnings)? && !paste_attribute(p, &mut c, &mut seen, k, v, warnings)? {
            warnings.push(format!("unknown attribute {k}=\"{v}\" of <VolumeReconstruction> is ignored"));
        }
    }
    if !seen.compounding {
        c.compounding = match (seen.deprecated_calculation, seen.deprecated_compounding) {
            (Some(m), _) => m,
            (None, Some(false)) => Compounding::Latest,
            (None, Some(true)) => Compounding::Mean,
            (None, None) => {
                warnings.push("CompoundingMode not set: MEAN assumed".into());
                Compounding::Mean
            }
        };
    }
    if !seen.interpolation {
        warnings.push("Interpolation not set: NEAREST_NEIGHBOR assumed".into());
    }
    if !seen.optimization {
        warnings.push("Optimization not set: FULL assumed".into());
    }
    if !(c.fan_radius_start_pixel >= 0.0 && c.fan_radius_stop_pixel >= c.fan_radius_start_pixel) {
        let v = format!("{} to {}", c.fan_radius_start_pixel, c.fan_radius_stop_pixel);
        return Err(p.err("FanRadiusStopPixel", &v, "the fan's radii must satisfy 0 <= start <= stop"));
    }
    if c.output_spacing_mm.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(p.err("OutputSpacing", &format!("{:?}", c.output_spacing_mm), "spacing must be positive"));
    }
    Ok(c)
}

/// An attribute of the output grid, the clip rectangle or the fan; false when `k` is none.
fn geometry_attribute(
    p: &AttrParser<'_>,
    c: &mut VolumeReconstructionConfig,
    k: &str,
    v: &str,
    warnings: &mut Vec<String>,
) -> Result<bool, FormatError> {
    match k {
        "OutputSpacing" => c.output_spacing_mm = p.floats::<3>(k, v)?,
        "OutputOrigin" => c.output_origin_mm = Some(p.floats::<3>(k, v)?),
        "OutputExtent" => c.output_extent = Some(p.ints::<6>(k, v)?),
        "ReferenceCoordinateFrame" => c.reference_frame = v.to_string(),
        "ImageCoordinateFrame" => c.image_frame = v.to_string(),
        "ClipRectangleOrigin" => {
            c.clip_rectangle_origin = p.ints::<2>(k, v)?;
            if c.clip_rectangle_origin.iter().any(|&o| !(0..=MAX_CLIP_PX).contains(&o)) {
                return Err(p.err(k, v, &format!("origin must be 0..{MAX_CLIP_PX} pixels")));
            }
        }
        "ClipRectangleSize" => {
            // "0 0" is PLUS's "no clipping"; anything else is a real rectangle.
            c.clip_rectangle_size = p.ints::<2>(k, v)?;
            let s = c.clip_rectangle_size;
            if s != [0, 0] && s.iter().any(|&n| !(1..=MAX_CLIP_PX).contains(&n)) {
                return Err(p.err(k, v, &format!("size must be 1..{MAX_CLIP_PX} pixels (or \"0 0\" for none)")));
            }
        }
        "FanAnglesDeg" => c.fan_angles_deg = p.floats::<2>(k, v)?,
        "FanAngles" => warnings.push(format!(
            "deprecated FanAngles=\"{v}\" is ignored (PLUS resets it from FanAnglesDeg); use FanAnglesDeg"
        )),
        "FanOriginPixel" => c.fan_origin_pixel = p.floats::<2>(k, v)?,
        "FanOrigin" => {
            warnings.push("deprecated FanOrigin read as FanOriginPixel".into());
            c.fan_origin_pixel = p.floats::<2>(k, v)?;
        }
        "FanRadiusStartPixel" => c.fan_radius_start_pixel = p.float(k, v)?,
        "FanRadiusStopPixel" => c.fan_radius_stop_pixel = p.float(k, v)?,
        "FanDepth" => {
            warnings.push("deprecated FanDepth read as FanRadiusStopPixel".into());
            c.fan_radius_stop_pixel = p.float(k, v)?;
        }
        _ => return Ok(false),
    }
    Ok(true)
}

/// An attribute of the paste (interpolation, optimisation, compounding, threads, holes);
/// false when `k` is none.
fn paste_attribute(
    p: &AttrParser<'_>,
    c: &mut VolumeReconstructionConfig,
    seen: &mut Seen,
    k: &str,
    v: &str,
    warnings: &mut Vec<String>,
) -> Result<bool, FormatError> {
    match k {
        "Interpolation" => {
            seen.interpolation = true;
            c.interpolation = match v {
                "NEAREST_NEIGHBOR" => Interpolation::NearestNeighbor,
                "LINEAR" => Interpolation::Linear,
                _ => return Err(p.err(k, v, "expected NEAREST_NEIGHBOR or LINEAR")),
            }
        }
        "Optimization" => {
            seen.optimization = true;
            c.optimization = match v {
                "NONE" | "NO_OPTIMIZATION" => Optimization::None,
                "PARTIAL" | "PARTIAL_OPTIMIZATION" => Optimization::Partial,
                "FULL" | "FULL_OPTIMIZATION" => Optimization::Full,
                "GPU" | "GPU_ACCELERATION_OPENCL" => {
                    warnings.push("Optimization=GPU is computed as FULL on the CPU".into());
                    Optimization::Full
                }
                _ => return Err(p.err(k, v, "expected NONE, PARTIAL or FULL")),
            }
        }
        "CompoundingMode" => {
            seen.compounding = true;
            c.compounding = match v {
                "LATEST" => Compounding::Latest,
                "MEAN" => Compounding::Mean,
                "MAXIMUM" => Compounding::Maximum,
                "IMPORTANCE_MASK" => return Err(p.err(k, v, "IMPORTANCE_MASK compounding is not supported")),
                _ => return Err(p.err(k, v, "expected LATEST, MEAN or MAXIMUM")),
            }
        }
        "Compounding" => {
            warnings.push("deprecated Compounding: use CompoundingMode".into());
            seen.deprecated_compounding = Some(match v.to_ascii_uppercase().as_str() {
                "ON" => true,
                "OFF" => false,
                _ => return Err(p.err(k, v, "expected On or Off")),
            });
        }
        "Calculation" => {
            warnings.push("deprecated Calculation: use CompoundingMode".into());
            seen.deprecated_calculation = Some(match v {
                "WEIGHTED_AVERAGE" | "MEAN" => Compounding::Mean,
                "MAXIMUM" => Compounding::Maximum,
                _ => return Err(p.err(k, v, "expected WEIGHTED_AVERAGE or MAXIMUM")),
            });
        }
        "PixelRejectionThreshold" => c.pixel_rejection_threshold = Some(p.float(k, v)?),
        "SkipInterval" => {
            c.skip_interval = p.uint(k, v)?;
            if c.skip_interval == 0 {
                warnings.push("SkipInterval=0 read as 1".into());
                c.skip_interval = 1;
            }
        }
        "NumberOfThreads" => c.number_of_threads = p.uint(k, v)?,
        "FillHoles" => {
            c.fill_holes = match v.to_ascii_uppercase().as_str() {
                "ON" | "TRUE" => true,
                "OFF" | "FALSE" => false,
                _ => return Err(p.err(k, v, "expected ON or OFF")),
            }
        }
        _ => return Ok(false),
    }
    Ok(true)
}

fn parse_hole_filling_element(
    p: &AttrParser<'_>,
    attrs: &[(String, String)],
    warnings: &mut Vec<String>,
) -> Result<HoleFillingElement, FormatError> {
    let mut e = HoleFillingElement {
        kind: HoleFillingType::Gaussian,
        size: 3,
        stdev: 1.0,
        minimum_known_voxels_ratio: 0.5,
        stick_length_limit: 9,
        number_of_sticks_to_use: 1,
    };
    let mut typed = false;
    for (k, v) in attrs {
        let (k, v) = (k.as_str(), v.as_str());
        match k {
            "Type" => {
                typed = true;
                e.kind = match v {
                    "GAUSSIAN" => HoleFillingType::Gaussian,
                    "GAUSSIAN_ACCUMULATION" => HoleFillingType::GaussianAccumulation,
                    "STICK" => HoleFillingType::Stick,
                    "NEAREST_NEIGHBOR" => HoleFillingType::NearestNeighbor,
                    "DISTANCE_WEIGHT_INVERSE" => HoleFillingType::DistanceWeightInverse,
                    _ => return Err(p.err(k, v, "unknown hole filling type")),
                }
            }
            "Size" => {
                e.size = p.uint(k, v)?;
                if e.size.is_multiple_of(2) {
                    return Err(p.err(k, v, "size must be odd"));
                }
                // The kernel costs size^3 per hole voxel: beyond this it runs for hours.
                if e.size > MAX_HOLE_FILL_SIZE {
                    return Err(p.err(k, v, &format!("size must be at most {MAX_HOLE_FILL_SIZE} voxels")));
                }
            }
            "Stdev" => e.stdev = p.float(k, v)?,
            "MinimumKnownVoxelsRatio" => e.minimum_known_voxels_ratio = p.float(k, v)?,
            "StickLengthLimit" => e.stick_length_limit = p.uint(k, v)?,
            "NumberOfSticksToUse" => e.number_of_sticks_to_use = p.uint(k, v)?,
            _ => warnings.push(format!("unknown attribute {k}=\"{v}\" of <HoleFillingElement> is ignored")),
        }
    }
    if !typed {
        return Err(p.err("Type", "", "missing"));
    }
    Ok(e)
}

impl PlusConfig {
    /// Parses a PLUS configuration from bytes.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, FormatError> {
        let mut reader = quick_xml::Reader::from_reader(bytes);
        reader.config_mut().trim_text(true);
        let mut buf = Vec::new();
        let mut stack: Vec<String> = Vec::new();
        let mut cfg = PlusConfig {
            transforms: Vec::new(),
            volume_reconstruction: VolumeReconstructionConfig::default(),
            has_volume_reconstruction: false,
            warnings: Vec::new(),
        };
        let mut saw_root = false;
        loop {
            let pos = reader.buffer_position();
            let ev = reader
                .read_event_into(&mut buf)
                .map_err(|e| xml_err(path, Some(reader.error_position()), e.to_string()))?;
            let (e, empty) = match &ev {
                Event::Start(e) => (e, false),
                Event::Empty(e) => (e, true),
                Event::End(_) => {
                    stack.pop();
                    buf.clear();
                    continue;
                }
                Event::Eof => break,
                _ => {
                    buf.clear();
                    continue;
                }
            };
            let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
            saw_root = true;
            let a = attrs(path, e, pos)?;
            let parser = AttrParser { path, element: &name, pos };
            let parent = stack.last().map(String::as_str);
            match (name.as_str(), parent) {
                ("Transform", Some("CoordinateDefinitions")) => {
                    let get = |k: &str| a.iter().find(|(key, _)| key == k).map(|(_, v)| v.as_str());
                    let from = get("From").ok_or_else(|| parser.err("From", "", "missing"))?;
                    let to = get("To").ok_or_else(|| parser.err("To", "", "missing"))?;
                    let m = get("Matrix").ok_or_else(|| parser.err("Matrix", "", "missing"))?;
                    let vals = parser.floats::<16>("Matrix", m)?;
                    let matrix = Mat4::from_row_major(vals);
                    matrix.check_affine().map_err(|err| parser.err("Matrix", m, &format!("{from}To{to}: {err}")))?;
                    cfg.transforms.push((TransformName::new(from, to), matrix));
                }
                ("VolumeReconstruction", _) => {
                    cfg.volume_reconstruction = parse_volume_reconstruction(&parser, &a, &mut cfg.warnings)?;
                    cfg.has_volume_reconstruction = true;
                }
                ("HoleFillingElement", _) => {
                    let el = parse_hole_filling_element(&parser, &a, &mut cfg.warnings)?;
                    cfg.volume_reconstruction.hole_filling.push(el);
                }
                _ => {}
            }
            if !empty {
                stack.push(name);
            }
            buf.clear();
        }
        if !saw_root {
            return Err(xml_err(path, None, "no XML element found"));
        }
        if let Some(open) = stack.last() {
            return Err(xml_err(path, None, format!("the file ends inside <{open}>: the XML is truncated")));
        }
        if cfg.volume_reconstruction.fill_holes && cfg.volume_reconstruction.hole_filling.is_empty() {
            cfg.warnings.push("FillHoles=ON but no <HoleFillingElement>: no hole is filled".into());
        }
        for w in &cfg.warnings {
            tracing::warn!("{}: {w}", path.display());
        }
        Ok(cfg)
    }

    /// Reads a PLUS configuration file.
    pub fn read(path: &Path) -> Result<Self, FormatError> {
        let bytes = read_file(path)?;
        Self::from_bytes(&bytes, path)
    }

    /// Takes the `<CoordinateDefinitions>` transforms of a calibration (a PLUS config or a
    /// fragment of one, as `echo3d calibrate spatial --out` writes) over its own of the
    /// same name; its other elements are not read. Refused when it holds no transform.
    pub fn apply_calibration(&mut self, path: &Path) -> Result<(), FormatError> {
        let text = read_file(path)?;
        let fragment = Self::from_bytes(&text, path)?;
        if fragment.transforms.is_empty() {
            return Err(FormatError::data(path, "no <CoordinateDefinitions> <Transform> to calibrate with"));
        }
        for (name, m) in fragment.transforms {
            match self.transforms.iter_mut().find(|t| t.0 == name) {
                Some(t) => t.1 = m,
                None => self.transforms.push((name, m)),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_attributes_and_warns() {
        let xml = br#"<PlusConfiguration><CoordinateDefinitions>
            <Transform From="Image" To="Probe" Matrix="1 0 0 1  0 1 0 2  0 0 1 3  0 0 0 1"/>
          </CoordinateDefinitions>
          <VolumeReconstruction OutputSpacing="0.5 0.5 1" Interpolation="LINEAR" Optimization="PARTIAL"
             Compounding="On" Calculation="MAXIMUM" FanAnglesDeg="-30 30" FanOriginPixel="400 -20"
             ClipRectangleOrigin="1 2" ClipRectangleSize="30 40" FillHoles="ON" Banana="1" SkipInterval="2">
            <HoleFilling><HoleFillingElement Type="STICK" StickLengthLimit="7" NumberOfSticksToUse="2"/>
              <HoleFillingElement Type="GAUSSIAN" Size="5" Stdev="1.5" MinimumKnownVoxelsRatio="0.1"/></HoleFilling>
          </VolumeReconstruction></PlusConfiguration>"#;
        let c = PlusConfig::from_bytes(xml, Path::new("c.xml")).expect("parse");
        let v = &c.volume_reconstruction;
        assert_eq!(v.output_spacing_mm, [0.5, 0.5, 1.0]);
        assert_eq!(v.interpolation, Interpolation::Linear);
        assert_eq!(v.optimization, Optimization::Partial);
        assert_eq!(v.compounding, Compounding::Maximum);
        assert_eq!(v.fan_angles_deg, [-30.0, 30.0]);
        assert_eq!(v.clip_rectangle_size, [30, 40]);
        assert_eq!(v.skip_interval, 2);
        assert_eq!(v.hole_filling.len(), 2);
        assert_eq!(v.hole_filling[0].kind, HoleFillingType::Stick);
        assert_eq!(v.hole_filling[0].number_of_sticks_to_use, 2);
        assert_eq!(v.hole_filling[1].size, 5);
        assert!(c.warnings.iter().any(|w| w.contains("Banana")));
        assert_eq!(c.transforms[0].0, TransformName::new("Image", "Probe"));
    }

    /// Values present but unusable are errors naming the attribute, never defaults: NaN or
    /// infinite numbers, a negative fan depth, more attributes than any PLUS element has.
    #[test]
    fn unusable_values_are_errors() {
        for (attr, value) in [
            ("ClipRectangleSize", "nan nan"),
            ("ClipRectangleOrigin", "1.5 2"),
            ("FanOrigin", "inf inf"),
            ("FanDepth", "-1"),
            ("OutputSpacing", "1 NaN 1"),
            ("PixelRejectionThreshold", "inf"),
        ] {
            let xml = format!(
                r#"<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1" {attr}="{value}"/></PlusConfiguration>"#
            );
            let xml = xml.replace(r#"OutputSpacing="1 1 1" OutputSpacing"#, "OutputSpacing");
            let e = PlusConfig::from_bytes(xml.as_bytes(), Path::new("c.xml")).err().map(|e| e.to_string());
            let e = e.unwrap_or_else(|| panic!("{attr}={value} accepted"));
            let named = if attr == "FanDepth" { "FanRadiusStopPixel" } else { attr };
            assert!(e.contains("c.xml") && e.contains(named), "{attr}={value}: {e}");
        }
        let many: String = (0..=MAX_ATTRIBUTES).map(|i| format!(r#" A{i}="1""#)).collect();
        let xml = format!("<PlusConfiguration><VolumeReconstruction{many}/></PlusConfiguration>");
        let e = PlusConfig::from_bytes(xml.as_bytes(), Path::new("c.xml")).err().map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("more than")), "too many attributes accepted");
    }

    #[test]
    fn bad_values_name_the_attribute() {
        let xml = br#"<PlusConfiguration><VolumeReconstruction OutputSpacing="0.5 x 1"/></PlusConfiguration>"#;
        let e = PlusConfig::from_bytes(xml, Path::new("c.xml")).unwrap_err().to_string();
        assert!(e.contains("c.xml") && e.contains("OutputSpacing"), "{e}");
        let xml = br#"<PlusConfiguration><VolumeReconstruction Interpolation="CUBIC"/></PlusConfiguration>"#;
        let e = PlusConfig::from_bytes(xml, Path::new("c.xml")).unwrap_err().to_string();
        assert!(e.contains("Interpolation") && e.contains("CUBIC"), "{e}");
        let e = PlusConfig::from_bytes(b"<a><b></a>", Path::new("broken.xml")).unwrap_err().to_string();
        assert!(e.contains("broken.xml"), "{e}");
    }
}
