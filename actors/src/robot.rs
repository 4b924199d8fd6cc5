//! [`Robot`]: what an actor process drives, whether simulated or real.
//!
//! The actor loop is the same for both: read [`Robot::policy_observations`], run the
//! policy (or [`crate::exploration`]), call [`Robot::step`] with the actions, publish the
//! [`StepBatch`]. [`crate::VecEnv`] is the simulated implementation: N rapier worlds
//! stepped together, reset automatically.
//!
//! A real-robot bridge implements it as one environment (`num_envs` = 1):
//! - `info` comes from the same URDF and task the learner knows, so `urdf_digest` and the
//!   layouts match the simulator's (`crate::task_by_name` builds the task);
//! - `step` sends the action's joint targets to the robot's joint PD controllers, sleeps to
//!   the next control tick (`dt`, 20 ms), reads the joint encoders, IMU and torque sensors
//!   into o_{t+1} and c_{t+1} with the task's layouts, computes the reward with
//!   [`crate::task::Task::reward`] (the same function the imaginer uses), and appends the
//!   row; a termination (or the operator's stop) ends the episode, and the bridge waits for
//!   the robot to be put back in a start pose before the next episode (the counter
//!   increments, step restarts at 0);
//! - hardware faults are returned as [`RobotError::Backend`], not panics.

use crate::error::RobotError;
use crate::step_batch::StepBatch;
use crate::task::TaskLayouts;

/// What a robot is, as an actor announces it.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotInfo {
    /// Robot name (`<robot name>` of the URDF).
    pub(crate) robot: String,
    /// Task name.
    pub task: String,
    /// SHA-256 of the URDF text (hex).
    pub(crate) urdf_digest: String,
    /// Control period (s).
    pub dt: f64,
    /// Physics substeps per control step (1 for a real robot).
    pub substeps: usize,
    /// Number of environments stepped together.
    pub num_envs: usize,
    /// Control steps per episode before a time-out.
    pub episode_steps: usize,
    /// Vector layouts of the task.
    pub layouts: TaskLayouts,
}

/// A robot (or N simulated copies of one) that an actor steps.
pub trait Robot: Send {
    /// Description of the robot and its task.
    fn info(&self) -> &RobotInfo;

    /// Policy observations of the current step. Shape: `[num_envs, pobs_dim]`.
    fn policy_observations(&self) -> &[f32];

    /// Applies `actions` (shape `[num_envs, act_dim]`, each in [-1, 1]) for one control
    /// step and appends one row per environment to `out`; environments whose episode ended
    /// are reset before this returns, so [`Self::policy_observations`] is then the first
    /// observation of their new episode.
    fn step(&mut self, actions: &[f32], out: &mut StepBatch) -> Result<(), RobotError>;
}
