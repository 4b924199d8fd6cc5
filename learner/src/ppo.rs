//! Proximal Policy Optimization (Schulman et al. 2017, arXiv 1707.06347) with generalized
//! advantage estimation (Schulman et al. 2016, arXiv 1506.02438), as MBPO-PPO uses it
//! (paper Tables S9, S11; rsl_rl's `PPO`, CleanRL's `ppo_continuous_action`).
//!
//! Data flow: a [`RolloutBatch`] of T steps x E environments (from the simulator, see
//! [`crate::model_free`], or from an imaginer's protobuf `Rollout`) -> [`compute_returns`]
//! (GAE; time-outs bootstrapped) -> [`Ppo::update`]: `epochs` passes over the T*E samples
//! in `minibatches` shuffled minibatches, each a gradient step on the clipped surrogate
//! plus the clipped value loss minus the entropy bonus, the learning rate adapted to the
//! exact KL divergence between the policy the update started from and the current one -> [`UpdateStats`].
//! After the update the observation normalizer takes in the batch's observations, so the
//! next rollouts (and the next update) see the new statistics; the update itself runs
//! against the statistics the rollout was collected with, so its ratios start at 1.
//!
//! The learner publishes [`Ppo::config_json`] and [`Ppo::weights_bytes`]; an actor or an
//! imaginer rebuilds the policy with `rwm_nets::policy::PolicyRunner`.

use std::path::Path;

use rwm_nets::policy::{ActorCritic, PolicyConfig};
use serde::{Deserialize, Serialize};
use tch::nn::{self, OptimizerConfig, VarStore};
use tch::{Device, Kind, Tensor};

/// Errors of PPO.
#[derive(Debug, thiserror::Error)]
pub enum PpoError {
    /// A column of a [`RolloutBatch`] has the wrong length.
    #[error("rollout column {column} has {got} values, expected {expected} ({steps} steps x {envs} envs{per}); fill every column for the same steps and envs")]
    Shape {
        /// Column name.
        column: &'static str,
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
        /// Steps of the batch.
        steps: usize,
        /// Environments of the batch.
        envs: usize,
        /// " x <dim>" for a vector column.
        per: String,
    },
    /// The batch does not fit the policy.
    #[error("the rollout has {what} {got} but the policy has {expected}; collect it with this policy's observation and action layout")]
    Dims {
        /// `obs_dim` or `act_dim`.
        what: &'static str,
        /// The batch's value.
        got: usize,
        /// The policy's value.
        expected: usize,
    },
    /// A configuration value that cannot work.
    #[error("PPO config: {0}")]
    Config(String),
    /// A loss or statistic became non-finite.
    #[error("PPO update diverged: {what} is {value} (epoch {epoch}, minibatch {minibatch}); lower the learning rate or check the rewards for NaN/inf")]
    NonFinite {
        /// What was non-finite.
        what: &'static str,
        /// Its value.
        value: f64,
        /// Epoch index.
        epoch: usize,
        /// Minibatch index.
        minibatch: usize,
    },
    /// A checkpoint could not be read or written.
    #[error("PPO checkpoint {path}: {message}")]
    Checkpoint {
        /// The checkpoint folder.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// A libtorch error.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// PPO settings. Defaults are the paper's (Table S11) unless marked otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Initial learning rate of Adam (default: 1e-3).
    pub learning_rate: f64,
    /// Adapt the learning rate to the KL divergence (default: true).
    pub(crate) adaptive_lr: bool,
    /// KL target of the adaptive rule (default: 0.01).
    pub(crate) desired_kl: f64,
    /// Lower bound of the adaptive learning rate (default: 1e-5, rsl_rl).
    pub(crate) min_lr: f64,
    /// Upper bound of the adaptive learning rate (default: 1e-2, rsl_rl).
    pub(crate) max_lr: f64,
    /// Passes over the batch per update (default: 5).
    pub(crate) epochs: usize,
    /// Minibatches per pass (default: 4).
    pub(crate) minibatches: usize,
    /// Discount gamma (default: 0.99).
    pub gamma: f64,
    /// GAE lambda (default: 0.95).
    pub(crate) lambda: f64,
    /// Clip range epsilon of the ratio and of the value (default: 0.2).
    pub clip: f64,
    /// Entropy bonus coefficient (default: 0.005).
    pub entropy_coef: f64,
    /// Value loss coefficient (default: 1.0).
    pub(crate) value_loss_coef: f64,
    /// Clip the value loss around the rollout's values (default: true).
    pub(crate) clipped_value_loss: bool,
    /// Gradient norm clip (default: 1.0).
    pub(crate) max_grad_norm: f64,
    /// Normalize advantages over the batch to mean 0, std 1 (default: true, rsl_rl).
    pub(crate) normalize_advantages: bool,
    /// Update the policy's observation normalizer from each batch (default: true).
    pub(crate) normalize_observations: bool,
    /// Weight of the penalty on policy means beyond the action clip (default: 1.0, not in
    /// the paper; 0 turns it off): L_b = mean over the batch of sum_d max(0, |mu_d| - 1)^2
    /// (rl_games' bounds loss). Every actor clips a to [-1, 1], so a mean beyond the edge
    /// acts like one at it while all its Gaussian draws clip to the same action: the
    /// gradient there is noise and the policy cannot leave. Seen in a failed swing-up run:
    /// means of +3.8 at the hanging states, the pole held at 2.7 rad by a constant push.
    pub(crate) bound_loss_coef: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-3,
            adaptive_lr: true,
            desired_kl: 0.01,
            min_lr: 1e-5,
            max_lr: 1e-2,
            epochs: 5,
            minibatches: 4,
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            entropy_coef: 0.005,
            value_loss_coef: 1.0,
            clipped_value_loss: true,
            max_grad_norm: 1.0,
            normalize_advantages: true,
            normalize_observations: true,
            bound_loss_coef: 1.0,
        }
    }
}

