//! `rwm bench`: benchmark programs that print rates (never timed tests).
//!
//! - `rwm bench sim` ([`sim`]): control steps per second for each built-in task, per core
//!   and per thread count (physics and task code, no network), MuJoCo beside it.
//! - `rwm bench data-plane`: transitions per second from actors through zenoh into
//!   MCAP, with the loss check: the recorder's count must equal what the actors sent.
//!   Actors run with `--synthetic` (batches of the pendulum's shape without
//!   physics) so the figure measures the data plane, not the simulator.
//! - `rwm bench imagination`: imagined steps per second at 4096 environments for one
//!   and for two workers (threads of one process, one libtorch thread each).
//! - `rwm bench compare`: real transitions and wall time MBPO-PPO (`rwm launch`) and
//!   model-free PPO each need to reach the swing-up success level (paper Table 1, small);
//!   with `--task anymal_velocity`, Table 1 on the quadruped (`bench/table1.rs`: collect,
//!   pretrain, fine-tune, model-free PPO).
//! - `rwm bench offline` ([`offline`]): policies from logs alone against online training,
//!   judged on a shifted robot (RWM-U's Table I).
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rwm_actors::{Robot, StepBatch};
use rwm_protocol::session::{free_local_port, open, NetConfig};
use rwm_protocol::{Keys, Role};
use zenoh::Wait;

mod offline;
mod sim;
mod soak;
mod table1;

