//! What every process shell shares: network flags, the stop flag, metrics
//! publishing, liveliness tokens.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use anyhow::Context;
use rwm_protocol::metrics::MetricsMessage;
use rwm_protocol::session::{NetConfig, DEFAULT_ENDPOINT};
use rwm_protocol::{Keys, Role};

use crate::config::RobotConfig;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// How a role joins its cluster.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct NetArgs {
    /// Endpoint of the cluster to join (the launcher listens there), e.g. tcp/127.0.0.1:7447.
    #[arg(long, default_value = DEFAULT_ENDPOINT)]
    pub(crate) connect: String,
    /// Cluster name: the `<cluster>` in every key `rwm/<cluster>/...`.
    #[arg(long, default_value = "default")]
    pub(crate) cluster: String,
    /// Also find peers by multicast scouting (off by default: explicit endpoints only).
    #[arg(long)]
    pub(crate) multicast: bool,
    /// This process's TLS credentials (a folder with ca.pem, cert.pem and key.pem, from
    /// `rwm credentials issue` or `rwm launch --tls`), for a quic/HOST:PORT endpoint.
    #[arg(long)]
    pub(crate) credentials: Option<std::path::PathBuf>,
    /// The launch's secret file, for a cluster not on TLS: by default the one `rwm launch`
    /// wrote on this machine for the port of --connect (under ~/.cache/rwm/secrets/, readable
    /// by its user only); give it to join from elsewhere (`--insecure` clusters).
    #[arg(long)]
    pub(crate) secret_file: Option<std::path::PathBuf>,
}

impl NetArgs {
    /// The validated keys and network configuration.
    pub(crate) fn resolve(&self) -> anyhow::Result<(Keys, NetConfig)> {
        let keys = Keys::new(&self.cluster)?;
        let mut net = NetConfig::connect(&self.connect);
        net.multicast = self.multicast;
        net.tls = self.credentials.as_deref().map(rwm_protocol::session::Credentials::in_dir);
        if let Some(f) = &self.secret_file {
            net.secret = rwm_protocol::session::Secret::Given(rwm_protocol::secret::read(f)?);
        }
        net.validate()?;
        Ok((keys, net))
    }
}

/// A process-wide flag set by SIGINT, SIGTERM or SIGHUP.
#[derive(Clone)]
pub(crate) struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// The flag, with the signal handler installed on first use.
    pub(crate) fn install() -> anyhow::Result<StopFlag> {
        static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
        if let Some(f) = FLAG.get() {
            return Ok(StopFlag(f.clone()));
        }
        let flag = Arc::new(AtomicBool::new(false));
        let f2 = flag.clone();
        ctrlc::set_handler(move || f2.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
        let _ = FLAG.set(flag.clone());
        Ok(StopFlag(flag))
    }
    /// A flag no signal sets (for tests, and to stop one thread of a process).
    pub(crate) fn manual() -> StopFlag {
        StopFlag(Arc::new(AtomicBool::new(false)))
    }
    /// Asks for a stop, as a signal would.
    pub(crate) fn set(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    /// Whether a stop was asked for.
    pub(crate) fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
    /// Sleeps up to `d`, waking early on a stop; returns whether a stop was asked for.
    pub(crate) fn sleep(&self, d: Duration) -> bool {
        let end = std::time::Instant::now() + d;
        while std::time::Instant::now() < end {
            if self.is_set() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10).min(end - std::time::Instant::now()));
        }
        self.is_set()
    }
}

/// Publishes one process's metrics on `metrics/<role>/<id>` (may drop under load).
pub(crate) struct Metrics {
    publisher: zenoh::pubsub::Publisher<'static>,
    role: Role,
    id: String,
}

impl Metrics {
    /// A publisher for `role`/`id`.
    pub(crate) fn new(session: &zenoh::Session, keys: &Keys, role: Role, id: &str) -> anyhow::Result<Metrics> {
        let publisher = session
            .declare_publisher(keys.metrics(role, id))
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the metrics publisher: {e}"))?;
        Ok(Metrics { publisher, role, id: id.to_owned() })
    }

    /// Publishes `scalars` at `step`.
    pub(crate) fn publish(&self, step: u64, scalars: &[(&str, f64)]) {
        let scalars: BTreeMap<String, f64> = scalars.iter().map(|&(k, v)| (k.to_owned(), v)).collect();
        let msg = MetricsMessage::now(self.role.as_str(), &self.id, step, scalars);
        if let Err(e) = self.publisher.put(msg.to_bytes()).wait() {
            tracing::debug!("metrics dropped: {e}");
        }
    }
}

