//! Metrics: JSON on `metrics/<role>/<id>`, so that any zenoh client can read them.
//!
//! One message holds the scalars a process measured at one moment, keyed by fixed
//! names (CleanRL style: `charts/...`, `losses/...`). The names every rwm process
//! uses are the constants in [`names`].
use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::DecodeError;
use crate::PROTOCOL_VERSION;

/// The fixed metric names: every producer, the dashboard, the launcher and the tests use
/// these constants (a renamed series breaks a build or a test, never a chart silently).
/// [`names::published_by`] lists what each role publishes; [`names::DASHBOARD`] what
/// `rwm metrics` plots first.
pub mod names {
    use crate::Role;

    /// Control steps (actor), transitions (learner, recorder) or imagined steps (imaginer)
    /// per second of wall time.
    pub const STEPS_PER_SECOND: &str = "charts/steps_per_second";

    // Actors.
    /// Transitions an actor has sent since it started.
    pub const TRANSITIONS_SENT: &str = "actors/transitions_sent";
    /// Batches an actor has sent since it started (its next sequence number).
    pub const BATCHES_SENT: &str = "actors/batches_sent";
    /// Episodes an actor has finished.
    pub const EPISODES: &str = "actors/episodes";
    /// Mean undiscounted return of the episodes finished since the last report.
    pub const EPISODE_RETURN: &str = "actors/episode_return";
    /// Policy version the actor runs (0: exploration).
    pub const POLICY_VERSION: &str = "actors/policy_version";

    // Recorder.
    /// Transitions the recorder has written to MCAP.
    pub const RECORDED: &str = "recorder/transitions";
    /// Batches the recorder found missing from per-actor sequences.
    pub const GAPS: &str = "recorder/gaps";
    /// Batches the recorder received twice (dropped, not written again).
    pub const DUPLICATES: &str = "recorder/duplicates";
    /// Bytes written to MCAP files.
    pub const BYTES_WRITTEN: &str = "recorder/bytes_written";
    /// MCAP files finished so far.
    pub const FILES: &str = "recorder/files";
    /// 1 while the recorder's folder takes no writes (disk full or gone) and it holds off:
    /// actors keep what it has not confirmed; 0 when it writes.
    pub const HOLDING: &str = "recorder/holding";
    /// Writes or flushes that failed (each starts a holding period).
    pub const WRITE_FAILURES: &str = "recorder/write_failures";
    /// Batches not confirmed because their actor was over the recorder's rate bound (its
    /// actor keeps them and resends them).
    pub const REFUSED_OVER_RATE: &str = "recorder/refused_over_rate";

    // Learner: data.
    /// Transitions the learner has ingested.
    pub const INGESTED: &str = "learner/transitions";
    /// Actors the learner currently hears from.
    pub const ACTORS: &str = "learner/actors";
    /// Transitions in the replay buffer D.
    pub const REPLAY_TRANSITIONS: &str = "learner/replay_transitions";
    /// Policy version the learner has published (0: none yet).
    pub const LEARNER_POLICY_VERSION: &str = "learner/policy_version";
    /// World-model version the learner has published (0: none yet).
    pub const LEARNER_MODEL_VERSION: &str = "learner/model_version";
    /// World-model training steps so far.
    pub const MODEL_STEPS: &str = "learner/model_steps";
    /// World-model steps made beside PPO updates (on the learner's second core).
    pub const MODEL_STEPS_BESIDE_PPO: &str = "learner/model_steps_beside_ppo";
    /// Rollouts dropped as made with an older policy.
    pub const STALE_ROLLOUTS: &str = "learner/stale_rollouts";
    /// Imagined transitions PPO has trained on.
    pub const IMAGINED_TRANSITIONS: &str = "learner/imagined_transitions";
    /// Live imaginers the learner counts on for an update.
    pub const LIVE_IMAGINERS: &str = "learner/live_imaginers";
    /// Seconds since the learner started.
    pub const WALL_S: &str = "charts/wall_s";
    /// Shares of the learner's wall time since the last report, by kind of work.
    pub const TIME_SHARE_PPO: &str = "learner/time_share_ppo";
    /// See [`TIME_SHARE_PPO`].
    pub const TIME_SHARE_WORLD_MODEL: &str = "learner/time_share_world_model";
    /// See [`TIME_SHARE_PPO`].
    pub const TIME_SHARE_CONTEXTS: &str = "learner/time_share_contexts";
    /// See [`TIME_SHARE_PPO`].
    pub const TIME_SHARE_EVAL: &str = "learner/time_share_eval";

    // Learner: world model.
    /// World-model training loss (the last step's).
    pub const LOSS_WORLD_MODEL: &str = "losses/world_model";
    /// Mean relative error of the autoregressive forecast in training.
    pub const WM_RELATIVE_ERROR: &str = "world_model/relative_error";
    /// Fraction of targets within 1 sigma of the prediction.
    pub const WM_COVERAGE_1SIGMA: &str = "world_model/coverage_1sigma";
    /// Fraction of targets within 2 sigma of the prediction.
    pub const WM_COVERAGE_2SIGMA: &str = "world_model/coverage_2sigma";

