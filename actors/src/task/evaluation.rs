//! How a task's policy is judged in the true simulator: each task states its own
//! evaluation episode and measures ([`super::Task::evaluation`]) and computes them per
//! step from the world-model state ([`super::Task::measure`]), so the learner, the
//! launcher's final evaluation, `rwm bench compare` and `rwm train-model-free` judge a
//! policy the same way for every task.
//!
//! The first measure is the task's *score*: higher is better, at most 1, and a step after
//! an episode's early termination (a fall, a spin-out) scores 0. The other measures are
//! averaged over the judged steps each episode was still running.

/// One thing measured at every step of an evaluation episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measure {
    /// Name (`eval/<name>` in metrics), e.g. `tracking`.
    pub name: &'static str,
    /// Unit of the value (`1` for fractions and kernels).
    pub unit: &'static str,
}

/// A task's evaluation episode and what is measured in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvaluationSpec {
    /// Episodes per evaluation, run side by side from the task's random starts.
    pub episodes: usize,
    /// Length of an evaluation episode (s; at most the task's episode).
    pub seconds: f64,
    /// The final part of each episode that is judged (s; at most `seconds`).
    pub judged_seconds: f64,
    /// The measures in the order [`super::Task::measure`] writes them; the first is the score.
    pub measures: &'static [Measure],
    /// The score from which a policy counts as solving the task.
    pub success_score: f64,
}

impl EvaluationSpec {
    /// The score's measure.
    pub fn score(&self) -> &Measure {
        &self.measures[0]
    }
}

/// Swing-up tasks: the fraction of the last 2 s with the pole within 0.2 rad of upright
/// (success from 0.9), 16 episodes of 10 s from hanging starts.
pub(crate) const SWING_UP: EvaluationSpec = EvaluationSpec {
    episodes: 16,
    seconds: 10.0,
    judged_seconds: 2.0,
    measures: &[Measure { name: "upright_fraction", unit: "1" }],
    success_score: 0.9,
};

/// |theta| below which a swing-up pole counts as upright (rad).
pub(crate) const UPRIGHT_TOLERANCE_RAD: f32 = 0.2;

/// 1 when the pole angle theta = atan2(sin, cos) is within [`UPRIGHT_TOLERANCE_RAD`] of upright.
pub(crate) fn upright(cos_theta: f32, sin_theta: f32) -> f32 {
    (sin_theta.atan2(cos_theta).abs() < UPRIGHT_TOLERANCE_RAD) as u8 as f32
}

/// Legged velocity tracking: the mean per-step linear-velocity tracking kernel
/// exp(-|v_cmd,xy - v_xy|^2 / 0.25) (max 1; the paper's "tracking reward", Table 1) over
/// whole episodes, with the yaw-rate kernel and the speed error beside it. Success from
/// 0.9, the paper's real-robot figure.
pub(crate) const fn legged(episodes: usize, seconds: f64) -> EvaluationSpec {
    EvaluationSpec {
        episodes,
        seconds,
        judged_seconds: seconds,
        measures: &[
            Measure { name: "tracking", unit: "1" },
            Measure { name: "ang_vel_tracking", unit: "1" },
            Measure { name: "lin_vel_error", unit: "m/s" },
        ],
        success_score: 0.9,
    }
}

/// Writes the [`legged`] measures from the body-frame base velocities and the command
/// (c_x, c_y, c_z yaw rate).
pub(crate) fn legged_measures(lin_vel: &[f32], ang_vel: &[f32], command: &[f32], out: &mut [f32]) {
    let lin_error = (command[0] - lin_vel[0]).powi(2) + (command[1] - lin_vel[1]).powi(2);
    let ang_error = (command[2] - ang_vel[2]).powi(2);
    out[0] = (-lin_error / 0.25).exp();
    out[1] = (-ang_error / 0.25).exp();
    out[2] = lin_error.sqrt();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upright_is_theta_near_zero() {
        assert_eq!(upright(1.0, 0.0), 1.0);
        assert_eq!(upright(0.19f32.cos(), 0.19f32.sin()), 1.0);
        assert_eq!(upright(0.21f32.cos(), -0.21f32.sin()), 0.0);
        assert_eq!(upright(-1.0, 0.0), 0.0);
    }

    #[test]
    fn legged_tracking_is_the_papers_kernel() {
        let mut out = [0.0; 3];
        legged_measures(&[1.0, 0.0, 0.0], &[0.0, 0.0, 0.0], &[1.0, 0.0, 0.0], &mut out);
        assert_eq!(out, [1.0, 1.0, 0.0]);
        // |c - v|^2 = 0.25: exp(-1).
        legged_measures(&[0.5, 0.0, 0.3], &[0.0, 0.0, 0.5], &[1.0, 0.0, 0.0], &mut out);
        assert!((out[0] - (-1.0f32).exp()).abs() < 1e-6 && (out[1] - (-1.0f32).exp()).abs() < 1e-6);
        assert!((out[2] - 0.5).abs() < 1e-6);
    }
}
