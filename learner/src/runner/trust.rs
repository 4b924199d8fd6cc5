//! Bounded trust in imagined rollouts (step 4 of Algorithm 1).
//!
//! An imaginer's rollout steers the policy: PPO trains on its rewards, log-probabilities
//! and values as they come. A member with a valid certificate (or any local process on a
//! loopback cluster) could otherwise make the learner diverge with one rollout of huge
//! rewards, or push the policy where it likes with forged ones. So, beyond its shape and
//! finiteness ([`super::Mbpo::add_rollout`]), a rollout is checked here against what an
//! honest imaginer can send, and refused (counted by reason) otherwise:
//!
//! - *size*: at most the cluster's `imaginers.envs` environments and `imaginers.steps`
//!   steps (when the learner was told them, [`ImaginerLimits`]);
//! - *rewards*: `|r_t| <= B` per step, B the larger of [`TASK_TERM_SCALE`] x dt x sum_i
//!   |w_i| (the task's reward terms each at magnitude [`TASK_TERM_SCALE`]) and
//!   [`REAL_REWARD_MULTIPLE`] x the largest |r| of the real transitions taken in D, the
//!   latter at most [`REAL_WIDENING_LIMIT`] times the former (an actor's forged rewards
//!   cannot lift B without limit). A term's value is not bounded by the task API
//!   (joint-velocity and torque penalties are quadratic, air time grows with the time in
//!   the air), so the bound is generous: honest imagination reaches it only inside a
//!   diverged world model. The pendulum's B is 100 x 0.02 x 1.021 = 2.04 per step, where
//!   a real step gives at most 0.02;
//! - *policy observations*: `|x| <=` [`POLICY_OBS_MULTIPLE`] x max(1, the largest |o| or
//!   |command| of the real transitions), and never above [`MAX_POLICY_OBS`]: they feed
//!   PPO's observation normalizer, whose variance a value of 1e20 would overflow;
//! - *log-probabilities and values*: recomputed with the policy that acted (the learner
//!   holds it: PPO is on-policy) and equal to it within [`LOG_PROB_TOLERANCE`] and
//!   [`VALUE_TOLERANCE`] (float differences between devices; the PPO ratio then errs by
//!   at most e^0.1). The bootstrap V(o_T) of the last row is recomputed from
//!   `last_policy_obs`; the V(o_final) of a time-out inside the rollout is not in the
//!   message, so it must lie within 2 max |V| + 1 of the rollout's recomputed values (the
//!   critic at the observation right after that episode's last one).
//!
//! Which rollouts make an update is the other half ([`super::Mbpo::update_due`]): at most
//! one pending rollout per imaginer and policy version, and an update takes one rollout
//! from each of as many imaginers as it needs, so one imaginer's share of an update is at
//! most 1 / (rollouts the update needs).
use std::collections::BTreeMap;

use rwm_nets::policy::ActorCritic;
use rwm_protocol::Rollout;
use serde::Serialize;
use tch::{Kind, Tensor};

/// Each reward term's value may reach this magnitude in the task-derived reward bound.
pub(crate) const TASK_TERM_SCALE: f64 = 100.0;
/// The reward bound is at least this multiple of the largest |r| of real transitions.
pub(crate) const REAL_REWARD_MULTIPLE: f64 = 100.0;
/// The real data widen the task-derived reward bound at most this many times.
pub(crate) const REAL_WIDENING_LIMIT: f64 = 100.0;
/// Reward bound per step when the cluster's task is not one this learner can build.
pub(crate) const UNKNOWN_TASK_REWARD_BOUND: f64 = 1.0;
/// Policy observations stay within this multiple of the real data's largest magnitude.
pub(crate) const POLICY_OBS_MULTIPLE: f64 = 1000.0;
/// Policy observations never go beyond this magnitude (squares summed over a batch stay
/// far inside f32 in the normalizer).
pub(crate) const MAX_POLICY_OBS: f64 = 1e6;
/// |log pi_sent - log pi_recomputed| <= 0.1 + 1e-3 |log pi_recomputed| (nats).
pub(crate) const LOG_PROB_TOLERANCE: (f32, f32) = (0.1, 1e-3);
/// |V_sent - V_recomputed| <= 1e-2 + 1e-2 |V_recomputed|.
pub(crate) const VALUE_TOLERANCE: (f32, f32) = (1e-2, 1e-2);
/// At most this many rollouts wait for an update, whoever sent them.
pub(crate) const MAX_PENDING_ROLLOUTS: usize = 64;

