//! What an actor runs: the latest policy weights it received on `weights/policy`,
//! or the task's exploration until the first ones arrive (random joint-space commands for
//! `arm_reach`, smooth random actions otherwise).
use std::sync::{Arc, Mutex};

use rwm_protocol::{Keys, RobotSpec, Weights, Wire};
use zenoh::Wait;

/// Actions before there is a policy.
enum Explorer {
    /// Smooth random actions (every task but the arm's).
    Smooth(Box<rwm_actors::Exploration>),
    /// Random joint-space commands tracked by PD (`arm_reach`).
    Reach(rwm_actors::ReachExploration),
}

impl Explorer {
    fn for_task(task: &str, envs: usize, act_dim: usize, dt: f32, seed: u64) -> Self {
        if task == "arm_reach" {
            let config = rwm_actors::ReachExplorationConfig::default();
            return Explorer::Reach(rwm_actors::ReachExploration::new(config, envs, act_dim, dt, seed));
        }
        let config = rwm_actors::ExplorationConfig::default();
        Explorer::Smooth(Box::new(rwm_actors::Exploration::new(config, envs, act_dim, dt, seed)))
    }

    fn act(&mut self, actions: &mut [f32]) {
        match self {
            Explorer::Smooth(e) => e.act(actions),
            Explorer::Reach(e) => e.act(actions),
        }
    }
}

/// The actor's controller.
pub struct ActorPolicy {
    exploration: Explorer,
    latest: Arc<Mutex<Option<Weights>>>,
    runner: Option<rwm_nets::policy::PolicyRunner>,
    act_dim: usize,
    version: u64,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl ActorPolicy {
    /// Exploration for `envs` environments, listening for policy weights.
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
            exploration: Explorer::for_task(&spec.task, envs, spec.act_dim(), spec.dt as f32, seed),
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

    /// The policy version in use (0: exploration).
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
        self.exploration.act(actions);
    }
}
