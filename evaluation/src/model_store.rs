//! Trained models of the suite kept on disk, so that a second evaluation (other noise
//! levels, a longer horizon, more held-out windows) loads them instead of training again.
//!
//! One folder per job under the store, named after the job
//! (`rwm-ar-M32-N8-it500-seed0`), holding `weights.safetensors` (every variable, RWM's
//! normalizer included) and `manifest.json` (the job, the settings that shape the
//! weights, the training data it saw, the training time and final loss). A job whose
//! folder exists is loaded; one whose manifest names other settings or other data is an
//! error that says which, never a silent retrain or a silent mix.

use std::path::PathBuf;

use anyhow::Context as _;
use rwm_learner::replay::Dims;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::config::EvalConfig;
use super::results::DataSummary;
use super::training::{Job, TrainedModel};

const WEIGHTS: &str = "weights.safetensors";
const MANIFEST: &str = "manifest.json";

/// What a stored model was trained on and with.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
struct Manifest {
    /// Model name (`rwm-ar`, `mlp-ar`, ...).
    model: String,
    seed: u64,
    history: usize,
    forecast: usize,
    iterations: usize,
    /// Optimizer settings and network sizes.
    settings: Value,
    /// Robot, task and the training split's size.
    data: Value,
    train_seconds: f64,
    final_loss: f64,
}

/// A folder of trained models.
#[derive(Debug, Clone)]
pub(crate) struct ModelStore {
    dir: PathBuf,
}

impl ModelStore {
    /// The store in `dir` (created on the first save).
    pub(crate) fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The folder of `job`.
    pub(crate) fn folder(&self, job: &Job) -> PathBuf {
        self.dir.join(format!(
            "{}-M{}-N{}-it{}-seed{}",
            job.kind.name(),
            job.history,
            job.forecast,
            job.iterations,
            job.seed
        ))
    }

    /// The stored model of `job`, or `None` when the store has none.
    pub(crate) fn load(
        &self,
        job: &Job,
        cfg: &EvalConfig,
        data: &DataSummary,
        dims: &Dims,
        contact_indices: &[usize],
    ) -> anyhow::Result<Option<TrainedModel>> {
        let folder = self.folder(job);
        if !folder.join(MANIFEST).exists() {
            return Ok(None);
        }
        let path = folder.join(MANIFEST);
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let stored: Manifest = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a model manifest: delete {}", path.display(), folder.display()))?;
        let wanted = manifest(job, cfg, data, 0.0, 0.0);
        for (what, have, want) in
            [("settings", &stored.settings, &wanted.settings), ("training data", &stored.data, &wanted.data)]
        {
            if let Some(diff) = first_difference(have, want) {
                anyhow::bail!(
                    "{} holds a {} trained with other {what} ({diff}): delete that folder or pass another --models-dir",
                    folder.display(),
                    stored.model
                );
            }
        }
        let path = folder.join(WEIGHTS);
        let weights = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let model = TrainedModel::from_weights(
            job,
            cfg,
            dims,
            contact_indices,
            &weights,
            stored.train_seconds,
            stored.final_loss,
        )
        .with_context(|| format!("cannot load the model in {}", folder.display()))?;
        Ok(Some(model))
    }

    /// Writes `model` (trained on `data` with `cfg`) to its folder; returns the folder.
    /// The files go to a temporary folder first, so an interrupted save leaves no half model.
    pub(crate) fn save(&self, model: &TrainedModel, cfg: &EvalConfig, data: &DataSummary) -> anyhow::Result<PathBuf> {
        let folder = self.folder(&model.job);
        let partial = folder.with_extension("partial");
        let _ = std::fs::remove_dir_all(&partial);
        std::fs::create_dir_all(&partial).with_context(|| format!("cannot create {}", partial.display()))?;
        let write = |name: &str, bytes: &[u8]| {
            let path = partial.join(name);
            std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
        };
        write(WEIGHTS, &model.weights_bytes()?)?;
        let m = manifest(&model.job, cfg, data, model.seconds, model.final_loss);
        write(MANIFEST, serde_json::to_string_pretty(&m)?.as_bytes())?;
        let _ = std::fs::remove_dir_all(&folder);
        std::fs::rename(&partial, &folder)
            .with_context(|| format!("cannot move {} to {}", partial.display(), folder.display()))?;
        Ok(folder)
    }
}

