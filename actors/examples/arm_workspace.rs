//! Which TCP poses the arm reaches with actions inside the clip [-1, 1]: draws random
//! actions, holds each for 2 s, and prints the range of the settled TCP position and of the
//! yaw of poses whose TCP z axis points within 0.3 rad of straight down.
//!
//! `cargo run --release -p rwm-actors --example arm_workspace -- [SAMPLES]`

use rand::{Rng, SeedableRng};
use rwm_actors::step_batch::StepBatch;
use rwm_actors::task::arm_reach::obs;
use rwm_actors::task::rotation::{frame_from_axes, quat_to_matrix, rotation_angle_between};
use rwm_actors::task::{ArmReach, ArmReachConfig, Task};
use rwm_actors::urdf::{LoadOptions, RobotModel};
use rwm_actors::vec_env::VecEnv;
use rwm_actors::Robot;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let samples: usize = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(400);
    let scale: f32 = std::env::args().nth(2).map(|s| s.parse()).transpose()?.unwrap_or(0.5);
    let urdf = include_str!("../robots/arm7.urdf");
    let model = RobotModel::from_str(urdf, "builtin:arm7", Path::new("."), LoadOptions::default())?;
    let envs = 16;
    let mut env = VecEnv::new(
        &model,
        Box::new(ArmReach::new(ArmReachConfig { action_scale: scale, ..Default::default() })),
        envs,
        0,
    )?;
    let task = ArmReach::default();
    let mut poses = Vec::new();
    let mut batch = StepBatch::new(&env.info().layouts);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    let (mut yaw_lo, mut yaw_hi, mut down) = (f32::MAX, f32::MIN, 0);
    let mut yaws = Vec::new();
    for round in 0..=samples.div_ceil(envs) {
        // Round 0 holds the default pose (zero action).
        let actions: Vec<f32> =
            (0..envs * 7).map(|_| if round == 0 { 0.0 } else { rng.random_range(-1.0..=1.0) }).collect();
        for _ in 0..100 {
            batch.clear();
            env.step(&actions, &mut batch)?;
        }
        if round == 0 {
            let o = &batch.get(0).ok_or("missing row")?.next_obs;
            println!(
                "default pose: TCP {:?}, x axis {:?}, z axis {:?}",
                &o[obs::TCP_POS],
                &o[obs::TCP_AXIS_X],
                &o[obs::TCP_AXIS_Z]
            );
            continue;
        }
        for e in 0..envs {
            let o = &batch.get(e).ok_or("missing row")?.next_obs;
            let p = &o[obs::TCP_POS];
            for i in 0..3 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
            let (x, z) = (&o[obs::TCP_AXIS_X], &o[obs::TCP_AXIS_Z]);
            poses.push((p.to_vec(), frame_from_axes(x, z)));
            if z[2] < -(0.3f32.cos()) {
                down += 1;
                // R = Rz(yaw) Ry(pi) has x axis (-cos yaw, -sin yaw, 0).
                let yaw = (-x[1]).atan2(-x[0]);
                yaw_lo = yaw_lo.min(yaw);
                yaw_hi = yaw_hi.max(yaw);
                yaws.push(yaw);
            }
        }
    }
    println!(
        "TCP position range: x {:.3}..{:.3}, y {:.3}..{:.3}, z {:.3}..{:.3} m",
        lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]
    );
    println!("{down} down-pointing poses, yaw {yaw_lo:.3}..{yaw_hi:.3} rad");
    // How close the reached poses come to commanded ones: for each command, the smallest
    // position error among reached poses within 0.3 rad of its orientation.
    let mut gaps = Vec::new();
    for _ in 0..300 {
        let c = task.sample_command(&mut rng);
        let target = quat_to_matrix(&c[3..7]);
        let gap = poses
            .iter()
            .filter(|(_, r)| rotation_angle_between(&target, r) < 0.3)
            .map(|(p, _)| p.iter().zip(&c[..3]).map(|(a, b)| (a - b) * (a - b)).sum::<f32>().sqrt())
            .fold(f32::INFINITY, f32::min);
        gaps.push(gap);
    }
    gaps.sort_by(f32::total_cmp);
    println!(
        "nearest reached pose to a command (m, within 0.3 rad): median {:.3}, 90 % {:.3}, max {:.3}",
        gaps[150], gaps[270], gaps[299]
    );
    yaws.sort_by(f32::total_cmp);
    let q = |f: f64| yaws.get(((yaws.len() as f64 - 1.0) * f) as usize).copied().unwrap_or(f32::NAN);
    println!(
        "yaw quantiles 5/25/50/75/95 %: {:.2} {:.2} {:.2} {:.2} {:.2}",
        q(0.05),
        q(0.25),
        q(0.5),
        q(0.75),
        q(0.95)
    );
    Ok(())
}
