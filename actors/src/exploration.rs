//! What an actor runs before it has a policy: smooth random actions that visit varied
//! states (the world model's pretraining data: paper Sec. 5, Algorithm 1, "suboptimal
//! policies").
//!
//! Per environment and action element:
//!   a(t) = clip(g * (sum_k A_k sin(2 pi f_k t + phi_k) + x(t)), -1, 1)
//! with K sinusoids (frequencies log-uniform in [f_min, f_max], random phases, amplitudes
//! A_k uniform then normalized to sum 1), a per-environment gain g, and an
//! Ornstein-Uhlenbeck process x: dx = -theta x dt + sigma sqrt(2 theta) dW (stationary
//! std sigma). Each environment redraws its sinusoids and gain every `redraw_s` seconds
//! (staggered), so some spend a while near a resonance (a pendulum swings high) while
//! others dither or push steadily.

use std::f32::consts::PI;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

/// Settings of [`Exploration`].
#[derive(Debug, Clone, PartialEq)]
pub struct ExplorationConfig {
    /// Sinusoids per action element (default: 3).
    pub(crate) sinusoids: usize,
    /// Lowest frequency (default: 0.1 Hz).
    pub(crate) min_hz: f32,
    /// Highest frequency (default: 1.5 Hz).
    pub(crate) max_hz: f32,
    /// OU mean-reversion rate theta (default: 2.0 1/s).
    pub(crate) ou_rate: f32,
    /// OU stationary standard deviation sigma (default: 0.3).
    pub(crate) ou_std: f32,
    /// Smallest per-environment gain g (default: 0.3).
    pub(crate) min_gain: f32,
    /// Largest per-environment gain g (default: 3.0; above 1 the sum saturates, which
    /// gives bang-bang pushes).
    pub(crate) max_gain: f32,
    /// Seconds between redraws of an environment's sinusoids and gain (default: 5 s).
    pub(crate) redraw_s: f32,
}

impl Default for ExplorationConfig {
    fn default() -> Self {
        Self {
            sinusoids: 3,
            min_hz: 0.1,
            max_hz: 1.5,
            ou_rate: 2.0,
            ou_std: 0.3,
            min_gain: 0.3,
            max_gain: 3.0,
            redraw_s: 5.0,
        }
    }
}

/// One sinusoid: amplitude (1), frequency (Hz), phase (rad).
#[derive(Debug, Clone, Copy)]
struct Sinusoid {
    amplitude: f32,
    hz: f32,
    phase: f32,
}

/// The exploration state of one environment.
#[derive(Debug, Clone)]
struct EnvNoise {
    /// Shape: `[act_dim, sinusoids]`.
    sinusoids: Vec<Sinusoid>,
    /// OU state. Shape: `[act_dim]`.
    ou: Vec<f32>,
    gain: f32,
    /// Time to the next redraw (s).
    until_redraw: f32,
}

/// Smooth random actions for N environments.
#[derive(Debug, Clone)]
pub struct Exploration {
    config: ExplorationConfig,
    act_dim: usize,
    dt: f32,
    /// Time since the start (s).
    time: f32,
    envs: Vec<EnvNoise>,
    rng: StdRng,
}

impl Exploration {
    /// Exploration for `num_envs` environments with `act_dim` actions, stepped every `dt`
    /// seconds, seeded by `seed`.
    pub fn new(config: ExplorationConfig, num_envs: usize, act_dim: usize, dt: f32, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let envs = (0..num_envs)
            .map(|_| {
                let mut env = EnvNoise { sinusoids: Vec::new(), ou: vec![0.0; act_dim], gain: 1.0, until_redraw: 0.0 };
                redraw(&config, act_dim, &mut env, &mut rng);
                // Stagger the redraws so the environments do not change together.
                env.until_redraw = rng.random_range(0.0..config.redraw_s.max(dt));
                env
            })
            .collect();
        Self { config, act_dim, dt, time: 0.0, envs, rng }
    }

