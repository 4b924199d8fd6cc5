//! [`StepBatch`]: transitions in columns, the shape of a protobuf `TransitionBatch`.
//!
//! Row i is one transition (o_t, a_t, r_t, o_{t+1}, c_{t+1}, done) of environment
//! `env[i]`. A robot's `step` appends one row per environment; an actor may append several
//! steps before publishing, then [`StepBatch::clear`] it and reuse its buffers.

use rwm_protocol::TransitionBatch;

use crate::task::TaskLayouts;

/// Transitions in columns.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepBatch {
    /// Observation dimension (columns of `obs` and `next_obs`).
    pub(crate) obs_dim: usize,
    /// Action dimension.
    pub(crate) act_dim: usize,
    /// Privileged dimension.
    pub(crate) priv_dim: usize,
    /// Command dimension (may be 0).
    pub(crate) cmd_dim: usize,
    /// Environment index. Shape: `[len]`.
    pub env: Vec<u32>,
    /// Per-environment episode counter, from 0. Shape: `[len]`.
    pub episode: Vec<u64>,
    /// t, the step of o_t within its episode, from 0. Shape: `[len]`.
    pub step: Vec<u32>,
    /// o_t. Shape: `[len, obs_dim]`.
    pub obs: Vec<f32>,
    /// a_t as executed (clipped to [-1, 1]). Shape: `[len, act_dim]`.
    pub action: Vec<f32>,
    /// r_t (already multiplied by dt). Shape: `[len]`.
    pub reward: Vec<f32>,
    /// o_{t+1}: the final observation of the episode when the row ends one (the robot has
    /// been reset after it). Shape: `[len, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// c_{t+1}. Shape: `[len, priv_dim]`.
    pub next_privileged: Vec<f32>,
    /// The episode ended by failure at o_{t+1}. Shape: `[len]`.
    pub terminated: Vec<bool>,
    /// The episode ended by time-out at o_{t+1} (never together with `terminated`).
    /// Shape: `[len]`.
    pub truncated: Vec<bool>,
    /// The command in force during the step. Shape: `[len, cmd_dim]`.
    pub command: Vec<f32>,
}

/// One transition, as slices into a [`StepBatch`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition<'a> {
    /// Environment index.
    pub(crate) env: u32,
    /// Episode counter.
    pub(crate) episode: u64,
    /// Step t within the episode.
    pub step: u32,
    /// o_t.
    pub obs: &'a [f32],
    /// a_t.
    pub action: &'a [f32],
    /// r_t.
    pub reward: f32,
    /// o_{t+1}.
    pub next_obs: &'a [f32],
    /// c_{t+1}.
    pub next_privileged: &'a [f32],
    /// Failure at o_{t+1}.
    pub terminated: bool,
    /// Time-out at o_{t+1}.
    pub truncated: bool,
    /// Command.
    pub command: &'a [f32],
}

impl StepBatch {
    /// Appends these rows to a protobuf batch under construction (what an actor publishes).
    pub fn append_to(&self, batch: &mut TransitionBatch) {
        batch.count += self.len() as u32;
        batch.env.extend_from_slice(&self.env);
        batch.episode.extend_from_slice(&self.episode);
        batch.step.extend_from_slice(&self.step);
        batch.obs.extend_from_slice(&self.obs);
        batch.action.extend_from_slice(&self.action);
        batch.reward.extend_from_slice(&self.reward);
        batch.next_obs.extend_from_slice(&self.next_obs);
        batch.next_privileged.extend_from_slice(&self.next_privileged);
        batch.terminated.extend_from_slice(&self.terminated);
        batch.truncated.extend_from_slice(&self.truncated);
        batch.command.extend_from_slice(&self.command);
    }

    /// An empty batch for a task's dimensions.
    pub fn new(layouts: &TaskLayouts) -> Self {
        Self {
            obs_dim: layouts.observation.dim,
            act_dim: layouts.action.dim,
            priv_dim: layouts.privileged.dim,
            cmd_dim: layouts.command.dim,
            ..Self::default()
        }
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.env.len()
    }

    /// True when the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.env.is_empty()
    }

    /// Removes all transitions, keeping the dimensions and the allocations.
    pub fn clear(&mut self) {
        self.env.clear();
        self.episode.clear();
        self.step.clear();
        self.obs.clear();
        self.action.clear();
        self.reward.clear();
        self.next_obs.clear();
        self.next_privileged.clear();
        self.terminated.clear();
        self.truncated.clear();
        self.command.clear();
    }

    /// Transition `i`, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<Transition<'_>> {
        if i >= self.len() {
            return None;
        }
        let rows = |d: usize| i * d..(i + 1) * d;
        Some(Transition {
            env: self.env[i],
            episode: self.episode[i],
            step: self.step[i],
            obs: &self.obs[rows(self.obs_dim)],
            action: &self.action[rows(self.act_dim)],
            reward: self.reward[i],
            next_obs: &self.next_obs[rows(self.obs_dim)],
            next_privileged: &self.next_privileged[rows(self.priv_dim)],
            terminated: self.terminated[i],
            truncated: self.truncated[i],
            command: &self.command[rows(self.cmd_dim)],
        })
    }

    /// Appends one transition (slices must have the batch's dimensions).
    pub(crate) fn push(&mut self, t: &Transition<'_>) {
        debug_assert_eq!(t.obs.len(), self.obs_dim);
        debug_assert_eq!(t.action.len(), self.act_dim);
        debug_assert_eq!(t.next_privileged.len(), self.priv_dim);
        debug_assert_eq!(t.command.len(), self.cmd_dim);
        self.env.push(t.env);
        self.episode.push(t.episode);
        self.step.push(t.step);
        self.obs.extend_from_slice(t.obs);
        self.action.extend_from_slice(t.action);
        self.reward.push(t.reward);
        self.next_obs.extend_from_slice(t.next_obs);
        self.next_privileged.extend_from_slice(t.next_privileged);
        self.terminated.push(t.terminated);
        self.truncated.push(t.truncated);
        self.command.extend_from_slice(t.command);
    }

    /// True if every column has `len` rows of its dimension.
    #[cfg(test)]
    pub(crate) fn is_consistent(&self) -> bool {
        let n = self.len();
        self.episode.len() == n
            && self.step.len() == n
            && self.obs.len() == n * self.obs_dim
            && self.action.len() == n * self.act_dim
            && self.reward.len() == n
            && self.next_obs.len() == n * self.obs_dim
            && self.next_privileged.len() == n * self.priv_dim
            && self.terminated.len() == n
            && self.truncated.len() == n
            && self.command.len() == n * self.cmd_dim
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_get_clear_round_trip() {
        let mut b = StepBatch { obs_dim: 2, act_dim: 1, priv_dim: 1, cmd_dim: 0, ..StepBatch::default() };
        let t = Transition {
            env: 3,
            episode: 7,
            step: 11,
            obs: &[1.0, 2.0],
            action: &[0.5],
            reward: 0.1,
            next_obs: &[3.0, 4.0],
            next_privileged: &[9.0],
            terminated: false,
            truncated: true,
            command: &[],
        };
        b.push(&t);
        b.push(&Transition { env: 4, ..t });
        assert_eq!(b.len(), 2);
        assert!(b.is_consistent());
        assert_eq!(b.get(0), Some(t));
        assert_eq!(b.get(1).map(|r| r.env), Some(4));
        assert!(b.get(2).is_none());
        b.clear();
        assert!(b.is_empty() && b.is_consistent() && b.obs_dim == 2);
    }
}
