//! The check before a quadruped runs a task: does the bound robot stand at zero action,
//! do its feet report ground contact, are the bound contact links real colliders, and how
//! fast does it step. `rwm check-robot` prints it; the table of published robots in docs/results.md
//! comes from it.
use std::time::Instant;

use serde::Serialize;

use crate::binding::RobotBinding;
use crate::error::ActorError;
use crate::task::anymal::{privileged, AnymalConfig, AnymalVelocity};
use crate::task::g1::{privileged as g1_privileged, G1Config, G1Velocity};
use crate::task::SimTask;
use crate::{robot_model_by_name, Robot, StepBatch, VecEnv};

/// A foot that touches the ground less than this share of the standing time is named.
const MIN_FOOT_CONTACT: f64 = 0.5;

/// How the task reports that a foot is down.
#[derive(Debug, Clone, Copy)]
enum Contact {
    /// A 0/1 contact flag per foot (the quadruped's privileged foot contacts).
    Flags,
    /// The sole's height below this (m) (the humanoid's privileged foot heights).
    SoleBelow(f32),
}

/// The built-in robot's own task, `None` for a URDF path.
fn default_task_of(name_or_path: &str) -> Option<&'static str> {
    crate::BUILTIN_ROBOTS.iter().find(|r| r.name == name_or_path).map(|r| r.default_task)
}

/// What [`check_standing`] measured.
#[derive(Debug, Clone, Serialize)]
pub struct StandingCheck {
    /// The URDF's robot name.
    pub robot: String,
    /// The task.
    pub task: String,
    /// Robots simulated side by side.
    pub envs: usize,
    /// Seconds of robot time each stood.
    pub seconds: f64,
    /// Robots whose episode terminated (base contact or tilt) within `seconds`.
    pub falls: usize,
    /// Share of the control steps each foot (in the binding's order) touched the ground.
    pub foot_contact: Vec<f64>,
    /// Share of the control steps each undesired-contact link touched the ground.
    pub(crate) undesired_contact: Vec<f64>,
    /// Environment control steps per second of wall time (one thread).
    pub steps_per_second: f64,
    /// What looks wrong, one sentence each (empty: nothing).
    pub warnings: Vec<String>,
}

