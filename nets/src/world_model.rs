//! The Robotic World Model (Li, Krause, Hutter 2025, arXiv 2501.10100; Tables S7, S8).
//!
//! Data flow of one step, all per environment:
//!
//! ```text
//! o_t, a_t (raw units)
//!   -> normalize with fixed data statistics: (x - mean) / std
//!   -> GRU base (layers x hidden), hidden state h_t carried across steps
//!   -> three heads on the top layer's output, one hidden layer each (ReLU):
//!        observation: mu_{t+1} = o_t + delta (residual, normalized space),
//!                     log sigma softly bounded between learnable min and max (PETS)
//!        privileged:  contact logits (for `contact_indices`), regression for the rest
//!        termination: one logit
//!        ensemble (optional, RWM-U, arXiv 2504.16680): K - 1 more mean heads; the
//!                     spread of the K means is the epistemic uncertainty
//! ```
//!
//! The GRU weights are named and laid out as PyTorch's `nn.GRU` (`gru.weight_ih_l0`,
//! `gru.weight_hh_l0`, `gru.bias_ih_l0`, `gru.bias_hh_l0`, ...), so the same variables
//! drive the fused multi-step kernel ([`WorldModel::warm_up`]: one call over the whole
//! history) and the single step of imagination ([`WorldModel::step`]).
//!
//! Everything that defines the function travels in the VarStore: the normalizer
//! statistics and the log-std bounds are variables (the statistics non-trainable), so
//! `weights::to_safetensors` plus [`WorldModelConfig`] as JSON rebuild the model anywhere.

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

/// Architecture of the world model: the JSON that travels with its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldModelConfig {
    /// Dimension of the world-model state o_t.
    pub obs_dim: usize,
    /// Dimension of the action a_t.
    pub act_dim: usize,
    /// Dimension of the privileged vector c_t.
    pub priv_dim: usize,
    /// Indices into c_t that are binary contact flags (predicted as logits, trained with
    /// BCE); the other privileged elements are regression targets (default: none).
    #[serde(default)]
    pub contact_indices: Vec<usize>,
    /// GRU hidden units (default: 256, paper Table S8).
    #[serde(default = "defaults::gru_hidden")]
    pub gru_hidden: usize,
    /// GRU layers (default: 2).
    #[serde(default = "defaults::gru_layers")]
    pub gru_layers: usize,
    /// Hidden units of each head's single hidden layer (default: 128).
    #[serde(default = "defaults::head_hidden")]
    pub head_hidden: usize,
    /// Initial value of the learnable lower log-std bound, normalized space (default: -5).
    #[serde(default = "defaults::min_log_std_init")]
    pub min_log_std_init: f64,
    /// Initial value of the learnable upper log-std bound, normalized space (default: 0.5,
    /// sigma at most about 1.6 data standard deviations).
    #[serde(default = "defaults::max_log_std_init")]
    pub max_log_std_init: f64,
    /// Floor of the normalizer standard deviations, so that a constant element does not
    /// divide by zero (default: 1e-3 in the element's units).
    #[serde(default = "defaults::min_normalizer_std")]
    pub min_normalizer_std: f64,
    /// Observation mean heads K on the shared GRU (default: 1, plain RWM). With K > 1 the
    /// first head is the model's prediction and the variance of the K means is an
    /// estimate of epistemic uncertainty (RWM-U's bootstrap ensemble of heads).
    #[serde(default = "defaults::ensemble")]
    pub ensemble: usize,
    /// Keep the predicted mean within this many data standard deviations of the data mean,
    /// per element (default: none). A residual rollout has nothing else that keeps it
    /// inside the data once it leaves it (one remedy for long-horizon drift, docs/world-model-suite.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_bound_std: Option<f64>,
}

/// Most observation heads an ensemble may have (an architecture arrives over the network
/// with the weights; RWM-U uses 5).
pub(crate) const MAX_ENSEMBLE: usize = 32;

mod defaults {
    pub(crate) fn gru_hidden() -> usize {
        256
    }
    pub(crate) fn gru_layers() -> usize {
        2
    }
    pub(crate) fn head_hidden() -> usize {
        128
    }
    pub(crate) fn min_log_std_init() -> f64 {
        -5.0
    }
    pub(crate) fn max_log_std_init() -> f64 {
        0.5
    }
    pub(crate) fn min_normalizer_std() -> f64 {
        1e-3
    }
    pub(crate) fn ensemble() -> usize {
        1
    }
}

