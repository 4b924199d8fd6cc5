//! `rwm bench compare --task anymal_velocity`: the paper's Table 1 on our quadruped.
//!
//! MBPO-PPO as a user runs it, stage by stage, each a real `rwm` process: `rwm collect`
//! (the pretraining recording), `rwm pretrain` (RWM on it), `rwm launch --pretrained`
//! (MBPO-PPO fine-tuning with the simulated actor as the robot). Then model-free PPO on the
//! true simulator, in this process, until it reaches MBPO-PPO's final tracking or its
//! budget runs out, once from its own initialisation and once from MBPO-PPO's (the policy's
//! initial spread and output gain), so that neither method wins by its start. Every final
//! policy is judged on the same fresh evaluation episodes, whose seed is derived from
//! `--seed` (or given with `--eval-seed`), so a configuration tuned on one set of episodes
//! is judged on others; the table gives real transitions, wall time per stage, policy step
//! time, tracking and falls, and the real transitions model-free PPO needed for MBPO-PPO's
//! level (a lower bound when it did not get there).
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rwm_learner::model_free::{train, ModelFreeConfig};
use rwm_learner::policy_eval::{evaluate_policy, PolicyEvalConfig, PolicyEvaluation};
use rwm_learner::ppo::Ppo;
use rwm_nets::policy::PolicyRunner;
use rwm_protocol::session::free_local_port;

use super::last_json;
use crate::config::ClusterConfig;

/// The configuration the comparison runs MBPO-PPO with unless told otherwise.
pub(crate) const TWO_CORE_CONFIG: &str = include_str!("../../../configs/anymal-2core.toml");

/// Settings of the legged comparison.
pub(crate) struct Table1 {
    /// The task (its built-in robot is used).
    pub(crate) task: String,
    /// Real transitions recorded for pretraining.
    pub(crate) collect_transitions: u64,
    /// Wall-time budget of `rwm pretrain`, seconds.
    pub(crate) pretrain_budget_s: f64,
    /// Wall-time budget of the MBPO-PPO run (`rwm launch --duration`), seconds.
    pub(crate) budget_s: f64,
    /// Wall-time budget of model-free PPO, seconds.
    pub(crate) model_free_budget_s: f64,
    /// The cluster configuration of the MBPO run (default: configs/anymal-2core.toml).
    pub(crate) config: Option<PathBuf>,
    /// Seed of collection and model-free PPO.
    pub(crate) seed: u64,
    /// Keep the runs' folders (recording, checkpoints, logs) here instead of a temporary one.
    pub(crate) keep: Option<PathBuf>,
    /// `rwm collect --action-noise` for the pretraining recording.
    pub(crate) action_noise: Option<f32>,
    /// What records the pretraining data.
    pub(crate) collect_with: CollectWith,
    /// Seed of the final evaluation episodes (default: [`eval_seed_of`] `seed`).
    pub(crate) eval_seed: Option<u64>,
    /// Which initialisations model-free PPO is run from.
    pub(crate) model_free_init: ModelFreeInit,
}

/// The final evaluation's seed of a comparison run with `--seed seed`: a set of episodes of
/// its own for every seed, none of them the learner's default final set (7,000,001).
pub(crate) fn eval_seed_of(seed: u64) -> u64 {
    8_000_000 + seed.wrapping_mul(1_009)
}

/// Which initialisations of the policy model-free PPO starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum ModelFreeInit {
    /// Its own (rsl_rl's: initial standard deviation 1, output gain 1).
    Own,
    /// MBPO-PPO's, from the cluster configuration (`policy_init_std`, `policy_output_gain`).
    Mbpo,
    /// Both, one after the other.
    Both,
}

/// What records the pretraining data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum CollectWith {
    /// `rwm train-model-free --record`: PPO from scratch on the simulator, every transition
    /// it collects recorded (the data of a sequence of suboptimal policies).
    ModelFree,
    /// `rwm collect`: the task's data-collection policy (the scripted trot).
    Scripted,
}

/// Model-free PPO's rollout size, in the comparison and in its data collection.
const MODEL_FREE_ENVS: usize = 128;
const MODEL_FREE_STEPS: usize = 24;

