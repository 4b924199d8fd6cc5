//! Diagnostic: the ANYmal model with its base fixed in the air, every joint under the PD of
//! `anymal_velocity` (target q0), started 0.05 rad off; prints each substep's knee velocity.
use std::path::Path;

use rwm_actors::sim::{PdActuator, SimConfig, SimWorld};
use rwm_actors::task::anymal::{ANYMAL_DEFAULT_POSE, ANYMAL_JOINTS};
use rwm_actors::{LoadOptions, RobotModel};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let kd: f32 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(5.0);
    let dt: f32 = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(0.005);
    let urdf = include_str!("../robots/anymal.urdf");
    let model = RobotModel::from_str(urdf, "builtin:anymal", Path::new("."), LoadOptions::default())?;
    let names: Vec<String> = ANYMAL_JOINTS.iter().map(|s| s.to_string()).collect();
    // A tiny ground under the (fixed) base, away from the legs.
    let config = SimConfig { physics_dt: dt, ground_half_extents: [0.01, 0.01, 0.01], ..SimConfig::default() };
    let armature: f32 = std::env::args().nth(3).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    let mut world = SimWorld::new(&model, &names, &[], &config)?;
    world.set_joint_armature(&[armature; 12]);
    let mut q: Vec<f32> = ANYMAL_DEFAULT_POSE.to_vec();
    q[2] += 0.05;
    world.set_joint_state(&q, &[0.0; 12]);
    let pd = PdActuator { kp: 80.0, kd, effort: 80.0, wrap_error: false };
    let mut qd = [0.0; 12];
    let mut tau = [0.0; 12];
    for step in 0..(0.3 / dt) as usize {
        world.joint_state(&mut q, &mut qd);
        for j in 0..12 {
            tau[j] = pd.effort(ANYMAL_DEFAULT_POSE[j], q[j], qd[j]);
        }
        if step < 12 || step % 10 == 0 {
            println!(
                "substep {step:>3}: LF_KFE q-q0 {:+.5} qdot {:+9.4} tau {:+7.2}   LF_HFE qdot {:+8.4}",
                q[2] - ANYMAL_DEFAULT_POSE[2],
                qd[2],
                tau[2],
                qd[1]
            );
        }
        world.set_joint_efforts(&tau);
        world.step();
    }
    Ok(())
}
