//! What an actor runs: the task's data-collection policy ([`rwm_actors::DataPolicy`]: the
//! scripted trot for the quadruped, balance exploration for the humanoid, random
//! joint-space commands for the arm, smooth random actions otherwise) until learned
//! weights are taken, then the newest weights that fit this robot.
//!
//! The checks a robot relies on live here, with no transport: weights trained for another
//! spec, for other widths, that do not decode or are not newer are refused and say why; a
//! learned policy that fails or returns a non-finite action is dropped and the robot holds
//! its default pose (action 0) until a newer version arrives, since falling back to
//! exploration after a learned policy took over would not be safe on a real robot.
//! The actor's process shell (`roles::actor`) only hands over what arrived.

use rwm_nets::policy::PolicyRunner;
use rwm_protocol::{RobotSpec, Weights};

/// Why offered weights were not taken; the robot keeps what it runs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub(crate) enum Refusal {
    /// Trained for another robot or task.
    #[error("policy weights v{version} were trained for another robot/task spec")]
    OtherSpec {
        /// The offered version.
        version: u64,
    },
    /// Not newer than the version in use.
    #[error("policy weights v{version} are not newer than v{current} in use")]
    NotNewer {
        /// The offered version.
        version: u64,
        /// The version in use.
        current: u64,
    },
    /// Widths that do not match this robot's.
    #[error("policy weights v{version} take {obs} inputs and give {act} actions: this robot has {robot_obs} and {robot_act}")]
    Shape {
        /// The offered version.
        version: u64,
        /// The policy's input width.
        obs: usize,
        /// The policy's action width.
        act: usize,
        /// This robot's policy observation width.
        robot_obs: usize,
        /// This robot's action width.
        robot_act: usize,
    },
    /// The architecture or the weights do not load.
    #[error("policy weights v{version} cannot run: {message}")]
    Unloadable {
        /// The offered version.
        version: u64,
        /// What failed.
        message: String,
    },
}

/// The actor's controller for its `envs` environments.
pub(crate) struct ActorPolicy {
    data_policy: rwm_actors::DataPolicy,
    runner: Option<PolicyRunner>,
    spec_digest: String,
    act_dim: usize,
    /// Policy observation width of this robot.
    obs_dim: usize,
    safe_holds: u64,
    version: u64,
}

impl ActorPolicy {
    /// The task's data-collection policy for `envs` environments of `spec`, with Gaussian
    /// noise of std `action_noise` on its actions if given.
    pub(crate) fn new(spec: &RobotSpec, envs: usize, seed: u64, action_noise: Option<f32>) -> anyhow::Result<Self> {
        let mut data_policy = rwm_actors::DataPolicy::for_task(&spec.task, envs, spec.act_dim(), spec.dt as f32, seed);
        if let Some(std) = action_noise {
            if !(std.is_finite() && std >= 0.0) {
                anyhow::bail!("--action-noise {std} must be a finite std >= 0");
            }
            data_policy = data_policy.with_action_noise(std).map_err(|e| anyhow::anyhow!("--action-noise: {e}"))?;
        }
        Ok(Self {
            data_policy,
            runner: None,
            spec_digest: rwm_protocol::spec::spec_digest(spec),
            act_dim: spec.act_dim(),
            obs_dim: spec.policy_obs_dim(),
            safe_holds: 0,
            version: 0,
        })
    }

    /// Takes `weights` if they are newer than the version in use and fit this robot;
    /// returns the version now in use.
    pub(crate) fn offer(&mut self, weights: &Weights) -> Result<u64, Refusal> {
        let version = weights.version;
        if weights.spec_digest != self.spec_digest {
            return Err(Refusal::OtherSpec { version });
        }
        if version <= self.version {
            return Err(Refusal::NotNewer { version, current: self.version });
        }
        let runner = PolicyRunner::new(&weights.architecture_json, &weights.safetensors, false)
            .map_err(|e| Refusal::Unloadable { version, message: e.to_string() })?;
        let (obs, act) = (runner.config().obs_dim, runner.config().act_dim);
        if obs != self.obs_dim || act != self.act_dim {
            return Err(Refusal::Shape { version, obs, act, robot_obs: self.obs_dim, robot_act: self.act_dim });
        }
        self.runner = Some(runner);
        self.version = version;
        Ok(version)
    }

