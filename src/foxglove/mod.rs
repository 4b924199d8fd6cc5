//! A play recording Foxglove shows as the robot moving: one MCAP file of one environment,
//! its links' poses (`/tf`), collision shapes (`/robot`), commanded and measured base
//! velocity as arrows (`/velocity/arrows`) and as numbers (`/velocity`), and the reward
//! terms, observation, action and command of every step as plain JSON for Foxglove's plot
//! panel. `docs/foxglove-layout.json` opens it with those panels.
//!
//! Messages are JSON (see [`messages`]); the step at row `t` is stamped at the start of the
//! recording plus `(t + 1) dt`, the simulated time of its next observation.
mod messages;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rwm_actors::sim::LinkPose;
use rwm_actors::{RewardState, Robot, StepBatch, VecEnv};
use serde_json::{json, Value};

/// Topics of a play recording.
pub(crate) const TF_TOPIC: &str = "/tf";
pub(crate) const ROBOT_TOPIC: &str = "/robot";
pub(crate) const ARROWS_TOPIC: &str = "/velocity/arrows";
pub(crate) const VELOCITY_TOPIC: &str = "/velocity";
pub(crate) const REWARD_TOPIC: &str = "/reward";
pub(crate) const OBSERVATION_TOPIC: &str = "/observation";
pub(crate) const ACTION_TOPIC: &str = "/action";
pub(crate) const COMMAND_TOPIC: &str = "/command";

/// The robot's shapes are sent again this often (s), so that a viewer that seeks into the
/// middle of the file draws the robot within that time.
const SHAPES_EVERY_S: f64 = 1.0;
/// The velocity arrows start this far above the base (m), clear of the robot's body.
const ARROW_HEIGHT: f32 = 0.35;

/// Writes the scene of environment `watched` of a simulator, step by step.
pub(crate) struct SceneRecorder {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    channels: BTreeMap<&'static str, u16>,
    watched: usize,
    start_ns: u64,
    dt_ns: u64,
    steps: u64,
    link_names: Vec<String>,
    poses: Vec<LinkPose>,
    /// The reward terms of the watched environment, recomputed from its rows with a reward
    /// state of our own (the task's reward is a function of the rows and that state).
    reward_state: RewardState,
    episode: Option<u64>,
    messages: u64,
}

impl SceneRecorder {
    /// A recorder writing `path`, watching environment `watched` of `env`.
    pub(crate) fn create(path: &Path, env: &VecEnv, watched: usize) -> anyhow::Result<Self> {
        anyhow::ensure!(
            watched < env.info().num_envs,
            "environment {watched} does not exist: there are {} (0..{})",
            env.info().num_envs,
            env.info().num_envs
        );
        let out = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("rwm ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, out))
            .with_context(|| format!("cannot start MCAP file {}", path.display()))?;
        let mut channels = BTreeMap::new();
        for (topic, schema_name) in [
            (TF_TOPIC, messages::FRAME_TRANSFORMS),
            (ROBOT_TOPIC, messages::SCENE_UPDATE),
            (ARROWS_TOPIC, messages::SCENE_UPDATE),
            (VELOCITY_TOPIC, "rwm.play.BaseVelocity"),
            (REWARD_TOPIC, "rwm.play.RewardTerms"),
            (OBSERVATION_TOPIC, "rwm.play.Observation"),
            (ACTION_TOPIC, "rwm.play.Action"),
            (COMMAND_TOPIC, "rwm.play.Command"),
        ] {
            let schema = writer.add_schema(schema_name, "jsonschema", messages::json_schema(schema_name).as_bytes())?;
            channels.insert(topic, writer.add_channel(schema, topic, "json", &BTreeMap::new())?);
        }
        Ok(Self {
            writer,
            path: path.to_path_buf(),
            channels,
            watched,
            start_ns: rwm_protocol::metrics::unix_ms() * 1_000_000,
            dt_ns: (env.info().dt * 1e9).round() as u64,
            steps: 0,
            link_names: env.link_names().to_vec(),
            poses: Vec::new(),
            reward_state: env.task().new_reward_state(),
            episode: None,
            messages: 0,
        })
    }

    fn write(&mut self, topic: &'static str, ns: u64, message: &Value) -> anyhow::Result<()> {
        let channel_id = self.channels[topic];
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.steps as u32, log_time: ns, publish_time: ns };
        self.writer
            .write_to_known_channel(&header, message.to_string().as_bytes())
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.messages += 1;
        Ok(())
    }

