//! `rwm bench offline --task anymal_velocity`: policies from logs alone against online
//! training, all judged on the shifted robot that stands in for the real one (RWM-U, arXiv
//! 2504.16680, Table I: offline from simulated logs, from simulated + real logs, online).
//!
//! Every stage is a real `rwm` process:
//! 1. *simulated logs*: `rwm train-model-free --record --record-every K` on the nominal robot
//!    for `--sim-learning-transitions`, one iteration in K recorded so that the logs hold
//!    `--sim-transitions` from every stage of learning (falls, stumbles and walking: the
//!    logs of only the run's end, a policy that no longer falls, teach the model no falls
//!    and PPO exploits that, docs/results.md); its final policy is the model-free row;
//! 2. *"real" logs*: that policy deployed on the shifted robot (`rwm play --shift --record`),
//!    `--shifted-transitions` of them, as a first deployment of a simulator-trained policy
//!    would be logged;
//! 3. *offline*, once per seed of `--seeds`, `--jobs` at a time: `rwm train-offline` on all
//!    the simulated logs, and on the first `sim - shifted` of them with the shifted logs
//!    (weighted `--shifted-weight`);
//! 4. *online MBPO-PPO* on the nominal simulator: `rwm pretrain` on the simulated logs,
//!    `rwm launch --pretrained` for `--online-budget-s`;
//! 5. *model-free PPO* from scratch on the nominal simulator for `--model-free-budget-s`
//!    (off by default: the first row is model-free PPO already).
//!
//! Then every policy on the same 32 fresh episodes (seed derived from `--seed` or
//! `--eval-seed`, printed) of the nominal and of the shifted robot, and each offline row's
//! mean and spread over its seeds. With `--keep DIR` each finished stage leaves its summary
//! in `DIR/<stage>.json`, and a second run with the same DIR takes it instead of running the
//! stage again, so a stopped comparison goes on where it stopped.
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
    /// Simulated transitions recorded (the offline-from-simulation row's data), spread over
    /// the model-free run.
    #[arg(long, default_value_t = 1_000_000)]
    pub(crate) sim_transitions: u64,
    /// Transitions of the model-free run the logs are drawn from (policy 64 x 64, rsl_rl's
    /// init std 1; it tracks at about 0.9 after 6.6 M).
    #[arg(long, default_value_t = 7_000_000)]
    pub(crate) sim_learning_transitions: u64,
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
    /// Seeds of each offline row (--seed, --seed + 1, ...), each trained from the same logs.
    #[arg(long, default_value_t = 3)]
    pub(crate) seeds: u64,
    /// Offline runs at once (each uses one core).
    #[arg(long, default_value_t = 2)]
    pub(crate) jobs: usize,
    /// Fine-tuning budget of online MBPO-PPO (configs/anymal-2core.toml), seconds; 0 skips it.
    #[arg(long, default_value_t = 2400.0)]
    pub(crate) online_budget_s: f64,
    /// Budget of model-free PPO from scratch on the nominal simulator, seconds; 0 (the
    /// default) skips it, the logs' own run being the model-free row.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) model_free_budget_s: f64,
    /// Seed of the logs and of the first offline run.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Seed of the final evaluation episodes (default: derived from --seed).
    #[arg(long)]
    pub(crate) eval_seed: Option<u64>,
    /// Keep the runs' folders here instead of a temporary one; a finished stage found here
    /// is not run again.
    #[arg(long)]
    pub(crate) keep: Option<PathBuf>,
}

/// One row: how a policy was made and how it does on both robots.
struct Row {
    method: String,
    /// The offline rows' seed, to group them.
    seed: Option<u64>,
    sim: u64,
    shifted: u64,
    online: u64,
    wall_s: f64,
    policy: PathBuf,
}

