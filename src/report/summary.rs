//! The few numbers a report opens with (and `rwm report` prints as JSON): how long the run
//! reported, how far the learner got, its evaluations, and the newest Fig. 5 pair.
use rwm_protocol::metrics::names;
use rwm_protocol::Role;
use serde::Serialize;

use super::data::RunRecords;

/// What a run came to, from its records.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub(crate) struct RunSummary {
    /// Metrics reports in `metrics.jsonl`.
    pub(crate) reports: usize,
    /// Seconds from the first report to the last.
    pub(crate) reported_s: f64,
    /// Real transitions the learner had ingested at its last report.
    pub(crate) real_transitions: Option<f64>,
    /// The learner's policy version at its last report.
    pub(crate) policy_version: Option<f64>,
    /// The score of the learner's last evaluation in the true simulator.
    pub(crate) last_eval_score: Option<f64>,
    /// The best score any of its evaluations reached.
    pub(crate) best_eval_score: Option<f64>,
    /// Policy versions with both imagined and true reward (paper Fig. 5).
    pub(crate) fig5_versions: usize,
    /// Imagined minus true reward per step of the newest of them.
    pub(crate) last_imagination_gap: Option<f64>,
}

impl RunSummary {
    /// The summary of `r`.
    pub(crate) fn of(r: &RunRecords) -> RunSummary {
        let learner = || r.metrics.iter().filter(|l| l.role == Role::Learner.as_str());
        let values = |metric: &'static str| learner().filter_map(move |l| l.scalars.get(metric).copied().flatten());
        let (first, last) = (r.metrics.iter().map(|l| l.unix_ms).min(), r.metrics.iter().map(|l| l.unix_ms).max());
        let newest = r.fig5.iter().max_by_key(|row| row.policy_version);
        RunSummary {
            reports: r.metrics.len(),
            reported_s: match (first, last) {
                (Some(a), Some(b)) => (b - a) as f64 / 1000.0,
                _ => 0.0,
            },
            real_transitions: values(names::INGESTED).next_back(),
            policy_version: values(names::LEARNER_POLICY_VERSION).next_back(),
            last_eval_score: values(names::EVAL_SCORE).next_back(),
            best_eval_score: values(names::EVAL_SCORE).reduce(f64::max),
            fig5_versions: r.fig5.len(),
            last_imagination_gap: newest
                .and_then(|row| Some(row.imagined_reward_per_step? - row.real_reward_per_step?)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::data::Fig5Row;
    use crate::run_metrics::MetricsLine;

    #[test]
    fn the_learners_last_and_best_values_and_the_newest_gap() {
        let line = |unix_ms: u64, role: &str, score: Option<f64>| MetricsLine {
            unix_ms,
            role: role.into(),
            id: role.into(),
            step: 0,
            scalars: [(names::EVAL_SCORE.to_owned(), score), (names::INGESTED.to_owned(), Some(unix_ms as f64))].into(),
        };
        let r = RunRecords {
            metrics: vec![
                line(1000, "learner", Some(0.25)),
                line(2000, "learner", Some(0.75)),
                line(2500, "learner", None),
                line(3000, "learner", Some(0.5)),
                line(4500, "actor", Some(1.0)),
            ],
            fig5: vec![
                Fig5Row { policy_version: 7, imagined_reward_per_step: Some(0.5), real_reward_per_step: Some(0.25) },
                Fig5Row { policy_version: 2, imagined_reward_per_step: Some(0.0), real_reward_per_step: Some(1.0) },
            ],
            skipped: vec![],
        };
        let s = RunSummary::of(&r);
        assert_eq!(s.reports, 5);
        assert_eq!(s.reported_s, 3.5);
        assert_eq!((s.last_eval_score, s.best_eval_score), (Some(0.5), Some(0.75)));
        assert_eq!(s.real_transitions, Some(3000.0));
        assert_eq!(s.policy_version, None);
        assert_eq!((s.fig5_versions, s.last_imagination_gap), (2, Some(0.25)));
        assert_eq!(RunSummary::of(&RunRecords::default()), RunSummary::default());
    }
}
