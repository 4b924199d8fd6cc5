//! `rwm play`: a saved policy in the true simulator, scored by the task's own evaluation
//! (`rwm_learner::policy_eval`, the function the learner and `rwm train-model-free`
//! report), on episodes drawn from a seed of the user's choosing. With `--record`, every
//! step goes to MCAP as a recorder would write it, so `rwm eval dataset` can say how the
//! robot moved (touch-downs per foot, falls, speed), and one episode goes to a scene file
//! that Foxglove shows as the robot moving (see [`crate::foxglove`]). With `--engine
//! mujoco` (or `both`) the same episodes run in MuJoCo (PyPI `mujoco`, the same URDF, gains,
//! effort limits and armature, the task's observation built from MuJoCo's state): the
//! sim-to-sim check a policy gets before hardware.
use std::path::{Path, PathBuf};

use anyhow::Context;
use rwm_actors::{Engine, MujocoSetup};
use rwm_learner::policy_eval::{evaluate_policy_watched, PolicyEvalConfig, PolicyEvaluation, WatchOptions};
use rwm_nets::policy::{ActorCritic, PolicyConfig};

use crate::shell::RobotArgs;

/// `rwm play` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct PlayArgs {
    #[command(flatten)]
    pub(crate) robot: RobotArgs,
    /// The policy: a PPO checkpoint folder (`policy.json`, `policy.safetensors`), as
    /// `rwm train-model-free --save` writes it, a learner checkpoint `ckpt-*` (its
    /// `policy/` folder is used), a run folder (its best evaluated policy,
    /// `checkpoints/best_policy`), or an `rwm export` folder.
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
    /// The physics engine: `rapier` (what rwm trains in), `mujoco` (PyPI `mujoco`,
    /// installed into rwm's cache on first use) or `both`, one after the other on the same
    /// episodes.
    #[arg(long, value_enum, default_value_t = EngineChoice::Rapier)]
    pub(crate) engine: EngineChoice,
    /// MuJoCo's physics rate (Hz); each control step integrates the task's control period.
    #[arg(long, default_value_t = MujocoSetup::default().physics_hz)]
    pub(crate) mujoco_hz: f64,
    /// A shifted robot, the stand-in for a real one: `nominal`, `real` (friction 0.7x, 3 kg
    /// on the base, motor gains and effort 0.85x, 1 control step of delay), or
    /// `friction=F,mass=KG,gain=G,effort=E,latency=STEPS`.
    #[arg(long, default_value = "nominal")]
    pub(crate) shift: rwm_actors::RobotShift,
}

/// `rwm play --engine`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum EngineChoice {
    /// rapier, the simulator rwm trains and evaluates in.
    Rapier,
    /// MuJoCo on the same robot file, gains and task.
    Mujoco,
    /// Both, on the same episodes: rapier's evaluation, then MuJoCo's.
    Both,
}

/// The actor-critic in a policy folder: policy.json (the architecture, or `rwm export`'s
/// manifest holding it) and policy.safetensors.
fn load_policy(folder: &Path) -> anyhow::Result<(tch::nn::VarStore, ActorCritic, PolicyConfig)> {
    let path = folder.join("policy.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let architecture = match json.get("format").and_then(|f| f.as_str()) {
        Some("rwm-policy-1") => json["architecture"].to_string(),
        Some(other) => anyhow::bail!(
            "{} is of format {other:?}; this rwm reads rwm-policy-1: export the policy again with this rwm",
            path.display()
        ),
        None => text,
    };
    let config = PolicyConfig::from_json(&architecture).with_context(|| format!("reading {}", path.display()))?;
    let mut vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let policy = ActorCritic::new(&vs.root(), &config);
    let weights = folder.join("policy.safetensors");
    let tensors = std::fs::read(&weights).with_context(|| format!("reading {}", weights.display()))?;
    rwm_nets::weights::load_safetensors(&mut vs, &tensors).with_context(|| format!("loading {}", weights.display()))?;
    Ok((vs, policy, config))
}

/// The engines `choice` names, each with its name for the output.
fn engines(choice: EngineChoice, mujoco_hz: f64) -> anyhow::Result<Vec<(&'static str, Engine)>> {
    anyhow::ensure!(
        mujoco_hz.is_finite() && mujoco_hz > 0.0,
        "--mujoco-hz {mujoco_hz} must be a positive rate (Hz), such as 200"
    );
    let mujoco = || -> anyhow::Result<Engine> {
        let setup = MujocoSetup::installed("rwm play")?;
        Ok(Engine::Mujoco(MujocoSetup { physics_hz: mujoco_hz, ..setup }))
    };
    Ok(match choice {
        EngineChoice::Rapier => vec![("rapier", Engine::Rapier)],
        EngineChoice::Mujoco => vec![("mujoco", mujoco()?)],
        EngineChoice::Both => vec![("rapier", Engine::Rapier), ("mujoco", mujoco()?)],
    })
}

/// Plays the policy and prints its evaluation as one JSON line.
pub(crate) fn run(args: PlayArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.episodes >= 1, "--episodes {} must be at least 1", args.episodes);
    tch::set_num_threads(1);
    let folder = super::export::policy_folder(&args.policy)?;
    let (_vs, policy, config) = load_policy(&folder)?;
    let binding = args.robot.load_binding()?;
    let (robot, task) = (args.robot.robot.as_str(), args.robot.task.as_deref());
    {
        let probe = rwm_actors::robot_with_binding(robot, task, binding.as_ref(), 1, args.seed)
            .with_context(|| format!("building robot {robot:?}"))?;
        super::export::check_widths(&config, &rwm_actors::spec_of(&probe, "play"), &folder)?;
    }
    anyhow::ensure!(
        args.record.is_none() || args.engine != EngineChoice::Both,
        "--record draws one engine's episodes: give --engine rapier or --engine mujoco with it"
    );
    let engines = engines(args.engine, args.mujoco_hz)?;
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
    let command: Option<Vec<f32>> = args.command.as_ref().map(|c| c.iter().map(|&v| v as f32).collect());
    let mut evaluations: Vec<(&str, PolicyEvaluation)> = Vec::new();
    for (name, engine) in engines {
        let options = WatchOptions { command: command.clone(), seconds: args.seconds, engine, shift: args.shift };
        let evaluation =
            evaluate_policy_watched(robot, task, binding.as_ref(), &policy, &cfg, &options, &mut |env, rows| {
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
            .with_context(|| format!("playing the policy in {name}"))?;
        eprintln!("rwm play ({name}, {} robot): {}", args.shift, evaluation.describe());
        evaluations.push((name, evaluation));
    }
    if let Some(e) = record_error {
        return Err(e.context("recording the episodes"));
    }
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
    // The first engine's evaluation is `evaluation`; with `both`, MuJoCo's is `mujoco`.
    let mut summary = serde_json::json!({
        "policy": folder.display().to_string(),
        "seed": args.seed,
        "command": args.command,
        "engine": evaluations.first().map(|(n, _)| *n),
    });
    for (i, (name, evaluation)) in evaluations.iter().enumerate() {
        let key = if i == 0 { "evaluation" } else { name };
        summary[key] = serde_json::to_value(evaluation)?;
    }
    if args.engine != EngineChoice::Rapier {
        summary["mujoco_hz"] = serde_json::json!(args.mujoco_hz);
    }
    println!("{summary}");
    Ok(())
}