    // Learner: PPO (what PPO users expect, CleanRL's names).
    /// Clipped surrogate loss.
    pub const LOSS_POLICY: &str = "losses/policy";
    /// Value loss.
    pub const LOSS_VALUE: &str = "losses/value";
    /// Mean policy entropy.
    pub const ENTROPY: &str = "losses/entropy";
    /// Approximate KL(pi_old || pi).
    pub const APPROX_KL: &str = "losses/approx_kl";
    /// Fraction of samples whose probability ratio was clipped.
    pub const CLIP_FRACTION: &str = "losses/clipfrac";
    /// 1 - Var(R - V) / Var(R) of the update's batch.
    pub const EXPLAINED_VARIANCE: &str = "losses/explained_variance";
    /// Learning rate after the update.
    pub const LEARNING_RATE: &str = "charts/learning_rate";
    /// Mean action standard deviation.
    pub const ACTION_STD: &str = "charts/action_std";
    /// Mean imagined reward per step of the rollouts an update trained on (learner), or of
    /// the last rollout (imaginer).
    pub const IMAGINED_REWARD_PER_STEP: &str = "charts/imagined_reward_per_step";

    // Learner: evaluation in the true simulator.
    /// The last evaluation's score (the task's first measure, higher is better, at most 1).
    pub const EVAL_SCORE: &str = "eval/score";
    /// The task's success score the evaluation is judged against.
    pub const EVAL_SUCCESS_SCORE: &str = "eval/success_score";
    /// Policy version the last evaluation judged.
    pub const EVAL_POLICY_VERSION: &str = "eval/policy_version";
    /// Episodes of the last evaluation that terminated early.
    pub const EVAL_FALLS: &str = "eval/falls";
    /// Mean return of the last evaluation's episodes in the true simulator.
    pub const REAL_RETURN: &str = "charts/real_return";
    /// Mean reward per step of the last evaluation in the true simulator.
    pub const REAL_REWARD_PER_STEP: &str = "charts/real_reward_per_step";
    /// Imagined minus true reward per step of the newest policy version with both (paper
    /// Fig. 5: a policy that exploits the world model shows a growing gap).
    pub const IMAGINATION_GAP: &str = "charts/imagination_gap";
    /// The policy version of `charts/imagination_gap`.
    pub const IMAGINATION_GAP_POLICY_VERSION: &str = "charts/imagination_gap_policy_version";
    /// Prefix of each task measure of the last evaluation (`eval/tracking`, ...).
    pub const EVAL_MEASURE_PREFIX: &str = "eval/";

    /// The metric name of task measure `measure` (`eval/<measure>`).
    pub fn eval_measure(measure: &str) -> String {
        format!("{EVAL_MEASURE_PREFIX}{measure}")
    }

    // Imaginers.
    /// Rollouts an imaginer has published.
    pub const IMAGINER_ROLLOUTS: &str = "imaginer/rollouts";
    /// Imagined episodes ended by predicted termination in the last rollout.
    pub const IMAGINER_TERMINATIONS: &str = "imaginer/terminations";
    /// Mean world-model ensemble disagreement u per imagined step of the last rollout
    /// (RWM-U; 0 without an ensemble).
    pub const IMAGINER_UNCERTAINTY: &str = "imaginer/uncertainty";
    /// Mean ensemble disagreement u on the real start histories of the last rollout's
    /// request (RWM-U: the level `imaginers.uncertainty_relative` charges beyond).
    pub const IMAGINER_DATA_UNCERTAINTY: &str = "imaginer/data_uncertainty";
    /// Imagined episodes of the last rollout stopped because u left the data's range
    /// (`imaginers.uncertainty_stop`).
    pub const IMAGINER_UNCERTAINTY_STOPS: &str = "imaginer/uncertainty_stops";
    /// Policy version the imaginer rolls out.
    pub const IMAGINER_POLICY_VERSION: &str = "imaginer/policy_version";
    /// World-model version the imaginer imagines in.
    pub const IMAGINER_MODEL_VERSION: &str = "imaginer/model_version";

    // Any role.
    /// Messages that did not decode or did not fit.
    pub const BAD_MESSAGES: &str = "errors/bad_messages";
    /// Messages refused because their spec does not match the cluster.
    pub const REFUSED: &str = "errors/refused";

