//! `arm_reach`: a fixed-base 7-joint arm (robot: `robots/arm7.urdf`, Franka-Panda-like)
//! brings its tool centre point (TCP) frame to a commanded pose, position and orientation
//! (paper Tables S2-S6, manipulation; Isaac Lab's Franka reach environment).
//!
//! Joints (7): `arm_joint1` .. `arm_joint7`. Default pose q0 ([`ARM_DEFAULT_POSE`]): the TCP
//! about 0.43 m ahead of and 0.21 m above the base, pointing down. PD on every joint: Kp 400,
//! Kd 10 (joints 1-4), Kp 30, Kd 0.5 (joints 5-7), effort limits 87 / 12 N m (URDF). Isaac
//! Lab simulates the Franka without gravity and Kp 80; here gravity is on, and at Kp 80 the
//! outstretched arm would sag by about 0.3 rad at the shoulder (about 25 N m of gravity
//! torque), so joints 1-4 are 5 times stiffer (the sag is about 0.1 rad at joint 2). The Kd
//! are small because they were chosen while the PD was explicit, at which 20 on joints 1-4
//! and 3 on 5-7 oscillated at 200 Hz; the drives are implicit now (`crate::sim`).
//!
//! - Action 7 = joint position targets, q* = q0 + 0.5 a rad.
//! - World-model state 30 = joint positions relative to q0 (7, rad), joint velocities
//!   (7, rad/s), joint torques during the last physics substep (7, N m), TCP position
//!   (3, m, base frame = world frame: the base is fixed at the origin), and the TCP frame's
//!   x and z axes (3 + 3, unit vectors in the base frame: the first and last columns of its
//!   rotation matrix, a representation without a quaternion's sign flip; the z axis points
//!   out of the flange).
//! - Privileged 3 = elbow position (3, m; the origin of `link4`), no contact flags.
//! - Command 7 = target TCP pose: position (3, m), uniform in x [0.35, 0.65],
//!   y [-0.2, 0.2], z [0.15, 0.5] (Isaac Lab's ranges), and orientation as a unit
//!   quaternion (w, x, y, z) from roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll), as Isaac
//!   Lab's `UniformPoseCommand`): roll 0, pitch pi (the TCP z axis points down), yaw
//!   uniform in [-1.0, 1.0] rad (see below); resampled every 4 s; 12 s episodes (600 steps).
//! - Policy observation 44 = state 30, command 7, last action 7.
//! - Termination: only a non-finite state.
//! - Reward (Isaac Lab reach), each term times its weight, summed, times dt, with
//!   e = |p_tcp - p_cmd| (m) and the orientation error theta = the angle of
//!   R_cmd^T R_tcp (rad, in [0, pi]; Isaac Lab's `quat_error_magnitude`):
//!   | term | value | weight |
//!   |---|---|---|
//!   | `tcp_position_error` | e | -0.2 |
//!   | `tcp_position_fine` | 1 - tanh(e / 0.1) | 0.1 |
//!   | `tcp_orientation_error` | theta | -0.1 |
//!   | `action_rate` | sum (a_t - a_{t-1})^2 | -1e-4 |
//!   | `joint_vel` | sum qdot^2 | -1e-4 |
//!
//!   The axes are re-orthonormalized before theta is taken, so that a world model's
//!   predicted (not exactly orthonormal) axes are scored the same way.
//! - Yaw range: Isaac Lab draws yaw in [-pi, pi] for the Franka, whose policy actions are
//!   not clipped. Here every actor clips a to [-1, 1], so each joint reaches q0 +- 0.5 rad
//!   and the flange turns about +-0.5 rad on joint 7 (more with joints 1 and 5): commands
//!   beyond about +-1 rad of yaw would be unreachable. `command_rpy` sets the ranges.
//! - Reward state: `[a_{t-1} (7)]`.
//! - Randomization: joint positions q0 + U(-0.1, 0.1) rad at a reset (Isaac Lab scales them
//!   by U(0.5, 1.5)); no pushes, no friction or mass changes.
//!
//! Its data-collection policy is [`crate::ReachExploration`]: random joint-space commands
//! tracked by the PD controllers.

