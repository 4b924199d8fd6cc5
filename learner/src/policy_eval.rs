//! Task-generic policy evaluation in the *true* simulator: every task states its own
//! evaluation episode and measures ([`rwm_actors::Task::evaluation`]); this runs the
//! deterministic policy mu(o) through them. The learner, the launcher's final evaluation,
//! `rwm bench compare` and `rwm train-model-free` all judge policies here.
//!
//! Per episode the score is the mean of the task's first measure over the judged window
//! (the last `judged_seconds`), a step after an early termination counting 0; the score of
//! an evaluation is the mean over episodes. The other measures are means over the judged
//! steps the episodes were still running. Falls are episodes that terminated early.
use rwm_actors::{
    robot_with_binding, robot_with_engine, ActorError, Engine, Robot, RobotBinding, RobotError, StepBatch, VecEnv,
};
use rwm_nets::policy::ActorCritic;
use serde::{Deserialize, Serialize};
use tch::Tensor;

/// Errors of an evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The robot or task could not be built.
    #[error(transparent)]
    Actor(#[from] ActorError),
    /// A simulator step failed.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// The task's evaluation episode cannot run.
    #[error("evaluation of task {task}: {why}")]
    Spec {
        /// The task.
        task: String,
        /// What is wrong.
        why: String,
    },
}

/// Settings of [`evaluate_policy`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyEvalConfig {
    /// Episodes (default: 0, the task's own number).
    pub episodes: usize,
    /// Seed of the evaluation simulator (default: 1_000_003, apart from training seeds).
    pub seed: u64,
}

impl Default for PolicyEvalConfig {
    fn default() -> Self {
        Self { episodes: 0, seed: 1_000_003 }
    }
}

/// The mean of one measure over an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct MeasureMean {
    /// Measure name (`eval/<name>` in metrics).
    pub(crate) name: String,
    /// Unit.
    pub(crate) unit: String,
    /// Mean over the judged steps (the score: over episodes, terminated steps as 0).
    pub(crate) mean: f64,
}

/// How a watched evaluation departs from the task's own (for `rwm play`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WatchOptions {
    /// One command for every episode instead of the task's random ones.
    pub command: Option<Vec<f32>>,
    /// Episodes of this length (s) instead of the task's evaluation episode (at most the
    /// task's episode); the judged window is the task's, or the whole episode if shorter.
    pub seconds: Option<f64>,
    /// The physics engine the episodes run on (default: rapier, the one rwm trains in).
    pub engine: Engine,
    /// The robot shifted so (default: nominal), e.g. the stand-in for a real robot.
    pub shift: rwm_actors::RobotShift,
}

/// What an evaluation found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyEvaluation {
    /// Task evaluated.
    pub task: String,
    /// The score (the task's first measure; higher is better, at most 1).
    pub score: f64,
    /// Name of the score's measure, e.g. `upright_fraction` or `tracking`.
    pub(crate) score_name: String,
    /// The task's success score.
    pub(crate) success_score: f64,
    /// Every measure, the score first.
    pub(crate) measures: Vec<MeasureMean>,
    /// Per-episode scores. Shape: `[episodes]`.
    pub(crate) episode_scores: Vec<f64>,
    /// Mean undiscounted return of the episodes.
    pub mean_return: f64,
    /// Mean reward per step over the steps the episodes ran (comparable with the
    /// imagined reward per step of the same policy, paper Fig. 5).
    #[serde(default)]
    pub reward_per_step: f64,
    /// Episodes that terminated early (falls, spin-outs).
    pub falls: usize,
    /// Episode length (s).
    pub seconds: f64,
    /// Judged final window of each episode (s).
    pub(crate) judged_seconds: f64,
}

impl PolicyEvaluation {
    /// Episodes evaluated.
    pub fn episodes(&self) -> usize {
        self.episode_scores.len()
    }

    /// Whether the score reaches the task's success score.
    pub fn solved(&self) -> bool {
        self.score >= self.success_score
    }

    /// Both evaluations as one over all their episodes (means weighted by episodes).
    pub(crate) fn merged(mut self, other: &PolicyEvaluation) -> PolicyEvaluation {
        let (a, b) = (self.episodes() as f64, other.episodes() as f64);
        let mix = |x: f64, y: f64| (x * a + y * b) / (a + b).max(1.0);
        self.score = mix(self.score, other.score);
        self.mean_return = mix(self.mean_return, other.mean_return);
        self.reward_per_step = mix(self.reward_per_step, other.reward_per_step);
        for (m, o) in self.measures.iter_mut().zip(&other.measures) {
            m.mean = mix(m.mean, o.mean);
        }
        self.episode_scores.extend(&other.episode_scores);
        self.falls += other.falls;
        self
    }

