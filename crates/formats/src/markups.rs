//! Distance measurements (rulers) and their export as a 3D Slicer markups file
//! (`.mrk.json`, schema 1.0.3): one `Line` markup per ruler with its two control points
//! and its length.
//!
//! Coordinates: a ruler's points are in the reference frame, mm, the frame the volumes
//! echo3d writes place their voxels in. MetaImage and NRRD volumes are read by ITK and
//! Slicer as LPS, so the markups say `"coordinateSystem": "LPS"` and carry the points as
//! they are: loaded beside the exported volume, each line lands on the voxels it was
//! placed on (Slicer shows them in RAS, x and y negated).

use serde::{Deserialize, Serialize};

use crate::FormatError;

/// The schema the export follows.
pub const MARKUPS_SCHEMA: &str =
    "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#";

/// A distance between two points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ruler {
    /// Its name (shown beside it and in the list).
    pub name: String,
    /// The two end points, reference frame, mm.
    pub points_mm: [[f64; 3]; 2],
}

impl Ruler {
    /// The distance between the two points, mm.
    pub fn length_mm(&self) -> f64 {
        let [a, b] = self.points_mm;
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    }

    /// The ruler if its points are finite, else why not (naming the ruler).
    pub fn validate(&self) -> Result<(), String> {
        if self.points_mm.iter().flatten().all(|c| c.is_finite()) {
            Ok(())
        } else {
            Err(format!("ruler `{}`: a point is not finite: {:?}", self.name, self.points_mm))
        }
    }
}

/// The markups document of `rulers` (Slicer's `.mrk.json`).
pub fn markups_json(rulers: &[Ruler]) -> serde_json::Value {
    let markups: Vec<serde_json::Value> = rulers
        .iter()
        .map(|r| {
            let points: Vec<serde_json::Value> = r
                .points_mm
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    serde_json::json!({
                        "id": (i + 1).to_string(),
                        "label": format!("{}-{}", r.name, i + 1),
                        "position": p,
                        "orientation": [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0],
                        "selected": true,
                        "locked": false,
                        "visibility": true,
                        "positionStatus": "defined",
                    })
                })
                .collect();
            serde_json::json!({
                "type": "Line",
                "name": r.name,
                "coordinateSystem": "LPS",
                "coordinateUnits": "mm",
                "locked": false,
                "fixedNumberOfControlPoints": false,
                "labelFormat": "%N-%d",
                "controlPoints": points,
                "measurements": [{
                    "name": "length",
                    "enabled": true,
                    "value": r.length_mm(),
                    "units": "mm",
                    "printFormat": "%-#4.4g%s",
                }],
            })
        })
        .collect();
    serde_json::json!({"@schema": MARKUPS_SCHEMA, "markups": markups})
}

/// Writes `rulers` as a Slicer markups file at `path` (through a temporary file and a
/// rename; a ruler with a point that is not finite is refused).
pub fn write_markups(path: &std::path::Path, rulers: &[Ruler]) -> Result<(), FormatError> {
    for r in rulers {
        r.validate().map_err(|message| FormatError::Data { path: path.to_path_buf(), message })?;
    }
    let text = serde_json::to_string_pretty(&markups_json(rulers)).unwrap_or_default();
    crate::write_file_safely(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One Line markup per ruler, its points as given (LPS, mm) and its length.
    #[test]
    fn rulers_become_line_markups() {
        let r = Ruler { name: "L1".into(), points_mm: [[1.0, 2.0, 3.0], [4.0, 6.0, 3.0]] };
        assert_eq!(r.length_mm(), 5.0);
        let doc = markups_json(std::slice::from_ref(&r));
        assert_eq!(doc["@schema"], MARKUPS_SCHEMA);
        let m = &doc["markups"][0];
        assert_eq!((m["type"].as_str(), m["coordinateSystem"].as_str()), (Some("Line"), Some("LPS")));
        assert_eq!(m["controlPoints"][1]["position"], serde_json::json!([4.0, 6.0, 3.0]));
        assert_eq!(m["measurements"][0]["value"], 5.0);
        let bad = Ruler { name: "bad".into(), points_mm: [[f64::NAN, 0.0, 0.0], [0.0; 3]] };
        let dir = std::env::temp_dir().join(format!("echo3d-markups-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let e = write_markups(&dir.join("bad.mrk.json"), &[bad]).expect_err("refused");
        assert!(e.to_string().contains("ruler `bad`"), "{e}");
        assert!(!dir.join("bad.mrk.json").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
