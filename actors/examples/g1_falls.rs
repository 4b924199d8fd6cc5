//! Why does the randomized humanoid fall? Steps N `g1_velocity` environments for S control
//! steps with the default domain randomization, then again with each randomization turned
//! off in turn, and prints per environment when its first episode ended, which links
//! touched the ground, the projected gravity then (g_x < 0: backwards) and the tilt of the
//! pelvis (angle between its z axis and the vertical) along the way; per variant, the
//! number of falls in all and how much the robots moved (root mean square of the base
//! angular velocity and of the joint offsets from q0, highest sole).
//!
//! Run: `cargo run --release -p rwm-actors --example g1_falls -- [envs] [steps] [variant...]`
//! (default: 8 envs, 250 steps = 5 s, every variant). Variants: `all` (defaults), `no_friction`
//! (friction fixed at rapier's 0.5, as without randomization), `no_mass`, `no_push`, `push`
//! (the defaults plus pushes every 12.5 s on average, Isaac Lab's generic setting),
//! `no_joints` (start exactly at q0), `no_base_vel`, `none` (randomization off), and
//! `only_yaw`, `only_friction`, `only_mass`, `only_push`, `only_joints`, `only_base_vel`
//! (every range collapsed to its nominal value but the base yaw, then that one reopened).
//!
//! Actions are zero unless `G1_POLICY` is set (`G1_POLICY=` runs the balance exploration
//! with its defaults; `G1_POLICY=k_pitch=0.5,ankle_pitch_bias=0` overrides settings).
//! `G1_GAINS=knee=200/5` overrides PD gains, `G1_SOLVER_ITERATIONS=2` rapier's solver iterations, `G1_SUBSTEPS=2` physics steps per control step, `G1_PGS=4` PGS sweeps, `G1_FRICBIAS=1` friction in the bias pass, `G1_DAMP=knee=5` adds URDF joint damping, and
//! `G1_TRACE=variant:env` prints that one environment's joints, torques and soles instead.

use rwm_actors::task::g1::{G1Config, G1Velocity, PdGains, G1_CONTACT_LINKS};
use rwm_actors::{BalanceConfig, BalanceExploration, LoadOptions, Robot, RobotModel, StepBatch, VecEnv};

/// Gain overrides from `G1_GAINS`, e.g. `knee=300/5,ankle=400/3` (Kp/Kd per joint group).
fn gains(c: &mut G1Config) {
    let Ok(spec) = std::env::var("G1_GAINS") else { return };
    for item in spec.split(',').filter(|s| !s.is_empty()) {
        let (group, kp_kd) = item.split_once('=').expect("group=kp/kd");
        let (kp, kd) = kp_kd.split_once('/').expect("kp/kd");
        let g = PdGains { kp: kp.parse().expect("kp"), kd: kd.parse().expect("kd") };
        let g1 = &mut c.gains;
        match group {
            "hip_pitch" => g1.hip_pitch = g,
            "hip_roll_yaw" => g1.hip_roll_yaw = g,
            "knee" => g1.knee = g,
            "ankle" => g1.ankle = g,
            "waist" => g1.waist = g,
            "arm" => g1.arm = g,
            "wrist" => g1.wrist = g,
            _ => panic!("unknown group {group}"),
        }
    }
}

/// The built-in URDF with `<dynamics damping>` added from `G1_DAMP`, e.g. `knee=5,ankle_pitch=5`
/// (joint-name fragments, both sides).
fn model() -> RobotModel {
    let mut urdf = rwm_actors::BUILTIN_ROBOTS.iter().find(|r| r.name == "g1").expect("g1").urdf.to_string();
    if let Ok(spec) = std::env::var("G1_DAMP") {
        for item in spec.split(',').filter(|s| !s.is_empty()) {
            let (joint, d) = item.split_once('=').expect("joint=damping");
            for side in ["left", "right"] {
                let name = format!("name=\"{side}_{joint}_joint\"");
                let start = urdf.find(&name).expect("joint");
                let end = start + urdf[start..].find("</joint>").expect("joint end");
                urdf.insert_str(end, &format!("<dynamics damping=\"{d}\"/>"));
            }
        }
    }
    RobotModel::from_str(&urdf, "builtin:g1", std::path::Path::new("."), LoadOptions::default()).expect("urdf")
}

