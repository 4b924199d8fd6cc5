//! The Gaussian actor-critic of MBPO-PPO (paper Tables S9, S11; rsl_rl's `ActorCritic`).
//!
//! Data flow: policy observation o (raw, as the robot or the imaginer builds it) ->
//! observation normalizer (running mean and variance, stored in the VarStore as
//! non-trainable variables so that it travels with the weights; the learner updates it
//! between PPO updates, the forward pass only reads it) -> two MLPs (128, 128, 128, ELU):
//! the actor gives the mean mu(o), the critic the value V(o). The standard deviation
//! sigma = exp(log_std) is a learned vector, independent of the state.
//!
//! **Actions are the raw Gaussian samples** a ~ N(mu, sigma^2), unbounded; log-probabilities
//! are of those samples. The environment clips them to [-1, 1] before executing
//! (`rwm_actors::VecEnv` does; an imaginer must too), and the learner never sees the
//! clipped value in the likelihood.
//!
//! [`PolicyRunner`] is what an actor runs: built from the JSON config and the safetensors
//! bytes the learner publishes, no gradients.
//!
//! Variable names: `actor.layer<i>.{weight,bias}`, `critic.layer<i>.{weight,bias}`,
//! `log_std`, `obs_norm.{mean,var,count}`.

use serde::{Deserialize, Serialize};
use tch::nn::{self, VarStore};
use tch::{Device, Kind, Tensor};

use crate::mlp::{Activation, Mlp};

/// ln(2 pi) / 2.
const HALF_LOG_TWO_PI: f64 = 0.918_938_533_204_672_8;

/// Clip of the normalized observation (in standard deviations), against outliers before
/// the statistics have settled.
const NORMALIZED_CLIP: f64 = 10.0;

/// Errors of building or running a policy.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The JSON architecture did not parse.
    #[error("the policy config JSON does not parse: {0}; it must be a PolicyConfig such as {{\"obs_dim\":5,\"act_dim\":1,\"hidden\":[128,128,128],\"init_std\":1.0,\"activation\":\"elu\"}} (actor_output_gain optional)")]
    Config(#[from] serde_json::Error),
    /// The weights did not load into the architecture.
    #[error("the policy weights do not fit the config (obs_dim {obs_dim}, act_dim {act_dim}, hidden {hidden:?}): {message}; publish the config and the weights of the same network")]
    Weights {
        /// Config's observation width.
        obs_dim: usize,
        /// Config's action width.
        act_dim: usize,
        /// Config's hidden sizes.
        hidden: Vec<usize>,
        /// What libtorch or the decoder said.
        message: String,
    },
    /// An input of the wrong length.
    #[error(
        "the policy got {got} observation values for {envs} environments x {obs_dim}; pass [envs, obs_dim] values"
    )]
    ObservationShape {
        /// Values given.
        got: usize,
        /// Environments given.
        envs: usize,
        /// The policy's observation width.
        obs_dim: usize,
    },
    /// An architecture beyond what a robot runs (a forged or corrupted message).
    #[error("the policy architecture {what} is {got}, above the limit of {limit}; a robot runs no such network")]
    TooLarge {
        /// Which size.
        what: &'static str,
        /// Its value.
        got: usize,
        /// The limit.
        limit: usize,
    },
    /// A weight is NaN or infinite.
    #[error("the policy weight {name} holds a non-finite value; such a policy is never run")]
    NonFinite {
        /// The variable's name.
        name: String,
    },
    /// A libtorch error.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Largest observation or action width, hidden layer width and hidden layer count a
/// [`PolicyRunner`] accepts: far above any robot's (G1: 99 inputs, 29 actions; paper: 3 x
/// 128), far below what would exhaust an actor's memory.
pub(crate) const MAX_POLICY_WIDTH: usize = 4096;
/// See [`MAX_POLICY_WIDTH`].
pub(crate) const MAX_POLICY_LAYERS: usize = 8;

/// Architecture of the actor-critic; it travels as JSON next to the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Policy observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Hidden sizes of the actor and the critic (default: 128, 128, 128; paper Table S9).
    pub hidden: Vec<usize>,
    /// Initial standard deviation of the actions (default: 1.0; 0.5 is common too).
    pub init_std: f64,
    /// Activation (default: ELU).
    pub activation: Activation,
    /// Factor on the actor's initial output layer (default: 1.0, libtorch's init as in
    /// rsl_rl; CleanRL uses 0.01). On the pendulum swing-up the random initial mean
    /// functions of gain 1 explore much better: with 0.01 the policy starts as pure white
    /// noise, which barely excites the pole, and one seed in three hung still for good.
    #[serde(default = "unit_gain")]
    pub actor_output_gain: f64,
}