/// `rwm bench` subcommands.
#[derive(clap::Subcommand, Debug, Clone)]
pub(crate) enum BenchCommand {
    /// Policies from logs alone (`rwm train-offline` on simulated logs, and on simulated +
    /// shifted-robot logs) against online MBPO-PPO and model-free PPO, all judged on the
    /// shifted robot that stands in for the real one (RWM-U's Table I).
    Offline(offline::OfflineArgs),
    /// Sim control steps/s per core and per thread count for each built-in robot, with
    /// MuJoCo beside it (`--mujoco`).
    Sim(sim::SimArgs),
    /// Resident memory of every process of a cluster left running with many actors, over
    /// minutes: growth shows as a slope.
    Soak(soak::SoakArgs),
    /// Transitions/s from actors through zenoh into MCAP, zero loss checked.
    DataPlane {
        /// Actor processes.
        #[arg(long, default_value_t = 2)]
        actors: usize,
        /// Environments per actor.
        #[arg(long, default_value_t = 256)]
        envs: usize,
        /// Control steps per batch (a batch is envs x steps transitions).
        #[arg(long, default_value_t = 8)]
        steps_per_batch: usize,
        /// Seconds the actors run.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Imagined steps/s for 1 and 2 workers.
    Imagination {
        /// Imagined environments per worker.
        #[arg(long, default_value_t = 4096)]
        envs: usize,
        /// Imagined steps per rollout.
        #[arg(long, default_value_t = 100)]
        steps: usize,
        /// GRU hidden units (paper: 256).
        #[arg(long, default_value_t = 256)]
        gru_hidden: usize,
        /// GRU layers (paper: 2).
        #[arg(long, default_value_t = 2)]
        gru_layers: usize,
        /// Rollouts per worker to time.
        #[arg(long, default_value_t = 2)]
        rollouts: usize,
        /// Where the networks run: cpu, cuda or auto (CUDA when libtorch sees a GPU).
        #[arg(long, default_value_t = rwm_nets::device::DeviceChoice::Auto)]
        device: rwm_nets::device::DeviceChoice,
    },
    /// MBPO-PPO vs model-free PPO on one task. The swing-ups: real transitions and wall
    /// time until the task's own evaluation reaches its success score. `anymal_velocity`:
    /// the paper's Table 1 (collect, pretrain and fine-tune as real `rwm` processes, then
    /// model-free PPO; transitions, stage times, policy step time, tracking and falls).
    Compare {
        /// Task (default: the main job's, pendulum_swingup); its built-in robot is used.
        #[arg(long, default_value = "pendulum_swingup")]
        task: String,
        /// anymal_velocity: real transitions recorded for pretraining (see --collect-with;
        /// model-free PPO rounds up to whole iterations of 128 x 24).
        #[arg(long, default_value_t = 1_000_000)]
        collect_transitions: u64,
        /// anymal_velocity: wall-time budget of `rwm pretrain`, seconds.
        #[arg(long, default_value_t = 300.0)]
        pretrain_budget_s: f64,
        /// anymal_velocity: the MBPO run's cluster configuration (default: the repository's
        /// configs/anymal-2core.toml, built in).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// anymal_velocity: keep the recording, checkpoints and logs in this folder.
        #[arg(long)]
        keep: Option<std::path::PathBuf>,
        /// anymal_velocity: `rwm collect --action-noise` for the pretraining recording
        /// (with `--collect-with scripted`).
        #[arg(long)]
        action_noise: Option<f32>,
        /// anymal_velocity: what records the pretraining data: `model-free` (model-free PPO
        /// on the simulator from scratch, every transition it collects recorded: a sequence
        /// of suboptimal policies, as the paper pretrains on, A.4.3) or `scripted` (`rwm
        /// collect`, the task's data-collection policy).
        #[arg(long, value_enum, default_value_t = table1::CollectWith::ModelFree)]
        collect_with: table1::CollectWith,
        /// Wall-time budget of the MBPO run (the main job's), seconds.
        #[arg(long, default_value_t = 600.0)]
        budget_s: f64,
        /// Wall-time budget of the model-free run, seconds (longer by default: model-free PPO
        /// needs more real transitions than MBPO-PPO to get as far).
        #[arg(long, default_value_t = 1800.0)]
        model_free_budget_s: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// anymal_velocity: seed of the final evaluation episodes of both methods (default:
        /// derived from --seed, 8,000,000 + 1,009 x seed, so every seed is judged on its own
        /// episodes).
        #[arg(long)]
        eval_seed: Option<u64>,
        /// anymal_velocity: the policy initialisation model-free PPO starts from: `own`
        /// (std 1, output gain 1), `mbpo` (the configuration's policy_init_std and
        /// policy_output_gain) or `both`, one run after the other.
        #[arg(long, value_enum, default_value_t = table1::ModelFreeInit::Both)]
        model_free_init: table1::ModelFreeInit,
        /// Skip the MBPO run (only model-free).
        #[arg(long)]
        skip_mbpo: bool,
    },
}

/// Runs one benchmark.
pub(crate) fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Sim(args) => sim::run(args),
        BenchCommand::Offline(args) => offline::run(&args),
        BenchCommand::Soak(args) => soak::run(&args),
        BenchCommand::DataPlane { actors, envs, steps_per_batch, seconds } => {
            // Side by side: fire and forget, then with every batch kept until a recorder
            // confirms it on disk (the default), then the same over mutual TLS with access
            // control (`rwm launch --tls`).
            for (unconfirmed_mb, tls) in [(0, false), (256, false), (256, true)] {
                data_plane(actors, envs, steps_per_batch, seconds, unconfirmed_mb, tls)?;
            }
            Ok(())
        }
        BenchCommand::Imagination { envs, steps, gru_hidden, gru_layers, rollouts, device } => {
            imagination(envs, steps, gru_hidden, gru_layers, rollouts, device.resolve()?)
        }
        BenchCommand::Compare {
            task,
            budget_s,
            model_free_budget_s,
            seed,
            skip_mbpo,
            collect_transitions,
            pretrain_budget_s,
            config,
            keep,
            action_noise,
            collect_with,
            eval_seed,
            model_free_init,
        } => match task.as_str() {
            "anymal_velocity" => table1::run(&table1::Table1 {
                task,
                collect_transitions,
                pretrain_budget_s,
                budget_s,
                model_free_budget_s,
                config,
                seed,
                keep,
                action_noise,
                collect_with,
                eval_seed,
                model_free_init,
            }),
            _ => compare(&task, budget_s, model_free_budget_s, seed, skip_mbpo),
        },
    }
}

