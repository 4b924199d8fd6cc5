//! Tasks: what the vectors mean and how a transition is rewarded.
//!
//! A [`Task`] is a function of the world-model state only (o_t, a_t, o_{t+1}, c_{t+1},
//! command), never of the simulator, so that an imagination process computes the same
//! reward and termination from *predicted* vectors as the simulator does from real ones
//! (paper eq. 3, Tables S9, S11). The simulator side of a task (which joints it drives,
//! how an episode starts, how o_t is measured) is the separate [`SimTask`] trait.
//!
//! - [`layout`] — named fields of the flat vectors.
//! - [`sim_task`] — binding a task to a simulated robot.
//! - [`evaluation`] — how a task's policy is judged in the true simulator.
//! - [`pendulum`] — `pendulum_swingup`.
//! - [`cartpole`] — `cartpole_swingup`.
//! - [`anymal`] — `anymal_velocity` (quadruped velocity tracking).
//! - [`g1`] — `g1_velocity` (humanoid velocity tracking).
//! - [`arm_reach`] — `arm_reach` (7-joint arm, commanded TCP pose).
//! - [`rotation`] — quaternions, rotation matrices and the angle between two frames.

pub mod anymal;
pub mod arm_reach;
pub(crate) mod cartpole;
pub(crate) mod evaluation;
pub mod g1;
pub(crate) mod layout;
pub(crate) mod pendulum;
pub mod rotation;
pub(crate) mod sim_task;

pub use anymal::{AnymalConfig, AnymalVelocity};
pub use arm_reach::{ArmReach, ArmReachConfig};
pub(crate) use cartpole::CartpoleSwingup;
pub(crate) use evaluation::EvaluationSpec;
pub(crate) use g1::{G1Config, G1Velocity};
pub use layout::{Layout, TaskLayouts};
pub(crate) use pendulum::PendulumSwingup;
pub use sim_task::SimTask;
pub(crate) use sim_task::{ActuatorRole, BaseState, BodySensors, EpisodePhysics, FloatingBaseRole, JointRole, Sensors};

use rand::RngCore;

/// The most reward terms a task may have (the length of [`RewardOutput::terms`]).
pub(crate) const MAX_REWARD_TERMS: usize = 16;

/// Per-environment memory of a reward (previous action for the action rate, previous
/// joint velocity for the joint acceleration, contact timers for feet air time).
///
/// Its contents are the task's business (each task documents them); holders only create it
/// with [`Task::new_reward_state`] at an episode start and pass it back at every step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RewardState {
    /// Task-defined scratch values.
    pub(crate) values: Vec<f32>,
}

/// One reward term: its name (for logs: `reward/<name>`) and its weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardTerm {
    /// Term name.
    pub name: &'static str,
    /// Weight the term's value is multiplied by (before the multiplication by dt).
    pub weight: f32,
}

/// The reward of one transition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardOutput {
    /// r_t = dt * sum_i weight_i * term_i.
    pub reward: f32,
    /// The episode ends at o_{t+1} (failure, not time-out).
    pub terminated: bool,
    /// `terms[i]` = dt * weight_i * term_i for the task's [`Task::reward_terms`]`[i]`;
    /// unused entries are 0. They sum to `reward`.
    pub terms: [f32; MAX_REWARD_TERMS],
}

/// A task's vectors, reward and termination, as functions of world-model state only.
pub trait Task: Send + Sync {
    /// Task name, e.g. `pendulum_swingup`.
    fn name(&self) -> &str;

    /// Layouts of the task's vectors.
    fn layouts(&self) -> &TaskLayouts;

    /// Control steps in an episode before a time-out.
    fn episode_steps(&self) -> usize;

    /// Control period (s).
    fn dt(&self) -> f64;

    /// The reward terms, in the order of [`RewardOutput::terms`].
    fn reward_terms(&self) -> &[RewardTerm];

    /// A fresh per-environment reward state (for stateful terms such as feet air time,
    /// joint acceleration or action rate), for the start of an episode.
    fn new_reward_state(&self) -> RewardState;

    /// r_t (already multiplied by dt) and whether the episode terminates, from o_t, a_t,
    /// o_{t+1}, c_{t+1} and the command; updates `state` for the next step.
    ///
    /// Shapes: `obs`, `next_obs`: `[obs_dim]`; `action`: `[act_dim]`;
    /// `next_privileged`: `[priv_dim]` (contact flags as 0/1); `command`: `[cmd_dim]`.
    fn reward(
        &self,
        state: &mut RewardState,
        obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        next_privileged: &[f32],
        command: &[f32],
    ) -> RewardOutput;

