//! `rwm learner`: the MBPO-PPO learner process, a pump between zenoh and
//! `rwm_learner::runner::Runner` (which holds Algorithm 1 and its schedule).
//!
//! In (zenoh callbacks -> queues bounded in bytes -> this loop -> the runner): transition batches
//! from every actor, rollouts from every imaginer, `replay/contexts` queries (bounded in
//! number too, and answered a bounded number per turn), imaginer and actor liveliness.
//! Out (what the runner returns -> zenoh): `weights/world_model` and `weights/policy`
//! (versioned, Block congestion control), metrics, and the `cluster/spec` queryable so
//! that mismatching actors are refused at start. Nothing the loop does waits on another
//! process: the spec of a refused actor is asked for on a thread of its own.
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use rwm_learner::runner::{ImaginerLimits, LearnerConfig, Out, Runner, TrueSimulator};
use rwm_nets::device::DeviceChoice;
use rwm_protocol::spec::mismatch;
use rwm_protocol::{session, Contexts, Role, Wire};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::config::ClusterConfig;
use crate::inbox::{inbox, InboxReceiver};
use crate::shell::{declare_alive, default_id, query_spec, ClusterRobotArgs, Metrics, NetArgs, StopFlag};

/// The most bytes of transition batches, and of rollouts, queued between zenoh and the loop.
const QUEUE_BYTES: usize = 512 << 20;
/// The most bytes of context requests queued (each is a few bytes; a flood is refused).
const QUERY_QUEUE_BYTES: usize = 1 << 20;
/// A context request counts as at least this many bytes in its queue, so that the queue
/// also holds at most 256 requests (an empty request is otherwise 0 bytes, and a flood of
/// them was admitted without limit).
const QUERY_MIN_BYTES: usize = 4 << 10;
/// Refused actors whose spec waits to be asked for; more are only counted.
const REFUSED_QUEUE: usize = 16;
/// Context replies sampled and waiting to be encoded and sent: each is at most the largest
/// request this cluster's imaginers may make, so this bounds their memory too.
const REPLY_QUEUE: usize = 4;
/// Departed actors (liveliness gone) waiting for the loop; more are forgotten when idle.
const DEPARTED_QUEUE: usize = 1024;

/// `rwm learner` flags. With `--config` every setting comes from that file (what `rwm
/// launch` does); without it, from the flags below and the defaults of the typed
/// configuration (`rwm launch --print-config` lists them).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct LearnerArgs {
    #[command(flatten)]
    pub(crate) net: NetArgs,
    /// The cluster configuration (TOML) to take the robot, the learner's and the
    /// evaluation's settings from.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// The robot and task the cluster trains.
    #[command(flatten)]
    pub(crate) robot: ClusterRobotArgs,
    /// This learner's id.
    #[arg(long)]
    pub(crate) id: Option<String>,
    /// Folder for checkpoints; a restarted learner resumes from the newest one in it.
    #[arg(long, default_value = "runs/checkpoints")]
    pub(crate) checkpoint_dir: PathBuf,
    /// MCAP files or folders of them to refill the replay buffer D from at start (the
    /// launcher passes the run's own: a restarted learner trains on what the run recorded
    /// before). Batches of another robot or task are skipped.
    #[arg(long)]
    pub(crate) replay_from: Vec<PathBuf>,
    /// Seconds between evaluations in the true simulator (0: never) (`evaluation.every_s`).
    #[arg(long, default_value_t = ClusterConfig::default().evaluation.every_s, conflicts_with = "config")]
    pub(crate) eval_every_s: f64,
    /// Only ingest and count transitions, no training (`learner.ingest_only`).
    #[arg(long, conflicts_with = "config")]
    pub(crate) ingest_only: bool,
    /// libtorch threads for world-model training and PPO updates (`learner.threads`).
    #[arg(long, default_value_t = LearnerConfig::default().threads, conflicts_with = "config")]
    pub(crate) threads: usize,
    /// Where the world model and PPO train: cpu, cuda or auto (CUDA when libtorch sees a
    /// GPU) (`learner.device`).
    #[arg(long, default_value_t = LearnerConfig::default().device, conflicts_with = "config")]
    pub(crate) device: DeviceChoice,
}

