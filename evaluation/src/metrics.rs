//! What the suite measures on a forecast (SPEC section 5).
//!
//! Relative autoregressive error at forecast step k, normalized space:
//!   e_k = sum_{b,d} |o'_{b,k,d} - o_{b,k,d}| / sum_{b,d} |o_{b,k,d}|
//! The sums run over the held-out windows as well as the dimensions (as in the
//! training statistics of [`rwm_learner::world_model_training`]): a per-window ratio explodes
//! on a window whose normalized state is near zero at step k.
//!
//! Calibration at step k: the fraction of true values within mu +- sigma and mu +- 2 sigma
//! (0.68 and 0.95 for a calibrated Gaussian), over windows and dimensions.

use serde::Serialize;
use tch::{Kind, Tensor};

/// Scores of one forecast, per forecast step k = 1 .. H.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ForecastScores {
    /// e_k. Shape: `[H]`.
    pub relative_error: Vec<f64>,
    /// Fraction within 1 sigma, for models with a sigma. Shape: `[H]`.
    pub coverage_1sigma: Option<Vec<f64>>,
    /// Fraction within 2 sigma. Shape: `[H]`.
    pub coverage_2sigma: Option<Vec<f64>>,
}

impl ForecastScores {
    /// Scores `mean` (and `log_std`) against `targets`. Shapes: `[B, H, obs]`.
    pub fn new(mean: &Tensor, log_std: Option<&Tensor>, targets: &Tensor) -> Self {
        tch::no_grad(|| {
            let over_windows_and_dims = [0i64, 2];
            let sum = |t: Tensor| t.sum_dim_intlist(over_windows_and_dims.as_slice(), false, Kind::Float);
            let error = sum((mean - targets).abs()) / (sum(targets.abs()) + 1e-8);
            let coverage = |k: f64| {
                log_std.map(|l| {
                    let within = (targets - mean).abs().le_tensor(&(l.exp() * k)).to_kind(Kind::Float);
                    to_vec(&within.mean_dim(over_windows_and_dims.as_slice(), false, Kind::Float))
                })
            };
            Self { relative_error: to_vec(&error), coverage_1sigma: coverage(1.0), coverage_2sigma: coverage(2.0) }
        })
    }

    /// e averaged over the forecast steps 1 .. H.
    pub fn mean_error(&self) -> f64 {
        mean(&self.relative_error)
    }

    /// e_k at step k (1-based), if forecast that far.
    pub fn error_at(&self, k: usize) -> Option<f64> {
        k.checked_sub(1).and_then(|i| self.relative_error.get(i).copied())
    }
}

/// The mean of `values` (NaN when empty).
pub fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        f64::NAN
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

/// Mean and sample standard deviation (0 for a single value).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let m = mean(values);
    if values.len() < 2 {
        return (m, 0.0);
    }
    let var = values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (values.len() - 1) as f64;
    (m, var.sqrt())
}

fn to_vec(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double)).unwrap_or_default()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn relative_error_and_coverage_by_hand() {
        // B 1, H 2, obs 2: targets [1, -1], [2, 2]; predictions off by 0.5 and 1 per element.
        let targets = Tensor::from_slice(&[1.0f32, -1.0, 2.0, 2.0]).view([1, 2, 2]);
        let mean = Tensor::from_slice(&[1.5f32, -1.5, 3.0, 1.0]).view([1, 2, 2]);
        let log_std = Tensor::full([1, 2, 2], 0.6f64.ln(), (Kind::Float, Device::Cpu));
        let s = ForecastScores::new(&mean, Some(&log_std), &targets);
        assert!((s.relative_error[0] - 0.5).abs() < 1e-6 && (s.relative_error[1] - 0.5).abs() < 1e-6);
        // sigma 0.6: step 1 errors 0.5 are within 1 sigma, step 2 errors 1.0 within 2 sigma only.
        assert_eq!(s.coverage_1sigma.as_ref().unwrap(), &vec![1.0, 0.0]);
        assert_eq!(s.coverage_2sigma.as_ref().unwrap(), &vec![1.0, 1.0]);
        assert_eq!(s.error_at(3), None);
        assert!(ForecastScores::new(&mean, None, &targets).coverage_1sigma.is_none());
        let (m, sd) = mean_std(&[1.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-12 && (sd - 2f64.sqrt()).abs() < 1e-12);
    }
}
