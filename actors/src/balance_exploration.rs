//! Balance-keeping exploration: the humanoid's data-collection policy, suboptimal on purpose
//! (paper Sec. 5, Algorithm 1: the world model is pretrained on data from suboptimal
//! policies).
//!
//! The robot stands on PD alone (`task::g1`) and this policy moves its joint targets
//! around the default pose q0 so that it sways, shifts its weight, bends its waist and
//! swings its arms, while simple reflexes keep it from tipping over. Per environment, the
//! joint offsets from q0 (rad) are:
//!
//!   noise:    x_j(t), one Ornstein-Uhlenbeck process per joint (dx = -theta x dt +
//!             sigma_j sqrt(2 theta) dW, stationary std sigma_j of the joint's group),
//!             times the environment's activity level m;
//!   sway:     s_y(t) lateral and s_x(t) fore-aft, slower OU processes (stds
//!             `lateral_sway_std`, `fore_aft_sway_std`, rate `sway_rate`) times m, applied
//!             as leg synergies: hip roll += s_y, ankle roll -= s_y (both legs lean
//!             sideways as a parallelogram, moving the pelvis sideways over the feet);
//!             ankle pitch += s_x, hip pitch -= s_x;
//!   reflexes: from the policy observation (projected gravity g and base angular velocity
//!             w, base frame):
//!             ankle pitch += k_pitch * g_x + k_pitch_rate * w_y,
//!             hip pitch   += k_hip_pitch * g_x,
//!             ankle roll  += k_roll * g_y + k_roll_rate * w_x,
//!             hip roll    += k_hip_roll * g_y;
//!   bias:     ankle pitch += `ankle_pitch_bias` (-0.04 rad), leaning the body forward.
//!
//! g_x > 0 when the pelvis leans forward, w_y > 0 while it pitches forward (nose down).
//! The reflexes stiffen the ankles against tilt and damp the slow rocking of the body on its
//! feet (the joints' own PD damping is small, see `task::g1`).
//!
//! The action is offset / action_scale, clipped to [-1, 1]. Each environment redraws its
//! activity level m uniformly from `activity` every `redraw_s` seconds (staggered), so the
//! data holds calm stretches and busy ones.
//!
//! The settings were found on 8 randomized robots with the example `g1_falls`, which counts
//! the falls (`cargo run --release -p rwm-actors --example g1_falls -- 8 STEPS all` with
//! `G1_POLICY=k_pitch=...`). The fore-aft sway is the smallest and the ankle pitch bias
//! leans the body forward because the robot falls backwards most easily: the heel is the
//! short side of the foot (`task::g1`). The roll and hip reflexes stay at 0: at +-0.3 the
//! falls were too rare to tell them from 0. The robot sways and shifts its weight but
//! does not step: its feet stay down.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

use crate::task::g1::{JointGroup, G1_JOINT_GROUPS, G1_NUM_JOINTS};

