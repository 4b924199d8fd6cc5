//! The runner's schedule in one process: real pendulum transitions from the simulator,
//! the imagination core called directly on the published weights, a fake clock.
use rwm_actors::{robot_by_name, Robot, StepBatch, VecEnv};
use rwm_imaginer::{imagine, ImaginationConfig};
use rwm_nets::policy::{ActorCritic, PolicyConfig};
use rwm_nets::weights::load_safetensors;
use rwm_nets::world_model::{WorldModel, WorldModelConfig};
use rwm_protocol::{ContextRequest, RobotSpec, Rollout, TransitionBatch, Weights, Wire};

use super::*;
use crate::world_model_training::TrainConfig;

const KEY: &str = "rwm/t/actor/a0/transitions";

/// A small learner: the world model trains after 600 transitions, the first policy
/// goes out after 12 model steps, an update waits for two rollouts.
fn config() -> LearnerConfig {
    let world_model = TrainConfig { history: 8, forecast: 4, batch: 16, lr: 1e-3, ..TrainConfig::default() };
    let mbpo = MbpoConfig {
        world_model,
        gru_hidden: 16,
        head_hidden: 16,
        policy_hidden: vec![16, 16],
        min_transitions: 600,
        warmup_model_steps: 12,
        publish_model_every: 6,
        rollouts_per_update: 2,
        ..MbpoConfig::default()
    };
    LearnerConfig { checkpoint_every_s: 10.0, report_every_s: 1.0, mbpo, ..LearnerConfig::default() }
}

fn evaluation() -> EvaluationConfig {
    EvaluationConfig { every_s: 3.0, ..EvaluationConfig::default() }
}

fn evaluator() -> Box<dyn PolicyEvaluator> {
    Box::new(TrueSimulator { robot: "pendulum".into(), task: None, binding: None, episodes: 2 })
}

struct Pendulum {
    env: VecEnv,
    spec: RobotSpec,
    rows: StepBatch,
}

impl Pendulum {
    fn new() -> Self {
        let env = robot_by_name("pendulum", None, 8, 0).unwrap();
        let spec = rwm_actors::spec_of(&env, "a0");
        let rows = StepBatch::new(&env.info().layouts);
        Pendulum { env, spec, rows }
    }

    /// `steps` control steps of all 8 environments with swinging actions, as one batch.
    fn batch(&mut self, steps: usize) -> TransitionBatch {
        let mut b = TransitionBatch {
            protocol_version: rwm_protocol::PROTOCOL_VERSION,
            actor_id: "a0".into(),
            spec_digest: spec_digest(&self.spec),
            ..Default::default()
        };
        for t in 0..steps {
            let actions: Vec<f32> = (0..8).map(|e| ((t as f32) * 0.1 + e as f32).sin()).collect();
            self.rows.clear();
            self.env.step(&actions, &mut self.rows).unwrap();
            self.rows.append_to(&mut b);
        }
        b
    }
}

/// The imaginer's side: networks from published weights, one rollout.
struct Imagination {
    model: Option<(tch::nn::VarStore, WorldModel)>,
    policy: Option<(tch::nn::VarStore, ActorCritic, u64)>,
}

impl Imagination {
    fn take(&mut self, out: &[Out]) {
        for o in out {
            match o {
                Out::ModelWeights(w) => self.model = Some(model_from(w)),
                Out::PolicyWeights(w) => self.policy = Some(policy_from(w)),
                _ => {}
            }
        }
    }

    fn rollout(&self, runner: &mut Runner) -> Vec<u8> {
        let request = ContextRequest { count: 40, history: 0, ..Default::default() }.to_bytes();
        let contexts = runner.on_context_request(Some(&request)).unwrap();
        assert_eq!(contexts.history, 8, "history 0 gets the learner's M");
        assert_eq!(contexts.next_privileged.len(), 40 * 8, "start histories carry c_t+1 (priv dim 1)");
        let ((_, model), (_, policy, version)) = (self.model.as_ref().unwrap(), self.policy.as_ref().unwrap());
        let task = rwm_actors::task_by_name("pendulum_swingup").unwrap();
        let cfg = ImaginationConfig { steps: 12, ..ImaginationConfig::default() };
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(1);
        let (mut rollout, _) = imagine(model, policy, task.as_ref(), &contexts, 32, &cfg, &mut rng).unwrap();
        rollout.policy_version = *version;
        rollout.to_bytes()
    }
}

impl Imagination {
    /// A rollout made now, handed to the runner as if it came from imaginer `id`.
    fn send(&self, runner: &mut Runner, id: &str, now: f64) -> RolloutVerdict {
        let bytes = self.rollout(runner);
        runner.on_rollout(id, &bytes, now)
    }
}

fn model_from(w: &Weights) -> (tch::nn::VarStore, WorldModel) {
    let cfg = WorldModelConfig::from_json(&w.architecture_json).unwrap();
    let mut vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let model = WorldModel::new(&vs.root(), &cfg).unwrap();
    load_safetensors(&mut vs, &w.safetensors).unwrap();
    (vs, model)
}

