//! Everything one evaluation run measured, and its summaries over seeds.

use serde::Serialize;

use super::config::{EvalConfig, ModelKind};
use super::metrics::{mean_std, ForecastScores};

/// Name of the "no change" reference in tables, CSV and plots.
pub(crate) const NO_CHANGE: &str = "no-change";
/// Name of the "predict the data mean" reference.
pub(crate) const DATA_MEAN: &str = "data-mean";

/// What the data held and how it was split.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub(crate) struct DataSummary {
    /// Robot and task of the dataset.
    pub(crate) robot: String,
    /// Task name.
    pub(crate) task: String,
    /// Episodes on each side of the split.
    pub(crate) train_episodes: usize,
    /// Held-out episodes.
    pub(crate) held_out_episodes: usize,
    /// Transitions on each side.
    pub(crate) train_transitions: usize,
    /// Held-out transitions.
    pub(crate) held_out_transitions: usize,
    /// Held-out windows every model is scored on.
    pub(crate) eval_windows: usize,
}

/// A named slice of the observation vector (the dataset's layout).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub(crate) struct ObsField {
    /// Field name, e.g. `joint_vel`.
    pub(crate) name: String,
    /// First index in o.
    pub(crate) offset: usize,
    /// Elements.
    pub(crate) size: usize,
    /// Unit.
    pub(crate) unit: String,
}

/// The error curve under one noise scale.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NoiseCurve {
    /// Noise standard deviation, normalized space.
    pub(crate) level: f64,
    /// e_k, k = 1 .. H.
    pub(crate) relative_error: Vec<f64>,
    /// r_k, the release's way: noise on the targets too (a fresh draw of the same scale).
    pub release_error: Vec<f64>,
}

/// One model trained with one seed, scored on the held-out windows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelRun {
    /// The model.
    pub kind: ModelKind,
    /// Its seed.
    pub seed: u64,
    /// Training wall-clock seconds.
    pub(crate) train_seconds: f64,
    /// Loss of the last training iteration.
    pub final_loss: f64,
    /// Loaded from the models folder rather than trained in this run.
    pub loaded: bool,
    /// Scores without noise (mean fed back).
    pub clean: ForecastScores,
    /// Error curves with noise on the inputs, one per level.
    pub noisy: Vec<NoiseCurve>,
}

/// One cell of the M x N ablation of RWM (paper Fig. S8).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GridCell {
    /// History horizon M.
    pub(crate) history: usize,
    /// Forecast horizon N.
    pub(crate) forecast: usize,
    /// e averaged over the H evaluated steps.
    pub(crate) mean_error: f64,
    /// Training wall-clock seconds.
    pub(crate) train_seconds: f64,
    /// Loaded from the models folder rather than trained in this run.
    pub loaded: bool,
}

/// One held-out window in raw units, for the trajectory plot (paper Fig. 3 left).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub(crate) struct TrajectorySample {
    /// The model that predicted it.
    pub(crate) model: String,
    /// True history o_{s-M} .. o_{s-1}. Shape: `[M][obs]`.
    pub(crate) history: Vec<Vec<f64>>,
    /// True future o_s .. o_{s+H-1}. Shape: `[H][obs]`.
    pub(crate) truth: Vec<Vec<f64>>,
    /// Predicted means. Shape: `[H][obs]`.
    pub(crate) predicted: Vec<Vec<f64>>,
    /// Predicted sigma, raw units, when the model has one. Shape: `[H][obs]`.
    pub(crate) predicted_std: Option<Vec<Vec<f64>>>,
}

/// The results of [`super::run_suite`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalResults {
    /// The settings.
    pub(crate) config: EvalConfig,
    /// The data.
    pub(crate) data: DataSummary,
    /// The observation layout.
    pub(crate) obs_fields: Vec<ObsField>,
    /// Every model x seed.
    pub runs: Vec<ModelRun>,
    /// The "no change" predictor o'_{s+k-1} = o_{s-1} (deterministic, one run).
    pub no_change: ForecastScores,
    /// "Predict the data mean": o' = the training split's mean for every k (normalized 0,
    /// so e and r are 1 by construction: a model above 1 is worse than knowing nothing).
    pub data_mean: ForecastScores,
    /// The ablation grid (first seed).
    pub grid: Vec<GridCell>,
    /// A forecast to draw.
    pub(crate) trajectory: Option<TrajectorySample>,
    /// Wall-clock seconds of the whole suite.
    pub(crate) wall_seconds: f64,
}

/// Mean and spread over seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub(crate) struct Spread {
    /// Mean over seeds.
    pub(crate) mean: f64,
    /// Sample standard deviation over seeds (0 for one seed).
    pub(crate) std: f64,
}

impl Spread {
    /// Over `values`.
    pub(crate) fn of(values: &[f64]) -> Self {
        let (mean, std) = mean_std(values);
        Self { mean, std }
    }
}

