//! Where a swing-up policy's pole is during the final window of its evaluation episodes: per
//! episode the mean and largest |theta| and the mean theta (an offset shows a biased hold,
//! a large maximum a pole that falls or wobbles).
//!
//! Usage: `cargo run --release -p rwm-learner --example inspect_policy -- POLICY_DIR
//! [episodes] [seed]` where POLICY_DIR holds `policy.json` and `policy.safetensors` (a
//! checkpoint's `policy/` folder).
use anyhow::Context;
use rwm_actors::{robot_by_name, Robot, StepBatch};
use rwm_nets::policy::PolicyRunner;

fn main() -> anyhow::Result<()> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).context("usage: inspect_policy POLICY_DIR")?);
    let episodes: usize = std::env::args().nth(2).map_or(Ok(16), |s| s.parse())?;
    let seed: u64 = std::env::args().nth(3).map_or(Ok(7_000_001), |s| s.parse())?;
    let config = std::fs::read_to_string(dir.join("policy.json"))?;
    let weights = std::fs::read(dir.join("policy.safetensors"))?;
    let policy = PolicyRunner::new(&config, &weights, true)?;
    let mut env = robot_by_name("pendulum", None, episodes, seed)?;
    let info = env.info().clone();
    let obs_dim = info.layouts.observation.dim;
    let (steps, last) = (500, 100);
    let mut thetas = vec![Vec::new(); episodes];
    let mut actions_seen = vec![Vec::new(); episodes];
    let mut rows = StepBatch::new(&info.layouts);
    for t in 0..steps {
        let actions = policy.act(env.policy_observations(), episodes)?;
        rows.clear();
        env.step(&actions, &mut rows)?;
        if t >= steps - last {
            for i in 0..episodes {
                let o = &rows.next_obs[i * obs_dim..(i + 1) * obs_dim];
                thetas[i].push(o[1].atan2(o[0]));
                actions_seen[i].push(actions[i]);
            }
        }
    }
    let mut total = 0.0;
    for (i, th) in thetas.iter().enumerate() {
        let inside = th.iter().filter(|t| t.abs() < 0.2).count() as f32 / th.len() as f32;
        total += inside;
        let mean = th.iter().sum::<f32>() / th.len() as f32;
        let mean_abs = th.iter().map(|t| t.abs()).sum::<f32>() / th.len() as f32;
        let max_abs = th.iter().fold(0.0f32, |m, t| m.max(t.abs()));
        let a = &actions_seen[i];
        let a_mean = a.iter().sum::<f32>() / a.len() as f32;
        println!(
            "episode {i:2}: inside {inside:.2} mean theta {mean:+.3} mean |theta| {mean_abs:.3} max |theta| {max_abs:.3} mean action {a_mean:+.3}"
        );
    }
    println!("upright fraction {:.3}", total / episodes as f32);
    Ok(())
}
