//! MuJoCo (PyPI `mujoco`) as a [`Physics`] engine: sim-to-sim before hardware, as
//! legged-robot users check a policy trained in one simulator in another.
//!
//! MuJoCo runs in one Python process per [`crate::VecEnv`] (`mujoco_server.py`, run with
//! `python3 -c`), holding one model and data per environment; each environment here is a
//! handle on it. A request is a binary frame and so is its answer, which carries the
//! environment's whole state, so reads cost nothing and a control step is one round trip.
//!
//! The robot is MuJoCo's own import of the same URDF text, driven like rapier's: a position
//! actuator per driven joint with the task's Kp, Kd, effort limit and armature, contacts
//! between the robot and a ground plane only, friction 0.5 until an episode sets its own
//! (rapier's default). MuJoCo integrates at its own rate ([`MujocoSetup::physics_hz`],
//! implicitfast), the same duration per control step as the task's physics.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};

use super::physics::Physics;
use super::world::{rotate, BaseState, LinkPose, LinkShape, SimConfig, WorldBinding};
use super::PdActuator;
use crate::error::ActorError;
use crate::urdf::RobotModel;

/// The Python side, embedded so that the binary needs no file beside it.
const SERVER: &str = include_str!("mujoco_server.py");

const OP_STATE: u32 = 1;
const OP_STEP: u32 = 2;
const OP_JOINT_STATE: u32 = 3;
const OP_BASE_STATE: u32 = 4;
const OP_PUSH: u32 = 5;
const OP_PLACE: u32 = 6;
const OP_FRICTION: u32 = 7;
const OP_ADDED_MASS: u32 = 8;
const OP_EFFORTS: u32 = 9;
const OP_ARMATURE: u32 = 10;

/// Friction of every contact until an episode sets its own: rapier's default, which the
/// rapier worlds start with.
const DEFAULT_FRICTION: f64 = 0.5;

/// Where MuJoCo is and how it integrates.
#[derive(Debug, Clone, PartialEq)]
pub struct MujocoSetup {
    /// The Python interpreter (default `python3`).
    pub python: PathBuf,
    /// A folder put on `PYTHONPATH`, holding the `mujoco` package (`None`: the
    /// interpreter's own packages).
    pub pythonpath: Option<PathBuf>,
    /// MuJoCo's physics rate (Hz; default 200, the paper's and Isaac Lab's simulation rate).
    pub physics_hz: f64,
}

impl Default for MujocoSetup {
    fn default() -> Self {
        Self { python: PathBuf::from("python3"), pythonpath: None, physics_hz: 200.0 }
    }
}

/// The MuJoCo release rwm installs and its figures were measured with.
pub const MUJOCO_VERSION: &str = "4.1.0";

impl MujocoSetup {
    /// `python3` with PyPI `mujoco` [`MUJOCO_VERSION`] from rwm's cache
    /// (`$RWM_CACHE`, else `$XDG_CACHE_HOME/rwm`, else `~/.cache/rwm`), installed there with
    /// pip on first use (a message on stderr says so); `who` names the command for it.
    pub fn installed(who: &str) -> Result<Self, ActorError> {
        let fail = |why: String| ActorError::Engine(why);
        let cache = std::env::var_os("RWM_CACHE").map(PathBuf::from).unwrap_or_else(|| {
            let base = std::env::var_os("XDG_CACHE_HOME")
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache"));
            base.join("rwm")
        });
        let site = cache.join(format!("mujoco-{MUJOCO_VERSION}"));
        if !site.join("mujoco").is_dir() {
            eprintln!("{who}: installing mujoco=={MUJOCO_VERSION} from PyPI into {} (once)", site.display());
            let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
            let partial = cache.join(format!("mujoco-{MUJOCO_VERSION}.partial-{}-{nanos}", std::process::id()));
            let _ = std::fs::remove_dir_all(&partial);
            let status = Command::new("python3")
                .args(["-m", "pip", "install", "--quiet", "--no-input", "--disable-pip-version-check", "--target"])
                .arg(&partial)
                .arg(format!("mujoco=={MUJOCO_VERSION}"))
                .status()
                .map_err(|e| fail(format!("running python3 -m pip ({e}): install python3 and python3-pip")))?;
            if !status.success() {
                let _ = std::fs::remove_dir_all(&partial);
                return Err(fail(format!("pip could not install mujoco=={MUJOCO_VERSION} into {}", partial.display())));
            }
            // Another process may have finished first: its copy is as good as this one.
            if std::fs::rename(&partial, &site).is_err() {
                let _ = std::fs::remove_dir_all(&partial);
                if !site.join("mujoco").is_dir() {
                    return Err(fail(format!("could not move {} to {}", partial.display(), site.display())));
                }
            }
        }
        Ok(Self { pythonpath: Some(site), ..Self::default() })
    }
}

