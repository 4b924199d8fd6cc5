//! A run folder's records as `rwm report` reads them: the launcher's `metrics.jsonl`
//! (every metrics report of the run, [`MetricsLine`]) and the learner's
//! `checkpoints/imagination_vs_reality.jsonl` (one [`Fig5Row`] per policy version that was
//! both trained on in imagination and evaluated in the true simulator, paper Fig. 5).
use std::path::Path;

use anyhow::Context;
use serde::de::DeserializeOwned;
use serde::Deserialize;

use crate::run_metrics::{MetricsLine, METRICS_FILE};

/// One line of `imagination_vs_reality.jsonl`, as the learner writes it
/// (`rwm_learner::runner::IMAGINATION_VS_REALITY`). A non-finite value was written as
/// `null`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub(crate) struct Fig5Row {
    /// The policy version both halves are of.
    pub(crate) policy_version: u64,
    /// Mean reward per step of the imagined rollouts PPO trained this version on.
    pub(crate) imagined_reward_per_step: Option<f64>,
    /// Mean reward per step of this version's evaluation in the true simulator.
    pub(crate) real_reward_per_step: Option<f64>,
}

/// Lines of a file that did not parse and were left out: a launcher or learner killed
/// mid-write leaves a partial last line.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Skipped {
    /// The file, relative to the run folder.
    pub(crate) file: String,
    /// 1-based numbers of the lines left out.
    pub(crate) lines: Vec<usize>,
}

/// What `rwm report` reads of a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct RunRecords {
    /// Every metrics report, in the order the launcher received them.
    pub(crate) metrics: Vec<MetricsLine>,
    /// Imagined beside true reward, per policy version, in the order written.
    pub(crate) fig5: Vec<Fig5Row>,
    /// Lines that were left out, per file (only files with some).
    pub(crate) skipped: Vec<Skipped>,
}

/// The Fig. 5 file, relative to the run folder.
pub(crate) fn fig5_file() -> String {
    format!("checkpoints/{}", rwm_learner::runner::IMAGINATION_VS_REALITY)
}

impl RunRecords {
    /// Reads both files of `run_dir`; either may be missing (a run stopped before the first
    /// policy has no Fig. 5 file), not both.
    pub(crate) fn read(run_dir: &Path) -> anyhow::Result<RunRecords> {
        if !run_dir.is_dir() {
            anyhow::bail!("{} is not a folder: pass a run folder `rwm launch` wrote (runs/<t>/)", run_dir.display());
        }
        let metrics_text = read_optional(&run_dir.join(METRICS_FILE))?;
        let fig5_name = fig5_file();
        let fig5_text = read_optional(&run_dir.join(&fig5_name))?;
        if metrics_text.is_none() && fig5_text.is_none() {
            anyhow::bail!(
                "{} has neither {METRICS_FILE} nor {fig5_name}: is it a run folder of `rwm launch` (runs/<t>/)?",
                run_dir.display()
            );
        }
        Ok(RunRecords::parse(metrics_text.as_deref().unwrap_or(""), fig5_text.as_deref().unwrap_or("")))
    }

    /// The records in the two files' texts.
    pub(crate) fn parse(metrics_text: &str, fig5_text: &str) -> RunRecords {
        let (metrics, bad_metrics) = json_lines::<MetricsLine>(metrics_text);
        let (fig5, bad_fig5) = json_lines::<Fig5Row>(fig5_text);
        let skipped = [(METRICS_FILE.to_owned(), bad_metrics), (fig5_file(), bad_fig5)]
            .into_iter()
            .filter(|(_, lines)| !lines.is_empty())
            .map(|(file, lines)| Skipped { file, lines })
            .collect();
        RunRecords { metrics, fig5, skipped }
    }
}

/// The file's text, `None` when it does not exist.
fn read_optional(path: &Path) -> anyhow::Result<Option<String>> {
    match std::fs::read_to_string(path) {
        Ok(text) => Ok(Some(text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
    }
}

/// The lines of `text` that parse as `T`, and the numbers of those that do not (blank
/// lines are neither).
fn json_lines<T: DeserializeOwned>(text: &str) -> (Vec<T>, Vec<usize>) {
    let (mut parsed, mut bad) = (Vec::new(), Vec::new());
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        match serde_json::from_str(line) {
            Ok(v) => parsed.push(v),
            Err(_) => bad.push(i + 1),
        }
    }
    (parsed, bad)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A line exactly as the learner writes it (learner/src/runner.rs, `pair`).
    const FIG5_LINE: &str = r#"{"gap":0.01,"imagined_reward_per_step":0.31,"policy_version":4,"real_episodes":16,"real_falls":0,"real_reward_per_step":0.3,"real_score":0.5}"#;

    #[test]
    fn both_files_parse_and_a_cut_last_line_is_skipped_and_named() {
        let metrics = concat!(
            r#"{"unix_ms":1000,"role":"learner","id":"learner","step":0,"scalars":{"learner/transitions":10.0}}"#,
            "\n\n",
            r#"{"unix_ms":2000,"role":"learner","id":"learner","step":1,"scalars":{"losses/policy":null}}"#,
            "\n",
            r#"{"unix_ms":3000,"role":"lea"#,
        );
        let r = RunRecords::parse(metrics, &format!("{FIG5_LINE}\n{{\"policy_version\":5,\"imag"));
        assert_eq!(r.metrics.len(), 2);
        assert_eq!(r.metrics[1].scalars["losses/policy"], None);
        assert_eq!(
            r.fig5,
            [Fig5Row { policy_version: 4, imagined_reward_per_step: Some(0.31), real_reward_per_step: Some(0.3) }]
        );
        assert_eq!(
            r.skipped,
            [
                Skipped { file: METRICS_FILE.into(), lines: vec![4] },
                Skipped { file: "checkpoints/imagination_vs_reality.jsonl".into(), lines: vec![2] },
            ]
        );
    }

    #[test]
    fn a_folder_without_either_file_is_refused_naming_both() {
        let dir = tempfile::tempdir().unwrap();
        let e = RunRecords::read(dir.path()).unwrap_err().to_string();
        assert!(e.contains("metrics.jsonl") && e.contains("imagination_vs_reality.jsonl"), "{e}");
        let e = RunRecords::read(&dir.path().join("nope")).unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("not a folder"), "{e}");
        std::fs::write(dir.path().join(METRICS_FILE), "").unwrap();
        assert_eq!(RunRecords::read(dir.path()).unwrap(), RunRecords::default());
    }
}