fn unit_gain() -> f64 {
    1.0
}

impl PolicyConfig {
    /// The paper's architecture (128, 128, 128, ELU, initial std 1.0, default init) for these widths.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            hidden: vec![128, 128, 128],
            init_std: 1.0,
            activation: Activation::Elu,
            actor_output_gain: 1.0,
        }
    }

    /// The config as JSON.
    pub fn to_json(&self) -> String {
        // A struct of numbers and a unit enum always serializes.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// The config from JSON.
    pub fn from_json(json: &str) -> Result<Self, PolicyError> {
        Ok(serde_json::from_str(json)?)
    }
}

/// A sampled action with what PPO stores beside it.
#[derive(Debug)]
pub struct ActionSample {
    /// a ~ N(mu(o), sigma^2), unclipped. Shape: `[B, act_dim]`.
    pub actions: Tensor,
    /// log pi(a | o). Shape: `[B]`.
    pub log_prob: Tensor,
    /// V(o). Shape: `[B]`.
    pub value: Tensor,
}

/// What PPO needs of the current policy on stored samples.
#[derive(Debug)]
pub struct Evaluation {
    /// mu(o). Shape: `[B, act_dim]`.
    pub mean: Tensor,
    /// log pi(a | o). Shape: `[B]`.
    pub log_prob: Tensor,
    /// Entropy of pi(. | o). Shape: `[B]`.
    pub entropy: Tensor,
    /// V(o). Shape: `[B]`.
    pub value: Tensor,
}

/// Running mean and variance of the policy observations, as VarStore variables.
#[derive(Debug)]
struct ObsNormalizer {
    /// Shape: `[obs_dim]`.
    mean: Tensor,
    /// Shape: `[obs_dim]`.
    var: Tensor,
    /// Samples seen. Shape: `[1]` (f64 would be exact longer; f32 counts exactly to 2^24 and
    /// drifts harmlessly beyond).
    count: Tensor,
}

/// The Gaussian actor-critic.
#[derive(Debug)]
pub struct ActorCritic {
    config: PolicyConfig,
    actor: Mlp,
    critic: Mlp,
    /// Shape: `[act_dim]`.
    log_std: Tensor,
    normalizer: ObsNormalizer,
}

impl ActorCritic {
    /// The actor-critic of `config` with its variables under `path` (use `&vs.root()`).
    pub fn new(path: &nn::Path<'_>, config: &PolicyConfig) -> Self {
        let (o, a) = (config.obs_dim as i64, config.act_dim as i64);
        let actor = Mlp::new(&(path / "actor"), config.obs_dim, &config.hidden, config.act_dim, config.activation);
        let critic = Mlp::new(&(path / "critic"), config.obs_dim, &config.hidden, 1, config.activation);
        if config.actor_output_gain != 1.0 {
            actor.scale_output_layer(config.actor_output_gain);
        }
        let log_std = path.var("log_std", &[a], nn::Init::Const(config.init_std.max(1e-6).ln()));
        let norm = path / "obs_norm";
        let normalizer = ObsNormalizer {
            mean: norm.zeros_no_train("mean", &[o]),
            var: norm.ones_no_train("var", &[o]),
            count: norm.zeros_no_train("count", &[1]),
        };
        Self { config: config.clone(), actor, critic, log_std, normalizer }
    }

    /// The architecture.
    pub(crate) fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The device the variables live on; inputs go there.
    pub fn device(&self) -> Device {
        self.log_std.device()
    }

    /// (o - mean) / sqrt(var + 1e-8), clipped to +-10. Shape: `[B, obs_dim]`.
    pub(crate) fn normalize(&self, obs: &Tensor) -> Tensor {
        let n = &self.normalizer;
        ((obs - &n.mean) / (&n.var + 1e-8).sqrt()).clamp(-NORMALIZED_CLIP, NORMALIZED_CLIP)
    }