/// Settings of [`BalanceExploration`].
#[derive(Debug, Clone, PartialEq)]
pub struct BalanceConfig {
    /// Stationary std of the per-joint noise of the legs' pitch joints (hip pitch, knee,
    /// ankle pitch) (default: 0.02 rad).
    pub leg_pitch_std: f32,
    /// ... of hip roll, hip yaw and ankle roll (default: 0.02 rad).
    pub leg_roll_std: f32,
    /// ... of the waist yaw (default: 0.2 rad).
    pub waist_yaw_std: f32,
    /// ... of the waist roll and pitch (default: 0.05 rad).
    pub waist_tilt_std: f32,
    /// ... of the shoulders and elbows (default: 0.25 rad).
    pub arm_std: f32,
    /// ... of the wrists (default: 0.4 rad).
    pub(crate) wrist_std: f32,
    /// Mean-reversion rate theta of the per-joint noise (default: 1.0 1/s).
    pub(crate) noise_rate: f32,
    /// Stationary std of the lateral sway (default: 0.03 rad).
    pub lateral_sway_std: f32,
    /// Stationary std of the fore-aft sway (default: 0.01 rad; the heel is only 6.5 cm
    /// behind the ankle, see `task::g1`).
    pub fore_aft_sway_std: f32,
    /// Mean-reversion rate of the sway (default: 0.5 1/s).
    pub(crate) sway_rate: f32,
    /// Activity level m, drawn uniformly (default: [0.3, 1.0]).
    pub(crate) activity: [f32; 2],
    /// Seconds between redraws of an environment's activity level (default: 5 s).
    pub(crate) redraw_s: f32,
    /// Ankle pitch per unit forward gravity component g_x (default: 0.5 rad).
    pub k_pitch: f32,
    /// Ankle pitch per unit pitch rate w_y (default: 0.1 rad per rad/s).
    pub k_pitch_rate: f32,
    /// Constant ankle pitch offset (default: -0.04 rad; negative leans the body forward, away
    /// from the heels).
    pub ankle_pitch_bias: f32,
    /// Hip pitch per unit g_x (default: 0.0 rad).
    pub k_hip_pitch: f32,
    /// Ankle roll per unit g_y (default: 0.0 rad).
    pub k_roll: f32,
    /// Ankle roll per unit roll rate w_x (default: 0.0 rad per rad/s).
    pub k_roll_rate: f32,
    /// Hip roll per unit g_y (default: 0.0 rad).
    pub k_hip_roll: f32,
    /// Joint target change per unit action (default: 0.5 rad, as `g1_velocity`).
    pub(crate) action_scale: f32,
}

impl Default for BalanceConfig {
    fn default() -> Self {
        Self {
            leg_pitch_std: 0.02,
            leg_roll_std: 0.02,
            waist_yaw_std: 0.2,
            waist_tilt_std: 0.05,
            arm_std: 0.25,
            wrist_std: 0.4,
            noise_rate: 1.0,
            lateral_sway_std: 0.03,
            fore_aft_sway_std: 0.01,
            sway_rate: 0.5,
            activity: [0.3, 1.0],
            redraw_s: 5.0,
            k_pitch: 0.5,
            k_pitch_rate: 0.1,
            ankle_pitch_bias: -0.04,
            k_hip_pitch: 0.0,
            k_roll: 0.0,
            k_roll_rate: 0.0,
            k_hip_roll: 0.0,
            action_scale: 0.5,
        }
    }
}

/// Where the reflexes find their inputs in `g1_velocity`'s policy observation (99).
mod pobs {
    /// Base angular velocity (rad/s, base frame).
    pub(crate) const ANG_VEL: usize = 3;
    /// Projected gravity (base frame).
    pub(crate) const GRAVITY: usize = 6;
    /// Policy observation dimension.
    pub(crate) const DIM: usize = 99;
}

/// Joint-vector indices of one leg of `g1_velocity`.
#[derive(Debug, Clone, Copy)]
struct Leg {
    hip_pitch: usize,
    hip_roll: usize,
    ankle_pitch: usize,
    ankle_roll: usize,
}

/// Joint-vector index of the waist yaw.
const WAIST_YAW: usize = 12;

const LEGS: [Leg; 2] = [
    Leg { hip_pitch: 0, hip_roll: 1, ankle_pitch: 4, ankle_roll: 5 },
    Leg { hip_pitch: 6, hip_roll: 7, ankle_pitch: 10, ankle_roll: 11 },
];

/// One environment's exploration state.
#[derive(Debug, Clone)]
struct EnvBalance {
    /// Per-joint OU noise (rad). Shape: `[29]`.
    noise: Vec<f32>,
    /// Lateral and fore-aft sway (rad).
    sway: [f32; 2],
    activity: f32,
    /// Time to the next redraw (s).
    until_redraw: f32,
}

/// Balance-keeping exploration actions for N `g1_velocity` environments.
#[derive(Debug, Clone)]
pub struct BalanceExploration {
    config: BalanceConfig,
    /// Noise std of each joint (rad). Shape: `[29]`.
    joint_std: Vec<f32>,
    dt: f32,
    envs: Vec<EnvBalance>,
    rng: StdRng,
}

fn draw(range: [f32; 2], rng: &mut StdRng) -> f32 {
    if range[1] > range[0] {
        rng.random_range(range[0]..range[1])
    } else {
        range[0]
    }
}

