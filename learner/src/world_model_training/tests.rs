//! Smoke and learning tests of dual-autoregressive training on pendulum data from the
//! simulator (rwm-actors), with a tiny model (GRU 1 x 32) so that they run in seconds.

use super::*;
use crate::replay::ReplayBuffer;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rwm_actors::{robot_by_name, Exploration, ExplorationConfig, Robot, StepBatch};
use rwm_protocol::TransitionBatch;

/// `steps` control steps of `envs` pendulums under exploration, as one replay buffer.
fn pendulum_replay(envs: usize, steps: usize, seed: u64) -> ReplayBuffer {
    let mut env = robot_by_name("pendulum", None, envs, seed).unwrap();
    let layouts = env.info().layouts.clone();
    let (o, a, c) = (layouts.observation.dim, layouts.action.dim, layouts.privileged.dim);
    let mut explore = Exploration::new(ExplorationConfig::default(), envs, a, env.info().dt as f32, seed);
    let mut actions = vec![0.0; envs * a];
    let mut rows = StepBatch::new(&layouts);
    let mut replay = ReplayBuffer::new(envs * steps);
    for _ in 0..steps {
        explore.act(&mut actions);
        rows.clear();
        env.step(&actions, &mut rows).unwrap();
        let batch = TransitionBatch {
            actor_id: "sim".into(),
            count: rows.len() as u32,
            env: rows.env.clone(),
            episode: rows.episode.clone(),
            step: rows.step.clone(),
            obs: rows.obs.clone(),
            action: rows.action.clone(),
            reward: rows.reward.clone(),
            next_obs: rows.next_obs.clone(),
            next_privileged: rows.next_privileged.clone(),
            terminated: rows.terminated.clone(),
            truncated: rows.truncated.clone(),
            command: rows.command.clone(),
            ..Default::default()
        };
        replay.add_batch(&batch, o, a, c).unwrap();
    }
    replay
}

fn tiny_model(replay: &ReplayBuffer) -> WorldModelConfig {
    let d = replay.dims().unwrap();
    WorldModelConfig {
        gru_hidden: 32,
        gru_layers: 1,
        head_hidden: 32,
        ..WorldModelConfig::new(d.obs, d.act, d.privileged, vec![])
    }
}

fn tiny_training(loss: ObsLoss) -> TrainConfig {
    TrainConfig { history: 8, forecast: 4, lr: 3e-3, weight_decay: 0.0, batch: 64, loss, ..TrainConfig::default() }
}

/// Trains for `steps` steps; returns the trainer.
fn train(replay: &ReplayBuffer, cfg: TrainConfig, steps: usize, seed: u64) -> WorldModelTrainer {
    tch::manual_seed(seed as i64);
    let mut trainer = WorldModelTrainer::new(cfg, tiny_model(replay), Device::Cpu).unwrap();
    trainer.set_normalization_from(replay).unwrap();
    let mut rng = StdRng::seed_from_u64(seed);
    let len = trainer.config().window_len();
    for _ in 0..steps {
        let w = replay.sample_windows(trainer.config().batch, len, &mut rng).unwrap();
        let stats = trainer.train_step(&w).unwrap();
        assert!(stats.loss.is_finite(), "loss diverged: {stats:?}");
    }
    trainer
}

#[test]
fn learns_pendulum_dynamics_better_than_no_change_with_calibrated_sigma() {
    tch::set_num_threads(1);
    let data = pendulum_replay(16, 400, 1);
    let held_out = pendulum_replay(8, 300, 2);
    // The joint-torque element flips sign where the PD error wraps at +-pi (a target of
    // upright while hanging), so the model only beats "no change" on it once it has
    // learned that boundary: 1500 to 2500 steps at this learning rate, depending on the seed.
    let cfg = TrainConfig { batch: 128, lr: 1e-2, ..tiny_training(ObsLoss::GaussianNll) };
    let trainer = train(&data, cfg, 3000, 3);
    let mut rng = StdRng::seed_from_u64(4);
    let w = held_out.sample_windows(1024, trainer.config().window_len(), &mut rng).unwrap();
    let baseline = trainer.no_change_relative_error(&w).unwrap();
    let sampled = trainer.evaluate(&w).unwrap();
    let mean = trainer.evaluate_with(&w, Feedback::Mean).unwrap();
    eprintln!(
        "held out: no-change error {baseline:.4}, sampled {sampled:?}, mean-feedback error {:.4}",
        mean.relative_error
    );
    assert!(sampled.relative_error < 0.5 * baseline, "error {} vs no-change {baseline}", sampled.relative_error);
    assert!(mean.relative_error < 0.4 * baseline, "error {} vs no-change {baseline}", mean.relative_error);
    assert!(
        (0.8..=1.0).contains(&sampled.coverage_2sigma),
        "2-sigma coverage {} (1-sigma {})",
        sampled.coverage_2sigma,
        sampled.coverage_1sigma
    );
}

