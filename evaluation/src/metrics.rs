//! What the suite measures on a forecast (paper Sec. 4: relative autoregressive error).
//!
//! Relative autoregressive error at forecast step k, normalized space:
//!   e_k = sum_{b,d} |o'_{b,k,d} - o_{b,k,d}| / sum_{b,d} |o_{b,k,d}|
//! The sums run over the held-out windows as well as the dimensions (as in the
//! training statistics of [`rwm_learner::world_model_training`]): a per-window ratio explodes
//! on a window whose normalized state is near zero at step k.
//!
//! The release's measure (its `evaluate_system_dynamics`) is a mean of per-window ratios:
//!   r_k = (1/B) sum_b [ sum_d |o'_{b,k,d} - o_{b,k,d}| / sum_d |o_{b,k,d}| ]
//! so a window whose state is near zero weighs as much as any other, and more when it
//! explodes; both are reported, beside the spread of the per-window error
//!   w_b = sum_{k,d} |o'_{b,k,d} - o_{b,k,d}| / sum_{k,d} |o_{b,k,d}|
//! (median, 90th percentile, largest), which shows whether a few windows carry the mean.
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
    pub(crate) coverage_1sigma: Option<Vec<f64>>,
    /// Fraction within 2 sigma. Shape: `[H]`.
    pub coverage_2sigma: Option<Vec<f64>>,
    /// r_k, the release's mean of per-window ratios. Shape: `[H]`.
    pub release_error: Vec<f64>,
    /// The spread of w_b over the windows.
    pub windows: WindowSpread,
    /// Per observation element: the mean of |o' - o| over windows and steps. Shape: `[obs]`.
    pub dim_abs_error: Vec<f64>,
    /// Per observation element: the mean of |o| over windows and steps. Shape: `[obs]`.
    pub(crate) dim_abs_target: Vec<f64>,
}

/// Median, 90th percentile and largest of the per-window errors w_b.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct WindowSpread {
    /// The median w_b.
    pub median: f64,
    /// The 90th percentile (nearest rank).
    pub p90: f64,
    /// The largest w_b.
    pub max: f64,
}

impl WindowSpread {
    /// The spread of `values` (NaN for none).
    pub(crate) fn of(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
        if v.is_empty() {
            return Self { median: f64::NAN, p90: f64::NAN, max: f64::NAN };
        }
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        let median = if v.len() % 2 == 1 { v[v.len() / 2] } else { (v[v.len() / 2 - 1] + v[v.len() / 2]) / 2.0 };
        Self { median, p90: rank(0.9), max: v[v.len() - 1] }
    }
}

impl ForecastScores {
    /// Scores `mean` (and `log_std`) against `targets`. Shapes: `[B, H, obs]`.
    pub(crate) fn new(mean: &Tensor, log_std: Option<&Tensor>, targets: &Tensor) -> Self {
        tch::no_grad(|| {
            let over_windows_and_dims = [0i64, 2];
            let sum = |t: Tensor| t.sum_dim_intlist(over_windows_and_dims.as_slice(), false, Kind::Float);
            let (abs_error, abs_target) = ((mean - targets).abs(), targets.abs());
            let error = sum(abs_error.shallow_clone()) / (sum(abs_target.shallow_clone()) + 1e-8);
            let coverage = |k: f64| {
                log_std.map(|l| {
                    let within = (targets - mean).abs().le_tensor(&(l.exp() * k)).to_kind(Kind::Float);
                    to_vec(&within.mean_dim(over_windows_and_dims.as_slice(), false, Kind::Float))
                })
            };
            let per_window_step = abs_error.sum_dim_intlist(2, false, Kind::Float)
                / (abs_target.sum_dim_intlist(2, false, Kind::Float) + 1e-8);
            let release = per_window_step.mean_dim(0, false, Kind::Float);
            let per_window = abs_error.sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float)
                / (abs_target.sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float) + 1e-8);
            Self {
                relative_error: to_vec(&error),
                coverage_1sigma: coverage(1.0),
                coverage_2sigma: coverage(2.0),
                release_error: to_vec(&release),
                windows: WindowSpread::of(&to_vec(&per_window)),
                dim_abs_error: to_vec(&abs_error.mean_dim([0i64, 1].as_slice(), false, Kind::Float)),
                dim_abs_target: to_vec(&abs_target.mean_dim([0i64, 1].as_slice(), false, Kind::Float)),
            }
        })
    }

    /// Over the elements `offset .. offset + size` (one observation field), all steps:
    /// (relative error sum|o' - o| / sum|o|, the field's share of the whole error sum).
    pub fn field_error(&self, offset: usize, size: usize) -> (f64, f64) {
        let part = |v: &[f64]| v.iter().skip(offset).take(size).sum::<f64>();
        let (err, scale) = (part(&self.dim_abs_error), part(&self.dim_abs_target));
        let total: f64 = self.dim_abs_error.iter().sum();
        (err / scale.max(1e-12), err / total.max(1e-12))
    }

    /// r averaged over the forecast steps 1 .. H.
    pub(crate) fn mean_release_error(&self) -> f64 {
        mean(&self.release_error)
    }

    /// r_k at step k (1-based), if forecast that far.
    pub(crate) fn release_error_at(&self, k: usize) -> Option<f64> {
        k.checked_sub(1).and_then(|i| self.release_error.get(i).copied())
    }

    /// e averaged over the forecast steps 1 .. H.
    pub fn mean_error(&self) -> f64 {
        mean(&self.relative_error)
    }

    /// e_k at step k (1-based), if forecast that far.
    pub(crate) fn error_at(&self, k: usize) -> Option<f64> {
        k.checked_sub(1).and_then(|i| self.relative_error.get(i).copied())
    }
}

/// The mean of `values` (NaN when empty).
pub(crate) fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        f64::NAN
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

/// Mean and sample standard deviation (0 for a single value).
pub(crate) fn mean_std(values: &[f64]) -> (f64, f64) {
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
    fn the_release_ratio_weighs_every_window_alike() {
        // B 2, H 1, obs 1: window 0 is large and exact, window 1 is small and off by 100 %.
        let targets = Tensor::from_slice(&[10.0f32, 0.1]).view([2, 1, 1]);
        let mean = Tensor::from_slice(&[10.0f32, 0.2]).view([2, 1, 1]);
        let s = ForecastScores::new(&mean, None, &targets);
        // Ours: 0.1 / 10.1; the release's: (0 + 1) / 2.
        assert!((s.relative_error[0] - 0.1 / 10.1).abs() < 1e-5, "{:?}", s.relative_error);
        assert!((s.release_error[0] - 0.5).abs() < 1e-5, "{:?}", s.release_error);
        assert!((s.windows.max - 1.0).abs() < 1e-5 && s.windows.median > 0.49, "{:?}", s.windows);
        // One element: all the error is there, and its ratio is ours.
        let (rel, share) = s.field_error(0, 1);
        assert!((rel - 0.1 / 10.1).abs() < 1e-5 && (share - 1.0).abs() < 1e-9);
        let w = WindowSpread::of(&[5.0, 1.0, 3.0, 2.0, 4.0, 6.0, 7.0, 8.0, 9.0, 100.0]);
        assert_eq!((w.median, w.p90, w.max), (5.5, 9.0, 100.0));
    }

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
        // One window: the release's ratio equals ours, and the window spread is that window.
        assert!((s.release_error[1] - 0.5).abs() < 1e-6 && (s.windows.median - 0.5).abs() < 1e-6);
        let (m, sd) = mean_std(&[1.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-12 && (sd - 2f64.sqrt()).abs() < 1e-12);
    }
}
