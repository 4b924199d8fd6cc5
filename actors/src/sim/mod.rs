//! The physics of one environment: a rapier world ([`world`]) and the PD actuators that
//! drive its joints ([`actuator`]).

pub(crate) mod actuator;
pub(crate) mod world;

pub(crate) use actuator::wrap_angle;
pub use actuator::PdActuator;

pub use world::{BaseState, LinkPose, LinkShape, SimConfig, SimWorld, Solver};
pub(crate) use world::{TrackedPoint, WorldBinding};
