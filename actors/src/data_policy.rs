//! A task's data-collection policy: what acts while a dataset for world-model pretraining
//! is collected (`rwm collect`, `rwm actor --data-policy`), and what an actor acts with
//! before it has received learned weights. Suboptimal on purpose, as in the paper: it only
//! has to visit the states a learned policy will need the world model to know.
//!
//! - `anymal_velocity`: the scripted trot ([`ScriptedGait`]).
//! - `g1_velocity`: swaying with balance reflexes ([`BalanceExploration`]).
//! - `arm_reach`: random joint-space commands tracked by PD ([`ReachExploration`]).
//! - every other task: smooth random actions ([`Exploration`]).

use crate::balance_exploration::{BalanceConfig, BalanceExploration};
use crate::exploration::{Exploration, ExplorationConfig};
use crate::reach_exploration::{ReachExploration, ReachExplorationConfig};
use crate::scripted_gait::{GaitConfig, ScriptedGait};

/// The data-collection policy of one task, for `num_envs` environments.
#[derive(Debug)]
pub enum DataPolicy {
    /// The legged robots' scripted trot.
    Gait(Box<ScriptedGait>),
    /// The humanoid's balance-keeping exploration.
    Balance(Box<BalanceExploration>),
    /// The arm's random joint-space commands.
    Reach(ReachExploration),
    /// Smooth random actions.
    Smooth(Box<Exploration>),
}

impl DataPolicy {
    /// The policy of task `task` (default settings), seeded by `seed`, acting `act_dim`
    /// actions per environment every `dt` seconds.
    pub fn for_task(task: &str, num_envs: usize, act_dim: usize, dt: f32, seed: u64) -> Self {
        if let Some(gait) = ScriptedGait::for_task(task, GaitConfig::default(), num_envs, seed) {
            return DataPolicy::Gait(Box::new(gait));
        }
        if let Some(balance) = BalanceExploration::for_task(task, BalanceConfig::default(), num_envs, seed) {
            return DataPolicy::Balance(Box::new(balance));
        }
        if task == "arm_reach" {
            let config = ReachExplorationConfig::default();
            return DataPolicy::Reach(ReachExploration::new(config, num_envs, act_dim, dt, seed));
        }
        DataPolicy::Smooth(Box::new(Exploration::new(ExplorationConfig::default(), num_envs, act_dim, dt, seed)))
    }

    /// The scripted trot with its action noise spread from `max_std / n` to `max_std` over
    /// the environments ([`ScriptedGait::spread_noise`]); an error names the policy of
    /// any other task, which has no such setting.
    pub fn with_action_noise(mut self, max_std: f32) -> Result<Self, String> {
        match &mut self {
            DataPolicy::Gait(g) => {
                g.spread_noise(max_std);
                Ok(self)
            }
            other => Err(format!(
                "an action noise of {max_std} is for the legged robots' scripted trot; this task's data policy is {}",
                other.name()
            )),
        }
    }

    /// What it is, for logs (`scripted gait`, `balance exploration`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            DataPolicy::Gait(_) => "scripted gait",
            DataPolicy::Balance(_) => "balance exploration",
            DataPolicy::Reach(_) => "random joint-space commands",
            DataPolicy::Smooth(_) => "smooth random actions",
        }
    }

    /// The next actions from the current policy observations (the gait and the balance
    /// reflexes read them; the others do not).
    ///
    /// Shapes: `policy_obs`: `[num_envs, pobs_dim]`; `out`: `[num_envs, act_dim]`.
    pub fn act(&mut self, policy_obs: &[f32], out: &mut [f32]) {
        match self {
            DataPolicy::Gait(g) => g.act(policy_obs, out),
            DataPolicy::Balance(b) => b.act(policy_obs, out),
            DataPolicy::Reach(r) => r.act(out),
            DataPolicy::Smooth(e) => e.act(out),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{robot_by_name, Robot, StepBatch};

    #[test]
    fn each_builtin_task_gets_its_own_policy_and_it_drives_the_robot() {
        let want = [
            ("pendulum", "smooth random actions"),
            ("cartpole", "smooth random actions"),
            ("anymal", "scripted gait"),
            ("g1", "balance exploration"),
            ("arm7", "random joint-space commands"),
        ];
        for (robot_name, policy_name) in want {
            let mut robot = robot_by_name(robot_name, None, 2, 0).unwrap();
            let info = robot.info().clone();
            let act_dim = info.layouts.action.dim;
            let mut policy = DataPolicy::for_task(&info.task, 2, act_dim, info.dt as f32, 0);
            assert_eq!(policy.name(), policy_name, "{robot_name}");
            let mut actions = vec![0.0; 2 * act_dim];
            let mut batch = StepBatch::default();
            let mut moved = false;
            for _ in 0..25 {
                policy.act(robot.policy_observations(), &mut actions);
                assert!(actions.iter().all(|a| a.is_finite() && a.abs() <= 1.0 + 1e-6), "{robot_name}: {actions:?}");
                moved |= actions.iter().any(|a| a.abs() > 1e-3);
                batch.clear();
                robot.step(&actions, &mut batch).unwrap();
            }
            assert!(moved, "{robot_name}: the policy never acted");
        }
    }
}
