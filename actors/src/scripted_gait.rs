//! A scripted trot: the data-collection policy for legged robots, suboptimal on purpose
//! (paper Sec. 5, Algorithm 1: the world model is pretrained on data from suboptimal
//! policies).
//!
//! Per environment a phase phi advances at the gait frequency f; legs on one diagonal
//! (left-front and right-hind) run at phi, the other diagonal at phi + pi. Per leg, with
//! leg phase psi, swing weight s = max(0, sin psi) (the leg is lifted for half a cycle)
//! and the joint offsets from the default pose (rad):
//!   HFE: -stride * cos psi - k * lift * s / 2
//!   KFE: k * lift * s - k * knee_stance
//!   HAA: lateral * cos psi + turn * cos psi * (+1 front, -1 hind)
//! where k = -1 for a front leg and +1 for a hind leg (the knee's flexing direction; ANYmal's
//! knees point inwards); the knee flexes to lift the foot, and the hip turns with it so the
//! foot rises below the hip. The sign of the stride term is the measured one: with
//! `+stride * cos psi` (the foot swinging forward while the knee lifts it, on paper) the
//! robot went backwards for a positive stride (the PD's lag under load shifts the contact
//! timing), so the term is negated and a positive stride walks forwards.
//!
//! Open loop, this trot tips over sideways within seconds: on two diagonal feet the robot is
//! an inverted pendulum that the joints' PD alone does not hold (see `task::anymal`). So
//! the script has reflexes, read from the policy observation, on every hip abduction:
//!   HAA += k_lateral_velocity * v_y + k_roll * g_y + k_roll_rate * w_x
//! (v_y: sideways base velocity, m/s, base frame: the feet step towards where the body
//! goes; g_y: sideways component of the projected gravity, negative when the body rolls to
//! its right: the feet move under the side it falls to; w_x: roll rate, rad/s). The action
//! is (offset + reflex) / action_scale plus Ornstein-Uhlenbeck noise, clipped to [-1, 1].
//!
//! The gains and the lift were picked by sweeps with domain randomization on, counting falls
//! per ended episode (`cargo run --release -p rwm-actors --example anymal_gait -- <envs>
//! <seconds> [seed]`, gains from environment variables): the roll reflex together with the
//! foot placement on v_y fell least, and the roll-rate term did not help, so it is 0. The
//! lift is 0.4-0.55 rad because the implicit drive at the quadruped's 50 Hz physics
//! (`task::anymal`) lags a fast knee target by a step or two: with a lower lift the hind
//! feet stay down most of the time and the trot barely moves.
//!
//! Each environment draws its frequency, stride (negative walks backwards), lift, lateral
//! and turning amplitudes uniformly from the configured ranges, and redraws them every
//! `redraw_s` seconds (staggered), so the data covers a spread of speeds and contact
//! timings rather than one gait.

use std::f32::consts::PI;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

/// The joints of one leg, as indices into the action vector, and its place in the trot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GaitLeg {
    /// Hip abduction/adduction joint.
    pub(crate) haa: usize,
    /// Hip flexion/extension joint.
    pub(crate) hfe: usize,
    /// Knee flexion/extension joint.
    pub(crate) kfe: usize,
    /// True for a front leg (its knee flexes towards negative angles).
    pub(crate) front: bool,
    /// Phase offset in the cycle (rad): 0 for one diagonal, pi for the other.
    pub(crate) phase: f32,
}

/// The legs of `anymal_velocity`'s joint order (LF, RF, LH, RH; HAA, HFE, KFE each).
pub(crate) const ANYMAL_LEGS: [GaitLeg; 4] = [
    GaitLeg { haa: 0, hfe: 1, kfe: 2, front: true, phase: 0.0 },
    GaitLeg { haa: 3, hfe: 4, kfe: 5, front: true, phase: PI },
    GaitLeg { haa: 6, hfe: 7, kfe: 8, front: false, phase: PI },
    GaitLeg { haa: 9, hfe: 10, kfe: 11, front: false, phase: 0.0 },
];

