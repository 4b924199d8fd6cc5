//! Simulated robots for rwm.

pub mod error;
pub mod sim;
pub mod urdf;