impl PpoConfig {
    /// Checks the values that would make an update meaningless.
    pub(crate) fn validate(&self) -> Result<(), PpoError> {
        let bad = |m: String| Err(PpoError::Config(m));
        if !(self.bound_loss_coef >= 0.0 && self.bound_loss_coef.is_finite()) {
            return bad(format!("bound_loss_coef must be >= 0, got {}", self.bound_loss_coef));
        }
        if self.epochs == 0 || self.minibatches == 0 {
            return bad(format!("epochs {} and minibatches {} must be at least 1", self.epochs, self.minibatches));
        }
        if !positive(self.learning_rate) || !positive(self.min_lr) || self.min_lr > self.max_lr {
            return bad(format!(
                "learning rates must be positive with min_lr <= max_lr (got lr {}, min {}, max {})",
                self.learning_rate, self.min_lr, self.max_lr
            ));
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.lambda) {
            return bad(format!("gamma {} and lambda {} must be in [0, 1]", self.gamma, self.lambda));
        }
        if !positive(self.clip) {
            return bad(format!("clip {} must be positive", self.clip));
        }
        Ok(())
    }
}

/// T steps of E environments, collected with one policy; the record PPO trains on.
///
/// Row (t, e) is the transition of environment e at step t; an episode that ended at step t
/// (terminated or truncated) restarts at t + 1 in the same column.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct RolloutBatch {
    /// T.
    pub(crate) steps: usize,
    /// E.
    pub(crate) envs: usize,
    /// Policy observation width o.
    pub(crate) obs_dim: usize,
    /// Action width a.
    pub(crate) act_dim: usize,
    /// o_t, raw (not normalized). Shape: `[T, E, o]`.
    pub(crate) policy_obs: Vec<f32>,
    /// a_t as sampled (unclipped). Shape: `[T, E, a]`.
    pub(crate) actions: Vec<f32>,
    /// log pi_old(a_t | o_t). Shape: `[T, E]`.
    pub(crate) log_probs: Vec<f32>,
    /// V_old(o_t). Shape: `[T, E]`.
    pub(crate) values: Vec<f32>,
    /// r_t. Shape: `[T, E]`.
    pub(crate) rewards: Vec<f32>,
    /// The episode failed at o_{t+1} (no bootstrap). Shape: `[T, E]`.
    pub(crate) terminated: Vec<bool>,
    /// The episode timed out at o_{t+1} (bootstrapped with `timeout_values`). Shape: `[T, E]`.
    pub(crate) truncated: Vec<bool>,
    /// V(o_{t+1}) of the final observation where `truncated` (ignored elsewhere; 0 is fine).
    /// Shape: `[T, E]`.
    pub(crate) timeout_values: Vec<f32>,
    /// V(o_T), the observation after the last step, to bootstrap unfinished episodes.
    /// Shape: `[E]`.
    pub(crate) last_values: Vec<f32>,
}

impl RolloutBatch {
    /// Number of samples T * E.
    pub(crate) fn len(&self) -> usize {
        self.steps * self.envs
    }

    /// Checks every column's length against T, E, o, a.
    pub(crate) fn validate(&self) -> Result<(), PpoError> {
        let (t, e) = (self.steps, self.envs);
        let columns: [(&'static str, usize, usize); 9] = [
            ("policy_obs", self.policy_obs.len(), self.obs_dim),
            ("actions", self.actions.len(), self.act_dim),
            ("log_probs", self.log_probs.len(), 1),
            ("values", self.values.len(), 1),
            ("rewards", self.rewards.len(), 1),
            ("terminated", self.terminated.len(), 1),
            ("truncated", self.truncated.len(), 1),
            ("timeout_values", self.timeout_values.len(), 1),
            ("last_values", self.last_values.len(), 0),
        ];
        for (column, got, dim) in columns {
            let (expected, per) = match dim {
                0 => (e, " (last_values has E values)".to_string()),
                1 => (t * e, String::new()),
                d => (t * e * d, format!(" x {d}")),
            };
            if got != expected {
                return Err(PpoError::Shape { column, got, expected, steps: t, envs: e, per });
            }
        }
        Ok(())
    }
}

/// Advantages and returns of a batch.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Returns {
    /// A_t (GAE). Shape: `[T, E]`.
    pub(crate) advantages: Vec<f32>,
    /// R_t = A_t + V(o_t), the value target. Shape: `[T, E]`.
    pub(crate) returns: Vec<f32>,
}