/// The release's sampled-MSE loss drives sigma to its floor (see the module docs of
/// `world_model_training`); the Gaussian NLL does not.
#[test]
fn regression_sampled_mse_collapses_sigma_nll_keeps_it() {
    tch::set_num_threads(1);
    let data = pendulum_replay(8, 300, 5);
    let mut rng = StdRng::seed_from_u64(6);
    let mse = train(&data, tiny_training(ObsLoss::SampledMse), 200, 7);
    let nll = train(&data, tiny_training(ObsLoss::GaussianNll), 200, 7);
    let w = data.sample_windows(512, mse.config().window_len(), &mut rng).unwrap();
    let (s_mse, s_nll) = (mse.evaluate(&w).unwrap(), nll.evaluate(&w).unwrap());
    eprintln!(
        "sigma: sampled-MSE {:.4} (2-sigma coverage {:.3}), NLL {:.4} ({:.3})",
        s_mse.mean_std, s_mse.coverage_2sigma, s_nll.mean_std, s_nll.coverage_2sigma
    );
    assert!(s_mse.mean_std < s_nll.mean_std, "{} vs {}", s_mse.mean_std, s_nll.mean_std);
    assert!(s_mse.coverage_2sigma < s_nll.coverage_2sigma);
}

#[test]
fn checkpoint_round_trip_restores_model_optimizer_and_counters() {
    tch::set_num_threads(1);
    let data = pendulum_replay(4, 120, 8);
    let trainer = train(&data, tiny_training(ObsLoss::GaussianNll), 5, 9);
    let dir = tempfile::tempdir().unwrap();
    trainer.save(dir.path()).unwrap();
    let mut loaded = WorldModelTrainer::load(dir.path(), Device::Cpu).unwrap();
    assert_eq!(loaded.steps(), 5);
    assert_eq!(loaded.weights_bytes().unwrap(), trainer.weights_bytes().unwrap());
    assert_eq!(loaded.config_json(), trainer.config_json());
    let w = data.sample_windows(16, trainer.config().window_len(), &mut StdRng::seed_from_u64(10)).unwrap();
    let a = trainer.evaluate_with(&w, Feedback::Mean).unwrap();
    let b = loaded.evaluate_with(&w, Feedback::Mean).unwrap();
    assert_eq!(a.loss, b.loss);
    // The AdamW moments and step count round-trip exactly. (Comparing one more training
    // step of each is not deterministic here: the sampling draws from libtorch's global
    // generator, which tests running in parallel share.)
    let again = tempfile::tempdir().unwrap();
    loaded.save(again.path()).unwrap();
    for file in ["optimizer.safetensors", "world_model.safetensors", "trainer.json"] {
        assert_eq!(
            std::fs::read(dir.path().join(file)).unwrap(),
            std::fs::read(again.path().join(file)).unwrap(),
            "{file}"
        );
    }
    let before = loaded.weights_bytes().unwrap();
    loaded.train_step(&w).unwrap();
    assert_eq!(loaded.steps(), 6);
    assert_ne!(loaded.weights_bytes().unwrap(), before);
}

#[test]
fn teacher_forcing_and_shape_errors() {
    tch::set_num_threads(1);
    let data = pendulum_replay(2, 60, 12);
    let cfg = TrainConfig { forecast: 1, ..tiny_training(ObsLoss::GaussianNll) };
    assert_eq!(cfg.window_len(), 8);
    let mut trainer = WorldModelTrainer::new(cfg, tiny_model(&data), Device::Cpu).unwrap();
    let mut rng = StdRng::seed_from_u64(13);
    let stats = trainer.train_step(&data.sample_windows(8, 8, &mut rng).unwrap()).unwrap();
    assert_eq!(stats.relative_error_per_step.len(), 1);
    let err = trainer.train_step(&data.sample_windows(8, 7, &mut rng).unwrap()).unwrap_err().to_string();
    assert!(err.contains("need 8"), "{err}");
    assert!(WorldModelTrainer::new(
        TrainConfig { forecast: 0, ..TrainConfig::default() },
        tiny_model(&data),
        Device::Cpu
    )
    .is_err());
}

