//! Writes an [`EvalResults`] as `results.csv` (tidy: one number per row), `results.md`
//! (the tables and the paper's claims checked on this data), `results.json` (everything)
//! and the SVG plots of [`super::plots`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;

use super::config::ModelKind;
use super::plots;
use super::results::{EvalResults, Spread, DATA_MEAN, NO_CHANGE};

/// Writes every output file into `dir` (created); returns their paths. `command` is the
/// command line that produced the results, quoted in `results.md`.
pub fn write_all(results: &EvalResults, dir: &Path, command: &str) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the output folder {}", dir.display()))?;
    let mut files = Vec::new();
    let mut write = |name: &str, text: String| -> anyhow::Result<()> {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        files.push(path);
        Ok(())
    };
    write("results.csv", csv(results))?;
    write("results.md", markdown(results, command))?;
    write("results.json", serde_json::to_string_pretty(results)?)?;
    files.extend(plots::write_all(results, dir)?);
    Ok(files)
}

/// The forecast steps the tables show: 1, N, 50, 100 and H, those within H.
pub(crate) fn table_steps(results: &EvalResults) -> Vec<usize> {
    let h = results.config.horizon;
    let mut steps: Vec<usize> =
        [1, results.config.forecast, 50, 100, h].into_iter().filter(|&k| k >= 1 && k <= h).collect();
    steps.sort_unstable();
    steps.dedup();
    steps
}

/// `section,model,history,forecast,noise,step,seeds,mean,std`, one row per number.
pub(crate) fn csv(r: &EvalResults) -> String {
    let mut out = String::from("section,model,history,forecast,noise,step,seeds,mean,std\n");
    let cfg = &r.config;
    let mut row = |section: &str,
                   model: &str,
                   m: usize,
                   n: usize,
                   noise: Option<f64>,
                   step: Option<usize>,
                   seeds: usize,
                   s: Spread| {
        let noise = noise.map_or(String::new(), |v| v.to_string());
        let step = step.map_or(String::new(), |v| v.to_string());
        let _ = writeln!(out, "{section},{model},{m},{n},{noise},{step},{seeds},{},{}", s.mean, s.std);
    };
    for kind in r.models() {
        let (name, n, seeds) = (kind.name(), cfg.training_forecast(kind), r.runs_of(kind).count());
        for (k, s) in r.error_curve(kind).into_iter().enumerate() {
            row("error", name, cfg.history, n, Some(0.0), Some(k + 1), seeds, s);
        }
        let release = r.per_step_release(kind);
        for (k, s) in release.into_iter().enumerate() {
            row("release_error", name, cfg.history, n, Some(0.0), Some(k + 1), seeds, s);
        }
        for level in r.noise_levels().into_iter().skip(1) {
            let curve = r.noise_curve(kind, level);
            for (k, s) in curve.iter().enumerate() {
                row("noise", name, cfg.history, n, Some(level), Some(k + 1), seeds, *s);
            }
            for (k, s) in r.release_noise_curve(kind, level).iter().enumerate() {
                row("release_noise", name, cfg.history, n, Some(level), Some(k + 1), seeds, *s);
            }
        }
        let w = r.window_spread(kind);
        for (section, v) in [("window_median", w.median), ("window_p90", w.p90), ("window_max", w.max)] {
            row(section, name, cfg.history, n, Some(0.0), None, seeds, Spread { mean: v, std: 0.0 });
        }
        if let Some((one, two)) = r.coverage_curves(kind) {
            for (k, s) in one.into_iter().enumerate() {
                row("coverage_1sigma", name, cfg.history, n, Some(0.0), Some(k + 1), seeds, s);
            }
            for (k, s) in two.into_iter().enumerate() {
                row("coverage_2sigma", name, cfg.history, n, Some(0.0), Some(k + 1), seeds, s);
            }
        }
        if kind != ModelKind::Cluster {
            row("train_seconds", name, cfg.history, n, None, None, seeds, r.train_seconds(kind));
        }
    }
    for (name, scores) in [(NO_CHANGE, &r.no_change), (DATA_MEAN, &r.data_mean)] {
        for (k, e) in scores.relative_error.iter().enumerate() {
            row("error", name, cfg.history, 0, Some(0.0), Some(k + 1), 1, Spread { mean: *e, std: 0.0 });
        }
        for (k, e) in scores.release_error.iter().enumerate() {
            row("release_error", name, cfg.history, 0, Some(0.0), Some(k + 1), 1, Spread { mean: *e, std: 0.0 });
        }
    }
    for c in &r.grid {
        let one = |v: f64| Spread { mean: v, std: 0.0 };
        row("grid_error", ModelKind::RwmAr.name(), c.history, c.forecast, Some(0.0), None, 1, one(c.mean_error));
        row("grid_train_seconds", ModelKind::RwmAr.name(), c.history, c.forecast, None, None, 1, one(c.train_seconds));
    }
    out
}

