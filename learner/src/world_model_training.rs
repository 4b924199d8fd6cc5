//! Dual-autoregressive training of the Robotic World Model (Li, Krause, Hutter 2025,
//! arXiv 2501.10100, eq. 1 and 2, Table S10).
//!
//! A training sample is a window of M + N observations o_0 .. o_{M+N-1} of one
//! trajectory, i.e. L = M + N - 1 consecutive transitions (o_j, a_j, o_{j+1}, c_{j+1},
//! d_{j+1}) from the replay buffer ([`crate::replay::Windows`]). One training step:
//!
//! 1. Inner autoregression: the GRU runs over the M ground-truth history steps
//!    (o_j, a_j), j = 0 .. M-1, carrying its hidden state; its last output predicts o_M.
//! 2. Outer autoregression: for k = 1 .. N the model predicts o_{M+k-1} (mean, sigma),
//!    c_{M+k-1} and the termination, then draws o' = mu + sigma * eps
//!    (reparameterized: gradients flow through the draw) and feeds o' with the true
//!    action a_{M+k-1} back in to predict the next step.
//! 3. L = (1/N) sum_k alpha^k [L_o + L_c + L_term] + bound regularizer, one AdamW step.
//!
//! Teacher forcing (RWM-TF) is N = 1. The observation loss L_o is the Gaussian negative
//! log-likelihood in normalized space by default: the release's squared error of the
//! sampled prediction (kept as [`ObsLoss::SampledMse`]) drives sigma to its lower bound,
//! since any noise only adds error, so sigma says nothing about uncertainty; the NLL
//! keeps sigma calibrated, and every step reports the calibration (fraction of true
//! values within mu +- sigma and mu +- 2 sigma: 0.68 / 0.95 when calibrated).
//!
//! The trainer is a pure core: windows in, statistics out; the learner process samples
//! the windows and publishes [`WorldModelTrainer::weights_bytes`] with
//! [`WorldModelTrainer::config_json`].

pub mod adamw;

use std::path::Path;
use std::time::Instant;

use anyhow::Context as _;
use rwm_nets::weights::{load_safetensors, safetensors_to_tensors, tensors_to_safetensors, to_safetensors};
use rwm_nets::world_model::{StepPrediction, WorldModel, WorldModelConfig};
use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::{Device, Kind, Reduction, Tensor};

use crate::replay::{ReplayBuffer, Windows};
use adamw::AdamW;

/// ln(2 pi) / 2, the constant of the Gaussian NLL (kept so the loss is a true NLL).
const HALF_LN_TWO_PI: f64 = 0.918_938_533_204_672_8;

/// The observation loss L_o.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ObsLoss {
    /// sum_d [ (o - mu)^2 / (2 sigma^2) + log sigma + ln(2 pi)/2 ], normalized space.
    GaussianNll,
    /// sum_d (o' - o)^2 of the reparameterized draw o' (the release's loss; sigma collapses).
    SampledMse,
}

/// What the forecast feeds back into the GRU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Feedback {
    /// The draw o' = mu + sigma * eps (training, and [`WorldModelTrainer::evaluate`]).
    Sample,
    /// The mean mu (a deterministic rollout).
    Mean,
}