    /// One line for people: `tracking 0.412 (lin_vel_error 0.61 m/s, ...), falls 2 of 16`.
    pub fn describe(&self) -> String {
        let rest: Vec<String> = self
            .measures
            .iter()
            .skip(1)
            .map(|m| match m.unit.as_str() {
                "1" => format!("{} {:.3}", m.name, m.mean),
                unit => format!("{} {:.3} {unit}", m.name, m.mean),
            })
            .collect();
        format!(
            "{} {:.3} (success from {}){}{}, falls {} of {}, mean return {:.2}",
            self.score_name,
            self.score,
            self.success_score,
            if rest.is_empty() { "" } else { ", " },
            rest.join(", "),
            self.falls,
            self.episodes(),
            self.mean_return
        )
    }
}

/// Runs the deterministic policy mu(o) on `robot` (built-in name or URDF path) and `task`
/// (`None`: the robot's own, or the binding's) through the task's evaluation episode;
/// `binding` maps the task's roles onto the robot's names (see [`rwm_actors::RobotBinding`]).
pub fn evaluate_policy(
    robot: &str,
    task: Option<&str>,
    binding: Option<&RobotBinding>,
    policy: &ActorCritic,
    cfg: &PolicyEvalConfig,
) -> Result<PolicyEvaluation, EvalError> {
    evaluate_policy_watched(robot, task, binding, policy, cfg, &WatchOptions::default(), &mut |_, _| {})
}