/// What the cluster's imaginers are configured to ask for and send (`[imaginers]`), so
/// that the learner refuses what no imaginer of this cluster needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImaginerLimits {
    /// Imagined environments per rollout (`imaginers.envs`).
    pub envs: usize,
    /// Imagined steps per rollout, T (`imaginers.steps`).
    pub steps: usize,
    /// Start histories one context request may ask for (an imaginer's `envs` and the
    /// spares that restart ended episodes).
    pub histories_per_request: usize,
}

/// Why a rollout was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RolloutRefusal {
    /// The payload's `imaginer_id` is not the key's.
    ImaginerId,
    /// More environments or steps than the cluster's imaginers make.
    Size,
    /// A reward outside the per-step bound.
    Reward,
    /// A policy observation outside the real data's range.
    Observation,
    /// Log-probabilities that are not those of the policy that acted.
    LogProb,
    /// Values that are not those of the policy's critic.
    Value,
    /// The imaginer already has a rollout of this policy version waiting, or too many
    /// rollouts wait.
    OverShare,
    /// The learner could not recompute the policy's outputs (a libtorch error, or a policy
    /// version it does not hold).
    Unverified,
}

impl std::fmt::Display for RolloutRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RolloutRefusal::ImaginerId => "a rollout whose imaginer_id is not its key's imaginer",
            RolloutRefusal::Size => {
                "a rollout larger than the cluster's imaginers make (imaginers.envs, imaginers.steps)"
            }
            RolloutRefusal::Reward => "a rollout with a reward beyond what the task's reward terms give per step",
            RolloutRefusal::Observation => "a rollout with policy observations far outside the real data's range",
            RolloutRefusal::LogProb => "a rollout whose log-probabilities are not those of the policy that acted",
            RolloutRefusal::Value => "a rollout whose values are not those of the policy's critic",
            RolloutRefusal::OverShare => {
                "a second rollout of one imaginer for one policy version, or one too many waiting"
            }
            RolloutRefusal::Unverified => "a rollout the learner could not check against its policy",
        })
    }
}

/// A refusal with what was wrong, values included (for the learner's log).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Refusal {
    /// Why, as counted.
    pub(crate) why: RolloutRefusal,
    /// What was found, e.g. `reward 1e20 at row 3 (bound 2.04 per step)`.
    pub(crate) detail: String,
}

impl Refusal {
    pub(crate) fn new(why: RolloutRefusal, detail: String) -> Self {
        Refusal { why, detail }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.why, self.detail)
    }
}

/// The first entry of `v` for which `bad` holds, with its index.
fn first_bad(v: &[f32], bad: impl Fn(f32) -> bool) -> Option<(usize, f32)> {
    v.iter().copied().enumerate().find(|&(_, x)| bad(x))
}

/// The largest magnitudes seen in real transitions, the scale of the imagined ones.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct RealScale {
    /// max |r_t| (r already multiplied by dt).
    pub(crate) reward: f32,
    /// max over o_t, o_{t+1} and the command of |x|.
    pub(crate) input: f32,
}

impl RealScale {
    /// Takes in a batch's rewards and inputs (finite: checked before).
    pub(crate) fn observe(&mut self, batch: &rwm_protocol::TransitionBatch) {
        let max_abs = |v: &[f32]| v.iter().fold(0f32, |m, x| m.max(x.abs()));
        self.reward = self.reward.max(max_abs(&batch.reward));
        self.input = self.input.max(max_abs(&batch.obs)).max(max_abs(&batch.next_obs)).max(max_abs(&batch.command));
    }
}

/// The ranges a rollout must keep, from the task and the real data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RolloutBounds {
    /// max |r_t| per step.
    pub(crate) reward: f32,
    /// max |x| of a policy observation.
    pub(crate) policy_obs: f32,
    /// Most environments and steps (`None`: not told).
    pub(crate) size: Option<(usize, usize)>,
}

impl RolloutBounds {
    /// The bounds for a task whose reward per step has scale `task_scale` (dt x sum_i
    /// |w_i|; `None`: unknown task), after the real data `real`.
    pub(crate) fn new(task_scale: Option<f64>, real: &RealScale, limits: Option<&ImaginerLimits>) -> Self {
        let task = task_scale.map_or(UNKNOWN_TASK_REWARD_BOUND, |s| TASK_TERM_SCALE * s);
        let real_reward = (REAL_REWARD_MULTIPLE * f64::from(real.reward)).min(REAL_WIDENING_LIMIT * task);
        let reward = task.max(real_reward);
        let policy_obs = (POLICY_OBS_MULTIPLE * f64::from(real.input).max(1.0)).min(MAX_POLICY_OBS);
        RolloutBounds { reward: reward as f32, policy_obs: policy_obs as f32, size: limits.map(|l| (l.envs, l.steps)) }
    }

