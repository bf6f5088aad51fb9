//! 4x4 homogeneous matrices in f64 and 3-vectors.
//!
//! Products and inverses follow `vtkMatrix4x4` term for term (row-major, left-to-right
//! sums, inverse = adjoint / determinant, no fused multiply-add) because PLUS's reference
//! volumes were computed that way; see `shared/notes/plus-reconstruction.md` section 1.

use std::ops::{Add, Mul, Neg, Sub};

/// A 3-vector in millimetres (or voxel units where a name says so).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Vec3 {
    /// x component.
    pub x: f64,
    /// y component.
    pub y: f64,
    /// z component.
    pub z: f64,
}

impl Vec3 {
    /// The zero vector.
    pub const ZERO: Vec3 = Vec3 { x: 0.0, y: 0.0, z: 0.0 };

    /// Builds a vector from components.
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }
    /// Components as an array.
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
    /// Vector from an array.
    pub fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }
    /// Dot product.
    pub fn dot(self, o: Vec3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    /// Cross product.
    pub fn cross(self, o: Vec3) -> Vec3 {
        Vec3::new(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)
    }
    /// Euclidean length.
    pub fn length(self) -> f64 {
        self.dot(self).sqrt()
    }
    /// Unit vector in the same direction (zero stays zero).
    pub fn normalized(self) -> Vec3 {
        let l = self.length();
        if l > 0.0 {
            self * (1.0 / l)
        } else {
            self
        }
    }
    /// Component-wise minimum.
    pub fn min(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x.min(o.x), self.y.min(o.y), self.z.min(o.z))
    }
    /// Component-wise maximum.
    pub fn max(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x.max(o.x), self.y.max(o.y), self.z.max(o.z))
    }
    /// True when every component is finite.
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
    /// Component `i` (0 = x, 1 = y, 2 = z).
    pub fn get(self, i: usize) -> f64 {
        self.to_array()[i]
    }
}