use rand::{Rng, RngCore};

use super::evaluation::{EvaluationSpec, Measure};
use super::rotation::{frame_from_axes, quat_from_rpy, quat_to_matrix, rotation_angle_between};
use super::{weighted_reward, ActuatorRole, JointRole, Layout, RewardOutput, RewardState, RewardTerm};
use super::{Sensors, SimTask, Task, TaskLayouts};
use crate::sim::TrackedPoint;

/// Number of joints.
pub(crate) const ARM_NUM_JOINTS: usize = 7;

/// Joint names in joint-vector order.
pub(crate) const ARM_JOINTS: [&str; ARM_NUM_JOINTS] =
    ["arm_joint1", "arm_joint2", "arm_joint3", "arm_joint4", "arm_joint5", "arm_joint6", "arm_joint7"];

/// Default joint positions q0 (rad).
pub(crate) const ARM_DEFAULT_POSE: [f32; ARM_NUM_JOINTS] = [0.0, 0.3, 0.0, -2.0, 0.0, 0.84, 0.785];

/// Reward terms of `arm_reach`, in [`RewardOutput::terms`] order.
pub(crate) const ARM_REWARD_TERMS: [RewardTerm; 5] = [
    RewardTerm { name: "tcp_position_error", weight: -0.2 },
    RewardTerm { name: "tcp_position_fine", weight: 0.1 },
    RewardTerm { name: "tcp_orientation_error", weight: -0.1 },
    RewardTerm { name: "action_rate", weight: -1e-4 },
    RewardTerm { name: "joint_vel", weight: -1e-4 },
];

/// The TCP: 0.21 m along the flange axis of `link7`.
const TCP: ([f32; 3], &str) = ([0.0, 0.0, 0.21], "link7");

/// The TCP frame is `link7`'s turned by this angle about the flange axis (rad; the Panda's
/// hand frame is turned -pi/4 from its flange the same way), so that at the default pose its
/// x axis points along -x of the base: yaw 0 with pitch pi.
const TCP_YAW: f32 = -std::f32::consts::FRAC_PI_4;

/// Tracked points, in [`Sensors::points`] order: the TCP, the TCP plus 1 m along the TCP
/// frame's x axis and along its z axis (their differences to the TCP are the axes: the
/// link is rigid), the elbow.
mod point {
    pub(crate) const TCP: usize = 0;
    pub(crate) const TCP_PLUS_X: usize = 1;
    pub(crate) const TCP_PLUS_Z: usize = 2;
    pub(crate) const ELBOW: usize = 3;
}

/// Index ranges of the world-model state of an arm with `n` joints (the [`obs`] constants
/// are those of the built-in 7-joint arm).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ArmIndex {
    /// Actuated joints.
    pub(crate) n: usize,
}

impl ArmIndex {
    /// Joint positions relative to q0 (rad).
    pub(crate) fn joint_pos(self) -> std::ops::Range<usize> {
        0..self.n
    }
    /// Joint velocities (rad/s).
    pub(crate) fn joint_vel(self) -> std::ops::Range<usize> {
        self.n..2 * self.n
    }
    /// Joint torques (N m).
    pub(crate) fn joint_torque(self) -> std::ops::Range<usize> {
        2 * self.n..3 * self.n
    }
    /// TCP position (m).
    pub(crate) fn tcp_pos(self) -> std::ops::Range<usize> {
        3 * self.n..3 * self.n + 3
    }
    /// TCP frame x axis (unit vector).
    pub(crate) fn tcp_axis_x(self) -> std::ops::Range<usize> {
        3 * self.n + 3..3 * self.n + 6
    }
    /// TCP frame z axis (unit vector, out of the flange).
    pub(crate) fn tcp_axis_z(self) -> std::ops::Range<usize> {
        3 * self.n + 6..3 * self.n + 9
    }
}

