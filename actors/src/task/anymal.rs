//! `anymal_velocity`: velocity tracking on flat ground for an ANYmal-D-like quadruped
//! (robot: `robots/anymal.urdf`), after paper Tables S2-S6 and Isaac Lab's flat ANYmal D
//! environment.
//!
//! Joints (12), in the order of every joint vector: `LF_HAA, LF_HFE, LF_KFE, RF_HAA, RF_HFE,
//! RF_KFE, LH_HAA, LH_HFE, LH_KFE, RH_HAA, RH_HFE, RH_KFE` (legs left-front, right-front,
//! left-hind, right-hind; hip abduction, hip flexion, knee flexion). Default pose q0: HAA 0,
//! HFE +0.4 (front) / -0.4 (hind), KFE -0.8 (front) / +0.8 (hind) rad. PD on every joint:
//! Kp 80 N m/rad, Kd 5 N m s/rad, effort limit 80 N m (URDF). 50 Hz control, 50 Hz
//! physics (one physics step per control step), 20 s episodes (1000 steps).
//!
//! Kp is 80 and not the 40 of Isaac Lab's simple ANYdrive model: standing on four point
//! feet, the body can sway sideways (or fore-aft) with the legs as a parallelogram; gravity
//! drives that sway with a stiffness of about m g h = 50 kg * 9.81 * 0.55 m = 270 N m/rad
//! against the four hip joints' 4 Kp, so at Kp 40 (160 N m/rad) the default pose is
//! statically unstable under PD alone. The real ANYmal's actuators are much stiffer than 40.
//! [`AnymalConfig::kp`] sets it.
//!
//! Every joint has an armature (reflected rotor inertia) of 0.02 kg m^2, what a geared
//! motor's rotor adds to its joint (its inertia times the gear ratio squared, e.g. 1e-5 kg
//! m^2 behind a 45:1 gear). It ended a knee chatter while the PD torque was explicit
//! (computed from q and qdot at the start of each physics step, stable only while
//! Kd dt / I < 2); the drives are implicit now (rapier's joint motors,
//! [`crate::sim::SimWorld::set_joint_drive`]; test `a_leg_in_the_air_settles_under_the_pd`)
//! and stable without it, and the armature stays as the physical rotor inertia it stands
//! for. [`AnymalConfig::armature`] sets it.
//!
//! Physics runs at 50 Hz with 1 rapier solver iteration of 8 PGS sweeps and friction in the
//! penetration pass: rapier integrates one substep per iteration and rebuilds the 18-DOF
//! multibody's mass matrix and its LU at each, about half of a step's time, and the implicit
//! drives are stable at one physics step per control step (`rwm bench sim` gives the speed).
//! The extra PGS sweeps with friction in the penetration pass keep the feet from slipping at
//! the coarse step. The implicit drive lags a fast knee target by a step or two at this
//! rate, so the scripted trot lifts its feet higher ([`crate::GaitConfig::lift`]). The
//! examples `anymal_zero_action` and `anymal_gait` count the falls. [`AnymalConfig::substeps`]
//! and [`AnymalConfig::solver`] set it.
//!
//! - Action 12 = joint position targets, q* = q0 + 0.5 a rad.
//! - World-model state 45 = base linear velocity (3, m/s, base frame), base angular velocity
//!   (3, rad/s, base frame), projected gravity (3, unit vector of gravity in the base frame:
//!   `[0, 0, -1]` upright), joint positions relative to q0 (12, rad), joint velocities
//!   (12, rad/s), joint torques the drives applied at the end of the step (12, N m).
//! - Privileged 8 = thigh contact (4, LF RF LH RH), foot contact (4, LF RF LH RH): 1 when the
//!   link's normal contact force against the ground exceeds 1 N, else 0 (all contact flags).
//! - Command 3 = (v_x, v_y) m/s and w_z rad/s in the base frame, each uniform in [-1, 1],
//!   all 0 (standing) with probability 0.02, resampled every 10 s (500 steps).
//! - Policy observation 48 = base lin vel 3, base ang vel 3, projected gravity 3, command 3,
//!   joint pos 12, joint vel 12, last action 12 (no torques: the policy does not see them).
//! - Termination: the base touches the ground (contact force > 1 N; measured by the
//!   simulator, [`SimTask::body_terminated`], predicted by the world model's termination head
//!   in imagination), the base tilts more than 1 rad from upright (from the projected
//!   gravity of o_{t+1}, so in the simulator and in imagination alike), or a non-finite state.
//! - Reward (Table S6, ANYmal D column), each term times its weight, summed, times dt:
//!   | term | value | weight |
//!   |---|---|---|
//!   | `track_lin_vel_xy` | exp(-\|c_xy - v_xy\|^2 / 0.25) | 1.0 |
//!   | `track_ang_vel_z` | exp(-(c_z - w_z)^2 / 0.25) | 0.5 |
//!   | `lin_vel_z` | v_z^2 | -2.0 |
//!   | `ang_vel_xy` | w_x^2 + w_y^2 | -0.05 |
//!   | `joint_torque` | sum tau^2 | -2.5e-5 |
//!   | `joint_acc` | sum ((qdot_{t+1} - qdot_t) / dt)^2 | -2.5e-7 |
//!   | `action_rate` | sum (a_t - a_{t-1})^2 | -0.01 |
//!   | `feet_air_time` | sum over feet touching down at t+1 of (air time - 0.5 s), only if \|c_xy\| > 0.1 | 0.5 |
//!   | `undesired_contacts` | number of thighs in contact | -1.0 |
//!   | `flat_orientation` | g_x^2 + g_y^2 | -5.0 |
//!   | `joint_deviation` | sum \|q - q0\| | 0.0 |
//!
//!   All from o_{t+1} and c_{t+1} but the joint acceleration (which also reads qdot_t from
//!   o_t, so it needs no memory: the same holds for predicted states) and the action rate.
//!   Table S6's foot clearance has weight 0.0 for ANYmal D and needs foot heights that this
//!   task's privileged vector does not hold, so it is left out. The joint acceleration is
//!   taken over one control step (20 ms); Isaac Lab differentiates over one physics step,
//!   which a world model at 50 Hz cannot see.
//! - Reward state (per environment): `[a_{t-1} (12), air time of each foot (4, s)]`, zero at
//!   an episode start. A foot's air time grows by dt at every step it is not in contact and
//!   is paid out (and reset) at the step it touches down.
//! - Domain randomization, drawn per episode (defaults in [`AnymalConfig`]): friction
//!   uniform in [0.5, 1.25], mass added to the base uniform in [-5, 5] kg, joint positions
//!   q0 * U(0.9, 1.1) + U(-0.05, 0.05) rad at rest, base yaw uniform, base linear and angular
//!   velocity each uniform in [-0.1, 0.1]; during the episode, pushes: the base velocity
//!   changes by U(-0.5, 0.5) m/s in x and y, on average once every 12.5 s (Isaac Lab pushes
//!   every 10-15 s). The start ranges are narrower than Isaac Lab's (q0 * U(0.5, 1.5), base
//!   velocities U(-0.5, 0.5)): under PD alone the robot is only just stable, and from those
//!   starts many robots fell over at a zero action.

