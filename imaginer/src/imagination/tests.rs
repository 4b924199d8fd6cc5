use super::*;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rwm_nets::policy::PolicyConfig;
use rwm_nets::world_model::WorldModelConfig;

/// An untrained world model and policy for `task`, and `count` random start histories.
struct Setup {
    _vs: tch::nn::VarStore,
    model: WorldModel,
    _pvs: tch::nn::VarStore,
    policy: ActorCritic,
    task: Box<dyn Task>,
}

fn setup(task: &str) -> Setup {
    tch::manual_seed(0);
    let task = rwm_actors::task_by_name(task).unwrap();
    let l = task.layouts().clone();
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let model = WorldModel::new(&vs.root(), &tiny_model(task.as_ref(), 1)).unwrap();
    // An untrained termination head ends about half the episodes at every step; these
    // tests are about the episodes' bookkeeping, so it predicts "goes on".
    tch::no_grad(|| {
        let _ = vs.variables()["termination_head.out.bias"].shallow_clone().fill_(-20.0);
    });
    let pvs = tch::nn::VarStore::new(tch::Device::Cpu);
    let policy = ActorCritic::new(&pvs.root(), &PolicyConfig::new(l.policy_observation.dim, l.action.dim));
    Setup { _vs: vs, model, _pvs: pvs, policy, task }
}

/// A tiny world model (GRU 1 x 16) for `task` with `ensemble` mean heads.
fn tiny_model(task: &dyn Task, ensemble: usize) -> WorldModelConfig {
    let l = task.layouts();
    WorldModelConfig {
        gru_hidden: 16,
        gru_layers: 1,
        head_hidden: 16,
        ensemble,
        ..WorldModelConfig::new(l.observation.dim, l.action.dim, l.privileged.dim, l.contact_indices.clone())
    }
}

fn contexts(task: &dyn Task, count: usize, history: usize, seed: u64) -> Contexts {
    let l = task.layouts();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut draw = |n: usize, scale: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-scale..scale)).collect() };
    Contexts {
        count: count as u32,
        history: history as u32,
        obs: draw(count * history * l.observation.dim, 0.1),
        action: draw(count * history * l.action.dim, 0.5),
        command: draw(count * l.command.dim, 1.0),
        ..Default::default()
    }
}

/// Whether row `t` of env `e` ended its episode.
fn ended(r: &Rollout, t: usize, e: usize) -> bool {
    let i = t * r.envs as usize + e;
    r.terminated[i] || r.truncated[i]
}

#[test]
fn a_fresh_rollout_ends_every_episode_at_its_last_step() {
    let s = setup("pendulum_swingup");
    let ctx = contexts(s.task.as_ref(), 10, 4, 1);
    let cfg = ImaginationConfig { steps: 6, ..ImaginationConfig::default() };
    let (r, stats) =
        imagine(&s.model, &s.policy, s.task.as_ref(), &ctx, 8, &cfg, &mut StdRng::seed_from_u64(2)).unwrap();
    assert_eq!((r.steps, r.envs, stats.steps), (6, 8, 48));
    assert!((0..8).all(|e| ended(&r, 5, e)), "every environment ends at the last step");
    assert_eq!(r.last_policy_obs.len(), 8 * s.task.layouts().policy_observation.dim);
    assert!(r.timeout_value.iter().all(|v| v.is_finite()));
}