/// Settings of world-model training. Defaults are the demo cluster's, sized for the swing-up
/// on 2 CPU cores; the paper's values (Table S10) are in each field's doc.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// History horizon M (default: 16; paper: 32).
    pub history: usize,
    /// Forecast horizon N (default: 8; 1 is teacher forcing).
    pub forecast: usize,
    /// Discount alpha of the forecast steps (default: 1.0).
    pub alpha: f64,
    /// Learning rate (default: 1e-3; paper: 1e-4).
    pub lr: f64,
    /// Decoupled weight decay of AdamW (default: 1e-5).
    pub weight_decay: f64,
    /// Windows per training step (default: 64; paper: 1024).
    pub batch: usize,
    /// Observation loss (default: Gaussian NLL).
    pub loss: ObsLoss,
    /// Weight of the PETS bound regularizer 0.01 * sum(max - min) that keeps the
    /// learnable log-sigma bounds tight (default: 0.01).
    pub log_std_bound_weight: f64,
    /// Clip the global gradient norm to this value (default: none, as in the paper;
    /// written 0 in configuration files).
    #[serde(with = "zero_is_none")]
    pub max_grad_norm: Option<f64>,
    /// What training feeds back over the N forecast steps (default: `sample`, the
    /// reparameterized draw of eq. 2; `mean` trains the deterministic rollout that
    /// imagination with `deterministic_model` and the evaluation suite run).
    pub feedback: Feedback,
    /// Weigh the termination head's terminal windows by n_neg / n_pos of each batch (at
    /// most [`MAX_TERMINATION_WEIGHT`]), so that rare terminations count as much as the rest
    /// together (default: false, the paper's unweighted BCE). On data with few falls an
    /// unweighted head learns to predict that nothing ever ends, and a policy trained in the
    /// model then never learns what a fall costs (RWM-U, offline).
    pub balanced_termination: bool,
}

/// The largest weight [`TrainConfig::balanced_termination`] gives a terminal window.
pub const MAX_TERMINATION_WEIGHT: f64 = 1000.0;

/// L_term: BCE of the termination logits `[B]` against d `[B]` (0 or 1), averaged over the
/// batch; `balanced`: each terminal window weighs n_neg / n_pos of this batch, in [1,
/// [`MAX_TERMINATION_WEIGHT`]].
pub fn termination_loss(logits: &Tensor, targets: &Tensor, balanced: bool) -> Tensor {
    let pos_weight = balanced.then(|| {
        let positives = targets.sum(Kind::Float);
        let negatives = (targets.ones_like() - targets).sum(Kind::Float);
        (negatives / positives.clamp_min(1.0)).clamp(1.0, MAX_TERMINATION_WEIGHT).detach()
    });
    logits.binary_cross_entropy_with_logits::<&Tensor>(targets, None, pos_weight.as_ref(), Reduction::Mean)
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            history: 16,
            forecast: 8,
            alpha: 1.0,
            lr: 1e-3,
            weight_decay: 1e-5,
            batch: 64,
            loss: ObsLoss::GaussianNll,
            log_std_bound_weight: 0.01,
            max_grad_norm: None,
            feedback: Feedback::Sample,
            balanced_termination: false,
        }
    }
}

/// `Option<f64>` as a number that is 0 for `None`, so that configuration files show the
/// setting (TOML has no null).
mod zero_is_none {
    use serde::{Deserialize, Deserializer, Serializer};

    pub(super) fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_f64(v.unwrap_or(0.0))
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        let v = Option::<f64>::deserialize(d)?;
        Ok(v.filter(|&x| x > 0.0))
    }
}

impl TrainConfig {
    /// Transitions per training window: L = M + N - 1 (M + N observations).
    pub fn window_len(&self) -> usize {
        self.history + self.forecast - 1
    }

    /// Checks the horizons.
    pub(crate) fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.history >= 1, "history M must be at least 1, got {}", self.history);
        anyhow::ensure!(
            self.forecast >= 1,
            "forecast N must be at least 1 (1 is teacher forcing), got {}",
            self.forecast
        );
        anyhow::ensure!(self.batch >= 1, "batch must be at least 1");
        anyhow::ensure!(self.lr > 0.0, "learning rate must be positive, got {}", self.lr);
        Ok(())
    }
}

