//! Training of the baseline world models (MLP, RSSM, transformer) with the same windows,
//! horizons, optimizer and observation loss as RWM's trainer
//! ([`rwm_learner::world_model_training`]), through the [`ForecastModel`] interface.
//!
//! One step on windows of M + N observations:
//! 1. warm up on the M ground-truth history steps;
//! 2. forecast N steps, feeding back draws o' = mu + sigma * eps (reparameterized) for a
//!    model with a Gaussian output, its mean otherwise (N = 1 is teacher forcing);
//! 3. L = (1/N) sum_k L_o(k) + aux, one AdamW step, where L_o is the Gaussian NLL in
//!    normalized space for a model with sigma and the squared error (a unit-variance
//!    Gaussian) for one without; aux is the model's own term (the RSSM's ELBO over the history).

use rwm_learner::replay::Windows;
use rwm_learner::world_model_training::adamw::AdamW;
use tch::nn::{self, VarStore};
use tch::{Device, Kind};

use super::normalizer::{Normalizer, WindowTensors};
use crate::baselines::{ForecastFeedback, ForecastModel};

/// ln(2 pi) / 2.
const HALF_LN_TWO_PI: f64 = 0.918_938_533_204_672_8;

/// Settings of one baseline's training.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct BaselineTrainConfig {
    /// History horizon M.
    pub(crate) history: usize,
    /// Forecast horizon N (1: teacher forcing).
    pub(crate) forecast: usize,
    /// AdamW learning rate.
    pub(crate) lr: f64,
    /// AdamW decoupled weight decay.
    pub(crate) weight_decay: f64,
    /// Global gradient-norm clip.
    pub(crate) max_grad_norm: Option<f64>,
}

/// Owns a baseline model, its variables and its optimizer.
pub(crate) struct BaselineTrainer {
    cfg: BaselineTrainConfig,
    device: Device,
    vs: VarStore,
    model: Box<dyn ForecastModel>,
    opt: AdamW,
}

impl std::fmt::Debug for BaselineTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BaselineTrainer").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl BaselineTrainer {
    /// A trainer for the model `build` creates under the VarStore's root.
    pub(crate) fn new(
        cfg: BaselineTrainConfig,
        device: Device,
        build: impl FnOnce(&nn::Path<'_>) -> anyhow::Result<Box<dyn ForecastModel>>,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(cfg.history >= 1 && cfg.forecast >= 1, "history and forecast must be at least 1");
        let vs = VarStore::new(device);
        let model = build(&vs.root())?;
        let opt = AdamW::new(&vs, cfg.lr, cfg.weight_decay);
        Ok(Self { cfg, device, vs, model, opt })
    }

    /// The model.
    pub(crate) fn model(&self) -> &dyn ForecastModel {
        self.model.as_ref()
    }

    /// The model's variables as safetensors bytes.
    pub(crate) fn weights_bytes(&self) -> anyhow::Result<Vec<u8>> {
        rwm_nets::weights::to_safetensors(&self.vs)
    }

    /// Replaces the model's variables with those of [`Self::weights_bytes`] (same architecture).
    pub(crate) fn load_weights(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        rwm_nets::weights::load_safetensors(&mut self.vs, bytes)
    }

    /// Transitions per training window: M + N - 1.
    pub(crate) fn window_len(&self) -> usize {
        self.cfg.history + self.cfg.forecast - 1
    }

    /// Steps 1-3 of the module doc; returns the loss.
    pub(crate) fn train_step(&mut self, windows: &Windows, norm: &Normalizer) -> anyhow::Result<f64> {
        let (m, n) = (self.cfg.history, self.cfg.forecast);
        let w = WindowTensors::new(windows, norm, self.device);
        let p = w.problem(m, m, n)?;
        let f = self.model.forecast(&p.history, &p.actions, n, ForecastFeedback::Sample);
        let batch_steps = (windows.batch * n) as f64;
        let obs_loss = match &f.log_std {
            // L_o = sum_d [ (o - mu)^2 / (2 sigma^2) + log sigma ] + const
            Some(log_std) => {
                let z = (&p.targets - &f.mean) * (-log_std).exp();
                (z.square() * 0.5 + log_std + HALF_LN_TWO_PI).sum(Kind::Float) / batch_steps
            }
            // L_o = sum_d (mu - o)^2
            None => (&f.mean - &p.targets).square().sum(Kind::Float) / batch_steps,
        };
        let loss = match &f.aux_loss {
            Some(aux) => obs_loss + aux,
            None => obs_loss,
        };
        self.opt.zero_grad();
        loss.backward();
        if let Some(max) = self.cfg.max_grad_norm {
            self.opt.clip_grad_norm(max);
        }
        self.opt.step();
        let value = loss.double_value(&[]);
        anyhow::ensure!(value.is_finite(), "baseline training diverged: loss {value}; lower --lr");
        Ok(value)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::baselines::mlp_dynamics::{MlpDynamics, MlpDynamicsConfig};
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    #[test]
    fn autoregressive_mlp_learns_a_linear_system() {
        tch::manual_seed(0);
        let replay = super::super::test_data::linear_system(1.0);
        let norm = Normalizer::new(&replay.observation_statistics().unwrap(), Device::Cpu);
        let cfg = BaselineTrainConfig { history: 2, forecast: 4, lr: 3e-3, weight_decay: 0.0, max_grad_norm: None };
        let mut trainer = BaselineTrainer::new(cfg, Device::Cpu, |p| {
            Ok(Box::new(MlpDynamics::new(p, &MlpDynamicsConfig { hidden: vec![32], ..MlpDynamicsConfig::new(1, 1) })))
        })
        .unwrap();
        let mut rng = StdRng::seed_from_u64(0);
        let first = trainer.train_step(&replay.sample_windows(64, 5, &mut rng).unwrap(), &norm).unwrap();
        let mut last = first;
        for _ in 0..300 {
            last = trainer.train_step(&replay.sample_windows(64, 5, &mut rng).unwrap(), &norm).unwrap();
        }
        assert!(last < 0.05 * first, "loss {first} -> {last}");
    }
}