/// Generalized advantage estimation over a batch, backwards in time per environment.
///
/// A time-out is not a failure: its reward gets the bootstrap gamma * V(o_final) added
/// (rsl_rl), and then, like a termination, it cuts the recursion (the next row is a new
/// episode).
pub(crate) fn compute_returns(batch: &RolloutBatch, gamma: f64, lambda: f64) -> Returns {
    let (t_len, e_len) = (batch.steps, batch.envs);
    let (gamma, lambda) = (gamma as f32, lambda as f32);
    let mut advantages = vec![0.0f32; t_len * e_len];
    for e in 0..e_len {
        let mut next_advantage = 0.0f32;
        let mut next_value = batch.last_values[e];
        for t in (0..t_len).rev() {
            let i = t * e_len + e;
            // r'_t = r_t + gamma * V(o_final) * truncated_t
            let reward = batch.rewards[i] + if batch.truncated[i] { gamma * batch.timeout_values[i] } else { 0.0 };
            let not_done = if batch.terminated[i] || batch.truncated[i] { 0.0 } else { 1.0 };
            // delta_t = r'_t + gamma * V(s_{t+1}) * (1 - d_t) - V(s_t)
            let delta = reward + gamma * next_value * not_done - batch.values[i];
            // A_t = delta_t + gamma * lambda * (1 - d_t) * A_{t+1}
            let advantage = delta + gamma * lambda * not_done * next_advantage;
            advantages[i] = advantage;
            next_advantage = advantage;
            next_value = batch.values[i];
        }
    }
    // R_t = A_t + V(s_t)
    let returns = advantages.iter().zip(&batch.values).map(|(a, v)| a + v).collect();
    Returns { advantages, returns }
}

/// L_b = mean over the batch of sum_d max(0, |mu_d| - 1)^2: zero inside the action clip.
/// Shape: `[B, act]` -> scalar.
fn bound_loss(mean: &Tensor) -> Tensor {
    (mean.abs() - 1.0).clamp_min(0.0).square().sum_dim_intlist(-1, false, Kind::Float).mean(Kind::Float)
}

/// The clipped surrogate loss L^CLIP, to minimize:
/// mean( max( -A_t r_t, -A_t clip(r_t, 1 - eps, 1 + eps) ) ), r_t = pi(a|o) / pi_old(a|o).
///
/// Shapes: `ratio`, `advantages`: `[B]` -> scalar.
pub(crate) fn clipped_surrogate(ratio: &Tensor, advantages: &Tensor, clip: f64) -> Tensor {
    let surrogate = -advantages * ratio;
    let surrogate_clipped = -advantages * ratio.clamp(1.0 - clip, 1.0 + clip);
    surrogate.maximum(&surrogate_clipped).mean(Kind::Float)
}

/// The value loss, clipped (rsl_rl) or plain:
/// V_clip = V_old + clip(V - V_old, -eps, eps); mean( max( (V - R)^2, (V_clip - R)^2 ) ).
///
/// Shapes: `value`, `old_value`, `returns`: `[B]` -> scalar.
pub(crate) fn value_loss(value: &Tensor, old_value: &Tensor, returns: &Tensor, clip: Option<f64>) -> Tensor {
    let unclipped = (value - returns).square();
    match clip {
        Some(eps) => {
            let clipped_value = old_value + (value - old_value).clamp(-eps, eps);
            unclipped.maximum(&(clipped_value - returns).square()).mean(Kind::Float)
        }
        None => unclipped.mean(Kind::Float),
    }
}

/// KL(N(mu_0, sigma_0^2) || N(mu_1, sigma_1^2)) of diagonal Gaussians, summed over
/// dimensions: sum_i [ ln(sigma_1 / sigma_0) + (sigma_0^2 + (mu_0 - mu_1)^2) / (2 sigma_1^2) - 1/2 ].
///
/// Shapes: `mean_*`: `[B, a]`; `log_std_*`: `[a]` -> `[B]`.
pub(crate) fn gaussian_kl(mean_0: &Tensor, log_std_0: &Tensor, mean_1: &Tensor, log_std_1: &Tensor) -> Tensor {
    let var_0 = (log_std_0 * 2.0).exp();
    let var_1 = (log_std_1 * 2.0).exp();
    ((log_std_1 - log_std_0) + (var_0 + (mean_0 - mean_1).square()) / (var_1 * 2.0) - 0.5).sum_dim_intlist(
        -1,
        false,
        Kind::Float,
    )
}

/// The adaptive learning rate rule (rsl_rl): kl > 2 * target: lr / 1.5; kl < target / 2:
/// lr * 1.5; clamped to [min_lr, max_lr].
pub(crate) fn adapt_learning_rate(lr: f64, kl: f64, config: &PpoConfig) -> f64 {
    let lr = if kl > 2.0 * config.desired_kl {
        lr / 1.5
    } else if kl < 0.5 * config.desired_kl && kl >= 0.0 {
        lr * 1.5
    } else {
        lr
    };
    lr.clamp(config.min_lr, config.max_lr)
}