fn manifest(job: &Job, cfg: &EvalConfig, data: &DataSummary, train_seconds: f64, final_loss: f64) -> Manifest {
    Manifest {
        model: job.kind.name().to_owned(),
        seed: job.seed,
        history: job.history,
        forecast: job.forecast,
        iterations: job.iterations,
        settings: serde_json::json!({
            "lr": cfg.lr,
            "batch": cfg.batch,
            "weight_decay": cfg.weight_decay,
            "max_grad_norm": cfg.max_grad_norm,
            "sizes": cfg.sizes,
            "rwm": cfg.rwm,
        }),
        data: serde_json::json!({
            "robot": data.robot,
            "task": data.task,
            "train_episodes": data.train_episodes,
            "train_transitions": data.train_transitions,
        }),
        train_seconds,
        final_loss,
    }
}

/// `key: stored vs wanted` for the first leaf where two JSON values differ.
fn first_difference(stored: &Value, wanted: &Value) -> Option<String> {
    match (stored, wanted) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            keys.into_iter().find_map(|k| {
                let (x, y) = (a.get(k).unwrap_or(&Value::Null), b.get(k).unwrap_or(&Value::Null));
                first_difference(x, y).map(|d| if d.contains(": ") { format!("{k}.{d}") } else { format!("{k}: {d}") })
            })
        }
        (a, b) if a == b => None,
        (a, b) => Some(format!("{a} there, {b} now")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_difference_names_its_key_path() {
        let a = serde_json::json!({"lr": 0.001, "sizes": {"rwm_gru_hidden": 64, "mlp": [256, 256]}});
        let b = serde_json::json!({"lr": 0.001, "sizes": {"rwm_gru_hidden": 128, "mlp": [256, 256]}});
        assert_eq!(first_difference(&a, &a), None);
        assert_eq!(first_difference(&a, &b).as_deref(), Some("sizes.rwm_gru_hidden: 64 there, 128 now"));
        let c = serde_json::json!({"lr": 0.003, "sizes": {"rwm_gru_hidden": 64, "mlp": [256, 256]}});
        assert_eq!(first_difference(&a, &c).as_deref(), Some("lr: 0.001 there, 0.003 now"));
    }

    /// A stored loss or learning rate that reads back one unit in the last place off would
    /// make a reloaded model report another loss, or refuse its own settings.
    #[test]
    fn a_manifest_reads_back_bit_for_bit() {
        let awkward = [2.2855587005615234, 0.0009856906946328695, 1.2345678901234568e-300];
        let extremes = [5e-324, f64::MIN_POSITIVE, f64::MAX, f64::MIN, -0.0];
        for (i, x) in awkward.into_iter().chain(extremes).enumerate() {
            let m = Manifest {
                model: "rwm-ar".into(),
                seed: i as u64,
                history: 32,
                forecast: 8,
                iterations: 500,
                settings: serde_json::json!({ "lr": x, "weight_decay": x / 3.0 }),
                data: serde_json::json!({ "robot": "pendulum", "train_transitions": 12_000 }),
                train_seconds: x,
                final_loss: x,
            };
            let back: Manifest = serde_json::from_str(&serde_json::to_string_pretty(&m).unwrap()).unwrap();
            assert_eq!(back.final_loss.to_bits(), x.to_bits(), "final_loss {x:e} came back as {:e}", back.final_loss);
            assert_eq!(back.train_seconds.to_bits(), x.to_bits());
            assert_eq!(first_difference(&back.settings, &m.settings), None, "settings with lr {x:e}");
        }
    }
}
