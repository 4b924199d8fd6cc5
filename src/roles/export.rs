//! `rwm export`: a trained policy as a folder that a robot's computer runs without rwm.
//!
//! The folder holds `policy.safetensors` (the tensors as the learner publishes them),
//! `policy.json` (the architecture, the robot's policy-observation and action layouts, the
//! spec digest, the forward pass in words, and a self-test: observations with the actions
//! rwm's libtorch runner gives for them), `policy.py`, a numpy-only forward pass (the
//! Python client's `rwm_client/policy.py`), and `policy.onnx`, the same forward pass as an
//! ONNX graph ([`crate::onnx`]) for onnxruntime or any other ONNX runtime on the robot.
//! `python policy.py FOLDER` checks the numpy forward pass against the self-test and times
//! one step; the forward pass is also described in protocol/PROTOCOL.md, for a port to C++
//! or anything else.
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use rand::{Rng, SeedableRng};
use rwm_nets::policy::{PolicyConfig, PolicyRunner};
use rwm_protocol::VectorLayout;

use crate::onnx::{policy_onnx, FloatTensor, ModelInfo, OPSET};

/// The numpy forward pass written into every exported folder.
const POLICY_PY: &str = include_str!("../../protocol/python/rwm_client/policy.py");
/// Observations in the self-test.
const SELF_TEST_ROWS: usize = 64;
/// Largest difference between rwm's and the exported forward pass the self-test accepts.
const SELF_TEST_TOLERANCE: f64 = 1e-4;

/// `rwm export` flags.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ExportArgs {
    /// The policy: a policy folder (policy.json + policy.safetensors, e.g.
    /// RUN/checkpoints/best_policy or `rwm train-model-free --save`), a learner checkpoint
    /// (its policy/), or a run folder (its checkpoints/best_policy)
    #[arg(long)]
    pub(crate) policy: PathBuf,
    /// Robot the policy was trained for: a built-in name (pendulum, cartpole, anymal, g1,
    /// arm7) or a .urdf path; it gives the input and output layouts (default: the run's
    /// cluster.toml when --policy lies inside a run folder)
    #[arg(long)]
    pub(crate) robot: Option<String>,
    /// Task (default: the robot's own task, or the run's)
    #[arg(long)]
    pub(crate) task: Option<String>,
    /// Folder to write (created; files in it are replaced)
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Seed of the self-test's observations
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
}

