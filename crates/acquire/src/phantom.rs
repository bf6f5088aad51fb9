//! Analytic phantom scenes in the tracker frame: a doll of ellipsoids and capsules in water
//! (like the paper's, about 17 cm tall) and a wire-and-bead calibration phantom. A scene
//! gives the tissue's echo level at a point (the ground truth) and a speckled echo.

use geom::{Mat4, Vec3};

/// A solid with a uniform echo level.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// An axis-aligned ellipsoid, brighter near its surface.
    Ellipsoid {
        /// Centre, mm.
        centre: Vec3,
        /// Semi-axes, mm.
        radii: Vec3,
        /// Interior echo level (0..255).
        level: f32,
    },
    /// All points within `radius` of the segment a-b (a wire, or a bead when a == b).
    Capsule {
        /// One end, mm.
        a: Vec3,
        /// Other end, mm.
        b: Vec3,
        /// Radius, mm.
        radius: f64,
        /// Echo level.
        level: f32,
    },
}

/// A phantom: shapes in water.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The shapes.
    pub shapes: Vec<Shape>,
    /// Echo level of water.
    pub water_level: f32,
}

/// The speckle cell of integer cell coordinates: 16 hashed bits.
#[inline]
fn cell_hash(i: i64, j: i64, k: i64) -> usize {
    let mut h = (i.wrapping_mul(73856093) ^ j.wrapping_mul(19349663) ^ k.wrapping_mul(83492791)) as u64;
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51afd7ed558ccd);
    h ^= h >> 33;
    (h & 0xffff) as usize
}

/// The speckle factor of each of the 65536 hash values, computed once: the Rayleigh
/// transform of the uniform `u = hash / 65535` (a `ln` and two `sqrt` per echo otherwise).
fn speckle_table() -> &'static [f32; 0x10000] {
    static TABLE: std::sync::OnceLock<Box<[f32; 0x10000]>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = Box::new([0f32; 0x10000]);
        for (h, f) in t.iter_mut().enumerate() {
            let u = (h as f32 / 65535.0).max(1e-4);
            // Rayleigh(sigma) has mean sigma * sqrt(pi / 2); sigma = sqrt(2 / pi) gives mean 1.
            *f = (2.0 / std::f32::consts::PI).sqrt() * (-2.0 * u.ln()).sqrt();
        }
        t
    })
}

/// `x.floor() as i64` without the library call, for the coordinates a scene is sampled at
/// (finite, far inside the i64 range; the same result there).
#[inline]
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    t - i64::from((t as f64) > x)
}

impl Shape {
    /// Its bounding box, grown by 1e-3 mm: far more than rounding can bridge, so a point
    /// outside it is certainly outside the shape.
    fn padded_bounds(&self) -> geom::Aabb {
        let (lo, hi) = match *self {
            Shape::Ellipsoid { centre, radii, .. } => (centre - radii, centre + radii),
            Shape::Capsule { a, b, radius, .. } => {
                let r = Vec3::new(radius, radius, radius);
                (
                    Vec3::new(a.x.min(b.x), a.y.min(b.y), a.z.min(b.z)) - r,
                    Vec3::new(a.x.max(b.x), a.y.max(b.y), a.z.max(b.z)) + r,
                )
            }
        };
        let pad = Vec3::new(1e-3, 1e-3, 1e-3);
        geom::Aabb { min: lo - pad, max: hi + pad }
    }

    /// `v` raised to this shape's level at `p` when the shape contains `p` (ellipsoids
    /// brighter in a 10% shell).
    #[inline]
    fn brighten(&self, p: Vec3, v: f32) -> f32 {
        match *self {
            Shape::Ellipsoid { centre, radii, level } => {
                let d = p - centre;
                let r = ((d.x / radii.x).powi(2) + (d.y / radii.y).powi(2) + (d.z / radii.z).powi(2)).sqrt();
                if r <= 1.0 {
                    return v.max(level + if r > 0.9 { 80.0 } else { 0.0 });
                }
                v
            }
            Shape::Capsule { a, b, radius, level } => {
                let ab = b - a;
                let t = if ab.dot(ab) > 0.0 { ((p - a).dot(ab) / ab.dot(ab)).clamp(0.0, 1.0) } else { 0.0 };
                if (p - (a + ab * t)).length() <= radius {
                    return v.max(level);
                }
                v
            }
        }
    }
}

