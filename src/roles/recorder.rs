//! `rwm record`: writes every transition of every actor to MCAP, exactly once.
//!
//! Data flow: zenoh callbacks push `(key, bytes)` into a queue bounded in bytes (a full
//! queue blocks the callback, which backs pressure up to the actors' Block
//! publishers instead of dropping); one writer thread decodes, checks sequence
//! numbers, and appends the *received bytes* to the current MCAP file. Chunks are
//! flushed every `--flush-ms`, so a killed recorder loses at most that much and
//! leaves a file that `mcap recover` (or rwm's reader) can read up to its last chunk.
//! Each actor's batches are bounded in rate ([`rate`]): a batch over its actor's bound is
//! not confirmed, so the actor keeps it and resends it later.
mod rate;

use std::path::PathBuf;
use std::sync::mpsc::RecvTimeoutError;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use rwm_protocol::log::{LogWriter, LogWriterConfig, Sequences, Verdict};
use rwm_protocol::metrics::{names, unix_ns};
use rwm_protocol::{session, RobotSpec, Role, TransitionBatch, Wire};
use zenoh::Wait;

use crate::config::{ClusterConfig, RecorderConfig};
use crate::inbox::inbox;
use crate::shell::{declare_alive, default_id, BadMessages, Metrics, NetArgs, StopFlag};
use rate::{ActorRates, Admit, RateBound};

/// `rwm record` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct RecordArgs {
    #[command(flatten)]
    pub(crate) net: NetArgs,
    /// Folder for the MCAP files (created if missing).
    #[arg(long, default_value = "runs/recordings")]
    pub(crate) dir: PathBuf,
    /// The cluster configuration (TOML) to take the `[recorder]` settings from.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Start a new file when the current one holds this many MiB of messages
    /// (`recorder.max_file_mb`).
    #[arg(long, default_value_t = RecorderConfig::default().max_file_mb, conflicts_with = "config")]
    pub(crate) max_file_mb: u64,
    /// Flush the current chunk to disk at least this often, in ms; bounds what a crash
    /// loses (`recorder.flush_ms`).
    #[arg(long, default_value_t = RecorderConfig::default().flush_ms, conflicts_with = "config")]
    pub(crate) flush_ms: u64,
    /// Record at most this many transitions per second of each actor, on average (0: no
    /// bound); an actor over it is told, and its batches over it wait at the actor
    /// (`recorder.max_actor_rate`).
    #[arg(long, default_value_t = RecorderConfig::default().max_actor_rate, conflicts_with = "config")]
    pub(crate) max_actor_rate: u64,
    /// The burst an actor may send at once, in seconds of --max-actor-rate
    /// (`recorder.actor_burst_s`).
    #[arg(long, default_value_t = RecorderConfig::default().actor_burst_s, conflicts_with = "config")]
    pub(crate) actor_burst_s: f64,
    /// This recorder's id (default: recorder-<pid>).
    #[arg(long)]
    pub(crate) id: Option<String>,
}

/// The most transitions one batch may hold (an actor sends envs x steps_per_batch: 2,048
/// in the data-plane benchmark); beyond it a batch is refused, not written.
const MAX_BATCH_TRANSITIONS: usize = 1 << 18;

/// How long after an unanswered spec query the recorder asks that actor again.
const SPEC_RETRY: Duration = Duration::from_secs(5);

/// The spec of actor `id` from its queryable, at most once per [`SPEC_RETRY`] per actor.
fn ask_spec(
    session: &zenoh::Session,
    keys: &rwm_protocol::Keys,
    id: &str,
    asked: &mut std::collections::HashMap<String, Instant>,
) -> Option<RobotSpec> {
    if asked.get(id).is_some_and(|t| t.elapsed() < SPEC_RETRY) {
        return None;
    }
    asked.insert(id.to_owned(), Instant::now());
    crate::shell::query_spec(session, keys.actor_spec(id), Duration::from_millis(500)).filter(|s| s.actor_id == id)
}

