//! The MBPO runner: paper Algorithm 1 as one loop that owns the schedule, the timing and
//! the logging (rsl_rl's `OnPolicyRunner`), around the [`Mbpo`] core. Pure: no zenoh. The
//! learner process is a pump: it hands every message that arrives to
//! [`Runner::on_transitions`], [`Runner::on_rollout`] and [`Runner::on_context_request`],
//! tells it the live imaginers ([`Runner::set_live_imaginers`]), calls [`Runner::turn`]
//! with the clock, and publishes the [`Out`]s that come back.
//!
//! One turn of Algorithm 1 (steps 1, 3 and 4 arrive as messages between turns):
//! 1. *collect*: the actors run pi on the robot; their transitions go into D;
//! 2. *world model*: once D holds enough, p trains on windows of D (dual-autoregressive);
//!    p goes out every `publish_model_every` steps, the first pi after `warmup_model_steps`;
//! 3. *imagine*: imaginers take start histories from D and roll pi out inside p;
//! 4. their rollouts come back; stale and malformed ones are dropped and counted;
//! 5. *policy*: once one fresh rollout per live imaginer is in, PPO updates pi (p trains
//!    beside it on the second core) and the new pi goes out;
//!
//! then, on the clock: pi is evaluated in the true simulator (the best one is kept for
//! the final evaluation), a checkpoint is written, metrics are reported.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use rwm_nets::policy::ActorCritic;
use rwm_protocol::metrics::names;
use rwm_protocol::spec::spec_digest;
use rwm_protocol::{ContextRequest, Contexts, RobotSpec, Rollout, TransitionBatch, Weights, Wire};
use serde::{Deserialize, Serialize};

use crate::mbpo::{Mbpo, MbpoConfig, RolloutSummary, RolloutVerdict};
use crate::policy_eval::{evaluate_policy, EvalError, PolicyEvalConfig, PolicyEvaluation};
use crate::ppo::UpdateStats;
use crate::world_model_training::TrainStats;

/// The learner's settings (the `[learner]` section of the cluster configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Only ingest and count transitions, no training (default: false).
    pub ingest_only: bool,
    /// Seconds between checkpoints; one is also written on a clean stop (default: 60).
    pub checkpoint_every_s: f64,
    /// Seconds between metrics reports (default: 1).
    pub report_every_s: f64,
    /// libtorch threads for world-model training and PPO (default: 1). More help only on
    /// an idle machine: with the cores shared, libtorch's worker threads spin and training
    /// slows down (measured: 0.4 s per world-model step with 2 threads on 2 busy cores).
    pub threads: usize,
    /// At most this many world-model steps beside one PPO update (default: 64; an update
    /// takes about 10).
    pub max_model_steps_beside_ppo: usize,
    /// MBPO-PPO: replay, world model, PPO and their schedule.
    pub mbpo: MbpoConfig,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            ingest_only: false,
            checkpoint_every_s: 60.0,
            report_every_s: 1.0,
            threads: 1,
            max_model_steps_beside_ppo: 64,
            mbpo: MbpoConfig::default(),
        }
    }
}

/// Policy evaluation in the true simulator while a cluster learns (the `[evaluation]`
/// section; the learner runs it, the launcher stops on it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluationConfig {
    /// Seconds between evaluations (default: 3; 0: never). The best evaluated policy is
    /// kept for the final evaluation, which uses other starting states.
    pub every_s: f64,
    /// Most of the learner's time evaluations may take (default: 0.2): after an evaluation
    /// that took d seconds the next one waits at least d (1 - share) / share.
    pub max_share: f64,
    /// Episodes and seed of each evaluation (episodes 0: the task's own number).
    pub episodes: PolicyEvalConfig,
    /// An evaluation that reaches the task's success score is repeated on other starts and
    /// both are merged into one report, so that a success rests on more than one draw of
    /// starts (default: true).
    pub confirm: bool,
    /// `rwm launch` stops once `success_streak` evaluations in a row (of successive
    /// policies) reach the task's success score (default: true).
    pub stop_on_success: bool,
    /// See `stop_on_success` (default: 3: one lucky draw of starting states is not a
    /// success; with 2, a run that stopped on 0.97 and 0.94 scored 0.875 on the final
    /// evaluation's other starts).
    pub success_streak: usize,
    /// Seed of the launcher's final evaluation (default: 7_000_001, apart from the
    /// learner's evaluations).
    pub final_seed: u64,
}