use std::f32::consts::PI;

use rand::{Rng, RngCore};

use super::evaluation::{self, EvaluationSpec};
use super::{
    random_episode_physics, random_push, sum_sq, weighted_reward, ActuatorRole, BaseState, BodySensors, EpisodePhysics,
    FloatingBaseRole, JointRole, Layout, RewardOutput, RewardState, RewardTerm, Sensors, SimTask, Task, TaskLayouts,
};
use crate::sim::{Solver, TrackedPoint};

/// Leg names in joint-vector order.
pub(crate) const LEGS: [&str; 4] = ["LF", "RF", "LH", "RH"];

/// The 12 joint names in joint-vector order.
pub const ANYMAL_JOINTS: [&str; 12] = [
    "LF_HAA", "LF_HFE", "LF_KFE", "RF_HAA", "RF_HFE", "RF_KFE", "LH_HAA", "LH_HFE", "LH_KFE", "RH_HAA", "RH_HFE",
    "RH_KFE",
];

/// Default joint positions q0 (rad), in joint-vector order.
pub const ANYMAL_DEFAULT_POSE: [f32; 12] = [0.0, 0.4, -0.8, 0.0, 0.4, -0.8, 0.0, -0.4, 0.8, 0.0, -0.4, 0.8];

/// Reward terms of `anymal_velocity`, in [`RewardOutput::terms`] order (Table S6).
pub(crate) const ANYMAL_REWARD_TERMS: [RewardTerm; 11] = [
    RewardTerm { name: "track_lin_vel_xy", weight: 1.0 },
    RewardTerm { name: "track_ang_vel_z", weight: 0.5 },
    RewardTerm { name: "lin_vel_z", weight: -2.0 },
    RewardTerm { name: "ang_vel_xy", weight: -0.05 },
    RewardTerm { name: "joint_torque", weight: -2.5e-5 },
    RewardTerm { name: "joint_acc", weight: -2.5e-7 },
    RewardTerm { name: "action_rate", weight: -0.01 },
    RewardTerm { name: "feet_air_time", weight: 0.5 },
    RewardTerm { name: "undesired_contacts", weight: -1.0 },
    RewardTerm { name: "flat_orientation", weight: -5.0 },
    RewardTerm { name: "joint_deviation", weight: 0.0 },
];

/// Index ranges of the world-model state.
pub(crate) mod obs {
    use std::ops::Range;
    /// Base linear velocity (m/s, base frame).
    pub(crate) const LIN_VEL: Range<usize> = 0..3;
    /// Base angular velocity (rad/s, base frame).
    pub(crate) const ANG_VEL: Range<usize> = 3..6;
    /// Projected gravity (unit vector, base frame).
    pub(crate) const GRAVITY: Range<usize> = 6..9;
    /// Joint positions relative to the default pose (rad).
    pub(crate) const JOINT_POS: Range<usize> = 9..21;
    /// Joint velocities (rad/s).
    pub(crate) const JOINT_VEL: Range<usize> = 21..33;
    /// Joint torques (N m).
    pub(crate) const JOINT_TORQUE: Range<usize> = 33..45;
}

/// Index ranges of the privileged vector.
pub(crate) mod privileged {
    use std::ops::Range;
    /// Thigh contact flags, LF RF LH RH.
    pub(crate) const THIGH_CONTACT: Range<usize> = 0..4;
    /// Foot contact flags, LF RF LH RH.
    pub(crate) const FOOT_CONTACT: Range<usize> = 4..8;
}

