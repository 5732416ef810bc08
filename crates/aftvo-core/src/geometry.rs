//! SE(3) and SO(3) on nalgebra: poses, relative poses, exp/log, the 6-DoF vector, quaternion
//! conventions and interpolation.
//!
//! A [`Pose`] keeps its rotation matrix exactly as it was read or computed (it is *not*
//! re-orthonormalised), and inverts with the transpose. That is what evo does, and it is why
//! aftvo's metrics agree with evo's to the last digits even on files such as KITTI's whose
//! rotations are rounded to six digits. Readers validate that the matrix is a rotation within
//! [`ORTHONORMAL_TOLERANCE`].

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3, Vector6};

/// Largest accepted element of `|R·Rᵀ − I|` for a rotation read from a file.
pub const ORTHONORMAL_TOLERANCE: f64 = 5e-3;

/// Largest accepted deviation of a quaternion's norm from 1 in a file.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-2;

/// A rigid-body transform `T = [R t; 0 1]`, e.g. `T_world_body` or a relative pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation matrix (kept as given; see the module doc).
    pub rotation: Matrix3<f64>,
    /// Translation in metres.
    pub translation: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Self {
        Pose {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// A pose from a rotation matrix and a translation, without any check.
    pub fn new(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Pose {
            rotation,
            translation,
        }
    }

    /// A pose from a rotation and a translation (exactly orthonormal).
    pub fn from_rotation(rotation: &Rotation3<f64>, translation: Vector3<f64>) -> Self {
        Pose::new(*rotation.matrix(), translation)
    }

    /// A pose from a quaternion `w, x, y, z` (normalised, as evo does) and a translation.
    pub fn from_quaternion_wxyz(q_wxyz: [f64; 4], translation: Vector3<f64>) -> Self {
        Pose::new(quaternion_wxyz_to_matrix(q_wxyz), translation)
    }

    /// A pose from the project's 6-DoF vector `[tx, ty, tz, rx, ry, rz]` (rotation vector).
    pub fn from_vec6(v: &Vector6<f64>) -> Self {
        let rv = Vector3::new(v[3], v[4], v[5]);
        Pose::new(so3_exp(&rv), Vector3::new(v[0], v[1], v[2]))
    }

    /// The project's 6-DoF vector `[tx, ty, tz, rx, ry, rz]` of this (relative) pose.
    pub fn to_vec6(&self) -> Vector6<f64> {
        let r = so3_log(&self.rotation);
        Vector6::new(
            self.translation.x,
            self.translation.y,
            self.translation.z,
            r.x,
            r.y,
            r.z,
        )
    }

    /// The homogeneous 4×4 matrix.
    pub fn matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// `self · other`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::new(
            self.rotation * other.rotation,
            self.rotation * other.translation + self.translation,
        )
    }

    /// The inverse, using `Rᵀ` (exact for rotations; evo's convention for near-rotations).
    pub fn inverse(&self) -> Pose {
        let rt = self.rotation.transpose();
        Pose::new(rt, -(rt * self.translation))
    }

    /// The relative pose from `self` to `other`: `self⁻¹ · other`.
    pub fn relative_to(&self, other: &Pose) -> Pose {
        self.inverse().compose(other)
    }

    /// The conjugation `self · m · self⁻¹`: a motion `m` expressed in the frame whose pose is
    /// `self`, re-expressed in the parent frame. With `self = T_body_cam` it moves a camera's
    /// relative motion between two frames into the body frame; [`adjoint`] is its Jacobian.
    pub fn conjugate(&self, m: &Pose) -> Pose {
        self.compose(m).compose(&self.inverse())
    }

    /// The rotation as a unit quaternion (projected onto SO(3) first).
    pub fn unit_quaternion(&self) -> UnitQuaternion<f64> {
        let [w, x, y, z] = matrix_to_quaternion_wxyz(&self.rotation);
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, x, y, z))
    }

    /// Rotation angle of this pose in radians, computed exactly as evo does
    /// (scipy's `Rotation.from_matrix(R).as_rotvec()` norm).
    pub fn angle(&self) -> f64 {
        rotation_angle(&self.rotation)
    }

    /// Interpolates between `self` (s = 0) and `other` (s = 1): linear in translation,
    /// slerp in rotation.
    pub fn interpolate(&self, other: &Pose, s: f64) -> Pose {
        if s == 0.0 {
            return *self;
        }
        if s == 1.0 {
            return *other;
        }
        let qa = self.unit_quaternion();
        let qb = other.unit_quaternion();
        // nalgebra's slerp loses the unit norm for nearly equal rotations (a stopped vehicle):
        // renormalise so the interpolated matrix stays orthonormal to machine precision.
        let q = UnitQuaternion::new_normalize(*qa.slerp(&qb, s).quaternion());
        Pose::new(
            *q.to_rotation_matrix().matrix(),
            self.translation + (other.translation - self.translation) * s,
        )
    }

    /// Largest element of `|R·Rᵀ − I|`.
    pub fn orthonormality_error(&self) -> f64 {
        orthonormality_error(&self.rotation)
    }
}