/// The Python process and its pipes.
struct Server {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Server {
    /// Sends one request and reads its answer: the environment's state, or MuJoCo's error.
    fn request(&mut self, op: u32, env: u32, values: &[f64]) -> Result<Vec<f64>, String> {
        let mut frame = Vec::with_capacity(12 + 8 * values.len());
        let n = u32::try_from(values.len()).map_err(|_| "a request of more than 2^32 values".to_string())?;
        for word in [op, env, n] {
            frame.extend_from_slice(&word.to_le_bytes());
        }
        for v in values {
            frame.extend_from_slice(&v.to_le_bytes());
        }
        let lost = |e: std::io::Error| format!("the MuJoCo process stopped answering ({e})");
        self.stdin.write_all(&frame).and_then(|()| self.stdin.flush()).map_err(lost)?;
        let mut header = [0u8; 8];
        self.stdout.read_exact(&mut header).map_err(lost)?;
        let status = u32::from_le_bytes([header[0], header[1], header[2], header[3]]);
        let n = u32::from_le_bytes([header[4], header[5], header[6], header[7]]) as usize;
        if status != 0 {
            let mut text = vec![0u8; n];
            self.stdout.read_exact(&mut text).map_err(lost)?;
            return Err(format!("MuJoCo: {}", String::from_utf8_lossy(&text)));
        }
        let mut bytes = vec![0u8; 8 * n];
        self.stdout.read_exact(&mut bytes).map_err(lost)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
            .collect())
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        // Closing stdin ends the server's loop; kill covers a server stuck in MuJoCo.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Where each part of a state answer starts (see `mujoco_server.py`).
#[derive(Debug, Clone, Copy)]
struct StateLayout {
    joints: usize,
    floating: bool,
    contacts: usize,
    points: usize,
    links: usize,
}

impl StateLayout {
    fn base(&self) -> usize {
        2 * self.joints
    }
    fn contacts(&self) -> usize {
        self.base() + if self.floating { 13 } else { 0 }
    }
    fn points(&self) -> usize {
        self.contacts() + self.contacts
    }
    fn point_velocities(&self) -> usize {
        self.points() + 3 * self.points
    }
    fn links(&self) -> usize {
        self.point_velocities() + 3 * self.points
    }
    fn mass(&self) -> usize {
        self.links() + 7 * self.links
    }
    fn len(&self) -> usize {
        self.mass() + 1
    }
}

/// One environment in the MuJoCo process.
pub(crate) struct MujocoWorld {
    server: Arc<Mutex<Server>>,
    env: u32,
    layout: StateLayout,
    /// The last state answer. Shape: `[layout.len()]`.
    state: Vec<f64>,
    /// Position target of each actuator, in the order of the driven joints.
    targets: Vec<f64>,
    /// Actuator slot of each bound joint (`None`: passive).
    actuator_of_joint: Vec<Option<usize>>,
    /// Duration of one task physics step (s).
    physics_dt: f64,
    shapes: Arc<Vec<Vec<LinkShape>>>,
    failure: Option<String>,
}

/// A joint driven by the task, as the MuJoCo model needs it.
pub(crate) struct DrivenJoint {
    /// Index in the binding's joints.
    pub(crate) joint: usize,
    pub(crate) pd: PdActuator,
    pub(crate) armature: f32,
}

/// `num_envs` MuJoCo environments of `model`, bound as `binding` says, in one Python process.
pub(crate) fn mujoco_worlds(
    setup: &MujocoSetup,
    model: &RobotModel,
    binding: &WorldBinding<'_>,
    driven: &[DrivenJoint],
    config: &SimConfig,
    num_envs: usize,
) -> Result<Vec<MujocoWorld>, ActorError> {
    let engine = |why: String| ActorError::Engine(format!("MuJoCo on {}: {why}", model.origin));
    if !(setup.physics_hz.is_finite() && setup.physics_hz > 0.0) {
        return Err(engine(format!("a physics rate of {} Hz; give a positive rate such as 200", setup.physics_hz)));
    }
    let joints: Vec<serde_json::Value> = binding
        .joints
        .iter()
        .enumerate()
        .map(|(j, name)| {
            let drive = driven.iter().find(|d| d.joint == j);
            serde_json::json!({
                "name": name,
                "armature": drive.map_or(0.0, |d| d.armature),
                "actuator": drive.map(|d| serde_json::json!({"kp": d.pd.kp, "kd": d.pd.kd, "effort": d.pd.effort})),
            })
        })
        .collect();
    let robot = serde_json::json!({
        "urdf": model.urdf_text.as_ref(),
        "meshdir": model.mesh_dir,
        "physics_dt": 1.0 / setup.physics_hz,
        "envs": num_envs,
        "floating_base": binding.floating_base,
        "joints": joints,
        "points": binding.points.iter().map(|p| serde_json::json!({"link": p.link, "local": p.local})).collect::<Vec<_>>(),
        "contact_links": binding.contact_links,
        "links": model.body_links,
        "friction": DEFAULT_FRICTION,
    });
    let mut command = Command::new(&setup.python);
    command.arg("-u").arg("-c").arg(SERVER).stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::inherit());
    if let Some(path) = &setup.pythonpath {
        command.env("PYTHONPATH", path);
    }
    let mut child = command
        .spawn()
        .map_err(|e| engine(format!("cannot run {} ({e}); install Python 3", setup.python.display())))?;
    let (Some(mut stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
        return Err(engine("no pipes to the Python process".into()));
    };
    let mut stdout = BufReader::new(stdout);
    let mut line = serde_json::to_string(&robot).map_err(|e| engine(e.to_string()))?;
    line.push('\n');
    let mut hello = String::new();
    let answered =
        stdin.write_all(line.as_bytes()).and_then(|()| stdin.flush()).and_then(|()| stdout.read_line(&mut hello));
    let mut server = Server { child, stdin, stdout };
    if answered.is_err() || hello.is_empty() {
        let status = server.child.wait().ok();
        return Err(engine(format!(
            "the Python process ended before answering ({status:?}; is PyPI `mujoco` installed for {}? its error is above)",
            setup.python.display()
        )));
    }
    let hello: serde_json::Value =
        serde_json::from_str(&hello).map_err(|e| engine(format!("an answer that is not JSON ({e}): {hello:?}")))?;
    if let Some(error) = hello.get("error").and_then(|e| e.as_str()) {
        return Err(engine(format!("the model does not load: {error}")));
    }
    let shapes = Arc::new(link_shapes(&hello["shapes"]));
    let layout = StateLayout {
        joints: binding.joints.len(),
        floating: binding.floating_base.is_some(),
        contacts: binding.contact_links.len(),
        points: binding.points.len(),
        links: model.body_links.len(),
    };
    let mut actuator_of_joint = vec![None; binding.joints.len()];
    for (slot, d) in driven.iter().enumerate() {
        if let Some(entry) = actuator_of_joint.get_mut(d.joint) {
            *entry = Some(slot);
        }
    }
    let server = Arc::new(Mutex::new(server));
    let mut worlds = Vec::with_capacity(num_envs);
    for env in 0..num_envs {
        let mut world = MujocoWorld {
            server: Arc::clone(&server),
            env: u32::try_from(env).map_err(|_| engine(format!("{num_envs} environments")))?,
            layout,
            state: vec![0.0; layout.len()],
            targets: vec![0.0; driven.len()],
            actuator_of_joint: actuator_of_joint.clone(),
            physics_dt: f64::from(config.physics_dt),
            shapes: Arc::clone(&shapes),
            failure: None,
        };
        world.request(OP_STATE, &[]);
        if let Some(why) = world.failure.take() {
            return Err(engine(why));
        }
        worlds.push(world);
    }
    Ok(worlds)
}

/// Collision shapes from the server's description (MuJoCo's sizes: half lengths).
fn link_shapes(described: &serde_json::Value) -> Vec<Vec<LinkShape>> {
    let f = |v: &serde_json::Value, i: usize| v.get(i).and_then(serde_json::Value::as_f64).unwrap_or(0.0) as f32;
    let triple = |v: &serde_json::Value| [f(v, 0), f(v, 1), f(v, 2)];
    let empty = Vec::new();
    described
        .as_array()
        .unwrap_or(&empty)
        .iter()
        .map(|link| {
            let mut out = Vec::new();
            for geom in link.as_array().unwrap_or(&empty) {
                let pose = LinkPose {
                    position: triple(&geom["pos"]),
                    rotation: [f(&geom["quat"], 0), f(&geom["quat"], 1), f(&geom["quat"], 2), f(&geom["quat"], 3)],
                };
                let size = triple(&geom["size"]);
                match geom["type"].as_str().unwrap_or_default() {
                    "sphere" => out.push(LinkShape::Sphere { pose, radius: size[0] }),
                    "cylinder" => out.push(LinkShape::Cylinder { pose, radius: size[0], length: 2.0 * size[1] }),
                    "capsule" => {
                        out.push(LinkShape::Cylinder { pose, radius: size[0], length: 2.0 * size[1] });
                        for sign in [-1.0, 1.0] {
                            let end = rotate(pose.rotation, [0.0, 0.0, sign * size[1]]);
                            let position =
                                [pose.position[0] + end[0], pose.position[1] + end[1], pose.position[2] + end[2]];
                            let pose = LinkPose { position, rotation: [0.0, 0.0, 0.0, 1.0] };
                            out.push(LinkShape::Sphere { pose, radius: size[0] });
                        }
                    }
                    _ => out.push(LinkShape::Box { pose, size: size.map(|s| 2.0 * s) }),
                }
            }
            out
        })
        .collect()
}

impl MujocoWorld {
    /// Sends a request and keeps its state answer; the first failure is kept and every
    /// later request refused, so a dead process shows as one error.
    fn request(&mut self, op: u32, values: &[f64]) {
        if self.failure.is_some() {
            return;
        }
        let answer = match self.server.lock() {
            Ok(mut server) => server.request(op, self.env, values),
            Err(_) => Err("the MuJoCo process's lock was poisoned by a panic".to_string()),
        };
        match answer {
            Ok(state) if state.len() == self.layout.len() => self.state = state,
            Ok(state) => {
                self.failure = Some(format!(
                    "MuJoCo answered {} state values where {} were expected",
                    state.len(),
                    self.layout.len()
                ))
            }
            Err(why) => self.failure = Some(why),
        }
        if self.failure.is_some() {
            self.state.fill(f64::NAN);
        }
    }

