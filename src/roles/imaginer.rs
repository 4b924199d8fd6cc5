//! `rwm imaginer`: one worker of the imagination pool.
//!
//! Loop: take the latest world model and policy weights (zenoh subscribers keep the
//! newest of each), ask the learner for start histories on `replay/contexts` (of the
//! learner's own history M: the request asks for history 0), roll the
//! policy out inside the model (`rwm_imaginer::imagine`), and publish the rollout on
//! `imaginer/<id>/rollouts` tagged with the policy and model versions it came from.
//! Workers share nothing but the learner, so more workers give proportionally more
//! imagined steps per second (until the cores run out), and a dead worker is simply
//! missed.
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use rwm_imaginer::{imagine, Imagination, ImaginationStats};
use rwm_nets::device::DeviceChoice;
use rwm_nets::policy::{ActorCritic, PolicyConfig};
use rwm_nets::weights::load_safetensors;
use rwm_nets::world_model::{WorldModel, WorldModelConfig};
use rwm_protocol::metrics::names;
use rwm_protocol::{session, ContextRequest, Contexts, RobotSpec, Role, Weights, Wire};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::config::{ClusterConfig, ImaginersConfig};
use crate::shell::{declare_alive, default_id, query_spec, Metrics, NetArgs, StopFlag};

/// `rwm imaginer` flags. With `--config` the imagination settings come from that file
/// (what `rwm launch` does); without it, from the flags below, whose defaults are the
/// typed configuration's (`rwm launch --print-config`, section `[imaginers]`).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ImaginerArgs {
    #[command(flatten)]
    pub(crate) net: NetArgs,
    /// The cluster configuration (TOML) to take the `[imaginers]` settings from.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Imagined environments per rollout (`imaginers.envs`; paper: 4096 over the whole pool).
    #[arg(long, default_value_t = ImaginersConfig::default().envs, conflicts_with = "config")]
    pub(crate) envs: usize,
    /// Imagined steps per rollout, T (`imaginers.steps`; paper: 100).
    #[arg(long, default_value_t = ImaginersConfig::default().steps, conflicts_with = "config")]
    pub(crate) steps: usize,
    /// Rollouts made with one policy version before waiting for the next (0: no limit)
    /// (`imaginers.rollouts_per_policy`).
    #[arg(long, default_value_t = ImaginersConfig::default().rollouts_per_policy, conflicts_with = "config")]
    pub(crate) rollouts_per_policy: u64,
    /// Longest wait (s) for a newer policy before imagining with the current one again
    /// (`imaginers.policy_wait_s`).
    #[arg(long, default_value_t = ImaginersConfig::default().policy_wait_s, conflicts_with = "config")]
    pub(crate) policy_wait_s: f64,
    /// Where the world model and the policy run: cpu, cuda or auto (CUDA when libtorch
    /// sees a GPU) (`imaginers.device`).
    #[arg(long, default_value_t = ImaginersConfig::default().device, conflicts_with = "config")]
    pub(crate) device: DeviceChoice,
    /// This imaginer's id.
    #[arg(long)]
    pub(crate) id: Option<String>,
    /// Random seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Stop after this many rollouts (default: run until stopped).
    #[arg(long)]
    pub(crate) max_rollouts: Option<u64>,
}

impl ImaginerArgs {
    /// The effective `[imaginers]` settings: the file's, or the flags'.
    fn settings(&self) -> anyhow::Result<ImaginersConfig> {
        if let Some(path) = &self.config {
            return Ok(ClusterConfig::load(path)?.imaginers);
        }
        let c = ImaginersConfig {
            envs: self.envs,
            steps: self.steps,
            rollouts_per_policy: self.rollouts_per_policy,
            policy_wait_s: self.policy_wait_s,
            device: self.device,
            ..ImaginersConfig::default()
        };
        ClusterConfig { imaginers: c.clone(), ..ClusterConfig::default() }.checked()?;
        Ok(c)
    }
}