#[test]
fn persistent_episodes_go_on_across_rollouts_and_end_by_the_horizon() {
    let s = setup("pendulum_swingup");
    let (envs, steps, horizon) = (16, 5, 12);
    let cfg = ImaginationConfig { steps, horizon, ..ImaginationConfig::default() };
    let mut im = Imagination::new(envs);
    assert_eq!(im.histories_wanted(), envs + envs / 4);
    let mut rng = StdRng::seed_from_u64(3);
    let first = contexts(s.task.as_ref(), envs, 4, 1);
    // Fewer histories than environments cannot start them.
    assert!(im
        .rollout(&s.model, &s.policy, s.task.as_ref(), &contexts(s.task.as_ref(), 4, 4, 9), &cfg, &mut rng)
        .is_err());
    let mut rollouts = vec![im.rollout(&s.model, &s.policy, s.task.as_ref(), &first, &cfg, &mut rng).unwrap().0];
    assert!(im.started());
    // Once running, a few histories are enough: they only serve restarts.
    assert_eq!(im.histories_wanted(), envs / 2);
    for k in 0..5 {
        let few = contexts(s.task.as_ref(), im.histories_wanted(), 4, 10 + k);
        rollouts.push(im.rollout(&s.model, &s.policy, s.task.as_ref(), &few, &cfg, &mut rng).unwrap().0);
    }
    // Episodes are neither cut at each rollout's end nor longer than the horizon.
    let mut running = vec![0usize; envs];
    let mut went_on = 0;
    for r in &rollouts {
        for t in 0..steps {
            for (e, age) in running.iter_mut().enumerate() {
                *age += 1;
                assert!(*age <= horizon, "env {e} ran {age} steps, horizon {horizon}");
                if ended(r, t, e) {
                    *age = 0;
                }
            }
        }
        went_on += (0..envs).filter(|&e| !ended(r, steps - 1, e)).count();
        assert!(
            r.timeout_value[(steps - 1) * envs..].iter().all(|v| v.is_finite() && *v != 0.0),
            "V(o_T) bootstraps every env"
        );
    }
    assert!(went_on > envs, "most episodes go on into the next rollout ({went_on})");
    assert!(rollouts.iter().flat_map(|r| &r.truncated).any(|&x| x), "time-outs happen");
    im.reset();
    assert!(!im.started());
}

#[test]
fn observation_noise_perturbs_only_the_measured_inputs_within_its_widths() {
    let s = setup("anymal_velocity");
    let widths = s.task.policy_observation_noise();
    let p = s.task.layouts().policy_observation.dim;
    assert_eq!(widths.len(), p);
    let ctx = contexts(s.task.as_ref(), 8, 4, 5);
    let first_row = |noise: bool| -> Vec<f32> {
        // The predicted mean, so that the first row does not depend on tch's generator
        // (which tests running beside this one draw from too).
        let cfg = ImaginationConfig {
            steps: 1,
            observation_noise: noise,
            deterministic_model: true,
            ..ImaginationConfig::default()
        };
        let (r, _) =
            imagine(&s.model, &s.policy, s.task.as_ref(), &ctx, 8, &cfg, &mut StdRng::seed_from_u64(4)).unwrap();
        r.policy_obs
    };
    let (clean, noisy) = (first_row(false), first_row(true));
    let mut moved = 0;
    for (k, (c, n)) in clean.iter().zip(&noisy).enumerate() {
        let w = widths[k % p];
        assert!((n - c).abs() <= w + 1e-6, "entry {} moved {} with width {w}", k % p, n - c);
        moved += usize::from(n != c);
    }
    // Command (9..12) and last action (36..48) carry no noise; the rest nearly all moved.
    assert!(widths[9..12].iter().chain(&widths[36..48]).all(|&w| w == 0.0));
    assert!(moved > 8 * 30, "{moved} entries moved");
}