/// The most bytes of messages queued between zenoh and the writer.
const QUEUE_BYTES: usize = 512 << 20;

/// How often a holding recorder tries its folder again.
const RESUME_EVERY: Duration = Duration::from_secs(1);

/// The MCAP writer and what it has made durable. A write or flush that fails (a full or
/// lost disk) does not end the recorder: it holds, cutting its file back to its last sync
/// (closed, so that any MCAP reader reads it) and confirming nothing more, so that actors
/// keep every batch it did not sync and resend it; every [`RESUME_EVERY`] it tries a new
/// file, and writes again once one syncs.
struct Store {
    writer: LogWriter,
    seqs: Sequences,
    /// `seqs` as of the last flush that synced: what the folder holds for sure.
    synced_seqs: Sequences,
    /// Actors with batches written since the last flush.
    unsynced: std::collections::BTreeSet<String>,
    /// Since when the folder takes no writes, and when it was last tried.
    holding: Option<(Instant, Instant)>,
    failures: u64,
    dir: PathBuf,
}

impl Store {
    /// A write or flush failed: hold.
    fn fail(&mut self, e: &anyhow::Error) {
        self.failures += 1;
        tracing::error!(
            dir = %self.dir.display(),
            "cannot write the recording ({e:#}); holding: nothing more is confirmed, actors keep \
             what this recorder has not synced and resend it once it writes again (or to another \
             recorder); trying again every {} s",
            RESUME_EVERY.as_secs()
        );
        self.writer.abandon_current();
        // The file is cut back to its last sync: what this recorder wrote after it must be
        // taken again when it is resent, and what it synced stays counted, so a resent copy
        // of it is a duplicate (written once) and the counts run on across the hold.
        self.seqs = self.synced_seqs.clone();
        self.unsynced.clear();
        self.holding = Some((Instant::now(), Instant::now()));
    }

    /// While holding, tries a new file at most every [`RESUME_EVERY`], and writes again once one syncs.
    fn try_resume(&mut self, keys: &rwm_protocol::Keys, specs: &std::collections::BTreeMap<String, RobotSpec>) {
        let Some((since, tried)) = self.holding else { return };
        if tried.elapsed() < RESUME_EVERY {
            return;
        }
        let resumed = self.writer.resume(unix_ns()).and_then(|()| {
            specs.iter().try_for_each(|(id, spec)| self.writer.write_spec(&keys.actor_spec(id), spec, unix_ns()))
        });
        match resumed {
            Ok(()) => {
                tracing::info!(dir = %self.dir.display(), "writing again after holding {:.1} s", since.elapsed().as_secs_f64());
                self.holding = None;
            }
            Err(_) => {
                self.writer.abandon_current();
                self.holding = Some((since, Instant::now()));
            }
        }
    }
}

enum Inbox {
    Transitions { key: String, bytes: Vec<u8>, at_ns: u64 },
    Spec { key: String, bytes: Vec<u8> },
}

/// Runs the recorder until SIGINT/SIGTERM, then finishes the file.
pub(crate) fn run(args: RecordArgs) -> anyhow::Result<()> {
    let stop = StopFlag::install()?;
    run_until(args, stop)
}

