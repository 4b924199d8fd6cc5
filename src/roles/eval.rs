//! `rwm eval world-model`: the shell around the evaluation suite
//! (`rwm_eval`): reads the MCAP dataset, runs the suite with progress on
//! stderr, writes the tables and plots, and names the output folder when it finishes.
use std::io::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use rwm_eval::config::{ModelSizes, RwmTraining};
use rwm_eval::report::write_all;
use rwm_eval::{run_suite, EvalConfig, ModelKind, Progress};
use rwm_learner::world_model_training::{Feedback, ObsLoss};

/// `rwm eval` subcommands.
#[derive(clap::Subcommand, Debug, Clone)]
pub(crate) enum EvalCommand {
    /// Train RWM-AR, RWM-TF and the MLP, RSSM and transformer baselines on a recorded
    /// dataset and compare their autoregressive error on held-out episodes (paper Fig. 3, 4, S8).
    WorldModel(Box<WorldModelArgs>),
    /// Summarize a recorded dataset as one JSON line: episodes and their lengths, falls,
    /// speed, foot contacts and touch-downs, and how many episodes are long enough for the
    /// world-model suite's forecast windows.
    Dataset(DatasetArgs),
}

/// Settings of `rwm eval dataset`.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct DatasetArgs {
    /// MCAP files or folders of them (a recorder's `--dir`, e.g. runs/<t>/mcap).
    #[arg(long, required = true, num_args = 1..)]
    pub(crate) dataset: Vec<PathBuf>,
    /// Episode length (control steps) a forecast window needs: the suite's --history +
    /// --steps with their defaults.
    #[arg(long, default_value_t = EvalConfig::default().window_steps())]
    pub(crate) window_steps: u64,
}

/// The suite's defaults: every flag below takes its default from here.
fn defaults() -> EvalConfig {
    EvalConfig::default()
}

/// The flag's name of what RWM training feeds back.
fn feedback_name(f: Feedback) -> &'static str {
    match f {
        Feedback::Sample => "sample",
        Feedback::Mean => "mean",
    }
}

/// The flag's name of RWM's observation loss.
fn loss_name(l: ObsLoss) -> &'static str {
    match l {
        ObsLoss::GaussianNll => "nll",
        ObsLoss::SampledMse => "mse",
    }
}