impl Add for Vec3 {
    type Output = Vec3;
    fn add(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for Vec3 {
    type Output = Vec3;
    fn sub(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Neg for Vec3 {
    type Output = Vec3;
    fn neg(self) -> Vec3 {
        Vec3::new(-self.x, -self.y, -self.z)
    }
}
impl Mul<f64> for Vec3 {
    type Output = Vec3;
    fn mul(self, s: f64) -> Vec3 {
        Vec3::new(self.x * s, self.y * s, self.z * s)
    }
}

/// Why a matrix is not usable as a pose.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum PoseError {
    /// Some element is NaN or infinite.
    #[error("pose has a non-finite element at row {row}, column {col}")]
    NonFinite {
        /// Row of the element.
        row: usize,
        /// Column of the element.
        col: usize,
    },
    /// The last row is not (0, 0, 0, 1).
    #[error("pose is not affine: last row is {0:?}")]
    NotAffine([f64; 4]),
    /// The linear part is singular.
    #[error("pose is singular (determinant {0})")]
    Singular(f64),
    /// The linear part is not a rotation (after removing a uniform scale when allowed).
    #[error("pose is not rigid: |R^T R - s^2 I| = {deviation:.3e} exceeds {tolerance:.1e}")]
    NotRigid {
        /// Largest deviation from orthogonality found.
        deviation: f64,
        /// The tolerance it was tested against.
        tolerance: f64,
    },
}

/// A 4x4 homogeneous matrix, row-major: `m[row][col]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Mat4 {
    /// Elements, `m[row][col]`.
    pub m: [[f64; 4]; 4],
}

impl Default for Mat4 {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Mat4 {
    /// The identity.
    pub const IDENTITY: Mat4 =
        Mat4 { m: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]] };

    /// From 16 row-major values (the order of PLUS and MetaImage text).
    pub fn from_row_major(v: [f64; 16]) -> Self {
        let mut m = [[0.0; 4]; 4];
        for (i, row) in m.iter_mut().enumerate() {
            row.copy_from_slice(&v[i * 4..i * 4 + 4]);
        }
        Self { m }
    }

    /// 16 row-major values.
    pub fn to_row_major(&self) -> [f64; 16] {
        let mut v = [0.0; 16];
        for i in 0..4 {
            v[i * 4..i * 4 + 4].copy_from_slice(&self.m[i]);
        }
        v
    }

    /// A translation.
    pub fn translation(t: Vec3) -> Self {
        let mut r = Self::IDENTITY;
        r.m[0][3] = t.x;
        r.m[1][3] = t.y;
        r.m[2][3] = t.z;
        r
    }

    /// A non-uniform scale.
    pub fn scale(s: Vec3) -> Self {
        let mut r = Self::IDENTITY;
        r.m[0][0] = s.x;
        r.m[1][1] = s.y;
        r.m[2][2] = s.z;
        r
    }

    /// A rotation of `angle_rad` about the unit `axis` (right-handed).
    pub fn rotation(axis: Vec3, angle_rad: f64) -> Self {
        let a = axis.normalized();
        let (s, c) = angle_rad.sin_cos();
        let t = 1.0 - c;
        let mut r = Self::IDENTITY;
        r.m[0][0] = t * a.x * a.x + c;
        r.m[0][1] = t * a.x * a.y - s * a.z;
        r.m[0][2] = t * a.x * a.z + s * a.y;
        r.m[1][0] = t * a.x * a.y + s * a.z;
        r.m[1][1] = t * a.y * a.y + c;
        r.m[1][2] = t * a.y * a.z - s * a.x;
        r.m[2][0] = t * a.x * a.z - s * a.y;
        r.m[2][1] = t * a.y * a.z + s * a.x;
        r.m[2][2] = t * a.z * a.z + c;
        r
    }

    /// Builds a matrix whose columns 0..3 are `x`, `y`, `z` and column 3 is `t`.
    pub fn from_axes(x: Vec3, y: Vec3, z: Vec3, t: Vec3) -> Self {
        Self { m: [[x.x, y.x, z.x, t.x], [x.y, y.y, z.y, t.y], [x.z, y.z, z.z, t.z], [0.0, 0.0, 0.0, 1.0]] }
    }

    /// Column `c` (0..3) as a vector (the image of a basis vector, or the translation).
    pub fn column(&self, c: usize) -> Vec3 {
        Vec3::new(self.m[0][c], self.m[1][c], self.m[2][c])
    }

    /// `self * rhs`, as `vtkMatrix4x4::Multiply4x4`: c_ik = a_i0 b_0k + a_i1 b_1k + a_i2 b_2k + a_i3 b_3k.
    pub fn mul_mat(&self, rhs: &Mat4) -> Mat4 {
        let a = &self.m;
        let b = &rhs.m;
        let mut c = [[0.0; 4]; 4];
        for (i, row) in c.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = a[i][0] * b[0][k] + a[i][1] * b[1][k] + a[i][2] * b[2][k] + a[i][3] * b[3][k];
            }
        }
        Mat4 { m: c }
    }

    /// Transforms a point (w = 1), as `vtkMatrix4x4::MultiplyPoint` (w assumed to stay 1).
    pub fn transform_point(&self, p: Vec3) -> Vec3 {
        let m = &self.m;
        Vec3::new(
            m[0][0] * p.x + m[0][1] * p.y + m[0][2] * p.z + m[0][3],
            m[1][0] * p.x + m[1][1] * p.y + m[1][2] * p.z + m[1][3],
            m[2][0] * p.x + m[2][1] * p.y + m[2][2] * p.z + m[2][3],
        )
    }

    /// Transforms a direction (w = 0).
    pub fn transform_vector(&self, v: Vec3) -> Vec3 {
        let m = &self.m;
        Vec3::new(
            m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z,
            m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
            m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z,
        )
    }

    /// Determinant, by cofactor expansion along the first column as VTK does.
    pub fn determinant(&self) -> f64 {
        let e = &self.m;
        let (a1, b1, c1, d1) = (e[0][0], e[0][1], e[0][2], e[0][3]);
        let (a2, b2, c2, d2) = (e[1][0], e[1][1], e[1][2], e[1][3]);
        let (a3, b3, c3, d3) = (e[2][0], e[2][1], e[2][2], e[2][3]);
        let (a4, b4, c4, d4) = (e[3][0], e[3][1], e[3][2], e[3][3]);
        a1 * det3(b2, b3, b4, c2, c3, c4, d2, d3, d4) - b1 * det3(a2, a3, a4, c2, c3, c4, d2, d3, d4)
            + c1 * det3(a2, a3, a4, b2, b3, b4, d2, d3, d4)
            - d1 * det3(a2, a3, a4, b2, b3, b4, c2, c3, c4)
    }

    /// Inverse = adjoint / determinant (`vtkMatrix4x4::Invert`); `None` when singular.
    pub fn inverse(&self) -> Option<Mat4> {
        let det = self.determinant();
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let adj = self.adjoint();
        let mut out = adj;
        for row in out.m.iter_mut() {
            for v in row.iter_mut() {
                *v /= det;
            }
        }
        Some(out)
    }

    /// The adjoint (transposed cofactor matrix), as `vtkMatrix4x4::Adjoint`.
    pub fn adjoint(&self) -> Mat4 {
        let e = &self.m;
        let (a1, b1, c1, d1) = (e[0][0], e[0][1], e[0][2], e[0][3]);
        let (a2, b2, c2, d2) = (e[1][0], e[1][1], e[1][2], e[1][3]);
        let (a3, b3, c3, d3) = (e[2][0], e[2][1], e[2][2], e[2][3]);
        let (a4, b4, c4, d4) = (e[3][0], e[3][1], e[3][2], e[3][3]);
        let mut o = [[0.0; 4]; 4];
        o[0][0] = det3(b2, b3, b4, c2, c3, c4, d2, d3, d4);
        o[1][0] = -det3(a2, a3, a4, c2, c3, c4, d2, d3, d4);
        o[2][0] = det3(a2, a3, a4, b2, b3, b4, d2, d3, d4);
        o[3][0] = -det3(a2, a3, a4, b2, b3, b4, c2, c3, c4);
        o[0][1] = -det3(b1, b3, b4, c1, c3, c4, d1, d3, d4);
        o[1][1] = det3(a1, a3, a4, c1, c3, c4, d1, d3, d4);
        o[2][1] = -det3(a1, a3, a4, b1, b3, b4, d1, d3, d4);
        o[3][1] = det3(a1, a3, a4, b1, b3, b4, c1, c3, c4);
        o[0][2] = det3(b1, b2, b4, c1, c2, c4, d1, d2, d4);
        o[1][2] = -det3(a1, a2, a4, c1, c2, c4, d1, d2, d4);
        o[2][2] = det3(a1, a2, a4, b1, b2, b4, d1, d2, d4);
        o[3][2] = -det3(a1, a2, a4, b1, b2, b4, c1, c2, c4);
        o[0][3] = -det3(b1, b2, b3, c1, c2, c3, d1, d2, d3);
        o[1][3] = det3(a1, a2, a3, c1, c2, c3, d1, d2, d3);
        o[2][3] = -det3(a1, a2, a3, b1, b2, b3, d1, d2, d3);
        o[3][3] = det3(a1, a2, a3, b1, b2, b3, c1, c2, c3);
        Mat4 { m: o }
    }

    /// Checks that the matrix is finite, affine (last row (0, 0, 0, 1) within 1e-9) and
    /// non-singular.
    pub fn check_affine(&self) -> Result<(), PoseError> {
        for (row, r) in self.m.iter().enumerate() {
            for (col, v) in r.iter().enumerate() {
                if !v.is_finite() {
                    return Err(PoseError::NonFinite { row, col });
                }
            }
        }
        // An inverse computed as adjoint / determinant (as VTK does) leaves the last row a
        // few ulps away from (0, 0, 0, 1); that is still affine.
        let last = self.m[3];
        let ideal = [0.0, 0.0, 0.0, 1.0];
        if last.iter().zip(ideal).any(|(a, b)| (a - b).abs() > 1e-9) {
            return Err(PoseError::NotAffine(last));
        }
        let det = self.determinant();
        if det.abs() < 1e-300 {
            return Err(PoseError::Singular(det));
        }
        Ok(())
    }

    /// Checks that the matrix is a rigid motion, `R^T R = I` within `tolerance` (for a
    /// tracker pose: 1e-3 absorbs the 6 significant digits PLUS files are written with).
    pub fn check_rigid(&self, tolerance: f64) -> Result<(), PoseError> {
        self.check_affine()?;
        let deviation = self.orthogonality_deviation(1.0);
        if deviation > tolerance || self.determinant() < 0.0 {
            return Err(PoseError::NotRigid { deviation, tolerance });
        }
        Ok(())
    }

    /// Checks a similarity (rotation times a per-axis scale, e.g. an ImageToProbe
    /// calibration with mm/pixel scaling): the columns must be mutually orthogonal within
    /// `tolerance` relative to their lengths.
    pub fn check_orthogonal_axes(&self, tolerance: f64) -> Result<(), PoseError> {
        self.check_affine()?;
        let cols = [self.column(0), self.column(1), self.column(2)];
        let mut deviation: f64 = 0.0;
        for i in 0..3 {
            for j in (i + 1)..3 {
                let d = cols[i].normalized().dot(cols[j].normalized()).abs();
                deviation = deviation.max(d);
            }
        }
        if deviation > tolerance {
            return Err(PoseError::NotRigid { deviation, tolerance });
        }
        Ok(())
    }

    fn orthogonality_deviation(&self, scale2: f64) -> f64 {
        let cols = [self.column(0), self.column(1), self.column(2)];
        let mut dev: f64 = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                let target = if i == j { scale2 } else { 0.0 };
                dev = dev.max((cols[i].dot(cols[j]) - target).abs());
            }
        }
        dev
    }
}