/// What one [`Ppo::update`] did, averaged over its minibatch steps.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Clipped surrogate loss (`losses/policy_loss`).
    pub(crate) policy_loss: f64,
    /// Value loss (`losses/value_loss`).
    pub value_loss: f64,
    /// Mean policy entropy (`losses/entropy`).
    pub(crate) entropy: f64,
    /// Approximate KL(pi_old || pi), k3 estimator mean((r - 1) - ln r) (`losses/approx_kl`);
    /// the learning rate follows the exact Gaussian KL to the policy the update started from.
    pub approx_kl: f64,
    /// Fraction of samples whose ratio left [1 - eps, 1 + eps] (`losses/clipfrac`).
    pub clip_fraction: f64,
    /// Learning rate after the update (`charts/learning_rate`).
    pub learning_rate: f64,
    /// Mean action standard deviation after the update (`charts/action_std`).
    pub action_std: f64,
    /// How much of the returns' variance the rollout's values explain,
    /// 1 - Var(R - V_old) / Var(R) (`losses/explained_variance`; 1 is perfect, <= 0 useless).
    pub(crate) explained_variance: f64,
}

/// PPO: the actor-critic, its VarStore and Adam, the settings and the current learning rate.
pub struct Ppo {
    config: PpoConfig,
    policy_config: PolicyConfig,
    vs: VarStore,
    policy: ActorCritic,
    optimizer: nn::Optimizer,
    learning_rate: f64,
}

impl std::fmt::Debug for Ppo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ppo")
            .field("config", &self.config)
            .field("policy_config", &self.policy_config)
            .field("learning_rate", &self.learning_rate)
            .finish_non_exhaustive()
    }
}

impl Ppo {
    /// A fresh actor-critic of `policy_config` on `device` with Adam at
    /// `config.learning_rate`. (Seed libtorch with `tch::manual_seed` first for a
    /// reproducible initialization.)
    pub(crate) fn new(policy_config: &PolicyConfig, config: &PpoConfig, device: Device) -> Result<Self, PpoError> {
        config.validate()?;
        let vs = VarStore::new(device);
        let policy = ActorCritic::new(&vs.root(), policy_config);
        let optimizer = nn::Adam::default().build(&vs, config.learning_rate)?;
        Ok(Self {
            config: config.clone(),
            policy_config: policy_config.clone(),
            vs,
            policy,
            optimizer,
            learning_rate: config.learning_rate,
        })
    }

    /// The settings.
    #[cfg(test)]
    pub(crate) fn config(&self) -> &PpoConfig {
        &self.config
    }

    /// Puts back the policy weights `bytes` (safetensors, as [`Self::save`] writes them):
    /// what an update that diverged is undone with. The optimizer starts afresh, its moments
    /// having taken the diverged step.
    pub fn restore_weights(&mut self, bytes: &[u8]) -> Result<(), PpoError> {
        rwm_nets::weights::load_safetensors(&mut self.vs, bytes)
            .map_err(|e| PpoError::Checkpoint { path: "policy weights in memory".into(), message: e.to_string() })?;
        self.optimizer = nn::Adam::default().build(&self.vs, self.learning_rate)?;
        Ok(())
    }

    /// The actor-critic.
    pub fn policy(&self) -> &ActorCritic {
        &self.policy
    }

    /// The VarStore holding the actor-critic.
    #[cfg(test)]
    pub(crate) fn var_store(&self) -> &VarStore {
        &self.vs
    }

    /// The current learning rate.
    #[cfg(test)]
    pub(crate) fn learning_rate(&self) -> f64 {
        self.learning_rate
    }

    /// The device the actor-critic lives on (inputs to [`Ppo::act`] and [`Ppo::value`] go there).
    pub(crate) fn device(&self) -> Device {
        self.vs.device()
    }

    /// Samples actions for a rollout (no gradient). Shape: `obs`: `[B, o]`.
    pub(crate) fn act(&self, obs: &Tensor) -> rwm_nets::policy::ActionSample {
        tch::no_grad(|| self.policy.act(obs))
    }

