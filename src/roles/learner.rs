//! `rwm learner`: the MBPO-PPO learner process, a shell around `rwm_learner::mbpo::Mbpo`.
//!
//! Inputs (zenoh callbacks -> bounded channels -> this loop): transition batches from
//! every actor, rollouts from every imaginer, and `replay/contexts` queries (the query
//! itself is handed to the loop, which answers it from the replay buffer).
//! Outputs: `weights/world_model` and `weights/policy` (versioned), `cluster/spec`
//! (queryable, so mismatching actors are refused at start), metrics, checkpoints.
//! The loop alternates one world-model training step with draining its inputs; a PPO
//! update runs as soon as enough fresh rollouts are in, on a second thread, while this one
//! goes on training the world model (the imaginers wait for the new policy meanwhile). Every `--eval-every-s` the
//! policy is evaluated in the *true* simulator and `eval/upright_fraction` published.
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, Receiver, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use rwm_learner::mbpo::{Mbpo, MbpoConfig, RolloutVerdict};
use rwm_learner::model_free::{evaluate_upright, EvalConfig};
use rwm_protocol::metrics::names;
use rwm_protocol::spec::{mismatch, spec_digest};
use rwm_protocol::{session, ContextRequest, RobotSpec, Role, Rollout, TransitionBatch, Wire};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::shell::{declare_alive, default_id, query_spec, BadMessages, Metrics, NetArgs, RobotArgs, StopFlag};

