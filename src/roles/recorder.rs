//! `rwm record`: writes every transition of every actor to MCAP, exactly once.
//!
//! Data flow: zenoh callbacks push `(key, bytes)` into a bounded channel (a full
//! channel blocks the callback, which backs pressure up to the actors' Block
//! publishers instead of dropping); one writer thread decodes, checks sequence
//! numbers, and appends the *received bytes* to the current MCAP file. Chunks are
//! flushed every `--flush-ms`, so a killed recorder loses at most that much and
//! leaves a file that `mcap recover` (or rwm's reader) can read up to its last chunk.
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use rwm_protocol::log::{LogWriter, LogWriterConfig, Sequences, Verdict};
use rwm_protocol::metrics::{names, unix_ns};
use rwm_protocol::{session, RobotSpec, Role, TransitionBatch, Wire};
use zenoh::Wait;

use crate::config::{ClusterConfig, RecorderConfig};
use crate::shell::{declare_alive, default_id, BadMessages, Metrics, NetArgs, StopFlag};

/// `rwm record` flags.
#[derive(clap::Args, Debug, Clone)]
pub struct RecordArgs {
    #[command(flatten)]
    pub net: NetArgs,
    /// Folder for the MCAP files (created if missing).
    #[arg(long, default_value = "runs/recordings")]
    pub dir: PathBuf,
    /// The cluster configuration (TOML) to take the `[recorder]` settings from.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Start a new file when the current one holds this many MiB of messages
    /// (`recorder.max_file_mb`).
    #[arg(long, default_value_t = RecorderConfig::default().max_file_mb, conflicts_with = "config")]
    pub max_file_mb: u64,
    /// Flush the current chunk to disk at least this often, in ms; bounds what a crash
    /// loses (`recorder.flush_ms`).
    #[arg(long, default_value_t = RecorderConfig::default().flush_ms, conflicts_with = "config")]
    pub flush_ms: u64,
    /// This recorder's id (default: recorder-<pid>).
    #[arg(long)]
    pub id: Option<String>,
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

enum Inbox {
    Transitions { key: String, bytes: Vec<u8>, at_ns: u64 },
    Spec { key: String, bytes: Vec<u8> },
}

/// Runs the recorder until SIGINT/SIGTERM, then finishes the file.
pub fn run(args: RecordArgs) -> anyhow::Result<()> {
    let stop = StopFlag::install()?;
    run_until(args, stop)
}

/// Runs the recorder until `stop` is set.
pub fn run_until(mut args: RecordArgs, stop: StopFlag) -> anyhow::Result<()> {
    if let Some(path) = &args.config {
        let c = ClusterConfig::load(path)?.recorder;
        (args.max_file_mb, args.flush_ms) = (c.max_file_mb, c.flush_ms);
    }
    let (keys, net) = args.net.resolve()?;
    let id = args.id.clone().unwrap_or_else(|| default_id("recorder"));
    rwm_protocol::keys::check_chunk("recorder id", &id)?;
    let mut config = LogWriterConfig::new(&args.dir);
    config.max_file_bytes = args.max_file_mb.max(1) << 20;
    let mut writer = LogWriter::new(config)?;
    let session = session::open(&net)?;

    let (tx, rx) = sync_channel::<Inbox>(1024);
    let tx_t = tx.clone();
    let _transitions = session
        .declare_subscriber(keys.all_actor_transitions())
        .callback(move |s| {
            let _ = tx_t.send(Inbox::Transitions {
                key: s.key_expr().as_str().to_owned(),
                bytes: s.payload().to_bytes().into_owned(),
                at_ns: unix_ns(),
            });
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to transitions: {e}"))?;
    let _specs = session
        .declare_subscriber(keys.all_actor_specs())
        .callback(move |s| {
            let _ = tx.send(Inbox::Spec {
                key: s.key_expr().as_str().to_owned(),
                bytes: s.payload().to_bytes().into_owned(),
            });
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to specs: {e}"))?;

    // Progress, for actors that confirm before they exit: actor -> next expected seq.
    let progress: Arc<Mutex<std::collections::BTreeMap<String, u64>>> = Arc::default();
    let progress_q = progress.clone();
    let _progress = session
        .declare_queryable(keys.recorder_progress(&id))
        .callback(move |q| {
            let json = serde_json::to_vec(&*progress_q.lock().unwrap_or_else(|p| p.into_inner())).unwrap_or_default();
            let _ = q.reply(q.key_expr().clone(), json).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the progress queryable: {e}"))?;
    // Declared after the subscribers: an actor that sees this token knows it is heard.
    let _alive = declare_alive(&session, &keys, Role::Recorder, &id)?;
    let metrics = Metrics::new(&session, &keys, Role::Recorder, &id)?;
    tracing::info!(id, dir = %args.dir.display(), "recording {}", keys.all_actor_transitions());

    let mut seqs = Sequences::default();
    let mut specs: std::collections::BTreeMap<String, RobotSpec> = Default::default();
    let mut bad = BadMessages::new();
    let mut refused = 0u64;
    let mut unsynced: std::collections::BTreeSet<String> = Default::default();
    let mut asked: std::collections::HashMap<String, Instant> = Default::default();
    let flush_every = Duration::from_millis(args.flush_ms.max(10));
    let (mut last_flush, mut last_report, started) = (Instant::now(), Instant::now(), Instant::now());
    let (mut window_start, mut window_transitions) = (Instant::now(), 0u64);
    let mut draining_since: Option<Instant> = None;

    loop {
        if stop.is_set() && draining_since.is_none() {
            draining_since = Some(Instant::now());
        }
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(Inbox::Spec { key, bytes }) => match RobotSpec::from_bytes(&bytes) {
                // A spec put under another actor's key would make the recorder judge that
                // actor's batches by a stranger's spec.
                Ok(spec) if keys.actor_of(&key) != Some(spec.actor_id.as_str()) => {
                    bad.record(&key, &format!("spec names actor {:?}, key names another", spec.actor_id))
                }
                Ok(spec) => {
                    writer.write_spec(&key, &spec, unix_ns())?;
                    specs.insert(spec.actor_id.clone(), spec);
                }
                Err(e) => bad.record(&key, &e),
            },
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
                            writer.write_spec(&keys.actor_spec(&batch.actor_id), &spec, unix_ns())?;
                            specs.insert(spec.actor_id.clone(), spec);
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
                writer.write_batch(&key, &batch, &bytes, at_ns)?;
                window_transitions += batch.count as u64;
                unsynced.insert(batch.actor_id.clone());
            }
            Err(RecvTimeoutError::Timeout) => {
                // Stop once the queue has been quiet for a moment after the signal.
                if draining_since.is_some_and(|t| t.elapsed() > Duration::from_millis(300)) {
                    break;
                }
            }
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= flush_every {
            writer.flush()?;
            last_flush = Instant::now();
            // Progress counts only what is on disk: an actor may forget batches below it.
            let mut p = progress.lock().unwrap_or_else(|p| p.into_inner());
            for actor in std::mem::take(&mut unsynced) {
                p.insert(actor.clone(), seqs.actors()[&actor].prefix);
            }
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            let rate = window_transitions as f64 / window_start.elapsed().as_secs_f64();
            (window_start, window_transitions) = (Instant::now(), 0);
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
                ],
            );
            last_report = Instant::now();
        }
    }
    drop(_alive);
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
        "seconds": started.elapsed().as_secs_f64(),
        "files": files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "actors": seqs.actors().iter().map(|(a, s)| (a.clone(), serde_json::json!({"batches": s.written, "transitions": s.transitions, "missing": s.missing, "shared_id": s.shared}))).collect::<serde_json::Map<_, _>>(),
    });
    println!("{summary}");
    let _ = session.close().wait();
    Ok(())
}