/// Settings of `anymal_velocity` (defaults as documented in the module).
#[derive(Debug, Clone, PartialEq)]
pub struct AnymalConfig {
    /// Base link (default: `base`).
    pub base_link: String,
    /// The 12 actuated joints in the task's order (legs LF RF LH RH, each hip
    /// abduction, hip flexion, knee; default: [`ANYMAL_JOINTS`]).
    pub joints: Vec<String>,
    /// Joint targets at a zero action, in the order of `joints` (default: [`ANYMAL_DEFAULT_POSE`]).
    pub default_pose: Vec<f32>,
    /// The links whose ground contact is penalized, one per leg (default: `<leg>_THIGH`).
    pub thigh_links: Vec<String>,
    /// The links whose ground contact is foot contact, one per leg (default: `<leg>_SHANK`:
    /// the built-in robot's feet are spheres on its shanks).
    pub foot_links: Vec<String>,
    /// Effort limits per joint in place of the URDF's (default: the URDF's).
    pub effort_limits: Option<Vec<f32>>,
    /// Kp (default: 80 N m/rad; see the module docs for why not Isaac Lab's 40).
    pub kp: f32,
    /// Kd (default: 5 N m s/rad).
    pub kd: f32,
    /// Reflected rotor inertia of every actuator (default: 0.02 kg m^2; see the module docs).
    pub armature: f32,
    /// Physics steps per 20 ms control step (default: 1, 50 Hz; see the module docs).
    pub substeps: usize,
    /// Rapier's solver per physics step (default: 1 iteration of 8 PGS sweeps, friction in
    /// the penetration pass too; see the module docs).
    pub solver: Solver,
    /// Target change per unit action (default: 0.5 rad).
    pub action_scale: f32,
    /// Episode length (default: 1000 steps = 20 s).
    pub episode_steps: usize,
    /// Steps between command resamplings (default: 500 = 10 s).
    pub command_period_steps: u32,
    /// Commands are uniform in [-range, range] (default: 1.0 m/s and rad/s).
    pub command_range: f32,
    /// Probability of a standing (all-zero) command (default: 0.02).
    pub standing_probability: f32,
    /// Contact force above which a link counts as in contact (default: 1 N).
    pub contact_threshold: f32,
    /// The episode terminates once the base tilts more than this from upright (rad,
    /// default: 1.0; Isaac Lab's `bad_orientation`; 0: never). Our base's primitive
    /// collider does not touch the ground when the robot lies on its side, so without it a
    /// fallen robot would lie there unterminated, in the simulator and in imagination,
    /// which ends episodes the same way.
    pub max_tilt: f32,
    /// Air time subtracted at touch-down (default: 0.5 s).
    pub air_time_threshold: f32,
    /// |c_xy| above which feet air time is rewarded (default: 0.1 m/s).
    pub air_time_min_command: f32,
    /// Domain randomization on (default: true); off, episodes start at q0, upright, at
    /// rest, facing +x, with the URDF's friction (0.5) and mass, and nothing pushes.
    pub randomize: bool,
    /// Friction range (default: [0.5, 1.25]).
    pub friction: [f32; 2],
    /// Added base mass range (default: [-5, 5] kg).
    pub added_base_mass: [f32; 2],
    /// Joint position scale range at a reset (default: [0.9, 1.1] times q0).
    pub reset_joint_scale: [f32; 2],
    /// Joint position offset half-width at a reset (default: 0.05 rad).
    pub reset_joint_offset: f32,
    /// Base linear and angular velocity half-width at a reset (default: 0.1 m/s, rad/s).
    pub reset_base_velocity: f32,
    /// Mean time between pushes (default: 12.5 s).
    pub push_interval_s: f32,
    /// Push velocity half-width in x and y (default: 0.5 m/s).
    pub push_velocity: f32,
}

impl Default for AnymalConfig {
    fn default() -> Self {
        Self {
            base_link: "base".into(),
            joints: ANYMAL_JOINTS.iter().map(|j| (*j).to_owned()).collect(),
            default_pose: ANYMAL_DEFAULT_POSE.to_vec(),
            thigh_links: LEGS.iter().map(|leg| format!("{leg}_THIGH")).collect(),
            foot_links: LEGS.iter().map(|leg| format!("{leg}_SHANK")).collect(),
            effort_limits: None,
            kp: 80.0,
            kd: 5.0,
            armature: 0.02,
            substeps: 1,
            solver: Solver { iterations: 1, pgs_iterations: 8, friction_in_bias_pass: true },
            action_scale: 0.5,
            episode_steps: 1000,
            command_period_steps: 500,
            command_range: 1.0,
            standing_probability: 0.02,
            contact_threshold: 1.0,
            max_tilt: 1.0,
            air_time_threshold: 0.5,
            air_time_min_command: 0.1,
            randomize: true,
            friction: [0.5, 1.25],
            added_base_mass: [-5.0, 5.0],
            reset_joint_scale: [0.9, 1.1],
            reset_joint_offset: 0.05,
            reset_base_velocity: 0.1,
            push_interval_s: 12.5,
            push_velocity: 0.5,
        }
    }
}

impl AnymalConfig {
    /// These settings with a binding's names and numbers in place of the built-in robot's;
    /// every list must have the task's length (12 joints, 4 legs).
    pub(crate) fn with_binding(mut self, b: &crate::binding::RobotBinding) -> Result<Self, crate::ActorError> {
        if !b.joints.is_empty() {
            b.check_len("joints", Some(&b.joints), ANYMAL_JOINTS.len())?;
            self.joints.clone_from(&b.joints);
        }
        b.check_len("default_pose", b.default_pose.as_deref(), ANYMAL_JOINTS.len())?;
        b.check_len("feet", b.feet.as_deref(), LEGS.len())?;
        b.check_len("undesired_contacts", b.undesired_contacts.as_deref(), LEGS.len())?;
        b.check_len("effort_limits", b.effort_limits.as_deref(), ANYMAL_JOINTS.len())?;
        if let Some(v) = &b.default_pose {
            self.default_pose.clone_from(v);
        }
        if let Some(v) = &b.feet {
            self.foot_links.clone_from(v);
        }
        if let Some(v) = &b.undesired_contacts {
            self.thigh_links.clone_from(v);
        }
        if let Some(v) = &b.base_link {
            self.base_link.clone_from(v);
        }
        self.effort_limits = b.effort_limits.clone().or(self.effort_limits);
        for (key, value, slot) in [
            ("kp", b.kp, &mut self.kp),
            ("kd", b.kd, &mut self.kd),
            ("armature", b.armature, &mut self.armature),
            ("action_scale", b.action_scale, &mut self.action_scale),
        ] {
            if let Some(v) = value {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(b.error(key, format!("{v} must be a finite number >= 0")));
                }
                *slot = v;
            }
        }
        if let Some(n) = b.substeps {
            if n == 0 {
                return Err(b.error("substeps", "must be at least 1"));
            }
            self.substeps = n;
        }
        Ok(self)
    }
}

/// The `anymal_velocity` task.
#[derive(Debug, Clone)]
pub struct AnymalVelocity {
    config: AnymalConfig,
    layouts: TaskLayouts,
    joints: Vec<JointRole>,
    floating: FloatingBaseRole,
}

/// Positions of the reward state.
const PREV_ACTION: std::ops::Range<usize> = 0..12;
const AIR_TIME: std::ops::Range<usize> = 12..16;

/// Contact-link indices in [`BodySensors::contact_forces`]: base, 4 thighs, 4 shanks (feet).
const BASE_CONTACT: usize = 0;
const THIGH_CONTACTS: std::ops::Range<usize> = 1..5;
const FOOT_CONTACTS: std::ops::Range<usize> = 5..9;

impl Default for AnymalVelocity {
    fn default() -> Self {
        Self::new(AnymalConfig::default())
    }
}

