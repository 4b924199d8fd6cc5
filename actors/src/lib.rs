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
//! - [`shift`] — `RobotShift`: a robot with other physics, the stand-in for a real one.

#![cfg_attr(test, allow(clippy::unwrap_used))]

pub(crate) mod balance_exploration;
pub(crate) mod binding;
pub mod check;
pub(crate) mod data_policy;
pub(crate) mod error;
pub(crate) mod exploration;
pub(crate) mod reach_exploration;
pub(crate) mod robot;
pub(crate) mod scripted_gait;
pub(crate) mod shift;
pub mod sim;
pub mod step_batch;
pub mod task;
pub mod urdf;
pub mod vec_env;
pub(crate) mod wire;

use std::path::Path;

pub use balance_exploration::{BalanceConfig, BalanceExploration};
pub use binding::RobotBinding;
pub use data_policy::DataPolicy;
pub use error::{ActorError, RobotError};
pub use exploration::{Exploration, ExplorationConfig};
pub use robot::{Robot, RobotInfo};
pub use scripted_gait::{GaitConfig, ScriptedGait};
pub use shift::RobotShift;
pub use sim::{Engine, MujocoSetup};
pub use step_batch::{StepBatch, Transition};
pub use task::{RewardState, SimTask, Task};
pub use urdf::{LoadOptions, RobotModel};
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
pub const TASKS: [&str; 8] = [
    "pendulum_swingup",
    "cartpole_swingup",
    "anymal_velocity",
    "g1_velocity",
    "g1_velocity_table_s6",
    "g1_velocity_gait",
    "g1_velocity_stride",
    "arm_reach",
];

/// The task called `name` with its default settings, as a simulator task.
pub(crate) fn sim_task_by_name(name: &str) -> Result<Box<dyn SimTask>, ActorError> {
    match name {
        "pendulum_swingup" => Ok(Box::new(task::PendulumSwingup::default())),
        "cartpole_swingup" => Ok(Box::new(task::CartpoleSwingup::default())),
        "anymal_velocity" => Ok(Box::new(task::AnymalVelocity::default())),
        "arm_reach" => Ok(Box::new(task::ArmReach::default())),
        g1 => match task::G1Config::for_task(g1) {
            Some(config) => Ok(Box::new(task::G1Velocity::new(config))),
            None => Err(ActorError::UnknownTask { name: name.to_string(), known: TASKS.to_vec() }),
        },
    }
}

/// The simulator task a binding names, with the binding's names and numbers. Tasks that
/// take a binding: `anymal_velocity` (any 12-joint quadruped), `g1_velocity` (29-joint
/// humanoids in the G1's joint order), `arm_reach` (any serial arm of 6 or more joints),
/// `pendulum_swingup`.
pub(crate) fn sim_task_with_binding(binding: &RobotBinding) -> Result<Box<dyn SimTask>, ActorError> {
    match binding.task.as_str() {
        "anymal_velocity" => Ok(Box::new(task::AnymalVelocity::new(task::anymal::AnymalConfig::default().with_binding(binding)?))),
        "pendulum_swingup" => {
            Ok(Box::new(task::PendulumSwingup::new(task::pendulum::PendulumConfig::default().with_binding(binding)?)))
        }
        "arm_reach" => Ok(Box::new(task::ArmReach::new(task::ArmReachConfig::default().with_binding(binding)?))),
        g1 if task::G1Config::for_task(g1).is_some() => {
            let config = task::G1Config::for_task(g1).unwrap_or_default().with_binding(binding)?;
            Ok(Box::new(task::G1Velocity::new(config)))
        }
        other if TASKS.contains(&other) => Err(binding.error(
            "task",
            format!("{other} does not take a binding yet (anymal_velocity, g1_velocity, arm_reach and pendulum_swingup do); name the robot's parts as the built-in robot's"),
        )),
        other => Err(ActorError::UnknownTask { name: other.to_string(), known: TASKS.to_vec() }),
    }
}

