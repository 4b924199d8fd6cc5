//! Faults put into a robot and its policy on purpose (`rwm run-policy --inject`), so the
//! watchdog's hold and recovery can be watched on the simulator, without hardware.
//!
//! An injection names a [`Fault`] and the control steps it covers, `KIND@STEP[+COUNT]`
//! (steps counted from 0). Each is made the way the fault arises on a robot:
//! `stale_observation` delays the forward pass past the observation bound,
//! `missed_deadline` delays the robot's step past the deadline (below the link timeout),
//! `non_finite_observation` and `non_finite_action` replace the values with NaN,
//! `policy_error` fails the forward pass, and `lost_link` fails the robot's step (the robot
//! is not stepped, as when the bridge cannot reach it).
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rwm_actors::RobotInfo;
use rwm_actors::{Robot, RobotError, StepBatch};

use crate::robot_side::runner::{Clock, Forward, RunnerConfig};
use crate::robot_side::watchdog::Fault;

/// One injected fault: its kind and the steps it covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Injection {
    /// Which fault.
    pub(crate) fault: Fault,
    /// First step it covers (0: the first control step).
    pub(crate) from: u64,
    /// Steps it covers (at least 1).
    pub(crate) count: u64,
}

impl Injection {
    fn covers(&self, step: u64) -> bool {
        step >= self.from && step - self.from < self.count
    }
}

impl FromStr for Injection {
    type Err = String;

    /// `KIND@STEP` or `KIND@STEP+COUNT`, KIND one of the watchdog's fault names.
    fn from_str(s: &str) -> Result<Self, String> {
        let names = || Fault::ALL.map(Fault::name).join(", ");
        let (kind, at) = s.split_once('@').ok_or_else(|| {
            format!("{s:?} is not KIND@STEP[+COUNT]: write e.g. lost_link@100+25 (kinds: {})", names())
        })?;
        let fault = Fault::ALL
            .into_iter()
            .find(|f| f.name() == kind)
            .ok_or_else(|| format!("{kind:?} is no fault kind: use one of {}", names()))?;
        let (from, count) = at.split_once('+').unwrap_or((at, "1"));
        let number = |what: &str, v: &str| {
            v.parse::<u64>().map_err(|_| format!("{what} {v:?} in {s:?} is not a whole number of steps"))
        };
        let (from, count) = (number("the step", from)?, number("the count", count)?);
        if count == 0 {
            return Err(format!("{s:?} covers no step: the count after + must be at least 1"));
        }
        Ok(Self { fault, from, count })
    }
}

/// The injections, the runner's timing bounds they exceed, and the index of the current
/// step, shared by the robot and the policy wrappers.
#[derive(Debug)]
pub(crate) struct Schedule<C> {
    injections: Vec<Injection>,
    /// How far past its bound a delayed forward pass or robot step runs.
    margin: Duration,
    stale_after: Duration,
    deadline: Duration,
    clock: C,
    /// The step being run: the robot's steps so far.
    step: AtomicU64,
}

impl<C: Clock> Schedule<C> {
    /// A schedule of `injections` for a runner with `config`, sleeping on `clock`.
    pub(crate) fn new(injections: Vec<Injection>, config: &RunnerConfig, clock: C) -> Arc<Self> {
        Arc::new(Self {
            injections,
            margin: (config.period / 4).max(Duration::from_millis(1)),
            stale_after: config.stale_after,
            deadline: config.deadline,
            clock,
            step: AtomicU64::new(0),
        })
    }

    fn now(&self, fault: Fault) -> bool {
        let step = self.step.load(Ordering::SeqCst);
        self.injections.iter().any(|i| i.fault == fault && i.covers(step))
    }

    fn sleep(&self, d: Duration) {
        self.clock.sleep_until(self.clock.now() + d);
    }
}

/// A robot with the schedule's observation and link faults.
pub(crate) struct FaultyRobot<R, C> {
    robot: R,
    schedule: Arc<Schedule<C>>,
    nan: Vec<f32>,
}

impl<R: Robot, C: Clock> FaultyRobot<R, C> {
    /// `robot` with the faults of `schedule`.
    pub(crate) fn new(robot: R, schedule: Arc<Schedule<C>>) -> Self {
        let nan = vec![f32::NAN; robot.policy_observations().len()];
        Self { robot, schedule, nan }
    }
}

impl<R: Robot, C: Clock + Send + Sync> Robot for FaultyRobot<R, C> {
    fn info(&self) -> &RobotInfo {
        self.robot.info()
    }

    fn policy_observations(&self) -> &[f32] {
        if self.schedule.now(Fault::NonFiniteObservation) {
            &self.nan
        } else {
            self.robot.policy_observations()
        }
    }

