//! `rwm train-model-free`: PPO directly on the simulator for any built-in robot or URDF
//! with a task (the paper's Table 1 right column), in one process with no zenoh.
//!
//! The environments of one [`rwm_actors::VecEnv`] are stepped on `--threads` OS threads;
//! libtorch runs on `--torch-threads` (default 1). One progress line per iteration at most every `--print-every-s`
//! seconds (CleanRL names: `charts/…`, `losses/…`, `reward/…`), then one JSON summary line:
//! transitions, wall time, mean episode return at the start and the end, the mean
//! per-step value of the tracking term (`track_lin_vel_xy` where the task has it: the
//! fraction of its maximum of 1) at the start and the end, every reward term's mean per-step
//! value at the start and the end, whether the return rose, and the final policy's score in
//! the task's own evaluation in the true simulator (`rwm_learner::policy_eval`), the same
//! measure the cluster's learner and `rwm launch` report.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use rwm_learner::model_free::{train_recording, IterationReport, ModelFreeConfig};
use rwm_learner::policy_eval::{evaluate_policy, PolicyEvaluation};
use serde::Serialize;

use crate::shell::RobotArgs;

/// The reward term whose per-step value is reported as the tracking reward.
const TRACKING_TERM: &str = "track_lin_vel_xy";

/// Reports averaged at the start and at the end of the run to judge whether it improved.
const WINDOW: usize = 10;

/// Model-free PPO's defaults: the flags below take theirs from here.
fn defaults() -> ModelFreeConfig {
    ModelFreeConfig::default()
}

/// `rwm train-model-free` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ModelFreeArgs {
    #[command(flatten)]
    pub(crate) robot: RobotArgs,
    /// Parallel environments.
    #[arg(long, default_value_t = defaults().envs)]
    pub(crate) envs: usize,
    /// Control steps per environment per PPO iteration (rsl_rl's legged default: 24).
    #[arg(long, default_value_t = defaults().steps_per_iteration)]
    pub(crate) steps_per_iteration: usize,
    /// Wall-time budget in seconds (training stops after the iteration that passes it).
    #[arg(long, default_value_t = defaults().budget_seconds.unwrap_or(f64::INFINITY))]
    pub(crate) budget_s: f64,
    /// At most this many PPO iterations.
    #[arg(long, default_value_t = defaults().iterations)]
    pub(crate) iterations: usize,
    /// Seed of the simulator and of libtorch.
    #[arg(long, default_value_t = defaults().seed)]
    pub(crate) seed: u64,
    /// Simulator threads (0: every core this process may use).
    #[arg(long, default_value_t = defaults().sim_threads)]
    pub(crate) threads: usize,
    /// libtorch threads for action sampling (default 1: the networks are small, and a second
    /// OpenMP thread spin-waits on the cores the simulator threads need).
    #[arg(long, default_value_t = 1)]
    pub(crate) torch_threads: usize,
    /// libtorch threads for the PPO update, while the simulator threads are idle (0: as
    /// many as --threads).
    #[arg(long, default_value_t = defaults().update_threads)]
    pub(crate) update_threads: usize,
    /// Initial standard deviation of the Gaussian policy (rsl_rl: 1.0).
    #[arg(long, default_value_t = defaults().init_std)]
    pub(crate) init_std: f64,
    /// Factor on the actor's initial output layer (1.0: libtorch's init, as rsl_rl; 0.01,
    /// as CleanRL, starts the policy's mean at about zero action, which a robot that stands
    /// under PD at its default pose, like g1, survives while it explores).
    #[arg(long, default_value_t = defaults().actor_output_gain)]
    pub(crate) actor_output_gain: f64,
    /// Seconds between progress lines (0: every iteration).
    #[arg(long, default_value_t = 10.0)]
    pub(crate) print_every_s: f64,
    /// Save the final policy (PPO checkpoint folder) here; with --eval-every, also after
    /// every periodic evaluation, so that a stopped run keeps its last evaluated policy.
    #[arg(long)]
    pub(crate) save: Option<PathBuf>,
    /// Also evaluate the policy in the true simulator every this many iterations (0: only
    /// the final policy, after training).
    #[arg(long, default_value_t = defaults().eval_every)]
    pub(crate) eval_every: usize,
    /// Where the actor-critic computes: cpu, cuda or auto (CUDA when libtorch sees a GPU).
    #[arg(long, default_value_t = defaults().device)]
    pub(crate) device: rwm_nets::device::DeviceChoice,
    /// Also record every transition PPO collects to MCAP files in this folder (one batch
    /// per PPO iteration, read back like a recorder's): the data of a sequence of
    /// suboptimal policies, for `rwm pretrain` (paper A.4.3).
    #[arg(long)]
    pub(crate) record: Option<PathBuf>,
    /// With --record: leave out the first this many transitions, so that the recording holds
    /// the policies of the run's end (logs of a nearly trained policy, RWM-U's offline data).
    #[arg(long, default_value_t = 0, requires = "record")]
    pub(crate) record_after: u64,
    /// With --record: keep one PPO iteration in this many (the 1st, the K+1st, ...), so
    /// that a recording of a given size spans the whole run, from the first policy to the
    /// last (the mix of policies offline learning needs: falls as well as walking).
    #[arg(long, default_value_t = 1, requires = "record", value_parser = clap::value_parser!(u64).range(1..))]
    pub(crate) record_every: u64,
    /// Hidden layers of the actor and of the critic, e.g. 64,64 (rsl_rl's legged default:
    /// 512,256,128; the paper's policy: 128,128,128).
    #[arg(long, value_delimiter = ',', default_values_t = defaults().hidden)]
    pub(crate) hidden: Vec<usize>,
}

