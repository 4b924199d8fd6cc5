//! The cluster's one typed configuration (`cluster.toml`): every setting of every role,
//! each default written once, here or in the core that owns it (`LearnerConfig`,
//! `MbpoConfig`, `PpoConfig`, `TrainConfig` and `EvaluationConfig` in rwm-learner). The
//! process flags take their defaults from it; `rwm launch` writes the effective
//! configuration into the run folder and starts every child with `--config` on that file.
//!
//! Values that must agree do so by construction: the imaginers ask for start histories of
//! the learner's own M (history 0 in the request), every layout comes from the task, and
//! every network is rebuilt from the architecture published with its weights.
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use rwm_learner::runner::{EvaluationConfig, LearnerConfig};
use rwm_nets::device::DeviceChoice;
use rwm_protocol::session::{NetConfig, DEFAULT_ENDPOINT};
use rwm_protocol::Keys;
use serde::{Deserialize, Serialize};

/// The file name of the effective configuration in a run folder.
pub(crate) const CONFIG_FILE: &str = "cluster.toml";

/// The cluster configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct ClusterConfig {
    /// Cluster name: the `<cluster>` in every key `rwm/<cluster>/...` (default: "default").
    pub(crate) cluster: String,
    /// Endpoint the launcher listens on and every process connects to (default: tcp/127.0.0.1:7447).
    pub(crate) endpoint: String,
    /// Folder for this run's recordings, checkpoints and logs; `{unix_time}` is replaced by
    /// the start time in seconds (default: "runs/{unix_time}").
    pub(crate) run_dir: String,
    /// Stop after this many seconds (default: 600; 0: run until Ctrl-C).
    pub(crate) duration_s: f64,
    /// The robot and task the cluster trains.
    pub(crate) robot: RobotConfig,
    /// Robot actors started with the cluster.
    pub(crate) actors: ActorsConfig,
    /// The recorder.
    pub(crate) recorder: RecorderConfig,
    /// The learner: replay, world model, PPO, checkpoints.
    pub(crate) learner: LearnerConfig,
    /// The imagination pool.
    pub(crate) imaginers: ImaginersConfig,
    /// Policy evaluation in the true simulator, and when the launcher stops on success.
    pub(crate) evaluation: EvaluationConfig,
}

/// Which robot and task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct RobotConfig {
    /// Built-in robot name (pendulum, cartpole, anymal, g1, arm7) or a .urdf path (default: pendulum).
    pub(crate) name: String,
    /// Task; empty: the robot's own, or the binding's (the effective configuration names it) (default: empty).
    pub(crate) task: String,
    /// Robot binding file (TOML) mapping the task's roles to the robot's own joint and link
    /// names, gains and pose (actors/robots/bindings/*.toml); empty: the task's own names
    /// (default: empty).
    pub(crate) binding: String,
    /// A shifted robot instead of the nominal one (`[robot.shift]`: `friction`,
    /// `added_mass_kg`, `motor_gain`, `effort` factors and `latency_steps`), a stand-in for a
    /// real robot whose physics the simulator does not know (default: nominal).
    pub(crate) shift: rwm_actors::RobotShift,
}

/// Actors started by the launcher (and the defaults of `rwm actor`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct ActorsConfig {
    /// How many the launcher starts (default: 1).
    pub(crate) count: usize,
    /// Environments per actor (default: 8: 400 real transitions/s in real time, ample for
    /// the swing-up's world model; MBPO is bound by imagination, not by real data).
    pub(crate) envs: usize,
    /// Control steps per published batch; a batch holds envs x steps transitions (default: 8).
    pub(crate) steps_per_batch: usize,
    /// Pace control at real time, like real robots (default: true; false: flat out).
    pub(crate) realtime: bool,
    /// Simulator threads per actor (default: 0, which is 1 when paced at real time and
    /// every core the process may use when flat out).
    pub(crate) threads: usize,
}