    fn vec3(&self, at: usize) -> [f32; 3] {
        [self.state[at] as f32, self.state[at + 1] as f32, self.state[at + 2] as f32]
    }

    fn pose(&self, at: usize) -> LinkPose {
        let r = &self.state[at + 3..at + 7];
        LinkPose { position: self.vec3(at), rotation: [r[0] as f32, r[1] as f32, r[2] as f32, r[3] as f32] }
    }

    fn joint_values(&self, values: &[f32]) -> Vec<f64> {
        values.iter().map(|&v| f64::from(v)).collect()
    }
}

impl Physics for MujocoWorld {
    fn joint_state(&self, q: &mut [f32], qdot: &mut [f32]) {
        let n = self.layout.joints;
        for (slot, v) in q.iter_mut().zip(&self.state[..n]) {
            *slot = *v as f32;
        }
        for (slot, v) in qdot.iter_mut().zip(&self.state[n..2 * n]) {
            *slot = *v as f32;
        }
    }

    fn set_joint_state(&mut self, q: &[f32], qdot: &[f32]) {
        let mut values = self.joint_values(q);
        values.extend(self.joint_values(qdot));
        values.resize(2 * self.layout.joints, 0.0);
        self.request(OP_JOINT_STATE, &values);
        self.request(OP_EFFORTS, &vec![0.0; self.layout.joints]);
    }

