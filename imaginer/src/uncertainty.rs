//! RWM-U's uncertainty penalty relative to the data (Li, Krause, Hutter, "Uncertainty-Aware
//! Robotic World Model Makes Offline Model-Based Reinforcement Learning Work on Real
//! Robots", 2025, eq. 5: r - lambda u, u the ensemble heads' disagreement).
//!
//! A raw penalty lambda u charges every imagined step, also on states the data covers
//! well, where u is small but not 0: with lambda = 1 on the quadruped it cost about 0.02 per
//! step, twice the task's own reward, and ending episodes early paid. So u is measured
//! where the model is on real data, at the first prediction after each real start history
//! (every input real), and [`DataUncertainty::penalty`] charges only what an imagined step
//! has beyond that level; an imagined episode whose u leaves the data's range by a factor
//! ([`DataUncertainty::out_of_range`]) is stopped there, as a time-out: past that point the
//! model's forecasts say nothing about the robot.

/// u on real data: its mean and its 95th percentile over the start histories of a request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DataUncertainty {
    /// Mean u.
    pub level: f64,
    /// 95th percentile of u.
    pub high: f64,
}

impl DataUncertainty {
    /// From the disagreement at each real start history; `None` without any (or with a
    /// non-finite one, which no bound can be made of).
    pub fn of(u: &[f32]) -> Option<Self> {
        if u.is_empty() || u.iter().any(|x| !x.is_finite()) {
            return None;
        }
        let mut sorted: Vec<f64> = u.iter().map(|&x| f64::from(x)).collect();
        sorted.sort_by(f64::total_cmp);
        let level = sorted.iter().sum::<f64>() / sorted.len() as f64;
        let at = ((sorted.len() - 1) as f64 * 0.95).round() as usize;
        Some(DataUncertainty { level, high: sorted[at] })
    }

    /// What an imagined step with disagreement `u` loses: lambda (u - level)+ when
    /// `relative`, else lambda u (the paper's).
    pub fn penalty(&self, u: f64, lambda: f64, relative: bool) -> f64 {
        match relative {
            true => lambda * (u - self.level).max(0.0),
            false => lambda * u,
        }
    }

    /// Whether `u` is beyond `factor` times the data's 95th percentile (never for a
    /// factor of 0, the setting's "off").
    pub fn out_of_range(&self, u: f64, factor: f64) -> bool {
        factor > 0.0 && u > factor * self.high
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_and_range_come_from_the_data() {
        let u: Vec<f32> = (1..=100).map(|i| i as f32 / 100.0).collect();
        let d = DataUncertainty::of(&u).unwrap();
        assert!((d.level - 0.505).abs() < 1e-6, "{d:?}");
        assert!((d.high - 0.95).abs() < 0.011, "{d:?}");
        assert_eq!(DataUncertainty::of(&[]), None);
        assert_eq!(DataUncertainty::of(&[0.1, f32::NAN]), None);
        let one = DataUncertainty::of(&[0.2]).unwrap();
        assert_eq!((one.level, one.high), (f64::from(0.2f32), f64::from(0.2f32)));
    }

    #[test]
    fn the_relative_penalty_charges_only_what_is_beyond_the_data() {
        let d = DataUncertainty { level: 0.02, high: 0.05 };
        assert_eq!(d.penalty(0.01, 1.0, true), 0.0, "below the data's level: free");
        assert_eq!(d.penalty(0.02, 1.0, true), 0.0);
        assert!((d.penalty(0.07, 2.0, true) - 0.1).abs() < 1e-12);
        assert!((d.penalty(0.01, 1.0, false) - 0.01).abs() < 1e-12, "the paper's: all of it");
    }

    #[test]
    fn an_episode_stops_only_beyond_the_factor_of_the_datas_range() {
        let d = DataUncertainty { level: 0.02, high: 0.05 };
        assert!(!d.out_of_range(0.09, 2.0));
        assert!(d.out_of_range(0.11, 2.0));
        assert!(!d.out_of_range(1e9, 0.0), "0 is off");
    }
}