/// `rwm learner` flags.
#[derive(clap::Args, Debug, Clone)]
pub struct LearnerArgs {
    #[command(flatten)]
    pub net: NetArgs,
    /// The robot and task the cluster trains.
    #[command(flatten)]
    pub robot: RobotArgs,
    /// This learner's id.
    #[arg(long)]
    pub id: Option<String>,
    /// MBPO settings as JSON (see `MbpoConfig`; missing keys keep their defaults).
    #[arg(long)]
    pub mbpo_json: Option<String>,
    /// Folder for checkpoints; a restarted learner resumes from the newest one in it.
    #[arg(long, default_value = "runs/checkpoints")]
    pub checkpoint_dir: PathBuf,
    /// Seconds between checkpoints (one is also written on a clean stop).
    #[arg(long, default_value_t = 60.0)]
    pub checkpoint_every_s: f64,
    /// Seconds between evaluations in the true simulator (0: never).
    #[arg(long, default_value_t = 10.0)]
    pub eval_every_s: f64,
    /// Only ingest and count transitions (no training).
    #[arg(long)]
    pub ingest_only: bool,
    /// An evaluation that reaches this upright fraction is repeated on 16 other starting
    /// states, and the mean of both (32 episodes) is what gets reported: a success claim
    /// rests on more than one draw of starts (`rwm launch` passes its stop level).
    #[arg(long)]
    pub eval_confirm_at: Option<f64>,
    /// libtorch threads for world-model training and PPO updates (more than 1 only pays
    /// on cores nothing else uses).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

/// Runs until SIGINT/SIGTERM.
pub fn run(args: LearnerArgs) -> anyhow::Result<()> {
    let stop = StopFlag::install()?;
    tch::set_num_threads(args.threads.clamp(1, 64) as i32);
    let (keys, net) = args.net.resolve()?;
    let id = args.id.clone().unwrap_or_else(|| default_id("learner"));
    let robot = rwm_actors::robot_by_name(&args.robot.robot, args.robot.task.as_deref(), 1, 0)?;
    let cluster_spec = crate::roles::actor::spec_of(&robot, "cluster");
    drop(robot);
    let cluster_digest = spec_digest(&cluster_spec);
    let mut cfg = MbpoConfig::default();
    if let Some(json) = &args.mbpo_json {
        let mut base = serde_json::to_value(&cfg)?;
        let patch: serde_json::Value = serde_json::from_str(json).context("--mbpo-json is not JSON")?;
        merge(&mut base, patch);
        cfg = serde_json::from_value(base).context("--mbpo-json does not fit MbpoConfig")?;
    }
    tch::manual_seed(cfg.seed as i64);
    let mut mbpo = match Mbpo::latest_checkpoint(&args.checkpoint_dir) {
        Some(path) => {
            let m = Mbpo::load_checkpoint(&path, &cluster_spec)?;
            tracing::info!(checkpoint = %path.display(), policy_version = m.counters().policy_version, "resumed");
            println!(
                "{}",
                serde_json::json!({"resumed_from": path.display().to_string(), "policy_version": m.counters().policy_version, "model_version": m.counters().model_version})
            );
            m
        }
        None => Mbpo::new(cfg, &cluster_spec)?,
    };
    let session = session::open(&net)?;

    let spec_bytes = cluster_spec.clone().to_bytes();
    let _spec_q = session
        .declare_queryable(keys.cluster_spec())
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), spec_bytes.clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the cluster spec queryable: {e}"))?;
    let (tx_t, rx_t) = sync_channel::<(String, Vec<u8>)>(1024);
    let _transitions = session
        .declare_subscriber(keys.all_actor_transitions())
        .callback(move |s| {
            let _ = tx_t.send((s.key_expr().as_str().to_owned(), s.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to transitions: {e}"))?;
    let (tx_r, rx_r) = sync_channel::<(String, Vec<u8>)>(64);
    let _rollouts = session
        .declare_subscriber(keys.all_imaginer_rollouts())
        .callback(move |s| {
            let _ = tx_r.send((s.key_expr().as_str().to_owned(), s.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to rollouts: {e}"))?;
    let (tx_q, rx_q) = sync_channel::<zenoh::query::Query>(64);
    let _contexts = session
        .declare_queryable(keys.replay_contexts())
        .callback(move |q| {
            let _ = tx_q.try_send(q);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the contexts queryable: {e}"))?;
    let publish = |key: String| {
        session
            .declare_publisher(key)
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
    };
    let model_pub = publish(keys.world_model_weights())?;
    let policy_pub = publish(keys.policy_weights())?;
    // Live imaginers: an update waits for one fresh rollout from each (Mbpo::set_live_imaginers).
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
    let _alive = declare_alive(&session, &keys, Role::Learner, &id)?;
    let metrics = Metrics::new(&session, &keys, Role::Learner, &id)?;
    tracing::info!(id, robot = cluster_spec.robot, task = cluster_spec.task, "learner started");

    // A resumed learner republishes what it has, so late joiners get the same versions.
    if mbpo.counters().model_version > 0 {
        model_pub.put(mbpo.model_weights()?.to_bytes()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    if mbpo.counters().policy_version > 0 {
        policy_pub.put(mbpo.policy_weights()?.to_bytes()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
    }

    let mut s = LoopState::default();
    let started = Instant::now();
    let (mut last_report, mut last_ckpt, mut last_eval) = (Instant::now(), Instant::now(), Instant::now());
    while !stop.is_set() {
        let got = drain_transitions(&rx_t, &mut mbpo, &mut s, &session, &keys, &cluster_spec, &cluster_digest);
        if args.ingest_only {
            if !got {
                std::thread::sleep(Duration::from_millis(20));
            }
        } else {
            drain_rollouts(&rx_r, &mut mbpo, &mut s);
            mbpo.set_live_imaginers(imaginers.lock().unwrap_or_else(|p| p.into_inner()).len());
            if mbpo.update_due() {
                let t = Instant::now();
                // The world model trains on this thread while PPO runs on another.
                let (update, model_steps) = mbpo.update_policy_beside_model_training(MAX_MODEL_STEPS_BESIDE_PPO)?;
                if let Some((stats, summary)) = update {
                    s.last_update = Some((stats, summary.mean_reward));
                    policy_pub.put(mbpo.publish_policy()?.to_bytes()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
                }
                s.model_steps_beside_ppo += model_steps.len() as u64;
                if let Some(last) = model_steps.into_iter().last() {
                    s.last_wm = Some(last);
                    if mbpo.model_due() {
                        model_pub.put(mbpo.publish_model()?.to_bytes()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
                    }
                }
                s.busy.ppo += t.elapsed().as_secs_f64();
                // The imaginers ask for start histories right away: answer before training.
                answer_contexts(&rx_q, &mut mbpo, &mut s);
            }
            let t = Instant::now();
            let trained = mbpo.train_world_model()?;
            s.busy.world_model += t.elapsed().as_secs_f64();
            match trained {
                Some(stats) => {
                    s.last_wm = Some(stats);
                    if mbpo.model_due() {
                        model_pub.put(mbpo.publish_model()?.to_bytes()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
                    }
                    if mbpo.policy_due() {
                        policy_pub.put(mbpo.publish_policy()?.to_bytes()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
                        tracing::info!("world model warmed up; first policy published");
                    }
                }
                None if !got => std::thread::sleep(Duration::from_millis(20)),
                None => {}
            }
        }
        answer_contexts(&rx_q, &mut mbpo, &mut s);

        if args.eval_every_s > 0.0
            && mbpo.counters().policy_version > 0
            && last_eval.elapsed().as_secs_f64() >= args.eval_every_s
        {
            let t = Instant::now();
            let evaluated = evaluate_confirmed(&args, mbpo.ppo().policy());
            s.busy.eval += t.elapsed().as_secs_f64();
            match evaluated {
                Ok(r) => {
                    let version = mbpo.counters().policy_version;
                    s.last_eval = Some((r.success_fraction, r.mean_return, version));
                    // Keep the best evaluated policy: training oscillates, and the launcher's
                    // final evaluation (on other starting states) judges this one.
                    if s.best_eval.is_none_or(|b| r.success_fraction > b) {
                        s.best_eval = Some(r.success_fraction);
                        let dir = args.checkpoint_dir.join("best_policy");
                        mbpo.ppo().save(&dir)?;
                        let note = serde_json::json!({
                            "policy_version": version, "upright_fraction": r.success_fraction, "mean_return": r.mean_return,
                            "real_transitions": s.ingested, "wall_s": started.elapsed().as_secs_f64(),
                        });
                        std::fs::write(dir.join("selection.json"), note.to_string())?;
                    }
                }
                Err(e) => tracing::warn!("evaluation failed: {e}"),
            }
            last_eval = Instant::now();
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            publish_metrics(&metrics, &mbpo, &mut s, started);
            last_report = Instant::now();
        }
        if !args.ingest_only
            && mbpo.counters().policy_version > 0
            && last_ckpt.elapsed().as_secs_f64() >= args.checkpoint_every_s
        {
            mbpo.save_checkpoint(&args.checkpoint_dir)?;
            last_ckpt = Instant::now();
        }
    }
    let ckpt = if !args.ingest_only && mbpo.counters().policy_version > 0 {
        Some(mbpo.save_checkpoint(&args.checkpoint_dir)?.display().to_string())
    } else {
        None
    };
    let c = mbpo.counters();
    println!(
        "{}",
        serde_json::json!({
            "learner": id, "transitions": s.ingested, "bad_messages": s.bad.count(), "refused": s.refused,
            "policy_version": c.policy_version, "model_version": c.model_version, "stale_rollouts": c.stale_rollouts,
            "imagined_transitions": c.imagined_transitions, "checkpoint": ckpt,
            "last_eval_upright_fraction": s.last_eval.map(|e| e.0),
            "best_eval_upright_fraction": s.best_eval,
        })
    );
    drop(_alive);
    let _ = session.close().wait();
    Ok(())
}

#[derive(Default)]
struct LoopState {
    bad: BadMessages,
    refused: BTreeMap<String, u64>,
    per_actor: BTreeMap<String, Instant>,
    ingested: u64,
    window: u64,
    window_start: Option<Instant>,
    last_wm: Option<rwm_learner::world_model_training::TrainStats>,
    last_update: Option<(rwm_learner::ppo::UpdateStats, f64)>,
    last_eval: Option<(f64, f64, u64)>,
    best_eval: Option<f64>,
    busy: Busy,
    /// World-model steps made beside PPO updates (on the learner's second core).
    model_steps_beside_ppo: u64,
}

/// At most this many world-model steps beside one PPO update (an update takes about 10).
const MAX_MODEL_STEPS_BESIDE_PPO: usize = 64;

/// Seconds the learner loop spent on each kind of work since the last metrics report.
#[derive(Default)]
struct Busy {
    ppo: f64,
    world_model: f64,
    contexts: f64,
    eval: f64,
}

#[allow(clippy::too_many_arguments)]
fn drain_transitions(
    rx: &Receiver<(String, Vec<u8>)>,
    mbpo: &mut Mbpo,
    s: &mut LoopState,
    session: &zenoh::Session,
    keys: &rwm_protocol::Keys,
    cluster: &RobotSpec,
    digest: &str,
) -> bool {
    let mut got = false;
    loop {
        let (key, bytes) = match rx.try_recv() {
            Ok(m) => m,
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => return got,
        };
        got = true;
        let batch = match TransitionBatch::from_bytes(&bytes) {
            Ok(b) => b,
            Err(e) => {
                s.bad.record(&key, &e);
                continue;
            }
        };
        if batch.spec_digest != digest {
            let n = s.refused.entry(batch.actor_id.clone()).or_default();
            if *n == 0 {
                let why = query_spec(session, keys.actor_spec(&batch.actor_id), Duration::from_secs(1))
                    .and_then(|spec| mismatch(cluster, &spec))
                    .unwrap_or_else(|| "its spec digest differs from the cluster's".to_owned());
                tracing::warn!(actor = batch.actor_id, "refusing transitions: {why}");
            }
            *n += 1;
            continue;
        }
        if let Err(e) =
            batch.check_against(cluster).map_err(anyhow::Error::from).and_then(|_| mbpo.add_transitions(&batch))
        {
            s.bad.record(&key, &e);
            continue;
        }
        s.ingested += batch.count as u64;
        s.window += batch.count as u64;
        s.per_actor.insert(batch.actor_id.clone(), Instant::now());
    }
}

fn drain_rollouts(rx: &Receiver<(String, Vec<u8>)>, mbpo: &mut Mbpo, s: &mut LoopState) {
    while let Ok((key, bytes)) = rx.try_recv() {
        match Rollout::from_bytes(&bytes) {
            Ok(r) => {
                if mbpo.add_rollout(r) == RolloutVerdict::Invalid {
                    s.bad.record(&key, &"rollout shape does not fit the policy");
                }
            }
            Err(e) => s.bad.record(&key, &e),
        }
    }
}

fn answer_contexts(rx: &Receiver<zenoh::query::Query>, mbpo: &mut Mbpo, s: &mut LoopState) {
    let t = Instant::now();
    while let Ok(q) = rx.try_recv() {
        let req = q.payload().map(|p| ContextRequest::from_bytes(&p.to_bytes()));
        let reply = match req {
            Some(Ok(r)) => mbpo.contexts(r.count as usize, r.history as usize).map_err(|e| e.to_string()),
            Some(Err(e)) => Err(format!("bad context request: {e}")),
            None => Err("a context request needs a ContextRequest payload".to_owned()),
        };
        let _ = match reply {
            Ok(mut c) => q.reply(q.key_expr().clone(), c.to_bytes()).wait(),
            Err(e) => q.reply_err(e).wait(),
        };
    }
    s.busy.contexts += t.elapsed().as_secs_f64();
}

fn publish_metrics(metrics: &Metrics, mbpo: &Mbpo, s: &mut LoopState, started: Instant) {
    let since = s.window_start.replace(Instant::now()).unwrap_or(started);
    let rate = s.window as f64 / since.elapsed().as_secs_f64().max(1e-3);
    s.window = 0;
    let active = s.per_actor.values().filter(|t| t.elapsed() < Duration::from_secs(5)).count();
    let c = mbpo.counters();
    let mut v: Vec<(&str, f64)> = vec![
        (names::STEPS_PER_SECOND, rate),
        (names::INGESTED, s.ingested as f64),
        (names::ACTORS, active as f64),
        (names::BAD_MESSAGES, s.bad.count() as f64),
        (names::REFUSED, s.refused.values().sum::<u64>() as f64),
        ("learner/replay_transitions", mbpo.replay().transitions() as f64),
        ("learner/policy_version", c.policy_version as f64),
        ("learner/model_version", c.model_version as f64),
        ("learner/model_steps", mbpo.model_steps() as f64),
        ("learner/model_steps_beside_ppo", s.model_steps_beside_ppo as f64),
        ("learner/stale_rollouts", c.stale_rollouts as f64),
        ("learner/imagined_transitions", c.imagined_transitions as f64),
        ("charts/wall_s", started.elapsed().as_secs_f64()),
    ];
    // Where the loop's time went (fractions of the wall time since the last report;
    // world-model steps beside a PPO update count as PPO time).
    let span = since.elapsed().as_secs_f64().max(1e-3);
    let b = std::mem::take(&mut s.busy);
    v.extend([
        ("learner/time_share_ppo", b.ppo / span),
        ("learner/time_share_world_model", b.world_model / span),
        ("learner/time_share_contexts", b.contexts / span),
        ("learner/time_share_eval", b.eval / span),
    ]);
    if let Some(w) = &s.last_wm {
        v.extend([
            ("losses/world_model", w.loss),
            ("world_model/relative_error", w.relative_error),
            ("world_model/coverage_1sigma", w.coverage_1sigma),
            ("world_model/coverage_2sigma", w.coverage_2sigma),
        ]);
    }
    if let Some((u, r)) = &s.last_update {
        v.extend([
            ("losses/policy", u.policy_loss),
            ("losses/value", u.value_loss),
            ("charts/approx_kl", u.approx_kl),
            ("charts/learning_rate", u.learning_rate),
            ("charts/action_std", u.action_std),
            ("charts/imagined_reward_per_step", *r),
        ]);
    }
    if let Some((frac, ret, version)) = s.last_eval {
        v.extend([
            ("eval/upright_fraction", frac),
            ("charts/real_return", ret),
            ("eval/policy_version", version as f64),
        ]);
    }
    metrics.publish(c.policy_version, &v);
}

/// Overlays `patch` onto `base` (objects merged key by key).
fn merge(base: &mut serde_json::Value, patch: serde_json::Value) {
    match (base, patch) {
        (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
            for (k, v) in p {
                merge(b.entry(k).or_insert(serde_json::Value::Null), v);
            }
        }
        (b, p) => *b = p,
    }
}

/// Evaluates the policy on the default starts; when that reaches `--eval-confirm-at`, again
/// on other starts, and merges both into one report over all episodes.
fn evaluate_confirmed(
    args: &LearnerArgs,
    policy: &rwm_nets::policy::ActorCritic,
) -> Result<rwm_learner::model_free::EvalReport, rwm_learner::model_free::ModelFreeError> {
    let (robot, task) = (&args.robot.robot, args.robot.task.as_deref());
    let first = evaluate_upright(robot, task, policy, &EvalConfig::default())?;
    let Some(level) = args.eval_confirm_at.filter(|&l| first.success_fraction >= l) else {
        return Ok(first);
    };
    let second = evaluate_upright(robot, task, policy, &EvalConfig { seed: 2_000_003, ..EvalConfig::default() })?;
    let mut merged = first.clone();
    merged.episode_fractions.extend(&second.episode_fractions);
    merged.success_fraction = merged.episode_fractions.iter().sum::<f64>() / merged.episode_fractions.len() as f64;
    merged.mean_return = 0.5 * (first.mean_return + second.mean_return);
    merged.terminated_episodes += second.terminated_episodes;
    tracing::info!(
        first = first.success_fraction,
        second = second.success_fraction,
        level,
        "evaluation reached the confirmation level; repeated on other starts"
    );
    Ok(merged)
}