    /// Records the step `rows` that `env` has just taken.
    pub(crate) fn record(&mut self, env: &VecEnv, rows: &StepBatch) -> anyhow::Result<()> {
        self.steps += 1;
        let ns = self.start_ns + self.steps * self.dt_ns;
        env.link_poses(self.watched, &mut self.poses);
        let tf = messages::frame_transforms(ns, &self.link_names, &self.poses);
        self.write(TF_TOPIC, ns, &tf)?;
        let every = ((SHAPES_EVERY_S * 1e9) / self.dt_ns.max(1) as f64).round().max(1.0) as u64;
        if self.steps % every == 1 || every == 1 {
            let scene = messages::robot_scene(ns, &self.link_names, &env.link_shapes());
            self.write(ROBOT_TOPIC, ns, &scene)?;
        }
        let Some(row) = (0..rows.len()).find(|&i| rows.env[i] as usize == self.watched) else {
            return Ok(());
        };
        let Some(t) = rows.get(row) else { return Ok(()) };
        let layouts = &env.info().layouts;
        let task = env.task();
        let episode = rows.episode[row];
        if self.episode != Some(episode) {
            self.episode = Some(episode);
            self.reward_state = task.new_reward_state();
        }
        let out = task.reward(&mut self.reward_state, t.obs, t.action, t.next_obs, t.next_privileged, t.command);
        let mut terms = serde_json::Map::new();
        terms.insert("total".into(), json!(t.reward));
        for (term, value) in task.reward_terms().iter().zip(out.terms) {
            terms.insert(term.name.to_owned(), json!(value));
        }
        self.write(REWARD_TOPIC, ns, &Value::Object(terms))?;
        self.write(OBSERVATION_TOPIC, ns, &named(&layouts.observation, t.next_obs))?;
        self.write(ACTION_TOPIC, ns, &named(&layouts.action, t.action))?;
        self.write(COMMAND_TOPIC, ns, &named(&layouts.command, t.command))?;
        if let (Some(base), Some(cmd)) = (env.base_state(self.watched), planar_command(&layouts.command, t.command)) {
            let [x, y, z, w] = base.rotation;
            let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
            let (s, c) = yaw.sin_cos();
            let v = base.linear_velocity;
            // The command is in the base's heading frame; the arrows are drawn in the world.
            let commanded_world = [c * cmd[0] - s * cmd[1], s * cmd[0] + c * cmd[1], 0.0];
            let from = [base.position[0], base.position[1], base.position[2] + ARROW_HEIGHT];
            self.write(ARROWS_TOPIC, ns, &messages::velocity_arrows(ns, from, commanded_world, v))?;
            let measured = [c * v[0] + s * v[1], -s * v[0] + c * v[1], base.angular_velocity[2]];
            let velocity = json!({
                "commanded": { "vx": cmd[0], "vy": cmd[1], "wz": cmd[2] },
                "measured": { "vx": measured[0], "vy": measured[1], "wz": measured[2] },
            });
            self.write(VELOCITY_TOPIC, ns, &velocity)?;
        }
        Ok(())
    }

    /// Closes the file; returns its path and the number of messages in it.
    pub(crate) fn finish(mut self) -> anyhow::Result<(PathBuf, u64)> {
        self.writer.finish().with_context(|| format!("finishing {}", self.path.display()))?;
        Ok((self.path, self.messages))
    }
}

