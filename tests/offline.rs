//! `rwm train-offline` as a user runs it, on a small recording: a recorder and an actor
//! over zenoh record the pendulum (`rwm collect`, one recording nominal and one from the
//! shifted robot), then the world model with an ensemble and MOPO-PPO train on both, the
//! shifted one weighted; the summary, the checkpoint, `rwm play` and `rwm export` on it.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::Path;
use std::process::{Command, Output};

fn rwm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rwm")).args(args).output().unwrap()
}

fn collect(out: &Path, shift: &str, transitions: &str) {
    let o = rwm(&[
        "collect",
        "--robot",
        "pendulum",
        "--transitions",
        transitions,
        "--envs",
        "8",
        "--shift",
        shift,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_policy_trains_from_recordings_alone_and_is_judged_on_both_robots() {
    let dir = tempfile::tempdir().unwrap();
    let (sim, real) = (dir.path().join("sim"), dir.path().join("real"));
    collect(&sim, "nominal", "12000");
    collect(&real, "friction=0.7,gain=0.8,effort=0.8,latency=1", "4000");
    let config = dir.path().join("offline.toml");
    std::fs::write(
        &config,
        "[robot]\nname = \"pendulum\"\n[learner.mbpo]\nensemble = 3\n[imaginers]\nenvs = 16\nsteps = 8\nhorizon = 40\nuncertainty_penalty = 1.0\nuncertainty_relative = true\nuncertainty_stop = 3.0\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let o = rwm(&[
        "train-offline",
        "--config",
        config.to_str().unwrap(),
        "--dataset",
        sim.join("mcap").to_str().unwrap(),
        "--dataset",
        real.join("mcap").to_str().unwrap(),
        "--weights",
        "1,3",
        "--model-steps",
        "40",
        "--policy-iterations",
        "6",
        "--eval-every-s",
        "0",
        "--eval-episodes",
        "2",
        "--seed",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("[world model]") && stderr.contains("held-out error"), "{stderr}");
    assert!(stderr.contains("u ") && stderr.contains("correlation with the error"), "u is calibrated: {stderr}");
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(summary["policy_iterations"], 6);
    assert_eq!(summary["ensemble"], 3);
    assert_eq!(summary["world_model"]["steps"], 40);
    // Both recordings train, each minus its held-out tenth: 10,800 + 3,600 transitions.
    assert_eq!(summary["world_model"]["training_transitions"], 14_400);
    assert_eq!(summary["imagined_transitions"], 6 * 16 * 8);
    assert_eq!(summary["eval_seed"], 9_004_052);
    for e in [&summary["final_evaluation"], &summary["shifted_evaluation"]] {
        assert_eq!(e["episode_scores"].as_array().unwrap().len(), 2, "{summary}");
        assert!(e["score"].as_f64().unwrap().is_finite(), "{summary}");
    }
    assert_eq!(summary["shift"], "friction=0.7,mass=3,gain=0.85,effort=0.85,latency=1");
    let checkpoint = summary["checkpoint"].as_str().unwrap();
    assert!(Path::new(checkpoint).join("policy/policy.safetensors").exists(), "{checkpoint}");

    // The checkpoint is a policy for the other commands.
    let o = rwm(&["play", "--robot", "pendulum", "--policy", checkpoint, "--episodes", "2", "--shift", "real"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("friction=0.7"), "{}", String::from_utf8_lossy(&o.stderr));
    let export = dir.path().join("export");
    let o = rwm(&["export", "--policy", checkpoint, "--robot", "pendulum", "--out", export.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn bad_offline_settings_are_refused_with_the_fix() {
    let o = rwm(&["train-offline", "--robot", "pendulum", "--dataset", "nowhere", "--weights", "1,2"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--weights has 2 values for 1 --dataset"), "{e}");
    let o = rwm(&["train-offline", "--robot", "pendulum", "--dataset", "nowhere", "--penalty", "1"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("learner.mbpo.ensemble"), "{e}");
    let o = rwm(&["train-offline", "--robot", "pendulum", "--dataset", "nowhere", "--weights", "0"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("weight 0"), "{e}");
}
