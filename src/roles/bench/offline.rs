//! `rwm bench offline --task anymal_velocity`: policies from logs alone against online
//! training, all judged on the shifted robot that stands in for the real one (RWM-U, arXiv
//! 2504.16680, Table I: offline from simulated logs, from simulated + real logs, online).
//!
//! Every stage is a real `rwm` process:
//! 1. *simulated logs*: `rwm train-model-free --record` on the nominal robot until it has
//!    recorded `--sim-transitions` (the data of a sequence of learning policies); its final
//!    policy is the model-free row at those transitions;
//! 2. *"real" logs*: that policy deployed on the shifted robot (`rwm play --shift --record`),
//!    `--shifted-transitions` of them, as a first deployment of a simulator-trained policy
//!    would be logged;
//! 3. *offline*: `rwm train-offline` on all the simulated logs, and on the first
//!    `sim - shifted` of them with the shifted logs (weighted `--shifted-weight`);
//! 4. *online MBPO-PPO* on the nominal simulator: `rwm pretrain` on the simulated logs,
//!    `rwm launch --pretrained` for `--online-budget-s`;
//! 5. *model-free PPO* on the nominal simulator for `--model-free-budget-s`.
//!
//! Then every policy on the same 32 fresh episodes (seed derived from `--seed` or
//! `--eval-seed`, printed) of the nominal and of the shifted robot.
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use rwm_actors::RobotShift;
use rwm_learner::policy_eval::{evaluate_policy_watched, PolicyEvalConfig, PolicyEvaluation, WatchOptions};
use rwm_learner::ppo::Ppo;
use rwm_protocol::session::free_local_port;

use super::last_json;

/// The configuration of the offline rows unless told otherwise.
const OFFLINE_CONFIG: &str = include_str!("../../../configs/anymal-offline.toml");

/// Settings of the offline comparison.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct OfflineArgs {
    /// Task (its built-in robot is used); anymal_velocity.
    #[arg(long, default_value = "anymal_velocity")]
    pub(crate) task: String,
    /// Simulated transitions recorded (the offline-from-simulation row's data).
    #[arg(long, default_value_t = 1_000_000)]
    pub(crate) sim_transitions: u64,
    /// Transitions recorded on the shifted robot; the mixed row trains on these and the
    /// first `sim - shifted` simulated ones.
    #[arg(long, default_value_t = 200_000)]
    pub(crate) shifted_transitions: u64,
    /// Copies of the shifted logs in the world model's data.
    #[arg(long, default_value_t = 4)]
    pub(crate) shifted_weight: u32,
    /// The shifted robot (`real`, or `friction=F,mass=KG,gain=G,effort=E,latency=STEPS`).
    #[arg(long, default_value = "real")]
    pub(crate) shift: RobotShift,
    /// Configuration of the offline rows (default: configs/anymal-offline.toml).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// World-model budget of each offline row and of the online row's pretraining, seconds.
    #[arg(long, default_value_t = 600.0)]
    pub(crate) model_budget_s: f64,
    /// Policy budget of each offline row, seconds.
    #[arg(long, default_value_t = 1200.0)]
    pub(crate) policy_budget_s: f64,
    /// Fine-tuning budget of online MBPO-PPO (configs/anymal-2core.toml), seconds; 0 skips it.
    #[arg(long, default_value_t = 2400.0)]
    pub(crate) online_budget_s: f64,
    /// Budget of model-free PPO on the nominal simulator, seconds; 0 skips it.
    #[arg(long, default_value_t = 420.0)]
    pub(crate) model_free_budget_s: f64,
    /// Seed of every stage.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Seed of the final evaluation episodes (default: derived from --seed).
    #[arg(long)]
    pub(crate) eval_seed: Option<u64>,
    /// Keep the runs' folders here instead of a temporary one.
    #[arg(long)]
    pub(crate) keep: Option<PathBuf>,
}

/// One row: how a policy was made and how it does on both robots.
struct Row {
    method: String,
    sim: u64,
    shifted: u64,
    online: u64,
    wall_s: f64,
    policy: PathBuf,
}