/// Index ranges of the world-model state.
pub mod obs {
    use std::ops::Range;
    /// Joint positions relative to q0 (rad).
    #[cfg(test)]
    pub(crate) const JOINT_POS: Range<usize> = 0..7;
    /// Joint velocities (rad/s).
    #[cfg(test)]
    pub(crate) const JOINT_VEL: Range<usize> = 7..14;
    /// TCP position (m).
    pub const TCP_POS: Range<usize> = 21..24;
    /// TCP frame x axis (unit vector).
    pub const TCP_AXIS_X: Range<usize> = 24..27;
    /// TCP frame z axis (unit vector, out of the flange).
    pub const TCP_AXIS_Z: Range<usize> = 27..30;
}

/// Index ranges of the command.
pub(crate) mod cmd {
    use std::ops::Range;
    /// Target TCP position (m).
    pub(crate) const POS: Range<usize> = 0..3;
    /// Target TCP orientation, unit quaternion (w, x, y, z).
    pub(crate) const QUAT: Range<usize> = 3..7;
}

/// Settings of `arm_reach` (defaults as documented in the module).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmReachConfig {
    /// Kp, Kd of joints 1-4 (default: 400, 10).
    pub shoulder_gains: [f32; 2],
    /// Kp, Kd of joints 5-7 (default: 30, 0.5).
    pub wrist_gains: [f32; 2],
    /// Target change per unit action (default: 0.5 rad).
    pub action_scale: f32,
    /// Episode length (default: 600 steps = 12 s).
    pub episode_steps: usize,
    /// Steps between command resamplings (default: 200 = 4 s).
    pub command_period_steps: u32,
    /// Command box, min and max corner (m).
    pub command_box: [[f32; 3]; 2],
    /// Ranges of the commanded roll, pitch, yaw (rad; default: [0, 0], [pi, pi], [-1, 1]).
    pub command_rpy: [[f32; 2]; 3],
    /// Half-width of the joint offsets at a reset (default: 0.1 rad; 0: start at q0).
    pub reset_joint_offset: f32,
    /// The 7 actuated joints, base to flange (default: [`ARM_JOINTS`]).
    pub joints: Vec<String>,
    /// q0, in the order of `joints` (default: [`ARM_DEFAULT_POSE`]).
    pub default_pose: Vec<f32>,
    /// The link carrying the TCP (default: `link7`).
    pub tcp_link: String,
    /// The TCP in that link's frame (default: 0.21 m along its z axis).
    pub tcp_offset: [f32; 3],
    /// The TCP frame's orientation in the link's frame as roll, pitch, yaw (rad, URDF
    /// convention; default: yaw -pi/4, see the module docs).
    pub tcp_rpy: [f32; 3],
    /// The link whose origin is the privileged elbow position (default: `link4`).
    pub elbow_link: String,
    /// Effort limits per joint in place of the URDF's (default: the URDF's).
    pub effort_limits: Option<Vec<f32>>,
}

impl ArmReachConfig {
    /// These settings with a binding's names and numbers (6 or more joints, base to flange;
    /// the last three are the wrist).
    pub(crate) fn with_binding(mut self, b: &crate::binding::RobotBinding) -> Result<Self, crate::ActorError> {
        if !b.joints.is_empty() {
            if b.joints.len() < 6 {
                return Err(b.error(
                    "joints",
                    format!("has {} entries; arm_reach needs 6 or more, base to flange", b.joints.len()),
                ));
            }
            self.joints.clone_from(&b.joints);
            if b.default_pose.is_none() && b.joints.len() != ARM_NUM_JOINTS {
                return Err(b.error("default_pose", "is needed for an arm of other than 7 joints"));
            }
        }
        let n = self.joints.len();
        b.check_len("default_pose", b.default_pose.as_deref(), n)?;
        b.check_len("effort_limits", b.effort_limits.as_deref(), n)?;
        for (key, given) in [
            ("feet", b.feet.is_some()),
            ("base_link", b.base_link.is_some()),
            ("undesired_contacts", b.undesired_contacts.is_some()),
        ] {
            if given {
                return Err(b.error(key, "arm_reach has no such role (a fixed-base arm)"));
            }
        }
        if let Some(v) = &b.default_pose {
            self.default_pose.clone_from(v);
        }
        if let Some(kp) = b.kp {
            (self.shoulder_gains[0], self.wrist_gains[0]) = (kp, kp);
        }
        if let Some(kd) = b.kd {
            (self.shoulder_gains[1], self.wrist_gains[1]) = (kd, kd);
        }
        self.action_scale = b.action_scale.unwrap_or(self.action_scale);
        self.effort_limits = b.effort_limits.clone().or(self.effort_limits);
        if let Some(l) = &b.end_effector {
            self.tcp_link.clone_from(l);
        }
        self.tcp_offset = b.end_effector_offset.unwrap_or(self.tcp_offset);
        self.tcp_rpy = b.end_effector_rpy.unwrap_or(self.tcp_rpy);
        if let Some(l) = &b.elbow {
            self.elbow_link.clone_from(l);
        }
        Ok(self)
    }
}