/// The task of a spec, sized by it (what an imaginer rewards predicted transitions with):
/// [`task_by_name`], except that `arm_reach` takes its joint count from the action width,
/// so an arm bound with 6 or 8 joints is rewarded with its own layout.
pub fn task_for_spec(spec: &rwm_protocol::RobotSpec) -> Result<Box<dyn Task>, ActorError> {
    if spec.task == "arm_reach" && spec.act_dim() != task::arm_reach::ARM_NUM_JOINTS {
        let n = spec.act_dim();
        if n < 6 {
            return Err(ActorError::Config(format!(
                "an arm_reach spec with {n} actions: the task needs 6 or more joints"
            )));
        }
        let config = task::ArmReachConfig {
            joints: (0..n).map(|j| format!("joint{j}")).collect(),
            default_pose: vec![0.0; n],
            ..task::ArmReachConfig::default()
        };
        return Ok(Box::new(task::ArmReach::new(config)));
    }
    task_by_name(&spec.task)
}

/// The task called `name` with its default settings (what an imaginer uses to reward
/// predicted transitions exactly as the simulator does).
pub fn task_by_name(name: &str) -> Result<Box<dyn Task>, ActorError> {
    match name {
        "pendulum_swingup" => Ok(Box::new(task::PendulumSwingup::default())),
        "cartpole_swingup" => Ok(Box::new(task::CartpoleSwingup::default())),
        "anymal_velocity" => Ok(Box::new(task::AnymalVelocity::default())),
        "arm_reach" => Ok(Box::new(task::ArmReach::default())),
        g1 => match task::G1Config::for_task(g1) {
            Some(config) => Ok(Box::new(task::G1Velocity::new(config))),
            None => Err(ActorError::UnknownTask { name: name.to_string(), known: TASKS.to_vec() }),
        },
    }
}