/// One row of the table.
struct Row {
    method: &'static str,
    real_transitions: u64,
    stages: Vec<(&'static str, f64)>,
    policy_step_ms: f64,
    evaluation: PolicyEvaluation,
}

/// Runs the comparison and prints the table.
pub(crate) fn run(t: &Table1) -> anyhow::Result<()> {
    let dir = match &t.keep {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("rwm-table1-{}", std::process::id())),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let config_path = match &t.config {
        Some(p) => p.clone(),
        None => {
            let p = dir.join("mbpo.toml");
            std::fs::write(&p, TWO_CORE_CONFIG)?;
            p
        }
    };
    let mut config = ClusterConfig::load(&config_path)?;
    if config.robot.task != t.task {
        bail!(
            "{} trains {} but --task is {}: pass a --config for {}",
            config_path.display(),
            config.robot.task,
            t.task,
            t.task
        );
    }
    // The launcher's final evaluation, and model-free PPO's, on this run's own episodes.
    let eval_seed = t.eval_seed.unwrap_or_else(|| eval_seed_of(t.seed));
    config.evaluation.final_seed = eval_seed;
    let source = config_path.clone();
    let config_path = dir.join("mbpo-run.toml");
    std::fs::write(&config_path, toml::to_string(&config).context("writing the run's configuration")?)
        .with_context(|| format!("writing {}", config_path.display()))?;
    let robot = config.robot.name.clone();
    // The sizes the run uses, for the table (the paper's: policy 128 x 3, GRU 2 x 256,
    // M 32, batch 1024, 4096 imagined envs x 100 steps).
    let c = serde_json::to_value(&config)?;
    let (m, wm, im) = (&c["learner"]["mbpo"], &c["learner"]["mbpo"]["world_model"], &c["imaginers"]);
    let sizes = format!(
        "policy {}, GRU {} x {}, history M {}, forecast N {}, batch {}, imagination {} workers x {} envs, horizon {} steps",
        m["policy_hidden"], m["gru_layers"], m["gru_hidden"], wm["history"], wm["forecast"], wm["batch"], im["count"], im["envs"], im["horizon"]
    );
    println!(
        "rwm bench compare (Table 1): {} on {robot}; MBPO-PPO = collect {} ({:?}) + pretrain {} s + fine-tune {} s ({}, final evaluation seed {eval_seed}), model-free PPO up to {} s; runs in {}",
        t.task,
        t.collect_transitions,
        t.collect_with,
        t.pretrain_budget_s,
        t.budget_s,
        source.display(),
        t.model_free_budget_s,
        dir.display()
    );
    println!("  sizes: {sizes}");
    let stage = super::run_stage;
    let s = |x: &str| x.to_owned();
    let path = |p: &Path| p.display().to_string();

    // MBPO-PPO: collect, pretrain, fine-tune.
    let collect_dir = dir.join("collect");
    let per_iteration = (MODEL_FREE_ENVS * MODEL_FREE_STEPS) as u64;
    let collect_args: Vec<String> = match t.collect_with {
        CollectWith::ModelFree => vec![
            s("train-model-free"),
            s("--robot"),
            robot.clone(),
            s("--task"),
            t.task.clone(),
            s("--envs"),
            MODEL_FREE_ENVS.to_string(),
            s("--steps-per-iteration"),
            MODEL_FREE_STEPS.to_string(),
            s("--iterations"),
            t.collect_transitions.div_ceil(per_iteration).to_string(),
            s("--budget-s"),
            s("1000000"),
            s("--init-std"),
            s("0.5"),
            s("--seed"),
            (t.seed + 1).to_string(),
            s("--record"),
            path(&collect_dir),
        ],
        CollectWith::Scripted => [
            s("collect"),
            s("--robot"),
            robot.clone(),
            s("--task"),
            t.task.clone(),
            s("--transitions"),
            t.collect_transitions.to_string(),
            s("--envs"),
            s("32"),
            s("--seed"),
            t.seed.to_string(),
            s("--out"),
            path(&collect_dir),
        ]
        .into_iter()
        .chain(t.action_noise.iter().flat_map(|n| [s("--action-noise"), n.to_string()]))
        .collect(),
    };
    let (collect_s, collect_out) = stage("collect", &collect_args)?;
    let collected = match t.collect_with {
        CollectWith::ModelFree => last_json(&collect_out)
            .and_then(|j| j["transitions"].as_u64())
            .context("rwm train-model-free printed no summary")?,
        CollectWith::Scripted => t.collect_transitions,
    };
    let pretrained = dir.join("pretrained");
    let (pretrain_s, pretrain_out) = stage(
        "pretrain",
        &[
            s("pretrain"),
            s("--config"),
            path(&config_path),
            s("--dataset"),
            path(&collect_dir.join("mcap")),
            s("--steps"),
            s("100000000"),
            s("--budget-s"),
            t.pretrain_budget_s.to_string(),
            s("--report-every"),
            s("1000"),
            s("--out"),
            path(&pretrained),
        ],
    )?;
    let pretrain_summary = last_json(&pretrain_out);
    let port = free_local_port()?;
    let run_dir = dir.join("mbpo");
    let (launch_s, launch_out) = stage(
        "fine-tune",
        &[
            s("launch"),
            s("--config"),
            path(&config_path),
            s("--pretrained"),
            path(&pretrained),
            s("--replay-from"),
            path(&collect_dir.join("mcap")),
            s("--duration"),
            t.budget_s.to_string(),
            s("--run-dir"),
            path(&run_dir),
            s("--listen"),
            format!("tcp/127.0.0.1:{port}"),
            s("--cluster"),
            format!("table1-{port}"),
        ],
    )?;
    let summary = last_json(&launch_out).context("rwm launch printed no summary")?;
    let evaluation: PolicyEvaluation = serde_json::from_value(summary["final_evaluation"].clone())
        .context("rwm launch made no final evaluation (no policy was trained)")?;
    let online = online_transitions(&summary, &run_dir)?;
    let policy_dir = PathBuf::from(summary["final_evaluation"]["policy"].as_str().unwrap_or_default());
    let mbpo = Row {
        method: "MBPO-PPO (rwm)",
        real_transitions: collected + online,
        stages: vec![("collect", collect_s), ("pretrain", pretrain_s), ("fine-tune", launch_s)],
        policy_step_ms: policy_step_ms(
            &Ppo::load(&policy_dir, tch::Device::Cpu)
                .with_context(|| format!("loading MBPO-PPO's policy in {}", policy_dir.display()))?,
        )?,
        evaluation,
    };

    // Model-free PPO on the true simulator, judged on the same starts, from each start asked for.
    let eval = PolicyEvalConfig { seed: eval_seed, ..config.evaluation.episodes.clone() };
    let inits: Vec<(&'static str, f64, f64)> = {
        let own = ModelFreeConfig::default();
        let (mbpo_std, mbpo_gain) = (config.learner.mbpo.policy_init_std, config.learner.mbpo.policy_output_gain);
        match t.model_free_init {
            ModelFreeInit::Own => vec![("model-free PPO (sim)", own.init_std, own.actor_output_gain)],
            ModelFreeInit::Mbpo => vec![("model-free, MBPO's init", mbpo_std, mbpo_gain)],
            ModelFreeInit::Both => vec![
                ("model-free PPO (sim)", own.init_std, own.actor_output_gain),
                ("model-free, MBPO's init", mbpo_std, mbpo_gain),
            ],
        }
    };
    let mut model_free = Vec::new();
    for (k, &(method, init_std, gain)) in inits.iter().enumerate() {
        let base = ModelFreeConfig {
            robot: robot.clone(),
            task: Some(t.task.clone()),
            envs: MODEL_FREE_ENVS,
            steps_per_iteration: MODEL_FREE_STEPS,
            iterations: usize::MAX,
            budget_seconds: Some(t.model_free_budget_s),
            hidden: config.learner.mbpo.policy_hidden.clone(),
            init_std,
            actor_output_gain: gain,
            // 0: every core.
            sim_threads: 0,
            eval_every: 20,
            eval: eval.clone(),
            // Runs its whole budget: the first evaluation at MBPO-PPO's level gives the
            // transitions it needed, the first past MBPO-PPO's transitions the comparison at
            // equal data.
            stop_at_success: None,
            seed: t.seed,
            ..ModelFreeConfig::default()
        };
        eprintln!("  [model-free] init std {init_std}, output gain {gain}");
        let mut run = model_free_run(&base, &robot, &t.task, &mbpo, &dir.join(format!("model-free-policy-{k}")))?;
        run.row.method = method;
        model_free.push((method, init_std, gain, run));
    }

    println!();
    println!(
        "  {:<24} {:>14} {:>34} {:>10} {:>9} {:>7}",
        "method", "real transit.", "wall time per stage (s)", "step (ms)", "tracking", "falls"
    );
    for r in std::iter::once(&mbpo).chain(model_free.iter().map(|(_, _, _, run)| &run.row)) {
        let stages: Vec<String> = r.stages.iter().map(|(n, s)| format!("{n} {s:.0}")).collect();
        println!(
            "  {:<24} {:>14} {:>34} {:>10.3} {:>9.3} {:>4}/{}",
            r.method,
            r.real_transitions,
            stages.join(", "),
            r.policy_step_ms,
            r.evaluation.score,
            r.evaluation.falls,
            r.evaluation.episodes()
        );
    }
    println!("  paper (Table 1, ANYmal D): MBPO-PPO 6 M transitions, pretrain 50 min + 5 min, 1 ms, tracking 0.90 +- 0.04; PPO 250 M, 10 min, 1 ms, 0.90 +- 0.03");
    println!("  sizes: {sizes}; final evaluation seed {eval_seed} ({} episodes)", mbpo.evaluation.episodes());
    if let Some(p) = &pretrain_summary {
        println!(
            "  pretraining: {} steps, held-out error {} -> {} (predicting no change: {})",
            p["steps"],
            p["first"]["heldout_relative_error"],
            p["last"]["heldout_relative_error"],
            p["last"]["heldout_no_change_error"]
        );
    }
    let target = mbpo.evaluation.score;
    for (method, init_std, gain, run) in &model_free {
        println!("  {method} (init std {init_std}, output gain {gain}):");
        match &run.at_same_budget {
            Some((n, e)) => println!(
                "    at MBPO-PPO's {} real transitions ({n}): tracking {:.3}, falls {}/{}",
                mbpo.real_transitions,
                e.score,
                e.falls,
                e.episodes()
            ),
            None => println!("    never evaluated past MBPO-PPO's {} real transitions", mbpo.real_transitions),
        }
        if let Some((n, e)) = &run.best_within {
            println!(
                "    best evaluation within MBPO-PPO's real transitions (at {n}): tracking {:.3}, falls {}/{}",
                e.score,
                e.falls,
                e.episodes()
            );
        }
        match run.reached_at {
            Some(n) => println!(
                "    real transitions for MBPO-PPO's tracking {target:.3}: {n} ({:.2}x MBPO-PPO's)",
                n as f64 / mbpo.real_transitions.max(1) as f64
            ),
            None => println!(
                "    did not reach MBPO-PPO's tracking {target:.3} within {} real transitions ({:.1}x; a lower bound; pass a longer --model-free-budget-s)",
                run.row.real_transitions,
                run.row.real_transitions as f64 / mbpo.real_transitions.max(1) as f64
            ),
        }
    }
    println!("  (both methods keep or are judged by evaluations in the true simulator; their episodes are not counted as real transitions)");
    if t.keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}

/// The real transitions the fine-tuning run recorded, from its launcher's summary. A run
/// whose recorder did not report would count its online transitions as none, in
/// MBPO-PPO's favour: that is an error.
fn online_transitions(summary: &serde_json::Value, run_dir: &Path) -> anyhow::Result<u64> {
    summary["recorder"]["transitions"].as_u64().with_context(|| {
        format!(
            "rwm launch's summary counts no recorded transitions (recorder: {}): MBPO-PPO's real transitions are unknown; see the logs in {}",
            summary["recorder"],
            run_dir.display()
        )
    })
}

/// What one model-free PPO run reached, against MBPO-PPO's row.
struct ModelFreeRun {
    row: Row,
    /// Its evaluation once it had used as many real transitions as MBPO-PPO.
    at_same_budget: Option<(u64, PolicyEvaluation)>,
    /// Its best evaluation up to MBPO-PPO's transitions (MBPO-PPO's learner keeps its best
    /// evaluated policy too, so this is the like-for-like figure).
    best_within: Option<(u64, PolicyEvaluation)>,
    /// Real transitions at its first evaluation at MBPO-PPO's score.
    reached_at: Option<u64>,
}

/// Runs model-free PPO `cfg` for its budget, watching for MBPO-PPO's transitions and score;
/// saves its final policy in `save`.
fn model_free_run(
    cfg: &ModelFreeConfig,
    robot: &str,
    task: &str,
    mbpo: &Row,
    save: &Path,
) -> anyhow::Result<ModelFreeRun> {
    let target = mbpo.evaluation.score;
    let (mut at_same_budget, mut best_within, mut reached_at) = (None, None::<(u64, PolicyEvaluation)>, None);
    let mut last_print = Instant::now();
    let started = Instant::now();
    let trained = train(cfg, |r| {
        if let Some(e) = &r.eval {
            if at_same_budget.is_none() && r.transitions >= mbpo.real_transitions {
                at_same_budget = Some((r.transitions, e.clone()));
            }
            if r.transitions <= mbpo.real_transitions && best_within.as_ref().is_none_or(|(_, b)| e.score > b.score) {
                best_within = Some((r.transitions, e.clone()));
            }
            if reached_at.is_none() && e.score >= target {
                reached_at = Some(r.transitions);
            }
        }
        if last_print.elapsed() > Duration::from_secs(30) {
            eprintln!("  [model-free] {} transitions, {:.0} s", r.transitions, r.wall_s);
            last_print = Instant::now();
        }
    })?;
    let wall_s = started.elapsed().as_secs_f64();
    let last = trained.last.as_ref().context("model-free PPO ran no iteration")?;
    let evaluation = match &last.eval {
        Some(e) => e.clone(),
        None => evaluate_policy(robot, Some(task), None, trained.ppo.policy(), &cfg.eval)?,
    };
    trained.ppo.save(save)?;
    let row = Row {
        method: "",
        real_transitions: last.transitions,
        stages: vec![("train", wall_s)],
        policy_step_ms: policy_step_ms(&trained.ppo)?,
        evaluation,
    };
    Ok(ModelFreeRun { row, at_same_budget, best_within, reached_at })
}

/// Milliseconds per policy step on one robot (one observation, one CPU thread, as an
/// actor runs it), the paper's "policy step inference".
fn policy_step_ms(ppo: &Ppo) -> anyhow::Result<f64> {
    let runner = PolicyRunner::new(&ppo.config_json(), &ppo.weights_bytes()?, true)?;
    let obs = vec![0.1f32; runner.config().obs_dim];
    let _ = runner.act(&obs, 1)?;
    let reps = 2000;
    let started = Instant::now();
    for _ in 0..reps {
        let _ = runner.act(&obs, 1)?;
    }
    Ok(started.elapsed().as_secs_f64() * 1e3 / reps as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_seed_is_judged_on_episodes_of_its_own() {
        let seeds: Vec<u64> = (0..100).map(eval_seed_of).collect();
        assert!(seeds.iter().all(|&s| s != rwm_learner::runner::EvaluationConfig::default().final_seed));
        let mut unique = seeds.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), seeds.len());
    }

    #[test]
    fn the_run_configuration_is_the_shipped_one_but_for_its_evaluation_seed() {
        let shipped: ClusterConfig = toml::from_str(TWO_CORE_CONFIG).unwrap();
        let mut run = shipped.clone();
        run.evaluation.final_seed = eval_seed_of(3);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.toml");
        std::fs::write(&path, toml::to_string(&run).unwrap()).unwrap();
        let loaded = ClusterConfig::load(&path).unwrap();
        assert_eq!(loaded.evaluation.final_seed, 8_003_027);
        assert_eq!(ClusterConfig { evaluation: shipped.evaluation.clone(), ..loaded }, shipped);
    }

    #[test]
    fn a_missing_recorder_count_is_an_error_not_zero() {
        let dir = Path::new("runs/x");
        assert_eq!(online_transitions(&serde_json::json!({"recorder": {"transitions": 12}}), dir).unwrap(), 12);
        for summary in [
            serde_json::json!({}),
            serde_json::json!({"recorder": null}),
            serde_json::json!({"recorder": {"transitions": -1}}),
        ] {
            let e = online_transitions(&summary, dir).unwrap_err();
            assert!(e.to_string().contains("real transitions are unknown"), "{e}");
        }
    }
}