fn policy_from(w: &Weights) -> (tch::nn::VarStore, ActorCritic, u64) {
    let cfg = PolicyConfig::from_json(&w.architecture_json).unwrap();
    let mut vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let policy = ActorCritic::new(&vs.root(), &cfg);
    load_safetensors(&mut vs, &w.safetensors).unwrap();
    (vs, policy, w.version)
}

fn policy_versions(out: &[Out]) -> Vec<u64> {
    out.iter().filter_map(|o| if let Out::PolicyWeights(w) = o { Some(w.version) } else { None }).collect()
}

/// Turns until the first policy is out (at most `turns`), on a clock that stands still.
fn warm_up(runner: &mut Runner, imagination: &mut Imagination, now: f64) -> Vec<Out> {
    let mut all = Vec::new();
    for _ in 0..200 {
        let (out, _) = runner.turn(now).unwrap();
        imagination.take(&out);
        let done = !policy_versions(&out).is_empty();
        all.extend(out);
        if done {
            return all;
        }
    }
    panic!("no policy after 200 turns");
}

/// Algorithm 1 top to bottom: real data in, the world model out, then the first policy;
/// two fresh rollouts (one per live imaginer) make an update and policy 2; a rollout
/// made with policy 1 is then stale.
#[test]
fn algorithm_1_runs_in_one_process() {
    tch::manual_seed(0);
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    runner.set_live_imaginers(2);
    let mut imagination = Imagination { model: None, policy: None };

    // Not enough data: nothing trains, nothing goes out but metrics.
    runner.on_transitions(KEY, &robot.batch(40).to_bytes(), 0.0);
    let (out, trained) = runner.turn(0.0).unwrap();
    assert!(!trained && out.iter().all(|o| matches!(o, Out::Metrics(..))), "{out:?}");
    runner.on_transitions(KEY, &robot.batch(60).to_bytes(), 0.0);
    assert_eq!(runner.ingested(), 800);

    let out = warm_up(&mut runner, &mut imagination, 0.5);
    let first_model = out.iter().position(|o| matches!(o, Out::ModelWeights(_))).expect("the world model went out");
    let first_policy = out.iter().position(|o| matches!(o, Out::PolicyWeights(_))).unwrap();
    assert!(first_model < first_policy, "p goes out before the first pi");
    assert_eq!(policy_versions(&out), [1]);
    assert!(runner.mbpo().model_steps() >= 12);

    // One rollout of two: no update yet.
    assert_eq!(imagination.send(&mut runner, "i0", 0.5), RolloutVerdict::Accepted);
    let (out, _) = runner.turn(0.6).unwrap();
    assert!(policy_versions(&out).is_empty(), "an update waits for both imaginers");
    assert_eq!(imagination.send(&mut runner, "i1", 0.6), RolloutVerdict::Accepted);
    let before = runner.mbpo().ppo().weights_bytes().unwrap();
    let (out, _) = runner.turn(0.7).unwrap();
    assert_eq!(policy_versions(&out), [2]);
    assert_ne!(runner.mbpo().ppo().weights_bytes().unwrap(), before, "PPO changed the policy");
    assert_eq!(runner.mbpo().counters().imagined_transitions, 2 * 32 * 12);

    // The imaginer still holds policy 1: its rollout is stale now.
    assert_eq!(imagination.send(&mut runner, "i0", 0.8), RolloutVerdict::Stale);
    assert_eq!(runner.mbpo().counters().stale_rollouts, 1);
    assert_eq!(runner.bad_messages(), 0);
}

