//! `rwm run-policy`: an exported policy driving one robot at its control rate, with the
//! watchdog between them ([`crate::robot_side::runner`], [`crate::robot_side::watchdog`]), then a JSON
//! summary: steps, faults by kind, held steps, and the step latency (p50, p99).
//!
//! The robot link (`--connect`) is the built-in simulator of `--robot` / `--task` /
//! `--binding`, one robot paced at the control rate, so the runner can be tried without
//! hardware; `--inject` puts faults in on purpose ([`crate::robot_side::fault_injection`]) to watch the
//! watchdog hold the default pose and recover. A real robot plugs in as an implementation
//! of `rwm_actors::Robot` whose step blocks to the robot's own tick (the trait's
//! documentation says what its step does); the runner then does not pace it.
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use rwm_actors::Robot;
use rwm_nets::policy::{PolicyConfig, PolicyRunner};

use crate::robot_side::fault_injection::{FaultyPolicy, FaultyRobot, Injection, Schedule};
use crate::robot_side::runner::{Clock, MonotonicClock, RobotRunner, RunnerConfig};
use crate::shell::{RobotArgs, StopFlag};

/// The robot a policy runs against.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Link {
    /// The built-in simulator of --robot (one robot), paced by the runner at the control rate.
    Sim,
}

/// `rwm run-policy` flags. The watchdog's bounds default to the control period's
/// ([`RunnerConfig::for_period`]).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct RunPolicyArgs {
    /// The policy: an `rwm export` folder, or any folder `rwm export --policy` takes (a
    /// `rwm train-model-free --save` folder, a learner checkpoint, a run folder)
    #[arg(long)]
    pub(crate) policy: PathBuf,
    /// The robot to drive: `sim`, the built-in simulator of --robot, paced at the control
    /// rate. A real robot is an implementation of rwm_actors::Robot (docs/usage.md#running-a-policy-on-a-robot)
    #[arg(long, value_enum, default_value_t = Link::Sim)]
    pub(crate) connect: Link,
    #[command(flatten)]
    pub(crate) robot: RobotArgs,
    /// Control rate in Hz (default: the task's, 1/dt)
    #[arg(long)]
    pub(crate) rate: Option<f64>,
    /// Stop after this many control steps (default: at --seconds, or at Ctrl-C)
    #[arg(long)]
    pub(crate) steps: Option<u64>,
    /// Stop after this many seconds (default: at --steps, or at Ctrl-C)
    #[arg(long)]
    pub(crate) seconds: Option<f64>,
    /// Oldest observation, in ms, that the policy's action may go out on; an older one holds
    /// the default pose (default: one control period)
    #[arg(long)]
    pub(crate) stale_after_ms: Option<f64>,
    /// Longest control step in ms, from reading the observation to the robot's step
    /// returning; a longer one holds the default pose from the next step (default: one period)
    #[arg(long)]
    pub(crate) deadline_ms: Option<f64>,
    /// A robot step that fails, or returns after this many ms, is a lost link (default: five
    /// periods)
    #[arg(long)]
    pub(crate) link_timeout_ms: Option<f64>,
    /// Fault-free steps in a row before the policy acts again after a fault (default: half a
    /// second of steps)
    #[arg(long)]
    pub(crate) recover_steps: Option<u32>,
    /// Inject a fault, KIND@STEP or KIND@STEP+COUNT (steps from 0), to watch the watchdog
    /// hold and recover; KIND: stale_observation, missed_deadline, non_finite_observation,
    /// non_finite_action, policy_error, lost_link. Repeatable
    #[arg(long = "inject", value_name = "KIND@STEP[+COUNT]")]
    pub(crate) injections: Vec<Injection>,
    /// Seed of the simulated robot's start state
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
}

/// A policy folder's architecture and weights, with the export manifest if it has one.
struct LoadedPolicy {
    config_json: String,
    config: PolicyConfig,
    tensors: Vec<u8>,
    /// `rwm export`'s policy.json (robot, task, spec digest); `None` for a training folder.
    manifest: Option<serde_json::Value>,
}