/// The robot model called `name_or_path`: a built-in robot name, or a path to a `.urdf`
/// file (meshes resolved with `options`). Returns the model and, for a built-in robot, its
/// default task.
pub(crate) fn robot_model_by_name(
    name_or_path: &str,
    options: LoadOptions,
) -> Result<(RobotModel, Option<&'static str>), ActorError> {
    if let Some(builtin) = BUILTIN_ROBOTS.iter().find(|r| r.name == name_or_path) {
        let model = RobotModel::from_str(builtin.urdf, &format!("builtin:{}", builtin.name), Path::new("."), options)?;
        return Ok((model, Some(builtin.default_task)));
    }
    let path = Path::new(name_or_path);
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("urdf")) {
        return Ok((RobotModel::from_file(path, options)?, None));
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
/// URDF path needs one, and its joint names must match the task's, or see
/// [`robot_with_binding`]).
pub fn robot_by_name(name_or_path: &str, task: Option<&str>, num_envs: usize, seed: u64) -> Result<VecEnv, ActorError> {
    robot_with_binding(name_or_path, task, None, num_envs, seed)
}

/// [`robot_by_name`] with the task's roles bound to the robot's own names by `binding`
/// (its `task` is the task; `task`, when given too, must be the same).
pub fn robot_with_binding(
    name_or_path: &str,
    task: Option<&str>,
    binding: Option<&RobotBinding>,
    num_envs: usize,
    seed: u64,
) -> Result<VecEnv, ActorError> {
    robot_with_engine(name_or_path, task, binding, num_envs, seed, &Engine::Rapier)
}

/// [`robot_with_binding`] on the physics engine `engine` (rapier, or MuJoCo for a
/// sim-to-sim check of a trained policy).
pub fn robot_with_engine(
    name_or_path: &str,
    task: Option<&str>,
    binding: Option<&RobotBinding>,
    num_envs: usize,
    seed: u64,
    engine: &Engine,
) -> Result<VecEnv, ActorError> {
    let options = RobotBinding::load_options(binding);
    let (model, default_task) = robot_model_by_name(name_or_path, options)?;
    if let Some(b) = binding {
        if let Some(t) = task.filter(|t| *t != b.task) {
            return Err(b.error("task", format!("binds {:?}, but the task asked for is {t:?}", b.task)));
        }
        return VecEnv::with_engine(&model, sim_task_with_binding(b)?, num_envs, seed, engine);
    }
    let task_name = match (task, default_task) {
        (Some(t), _) | (None, Some(t)) => t,
        (None, None) => return Err(ActorError::TaskRequired { path: name_or_path.to_string(), known: TASKS.to_vec() }),
    };
    VecEnv::with_engine(&model, sim_task_by_name(task_name)?, num_envs, seed, engine)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::urdf::urdf_digest;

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

    /// The built-in quadruped's, arm's and humanoid's binding files spell out their tasks' defaults:
    /// with them, the robots step exactly as without.
    #[test]
    fn the_builtin_binding_files_are_the_task_defaults() {
        for (robot, act_dim) in [("anymal", 12), ("arm7", 7), ("g1", 29)] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("robots/bindings/{robot}.toml"));
            let binding = RobotBinding::load(&path).unwrap();
            let mut plain = robot_by_name(robot, None, 2, 5).unwrap();
            let mut bound = robot_with_binding(robot, None, Some(&binding), 2, 5).unwrap();
            let actions: Vec<f32> = (0..2 * act_dim).map(|i| ((i as f32) * 0.37).sin() * 0.5).collect();
            let (mut a, mut b) = (StepBatch::default(), StepBatch::default());
            for _ in 0..20 {
                plain.step(&actions, &mut a).unwrap();
                bound.step(&actions, &mut b).unwrap();
            }
            assert_eq!(a.next_obs, b.next_obs, "{robot}");
            assert_eq!(a.next_privileged, b.next_privileged, "{robot}");
            assert_eq!(spec_of(&plain, "x"), spec_of(&bound, "x"), "{robot}");
        }
    }

    /// An arm of 6 joints gets the reach layouts of 6 joints, in the simulator and in the
    /// task an imaginer builds from the spec.
    #[test]
    fn a_six_joint_arm_is_rewarded_with_its_own_layout() {
        let spec = rwm_protocol::RobotSpec {
            task: "arm_reach".into(),
            action: Some(rwm_protocol::VectorLayout::from_fields(&[("joint_pos_target", 6, "1")])),
            ..Default::default()
        };
        let task = task_for_spec(&spec).unwrap();
        assert_eq!(task.layouts(), &task::arm_reach::arm_reach_layouts(6));
        assert_eq!((task.layouts().observation.dim, task.layouts().policy_observation.dim), (27, 40));
        let mut state = task.new_reward_state();
        let obs = vec![0.0f32; 27];
        let out = task.reward(&mut state, &obs, &[0.5; 6], &obs, &[0.0; 3], &[0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]);
        assert!(out.reward.is_finite() && state.values == vec![0.5; 6], "{out:?}");
        let seven =
            rwm_protocol::RobotSpec { action: Some(rwm_protocol::VectorLayout::from_fields(&[("a", 7, "1")])), ..spec };
        assert_eq!(task_for_spec(&seven).unwrap().layouts(), task_by_name("arm_reach").unwrap().layouts());
    }

    /// A quadruped whose joints and links have other names runs the task through a binding,
    /// and a binding of the wrong length names its key.
    #[test]
    fn a_binding_maps_the_task_onto_other_names() {
        let dir = tempfile::tempdir().unwrap();
        let anymal = BUILTIN_ROBOTS.iter().find(|r| r.name == "anymal").unwrap().urdf;
        let renamed = anymal.replace("\"LF_KFE\"", "\"lf_knee\"").replace("\"LF_SHANK\"", "\"lf_lower_leg\"");
        let urdf = dir.path().join("dog.urdf");
        std::fs::write(&urdf, renamed).unwrap();
        let mut text =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/bindings/anymal.toml")).unwrap();
        text = text.replace("\"LF_KFE\"", "\"lf_knee\"").replace("\"LF_SHANK\"", "\"lf_lower_leg\"");
        let file = dir.path().join("dog.toml");
        std::fs::write(&file, &text).unwrap();
        let binding = RobotBinding::load(&file).unwrap();
        let path = urdf.to_string_lossy().to_string();
        assert!(robot_by_name(&path, Some("anymal_velocity"), 1, 0).is_err(), "the task's own names are missing");
        let env = robot_with_binding(&path, None, Some(&binding), 1, 0).unwrap();
        assert_eq!(env.info().task, "anymal_velocity");
        let check = check::check_standing(&path, None, Some(&binding), 1, 1.0).unwrap();
        assert!(check.warnings.is_empty() && check.foot_contact[0] > 0.9, "{check:?}");

        std::fs::write(&file, text.replace("default_pose = [0.0, 0.4,", "default_pose = [0.4,")).unwrap();
        let err =
            robot_with_binding(&path, None, Some(&RobotBinding::load(&file).unwrap()), 1, 0).err().unwrap().to_string();
        assert!(err.contains("dog.toml") && err.contains("default_pose") && err.contains("needs 12"), "{err}");
        std::fs::write(&file, format!("{text}\nfeet_links = []\n")).unwrap();
        let err = RobotBinding::load(&file).err().unwrap().to_string();
        assert!(err.contains("feet_links"), "an unknown key is named: {err}");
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