/// Garbage, wrong shapes, NaN and hostile sizes are counted and refused; the runner goes on.
#[test]
fn malformed_and_hostile_messages_are_counted_not_fatal() {
    tch::manual_seed(1);
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    runner.set_live_imaginers(1);

    runner.on_transitions(KEY, &[0xff; 37], 0.0);
    let mut nan = robot.batch(4);
    nan.obs[3] = f32::NAN;
    runner.on_transitions(KEY, &nan.to_bytes(), 0.0);
    let mut short = robot.batch(4);
    short.action.pop();
    runner.on_transitions(KEY, &short.to_bytes(), 0.0);
    assert_eq!((runner.bad_messages(), runner.ingested()), (3, 0));

    // An actor of another spec is refused once by name, then only counted.
    let mut other = robot.batch(2);
    other.spec_digest = "another".into();
    other.actor_id = "cartpole-0".into();
    let out = runner.on_transitions(&actor_key("cartpole-0"), &other.to_bytes(), 0.0);
    assert!(matches!(&out[..], [Out::Refused(a)] if a == "cartpole-0"), "{out:?}");
    assert!(runner.on_transitions(&actor_key("cartpole-0"), &other.to_bytes(), 0.0).is_empty());

    // Context requests: no payload, garbage, a wrong M, 4e9 histories.
    runner.on_transitions(KEY, &robot.batch(100).to_bytes(), 0.0);
    let ask = |count: u32, history: u32| ContextRequest { count, history, ..Default::default() }.to_bytes();
    assert!(runner.on_context_request(None).unwrap_err().contains("payload"));
    assert!(runner.on_context_request(Some(&[0xff; 9])).unwrap_err().contains("bad context request"));
    let wrong_m = runner.on_context_request(Some(&ask(4, 32))).unwrap_err();
    assert!(wrong_m.contains("learner.mbpo.world_model.history") && wrong_m.contains("32"), "{wrong_m}");
    let huge = runner.on_context_request(Some(&ask(4_000_000_000, 0))).unwrap_err();
    assert!(huge.contains("4000000000") && huge.contains(&MAX_CONTEXTS.to_string()), "{huge}");
    assert_eq!(runner.on_context_request(Some(&ask(4, 8))).unwrap().count, 4);

    // Rollouts: garbage, and a forged one with an empty action column, once a policy exists.
    let mut imagination = Imagination { model: None, policy: None };
    warm_up(&mut runner, &mut imagination, 0.0);
    let bad_before = runner.bad_messages();
    assert_eq!(runner.on_rollout("i0", &[1, 2, 3], 0.0), RolloutVerdict::Invalid);
    let mut forged = Rollout::from_bytes(&imagination.rollout(&mut runner)).unwrap();
    forged.action.clear();
    assert_eq!(runner.on_rollout("i0", &forged.to_bytes(), 0.0), RolloutVerdict::Invalid);
    let mut nan = Rollout::from_bytes(&imagination.rollout(&mut runner)).unwrap();
    nan.reward[5] = f32::INFINITY;
    assert_eq!(runner.on_rollout("i0", &nan.to_bytes(), 0.0), RolloutVerdict::Invalid);
    assert_eq!(runner.bad_messages(), bad_before + 3);
    let (out, _) = runner.turn(0.1).unwrap();
    assert!(policy_versions(&out).is_empty(), "no update from refused rollouts");
}

/// A pool that loses an imaginer goes on with the one that is left.
/// A restarted learner refills D from recorded batches with the checks of live ones:
/// another spec's and NaN batches stay out.
#[test]
fn the_replay_refills_from_recorded_batches_with_the_live_checks() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    let good = robot.batch(10);
    let mut nan = robot.batch(10);
    nan.reward[0] = f32::NAN;
    let mut other = robot.batch(10);
    other.spec_digest = "another".into();
    let dataset = Dataset { batches: vec![good, nan, other, robot.batch(5)], ..Dataset::default() };
    assert_eq!(runner.refill(&dataset), 8 * 15);
    assert_eq!(runner.mbpo().replay().transitions(), 8 * 15);
    assert_eq!(runner.bad_messages(), 1);
}

#[test]
fn a_missing_imaginer_is_not_waited_for() {
    tch::manual_seed(2);
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    runner.set_live_imaginers(2);
    runner.on_transitions(KEY, &robot.batch(100).to_bytes(), 0.0);
    let mut imagination = Imagination { model: None, policy: None };
    warm_up(&mut runner, &mut imagination, 0.0);
    imagination.send(&mut runner, "i0", 0.0);
    assert!(policy_versions(&runner.turn(0.1).unwrap().0).is_empty());
    runner.set_live_imaginers(1);
    assert_eq!(policy_versions(&runner.turn(0.2).unwrap().0), [2]);
}

/// A restarted runner resumes from the checkpoint of a clean stop: same versions and
/// networks, republished at once.
#[test]
fn a_restarted_runner_resumes_from_its_checkpoint() {
    tch::manual_seed(3);
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    assert!(runner.resumed_from().is_none() && runner.republish().unwrap().is_empty());
    runner.set_live_imaginers(1);
    runner.on_transitions(KEY, &robot.batch(100).to_bytes(), 0.0);
    let mut imagination = Imagination { model: None, policy: None };
    warm_up(&mut runner, &mut imagination, 0.0);
    imagination.send(&mut runner, "i0", 0.0);
    runner.turn(0.1).unwrap();
    let summary = runner.finish().unwrap();
    let (policy, model) = (runner.mbpo().counters().policy_version, runner.mbpo().counters().model_version);
    assert_eq!(summary["policy_version"].as_u64(), Some(policy));
    assert!(policy >= 2 && summary["checkpoint"].is_string(), "{summary}");
    let weights = runner.mbpo().ppo().weights_bytes().unwrap();

    let resumed = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    assert!(resumed.resumed_from().is_some());
    assert_eq!(resumed.mbpo().counters(), runner.mbpo().counters());
    assert_eq!(resumed.mbpo().ppo().weights_bytes().unwrap(), weights);
    let versions: Vec<(bool, u64)> = resumed
        .republish()
        .unwrap()
        .iter()
        .filter_map(|o| match o {
            Out::ModelWeights(w) => Some((true, w.version)),
            Out::PolicyWeights(w) => Some((false, w.version)),
            _ => None,
        })
        .collect();
    assert_eq!(versions, [(true, model), (false, policy)]);

    // Another robot's checkpoint is refused, naming the way out.
    let cartpole = rwm_actors::spec_of(&robot_by_name("cartpole", None, 1, 0).unwrap(), "c");
    let err = Runner::new(config(), evaluation(), &cartpole, evaluator(), dir.path()).err().unwrap();
    assert!(err.to_string().contains("fresh --checkpoint-dir"), "{err}");
}

