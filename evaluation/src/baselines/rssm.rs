//! Recurrent state-space model baseline (PlaNet, Hafner et al. 2019; discrete latents as
//! in DreamerV2, Hafner et al. 2021; paper Table S8: GRU 256 x 2 layers, latent 64,
//! categorical prior, 32 categories).
//!
//! State: deterministic h_t (GRU) and stochastic z_t, `latent_vars` categorical
//! variables of `classes` classes each, one-hot (default 2 x 32 = the latent width 64).
//!
//! ```text
//! h_t = GRU([z_{t-1}, a_{t-1}], h_{t-1})        (h_0 = 0)
//! prior      p(z_t | h_t)       = Cat(MLP(h_t))
//! posterior  q(z_t | h_t, o_t)  = Cat(MLP([h_t, o_t]))
//! decoder    o_t = MLP([h_t, z_t])              (mean; unit-variance Gaussian = squared error)
//! ```
//!
//! The warm-up filters the history with the posterior and returns, as
//! [`Forecast::aux_loss`], the history's ELBO terms: reconstruction of o_j plus the
//! balanced KL(q || p) (0.8 on the prior, 0.2 on the posterior, free nats). The forecast
//! then imagines with the prior: z_t drawn from p(z_t | h_t) (straight-through gradients)
//! or its mode, decoded to o_t. Like Dreamer's imagination it does not re-encode its
//! predicted observations; trained with N = 1 this is the usual one-step (teacher-forced)
//! RSSM, with N = 8 it is trained on 8-step latent overshooting, the autoregressive
//! training the paper reports as close to RWM.

use rwm_nets::mlp::{Activation, Mlp};
use serde::{Deserialize, Serialize};
use tch::nn::{self, GRUState, RNN};
use tch::{Kind, Tensor};

use super::{stack_steps, Forecast, ForecastFeedback, ForecastModel};

/// Sizes and loss settings of the RSSM.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct RssmConfig {
    /// Observation width.
    pub(crate) obs_dim: usize,
    /// Action width.
    pub(crate) act_dim: usize,
    /// GRU hidden units (default: 256).
    pub(crate) gru_hidden: usize,
    /// GRU layers (default: 2).
    pub(crate) gru_layers: usize,
    /// Categorical latent variables (default: 2, so that the one-hot latent is 64 wide).
    pub(crate) latent_vars: usize,
    /// Classes per latent variable (default: 32).
    pub(crate) classes: usize,
    /// Hidden units of the prior, posterior and decoder MLPs (default: 256).
    pub(crate) head_hidden: usize,
    /// KL below this many nats per window step is not penalized (default: 1.0).
    pub(crate) free_nats: f64,
    /// Weight of the prior in the balanced KL (default: 0.8, DreamerV2).
    pub(crate) kl_balance: f64,
    /// Share of the uniform distribution mixed into every categorical (default: 0.01).
    pub(crate) uniform_mix: f64,
}

impl RssmConfig {
    /// The paper's sizes for the given widths.
    pub(crate) fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            gru_hidden: 256,
            gru_layers: 2,
            latent_vars: 2,
            classes: 32,
            head_hidden: 256,
            free_nats: 1.0,
            kl_balance: 0.8,
            uniform_mix: 0.01,
        }
    }

    /// Width of the one-hot latent z.
    pub(crate) fn latent_width(&self) -> usize {
        self.latent_vars * self.classes
    }
}

/// The RSSM.
#[derive(Debug)]
pub(crate) struct Rssm {
    cfg: RssmConfig,
    gru: nn::GRU,
    prior: Mlp,
    posterior: Mlp,
    decoder: Mlp,
}

impl Rssm {
    /// Creates the variables under `path`.
    pub(crate) fn new(path: &nn::Path<'_>, cfg: &RssmConfig) -> Self {
        let (h, z) = (cfg.gru_hidden, cfg.latent_width());
        let rnn = nn::RNNConfig { num_layers: cfg.gru_layers as i64, batch_first: true, ..Default::default() };
        let heads = [cfg.head_hidden];
        Self {
            cfg: cfg.clone(),
            gru: nn::gru(path / "gru", (z + cfg.act_dim) as i64, h as i64, rnn),
            prior: Mlp::new(&(path / "prior"), h, &heads, z, Activation::Elu),
            posterior: Mlp::new(&(path / "posterior"), h + cfg.obs_dim, &heads, z, Activation::Elu),
            decoder: Mlp::new(&(path / "decoder"), h + z, &heads, cfg.obs_dim, Activation::Elu),
        }
    }

    /// Log-probabilities of the categoricals, uniform-mixed. Shape: `[B, z]` -> `[B, vars, classes]`.
    fn log_probs(&self, logits: &Tensor) -> Tensor {
        let (vars, classes) = (self.cfg.latent_vars as i64, self.cfg.classes as i64);
        let probs = logits.view([-1, vars, classes]).softmax(2, Kind::Float);
        let mixed = probs * (1.0 - self.cfg.uniform_mix) + self.cfg.uniform_mix / classes as f64;
        mixed.log()
    }

