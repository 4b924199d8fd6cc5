//! The pure state of `rwm metrics`: what was received, per process and for the cluster.
//!
//! Events come in (a metrics report or a liveliness change, each with the time it was
//! received, in seconds since the view started) and the [`Board`] keeps, per process,
//! its liveness, latest step and scalars and a ring buffer of each scalar's history;
//! every [`Board::tick`] it samples cluster-wide series (one per role and metric name,
//! summed or averaged over that role's processes, see [`Aggregate`]). Drawing reads
//! [`Board::rows`], [`Board::plotted_series`] and [`Board::process`]; nothing here knows
//! zenoh or the terminal, so the tests feed events by hand.
use std::collections::{BTreeMap, VecDeque};

use rwm_protocol::metrics::{names, MetricsMessage};
use rwm_protocol::{Keys, Role};

/// Points kept per series (default 300: five minutes of cluster series at one point a second).
pub(crate) const HISTORY: usize = 300;
/// Seconds without a report after which a process is stale: its rates and means no
/// longer count in the cluster series (a zenoh session notices a dead peer after 10 s).
pub(crate) const STALE_AFTER_S: f64 = 10.0;
/// Seconds between two points of the cluster series (default 1).
pub(crate) const SAMPLE_PERIOD_S: f64 = 1.0;

/// Any other series whose name starts with one of these is plotted after the main ones,
/// so that new metrics show up without code changes.
const PLOTTED_PREFIXES: [&str; 3] = ["losses/", "charts/", "errors/"];

/// Counters: totals since a process started, summed over every process of a role, gone
/// ones included (their totals still stand).
const COUNTERS: [&str; 9] = [
    names::TRANSITIONS_SENT,
    names::BATCHES_SENT,
    names::EPISODES,
    names::RECORDED,
    names::GAPS,
    names::DUPLICATES,
    names::BYTES_WRITTEN,
    names::FILES,
    names::INGESTED,
];

/// One thing that happened, as the zenoh callbacks hand it over.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Event {
    /// A sample on `metrics/<role>/<id>`: the key and the raw payload.
    Metrics {
        /// The sample's key expression.
        key: String,
        /// The JSON bytes.
        payload: Vec<u8>,
    },
    /// A liveliness token appeared (`alive`) or went away, on `alive/<role>/<id>`.
    Liveliness {
        /// The token's key expression.
        key: String,
        /// `true` for a Put (alive), `false` for a Delete (gone).
        alive: bool,
    },
}

/// A metrics message that decoded, with the process it belongs to.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Report {
    /// The key it came on.
    pub(crate) key: String,
    /// Role, from the key (or from the message when the key names no known role).
    pub(crate) role: String,
    /// Process id, likewise.
    pub(crate) id: String,
    /// The message.
    pub(crate) message: MetricsMessage,
}

/// Decodes a metrics sample; the error says what was wrong, with the key.
pub(crate) fn decode_report(keys: &Keys, key: &str, payload: &[u8]) -> Result<Report, String> {
    let message = MetricsMessage::from_bytes(payload).map_err(|e| format!("bad metrics message on {key}: {e}"))?;
    let (role, id) = match keys.role_and_id(key) {
        Some((role, id)) => (role.as_str().to_owned(), id.to_owned()),
        // A client of another language may use a role rwm does not know: trust the message.
        None if !message.role.is_empty() && !message.id.is_empty() => (message.role.clone(), message.id.clone()),
        None => return Err(format!("metrics message on {key} names no role and id")),
    };
    Ok(Report { key: key.to_owned(), role, id, message })
}

/// Whether the process has a liveliness token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Liveness {
    /// No token seen (a process that publishes metrics without one, or not yet heard).
    Unknown,
    /// Its token is there.
    Alive,
    /// Its token went away: the process left or crashed.
    Gone,
}

impl Liveness {
    /// The word shown in the table.
    pub(crate) fn as_str(self) -> &'static str {
        match self {
            Liveness::Unknown => "?",
            Liveness::Alive => "alive",
            Liveness::Gone => "gone",
        }
    }
}