impl Default for ArmReachConfig {
    fn default() -> Self {
        Self {
            shoulder_gains: [400.0, 10.0],
            wrist_gains: [30.0, 0.5],
            action_scale: 0.5,
            episode_steps: 600,
            command_period_steps: 200,
            command_box: [[0.35, -0.2, 0.15], [0.65, 0.2, 0.5]],
            command_rpy: [[0.0, 0.0], [std::f32::consts::PI, std::f32::consts::PI], [-1.0, 1.0]],
            reset_joint_offset: 0.1,
            joints: ARM_JOINTS.iter().map(|j| (*j).to_owned()).collect(),
            default_pose: ARM_DEFAULT_POSE.to_vec(),
            tcp_link: TCP.1.to_owned(),
            tcp_offset: TCP.0,
            tcp_rpy: [0.0, 0.0, TCP_YAW],
            elbow_link: "link4".to_owned(),
            effort_limits: None,
        }
    }
}

/// The layouts of `arm_reach` for an arm of `n` joints (7: the built-in arm's).
pub(crate) fn arm_reach_layouts(n: usize) -> TaskLayouts {
    let observation = Layout::new(&[
        ("joint_pos", n, "rad"),
        ("joint_vel", n, "rad/s"),
        ("joint_torque", n, "N m"),
        ("tcp_pos", 3, "m"),
        ("tcp_axis_x", 3, "1"),
        ("tcp_axis_z", 3, "1"),
    ]);
    let action = Layout::new(&[("joint_pos_target", n, "1")]);
    let privileged = Layout::new(&[("elbow_pos", 3, "m")]);
    let command = Layout::new(&[("command_tcp_pos", 3, "m"), ("command_tcp_quat", 4, "1")]);
    let mut layouts = TaskLayouts::new(observation, action, privileged, command, Vec::new());
    layouts.policy_observation = Layout::new(&[
        ("joint_pos", n, "rad"),
        ("joint_vel", n, "rad/s"),
        ("joint_torque", n, "N m"),
        ("tcp_pos", 3, "m"),
        ("tcp_axis_x", 3, "1"),
        ("tcp_axis_z", 3, "1"),
        ("command_tcp_pos", 3, "m"),
        ("command_tcp_quat", 4, "1"),
        ("last_joint_pos_target", n, "1"),
    ]);
    layouts
}

/// The `arm_reach` task.
#[derive(Debug, Clone)]
pub struct ArmReach {
    config: ArmReachConfig,
    ix: ArmIndex,
    layouts: TaskLayouts,
    joints: Vec<JointRole>,
    points: Vec<TrackedPoint>,
}

impl Default for ArmReach {
    fn default() -> Self {
        Self::new(ArmReachConfig::default())
    }
}