fn pm(s: Spread) -> String {
    format!("{:.4} ± {:.4}", s.mean, s.std)
}

/// The tables and the claims, as markdown.
pub(crate) fn markdown(r: &EvalResults, command: &str) -> String {
    let cfg = &r.config;
    let d = &r.data;
    let mut md = String::new();
    let _ = writeln!(md, "# World-model evaluation: {} / {}\n", d.robot, d.task);
    let _ = writeln!(md, "Command: `{command}`\n");
    let _ = writeln!(
        md,
        "Data: {} training episodes ({} transitions), {} held-out episodes ({} transitions); {} held-out windows, each warmed up on M = {} true steps and forecast H = {} steps autoregressively (means fed back). Relative error e_k = sum|o' - o| / sum|o| in normalized space, sums over windows and dimensions (paper Sec. 4).\n",
        d.train_episodes, d.train_transitions, d.held_out_episodes, d.held_out_transitions, d.eval_windows, cfg.history, cfg.horizon
    );
    let _ = writeln!(
        md,
        "Training: {} iterations x batch {}, AdamW lr {} (weight decay {}, grad-norm clip {}), AR models N = {}, TF models N = 1; {} seed(s) from {}, mean ± std over seeds. Wall time of the suite: {:.0} s.\n",
        cfg.iterations, cfg.batch, cfg.lr, cfg.weight_decay, cfg.max_grad_norm.map_or("none".into(), |c| c.to_string()), cfg.forecast, cfg.seeds, cfg.first_seed, r.wall_seconds
    );
    if let Some(dir) = &cfg.models_dir {
        let suite_runs = r.runs.iter().filter(|m| m.kind != ModelKind::Cluster);
        let loaded = suite_runs.clone().filter(|m| m.loaded).count() + r.grid.iter().filter(|c| c.loaded).count();
        let _ = writeln!(
            md,
            "Models folder {}: {loaded} of {} models loaded from it (train s is then the time of the run that trained them), the rest trained and saved there.\n",
            dir.display(),
            suite_runs.count() + r.grid.len()
        );
    }
    if let Some(path) = &cfg.learner_checkpoint {
        let _ = writeln!(
            md,
            "`rwm-cluster` is the world model of the learner checkpoint {}, trained online by the cluster, not by this suite (no train s). If the dataset is that cluster's own recording, the learner trained on the held-out episodes too: its scores are then not held-out scores.\n",
            path.display()
        );
    }

    let steps = table_steps(r);
    let _ = writeln!(md, "## Relative autoregressive error on held-out trajectories\n");
    let header: Vec<String> = steps.iter().map(|k| format!("e at k={k}")).collect();
    let _ = writeln!(md, "| model | {} | mean e, k=1..{} | train s |", header.join(" | "), cfg.horizon);
    let _ = writeln!(md, "|---|{}---|---|", "---|".repeat(steps.len()));
    for kind in r.models() {
        let cells: Vec<String> = steps.iter().map(|&k| r.error_at(kind, k).map_or("-".into(), pm)).collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} |",
            kind.name(),
            cells.join(" | "),
            pm(r.mean_error(kind)),
            if kind == ModelKind::Cluster { "-".to_owned() } else { format!("{:.1}", r.train_seconds(kind).mean) }
        );
    }
    let cells: Vec<String> =
        steps.iter().map(|&k| r.no_change.error_at(k).map_or("-".into(), |e| format!("{e:.4}"))).collect();
    let _ = writeln!(md, "| {NO_CHANGE} | {} | {:.4} | - |", cells.join(" | "), r.no_change.mean_error());
    let cells: Vec<String> =
        steps.iter().map(|&k| r.data_mean.error_at(k).map_or("-".into(), |e| format!("{e:.4}"))).collect();
    let _ = writeln!(md, "| {DATA_MEAN} | {} | {:.4} | - |\n", cells.join(" | "), r.data_mean.mean_error());

    let _ = writeln!(
        md,
        "## The release's measure, and the spread over windows\n\nr_k = the mean over windows of each window's ratio sum_d|o' - o| / sum_d|o| (the release's `evaluate_system_dynamics` averages per trajectory and step like this), beside the spread of the per-window error w = sum_(k,d)|o' - o| / sum_(k,d)|o| over the {} windows (each statistic averaged over seeds): a mean far above the median is carried by a few windows.\n",
        d.eval_windows
    );
    let header: Vec<String> = steps.iter().map(|k| format!("r at k={k}")).collect();
    let _ = writeln!(
        md,
        "| model | {} | mean r, k=1..{} | median w | 90th pct w | max w |",
        header.join(" | "),
        cfg.horizon
    );
    let _ = writeln!(md, "|---|{}---|---|---|---|", "---|".repeat(steps.len()));
    for kind in r.models() {
        let cells: Vec<String> = steps.iter().map(|&k| r.release_error_at(kind, k).map_or("-".into(), pm)).collect();
        let w = r.window_spread(kind);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.4} | {:.4} | {:.4} |",
            kind.name(),
            cells.join(" | "),
            pm(r.mean_release_error(kind)),
            w.median,
            w.p90,
            w.max
        );
    }
    for (name, scores) in [(NO_CHANGE, &r.no_change), (DATA_MEAN, &r.data_mean)] {
        let cells: Vec<String> =
            steps.iter().map(|&k| scores.release_error_at(k).map_or("-".into(), |e| format!("{e:.4}"))).collect();
        let _ = writeln!(
            md,
            "| {name} | {} | {:.4} | {:.4} | {:.4} | {:.4} |",
            cells.join(" | "),
            scores.mean_release_error(),
            scores.windows.median,
            scores.windows.p90,
            scores.windows.max
        );
    }
    md.push('\n');

    md.push_str(&field_table(r));

    let levels = r.noise_levels();
    let _ = writeln!(
        md,
        "## Noise robustness: mean e over k=1..{} with Gaussian noise on observations and actions\n",
        cfg.horizon
    );
    let heads: Vec<String> = levels.iter().map(|l| format!("σ={l}")).collect();
    let _ = writeln!(md, "| model | {} |", heads.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(levels.len()));
    for kind in r.models() {
        let cells: Vec<String> = levels.iter().map(|&l| pm(noise_mean(r, kind, l))).collect();
        let _ = writeln!(md, "| {} | {} |", kind.name(), cells.join(" | "));
    }
    md.push('\n');

    let _ = writeln!(md, "## Calibration of the predicted sigma (fraction of true values within 1 and 2 sigma; 0.683 / 0.954 when calibrated)\n");
    let _ = writeln!(md, "| model | 1σ at k=1 | 2σ at k=1 | 1σ mean k=1..{h} | 2σ mean k=1..{h} |", h = cfg.horizon);
    let _ = writeln!(md, "|---|---|---|---|---|");
    for kind in r.models() {
        if let Some((one, two)) = r.coverage_curves(kind) {
            let avg = |c: &[Spread]| c.iter().map(|s| s.mean).sum::<f64>() / c.len().max(1) as f64;
            let _ = writeln!(
                md,
                "| {} | {} | {} | {:.3} | {:.3} |",
                kind.name(),
                pm(one[0]),
                pm(two[0]),
                avg(&one),
                avg(&two)
            );
        }
    }
    let _ = writeln!(
        md,
        "\nThe baselines (MLP, RSSM decoder, transformer) are trained with the squared error and predict no sigma.\n"
    );

    if !r.grid.is_empty() {
        let _ = writeln!(
            md,
            "## RWM over history M x forecast N (seed {}, {} iterations each)\n",
            cfg.first_seed, cfg.grid_iterations
        );
        for (title, pick) in [("mean e, k=1..H", 0), ("training seconds", 1)] {
            let _ = writeln!(md, "{title}:\n");
            let _ = writeln!(
                md,
                "| M \\ N | {} |",
                cfg.grid_forecast.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(" | ")
            );
            let _ = writeln!(md, "|---|{}", "---|".repeat(cfg.grid_forecast.len()));
            for &m in &cfg.grid_history {
                let cells: Vec<String> = cfg
                    .grid_forecast
                    .iter()
                    .map(|&n| {
                        r.grid.iter().find(|c| c.history == m && c.forecast == n).map_or("-".into(), |c| {
                            if pick == 0 {
                                format!("{:.4}", c.mean_error)
                            } else {
                                format!("{:.1}", c.train_seconds)
                            }
                        })
                    })
                    .collect();
                let _ = writeln!(md, "| {m} | {} |", cells.join(" | "));
            }
            md.push('\n');
        }
    }

    let _ = writeln!(md, "## The paper's claims on this data\n");
    for line in claims(r) {
        let _ = writeln!(md, "- {line}");
    }
    md
}

