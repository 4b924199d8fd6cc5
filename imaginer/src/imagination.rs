//! Imagination: the policy acting on *predicted* observations (paper Algorithm 1,
//! steps 3-4; eq. 3, Tables S9, S11).
//!
//! 1. Warm the GRU up on M real steps of history from replay (inner autoregression);
//!    its prediction after the last history step is the first imagined o_0.
//! 2. For t = 0..T-1: build the policy observation from o_t, the command and the last
//!    action (plus the task's uniform observation noise, as the release does); sample
//!    a_t ~ pi; predict o_{t+1} ~ p(. | h_t, o_t, a_t) and c_{t+1}; reward r_t with the
//!    task's own reward code (stateful per environment, state primed on the real
//!    history); end the imagined episode on predicted termination (sigmoid > 0.5) or the
//!    task's termination, and by time-out once it is `horizon` steps long.
//! 3. An environment whose episode ended restarts from a warmed-up history of the
//!    current request, so the batch stays full.
//!
//! [`Imagination`] keeps its environments between rollouts (the release's persistent
//! imagined episodes): each rollout goes on where the last one stopped, with the GRU
//! state, the reward state and the episode age of every environment, and PPO bootstraps
//! the rollout's end with V(o_T). Only ended episodes take a new history. [`imagine`] is
//! the stateless form: every environment starts fresh and times out at the last step.
use rand::Rng;
use rwm_actors::{RewardState, Task};
use rwm_nets::policy::ActorCritic;
use rwm_nets::world_model::WorldModel;
use rwm_protocol::{Contexts, Rollout};
use tch::{Kind, Tensor};

use crate::uncertainty::DataUncertainty;

/// Imagination settings.
#[derive(Debug, Clone)]
pub struct ImaginationConfig {
    /// Imagined steps per rollout, T (paper: 100).
    pub steps: usize,
    /// Use the predicted mean instead of a sample of o_{t+1} (default: false, sample).
    pub deterministic_model: bool,
    /// Longest imagined episode; it then ends by time-out and restarts from a real
    /// history (0: `steps`, one episode per rollout).
    pub horizon: usize,
    /// Add the task's uniform noise ([`Task::policy_observation_noise`]) to the policy's
    /// imagined inputs (default: true).
    pub observation_noise: bool,
    /// lambda of RWM-U's penalty: each imagined step's reward loses lambda * u, u the
    /// world model's ensemble disagreement (`StepPrediction::epistemic` in rwm-nets); 0 (the
    /// default) or a model without an ensemble: no penalty.
    pub uncertainty_penalty: f64,
    /// Charge only u beyond its level on real data ([`DataUncertainty::penalty`];
    /// default: false, the paper's lambda u).
    pub uncertainty_relative: bool,
    /// Stop an imagined episode (as a time-out) once u exceeds this factor times its 95th
    /// percentile on real data ([`DataUncertainty::out_of_range`]; default: 0, never).
    pub uncertainty_stop: f64,
}

impl Default for ImaginationConfig {
    fn default() -> Self {
        ImaginationConfig {
            steps: 100,
            deterministic_model: false,
            horizon: 0,
            observation_noise: true,
            uncertainty_penalty: 0.0,
            uncertainty_relative: false,
            uncertainty_stop: 0.0,
        }
    }
}

impl ImaginationConfig {
    fn horizon(&self) -> usize {
        if self.horizon == 0 {
            self.steps
        } else {
            self.horizon
        }
    }
}

/// What one rollout looked like.
#[derive(Debug, Clone, Default)]
pub struct ImaginationStats {
    /// Mean reward per imagined step.
    pub mean_reward: f64,
    /// Imagined episodes ended by predicted termination.
    pub terminations: usize,
    /// Imagined episodes ended by the horizon (or by leaving the data's range, also
    /// counted in `uncertainty_stops`).
    pub time_outs: usize,
    /// Imagined environment steps.
    pub steps: usize,
    /// Mean per step of each reward term (weighted, times dt), in the order of
    /// [`Task::reward_terms`].
    pub terms: Vec<f64>,
    /// Mean per step of the ensemble's disagreement u (0 without an ensemble); the
    /// reward above already lost `uncertainty_penalty * u`.
    pub mean_uncertainty: f64,
    /// u on the real start histories of this rollout's request (`None` without an
    /// ensemble).
    pub data_uncertainty: Option<DataUncertainty>,
    /// Imagined episodes stopped because u left the data's range.
    pub uncertainty_stops: usize,
}