impl WorldModelConfig {
    /// The paper's architecture (GRU 2 x 256, heads 128) for the given dimensions.
    pub fn new(obs_dim: usize, act_dim: usize, priv_dim: usize, contact_indices: Vec<usize>) -> Self {
        Self {
            obs_dim,
            act_dim,
            priv_dim,
            contact_indices,
            gru_hidden: defaults::gru_hidden(),
            gru_layers: defaults::gru_layers(),
            head_hidden: defaults::head_hidden(),
            min_log_std_init: defaults::min_log_std_init(),
            max_log_std_init: defaults::max_log_std_init(),
            min_normalizer_std: defaults::min_normalizer_std(),
            ensemble: defaults::ensemble(),
            mean_bound_std: None,
        }
    }

    /// Checks dimensions and contact indices.
    pub(crate) fn validate(&self) -> Result<(), WorldModelError> {
        for (what, value) in [
            ("obs_dim", self.obs_dim),
            ("act_dim", self.act_dim),
            ("gru_hidden", self.gru_hidden),
            ("gru_layers", self.gru_layers),
            ("head_hidden", self.head_hidden),
            ("ensemble", self.ensemble),
        ] {
            if value == 0 {
                return Err(WorldModelError::Config(format!("{what} must be at least 1, got 0")));
            }
        }
        if self.ensemble > MAX_ENSEMBLE {
            return Err(WorldModelError::Config(format!(
                "ensemble {} exceeds {MAX_ENSEMBLE} heads (RWM-U uses 5)",
                self.ensemble
            )));
        }
        let mut seen = vec![false; self.priv_dim];
        for &i in &self.contact_indices {
            match seen.get_mut(i) {
                None => {
                    return Err(WorldModelError::Config(format!(
                        "contact index {i} is outside the privileged vector (priv_dim {})",
                        self.priv_dim
                    )))
                }
                Some(s) if *s => return Err(WorldModelError::Config(format!("contact index {i} is listed twice"))),
                Some(s) => *s = true,
            }
        }
        if self.max_log_std_init <= self.min_log_std_init {
            return Err(WorldModelError::Config(format!(
                "max_log_std_init {} must exceed min_log_std_init {}",
                self.max_log_std_init, self.min_log_std_init
            )));
        }
        if let Some(b) = self.mean_bound_std.filter(|b| !(b.is_finite() && *b > 0.0)) {
            return Err(WorldModelError::Config(format!(
                "mean_bound_std must be a positive number of standard deviations, got {b}"
            )));
        }
        if self.min_normalizer_std.is_nan() || self.min_normalizer_std <= 0.0 {
            return Err(WorldModelError::Config(format!(
                "min_normalizer_std must be positive, got {}",
                self.min_normalizer_std
            )));
        }
        Ok(())
    }

    /// Indices into c_t that are regression targets (all that are not contacts), in order.
    pub fn regression_indices(&self) -> Vec<usize> {
        (0..self.priv_dim).filter(|i| !self.contact_indices.contains(i)).collect()
    }