/// The fields of `values` by name: a one-element field as a number, a longer one as an array.
fn named(layout: &rwm_actors::task::Layout, values: &[f32]) -> Value {
    let mut m = serde_json::Map::new();
    for (name, range) in layout.named() {
        let v = &values[range.start.min(values.len())..range.end.min(values.len())];
        m.insert(name.to_owned(), if v.len() == 1 { json!(v[0]) } else { json!(v) });
    }
    Value::Object(m)
}

/// (vx, vy, yaw rate) of a velocity-tracking command, `None` for any other task.
fn planar_command(layout: &rwm_actors::task::Layout, command: &[f32]) -> Option<[f32; 3]> {
    let find = |field: &str| layout.named().find(|(name, _)| *name == field).map(|(_, r)| r);
    let (xy, wz) = (find("command_lin_vel_xy")?, find("command_ang_vel_z")?);
    Some([*command.get(xy.start)?, *command.get(xy.start + 1)?, *command.get(wz.start)?])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every message of `topic` in the MCAP file `bytes`, parsed.
    fn messages_of(bytes: &[u8], topic: &str) -> Vec<Value> {
        mcap::MessageStream::new(bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == topic)
            .map(|m| serde_json::from_slice(&m.data).unwrap())
            .collect()
    }

    #[test]
    fn the_transforms_of_a_step_are_the_simulators_link_poses() {
        let mut env = rwm_actors::robot_with_binding("anymal", None, None, 2, 7).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.mcap");
        let mut rec = SceneRecorder::create(&path, &env, 1).unwrap();
        let mut rows = StepBatch::new(&env.info().layouts);
        let actions = vec![0.3f32; 2 * env.info().layouts.action.dim];
        let mut expected = Vec::new();
        for _ in 0..3 {
            rows.clear();
            env.step(&actions, &mut rows).unwrap();
            rec.record(&env, &rows).unwrap();
            env.link_poses(1, &mut expected);
        }
        let base = env.base_state(1).unwrap();
        let (_, count) = rec.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let tf = messages_of(&bytes, TF_TOPIC);
        assert_eq!(tf.len(), 3);
        let last = tf[2]["transforms"].as_array().unwrap();
        assert_eq!(last.len(), env.link_names().len());
        for ((t, name), pose) in last.iter().zip(env.link_names()).zip(&expected) {
            assert_eq!(t["parent_frame_id"], "world");
            assert_eq!(t["child_frame_id"], name.as_str());
            for (k, v) in ["x", "y", "z"].iter().zip(pose.position) {
                assert_eq!(t["translation"][k].as_f64().unwrap() as f32, v, "{name} {k}");
            }
            for (k, v) in ["x", "y", "z", "w"].iter().zip(pose.rotation) {
                assert_eq!(t["rotation"][k].as_f64().unwrap() as f32, v, "{name} {k}");
            }
        }
        // The base link's transform is where the simulator says the base is.
        let b = &last[0]["translation"];
        let got = ["x", "y", "z"].map(|k| b[k].as_f64().unwrap() as f32);
        assert_eq!(got, base.position, "link 0 ({}) is the base", env.link_names()[0]);
        // Shapes once (3 steps < 1 s), every other topic once per step.
        assert_eq!(messages_of(&bytes, ROBOT_TOPIC).len(), 1);
        let reward = messages_of(&bytes, REWARD_TOPIC);
        assert_eq!(reward.len(), 3);
        let total = reward[2]["total"].as_f64().unwrap();
        let sum: f64 = env.task().reward_terms().iter().map(|t| reward[2][t.name].as_f64().unwrap()).sum();
        assert!((total - sum).abs() < 1e-4, "the terms sum to the reward: {sum} vs {total}");
        assert_eq!(messages_of(&bytes, VELOCITY_TOPIC).len(), 3);
        assert_eq!(count, 3 * 7 + 1);
    }

    #[test]
    fn a_missing_environment_is_refused() {
        let env = rwm_actors::robot_with_binding("pendulum", None, None, 1, 0).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let e = SceneRecorder::create(&dir.path().join("s.mcap"), &env, 3).err().unwrap();
        assert!(e.to_string().contains("environment 3 does not exist"), "{e}");
    }
}
