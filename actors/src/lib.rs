//! `rwm-actors`: simulated robots for the Robotic World Model system, as a pure core (no
//! networking): the zenoh actor process is a thin shell around a [`Robot`].
//!
//! Data flow: URDF ([`urdf`]) -> one rapier world per environment with PD actuators
//! ([`sim`]) -> a [`task::SimTask`] measures o_t and c_t and a [`Task`] rewards each
//! transition -> [`VecEnv`] steps N environments and writes [`StepBatch`] rows, the
//! simulated implementation of [`Robot`]. Before a policy exists, the task's
//! [`DataPolicy`] makes the actions. An imaginer builds the same [`Task`] by name ([`task_by_name`]) to reward
//! predicted transitions.
//!
//! - [`error`] — error types.
//! - [`urdf`] — loading URDF robots, `urdf_digest`.
//! - [`sim`] — physics world and PD actuators.
//! - [`task`] — the `Task` trait, layouts, `pendulum_swingup`, `cartpole_swingup`, `anymal_velocity`, `g1_velocity`, `arm_reach`.
//! - [`step_batch`] — columnar transitions.
//! - [`robot`] — the `Robot` trait (simulated or real).
//! - [`vec_env`] — `VecEnv`.
//! - [`wire`] — a robot's spec as a protocol message.
//! - [`exploration`] — smooth random actions.
//! - [`scripted_gait`] — a scripted trot, the legged robots' data-collection policy.
//! - [`reach_exploration`] — random joint-space commands, the arm's data-collection policy.
//! - [`balance_exploration`] — swaying around the default pose with balance reflexes, the
//!   humanoid's data-collection policy.
//! - [`data_policy`] — `DataPolicy`: each task's data-collection policy by task name.

#![cfg_attr(test, allow(clippy::unwrap_used))]

pub mod balance_exploration;
pub mod data_policy;
pub mod error;
pub mod exploration;
pub mod reach_exploration;
pub mod robot;
pub mod scripted_gait;
pub mod sim;
pub mod step_batch;
pub mod task;
pub mod urdf;
pub mod vec_env;
pub mod wire;

use std::path::Path;

pub use balance_exploration::{BalanceConfig, BalanceExploration};
pub use data_policy::DataPolicy;
pub use error::{ActorError, RobotError, UrdfError};
pub use exploration::{Exploration, ExplorationConfig};
pub use reach_exploration::{ReachExploration, ReachExplorationConfig};
pub use robot::{Robot, RobotInfo};
pub use scripted_gait::{GaitConfig, ScriptedGait};
pub use step_batch::{StepBatch, Transition};
pub use task::{Field, Layout, RewardOutput, RewardState, RewardTerm, SimTask, Task, TaskLayouts};
pub use urdf::{urdf_digest, LoadOptions, RobotModel};
pub use vec_env::VecEnv;
pub use wire::spec_of;

/// A robot shipped with the crate: its name, URDF text and the task it is made for.
#[derive(Debug, Clone, Copy)]
pub struct BuiltinRobot {
    /// Robot name, as given to [`robot_by_name`].
    pub name: &'static str,
    /// URDF text.
    pub urdf: &'static str,
    /// Task used when none is named.
    pub default_task: &'static str,
}

/// The robots shipped with the crate.
pub const BUILTIN_ROBOTS: [BuiltinRobot; 5] = [
    BuiltinRobot { name: "pendulum", urdf: include_str!("../robots/pendulum.urdf"), default_task: "pendulum_swingup" },
    BuiltinRobot { name: "cartpole", urdf: include_str!("../robots/cartpole.urdf"), default_task: "cartpole_swingup" },
    BuiltinRobot { name: "anymal", urdf: include_str!("../robots/anymal.urdf"), default_task: "anymal_velocity" },
    BuiltinRobot { name: "g1", urdf: include_str!("../robots/g1.urdf"), default_task: "g1_velocity" },
    BuiltinRobot { name: "arm7", urdf: include_str!("../robots/arm7.urdf"), default_task: "arm_reach" },
];

/// Names of the tasks [`task_by_name`] knows.
pub const TASKS: [&str; 5] = ["pendulum_swingup", "cartpole_swingup", "anymal_velocity", "g1_velocity", "arm_reach"];

/// The task called `name` with its default settings, as a simulator task.
pub fn sim_task_by_name(name: &str) -> Result<Box<dyn SimTask>, ActorError> {
    match name {
        "pendulum_swingup" => Ok(Box::new(task::PendulumSwingup::default())),
        "cartpole_swingup" => Ok(Box::new(task::CartpoleSwingup::default())),
        "anymal_velocity" => Ok(Box::new(task::AnymalVelocity::default())),
        "g1_velocity" => Ok(Box::new(task::G1Velocity::default())),
        "arm_reach" => Ok(Box::new(task::ArmReach::default())),
        _ => Err(ActorError::UnknownTask { name: name.to_string(), known: TASKS.to_vec() }),
    }
}