/// Where the error is: per observation field, sum|o' - o| / sum|o| over its elements,
/// the windows and the H steps, for each model (first seed) and no-change, with RWM-AR's
/// share of the whole error sum.
fn field_table(r: &EvalResults) -> String {
    let mut md = String::new();
    if r.obs_fields.is_empty() {
        return md;
    }
    let models = r.models();
    let first = |k: ModelKind| r.runs_of(k).next().map(|run| &run.clean);
    let _ = writeln!(
        md,
        "## Where the error is: per observation field, sum|o' - o| / sum|o| over the field, the windows and k=1..{} (first seed)\n",
        r.config.horizon
    );
    let names: Vec<&str> = models.iter().map(|k| k.name()).collect();
    let _ = writeln!(md, "| field | dims | {} | {NO_CHANGE} | rwm-ar share of the error |", names.join(" | "));
    let _ = writeln!(md, "|---|---|{}---|---|", "---|".repeat(names.len()));
    for f in &r.obs_fields {
        let cells: Vec<String> = models
            .iter()
            .map(|&k| first(k).map_or("-".into(), |s| format!("{:.3}", s.field_error(f.offset, f.size).0)))
            .collect();
        let share = first(ModelKind::RwmAr)
            .map_or("-".into(), |s| format!("{:.0} %", 100.0 * s.field_error(f.offset, f.size).1));
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.3} | {share} |",
            f.name,
            f.size,
            cells.join(" | "),
            r.no_change.field_error(f.offset, f.size).0
        );
    }
    md.push('\n');
    md
}

