//! `pendulum_swingup`: swing a pole on a fixed base up and balance it, with an actuator too
//! weak to lift it directly (robot: `robots/pendulum.urdf`).
//!
//! Robot: 1 m, 1 kg pole hinged on a post (joint `hinge`, continuous, axis +y), 50 Hz
//! control, physics 200 Hz (4 substeps), 10 s episodes (500 steps). The joint angle q is 0
//! hanging straight down. The task angle is theta = q + pi (mod 2 pi): **theta = 0 is
//! upright**, theta = +-pi hanging. The actuator is a PD position controller, Kp 10 N m/rad,
//! Kd 0.5 N m s/rad, effort limit 2.0 N m from the URDF, which is 41% of
//! m g l_com = 4.905 N m: held at full effort it tilts the pole by at most ~50 degrees, so
//! the policy must pump energy.
//!
//! - Action 1 = joint position target, q* = 0 + pi * a rad for a in [-1, 1] (a = 0 hangs;
//!   a = +-1 asks for upright; the PD error is wrapped into [-pi, pi)).
//! - World-model state 4 = cos theta (1), sin theta (1), theta_dot = q_dot (rad/s),
//!   joint torque applied during the last physics substep (N m).
//! - Privileged 1 = pole tip height above the hinge (m): +1 upright, -1 hanging (regression).
//! - Policy observation 5 = state 4, last action 1. No command.
//! - Termination: |theta_dot| > 25 rad/s (spinning out) or a non-finite state; otherwise the
//!   episode ends by time-out.
//! - Start: q uniform in [-0.2, 0.2] rad around hanging, q_dot uniform in [-0.2, 0.2] rad/s.
//! - Reward (summed, times dt = 0.02 s), all from o_{t+1} except the action rate:
//!   upright (1 + cos theta) / 2, weight 1.0; joint velocity theta_dot^2, weight -0.001;
//!   joint torque tau^2, weight -0.01; action rate (a_t - a_{t-1})^2, weight -0.01.
//! - Reward state: `[a_{t-1}]` (0 at an episode start).

use std::f32::consts::PI;

use rand::{Rng, RngCore};

use super::evaluation::{self, EvaluationSpec};
use super::{
    weighted_reward, ActuatorRole, JointRole, Layout, RewardOutput, RewardState, RewardTerm, Sensors, SimTask, Task,
    TaskLayouts,
};
use crate::sim::TrackedPoint;

/// Reward terms of `pendulum_swingup`, in [`RewardOutput::terms`] order.
pub(crate) const PENDULUM_REWARD_TERMS: [RewardTerm; 4] = [
    RewardTerm { name: "upright", weight: 1.0 },
    RewardTerm { name: "joint_vel", weight: -0.001 },
    RewardTerm { name: "joint_torque", weight: -0.01 },
    RewardTerm { name: "action_rate", weight: -0.01 },
];

/// Settings of `pendulum_swingup` (defaults as documented in the module).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PendulumConfig {
    /// Name of the hinge joint in the URDF (default: `hinge`).
    pub(crate) joint: String,
    /// Name of the pole link (default: `pole`).
    pub(crate) pole_link: String,
    /// Pole tip in the pole link frame (default: `[0, 0, -1]` m).
    pub(crate) tip: [f32; 3],
    /// Kp (default: 10 N m/rad: twice m g l_com, so that the target "upright" (a = +-1, the
    /// edge of the action range) holds the pole there; with Kp 5, about m g l_com, that hold
    /// was neutral and MBPO policies let the pole drift to offsets of up to 0.25 rad).
    pub(crate) kp: f32,
    /// Kd (default: 0.5 N m s/rad).
    pub(crate) kd: f32,
    /// Target change per unit action (default: pi rad).
    pub(crate) action_scale: f32,
    /// |theta_dot| beyond which the episode terminates (default: 25 rad/s).
    pub(crate) max_velocity: f32,
    /// Half-width of the initial angle around hanging (default: 0.2 rad).
    pub(crate) reset_angle: f32,
    /// Half-width of the initial velocity (default: 0.2 rad/s).
    pub(crate) reset_velocity: f32,
    /// Episode length (default: 500 steps = 10 s).
    pub(crate) episode_steps: usize,
}

impl Default for PendulumConfig {
    fn default() -> Self {
        Self {
            joint: "hinge".into(),
            pole_link: "pole".into(),
            tip: [0.0, 0.0, -1.0],
            kp: 10.0,
            kd: 0.5,
            action_scale: PI,
            max_velocity: 25.0,
            reset_angle: 0.2,
            reset_velocity: 0.2,
            episode_steps: 500,
        }
    }
}