    /// Checks what needs no network: the size, the rewards and the policy observations.
    pub(crate) fn check_ranges(&self, r: &Rollout) -> Result<(), Refusal> {
        if let Some((envs, steps)) = self.size {
            if r.envs as usize > envs || r.steps as usize > steps {
                let detail = format!("{} environments x {} steps, where they make {envs} x {steps}", r.envs, r.steps);
                return Err(Refusal::new(RolloutRefusal::Size, detail));
            }
        }
        if let Some((i, x)) = first_bad(&r.reward, |x| x.abs() > self.reward) {
            let detail = format!("reward {x:e} at row {i} (bound {} per step)", self.reward);
            return Err(Refusal::new(RolloutRefusal::Reward, detail));
        }
        let outside = |x: f32| x.abs() > self.policy_obs;
        if let Some((i, x)) = first_bad(&r.policy_obs, outside).or_else(|| first_bad(&r.last_policy_obs, outside)) {
            let detail = format!("{x:e} at entry {i} (bound {})", self.policy_obs);
            return Err(Refusal::new(RolloutRefusal::Observation, detail));
        }
        Ok(())
    }
}

/// Whether `sent` is `recomputed` within `(absolute, relative)`.
fn close(sent: f32, recomputed: f32, (absolute, relative): (f32, f32)) -> bool {
    (sent - recomputed).abs() <= absolute + relative * recomputed.abs()
}

/// The first entry where `sent` is not `recomputed` within `tolerance`, as a refusal for `why`.
fn compare(
    what: &str,
    sent: &[f32],
    recomputed: &[f32],
    tolerance: (f32, f32),
    why: RolloutRefusal,
) -> Result<(), Refusal> {
    match sent.iter().zip(recomputed).enumerate().find(|(_, (&s, &c))| !close(s, c, tolerance)) {
        None => Ok(()),
        Some((i, (s, c))) => Err(Refusal::new(why, format!("{what} {s} at entry {i} where the policy gives {c}"))),
    }
}

fn to_vec(t: &Tensor) -> Result<Vec<f32>, Refusal> {
    let t = t.to_device(tch::Device::Cpu).to_kind(Kind::Float).reshape([-1]);
    Vec::<f32>::try_from(&t).map_err(|e| Refusal::new(RolloutRefusal::Unverified, e.to_string()))
}

/// Checks the log-probabilities, values and bootstrap values of `r` (shape already
/// checked) against `policy`, the policy of the version that made it.
///
/// Shapes: `policy_obs [T, E, p]`, `action [T, E, a]`, `log_prob`, `value`,
/// `timeout_value [T, E]`, `last_policy_obs [E, p]`.
pub(crate) fn check_against_policy(r: &Rollout, policy: &ActorCritic) -> Result<(), Refusal> {
    let (t, e) = (r.steps as usize, r.envs as usize);
    let n = t * e;
    let p = r.policy_obs.len() / n.max(1);
    let a = r.action.len() / n.max(1);
    let device = policy.device();
    let (log_prob, value, last_value) = tch::no_grad(|| -> Result<_, Refusal> {
        let obs = Tensor::from_slice(&r.policy_obs).view([n as i64, p as i64]).to(device);
        let actions = Tensor::from_slice(&r.action).view([n as i64, a as i64]).to(device);
        let eval = policy.evaluate(&obs, &actions);
        let last = Tensor::from_slice(&r.last_policy_obs).view([e as i64, p as i64]).to(device);
        Ok((to_vec(&eval.log_prob)?, to_vec(&eval.value)?, to_vec(&policy.value(&last))?))
    })?;
    if log_prob.len() != n || value.len() != n || last_value.len() != e {
        let detail = format!("the policy gave {} log-probabilities for {n} rows", log_prob.len());
        return Err(Refusal::new(RolloutRefusal::Unverified, detail));
    }
    compare("log-probability", &r.log_prob, &log_prob, LOG_PROB_TOLERANCE, RolloutRefusal::LogProb)?;
    compare("value", &r.value, &value, VALUE_TOLERANCE, RolloutRefusal::Value)?;
    // The last row's timeout_value is V(o_T) of every environment (the bootstrap).
    let last_row = &r.timeout_value[(t - 1) * e..];
    compare("bootstrap value", last_row, &last_value, VALUE_TOLERANCE, RolloutRefusal::Value)?;
    // A time-out inside the rollout bootstraps with V(o_final), which is not in the
    // message: it must lie near the critic's values at this rollout's observations.
    let reach = 2.0 * value.iter().chain(&last_value).fold(0f32, |m, v| m.max(v.abs())) + 1.0;
    let inner = r.timeout_value[..(t - 1) * e].iter().zip(&r.truncated).enumerate();
    if let Some((i, (v, _))) = inner.filter(|(_, (_, &truncated))| truncated).find(|(_, (v, _))| v.abs() > reach) {
        let detail = format!("time-out value {v} at entry {i}, where the critic's values reach {reach}");
        return Err(Refusal::new(RolloutRefusal::Value, detail));
    }
    Ok(())
}