/// Per-environment imagination state.
struct EnvState {
    reward: RewardState,
    command: Vec<f32>,
    /// Imagined steps since the episode started.
    age: usize,
}

/// Imagined environments that persist from one rollout to the next.
pub struct Imagination {
    envs: usize,
    state: Vec<EnvState>,
    /// o_t `[E, o]`.
    obs: Vec<f32>,
    /// a_{t-1} `[E, a]`.
    last_action: Vec<f32>,
    /// GRU state `[layers, E, hidden]`; `None` before the first rollout.
    hidden: Option<Tensor>,
}

impl Imagination {
    /// `envs` imagined environments, started on the first [`Imagination::rollout`].
    pub fn new(envs: usize) -> Self {
        Imagination { envs, state: Vec::new(), obs: Vec::new(), last_action: Vec::new(), hidden: None }
    }

    /// Whether the environments are running (a first rollout was made).
    pub(crate) fn started(&self) -> bool {
        self.hidden.is_some()
    }

    /// Forgets every environment (e.g. when the world model's architecture changed); the
    /// next rollout starts them all from histories.
    pub fn reset(&mut self) {
        *self = Imagination::new(self.envs);
    }

    /// Start histories the next rollout needs: one per environment for the first, then
    /// enough distinct ones for the restarts.
    pub fn histories_wanted(&self) -> usize {
        match self.started() {
            false => self.envs + self.envs / 4,
            true => (self.envs / 2).max(1),
        }
    }

