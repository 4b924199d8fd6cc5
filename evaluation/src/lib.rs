//! # rwm-eval
//!
//! The world-model evaluation suite (paper Sec. 4, Fig. 3, 4 and S8, Table S8),
//! its SVG plots and the baseline networks it compares RWM against ([`baselines`]).
//! It builds on the learner's cores (`rwm-learner`) and networks (`rwm-nets`); neither
//! of them depends on it, so the learner process links neither plotters nor the baselines.
//!
//! Data flow:
//!
//! ```text
//! recorded Dataset -> split by episode (train / held-out)          split.rs
//!   train   -> normalizer statistics, replay windows of M + N      normalizer.rs
//!           -> every model x seed trained (RWM through the MBPO
//!              learner's own trainer, baselines through one loop)  training.rs, baseline_training.rs
//!   held-out -> fixed windows of M + H: warm up on M true steps,
//!              forecast H steps feeding predictions back; relative
//!              error per step, sigma coverage, the same under input
//!              noise; RWM over a grid of M x N                     metrics.rs, suite.rs
//! -> EvalResults -> results.csv, results.md, SVG plots              results.rs, report.rs, plots.rs
//! ```
//!
//! A pure core: no zenoh, no printing; progress goes to a callback (the `rwm eval
//! world-model` shell prints it). Same configuration and seed, same numbers: every model
//! is built and trained right after `tch::manual_seed(seed)` with its own seeded
//! `StdRng`, and the held-out windows and the noise come from fixed seeds of their own.

#![warn(missing_docs)]

pub(crate) mod baseline_training;
pub(crate) mod baselines;
pub(crate) mod cluster_model;
pub mod config;
pub(crate) mod metrics;
pub(crate) mod model_store;
pub(crate) mod normalizer;
pub(crate) mod plots;
pub mod report;
pub(crate) mod results;
pub(crate) mod split;
pub(crate) mod suite;
pub(crate) mod training;

pub use config::{EvalConfig, ModelKind};
pub use suite::{run_suite, Progress};

/// Small replay buffers for the suite's unit tests.
#[cfg(test)]
pub(crate) mod test_data {
    use rwm_learner::replay::ReplayBuffer;
    use rwm_protocol::TransitionBatch;

    /// o_{t+1} = 0.9 o_t + a_t with a_t = scale * sin(0.37 t), o_0 = scale: one episode of 400 steps.
    #[allow(clippy::unwrap_used)]
    pub(crate) fn linear_system(scale: f32) -> ReplayBuffer {
        let mut rows = TransitionBatch { actor_id: "a".into(), ..Default::default() };
        let mut o = scale;
        for t in 0..400u32 {
            let a = scale * ((t as f32) * 0.37).sin();
            let next = 0.9 * o + a;
            rows.count += 1;
            rows.env.push(0);
            rows.episode.push(0);
            rows.step.push(t);
            rows.obs.push(o);
            rows.action.push(a);
            rows.reward.push(0.0);
            rows.next_obs.push(next);
            rows.terminated.push(false);
            rows.truncated.push(false);
            o = next;
        }
        let mut replay = ReplayBuffer::new(1000);
        replay.add_batch(&rows, 1, 1, 0).unwrap();
        replay
    }
}
