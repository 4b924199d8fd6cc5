//! Builds and trains one model of the comparison: RWM through the learner's own
//! [`WorldModelTrainer`] (the code the MBPO learner runs), the baselines through
//! [`BaselineTrainer`]. Both draw their windows from the training buffer with a seeded
//! `StdRng`, after `tch::manual_seed(seed)`.

use std::time::Instant;

use rand::rngs::StdRng;
use rand::SeedableRng;
use rwm_learner::replay::{Dims, ReplayBuffer};
use rwm_learner::world_model_training::{TrainConfig, WorldModelTrainer};
use rwm_nets::world_model::WorldModelConfig;

use super::baseline_training::{BaselineTrainConfig, BaselineTrainer};
use super::config::{EvalConfig, Family, ModelKind};
use super::normalizer::Normalizer;
use crate::baselines::mlp_dynamics::{MlpDynamics, MlpDynamicsConfig};
use crate::baselines::rssm::{Rssm, RssmConfig};
use crate::baselines::transformer::{TransformerConfig, TransformerDynamics};
use crate::baselines::ForecastModel;

/// One training job: which model, with which horizons, for how long.
#[derive(Debug, Clone)]
pub(crate) struct Job {
    /// The model.
    pub(crate) kind: ModelKind,
    /// History horizon M.
    pub(crate) history: usize,
    /// Forecast horizon N of training.
    pub(crate) forecast: usize,
    /// Iterations.
    pub(crate) iterations: usize,
    /// Seed of the initialization, the window draws and the reparameterization noise.
    pub(crate) seed: u64,
}

/// A model after training.
pub(crate) struct TrainedModel {
    /// The job that trained it.
    pub(crate) job: Job,
    /// Wall-clock seconds of training.
    pub(crate) seconds: f64,
    /// Loss of the last iteration.
    pub(crate) final_loss: f64,
    trained: Trained,
}

enum Trained {
    Rwm(Box<WorldModelTrainer>),
    Baseline(BaselineTrainer),
}

impl TrainedModel {
    /// The model as a forecaster.
    pub(crate) fn forecaster(&self) -> &dyn ForecastModel {
        match &self.trained {
            Trained::Rwm(t) => t.model(),
            Trained::Baseline(t) => t.model(),
        }
    }
}

/// Trains `job` on `train`; `contact_indices` are the binary elements of c (RWM's
/// privileged head predicts them as logits); `on_iteration(iteration, loss)` after each iteration.
pub(crate) fn train(
    job: &Job,
    cfg: &EvalConfig,
    train: &ReplayBuffer,
    norm: &Normalizer,
    contact_indices: &[usize],
    on_iteration: &mut dyn FnMut(usize, f64),
) -> anyhow::Result<TrainedModel> {
    tch::manual_seed(job.seed as i64);
    let mut rng = StdRng::seed_from_u64(job.seed);
    let dims = train.dims().ok_or_else(|| anyhow::anyhow!("the training split is empty"))?;
    let start = Instant::now();
    let mut final_loss = f64::NAN;
    let trained = match build(job, cfg, &dims, contact_indices)? {
        Trained::Rwm(mut trainer) => {
            trainer.set_normalization_from(train)?;
            let len = trainer.config().window_len();
            for i in 0..job.iterations {
                let w = train.sample_windows(cfg.batch, len, &mut rng)?;
                final_loss = trainer.train_step(&w)?.loss;
                anyhow::ensure!(final_loss.is_finite(), "{} training diverged at iteration {i}", job.kind.name());
                on_iteration(i + 1, final_loss);
            }
            Trained::Rwm(trainer)
        }
        Trained::Baseline(mut trainer) => {
            let len = trainer.window_len();
            for i in 0..job.iterations {
                let w = train.sample_windows(cfg.batch, len, &mut rng)?;
                final_loss = trainer.train_step(&w, norm)?;
                on_iteration(i + 1, final_loss);
            }
            Trained::Baseline(trainer)
        }
    };
    Ok(TrainedModel { job: job.clone(), seconds: start.elapsed().as_secs_f64(), final_loss, trained })
}

