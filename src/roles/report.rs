//! `rwm report RUN_DIR`: writes the plots of a cluster run and the page linking them into
//! its run folder (the `report` module does the work), then names them on stderr and prints
//! a JSON summary on stdout.
use std::path::PathBuf;

/// `rwm report` arguments.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ReportArgs {
    /// The run folder `rwm launch` wrote (runs/<t>/): its metrics.jsonl and
    /// checkpoints/imagination_vs_reality.jsonl are plotted
    pub(crate) run_dir: PathBuf,
}

/// Writes the report of `args.run_dir`.
pub(crate) fn run(args: ReportArgs) -> anyhow::Result<()> {
    let w = crate::report::write(&args.run_dir)?;
    eprintln!(
        "rwm: report of {} ({} reports over {:.0} s): {} plots in {}, open {}",
        args.run_dir.display(),
        w.summary.reports,
        w.summary.reported_s,
        w.plots.len(),
        args.run_dir.join(crate::report::PLOTS_DIR).display(),
        w.index.display()
    );
    if !w.empty.is_empty() {
        eprintln!("rwm: no data yet for {} (a run too short for a policy or an evaluation?)", w.empty.join(", "));
    }
    if w.skipped_lines > 0 {
        eprintln!("rwm: {} line(s) of the run's files did not parse and were left out", w.skipped_lines);
    }
    println!("{}", serde_json::to_string(&w)?);
    Ok(())
}