fn data_plane(
    actors: usize,
    envs: usize,
    steps_per_batch: usize,
    seconds: f64,
    unconfirmed_mb: usize,
    tls: bool,
) -> anyhow::Result<()> {
    let port = free_local_port()?;
    let scheme = if tls { "quic" } else { "tcp" };
    let endpoint = format!("{scheme}/127.0.0.1:{port}");
    let cluster = format!("bench-{port}");
    let keys = Keys::new(&cluster)?;
    let dir = std::env::temp_dir().join(format!("rwm-bench-{port}"));
    let creds = std::env::temp_dir().join(format!("rwm-bench-{port}-credentials"));
    let mut net = NetConfig::listen(&endpoint);
    let ids: Vec<String> = (0..actors).map(|i| format!("bench-{i}")).collect();
    if tls {
        use super::credentials::{init_ca, issue, members};
        init_ca(&creds, &cluster)?;
        net.tls = Some(rwm_protocol::session::Credentials::in_dir(&issue(&creds, "launcher", "bench", &[])?));
        issue(&creds, "recorder", "bench-rec", &[])?;
        for id in &ids {
            issue(&creds, "actor", id, &[])?;
        }
        net.access_control = Some(rwm_protocol::access::access_control(&keys, &members(&creds)?));
    }
    let session = open(&net)?;
    let exe = std::env::current_exe()?;
    println!(
        "rwm bench data-plane: {actors} synthetic actor process(es) x {envs} envs flat out, {} transitions per batch, {seconds} s, {}, {}, recorder -> {}",
        envs * steps_per_batch,
        if unconfirmed_mb == 0 { "no resend buffer".to_owned() } else { format!("batches kept until confirmed on disk (--unconfirmed-mb {unconfirmed_mb})") },
        if tls { "mutual TLS over QUIC with access control" } else { "plain TCP on loopback" },
        dir.display()
    );
    let spawn = |args: &[&str], role_id: (&str, &str)| -> anyhow::Result<Child> {
        let mut net = vec!["--connect".to_owned(), endpoint.clone(), "--cluster".to_owned(), cluster.clone()];
        if tls {
            net.extend([
                "--credentials".to_owned(),
                creds.join(format!("{}-{}", role_id.0, role_id.1)).display().to_string(),
            ]);
        }
        Command::new(&exe)
            .args(args)
            .args(&net)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting a child process")
    };
    let recorder =
        // What is measured is the data plane flat out: no bound on an actor's rate.
        spawn(
            &["record", "--id", "bench-rec", "--max-actor-rate", "0", "--dir", &dir.display().to_string()],
            ("recorder", "bench-rec"),
        )?;
    wait_for(&session, &keys, Role::Recorder)?;
    let max_steps = "1000000000".to_owned();
    let mut children = Vec::new();
    let (envs_s, spb_s, mb_s) = (envs.to_string(), steps_per_batch.to_string(), unconfirmed_mb.to_string());
    for id in &ids {
        children.push(spawn(
            &[
                "actor",
                "--synthetic",
                "--id",
                id.as_str(),
                "--envs",
                &envs_s,
                "--steps-per-batch",
                &spb_s,
                "--max-steps",
                &max_steps,
                "--realtime",
                "false",
                "--unconfirmed-mb",
                &mb_s,
            ],
            ("actor", id),
        )?);
    }
    let started = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    for c in &children {
        crate::roles::launch::interrupt(c.id());
    }
    let mut sent = 0u64;
    for c in children {
        let out = c.wait_with_output()?;
        let report = last_json(&String::from_utf8_lossy(&out.stdout)).context("an actor printed no report")?;
        sent += report["transitions_sent"].as_u64().unwrap_or(0);
    }
    let elapsed = started.elapsed().as_secs_f64();
    crate::roles::launch::interrupt(recorder.id());
    let out = recorder.wait_with_output()?;
    let rec = last_json(&String::from_utf8_lossy(&out.stdout)).context("the recorder printed no report")?;
    let recorded = rec["transitions"].as_u64().unwrap_or(0);
    let data = rwm_protocol::log::read_dataset(std::slice::from_ref(&dir))?;
    let bytes: u64 = data.files.iter().filter_map(|f| std::fs::metadata(&f.path).ok()).map(|m| m.len()).sum();
    println!("  sent by actors      {sent}");
    println!("  recorded            {recorded} (gaps {}, duplicates {})", rec["gaps"], rec["duplicates"]);
    println!(
        "  read back from MCAP {} in {} file(s), {:.1} MiB on disk",
        data.transitions(),
        data.files.len(),
        bytes as f64 / 1048576.0
    );
    println!("  end to end          {:.0} transitions/s over {elapsed:.1} s", recorded as f64 / elapsed);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&creds);
    if recorded != sent || data.transitions() as u64 != sent {
        bail!("loss: actors sent {sent}, recorder wrote {recorded}, files hold {}", data.transitions());
    }
    println!("  zero loss: yes");
    Ok(())
}

