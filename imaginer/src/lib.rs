//! # rwm-imaginer
//!
//! Rolling a policy out inside a learned world model (paper Algorithm 1 steps 3-4, eq. 3,
//! Tables S9, S11). The process shell in the `rwm` binary fetches start
//! histories from the learner, calls [`Imagination::rollout`] (persistent imagined
//! episodes) or [`imagine`] (fresh ones) and publishes the rollout.
//!
//! - [`imagination`]: warm-up on real histories, then T imagined steps with rewards
//!   from the same task code the actors use.
//! - [`uncertainty`]: RWM-U's penalty and early stop, relative to the disagreement the
//!   ensemble shows on real data.
#![warn(missing_docs)]

pub(crate) mod imagination;
pub mod uncertainty;

pub use imagination::{imagine, Imagination, ImaginationConfig, ImaginationStats};
pub use uncertainty::DataUncertainty;
