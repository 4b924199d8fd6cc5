//! The launcher's record of every metrics report of a run, in its run folder:
//! `metrics.jsonl` (one [`MetricsLine`] per report, for scripts and `rwm report`) and
//! TensorBoard event files in `tb/` (one series per process and metric, tagged
//! `<role>/<id>/<metric>`), so that a run's curves outlive the live dashboard.
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use rwm_protocol::metrics::MetricsMessage;
use serde::{Deserialize, Serialize};

use crate::tensorboard::{self, EventWriter};

/// The JSON-lines file of every report, in the run folder.
pub(crate) const METRICS_FILE: &str = "metrics.jsonl";
/// The TensorBoard folder, in the run folder.
pub(crate) const TENSORBOARD_DIR: &str = "tb";
/// What is buffered reaches the files at least this often: a killed launcher loses at
/// most this much.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// One line of `metrics.jsonl`: a report as the launcher received it. A non-finite scalar
/// is `null` (JSON has no NaN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct MetricsLine {
    /// The report's wall time, ms since the Unix epoch.
    pub(crate) unix_ms: u64,
    /// The reporting process's role, as its key says.
    pub(crate) role: String,
    /// The reporting process's id, as its key says.
    pub(crate) id: String,
    /// The process's own step (environment steps, updates, ...).
    pub(crate) step: u64,
    /// The scalars, by metric name.
    pub(crate) scalars: BTreeMap<String, Option<f64>>,
}

impl MetricsLine {
    /// The line of report `m` from `role`/`id`.
    pub(crate) fn of(role: &str, id: &str, m: &MetricsMessage) -> Self {
        MetricsLine {
            unix_ms: m.unix_ms,
            role: role.to_owned(),
            id: id.to_owned(),
            step: m.step,
            scalars: m.scalars.iter().map(|(k, v)| (k.clone(), v.is_finite().then_some(*v))).collect(),
        }
    }
}

/// The TensorBoard tag of metric `name` of `role`/`id` (a name's own `/` are kept, so
/// TensorBoard groups by role).
pub(crate) fn tag(role: &str, id: &str, name: &str) -> String {
    format!("{role}/{id}/{name}")
}

/// The open files of a run's metrics.
pub(crate) struct RunMetrics {
    jsonl: BufWriter<File>,
    tb: EventWriter<BufWriter<File>>,
    last_flush: Instant,
    /// The first write error, reported once; the files are left alone after it.
    failed: bool,
}

impl RunMetrics {
    /// Creates `metrics.jsonl` and a new event file in `tb/` in `run_dir`.
    pub(crate) fn create(run_dir: &Path) -> anyhow::Result<(Self, PathBuf)> {
        let path = run_dir.join(METRICS_FILE);
        let jsonl = File::options()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let tb_dir = run_dir.join(TENSORBOARD_DIR);
        std::fs::create_dir_all(&tb_dir).with_context(|| format!("cannot create {}", tb_dir.display()))?;
        let now_ms = rwm_protocol::metrics::unix_ms();
        let tb_path = tb_dir.join(tensorboard::file_name(now_ms / 1000, &hostname()));
        let tb_file = File::create(&tb_path).with_context(|| format!("cannot create {}", tb_path.display()))?;
        let tb = EventWriter::new(BufWriter::new(tb_file), now_ms as f64 / 1000.0)
            .with_context(|| format!("cannot write {}", tb_path.display()))?;
        let files = RunMetrics { jsonl: BufWriter::new(jsonl), tb, last_flush: Instant::now(), failed: false };
        Ok((files, tb_path))
    }

    /// Appends report `m` of `role`/`id` to both files (flushed when due).
    pub(crate) fn record(&mut self, role: &str, id: &str, m: &MetricsMessage) {
        if self.failed {
            return;
        }
        let line = MetricsLine::of(role, id, m);
        let wall_time = m.unix_ms as f64 / 1000.0;
        let step = i64::try_from(m.step).unwrap_or(i64::MAX);
        let written = serde_json::to_string(&line)
            .map_err(std::io::Error::other)
            .and_then(|text| writeln!(self.jsonl, "{text}"))
            .and_then(|()| {
                m.scalars
                    .iter()
                    .try_for_each(|(name, v)| self.tb.scalar(wall_time, step, &tag(role, id, name), *v as f32))
            });
        self.check(written);
        self.flush_if_due();
    }

    /// Flushes both files if the last flush is [`FLUSH_EVERY`] old.
    pub(crate) fn flush_if_due(&mut self) {
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush();
        }
    }

    /// Flushes both files now.
    pub(crate) fn flush(&mut self) {
        if self.failed {
            return;
        }
        let flushed = self.jsonl.flush().and_then(|()| self.tb.flush());
        self.check(flushed);
        self.last_flush = Instant::now();
    }

    fn check(&mut self, result: std::io::Result<()>) {
        if let Err(e) = result {
            eprintln!("\nrwm: writing the run's metrics files failed ({e}); they stop here");
            self.failed = true;
        }
    }
}

/// This machine's name, for the event file's name ("localhost" when unknown).
fn hostname() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let name: String = name.trim().chars().filter(|c| c.is_ascii_alphanumeric() || "-_.".contains(*c)).collect();
    if name.is_empty() {
        "localhost".into()
    } else {
        name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_keeps_the_report_and_writes_non_finite_scalars_as_null() {
        let mut m = MetricsMessage::now("learner", "claimed", 42, [("losses/value".to_owned(), 0.5)].into());
        m.scalars.insert("losses/policy".into(), f64::NAN);
        m.scalars.insert("charts/x".into(), f64::INFINITY);
        let line = MetricsLine::of("learner", "learner", &m);
        let text = serde_json::to_string(&line).unwrap();
        assert_eq!(
            text,
            format!(
                r#"{{"unix_ms":{},"role":"learner","id":"learner","step":42,"scalars":{{"charts/x":null,"losses/policy":null,"losses/value":0.5}}}}"#,
                m.unix_ms
            )
        );
        assert_eq!(serde_json::from_str::<MetricsLine>(&text).unwrap(), line);
    }

    #[test]
    fn both_files_hold_every_report() {
        let dir = tempfile::tempdir().unwrap();
        let (mut files, tb) = RunMetrics::create(dir.path()).unwrap();
        let m = MetricsMessage::now("actor", "a0", 7, [("actors/episodes".to_owned(), 3.0)].into());
        files.record("actor", "a0", &m);
        files.record("actor", "a0", &m);
        files.flush();
        let text = std::fs::read_to_string(dir.path().join(METRICS_FILE)).unwrap();
        assert_eq!(text.lines().count(), 2);
        assert!(tb.starts_with(dir.path().join(TENSORBOARD_DIR)));
        assert!(tb.file_name().unwrap().to_str().unwrap().starts_with("events.out.tfevents."));
        let bytes = std::fs::read(&tb).unwrap();
        let tag = tag("actor", "a0", "actors/episodes");
        assert_eq!(bytes.windows(tag.len()).filter(|w| *w == tag.as_bytes()).count(), 2);
    }
}
