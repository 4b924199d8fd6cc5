//! [`RobotShift`]: the same robot with other physics, a stand-in for the gap between a
//! simulator and the real robot it models.
//!
//! Offline model-based RL is meant for logs of a real robot (RWM-U, arXiv 2504.16680,
//! section V: 800 k simulated + 200 k real transitions). Without one, a shifted simulator
//! plays "the real robot": slipperier feet, a heavier base, softer and weaker motors and a
//! control step of delay, the gaps a sim-to-real transfer meets. Its recordings have the
//! nominal robot's spec, so both mix in one dataset, and a policy is judged on both.

use std::fmt;
use std::str::FromStr;

use crate::error::ActorError;

/// Contact friction of a robot whose episodes do not draw their own (rapier's and the
/// MuJoCo bridge's default).
pub(crate) const NOMINAL_FRICTION: f32 = 0.5;

/// How a shifted robot differs from the nominal one. The default changes nothing.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotShift {
    /// Factor on the contact friction coefficient (the nominal one, or the episode's
    /// randomized one).
    pub friction: f32,
    /// Mass added to the floating base (kg), on top of any randomized mass.
    pub added_mass_kg: f32,
    /// Factor on every actuator's Kp and Kd.
    pub motor_gain: f32,
    /// Factor on every actuator's effort limit.
    pub effort: f32,
    /// Control steps between an action and the joint targets it sets (0: none).
    pub latency_steps: u32,
}

impl Default for RobotShift {
    fn default() -> Self {
        Self { friction: 1.0, added_mass_kg: 0.0, motor_gain: 1.0, effort: 1.0, latency_steps: 0 }
    }
}

/// The most control steps of latency a shift may add (0.2 s at 50 Hz).
const MAX_LATENCY_STEPS: u32 = 10;

impl RobotShift {
    /// The stand-in for "the real robot" that `--shift real` names: feet at 0.7 of the
    /// friction, 3 kg more on the base, motors at 0.85 of their gains and effort, and one
    /// control step (20 ms) of actuation delay.
    pub const REAL: RobotShift =
        RobotShift { friction: 0.7, added_mass_kg: 3.0, motor_gain: 0.85, effort: 0.85, latency_steps: 1 };

    /// Whether this is the nominal robot.
    pub fn is_nominal(&self) -> bool {
        *self == Self::default()
    }

    /// Whether the contact physics (friction, base mass) differ from the nominal robot's.
    pub(crate) fn shifts_contacts(&self) -> bool {
        self.friction != 1.0 || self.added_mass_kg != 0.0
    }

    /// Checks every value, naming the bad one and its range.
    pub fn checked(self) -> Result<Self, ActorError> {
        let factor = |name: &str, v: f32| {
            if v.is_finite() && v > 0.0 && v <= 5.0 {
                Ok(())
            } else {
                Err(ActorError::Config(format!("robot shift {name} = {v}: give a factor in (0, 5]")))
            }
        };
        factor("friction", self.friction)?;
        factor("motor_gain", self.motor_gain)?;
        factor("effort", self.effort)?;
        if !(self.added_mass_kg.is_finite() && self.added_mass_kg.abs() <= 100.0) {
            return Err(ActorError::Config(format!(
                "robot shift added_mass_kg = {}: give a mass in [-100, 100] kg",
                self.added_mass_kg
            )));
        }
        if self.latency_steps > MAX_LATENCY_STEPS {
            return Err(ActorError::Config(format!(
                "robot shift latency_steps = {}: give at most {MAX_LATENCY_STEPS} control steps",
                self.latency_steps
            )));
        }
        Ok(self)
    }
}

impl fmt::Display for RobotShift {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_nominal() {
            return f.write_str("nominal");
        }
        write!(
            f,
            "friction={},mass={},gain={},effort={},latency={}",
            self.friction, self.added_mass_kg, self.motor_gain, self.effort, self.latency_steps
        )
    }
}

impl FromStr for RobotShift {
    type Err = ActorError;

    /// `nominal`, `real` ([`RobotShift::REAL`]), or `key=value` pairs separated by commas,
    /// keys `friction`, `mass` (kg), `gain`, `effort`, `latency` (control steps); a key left
    /// out keeps its nominal value.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: String| {
            ActorError::Config(format!(
                "robot shift {s:?}: {why}; give `nominal`, `real` or e.g. `friction=0.7,mass=3,gain=0.85,effort=0.85,latency=1`"
            ))
        };
        match s.trim() {
            "nominal" | "" => return Ok(Self::default()),
            "real" => return Ok(Self::REAL),
            _ => {}
        }
        let mut shift = Self::default();
        for pair in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (key, value) = pair.split_once('=').ok_or_else(|| bad(format!("{pair:?} is not key=value")))?;
            let number: f32 = value.trim().parse().map_err(|_| bad(format!("{value:?} is not a number")))?;
            match key.trim() {
                "friction" => shift.friction = number,
                "mass" => shift.added_mass_kg = number,
                "gain" => shift.motor_gain = number,
                "effort" => shift.effort = number,
                "latency" => {
                    if number < 0.0 || number.fract() != 0.0 {
                        return Err(bad(format!("latency {number} is not a whole number of control steps")));
                    }
                    shift.latency_steps = number as u32;
                }
                other => return Err(bad(format!("unknown key {other:?}"))),
            }
        }
        shift.checked()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_presets_and_pairs_and_names_bad_values() {
        assert!("nominal".parse::<RobotShift>().unwrap().is_nominal());
        assert_eq!("real".parse::<RobotShift>().unwrap(), RobotShift::REAL);
        let s: RobotShift = "friction=0.6, latency=2".parse().unwrap();
        assert_eq!(s, RobotShift { friction: 0.6, latency_steps: 2, ..RobotShift::default() });
        assert_eq!(s.to_string().parse::<RobotShift>().unwrap(), s);
        for (text, named) in [("gain=0", "gain"), ("mass=1e9", "mass"), ("latency=1.5", "latency"), ("fric=1", "fric")]
        {
            let e = text.parse::<RobotShift>().unwrap_err().to_string();
            assert!(e.contains(named), "{text}: {e}");
        }
    }
}
