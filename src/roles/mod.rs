//! One module per process role; each is a thin shell around a pure core
//! (rwm-actors, rwm-learner, rwm-imaginer, rwm-protocol's log) that owns the
//! zenoh plumbing, signals, metrics and liveliness.
pub(crate) mod actor;
pub(crate) mod bench;
pub(crate) mod check_robot;
pub(crate) mod collect;
pub(crate) mod credentials;
pub(crate) mod dataset_summary;
pub(crate) mod eval;
pub(crate) mod export;
pub(crate) mod imaginer;
pub(crate) mod launch;
pub(crate) mod learner;
pub(crate) mod metrics_view;
pub(crate) mod model_free;
pub(crate) mod play;
pub(crate) mod pretrain;
pub(crate) mod recorder;
pub(crate) mod recording;
pub(crate) mod report;
pub(crate) mod run_policy;
pub(crate) mod train_offline;