/// A stage's wall time and summary (its last line of JSON), from `dir/<key>.json` if an
/// earlier run with the same folder finished it, else by running it (after removing what a
/// stopped run of it left in `outputs`) and saving them there.
fn cached_stage(
    dir: &Path,
    key: &str,
    name: &str,
    args: &[String],
    outputs: &[&Path],
) -> anyhow::Result<(f64, serde_json::Value)> {
    let file = dir.join(format!("{key}.json"));
    if let Ok(text) = std::fs::read_to_string(&file) {
        let saved: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("reading {} (delete it to run the stage again)", file.display()))?;
        if saved["args"] == serde_json::json!(identity(args)) {
            eprintln!("  [{name}] finished before: {}", file.display());
            let wall_s = saved["wall_s"].as_f64().with_context(|| format!("{} has no wall_s", file.display()))?;
            return Ok((wall_s, saved["summary"].clone()));
        }
        eprintln!("  [{name}] {} was made with other flags: running the stage again", file.display());
    }
    for out in outputs {
        if out.exists() {
            std::fs::remove_dir_all(out)
                .with_context(|| format!("removing {} left by a stopped run", out.display()))?;
        }
    }
    let (wall_s, stdout) = super::run_stage_logged(name, args, Some(&dir.join(format!("{key}.log"))))?;
    let summary = last_json(&stdout).unwrap_or_default();
    let saved = serde_json::json!({ "args": identity(args), "wall_s": wall_s, "summary": summary });
    std::fs::write(&file, serde_json::to_string_pretty(&saved)?)
        .with_context(|| format!("writing {}", file.display()))?;
    Ok((wall_s, summary))
}