/// Settings of [`ScriptedGait`]. Ranges are `[low, high]`, drawn uniformly.
#[derive(Debug, Clone, PartialEq)]
pub struct GaitConfig {
    /// Gait frequency (default: [1.6, 2.4] Hz).
    pub frequency_hz: [f32; 2],
    /// Hip flexion amplitude (default: [-0.1, 0.25] rad; negative walks backwards).
    pub stride: [f32; 2],
    /// Knee flexion at mid-swing (default: [0.4, 0.55] rad; see the module docs).
    pub lift: [f32; 2],
    /// Hip abduction amplitude, sideways stepping (default: [-0.05, 0.05] rad).
    pub lateral: [f32; 2],
    /// Opposite hip abduction of front and hind legs, turning (default: [-0.05, 0.05] rad).
    pub turn: [f32; 2],
    /// Knee extension held during the whole cycle against the sag under load (default:
    /// 0.1 rad).
    pub knee_stance: f32,
    /// Joint target change per unit action (default: 0.5 rad, as `anymal_velocity`).
    pub action_scale: f32,
    /// Stationary standard deviation of the action noise (default: 0.05).
    pub noise_std: f32,
    /// Mean-reversion rate of the action noise (default: 4 1/s).
    pub noise_rate: f32,
    /// Seconds between redraws of an environment's gait parameters (default: 4 s).
    pub redraw_s: f32,
    /// Hip abduction per unit roll rate (default: 0 rad per rad/s).
    pub k_roll_rate: f32,
    /// Hip abduction per unit sideways base velocity (foot placement; default: 0.8 rad per
    /// m/s).
    pub k_lateral_velocity: f32,
    /// Hip abduction per unit sideways projected gravity g_y (default: 1.0 rad).
    pub k_roll: f32,
}

/// Where the reflex finds its input in a policy observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GaitInputs {
    /// Index of the base linear velocity (m/s, base frame).
    pub(crate) lin_vel: usize,
    /// Index of the base roll rate w_x (rad/s, base frame).
    pub(crate) ang_vel: usize,
    /// Index of the projected gravity (unit vector, base frame).
    pub(crate) gravity: usize,
    /// Policy observation dimension.
    pub(crate) dim: usize,
}

/// `anymal_velocity`'s policy observation: base linear velocity at 0..3, angular velocity
/// at 3..6, projected gravity at 6..9, of 48.
pub(crate) const ANYMAL_INPUTS: GaitInputs = GaitInputs { lin_vel: 0, ang_vel: 3, gravity: 6, dim: 48 };

impl Default for GaitConfig {
    fn default() -> Self {
        Self {
            frequency_hz: [1.6, 2.4],
            stride: [-0.1, 0.25],
            lift: [0.4, 0.55],
            lateral: [-0.05, 0.05],
            turn: [-0.05, 0.05],
            knee_stance: 0.1,
            action_scale: 0.5,
            noise_std: 0.05,
            noise_rate: 4.0,
            redraw_s: 4.0,
            k_roll_rate: 0.0,
            k_lateral_velocity: 0.8,
            k_roll: 1.0,
        }
    }
}

/// One environment's gait parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GaitParams {
    hz: f32,
    stride: f32,
    lift: f32,
    lateral: f32,
    turn: f32,
}

/// One environment's gait state.
#[derive(Debug, Clone)]
struct EnvGait {
    /// Cycle phase (rad).
    phase: f32,
    params: GaitParams,
    /// OU noise. Shape: `[act_dim]`.
    noise: Vec<f32>,
    /// This environment's stationary noise std.
    noise_std: f32,
    /// Time to the next redraw (s).
    until_redraw: f32,
}

/// Scripted trot actions for N environments.
#[derive(Debug, Clone)]
pub struct ScriptedGait {
    config: GaitConfig,
    legs: Vec<GaitLeg>,
    inputs: GaitInputs,
    act_dim: usize,
    dt: f32,
    envs: Vec<EnvGait>,
    rng: StdRng,
    /// Joint offsets of the environment being computed (rad). Shape: `[act_dim]`.
    offsets: Vec<f32>,
}

fn draw(range: [f32; 2], rng: &mut StdRng) -> f32 {
    if range[1] > range[0] {
        rng.random_range(range[0]..range[1])
    } else {
        range[0]
    }
}

fn draw_params(c: &GaitConfig, rng: &mut StdRng) -> GaitParams {
    GaitParams {
        hz: draw(c.frequency_hz, rng),
        stride: draw(c.stride, rng),
        lift: draw(c.lift, rng),
        lateral: draw(c.lateral, rng),
        turn: draw(c.turn, rng),
    }
}