/// Runs the comparison and prints the table.
pub(crate) fn run(a: &OfflineArgs) -> anyhow::Result<()> {
    if a.task != "anymal_velocity" {
        bail!("rwm bench offline runs anymal_velocity (the quadruped of RWM-U), not {}", a.task);
    }
    if a.shifted_transitions >= a.sim_transitions {
        bail!(
            "--shifted-transitions {} must be below --sim-transitions {}: the mixed row replaces that many simulated ones",
            a.shifted_transitions,
            a.sim_transitions
        );
    }
    let dir = match &a.keep {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("rwm-bench-offline-{}", std::process::id())),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let config = match &a.config {
        Some(p) => p.clone(),
        None => {
            let p = dir.join("offline.toml");
            std::fs::write(&p, OFFLINE_CONFIG)?;
            p
        }
    };
    let online_config = dir.join("online.toml");
    std::fs::write(&online_config, super::table1::TWO_CORE_CONFIG)?;
    let eval_seed = a.eval_seed.unwrap_or_else(|| super::table1::eval_seed_of(a.seed) + 17);
    println!(
        "rwm bench offline: {} on anymal, {} simulated + {} shifted ({}) transitions; offline rows {}; final evaluation seed {eval_seed}; runs in {}",
        a.task,
        a.sim_transitions,
        a.shifted_transitions,
        a.shift,
        config.display(),
        dir.display()
    );
    // Each stage's summary: its last line of JSON.
    let stage = |name: &str, args: &[String]| -> anyhow::Result<(f64, serde_json::Value)> {
        let (wall_s, stdout) = super::run_stage(name, args)?;
        Ok((wall_s, last_json(&stdout).unwrap_or_default()))
    };
    let s = |x: &str| x.to_owned();
    let path = |p: &Path| p.display().to_string();
    let seed = a.seed.to_string();
    let mut rows = Vec::new();

    // 1. Simulated logs, and the model-free policy at those transitions.
    let sim = dir.join("sim");
    let mf_at = dir.join("model-free-at-data");
    let per_iteration = 128 * 24;
    let (sim_s, sim_summary) = stage(
        "simulated logs",
        &model_free_args(&[
            s("--iterations"),
            a.sim_transitions.div_ceil(per_iteration).to_string(),
            s("--budget-s"),
            s("1000000"),
            s("--init-std"),
            s("0.5"),
            s("--seed"),
            seed.clone(),
            s("--record"),
            path(&sim),
            s("--save"),
            path(&mf_at),
        ]),
    )?;
    let sim_n = sim_summary["transitions"].as_u64().context("rwm train-model-free printed no transition count")?;
    rows.push(Row {
        method: s("model-free PPO at the logs' size"),
        sim: sim_n,
        shifted: 0,
        online: 0,
        wall_s: sim_s,
        policy: mf_at.clone(),
    });

    // 2. The "real" logs: that policy on the shifted robot.
    let shifted = dir.join("shifted");
    let episodes = a.shifted_transitions.div_ceil(1000).max(1);
    let (shifted_s, _) = stage(
        "shifted logs",
        &[
            s("play"),
            s("--robot"),
            s("anymal"),
            s("--policy"),
            path(&mf_at),
            s("--episodes"),
            episodes.to_string(),
            s("--seconds"),
            s("20"),
            s("--shift"),
            a.shift.to_string(),
            s("--seed"),
            (a.seed + 100).to_string(),
            s("--record"),
            path(&shifted),
        ],
    )?;
    let shifted_n = rwm_protocol::log::read_dataset(&[shifted.join("mcap")])?.transitions() as u64;

    // 3. Offline, from simulation alone and from both.
    let offline = |name: &str, out: &Path, data: &[String]| -> anyhow::Result<(f64, serde_json::Value)> {
        let mut args = vec![s("train-offline"), s("--config"), path(&config)];
        args.extend(data.iter().cloned());
        args.extend([
            s("--model-budget-s"),
            a.model_budget_s.to_string(),
            s("--policy-budget-s"),
            a.policy_budget_s.to_string(),
            s("--eval-every-s"),
            s("300"),
            s("--eval-shift"),
            a.shift.to_string(),
            s("--eval-seed"),
            eval_seed.to_string(),
            s("--seed"),
            seed.clone(),
            s("--out"),
            path(out),
        ]);
        stage(name, &args)
    };
    let (t, summary) =
        offline("offline, simulated logs", &dir.join("offline-sim"), &[s("--dataset"), path(&sim.join("mcap"))])?;
    rows.push(Row {
        method: s("offline (rwm train-offline), simulated logs"),
        sim: sim_n,
        shifted: 0,
        online: 0,
        wall_s: t,
        policy: PathBuf::from(summary["checkpoint"].as_str().context("rwm train-offline wrote no checkpoint")?),
    });
    let kept = sim_n - shifted_n.min(sim_n);
    let (t, summary) = offline(
        "offline, simulated + shifted logs",
        &dir.join("offline-mixed"),
        &[
            s("--dataset"),
            path(&sim.join("mcap")),
            s("--dataset"),
            path(&shifted.join("mcap")),
            s("--weights"),
            format!("1,{}", a.shifted_weight),
            s("--max-transitions"),
            format!("{kept},0"),
        ],
    )?;
    rows.push(Row {
        method: format!("offline, simulated + shifted logs (x{})", a.shifted_weight),
        sim: kept,
        shifted: shifted_n,
        online: 0,
        wall_s: t + shifted_s,
        policy: PathBuf::from(summary["checkpoint"].as_str().context("rwm train-offline wrote no checkpoint")?),
    });

    // 4. Online MBPO-PPO on the nominal simulator, pretrained on the simulated logs.
    if a.online_budget_s > 0.0 {
        let pretrained = dir.join("pretrained");
        let (pre_s, _) = stage(
            "online: pretrain",
            &[
                s("pretrain"),
                s("--config"),
                path(&online_config),
                s("--dataset"),
                path(&sim.join("mcap")),
                s("--steps"),
                s("100000000"),
                s("--budget-s"),
                a.model_budget_s.to_string(),
                s("--report-every"),
                s("1000"),
                s("--out"),
                path(&pretrained),
            ],
        )?;
        let port = free_local_port()?;
        let (launch_s, summary) = stage(
            "online: fine-tune",
            &[
                s("launch"),
                s("--config"),
                path(&online_config),
                s("--pretrained"),
                path(&pretrained),
                s("--replay-from"),
                path(&sim.join("mcap")),
                s("--duration"),
                a.online_budget_s.to_string(),
                s("--run-dir"),
                path(&dir.join("online")),
                s("--listen"),
                format!("tcp/127.0.0.1:{port}"),
                s("--cluster"),
                format!("offline-{port}"),
            ],
        )?;
        let online = summary["recorder"]["transitions"]
            .as_u64()
            .context("rwm launch's summary counts no recorded transitions: the online row's data is unknown")?;
        let policy = summary["final_evaluation"]["policy"].as_str().context("rwm launch made no final evaluation")?;
        rows.push(Row {
            method: s("online MBPO-PPO (nominal simulator)"),
            sim: sim_n,
            shifted: 0,
            online,
            wall_s: pre_s + launch_s,
            policy: PathBuf::from(policy),
        });
    }

    // 5. Model-free PPO on the nominal simulator.
    if a.model_free_budget_s > 0.0 {
        let mf = dir.join("model-free");
        let (t, summary) = stage(
            "model-free PPO",
            &model_free_args(&[
                s("--budget-s"),
                a.model_free_budget_s.to_string(),
                s("--seed"),
                (a.seed + 1).to_string(),
                s("--save"),
                path(&mf),
            ]),
        )?;
        rows.push(Row {
            method: s("model-free PPO (nominal simulator)"),
            sim: 0,
            shifted: 0,
            online: summary["transitions"].as_u64().context("rwm train-model-free printed no transition count")?,
            wall_s: t,
            policy: mf,
        });
    }

    // Every policy on the same fresh episodes of both robots.
    println!();
    println!(
        "  {:<48} {:>10} {:>9} {:>10} {:>8}  {:>16}  {:>16}",
        "method", "sim logs", "shifted", "online sim", "wall (s)", "nominal robot", "shifted robot"
    );
    for r in &rows {
        let nominal = evaluate_on(&a.task, &r.policy, RobotShift::default(), eval_seed)?;
        let shifted = evaluate_on(&a.task, &r.policy, a.shift, eval_seed)?;
        println!(
            "  {:<48} {:>10} {:>9} {:>10} {:>8.0}  {:>9.3} {:>2}/{:<3}  {:>9.3} {:>2}/{:<3}",
            r.method,
            r.sim,
            r.shifted,
            r.online,
            r.wall_s,
            nominal.score,
            nominal.falls,
            nominal.episodes(),
            shifted.score,
            shifted.falls,
            shifted.episodes()
        );
    }
    println!("  (tracking and falls of 32; shifted robot {}; evaluation seed {eval_seed})", a.shift);
    println!("  RWM-U (Table I, ANYmal D, real robot): offline 1 M simulated 0.82, 800 k simulated + 200 k real 0.91 +- 0.03, online PPO 0.88");
    if a.keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}

/// `rwm train-model-free` on the quadruped at the comparison's rollout size, then `more`.
fn model_free_args(more: &[String]) -> Vec<String> {
    let base = ["train-model-free", "--robot", "anymal", "--envs", "128", "--steps-per-iteration", "24"];
    base.iter().map(|x| x.to_string()).chain(more.iter().cloned()).collect()
}

/// `policy` (any folder `rwm play` takes) on 32 fresh episodes of the robot shifted by `shift`.
fn evaluate_on(task: &str, policy: &Path, shift: RobotShift, seed: u64) -> anyhow::Result<PolicyEvaluation> {
    let folder = crate::roles::export::policy_folder(policy)?;
    let ppo =
        Ppo::load(&folder, tch::Device::Cpu).with_context(|| format!("loading the policy in {}", folder.display()))?;
    Ok(evaluate_policy_watched(
        "anymal",
        Some(task),
        None,
        ppo.policy(),
        &PolicyEvalConfig { episodes: 32, seed },
        &WatchOptions { shift, ..WatchOptions::default() },
        &mut |_, _| {},
    )?)
}