/// The recorder (and the defaults of `rwm record`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct RecorderConfig {
    /// Rotate MCAP files at this many MiB (default: 256).
    pub(crate) max_file_mb: u64,
    /// Flush chunks at least this often, in ms (default: 1000).
    pub(crate) flush_ms: u64,
    /// Record at most this many transitions per second of each actor on average, so that
    /// one actor sending flat out cannot fill the disk and the queue and crowd out the
    /// others; a batch over it is not confirmed and waits at its actor, which is told and
    /// resends it later (0: no bound). Default: 20000, six times the fastest actor of the
    /// shipped configurations: measured over 20 s each, the default cluster and both
    /// `anymal-2core` ones record 400 transitions/s (8 robots at 50 Hz), `anymal-paper`
    /// 3,200 (64 robots at 50 Hz) and `g1-paper` 1,790 on 2 cores (3,200 nominal). Actors
    /// run flat out (`actors.realtime = false`) may go beyond it: raise it for them.
    pub(crate) max_actor_rate: u64,
    /// The burst an actor may send at once, in seconds of `max_actor_rate` (default: 5,
    /// longer than an actor's 3 s resend period, so that a bounded actor's resends keep
    /// it at the bound, and room for 30 s of a 3,200 transitions/s actor resent after a
    /// recorder restart).
    pub(crate) actor_burst_s: f64,
}

/// The imagination pool (and the defaults of `rwm imaginer`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct ImaginersConfig {
    /// Workers the launcher starts (default: 2).
    pub(crate) count: usize,
    /// Imagined environments per worker (default: 128, i.e. 8192 imagined transitions per
    /// PPO update with 2 workers and 32 steps; paper: 4096 in all, 100 steps).
    pub(crate) envs: usize,
    /// Imagined steps per rollout, T (default: 32; paper: 100). Short rollouts mean
    /// frequent PPO updates, which is what the swing-up needs on 2 cores.
    pub(crate) steps: usize,
    /// Rollouts made with one policy version before waiting for the next (default: 1; 0:
    /// no limit). PPO is on-policy, so a rollout made after the learner's update is dropped
    /// as stale; waiting leaves the cores to the learner instead.
    pub(crate) rollouts_per_policy: u64,
    /// Longest wait (s) for a newer policy before imagining with the current one again
    /// (default: 2; a learner that needs more rollouts than the pool has workers gets them
    /// this way).
    pub(crate) policy_wait_s: f64,
    /// Imagine with the predicted mean instead of a sample of o_{t+1} (default: false).
    pub(crate) deterministic_model: bool,
    /// Imagined episodes persist from one rollout to the next, with their GRU state,
    /// reward state and age; only episodes that ended restart from a real history (the
    /// release's way). Default: false, every rollout starts fresh from histories, which is
    /// what the swing-up demo was measured with.
    pub(crate) persistent: bool,
    /// Longest imagined episode, in steps: then it ends by time-out (0, the default: the
    /// rollout's `steps`; paper: 100).
    pub(crate) horizon: usize,
    /// Add the task's uniform noise to the policy's imagined inputs (default: true; only
    /// the legged tasks define any: lin vel 0.1, ang vel 0.2, gravity 0.05, joint pos
    /// 0.01, joint vel 1.5, as the release).
    pub(crate) observation_noise: bool,
    /// Where the world model and the policy run (default: auto, CUDA when libtorch sees a
    /// GPU; `rwm imaginer --device`).
    pub(crate) device: DeviceChoice,
    /// RWM-U's lambda: an imagined step's reward loses lambda times the world model's
    /// ensemble disagreement (default: 0, off; needs `learner.mbpo.ensemble` > 1).
    pub(crate) uncertainty_penalty: f64,
    /// Charge only the disagreement beyond its mean on the real start histories of each
    /// request (default: false, the paper's lambda u).
    pub(crate) uncertainty_relative: bool,
    /// Stop an imagined episode, as a time-out, once its disagreement exceeds this factor
    /// times its 95th percentile on the real start histories (default: 0, never; e.g. 2).
    pub(crate) uncertainty_stop: f64,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        ClusterConfig {
            cluster: "default".into(),
            endpoint: DEFAULT_ENDPOINT.into(),
            run_dir: "runs/{unix_time}".into(),
            duration_s: 600.0,
            robot: RobotConfig::default(),
            actors: ActorsConfig::default(),
            recorder: RecorderConfig::default(),
            learner: LearnerConfig::default(),
            imaginers: ImaginersConfig::default(),
            evaluation: EvaluationConfig::default(),
        }
    }
}
impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig { name: "pendulum".into(), task: String::new(), binding: String::new(), shift: Default::default() }
    }
}
impl Default for ActorsConfig {
    fn default() -> Self {
        ActorsConfig { count: 1, envs: 8, steps_per_batch: 8, realtime: true, threads: 0 }
    }
}
impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig { max_file_mb: 256, flush_ms: 1000, max_actor_rate: 20_000, actor_burst_s: 5.0 }
    }
}
impl Default for ImaginersConfig {
    fn default() -> Self {
        ImaginersConfig {
            count: 2,
            envs: 128,
            steps: 32,
            rollouts_per_policy: 1,
            policy_wait_s: 2.0,
            deterministic_model: false,
            persistent: false,
            horizon: 0,
            observation_noise: true,
            device: DeviceChoice::Auto,
            uncertainty_penalty: 0.0,
            uncertainty_relative: false,
            uncertainty_stop: 0.0,
        }
    }
}