    /// Merges the statistics of `obs` into the running mean and variance (Chan et al.'s
    /// parallel update; no gradient):
    /// n' = n + m; mean' = mean + (mean_b - mean) m / n';
    /// var' = (var n + var_b m + (mean_b - mean)^2 n m / n') / n'.
    ///
    /// Shape: `obs`: `[B, obs_dim]` (or `[..., obs_dim]`).
    pub fn update_normalizer(&self, obs: &Tensor) {
        tch::no_grad(|| {
            let x = obs.reshape([-1, self.config.obs_dim as i64]).to_kind(Kind::Float);
            let m = x.size()[0] as f64;
            if m == 0.0 {
                return;
            }
            let n = &self.normalizer;
            let count = n.count.double_value(&[0]);
            let total = count + m;
            let batch_mean = x.mean_dim(0, false, Kind::Float);
            let batch_var = x.var_dim(0, false, false);
            let delta = &batch_mean - &n.mean;
            let new_mean = &n.mean + &delta * (m / total);
            let new_var = (&n.var * count + batch_var * m + delta.square() * (count * m / total)) / total;
            n.mean.shallow_clone().copy_(&new_mean);
            n.var.shallow_clone().copy_(&new_var);
            let _ = n.count.shallow_clone().fill_(total);
        });
    }

    /// Observations the normalizer has seen.
    pub fn normalizer_count(&self) -> f64 {
        self.normalizer.count.double_value(&[0])
    }

    /// mu(o). Shape: `[B, obs_dim]` -> `[B, act_dim]`.
    pub fn act_deterministic(&self, obs: &Tensor) -> Tensor {
        self.actor.forward(&self.normalize(obs))
    }

    /// V(o). Shape: `[B, obs_dim]` -> `[B]`.
    pub fn value(&self, obs: &Tensor) -> Tensor {
        self.critic.forward(&self.normalize(obs)).squeeze_dim(-1)
    }

    /// sigma = exp(log_std). Shape: `[act_dim]`.
    pub fn std(&self) -> Tensor {
        self.log_std.exp()
    }

    /// log sigma (the trainable variable itself). Shape: `[act_dim]`.
    pub fn log_std(&self) -> &Tensor {
        &self.log_std
    }

    /// Samples a ~ N(mu(o), sigma^2) with its log-probability and the value V(o).
    ///
    /// Shape: `obs`: `[B, obs_dim]`.
    pub fn act(&self, obs: &Tensor) -> ActionSample {
        let x = self.normalize(obs);
        let mean = self.actor.forward(&x);
        // a = mu + sigma * eps, eps ~ N(0, I)
        let actions = &mean + mean.randn_like() * self.std();
        let log_prob = self.log_prob_of(&mean, &actions);
        let value = self.critic.forward(&x).squeeze_dim(-1);
        ActionSample { actions, log_prob, value }
    }

    /// log pi(a|o), entropy of pi(.|o) and V(o) for stored samples (with gradients).
    ///
    /// Shapes: `obs`: `[B, obs_dim]`; `actions`: `[B, act_dim]`.
    pub fn evaluate(&self, obs: &Tensor, actions: &Tensor) -> Evaluation {
        let x = self.normalize(obs);
        let mean = self.actor.forward(&x);
        let log_prob = self.log_prob_of(&mean, actions);
        // H = sum_i (1/2 + ln(2 pi)/2 + log sigma_i), the same for every o.
        let entropy = (&self.log_std + (0.5 + HALF_LOG_TWO_PI)).sum(Kind::Float).expand([mean.size()[0]], false);
        let value = self.critic.forward(&x).squeeze_dim(-1);
        Evaluation { mean, log_prob, entropy, value }
    }

    /// log N(a; mu, sigma^2) = sum_i [ -(a_i - mu_i)^2 / (2 sigma_i^2) - log sigma_i - ln(2 pi)/2 ].
    /// Shapes: `[B, act_dim]` -> `[B]`.
    fn log_prob_of(&self, mean: &Tensor, actions: &Tensor) -> Tensor {
        let z = (actions - mean) / self.std();
        (z.square() * -0.5 - &self.log_std - HALF_LOG_TWO_PI).sum_dim_intlist(-1, false, Kind::Float)
    }
}

/// A policy for an actor: rebuilt from the learner's JSON config and safetensors bytes, run
/// without gradients on the CPU.
///
/// It calls `tch::set_num_threads(1)` when built: an actor steps its simulator on its own
/// threads, and the policy's batch is small enough that one intra-op thread is fastest.
#[derive(Debug)]
pub struct PolicyRunner {
    _vs: VarStore,
    policy: ActorCritic,
    deterministic: bool,
}

