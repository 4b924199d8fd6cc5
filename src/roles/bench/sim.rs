//! `rwm bench sim`: control steps per second of each built-in robot's simulator, per core and
//! on several threads, with the physics settings next to each figure; with `--mujoco`, MuJoCo
//! (PyPI `mujoco`) timed in the same run on the same URDF files, gains and effort limits
//! (`actors/benches/mujoco_sim.py`), so that the ratio is measured, not remembered.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context};
use rwm_actors::sim::MUJOCO_VERSION;
use rwm_actors::{MujocoSetup, Robot, StepBatch, VecEnv};

/// The MuJoCo side, written next to the robot description it reads.
const MUJOCO_SCRIPT: &str = include_str!("../../../actors/benches/mujoco_sim.py");

/// What the simulated robots are commanded.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum SimAction {
    /// Each task's data-collection policy (scripted trot, balance exploration, noise).
    Data,
    /// Zero: the PD drives hold the default pose, the work MuJoCo is timed on.
    Zero,
}

/// Settings of `rwm bench sim`.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct SimArgs {
    /// Environments stepped together.
    #[arg(long, default_value_t = 64)]
    pub(crate) envs: usize,
    /// Control steps to time (after 50 warm-up steps).
    #[arg(long, default_value_t = 500)]
    pub(crate) steps: usize,
    /// Thread counts to time, comma-separated (0: every core this process may use).
    #[arg(long, value_delimiter = ',', default_value = "1")]
    pub(crate) threads: Vec<usize>,
    /// Actions: `data` (each task's data-collection policy) or `zero` (PD at the default pose).
    #[arg(long, value_enum, default_value_t = SimAction::Data)]
    pub(crate) action: SimAction,
    /// Robots to time, comma-separated (default: every built-in robot).
    #[arg(long, value_delimiter = ',')]
    pub(crate) robot: Vec<String>,
    /// Also time MuJoCo on the floating-base robots (anymal, g1) in the same run: one core,
    /// the same URDF files, Kp, Kd, effort limits, armature and default pose, at rwm's
    /// physics rate and at each rate of `--mujoco-hz`. Installs PyPI `mujoco` into the
    /// cache on first use. Implies `--action zero` for those robots.
    #[arg(long)]
    pub(crate) mujoco: bool,
    /// MuJoCo physics rates (Hz) timed besides rwm's own, comma-separated (200: Isaac Lab's
    /// and the paper's; 400: what rwm's humanoid needed while its PD was explicit).
    #[arg(long, value_delimiter = ',', default_value = "200,400")]
    pub(crate) mujoco_hz: Vec<f64>,
}