impl LearnerArgs {
    /// The effective configuration: the file's, or the defaults with these flags.
    fn settings(&self) -> anyhow::Result<ClusterConfig> {
        if let Some(path) = &self.config {
            return ClusterConfig::load(path);
        }
        let mut c = ClusterConfig::default();
        c.robot.name.clone_from(&self.robot.robot);
        c.robot.task = self.robot.task.clone().unwrap_or_default();
        c.robot.binding = self.robot.binding.as_ref().map(|b| b.display().to_string()).unwrap_or_default();
        c.evaluation.every_s = self.eval_every_s;
        c.learner.ingest_only = self.ingest_only;
        c.learner.threads = self.threads;
        c.learner.device = self.device;
        c.checked()
    }
}

/// Runs until SIGINT/SIGTERM.
pub(crate) fn run(args: LearnerArgs) -> anyhow::Result<()> {
    let stop = StopFlag::install()?;
    let config = args.settings()?;
    tch::set_num_threads(config.learner.threads.clamp(1, 64) as i32);
    tch::manual_seed(config.learner.mbpo.seed as i64);
    let (keys, net) = args.net.resolve()?;
    let id = args.id.clone().unwrap_or_else(|| default_id("learner"));
    let robot = config.robot.build(1, 0)?;
    let cluster_spec = rwm_actors::spec_of(&robot, "cluster");
    drop(robot);
    let evaluator = TrueSimulator {
        robot: config.robot.name.clone(),
        task: config.robot.task().map(str::to_owned),
        binding: config.robot.load_binding()?,
        episodes: config.evaluation.episodes.episodes,
    };
    let mut runner = Runner::new(
        config.learner.clone(),
        config.evaluation.clone(),
        &cluster_spec,
        Box::new(evaluator),
        &args.checkpoint_dir,
    )?;
    // Context requests and rollouts beyond what this cluster's imaginers make are refused.
    runner.limit_imaginers(ImaginerLimits {
        envs: config.imaginers.envs,
        steps: config.imaginers.steps,
        histories_per_request: config.imaginers.histories_per_request(),
    });
    let sources: Vec<PathBuf> = args.replay_from.iter().filter(|p| p.exists()).cloned().collect();
    if !sources.is_empty() {
        let dataset = rwm_protocol::log::read_dataset(&sources)?;
        let added = runner.refill(&dataset);
        tracing::info!(added, files = dataset.files.len(), "replay refilled from MCAP");
        println!("{}", serde_json::json!({"replay_refilled": added, "files": dataset.files.len()}));
    }
    if let Some(path) = runner.resumed_from() {
        let c = runner.mbpo().counters();
        tracing::info!(checkpoint = %path.display(), policy_version = c.policy_version, "resumed");
        println!(
            "{}",
            serde_json::json!({"resumed_from": path.display().to_string(), "policy_version": c.policy_version, "model_version": c.model_version})
        );
    }
    let session = session::open(&net)?;

    let spec_bytes = cluster_spec.clone().to_bytes();
    let _spec_q = session
        .declare_queryable(keys.cluster_spec())
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), spec_bytes.clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the cluster spec queryable: {e}"))?;
    let (tx_t, rx_t) = inbox::<(String, Vec<u8>)>(QUEUE_BYTES);
    let _transitions = session
        .declare_subscriber(keys.all_actor_transitions())
        .callback(move |s| {
            let bytes = s.payload().to_bytes().into_owned();
            let n = bytes.len();
            let _ = tx_t.send((s.key_expr().as_str().to_owned(), bytes), n);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to transitions: {e}"))?;
    let (tx_r, rx_r) = inbox::<(String, Vec<u8>)>(QUEUE_BYTES);
    let _rollouts = session
        .declare_subscriber(keys.all_imaginer_rollouts())
        .callback(move |s| {
            let bytes = s.payload().to_bytes().into_owned();
            let n = bytes.len();
            let _ = tx_r.send((s.key_expr().as_str().to_owned(), bytes), n);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to rollouts: {e}"))?;
    let (tx_q, rx_q) = inbox::<zenoh::query::Query>(QUERY_QUEUE_BYTES);
    let _contexts = session
        .declare_queryable(keys.replay_contexts())
        .callback(move |q| {
            // Refused, not waited on, when the queue is full: the imaginer asks again.
            let n = q.payload().map_or(0, |p| p.len()).max(QUERY_MIN_BYTES);
            let _ = tx_q.try_send(q, n);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the contexts queryable: {e}"))?;
    let publish = |key: String| {
        session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the publisher on {key}: {e}"))
    };
    let model_pub = publish(keys.world_model_weights())?;
    let policy_pub = publish(keys.policy_weights())?;
    let imaginers: Arc<Mutex<BTreeSet<String>>> = Arc::default();
    let (live, keys_l) = (imaginers.clone(), keys.clone());
    let _imaginers_alive = session
        .liveliness()
        .declare_subscriber(keys.alive_of(Role::Imaginer))
        .history(true)
        .callback(move |s| {
            if let Some((_, imaginer)) = keys_l.role_and_id(s.key_expr().as_str()) {
                let mut g = live.lock().unwrap_or_else(|p| p.into_inner());
                match s.kind() {
                    SampleKind::Put => g.insert(imaginer.to_owned()),
                    SampleKind::Delete => g.remove(imaginer),
                };
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to imaginer liveliness: {e}"))?;
    // Actors whose liveliness token went: the runner forgets them (their data stay in D).
    let departed: Arc<Mutex<Vec<String>>> = Arc::default();
    let (gone, keys_a) = (departed.clone(), keys.clone());
    let _actors_alive = session
        .liveliness()
        .declare_subscriber(keys.alive_of(Role::Actor))
        .callback(move |s| {
            if let (SampleKind::Delete, Some((_, actor))) = (s.kind(), keys_a.role_and_id(s.key_expr().as_str())) {
                let mut g = gone.lock().unwrap_or_else(|p| p.into_inner());
                if g.len() < DEPARTED_QUEUE {
                    g.push(actor.to_owned());
                }
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to actor liveliness: {e}"))?;
    // Why an actor is refused takes a query of its spec (up to 1 s): on this thread, not
    // the loop's, so that forged actor ids cannot stall training.
    let (refused_tx, refused_rx) = mpsc::sync_channel::<String>(REFUSED_QUEUE);
    let (session_r, keys_r, spec_r) = (session.clone(), keys.clone(), cluster_spec.clone());
    let explainer = std::thread::Builder::new()
        .name("refused-actors".into())
        .spawn(move || {
            while let Ok(actor) = refused_rx.recv() {
                let why = query_spec(&session_r, keys_r.actor_spec(&actor), Duration::from_secs(1))
                    .and_then(|spec| mismatch(&spec_r, &spec))
                    .unwrap_or_else(|| "its spec digest differs from the cluster's".to_owned());
                tracing::warn!(actor, "refusing transitions: {why}");
            }
        })
        .map_err(|e| anyhow::anyhow!("starting the refused-actors thread: {e}"))?;
    // A context reply is encoded and sent on this thread, not the loop's: the loop only
    // samples the start histories (a copy out of D), so a large reply cannot stall training.
    let (reply_tx, reply_rx) = mpsc::sync_channel::<(zenoh::query::Query, Result<Contexts, String>)>(REPLY_QUEUE);
    let replier = std::thread::Builder::new()
        .name("context-replies".into())
        .spawn(move || {
            while let Ok((q, reply)) = reply_rx.recv() {
                let sent = match reply {
                    Ok(mut c) => q.reply(q.key_expr().clone(), c.to_bytes()).wait(),
                    Err(e) => q.reply_err(e).wait(),
                };
                if let Err(e) = sent {
                    tracing::debug!("answering a context request: {e}");
                }
            }
        })
        .map_err(|e| anyhow::anyhow!("starting the context-replies thread: {e}"))?;
    let _alive = declare_alive(&session, &keys, Role::Learner, &id)?;
    let metrics = Metrics::new(&session, &keys, Role::Learner, &id)?;
    tracing::info!(id, robot = cluster_spec.robot, task = cluster_spec.task, "learner started");

    let send = |out: Vec<Out>| -> anyhow::Result<()> {
        for o in out {
            match o {
                Out::ModelWeights(mut w) => model_pub
                    .put(w.to_bytes())
                    .wait()
                    .map_err(|e| anyhow::anyhow!("publishing the world model: {e}"))?,
                Out::PolicyWeights(mut w) => {
                    policy_pub.put(w.to_bytes()).wait().map_err(|e| anyhow::anyhow!("publishing the policy: {e}"))?
                }
                Out::Metrics(step, scalars) => {
                    let v: Vec<(&str, f64)> = scalars.iter().map(|(k, x)| (k.as_str(), *x)).collect();
                    metrics.publish(step, &v);
                }
                Out::Refused(actor) => {
                    if let Err(mpsc::TrySendError::Full(actor)) = refused_tx.try_send(actor) {
                        tracing::warn!(actor, "refusing transitions: its spec digest differs from the cluster's");
                    }
                }
                Out::Checkpoint(path) => tracing::debug!(checkpoint = %path.display(), "checkpoint written"),
                Out::BestPolicy(path) => tracing::info!(path = %path.display(), "kept the best evaluated policy"),
                Out::Evaluated(version, e) => tracing::info!(policy_version = version, "evaluation: {}", e.describe()),
            }
        }
        Ok(())
    };
    // A resumed learner republishes what it has, so late joiners get the same versions.
    send(runner.republish()?)?;

    let started = Instant::now();
    while !stop.is_set() {
        let now = started.elapsed().as_secs_f64();
        let got = pump_messages(&rx_t, &mut runner, |r, key, bytes| r.on_transitions(key, bytes, now));
        send(got.1)?;
        pump_messages(&rx_r, &mut runner, |r, key, bytes| {
            r.on_rollout(key, bytes, now);
            Vec::new()
        });
        runner.set_live_imaginers(imaginers.lock().unwrap_or_else(|p| p.into_inner()).len());
        let left = std::mem::take(&mut *departed.lock().unwrap_or_else(|p| p.into_inner()));
        for actor in left {
            runner.actor_left(&actor);
        }
        answer_contexts(&rx_q, &mut runner, &reply_tx);
        let (out, trained) = runner.turn(now)?;
        send(out)?;
        // The imaginers ask for start histories right after a new policy: answer at once.
        answer_contexts(&rx_q, &mut runner, &reply_tx);
        if !trained && !got.0 {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let mut summary = runner.finish()?;
    summary["learner"] = serde_json::Value::String(id);
    println!("{summary}");
    drop(refused_tx);
    if explainer.join().is_err() {
        tracing::warn!("the refused-actors thread panicked");
    }
    drop(reply_tx);
    if replier.join().is_err() {
        tracing::warn!("the context-replies thread panicked");
    }
    drop(_alive);
    let _ = session.close().wait();
    Ok(())
}

/// Hands every queued message to `take`; returns whether any came and what must go out.
fn pump_messages(
    rx: &InboxReceiver<(String, Vec<u8>)>,
    runner: &mut Runner,
    mut take: impl FnMut(&mut Runner, &str, &[u8]) -> Vec<Out>,
) -> (bool, Vec<Out>) {
    let (mut got, mut out) = (false, Vec::new());
    while let Some((key, bytes)) = rx.try_recv() {
        got = true;
        out.extend(take(runner, &key, &bytes));
    }
    (got, out)
}

/// Answers queued context requests, as many as the runner takes before its next turn
/// (the rest wait in the bounded queue), handing each reply to the context-replies thread;
/// while that thread is [`REPLY_QUEUE`] replies behind, the requests wait instead.
fn answer_contexts(
    rx: &InboxReceiver<zenoh::query::Query>,
    runner: &mut Runner,
    replies: &mpsc::SyncSender<(zenoh::query::Query, Result<Contexts, String>)>,
) {
    while runner.may_answer_contexts() {
        let Some(q) = rx.try_recv() else { break };
        let payload = q.payload().map(|p| p.to_bytes().into_owned());
        let reply = runner.on_context_request(payload.as_deref());
        if let Err(mpsc::TrySendError::Full((q, _))) = replies.try_send((q, reply)) {
            // Behind: say so to this one rather than hold a reply the loop cannot send.
            let _ = q.reply_err("the learner is busy answering context requests: ask again").wait();
            break;
        }
    }
}
