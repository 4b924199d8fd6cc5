//! The plots of a run, from its records alone (no files, no clocks): the paper's Fig. 5
//! pair (the world model's error and imagined beside true reward, by policy version; Li,
//! Krause, Hutter 2025, Fig. 5), the evaluation in the true simulator, real
//! transitions and PPO's losses.
//!
//! Series against time use seconds since the run's first report. The learner reports
//! every second with its policy version as its step, so a series by policy version takes
//! the one value an update left (PPO's losses) or the mean over the reports of that
//! version (the world model trains on while a policy version stands).
use std::collections::BTreeMap;

use rwm_protocol::metrics::names;
use rwm_protocol::Role;

use super::data::RunRecords;
use super::svg::{Chart, Series};
use crate::run_metrics::MetricsLine;

/// Paper Fig. 5: the world model's forecast error.
pub(crate) const FIG5_MODEL_ERROR: &str = "fig5_model_error.svg";
/// Paper Fig. 5: imagined and true reward per step of each policy.
pub(crate) const FIG5_REWARD: &str = "fig5_imagined_vs_true_reward.svg";
/// The learner's evaluations in the true simulator.
pub(crate) const EVAL_SCORE: &str = "eval_score.svg";
/// Falls in those evaluations.
pub(crate) const EVAL_FALLS: &str = "eval_falls.svg";
/// Real transitions learned from and recorded.
pub(crate) const REAL_TRANSITIONS: &str = "real_transitions.svg";
/// PPO's clipped surrogate loss.
pub(crate) const PPO_POLICY_LOSS: &str = "ppo_policy_loss.svg";
/// PPO's value loss.
pub(crate) const PPO_VALUE_LOSS: &str = "ppo_value_loss.svg";

/// Every plot's file, in the order of the report (what the tests hold [`plots`] to).
#[cfg(test)]
pub(crate) const PLOT_FILES: [&str; 7] =
    [FIG5_MODEL_ERROR, FIG5_REWARD, EVAL_SCORE, EVAL_FALLS, REAL_TRANSITIONS, PPO_POLICY_LOSS, PPO_VALUE_LOSS];

const TIME: &str = "time since the run's first report (s)";
const POLICY_VERSION: &str = "policy version";

/// One chart of the report, with the sentence under it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Plot {
    /// The SVG file's name (one of [`PLOT_FILES`]).
    pub(crate) file: &'static str,
    /// What the chart shows and how to read it.
    pub(crate) caption: &'static str,
    pub(crate) chart: Chart,
}

/// Every plot of the run, in [`PLOT_FILES`] order; a plot without data is kept (its
/// chart says so) so that a report always has the same files.
pub(crate) fn plots(r: &RunRecords) -> Vec<Plot> {
    let t0 = r.metrics.iter().map(|l| l.unix_ms).min().unwrap_or(0);
    let learner =
        |metric: &str, name: &str, dashed: bool| over_time(&r.metrics, Role::Learner, metric, name, dashed, t0);
    let chart = |title: &str, x: &str, y: &str, series: Vec<Series>| Chart {
        title: title.into(),
        x_label: x.into(),
        y_label: y.into(),
        series,
    };
    vec![
        Plot {
            file: FIG5_MODEL_ERROR,
            caption: "The world model's relative error of its autoregressive forecast in training, mean over the \
                      learner's reports while each policy version stood (paper Fig. 5).",
            chart: chart(
                "World-model error by policy version (paper Fig. 5)",
                POLICY_VERSION,
                "relative forecast error",
                vec![by_policy_version(&r.metrics, names::WM_RELATIVE_ERROR, "world model", Reduce::Mean)],
            ),
        },
        Plot {
            file: FIG5_REWARD,
            caption: "Mean reward per step of each policy version in the rollouts PPO trained it on (imagined) and \
                      in its evaluation in the true simulator (true): a growing gap is a policy exploiting the \
                      world model's errors (paper Fig. 5).",
            chart: chart(
                "Imagined vs true reward per step (paper Fig. 5)",
                POLICY_VERSION,
                "reward per step",
                vec![
                    Series {
                        name: "imagined".into(),
                        points: fig5_points(r, |row| row.imagined_reward_per_step),
                        dashed: false,
                    },
                    Series {
                        name: "true".into(),
                        points: fig5_points(r, |row| row.real_reward_per_step),
                        dashed: true,
                    },
                ],
            ),
        },
        Plot {
            file: EVAL_SCORE,
            caption: "The score of the learner's last evaluation in the true simulator (the task's first measure), \
                      beside the score the task counts as success.",
            chart: chart(
                "Evaluation score in the true simulator",
                TIME,
                "score",
                [learner(names::EVAL_SCORE, "score", false), learner(names::EVAL_SUCCESS_SCORE, "success", true)]
                    .concat(),
            ),
        },
        Plot {
            file: EVAL_FALLS,
            caption: "Episodes of the learner's last evaluation that ended early (falls, for a legged robot).",
            chart: chart(
                "Falls in evaluation",
                TIME,
                "episodes ended early",
                learner(names::EVAL_FALLS, "falls", false),
            ),
        },
        Plot {
            file: REAL_TRANSITIONS,
            caption: "Real transitions the learner has ingested into its replay buffer, and the recorder has \
                      written to MCAP.",
            chart: chart(
                "Real transitions",
                TIME,
                "transitions",
                [
                    learner(names::INGESTED, "learner", false),
                    over_time(&r.metrics, Role::Recorder, names::RECORDED, "recorder", true, t0),
                ]
                .concat(),
            ),
        },
        Plot {
            file: PPO_POLICY_LOSS,
            caption: "PPO's clipped surrogate loss of the update that made each policy version (of the versions \
                      the learner reported: it reports once a second).",
            chart: chart(
                "PPO surrogate loss",
                POLICY_VERSION,
                "loss",
                vec![by_policy_version(&r.metrics, names::LOSS_POLICY, "policy loss", Reduce::Last)],
            ),
        },
        Plot {
            file: PPO_VALUE_LOSS,
            caption: "PPO's value loss of the update that made each policy version (of the versions the learner \
                      reported: it reports once a second).",
            chart: chart(
                "PPO value loss",
                POLICY_VERSION,
                "loss",
                vec![by_policy_version(&r.metrics, names::LOSS_VALUE, "value loss", Reduce::Last)],
            ),
        },
    ]
}