/// Mean e over the horizon under noise `level` (0: clean), over seeds.
pub(crate) fn noise_mean(r: &EvalResults, kind: ModelKind, level: f64) -> Spread {
    let values: Vec<f64> = r
        .runs_of(kind)
        .filter_map(|run| {
            if level == 0.0 {
                Some(run.clean.mean_error())
            } else {
                run.noisy.iter().find(|c| c.level == level).map(|c| super::metrics::mean(&c.relative_error))
            }
        })
        .collect();
    Spread::of(&values)
}

/// Each claim the issue names, checked: "holds" or "does not hold", with the numbers.
pub(crate) fn claims(r: &EvalResults) -> Vec<String> {
    let verdict = |ok: bool| if ok { "**holds**" } else { "**does not hold**" };
    let mut lines = Vec::new();
    let models = r.models();
    let has = |k: ModelKind| models.contains(&k);
    if has(ModelKind::RwmAr) {
        type At = fn(&EvalResults, ModelKind, usize) -> Option<Spread>;
        type Ref = fn(&super::metrics::ForecastScores, usize) -> Option<f64>;
        let measures: [(&str, At, Ref); 2] = [
            ("mean error", EvalResults::error_at, super::metrics::ForecastScores::error_at),
            ("release's error", EvalResults::release_error_at, super::metrics::ForecastScores::release_error_at),
        ];
        for (measure, at, reference) in measures {
            for k in [50usize, 100] {
                let Some(ar) = at(r, ModelKind::RwmAr, k) else { continue };
                let best_other = models
                    .iter()
                    .filter(|&&m| m != ModelKind::RwmAr && m != ModelKind::Cluster)
                    .filter_map(|&m| at(r, m, k).map(|s| (m.name(), s.mean)))
                    .chain(reference(&r.no_change, k).map(|e| (NO_CHANGE, e)))
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((name, e)) = best_other {
                    lines.push(format!(
                        "RWM-AR has the lowest {measure} at step {k}: {} (rwm-ar {:.4}, best other {name} {e:.4})",
                        verdict(ar.mean < e),
                        ar.mean
                    ));
                }
            }
        }
        if has(ModelKind::RwmTf) {
            let (ar, tf) = (r.mean_error(ModelKind::RwmAr).mean, r.mean_error(ModelKind::RwmTf).mean);
            lines.push(format!(
                "RWM-AR beats RWM-TF (mean e over the horizon): {} (ar {ar:.4}, tf {tf:.4})",
                verdict(ar < tf)
            ));
        }
        let levels = r.noise_levels();
        if let (true, Some(&top)) = (has(ModelKind::MlpAr), levels.last()) {
            if top > 0.0 {
                let growth = |k| noise_mean(r, k, top).mean - noise_mean(r, k, 0.0).mean;
                let (g_rwm, g_mlp) = (growth(ModelKind::RwmAr), growth(ModelKind::MlpAr));
                lines.push(format!(
                    "RWM's error grows more slowly with noise than the AR MLP's (increase of mean e from σ=0 to σ={top}): {} (rwm-ar +{g_rwm:.4}, mlp-ar +{g_mlp:.4})",
                    verdict(g_rwm < g_mlp)
                ));
            }
        }
        let (rwm, none) = (r.mean_error(ModelKind::RwmAr).mean, r.no_change.mean_error());
        lines.push(format!(
            "RWM-AR beats the no-change predictor: {} (rwm-ar {rwm:.4}, no-change {none:.4})",
            verdict(rwm < none)
        ));
    } else {
        lines.push("rwm-ar was not among the models: no claim checked".into());
    }
    lines.extend(grid_claims(r));
    lines
}

