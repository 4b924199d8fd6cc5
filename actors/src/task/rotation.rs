//! Rotations for pose tasks: quaternions from roll-pitch-yaw, rotation matrices from a
//! quaternion or from two measured axes, and the angle between two rotations.
//!
//! Matrices are row-major, `m[row][col]`; a frame's matrix has the frame's axes as its
//! columns. Quaternions are (w, x, y, z).

/// A 3x3 rotation matrix, row-major.
pub(crate) type Matrix3 = [[f32; 3]; 3];

/// The unit quaternion of R = Rz(yaw) Ry(pitch) Rx(roll) (extrinsic x, y, z).
pub(crate) fn quat_from_rpy(roll: f32, pitch: f32, yaw: f32) -> [f32; 4] {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    [cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr, cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr]
}

/// The rotation matrix of a quaternion (normalized first; q and -q give the same matrix).
/// Shape: `q`: `[4]`.
pub fn quat_to_matrix(q: &[f32]) -> Matrix3 {
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// The frame whose x axis points along `x` and whose z axis is `z` made orthogonal to it
/// (Gram-Schmidt, x kept), y = z cross x. Shape: `x`, `z`: `[3]`.
pub fn frame_from_axes(x: &[f32], z: &[f32]) -> Matrix3 {
    let x = normalized([x[0], x[1], x[2]]);
    let along = dot(&x, &[z[0], z[1], z[2]]);
    let z = normalized([z[0] - along * x[0], z[1] - along * x[1], z[2] - along * x[2]]);
    let y = cross(&z, &x);
    [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]
}

/// The angle (rad, in [0, pi]) of the rotation taking frame `a` to frame `b`: of a^T b.
pub fn rotation_angle_between(a: &Matrix3, b: &Matrix3) -> f32 {
    // trace(a^T b) = sum over columns of a_col . b_col = 1 + 2 cos(angle)
    let trace: f32 = (0..3).map(|c| (0..3).map(|r| a[r][c] * b[r][c]).sum::<f32>()).sum();
    ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

fn dot(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: &[f32; 3], b: &[f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn normalized(v: [f32; 3]) -> [f32; 3] {
    let n = dot(&v, &v).sqrt().max(1e-12);
    [v[0] / n, v[1] / n, v[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::{FRAC_PI_2, PI};

    fn close(a: &Matrix3, b: &Matrix3) -> bool {
        a.iter().flatten().zip(b.iter().flatten()).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn rpy_quaternions_by_hand() {
        // Yaw 90 deg: x -> y, y -> -x.
        let rz = quat_to_matrix(&quat_from_rpy(0.0, 0.0, FRAC_PI_2));
        assert!(close(&rz, &[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), "{rz:?}");
        // Pitch 180 deg (pointing down): x -> -x, z -> -z.
        let down = quat_to_matrix(&quat_from_rpy(0.0, PI, 0.0));
        assert!(close(&down, &[[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]), "{down:?}");
        // Roll 90 deg: y -> z.
        let rx = quat_to_matrix(&quat_from_rpy(FRAC_PI_2, 0.0, 0.0));
        assert!(close(&rx, &[[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), "{rx:?}");
        // The order is Rz Ry Rx: yaw 90 after pitch 180 sends x to -y.
        let both = quat_to_matrix(&quat_from_rpy(0.0, PI, FRAC_PI_2));
        assert!((both[1][0] - -1.0).abs() < 1e-6, "{both:?}");
        // q and -q are the same rotation.
        let q = quat_from_rpy(0.3, -0.7, 2.0);
        assert!(close(&quat_to_matrix(&q), &quat_to_matrix(&q.map(|v| -v))));
    }

    #[test]
    fn angles_between_frames() {
        let a = quat_to_matrix(&quat_from_rpy(0.0, PI, 0.4));
        assert!(rotation_angle_between(&a, &a) < 1e-3);
        let b = quat_to_matrix(&quat_from_rpy(0.0, PI, 0.4 + 0.3));
        assert!((rotation_angle_between(&a, &b) - 0.3).abs() < 1e-4);
        let c = quat_to_matrix(&quat_from_rpy(0.0, 0.0, 0.0));
        let d = quat_to_matrix(&quat_from_rpy(0.0, PI, 0.0));
        assert!((rotation_angle_between(&c, &d) - PI).abs() < 2e-3);
    }

    #[test]
    fn a_frame_from_skewed_axes_is_orthonormal_and_keeps_x() {
        let m = frame_from_axes(&[2.0, 0.0, 0.0], &[0.1, 0.0, 0.5]);
        assert!(close(&m, &[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "{m:?}");
        let r = quat_to_matrix(&quat_from_rpy(0.2, 0.5, -1.0));
        let x = [r[0][0], r[1][0], r[2][0]];
        let z = [r[0][2], r[1][2], r[2][2]];
        assert!(close(&frame_from_axes(&x, &z), &r));
    }
}