/// Metrics every `report_every_s`, evaluations every `every_s` (no sooner than the share
/// allows), checkpoints every `checkpoint_every_s`, all on the caller's clock; every name
/// reported is one the catalogue lists for the learner, and after an update and an
/// evaluation every one of them is reported.
#[test]
fn publishing_follows_the_clock_and_the_catalogue() {
    tch::manual_seed(4);
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    runner.set_live_imaginers(1);
    runner.on_transitions(KEY, &robot.batch(100).to_bytes(), 0.0);
    let mut imagination = Imagination { model: None, policy: None };
    let count = |out: &[Out], f: fn(&Out) -> bool| out.iter().filter(|o| f(o)).count();
    let is_metrics = |o: &Out| matches!(o, Out::Metrics(..));
    let is_eval = |o: &Out| matches!(o, Out::Evaluated(..));
    let is_ckpt = |o: &Out| matches!(o, Out::Checkpoint(..));

    let out = warm_up(&mut runner, &mut imagination, 10.0);
    assert_eq!(count(&out, is_metrics), 1, "one report per report period, however many turns");
    assert_eq!(count(&out, is_eval), 1, "the first policy is evaluated at once");
    assert!(out.iter().any(|o| matches!(o, Out::BestPolicy(p) if p.join("selection.json").exists())));
    assert_eq!(count(&runner.turn(10.5).unwrap().0, is_metrics), 0);
    assert_eq!(count(&runner.turn(11.0).unwrap().0, is_metrics), 1);
    assert_eq!(count(&runner.turn(12.0).unwrap().0, is_eval), 0, "3 s between evaluations");
    // The next evaluation is due 3 s after the first ended (a pendulum evaluation takes
    // well under a second, so the 20 % share does not push it later than 16 s).
    imagination.send(&mut runner, "i0", 16.0);
    let out = runner.turn(16.0).unwrap().0;
    assert_eq!((count(&out, is_eval), policy_versions(&out).len()), (1, 1));
    assert_eq!(count(&runner.turn(19.9).unwrap().0, is_ckpt), 0);
    let out = runner.turn(20.0).unwrap().0;
    assert_eq!(count(&out, is_ckpt), 1, "a checkpoint 10 s after the first policy");
    let out = runner.turn(21.0).unwrap().0;
    let scalars = out.iter().find_map(|o| if let Out::Metrics(_, v) = o { Some(v.clone()) } else { None }).unwrap();

    let catalogue = names::published_by(rwm_protocol::Role::Learner);
    for (name, value) in &scalars {
        assert!(
            catalogue.contains(&name.as_str()) || name.starts_with(names::EVAL_MEASURE_PREFIX),
            "{name} is not in the learner's catalogue"
        );
        assert!(value.is_finite(), "{name} = {value}");
    }
    for name in catalogue {
        assert!(scalars.iter().any(|(n, _)| n == name), "the learner never reported {name}");
    }
    assert!(scalars.iter().any(|(n, _)| n == "eval/upright_fraction"), "the task's own measure");

    // Policy 1 was evaluated at 10 s and trained on at 16 s: its imagined reward stands
    // beside its true one (paper Fig. 5), in the metrics and in the run's file.
    let text = std::fs::read_to_string(dir.path().join(crate::runner::IMAGINATION_VS_REALITY)).unwrap();
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 1, "{text}");
    let line = &lines[0];
    assert_eq!(line["policy_version"], 1);
    let (imagined, real) =
        (line["imagined_reward_per_step"].as_f64().unwrap(), line["real_reward_per_step"].as_f64().unwrap());
    assert!((line["gap"].as_f64().unwrap() - (imagined - real)).abs() < 1e-12);
    let metric = |name: &str| scalars.iter().find(|(n, _)| n == name).map(|(_, v)| *v).unwrap();
    assert_eq!(metric(names::IMAGINATION_GAP_POLICY_VERSION), 1.0);
    assert!((metric(names::IMAGINATION_GAP) - (imagined - real)).abs() < 1e-9);
    // Rewards per step of a pendulum: at most 1 per second of upright pole, times dt.
    assert!(real.abs() < 0.1 && imagined.abs() < 0.1 && real != 0.0, "{line}");
}

