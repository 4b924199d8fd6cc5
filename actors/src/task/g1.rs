//! `g1_velocity`: velocity tracking on flat ground for a Unitree-G1-like humanoid (robot:
//! `robots/g1.urdf`), after paper Tables S2-S6 (G1 column) and Isaac Lab's G1 velocity task.
//!
//! Joints (29), in the order of every joint vector ([`G1_JOINTS`]): left leg (hip pitch,
//! hip roll, hip yaw, knee, ankle pitch, ankle roll), right leg (same), waist (yaw, roll,
//! pitch), left arm (shoulder pitch, shoulder roll, shoulder yaw, elbow, wrist roll, wrist
//! pitch, wrist yaw), right arm (same). Default pose q0 ([`G1_DEFAULT_POSE`], Isaac Lab's G1
//! start pose): hip pitch -0.2, knee 0.42, ankle pitch -0.23, shoulder pitch 0.35, shoulder
//! roll +-0.16 (outwards), elbow 0.87 rad, all else 0.
//!
//! PD gains per joint group ([`G1Config::gains`]; Kp N m/rad, Kd N m s/rad):
//! | group | Kp | Kd | Isaac Lab G1 |
//! |---|---|---|---|
//! | hip pitch | 200 | 5 | 200 / 5 |
//! | hip roll, hip yaw | 300 | 5 | 150 / 5 |
//! | knee | 300 | 5 | 200 / 5 |
//! | ankle pitch, roll | 300 | 3 | 20 / 2 |
//! | waist | 200 | 5 | 200 / 5 |
//! | shoulders, elbow | 40 | 2 | 40 / 10 |
//! | wrists | 20 | 0.5 | 40 / 10 |
//!
//! The ankles and hip rolls are stiffer than Isaac Lab's because under PD alone (no balance
//! controller) the standing robot is an inverted pendulum on its ankle springs: gravity
//! tips it with a stiffness of about m g h = 34 kg * 9.81 * 0.65 m = 220 N m/rad in pitch,
//! and in roll the legs sway as a parallelogram against hip roll and ankle roll together.
//! The knees are stiffer because at Kp 200 they sag under the standing load far enough to
//! put the centre of mass near the heel edge of the foot (the sole reaches 6.5 cm behind the
//! ankle and 13.5 cm in front of it), and a randomized robot rolls over its heel. The arm
//! gains keep Isaac Lab's stiffness with less damping, chosen when the PD was explicit and
//! a Kd of 10 on the light forearm and hand was unstable. The example `g1_falls`
//! (`cargo run --release -p rwm-actors --example g1_falls`) prints per environment what
//! ended each episode, when, and the tilt; `G1_GAINS=knee=200/5` sets other gains.
//!
//! Physics runs at 50 Hz, one step per 20 ms control step, with 1 rapier solver iteration
//! of 8 PGS sweeps and friction in the penetration pass ([`G1Config::substeps`],
//! [`G1Config::solver`]): the drives are implicit (rapier's joint motors,
//! [`crate::sim::SimWorld::set_joint_drive`]) and stable at any rate, and what the coarse
//! step needs is the extra PGS sweeps and friction in the penetration pass, without which
//! feet slip. `rwm bench sim` gives the speed.
//!
//! - Action 29 = joint position targets, q* = q0 + 0.5 a rad.
//! - World-model state 96 = base linear velocity (3, m/s, base frame), base angular velocity
//!   (3, rad/s, base frame), projected gravity (3), joint positions relative to q0 (29, rad),
//!   joint velocities (29, rad/s), joint torques the drives applied at the end of the step (29, N m).
//! - Privileged 30 = body contacts (26 flags: force against the ground > 1 N, for the links
//!   of [`G1_CONTACT_LINKS`]: every link but the two ankle-pitch links and the two feet),
//!   foot height (2, m: height of the centre of each sole above the ground, 0 when flat on
//!   it; left, right), foot velocity (2, m/s: horizontal speed of the sole centre).
//! - Command 3 = (v_x, v_y) m/s and w_z rad/s, resampled every 10 s, standing with
//!   probability 0.02: uniform in Isaac Lab's G1 ranges, v_x in [0, 1], v_y in [-0.5, 0.5],
//!   w_z in [-1, 1] (`g1_velocity`), or in [-1, 1] for all three as the paper's
//!   velocity tasks (`g1_velocity_table_s6`).
//! - Policy observation 99 = lin vel 3, ang vel 3, gravity 3, command 3, joint pos 29,
//!   joint vel 29, last action 29.
//! - Termination: any body contact (a non-foot link touches the ground; measured by the
//!   simulator, [`SimTask::body_terminated`]) or a non-finite state.
//! - Reward: one of two sets ([`G1Rewards`]), each term times its weight, summed, times dt.
//!   `g1_velocity` uses Isaac Lab's G1 flat velocity task ([`G1_ISAAC_LAB_TERMS`]): the
//!   tracking terms, a single-stance reward that makes the robot step, the fall penalty and
//!   light regularizers. Its terms beyond Table S6's:
//!   | term | value | weight |
//!   |---|---|---|
//!   | `feet_air_time_biped` | while exactly one foot is down, and its last touch-down followed the other foot's: min(its stance time, the other's air time), at most 0.4 s, if \|c_xy\| > 0.1 | 0.75 |
//!   | `feet_slide` | sum over feet that are down of the sole's horizontal speed | -0.1 |
//!
//!   and track_ang_vel_z 1.0, lin_vel_z -0.2, ang_vel_xy -0.05, joint_torque -2e-6,
//!   joint_acc -1e-7, action_rate -0.005, flat_orientation -1.0, joint_deviation -0.1,
//!   termination -200 (Isaac Lab applies torque and acceleration costs to hips and knees
//!   only, and bounds the ankles' range; here they cover every joint and the range term is
//!   left out). `g1_velocity_table_s6` keeps the paper's Table S6 G1 column
//!   ([`G1_TABLE_S6_TERMS`]) plus the termination penalty:
//!   | term | value | weight |
//!   |---|---|---|
//!   | `track_lin_vel_xy` | exp(-\|c_xy - v_xy\|^2 / 0.25) | 1.0 |
//!   | `track_ang_vel_z` | exp(-(c_z - w_z)^2 / 0.25) | 0.5 |
//!   | `lin_vel_z` | v_z^2 | -2.0 |
//!   | `ang_vel_xy` | w_x^2 + w_y^2 | -0.05 |
//!   | `joint_torque` | sum tau^2 | -2.5e-5 |
//!   | `joint_acc` | sum ((qdot_{t+1} - qdot_t) / dt)^2 | -2.5e-7 |
//!   | `action_rate` | sum (a_t - a_{t-1})^2 | -0.05 |
//!   | `feet_air_time` | sum over feet touching down of (air time - 0.5 s), if \|c_xy\| > 0.1 | 0.0 |
//!   | `undesired_contacts` | number of body contacts | -1.0 |
//!   | `flat_orientation` | g_x^2 + g_y^2 | -5.0 |
//!   | `foot_clearance` | exp(-sum_f (h_f - 0.08)^2 tanh(2 s_f) / 0.05) | 1.0 |
//!   | `joint_deviation` | sum \|q - q0\| over hip roll, hip yaw, waist and arm joints | -1.0 |
//!   | `termination` | 1 on the step a body contact ends the episode | -200 |
//!
//!   The foot clearance is Isaac Lab's `foot_clearance_reward` (h_f: foot height, s_f: foot
//!   horizontal speed; target 0.08 m, std 0.05, tanh factor 2): a swinging foot is rewarded
//!   for being near the target height; a standing foot (s = 0) costs nothing. The joint
//!   deviation leaves out the joints a gait must move (hip pitch, knee, ankles), as Isaac
//!   Lab's G1 deviation terms do; over all 29 joints a weight of -1 would forbid walking.
//!   The termination penalty is not in Table S6; it is Isaac Lab's G1 velocity task's
//!   (`termination_penalty`, weight -200). Without it every Table S6 term but the two
//!   tracking terms is a cost, a step of exploration costs more than it earns, and PPO
//!   learns to fall at once. Its value is read from the same contact flags that end the
//!   episode, so the world model's privileged head prices a fall in imagination as the
//!   simulator does. For the (zero-weight) feet air time a foot counts as in contact when
//!   its height is below 1 cm, since the G1 privileged vector has no foot contact flags.
//!   Single stance (`feet_air_time_biped`) needs no gait clock: it is read from the
//!   predicted foot heights and the per-foot timers, in the simulator and in imagination.
//! - `g1_velocity_gait` ([`G1_GAIT_TERMS`]) is `g1_velocity` with a gait clock, after MuJoCo
//!   Playground's G1 joystick task: the world-model state ends in (sin 2 pi phi, cos 2 pi phi),
//!   phi = [`G1Config::gait_hz`] times the episode's time (98 entries; the policy observation
//!   ends in it too, 101), and `feet_phase` (weight 1.0, while |c_xy| > 0.1) pays each sole
//!   for its height along the clock's swing ([`G1Velocity::feet_phase`]). Because the phase is
//!   read back from the state, the world model predicts the clock and imagination pays the
//!   term from its own forecast.
//! - `g1_velocity_stride` ([`G1_STRIDE_TERMS`]) is the gait variant plus `feet_contact_phase`
//!   (weight 0.5, while |c_xy| > 0.1): the number of feet whose contact matches the clock
//!   ([`G1Velocity::feet_contact_phase`]; a foot is down below [`G1Config::foot_down_height`],
//!   and swings in the first 1 - [`G1Config::gait_stance_share`] of its phase, the right half
//!   a period after the left), after unitree_rl_gym's G1 `contact` term. `feet_phase` pays a
//!   height profile, which a policy can half earn by lifting both feet a little; this term
//!   pays the alternation of contacts itself.
//! - Reward state (per environment): `[a_{t-1} (29), air time of each foot (2, s), stance
//!   time of each foot (2, s), the foot that touched down last (1), whether each foot's
//!   last touch-down alternated (2)]`.
//! - The alternation condition on `feet_air_time_biped` is ours ([`G1Config::biped_alternation`]):
//!   Isaac Lab's term pays any single stance, so a hop on one leg with the other held up
//!   earns it in full, and that is what PPO found here.
//! - Domain randomization per episode (defaults in [`G1Config`]): friction U(0.5, 1.25),
//!   mass added to the pelvis U(-1, 1) kg, joint positions q0 * U(0.95, 1.05) + U(-0.02,
//!   0.02) rad, base yaw uniform, base velocities U(-0.05, 0.05). The start ranges are
//!   narrow for the same reason as the quadruped's: under PD alone the robot is only just
//!   stable. No pushes by default, as in Isaac Lab's G1 velocity task (its
//!   `G1RoughEnvCfg` sets `push_robot = None`, and starts the joints exactly at q0 with the
//!   base at rest; this task keeps those two randomized): a 0.5 m/s push moves the capture
//!   point of a 0.65 m pendulum by 0.5 * sqrt(0.65 / 9.81) = 13 cm, twice the 6.5 cm the
//!   heel reaches behind the ankle, and only a stepping controller recovers from that.