/// [`evaluate_policy`] changed by `options`, handing the simulator after every step, and
/// that step's rows (all episodes, the ended ones too), to `on_step`: what `rwm play`
/// records and draws.
pub fn evaluate_policy_watched(
    robot: &str,
    task: Option<&str>,
    binding: Option<&RobotBinding>,
    policy: &ActorCritic,
    cfg: &PolicyEvalConfig,
    options: &WatchOptions,
    on_step: &mut dyn FnMut(&VecEnv, &StepBatch),
) -> Result<PolicyEvaluation, EvalError> {
    // The task's own evaluation; a robot's default task is known once the robot is built.
    let mut spec = match task {
        Some(name) => rwm_actors::task_by_name(name)?.evaluation(),
        None => robot_with_binding(robot, None, binding, 1, cfg.seed)?.task().evaluation(),
    };
    let episodes = if cfg.episodes == 0 { spec.episodes } else { cfg.episodes }.max(1);
    let mut env = robot_with_engine(robot, task, binding, episodes, cfg.seed, &options.engine)?;
    let info = env.info().clone();
    let bad = |why: String| EvalError::Spec { task: info.task.clone(), why };
    if !options.shift.is_nominal() {
        env.set_shift(options.shift).map_err(|e| bad(e.to_string()))?;
    }
    if let Some(seconds) = options.seconds {
        if !(seconds.is_finite() && seconds > 0.0) {
            return Err(bad(format!("an episode of {seconds} s: give a positive length")));
        }
        spec.seconds = seconds;
        spec.judged_seconds = spec.judged_seconds.min(seconds);
    }
    if options.command.is_some() {
        env.set_fixed_command(options.command.clone()).map_err(|e| bad(e.to_string()))?;
    }
    let steps = (spec.seconds / info.dt).round() as usize;
    if steps == 0 || steps > info.episode_steps {
        return Err(bad(format!(
            "an episode of {} s is {steps} steps; it must be between 1 and the task's episode of {} steps",
            spec.seconds, info.episode_steps
        )));
    }
    if spec.measures.is_empty() {
        return Err(bad("the task names no measures".into()));
    }
    let judged = ((spec.judged_seconds / info.dt).round() as usize).clamp(1, steps);
    let (e, o) = (episodes, info.layouts.policy_observation.dim);
    let (obs_dim, priv_dim, cmd_dim) =
        (info.layouts.observation.dim, info.layouts.privileged.dim, info.layouts.command.dim);
    let n = spec.measures.len();

    let mut score_sum = vec![0.0f64; e];
    let mut measure_sum = vec![0.0f64; n];
    let mut measured_steps = 0usize;
    let mut returns = vec![0.0f64; e];
    let mut running = vec![true; e];
    let mut falls = 0;
    let mut steps_run = 0usize;
    let mut values = vec![0.0f32; n];
    let mut rows = StepBatch::new(&info.layouts);
    let task = env.task().name().to_owned();
    for t in 0..steps {
        let obs = Tensor::from_slice(env.policy_observations()).view([e as i64, o as i64]).to(policy.device());
        let actions: Vec<f32> = Vec::try_from(tch::no_grad(|| policy.act_deterministic(&obs)).reshape([-1]))?;
        rows.clear();
        env.step(&actions, &mut rows)?;
        on_step(&env, &rows);
        for i in 0..e {
            if !running[i] {
                continue;
            }
            returns[i] += f64::from(rows.reward[i]);
            steps_run += 1;
            // Row t holds o_{t+1}, at time (t + 1) dt: the judged window is t >= steps - judged.
            if t >= steps - judged {
                env.task().measure(
                    &rows.next_obs[i * obs_dim..(i + 1) * obs_dim],
                    &rows.next_privileged[i * priv_dim..(i + 1) * priv_dim],
                    &rows.command[i * cmd_dim..(i + 1) * cmd_dim],
                    &mut values,
                );
                score_sum[i] += f64::from(values[0]);
                for (s, &v) in measure_sum.iter_mut().zip(&values) {
                    *s += f64::from(v);
                }
                measured_steps += 1;
            }
            if rows.terminated[i] {
                falls += 1;
                running[i] = false;
            } else if rows.truncated[i] {
                running[i] = false;
            }
        }
    }
    let episode_scores: Vec<f64> = score_sum.iter().map(|s| s / judged as f64).collect();
    let score = episode_scores.iter().sum::<f64>() / e as f64;
    let measures = spec
        .measures
        .iter()
        .zip(&measure_sum)
        .enumerate()
        .map(|(k, (m, sum))| MeasureMean {
            name: m.name.to_owned(),
            unit: m.unit.to_owned(),
            mean: if k == 0 { score } else { sum / measured_steps.max(1) as f64 },
        })
        .collect();
    Ok(PolicyEvaluation {
        task,
        score,
        score_name: spec.score().name.to_owned(),
        success_score: spec.success_score,
        measures,
        episode_scores,
        mean_return: returns.iter().sum::<f64>() / e as f64,
        reward_per_step: returns.iter().sum::<f64>() / steps_run.max(1) as f64,
        falls,
        seconds: spec.seconds,
        judged_seconds: spec.judged_seconds,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rwm_nets::policy::PolicyConfig;

    fn untrained(robot: &str) -> (tch::nn::VarStore, ActorCritic) {
        tch::manual_seed(0);
        let env = rwm_actors::robot_by_name(robot, None, 1, 0).unwrap();
        let l = &env.info().layouts;
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let policy = ActorCritic::new(&vs.root(), &PolicyConfig::new(l.policy_observation.dim, l.action.dim));
        (vs, policy)
    }

    #[test]
    fn an_untrained_policy_does_not_swing_up() {
        tch::set_num_threads(1);
        let (_vs, policy) = untrained("pendulum");
        let r = evaluate_policy("pendulum", None, None, &policy, &PolicyEvalConfig { episodes: 4, seed: 1 }).unwrap();
        assert_eq!((r.episodes(), r.score_name.as_str()), (4, "upright_fraction"));
        assert!(r.score < 0.1 && !r.solved(), "{r:?}");
        let twice = r.clone().merged(&r);
        assert_eq!(twice.episodes(), 8);
        assert!((twice.score - r.score).abs() < 1e-12);
    }

    /// Every built-in task evaluates (no "evaluation failed" for legged robots or the arm),
    /// with its own measures, finite and within their ranges.
    #[test]
    fn every_builtin_task_evaluates_with_its_own_measures() {
        tch::set_num_threads(1);
        for (robot, score) in [
            ("cartpole", "upright_fraction"),
            ("anymal", "tracking"),
            ("g1", "tracking"),
            ("arm7", "position_tracking"),
        ] {
            let (_vs, policy) = untrained(robot);
            let r = evaluate_policy(robot, None, None, &policy, &PolicyEvalConfig { episodes: 2, seed: 3 }).unwrap();
            assert_eq!(r.score_name, score, "{robot}");
            assert!(r.score.is_finite() && (0.0..=1.0).contains(&r.score), "{robot}: {r:?}");
            assert!(r.measures.iter().all(|m| m.mean.is_finite()), "{robot}: {r:?}");
            assert!(r.describe().starts_with(score), "{}", r.describe());
        }
    }
}
