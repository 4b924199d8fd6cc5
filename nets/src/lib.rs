//! # rwm-nets
//!
//! The tch (libtorch) networks of rwm. The learner trains them; imaginers run the
//! world model and the policy; actors run the policy. Weights travel as
//! safetensors bytes with a JSON architecture, so any process can rebuild a network.
//!
//! - [`device`]: `--device cpu|cuda|auto`.
//! - [`weights`]: VarStore <-> safetensors bytes.
//! - [`world_model`]: RWM: GRU base, Gaussian observation head, privileged and termination heads.
//! - [`mlp`]: plain MLPs.
//! - [`policy`]: the Gaussian actor-critic of MBPO-PPO.
#![warn(missing_docs)]

pub mod device;
pub mod mlp;
pub mod policy;
pub mod weights;
pub mod world_model;
