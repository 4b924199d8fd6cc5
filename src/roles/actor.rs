//! `rwm actor`: steps a robot's environments and publishes transition batches.
//!
//! Start-up: build the robot (a named robot or a URDF file), ask the cluster for
//! its spec and refuse to join on a mismatch, publish this actor's spec, declare
//! liveliness, wait until a recorder hears (so nothing is lost), then loop: act
//! (the latest policy received, or the task's data-collection policy before there is one), step, and
//! publish a batch every `--steps-per-batch` control steps with the next sequence
//! number. On a clean stop the actor waits until a recorder confirms that it has
//! every batch, then prints `{"actor":..., "batches_sent":..., "transitions_sent":...}`.
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rwm_actors::{Robot, StepBatch};
use rwm_protocol::delivery::Unconfirmed;
use rwm_protocol::metrics::{names, unix_ns};
use rwm_protocol::spec::{mismatch, spec_digest};
use rwm_protocol::{session, Keys, RobotSpec, Role, TransitionBatch, Weights, Wire};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::actor_policy::ActorPolicy;
use crate::config::{ActorsConfig, ClusterConfig};
use crate::shell::{alive_ids, declare_alive, default_id, query_spec, ClusterRobotArgs, Metrics, NetArgs, StopFlag};

/// `rwm actor` flags. With `--config` (what `rwm launch` does) the robot and the
/// `[actors]` settings come from that file; without it, from the flags below, whose
/// defaults are the typed configuration's (`rwm launch --print-config`).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ActorArgs {
    #[command(flatten)]
    pub(crate) net: NetArgs,
    /// The cluster configuration (TOML) to take the robot and `[actors]` settings from.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) robot: ClusterRobotArgs,
    /// Parallel environments this actor steps (`actors.envs`).
    #[arg(long, default_value_t = ActorsConfig::default().envs, conflicts_with = "config")]
    pub(crate) envs: usize,
    /// Control steps per published batch; a batch holds envs x steps transitions
    /// (`actors.steps_per_batch`).
    #[arg(long, default_value_t = ActorsConfig::default().steps_per_batch, conflicts_with = "config")]
    pub(crate) steps_per_batch: usize,
    /// Pace control at 1/dt steps per second like a real robot (true), or step as fast as
    /// possible (false); `--realtime` alone means true (`actors.realtime`).
    #[arg(long, default_value_t = ActorsConfig::default().realtime, num_args = 0..=1, default_missing_value = "true",
          action = clap::ArgAction::Set, conflicts_with = "config")]
    pub(crate) realtime: bool,
    /// Simulator threads (0: 1 when paced at real time, every core this process may use
    /// when flat out; `actors.threads`).
    #[arg(long, default_value_t = ActorsConfig::default().threads, conflicts_with = "config")]
    pub(crate) threads: usize,
    /// Stop after this many control steps (default: run until stopped).
    #[arg(long)]
    pub(crate) max_steps: Option<u64>,
    /// Random seed (same seed, same trajectories under the same policy).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// This actor's id, unique in the cluster (default: actor-<pid>).
    #[arg(long)]
    pub(crate) id: Option<String>,
    /// Seconds to wait for a recorder before giving up (0: do not wait, transitions
    /// sent while no recorder listens are not logged).
    #[arg(long, default_value_t = 30.0)]
    pub(crate) wait_recorder_s: f64,
    /// Act only with the task's data-collection policy, never with learned weights: the
    /// scripted trot (anymal_velocity), balance exploration (g1_velocity), random
    /// joint-space commands (arm_reach), smooth random actions (any other task). Without it,
    /// the actor acts with that policy until the first weights arrive.
    #[arg(long)]
    pub(crate) data_policy: bool,
    /// The scripted trot's action noise, spread over the environments from this / envs to
    /// this (stationary std in action units; default: the trot's own 0.05 everywhere).
    /// Wider noise records the off-gait actions a learning policy will try.
    #[arg(long)]
    pub(crate) action_noise: Option<f32>,
    /// Start without the check of a legged robot's bound roles (feet that touch the ground
    /// at the default pose, contact links with colliders)
    #[arg(long)]
    pub(crate) skip_check: bool,
    /// Most MiB of sent batches kept until a recorder confirms them on disk (resent after a
    /// recorder restart or a link cut); when reached, the robot stops stepping until
    /// confirmations free space. 0 keeps nothing (no resend)
    #[arg(long, default_value_t = 256)]
    pub(crate) unconfirmed_mb: usize,
    /// Beyond --unconfirmed-mb, keep up to this many MiB more of unconfirmed batches in a
    /// file in --spill-dir before the robot stops (0: no spill file). It bounds memory; it
    /// does not survive a crash of the actor
    #[arg(long, default_value_t = 0)]
    pub(crate) spill_mb: usize,
    /// Folder of the spill file (default: ~/.cache/rwm/spill, readable by this user only;
    /// the file itself is always 0600)
    #[arg(long)]
    pub(crate) spill_dir: Option<PathBuf>,
    /// Fill batches with synthetic values instead of stepping physics (for
    /// benchmarking the data plane alone; never for training).
    #[arg(long, hide = true)]
    pub(crate) synthetic: bool,
}