/// The task called `name` with its default settings (what an imaginer uses to reward
/// predicted transitions exactly as the simulator does).
pub fn task_by_name(name: &str) -> Result<Box<dyn Task>, ActorError> {
    match name {
        "pendulum_swingup" => Ok(Box::new(task::PendulumSwingup::default())),
        "cartpole_swingup" => Ok(Box::new(task::CartpoleSwingup::default())),
        "anymal_velocity" => Ok(Box::new(task::AnymalVelocity::default())),
        "g1_velocity" => Ok(Box::new(task::G1Velocity::default())),
        "arm_reach" => Ok(Box::new(task::ArmReach::default())),
        _ => Err(ActorError::UnknownTask { name: name.to_string(), known: TASKS.to_vec() }),
    }
}

/// The robot model called `name_or_path`: a built-in robot name, or a path to a `.urdf`
/// file. Returns the model and, for a built-in robot, its default task.
pub fn robot_model_by_name(name_or_path: &str) -> Result<(RobotModel, Option<&'static str>), ActorError> {
    if let Some(builtin) = BUILTIN_ROBOTS.iter().find(|r| r.name == name_or_path) {
        let model = RobotModel::from_str(
            builtin.urdf,
            &format!("builtin:{}", builtin.name),
            Path::new("."),
            LoadOptions::default(),
        )?;
        return Ok((model, Some(builtin.default_task)));
    }
    let path = Path::new(name_or_path);
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("urdf")) {
        return Ok((RobotModel::from_file(path, LoadOptions::default())?, None));
    }
    Err(ActorError::UnknownRobot {
        name: name_or_path.to_string(),
        known: BUILTIN_ROBOTS.iter().map(|r| r.name).collect(),
    })
}

/// `num_envs` simulated copies of a robot running a task, seeded by `seed`.
///
/// `name_or_path` is a built-in robot (`pendulum`, `cartpole`, `anymal`, `g1`, `arm7`) or a path to a `.urdf`
/// file; `task` names the task (default for a built-in robot: the task it is made for; a
/// URDF path needs one, and its joint names must match the task's).
pub fn robot_by_name(name_or_path: &str, task: Option<&str>, num_envs: usize, seed: u64) -> Result<VecEnv, ActorError> {
    let (model, default_task) = robot_model_by_name(name_or_path)?;
    let task_name = match (task, default_task) {
        (Some(t), _) | (None, Some(t)) => t,
        (None, None) => return Err(ActorError::TaskRequired { path: name_or_path.to_string(), known: TASKS.to_vec() }),
    };
    VecEnv::new(&model, sim_task_by_name(task_name)?, num_envs, seed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_robot_runs_its_task() {
        for builtin in BUILTIN_ROBOTS {
            let env = robot_by_name(builtin.name, None, 2, 0).unwrap();
            assert_eq!(env.info().task, builtin.default_task);
            assert_eq!(env.info().urdf_digest, urdf_digest(builtin.urdf));
            assert_eq!(env.policy_observations().len(), 2 * env.info().layouts.policy_observation.dim);
        }
    }

    #[test]
    fn task_by_name_matches_the_simulator_task() {
        for name in TASKS {
            assert_eq!(task_by_name(name).unwrap().layouts(), sim_task_by_name(name).unwrap().layouts());
        }
        let err = task_by_name("walk").err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("walk") && err.contains("pendulum_swingup"), "{err}");
    }

    #[test]
    fn urdf_path_needs_a_task_and_unknown_names_are_listed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.urdf");
        std::fs::write(&path, BUILTIN_ROBOTS[0].urdf).unwrap();
        let path = path.to_string_lossy().to_string();
        let err = robot_by_name(&path, None, 1, 0).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("a task must be named"), "{err}");
        let env = robot_by_name(&path, Some("pendulum_swingup"), 1, 0).unwrap();
        assert_eq!(env.info().robot, "pendulum");
        let err = robot_by_name("robot_dog", None, 1, 0).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("robot_dog") && err.contains("cartpole"), "{err}");
        // The pendulum URDF has no `slider` joint: the error names it and lists `hinge`.
        let err = robot_by_name(&path, Some("cartpole_swingup"), 1, 0).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("\"slider\"") && err.contains("[\"hinge\"]"), "{err}");
    }

    #[test]
    fn a_user_urdf_missing_task_joints_and_links_names_them_all() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dog.urdf");
        let anymal = BUILTIN_ROBOTS.iter().find(|r| r.name == "anymal").unwrap().urdf;
        let urdf = anymal.replace("\"LF_KFE\"", "\"lf_knee\"").replace("\"RH_THIGH\"", "\"rh_upper_leg\"");
        std::fs::write(&path, urdf).unwrap();
        let path = path.to_string_lossy().to_string();
        let err = robot_by_name(&path, Some("anymal_velocity"), 1, 0).err().map(|e| e.to_string()).unwrap_or_default();
        for name in ["anymal_velocity", "[\"LF_KFE\"]", "[\"RH_THIGH\"]", "lf_knee", "rh_upper_leg"] {
            assert!(err.contains(name), "{name} not in: {err}");
        }
        // The same file with the task's names runs.
        std::fs::write(&path, anymal).unwrap();
        assert_eq!(robot_by_name(&path, Some("anymal_velocity"), 1, 0).unwrap().info().task, "anymal_velocity");
    }
}