/// A runner with its first policy out, for imaginers `live`.
fn with_policy(seed: i64, live: usize) -> (tempfile::TempDir, Pendulum, Runner, Imagination) {
    tch::manual_seed(seed);
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    runner.set_live_imaginers(live);
    runner.on_transitions(KEY, &robot.batch(100).to_bytes(), 0.0);
    let mut imagination = Imagination { model: None, policy: None };
    warm_up(&mut runner, &mut imagination, 0.0);
    (dir, robot, runner, imagination)
}

/// An honest rollout, decoded, to forge from.
fn honest(imagination: &Imagination, runner: &mut Runner) -> Rollout {
    Rollout::from_bytes(&imagination.rollout(runner)).unwrap()
}

/// Each check of a rollout refuses what breaks it, and takes the honest rollout it was
/// forged from: rewards beyond the task's per-step bound, policy observations far outside
/// the real data, log-probabilities or values that are not the acting policy's, an
/// imaginer id that is not the key's, a rollout larger than the cluster's imaginers make.
#[test]
fn rollouts_beyond_the_bounds_or_not_of_the_acting_policy_are_refused() {
    let (_dir, _robot, mut runner, imagination) = with_policy(6, 1);
    runner.limit_imaginers(ImaginerLimits { envs: 32, steps: 12, histories_per_request: 40 });
    // The pendulum: 100 x dt 0.02 x (1 + 0.001 + 0.01 + 0.01), or 100 x its real rewards.
    let b = runner.mbpo().rollout_bounds().reward;
    assert_eq!(b, 2.042f32.max(100.0 * runner.mbpo().real_scale.reward), "{:?}", runner.mbpo().rollout_bounds());
    assert!((2.04..2.5).contains(&b), "{b}");
    let key = "rwm/t/imaginer/i0/rollouts";
    type Forge = Box<dyn Fn(&mut Rollout)>;
    let forgeries: [(&str, Forge, RolloutRefusal); 8] = [
        ("rewards of 1e20", Box::new(|r| r.reward.iter_mut().for_each(|x| *x = 1e20)), RolloutRefusal::Reward),
        ("one reward past the bound", Box::new(move |r| r.reward[7] = 1.05 * b), RolloutRefusal::Reward),
        ("a policy observation of 1e20", Box::new(|r| r.policy_obs[3] = 1e20), RolloutRefusal::Observation),
        (
            "log-probs shifted by 1",
            Box::new(|r| r.log_prob.iter_mut().for_each(|x| *x += 1.0)),
            RolloutRefusal::LogProb,
        ),
        ("actions the log-probs are not of", Box::new(|r| r.action[0] += 3.0), RolloutRefusal::LogProb),
        ("values shifted by 1", Box::new(|r| r.value.iter_mut().for_each(|x| *x += 1.0)), RolloutRefusal::Value),
        ("a forged bootstrap value", Box::new(|r| *r.timeout_value.last_mut().unwrap() += 10.0), RolloutRefusal::Value),
        ("another imaginer's id", Box::new(|r| r.imaginer_id = "i1".into()), RolloutRefusal::ImaginerId),
    ];
    fn refuse(runner: &mut Runner, what: &str, r: &Rollout, why: RolloutRefusal) {
        let bad = runner.bad_messages();
        let verdict = runner.on_rollout("rwm/t/imaginer/i0/rollouts", &r.clone().to_bytes(), 0.0);
        assert_eq!(verdict, RolloutVerdict::Refused(why), "{what}");
        assert_eq!(runner.bad_messages(), bad + 1, "{what} is counted");
        assert!(runner.mbpo().trust().refused(why) > 0, "{what}");
    }
    for (what, forge, why) in forgeries {
        let mut r = honest(&imagination, &mut runner);
        forge(&mut r);
        refuse(&mut runner, what, &r, why);
    }
    // Honest halves, but 64 environments where the cluster's imaginers make 32.
    let wide = widen(&honest(&imagination, &mut runner), &honest(&imagination, &mut runner));
    refuse(&mut runner, "more environments than the cluster's imaginers", &wide, RolloutRefusal::Size);
    // A reward just inside the bound, and the honest rollout itself, are taken.
    let mut r = honest(&imagination, &mut runner);
    r.imaginer_id = "i0".into();
    r.reward[7] = 0.95 * b;
    assert_eq!(runner.on_rollout(key, &r.to_bytes(), 0.0), RolloutVerdict::Accepted);
    // A second rollout of i0 for this policy version waits for no update: over its share,
    // counted but not a bad message (an imaginer that waited for the next policy).
    let bad = runner.bad_messages();
    let again = honest(&imagination, &mut runner).to_bytes();
    assert_eq!(runner.on_rollout(key, &again, 0.0), RolloutVerdict::Refused(RolloutRefusal::OverShare));
    assert_eq!(runner.bad_messages(), bad);
    let summary = runner.finish().unwrap();
    assert_eq!(summary["trust"]["rollouts_refused"]["reward"], 2, "{summary}");
    assert_eq!(summary["trust"]["rollouts_refused"]["over_share"], 1, "{summary}");
}

