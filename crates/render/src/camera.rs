//! The camera: eye, target, up in the reference frame (mm), perspective (vertical field
//! of view) or orthographic; one ray per pixel through the pixel centre, row 0 at the top.

use geom::{Aabb, Vec3};

/// Projection.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Projection {
    /// Perspective with a vertical view angle.
    Perspective {
        /// Vertical field of view, degrees.
        fov_deg: f64,
    },
    /// Orthographic with a view height.
    Orthographic {
        /// Height of the view, mm.
        height_mm: f64,
    },
}

/// A camera and its image size.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    /// Eye position, mm.
    pub eye: Vec3,
    /// Looked-at point, mm.
    pub target: Vec3,
    /// Up hint.
    pub up: Vec3,
    /// Projection.
    pub projection: Projection,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
}

/// A ray: `origin + t * dir`, `dir` unit length, t in mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Start.
    pub origin: Vec3,
    /// Unit direction.
    pub dir: Vec3,
}

impl Ray {
    /// The point at `t` mm.
    #[inline]
    pub fn at(&self, t: f64) -> Vec3 {
        self.origin + self.dir * t
    }
}

/// Makes a camera's pixel rays and projects points (see [`Camera::rays`]).
#[derive(Clone, Copy, Debug)]
pub struct RayMaker {
    eye: Vec3,
    f: Vec3,
    r: Vec3,
    u: Vec3,
    w: f64,
    h: f64,
    /// tan(fov / 2) for perspective, half the view height for orthographic.
    scale: f64,
    perspective: bool,
}

impl RayMaker {
    /// The ray through the centre of pixel (px, py), row 0 at the top.
    #[inline]
    pub fn ray(&self, px: usize, py: usize) -> Ray {
        let (w, h) = (self.w, self.h);
        let sx = (px as f64 + 0.5) / w * 2.0 - 1.0;
        let sy = 1.0 - (py as f64 + 0.5) / h * 2.0;
        let aspect = w / h;
        let (f, r, u, t) = (self.f, self.r, self.u, self.scale);
        if self.perspective {
            Ray { origin: self.eye, dir: (f + r * (sx * t * aspect) + u * (sy * t)).normalized() }
        } else {
            Ray { origin: self.eye + r * (sx * t * aspect) + u * (sy * t), dir: f }
        }
    }

    /// Continuous pixel coordinates of `p` (as [`Camera::project`]), `None` behind the eye.
    #[inline]
    pub fn project(&self, p: Vec3) -> Option<(f64, f64)> {
        let (w, h) = (self.w, self.h);
        let aspect = w / h;
        let d = p - self.eye;
        let (sx, sy) = if self.perspective {
            let z = d.dot(self.f);
            if z <= 1e-9 {
                return None;
            }
            let t = self.scale;
            (d.dot(self.r) / (z * t * aspect), d.dot(self.u) / (z * t))
        } else {
            let half = self.scale;
            (d.dot(self.r) / (half * aspect), d.dot(self.u) / half)
        };
        Some(((sx + 1.0) * 0.5 * w, (1.0 - sy) * 0.5 * h))
    }
}