/// RWM-U's penalty: with an ensemble world model each imagined step's reward loses
/// lambda * u (so what is left is the task's own, small, reward), and a model without an
/// ensemble reports no disagreement and charges nothing.
#[test]
fn the_uncertainty_penalty_charges_lambda_times_the_ensembles_disagreement() {
    let s = setup("pendulum_swingup");
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let ensemble = WorldModel::new(&vs.root(), &tiny_model(s.task.as_ref(), 3)).unwrap();
    let ctx = contexts(s.task.as_ref(), 10, 4, 7);
    let lambda = 1e4;
    let run = |model: &WorldModel| {
        let cfg = ImaginationConfig {
            steps: 6,
            deterministic_model: true,
            uncertainty_penalty: lambda,
            ..ImaginationConfig::default()
        };
        imagine(model, &s.policy, s.task.as_ref(), &ctx, 8, &cfg, &mut StdRng::seed_from_u64(8)).unwrap().1
    };
    let charged = run(&ensemble);
    assert!(charged.mean_uncertainty > 0.0, "untrained heads disagree: {charged:?}");
    assert!(charged.mean_reward < -1.0, "the penalty dominates: {charged:?}");
    let task_reward = charged.mean_reward + lambda * charged.mean_uncertainty;
    assert!(task_reward.abs() < 0.1, "reward + lambda u is the pendulum's own per-step reward: {task_reward}");
    let plain = run(&s.model);
    assert_eq!(plain.mean_uncertainty, 0.0);
    assert!(plain.mean_reward.abs() < 0.1, "{plain:?}");
}

/// RWM-U relative to the data, on a hand-made ensemble (3 untrained heads, which disagree
/// about as much on real histories as in imagination): the relative penalty charges less
/// than the paper's lambda u and never more, the data's level is measured; a stop factor
/// below every u ends every imagined step's episode, as a time-out; a large one none.
#[test]
fn the_relative_penalty_and_the_early_stop_follow_the_datas_uncertainty() {
    let s = setup("pendulum_swingup");
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let ensemble = WorldModel::new(&vs.root(), &tiny_model(s.task.as_ref(), 3)).unwrap();
    // A head that never predicts a termination, so that only the stop ends episodes.
    tch::no_grad(|| {
        for (name, t) in vs.variables() {
            if name.starts_with("termination_head") {
                let _ = t.shallow_clone().fill_(if name.ends_with("bias") { -10.0 } else { 0.0 });
            }
        }
    });
    let ctx = contexts(s.task.as_ref(), 10, 4, 7);
    let imagined = |relative: bool, stop: f64| {
        let cfg = ImaginationConfig {
            steps: 6,
            deterministic_model: true,
            uncertainty_penalty: 1e4,
            uncertainty_relative: relative,
            uncertainty_stop: stop,
            ..ImaginationConfig::default()
        };
        imagine(&ensemble, &s.policy, s.task.as_ref(), &ctx, 8, &cfg, &mut StdRng::seed_from_u64(8)).unwrap()
    };
    let run = |relative: bool, stop: f64| imagined(relative, stop).1;
    let (paper, relative) = (run(false, 0.0), run(true, 0.0));
    let data = relative.data_uncertainty.expect("an ensemble measures u on the data");
    assert!(data.level > 0.0 && data.high >= data.level, "{data:?}");
    let charge = |st: &ImaginationStats| -st.mean_reward;
    assert!(charge(&relative) < charge(&paper), "relative {relative:?} paper {paper:?}");
    assert!(charge(&relative) > -0.1, "a relative charge is never a bonus: {relative:?}");
    let (stopped, all) = imagined(false, 1e-9);
    assert_eq!((all.uncertainty_stops, all.terminations), (6 * 8, 0), "{all:?}");
    assert_eq!(all.time_outs, all.uncertainty_stops, "a stop is a time-out: {all:?}");
    // Inside the rollout a stopped episode bootstraps with the value of its last state in
    // the data's range, which the learner recomputes; the last row stays V(o_T).
    let inner = 5 * 8;
    assert_eq!(stopped.timeout_value[..inner], stopped.value[..inner]);
    assert_eq!(run(false, 1e9).uncertainty_stops, 0);
    let plain = imagine(
        &s.model,
        &s.policy,
        s.task.as_ref(),
        &ctx,
        8,
        &ImaginationConfig { steps: 6, uncertainty_stop: 1e-9, ..ImaginationConfig::default() },
        &mut StdRng::seed_from_u64(8),
    )
    .unwrap()
    .1;
    assert_eq!((plain.data_uncertainty, plain.uncertainty_stops), (None, 0), "no ensemble, no stop");
}