struct Nets {
    model: WorldModel,
    _model_vs: tch::nn::VarStore,
    model_version: u64,
    policy: ActorCritic,
    _policy_vs: tch::nn::VarStore,
    policy_version: u64,
}

/// Runs until SIGINT/SIGTERM.
pub(crate) fn run(args: ImaginerArgs) -> anyhow::Result<()> {
    let stop = StopFlag::install()?;
    let settings = args.settings()?;
    tch::set_num_threads(1);
    tch::manual_seed(args.seed as i64);
    let device = settings.device.resolve()?;
    let (keys, net) = args.net.resolve()?;
    let id = args.id.clone().unwrap_or_else(|| default_id("imaginer"));
    rwm_protocol::keys::check_chunk("imaginer id", &id)?;
    let session = session::open(&net)?;

    let latest_model: Arc<Mutex<Option<Weights>>> = Arc::default();
    let latest_policy: Arc<Mutex<Option<Weights>>> = Arc::default();
    let _subs = [(keys.world_model_weights(), latest_model.clone()), (keys.policy_weights(), latest_policy.clone())]
        .into_iter()
        .map(|(key, sink)| {
            session
                .declare_subscriber(key.clone())
                .callback(move |s| match Weights::from_bytes(&s.payload().to_bytes()) {
                    Ok(w) => *sink.lock().unwrap_or_else(|p| p.into_inner()) = Some(w),
                    Err(e) => tracing::warn!("ignoring weights on {key} that do not decode: {e}"),
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing to weights: {e}"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let publisher = session
        .declare_publisher(keys.imaginer_rollouts(&id))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the rollout publisher: {e}"))?;
    let _alive = declare_alive(&session, &keys, Role::Imaginer, &id)?;
    let metrics = Metrics::new(&session, &keys, Role::Imaginer, &id)?;
    // The learner's spec tells which task's reward code to run.
    let spec = wait_cluster_spec(&session, &keys, &stop)?;
    let task = rwm_actors::task_for_spec(&spec).with_context(|| format!("the cluster's task {:?}", spec.task))?;
    tracing::info!(
        id,
        task = spec.task,
        envs = settings.envs,
        steps = settings.steps,
        device = rwm_nets::device::describe(device),
        "imaginer started"
    );

    let mut nets: Option<Nets> = None;
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(args.seed);
    let cfg = settings.imagination();
    // Persistent imagined episodes (`imaginers.persistent`) live here between rollouts.
    let mut persistent = settings.persistent.then(|| Imagination::new(settings.envs));
    let (mut rollouts, mut steps_total) = (0u64, 0u64);
    // (policy version, rollouts made with it, when the last one was sent).
    let mut made_for = (0u64, 0u64, Instant::now());
    let mut prefetched: Option<Contexts> = None;
    let (mut last_report, mut window_start, mut window_steps) = (Instant::now(), Instant::now(), 0u64);
    while !stop.is_set() && args.max_rollouts.is_none_or(|m| rollouts < m) {
        let fresh = |slot: &Mutex<Option<Weights>>, have: u64| -> Option<Weights> {
            let g = slot.lock().unwrap_or_else(|p| p.into_inner());
            g.as_ref().filter(|w| w.version != have).cloned()
        };
        let (have_m, have_p) = nets.as_ref().map_or((0, 0), |n| (n.model_version, n.policy_version));
        let (m, p) = (fresh(&latest_model, have_m), fresh(&latest_policy, have_p));
        let rebuilt_model;
        (nets, rebuilt_model) = match (nets.take(), m, p) {
            (None, Some(m), Some(p)) => (Some(build(&m, &p, device)?), false),
            (None, _, _) => (None, false),
            (Some(n), m, p) => {
                let (n, rebuilt) = update(n, m, p, device)?;
                (Some(n), rebuilt)
            }
        };
        let Some(n) = nets.as_ref() else {
            stop.sleep(Duration::from_millis(100));
            continue;
        };
        if rebuilt_model {
            // Another world-model architecture: the GRU states it kept mean nothing now.
            persistent.as_mut().map(Imagination::reset);
        }
        if n.policy_version != made_for.0 {
            made_for = (n.policy_version, 0, Instant::now());
        }
        // Start histories do not depend on the policy: fetch the next ones while waiting.
        let count = persistent.as_ref().map_or(settings.histories_per_request(), Imagination::histories_wanted);
        if prefetched.is_none() {
            prefetched = request_contexts(&session, &keys, &id, count);
        }
        let waiting = settings.rollouts_per_policy > 0 && made_for.1 >= settings.rollouts_per_policy;
        if waiting && made_for.2.elapsed().as_secs_f64() < settings.policy_wait_s {
            stop.sleep(Duration::from_millis(2));
            continue;
        }
        let Some(contexts) = prefetched.take() else {
            stop.sleep(Duration::from_millis(200));
            continue;
        };
        let (mut rollout, stats) = match persistent.as_mut() {
            Some(im) if (contexts.count as usize) < im.histories_wanted() => {
                // Fewer histories than a fresh start needs (asked for before a reset).
                continue;
            }
            Some(im) => im.rollout(&n.model, &n.policy, task.as_ref(), &contexts, &cfg, &mut rng)?,
            None => imagine(&n.model, &n.policy, task.as_ref(), &contexts, settings.envs, &cfg, &mut rng)?,
        };
        rollout.imaginer_id.clone_from(&id);
        rollout.policy_version = n.policy_version;
        rollout.model_version = n.model_version;
        publisher.put(rollout.to_bytes()).wait().map_err(|e| anyhow::anyhow!("publishing a rollout: {e}"))?;
        made_for = (made_for.0, made_for.1 + 1, Instant::now());
        rollouts += 1;
        steps_total += stats.steps as u64;
        window_steps += stats.steps as u64;
        if last_report.elapsed() >= Duration::from_secs(1) {
            let rate = window_steps as f64 / window_start.elapsed().as_secs_f64();
            (window_start, window_steps) = (Instant::now(), 0);
            metrics.publish(steps_total, &rollout_metrics(rate, rollouts, &stats, n.policy_version, n.model_version));
            last_report = Instant::now();
        }
    }
    println!("{}", serde_json::json!({"imaginer": id, "rollouts": rollouts, "imagined_steps": steps_total}));
    drop(_alive);
    let _ = session.close().wait();
    Ok(())
}

fn build_model(w: &Weights, device: tch::Device) -> anyhow::Result<(tch::nn::VarStore, WorldModel)> {
    let cfg = WorldModelConfig::from_json(&w.architecture_json)?;
    let mut vs = tch::nn::VarStore::new(device);
    let model = WorldModel::new(&vs.root(), &cfg)?;
    load_safetensors(&mut vs, &w.safetensors).with_context(|| format!("world model version {}", w.version))?;
    Ok((vs, model))
}

fn build_policy(w: &Weights, device: tch::Device) -> anyhow::Result<(tch::nn::VarStore, ActorCritic)> {
    let cfg = PolicyConfig::from_json(&w.architecture_json)?;
    let mut vs = tch::nn::VarStore::new(device);
    let policy = ActorCritic::new(&vs.root(), &cfg);
    load_safetensors(&mut vs, &w.safetensors).with_context(|| format!("policy version {}", w.version))?;
    Ok((vs, policy))
}

fn build(m: &Weights, p: &Weights, device: tch::Device) -> anyhow::Result<Nets> {
    let (model_vs, model) = build_model(m, device)?;
    let (policy_vs, policy) = build_policy(p, device)?;
    Ok(Nets {
        model,
        _model_vs: model_vs,
        model_version: m.version,
        policy,
        _policy_vs: policy_vs,
        policy_version: p.version,
    })
}

/// Takes up newer weights; also says whether the world model was rebuilt for another
/// architecture.
fn update(
    mut n: Nets,
    model: Option<Weights>,
    policy: Option<Weights>,
    device: tch::Device,
) -> anyhow::Result<(Nets, bool)> {
    let mut rebuilt = false;
    if let Some(m) = model {
        let cfg = WorldModelConfig::from_json(&m.architecture_json)?;
        if &cfg == n.model.config() {
            load_safetensors(&mut n._model_vs, &m.safetensors)?;
        } else {
            (n._model_vs, n.model) = build_model(&m, device)?;
            rebuilt = true;
        }
        n.model_version = m.version;
    }
    if let Some(p) = policy {
        (n._policy_vs, n.policy) = build_policy(&p, device)?;
        n.policy_version = p.version;
    }
    Ok((n, rebuilt))
}

/// What an imaginer reports after a rollout (the names are the catalogue's,
/// `names::published_by(Role::Imaginer)`).
fn rollout_metrics(
    rate: f64,
    rollouts: u64,
    stats: &ImaginationStats,
    policy_version: u64,
    model_version: u64,
) -> [(&'static str, f64); 9] {
    [
        (names::STEPS_PER_SECOND, rate),
        (names::IMAGINER_ROLLOUTS, rollouts as f64),
        (names::IMAGINED_REWARD_PER_STEP, stats.mean_reward),
        (names::IMAGINER_TERMINATIONS, stats.terminations as f64),
        (names::IMAGINER_UNCERTAINTY, stats.mean_uncertainty),
        (names::IMAGINER_DATA_UNCERTAINTY, stats.data_uncertainty.map_or(0.0, |d| d.level)),
        (names::IMAGINER_UNCERTAINTY_STOPS, stats.uncertainty_stops as f64),
        (names::IMAGINER_POLICY_VERSION, policy_version as f64),
        (names::IMAGINER_MODEL_VERSION, model_version as f64),
    ]
}

/// `count` start histories of the learner's own M (history 0 asks for it).
fn request_contexts(session: &zenoh::Session, keys: &rwm_protocol::Keys, id: &str, count: usize) -> Option<Contexts> {
    let mut req = ContextRequest { imaginer_id: id.to_owned(), count: count as u32, history: 0, ..Default::default() };
    let replies =
        session.get(keys.replay_contexts()).payload(req.to_bytes()).timeout(Duration::from_secs(5)).wait().ok()?;
    while let Ok(reply) = replies.recv() {
        match reply.result() {
            Ok(s) => match Contexts::from_bytes(&s.payload().to_bytes()) {
                Ok(c) => return Some(c),
                Err(e) => tracing::warn!("start histories that do not decode: {e}"),
            },
            Err(e) => {
                let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                // A request the learner refuses (more environments than the cluster's
                // configuration) never succeeds: say so once, loudly.
                static SAID: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
                if why.contains("were asked for") && !SAID.swap(true, std::sync::atomic::Ordering::Relaxed) {
                    tracing::warn!(
                        "the learner refuses this imaginer's requests: {why}; start it with the cluster's \
                         --config, or --envs and --steps no larger than its imaginers.envs and imaginers.steps"
                    );
                } else {
                    tracing::debug!("learner has no start histories for this request: {why}");
                }
            }
        }
    }
    None
}

fn wait_cluster_spec(
    session: &zenoh::Session,
    keys: &rwm_protocol::Keys,
    stop: &StopFlag,
) -> anyhow::Result<RobotSpec> {
    let deadline = Instant::now() + Duration::from_secs(60);
    while !stop.is_set() && Instant::now() < deadline {
        if let Some(spec) = query_spec(session, keys.cluster_spec(), Duration::from_secs(2)) {
            return Ok(spec);
        }
        stop.sleep(Duration::from_millis(200));
    }
    anyhow::bail!(
        "no learner answered {} within 60 s: start the learner first (`rwm launch` does)",
        keys.cluster_spec()
    )
}
