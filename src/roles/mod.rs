//! One module per process role; each is a thin shell around a pure core
//! (rwm-actors, rwm-learner, rwm-imaginer, rwm-protocol's log) that owns the
//! zenoh plumbing, signals, metrics and liveliness.
pub mod actor;
pub mod bench;
pub mod check_robot;
pub mod collect;
pub mod credentials;
pub mod dataset_summary;
pub mod eval;
pub mod export;
pub mod imaginer;
pub mod launch;
pub mod learner;
pub mod metrics_view;
pub mod model_free;
pub mod pretrain;
pub mod recorder;
