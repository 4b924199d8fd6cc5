//! MBPO-PPO: the learner's core loop (paper Algorithm 1; SPEC sections 1, 6).
//!
//! Holds the replay buffer D, the world model p and the policy pi:
//! 1. real transitions from the actors go into D ([`Mbpo::add_transitions`]);
//! 2. p is trained on windows of D with dual-autoregressive training
//!    ([`Mbpo::train_world_model`]);
//! 3. imaginers ask for start histories sampled from D ([`Mbpo::contexts`]);
//! 4. they send back rollouts of pi inside p ([`Mbpo::add_rollout`]): a rollout made
//!    with an older policy version than the current one is stale (PPO is on-policy)
//!    and dropped, counted;
//! 5. once enough fresh rollouts are in, pi is updated with PPO ([`Mbpo::update_policy`])
//!    and its version rises. Repeat.
//!
//! Nothing here knows of zenoh: the learner process feeds it and publishes what it makes.
use std::path::{Path, PathBuf};

use anyhow::Context;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rwm_nets::policy::PolicyConfig;
use rwm_nets::world_model::WorldModelConfig;
use rwm_protocol::{Contexts, RobotSpec, Rollout, TransitionBatch, Weights};
use serde::{Deserialize, Serialize};

use crate::ppo::{Ppo, PpoConfig, RolloutBatch, UpdateStats};
use crate::replay::ReplayBuffer;
use crate::world_model_training::{TrainConfig, TrainStats, WorldModelTrainer};

/// MBPO-PPO settings. Defaults are the demo's: small networks that learn the swing-up
/// tasks in minutes on 2 CPU cores; the paper's values are in the field docs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MbpoConfig {
    /// Replay capacity in transitions (default: 1,000,000).
    pub replay_capacity: usize,
    /// World-model training (M, N, alpha, lr, batch, loss; paper: M 32, N 8, batch 1024, lr 1e-4).
    pub world_model: TrainConfig,
    /// GRU hidden units (paper: 256; default: 64).
    pub gru_hidden: usize,
    /// GRU layers (paper: 2; default: 1).
    pub gru_layers: usize,
    /// Head hidden units (paper: 128; default: 64).
    pub head_hidden: usize,
    /// Policy and value hidden layers (paper: 128, 128, 128; default: 64, 64, which
    /// learned the swing-up in 286 s where 128 x 3 needed 329-482 s, PPO being most of
    /// the learner's time on one core).
    pub policy_hidden: Vec<usize>,
    /// Initial policy std (default: 1.0).
    pub policy_init_std: f64,
    /// PPO settings (paper values by default).
    pub ppo: PpoConfig,
    /// Real transitions in D before the world model trains (default: 10,000).
    pub min_transitions: usize,
    /// World-model steps before the first policy is published (default: 300).
    pub warmup_model_steps: u64,
    /// Publish the world model every this many training steps (default: 50).
    pub publish_model_every: u64,
    /// Fresh rollouts per PPO update (default: 2, one per imaginer of the default pool).
    /// While fewer imaginers are alive ([`Mbpo::set_live_imaginers`]), one per live imaginer.
    pub rollouts_per_update: usize,
    /// Accept rollouts made with a policy up to this many versions older than the
    /// current one (default: 0, strictly on-policy). PPO's ratio uses the log-probabilities
    /// stored with the rollout, so a lag of 1 keeps the imaginers' in-flight work; on the
    /// swing-up it made training collapse in our runs, so it is off by default.
    pub max_policy_lag: u64,
    /// Recompute the world model's normalization when D has grown this many times since
    /// the last time (default: 2.0; the statistics are otherwise fixed, as in the release).
    pub renormalize_growth: f64,
    /// Seed of the sampling RNG.
    pub seed: u64,
}

impl Default for MbpoConfig {
    fn default() -> Self {
        MbpoConfig {
            replay_capacity: 1_000_000,
            world_model: TrainConfig::default(),
            gru_hidden: 64,
            gru_layers: 1,
            head_hidden: 64,
            policy_hidden: vec![64, 64],
            policy_init_std: 1.0,
            ppo: PpoConfig::default(),
            min_transitions: 10_000,
            warmup_model_steps: 300,
            publish_model_every: 50,
            rollouts_per_update: 2,
            max_policy_lag: 0,
            renormalize_growth: 2.0,
            seed: 0,
        }
    }
}