/// The final JSON line.
#[derive(Debug, Serialize)]
struct Summary {
    robot: String,
    task: String,
    envs: usize,
    threads: usize,
    iterations: usize,
    transitions: u64,
    wall_s: f64,
    /// Of the wall time: rollouts (simulator + action sampling) and PPO updates.
    rollout_s: f64,
    update_s: f64,
    transitions_per_s: f64,
    episodes: u64,
    /// Mean episode return (last E episodes) of the first reports with finished episodes.
    first_episode_return: Option<f64>,
    /// The same over the last reports.
    final_episode_return: Option<f64>,
    final_episode_length: Option<f64>,
    /// Mean reward per transition, first and last reports.
    first_step_reward: f64,
    final_step_reward: f64,
    /// Mean per-step value of the tracking term (fraction of its maximum), first and last
    /// reports; `None` for a task without it.
    first_tracking: Option<f64>,
    final_tracking: Option<f64>,
    best_tracking: Option<f64>,
    /// Mean per-step value (before weight and dt) of every reward term, first and last
    /// reports, by term name.
    first_reward_terms: BTreeMap<String, f64>,
    final_reward_terms: BTreeMap<String, f64>,
    /// final_episode_return > first_episode_return.
    return_rose: Option<bool>,
    /// The final policy in the task's own evaluation (true simulator, deterministic policy).
    final_evaluation: PolicyEvaluation,
    /// The best periodic evaluation (`--eval-every`), if any ran.
    best_evaluation: Option<PolicyEvaluation>,
}