use std::f32::consts::PI;
use std::ops::Range;

use rand::{Rng, RngCore};

use super::evaluation::{self, EvaluationSpec};
use super::{
    random_episode_physics, random_push, sum_sq, weighted_reward, ActuatorRole, BaseState, BodySensors, EpisodePhysics,
    FloatingBaseRole, JointRole, Layout, RewardOutput, RewardState, RewardTerm, Sensors, SimTask, Task, TaskLayouts,
};
use crate::sim::{Solver, TrackedPoint};

/// Number of joints.
pub const G1_NUM_JOINTS: usize = 29;

/// The 29 joint names in joint-vector order.
pub const G1_JOINTS: [&str; G1_NUM_JOINTS] = [
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
];

/// Default joint positions q0 (rad), in joint-vector order.
pub const G1_DEFAULT_POSE: [f32; G1_NUM_JOINTS] = [
    -0.2, 0.0, 0.0, 0.42, -0.23, 0.0, // left leg
    -0.2, 0.0, 0.0, 0.42, -0.23, 0.0, // right leg
    0.0, 0.0, 0.0, // waist
    0.35, 0.16, 0.0, 0.87, 0.0, 0.0, 0.0, // left arm
    0.35, -0.16, 0.0, 0.87, 0.0, 0.0, 0.0, // right arm
];

/// Joint groups sharing PD gains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointGroup {
    /// Hip pitch.
    HipPitch,
    /// Hip roll and hip yaw.
    HipRollYaw,
    /// Knee.
    Knee,
    /// Ankle pitch and roll.
    Ankle,
    /// Waist yaw, roll, pitch.
    Waist,
    /// Shoulder pitch, roll, yaw and elbow.
    Arm,
    /// Wrist roll, pitch, yaw.
    Wrist,
}

/// The group of each joint, in joint-vector order.
pub const G1_JOINT_GROUPS: [JointGroup; G1_NUM_JOINTS] = {
    use JointGroup::*;
    [
        HipPitch, HipRollYaw, HipRollYaw, Knee, Ankle, Ankle, // left leg
        HipPitch, HipRollYaw, HipRollYaw, Knee, Ankle, Ankle, // right leg
        Waist, Waist, Waist, // waist
        Arm, Arm, Arm, Arm, Wrist, Wrist, Wrist, // left arm
        Arm, Arm, Arm, Arm, Wrist, Wrist, Wrist, // right arm
    ]
};

/// Joints whose deviation from q0 is penalized (`joint_deviation`), by joint-vector index.
pub const G1_DEVIATION_JOINTS: [usize; 19] = [1, 2, 7, 8, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26];

/// The 26 links whose ground contact is a body contact, in privileged-vector order.
pub const G1_CONTACT_LINKS: [&str; 26] = [
    "pelvis",
    "left_hip_pitch_link",
    "left_hip_roll_link",
    "left_hip_yaw_link",
    "left_knee_link",
    "right_hip_pitch_link",
    "right_hip_roll_link",
    "right_hip_yaw_link",
    "right_knee_link",
    "waist_yaw_link",
    "waist_roll_link",
    "torso_link",
    "left_shoulder_pitch_link",
    "left_shoulder_roll_link",
    "left_shoulder_yaw_link",
    "left_elbow_link",
    "left_wrist_roll_link",
    "left_wrist_pitch_link",
    "left_wrist_yaw_link",
    "right_shoulder_pitch_link",
    "right_shoulder_roll_link",
    "right_shoulder_yaw_link",
    "right_elbow_link",
    "right_wrist_roll_link",
    "right_wrist_pitch_link",
    "right_wrist_yaw_link",
];

/// The foot links (left, right); the tracked points are their sole centres.
pub const G1_FEET: [&str; 2] = ["left_ankle_roll_link", "right_ankle_roll_link"];

/// Sole centre in the foot link frame (m): the middle of the foot box's bottom face.
pub const G1_SOLE: [f32; 3] = [0.035, 0.0, -0.04];

/// Reward terms of `g1_velocity_table_s6`, in [`RewardOutput::terms`] order (Table S6, G1
/// column, and Isaac Lab's termination penalty).
pub const G1_TABLE_S6_TERMS: [RewardTerm; 13] = [
    RewardTerm { name: "track_lin_vel_xy", weight: 1.0 },
    RewardTerm { name: "track_ang_vel_z", weight: 0.5 },
    RewardTerm { name: "lin_vel_z", weight: -2.0 },
    RewardTerm { name: "ang_vel_xy", weight: -0.05 },
    RewardTerm { name: "joint_torque", weight: -2.5e-5 },
    RewardTerm { name: "joint_acc", weight: -2.5e-7 },
    RewardTerm { name: "action_rate", weight: -0.05 },
    RewardTerm { name: "feet_air_time", weight: 0.0 },
    RewardTerm { name: "undesired_contacts", weight: -1.0 },
    RewardTerm { name: "flat_orientation", weight: -5.0 },
    RewardTerm { name: "foot_clearance", weight: 1.0 },
    RewardTerm { name: "joint_deviation", weight: -1.0 },
    RewardTerm { name: "termination", weight: -200.0 },
];

/// Reward terms of `g1_velocity`, in [`RewardOutput::terms`] order (Isaac Lab's G1 flat
/// velocity task).
pub const G1_ISAAC_LAB_TERMS: [RewardTerm; 12] = [
    RewardTerm { name: "track_lin_vel_xy", weight: 1.0 },
    RewardTerm { name: "track_ang_vel_z", weight: 1.0 },
    RewardTerm { name: "lin_vel_z", weight: -0.2 },
    RewardTerm { name: "ang_vel_xy", weight: -0.05 },
    RewardTerm { name: "joint_torque", weight: -2e-6 },
    RewardTerm { name: "joint_acc", weight: -1e-7 },
    RewardTerm { name: "action_rate", weight: -0.005 },
    RewardTerm { name: "feet_air_time_biped", weight: 0.75 },
    RewardTerm { name: "feet_slide", weight: -0.1 },
    RewardTerm { name: "flat_orientation", weight: -1.0 },
    RewardTerm { name: "joint_deviation", weight: -0.1 },
    RewardTerm { name: "termination", weight: -200.0 },
];

/// Reward terms of `g1_velocity_gait`, in [`RewardOutput::terms`] order: Isaac Lab's G1 set
/// and MuJoCo Playground's G1 `feet_phase` term (weight 1.0), which pays each foot for
/// following the gait clock's swing height.
pub const G1_GAIT_TERMS: [RewardTerm; 13] =
    appended(&G1_ISAAC_LAB_TERMS, &[RewardTerm { name: "feet_phase", weight: 1.0 }]);

/// Reward terms of `g1_velocity_stride`, in [`RewardOutput::terms`] order: the gait set and
/// unitree_rl_gym's G1 `contact` term (`feet_contact_phase`), which pays each foot whose
/// contact matches the clock (down in its stance share, up in its swing).
pub const G1_STRIDE_TERMS: [RewardTerm; 14] =
    appended(&G1_GAIT_TERMS, &[RewardTerm { name: "feet_contact_phase", weight: 0.5 }]);