/// Fig. S8's trends on the M x N grid: the error falls with N (about 10x from 1 to 8 in
/// the paper) and with M (flattening beyond about 16), and training time grows with N.
pub(crate) fn grid_claims(r: &EvalResults) -> Vec<String> {
    let verdict = |ok: bool| if ok { "**holds**" } else { "**does not hold**" };
    let cell = |m: usize, n: usize| r.grid.iter().find(|c| c.history == m && c.forecast == n);
    let cfg = &r.config;
    let (Some(&m_lo), Some(&m_hi), Some(&n_lo), Some(&n_hi)) = (
        cfg.grid_history.iter().min(),
        cfg.grid_history.iter().max(),
        cfg.grid_forecast.iter().min(),
        cfg.grid_forecast.iter().max(),
    ) else {
        return Vec::new();
    };
    let mut lines = Vec::new();
    if n_lo < n_hi {
        if let (Some(a), Some(b)) = (cell(m_hi, n_lo), cell(m_hi, n_hi)) {
            lines.push(format!(
                "Fig. S8: the error falls with the forecast horizon N (M {m_hi}, N {n_lo} → {n_hi}): {} ({:.4} → {:.4}, {:.1}x; paper: about 10x from N 1 to 8)",
                verdict(b.mean_error < a.mean_error),
                a.mean_error,
                b.mean_error,
                a.mean_error / b.mean_error.max(1e-12)
            ));
            lines.push(format!(
                "Fig. S8: training time grows with N (M {m_hi}, N {n_lo} → {n_hi}): {} ({:.1} s → {:.1} s)",
                verdict(b.train_seconds > a.train_seconds),
                a.train_seconds,
                b.train_seconds
            ));
        }
    }
    if m_lo < m_hi {
        if let (Some(a), Some(b)) = (cell(m_lo, n_hi), cell(m_hi, n_hi)) {
            let mid =
                cfg.grid_history.iter().copied().filter(|&m| m >= 16 && m < m_hi).min().and_then(|m| cell(m, n_hi));
            let flat = mid.map_or(String::new(), |c| {
                format!(
                    "; from M {} to {m_hi} it changes by {:+.0} %",
                    c.history,
                    100.0 * (b.mean_error - c.mean_error) / c.mean_error.max(1e-12)
                )
            });
            lines.push(format!(
                "Fig. S8: the error falls with the history horizon M (N {n_hi}, M {m_lo} → {m_hi}): {} ({:.4} → {:.4}{flat})",
                verdict(b.mean_error < a.mean_error),
                a.mean_error,
                b.mean_error
            ));
        }
    }
    lines
}
