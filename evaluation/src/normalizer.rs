//! The data statistics every model of the suite sees its inputs through, and replay
//! windows as normalized tensors cut into history, actions and targets.

use rwm_learner::replay::{ObservationStatistics, Windows};
use tch::{Device, Tensor};

/// Standard deviations are floored at this (RWM's `min_normalizer_std` default), so that
/// the suite and RWM's own normalizer agree on every element.
pub(crate) const MIN_STD: f32 = 1e-3;

/// x_n = (x - mean) / std for observations and actions. Shapes: `[obs]`, `[act]`.
#[derive(Debug)]
pub(crate) struct Normalizer {
    obs_mean: Tensor,
    obs_std: Tensor,
    act_mean: Tensor,
    act_std: Tensor,
}

impl Normalizer {
    /// From the training data's statistics.
    pub(crate) fn new(s: &ObservationStatistics, device: Device) -> Self {
        let t = |v: &[f32]| Tensor::from_slice(v).to_device(device);
        let floor = |v: &[f32]| v.iter().map(|x| x.max(MIN_STD)).collect::<Vec<_>>();
        Self {
            obs_mean: t(&s.obs_mean),
            obs_std: t(&floor(&s.obs_std)),
            act_mean: t(&s.act_mean),
            act_std: t(&floor(&s.act_std)),
        }
    }

    /// Normalized observations. Shape: `[..., obs]`.
    pub(crate) fn obs(&self, raw: &Tensor) -> Tensor {
        (raw - &self.obs_mean) / &self.obs_std
    }

    /// Raw observations from normalized ones. Shape: `[..., obs]`.
    pub(crate) fn denormalize_obs(&self, normalized: &Tensor) -> Tensor {
        normalized * &self.obs_std + &self.obs_mean
    }

    /// Normalized standard deviation to raw units. Shape: `[..., obs]`.
    pub(crate) fn denormalize_std(&self, normalized: &Tensor) -> Tensor {
        normalized * &self.obs_std
    }

    /// (mean, std) of the observations. Shapes: `[obs]`.
    pub(crate) fn obs_statistics(&self) -> (Tensor, Tensor) {
        (self.obs_mean.shallow_clone(), self.obs_std.shallow_clone())
    }

    /// (mean, std) of the actions. Shapes: `[act]`.
    pub(crate) fn act_statistics(&self) -> (Tensor, Tensor) {
        (self.act_mean.shallow_clone(), self.act_std.shallow_clone())
    }

    /// Normalized actions. Shape: `[..., act]`.
    pub(crate) fn act(&self, raw: &Tensor) -> Tensor {
        (raw - &self.act_mean) / &self.act_std
    }
}

/// A batch of windows of L transitions, normalized.
#[derive(Debug)]
pub(crate) struct WindowTensors {
    /// o_j. Shape: `[B, L, obs]`.
    pub(crate) obs: Tensor,
    /// a_j. Shape: `[B, L, act]`.
    pub(crate) act: Tensor,
    /// o_{j+1}. Shape: `[B, L, obs]`.
    pub(crate) next_obs: Tensor,
}

/// One forecast problem cut from windows: warm up on `history`, predict `targets`.
#[derive(Debug)]
pub(crate) struct ForecastProblem {
    /// o_{s-M} .. o_{s-1}. Shape: `[B, M, obs]`.
    pub(crate) history: Tensor,
    /// a_{s-M} .. a_{s+H-2}. Shape: `[B, M + H - 1, act]`.
    pub(crate) actions: Tensor,
    /// o_s .. o_{s+H-1}. Shape: `[B, H, obs]`.
    pub(crate) targets: Tensor,
}

impl WindowTensors {
    /// Moves `w` to `device`, normalized.
    pub(crate) fn new(w: &Windows, norm: &Normalizer, device: Device) -> Self {
        let (b, l) = (w.batch as i64, w.len as i64);
        let t = |v: &[f32], width: usize| Tensor::from_slice(v).view([b, l, width as i64]).to_device(device);
        Self {
            obs: norm.obs(&t(&w.obs, w.obs_dim)),
            act: norm.act(&t(&w.action, w.act_dim)),
            next_obs: norm.obs(&t(&w.next_obs, w.obs_dim)),
        }
    }

    /// Transitions per window.
    pub(crate) fn len(&self) -> usize {
        self.obs.size()[1] as usize
    }

    /// The forecast from origin `s` (the first predicted observation is o_s) with the
    /// last `m` history steps and `h` forecast steps; needs m <= s and s + h - 1 <= L.
    pub(crate) fn problem(&self, s: usize, m: usize, h: usize) -> anyhow::Result<ForecastProblem> {
        anyhow::ensure!(
            m <= s && s + h - 1 <= self.len(),
            "a forecast from step {s} with history {m} and horizon {h} needs windows of {} transitions, these have {}",
            s + h - 1,
            self.len()
        );
        let (s, m, h) = (s as i64, m as i64, h as i64);
        Ok(ForecastProblem {
            history: self.obs.narrow(1, s - m, m),
            actions: self.act.narrow(1, s - m, m + h - 1),
            targets: self.next_obs.narrow(1, s - 1, h),
        })
    }
}