/// What makes a stage the same stage: its flags, less the port and cluster name that every
/// launch picks afresh.
fn identity(args: &[String]) -> Vec<String> {
    let mut out = Vec::with_capacity(args.len());
    for (i, arg) in args.iter().enumerate() {
        let fresh = i > 0 && matches!(args[i - 1].as_str(), "--listen" | "--cluster");
        out.push(if fresh { String::from("*") } else { arg.clone() });
    }
    out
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
    if a.sim_learning_transitions < a.sim_transitions {
        bail!(
            "--sim-learning-transitions {} must be at least --sim-transitions {}: the logs are the end of that run",
            a.sim_learning_transitions,
            a.sim_transitions
        );
    }
    if a.seeds == 0 || a.jobs == 0 {
        bail!("--seeds {} and --jobs {} must be at least 1", a.seeds, a.jobs);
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
        "rwm bench offline: {} on anymal, {} of {} simulated + {} shifted ({}) transitions; offline rows {} x {} seeds; final evaluation seed {eval_seed}; runs in {}",
        a.task,
        a.sim_transitions,
        a.sim_learning_transitions,
        a.shifted_transitions,
        a.shift,
        config.display(),
        a.seeds,
        dir.display()
    );
    let s = |x: &str| x.to_owned();
    let path = |p: &Path| p.display().to_string();
    let seed = a.seed.to_string();
    let mut rows = Vec::new();

    // 1. Simulated logs: one iteration in `every` of a model-free run, and its final policy.
    let sim = dir.join("sim");
    let mf_at = dir.join("model-free-at-data");
    let per_iteration = 128 * 24;
    let iterations = a.sim_learning_transitions.div_ceil(per_iteration);
    let every = (iterations * per_iteration / a.sim_transitions).max(1);
    let (sim_s, sim_summary) = cached_stage(
        &dir,
        "sim-logs",
        "simulated logs",
        &model_free_args(&[
            s("--hidden"),
            s("64,64"),
            s("--iterations"),
            iterations.to_string(),
            s("--budget-s"),
            s("1000000"),
            s("--eval-every"),
            s("200"),
            s("--seed"),
            seed.clone(),
            s("--record"),
            path(&sim),
            s("--record-every"),
            every.to_string(),
            s("--save"),
            path(&mf_at),
        ]),
        &[&sim, &mf_at],
    )?;
    let learned = sim_summary["transitions"].as_u64().context("rwm train-model-free printed no transition count")?;
    let sim_n = rwm_protocol::log::read_dataset(&[sim.join("mcap")])?.transitions() as u64;
    rows.push(Row {
        method: s("model-free PPO (its last transitions: the logs)"),
        seed: None,
        sim: 0,
        shifted: 0,
        online: learned,
        wall_s: sim_s,
        policy: mf_at.clone(),
    });

    // 2. The "real" logs: that policy on the shifted robot.
    let shifted = dir.join("shifted");
    let episodes = a.shifted_transitions.div_ceil(1000).max(1);
    let (shifted_s, _) = cached_stage(
        &dir,
        "shifted-logs",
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
        &[&shifted],
    )?;
    let shifted_n = rwm_protocol::log::read_dataset(&[shifted.join("mcap")])?.transitions() as u64;

    // 3. Offline, from simulation alone and from both, every seed, `--jobs` at a time.
    let kept = sim_n - shifted_n.min(sim_n);
    let sim_only = vec![s("--dataset"), path(&sim.join("mcap"))];
    let mixed = vec![
        s("--dataset"),
        path(&sim.join("mcap")),
        s("--dataset"),
        path(&shifted.join("mcap")),
        s("--weights"),
        format!("1,{}", a.shifted_weight),
        s("--max-transitions"),
        format!("{kept},0"),
    ];
    // (row, key, data, seed)
    let mut offline_runs = Vec::new();
    for k in 0..a.seeds {
        let run_seed = a.seed + k;
        offline_runs.push((0usize, format!("offline-sim-{run_seed}"), &sim_only, run_seed));
        offline_runs.push((1usize, format!("offline-mixed-{run_seed}"), &mixed, run_seed));
    }
    let offline_args = |key: &str, data: &[String], run_seed: u64| -> Vec<String> {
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
            run_seed.to_string(),
            s("--out"),
            path(&dir.join(key)),
        ]);
        args
    };
    let mut finished: Vec<(usize, u64, f64, serde_json::Value)> = Vec::new();
    for wave in offline_runs.chunks(a.jobs) {
        let results: Vec<anyhow::Result<(f64, serde_json::Value)>> = std::thread::scope(|scope| {
            let handles: Vec<_> = wave
                .iter()
                .map(|(row, key, data, run_seed)| {
                    let args = offline_args(key, data, *run_seed);
                    let name = format!(
                        "offline, {}, seed {run_seed}",
                        if *row == 0 { "simulated logs" } else { "simulated + shifted logs" }
                    );
                    let dir = &dir;
                    scope.spawn(move || cached_stage(dir, key, &name, &args, &[&dir.join(key)]))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("an offline stage panicked"))))
                .collect()
        });
        for ((row, _, _, run_seed), result) in wave.iter().zip(results) {
            let (t, summary) = result?;
            finished.push((*row, *run_seed, t, summary));
        }
    }
    for (row, run_seed, t, summary) in finished {
        let policy = PathBuf::from(summary["checkpoint"].as_str().context("rwm train-offline wrote no checkpoint")?);
        rows.push(if row == 0 {
            Row {
                method: format!("offline, simulated logs, seed {run_seed}"),
                seed: Some(run_seed),
                sim: sim_n,
                shifted: 0,
                online: 0,
                wall_s: t,
                policy,
            }
        } else {
            Row {
                method: format!("offline, sim + shifted x{}, seed {run_seed}", a.shifted_weight),
                seed: Some(run_seed),
                sim: kept,
                shifted: shifted_n,
                online: 0,
                wall_s: t + shifted_s,
                policy,
            }
        });
    }

    // 4. Online MBPO-PPO on the nominal simulator, pretrained on the simulated logs.
    if a.online_budget_s > 0.0 {
        let pretrained = dir.join("pretrained");
        let (pre_s, _) = cached_stage(
            &dir,
            "online-pretrain",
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
            &[&pretrained],
        )?;
        let port = free_local_port()?;
        let (launch_s, summary) = cached_stage(
            &dir,
            "online-fine-tune",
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
            &[&dir.join("online")],
        )?;
        let online = summary["recorder"]["transitions"]
            .as_u64()
            .context("rwm launch's summary counts no recorded transitions: the online row's data is unknown")?;
        let policy = summary["final_evaluation"]["policy"].as_str().context("rwm launch made no final evaluation")?;
        rows.push(Row {
            method: s("online MBPO-PPO (nominal simulator)"),
            seed: None,
            sim: sim_n,
            shifted: 0,
            online,
            wall_s: pre_s + launch_s,
            policy: PathBuf::from(policy),
        });
    }

    // 5. Model-free PPO from scratch on the nominal simulator.
    if a.model_free_budget_s > 0.0 {
        let mf = dir.join("model-free");
        let (t, summary) = cached_stage(
            &dir,
            "model-free",
            "model-free PPO",
            &model_free_args(&[
                s("--hidden"),
                s("64,64"),
                s("--budget-s"),
                a.model_free_budget_s.to_string(),
                s("--seed"),
                (a.seed + 1).to_string(),
                s("--save"),
                path(&mf),
            ]),
            &[&mf],
        )?;
        rows.push(Row {
            method: s("model-free PPO from scratch"),
            seed: None,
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
    // Offline scores by row kind (0 sim, 1 mixed): (nominal, shifted) per seed.
    let mut by_kind: [Vec<(f64, f64)>; 2] = [Vec::new(), Vec::new()];
    for r in &rows {
        let nominal = evaluate_on(&a.task, &r.policy, RobotShift::default(), eval_seed)?;
        let shifted = evaluate_on(&a.task, &r.policy, a.shift, eval_seed)?;
        if r.seed.is_some() {
            by_kind[usize::from(r.shifted > 0)].push((nominal.score, shifted.score));
        }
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
    for (kind, scores) in ["offline, simulated logs", "offline, sim + shifted"].iter().zip(&by_kind) {
        let (n, sh): (Vec<f64>, Vec<f64>) = scores.iter().copied().unzip();
        let (nm, ns) = mean_sd(&n);
        let (sm, ss) = mean_sd(&sh);
        println!("  {kind}, {} seeds: nominal {nm:.3} +- {ns:.3}, shifted {sm:.3} +- {ss:.3}", scores.len());
    }
    println!("  (tracking and falls of 32; shifted robot {}; evaluation seed {eval_seed})", a.shift);
    println!("  RWM-U (Table I, ANYmal D, real robot): offline 1 M simulated 0.82, 800 k simulated + 200 k real 0.91 +- 0.03, online PPO 0.88");
    if a.keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}

/// Mean and sample standard deviation (0 for fewer than two values).
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_is_the_same_whatever_port_its_launch_picked() {
        let args = |port: &str| -> Vec<String> {
            ["launch", "--duration", "60", "--listen", port, "--cluster", port].iter().map(|s| s.to_string()).collect()
        };
        assert_eq!(identity(&args("tcp/127.0.0.1:7001")), identity(&args("tcp/127.0.0.1:7002")));
        let mut longer = args("x");
        longer[2] = "120".into();
        assert_ne!(identity(&longer), identity(&args("x")));
    }

    #[test]
    fn a_finished_stage_is_taken_from_its_file_and_a_changed_one_runs_again() {
        let dir = tempfile::tempdir().unwrap();
        let args: Vec<String> = vec!["--version".into()];
        // A saved stage with these flags: its summary comes back without running anything.
        let saved = serde_json::json!({ "args": identity(&args), "wall_s": 12.5, "summary": { "transitions": 7 } });
        std::fs::write(dir.path().join("k.json"), saved.to_string()).unwrap();
        let (wall_s, summary) = cached_stage(dir.path(), "k", "test", &args, &[]).unwrap();
        assert_eq!((wall_s, summary["transitions"].as_u64()), (12.5, Some(7)));
        // Other flags: the stage runs (here `rwm --version` through the test binary fails,
        // which shows it was started) and what it left is removed first.
        let left = dir.path().join("left");
        std::fs::create_dir_all(&left).unwrap();
        let other: Vec<String> = vec!["--no-such-flag".into()];
        assert!(cached_stage(dir.path(), "k", "test", &other, &[&left]).is_err());
        assert!(!left.exists());
    }

    #[test]
    fn mean_and_spread() {
        let (m, s) = mean_sd(&[0.8, 0.9, 1.0]);
        assert!((m - 0.9).abs() < 1e-12 && (s - 0.1).abs() < 1e-12, "{m} {s}");
        assert_eq!(mean_sd(&[0.5]), (0.5, 0.0));
    }
}
