//! The PLUS config writer, beside its parser (`config.rs`): a [`PlusConfig`] as the XML
//! PLUS's `VolumeReconstructor` reads (`CoordinateDefinitions` and the
//! `<VolumeReconstruction>` element with its hole-filling elements). Reading what it
//! writes gives the same config back.

use std::fmt::Write as _;

use crate::config::{HoleFillingElement, HoleFillingType, PlusConfig, VolumeReconstructionConfig};

fn numbers(v: &[f64]) -> String {
    v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(" ")
}

fn hole_filling_type(t: HoleFillingType) -> &'static str {
    match t {
        HoleFillingType::Gaussian => "GAUSSIAN",
        HoleFillingType::GaussianAccumulation => "GAUSSIAN_ACCUMULATION",
        HoleFillingType::Stick => "STICK",
        HoleFillingType::NearestNeighbor => "NEAREST_NEIGHBOR",
        HoleFillingType::DistanceWeightInverse => "DISTANCE_WEIGHT_INVERSE",
    }
}

/// XML-escapes an attribute value or a comment's text.
fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;").replace("--", "- -")
}

/// The `<VolumeReconstruction>` element's attributes (those at PLUS's defaults left out
/// where PLUS's reader takes the default anyway).
fn volume_attributes(v: &VolumeReconstructionConfig) -> Vec<(&'static str, String)> {
    let mut a = vec![
        ("ImageCoordinateFrame", escape(&v.image_frame)),
        ("ReferenceCoordinateFrame", escape(&v.reference_frame)),
        ("OutputSpacing", numbers(&v.output_spacing_mm)),
    ];
    if let Some(o) = v.output_origin_mm {
        a.push(("OutputOrigin", numbers(&o)));
    }
    if let Some(e) = v.output_extent {
        a.push(("OutputExtent", e.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(" ")));
    }
    if v.clip_rectangle_size != [0, 0] {
        let [ox, oy] = v.clip_rectangle_origin;
        let [sx, sy] = v.clip_rectangle_size;
        a.push(("ClipRectangleOrigin", format!("{ox} {oy}")));
        a.push(("ClipRectangleSize", format!("{sx} {sy}")));
    }
    if v.fan_angles_deg != [0.0, 0.0] {
        a.push(("FanAnglesDeg", numbers(&v.fan_angles_deg)));
        a.push(("FanOriginPixel", numbers(&v.fan_origin_pixel)));
        a.push(("FanRadiusStartPixel", v.fan_radius_start_pixel.to_string()));
        a.push(("FanRadiusStopPixel", v.fan_radius_stop_pixel.to_string()));
    }
    a.push(("Interpolation", v.interpolation.plus_name().into()));
    a.push(("Optimization", v.optimization.plus_name().into()));
    a.push(("CompoundingMode", v.compounding.plus_name().into()));
    if let Some(t) = v.pixel_rejection_threshold {
        a.push(("PixelRejectionThreshold", t.to_string()));
    }
    if v.skip_interval != 1 {
        a.push(("SkipInterval", v.skip_interval.to_string()));
    }
    a.push(("FillHoles", if v.fill_holes { "ON" } else { "OFF" }.into()));
    a.push(("NumberOfThreads", v.number_of_threads.to_string()));
    a
}

fn hole_filling_element(e: &HoleFillingElement) -> String {
    format!(
        "<HoleFillingElement Type=\"{}\" Size=\"{}\" Stdev=\"{}\" MinimumKnownVoxelsRatio=\"{}\" StickLengthLimit=\"{}\" NumberOfSticksToUse=\"{}\" />",
        hole_filling_type(e.kind),
        e.size,
        e.stdev,
        e.minimum_known_voxels_ratio,
        e.stick_length_limit,
        e.number_of_sticks_to_use
    )
}

impl PlusConfig {
    /// The config as PLUS XML, with `comment` (when given) after the root element.
    pub fn to_xml(&self, comment: Option<&str>) -> String {
        let mut x = String::new();
        let _ = writeln!(x, "<PlusConfiguration version=\"2.1\">");
        if let Some(c) = comment {
            let _ = writeln!(x, "  <!-- {} -->", escape(c));
        }
        let _ = writeln!(x, "  <CoordinateDefinitions>");
        for (name, m) in &self.transforms {
            let matrix = numbers(&m.to_row_major());
            let (from, to) = (escape(&name.from), escape(&name.to));
            let _ = writeln!(x, "    <Transform From=\"{from}\" To=\"{to}\" Matrix=\"{matrix}\" />");
        }
        let _ = writeln!(x, "  </CoordinateDefinitions>");
        if self.has_volume_reconstruction {
            let v = &self.volume_reconstruction;
            let attrs: Vec<String> = volume_attributes(v).into_iter().map(|(k, v)| format!("{k}=\"{v}\"")).collect();
            let _ = write!(x, "  <VolumeReconstruction\n    {}", attrs.join("\n    "));
            if v.hole_filling.is_empty() {
                let _ = writeln!(x, " />");
            } else {
                let _ = writeln!(x, ">\n    <HoleFilling>");
                for e in &v.hole_filling {
                    let _ = writeln!(x, "      {}", hole_filling_element(e));
                }
                let _ = writeln!(x, "    </HoleFilling>\n  </VolumeReconstruction>");
            }
        }
        let _ = writeln!(x, "</PlusConfiguration>");
        x
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use geom::Mat4;

    use crate::config::{Compounding, Interpolation, Optimization};
    use crate::transforms::TransformName;

    use super::*;

    /// What the writer writes reads back as the same config.
    #[test]
    fn a_written_config_reads_back_the_same() {
        let mut m = Mat4::IDENTITY;
        m.m[0][3] = 12.5;
        m.m[1][1] = 0.2;
        let config = PlusConfig {
            transforms: vec![
                (TransformName::new("Image", "Probe"), m),
                (TransformName::new("Tracker", "Reference"), Mat4::IDENTITY),
            ],
            volume_reconstruction: VolumeReconstructionConfig {
                output_spacing_mm: [0.5, 0.25, 1.0],
                output_origin_mm: Some([-1.0, 2.5, 3.0]),
                output_extent: Some([0, 10, 0, 20, 0, 30]),
                clip_rectangle_origin: [4, 5],
                clip_rectangle_size: [100, 80],
                fan_angles_deg: [-30.0, 30.0],
                fan_origin_pixel: [50.0, -10.0],
                fan_radius_start_pixel: 5.0,
                fan_radius_stop_pixel: 400.0,
                interpolation: Interpolation::Linear,
                optimization: Optimization::Partial,
                compounding: Compounding::Maximum,
                pixel_rejection_threshold: Some(3.0),
                skip_interval: 2,
                number_of_threads: 1,
                fill_holes: true,
                hole_filling: vec![HoleFillingElement {
                    kind: HoleFillingType::Stick,
                    size: 5,
                    stdev: 1.5,
                    minimum_known_voxels_ratio: 0.25,
                    stick_length_limit: 7,
                    number_of_sticks_to_use: 2,
                }],
                ..VolumeReconstructionConfig::default()
            },
            has_volume_reconstruction: true,
            warnings: Vec::new(),
        };
        let xml = config.to_xml(Some("written by a test -- with <odd> text"));
        let back = PlusConfig::from_bytes(xml.as_bytes(), Path::new("written.xml")).expect("reads back");
        assert_eq!(back.transforms, config.transforms);
        assert_eq!(back.volume_reconstruction, config.volume_reconstruction);
        assert!(back.warnings.is_empty(), "{:?}", back.warnings);
    }
}
