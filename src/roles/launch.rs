//! `rwm launch`: starts a local cluster and supervises it.
//!
//! The launcher's own zenoh session listens on the cluster endpoint (it is the
//! router the other processes connect to), then it starts the recorder, the
//! learner and the actors as child processes of this same binary, each in its own
//! process group (so a terminal Ctrl-C reaches only the launcher), waits until each
//! declares itself alive, shows progress from their metrics, and on Ctrl-C (or
//! `--duration`) stops them in dependency order: actors first, then the learner, the
//! recorder last, so that every transition sent is on disk in a finished MCAP file.
use std::collections::{BTreeMap, BTreeSet};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rwm_protocol::metrics::{names, MetricsMessage};
use rwm_protocol::session::{self, NetConfig, DEFAULT_ENDPOINT};
use rwm_protocol::{Keys, Role};
use serde::{Deserialize, Serialize};
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::shell::StopFlag;

/// `rwm launch` flags (each overrides the config file).
#[derive(clap::Args, Debug, Clone)]
pub struct LaunchArgs {
    /// Cluster configuration (TOML). Without it the defaults below apply; see
    /// `rwm launch --print-config` for every key with its default.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Endpoint to listen on (overrides `endpoint`).
    #[arg(long)]
    pub listen: Option<String>,
    /// Cluster name (overrides `cluster`).
    #[arg(long)]
    pub cluster: Option<String>,
    /// Number of actors to start (overrides `actors.count`).
    #[arg(long)]
    pub actors: Option<usize>,
    /// Stop by itself after this many seconds (overrides `duration_s`).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Folder for this run's recordings and logs (overrides `run_dir`; default: runs/<unix time>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

/// The cluster configuration (`cluster.toml`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClusterConfig {
    /// Cluster name (default: "default").
    pub cluster: String,
    /// Endpoint the launcher listens on (default: tcp/127.0.0.1:7447).
    pub endpoint: String,
    /// Folder for recordings and logs (default: runs/<unix time>).
    pub run_dir: Option<PathBuf>,
    /// Stop after this many seconds (default: run until Ctrl-C).
    pub duration_s: Option<f64>,
    /// The robot and task the cluster trains.
    pub robot: RobotConfig,
    /// Robot actors started with the cluster.
    pub actors: ActorsConfig,
    /// The recorder.
    pub recorder: RecorderConfig,
}

/// Which robot and task.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Built-in robot name or .urdf path (default: pendulum).
    pub name: String,
    /// Task (default: the robot's own).
    pub task: Option<String>,
}

/// Actors started by the launcher.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorsConfig {
    /// How many (default: 2).
    pub count: usize,
    /// Environments per actor (default: 16).
    pub envs: usize,
    /// Control steps per published batch (default: 8).
    pub steps_per_batch: usize,
    /// Pace control at real time (default: false).
    pub realtime: bool,
}

/// Recorder settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Rotate files at this many MiB (default: 256).
    pub max_file_mb: u64,
    /// Flush chunks at least this often, ms (default: 1000).
    pub flush_ms: u64,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        ClusterConfig {
            cluster: "default".into(),
            endpoint: DEFAULT_ENDPOINT.into(),
            run_dir: None,
            duration_s: None,
            robot: RobotConfig::default(),
            actors: ActorsConfig::default(),
            recorder: RecorderConfig::default(),
        }
    }
}
impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig { name: "pendulum".into(), task: None }
    }
}
impl Default for ActorsConfig {
    fn default() -> Self {
        ActorsConfig { count: 2, envs: 16, steps_per_batch: 8, realtime: false }
    }
}
impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig { max_file_mb: 256, flush_ms: 1000 }
    }
}

