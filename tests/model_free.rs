//! `rwm train-model-free` as a user runs it: a tiny budget on the quadruped prints progress
//! lines and a JSON summary with finite figures.
#![allow(clippy::unwrap_used, missing_docs)]

use std::process::Command;

#[test]
fn train_model_free_on_anymal_prints_a_finite_summary() {
    let out = Command::new(env!("CARGO_BIN_EXE_rwm"))
        .args(["train-model-free", "--robot", "anymal", "--envs", "4", "--steps-per-iteration", "8"])
        .args(["--iterations", "3", "--print-every-s", "0", "--seed", "3"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "stdout {stdout}\nstderr {}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.lines().filter(|l| l.starts_with("iter ")).count() >= 3, "{stdout}");
    assert!(stdout.contains("reward/track_lin_vel_xy"), "{stdout}");
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(summary["task"], "anymal_velocity");
    assert_eq!((summary["iterations"].as_u64(), summary["transitions"].as_u64()), (Some(3), Some(3 * 8 * 4)));
    let step = summary["final_step_reward"].as_f64().unwrap();
    let track = summary["final_tracking"].as_f64().unwrap();
    assert!(step.is_finite() && track > 0.0 && track <= 1.0, "{summary}");
}

/// `--record`: every transition PPO collected is in the MCAP files, in order, one batch per
/// iteration, with the robot's spec; `rwm pretrain` takes them as a recording of the
/// task (the spec digest matches the cluster's).
#[test]
fn a_recorded_model_free_run_is_a_dataset_rwm_pretrain_trains_on() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let out = Command::new(env!("CARGO_BIN_EXE_rwm"))
        .args(["train-model-free", "--robot", "anymal", "--envs", "16", "--steps-per-iteration", "24"])
        .args(["--iterations", "30", "--print-every-s", "60", "--seed", "5", "--init-std", "0.1", "--record"])
        .arg(&rec)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let data = rwm_protocol::log::read_dataset(&[rec.join("mcap")]).unwrap();
    assert_eq!(data.specs.len(), 1, "{:?}", data.specs.keys());
    let seqs: Vec<u64> = data.batches.iter().map(|b| b.seq).collect();
    assert_eq!(seqs, (0..30).collect::<Vec<_>>());
    // Enough for the learner's 10,000 transitions before world-model training.
    assert_eq!(data.transitions(), 30 * 24 * 16);
    assert!(data.batches.iter().all(|b| b.count == 24 * 16 && b.obs.iter().all(|x| x.is_finite())));
    // Each environment's steps run on within an episode, as an actor's do.
    let first = &data.batches[0];
    assert_eq!(first.env[..17], (0..16).chain([0]).collect::<Vec<u32>>()[..]);
    assert_eq!((first.step[0], first.step[16]), (0, 1));

    let pre = dir.path().join("pre");
    let out = Command::new(env!("CARGO_BIN_EXE_rwm"))
        .args([
            "pretrain",
            "--robot",
            "anymal",
            "--steps",
            "20",
            "--report-every",
            "10",
            "--holdout",
            "0.1",
            "--dataset",
        ])
        .arg(rec.join("mcap"))
        .arg("--out")
        .arg(&pre)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(summary["steps"], 20, "{summary}");
    assert!(summary["training_transitions"].as_u64().unwrap() > 1000, "{summary}");
}

/// `--record-after N`: the recording holds only what PPO collected after its first N
/// transitions (the end of a run), and `--hidden` sets the actor-critic's layers.
#[test]
fn record_after_keeps_the_end_of_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let out = Command::new(env!("CARGO_BIN_EXE_rwm"))
        .args(["train-model-free", "--robot", "anymal", "--envs", "4", "--steps-per-iteration", "8"])
        .args(["--iterations", "6", "--print-every-s", "60", "--seed", "5", "--hidden", "16,16"])
        .args(["--record-after", "96", "--record"])
        .arg(&rec)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("\"hidden\":[16,16]"), "{stdout}");
    let data = rwm_protocol::log::read_dataset(&[rec.join("mcap")]).unwrap();
    // 6 iterations of 32 transitions, the first 3 left out.
    assert_eq!(data.transitions(), 3 * 32);
    assert_eq!(data.batches.iter().map(|b| b.seq).collect::<Vec<_>>(), vec![0, 1, 2]);
    // The recording starts inside the run: environment 0 is 24 steps into its first episode
    // or into a later one.
    let first = &data.batches[0];
    assert_eq!(first.env[0], 0);
    assert!(
        first.episode[0] > 0 || first.step[0] > 0,
        "{:?} {:?}",
        first.episode[..4].to_vec(),
        first.step[..4].to_vec()
    );
}

/// `--record-every K`: one iteration in K is recorded, from the first on.
#[test]
fn record_every_spans_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let out = Command::new(env!("CARGO_BIN_EXE_rwm"))
        .args(["train-model-free", "--robot", "anymal", "--envs", "4", "--steps-per-iteration", "8"])
        .args(["--iterations", "7", "--print-every-s", "60", "--seed", "5", "--record-every", "3", "--record"])
        .arg(&rec)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let data = rwm_protocol::log::read_dataset(&[rec.join("mcap")]).unwrap();
    // Iterations 0, 3 and 6 of 32 transitions each; the first starts the episodes.
    assert_eq!(data.transitions(), 3 * 32);
    assert_eq!((data.batches[0].episode[0], data.batches[0].step[0]), (0, 0));
    let second = &data.batches[1];
    assert!(second.episode[0] > 0 || second.step[0] > 0, "iteration 3 goes on from the run's state");
}