impl ArmReach {
    /// The task with the given settings.
    pub fn new(config: ArmReachConfig) -> Self {
        let joints = config
            .joints
            .iter()
            .zip(config.default_pose.iter().copied())
            .enumerate()
            .map(|(i, (name, q0))| {
                // The last three joints are the wrist.
                let [kp, kd] = if i + 3 < config.joints.len() { config.shoulder_gains } else { config.wrist_gains };
                JointRole {
                    joint: name.clone(),
                    actuator: Some(ActuatorRole {
                        kp,
                        kd,
                        default_position: q0,
                        action_scale: config.action_scale,
                        wrap_error: false,
                        armature: 0.0,
                        effort_limit: config.effort_limits.as_ref().and_then(|e| e.get(i).copied()),
                    }),
                }
            })
            .collect();
        // The TCP, and 1 m along the TCP frame's x and z axes (columns of its rotation).
        let [x, y, z] = config.tcp_offset;
        let [roll, pitch, yaw] = config.tcp_rpy;
        let r = quat_to_matrix(&quat_from_rpy(roll, pitch, yaw));
        let tcp = &config.tcp_link;
        let points = vec![
            TrackedPoint { link: tcp.clone(), local: config.tcp_offset },
            TrackedPoint { link: tcp.clone(), local: [x + r[0][0], y + r[1][0], z + r[2][0]] },
            TrackedPoint { link: tcp.clone(), local: [x + r[0][2], y + r[1][2], z + r[2][2]] },
            TrackedPoint { link: config.elbow_link.clone(), local: [0.0; 3] },
        ];
        let ix = ArmIndex { n: config.joints.len() };
        Self { layouts: arm_reach_layouts(ix.n), ix, config, joints, points }
    }

    /// The settings.
    #[cfg(test)]
    pub(crate) fn config(&self) -> &ArmReachConfig {
        &self.config
    }
}

/// The arm's evaluation: 16 episodes of 8 s (two commanded poses each), the whole episode
/// judged; the score is the reward's position kernel 1 - tanh(e / 0.1) (Isaac Lab's reach),
/// with the position and orientation errors beside it; success from 0.8 (e of about 2 cm).
pub(crate) const ARM_EVALUATION: EvaluationSpec = EvaluationSpec {
    episodes: 16,
    seconds: 8.0,
    judged_seconds: 8.0,
    measures: &[
        Measure { name: "position_tracking", unit: "1" },
        Measure { name: "position_error", unit: "m" },
        Measure { name: "orientation_error", unit: "rad" },
    ],
    success_score: 0.8,
};

/// The TCP's position error e = |p_tcp - p_cmd| (m) and orientation error, the angle of
/// R_cmd^T R_tcp (rad), at o_{t+1}.
fn pose_errors(ix: ArmIndex, next_obs: &[f32], command: &[f32]) -> (f32, f32) {
    let error =
        next_obs[ix.tcp_pos()].iter().zip(&command[cmd::POS]).map(|(p, c)| (p - c) * (p - c)).sum::<f32>().sqrt();
    let theta = rotation_angle_between(
        &quat_to_matrix(&command[cmd::QUAT]),
        &frame_from_axes(&next_obs[ix.tcp_axis_x()], &next_obs[ix.tcp_axis_z()]),
    );
    (error, theta)
}

impl Task for ArmReach {
    fn name(&self) -> &str {
        "arm_reach"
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
        &ARM_REWARD_TERMS
    }

    fn new_reward_state(&self) -> RewardState {
        RewardState { values: vec![0.0; self.ix.n] }
    }

    fn reward(
        &self,
        state: &mut RewardState,
        _obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        _next_privileged: &[f32],
        command: &[f32],
    ) -> RewardOutput {
        let n = self.ix.n;
        if state.values.len() < n {
            state.values.resize(n, 0.0);
        }
        let (error, theta) = pose_errors(self.ix, next_obs, command);
        let action_rate: f32 = action.iter().zip(&state.values).map(|(a, p)| (a - p) * (a - p)).sum();
        let joint_vel: f32 = next_obs[self.ix.joint_vel()].iter().map(|v| v * v).sum();
        let values = [error, 1.0 - (error / 0.1).tanh(), theta, action_rate, joint_vel];
        state.values[..n].copy_from_slice(&action[..n]);
        let terminated = next_obs.iter().any(|x| !x.is_finite());
        weighted_reward(self.dt(), &ARM_REWARD_TERMS, &values, terminated)
    }

    fn sample_command(&self, rng: &mut dyn RngCore) -> Vec<f32> {
        let [lo, hi] = self.config.command_box;
        let mut command: Vec<f32> = (0..3).map(|i| rng.random_range(lo[i]..=hi[i])).collect();
        let [roll, pitch, yaw] = self.config.command_rpy.map(|[lo, hi]| rng.random_range(lo..=hi.max(lo)));
        command.extend(quat_from_rpy(roll, pitch, yaw));
        command
    }

