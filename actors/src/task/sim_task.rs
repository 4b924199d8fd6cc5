//! The simulator side of a task: which joints it drives and how, where an episode starts,
//! and how o_t and c_t are measured from the simulated robot.
//!
//! A real robot has no use for this trait: its bridge measures o_t with its own sensors
//! and implements [`crate::robot::Robot`] directly.

use rand::RngCore;

use super::Task;
pub(crate) use crate::sim::BaseState;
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
    pub(crate) action_scale: f32,
    /// Wrap the PD error into [-pi, pi) (continuous joints).
    pub(crate) wrap_error: bool,
    /// Reflected rotor inertia of the actuator (kg m^2 or kg), added to the joint's own
    /// inertia in the physics (0: none, the URDF's links alone).
    pub armature: f32,
    /// Effort limit (N m or N) in place of the URDF's `<limit effort>` (`None`: the URDF's).
    pub(crate) effort_limit: Option<f32>,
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
    pub(crate) q: &'a [f32],
    /// Joint velocities (rad/s or m/s).
    pub(crate) qdot: &'a [f32],
    /// Efforts applied during the last physics substep (N m or N); 0 for passive joints.
    pub(crate) effort: &'a [f32],
    /// World positions (m) of [`SimTask::tracked_points`].
    pub(crate) points: &'a [[f32; 3]],
    /// Time since the episode started (s): a gait clock's input.
    pub(crate) time_s: f32,
}

/// A floating-base robot's bodies as a task reads them.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatingBaseRole {
    /// URDF link of the base (the root of the tree).
    pub(crate) base_link: String,
    /// Links whose ground-contact normal force the task reads, in the order of
    /// [`BodySensors::contact_forces`].
    pub(crate) contact_links: Vec<String>,
}

/// What the simulator measured of a floating base and its contacts after a control step,
/// for [`SimTask::observe_body`].
#[derive(Debug, Clone, Copy)]
pub struct BodySensors<'a> {
    /// Base pose and velocity (world frame).
    pub(crate) base: &'a BaseState,
    /// Normal contact force against the ground (N) of each [`FloatingBaseRole::contact_links`]
    /// entry, during the last physics substep.
    pub(crate) contact_forces: &'a [f32],
    /// World velocities (m/s) of [`SimTask::tracked_points`] (the positions are
    /// [`Sensors::points`]).
    pub(crate) point_velocities: &'a [[f32; 3]],
}

/// Physical parameters of one episode (domain randomization).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodePhysics {
    /// Friction coefficient of the robot's contacts with the ground.
    pub(crate) friction: f32,
    /// Mass added to the base (kg; negative removes mass).
    pub(crate) added_base_mass: f32,
}

/// A [`Task`] that can run in the simulator.
///
/// The methods with default bodies are for floating-base robots (legged robots): a fixed
/// task such as `pendulum_swingup` leaves them alone.
pub trait SimTask: Task {
    /// Physics substeps per control step (default: 4, i.e. 200 Hz physics at 50 Hz control).
    fn substeps(&self) -> usize {
        4
    }

    /// Rapier's constraint solver (default: rapier's own settings; see
    /// [`crate::sim::Solver`]).
    fn solver(&self) -> crate::sim::Solver {
        crate::sim::Solver::default()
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

    /// The floating base and contact links the task reads (default: `None`, a fixed root).
    fn floating_base(&self) -> Option<&FloatingBaseRole> {
        None
    }

    /// o_t and c_t from the joint sensors and the base and contact sensors (default:
    /// [`Self::observe`]; only called when [`Self::floating_base`] is `Some`).
    fn observe_body(&self, sensors: &Sensors<'_>, body: &BodySensors<'_>, obs: &mut [f32], privileged: &mut [f32]) {
        let _ = body;
        self.observe(sensors, obs, privileged);
    }

    /// Base pose and velocity at the start of an episode, before the simulator lowers the
    /// robot onto the ground (default: at the origin, at rest).
    fn reset_base(&self, rng: &mut dyn RngCore) -> BaseState {
        let _ = rng;
        BaseState::default()
    }

    /// Physical parameters of a new episode (default: `None`, the URDF's as loaded).
    fn episode_physics(&self, rng: &mut dyn RngCore) -> Option<EpisodePhysics> {
        let _ = rng;
        None
    }

    /// A velocity change (m/s, world frame) given to the base before control step `step`
    /// (a push; default: never).
    fn push(&self, rng: &mut dyn RngCore, step: u32) -> Option<[f32; 3]> {
        let _ = (rng, step);
        None
    }

    /// Control steps between command resamplings within an episode (default: `None`, one
    /// command per episode).
    fn command_period_steps(&self) -> Option<u32> {
        None
    }

    /// Whether the episode ends because of what the body sensors show (e.g. the base
    /// touches the ground), on top of [`Task::reward`]'s termination (default: never).
    fn body_terminated(&self, body: &BodySensors<'_>) -> bool {
        let _ = body;
        false
    }
}
