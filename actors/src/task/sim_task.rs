//! The simulator side of a task: which joints it drives and how, where an episode starts,
//! and how o_t and c_t are measured from the simulated robot.
//!
//! A real robot has no use for this trait: its bridge measures o_t with its own sensors
//! and implements [`crate::robot::Robot`] directly.

use rand::RngCore;

use super::Task;
use crate::sim::TrackedPoint;

/// How the task drives one actuated joint: a PD position controller whose target is
/// `default_position + action_scale * a` for the action element `a` in [-1, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct ActuatorRole {
    /// Kp (N m/rad or N/m).
    pub kp: f32,
    /// Kd (N m s/rad or N s/m).
    pub kd: f32,
    /// Target for a zero action (rad or m).
    pub default_position: f32,
    /// Target change per unit action (rad or m).
    pub action_scale: f32,
    /// Wrap the PD error into [-pi, pi) (continuous joints).
    pub wrap_error: bool,
}

/// One joint the task reads; actuated joints take the action elements in order.
#[derive(Debug, Clone, PartialEq)]
pub struct JointRole {
    /// URDF joint name.
    pub joint: String,
    /// `None` for a passive joint (no torque at all).
    pub actuator: Option<ActuatorRole>,
}

/// What the simulator measured after a control step, for [`SimTask::observe`].
#[derive(Debug, Clone, Copy)]
pub struct Sensors<'a> {
    /// Joint positions (rad or m), in the order of [`SimTask::joints`].
    pub q: &'a [f32],
    /// Joint velocities (rad/s or m/s).
    pub qdot: &'a [f32],
    /// Efforts applied during the last physics substep (N m or N); 0 for passive joints.
    pub effort: &'a [f32],
    /// World positions (m) of [`SimTask::tracked_points`].
    pub points: &'a [[f32; 3]],
}

/// A [`Task`] that can run in the simulator.
pub trait SimTask: Task {
    /// Physics substeps per control step (default: 4, i.e. 200 Hz physics at 50 Hz control).
    fn substeps(&self) -> usize {
        4
    }

    /// The joints the task reads, in the order of the joint vectors of [`Sensors`].
    fn joints(&self) -> &[JointRole];

    /// Points on links whose world positions the task reads.
    fn tracked_points(&self) -> &[TrackedPoint];

    /// Initial joint positions and velocities of a new episode.
    ///
    /// Shapes: `q`, `qdot`: `[joints().len()]`.
    fn reset_state(&self, rng: &mut dyn RngCore, q: &mut [f32], qdot: &mut [f32]);

    /// o_t and c_t from the sensors.
    ///
    /// Shapes: `obs`: `[obs_dim]`; `privileged`: `[priv_dim]`.
    fn observe(&self, sensors: &Sensors<'_>, obs: &mut [f32], privileged: &mut [f32]);
}
