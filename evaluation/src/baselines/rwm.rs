//! [`ForecastModel`] for the Robotic World Model: inner autoregression over the history
//! with the fused GRU kernel ([`WorldModel::warm_up_normalized`]), then the outer
//! autoregression one GRU step at a time ([`WorldModel::step_normalized`]).

use rwm_nets::world_model::WorldModel;
use tch::Tensor;

use super::{stack_steps, Forecast, ForecastFeedback, ForecastModel};

impl ForecastModel for WorldModel {
    fn forecast(&self, history_obs: &Tensor, actions: &Tensor, horizon: usize, feedback: ForecastFeedback) -> Forecast {
        let m = history_obs.size()[1];
        let (mut pred, mut hidden) = self.warm_up_normalized(history_obs, &actions.narrow(1, 0, m));
        let (mut means, mut log_stds, mut fed) = (Vec::new(), Vec::new(), Vec::new());
        for k in 1..=horizon as i64 {
            // o' = mu + sigma * eps, or mu
            let drawn = self.sample_normalized(&pred, feedback == ForecastFeedback::Mean);
            means.push(pred.mean_normalized.shallow_clone());
            log_stds.push(pred.log_std_normalized.shallow_clone());
            fed.push(drawn.shallow_clone());
            if k < horizon as i64 {
                // Feed o'_{M+k-1} back with the true action a_{M+k-1}.
                let (next, h) = self.step_normalized(&drawn, &actions.select(1, m + k - 1), &hidden);
                pred = next;
                hidden = h;
            }
        }
        Forecast {
            mean: stack_steps(&means),
            log_std: Some(stack_steps(&log_stds)),
            fed_back: stack_steps(&fed),
            aux_loss: None,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rwm_nets::world_model::WorldModelConfig;
    use tch::{nn, Device, Kind};

    #[test]
    fn forecast_matches_warm_up_then_steps() {
        let cfg = WorldModelConfig {
            gru_hidden: 16,
            gru_layers: 2,
            head_hidden: 8,
            ..WorldModelConfig::new(3, 2, 0, vec![])
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &cfg).unwrap();
        let obs = Tensor::randn([4, 5, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([4, 5 + 6 - 1, 2], (Kind::Float, Device::Cpu));
        let f = model.forecast(&obs, &act, 6, ForecastFeedback::Mean);
        assert_eq!(f.mean.size(), [4, 6, 3]);
        assert_eq!(f.log_std.as_ref().unwrap().size(), [4, 6, 3]);
        assert!(f.fed_back.allclose(&f.mean, 0.0, 0.0, false));
        // Step 2 by hand: warm up, feed the first mean back with a_M.
        let (p1, h) = model.warm_up_normalized(&obs, &act.narrow(1, 0, 5));
        let (p2, _) = model.step_normalized(&p1.mean_normalized, &act.select(1, 5), &h);
        assert!(f.mean.select(1, 1).allclose(&p2.mean_normalized, 1e-5, 1e-5, false));
        let s = model.forecast(&obs, &act, 6, ForecastFeedback::Sample);
        assert!(!s.fed_back.allclose(&s.mean, 1e-6, 1e-6, false), "a draw differs from the mean");
    }
}
