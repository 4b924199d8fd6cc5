//! Joint-position PD actuators with effort limits:
//!
//! tau = clamp(Kp * (q_target - q) - Kd * qdot, -effort, +effort)
//!
//! The physics solves them implicitly (rapier's force-based joint motors,
//! [`crate::sim::SimWorld::set_joint_drive`]: backward Euler, so the torque is the PD at the
//! state the step ends in), which stays stable at any stiffness and physics rate where the
//! torque computed from the state at the start of each step did not (paper Table S4's
//! 200 Hz needed an armature against a knee's chatter). [`PdActuator::effort`] evaluated
//! after the step is that torque, part of the world-model state.

use std::f32::consts::PI;

/// A PD position controller on one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdActuator {
    /// Proportional gain Kp (N m/rad or N/m).
    pub kp: f32,
    /// Derivative gain Kd (N m s/rad or N s/m).
    pub kd: f32,
    /// Effort limit (N m or N), from the URDF `<limit effort>`.
    pub effort: f32,
    /// Wrap the position error into [-pi, pi) (for continuous joints, whose angle is only
    /// known modulo 2 pi to a world model that sees cos q and sin q).
    pub wrap_error: bool,
}

impl PdActuator {
    /// The effort (N m or N) the actuator applies at joint position `q` (rad or m) and
    /// velocity `qdot` (rad/s or m/s) when commanded to `q_target`.
    pub fn effort(&self, q_target: f32, q: f32, qdot: f32) -> f32 {
        let mut error = q_target - q;
        if self.wrap_error {
            error = wrap_angle(error);
        }
        // tau = clamp(Kp * (q* - q) - Kd * qdot, -effort, effort)
        (self.kp * error - self.kd * qdot).clamp(-self.effort, self.effort)
    }
}

/// `angle` wrapped into [-pi, pi) (rad).
pub(crate) fn wrap_angle(angle: f32) -> f32 {
    (angle + PI).rem_euclid(2.0 * PI) - PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn effort_is_pd_then_clamped() {
        let pd = PdActuator { kp: 10.0, kd: 1.0, effort: 2.0, wrap_error: false };
        assert!((pd.effort(0.1, 0.0, 0.5) - 0.5).abs() < 1e-6); // 10 * 0.1 - 1 * 0.5
        assert_eq!(pd.effort(1.0, 0.0, 0.0), 2.0);
        assert_eq!(pd.effort(-1.0, 0.0, 0.0), -2.0);
    }

    #[test]
    fn wrapped_error_takes_the_short_way_round() {
        let pd = PdActuator { kp: 1.0, kd: 0.0, effort: 100.0, wrap_error: true };
        // Target 3.0 rad from q = -3.0 rad: the short way is -0.283 rad, not +6.0 rad.
        assert!((pd.effort(3.0, -3.0, 0.0) - (6.0 - 2.0 * PI)).abs() < 1e-5);
        assert!((wrap_angle(2.0 * PI + 0.5) - 0.5).abs() < 1e-5);
        assert!((wrap_angle(-PI) + PI).abs() < 1e-6);
    }
}