/// The layouts of `anymal_velocity` (paper Tables S2-S6).
pub(crate) fn anymal_layouts() -> TaskLayouts {
    let observation = Layout::new(&[
        ("base_lin_vel", 3, "m/s"),
        ("base_ang_vel", 3, "rad/s"),
        ("projected_gravity", 3, "1"),
        ("joint_pos", 12, "rad"),
        ("joint_vel", 12, "rad/s"),
        ("joint_torque", 12, "N m"),
    ]);
    let action = Layout::new(&[("joint_pos_target", 12, "1")]);
    let privileged = Layout::new(&[("thigh_contact", 4, "1"), ("foot_contact", 4, "1")]);
    let command = Layout::new(&[("command_lin_vel_xy", 2, "m/s"), ("command_ang_vel_z", 1, "rad/s")]);
    let mut layouts = TaskLayouts::new(observation, action, privileged, command, (0..8).collect());
    layouts.policy_observation = Layout::new(&[
        ("base_lin_vel", 3, "m/s"),
        ("base_ang_vel", 3, "rad/s"),
        ("projected_gravity", 3, "1"),
        ("command_lin_vel_xy", 2, "m/s"),
        ("command_ang_vel_z", 1, "rad/s"),
        ("joint_pos", 12, "rad"),
        ("joint_vel", 12, "rad/s"),
        ("last_joint_pos_target", 12, "1"),
    ]);
    layouts
}

impl AnymalVelocity {
    /// The task with the given settings.
    pub fn new(config: AnymalConfig) -> Self {
        let joints = config
            .joints
            .iter()
            .zip(&config.default_pose)
            .enumerate()
            .map(|(j, (name, &q0))| JointRole {
                joint: name.clone(),
                actuator: Some(ActuatorRole {
                    kp: config.kp,
                    kd: config.kd,
                    default_position: q0,
                    action_scale: config.action_scale,
                    wrap_error: false,
                    armature: config.armature,
                    effort_limit: config.effort_limits.as_ref().and_then(|e| e.get(j).copied()),
                }),
            })
            .collect();
        let mut contact_links = vec![config.base_link.clone()];
        contact_links.extend(config.thigh_links.iter().cloned());
        contact_links.extend(config.foot_links.iter().cloned());
        let floating = FloatingBaseRole { base_link: config.base_link.clone(), contact_links };
        Self { layouts: anymal_layouts(), config, joints, floating }
    }

    fn flag(&self, force: f32) -> f32 {
        if force > self.config.contact_threshold {
            1.0
        } else {
            0.0
        }
    }
}

impl Task for AnymalVelocity {
    fn name(&self) -> &str {
        "anymal_velocity"
    }

    fn layouts(&self) -> &TaskLayouts {
        &self.layouts
    }

    fn episode_steps(&self) -> usize {
        self.config.episode_steps
    }

    fn dt(&self) -> f64 {
        0.02
    }

    fn reward_terms(&self) -> &[RewardTerm] {
        &ANYMAL_REWARD_TERMS
    }

    fn new_reward_state(&self) -> RewardState {
        RewardState { values: vec![0.0; AIR_TIME.end] }
    }

    fn reward(
        &self,
        state: &mut RewardState,
        obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        next_privileged: &[f32],
        command: &[f32],
    ) -> RewardOutput {
        let dt = self.dt() as f32;
        if state.values.len() < AIR_TIME.end {
            state.values.resize(AIR_TIME.end, 0.0);
        }
        let v = &next_obs[obs::LIN_VEL];
        let w = &next_obs[obs::ANG_VEL];
        let g = &next_obs[obs::GRAVITY];
        let (cx, cy, cz) = (command[0], command[1], command[2]);

        // exp(-|c_xy - v_xy|^2 / 0.25), exp(-(c_z - w_z)^2 / 0.25)
        let lin_error = (cx - v[0]).powi(2) + (cy - v[1]).powi(2);
        let ang_error = (cz - w[2]).powi(2);
        // qddot = (qdot_{t+1} - qdot_t) / dt
        let joint_acc: f32 =
            next_obs[obs::JOINT_VEL].iter().zip(&obs[obs::JOINT_VEL]).map(|(a, b)| ((a - b) / dt).powi(2)).sum();
        let action_rate: f32 = action.iter().zip(&state.values[PREV_ACTION]).map(|(a, p)| (a - p) * (a - p)).sum();

        // Feet air time: paid at touch-down, only while the command asks to move.
        let mut air_time_sum = 0.0;
        let foot_contact = &next_privileged[privileged::FOOT_CONTACT];
        for (air, &contact) in state.values[AIR_TIME].iter_mut().zip(foot_contact) {
            if contact > 0.5 {
                if *air > 0.0 {
                    air_time_sum += *air - self.config.air_time_threshold;
                }
                *air = 0.0;
            } else {
                *air += dt;
            }
        }
        let moving = (cx * cx + cy * cy).sqrt() > self.config.air_time_min_command;
        let feet_air_time = if moving { air_time_sum } else { 0.0 };
        let undesired: f32 = next_privileged[privileged::THIGH_CONTACT].iter().map(|&c| (c > 0.5) as u8 as f32).sum();

        let values = [
            (-lin_error / 0.25).exp(),
            (-ang_error / 0.25).exp(),
            v[2] * v[2],
            w[0] * w[0] + w[1] * w[1],
            sum_sq(&next_obs[obs::JOINT_TORQUE]),
            joint_acc,
            action_rate,
            feet_air_time,
            undesired,
            g[0] * g[0] + g[1] * g[1],
            next_obs[obs::JOINT_POS].iter().map(|q| q.abs()).sum(),
        ];
        state.values[PREV_ACTION].copy_from_slice(&action[..12]);
        // Tilt beyond max_tilt: the upright component of gravity -g_z < cos(max_tilt).
        let tilted = self.config.max_tilt > 0.0 && -g[2] < self.config.max_tilt.cos();
        let terminated = tilted || next_obs.iter().any(|x| !x.is_finite());
        weighted_reward(self.dt(), &ANYMAL_REWARD_TERMS, &values, terminated)
    }