/// Rollouts `a` and `b` (same T) side by side: `[T, Ea + Eb, ...]`.
fn widen(a: &Rollout, b: &Rollout) -> Rollout {
    let (t, ea, eb) = (a.steps as usize, a.envs as usize, b.envs as usize);
    let join = |x: &[f32], y: &[f32], w: usize| -> Vec<f32> {
        (0..t)
            .flat_map(|s| x[s * ea * w..(s + 1) * ea * w].iter().chain(&y[s * eb * w..(s + 1) * eb * w]))
            .copied()
            .collect()
    };
    let joinb = |x: &[bool], y: &[bool]| -> Vec<bool> {
        (0..t).flat_map(|s| x[s * ea..(s + 1) * ea].iter().chain(&y[s * eb..(s + 1) * eb])).copied().collect()
    };
    let p = a.last_policy_obs.len() / ea;
    let mut last = a.last_policy_obs.clone();
    last.extend_from_slice(&b.last_policy_obs);
    Rollout {
        envs: (ea + eb) as u32,
        policy_obs: join(&a.policy_obs, &b.policy_obs, p),
        action: join(&a.action, &b.action, a.action.len() / (t * ea)),
        log_prob: join(&a.log_prob, &b.log_prob, 1),
        value: join(&a.value, &b.value, 1),
        reward: join(&a.reward, &b.reward, 1),
        terminated: joinb(&a.terminated, &b.terminated),
        truncated: joinb(&a.truncated, &b.truncated),
        timeout_value: join(&a.timeout_value, &b.timeout_value, 1),
        last_policy_obs: last,
        ..a.clone()
    }
}

/// Regression: five rollouts of rewards of 1e20, one per policy version, made the learner
/// exit five times in 45 s. Now each is refused and the honest imaginer's updates go on.
#[test]
fn rewards_of_1e20_once_per_policy_version_leave_the_policy_to_the_honest_imaginer() {
    let (_dir, _robot, mut runner, mut imagination) = with_policy(7, 1);
    for round in 0..5u64 {
        let mut forged = honest(&imagination, &mut runner);
        forged.reward.iter_mut().for_each(|r| *r = 1e20);
        let verdict = runner.on_rollout("rwm/t/imaginer/evil/rollouts", &forged.to_bytes(), 0.1);
        assert_eq!(verdict, RolloutVerdict::Refused(RolloutRefusal::Reward));
        assert_eq!(imagination.send(&mut runner, "rwm/t/imaginer/i0/rollouts", 0.1), RolloutVerdict::Accepted);
        let (out, _) = runner.turn(0.2).unwrap();
        imagination.take(&out);
        assert_eq!(policy_versions(&out), [round + 2]);
    }
    assert_eq!(runner.mbpo().trust().refused(RolloutRefusal::Reward), 5);
    assert_eq!(runner.mbpo().trust().updates_skipped, 0);
    assert_eq!(runner.mbpo().counters().imagined_transitions, 5 * 32 * 12, "only the honest rollouts");
}

/// An update takes one rollout from each of as many imaginers as it needs: one imaginer
/// cannot make an update of two alone, whatever it sends.
#[test]
fn one_imaginer_gets_at_most_its_share_of_an_update() {
    let (_dir, _robot, mut runner, imagination) = with_policy(8, 2);
    assert_eq!(imagination.send(&mut runner, "i0", 0.1), RolloutVerdict::Accepted);
    for _ in 0..3 {
        assert_eq!(imagination.send(&mut runner, "i0", 0.1), RolloutVerdict::Refused(RolloutRefusal::OverShare));
    }
    assert!(policy_versions(&runner.turn(0.2).unwrap().0).is_empty(), "i0 alone is not two imaginers");
    assert_eq!(imagination.send(&mut runner, "i1", 0.2), RolloutVerdict::Accepted);
    assert_eq!(policy_versions(&runner.turn(0.3).unwrap().0), [2]);
    assert_eq!(runner.mbpo().counters().imagined_transitions, 2 * 32 * 12, "one rollout of each");
    assert_eq!(runner.mbpo().trust().refused(RolloutRefusal::OverShare), 3);
}

fn actor_key(id: &str) -> String {
    format!("rwm/t/actor/{id}/transitions")
}

/// Regression: the learner took a batch on `actor/x/transitions` that named actor a0, so
/// any actor could splice rows into another's trajectories in D.
#[test]
fn a_batch_naming_another_actor_than_its_key_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    let batch = robot.batch(4).to_bytes();
    assert!(runner.on_transitions(&actor_key("x"), &batch, 0.0).is_empty());
    assert_eq!((runner.ingested(), runner.bad_messages()), (0, 1));
    assert_eq!(runner.actor_refusals(ActorRefusal::ActorId), 1);
    runner.on_transitions(&actor_key("a0"), &batch, 0.0);
    assert_eq!((runner.ingested(), runner.bad_messages()), (32, 1), "the same batch on its own key is taken");
}

