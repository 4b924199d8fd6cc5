//! # rwm-learner
//!
//! The learner's pure cores (no zenoh): the process shell in the `rwm` binary
//! feeds them transitions and rollouts and publishes what they produce.
//!
//! - [`replay`]: per-environment trajectories, windows of M + N steps that never cross a reset.
//! - [`world_model_training`]: dual-autoregressive training of RWM (SPEC sections 2, 3).
//! - [`ppo`]: PPO on rollouts (SPEC section 6).
//! - [`model_free`]: the baseline: PPO directly on the simulator.
#![warn(missing_docs)]

pub mod mbpo;
pub mod model_free;
pub mod ppo;
pub mod replay;
pub mod world_model_training;