    fn policy_observation(&self, obs: &[f32], command: &[f32], last_action: &[f32], out: &mut [f32]) {
        // lin vel, ang vel, gravity (9) | command (3) | joint pos, joint vel (24) | last action (12)
        out[0..9].copy_from_slice(&obs[0..9]);
        out[9..12].copy_from_slice(command);
        out[12..36].copy_from_slice(&obs[obs::JOINT_POS.start..obs::JOINT_VEL.end]);
        out[36..48].copy_from_slice(last_action);
    }

    fn policy_observation_noise(&self) -> Vec<f32> {
        super::legged_policy_noise(12)
    }

    fn sample_command(&self, rng: &mut dyn RngCore) -> Vec<f32> {
        if rng.random::<f32>() < self.config.standing_probability {
            return vec![0.0; 3];
        }
        let r = self.config.command_range;
        (0..3).map(|_| rng.random_range(-r..=r)).collect()
    }

    fn evaluation(&self) -> EvaluationSpec {
        // 16 x 10 s: 8,000 control steps, a few seconds of one core.
        evaluation::legged(16, 10.0)
    }

    fn measure(&self, next_obs: &[f32], _next_privileged: &[f32], command: &[f32], out: &mut [f32]) {
        evaluation::legged_measures(&next_obs[obs::LIN_VEL], &next_obs[obs::ANG_VEL], command, out);
    }
}

impl SimTask for AnymalVelocity {
    fn joints(&self) -> &[JointRole] {
        &self.joints
    }

    fn substeps(&self) -> usize {
        self.config.substeps
    }

    fn solver(&self) -> Solver {
        self.config.solver
    }

    fn tracked_points(&self) -> &[TrackedPoint] {
        &[]
    }

    fn reset_state(&self, rng: &mut dyn RngCore, q: &mut [f32], qdot: &mut [f32]) {
        let c = &self.config;
        for ((q, qd), &q0) in q.iter_mut().zip(qdot.iter_mut()).zip(&c.default_pose) {
            *q = if c.randomize {
                q0 * rng.random_range(c.reset_joint_scale[0]..=c.reset_joint_scale[1])
                    + rng.random_range(-c.reset_joint_offset..=c.reset_joint_offset)
            } else {
                q0
            };
            *qd = 0.0;
        }
    }

    fn observe(&self, sensors: &Sensors<'_>, obs: &mut [f32], privileged: &mut [f32]) {
        // Without body sensors: the base upright and at rest, no contacts.
        let none = [0.0; 9];
        self.observe_body(
            sensors,
            &BodySensors { base: &BaseState::default(), contact_forces: &none, point_velocities: &[] },
            obs,
            privileged,
        );
    }

    fn floating_base(&self) -> Option<&FloatingBaseRole> {
        Some(&self.floating)
    }

    fn observe_body(&self, sensors: &Sensors<'_>, body: &BodySensors<'_>, obs: &mut [f32], privileged: &mut [f32]) {
        let base = body.base;
        obs[obs::LIN_VEL].copy_from_slice(&base.to_base_frame(base.linear_velocity));
        obs[obs::ANG_VEL].copy_from_slice(&base.to_base_frame(base.angular_velocity));
        obs[obs::GRAVITY].copy_from_slice(&base.to_base_frame([0.0, 0.0, -1.0]));
        for (j, q0) in self.config.default_pose.iter().enumerate() {
            obs[obs::JOINT_POS.start + j] = sensors.q[j] - q0;
            obs[obs::JOINT_VEL.start + j] = sensors.qdot[j];
            obs[obs::JOINT_TORQUE.start + j] = sensors.effort[j];
        }
        let forces = body.contact_forces;
        for (i, k) in THIGH_CONTACTS.enumerate() {
            privileged[privileged::THIGH_CONTACT.start + i] = self.flag(forces.get(k).copied().unwrap_or(0.0));
        }
        for (i, k) in FOOT_CONTACTS.enumerate() {
            privileged[privileged::FOOT_CONTACT.start + i] = self.flag(forces.get(k).copied().unwrap_or(0.0));
        }
    }

    fn reset_base(&self, rng: &mut dyn RngCore) -> BaseState {
        let c = &self.config;
        if !c.randomize {
            return BaseState::default();
        }
        let yaw: f32 = rng.random_range(-PI..PI);
        let v = c.reset_base_velocity;
        let mut uniform = || rng.random_range(-v..=v);
        BaseState {
            position: [0.0; 3],
            rotation: [0.0, 0.0, (0.5 * yaw).sin(), (0.5 * yaw).cos()],
            linear_velocity: [uniform(), uniform(), uniform()],
            angular_velocity: [uniform(), uniform(), uniform()],
        }
    }

    fn episode_physics(&self, rng: &mut dyn RngCore) -> Option<EpisodePhysics> {
        let c = &self.config;
        c.randomize.then(|| random_episode_physics(rng, c.friction, c.added_base_mass))
    }

    fn push(&self, rng: &mut dyn RngCore, _step: u32) -> Option<[f32; 3]> {
        let c = &self.config;
        if !c.randomize {
            return None;
        }
        random_push(rng, self.dt() as f32, c.push_interval_s, c.push_velocity)
    }

    fn command_period_steps(&self) -> Option<u32> {
        Some(self.config.command_period_steps)
    }