/// A PPO update (if one was due) and the world-model steps made beside it.
pub type UpdateBesideModel = (Option<(UpdateStats, RolloutSummary)>, Vec<TrainStats>);

/// What became of a rollout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RolloutVerdict {
    /// Made with the current policy: kept for the next update.
    Accepted,
    /// Made with an older policy version: dropped.
    Stale,
    /// Its shape does not fit the policy: dropped.
    Invalid,
}

/// Counters that survive a restart (the checkpoint manifest).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Counters {
    /// Current policy version (0: none published yet).
    pub policy_version: u64,
    /// Current world-model version (0: none published yet).
    pub model_version: u64,
    /// Real transitions received.
    pub real_transitions: u64,
    /// Imagined transitions trained on.
    pub imagined_transitions: u64,
    /// Rollouts dropped as stale.
    pub stale_rollouts: u64,
    /// PPO updates done.
    pub policy_updates: u64,
    /// Replay size at the last normalization.
    pub normalized_at: u64,
}

/// Averages of the rollouts one PPO update trained on.
#[derive(Debug, Clone, Default)]
pub struct RolloutSummary {
    /// Mean imagined reward per step.
    pub mean_reward: f64,
    /// Imagined transitions.
    pub transitions: usize,
}

/// The learner's state: D, p, pi and their versions.
pub struct Mbpo {
    cfg: MbpoConfig,
    spec: RobotSpec,
    replay: ReplayBuffer,
    trainer: WorldModelTrainer,
    ppo: Ppo,
    pending: Vec<Rollout>,
    counters: Counters,
    rng: StdRng,
    live_imaginers: Option<usize>,
    /// Model training steps when p was last published.
    published_at_step: u64,
}

