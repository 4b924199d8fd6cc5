//! `cartpole_swingup`: swing a passive pole up by moving its cart, and balance it, without
//! running off the rail (robot: `robots/cartpole.urdf`).
//!
//! Robot: 1 kg cart on a rail (joint `slider`, prismatic along +x, limits +-2 m, effort
//! limit 20 N), carrying a passive 1 m, 0.1 kg pole (joint `hinge`, continuous, axis +y,
//! no actuator, no torque). 50 Hz control, physics 200 Hz (4 substeps), 10 s episodes
//! (500 steps). The hinge angle q is 0 hanging; the task angle is theta = q + pi (mod 2 pi),
//! **theta = 0 upright**. The cart is a PD position controller, Kp 40 N/m, Kd 5 N s/m.
//!
//! - Action 1 = cart position target, x* = 1.5 * a m for a in [-1, 1].
//! - World-model state 6 = cart position x (m), cart velocity (m/s), cos theta (1),
//!   sin theta (1), pole angular velocity theta_dot (rad/s), cart force applied during the
//!   last physics substep (N).
//! - Privileged 1 = pole tip height above the hinge (m): +1 upright, -1 hanging.
//! - Policy observation 7 = state 6, last action 1. No command.
//! - Termination: |x| > 1.8 m (near the rail's 2 m end stop) or a non-finite state.
//! - Start: x and q uniform in [-0.2, 0.2] (m, rad around hanging), velocities uniform in
//!   [-0.1, 0.1] (m/s, rad/s).
//! - Reward (summed, times dt = 0.02 s), from o_{t+1} except the action rate:
//!   upright (1 + cos theta) / 2, weight 1.0; centered exp(-x^2 / 1 m^2), weight 0.2;
//!   pole velocity theta_dot^2, weight -0.001; cart velocity x_dot^2, weight -0.001;
//!   cart force F^2, weight -1e-4; action rate (a_t - a_{t-1})^2, weight -0.01.
//! - Reward state: `[a_{t-1}]` (0 at an episode start).

use rand::{Rng, RngCore};

use super::evaluation::{self, EvaluationSpec};
use super::{
    weighted_reward, ActuatorRole, JointRole, Layout, RewardOutput, RewardState, RewardTerm, Sensors, SimTask, Task,
    TaskLayouts,
};
use crate::sim::TrackedPoint;

/// Reward terms of `cartpole_swingup`, in [`RewardOutput::terms`] order.
pub(crate) const CARTPOLE_REWARD_TERMS: [RewardTerm; 6] = [
    RewardTerm { name: "upright", weight: 1.0 },
    RewardTerm { name: "centered", weight: 0.2 },
    RewardTerm { name: "pole_vel", weight: -0.001 },
    RewardTerm { name: "cart_vel", weight: -0.001 },
    RewardTerm { name: "cart_force", weight: -1e-4 },
    RewardTerm { name: "action_rate", weight: -0.01 },
];

/// Settings of `cartpole_swingup` (defaults as documented in the module).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CartpoleConfig {
    /// Name of the cart's prismatic joint (default: `slider`).
    pub(crate) cart_joint: String,
    /// Name of the pole's hinge (default: `hinge`).
    pub(crate) pole_joint: String,
    /// Name of the pole link (default: `pole`).
    pub(crate) pole_link: String,
    /// Pole tip in the pole link frame (default: `[0, 0, -1]` m).
    pub(crate) tip: [f32; 3],
    /// Kp of the cart (default: 40 N/m).
    pub(crate) kp: f32,
    /// Kd of the cart (default: 5 N s/m).
    pub(crate) kd: f32,
    /// Target change per unit action (default: 1.5 m).
    pub(crate) action_scale: f32,
    /// |x| beyond which the episode terminates (default: 1.8 m).
    pub(crate) cart_limit: f32,
    /// Half-width of the initial cart position and pole angle (default: 0.2 m, rad).
    pub(crate) reset_position: f32,
    /// Half-width of the initial velocities (default: 0.1 m/s, rad/s).
    pub(crate) reset_velocity: f32,
    /// Episode length (default: 500 steps = 10 s).
    pub(crate) episode_steps: usize,
}

impl Default for CartpoleConfig {
    fn default() -> Self {
        Self {
            cart_joint: "slider".into(),
            pole_joint: "hinge".into(),
            pole_link: "pole".into(),
            tip: [0.0, 0.0, -1.0],
            kp: 40.0,
            kd: 5.0,
            action_scale: 1.5,
            cart_limit: 1.8,
            reset_position: 0.2,
            reset_velocity: 0.1,
            episode_steps: 500,
        }
    }
}

/// The `cartpole_swingup` task.
#[derive(Debug, Clone)]
pub(crate) struct CartpoleSwingup {
    config: CartpoleConfig,
    layouts: TaskLayouts,
    joints: Vec<JointRole>,
    points: Vec<TrackedPoint>,
}

/// Indices of the world-model state.
const X: usize = 0;
const X_DOT: usize = 1;
const COS: usize = 2;
const SIN: usize = 3;
const THETA_DOT: usize = 4;
const FORCE: usize = 5;

impl Default for CartpoleSwingup {
    fn default() -> Self {
        Self::new(CartpoleConfig::default())
    }
}

