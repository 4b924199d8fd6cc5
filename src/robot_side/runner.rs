//! The robot-side runner: a trained policy driving a [`Robot`] at its control rate, with
//! the [`crate::robot_side::watchdog`] between them.
//!
//! One control step: read the robot's policy observation, check that it is finite, run the
//! policy's forward pass (the mean action mu(o), as deployed), check the action, check that
//! the observation is not older than the bound, send clip(mu, -1, 1) (or the default pose,
//! a = 0, while the watchdog holds), and call the robot's step; a step that fails or
//! returns after the link timeout is a lost link, one longer than the deadline a missed
//! deadline. The runner then waits for the next tick of its own clock when it paces the
//! robot (a simulator, whose step returns at once; the observation counts as measured at
//! the tick), or goes straight on when the robot's step blocks to its own tick (a real
//! bridge, see [`rwm_actors::Robot`]). A step that overruns its tick moves the next tick
//! to now rather than catching up with a burst of late steps.
//!
//! The clock is injected ([`Clock`]), so the tests drive time by hand and are not timing
//! dependent, and so is the policy ([`Forward`]): the libtorch runner in production.
use std::sync::Arc;
use std::time::{Duration, Instant};

use rwm_actors::{Robot, StepBatch};

use crate::robot_side::watchdog::{Event, Fault, FaultCounts, Faults, Watchdog};

/// Time as the runner sees it: a monotonic reading and a wait until a reading.
pub(crate) trait Clock {
    /// Time since an origin of the clock's own.
    fn now(&self) -> Duration;
    /// Returns once [`Clock::now`] reaches `t` (at once if it has).
    fn sleep_until(&self, t: Duration);
}

/// The process's monotonic clock.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MonotonicClock(Instant);

impl MonotonicClock {
    /// A clock whose origin is now.
    pub(crate) fn start() -> Self {
        Self(Instant::now())
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }

    fn sleep_until(&self, t: Duration) {
        let now = self.now();
        if t > now {
            std::thread::sleep(t - now);
        }
    }
}

impl<C: Clock> Clock for Arc<C> {
    fn now(&self) -> Duration {
        (**self).now()
    }

    fn sleep_until(&self, t: Duration) {
        (**self).sleep_until(t)
    }
}

/// A policy's forward pass: `[envs, obs_dim]` observations to `[envs, act_dim]` actions,
/// unclipped.
pub(crate) trait Forward {
    /// Writes the actions for `obs` into `actions`.
    fn forward(&mut self, obs: &[f32], actions: &mut [f32]) -> anyhow::Result<()>;
}

impl Forward for rwm_nets::policy::PolicyRunner {
    fn forward(&mut self, obs: &[f32], actions: &mut [f32]) -> anyhow::Result<()> {
        let envs = obs.len() / self.config().obs_dim.max(1);
        let out = self.act(obs, envs)?;
        anyhow::ensure!(
            out.len() == actions.len(),
            "the policy gave {} actions, the robot takes {}",
            out.len(),
            actions.len()
        );
        actions.copy_from_slice(&out);
        Ok(())
    }
}

/// The runner's timing and watchdog settings.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RunnerConfig {
    /// Control period (the robot's dt unless a rate is asked for).
    pub(crate) period: Duration,
    /// Oldest observation the policy's action may go out on.
    pub(crate) stale_after: Duration,
    /// Longest step, from reading the observation to the robot's step returning.
    pub(crate) deadline: Duration,
    /// A robot step that returns later than this counts as a lost link.
    pub(crate) link_timeout: Duration,
    /// Fault-free steps in a row before the policy acts again after a fault.
    pub(crate) recover_steps: u32,
    /// Wait for the next tick after each step (a simulator); off for a robot whose step
    /// blocks to its own tick.
    pub(crate) pace: bool,
}

