//! Simulation throughput: control steps per second on one core for each task.
//!
//! Configuration: 64 environments x 2000 control steps (after 50 warm-up steps), actions
//! from the scripted gait where the task has one (the quadruped, with its default domain
//! randomization on), else from the exploration policy, 50 Hz control with each task's
//! physics substeps (4, 200 Hz, by default; 1, 50 Hz, for the quadruped and the humanoid),
//! then the same with 2 threads. Override with RWM_BENCH_ENVS and RWM_BENCH_STEPS.
//!
//! Run: `cargo bench -p rwm-actors --bench sim_throughput`

use std::time::Instant;

use rwm_actors::{robot_by_name, Exploration, ExplorationConfig, GaitConfig, Robot, ScriptedGait, StepBatch, TASKS};

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() {
    let num_envs = env_usize("RWM_BENCH_ENVS", 64);
    let steps = env_usize("RWM_BENCH_STEPS", 2000);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!("sim_throughput: {num_envs} envs x {steps} control steps, exploration actions, {cores} cores available");
    for task in TASKS {
        for threads in [1, 2] {
            let mut env = match robot_by_name(task.split('_').next().unwrap_or(task), Some(task), num_envs, 0) {
                Ok(env) => env,
                Err(e) => {
                    eprintln!("{task}: {e}");
                    continue;
                }
            };
            env.set_threads(threads);
            let info = env.info().clone();
            let act_dim = info.layouts.action.dim;
            let mut explore = Exploration::new(ExplorationConfig::default(), num_envs, act_dim, info.dt as f32, 0);
            let mut gait = ScriptedGait::for_task(task, GaitConfig::default(), num_envs, 0);
            let mut actions = vec![0.0; num_envs * act_dim];
            let mut batch = StepBatch::new(&info.layouts);
            let mut run = |n: usize| -> Result<(), rwm_actors::RobotError> {
                for _ in 0..n {
                    match gait.as_mut() {
                        Some(g) => g.act(env.policy_observations(), &mut actions),
                        None => explore.act(&mut actions),
                    }
                    batch.clear();
                    env.step(&actions, &mut batch)?;
                }
                Ok(())
            };
            if let Err(e) = run(50) {
                eprintln!("{task}: {e}");
                continue;
            }
            let start = Instant::now();
            if let Err(e) = run(steps) {
                eprintln!("{task}: {e}");
                continue;
            }
            let seconds = start.elapsed().as_secs_f64();
            let control = (num_envs * steps) as f64 / seconds;
            println!(
                "{task:18} threads {threads}: {control:>9.0} control steps/s ({:>8.0} per thread, {:>9.0} physics steps/s, {:.1} us per control step, {:.0}x real time per env)",
                control / threads as f64,
                control * info.substeps as f64,
                1e6 / control,
                control * info.dt / num_envs as f64,
            );
        }
    }
}
