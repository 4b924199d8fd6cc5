//! `rwm pretrain`: trains the world model p on recorded MCAP files (from `rwm collect`, an
//! earlier `rwm launch`, or a real robot's recording) before any policy is trained, as the
//! paper pretrains RWM on offline data (section 4, Table 1: 6 M transitions, 50 minutes).
//!
//! The recording's later batches (`--holdout`, by recording order) are held out: the
//! progress lines give p's autoregressive relative error on them beside the error of
//! predicting no change. The result is a learner checkpoint (world model trained, policy
//! untrained and never published: version 0) that `rwm launch --pretrained DIR` starts the
//! cluster's learner from.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rwm_learner::replay::ReplayBuffer;
use rwm_learner::runner::Mbpo;
use rwm_nets::device::DeviceChoice;
use rwm_protocol::spec::spec_digest;

use crate::config::ClusterConfig;

/// `rwm pretrain` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct PretrainArgs {
    /// MCAP files or folders of them (repeatable), e.g. runs/collect-<t>/mcap.
    #[arg(long, required = true)]
    pub(crate) dataset: Vec<PathBuf>,
    /// The cluster configuration (TOML) whose robot and `[learner.mbpo]` settings to train
    /// with (default: the defaults with --robot/--task).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Robot (built-in name or .urdf path), when no --config.
    #[arg(long, default_value = "anymal", conflicts_with = "config")]
    pub(crate) robot: String,
    /// Task, when no --config (default: the robot's own).
    #[arg(long, conflicts_with = "config")]
    pub(crate) task: Option<String>,
    /// Folder the checkpoint is written to (`rwm launch --pretrained` takes it).
    #[arg(long, default_value = "runs/pretrained")]
    pub(crate) out: PathBuf,
    /// World-model training steps at most.
    #[arg(long, default_value_t = 2000)]
    pub(crate) steps: u64,
    /// Wall-time budget in seconds (training stops at the first of --steps and this).
    #[arg(long, default_value_t = 600.0)]
    pub(crate) budget_s: f64,
    /// Fraction of the recording (its last batches) held out for the error report.
    #[arg(long, default_value_t = 0.1)]
    pub(crate) holdout: f64,
    /// Steps between held-out error reports.
    #[arg(long, default_value_t = 100)]
    pub(crate) report_every: u64,
    /// Held-out windows per report.
    #[arg(long, default_value_t = 256)]
    pub(crate) report_windows: usize,
    /// Where the world model trains: cpu, cuda or auto (CUDA when libtorch sees a GPU);
    /// default: the configuration's `learner.device` (auto).
    #[arg(long)]
    pub(crate) device: Option<DeviceChoice>,
}

