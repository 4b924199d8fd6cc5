//! Model-free PPO on `pendulum_swingup` until the swing-up success criterion holds (the pole
//! within 0.2 rad of upright for at least 90% of the last 2 s of a 10 s episode, averaged
//! over 16 evaluation episodes from random hanging starts) or the wall-time budget ends.
//!
//! Prints one line per iteration (`charts/…`, `losses/…` names) and a summary.
//!
//! Usage: `cargo run --release -p rwm-learner --example model_free_pendulum -- [budget_s]
//! [envs] [steps_per_iteration] [seed] [keep]` (defaults: 600 s, 64 envs, 32 steps, seed 0;
//! `keep`: go on training after the first success, to see whether it holds).
use std::process::ExitCode;

use rwm_learner::model_free::{train, ModelFreeConfig};

fn arg<T: std::str::FromStr>(i: usize, default: T) -> T {
    std::env::args().nth(i).and_then(|s| s.parse().ok()).unwrap_or(default)
}

fn main() -> ExitCode {
    tch::set_num_threads(1);
    let cfg = ModelFreeConfig {
        robot: "pendulum".into(),
        task: Some("pendulum_swingup".into()),
        budget_seconds: Some(arg(1, 600.0)),
        envs: arg(2, 64),
        steps_per_iteration: arg(3, 32),
        seed: arg(4, 0),
        iterations: usize::MAX,
        eval_every: 10,
        stop_at_success: if std::env::args().nth(5).as_deref() == Some("keep") { None } else { Some(0.9) },
        ..ModelFreeConfig::default()
    };
    println!("config: {}", serde_json::to_string(&cfg).unwrap_or_default());
    let result = train(&cfg, |r| {
        let eval = r.eval.as_ref().map_or(String::new(), |e| {
            format!(" eval/success {:.3} eval/return {:.2} eval/terminated {}", e.score, e.mean_return, e.falls)
        });
        println!(
            "iter {:4} charts/global_step {:8} charts/wall_s {:7.1} charts/episodic_return {:7.3} losses/value_loss {:.4} losses/approx_kl {:.4} losses/clipfrac {:.3} charts/learning_rate {:.2e} charts/action_std {:.3}{eval}",
            r.iteration,
            r.transitions,
            r.wall_s,
            r.mean_episode_return.unwrap_or(f64::NAN),
            r.update.value_loss,
            r.update.approx_kl,
            r.update.clip_fraction,
            r.update.learning_rate,
            r.update.action_std,
        );
    });
    match result {
        Ok(t) => {
            if let (Some(last), Some(best)) = (&t.last, &t.best_eval) {
                println!(
                    "summary: transitions {} wall_s {:.1} (+ eval {:.1}) final_success {:.3} best_success {:.3}",
                    last.transitions,
                    last.wall_s,
                    last.eval_s,
                    last.eval.as_ref().map_or(f64::NAN, |e| e.score),
                    best.score
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("model_free_pendulum: {e}");
            ExitCode::FAILURE
        }
    }
}