    /// Rolls `policy` out in `model` for `cfg.steps` steps, going on from the last rollout;
    /// environments start or restart from the histories in `contexts` (`rng` picks which;
    /// tensors draw from tch's generator, seed it with `tch::manual_seed`).
    ///
    /// Shapes (Rollout): `policy_obs [T, E, pobs]`, `action [T, E, a]`, the rest `[T, E]`;
    /// `timeout_value` of the last row is V(o_T) for every environment, the bootstrap of
    /// episodes that go on in the next rollout.
    pub fn rollout(
        &mut self,
        model: &WorldModel,
        policy: &ActorCritic,
        task: &dyn Task,
        contexts: &Contexts,
        cfg: &ImaginationConfig,
        rng: &mut impl Rng,
    ) -> anyhow::Result<(Rollout, ImaginationStats)> {
        let envs = self.envs;
        let layouts = task.layouts();
        let (o, a, c) = (layouts.observation.dim, layouts.action.dim, layouts.privileged.dim);
        let p = layouts.policy_observation.dim;
        let (count, m) = (contexts.count as usize, contexts.history as usize);
        let needed = if self.started() { 1 } else { envs };
        anyhow::ensure!(envs > 0, "an imagination needs at least one environment");
        anyhow::ensure!(
            count >= needed,
            "{count} start histories for {needed} environments: ask the learner for at least as many"
        );
        anyhow::ensure!(m >= 2, "history length {m} is too short (at least 2 steps)");
        anyhow::ensure!(
            contexts.obs.len() == count * m * o && contexts.action.len() == count * m * a,
            "start histories have the wrong width for task {} (obs {o}, action {a})",
            task.name()
        );
        anyhow::ensure!(cfg.steps > 0, "a rollout needs at least one step");
        let _guard = tch::no_grad_guard();
        let device = model.device();
        let horizon = cfg.horizon();
        let noise = match cfg.observation_noise {
            true => task.policy_observation_noise(),
            false => Vec::new(),
        };
        anyhow::ensure!(
            noise.is_empty() || noise.len() == p,
            "task {} gives {} noise widths for a policy observation of {p}",
            task.name(),
            noise.len()
        );

        // 1. Warm-up on all histories at once.
        let hist_obs = Tensor::from_slice(&contexts.obs).view([count as i64, m as i64, o as i64]).to(device);
        let hist_act = Tensor::from_slice(&contexts.action).view([count as i64, m as i64, a as i64]).to(device);
        let (pred0, hidden_all) = model.warm_up(&hist_obs, &hist_act);
        let first_obs_all = to_vec(&model.sample(&pred0, cfg.deterministic_model));
        // The first prediction after a real history has only real inputs: u there is u on the data.
        let data_u = pred0.epistemic().and_then(|u| DataUncertainty::of(&to_vec(&u)));
        let hidden_all = hidden_all.contiguous();
        let start = Start { task, contexts, o, a, c, m };

        let fresh = !self.started();
        if fresh {
            self.state = (0..envs).map(|i| start.primed(i)).collect();
            if horizon > cfg.steps {
                // Spread the first episodes' ages so that their time-outs do not all fall in
                // one rollout (Isaac Lab randomizes the first episode lengths the same way).
                for s in &mut self.state {
                    s.age = rng.random_range(0..horizon);
                }
            }
            self.obs = first_obs_all[..envs * o].to_vec();
            self.last_action = (0..envs).flat_map(|i| start.last_action(i).to_vec()).collect();
            self.hidden = Some(hidden_all.narrow(1, 0, envs as i64).copy());
        }
        let Some(mut hidden) = self.hidden.take() else { anyhow::bail!("the imagination lost its GRU state") };
        // Restarts draw from histories no running environment was started from.
        let pool: Vec<usize> = if fresh && count > envs { (envs..count).collect() } else { (0..count).collect() };

        let t_steps = cfg.steps;
        let mut out = Rollout {
            protocol_version: rwm_protocol::PROTOCOL_VERSION,
            envs: envs as u32,
            steps: t_steps as u32,
            ..Default::default()
        };
        out.policy_obs.reserve(t_steps * envs * p);
        let mut stats = ImaginationStats {
            terms: vec![0.0; task.reward_terms().len()],
            data_uncertainty: data_u,
            ..Default::default()
        };
        let mut pobs = vec![0f32; envs * p];

        for t in 0..t_steps {
            // Policy observation from the predicted state, the command and the last action.
            policy_observations(task, &self.obs, &self.state, &self.last_action, &mut pobs);
            add_noise(&mut pobs, &noise, rng);
            let pobs_t = Tensor::from_slice(&pobs).view([envs as i64, p as i64]).to(device);
            let sample = policy.act(&pobs_t);
            // The robot clips actions to [-1, 1]; the model sees what the robot would do.
            let applied = sample.actions.clamp(-1.0, 1.0);
            let obs_t = Tensor::from_slice(&self.obs).view([envs as i64, o as i64]).to(device);
            let (pred, new_hidden) = model.step(&obs_t, &applied, &hidden);
            let next_obs = to_vec(&model.sample(&pred, cfg.deterministic_model));
            let next_priv = to_vec(&pred.privileged());
            let term_prob = to_vec(&pred.termination_probability());
            let uncertainty = pred.epistemic().map(|u| to_vec(&u));
            let applied = to_vec(&applied);

            out.policy_obs.extend_from_slice(&pobs);
            out.action.extend(to_vec(&sample.actions));
            out.log_prob.extend(to_vec(&sample.log_prob));
            let values = to_vec(&sample.value);
            out.value.extend_from_slice(&values);
            hidden = new_hidden;
            let mut ended: Vec<usize> = Vec::new();
            let mut timed_out: Vec<usize> = Vec::new();
            let mut stopped: Vec<usize> = Vec::new();
            for e in 0..envs {
                let EnvState { reward, command, age } = &mut self.state[e];
                let r = task.reward(
                    reward,
                    &self.obs[e * o..(e + 1) * o],
                    &applied[e * a..(e + 1) * a],
                    &next_obs[e * o..(e + 1) * o],
                    &next_priv[e * c..(e + 1) * c],
                    command,
                );
                *age += 1;
                let u = uncertainty.as_ref().map_or(0.0, |u| f64::from(u[e]));
                stats.mean_uncertainty += u;
                let charge = match &data_u {
                    Some(d) => d.penalty(u, cfg.uncertainty_penalty, cfg.uncertainty_relative),
                    None => cfg.uncertainty_penalty * u,
                };
                let reward = r.reward - charge as f32;
                let terminated = r.terminated || term_prob[e] > 0.5;
                let uncertain = !terminated && data_u.is_some_and(|d| d.out_of_range(u, cfg.uncertainty_stop));
                let truncated = !terminated && (*age >= horizon || uncertain);
                stats.uncertainty_stops += usize::from(uncertain);
                out.reward.push(reward);
                out.terminated.push(terminated);
                out.truncated.push(truncated);
                out.timeout_value.push(0.0);
                stats.mean_reward += f64::from(reward);
                for (sum, &term) in stats.terms.iter_mut().zip(&r.terms) {
                    *sum += f64::from(term);
                }
                stats.terminations += usize::from(terminated);
                stats.time_outs += usize::from(truncated);
                if terminated || truncated {
                    ended.push(e);
                }
                if uncertain {
                    stopped.push(e);
                } else if truncated {
                    timed_out.push(e);
                }
            }
            self.obs = next_obs;
            self.last_action = applied;
            let row = t * envs;
            if t + 1 == t_steps {
                // V(o_T) of every environment before any restart: the bootstrap of
                // time-outs and of the episodes that go on in the next rollout.
                policy_observations(task, &self.obs, &self.state, &self.last_action, &mut pobs);
                add_noise(&mut pobs, &noise, rng);
                let v = to_vec(&policy.value(&Tensor::from_slice(&pobs).view([envs as i64, p as i64]).to(device)));
                out.timeout_value[row..row + envs].copy_from_slice(&v);
                out.last_policy_obs.clone_from(&pobs);
            } else {
                // An episode stopped for leaving the data ends where the model is unsure, so
                // the critic's value there is as unreliable as the forecast (and can lie far
                // outside the values the learner checks): the value of the last state the
                // data covers, V(o_t), bootstraps it instead.
                for &e in &stopped {
                    out.timeout_value[row + e] = values[e];
                }
            }
            if t + 1 < t_steps && !timed_out.is_empty() {
                // V(o_final) of the episodes that timed out here, before they restart.
                let mut rows = vec![0f32; timed_out.len() * p];
                for (k, &e) in timed_out.iter().enumerate() {
                    let one = std::slice::from_ref(&self.state[e]);
                    policy_observations(
                        task,
                        &self.obs[e * o..(e + 1) * o],
                        one,
                        &self.last_action[e * a..(e + 1) * a],
                        &mut rows[k * p..(k + 1) * p],
                    );
                }
                add_noise(&mut rows, &noise, rng);
                let v = to_vec(
                    &policy.value(&Tensor::from_slice(&rows).view([timed_out.len() as i64, p as i64]).to(device)),
                );
                for (&e, v) in timed_out.iter().zip(v) {
                    out.timeout_value[row + e] = v;
                }
            }
            for e in ended {
                let i = pool[rng.random_range(0..pool.len())];
                self.obs[e * o..(e + 1) * o].copy_from_slice(&first_obs_all[i * o..(i + 1) * o]);
                self.last_action[e * a..(e + 1) * a].copy_from_slice(start.last_action(i));
                self.state[e] = start.primed(i);
                hidden.narrow(1, e as i64, 1).copy_(&hidden_all.narrow(1, i as i64, 1));
            }
        }
        self.hidden = Some(hidden);
        stats.steps = t_steps * envs;
        stats.mean_reward /= stats.steps.max(1) as f64;
        stats.mean_uncertainty /= stats.steps.max(1) as f64;
        for sum in &mut stats.terms {
            *sum /= stats.steps.max(1) as f64;
        }
        Ok((out, stats))
    }
}