/// Runs `rwm export`.
pub(crate) fn run(args: ExportArgs) -> anyhow::Result<()> {
    let dir = policy_folder(&args.policy)?;
    let config_json = std::fs::read_to_string(dir.join("policy.json"))
        .with_context(|| format!("reading {}", dir.join("policy.json").display()))?;
    let tensors = std::fs::read(dir.join("policy.safetensors"))
        .with_context(|| format!("reading {}", dir.join("policy.safetensors").display()))?;
    let config = PolicyConfig::from_json(&config_json)?;
    let runner =
        PolicyRunner::new(&config_json, &tensors, true).with_context(|| format!("loading {}", dir.display()))?;

    let (robot_name, task) = robot_of(&args, &dir)?;
    let robot = rwm_actors::robot_by_name(&robot_name, task.as_deref(), 1, 0)
        .with_context(|| format!("building robot {robot_name:?} for its layouts"))?;
    let spec = rwm_actors::spec_of(&robot, "export");
    check_widths(&config, &spec, &dir)?;

    let named: std::collections::BTreeMap<String, FloatTensor> = rwm_nets::weights::safetensors_to_tensors(&tensors)?
        .into_iter()
        .map(|(n, t)| {
            let dims = t.size().iter().map(|&d| d as usize).collect();
            let data = Vec::<f32>::try_from(t.to_kind(tch::Kind::Float).reshape([-1]))?;
            Ok((n, FloatTensor { dims, data }))
        })
        .collect::<anyhow::Result<_>>()?;

    // Self-test observations around the normalizer's statistics (1 and 3 std), and two far
    // outside them, where the clip of the normalized input matters.
    let stat = |name: &str| {
        named.get(name).map(|t| t.data.as_slice()).with_context(|| format!("{} has no {name}", dir.display()))
    };
    let (mean, var) = (stat("obs_norm.mean")?, stat("obs_norm.var")?);
    let mut rng = rand::rngs::StdRng::seed_from_u64(args.seed);
    let mut obs = Vec::with_capacity(SELF_TEST_ROWS * config.obs_dim);
    for row in 0..SELF_TEST_ROWS {
        let scale = match row {
            0 => 20.0,
            1 => -20.0,
            r if r % 2 == 0 => 1.0,
            _ => 3.0,
        };
        for (m, v) in mean.iter().zip(var) {
            let z: f32 = if row < 2 { 1.0 } else { rng.sample(rand_distr::StandardNormal) };
            obs.push(m + scale * z * v.max(1e-8).sqrt());
        }
    }
    let actions = runner.act(&obs, SELF_TEST_ROWS)?;

    // The libtorch runner's time for one robot, to set beside the numpy figure.
    let one = &obs[..config.obs_dim];
    let n = 2000;
    let _ = runner.act(one, 1)?;
    let t = Instant::now();
    for _ in 0..n {
        let _ = runner.act(one, 1)?;
    }
    let libtorch_step_ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;

    let spec_digest = rwm_protocol::spec::spec_digest(&spec);
    let info = ModelInfo {
        metadata: vec![
            ("format".into(), "rwm-policy-1".into()),
            ("robot".into(), spec.robot.clone()),
            ("task".into(), spec.task.clone()),
            ("spec_digest".into(), spec_digest.clone()),
        ],
    };
    let onnx = policy_onnx(&config, &named, &info).with_context(|| format!("writing {} as ONNX", dir.display()))?;

    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let manifest = serde_json::json!({
        "format": "rwm-policy-1",
        "architecture": serde_json::from_str::<serde_json::Value>(&config_json)?,
        "robot": spec.robot,
        "task": spec.task,
        "urdf_digest": spec.urdf_digest,
        "spec_digest": spec_digest,
        "dt": spec.dt,
        "policy_observation": layout_json(spec.policy_observation.as_ref()),
        "action": layout_json(spec.action.as_ref()),
        "action_clip": [-1.0, 1.0],
        "normalized_observation_clip": 10.0,
        "forward": "x = clip((o - obs_norm.mean) / sqrt(obs_norm.var + 1e-8), -10, 10); for each hidden layer i: x = act(actor.layer<i>.weight @ x + actor.layer<i>.bias); mu = last layer without act; the robot executes clip(mu, -1, 1) (or mu + exp(log_std) * N(0, I) to explore)",
        "onnx": {"file": "policy.onnx", "input": "obs", "outputs": {"mu": "the mean action, unclipped", "action": "clip(mu, -1, 1)"}, "opset": OPSET},
        "source": dir.display().to_string(),
        "self_test": self_test_json(&obs, config.obs_dim, &actions, config.act_dim),
    });
    std::fs::write(args.out.join("policy.json"), serde_json::to_string_pretty(&manifest)?)?;
    std::fs::write(args.out.join("policy.safetensors"), &tensors)?;
    std::fs::write(args.out.join("policy.py"), POLICY_PY)?;
    std::fs::write(args.out.join("policy.onnx"), onnx)?;
    println!(
        "{}",
        serde_json::json!({
            "exported": args.out.display().to_string(),
            "robot": spec.robot,
            "task": spec.task,
            "obs_dim": config.obs_dim,
            "act_dim": config.act_dim,
            "libtorch_step_ms": libtorch_step_ms,
            "check": format!("python3 {}/policy.py {}", args.out.display(), args.out.display()),
        })
    );
    Ok(())
}