fn tracking(r: &IterationReport) -> Option<f64> {
    r.reward_terms.iter().find(|t| t.name == TRACKING_TERM).map(|t| t.mean_value)
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

fn progress_line(r: &IterationReport) -> String {
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    format!(
        "iter {:5} charts/global_step {:9} charts/wall_s {:7.1} (rollout {:.0} update {:.0}) charts/episodic_return {} charts/episodic_length {} reward/step {:.4} reward/{TRACKING_TERM} {} losses/value_loss {:.4} losses/approx_kl {:.4} charts/action_std {:.3}",
        r.iteration,
        r.transitions,
        r.wall_s,
        r.rollout_s,
        r.update_s,
        opt(r.mean_episode_return),
        opt(r.mean_episode_length),
        r.mean_step_reward,
        opt(tracking(r)),
        r.update.value_loss,
        r.update.approx_kl,
        r.update.action_std,
    )
}

impl ModelFreeArgs {
    /// The training configuration these flags describe.
    fn config(&self) -> anyhow::Result<ModelFreeConfig> {
        Ok(ModelFreeConfig {
            robot: self.robot.robot.clone(),
            task: self.robot.task.clone(),
            binding: self.robot.load_binding()?,
            envs: self.envs,
            steps_per_iteration: self.steps_per_iteration,
            iterations: self.iterations,
            budget_seconds: self.budget_s.is_finite().then_some(self.budget_s),
            hidden: self.hidden.clone(),
            init_std: self.init_std,
            actor_output_gain: self.actor_output_gain,
            seed: self.seed,
            sim_threads: self.threads,
            update_threads: self.update_threads,
            device: self.device,
            eval_every: self.eval_every,
            checkpoint: self.save.clone(),
            ..ModelFreeConfig::default()
        })
    }
}

/// Trains, printing progress and the summary.
pub(crate) fn run(args: ModelFreeArgs) -> anyhow::Result<()> {
    let threads = match args.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    tch::set_num_threads(args.torch_threads.max(1) as i32);
    let cfg = ModelFreeConfig { sim_threads: threads, ..args.config()? };
    let probe = rwm_actors::robot_with_binding(&cfg.robot, cfg.task.as_deref(), cfg.binding.as_ref(), 1, 0)
        .with_context(|| format!("building robot {:?}", cfg.robot))?;
    let task = rwm_actors::Robot::info(&probe).task.clone();
    // Both hooks write to it, one after the other, never at once.
    let recording = std::cell::RefCell::new(
        args.record
            .as_deref()
            .map(|dir| {
                super::recording::Recording::new(
                    dir,
                    &probe,
                    cfg.envs,
                    "model-free",
                    format!("model-free-{}", args.seed),
                )
            })
            .transpose()?,
    );
    drop(probe);
    println!("config: {}", serde_json::to_string(&cfg)?);
    let mut reports: Vec<IterationReport> = Vec::new();
    let mut last_print: Option<Instant> = None;
    let mut record_error: Option<anyhow::Error> = None;
    // Transitions collected so far, for --record-after, and the iteration collecting.
    let mut collected = 0u64;
    let iteration = std::cell::Cell::new(0u64);
    let trained = train_recording(
        &cfg,
        |r| {
            if last_print.is_none_or(|t| t.elapsed().as_secs_f64() >= args.print_every_s) {
                println!("{}", progress_line(r));
                last_print = Some(Instant::now());
            }
            // Every periodic evaluation, so that a run's learning curve (real transitions
            // against the task's score) can be read from its output.
            if let Some(e) = &r.eval {
                println!(
                    "eval iter {:5} charts/global_step {:9} charts/wall_s {:7.1} {}",
                    r.iteration,
                    r.transitions,
                    r.wall_s,
                    e.describe()
                );
            }
            reports.push(r.clone());
            if let Some(rec) = recording.borrow_mut().as_mut() {
                if let Err(e) = rec.flush_iteration() {
                    record_error.get_or_insert(e);
                }
            }
            iteration.set(r.iteration as u64 + 1);
        },
        |steps| {
            collected += steps.len() as u64;
            if collected <= args.record_after || iteration.get() % args.record_every != 0 {
                return;
            }
            if let Some(rec) = recording.borrow_mut().as_mut() {
                rec.push(steps);
            }
        },
    )
    .with_context(|| format!("model-free PPO on {} / {task}", cfg.robot))?;
    if let Some(e) = record_error {
        return Err(e.context("recording the transitions"));
    }
    if let (Some(rec), Some(dir)) = (recording.into_inner(), &args.record) {
        let (files, transitions) = rec.finish()?;
        eprintln!("recorded {transitions} transitions to {files} MCAP file(s) in {}", dir.join("mcap").display());
    }
    let last = reports.last().context("no PPO iteration ran (--iterations 0?)")?;
    if last_print.is_some() {
        println!("{}", progress_line(last));
    }
    if let Some(dir) = &args.save {
        trained.ppo.save(dir).with_context(|| format!("saving the policy to {}", dir.display()))?;
    }

    let final_evaluation = match &last.eval {
        Some(e) => e.clone(),
        None => evaluate_policy(&cfg.robot, cfg.task.as_deref(), cfg.binding.as_ref(), trained.ppo.policy(), &cfg.eval)
            .context("evaluating the final policy in the true simulator")?,
    };
    eprintln!("final evaluation in the true simulator: {}", final_evaluation.describe());

    let with_return: Vec<f64> = reports.iter().filter_map(|r| r.mean_episode_return).collect();
    let head = |v: &[f64]| mean(v.iter().take(WINDOW).copied());
    let tail = |v: &[f64]| mean(v.iter().rev().take(WINDOW).copied());
    let track: Vec<f64> = reports.iter().filter_map(tracking).collect();
    let step: Vec<f64> = reports.iter().map(|r| r.mean_step_reward).collect();
    let (first_return, final_return) = (head(&with_return), tail(&with_return));
    let term_means = |window: &[IterationReport]| -> BTreeMap<String, f64> {
        let names = window.first().map(|r| r.reward_terms.iter().map(|t| t.name.clone()).collect::<Vec<_>>());
        names
            .unwrap_or_default()
            .into_iter()
            .enumerate()
            .filter_map(|(i, name)| {
                mean(window.iter().filter_map(|r| r.reward_terms.get(i)).map(|t| t.mean_value)).map(|m| (name, m))
            })
            .collect()
    };
    let n = reports.len();
    let (first_terms, final_terms) =
        (term_means(&reports[..WINDOW.min(n)]), term_means(&reports[n.saturating_sub(WINDOW)..]));
    let summary = Summary {
        robot: cfg.robot.clone(),
        task,
        envs: cfg.envs,
        threads,
        iterations: reports.len(),
        transitions: last.transitions,
        wall_s: last.wall_s,
        rollout_s: last.rollout_s,
        update_s: last.update_s,
        transitions_per_s: last.transitions as f64 / last.wall_s.max(1e-9),
        episodes: last.episodes,
        first_episode_return: first_return,
        final_episode_return: final_return,
        final_episode_length: last.mean_episode_length,
        first_step_reward: head(&step).unwrap_or(f64::NAN),
        final_step_reward: tail(&step).unwrap_or(f64::NAN),
        first_tracking: head(&track),
        final_tracking: tail(&track),
        best_tracking: track.iter().copied().reduce(f64::max),
        first_reward_terms: first_terms,
        final_reward_terms: final_terms,
        return_rose: first_return.zip(final_return).map(|(a, b)| b > a),
        final_evaluation,
        best_evaluation: trained.best_eval.clone(),
    };
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser as _;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: ModelFreeArgs,
    }

    /// `rwm train-model-free` with no flags trains `ModelFreeConfig::default()`.
    #[test]
    fn flag_defaults_are_the_config_defaults() {
        let cfg = Cli::try_parse_from(["train-model-free"]).unwrap().args.config().unwrap();
        let default = ModelFreeConfig::default();
        assert_eq!(serde_json::to_value(&cfg).unwrap(), serde_json::to_value(&default).unwrap());
        let cfg = Cli::try_parse_from(["train-model-free", "--envs", "8", "--budget-s", "60"]).unwrap().args.config();
        let cfg = cfg.unwrap();
        assert_eq!((cfg.envs, cfg.budget_seconds), (8, Some(60.0)));
    }
}