/// `base` followed by `extra`, so that a reward set that adds terms to another names only
/// what it adds.
const fn appended<const N: usize, const M: usize>(base: &[RewardTerm; N], extra: &[RewardTerm]) -> [RewardTerm; M] {
    assert!(N + extra.len() == M, "M must be the length of base and extra together");
    let mut out = [RewardTerm { name: "", weight: 0.0 }; M];
    let mut i = 0;
    while i < M {
        out[i] = if i < N { base[i] } else { extra[i - N] };
        i += 1;
    }
    out
}

/// Which reward terms and commands a G1 task uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum G1Rewards {
    /// Isaac Lab's G1 flat velocity task ([`G1_ISAAC_LAB_TERMS`]): task `g1_velocity`.
    IsaacLab,
    /// The paper's Table S6 G1 column ([`G1_TABLE_S6_TERMS`]): task `g1_velocity_table_s6`.
    TableS6,
    /// Isaac Lab's set with a gait clock in the state and Playground's `feet_phase`
    /// ([`G1_GAIT_TERMS`]): task `g1_velocity_gait`.
    Gait,
    /// The gait set with unitree_rl_gym's contact-phase term ([`G1_STRIDE_TERMS`]): task
    /// `g1_velocity_stride`.
    Stride,
}

impl G1Rewards {
    /// The terms, in [`RewardOutput::terms`] order.
    pub fn terms(self) -> &'static [RewardTerm] {
        match self {
            G1Rewards::IsaacLab => &G1_ISAAC_LAB_TERMS,
            G1Rewards::TableS6 => &G1_TABLE_S6_TERMS,
            G1Rewards::Gait => &G1_GAIT_TERMS,
            G1Rewards::Stride => &G1_STRIDE_TERMS,
        }
    }

    /// The task's name.
    pub fn task_name(self) -> &'static str {
        match self {
            G1Rewards::IsaacLab => "g1_velocity",
            G1Rewards::TableS6 => "g1_velocity_table_s6",
            G1Rewards::Gait => "g1_velocity_gait",
            G1Rewards::Stride => "g1_velocity_stride",
        }
    }

    /// Whether the world-model state ends in the gait clock (sin, cos of 2 pi phi).
    pub fn has_clock(self) -> bool {
        matches!(self, G1Rewards::Gait | G1Rewards::Stride)
    }

    /// The reward set of task `name`, if it is a G1 velocity task.
    pub fn of_task(name: &str) -> Option<Self> {
        [G1Rewards::IsaacLab, G1Rewards::TableS6, G1Rewards::Gait, G1Rewards::Stride]
            .into_iter()
            .find(|r| r.task_name() == name)
    }
}

/// Index ranges of the world-model state.
pub mod obs {
    use std::ops::Range;
    /// Base linear velocity (m/s, base frame).
    pub const LIN_VEL: Range<usize> = 0..3;
    /// Base angular velocity (rad/s, base frame).
    pub const ANG_VEL: Range<usize> = 3..6;
    /// Projected gravity (unit vector, base frame).
    pub const GRAVITY: Range<usize> = 6..9;
    /// Joint positions relative to the default pose (rad).
    pub const JOINT_POS: Range<usize> = 9..38;
    /// Joint velocities (rad/s).
    pub const JOINT_VEL: Range<usize> = 38..67;
    /// Joint torques (N m).
    pub const JOINT_TORQUE: Range<usize> = 67..96;
    /// `g1_velocity_gait` only: the gait clock, sin and cos of 2 pi phi.
    pub const CLOCK: Range<usize> = 96..98;
}

/// Index ranges of the privileged vector.
pub mod privileged {
    use std::ops::Range;
    /// Body contact flags, in [`super::G1_CONTACT_LINKS`] order.
    pub const BODY_CONTACT: Range<usize> = 0..26;
    /// Sole height above the ground (m), left, right.
    pub const FOOT_HEIGHT: Range<usize> = 26..28;
    /// Horizontal sole speed (m/s), left, right.
    pub const FOOT_VELOCITY: Range<usize> = 28..30;
}

/// Kp and Kd of one joint group.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdGains {
    /// Kp (N m/rad).
    pub kp: f32,
    /// Kd (N m s/rad).
    pub kd: f32,
}

/// PD gains of every joint group (defaults in the module table).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct G1Gains {
    /// Hip pitch (default: 200, 5).
    pub hip_pitch: PdGains,
    /// Hip roll and yaw (default: 300, 5).
    pub hip_roll_yaw: PdGains,
    /// Knee (default: 300, 5).
    pub knee: PdGains,
    /// Ankle pitch and roll (default: 300, 3).
    pub ankle: PdGains,
    /// Waist (default: 200, 5).
    pub waist: PdGains,
    /// Shoulders and elbow (default: 40, 2).
    pub arm: PdGains,
    /// Wrists (default: 20, 0.5).
    pub wrist: PdGains,
}

impl Default for G1Gains {
    fn default() -> Self {
        let g = |kp, kd| PdGains { kp, kd };
        Self {
            hip_pitch: g(200.0, 5.0),
            hip_roll_yaw: g(300.0, 5.0),
            knee: g(300.0, 5.0),
            ankle: g(300.0, 3.0),
            waist: g(200.0, 5.0),
            arm: g(40.0, 2.0),
            wrist: g(20.0, 0.5),
        }
    }
}

impl G1Gains {
    /// The gains of `group`.
    pub fn of(&self, group: JointGroup) -> PdGains {
        match group {
            JointGroup::HipPitch => self.hip_pitch,
            JointGroup::HipRollYaw => self.hip_roll_yaw,
            JointGroup::Knee => self.knee,
            JointGroup::Ankle => self.ankle,
            JointGroup::Waist => self.waist,
            JointGroup::Arm => self.arm,
            JointGroup::Wrist => self.wrist,
        }
    }
}

/// Settings of `g1_velocity` (defaults as documented in the module).
#[derive(Debug, Clone, PartialEq)]
pub struct G1Config {
    /// Base link (default: `pelvis`).
    pub base_link: String,
    /// The 29 actuated joints in the task's order (default: [`G1_JOINTS`]).
    pub joints: Vec<String>,
    /// q0 in the order of `joints` (default: [`G1_DEFAULT_POSE`]).
    pub default_pose: Vec<f32>,
    /// The two feet (left, right) whose soles are tracked (default: [`G1_FEET`]).
    pub feet: Vec<String>,
    /// The sole centre in each foot link's frame (default: [`G1_SOLE`]).
    pub sole: [f32; 3],
    /// The 26 links whose ground contact is a body contact (default: [`G1_CONTACT_LINKS`]).
    pub contact_links: Vec<String>,
    /// Effort limits per joint in place of the URDF's (default: the URDF's).
    pub effort_limits: Option<Vec<f32>>,
    /// PD gains per joint group.
    pub gains: G1Gains,
    /// Target change per unit action (default: 0.5 rad).
    pub action_scale: f32,
    /// Physics steps per 20 ms control step (default: 1, 50 Hz; see the module docs).
    pub substeps: usize,
    /// Rapier's solver per physics step (default: 1 iteration of 8 PGS sweeps, friction in
    /// the penetration pass; see the module docs).
    pub solver: Solver,
    /// Episode length (default: 1000 steps = 20 s).
    pub episode_steps: usize,
    /// Steps between command resamplings (default: 500 = 10 s).
    pub command_period_steps: u32,
    /// Reward terms (default: Isaac Lab's G1 set).
    pub rewards: G1Rewards,
    /// Commands v_x, v_y (m/s) and w_z (rad/s) are uniform in these [low, high] ranges
    /// (default: Isaac Lab's G1 ranges, [0, 1], [-0.5, 0.5], [-1, 1]).
    pub command_ranges: [[f32; 2]; 3],
    /// Probability of a standing command (default: 0.02).
    pub standing_probability: f32,
    /// Contact force above which a link counts as in contact (default: 1 N).
    pub contact_threshold: f32,
    /// Foot height below which a foot counts as down for the feet air time (default: 0.01 m).
    pub foot_down_height: f32,
    /// Air time subtracted at touch-down, Table S6's feet air time (default: 0.5 s).
    pub air_time_threshold: f32,
    /// Most single-stance time rewarded per step, `feet_air_time_biped` (default: 0.4 s).
    pub biped_air_time_threshold: f32,
    /// Single stance pays only on a foot whose last touch-down followed the other foot's
    /// (default: true). Isaac Lab's term pays any single stance, and PPO here found a hop on
    /// one leg with the other held up (left foot down 64 % of the time, right 17 %, after
    /// 6.8 M transitions); a stride alternates, a hop repeats one foot.
    pub biped_alternation: bool,
    /// |c_xy| above which feet air time is rewarded (default: 0.1 m/s).
    pub air_time_min_command: f32,
    /// Target swing height of the foot clearance (default: 0.08 m).
    pub clearance_height: f32,
    /// `g1_velocity_gait`: gait clock frequency (default: 1.25 Hz, the low end of
    /// Playground's G1 range: each foot swings for 0.4 s, Isaac Lab's air-time threshold).
    pub gait_hz: f32,
    /// `g1_velocity_gait`: peak swing height of `feet_phase` (default: 0.08 m).
    pub gait_swing_height: f32,
    /// `g1_velocity_gait`: `feet_phase` = exp(-sum_f (h_f - h*_f)^2 / this) (default:
    /// 0.01 m^2, Playground's).
    pub gait_phase_scale: f32,
    /// `g1_velocity_stride`: the share of each clock period a foot should be down (default:
    /// 0.55, unitree_rl_gym's G1: both feet are down for a tenth of the period).
    pub gait_stance_share: f32,
    /// Std of the foot clearance (default: 0.05).
    pub clearance_std: f32,
    /// Factor on the foot speed inside tanh (default: 2.0).
    pub clearance_tanh: f32,
    /// Domain randomization on (default: true); off: starts at q0, upright, at rest, facing
    /// +x, with the URDF's friction and mass, and no pushes.
    pub randomize: bool,
    /// Friction range (default: [0.5, 1.25]).
    pub friction: [f32; 2],
    /// Added pelvis mass range (default: [-1, 1] kg).
    pub added_base_mass: [f32; 2],
    /// Joint position scale range at a reset (default: [0.95, 1.05] times q0).
    pub reset_joint_scale: [f32; 2],
    /// Joint position offset half-width at a reset (default: 0.02 rad).
    pub reset_joint_offset: f32,
    /// Base velocity half-width at a reset (default: 0.05 m/s, rad/s).
    pub reset_base_velocity: f32,
    /// Mean time between pushes (default: 0, no pushes; see the module docs).
    pub push_interval_s: f32,
    /// Push velocity half-width in x and y (default: 0.5 m/s).
    pub push_velocity: f32,
}

