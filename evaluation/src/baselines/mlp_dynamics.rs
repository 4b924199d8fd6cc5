//! MLP dynamics baseline (paper Table S8: 256, 256, ReLU): the next state from the
//! current state and action, o_{t+1} = o_t + f([o_t, a_t]) (residual, like RWM's mean).
//!
//! It has no memory: the warm-up only hands over the last history observation, and an
//! autoregressive forecast feeds each prediction back as the next input. Deterministic:
//! trained with the squared error, it predicts no sigma.

use rwm_nets::mlp::{Activation, Mlp};
use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

use super::{stack_steps, Forecast, ForecastFeedback, ForecastModel};

/// Sizes of the MLP dynamics model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct MlpDynamicsConfig {
    /// Observation width.
    pub(crate) obs_dim: usize,
    /// Action width.
    pub(crate) act_dim: usize,
    /// Hidden layers (default: 256, 256).
    pub(crate) hidden: Vec<usize>,
}

impl MlpDynamicsConfig {
    /// The paper's sizes for the given widths.
    pub(crate) fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { obs_dim, act_dim, hidden: vec![256, 256] }
    }
}

/// o_{t+1} = o_t + MLP([o_t, a_t]).
#[derive(Debug)]
pub(crate) struct MlpDynamics {
    net: Mlp,
}

impl MlpDynamics {
    /// Creates the variables under `path`.
    pub(crate) fn new(path: &nn::Path<'_>, cfg: &MlpDynamicsConfig) -> Self {
        Self { net: Mlp::new(&(path / "mlp"), cfg.obs_dim + cfg.act_dim, &cfg.hidden, cfg.obs_dim, Activation::Relu) }
    }

    /// One step. Shapes: `obs` `[B, obs]`, `act` `[B, act]` -> `[B, obs]`.
    pub(crate) fn step(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        obs + self.net.forward(&Tensor::cat(&[obs, act], 1))
    }
}

impl ForecastModel for MlpDynamics {
    fn forecast(&self, history_obs: &Tensor, actions: &Tensor, horizon: usize, _: ForecastFeedback) -> Forecast {
        let m = history_obs.size()[1];
        let mut obs = history_obs.select(1, m - 1);
        let mut means = Vec::with_capacity(horizon);
        for k in 1..=horizon as i64 {
            // o'_{M+k-1} from o_{M+k-2} (or its prediction) and a_{M+k-2}
            obs = self.step(&obs, &actions.select(1, m + k - 2));
            means.push(obs.shallow_clone());
        }
        let mean = stack_steps(&means);
        Forecast { fed_back: mean.shallow_clone(), mean, log_std: None, aux_loss: None }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn forecast_chains_single_steps() {
        let vs = nn::VarStore::new(Device::Cpu);
        let model =
            MlpDynamics::new(&vs.root(), &MlpDynamicsConfig { hidden: vec![8], ..MlpDynamicsConfig::new(3, 2) });
        let obs = Tensor::randn([4, 2, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([4, 2 + 3 - 1, 2], (Kind::Float, Device::Cpu));
        let f = model.forecast(&obs, &act, 3, ForecastFeedback::Sample);
        assert_eq!(f.mean.size(), [4, 3, 3]);
        let one = model.step(&obs.select(1, 1), &act.select(1, 1));
        let two = model.step(&one, &act.select(1, 2));
        assert!(f.mean.select(1, 1).allclose(&two, 1e-6, 1e-6, false));
        assert!(f.log_std.is_none() && f.aux_loss.is_none());
    }
}
