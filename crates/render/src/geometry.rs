//! Geometry drawn with the volume (paper section 4): convex polyhedra that cut away or
//! highlight the volume's samples, and polygons composited at their true depth. Objects
//! live in the reference frame (mm) and are applied in list order; the renderer turns
//! them into per-pixel span cells for its view (`cells`), so a view change or the volume's
//! growth keeps them.
//!
//! Rules. A sample at depth t (it stands for the medium over `[t, t + step)`) is inside a
//! polyhedron when its point lies in the closed polyhedron (the D-buffer's faces, with the
//! scan converter's tie rule for rays in a face plane). Where polyhedra overlap, the later
//! object in the list decides. A cutaway removes volume samples, never polygons. A highlight
//! multiplies the sample's colour by its tint and scales its optical depth by
//! `opacity_scale`: `a' = 1 - (1 - a)^s` (step-size independent; 1 keeps the opacity, 0
//! makes the region transparent). Polygons are zero-thickness, composited in depth order;
//! a polygon inside a sample's interval splits it (depth aliasing, section 4.2).

use geom::{Aabb, Vec3};

use crate::clip::{ConvexRegion, Plane};
use crate::error::RenderError;

/// A half-space `normal . x <= offset_mm` (normal need not be unit length).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HalfSpace {
    /// Outward normal.
    pub normal: [f64; 3],
    /// Offset along the normal, mm (times the normal's length).
    pub offset_mm: f64,
}

/// A convex solid in the reference frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", tag = "shape")]
pub enum Shape {
    /// An axis-aligned box.
    Box {
        /// Minimum corner, mm.
        min_mm: [f64; 3],
        /// Maximum corner, mm.
        max_mm: [f64; 3],
    },
    /// A box with its own axes.
    OrientedBox {
        /// Centre, mm.
        centre_mm: [f64; 3],
        /// The box's three axes (orthogonal; normalised here).
        axes: [[f64; 3]; 3],
        /// Half extents along the axes, mm.
        half_mm: [f64; 3],
    },
    /// The intersection of half-spaces (convex; it is cut by the volume's box when drawn).
    Planes {
        /// The half-spaces.
        planes: Vec<HalfSpace>,
    },
}

/// What a polyhedron does to the samples inside it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", tag = "effect")]
pub enum Effect {
    /// The samples are not composited.
    Cutaway,
    /// The samples are composited with a tint and an opacity scale.
    Highlight {
        /// Colour multiplier, 0..1 per channel.
        rgb: [f32; 3],
        /// Optical-depth scale, >= 0 (1: opacity unchanged).
        opacity_scale: f32,
    },
}

/// One object's geometry and role.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Item {
    /// A convex polyhedron with an effect on the samples inside.
    Polyhedron {
        /// The solid.
        #[serde(flatten)]
        shape: Shape,
        /// Its effect.
        #[serde(flatten)]
        effect: Effect,
    },
    /// A planar convex polygon (a triangle, a quad: the probe's slice, a marker plane).
    Polygon {
        /// Vertices in order, mm.
        vertices_mm: Vec<[f64; 3]>,
        /// Straight (not premultiplied) colour and opacity, 0..1.
        rgba: [f32; 4],
    },
}

fn yes() -> bool {
    true
}

/// An object of the scene.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Object {
    /// Name shown in lists.
    #[serde(default)]
    pub name: String,
    /// Drawn only when enabled.
    #[serde(default = "yes")]
    pub enabled: bool,
    /// What it is.
    #[serde(flatten)]
    pub item: Item,
}

/// The objects drawn with the volume, in order (a later object wins where polyhedra
/// overlap).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Geometry {
    /// The objects.
    pub objects: Vec<Object>,
}