    fn set_joint_armature(&mut self, armature: &[f32]) {
        let mut values = self.joint_values(armature);
        values.resize(self.layout.joints, 0.0);
        self.request(OP_ARMATURE, &values);
    }

    fn set_joint_drive(&mut self, j: usize, target: f32, pd: &PdActuator) {
        let Some(Some(slot)) = self.actuator_of_joint.get(j).copied() else { return };
        let target = if pd.wrap_error {
            let q = self.state[j] as f32;
            q + super::wrap_angle(target - q)
        } else {
            target
        };
        self.targets[slot] = f64::from(target);
    }

    fn set_joint_efforts(&mut self, efforts: &[f32]) {
        let mut values = self.joint_values(efforts);
        values.resize(self.layout.joints, 0.0);
        self.request(OP_EFFORTS, &values);
    }

    fn advance(&mut self, substeps: usize) {
        let mut values = Vec::with_capacity(1 + self.targets.len());
        values.push(substeps as f64 * self.physics_dt);
        values.extend_from_slice(&self.targets);
        self.request(OP_STEP, &values);
    }

    fn base_state(&self) -> Option<BaseState> {
        if !self.layout.floating {
            return None;
        }
        let at = self.layout.base();
        let pose = self.pose(at);
        Some(BaseState {
            position: pose.position,
            rotation: pose.rotation,
            linear_velocity: self.vec3(at + 7),
            angular_velocity: self.vec3(at + 10),
        })
    }