/// Largest element of `|R·Rᵀ − I|`.
pub fn orthonormality_error(r: &Matrix3<f64>) -> f64 {
    (r * r.transpose() - Matrix3::identity()).abs().max()
}

/// The skew-symmetric matrix of `v`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// SO(3) exponential map: rotation vector (axis × angle, rad) → rotation matrix.
pub fn so3_exp(rv: &Vector3<f64>) -> Matrix3<f64> {
    *Rotation3::from_scaled_axis(*rv).matrix()
}

/// SO(3) logarithm: rotation matrix → rotation vector (axis × angle, rad, angle in [0, π]).
/// Near-rotations are projected onto SO(3) first.
pub fn so3_log(r: &Matrix3<f64>) -> Vector3<f64> {
    let [w, x, y, z] = matrix_to_quaternion_wxyz(r);
    quaternion_to_rotvec([w, x, y, z])
}

/// The left Jacobian `V(ω)` of SO(3): `Exp_SE3([v, ω])` has translation `V(ω)·v`.
fn so3_left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let th = w.norm();
    let k = hat(w);
    let (a, b) = if th < 1e-4 {
        (0.5 - th * th / 24.0, 1.0 / 6.0 - th * th / 120.0)
    } else {
        (
            (1.0 - th.cos()) / (th * th),
            (th - th.sin()) / (th * th * th),
        )
    };
    Matrix3::identity() + k * a + k * k * b
}

/// SE(3) exponential of a twist `[v, ω]` (a constant-twist motion for unit time): rotation
/// `Exp(ω)`, translation `V(ω)·v`.
pub fn se3_exp(xi: &Vector6<f64>) -> Pose {
    let v = Vector3::new(xi[0], xi[1], xi[2]);
    let w = Vector3::new(xi[3], xi[4], xi[5]);
    Pose::new(so3_exp(&w), so3_left_jacobian(&w) * v)
}

/// SE(3) logarithm: the twist `[v, ω]` whose exponential is `p` (`ω = Log(R)`, `v = V(ω)⁻¹·t`).
pub fn se3_log(p: &Pose) -> Vector6<f64> {
    let w = so3_log(&p.rotation);
    let v = so3_left_jacobian(&w)
        .try_inverse()
        .unwrap_or_else(Matrix3::identity)
        * p.translation;
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// The SE(3) adjoint for the `[t, r]` (`[v, ω]`) ordering, `Ad(T) = [R, [t]×R; 0, R]`:
/// `vec(T · M · T⁻¹) ≈ Ad(T) · vec(M)` for small `M` (exactly, for twists:
/// `Log(T · Exp(ξ) · T⁻¹) = Ad(T) · ξ`). It carries a covariance through [`Pose::conjugate`]
/// to first order: `Σ_parent = Ad · Σ · Adᵀ`.
pub fn adjoint(t: &Pose) -> nalgebra::Matrix6<f64> {
    let r = t.rotation;
    let mut a = nalgebra::Matrix6::zeros();
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    a.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(hat(&t.translation) * r));
    a.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    a
}

