//! What the evaluation suite trains and measures (defaults: the paper's architectures,
//! Tables S7 and S8; a training budget sized for a CPU).

use serde::Serialize;

/// A model of the comparison, with how it is trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum ModelKind {
    /// RWM, dual-autoregressive training (forecast horizon N).
    RwmAr,
    /// RWM, teacher forcing (N = 1).
    RwmTf,
    /// MLP, autoregressive training.
    MlpAr,
    /// MLP, teacher forcing.
    MlpTf,
    /// RSSM, autoregressive (latent overshooting over N steps).
    RssmAr,
    /// RSSM, teacher forcing (one prior step).
    RssmTf,
    /// Transformer, autoregressive training.
    TransformerAr,
    /// Transformer, teacher forcing.
    TransformerTf,
    /// RWM as a cluster's learner trained it online (`rwm launch`), loaded from its
    /// checkpoint (`--learner-checkpoint`), not trained by the suite; not in [`Self::ALL`].
    Cluster,
}

/// The architecture behind a [`ModelKind`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Family {
    /// [`rwm_nets::world_model::WorldModel`].
    Rwm,
    /// [`crate::baselines::mlp_dynamics::MlpDynamics`].
    Mlp,
    /// [`crate::baselines::rssm::Rssm`].
    Rssm,
    /// [`crate::baselines::transformer::TransformerDynamics`].
    Transformer,
}

impl ModelKind {
    /// Every model, in table order.
    pub const ALL: [ModelKind; 8] = [
        ModelKind::RwmAr,
        ModelKind::RwmTf,
        ModelKind::MlpAr,
        ModelKind::MlpTf,
        ModelKind::RssmAr,
        ModelKind::RssmTf,
        ModelKind::TransformerAr,
        ModelKind::TransformerTf,
    ];

    /// The name used on the command line, in tables and in plots.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::RwmAr => "rwm-ar",
            ModelKind::RwmTf => "rwm-tf",
            ModelKind::MlpAr => "mlp-ar",
            ModelKind::MlpTf => "mlp-tf",
            ModelKind::RssmAr => "rssm-ar",
            ModelKind::RssmTf => "rssm-tf",
            ModelKind::TransformerAr => "transformer-ar",
            ModelKind::TransformerTf => "transformer-tf",
            ModelKind::Cluster => "rwm-cluster",
        }
    }

    /// Parses a name; `mlp`, `rssm` and `transformer` mean their autoregressive variant.
    pub fn parse(name: &str) -> anyhow::Result<Self> {
        let canonical = match name {
            "mlp" | "rssm" | "transformer" => format!("{name}-ar"),
            other => other.to_owned(),
        };
        Self::ALL.into_iter().find(|k| k.name() == canonical).ok_or_else(|| {
            let known: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
            anyhow::anyhow!("unknown model {name:?}: choose from {} (or mlp, rssm, transformer)", known.join(", "))
        })
    }

    /// Trained autoregressively (forecast horizon N) rather than teacher-forced (N = 1).
    pub(crate) fn autoregressive(self) -> bool {
        matches!(
            self,
            ModelKind::RwmAr | ModelKind::MlpAr | ModelKind::RssmAr | ModelKind::TransformerAr | ModelKind::Cluster
        )
    }

    /// The architecture.
    pub(crate) fn family(self) -> Family {
        match self {
            ModelKind::RwmAr | ModelKind::RwmTf | ModelKind::Cluster => Family::Rwm,
            ModelKind::MlpAr | ModelKind::MlpTf => Family::Mlp,
            ModelKind::RssmAr | ModelKind::RssmTf => Family::Rssm,
            ModelKind::TransformerAr | ModelKind::TransformerTf => Family::Transformer,
        }
    }
}

/// Network sizes (defaults: paper Tables S7, S8).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelSizes {
    /// RWM GRU hidden units (default: 256).
    pub rwm_gru_hidden: usize,
    /// RWM GRU layers (default: 2).
    pub rwm_gru_layers: usize,
    /// RWM head hidden units (default: 128).
    pub rwm_head_hidden: usize,
    /// MLP hidden layers (default: 256, 256).
    pub mlp_hidden: Vec<usize>,
    /// RSSM GRU hidden units (default: 256).
    pub rssm_gru_hidden: usize,
    /// RSSM GRU layers (default: 2).
    pub rssm_gru_layers: usize,
    /// RSSM categorical variables (default: 2, a one-hot latent of 64 with 32 classes).
    pub rssm_latent_vars: usize,
    /// RSSM classes per variable (default: 32).
    pub rssm_classes: usize,
    /// RSSM prior / posterior / decoder hidden units (default: 256).
    pub rssm_head_hidden: usize,
    /// Transformer width d (default: 64).
    pub transformer_d: usize,
    /// Transformer heads (default: 8).
    pub transformer_heads: usize,
    /// Transformer blocks (default: 2).
    pub transformer_layers: usize,
    /// Transformer context (default: 32).
    pub transformer_context: usize,
}

