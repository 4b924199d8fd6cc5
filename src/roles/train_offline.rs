//! `rwm train-offline`: a policy from recordings alone, the offline workflow of RWM-U
//! (arXiv 2504.16680): record the robot, train from the recording, deploy.
//!
//! 1. *world model*: p (with `learner.mbpo.ensemble` heads for RWM-U's uncertainty) trains
//!    on the recordings, each with a weight (its copies in D), as `rwm pretrain` does,
//!    with each recording's last batches held out for the error and u's calibration;
//! 2. *policy*: MOPO-PPO in that fixed p ([`rwm_learner::offline`]), imagined as
//!    `[imaginers]` says (penalty lambda u, relative to u on the data, early stop);
//! 3. *evaluation*: the final policy on fresh episodes of the nominal simulator and of the
//!    shifted one (`--eval-shift`, the stand-in for the real robot). The simulator only
//!    judges: no simulated transition reaches training, and the evaluations along the way
//!    choose nothing.
//!
//! The checkpoint (`OUT/ckpt-*`, written at every evaluation and at the end) is a learner
//! checkpoint: `rwm play --policy` and `rwm export --policy` take it, `rwm launch
//! --pretrained` starts a cluster from it.
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use rwm_actors::RobotShift;
use rwm_learner::offline::{train_policy_in_model, OfflineConfig};
use rwm_learner::policy_eval::{evaluate_policy_watched, PolicyEvalConfig, PolicyEvaluation, WatchOptions};
use rwm_nets::device::DeviceChoice;

use super::pretrain::{train_model, ModelStage, Recording};
use crate::config::ClusterConfig;

/// `rwm train-offline` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct TrainOfflineArgs {
    /// MCAP files or folders of them (repeatable), e.g. runs/collect-<t>/mcap; all of the
    /// robot and task being trained.
    #[arg(long, required = true)]
    pub(crate) dataset: Vec<PathBuf>,
    /// Whole-number weight of each --dataset, in order, comma-separated (default: 1 each):
    /// a recording of weight 4 is sampled four times as often per transition.
    #[arg(long, value_delimiter = ',')]
    pub(crate) weights: Vec<u32>,
    /// Only the first this many transitions of each --dataset, in order, comma-separated
    /// (0: all; default: all of each).
    #[arg(long, value_delimiter = ',')]
    pub(crate) max_transitions: Vec<u64>,
    /// The cluster configuration (TOML): robot, `[learner.mbpo]` (world model, ensemble,
    /// PPO) and `[imaginers]` (envs, steps, horizon, uncertainty penalty and stop); default
    /// the defaults with --robot/--task.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Robot (built-in name or .urdf path), when no --config.
    #[arg(long, default_value = "anymal", conflicts_with = "config")]
    pub(crate) robot: String,
    /// Task, when no --config (default: the robot's own).
    #[arg(long, conflicts_with = "config")]
    pub(crate) task: Option<String>,
    /// RWM-U's lambda on the ensemble's disagreement u (default: the configuration's
    /// `imaginers.uncertainty_penalty`).
    #[arg(long)]
    pub(crate) penalty: Option<f64>,
    /// World-model training steps at most.
    #[arg(long, default_value_t = 100_000_000)]
    pub(crate) model_steps: u64,
    /// Wall-time budget of the world-model stage, seconds.
    #[arg(long, default_value_t = 300.0)]
    pub(crate) model_budget_s: f64,
    /// PPO updates in the world model at most.
    #[arg(long, default_value_t = 1_000_000)]
    pub(crate) policy_iterations: u64,
    /// Wall-time budget of the policy stage, seconds.
    #[arg(long, default_value_t = 900.0)]
    pub(crate) policy_budget_s: f64,
    /// Share of each recording (its last batches) held out for the world model's error.
    #[arg(long, default_value_t = 0.1)]
    pub(crate) holdout: f64,
    /// Seconds between progress evaluations in the true simulator (16 episodes, nominal
    /// robot; they are only shown, they choose nothing); 0: none.
    #[arg(long, default_value_t = 120.0)]
    pub(crate) eval_every_s: f64,
    /// Episodes of the final evaluation, on each robot.
    #[arg(long, default_value_t = 32)]
    pub(crate) eval_episodes: usize,
    /// Seed of the final evaluation's episodes (default: derived from --seed).
    #[arg(long)]
    pub(crate) eval_seed: Option<u64>,
    /// The robot the final policy is also judged on, as the stand-in for the real one:
    /// `real`, `nominal` (only the nominal robot) or `friction=F,mass=KG,gain=G,effort=E,latency=STEPS`.
    #[arg(long, default_value = "real")]
    pub(crate) eval_shift: RobotShift,
    /// Seed of the world model, the policy and the choice of start histories.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Folder the checkpoints are written to.
    #[arg(long, default_value = "runs/offline")]
    pub(crate) out: PathBuf,
    /// Where the networks train: cpu, cuda or auto (default: the configuration's
    /// `learner.device`).
    #[arg(long)]
    pub(crate) device: Option<DeviceChoice>,
}