    /// V(o) without gradient, for bootstrapping. Shape: `[B, o]` -> `[B]`.
    pub(crate) fn value(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.policy.value(obs))
    }

    /// One PPO update on `batch`: GAE, then `epochs` x `minibatches` gradient steps, then the
    /// observation normalizer takes in the batch.
    pub(crate) fn update(&mut self, batch: &RolloutBatch) -> Result<UpdateStats, PpoError> {
        batch.validate()?;
        let (o, a) = (self.policy_config.obs_dim, self.policy_config.act_dim);
        if batch.obs_dim != o {
            return Err(PpoError::Dims { what: "obs_dim", got: batch.obs_dim, expected: o });
        }
        if batch.act_dim != a {
            return Err(PpoError::Dims { what: "act_dim", got: batch.act_dim, expected: a });
        }
        let cfg = self.config.clone();
        let n = batch.len() as i64;

        // Flatten [T, E, ...] into [N, ...], N = T * E.
        let Returns { advantages, returns } = compute_returns(batch, cfg.gamma, cfg.lambda);
        let device = self.vs.device();
        let obs = Tensor::from_slice(&batch.policy_obs).view([n, o as i64]).to(device);
        let actions = Tensor::from_slice(&batch.actions).view([n, a as i64]).to(device);
        let old_log_probs = Tensor::from_slice(&batch.log_probs).to(device);
        let old_values = Tensor::from_slice(&batch.values).to(device);
        let returns = Tensor::from_slice(&returns).to(device);
        let mut advantages = Tensor::from_slice(&advantages).to(device);
        if cfg.normalize_advantages && n > 1 {
            // A <- (A - mean A) / (std A + 1e-8)
            advantages = (&advantages - advantages.mean(Kind::Float)) / (advantages.std(true) + 1e-8);
        }

        // The policy as the update begins, for the KL of the adaptive learning rate.
        let start_mean = tch::no_grad(|| self.policy.act_deterministic(&obs));
        let start_log_std = self.policy.log_std().detach().copy();

        let minibatch_size = (n / cfg.minibatches as i64).max(1);
        let mut sums = UpdateStats::default();
        let mut count = 0.0f64;
        for epoch in 0..cfg.epochs {
            let permutation = Tensor::randperm(n, (Kind::Int64, device));
            for minibatch in 0..cfg.minibatches {
                let start = minibatch as i64 * minibatch_size;
                if start >= n {
                    break;
                }
                let idx = permutation.narrow(0, start, minibatch_size.min(n - start));
                let mb_advantages = advantages.index_select(0, &idx);
                let eval = self.policy.evaluate(&obs.index_select(0, &idx), &actions.index_select(0, &idx));

                // log r_t = log pi(a|o) - log pi_old(a|o)
                let log_ratio = &eval.log_prob - old_log_probs.index_select(0, &idx);
                let ratio = log_ratio.exp();
                // KL ~ mean((r - 1) - ln r)  (Schulman's k3 estimator; CleanRL), for the logs.
                let approx_kl = tch::no_grad(|| ((&ratio - 1.0) - &log_ratio).mean(Kind::Float).double_value(&[]));
                // The learning rate follows the exact KL between the Gaussians of the policy
                // as the update began and now (rsl_rl): far less noisy than the estimator.
                let kl = tch::no_grad(|| {
                    gaussian_kl(&start_mean.index_select(0, &idx), &start_log_std, &eval.mean, self.policy.log_std())
                        .mean(Kind::Float)
                        .double_value(&[])
                });
                if !kl.is_finite() {
                    return Err(PpoError::NonFinite { what: "kl", value: kl, epoch, minibatch });
                }
                if cfg.adaptive_lr {
                    self.learning_rate = adapt_learning_rate(self.learning_rate, kl, &cfg);
                    self.optimizer.set_lr(self.learning_rate);
                }

                let policy_loss = clipped_surrogate(&ratio, &mb_advantages, cfg.clip);
                let value_loss = value_loss(
                    &eval.value,
                    &old_values.index_select(0, &idx),
                    &returns.index_select(0, &idx),
                    cfg.clipped_value_loss.then_some(cfg.clip),
                );
                let entropy = eval.entropy.mean(Kind::Float);
                // L = L^CLIP + c_v L^V - c_e H + c_b L_b
                let base = &policy_loss + &value_loss * cfg.value_loss_coef - &entropy * cfg.entropy_coef;
                let loss = match cfg.bound_loss_coef > 0.0 {
                    true => base + bound_loss(&eval.mean) * cfg.bound_loss_coef,
                    false => base,
                };
                let loss_value = loss.double_value(&[]);
                if !loss_value.is_finite() {
                    return Err(PpoError::NonFinite { what: "loss", value: loss_value, epoch, minibatch });
                }
                self.optimizer.backward_step_clip_norm(&loss, cfg.max_grad_norm);

                let clip_fraction = tch::no_grad(|| {
                    (&ratio - 1.0).abs().gt(cfg.clip).to_kind(Kind::Float).mean(Kind::Float).double_value(&[])
                });
                sums.policy_loss += policy_loss.double_value(&[]);
                sums.value_loss += value_loss.double_value(&[]);
                sums.entropy += entropy.double_value(&[]);
                sums.approx_kl += approx_kl;
                sums.clip_fraction += clip_fraction;
                count += 1.0;
            }
        }
        if cfg.normalize_observations {
            self.policy.update_normalizer(&obs);
        }
        let c = count.max(1.0);
        // 1 - Var(R - V_old) / Var(R)
        let explained_variance = tch::no_grad(|| {
            let var_returns = returns.var(false).double_value(&[]);
            let var_residual = (&returns - &old_values).var(false).double_value(&[]);
            if var_returns > 0.0 {
                1.0 - var_residual / var_returns
            } else {
                f64::NAN
            }
        });
        Ok(UpdateStats {
            policy_loss: sums.policy_loss / c,
            value_loss: sums.value_loss / c,
            entropy: sums.entropy / c,
            approx_kl: sums.approx_kl / c,
            clip_fraction: sums.clip_fraction / c,
            learning_rate: self.learning_rate,
            action_std: tch::no_grad(|| self.policy.std().mean(Kind::Float).double_value(&[])),
            explained_variance,
        })
    }

    /// The actor-critic's variables as safetensors bytes (what the learner publishes).
    pub fn weights_bytes(&self) -> Result<Vec<u8>, PpoError> {
        rwm_nets::weights::to_safetensors(&self.vs).map_err(|e| PpoError::Checkpoint {
            path: "<memory>".into(),
            message: format!("encoding the weights: {e}"),
        })
    }

    /// The actor-critic's architecture as JSON (published next to the weights).
    pub fn config_json(&self) -> String {
        self.policy_config.to_json()
    }

    /// Writes a checkpoint folder: `policy.json`, `policy.safetensors` and `ppo.json` (the
    /// settings and the current learning rate). Adam's moments are not saved: a resumed run
    /// restarts them from zero.
    pub fn save(&self, dir: &Path) -> Result<(), PpoError> {
        let err = |message: String| PpoError::Checkpoint { path: dir.display().to_string(), message };
        std::fs::create_dir_all(dir).map_err(|e| err(format!("creating the folder: {e}")))?;
        let state = CheckpointState { ppo: self.config.clone(), learning_rate: self.learning_rate };
        let state = serde_json::to_string_pretty(&state).map_err(|e| err(e.to_string()))?;
        std::fs::write(dir.join("ppo.json"), state).map_err(|e| err(format!("writing ppo.json: {e}")))?;
        std::fs::write(dir.join("policy.json"), self.config_json())
            .map_err(|e| err(format!("writing policy.json: {e}")))?;
        std::fs::write(dir.join("policy.safetensors"), self.weights_bytes()?)
            .map_err(|e| err(format!("writing policy.safetensors: {e}")))?;
        Ok(())
    }

    /// Reads a checkpoint folder written by [`Ppo::save`] onto `device`.
    pub fn load(dir: &Path, device: Device) -> Result<Self, PpoError> {
        let err = |message: String| PpoError::Checkpoint { path: dir.display().to_string(), message };
        let read = |name: &str| std::fs::read(dir.join(name)).map_err(|e| err(format!("reading {name}: {e}")));
        let state: CheckpointState =
            serde_json::from_slice(&read("ppo.json")?).map_err(|e| err(format!("ppo.json: {e}")))?;
        let policy_json = String::from_utf8(read("policy.json")?).map_err(|e| err(format!("policy.json: {e}")))?;
        let policy_config = PolicyConfig::from_json(&policy_json).map_err(|e| err(e.to_string()))?;
        let mut ppo = Ppo::new(&policy_config, &state.ppo, device)?;
        rwm_nets::weights::load_safetensors(&mut ppo.vs, &read("policy.safetensors")?)
            .map_err(|e| err(format!("policy.safetensors: {e}")))?;
        ppo.learning_rate = state.learning_rate;
        ppo.optimizer.set_lr(state.learning_rate);
        Ok(ppo)
    }
}