/// Reads the policy in `dir`: policy.json is either `rwm export`'s manifest (format
/// rwm-policy-1, the architecture inside) or the architecture itself.
fn load_policy(dir: &Path) -> anyhow::Result<LoadedPolicy> {
    let path = dir.join("policy.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let format = json.get("format").and_then(|f| f.as_str()).map(str::to_owned);
    let (config_json, manifest) = match format.as_deref() {
        Some("rwm-policy-1") => (json["architecture"].to_string(), Some(json)),
        Some(other) => bail!(
            "{} is of format {other:?}; this rwm reads rwm-policy-1: export the policy again with this rwm",
            path.display()
        ),
        None => (text, None),
    };
    let config = PolicyConfig::from_json(&config_json).with_context(|| format!("reading {}", path.display()))?;
    let weights = dir.join("policy.safetensors");
    let tensors = std::fs::read(&weights).with_context(|| format!("reading {}", weights.display()))?;
    Ok(LoadedPolicy { config_json, config, tensors, manifest })
}

/// Refuses a robot the policy was not made for: the export's spec digest when there is
/// one, else the input and output widths.
fn check_robot(policy: &LoadedPolicy, spec: &rwm_protocol::RobotSpec, dir: &Path) -> anyhow::Result<()> {
    if let Some(m) = &policy.manifest {
        let digest = rwm_protocol::spec::spec_digest(spec);
        if m["spec_digest"].as_str() != Some(digest.as_str()) {
            bail!(
                "the policy in {} was exported for robot {} / task {}, but --robot / --task give {} / {} (another spec digest): pass the --robot, --task or --binding it was trained for",
                dir.display(),
                m["robot"].as_str().unwrap_or("?"),
                m["task"].as_str().unwrap_or("?"),
                spec.robot,
                spec.task
            );
        }
    }
    super::export::check_widths(&policy.config, spec, dir)
}

/// A positive, finite number of milliseconds as a duration.
fn millis(flag: &str, value: Option<f64>, default: Duration) -> anyhow::Result<Duration> {
    match value {
        None => Ok(default),
        // Rounded to the nanosecond: 15 ms is 15 000 000 ns, not the 14 999 999 of a truncated 0.015 s.
        Some(ms) if ms.is_finite() && ms > 0.0 && ms < 1e9 => Ok(Duration::from_nanos((ms * 1e6).round() as u64)),
        Some(ms) => bail!("--{flag} {ms} must be a positive number of milliseconds"),
    }
}

/// The runner's settings from the flags and the robot's control period `dt` (s).
fn runner_config(args: &RunPolicyArgs, dt: f64) -> anyhow::Result<RunnerConfig> {
    let rate = args.rate.unwrap_or(1.0 / dt);
    if !(rate.is_finite() && rate > 0.0) {
        bail!("--rate {rate} must be a positive number of control steps per second (the task's is {})", 1.0 / dt);
    }
    let defaults = RunnerConfig::for_period(Duration::from_nanos((1e9 / rate).round().max(1.0) as u64));
    let config = RunnerConfig {
        stale_after: millis("stale-after-ms", args.stale_after_ms, defaults.stale_after)?,
        deadline: millis("deadline-ms", args.deadline_ms, defaults.deadline)?,
        link_timeout: millis("link-timeout-ms", args.link_timeout_ms, defaults.link_timeout)?,
        recover_steps: args.recover_steps.unwrap_or(defaults.recover_steps),
        ..defaults
    };
    if config.link_timeout < config.deadline {
        bail!(
            "--link-timeout-ms {} is below the deadline of {} ms: a late step would count as a lost link before it missed the deadline; raise it",
            ms(config.link_timeout),
            ms(config.deadline)
        );
    }
    Ok(config)
}

/// A latency of the summary for the log line: three decimals, or "-" when there were no samples.
fn three_places(v: &serde_json::Value) -> String {
    v.as_f64().map_or("-".to_owned(), |x| format!("{x:.3}"))
}

/// A duration in milliseconds.
fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Runs `rwm run-policy`.
pub(crate) fn run(args: RunPolicyArgs) -> anyhow::Result<()> {
    if args.steps == Some(0) {
        bail!("--steps 0 runs nothing: pass at least 1, or leave it out to run until Ctrl-C");
    }
    if let Some(s) = args.seconds.filter(|s| !(s.is_finite() && *s > 0.0)) {
        bail!("--seconds {s} must be a positive number of seconds");
    }
    let dir = super::export::policy_folder(&args.policy)?;
    let policy = load_policy(&dir)?;
    let binding = args.robot.load_binding()?;
    let (name, task) = (args.robot.robot.as_str(), args.robot.task.as_deref());
    let sim = match args.connect {
        Link::Sim => {
            let mut sim = rwm_actors::robot_with_binding(name, task, binding.as_ref(), 1, args.seed)
                .with_context(|| format!("building robot {name:?}"))?;
            // One robot: the simulator's own thread pool would only add hand-offs to each step.
            sim.set_threads(1);
            sim
        }
    };
    let spec = rwm_actors::spec_of(&sim, "run-policy");
    check_robot(&policy, &spec, &dir)?;
    let config = runner_config(&args, sim.info().dt)?;
    let forward = PolicyRunner::new(&policy.config_json, &policy.tensors, true)
        .with_context(|| format!("loading the policy in {}", dir.display()))?;

    let stop = StopFlag::install()?;
    let clock = std::sync::Arc::new(MonotonicClock::start());
    let schedule = Schedule::new(args.injections.clone(), &config, clock.clone());
    let robot = FaultyRobot::new(sim, schedule.clone());
    let (robot_name, task_name) = (spec.robot.clone(), spec.task.clone());
    let mut runner = RobotRunner::new(robot, FaultyPolicy::new(forward, schedule), clock, config.clone());
    eprintln!(
        "rwm run-policy: {} / {task_name} at {:.1} Hz (stale after {} ms, deadline {} ms, link timeout {} ms, {} clean steps to recover); Ctrl-C stops",
        robot_name,
        1.0 / config.period.as_secs_f64(),
        ms(config.stale_after),
        ms(config.deadline),
        ms(config.link_timeout),
        config.recover_steps
    );
    let seconds = args.seconds.map(Duration::from_secs_f64);
    runner.run(|r| {
        stop.is_set() || args.steps.is_some_and(|n| r.steps() >= n) || seconds.is_some_and(|s| r.clock().now() >= s)
    });

    let latency = runner.latencies().to_json();
    let counts = runner.counts();
    let (episodes, failures, reward) = runner.episodes();
    let faults: u64 = crate::robot_side::watchdog::Fault::ALL.iter().map(|&f| counts.of(f)).sum();
    eprintln!(
        "rwm run-policy: {} steps in {:.1} s, {faults} fault steps, {} held steps, {} recoveries; step latency p50 {} ms, p99 {} ms (forward pass p50 {} ms, p99 {} ms)",
        runner.steps(),
        runner.clock().now().as_secs_f64(),
        counts.held_steps,
        counts.recoveries,
        three_places(&latency["step"]["p50"]),
        three_places(&latency["step"]["p99"]),
        three_places(&latency["forward"]["p50"]),
        three_places(&latency["forward"]["p99"])
    );
    let summary = serde_json::json!({
        "policy": dir.display().to_string(),
        "connect": "sim",
        "robot": robot_name,
        "task": task_name,
        "rate_hz": 1.0 / config.period.as_secs_f64(),
        "steps": runner.steps(),
        "seconds": runner.clock().now().as_secs_f64(),
        "watchdog": {
            "stale_after_ms": ms(config.stale_after),
            "deadline_ms": ms(config.deadline),
            "link_timeout_ms": ms(config.link_timeout),
            "recover_steps": config.recover_steps,
        },
        "injected": args.injections.iter().map(|i| format!("{}@{}+{}", i.fault.name(), i.from, i.count)).collect::<Vec<_>>(),
        "faults": counts.to_json(),
        "latency_ms": latency,
        "episodes": {"ended": episodes, "failed": failures, "reward": reward},
    });
    println!("{summary}");
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: RunPolicyArgs,
    }

    fn args(flags: &[&str]) -> RunPolicyArgs {
        Cli::try_parse_from([&["rwm", "--policy", "p"][..], flags].concat()).unwrap().args
    }

    #[test]
    fn the_bounds_default_to_the_control_period_and_flags_override_them() {
        let c = runner_config(&args(&[]), 0.02).unwrap();
        assert_eq!(c, RunnerConfig::for_period(Duration::from_millis(20)));
        assert_eq!(c.recover_steps, 25);
        let c = runner_config(&args(&["--rate", "100", "--deadline-ms", "15", "--recover-steps", "2"]), 0.02).unwrap();
        assert_eq!(
            (c.period, c.stale_after, c.deadline, c.recover_steps),
            (Duration::from_millis(10), Duration::from_millis(10), Duration::from_millis(15), 2)
        );
    }

    #[test]
    fn bad_flags_name_the_value_and_the_fix() {
        let err = runner_config(&args(&["--rate", "0"]), 0.02).unwrap_err().to_string();
        assert!(err.contains("--rate 0") && err.contains("50"), "{err}");
        let err = runner_config(&args(&["--stale-after-ms=-1"]), 0.02).unwrap_err().to_string();
        assert!(err.contains("--stale-after-ms -1"), "{err}");
        let err = runner_config(&args(&["--link-timeout-ms", "5"]), 0.02).unwrap_err().to_string();
        assert!(err.contains("--link-timeout-ms 5") && err.contains("20 ms"), "{err}");
        let cli = Cli::try_parse_from(["rwm", "--policy", "p", "--inject", "nan@3"]);
        assert!(cli.is_err_and(|e| e.to_string().contains("stale_observation")));
    }
}