/// `(policy version, value)` of the Fig. 5 rows, a missing value as NaN (a break).
fn fig5_points(r: &RunRecords, value: impl Fn(&super::data::Fig5Row) -> Option<f64>) -> Vec<(f64, f64)> {
    let mut points: Vec<(f64, f64)> =
        r.fig5.iter().map(|row| (row.policy_version as f64, value(row).unwrap_or(f64::NAN))).collect();
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    points
}

/// `metric` of every process of `role` against seconds since `t0_ms`: one series, or one
/// per process (named after it) when several reported it. A report without the metric
/// adds no point; a null value breaks the line.
fn over_time(lines: &[MetricsLine], role: Role, metric: &str, name: &str, dashed: bool, t0_ms: u64) -> Vec<Series> {
    let mut by_id: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    for l in lines.iter().filter(|l| l.role == role.as_str()) {
        if let Some(v) = l.scalars.get(metric) {
            let t = l.unix_ms.saturating_sub(t0_ms) as f64 / 1000.0;
            by_id.entry(&l.id).or_default().push((t, v.unwrap_or(f64::NAN)));
        }
    }
    let several = by_id.len() > 1;
    by_id
        .into_iter()
        .map(|(id, mut points)| {
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            let name = if several { format!("{name} ({id})") } else { name.to_owned() };
            Series { name, points, dashed }
        })
        .collect()
}

/// How the reports of one policy version make its one value.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Reduce {
    /// The mean of the finite values (a quantity that moves while the version stands).
    Mean,
    /// The last value (a quantity fixed when the version was made).
    Last,
}