fn wait_for(session: &zenoh::Session, keys: &Keys, role: Role) -> anyhow::Result<()> {
    let end = Instant::now() + Duration::from_secs(30);
    while crate::shell::alive_ids(session, keys, role, Duration::from_millis(300)).is_empty() {
        if Instant::now() > end {
            bail!("the {role} did not come alive within 30 s");
        }
    }
    let _ = session.info().zid().wait();
    Ok(())
}

/// Runs `rwm ARGS` as one stage of a comparison (its stderr shown, no stdin); returns its
/// wall time and its stdout.
fn run_stage(name: &str, args: &[String]) -> anyhow::Result<(f64, String)> {
    run_stage_logged(name, args, None)
}

/// [`run_stage`], with every line of the stage's output also written to `log` as it comes,
/// so that a long stage's progress can be followed (`tail -f`).
fn run_stage_logged(name: &str, args: &[String], log: Option<&std::path::Path>) -> anyhow::Result<(f64, String)> {
    use std::io::{BufRead, Write};
    eprintln!("  [{name}] rwm {}", args.join(" "));
    let mut log = match log {
        Some(p) => {
            eprintln!("  [{name}] its output: {}", p.display());
            Some(std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?)
        }
        None => None,
    };
    let started = Instant::now();
    let mut child = Command::new(std::env::current_exe()?)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("running rwm {name}"))?;
    let mut stdout = String::new();
    let pipe = child.stdout.take().context("the stage's output pipe")?;
    for line in std::io::BufReader::new(pipe).lines() {
        let line = line.with_context(|| format!("reading the output of rwm {name}"))?;
        if let Some(f) = log.as_mut() {
            writeln!(f, "{line}").with_context(|| format!("writing the log of rwm {name}"))?;
        }
        stdout.push_str(&line);
        stdout.push('\n');
    }
    let status = child.wait().with_context(|| format!("waiting for rwm {name}"))?;
    if !status.success() {
        bail!("rwm {name} failed ({status})");
    }
    Ok((started.elapsed().as_secs_f64(), stdout))
}

fn last_json(stdout: &str) -> Option<serde_json::Value> {
    stdout.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok().filter(|v| v.is_object()))
}