impl ScriptedGait {
    /// A gait over `legs` for `num_envs` environments with `act_dim` actions, stepped every
    /// `dt` seconds, reading its reflex inputs at `inputs`, seeded by `seed`.
    pub(crate) fn new(
        config: GaitConfig,
        legs: &[GaitLeg],
        inputs: GaitInputs,
        num_envs: usize,
        act_dim: usize,
        dt: f32,
        seed: u64,
    ) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let envs = (0..num_envs)
            .map(|_| EnvGait {
                phase: rng.random_range(0.0..2.0 * PI),
                params: draw_params(&config, &mut rng),
                noise: vec![0.0; act_dim],
                noise_std: config.noise_std,
                until_redraw: rng.random_range(0.0..config.redraw_s.max(dt)),
            })
            .collect();
        Self { config, legs: legs.to_vec(), inputs, act_dim, dt, envs, rng, offsets: vec![0.0; act_dim] }
    }

    /// Spreads the action noise over the environments: environment e of n gets the
    /// stationary std `max_std (e + 1) / n`, so that one recording holds gentle and rough
    /// deviations from the trot (the actions a learning policy tries), not only 0.05.
    pub(crate) fn spread_noise(&mut self, max_std: f32) {
        let n = self.envs.len().max(1) as f32;
        for (e, env) in self.envs.iter_mut().enumerate() {
            env.noise_std = max_std * (e as f32 + 1.0) / n;
        }
    }

    /// The trot for `anymal_velocity` (12 actions, 50 Hz control).
    pub fn anymal(config: GaitConfig, num_envs: usize, seed: u64) -> Self {
        Self::new(config, &ANYMAL_LEGS, ANYMAL_INPUTS, num_envs, 12, 0.02, seed)
    }

    /// The scripted gait for task `task`, if it has one (`anymal_velocity`).
    pub fn for_task(task: &str, config: GaitConfig, num_envs: usize, seed: u64) -> Option<Self> {
        match task {
            "anymal_velocity" => Some(Self::anymal(config, num_envs, seed)),
            _ => None,
        }
    }

    /// The next actions, each in [-1, 1], from the current policy observations; advances
    /// every gait by dt.
    ///
    /// Shapes: `policy_obs`: `[num_envs, pobs_dim]`; `out`: `[num_envs, act_dim]`.
    pub fn act(&mut self, policy_obs: &[f32], out: &mut [f32]) {
        let c = &self.config;
        // OU, exact discretization: x' = x e^{-theta dt} + sigma sqrt(1 - e^{-2 theta dt}) n.
        let decay = (-c.noise_rate * self.dt).exp();
        let unit_diffusion = (1.0 - decay * decay).max(0.0).sqrt();
        let inputs = self.inputs;
        let rows = out.chunks_exact_mut(self.act_dim.max(1)).zip(policy_obs.chunks_exact(inputs.dim.max(1)));
        for (env, (row, obs)) in self.envs.iter_mut().zip(rows) {
            let reflex_haa = c.k_roll_rate * obs[inputs.ang_vel]
                + c.k_lateral_velocity * obs[inputs.lin_vel + 1]
                + c.k_roll * obs[inputs.gravity + 1];
            env.until_redraw -= self.dt;
            if env.until_redraw <= 0.0 {
                env.params = draw_params(c, &mut self.rng);
                env.until_redraw += c.redraw_s;
            }
            let p = env.params;
            let offsets = &mut self.offsets;
            for leg in &self.legs {
                let psi = env.phase + leg.phase;
                let swing = psi.sin().max(0.0);
                let k = if leg.front { -1.0 } else { 1.0 };
                offsets[leg.hfe] = -p.stride * psi.cos() - k * 0.5 * p.lift * swing;
                offsets[leg.kfe] = k * p.lift * swing - k * c.knee_stance;
                offsets[leg.haa] = (p.lateral + p.turn * -k) * psi.cos() + reflex_haa;
            }
            let diffusion = env.noise_std * unit_diffusion;
            for ((a, offset), noise) in row.iter_mut().zip(offsets.iter()).zip(env.noise.iter_mut()) {
                let n: f32 = StandardNormal.sample(&mut self.rng);
                *noise = *noise * decay + diffusion * n;
                *a = (offset / c.action_scale + *noise).clamp(-1.0, 1.0);
            }
            env.phase = (env.phase + 2.0 * PI * p.hz * self.dt).rem_euclid(2.0 * PI);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;
    use crate::step_batch::StepBatch;

    #[test]
    fn every_foot_has_contact_and_air_phases() {
        let n = 4;
        let mut env = crate::robot_by_name("anymal", None, n, 2).unwrap();
        let mut gait = ScriptedGait::anymal(GaitConfig::default(), n, 2);
        let mut actions = vec![0.0; n * 12];
        let mut batch = StepBatch::new(&env.info().layouts);
        // Steps with each foot down / up, per environment and foot (LF RF LH RH).
        let (mut down, mut up) = ([[0u32; 4]; 4], [[0u32; 4]; 4]);
        for _ in 0..150 {
            gait.act(env.policy_observations(), &mut actions);
            assert!(actions.iter().all(|a| (-1.0..=1.0).contains(a)));
            batch.clear();
            env.step(&actions, &mut batch).unwrap();
            for e in 0..n {
                let feet = &batch.get(e).unwrap().next_privileged[4..8];
                for (f, &c) in feet.iter().enumerate() {
                    if c > 0.5 {
                        down[e][f] += 1
                    } else {
                        up[e][f] += 1
                    }
                }
            }
        }
        for e in 0..n {
            for f in 0..4 {
                assert!(down[e][f] >= 15 && up[e][f] >= 3, "env {e} foot {f}: {} down, {} up", down[e][f], up[e][f]);
            }
        }
    }

    /// Regression: the trot fell in 72 of 101 ended episodes before the armature of
    /// `task::anymal` and the roll and foot-placement reflexes; the earlier settings
    /// (k_roll_rate 0.3, lift 0.15-0.3) fell 64 times in 10 s. 16 randomized robots trot for
    /// 15 s (pushes included), at most 8 of them fall, and they move forwards on average.
    #[test]
    fn the_trot_rarely_falls() {
        let n = 16;
        let mut env = crate::robot_by_name("anymal", None, n, 5).unwrap();
        let mut gait = ScriptedGait::anymal(GaitConfig::default(), n, 5);
        let mut actions = vec![0.0; n * 12];
        let mut batch = StepBatch::new(&env.info().layouts);
        let (mut falls, mut vx) = (0, 0.0);
        for _ in 0..750 {
            gait.act(env.policy_observations(), &mut actions);
            batch.clear();
            env.step(&actions, &mut batch).unwrap();
            falls += batch.terminated.iter().filter(|&&t| t).count();
            vx += (0..n).map(|e| batch.get(e).unwrap().next_obs[0]).sum::<f32>();
        }
        let mean_vx = vx / (750 * n) as f32;
        eprintln!("the_trot_rarely_falls: {falls} falls, mean v_x {mean_vx} m/s");
        assert!(falls <= 8, "{falls} falls of {n} robots in 15 s");
        assert!(mean_vx > 0.0, "mean forward speed {mean_vx} m/s");
    }

    #[test]
    fn diagonal_legs_move_together_and_seeds_repeat() {
        let config = GaitConfig { noise_std: 0.0, lateral: [0.0, 0.0], turn: [0.0, 0.0], ..GaitConfig::default() };
        let mut gait = ScriptedGait::anymal(config.clone(), 1, 7);
        let obs = [0.0; 48];
        let mut a = [0.0; 12];
        for _ in 0..20 {
            gait.act(&obs, &mut a);
            // LF with RH, RF with LH: equal knee lift magnitudes, mirrored knee signs.
            assert!((a[2] + a[11]).abs() < 1e-6 && (a[5] + a[8]).abs() < 1e-6, "{a:?}");
        }
        let (mut x, mut y) = ([0.0; 12], [0.0; 12]);
        let (mut g1, mut g2) = (ScriptedGait::anymal(config.clone(), 1, 3), ScriptedGait::anymal(config, 1, 3));
        for _ in 0..10 {
            g1.act(&obs, &mut x);
            g2.act(&obs, &mut y);
            assert_eq!(x, y);
        }
    }
}