/// What one training (or evaluation) step measured.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TrainStats {
    /// L, the total loss.
    pub loss: f64,
    /// (1/N) sum_k alpha^k L_o.
    pub(crate) obs_loss: f64,
    /// Contact BCE part of L_c.
    pub(crate) contact_loss: f64,
    /// Regression (squared error, raw units) part of L_c.
    pub(crate) regression_loss: f64,
    /// Termination BCE.
    pub(crate) termination_loss: f64,
    /// The log-sigma bound regularizer.
    pub(crate) bound_loss: f64,
    /// Relative autoregressive error, averaged over the N forecast steps (paper Sec. 4):
    /// e_k = sum |o' - o| / sum |o| in normalized space, sums over the batch and the dims.
    pub relative_error: f64,
    /// e_k per forecast step k = 1 .. N.
    pub(crate) relative_error_per_step: Vec<f64>,
    /// Fraction of true values within mu +- sigma (0.68 when calibrated).
    pub(crate) coverage_1sigma: f64,
    /// Fraction of true values within mu +- 2 sigma (0.95 when calibrated).
    pub(crate) coverage_2sigma: f64,
    /// Mean predicted sigma, normalized space.
    pub(crate) mean_std: f64,
    /// How the ensemble's disagreement tracks the error (`None` without an ensemble).
    pub epistemic: Option<EpistemicCalibration>,
    /// Windows in the step.
    pub(crate) windows: usize,
    /// Wall-clock seconds of the step.
    pub(crate) seconds: f64,
    /// windows / seconds.
    pub(crate) windows_per_s: f64,
}

/// Counters a checkpoint keeps beside the tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Checkpoint {
    train: TrainConfig,
    model: WorldModelConfig,
    steps: u64,
    windows_seen: u64,
    optimizer_step: u64,
}

/// A window batch as tensors on the model's device.
struct WindowTensors {
    /// Normalized o_j. Shape: `[B, L, obs]`.
    obs_n: Tensor,
    /// Normalized a_j. Shape: `[B, L, act]`.
    act_n: Tensor,
    /// Normalized o_{j+1}. Shape: `[B, L, obs]`.
    next_obs_n: Tensor,
    /// c_{j+1}. Shape: `[B, L, priv]`.
    next_priv: Tensor,
    /// d_{j+1}. Shape: `[B, L]`.
    terminated: Tensor,
}

/// The loss parts and metrics of one rollout, as scalar tensors.
struct Rollout {
    loss: Tensor,
    obs: Tensor,
    contact: Tensor,
    regression: Tensor,
    termination: Tensor,
    bound: Tensor,
    relative_error: Vec<Tensor>,
    within_1: Tensor,
    within_2: Tensor,
    mean_std: Tensor,
    /// Per forecast step: the ensemble's disagreement u `[B]` and the squared error of the
    /// main head's mean, averaged over dims `[B]` (empty without an ensemble).
    epistemic: Vec<(Tensor, Tensor)>,
}

/// How the ensemble's disagreement u tracks the forecast error on a set of windows
/// (RWM-U: u is useful as a penalty only if it is high where the model is wrong).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EpistemicCalibration {
    /// Mean u over windows and forecast steps (normalized space).
    pub mean: f64,
    /// Pearson correlation between u and the squared error of the mean forecast, over
    /// windows and forecast steps (1: u ranks the errors perfectly, 0: unrelated).
    pub error_correlation: f64,
}

/// [`EpistemicCalibration`] of paired u and error values; `None` when empty.
pub fn epistemic_calibration(u: &[f64], error: &[f64]) -> Option<EpistemicCalibration> {
    let n = u.len().min(error.len());
    if n == 0 {
        return None;
    }
    let mean = |v: &[f64]| v[..n].iter().sum::<f64>() / n as f64;
    let (mu, me) = (mean(u), mean(error));
    let (mut cov, mut vu, mut ve) = (0.0, 0.0, 0.0);
    for (x, y) in u[..n].iter().zip(&error[..n]) {
        cov += (x - mu) * (y - me);
        vu += (x - mu).powi(2);
        ve += (y - me).powi(2);
    }
    let error_correlation = if vu > 0.0 && ve > 0.0 { cov / (vu * ve).sqrt() } else { 0.0 };
    Some(EpistemicCalibration { mean: mu, error_correlation })
}

/// Owns the world model, its VarStore and its optimizer.
#[derive(Debug)]
pub struct WorldModelTrainer {
    cfg: TrainConfig,
    model_cfg: WorldModelConfig,
    device: Device,
    vs: VarStore,
    model: WorldModel,
    opt: AdamW,
    /// Indices of contact / regression elements of c. Shapes: `[nc]`, `[nr]` (i64).
    contact_index: Tensor,
    regression_index: Tensor,
    steps: u64,
    windows_seen: u64,
}