impl Default for EvaluationConfig {
    fn default() -> Self {
        EvaluationConfig {
            every_s: 3.0,
            max_share: 0.2,
            episodes: PolicyEvalConfig::default(),
            confirm: true,
            stop_on_success: true,
            success_streak: 3,
            final_seed: 7_000_001,
        }
    }
}

/// Seed of the confirming evaluation (other starts than the first one's).
const CONFIRM_SEED: u64 = 2_000_003;

/// At most this many start histories in one context request.
pub const MAX_CONTEXTS: usize = 65_536;
/// At most this many floats in one context reply (256 MB).
pub const MAX_CONTEXT_FLOATS: usize = 64 << 20;

/// Judges a policy in the true simulator.
pub trait PolicyEvaluator: Send {
    /// Evaluates `policy` from the starts drawn with `seed`.
    fn evaluate(&mut self, policy: &ActorCritic, seed: u64) -> Result<PolicyEvaluation, EvalError>;
}

/// [`evaluate_policy`] on a robot and task by name.
#[derive(Debug, Clone)]
pub struct TrueSimulator {
    /// Built-in robot name or URDF path.
    pub robot: String,
    /// Task (`None`: the robot's own).
    pub task: Option<String>,
    /// Episodes per evaluation (0: the task's own).
    pub episodes: usize,
}

impl PolicyEvaluator for TrueSimulator {
    fn evaluate(&mut self, policy: &ActorCritic, seed: u64) -> Result<PolicyEvaluation, EvalError> {
        evaluate_policy(&self.robot, self.task.as_deref(), policy, &PolicyEvalConfig { episodes: self.episodes, seed })
    }
}

/// Something the process must send or tell.
#[derive(Debug)]
pub enum Out {
    /// Publish on `weights/world_model`.
    ModelWeights(Weights),
    /// Publish on `weights/policy`.
    PolicyWeights(Weights),
    /// Publish on `metrics/learner/<id>` at this step (the policy version).
    Metrics(u64, Vec<(String, f64)>),
    /// An actor's transitions are refused for the first time: its spec differs from the
    /// cluster's (the shell asks the actor's spec to say how).
    Refused(String),
    /// A checkpoint was written here.
    Checkpoint(PathBuf),
    /// The policy just evaluated is the best so far; kept here.
    BestPolicy(PathBuf),
    /// An evaluation finished (policy version, what it found).
    Evaluated(u64, Box<PolicyEvaluation>),
}

/// Seconds the loop spent on each kind of work since the last report.
#[derive(Debug, Default)]
struct Busy {
    ppo: f64,
    world_model: f64,
    contexts: f64,
    eval: f64,
}

/// What arrived and what was refused.
#[derive(Debug, Default)]
struct Intake {
    ingested: u64,
    /// Transitions since the last report.
    window: u64,
    bad: u64,
    last_bad_log: Option<f64>,
    refused: BTreeMap<String, u64>,
    /// When each actor was last heard from.
    heard: BTreeMap<String, f64>,
}

/// The last results, for the metrics.
#[derive(Debug, Default)]
struct Latest {
    model: Option<TrainStats>,
    update: Option<(UpdateStats, RolloutSummary)>,
    eval: Option<(u64, PolicyEvaluation)>,
    best_score: Option<f64>,
}

/// The clock's schedule, in the caller's seconds.
#[derive(Debug, Default)]
struct Schedule {
    next_checkpoint: f64,
    next_eval: f64,
    next_report: f64,
    last_report: f64,
}

/// MBPO-PPO with its schedule: what arrives goes in, what must go out comes back.
pub struct Runner {
    mbpo: Mbpo,
    cfg: LearnerConfig,
    eval: EvaluationConfig,
    spec: RobotSpec,
    digest: String,
    evaluator: Box<dyn PolicyEvaluator>,
    checkpoint_dir: PathBuf,
    resumed_from: Option<PathBuf>,
    live_imaginers: usize,
    model_steps_beside_ppo: u64,
    intake: Intake,
    latest: Latest,
    schedule: Schedule,
    busy: Busy,
    started: Instant,
}