    /// z as one-hot `[B, z]`: a draw with straight-through gradients, or the mode.
    fn draw(&self, log_probs: &Tensor, feedback: ForecastFeedback) -> Tensor {
        let classes = self.cfg.classes as i64;
        let batch = log_probs.size()[0];
        let probs = log_probs.exp();
        let index = match feedback {
            ForecastFeedback::Sample => probs.view([-1, classes]).multinomial(1, true).view([batch, -1]),
            ForecastFeedback::Mean => probs.argmax(2, false),
        };
        let one_hot = index.one_hot(classes).to_kind(Kind::Float);
        // z = onehot + p - sg(p): the value of the one-hot, the gradient of p.
        (one_hot + &probs - probs.detach()).view([batch, -1])
    }

    /// Balanced KL(q || p), summed over variables, floored at the free nats, batch mean.
    fn kl(&self, posterior: &Tensor, prior: &Tensor) -> Tensor {
        let kl = |q: &Tensor, p: &Tensor| (q.exp() * (q - p)).sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float);
        let to_prior = kl(&posterior.detach(), prior);
        let to_posterior = kl(posterior, &prior.detach());
        let balanced = to_prior * self.cfg.kl_balance + to_posterior * (1.0 - self.cfg.kl_balance);
        balanced.clamp_min(self.cfg.free_nats).mean(Kind::Float)
    }

    fn top(&self, state: &GRUState) -> Tensor {
        state.value().get(self.cfg.gru_layers as i64 - 1)
    }
}

impl ForecastModel for Rssm {
    // The ELBO sums stay functional (tch's `+=` is in place).
    #[allow(clippy::assign_op_pattern)]
    fn forecast(&self, history_obs: &Tensor, actions: &Tensor, horizon: usize, feedback: ForecastFeedback) -> Forecast {
        let (batch, m) = (history_obs.size()[0], history_obs.size()[1]);
        let mut state = self.gru.zero_state(batch);
        let mut z = Tensor::zeros([batch, self.cfg.latent_width() as i64], (Kind::Float, history_obs.device()));
        let mut aux = Tensor::zeros([], (Kind::Float, history_obs.device()));

        // Filtering over the history j = 0 .. M-1 with the posterior.
        for j in 0..m {
            if j > 0 {
                state = self.gru.step(&Tensor::cat(&[&z, &actions.select(1, j - 1)], 1), &state);
            }
            let h = self.top(&state);
            let obs = history_obs.select(1, j);
            let prior = self.log_probs(&self.prior.forward(&h));
            let posterior = self.log_probs(&self.posterior.forward(&Tensor::cat(&[&h, &obs], 1)));
            z = self.draw(&posterior, feedback);
            let reconstruction = self.decoder.forward(&Tensor::cat(&[&h, &z], 1));
            // ELBO_j = -|o_j - dec(h_j, z_j)|^2 - KL(q_j || p_j)
            let squared = (reconstruction - &obs).square().sum(Kind::Float) / batch as f64;
            aux = aux + squared + self.kl(&posterior, &prior);
        }

        // Imagination with the prior, k = 1 .. H predicts o_{M+k-1}.
        let mut means = Vec::with_capacity(horizon);
        for k in 1..=horizon as i64 {
            state = self.gru.step(&Tensor::cat(&[&z, &actions.select(1, m + k - 2)], 1), &state);
            let h = self.top(&state);
            z = self.draw(&self.log_probs(&self.prior.forward(&h)), feedback);
            means.push(self.decoder.forward(&Tensor::cat(&[&h, &z], 1)));
        }
        let mean = stack_steps(&means);
        Forecast { fed_back: mean.shallow_clone(), mean, log_std: None, aux_loss: Some(aux / m as f64) }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn shapes_mode_is_deterministic_and_gradients_reach_the_prior() {
        let cfg = RssmConfig { gru_hidden: 16, head_hidden: 16, latent_vars: 2, classes: 4, ..RssmConfig::new(3, 2) };
        let vs = nn::VarStore::new(Device::Cpu);
        let model = Rssm::new(&vs.root(), &cfg);
        let obs = Tensor::randn([5, 4, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([5, 4 + 3 - 1, 2], (Kind::Float, Device::Cpu));
        let a = model.forecast(&obs, &act, 3, ForecastFeedback::Mean);
        let b = model.forecast(&obs, &act, 3, ForecastFeedback::Mean);
        assert_eq!(a.mean.size(), [5, 3, 3]);
        assert!(a.mean.allclose(&b.mean, 0.0, 0.0, false));
        let s = model.forecast(&obs, &act, 3, ForecastFeedback::Sample);
        let loss = s.mean.square().sum(Kind::Float) + s.aux_loss.unwrap();
        assert!(loss.double_value(&[]).is_finite());
        loss.backward();
        let grads = vs.variables();
        let prior = &grads["prior.layer0.weight"];
        assert!(prior.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "straight-through gradient");
    }
}
