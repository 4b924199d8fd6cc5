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
    /// Number of imaginers to start (overrides `imaginers.count`; 0 with --ingest-only
    /// runs the data plane alone).
    #[arg(long)]
    pub imaginers: Option<usize>,
    /// The learner only ingests and counts transitions (overrides `learner.ingest_only`).
    #[arg(long)]
    pub ingest_only: bool,
    /// Pace actors at real time (true) or run them flat out (false) (overrides `actors.realtime`).
    #[arg(long)]
    pub realtime: Option<bool>,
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
    /// Stop after this many seconds (default: 600; none: run until Ctrl-C).
    pub duration_s: Option<f64>,
    /// The robot and task the cluster trains.
    pub robot: RobotConfig,
    /// Robot actors started with the cluster.
    pub actors: ActorsConfig,
    /// The recorder.
    pub recorder: RecorderConfig,
    /// The learner.
    pub learner: LearnerConfig,
    /// The imagination pool.
    pub imaginers: ImaginersConfig,
    /// Stop when the learner's true-simulator evaluation reaches this fraction of the
    /// last 2 s upright (default: 0.9; swing-up tasks only; none: never).
    pub stop_at_upright_fraction: Option<f64>,
    /// Evaluations in a row (of successive policies) that must reach
    /// `stop_at_upright_fraction` before the job stops (default: 3: one lucky draw of
    /// starting states is not a success; with 2, a run that stopped on 0.97 and 0.94
    /// scored 0.875 on the final evaluation's other starts).
    pub success_streak: usize,
}

/// Learner settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// MBPO settings as JSON overlaying the defaults of `MbpoConfig` (default: none).
    pub mbpo_json: Option<String>,
    /// Seconds between true-simulator evaluations (default: 3). The best evaluated
    /// policy is kept for the final evaluation, which uses other starting states.
    pub eval_every_s: f64,
    /// Seconds between checkpoints (default: 60).
    pub checkpoint_every_s: f64,
    /// Only ingest transitions, no training (default: false).
    pub ingest_only: bool,
    /// libtorch threads of the learner (default: 1). More help only on an idle machine:
    /// with the cores shared, libtorch's worker threads spin and training slows down
    /// (measured: 0.4 s per world-model step with 2 threads on 2 busy cores).
    pub threads: usize,
}

/// Imagination pool settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImaginersConfig {
    /// Workers (default: 2).
    pub count: usize,
    /// Imagined environments per worker (default: 128, i.e. 8192 imagined transitions per
    /// PPO update with 2 workers; paper: 4096 in all, 100 steps).
    pub envs: usize,
    /// Imagined steps per rollout, T (default: 32; paper: 100). Short rollouts mean
    /// frequent PPO updates, which is what the swing-up needs on 2 cores.
    pub steps: usize,
    /// History M the GRU warms up on (default: 16, the demo world model's M).
    pub history: usize,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig { mbpo_json: None, eval_every_s: 3.0, checkpoint_every_s: 60.0, ingest_only: false, threads: 1 }
    }
}
impl Default for ImaginersConfig {
    fn default() -> Self {
        ImaginersConfig { count: 2, envs: 128, steps: 32, history: 16 }
    }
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
    /// How many (default: 1).
    pub count: usize,
    /// Environments per actor (default: 8: 400 real transitions/s in real time, ample for
    /// the swing-up's world model; MBPO is bound by imagination, not by real data).
    pub envs: usize,
    /// Control steps per published batch (default: 8).
    pub steps_per_batch: usize,
    /// Pace control at real time, like real robots (default: true).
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
            duration_s: Some(600.0),
            robot: RobotConfig::default(),
            actors: ActorsConfig::default(),
            recorder: RecorderConfig::default(),
            learner: LearnerConfig::default(),
            imaginers: ImaginersConfig::default(),
            stop_at_upright_fraction: Some(0.9),
            success_streak: 3,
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
        ActorsConfig { count: 1, envs: 8, steps_per_batch: 8, realtime: true }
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
    args: Vec<String>,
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
    let result = (|| -> anyhow::Result<Outcome> {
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
        lrn.extend(["--checkpoint-dir".into(), run_dir.join("checkpoints").display().to_string()]);
        lrn.extend(["--eval-every-s".into(), config.learner.eval_every_s.to_string()]);
        lrn.extend(["--checkpoint-every-s".into(), config.learner.checkpoint_every_s.to_string()]);
        lrn.extend(["--threads".into(), config.learner.threads.to_string()]);
        if let Some(level) = config.stop_at_upright_fraction {
            lrn.extend(["--eval-confirm-at".into(), level.to_string()]);
        }
        if let Some(j) = &config.learner.mbpo_json {
            lrn.extend(["--mbpo-json".into(), j.clone()]);
        }
        if config.learner.ingest_only {
            lrn.push("--ingest-only".into());
        }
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
        let imaginers = if config.learner.ingest_only { 0 } else { config.imaginers.count };
        for i in 0..imaginers {
            let id = format!("imaginer-{i}");
            let mut a = vec!["imaginer".to_owned(), "--id".into(), id.clone(), "--seed".into(), (100 + i).to_string()];
            a.extend([
                "--envs".into(),
                config.imaginers.envs.to_string(),
                "--steps".into(),
                config.imaginers.steps.to_string(),
            ]);
            a.extend(["--history".into(), config.imaginers.history.to_string()]);
            a.extend(net.iter().cloned());
            children.push(spawn(&exe, Role::Imaginer, &id, &a, &logs)?);
        }
        for i in 0..config.actors.count {
            wait_alive(&state, &mut children, &stop, Role::Actor, &format!("actor-{i}"))?;
        }
        for i in 0..imaginers {
            wait_alive(&state, &mut children, &stop, Role::Imaginer, &format!("imaginer-{i}"))?;
        }
        eprintln!(
            "rwm: {} actor(s) running; attach more with `rwm actor --connect {} --cluster {}`; watch with `rwm metrics --connect {}`; Ctrl-C stops",
            config.actors.count, config.endpoint, config.cluster, config.endpoint
        );
        supervise(&state, &mut children, &stop, &config, &exe, &logs)
    })();