impl RunnerConfig {
    /// The defaults for a control period: an observation at most one period old, a deadline
    /// of one period, a link timeout of five periods, and half a second of fault-free steps
    /// (at least 1) before the policy acts again.
    pub(crate) fn for_period(period: Duration) -> Self {
        let recover_steps = (0.5 / period.as_secs_f64().max(1e-6)).ceil().max(1.0) as u32;
        Self { period, stale_after: period, deadline: period, link_timeout: period * 5, recover_steps, pace: true }
    }
}

/// What one step did.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StepReport {
    /// The policy's action went out (false: the default pose did).
    pub(crate) acted: bool,
    /// Faults seen at this step.
    pub(crate) faults: Faults,
    /// What the watchdog changed (for the log).
    pub(crate) events: Vec<Event>,
    /// The forward pass's time (zero when it did not run).
    pub(crate) forward: Duration,
    /// Reading the observation to the robot's step returning.
    pub(crate) step: Duration,
}

/// Step times, summarized as percentiles, in constant memory however long the robot runs.
#[derive(Debug, Clone, Default)]
pub(crate) struct Latencies {
    /// Forward-pass times.
    forward: Histogram,
    /// Whole-step times.
    step: Histogram,
}

impl Latencies {
    fn push(&mut self, report: &StepReport) {
        if report.forward > Duration::ZERO {
            self.forward.push(report.forward.as_secs_f64());
        }
        self.step.push(report.step.as_secs_f64());
    }

    /// `{"forward": {"p50", "p99", "max", "n"}, "step": {...}}` in milliseconds.
    pub(crate) fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"forward": self.forward.summary_ms(), "step": self.step.summary_ms()})
    }
}

/// Smallest time a histogram bin resolves (s); shorter times count in the first bin.
const HISTOGRAM_FLOOR_S: f64 = 1e-6;
/// Ratio between the edges of neighbouring bins: a percentile is within 0.5 % of the
/// sample it stands for.
const HISTOGRAM_RATIO: f64 = 1.01;
/// Bins from 1 us to 100 s (longer times count in the last bin; the max is kept exactly).
const HISTOGRAM_BINS: usize = 1852;

/// Times in geometric bins: what a runner needs for p50 and p99 over days of steps.
#[derive(Debug, Clone, Default)]
struct Histogram {
    /// Counts per bin (allocated at the first sample).
    bins: Vec<u64>,
    n: u64,
    max: f64,
}

impl Histogram {
    fn push(&mut self, seconds: f64) {
        if !seconds.is_finite() {
            return;
        }
        if self.bins.is_empty() {
            self.bins = vec![0; HISTOGRAM_BINS];
        }
        let bin = if seconds <= HISTOGRAM_FLOOR_S {
            0
        } else {
            ((seconds / HISTOGRAM_FLOOR_S).ln() / HISTOGRAM_RATIO.ln()) as usize
        };
        self.bins[bin.min(HISTOGRAM_BINS - 1)] += 1;
        self.n += 1;
        self.max = self.max.max(seconds);
    }

    /// The time bin `bin` stands for: its geometric middle (s).
    fn centre(bin: usize) -> f64 {
        HISTOGRAM_FLOOR_S * HISTOGRAM_RATIO.powf(bin as f64 + 0.5)
    }

    /// Nearest-rank quantile `q` (s); `None` without samples.
    fn quantile(&self, q: f64) -> Option<f64> {
        if self.n == 0 {
            return None;
        }
        let rank = ((q * self.n as f64).ceil() as u64).clamp(1, self.n);
        let mut seen = 0;
        for (bin, &count) in self.bins.iter().enumerate() {
            seen += count;
            if seen >= rank {
                return Some(Self::centre(bin).min(self.max));
            }
        }
        Some(self.max)
    }

    /// p50, p99 and max in ms, and the number of samples; nulls when there are none.
    fn summary_ms(&self) -> serde_json::Value {
        let ms = |s: Option<f64>| s.map(|s| s * 1e3);
        let max = (self.n > 0).then_some(self.max);
        serde_json::json!({"p50": ms(self.quantile(0.5)), "p99": ms(self.quantile(0.99)), "max": ms(max), "n": self.n})
    }
}