impl Default for G1Config {
    fn default() -> Self {
        Self {
            base_link: "pelvis".into(),
            joints: G1_JOINTS.iter().map(|j| (*j).to_owned()).collect(),
            default_pose: G1_DEFAULT_POSE.to_vec(),
            feet: G1_FEET.iter().map(|f| (*f).to_owned()).collect(),
            sole: G1_SOLE,
            contact_links: G1_CONTACT_LINKS.iter().map(|l| (*l).to_owned()).collect(),
            effort_limits: None,
            gains: G1Gains::default(),
            action_scale: 0.5,
            substeps: 1,
            solver: Solver { iterations: 1, pgs_iterations: 8, friction_in_bias_pass: true },
            episode_steps: 1000,
            command_period_steps: 500,
            rewards: G1Rewards::IsaacLab,
            command_ranges: [[0.0, 1.0], [-0.5, 0.5], [-1.0, 1.0]],
            standing_probability: 0.02,
            contact_threshold: 1.0,
            foot_down_height: 0.01,
            air_time_threshold: 0.5,
            biped_air_time_threshold: 0.4,
            biped_alternation: true,
            air_time_min_command: 0.1,
            clearance_height: 0.08,
            gait_hz: 1.25,
            gait_swing_height: 0.08,
            gait_phase_scale: 0.01,
            gait_stance_share: 0.55,
            clearance_std: 0.05,
            clearance_tanh: 2.0,
            randomize: true,
            friction: [0.5, 1.25],
            added_base_mass: [-1.0, 1.0],
            reset_joint_scale: [0.95, 1.05],
            reset_joint_offset: 0.02,
            reset_base_velocity: 0.05,
            push_interval_s: 0.0,
            push_velocity: 0.5,
        }
    }
}

/// Positions in the reward state.
const PREV_ACTION: Range<usize> = 0..G1_NUM_JOINTS;
const AIR_TIME: Range<usize> = G1_NUM_JOINTS..G1_NUM_JOINTS + 2;
const STANCE_TIME: Range<usize> = G1_NUM_JOINTS + 2..G1_NUM_JOINTS + 4;
/// Which foot touched down last: 0 none yet, 1 left, 2 right.
const LAST_TOUCHDOWN: usize = G1_NUM_JOINTS + 4;
/// Per foot: 1 if its last touch-down followed the other foot's (an alternating step).
const ALTERNATED: Range<usize> = G1_NUM_JOINTS + 5..G1_NUM_JOINTS + 7;
/// Length of the reward state.
const REWARD_STATE_LEN: usize = ALTERNATED.end;

/// The layouts of `g1_velocity` (paper Tables S2-S6).
pub fn g1_layouts() -> TaskLayouts {
    g1_layouts_of(G1Rewards::IsaacLab)
}

/// The layouts of the G1 task with reward set `rewards`: with a gait clock, the state and
/// the policy observation end in it.
pub fn g1_layouts_of(rewards: G1Rewards) -> TaskLayouts {
    let n = G1_NUM_JOINTS;
    let mut state = vec![
        ("base_lin_vel", 3, "m/s"),
        ("base_ang_vel", 3, "rad/s"),
        ("projected_gravity", 3, "1"),
        ("joint_pos", n, "rad"),
        ("joint_vel", n, "rad/s"),
        ("joint_torque", n, "N m"),
    ];
    let clock = rewards.has_clock().then_some(("gait_clock", 2, "1"));
    state.extend(clock);
    let observation = Layout::new(&state);
    let action = Layout::new(&[("joint_pos_target", n, "1")]);
    let privileged = Layout::new(&[("body_contact", 26, "1"), ("foot_height", 2, "m"), ("foot_velocity", 2, "m/s")]);
    let command = Layout::new(&[("command_lin_vel_xy", 2, "m/s"), ("command_ang_vel_z", 1, "rad/s")]);
    let mut layouts = TaskLayouts::new(observation, action, privileged, command, privileged::BODY_CONTACT.collect());
    let mut policy = vec![
        ("base_lin_vel", 3, "m/s"),
        ("base_ang_vel", 3, "rad/s"),
        ("projected_gravity", 3, "1"),
        ("command_lin_vel_xy", 2, "m/s"),
        ("command_ang_vel_z", 1, "rad/s"),
        ("joint_pos", n, "rad"),
        ("joint_vel", n, "rad/s"),
        ("last_joint_pos_target", n, "1"),
    ];
    policy.extend(clock);
    layouts.policy_observation = Layout::new(&policy);
    layouts
}

/// The `g1_velocity` task.
#[derive(Debug, Clone)]
pub struct G1Velocity {
    config: G1Config,
    layouts: TaskLayouts,
    joints: Vec<JointRole>,
    floating: FloatingBaseRole,
    soles: Vec<TrackedPoint>,
}

impl Default for G1Velocity {
    fn default() -> Self {
        Self::new(G1Config::default())
    }
}

impl G1Config {
    /// The defaults of the G1 velocity task `name` (`g1_velocity`, `g1_velocity_table_s6`).
    pub fn for_task(name: &str) -> Option<Self> {
        Some(match G1Rewards::of_task(name)? {
            G1Rewards::IsaacLab => Self::default(),
            G1Rewards::TableS6 => Self::table_s6(),
            r @ (G1Rewards::Gait | G1Rewards::Stride) => Self { rewards: r, ..Self::default() },
        })
    }

    /// The paper's configuration: Table S6's G1 terms, commands uniform in [-1, 1].
    pub fn table_s6() -> Self {
        Self { rewards: G1Rewards::TableS6, command_ranges: [[-1.0, 1.0]; 3], ..Self::default() }
    }

    /// These settings with a binding's names and numbers: a 29-joint humanoid in the G1's
    /// joint order (legs, waist, arms), its two feet, its 26 body-contact links
    /// (`undesired_contacts`). The sole point and the per-group gains stay the G1's.
    pub fn with_binding(mut self, b: &crate::binding::RobotBinding) -> Result<Self, crate::ActorError> {
        if !b.joints.is_empty() {
            b.check_len("joints", Some(&b.joints), G1_NUM_JOINTS)?;
            self.joints.clone_from(&b.joints);
        }
        b.check_len("default_pose", b.default_pose.as_deref(), G1_NUM_JOINTS)?;
        b.check_len("effort_limits", b.effort_limits.as_deref(), G1_NUM_JOINTS)?;
        b.check_len("feet", b.feet.as_deref(), 2)?;
        b.check_len("undesired_contacts", b.undesired_contacts.as_deref(), G1_CONTACT_LINKS.len())?;
        if let Some(v) = &b.default_pose {
            self.default_pose.clone_from(v);
        }
        if let Some(v) = &b.feet {
            self.feet.clone_from(v);
        }
        if let Some(v) = &b.undesired_contacts {
            self.contact_links.clone_from(v);
        }
        if let Some(v) = &b.base_link {
            self.base_link.clone_from(v);
        }
        self.effort_limits = b.effort_limits.clone().or(self.effort_limits);
        self.action_scale = b.action_scale.unwrap_or(self.action_scale);
        if let Some(n) = b.substeps {
            if n == 0 {
                return Err(b.error("substeps", "must be at least 1"));
            }
            self.substeps = n;
        }
        if b.kp.is_some() || b.kd.is_some() {
            return Err(
                b.error("kp", "g1_velocity has gains per joint group; they are the task's own (no binding key yet)")
            );
        }
        Ok(self)
    }
}