impl WorldModelTrainer {
    /// A freshly initialized model (normalizer at identity until
    /// [`Self::set_normalization_from`]).
    pub fn new(cfg: TrainConfig, model_cfg: WorldModelConfig, device: Device) -> anyhow::Result<Self> {
        cfg.validate()?;
        let vs = VarStore::new(device);
        let model = WorldModel::new(&vs.root(), &model_cfg)?;
        let opt = AdamW::new(&vs, cfg.lr, cfg.weight_decay);
        let to_index =
            |v: Vec<usize>| Tensor::from_slice(&v.iter().map(|&i| i as i64).collect::<Vec<_>>()).to_device(device);
        let contact_index = to_index(model_cfg.contact_indices.clone());
        let regression_index = to_index(model_cfg.regression_indices());
        Ok(Self { cfg, model_cfg, device, vs, model, opt, contact_index, regression_index, steps: 0, windows_seen: 0 })
    }

    /// The training settings.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// The model.
    pub fn model(&self) -> &WorldModel {
        &self.model
    }

    /// Training steps made.
    pub(crate) fn steps(&self) -> u64 {
        self.steps
    }

    /// Sets the normalizer from the buffer's observation and action statistics.
    pub fn set_normalization_from(&mut self, replay: &ReplayBuffer) -> anyhow::Result<()> {
        let s = replay
            .observation_statistics()
            .context("cannot set the world model's normalization from an empty replay buffer")?;
        self.model.set_normalization(&s.obs_mean, &s.obs_std, &s.act_mean, &s.act_std)?;
        Ok(())
    }

    /// One gradient step of dual-autoregressive training on `windows` (at least
    /// M + N - 1 transitions each; only the first M + N - 1 are used).
    pub fn train_step(&mut self, windows: &Windows) -> anyhow::Result<TrainStats> {
        let start = Instant::now();
        let w = self.to_tensors(windows)?;
        let rollout = self.rollout(&w, self.cfg.feedback);
        self.opt.zero_grad();
        rollout.loss.backward();
        if let Some(max) = self.cfg.max_grad_norm {
            self.opt.clip_grad_norm(max);
        }
        self.opt.step();
        self.steps += 1;
        self.windows_seen += windows.batch as u64;
        Ok(self.stats(&rollout, windows.batch, start))
    }

    /// The same rollout and statistics as [`Self::train_step`] (sampled feedback, so the
    /// calibration is measured for the distribution NLL training fits), without a gradient.
    pub fn evaluate(&self, windows: &Windows) -> anyhow::Result<TrainStats> {
        self.evaluate_with(windows, Feedback::Sample)
    }

    /// [`Self::evaluate`] with a choice of what is fed back.
    pub(crate) fn evaluate_with(&self, windows: &Windows, feedback: Feedback) -> anyhow::Result<TrainStats> {
        let start = Instant::now();
        tch::no_grad(|| {
            let w = self.to_tensors(windows)?;
            let rollout = self.rollout(&w, feedback);
            Ok(self.stats(&rollout, windows.batch, start))
        })
    }

    /// Relative error of the "no change" predictor o'_{M+k-1} = o_{M-1} on `windows`,
    /// averaged over k = 1 .. N exactly as [`TrainStats::relative_error`]: the baseline a
    /// world model must beat.
    pub fn no_change_relative_error(&self, windows: &Windows) -> anyhow::Result<f64> {
        tch::no_grad(|| {
            let w = self.to_tensors(windows)?;
            let (m, n) = (self.cfg.history as i64, self.cfg.forecast as i64);
            let last = w.obs_n.select(1, m - 1);
            let mut total = 0.0;
            for k in 1..=n {
                let target = w.next_obs_n.select(1, m - 2 + k);
                total += relative_error(&last, &target).double_value(&[]);
            }
            Ok(total / n as f64)
        })
    }