/// False only where `p` is certainly outside a shape whose [`Shape::padded_bounds`] are
/// `b` (outside them, so far outside that rounding cannot bring it in): the exact test is
/// skipped there.
#[inline]
fn may_contain(b: &geom::Aabb, p: Vec3) -> bool {
    p.x >= b.min.x && p.x <= b.max.x && p.y >= b.min.y && p.y <= b.max.y && p.z >= b.min.z && p.z <= b.max.z
}

/// Whether two boxes share a point.
#[inline]
fn overlaps(a: &geom::Aabb, b: &geom::Aabb) -> bool {
    a.min.x <= b.max.x
        && a.max.x >= b.min.x
        && a.min.y <= b.max.y
        && a.max.y >= b.min.y
        && a.min.z <= b.max.z
        && a.max.z >= b.min.z
}

/// The shapes of a scene that may reach into a region, each with its padded bounds
/// computed once: what many echoes in one small region (an image, a run of its pixels)
/// are sampled from. Echoes inside the region equal the whole scene's, bit for bit.
#[derive(Clone, Debug)]
pub struct SceneRegion {
    shapes: Vec<(Shape, geom::Aabb)>,
    water_level: f32,
    speckle: &'static [f32; 0x10000],
}

impl SceneRegion {
    /// Replaces `out` with the part of this region that may reach into `bounds` (reusing
    /// its storage: called for every run of pixels).
    pub fn cut_into(&self, bounds: &geom::Aabb, out: &mut SceneRegion) {
        out.shapes.clear();
        out.shapes.extend(self.shapes.iter().filter(|(_, b)| overlaps(b, bounds)));
        out.water_level = self.water_level;
        out.speckle = self.speckle;
    }

    /// [`Scene::echo`] at a point inside the region.
    #[inline]
    pub fn echo(&self, p: Vec3) -> f32 {
        let h = cell_hash(floor_i64(p.x * 2.0), floor_i64(p.y * 2.0), floor_i64(p.z * 2.0));
        let mut v = self.water_level;
        // Skipping a shape that cannot hold `p` leaves the maximum as it is.
        for (s, b) in &self.shapes {
            if may_contain(b, p) {
                v = s.brighten(p, v);
            }
        }
        (v.min(255.0) * self.speckle[h & 0xffff]).min(255.0)
    }
}

impl Scene {
    /// The doll, centred at `centre` (about 17 cm along z).
    pub fn doll(centre: Vec3) -> Self {
        let e = |dx: f64, dy: f64, dz: f64, rx: f64, ry: f64, rz: f64, level: f32| Shape::Ellipsoid {
            centre: centre + Vec3::new(dx, dy, dz),
            radii: Vec3::new(rx, ry, rz),
            level,
        };
        let wire = |a: Vec3, b: Vec3| Shape::Capsule { a: centre + a, b: centre + b, radius: 4.0, level: 140.0 };
        Scene {
            shapes: vec![
                e(0.0, 0.0, 55.0, 22.0, 20.0, 24.0, 120.0),
                e(0.0, 0.0, 5.0, 30.0, 20.0, 38.0, 100.0),
                wire(Vec3::new(-30.0, 0.0, 35.0), Vec3::new(-45.0, 0.0, -10.0)),
                wire(Vec3::new(30.0, 0.0, 35.0), Vec3::new(45.0, 0.0, -10.0)),
                e(-14.0, 0.0, -55.0, 10.0, 10.0, 30.0, 110.0),
                e(14.0, 0.0, -55.0, 10.0, 10.0, 30.0, 110.0),
                e(0.0, -6.0, 8.0, 12.0, 8.0, 14.0, 170.0),
            ],
            water_level: 8.0,
        }
    }

    /// A wire-and-bead calibration phantom: three parallel wires 10 mm apart along y and a
    /// row of beads, centred at `centre`.
    pub fn wires(centre: Vec3) -> Self {
        let mut shapes = Vec::new();
        for k in -1..=1 {
            let x = k as f64 * 10.0;
            shapes.push(Shape::Capsule {
                a: centre + Vec3::new(x, -60.0, -20.0),
                b: centre + Vec3::new(x, 60.0, -20.0),
                radius: 0.4,
                level: 240.0,
            });
        }
        for k in -4..=4 {
            let c = centre + Vec3::new(0.0, k as f64 * 12.0, -40.0);
            shapes.push(Shape::Capsule { a: c, b: c, radius: 1.0, level: 250.0 });
        }
        Scene { shapes, water_level: 4.0 }
    }

