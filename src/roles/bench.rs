//! `rwm bench`: benchmark programs that print rates (never timed tests).
//!
//! - `rwm bench sim`: control steps per second per core for each built-in task
//!   (one thread, physics and task code, no network).
//! - `rwm bench data-plane`: transitions per second from actors through zenoh into
//!   MCAP, with the loss check: the recorder's count must equal what the actors sent.
//!   Actors run with `--synthetic` (batches of the pendulum's shape without
//!   physics) so the figure measures the data plane, not the simulator.
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rwm_actors::{Robot, StepBatch};
use rwm_protocol::session::{free_local_port, open, NetConfig};
use rwm_protocol::{Keys, Role};
use zenoh::Wait;

/// `rwm bench` subcommands.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum BenchCommand {
    /// Sim control steps/s per core for each built-in task.
    Sim {
        /// Environments stepped together.
        #[arg(long, default_value_t = 64)]
        envs: usize,
        /// Control steps to time (after 50 warm-up steps).
        #[arg(long, default_value_t = 500)]
        steps: usize,
    },
    /// Transitions/s from actors through zenoh into MCAP, zero loss checked.
    DataPlane {
        /// Actor processes.
        #[arg(long, default_value_t = 2)]
        actors: usize,
        /// Environments per actor.
        #[arg(long, default_value_t = 256)]
        envs: usize,
        /// Control steps per batch (a batch is envs x steps transitions).
        #[arg(long, default_value_t = 8)]
        steps_per_batch: usize,
        /// Seconds the actors run.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
}

/// Runs one benchmark.
pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Sim { envs, steps } => sim(envs, steps),
        BenchCommand::DataPlane { actors, envs, steps_per_batch, seconds } => {
            data_plane(actors, envs, steps_per_batch, seconds)
        }
    }
}

fn sim(envs: usize, steps: usize) -> anyhow::Result<()> {
    println!("rwm bench sim: {envs} envs, {steps} control steps, 1 thread, exploration actions");
    for robot_name in ["pendulum", "cartpole"] {
        let mut robot = rwm_actors::robot_by_name(robot_name, None, envs, 0)?;
        let act_dim = robot.info().layouts.action.dim;
        let mut exploration = rwm_actors::Exploration::new(
            rwm_actors::ExplorationConfig::default(),
            envs,
            act_dim,
            robot.info().dt as f32,
            0,
        );
        let mut actions = vec![0f32; envs * act_dim];
        let mut out = StepBatch::default();
        for _ in 0..50 {
            exploration.act(&mut actions);
            out.clear();
            robot.step(&actions, &mut out)?;
        }
        let t = Instant::now();
        for _ in 0..steps {
            exploration.act(&mut actions);
            out.clear();
            robot.step(&actions, &mut out)?;
        }
        let s = t.elapsed().as_secs_f64();
        let info = robot.info();
        println!(
            "  {:<18} {:>10.0} control steps/s per core  ({} physics substeps each, dt {} s)",
            info.task,
            (envs * steps) as f64 / s,
            info.substeps,
            info.dt
        );
    }
    Ok(())
}

fn data_plane(actors: usize, envs: usize, steps_per_batch: usize, seconds: f64) -> anyhow::Result<()> {
    let port = free_local_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cluster = format!("bench-{port}");
    let keys = Keys::new(&cluster)?;
    let session = open(&NetConfig::listen(&endpoint))?;
    let dir = std::env::temp_dir().join(format!("rwm-bench-{port}"));
    let exe = std::env::current_exe()?;
    let net = ["--connect", &endpoint, "--cluster", &cluster];
    println!(
        "rwm bench data-plane: {actors} synthetic actor process(es) x {envs} envs, {} transitions per batch, {seconds} s, recorder -> {}",
        envs * steps_per_batch,
        dir.display()
    );
    let spawn = |args: &[&str]| -> anyhow::Result<Child> {
        Command::new(&exe)
            .args(args)
            .args(net)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting a child process")
    };
    let recorder = spawn(&["record", "--id", "bench-rec", "--dir", &dir.display().to_string()])?;
    wait_for(&session, &keys, Role::Recorder)?;
    let max_steps = "1000000000".to_owned();
    let mut children = Vec::new();
    let (envs_s, spb_s) = (envs.to_string(), steps_per_batch.to_string());
    for i in 0..actors {
        let id = format!("bench-{i}");
        children.push(spawn(&[
            "actor",
            "--synthetic",
            "--id",
            &id,
            "--envs",
            &envs_s,
            "--steps-per-batch",
            &spb_s,
            "--max-steps",
            &max_steps,
        ])?);
    }
    let started = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    for c in &children {
        crate::roles::launch::interrupt(c.id());
    }
    let mut sent = 0u64;
    for c in children {
        let out = c.wait_with_output()?;
        let report = last_json(&String::from_utf8_lossy(&out.stdout)).context("an actor printed no report")?;
        sent += report["transitions_sent"].as_u64().unwrap_or(0);
    }
    let elapsed = started.elapsed().as_secs_f64();
    crate::roles::launch::interrupt(recorder.id());
    let out = recorder.wait_with_output()?;
    let rec = last_json(&String::from_utf8_lossy(&out.stdout)).context("the recorder printed no report")?;
    let recorded = rec["transitions"].as_u64().unwrap_or(0);
    let data = rwm_protocol::log::read_dataset(std::slice::from_ref(&dir))?;
    let bytes: u64 = data.files.iter().filter_map(|f| std::fs::metadata(&f.path).ok()).map(|m| m.len()).sum();
    println!("  sent by actors      {sent}");
    println!("  recorded            {recorded} (gaps {}, duplicates {})", rec["gaps"], rec["duplicates"]);
    println!(
        "  read back from MCAP {} in {} file(s), {:.1} MiB on disk",
        data.transitions(),
        data.files.len(),
        bytes as f64 / 1048576.0
    );
    println!("  end to end          {:.0} transitions/s over {elapsed:.1} s", recorded as f64 / elapsed);
    let _ = std::fs::remove_dir_all(&dir);
    if recorded != sent || data.transitions() as u64 != sent {
        bail!("loss: actors sent {sent}, recorder wrote {recorded}, files hold {}", data.transitions());
    }
    println!("  zero loss: yes");
    Ok(())
}

fn wait_for(session: &zenoh::Session, keys: &Keys, role: Role) -> anyhow::Result<()> {
    let end = Instant::now() + Duration::from_secs(30);
    while crate::shell::alive_ids(session, keys, role, Duration::from_millis(300)).is_empty() {
        if Instant::now() > end {
            bail!("the {role} did not come alive within 30 s");
        }
    }
    let _ = session.info().zid().wait();
    Ok(())
}

fn last_json(stdout: &str) -> Option<serde_json::Value> {
    stdout.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok().filter(|v| v.is_object()))
}