impl Runner {
    /// A runner for the cluster's `spec`: resumed from the newest checkpoint in
    /// `checkpoint_dir` when there is one (its settings, versions and networks), else new
    /// with `cfg`. The first [`Runner::turn`] republishes what a resumed runner has.
    pub fn new(
        cfg: LearnerConfig,
        eval: EvaluationConfig,
        spec: &RobotSpec,
        evaluator: Box<dyn PolicyEvaluator>,
        checkpoint_dir: &Path,
    ) -> anyhow::Result<Runner> {
        let (mbpo, resumed_from) = match Mbpo::latest_checkpoint(checkpoint_dir) {
            Some(path) => (Mbpo::load_checkpoint(&path, spec)?, Some(path)),
            None => (Mbpo::new(cfg.mbpo.clone(), spec)?, None),
        };
        Ok(Runner {
            mbpo,
            cfg,
            eval,
            spec: spec.clone(),
            digest: spec_digest(spec),
            evaluator,
            checkpoint_dir: checkpoint_dir.to_owned(),
            resumed_from,
            live_imaginers: 0,
            model_steps_beside_ppo: 0,
            intake: Intake::default(),
            latest: Latest::default(),
            schedule: Schedule::default(),
            busy: Busy::default(),
            started: Instant::now(),
        })
    }

    /// The checkpoint this runner resumed from, if any.
    pub fn resumed_from(&self) -> Option<&Path> {
        self.resumed_from.as_deref()
    }

    /// The MBPO core (versions, replay, policy).
    pub fn mbpo(&self) -> &Mbpo {
        &self.mbpo
    }

    /// Messages dropped as malformed, hostile or not fitting the cluster.
    pub fn bad_messages(&self) -> u64 {
        self.intake.bad
    }

    /// Real transitions taken into D.
    pub fn ingested(&self) -> u64 {
        self.intake.ingested
    }

    /// The weights to publish right away: a resumed runner's current versions, so that late
    /// joiners get the same versions as before the restart.
    pub fn republish(&self) -> anyhow::Result<Vec<Out>> {
        let c = self.mbpo.counters();
        let mut out = Vec::new();
        if c.model_version > 0 {
            out.push(Out::ModelWeights(self.mbpo.model_weights()?));
        }
        if c.policy_version > 0 {
            out.push(Out::PolicyWeights(self.mbpo.policy_weights()?));
        }
        Ok(out)
    }

    fn count_bad(&mut self, key: &str, why: &dyn std::fmt::Display, now: f64) {
        self.intake.bad += 1;
        if self.intake.last_bad_log.is_none_or(|t| now - t >= 1.0) {
            tracing::warn!(key, "dropped a message ({} so far): {why}", self.intake.bad);
            self.intake.last_bad_log = Some(now);
        }
    }