/// The stateless rollout: `envs` environments start from the first `envs` histories of
/// `contexts` (the rest are spares for restarts) and every episode ends by the last step.
pub fn imagine(
    model: &WorldModel,
    policy: &ActorCritic,
    task: &dyn Task,
    contexts: &Contexts,
    envs: usize,
    cfg: &ImaginationConfig,
    rng: &mut impl Rng,
) -> anyhow::Result<(Rollout, ImaginationStats)> {
    let cfg = ImaginationConfig { horizon: cfg.steps, ..cfg.clone() };
    Imagination::new(envs).rollout(model, policy, task, contexts, &cfg, rng)
}

/// Where an environment (re)starts: history `i` of the request.
struct Start<'a> {
    task: &'a dyn Task,
    contexts: &'a Contexts,
    o: usize,
    a: usize,
    c: usize,
    m: usize,
}

impl Start<'_> {
    /// The last real action of history `i`.
    fn last_action(&self, i: usize) -> &[f32] {
        let (a, m) = (self.a, self.m);
        &self.contexts.action[(i * m + m - 1) * a..(i * m + m) * a]
    }

    /// Reward state primed on history `i` with the true contacts, so that stateful terms
    /// (feet air time) start right; c_{t+1} is the recorded one when the learner sent it
    /// (older learners did not), else zeros.
    fn primed(&self, i: usize) -> EnvState {
        let (o, a, c, m) = (self.o, self.a, self.c, self.m);
        let k = self.task.layouts().command.dim;
        let ctx = self.contexts;
        let command = match k == 0 || ctx.command.len() < (i + 1) * k {
            true => vec![0.0; k],
            false => ctx.command[i * k..(i + 1) * k].to_vec(),
        };
        let has_privileged = ctx.next_privileged.len() == ctx.count as usize * m * c;
        let no_privileged = vec![0.0; c];
        let mut reward = self.task.new_reward_state();
        let base = i * m;
        for t in 0..m - 1 {
            let (s, s1) = ((base + t) * o, (base + t + 1) * o);
            let next_privileged = match has_privileged {
                true => &ctx.next_privileged[(base + t) * c..(base + t + 1) * c],
                false => &no_privileged[..],
            };
            let _ = self.task.reward(
                &mut reward,
                &ctx.obs[s..s + o],
                &ctx.action[(base + t) * a..(base + t + 1) * a],
                &ctx.obs[s1..s1 + o],
                next_privileged,
                &command,
            );
        }
        EnvState { reward, command, age: 0 }
    }
}

