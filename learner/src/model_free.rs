//! The model-free baseline: PPO directly on the simulator ("PPO (high-fidelity
//! sim)", paper Table 1 right column), for any built-in robot and task, and
//! its periodic evaluation in the true simulator ([`crate::policy_eval`]).
//!
//! Data flow per iteration: E simulated environments ([`rwm_actors::robot_by_name`]) ->
//! T steps of sampled actions ([`collect_rollout`], which also bootstraps time-outs with
//! V of the final observation) -> [`RolloutBatch`] -> [`Ppo::update`] ->
//! [`IterationReport`] to the caller's hook (and every `eval_every` iterations an
//! [`evaluate_policy`] run of the deterministic policy in a separate, freshly seeded
//! simulator).
//!
//! Besides the episode returns, every iteration reports the mean of each reward term per
//! transition (e.g. `track_lin_vel_xy` for a velocity-tracking task). Rows carry only the
//! summed reward, so [`RewardMirror`] recomputes the terms with the task's own
//! [`rwm_actors::Task::reward`] and a per-environment reward state that it resets exactly
//! when the simulator does (at every episode end); the terms then equal the simulator's.
//!
//! The environments step on `sim_threads` OS threads ([`VecEnv::set_threads`]); results do
//! not depend on the number of threads.
//!
//! The same PPO settings serve MBPO-PPO inside the world model; only the source of the
//! rollouts differs.

use std::collections::VecDeque;
use std::time::Instant;

use rwm_actors::{
    robot_with_binding, ActorError, RewardState, Robot, RobotError, SimTask, StepBatch, Transition, VecEnv,
};
use rwm_nets::device::DeviceChoice;
use rwm_nets::policy::PolicyConfig;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::policy_eval::{evaluate_policy, EvalError, PolicyEvalConfig, PolicyEvaluation};
use crate::ppo::{Ppo, PpoConfig, PpoError, RolloutBatch, UpdateStats};

/// Errors of the baseline.
#[derive(Debug, thiserror::Error)]
pub enum ModelFreeError {
    /// The robot or task could not be built.
    #[error(transparent)]
    Actor(#[from] ActorError),
    /// A simulator step failed.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// PPO failed.
    #[error(transparent)]
    Ppo(#[from] PpoError),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A setting that cannot work.
    #[error("model-free config: {0}")]
    Config(String),
    /// The evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
}

/// Settings of the model-free baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ModelFreeConfig {
    /// Built-in robot name or URDF path (default: `pendulum`).
    pub robot: String,
    /// Task; `None`: the robot's default task (default: `None`).
    pub task: Option<String>,
    /// The task's roles on the robot's own names (default: none: the task's names).
    #[serde(skip)]
    pub binding: Option<rwm_actors::RobotBinding>,
    /// Parallel environments E (default: 128).
    pub envs: usize,
    /// Steps per environment per iteration T (default: 24, rsl_rl's legged default).
    pub steps_per_iteration: usize,
    /// Stop after this many iterations (default: no limit but the budget).
    pub iterations: usize,
    /// Stop once this much wall time has passed, in seconds (default: 900).
    pub budget_seconds: Option<f64>,
    /// Hidden sizes of actor and critic (default: 128, 128, 128).
    pub hidden: Vec<usize>,
    /// Initial action standard deviation (default: 1.0).
    pub init_std: f64,
    /// Factor on the actor's initial output layer (default: 1.0; see
    /// [`PolicyConfig::actor_output_gain`]).
    pub actor_output_gain: f64,
    /// PPO settings (default: the paper's).
    pub ppo: PpoConfig,
    /// Seed of the simulator and of libtorch (default: 0).
    pub seed: u64,
    /// Simulator threads (default: 0, every core this process may use).
    pub sim_threads: usize,
    /// libtorch threads for the PPO update, during which the simulator threads are idle
    /// (default: 0, as many as `sim_threads`); sampling actions keeps the caller's setting.
    pub update_threads: usize,
    /// Run [`evaluate_policy`] every this many iterations, and after the last; 0: never
    /// (default: 0).
    pub eval_every: usize,
    /// The evaluation's settings.
    pub eval: PolicyEvalConfig,
    /// Stop early once an evaluation's score reaches this (default: none).
    pub stop_at_success: Option<f64>,
    /// Where the actor-critic computes (default: auto, CUDA when libtorch sees a GPU).
    pub device: DeviceChoice,
    /// Save the PPO checkpoint here after every periodic evaluation, so that a run stopped
    /// midway keeps its last evaluated policy (default: none).
    pub checkpoint: Option<std::path::PathBuf>,
}

impl Default for ModelFreeConfig {
    fn default() -> Self {
        Self {
            robot: "pendulum".into(),
            task: None,
            binding: None,
            envs: 128,
            steps_per_iteration: 24,
            iterations: usize::MAX,
            budget_seconds: Some(900.0),
            hidden: vec![128, 128, 128],
            init_std: 1.0,
            actor_output_gain: 1.0,
            ppo: PpoConfig::default(),
            seed: 0,
            sim_threads: 0,
            update_threads: 0,
            eval_every: 0,
            eval: PolicyEvalConfig::default(),
            stop_at_success: None,
            device: DeviceChoice::Auto,
            checkpoint: None,
        }
    }
}

/// What one training iteration did (CleanRL's `charts/…` and `losses/…`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationReport {
    /// Iteration index, from 0.
    pub iteration: usize,
    /// Real transitions used so far (`charts/global_step`).
    pub transitions: u64,
    /// Wall time since the start, in seconds, evaluations excluded.
    pub wall_s: f64,
    /// Wall time spent in evaluations so far, in seconds.
    pub eval_s: f64,
    /// Wall time spent collecting rollouts (simulator and policy sampling) so far, in seconds.
    pub rollout_s: f64,
    /// Wall time spent in PPO updates so far, in seconds.
    pub update_s: f64,
    /// Mean undiscounted return of the last E finished episodes (`charts/episodic_return`);
    /// `None` before any episode finished.
    pub mean_episode_return: Option<f64>,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Mean length in control steps of the last E finished episodes; `None` before any
    /// episode finished.
    pub mean_episode_length: Option<f64>,
    /// Mean reward per transition of this iteration's rollout.
    pub mean_step_reward: f64,
    /// Mean of each reward term per transition of this iteration's rollout (weighted and
    /// times dt, as in [`rwm_actors::task::RewardOutput::terms`]), in the task's term order.
    pub reward_terms: Vec<TermMean>,
    /// PPO statistics of this iteration's update.
    pub update: UpdateStats,
    /// This iteration's evaluation, if one ran.
    pub eval: Option<PolicyEvaluation>,
}