impl PolicyRunner {
    /// The policy described by `config_json` (a [`PolicyConfig`]) with the weights in
    /// `safetensors` (as [`crate::weights::to_safetensors`] writes them). `deterministic`:
    /// act with the mean mu(o) instead of sampling.
    pub fn new(config_json: &str, safetensors: &[u8], deterministic: bool) -> Result<Self, PolicyError> {
        tch::set_num_threads(1);
        let config = PolicyConfig::from_json(config_json)?;
        let widest = config.hidden.iter().copied().max().unwrap_or(0);
        for (what, got, limit) in [
            ("obs_dim", config.obs_dim, MAX_POLICY_WIDTH),
            ("act_dim", config.act_dim, MAX_POLICY_WIDTH),
            ("hidden width", widest, MAX_POLICY_WIDTH),
            ("hidden layer count", config.hidden.len(), MAX_POLICY_LAYERS),
        ] {
            if got > limit {
                return Err(PolicyError::TooLarge { what, got, limit });
            }
        }
        let mut vs = VarStore::new(Device::Cpu);
        let policy = ActorCritic::new(&vs.root(), &config);
        crate::weights::load_safetensors(&mut vs, safetensors).map_err(|e| PolicyError::Weights {
            obs_dim: config.obs_dim,
            act_dim: config.act_dim,
            hidden: config.hidden.clone(),
            message: e.to_string(),
        })?;
        for (name, t) in vs.variables() {
            let finite = t.isfinite().all().int64_value(&[]) == 1;
            if !finite {
                return Err(PolicyError::NonFinite { name });
            }
        }
        Ok(Self { _vs: vs, policy, deterministic })
    }

    /// The architecture.
    pub fn config(&self) -> &PolicyConfig {
        self.policy.config()
    }