    fn step(&mut self, actions: &[f32], out: &mut StepBatch) -> Result<(), RobotError> {
        let s = &self.schedule;
        let result = if s.now(Fault::LostLink) {
            Err(RobotError::Backend("injected lost_link: the robot did not answer".into()))
        } else {
            if s.now(Fault::MissedDeadline) {
                s.sleep(s.deadline + s.margin);
            }
            self.robot.step(actions, out)
        };
        s.step.fetch_add(1, Ordering::SeqCst);
        result
    }
}

/// A policy with the schedule's forward-pass faults.
pub(crate) struct FaultyPolicy<P, C> {
    policy: P,
    schedule: Arc<Schedule<C>>,
}

impl<P: Forward, C: Clock> FaultyPolicy<P, C> {
    /// `policy` with the faults of `schedule`.
    pub(crate) fn new(policy: P, schedule: Arc<Schedule<C>>) -> Self {
        Self { policy, schedule }
    }
}

impl<P: Forward, C: Clock> Forward for FaultyPolicy<P, C> {
    fn forward(&mut self, obs: &[f32], actions: &mut [f32]) -> anyhow::Result<()> {
        let s = &self.schedule;
        if s.now(Fault::PolicyError) {
            anyhow::bail!("injected policy_error");
        }
        if s.now(Fault::StaleObservation) {
            s.sleep(s.stale_after + s.margin);
        }
        self.policy.forward(obs, actions)?;
        if s.now(Fault::NonFiniteAction) {
            actions.fill(f32::NAN);
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::robot_side::runner::RobotRunner;

    /// Time moved by hand.
    #[derive(Debug, Default)]
    struct ManualClock(AtomicU64);

    impl Clock for ManualClock {
        fn now(&self) -> Duration {
            Duration::from_nanos(self.0.load(Ordering::SeqCst))
        }
        fn sleep_until(&self, t: Duration) {
            self.0.fetch_max(t.as_nanos() as u64, Ordering::SeqCst);
        }
    }

    struct Constant;

    impl Forward for Constant {
        fn forward(&mut self, _obs: &[f32], actions: &mut [f32]) -> anyhow::Result<()> {
            actions.fill(0.5);
            Ok(())
        }
    }

    #[test]
    fn injections_parse_and_bad_ones_name_the_fix() {
        let i: Injection = "lost_link@100+25".parse().unwrap();
        assert_eq!(i, Injection { fault: Fault::LostLink, from: 100, count: 25 });
        assert_eq!("non_finite_action@7".parse::<Injection>().unwrap().count, 1);
        let err = "nan@3".parse::<Injection>().unwrap_err();
        assert!(err.contains("\"nan\"") && err.contains("stale_observation"), "{err}");
        assert!("lost_link".parse::<Injection>().unwrap_err().contains("KIND@STEP"));
        assert!("lost_link@x".parse::<Injection>().unwrap_err().contains("\"x\""));
        assert!("lost_link@3+0".parse::<Injection>().unwrap_err().contains("at least 1"));
    }

    /// The simulated pendulum behind the injector, on a clock moved by hand: each kind,
    /// injected once and far enough from the others, is counted at its step, and the
    /// watchdog holds and recovers once for each. The delayed forward pass also runs past
    /// the deadline (one period, like the observation bound); after the lost link the
    /// next step acts on an observation exactly one period old, within the bound.
    #[test]
    fn every_injected_fault_reaches_the_watchdog_on_the_simulator() {
        let clock = Arc::new(ManualClock::default());
        let config = RunnerConfig { recover_steps: 3, ..RunnerConfig::for_period(Duration::from_millis(20)) };
        let injections: Vec<Injection> = Fault::ALL
            .into_iter()
            .enumerate()
            .map(|(k, fault)| Injection { fault, from: 10 + 10 * k as u64, count: 1 })
            .collect();
        let schedule = Schedule::new(injections, &config, clock.clone());
        let sim = rwm_actors::robot_by_name("pendulum", None, 1, 0).unwrap();
        let robot = FaultyRobot::new(sim, schedule.clone());
        let policy = FaultyPolicy::new(Constant, schedule);
        let mut runner = RobotRunner::new(robot, policy, clock, config);
        runner.run(|r| r.steps() >= 80);
        let counts = runner.counts();
        for f in Fault::ALL {
            let want = if f == Fault::MissedDeadline { 2 } else { 1 };
            assert_eq!(counts.of(f), want, "{}: {counts:?}", f.name());
        }
        assert_eq!(counts.recoveries, Fault::ALL.len() as u64, "{counts:?}");
    }
}
