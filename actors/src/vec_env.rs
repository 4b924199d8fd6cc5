//! [`VecEnv`]: N simulated environments of one robot and task, stepped together.
//!
//! Per control step (dt = 0.02 s) and environment:
//! 1. clip a_t to [-1, 1]; joint targets q* = default + scale * a_t; a floating base may
//!    get a push ([`SimTask::push`]);
//! 2. set each actuated joint's implicit PD drive to q* ([`SimWorld::set_joint_drive`]:
//!    rapier's joint motor, tau = PD(q*, q, qdot) clamped to the effort limit, solved with
//!    the contacts; passive joints: no effort); the task's physics substeps (e.g. 4 of
//!    5 ms); the applied tau, read back at the state the step ends in;
//! 3. measure o_{t+1}, c_{t+1} ([`SimTask::observe`], or [`SimTask::observe_body`] with
//!    the base state and contact forces for a floating base); r_t and the termination from
//!    [`crate::task::Task::reward`] (the same function an imaginer calls on predictions),
//!    or'd with [`SimTask::body_terminated`]; time-out when t + 1 reaches the episode length;
//! 4. append the row; if the episode ended, reset: episode physics
//!    ([`SimTask::episode_physics`]: friction, added base mass), random start
//!    ([`SimTask::reset_state`], and [`SimTask::reset_base`] lowered onto the ground), new
//!    command, zero last action, fresh reward state, step 0, episode + 1; otherwise a new
//!    command every [`SimTask::command_period_steps`].
//!
//! A shifted robot ([`VecEnv::set_shift`], [`RobotShift`]) scales the actuators' gains and
//! effort, the friction and base mass of each episode, and applies each action
//! `latency_steps` control steps late.
//!
//! Each environment has its own RNG seeded from (seed, env index), so the same seed gives
//! the same trajectories, whatever the number of threads.

use rand::rngs::StdRng;
use rand::SeedableRng;

use crate::error::{ActorError, RobotError};
use crate::robot::{Robot, RobotInfo};
use crate::shift::{RobotShift, NOMINAL_FRICTION};
use crate::sim::mujoco::{mujoco_worlds, DrivenJoint};
use crate::sim::{BaseState, Engine, LinkPose, LinkShape, Physics, WorldBinding};
use crate::sim::{PdActuator, SimConfig, SimWorld};
use crate::step_batch::{StepBatch, Transition};
use crate::task::{BodySensors, EpisodePhysics, RewardState, Sensors, SimTask};
use crate::urdf::RobotModel;

/// One actuated joint: which joint, its PD, and how an action element maps to its target.
#[derive(Debug, Clone, Copy)]
struct Actuation {
    joint: usize,
    /// Reflected rotor inertia (kg m^2 or kg).
    armature: f32,
    pd: PdActuator,
    default_position: f32,
    action_scale: f32,
}

/// What every environment shares while stepping.
#[derive(Clone, Copy)]
struct Shared<'a> {
    task: &'a dyn SimTask,
    actuation: &'a [Actuation],
    substeps: usize,
    episode_steps: u32,
    /// The command every episode gets instead of a sampled one (see
    /// [`VecEnv::set_fixed_command`]).
    fixed_command: Option<&'a [f32]>,
    /// See [`VecEnv::set_shift`].
    shift: &'a RobotShift,
}

impl<'a> Shared<'a> {
    fn new(
        task: &'a dyn SimTask,
        actuation: &'a [Actuation],
        info: &RobotInfo,
        fixed: Option<&'a [f32]>,
        shift: &'a RobotShift,
    ) -> Self {
        let episode_steps = u32::try_from(info.episode_steps).unwrap_or(u32::MAX);
        Self { task, actuation, substeps: info.substeps, episode_steps, fixed_command: fixed, shift }
    }

    /// A new command: the task's sample, replaced by the fixed command if there is one (the
    /// sample is still drawn, so the rest of the episode is the one it would have been).
    fn command(&self, rng: &mut StdRng) -> Vec<f32> {
        let sampled = self.task.sample_command(rng);
        self.fixed_command.map_or(sampled, <[f32]>::to_vec)
    }
}

/// The state and buffers of one environment.
struct Env {
    world: Box<dyn Physics>,
    rng: StdRng,
    episode: u64,
    step: u32,
    /// o_t. Shape: `[obs_dim]`.
    obs: Vec<f32>,
    command: Vec<f32>,
    last_action: Vec<f32>,
    /// The actions of a shifted robot's last `latency_steps` steps, oldest at `delay_head`
    /// (see [`RobotShift::latency_steps`]). Shape: `[latency_steps * act_dim]`.
    delayed: Vec<f32>,
    delay_head: usize,
    /// The delayed action applied this step. Shape: `[act_dim]`.
    applied: Vec<f32>,
    reward_state: RewardState,
    // Physics scratch, `[num_joints]` and `[num_points]`.
    q: Vec<f32>,
    qdot: Vec<f32>,
    effort: Vec<f32>,
    points: Vec<[f32; 3]>,
    point_velocities: Vec<[f32; 3]>,
    /// Shape: `[num_contact_links]`.
    contact_forces: Vec<f32>,
    base: BaseState,
    targets: Vec<f32>,
    /// c at a reset (not recorded). Shape: `[priv_dim]`.
    privileged: Vec<f32>,
    /// The transition of the last step (its o_t, a_t, command are `row_*`).
    row_obs: Vec<f32>,
    row_action: Vec<f32>,
    row_command: Vec<f32>,
    row_next_obs: Vec<f32>,
    row_next_privileged: Vec<f32>,
    row_reward: f32,
    row_step: u32,
    row_episode: u64,
    row_terminated: bool,
    row_truncated: bool,
}