/// The closest rotation matrix (polar factor `U·Vᵀ` of the SVD).
pub fn orthonormalize(r: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = r.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => u * v_t,
        _ => *r,
    }
}

/// evo's `quaternion_matrix`: quaternion `w, x, y, z` (any non-zero norm) → rotation matrix.
pub fn quaternion_wxyz_to_matrix(q_wxyz: [f64; 4]) -> Matrix3<f64> {
    let mut q = q_wxyz;
    let n: f64 = q.iter().map(|v| v * v).sum();
    if n < f64::EPSILON * 4.0 {
        return Matrix3::identity();
    }
    let k = (2.0 / n).sqrt();
    for v in &mut q {
        *v *= k;
    }
    let o = |i: usize, j: usize| q[i] * q[j];
    Matrix3::new(
        1.0 - o(2, 2) - o(3, 3),
        o(1, 2) - o(3, 0),
        o(1, 3) + o(2, 0),
        o(1, 2) + o(3, 0),
        1.0 - o(1, 1) - o(3, 3),
        o(2, 3) - o(1, 0),
        o(1, 3) - o(2, 0),
        o(2, 3) + o(1, 0),
        1.0 - o(1, 1) - o(2, 2),
    )
}

/// Rotation matrix → unit quaternion `w, x, y, z` with `w ≥ 0`, as scipy's
/// `Rotation.from_matrix` computes it: a matrix that is not orthogonal to 1e-12 is first replaced
/// by its polar factor, then the largest of (diagonal, trace) picks the numerically stable case.
pub fn matrix_to_quaternion_wxyz(r: &Matrix3<f64>) -> [f64; 4] {
    let gram = r * r.transpose();
    let eye = Matrix3::<f64>::identity();
    let orthogonal = gram
        .iter()
        .zip(eye.iter())
        .all(|(g, e)| (g - e).abs() <= 1e-12 + 1e-5 * e.abs());
    let m = if orthogonal { *r } else { orthonormalize(r) };
    let trace = m[(0, 0)] + m[(1, 1)] + m[(2, 2)];
    let decision = [m[(0, 0)], m[(1, 1)], m[(2, 2)], trace];
    let mut choice = 0;
    for (k, d) in decision.iter().enumerate() {
        if *d > decision[choice] {
            choice = k;
        }
    }
    // xyzw layout, as scipy.
    let mut q = [0.0f64; 4];
    if choice != 3 {
        let i = choice;
        let j = (i + 1) % 3;
        let k = (j + 1) % 3;
        q[i] = 1.0 - trace + 2.0 * m[(i, i)];
        q[j] = m[(j, i)] + m[(i, j)];
        q[k] = m[(k, i)] + m[(i, k)];
        q[3] = m[(k, j)] - m[(j, k)];
    } else {
        q[0] = m[(2, 1)] - m[(1, 2)];
        q[1] = m[(0, 2)] - m[(2, 0)];
        q[2] = m[(1, 0)] - m[(0, 1)];
        q[3] = 1.0 + trace;
    }
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    for v in &mut q {
        *v /= n;
    }
    let canonical_sign = if q[3] < 0.0 || (q[3] == 0.0 && first_nonzero_negative(&q[..3])) {
        -1.0
    } else {
        1.0
    };
    [
        canonical_sign * q[3],
        canonical_sign * q[0],
        canonical_sign * q[1],
        canonical_sign * q[2],
    ]
}

fn first_nonzero_negative(v: &[f64]) -> bool {
    v.iter().find(|x| **x != 0.0).is_some_and(|x| *x < 0.0)
}