/// What the learner refused or skipped, by reason (the learner's summary, `trust`).
#[derive(Debug, Clone, Default, Serialize)]
pub(crate) struct TrustCounters {
    /// Rollouts refused, by reason.
    pub(crate) rollouts_refused: BTreeMap<RolloutRefusal, u64>,
    /// PPO updates whose loss or result was not finite: skipped, the policy restored.
    pub(crate) updates_skipped: u64,
}

impl TrustCounters {
    /// Counts one refusal.
    pub(crate) fn refuse(&mut self, why: RolloutRefusal) {
        *self.rollouts_refused.entry(why).or_default() += 1;
    }

    /// Rollouts refused for `why`.
    #[cfg(test)]
    pub(crate) fn refused(&self, why: RolloutRefusal) -> u64 {
        self.rollouts_refused.get(&why).copied().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pendulum's scale: dt 0.02 x (1 + 0.001 + 0.01 + 0.01).
    const PENDULUM: Option<f64> = Some(0.02 * 1.021);

    #[test]
    fn the_bounds_follow_the_task_and_the_real_data_within_limits() {
        let b = RolloutBounds::new(PENDULUM, &RealScale::default(), None);
        assert!((b.reward - 2.042).abs() < 1e-4 && b.policy_obs == 1000.0, "{b:?}");
        // Real rewards of 0.5 a step widen the reward bound to 50; inputs of 20, the inputs' to 20,000.
        let b = RolloutBounds::new(PENDULUM, &RealScale { reward: 0.5, input: 20.0 }, None);
        assert!((b.reward - 50.0).abs() < 1e-4 && b.policy_obs == 20_000.0, "{b:?}");
        // Forged real data widen them only so far.
        let b = RolloutBounds::new(PENDULUM, &RealScale { reward: 1e30, input: 1e30 }, None);
        assert!((b.reward - 204.2).abs() < 1e-2 && b.policy_obs == 1e6, "{b:?}");
        let b = RolloutBounds::new(None, &RealScale::default(), None);
        assert_eq!(b.reward, 1.0, "an unknown task");
    }

    #[test]
    fn ranges_refuse_what_breaks_them_and_take_the_rest() {
        let limits = ImaginerLimits { envs: 2, steps: 3, histories_per_request: 2 };
        let b = RolloutBounds::new(PENDULUM, &RealScale::default(), Some(&limits));
        let good = Rollout {
            envs: 2,
            steps: 3,
            reward: vec![2.0; 6],
            policy_obs: vec![-999.0; 6 * 3],
            last_policy_obs: vec![999.0; 2 * 3],
            ..Default::default()
        };
        assert_eq!(b.check_ranges(&good), Ok(()));
        let mut r = good.clone();
        r.reward[5] = -2.1;
        assert_eq!(b.check_ranges(&r).map_err(|e| e.why), Err(RolloutRefusal::Reward));
        let mut r = good.clone();
        r.last_policy_obs[0] = 1001.0;
        assert_eq!(b.check_ranges(&r).map_err(|e| e.why), Err(RolloutRefusal::Observation));
        let r = Rollout { steps: 4, ..good.clone() };
        assert_eq!(b.check_ranges(&r).map_err(|e| e.why), Err(RolloutRefusal::Size));
        let r = Rollout { envs: 3, ..good };
        assert_eq!(b.check_ranges(&r).map_err(|e| e.why), Err(RolloutRefusal::Size));
    }
}
