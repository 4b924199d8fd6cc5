//! Imagination: the policy acting on *predicted* observations (paper Algorithm 1,
//! steps 3-4; SPEC section 6).
//!
//! 1. Warm the GRU up on M real steps of history from replay (inner autoregression);
//!    its prediction after the last history step is the first imagined o_0.
//! 2. For t = 0..T-1: build the policy observation from o_t, the command and the last
//!    action; sample a_t ~ pi; predict o_{t+1} ~ p(. | h_t, o_t, a_t) and c_{t+1};
//!    reward r_t with the task's own reward code (stateful per environment, state
//!    primed on the real history); end the imagined episode on predicted termination
//!    (sigmoid > 0.5) or the task's termination, and at t = T-1 by time-out.
//! 3. An environment that terminates restarts from a spare warmed-up history, so
//!    the batch stays full.
use rand::Rng;
use rwm_actors::{RewardState, Task};
use rwm_nets::policy::ActorCritic;
use rwm_nets::world_model::WorldModel;
use rwm_protocol::{Contexts, Rollout};
use tch::{Kind, Tensor};

/// Imagination settings.
#[derive(Debug, Clone)]
pub struct ImaginationConfig {
    /// Imagined steps per rollout, T (paper: 100).
    pub steps: usize,
    /// Use the predicted mean instead of a sample of o_{t+1} (default: false, sample).
    pub deterministic_model: bool,
}

impl Default for ImaginationConfig {
    fn default() -> Self {
        ImaginationConfig { steps: 100, deterministic_model: false }
    }
}

/// What one rollout looked like.
#[derive(Debug, Clone, Default)]
pub struct ImaginationStats {
    /// Mean reward per imagined step.
    pub mean_reward: f64,
    /// Imagined episodes ended by predicted termination.
    pub terminations: usize,
    /// Imagined environment steps.
    pub steps: usize,
}

/// Per-environment imagination state.
struct EnvState {
    reward: RewardState,
    command: Vec<f32>,
}