    /// Steps 1-3 of the module doc on one batch.
    // tch's `+=` on tensors is an in-place op; the sums stay functional so autograd sees a plain graph.
    #[allow(clippy::assign_op_pattern)]
    fn rollout(&self, w: &WindowTensors, feedback: Feedback) -> Rollout {
        let (m, n) = (self.cfg.history as i64, self.cfg.forecast as i64);
        let batch = w.obs_n.size()[0] as f64;
        let zero = || Tensor::zeros([], (Kind::Float, self.device));
        let (mut obs_loss, mut contact_loss, mut regression_loss, mut termination_loss) =
            (zero(), zero(), zero(), zero());
        let (mut within_1, mut within_2, mut std_sum) = (zero(), zero(), zero());
        let mut errors = Vec::with_capacity(n as usize);
        let mut epistemic = Vec::new();
        // RWM-U's bootstrap: each extra mean head of an ensemble sees each window with
        // weight 0 or 2 (a resample of the batch, in expectation), so the heads disagree
        // where the data is thin.
        let members = self.model.config().ensemble.saturating_sub(1);
        let masks: Vec<Tensor> = (0..members)
            .map(|_| Tensor::rand([batch as i64], (Kind::Float, self.device)).lt(0.5).to_kind(Kind::Float) * 2.0)
            .collect();

        // 1. Inner autoregression over the ground-truth history j = 0 .. M-1.
        let (mut pred, mut hidden) = self.model.warm_up_normalized(&w.obs_n.narrow(1, 0, m), &w.act_n.narrow(1, 0, m));

        // 2. Outer autoregression, k = 1 .. N; transition j = M + k - 2 holds the targets.
        for k in 1..=n {
            let j = m + k - 2;
            let target = w.next_obs_n.select(1, j);
            let priv_target = w.next_priv.select(1, j);
            let weight = self.cfg.alpha.powi(k as i32);

            // o' = mu + sigma * eps (reparameterized)
            let drawn = self.model.sample_normalized(&pred, feedback == Feedback::Mean);
            let l_o = match self.cfg.loss {
                // L_o = sum_d [ (o - mu)^2 / (2 sigma^2) + log sigma ] + const
                ObsLoss::GaussianNll => {
                    let z = (&target - &pred.mean_normalized) * (-&pred.log_std_normalized).exp();
                    (z.square() * 0.5 + &pred.log_std_normalized + HALF_LN_TWO_PI).sum(Kind::Float) / batch
                }
                // L_o = sum_d (o' - o)^2
                ObsLoss::SampledMse => (&drawn - &target).square().sum(Kind::Float) / batch,
            };
            // The extra heads: the NLL's mean term under the main head's sigma (held fixed).
            let precision = (&pred.log_std_normalized * -2.0).exp().detach();
            let mut l_members = zero();
            for (mean_k, mask) in pred.member_means_normalized.iter().zip(&masks) {
                let per_window =
                    ((&target - mean_k).square() * &precision * 0.5).sum_dim_intlist(1, false, Kind::Float);
                l_members = l_members + (per_window * mask).sum(Kind::Float) / batch;
            }
            let l_o = l_o + l_members;
            let (l_contact, l_regression) = self.privileged_loss(&pred, &priv_target, batch);
            // L_term = BCE(termination logit, d)
            let l_term = self::termination_loss(
                &pred.termination_logit,
                &w.terminated.select(1, j),
                self.cfg.balanced_termination,
            );
            obs_loss = obs_loss + l_o * weight;
            contact_loss = contact_loss + l_contact * weight;
            regression_loss = regression_loss + l_regression * weight;
            termination_loss = termination_loss + l_term * weight;

            // Metrics, outside the graph.
            tch::no_grad(|| {
                errors.push(relative_error(&drawn, &target));
                let sigma = pred.std_normalized();
                let distance = (&target - &pred.mean_normalized).abs();
                within_1 = &within_1 + distance.le_tensor(&sigma).to_kind(Kind::Float).mean(Kind::Float);
                within_2 = &within_2 + distance.le_tensor(&(&sigma * 2.0)).to_kind(Kind::Float).mean(Kind::Float);
                std_sum = &std_sum + sigma.mean(Kind::Float);
                if let Some(u) = pred.epistemic() {
                    let error = (&pred.mean_normalized - &target).square().mean_dim(1, false, Kind::Float);
                    epistemic.push((u, error));
                }
            });

            if k < n {
                // Feed the prediction back with the true action a_{M+k-1}.
                let (next, h) = self.model.step_normalized(&drawn, &w.act_n.select(1, j + 1), &hidden);
                pred = next;
                hidden = h;
            }
        }

        // 3. L = (1/N) sum_k alpha^k [L_o + L_c + L_term] + w_b sum(max - min)
        let (min, max) = self.model.log_std_bounds();
        let bound = (max - min).sum(Kind::Float) * self.cfg.log_std_bound_weight;
        let inv_n = 1.0 / n as f64;
        let (obs_loss, contact_loss) = (obs_loss * inv_n, contact_loss * inv_n);
        let (regression_loss, termination_loss) = (regression_loss * inv_n, termination_loss * inv_n);
        let loss = &obs_loss + &contact_loss + &regression_loss + &termination_loss + &bound;
        Rollout {
            loss,
            obs: obs_loss,
            contact: contact_loss,
            regression: regression_loss,
            termination: termination_loss,
            bound,
            relative_error: errors,
            within_1: within_1 * inv_n,
            within_2: within_2 * inv_n,
            mean_std: std_sum * inv_n,
            epistemic,
        }
    }