/// A bounded history of `(time s, value)` points; the oldest falls out first.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Ring {
    points: VecDeque<(f64, f64)>,
    capacity: usize,
}

impl Ring {
    /// An empty ring of `capacity` points (at least 1).
    pub(crate) fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Ring { points: VecDeque::with_capacity(capacity), capacity }
    }
    /// Appends a point, dropping the oldest when full.
    pub(crate) fn push(&mut self, t: f64, v: f64) {
        if self.points.len() == self.capacity {
            self.points.pop_front();
        }
        self.points.push_back((t, v));
    }
    /// The values, oldest first.
    pub(crate) fn values(&self) -> impl DoubleEndedIterator<Item = f64> + ExactSizeIterator + '_ {
        self.points.iter().map(|p| p.1)
    }
    /// The newest value.
    pub(crate) fn last(&self) -> Option<f64> {
        self.points.back().map(|p| p.1)
    }
    /// `(min, max)` of the finite values, `None` if there are none.
    pub(crate) fn min_max(&self) -> Option<(f64, f64)> {
        self.values().filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
    }
}

/// How a cluster series combines the processes of one role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Aggregate {
    /// Rates (`*per_second`): summed over live, fresh processes (0 when none is).
    SumLive,
    /// Counters (totals since start, `errors/*`): summed over every process, gone ones too.
    SumAll,
    /// Everything else (losses, returns, versions): the mean over live, fresh processes.
    MeanLive,
}

impl Aggregate {
    /// The rule for a metric name.
    pub(crate) fn of(name: &str) -> Aggregate {
        if name.contains("per_second") {
            Aggregate::SumLive
        } else if COUNTERS.contains(&name) || name.starts_with("errors/") {
            Aggregate::SumAll
        } else {
            Aggregate::MeanLive
        }
    }
}

/// Identifies a process; orders rows by role (in [`Role::ALL`] order, unknown roles
/// last), then id.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub(crate) struct ProcessId {
    rank: usize,
    /// Role name as in keys.
    pub(crate) role: String,
    /// Process id.
    pub(crate) id: String,
}

impl ProcessId {
    /// The id of process `id` of role `role`.
    pub(crate) fn new(role: &str, id: &str) -> Self {
        let rank = Role::ALL.iter().position(|r| r.as_str() == role).unwrap_or(Role::ALL.len());
        ProcessId { rank, role: role.to_owned(), id: id.to_owned() }
    }
}

/// What is known of one process.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Process {
    /// Its liveliness.
    pub(crate) liveness: Liveness,
    /// When its last report arrived (s since the view started), `None` before the first.
    pub(crate) last_report_s: Option<f64>,
    /// Its step in the last report.
    pub(crate) step: u64,
    /// Reports received.
    pub(crate) reports: u64,
    /// The latest value of every scalar it ever reported.
    pub(crate) scalars: BTreeMap<String, f64>,
    /// The history of every scalar, one point per report.
    pub(crate) history: BTreeMap<String, Ring>,
}

impl Process {
    fn new() -> Self {
        Process {
            liveness: Liveness::Unknown,
            last_report_s: None,
            step: 0,
            reports: 0,
            scalars: BTreeMap::new(),
            history: BTreeMap::new(),
        }
    }
    /// Alive (or of unknown liveness) and reported within [`STALE_AFTER_S`].
    pub(crate) fn is_fresh(&self, now: f64) -> bool {
        self.liveness != Liveness::Gone && self.last_report_s.is_some_and(|t| now - t <= STALE_AFTER_S)
    }
}

/// One row of the process table.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RowView {
    /// Which process.
    pub(crate) pid: ProcessId,
    /// Its liveliness.
    pub(crate) liveness: Liveness,
    /// Seconds since its last report, `None` if it never reported.
    pub(crate) age_s: Option<f64>,
    /// Its step, `None` if it never reported.
    pub(crate) step: Option<u64>,
    /// The main scalars of its role, `(full name, value)`.
    pub(crate) main: Vec<(String, f64)>,
}

