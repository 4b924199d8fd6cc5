//! The world-model evaluation suite (paper sec. 4, Fig. 3, 4 and S8; SPEC sections 4, 5).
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

pub mod baseline_training;
pub mod config;
pub mod metrics;
pub mod model_store;
pub mod normalizer;
pub mod plots;
pub mod report;
pub mod results;
pub mod split;
pub mod suite;
pub mod training;

pub use config::{EvalConfig, ModelKind, ModelSizes};
pub use results::EvalResults;
pub use suite::{run_suite, Progress};
