//! What an actor runs: the latest policy weights it received on `weights/policy`,
//! or the task's data-collection policy ([`rwm_actors::DataPolicy`]: the scripted trot for
//! the quadruped, balance exploration for the humanoid, random joint-space commands for the
//! arm, smooth random actions otherwise) until the first ones arrive.
use std::sync::{Arc, Mutex};

use rwm_protocol::{Keys, RobotSpec, Weights, Wire};
use zenoh::Wait;

/// The actor's controller.
pub struct ActorPolicy {
    data_policy: rwm_actors::DataPolicy,
    latest: Arc<Mutex<Option<Weights>>>,
    runner: Option<rwm_nets::policy::PolicyRunner>,
    act_dim: usize,
    version: u64,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl ActorPolicy {
    /// The task's data-collection policy for `envs` environments, listening for policy weights.
    pub fn new(
        session: &zenoh::Session,
        keys: &Keys,
        spec: &RobotSpec,
        envs: usize,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let latest: Arc<Mutex<Option<Weights>>> = Arc::default();
        let sink = latest.clone();
        let digest = rwm_protocol::spec::spec_digest(spec);
        let subscriber = session
            .declare_subscriber(keys.policy_weights())
            .callback(move |s| match Weights::from_bytes(&s.payload().to_bytes()) {
                Ok(w) if w.spec_digest == digest => *sink.lock().unwrap_or_else(|p| p.into_inner()) = Some(w),
                Ok(w) => tracing::warn!(version = w.version, "ignoring policy weights trained for another spec"),
                Err(e) => tracing::warn!("ignoring policy weights that do not decode: {e}"),
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to policy weights: {e}"))?;
        Ok(ActorPolicy {
            data_policy: rwm_actors::DataPolicy::for_task(&spec.task, envs, spec.act_dim(), spec.dt as f32, seed),
            latest,
            runner: None,
            act_dim: spec.act_dim(),
            version: 0,
            _subscriber: subscriber,
        })
    }

    /// Takes up newly received weights, if any.
    pub fn poll(&mut self) {
        let Some(w) = self.latest.lock().unwrap_or_else(|p| p.into_inner()).take() else { return };
        if w.version <= self.version {
            return;
        }
        match rwm_nets::policy::PolicyRunner::new(&w.architecture_json, &w.safetensors, false) {
            Ok(runner) => {
                self.runner = Some(runner);
                self.version = w.version;
            }
            Err(e) => tracing::warn!(version = w.version, "cannot run these policy weights: {e}"),
        }
    }

    /// What acts until the first weights are taken up (`scripted gait`, ...).
    pub fn data_policy_name(&self) -> &'static str {
        self.data_policy.name()
    }

    /// The policy version in use (0: the data-collection policy).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Actions `[envs, act_dim]` for policy observations `[envs, pobs_dim]`.
    pub fn act(&mut self, policy_obs: &[f32], actions: &mut [f32]) {
        let envs = actions.len() / self.act_dim.max(1);
        if let Some(runner) = &self.runner {
            match runner.act(policy_obs, envs) {
                Ok(a) if a.len() == actions.len() => {
                    actions.copy_from_slice(&a);
                    return;
                }
                Ok(a) => tracing::warn!("the policy returned {} actions, expected {}", a.len(), actions.len()),
                Err(e) => tracing::warn!("the policy failed: {e}"),
            }
            self.runner = None;
        }
        self.data_policy.act(policy_obs, actions);
    }
}
