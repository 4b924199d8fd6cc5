//! The learning plane end to end: learner, imaginers, actor and recorder as separate
//! processes over zenoh on loopback.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::time::Duration;

use common::*;
use rwm_protocol::metrics::names;
use rwm_protocol::Role;

/// Small and quick: the world model trains after 2,000 real transitions; evaluations every
/// 5 s; 64 imagined environments x 32 steps per rollout.
const CONFIG: &str = r#"
[learner.mbpo]
min_transitions = 2000
warmup_model_steps = 60
publish_model_every = 20

[evaluation]
every_s = 5.0
stop_on_success = false

[imaginers]
envs = 64
steps = 32
"#;

#[test]
fn a_killed_imaginer_is_missed_and_a_restarted_learner_resumes_its_policy_version() {
    let hub = Hub::new("learn");
    let dir = tempfile::tempdir().unwrap();
    let (rec_dir, ckpt) = (dir.path().join("mcap"), dir.path().join("ckpt"));
    let ckpt_s = ckpt.display().to_string();
    let config = dir.path().join("cluster.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let config_s = config.display().to_string();
    let recorder = hub.spawn(&["record", "--id", "rec", "--dir", rec_dir.to_str().unwrap()]);
    hub.wait_alive(Role::Recorder, "rec", Duration::from_secs(30));
    let rec_s = rec_dir.display().to_string();
    let learner_args =
        ["learner", "--id", "lrn", "--config", &config_s, "--checkpoint-dir", &ckpt_s, "--replay-from", &rec_s];
    let learner = hub.spawn(&learner_args);
    hub.wait_alive(Role::Learner, "lrn", Duration::from_secs(30));
    let actor = hub.spawn(&["actor", "--id", "a0", "--envs", "8", "--realtime"]);
    let imaginer = |id: &str| hub.spawn(&["imaginer", "--id", id, "--config", &config_s]);
    let (i0, mut i1) = (imaginer("i0"), imaginer("i1"));

    let wait_version = |at_least: f64, secs: u64| {
        hub.wait_metric(
            Role::Learner,
            "lrn",
            names::LEARNER_POLICY_VERSION,
            |v| v >= at_least,
            Duration::from_secs(secs),
        )
    };
    let v = wait_version(3.0, 120);
    // Imaginers report which versions they roll out with.
    hub.wait_metric(Role::Imaginer, "i1", names::IMAGINER_POLICY_VERSION, |p| p >= 1.0, Duration::from_secs(30));

    // One imaginer dies hard: training goes on with the other.
    i1.kill().unwrap();
    i1.wait().unwrap();
    let after_kill = wait_version(v + 3.0, 120);
    assert!(after_kill >= v + 3.0);

    // Every series the dashboard plots first was really published by its role (a series
    // nobody publishes fails here), the task's own evaluation measure among them.
    hub.wait_metric(Role::Learner, "lrn", names::EVAL_SCORE, |s| s.is_finite(), Duration::from_secs(60));
    hub.wait_metric(Role::Actor, "a0", names::EPISODE_RETURN, |r| r.is_finite(), Duration::from_secs(60));
    for (role, name) in names::DASHBOARD {
        assert!(hub.heard(role, name), "the dashboard shows {name} of the {role}, but no {role} published it");
    }
    assert!(hub.heard(Role::Learner, "eval/upright_fraction"));

    // A clean stop writes a checkpoint; a new learner resumes from it with the same version.
    interrupt(&learner);
    let (ok, out, err) = finish(learner, Duration::from_secs(60));
    assert!(ok, "{err}");
    let stopped = last_json(&out);
    let version = stopped["policy_version"].as_u64().unwrap();
    assert!(version >= after_kill as u64, "{stopped}");
    assert!(stopped["checkpoint"].is_string(), "{stopped}");

    let learner = hub.spawn(&learner_args);
    hub.wait_alive(Role::Learner, "lrn", Duration::from_secs(30));
    let resumed_version = hub.wait_metric(
        Role::Learner,
        "lrn",
        names::LEARNER_POLICY_VERSION,
        |p| p >= version as f64,
        Duration::from_secs(60),
    );
    interrupt(&learner);
    let (ok, out, err) = finish(learner, Duration::from_secs(60));
    assert!(ok, "{err}");
    let lines: Vec<serde_json::Value> = out.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    let line = |key: &str| lines.iter().find(|v| v.get(key).is_some()).cloned().unwrap_or_default();
    let resumed = line("resumed_from");
    assert_eq!(resumed["policy_version"].as_u64(), Some(version), "{out}");
    assert!(resumed_version >= version as f64);
    // D was refilled from the run's MCAP files, not started empty.
    let refilled = line("replay_refilled")["replay_refilled"].as_u64().unwrap_or(0);
    assert!(refilled >= 1000, "the restarted learner refilled {refilled} transitions: {out}");

    // Killed hard, a learner restarts from its last checkpoint with D refilled again, from
    // more files' worth of transitions.
    let learner = hub.spawn(&learner_args);
    hub.wait_alive(Role::Learner, "lrn", Duration::from_secs(30));
    let mut learner = learner;
    learner.kill().unwrap();
    learner.wait().unwrap();
    // Its liveliness token outlives it by the session's lease; start the next one after.
    let gone = std::time::Instant::now();
    while hub.is_alive(Role::Learner, "lrn") && gone.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(200));
    }
    let learner = hub.spawn(&learner_args);
    hub.wait_alive(Role::Learner, "lrn", Duration::from_secs(30));
    interrupt(&learner);
    let (ok, out, err) = finish(learner, Duration::from_secs(60));
    assert!(ok, "{err}");
    let lines: Vec<serde_json::Value> = out.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    let after_kill = lines.iter().find_map(|v| v["replay_refilled"].as_u64()).unwrap_or(0);
    assert!(after_kill >= refilled, "after SIGKILL the learner refilled {after_kill} < {refilled}: {out}");
    assert!(lines.iter().any(|v| v.get("resumed_from").is_some()), "{out}");

    for c in [actor, i0] {
        interrupt(&c);
        let (ok, _, err) = finish(c, Duration::from_secs(30));
        assert!(ok, "{err}");
    }
    interrupt(&recorder);
    assert!(finish(recorder, Duration::from_secs(30)).0);
}