    /// Actions for `envs` policy observations, unclipped (the robot clips to [-1, 1]).
    ///
    /// Shapes: `obs`: `[envs, obs_dim]` -> `[envs, act_dim]`.
    pub fn act(&self, obs: &[f32], envs: usize) -> Result<Vec<f32>, PolicyError> {
        let obs_dim = self.policy.config.obs_dim;
        if obs.len() != envs * obs_dim {
            return Err(PolicyError::ObservationShape { got: obs.len(), envs, obs_dim });
        }
        let actions = tch::no_grad(|| {
            let x = Tensor::from_slice(obs).view([envs as i64, obs_dim as i64]);
            if self.deterministic {
                self.policy.act_deterministic(&x)
            } else {
                self.policy.act(&x).actions
            }
        });
        Ok(Vec::<f32>::try_from(actions.reshape([-1]))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy(cfg: &PolicyConfig) -> (VarStore, ActorCritic) {
        tch::set_num_threads(1);
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let ac = ActorCritic::new(&vs.root(), cfg);
        (vs, ac)
    }

    #[test]
    fn shapes_log_prob_and_entropy_match_the_gaussian_formulas() {
        let cfg = PolicyConfig { init_std: 0.5, ..PolicyConfig::new(3, 2) };
        let (_vs, ac) = policy(&cfg);
        let obs = Tensor::randn([6, 3], (Kind::Float, Device::Cpu));
        let s = ac.act(&obs);
        assert_eq!((s.actions.size(), s.log_prob.size(), s.value.size()), (vec![6, 2], vec![6], vec![6]));
        let e = ac.evaluate(&obs, &s.actions);
        assert!((&e.log_prob - &s.log_prob).abs().max().double_value(&[]) < 1e-5);
        // At the mean: log p = 2 * (-ln 0.5 - ln(2 pi)/2).
        let at_mean = ac.evaluate(&obs, &ac.act_deterministic(&obs)).log_prob.double_value(&[0]);
        assert!((at_mean - 2.0 * (-(0.5f64.ln()) - HALF_LOG_TWO_PI)).abs() < 1e-5, "{at_mean}");
        // H = 2 * (1/2 + ln(2 pi)/2 + ln 0.5).
        let h = e.entropy.double_value(&[3]);
        assert!((h - 2.0 * (0.5 + HALF_LOG_TWO_PI + 0.5f64.ln())).abs() < 1e-5, "{h}");
        assert_eq!(ac.value(&obs).size(), [6]);
    }

    #[test]
    fn normalizer_tracks_mean_and_variance_over_batches() {
        let (vs, ac) = policy(&PolicyConfig::new(2, 1));
        let a = Tensor::from_slice(&[1.0f32, 10.0, 3.0, 10.0]).view([2, 2]);
        let b = Tensor::from_slice(&[5.0f32, 20.0]).view([1, 2]);
        ac.update_normalizer(&a);
        ac.update_normalizer(&b);
        // Column 0: 1, 3, 5 -> mean 3, population var 8/3; column 1: 10, 10, 20.
        let mean: Vec<f32> = Vec::try_from(&ac.normalizer.mean).unwrap();
        let var: Vec<f32> = Vec::try_from(&ac.normalizer.var).unwrap();
        assert!((mean[0] - 3.0).abs() < 1e-5 && (mean[1] - 40.0 / 3.0).abs() < 1e-4, "{mean:?}");
        assert!((var[0] - 8.0 / 3.0).abs() < 1e-4 && (var[1] - 200.0 / 9.0).abs() < 1e-3, "{var:?}");
        assert_eq!(ac.normalizer_count(), 3.0);
        assert_eq!(vs.trainable_variables().len(), 2 * 4 + 2 * 4 + 1, "normalizer is not trained");
        assert_eq!(vs.variables().len(), 2 * 4 + 2 * 4 + 1 + 3, "but it is in the VarStore");
    }

    #[test]
    fn config_json_round_trip_and_errors_name_the_problem() {
        let cfg = PolicyConfig::new(5, 1);
        assert_eq!(PolicyConfig::from_json(&cfg.to_json()).unwrap(), cfg);
        assert!(cfg.to_json().contains("\"elu\""));
        let err = PolicyRunner::new("{}", &[], true).unwrap_err().to_string();
        assert!(err.contains("obs_dim"), "{err}");
    }

    #[test]
    fn runner_from_published_bytes_acts_like_the_trained_policy() {
        let cfg = PolicyConfig::new(4, 2);
        let (vs, ac) = policy(&cfg);
        let obs: Vec<f32> = (0..12).map(|i| i as f32 * 0.3 - 1.0).collect();
        ac.update_normalizer(&(Tensor::from_slice(&obs).view([3, 4]) * 2.0));
        let bytes = crate::weights::to_safetensors(&vs).unwrap();
        let runner = PolicyRunner::new(&cfg.to_json(), &bytes, true).unwrap();
        let want: Vec<f32> =
            Vec::try_from(ac.act_deterministic(&Tensor::from_slice(&obs).view([3, 4])).reshape([-1])).unwrap();
        assert_eq!(runner.act(&obs, 3).unwrap(), want);
        let err = runner.act(&obs, 2).unwrap_err().to_string();
        assert!(err.contains("12") && err.contains("2 environments"), "{err}");
        let wrong = PolicyConfig::new(5, 2).to_json();
        let err = PolicyRunner::new(&wrong, &bytes, true).unwrap_err().to_string();
        assert!(err.contains("obs_dim 5"), "{err}");
    }

    /// Forged or corrupted policies are refused before they can act: a NaN or infinite
    /// weight, and architectures no robot runs (which would also exhaust memory).
    #[test]
    fn a_runner_refuses_non_finite_weights_and_oversized_architectures() {
        let cfg = PolicyConfig::new(4, 2);
        for bad in [f32::NAN, f32::INFINITY] {
            let (vs, _ac) = policy(&cfg);
            tch::no_grad(|| {
                let _ = vs.variables()["log_std"].shallow_clone().fill_(f64::from(bad));
            });
            let bytes = crate::weights::to_safetensors(&vs).unwrap();
            let err = PolicyRunner::new(&cfg.to_json(), &bytes, true).unwrap_err().to_string();
            assert!(err.contains("log_std") && err.contains("non-finite"), "{err}");
        }
        let (vs, _ac) = policy(&cfg);
        let bytes = crate::weights::to_safetensors(&vs).unwrap();
        for (huge, what) in [
            (PolicyConfig { hidden: vec![1 << 20], ..cfg.clone() }, "hidden width"),
            (PolicyConfig { hidden: vec![8; 9], ..cfg.clone() }, "hidden layer count"),
            (PolicyConfig { obs_dim: 1 << 30, ..cfg.clone() }, "obs_dim"),
        ] {
            let err = PolicyRunner::new(&huge.to_json(), &bytes, true).unwrap_err().to_string();
            assert!(err.contains(what) && err.contains("limit"), "{err}");
        }
    }
}