    /// L_c: BCE of the contact logits (summed over contacts) and squared error of the
    /// regression values (summed over elements), both averaged over the batch.
    fn privileged_loss(&self, pred: &StepPrediction, target: &Tensor, batch: f64) -> (Tensor, Tensor) {
        let contacts = target.index_select(1, &self.contact_index);
        let regression = target.index_select(1, &self.regression_index);
        let l_contact =
            pred.contact_logits.binary_cross_entropy_with_logits::<Tensor>(&contacts, None, None, Reduction::Sum)
                / batch;
        let l_regression = (&pred.priv_regression - regression).square().sum(Kind::Float) / batch;
        (l_contact, l_regression)
    }

    fn stats(&self, r: &Rollout, windows: usize, start: Instant) -> TrainStats {
        let value = |t: &Tensor| t.double_value(&[]);
        let per_step: Vec<f64> = r.relative_error.iter().map(value).collect();
        let seconds = start.elapsed().as_secs_f64();
        TrainStats {
            loss: value(&r.loss),
            obs_loss: value(&r.obs),
            contact_loss: value(&r.contact),
            regression_loss: value(&r.regression),
            termination_loss: value(&r.termination),
            bound_loss: value(&r.bound),
            relative_error: per_step.iter().sum::<f64>() / per_step.len().max(1) as f64,
            relative_error_per_step: per_step,
            coverage_1sigma: value(&r.within_1),
            coverage_2sigma: value(&r.within_2),
            mean_std: value(&r.mean_std),
            epistemic: {
                let flat = |i: usize| -> Vec<f64> {
                    r.epistemic
                        .iter()
                        .flat_map(|p| {
                            let t = if i == 0 { &p.0 } else { &p.1 };
                            Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap_or_default()
                        })
                        .collect()
                };
                epistemic_calibration(&flat(0), &flat(1))
            },
            windows,
            seconds,
            windows_per_s: windows as f64 / seconds.max(1e-12),
        }
    }