/// The runner: a robot, a policy, a clock and the watchdog.
pub(crate) struct RobotRunner<R, P, C> {
    robot: R,
    policy: P,
    clock: C,
    config: RunnerConfig,
    watchdog: Watchdog,
    /// When the robot's current observation arrived.
    observed_at: Duration,
    next_tick: Duration,
    mu: Vec<f32>,
    sent: Vec<f32>,
    batch: StepBatch,
    latencies: Latencies,
    steps: u64,
    episodes_ended: u64,
    terminations: u64,
    reward: f64,
}

impl<R: Robot, P: Forward, C: Clock> RobotRunner<R, P, C> {
    /// A runner whose first tick is now; the robot's current observation counts as just measured.
    pub(crate) fn new(robot: R, policy: P, clock: C, config: RunnerConfig) -> Self {
        let actions = robot.info().num_envs * robot.info().layouts.action.dim;
        let now = clock.now();
        let batch = StepBatch::new(&robot.info().layouts);
        Self {
            watchdog: Watchdog::new(config.recover_steps),
            robot,
            policy,
            clock,
            config,
            observed_at: now,
            next_tick: now,
            mu: vec![0.0; actions],
            sent: vec![0.0; actions],
            batch,
            latencies: Latencies::default(),
            steps: 0,
            episodes_ended: 0,
            terminations: 0,
            reward: 0.0,
        }
    }

    /// One control step (see the module's documentation).
    pub(crate) fn step(&mut self) -> StepReport {
        let start = self.clock.now();
        let mut before = Faults::default();
        let mut forward = Duration::ZERO;
        let obs = self.robot.policy_observations();
        if obs.iter().any(|x| !x.is_finite()) {
            before.insert(Fault::NonFiniteObservation);
        } else {
            let t = self.clock.now();
            match self.policy.forward(obs, &mut self.mu) {
                Ok(()) if self.mu.iter().all(|a| a.is_finite()) => {}
                Ok(()) => before.insert(Fault::NonFiniteAction),
                Err(e) => {
                    before.insert(Fault::PolicyError);
                    tracing::debug!("the policy's forward pass failed: {e:#}");
                }
            }
            forward = self.clock.now().saturating_sub(t);
        }
        let send_at = self.clock.now();
        if send_at.saturating_sub(self.observed_at) > self.config.stale_after {
            before.insert(Fault::StaleObservation);
        }
        let mut events = Vec::new();
        let acted = self.watchdog.before_send(before, &mut events);
        if acted {
            for (s, m) in self.sent.iter_mut().zip(&self.mu) {
                *s = m.clamp(-1.0, 1.0);
            }
        } else {
            self.sent.fill(0.0);
        }
        self.batch.clear();
        let result = self.robot.step(&self.sent, &mut self.batch);
        let returned = self.clock.now();
        let observed = result.is_ok();
        let mut after = Faults::default();
        match result {
            Err(e) => {
                after.insert(Fault::LostLink);
                tracing::debug!("the robot's step failed: {e}");
            }
            Ok(()) if returned.saturating_sub(send_at) > self.config.link_timeout => after.insert(Fault::LostLink),
            Ok(()) => {}
        }
        let step = returned.saturating_sub(start);
        if step > self.config.deadline && !after.contains(Fault::LostLink) {
            after.insert(Fault::MissedDeadline);
        }
        self.watchdog.after_step(after, &mut events);
        self.count_episodes();
        self.steps += 1;

        if self.config.pace {
            self.next_tick += self.config.period;
            if self.next_tick > returned {
                self.clock.sleep_until(self.next_tick);
            } else {
                self.next_tick = returned;
            }
        }
        // A failed step brought no new observation: the old one ages until a step succeeds.
        if observed {
            self.observed_at = if self.config.pace { self.clock.now() } else { returned };
        }
        let mut faults = before;
        for f in after.iter() {
            faults.insert(f);
        }
        let report = StepReport { acted, faults, events, forward, step };
        self.latencies.push(&report);
        report
    }