impl PendulumConfig {
    /// These settings with a binding's hinge (`joints`, one), `kp`, `kd` and `action_scale`.
    pub(crate) fn with_binding(mut self, b: &crate::binding::RobotBinding) -> Result<Self, crate::ActorError> {
        if !b.joints.is_empty() {
            b.check_len("joints", Some(&b.joints), 1)?;
            self.joint.clone_from(&b.joints[0]);
        }
        for (key, given) in [
            ("feet", b.feet.is_some()),
            ("base_link", b.base_link.is_some()),
            ("default_pose", b.default_pose.is_some()),
        ] {
            if given {
                return Err(b.error(key, "pendulum_swingup has no such role (it reads joints, kp, kd, action_scale)"));
            }
        }
        self.kp = b.kp.unwrap_or(self.kp);
        self.kd = b.kd.unwrap_or(self.kd);
        self.action_scale = b.action_scale.unwrap_or(self.action_scale);
        Ok(self)
    }
}

/// The `pendulum_swingup` task.
#[derive(Debug, Clone)]
pub(crate) struct PendulumSwingup {
    config: PendulumConfig,
    layouts: TaskLayouts,
    joints: Vec<JointRole>,
    points: Vec<TrackedPoint>,
}

/// Indices of the world-model state.
const COS: usize = 0;
const SIN: usize = 1;
const VEL: usize = 2;
const TORQUE: usize = 3;

impl Default for PendulumSwingup {
    fn default() -> Self {
        Self::new(PendulumConfig::default())
    }
}

impl PendulumSwingup {
    /// The task with the given settings.
    pub(crate) fn new(config: PendulumConfig) -> Self {
        let layouts = TaskLayouts::new(
            Layout::new(&[
                ("cos_theta", 1, "1"),
                ("sin_theta", 1, "1"),
                ("joint_vel", 1, "rad/s"),
                ("joint_torque", 1, "N m"),
            ]),
            Layout::new(&[("joint_pos_target", 1, "1")]),
            Layout::new(&[("tip_height", 1, "m")]),
            Layout::empty(),
            vec![],
        );
        let joints = vec![JointRole {
            joint: config.joint.clone(),
            actuator: Some(ActuatorRole {
                kp: config.kp,
                kd: config.kd,
                default_position: 0.0,
                action_scale: config.action_scale,
                wrap_error: true,
                armature: 0.0,
                effort_limit: None,
            }),
        }];
        let points = vec![
            TrackedPoint { link: config.pole_link.clone(), local: [0.0; 3] },
            TrackedPoint { link: config.pole_link.clone(), local: config.tip },
        ];
        Self { config, layouts, joints, points }
    }
}

impl Task for PendulumSwingup {
    fn name(&self) -> &str {
        "pendulum_swingup"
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
        &PENDULUM_REWARD_TERMS
    }

    fn new_reward_state(&self) -> RewardState {
        RewardState { values: vec![0.0] }
    }

    fn reward(
        &self,
        state: &mut RewardState,
        _obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        _next_privileged: &[f32],
        _command: &[f32],
    ) -> RewardOutput {
        let previous_action = state.values.first().copied().unwrap_or(0.0);
        let a = action[0];
        let values = [
            0.5 * (1.0 + next_obs[COS]),
            next_obs[VEL] * next_obs[VEL],
            next_obs[TORQUE] * next_obs[TORQUE],
            (a - previous_action) * (a - previous_action),
        ];
        if let Some(slot) = state.values.first_mut() {
            *slot = a;
        }
        let terminated = next_obs[VEL].abs() > self.config.max_velocity || next_obs.iter().any(|v| !v.is_finite());
        weighted_reward(self.dt(), &PENDULUM_REWARD_TERMS, &values, terminated)
    }

    fn sample_command(&self, _rng: &mut dyn RngCore) -> Vec<f32> {
        Vec::new()
    }

    fn evaluation(&self) -> EvaluationSpec {
        evaluation::SWING_UP
    }

    fn measure(&self, next_obs: &[f32], _next_privileged: &[f32], _command: &[f32], out: &mut [f32]) {
        out[0] = evaluation::upright(next_obs[COS], next_obs[SIN]);
    }
}

impl SimTask for PendulumSwingup {
    fn joints(&self) -> &[JointRole] {
        &self.joints
    }

    fn tracked_points(&self) -> &[TrackedPoint] {
        &self.points
    }

    fn reset_state(&self, rng: &mut dyn RngCore, q: &mut [f32], qdot: &mut [f32]) {
        let (a, v) = (self.config.reset_angle, self.config.reset_velocity);
        q[0] = rng.random_range(-a..=a);
        qdot[0] = rng.random_range(-v..=v);
    }

