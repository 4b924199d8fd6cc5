//! `rwm check-robot`: the check before a legged robot runs a task (rwm_actors::check): it
//! loads the robot (a published URDF with its binding file, or a built-in robot), stands
//! it at zero action with domain randomization off, and reports falls, foot contacts, what
//! looks wrong, and control steps per second.
use std::path::PathBuf;

use anyhow::Context;
use rwm_actors::RobotBinding;

/// `rwm check-robot` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct CheckRobotArgs {
    /// Robot: a built-in name or a .urdf path (e.g. a published description as unpacked)
    #[arg(long, default_value = "anymal")]
    pub(crate) robot: String,
    /// Task: anymal_velocity, g1_velocity (legs: stands?) or arm_reach (holds its pose?)
    /// (default: the binding's, the built-in robot's own, else anymal_velocity)
    #[arg(long)]
    pub(crate) task: Option<String>,
    /// Binding file that maps the task's roles to the robot's names (actors/robots/bindings/*.toml)
    #[arg(long)]
    pub(crate) binding: Option<PathBuf>,
    /// Robots stood side by side
    #[arg(long, default_value_t = 8)]
    pub(crate) envs: usize,
    /// Seconds of robot time at zero action
    #[arg(long, default_value_t = 5.0)]
    pub(crate) seconds: f64,
}

/// Runs the check; exits with an error when a robot fell or a role looks wrong.
pub(crate) fn run(args: CheckRobotArgs) -> anyhow::Result<()> {
    if args.envs == 0 || !(args.seconds > 0.0 && args.seconds.is_finite()) {
        anyhow::bail!("--envs ({}) must be at least 1 and --seconds ({}) positive", args.envs, args.seconds);
    }
    let binding = args.binding.as_deref().map(RobotBinding::load).transpose()?;
    let task = args.task.clone().or(binding.as_ref().map(|b| b.task.clone()));
    if task.as_deref() == Some("arm_reach") || (task.is_none() && args.robot == "arm7") {
        let check = rwm_actors::check::check_holding(&args.robot, binding.as_ref(), args.envs, args.seconds)
            .with_context(|| format!("checking {}", args.robot))?;
        eprintln!(
            "rwm: {} / {}: after {} s at zero action the joints are at most {:.3} rad from the default pose, TCP {:.3} m above the base; {:.0} control steps/s on one thread",
            check.robot, check.task, check.seconds, check.max_joint_deviation, check.tcp_height, check.steps_per_second
        );
        for w in &check.warnings {
            eprintln!("rwm: warning: {w}");
        }
        println!("{}", serde_json::to_string(&check)?);
        if !check.warnings.is_empty() {
            anyhow::bail!("{} problem(s) found (above)", check.warnings.len());
        }
        return Ok(());
    }
    let check =
        rwm_actors::check::check_standing(&args.robot, args.task.as_deref(), binding.as_ref(), args.envs, args.seconds)
            .with_context(|| format!("checking {}", args.robot))?;
    eprintln!(
        "rwm: {} / {}: {} of {} fell in {} s at zero action; feet in contact {:?} %; {:.0} control steps/s on one thread",
        check.robot,
        check.task,
        check.falls,
        check.envs,
        check.seconds,
        check.foot_contact.iter().map(|s| (100.0 * s).round()).collect::<Vec<_>>(),
        check.steps_per_second
    );
    for w in &check.warnings {
        eprintln!("rwm: warning: {w}");
    }
    println!("{}", serde_json::to_string(&check)?);
    if !check.warnings.is_empty() {
        anyhow::bail!("{} problem(s) found (above)", check.warnings.len());
    }
    Ok(())
}