impl G1Velocity {
    /// The task with the given settings.
    pub fn new(config: G1Config) -> Self {
        let joints = config
            .joints
            .iter()
            .zip(config.default_pose.iter().copied())
            .zip(G1_JOINT_GROUPS)
            .enumerate()
            .map(|(j, ((name, q0), group))| {
                let gains = config.gains.of(group);
                JointRole {
                    joint: name.clone(),
                    actuator: Some(ActuatorRole {
                        kp: gains.kp,
                        kd: gains.kd,
                        default_position: q0,
                        action_scale: config.action_scale,
                        wrap_error: false,
                        armature: 0.0,
                        effort_limit: config.effort_limits.as_ref().and_then(|e| e.get(j).copied()),
                    }),
                }
            })
            .collect();
        let floating =
            FloatingBaseRole { base_link: config.base_link.clone(), contact_links: config.contact_links.clone() };
        let soles = config.feet.iter().map(|foot| TrackedPoint { link: foot.clone(), local: config.sole }).collect();
        Self { layouts: g1_layouts_of(config.rewards), config, joints, floating, soles }
    }

    /// The settings.
    pub fn config(&self) -> &G1Config {
        &self.config
    }

    /// Playground's `feet_phase` from the gait clock (sin, cos of 2 pi phi) and the sole
    /// heights (left, right): the left foot swings while phi is in [0, 1/2), the right half a
    /// period later, each to h*(phi_f) = H sin(2 pi phi_f) (0 in stance), and the reward is
    /// exp(-sum_f (h_f - h*_f)^2 / scale). The phase is read back from the clock, so that the
    /// world model's predicted clock prices a step in imagination as the simulator does.
    pub fn feet_phase(&self, clock: &[f32], heights: &[f32]) -> f32 {
        let c = &self.config;
        let phase = clock_phase(clock);
        let error: f32 = (0..2)
            .map(|f| {
                let phi = (phase + 0.5 * f as f32).fract();
                let target = if phi < 0.5 { c.gait_swing_height * (2.0 * PI * phi).sin() } else { 0.0 };
                (heights[f] - target).powi(2)
            })
            .sum();
        (-error / c.gait_phase_scale).exp()
    }

    /// unitree_rl_gym's G1 `contact` term from the gait clock and the sole heights (left,
    /// right): the number of feet whose contact (height below [`G1Config::foot_down_height`])
    /// matches the clock. Each foot swings for the first 1 - [`G1Config::gait_stance_share`]
    /// of its phase, the left starting at phi = 0 and the right half a period later, as in
    /// [`Self::feet_phase`], and stands for the rest.
    pub fn feet_contact_phase(&self, clock: &[f32], heights: &[f32]) -> f32 {
        let c = &self.config;
        let phase = clock_phase(clock);
        (0..2)
            .filter(|&f| {
                let phi = (phase + 0.5 * f as f32).fract();
                let stance = phi >= 1.0 - c.gait_stance_share;
                stance == (heights[f] < c.foot_down_height)
            })
            .count() as f32
    }
}

/// The gait clock's phase phi in [0, 1) from its (sin, cos of 2 pi phi).
fn clock_phase(clock: &[f32]) -> f32 {
    clock[0].atan2(clock[1]).rem_euclid(2.0 * PI) / (2.0 * PI)
}

impl Task for G1Velocity {
    fn name(&self) -> &str {
        self.config.rewards.task_name()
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
        self.config.rewards.terms()
    }

    fn new_reward_state(&self) -> RewardState {
        RewardState { values: vec![0.0; REWARD_STATE_LEN] }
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
        let c = &self.config;
        let dt = self.dt() as f32;
        if state.values.len() < REWARD_STATE_LEN {
            state.values.resize(REWARD_STATE_LEN, 0.0);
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

        let heights = &next_privileged[privileged::FOOT_HEIGHT];
        let speeds = &next_privileged[privileged::FOOT_VELOCITY];
        // Per foot: air time (reset at touch-down, after Table S6's term has read it) and
        // stance time (reset at lift-off).
        let down = [heights[0] < c.foot_down_height, heights[1] < c.foot_down_height];
        let mut air_time_sum = 0.0;
        for (f, &is_down) in down.iter().enumerate() {
            let (air, stance) = (AIR_TIME.start + f, STANCE_TIME.start + f);
            if is_down {
                if state.values[air] > 0.0 {
                    air_time_sum += state.values[air] - c.air_time_threshold;
                    let foot_code = (f + 1) as f32;
                    let alternated = state.values[LAST_TOUCHDOWN] != foot_code;
                    state.values[ALTERNATED.start + f] = alternated as u8 as f32;
                    state.values[LAST_TOUCHDOWN] = foot_code;
                }
                state.values[air] = 0.0;
                state.values[stance] += dt;
            } else {
                state.values[air] += dt;
                state.values[stance] = 0.0;
            }
        }
        let moving = (cx * cx + cy * cy).sqrt() > c.air_time_min_command;
        let feet_air_time = if moving { air_time_sum } else { 0.0 };
        // Isaac Lab's feet_air_time_positive_biped: in single stance, the shorter of the
        // stance foot's contact time and the swing foot's air time, capped.
        let single_stance = down[0] != down[1];
        let stance_foot = if down[0] { 0 } else { 1 };
        let stride = !c.biped_alternation || state.values[ALTERNATED.start + stance_foot] > 0.5;
        let biped_air_time = if moving && single_stance && stride {
            let time =
                |f: usize| if down[f] { state.values[STANCE_TIME.start + f] } else { state.values[AIR_TIME.start + f] };
            time(0).min(time(1)).min(c.biped_air_time_threshold)
        } else {
            0.0
        };
        let feet_slide: f32 = down.iter().zip(speeds).map(|(&d, &s)| if d { s } else { 0.0 }).sum();
        let body_contacts: f32 =
            next_privileged[privileged::BODY_CONTACT].iter().map(|&f| (f > 0.5) as u8 as f32).sum();
        // exp(-sum_f (h_f - h*)^2 tanh(k s_f) / std)
        let clearance_error: f32 = heights
            .iter()
            .zip(speeds)
            .map(|(&h, &s)| (h - c.clearance_height).powi(2) * (c.clearance_tanh * s).tanh())
            .sum();
        let joint_pos = &next_obs[obs::JOINT_POS];
        let deviation: f32 = G1_DEVIATION_JOINTS.iter().map(|&j| joint_pos[j].abs()).sum();

        let track_lin = (-lin_error / 0.25).exp();
        let track_ang = (-ang_error / 0.25).exp();
        let (lin_vel_z, ang_vel_xy) = (v[2] * v[2], w[0] * w[0] + w[1] * w[1]);
        let torque = sum_sq(&next_obs[obs::JOINT_TORQUE]);
        let orientation = g[0] * g[0] + g[1] * g[1];
        let fallen = (body_contacts > 0.0) as u8 as f32;
        let clock_terms = if c.rewards.has_clock() && moving {
            let clock = &next_obs[obs::CLOCK];
            let contact = if c.rewards == G1Rewards::Stride { self.feet_contact_phase(clock, heights) } else { 0.0 };
            [self.feet_phase(clock, heights), contact]
        } else {
            [0.0; 2]
        };
        state.values[PREV_ACTION].copy_from_slice(&action[..G1_NUM_JOINTS]);
        let terminated = next_obs.iter().any(|x| !x.is_finite());
        // Isaac Lab's terms; the clock sets add theirs after them.
        let isaac_lab = [
            track_lin,
            track_ang,
            lin_vel_z,
            ang_vel_xy,
            torque,
            joint_acc,
            action_rate,
            biped_air_time,
            feet_slide,
            orientation,
            deviation,
            fallen,
        ];
        match c.rewards {
            G1Rewards::IsaacLab => weighted_reward(self.dt(), &G1_ISAAC_LAB_TERMS, &isaac_lab, terminated),
            G1Rewards::TableS6 => {
                let values = [
                    track_lin,
                    track_ang,
                    lin_vel_z,
                    ang_vel_xy,
                    torque,
                    joint_acc,
                    action_rate,
                    feet_air_time,
                    body_contacts,
                    orientation,
                    (-clearance_error / c.clearance_std).exp(),
                    deviation,
                    fallen,
                ];
                weighted_reward(self.dt(), &G1_TABLE_S6_TERMS, &values, terminated)
            }
            r @ (G1Rewards::Gait | G1Rewards::Stride) => {
                // Isaac Lab's terms, then feet_phase, then (stride) feet_contact_phase.
                let terms = r.terms();
                let mut values = [0.0; G1_STRIDE_TERMS.len()];
                values[..isaac_lab.len()].copy_from_slice(&isaac_lab);
                values[isaac_lab.len()..].copy_from_slice(&clock_terms);
                weighted_reward(self.dt(), terms, &values[..terms.len()], terminated)
            }
        }
    }

    fn policy_observation(&self, obs: &[f32], command: &[f32], last_action: &[f32], out: &mut [f32]) {
        // lin vel, ang vel, gravity (9) | command (3) | joint pos, joint vel (58) | last action (29)
        let n = G1_NUM_JOINTS;
        out[0..9].copy_from_slice(&obs[0..9]);
        out[9..12].copy_from_slice(command);
        out[12..12 + 2 * n].copy_from_slice(&obs[obs::JOINT_POS.start..obs::JOINT_VEL.end]);
        out[12 + 2 * n..12 + 3 * n].copy_from_slice(last_action);
        if self.config.rewards.has_clock() {
            out[12 + 3 * n..14 + 3 * n].copy_from_slice(&obs[obs::CLOCK]);
        }
    }

    fn policy_observation_noise(&self) -> Vec<f32> {
        super::legged_policy_noise(G1_NUM_JOINTS)
    }

    fn sample_command(&self, rng: &mut dyn RngCore) -> Vec<f32> {
        if rng.random::<f32>() < self.config.standing_probability {
            return vec![0.0; 3];
        }
        self.config.command_ranges.iter().map(|&[low, high]| rng.random_range(low..=high)).collect()
    }

    fn evaluation(&self) -> EvaluationSpec {
        // 8 x 5 s: the humanoid simulates several times slower than the quadruped (`rwm bench sim`).
        evaluation::legged(8, 5.0)
    }

    fn measure(&self, next_obs: &[f32], _next_privileged: &[f32], command: &[f32], out: &mut [f32]) {
        evaluation::legged_measures(&next_obs[obs::LIN_VEL], &next_obs[obs::ANG_VEL], command, out);
    }
}

impl SimTask for G1Velocity {
    fn substeps(&self) -> usize {
        self.config.substeps
    }

