//! The physics of one environment: what an environment asks of an engine ([`physics`]), a
//! rapier world ([`world`]), MuJoCo in a Python process ([`mujoco`]), and the PD actuators
//! that drive the joints ([`actuator`]).

pub(crate) mod actuator;
pub(crate) mod mujoco;
pub(crate) mod physics;
pub(crate) mod world;

pub use mujoco::{MujocoSetup, MUJOCO_VERSION};
pub use physics::{Engine, Physics};

pub(crate) use actuator::wrap_angle;
pub use actuator::PdActuator;

pub use world::{BaseState, LinkPose, LinkShape, SimConfig, SimWorld, Solver};
pub(crate) use world::{TrackedPoint, WorldBinding};