fn imagination(
    envs: usize,
    steps: usize,
    gru_hidden: usize,
    gru_layers: usize,
    rollouts: usize,
    device: tch::Device,
) -> anyhow::Result<()> {
    tch::set_num_threads(1);
    let task = rwm_actors::task_by_name("pendulum_swingup")?;
    let l = task.layouts().clone();
    let (o, a) = (l.observation.dim, l.action.dim);
    println!(
        "rwm bench imagination: task {}, {envs} envs x {steps} steps per rollout, GRU {gru_layers}x{gru_hidden}, heads 128, policy 128x3 ELU, {}, 1 libtorch thread per worker",
        task.name(),
        rwm_nets::device::describe(device)
    );
    let history = 32usize;
    let run_worker = |seed: u64| -> anyhow::Result<f64> {
        tch::manual_seed(seed as i64);
        let mut cfg = rwm_nets::world_model::WorldModelConfig::new(o, a, l.privileged.dim, l.contact_indices.clone());
        cfg.gru_hidden = gru_hidden;
        cfg.gru_layers = gru_layers;
        let vs = tch::nn::VarStore::new(device);
        let model = rwm_nets::world_model::WorldModel::new(&vs.root(), &cfg)?;
        let pvs = tch::nn::VarStore::new(device);
        let policy = rwm_nets::policy::ActorCritic::new(
            &pvs.root(),
            &rwm_nets::policy::PolicyConfig::new(l.policy_observation.dim, a),
        );
        // Start histories from the real simulator.
        let mut env = rwm_actors::robot_by_name("pendulum", None, envs, seed)?;
        let mut explore = rwm_actors::Exploration::new(rwm_actors::ExplorationConfig::default(), envs, a, 0.02, seed);
        let mut actions = vec![0f32; envs * a];
        let mut out = StepBatch::default();
        let mut hist_o = vec![0f32; envs * history * o];
        let mut hist_a = vec![0f32; envs * history * a];
        for t in 0..history {
            explore.act(&mut actions);
            out.clear();
            env.step(&actions, &mut out)?;
            for e in 0..envs {
                hist_o[(e * history + t) * o..(e * history + t + 1) * o].copy_from_slice(&out.obs[e * o..(e + 1) * o]);
                hist_a[(e * history + t) * a..(e * history + t + 1) * a]
                    .copy_from_slice(&out.action[e * a..(e + 1) * a]);
            }
        }
        let contexts = rwm_protocol::Contexts {
            count: envs as u32,
            history: history as u32,
            obs: hist_o,
            action: hist_a,
            ..Default::default()
        };
        let cfg_i = rwm_imaginer::ImaginationConfig { steps, ..Default::default() };
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(seed);
        rwm_imaginer::imagine(&model, &policy, task.as_ref(), &contexts, envs, &cfg_i, &mut rng)?;
        let t = Instant::now();
        for _ in 0..rollouts {
            rwm_imaginer::imagine(&model, &policy, task.as_ref(), &contexts, envs, &cfg_i, &mut rng)?;
        }
        Ok((rollouts * envs * steps) as f64 / t.elapsed().as_secs_f64())
    };
    let mut single = 0.0;
    for workers in [1usize, 2] {
        let rates: Vec<f64> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..workers).map(|w| s.spawn(move || run_worker(w as u64))).collect();
            handles
                .into_iter()
                .map(|h| h.join().map_err(|_| anyhow::anyhow!("a worker panicked"))?)
                .collect::<anyhow::Result<Vec<f64>>>()
        })?;
        let total: f64 = rates.iter().sum();
        if workers == 1 {
            single = total;
        }
        println!("  {workers} worker(s): {total:>10.0} imagined steps/s  ({:.2}x one worker)", total / single);
    }
    Ok(())
}

