//! `rwm learner`: ingests every actor's transitions and answers the cluster spec.
//!
//! The cluster's spec is fixed by `--robot/--task` (built the same way an actor
//! builds it); transitions whose spec digest differs are refused and counted, with
//! the mismatch named in the log. Bytes that do not decode are counted and logged.
use std::collections::BTreeMap;
use std::sync::mpsc::{sync_channel, RecvTimeoutError};
use std::time::{Duration, Instant};

use rwm_protocol::metrics::names;
use rwm_protocol::spec::{mismatch, spec_digest};
use rwm_protocol::{session, RobotSpec, Role, TransitionBatch, Wire};
use zenoh::Wait;

use crate::shell::{declare_alive, default_id, BadMessages, Metrics, NetArgs, StopFlag};

/// `rwm learner` flags.
#[derive(clap::Args, Debug, Clone)]
pub struct LearnerArgs {
    #[command(flatten)]
    pub net: NetArgs,
    /// Robot the cluster trains: a built-in name or a .urdf path.
    #[arg(long, default_value = "pendulum")]
    pub robot: String,
    /// Task (default: the robot's own task).
    #[arg(long)]
    pub task: Option<String>,
    /// This learner's id.
    #[arg(long)]
    pub id: Option<String>,
}

/// Runs until SIGINT/SIGTERM.
pub fn run(args: LearnerArgs) -> anyhow::Result<()> {
    let stop = StopFlag::install()?;
    let (keys, net) = args.net.resolve()?;
    let id = args.id.clone().unwrap_or_else(|| default_id("learner"));
    let robot = rwm_actors::robot_by_name(&args.robot, args.task.as_deref(), 1, 0)?;
    let cluster_spec = crate::roles::actor::spec_of(&robot, "cluster");
    let cluster_digest = spec_digest(&cluster_spec);
    let session = session::open(&net)?;

    let spec_bytes = cluster_spec.clone().to_bytes();
    let _spec_q = session
        .declare_queryable(keys.cluster_spec())
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), spec_bytes.clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the cluster spec queryable: {e}"))?;
    let (tx, rx) = sync_channel::<(String, Vec<u8>)>(1024);
    let _sub = session
        .declare_subscriber(keys.all_actor_transitions())
        .callback(move |s| {
            let _ = tx.send((s.key_expr().as_str().to_owned(), s.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to transitions: {e}"))?;
    let _alive = declare_alive(&session, &keys, Role::Learner, &id)?;
    let metrics = Metrics::new(&session, &keys, Role::Learner, &id)?;
    tracing::info!(id, robot = cluster_spec.robot, task = cluster_spec.task, "learner started");

    let mut bad = BadMessages::new();
    let mut refused: BTreeMap<String, u64> = BTreeMap::new();
    let mut per_actor: BTreeMap<String, (u64, Instant)> = BTreeMap::new();
    let mut ingested = 0u64;
    let (mut last_report, mut window_start, mut window) = (Instant::now(), Instant::now(), 0u64);
    while !stop.is_set() {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok((key, bytes)) => {
                let batch = match TransitionBatch::from_bytes(&bytes) {
                    Ok(b) => b,
                    Err(e) => {
                        bad.record(&key, &e);
                        continue;
                    }
                };
                if batch.spec_digest != cluster_digest {
                    let n = refused.entry(batch.actor_id.clone()).or_default();
                    if *n == 0 {
                        let why = actor_spec(&session, &keys, &batch.actor_id)
                            .and_then(|s| mismatch(&cluster_spec, &s))
                            .unwrap_or_else(|| "its spec digest differs from the cluster's".to_owned());
                        tracing::warn!(actor = batch.actor_id, "refusing transitions: {why}");
                    }
                    *n += 1;
                    continue;
                }
                ingested += batch.count as u64;
                window += batch.count as u64;
                let e = per_actor.entry(batch.actor_id.clone()).or_insert((0, Instant::now()));
                e.0 += batch.count as u64;
                e.1 = Instant::now();
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            let rate = window as f64 / window_start.elapsed().as_secs_f64();
            (window_start, window) = (Instant::now(), 0);
            let active = per_actor.values().filter(|(_, t)| t.elapsed() < Duration::from_secs(5)).count();
            metrics.publish(
                ingested,
                &[
                    (names::STEPS_PER_SECOND, rate),
                    (names::INGESTED, ingested as f64),
                    (names::ACTORS, active as f64),
                    (names::BAD_MESSAGES, bad.count() as f64),
                    (names::REFUSED, refused.values().sum::<u64>() as f64),
                ],
            );
            last_report = Instant::now();
        }
    }
    println!(
        "{}",
        serde_json::json!({"learner": id, "transitions": ingested, "bad_messages": bad.count(), "refused": refused})
    );
    drop(_alive);
    let _ = session.close().wait();
    Ok(())
}

fn actor_spec(session: &zenoh::Session, keys: &rwm_protocol::Keys, actor: &str) -> Option<RobotSpec> {
    let replies = session.get(keys.actor_spec(actor)).timeout(Duration::from_secs(1)).wait().ok()?;
    while let Ok(reply) = replies.recv() {
        if let Ok(s) = reply.result() {
            if let Ok(spec) = RobotSpec::from_bytes(&s.payload().to_bytes()) {
                return Some(spec);
            }
        }
    }
    None
}