/// Refuses a robot whose policy observation or action is not as wide as the policy's.
pub(crate) fn check_widths(config: &PolicyConfig, spec: &rwm_protocol::RobotSpec, dir: &Path) -> anyhow::Result<()> {
    let (obs, act) = (spec.policy_obs_dim(), spec.act_dim());
    if (obs, act) != (config.obs_dim, config.act_dim) {
        bail!(
            "the policy in {} takes {} inputs and gives {} actions, but {} / {} has {obs} and {act}: pass the --robot and --task it was trained for",
            dir.display(),
            config.obs_dim,
            config.act_dim,
            spec.robot,
            spec.task
        );
    }
    Ok(())
}

/// The folder holding policy.json + policy.safetensors for a policy, checkpoint or run folder.
pub(crate) fn policy_folder(path: &Path) -> anyhow::Result<PathBuf> {
    for candidate in [path.to_path_buf(), path.join("policy"), path.join("checkpoints").join("best_policy")] {
        if candidate.join("policy.json").is_file() && candidate.join("policy.safetensors").is_file() {
            return Ok(candidate);
        }
    }
    bail!(
        "{} holds no policy: pass a folder with policy.json and policy.safetensors (RUN/checkpoints/best_policy, a checkpoint, or `rwm train-model-free --save`'s folder)",
        path.display()
    )
}

/// The robot and task from the flags, or from the cluster.toml of the run the policy lies in.
fn robot_of(args: &ExportArgs, dir: &Path) -> anyhow::Result<(String, Option<String>)> {
    if let Some(robot) = &args.robot {
        return Ok((robot.clone(), args.task.clone()));
    }
    for up in dir.ancestors().take(4) {
        let toml = up.join("cluster.toml");
        if toml.is_file() {
            let c = crate::config::ClusterConfig::load(&toml)?;
            return Ok((c.robot.name.clone(), args.task.clone().or(c.robot.task().map(str::to_owned))));
        }
    }
    bail!(
        "{} is not inside a run folder with a cluster.toml: pass --robot (and --task) the policy was trained for",
        dir.display()
    )
}

/// The rows `policy.py` checks its numpy forward pass on: observations and the actions
/// libtorch gave for them, one row per robot.
fn self_test_json(obs: &[f32], obs_dim: usize, actions: &[f32], act_dim: usize) -> serde_json::Value {
    let rows = |v: &[f32], w: usize| -> Vec<Vec<f32>> { v.chunks(w).map(<[f32]>::to_vec).collect() };
    serde_json::json!({
        "observations": rows(obs, obs_dim),
        "actions": rows(actions, act_dim),
        "tolerance": SELF_TEST_TOLERANCE,
    })
}

fn layout_json(layout: Option<&VectorLayout>) -> serde_json::Value {
    let fields = layout.map(|l| l.fields.as_slice()).unwrap_or_default();
    serde_json::Value::Array(
        fields
            .iter()
            .map(|f| serde_json::json!({"name": f.name, "offset": f.offset, "size": f.size, "unit": f.unit}))
            .collect(),
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// `policy.json` as written reads back with every float of its self-test bit for bit.
    #[test]
    fn self_test_rows_read_back_bit_for_bit() {
        let obs = [2.2855587f32, f32::MAX, f32::MIN, f32::MIN_POSITIVE, 1e-45, -0.0];
        let actions = [0.1f32, 16777216.0, -1.1754942e-38];
        let text = serde_json::to_string_pretty(&self_test_json(&obs, 3, &actions, 1)).unwrap();
        let back: serde_json::Value = serde_json::from_str(&text).unwrap();
        let floats = |key: &str| -> Vec<u32> {
            let rows: Vec<Vec<f32>> = serde_json::from_value(back[key].clone()).unwrap();
            rows.concat().into_iter().map(f32::to_bits).collect()
        };
        assert_eq!(floats("observations"), obs.map(f32::to_bits));
        assert_eq!(floats("actions"), actions.map(f32::to_bits));
    }
}
