//! Diagnostic: steps N randomized `anymal_velocity` environments at a zero action and prints,
//! per environment, whether and when its first episode terminated (base contact), with the
//! base height, tilt and contact flags just before, once with every randomization on and
//! once with each randomization turned off in turn.
//!
//! `cargo run --release -p rwm-actors --example anymal_zero_action -- [envs] [seconds]`;
//! environment variables KP, KD, ARMATURE, SUBSTEPS, SOLVER_ITERATIONS, PGS, FRICBIAS override the task's PD,
//! armature, physics steps per control step and rapier solver iterations, TRACE=<env>
//! prints that environment's state every other step of the first run.

use std::path::Path;

use rwm_actors::sim::Solver;
use rwm_actors::task::{AnymalConfig, AnymalVelocity};
use rwm_actors::{LoadOptions, Robot, RobotModel, StepBatch, VecEnv};

fn run(
    name: &str,
    config: AnymalConfig,
    envs: usize,
    steps: usize,
    verbose: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    let trace: Option<usize> = std::env::var("TRACE").ok().and_then(|s| s.parse().ok());
    let urdf = include_str!("../robots/anymal.urdf");
    let model = RobotModel::from_str(urdf, "builtin:anymal", Path::new("."), LoadOptions::default())?;
    let mut env = VecEnv::new(&model, Box::new(AnymalVelocity::new(config)), envs, 1)?;
    let mut batch = StepBatch::new(&env.info().layouts);
    let zero = vec![0.0; envs * 12];
    let mut fell: Vec<Option<String>> = vec![None; envs];
    let mut last = vec![String::new(); envs];
    let mut min_z = vec![f32::MAX; envs];
    for _ in 0..steps {
        batch.clear();
        env.step(&zero, &mut batch)?;
        for e in 0..envs {
            let row = batch.get(e).ok_or("missing row")?;
            if fell[e].is_some() {
                continue;
            }
            if row.terminated {
                fell[e] = Some(format!("step {:>4} ({:.2} s), before: {}", row.step, row.step as f32 * 0.02, last[e]));
                continue;
            }
            let base = env.base_state(e).ok_or("no base")?;
            let g = &row.next_obs[6..9];
            if verbose && trace == Some(e) && (row.step % 2 == 0 || row.step < 20) {
                let o = row.next_obs;
                println!(
                    "t {:.2} pos ({:+.3} {:+.3} {:.3}) v_b ({:+.2} {:+.2} {:+.2}) w_b ({:+.2} {:+.2} {:+.2}) g ({:+.3} {:+.3}) haa-q0 ({:+.3} {:+.3} {:+.3} {:+.3}) hfe ({:+.3} {:+.3} {:+.3} {:+.3}) kfe ({:+.3} {:+.3} {:+.3} {:+.3}) tau_haa ({:+.0} {:+.0} {:+.0} {:+.0}) feet {:?} thighs {:?}",
                    row.step as f32 * 0.02, base.position[0], base.position[1], base.position[2],
                    o[0], o[1], o[2], o[3], o[4], o[5], g[0], g[1],
                    o[9], o[12], o[15], o[18], o[10], o[13], o[16], o[19], o[11], o[14], o[17], o[20],
                    o[33], o[36], o[39], o[42],
                    &row.next_privileged[4..8], &row.next_privileged[0..4]
                );
            }
            let tilt = (g[0].hypot(g[1])).atan2(-g[2]).to_degrees();
            min_z[e] = min_z[e].min(base.position[2]);
            last[e] = format!(
                "z {:.3} tilt {:>5.1} deg, g ({:+.2} {:+.2}), thighs {:?} feet {:?}",
                base.position[2],
                tilt,
                g[0],
                g[1],
                &row.next_privileged[0..4],
                &row.next_privileged[4..8]
            );
        }
    }
    let falls = fell.iter().filter(|f| f.is_some()).count();
    println!("{name}: {falls} of {envs} fell within {:.1} s", steps as f32 * 0.02);
    if verbose {
        for (e, f) in fell.iter().enumerate() {
            match f {
                Some(s) => println!("  env {e:>2}: fell at {s}, min z {:.3}", min_z[e]),
                None => println!("  env {e:>2}: stands, min z {:.3}, last {}", min_z[e], last[e]),
            }
        }
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let envs = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(16);
    let seconds: f32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5.0);
    let steps = (seconds / 0.02) as usize;
    let env_f = |k: &str, d: f32| std::env::var(k).ok().and_then(|s| s.parse().ok()).unwrap_or(d);
    let d = AnymalConfig::default();
    let on = AnymalConfig {
        kp: env_f("KP", 80.0),
        kd: env_f("KD", 5.0),
        armature: env_f("ARMATURE", 0.02),
        substeps: env_f("SUBSTEPS", d.substeps as f32) as usize,
        solver: Solver {
            iterations: env_f("SOLVER_ITERATIONS", d.solver.iterations as f32) as usize,
            pgs_iterations: env_f("PGS", d.solver.pgs_iterations as f32) as usize,
            friction_in_bias_pass: env_f("FRICBIAS", d.solver.friction_in_bias_pass as u8 as f32) > 0.0,
        },
        ..d.clone()
    };
    run("all randomization on", on.clone(), envs, steps, std::env::var("TRACE").is_ok())?;
    let none = AnymalConfig {
        friction: [0.875, 0.875],
        added_base_mass: [0.0, 0.0],
        reset_joint_scale: [1.0, 1.0],
        reset_joint_offset: 0.0,
        reset_base_velocity: 0.0,
        push_interval_s: 0.0,
        ..on.clone()
    };
    let only = |name: &str, c: AnymalConfig| run(name, c, envs, steps, false);
    only("only the yaw", none.clone())?;
    only("only friction", AnymalConfig { friction: on.friction, ..none.clone() })?;
    only("only friction 0.5", AnymalConfig { friction: [0.5, 0.5], ..none.clone() })?;
    only("only added mass", AnymalConfig { added_base_mass: on.added_base_mass, ..none.clone() })?;
    only("only added mass +5", AnymalConfig { added_base_mass: [5.0, 5.0], ..none.clone() })?;
    only(
        "only joint reset",
        AnymalConfig {
            reset_joint_scale: on.reset_joint_scale,
            reset_joint_offset: on.reset_joint_offset,
            ..none.clone()
        },
    )?;
    only("only base velocity", AnymalConfig { reset_base_velocity: on.reset_base_velocity, ..none.clone() })?;
    only("only pushes", AnymalConfig { push_interval_s: on.push_interval_s, ..none.clone() })?;
    only("only pushes, every 2 s", AnymalConfig { push_interval_s: 2.0, ..none.clone() })?;
    only(
        "all but the joint reset",
        AnymalConfig { reset_joint_scale: [1.0, 1.0], reset_joint_offset: 0.0, ..on.clone() },
    )?;
    only("all but pushes", AnymalConfig { push_interval_s: 0.0, ..on.clone() })?;
    Ok(())
}