/// Builds the legged task with the binding (or the built-in robot's roles; `g1` and a URDF
/// bound to nothing but `g1_velocity`'s own names stand too), domain randomization off,
/// and stands `envs` copies at zero action for `seconds`.
pub fn check_standing(
    name_or_path: &str,
    task: Option<&str>,
    binding: Option<&RobotBinding>,
    envs: usize,
    seconds: f64,
) -> Result<StandingCheck, ActorError> {
    let task = match (binding, task, default_task_of(name_or_path)) {
        (Some(b), Some(t), _) if t != b.task => {
            return Err(b.error("task", format!("binds {:?}, but the task asked for is {t:?}", b.task)))
        }
        (Some(b), _, _) => b.task.clone(),
        (None, Some(t), _) | (None, None, Some(t)) => t.to_owned(),
        (None, None, None) => "anymal_velocity".to_owned(),
    };
    let options = RobotBinding::load_options(binding);
    let (model, _) = robot_model_by_name(name_or_path, options)?;
    let mut warnings = Vec::new();
    let (sim_task, feet, thighs, contact): (Box<dyn SimTask>, Vec<String>, Vec<String>, Contact) = match task.as_str() {
        "anymal_velocity" => {
            let mut config = AnymalConfig::default();
            if let Some(b) = binding {
                config = config.with_binding(b)?;
            }
            config.randomize = false;
            let (feet, thighs) = (config.foot_links.clone(), config.thigh_links.clone());
            (Box::new(AnymalVelocity::new(config)), feet, thighs, Contact::Flags)
        }
        g1 if G1Config::for_task(g1).is_some() => {
            let mut config = G1Config::for_task(g1).unwrap_or_default();
            if let Some(b) = binding {
                config = config.with_binding(b)?;
            }
            config.randomize = false;
            let down = config.foot_down_height;
            let feet = config.feet.clone();
            (Box::new(G1Velocity::new(config)), feet, Vec::new(), Contact::SoleBelow(down))
        }
        other => {
            return Err(ActorError::Config(format!(
                "the standing check is for legged robots (anymal_velocity, g1_velocity); {other} has no feet to check"
            )))
        }
    };
    for link in feet.iter().chain(&thighs) {
        let index = model.body_index(link)?;
        if model.rapier.links[index].colliders.is_empty() {
            warnings.push(format!("contact link {link:?} has no collider, so it never reports contact"));
        }
    }
    let mut env = VecEnv::new(&model, sim_task, envs, 0)?;
    env.set_threads(1);
    let act_dim = env.info().layouts.action.dim;
    let steps = (seconds / env.info().dt).round() as usize;
    let actions = vec![0.0f32; envs * act_dim];
    let mut batch = StepBatch::default();
    let (mut foot, mut thigh) = (vec![0usize; feet.len()], vec![0usize; thighs.len()]);
    let mut fallen = vec![false; envs];
    let priv_dim = env.info().layouts.privileged.dim;
    let started = Instant::now();
    for _ in 0..steps {
        batch.clear();
        env.step(&actions, &mut batch).map_err(|e| ActorError::Config(e.to_string()))?;
        for ((c, fell), done) in batch.next_privileged.chunks(priv_dim).zip(&mut fallen).zip(&batch.terminated) {
            for (i, n) in foot.iter_mut().enumerate() {
                *n += match contact {
                    Contact::Flags => c[privileged::FOOT_CONTACT.start + i] > 0.5,
                    Contact::SoleBelow(h) => c[g1_privileged::FOOT_HEIGHT.start + i] < h,
                } as usize;
            }
            for (i, n) in thigh.iter_mut().enumerate() {
                *n += (c[privileged::THIGH_CONTACT.start + i] > 0.5) as usize;
            }
            *fell |= *done;
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let share = |n: &usize| *n as f64 / (steps * envs).max(1) as f64;
    let foot_contact: Vec<f64> = foot.iter().map(share).collect();
    let undesired_contact: Vec<f64> = thigh.iter().map(share).collect();
    for (name, s) in feet.iter().zip(&foot_contact) {
        if *s < MIN_FOOT_CONTACT {
            warnings.push(format!(
                "foot {name:?} touched the ground in {:.0} % of the steps standing at the default pose: is it the link that touches the ground?",
                100.0 * s
            ));
        }
    }
    for (name, s) in thighs.iter().zip(&undesired_contact) {
        if *s > 0.0 {
            warnings.push(format!(
                "undesired-contact link {name:?} touched the ground while standing ({:.0} %)",
                100.0 * s
            ));
        }
    }
    let falls = fallen.iter().filter(|f| **f).count();
    if falls > 0 {
        warnings.push(format!(
            "{falls} of {envs} robots fell within {seconds} s at zero action: check default_pose, kp, kd"
        ));
    }
    Ok(StandingCheck {
        robot: env.info().robot.clone(),
        task: env.info().task.clone(),
        envs,
        seconds,
        falls,
        foot_contact,
        undesired_contact,
        steps_per_second: (steps * envs) as f64 / wall.max(1e-9),
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_builtin_quadruped_stands_on_its_four_feet() {
        let c = check_standing("anymal", None, None, 2, 2.0).unwrap();
        assert_eq!(c.falls, 0, "{c:?}");
        assert!(c.foot_contact.iter().all(|s| *s > 0.9), "{c:?}");
        assert!(c.warnings.is_empty(), "{c:?}");
    }

    /// A binding that calls the thighs feet: they never touch, and the check says so by name.
    #[test]
    fn feet_that_never_touch_are_named() {
        let binding = RobotBinding {
            task: "anymal_velocity".into(),
            feet: Some(["LF", "RF", "LH", "RH"].iter().map(|l| format!("{l}_THIGH")).collect()),
            ..Default::default()
        };
        let c = check_standing("anymal", None, Some(&binding), 1, 1.0).unwrap();
        assert!(
            c.warnings.iter().any(|w| w.contains("\"LF_THIGH\"") && w.contains("touched the ground in 0 %")),
            "{c:?}"
        );
    }
}

/// A joint that drifts further than this from q0 holding still is named (rad).
const MAX_HOLD_DEVIATION: f64 = 0.15;

/// What [`check_holding`] measured: a fixed-base arm at zero action.
#[derive(Debug, Clone, Serialize)]
pub struct HoldingCheck {
    /// The URDF's robot name.
    pub robot: String,
    /// The task.
    pub task: String,
    /// Arms simulated side by side.
    pub(crate) envs: usize,
    /// Seconds of robot time each held.
    pub seconds: f64,
    /// Largest |q - q0| of any joint at the end (rad): the sag under gravity.
    pub max_joint_deviation: f64,
    /// The TCP's height above the base at the end (m).
    pub tcp_height: f64,
    /// The TCP frame's z axis at the end, in the base frame (the task's commands point it
    /// down: about (0, 0, -1)).
    pub(crate) tcp_axis_z: [f64; 3],
    /// Environment control steps per second of wall time (one thread).
    pub steps_per_second: f64,
    /// What looks wrong, one sentence each (empty: nothing).
    pub warnings: Vec<String>,
}

/// Builds `arm_reach` with the binding (or the built-in arm's roles), starts at q0 and
/// holds zero action for `seconds`.
pub fn check_holding(
    name_or_path: &str,
    binding: Option<&RobotBinding>,
    envs: usize,
    seconds: f64,
) -> Result<HoldingCheck, ActorError> {
    use crate::task::arm_reach::{ArmIndex, ArmReach, ArmReachConfig};
    let options = RobotBinding::load_options(binding);
    let (model, _) = robot_model_by_name(name_or_path, options)?;
    let mut config = ArmReachConfig::default();
    if let Some(b) = binding {
        config = config.with_binding(b)?;
    }
    config.reset_joint_offset = 0.0;
    let names = config.joints.clone();
    let ix = ArmIndex { n: names.len() };
    let mut env = VecEnv::new(&model, Box::new(ArmReach::new(config)), envs, 0)?;
    env.set_threads(1);
    let info = env.info().clone();
    let steps = (seconds / info.dt).round() as usize;
    let actions = vec![0.0f32; envs * info.layouts.action.dim];
    let mut batch = StepBatch::default();
    let started = Instant::now();
    for _ in 0..steps {
        batch.clear();
        env.step(&actions, &mut batch).map_err(|e| ActorError::Config(e.to_string()))?;
    }
    let wall = started.elapsed().as_secs_f64();
    let dim = info.layouts.observation.dim;
    let (mut worst, mut worst_joint, mut tcp_height, mut axis) = (0.0f64, 0usize, 0.0f64, [0.0f64; 3]);
    for o in batch.next_obs.chunks(dim) {
        for (j, q) in o[ix.joint_pos()].iter().enumerate() {
            if f64::from(q.abs()) > worst {
                (worst, worst_joint) = (f64::from(q.abs()), j);
            }
        }
        tcp_height += f64::from(o[ix.tcp_pos().start + 2]) / envs as f64;
        for (a, v) in axis.iter_mut().zip(&o[ix.tcp_axis_z()]) {
            *a += f64::from(*v) / envs as f64;
        }
    }
    let mut warnings = Vec::new();
    if !worst.is_finite() || worst > MAX_HOLD_DEVIATION {
        warnings.push(format!(
            "joint {:?} is {worst:.3} rad from its default pose after {seconds} s at zero action: check kp, kd and default_pose",
            names.get(worst_joint).cloned().unwrap_or_default()
        ));
    }
    if axis[2] > -0.5 {
        warnings.push(format!(
            "the tool's z axis is ({:.2}, {:.2}, {:.2}) at the default pose, not pointing down as the task's commands ask: check end_effector_rpy and default_pose",
            axis[0], axis[1], axis[2]
        ));
    }
    Ok(HoldingCheck {
        robot: info.robot.clone(),
        task: info.task.clone(),
        envs,
        seconds,
        max_joint_deviation: worst,
        tcp_height,
        tcp_axis_z: axis,
        steps_per_second: (steps * envs) as f64 / wall.max(1e-9),
        warnings,
    })
}