/// Rolls `policy` out in `model` for `cfg.steps` steps from the histories in
/// `contexts`: the first `envs` histories start the environments, the rest are spares
/// for restarts after a termination. `rng` only picks spares; tensors draw from tch's
/// generator (seed it with `tch::manual_seed`).
///
/// Shapes (Rollout): `policy_obs [T, E, pobs]`, `action [T, E, a]`, the rest `[T, E]`.
pub fn imagine(
    model: &WorldModel,
    policy: &ActorCritic,
    task: &dyn Task,
    contexts: &Contexts,
    envs: usize,
    cfg: &ImaginationConfig,
    rng: &mut impl Rng,
) -> anyhow::Result<(Rollout, ImaginationStats)> {
    let layouts = task.layouts();
    let (o, a, c, k) = (layouts.observation.dim, layouts.action.dim, layouts.privileged.dim, layouts.command.dim);
    let p = layouts.policy_observation.dim;
    let (count, m) = (contexts.count as usize, contexts.history as usize);
    anyhow::ensure!(
        count >= envs && envs > 0,
        "{count} start histories for {envs} environments: ask the learner for at least as many"
    );
    anyhow::ensure!(m >= 2, "history length {m} is too short (at least 2 steps)");
    anyhow::ensure!(
        contexts.obs.len() == count * m * o && contexts.action.len() == count * m * a,
        "start histories have the wrong width for task {} (obs {o}, action {a})",
        task.name()
    );
    let _guard = tch::no_grad_guard();
    let device = model.device();

    // 1. Warm-up on all histories (starts and spares) at once.
    let hist_obs = Tensor::from_slice(&contexts.obs).view([count as i64, m as i64, o as i64]).to(device);
    let hist_act = Tensor::from_slice(&contexts.action).view([count as i64, m as i64, a as i64]).to(device);
    let (pred0, hidden_all) = model.warm_up(&hist_obs, &hist_act);
    let first_obs_all = model.sample(&pred0, cfg.deterministic_model);
    let first_obs_all = to_vec(&first_obs_all);
    let hidden_all = hidden_all.contiguous();

    let command_of = |i: usize| -> Vec<f32> {
        if k == 0 || contexts.command.len() < (i + 1) * k {
            vec![0.0; k]
        } else {
            contexts.command[i * k..(i + 1) * k].to_vec()
        }
    };
    // c_{t+1} after history step t: the recorded one when the learner sent it (older
    // learners did not), else zeros.
    let has_privileged = contexts.next_privileged.len() == count * m * c;
    let no_privileged = vec![0.0; c];
    // Reward state primed on the real history with the true contacts, so stateful terms
    // (feet air time) start right.
    let primed = |i: usize| -> EnvState {
        let mut reward = task.new_reward_state();
        let command = command_of(i);
        let base = i * m;
        for t in 0..m - 1 {
            let (s, s1) = ((base + t) * o, (base + t + 1) * o);
            let next_privileged = match has_privileged {
                true => &contexts.next_privileged[(base + t) * c..(base + t + 1) * c],
                false => &no_privileged[..],
            };
            let _ = task.reward(
                &mut reward,
                &contexts.obs[s..s + o],
                &contexts.action[(base + t) * a..(base + t + 1) * a],
                &contexts.obs[s1..s1 + o],
                next_privileged,
                &command,
            );
        }
        EnvState { reward, command }
    };
    let last_action_of = |i: usize| contexts.action[(i * m + m - 1) * a..(i * m + m) * a].to_vec();

    let mut state: Vec<EnvState> = (0..envs).map(primed).collect();
    let mut obs: Vec<f32> = first_obs_all[..envs * o].to_vec();
    let mut last_action: Vec<f32> = (0..envs).flat_map(last_action_of).collect();
    let mut hidden = hidden_all.narrow(1, 0, envs as i64).copy();
    let mut spares: Vec<usize> = (envs..count).collect();

    let t_steps = cfg.steps;
    let mut out = Rollout {
        protocol_version: rwm_protocol::PROTOCOL_VERSION,
        envs: envs as u32,
        steps: t_steps as u32,
        ..Default::default()
    };
    out.policy_obs.reserve(t_steps * envs * p);
    let mut stats = ImaginationStats::default();
    let mut pobs = vec![0f32; envs * p];

    for t in 0..t_steps {
        // Policy observation from the predicted state, the command and the last action.
        policy_observations(task, &obs, &state, &last_action, &mut pobs);
        let pobs_t = Tensor::from_slice(&pobs).view([envs as i64, p as i64]).to(device);
        let sample = policy.act(&pobs_t);
        // The robot clips actions to [-1, 1]; the model sees what the robot would do.
        let applied = sample.actions.clamp(-1.0, 1.0);
        let obs_t = Tensor::from_slice(&obs).view([envs as i64, o as i64]).to(device);
        let (pred, new_hidden) = model.step(&obs_t, &applied, &hidden);
        let next_obs = to_vec(&model.sample(&pred, cfg.deterministic_model));
        let next_priv = to_vec(&pred.privileged());
        let term_prob = to_vec(&pred.termination_probability());
        let applied = to_vec(&applied);

        out.policy_obs.extend_from_slice(&pobs);
        out.action.extend(to_vec(&sample.actions));
        out.log_prob.extend(to_vec(&sample.log_prob));
        out.value.extend(to_vec(&sample.value));
        hidden = new_hidden;
        let mut restarts: Vec<(usize, usize)> = Vec::new();
        for e in 0..envs {
            let EnvState { reward, command } = &mut state[e];
            let r = task.reward(
                reward,
                &obs[e * o..(e + 1) * o],
                &applied[e * a..(e + 1) * a],
                &next_obs[e * o..(e + 1) * o],
                &next_priv[e * c..(e + 1) * c],
                command,
            );
            let terminated = r.terminated || term_prob[e] > 0.5;
            let truncated = !terminated && t + 1 == t_steps;
            out.reward.push(r.reward);
            out.terminated.push(terminated);
            out.truncated.push(truncated);
            out.timeout_value.push(0.0);
            stats.mean_reward += r.reward as f64;
            if terminated {
                stats.terminations += 1;
                if !spares.is_empty() {
                    let pick = spares.swap_remove(rng.random_range(0..spares.len()));
                    restarts.push((e, pick));
                }
            }
        }
        obs = next_obs;
        last_action = applied;
        for (e, i) in restarts {
            obs[e * o..(e + 1) * o].copy_from_slice(&first_obs_all[i * o..(i + 1) * o]);
            last_action[e * a..(e + 1) * a].copy_from_slice(&last_action_of(i));
            state[e] = primed(i);
            hidden.narrow(1, e as i64, 1).copy_(&hidden_all.narrow(1, i as i64, 1));
        }
    }
    // Bootstrap value of the observation after the last step (time-out).
    policy_observations(task, &obs, &state, &last_action, &mut pobs);
    let last_values = to_vec(&policy.value(&Tensor::from_slice(&pobs).view([envs as i64, p as i64]).to(device)));
    let last_row = (t_steps - 1) * envs;
    for (e, &v) in last_values.iter().enumerate().take(envs) {
        if out.truncated[last_row + e] {
            out.timeout_value[last_row + e] = v;
        }
    }
    out.last_policy_obs = pobs;
    stats.steps = t_steps * envs;
    stats.mean_reward /= stats.steps.max(1) as f64;
    Ok((out, stats))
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

fn to_vec(t: &Tensor) -> Vec<f32> {
    let t = t.to_kind(Kind::Float).to_device(tch::Device::Cpu).contiguous().view([-1]);
    Vec::<f32>::try_from(&t).unwrap_or_default()
}