    shutdown(&mut children);
    drop(_token);
    let _ = session.close().wait();
    let outcome = result?;
    let recorder = read_last_json(&logs.join("recorder.log"));
    if let Some(s) = &recorder {
        eprintln!("rwm: recorded {} transitions ({} gaps) in {}", s["transitions"], s["gaps"], mcap_dir.display());
    }
    let learner = read_last_json(&logs.join("learner.log"));
    let evaluation =
        if config.learner.ingest_only { Ok(None) } else { final_evaluation(&config, &run_dir.join("checkpoints")) };
    match &evaluation {
        Ok(Some(e)) => eprintln!(
            "rwm: final evaluation in the true simulator ({} episodes of {} s from hanging starts): upright (|theta| < {} rad) {:.1} % of the last {} s, mean return {:.2}",
            e.episodes, e.seconds, e.tolerance_rad, 100.0 * e.upright_fraction, e.final_seconds, e.mean_return
        ),
        Ok(None) => eprintln!("rwm: no policy to evaluate"),
        Err(e) => eprintln!("rwm: final evaluation failed: {e:#}"),
    }
    let summary = serde_json::json!({
        "outcome": outcome,
        "recorder": recorder,
        "learner": learner,
        "final_evaluation": evaluation.ok().flatten(),
        "run_dir": run_dir.display().to_string(),
    });
    println!("{summary}");
    Ok(())
}

/// The final evaluation printed by `rwm launch`.
#[derive(Debug, Clone, Serialize)]
struct FinalEvaluation {
    episodes: usize,
    seconds: f64,
    final_seconds: f64,
    tolerance_rad: f64,
    upright_fraction: f64,
    mean_return: f64,
    /// The policy folder evaluated.
    policy: String,
    /// How the learner selected it (its own evaluation), when it did.
    selection: Option<serde_json::Value>,
}

/// Evaluates the learner's best evaluated policy (or, without one, the newest
/// checkpointed policy) in the true simulator, from starting states other than the
/// ones the learner's evaluations used (another seed).
fn final_evaluation(config: &ClusterConfig, checkpoints: &Path) -> anyhow::Result<Option<FinalEvaluation>> {
    let best = checkpoints.join("best_policy");
    let dir = if best.join("policy.safetensors").exists() {
        best
    } else {
        match rwm_learner::mbpo::Mbpo::latest_checkpoint(checkpoints) {
            Some(c) => c.join("policy"),
            None => return Ok(None),
        }
    };
    let ppo = rwm_learner::ppo::Ppo::load(&dir)?;
    let cfg = rwm_learner::model_free::EvalConfig { seed: 7_000_001, ..Default::default() };
    let r = rwm_learner::model_free::evaluate_upright(
        &config.robot.name,
        config.robot.task.as_deref(),
        ppo.policy(),
        &cfg,
    )?;
    let selection =
        std::fs::read_to_string(dir.join("selection.json")).ok().and_then(|t| serde_json::from_str(&t).ok());
    Ok(Some(FinalEvaluation {
        episodes: cfg.episodes,
        seconds: cfg.seconds,
        final_seconds: cfg.final_seconds,
        tolerance_rad: cfg.tolerance_rad,
        upright_fraction: r.success_fraction,
        mean_return: r.mean_return,
        policy: dir.display().to_string(),
        selection,
    }))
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
}