/// The pipeline of the paper's Table 1, small, as real processes: `rwm collect` records
/// MCAP files, `rwm pretrain` trains the world model on them with the later batches held
/// out (its held-out error falls below the untrained model's and below predicting no
/// change), and `rwm launch --pretrained --replay-from` fine-tunes with MBPO-PPO from that
/// world model (version 1, no policy yet) for 100 s: its policy beats the untrained one
/// in the true simulator, on the launcher's own fresh evaluation episodes.
#[test]
fn record_pretrain_and_fine_tune_beats_the_untrained_policy() {
    // The untrained policy, evaluated the same way the launcher evaluates the trained one.
    tch::manual_seed(0);
    let spec_env = rwm_actors::robot_by_name("pendulum", None, 1, 0).unwrap();
    let info = rwm_actors::Robot::info(&spec_env).clone();
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let cfg = rwm_nets::policy::PolicyConfig::new(info.layouts.policy_observation.dim, info.layouts.action.dim);
    let untrained = rwm_nets::policy::ActorCritic::new(&vs.root(), &cfg);
    let eval = rwm_learner::policy_eval::PolicyEvalConfig { seed: 7_000_001, ..Default::default() };
    let before = rwm_learner::policy_eval::evaluate_policy("pendulum", None, None, &untrained, &eval).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let out = std::process::Command::new(RWM)
        .args(["collect", "--robot", "pendulum", "--transitions", "12000", "--envs", "16", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // `rwm eval dataset` reads the same files back: every transition, 16 robots' episodes.
    let out =
        std::process::Command::new(RWM).args(["eval", "dataset", "--dataset"]).arg(data.join("mcap")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let described = last_json(&String::from_utf8_lossy(&out.stdout));
    assert_eq!(described["transitions"], 12000, "{described}");
    assert!(described["episodes"].as_u64().unwrap() >= 16, "{described}");
    let config = dir.path().join("cluster.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let pretrained = dir.path().join("pretrained");
    let out = std::process::Command::new(RWM)
        .args(["pretrain", "--steps", "1500", "--report-every", "500", "--budget-s", "120", "--dataset"])
        .arg(data.join("mcap"))
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&pretrained)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let summary = last_json(&String::from_utf8_lossy(&out.stdout));
    let error = |which: &str, key: &str| summary[which][key].as_f64().unwrap_or(f64::NAN);
    let (untrained_error, trained) =
        (error("first", "heldout_relative_error"), error("last", "heldout_relative_error"));
    let no_change = error("last", "heldout_no_change_error");
    assert!(trained < 0.7 * untrained_error, "held-out error {untrained_error} -> {trained}: {stderr}");
    assert!(trained < no_change, "held-out error {trained} is not below no change {no_change}: {stderr}");
    assert!(summary["heldout_transitions"].as_u64().unwrap() > 0, "{summary}");

    let port = rwm_protocol::session::free_local_port().unwrap();
    let run = dir.path().join("run");
    let out = std::process::Command::new(RWM)
        .args(["launch", "--listen", &format!("tcp/127.0.0.1:{port}"), "--cluster", &format!("mbpo-{port}")])
        .args(["--duration", "100", "--run-dir", run.to_str().unwrap(), "--pretrained"])
        .arg(&pretrained)
        .arg("--replay-from")
        .arg(data.join("mcap"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // The learner started from the pretrained world model, with no policy yet.
    let log = std::fs::read_to_string(run.join("logs").join("learner.log")).unwrap();
    let resumed = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v.get("resumed_from").is_some());
    let resumed = resumed.unwrap_or_else(|| panic!("the learner did not start from the pretrained checkpoint:\n{log}"));
    assert_eq!(
        (resumed["model_version"].as_u64(), resumed["policy_version"].as_u64()),
        (Some(1), Some(0)),
        "{resumed}"
    );
    let summary = last_json(&String::from_utf8_lossy(&out.stdout));
    let after = summary["final_evaluation"]["mean_return"].as_f64().unwrap_or_else(|| panic!("{summary}\n{err}"));
    // Returns are in [0, 10] for a 10 s episode (reward <= dt per step).
    assert!(after > before.mean_return + 1.0, "trained {after:.2} vs untrained {:.2}\n{err}", before.mean_return);
}

/// `rwm train-model-free --save` then `rwm play`: the saved policy's score on a chosen
/// seed is the library's evaluation of the same policy on the same seed, a second seed
/// plays other episodes, and `--record` writes every step, which `rwm eval dataset` reads back.
#[test]
fn play_scores_a_saved_policy_as_the_learner_does_and_records_it() {
    let dir = tempfile::tempdir().unwrap();
    let saved = dir.path().join("policy");
    let out = std::process::Command::new(RWM)
        .args(["train-model-free", "--robot", "pendulum", "--iterations", "3", "--envs", "8", "--save"])
        .arg(&saved)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let play = |seed: &str, record: Option<&std::path::Path>| {
        let mut cmd = std::process::Command::new(RWM);
        cmd.args(["play", "--robot", "pendulum", "--episodes", "4", "--seed", seed, "--policy"]).arg(&saved);
        if let Some(r) = record {
            cmd.arg("--record").arg(r);
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        last_json(&String::from_utf8_lossy(&out.stdout))
    };
    let recorded = dir.path().join("played");
    let first = play("11", Some(&recorded));
    assert_eq!(first["seed"], 11);
    // One libtorch thread, as `rwm play` uses: the same sums in the same order.
    tch::set_num_threads(1);
    let ppo = rwm_learner::ppo::Ppo::load(&saved, tch::Device::Cpu).unwrap();
    let eval = rwm_learner::policy_eval::PolicyEvalConfig { episodes: 4, seed: 11 };
    let library = rwm_learner::policy_eval::evaluate_policy("pendulum", None, None, ppo.policy(), &eval).unwrap();
    assert_eq!(first["evaluation"]["score"].as_f64(), Some(library.score), "{first}");
    assert_eq!(first["evaluation"]["mean_return"].as_f64(), Some(library.mean_return), "{first}");
    assert_eq!(first["evaluation"]["episode_scores"].as_array().unwrap().len(), 4);
    let other = play("12", None);
    assert_ne!(other["evaluation"]["mean_return"], first["evaluation"]["mean_return"], "another seed, other episodes");
    let out = std::process::Command::new(RWM)
        .args(["eval", "dataset", "--dataset"])
        .arg(recorded.join("mcap"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let described = last_json(&String::from_utf8_lossy(&out.stdout));
    let steps = (library.seconds / 0.02).round() as u64;
    assert_eq!(described["transitions"].as_u64(), Some(4 * steps), "{described}");
}

/// `rwm play` on a quadruped checkpoint prints the learner's own evaluation of it on the
/// same seed, and `--record` draws the chosen episode for Foxglove (`scene.mcap`).
/// A quadruped policy after one PPO iteration on 4 environments, saved in `dir/policy`.
fn one_iteration_quadruped_policy(dir: &std::path::Path) -> std::path::PathBuf {
    let saved = dir.join("policy");
    let out = std::process::Command::new(RWM)
        .args(["train-model-free", "--robot", "anymal", "--iterations", "1", "--envs", "4", "--save"])
        .arg(&saved)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    saved
}

#[test]
fn play_scores_a_quadruped_checkpoint_as_the_learner_does() {
    let dir = tempfile::tempdir().unwrap();
    let saved = one_iteration_quadruped_policy(dir.path());
    let played = dir.path().join("played");
    let out = std::process::Command::new(RWM)
        .args(["play", "--robot", "anymal", "--episodes", "3", "--seed", "21", "--scene-env", "2", "--policy"])
        .arg(&saved)
        .arg("--record")
        .arg(&played)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = last_json(&String::from_utf8_lossy(&out.stdout));
    tch::set_num_threads(1);
    let ppo = rwm_learner::ppo::Ppo::load(&saved, tch::Device::Cpu).unwrap();
    let eval = rwm_learner::policy_eval::PolicyEvalConfig { episodes: 3, seed: 21 };
    let library = rwm_learner::policy_eval::evaluate_policy("anymal", None, None, ppo.policy(), &eval).unwrap();
    assert_eq!(printed["evaluation"]["score"].as_f64(), Some(library.score), "{printed}");
    assert_eq!(printed["evaluation"]["falls"].as_u64(), Some(library.falls as u64), "{printed}");
    let scene = std::fs::read(played.join("scene.mcap")).unwrap();
    let steps = (library.seconds / 0.02).round() as usize;
    let tf = mcap::MessageStream::new(&scene).unwrap().filter(|m| m.as_ref().unwrap().channel.topic == "/tf").count();
    assert_eq!(tf, steps, "one transform message per step of the episode");
}

/// Sim-to-sim: an exported policy runs on the same episodes in rapier and in MuJoCo, each
/// scored by the task's own evaluation; rapier's score is the library's.
#[test]
fn play_scores_an_exported_policy_in_mujoco_beside_rapier() {
    let dir = tempfile::tempdir().unwrap();
    let saved = one_iteration_quadruped_policy(dir.path());
    let exported = dir.path().join("exported");
    let out = std::process::Command::new(RWM)
        .args(["export", "--robot", "anymal", "--policy"])
        .arg(&saved)
        .arg("--out")
        .arg(&exported)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let play = |extra: &[&str]| {
        std::process::Command::new(RWM)
            .args(["play", "--robot", "anymal", "--episodes", "2", "--seed", "5", "--seconds", "2", "--policy"])
            .arg(&exported)
            .args(extra)
            .output()
            .unwrap()
    };
    let out = play(&["--engine", "both"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = last_json(&String::from_utf8_lossy(&out.stdout));
    tch::set_num_threads(1);
    let ppo = rwm_learner::ppo::Ppo::load(&saved, tch::Device::Cpu).unwrap();
    let eval = rwm_learner::policy_eval::PolicyEvalConfig { episodes: 2, seed: 5 };
    let options = rwm_learner::policy_eval::WatchOptions { seconds: Some(2.0), ..Default::default() };
    let library = rwm_learner::policy_eval::evaluate_policy_watched(
        "anymal",
        None,
        None,
        ppo.policy(),
        &eval,
        &options,
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(printed["engine"], "rapier", "{printed}");
    assert_eq!(printed["evaluation"]["score"].as_f64(), Some(library.score), "{printed}");
    let mujoco = &printed["mujoco"];
    let scores: Vec<f64> = mujoco["episode_scores"].as_array().unwrap().iter().map(|s| s.as_f64().unwrap()).collect();
    assert_eq!(scores.len(), 2, "{printed}");
    assert!(scores.iter().all(|s| (0.0..=1.0).contains(s)), "{printed}");
    assert_eq!(mujoco["task"], "anymal_velocity", "{printed}");
    assert_eq!(printed["mujoco_hz"].as_f64(), Some(200.0), "{printed}");
    // A recording holds one engine's episodes.
    let out = play(&["--engine", "both", "--record", dir.path().join("rec").to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--engine rapier or --engine mujoco"));
}