    /// Step 1: a transition batch that arrived on `key`. Batches that do not decode, do not
    /// fit the cluster's spec or hold non-finite values are counted and dropped.
    pub fn on_transitions(&mut self, key: &str, bytes: &[u8], now: f64) -> Vec<Out> {
        let batch = match TransitionBatch::from_bytes(bytes) {
            Ok(b) => b,
            Err(e) => {
                self.count_bad(key, &e, now);
                return Vec::new();
            }
        };
        if batch.spec_digest != self.digest {
            let n = self.intake.refused.entry(batch.actor_id.clone()).or_default();
            *n += 1;
            return if *n == 1 { vec![Out::Refused(batch.actor_id)] } else { Vec::new() };
        }
        if let Err(e) = batch.check_against(&self.spec) {
            self.count_bad(key, &e, now);
            return Vec::new();
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if ![&batch.obs, &batch.action, &batch.next_obs, &batch.reward, &batch.next_privileged, &batch.command]
            .iter()
            .all(|v| finite(v))
        {
            self.count_bad(key, &"a transition batch with NaN or infinite values", now);
            return Vec::new();
        }
        if self.cfg.ingest_only {
            self.intake.ingested += batch.count as u64;
            self.intake.window += batch.count as u64;
            self.intake.heard.insert(batch.actor_id.clone(), now);
            return Vec::new();
        }
        match self.mbpo.add_transitions(&batch) {
            Ok(n) => {
                self.intake.ingested += n as u64;
                self.intake.window += n as u64;
                self.intake.heard.insert(batch.actor_id.clone(), now);
            }
            Err(e) => self.count_bad(key, &e, now),
        }
        Vec::new()
    }

    /// Step 4: a rollout that arrived on `key`; stale ones are counted by the core,
    /// malformed ones here.
    pub fn on_rollout(&mut self, key: &str, bytes: &[u8], now: f64) -> RolloutVerdict {
        match Rollout::from_bytes(bytes) {
            Ok(r) => {
                let verdict = self.mbpo.add_rollout(r);
                if verdict == RolloutVerdict::Invalid {
                    self.count_bad(key, &"a rollout whose columns do not fit the policy", now);
                }
                verdict
            }
            Err(e) => {
                self.count_bad(key, &e, now);
                RolloutVerdict::Invalid
            }
        }
    }

    /// Step 3: the reply to a `replay/contexts` request (its payload, if it had one).
    /// History 0 asks for the learner's own M; another M is refused, naming the setting.
    pub fn on_context_request(&mut self, payload: Option<&[u8]>) -> Result<Contexts, String> {
        let t = Instant::now();
        let reply = self.contexts(payload);
        self.busy.contexts += t.elapsed().as_secs_f64();
        reply
    }

    fn contexts(&mut self, payload: Option<&[u8]>) -> Result<Contexts, String> {
        let payload = payload.ok_or("a context request needs a ContextRequest payload")?;
        let req = ContextRequest::from_bytes(payload).map_err(|e| format!("bad context request: {e}"))?;
        let m = self.mbpo.config().world_model.history;
        let history = match req.history as usize {
            0 => m,
            h if h == m => h,
            h => {
                return Err(format!(
                "history {h} was asked for, but the world model trains on M = {m} (learner.mbpo.world_model.history): \
                     ask for 0 (the learner's M) or {m}"
            ))
            }
        };
        let count = req.count as usize;
        let width = self.spec.obs_dim() + self.spec.act_dim() + self.spec.priv_dim();
        if count == 0
            || count > MAX_CONTEXTS
            || count.saturating_mul(history).saturating_mul(width) > MAX_CONTEXT_FLOATS
        {
            return Err(format!(
                "{count} start histories of {history} steps were asked for: between 1 and {MAX_CONTEXTS}, and at most \
                 {MAX_CONTEXT_FLOATS} floats in all"
            ));
        }
        self.mbpo.contexts(count, history).map_err(|e| e.to_string())
    }

    /// The number of imaginers alive now: an update waits for one fresh rollout from each.
    pub fn set_live_imaginers(&mut self, count: usize) {
        self.live_imaginers = count;
        self.mbpo.set_live_imaginers(count);
    }

    /// One turn of Algorithm 1 at time `now` (seconds on the caller's clock): at most one
    /// PPO update (with world-model steps beside it) and one world-model step, then what is
    /// due on the clock. Returns what must go out and whether any training happened (an
    /// idle pump may sleep).
    pub fn turn(&mut self, now: f64) -> anyhow::Result<(Vec<Out>, bool)> {
        let mut out = Vec::new();
        let mut trained = false;
        if !self.cfg.ingest_only {
            // Step 5: PPO on the fresh rollouts, the world model training beside it.
            if self.mbpo.update_due() {
                let t = Instant::now();
                let (update, model_steps) =
                    self.mbpo.update_policy_beside_model_training(self.cfg.max_model_steps_beside_ppo)?;
                if let Some(update) = update {
                    self.latest.update = Some(update);
                    out.push(Out::PolicyWeights(self.mbpo.publish_policy()?));
                }
                self.model_steps_beside_ppo += model_steps.len() as u64;
                if let Some(last) = model_steps.into_iter().last() {
                    self.latest.model = Some(last);
                    trained = true;
                }
                self.busy.ppo += t.elapsed().as_secs_f64();
            }
            // Step 2: one step of the world model on windows of D.
            let t = Instant::now();
            if let Some(stats) = self.mbpo.train_world_model()? {
                self.latest.model = Some(stats);
                trained = true;
            }
            self.busy.world_model += t.elapsed().as_secs_f64();
            if self.mbpo.model_due() {
                out.push(Out::ModelWeights(self.mbpo.publish_model()?));
            }
            if self.mbpo.policy_due() {
                tracing::info!("world model warmed up; first policy published");
                out.push(Out::PolicyWeights(self.mbpo.publish_policy()?));
            }
            // On the clock: the policy in the true simulator; a checkpoint.
            if self.eval.every_s > 0.0 && self.mbpo.counters().policy_version > 0 && now >= self.schedule.next_eval {
                self.evaluate(now, &mut out)?;
            }
            if self.mbpo.counters().policy_version > 0 && now >= self.schedule.next_checkpoint {
                if self.schedule.next_checkpoint > 0.0 {
                    out.push(Out::Checkpoint(self.save_checkpoint()?));
                }
                self.schedule.next_checkpoint = now + self.cfg.checkpoint_every_s;
            }
        }
        if now >= self.schedule.next_report {
            out.push(self.metrics(now));
            self.schedule.next_report = now + self.cfg.report_every_s;
        }
        Ok((out, trained))
    }

    /// Evaluates the current policy (confirmed on other starts when it reaches the
    /// success score) and keeps it when it is the best so far.
    fn evaluate(&mut self, now: f64, out: &mut Vec<Out>) -> anyhow::Result<()> {
        let t = Instant::now();
        let version = self.mbpo.counters().policy_version;
        let policy = self.mbpo.ppo().policy();
        let evaluated = self.evaluator.evaluate(policy, self.eval.episodes.seed).and_then(|first| {
            if !(self.eval.confirm && first.solved()) {
                return Ok(first);
            }
            let second = self.evaluator.evaluate(policy, CONFIRM_SEED)?;
            tracing::info!(
                first = first.score,
                second = second.score,
                "the evaluation reached the success score; repeated on other starts"
            );
            Ok(first.merged(&second))
        });
        let took = t.elapsed().as_secs_f64();
        self.busy.eval += took;
        let share = self.eval.max_share.clamp(1e-3, 1.0);
        self.schedule.next_eval = now + took + self.eval.every_s.max(took * (1.0 - share) / share);
        let evaluation = match evaluated {
            Ok(e) => e,
            // An evaluation that cannot run is not worth stopping training for.
            Err(e) => {
                tracing::warn!("evaluation failed: {e}");
                return Ok(());
            }
        };
        if self.latest.best_score.is_none_or(|b| evaluation.score > b) {
            self.latest.best_score = Some(evaluation.score);
            let dir = self.checkpoint_dir.join("best_policy");
            self.mbpo.ppo().save(&dir).with_context(|| format!("keeping the best policy in {}", dir.display()))?;
            let note = serde_json::json!({
                "policy_version": version, "evaluation": &evaluation,
                "real_transitions": self.intake.ingested, "wall_s": self.started.elapsed().as_secs_f64(),
            });
            std::fs::write(dir.join("selection.json"), note.to_string())
                .with_context(|| format!("writing {}", dir.join("selection.json").display()))?;
            out.push(Out::BestPolicy(dir));
        }
        out.push(Out::Evaluated(version, Box::new(evaluation.clone())));
        self.latest.eval = Some((version, evaluation));
        Ok(())
    }

    /// Writes a checkpoint of the core.
    pub fn save_checkpoint(&self) -> anyhow::Result<PathBuf> {
        self.mbpo.save_checkpoint(&self.checkpoint_dir)
    }

    /// A clean stop: the last checkpoint (when a policy exists and training ran) and a
    /// summary for the log.
    pub fn finish(&self) -> anyhow::Result<serde_json::Value> {
        let c = self.mbpo.counters();
        let checkpoint = match !self.cfg.ingest_only && c.policy_version > 0 {
            true => Some(self.save_checkpoint()?.display().to_string()),
            false => None,
        };
        Ok(serde_json::json!({
            "transitions": self.intake.ingested, "bad_messages": self.intake.bad, "refused": self.intake.refused,
            "policy_version": c.policy_version, "model_version": c.model_version, "stale_rollouts": c.stale_rollouts,
            "imagined_transitions": c.imagined_transitions, "checkpoint": checkpoint,
            "last_eval_score": self.latest.eval.as_ref().map(|(_, e)| e.score),
            "best_eval_score": self.latest.best_score,
        }))
    }

    /// The metrics report at `now`.
    fn metrics(&mut self, now: f64) -> Out {
        let span = (now - self.schedule.last_report).max(1e-3);
        self.schedule.last_report = now;
        let rate = std::mem::take(&mut self.intake.window) as f64 / span;
        let active = self.intake.heard.values().filter(|&&t| now - t < 5.0).count();
        let c = self.mbpo.counters().clone();
        let b = std::mem::take(&mut self.busy);
        let mut v: Vec<(String, f64)> = [
            (names::STEPS_PER_SECOND, rate),
            (names::INGESTED, self.intake.ingested as f64),
            (names::ACTORS, active as f64),
            (names::BAD_MESSAGES, self.intake.bad as f64),
            (names::REFUSED, self.intake.refused.values().sum::<u64>() as f64),
            (names::REPLAY_TRANSITIONS, self.mbpo.replay().transitions() as f64),
            (names::LEARNER_POLICY_VERSION, c.policy_version as f64),
            (names::LEARNER_MODEL_VERSION, c.model_version as f64),
            (names::MODEL_STEPS, self.mbpo.model_steps() as f64),
            (names::MODEL_STEPS_BESIDE_PPO, self.model_steps_beside_ppo as f64),
            (names::STALE_ROLLOUTS, c.stale_rollouts as f64),
            (names::IMAGINED_TRANSITIONS, c.imagined_transitions as f64),
            (names::LIVE_IMAGINERS, self.live_imaginers as f64),
            (names::WALL_S, self.started.elapsed().as_secs_f64()),
            // Where the loop's time went, as shares of the wall time since the last report
            // (world-model steps beside a PPO update count as PPO time).
            (names::TIME_SHARE_PPO, b.ppo / span),
            (names::TIME_SHARE_WORLD_MODEL, b.world_model / span),
            (names::TIME_SHARE_CONTEXTS, b.contexts / span),
            (names::TIME_SHARE_EVAL, b.eval / span),
        ]
        .into_iter()
        .map(|(k, x)| (k.to_owned(), x))
        .collect();
        let mut put = |k: &str, x: f64| v.push((k.to_owned(), x));
        if let Some(w) = &self.latest.model {
            put(names::LOSS_WORLD_MODEL, w.loss);
            put(names::WM_RELATIVE_ERROR, w.relative_error);
            put(names::WM_COVERAGE_1SIGMA, w.coverage_1sigma);
            put(names::WM_COVERAGE_2SIGMA, w.coverage_2sigma);
        }
        if let Some((u, r)) = &self.latest.update {
            put(names::LOSS_POLICY, u.policy_loss);
            put(names::LOSS_VALUE, u.value_loss);
            put(names::ENTROPY, u.entropy);
            put(names::APPROX_KL, u.approx_kl);
            put(names::CLIP_FRACTION, u.clip_fraction);
            put(names::EXPLAINED_VARIANCE, u.explained_variance);
            put(names::LEARNING_RATE, u.learning_rate);
            put(names::ACTION_STD, u.action_std);
            put(names::IMAGINED_REWARD_PER_STEP, r.mean_reward);
        }
        if let Some((version, e)) = &self.latest.eval {
            put(names::EVAL_SCORE, e.score);
            put(names::EVAL_SUCCESS_SCORE, e.success_score);
            put(names::EVAL_POLICY_VERSION, *version as f64);
            put(names::EVAL_FALLS, e.falls as f64);
            put(names::REAL_RETURN, e.mean_return);
            for m in &e.measures {
                v.push((names::eval_measure(&m.name), m.mean));
            }
        }
        Out::Metrics(c.policy_version, v)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