fn v3(a: [f64; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

fn bad(what: impl Into<String>) -> RenderError {
    RenderError::Geometry(what.into())
}

fn finite(a: &[f64], what: &str) -> Result<(), RenderError> {
    if a.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(bad(format!("{what}: non-finite coordinate in {a:?}")))
    }
}

fn unit_range(a: &[f32], what: &str) -> Result<(), RenderError> {
    if a.iter().all(|v| (0.0..=1.0).contains(v)) {
        Ok(())
    } else {
        Err(bad(format!("{what}: values must lie in 0..1, got {a:?}")))
    }
}

impl Object {
    /// A cutaway box.
    pub fn cutaway_box(b: Aabb) -> Self {
        Object {
            name: "cutaway".into(),
            enabled: true,
            item: Item::Polyhedron {
                shape: Shape::Box { min_mm: b.min.to_array(), max_mm: b.max.to_array() },
                effect: Effect::Cutaway,
            },
        }
    }

    /// A highlight box.
    pub fn highlight_box(b: Aabb, rgb: [f32; 3], opacity_scale: f32) -> Self {
        Object {
            name: "highlight".into(),
            enabled: true,
            item: Item::Polyhedron {
                shape: Shape::Box { min_mm: b.min.to_array(), max_mm: b.max.to_array() },
                effect: Effect::Highlight { rgb, opacity_scale },
            },
        }
    }

    /// A polygon.
    pub fn polygon(vertices_mm: Vec<Vec3>, rgba: [f32; 4]) -> Self {
        Object {
            name: "polygon".into(),
            enabled: true,
            item: Item::Polygon { vertices_mm: vertices_mm.iter().map(|v| v.to_array()).collect(), rgba },
        }
    }

    /// Checks the object's numbers: finite coordinates, non-empty boxes, orthogonal axes,
    /// colours and opacities in 0..1, planar convex polygons of 3 to 64 vertices.
    pub fn validate(&self) -> Result<(), RenderError> {
        let name = if self.name.is_empty() { "object" } else { &self.name };
        match &self.item {
            Item::Polyhedron { shape, effect } => {
                match shape {
                    Shape::Box { min_mm, max_mm } => {
                        finite(min_mm, name)?;
                        finite(max_mm, name)?;
                        if (0..3).any(|a| min_mm[a] >= max_mm[a]) {
                            return Err(bad(format!("{name}: box min {min_mm:?} must be below max {max_mm:?}")));
                        }
                    }
                    Shape::OrientedBox { centre_mm, axes, half_mm } => {
                        finite(centre_mm, name)?;
                        finite(half_mm, name)?;
                        for a in axes {
                            finite(a, name)?;
                        }
                        if half_mm.iter().any(|&h| h <= 0.0) {
                            return Err(bad(format!("{name}: half extents must be positive, got {half_mm:?}")));
                        }
                        let ax: Vec<Vec3> = axes.iter().map(|&a| v3(a)).collect();
                        if ax.iter().any(|a| a.length() < 1e-12) {
                            return Err(bad(format!("{name}: a box axis is zero")));
                        }
                        let u: Vec<Vec3> = ax.iter().map(|a| a.normalized()).collect();
                        if u[0].dot(u[1]).abs() > 1e-6 || u[0].dot(u[2]).abs() > 1e-6 || u[1].dot(u[2]).abs() > 1e-6 {
                            return Err(bad(format!("{name}: box axes must be orthogonal, got {axes:?}")));
                        }
                    }
                    Shape::Planes { planes } => {
                        if planes.is_empty() || planes.len() > 64 {
                            return Err(bad(format!("{name}: 1 to 64 planes, got {}", planes.len())));
                        }
                        for p in planes {
                            finite(&p.normal, name)?;
                            finite(&[p.offset_mm], name)?;
                            if v3(p.normal).length() < 1e-12 {
                                return Err(bad(format!("{name}: a plane's normal is zero")));
                            }
                        }
                    }
                }
                if let Effect::Highlight { rgb, opacity_scale } = effect {
                    unit_range(rgb, name)?;
                    if !(opacity_scale.is_finite() && *opacity_scale >= 0.0) {
                        return Err(bad(format!("{name}: opacity scale must be >= 0, got {opacity_scale}")));
                    }
                }
                Ok(())
            }
            Item::Polygon { vertices_mm, rgba } => {
                unit_range(rgba, name)?;
                if vertices_mm.len() < 3 || vertices_mm.len() > 64 {
                    return Err(bad(format!("{name}: a polygon needs 3 to 64 vertices, got {}", vertices_mm.len())));
                }
                for v in vertices_mm {
                    finite(v, name)?;
                }
                let pts: Vec<Vec3> = vertices_mm.iter().map(|&v| v3(v)).collect();
                let (n, _) = polygon_plane(&pts).ok_or_else(|| bad(format!("{name}: the polygon has no area")))?;
                let size = pts.iter().fold(0.0f64, |m, p| m.max((*p - pts[0]).length()));
                for p in &pts {
                    if n.dot(*p - pts[0]).abs() > 1e-6 * size.max(1.0) {
                        return Err(bad(format!("{name}: the polygon's vertices are not in one plane")));
                    }
                }
                // Convex: every turn the same way round the normal.
                let m = pts.len();
                for i in 0..m {
                    let (a, b, c) = (pts[i], pts[(i + 1) % m], pts[(i + 2) % m]);
                    if (b - a).cross(c - b).dot(n) < -1e-9 * size * size {
                        return Err(bad(format!("{name}: the polygon must be convex (vertex {})", (i + 1) % m)));
                    }
                }
                Ok(())
            }
        }
    }

    /// The convex region of a polyhedron, cut by `bounds` (the volume's box, grown a
    /// little); `None` for a polygon.
    pub fn region(&self, bounds: &Aabb) -> Option<ConvexRegion> {
        let Item::Polyhedron { shape, .. } = &self.item else { return None };
        let mut planes: Vec<Plane> = match shape {
            Shape::Box { min_mm, max_mm } => {
                ConvexRegion::from_box(&Aabb { min: v3(*min_mm), max: v3(*max_mm) }).planes
            }
            Shape::OrientedBox { centre_mm, axes, half_mm } => {
                let c = v3(*centre_mm);
                let mut out = Vec::with_capacity(6);
                for (a, h) in axes.iter().zip(half_mm) {
                    let u = v3(*a).normalized();
                    out.push(Plane { n: u, d: u.dot(c) + h });
                    out.push(Plane { n: -u, d: -u.dot(c) + h });
                }
                out
            }
            Shape::Planes { planes } => planes
                .iter()
                .map(|p| {
                    let n = v3(p.normal);
                    let l = n.length();
                    Plane { n: n * (1.0 / l), d: p.offset_mm / l }
                })
                .collect(),
        };
        planes.extend(ConvexRegion::from_box(bounds).planes);
        Some(ConvexRegion { planes })
    }
}

/// Unit normal (Newell's method) and offset of a polygon's plane; `None` without area.
pub fn polygon_plane(pts: &[Vec3]) -> Option<(Vec3, f64)> {
    let mut n = Vec3::ZERO;
    for i in 0..pts.len() {
        let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
        n = n + Vec3::new((a.y - b.y) * (a.z + b.z), (a.z - b.z) * (a.x + b.x), (a.x - b.x) * (a.y + b.y));
    }
    let l = n.length();
    let size = pts.iter().fold(0.0f64, |m, p| m.max((*p - pts[0]).length()));
    (l > 1e-12 * size * size && l.is_finite()).then(|| {
        let n = n * (1.0 / l);
        (n, n.dot(pts[0]))
    })
}

/// A validation error of an object given by `option spec`, naming them.
fn in_option(e: RenderError, option: &str, spec: &str) -> RenderError {
    match e {
        RenderError::Geometry(m) => bad(format!("{option} {spec}: {m}")),
        other => other,
    }
}

fn numbers(s: &str, what: &str) -> Result<Vec<f64>, RenderError> {
    s.split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| bad(format!("{what}: `{x}`: {e}"))))
        .collect::<Result<Vec<f64>, RenderError>>()
}