/// A cluster series to plot.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SeriesView<'a> {
    /// The role whose processes it combines.
    pub(crate) role: &'a str,
    /// The metric name.
    pub(crate) name: &'a str,
    /// How it combines them.
    pub(crate) aggregate: Aggregate,
    /// One point per [`SAMPLE_PERIOD_S`].
    pub(crate) ring: &'a Ring,
}

impl SeriesView<'_> {
    /// e.g. `charts/steps_per_second (Σ actor)`.
    pub(crate) fn label(&self) -> String {
        let how = match self.aggregate {
            Aggregate::SumLive | Aggregate::SumAll => "Σ ",
            Aggregate::MeanLive => "",
        };
        format!("{} ({how}{})", self.name, self.role)
    }
}

/// Everything `rwm metrics` has received, per process and for the cluster.
#[derive(Debug, Clone)]
pub(crate) struct Board {
    keys: Keys,
    roles: Vec<String>,
    capacity: usize,
    processes: BTreeMap<ProcessId, Process>,
    /// Cluster series by `(role, name)`.
    cluster: BTreeMap<(String, String), Ring>,
    last_sample_s: Option<f64>,
    /// Metrics messages that decoded.
    pub(crate) received: u64,
    /// Metrics messages that did not.
    pub(crate) bad: u64,
    /// What was wrong with the last bad one.
    pub(crate) last_error: Option<String>,
}

impl Board {
    /// An empty board for cluster `keys`, keeping only processes of `roles` (all if empty)
    /// and `capacity` points per series.
    pub(crate) fn new(keys: Keys, roles: Vec<String>, capacity: usize) -> Self {
        Board {
            keys,
            roles,
            capacity,
            processes: BTreeMap::new(),
            cluster: BTreeMap::new(),
            last_sample_s: None,
            received: 0,
            bad: 0,
            last_error: None,
        }
    }

    /// The cluster's keys.
    pub(crate) fn keys(&self) -> &Keys {
        &self.keys
    }

    /// Whether processes of `role` are shown.
    pub(crate) fn wants(&self, role: &str) -> bool {
        self.roles.is_empty() || self.roles.iter().any(|r| r == role)
    }

    /// Applies one event received at `now`; a bad message is counted, and its error returned.
    pub(crate) fn apply(&mut self, event: &Event, now: f64) -> Result<(), String> {
        match event {
            Event::Metrics { key, payload } => match decode_report(&self.keys, key, payload) {
                Ok(report) => {
                    self.on_report(&report, now);
                    Ok(())
                }
                Err(e) => {
                    self.on_bad(e.clone());
                    Err(e)
                }
            },
            Event::Liveliness { key, alive } => {
                self.on_liveliness(key, *alive);
                Ok(())
            }
        }
    }

    /// Records a decoded report.
    pub(crate) fn on_report(&mut self, report: &Report, now: f64) {
        if !self.wants(&report.role) {
            return;
        }
        self.received += 1;
        let capacity = self.capacity;
        let p = self.processes.entry(ProcessId::new(&report.role, &report.id)).or_insert_with(Process::new);
        p.last_report_s = Some(now);
        p.step = report.message.step;
        p.reports += 1;
        for (name, &v) in &report.message.scalars {
            p.scalars.insert(name.clone(), v);
            p.history.entry(name.clone()).or_insert_with(|| Ring::new(capacity)).push(now, v);
        }
    }

    /// Counts a message that did not decode.
    pub(crate) fn on_bad(&mut self, error: String) {
        self.bad += 1;
        self.last_error = Some(error);
    }

    /// Records a liveliness token appearing (`alive`) or going away on `key`; keys
    /// outside `alive/<role>/<id>` are ignored.
    pub(crate) fn on_liveliness(&mut self, key: &str, alive: bool) {
        let Some((role, id)) = self.keys.role_and_id(key) else { return };
        if !self.wants(role.as_str()) {
            return;
        }
        let p = self.processes.entry(ProcessId::new(role.as_str(), id)).or_insert_with(Process::new);
        p.liveness = if alive { Liveness::Alive } else { Liveness::Gone };
    }