    fn set_base_state(&mut self, state: &BaseState) {
        let values: Vec<f64> = state
            .position
            .iter()
            .chain(&state.rotation)
            .chain(&state.linear_velocity)
            .chain(&state.angular_velocity)
            .map(|&v| f64::from(v))
            .collect();
        self.request(OP_BASE_STATE, &values);
    }

    fn push_base(&mut self, dv: [f32; 3]) {
        self.request(OP_PUSH, &dv.map(f64::from));
    }

    fn place_above_ground(&mut self, clearance: f32) {
        self.request(OP_PLACE, &[f64::from(clearance)]);
    }

    fn contact_forces(&self, out: &mut [f32]) {
        let at = self.layout.contacts();
        for (slot, v) in out.iter_mut().zip(&self.state[at..at + self.layout.contacts]) {
            *slot = *v as f32;
        }
    }

    fn set_friction(&mut self, friction: f32) {
        self.request(OP_FRICTION, &[f64::from(friction)]);
    }

    fn set_added_base_mass(&mut self, added: f32) {
        self.request(OP_ADDED_MASS, &[f64::from(added)]);
    }

    fn robot_mass(&self) -> f32 {
        self.state[self.layout.mass()] as f32
    }

    fn point_positions(&self, out: &mut [[f32; 3]]) {
        let at = self.layout.points();
        for (i, slot) in out.iter_mut().enumerate().take(self.layout.points) {
            *slot = self.vec3(at + 3 * i);
        }
    }

    fn point_velocities(&self, out: &mut [[f32; 3]]) {
        let at = self.layout.point_velocities();
        for (i, slot) in out.iter_mut().enumerate().take(self.layout.points) {
            *slot = self.vec3(at + 3 * i);
        }
    }

    fn link_poses(&self, out: &mut Vec<LinkPose>) {
        out.clear();
        let at = self.layout.links();
        out.extend((0..self.layout.links).map(|i| self.pose(at + 7 * i)));
    }

    fn link_shapes(&self) -> Vec<Vec<LinkShape>> {
        self.shapes.as_ref().clone()
    }