/// The final evaluation's seed for `--seed seed`: episodes of its own for every seed,
/// none the learner's or `rwm bench compare`'s.
pub(crate) fn eval_seed_of(seed: u64) -> u64 {
    9_000_000 + seed.wrapping_mul(1_013)
}

/// Trains, reporting progress, and prints a JSON summary.
pub(crate) fn run(args: TrainOfflineArgs) -> anyhow::Result<()> {
    let mut config = match &args.config {
        Some(path) => ClusterConfig::load(path)?,
        None => {
            let mut c = ClusterConfig::default();
            c.robot.name.clone_from(&args.robot);
            c.robot.task = args.task.clone().unwrap_or_default();
            c.checked()?
        }
    };
    config.learner.mbpo.seed = args.seed;
    if let Some(lambda) = args.penalty {
        if !(lambda.is_finite() && lambda >= 0.0) {
            bail!("--penalty {lambda}: give lambda >= 0");
        }
        config.imaginers.uncertainty_penalty = lambda;
    }
    if config.imaginers.uncertainty_penalty > 0.0 && config.learner.mbpo.ensemble() < 2 {
        bail!(
            "an uncertainty penalty of {} needs an ensemble: set learner.mbpo.ensemble to 2 or more (RWM-U: 5)",
            config.imaginers.uncertainty_penalty
        );
    }
    let weights = match args.weights.len() {
        0 => vec![1; args.dataset.len()],
        n if n == args.dataset.len() => args.weights.clone(),
        n => bail!("--weights has {n} values for {} --dataset: give one per recording, in order", args.dataset.len()),
    };
    let limits = match args.max_transitions.len() {
        0 => vec![0; args.dataset.len()],
        n if n == args.dataset.len() => args.max_transitions.clone(),
        n => bail!(
            "--max-transitions has {n} values for {} --dataset: give one per recording, in order (0: all)",
            args.dataset.len()
        ),
    };
    let datasets: Vec<Recording> = args
        .dataset
        .iter()
        .zip(weights)
        .zip(limits)
        .map(|((path, weight), limit)| Recording { path: path.clone(), weight, limit: (limit > 0).then_some(limit) })
        .collect();
    if !config.robot.shift.is_nominal() {
        bail!("[robot.shift] is for robots that record; judge a shifted robot with --eval-shift");
    }
    let eval_seed = args.eval_seed.unwrap_or_else(|| eval_seed_of(args.seed));
    let started = Instant::now();

    let stage = ModelStage {
        steps: args.model_steps,
        budget_s: args.model_budget_s,
        holdout: args.holdout,
        report_every: 500,
        report_windows: 256,
        device: args.device,
        name: "rwm train-offline [world model]",
    };
    let mut trained = train_model(&config, &datasets, &stage)?;
    let model_s = started.elapsed().as_secs_f64();
    let mut mbpo = trained.mbpo;
    mbpo.publish_model()?;
    let task = rwm_actors::task_by_name(&trained.spec.task)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;

    let imagination = config.imaginers.imagination();
    let offline = OfflineConfig {
        envs: config.imaginers.envs,
        imagination: imagination.clone(),
        iterations: args.policy_iterations,
        budget_s: args.policy_budget_s,
        seed: args.seed ^ 0x0ff1,
        persistent: config.imaginers.persistent,
    };
    eprintln!(
        "rwm train-offline [policy]: MOPO-PPO in the fixed world model, {} imagined envs x {} steps per update, horizon {}, penalty {} ({}), early stop {}",
        offline.envs,
        imagination.steps,
        imagination.horizon,
        imagination.uncertainty_penalty,
        if imagination.uncertainty_relative { "above u on the data" } else { "on u" },
        imagination.uncertainty_stop
    );
    let (robot, task_name) = (config.robot.name.clone(), trained.spec.task.clone());
    let binding = config.robot.load_binding()?;
    let judge = |policy: &rwm_nets::policy::ActorCritic, episodes: usize, seed: u64, shift: RobotShift| {
        let options = WatchOptions { shift, ..WatchOptions::default() };
        evaluate_policy_watched(
            &robot,
            Some(&task_name),
            binding.as_ref(),
            policy,
            &PolicyEvalConfig { episodes, seed },
            &options,
            &mut |_, _| {},
        )
    };
    let mut last_eval = Instant::now();
    let mut last_line = Instant::now() - std::time::Duration::from_secs(3600);
    let mut curve: Vec<serde_json::Value> = Vec::new();
    let mut last_imagined = 0u64;
    let iterations = train_policy_in_model(&mut mbpo, task.as_ref(), &offline, &mut |mbpo, it| {
        last_imagined = it.imagined_transitions;
        let s = &it.imagination;
        let due = args.eval_every_s > 0.0 && last_eval.elapsed().as_secs_f64() >= args.eval_every_s;
        if due || last_line.elapsed().as_secs_f64() >= 10.0 {
            let mut line = format!(
                "it {:5} {:6.0} s  imagined {:>10}  reward/step {:.4}  u {:.4}  stops {}  falls {}  std {:.3}  kl {:.4}  refused {}",
                it.iteration,
                it.wall_s,
                it.imagined_transitions,
                s.mean_reward,
                s.mean_uncertainty,
                s.uncertainty_stops,
                s.terminations,
                it.update.action_std,
                it.update.approx_kl,
                it.refused_rollouts
            );
            if due {
                let e = judge(mbpo.ppo().policy(), 16, eval_seed ^ it.iteration, RobotShift::default())?;
                line += &format!("  || true simulator: {}", e.describe());
                curve.push(serde_json::json!({
                    "iteration": it.iteration, "wall_s": it.wall_s, "imagined": it.imagined_transitions,
                    "imagined_reward_per_step": s.mean_reward, "true_reward_per_step": e.reward_per_step,
                    "score": e.score, "falls": e.falls,
                }));
                mbpo.save_checkpoint(&args.out)?;
                last_eval = Instant::now();
            }
            eprintln!("{line}");
            last_line = Instant::now();
        }
        Ok(ControlFlow::Continue(()))
    })?;
    let policy_s = started.elapsed().as_secs_f64() - model_s;
    let checkpoint = mbpo.save_checkpoint(&args.out)?;
    let policy = mbpo.ppo().policy();
    let nominal = judge(policy, args.eval_episodes, eval_seed, RobotShift::default())?;
    eprintln!("rwm train-offline: final policy, nominal robot (seed {eval_seed}): {}", nominal.describe());
    let shifted: Option<PolicyEvaluation> = match args.eval_shift.is_nominal() {
        true => None,
        false => {
            let e = judge(policy, args.eval_episodes, eval_seed, args.eval_shift)?;
            eprintln!("rwm train-offline: final policy, shifted robot {}: {}", args.eval_shift, e.describe());
            Some(e)
        }
    };
    println!(
        "{}",
        serde_json::json!({
            "checkpoint": checkpoint.display().to_string(),
            "world_model": trained.summary.take(),
            "model_s": model_s,
            "policy_s": policy_s,
            "policy_iterations": iterations,
            "imagined_transitions": last_imagined,
            "penalty": imagination.uncertainty_penalty,
            "ensemble": config.learner.mbpo.ensemble(),
            "eval_seed": eval_seed,
            "final_evaluation": nominal,
            "shift": args.eval_shift.to_string(),
            "shifted_evaluation": shifted,
            "curve": curve,
        })
    );
    Ok(())
}