/// The mean of one reward term over a rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TermMean {
    /// Term name (`reward/<name>` in logs).
    pub name: String,
    /// Weight of the term ([`rwm_actors::task::RewardTerm::weight`]).
    pub(crate) weight: f64,
    /// Mean of dt * weight * value per transition.
    pub(crate) mean: f64,
    /// `mean / (dt * weight)`: the mean unweighted value per transition (for an
    /// exp(-err^2 / sigma) tracking term, the fraction of its maximum of 1); 0 for a
    /// weight of 0.
    pub mean_value: f64,
}

/// A policy trained by [`train`].
#[derive(Debug)]
pub struct TrainedPolicy {
    /// PPO with the final policy (publish with `weights_bytes` / `config_json`).
    pub ppo: Ppo,
    /// The last iteration's report.
    pub last: Option<IterationReport>,
    /// The best evaluation seen, if any ran.
    pub best_eval: Option<PolicyEvaluation>,
}

/// Undiscounted returns and lengths of finished episodes, per environment.
#[derive(Debug)]
struct EpisodeTracker {
    running: Vec<f64>,
    lengths: Vec<u64>,
    /// (return, length) of the last `window` finished episodes.
    recent: VecDeque<(f64, u64)>,
    window: usize,
    finished: u64,
}

impl EpisodeTracker {
    fn new(envs: usize) -> Self {
        Self {
            running: vec![0.0; envs],
            lengths: vec![0; envs],
            recent: VecDeque::new(),
            window: envs.max(1),
            finished: 0,
        }
    }

    fn record(&mut self, env: usize, reward: f32, done: bool) {
        self.running[env] += f64::from(reward);
        self.lengths[env] += 1;
        if done {
            if self.recent.len() == self.window {
                self.recent.pop_front();
            }
            self.recent.push_back((self.running[env], self.lengths[env]));
            self.running[env] = 0.0;
            self.lengths[env] = 0;
            self.finished += 1;
        }
    }

    fn mean(&self) -> Option<f64> {
        (!self.recent.is_empty()).then(|| self.recent.iter().map(|r| r.0).sum::<f64>() / self.recent.len() as f64)
    }

    fn mean_length(&self) -> Option<f64> {
        (!self.recent.is_empty())
            .then(|| self.recent.iter().map(|r| r.1 as f64).sum::<f64>() / self.recent.len() as f64)
    }
}