    /// Every fixed name a role publishes (some only once there is something to report:
    /// an update, an evaluation, a finished episode). Task measures (`eval/<measure>`)
    /// come on top of the learner's.
    pub fn published_by(role: Role) -> &'static [&'static str] {
        match role {
            Role::Actor => {
                &[STEPS_PER_SECOND, TRANSITIONS_SENT, BATCHES_SENT, EPISODES, EPISODE_RETURN, POLICY_VERSION]
            }
            Role::Recorder => &[STEPS_PER_SECOND, RECORDED, GAPS, DUPLICATES, BYTES_WRITTEN, FILES, BAD_MESSAGES],
            Role::Learner => &[
                STEPS_PER_SECOND,
                INGESTED,
                ACTORS,
                BAD_MESSAGES,
                REFUSED,
                REPLAY_TRANSITIONS,
                LEARNER_POLICY_VERSION,
                LEARNER_MODEL_VERSION,
                MODEL_STEPS,
                MODEL_STEPS_BESIDE_PPO,
                STALE_ROLLOUTS,
                IMAGINED_TRANSITIONS,
                LIVE_IMAGINERS,
                WALL_S,
                TIME_SHARE_PPO,
                TIME_SHARE_WORLD_MODEL,
                TIME_SHARE_CONTEXTS,
                TIME_SHARE_EVAL,
                LOSS_WORLD_MODEL,
                WM_RELATIVE_ERROR,
                WM_COVERAGE_1SIGMA,
                WM_COVERAGE_2SIGMA,
                LOSS_POLICY,
                LOSS_VALUE,
                ENTROPY,
                APPROX_KL,
                CLIP_FRACTION,
                EXPLAINED_VARIANCE,
                LEARNING_RATE,
                ACTION_STD,
                IMAGINED_REWARD_PER_STEP,
                EVAL_SCORE,
                EVAL_SUCCESS_SCORE,
                EVAL_POLICY_VERSION,
                EVAL_FALLS,
                REAL_RETURN,
                REAL_REWARD_PER_STEP,
                IMAGINATION_GAP,
                IMAGINATION_GAP_POLICY_VERSION,
            ],
            Role::Imaginer => &[
                STEPS_PER_SECOND,
                IMAGINER_ROLLOUTS,
                IMAGINED_REWARD_PER_STEP,
                IMAGINER_TERMINATIONS,
                IMAGINER_UNCERTAINTY,
                IMAGINER_DATA_UNCERTAINTY,
                IMAGINER_UNCERTAINTY_STOPS,
                IMAGINER_POLICY_VERSION,
                IMAGINER_MODEL_VERSION,
            ],
            Role::Launcher => &[],
        }
    }

    /// The series `rwm metrics` plots first, in this order: `(role, name)`.
    pub const DASHBOARD: [(Role, &str); 10] = [
        (Role::Actor, STEPS_PER_SECOND),
        (Role::Recorder, RECORDED),
        (Role::Recorder, GAPS),
        (Role::Learner, INGESTED),
        (Role::Learner, LOSS_WORLD_MODEL),
        (Role::Learner, LOSS_POLICY),
        (Role::Learner, EVAL_SCORE),
        (Role::Learner, REAL_RETURN),
        (Role::Learner, IMAGINED_REWARD_PER_STEP),
        (Role::Actor, EPISODE_RETURN),
    ];
}

/// One metrics report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsMessage {
    /// Wire protocol version.
    pub protocol_version: u32,
    /// Role of the reporting process (`actor`, `learner`, ...).
    pub role: String,
    /// Id of the reporting process.
    pub id: String,
    /// The process's global step (environment steps for actors, updates for learners).
    pub step: u64,
    /// Wall-clock time of the report, ms since the Unix epoch (the launcher's
    /// `metrics.jsonl` and TensorBoard files keep it as the report's time).
    pub unix_ms: u64,
    /// The scalars, by fixed name.
    pub scalars: BTreeMap<String, f64>,
}

impl MetricsMessage {
    /// A report stamped with the current wall time.
    pub fn now(role: &str, id: &str, step: u64, scalars: BTreeMap<String, f64>) -> Self {
        MetricsMessage {
            protocol_version: PROTOCOL_VERSION,
            role: role.to_owned(),
            id: id.to_owned(),
            step,
            unix_ms: unix_ms(),
            scalars,
        }
    }

    /// JSON bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Parses JSON bytes and checks the protocol version.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, DecodeError> {
        let m: MetricsMessage = serde_json::from_slice(bytes)?;
        if m.protocol_version != PROTOCOL_VERSION {
            return Err(DecodeError::Version {
                message: "metrics",
                got: m.protocol_version,
                expected: PROTOCOL_VERSION,
            });
        }
        Ok(m)
    }
}

/// Milliseconds since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// Nanoseconds since the Unix epoch.
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_round_trip_as_json() {
        let mut s = BTreeMap::new();
        s.insert(names::STEPS_PER_SECOND.to_owned(), 1234.5);
        let m = MetricsMessage::now("actor", "a0", 10, s);
        let json = String::from_utf8(m.to_bytes()).unwrap();
        assert!(json.contains("\"charts/steps_per_second\":1234.5"), "{json}");
        assert_eq!(MetricsMessage::from_bytes(json.as_bytes()).unwrap(), m);
        assert!(MetricsMessage::from_bytes(b"{\"role\":1}").is_err());
    }

    /// The dashboard plots only series some role publishes: a series nobody publishes
    /// fails here (the end-to-end learning test checks that they are really heard).
    #[test]
    fn every_dashboard_series_has_a_producer() {
        for (role, name) in names::DASHBOARD {
            assert!(
                names::published_by(role).contains(&name),
                "the dashboard shows {name} of the {role}, nobody publishes it"
            );
        }
    }
}
