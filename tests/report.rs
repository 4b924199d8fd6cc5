//! A short real run leaves its plots: `rwm launch` records every metrics report in the run
//! folder (`metrics.jsonl`, TensorBoard files in `tb/`) and writes the report at its end
//! (SVG plots in `report/`, `index.html` linking them); `rwm report RUN_DIR` writes the
//! same files again from the folder alone.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use common::*;

/// The swing-up cluster, quick to its first world-model step and policy.
const CONFIG: &str = r#"
[learner.mbpo]
min_transitions = 1000
warmup_model_steps = 20
publish_model_every = 10

[evaluation]
every_s = 4.0
stop_on_success = false

[imaginers]
count = 1
envs = 32
steps = 16
"#;

/// The report's plots, by file name (a renamed plot breaks this test, not a user's link).
const PLOTS: [&str; 7] = [
    "fig5_model_error.svg",
    "fig5_imagined_vs_true_reward.svg",
    "eval_score.svg",
    "eval_falls.svg",
    "real_transitions.svg",
    "ppo_policy_loss.svg",
    "ppo_value_loss.svg",
];

/// Whether a plot drew anything (an empty one says so in its middle).
fn has_data(svg: &str) -> bool {
    !svg.contains("no data in this run")
}

#[test]
fn a_short_run_leaves_its_plots_and_rwm_report_writes_them_again() {
    let port = rwm_protocol::session::free_local_port().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("cluster.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let run = dir.path().join("run");
    let out = std::process::Command::new(RWM)
        .args(["launch", "--listen", &format!("tcp/127.0.0.1:{port}"), "--cluster", &format!("report-{port}")])
        .args(["--duration", "20", "--run-dir", run.to_str().unwrap(), "--config", config.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let summary = last_json(&String::from_utf8_lossy(&out.stdout));
    let index = run.join("index.html");
    assert_eq!(summary["report"].as_str(), Some(index.to_str().unwrap()), "{summary}");

    // The raw series: one line per report, one TensorBoard event file.
    let lines = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap().lines().count();
    assert!(lines > 10, "{lines} reports in 20 s:\n{err}");
    let tb: Vec<_> = std::fs::read_dir(run.join("tb")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(tb.len(), 1, "{tb:?}");
    assert!(tb[0].to_str().unwrap().starts_with("events.out.tfevents."), "{tb:?}");

    // Every plot is a whole SVG document, linked from the page.
    let html = std::fs::read_to_string(&index).unwrap();
    let read = |file: &str| std::fs::read_to_string(run.join("report").join(file)).unwrap();
    for file in PLOTS {
        let svg = read(file);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{file}: {svg}");
        assert!(html.contains(&format!("<img src=\"report/{file}\"")), "{file} is not on the page:\n{html}");
    }
    // Data from the first seconds on: transitions, and the world model training on them.
    assert!(has_data(&read("real_transitions.svg")) && read("real_transitions.svg").contains("<polyline"), "{err}");
    assert!(has_data(&read("fig5_model_error.svg")), "{err}");
    // Imagined beside true reward once one policy version was trained on and evaluated.
    let fig5 =
        std::fs::read_to_string(run.join("checkpoints").join("imagination_vs_reality.jsonl")).unwrap_or_default();
    if fig5.lines().count() > 0 {
        assert!(has_data(&read("fig5_imagined_vs_true_reward.svg")), "{fig5}");
    }

    // The same report from the folder alone.
    std::fs::remove_dir_all(run.join("report")).unwrap();
    let out = std::process::Command::new(RWM).args(["report", run.to_str().unwrap()]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let again = last_json(&String::from_utf8_lossy(&out.stdout));
    let files: Vec<String> = again["plots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| std::path::Path::new(p.as_str().unwrap()).file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(files, PLOTS, "{again}");
    assert_eq!(again["summary"]["reports"].as_u64(), Some(lines as u64), "{again}");
    assert_eq!(std::fs::read_to_string(&index).unwrap(), html, "the page changed");

    // A folder that is no run says what it expected.
    let out = std::process::Command::new(RWM).args(["report", dir.path().to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("metrics.jsonl") && err.contains("rwm launch"), "{err}");
}