impl Default for ModelSizes {
    fn default() -> Self {
        Self {
            rwm_gru_hidden: 256,
            rwm_gru_layers: 2,
            rwm_head_hidden: 128,
            mlp_hidden: vec![256, 256],
            rssm_gru_hidden: 256,
            rssm_gru_layers: 2,
            rssm_latent_vars: 2,
            rssm_classes: 32,
            rssm_head_hidden: 256,
            transformer_d: 64,
            transformer_heads: 8,
            transformer_layers: 2,
            transformer_context: 32,
        }
    }
}

/// How RWM (both variants) trains and forecasts in the suite, beyond the optimizer: the
/// knobs that bear on long-horizon drift (defaults: the learner's, but for the sigma bound).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RwmTraining {
    /// Initial learnable upper log-sigma bound, normalized space (default: -2, sigma up to
    /// 0.14 data standard deviations; at the learner's 0.5 the humanoid's 100-step
    /// forecasts diverged).
    pub max_log_std: f64,
    /// What training feeds back over the N forecast steps (default: the draw).
    pub feedback: rwm_learner::world_model_training::Feedback,
    /// Observation loss (default: Gaussian NLL).
    pub loss: rwm_learner::world_model_training::ObsLoss,
    /// Keep every forecast mean within this many data standard deviations of the data
    /// mean, per dimension (normalized space), in training and forecasting (default: none).
    pub clamp_std: Option<f64>,
}

impl Default for RwmTraining {
    fn default() -> Self {
        Self {
            max_log_std: -2.0,
            feedback: rwm_learner::world_model_training::Feedback::Sample,
            loss: rwm_learner::world_model_training::ObsLoss::GaussianNll,
            clamp_std: None,
        }
    }
}

/// Settings of one evaluation run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalConfig {
    /// Models to train and compare (default: rwm-ar, rwm-tf, mlp-ar, rssm-ar, transformer-ar).
    pub models: Vec<ModelKind>,
    /// Seeds per model (default: 3).
    pub seeds: usize,
    /// First seed; seeds are first_seed, first_seed + 1, ... (default: 0).
    pub first_seed: u64,
    /// History horizon M of training and evaluation (default: 32).
    pub history: usize,
    /// Forecast horizon N of autoregressive training (default: 8).
    pub forecast: usize,
    /// Forecast steps H evaluated on held-out data (default: 100).
    pub horizon: usize,
    /// Training iterations per model (default: 500).
    pub iterations: usize,
    /// Windows per training iteration (default: 256).
    pub batch: usize,
    /// AdamW learning rate (default: 1e-3, the release's).
    pub lr: f64,
    /// AdamW decoupled weight decay (default: 1e-5).
    pub weight_decay: f64,
    /// Global gradient-norm clip, the same for every model (default: 10).
    pub max_grad_norm: Option<f64>,
    /// Share of episodes held out for evaluation (default: 0.2).
    pub held_out_fraction: f64,
    /// Held-out windows evaluated (default: 256).
    pub eval_windows: usize,
    /// Gaussian noise scales on observations and actions, normalized space (default:
    /// 0.1, 0.2, 0.4, 0.5, 0.8; 0 is always evaluated too).
    pub noise_levels: Vec<f64>,
    /// History horizons M of the RWM ablation grid (default: 4, 8, 16, 32; empty: no grid).
    pub grid_history: Vec<usize>,
    /// Forecast horizons N of the ablation grid (default: 1, 2, 4, 8).
    pub grid_forecast: Vec<usize>,
    /// Training iterations per grid cell (default: the same as `iterations`).
    pub grid_iterations: usize,
    /// Network sizes.
    pub sizes: ModelSizes,
    /// RWM's training and forecast options.
    pub rwm: RwmTraining,
    /// Folder of trained models ([`super::model_store`]): a model found there is loaded
    /// instead of trained, a trained one is saved there (default: none, train everything).
    pub models_dir: Option<std::path::PathBuf>,
    /// A cluster learner's checkpoint (a `ckpt-*` folder or the checkpoints folder of an
    /// `rwm launch` run): its world model is scored too, as `rwm-cluster` (default: none).
    pub learner_checkpoint: Option<std::path::PathBuf>,
    /// Where models train and are scored (default: auto, CUDA when libtorch sees a GPU).
    /// Not part of a stored model's settings: a model trained on one device scores on another.
    #[serde(skip)]
    pub device: rwm_nets::device::DeviceChoice,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            models: vec![
                ModelKind::RwmAr,
                ModelKind::RwmTf,
                ModelKind::MlpAr,
                ModelKind::RssmAr,
                ModelKind::TransformerAr,
            ],
            seeds: 3,
            first_seed: 0,
            history: 32,
            forecast: 8,
            horizon: 100,
            iterations: 500,
            batch: 256,
            lr: 1e-3,
            weight_decay: 1e-5,
            max_grad_norm: Some(10.0),
            held_out_fraction: 0.2,
            eval_windows: 256,
            noise_levels: vec![0.1, 0.2, 0.4, 0.5, 0.8],
            grid_history: vec![4, 8, 16, 32],
            grid_forecast: vec![1, 2, 4, 8],
            grid_iterations: 500,
            sizes: ModelSizes::default(),
            rwm: RwmTraining::default(),
            models_dir: None,
            learner_checkpoint: None,
            device: rwm_nets::device::DeviceChoice::Auto,
        }
    }
}