/// RWM-U's bootstrap ensemble of heads: after training, the heads agree on held-out
/// pendulum histories far more than on histories with actions far outside the data
/// (the disagreement is what the imaginers charge as epistemic uncertainty), and
/// training made them agree more on the data than at initialization.
#[test]
fn ensemble_heads_agree_on_the_data_and_disagree_off_it() {
    tch::set_num_threads(1);
    let data = pendulum_replay(16, 300, 3);
    let held_out = pendulum_replay(8, 200, 4);
    let model_cfg = WorldModelConfig { ensemble: 4, ..tiny_model(&data) };
    tch::manual_seed(5);
    let mut trainer = WorldModelTrainer::new(tiny_training(ObsLoss::GaussianNll), model_cfg, Device::Cpu).unwrap();
    trainer.set_normalization_from(&data).unwrap();
    let len = trainer.config().window_len();
    let mut rng = StdRng::seed_from_u64(6);
    let probe = held_out.sample_windows(128, len, &mut rng).unwrap();
    let (o, a) = (probe.obs_dim as i64, probe.act_dim as i64);
    let disagreement = |trainer: &WorldModelTrainer, action_scale: f32| {
        let obs = Tensor::from_slice(&probe.obs).view([128, len as i64, o]);
        let act: Vec<f32> = probe.action.iter().map(|x| x * action_scale).collect();
        let act = Tensor::from_slice(&act).view([128, len as i64, a]);
        tch::no_grad(|| {
            let (pred, _) = trainer.model().warm_up(&obs, &act);
            pred.epistemic().unwrap().mean(Kind::Float).double_value(&[])
        })
    };
    let at_init = disagreement(&trainer, 1.0);
    for _ in 0..600 {
        let w = data.sample_windows(64, len, &mut rng).unwrap();
        assert!(trainer.train_step(&w).unwrap().loss.is_finite());
    }
    let (on_data, off_data) = (disagreement(&trainer, 1.0), disagreement(&trainer, 30.0));
    assert!(on_data < at_init, "training should make the heads agree on the data: {at_init} -> {on_data}");
    assert!(off_data > 3.0 * on_data, "heads should disagree off the data: on {on_data}, off {off_data}");
}

/// A head that sees a noisy feature of a rare event (2 % of the samples) learns to say
/// "never" under the unweighted BCE and finds most of the events under the balanced one:
/// logistic regression on 4,096 samples, the event x > 2.05, the feature x plus noise.
#[test]
fn a_balanced_termination_loss_finds_rare_terminations() {
    tch::manual_seed(3);
    let n = 4096;
    let x = Tensor::randn([n], (Kind::Float, tch::Device::Cpu));
    let feature = &x + Tensor::randn([n], (Kind::Float, tch::Device::Cpu)) * 0.7;
    let d = x.gt(2.05).to_kind(Kind::Float);
    let positives = d.sum(Kind::Float).double_value(&[]);
    assert!((40.0..130.0).contains(&positives), "{positives} events");
    let recall = |balanced: bool| {
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let w = vs.root().zeros("w", &[1]);
        let b = vs.root().zeros("b", &[1]);
        let mut opt = tch::nn::OptimizerConfig::build(tch::nn::Adam::default(), &vs, 0.05).unwrap();
        for _ in 0..400 {
            let logits = &feature * &w + &b;
            opt.backward_step(&termination_loss(&logits, &d, balanced));
        }
        let said = (&feature * &w + &b).gt(0.0).to_kind(Kind::Float);
        (&said * &d).sum(Kind::Float).double_value(&[]) / positives
    };
    let (plain, balanced) = (recall(false), recall(true));
    eprintln!("events found: unweighted {plain:.2}, balanced {balanced:.2} of {positives}");
    assert!(plain < 0.4, "the unweighted head found {plain} of the events");
    assert!(balanced > 0.8, "the balanced head found only {balanced} of the events");
    // No terminal window in a batch: the loss is the plain one.
    let logits = Tensor::from_slice(&[0.3f32, -1.0]);
    let none = Tensor::from_slice(&[0.0f32, 0.0]);
    let diff = (termination_loss(&logits, &none, true) - termination_loss(&logits, &none, false)).abs();
    assert!(diff.double_value(&[]) < 1e-7);
}

/// The calibration of u: the mean, and Pearson's correlation with the error (1 when u grows
/// with it, -1 against it, 0 when either is constant).
#[test]
fn epistemic_calibration_measures_how_u_follows_the_error() {
    let c = epistemic_calibration(&[0.1, 0.2, 0.3], &[1.0, 2.0, 3.0]).unwrap();
    assert!((c.mean - 0.2).abs() < 1e-12 && (c.error_correlation - 1.0).abs() < 1e-12, "{c:?}");
    let against = epistemic_calibration(&[0.3, 0.2, 0.1], &[1.0, 2.0, 3.0]).unwrap();
    assert!((against.error_correlation + 1.0).abs() < 1e-12);
    assert_eq!(epistemic_calibration(&[0.1, 0.1], &[1.0, 5.0]).unwrap().error_correlation, 0.0);
    assert_eq!(epistemic_calibration(&[], &[]), None);
}