/// SplitMix64: decorrelates the per-environment seeds.
fn mix_seed(seed: u64, env: u64) -> u64 {
    let mut z = seed ^ env.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Gap (m) between the ground and the lowest collider of a floating robot at an episode start.
const START_CLEARANCE: f32 = 0.005;

impl Env {
    /// Starts a new episode (does not touch the episode counter).
    fn reset(&mut self, shared: &Shared<'_>) {
        let task = shared.task;
        let drawn = task.episode_physics(&mut self.rng);
        if drawn.is_some() || shared.shift.shifts_contacts() {
            let physics = drawn.unwrap_or(EpisodePhysics { friction: NOMINAL_FRICTION, added_base_mass: 0.0 });
            self.world.set_friction(physics.friction * shared.shift.friction);
            self.world.set_added_base_mass(physics.added_base_mass + shared.shift.added_mass_kg);
        }
        task.reset_state(&mut self.rng, &mut self.q, &mut self.qdot);
        self.world.set_joint_state(&self.q, &self.qdot);
        if task.floating_base().is_some() {
            let base = task.reset_base(&mut self.rng);
            self.world.set_base_state(&base);
            self.world.place_above_ground(START_CLEARANCE);
        }
        self.effort.fill(0.0);
        self.world.set_joint_efforts(&self.effort);
        // c_0 is not part of any row; row_next_privileged keeps c_{t+1} of the ended episode.
        self.contact_forces.fill(0.0);
        let mut obs = std::mem::take(&mut self.obs);
        let mut privileged = std::mem::take(&mut self.privileged);
        self.measure(task, &mut obs, &mut privileged, None);
        (self.obs, self.privileged) = (obs, privileged);
        self.command = shared.command(&mut self.rng);
        self.last_action.fill(0.0);
        // Before its first action a delayed robot holds the default pose (action 0).
        self.delayed.fill(0.0);
        self.delay_head = 0;
        self.reward_state = task.new_reward_state();
        self.step = 0;
    }

    /// Reads the sensors into o and c; returns the body termination. `drives`: after a
    /// step, the torque each drive applied, from the state the step ended in (`None` at a
    /// reset or teleport, where the efforts are zero); with it, the contact forces of the
    /// last physics step are read too.
    fn measure(
        &mut self,
        task: &dyn SimTask,
        obs: &mut [f32],
        privileged: &mut [f32],
        drives: Option<&[Actuation]>,
    ) -> bool {
        self.world.joint_state(&mut self.q, &mut self.qdot);
        let contacts = drives.is_some();
        for (act, &target) in drives.unwrap_or_default().iter().zip(&self.targets) {
            let j = act.joint;
            self.effort[j] = act.pd.effort(target, self.q[j], self.qdot[j]);
        }
        self.world.point_positions(&mut self.points);
        // At a reset the episode starts (0 s); after a step it is step + 1 control steps old.
        let time_s = if contacts { (self.step + 1) as f32 * task.dt() as f32 } else { 0.0 };
        let sensors = Sensors { q: &self.q, qdot: &self.qdot, effort: &self.effort, points: &self.points, time_s };
        if task.floating_base().is_none() {
            task.observe(&sensors, obs, privileged);
            return false;
        }
        if contacts {
            self.world.contact_forces(&mut self.contact_forces);
        }
        self.world.point_velocities(&mut self.point_velocities);
        self.base = self.world.base_state().unwrap_or_default();
        let body = BodySensors {
            base: &self.base,
            contact_forces: &self.contact_forces,
            point_velocities: &self.point_velocities,
        };
        task.observe_body(&sensors, &body, obs, privileged);
        task.body_terminated(&body)
    }

    /// One control step with `action` (already checked finite), then a reset if it ended.
    fn step(&mut self, shared: &Shared<'_>, action: &[f32]) {
        let task = shared.task;
        self.row_obs.copy_from_slice(&self.obs);
        self.row_command.clone_from(&self.command);
        for (slot, &a) in self.row_action.iter_mut().zip(action) {
            *slot = a.clamp(-1.0, 1.0);
        }
        // Actuators are in action order: action element k drives actuator k. A delayed
        // robot acts on the action of `latency_steps` steps ago; the row keeps the one sent.
        let applied = if self.delayed.is_empty() {
            &self.row_action
        } else {
            let act_dim = self.row_action.len();
            let slot = self.delay_head * act_dim..(self.delay_head + 1) * act_dim;
            self.applied.copy_from_slice(&self.delayed[slot.clone()]);
            self.delayed[slot].copy_from_slice(&self.row_action);
            self.delay_head = (self.delay_head + 1) % (self.delayed.len() / act_dim.max(1));
            &self.applied
        };
        for ((target, act), &a) in self.targets.iter_mut().zip(shared.actuation).zip(applied) {
            *target = act.default_position + act.action_scale * a;
        }
        if let Some(dv) = task.push(&mut self.rng, self.step) {
            self.world.push_base(dv);
        }

        // Implicit PD: the targets hold over the control step, the physics solves the
        // drives, and the torque each applied is read back at the state the step ends in.
        for (act, &target) in shared.actuation.iter().zip(&self.targets) {
            self.world.set_joint_drive(act.joint, target, &act.pd);
        }
        self.world.advance(shared.substeps);

        let mut next_obs = std::mem::take(&mut self.row_next_obs);
        let mut next_privileged = std::mem::take(&mut self.row_next_privileged);
        let body_terminated = self.measure(task, &mut next_obs, &mut next_privileged, Some(shared.actuation));
        (self.row_next_obs, self.row_next_privileged) = (next_obs, next_privileged);
        let finite = self.row_next_obs.iter().chain(&self.row_next_privileged).all(|v| v.is_finite());
        if !finite {
            // A physics blow-up: end the episode and keep NaN out of the data.
            tracing::warn!(episode = self.episode, step = self.step, "non-finite state, resetting");
            self.row_next_obs.iter_mut().chain(self.row_next_privileged.iter_mut()).for_each(|v| {
                if !v.is_finite() {
                    *v = 0.0;
                }
            });
        }
        let reward = task.reward(
            &mut self.reward_state,
            &self.row_obs,
            &self.row_action,
            &self.row_next_obs,
            &self.row_next_privileged,
            &self.row_command,
        );
        self.row_reward = reward.reward;
        self.row_terminated = reward.terminated || body_terminated || !finite;
        self.row_truncated = !self.row_terminated && self.step + 1 >= shared.episode_steps;
        self.row_step = self.step;
        self.row_episode = self.episode;
        self.last_action.copy_from_slice(&self.row_action);

        if self.row_terminated || self.row_truncated {
            self.episode += 1;
            self.reset(shared);
        } else {
            self.obs.copy_from_slice(&self.row_next_obs);
            self.step += 1;
            if task.command_period_steps().is_some_and(|p| p > 0 && self.step % p == 0) {
                self.command = shared.command(&mut self.rng);
            }
        }
    }
}

/// Checks that `model` has every joint and link `task` needs, naming all that are missing
/// (a user URDF with a built-in task: the names must match the task's).
fn check_task_fits(model: &RobotModel, task: &dyn SimTask) -> Result<(), crate::error::UrdfError> {
    let missing_joints: Vec<String> =
        task.joints().iter().filter(|r| model.joint(&r.joint).is_err()).map(|r| r.joint.clone()).collect();
    let mut needed: Vec<&str> = task.tracked_points().iter().map(|p| p.link.as_str()).collect();
    if let Some(f) = task.floating_base() {
        needed.push(&f.base_link);
        needed.extend(f.contact_links.iter().map(String::as_str));
    }
    let mut missing_links: Vec<String> = Vec::new();
    for link in needed {
        if model.body_index(link).is_err() && !missing_links.iter().any(|l| l == link) {
            missing_links.push(link.to_string());
        }
    }
    if missing_joints.is_empty() && missing_links.is_empty() {
        return Ok(());
    }
    Err(crate::error::UrdfError::TaskMismatch {
        origin: model.origin.clone(),
        task: task.name().to_string(),
        missing_joints,
        missing_links,
        available: Box::new((model.movable_joints(), model.body_links.clone())),
    })
}

/// N simulated environments of one robot and task (the simulated [`Robot`]).
pub struct VecEnv {
    info: RobotInfo,
    task: Box<dyn SimTask>,
    actuation: Vec<Actuation>,
    envs: Vec<Env>,
    /// Shape: `[num_envs, pobs_dim]`.
    policy_obs: Vec<f32>,
    threads: usize,
    /// The worker threads of [`Robot::step`] when `threads` > 1: kept from step to step, so
    /// that a step does not spawn threads.
    pool: Option<rayon::ThreadPool>,
    /// The robot's links, in the order of [`VecEnv::link_poses`].
    link_names: Vec<String>,
    /// See [`VecEnv::set_fixed_command`].
    fixed_command: Option<Vec<f32>>,
    /// See [`VecEnv::set_shift`].
    shift: RobotShift,
    /// The actuators as the task gives them, which a shift scales.
    nominal_actuation: Vec<Actuation>,
    seed: u64,
    /// Whether the engine takes each step's PD gains (rapier) rather than its own, set when
    /// it was built (the MuJoCo bridge).
    gains_per_step: bool,
}

impl VecEnv {
    /// `num_envs` copies of `model` running `task`, seeded by `seed`, all reset.
    pub fn new(model: &RobotModel, task: Box<dyn SimTask>, num_envs: usize, seed: u64) -> Result<Self, ActorError> {
        Self::with_engine(model, task, num_envs, seed, &Engine::Rapier)
    }

    /// [`VecEnv::new`] on the physics engine `engine`.
    pub fn with_engine(
        model: &RobotModel,
        task: Box<dyn SimTask>,
        num_envs: usize,
        seed: u64,
        engine: &Engine,
    ) -> Result<Self, ActorError> {
        if num_envs == 0 {
            return Err(ActorError::Config("num_envs is 0; give at least 1 environment".into()));
        }
        let substeps = task.substeps();
        if substeps == 0 {
            return Err(ActorError::Config(format!("task {} has 0 physics substeps", task.name())));
        }
        check_task_fits(model, task.as_ref())?;
        let layouts = task.layouts().clone();
        let joint_names: Vec<String> = task.joints().iter().map(|r| r.joint.clone()).collect();
        let mut actuation = Vec::new();
        for (j, role) in task.joints().iter().enumerate() {
            let spec = model.joint(&role.joint)?;
            if let Some(act) = &role.actuator {
                let effort = act.effort_limit.map_or(spec.effort, f64::from);
                if effort.is_nan() || effort <= 0.0 {
                    return Err(crate::error::UrdfError::NoEffortLimit {
                        origin: model.origin.clone(),
                        joint: spec.name.clone(),
                        effort,
                    }
                    .into());
                }
                actuation.push(Actuation {
                    joint: j,
                    armature: act.armature,
                    pd: PdActuator { kp: act.kp, kd: act.kd, effort: effort as f32, wrap_error: act.wrap_error },
                    default_position: act.default_position,
                    action_scale: act.action_scale,
                });
            }
        }
        if actuation.len() != layouts.action.dim {
            return Err(ActorError::Config(format!(
                "task {} drives {} joints but its action has {} elements",
                task.name(),
                actuation.len(),
                layouts.action.dim
            )));
        }
        let config = SimConfig {
            physics_dt: (task.dt() / substeps as f64) as f32,
            solver: task.solver(),
            ..SimConfig::default()
        };
        let n_joints = joint_names.len();
        let n_points = task.tracked_points().len();
        let (obs_dim, act_dim, priv_dim) = (layouts.observation.dim, layouts.action.dim, layouts.privileged.dim);
        let floating = task.floating_base();
        let mut armature = vec![0.0; n_joints];
        for act in &actuation {
            armature[act.joint] = act.armature;
        }
        let binding = WorldBinding {
            joints: &joint_names,
            points: task.tracked_points(),
            floating_base: floating.map(|f| f.base_link.as_str()),
            contact_links: floating.map_or(&[], |f| f.contact_links.as_slice()),
        };
        let mut worlds: Vec<Box<dyn Physics>> = match engine {
            Engine::Rapier => {
                let mut worlds: Vec<Box<dyn Physics>> = Vec::with_capacity(num_envs);
                for _ in 0..num_envs {
                    worlds.push(Box::new(SimWorld::bind(model, &binding, &config)?));
                }
                worlds
            }
            Engine::Mujoco(setup) => {
                let driven: Vec<DrivenJoint> =
                    actuation.iter().map(|a| DrivenJoint { joint: a.joint, pd: a.pd, armature: a.armature }).collect();
                let worlds = mujoco_worlds(setup, model, &binding, &driven, &config, num_envs)?;
                worlds.into_iter().map(|w| Box::new(w) as Box<dyn Physics>).collect()
            }
        };
        let mut envs = Vec::with_capacity(num_envs);
        for (i, mut world) in worlds.drain(..).enumerate() {
            world.set_joint_armature(&armature);
            envs.push(Env {
                world,
                rng: StdRng::seed_from_u64(mix_seed(seed, i as u64)),
                episode: 0,
                step: 0,
                obs: vec![0.0; obs_dim],
                command: Vec::new(),
                last_action: vec![0.0; act_dim],
                delayed: Vec::new(),
                delay_head: 0,
                applied: vec![0.0; act_dim],
                reward_state: task.new_reward_state(),
                q: vec![0.0; n_joints],
                qdot: vec![0.0; n_joints],
                effort: vec![0.0; n_joints],
                points: vec![[0.0; 3]; n_points],
                point_velocities: vec![[0.0; 3]; n_points],
                contact_forces: vec![0.0; floating.map_or(0, |f| f.contact_links.len())],
                base: BaseState::default(),
                targets: vec![0.0; actuation.len()],
                privileged: vec![0.0; priv_dim],
                row_obs: vec![0.0; obs_dim],
                row_action: vec![0.0; act_dim],
                row_command: Vec::new(),
                row_next_obs: vec![0.0; obs_dim],
                row_next_privileged: vec![0.0; priv_dim],
                row_reward: 0.0,
                row_step: 0,
                row_episode: 0,
                row_terminated: false,
                row_truncated: false,
            });
        }
        let info = RobotInfo {
            robot: model.name.clone(),
            task: task.name().to_string(),
            urdf_digest: model.urdf_digest.clone(),
            dt: task.dt(),
            substeps,
            num_envs,
            episode_steps: task.episode_steps(),
            layouts,
        };
        let mut vec_env = Self {
            policy_obs: vec![0.0; num_envs * info.layouts.policy_observation.dim],
            info,
            task,
            actuation,
            envs,
            threads: 1,
            pool: None,
            link_names: model.body_links.clone(),
            fixed_command: None,
            shift: RobotShift::default(),
            nominal_actuation: Vec::new(),
            seed,
            gains_per_step: matches!(engine, Engine::Rapier),
        };
        vec_env.nominal_actuation.clone_from(&vec_env.actuation);
        let shared = Shared::new(vec_env.task.as_ref(), &vec_env.actuation, &vec_env.info, None, &vec_env.shift);
        for env in vec_env.envs.iter_mut() {
            env.reset(&shared);
        }
        if let Some((i, why)) = vec_env.engine_failure() {
            return Err(ActorError::Engine(format!("environment {i}: {why}")));
        }
        vec_env.update_policy_observations();
        Ok(vec_env)
    }

    /// Steps the environments on `threads` OS threads (default 1; 0: every core this process
    /// may use). Each environment is its own rapier world with its own RNG, so the results
    /// do not depend on it.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = match threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        let reuse = self.pool.as_ref().is_some_and(|p| p.current_num_threads() == self.threads);
        if !reuse {
            // A pool that cannot start (no threads left to this process) leaves stepping on
            // the calling thread, which gives the same results.
            self.pool = (self.threads > 1)
                .then(|| rayon::ThreadPoolBuilder::new().num_threads(self.threads).build())
                .and_then(|built| match built {
                    Ok(pool) => Some(pool),
                    Err(e) => {
                        tracing::warn!(threads = self.threads, "no worker threads ({e}); stepping on one thread");
                        None
                    }
                });
        }
    }

    /// The OS threads [`Robot::step`] uses.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The task.
    pub fn task(&self) -> &dyn SimTask {
        self.task.as_ref()
    }

    /// Teleports environment `env` to joint positions `q` and velocities `qdot` (in the
    /// task's joint order) without starting a new episode; for tests and demonstrations.
    #[cfg(test)]
    pub(crate) fn set_joint_state(&mut self, env: usize, q: &[f32], qdot: &[f32]) {
        let task = self.task.as_ref();
        if let Some(e) = self.envs.get_mut(env) {
            e.world.set_joint_state(q, qdot);
            e.effort.fill(0.0);
            let (mut obs, mut privileged) = (std::mem::take(&mut e.obs), std::mem::take(&mut e.privileged));
            e.measure(task, &mut obs, &mut privileged, None);
            (e.obs, e.privileged) = (obs, privileged);
        }
        self.update_policy_observations();
    }

    /// Gives every environment `command` from now on, now and at every resampling, instead
    /// of the task's random ones (`None`: random again from the next resampling); for
    /// watching a policy follow one command. Its length must be the task's command's.
    pub fn set_fixed_command(&mut self, command: Option<Vec<f32>>) -> Result<(), ActorError> {
        if let Some(c) = &command {
            let dim = self.info.layouts.command.dim;
            if c.len() != dim || c.iter().any(|v| !v.is_finite()) {
                return Err(ActorError::Config(format!(
                    "a command for task {} has {dim} finite values ({}), not {c:?}",
                    self.info.task,
                    self.info
                        .layouts
                        .command
                        .named()
                        .map(|(n, r)| format!("{n}[{}]", r.len()))
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
            for env in &mut self.envs {
                env.command.clone_from(c);
            }
        }
        self.fixed_command = command;
        self.update_policy_observations();
        Ok(())
    }

    /// Makes these the shifted robot `shift` (see [`RobotShift`]) and starts every
    /// environment again from its seed, so that the nominal and the shifted robot meet the
    /// same starts and commands.
    pub fn set_shift(&mut self, shift: RobotShift) -> Result<(), ActorError> {
        let shift = shift.checked()?;
        if !self.gains_per_step && (shift.motor_gain != 1.0 || shift.effort != 1.0) {
            return Err(ActorError::Config(format!(
                "the robot shift {shift} changes motor gains or effort, which the MuJoCo bridge fixes when it starts; shift them on rapier (the default engine)"
            )));
        }
        for (act, nominal) in self.actuation.iter_mut().zip(&self.nominal_actuation) {
            act.pd.kp = nominal.pd.kp * shift.motor_gain;
            act.pd.kd = nominal.pd.kd * shift.motor_gain;
            act.pd.effort = nominal.pd.effort * shift.effort;
        }
        self.shift = shift;
        let delayed = shift.latency_steps as usize * self.info.layouts.action.dim;
        let shared =
            Shared::new(self.task.as_ref(), &self.actuation, &self.info, self.fixed_command.as_deref(), &self.shift);
        for (i, env) in self.envs.iter_mut().enumerate() {
            env.rng = StdRng::seed_from_u64(mix_seed(self.seed, i as u64));
            env.episode = 0;
            env.delayed = vec![0.0; delayed];
            env.reset(&shared);
        }
        self.update_policy_observations();
        Ok(())
    }

    /// The shift these robots run with (nominal unless [`VecEnv::set_shift`] made them others).
    pub fn shift(&self) -> &RobotShift {
        &self.shift
    }

    /// The robot's links, in the order of [`VecEnv::link_poses`] and [`VecEnv::link_shapes`].
    pub fn link_names(&self) -> &[String] {
        &self.link_names
    }

    /// World pose of every link in environment `env` (empty for an environment that does
    /// not exist), for viewers.
    pub fn link_poses(&self, env: usize, out: &mut Vec<LinkPose>) {
        out.clear();
        if let Some(e) = self.envs.get(env) {
            e.world.link_poses(out);
        }
    }

    /// The collision shapes of every link, each in its link's frame (the same in every
    /// environment).
    pub fn link_shapes(&self) -> Vec<Vec<LinkShape>> {
        self.envs.first().map(|e| e.world.link_shapes()).unwrap_or_default()
    }

    /// The floating base's pose and velocity in environment `env` (`None` for a fixed root).
    pub fn base_state(&self, env: usize) -> Option<BaseState> {
        self.envs.get(env)?.world.base_state()
    }

    /// Total mass of the robot in environment `env` (kg), with any mass added this episode.
    pub fn robot_mass(&self, env: usize) -> Option<f32> {
        Some(self.envs.get(env)?.world.robot_mass())
    }

    /// Teleports the floating base of environment `env` to `base` without starting a new
    /// episode; for tests and demonstrations (no effect on a fixed root).
    #[cfg(test)]
    pub(crate) fn set_base_state(&mut self, env: usize, base: &BaseState) {
        let task = self.task.as_ref();
        if let Some(e) = self.envs.get_mut(env) {
            e.world.set_base_state(base);
            let (mut obs, mut privileged) = (std::mem::take(&mut e.obs), std::mem::take(&mut e.privileged));
            e.measure(task, &mut obs, &mut privileged, None);
            (e.obs, e.privileged) = (obs, privileged);
        }
        self.update_policy_observations();
    }

    /// The first environment whose engine stopped answering, and why.
    fn engine_failure(&self) -> Option<(usize, String)> {
        self.envs.iter().enumerate().find_map(|(i, e)| e.world.failure().map(|why| (i, why)))
    }

    fn update_policy_observations(&mut self) {
        let dim = self.info.layouts.policy_observation.dim;
        for (env, out) in self.envs.iter().zip(self.policy_obs.chunks_exact_mut(dim)) {
            self.task.policy_observation(&env.obs, &env.command, &env.last_action, out);
        }
    }
}

impl Robot for VecEnv {
    fn info(&self) -> &RobotInfo {
        &self.info
    }

    fn policy_observations(&self) -> &[f32] {
        &self.policy_obs
    }

    fn step(&mut self, actions: &[f32], out: &mut StepBatch) -> Result<(), RobotError> {
        let n = self.envs.len();
        let act_dim = self.info.layouts.action.dim;
        if actions.len() != n * act_dim {
            return Err(RobotError::ActionShape { got: actions.len(), expected: n * act_dim, num_envs: n, act_dim });
        }
        if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
            return Err(RobotError::NonFiniteAction { env: i / act_dim, index: i % act_dim, value: actions[i] });
        }
        let fresh = StepBatch::new(&self.info.layouts);
        if out.is_empty() {
            (out.obs_dim, out.act_dim, out.priv_dim, out.cmd_dim) =
                (fresh.obs_dim, fresh.act_dim, fresh.priv_dim, fresh.cmd_dim);
        } else if (out.obs_dim, out.act_dim, out.priv_dim, out.cmd_dim)
            != (fresh.obs_dim, fresh.act_dim, fresh.priv_dim, fresh.cmd_dim)
        {
            return Err(RobotError::Backend(format!(
                "the StepBatch holds rows of dims (obs {}, act {}, priv {}, cmd {}) but this robot makes ({}, {}, {}, {}); clear it or use StepBatch::new(info.layouts)",
                out.obs_dim, out.act_dim, out.priv_dim, out.cmd_dim, fresh.obs_dim, fresh.act_dim, fresh.priv_dim, fresh.cmd_dim
            )));
        }

        let shared =
            Shared::new(self.task.as_ref(), &self.actuation, &self.info, self.fixed_command.as_deref(), &self.shift);
        match &self.pool {
            Some(pool) if n > 1 => {
                use rayon::prelude::*;
                let per_thread = n.div_ceil(pool.current_num_threads());
                let shared = &shared;
                pool.install(|| {
                    self.envs.par_chunks_mut(per_thread).zip(actions.par_chunks(per_thread * act_dim)).for_each(
                        |(envs, actions)| {
                            for (env, action) in envs.iter_mut().zip(actions.chunks_exact(act_dim.max(1))) {
                                env.step(shared, action);
                            }
                        },
                    );
                });
            }
            _ => {
                for (env, action) in self.envs.iter_mut().zip(actions.chunks_exact(act_dim.max(1))) {
                    env.step(&shared, action);
                }
            }
        }

        if let Some((i, why)) = self.engine_failure() {
            return Err(RobotError::Backend(format!("environment {i}: {why}")));
        }
        for (i, env) in self.envs.iter().enumerate() {
            out.push(&Transition {
                env: i as u32,
                episode: env.row_episode,
                step: env.row_step,
                obs: &env.row_obs,
                action: &env.row_action,
                reward: env.row_reward,
                next_obs: &env.row_next_obs,
                next_privileged: &env.row_next_privileged,
                terminated: env.row_terminated,
                truncated: env.row_truncated,
                command: &env.row_command,
            });
        }
        self.update_policy_observations();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot_by_name;

    fn run(env: &mut VecEnv, actions: &[f32], steps: usize) -> StepBatch {
        let mut batch = StepBatch::new(&env.info().layouts);
        for _ in 0..steps {
            env.step(actions, &mut batch).unwrap();
        }
        batch
    }

    #[test]
    fn a_nominal_shift_changes_nothing_and_restarts_from_the_seed() {
        let mut a = robot_by_name("anymal", None, 3, 5).unwrap();
        let mut b = robot_by_name("anymal", None, 3, 5).unwrap();
        b.set_shift(RobotShift::default()).unwrap();
        let actions = vec![0.3; 3 * a.info().layouts.action.dim];
        assert!(run(&mut a, &actions, 20).next_obs == run(&mut b, &actions, 20).next_obs);
    }

    #[test]
    fn a_delayed_robot_acts_on_the_action_of_latency_steps_ago() {
        // With 2 steps of latency, actions a_0, a_1, ... move the robot as 0, 0, a_0, a_1, ...
        // move the nominal one; the rows keep the actions sent.
        let mut nominal = robot_by_name("pendulum", None, 1, 2).unwrap();
        let mut delayed = robot_by_name("pendulum", None, 1, 2).unwrap();
        delayed.set_shift(RobotShift { latency_steps: 2, ..RobotShift::default() }).unwrap();
        let sent: Vec<f32> = (0..30).map(|t| (t as f32 * 0.4).sin()).collect();
        let (mut n, mut d) = (StepBatch::new(&nominal.info().layouts), StepBatch::new(&delayed.info().layouts));
        for t in 0..sent.len() {
            nominal.step(&[if t < 2 { 0.0 } else { sent[t - 2] }], &mut n).unwrap();
            delayed.step(&[sent[t]], &mut d).unwrap();
        }
        assert!(n.next_obs == d.next_obs, "the delayed robot moves as the nominal one does 2 steps later");
        assert_eq!(d.action, sent);
        assert_ne!(n.action, d.action);
    }

    #[test]
    fn a_shifted_robot_is_heavier_weaker_and_moves_otherwise() {
        let mut nominal = robot_by_name("anymal", None, 2, 9).unwrap();
        let mut shifted = robot_by_name("anymal", None, 2, 9).unwrap();
        shifted.set_shift(RobotShift::REAL).unwrap();
        assert_eq!(shifted.shift(), &RobotShift::REAL);
        let (kp, effort) = (nominal.actuation[0].pd.kp, nominal.actuation[0].pd.effort);
        assert!((shifted.actuation[0].pd.kp - 0.85 * kp).abs() < 1e-4 * kp);
        assert!((shifted.actuation[0].pd.effort - 0.85 * effort).abs() < 1e-4 * effort);
        let actions = vec![0.2; 2 * nominal.info().layouts.action.dim];
        assert!(run(&mut nominal, &actions, 10).next_obs != run(&mut shifted, &actions, 10).next_obs);
        // rapier sets a body's mass at its first step.
        let extra = shifted.robot_mass(0).unwrap() - nominal.robot_mass(0).unwrap();
        assert!((extra - 3.0).abs() < 1e-3, "{extra} kg added");
        assert!(shifted.set_shift(RobotShift { motor_gain: -1.0, ..RobotShift::default() }).is_err());
    }

    #[test]
    fn a_fixed_command_holds_through_resamplings_and_resets() {
        let mut env = robot_by_name("anymal", None, 2, 3).unwrap();
        let cmd_dim = env.info().layouts.command.dim;
        let e = env.set_fixed_command(Some(vec![0.5; cmd_dim + 1])).unwrap_err();
        assert!(e.to_string().contains("command_lin_vel_xy[2]"), "the error names the fields: {e}");
        assert!(env.set_fixed_command(Some(vec![f32::NAN; cmd_dim])).is_err());
        let fixed = vec![0.7, -0.2, 0.3];
        env.set_fixed_command(Some(fixed.clone())).unwrap();
        let (act_dim, steps) = (env.info().layouts.action.dim, env.info().episode_steps + 5);
        let mut rows = StepBatch::new(&env.info().layouts);
        for _ in 0..steps {
            rows.clear();
            env.step(&vec![0.0; 2 * act_dim], &mut rows).unwrap();
            assert!(rows.command.chunks(cmd_dim).all(|c| c == fixed.as_slice()), "{:?}", rows.command);
        }
        assert!(env.envs.iter().all(|e| e.episode >= 1), "the episodes ended and restarted");
    }

    #[test]
    fn same_seed_same_batches_whatever_the_threads() {
        let mut a = robot_by_name("cartpole", None, 5, 42).unwrap();
        let mut b = robot_by_name("cartpole", None, 5, 42).unwrap();
        b.set_threads(2);
        let mut c = robot_by_name("cartpole", None, 5, 43).unwrap();
        let actions: Vec<f32> = (0..5).map(|i| 0.3 * i as f32 - 0.6).collect();
        let (ba, bb, bc) = (run(&mut a, &actions, 30), run(&mut b, &actions, 30), run(&mut c, &actions, 30));
        assert!(ba.is_consistent() && ba.len() == 150);
        assert_eq!(ba, bb);
        assert_ne!(ba.obs, bc.obs);
        assert_eq!(a.policy_observations(), b.policy_observations());
    }

    #[test]
    fn rows_chain_and_policy_observation_is_state_plus_last_action() {
        let mut env = robot_by_name("pendulum", None, 3, 1).unwrap();
        let actions = [0.5, -2.0, 0.0];
        let mut batch = StepBatch::new(&env.info().layouts);
        env.step(&actions, &mut batch).unwrap();
        env.step(&actions, &mut batch).unwrap();
        for e in 0..3 {
            let (first, second) = (batch.get(e).unwrap(), batch.get(3 + e).unwrap());
            assert_eq!(first.next_obs, second.obs, "o_{{t+1}} of a row is o_t of the next");
            assert_eq!((first.step, second.step), (0, 1));
        }
        assert_eq!(batch.get(1).map(|t| t.action.to_vec()), Some(vec![-1.0]), "actions are clipped");
        let pobs = &env.policy_observations()[..5];
        assert_eq!(&pobs[..4], batch.get(3).unwrap().next_obs);
        assert_eq!(pobs[4], 0.5);
    }

    #[test]
    fn time_out_resets_step_and_counts_episodes() {
        let mut env = robot_by_name("pendulum", None, 2, 7).unwrap();
        let steps = env.info().episode_steps;
        let batch = run(&mut env, &[0.0, 0.0], steps + 3);
        let rows: Vec<_> = (0..batch.len()).filter_map(|i| batch.get(i)).filter(|t| t.env == 1).collect();
        let last = &rows[steps - 1];
        assert_eq!((last.step as usize, last.episode, last.truncated, last.terminated), (steps - 1, 0, true, false));
        assert!(rows[..steps - 1].iter().all(|t| !t.truncated && !t.terminated));
        let next = &rows[steps];
        assert_eq!((next.step, next.episode), (0, 1));
        assert_ne!(next.obs, last.next_obs, "a fresh random start, not the final observation");
        assert_eq!(rows[steps + 2].step, 2);
    }

    #[test]
    fn cartpole_terminates_at_the_rail_limit_and_resets() {
        let mut env = robot_by_name("cartpole", None, 1, 0).unwrap();
        // Cart at 1.78 m moving outwards at 2 m/s, pushed outwards: it passes 1.8 m.
        env.set_joint_state(0, &[1.78, 0.0], &[2.0, 0.0]);
        let mut batch = StepBatch::new(&env.info().layouts);
        let mut ended = None;
        for _ in 0..20 {
            env.step(&[1.0], &mut batch).unwrap();
            if let Some(t) = batch.get(batch.len() - 1).filter(|t| t.terminated) {
                ended = Some((t.next_obs[0], t.episode));
                break;
            }
        }
        let (x, episode) = ended.expect("the cart left the rail limit");
        assert!(x > 1.8, "terminated at x = {x}");
        assert_eq!(episode, 0);
        env.step(&[0.0], &mut batch).unwrap();
        let t = batch.get(batch.len() - 1).unwrap();
        assert_eq!((t.step, t.episode), (0, 1));
        assert!(t.obs[0].abs() <= 0.2, "reset near the rail centre, x = {}", t.obs[0]);
    }

    #[test]
    fn pendulum_hangs_still_under_zero_action() {
        let mut env = robot_by_name("pendulum", None, 1, 0).unwrap();
        env.set_joint_state(0, &[0.0], &[0.0]);
        let batch = run(&mut env, &[0.0], 200);
        let last = batch.get(199).unwrap();
        // cos theta = -1 hanging, no velocity, no torque.
        assert!((last.next_obs[0] + 1.0).abs() < 1e-5 && last.next_obs[1].abs() < 1e-3, "{:?}", last.next_obs);
        assert!(last.next_obs[2].abs() < 1e-3 && last.next_obs[3].abs() < 1e-3, "{:?}", last.next_obs);
        assert!((last.next_privileged[0] + 1.0).abs() < 1e-3);
    }

    #[test]
    fn pendulum_is_underactuated() {
        // Full effort held constant (target upright) tilts the pole but never lifts it:
        // the tip stays well below the hinge.
        for a in [1.0, -1.0] {
            let mut env = robot_by_name("pendulum", None, 1, 0).unwrap();
            env.set_joint_state(0, &[0.0], &[0.0]);
            let batch = run(&mut env, &[a], 400);
            let highest = batch.next_privileged.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let max_torque = batch.next_obs.chunks(4).map(|o| o[3].abs()).fold(0.0, f32::max);
            assert!(highest < -0.3, "tip reached {highest} m with a = {a}");
            assert!((max_torque - 2.0).abs() < 1e-6, "torque saturates at the 2 N m limit: {max_torque}");
        }
    }

    #[test]
    fn bad_actions_are_refused() {
        let mut env = robot_by_name("pendulum", None, 2, 0).unwrap();
        let mut batch = StepBatch::default();
        let err = env.step(&[0.0], &mut batch).unwrap_err().to_string();
        assert!(err.contains("1 values") && err.contains("2 x 1"), "{err}");
        let err = env.step(&[0.0, f32::NAN], &mut batch).unwrap_err().to_string();
        assert!(err.contains("environment 1") && err.contains("NaN"), "{err}");
        env.step(&[0.0, 0.0], &mut batch).unwrap();
        assert_eq!((batch.len(), batch.obs_dim), (2, 4), "an empty default batch takes the robot's dims");
    }
}