/// Fills `out` `[E, pobs]` from `obs` `[E, o]`, each env's command and `last_action` `[E, a]`.
fn policy_observations(task: &dyn Task, obs: &[f32], state: &[EnvState], last_action: &[f32], out: &mut [f32]) {
    let l = task.layouts();
    let (o, a, p) = (l.observation.dim, l.action.dim, l.policy_observation.dim);
    for (e, s) in state.iter().enumerate() {
        task.policy_observation(
            &obs[e * o..(e + 1) * o],
            &s.command,
            &last_action[e * a..(e + 1) * a],
            &mut out[e * p..(e + 1) * p],
        );
    }
}

/// x += U(-w, w) per entry, `widths` repeating over the rows of `rows`; nothing when empty.
fn add_noise(rows: &mut [f32], widths: &[f32], rng: &mut impl Rng) {
    if widths.is_empty() {
        return;
    }
    for row in rows.chunks_exact_mut(widths.len()) {
        for (x, &w) in row.iter_mut().zip(widths) {
            if w > 0.0 {
                *x += rng.random_range(-w..=w);
            }
        }
    }
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    let t = t.to_kind(Kind::Float).to_device(tch::Device::Cpu).contiguous().view([-1]);
    Vec::<f32>::try_from(&t).unwrap_or_default()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