impl ImaginersConfig {
    /// Start histories an imaginer asks for at a time: one per environment and a quarter
    /// more, the spares that restart environments whose imagined episode ended.
    pub(crate) fn histories_per_request(&self) -> usize {
        rwm_imaginer::Imagination::new(self.envs).histories_wanted()
    }

    /// The imagination settings of one rollout.
    pub(crate) fn imagination(&self) -> rwm_imaginer::ImaginationConfig {
        rwm_imaginer::ImaginationConfig {
            steps: self.steps,
            deterministic_model: self.deterministic_model,
            horizon: self.horizon,
            observation_noise: self.observation_noise,
            uncertainty_penalty: self.uncertainty_penalty,
            uncertainty_relative: self.uncertainty_relative,
            uncertainty_stop: self.uncertainty_stop,
        }
    }
}

impl RobotConfig {
    /// The task, `None` for the robot's own.
    pub(crate) fn task(&self) -> Option<&str> {
        (!self.task.is_empty()).then_some(self.task.as_str())
    }

    /// The binding file, read and checked (`None` when `binding` is empty).
    pub(crate) fn load_binding(&self) -> anyhow::Result<Option<rwm_actors::RobotBinding>> {
        if self.binding.is_empty() {
            return Ok(None);
        }
        Ok(Some(
            rwm_actors::RobotBinding::load(std::path::Path::new(&self.binding)).context("setting `robot.binding`")?,
        ))
    }

    /// `envs` copies of this robot running its task, as bound.
    pub(crate) fn build(&self, envs: usize, seed: u64) -> anyhow::Result<rwm_actors::VecEnv> {
        let binding = self.load_binding()?;
        let mut env = rwm_actors::robot_with_binding(&self.name, self.task(), binding.as_ref(), envs, seed)?;
        if !self.shift.is_nominal() {
            env.set_shift(self.shift).context("in [robot.shift]")?;
        }
        Ok(env)
    }

    /// The built-in robot whose own task is `task` (for `rwm launch --task` alone).
    pub(crate) fn for_task(task: &str) -> anyhow::Result<RobotConfig> {
        match rwm_actors::BUILTIN_ROBOTS.iter().find(|r| r.default_task == task) {
            Some(r) => Ok(RobotConfig { name: r.name.into(), task: task.into(), ..RobotConfig::default() }),
            None => bail!(
                "no built-in robot has the task {task:?} as its own (tasks: {:?}); name the robot with --robot",
                rwm_actors::TASKS
            ),
        }
    }
}

