//! `rwm`: the one binary; each subcommand is one process role (see `roles`).
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod actor_policy;
mod config;
mod foxglove;
mod inbox;
mod onnx;
mod report;
mod robot_side;
mod roles;
mod run_metrics;
mod shell;
mod tensorboard;

/// rwm: learn a neural simulator of a robot from its own data and train policies
/// inside it (Robotic World Model + MBPO-PPO), as a cluster of processes over zenoh.
#[derive(Parser, Debug)]
#[command(name = "rwm", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Start a local cluster (recorder, learner, actors) and supervise it until Ctrl-C.
    Launch(roles::launch::LaunchArgs),
    /// Attach one robot actor to a running cluster.
    Actor(roles::actor::ActorArgs),
    /// Run the learner role alone.
    Learner(roles::learner::LearnerArgs),
    /// Run one imagination worker (rolls the policy out inside the world model).
    Imaginer(roles::imaginer::ImaginerArgs),
    /// Write every transition of every actor to MCAP files.
    Record(roles::recorder::RecordArgs),
    /// Live view of every process's metrics (or JSON lines with --json).
    Metrics(roles::metrics_view::MetricsArgs),
    /// Collect a dataset with the task's data-collection policy: recorder + actor over zenoh.
    Collect(roles::collect::CollectArgs),
    /// Train the world model on recorded MCAP files; writes a checkpoint `rwm launch
    /// --pretrained` starts the learner from.
    Pretrain(roles::pretrain::PretrainArgs),
    /// A policy from recordings alone (RWM-U's offline workflow): the world model with its
    /// ensemble on the recordings, then MOPO-PPO inside it; the simulator only judges the
    /// result, on the nominal and on a shifted robot.
    TrainOffline(roles::train_offline::TrainOfflineArgs),
    /// Model-free PPO on the simulator (any built-in robot or URDF + task); prints progress
    /// and a JSON summary.
    TrainModelFree(roles::model_free::ModelFreeArgs),
    /// Run a saved policy in the true simulator: the task's evaluation as JSON, on episodes
    /// from a chosen seed; --record writes the episodes to MCAP.
    Play(roles::play::PlayArgs),
    /// Write a trained policy as a folder a robot's computer runs without rwm (numpy, or a
    /// port of the documented forward pass), with a self-test of rwm's own actions.
    Export(roles::export::ExportArgs),
    /// Run an exported policy against a robot at its control rate behind a watchdog (a
    /// stale observation, a missed deadline, a non-finite action or a lost link holds the
    /// default pose); prints faults, held steps and the step latency (p50, p99) as JSON.
    RunPolicy(roles::run_policy::RunPolicyArgs),
    /// Stand a legged robot (a built-in one, or a published URDF with its binding file) at
    /// zero action and report falls, foot contacts and speed: the check before it runs a task.
    CheckRobot(roles::check_robot::CheckRobotArgs),
    /// Benchmarks that print rates.
    #[command(subcommand)]
    Bench(roles::bench::BenchCommand),
    /// Evaluations on recorded data (world models against baselines).
    #[command(subcommand)]
    Eval(roles::eval::EvalCommand),
    /// The cluster's TLS certificate authority and each process's certificate.
    #[command(subcommand)]
    Credentials(roles::credentials::CredentialsCommand),
    /// SVG plots of a cluster run (paper Fig. 5, evaluation, transitions, PPO losses) and
    /// an index.html linking them, written into its run folder.
    Report(roles::report::ReportArgs),
}

fn main() -> ExitCode {
    shell::init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Launch(a) => roles::launch::run(a),
        Command::Actor(a) => roles::actor::run(a),
        Command::Learner(a) => roles::learner::run(a),
        Command::Imaginer(a) => roles::imaginer::run(a),
        Command::Record(a) => roles::recorder::run(a),
        Command::Metrics(a) => roles::metrics_view::run(a),
        Command::Bench(c) => roles::bench::run(c),
        Command::Collect(a) => roles::collect::run(a),
        Command::Eval(c) => roles::eval::run(c),
        Command::TrainModelFree(a) => roles::model_free::run(a),
        Command::Play(a) => roles::play::run(a),
        Command::Pretrain(a) => roles::pretrain::run(a),
        Command::TrainOffline(a) => roles::train_offline::run(a),
        Command::Export(a) => roles::export::run(a),
        Command::RunPolicy(a) => roles::run_policy::run(a),
        Command::CheckRobot(a) => roles::check_robot::run(a),
        Command::Credentials(c) => roles::credentials::run(c),
        Command::Report(a) => roles::report::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rwm: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