    /// The scene with only the shapes that may reach into `bounds` (the rest cannot
    /// contain any point there, so echoes inside `bounds` are unchanged).
    pub fn within(&self, bounds: &geom::Aabb) -> Scene {
        Scene {
            shapes: self.shapes.iter().copied().filter(|s| overlaps(&s.padded_bounds(), bounds)).collect(),
            water_level: self.water_level,
        }
    }

    /// [`Scene::within`] with each shape's padded bounds kept, for sampling many echoes.
    pub fn region(&self, bounds: &geom::Aabb) -> SceneRegion {
        SceneRegion {
            shapes: self.shapes.iter().map(|s| (*s, s.padded_bounds())).filter(|(_, b)| overlaps(b, bounds)).collect(),
            water_level: self.water_level,
            speckle: speckle_table(),
        }
    }

    /// Echo level at `p` without speckle: the brightest shape containing it (ellipsoids
    /// brighter in a 10% shell), water elsewhere. The ground truth.
    pub fn reflectivity(&self, p: Vec3) -> f32 {
        let mut v = self.water_level;
        // Skipping a shape that cannot hold `p` leaves the maximum as it is.
        for s in self.shapes.iter().filter(|s| may_contain(&s.padded_bounds(), p)) {
            v = s.brighten(p, v);
        }
        v.min(255.0)
    }

    /// Speckled echo at `p`: the reflectivity times a speckle pattern fixed in space
    /// (Rayleigh distributed with mean 1, one cell per 0.5 mm).
    pub fn echo(&self, p: Vec3) -> f32 {
        let h = cell_hash(floor_i64(p.x * 2.0), floor_i64(p.y * 2.0), floor_i64(p.z * 2.0));
        (self.reflectivity(p) * speckle_table()[h]).min(255.0)
    }

    /// The scene sampled on a grid (speckled), for benchmarks.
    pub fn volume(&self, dims: [usize; 3], origin: Vec3, spacing: Vec3) -> Vec<u8> {
        let mut out = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = origin + Vec3::new(i as f64 * spacing.x, j as f64 * spacing.y, k as f64 * spacing.z);
                    out.push(self.echo(p) as u8);
                }
            }
        }
        out
    }

    /// A planar slice image: pixel (i, j) at `reference_from_image * (i, j, 0)`.
    pub fn slice(&self, reference_from_image: &Mat4, width: usize, height: usize) -> Vec<u8> {
        let mut out = Vec::with_capacity(width * height);
        for j in 0..height {
            for i in 0..width {
                out.push(self.echo(reference_from_image.transform_point(Vec3::new(i as f64, j as f64, 0.0))) as u8);
            }
        }
        out
    }
}