    /// Steps until `until` returns true (checked before each step), logging each fault as
    /// it begins and each recovery.
    pub(crate) fn run(&mut self, mut until: impl FnMut(&Self) -> bool) {
        while !until(self) {
            // Logged as the step's index from 0, as `--inject` counts steps.
            let index = self.steps;
            let report = self.step();
            for event in &report.events {
                match event {
                    Event::Began(f) => tracing::warn!(
                        step = index,
                        "fault {}: holding the default pose (a = 0) until {} steps in a row pass without a fault",
                        f.name(),
                        self.config.recover_steps
                    ),
                    Event::Recovered { held_steps } => {
                        tracing::warn!(step = index, "recovered after {held_steps} held steps: the policy acts again")
                    }
                }
            }
        }
    }

    fn count_episodes(&mut self) {
        for i in 0..self.batch.len() {
            self.reward += f64::from(self.batch.reward[i]);
            if self.batch.terminated[i] || self.batch.truncated[i] {
                self.episodes_ended += 1;
            }
            if self.batch.terminated[i] {
                self.terminations += 1;
            }
        }
    }

    /// Control steps so far.
    pub(crate) fn steps(&self) -> u64 {
        self.steps
    }

    /// The runner's clock.
    pub(crate) fn clock(&self) -> &C {
        &self.clock
    }

    /// Fault and hold counts.
    pub(crate) fn counts(&self) -> &FaultCounts {
        self.watchdog.counts()
    }

    /// The step-time percentiles.
    pub(crate) fn latencies(&self) -> &Latencies {
        &self.latencies
    }

    /// The robot.
    #[cfg(test)]
    pub(crate) fn robot(&self) -> &R {
        &self.robot
    }