impl TrainedModel {
    /// The trained variables as safetensors bytes (RWM's include its normalizer).
    pub(crate) fn weights_bytes(&self) -> anyhow::Result<Vec<u8>> {
        match &self.trained {
            Trained::Rwm(t) => t.weights_bytes(),
            Trained::Baseline(t) => t.weights_bytes(),
        }
    }

    /// The model of `job`, built as [`train`] builds it, with the variables from `weights`
    /// (bytes of [`Self::weights_bytes`]) instead of training; `seconds` and `final_loss`
    /// are those of the training that made the weights.
    pub(crate) fn from_weights(
        job: &Job,
        cfg: &EvalConfig,
        dims: &Dims,
        contact_indices: &[usize],
        weights: &[u8],
        seconds: f64,
        final_loss: f64,
    ) -> anyhow::Result<Self> {
        let trained = match build(job, cfg, dims, contact_indices)? {
            Trained::Rwm(mut t) => {
                t.load_weights(weights)?;
                Trained::Rwm(t)
            }
            Trained::Baseline(mut t) => {
                t.load_weights(weights)?;
                Trained::Baseline(t)
            }
        };
        Ok(TrainedModel { job: job.clone(), seconds, final_loss, trained })
    }
}

/// The untrained model of `job` with its optimizer.
fn build(job: &Job, cfg: &EvalConfig, dims: &Dims, contact_indices: &[usize]) -> anyhow::Result<Trained> {
    let (o, a) = (dims.obs, dims.act);
    let s = &cfg.sizes;
    Ok(match job.kind.family() {
        Family::Rwm => {
            let model = WorldModelConfig {
                gru_hidden: s.rwm_gru_hidden,
                gru_layers: s.rwm_gru_layers,
                head_hidden: s.rwm_head_hidden,
                max_log_std_init: cfg.rwm.max_log_std,
                mean_bound_std: cfg.rwm.clamp_std,
                // The comparison is on o only; the privileged heads train on c as in the learner.
                ..WorldModelConfig::new(o, a, dims.privileged, contact_indices.to_vec())
            };
            let train_cfg = TrainConfig {
                history: job.history,
                forecast: job.forecast,
                lr: cfg.lr,
                weight_decay: cfg.weight_decay,
                batch: cfg.batch,
                max_grad_norm: cfg.max_grad_norm,
                loss: cfg.rwm.loss,
                feedback: cfg.rwm.feedback,
                ..TrainConfig::default()
            };
            Trained::Rwm(Box::new(WorldModelTrainer::new(train_cfg, model, cfg.device.resolve()?)?))
        }
        family => {
            let train_cfg = BaselineTrainConfig {
                history: job.history,
                forecast: job.forecast,
                lr: cfg.lr,
                weight_decay: cfg.weight_decay,
                max_grad_norm: cfg.max_grad_norm,
            };
            Trained::Baseline(BaselineTrainer::new(
                train_cfg,
                cfg.device.resolve()?,
                |p| -> anyhow::Result<Box<dyn ForecastModel>> {
                    Ok(match family {
                        Family::Mlp => Box::new(MlpDynamics::new(
                            p,
                            &MlpDynamicsConfig { hidden: s.mlp_hidden.clone(), ..MlpDynamicsConfig::new(o, a) },
                        )),
                        Family::Rssm => Box::new(Rssm::new(
                            p,
                            &RssmConfig {
                                gru_hidden: s.rssm_gru_hidden,
                                gru_layers: s.rssm_gru_layers,
                                latent_vars: s.rssm_latent_vars,
                                classes: s.rssm_classes,
                                head_hidden: s.rssm_head_hidden,
                                ..RssmConfig::new(o, a)
                            },
                        )),
                        _ => Box::new(
                            TransformerDynamics::new(
                                p,
                                &TransformerConfig {
                                    d_model: s.transformer_d,
                                    heads: s.transformer_heads,
                                    layers: s.transformer_layers,
                                    context: s.transformer_context,
                                    ..TransformerConfig::new(o, a)
                                },
                            )
                            .map_err(anyhow::Error::msg)?,
                        ),
                    })
                },
            )?)
        }
    })
}
