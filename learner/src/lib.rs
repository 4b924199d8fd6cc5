//! # rwm-learner
//!
//! The learner's pure cores (no zenoh): the process shell in the `rwm` binary
//! feeds them transitions and rollouts and publishes what they produce.
//!
//! - [`replay`]: per-environment trajectories, windows of M + N steps that never cross a reset.
//! - [`world_model_training`]: dual-autoregressive training of RWM (paper eq. 1-2, Tables
//!   S7, S8, S10).
//! - [`ppo`]: PPO on rollouts (paper Tables S9, S11).
//! - [`runner`]: MBPO-PPO (Algorithm 1): the runner with its schedule (what arrives in, what
//!   must go out back) and the core holding D, p, pi and their versions.
//! - [`offline`]: MOPO-PPO, the policy learned in a fixed world model from a recording alone.
//! - [`model_free`]: the baseline: PPO directly on the simulator.
//! - [`policy_eval`]: task-generic policy evaluation in the true simulator.
#![warn(missing_docs)]

pub mod model_free;
pub mod offline;
pub mod policy_eval;
pub mod ppo;
pub mod replay;
pub mod runner;
pub mod world_model_training;