fn compare(task: &str, budget_s: f64, model_free_budget_s: f64, seed: u64, skip_mbpo: bool) -> anyhow::Result<()> {
    let robot = crate::config::RobotConfig::for_task(task)?;
    let spec = rwm_actors::task_by_name(task)?.evaluation();
    println!(
        "rwm bench compare: {task} on {}, success = the task's score ({}) >= {} over {} episodes of {} s in the true simulator; budget {budget_s} s for MBPO-PPO, {model_free_budget_s} s for model-free PPO",
        robot.name,
        spec.score().name,
        spec.success_score,
        spec.episodes,
        spec.seconds
    );
    let mut rows: Vec<(String, Option<f64>, Option<f64>, String)> = Vec::new();
    if !skip_mbpo {
        let port = free_local_port()?;
        let dir = std::env::temp_dir().join(format!("rwm-compare-{port}"));
        let exe = std::env::current_exe()?;
        let started = Instant::now();
        let out = Command::new(&exe)
            .args(["launch", "--listen", &format!("tcp/127.0.0.1:{port}"), "--cluster", &format!("compare-{port}")])
            .args(["--task", task, "--duration", &budget_s.to_string(), "--run-dir", &dir.display().to_string()])
            .stdin(Stdio::null())
            .stderr(Stdio::inherit())
            .output()
            .context("running rwm launch")?;
        let summary = last_json(&String::from_utf8_lossy(&out.stdout)).context("rwm launch printed no summary")?;
        let o = &summary["outcome"];
        let final_score = summary["final_evaluation"]["score"].as_f64();
        rows.push((
            "MBPO-PPO (rwm launch)".into(),
            o["real_transitions_at_success"].as_f64(),
            o["success_after_s"].as_f64(),
            format!(
                "final {} {:.2}, whole run {:.0} s",
                spec.score().name,
                final_score.unwrap_or(f64::NAN),
                started.elapsed().as_secs_f64()
            ),
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }
    // The same actor-critic as MBPO's, so that the two differ only in where the data comes from.
    let cfg = rwm_learner::model_free::ModelFreeConfig {
        robot: robot.name.clone(),
        task: Some(task.to_owned()),
        hidden: rwm_learner::runner::MbpoConfig::default().policy_hidden,
        budget_seconds: Some(model_free_budget_s),
        iterations: usize::MAX,
        // The small tasks' comparison: 64 environments x 32 steps on one simulator thread.
        envs: 64,
        steps_per_iteration: 32,
        sim_threads: 1,
        eval_every: 10,
        stop_at_success: Some(spec.success_score),
        seed,
        ..Default::default()
    };
    let mut last_print = Instant::now();
    let trained = rwm_learner::model_free::train(&cfg, |r| {
        if last_print.elapsed() > Duration::from_secs(10) {
            eprintln!(
                "  model-free: {} transitions, {:.0} s, return {:?}",
                r.transitions, r.wall_s, r.mean_episode_return
            );
            last_print = Instant::now();
        }
    })?;
    let last = trained.last.as_ref();
    let solved = trained.best_eval.as_ref().is_some_and(|e| e.solved());
    let model_free_transitions = last.map_or(0.0, |l| l.transitions as f64);
    rows.push((
        "model-free PPO (simulator)".into(),
        solved.then_some(model_free_transitions),
        solved.then(|| last.map(|l| l.wall_s + l.eval_s)).flatten(),
        format!(
            "best {} {:.2}, {model_free_transitions:.0} transitions in all",
            spec.score().name,
            trained.best_eval.as_ref().map_or(f64::NAN, |e| e.score)
        ),
    ));
    println!("  {:<28} {:>18} {:>14}  notes", "method", "real transitions", "wall time s");
    for (name, tr, wall, note) in &rows {
        let f = |v: &Option<f64>| v.map_or("not reached".to_owned(), |v| format!("{v:.0}"));
        println!("  {name:<28} {:>18} {:>14}  {note}", f(tr), f(wall));
    }
    if rows.len() == 2 {
        match (rows[0].1, rows[1].1) {
            (Some(m), Some(f)) => println!("  model-free / MBPO real transitions: {:.1}x", f / m),
            // Model-free did not get there: its transitions so far are a lower bound.
            (Some(m), None) => println!(
                "  model-free / MBPO real transitions: more than {:.1}x (model-free not at the level after {model_free_transitions:.0}; pass a longer --model-free-budget-s)",
                model_free_transitions / m
            ),
            _ => println!("  no ratio: MBPO-PPO did not reach the level within {budget_s} s"),
        }
    }
    Ok(())
}