    /// Samples the cluster series if [`SAMPLE_PERIOD_S`] passed since the last sample.
    pub(crate) fn tick(&mut self, now: f64) {
        if self.last_sample_s.is_some_and(|t| now - t < SAMPLE_PERIOD_S) {
            return;
        }
        self.last_sample_s = Some(now);
        // (role, name) -> (sum, count) over the processes that count for its aggregate.
        let mut acc: BTreeMap<(&str, &str), (f64, usize)> = BTreeMap::new();
        for (pid, p) in &self.processes {
            let fresh = p.is_fresh(now);
            for (name, &v) in &p.scalars {
                let e = acc.entry((pid.role.as_str(), name.as_str())).or_insert((0.0, 0));
                if fresh || Aggregate::of(name) == Aggregate::SumAll {
                    e.0 += v;
                    e.1 += 1;
                }
            }
        }
        for ((role, name), (sum, n)) in acc {
            let value = match Aggregate::of(name) {
                Aggregate::SumLive | Aggregate::SumAll => sum,
                Aggregate::MeanLive if n > 0 => sum / n as f64,
                Aggregate::MeanLive => continue,
            };
            let capacity = self.capacity;
            self.cluster
                .entry((role.to_owned(), name.to_owned()))
                .or_insert_with(|| Ring::new(capacity))
                .push(now, value);
        }
    }

    /// The process table, in role then id order.
    pub(crate) fn rows(&self, now: f64) -> Vec<RowView> {
        self.processes
            .iter()
            .map(|(pid, p)| RowView {
                pid: pid.clone(),
                liveness: p.liveness,
                age_s: p.last_report_s.map(|t| (now - t).max(0.0)),
                step: p.last_report_s.map(|_| p.step),
                main: main_scalars(&pid.role, &p.scalars),
            })
            .collect()
    }

    /// The processes, in table order.
    pub(crate) fn process_ids(&self) -> impl Iterator<Item = &ProcessId> {
        self.processes.keys()
    }

    /// One process.
    pub(crate) fn process(&self, pid: &ProcessId) -> Option<&Process> {
        self.processes.get(pid)
    }

    /// `(alive, gone, total)` process counts.
    pub(crate) fn counts(&self) -> (usize, usize, usize) {
        let alive = self.processes.values().filter(|p| p.liveness == Liveness::Alive).count();
        let gone = self.processes.values().filter(|p| p.liveness == Liveness::Gone).count();
        (alive, gone, self.processes.len())
    }

    /// The cluster series worth plotting, most important first: the main ones
    /// ([`names::DASHBOARD`]) when present, then any whose name has a plotted prefix.
    pub(crate) fn plotted_series(&self) -> Vec<SeriesView<'_>> {
        let mut ranked: Vec<(usize, SeriesView<'_>)> = self
            .cluster
            .iter()
            .filter_map(|((role, name), ring)| {
                let main = names::DASHBOARD.iter().position(|(r, n)| n == name && r.as_str() == role);
                let rank = main.or_else(|| {
                    PLOTTED_PREFIXES.iter().any(|p| name.starts_with(p)).then_some(names::DASHBOARD.len())
                })?;
                // errors/* only once there is an error to see.
                if name.starts_with("errors/") && ring.values().all(|v| v == 0.0) {
                    return None;
                }
                Some((rank, SeriesView { role, name, aggregate: Aggregate::of(name), ring }))
            })
            .collect();
        // Stable: ties keep (role, name) order.
        ranked.sort_by_key(|(rank, _)| *rank);
        ranked.into_iter().map(|(_, s)| s).collect()
    }
}

