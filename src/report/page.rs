//! The report's front page, `index.html` in the run folder: the run's summary, its plots
//! (the SVG files beside it, each with what it shows), and where the raw series are for
//! TensorBoard and scripts. Plain HTML with no script or style sheet from elsewhere, so
//! that it opens from disk on a machine without a network.
use std::fmt::Write as _;

use super::charts::Plot;
use super::data::Skipped;
use super::summary::RunSummary;
use super::svg::escape;
use crate::run_metrics::{METRICS_FILE, TENSORBOARD_DIR};

/// The page of run `name`, whose plots are in the folder `plots_dir` beside it.
pub(crate) fn index_html(
    name: &str,
    summary: &RunSummary,
    plots: &[Plot],
    skipped: &[Skipped],
    plots_dir: &str,
) -> String {
    let mut s = String::new();
    let name = escape(name);
    let _ = writeln!(s, "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">");
    let _ = writeln!(s, "<title>rwm run {name}</title>");
    s.push_str(
        "<style>body{font-family:sans-serif;max-width:940px;margin:2em auto;padding:0 1em}\
         td,th{padding:2px 12px 2px 0;text-align:left}figure{margin:2em 0}img{max-width:100%}\
         figcaption{color:#444}code{background:#f2f2f2;padding:0 3px}</style>\n</head>\n<body>\n",
    );
    let _ = writeln!(s, "<h1>rwm run {name}</h1>");
    let opt = |v: Option<f64>, digits: usize| v.map_or("&ndash;".to_owned(), |v| format!("{v:.digits$}"));
    let rows = [
        ("metrics reports", summary.reports.to_string()),
        ("reported for", format!("{:.0} s", summary.reported_s)),
        ("real transitions (learner)", opt(summary.real_transitions, 0)),
        ("policy version", opt(summary.policy_version, 0)),
        ("last evaluation score", opt(summary.last_eval_score, 3)),
        ("best evaluation score", opt(summary.best_eval_score, 3)),
        ("policy versions with imagined and true reward", summary.fig5_versions.to_string()),
        ("newest imagined &minus; true reward per step", opt(summary.last_imagination_gap, 4)),
    ];
    s.push_str("<table>\n");
    for (what, value) in rows {
        let _ = writeln!(s, "<tr><th>{what}</th><td>{value}</td></tr>");
    }
    s.push_str("</table>\n");
    let _ = writeln!(
        s,
        "<p>Every report of every process: <a href=\"{METRICS_FILE}\">{METRICS_FILE}</a> (one JSON object a line) and \
         TensorBoard event files in <a href=\"{TENSORBOARD_DIR}/\">{TENSORBOARD_DIR}/</a> \
         (<code>tensorboard --logdir {TENSORBOARD_DIR}</code> in this folder).</p>"
    );
    for f in skipped {
        let lines: Vec<String> = f.lines.iter().map(ToString::to_string).collect();
        let _ = writeln!(
            s,
            "<p>Left out of {}: line(s) {} did not parse (a process stopped mid-write?).</p>",
            escape(&f.file),
            lines.join(", ")
        );
    }
    for p in plots {
        let src = format!("{}/{}", escape(plots_dir), p.file);
        let _ = writeln!(s, "<figure>\n<h2>{}</h2>", escape(&p.chart.title));
        let _ = writeln!(s, "<a href=\"{src}\"><img src=\"{src}\" alt=\"{}\"></a>", escape(&p.chart.title));
        let empty = if p.chart.has_data() { "" } else { " No data in this run yet." };
        let _ = writeln!(s, "<figcaption>{}{empty}</figcaption>\n</figure>", escape(p.caption));
    }
    s.push_str("</body>\n</html>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::charts::{plots, PLOT_FILES};
    use crate::report::data::RunRecords;

    #[test]
    fn the_page_shows_every_plot_and_links_the_raw_series() {
        let skipped = [Skipped { file: METRICS_FILE.into(), lines: vec![3, 9] }];
        let summary = RunSummary { real_transitions: Some(1234.0), ..Default::default() };
        let html = index_html("17 <a>", &summary, &plots(&RunRecords::default()), &skipped, "report");
        for file in PLOT_FILES {
            assert!(html.contains(&format!("<img src=\"report/{file}\"")), "{file} missing:\n{html}");
        }
        assert!(html.contains("rwm run 17 &lt;a&gt;"));
        assert!(html.contains("<td>1234</td>") && html.contains("<td>&ndash;</td>"));
        assert!(html.contains("href=\"metrics.jsonl\"") && html.contains("tensorboard --logdir tb"));
        assert!(html.contains("Left out of metrics.jsonl: line(s) 3, 9"));
        assert_eq!(html.matches("No data in this run yet.").count(), PLOT_FILES.len());
    }
}