/// Runs the actor until SIGINT/SIGTERM or `--max-steps`.
pub(crate) fn run(args: ActorArgs) -> anyhow::Result<()> {
    let stop = StopFlag::install()?;
    run_until(args, stop)
}

/// Runs the actor until `stop` is set or `--max-steps`.
pub(crate) fn run_until(mut args: ActorArgs, stop: StopFlag) -> anyhow::Result<()> {
    let (keys, net) = args.net.resolve()?;
    let id = args.id.clone().unwrap_or_else(|| default_id("actor"));
    rwm_protocol::keys::check_chunk("actor id", &id)?;
    if let Some(path) = &args.config {
        let c = ClusterConfig::load(path)?;
        (args.envs, args.steps_per_batch, args.realtime, args.threads) =
            (c.actors.envs, c.actors.steps_per_batch, c.actors.realtime, c.actors.threads);
        args.robot = ClusterRobotArgs {
            robot: c.robot.name.clone(),
            task: c.robot.task().map(str::to_owned),
            binding: (!c.robot.binding.is_empty()).then(|| PathBuf::from(&c.robot.binding)),
            shift: c.robot.shift,
        };
    }
    if args.envs == 0 || args.steps_per_batch == 0 {
        bail!("--envs ({}) and --steps-per-batch ({}) must be at least 1", args.envs, args.steps_per_batch);
    }
    let binding = args.robot.binding.as_deref().map(rwm_actors::RobotBinding::load).transpose()?;
    let mut robot = rwm_actors::robot_with_binding(
        &args.robot.robot,
        args.robot.task.as_deref(),
        binding.as_ref(),
        args.envs,
        args.seed,
    )
    .with_context(|| format!("building robot {:?}", args.robot.robot))?;
    if !args.robot.shift.is_nominal() {
        robot.set_shift(args.robot.shift)?;
        tracing::info!(shift = %args.robot.shift, "a shifted robot");
    }
    // The check before start: a legged robot whose bound feet do not touch the ground at
    // its default pose, or whose contact links have no collider, would train on wrong inputs.
    if robot.info().task == "anymal_velocity" && !args.skip_check {
        let check =
            rwm_actors::check::check_standing(&args.robot.robot, Some("anymal_velocity"), binding.as_ref(), 1, 1.0)?;
        if !check.warnings.is_empty() {
            bail!(
                "robot {:?} does not fit {}: {}. Fix the binding (--binding), or pass --skip-check to run anyway",
                args.robot.robot,
                check.task,
                check.warnings.join("; ")
            );
        }
    }
    robot.set_threads(match (args.threads, args.realtime) {
        (0, true) => 1,
        (n, _) => n,
    });
    let mut spec = rwm_actors::spec_of(&robot, &id);
    let digest = spec_digest(&spec);
    let session = session::open(&net)?;

    // Refuse to join a cluster that trains another robot or task.
    if let Some(cluster) = query_spec(&session, keys.cluster_spec(), Duration::from_secs(2)) {
        if let Some(why) = mismatch(&cluster, &spec) {
            bail!(
                "refused by cluster {:?}: {why}. Start this actor with --robot/--task matching the cluster ({} / {}), or join another cluster with --cluster",
                args.net.cluster,
                cluster.robot,
                cluster.task
            );
        }
    }

    let spec_bytes = spec.to_bytes();
    let spec_reply = spec_bytes.clone();
    let _spec_q = session
        .declare_queryable(keys.actor_spec(&id))
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), spec_reply.clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the spec queryable: {e}"))?;
    let publisher = session
        .declare_publisher(keys.actor_transitions(&id))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the transition publisher: {e}"))?;
    let _alive = declare_alive(&session, &keys, Role::Actor, &id)?;
    let metrics = Metrics::new(&session, &keys, Role::Actor, &id)?;
    let mut policy = ActorPolicy::new(&spec, args.envs, args.seed, args.action_noise)?;
    let inbox = WeightsInbox::new(&session, &keys, &spec)?;
    if args.data_policy {
        tracing::info!(policy = policy.data_policy_name(), "acting with the task's data-collection policy only");
    }

    if args.wait_recorder_s > 0.0 {
        let deadline = Instant::now() + Duration::from_secs_f64(args.wait_recorder_s);
        while alive_ids(&session, &keys, Role::Recorder, Duration::from_millis(500)).is_empty() {
            if Instant::now() > deadline || stop.is_set() {
                bail!(
                    "no recorder in cluster {:?} at {} after {} s: start one (`rwm launch` does) or pass --wait-recorder-s 0 to run unlogged",
                    args.net.cluster,
                    args.net.connect,
                    args.wait_recorder_s
                );
            }
        }
    }
    // Put the spec after the recorder is known to listen, so it lands in the log.
    session
        .put(keys.actor_spec(&id), spec_bytes)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("publishing the spec: {e}"))?;
    tracing::info!(id, robot = spec.robot, task = spec.task, envs = args.envs, "actor started");

    let act_dim = spec.act_dim();
    let mut actions = vec![0f32; args.envs * act_dim];
    let mut step = StepBatch::default();
    let mut seq = 0u64;
    let mut transitions_sent = 0u64;
    let mut steps = 0u64;
    let (mut episodes, mut return_sum, mut returns_n) = (0u64, 0f64, 0u64);
    let mut running_return = vec![0f64; args.envs];
    let (mut last_report, mut window_start, mut window_steps) = (Instant::now(), Instant::now(), 0u64);
    let started = Instant::now();
    // This process's epoch: a restart under the same id numbers its batches from 0 again.
    let epoch = unix_ns();
    let mut batch = TransitionBatch::default();
    // At-least-once delivery: batches are kept until a recorder has them on disk (logged
    // runs only: an unlogged actor has nobody to confirm).
    let delivery = args.wait_recorder_s > 0.0 && args.unconfirmed_mb > 0;
    let mut unconfirmed = if delivery && args.spill_mb > 0 {
        let dir = args.spill_dir.clone().unwrap_or_else(|| rwm_protocol::secret::cache_dir().join("spill"));
        Unconfirmed::with_spill(args.unconfirmed_mb << 20, &dir, &format!("{id}-{epoch}"), args.spill_mb << 20)?
    } else {
        Unconfirmed::new(args.unconfirmed_mb << 20)
    };
    let watch = ProgressWatch::start(&session, &keys, &id);
    let mut rate_notice = RateNotice::new(started);
    let per_batch = args.envs * args.steps_per_batch;
    let mut paced_from = started;

    while !stop.is_set() && args.max_steps.is_none_or(|m| steps < m) {
        // Weights never taken up: the data-collection policy acts throughout. New weights
        // are taken up only as a batch begins, so that every step of a batch was acted by
        // the policy version it is sent with.
        if !args.data_policy && batch.count == 0 {
            inbox.deliver(&mut policy);
        }
        policy.act(robot.policy_observations(), &mut actions);
        if args.synthetic {
            synthetic_step(&spec, args.envs, steps, &actions, &mut step);
        } else {
            step.clear();
            robot.step(&actions, &mut step).context("stepping the robot")?;
        }
        for (i, ret) in running_return.iter_mut().enumerate().take(step.len()) {
            *ret += step.reward[i] as f64;
            if step.terminated[i] || step.truncated[i] {
                episodes += 1;
                return_sum += *ret;
                returns_n += 1;
                *ret = 0.0;
            }
        }
        step.append_to(&mut batch);
        steps += 1;
        window_steps += 1;
        if steps % args.steps_per_batch as u64 == 0 || args.max_steps == Some(steps) {
            batch.actor_id.clone_from(&id);
            batch.seq = seq;
            batch.epoch = epoch;
            batch.spec_digest.clone_from(&digest);
            batch.policy_version = policy.version();
            batch.sent_unix_ns = unix_ns();
            batch.acked = unconfirmed.confirmed();
            let n = batch.count as u64;
            let bytes = batch.to_bytes();
            if delivery {
                unconfirmed.push(seq, bytes.clone(), Instant::now());
            }
            publisher.put(bytes).wait().map_err(|e| anyhow::anyhow!("publishing batch {seq}: {e}"))?;
            seq += 1;
            transitions_sent += n;
            batch = TransitionBatch::default();
            if delivery {
                keep_delivering(&mut unconfirmed, &watch, &publisher, per_batch)?;
                // The bound is reached: hold the robot (no more steps) until a recorder
                // confirms; batches are never dropped.
                if unconfirmed.is_full() {
                    let paused = Instant::now();
                    tracing::warn!(
                        id,
                        mb = unconfirmed.bytes() >> 20,
                        spilled_mb = unconfirmed.spilled_bytes() >> 20,
                        "no recorder confirms the batches sent: the robot stops until one does (--unconfirmed-mb, --spill-mb)"
                    );
                    while unconfirmed.is_full() && !stop.is_set() {
                        rate_notice.check(&watch, &id, transitions_sent, paused.elapsed());
                        keep_delivering(&mut unconfirmed, &watch, &publisher, per_batch)?;
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    tracing::info!(
                        id,
                        seconds = paused.elapsed().as_secs_f64(),
                        "confirmations came back: the robot goes on"
                    );
                    paced_from += paused.elapsed();
                    rate_notice.held += paused.elapsed();
                }
            }
        }
        if args.realtime {
            let due = paced_from + Duration::from_secs_f64(steps as f64 * spec.dt);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            rate_notice.check(&watch, &id, transitions_sent, Duration::ZERO);
            let rate = (window_steps * args.envs as u64) as f64 / window_start.elapsed().as_secs_f64();
            (window_start, window_steps) = (Instant::now(), 0);
            let mut scalars = vec![
                (names::STEPS_PER_SECOND, rate),
                (names::TRANSITIONS_SENT, transitions_sent as f64),
                (names::BATCHES_SENT, seq as f64),
                (names::EPISODES, episodes as f64),
                (names::POLICY_VERSION, policy.version() as f64),
            ];
            if returns_n > 0 {
                scalars.push((names::EPISODE_RETURN, return_sum / returns_n as f64));
                (return_sum, returns_n) = (0.0, 0);
            }
            metrics.publish(steps * args.envs as u64, &scalars);
            last_report = Instant::now();
        }
    }
    spec.num_envs = args.envs as u32;

    // Clean stop: make sure a recorder has everything before leaving.
    let deadline = Instant::now() + Duration::from_secs(10);
    while watch.confirmed() < seq && Instant::now() < deadline {
        if delivery {
            keep_delivering(&mut unconfirmed, &watch, &publisher, per_batch)?;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let confirmed = watch.confirmed() >= seq;
    let batches_confirmed = watch.confirmed();
    drop(watch);
    metrics.publish(
        steps * args.envs as u64,
        &[
            (names::TRANSITIONS_SENT, transitions_sent as f64),
            (names::BATCHES_SENT, seq as f64),
            (names::EPISODES, episodes as f64),
        ],
    );
    if !confirmed && args.wait_recorder_s > 0.0 {
        tracing::warn!(id, batches = seq, "no recorder confirmed every batch before exit");
    }
    println!(
        "{}",
        serde_json::json!({"actor": id, "batches_sent": seq, "transitions_sent": transitions_sent, "recorder_confirmed": confirmed, "batches_confirmed": batches_confirmed, "recorder_rate_bound": rate_notice.bound, "spilled_batches": unconfirmed.spilled(), "resent_batches": unconfirmed.resent(), "policy_safe_holds": policy.safe_holds(), "seconds": started.elapsed().as_secs_f64()})
    );
    drop(_alive);
    let _ = session.close().wait();
    Ok(())
}

/// After this long without a confirmation the unconfirmed batches are sent again.
const RESEND_AFTER: Duration = Duration::from_secs(3);

/// While a recorder bounds this actor's rate, a resend holds at most this many seconds
/// of the bound (more than a recorder's burst of 5 s by default): the recorder takes no
/// more in a resend period, and the rest would only load the link and the recorder.
const BOUNDED_RESEND_S: u64 = 10;

/// Takes up the latest confirmation and resends what stalled (`per_batch`: transitions in
/// a full batch).
fn keep_delivering(
    unconfirmed: &mut Unconfirmed,
    watch: &ProgressWatch,
    publisher: &zenoh::pubsub::Publisher<'_>,
    per_batch: usize,
) -> anyhow::Result<()> {
    unconfirmed.confirm(watch.confirmed());
    let most = watch
        .rate_bound()
        .map_or(usize::MAX, |(_, bound)| (bound.saturating_mul(BOUNDED_RESEND_S) as usize).div_ceil(per_batch.max(1)));
    unconfirmed.resend_due_at_most(Instant::now(), RESEND_AFTER, most, |bytes| {
        publisher.put(bytes).wait().map_err(|e| anyhow::anyhow!("resending a batch: {e}"))
    })?;
    Ok(())
}

/// The highest progress any recorder reports for this actor (the prefix of its batches on
/// disk), polled in the background so that the control loop never waits on a query.
struct ProgressWatch {
    confirmed: Arc<std::sync::atomic::AtomicU64>,
    /// A recorder that refuses this actor's batches over its rate bound, and the bound
    /// (transitions/s), as of the latest poll.
    rate_bound: Arc<Mutex<Option<(String, u64)>>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ProgressWatch {
    fn start(session: &zenoh::Session, keys: &Keys, id: &str) -> Self {
        use std::sync::atomic::Ordering;
        let confirmed = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (session, key, id) = (session.clone(), keys.all_recorder_progress(), id.to_owned());
        let rate_bound: Arc<Mutex<Option<(String, u64)>>> = Arc::default();
        let (c, s, b) = (confirmed.clone(), stop.clone(), rate_bound.clone());
        let bound_entry = Keys::progress_rate_bound(&id);
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                if let Ok(replies) = session.get(&key).timeout(Duration::from_millis(500)).wait() {
                    let mut bounded = None;
                    while let Ok(reply) = replies.recv() {
                        let Ok(sample) = reply.result() else { continue };
                        let progress: std::collections::BTreeMap<String, u64> =
                            serde_json::from_slice(&sample.payload().to_bytes()).unwrap_or_default();
                        if let Some(&p) = progress.get(&id) {
                            c.fetch_max(p, Ordering::Relaxed);
                        }
                        if let Some(&bound) = progress.get(&bound_entry) {
                            // The reply comes under `recorder/<id>/progress`.
                            let key = sample.key_expr().as_str();
                            let recorder = key.rsplit('/').nth(1).unwrap_or("?").to_owned();
                            bounded = Some((recorder, bound));
                        }
                    }
                    *b.lock().unwrap_or_else(|p| p.into_inner()) = bounded;
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        });
        Self { confirmed, stop, rate_bound, thread: Some(thread) }
    }

    fn confirmed(&self) -> u64 {
        self.confirmed.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The recorder that bounds this actor's rate now, and its bound in transitions/s.
    fn rate_bound(&self) -> Option<(String, u64)> {
        self.rate_bound.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// How often the warning that a recorder bounds this actor's rate is repeated while it does.
const RATE_WARN_EVERY: Duration = Duration::from_secs(30);

/// The warning that a recorder refuses this actor's batches over its rate bound: the
/// batches are safe (kept and resent), but the actor runs slower than it could, and the
/// one who runs it should know why and what raises the bound.
struct RateNotice {
    warned: Option<Instant>,
    /// When the rate of the next warning is measured from, and the transitions sent then.
    since: (Instant, u64),
    /// Time the robot stood still for want of confirmations, excluded from the rate.
    held: Duration,
    held_at_since: Duration,
    /// The last bound a recorder named (for the exit report).
    bound: Option<u64>,
}

impl RateNotice {
    fn new(started: Instant) -> Self {
        Self { warned: None, since: (started, 0), held: Duration::ZERO, held_at_since: Duration::ZERO, bound: None }
    }

    /// Warns if a recorder bounds this actor now and the last warning is [`RATE_WARN_EVERY`]
    /// old; `holding` is how long the robot has been standing still so far in a hold that
    /// is not over yet (not counted in `held`).
    fn check(&mut self, watch: &ProgressWatch, id: &str, transitions_sent: u64, holding: Duration) {
        let Some((recorder, bound)) = watch.rate_bound() else { return };
        self.bound = Some(bound);
        if self.warned.is_some_and(|t| t.elapsed() < RATE_WARN_EVERY) {
            return;
        }
        let held = self.held + holding;
        let stepping = self.since.0.elapsed().saturating_sub(held.saturating_sub(self.held_at_since));
        let rate = (transitions_sent - self.since.1) as f64 / stepping.as_secs_f64().max(1e-3);
        tracing::warn!(
            id,
            recorder,
            bound,
            rate = rate.round(),
            "recorder {recorder:?} records at most {bound} transitions/s of each actor and this one sends {:.0} \
             transitions/s: its batches over the bound are not confirmed, they wait here and are resent (none is \
             lost), and the robot stops while --unconfirmed-mb is full. Raise the bound with `rwm record \
             --max-actor-rate` (`recorder.max_actor_rate` in the cluster configuration), or send less",
            rate
        );
        self.warned = Some(Instant::now());
        (self.since, self.held_at_since) = ((Instant::now(), transitions_sent), held);
    }
}

impl Drop for ProgressWatch {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Synthetic transitions of the spec's shape (data-plane benchmark only).
fn synthetic_step(spec: &RobotSpec, envs: usize, t: u64, actions: &[f32], out: &mut StepBatch) {
    let (o, c, k) = (spec.obs_dim(), spec.priv_dim(), spec.cmd_dim());
    out.clear();
    let steps = spec.episode_steps.max(1) as u64;
    for e in 0..envs {
        let x = (t as f32 * 0.01 + e as f32).sin();
        out.env.push(e as u32);
        out.episode.push(t / steps);
        out.step.push((t % steps) as u32);
        out.obs.extend(std::iter::repeat_n(x, o));
        out.action.extend_from_slice(&actions[e * spec.act_dim()..(e + 1) * spec.act_dim()]);
        out.reward.push(x);
        out.next_obs.extend(std::iter::repeat_n(x, o));
        out.next_privileged.extend(std::iter::repeat_n(0.0, c));
        out.terminated.push(false);
        out.truncated.push(t % steps == steps - 1);
        out.command.extend(std::iter::repeat_n(0.0, k));
    }
}

/// The newest policy weights that arrived on `weights/policy`, kept until the actor's loop
/// offers them to its [`ActorPolicy`] (which checks them).
struct WeightsInbox {
    latest: Arc<Mutex<Option<Weights>>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl WeightsInbox {
    /// Listens for weights; those for a spec other than `spec` are dropped on arrival, so
    /// that they cannot crowd out the ones this robot can take.
    fn new(session: &zenoh::Session, keys: &Keys, spec: &RobotSpec) -> anyhow::Result<Self> {
        let latest: Arc<Mutex<Option<Weights>>> = Arc::default();
        let sink = latest.clone();
        let digest = spec_digest(spec);
        let subscriber = session
            .declare_subscriber(keys.policy_weights())
            .callback(move |s| match Weights::from_bytes(&s.payload().to_bytes()) {
                Ok(w) if w.spec_digest == digest => {
                    let mut slot = sink.lock().unwrap_or_else(|p| p.into_inner());
                    // Keep the newest: an older version arriving late never hides a newer one.
                    if slot.as_ref().is_none_or(|old| w.version > old.version) {
                        *slot = Some(w);
                    }
                }
                Ok(w) => tracing::warn!(version = w.version, "ignoring policy weights trained for another spec"),
                Err(e) => tracing::warn!("ignoring policy weights that do not decode: {e}"),
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to policy weights: {e}"))?;
        Ok(Self { latest, _subscriber: subscriber })
    }

    /// Offers what arrived since the last call to `policy`; a refusal is logged.
    fn deliver(&self, policy: &mut ActorPolicy) {
        let Some(w) = self.latest.lock().unwrap_or_else(|p| p.into_inner()).take() else { return };
        if let Err(refusal) = policy.offer(&w) {
            tracing::warn!("refusing {refusal}");
        }
    }
}