    /// Checks `w` against the configuration and moves it to the device, normalized.
    fn to_tensors(&self, w: &Windows) -> anyhow::Result<WindowTensors> {
        let need = self.cfg.window_len();
        let c = &self.model_cfg;
        anyhow::ensure!(
            w.len >= need,
            "windows have {} transitions but M = {} and N = {} need {need} (sample windows of window_len())",
            w.len,
            self.cfg.history,
            self.cfg.forecast
        );
        anyhow::ensure!(
            (w.obs_dim, w.act_dim, w.priv_dim) == (c.obs_dim, c.act_dim, c.priv_dim),
            "windows have widths (obs {}, act {}, priv {}) but the model has ({}, {}, {})",
            w.obs_dim,
            w.act_dim,
            w.priv_dim,
            c.obs_dim,
            c.act_dim,
            c.priv_dim
        );
        let (b, l) = (w.batch as i64, w.len as i64);
        let column = |values: &[f32], width: usize, name: &str| -> anyhow::Result<Tensor> {
            anyhow::ensure!(
                values.len() == w.batch * w.len * width,
                "windows column {name} has {} values, expected {} x {} x {width}",
                values.len(),
                w.batch,
                w.len
            );
            let t = Tensor::from_slice(values).reshape([b, l, width as i64]).narrow(1, 0, need as i64);
            Ok(t.to_device(self.device))
        };
        let obs = column(&w.obs, c.obs_dim, "obs")?;
        let act = column(&w.action, c.act_dim, "action")?;
        let next_obs = column(&w.next_obs, c.obs_dim, "next_obs")?;
        let next_priv = column(&w.next_privileged, c.priv_dim, "next_privileged")?;
        let terminated = column(&w.terminated, 1, "terminated")?.squeeze_dim(2);
        Ok(WindowTensors {
            obs_n: self.model.normalize_obs(&obs),
            act_n: self.model.normalize_act(&act),
            next_obs_n: self.model.normalize_obs(&next_obs),
            next_priv,
            terminated,
        })
    }

    /// The model's weights as safetensors bytes (with the normalizer and the log-sigma bounds).
    pub fn weights_bytes(&self) -> anyhow::Result<Vec<u8>> {
        to_safetensors(&self.vs)
    }

    /// Replaces the model's variables (normalizer included) with those of
    /// [`Self::weights_bytes`] from a model of the same architecture.
    pub fn load_weights(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        load_safetensors(&mut self.vs, bytes)
    }

    /// The model's architecture as JSON (travels with [`Self::weights_bytes`]).
    pub(crate) fn config_json(&self) -> String {
        self.model_cfg.to_json()
    }

    /// Writes a checkpoint to `dir`: `world_model.safetensors` (model),
    /// `optimizer.safetensors` (AdamW moments) and `trainer.json` (configurations, counters).
    pub fn save(&self, dir: &Path) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create checkpoint folder {}", dir.display()))?;
        let write = |name: &str, bytes: &[u8]| {
            let path = dir.join(name);
            std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
        };
        write("world_model.safetensors", &self.weights_bytes()?)?;
        write("optimizer.safetensors", &tensors_to_safetensors(&self.opt.state_tensors())?)?;
        let checkpoint = Checkpoint {
            train: self.cfg.clone(),
            model: self.model_cfg.clone(),
            steps: self.steps,
            windows_seen: self.windows_seen,
            optimizer_step: self.opt.step,
        };
        write("trainer.json", serde_json::to_string_pretty(&checkpoint)?.as_bytes())?;
        Ok(())
    }

    /// Rebuilds a trainer from a checkpoint written by [`Self::save`].
    pub fn load(dir: &Path, device: Device) -> anyhow::Result<Self> {
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read(&path).with_context(|| format!("cannot read checkpoint file {}", path.display()))
        };
        let checkpoint: Checkpoint = serde_json::from_slice(&read("trainer.json")?)
            .with_context(|| format!("bad trainer.json in {}", dir.display()))?;
        let mut trainer = Self::new(checkpoint.train, checkpoint.model, device)?;
        load_safetensors(&mut trainer.vs, &read("world_model.safetensors")?)
            .with_context(|| format!("cannot load the world model from {}", dir.display()))?;
        let state = safetensors_to_tensors(&read("optimizer.safetensors")?)?;
        trainer.opt.load_state(&state, checkpoint.optimizer_step)?;
        trainer.steps = checkpoint.steps;
        trainer.windows_seen = checkpoint.windows_seen;
        Ok(trainer)
    }
}

/// e = sum |o' - o| / sum |o| over all elements. Shapes: `[B, obs]` -> scalar.
fn relative_error(predicted: &Tensor, target: &Tensor) -> Tensor {
    (predicted - target).abs().sum(Kind::Float) / (target.abs().sum(Kind::Float) + 1e-8)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