    /// Episodes ended (by failure or time-out), failures among them, and the summed reward.
    pub(crate) fn episodes(&self) -> (u64, u64, f64) {
        (self.episodes_ended, self.terminations, self.reward)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use std::collections::BTreeSet;
    use std::sync::atomic::{AtomicU64, Ordering};

    use rwm_actors::RobotError;
    use rwm_actors::RobotInfo;

    use super::*;

    const MS: Duration = Duration::from_millis(1);
    /// What the test policy outputs when nothing is injected.
    const POLICY_ACTION: f32 = 0.5;

    /// Time moved by hand, and the index of the robot's next step, shared by the fake
    /// robot, the fake policy and the runner.
    #[derive(Debug, Default)]
    struct Shared {
        now_ns: AtomicU64,
        next_step: AtomicU64,
    }

    impl Shared {
        fn advance(&self, d: Duration) {
            self.now_ns.fetch_add(d.as_nanos() as u64, Ordering::SeqCst);
        }
        fn step(&self) -> u64 {
            self.next_step.load(Ordering::SeqCst)
        }
    }

    impl Clock for Shared {
        fn now(&self) -> Duration {
            Duration::from_nanos(self.now_ns.load(Ordering::SeqCst))
        }
        fn sleep_until(&self, t: Duration) {
            self.now_ns.fetch_max(t.as_nanos() as u64, Ordering::SeqCst);
        }
    }

    /// Faults injected at chosen step indices.
    #[derive(Debug, Clone, Default)]
    struct Script {
        /// The observation read before these steps is NaN.
        nan_observation: BTreeSet<u64>,
        /// The policy gives NaN at these steps.
        nan_action: BTreeSet<u64>,
        /// The forward pass fails at these steps.
        failing_forward: BTreeSet<u64>,
        /// The forward pass takes this long at these steps.
        slow_forward: Vec<(u64, Duration)>,
        /// The robot's step takes this long at these steps.
        slow_step: Vec<(u64, Duration)>,
        /// The robot's step fails at these steps.
        failing_step: BTreeSet<u64>,
        /// Every robot step takes this long (a robot that blocks to its own tick).
        step_time: Duration,
    }

    fn delay(list: &[(u64, Duration)], step: u64) -> Duration {
        list.iter().find(|(s, _)| *s == step).map_or(Duration::ZERO, |(_, d)| *d)
    }

    /// A robot that takes the pendulum's description and records every action it is sent.
    struct FakeRobot {
        info: RobotInfo,
        obs: Vec<f32>,
        nan: Vec<f32>,
        shared: Arc<Shared>,
        script: Script,
        sent: Vec<Vec<f32>>,
    }

    impl FakeRobot {
        fn new(shared: Arc<Shared>, script: Script) -> Self {
            let info = rwm_actors::robot_by_name("pendulum", None, 1, 0).unwrap().info().clone();
            let dim = info.layouts.policy_observation.dim;
            Self { info, obs: vec![0.1; dim], nan: vec![f32::NAN; dim], shared, script, sent: Vec::new() }
        }
    }

    impl Robot for FakeRobot {
        fn info(&self) -> &RobotInfo {
            &self.info
        }
        fn policy_observations(&self) -> &[f32] {
            if self.script.nan_observation.contains(&self.shared.step()) {
                &self.nan
            } else {
                &self.obs
            }
        }
        fn step(&mut self, actions: &[f32], _out: &mut StepBatch) -> Result<(), RobotError> {
            let step = self.shared.next_step.fetch_add(1, Ordering::SeqCst);
            self.sent.push(actions.to_vec());
            self.shared.advance(self.script.step_time + delay(&self.script.slow_step, step));
            if self.script.failing_step.contains(&step) {
                return Err(RobotError::Backend("link down".into()));
            }
            Ok(())
        }
    }

    struct FakePolicy {
        shared: Arc<Shared>,
        script: Script,
    }

    impl Forward for FakePolicy {
        fn forward(&mut self, _obs: &[f32], actions: &mut [f32]) -> anyhow::Result<()> {
            let step = self.shared.step();
            self.shared.advance(delay(&self.script.slow_forward, step));
            anyhow::ensure!(!self.script.failing_forward.contains(&step), "no policy at step {step}");
            let a = if self.script.nan_action.contains(&step) { f32::NAN } else { POLICY_ACTION };
            actions.fill(a);
            Ok(())
        }
    }

    /// 20 ms period, observations at most 10 ms old, 100 ms link timeout, 3 clean steps to recover.
    fn config() -> RunnerConfig {
        RunnerConfig {
            period: 20 * MS,
            stale_after: 10 * MS,
            deadline: 20 * MS,
            link_timeout: 100 * MS,
            recover_steps: 3,
            pace: true,
        }
    }

    /// Runs `steps` steps of the script; returns the runner and the action each step sent.
    fn run(
        script: Script,
        config: RunnerConfig,
        steps: u64,
    ) -> (RobotRunner<FakeRobot, FakePolicy, Arc<Shared>>, Vec<f32>) {
        let shared = Arc::new(Shared::default());
        let robot = FakeRobot::new(shared.clone(), script.clone());
        let policy = FakePolicy { shared: shared.clone(), script };
        let mut runner = RobotRunner::new(robot, policy, shared, config);
        runner.run(|r| r.steps() >= steps);
        let sent = runner.robot().sent.iter().map(|a| a[0]).collect();
        (runner, sent)
    }

    /// The policy's action, except the default pose (0) at the `held` steps.
    fn expected(steps: usize, held: impl IntoIterator<Item = usize>) -> Vec<f32> {
        let mut want = vec![POLICY_ACTION; steps];
        for i in held {
            want[i] = 0.0;
        }
        want
    }

    fn only(runner: &RobotRunner<FakeRobot, FakePolicy, Arc<Shared>>, fault: Fault, steps: u64) {
        for f in Fault::ALL {
            let want = if f == fault { steps } else { 0 };
            assert_eq!(runner.counts().of(f), want, "{}: {:?}", f.name(), runner.counts());
        }
    }

    #[test]
    fn without_faults_the_policy_acts_every_step_at_the_control_rate() {
        let (runner, sent) = run(Script::default(), config(), 10);
        assert_eq!(sent, expected(10, []));
        assert_eq!(runner.counts(), &FaultCounts::default());
        assert_eq!(runner.clock().now(), 200 * MS, "one 20 ms tick per step");
    }

    /// A forward pass of 15 ms at step 3: its action would go out on an observation older
    /// than 10 ms, so step 3 sends the default pose, steps 4-6 hold it while the count of
    /// clean steps reaches 3, and step 7 acts again.
    #[test]
    fn a_stale_observation_holds_the_default_pose_and_the_policy_resumes() {
        let script = Script { slow_forward: vec![(3, 15 * MS)], ..Script::default() };
        let (runner, sent) = run(script, config(), 10);
        assert_eq!(sent, expected(10, 3..=6));
        only(&runner, Fault::StaleObservation, 1);
        assert_eq!((runner.counts().held_steps, runner.counts().recoveries), (4, 1));
    }

    /// The robot's step takes 30 ms at step 3 (the period is 20): that step's action was
    /// already sent, so the hold starts at step 4.
    #[test]
    fn a_missed_deadline_holds_from_the_next_step_and_the_policy_resumes() {
        let script = Script { slow_step: vec![(3, 30 * MS)], ..Script::default() };
        let (runner, sent) = run(script, config(), 10);
        assert_eq!(sent, expected(10, 4..=6));
        only(&runner, Fault::MissedDeadline, 1);
        assert_eq!(runner.counts().recoveries, 1);
    }

    #[test]
    fn a_non_finite_action_is_never_sent_and_the_policy_resumes() {
        let script = Script { nan_action: [3, 4].into(), ..Script::default() };
        let (runner, sent) = run(script, config(), 10);
        assert!(sent.iter().all(|a| a.is_finite()));
        assert_eq!(sent, expected(10, 3..=7));
        only(&runner, Fault::NonFiniteAction, 2);
    }

    #[test]
    fn a_non_finite_observation_holds_the_default_pose_and_the_policy_resumes() {
        let script = Script { nan_observation: [3, 4].into(), ..Script::default() };
        let (runner, sent) = run(script, config(), 10);
        assert_eq!(sent, expected(10, 3..=7));
        only(&runner, Fault::NonFiniteObservation, 2);
    }

    #[test]
    fn a_failed_forward_pass_holds_the_default_pose_and_the_policy_resumes() {
        let script = Script { failing_forward: [3].into(), ..Script::default() };
        let (runner, sent) = run(script, config(), 10);
        assert_eq!(sent, expected(10, 3..=6));
        only(&runner, Fault::PolicyError, 1);
    }

    /// The robot's step fails at steps 3 and 4: step 3's action was sent before the link
    /// failed; from step 4 on the robot holds. Steps 4 and 5 act on the observation of step
    /// 3, older than the bound: stale as well. Steps 6-8 are clean, step 9 acts.
    #[test]
    fn a_lost_link_holds_the_default_pose_and_the_policy_resumes() {
        let script = Script { failing_step: [3, 4].into(), ..Script::default() };
        let (runner, sent) = run(script, config(), 12);
        assert_eq!(sent, expected(12, 4..=8));
        assert_eq!(runner.counts().of(Fault::LostLink), 2);
        assert_eq!(runner.counts().of(Fault::StaleObservation), 2);
        assert_eq!(runner.counts().of(Fault::MissedDeadline), 0);
        assert_eq!(runner.counts().recoveries, 1);
    }

    /// A step that returns, but after the link timeout, is a lost link (not a missed deadline).
    #[test]
    fn a_step_slower_than_the_link_timeout_is_a_lost_link() {
        let script = Script { slow_step: vec![(3, 150 * MS)], ..Script::default() };
        let (runner, sent) = run(script, config(), 10);
        assert_eq!(sent, expected(10, 4..=6));
        only(&runner, Fault::LostLink, 1);
    }

    /// A robot whose step blocks to its own 20 ms tick: the runner does not pace, the
    /// deadline is set above the period, and a 45 ms step misses it.
    #[test]
    fn an_unpaced_robot_that_blocks_to_its_tick_misses_a_deadline_only_when_late() {
        let config = RunnerConfig { pace: false, deadline: 30 * MS, ..config() };
        let script = Script { step_time: 20 * MS, slow_step: vec![(2, 25 * MS)], ..Script::default() };
        let (runner, sent) = run(script, config, 8);
        assert_eq!(sent, expected(8, 3..=5));
        only(&runner, Fault::MissedDeadline, 1);
        assert_eq!(runner.clock().now(), 8 * 20 * MS + 25 * MS);
    }

    /// rwm's own libtorch runner with weights so large that every action overflows to
    /// infinity: the robot only ever gets the default pose.
    #[test]
    fn the_libtorch_runner_overflowing_to_infinity_sends_only_the_default_pose() {
        let info = rwm_actors::robot_by_name("pendulum", None, 1, 0).unwrap().info().clone();
        let (obs, act) = (info.layouts.policy_observation.dim, info.layouts.action.dim);
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let cfg = rwm_nets::policy::PolicyConfig { hidden: vec![8], ..rwm_nets::policy::PolicyConfig::new(obs, act) };
        let _policy = rwm_nets::policy::ActorCritic::new(&vs.root(), &cfg);
        // The actor's weights only: a normalizer of mean 1e30 would clip every input to -10
        // and the output would stay finite.
        tch::no_grad(|| {
            for (_, mut t) in vs.variables().into_iter().filter(|(n, _)| n.starts_with("actor.")) {
                let _ = t.fill_(1e30);
            }
        });
        let bytes = rwm_nets::weights::to_safetensors(&vs).unwrap();
        let policy = rwm_nets::policy::PolicyRunner::new(&cfg.to_json(), &bytes, true).unwrap();
        let shared = Arc::new(Shared::default());
        let robot = FakeRobot::new(shared.clone(), Script::default());
        let mut runner = RobotRunner::new(robot, policy, shared, config());
        runner.run(|r| r.steps() >= 5);
        assert!(runner.robot().sent.iter().all(|a| a == &[0.0]), "{:?}", runner.robot().sent);
        assert_eq!(runner.counts().of(Fault::NonFiniteAction), 5);
    }

    #[test]
    fn percentiles_are_nearest_rank_in_milliseconds_within_half_a_percent() {
        let mut h = Histogram::default();
        assert!(h.summary_ms()["p50"].is_null());
        for i in 1..=200 {
            h.push(f64::from(i) * 1e-3);
        }
        let s = h.summary_ms();
        let near = |key: &str, want: f64| {
            let got = s[key].as_f64().unwrap();
            assert!((got - want).abs() <= 0.005 * want, "{key}: {got} ms, nearest rank {want} ms");
        };
        near("p50", 100.0);
        near("p99", 198.0);
        assert_eq!((s["max"].as_f64(), s["n"].as_u64()), (Some(200.0), Some(200)));
        // A million more steps cost no memory: the bins are allocated once.
        for _ in 0..1_000_000 {
            h.push(0.5e-3);
        }
        assert_eq!(h.bins.len(), HISTOGRAM_BINS);
        let p50 = h.summary_ms()["p50"].as_f64().unwrap();
        assert!((p50 - 0.5).abs() < 0.0025, "{p50}");
        // Beyond the bins' range: the last bin, the max exact.
        h.push(1e4);
        assert_eq!(h.summary_ms()["max"].as_f64(), Some(1e7));
    }
}
