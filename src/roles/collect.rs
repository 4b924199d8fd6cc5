//! `rwm collect`: writes a pretraining dataset through the normal recorder path.
//!
//! This process listens on a free loopback port (zenoh router), starts `rwm record` and one
//! `rwm actor` as child processes connected to it, lets the actor run the task's
//! data-collection policy (`rwm actor --data-policy`, [`rwm_actors::DataPolicy`]) for
//! ceil(N / envs) control steps, stops the recorder once the actor has confirmed that
//! every batch is on disk, reads the MCAP files back and prints a summary as one JSON line
//! ([`super::dataset_summary`]: episodes, falls, speed, foot contacts).
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rwm_protocol::session::{free_local_port, open, NetConfig};
use rwm_protocol::{Keys, Role};

use crate::shell::RobotArgs;

/// `rwm collect` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct CollectArgs {
    #[command(flatten)]
    pub(crate) robot: RobotArgs,
    /// Transitions to collect (rounded up to whole control steps of all environments).
    #[arg(long)]
    pub(crate) transitions: u64,
    /// Output folder; the MCAP files go to <out>/mcap (default: runs/collect-<unix time>).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Parallel environments of the actor.
    #[arg(long, default_value_t = 16)]
    pub(crate) envs: usize,
    /// Random seed of the actor.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Simulator threads of the actor, which steps flat out (0: every core this process may use).
    #[arg(long, default_value_t = 0)]
    pub(crate) threads: usize,
    /// The scripted trot's action noise, spread over the environments from this / envs to
    /// this (default: the trot's own 0.05 everywhere); see `rwm actor --action-noise`.
    #[arg(long)]
    pub(crate) action_noise: Option<f32>,
    /// A shifted robot, the stand-in for a real one: `nominal`, `real` (friction 0.7x, 3 kg
    /// on the base, motor gains and effort 0.85x, 1 control step of delay), or
    /// `friction=F,mass=KG,gain=G,effort=E,latency=STEPS`.
    #[arg(long, default_value = "nominal")]
    pub(crate) shift: rwm_actors::RobotShift,
}

/// Runs the collection and prints the dataset folder and its summary.
pub(crate) fn run(args: CollectArgs) -> anyhow::Result<()> {
    if args.transitions == 0 || args.envs == 0 {
        bail!("--transitions ({}) and --envs ({}) must be at least 1", args.transitions, args.envs);
    }
    // The task's own data-collection policy (the actor runs it with --data-policy).
    let binding = args.robot.load_binding()?;
    let probe = rwm_actors::robot_with_binding(&args.robot.robot, args.robot.task.as_deref(), binding.as_ref(), 1, 0)
        .with_context(|| format!("building robot {:?}", args.robot.robot))?;
    let info = rwm_actors::Robot::info(&probe).clone();
    let task = info.task.clone();
    let policy_name = rwm_actors::DataPolicy::for_task(&task, 1, info.layouts.action.dim, info.dt as f32, 0).name();
    drop(probe);

    let out = args.out.clone().unwrap_or_else(|| {
        let unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        PathBuf::from(format!("runs/collect-{unix}"))
    });
    let mcap_dir = out.join("mcap");
    std::fs::create_dir_all(&mcap_dir).with_context(|| format!("creating {}", mcap_dir.display()))?;
    let port = free_local_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cluster = format!("collect-{port}");
    let keys = Keys::new(&cluster)?;
    let session = open(&NetConfig::listen(&endpoint))?;
    let exe = std::env::current_exe()?;
    let net = ["--connect", endpoint.as_str(), "--cluster", cluster.as_str()];
    let steps = args.transitions.div_ceil(args.envs as u64);
    eprintln!(
        "rwm collect: {} ({}) / {task}, {} envs x {steps} control steps, policy: {}, -> {}",
        args.robot.robot,
        args.shift,
        args.envs,
        policy_name,
        mcap_dir.display()
    );

    let spawn = |role_args: &[String], log: &Path| -> anyhow::Result<std::process::Child> {
        let log = std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
        Command::new(&exe)
            .args(role_args)
            .args(net)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .context("starting a child process")
    };
    // The actor runs flat out on purpose: no bound on its rate.
    let recorder_args: Vec<String> = ["record", "--id", "collect-recorder", "--max-actor-rate", "0", "--dir"]
        .iter()
        .map(|s| s.to_string())
        .chain([mcap_dir.display().to_string()])
        .collect();
    let recorder = spawn(&recorder_args, &out.join("recorder.log"))?;
    let deadline = Instant::now() + Duration::from_secs(30);
    while crate::shell::alive_ids(&session, &keys, Role::Recorder, Duration::from_millis(300)).is_empty() {
        if Instant::now() > deadline {
            crate::roles::launch::interrupt(recorder.id());
            bail!("the recorder did not come alive within 30 s; see {}", out.join("recorder.log").display());
        }
    }
    let mut actor_args: Vec<String> = vec![
        "actor".into(),
        "--id".into(),
        "collect-actor".into(),
        "--robot".into(),
        args.robot.robot.clone(),
        "--envs".into(),
        args.envs.to_string(),
        "--seed".into(),
        args.seed.to_string(),
        "--max-steps".into(),
        steps.to_string(),
        "--steps-per-batch".into(),
        "10".into(),
        "--realtime".into(),
        "false".into(),
        "--threads".into(),
        args.threads.to_string(),
    ];
    if let Some(t) = &args.robot.task {
        actor_args.extend(["--task".into(), t.clone()]);
    }
    if let Some(b) = &args.robot.binding {
        actor_args.extend(["--binding".into(), b.display().to_string()]);
    }
    if !args.shift.is_nominal() {
        actor_args.extend(["--shift".into(), args.shift.to_string()]);
    }
    actor_args.push("--data-policy".into());
    if let Some(n) = args.action_noise {
        actor_args.extend(["--action-noise".into(), n.to_string()]);
    }
    let started = Instant::now();
    let actor = spawn(&actor_args, &out.join("actor.log"))?.wait_with_output()?;
    crate::roles::launch::interrupt(recorder.id());
    let recorder = recorder.wait_with_output()?;
    if !actor.status.success() {
        bail!("the actor failed ({}); see {}", actor.status, out.join("actor.log").display());
    }
    let seconds = started.elapsed().as_secs_f64();
    let data = rwm_protocol::log::read_dataset(std::slice::from_ref(&mcap_dir))?;
    let summary =
        super::dataset_summary::summarize(&data, Some(seconds), rwm_eval::EvalConfig::default().window_steps());
    println!("{}", out.display());
    println!("{summary}");
    if !recorder.status.success() {
        bail!("the recorder failed ({}); see {}", recorder.status, out.join("recorder.log").display());
    }
    if (data.transitions() as u64) < args.transitions {
        bail!("only {} of {} transitions reached the files", data.transitions(), args.transitions);
    }
    Ok(())
}
