//! `rwm play`: a saved policy in the true simulator, scored by the task's own evaluation
//! (`rwm_learner::policy_eval`, the function the learner and `rwm train-model-free`
//! report), on episodes drawn from a seed of the user's choosing. With `--record`, every
//! step goes to MCAP as a recorder would write it, so `rwm eval dataset` can say how the
//! robot moved (touch-downs per foot, falls, speed), and one episode goes to a scene file
//! that Foxglove shows as the robot moving (see [`crate::foxglove`]).
use std::path::{Path, PathBuf};

use anyhow::Context;
use rwm_learner::policy_eval::{evaluate_policy_watched, PolicyEvalConfig, WatchOptions};
use rwm_learner::ppo::Ppo;

use crate::shell::RobotArgs;

/// `rwm play` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct PlayArgs {
    #[command(flatten)]
    pub(crate) robot: RobotArgs,
    /// The policy: a PPO checkpoint folder (`policy.json`, `policy.safetensors`,
    /// `ppo.json`), as `rwm train-model-free --save` writes it, a learner checkpoint
    /// `ckpt-*` (its `policy/` folder is used), or a run folder (its best evaluated policy,
    /// `checkpoints/best_policy`).
    #[arg(long)]
    pub(crate) policy: PathBuf,
    /// Episodes, each the task's evaluation episode, all at once.
    #[arg(long, default_value_t = 32)]
    pub(crate) episodes: usize,
    /// Seed of the evaluation episodes (their starts, commands and randomization).
    #[arg(long, default_value_t = PolicyEvalConfig::default().seed)]
    pub(crate) seed: u64,
    /// Episodes of this many seconds instead of the task's evaluation episode (at most the
    /// task's episode length).
    #[arg(long)]
    pub(crate) seconds: Option<f64>,
    /// One command for every episode instead of the task's random ones, comma-separated in
    /// the task's command order: `vx,vy,wz` (m/s, m/s, rad/s) for the velocity tasks.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub(crate) command: Option<Vec<f64>>,
    /// Also write every step of every episode to MCAP files in this folder (`DIR/mcap`),
    /// and episode `--scene-env` as a scene for Foxglove (`DIR/scene.mcap`; open it with
    /// the layout `docs/foxglove-layout.json`).
    #[arg(long)]
    pub(crate) record: Option<PathBuf>,
    /// The episode `--record` draws in `scene.mcap` (0 to `--episodes` - 1).
    #[arg(long, default_value_t = 0)]
    pub(crate) scene_env: usize,
}

/// The PPO checkpoint folder `path` names: the folder `rwm export` would take, with the
/// PPO settings `Ppo::load` needs beside the policy.
fn policy_folder(path: &Path) -> anyhow::Result<PathBuf> {
    let folder = super::export::policy_folder(path)?;
    anyhow::ensure!(
        folder.join("ppo.json").is_file(),
        "{} holds a policy but no ppo.json (an `rwm export` folder?): pass a folder written by `rwm train-model-free --save`, a learner checkpoint ckpt-* or a run folder runs/<t>",
        folder.display()
    );
    Ok(folder)
}

/// Plays the policy and prints its evaluation as one JSON line.
pub(crate) fn run(args: PlayArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.episodes >= 1, "--episodes {} must be at least 1", args.episodes);
    tch::set_num_threads(1);
    let folder = policy_folder(&args.policy)?;
    let ppo = Ppo::load(&folder, tch::Device::Cpu).with_context(|| format!("loading {}", folder.display()))?;
    let binding = args.robot.load_binding()?;
    let (robot, task) = (args.robot.robot.as_str(), args.robot.task.as_deref());
    let cfg = PolicyEvalConfig { episodes: args.episodes, seed: args.seed };
    anyhow::ensure!(
        args.scene_env < args.episodes,
        "--scene-env {} names no episode: there are {} (--episodes), numbered from 0",
        args.scene_env,
        args.episodes
    );
    let (mut recording, mut scene) = match &args.record {
        Some(dir) => {
            let probe = rwm_actors::robot_with_binding(robot, task, binding.as_ref(), args.episodes, args.seed)
                .with_context(|| format!("building robot {robot:?}"))?;
            let id = format!("play-{}", args.seed);
            let recording = super::recording::Recording::new(dir, &probe, args.episodes, "play", id)?;
            let scene = crate::foxglove::SceneRecorder::create(&dir.join("scene.mcap"), &probe, args.scene_env)?;
            (Some(recording), Some(scene))
        }
        None => (None, None),
    };
    let mut record_error: Option<anyhow::Error> = None;
    let command = args.command.as_ref().map(|c| c.iter().map(|&v| v as f32).collect());
    let options = WatchOptions { command, seconds: args.seconds };
    let evaluation =
        evaluate_policy_watched(robot, task, binding.as_ref(), ppo.policy(), &cfg, &options, &mut |env, rows| {
            if let Some(rec) = recording.as_mut() {
                rec.push(rows);
                if let Err(e) = rec.flush_iteration() {
                    record_error.get_or_insert(e);
                }
            }
            if let Some(s) = scene.as_mut() {
                if let Err(e) = s.record(env, rows) {
                    record_error.get_or_insert(e);
                }
            }
        })
        .context("playing the policy in the true simulator")?;
    if let Some(e) = record_error {
        return Err(e.context("recording the episodes"));
    }
    eprintln!("rwm play: {}", evaluation.describe());
    if let (Some(rec), Some(dir)) = (recording, &args.record) {
        let (files, transitions) = rec.finish()?;
        eprintln!("rwm play: {transitions} transitions in {files} MCAP file(s) under {}", dir.join("mcap").display());
    }
    if let Some(s) = scene {
        let (path, messages) = s.finish()?;
        eprintln!(
            "rwm play: episode {} drawn in {} ({messages} messages; Foxglove layout docs/foxglove-layout.json)",
            args.scene_env,
            path.display()
        );
    }
    let summary = serde_json::json!({
        "policy": folder.display().to_string(),
        "seed": args.seed,
        "command": args.command,
        "evaluation": evaluation,
    });
    println!("{summary}");
    Ok(())
}
