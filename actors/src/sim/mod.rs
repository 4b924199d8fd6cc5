//! The physics of one environment: a rapier world ([`world`]) and the PD actuators that
//! drive its joints ([`actuator`]).

pub mod actuator;
pub mod world;

pub use actuator::{wrap_angle, PdActuator};
pub use world::{BaseState, SimConfig, SimWorld, Solver, TrackedPoint, WorldBinding};