impl ClusterConfig {
    /// Reads the file (if any) and applies the flags.
    pub fn resolve(args: &LaunchArgs) -> anyhow::Result<ClusterConfig> {
        let mut c = match &args.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read the cluster config {}", path.display()))?;
                toml::from_str(&text).with_context(|| {
                    format!("{} is not a valid cluster config (see `rwm launch --print-config`)", path.display())
                })?
            }
            None => ClusterConfig::default(),
        };
        if let Some(l) = &args.listen {
            c.endpoint.clone_from(l);
        }
        if let Some(n) = &args.cluster {
            c.cluster.clone_from(n);
        }
        if let Some(n) = args.actors {
            c.actors.count = n;
        }
        if let Some(d) = args.duration {
            c.duration_s = Some(d);
        }
        if let Some(d) = &args.run_dir {
            c.run_dir = Some(d.clone());
        }
        Keys::new(&c.cluster)?;
        NetConfig::listen(&c.endpoint).validate()?;
        if c.actors.envs == 0 {
            bail!("actors.envs is 0: each actor needs at least one environment");
        }
        Ok(c)
    }
}

struct ChildProc {
    role: Role,
    id: String,
    child: Child,
    log: PathBuf,
}

/// Runs the cluster until Ctrl-C or the configured duration.
pub fn run(args: LaunchArgs) -> anyhow::Result<()> {
    let config = ClusterConfig::resolve(&args)?;
    if args.print_config {
        print!("{}", toml::to_string_pretty(&config)?);
        return Ok(());
    }
    let stop = StopFlag::install()?;
    let keys = Keys::new(&config.cluster)?;
    let run_dir = config
        .run_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/{}", rwm_protocol::metrics::unix_ms() / 1000)));
    let logs = run_dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let mcap_dir = run_dir.join("mcap");

    let session = session::open(&NetConfig::listen(&config.endpoint))?;
    let state = Arc::new(Mutex::new(ClusterState::default()));
    let st = state.clone();
    let keys_m = keys.clone();
    let _metrics = session
        .declare_subscriber(keys.all_metrics())
        .callback(move |s| {
            if let Ok(m) = MetricsMessage::from_bytes(&s.payload().to_bytes()) {
                if let Some((role, id)) = keys_m.role_and_id(s.key_expr().as_str()) {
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
    let net = ["--connect".to_owned(), config.endpoint.clone(), "--cluster".to_owned(), config.cluster.clone()];
    let mut robot_args = vec!["--robot".to_owned(), config.robot.name.clone()];
    if let Some(t) = &config.robot.task {
        robot_args.extend(["--task".to_owned(), t.clone()]);
    }
    eprintln!("rwm: cluster {:?} on {} (run folder {})", config.cluster, config.endpoint, run_dir.display());

    let mut children: Vec<ChildProc> = Vec::new();
    let result = (|| -> anyhow::Result<()> {
        let mut rec =
            vec!["record".to_owned(), "--id".into(), "recorder".into(), "--dir".into(), mcap_dir.display().to_string()];
        rec.extend([
            "--max-file-mb".into(),
            config.recorder.max_file_mb.to_string(),
            "--flush-ms".into(),
            config.recorder.flush_ms.to_string(),
        ]);
        rec.extend(net.iter().cloned());
        children.push(spawn(&exe, Role::Recorder, "recorder", &rec, &logs)?);
        wait_alive(&state, &mut children, &stop, Role::Recorder, "recorder")?;

        let mut lrn = vec!["learner".to_owned(), "--id".into(), "learner".into()];
        lrn.extend(robot_args.iter().cloned());
        lrn.extend(net.iter().cloned());
        children.push(spawn(&exe, Role::Learner, "learner", &lrn, &logs)?);
        wait_alive(&state, &mut children, &stop, Role::Learner, "learner")?;

        for i in 0..config.actors.count {
            let id = format!("actor-{i}");
            let mut a = vec!["actor".to_owned(), "--id".into(), id.clone(), "--seed".into(), i.to_string()];
            a.extend([
                "--envs".into(),
                config.actors.envs.to_string(),
                "--steps-per-batch".into(),
                config.actors.steps_per_batch.to_string(),
            ]);
            if config.actors.realtime {
                a.push("--realtime".into());
            }
            a.extend(robot_args.iter().cloned());
            a.extend(net.iter().cloned());
            children.push(spawn(&exe, Role::Actor, &id, &a, &logs)?);
        }
        for i in 0..config.actors.count {
            wait_alive(&state, &mut children, &stop, Role::Actor, &format!("actor-{i}"))?;
        }
        eprintln!(
            "rwm: {} actor(s) running; attach more with `rwm actor --connect {} --cluster {}`; watch with `rwm metrics --connect {}`; Ctrl-C stops",
            config.actors.count, config.endpoint, config.cluster, config.endpoint
        );
        supervise(&state, &mut children, &stop, config.duration_s)
    })();

    shutdown(&mut children);
    let summary = read_last_json(&logs.join("recorder.log"));
    if let Some(s) = &summary {
        eprintln!("rwm: recorded {} transitions ({} gaps) in {}", s["transitions"], s["gaps"], mcap_dir.display());
    }
    drop(_token);
    let _ = session.close().wait();
    result
}

#[derive(Default)]
struct ClusterState {
    alive: BTreeSet<(Role, String)>,
    metrics: BTreeMap<(Role, String), MetricsMessage>,
}

fn spawn(exe: &Path, role: Role, id: &str, args: &[String], logs: &Path) -> anyhow::Result<ChildProc> {
    use std::os::unix::process::CommandExt;
    let log = logs.join(format!("{id}.log"));
    let out = std::fs::File::create(&log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    let child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .process_group(0)
        .spawn()
        .with_context(|| format!("starting the {role} {id}"))?;
    Ok(ChildProc { role, id: id.to_owned(), child, log })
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

fn supervise(
    state: &Mutex<ClusterState>,
    children: &mut Vec<ChildProc>,
    stop: &StopFlag,
    duration: Option<f64>,
) -> anyhow::Result<()> {
    let started = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let mut last_line = Instant::now();
    loop {
        if stop.sleep(Duration::from_millis(200)) {
            eprintln!("\nrwm: stopping");
            return Ok(());
        }
        if duration.is_some_and(|d| started.elapsed().as_secs_f64() >= d) {
            eprintln!("\nrwm: duration reached, stopping");
            return Ok(());
        }
        let mut i = 0;
        while i < children.len() {
            if let Ok(Some(status)) = children[i].child.try_wait() {
                let c = children.remove(i);
                if c.role == Role::Actor {
                    eprintln!("\nrwm: actor {} exited ({status}); the cluster goes on", c.id);
                    continue;
                }
                bail!("the {} {} exited ({status}); its log {}:\n{}", c.role, c.id, c.log.display(), tail(&c.log, 15));
            }
            i += 1;
        }
        if last_line.elapsed() >= Duration::from_secs(if tty { 1 } else { 5 }) {
            let line = progress_line(&state.lock().unwrap_or_else(|p| p.into_inner()), started.elapsed());
            if tty {
                eprint!("\r\x1b[2K{line}");
            } else {
                eprintln!("{line}");
            }
            last_line = Instant::now();
        }
    }
}

fn progress_line(s: &ClusterState, elapsed: Duration) -> String {
    let sum = |role: Role, name: &str| -> f64 {
        s.metrics.iter().filter(|((r, _), _)| *r == role).filter_map(|(_, m)| m.scalars.get(name)).sum()
    };
    let actors = s.alive.iter().filter(|(r, _)| *r == Role::Actor).count();
    format!(
        "[{:>5.0} s] actors {actors} | {:>9.0} steps/s | recorded {:>10.0} | gaps {} | learner {:>10.0}",
        elapsed.as_secs_f64(),
        sum(Role::Actor, names::STEPS_PER_SECOND),
        sum(Role::Recorder, names::RECORDED),
        sum(Role::Recorder, names::GAPS),
        sum(Role::Learner, names::INGESTED),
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
