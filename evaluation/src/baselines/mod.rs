//! World models compared against RWM in the evaluation suite (paper Fig. 4, Table S8),
//! behind one interface, [`ForecastModel`]: warm up on M ground-truth history steps, then
//! predict autoregressively given the actions.
//!
//! - [`mlp_dynamics`]: MLP 256, 256, ReLU; next state from the current state and action.
//! - [`rssm`]: recurrent state-space model (PlaNet / Dreamer): GRU 2 x 256 and a
//!   categorical latent (32 classes per variable).
//! - [`transformer`]: decoder-only transformer, d 64, 8 heads, 2 layers, context 32,
//!   sinusoidal positions.
//! - [`rwm`]: the interface for the Robotic World Model itself ([`rwm_nets::world_model`]).
//!
//! Everything here works in normalized space (o and a standardized with the training
//! data's statistics by the caller), so that the relative autoregressive error (paper
//! Sec. 4) and every model's loss see the same numbers.
//!
//! Indexing, for a window whose first observation is o_0: the history is o_0 .. o_{M-1}
//! with a_0 .. a_{M-1}; forecast step k = 1 .. H predicts o_{M+k-1} and, for k < H, feeds
//! the prediction back with the true action a_{M+k-1}. So `actions` holds
//! a_0 .. a_{M+H-2}, M + H - 1 of them, as the transitions of a replay window do.

pub(crate) mod mlp_dynamics;
pub(crate) mod rssm;
pub(crate) mod rwm;
pub(crate) mod transformer;

use tch::Tensor;

/// What a forecast feeds back into the model at each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ForecastFeedback {
    /// The predicted mean (or the mode of a discrete latent): a deterministic rollout.
    Mean,
    /// A draw from the prediction, reparameterized so that gradients flow through it
    /// (training); deterministic models feed back their mean either way.
    Sample,
}

/// An autoregressive forecast of H steps for a batch of B windows.
#[derive(Debug)]
pub(crate) struct Forecast {
    /// Predicted mean of o_M .. o_{M+H-1}, normalized. Shape: `[B, H, obs]`.
    pub(crate) mean: Tensor,
    /// Predicted log sigma, normalized, for models with a Gaussian output. Shape: `[B, H, obs]`.
    pub(crate) log_std: Option<Tensor>,
    /// What was fed back at each step (the mean or the draw). Shape: `[B, H, obs]`.
    pub(crate) fed_back: Tensor,
    /// A training loss the model adds to the forecast loss (the RSSM's KL and history
    /// reconstruction terms), scalar; `None` for the others.
    pub(crate) aux_loss: Option<Tensor>,
}

/// A world model that warms up on a history and then predicts autoregressively.
pub(crate) trait ForecastModel {
    /// Runs the model over the ground-truth history and predicts `horizon` steps,
    /// feeding its own predictions back (module doc for the indexing).
    ///
    /// Shapes: `history_obs` `[B, M, obs]`, `actions` `[B, >= M + horizon - 1, act]`
    /// (normalized) -> [`Forecast`] with H = `horizon`.
    fn forecast(&self, history_obs: &Tensor, actions: &Tensor, horizon: usize, feedback: ForecastFeedback) -> Forecast;
}

/// Stacks per-step predictions `[B, obs]` into `[B, H, obs]`.
pub(crate) fn stack_steps(steps: &[Tensor]) -> Tensor {
    Tensor::stack(steps, 1)
}