    /// The configuration as JSON (the `architecture_json` of a `Weights` message).
    pub fn to_json(&self) -> String {
        // A struct of numbers and a Vec<usize> always serializes.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Parses and validates a configuration.
    pub fn from_json(json: &str) -> Result<Self, WorldModelError> {
        let cfg: Self =
            serde_json::from_str(json).map_err(|e| WorldModelError::Config(format!("bad architecture JSON: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }
}

/// What can go wrong when building or feeding the world model.
#[derive(Debug, thiserror::Error)]
pub enum WorldModelError {
    /// The configuration is inconsistent.
    #[error("invalid world-model configuration: {0}")]
    Config(String),
    /// A normalizer statistic has the wrong length.
    #[error("normalizer `{what}` has {got} elements, expected {expected}")]
    StatisticLength {
        /// Which statistic.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// A normalizer statistic is NaN or infinite.
    #[error("normalizer `{what}` has a non-finite value at index {index}: {value}")]
    StatisticNotFinite {
        /// Which statistic.
        what: &'static str,
        /// Index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
}

/// The model's prediction for step t+1 of a batch of B environments.
#[derive(Debug)]
pub struct StepPrediction {
    /// Mean of o_{t+1}, raw units. Shape: `[B, obs]`.
    pub(crate) mean: Tensor,
    /// Standard deviation of o_{t+1}, raw units. Shape: `[B, obs]`.
    pub(crate) std: Tensor,
    /// Mean of o_{t+1}, normalized space (what the loss sees). Shape: `[B, obs]`.
    pub mean_normalized: Tensor,
    /// log sigma of o_{t+1}, normalized space, after the soft bounds. Shape: `[B, obs]`.
    pub log_std_normalized: Tensor,
    /// Contact logits, in `contact_indices` order. Shape: `[B, nc]`.
    pub contact_logits: Tensor,
    /// Regression privileged values (raw units), in `regression_indices` order. Shape: `[B, nr]`.
    pub priv_regression: Tensor,
    /// Termination logit at t+1. Shape: `[B]`.
    pub termination_logit: Tensor,
    /// Means of the ensemble's other heads, normalized space (empty for K = 1).
    /// Each of shape `[B, obs]`.
    pub member_means_normalized: Vec<Tensor>,
    /// Maps `cat(contacts, regression)` back to the privileged layout order. Shape: `[c]`.
    layout_order: Tensor,
}

impl StepPrediction {
    /// sigma in normalized space. Shape: `[B, obs]`.
    pub fn std_normalized(&self) -> Tensor {
        self.log_std_normalized.exp()
    }

    /// The privileged vector c_{t+1} in its layout order: contacts thresholded
    /// (sigmoid > 0.5, i.e. logit > 0) to 0/1, regression values as predicted.
    /// Shape: `[B, priv]`.
    pub fn privileged(&self) -> Tensor {
        let contacts = self.contact_logits.gt(0.0).to_kind(self.priv_regression.kind());
        Tensor::cat(&[contacts, self.priv_regression.shallow_clone()], 1).index_select(1, &self.layout_order)
    }

    /// Predicted probability that the episode terminates at t+1. Shape: `[B]`.
    pub fn termination_probability(&self) -> Tensor {
        self.termination_logit.sigmoid()
    }

    /// Epistemic uncertainty u: the variance of the K heads' means about their average,
    /// averaged over the observation (normalized space); `None` without an ensemble.
    /// Shape: `[B]`.
    pub fn epistemic(&self) -> Option<Tensor> {
        if self.member_means_normalized.is_empty() {
            return None;
        }
        let mut members = vec![self.mean_normalized.shallow_clone()];
        members.extend(self.member_means_normalized.iter().map(Tensor::shallow_clone));
        let stacked = Tensor::stack(&members, 0);
        Some(stacked.var_dim(0, false, false).mean_dim(1, false, Kind::Float))
    }
}

/// One head: Linear -> ReLU -> Linear.
#[derive(Debug)]
struct Head {
    hidden: nn::Linear,
    out: nn::Linear,
}

impl Head {
    fn new(path: nn::Path<'_>, input: i64, hidden: i64, output: i64) -> Self {
        Self {
            hidden: nn::linear(&path / "hidden", input, hidden, Default::default()),
            out: nn::linear(&path / "out", hidden, output, Default::default()),
        }
    }

    /// Shape: `x`: `[B, in]` -> `[B, out]`.
    fn forward(&self, x: &Tensor) -> Tensor {
        self.out.forward(&self.hidden.forward(x).relu())
    }
}

/// RWM: GRU base, Gaussian observation head, privileged and termination heads.
#[derive(Debug)]
pub struct WorldModel {
    cfg: WorldModelConfig,
    device: Device,
    /// Per layer: w_ih `[3H, in]`, w_hh `[3H, H]`, b_ih `[3H]`, b_hh `[3H]` (PyTorch order).
    gru: Vec<Tensor>,
    obs_head: Head,
    /// The ensemble's other mean heads (K - 1 of them). Each outputs a delta `[B, obs]`.
    member_heads: Vec<Head>,
    priv_head: Head,
    termination_head: Head,
    /// Learnable lower bound of log sigma (normalized). Shape: `[obs]`.
    min_log_std: Tensor,
    /// log(max - min) of the log-sigma bounds, so that max > min always. Shape: `[obs]`.
    log_std_range: Tensor,
    /// Normalizer statistics (non-trainable variables). Shapes: `[obs]`, `[obs]`, `[act]`, `[act]`.
    obs_mean: Tensor,
    obs_std: Tensor,
    act_mean: Tensor,
    act_std: Tensor,
    /// See [`StepPrediction`]. Shape: `[c]`, i64.
    layout_order: Tensor,
}

impl WorldModel {
    /// Creates the variables under `vs` (the VarStore's root or a sub-path).
    pub fn new(vs: &nn::Path<'_>, cfg: &WorldModelConfig) -> Result<Self, WorldModelError> {
        cfg.validate()?;
        let (o, a, h) = (cfg.obs_dim as i64, cfg.act_dim as i64, cfg.gru_hidden as i64);
        let nc = cfg.contact_indices.len();

        // PyTorch's nn.GRU initialization: every weight and bias ~ U(-1/sqrt(H), 1/sqrt(H)).
        let bound = 1.0 / (h as f64).sqrt();
        let init = nn::Init::Uniform { lo: -bound, up: bound };
        let gru_path = vs / "gru";
        let mut gru = Vec::with_capacity(4 * cfg.gru_layers);
        for layer in 0..cfg.gru_layers {
            let input = if layer == 0 { o + a } else { h };
            gru.push(gru_path.var(&format!("weight_ih_l{layer}"), &[3 * h, input], init));
            gru.push(gru_path.var(&format!("weight_hh_l{layer}"), &[3 * h, h], init));
            gru.push(gru_path.var(&format!("bias_ih_l{layer}"), &[3 * h], init));
            gru.push(gru_path.var(&format!("bias_hh_l{layer}"), &[3 * h], init));
        }

        let hh = cfg.head_hidden as i64;
        let obs_head = Head::new(vs / "obs_head", h, hh, 2 * o);
        let member_heads = (1..cfg.ensemble).map(|k| Head::new(vs / format!("member_head_{k}"), h, hh, o)).collect();
        let priv_head = Head::new(vs / "priv_head", h, hh, cfg.priv_dim as i64);
        let termination_head = Head::new(vs / "termination_head", h, hh, 1);

        let min_log_std = vs.var("min_log_std", &[o], nn::Init::Const(cfg.min_log_std_init));
        let range = (cfg.max_log_std_init - cfg.min_log_std_init).ln();
        let log_std_range = vs.var("log_std_range", &[o], nn::Init::Const(range));

        let obs_mean = vs.zeros_no_train("obs_mean", &[o]);
        let obs_std = vs.ones_no_train("obs_std", &[o]);
        let act_mean = vs.zeros_no_train("act_mean", &[a]);
        let act_std = vs.ones_no_train("act_std", &[a]);

        // Position of each layout element in cat(contacts, regression).
        let mut order = vec![0i64; cfg.priv_dim];
        for (k, &i) in cfg.contact_indices.iter().enumerate() {
            order[i] = k as i64;
        }
        for (k, i) in cfg.regression_indices().into_iter().enumerate() {
            order[i] = (nc + k) as i64;
        }
        let layout_order = Tensor::from_slice(&order).to_device(vs.device());

        Ok(Self {
            cfg: cfg.clone(),
            device: vs.device(),
            gru,
            obs_head,
            member_heads,
            priv_head,
            termination_head,
            min_log_std,
            log_std_range,
            obs_mean,
            obs_std,
            act_mean,
            act_std,
            layout_order,
        })
    }

    /// The architecture.
    pub fn config(&self) -> &WorldModelConfig {
        &self.cfg
    }

    /// The device of the variables.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Sets the normalizer statistics from data (raw units); standard deviations are
    /// floored at `min_normalizer_std`.
    pub fn set_normalization(
        &self,
        obs_mean: &[f32],
        obs_std: &[f32],
        act_mean: &[f32],
        act_std: &[f32],
    ) -> Result<(), WorldModelError> {
        let floor = self.cfg.min_normalizer_std as f32;
        let checks: [(&'static str, &[f32], usize, &Tensor, bool); 4] = [
            ("obs_mean", obs_mean, self.cfg.obs_dim, &self.obs_mean, false),
            ("obs_std", obs_std, self.cfg.obs_dim, &self.obs_std, true),
            ("act_mean", act_mean, self.cfg.act_dim, &self.act_mean, false),
            ("act_std", act_std, self.cfg.act_dim, &self.act_std, true),
        ];
        for (what, values, expected, _, _) in &checks {
            if values.len() != *expected {
                return Err(WorldModelError::StatisticLength { what, expected: *expected, got: values.len() });
            }
            if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(WorldModelError::StatisticNotFinite { what, index, value });
            }
        }
        tch::no_grad(|| {
            for (_, values, _, var, is_std) in checks {
                let values: Vec<f32> =
                    if is_std { values.iter().map(|v| v.max(floor)).collect() } else { values.to_vec() };
                var.shallow_clone().copy_(&Tensor::from_slice(&values).to_device(self.device));
            }
        });
        Ok(())
    }

    /// (o - mean) / std. Shape: `[..., obs]`.
    pub fn normalize_obs(&self, obs: &Tensor) -> Tensor {
        (obs - &self.obs_mean) / &self.obs_std
    }

    /// o_n * std + mean. Shape: `[..., obs]`.
    pub fn denormalize_obs(&self, obs_normalized: &Tensor) -> Tensor {
        obs_normalized * &self.obs_std + &self.obs_mean
    }

    /// (a - mean) / std. Shape: `[..., act]`.
    pub fn normalize_act(&self, act: &Tensor) -> Tensor {
        (act - &self.act_mean) / &self.act_std
    }

    /// The learnable log-sigma bounds (normalized space), for the loss's bound
    /// regularizer. Shapes: `[obs]`, `[obs]`.
    pub fn log_std_bounds(&self) -> (Tensor, Tensor) {
        let max = &self.min_log_std + self.log_std_range.exp();
        (self.min_log_std.shallow_clone(), max)
    }

    /// A zero hidden state. Shape: `[layers, B, hidden]`.
    pub fn init_hidden(&self, batch: i64) -> Tensor {
        Tensor::zeros([self.cfg.gru_layers as i64, batch, self.cfg.gru_hidden as i64], (Kind::Float, self.device))
    }

    /// One step from raw o_t, a_t: the prediction for t+1 and the new hidden state.
    ///
    /// Shapes: `obs` `[B, obs]`, `act` `[B, act]`, `hidden` `[layers, B, hidden]`.
    pub fn step(&self, obs: &Tensor, act: &Tensor, hidden: &Tensor) -> (StepPrediction, Tensor) {
        self.step_normalized(&self.normalize_obs(obs), &self.normalize_act(act), hidden)
    }

    /// [`Self::step`] on normalized inputs (what training feeds back).
    pub fn step_normalized(&self, obs_n: &Tensor, act_n: &Tensor, hidden: &Tensor) -> (StepPrediction, Tensor) {
        let x = Tensor::cat(&[obs_n, act_n], 1);
        // One GRUCell per layer: cheaper per step than the sequence kernel with length 1
        // (see the `gru_cell_matches_sequence_kernel` test and the throughput bench).
        let mut input = x;
        let mut layers = Vec::with_capacity(self.cfg.gru_layers);
        for (layer, w) in self.gru.chunks_exact(4).enumerate() {
            let h = hidden.get(layer as i64);
            let h_new = input.gru_cell(&h, &w[0], &w[1], Some(&w[2]), Some(&w[3]));
            input = h_new.shallow_clone();
            layers.push(h_new);
        }
        let new_hidden = Tensor::stack(&layers, 0);
        (self.predict(&input, obs_n), new_hidden)
    }

    /// Inner autoregression over a ground-truth history (raw units): carries the hidden
    /// state from zero over all M steps and returns the prediction made at the last one
    /// (for o_M) with the hidden state after it.
    ///
    /// Shapes: `obs` `[B, M, obs]`, `act` `[B, M, act]` -> hidden `[layers, B, hidden]`.
    pub fn warm_up(&self, obs: &Tensor, act: &Tensor) -> (StepPrediction, Tensor) {
        self.warm_up_normalized(&self.normalize_obs(obs), &self.normalize_act(act))
    }

    /// [`Self::warm_up`] on normalized inputs. Uses the fused multi-step GRU kernel over the
    /// whole history, which computes the same recurrence as M calls of [`Self::step`].
    pub fn warm_up_normalized(&self, obs_n: &Tensor, act_n: &Tensor) -> (StepPrediction, Tensor) {
        let batch = obs_n.size()[0];
        let x = Tensor::cat(&[obs_n, act_n], 2);
        let (_, hidden) =
            x.gru(&self.init_hidden(batch), &self.gru, true, self.cfg.gru_layers as i64, 0.0, false, false, true);
        let top = hidden.get(self.cfg.gru_layers as i64 - 1);
        let last_obs = obs_n.select(1, -1);
        (self.predict(&top, &last_obs), hidden)
    }

    /// A draw of o_{t+1} in raw units: the mean when `deterministic`, else
    /// mu + sigma * eps with eps ~ N(0, I) (reparameterized: gradients flow). Shape: `[B, obs]`.
    pub fn sample(&self, pred: &StepPrediction, deterministic: bool) -> Tensor {
        if deterministic {
            pred.mean.shallow_clone()
        } else {
            &pred.mean + &pred.std * pred.mean.randn_like()
        }
    }

    /// [`Self::sample`] in normalized space: o'_n = mu_n + sigma_n * eps. Shape: `[B, obs]`.
    pub fn sample_normalized(&self, pred: &StepPrediction, deterministic: bool) -> Tensor {
        if deterministic {
            pred.mean_normalized.shallow_clone()
        } else {
            &pred.mean_normalized + pred.std_normalized() * pred.mean_normalized.randn_like()
        }
    }

    /// The heads on the GRU's top-layer output.
    ///
    /// Shapes: `features` `[B, hidden]`, `obs_n` (normalized o_t) `[B, obs]`.
    fn predict(&self, features: &Tensor, obs_n: &Tensor) -> StepPrediction {
        let nc = self.cfg.contact_indices.len() as i64;
        let nr = self.cfg.priv_dim as i64 - nc;

        let out = self.obs_head.forward(features);
        let parts = out.chunk(2, 1);
        let (delta, raw_log_std) = (&parts[0], &parts[1]);
        // mu_{t+1} = o_t + delta (residual, normalized space)
        let mean_normalized = obs_n + delta;
        let mean_normalized = match self.cfg.mean_bound_std {
            Some(b) => mean_normalized.clamp(-b, b),
            None => mean_normalized,
        };
        // PETS soft bounds: l = max - softplus(max - x); l = min + softplus(l - min)
        let (min, max) = self.log_std_bounds();
        let log_std = &max - (&max - raw_log_std).softplus();
        let log_std_normalized = &min + (log_std - &min).softplus();

        let mean = self.denormalize_obs(&mean_normalized);
        let std = log_std_normalized.exp() * &self.obs_std;

        let privileged = self.priv_head.forward(features);
        let contact_logits = privileged.narrow(1, 0, nc);
        let priv_regression = privileged.narrow(1, nc, nr);
        let termination_logit = self.termination_head.forward(features).squeeze_dim(1);
        let member_means_normalized = self.member_heads.iter().map(|head| obs_n + head.forward(features)).collect();

        StepPrediction {
            mean,
            std,
            mean_normalized,
            log_std_normalized,
            contact_logits,
            priv_regression,
            termination_logit,
            member_means_normalized,
            layout_order: self.layout_order.shallow_clone(),
        }
    }

    /// One step with the fused sequence kernel at length 1 (the alternative to GRUCell
    /// that `step_normalized` was measured against).
    #[doc(hidden)]
    pub fn step_sequence_kernel(&self, obs_n: &Tensor, act_n: &Tensor, hidden: &Tensor) -> (StepPrediction, Tensor) {
        let x = Tensor::cat(&[obs_n, act_n], 1).unsqueeze(1);
        let (_, new_hidden) = x.gru(hidden, &self.gru, true, self.cfg.gru_layers as i64, 0.0, false, false, true);
        let top = new_hidden.get(self.cfg.gru_layers as i64 - 1);
        (self.predict(&top, obs_n), new_hidden)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::weights::{load_safetensors, to_safetensors};
    use std::time::Instant;

    fn tiny() -> WorldModelConfig {
        WorldModelConfig { gru_hidden: 16, gru_layers: 2, head_hidden: 8, ..WorldModelConfig::new(3, 2, 4, vec![2, 0]) }
    }

    #[test]
    fn shapes_and_privileged_layout() {
        let vs = nn::VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &tiny()).unwrap();
        let (obs, act) =
            (Tensor::randn([5, 3], (Kind::Float, Device::Cpu)), Tensor::randn([5, 2], (Kind::Float, Device::Cpu)));
        let (pred, h) = model.step(&obs, &act, &model.init_hidden(5));
        assert_eq!(h.size(), vec![2, 5, 16]);
        assert_eq!(pred.mean.size(), vec![5, 3]);
        assert_eq!(pred.std.size(), vec![5, 3]);
        assert_eq!(pred.contact_logits.size(), vec![5, 2]);
        assert_eq!(pred.priv_regression.size(), vec![5, 2]);
        assert_eq!(pred.termination_logit.size(), vec![5]);
        let c = pred.privileged();
        assert_eq!(c.size(), vec![5, 4]);
        // Layout: index 2 <- contact 0, index 0 <- contact 1, indices 1, 3 <- regression 0, 1.
        let expect_2 = pred.contact_logits.select(1, 0).gt(0.0).to_kind(Kind::Float);
        assert!(c.select(1, 2).allclose(&expect_2, 0.0, 0.0, false));
        assert!(c.select(1, 3).allclose(&pred.priv_regression.select(1, 1), 0.0, 0.0, false));
        let s = model.sample(&pred, false);
        assert_eq!(s.size(), vec![5, 3]);
        assert!(model.sample(&pred, true).allclose(&pred.mean, 0.0, 0.0, false));
    }

    #[test]
    fn mean_is_residual_and_log_std_stays_within_bounds() {
        let vs = nn::VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &tiny()).unwrap();
        model.set_normalization(&[1.0, 2.0, 3.0], &[2.0, 0.0, 1.0], &[0.0, 0.0], &[1.0, 1.0]).unwrap();
        let obs = Tensor::from_slice(&[1.0f32, 2.0, 3.0]).reshape([1, 3]) * 100.0;
        let act = Tensor::zeros([1, 2], (Kind::Float, Device::Cpu));
        let (pred, _) = model.step(&obs, &act, &model.init_hidden(1));
        let (min, max) = model.log_std_bounds();
        let l = pred.log_std_normalized.squeeze_dim(0);
        assert!(bool::try_from(l.ge_tensor(&(&min - 1e-6)).all()).unwrap());
        assert!(bool::try_from(l.le_tensor(&(&max + 0.7)).all()).unwrap(), "soft upper bound");
        // Raw mean = denormalize(normalize(o) + delta): close to o for small delta.
        let rel = ((&pred.mean - &obs).abs() / obs.abs()).max().double_value(&[]);
        assert!(rel < 0.1, "relative deviation {rel}");
        // The std floor protects a zero-variance element.
        assert!(model.obs_std.double_value(&[1]) >= 1e-3);
        assert!(model.set_normalization(&[0.0], &[1.0], &[0.0, 0.0], &[1.0, 1.0]).is_err());
        assert!(model.set_normalization(&[0.0, f32::NAN, 0.0], &[1.0; 3], &[0.0, 0.0], &[1.0, 1.0]).is_err());
    }

    #[test]
    fn a_mean_bound_keeps_a_far_state_within_its_standard_deviations() {
        let vs = nn::VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &WorldModelConfig { mean_bound_std: Some(3.0), ..tiny() }).unwrap();
        // 50 standard deviations out: a residual mean stays out there unless bounded.
        let obs_n = Tensor::full([2, 3], 50.0, (Kind::Float, Device::Cpu));
        let act = Tensor::zeros([2, 2], (Kind::Float, Device::Cpu));
        let (pred, _) = model.step_normalized(&obs_n, &act, &model.init_hidden(2));
        assert!(pred.mean_normalized.abs().max().double_value(&[]) <= 3.0 + 1e-6);
        assert!(
            !WorldModelConfig::new(3, 2, 0, vec![]).to_json().contains("mean_bound_std"),
            "unbounded models keep their JSON"
        );
        assert!(WorldModelConfig { mean_bound_std: Some(0.0), ..tiny() }.validate().is_err());
    }

    #[test]
    fn warm_up_equals_step_by_step_recurrence() {
        let vs = nn::VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &tiny()).unwrap();
        let obs = Tensor::randn([4, 6, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([4, 6, 2], (Kind::Float, Device::Cpu));
        let (fused, h_fused) = model.warm_up(&obs, &act);
        let mut h = model.init_hidden(4);
        let mut last = None;
        for t in 0..6 {
            let (p, h_new) = model.step(&obs.select(1, t), &act.select(1, t), &h);
            h = h_new;
            last = Some(p);
        }
        let last = last.unwrap();
        assert!(h_fused.allclose(&h, 1e-5, 1e-5, false));
        assert!(fused.mean.allclose(&last.mean, 1e-5, 1e-5, false));
        assert!(fused.termination_logit.allclose(&last.termination_logit, 1e-5, 1e-5, false));
    }

    #[test]
    fn gru_cell_matches_sequence_kernel_and_is_timed() {
        tch::set_num_threads(1);
        let cfg = WorldModelConfig { gru_hidden: 64, head_hidden: 32, ..WorldModelConfig::new(8, 4, 2, vec![0]) };
        let vs = nn::VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &cfg).unwrap();
        let obs = Tensor::randn([256, 8], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([256, 4], (Kind::Float, Device::Cpu));
        let h0 = Tensor::randn([2, 256, 64], (Kind::Float, Device::Cpu));
        let (a, ha) = model.step_normalized(&obs, &act, &h0);
        let (b, hb) = model.step_sequence_kernel(&obs, &act, &h0);
        assert!(ha.allclose(&hb, 1e-5, 1e-5, false));
        assert!(a.mean.allclose(&b.mean, 1e-5, 1e-5, false));
        let time = |f: &dyn Fn()| {
            let start = Instant::now();
            for _ in 0..50 {
                f();
            }
            start.elapsed().as_secs_f64() / 50.0 * 1e6
        };
        tch::no_grad(|| {
            let cell = time(&|| drop(model.step_normalized(&obs, &act, &h0)));
            let seq = time(&|| drop(model.step_sequence_kernel(&obs, &act, &h0)));
            eprintln!("world-model step, B 256, GRU 2x64, 1 thread: GRUCell {cell:.0} us, sequence kernel {seq:.0} us");
        });
    }

    #[test]
    fn weights_and_config_rebuild_the_same_function() {
        let cfg = tiny();
        let vs = nn::VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &cfg).unwrap();
        model.set_normalization(&[1.0, 2.0, 3.0], &[2.0, 1.0, 1.0], &[0.5, 0.0], &[1.0, 3.0]).unwrap();
        let bytes = to_safetensors(&vs).unwrap();
        let cfg2 = WorldModelConfig::from_json(&cfg.to_json()).unwrap();
        assert_eq!(cfg2, cfg);
        let mut vs2 = nn::VarStore::new(Device::Cpu);
        let model2 = WorldModel::new(&vs2.root(), &cfg2).unwrap();
        load_safetensors(&mut vs2, &bytes).unwrap();
        let obs = Tensor::randn([3, 4, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([3, 4, 2], (Kind::Float, Device::Cpu));
        let (p1, _) = model.warm_up(&obs, &act);
        let (p2, _) = model2.warm_up(&obs, &act);
        assert!(p1.mean.allclose(&p2.mean, 0.0, 0.0, false));
        assert!(p1.std.allclose(&p2.std, 0.0, 0.0, false));
    }

    /// The ensemble's disagreement is the variance of the K means (about their average,
    /// averaged over dimensions), checked by hand; a plain model has none, and an older
    /// architecture JSON without the field reads as K = 1.
    #[test]
    fn ensemble_disagreement_is_the_variance_of_the_member_means() {
        let cfg = WorldModelConfig { ensemble: 3, ..tiny() };
        let vs = nn::VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &cfg).unwrap();
        let obs = Tensor::randn([5, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([5, 2], (Kind::Float, Device::Cpu));
        let (pred, _) = model.step(&obs, &act, &model.init_hidden(5));
        assert_eq!(pred.member_means_normalized.len(), 2);
        let u = pred.epistemic().unwrap();
        assert_eq!(u.size(), vec![5]);
        let means = [&pred.mean_normalized, &pred.member_means_normalized[0], &pred.member_means_normalized[1]];
        let average = (means[0] + means[1] + means[2]) / 3.0;
        let by_hand = means.iter().map(|m| (*m - &average).square()).fold(average.zeros_like(), |acc, x| acc + x) / 3.0;
        assert!(u.allclose(&by_hand.mean_dim(1, false, Kind::Float), 1e-6, 1e-6, false));
        assert!(u.min().double_value(&[]) > 0.0, "independently initialized heads disagree");

        let vs1 = nn::VarStore::new(Device::Cpu);
        let plain = WorldModel::new(&vs1.root(), &tiny()).unwrap();
        let (pred1, _) = plain.step(&obs, &act, &plain.init_hidden(5));
        assert!(pred1.epistemic().is_none());
        let old = WorldModelConfig::from_json(r#"{"obs_dim":4,"act_dim":1,"priv_dim":1}"#).unwrap();
        assert_eq!(old.ensemble, 1);
        assert!(WorldModelConfig { ensemble: 0, ..tiny() }.validate().is_err());
        assert!(WorldModelConfig { ensemble: MAX_ENSEMBLE + 1, ..tiny() }.validate().is_err());
    }

    #[test]
    fn bad_configurations_are_refused() {
        assert!(WorldModelConfig::new(3, 1, 2, vec![2]).validate().is_err());
        assert!(WorldModelConfig::new(3, 1, 2, vec![1, 1]).validate().is_err());
        assert!(WorldModelConfig::new(0, 1, 2, vec![]).validate().is_err());
        let parsed = WorldModelConfig::from_json(r#"{"obs_dim":4,"act_dim":1,"priv_dim":1}"#).unwrap();
        assert_eq!(parsed.gru_hidden, 256);
        assert_eq!(parsed.gru_layers, 2);
        assert_eq!(parsed.contact_indices, Vec::<usize>::new());
    }
}