/// W1's sweep (the paper's Table 1): `n` slices `gap_mm` apart along y across a 200 mm
/// box, each `size` x `size` pixels of 200/size mm, standing in the x-z plane, with a slight
/// wobble in angle as a hand gives.
pub fn w1_poses(n: usize, gap_mm: f64, size: usize) -> Vec<Mat4> {
    let pitch = 200.0 / size as f64;
    (0..n)
        .map(|s| {
            let y = 12.5 + s as f64 * gap_mm;
            let tilt = 0.03 * ((s as f64) * 0.7).sin();
            let x_axis = Vec3::new(1.0, tilt, 0.0).normalized() * pitch;
            let y_axis = Vec3::new(0.0, -0.02, -1.0).normalized() * pitch;
            let n = x_axis.cross(y_axis).normalized() * pitch;
            Mat4::from_axes(x_axis, y_axis, n, Vec3::new(0.0, y, 200.0))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_have_structure_and_mean_one_speckle() {
        let d = Scene::doll(Vec3::new(100.0, 100.0, 100.0));
        assert_eq!(d.reflectivity(Vec3::new(100.0, 100.0, 155.0)), 120.0, "head");
        assert_eq!(d.reflectivity(Vec3::new(0.0, 0.0, 0.0)), 8.0, "water");
        let w = Scene::wires(Vec3::ZERO);
        assert_eq!(w.reflectivity(Vec3::new(10.0, 30.0, -20.0)), 240.0, "on a wire");
        let mut sum = 0.0;
        let n = 20000;
        for i in 0..n {
            // Inside the torso (level 100), clear of the organ.
            sum += d.echo(Vec3::new(95.0 + (i % 100) as f64 * 0.1, 95.0 + (i / 100) as f64 * 0.05, 80.0)) as f64;
        }
        let mean = sum / n as f64;
        assert!((mean - 100.0).abs() < 6.0, "speckle mean {mean} vs level 100");
    }
    /// The echo as first written (a `ln` per echo, every shape tested): the table, the
    /// inline floor and the bounding-box skip must give the same bits everywhere,
    /// including on shape boundaries and speckle-cell edges.
    fn echo_reference(scene: &Scene, p: Vec3) -> f32 {
        let u = (cell_hash((p.x * 2.0).floor() as i64, (p.y * 2.0).floor() as i64, (p.z * 2.0).floor() as i64) as f32
            / 65535.0)
            .max(1e-4);
        let speckle = (2.0 / std::f32::consts::PI).sqrt() * (-2.0 * u.ln()).sqrt();
        let mut v = scene.water_level;
        for s in &scene.shapes {
            match *s {
                Shape::Ellipsoid { centre, radii, level } => {
                    let d = p - centre;
                    let r = ((d.x / radii.x).powi(2) + (d.y / radii.y).powi(2) + (d.z / radii.z).powi(2)).sqrt();
                    if r <= 1.0 {
                        v = v.max(level + if r > 0.9 { 80.0 } else { 0.0 });
                    }
                }
                Shape::Capsule { a, b, radius, level } => {
                    let ab = b - a;
                    let t = if ab.dot(ab) > 0.0 { ((p - a).dot(ab) / ab.dot(ab)).clamp(0.0, 1.0) } else { 0.0 };
                    if (p - (a + ab * t)).length() <= radius {
                        v = v.max(level);
                    }
                }
            }
        }
        (v.min(255.0) * speckle).min(255.0)
    }

    #[test]
    fn fast_echo_is_bit_identical_to_the_reference() {
        let scenes =
            [crate::scanner::live_scene(), Scene::doll(Vec3::new(100.0, 100.0, 100.0)), Scene::wires(Vec3::ZERO)];
        let mut state = 0x9e3779b97f4a7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for scene in &scenes {
            // Points on and just beside every shape's extremes (where the skip decides),
            // on half-millimetre cell edges, and at random.
            let mut points = Vec::new();
            for s in &scene.shapes {
                let (c, r) = match *s {
                    Shape::Ellipsoid { centre, radii, .. } => (centre, radii),
                    Shape::Capsule { a, radius, .. } => (a, Vec3::new(radius, radius, radius)),
                };
                for k in 0..3 {
                    for sign in [-1.0, 1.0] {
                        for eps in [0.0, 1e-12, -1e-12, 1e-7, -1e-7] {
                            let mut d = [0.0; 3];
                            d[k] = sign * (r.get(k) + eps);
                            points.push(c + Vec3::new(d[0], d[1], d[2]));
                        }
                    }
                }
            }
            for _ in 0..200_000 {
                points.push(Vec3::new(next() * 400.0 - 50.0, next() * 300.0 - 50.0, next() * 300.0 - 50.0));
            }
            for i in -40..40 {
                let x = i as f64 * 0.5;
                points.push(Vec3::new(x, -x, x + 0.25));
                points.push(Vec3::new(x - 1e-13, x + 1e-13, -x));
            }
            let everywhere = Vec3::new(1e9, 1e9, 1e9);
            let whole = scene.region(&geom::Aabb { min: -everywhere, max: everywhere });
            let mut cut = whole.clone();
            let margin = Vec3::new(1e-9, 1e-9, 1e-9);
            for p in points {
                let reference = echo_reference(scene, p).to_bits();
                assert_eq!(scene.echo(p).to_bits(), reference, "echo at {p:?}");
                assert_eq!(whole.echo(p).to_bits(), reference, "region echo at {p:?}");
                // A region cut to a hair around the point: only the shapes that may hold it.
                whole.cut_into(&geom::Aabb { min: p - margin, max: p + margin }, &mut cut);
                assert_eq!(cut.echo(p).to_bits(), reference, "cut region echo at {p:?}");
            }
        }
    }
}
