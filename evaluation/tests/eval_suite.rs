//! End to end: pendulum episodes from the simulator -> an MCAP file written with the
//! recorder's writer -> read back -> the whole evaluation suite with tiny sizes -> every
//! output file exists and parses, a trained RWM beats "no change" on held-out data, and
//! the same seed gives the same numbers.

#![allow(clippy::unwrap_used)]

use std::path::Path;

use rwm_actors::{robot_by_name, Exploration, ExplorationConfig, Robot, StepBatch};
use rwm_eval::config::ModelSizes;
use rwm_eval::report::write_all;
use rwm_eval::{run_suite, EvalConfig, ModelKind};
use rwm_protocol::log::{read_dataset, LogWriter, LogWriterConfig};
use rwm_protocol::{TransitionBatch, Wire};

/// `steps` control steps of `envs` exploring pendulums, recorded to one MCAP file in `dir`.
fn record_pendulum(dir: &Path, envs: usize, steps: usize, seed: u64) {
    let mut env = robot_by_name("pendulum", None, envs, seed).unwrap();
    let info = env.info().clone();
    let l = &info.layouts;
    let spec = rwm_actors::spec_of(&env, "sim");
    let mut writer = LogWriter::new(LogWriterConfig::new(dir)).unwrap();
    writer.write_spec("rwm/test/actor/sim/spec", &spec, 0).unwrap();
    let mut explore = Exploration::new(ExplorationConfig::default(), envs, l.action.dim, info.dt as f32, seed);
    let mut actions = vec![0.0; envs * l.action.dim];
    let mut rows = StepBatch::new(l);
    for seq in 0..steps as u64 {
        explore.act(&mut actions);
        rows.clear();
        env.step(&actions, &mut rows).unwrap();
        let mut batch = TransitionBatch {
            protocol_version: rwm_protocol::PROTOCOL_VERSION,
            actor_id: "sim".into(),
            seq,
            count: rows.len() as u32,
            env: rows.env.clone(),
            episode: rows.episode.clone(),
            step: rows.step.clone(),
            obs: rows.obs.clone(),
            action: rows.action.clone(),
            reward: rows.reward.clone(),
            next_obs: rows.next_obs.clone(),
            next_privileged: rows.next_privileged.clone(),
            terminated: rows.terminated.clone(),
            truncated: rows.truncated.clone(),
            command: rows.command.clone(),
            ..Default::default()
        };
        let bytes = batch.to_bytes();
        writer.write_batch("rwm/test/actor/sim/transitions", &batch, &bytes, seq + 1).unwrap();
    }
    writer.finish().unwrap();
}

fn tiny_sizes() -> ModelSizes {
    ModelSizes {
        rwm_gru_hidden: 32,
        rwm_gru_layers: 1,
        rwm_head_hidden: 32,
        mlp_hidden: vec![32, 32],
        rssm_gru_hidden: 32,
        rssm_gru_layers: 1,
        rssm_latent_vars: 2,
        rssm_classes: 8,
        rssm_head_hidden: 32,
        transformer_d: 16,
        transformer_heads: 4,
        transformer_layers: 1,
        transformer_context: 8,
    }
}

fn tiny_config() -> EvalConfig {
    EvalConfig {
        models: ModelKind::ALL.to_vec(),
        seeds: 2,
        history: 8,
        forecast: 4,
        horizon: 24,
        iterations: 120,
        batch: 32,
        lr: 3e-3,
        eval_windows: 64,
        grid_history: vec![4, 8],
        grid_forecast: vec![1, 4],
        grid_iterations: 60,
        sizes: tiny_sizes(),
        ..EvalConfig::default()
    }
}