    fn observe(&self, sensors: &Sensors<'_>, obs: &mut [f32], privileged: &mut [f32]) {
        let q = sensors.q[0];
        // theta = q + pi: cos theta = -cos q, sin theta = -sin q.
        obs[COS] = -q.cos();
        obs[SIN] = -q.sin();
        obs[VEL] = sensors.qdot[0];
        obs[TORQUE] = sensors.effort[0];
        let [hinge, tip] = [sensors.points[0], sensors.points[1]];
        privileged[0] = tip[2] - hinge[2];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_consistent() {
        let t = PendulumSwingup::default();
        let l = t.layouts();
        for layout in [&l.observation, &l.action, &l.privileged, &l.policy_observation, &l.command] {
            assert!(layout.is_consistent());
        }
        assert_eq!((l.observation.dim, l.action.dim, l.privileged.dim), (4, 1, 1));
        assert_eq!(l.policy_observation.dim, l.observation.dim + l.command.dim + l.action.dim);
    }

    #[test]
    fn reward_on_hand_built_states() {
        let t = PendulumSwingup::default();
        let mut state = t.new_reward_state();
        // Upright, at rest, no torque, first action 0.5 after 0: 0.02 * (1 - 0.01 * 0.25).
        let upright = [1.0, 0.0, 0.0, 0.0];
        let out = t.reward(&mut state, &upright, &[0.5], &upright, &[1.0], &[]);
        assert!((out.reward - 0.02 * (1.0 - 0.0025)).abs() < 1e-7, "{}", out.reward);
        assert!(!out.terminated);
        assert_eq!(state.values, [0.5]);
        // Hanging (cos theta = -1), 3 rad/s, 2 N m, same action again:
        // 0.02 * (0 - 0.001 * 9 - 0.01 * 4 - 0) = -0.00098.
        let hanging = [-1.0, 0.0, 3.0, 2.0];
        let out = t.reward(&mut state, &upright, &[0.5], &hanging, &[-1.0], &[]);
        assert!((out.reward + 0.00098).abs() < 1e-7, "{}", out.reward);
        let sum: f32 = out.terms.iter().sum();
        assert!((sum - out.reward).abs() < 1e-7);
        assert!((out.terms[2] + 0.02 * 0.01 * 4.0).abs() < 1e-7);
    }

    #[test]
    fn spinning_out_terminates() {
        let t = PendulumSwingup::default();
        let mut state = t.new_reward_state();
        let spinning = [0.0, 1.0, 30.0, 0.0];
        assert!(t.reward(&mut state, &spinning, &[0.0], &spinning, &[0.0], &[]).terminated);
    }

    #[test]
    fn observation_puts_upright_at_theta_zero() {
        let t = PendulumSwingup::default();
        let (mut obs, mut privileged) = ([0.0; 4], [0.0]);
        let sensors = Sensors {
            q: &[PI],
            qdot: &[1.5],
            effort: &[-2.0],
            points: &[[0.0, 0.1, 1.5], [0.0, 0.1, 2.5]],
            time_s: 0.0,
        };
        t.observe(&sensors, &mut obs, &mut privileged);
        assert!((obs[COS] - 1.0).abs() < 1e-6 && obs[SIN].abs() < 1e-6);
        assert_eq!((obs[VEL], obs[TORQUE], privileged[0]), (1.5, -2.0, 1.0));
        let mut pobs = [0.0; 5];
        t.policy_observation(&obs, &[], &[0.3], &mut pobs);
        assert_eq!(pobs[4], 0.3);
    }

    /// Regression: with Kp 5 (about m g l_com) the target "upright" (a = +-1) held the pole
    /// almost neutrally, and trained policies left it resting up to 0.25 rad off upright.
    /// With the default Kp the same target brings a pole started 0.15 rad off back up within 4 s.
    #[test]
    fn the_upright_target_holds_the_pole_upright() {
        use crate::sim::{wrap_angle, PdActuator, SimConfig, SimWorld};
        let model = crate::urdf::RobotModel::from_str(
            include_str!("../../robots/pendulum.urdf"),
            "pendulum",
            std::path::Path::new("."),
            crate::urdf::LoadOptions::default(),
        )
        .unwrap();
        // Returns the largest |theta| over the last 0.5 s of 4 s under the target a = 1.
        let offset_after_4s = |kp: f32| {
            let t = PendulumSwingup::new(PendulumConfig { kp, ..PendulumConfig::default() });
            let act = t.joints()[0].actuator.clone().unwrap();
            let pd = PdActuator { kp: act.kp, kd: act.kd, effort: 2.0, wrap_error: true };
            let target = act.default_position + act.action_scale;
            let mut world = SimWorld::new(&model, &["hinge".to_string()], &[], &SimConfig::default()).unwrap();
            world.set_joint_state(&[PI - 0.15], &[0.0]);
            let (mut q, mut qd, mut worst) = ([0.0], [0.0], 0.0f32);
            for step in 0..800 {
                // The task's drive: the target set once per 20 ms control step.
                if step % 4 == 0 {
                    world.set_joint_drive(0, target, &pd);
                }
                world.step();
                world.joint_state(&mut q, &mut qd);
                if step >= 700 {
                    worst = worst.max(wrap_angle(q[0] - PI).abs());
                }
            }
            worst
        };
        let (default, old) = (offset_after_4s(PendulumConfig::default().kp), offset_after_4s(5.0));
        assert!(default < 0.02, "default Kp: still {default} rad off upright after 4 s (Kp 5: {old})");
        assert!(old > 2.0 * default && old > 0.04, "Kp 5 was expected to leave the pole off upright: {old} rad");
    }
}