fn variant(name: &str) -> Option<G1Config> {
    let mut c = G1Config::default();
    gains(&mut c);
    if let Some(n) = std::env::var("G1_SOLVER_ITERATIONS").ok().and_then(|s| s.parse().ok()) {
        c.solver.iterations = n;
    }
    if let Some(n) = std::env::var("G1_PGS").ok().and_then(|s| s.parse().ok()) {
        c.solver.pgs_iterations = n;
    }
    if let Ok(v) = std::env::var("G1_FRICBIAS") {
        c.solver.friction_in_bias_pass = v == "1";
    }
    if let Some(n) = std::env::var("G1_SUBSTEPS").ok().and_then(|s| s.parse().ok()) {
        c.substeps = n;
    }
    match name {
        "all" => {}
        "no_friction" => c.friction = [0.5, 0.5],
        "no_mass" => c.added_base_mass = [0.0, 0.0],
        "no_push" => c.push_interval_s = 0.0,
        "push" => c.push_interval_s = 12.5,
        "no_joints" => (c.reset_joint_scale, c.reset_joint_offset) = ([1.0, 1.0], 0.0),
        "no_base_vel" => c.reset_base_velocity = 0.0,
        "none" => c.randomize = false,
        only if only.starts_with("only_") => {
            // Every range collapsed to its nominal value (yaw stays random), then one reopened.
            let d = G1Config::default();
            c.friction = [0.5, 0.5];
            c.added_base_mass = [0.0, 0.0];
            c.push_interval_s = 0.0;
            (c.reset_joint_scale, c.reset_joint_offset) = ([1.0, 1.0], 0.0);
            c.reset_base_velocity = 0.0;
            match &only[5..] {
                "yaw" => {}
                "friction" => c.friction = d.friction,
                "mass" => c.added_base_mass = d.added_base_mass,
                "push" => c.push_interval_s = 12.5,
                "joints" => (c.reset_joint_scale, c.reset_joint_offset) = (d.reset_joint_scale, d.reset_joint_offset),
                "base_vel" => c.reset_base_velocity = d.reset_base_velocity,
                _ => return None,
            }
        }
        _ => return None,
    }
    Some(c)
}

/// The balance exploration with settings from `G1_POLICY` (e.g. `k_pitch=0.3,k_roll=0.1`), or
/// `None` (zero action) when it is unset.
fn policy(envs: usize) -> Option<BalanceExploration> {
    let spec = std::env::var("G1_POLICY").ok()?;
    let mut c = BalanceConfig::default();
    for item in spec.split(',').filter(|s| !s.is_empty()) {
        let (key, v) = item.split_once('=').expect("key=value");
        let v: f32 = v.parse().expect("number");
        match key {
            "k_pitch" => c.k_pitch = v,
            "k_pitch_rate" => c.k_pitch_rate = v,
            "k_hip_pitch" => c.k_hip_pitch = v,
            "ankle_pitch_bias" => c.ankle_pitch_bias = v,
            "k_roll" => c.k_roll = v,
            "k_roll_rate" => c.k_roll_rate = v,
            "k_hip_roll" => c.k_hip_roll = v,
            "lateral_sway_std" => c.lateral_sway_std = v,
            "fore_aft_sway_std" => c.fore_aft_sway_std = v,
            "arm_std" => c.arm_std = v,
            "leg_std" => (c.leg_pitch_std, c.leg_roll_std) = (v, v),
            "waist_yaw_std" => c.waist_yaw_std = v,
            "waist_tilt_std" => c.waist_tilt_std = v,
            _ => panic!("unknown setting {key}"),
        }
    }
    Some(BalanceExploration::g1(c, envs, 0))
}

/// How an environment's first episode ended.
#[derive(Debug, Clone)]
struct FirstEnd {
    /// Control steps it lasted.
    steps: u32,
    /// Links touching the ground at the end (empty: a time-out).
    contacts: Vec<&'static str>,
    /// Pelvis tilt at the end (degrees).
    tilt: f32,
    /// Projected gravity x, y at the end (x < 0: fell backwards).
    gravity_xy: [f32; 2],
}