    fn solver(&self) -> Solver {
        self.config.solver
    }

    fn joints(&self) -> &[JointRole] {
        &self.joints
    }

    fn tracked_points(&self) -> &[TrackedPoint] {
        &self.soles
    }

    fn reset_state(&self, rng: &mut dyn RngCore, q: &mut [f32], qdot: &mut [f32]) {
        let c = &self.config;
        for ((q, qd), &q0) in q.iter_mut().zip(qdot.iter_mut()).zip(&self.config.default_pose) {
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
        // Without body sensors: upright, at rest, no contacts.
        let none = [0.0; 26];
        let still = [[0.0; 3]; 2];
        let body = BodySensors { base: &BaseState::default(), contact_forces: &none, point_velocities: &still };
        self.observe_body(sensors, &body, obs, privileged);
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
        for (i, slot) in privileged[privileged::BODY_CONTACT].iter_mut().enumerate() {
            let force = body.contact_forces.get(i).copied().unwrap_or(0.0);
            *slot = if force > self.config.contact_threshold { 1.0 } else { 0.0 };
        }
        for f in 0..2 {
            let height = sensors.points.get(f).map_or(0.0, |p| p[2]);
            let speed = body.point_velocities.get(f).map_or(0.0, |v| v[0].hypot(v[1]));
            privileged[privileged::FOOT_HEIGHT.start + f] = height;
            privileged[privileged::FOOT_VELOCITY.start + f] = speed;
        }
        if self.config.rewards.has_clock() {
            let angle = 2.0 * PI * (self.config.gait_hz * sensors.time_s).fract();
            obs[obs::CLOCK].copy_from_slice(&[angle.sin(), angle.cos()]);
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
        body.contact_forces.iter().any(|&f| f > self.config.contact_threshold)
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

    fn env(config: G1Config, num_envs: usize, seed: u64) -> VecEnv {
        let urdf = include_str!("../../robots/g1.urdf");
        let model = RobotModel::from_str(urdf, "builtin:g1", Path::new("."), LoadOptions::default()).unwrap();
        VecEnv::new(&model, Box::new(G1Velocity::new(config)), num_envs, seed).unwrap()
    }

    fn still() -> G1Config {
        G1Config { randomize: false, ..G1Config::default() }
    }

    fn fields(layout: &Layout) -> Vec<(String, usize, usize)> {
        layout.fields.iter().map(|f| (f.name.clone(), f.offset, f.size)).collect()
    }

    fn own(v: &[(&str, usize, usize)]) -> Vec<(String, usize, usize)> {
        v.iter().map(|&(n, o, s)| (n.to_string(), o, s)).collect()
    }

    #[test]
    fn layouts_match_spec_index_by_index() {
        let l = g1_layouts();
        // Tables S2-S6: state 96 = lin vel 3, ang vel 3, gravity 3, joint pos, vel, torque 29 each.
        assert_eq!(
            fields(&l.observation),
            own(&[
                ("base_lin_vel", 0, 3),
                ("base_ang_vel", 3, 3),
                ("projected_gravity", 6, 3),
                ("joint_pos", 9, 29),
                ("joint_vel", 38, 29),
                ("joint_torque", 67, 29)
            ])
        );
        assert_eq!(l.observation.dim, 96);
        // Privileged 30 = body contacts 26, foot height 2, foot velocity 2; only the contacts are flags.
        assert_eq!(
            fields(&l.privileged),
            own(&[("body_contact", 0, 26), ("foot_height", 26, 2), ("foot_velocity", 28, 2)])
        );
        assert_eq!(l.contact_indices, (0..26).collect::<Vec<_>>());
        assert_eq!((l.action.dim, l.command.dim, l.policy_observation.dim), (29, 3, 99));
        for layout in [&l.observation, &l.action, &l.privileged, &l.policy_observation, &l.command] {
            assert!(layout.is_consistent());
        }
        // Each policy-observation field holds its source.
        let t = G1Velocity::default();
        let o: Vec<f32> = (0..96).map(|i| i as f32).collect();
        let (command, last) = ([100.0, 101.0, 102.0], [200.0; 29]);
        let mut pobs = [0.0; 99];
        t.policy_observation(&o, &command, &last, &mut pobs);
        for field in &l.policy_observation.fields {
            let want: Vec<f32> = match field.name.as_str() {
                "command_lin_vel_xy" => command[..2].to_vec(),
                "command_ang_vel_z" => command[2..].to_vec(),
                "last_joint_pos_target" => last.to_vec(),
                name => o[l.observation.get(name).unwrap().range()].to_vec(),
            };
            assert_eq!(&pobs[field.range()], want.as_slice(), "{}", field.name);
        }
        // 29 distinct joints, 26 contact links, none of them a foot.
        let mut names = G1_JOINTS.to_vec();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), 29);
        assert!(G1_CONTACT_LINKS.iter().all(|l| !G1_FEET.contains(l) && !l.contains("ankle")));
    }

    fn resting() -> Vec<f32> {
        let mut o = vec![0.0; 96];
        o[8] = -1.0;
        o
    }

    fn term_in(terms: &[RewardTerm], out: &RewardOutput, name: &str) -> f32 {
        out.terms[terms.iter().position(|t| t.name == name).unwrap_or_else(|| panic!("no term {name}"))]
    }

    fn term(out: &RewardOutput, name: &str) -> f32 {
        term_in(&G1_TABLE_S6_TERMS, out, name)
    }

    /// Both reward sets build as tasks of their own names, with their own terms and
    /// commands, and every term is finite on a resting robot.
    #[test]
    fn each_reward_set_builds_as_its_task() {
        for (name, terms, vx) in [
            ("g1_velocity", &G1_ISAAC_LAB_TERMS[..], [0.0, 1.0]),
            ("g1_velocity_table_s6", &G1_TABLE_S6_TERMS[..], [-1.0, 1.0]),
            ("g1_velocity_gait", &G1_GAIT_TERMS[..], [0.0, 1.0]),
            ("g1_velocity_stride", &G1_STRIDE_TERMS[..], [0.0, 1.0]),
        ] {
            let t = G1Velocity::new(G1Config::for_task(name).unwrap());
            assert_eq!(t.name(), name);
            let clock = if t.config().rewards.has_clock() { 2 } else { 0 };
            assert_eq!((t.layouts().observation.dim, t.layouts().policy_observation.dim), (96 + clock, 99 + clock));
            assert_eq!(t.reward_terms(), terms);
            assert_eq!(t.config().command_ranges[0], vx);
            assert!(terms.len() <= super::super::MAX_REWARD_TERMS);
            let mut state = t.new_reward_state();
            let mut rest = resting();
            rest.resize(t.layouts().observation.dim, 0.0);
            let out = t.reward(&mut state, &rest, &[0.0; 29], &rest, &[0.0; 30], &[0.5, 0.0, 0.0]);
            assert!(out.reward.is_finite() && out.terms.iter().all(|x| x.is_finite()), "{name}: {out:?}");
            let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(1);
            for _ in 0..200 {
                let c = t.sample_command(&mut rng);
                assert!(c.iter().zip(&t.config().command_ranges).all(|(x, r)| *x >= r[0] && *x <= r[1]), "{c:?}");
            }
        }
        assert!(G1Config::for_task("g1_run").is_none());
    }

    /// The gait clock: the state's clock turns at 1.25 Hz from 0 at the start of an episode
    /// and ends the policy observation; `feet_phase` pays most for the left sole at the swing
    /// height a quarter period in with the right one down, less for both down, least for the
    /// feet swapped, and the clock read back from sin and cos gives the same phase.
    #[test]
    fn the_gait_clock_turns_and_feet_phase_pays_the_foot_it_names() {
        let t = G1Velocity::new(G1Config { randomize: false, ..G1Config::for_task("g1_velocity_gait").unwrap() });
        let mut e = env(t.config().clone(), 1, 0);
        let first = e.policy_observations()[99..101].to_vec();
        assert!((first[0] - 0.0).abs() < 1e-6 && (first[1] - 1.0).abs() < 1e-6, "phase 0 at the start: {first:?}");
        let mut rows = StepBatch::new(&e.info().layouts);
        for _ in 0..10 {
            e.step(&[0.0; 29], &mut rows).unwrap();
        }
        // 10 steps of 20 ms: phi = 0.2 s x 1.25 Hz = 0.25, a quarter turn.
        let quarter = &e.policy_observations()[99..101];
        assert!((quarter[0] - 1.0).abs() < 1e-4 && quarter[1].abs() < 1e-4, "{quarter:?}");
        let clock = [1.0, 0.0];
        let swing = t.feet_phase(&clock, &[0.08, 0.0]);
        let both_down = t.feet_phase(&clock, &[0.0, 0.0]);
        let swapped = t.feet_phase(&clock, &[0.0, 0.08]);
        assert!((swing - 1.0).abs() < 1e-6, "{swing}");
        assert!(swing > both_down && both_down > swapped, "{swing} {both_down} {swapped}");
        assert!((both_down - (-0.0064f32 / 0.01).exp()).abs() < 1e-5, "{both_down}");
        // Three quarters in, it is the right foot's turn.
        assert!((t.feet_phase(&[-1.0, 0.0], &[0.0, 0.08]) - 1.0).abs() < 1e-6);
        // Standing still, the term pays nothing; walking on the clock it does.
        let mut next = resting();
        next.extend_from_slice(&clock);
        let mut privileged = vec![0.0; 30];
        privileged[privileged::FOOT_HEIGHT].copy_from_slice(&[0.08, 0.0]);
        let phase_of = |command: [f32; 3]| {
            let out = t.reward(&mut t.new_reward_state(), &next, &[0.0; 29], &next, &privileged, &command);
            term_in(&G1_GAIT_TERMS, &out, "feet_phase")
        };
        assert_eq!(phase_of([0.0, 0.0, 0.0]), 0.0);
        assert!((phase_of([0.5, 0.0, 0.0]) - 0.02).abs() < 1e-6, "weight 1 x dt");
    }

    /// unitree_rl_gym's contact term on hand-made clocks and soles: early in the left foot's
    /// swing share, the left up and the right down match both feet; a shuffle (both down)
    /// or the wrong foot up matches fewer; in the last tenth of the period both feet should
    /// be down. In the reward it pays only while a command asks to move, at weight 0.5.
    #[test]
    fn contact_phase_pays_the_foot_the_clock_names() {
        let t = G1Velocity::new(G1Config::for_task("g1_velocity_stride").unwrap());
        let clock = |phi: f32| [(2.0 * PI * phi).sin(), (2.0 * PI * phi).cos()];
        let at = |phi: f32, left: f32, right: f32| t.feet_contact_phase(&clock(phi), &[left, right]);
        assert_eq!(at(0.2, 0.05, 0.0), 2.0, "left swings, right stands");
        assert_eq!(at(0.2, 0.0, 0.0), 1.0, "both down: the left should be up");
        assert_eq!(at(0.2, 0.0, 0.05), 0.0, "the wrong foot up");
        assert_eq!(at(0.7, 0.0, 0.05), 2.0, "half a period on, the right swings");
        assert_eq!(at(0.97, 0.0, 0.0), 2.0, "double support at the end of the period");
        assert_eq!(at(0.47, 0.0, 0.0), 2.0, "and half a period before it");
        let mut next = resting();
        next.extend_from_slice(&clock(0.2));
        let mut privileged = vec![0.0; 30];
        privileged[privileged::FOOT_HEIGHT].copy_from_slice(&[0.05, 0.0]);
        let paid = |command: [f32; 3]| {
            let out = t.reward(&mut t.new_reward_state(), &next, &[0.0; 29], &next, &privileged, &command);
            term_in(&G1_STRIDE_TERMS, &out, "feet_contact_phase")
        };
        assert_eq!(paid([0.0, 0.0, 0.0]), 0.0);
        assert!((paid([0.5, 0.0, 0.0]) - 0.5 * 2.0 * 0.02).abs() < 1e-6, "weight 0.5, two feet, dt");
    }

    /// Isaac Lab's gait terms (without the alternation condition) on hand-made foot states:
    /// single stance pays the shorter of stance and air time, capped at 0.4 s, only while a
    /// command asks to move; double stance and flight pay nothing; a sole that slides while
    /// down costs its speed.
    #[test]
    fn gait_terms_reward_single_stance_and_cost_sliding() {
        let t = G1Velocity::new(G1Config { biped_alternation: false, ..G1Config::default() });
        let dt = 0.02f32;
        let term = |out: &RewardOutput, name: &str| term_in(&G1_ISAAC_LAB_TERMS, out, name) / dt;
        let feet = |left: f32, right: f32, slide: [f32; 2]| {
            let mut p = [0.0f32; 30];
            p[privileged::FOOT_HEIGHT].copy_from_slice(&[left, right]);
            p[privileged::FOOT_VELOCITY].copy_from_slice(&slide);
            p
        };
        let (o, a, walk) = (resting(), [0.0f32; 29], [0.6f32, 0.0, 0.0]);
        let mut state = t.new_reward_state();
        // Both feet down for 10 steps: double stance, nothing.
        for _ in 0..10 {
            let out = t.reward(&mut state, &o, &a, &o, &feet(0.0, 0.0, [0.0; 2]), &walk);
            assert_eq!(term(&out, "feet_air_time_biped"), 0.0);
        }
        // The right foot lifts: the left has stood 11 steps, the right is 1 step in the air.
        let out = t.reward(&mut state, &o, &a, &o, &feet(0.0, 0.05, [0.0; 2]), &walk);
        assert!((term(&out, "feet_air_time_biped") - 0.75 * dt).abs() < 1e-6);
        // 30 steps later the swing lasts 0.62 s and the stance 0.82 s: the cap, 0.4 s.
        let mut out = out;
        for _ in 0..30 {
            out = t.reward(&mut state, &o, &a, &o, &feet(0.0, 0.05, [0.0; 2]), &walk);
        }
        assert!((term(&out, "feet_air_time_biped") - 0.75 * 0.4).abs() < 1e-6);
        // The same stance with a standing command pays nothing.
        let still = t.reward(&mut state.clone(), &o, &a, &o, &feet(0.0, 0.05, [0.0; 2]), &[0.05, 0.0, 0.0]);
        assert_eq!(term(&still, "feet_air_time_biped"), 0.0);
        // Both feet in the air: nothing.
        let out = t.reward(&mut state, &o, &a, &o, &feet(0.05, 0.05, [0.0; 2]), &walk);
        assert_eq!(term(&out, "feet_air_time_biped"), 0.0);
        // Sliding: the left sole is down and moves at 0.3 m/s, the right moves 2 m/s in the air.
        let out = t.reward(&mut state, &o, &a, &o, &feet(0.0, 0.05, [0.3, 2.0]), &walk);
        assert!((term(&out, "feet_slide") + 0.1 * 0.3).abs() < 1e-6, "{}", term(&out, "feet_slide"));
    }

    /// With the alternation condition (the default), single stance pays only on a foot
    /// that stepped after the other: a stride L, R, L pays on every stance after the first,
    /// a hop that lands on the left foot again and again with the right held up pays nothing,
    /// and standing on one leg from the start pays nothing.
    #[test]
    fn single_stance_pays_a_stride_and_not_a_hop() {
        let t = G1Velocity::default();
        assert!(t.config().biped_alternation);
        let dt = 0.02f32;
        let (o, a, walk) = (resting(), [0.0f32; 29], [0.6f32, 0.0, 0.0]);
        let feet = |left: f32, right: f32| {
            let mut p = [0.0f32; 30];
            p[privileged::FOOT_HEIGHT].copy_from_slice(&[left, right]);
            p
        };
        // Runs `steps` steps of one foot state and returns the biped term paid, in seconds.
        let run = |state: &mut RewardState, left: f32, right: f32, steps: usize| -> f32 {
            (0..steps)
                .map(|_| {
                    term_in(
                        &G1_ISAAC_LAB_TERMS,
                        &t.reward(state, &o, &a, &o, &feet(left, right), &walk),
                        "feet_air_time_biped",
                    )
                })
                .sum::<f32>()
                / (0.75 * dt)
        };
        // Standing on the left leg from the start, the right held up: never a step, no pay.
        let mut state = t.new_reward_state();
        assert_eq!(run(&mut state, 0.0, 0.1, 50), 0.0);
        // A stride: right swings (left never stepped: nothing), right lands, left swings
        // (right stepped after the left: pays), left lands, right swings (pays).
        let mut state = t.new_reward_state();
        run(&mut state, 0.0, 0.0, 5);
        assert_eq!(run(&mut state, 0.0, 0.1, 20), 0.0);
        run(&mut state, 0.0, 0.0, 2);
        let second = run(&mut state, 0.1, 0.0, 20);
        run(&mut state, 0.0, 0.0, 2);
        let third = run(&mut state, 0.0, 0.1, 20);
        assert!(second > 0.5 && third > 0.5, "{second} {third}");
        // A hop: the left foot lands again and again, the right foot held up. The first
        // landing is a first step (nothing came before it); the repeats pay nothing.
        let mut state = t.new_reward_state();
        run(&mut state, 0.0, 0.0, 5);
        run(&mut state, 0.1, 0.1, 5);
        run(&mut state, 0.0, 0.1, 10);
        let mut hop = 0.0;
        for _ in 0..5 {
            hop += run(&mut state, 0.1, 0.1, 5);
            hop += run(&mut state, 0.0, 0.1, 10);
        }
        assert_eq!(hop, 0.0);
        // Without the condition the same hop pays.
        let isaac = G1Velocity::new(G1Config { biped_alternation: false, ..G1Config::default() });
        let mut state = isaac.new_reward_state();
        let paid: f32 = (0..5)
            .flat_map(|_| [(0.1, 5), (0.0, 10)])
            .flat_map(|(l, n)| std::iter::repeat_n(l, n))
            .map(|l| {
                term_in(
                    &G1_ISAAC_LAB_TERMS,
                    &isaac.reward(&mut state, &o, &a, &o, &feet(l, 0.1), &walk),
                    "feet_air_time_biped",
                )
            })
            .sum();
        assert!(paid > 0.0);
    }

    #[test]
    fn each_reward_term_on_hand_built_states() {
        let t = G1Velocity::new(G1Config::table_s6());
        let dt = 0.02f32;
        let mut state = t.new_reward_state();
        let o = resting();
        let mut next = resting();
        next[obs::LIN_VEL.start] = 0.5;
        next[obs::LIN_VEL.start + 1] = -0.2;
        next[obs::LIN_VEL.start + 2] = 0.1;
        next[obs::ANG_VEL.start] = 0.2;
        next[obs::ANG_VEL.start + 1] = 0.1;
        next[obs::ANG_VEL.start + 2] = -0.5;
        next[obs::GRAVITY.start + 1] = 0.3;
        next[obs::JOINT_POS.start] = 0.4; // hip pitch: not in the deviation term
        next[obs::JOINT_POS.start + 1] = -0.1; // hip roll
        next[obs::JOINT_POS.start + 18] = 0.25; // left elbow
        next[obs::JOINT_VEL.start + 3] = -0.2; // qddot = -10
        next[obs::JOINT_TORQUE.start + 9] = 30.0;
        let mut action = [0.0; 29];
        action[4] = 0.4;
        let mut p = [0.0; 30];
        p[0] = 1.0; // pelvis
        p[15] = 1.0; // left elbow link
        p[privileged::FOOT_HEIGHT.start] = 0.05; // left foot in the air, moving at 1 m/s
        p[privileged::FOOT_VELOCITY.start] = 1.0;
        p[privileged::FOOT_HEIGHT.start + 1] = 0.0; // right foot down and still
        let command = [0.0, 0.0, 0.5];
        let out = t.reward(&mut state, &o, &action, &next, &p, &command);
        let close = |name: &str, want: f32| {
            let got = term(&out, name);
            assert!((got - want).abs() <= 1e-6 * want.abs().max(1.0), "{name}: {got} != {want}");
        };
        // |c_xy - v_xy|^2 = 0.25 + 0.04; (c_z - w_z)^2 = 1.0.
        close("track_lin_vel_xy", dt * (-0.29f32 / 0.25).exp());
        close("track_ang_vel_z", dt * 0.5 * (-1.0f32 / 0.25).exp());
        close("lin_vel_z", dt * -2.0 * 0.01);
        close("ang_vel_xy", dt * -0.05 * 0.05);
        close("joint_torque", dt * -2.5e-5 * 900.0);
        close("joint_acc", dt * -2.5e-7 * 100.0);
        close("action_rate", dt * -0.05 * 0.16);
        close("feet_air_time", 0.0);
        close("undesired_contacts", -dt * 2.0); // weight -1.0, two body contacts
        close("flat_orientation", dt * -5.0 * 0.09);
        // Left: (0.05 - 0.08)^2 tanh(2); right: still, so nothing.
        close("foot_clearance", dt * (-(0.03f32 * 0.03) * 2.0f32.tanh() / 0.05).exp());
        close("joint_deviation", -dt * 0.35); // weight -1.0: hip roll 0.1 + elbow 0.25
        close("termination", -dt * 200.0); // a body contact ends the episode
        let sum: f32 = out.terms.iter().sum();
        assert!((sum - out.reward).abs() < 1e-6 && !out.terminated);
        assert_eq!(&state.values[PREV_ACTION], &action);
        assert_eq!(&state.values[AIR_TIME], &[dt, 0.0]);

        // Without a body contact the robot is still up: no termination penalty.
        let mut up = p;
        up[privileged::BODY_CONTACT].fill(0.0);
        let out = t.reward(&mut state, &o, &action, &next, &up, &command);
        assert_eq!(term(&out, "termination"), 0.0);
        assert_eq!(term(&out, "undesired_contacts"), 0.0);
    }

    #[test]
    fn holds_its_default_pose_for_20_s() {
        let mut env = env(still(), 1, 0);
        let mut batch = StepBatch::new(&env.info().layouts);
        let zero = [0.0; 29];
        let mut heights = Vec::new();
        for _ in 0..999 {
            batch.clear();
            env.step(&zero, &mut batch).unwrap();
            let row = batch.get(0).unwrap();
            assert!(!row.terminated, "fell at step {}: {:?}", row.step, row.next_privileged);
            heights.push(env.base_state(0).unwrap().position[2]);
            if row.step >= 50 {
                let p = row.next_privileged;
                assert!(p[privileged::FOOT_HEIGHT].iter().all(|h| h.abs() < 0.01), "soles {p:?}");
                assert!(p[privileged::FOOT_VELOCITY].iter().all(|s| *s < 0.02), "sole speeds {p:?}");
            }
        }
        // The pelvis settles near the 0.76 m of the default pose and stays within 2 cm.
        let settled = heights[50];
        assert!((settled - 0.76).abs() < 0.04, "stands at {settled} m");
        let (low, high) = heights[50..].iter().fold((f32::MAX, f32::MIN), |(l, h), &z| (l.min(z), h.max(z)));
        assert!(high - settled < 0.02 && settled - low < 0.02, "pelvis {low}..{high} from {settled}");
        let base = env.base_state(0).unwrap();
        assert!(base.position[0].abs() < 0.05 && base.position[1].abs() < 0.05, "{:?}", base.position);
        let g = &env.policy_observations()[6..9];
        // Upright within 9 degrees (the PD sag of the default pose leans the pelvis back by up to 3.4).
        assert!(g[0].hypot(g[1]) < 0.15, "upright: gravity {g:?}");
        let mass = env.robot_mass(0).unwrap();
        assert!((mass - 33.79).abs() < 0.01, "mass {mass}");
    }

    /// Regression: at knee Kp 200 the randomized robots rolled over their heels at zero
    /// action (all 4 fell within 3 s); see the module docs for the knee gain.
    #[test]
    fn randomized_robots_stand_5_s_at_zero_action() {
        let n = 4;
        let mut env = env(G1Config::default(), n, 0);
        let mut batch = StepBatch::new(&env.info().layouts);
        let zero = vec![0.0; n * 29];
        let mut fell = vec![false; n];
        for _ in 0..250 {
            batch.clear();
            env.step(&zero, &mut batch).unwrap();
            for (f, &t) in fell.iter_mut().zip(&batch.terminated) {
                *f |= t;
            }
        }
        let falls = fell.iter().filter(|&&f| f).count();
        assert!(falls <= 1, "{falls} of {n} randomized robots fell within 5 s: {fell:?}");
    }

    #[test]
    fn pushed_over_it_terminates_on_body_contact() {
        let mut env = env(still(), 1, 0);
        let mut batch = StepBatch::new(&env.info().layouts);
        for _ in 0..50 {
            env.step(&[0.0; 29], &mut batch).unwrap();
        }
        let mut base = env.base_state(0).unwrap();
        base.linear_velocity = [0.0, 3.0, 0.0];
        env.set_base_state(0, &base);
        let ended = (0..150).find_map(|_| {
            batch.clear();
            env.step(&[0.0; 29], &mut batch).unwrap();
            let row = batch.get(0).unwrap();
            row.terminated.then(|| row.next_privileged[privileged::BODY_CONTACT].to_vec())
        });
        let contacts = ended.expect("a 3 m/s sideways push did not knock it over");
        assert!(contacts.contains(&1.0), "terminated with a body contact: {contacts:?}");
        // The next episode starts standing.
        assert!((env.policy_observations()[8] + 1.0).abs() < 1e-4);
    }

    #[test]
    fn same_seed_same_trajectory_with_randomization() {
        let run = |seed: u64| {
            let mut env = env(G1Config::default(), 2, seed);
            let mut batch = StepBatch::new(&env.info().layouts);
            let actions: Vec<f32> = (0..58).map(|i| ((i as f32) * 0.53).sin() * 0.2).collect();
            for _ in 0..40 {
                env.step(&actions, &mut batch).unwrap();
            }
            batch
        };
        let (a, b, c) = (run(9), run(9), run(10));
        assert_eq!(a, b);
        assert_ne!(a.obs, c.obs);
    }
}