    /// The next actions, each in [-1, 1]; advances time by dt. Shape: `out`: `[num_envs, act_dim]`.
    pub fn act(&mut self, out: &mut [f32]) {
        let c = &self.config;
        let t = self.time;
        // OU, exact discretization: x' = x e^{-theta dt} + sigma sqrt(1 - e^{-2 theta dt}) n.
        let decay = (-c.ou_rate * self.dt).exp();
        let diffusion = c.ou_std * (1.0 - decay * decay).max(0.0).sqrt();
        let k = c.sinusoids;
        for (env, row) in self.envs.iter_mut().zip(out.chunks_exact_mut(self.act_dim.max(1))) {
            env.until_redraw -= self.dt;
            if env.until_redraw <= 0.0 {
                redraw(c, self.act_dim, env, &mut self.rng);
            }
            for (d, a) in row.iter_mut().enumerate() {
                let n: f32 = StandardNormal.sample(&mut self.rng);
                env.ou[d] = env.ou[d] * decay + diffusion * n;
                let wave: f32 = env.sinusoids[d * k..(d + 1) * k]
                    .iter()
                    .map(|s| s.amplitude * (2.0 * PI * s.hz * t + s.phase).sin())
                    .sum();
                *a = (env.gain * (wave + env.ou[d])).clamp(-1.0, 1.0);
            }
        }
        self.time += self.dt;
    }
}

/// New sinusoids and gain for one environment.
fn redraw(c: &ExplorationConfig, act_dim: usize, env: &mut EnvNoise, rng: &mut StdRng) {
    let (lo, hi) = (c.min_hz.max(1e-3).ln(), c.max_hz.max(c.min_hz.max(1e-3)).ln());
    env.sinusoids.clear();
    for _ in 0..act_dim {
        let start = env.sinusoids.len();
        for _ in 0..c.sinusoids {
            env.sinusoids.push(Sinusoid {
                amplitude: rng.random_range(0.05..1.0),
                hz: if hi > lo { rng.random_range(lo..hi).exp() } else { lo.exp() },
                phase: rng.random_range(0.0..2.0 * PI),
            });
        }
        let total: f32 = env.sinusoids[start..].iter().map(|s| s.amplitude).sum();
        for s in &mut env.sinusoids[start..] {
            s.amplitude /= total.max(1e-6);
        }
    }
    env.gain = if c.max_gain > c.min_gain { rng.random_range(c.min_gain..c.max_gain) } else { c.min_gain };
    env.until_redraw += c.redraw_s;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;
    use crate::step_batch::StepBatch;

    #[test]
    fn actions_are_bounded_smooth_and_seeded() {
        let mut a = Exploration::new(ExplorationConfig::default(), 8, 2, 0.02, 1);
        let mut b = Exploration::new(ExplorationConfig::default(), 8, 2, 0.02, 1);
        let (mut x, mut y, mut prev) = (vec![0.0; 16], vec![0.0; 16], vec![0.0; 16]);
        let mut total_jump = 0.0;
        for step in 0..500 {
            a.act(&mut x);
            b.act(&mut y);
            assert_eq!(x, y);
            assert!(x.iter().all(|v| (-1.0..=1.0).contains(v)));
            if step > 0 {
                total_jump += x.iter().zip(&prev).map(|(p, q)| (p - q).abs()).sum::<f32>();
            }
            prev.clone_from(&x);
        }
        let mean_jump = total_jump / (499.0 * 16.0);
        assert!(mean_jump < 0.15, "mean |a_t - a_t-1| = {mean_jump}");
    }

    #[test]
    fn pendulum_exploration_sometimes_swings_high() {
        let mut env = crate::robot_by_name("pendulum", None, 16, 3).unwrap();
        let mut explore = Exploration::new(ExplorationConfig::default(), 16, 1, 0.02, 3);
        let mut actions = vec![0.0; 16];
        let mut batch = StepBatch::new(&env.info().layouts);
        let mut highest = f32::NEG_INFINITY;
        for _ in 0..1000 {
            explore.act(&mut actions);
            batch.clear();
            env.step(&actions, &mut batch).unwrap();
            highest = batch.next_privileged.iter().copied().fold(highest, f32::max);
        }
        // Tip height above the hinge: -1 hanging, 0 horizontal, +1 upright.
        assert!(highest > 0.5, "highest tip {highest}");
    }
}