fn parse_box(spec: &str, what: &str) -> Result<Aabb, RenderError> {
    let body = spec.strip_prefix("box:").ok_or_else(|| bad(format!("{what}: expected box:X0,Y0,Z0,X1,Y1,Z1")))?;
    let v = numbers(body, what)?;
    let [x0, y0, z0, x1, y1, z1] = v[..] else {
        return Err(bad(format!("{what}: expected 6 numbers after box:, got {}", v.len())));
    };
    let (a, b) = (Vec3::new(x0, y0, z0), Vec3::new(x1, y1, z1));
    Ok(Aabb { min: a.min(b), max: a.max(b) })
}

impl Geometry {
    /// True when no enabled object is left.
    pub fn is_empty(&self) -> bool {
        !self.objects.iter().any(|o| o.enabled)
    }

    /// Checks every object (see [`Object::validate`]).
    pub fn validate(&self) -> Result<(), RenderError> {
        self.objects.iter().try_for_each(Object::validate)
    }

    /// Parses `box:X0,Y0,Z0,X1,Y1,Z1` (mm, any two opposite corners) into a cutaway.
    pub fn parse_cutaway(spec: &str) -> Result<Object, RenderError> {
        let o = Object::cutaway_box(parse_box(spec, "--cutaway")?);
        o.validate().map_err(|e| in_option(e, "--cutaway", spec))?;
        Ok(o)
    }