/// `ppo.json` of a checkpoint.
#[derive(Debug, Serialize, Deserialize)]
struct CheckpointState {
    ppo: PpoConfig,
    learning_rate: f64,
}

/// `x > 0` (false for NaN, which is what the checks need).
fn positive(x: f64) -> bool {
    x > 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One environment, 3 steps: r = 1, 2, 3; V = 0.5, 1.0, 1.5; a termination at t = 0
    /// and a time-out at t = 2 (final value 4), last value 10 (unused: the episode ended).
    fn three_steps() -> RolloutBatch {
        RolloutBatch {
            steps: 3,
            envs: 1,
            obs_dim: 1,
            act_dim: 1,
            policy_obs: vec![0.0; 3],
            actions: vec![0.0; 3],
            log_probs: vec![0.0; 3],
            values: vec![0.5, 1.0, 1.5],
            rewards: vec![1.0, 2.0, 3.0],
            terminated: vec![true, false, false],
            truncated: vec![false, false, true],
            timeout_values: vec![0.0, 0.0, 4.0],
            last_values: vec![10.0],
        }
    }

    #[test]
    fn gae_on_a_hand_built_rollout_with_termination_and_time_out() {
        let (g, l) = (0.9f32, 0.5f32);
        let r = compute_returns(&three_steps(), g as f64, l as f64);
        // t = 2: time-out: r' = 3 + 0.9 * 4 = 6.6; delta = 6.6 - 1.5 = 5.1; A = 5.1.
        let a2 = 3.0 + g * 4.0 - 1.5;
        // t = 1: delta = 2 + 0.9 * 1.5 - 1.0 = 2.35; A = 2.35 + 0.9 * 0.5 * 5.1 = 4.645.
        let a1 = 2.0 + g * 1.5 - 1.0 + g * l * a2;
        // t = 0: terminated: delta = 1 - 0.5 = 0.5; A = 0.5 (no look-ahead).
        let a0 = 1.0 - 0.5;
        let want = [a0, a1, a2];
        for (got, want) in r.advantages.iter().zip(want) {
            assert!((got - want).abs() < 1e-6, "{:?} vs {want:?}", r.advantages);
        }
        assert!((a1 - 4.645).abs() < 1e-5);
        let returns: Vec<f32> = want.iter().zip([0.5, 1.0, 1.5]).map(|(a, v)| a + v).collect();
        assert_eq!(r.returns, returns);
    }

    #[test]
    fn gae_bootstraps_unfinished_episodes_per_environment() {
        // Two environments interleaved [T, E]; env 1 never ends: bootstrapped by last_values.
        let mut b = three_steps();
        b.envs = 2;
        let interleave = |x: &[f32], y: &[f32]| x.iter().zip(y).flat_map(|(p, q)| [*p, *q]).collect::<Vec<f32>>();
        b.values = interleave(&[0.5, 1.0, 1.5], &[0.0, 0.0, 0.0]);
        b.rewards = interleave(&[1.0, 2.0, 3.0], &[1.0, 1.0, 1.0]);
        b.terminated = vec![true, false, false, false, false, false];
        b.truncated = vec![false, false, false, false, true, false];
        b.timeout_values = vec![0.0, 0.0, 0.0, 0.0, 4.0, 0.0];
        b.last_values = vec![10.0, 2.0];
        b.policy_obs = vec![0.0; 6];
        b.actions = vec![0.0; 6];
        b.log_probs = vec![0.0; 6];
        b.validate().unwrap();
        let r = compute_returns(&b, 1.0, 1.0);
        // gamma = lambda = 1: env 1's advantage is the sum of the rest of the rewards + V(o_T).
        assert_eq!([r.advantages[1], r.advantages[3], r.advantages[5]], [5.0, 4.0, 3.0]);
        assert!((r.advantages[4] - (3.0 + 4.0 - 1.5)).abs() < 1e-6);
    }

    #[test]
    fn ragged_batches_are_refused_by_name() {
        let mut b = three_steps();
        b.truncated.pop();
        let err = b.validate().unwrap_err().to_string();
        assert!(err.contains("truncated has 2 values, expected 3"), "{err}");
        let mut b = three_steps();
        b.last_values.clear();
        assert!(b.validate().unwrap_err().to_string().contains("last_values"));
    }

    #[test]
    fn the_bound_loss_is_zero_inside_the_clip_and_quadratic_beyond() {
        let mean = Tensor::from_slice(&[0.5f32, -2.0, 1.5, 0.0, 1.0, -1.0]).view([3, 2]);
        // rows: 0 + 1^2, 0.5^2 + 0, 0 + 0 -> mean (1 + 0.25 + 0) / 3
        let l = bound_loss(&mean).double_value(&[]);
        assert!((l - 1.25 / 3.0).abs() < 1e-6, "{l}");
    }

    #[test]
    fn clipped_surrogate_on_a_hand_built_batch() {
        let ratio = Tensor::from_slice(&[1.5f32, 0.5, 1.1, 0.7]);
        let adv = Tensor::from_slice(&[1.0f32, 1.0, -2.0, -1.0]);
        // Per sample max(-A r, -A clip(r, 0.8, 1.2)):
        // A = 1, r = 1.5: max(-1.5, -1.2) = -1.2 (clipped: no extra credit for r > 1 + eps)
        // A = 1, r = 0.5: max(-0.5, -0.8) = -0.5 (unclipped: the pessimistic side)
        // A = -2, r = 1.1: max(2.2, 2.2) = 2.2
        // A = -1, r = 0.7: max(0.7, 0.8) = 0.8 (clipped)
        let loss = clipped_surrogate(&ratio, &adv, 0.2).double_value(&[]);
        assert!((loss - (-1.2 - 0.5 + 2.2 + 0.8) / 4.0).abs() < 1e-6, "{loss}");
        // Gradient flows only through unclipped samples.
        let r = ratio.set_requires_grad(true);
        clipped_surrogate(&r, &adv, 0.2).backward();
        let grad: Vec<f32> = Vec::try_from(r.grad()).unwrap();
        assert_eq!(grad, [0.0, -0.25, 0.5, 0.0]);
    }

    #[test]
    fn clipped_value_loss_on_a_hand_built_batch() {
        let v = Tensor::from_slice(&[2.0f32, 0.1]);
        let old = Tensor::from_slice(&[1.0f32, 0.0]);
        let ret = Tensor::from_slice(&[3.0f32, 1.0]);
        // Sample 0: (2 - 3)^2 = 1, clipped V = 1.2: (1.2 - 3)^2 = 3.24 -> 3.24.
        // Sample 1: (0.1 - 1)^2 = 0.81, clipped V = 0.1 (inside): 0.81.
        let clipped = value_loss(&v, &old, &ret, Some(0.2)).double_value(&[]);
        assert!((clipped - (3.24 + 0.81) / 2.0).abs() < 1e-5, "{clipped}");
        let plain = value_loss(&v, &old, &ret, None).double_value(&[]);
        assert!((plain - (1.0 + 0.81) / 2.0).abs() < 1e-5, "{plain}");
    }

    #[test]
    fn gaussian_kl_is_zero_for_equal_policies_and_matches_the_formula() {
        let m0 = Tensor::from_slice(&[0.0f32, 1.0]).view([1, 2]);
        let m1 = Tensor::from_slice(&[1.0f32, 1.0]).view([1, 2]);
        let s0 = Tensor::from_slice(&[0.0f32, 0.0]);
        let s1 = Tensor::from_slice(&[2.0f32.ln(), 0.0]);
        assert!(gaussian_kl(&m0, &s0, &m0, &s0).abs().max().double_value(&[]) < 1e-7);
        // Dim 0: ln 2 + (1 + 1) / 8 - 1/2; dim 1: 0.
        let want = 2.0f64.ln() + 0.25 - 0.5;
        assert!((gaussian_kl(&m0, &s0, &m1, &s1).double_value(&[0]) - want).abs() < 1e-6);
    }

    #[test]
    fn adaptive_learning_rate_rule() {
        let cfg = PpoConfig::default();
        assert!((adapt_learning_rate(1e-3, 0.05, &cfg) - 1e-3 / 1.5).abs() < 1e-12, "kl > 2 target: down");
        assert!((adapt_learning_rate(1e-3, 0.001, &cfg) - 1.5e-3).abs() < 1e-12, "kl < target / 2: up");
        assert_eq!(adapt_learning_rate(1e-3, 0.01, &cfg), 1e-3, "within the band: unchanged");
        assert_eq!(adapt_learning_rate(9e-3, 0.0, &cfg), 1e-2, "clamped above");
        assert_eq!(adapt_learning_rate(1.2e-5, 1.0, &cfg), 1e-5, "clamped below");
    }

    fn random_batch(steps: usize, envs: usize, o: usize, a: usize, seed: u64) -> RolloutBatch {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let n = steps * envs;
        let mut f = |k: usize| (0..k).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
        RolloutBatch {
            steps,
            envs,
            obs_dim: o,
            act_dim: a,
            policy_obs: f(n * o),
            actions: f(n * a),
            log_probs: vec![-1.0; n],
            values: f(n),
            rewards: f(n),
            terminated: (0..n).map(|i| i % 7 == 3).collect(),
            truncated: (0..n).map(|i| i % 11 == 5).collect(),
            timeout_values: f(n),
            last_values: f(envs),
        }
    }

    #[test]
    fn update_reports_finite_stats_and_moves_the_policy() {
        tch::set_num_threads(1);
        tch::manual_seed(1);
        let mut ppo = Ppo::new(&PolicyConfig::new(3, 2), &PpoConfig::default(), Device::Cpu).unwrap();
        let mut batch = random_batch(8, 4, 3, 2, 0);
        // Log-probs of the current policy, so the first ratios are 1.
        let eval = ppo.policy().evaluate(
            &Tensor::from_slice(&batch.policy_obs).view([32, 3]),
            &Tensor::from_slice(&batch.actions).view([32, 2]),
        );
        batch.log_probs = Vec::try_from(eval.log_prob.detach()).unwrap();
        let before = ppo.policy().std().copy();
        let stats = ppo.update(&batch).unwrap();
        for v in [stats.policy_loss, stats.value_loss, stats.entropy, stats.approx_kl, stats.clip_fraction] {
            assert!(v.is_finite(), "{stats:?}");
        }
        assert!(stats.approx_kl >= 0.0 && (0.0..=1.0).contains(&stats.clip_fraction), "{stats:?}");
        assert!(!before.equal(&ppo.policy().std()), "the update moved log_std");
        assert_eq!(ppo.policy().normalizer_count(), 32.0);
        let err = ppo.update(&random_batch(2, 2, 4, 2, 1)).unwrap_err().to_string();
        assert!(err.contains("obs_dim 4") && err.contains("has 3"), "{err}");
    }

    #[test]
    fn checkpoint_round_trip_keeps_weights_and_learning_rate() {
        tch::set_num_threads(1);
        tch::manual_seed(2);
        let mut ppo = Ppo::new(&PolicyConfig::new(3, 2), &PpoConfig::default(), Device::Cpu).unwrap();
        ppo.update(&random_batch(4, 4, 3, 2, 3)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        ppo.save(dir.path()).unwrap();
        let loaded = Ppo::load(dir.path(), Device::Cpu).unwrap();
        let (a, b) = (ppo.var_store().variables(), loaded.var_store().variables());
        assert_eq!(a.len(), b.len());
        for (name, t) in &a {
            assert!(t.equal(&b[name]), "{name} differs after the round trip");
        }
        assert_eq!(loaded.learning_rate(), ppo.learning_rate());
        assert_eq!(loaded.config(), ppo.config());
        let err = Ppo::load(&dir.path().join("missing"), Device::Cpu).unwrap_err().to_string();
        assert!(err.contains("ppo.json"), "{err}");
    }
}