/// Declares this process alive on `alive/<role>/<id>` until dropped.
pub(crate) fn declare_alive(
    session: &zenoh::Session,
    keys: &Keys,
    role: Role,
    id: &str,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(keys.alive(role, id))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring liveliness {}: {e}", keys.alive(role, id)))
}

/// Ids of the processes of `role` currently alive.
pub(crate) fn alive_ids(session: &zenoh::Session, keys: &Keys, role: Role, timeout: Duration) -> Vec<String> {
    let Ok(replies) = session.liveliness().get(keys.alive_of(role)).timeout(timeout).wait() else {
        return Vec::new();
    };
    let mut ids = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            if let Some((_, id)) = keys.role_and_id(sample.key_expr().as_str()) {
                ids.push(id.to_owned());
            }
        }
    }
    ids
}

/// A default process id: `<prefix>-<pid>`.
pub(crate) fn default_id(prefix: &str) -> String {
    format!("{prefix}-{}", std::process::id())
}

/// Logs to stderr, level from `RUST_LOG` (default `info`, zenoh at `warn`).
pub(crate) fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn,zenoh_transport=warn"));
    let _ =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).try_init();
}

/// Counts a bad message and logs it, at most once per second per process.
pub(crate) struct BadMessages {
    count: u64,
    last_log: Option<std::time::Instant>,
}

impl BadMessages {
    /// No bad message yet.
    pub(crate) fn new() -> Self {
        BadMessages { count: 0, last_log: None }
    }
    /// Counts one and logs it (rate-limited).
    pub(crate) fn record(&mut self, key: &str, err: &dyn std::fmt::Display) {
        self.count += 1;
        if self.last_log.is_none_or(|t| t.elapsed() > Duration::from_secs(1)) {
            tracing::warn!(key, total = self.count, "dropped a message that does not decode: {err}");
            self.last_log = Some(std::time::Instant::now());
        }
    }
    /// How many so far.
    pub(crate) fn count(&self) -> u64 {
        self.count
    }
}

impl Default for BadMessages {
    fn default() -> Self {
        Self::new()
    }
}

/// The first `RobotSpec` that answers a query on `key` within `timeout`.
pub(crate) fn query_spec(session: &zenoh::Session, key: String, timeout: Duration) -> Option<rwm_protocol::RobotSpec> {
    use rwm_protocol::Wire;
    let replies = session.get(key).timeout(timeout).wait().ok()?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            if let Ok(spec) = rwm_protocol::RobotSpec::from_bytes(&sample.payload().to_bytes()) {
                return Some(spec);
            }
        }
    }
    None
}

/// Which robot and task a role works with.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct RobotArgs {
    /// Robot: a built-in name (pendulum, cartpole, anymal, g1, arm7) or a path to a .urdf file.
    #[arg(long, default_value_t = RobotConfig::default().name)]
    pub(crate) robot: String,
    /// Task (default: the robot's own task, e.g. pendulum_swingup; with --binding, the binding's).
    #[arg(long)]
    pub(crate) task: Option<String>,
    /// Robot binding file (TOML): the task's roles on the robot's own joint and link names,
    /// gains and pose, so a published URDF runs unedited (actors/robots/bindings/*.toml).
    #[arg(long)]
    pub(crate) binding: Option<PathBuf>,
}

impl RobotArgs {
    /// The binding file, read and checked.
    pub(crate) fn load_binding(&self) -> anyhow::Result<Option<rwm_actors::RobotBinding>> {
        Ok(self.binding.as_deref().map(rwm_actors::RobotBinding::load).transpose()?)
    }
}

/// The robot and task of a role that can also take them from `--config` (`[robot]`).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ClusterRobotArgs {
    /// Robot: a built-in name (pendulum, cartpole, anymal, g1, arm7) or a path to a .urdf
    /// file (`robot.name`).
    #[arg(long, default_value_t = RobotConfig::default().name, conflicts_with = "config")]
    pub(crate) robot: String,
    /// Task (default: the robot's own task, e.g. pendulum_swingup) (`robot.task`).
    #[arg(long, conflicts_with = "config")]
    pub(crate) task: Option<String>,
    /// Robot binding file (TOML) mapping the task's roles to the robot's own names
    /// (`robot.binding`; actors/robots/bindings/*.toml).
    #[arg(long, conflicts_with = "config")]
    pub(crate) binding: Option<PathBuf>,
    /// A shifted robot, the stand-in for a real one (`[robot.shift]`): `nominal`, `real`
    /// (friction 0.7x, 3 kg on the base, motor gains and effort 0.85x, 1 step of delay), or
    /// `friction=F,mass=KG,gain=G,effort=E,latency=STEPS`.
    #[arg(long, default_value = "nominal", conflicts_with = "config")]
    pub(crate) shift: rwm_actors::RobotShift,
}