/// Recomputes each row's reward terms with the task's reward function and a copy of every
/// environment's reward state (the rows hold only the sum).
#[derive(Debug)]
struct RewardMirror {
    states: Vec<RewardState>,
    /// Sums of `terms[i]` over the rollout. Shape: `[num_terms]`.
    sums: Vec<f64>,
    reward_sum: f64,
    rows: u64,
}

impl RewardMirror {
    fn new(env: &VecEnv) -> Self {
        let task = env.task();
        Self {
            states: (0..env.info().num_envs).map(|_| task.new_reward_state()).collect(),
            sums: vec![0.0; task.reward_terms().len()],
            reward_sum: 0.0,
            rows: 0,
        }
    }

    fn clear(&mut self) {
        self.sums.fill(0.0);
        (self.reward_sum, self.rows) = (0.0, 0);
    }

    /// Adds one row of environment `env`; a finished episode restarts its reward state, as
    /// the simulator does.
    fn record(&mut self, task: &dyn SimTask, env: usize, row: &Transition<'_>) {
        let out =
            task.reward(&mut self.states[env], row.obs, row.action, row.next_obs, row.next_privileged, row.command);
        for (sum, term) in self.sums.iter_mut().zip(out.terms) {
            *sum += f64::from(term);
        }
        self.reward_sum += f64::from(row.reward);
        self.rows += 1;
        if row.terminated || row.truncated {
            self.states[env] = task.new_reward_state();
        }
    }

    fn means(&self, task: &dyn SimTask) -> Vec<TermMean> {
        let n = self.rows.max(1) as f64;
        task.reward_terms()
            .iter()
            .zip(&self.sums)
            .map(|(term, sum)| {
                let mean = sum / n;
                let scale = task.dt() * f64::from(term.weight);
                TermMean {
                    name: term.name.to_string(),
                    weight: f64::from(term.weight),
                    mean,
                    mean_value: if scale == 0.0 { 0.0 } else { mean / scale },
                }
            })
            .collect()
    }
}

/// Collects T steps of every environment with sampled actions (rsl_rl's `act` +
/// `process_env_step`); time-outs get V(o_final) of the final policy observation, rebuilt
/// from the row's o_{t+1}, command and executed action.
fn collect_rollout(
    env: &mut VecEnv,
    ppo: &Ppo,
    steps: usize,
    tracker: &mut EpisodeTracker,
    mirror: &mut RewardMirror,
    scratch: &mut StepBatch,
    on_steps: &mut dyn FnMut(&StepBatch),
) -> Result<RolloutBatch, ModelFreeError> {
    let info = env.info().clone();
    let (e, o, a) = (info.num_envs, info.layouts.policy_observation.dim, info.layouts.action.dim);
    let n = steps * e;
    let mut batch = RolloutBatch {
        steps,
        envs: e,
        obs_dim: o,
        act_dim: a,
        policy_obs: Vec::with_capacity(n * o),
        actions: Vec::with_capacity(n * a),
        log_probs: Vec::with_capacity(n),
        values: Vec::with_capacity(n),
        rewards: Vec::with_capacity(n),
        terminated: Vec::with_capacity(n),
        truncated: Vec::with_capacity(n),
        timeout_values: vec![0.0; n],
        last_values: Vec::new(),
    };
    let mut final_obs = vec![0.0f32; o];
    for t in 0..steps {
        let obs = env.policy_observations().to_vec();
        let sample = ppo.act(&Tensor::from_slice(&obs).view([e as i64, o as i64]).to(ppo.device()));
        let actions: Vec<f32> = Vec::try_from(sample.actions.reshape([-1]))?;
        batch.policy_obs.extend_from_slice(&obs);
        batch.log_probs.extend(Vec::<f32>::try_from(&sample.log_prob)?);
        batch.values.extend(Vec::<f32>::try_from(&sample.value)?);
        // The environment clips a_t to [-1, 1]; PPO keeps the sample it was drawn as.
        scratch.clear();
        env.step(&actions, scratch)?;
        on_steps(scratch);
        batch.actions.extend_from_slice(&actions);

        let mut timed_out = Vec::new();
        for i in 0..e {
            let Some(row) = scratch.get(i) else { continue };
            batch.rewards.push(row.reward);
            batch.terminated.push(row.terminated);
            batch.truncated.push(row.truncated);
            tracker.record(i, row.reward, row.terminated || row.truncated);
            mirror.record(env.task(), i, &row);
            if row.truncated {
                env.task().policy_observation(row.next_obs, row.command, row.action, &mut final_obs);
                timed_out.push((i, final_obs.clone()));
            }
        }
        if !timed_out.is_empty() {
            let flat: Vec<f32> = timed_out.iter().flat_map(|(_, x)| x.iter().copied()).collect();
            let values =
                ppo.value(&Tensor::from_slice(&flat).view([timed_out.len() as i64, o as i64]).to(ppo.device()));
            let values: Vec<f32> = Vec::try_from(&values)?;
            for ((i, _), v) in timed_out.iter().zip(values) {
                batch.timeout_values[t * e + i] = v;
            }
        }
    }
    let last = Tensor::from_slice(env.policy_observations()).view([e as i64, o as i64]).to(ppo.device());
    batch.last_values = Vec::try_from(&ppo.value(&last))?;
    Ok(batch)
}