/// Unit quaternion `w, x, y, z` → rotation vector, as scipy's `as_rotvec`.
pub fn quaternion_to_rotvec(q_wxyz: [f64; 4]) -> Vector3<f64> {
    let [mut w, mut x, mut y, mut z] = q_wxyz;
    if w < 0.0 {
        w = -w;
        x = -x;
        y = -y;
        z = -z;
    }
    let ax_norm = (x * x + y * y + z * z).sqrt();
    let angle = 2.0 * ax_norm.atan2(w);
    let scale = if angle <= 1e-3 {
        let a2 = angle * angle;
        2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
    } else {
        angle / (angle / 2.0).sin()
    };
    Vector3::new(scale * x, scale * y, scale * z)
}

/// Rotation angle (rad, in [0, π]) of a (near-)rotation matrix, exactly as evo's
/// `so3_log_angle`.
pub fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    quaternion_to_rotvec(matrix_to_quaternion_wxyz(r)).norm()
}

#[cfg(test)]
mod se3_tests {
    use super::*;

    #[test]
    fn se3_exp_and_log_are_inverse_and_integrate_a_constant_twist() {
        for xi in [
            Vector6::new(10.0, 0.2, -0.1, 0.01, -0.02, 0.3),
            Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 1e-7),
            Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            Vector6::new(-2.0, 1.0, 0.5, 1.0, -0.5, 2.0),
        ] {
            let p = se3_exp(&xi);
            assert!((se3_log(&p) - xi).norm() < 1e-9, "{xi:?}");
            // n small steps of the same twist compose to the whole motion.
            let n = 50;
            let step = se3_exp(&(xi / n as f64));
            let mut q = Pose::identity();
            for _ in 0..n {
                q = q.compose(&step);
            }
            assert!((q.matrix() - p.matrix()).abs().max() < 1e-9, "{xi:?}");
            let back = p.compose(&se3_exp(&(-xi)));
            assert!((back.matrix() - Matrix4::identity()).abs().max() < 1e-12);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adjoint_is_the_first_order_conjugation() {
        let t = Pose::new(
            so3_exp(&nalgebra::Vector3::new(0.3, -0.2, 1.4)),
            nalgebra::Vector3::new(1.5, -0.4, 1.8),
        );
        let v = nalgebra::Vector6::new(0.3, -0.1, 0.2, 0.02, -0.01, 0.03);
        for eps in [1e-3, 1e-4] {
            let m = Pose::from_vec6(&(v * eps));
            let exact = t.conjugate(&m).to_vec6();
            let lin = adjoint(&t) * v * eps;
            // The error is second order in eps.
            assert!((exact - lin).norm() < 10.0 * eps * eps, "{eps}");
        }
    }
    use proptest::prelude::*;

    fn vec3() -> impl Strategy<Value = Vector3<f64>> {
        (-10.0..10.0f64, -10.0..10.0f64, -10.0..10.0f64).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    }

    /// Rotation vectors with angle in [0, π − 1e-3) so that the log is unique.
    fn rotvec() -> impl Strategy<Value = Vector3<f64>> {
        (vec3(), 0.0..(std::f64::consts::PI - 1e-3)).prop_filter_map("non-zero axis", |(v, a)| {
            let n = v.norm();
            (n > 1e-6).then(|| v / n * a)
        })
    }

    fn pose() -> impl Strategy<Value = Pose> {
        (rotvec(), vec3()).prop_map(|(r, t)| Pose::new(so3_exp(&r), t))
    }

    fn close(a: &Pose, b: &Pose, tol: f64) -> bool {
        (a.matrix() - b.matrix()).abs().max() < tol
    }

    proptest! {
        #[test]
        fn exp_log_round_trip(rv in rotvec()) {
            let back = so3_log(&so3_exp(&rv));
            prop_assert!((back - rv).norm() < 1e-9, "{rv:?} -> {back:?}");
        }

        #[test]
        fn log_exp_round_trip(rv in rotvec()) {
            let r = so3_exp(&rv);
            let back = so3_exp(&so3_log(&r));
            prop_assert!((back - r).abs().max() < 1e-12);
        }

        #[test]
        fn vec6_round_trip(rv in rotvec(), t in vec3()) {
            let p = Pose::new(so3_exp(&rv), t);
            let q = Pose::from_vec6(&p.to_vec6());
            prop_assert!(close(&p, &q, 1e-9));
        }

        #[test]
        fn compose_with_inverse_is_identity(p in pose()) {
            prop_assert!(close(&p.compose(&p.inverse()), &Pose::identity(), 1e-12));
            prop_assert!(close(&p.inverse().compose(&p), &Pose::identity(), 1e-12));
        }

        #[test]
        fn compose_is_associative_and_matches_matrices(a in pose(), b in pose(), c in pose()) {
            let left = a.compose(&b).compose(&c);
            let right = a.compose(&b.compose(&c));
            prop_assert!(close(&left, &right, 1e-9));
            let m = a.matrix() * b.matrix();
            prop_assert!((a.compose(&b).matrix() - m).abs().max() < 1e-12);
        }

        #[test]
        fn relative_pose_recovers_other(a in pose(), b in pose()) {
            let rel = a.relative_to(&b);
            prop_assert!(close(&a.compose(&rel), &b, 1e-9));
        }

        #[test]
        fn quaternion_round_trip(rv in rotvec()) {
            let r = so3_exp(&rv);
            let q = matrix_to_quaternion_wxyz(&r);
            prop_assert!(q[0] >= 0.0);
            let back = quaternion_wxyz_to_matrix(q);
            prop_assert!((back - r).abs().max() < 1e-12);
            let nq = nalgebra::UnitQuaternion::from_scaled_axis(rv);
            let sign = if nq.w < 0.0 { -1.0 } else { 1.0 };
            prop_assert!((sign * nq.w - q[0]).abs() < 1e-12);
            prop_assert!((sign * nq.i - q[1]).abs() < 1e-12);
        }

        #[test]
        fn angle_equals_rotation_vector_norm(rv in rotvec()) {
            prop_assert!((rotation_angle(&so3_exp(&rv)) - rv.norm()).abs() < 1e-9);
        }

        #[test]
        fn interpolation_end_points_and_midpoint(a in pose(), b in pose()) {
            prop_assert!(close(&a.interpolate(&b, 0.0), &a, 1e-12));
            prop_assert!(close(&a.interpolate(&b, 1.0), &b, 1e-12));
            // The midpoint rotation is half-way along the geodesic.
            let mid = a.interpolate(&b, 0.5);
            let d_am = a.relative_to(&mid).angle();
            let d_mb = mid.relative_to(&b).angle();
            prop_assert!((d_am - d_mb).abs() < 1e-7, "{d_am} vs {d_mb}");
            prop_assert!(((mid.translation - a.translation) - (b.translation - mid.translation)).norm() < 1e-9);
        }
    }

    #[test]
    fn interpolating_nearly_equal_rotations_stays_orthonormal() {
        let a = Pose::new(so3_exp(&Vector3::new(0.3, -0.1, 1.2)), Vector3::zeros());
        let b = Pose::new(
            so3_exp(&Vector3::new(0.3, -0.1, 1.2 + 1e-7)),
            Vector3::zeros(),
        );
        for s in [0.1, 0.5, 0.9] {
            assert!(a.interpolate(&b, s).orthonormality_error() < 1e-14);
        }
    }

    #[test]
    fn angle_near_pi_and_zero() {
        let r = so3_exp(&Vector3::new(0.0, 0.0, std::f64::consts::PI));
        assert!((rotation_angle(&r) - std::f64::consts::PI).abs() < 1e-12);
        assert_eq!(rotation_angle(&Matrix3::identity()), 0.0);
    }

    #[test]
    fn non_orthonormal_rotation_is_projected_for_the_angle() {
        let r = so3_exp(&Vector3::new(0.1, -0.2, 0.3)) * 1.0001;
        let a = rotation_angle(&r);
        assert!((a - Vector3::<f64>::new(0.1, -0.2, 0.3).norm()).abs() < 1e-9);
    }
}