impl EvalConfig {
    /// Checks the settings, with what to change in each message.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(!self.models.is_empty(), "no models to evaluate: pass at least one with --models");
        anyhow::ensure!(
            !self.models.contains(&ModelKind::Cluster),
            "rwm-cluster is not trained by the suite: pass its checkpoint with --learner-checkpoint"
        );
        anyhow::ensure!(self.seeds >= 1, "seeds must be at least 1, got {}", self.seeds);
        anyhow::ensure!(self.history >= 1 && self.forecast >= 1, "history M and forecast N must be at least 1");
        anyhow::ensure!(self.horizon >= 1, "the evaluated horizon must be at least 1 step");
        anyhow::ensure!(self.iterations >= 1 && self.batch >= 1, "iterations and batch must be at least 1");
        anyhow::ensure!(
            self.held_out_fraction > 0.0 && self.held_out_fraction < 1.0,
            "held-out fraction must be in (0, 1), got {}",
            self.held_out_fraction
        );
        anyhow::ensure!(self.eval_windows >= 1, "eval windows must be at least 1");
        anyhow::ensure!(
            self.grid_history.iter().chain(&self.grid_forecast).all(|&v| v >= 1),
            "grid horizons must be at least 1"
        );
        anyhow::ensure!(self.noise_levels.iter().all(|s| *s >= 0.0 && s.is_finite()), "noise levels must be >= 0");
        anyhow::ensure!(
            self.rwm.max_log_std.is_finite() && self.rwm.max_log_std > -5.0,
            "the RWM upper log-sigma bound must exceed the lower one (-5), got {}",
            self.rwm.max_log_std
        );
        if let Some(c) = self.rwm.clamp_std {
            anyhow::ensure!(
                c.is_finite() && c > 0.0,
                "the RWM clamp must be a positive number of standard deviations, got {c}"
            );
        }
        Ok(())
    }

    /// The forecast horizon a model trains with: N, or 1 when teacher-forced.
    pub(crate) fn training_forecast(&self, kind: ModelKind) -> usize {
        if kind.autoregressive() {
            self.forecast
        } else {
            1
        }
    }

    /// The seeds, in order.
    pub(crate) fn seed_list(&self) -> Vec<u64> {
        (0..self.seeds as u64).map(|i| self.first_seed + i).collect()
    }

    /// Control steps a held-out forecast window spans: M warm-up steps, then H forecast.
    pub fn window_steps(&self) -> u64 {
        (self.history + self.horizon) as u64
    }

    /// The longest history any evaluation needs (main runs and grid).
    pub(crate) fn max_history(&self) -> usize {
        self.grid_history.iter().copied().chain(std::iter::once(self.history)).max().unwrap_or(self.history)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_aliases_mean_autoregressive() {
        for kind in ModelKind::ALL {
            assert_eq!(ModelKind::parse(kind.name()).unwrap(), kind);
        }
        assert_eq!(ModelKind::parse("mlp").unwrap(), ModelKind::MlpAr);
        assert_eq!(ModelKind::parse("transformer").unwrap(), ModelKind::TransformerAr);
        let err = ModelKind::parse("lstm").unwrap_err().to_string();
        assert!(err.contains("lstm") && err.contains("rwm-ar"), "{err}");
        let cfg = EvalConfig::default();
        assert_eq!((cfg.training_forecast(ModelKind::RwmAr), cfg.training_forecast(ModelKind::RwmTf)), (8, 1));
        assert!(EvalConfig { seeds: 0, ..EvalConfig::default() }.validate().is_err());
        assert_eq!(cfg.max_history(), 32);
    }
}
