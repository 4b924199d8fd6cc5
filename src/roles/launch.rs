//! `rwm launch`: starts a local cluster and supervises it.
//!
//! The launcher's own zenoh session listens on the cluster endpoint (it is the
//! router the other processes connect to), then it starts the recorder, the
//! learner and the actors as child processes of this same binary, each in its own
//! process group (so a terminal Ctrl-C reaches only the launcher), waits until each
//! declares itself alive, shows progress from their metrics, and on Ctrl-C (or
//! `--duration`) stops them in dependency order: actors first, then the learner, the
//! recorder last, so that every transition sent is on disk in a finished MCAP file.
//! Every metrics report it hears goes into the run folder as it arrives
//! (`metrics.jsonl` and TensorBoard files in `tb/`, see `run_metrics`), and at the end it
//! writes the run's plots (`rwm report`).
use std::collections::{BTreeMap, BTreeSet};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rwm_learner::policy_eval::{evaluate_policy, PolicyEvalConfig, PolicyEvaluation};
use rwm_protocol::metrics::{names, MetricsMessage};
use rwm_protocol::session::{self, NetConfig};
use rwm_protocol::{Keys, Role};
use serde::Serialize;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::config::{ClusterConfig, RobotConfig, CONFIG_FILE};
use crate::run_metrics::RunMetrics;
use crate::shell::StopFlag;

mod router;

/// `rwm launch` flags (each overrides the config file).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct LaunchArgs {
    /// Cluster configuration (TOML); missing keys keep their defaults. `rwm launch
    /// --print-config` prints every key with its effective value.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub(crate) print_config: bool,
    /// Robot: a built-in name (pendulum, cartpole, anymal, g1, arm7) or a .urdf path
    /// (overrides `robot.name`).
    #[arg(long)]
    pub(crate) robot: Option<String>,
    /// Task (overrides `robot.task`); without --robot, the built-in robot whose own task
    /// it is (e.g. `--task anymal_velocity` trains the quadruped).
    #[arg(long)]
    pub(crate) task: Option<String>,
    /// Robot binding file (TOML) mapping the task's roles to the robot's own names
    /// (overrides `robot.binding`; actors/robots/bindings/*.toml)
    #[arg(long)]
    pub(crate) binding: Option<std::path::PathBuf>,
    /// Endpoint to listen on (overrides `endpoint`).
    #[arg(long)]
    pub(crate) listen: Option<String>,
    /// Cluster name (overrides `cluster`).
    #[arg(long)]
    pub(crate) cluster: Option<String>,
    /// Number of actors to start (overrides `actors.count`).
    #[arg(long)]
    pub(crate) actors: Option<usize>,
    /// Number of imaginers to start (overrides `imaginers.count`; 0 with --ingest-only
    /// runs the data plane alone).
    #[arg(long)]
    pub(crate) imaginers: Option<usize>,
    /// The learner only ingests and counts transitions (overrides `learner.ingest_only`).
    #[arg(long)]
    pub(crate) ingest_only: bool,
    /// Pace actors at real time (true) or run them flat out (false) (overrides `actors.realtime`).
    #[arg(long)]
    pub(crate) realtime: Option<bool>,
    /// Stop by itself after this many seconds; 0: run until Ctrl-C (overrides `duration_s`).
    #[arg(long)]
    pub(crate) duration: Option<f64>,
    /// Folder for this run's recordings and logs (overrides `run_dir`).
    #[arg(long)]
    pub(crate) run_dir: Option<PathBuf>,
    /// Start the learner from the newest checkpoint in this folder (`rwm pretrain --out`,
    /// or an earlier run's `checkpoints`): it is copied into this run's checkpoints first.
    #[arg(long)]
    pub(crate) pretrained: Option<PathBuf>,
    /// Also refill the learner's replay buffer from these MCAP files or folders at start
    /// (repeatable; e.g. the recording it was pretrained on), besides this run's own.
    #[arg(long)]
    pub(crate) replay_from: Vec<PathBuf>,
    /// Where the learner and the imaginers compute: cpu, cuda or auto (overrides
    /// `learner.device` and `imaginers.device`).
    #[arg(long)]
    pub(crate) device: Option<rwm_nets::device::DeviceChoice>,
    /// Mutual TLS on every link: make a cluster CA and a certificate for the launcher and
    /// for each child in the run folder's `credentials/`, and listen on quic/HOST:PORT (a
    /// tcp/ endpoint becomes quic/ on the same address). Needed to listen off loopback; for
    /// processes on other machines, issue their certificates first and pass --tls-dir
    #[arg(long)]
    pub(crate) tls: bool,
    /// Names or addresses other machines reach this launcher at, put into its TLS
    /// certificate (repeatable; loopback and the listen address are always in it)
    #[arg(long)]
    pub(crate) tls_host: Vec<String>,
    /// With --tls: the CA folder to use (`rwm credentials init --dir`) instead of a new one
    /// in the run folder. Every process issued from it before the launch may join, with the
    /// rights of its role (`rwm credentials issue --dir` it first: the access control is
    /// set at start)
    #[arg(long, requires = "tls")]
    pub(crate) tls_dir: Option<PathBuf>,
    /// Listen off loopback without TLS anyway: anyone on that network can then read and
    /// write every key of the cluster
    #[arg(long)]
    pub(crate) insecure: bool,
}