    /// The policy's input: observation ++ command ++ last action.
    ///
    /// Shapes: `obs`: `[obs_dim]`; `command`: `[cmd_dim]`; `last_action`: `[act_dim]`;
    /// `out`: `[pobs_dim]`.
    fn policy_observation(&self, obs: &[f32], command: &[f32], last_action: &[f32], out: &mut [f32]) {
        let (o, rest) = out.split_at_mut(obs.len());
        o.copy_from_slice(obs);
        let (c, a) = rest.split_at_mut(command.len());
        c.copy_from_slice(command);
        a.copy_from_slice(last_action);
    }

    /// Half-widths of the uniform noise imagination adds to each policy-observation entry,
    /// so that the policy does not fit the world model's exact predictions (the release;
    /// paper Tables S9, S11). Empty (the default): none.
    fn policy_observation_noise(&self) -> Vec<f32> {
        Vec::new()
    }

    /// A command for a new episode (empty for tasks without one).
    fn sample_command(&self, rng: &mut dyn RngCore) -> Vec<f32>;

    /// How a policy for this task is judged in the true simulator (episode, measures,
    /// success score; see [`evaluation`]).
    fn evaluation(&self) -> EvaluationSpec;

    /// The evaluation's measures at one step, from o_{t+1}, c_{t+1} and the command, in the
    /// order of [`EvaluationSpec::measures`] (the first is the score: at most 1, higher is better).
    ///
    /// Shapes: `next_obs`: `[obs_dim]`; `next_privileged`: `[priv_dim]`; `command`:
    /// `[cmd_dim]`; `out`: `[evaluation().measures.len()]`.
    fn measure(&self, next_obs: &[f32], next_privileged: &[f32], command: &[f32], out: &mut [f32]);
}

/// The release's policy-observation noise of a legged robot with `joints` joints, in the
/// order lin vel, ang vel, gravity, command, joint pos, joint vel, last action: 0.1, 0.2,
/// 0.05, 0, 0.01, 1.5, 0 (paper Tables S9, S11).
pub(crate) fn legged_policy_noise(joints: usize) -> Vec<f32> {
    let groups: [(usize, f32); 7] =
        [(3, 0.1), (3, 0.2), (3, 0.05), (3, 0.0), (joints, 0.01), (joints, 1.5), (joints, 0.0)];
    groups.iter().flat_map(|&(n, w)| std::iter::repeat_n(w, n)).collect()
}

/// Sums weighted terms into a [`RewardOutput`]: `terms[i] = dt * weights[i] * values[i]`.
pub(crate) fn weighted_reward(dt: f64, terms: &[RewardTerm], values: &[f32], terminated: bool) -> RewardOutput {
    let mut out = RewardOutput { reward: 0.0, terminated, terms: [0.0; MAX_REWARD_TERMS] };
    for (i, (term, value)) in terms.iter().zip(values).enumerate().take(MAX_REWARD_TERMS) {
        let weighted = dt as f32 * term.weight * value;
        out.terms[i] = weighted;
        out.reward += weighted;
    }
    out
}

/// Sum of squares, the form of most penalty terms (torque^2, action rate^2, ...).
pub(crate) fn sum_sq(v: &[f32]) -> f32 {
    v.iter().map(|x| x * x).sum()
}

/// The physics of a randomized episode: friction and added base mass, each uniform in its
/// `[low, high]` range (legged tasks' domain randomization).
pub(crate) fn random_episode_physics(
    rng: &mut dyn RngCore,
    friction: [f32; 2],
    added_base_mass: [f32; 2],
) -> EpisodePhysics {
    use rand::Rng;
    EpisodePhysics {
        friction: rng.random_range(friction[0]..=friction[1]),
        added_base_mass: rng.random_range(added_base_mass[0]..=added_base_mass[1]),
    }
}

/// A random horizontal push (base velocity change, m/s, uniform in +-`velocity` per axis)
/// arriving with probability dt / `interval_s` per control step: on average one per
/// interval. None when `interval_s` <= 0.
pub(crate) fn random_push(rng: &mut dyn RngCore, dt: f32, interval_s: f32, velocity: f32) -> Option<[f32; 3]> {
    use rand::Rng;
    if interval_s <= 0.0 || rng.random::<f32>() >= dt / interval_s {
        return None;
    }
    Some([rng.random_range(-velocity..=velocity), rng.random_range(-velocity..=velocity), 0.0])
}