impl CartpoleSwingup {
    /// The task with the given settings.
    pub(crate) fn new(config: CartpoleConfig) -> Self {
        let layouts = TaskLayouts::new(
            Layout::new(&[
                ("cart_pos", 1, "m"),
                ("cart_vel", 1, "m/s"),
                ("cos_theta", 1, "1"),
                ("sin_theta", 1, "1"),
                ("pole_vel", 1, "rad/s"),
                ("cart_force", 1, "N"),
            ]),
            Layout::new(&[("cart_pos_target", 1, "1")]),
            Layout::new(&[("tip_height", 1, "m")]),
            Layout::empty(),
            vec![],
        );
        let joints = vec![
            JointRole {
                joint: config.cart_joint.clone(),
                actuator: Some(ActuatorRole {
                    kp: config.kp,
                    kd: config.kd,
                    default_position: 0.0,
                    action_scale: config.action_scale,
                    wrap_error: false,
                    armature: 0.0,
                    effort_limit: None,
                }),
            },
            JointRole { joint: config.pole_joint.clone(), actuator: None },
        ];
        let points = vec![
            TrackedPoint { link: config.pole_link.clone(), local: [0.0; 3] },
            TrackedPoint { link: config.pole_link.clone(), local: config.tip },
        ];
        Self { config, layouts, joints, points }
    }
}

impl Task for CartpoleSwingup {
    fn name(&self) -> &str {
        "cartpole_swingup"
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
        &CARTPOLE_REWARD_TERMS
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
        let o = next_obs;
        let values = [
            0.5 * (1.0 + o[COS]),
            (-o[X] * o[X]).exp(),
            o[THETA_DOT] * o[THETA_DOT],
            o[X_DOT] * o[X_DOT],
            o[FORCE] * o[FORCE],
            (a - previous_action) * (a - previous_action),
        ];
        if let Some(slot) = state.values.first_mut() {
            *slot = a;
        }
        let terminated = o[X].abs() > self.config.cart_limit || o.iter().any(|v| !v.is_finite());
        weighted_reward(self.dt(), &CARTPOLE_REWARD_TERMS, &values, terminated)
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

impl SimTask for CartpoleSwingup {
    fn joints(&self) -> &[JointRole] {
        &self.joints
    }

    fn tracked_points(&self) -> &[TrackedPoint] {
        &self.points
    }

    fn reset_state(&self, rng: &mut dyn RngCore, q: &mut [f32], qdot: &mut [f32]) {
        let (p, v) = (self.config.reset_position, self.config.reset_velocity);
        for i in 0..2 {
            q[i] = rng.random_range(-p..=p);
            qdot[i] = rng.random_range(-v..=v);
        }
    }

    fn observe(&self, sensors: &Sensors<'_>, obs: &mut [f32], privileged: &mut [f32]) {
        let pole = sensors.q[1];
        obs[X] = sensors.q[0];
        obs[X_DOT] = sensors.qdot[0];
        // theta = q + pi: cos theta = -cos q, sin theta = -sin q.
        obs[COS] = -pole.cos();
        obs[SIN] = -pole.sin();
        obs[THETA_DOT] = sensors.qdot[1];
        obs[FORCE] = sensors.effort[0];
        let [hinge, tip] = [sensors.points[0], sensors.points[1]];
        privileged[0] = tip[2] - hinge[2];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_consistent() {
        let t = CartpoleSwingup::default();
        let l = t.layouts();
        for layout in [&l.observation, &l.action, &l.privileged, &l.policy_observation, &l.command] {
            assert!(layout.is_consistent());
        }
        assert_eq!((l.observation.dim, l.action.dim, l.privileged.dim, l.policy_observation.dim), (6, 1, 1, 7));
        assert_eq!(l.observation.get("cart_force").map(|f| f.offset), Some(FORCE));
    }

    #[test]
    fn reward_on_hand_built_states() {
        let t = CartpoleSwingup::default();
        let mut state = t.new_reward_state();
        // Upright and centered at rest, action 0 after 0: 0.02 * (1 + 0.2) = 0.024.
        let o = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        let out = t.reward(&mut state, &o, &[0.0], &o, &[1.0], &[]);
        assert!((out.reward - 0.024).abs() < 1e-7, "{}", out.reward);
        // x = 1 m, 2 m/s, hanging, 4 rad/s, 10 N, action 1 after 0:
        // 0.02 * (0 + 0.2 e^-1 - 0.001 * 16 - 0.001 * 4 - 1e-4 * 100 - 0.01 * 1).
        let next = [1.0, 2.0, -1.0, 0.0, 4.0, 10.0];
        let out = t.reward(&mut state, &o, &[1.0], &next, &[-1.0], &[]);
        let expected = 0.02 * (0.2 * (-1.0f32).exp() - 0.016 - 0.004 - 0.01 - 0.01);
        assert!((out.reward - expected).abs() < 1e-7, "{} vs {expected}", out.reward);
        assert!(!out.terminated);
    }

    #[test]
    fn terminates_beyond_the_rail_limit() {
        let t = CartpoleSwingup::default();
        let mut state = t.new_reward_state();
        let o = [1.79, 0.0, -1.0, 0.0, 0.0, 0.0];
        assert!(!t.reward(&mut state, &o, &[0.0], &o, &[-1.0], &[]).terminated);
        for x in [1.81, -1.81] {
            let beyond = [x, 0.0, -1.0, 0.0, 0.0, 0.0];
            assert!(t.reward(&mut state, &o, &[0.0], &beyond, &[-1.0], &[]).terminated);
        }
    }
}