/// Runs the recorder until `stop` is set.
pub(crate) fn run_until(mut args: RecordArgs, stop: StopFlag) -> anyhow::Result<()> {
    if let Some(path) = &args.config {
        let c = ClusterConfig::load(path)?.recorder;
        (args.max_file_mb, args.flush_ms) = (c.max_file_mb, c.flush_ms);
        (args.max_actor_rate, args.actor_burst_s) = (c.max_actor_rate, c.actor_burst_s);
    }
    let names = match &args.config {
        Some(_) => ("`recorder.max_actor_rate`", "`recorder.actor_burst_s`"),
        None => ("--max-actor-rate", "--actor-burst-s"),
    };
    let mut rates = ActorRates::new(RateBound::new(args.max_actor_rate, args.actor_burst_s, names.0, names.1)?);
    let (keys, net) = args.net.resolve()?;
    let id = args.id.clone().unwrap_or_else(|| default_id("recorder"));
    rwm_protocol::keys::check_chunk("recorder id", &id)?;
    let mut config = LogWriterConfig::new(&args.dir);
    config.max_file_bytes = args.max_file_mb.max(1) << 20;
    let writer = LogWriter::new(config)?;
    let session = session::open(&net)?;

    let (tx, rx) = inbox::<Inbox>(QUEUE_BYTES);
    let tx_t = tx.clone();
    let _transitions = session
        .declare_subscriber(keys.all_actor_transitions())
        .callback(move |s| {
            let bytes = s.payload().to_bytes().into_owned();
            let n = bytes.len();
            let _ = tx_t.send(Inbox::Transitions { key: s.key_expr().as_str().to_owned(), bytes, at_ns: unix_ns() }, n);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to transitions: {e}"))?;
    let _specs = session
        .declare_subscriber(keys.all_actor_specs())
        .callback(move |s| {
            let bytes = s.payload().to_bytes().into_owned();
            let n = bytes.len();
            let _ = tx.send(Inbox::Spec { key: s.key_expr().as_str().to_owned(), bytes }, n);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to specs: {e}"))?;

    // Progress, for actors that confirm before they exit: actor -> next expected seq.
    let progress: Arc<Mutex<std::collections::BTreeMap<String, u64>>> = Arc::default();
    let progress_q = progress.clone();
    let progress_key = keys.recorder_progress(&id);
    let reply_key = progress_key.clone();
    let _progress = session
        .declare_queryable(&progress_key)
        .callback(move |q| {
            let json = serde_json::to_vec(&*progress_q.lock().unwrap_or_else(|p| p.into_inner())).unwrap_or_default();
            // Under its own key, not the query's `recorder/*/progress`: access control lets a
            // recorder answer only as itself.
            let _ = q.reply(reply_key.as_str(), json).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the progress queryable: {e}"))?;
    // Declared after the subscribers: an actor that sees this token knows it is heard.
    let _alive = declare_alive(&session, &keys, Role::Recorder, &id)?;
    let metrics = Metrics::new(&session, &keys, Role::Recorder, &id)?;
    tracing::info!(id, dir = %args.dir.display(), "recording {}", keys.all_actor_transitions());

    let mut store = Store {
        writer,
        seqs: Sequences::default(),
        synced_seqs: Sequences::default(),
        unsynced: Default::default(),
        holding: None,
        failures: 0,
        dir: args.dir.clone(),
    };
    let mut specs: std::collections::BTreeMap<String, RobotSpec> = Default::default();
    let mut bad = BadMessages::new();
    let mut refused = 0u64;
    let mut asked: std::collections::HashMap<String, Instant> = Default::default();
    let flush_every = Duration::from_millis(args.flush_ms.max(10));
    let (mut last_flush, mut last_report, started) = (Instant::now(), Instant::now(), Instant::now());
    let (mut window_start, mut window_transitions) = (Instant::now(), 0u64);
    let mut draining_since: Option<Instant> = None;

    loop {
        if stop.is_set() && draining_since.is_none() {
            draining_since = Some(Instant::now());
        }
        store.try_resume(&keys, &specs);
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(Inbox::Spec { key, bytes }) => match RobotSpec::from_bytes(&bytes) {
                // A spec put under another actor's key would make the recorder judge that
                // actor's batches by a stranger's spec.
                Ok(spec) if keys.actor_of(&key) != Some(spec.actor_id.as_str()) => {
                    bad.record(&key, &format!("spec names actor {:?}, key names another", spec.actor_id))
                }
                Ok(spec) => {
                    if store.holding.is_none() {
                        if let Err(e) = store.writer.write_spec(&key, &spec, unix_ns()) {
                            store.fail(&e);
                        }
                    }
                    specs.insert(spec.actor_id.clone(), spec);
                }
                Err(e) => bad.record(&key, &e),
            },
            // Dropped unconfirmed while holding: its actor resends it.
            Ok(Inbox::Transitions { .. }) if store.holding.is_some() => continue,
            Ok(Inbox::Transitions { key, bytes, at_ns }) => {
                let batch = match TransitionBatch::from_bytes(&bytes) {
                    Ok(b) => b,
                    Err(e) => {
                        bad.record(&key, &e);
                        continue;
                    }
                };
                if keys.actor_of(&key) != Some(batch.actor_id.as_str()) {
                    bad.record(&key, &format!("batch names actor {:?}, key names another", batch.actor_id));
                    continue;
                }
                // A batch before its actor's spec: this recorder started after the actor (ask
                // the actor's queryable, so the file holds the spec too), or nobody is there.
                if !specs.contains_key(&batch.actor_id) {
                    match ask_spec(&session, &keys, &batch.actor_id, &mut asked) {
                        Some(spec) => {
                            let written = store.writer.write_spec(&keys.actor_spec(&batch.actor_id), &spec, unix_ns());
                            specs.insert(spec.actor_id.clone(), spec);
                            if let Err(e) = written {
                                store.fail(&e);
                                continue;
                            }
                        }
                        None => {
                            refused += 1;
                            bad.record(&key, &"a batch from an actor whose spec is unknown (none was put, none answers on actor/<id>/spec)");
                            continue;
                        }
                    }
                }
                let spec = &specs[&batch.actor_id];
                if let Err(e) = batch.check_against(spec) {
                    refused += 1;
                    bad.record(&key, &e);
                    continue;
                }
                if !batch.all_finite() {
                    refused += 1;
                    bad.record(&key, &"a batch with NaN or infinite values");
                    continue;
                }
                if batch.count as usize > MAX_BATCH_TRANSITIONS {
                    refused += 1;
                    bad.record(
                        &key,
                        &format!("a batch of {} transitions, above the limit of {MAX_BATCH_TRANSITIONS}", batch.count),
                    );
                    continue;
                }
                // Only a batch that would be written spends its actor's rate: a resent copy of
                // one on disk is a duplicate, whatever the rate.
                let new = matches!(
                    store.seqs.peek(&batch.actor_id, batch.epoch, batch.seq),
                    Verdict::InOrder | Verdict::Gap { .. } | Verdict::Filled
                );
                if new {
                    let admit = rates.admit(
                        &batch.actor_id,
                        batch.epoch,
                        batch.seq,
                        batch.count as u64,
                        batch.acked,
                        Instant::now(),
                    );
                    if let Admit::Refuse { first } = admit {
                        if first {
                            let bound = rates.bound().map_or(0.0, |b| b.per_s);
                            tracing::warn!(
                                actor = batch.actor_id,
                                "actor {} sends more than the bound of {bound} transitions/s per actor: its \
                                 batches over it are not confirmed (it keeps them and resends them, and is told \
                                 so); if it is an honest actor, raise --max-actor-rate (`recorder.max_actor_rate`)",
                                batch.actor_id
                            );
                        }
                        continue;
                    }
                }
                let seqs = &mut store.seqs;
                let was_shared = seqs.actors().get(&batch.actor_id).is_some_and(|s| s.shared);
                let verdict = seqs.observe(&batch.actor_id, batch.epoch, batch.seq, batch.count as u64, batch.acked);
                if !was_shared && seqs.actors().get(&batch.actor_id).is_some_and(|s| s.shared) {
                    tracing::warn!(
                        actor = batch.actor_id,
                        "two processes send as this actor (their epochs interleave); both are recorded: give each actor its own --id"
                    );
                }
                match verdict {
                    Verdict::Duplicate => continue,
                    Verdict::Implausible { jump } => {
                        refused += 1;
                        bad.record(&key, &format!("batch seq {} is {jump} ahead of the expected one", batch.seq));
                        continue;
                    }
                    Verdict::Gap { missing } => {
                        tracing::warn!(actor = batch.actor_id, seq = batch.seq, missing, "gap in the actor's sequence")
                    }
                    Verdict::InOrder | Verdict::Filled => {}
                }
                if let Err(e) = store.writer.write_batch(&key, &batch, &bytes, at_ns) {
                    store.fail(&e);
                    continue;
                }
                window_transitions += batch.count as u64;
                store.unsynced.insert(batch.actor_id.clone());
            }
            Err(RecvTimeoutError::Timeout) => {
                // Stop once the queue has been quiet for a moment after the signal.
                if draining_since.is_some_and(|t| t.elapsed() > Duration::from_millis(300)) {
                    break;
                }
            }
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= flush_every && store.holding.is_none() {
            last_flush = Instant::now();
            match store.writer.flush() {
                Err(e) => store.fail(&e),
                Ok(()) => {
                    store.synced_seqs.clone_from(&store.seqs);
                    // Progress counts only what is on disk: an actor may forget batches below it.
                    let mut p = progress.lock().unwrap_or_else(|p| p.into_inner());
                    for actor in std::mem::take(&mut store.unsynced) {
                        p.insert(actor.clone(), store.seqs.actors()[&actor].prefix);
                    }
                }
            }
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            // Tell the actors over the bound, beside their progress (keys with a `/` are no
            // actor ids, so older readers of the map skip them).
            if let Some(bound) = rates.bound() {
                let mut p = progress.lock().unwrap_or_else(|p| p.into_inner());
                p.retain(|k, _| !k.contains('/'));
                for actor in rates.over_bound(Instant::now()) {
                    p.insert(rwm_protocol::Keys::progress_rate_bound(actor), bound.per_s as u64);
                }
            }
            let rate = window_transitions as f64 / window_start.elapsed().as_secs_f64();
            (window_start, window_transitions) = (Instant::now(), 0);
            let (seqs, writer) = (&store.seqs, &store.writer);
            metrics.publish(
                seqs.transitions(),
                &[
                    (names::STEPS_PER_SECOND, rate),
                    (names::RECORDED, seqs.transitions() as f64),
                    (names::GAPS, seqs.missing() as f64),
                    (names::DUPLICATES, seqs.duplicates() as f64),
                    (names::BYTES_WRITTEN, writer.bytes_written() as f64),
                    (names::FILES, writer.finished_files().len() as f64),
                    (names::BAD_MESSAGES, bad.count() as f64),
                    (names::REFUSED, refused as f64),
                    (names::HOLDING, f64::from(u8::from(store.holding.is_some()))),
                    (names::WRITE_FAILURES, store.failures as f64),
                    (names::REFUSED_OVER_RATE, rates.refused_batches() as f64),
                ],
            );
            last_report = Instant::now();
        }
    }
    drop(_alive);
    let Store { writer, seqs, failures, holding, .. } = store;
    if holding.is_some() {
        tracing::error!(dir = %args.dir.display(), "stopped while holding: the actors' unconfirmed batches are not in this recording");
    }
    let files = writer.finish().context("finishing the MCAP file")?;
    metrics.publish(
        seqs.transitions(),
        &[
            (names::RECORDED, seqs.transitions() as f64),
            (names::GAPS, seqs.missing() as f64),
            (names::FILES, files.len() as f64),
            (names::BAD_MESSAGES, bad.count() as f64),
        ],
    );
    let summary = serde_json::json!({
        "recorder": id,
        "transitions": seqs.transitions(),
        "gaps": seqs.missing(),
        "duplicates": seqs.duplicates(),
        "bad_messages": bad.count(),
        "write_failures": failures,
        "rate_bound": rates.summary(),
        "seconds": started.elapsed().as_secs_f64(),
        "files": files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "actors": seqs.actors().iter().map(|(a, s)| (a.clone(), serde_json::json!({"batches": s.written, "transitions": s.transitions, "missing": s.missing, "shared_id": s.shared}))).collect::<serde_json::Map<_, _>>(),
    });
    println!("{summary}");
    let _ = session.close().wait();
    Ok(())
}
