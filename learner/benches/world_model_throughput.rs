//! Windows per second of dual-autoregressive world-model training at the paper's
//! configuration (batch 1024, M 32, N 8, GRU 2 x 256, heads 128, ANYmal D sizes: obs 45,
//! act 12, privileged 8 of which 8 contacts), and world-model steps per second in
//! imagination (4096 environments), GRUCell against the fused sequence kernel.
//!
//! ```text
//! cargo bench -p rwm-learner --bench world_model_throughput -- [--device cpu|cuda]
//!     [--threads 2] [--batch 1024] [--history 32] [--forecast 8] [--steps 5] [--loss nll|mse]
//! ```
//!
//! The PyTorch reference is `world_model_reference.py` beside this file (same
//! architecture, same loss, same optimizer).

use std::time::Instant;

use anyhow::{bail, Context as _};
use rwm_learner::replay::Windows;
use rwm_learner::world_model_training::{ObsLoss, TrainConfig, WorldModelTrainer};
use rwm_nets::world_model::WorldModelConfig;
use tch::{Device, Kind, Tensor};

struct Args {
    device: Device,
    threads: i32,
    batch: usize,
    history: usize,
    forecast: usize,
    steps: usize,
    loss: ObsLoss,
    envs: i64,
}

fn parse() -> anyhow::Result<Args> {
    let mut a = Args {
        device: Device::Cpu,
        threads: 2,
        batch: 1024,
        history: 32,
        forecast: 8,
        steps: 5,
        loss: ObsLoss::GaussianNll,
        envs: 4096,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        if flag == "--bench" {
            continue;
        }
        let mut value = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--device" => {
                a.device = match value()?.as_str() {
                    "cpu" => Device::Cpu,
                    "cuda" => Device::cuda_if_available(),
                    other => bail!("unknown device {other:?}: cpu or cuda"),
                }
            }
            "--threads" => a.threads = value()?.parse()?,
            "--batch" => a.batch = value()?.parse()?,
            "--history" => a.history = value()?.parse()?,
            "--forecast" => a.forecast = value()?.parse()?,
            "--steps" => a.steps = value()?.parse()?,
            "--envs" => a.envs = value()?.parse()?,
            "--loss" => {
                a.loss = match value()?.as_str() {
                    "nll" => ObsLoss::GaussianNll,
                    "mse" => ObsLoss::SampledMse,
                    other => bail!("unknown loss {other:?}: nll or mse"),
                }
            }
            other => bail!("unknown flag {other:?}"),
        }
    }
    Ok(a)
}

/// Random windows of ANYmal D sizes. Shapes as in [`Windows`].
fn windows(batch: usize, len: usize, cfg: &WorldModelConfig) -> anyhow::Result<Windows> {
    let values = |width: usize| -> anyhow::Result<Vec<f32>> {
        Ok(Vec::<f32>::try_from(&Tensor::randn([(batch * len * width) as i64], (Kind::Float, Device::Cpu)))?)
    };
    let contacts =
        Tensor::rand([(batch * len * cfg.priv_dim) as i64], (Kind::Float, Device::Cpu)).gt(0.5).to_kind(Kind::Float);
    Ok(Windows {
        batch,
        len,
        obs_dim: cfg.obs_dim,
        act_dim: cfg.act_dim,
        priv_dim: cfg.priv_dim,
        obs: values(cfg.obs_dim)?,
        action: values(cfg.act_dim)?,
        next_obs: values(cfg.obs_dim)?,
        next_privileged: Vec::<f32>::try_from(&contacts)?,
        terminated: vec![0.0; batch * len],
    })
}

fn main() -> anyhow::Result<()> {
    let a = parse()?;
    tch::set_num_threads(a.threads);
    tch::manual_seed(0);
    let model_cfg = WorldModelConfig::new(45, 12, 8, (0..8).collect());
    let cfg = TrainConfig {
        history: a.history,
        forecast: a.forecast,
        batch: a.batch,
        loss: a.loss,
        ..TrainConfig::default()
    };
    println!(
        "world_model_throughput: device {:?}, threads {}, batch {}, M {}, N {}, GRU {}x{}, heads {}, obs {} act {} priv {}, loss {:?}",
        a.device,
        tch::get_num_threads(),
        cfg.batch,
        cfg.history,
        cfg.forecast,
        model_cfg.gru_layers,
        model_cfg.gru_hidden,
        model_cfg.head_hidden,
        model_cfg.obs_dim,
        model_cfg.act_dim,
        model_cfg.priv_dim,
        cfg.loss
    );
    let mut trainer = WorldModelTrainer::new(cfg.clone(), model_cfg.clone(), a.device)?;
    let w = windows(cfg.batch, cfg.window_len(), &model_cfg)?;

    // Training: one warm-up step, then `steps` timed ones (data conversion included).
    trainer.train_step(&w)?;
    let start = Instant::now();
    for _ in 0..a.steps {
        trainer.train_step(&w)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "train_step: {:.1} windows/s ({:.3} s per step of {} windows, {} steps)",
        (a.steps * cfg.batch) as f64 / seconds,
        seconds / a.steps as f64,
        cfg.batch,
        a.steps
    );

    // Imagination: one world-model step for `envs` environments, no gradient.
    let model = trainer.model();
    let obs = Tensor::randn([a.envs, model_cfg.obs_dim as i64], (Kind::Float, a.device));
    let act = Tensor::randn([a.envs, model_cfg.act_dim as i64], (Kind::Float, a.device));
    let hidden = model.init_hidden(a.envs);
    tch::no_grad(|| {
        let time = |f: &dyn Fn() -> Tensor| {
            let _ = f();
            let start = Instant::now();
            let reps = 20;
            for _ in 0..reps {
                let _ = f().sum(Kind::Float).double_value(&[]);
            }
            start.elapsed().as_secs_f64() / reps as f64
        };
        let (obs_n, act_n) = (model.normalize_obs(&obs), model.normalize_act(&act));
        let cell = time(&|| model.step_normalized(&obs_n, &act_n, &hidden).1);
        let seq = time(&|| model.step_sequence_kernel(&obs_n, &act_n, &hidden).1);
        println!(
            "imagination step, {} envs: GRUCell {:.2} ms ({:.0} env-steps/s), sequence kernel length 1 {:.2} ms ({:.0} env-steps/s)",
            a.envs,
            cell * 1e3,
            a.envs as f64 / cell,
            seq * 1e3,
            a.envs as f64 / seq
        );
    });
    Ok(())
}