/// Settings of `rwm eval world-model` (defaults: the paper's architectures, a CPU-sized budget).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct WorldModelArgs {
    /// MCAP files or folders of them (a recorder's `--dir`, e.g. runs/<t>/mcap).
    #[arg(long, required = true, num_args = 1..)]
    pub(crate) dataset: Vec<PathBuf>,
    /// Models: rwm-ar, rwm-tf, mlp-ar, mlp-tf, rssm-ar, rssm-tf, transformer-ar,
    /// transformer-tf (mlp, rssm, transformer mean -ar). The no-change reference is always included.
    #[arg(long, value_delimiter = ',', default_values_t = defaults().models.iter().map(|m| m.name().to_owned()).collect::<Vec<_>>())]
    pub(crate) models: Vec<String>,
    /// Seeds per model (results are mean ± std over them).
    #[arg(long, default_value_t = defaults().seeds)]
    pub(crate) seeds: usize,
    /// First seed (seeds are first, first + 1, ...).
    #[arg(long, default_value_t = defaults().first_seed)]
    pub(crate) first_seed: u64,
    /// Output folder (default: runs/eval-<unix time>-<process id>).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Forecast steps H evaluated on held-out windows.
    #[arg(long, default_value_t = defaults().horizon)]
    pub(crate) steps: usize,
    /// History horizon M (warm-up steps) of training and evaluation.
    #[arg(long, default_value_t = defaults().history)]
    pub(crate) history: usize,
    /// Forecast horizon N of autoregressive training (teacher-forced models use 1).
    #[arg(long, default_value_t = defaults().forecast)]
    pub(crate) forecast: usize,
    /// Training iterations per model.
    #[arg(long, default_value_t = defaults().iterations)]
    pub(crate) iterations: usize,
    /// Windows per training iteration.
    #[arg(long, default_value_t = defaults().batch)]
    pub(crate) batch: usize,
    /// AdamW learning rate.
    #[arg(long, default_value_t = defaults().lr)]
    pub(crate) lr: f64,
    /// AdamW weight decay.
    #[arg(long, default_value_t = defaults().weight_decay)]
    pub(crate) weight_decay: f64,
    /// Global gradient-norm clip for every model (0: none).
    #[arg(long, default_value_t = defaults().max_grad_norm.unwrap_or(0.0))]
    pub(crate) max_grad_norm: f64,
    /// Share of episodes held out.
    #[arg(long, default_value_t = defaults().held_out_fraction)]
    pub(crate) held_out: f64,
    /// Held-out windows scored.
    #[arg(long, default_value_t = defaults().eval_windows)]
    pub(crate) eval_windows: usize,
    /// Noise scales on observations and actions (normalized space).
    #[arg(long, value_delimiter = ',', default_values_t = defaults().noise_levels)]
    pub(crate) noise: Vec<f64>,
    /// History horizons M of the RWM ablation grid.
    #[arg(long, value_delimiter = ',', default_values_t = defaults().grid_history)]
    pub(crate) grid_history: Vec<usize>,
    /// Forecast horizons N of the ablation grid.
    #[arg(long, value_delimiter = ',', default_values_t = defaults().grid_forecast)]
    pub(crate) grid_forecast: Vec<usize>,
    /// Iterations per grid cell (default: --iterations).
    #[arg(long)]
    pub(crate) grid_iterations: Option<usize>,
    /// Skip the M x N grid.
    #[arg(long)]
    pub(crate) no_grid: bool,
    /// Folder of trained models: a model whose folder is there (same model, M, N,
    /// iterations, seed, settings and training split) is loaded instead of trained, and
    /// every model trained is saved there, so a re-run with other --noise, --steps or
    /// --eval-windows costs no training. Other settings on the same folder are an error.
    #[arg(long)]
    pub(crate) models_dir: Option<PathBuf>,
    /// Also score the world model a cluster's learner trained online: a `ckpt-*` folder
    /// or the checkpoints folder of an `rwm launch` run (its newest checkpoint), shown as
    /// `rwm-cluster`. It must be for the dataset's robot.
    #[arg(long)]
    pub(crate) learner_checkpoint: Option<PathBuf>,
    /// libtorch CPU threads (1 by default: on cores shared with other processes, more
    /// threads made the same training several times slower here).
    #[arg(long, default_value_t = 1)]
    pub(crate) threads: i32,
    /// Where models train and are scored: cpu, cuda or auto (CUDA when libtorch sees a GPU).
    #[arg(long, default_value_t = defaults().device)]
    pub(crate) device: rwm_nets::device::DeviceChoice,
    /// RWM GRU hidden units.
    #[arg(long, default_value_t = defaults().sizes.rwm_gru_hidden)]
    pub(crate) rwm_hidden: usize,
    /// RWM GRU layers.
    #[arg(long, default_value_t = defaults().sizes.rwm_gru_layers)]
    pub(crate) rwm_layers: usize,
    /// RWM head hidden units.
    #[arg(long, default_value_t = defaults().sizes.rwm_head_hidden)]
    pub(crate) rwm_head: usize,
    /// RWM: initial learnable upper bound of log sigma, normalized space (-2: sigma up to
    /// e^-2 = 0.14 data standard deviations; the learner's 0.5 let the humanoid's 100-step
    /// forecasts diverge, docs/results.md); pass 0.5 to compare.
    #[arg(long, default_value_t = defaults().rwm.max_log_std, allow_negative_numbers = true)]
    pub(crate) rwm_max_log_std: f64,
    /// RWM: what training feeds back over the N forecast steps: `sample` (the
    /// reparameterized draw, eq. 2) or `mean` (what the suite's forecasts feed back).
    #[arg(long, default_value_t = feedback_name(defaults().rwm.feedback).to_owned(), value_parser = ["sample", "mean"])]
    pub(crate) rwm_train_feedback: String,
    /// RWM: observation loss, `nll` (Gaussian NLL) or `mse` (the release's squared error
    /// of the sampled prediction, every dimension weighted alike).
    #[arg(long, default_value_t = loss_name(defaults().rwm.loss).to_owned(), value_parser = ["nll", "mse"])]
    pub(crate) rwm_loss: String,
    /// RWM: keep every predicted mean within this many data standard deviations of the
    /// data mean, per dimension, in training and forecasting (0: no bound).
    #[arg(long, default_value_t = defaults().rwm.clamp_std.unwrap_or(0.0))]
    pub(crate) rwm_clamp_std: f64,
    /// MLP hidden layers.
    #[arg(long, value_delimiter = ',', default_values_t = defaults().sizes.mlp_hidden)]
    pub(crate) mlp_hidden: Vec<usize>,
    /// RSSM GRU hidden units.
    #[arg(long, default_value_t = defaults().sizes.rssm_gru_hidden)]
    pub(crate) rssm_hidden: usize,
    /// RSSM GRU layers.
    #[arg(long, default_value_t = defaults().sizes.rssm_gru_layers)]
    pub(crate) rssm_layers: usize,
    /// RSSM categorical latent variables.
    #[arg(long, default_value_t = defaults().sizes.rssm_latent_vars)]
    pub(crate) rssm_latent_vars: usize,
    /// RSSM classes per latent variable.
    #[arg(long, default_value_t = defaults().sizes.rssm_classes)]
    pub(crate) rssm_classes: usize,
    /// RSSM prior / posterior / decoder hidden units.
    #[arg(long, default_value_t = defaults().sizes.rssm_head_hidden)]
    pub(crate) rssm_head: usize,
    /// Transformer width d.
    #[arg(long, default_value_t = defaults().sizes.transformer_d)]
    pub(crate) transformer_d: usize,
    /// Transformer heads.
    #[arg(long, default_value_t = defaults().sizes.transformer_heads)]
    pub(crate) transformer_heads: usize,
    /// Transformer blocks.
    #[arg(long, default_value_t = defaults().sizes.transformer_layers)]
    pub(crate) transformer_layers: usize,
    /// Transformer context (steps in view).
    #[arg(long, default_value_t = defaults().sizes.transformer_context)]
    pub(crate) transformer_context: usize,
}

