//! The world model a cluster's learner trained online (`rwm launch`), loaded from one of
//! its checkpoints and scored next to the models the suite trains (`--learner-checkpoint`):
//! how far ahead does the model the policy was trained in stay accurate?
//!
//! The learner's model normalizes with the statistics of its own replay buffer, the suite
//! with those of its training split; this wrapper translates. In the suite's normalized
//! space (x_s = (x - m_s) / s_s) in, the model's (x_l = (x - m_l) / s_l) inside:
//!   x_l = (x_s * s_s + m_s - m_l) / s_l,
//! and back for the prediction: mu_s = (mu_l * s_l + m_l - m_s) / s_s,
//! log sigma_s = log sigma_l + ln s_l - ln s_s.

use std::path::Path;

use anyhow::Context as _;
use rwm_learner::replay::Dims;
use rwm_learner::runner::Mbpo;
use rwm_learner::world_model_training::WorldModelTrainer;
use tch::{Device, Tensor};

use super::normalizer::Normalizer;
use crate::baselines::{Forecast, ForecastFeedback, ForecastModel};

/// A learner checkpoint's world model behind the suite's normalization.
pub(crate) struct ClusterModel {
    trainer: WorldModelTrainer,
    suite_obs: (Tensor, Tensor),
    suite_act: (Tensor, Tensor),
    model_obs: (Tensor, Tensor),
}

impl ClusterModel {
    /// Loads the world model of the checkpoint `path` (a `ckpt-*` folder, or a checkpoint
    /// folder of a run, whose newest checkpoint is taken) onto `device` (the suite's).
    pub(crate) fn load(path: &Path, norm: &Normalizer, dims: &Dims, device: Device) -> anyhow::Result<Self> {
        let ckpt = if path.join("world_model").is_dir() {
            path.to_owned()
        } else {
            Mbpo::latest_checkpoint(path).with_context(|| {
                format!(
                    "{} holds no learner checkpoint (a folder with manifest.json and world_model/): pass a run's checkpoints folder or one ckpt-* folder in it",
                    path.display()
                )
            })?
        };
        let trainer = WorldModelTrainer::load(&ckpt.join("world_model"), device)
            .with_context(|| format!("cannot load the learner's world model from {}", ckpt.display()))?;
        let cfg = trainer.model().config();
        anyhow::ensure!(
            cfg.obs_dim == dims.obs && cfg.act_dim == dims.act,
            "the world model in {} is for observations {} / actions {}, the dataset has {} / {}: evaluate it on data of the robot it was trained on",
            ckpt.display(),
            cfg.obs_dim,
            cfg.act_dim,
            dims.obs,
            dims.act
        );
        let model = trainer.model();
        let obs_mean = model.denormalize_obs(&Tensor::zeros([dims.obs as i64], (tch::Kind::Float, device)));
        let obs_std = model.denormalize_obs(&Tensor::ones([dims.obs as i64], (tch::Kind::Float, device))) - &obs_mean;
        Ok(Self {
            suite_obs: norm.obs_statistics(),
            suite_act: norm.act_statistics(),
            model_obs: (obs_mean, obs_std),
            trainer,
        })
    }

    fn to_model_obs(&self, x: &Tensor) -> Tensor {
        self.trainer.model().normalize_obs(&(x * &self.suite_obs.1 + &self.suite_obs.0))
    }

    fn to_suite_obs(&self, x: &Tensor) -> Tensor {
        (x * &self.model_obs.1 + &self.model_obs.0 - &self.suite_obs.0) / &self.suite_obs.1
    }
}

impl ForecastModel for ClusterModel {
    fn forecast(&self, history_obs: &Tensor, actions: &Tensor, horizon: usize, feedback: ForecastFeedback) -> Forecast {
        let model = self.trainer.model();
        let raw_actions = actions * &self.suite_act.1 + &self.suite_act.0;
        let f = model.forecast(&self.to_model_obs(history_obs), &model.normalize_act(&raw_actions), horizon, feedback);
        let log_scale = self.model_obs.1.log() - self.suite_obs.1.log();
        Forecast {
            mean: self.to_suite_obs(&f.mean),
            log_std: f.log_std.map(|l| l + log_scale),
            fed_back: self.to_suite_obs(&f.fed_back),
            aux_loss: None,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::test_data::linear_system;
    use rwm_learner::world_model_training::TrainConfig;
    use rwm_nets::world_model::WorldModelConfig;
    use tch::Kind;

    /// Through the wrapper, in the suite's normalization, the model predicts what it
    /// predicts on raw inputs with its own: the same raw mean and the same raw sigma.
    #[test]
    fn the_wrapper_translates_between_the_two_normalizations() {
        tch::manual_seed(3);
        let model_cfg =
            WorldModelConfig { gru_hidden: 8, gru_layers: 1, head_hidden: 8, ..WorldModelConfig::new(1, 1, 0, vec![]) };
        let mut trainer = WorldModelTrainer::new(TrainConfig::default(), model_cfg, Device::Cpu).unwrap();
        trainer.set_normalization_from(&linear_system(1.0)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        trainer.save(&dir.path().join("world_model")).unwrap();

        // The suite's statistics come from other data (3x the scale).
        let suite_data = linear_system(3.0);
        let suite = Normalizer::new(&suite_data.observation_statistics().unwrap(), Device::Cpu);
        let wrapped = ClusterModel::load(dir.path(), &suite, &suite_data.dims().unwrap(), Device::Cpu).unwrap();

        let history = Tensor::randn([2, 3, 1], (Kind::Float, Device::Cpu)) * 2.0;
        let actions = Tensor::randn([2, 3 + 4 - 1, 1], (Kind::Float, Device::Cpu));
        let through = wrapped.forecast(&suite.obs(&history), &suite.act(&actions), 4, ForecastFeedback::Mean);
        let model = wrapped.trainer.model();
        let direct =
            model.forecast(&model.normalize_obs(&history), &model.normalize_act(&actions), 4, ForecastFeedback::Mean);
        let raw_through = suite.denormalize_obs(&through.mean);
        let raw_direct = model.denormalize_obs(&direct.mean);
        assert!(raw_through.allclose(&raw_direct, 1e-4, 1e-5, false), "{raw_through} vs {raw_direct}");
        let sigma_through = suite.denormalize_std(&through.log_std.unwrap().exp());
        let sigma_direct = model.denormalize_obs(&direct.log_std.unwrap().exp())
            - model.denormalize_obs(&Tensor::zeros([1], (Kind::Float, Device::Cpu)));
        assert!(sigma_through.allclose(&sigma_direct, 1e-4, 1e-5, false), "{sigma_through} vs {sigma_direct}");
        // And the two normalizations do differ, so the test can fail.
        assert!(!suite.obs(&history).allclose(&model.normalize_obs(&history), 1e-3, 1e-3, false));
    }

    #[test]
    fn a_folder_without_a_checkpoint_is_named_in_the_error() {
        let data = linear_system(1.0);
        let norm = Normalizer::new(&data.observation_statistics().unwrap(), Device::Cpu);
        let empty = tempfile::tempdir().unwrap();
        let err =
            ClusterModel::load(empty.path(), &norm, &data.dims().unwrap(), Device::Cpu).err().unwrap().to_string();
        assert!(err.contains("holds no learner checkpoint"), "{err}");
    }
}
