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
    let config = match &args.config {
        Some(path) => ClusterConfig::load(path)?,
        None => {
            let mut c = ClusterConfig::default();
            c.robot.name.clone_from(&args.robot);
            c.robot.task = args.task.clone().unwrap_or_default();
            c.checked()?
        }
    };
    let datasets: Vec<Recording> =
        args.dataset.iter().map(|p| Recording { path: p.clone(), weight: 1, limit: None }).collect();
    let stage = ModelStage {
        steps: args.steps,
        budget_s: args.budget_s,
        holdout: args.holdout,
        report_every: args.report_every,
        report_windows: args.report_windows,
        device: args.device,
        name: "rwm pretrain",
    };
    let mut trained = train_model(&config, &datasets, &stage)?;
    // Version 1 of p: a learner that resumes from this republishes it; the policy stays 0.
    trained.mbpo.publish_model()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let checkpoint = trained.mbpo.save_checkpoint(&args.out)?;
    let mut summary = trained.summary;
    summary["checkpoint"] = checkpoint.display().to_string().into();
    println!("{summary}");
    Ok(())
}

/// The world-model stage of `rwm pretrain` and `rwm train-offline`.
pub(crate) struct ModelStage {
    /// Training steps at most.
    pub(crate) steps: u64,
    /// Wall-time budget, seconds.
    pub(crate) budget_s: f64,
    /// Share of each recording (its last batches) held out for the error report.
    pub(crate) holdout: f64,
    /// Steps between reports.
    pub(crate) report_every: u64,
    /// Held-out windows per report.
    pub(crate) report_windows: usize,
    /// Device override.
    pub(crate) device: Option<DeviceChoice>,
    /// Who reports (the progress lines' prefix).
    pub(crate) name: &'static str,
}

/// One recording a world model trains on.
pub(crate) struct Recording {
    /// MCAP file or folder of them.
    pub(crate) path: PathBuf,
    /// Copies of its training part in D: a recording of weight 4 is sampled four times as
    /// often per transition (at least 1).
    pub(crate) weight: u32,
    /// Only its first batches, up to this many transitions (by recording order).
    pub(crate) limit: Option<u64>,
}

/// A world model trained on recordings, with what it was trained on.
pub(crate) struct TrainedModel {
    /// The learner core: p trained, D holding the training part of the recordings.
    pub(crate) mbpo: Mbpo,
    /// The robot's spec.
    pub(crate) spec: rwm_protocol::RobotSpec,
    /// Transitions of each recording, training and held out: `training_transitions`,
    /// `heldout_transitions`, `steps`, `wall_s`, the `first` and `last` reports.
    pub(crate) summary: serde_json::Value,
}

/// Trains p of `config` on `datasets`, reporting the held-out error.
pub(crate) fn train_model(
    config: &ClusterConfig,
    datasets: &[Recording],
    stage: &ModelStage,
) -> anyhow::Result<TrainedModel> {
    if !(0.0..1.0).contains(&stage.holdout) {
        bail!("--holdout {} must be in [0, 1): the share of the recording kept out of training", stage.holdout);
    }
    if let Some(r) = datasets.iter().find(|r| r.weight == 0) {
        bail!("recording {} has weight 0: give each a whole number of copies, at least 1", r.path.display());
    }
    tch::set_num_threads(config.learner.threads.clamp(1, 64) as i32);
    tch::manual_seed(config.learner.mbpo.seed as i64);
    let robot = config.robot.build(1, 0)?;
    let spec = rwm_actors::spec_of(&robot, "cluster");
    drop(robot);
    let digest = spec_digest(&spec);

    let mut parts = Vec::new();
    let (mut files, mut other_specs) = (0, 0);
    for Recording { path, weight, limit } in datasets {
        let dataset = rwm_protocol::log::read_dataset(std::slice::from_ref(path))?;
        files += dataset.files.len();
        let (mut ours, others): (Vec<_>, Vec<_>) = dataset.batches.into_iter().partition(|b| b.spec_digest == digest);
        if let Some(limit) = limit {
            let mut kept = 0u64;
            ours.retain(|b| {
                kept += u64::from(b.count);
                kept <= *limit
            });
        }
        other_specs += others.len();
        if ours.is_empty() {
            bail!(
                "none of the {} batches in {} is of {} / {} (spec {digest}); record with that robot and task",
                others.len(),
                path.display(),
                spec.robot,
                spec.task
            );
        }
        parts.push((ours, *weight));
    }
    let device = stage.device.unwrap_or(config.learner.device).resolve()?;
    let mut mbpo_config = config.learner.mbpo.clone();
    // D holds every copy: no recording evicts another's.
    let copies: usize =
        parts.iter().map(|(batches, w)| *w as usize * batches.iter().map(|b| b.count as usize).sum::<usize>()).sum();
    mbpo_config.replay_capacity = mbpo_config.replay_capacity.max(copies);
    let mut mbpo = Mbpo::new(mbpo_config, &spec, device)?;
    let mut held = ReplayBuffer::new(config.learner.mbpo.replay_capacity);
    let (mut train_n, mut held_n) = (0, 0);
    for (ours, weight) in &parts {
        // The later batches of each recording, by recording order, are held out.
        let held_from = ours.len() - ((ours.len() as f64 * stage.holdout).round() as usize).min(ours.len() - 1);
        for (i, batch) in ours.iter().enumerate() {
            if !batch.all_finite() || batch.check_against(&spec).is_err() {
                continue;
            }
            if i >= held_from {
                held_n += held.add_batch(batch, spec.obs_dim(), spec.act_dim(), spec.priv_dim())?;
                continue;
            }
            train_n += mbpo.add_transitions(batch)?;
            // Further copies as actors of their own, so that each is a whole trajectory.
            for copy in 1..*weight {
                let mut again = batch.clone();
                again.actor_id = format!("{}#{copy}", batch.actor_id);
                mbpo.add_transitions(&again)?;
            }
        }
    }
    let window = config.learner.mbpo.world_model.window_len();
    eprintln!(
        "{}: {} / {}: {train_n} training and {held_n} held-out transitions from {files} files ({other_specs} batches of other specs skipped); window {window}; device {}",
        stage.name,
        spec.robot,
        spec.task,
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
            let windows = held.sample_windows(stage.report_windows, window, &mut rng)?;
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
    while step < stage.steps && started.elapsed().as_secs_f64() < stage.budget_s {
        let stats = mbpo.train_world_model()?.context("the world model could not train on this data")?;
        step += 1;
        if step % stage.report_every.max(1) == 0 || step == stage.steps {
            last = report(&mbpo, step, stats.relative_error)?;
        }
    }
    let summary = serde_json::json!({
        "training_transitions": train_n,
        "heldout_transitions": held_n,
        "steps": step,
        "wall_s": started.elapsed().as_secs_f64(),
        "first": first,
        "last": last,
    });
    Ok(TrainedModel { mbpo, spec, summary })
}