impl WorldModelArgs {
    /// The suite's configuration.
    fn config(&self) -> anyhow::Result<EvalConfig> {
        let models = self.models.iter().map(|m| ModelKind::parse(m.trim())).collect::<anyhow::Result<Vec<_>>>()?;
        let cfg = EvalConfig {
            models,
            seeds: self.seeds,
            first_seed: self.first_seed,
            history: self.history,
            forecast: self.forecast,
            horizon: self.steps,
            iterations: self.iterations,
            batch: self.batch,
            lr: self.lr,
            weight_decay: self.weight_decay,
            max_grad_norm: (self.max_grad_norm > 0.0).then_some(self.max_grad_norm),
            held_out_fraction: self.held_out,
            eval_windows: self.eval_windows,
            noise_levels: self.noise.clone(),
            grid_history: if self.no_grid { Vec::new() } else { self.grid_history.clone() },
            grid_forecast: self.grid_forecast.clone(),
            grid_iterations: self.grid_iterations.unwrap_or(self.iterations),
            sizes: ModelSizes {
                rwm_gru_hidden: self.rwm_hidden,
                rwm_gru_layers: self.rwm_layers,
                rwm_head_hidden: self.rwm_head,
                mlp_hidden: self.mlp_hidden.clone(),
                rssm_gru_hidden: self.rssm_hidden,
                rssm_gru_layers: self.rssm_layers,
                rssm_latent_vars: self.rssm_latent_vars,
                rssm_classes: self.rssm_classes,
                rssm_head_hidden: self.rssm_head,
                transformer_d: self.transformer_d,
                transformer_heads: self.transformer_heads,
                transformer_layers: self.transformer_layers,
                transformer_context: self.transformer_context,
            },
            rwm: RwmTraining {
                max_log_std: self.rwm_max_log_std,
                feedback: if self.rwm_train_feedback == feedback_name(Feedback::Mean) {
                    Feedback::Mean
                } else {
                    Feedback::Sample
                },
                loss: if self.rwm_loss == loss_name(ObsLoss::SampledMse) {
                    ObsLoss::SampledMse
                } else {
                    ObsLoss::GaussianNll
                },
                clamp_std: (self.rwm_clamp_std > 0.0).then_some(self.rwm_clamp_std),
            },
            models_dir: self.models_dir.clone(),
            learner_checkpoint: self.learner_checkpoint.clone(),
            device: self.device,
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Runs one `rwm eval` command.
pub(crate) fn run(cmd: EvalCommand) -> anyhow::Result<()> {
    match cmd {
        EvalCommand::WorldModel(args) => world_model(*args),
        EvalCommand::Dataset(args) => {
            let data = rwm_protocol::log::read_dataset(&args.dataset)?;
            if data.transitions() == 0 {
                anyhow::bail!("no transitions in {:?}: expected MCAP files a recorder wrote", args.dataset);
            }
            println!("{}", super::dataset_summary::summarize(&data, None, args.window_steps));
            Ok(())
        }
    }
}

fn world_model(args: WorldModelArgs) -> anyhow::Result<()> {
    let cfg = args.config()?;
    tch::set_num_threads(args.threads.max(1));
    let started = Instant::now();
    let dataset = rwm_protocol::log::read_dataset(&args.dataset)?;
    anyhow::ensure!(dataset.transitions() > 0, "the dataset {:?} holds no transitions", args.dataset);
    eprintln!(
        "rwm eval world-model: {} transitions from {} file(s); models {}; {} seed(s); M {} N {} H {}",
        dataset.transitions(),
        dataset.files.len(),
        cfg.models.iter().map(|m| m.name()).collect::<Vec<_>>().join(", "),
        cfg.seeds,
        cfg.history,
        cfg.forecast,
        cfg.horizon
    );
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => {
            let t = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
            // The process id as well: two suites started in the same second get a folder each.
            PathBuf::from("runs").join(format!("eval-{t}-{}", std::process::id()))
        }
    };
    let mut last_print = Instant::now() - Duration::from_secs(60);
    let results = run_suite(&dataset, &cfg, &mut |p| print_progress(p, &mut last_print))?;
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let files = write_all(&results, &out, &command).with_context(|| format!("writing results to {}", out.display()))?;
    eprintln!();
    let md = std::fs::read_to_string(out.join("results.md")).unwrap_or_default();
    println!("{md}");
    println!("rwm eval world-model: done in {:.0} s; results in {}:", started.elapsed().as_secs_f64(), out.display());
    for f in files {
        println!("  {}", f.display());
    }
    Ok(())
}

/// One stderr line per job start, every 2 s and at each job's end: iteration, loss, ETA.
fn print_progress(p: &Progress<'_>, last_print: &mut Instant) {
    let finished = p.iteration == p.iterations;
    if !(p.iteration == 1 || finished || last_print.elapsed() >= Duration::from_secs(2)) {
        return;
    }
    *last_print = Instant::now();
    let eta = p.job_seconds / p.iteration.max(1) as f64 * (p.iterations - p.iteration) as f64;
    let mut err = std::io::stderr().lock();
    let _ = write!(
        err,
        "\r[{}/{}] {:<22} iteration {:>5}/{} loss {:>10.4}  {:>6.1} s, ETA {:>6.1} s  (suite {:.0} s)   ",
        p.job, p.jobs, p.label, p.iteration, p.iterations, p.loss, p.job_seconds, eta, p.suite_seconds
    );
    if finished {
        let _ = writeln!(err);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser as _;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: WorldModelArgs,
    }

    /// The flags' defaults are the suite's: `rwm eval world-model --dataset D` runs
    /// `EvalConfig::default()` and nothing else.
    #[test]
    fn flag_defaults_are_the_config_defaults() {
        let cli = Cli::try_parse_from(["eval", "--dataset", "d.mcap"]).unwrap();
        assert_eq!(cli.args.config().unwrap(), EvalConfig::default());
        let other =
            Cli::try_parse_from(["eval", "--dataset", "d", "--rwm-loss", "mse", "--rwm-train-feedback", "mean"]);
        let rwm = other.unwrap().args.config().unwrap().rwm;
        assert_eq!((rwm.loss, rwm.feedback), (ObsLoss::SampledMse, Feedback::Mean));
    }
}