/// Trains a policy with PPO on the simulator; `on_iteration` sees every iteration's report.
pub fn train(
    cfg: &ModelFreeConfig,
    on_iteration: impl FnMut(&IterationReport),
) -> Result<TrainedPolicy, ModelFreeError> {
    train_recording(cfg, on_iteration, |_| {})
}

/// [`train`], and `on_steps` sees every simulator step's transitions (one row per
/// environment, as an actor would publish them): the data of a sequence of suboptimal
/// policies, which is what the paper pretrains RWM on (section A.4.3).
pub fn train_recording(
    cfg: &ModelFreeConfig,
    mut on_iteration: impl FnMut(&IterationReport),
    mut on_steps: impl FnMut(&StepBatch),
) -> Result<TrainedPolicy, ModelFreeError> {
    if cfg.envs == 0 || cfg.steps_per_iteration == 0 {
        return Err(ModelFreeError::Config(format!(
            "envs {} and steps_per_iteration {} must be at least 1",
            cfg.envs, cfg.steps_per_iteration
        )));
    }
    for (name, value) in [("init_std", cfg.init_std), ("actor_output_gain", cfg.actor_output_gain)] {
        if !(value.is_finite() && value > 0.0) {
            return Err(ModelFreeError::Config(format!(
                "{name} {value} must be a positive finite number (rsl_rl's default is 1.0)"
            )));
        }
    }
    tch::manual_seed(cfg.seed as i64);
    let mut env = robot_with_binding(&cfg.robot, cfg.task.as_deref(), cfg.binding.as_ref(), cfg.envs, cfg.seed)?;
    env.set_threads(cfg.sim_threads);
    let layouts = env.info().layouts.clone();
    let policy_config = PolicyConfig {
        hidden: cfg.hidden.clone(),
        init_std: cfg.init_std,
        actor_output_gain: cfg.actor_output_gain,
        ..PolicyConfig::new(layouts.policy_observation.dim, layouts.action.dim)
    };
    let device = cfg.device.resolve().map_err(|e| ModelFreeError::Config(e.to_string()))?;
    let mut ppo = Ppo::new(&policy_config, &cfg.ppo, device)?;
    let mut tracker = EpisodeTracker::new(cfg.envs);
    let mut mirror = RewardMirror::new(&env);
    let mut scratch = StepBatch::new(&layouts);
    let start = Instant::now();
    let mut eval_s = 0.0;
    let (mut rollout_s, mut update_s) = (0.0, 0.0);
    let mut last = None;
    let mut best_eval: Option<PolicyEvaluation> = None;

    for iteration in 0..cfg.iterations {
        mirror.clear();
        let t0 = Instant::now();
        let batch = collect_rollout(
            &mut env,
            &ppo,
            cfg.steps_per_iteration,
            &mut tracker,
            &mut mirror,
            &mut scratch,
            &mut on_steps,
        )?;
        let t1 = Instant::now();
        let sampling_threads = tch::get_num_threads();
        tch::set_num_threads(match cfg.update_threads {
            0 => env.threads(),
            n => n,
        } as i32);
        let update = ppo.update(&batch);
        tch::set_num_threads(sampling_threads);
        let update = update?;
        rollout_s += (t1 - t0).as_secs_f64();
        update_s += t1.elapsed().as_secs_f64();

        let is_last = iteration + 1 == cfg.iterations
            || cfg.budget_seconds.is_some_and(|b| start.elapsed().as_secs_f64() - eval_s >= b);
        let eval_now = cfg.eval_every > 0 && ((iteration + 1) % cfg.eval_every == 0 || is_last);
        let eval = if eval_now {
            let t0 = Instant::now();
            let report =
                evaluate_policy(&cfg.robot, cfg.task.as_deref(), cfg.binding.as_ref(), ppo.policy(), &cfg.eval)?;
            if let Some(dir) = &cfg.checkpoint {
                ppo.save(dir)?;
            }
            eval_s += t0.elapsed().as_secs_f64();
            Some(report)
        } else {
            None
        };
        if let Some(e) = &eval {
            if best_eval.as_ref().is_none_or(|b| e.score > b.score) {
                best_eval = Some(e.clone());
            }
        }
        let report = IterationReport {
            iteration,
            transitions: ((iteration + 1) * cfg.steps_per_iteration * cfg.envs) as u64,
            wall_s: start.elapsed().as_secs_f64() - eval_s,
            eval_s,
            rollout_s,
            update_s,
            mean_episode_return: tracker.mean(),
            episodes: tracker.finished,
            mean_episode_length: tracker.mean_length(),
            mean_step_reward: mirror.reward_sum / mirror.rows.max(1) as f64,
            reward_terms: mirror.means(env.task()),
            update,
            eval,
        };
        on_iteration(&report);
        let solved = matches!((&report.eval, cfg.stop_at_success), (Some(e), Some(s)) if e.score >= s);
        last = Some(report);
        if is_last || solved {
            break;
        }
    }
    Ok(TrainedPolicy { ppo, last, best_eval })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A short PPO run on the quadruped: the rollout's reward and its terms are finite, and
    /// the terms recomputed by the mirror add up to the simulator's own rewards (they
    /// would not if the mirror's reward states drifted from the simulator's).
    #[test]
    fn anymal_run_reports_reward_terms_that_sum_to_the_reward() {
        tch::set_num_threads(1);
        let cfg = ModelFreeConfig {
            robot: "anymal".into(),
            envs: 4,
            steps_per_iteration: 16,
            iterations: 3,
            sim_threads: 2,
            ..ModelFreeConfig::default()
        };
        let mut reports = Vec::new();
        train(&cfg, |r| reports.push(r.clone())).unwrap();
        assert_eq!(reports.len(), 3);
        for r in &reports {
            assert!(r.mean_step_reward.is_finite() && r.update.value_loss.is_finite(), "{r:?}");
            let names: Vec<&str> = r.reward_terms.iter().map(|t| t.name.as_str()).collect();
            assert_eq!(names.first(), Some(&"track_lin_vel_xy"), "{names:?}");
            let sum: f64 = r.reward_terms.iter().map(|t| t.mean).sum();
            assert!((sum - r.mean_step_reward).abs() < 1e-5, "terms {sum} vs reward {}", r.mean_step_reward);
            let track = r.reward_terms[0].mean_value;
            assert!(track > 0.0 && track <= 1.0, "tracking value {track}");
        }
        assert_eq!(reports[2].transitions, 3 * 16 * 4);
    }

    /// A zero or non-finite initial std or output gain is refused by name before any
    /// robot is built.
    #[test]
    fn refuses_a_policy_that_cannot_start() {
        for (init_std, actor_output_gain, name) in [(0.0, 1.0, "init_std"), (1.0, f64::NAN, "actor_output_gain")] {
            let cfg = ModelFreeConfig { init_std, actor_output_gain, ..ModelFreeConfig::default() };
            match train(&cfg, |_| {}) {
                Err(ModelFreeError::Config(message)) => assert!(message.starts_with(name), "{message}"),
                other => panic!("{name}: expected a config error, got {:?}", other.map(|_| ())),
            }
        }
    }

    /// CleanRL-style smoke run: a small budget of PPO on the pendulum lifts the mean episode
    /// return clearly above the untrained policy's.
    #[test]
    fn smoke_ppo_on_the_pendulum_improves_the_return() {
        tch::set_num_threads(1);
        // Not bit-reproducible (libtorch's generator is shared with tests running in
        // parallel), so the budget and the margin leave room: untrained returns are
        // about 0.2 of at most 10; +0.5 is more than three times that.
        let cfg = ModelFreeConfig { envs: 32, steps_per_iteration: 32, iterations: 150, ..ModelFreeConfig::default() };
        let mut returns = Vec::new();
        let trained = train(&cfg, |r| {
            if let Some(m) = r.mean_episode_return {
                returns.push((r.episodes, m));
            }
        })
        .unwrap();
        let last = trained.last.unwrap();
        assert_eq!(last.transitions, 150 * 32 * 32);
        let first = returns.first().map(|r| r.1).unwrap();
        // PPO's return oscillates from one iteration to the next: judge the best of the
        // last five reports.
        let final_return = returns.iter().rev().take(5).map(|r| r.1).fold(f64::MIN, f64::max);
        assert!(final_return > first + 0.5, "returns by episodes finished: {returns:?}");
    }
}
