//! `rwm report`: a cluster run as plots. It reads what the run folder already holds (the
//! launcher's `metrics.jsonl`, the learner's `imagination_vs_reality.jsonl`) and writes
//! SVG charts into `report/` and a page linking them, `index.html`, into the run folder;
//! `rwm launch` writes it at the end of every run.
//!
//! - [`data`]: the run folder's records, read and parsed;
//! - [`charts`]: the plots of those records (pure);
//! - [`summary`]: the numbers the page opens with;
//! - [`svg`]: a line chart as an SVG document;
//! - [`page`]: the `index.html` around the plots.
mod charts;
mod data;
mod page;
mod summary;
mod svg;

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

/// The page of the report, in the run folder.
pub(crate) const INDEX: &str = "index.html";
/// The folder of the SVG files, in the run folder.
pub(crate) const PLOTS_DIR: &str = "report";

/// What [`write`] wrote.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct Written {
    /// The page.
    pub(crate) index: PathBuf,
    /// Every plot, in the page's order.
    pub(crate) plots: Vec<PathBuf>,
    /// The plots with nothing to show yet (a run too short for a policy or an evaluation).
    pub(crate) empty: Vec<&'static str>,
    /// What the run came to.
    pub(crate) summary: summary::RunSummary,
    /// Lines of the run's files that did not parse and were left out.
    pub(crate) skipped_lines: usize,
}

/// Writes the report of the run in `run_dir` (its plots and page replace an earlier report's).
pub(crate) fn write(run_dir: &Path) -> anyhow::Result<Written> {
    let records = data::RunRecords::read(run_dir)?;
    let plots = charts::plots(&records);
    let out = run_dir.join(PLOTS_DIR);
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut written = Vec::with_capacity(plots.len());
    for p in &plots {
        let path = out.join(p.file);
        std::fs::write(&path, p.chart.to_svg()).with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    let summary = summary::RunSummary::of(&records);
    let name = run_dir.canonicalize().unwrap_or_else(|_| run_dir.to_owned());
    let name = name.file_name().map_or_else(|| run_dir.display().to_string(), |n| n.to_string_lossy().into_owned());
    let index = run_dir.join(INDEX);
    std::fs::write(&index, page::index_html(&name, &summary, &plots, &records.skipped, PLOTS_DIR))
        .with_context(|| format!("cannot write {}", index.display()))?;
    Ok(Written {
        index,
        plots: written,
        empty: plots.iter().filter(|p| !p.chart.has_data()).map(|p| p.file).collect(),
        summary,
        skipped_lines: records.skipped.iter().map(|s| s.lines.len()).sum(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::charts::PLOT_FILES;
    use crate::run_metrics::RunMetrics;
    use rwm_protocol::metrics::{names, MetricsMessage};

    /// The launcher's own writer feeds the report: what `RunMetrics` records, `write` plots.
    #[test]
    fn a_run_folder_written_by_the_launchers_recorder_becomes_a_report() {
        let dir = tempfile::tempdir().unwrap();
        let (mut files, _) = RunMetrics::create(dir.path()).unwrap();
        for k in 0..3u64 {
            let scalars = [(names::INGESTED.to_owned(), 100.0 * k as f64)].into();
            files.record("learner", "learner", &MetricsMessage::now("learner", "learner", k, scalars));
        }
        files.flush();
        let w = write(dir.path()).unwrap();
        assert_eq!(w.index, dir.path().join(INDEX));
        assert_eq!(w.plots.len(), PLOT_FILES.len());
        for (path, file) in w.plots.iter().zip(PLOT_FILES) {
            assert_eq!(path, &dir.path().join(PLOTS_DIR).join(file));
            assert!(std::fs::read_to_string(path).unwrap().starts_with("<svg"));
        }
        assert!(!w.empty.contains(&charts::REAL_TRANSITIONS), "{:?}", w.empty);
        assert!(w.empty.contains(&charts::FIG5_REWARD));
        assert_eq!((w.summary.reports, w.summary.real_transitions), (3, Some(200.0)));
        let transitions = std::fs::read_to_string(dir.path().join(PLOTS_DIR).join(charts::REAL_TRANSITIONS)).unwrap();
        assert!(transitions.contains("<polyline"), "{transitions}");
        assert!(std::fs::read_to_string(&w.index).unwrap().contains(charts::REAL_TRANSITIONS));
    }
}
