//! The suite's driver: split, train every model x seed, score on held-out windows, add
//! noise, run the M x N grid (module doc of [`super`] for the data flow).

use std::time::Instant;

use anyhow::Context as _;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rwm_protocol::log::Dataset;
use tch::{Kind, Tensor};

use super::cluster_model::ClusterModel;
use super::config::{EvalConfig, ModelKind};
use super::metrics::ForecastScores;
use super::model_store::ModelStore;
use super::normalizer::{ForecastProblem, Normalizer, WindowTensors};
use super::results::{DataSummary, EvalResults, GridCell, ModelRun, NoiseCurve, ObsField, TrajectorySample};
use super::split::split_by_episode;
use super::training::{train, Job};
use crate::baselines::{ForecastFeedback, ForecastModel};

/// Seed of the train / held-out split (fixed: seeds vary the training, not the data).
const SPLIT_SEED: u64 = 0x5EED_0001;
/// Seed of the held-out windows every model is scored on.
const EVAL_WINDOW_SEED: u64 = 0x5EED_0002;
/// Seed of the input noise, the same draw for every model (scaled per level).
const NOISE_SEED: u64 = 0x5EED_0003;

/// Where training stands, reported after every iteration.
#[derive(Debug, Clone)]
pub struct Progress<'a> {
    /// e.g. `rwm-ar seed 1` or `grid M 8 N 4`.
    pub label: &'a str,
    /// This job, 1-based.
    pub job: usize,
    /// Jobs in the suite.
    pub jobs: usize,
    /// Iterations done in this job.
    pub iteration: usize,
    /// Iterations of this job.
    pub iterations: usize,
    /// Loss of the last iteration.
    pub loss: f64,
    /// Seconds since this job started.
    pub job_seconds: f64,
    /// Seconds since the suite started.
    pub suite_seconds: f64,
}