impl EvalResults {
    /// The models in the order they were configured, each once.
    pub fn models(&self) -> Vec<ModelKind> {
        let listed = self.config.models.iter().copied().chain([ModelKind::Cluster]);
        listed.filter(|k| self.runs.iter().any(|r| r.kind == *k)).collect()
    }

    /// The runs of one model.
    pub(crate) fn runs_of(&self, kind: ModelKind) -> impl Iterator<Item = &ModelRun> {
        self.runs.iter().filter(move |r| r.kind == kind)
    }

    /// e_k over seeds, k = 1 .. H.
    pub(crate) fn error_curve(&self, kind: ModelKind) -> Vec<Spread> {
        self.per_step(kind, |r| Some(&r.clean.relative_error))
    }

    /// Coverage curves (1 sigma, 2 sigma) over seeds, for a model with a sigma.
    pub(crate) fn coverage_curves(&self, kind: ModelKind) -> Option<(Vec<Spread>, Vec<Spread>)> {
        let one = self.per_step(kind, |r| r.clean.coverage_1sigma.as_ref());
        let two = self.per_step(kind, |r| r.clean.coverage_2sigma.as_ref());
        (!one.is_empty()).then_some((one, two))
    }

    /// The error curve under noise `level`, over seeds.
    pub(crate) fn noise_curve(&self, kind: ModelKind, level: f64) -> Vec<Spread> {
        self.per_step(kind, |r| r.noisy.iter().find(|c| c.level == level).map(|c| &c.relative_error))
    }

    /// r_k over seeds, k = 1 .. H.
    pub(crate) fn per_step_release(&self, kind: ModelKind) -> Vec<Spread> {
        self.per_step(kind, |r| Some(&r.clean.release_error))
    }

    /// r_k under noise `level` (targets noised too), over seeds.
    pub(crate) fn release_noise_curve(&self, kind: ModelKind, level: f64) -> Vec<Spread> {
        self.per_step(kind, |r| r.noisy.iter().find(|c| c.level == level).map(|c| &c.release_error))
    }

    /// r at step k (1-based), over seeds.
    pub(crate) fn release_error_at(&self, kind: ModelKind, k: usize) -> Option<Spread> {
        let v: Vec<f64> = self.runs_of(kind).filter_map(|r| r.clean.release_error_at(k)).collect();
        (!v.is_empty()).then(|| Spread::of(&v))
    }

    /// r averaged over steps 1 .. H, over seeds.
    pub(crate) fn mean_release_error(&self, kind: ModelKind) -> Spread {
        Spread::of(&self.runs_of(kind).map(|r| r.clean.mean_release_error()).collect::<Vec<_>>())
    }

    /// The per-window spread, each statistic averaged over seeds.
    pub(crate) fn window_spread(&self, kind: ModelKind) -> super::metrics::WindowSpread {
        let pick = |f: fn(&super::metrics::WindowSpread) -> f64| {
            super::metrics::mean(&self.runs_of(kind).map(|r| f(&r.clean.windows)).collect::<Vec<_>>())
        };
        super::metrics::WindowSpread { median: pick(|w| w.median), p90: pick(|w| w.p90), max: pick(|w| w.max) }
    }

    /// e at step k (1-based), over seeds.
    pub(crate) fn error_at(&self, kind: ModelKind, k: usize) -> Option<Spread> {
        let v: Vec<f64> = self.runs_of(kind).filter_map(|r| r.clean.error_at(k)).collect();
        (!v.is_empty()).then(|| Spread::of(&v))
    }

    /// e averaged over steps 1 .. H, over seeds.
    pub(crate) fn mean_error(&self, kind: ModelKind) -> Spread {
        Spread::of(&self.runs_of(kind).map(|r| r.clean.mean_error()).collect::<Vec<_>>())
    }

    /// Training seconds over seeds.
    pub(crate) fn train_seconds(&self, kind: ModelKind) -> Spread {
        Spread::of(&self.runs_of(kind).map(|r| r.train_seconds).collect::<Vec<_>>())
    }

    /// Noise levels evaluated, 0 first.
    pub(crate) fn noise_levels(&self) -> Vec<f64> {
        std::iter::once(0.0).chain(self.config.noise_levels.iter().copied().filter(|l| *l != 0.0)).collect()
    }

    fn per_step<'a>(&'a self, kind: ModelKind, pick: impl Fn(&'a ModelRun) -> Option<&'a Vec<f64>>) -> Vec<Spread> {
        let curves: Vec<&Vec<f64>> = self.runs_of(kind).filter_map(pick).collect();
        let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
        (0..len).map(|k| Spread::of(&curves.iter().map(|c| c[k]).collect::<Vec<_>>())).collect()
    }
}
