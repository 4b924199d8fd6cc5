//! PPO inside a fixed world model, in one process and on one core: the MBPO-PPO policy
//! loop (paper Algorithm 1, steps 3-5) without the cluster, the actors or world-model
//! training, to see whether PPO improves the imagined return and what that does in the
//! true simulator (paper Fig. 5).
//!
//! Usage: `cargo run --release -p rwm-learner --example imagined_ppo -- CHECKPOINT MCAP_DIR
//! [iterations]`, CHECKPOINT a `ckpt-*` folder (e.g. from `rwm pretrain`), MCAP_DIR the
//! recording whose histories start the imagined episodes. Settings by environment:
//! ROBOT (anymal), ENVS (256), STEPS (32), PERSISTENT (1), HORIZON (100), NOISE (1),
//! EVAL_EVERY (25 iterations), HIDDEN, GAIN, INIT_STD (a fresh policy with these sizes, actor
//! output gain and initial std instead of the checkpoint's), DETERMINISTIC (0: sample
//! o_{t+1}; 1: the predicted mean), SKIP (0: the share of the recording's first batches
//! left out of the replay), PENALTY (0: RWM-U's lambda on the ensemble's disagreement),
//! RELATIVE (0; 1: charge only u beyond its level on the real histories), STOP (0: stop an
//! imagined episode once u exceeds this factor of its 95th percentile on the real
//! histories); the ensemble is the checkpoint's.
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use rwm_imaginer::{Imagination, ImaginationConfig};
use rwm_learner::policy_eval::{evaluate_policy, PolicyEvalConfig};
use rwm_learner::runner::Mbpo;
use rwm_protocol::spec::spec_digest;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: imagined_ppo CHECKPOINT MCAP_DIR [iterations]";
    let checkpoint = PathBuf::from(args.next().context(usage)?);
    let data = PathBuf::from(args.next().context(usage)?);
    let iterations: usize = args.next().map_or(Ok(200), |s| s.parse())?;
    let robot_name: String = env_or("ROBOT", "anymal".to_string());
    let (envs, steps) = (env_or("ENVS", 256usize), env_or("STEPS", 32usize));
    let persistent = env_or("PERSISTENT", 1u8) == 1;
    let cfg = ImaginationConfig {
        steps,
        horizon: env_or("HORIZON", 100usize),
        observation_noise: env_or("NOISE", 1u8) == 1,
        deterministic_model: env_or("DETERMINISTIC", 0u8) == 1,
        uncertainty_penalty: env_or("PENALTY", 0.0f64),
        uncertainty_relative: env_or("RELATIVE", 0u8) == 1,
        uncertainty_stop: env_or("STOP", 0.0f64),
    };
    let eval_every = env_or("EVAL_EVERY", 25usize);
    tch::set_num_threads(1);
    tch::manual_seed(0);

    let robot = rwm_actors::robot_by_name(&robot_name, None, 1, 0)?;
    let spec = rwm_actors::spec_of(&robot, "cluster");
    drop(robot);
    let task = rwm_actors::task_by_name(&spec.task)?;
    let mut mbpo = Mbpo::load_checkpoint(&checkpoint, &spec, tch::Device::Cpu)?;
    if std::env::var("HIDDEN").is_ok() || std::env::var("GAIN").is_ok() || std::env::var("INIT_STD").is_ok() {
        // A fresh policy of other sizes or initialization beside the checkpoint's world model.
        let mut c = mbpo.config().clone();
        if let Ok(hidden) = std::env::var("HIDDEN") {
            c.policy_hidden = hidden.split(',').map(str::parse).collect::<Result<_, _>>()?;
        }
        c.policy_output_gain = env_or("GAIN", c.policy_output_gain);
        c.policy_init_std = env_or("INIT_STD", c.policy_init_std);
        let trainer_dir = checkpoint.join("world_model");
        let mut fresh = Mbpo::new(c, &spec, tch::Device::Cpu)?;
        fresh.load_world_model(&trainer_dir)?;
        mbpo = fresh;
    }
    let dataset = rwm_protocol::log::read_dataset(std::slice::from_ref(&data))?;
    let digest = spec_digest(&spec);
    let mut added = 0;
    // SKIP: the share of the recording's first batches left out of the replay (e.g. the
    // early, falling policies of a model-free run).
    let skip = (env_or("SKIP", 0.0f64) * dataset.batches.len() as f64) as usize;
    for b in dataset.batches.iter().skip(skip).filter(|b| b.spec_digest == digest) {
        added += mbpo.add_transitions(b)?;
    }
    let history = mbpo.config().world_model.history;
    println!(
        "imagined PPO on {}: {added} replay transitions, {envs} envs x {steps} steps, persistent {persistent}, horizon {}, noise {}",
        spec.task, cfg.horizon, cfg.observation_noise
    );
    let names: Vec<&str> = task.reward_terms().iter().map(|t| t.name).collect();
    println!("terms: {}", names.join(" "));
    mbpo.set_live_imaginers(1);
    let _ = mbpo.publish_policy()?;
    let mut imagination = Imagination::new(envs);
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(1);
    let started = Instant::now();
    for it in 0..iterations {
        if !persistent {
            imagination.reset();
        }
        let contexts = mbpo.contexts(imagination.histories_wanted(), history)?;
        let policy = mbpo.ppo().policy();
        let (mut rollout, stats) =
            imagination.rollout(mbpo.trainer().model(), policy, task.as_ref(), &contexts, &cfg, &mut rng)?;
        rollout.policy_version = mbpo.counters().policy_version;
        if env_or("POSITIVE", 0u8) == 1 {
            // legged_gym's only_positive_rewards: a step alive is never worse than none.
            rollout.reward.iter_mut().for_each(|r| *r = r.max(0.0));
        }
        let _ = mbpo.add_rollout(rollout);
        let update = mbpo.update_policy()?.context("no update")?.0;
        let _ = mbpo.publish_policy()?;
        let terms: Vec<String> = stats.terms.iter().map(|t| format!("{t:.4}")).collect();
        let mut line = format!(
            "it {it:4} {:6.0}s imagined/step {:.4} u {:.4} term {} timeout {} std {:.3} vloss {:.4} kl {:.4} | {}",
            started.elapsed().as_secs_f64(),
            stats.mean_reward,
            stats.mean_uncertainty,
            stats.terminations,
            stats.time_outs,
            update.action_std,
            update.value_loss,
            update.approx_kl,
            terms.join(" ")
        );
        if eval_every > 0 && (it % eval_every == 0 || it + 1 == iterations) {
            let e = evaluate_policy(
                &robot_name,
                None,
                None,
                mbpo.ppo().policy(),
                &PolicyEvalConfig { episodes: 16, seed: 7 },
            )?;
            line += &format!(" || true/step {:.4} {}", e.reward_per_step, e.describe());
        }
        println!("{line}");
    }
    Ok(())
}