#[test]
fn whole_suite_on_a_tiny_pendulum_dataset() {
    tch::set_num_threads(1);
    let data_dir = tempfile::tempdir().unwrap();
    record_pendulum(data_dir.path(), 8, 260, 1);
    let dataset = read_dataset(&[data_dir.path().to_owned()]).unwrap();
    assert_eq!(dataset.transitions(), 8 * 260);

    let cfg = tiny_config();
    let mut reports = 0usize;
    let results = run_suite(&dataset, &cfg, &mut |p| {
        assert!(p.iteration <= p.iterations && p.job <= p.jobs && p.loss.is_finite(), "{p:?}");
        reports += 1;
    })
    .unwrap();
    assert_eq!(reports, 8 * 2 * 120 + 4 * 60, "one progress report per iteration");
    assert_eq!(results.runs.len(), 8 * 2);
    assert_eq!(results.grid.len(), 4);

    let out = tempfile::tempdir().unwrap();
    let files = write_all(&results, out.path(), "test").unwrap();
    for name in [
        "results.csv",
        "results.md",
        "results.json",
        "error_vs_step.svg",
        "noise.svg",
        "calibration.svg",
        "grid_error.svg",
        "grid_time.svg",
        "trajectories.svg",
    ] {
        let path = out.path().join(name);
        assert!(files.contains(&path), "{name} not reported in {files:?}");
        let text = std::fs::read_to_string(&path).unwrap();
        if name.ends_with(".svg") {
            assert!(text.contains("<svg"), "{name} is not SVG");
            assert!(text.trim_end().ends_with("</svg>"), "{name} is not closed");
            assert!(
                text.contains("<text") && (text.contains("<polyline") || text.contains("<rect")),
                "{name} is empty"
            );
        }
    }
    // CSV: a header and rows of 9 fields whose numbers parse.
    let csv = std::fs::read_to_string(out.path().join("results.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), "section,model,history,forecast,noise,step,seeds,mean,std");
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == 9 && r[7].parse::<f64>().is_ok() && r[8].parse::<f64>().is_ok()));
    let error_rows = rows.iter().filter(|r| r[0] == "error" && r[1] == "rwm-ar").count();
    assert_eq!(error_rows, 24, "one error row per forecast step");
    let release_rows = rows.iter().filter(|r| r[0] == "release_error" && r[1] == "rwm-ar").count();
    assert_eq!(release_rows, 24, "one release-measure row per forecast step");
    // Predicting the data mean (0 in normalized space) scores exactly 1 on both measures.
    assert!(results
        .data_mean
        .relative_error
        .iter()
        .chain(&results.data_mean.release_error)
        .all(|e| (e - 1.0).abs() < 1e-4));
    for run in &results.runs {
        let w = run.clean.windows;
        assert!(w.median <= w.p90 && w.p90 <= w.max && w.median > 0.0, "{:?} window spread {w:?}", run.kind);
        assert_eq!(run.clean.release_error.len(), 24);
        assert!(run.noisy.iter().all(|c| c.release_error.len() == 24));
    }
    for section in [
        "noise",
        "release_noise",
        "window_p90",
        "coverage_1sigma",
        "coverage_2sigma",
        "grid_error",
        "grid_train_seconds",
        "train_seconds",
    ] {
        assert!(rows.iter().any(|r| r[0] == section), "no {section} rows");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("results.json")).unwrap()).unwrap();
    assert_eq!(json["runs"].as_array().unwrap().len(), 16);
    let md = std::fs::read_to_string(out.path().join("results.md")).unwrap();
    assert!(md.contains("| rwm-ar |") && md.contains("| no-change |") && md.contains("M \\ N"), "{md}");
    assert!(md.contains("| data-mean |") && md.contains("The release's measure") && md.contains("Fig. S8"), "{md}");
    assert!(md.contains("Where the error is"), "{md}");
    for run in &results.runs {
        let (rel, share) = run.clean.field_error(0, run.clean.dim_abs_error.len());
        assert!((share - 1.0).abs() < 1e-6 && rel.is_finite() && rel > 0.0, "{:?}: {rel} {share}", run.kind);
    }

    // A trained RWM beats "no change" on held-out trajectories, for every seed.
    let none = results.no_change.mean_error();
    for run in results.runs.iter().filter(|r| r.kind == ModelKind::RwmAr) {
        let rwm = run.clean.mean_error();
        eprintln!("held out, H 24: rwm-ar seed {} {rwm:.4}, no-change {none:.4}", run.seed);
        assert!(rwm < none, "rwm-ar seed {} error {rwm} is not below no-change {none}", run.seed);
    }
    let cov = results.runs[0].clean.coverage_2sigma.as_ref().unwrap()[0];
    assert!((0.0..=1.0).contains(&cov));

    // Same seed, same numbers: a smaller suite twice.
    let small = EvalConfig {
        models: vec![ModelKind::RwmAr, ModelKind::RssmAr],
        seeds: 1,
        iterations: 20,
        grid_history: vec![],
        ..tiny_config()
    };
    let a = run_suite(&dataset, &small, &mut |_| {}).unwrap();
    let b = run_suite(&dataset, &small, &mut |_| {}).unwrap();
    assert_eq!(a.runs.len(), 2);
    for (x, y) in a.runs.iter().zip(&b.runs) {
        assert_eq!(x.clean, y.clean, "{:?} differs between two runs with seed {}", x.kind, x.seed);
        assert_eq!(x.noisy, y.noisy);
    }
    let c = run_suite(&dataset, &EvalConfig { first_seed: 5, ..small.clone() }, &mut |_| {}).unwrap();
    assert_ne!(a.runs[0].clean, c.runs[0].clean, "another seed gives other numbers");

    // A models folder: the first run trains and saves every model, the second loads them
    // all (no training iterations, the same scores), also for a longer horizon; other
    // settings on the same folder are refused by name.
    let models = tempfile::tempdir().unwrap();
    let stored = EvalConfig {
        models: vec![ModelKind::RwmAr, ModelKind::MlpAr, ModelKind::TransformerAr],
        grid_history: vec![4],
        grid_forecast: vec![2],
        grid_iterations: 10,
        models_dir: Some(models.path().to_owned()),
        ..small
    };
    let trained = run_suite(&dataset, &stored, &mut |_| {}).unwrap();
    assert!(trained.runs.iter().all(|r| !r.loaded) && !trained.grid[0].loaded);
    assert!(models.path().join("rwm-ar-M8-N4-it20-seed0/weights.safetensors").exists());
    assert!(models.path().join("rwm-ar-M4-N2-it10-seed0/manifest.json").exists(), "the grid cell is stored too");
    let mut iterations = 0;
    let reloaded =
        run_suite(&dataset, &stored, &mut |p| iterations += usize::from(p.iteration < p.iterations)).unwrap();
    assert_eq!(iterations, 0, "a loaded model reports one finished step, no training");
    assert!(reloaded.runs.iter().all(|r| r.loaded) && reloaded.grid[0].loaded);
    for (x, y) in trained.runs.iter().zip(&reloaded.runs) {
        assert_eq!(x.clean, y.clean, "{:?} scores differently after loading", x.kind);
        assert_eq!(x.final_loss, y.final_loss);
    }
    let longer = run_suite(&dataset, &EvalConfig { horizon: 30, ..stored.clone() }, &mut |_| {}).unwrap();
    assert!(longer.runs.iter().all(|r| r.loaded && r.clean.relative_error.len() == 30));
    // A learner checkpoint's world model is scored next to them, as rwm-cluster.
    let ckpt = tempfile::tempdir().unwrap();
    let world_model = rwm_learner::world_model_training::WorldModelTrainer::new(
        rwm_learner::world_model_training::TrainConfig::default(),
        rwm_nets::world_model::WorldModelConfig {
            gru_hidden: 16,
            gru_layers: 1,
            head_hidden: 16,
            ..rwm_nets::world_model::WorldModelConfig::new(4, 1, 0, vec![])
        },
        tch::Device::Cpu,
    )
    .unwrap();
    world_model.save(&ckpt.path().join("ckpt-1").join("world_model")).unwrap();
    let with_cluster = EvalConfig { learner_checkpoint: Some(ckpt.path().join("ckpt-1")), ..stored.clone() };
    let scored = run_suite(&dataset, &with_cluster, &mut |_| {}).unwrap();
    let cluster = scored.runs.iter().find(|r| r.kind == ModelKind::Cluster).expect("rwm-cluster scored");
    assert!(cluster.clean.mean_error().is_finite() && scored.models().contains(&ModelKind::Cluster));
    let report_dir = tempfile::tempdir().unwrap();
    write_all(&scored, report_dir.path(), "test").unwrap();
    let md = std::fs::read_to_string(report_dir.path().join("results.md")).unwrap();
    assert!(md.contains("| rwm-cluster |") && md.contains("4 of 4 models loaded"), "{md}");
    let err = run_suite(&dataset, &EvalConfig { lr: 1e-2, ..stored }, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("lr: 0.003 there, 0.01 now") && err.contains("--models-dir"), "{err}");
}
