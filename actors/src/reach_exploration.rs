//! The arm's data-collection policy: random-command PD exploration.
//!
//! Each environment holds a random joint-space command a* ~ U(-range, range)^A for a
//! random time U(hold_min_s, hold_max_s), then draws the next. The action a(t) ramps
//! towards a* at `rate` per second per element, so the PD controllers track a sequence of
//! smooth point-to-point moves through the workspace (settling at each target for a while,
//! which a world model needs to see as much as the moves).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Settings of [`ReachExploration`].
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ReachExplorationConfig {
    /// Commands are uniform in [-range, range] per action element (default: 1.0).
    pub(crate) range: f32,
    /// Shortest hold of a command (default: 0.5 s).
    pub(crate) hold_min_s: f32,
    /// Longest hold of a command (default: 2.5 s).
    pub(crate) hold_max_s: f32,
    /// Largest change of an action element per second (default: 1.5 1/s).
    pub(crate) rate: f32,
}

impl Default for ReachExplorationConfig {
    fn default() -> Self {
        Self { range: 1.0, hold_min_s: 0.5, hold_max_s: 2.5, rate: 1.5 }
    }
}

/// Random joint-space commands for `num_envs` environments with `act_dim` actions each.
#[derive(Debug)]
pub struct ReachExploration {
    config: ReachExplorationConfig,
    act_dim: usize,
    dt: f32,
    rngs: Vec<StdRng>,
    /// Shape: `[num_envs, act_dim]`.
    targets: Vec<f32>,
    /// Shape: `[num_envs, act_dim]`.
    current: Vec<f32>,
    /// Seconds left on each environment's command. Shape: `[num_envs]`.
    remaining: Vec<f32>,
}

impl ReachExploration {
    /// Exploration seeded by `seed`, starting from a zero action.
    pub(crate) fn new(config: ReachExplorationConfig, num_envs: usize, act_dim: usize, dt: f32, seed: u64) -> Self {
        let rngs =
            (0..num_envs).map(|i| StdRng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(i as u64))).collect();
        Self {
            config,
            act_dim,
            dt,
            rngs,
            targets: vec![0.0; num_envs * act_dim],
            current: vec![0.0; num_envs * act_dim],
            remaining: vec![0.0; num_envs],
        }
    }

    /// The next actions, each in [-range, range]. Shape: `out`: `[num_envs, act_dim]`.
    pub(crate) fn act(&mut self, out: &mut [f32]) {
        let c = &self.config;
        let step = c.rate * self.dt;
        let a = self.act_dim.max(1);
        for (e, rng) in self.rngs.iter_mut().enumerate() {
            let targets = &mut self.targets[e * a..(e + 1) * a];
            if self.remaining[e] <= 0.0 {
                targets.iter_mut().for_each(|t| *t = rng.random_range(-c.range..=c.range));
                self.remaining[e] = rng.random_range(c.hold_min_s..=c.hold_max_s.max(c.hold_min_s));
            }
            self.remaining[e] -= self.dt;
            for (x, &t) in self.current[e * a..(e + 1) * a].iter_mut().zip(targets.iter()) {
                *x += (t - *x).clamp(-step, step);
            }
        }
        out.copy_from_slice(&self.current[..out.len()]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramps_to_held_random_commands() {
        let cfg = ReachExplorationConfig::default();
        let mut x = ReachExploration::new(cfg.clone(), 2, 7, 0.02, 3);
        let mut out = vec![0.0; 14];
        let mut prev = out.clone();
        let mut changes = 0;
        let mut last_targets = x.targets.clone();
        for _ in 0..1000 {
            x.act(&mut out);
            // Smooth: no element moves faster than the rate.
            assert!(out.iter().zip(&prev).all(|(a, b)| (a - b).abs() <= cfg.rate * 0.02 + 1e-6));
            assert!(out.iter().all(|a| a.abs() <= cfg.range));
            if x.targets != last_targets {
                changes += 1;
                last_targets = x.targets.clone();
            }
            prev.clone_from(&out);
        }
        // 20 s with holds of 0.5-2.5 s in 2 environments: between 16 and 80 new commands.
        assert!((16..=80).contains(&changes), "{changes} commands");
        let spread = out.iter().fold(0.0f32, |m, a| m.max(a.abs()));
        assert!(spread > 0.2, "{out:?}");
    }
}