/// The cluster's TLS folder when `--tls-dir` is not given: made once, outside every run
/// folder, so that the CA key is not copied with a run's logs and later launches admit the
/// certificates issued from it (`$XDG_CONFIG_HOME/rwm/tls/<cluster>`, else
/// `~/.config/rwm/tls/<cluster>`).
fn default_tls_dir(cluster: &str) -> PathBuf {
    let base = std::env::var_os("XDG_CONFIG_HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".config"));
    base.join("rwm").join("tls").join(cluster)
}

/// Where the launcher's own client session reaches its router: the listen endpoint, with a
/// wildcard address replaced by loopback.
fn own_endpoint(endpoint: &str) -> String {
    let host = session::endpoint_host(endpoint);
    let Some((proto, _)) = endpoint.split_once('/') else { return endpoint.to_owned() };
    let port = endpoint.rsplit_once(':').map_or("", |(_, p)| p);
    match host {
        "0.0.0.0" => format!("{proto}/127.0.0.1:{port}"),
        "::" => format!("{proto}/[::1]:{port}"),
        _ => endpoint.to_owned(),
    }
}

/// The role and id of every child the launcher starts.
fn children_ids(actors: usize, imaginers: usize) -> Vec<(&'static str, String)> {
    let mut ids = vec![("recorder", "recorder".to_owned()), ("learner", "learner".to_owned())];
    ids.extend((0..actors).map(|i| ("actor", format!("actor-{i}"))));
    ids.extend((0..imaginers).map(|i| ("imaginer", format!("imaginer-{i}"))));
    ids
}

/// `tcp/HOST:PORT` as `quic/HOST:PORT` (other endpoints as they are).
fn tls_endpoint(endpoint: &str) -> String {
    endpoint.strip_prefix("tcp/").map_or_else(|| endpoint.to_owned(), |rest| format!("quic/{rest}"))
}

/// The hosts in the launcher's certificate: loopback, the listen address unless it is a
/// wildcard, and the ones asked for.
fn launcher_hosts(endpoint: &str, extra: &[String]) -> Vec<String> {
    let mut hosts: Vec<String> = ["127.0.0.1", "::1", "localhost"].map(String::from).to_vec();
    let host = session::endpoint_host(endpoint);
    if !["0.0.0.0", "::"].contains(&host) {
        hosts.push(host.to_owned());
    }
    hosts.extend(extra.iter().cloned());
    hosts.sort();
    hosts.dedup();
    hosts
}

/// The configuration file and the flags, checked: the effective configuration.
pub(crate) fn resolve(args: &LaunchArgs) -> anyhow::Result<ClusterConfig> {
    let mut c = match &args.config {
        Some(path) => ClusterConfig::load(path)?,
        None => ClusterConfig::default(),
    };
    match (&args.robot, &args.task) {
        (Some(r), t) => {
            c.robot = RobotConfig { name: r.clone(), task: t.clone().unwrap_or_default(), ..RobotConfig::default() }
        }
        (None, Some(t)) => c.robot = RobotConfig::for_task(t)?,
        (None, None) => {}
    }
    if let Some(b) = &args.binding {
        c.robot.binding = b.display().to_string();
    }
    if let Some(l) = &args.listen {
        c.endpoint.clone_from(l);
    }
    if let Some(n) = &args.cluster {
        c.cluster.clone_from(n);
    }
    if let Some(n) = args.actors {
        c.actors.count = n;
    }
    if let Some(n) = args.imaginers {
        c.imaginers.count = n;
    }
    if args.ingest_only {
        c.learner.ingest_only = true;
    }
    if let Some(r) = args.realtime {
        c.actors.realtime = r;
    }
    if let Some(d) = args.duration {
        c.duration_s = d;
    }
    if let Some(d) = &args.run_dir {
        c.run_dir = d.display().to_string();
    }
    if let Some(d) = args.device {
        (c.learner.device, c.imaginers.device) = (d, d);
    }
    c.checked()
}

struct ChildProc {
    role: Role,
    id: String,
    args: Vec<String>,
    child: Child,
    log: PathBuf,
}

/// Runs the cluster until Ctrl-C or the configured duration.
pub(crate) fn run(args: LaunchArgs) -> anyhow::Result<()> {
    let config = resolve(&args)?;
    if args.print_config {
        print!("{}", config.to_toml()?);
        return Ok(());
    }
    let stop = StopFlag::install()?;
    let keys = Keys::new(&config.cluster)?;
    let run_dir = config.run_dir_at(rwm_protocol::metrics::unix_ms() / 1000);
    let logs = run_dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let mcap_dir = run_dir.join("mcap");
    if let Some(from) = &args.pretrained {
        let source = rwm_learner::runner::Mbpo::latest_checkpoint(from).with_context(|| {
            format!("--pretrained {}: no checkpoint in it (rwm pretrain --out writes one)", from.display())
        })?;
        let name = source.file_name().context("checkpoint folder name")?;
        copy_dir(&source, &run_dir.join("checkpoints").join(name))?;
        eprintln!("rwm: the learner starts from {}", source.display());
    }
    // Every child starts from this file: the run folder says what the run was.
    let config_file = run_dir.join(CONFIG_FILE);
    std::fs::write(&config_file, config.to_toml()?)
        .with_context(|| format!("cannot write {}", config_file.display()))?;

    let endpoint = if args.tls { tls_endpoint(&config.endpoint) } else { config.endpoint.clone() };
    let credentials_dir = match &args.tls_dir {
        Some(d) => d.clone(),
        None => default_tls_dir(&config.cluster),
    };
    let mut net = NetConfig::listen(&endpoint);
    net.insecure = args.insecure;
    net.validate_endpoints()?;
    let imaginer_count = if config.learner.ingest_only { 0 } else { config.imaginers.count };
    // The launcher's own declarations go on a client session of its router, so that the
    // router can be opened again (new certificates) without them.
    let mut own = NetConfig::connect(&own_endpoint(&endpoint));
    let mut launch_secret = None;
    if args.tls {
        use super::credentials::{init_ca, issue};
        rwm_protocol::secret::private_dir(&credentials_dir)?;
        if !credentials_dir.join("ca.pem").exists() {
            init_ca(&credentials_dir, &config.cluster)?;
            eprintln!("rwm: made the cluster CA in {} (kept for later launches)", credentials_dir.display());
        }
        // The router's certificate names this launch's hosts, so it is issued anew each time.
        let launcher_dir = credentials_dir.join("launcher-launcher");
        let _ = std::fs::remove_dir_all(&launcher_dir);
        let hosts = launcher_hosts(&endpoint, &args.tls_host);
        let launcher = session::Credentials::in_dir(&issue(&credentials_dir, "launcher", "launcher", &hosts)?);
        net.tls = Some(launcher.clone());
        own.tls = Some(launcher);
        own.secret = session::Secret::None;
        // Every child's certificate before the router starts: its access control lists them.
        for (role, id) in children_ids(config.actors.count, imaginer_count) {
            issue(&credentials_dir, role, &id, &[])?;
        }
    } else {
        let s = rwm_protocol::secret::LaunchSecret::create(&endpoint)?;
        net.secret_dictionary = Some(s.dictionary.clone());
        own.secret = session::Secret::Given(s.secret.clone());
        launch_secret = Some(s);
    }
    let router = Arc::new(Mutex::new(router::Router::open(net, &keys, args.tls.then(|| credentials_dir.clone()))?));
    let session = session::open(&own)?;
    let watching = StopFlag::manual();
    let admissions = args.tls.then(|| router::watch(router.clone(), watching.clone(), stop.clone()));
    let state = Arc::new(Mutex::new(ClusterState::default()));
    let (run_metrics, _) = RunMetrics::create(&run_dir)?;
    let run_metrics = Arc::new(Mutex::new(run_metrics));
    let st = state.clone();
    let rm = run_metrics.clone();
    let keys_m = keys.clone();
    let _metrics = session
        .declare_subscriber(keys.all_metrics())
        .callback(move |s| {
            if let Ok(m) = MetricsMessage::from_bytes(&s.payload().to_bytes()) {
                if let Some((role, id)) = keys_m.role_and_id(s.key_expr().as_str()) {
                    rm.lock().unwrap_or_else(|p| p.into_inner()).record(role.as_str(), id, &m);
                    st.lock().unwrap_or_else(|p| p.into_inner()).metrics.insert((role, id.to_owned()), m);
                }
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to metrics: {e}"))?;
    let st = state.clone();
    let keys_a = keys.clone();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.all_alive())
        .history(true)
        .callback(move |s| {
            if let Some((role, id)) = keys_a.role_and_id(s.key_expr().as_str()) {
                let mut g = st.lock().unwrap_or_else(|p| p.into_inner());
                match s.kind() {
                    SampleKind::Put => g.alive.insert((role, id.to_owned())),
                    SampleKind::Delete => g.alive.remove(&(role, id.to_owned())),
                };
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to liveliness: {e}"))?;
    let _token = crate::shell::declare_alive(&session, &keys, Role::Launcher, "launcher")?;

    let exe = std::env::current_exe().context("locating the rwm binary")?;
    // Identity and network on the command line, every setting from the file.
    let common = |role: &str, id: &str| -> Vec<String> {
        let mut a = vec![role.to_owned(), "--id".into(), id.to_owned(), "--config".into()];
        a.push(config_file.display().to_string());
        a.extend(["--connect".to_owned(), endpoint.clone(), "--cluster".to_owned(), config.cluster.clone()]);
        if args.tls {
            // The certificate names the role as access control knows it.
            let cert_role = if role == "record" { "recorder" } else { role };
            let own = credentials_dir.join(format!("{cert_role}-{id}"));
            a.extend(["--credentials".to_owned(), own.display().to_string()]);
        }
        a
    };
    eprintln!(
        "rwm: cluster {:?} on {}, {} / {} (run folder {}, configuration {}); metrics to {} and TensorBoard (`tensorboard --logdir {}`)",
        config.cluster,
        endpoint,
        config.robot.name,
        config.robot.task,
        run_dir.display(),
        config_file.display(),
        run_dir.join(crate::run_metrics::METRICS_FILE).display(),
        run_dir.join(crate::run_metrics::TENSORBOARD_DIR).display()
    );

    let mut children: Vec<ChildProc> = Vec::new();
    let result = (|| -> anyhow::Result<Outcome> {
        let mut rec = common("record", "recorder");
        rec.extend(["--dir".into(), mcap_dir.display().to_string()]);
        children.push(spawn(&exe, Role::Recorder, "recorder", &rec, &logs)?);
        wait_alive(&state, &mut children, &stop, Role::Recorder, "recorder")?;

        let mut lrn = common("learner", "learner");
        lrn.extend(["--checkpoint-dir".into(), run_dir.join("checkpoints").display().to_string()]);
        lrn.extend(["--replay-from".into(), mcap_dir.display().to_string()]);
        for extra in &args.replay_from {
            lrn.extend(["--replay-from".into(), extra.display().to_string()]);
        }
        children.push(spawn(&exe, Role::Learner, "learner", &lrn, &logs)?);
        wait_alive(&state, &mut children, &stop, Role::Learner, "learner")?;

        for i in 0..config.actors.count {
            let id = format!("actor-{i}");
            let mut a = common("actor", &id);
            a.extend(["--seed".into(), i.to_string()]);
            children.push(spawn(&exe, Role::Actor, &id, &a, &logs)?);
        }
        for i in 0..imaginer_count {
            let id = format!("imaginer-{i}");
            let mut a = common("imaginer", &id);
            a.extend(["--seed".into(), (100 + i).to_string()]);
            children.push(spawn(&exe, Role::Imaginer, &id, &a, &logs)?);
        }
        for i in 0..config.actors.count {
            wait_alive(&state, &mut children, &stop, Role::Actor, &format!("actor-{i}"))?;
        }
        for i in 0..imaginer_count {
            wait_alive(&state, &mut children, &stop, Role::Imaginer, &format!("imaginer-{i}"))?;
        }
        eprintln!(
            "rwm: {} actor(s) running; attach more with `rwm actor --connect {} --cluster {} --robot {} --task {}`; watch with `rwm metrics --connect {}`; Ctrl-C stops",
            config.actors.count, endpoint, config.cluster, config.robot.name, config.robot.task, endpoint
        );
        if args.tls {
            eprintln!(
                "rwm: TLS on: processes with a certificate from {0} may join, with `--credentials {0}/<role>-<id>`; `rwm credentials issue --dir {0}` admits a new one within seconds",
                credentials_dir.display()
            );
        } else if let Some(s) = &launch_secret {
            eprintln!(
                "rwm: processes join with this launch's secret, readable by this user only in {} (from elsewhere: --secret-file)",
                s.file.display()
            );
        }
        supervise(&state, &run_metrics, &mut children, &stop, &config, &exe, &logs)
    })();

    shutdown(&mut children);
    drop(_token);
    let _ = session.close().wait();
    watching.set();
    if let Some(w) = admissions {
        let _ = w.join();
    }
    router.lock().unwrap_or_else(|p| p.into_inner()).close();
    drop(launch_secret);
    run_metrics.lock().unwrap_or_else(|p| p.into_inner()).flush();
    let outcome = result?;
    let recorder = read_last_json(&logs.join("recorder.log"));
    if let Some(s) = &recorder {
        eprintln!("rwm: recorded {} transitions ({} gaps) in {}", s["transitions"], s["gaps"], mcap_dir.display());
    }
    let learner = read_last_json(&logs.join("learner.log"));
    let evaluation =
        if config.learner.ingest_only { Ok(None) } else { final_evaluation(&config, &run_dir.join("checkpoints")) };
    match &evaluation {
        Ok(Some(f)) => eprintln!(
            "rwm: final evaluation in the true simulator ({} episodes of {} s of {}, other starts than the learner's): {}",
            f.evaluation.episodes(),
            f.evaluation.seconds,
            f.evaluation.task,
            f.evaluation.describe()
        ),
        Ok(None) => eprintln!("rwm: no policy to evaluate"),
        Err(e) => eprintln!("rwm: final evaluation failed: {e:#}"),
    }
    let fig5 = run_dir.join("checkpoints").join(rwm_learner::runner::IMAGINATION_VS_REALITY);
    print_imagination_vs_reality(&fig5);
    let report = match crate::report::write(&run_dir) {
        Ok(w) => {
            eprintln!(
                "rwm: the run's plots: {} (`rwm report {}` writes them again)",
                w.index.display(),
                run_dir.display()
            );
            Some(w.index.display().to_string())
        }
        Err(e) => {
            eprintln!("rwm: writing the run's plots failed: {e:#}");
            None
        }
    };
    let summary = serde_json::json!({
        "outcome": outcome,
        "imagination_vs_reality": fig5.exists().then(|| fig5.display().to_string()),
        "report": report,
        "recorder": recorder,
        "learner": learner,
        "final_evaluation": evaluation.as_ref().ok().and_then(|e| e.as_ref()),
        "run_dir": run_dir.display().to_string(),
    });
    println!("{summary}");
    evaluation.map(|_| ())
}

/// The learner's imagined beside true reward per step of each policy version (paper
/// Fig. 5), at most 8 rows spread over the run, so that a user sees whether and when the
/// policy began to exploit the world model.
fn print_imagination_vs_reality(path: &Path) {
    let Ok(text) = std::fs::read_to_string(path) else { return };
    let rows: Vec<serde_json::Value> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    if rows.is_empty() {
        return;
    }
    eprintln!(
        "rwm: imagined vs true reward per step of the same policy ({} versions, all in {}):",
        rows.len(),
        path.display()
    );
    eprintln!("  {:>8} {:>10} {:>10} {:>10} {:>7}", "policy", "imagined", "true", "gap", "score");
    let shown = 8.min(rows.len());
    for k in 0..shown {
        let r = &rows[k * (rows.len() - 1) / (shown - 1).max(1)];
        let f = |name: &str| r[name].as_f64().unwrap_or(f64::NAN);
        eprintln!(
            "  {:>8} {:>10.4} {:>10.4} {:>10.4} {:>7.3}",
            r["policy_version"].as_u64().unwrap_or(0),
            f("imagined_reward_per_step"),
            f("real_reward_per_step"),
            f("gap"),
            f("real_score")
        );
    }
}

/// The final evaluation printed by `rwm launch`.
#[derive(Debug, Clone, Serialize)]
struct FinalEvaluation {
    /// What the task's own evaluation found.
    #[serde(flatten)]
    evaluation: PolicyEvaluation,
    /// The policy folder evaluated.
    policy: String,
    /// How the learner selected it (its own evaluation), when it did.
    selection: Option<serde_json::Value>,
}

/// Evaluates the learner's best evaluated policy (or, without one, the newest
/// checkpointed policy) in the true simulator with the task's own evaluation, from starting
/// states other than the ones the learner's evaluations used (another seed).
fn final_evaluation(config: &ClusterConfig, checkpoints: &Path) -> anyhow::Result<Option<FinalEvaluation>> {
    let best = checkpoints.join("best_policy");
    let dir = if best.join("policy.safetensors").exists() {
        best
    } else {
        match rwm_learner::runner::Mbpo::latest_checkpoint(checkpoints) {
            Some(c) => c.join("policy"),
            None => return Ok(None),
        }
    };
    // The final evaluation steps the simulator one control step at a time: the CPU is fastest.
    let ppo = rwm_learner::ppo::Ppo::load(&dir, tch::Device::Cpu)?;
    let cfg = PolicyEvalConfig { seed: config.evaluation.final_seed, ..config.evaluation.episodes.clone() };
    let binding = config.robot.load_binding()?;
    let evaluation = evaluate_policy(&config.robot.name, config.robot.task(), binding.as_ref(), ppo.policy(), &cfg)?;
    let selection =
        std::fs::read_to_string(dir.join("selection.json")).ok().and_then(|t| serde_json::from_str(&t).ok());
    Ok(Some(FinalEvaluation { evaluation, policy: dir.display().to_string(), selection }))
}

#[derive(Default)]
struct ClusterState {
    alive: BTreeSet<(Role, String)>,
    metrics: BTreeMap<(Role, String), MetricsMessage>,
}

fn spawn(exe: &Path, role: Role, id: &str, args: &[String], logs: &Path) -> anyhow::Result<ChildProc> {
    use std::os::unix::process::CommandExt;
    let log = logs.join(format!("{id}.log"));
    // Appended to: a restarted child's log follows its crash.
    let out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log)
        .with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    let child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .process_group(0)
        .spawn()
        .with_context(|| format!("starting the {role} {id}"))?;
    Ok(ChildProc { role, id: id.to_owned(), args: args.to_vec(), child, log })
}

fn wait_alive(
    state: &Mutex<ClusterState>,
    children: &mut [ChildProc],
    stop: &StopFlag,
    role: Role,
    id: &str,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if state.lock().unwrap_or_else(|p| p.into_inner()).alive.contains(&(role, id.to_owned())) {
            return Ok(());
        }
        for c in children.iter_mut() {
            if let Ok(Some(status)) = c.child.try_wait() {
                bail!(
                    "the {} {} exited during start-up ({status}); its log {}:\n{}",
                    c.role,
                    c.id,
                    c.log.display(),
                    tail(&c.log, 15)
                );
            }
        }
        if stop.is_set() {
            bail!("stopped during start-up");
        }
        if Instant::now() > deadline {
            bail!("the {role} {id} did not come alive within 60 s; see its log in the run folder");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// What the supervision loop saw when it returned.
#[derive(Debug, Default, Clone, Serialize)]
struct Outcome {
    /// The stop condition that ended the run.
    reason: String,
    /// Seconds from the start of supervision to the first successful evaluation.
    success_after_s: Option<f64>,
    /// Real transitions the learner had ingested then.
    real_transitions_at_success: Option<f64>,
    /// Policy version evaluated then.
    policy_version_at_success: Option<f64>,
    /// Restarts of crashed children, by id.
    restarts: BTreeMap<String, usize>,
}

/// First wait before restarting a crashed child; it doubles per restart up to [`MAX_BACKOFF`].
const FIRST_BACKOFF: Duration = Duration::from_secs(1);
/// Longest wait before a restart.
const MAX_BACKOFF: Duration = Duration::from_secs(30);
/// A child that crashes this many times within [`CRASH_WINDOW`] is not restarted again:
/// the launcher stops the cluster, naming its log.
const MAX_CRASHES: usize = 5;
/// See [`MAX_CRASHES`].
const CRASH_WINDOW: Duration = Duration::from_secs(120);

/// A crashed child waiting for its restart.
struct PendingRestart {
    due: Instant,
    role: Role,
    id: String,
    args: Vec<String>,
}

/// The wait before restart number `n` (1 for the first): 1, 2, 4, ... s, at most 30 s.
fn backoff(n: usize) -> Duration {
    FIRST_BACKOFF.saturating_mul(1u32 << n.saturating_sub(1).min(16)).min(MAX_BACKOFF)
}

fn supervise(
    state: &Mutex<ClusterState>,
    run_metrics: &Mutex<RunMetrics>,
    children: &mut Vec<ChildProc>,
    stop: &StopFlag,
    config: &ClusterConfig,
    exe: &Path,
    logs: &Path,
) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let mut last_line = Instant::now();
    let mut outcome = Outcome::default();
    let (mut streak, mut last_evaluated) = (0usize, None::<f64>);
    let mut pending: Vec<PendingRestart> = Vec::new();
    let mut crashes: BTreeMap<String, Vec<Instant>> = BTreeMap::new();
    loop {
        if stop.sleep(Duration::from_millis(200)) {
            outcome.reason = "interrupted".into();
            break;
        }
        if config.duration_s > 0.0 && started.elapsed().as_secs_f64() >= config.duration_s {
            outcome.reason = "time budget reached".into();
            break;
        }
        if config.evaluation.stop_on_success {
            let g = state.lock().unwrap_or_else(|p| p.into_inner());
            let learner = g.metrics.iter().find(|((r, _), _)| *r == Role::Learner).map(|(_, m)| m);
            if let Some(m) = learner {
                let evaluated = m.scalars.get(names::EVAL_POLICY_VERSION).copied();
                if evaluated.is_some() && evaluated != last_evaluated {
                    last_evaluated = evaluated;
                    let passed = match (m.scalars.get(names::EVAL_SCORE), m.scalars.get(names::EVAL_SUCCESS_SCORE)) {
                        (Some(score), Some(level)) => score >= level,
                        _ => false,
                    };
                    streak = if passed { streak + 1 } else { 0 };
                }
                if streak >= config.evaluation.success_streak.max(1) {
                    outcome.reason = format!(
                        "success: {streak} evaluations in a row reached the task's success score ({} >= {}) in the true simulator",
                        names::EVAL_SCORE,
                        m.scalars.get(names::EVAL_SUCCESS_SCORE).copied().unwrap_or(f64::NAN)
                    );
                    outcome.success_after_s = Some(started.elapsed().as_secs_f64());
                    outcome.real_transitions_at_success = m.scalars.get(names::INGESTED).copied();
                    outcome.policy_version_at_success = evaluated;
                    break;
                }
            }
        }
        // A child that exits while the cluster runs crashed: it is restarted after a
        // backoff (the learner resumes from its checkpoint and refills its replay from the
        // run's MCAP files; a new recorder starts a new file), unless it crash-loops.
        let mut i = 0;
        while i < children.len() {
            if let Ok(Some(status)) = children[i].child.try_wait() {
                let c = children.remove(i);
                let times = crashes.entry(c.id.clone()).or_default();
                times.retain(|t| t.elapsed() < CRASH_WINDOW);
                times.push(Instant::now());
                if times.len() >= MAX_CRASHES {
                    bail!(
                        "the {} {} exited {} times within {} s ({status}), so it is not restarted again; its log {}:\n{}",
                        c.role,
                        c.id,
                        times.len(),
                        CRASH_WINDOW.as_secs(),
                        c.log.display(),
                        tail(&c.log, 15)
                    );
                }
                let n = outcome.restarts.entry(c.id.clone()).or_default();
                *n += 1;
                let wait = backoff(*n);
                eprintln!(
                    "\nrwm: the {} {} exited ({status}); restarting it in {:.0} s (restart {n}; log {})",
                    c.role,
                    c.id,
                    wait.as_secs_f64(),
                    c.log.display()
                );
                pending.push(PendingRestart { due: Instant::now() + wait, role: c.role, id: c.id, args: c.args });
                continue;
            }
            i += 1;
        }
        let mut j = 0;
        while j < pending.len() {
            if Instant::now() >= pending[j].due {
                let p = pending.remove(j);
                children.push(spawn(exe, p.role, &p.id, &p.args, logs)?);
                continue;
            }
            j += 1;
        }
        // Reports arrive every second; this flushes the last ones when they stop coming.
        run_metrics.lock().unwrap_or_else(|p| p.into_inner()).flush_if_due();
        if last_line.elapsed() >= Duration::from_secs(if tty { 1 } else { 10 }) {
            let line = progress_line(&state.lock().unwrap_or_else(|p| p.into_inner()), started.elapsed());
            if tty {
                eprint!("\r\x1b[2K{line}");
            } else {
                eprintln!("{line}");
            }
            last_line = Instant::now();
        }
    }
    eprintln!("\nrwm: stopping ({})", outcome.reason);
    Ok(outcome)
}

fn progress_line(s: &ClusterState, elapsed: Duration) -> String {
    let sum = |role: Role, name: &str| -> f64 {
        // + 0.0: an empty float sum is -0.0, which prints as "-0".
        s.metrics.iter().filter(|((r, _), _)| *r == role).filter_map(|(_, m)| m.scalars.get(name)).sum::<f64>() + 0.0
    };
    // Rates only of processes still alive: a departed actor's last report is not a rate.
    let rate = |role: Role| -> f64 {
        s.metrics
            .iter()
            .filter(|(k, _)| k.0 == role && s.alive.contains(k))
            .filter_map(|(_, m)| m.scalars.get(names::STEPS_PER_SECOND))
            .sum::<f64>()
            + 0.0
    };
    let learner = |name: &str| -> Option<f64> {
        s.metrics.iter().find(|((r, _), _)| *r == Role::Learner).and_then(|(_, m)| m.scalars.get(name).copied())
    };
    let actors = s.alive.iter().filter(|(r, _)| *r == Role::Actor).count();
    let imaginers = s.alive.iter().filter(|(r, _)| *r == Role::Imaginer).count();
    let opt = |v: Option<f64>, digits: usize| v.map_or("-".to_owned(), |v| format!("{v:.digits$}"));
    format!(
        "[{:>4.0} s] actors {actors} ({:.0} steps/s) recorded {:.0} gaps {} | imaginers {imaginers} ({:.0} steps/s) | policy v{} | wm err {} | return real {} imagined/step {} | eval score {}",
        elapsed.as_secs_f64(),
        rate(Role::Actor),
        sum(Role::Recorder, names::RECORDED),
        sum(Role::Recorder, names::GAPS),
        rate(Role::Imaginer),
        opt(learner(names::LEARNER_POLICY_VERSION), 0),
        opt(learner(names::WM_RELATIVE_ERROR), 3),
        opt(learner(names::REAL_RETURN), 1),
        opt(learner(names::IMAGINED_REWARD_PER_STEP), 4),
        opt(learner(names::EVAL_SCORE), 2),
    )
}

/// Stops children in dependency order: actors, imaginers, learner, recorder.
fn shutdown(children: &mut Vec<ChildProc>) {
    for role in [Role::Actor, Role::Imaginer, Role::Learner, Role::Recorder] {
        let group: Vec<&mut ChildProc> = children.iter_mut().filter(|c| c.role == role).collect();
        for c in &group {
            signal(c.child.id(), libc::SIGINT);
        }
        for c in group {
            let deadline = Instant::now() + Duration::from_secs(20);
            loop {
                match c.child.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if Instant::now() > deadline => {
                        eprintln!("rwm: the {} {} did not stop within 20 s; killing it", c.role, c.id);
                        let _ = c.child.kill();
                        let _ = c.child.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        }
    }
    children.clear();
}

#[allow(unsafe_code)]
pub(crate) fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) with a pid we spawned; no memory is touched.
    unsafe {
        libc::kill(pid as i32, sig);
    }
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

fn read_last_json(path: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok().filter(|v| v.is_object()))
}

/// Sends SIGINT to a child process (the clean-stop request every role obeys).
pub(crate) fn interrupt(pid: u32) {
    signal(pid, libc::SIGINT);
}

/// Copies the folder `from` (a checkpoint) into `to`, subfolders included.
fn copy_dir(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for entry in std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))? {
        let path = entry?.path();
        let target = to.join(path.file_name().context("file name")?);
        if path.is_dir() {
            copy_dir(&path, &target)?;
        } else {
            std::fs::copy(&path, &target).with_context(|| format!("copying {}", path.display()))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(steps_per_s: f64) -> MetricsMessage {
        MetricsMessage::now("actor", "a", 0, [(names::STEPS_PER_SECOND.to_owned(), steps_per_s)].into())
    }

    #[test]
    fn restarts_back_off_to_a_ceiling() {
        let waits: Vec<u64> = (1..=8).map(|n| backoff(n).as_secs()).collect();
        assert_eq!(waits, [1, 2, 4, 8, 16, 30, 30, 30]);
        assert_eq!(backoff(usize::MAX), MAX_BACKOFF);
    }

    #[test]
    fn the_progress_line_counts_only_actors_still_alive() {
        let mut s = ClusterState { alive: BTreeSet::new(), metrics: BTreeMap::new() };
        for (id, rate) in [("actor-0", 100.0), ("actor-1", 7000.0)] {
            s.alive.insert((Role::Actor, id.to_owned()));
            s.metrics.insert((Role::Actor, id.to_owned()), report(rate));
        }
        assert!(progress_line(&s, Duration::ZERO).contains("actors 2 (7100 steps/s)"));
        // actor-1 leaves: its last report stays in the map but is no longer a rate.
        s.alive.remove(&(Role::Actor, "actor-1".to_owned()));
        let line = progress_line(&s, Duration::ZERO);
        assert!(line.contains("actors 1 (100 steps/s)"), "{line}");
    }
}