/// Runs the whole suite on `dataset`.
pub fn run_suite(
    dataset: &Dataset,
    cfg: &EvalConfig,
    progress: &mut dyn FnMut(&Progress<'_>),
) -> anyhow::Result<EvalResults> {
    cfg.validate()?;
    let started = Instant::now();
    let spec = dataset.specs.values().next().context("the dataset has no robot spec: is it an rwm recording?")?;
    anyhow::ensure!(
        dataset.specs.values().all(|s| s.obs_dim() == spec.obs_dim() && s.act_dim() == spec.act_dim()),
        "the dataset mixes robots of different dimensions: evaluate one robot at a time"
    );
    let obs_fields: Vec<ObsField> = spec
        .observation
        .iter()
        .flat_map(|l| &l.fields)
        .map(|f| ObsField {
            name: f.name.clone(),
            offset: f.offset as usize,
            size: f.size as usize,
            unit: f.unit.clone(),
        })
        .collect();

    let contacts: Vec<usize> =
        spec.contact_indices.iter().map(|&i| i as usize).filter(|&i| i < spec.priv_dim()).collect();
    let split = split_by_episode(dataset, cfg.held_out_fraction, SPLIT_SEED)?;
    let stats = split.train.observation_statistics().context("the training split holds no transitions")?;
    let device = cfg.device.resolve()?;
    let norm = Normalizer::new(&stats, device);

    // Held-out windows: s = max M history steps, then H forecast steps.
    let origin = cfg.max_history();
    let len = origin + cfg.horizon - 1;
    let windows = split
        .held_out
        .sample_windows(cfg.eval_windows, len, &mut StdRng::seed_from_u64(EVAL_WINDOW_SEED))
        .with_context(|| format!("held-out episodes are too short for history {origin} + {} forecast steps: record longer episodes or pass a smaller --steps", cfg.horizon))?;
    let eval = WindowTensors::new(&windows, &norm, device);
    let problem = eval.problem(origin, cfg.history, cfg.horizon)?;

    let data = DataSummary {
        robot: spec.robot.clone(),
        task: spec.task.clone(),
        train_episodes: split.episodes.0,
        held_out_episodes: split.episodes.1,
        train_transitions: split.train.transitions(),
        held_out_transitions: split.held_out.transitions(),
        eval_windows: cfg.eval_windows,
    };

    // "No change": o'_{s+k-1} = o_{s-1} for every k.
    let last = problem.history.select(1, -1).unsqueeze(1);
    let no_change = ForecastScores::new(&last.expand_as(&problem.targets), None, &problem.targets);
    let data_mean = ForecastScores::new(&problem.targets.zeros_like(), None, &problem.targets);

    // Unit Gaussian draws for the inputs, scaled by each noise level.
    let mut noise_rng = StdRng::seed_from_u64(NOISE_SEED);
    let unit_noise = |shape: Vec<i64>, rng: &mut StdRng| {
        let n: i64 = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
        Tensor::from_slice(&values).view(shape.as_slice()).to(device)
    };
    let history_noise = unit_noise(problem.history.size(), &mut noise_rng);
    let action_noise = unit_noise(problem.actions.size(), &mut noise_rng);
    let target_noise = unit_noise(problem.targets.size(), &mut noise_rng);
    let levels: Vec<f64> = cfg.noise_levels.iter().copied().filter(|l| *l > 0.0).collect();

    let mut jobs: Vec<(String, Job)> = Vec::new();
    for seed in cfg.seed_list() {
        for &kind in &cfg.models {
            let job = Job {
                kind,
                history: cfg.history,
                forecast: cfg.training_forecast(kind),
                iterations: cfg.iterations,
                seed,
            };
            jobs.push((format!("{} seed {seed}", kind.name()), job));
        }
    }
    let main_jobs = jobs.len();
    for &m in &cfg.grid_history {
        for &n in &cfg.grid_forecast {
            let job = Job {
                kind: ModelKind::RwmAr,
                history: m,
                forecast: n,
                iterations: cfg.grid_iterations,
                seed: cfg.first_seed,
            };
            jobs.push((format!("grid rwm M {m} N {n}"), job));
        }
    }
    let trajectory_model = if cfg.models.contains(&ModelKind::RwmAr) { ModelKind::RwmAr } else { cfg.models[0] };

    // Clean scores (mean fed back) and the error under each noise level.
    let score = |model: &dyn ForecastModel| {
        let (mean, log_std) = forecast(model, &problem.history, &problem.actions, cfg.horizon);
        let clean = ForecastScores::new(&mean, log_std.as_ref(), &problem.targets);
        let noisy: Vec<NoiseCurve> = levels
            .iter()
            .map(|&level| {
                let history = &problem.history + &history_noise * level;
                let actions = &problem.actions + &action_noise * level;
                let (mean, _) = forecast(model, &history, &actions, cfg.horizon);
                let scores = ForecastScores::new(&mean, None, &problem.targets);
                let noisy_targets = &problem.targets + &target_noise * level;
                let release = ForecastScores::new(&mean, None, &noisy_targets).release_error;
                NoiseCurve { level, relative_error: scores.relative_error, release_error: release }
            })
            .collect();
        (clean, noisy, mean, log_std)
    };
    let store = cfg.models_dir.as_ref().map(ModelStore::new);
    let dims = split.train.dims().context("the training split holds no transitions")?;
    let (mut runs, mut grid, mut trajectory) = (Vec::new(), Vec::new(), None);
    let total = jobs.len();
    for (index, (label, job)) in jobs.iter().enumerate() {
        let job_start = Instant::now();
        let mut report = |iteration: usize, loss: f64| {
            progress(&Progress {
                label,
                job: index + 1,
                jobs: total,
                iteration,
                iterations: job.iterations,
                loss,
                job_seconds: job_start.elapsed().as_secs_f64(),
                suite_seconds: started.elapsed().as_secs_f64(),
            })
        };
        let stored = match &store {
            Some(store) => store.load(job, cfg, &data, &dims, &contacts)?,
            None => None,
        };
        let loaded = stored.is_some();
        let model = match stored {
            Some(model) => {
                report(job.iterations, model.final_loss);
                model
            }
            None => {
                let model = train(job, cfg, &split.train, &norm, &contacts, &mut report)?;
                if let Some(store) = &store {
                    store.save(&model, cfg, &data)?;
                }
                model
            }
        };
        let forecaster = model.forecaster();
        if index < main_jobs {
            let (clean, noisy, mean, log_std) = score(forecaster);
            if trajectory.is_none() && job.kind == trajectory_model {
                trajectory = Some(sample_trajectory(job.kind, &problem, &mean, log_std.as_ref(), &norm));
            }
            runs.push(ModelRun {
                kind: job.kind,
                seed: job.seed,
                train_seconds: model.seconds,
                final_loss: model.final_loss,
                loaded,
                clean,
                noisy,
            });
        } else {
            let p = eval.problem(origin, job.history, cfg.horizon)?;
            let (mean, _) = forecast(forecaster, &p.history, &p.actions, cfg.horizon);
            let scores = ForecastScores::new(&mean, None, &p.targets);
            grid.push(GridCell {
                history: job.history,
                forecast: job.forecast,
                mean_error: scores.mean_error(),
                train_seconds: model.seconds,
                loaded,
            });
        }
    }
    if let Some(path) = &cfg.learner_checkpoint {
        let cluster = ClusterModel::load(path, &norm, &dims, device)?;
        let (clean, noisy, _, _) = score(&cluster);
        runs.push(ModelRun {
            kind: ModelKind::Cluster,
            seed: 0,
            train_seconds: 0.0,
            final_loss: f64::NAN,
            loaded: true,
            clean,
            noisy,
        });
    }
    Ok(EvalResults {
        config: cfg.clone(),
        data,
        obs_fields,
        runs,
        no_change,
        data_mean,
        grid,
        trajectory,
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}

/// A deterministic forecast (means fed back), no gradient: (mean, log sigma). Shapes: `[B, H, obs]`.
fn forecast(model: &dyn ForecastModel, history: &Tensor, actions: &Tensor, horizon: usize) -> (Tensor, Option<Tensor>) {
    tch::no_grad(|| {
        let f = model.forecast(history, actions, horizon, ForecastFeedback::Mean);
        (f.mean, f.log_std)
    })
}

/// Window 0 of the held-out set in raw units.
fn sample_trajectory(
    kind: ModelKind,
    p: &ForecastProblem,
    mean: &Tensor,
    log_std: Option<&Tensor>,
    norm: &Normalizer,
) -> TrajectorySample {
    let rows = |t: &Tensor| -> Vec<Vec<f64>> {
        let width = t.size()[1] as usize;
        let flat = Vec::<f64>::try_from(t.to_kind(Kind::Double).contiguous().view(-1)).unwrap_or_default();
        flat.chunks(width.max(1)).map(|c| c.to_vec()).collect()
    };
    TrajectorySample {
        model: kind.name().to_owned(),
        history: rows(&norm.denormalize_obs(&p.history.get(0))),
        truth: rows(&norm.denormalize_obs(&p.targets.get(0))),
        predicted: rows(&norm.denormalize_obs(&mean.get(0))),
        predicted_std: log_std.map(|l| rows(&norm.denormalize_std(&l.get(0).exp()))),
    }
}