    fn evaluation(&self) -> EvaluationSpec {
        ARM_EVALUATION
    }

    fn measure(&self, next_obs: &[f32], _next_privileged: &[f32], command: &[f32], out: &mut [f32]) {
        let (position, orientation) = pose_errors(self.ix, next_obs, command);
        out[0] = 1.0 - (position / 0.1).tanh();
        out[1] = position;
        out[2] = orientation;
    }
}

impl SimTask for ArmReach {
    fn joints(&self) -> &[JointRole] {
        &self.joints
    }

    fn tracked_points(&self) -> &[TrackedPoint] {
        &self.points
    }

    fn reset_state(&self, rng: &mut dyn RngCore, q: &mut [f32], qdot: &mut [f32]) {
        let w = self.config.reset_joint_offset;
        for ((q, qd), &q0) in q.iter_mut().zip(qdot.iter_mut()).zip(&self.config.default_pose) {
            *q = if w > 0.0 { q0 + rng.random_range(-w..=w) } else { q0 };
            *qd = 0.0;
        }
    }

    fn observe(&self, sensors: &Sensors<'_>, obs: &mut [f32], privileged: &mut [f32]) {
        let ix = self.ix;
        for (j, q0) in self.config.default_pose.iter().enumerate() {
            obs[ix.joint_pos().start + j] = sensors.q[j] - q0;
            obs[ix.joint_vel().start + j] = sensors.qdot[j];
            obs[ix.joint_torque().start + j] = sensors.effort[j];
        }
        let tcp = sensors.points[point::TCP];
        obs[ix.tcp_pos()].copy_from_slice(&tcp);
        for (axis, tip) in [(ix.tcp_axis_x(), point::TCP_PLUS_X), (ix.tcp_axis_z(), point::TCP_PLUS_Z)] {
            for (o, (t, p)) in obs[axis].iter_mut().zip(sensors.points[tip].iter().zip(tcp)) {
                *o = t - p;
            }
        }
        privileged[..3].copy_from_slice(&sensors.points[point::ELBOW]);
    }