impl Mul for Mat4 {
    type Output = Mat4;
    fn mul(self, rhs: Mat4) -> Mat4 {
        self.mul_mat(&rhs)
    }
}

/// `vtkDeterminant3x3` with its argument order: the matrix
/// `[[a1, b1, c1], [a2, b2, c2], [a3, b3, c3]]`.
#[allow(clippy::too_many_arguments)]
fn det3(a1: f64, a2: f64, a3: f64, b1: f64, b2: f64, b3: f64, c1: f64, c2: f64, c3: f64) -> f64 {
    a1 * b2 * c3 - a1 * b3 * c2 - a2 * b1 * c3 + a2 * b3 * c1 + a3 * b1 * c2 - a3 * b2 * c1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Mat4, b: &Mat4, tol: f64) -> bool {
        a.to_row_major().iter().zip(b.to_row_major()).all(|(x, y)| (x - y).abs() <= tol)
    }

    #[test]
    fn inverse_of_rigid_is_inverse() {
        let m = Mat4::translation(Vec3::new(10.0, -3.0, 2.5)) * Mat4::rotation(Vec3::new(1.0, 2.0, 3.0), 0.7);
        let inv = m.inverse().expect("invertible");
        assert!(close(&(m * inv), &Mat4::IDENTITY, 1e-12));
        assert!(close(&(inv * m), &Mat4::IDENTITY, 1e-12));
        m.check_rigid(1e-9).expect("rigid");
    }

    #[test]
    fn singular_has_no_inverse() {
        let m = Mat4::scale(Vec3::new(1.0, 0.0, 1.0));
        assert!(m.inverse().is_none());
        assert!(matches!(m.check_affine(), Err(PoseError::Singular(_))));
    }

    #[test]
    fn nan_and_shear_rejected() {
        let mut m = Mat4::IDENTITY;
        m.m[1][2] = f64::NAN;
        assert_eq!(m.check_rigid(1e-3), Err(PoseError::NonFinite { row: 1, col: 2 }));
        let mut s = Mat4::IDENTITY;
        s.m[0][1] = 0.5;
        assert!(matches!(s.check_rigid(1e-3), Err(PoseError::NotRigid { .. })));
        let mirror = Mat4::scale(Vec3::new(-1.0, 1.0, 1.0));
        assert!(mirror.check_rigid(1e-3).is_err());
    }
}