impl Camera {
    /// A perspective camera (30 degrees vertical) that frames the whole `bounds`, looking
    /// at its centre from the -y side and a little above.
    pub fn framing(bounds: &Aabb, width: usize, height: usize) -> Camera {
        let fov_deg: f64 = 30.0;
        let centre = (bounds.min + bounds.max) * 0.5;
        let radius = ((bounds.max - bounds.min) * 0.5).length().max(1e-3);
        let aspect = width as f64 / height.max(1) as f64;
        let half = (fov_deg.to_radians() * 0.5).tan() * aspect.min(1.0);
        let distance = radius / half.atan().sin();
        let dir = Vec3::new(0.35, -1.0, 0.45).normalized();
        let mut cam = Camera {
            eye: centre + dir * distance,
            target: centre,
            up: Vec3::new(0.0, 0.0, 1.0),
            projection: Projection::Perspective { fov_deg },
            width,
            height,
        };
        // The bounding sphere always fits; move in until the box's corners just fit (with a
        // 4% border), so the volume fills the view.
        let fits = |c: &Camera| {
            (0..8).all(|i| {
                let p = Vec3::new(
                    if i & 1 == 0 { bounds.min.x } else { bounds.max.x },
                    if i & 2 == 0 { bounds.min.y } else { bounds.max.y },
                    if i & 4 == 0 { bounds.min.z } else { bounds.max.z },
                );
                let (w, h) = (c.width as f64, c.height as f64);
                c.project(p).is_some_and(|(x, y)| x >= 0.04 * w && x <= 0.96 * w && y >= 0.04 * h && y <= 0.96 * h)
            })
        };
        let (mut lo, mut hi) = (0.2 * distance, distance);
        cam.eye = centre + dir * hi;
        if fits(&cam) {
            for _ in 0..30 {
                let mid = 0.5 * (lo + hi);
                cam.eye = centre + dir * mid;
                if fits(&cam) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
        }
        cam.eye = centre + dir * hi;
        cam
    }

    /// (forward, right, up), orthonormal.
    pub fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let f = (self.target - self.eye).normalized();
        let mut r = f.cross(self.up);
        if r.length() < 1e-9 {
            r = f.cross(Vec3::new(1.0, 0.0, 0.0));
            if r.length() < 1e-9 {
                r = f.cross(Vec3::new(0.0, 1.0, 0.0));
            }
        }
        let r = r.normalized();
        (f, r, r.cross(f))
    }

    /// The ray through the centre of pixel (px, py), row 0 at the top.
    pub fn ray(&self, px: usize, py: usize) -> Ray {
        self.rays().ray(px, py)
    }

    /// The camera's basis and projection constants, made once for many rays (the rays it
    /// makes equal [`Camera::ray`]'s bit for bit).
    pub fn rays(&self) -> RayMaker {
        let (f, r, u) = self.basis();
        let (w, h) = (self.width as f64, self.height as f64);
        let scale = match self.projection {
            Projection::Perspective { fov_deg } => (fov_deg.to_radians() * 0.5).tan(),
            Projection::Orthographic { height_mm } => height_mm * 0.5,
        };
        RayMaker {
            eye: self.eye,
            f,
            r,
            u,
            w,
            h,
            scale,
            perspective: matches!(self.projection, Projection::Perspective { .. }),
        }
    }

    /// Continuous pixel coordinates (x right, y down; pixel centres at +0.5) of a point in
    /// front of the camera, or `None` behind it.
    pub fn project(&self, p: Vec3) -> Option<(f64, f64)> {
        self.rays().project(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_ray() {
        let b = Aabb { min: Vec3::ZERO, max: Vec3::new(50.0, 40.0, 30.0) };
        for proj in [Projection::Perspective { fov_deg: 30.0 }, Projection::Orthographic { height_mm: 80.0 }] {
            let mut c = Camera::framing(&b, 64, 48);
            c.projection = proj;
            for (px, py) in [(0, 0), (63, 47), (10, 30)] {
                let ray = c.ray(px, py);
                let (x, y) = c.project(ray.at(100.0)).expect("in front");
                assert!((x - (px as f64 + 0.5)).abs() < 1e-9 && (y - (py as f64 + 0.5)).abs() < 1e-9, "{proj:?}");
            }
        }
    }

    #[test]
    fn framing_sees_every_corner() {
        let b = Aabb { min: Vec3::new(-10.0, 5.0, 0.0), max: Vec3::new(60.0, 40.0, 90.0) };
        let c = Camera::framing(&b, 100, 80);
        for i in 0..8 {
            let p = Vec3::new(
                if i & 1 == 0 { b.min.x } else { b.max.x },
                if i & 2 == 0 { b.min.y } else { b.max.y },
                if i & 4 == 0 { b.min.z } else { b.max.z },
            );
            let (x, y) = c.project(p).expect("front");
            assert!((0.0..=100.0).contains(&x) && (0.0..=80.0).contains(&y), "{p:?} -> {x},{y}");
        }
    }
}