    fn command_period_steps(&self) -> Option<u32> {
        Some(self.config.command_period_steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;
    use crate::step_batch::StepBatch;
    use crate::urdf::{LoadOptions, RobotModel};
    use crate::vec_env::VecEnv;
    use rand::SeedableRng;
    use std::path::Path;

    fn env(config: ArmReachConfig, num_envs: usize, seed: u64) -> VecEnv {
        let urdf = include_str!("../../robots/arm7.urdf");
        let model = RobotModel::from_str(urdf, "builtin:arm7", Path::new("."), LoadOptions::default()).unwrap();
        VecEnv::new(&model, Box::new(ArmReach::new(config)), num_envs, seed).unwrap()
    }

    #[test]
    fn layouts_index_by_index() {
        let l = arm_reach_layouts(ARM_NUM_JOINTS);
        let got: Vec<(&str, usize, usize)> =
            l.observation.fields.iter().map(|f| (f.name.as_str(), f.offset, f.size)).collect();
        assert_eq!(
            got,
            [
                ("joint_pos", 0, 7),
                ("joint_vel", 7, 7),
                ("joint_torque", 14, 7),
                ("tcp_pos", 21, 3),
                ("tcp_axis_x", 24, 3),
                ("tcp_axis_z", 27, 3)
            ]
        );
        let got: Vec<(&str, usize, usize)> =
            l.command.fields.iter().map(|f| (f.name.as_str(), f.offset, f.size)).collect();
        assert_eq!(got, [("command_tcp_pos", 0, 3), ("command_tcp_quat", 3, 4)]);
        assert_eq!((l.observation.dim, l.action.dim, l.privileged.dim, l.command.dim), (30, 7, 3, 7));
        assert_eq!(l.policy_observation.dim, 44);
        let t = ArmReach::default();
        let o: Vec<f32> = (0..30).map(|i| i as f32).collect();
        let command: Vec<f32> = (100..107).map(|i| i as f32).collect();
        let mut pobs = [0.0; 44];
        t.policy_observation(&o, &command, &[200.0; 7], &mut pobs);
        assert_eq!(&pobs[..30], o.as_slice());
        assert_eq!(&pobs[30..37], command.as_slice());
        assert_eq!(&pobs[37..], &[200.0; 7]);
    }

    /// A state whose TCP sits at `pos` with the frame of roll 0, pitch pi, yaw `yaw`.
    fn state_with_tcp(pos: [f32; 3], yaw: f32) -> Vec<f32> {
        let r = quat_to_matrix(&quat_from_rpy(0.0, std::f32::consts::PI, yaw));
        let mut o = vec![0.0; 30];
        o[obs::TCP_POS].copy_from_slice(&pos);
        o[obs::TCP_AXIS_X].copy_from_slice(&[r[0][0], r[1][0], r[2][0]]);
        o[obs::TCP_AXIS_Z].copy_from_slice(&[r[0][2], r[1][2], r[2][2]]);
        o
    }

    #[test]
    fn each_reward_term_on_hand_built_states() {
        let t = ArmReach::default();
        let mut state = t.new_reward_state();
        let o = vec![0.0; 30];
        // TCP 0.05 m below the target, turned 0.25 rad about the vertical from it.
        let mut next = state_with_tcp([0.5, 0.1, 0.3], 0.45);
        next[obs::JOINT_VEL.start + 2] = 2.0;
        let mut command = vec![0.5, 0.1, 0.35];
        command.extend(quat_from_rpy(0.0, std::f32::consts::PI, 0.2));
        let mut action = [0.0; 7];
        action[6] = -0.5;
        let out = t.reward(&mut state, &o, &action, &next, &[0.0; 3], &command);
        let dt = 0.02f32;
        let want =
            [dt * -0.2 * 0.05, dt * 0.1 * (1.0 - 0.5f32.tanh()), dt * -0.1 * 0.25, dt * -1e-4 * 0.25, dt * -1e-4 * 4.0];
        for (i, w) in want.iter().enumerate() {
            assert!((out.terms[i] - w).abs() < 1e-6, "{}: {} != {w}", ARM_REWARD_TERMS[i].name, out.terms[i]);
        }
        assert!((out.terms.iter().sum::<f32>() - out.reward).abs() < 1e-7 && !out.terminated);
        assert_eq!(state.values, action.to_vec());
        // The TCP upside down (z up instead of down) is pi away from the command.
        let mut flipped = state_with_tcp([0.5, 0.1, 0.35], 0.2);
        for v in &mut flipped[obs::TCP_AXIS_Z] {
            *v = -*v;
        }
        for v in &mut flipped[obs::TCP_AXIS_X] {
            *v = -*v;
        }
        let out = t.reward(&mut state, &o, &action, &flipped, &[0.0; 3], &command);
        assert!((out.terms[2] - dt * -0.1 * std::f32::consts::PI).abs() < 1e-4, "{}", out.terms[2]);
    }

    #[test]
    fn commands_are_down_pointing_poses_in_the_box() {
        let t = ArmReach::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        for _ in 0..200 {
            let c = t.sample_command(&mut rng);
            assert_eq!(c.len(), 7);
            let [lo, hi] = t.config().command_box;
            assert!((0..3).all(|i| c[i] >= lo[i] && c[i] <= hi[i]), "{c:?}");
            let r = quat_to_matrix(&c[cmd::QUAT]);
            assert!((r[2][2] + 1.0).abs() < 1e-5, "the TCP z axis points down: {r:?}");
            let yaw = (-r[1][0]).atan2(-r[0][0]);
            assert!(yaw.abs() <= 1.0 + 1e-5, "yaw {yaw}");
        }
    }

    #[test]
    fn holds_its_default_pose_for_20_s() {
        let config = ArmReachConfig { reset_joint_offset: 0.0, episode_steps: 1100, ..ArmReachConfig::default() };
        let mut env = env(config, 1, 0);
        let mut batch = StepBatch::new(&env.info().layouts);
        let mut tcp = Vec::new();
        for _ in 0..1000 {
            batch.clear();
            env.step(&[0.0; 7], &mut batch).unwrap();
            let row = batch.get(0).unwrap();
            assert!(!row.terminated && !row.truncated);
            tcp.push(row.next_obs[obs::TCP_POS].to_vec());
            let (x, z) = (&row.next_obs[obs::TCP_AXIS_X], &row.next_obs[obs::TCP_AXIS_Z]);
            let norm = |v: &[f32]| v.iter().map(|a| a * a).sum::<f32>().sqrt();
            let along: f32 = x.iter().zip(z).map(|(a, b)| a * b).sum();
            assert!((norm(x) - 1.0).abs() < 1e-4 && (norm(z) - 1.0).abs() < 1e-4 && along.abs() < 1e-4, "{x:?} {z:?}");
            if row.step >= 100 {
                // The default pose points the TCP down (within the gravity sag).
                assert!(z[2] < -0.95, "TCP z axis {z:?}");
            }
            if row.step >= 100 {
                // Within 0.12 rad of q0 (gravity sag), at rest.
                assert!(row.next_obs[obs::JOINT_POS].iter().all(|q| q.abs() < 0.12), "{:?}", row.next_obs);
                assert!(row.next_obs[obs::JOINT_VEL].iter().all(|v| v.abs() < 0.05), "{:?}", row.next_obs);
            }
        }
        // The TCP does not drift after settling, and sits ahead of the base, above the ground.
        let drift: f32 = tcp[100].iter().zip(&tcp[999]).map(|(a, b)| (a - b).abs()).sum();
        assert!(drift < 2e-3, "drift {drift} m");
        assert!(tcp[999][0] > 0.3 && tcp[999][2] > 0.1, "tcp {:?}", tcp[999]);
    }

    #[test]
    fn a_commanded_joint_move_moves_the_tcp_and_same_seed_same_trajectory() {
        let run = |seed: u64| {
            let mut env = env(ArmReachConfig::default(), 2, seed);
            let mut batch = StepBatch::new(&env.info().layouts);
            let mut actions = [0.0; 14];
            actions[1] = 0.4; // joint 2 of env 0 tilts the arm forward and down
            for _ in 0..100 {
                env.step(&actions, &mut batch).unwrap();
            }
            batch
        };
        let (a, b, c) = (run(4), run(4), run(5));
        assert_eq!(a, b);
        assert_ne!(a.obs, c.obs);
        let first = a.get(0).unwrap().next_obs[obs::TCP_POS].to_vec();
        let last = a.get(a.len() - 2).unwrap().next_obs[obs::TCP_POS].to_vec();
        assert!(first[2] - last[2] > 0.05, "the TCP went down: {first:?} -> {last:?}");
    }

    #[test]
    fn turning_the_flange_turns_the_measured_tcp_frame() {
        // Joint 7 turns the flange (pointing down) by +0.5 rad: the TCP yaw about the world
        // vertical goes by -0.5 rad from the default pose's 0.
        let config = ArmReachConfig { reset_joint_offset: 0.0, ..ArmReachConfig::default() };
        let t = ArmReach::new(config.clone());
        let mut env = env(config, 1, 0);
        let mut batch = StepBatch::new(&env.info().layouts);
        let mut action = [0.0; 7];
        action[6] = 1.0;
        for _ in 0..100 {
            batch.clear();
            env.step(&action, &mut batch).unwrap();
        }
        let next = batch.get(0).unwrap().next_obs.to_vec();
        let theta = |yaw: f32| {
            let mut command = next[obs::TCP_POS].to_vec();
            command.extend(quat_from_rpy(0.0, std::f32::consts::PI, yaw));
            let mut state = t.new_reward_state();
            let out = t.reward(&mut state, &next, &action, &next, &[0.0; 3], &command);
            out.terms[2] / (t.dt() as f32 * -0.1)
        };
        // 0.08 rad of the error is the gravity sag's tilt.
        assert!(theta(-0.5) < 0.15, "error to yaw -0.5: {}", theta(-0.5));
        assert!(theta(0.0) > 0.4 && theta(0.5) > 0.9, "errors to yaw 0, +0.5: {} {}", theta(0.0), theta(0.5));
    }
}