    /// Parses `box:X0,Y0,Z0,X1,Y1,Z1:R,G,B,A` into a highlight: tint R,G,B (0..1) and
    /// opacity scale A (>= 0).
    pub fn parse_highlight(spec: &str) -> Result<Object, RenderError> {
        let what = "--highlight";
        let (b, c) = spec
            .rsplit_once(':')
            .filter(|(b, _)| b.starts_with("box:"))
            .ok_or_else(|| bad(format!("{what}: expected box:X0,Y0,Z0,X1,Y1,Z1:R,G,B,A")))?;
        let c = numbers(c, what)?;
        let [r, g, bl, a] = c[..] else {
            return Err(bad(format!("{what}: expected R,G,B,A after the box, got {} numbers", c.len())));
        };
        let o = Object::highlight_box(parse_box(b, what)?, [r as f32, g as f32, bl as f32], a as f32);
        o.validate().map_err(|e| in_option(e, what, spec))?;
        Ok(o)
    }

    /// Parses a polygons file: a JSON array of `{"vertices_mm": [[x, y, z], ...], "rgba":
    /// [r, g, b, a]}` (optional `name`, `enabled`). `source` names the file in errors.
    pub fn parse_polygons(json: &str, source: &str) -> Result<Vec<Object>, RenderError> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct P {
            #[serde(default)]
            name: String,
            #[serde(default = "yes")]
            enabled: bool,
            vertices_mm: Vec<[f64; 3]>,
            rgba: [f32; 4],
        }
        let list: Vec<P> = serde_json::from_str(json).map_err(|e| bad(format!("{source}: {e}")))?;
        list.into_iter()
            .enumerate()
            .map(|(i, p)| {
                let name = if p.name.is_empty() { format!("{source}: polygon {i}") } else { p.name };
                let o = Object {
                    name,
                    enabled: p.enabled,
                    item: Item::Polygon { vertices_mm: p.vertices_mm, rgba: p.rgba },
                };
                o.validate()?;
                Ok(o)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_name_the_field() {
        let c = Geometry::parse_cutaway("box:10,0,5,0,20,-5").expect("cutaway");
        let Item::Polyhedron { shape: Shape::Box { min_mm, max_mm }, effect: Effect::Cutaway } = c.item else {
            panic!("{c:?}")
        };
        assert_eq!((min_mm, max_mm), ([0.0, 0.0, -5.0], [10.0, 20.0, 5.0]));
        let h = Geometry::parse_highlight("box:0,0,0,1,1,1:1,0,0,2").expect("highlight");
        assert!(matches!(h.item, Item::Polyhedron { effect: Effect::Highlight { opacity_scale: 2.0, .. }, .. }));
        for bad in ["box:1,2,3", "sphere:1,2,3,4,5,6", "box:0,0,0,0,1,1", "box:0,0,0,nan,1,1"] {
            let e = Geometry::parse_cutaway(bad).expect_err(bad).to_string();
            assert!(e.contains("--cutaway"), "{e}");
        }
        for bad in ["box:0,0,0,1,1,1", "box:0,0,0,1,1,1:2,0,0,1", "box:0,0,0,1,1,1:1,0,0,-1"] {
            assert!(Geometry::parse_highlight(bad).expect_err(bad).to_string().contains("--highlight"));
        }
        let ok = r#"[{"vertices_mm": [[0,0,0],[1,0,0],[0,1,0]], "rgba": [1,0,0,0.5]}]"#;
        assert_eq!(Geometry::parse_polygons(ok, "p.json").expect("polygons").len(), 1);
        let skew = r#"[{"vertices_mm": [[0,0,0],[1,0,0],[1,1,1],[0,1,0]], "rgba": [1,0,0,0.5]}]"#;
        assert!(Geometry::parse_polygons(skew, "p.json").expect_err("skew").to_string().contains("one plane"));
        let concave = r#"[{"vertices_mm": [[0,0,0],[2,0,0],[1,0.2,0],[2,2,0],[0,2,0]], "rgba": [1,0,0,1]}]"#;
        assert!(Geometry::parse_polygons(concave, "p.json").expect_err("concave").to_string().contains("convex"));
        let e = Geometry::parse_polygons("[{\"rgba\": [1,1,1,1]}]", "p.json").expect_err("missing");
        assert!(e.to_string().contains("p.json") && e.to_string().contains("vertices_mm"), "{e}");
    }

    #[test]
    fn geometry_round_trips_through_json() {
        let g = Geometry {
            objects: vec![
                Geometry::parse_cutaway("box:0,0,0,1,1,1").expect("c"),
                Object {
                    name: "tilted".into(),
                    enabled: false,
                    item: Item::Polyhedron {
                        shape: Shape::OrientedBox {
                            centre_mm: [1.0, 2.0, 3.0],
                            axes: [[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                            half_mm: [1.0, 2.0, 3.0],
                        },
                        effect: Effect::Highlight { rgb: [1.0, 0.5, 0.0], opacity_scale: 0.5 },
                    },
                },
                Object::polygon(vec![Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)], [1.0; 4]),
            ],
        };
        g.validate().expect("valid");
        let s = serde_json::to_string(&g).expect("json");
        assert_eq!(serde_json::from_str::<Geometry>(&s).expect("back"), g);
        assert!(!g.is_empty());
    }

    proptest::proptest! {
        /// Polygons files: arbitrary text and mutated valid JSON give an error or objects
        /// that validate, never a panic.
        #[test]
        fn polygons_json_never_panics(text in "\\PC{0,200}", at in 0usize..120, c in proptest::char::any(), cut in 1usize..120) {
            if let Ok(objects) = Geometry::parse_polygons(&text, "fuzz.json") {
                proptest::prop_assert!(objects.iter().all(|o| o.validate().is_ok()));
            }
            let mut valid = String::from(r#"[{"vertices_mm": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "rgba": [1, 0, 0, 0.5]}]"#);
            let i = at.min(valid.len());
            if valid.is_char_boundary(i) {
                valid.insert(i, c);
            }
            let cut = cut.min(valid.len());
            if valid.is_char_boundary(cut) {
                valid.truncate(cut);
            }
            if let Ok(objects) = Geometry::parse_polygons(&valid, "mutated.json") {
                proptest::prop_assert!(objects.iter().all(|o| o.validate().is_ok()));
            }
        }
    }
}