    fn failure(&self) -> Option<String> {
        self.failure.clone()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::{robot_with_engine, Engine, Robot, StepBatch, VecEnv};
    use std::sync::OnceLock;

    /// MuJoCo from rwm's cache, installed once for every test of this binary.
    fn mujoco() -> Engine {
        static SETUP: OnceLock<MujocoSetup> = OnceLock::new();
        Engine::Mujoco(SETUP.get_or_init(|| MujocoSetup::installed("rwm-actors tests").unwrap()).clone())
    }

    fn pair(robot: &str, envs: usize, seed: u64) -> (VecEnv, VecEnv) {
        let rapier = robot_with_engine(robot, None, None, envs, seed, &Engine::Rapier).unwrap();
        let mujoco = robot_with_engine(robot, None, None, envs, seed, &mujoco()).unwrap();
        (rapier, mujoco)
    }

    fn max_gap(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    /// A shape's kind, sizes, centre and axis (up to its sign), which both engines must agree on.
    fn shape_key(shape: &LinkShape) -> (u8, Vec<f32>, [f32; 3], [f32; 3]) {
        let axis = |pose: &LinkPose| {
            let a = rotate(pose.rotation, [0.0, 0.0, 1.0]);
            let flip = a.iter().find(|v| v.abs() > 1e-3).is_some_and(|&v| v < 0.0);
            if flip {
                a.map(|v| -v)
            } else {
                a
            }
        };
        match shape {
            LinkShape::Box { pose, size } => (0, size.to_vec(), pose.position, axis(pose)),
            LinkShape::Sphere { pose, radius } => (1, vec![*radius], pose.position, [0.0; 3]),
            LinkShape::Cylinder { pose, radius, length } => (2, vec![*radius, *length], pose.position, axis(pose)),
        }
    }

    #[test]
    fn both_engines_start_legged_episodes_in_the_same_state() {
        for robot in ["anymal", "g1"] {
            let (rapier, mujoco) = pair(robot, 3, 11);
            // The same random start, lowered onto the ground by each engine's own geometry:
            // the same policy input (base velocities, gravity, command, joints, last action).
            let gap = max_gap(rapier.policy_observations(), mujoco.policy_observations());
            assert!(gap < 1e-4, "{robot}: policy observations differ by {gap}");
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for env in 0..3 {
                rapier.link_poses(env, &mut a);
                mujoco.link_poses(env, &mut b);
                assert_eq!(a.len(), b.len());
                for (name, (p, q)) in rapier.link_names().iter().zip(a.iter().zip(&b)) {
                    let position = max_gap(&p.position, &q.position);
                    // q and -q are the same rotation.
                    let dot: f32 = p.rotation.iter().zip(&q.rotation).map(|(x, y)| x * y).sum();
                    assert!(
                        position < 1e-4 && dot.abs() > 1.0 - 1e-5,
                        "{robot} link {name}: rapier {p:?}, MuJoCo {q:?}"
                    );
                }
            }
            // The same collision shapes on every link, in the same places.
            for (name, (x, y)) in rapier.link_names().iter().zip(rapier.link_shapes().iter().zip(&mujoco.link_shapes()))
            {
                let mut keys: Vec<_> = [x, y].iter().map(|s| s.iter().map(shape_key).collect::<Vec<_>>()).collect();
                for k in &mut keys {
                    k.sort_by(|p, q| p.0.cmp(&q.0).then(p.2.partial_cmp(&q.2).unwrap_or(std::cmp::Ordering::Equal)));
                }
                assert_eq!(keys[0].len(), keys[1].len(), "{robot} link {name}: rapier {x:?}, MuJoCo {y:?}");
                for (p, q) in keys[0].iter().zip(&keys[1]) {
                    let close = p.0 == q.0
                        && max_gap(&p.1, &q.1) < 1e-5
                        && max_gap(&p.2, &q.2) < 1e-5
                        && max_gap(&p.3, &q.3) < 1e-5;
                    assert!(close, "{robot} link {name}: rapier {x:?}, MuJoCo {y:?}");
                }
            }
        }
    }

    #[test]
    fn the_quadruped_stands_in_mujoco_as_in_rapier() {
        let (mut rapier, mut mujoco) = pair("anymal", 2, 3);
        let zero = vec![0.0; 2 * rapier.info().layouts.action.dim];
        let (mut rows_a, mut rows_b) = (StepBatch::new(&rapier.info().layouts), StepBatch::new(&mujoco.info().layouts));
        for _ in 0..50 {
            rows_a.clear();
            rows_b.clear();
            rapier.step(&zero, &mut rows_a).unwrap();
            mujoco.step(&zero, &mut rows_b).unwrap();
            assert!(!rows_b.terminated.iter().any(|&t| t), "the quadruped fell in MuJoCo holding its default pose");
        }
        for env in 0..2 {
            let (a, b) = (rapier.base_state(env).unwrap(), mujoco.base_state(env).unwrap());
            assert!((a.position[2] - b.position[2]).abs() < 0.03, "base heights: rapier {a:?}, MuJoCo {b:?}");
            let speed = b.linear_velocity.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!(speed < 0.05, "standing still in MuJoCo, yet moving at {speed} m/s");
        }
        // The same randomized mass (rapier applies a changed mass at its next step).
        for env in 0..2 {
            let mass = (rapier.robot_mass(env).unwrap(), mujoco.robot_mass(env).unwrap());
            assert!((mass.0 - mass.1).abs() < 1e-3 * mass.0 && (mass.0 - 50.0).abs() > 1e-3, "masses {mass:?}");
        }
        // The feet carry the robot, and nothing else touches the ground.
        let layout = &mujoco.info().layouts.privileged;
        let field = |name: &str| layout.named().find(|(n, _)| *n == name).map(|(_, r)| r).unwrap();
        let (feet, thighs) = (field("foot_contact"), field("thigh_contact"));
        for env in 0..2 {
            let row = &rows_b.next_privileged[env * layout.dim..(env + 1) * layout.dim];
            assert!(row[feet.clone()].iter().all(|&c| c == 1.0), "every foot touches the ground: {row:?}");
            assert!(row[thighs.clone()].iter().all(|&c| c == 0.0), "no thigh touches the ground: {row:?}");
        }
    }

    #[test]
    fn a_pendulum_swings_alike_in_both_engines() {
        let (mut rapier, mut mujoco) = pair("pendulum", 1, 0);
        for env in [&mut rapier, &mut mujoco] {
            env.set_joint_state(0, &[1.2], &[0.0]);
        }
        let (mut rows_a, mut rows_b) = (StepBatch::new(&rapier.info().layouts), StepBatch::new(&mujoco.info().layouts));
        for _ in 0..25 {
            rapier.step(&[0.0], &mut rows_a).unwrap();
            mujoco.step(&[0.0], &mut rows_b).unwrap();
        }
        // Half a second of the swing from 1.2 rad, its PD pulling to the hanging target:
        // the same angle (cos, sin) within a few hundredths.
        let gap = max_gap(
            &rows_a.next_obs[rows_a.next_obs.len() - 4..][..2],
            &rows_b.next_obs[rows_b.next_obs.len() - 4..][..2],
        );
        assert!(
            gap < 0.03,
            "rapier {:?}, MuJoCo {:?}",
            &rows_a.next_obs[rows_a.next_obs.len() - 4..],
            &rows_b.next_obs[rows_b.next_obs.len() - 4..]
        );
        let moved = max_gap(&rows_b.next_obs[..2], &rows_b.next_obs[rows_b.next_obs.len() - 4..][..2]);
        assert!(moved > 0.1, "the pendulum swung in MuJoCo");
    }

    #[test]
    fn mujoco_missing_is_an_error_that_says_so() {
        let empty = tempfile::tempdir().unwrap();
        // An empty PYTHONPATH and no site packages: `import mujoco` fails.
        let setup =
            MujocoSetup { python: PathBuf::from("python3"), pythonpath: Some(empty.path().into()), physics_hz: 200.0 };
        let mut cmd = Command::new("python3");
        if cmd.args(["-c", "import mujoco"]).stderr(Stdio::null()).status().is_ok_and(|s| s.success()) {
            // This interpreter has mujoco of its own; a missing interpreter says the same.
            let setup = MujocoSetup { python: PathBuf::from("/nonexistent/python3"), ..setup };
            let err =
                robot_with_engine("pendulum", None, None, 1, 0, &Engine::Mujoco(setup)).err().unwrap().to_string();
            assert!(err.contains("cannot run /nonexistent/python3"), "{err}");
            return;
        }
        let err = robot_with_engine("pendulum", None, None, 1, 0, &Engine::Mujoco(setup)).err().unwrap().to_string();
        assert!(err.contains("mujoco") && err.contains("builtin:pendulum"), "{err}");
    }
}