impl Mbpo {
    /// A fresh learner for the cluster's `spec`.
    pub fn new(cfg: MbpoConfig, spec: &RobotSpec) -> anyhow::Result<Self> {
        let contact_indices: Vec<usize> = spec.contact_indices.iter().map(|&i| i as usize).collect();
        let mut model = WorldModelConfig::new(spec.obs_dim(), spec.act_dim(), spec.priv_dim(), contact_indices);
        model.gru_hidden = cfg.gru_hidden;
        model.gru_layers = cfg.gru_layers;
        model.head_hidden = cfg.head_hidden;
        let trainer = WorldModelTrainer::new(cfg.world_model.clone(), model, tch::Device::Cpu)?;
        let mut policy = PolicyConfig::new(spec.policy_obs_dim(), spec.act_dim());
        policy.hidden.clone_from(&cfg.policy_hidden);
        policy.init_std = cfg.policy_init_std;
        let ppo = Ppo::new(&policy, &cfg.ppo)?;
        Ok(Mbpo {
            replay: ReplayBuffer::new(cfg.replay_capacity),
            rng: StdRng::seed_from_u64(cfg.seed),
            cfg,
            spec: spec.clone(),
            trainer,
            ppo,
            pending: Vec::new(),
            counters: Counters::default(),
            live_imaginers: None,
            published_at_step: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &MbpoConfig {
        &self.cfg
    }
    /// Versions and counts.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }
    /// The replay buffer D.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }
    /// The PPO learner (policy, optimizer).
    pub fn ppo(&self) -> &Ppo {
        &self.ppo
    }
    /// The world-model trainer.
    pub fn trainer(&self) -> &WorldModelTrainer {
        &self.trainer
    }

    /// Step 1: real transitions into D.
    pub fn add_transitions(&mut self, batch: &TransitionBatch) -> anyhow::Result<usize> {
        let n = self.replay.add_batch(batch, self.spec.obs_dim(), self.spec.act_dim(), self.spec.priv_dim())?;
        self.counters.real_transitions += n as u64;
        Ok(n)
    }

    /// Whether D holds enough to train the world model.
    pub fn has_enough_data(&self) -> bool {
        self.replay.transitions() >= self.cfg.min_transitions
            && self.replay.windows_available(self.cfg.world_model.window_len()) > 0
    }

    /// Step 2: one dual-autoregressive training step of p, if D holds enough data.
    pub fn train_world_model(&mut self) -> anyhow::Result<Option<TrainStats>> {
        if !self.prepare_model_training()? {
            return Ok(None);
        }
        let windows =
            self.replay.sample_windows(self.cfg.world_model.batch, self.cfg.world_model.window_len(), &mut self.rng)?;
        Ok(Some(self.trainer.train_step(&windows)?))
    }

    /// Whether p can train now; renormalizes it first when D has grown enough.
    fn prepare_model_training(&mut self) -> anyhow::Result<bool> {
        if !self.has_enough_data() {
            return Ok(false);
        }
        let size = self.replay.transitions() as u64;
        if self.counters.normalized_at == 0
            || size as f64 >= self.counters.normalized_at as f64 * self.cfg.renormalize_growth
        {
            self.trainer.set_normalization_from(&self.replay)?;
            self.counters.normalized_at = size;
        }
        Ok(true)
    }

    /// Held-out-style check of p on fresh windows from D (no gradient): the relative
    /// error and calibration the dashboard shows.
    pub fn evaluate_world_model(&mut self, windows: usize) -> anyhow::Result<Option<TrainStats>> {
        if !self.has_enough_data() {
            return Ok(None);
        }
        let w = self.replay.sample_windows(windows, self.cfg.world_model.window_len(), &mut self.rng)?;
        Ok(Some(self.trainer.evaluate(&w)?))
    }

    /// Training steps of p so far.
    pub fn model_steps(&self) -> u64 {
        self.trainer.steps()
    }

    /// Whether p is due for publication (and the version to publish it under).
    pub fn model_due(&self) -> bool {
        let s = self.trainer.steps();
        s >= self.cfg.warmup_model_steps.min(self.cfg.publish_model_every)
            && (self.counters.model_version == 0 || s >= self.published_at_step + self.cfg.publish_model_every)
    }

    /// The world-model weights under a new version.
    pub fn publish_model(&mut self) -> anyhow::Result<Weights> {
        self.counters.model_version += 1;
        self.published_at_step = self.trainer.steps();
        self.model_weights()
    }

    /// The current world-model weights message.
    pub fn model_weights(&self) -> anyhow::Result<Weights> {
        Ok(Weights {
            protocol_version: rwm_protocol::PROTOCOL_VERSION,
            kind: "world_model".into(),
            version: self.counters.model_version,
            spec_digest: rwm_protocol::spec::spec_digest(&self.spec),
            architecture_json: self.trainer.config_json(),
            safetensors: self.trainer.weights_bytes()?,
        })
    }

    /// Whether the first policy may go out: p has trained long enough to be worth imagining in.
    pub fn policy_due(&self) -> bool {
        self.counters.policy_version == 0 && self.trainer.steps() >= self.cfg.warmup_model_steps
    }

    /// The policy weights under a new version (the first one, or after an update).
    pub fn publish_policy(&mut self) -> anyhow::Result<Weights> {
        self.counters.policy_version += 1;
        let oldest = self.counters.policy_version.saturating_sub(self.cfg.max_policy_lag);
        let before = self.pending.len();
        self.pending.retain(|r| r.policy_version >= oldest);
        self.counters.stale_rollouts += (before - self.pending.len()) as u64;
        self.policy_weights()
    }

    /// The current policy weights message.
    pub fn policy_weights(&self) -> anyhow::Result<Weights> {
        Ok(Weights {
            protocol_version: rwm_protocol::PROTOCOL_VERSION,
            kind: "policy".into(),
            version: self.counters.policy_version,
            spec_digest: rwm_protocol::spec::spec_digest(&self.spec),
            architecture_json: self.ppo.config_json(),
            safetensors: self.ppo.weights_bytes()?,
        })
    }

    /// Step 3: `count` start histories of `history` steps sampled from D.
    pub fn contexts(&mut self, count: usize, history: usize) -> anyhow::Result<Contexts> {
        let mut c = self.replay.sample_contexts(count, history, &mut self.rng)?;
        c.model_version = self.counters.model_version;
        Ok(c)
    }

    /// Step 4: an imagined rollout from an imaginer (stale when older than
    /// `max_policy_lag` versions).
    pub fn add_rollout(&mut self, rollout: Rollout) -> RolloutVerdict {
        let current = self.counters.policy_version;
        if current == 0
            || rollout.policy_version > current
            || rollout.policy_version + self.cfg.max_policy_lag < current
        {
            self.counters.stale_rollouts += 1;
            return RolloutVerdict::Stale;
        }
        if !self.fits(&rollout) {
            return RolloutVerdict::Invalid;
        }
        self.pending.push(rollout);
        RolloutVerdict::Accepted
    }

    /// Whether every column of `r` has its `[T, E, ...]` length, its values are finite, and
    /// its T is that of the rollouts already pending (they are trained on side by side).
    fn fits(&self, r: &Rollout) -> bool {
        let (t, e) = (r.steps as usize, r.envs as usize);
        let (p, a) = (self.spec.policy_obs_dim(), self.spec.act_dim());
        let n = t.saturating_mul(e);
        let lengths = [
            (r.policy_obs.len(), n.saturating_mul(p)),
            (r.action.len(), n.saturating_mul(a)),
            (r.log_prob.len(), n),
            (r.value.len(), n),
            (r.reward.len(), n),
            (r.terminated.len(), n),
            (r.truncated.len(), n),
            (r.timeout_value.len(), n),
            (r.last_policy_obs.len(), e.saturating_mul(p)),
        ];
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        n > 0
            && lengths.iter().all(|(got, want)| got == want)
            && self.pending.first().is_none_or(|first| first.steps == r.steps)
            && [&r.policy_obs, &r.action, &r.log_prob, &r.value, &r.reward, &r.timeout_value].iter().all(|v| finite(v))
    }

    /// Tells how many imaginers are alive: an update then needs one fresh rollout per live
    /// imaginer, at most [`MbpoConfig::rollouts_per_update`], so that a pool that lost a
    /// worker (each worker makes one rollout per policy version) goes on without waiting.
    pub fn set_live_imaginers(&mut self, count: usize) {
        self.live_imaginers = Some(count);
    }

    /// Fresh rollouts the next PPO update waits for.
    pub fn rollouts_needed(&self) -> usize {
        let wanted = self.cfg.rollouts_per_update.max(1);
        self.live_imaginers.map_or(wanted, |live| wanted.min(live.max(1)))
    }

    /// Whether enough fresh rollouts are in for a PPO update.
    pub fn update_due(&self) -> bool {
        self.pending.len() >= self.rollouts_needed()
    }

    /// Step 5: PPO on the pending rollouts; the caller publishes [`Self::publish_policy`].
    pub fn update_policy(&mut self) -> anyhow::Result<Option<(UpdateStats, RolloutSummary)>> {
        let Some((batch, summary)) = self.take_due_batch()? else {
            return Ok(None);
        };
        let stats = self.ppo.update(&batch)?;
        self.count_update(batch.len());
        Ok(Some((stats, summary)))
    }

    /// The pending rollouts as one PPO batch with their averages, if an update is due.
    fn take_due_batch(&mut self) -> anyhow::Result<Option<(RolloutBatch, RolloutSummary)>> {
        if !self.update_due() {
            return Ok(None);
        }
        let rollouts = std::mem::take(&mut self.pending);
        let batch = self.to_batch(&rollouts)?;
        let summary = RolloutSummary {
            mean_reward: batch.rewards.iter().map(|&r| r as f64).sum::<f64>() / batch.rewards.len().max(1) as f64,
            transitions: batch.len(),
        };
        Ok(Some((batch, summary)))
    }

    /// Counts a finished update on `transitions` imagined transitions.
    fn count_update(&mut self, transitions: usize) {
        self.counters.imagined_transitions += transitions as u64;
        self.counters.policy_updates += 1;
    }

    /// Step 5 with step 2 beside it: the PPO update runs on a second thread while this
    /// one trains p, step after step, until the update is done (at most `max_model_steps`
    /// steps). Between updates the imaginers have the second core; during one they wait
    /// for the new policy, and the world model gets that core instead. The update is the
    /// one [`Self::update_policy`] makes, the model steps those [`Self::train_world_model`]
    /// makes (libtorch's random draws of the two interleave, so a run is not bit-for-bit
    /// repeatable; the tests use the sequential pair).
    pub fn update_policy_beside_model_training(&mut self, max_model_steps: usize) -> anyhow::Result<UpdateBesideModel> {
        let Some((batch, summary)) = self.take_due_batch()? else {
            return Ok((None, Vec::new()));
        };
        let trains = self.prepare_model_training()?;
        let Mbpo { ppo, trainer, replay, rng, cfg, .. } = self;
        let (stats, model_steps) = std::thread::scope(|scope| -> anyhow::Result<_> {
            let update = scope.spawn(|| ppo.update(&batch));
            let mut steps = Vec::new();
            while trains && steps.len() < max_model_steps && !update.is_finished() {
                let windows = replay.sample_windows(cfg.world_model.batch, cfg.world_model.window_len(), rng)?;
                steps.push(trainer.train_step(&windows)?);
            }
            let stats = update.join().map_err(|_| anyhow::anyhow!("the PPO update thread panicked"))??;
            Ok((stats, steps))
        })?;
        self.count_update(batch.len());
        Ok((Some((stats, summary)), model_steps))
    }

    /// Rollouts side by side: `[T, E1 + E2 + ..., ...]` (all have the same T).
    fn to_batch(&self, rollouts: &[Rollout]) -> anyhow::Result<RolloutBatch> {
        let (p, a) = (self.spec.policy_obs_dim(), self.spec.act_dim());
        let steps = rollouts[0].steps as usize;
        anyhow::ensure!(rollouts.iter().all(|r| r.steps as usize == steps), "rollouts of different lengths");
        let envs: usize = rollouts.iter().map(|r| r.envs as usize).sum();
        let mut b = RolloutBatch { steps, envs, obs_dim: p, act_dim: a, ..Default::default() };
        for t in 0..steps {
            for r in rollouts {
                let e = r.envs as usize;
                let row = |w: usize| t * e * w..(t + 1) * e * w;
                b.policy_obs.extend_from_slice(&r.policy_obs[row(p)]);
                b.actions.extend_from_slice(&r.action[row(a)]);
                b.log_probs.extend_from_slice(&r.log_prob[row(1)]);
                b.values.extend_from_slice(&r.value[row(1)]);
                b.rewards.extend_from_slice(&r.reward[row(1)]);
                b.terminated.extend_from_slice(&r.terminated[row(1)]);
                b.truncated.extend_from_slice(&r.truncated[row(1)]);
                b.timeout_values.extend_from_slice(&r.timeout_value[row(1)]);
            }
        }
        // An imagined rollout ends every environment at its last step (time-out or
        // termination), and the imaginer has bootstrapped time-outs with V(o_T) in
        // `timeout_value`: V(o_T) is computed once, there, and carried over here.
        let last_row = (steps - 1) * envs;
        b.last_values = b.timeout_values[last_row..last_row + envs].to_vec();
        Ok(b)
    }

    /// Writes a checkpoint `dir/ckpt-<policy version>-<model version>/` (world model with
    /// its optimizer, policy, manifest.json with the counters) and returns it.
    pub fn save_checkpoint(&self, dir: &Path) -> anyhow::Result<PathBuf> {
        let c = &self.counters;
        let path = dir.join(format!("ckpt-{:06}-{:06}", c.policy_version, c.model_version));
        let tmp = path.with_extension("partial");
        let _ = std::fs::remove_dir_all(&tmp);
        self.trainer.save(&tmp.join("world_model"))?;
        self.ppo.save(&tmp.join("policy"))?;
        let manifest = serde_json::json!({ "counters": c, "config": self.cfg, "spec_digest": rwm_protocol::spec::spec_digest(&self.spec) });
        std::fs::write(tmp.join("manifest.json"), serde_json::to_string_pretty(&manifest)?)?;
        let _ = std::fs::remove_dir_all(&path);
        std::fs::rename(&tmp, &path).with_context(|| format!("finishing checkpoint {}", path.display()))?;
        Ok(path)
    }

    /// The newest complete checkpoint under `dir`, if any.
    pub fn latest_checkpoint(dir: &Path) -> Option<PathBuf> {
        let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
            .ok()?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("manifest.json").exists() && p.extension().is_none())
            .collect();
        found.sort_by_key(|p| std::fs::metadata(p.join("manifest.json")).and_then(|m| m.modified()).ok());
        found.pop()
    }

    /// Resumes from a checkpoint: networks, optimizers, versions and counters. D starts
    /// empty (the MCAP logs are the dataset; the learner refills from new transitions).
    pub fn load_checkpoint(path: &Path, spec: &RobotSpec) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path.join("manifest.json"))
            .with_context(|| format!("reading {}", path.join("manifest.json").display()))?;
        let manifest: serde_json::Value = serde_json::from_str(&text)?;
        let digest = rwm_protocol::spec::spec_digest(spec);
        anyhow::ensure!(
            manifest["spec_digest"] == digest.as_str(),
            "checkpoint {} was trained for another robot/task spec; start with a fresh --checkpoint-dir",
            path.display()
        );
        let cfg: MbpoConfig = serde_json::from_value(manifest["config"].clone())?;
        let counters: Counters = serde_json::from_value(manifest["counters"].clone())?;
        let mut m = Mbpo::new(cfg, spec)?;
        m.trainer = WorldModelTrainer::load(&path.join("world_model"), tch::Device::Cpu)?;
        m.ppo = Ppo::load(&path.join("policy"))?;
        m.counters = counters;
        Ok(m)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rwm_protocol::VectorLayout;

    /// o 2, a 1, no privileged state; the policy sees o.
    fn spec() -> RobotSpec {
        let layout = |dim| Some(VectorLayout { fields: vec![], dim });
        RobotSpec {
            observation: layout(2),
            action: layout(1),
            privileged: layout(0),
            policy_observation: layout(2),
            command: layout(0),
            ..Default::default()
        }
    }

    /// 4 environments x 100 steps of a damped oscillator driven by a sine.
    fn transitions() -> TransitionBatch {
        let mut b = TransitionBatch { actor_id: "a".into(), ..Default::default() };
        for env in 0..4u32 {
            let (mut x, mut v) = (env as f32 * 0.1, 0.0f32);
            for t in 0..100u32 {
                let a = (t as f32 * 0.2 + env as f32).sin();
                b.count += 1;
                b.env.push(env);
                b.episode.push(0);
                b.step.push(t);
                b.obs.extend([x, v]);
                b.action.push(a);
                b.reward.push(0.0);
                v += 0.05 * (a - x - 0.1 * v);
                x += 0.05 * v;
                b.next_obs.extend([x, v]);
                b.terminated.push(false);
                b.truncated.push(false);
            }
        }
        b
    }

    fn rollout(version: u64, envs: usize, steps: usize) -> Rollout {
        let n = envs * steps;
        Rollout {
            policy_version: version,
            envs: envs as u32,
            steps: steps as u32,
            policy_obs: (0..n * 2).map(|i| (i as f32 * 0.37).sin()).collect(),
            action: (0..n).map(|i| (i as f32 * 0.11).cos()).collect(),
            log_prob: vec![-1.0; n],
            value: vec![0.0; n],
            reward: (0..n).map(|i| (i % 7) as f32 * 0.1).collect(),
            terminated: vec![false; n],
            truncated: vec![false; n],
            timeout_value: vec![0.0; n],
            last_policy_obs: vec![0.1; envs * 2],
            ..Default::default()
        }
    }

    /// The PPO update beside model training counts and publishes like the sequential
    /// one, trains the world model meanwhile, and waits for the update to finish.
    #[test]
    fn the_update_beside_model_training_does_both() {
        tch::manual_seed(0);
        let cfg = MbpoConfig {
            min_transitions: 100,
            gru_hidden: 16,
            head_hidden: 16,
            rollouts_per_update: 1,
            ..MbpoConfig::default()
        };
        let mut m = Mbpo::new(cfg, &spec()).unwrap();
        m.add_transitions(&transitions()).unwrap();
        assert!(m.has_enough_data());
        let first = m.publish_policy().unwrap();
        assert_eq!(first.version, 1);
        let before = m.ppo().weights_bytes().unwrap();
        assert_eq!(m.add_rollout(rollout(1, 64, 16)), RolloutVerdict::Accepted);
        let (update, model_steps) = m.update_policy_beside_model_training(1000).unwrap();
        let (_, summary) = update.expect("an update was due");
        assert_eq!(summary.transitions, 64 * 16);
        assert!(!model_steps.is_empty() && model_steps.len() < 1000, "{} model steps", model_steps.len());
        assert!(model_steps.iter().all(|s| s.loss.is_finite()));
        assert_eq!(m.model_steps(), model_steps.len() as u64);
        assert_ne!(m.ppo().weights_bytes().unwrap(), before, "PPO changed the policy");
        let c = m.counters();
        assert_eq!((c.policy_updates, c.imagined_transitions), (1, 64 * 16));
        // Nothing pending: no update, no model steps.
        let (none, steps) = m.update_policy_beside_model_training(1000).unwrap();
        assert!(none.is_none() && steps.is_empty());
    }
}
