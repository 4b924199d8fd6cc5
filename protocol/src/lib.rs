//! # rwm-protocol
//!
//! Everything that travels between rwm processes, and nothing else (no tch, no rapier):
//!
//! - [`keys`]: the zenoh key expressions under `rwm/<cluster>/`, built by functions;
//!   only subscribers use wildcards.
//! - [`messages`]: the protobuf messages (generated from `proto/rwm.proto`), their
//!   versioned encoding ([`Wire`]) and the schema that MCAP files embed.
//! - [`spec`]: the robot/task spec digest and the check that an actor fits a cluster.
//! - [`metrics`]: the JSON metrics every process publishes, with fixed names.
//! - [`session`]: opening a zenoh session on explicit endpoints (multicast off by default),
//!   mutual TLS off loopback; [`access`]: who may publish and answer on which key. These two
//!   are the transport, behind the `transport` feature: the rest has no zenoh in it;
//!   [`secret`]: a launch's shared secret, for a cluster that is not on TLS.
//! - [`log`]: MCAP files: the recorder's rotating writer and the dataset reader.
#![warn(missing_docs)]

#[cfg(feature = "transport")]
pub mod access;
pub mod delivery;
pub(crate) mod error;
pub mod keys;
pub mod log;
pub(crate) mod messages;
pub mod metrics;
#[cfg(feature = "transport")]
pub mod secret;
#[cfg(feature = "transport")]
pub mod session;
pub mod spec;

pub use keys::{Keys, Role};
pub use messages::{
    ContextRequest, Contexts, RobotSpec, Rollout, TransitionBatch, VectorField, VectorLayout, Weights, Wire,
};

/// The version of the wire protocol. Every message carries it as field 1; a
/// receiver refuses messages of another version (counted, never fatal).
pub const PROTOCOL_VERSION: u32 = 1;
