//! Metrics: JSON on `metrics/<role>/<id>`, so that any zenoh client can read them.
//!
//! One message holds the scalars a process measured at one moment, keyed by fixed
//! names (CleanRL style: `charts/...`, `losses/...`). The names every rwm process
//! uses are the constants in [`names`].
use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::DecodeError;
use crate::PROTOCOL_VERSION;

/// The fixed metric names.
pub mod names {
    /// Control steps (actor) or transitions (learner, recorder) per second of wall time.
    pub const STEPS_PER_SECOND: &str = "charts/steps_per_second";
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
    /// Transitions the learner has ingested.
    pub const INGESTED: &str = "learner/transitions";
    /// Actors the learner currently hears from.
    pub const ACTORS: &str = "learner/actors";
    /// Messages that did not decode (any role).
    pub const BAD_MESSAGES: &str = "errors/bad_messages";
    /// Messages refused because their spec does not match the cluster.
    pub const REFUSED: &str = "errors/refused";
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
    /// Wall-clock time of the report, ms since the Unix epoch.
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
}