fn tilt_deg(gravity: &[f32]) -> f32 {
    (-gravity[2]).clamp(-1.0, 1.0).acos().to_degrees()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let envs: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(8);
    let steps: u32 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(250);
    let mut names: Vec<&str> = args.iter().skip(2).map(String::as_str).collect();
    if names.is_empty() {
        names = vec!["all", "no_friction", "no_mass", "no_push", "no_joints", "no_base_vel", "none"];
    }
    let model = model();
    if let Ok(trace) = std::env::var("G1_TRACE") {
        // G1_TRACE=variant:env prints that environment's first 5 s, every 5 steps.
        let (name, which) = trace.split_once(':').unwrap_or((trace.as_str(), "0"));
        let which: usize = which.parse().unwrap_or(0);
        let config = variant(name).expect("variant");
        let mut env = VecEnv::new(&model, Box::new(G1Velocity::new(config)), which + 1, 0).expect("g1 env");
        let mut batch = StepBatch::new(&env.info().layouts);
        let mut explore = policy(which + 1);
        let mut actions = vec![0.0; (which + 1) * 29];
        println!("step gx gy gz | dq hip_p knee ank_p ank_r hip_r (L) | tau hip_p knee ank_p ank_r (L,R) | z | soles");
        for _ in 0..steps {
            if let Some(p) = explore.as_mut() {
                p.act(env.policy_observations(), &mut actions);
            }
            batch.clear();
            env.step(&actions, &mut batch).expect("step");
            let row = batch.get(which).expect("row");
            let o = row.next_obs;
            if row.step % 5 == 4 || row.terminated {
                let z = env.base_state(which).map_or(0.0, |b| b.position[2]);
                println!(
                    "{:3} {:+.3} {:+.3} {:+.3} | {:+.3} {:+.3} {:+.3} {:+.3} {:+.3} | {:+6.1} {:+6.1} {:+6.1} {:+6.1} / {:+6.1} {:+6.1} {:+6.1} {:+6.1} | {:.3} | {:.3} {:.3} mass {:.2}",
                    row.step + 1, o[6], o[7], o[8], o[9], o[12], o[13], o[14], o[10],
                    o[67], o[70], o[71], o[72], o[73], o[76], o[77], o[78], z,
                    row.next_privileged[26], row.next_privileged[27], env.robot_mass(which).unwrap_or(0.0)
                );
            }
            if row.terminated {
                break;
            }
        }
        return;
    }
    for name in names {
        let Some(config) = variant(name) else {
            eprintln!("unknown variant {name}");
            continue;
        };
        let mut env = VecEnv::new(&model, Box::new(G1Velocity::new(config)), envs, 0).expect("g1 env");
        let mut batch = StepBatch::new(&env.info().layouts);
        let mut explore = policy(envs);
        let mut actions = vec![0.0; envs * 29];
        env.step(&actions, &mut batch).expect("step");
        let masses: Vec<f32> = (0..envs).map(|e| env.robot_mass(e).unwrap_or(0.0)).collect();
        // Per env: how its first episode ended, and its tilt at 0.2 s intervals until then.
        let mut ended: Vec<Option<FirstEnd>> = vec![None; envs];
        let mut tilts: Vec<Vec<f32>> = vec![Vec::new(); envs];
        let mut falls_total = 0;
        // Motion: sums of squares of the base angular velocity and of the joint offsets from
        // q0 by group (legs, waist, arms and wrists), and the largest sole height.
        let (mut ang_sq, mut legs_sq, mut waist_sq, mut arms_sq, mut highest_sole, mut rows) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f32, 0usize);
        for t in 1..steps {
            if let Some(p) = explore.as_mut() {
                p.act(env.policy_observations(), &mut actions);
            }
            batch.clear();
            env.step(&actions, &mut batch).expect("step");
            falls_total += batch.terminated.iter().filter(|&&t| t).count();
            for i in 0..envs {
                let row = batch.get(i).expect("row");
                let o = row.next_obs;
                let sq = |r: std::ops::Range<usize>| o[r].iter().map(|x| (*x as f64).powi(2)).sum::<f64>();
                ang_sq += sq(3..6);
                legs_sq += sq(9..21) / 12.0;
                waist_sq += sq(21..24) / 3.0;
                arms_sq += sq(24..38) / 14.0;
                highest_sole = highest_sole.max(row.next_privileged[26].max(row.next_privileged[27]));
                rows += 1;
            }
            for i in 0..envs {
                let row = batch.get(i).expect("row");
                if ended[i].is_some() {
                    continue;
                }
                let tilt = tilt_deg(&row.next_obs[6..9]);
                if t % 10 == 9 {
                    tilts[i].push(tilt);
                }
                if row.terminated || row.truncated {
                    let contacts = G1_CONTACT_LINKS
                        .iter()
                        .zip(row.next_privileged)
                        .filter(|(_, &f)| f > 0.5)
                        .map(|(l, _)| *l)
                        .collect();
                    let gravity_xy = [row.next_obs[6], row.next_obs[7]];
                    ended[i] = Some(FirstEnd { steps: row.step + 1, contacts, tilt, gravity_xy });
                }
            }
        }
        let falls = ended.iter().filter(|e| e.as_ref().is_some_and(|e| !e.contacts.is_empty())).count();
        println!("== {name}: {falls}/{envs} fell within {steps} steps; {falls_total} falls in all");
        let rms = |sq: f64| (sq / rows.max(1) as f64).sqrt();
        println!(
            "   motion: base ang vel rms {:.3} rad/s; joint offset rms legs {:.3}, waist {:.3}, arms {:.3} rad; highest sole {:.3} m",
            rms(ang_sq),
            rms(legs_sq),
            rms(waist_sq),
            rms(arms_sq),
            highest_sole
        );
        for i in 0..envs {
            let tl: Vec<String> = tilts[i].iter().map(|t| format!("{t:.0}")).collect();
            match &ended[i] {
                Some(e) => println!(
                    "env {i:2} mass {:.2}: ended at step {} tilt {:.0} deg (g_x {:+.2}, g_y {:+.2}), contacts {:?}; tilt/0.2s [{}]",
                    masses[i],
                    e.steps,
                    e.tilt,
                    e.gravity_xy[0],
                    e.gravity_xy[1],
                    e.contacts,
                    tl.join(" ")
                ),
                None => println!("env {i:2} mass {:.2}: standing; tilt/0.2s [{}]", masses[i], tl.join(" ")),
            }
        }
    }
}