/// The learner's `metric` by its policy version (`learner/policy_version`, else the
/// report's step).
fn by_policy_version(lines: &[MetricsLine], metric: &str, name: &str, reduce: Reduce) -> Series {
    let mut by_version: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for l in lines.iter().filter(|l| l.role == Role::Learner.as_str()) {
        if let Some(v) = l.scalars.get(metric) {
            let version = match l.scalars.get(names::LEARNER_POLICY_VERSION) {
                Some(Some(x)) if *x >= 0.0 => *x as u64,
                _ => l.step,
            };
            by_version.entry(version).or_default().push(v.unwrap_or(f64::NAN));
        }
    }
    let points = by_version
        .into_iter()
        .map(|(version, values)| {
            let value = match reduce {
                Reduce::Last => values.last().copied().unwrap_or(f64::NAN),
                Reduce::Mean => {
                    let finite: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
                    if finite.is_empty() {
                        f64::NAN
                    } else {
                        finite.iter().sum::<f64>() / finite.len() as f64
                    }
                }
            };
            (version as f64, value)
        })
        .collect();
    Series { name: name.to_owned(), points, dashed: false }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::data::Fig5Row;

    fn line(unix_ms: u64, role: &str, id: &str, step: u64, scalars: &[(&str, Option<f64>)]) -> MetricsLine {
        MetricsLine {
            unix_ms,
            role: role.into(),
            id: id.into(),
            step,
            scalars: scalars.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect(),
        }
    }

    fn plot<'p>(plots: &'p [Plot], file: &str) -> &'p Plot {
        plots.iter().find(|p| p.file == file).unwrap()
    }

    /// Reports whose values say where they come from: time t s -> transitions 100 t,
    /// version v -> surrogate loss -v, model error 0.1 v + the report's tenth of a second.
    fn records() -> RunRecords {
        let mut metrics = Vec::new();
        for t in 0..6u64 {
            let version = t / 2;
            let mut scalars = vec![
                (names::INGESTED, Some(100.0 * t as f64)),
                (names::LEARNER_POLICY_VERSION, Some(version as f64)),
                (names::WM_RELATIVE_ERROR, Some(0.1 * version as f64 + 0.01 * (t % 2) as f64)),
            ];
            // As the learner: no PPO losses before the first update.
            if version > 0 {
                scalars.push((names::LOSS_POLICY, Some(-(version as f64))));
            }
            metrics.push(line(10_000 + 1000 * t, "learner", "learner", version, &scalars));
            metrics.push(line(
                10_500 + 1000 * t,
                "recorder",
                "recorder",
                0,
                &[(names::RECORDED, Some(90.0 * t as f64))],
            ));
        }
        metrics.push(line(9_000, "actor", "actor-0", 0, &[(names::INGESTED, Some(1e9))]));
        let fig5 = vec![
            Fig5Row { policy_version: 3, imagined_reward_per_step: Some(0.5), real_reward_per_step: None },
            Fig5Row { policy_version: 1, imagined_reward_per_step: Some(0.2), real_reward_per_step: Some(0.1) },
        ];
        RunRecords { metrics, fig5, skipped: vec![] }
    }

    #[test]
    fn every_file_has_a_plot_in_order() {
        let files: Vec<&str> = plots(&RunRecords::default()).iter().map(|p| p.file).collect();
        assert_eq!(files, PLOT_FILES);
        assert!(plots(&RunRecords::default()).iter().all(|p| !p.chart.has_data()));
    }

    #[test]
    fn series_over_time_start_at_the_first_report_of_any_process_and_keep_their_role() {
        let p = plots(&records());
        let s = &plot(&p, REAL_TRANSITIONS).chart.series;
        // The actor's report (at 9 s) is the run's first: t0. Its INGESTED is not the learner's.
        assert_eq!(s[0].name, "learner");
        assert_eq!(s[0].points[..2], [(1.0, 0.0), (2.0, 100.0)]);
        assert!(s[0].points.iter().all(|p| p.1 < 1e9));
        assert_eq!((s[1].name.as_str(), s[1].dashed, s[1].points[1]), ("recorder", true, (2.5, 90.0)));
    }

    #[test]
    fn by_policy_version_a_moving_value_is_averaged_and_an_update_value_taken_once() {
        let p = plots(&records());
        let error = &plot(&p, FIG5_MODEL_ERROR).chart.series[0].points;
        assert_eq!(error.len(), 3);
        for (v, (x, y)) in error.iter().enumerate() {
            assert_eq!(*x, v as f64);
            assert!((y - (0.1 * v as f64 + 0.005)).abs() < 1e-12, "{error:?}");
        }
        // Version 0 made no update: no loss, no point.
        assert_eq!(plot(&p, PPO_POLICY_LOSS).chart.series[0].points, [(1.0, -1.0), (2.0, -2.0)]);
        assert!(!plot(&p, PPO_VALUE_LOSS).chart.has_data());
    }

    #[test]
    fn fig5_rows_are_plotted_by_version_with_a_missing_half_as_a_gap() {
        let p = plots(&records());
        let s = &plot(&p, FIG5_REWARD).chart.series;
        assert_eq!(s[0].points, [(1.0, 0.2), (3.0, 0.5)]);
        assert_eq!(s[1].points[0], (1.0, 0.1));
        assert!(s[1].points[1].1.is_nan());
        assert!(s[1].dashed && !s[0].dashed);
    }

    #[test]
    fn several_processes_of_a_role_get_a_series_each() {
        let metrics = vec![
            line(0, "learner", "a", 0, &[(names::EVAL_FALLS, Some(1.0))]),
            line(1000, "learner", "b", 0, &[(names::EVAL_FALLS, None)]),
        ];
        let p = plots(&RunRecords { metrics, ..Default::default() });
        let s = &plot(&p, EVAL_FALLS).chart.series;
        assert_eq!((s[0].name.as_str(), s[1].name.as_str()), ("falls (a)", "falls (b)"));
        assert!(s[1].points[0].1.is_nan());
    }
}