    fn body_terminated(&self, body: &BodySensors<'_>) -> bool {
        body.contact_forces.get(BASE_CONTACT).is_some_and(|&f| f > self.config.contact_threshold)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;
    use crate::step_batch::StepBatch;
    use crate::urdf::{LoadOptions, RobotModel};
    use crate::vec_env::VecEnv;
    use std::path::Path;

    fn env(config: AnymalConfig, num_envs: usize, seed: u64) -> VecEnv {
        let urdf = include_str!("../../robots/anymal.urdf");
        let model = RobotModel::from_str(urdf, "builtin:anymal", Path::new("."), LoadOptions::default()).unwrap();
        VecEnv::new(&model, Box::new(AnymalVelocity::new(config)), num_envs, seed).unwrap()
    }

    fn still() -> AnymalConfig {
        AnymalConfig { randomize: false, ..AnymalConfig::default() }
    }

    #[test]
    fn layouts_match_spec_index_by_index() {
        let l = anymal_layouts();
        let names = |layout: &Layout| -> Vec<(String, usize, usize)> {
            layout.fields.iter().map(|f| (f.name.clone(), f.offset, f.size)).collect()
        };
        let own = |v: &[(&str, usize, usize)]| -> Vec<(String, usize, usize)> {
            v.iter().map(|&(n, o, s)| (n.to_string(), o, s)).collect()
        };
        // Tables S2-S6: state 45 = lin vel 3, ang vel 3, gravity 3, joint pos 12, joint vel 12, torque 12.
        assert_eq!(
            names(&l.observation),
            own(&[
                ("base_lin_vel", 0, 3),
                ("base_ang_vel", 3, 3),
                ("projected_gravity", 6, 3),
                ("joint_pos", 9, 12),
                ("joint_vel", 21, 12),
                ("joint_torque", 33, 12)
            ])
        );
        assert_eq!(l.observation.dim, 45);
        // Privileged 8 = thigh contact 4, foot contact 4, all contact flags.
        assert_eq!(names(&l.privileged), own(&[("thigh_contact", 0, 4), ("foot_contact", 4, 4)]));
        assert_eq!(l.contact_indices, (0..8).collect::<Vec<_>>());
        assert_eq!((l.action.dim, l.command.dim), (12, 3));
        // Policy obs 48 = lin vel, ang vel, gravity, command 3, joint pos, joint vel, last action.
        assert_eq!(
            names(&l.policy_observation),
            own(&[
                ("base_lin_vel", 0, 3),
                ("base_ang_vel", 3, 3),
                ("projected_gravity", 6, 3),
                ("command_lin_vel_xy", 9, 2),
                ("command_ang_vel_z", 11, 1),
                ("joint_pos", 12, 12),
                ("joint_vel", 24, 12),
                ("last_joint_pos_target", 36, 12)
            ])
        );
        for layout in [&l.observation, &l.action, &l.privileged, &l.policy_observation, &l.command] {
            assert!(layout.is_consistent());
        }
        // The builder follows the layout: each policy-observation field holds its source.
        let t = AnymalVelocity::default();
        let obs: Vec<f32> = (0..45).map(|i| i as f32).collect();
        let (command, last) = ([100.0, 101.0, 102.0], [200.0; 12]);
        let mut pobs = [0.0; 48];
        t.policy_observation(&obs, &command, &last, &mut pobs);
        for field in &l.policy_observation.fields {
            let got = &pobs[field.range()];
            let want: Vec<f32> = match field.name.as_str() {
                "command_lin_vel_xy" => command[..2].to_vec(),
                "command_ang_vel_z" => command[2..].to_vec(),
                "last_joint_pos_target" => last.to_vec(),
                name => obs[l.observation.get(name).unwrap().range()].to_vec(),
            };
            assert_eq!(got, want.as_slice(), "{}", field.name);
        }
    }

    /// o_t and o_{t+1} at rest, upright, with the given pieces changed.
    fn resting() -> Vec<f32> {
        let mut o = vec![0.0; 45];
        o[8] = -1.0;
        o
    }

    fn term(out: &RewardOutput, name: &str) -> f32 {
        let i = ANYMAL_REWARD_TERMS.iter().position(|t| t.name == name).unwrap();
        out.terms[i]
    }

    /// Tilted past 1 rad (from the projected gravity of o_{t+1}) ends the episode, in the
    /// simulator and in imagination alike; 0.9 rad does not, nor anything with max_tilt 0.
    #[test]
    fn a_base_tilted_past_the_limit_terminates() {
        let tilted = |angle: f32, max_tilt: f32| -> bool {
            let t = AnymalVelocity::new(AnymalConfig { max_tilt, ..AnymalConfig::default() });
            let mut next = resting();
            (next[obs::GRAVITY.start + 1], next[obs::GRAVITY.start + 2]) = (angle.sin(), -angle.cos());
            let mut state = t.new_reward_state();
            t.reward(&mut state, &resting(), &[0.0; 12], &next, &[0.0; 8], &[0.0; 3]).terminated
        };
        assert!(!tilted(0.0, 1.0) && !tilted(0.9, 1.0));
        assert!(tilted(1.1, 1.0) && tilted(std::f32::consts::FRAC_PI_2, 1.0));
        assert!(!tilted(std::f32::consts::FRAC_PI_2, 0.0));
    }

    #[test]
    fn each_reward_term_on_hand_built_states() {
        let t = AnymalVelocity::default();
        let dt = 0.02f32;
        let mut state = t.new_reward_state();
        let obs = resting();
        let mut next = resting();
        next[obs::LIN_VEL.start] = 0.5; // v_x
        next[obs::LIN_VEL.start + 1] = 0.1; // v_y
        next[obs::LIN_VEL.start + 2] = 0.2; // v_z
        next[obs::ANG_VEL.start] = 0.3; // w_x
        next[obs::ANG_VEL.start + 1] = -0.4; // w_y
        next[obs::ANG_VEL.start + 2] = 0.6; // w_z
        next[obs::GRAVITY.start] = 0.1;
        next[obs::GRAVITY.start + 1] = -0.2;
        next[obs::JOINT_POS.start] = 0.3;
        next[obs::JOINT_POS.start + 5] = -0.2;
        next[obs::JOINT_VEL.start + 2] = 0.4; // qddot = 0.4 / 0.02 = 20
        next[obs::JOINT_TORQUE.start + 3] = 10.0;
        next[obs::JOINT_TORQUE.start + 4] = -20.0;
        let mut action = [0.0; 12];
        action[0] = 0.5;
        action[1] = -0.25;
        // Thighs LF and RH touch; feet: all but LF touch.
        let privileged = [1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0];
        let command = [1.0, 0.0, 0.5];
        let out = t.reward(&mut state, &obs, &action, &next, &privileged, &command);
        let close = |name: &str, want: f32| {
            let got = term(&out, name);
            assert!((got - want).abs() <= 1e-6 * want.abs().max(1.0), "{name}: {got} != {want}");
        };
        // |c_xy - v_xy|^2 = 0.25 + 0.01; (c_z - w_z)^2 = 0.01.
        close("track_lin_vel_xy", dt * 1.0 * (-0.26f32 / 0.25).exp());
        close("track_ang_vel_z", dt * 0.5 * (-0.01f32 / 0.25).exp());
        close("lin_vel_z", dt * -2.0 * 0.04);
        close("ang_vel_xy", dt * -0.05 * 0.25);
        close("joint_torque", dt * -2.5e-5 * 500.0);
        close("joint_acc", dt * -2.5e-7 * 400.0);
        close("action_rate", dt * -0.01 * (0.25 + 0.0625));
        close("feet_air_time", 0.0); // no foot was in the air before
        close("undesired_contacts", -dt * 2.0); // weight -1.0, two thighs
        close("flat_orientation", dt * -5.0 * 0.05);
        close("joint_deviation", 0.0); // weight 0 (value 0.5)
        assert!(!out.terminated);
        let sum: f32 = out.terms.iter().sum();
        assert!((sum - out.reward).abs() < 1e-6);
        assert_eq!(&state.values[PREV_ACTION], &action);
        // LF was in the air for this step: 0.02 s so far.
        assert_eq!(&state.values[AIR_TIME], &[dt, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn feet_air_time_pays_at_touch_down_only_while_moving() {
        let t = AnymalVelocity::default();
        let o = resting();
        let a = [0.0; 12];
        let air = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let down = [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0];
        for (command, paid) in [([0.5, 0.0, 0.0], true), ([0.05, 0.05, 0.9], false)] {
            let mut state = t.new_reward_state();
            // LF in the air for 40 steps (0.8 s), then down: (0.8 - 0.5) * 0.5 * dt.
            for _ in 0..40 {
                let out = t.reward(&mut state, &o, &a, &o, &air, &command);
                assert_eq!(term(&out, "feet_air_time"), 0.0);
            }
            let out = t.reward(&mut state, &o, &a, &o, &down, &command);
            let want = if paid { 0.02 * 0.5 * (40.0 * 0.02 - 0.5) } else { 0.0 };
            assert!((term(&out, "feet_air_time") - want).abs() < 1e-6, "{} vs {want}", term(&out, "feet_air_time"));
            assert_eq!(state.values[AIR_TIME.start], 0.0);
            // Staying down pays nothing more.
            let out = t.reward(&mut state, &o, &a, &o, &down, &command);
            assert_eq!(term(&out, "feet_air_time"), 0.0);
        }
        // A short step (0.2 s) costs: (0.2 - 0.5) * 0.5 * dt.
        let mut state = t.new_reward_state();
        for _ in 0..10 {
            t.reward(&mut state, &o, &a, &o, &air, &[1.0, 0.0, 0.0]);
        }
        let out = t.reward(&mut state, &o, &a, &o, &down, &[1.0, 0.0, 0.0]);
        assert!((term(&out, "feet_air_time") - 0.02 * 0.5 * (0.2 - 0.5)).abs() < 1e-6);
    }

    #[test]
    fn holds_its_default_pose_for_20_s() {
        let mut env = env(still(), 1, 0);
        let mut batch = StepBatch::new(&env.info().layouts);
        let zero = [0.0; 12];
        let mut heights = Vec::new();
        // 999 steps: the 1000th is the time-out, after which the robot is reset.
        for _ in 0..999 {
            batch.clear();
            env.step(&zero, &mut batch).unwrap();
            let row = batch.get(0).unwrap();
            assert!(!row.terminated, "fell at step {}", row.step);
            heights.push(env.base_state(0).unwrap().position[2]);
            if row.step >= 50 {
                // All four feet on the ground, no thigh.
                assert_eq!(row.next_privileged, &[0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
            }
        }
        // Settled (after 1 s) within 2 cm of the sagged stance, which is within 5 cm of the
        // 0.61 m of straight legs under the default pose; no drift.
        let settled = heights[50];
        assert!((settled - 0.61).abs() < 0.05, "stands at {settled} m");
        let (low, high) = heights[50..].iter().fold((f32::MAX, f32::MIN), |(l, h), &z| (l.min(z), h.max(z)));
        assert!(high - settled < 0.02 && settled - low < 0.02, "height {low}..{high} from {settled}");
        let base = env.base_state(0).unwrap();
        assert!(base.position[0].abs() < 0.05 && base.position[1].abs() < 0.05, "{:?}", base.position);
        // The whole weight rests on the feet: 50 kg.
        let mass = env.robot_mass(0).unwrap();
        assert!((mass - 50.0).abs() < 1e-3, "mass {mass}");
    }

    /// Regression: with every randomization on, a third of the robots fell over within
    /// 1.5 s at a zero action, because a knee whose foot was in the air chattered (explicit
    /// Kd 5 at 200 Hz on the shank's 0.012 kg m^2: Kd dt / I > 2), which the armature and
    /// then the implicit drives ended.
    #[test]
    fn randomized_robots_stand_at_zero_action_for_5_s() {
        let n = 16;
        let mut env = env(AnymalConfig::default(), n, 11);
        let mut batch = StepBatch::new(&env.info().layouts);
        let zero = vec![0.0; n * 12];
        let mut fell = vec![false; n];
        for _ in 0..250 {
            batch.clear();
            env.step(&zero, &mut batch).unwrap();
            for (e, f) in fell.iter_mut().enumerate() {
                *f |= batch.terminated[e];
            }
        }
        let falls = fell.iter().filter(|&&f| f).count();
        assert!(falls <= 1, "{falls} of {n} robots fell within 5 s at a zero action: {fell:?}");
    }

    /// Regression: a leg in the air chattered at the effort limit under the explicit PD,
    /// computed from the state at the start of each 5 ms step (Kd dt / I = 2.05 > 2 at the
    /// knee). Under the task's implicit drive it settles, at 200 Hz and at the task's physics
    /// rate (base held fixed in the air, knee started 0.05 rad off, no armature); the
    /// explicit PD still chatters.
    #[test]
    fn a_leg_in_the_air_settles_under_the_pd() {
        use crate::sim::{PdActuator, SimConfig, SimWorld};
        let c = AnymalConfig::default();
        let pd = PdActuator { kp: c.kp, kd: c.kd, effort: 80.0, wrap_error: false };
        let run = |implicit: bool, physics_dt: f32| {
            let urdf = include_str!("../../robots/anymal.urdf");
            let model = RobotModel::from_str(urdf, "builtin:anymal", Path::new("."), LoadOptions::default()).unwrap();
            let names: Vec<String> = ANYMAL_JOINTS.iter().map(|s| s.to_string()).collect();
            // A tiny ground under the fixed base, clear of the legs.
            let config =
                SimConfig { ground_half_extents: [0.01; 3], physics_dt, solver: c.solver, ..SimConfig::default() };
            let mut world = SimWorld::new(&model, &names, &[], &config).unwrap();
            let mut q = ANYMAL_DEFAULT_POSE.to_vec();
            q[2] += 0.05;
            world.set_joint_state(&q, &[0.0; 12]);
            if implicit {
                for (j, &target) in ANYMAL_DEFAULT_POSE.iter().enumerate() {
                    world.set_joint_drive(j, target, &pd);
                }
            }
            let (mut qd, mut tau, mut peak) = ([0.0; 12], [0.0; 12], 0.0f32);
            for _ in 0..(0.5 / physics_dt) as usize {
                world.joint_state(&mut q, &mut qd);
                for j in 0..12 {
                    tau[j] = pd.effort(ANYMAL_DEFAULT_POSE[j], q[j], qd[j]);
                    peak = peak.max(tau[j].abs());
                }
                if !implicit {
                    world.set_joint_efforts(&tau);
                }
                world.step();
            }
            (q[2] - ANYMAL_DEFAULT_POSE[2], peak)
        };
        let task_dt = (AnymalVelocity::new(c.clone()).dt() / c.substeps as f64) as f32;
        for dt in [1.0 / 200.0, task_dt] {
            let (error, peak) = run(true, dt);
            // 0.05 rad * Kp 80 = 4 N m at the start; it decays from there.
            assert!(error.abs() < 0.01 && peak < 8.0, "dt {dt}: knee error {error} rad, peak torque {peak} N m");
        }
        let (_, peak) = run(false, 1.0 / 200.0);
        assert!(peak > 40.0, "the explicit PD no longer chatters without armature: peak {peak} N m");
    }

    #[test]
    fn upside_down_terminates_and_resets() {
        let mut env = env(still(), 1, 0);
        // Rolled by pi about x, base 0.3 m up: it lands on its back.
        let base = BaseState { position: [0.0, 0.0, 0.3], rotation: [1.0, 0.0, 0.0, 0.0], ..BaseState::default() };
        env.set_base_state(0, &base);
        let g = env.policy_observations()[6..9].to_vec();
        assert!((g[2] - 1.0).abs() < 1e-5, "gravity points up in the base frame: {g:?}");
        let mut batch = StepBatch::new(&env.info().layouts);
        let mut ended = None;
        for _ in 0..50 {
            env.step(&[0.0; 12], &mut batch).unwrap();
            if let Some(row) = batch.get(batch.len() - 1).filter(|r| r.terminated) {
                ended = Some(row.step);
                break;
            }
        }
        assert!(ended.is_some_and(|s| s < 30), "no termination: {ended:?}");
        // The next episode starts upright.
        assert!((env.policy_observations()[8] + 1.0).abs() < 1e-5);
    }

    #[test]
    fn a_large_push_knocks_it_over() {
        let mut env = env(still(), 1, 0);
        let mut batch = StepBatch::new(&env.info().layouts);
        for _ in 0..50 {
            env.step(&[0.0; 12], &mut batch).unwrap();
        }
        let mut base = env.base_state(0).unwrap();
        base.linear_velocity = [0.0, 4.0, 0.0];
        env.set_base_state(0, &base);
        let terminated = (0..100).any(|_| {
            batch.clear();
            env.step(&[0.0; 12], &mut batch).unwrap();
            batch.terminated[0]
        });
        assert!(terminated, "a 4 m/s sideways push did not knock it over");
    }

    #[test]
    fn same_seed_same_trajectory_with_randomization() {
        let run = |seed: u64| {
            let mut env = env(AnymalConfig::default(), 3, seed);
            let mut batch = StepBatch::new(&env.info().layouts);
            let actions: Vec<f32> = (0..36).map(|i| ((i as f32) * 0.37).sin() * 0.3).collect();
            for _ in 0..60 {
                env.step(&actions, &mut batch).unwrap();
            }
            batch
        };
        let (a, b, c) = (run(5), run(5), run(6));
        assert_eq!(a, b);
        assert_ne!(a.obs, c.obs);
    }

    #[test]
    fn commands_are_resampled_every_period() {
        let config = AnymalConfig { command_period_steps: 10, ..still() };
        let mut env = env(config, 1, 3);
        let mut batch = StepBatch::new(&env.info().layouts);
        for _ in 0..25 {
            env.step(&[0.0; 12], &mut batch).unwrap();
        }
        let commands: Vec<&[f32]> = (0..25).map(|i| batch.get(i).unwrap().command).collect();
        assert!(commands[..10].iter().all(|c| *c == commands[0]));
        assert!(commands[10..20].iter().all(|c| *c == commands[10]));
        assert_ne!(commands[0], commands[10]);
        assert_ne!(commands[10], commands[20]);
        assert!(commands.iter().all(|c| c.iter().all(|x| x.abs() <= 1.0)));
    }

    #[test]
    fn randomization_changes_mass_and_start() {
        let mut env = env(AnymalConfig::default(), 8, 1);
        let mut batch = StepBatch::new(&env.info().layouts);
        env.step(&[0.0; 96], &mut batch).unwrap();
        let masses: Vec<f32> = (0..8).map(|e| env.robot_mass(e).unwrap()).collect();
        assert!(masses.iter().all(|m| (45.0..=55.0).contains(m)), "{masses:?}");
        assert!(masses.iter().any(|m| (m - 50.0).abs() > 0.5), "{masses:?}");
        let yaws: Vec<f32> = (0..8).map(|e| env.base_state(e).unwrap().rotation[2]).collect();
        assert!(yaws.iter().any(|z| z.abs() > 0.2), "{yaws:?}");
    }
}