/// Trains, reporting progress, and writes the checkpoint.
pub(crate) fn run(args: PretrainArgs) -> anyhow::Result<()> {
    if !(0.0..1.0).contains(&args.holdout) {
        bail!("--holdout {} must be in [0, 1): the share of the recording kept out of training", args.holdout);
    }
    let config = match &args.config {
        Some(path) => ClusterConfig::load(path)?,
        None => {
            let mut c = ClusterConfig::default();
            c.robot.name.clone_from(&args.robot);
            c.robot.task = args.task.clone().unwrap_or_default();
            c.checked()?
        }
    };
    tch::set_num_threads(config.learner.threads.clamp(1, 64) as i32);
    tch::manual_seed(config.learner.mbpo.seed as i64);
    let robot = config.robot.build(1, 0)?;
    let spec = rwm_actors::spec_of(&robot, "cluster");
    drop(robot);
    let digest = spec_digest(&spec);

    let dataset = rwm_protocol::log::read_dataset(&args.dataset)?;
    let (ours, others): (Vec<_>, Vec<_>) = dataset.batches.iter().partition(|b| b.spec_digest == digest);
    if ours.is_empty() {
        bail!(
            "none of the {} batches in {:?} is of {} / {} (spec {digest}); record with that robot and task",
            dataset.batches.len(),
            args.dataset,
            spec.robot,
            spec.task
        );
    }
    let held_from = ours.len() - ((ours.len() as f64 * args.holdout).round() as usize).min(ours.len() - 1);
    let device = args.device.unwrap_or(config.learner.device).resolve()?;
    let mut mbpo = Mbpo::new(config.learner.mbpo.clone(), &spec, device)?;
    let mut held = ReplayBuffer::new(config.learner.mbpo.replay_capacity);
    let (mut train_n, mut held_n) = (0, 0);
    for (i, batch) in ours.iter().enumerate() {
        if !batch.all_finite() || batch.check_against(&spec).is_err() {
            continue;
        }
        if i < held_from {
            train_n += mbpo.add_transitions(batch)?;
        } else {
            held_n += held.add_batch(batch, spec.obs_dim(), spec.act_dim(), spec.priv_dim())?;
        }
    }
    let window = config.learner.mbpo.world_model.window_len();
    eprintln!(
        "rwm pretrain: {} / {}: {train_n} training and {held_n} held-out transitions from {} files ({} batches of other specs skipped); window {window}; device {}",
        spec.robot,
        spec.task,
        dataset.files.len(),
        others.len(),
        rwm_nets::device::describe(device)
    );
    if !mbpo.has_enough_data() {
        bail!(
            "{train_n} training transitions are not enough for windows of {window} steps (learner.mbpo.min_transitions = {}); record more",
            config.learner.mbpo.min_transitions
        );
    }
    // The normalization p trains with, so that step 0 reports the untrained model in it.
    mbpo.prepare_model_training()?;
    let mut rng = StdRng::seed_from_u64(config.learner.mbpo.seed ^ 0x5eed);
    let started = Instant::now();
    let mut report = |mbpo: &Mbpo, step: u64, train_error: f64| -> anyhow::Result<serde_json::Value> {
        let (held_error, no_change, epistemic) = if held.windows_available(window) > 0 {
            let windows = held.sample_windows(args.report_windows, window, &mut rng)?;
            let stats = mbpo.trainer().evaluate(&windows)?;
            (Some(stats.relative_error), Some(mbpo.trainer().no_change_relative_error(&windows)?), stats.epistemic)
        } else {
            (None, None, None)
        };
        let line = serde_json::json!({
            "step": step,
            "wall_s": started.elapsed().as_secs_f64(),
            "train_relative_error": train_error,
            "heldout_relative_error": held_error,
            "heldout_no_change_error": no_change,
            "heldout_epistemic": epistemic,
        });
        // With an ensemble, u beside the error it should predict (RWM-U).
        let u = epistemic.map_or(String::new(), |c| {
            format!("  u {:.4} (correlation with the error {:.2})", c.mean, c.error_correlation)
        });
        eprintln!(
            "step {step:>6}  {:>6.0} s  train error {train_error:.3}  held-out error {}  (no change: {}){u}",
            started.elapsed().as_secs_f64(),
            held_error.map_or("-".into(), |e| format!("{e:.3}")),
            no_change.map_or("-".into(), |e| format!("{e:.3}")),
        );
        Ok(line)
    };
    let first = report(&mbpo, 0, f64::NAN)?;
    let mut last = first.clone();
    let mut step = 0;
    while step < args.steps && started.elapsed().as_secs_f64() < args.budget_s {
        let stats = mbpo.train_world_model()?.context("the world model could not train on this data")?;
        step += 1;
        if step % args.report_every.max(1) == 0 || step == args.steps {
            last = report(&mbpo, step, stats.relative_error)?;
        }
    }
    // Version 1 of p: a learner that resumes from this republishes it; the policy stays 0.
    mbpo.publish_model()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let checkpoint = mbpo.save_checkpoint(&args.out)?;
    println!(
        "{}",
        serde_json::json!({
            "checkpoint": checkpoint.display().to_string(),
            "training_transitions": train_n,
            "heldout_transitions": held_n,
            "steps": step,
            "wall_s": started.elapsed().as_secs_f64(),
            "first": first,
            "last": last,
        })
    );
    Ok(())
}