/// Runs `rwm bench sim`.
pub(crate) fn run(args: SimArgs) -> anyhow::Result<()> {
    if args.envs == 0 || args.steps == 0 {
        bail!("--envs ({}) and --steps ({}) must be at least 1", args.envs, args.steps);
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let names: Vec<String> = if args.robot.is_empty() {
        rwm_actors::BUILTIN_ROBOTS.iter().map(|r| r.name.to_string()).collect()
    } else {
        args.robot.clone()
    };
    println!(
        "rwm bench sim: {} envs, {} control steps, {} core(s) here; domain randomization as each task's default; actions: {}",
        args.envs,
        args.steps,
        cores,
        match (args.action, args.mujoco) {
            (SimAction::Data, false) => "each task's data-collection policy",
            (SimAction::Data, true) => "each task's data-collection policy (zero for the robots MuJoCo is timed on)",
            (SimAction::Zero, _) => "zero (PD at the default pose)",
        }
    );
    let mut mujoco_robots = Vec::new();
    for name in &names {
        let probe = rwm_actors::robot_by_name(name, None, 1, 0)?;
        let floating = probe.task().floating_base().is_some();
        let action = if args.mujoco && floating { SimAction::Zero } else { args.action };
        let mut single_core = None;
        for &threads in &args.threads {
            let threads = if threads == 0 { cores } else { threads };
            let mut robot = rwm_actors::robot_by_name(name, None, args.envs, 0)?;
            robot.set_threads(threads);
            let rate = time_robot(&mut robot, action, args.steps)?;
            let info = robot.info();
            let solver = robot.task().solver();
            if threads == 1 {
                single_core = Some(rate);
            }
            println!(
                "  {:<18} rwm     {:>4.0} Hz physics, {} solver iterations x {} PGS, {} thread(s): {:>9.0} control steps/s ({:.0} per thread)",
                info.task,
                info.substeps as f64 / info.dt,
                solver.iterations,
                solver.pgs_iterations,
                threads,
                rate,
                rate / threads as f64
            );
        }
        if args.mujoco && floating {
            mujoco_robots.push((name.clone(), probe.info().task.clone(), single_core));
        }
    }
    if !mujoco_robots.is_empty() {
        mujoco(&args, &mujoco_robots)?;
    }
    Ok(())
}

/// Control steps per second of `robot` under `action` over `steps` steps (after 50).
fn time_robot(robot: &mut VecEnv, action: SimAction, steps: usize) -> anyhow::Result<f64> {
    let info = robot.info().clone();
    let (envs, act_dim) = (info.num_envs, info.layouts.action.dim);
    let mut policy = rwm_actors::DataPolicy::for_task(&info.task, envs, act_dim, info.dt as f32, 0);
    let mut actions = vec![0f32; envs * act_dim];
    let mut out = StepBatch::default();
    let mut run = |robot: &mut VecEnv, n: usize| -> anyhow::Result<()> {
        for _ in 0..n {
            if action == SimAction::Data {
                policy.act(robot.policy_observations(), &mut actions);
            }
            out.clear();
            robot.step(&actions, &mut out)?;
        }
        Ok(())
    };
    run(robot, 50)?;
    let t = Instant::now();
    run(robot, steps)?;
    Ok((envs * steps) as f64 / t.elapsed().as_secs_f64())
}

/// Times MuJoCo on `robots` (name, task, rwm's single-core rate) and prints the ratios.
fn mujoco(args: &SimArgs, robots: &[(String, String, Option<f64>)]) -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let mut entries = Vec::new();
    for (name, _, _) in robots {
        let robot = rwm_actors::robot_by_name(name, None, 1, 0)?;
        let builtin = rwm_actors::BUILTIN_ROBOTS
            .iter()
            .find(|r| r.name == name)
            .with_context(|| format!("--mujoco times built-in robots only, not {name:?}"))?;
        let urdf = dir.path().join(format!("{name}.urdf"));
        std::fs::write(&urdf, builtin.urdf)?;
        let model = rwm_actors::RobotModel::from_str(builtin.urdf, name, Path::new("."), Default::default())?;
        let info = robot.info();
        let mut joints = Vec::new();
        for role in robot.task().joints() {
            let Some(act) = &role.actuator else { continue };
            joints.push(serde_json::json!({
                "name": role.joint,
                "kp": act.kp,
                "kd": act.kd,
                "effort": model.joint(&role.joint)?.effort,
                "armature": act.armature,
                "default": act.default_position,
            }));
        }
        let own_hz = info.substeps as f64 / info.dt;
        let mut rates = vec![own_hz];
        rates.extend(args.mujoco_hz.iter().copied().filter(|&hz| (hz - own_hz).abs() > 1e-6 && hz > 0.0));
        for hz in rates {
            entries.push(serde_json::json!({
                "name": name,
                "urdf": urdf,
                "floating_base": true,
                "physics_dt": 1.0 / hz,
                "control_dt": info.dt,
                // The middle of the tasks' randomized friction range.
                "friction": 0.875,
                "joints": joints,
            }));
        }
    }
    let spec = dir.path().join("robots.json");
    std::fs::write(&spec, serde_json::to_vec(&entries)?)?;
    let script = dir.path().join("mujoco_sim.py");
    std::fs::write(&script, MUJOCO_SCRIPT)?;
    let setup = MujocoSetup::installed("rwm bench sim")?;
    println!("  MuJoCo {MUJOCO_VERSION} (PyPI `mujoco`, implicitfast integrator, 1 core), same URDF files, gains and default pose:");
    let output = Command::new("python3")
        .arg(&script)
        .arg(&spec)
        .arg(args.envs.to_string())
        .arg(args.steps.to_string())
        .envs(setup.pythonpath.iter().map(|p| ("PYTHONPATH", p)))
        .output()
        .context("running python3 for the MuJoCo side")?;
    if !output.status.success() {
        bail!("the MuJoCo side failed: {}", String::from_utf8_lossy(&output.stderr));
    }
    for line in String::from_utf8_lossy(&output.stdout).lines() {
        let v: serde_json::Value = serde_json::from_str(line).with_context(|| format!("MuJoCo printed {line:?}"))?;
        let name = v["robot"].as_str().unwrap_or_default();
        let rate = v["control_steps_per_s"].as_f64().unwrap_or(f64::NAN);
        let (_, task, ours) = robots.iter().find(|(n, _, _)| n == name).context("MuJoCo timed an unknown robot")?;
        let ratio = ours.map_or("(time rwm with --threads 1 for the ratio)".to_string(), |r| {
            format!("rwm (1 thread) / MuJoCo = {:.2}x", r / rate)
        });
        println!(
            "  {:<18} mujoco  {:>4.0} Hz physics, 1 thread: {:>9.0} control steps/s; {ratio}; base height at the end {:.3} m (lowest {:.3})",
            task,
            v["physics_hz"].as_f64().unwrap_or(f64::NAN),
            rate,
            v["mean_base_height_m"].as_f64().unwrap_or(f64::NAN),
            v["min_base_height_m"].as_f64().unwrap_or(f64::NAN),
        );
    }
    Ok(())
}