/// The scalars shown in the table for a process of `role`: its role's main names that
/// it reports, any non-zero `errors/*`, or else its first four scalars.
pub(crate) fn main_scalars(role: &str, scalars: &BTreeMap<String, f64>) -> Vec<(String, f64)> {
    let wanted: &[&str] = match role {
        "actor" => &[names::STEPS_PER_SECOND, names::EPISODES, names::EPISODE_RETURN, names::POLICY_VERSION],
        "learner" => &[names::INGESTED, names::LOSS_WORLD_MODEL, names::LOSS_POLICY, names::EVAL_SCORE],
        "recorder" => &[names::RECORDED, names::GAPS, names::DUPLICATES, names::FILES],
        "imaginer" => &[names::STEPS_PER_SECOND, names::IMAGINED_REWARD_PER_STEP],
        _ => &[],
    };
    let mut out: Vec<(String, f64)> =
        wanted.iter().filter_map(|n| scalars.get(*n).map(|v| ((*n).to_owned(), *v))).collect();
    if out.is_empty() {
        out = scalars.iter().filter(|(n, _)| !n.starts_with("errors/")).take(4).map(|(n, v)| (n.clone(), *v)).collect();
    }
    out.extend(scalars.iter().filter(|(n, v)| n.starts_with("errors/") && **v != 0.0).map(|(n, v)| (n.clone(), *v)));
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A metrics event of `role`/`id` with `scalars`.
    pub(crate) fn report(keys: &Keys, role: Role, id: &str, step: u64, scalars: &[(&str, f64)]) -> Event {
        let s = scalars.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect();
        let m = MetricsMessage::now(role.as_str(), id, step, s);
        Event::Metrics { key: keys.metrics(role, id), payload: m.to_bytes() }
    }

    fn board() -> (Keys, Board) {
        let keys = Keys::new("t").unwrap();
        (keys.clone(), Board::new(keys, vec![], HISTORY))
    }

    #[test]
    fn rows_follow_reports_and_liveliness_in_role_order() {
        let (keys, mut b) = board();
        b.apply(&Event::Liveliness { key: keys.alive(Role::Actor, "a1"), alive: true }, 0.0).unwrap();
        b.apply(&report(&keys, Role::Actor, "a0", 7, &[(names::STEPS_PER_SECOND, 100.0)]), 1.0).unwrap();
        b.apply(&report(&keys, Role::Learner, "l", 3, &[(names::LOSS_POLICY, 0.5), (names::INGESTED, 64.0)]), 2.0)
            .unwrap();
        b.apply(&Event::Liveliness { key: keys.alive(Role::Actor, "a1"), alive: false }, 3.0).unwrap();
        let rows = b.rows(4.0);
        let ids: Vec<_> = rows.iter().map(|r| (r.pid.role.as_str(), r.pid.id.as_str())).collect();
        assert_eq!(ids, [("learner", "l"), ("actor", "a0"), ("actor", "a1")]);
        assert_eq!(rows[0].main, [(names::INGESTED.to_owned(), 64.0), (names::LOSS_POLICY.to_owned(), 0.5)]);
        assert_eq!((rows[0].step, rows[0].age_s), (Some(3), Some(2.0)));
        assert_eq!(rows[1].liveness, Liveness::Unknown);
        assert_eq!((rows[2].liveness, rows[2].step, rows[2].age_s), (Liveness::Gone, None, None));
        assert_eq!(b.counts(), (0, 1, 3));
        assert_eq!(b.received, 2);
    }

    #[test]
    fn bad_messages_are_counted_not_fatal() {
        let (keys, mut b) = board();
        let err = b.apply(&Event::Metrics { key: keys.metrics(Role::Actor, "a0"), payload: b"{nope".to_vec() }, 0.0);
        assert!(err.unwrap_err().contains("rwm/t/metrics/actor/a0"));
        let mut wrong = MetricsMessage::now("actor", "a0", 1, BTreeMap::new());
        wrong.protocol_version = 99;
        let ev = Event::Metrics { key: keys.metrics(Role::Actor, "a0"), payload: wrong.to_bytes() };
        assert!(b.apply(&ev, 0.0).is_err());
        assert_eq!((b.bad, b.received, b.rows(0.0).len()), (2, 0, 0));
    }

    #[test]
    fn unknown_roles_are_taken_from_the_message() {
        let (keys, mut b) = board();
        let m = MetricsMessage::now("notebook", "py", 1, [("charts/x".to_owned(), 1.0)].into());
        b.apply(&Event::Metrics { key: "rwm/t/metrics/notebook/py".into(), payload: m.to_bytes() }, 0.0).unwrap();
        b.apply(&report(&keys, Role::Launcher, "l", 0, &[]), 0.0).unwrap();
        let rows = b.rows(0.0);
        assert_eq!(rows[0].pid.role, "launcher");
        assert_eq!((rows[1].pid.role.as_str(), rows[1].main.clone()), ("notebook", vec![("charts/x".to_owned(), 1.0)]));
    }

    #[test]
    fn cluster_series_sum_rates_of_fresh_actors_and_counters_of_all() {
        let (keys, mut b) = board();
        let sps = names::STEPS_PER_SECOND;
        b.apply(&report(&keys, Role::Actor, "a0", 1, &[(sps, 100.0), (names::EPISODES, 2.0)]), 0.0).unwrap();
        b.apply(&report(&keys, Role::Actor, "a1", 1, &[(sps, 50.0), (names::EPISODES, 3.0)]), 0.0).unwrap();
        b.apply(&report(&keys, Role::Learner, "l", 1, &[(sps, 7.0)]), 0.0).unwrap();
        b.tick(0.5);
        b.tick(0.9); // within the sample period: no point
        b.apply(&Event::Liveliness { key: keys.alive(Role::Actor, "a1"), alive: false }, 1.0).unwrap();
        b.tick(1.5);
        b.tick(100.0); // everyone stale
        let series = b.plotted_series();
        let actor_sps = series.iter().find(|s| s.role == "actor" && s.name == sps).unwrap();
        assert_eq!(actor_sps.ring.values().collect::<Vec<_>>(), [150.0, 100.0, 0.0]);
        assert_eq!(actor_sps.label(), "charts/steps_per_second (Σ actor)");
        // The main series come first, in names::DASHBOARD order.
        assert_eq!((series[0].role, series[0].name), ("actor", sps));
        let episodes = &b.cluster[&("actor".to_owned(), names::EPISODES.to_owned())];
        assert_eq!(episodes.values().collect::<Vec<_>>(), [5.0, 5.0, 5.0]);
    }

    #[test]
    fn new_metrics_with_plotted_prefixes_show_up_after_the_main_ones() {
        let (keys, mut b) = board();
        b.apply(
            &report(
                &keys,
                Role::Learner,
                "l",
                1,
                &[("losses/value", 2.0), (names::LOSS_WORLD_MODEL, 1.0), ("misc/x", 1.0)],
            ),
            0.0,
        )
        .unwrap();
        b.apply(
            &report(
                &keys,
                Role::Imaginer,
                "i0",
                1,
                &[(names::IMAGINED_REWARD_PER_STEP, 4.0), (names::BAD_MESSAGES, 0.0)],
            ),
            0.0,
        )
        .unwrap();
        b.apply(&report(&keys, Role::Imaginer, "i1", 1, &[(names::IMAGINED_REWARD_PER_STEP, 6.0)]), 0.0).unwrap();
        b.tick(0.0);
        let got: Vec<_> = b.plotted_series().iter().map(|s| (s.name, s.ring.last())).collect();
        assert_eq!(
            got,
            [
                (names::LOSS_WORLD_MODEL, Some(1.0)),
                (names::IMAGINED_REWARD_PER_STEP, Some(5.0)),
                ("losses/value", Some(2.0))
            ]
        );
    }

    #[test]
    fn process_history_is_a_bounded_ring_per_scalar() {
        let keys = Keys::new("t").unwrap();
        let mut b = Board::new(keys.clone(), vec!["actor".into()], 3);
        for i in 0..5 {
            b.apply(&report(&keys, Role::Actor, "a0", i, &[("charts/x", i as f64)]), i as f64).unwrap();
        }
        b.apply(&report(&keys, Role::Learner, "l", 1, &[]), 0.0).unwrap(); // filtered out
        let pid = b.process_ids().next().unwrap().clone();
        let ring = &b.process(&pid).unwrap().history["charts/x"];
        assert_eq!(ring.values().collect::<Vec<_>>(), [2.0, 3.0, 4.0]);
        assert_eq!((ring.values().len(), ring.min_max()), (3, Some((2.0, 4.0))));
        assert_eq!(b.rows(5.0).len(), 1);
    }
}