impl ClusterConfig {
    /// Reads a configuration file (missing keys keep their defaults) and checks it.
    pub(crate) fn load(path: &Path) -> anyhow::Result<ClusterConfig> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the cluster config {}", path.display()))?;
        let c: ClusterConfig = toml::from_str(&text).with_context(|| {
            format!("{} is not a valid cluster config (see `rwm launch --print-config`)", path.display())
        })?;
        c.checked().with_context(|| format!("in {}", path.display()))
    }

    /// The configuration as TOML, every setting included.
    pub(crate) fn to_toml(&self) -> anyhow::Result<String> {
        toml::to_string_pretty(self).context("writing the configuration as TOML")
    }

    /// Checks every setting, names the robot's own task, and returns the effective
    /// configuration; an error names the setting, its value and what would work.
    pub(crate) fn checked(mut self) -> anyhow::Result<ClusterConfig> {
        Keys::new(&self.cluster).context("setting `cluster`")?;
        // Its form only: TLS and loopback are the launcher's to check, with its flags.
        NetConfig::listen(&self.endpoint).validate_endpoints().context("setting `endpoint`")?;
        // Children may run elsewhere in the tree: the binding travels as an absolute path.
        if !self.robot.binding.is_empty() {
            let p = std::path::Path::new(&self.robot.binding);
            self.robot.binding = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf()).display().to_string();
        }
        let env = self.robot.build(1, 0).with_context(|| {
            format!(
                "settings `robot.name` = {:?}, `robot.task` = {:?}, `robot.binding` = {:?}",
                self.robot.name, self.robot.task, self.robot.binding
            )
        })?;
        self.robot.task = rwm_actors::Robot::info(&env).task.clone();
        let at_least_one = [
            ("actors.envs", self.actors.envs),
            ("actors.steps_per_batch", self.actors.steps_per_batch),
            ("imaginers.envs", self.imaginers.envs),
            ("imaginers.steps", self.imaginers.steps),
            ("learner.threads", self.learner.threads),
            ("learner.mbpo.rollouts_per_update", self.learner.mbpo.rollouts_per_update),
            ("learner.mbpo.world_model.forecast", self.learner.mbpo.world_model.forecast),
            ("learner.mbpo.world_model.batch", self.learner.mbpo.world_model.batch),
            ("evaluation.success_streak", self.evaluation.success_streak),
        ];
        for (name, value) in at_least_one {
            if value == 0 {
                bail!("setting `{name}` is 0: it must be at least 1");
            }
        }
        let asked = self.imaginers.histories_per_request();
        if asked > rwm_learner::runner::MAX_CONTEXTS {
            bail!(
                "setting `imaginers.envs` is {}: each imaginer would ask for {asked} start histories, more than the \
                 learner gives ({}); use more imaginers with fewer environments each",
                self.imaginers.envs,
                rwm_learner::runner::MAX_CONTEXTS
            );
        }
        let m = self.learner.mbpo.world_model.history;
        if m < 2 {
            bail!("setting `learner.mbpo.world_model.history` is {m}: the GRU needs a history of at least 2 steps");
        }
        let share = self.evaluation.max_share;
        if !(share > 0.0 && share <= 1.0) {
            bail!("setting `evaluation.max_share` is {share}: it must be in (0, 1], e.g. 0.2");
        }
        let lambda = self.imaginers.uncertainty_penalty;
        if !(lambda.is_finite() && lambda >= 0.0) {
            bail!("setting `imaginers.uncertainty_penalty` is {lambda}: it must be 0 (off) or more, e.g. 1.0 (RWM-U)");
        }
        let stop = self.imaginers.uncertainty_stop;
        if !(stop.is_finite() && stop >= 0.0) {
            bail!("setting `imaginers.uncertainty_stop` is {stop}: it must be 0 (off) or more, e.g. 2.0");
        }
        for (name, value) in [
            ("duration_s", self.duration_s),
            ("evaluation.every_s", self.evaluation.every_s),
            ("learner.checkpoint_every_s", self.learner.checkpoint_every_s),
            ("imaginers.policy_wait_s", self.imaginers.policy_wait_s),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                bail!("setting `{name}` is {value}: it must be a number of seconds, 0 or more");
            }
        }
        let burst = self.recorder.actor_burst_s;
        if self.recorder.max_actor_rate > 0 && !(burst.is_finite() && burst > 0.0) {
            bail!(
                "setting `recorder.actor_burst_s` is {burst}: it must be a number of seconds above 0, e.g. 5 \
                 (or set `recorder.max_actor_rate` to 0 for no bound)"
            );
        }
        Ok(self)
    }

    /// The run folder, `{unix_time}` replaced by `unix_s`.
    pub(crate) fn run_dir_at(&self, unix_s: u64) -> PathBuf {
        PathBuf::from(self.run_dir.replace("{unix_time}", &unix_s.to_string()))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Keys of a TOML or JSON tree as dotted paths.
    fn paths(prefix: &str, v: &serde_json::Value, out: &mut Vec<String>) {
        if let serde_json::Value::Object(m) = v {
            for (k, child) in m {
                let p = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                paths(&p, child, out);
            }
        } else {
            out.push(prefix.to_owned());
        }
    }

    /// Every configuration the repository ships loads and passes the checks; the two
    /// quadruped ones differ where their comments say.
    #[test]
    fn shipped_configs_load() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let mut loaded = std::collections::BTreeMap::new();
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let config = ClusterConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                loaded.insert(path.file_name().unwrap().to_string_lossy().into_owned(), config);
            }
        }
        let (base, h100) = (&loaded["anymal-2core.toml"], &loaded["anymal-2core-h100.toml"]);
        assert_eq!((base.imaginers.horizon, h100.imaginers.horizon), (24, 100));
        assert_eq!((base.learner.mbpo.max_log_std, h100.learner.mbpo.max_log_std), (0.5, -2.0));
    }

    /// Print, load, print again: the same text; and the text holds every setting (every
    /// field the JSON form has, where a `None` would show as null but TOML would drop it).
    #[test]
    fn print_config_round_trips_and_lists_every_setting() {
        let effective = ClusterConfig::default().checked().unwrap();
        assert_eq!(effective.robot.task, "pendulum_swingup", "the effective config names the task");
        let printed = effective.to_toml().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(CONFIG_FILE);
        std::fs::write(&path, &printed).unwrap();
        let loaded = ClusterConfig::load(&path).unwrap();
        assert_eq!(loaded, effective);
        assert_eq!(loaded.to_toml().unwrap(), printed);

        let from_toml: serde_json::Value =
            serde_json::to_value(toml::from_str::<toml::Value>(&printed).unwrap()).unwrap();
        let (mut in_toml, mut in_struct) = (Vec::new(), Vec::new());
        paths("", &from_toml, &mut in_toml);
        paths("", &serde_json::to_value(&effective).unwrap(), &mut in_struct);
        in_toml.sort();
        in_struct.sort();
        assert_eq!(in_toml, in_struct);
        for setting in
            ["learner.mbpo.world_model.history", "learner.mbpo.ppo.clip", "imaginers.steps", "evaluation.every_s"]
        {
            assert!(in_toml.contains(&setting.to_owned()), "{setting} missing");
        }
    }

    #[test]
    fn bad_settings_are_named_with_their_value() {
        let err = |c: ClusterConfig| format!("{:#}", c.checked().unwrap_err());
        let mut c = ClusterConfig::default();
        c.actors.envs = 0;
        assert!(err(c).contains("`actors.envs` is 0"));
        let mut c = ClusterConfig::default();
        c.imaginers.envs = 60_000;
        assert!(err(c).contains("`imaginers.envs` is 60000"));
        let mut c = ClusterConfig::default();
        c.evaluation.max_share = 1.5;
        assert!(err(c).contains("`evaluation.max_share` is 1.5"));
        let mut c = ClusterConfig::default();
        c.recorder.actor_burst_s = 0.0;
        assert!(err(c).contains("`recorder.actor_burst_s` is 0"));
        let mut c = ClusterConfig::default();
        c.imaginers.uncertainty_stop = -1.0;
        assert!(err(c).contains("`imaginers.uncertainty_stop` is -1"));
        let mut c = ClusterConfig::default();
        c.robot.task = "anymal_velocity".into();
        let e = err(c);
        assert!(e.contains("robot.task") && e.contains("anymal_velocity"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, "[learner]\nthreads = 2\nspeed = 3\n").unwrap();
        let e = format!("{:#}", ClusterConfig::load(&path).unwrap_err());
        assert!(e.contains("speed") && e.contains("--print-config"), "{e}");
        // A partial file keeps every other default.
        std::fs::write(&path, "[learner.mbpo.world_model]\nhistory = 12\n").unwrap();
        let c = ClusterConfig::load(&path).unwrap();
        assert_eq!((c.learner.mbpo.world_model.history, c.learner.mbpo.world_model.forecast), (12, 8));
    }

    /// A configuration file printed and loaded again carries the very same floats.
    #[test]
    fn config_floats_read_back_bit_for_bit() {
        let mut c = ClusterConfig::default();
        let ppo = &mut c.learner.mbpo.ppo;
        (ppo.learning_rate, ppo.gamma, ppo.clip) = (0.0009856906946328695, 0.9856906946328695, 0.21291890726713458);
        c.learner.mbpo.world_model.lr = 2.2855587005615234e-4;
        c.learner.mbpo.world_model.weight_decay = 5e-324;
        c.learner.mbpo.policy_init_std = 1.2345678901234568e-300;
        c.learner.mbpo.policy_output_gain = f64::MAX;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(CONFIG_FILE);
        std::fs::write(&path, c.to_toml().unwrap()).unwrap();
        let back = ClusterConfig::load(&path).unwrap();
        let floats = |c: &ClusterConfig| {
            let m = &c.learner.mbpo;
            [m.ppo.learning_rate, m.ppo.gamma, m.ppo.clip, m.world_model.lr, m.world_model.weight_decay]
                .into_iter()
                .chain([m.policy_init_std, m.policy_output_gain])
                .map(f64::to_bits)
                .collect::<Vec<_>>()
        };
        assert_eq!(floats(&back), floats(&c));
    }

    #[test]
    fn a_task_alone_picks_its_robot() {
        assert_eq!(RobotConfig::for_task("anymal_velocity").unwrap().name, "anymal");
        assert!(RobotConfig::for_task("fly").unwrap_err().to_string().contains("--robot"));
    }
}