/// The learner tracks at most MAX_ACTORS actors: another id is refused until one is
/// forgotten (silent for ACTOR_IDLE_S, or its liveliness gone); a forgotten actor's data
/// stay in D. Forged ids of another spec are told by name at most MAX_ACTORS times.
#[test]
fn actor_ids_are_capped_and_silent_actors_forgotten() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    let mut one = robot.batch(1);
    for i in 0..actors::MAX_ACTORS {
        one.actor_id = format!("f{i}");
        runner.on_transitions(&actor_key(&one.actor_id), &one.to_bytes(), 1.0);
    }
    assert_eq!(runner.ingested(), 8 * actors::MAX_ACTORS as u64);
    let mut real = robot.batch(2);
    real.actor_id = "real".into();
    runner.on_transitions(&actor_key("real"), &real.to_bytes(), 2.0);
    assert_eq!(runner.actor_refusals(ActorRefusal::TooManyActors), 1);
    one.actor_id = "f0".into();
    runner.on_transitions(&actor_key("f0"), &one.to_bytes(), 30.0);
    assert_eq!(runner.ingested(), 8 * (actors::MAX_ACTORS as u64 + 1), "a known actor goes on");
    // f0 leaves; the rest fall silent for more than a minute.
    runner.actor_left("f0");
    runner.turn(62.0).unwrap();
    let trust = runner.trust_summary();
    assert_eq!(trust["actors_tracked"], 0, "{trust}");
    assert_eq!(trust["actors_forgotten"], actors::MAX_ACTORS, "{trust}");
    assert_eq!(trust["replay_by_actor"]["(departed)"], 8 * (actors::MAX_ACTORS + 1), "their data stay in D");
    runner.on_transitions(&actor_key("real"), &real.to_bytes(), 63.0);
    assert_eq!(runner.ingested(), 8 * (actors::MAX_ACTORS as u64 + 3), "room for a new actor");

    // Another spec: the first MAX_ACTORS ids are told by name, the rest only counted.
    let mut other = robot.batch(1);
    other.spec_digest = "another".into();
    let mut told = 0;
    for i in 0..actors::MAX_ACTORS + 10 {
        other.actor_id = format!("w{i}");
        told += runner.on_transitions(&actor_key(&other.actor_id), &other.to_bytes(), 64.0).len();
    }
    assert_eq!(told, actors::MAX_ACTORS);
    assert_eq!(runner.trust_summary()["refused_unnamed_actors"], 10);
}

/// A flooding actor takes D's room from itself, not from the others: with room for 2,000
/// transitions, the actor that sent 400 keeps them all while another sends 8,000.
#[test]
fn a_flooding_actor_does_not_push_the_others_out_of_the_replay() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.mbpo.replay_capacity = 2000;
    cfg.mbpo.min_transitions = 1_000_000;
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(cfg, evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    runner.on_transitions(&actor_key("a0"), &robot.batch(50).to_bytes(), 0.0);
    let mut flood = robot.batch(100);
    flood.actor_id = "flood".into();
    for _ in 0..10 {
        runner.on_transitions(&actor_key("flood"), &flood.to_bytes(), 0.0);
    }
    let trust = runner.trust_summary();
    assert_eq!(trust["replay_by_actor"]["a0"], 400, "{trust}");
    assert_eq!(trust["replay_by_actor"]["flood"], 1600, "{trust}");
}

/// Context requests: at most what the cluster's imaginers use (`imaginers.envs` and a
/// quarter more), and a bounded number and size answered between two turns.
#[test]
fn context_requests_are_bounded_in_size_and_per_turn() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Pendulum::new();
    let mut runner = Runner::new(config(), evaluation(), &robot.spec, evaluator(), dir.path()).unwrap();
    runner.on_transitions(KEY, &robot.batch(100).to_bytes(), 0.0);
    runner.limit_imaginers(ImaginerLimits { envs: 32, steps: 12, histories_per_request: 40 });
    let ask = |count: u32| ContextRequest { count, history: 0, ..Default::default() }.to_bytes();
    let too_many = runner.on_context_request(Some(&ask(41))).unwrap_err();
    assert!(too_many.contains("between 1 and 40") && too_many.contains("imaginers.envs"), "{too_many}");
    runner.turn(0.0).unwrap();
    // Four of the largest requests, then the turn must come first.
    for _ in 0..4 {
        assert!(runner.may_answer_contexts());
        assert_eq!(runner.on_context_request(Some(&ask(40))).unwrap().count, 40);
    }
    assert!(!runner.may_answer_contexts(), "four largest requests per turn");
    runner.turn(0.1).unwrap();
    // Requests that sample nothing count too.
    let mut answered = 0;
    while runner.may_answer_contexts() {
        assert!(runner.on_context_request(None).is_err());
        answered += 1;
    }
    assert_eq!(answered, MAX_CONTEXT_REQUESTS_PER_TURN);
    runner.turn(0.2).unwrap();
    assert!(runner.may_answer_contexts());
}