fn supervise(
    state: &Mutex<ClusterState>,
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
    loop {
        if stop.sleep(Duration::from_millis(200)) {
            outcome.reason = "interrupted".into();
            break;
        }
        if config.duration_s.is_some_and(|d| started.elapsed().as_secs_f64() >= d) {
            outcome.reason = "time budget reached".into();
            break;
        }
        if let Some(target) = config.stop_at_upright_fraction {
            let g = state.lock().unwrap_or_else(|p| p.into_inner());
            let learner = g.metrics.iter().find(|((r, _), _)| *r == Role::Learner).map(|(_, m)| m);
            if let Some(m) = learner {
                let evaluated = m.scalars.get("eval/policy_version").copied();
                if evaluated.is_some() && evaluated != last_evaluated {
                    last_evaluated = evaluated;
                    let passed = m.scalars.get("eval/upright_fraction").is_some_and(|&f| f >= target);
                    streak = if passed { streak + 1 } else { 0 };
                }
                if streak >= config.success_streak.max(1) {
                    outcome.reason = format!(
                        "success: {streak} evaluations in a row keep the pole upright >= {target} of the last 2 s in the true simulator"
                    );
                    outcome.success_after_s = Some(started.elapsed().as_secs_f64());
                    outcome.real_transitions_at_success = m.scalars.get(names::INGESTED).copied();
                    outcome.policy_version_at_success = m.scalars.get("eval/policy_version").copied();
                    break;
                }
            }
        }
        let mut i = 0;
        while i < children.len() {
            if let Ok(Some(status)) = children[i].child.try_wait() {
                let c = children.remove(i);
                match c.role {
                    Role::Actor => eprintln!("\nrwm: actor {} exited ({status}); the cluster goes on", c.id),
                    Role::Imaginer => {
                        eprintln!("\nrwm: imaginer {} exited ({status}); starting a replacement", c.id);
                        children.push(spawn(exe, c.role, &c.id, &c.args, logs)?);
                    }
                    _ => bail!(
                        "the {} {} exited ({status}); its log {}:\n{}",
                        c.role,
                        c.id,
                        c.log.display(),
                        tail(&c.log, 15)
                    ),
                }
                continue;
            }
            i += 1;
        }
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
        s.metrics.iter().filter(|((r, _), _)| *r == role).filter_map(|(_, m)| m.scalars.get(name)).sum()
    };
    let learner = |name: &str| -> Option<f64> {
        s.metrics.iter().find(|((r, _), _)| *r == Role::Learner).and_then(|(_, m)| m.scalars.get(name).copied())
    };
    let actors = s.alive.iter().filter(|(r, _)| *r == Role::Actor).count();
    let imaginers = s.alive.iter().filter(|(r, _)| *r == Role::Imaginer).count();
    let opt = |v: Option<f64>, digits: usize| v.map_or("-".to_owned(), |v| format!("{v:.digits$}"));
    format!(
        "[{:>4.0} s] actors {actors} ({:.0} steps/s) recorded {:.0} gaps {} | imaginers {imaginers} ({:.0} steps/s) | policy v{} | wm err {} | return real {} imagined/step {} | upright {}",
        elapsed.as_secs_f64(),
        sum(Role::Actor, names::STEPS_PER_SECOND),
        sum(Role::Recorder, names::RECORDED),
        sum(Role::Recorder, names::GAPS),
        sum(Role::Imaginer, names::STEPS_PER_SECOND),
        opt(learner("learner/policy_version"), 0),
        opt(learner("world_model/relative_error"), 3),
        opt(learner("charts/real_return"), 1),
        opt(learner("charts/imagined_reward_per_step"), 4),
        opt(learner("eval/upright_fraction"), 2),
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