    /// What acts until the first weights are taken up (`scripted gait`, ...).
    pub(crate) fn data_policy_name(&self) -> &'static str {
        self.data_policy.name()
    }

    /// The policy version in use (0: the data-collection policy).
    pub(crate) fn version(&self) -> u64 {
        self.version
    }

    /// Actions `[envs, act_dim]` for policy observations `[envs, pobs_dim]`. A learned
    /// policy that fails or returns a non-finite action is dropped, and the robot holds
    /// its default pose (action 0) until a newer version is taken.
    pub(crate) fn act(&mut self, policy_obs: &[f32], actions: &mut [f32]) {
        let envs = actions.len() / self.act_dim.max(1);
        if let Some(runner) = &self.runner {
            match runner.act(policy_obs, envs) {
                Ok(a) if a.len() == actions.len() && a.iter().all(|x| x.is_finite()) => {
                    actions.copy_from_slice(&a);
                    return;
                }
                Ok(a) if a.len() == actions.len() => tracing::warn!(
                    version = self.version,
                    "the policy returned a non-finite action; holding the default pose until a newer policy arrives"
                ),
                Ok(a) => tracing::warn!("the policy returned {} actions, expected {}", a.len(), actions.len()),
                Err(e) => tracing::warn!("the policy failed: {e}"),
            }
            self.runner = None;
            self.safe_holds += 1;
        }
        // No runner after learned weights were taken (version > 0): that policy failed.
        if self.version > 0 {
            actions.fill(0.0);
            return;
        }
        self.data_policy.act(policy_obs, actions);
    }

    /// Times a learned policy was dropped for a failure or a non-finite action.
    pub(crate) fn safe_holds(&self) -> u64 {
        self.safe_holds
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rwm_nets::policy::PolicyConfig;
    use rwm_protocol::VectorLayout;

    /// A pendulum-sized spec: policy observation 3, action 1.
    fn spec() -> RobotSpec {
        let layout = |dim| Some(VectorLayout { fields: vec![], dim });
        RobotSpec {
            robot: "pendulum".into(),
            task: "pendulum_swingup".into(),
            dt: 0.02,
            observation: layout(2),
            action: layout(1),
            privileged: layout(0),
            policy_observation: layout(3),
            command: layout(0),
            ..Default::default()
        }
    }

    /// Weights of a fresh actor-critic for `obs` inputs and `act` actions, with every
    /// variable set to `fill` if given (1e30 overflows every action to infinity).
    fn weights(spec: &RobotSpec, version: u64, obs: usize, act: usize, fill: Option<f64>) -> Weights {
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let cfg = PolicyConfig { hidden: vec![8], ..PolicyConfig::new(obs, act) };
        let _policy = rwm_nets::policy::ActorCritic::new(&vs.root(), &cfg);
        if let Some(x) = fill {
            tch::no_grad(|| {
                for (_, mut t) in vs.variables() {
                    let _ = t.fill_(x);
                }
            });
        }
        Weights {
            version,
            spec_digest: rwm_protocol::spec::spec_digest(spec),
            architecture_json: cfg.to_json(),
            safetensors: rwm_nets::weights::to_safetensors(&vs).unwrap(),
            ..Default::default()
        }
    }

    #[test]
    fn takes_newer_fitting_weights_and_refuses_the_rest_by_name() {
        let spec = spec();
        let mut policy = ActorPolicy::new(&spec, 2, 0, None).unwrap();
        assert_eq!(policy.version(), 0);
        assert_eq!(policy.offer(&weights(&spec, 3, 3, 1, None)), Ok(3));
        assert_eq!(policy.offer(&weights(&spec, 3, 3, 1, None)), Err(Refusal::NotNewer { version: 3, current: 3 }));
        assert_eq!(policy.offer(&weights(&spec, 2, 3, 1, None)), Err(Refusal::NotNewer { version: 2, current: 3 }));
        let wide = policy.offer(&weights(&spec, 4, 5, 1, None)).unwrap_err();
        assert_eq!(wide, Refusal::Shape { version: 4, obs: 5, act: 1, robot_obs: 3, robot_act: 1 });
        assert!(wide.to_string().contains("this robot has 3 and 1"), "{wide}");
        let mut other = weights(&spec, 5, 3, 1, None);
        other.spec_digest = "0".repeat(64);
        assert_eq!(policy.offer(&other), Err(Refusal::OtherSpec { version: 5 }));
        let mut broken = weights(&spec, 6, 3, 1, None);
        broken.safetensors.truncate(10);
        assert!(matches!(policy.offer(&broken), Err(Refusal::Unloadable { version: 6, .. })));
        assert_eq!(policy.version(), 3, "no refused weights were taken");
        let mut actions = [f32::NAN; 2];
        policy.act(&[0.1, 0.2, 0.3, -0.1, -0.2, -0.3], &mut actions);
        assert!(actions.iter().all(|a| a.is_finite()), "{actions:?}");
        assert_eq!(policy.safe_holds(), 0);
    }

    /// A learned policy that returns a non-finite action is dropped for good: the robot holds its default
    /// pose (zero action) instead of exploring, until newer weights are taken.
    #[test]
    fn a_non_finite_action_holds_the_default_pose_until_newer_weights() {
        let spec = spec();
        let mut policy = ActorPolicy::new(&spec, 2, 0, None).unwrap();
        let obs = [0.5f32; 6];
        let mut explore = [0.0f32; 2];
        policy.act(&obs, &mut explore);
        policy.offer(&weights(&spec, 1, 3, 1, Some(1e30))).unwrap();
        for _ in 0..3 {
            let mut actions = [0.7f32; 2];
            policy.act(&obs, &mut actions);
            assert_eq!(actions, [0.0, 0.0]);
        }
        assert_eq!(policy.safe_holds(), 1, "dropped once, then held");
        policy.offer(&weights(&spec, 2, 3, 1, Some(0.01))).unwrap();
        let mut actions = [0.0f32; 2];
        policy.act(&obs, &mut actions);
        assert!(actions.iter().all(|a| a.is_finite() && *a != 0.0), "the newer policy acts: {actions:?}");
    }

    #[test]
    fn a_bad_action_noise_is_refused_by_name() {
        for std in [f32::NAN, -0.1] {
            let err = ActorPolicy::new(&spec(), 1, 0, Some(std)).err().unwrap().to_string();
            assert!(err.contains("--action-noise"), "{err}");
        }
    }
}
