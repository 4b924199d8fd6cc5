//! [`Physics`]: what an environment asks of its physics engine, so that the same task code
//! (observation, reward, termination, evaluation) runs on rapier ([`SimWorld`], what every
//! process trains in) or on another engine ([`super::mujoco`]: MuJoCo, for sim-to-sim
//! checks of a trained policy before hardware).
//!
//! Vectors are in the order the world was bound to ([`super::WorldBinding`]): joints,
//! tracked points, contact links; link poses in the model's link order.

use super::mujoco::MujocoSetup;
use super::world::{BaseState, LinkPose, LinkShape, SimWorld};
use super::PdActuator;

/// The physics engine a [`crate::VecEnv`] steps.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Engine {
    /// rapier (in-process): what every rwm process trains and evaluates in.
    #[default]
    Rapier,
    /// MuJoCo (PyPI `mujoco`, in a Python process): the same URDF, gains and task.
    Mujoco(MujocoSetup),
}

/// One environment's physics. Writes take effect at once; reads return the state the last
/// step or write left.
pub trait Physics: Send {
    /// Joint positions and velocities.
    fn joint_state(&self, q: &mut [f32], qdot: &mut [f32]);
    /// Teleports the joints (no efforts carried over).
    fn set_joint_state(&mut self, q: &[f32], qdot: &[f32]);
    /// Reflected rotor inertia per joint (kg m^2 or kg).
    fn set_joint_armature(&mut self, armature: &[f32]);
    /// Drives joint `j` to `target` with `pd` for the coming steps.
    fn set_joint_drive(&mut self, j: usize, target: f32, pd: &PdActuator);
    /// Efforts applied directly on each joint (N m or N).
    fn set_joint_efforts(&mut self, efforts: &[f32]);
    /// Advances one control step of `substeps` physics steps of the task's rate (an engine
    /// may integrate the same duration at a rate of its own).
    fn advance(&mut self, substeps: usize);
    /// The floating base's pose and velocity (`None` for a fixed root).
    fn base_state(&self) -> Option<BaseState>;
    /// Teleports the floating base.
    fn set_base_state(&mut self, state: &BaseState);
    /// Adds `dv` (m/s, world frame) to the base's linear velocity.
    fn push_base(&mut self, dv: [f32; 3]);
    /// Moves the floating base up or down so that the lowest collision shape is `clearance`
    /// (m) above the ground.
    fn place_above_ground(&mut self, clearance: f32);
    /// Normal ground-contact force (N) of each contact link.
    fn contact_forces(&self, out: &mut [f32]);
    /// Friction coefficient of every contact with the ground.
    fn set_friction(&mut self, friction: f32);
    /// Mass added to the base as loaded (kg).
    fn set_added_base_mass(&mut self, added: f32);
    /// Total mass of the robot (kg).
    fn robot_mass(&self) -> f32;
    /// World positions of the tracked points (m).
    fn point_positions(&self, out: &mut [[f32; 3]]);
    /// World velocities of the tracked points (m/s).
    fn point_velocities(&self, out: &mut [[f32; 3]]);
    /// World pose of every link of the model.
    fn link_poses(&self, out: &mut Vec<LinkPose>);
    /// Collision shapes of every link, each in its link's frame.
    fn link_shapes(&self) -> Vec<Vec<LinkShape>>;
    /// Why the engine stopped answering, if it did (a process behind it died): the
    /// environment's state is then meaningless and stepping must stop.
    fn failure(&self) -> Option<String> {
        None
    }
}

impl Physics for SimWorld {
    fn joint_state(&self, q: &mut [f32], qdot: &mut [f32]) {
        SimWorld::joint_state(self, q, qdot);
    }
    fn set_joint_state(&mut self, q: &[f32], qdot: &[f32]) {
        SimWorld::set_joint_state(self, q, qdot);
    }
    fn set_joint_armature(&mut self, armature: &[f32]) {
        SimWorld::set_joint_armature(self, armature);
    }
    fn set_joint_drive(&mut self, j: usize, target: f32, pd: &PdActuator) {
        SimWorld::set_joint_drive(self, j, target, pd);
    }
    fn set_joint_efforts(&mut self, efforts: &[f32]) {
        SimWorld::set_joint_efforts(self, efforts);
    }
    fn advance(&mut self, substeps: usize) {
        for _ in 0..substeps {
            self.step();
        }
    }
    fn base_state(&self) -> Option<BaseState> {
        SimWorld::base_state(self)
    }
    fn set_base_state(&mut self, state: &BaseState) {
        SimWorld::set_base_state(self, state);
    }
    fn push_base(&mut self, dv: [f32; 3]) {
        SimWorld::push_base(self, dv);
    }
    fn place_above_ground(&mut self, clearance: f32) {
        SimWorld::place_above_ground(self, clearance);
    }
    fn contact_forces(&self, out: &mut [f32]) {
        SimWorld::contact_forces(self, out);
    }
    fn set_friction(&mut self, friction: f32) {
        SimWorld::set_friction(self, friction);
    }
    fn set_added_base_mass(&mut self, added: f32) {
        SimWorld::set_added_base_mass(self, added);
    }
    fn robot_mass(&self) -> f32 {
        SimWorld::robot_mass(self)
    }
    fn point_positions(&self, out: &mut [[f32; 3]]) {
        SimWorld::point_positions(self, out);
    }
    fn point_velocities(&self, out: &mut [[f32; 3]]) {
        SimWorld::point_velocities(self, out);
    }
    fn link_poses(&self, out: &mut Vec<LinkPose>) {
        SimWorld::link_poses(self, out);
    }
    fn link_shapes(&self) -> Vec<Vec<LinkShape>> {
        SimWorld::link_shapes(self)
    }
}