/// The core alone: the PPO update beside world-model training.
mod mbpo_core {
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

    /// `r` with the log-probabilities, values and bootstrap values of `m`'s policy, as an
    /// honest imaginer sends it.
    fn signed(m: &Mbpo, mut r: Rollout) -> Rollout {
        let (t, e) = (r.steps as i64, r.envs as i64);
        let obs = tch::Tensor::from_slice(&r.policy_obs).view([t * e, 2]);
        let actions = tch::Tensor::from_slice(&r.action).view([t * e, 1]);
        let eval = tch::no_grad(|| m.ppo().policy().evaluate(&obs, &actions));
        r.log_prob = Vec::<f32>::try_from(&eval.log_prob).unwrap();
        r.value = Vec::<f32>::try_from(&eval.value).unwrap();
        let last = tch::Tensor::from_slice(&r.last_policy_obs).view([e, 2]);
        let v = Vec::<f32>::try_from(&tch::no_grad(|| m.ppo().policy().value(&last))).unwrap();
        let row = ((t - 1) * e) as usize;
        r.timeout_value[row..].copy_from_slice(&v);
        r
    }

    /// Regression: five rollouts of rewards of 1e20 made the learner exit with "PPO update
    /// diverged: loss is inf". An update whose loss is not finite is skipped and counted,
    /// the policy restored, and the next honest update goes on.
    #[test]
    fn a_diverging_update_is_skipped_and_the_policy_restored() {
        tch::manual_seed(5);
        let cfg = MbpoConfig {
            min_transitions: 100,
            gru_hidden: 8,
            head_hidden: 8,
            rollouts_per_update: 1,
            ..MbpoConfig::default()
        };
        let mut m = Mbpo::new(cfg, &spec(), tch::Device::Cpu).unwrap();
        m.add_transitions(&transitions()).unwrap();
        m.publish_policy().unwrap();
        let before = m.ppo().weights_bytes().unwrap();
        // Past the checks (as a bug in them would let it): the update itself must hold.
        let mut huge = signed(&m, rollout(1, 16, 8));
        huge.reward = vec![1e20; 16 * 8];
        m.pending.push(("i0".into(), huge));
        let (update, _) = m.update_policy_beside_model_training(4).unwrap();
        assert!(update.is_none(), "a diverged update is not one");
        assert_eq!(m.trust().updates_skipped, 1);
        assert_eq!(m.ppo().weights_bytes().unwrap(), before, "the policy is as before");
        assert!(m.pending.is_empty(), "its rollouts are gone");
        assert_eq!(m.counters().policy_updates, 0);
        // The sequential update holds the same way.
        let mut huge = signed(&m, rollout(1, 16, 8));
        huge.reward = vec![1e20; 16 * 8];
        m.pending.push(("i0".into(), huge));
        assert!(m.update_policy().unwrap().is_none());
        assert_eq!(m.trust().updates_skipped, 2);
        // An honest rollout trains the restored policy.
        assert_eq!(m.add_rollout_of("i0", signed(&m, rollout(1, 16, 8))), RolloutVerdict::Accepted);
        assert!(m.update_policy().unwrap().is_some());
        assert_ne!(m.ppo().weights_bytes().unwrap(), before);
        assert_eq!(m.counters().policy_updates, 1);
    }

    /// `max_log_std` reaches the world model: its learnable upper log-sigma bound starts there.
    #[test]
    fn the_configured_sigma_bound_starts_the_model_there() {
        for bound in [0.5, -2.0] {
            let cfg = MbpoConfig { max_log_std: bound, gru_hidden: 8, head_hidden: 8, ..MbpoConfig::default() };
            let m = Mbpo::new(cfg, &spec(), tch::Device::Cpu).unwrap();
            let (_, max) = m.trainer().model().log_std_bounds();
            let got = Vec::<f64>::try_from(max.to_kind(tch::Kind::Double)).unwrap();
            assert!(got.iter().all(|v| (v - bound).abs() < 1e-5), "bound {bound}: {got:?}");
        }
        let too_low = MbpoConfig { max_log_std: -6.0, ..MbpoConfig::default() };
        assert!(Mbpo::new(too_low, &spec(), tch::Device::Cpu).is_err(), "a bound below the lower one (-5) is refused");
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
        let mut m = Mbpo::new(cfg, &spec(), tch::Device::Cpu).unwrap();
        m.add_transitions(&transitions()).unwrap();
        assert!(m.has_enough_data());
        let first = m.publish_policy().unwrap();
        assert_eq!(first.version, 1);
        let before = m.ppo().weights_bytes().unwrap();
        let unsigned = rollout(1, 64, 16);
        assert_eq!(
            m.add_rollout_of("i0", unsigned.clone()),
            RolloutVerdict::Refused(RolloutRefusal::LogProb),
            "log-probabilities the policy did not give"
        );
        assert_eq!(m.add_rollout_of("i0", signed(&m, unsigned)), RolloutVerdict::Accepted);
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
