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