/// One exact OU step: x' = x e^{-theta dt} + sigma sqrt(1 - e^{-2 theta dt}) n.
fn ou_step(x: f32, rate: f32, std: f32, dt: f32, rng: &mut StdRng) -> f32 {
    let decay = (-rate * dt).exp();
    let n: f32 = StandardNormal.sample(rng);
    x * decay + std * (1.0 - decay * decay).max(0.0).sqrt() * n
}

impl BalanceExploration {
    /// Exploration for `num_envs` `g1_velocity` environments (50 Hz control), seeded by `seed`.
    pub fn g1(config: BalanceConfig, num_envs: usize, seed: u64) -> Self {
        let dt = 0.02;
        let mut joint_std: Vec<f32> = G1_JOINT_GROUPS
            .iter()
            .map(|group| match group {
                JointGroup::HipPitch | JointGroup::Knee => config.leg_pitch_std,
                JointGroup::HipRollYaw | JointGroup::Ankle => config.leg_roll_std,
                JointGroup::Waist => config.waist_tilt_std,
                JointGroup::Arm => config.arm_std,
                JointGroup::Wrist => config.wrist_std,
            })
            .collect();
        joint_std[WAIST_YAW] = config.waist_yaw_std;
        for leg in LEGS {
            joint_std[leg.ankle_pitch] = config.leg_pitch_std;
        }
        let mut rng = StdRng::seed_from_u64(seed);
        let envs = (0..num_envs)
            .map(|_| EnvBalance {
                noise: vec![0.0; G1_NUM_JOINTS],
                sway: [0.0; 2],
                activity: draw(config.activity, &mut rng),
                until_redraw: rng.random_range(0.0..config.redraw_s.max(dt)),
            })
            .collect();
        Self { config, joint_std, dt, envs, rng }
    }

    /// The balance exploration for task `task`, if it has one (the G1 velocity tasks).
    pub(crate) fn for_task(task: &str, config: BalanceConfig, num_envs: usize, seed: u64) -> Option<Self> {
        crate::task::G1Config::for_task(task).map(|_| Self::g1(config, num_envs, seed))
    }

