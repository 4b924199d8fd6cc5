//! Diagnostic: runs the scripted trot on N randomized `anymal_velocity` environments and
//! prints falls, ended episodes, mean forward speed and per-foot contact statistics.
//! Gait settings from the environment: K_ROLL (`k_roll_rate`), K_VY (`k_lateral_velocity`),
//! K_GY (`k_roll`), HZ, LIFT, STRIDE (ranges as `low,high`), NOISE, KNEE (`knee_stance`);
//! SOLVER_ITERATIONS sets rapier's solver iterations per physics step, SUBSTEPS the physics
//! steps per control step, PGS rapier's PGS sweeps, FRICBIAS=0|1 friction in its bias pass,
//! ARMATURE the actuators' armature; SHOW prints each fall.
//!
//! `cargo run --release -p rwm-actors --example anymal_gait -- [envs] [seconds] [seed]`

use rwm_actors::{GaitConfig, Robot, ScriptedGait, StepBatch};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let envs: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(16);
    let seconds: f32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let seed: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(0);
    let f = |k: &str| std::env::var(k).ok().and_then(|s| s.parse::<f32>().ok());
    let pair = |k: &str| {
        std::env::var(k).ok().map(|s| {
            let v: Vec<f32> = s.split(',').filter_map(|x| x.parse().ok()).collect();
            [v.first().copied().unwrap_or(0.0), v.get(1).copied().unwrap_or(0.0)]
        })
    };
    let d = GaitConfig::default();
    let config = GaitConfig {
        k_roll_rate: f("K_ROLL").unwrap_or(d.k_roll_rate),
        k_lateral_velocity: f("K_VY").unwrap_or(d.k_lateral_velocity),
        k_roll: f("K_GY").unwrap_or(d.k_roll),
        frequency_hz: pair("HZ").unwrap_or(d.frequency_hz),
        lift: pair("LIFT").unwrap_or(d.lift),
        stride: pair("STRIDE").unwrap_or(d.stride),
        noise_std: f("NOISE").unwrap_or(d.noise_std),
        knee_stance: f("KNEE").unwrap_or(d.knee_stance),
        ..d
    };
    println!("{config:?}");
    // SOLVER_ITERATIONS overrides rapier's solver iterations per physics step.
    let mut task = rwm_actors::task::AnymalConfig::default();
    if let Some(n) = std::env::var("SOLVER_ITERATIONS").ok().and_then(|s| s.parse().ok()) {
        task.solver.iterations = n;
    }
    if let Some(n) = std::env::var("SUBSTEPS").ok().and_then(|s| s.parse().ok()) {
        task.substeps = n;
    }
    if let Some(n) = std::env::var("PGS").ok().and_then(|s| s.parse().ok()) {
        task.solver.pgs_iterations = n;
    }
    if let Ok(v) = std::env::var("FRICBIAS") {
        task.solver.friction_in_bias_pass = v == "1";
    }
    if let Some(a) = std::env::var("ARMATURE").ok().and_then(|s| s.parse().ok()) {
        task.armature = a;
    }
    let urdf = include_str!("../robots/anymal.urdf");
    let model =
        rwm_actors::RobotModel::from_str(urdf, "builtin:anymal", std::path::Path::new("."), Default::default())?;
    let mut env = rwm_actors::VecEnv::new(&model, Box::new(rwm_actors::task::AnymalVelocity::new(task)), envs, seed)?;
    let mut gait = ScriptedGait::anymal(config, envs, seed);
    let mut actions = vec![0.0; envs * 12];
    let mut batch = StepBatch::new(&env.info().layouts);
    let (mut falls, mut ended, mut rows, mut vx) = (0u32, 0u32, 0u64, 0f64);
    let mut contact = [0u64; 4];
    let mut touch = [0u64; 4];
    let mut last = vec![[1.0f32; 4]; envs];
    for _ in 0..(seconds / 0.02) as usize {
        gait.act(env.policy_observations(), &mut actions);
        batch.clear();
        env.step(&actions, &mut batch)?;
        for (e, last) in last.iter_mut().enumerate() {
            let row = batch.get(e).ok_or("missing row")?;
            rows += 1;
            falls += row.terminated as u32;
            if row.terminated && std::env::var("SHOW").is_ok() {
                let o = row.obs;
                println!(
                    "env {e} fell at step {} g ({:+.2} {:+.2} {:+.2}) v ({:+.2} {:+.2}) feet {:?}",
                    row.step,
                    o[6],
                    o[7],
                    o[8],
                    o[0],
                    o[1],
                    &row.next_privileged[4..8]
                );
            }
            ended += (row.terminated || row.truncated) as u32;
            vx += row.next_obs[0] as f64;
            for k in 0..4 {
                let c = row.next_privileged[4 + k];
                contact[k] += (c > 0.5) as u64;
                touch[k] += (c > 0.5 && last[k] <= 0.5) as u64;
                last[k] = if row.terminated || row.truncated { 1.0 } else { c };
            }
        }
    }
    println!(
        "falls {falls} ended {ended} falls/ended {:.2} mean vx {:.3} m/s contact {:?} touch-downs {touch:?}",
        falls as f32 / ended.max(1) as f32,
        vx / rows as f64,
        contact.map(|c| (c as f64 / rows as f64 * 100.0).round() / 100.0)
    );
    Ok(())
}