    /// The next actions, each in [-1, 1], from the current policy observations; advances
    /// the noise by dt.
    ///
    /// Shapes: `policy_obs`: `[num_envs, 99]`; `out`: `[num_envs, 29]`.
    pub fn act(&mut self, policy_obs: &[f32], out: &mut [f32]) {
        let c = &self.config;
        let (dt, rng) = (self.dt, &mut self.rng);
        let rows = out.chunks_exact_mut(G1_NUM_JOINTS).zip(policy_obs.chunks_exact(pobs::DIM));
        for (env, (row, obs)) in self.envs.iter_mut().zip(rows) {
            env.until_redraw -= dt;
            if env.until_redraw <= 0.0 {
                env.activity = draw(c.activity, rng);
                env.until_redraw += c.redraw_s;
            }
            let m = env.activity;
            for (x, &std) in env.noise.iter_mut().zip(&self.joint_std) {
                *x = ou_step(*x, c.noise_rate, std, dt, rng);
            }
            for (s, std) in env.sway.iter_mut().zip([c.lateral_sway_std, c.fore_aft_sway_std]) {
                *s = ou_step(*s, c.sway_rate, std, dt, rng);
            }
            for (a, x) in row.iter_mut().zip(&env.noise) {
                *a = m * x;
            }
            let w = &obs[pobs::ANG_VEL..pobs::ANG_VEL + 3];
            let g = &obs[pobs::GRAVITY..pobs::GRAVITY + 3];
            let [lateral, fore_aft] = env.sway.map(|s| m * s);
            for leg in LEGS {
                row[leg.hip_roll] += lateral + c.k_hip_roll * g[1];
                row[leg.ankle_roll] += -lateral + c.k_roll * g[1] + c.k_roll_rate * w[0];
                row[leg.ankle_pitch] += c.ankle_pitch_bias + fore_aft + c.k_pitch * g[0] + c.k_pitch_rate * w[1];
                row[leg.hip_pitch] += -fore_aft + c.k_hip_pitch * g[0];
            }
            for a in row.iter_mut() {
                *a = (*a / c.action_scale).clamp(-1.0, 1.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;
    use crate::step_batch::StepBatch;
    use crate::task::g1::obs;

    fn upright() -> Vec<f32> {
        let mut o = vec![0.0; pobs::DIM];
        o[pobs::GRAVITY + 2] = -1.0;
        o
    }

    #[test]
    fn actions_are_bounded_seeded_and_mostly_in_the_arms() {
        let (mut a, mut b) = (
            BalanceExploration::g1(BalanceConfig::default(), 2, 5),
            BalanceExploration::g1(BalanceConfig::default(), 2, 5),
        );
        let obs = [upright(), upright()].concat();
        let (mut x, mut y) = (vec![0.0; 58], vec![0.0; 58]);
        let (mut legs, mut arms) = (0.0f32, 0.0f32);
        for _ in 0..500 {
            a.act(&obs, &mut x);
            b.act(&obs, &mut y);
            assert_eq!(x, y);
            assert!(x.iter().all(|v| (-1.0..=1.0).contains(v)));
            legs = legs.max(x[3].abs()); // left knee
            arms = arms.max(x[15].abs()); // left shoulder pitch
        }
        assert!(arms > 0.3 && legs < 0.3 && legs > 0.0, "largest |a|: arm {arms}, knee {legs}");
    }

    #[test]
    fn reflex_leans_the_ankles_against_the_tilt() {
        let quiet = BalanceConfig {
            leg_pitch_std: 0.0,
            leg_roll_std: 0.0,
            lateral_sway_std: 0.0,
            fore_aft_sway_std: 0.0,
            ankle_pitch_bias: 0.0,
            ..BalanceConfig::default()
        };
        let mut p = BalanceExploration::g1(quiet, 1, 0);
        let mut a = [0.0; 29];
        p.act(&upright(), &mut a);
        assert_eq!((a[4], a[10]), (0.0, 0.0));
        // Leaning and pitching backwards: both ankles dorsiflex (negative), pushing the body forward.
        let mut back = upright();
        back[pobs::GRAVITY] = -0.1;
        back[pobs::ANG_VEL + 1] = -0.2;
        p.act(&back, &mut a);
        let want = (0.5 * -0.1 + 0.1 * -0.2) / 0.5;
        assert!((a[4] - want).abs() < 1e-6 && (a[10] - want).abs() < 1e-6, "{} {} != {want}", a[4], a[10]);
    }

    /// Without the pitch reflexes (k_pitch = k_pitch_rate = 0, with or without the bias)
    /// every robot of 4 fell within 10 s, 9 or 10 falls in all. With them at most a
    /// quarter of 8 randomized robots fall in 10 s while the arms swing and the body sways.
    #[test]
    fn keeps_most_randomized_g1_robots_up_for_10_s_while_moving() {
        let n = 8;
        let mut env = crate::robot_by_name("g1", None, n, 0).unwrap();
        let mut policy = BalanceExploration::g1(BalanceConfig::default(), n, 0);
        let mut actions = vec![0.0; n * G1_NUM_JOINTS];
        let mut batch = StepBatch::new(&env.info().layouts);
        let (mut falls, mut shoulder, mut roll_rate, mut rows) = (0, 0.0f32, 0.0f32, 0);
        for _ in 0..500 {
            policy.act(env.policy_observations(), &mut actions);
            batch.clear();
            env.step(&actions, &mut batch).unwrap();
            for i in 0..n {
                let row = batch.get(i).unwrap();
                falls += row.terminated as usize;
                shoulder = shoulder.max(row.next_obs[obs::JOINT_POS.start + 15].abs());
                roll_rate += row.next_obs[obs::ANG_VEL.start].powi(2);
                rows += 1;
            }
        }
        assert!(falls <= n / 4, "{falls} falls in {n} x 10 s");
        // It moves: the arms swing and the body sways.
        let roll_rms = (roll_rate / rows as f32).sqrt();
        assert!(
            shoulder > 0.2 && roll_rms > 0.02,
            "largest shoulder offset {shoulder} rad, roll rate rms {roll_rms} rad/s"
        );
    }
}
