//! MBPO-PPO, paper Algorithm 1 (Tables S9, S11), in one file: the [`Runner`] owns the
//! loop, the schedule, the timing and the logging (rsl_rl's `OnPolicyRunner`); below it,
//! the [`Mbpo`] core holds D, p, pi and their versions and makes each step of the
//! algorithm. Pure: no zenoh. The
//! learner process is a pump: it hands every message that arrives to
//! [`Runner::on_transitions`], [`Runner::on_rollout`] and [`Runner::on_context_request`],
//! tells it the live imaginers ([`Runner::set_live_imaginers`]), calls [`Runner::turn`]
//! with the clock, and publishes the [`Out`]s that come back.
//!
//! One turn of Algorithm 1 (steps 1, 3 and 4 arrive as messages between turns):
//! 1. *collect*: the actors run pi on the robot; their transitions go into D, each actor
//!    under its own key's id and with its own share of D (`runner/actors.rs`);
//! 2. *world model*: once D holds enough, p trains on windows of D (dual-autoregressive);
//!    p goes out every `publish_model_every` steps, the first pi after `warmup_model_steps`;
//! 3. *imagine*: imaginers take start histories from D (requests bounded in size and per
//!    turn) and roll pi out inside p;
//! 4. their rollouts come back; stale, malformed and untrusted ones (`runner/trust.rs`)
//!    are dropped and counted;
//! 5. *policy*: once one fresh rollout from each of as many imaginers as are live is in,
//!    PPO updates pi (p trains beside it on the second core) and the new pi goes out; an
//!    update that diverges is skipped and pi restored;
//!
//! then, on the clock: pi is evaluated in the true simulator (the best one is kept for
//! the final evaluation), a checkpoint is written, metrics are reported.
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use rwm_nets::device::DeviceChoice;
use rwm_nets::policy::ActorCritic;
use rwm_protocol::log::Dataset;
use rwm_protocol::metrics::names;
use rwm_protocol::spec::spec_digest;
use rwm_protocol::{ContextRequest, Contexts, RobotSpec, Rollout, TransitionBatch, Weights, Wire};
use serde::{Deserialize, Serialize};

use rand::rngs::StdRng;
use rand::SeedableRng;
use rwm_nets::policy::PolicyConfig;
use rwm_nets::world_model::WorldModelConfig;
use tch::Tensor;

use crate::policy_eval::{evaluate_policy, EvalError, PolicyEvalConfig, PolicyEvaluation};
use crate::ppo::{Ppo, PpoConfig, PpoError, RolloutBatch, UpdateStats};
use crate::replay::ReplayBuffer;
use crate::world_model_training::{TrainConfig, TrainStats, WorldModelTrainer};

mod actors;
mod trust;

use actors::{actor_of_key, imaginer_of_key, ActorRefusal, Roster, MAX_ACTORS};
pub use trust::{ImaginerLimits, RolloutRefusal};
use trust::{RealScale, Refusal, RolloutBounds, TrustCounters, MAX_PENDING_ROLLOUTS};

/// The learner's settings (the `[learner]` section of the cluster configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Only ingest and count transitions, no training (default: false).
    pub ingest_only: bool,
    /// Seconds between checkpoints; one is also written on a clean stop (default: 60).
    pub checkpoint_every_s: f64,
    /// Seconds between metrics reports (default: 1).
    pub(crate) report_every_s: f64,
    /// libtorch threads for world-model training and PPO (default: 1). More help only on
    /// an idle machine: with the cores shared, libtorch's worker threads spin and training
    /// slows down (measured: 0.4 s per world-model step with 2 threads on 2 busy cores).
    pub threads: usize,
    /// At most this many world-model steps beside one PPO update (default: 64; an update
    /// takes about 10).
    pub(crate) max_model_steps_beside_ppo: usize,
    /// Where the world model and PPO train (default: auto, CUDA when libtorch sees a GPU;
    /// `--device` on the command line).
    pub device: DeviceChoice,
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
            device: DeviceChoice::Auto,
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
    pub(crate) confirm: bool,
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

/// The file of the run's imagined-vs-true reward per policy version, in the checkpoint
/// folder (one JSON object per line).
pub const IMAGINATION_VS_REALITY: &str = "imagination_vs_reality.jsonl";

/// At most this many start histories in one context request (fewer once the learner
/// knows its imaginers, [`Runner::limit_imaginers`]).
pub const MAX_CONTEXTS: usize = 65_536;
/// At most this many floats in one context reply (256 MB).
pub(crate) const MAX_CONTEXT_FLOATS: usize = 64 << 20;
/// At most this many context requests are answered between two turns: a flood of
/// requests (each a few bytes, or none) waits in the process's bounded queue instead of
/// holding up training.
pub(crate) const MAX_CONTEXT_REQUESTS_PER_TURN: usize = 64;
/// Start histories are sampled between two turns up to this many largest requests' worth.
const CONTEXT_REQUESTS_SAMPLED_PER_TURN: usize = 4;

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
    /// The task's roles on the robot's names (`None`: the task's own names).
    pub binding: Option<rwm_actors::RobotBinding>,
    /// Episodes per evaluation (0: the task's own).
    pub episodes: usize,
}

impl PolicyEvaluator for TrueSimulator {
    fn evaluate(&mut self, policy: &ActorCritic, seed: u64) -> Result<PolicyEvaluation, EvalError> {
        evaluate_policy(
            &self.robot,
            self.task.as_deref(),
            self.binding.as_ref(),
            policy,
            &PolicyEvalConfig { episodes: self.episodes, seed },
        )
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
    /// Batches of another spec, by actor (at most [`MAX_ACTORS`] actors named).
    refused: BTreeMap<String, u64>,
    /// Batches of another spec from actors beyond those named in `refused`.
    refused_unnamed: u64,
    /// The actors the learner keeps state for.
    roster: Roster,
}

/// Context requests answered since the last turn, against [`MAX_CONTEXT_REQUESTS_PER_TURN`]
/// and [`CONTEXT_REQUESTS_SAMPLED_PER_TURN`].
#[derive(Debug, Default)]
struct ContextTurn {
    requests: usize,
    /// Start histories sampled.
    histories: usize,
}

/// The last results, for the metrics.
#[derive(Debug, Default)]
struct Latest {
    model: Option<TrainStats>,
    update: Option<(UpdateStats, RolloutSummary)>,
    eval: Option<(u64, PolicyEvaluation)>,
    best_score: Option<f64>,
    /// Imagination beside reality, per policy version (paper Fig. 5).
    fig5: ImaginationVsReality,
}

/// The imagined reward per step of each policy version (from the rollouts PPO trained
/// on) beside its reward per step in the true simulator (from its evaluation). The two
/// arrive at different times; a version with both becomes a line of
/// `<checkpoints>/imagination_vs_reality.jsonl` and the `charts/imagination_gap` metric.
#[derive(Debug, Default)]
struct ImaginationVsReality {
    imagined: BTreeMap<u64, f64>,
    /// (reward per step, score, falls, episodes).
    real: BTreeMap<u64, (f64, f64, usize, usize)>,
    /// The newest complete pair: (version, imagined, real).
    latest: Option<(u64, f64, f64)>,
}

/// Versions kept waiting for their other half.
const FIG5_PENDING: usize = 64;

impl ImaginationVsReality {
    /// Records one half; returns the line of a version that now has both.
    fn imagined(&mut self, version: u64, reward_per_step: f64) -> Option<serde_json::Value> {
        self.imagined.insert(version, reward_per_step);
        self.pair(version)
    }

    fn real(&mut self, version: u64, e: &PolicyEvaluation) -> Option<serde_json::Value> {
        self.real.insert(version, (e.reward_per_step, e.score, e.falls, e.episodes()));
        self.pair(version)
    }

    fn pair(&mut self, version: u64) -> Option<serde_json::Value> {
        // A version evaluated but never trained on (or the reverse) waits, but not forever.
        while self.imagined.len() > FIG5_PENDING {
            self.imagined.pop_first();
        }
        while self.real.len() > FIG5_PENDING {
            self.real.pop_first();
        }
        let imagined = *self.imagined.get(&version)?;
        let (real, score, falls, episodes) = *self.real.get(&version)?;
        self.imagined.remove(&version);
        self.real.remove(&version);
        self.latest = Some((version, imagined, real));
        Some(serde_json::json!({
            "policy_version": version, "imagined_reward_per_step": imagined, "real_reward_per_step": real,
            "gap": imagined - real, "real_score": score, "real_falls": falls, "real_episodes": episodes,
        }))
    }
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
    /// Most start histories per request (the cluster's imaginers', else [`MAX_CONTEXTS`]).
    max_contexts: usize,
    context_turn: ContextTurn,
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
        let device = cfg.device.resolve()?;
        let (mbpo, resumed_from) = match Mbpo::latest_checkpoint(checkpoint_dir) {
            Some(path) => (Mbpo::load_checkpoint(&path, spec, device)?, Some(path)),
            None => (Mbpo::new(cfg.mbpo.clone(), spec, device)?, None),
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
            max_contexts: MAX_CONTEXTS,
            context_turn: ContextTurn::default(),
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
    #[cfg(test)]
    pub(crate) fn bad_messages(&self) -> u64 {
        self.intake.bad
    }

    /// Real transitions taken into D.
    #[cfg(test)]
    pub(crate) fn ingested(&self) -> u64 {
        self.intake.ingested
    }

    /// Transition batches refused before their contents were looked at, for `why`.
    #[cfg(test)]
    pub(crate) fn actor_refusals(&self, why: ActorRefusal) -> u64 {
        self.intake.roster.refused.get(&why).copied().unwrap_or(0)
    }

    /// Tells what the cluster's imaginers are configured to ask for and send: context
    /// requests and rollouts beyond it are refused, naming the settings.
    pub fn limit_imaginers(&mut self, limits: ImaginerLimits) {
        self.max_contexts = limits.histories_per_request.clamp(1, MAX_CONTEXTS);
        self.mbpo.limit_imaginers(limits);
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

    /// Step 1: a transition batch that arrived on `key`. Batches that do not decode, name
    /// another actor than the key's, come from an actor beyond the ones the learner tracks
    /// (`actors::MAX_ACTORS`), do not fit the cluster's spec or hold non-finite values are
    /// counted and dropped.
    pub fn on_transitions(&mut self, key: &str, bytes: &[u8], now: f64) -> Vec<Out> {
        match TransitionBatch::from_bytes(bytes) {
            // A resend is for recorders that missed it; this learner trained on it live or
            // gets it from the recording when it restarts.
            Ok(batch) if batch.resent => Vec::new(),
            Ok(batch) => {
                // A key that names no actor is a direct caller's (tests, tools): its payload
                // names the actor.
                if actor_of_key(key).is_some_and(|id| id != batch.actor_id) {
                    return self.refuse_actor(key, ActorRefusal::ActorId, now);
                }
                if let Err(why) = self.intake.roster.check(&batch.actor_id) {
                    return self.refuse_actor(key, why, now);
                }
                let (out, taken) = self.admit(key, &batch, now);
                if taken {
                    self.intake.roster.hear(&batch.actor_id, now);
                }
                out
            }
            Err(e) => {
                self.count_bad(key, &e, now);
                Vec::new()
            }
        }
    }

    fn refuse_actor(&mut self, key: &str, why: ActorRefusal, now: f64) -> Vec<Out> {
        self.intake.roster.refuse(why);
        self.count_bad(key, &why, now);
        Vec::new()
    }

    /// An actor left (its liveliness token went): the learner forgets it; its data stay
    /// in D among the departed actors'.
    pub fn actor_left(&mut self, actor: &str) {
        if self.intake.roster.forget(actor) {
            self.mbpo.replay.retire_actor(actor);
        }
    }

    /// Refills D from recorded transitions (a restarted learner reads its run's MCAP files),
    /// with the same checks as [`Runner::on_transitions`]: batches of another spec are
    /// skipped, malformed ones counted. Returns the transitions added. The recorded actors
    /// are not live ones: their data join the departed actors' share of D.
    pub fn refill(&mut self, dataset: &Dataset) -> usize {
        let before = self.intake.ingested;
        let mut actors = BTreeSet::new();
        for batch in &dataset.batches {
            if batch.spec_digest == self.digest {
                self.admit("replay refill", batch, 0.0);
                actors.insert(batch.actor_id.as_str());
            }
        }
        for actor in actors {
            self.mbpo.replay.retire_actor(actor);
        }
        // Recorded transitions are not this run's intake rate.
        self.intake.window = 0;
        (self.intake.ingested - before) as usize
    }

    /// Checks `batch` and takes it into D; also says whether it was taken.
    fn admit(&mut self, key: &str, batch: &TransitionBatch, now: f64) -> (Vec<Out>, bool) {
        if batch.spec_digest != self.digest {
            return (self.refuse_spec(&batch.actor_id), false);
        }
        if let Err(e) = batch.check_against(&self.spec) {
            self.count_bad(key, &e, now);
            return (Vec::new(), false);
        }
        if !batch.all_finite() {
            self.count_bad(key, &"a transition batch with NaN or infinite values", now);
            return (Vec::new(), false);
        }
        if self.cfg.ingest_only {
            self.intake.ingested += batch.count as u64;
            self.intake.window += batch.count as u64;
            return (Vec::new(), true);
        }
        match self.mbpo.add_transitions(batch) {
            Ok(n) => {
                self.intake.ingested += n as u64;
                self.intake.window += n as u64;
                (Vec::new(), true)
            }
            Err(e) => {
                self.count_bad(key, &e, now);
                (Vec::new(), false)
            }
        }
    }

    /// Counts a batch of another spec; the first one of an actor is told (the shell asks
    /// the actor's spec to say how it differs), for at most [`MAX_ACTORS`] actors.
    fn refuse_spec(&mut self, actor: &str) -> Vec<Out> {
        if let Some(n) = self.intake.refused.get_mut(actor) {
            *n += 1;
            return Vec::new();
        }
        if self.intake.refused.len() >= MAX_ACTORS {
            self.intake.refused_unnamed += 1;
            return Vec::new();
        }
        self.intake.refused.insert(actor.to_owned(), 1);
        vec![Out::Refused(actor.to_owned())]
    }

    /// Step 4: a rollout that arrived on `key` (`.../imaginer/<id>/rollouts` names the
    /// imaginer; another key is the imaginer's id itself); stale and untrusted ones are
    /// counted by the core, and malformed and untrusted ones here as bad messages.
    pub fn on_rollout(&mut self, key: &str, bytes: &[u8], now: f64) -> RolloutVerdict {
        match Rollout::from_bytes(bytes) {
            Ok(r) => {
                let verdict = self.mbpo.add_rollout_of(imaginer_of_key(key), r);
                match verdict {
                    RolloutVerdict::Invalid => {
                        self.count_bad(key, &"a rollout whose columns do not fit the policy", now)
                    }
                    // A second rollout for one policy version is an imaginer that waited
                    // long enough for the next policy (`imaginers.policy_wait_s`), not a
                    // bad message.
                    RolloutVerdict::Refused(why) if why != RolloutRefusal::OverShare => {
                        let what = self.mbpo.last_refusal().map_or_else(|| why.to_string(), |r| r.to_string());
                        self.count_bad(key, &what, now)
                    }
                    _ => {}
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
    /// Ask [`Runner::may_answer_contexts`] first: requests are answered in a bounded
    /// number and size between two turns.
    pub fn on_context_request(&mut self, payload: Option<&[u8]>) -> Result<Contexts, String> {
        let t = Instant::now();
        self.context_turn.requests += 1;
        let reply = self.contexts(payload);
        if let Ok(c) = &reply {
            self.context_turn.histories += c.count as usize;
        }
        self.busy.contexts += t.elapsed().as_secs_f64();
        reply
    }

    /// Whether another context request may be answered before the next turn: at most
    /// [`MAX_CONTEXT_REQUESTS_PER_TURN`] requests, and start histories up to four of the
    /// largest requests allowed, so that a flood of requests cannot hold up training.
    pub fn may_answer_contexts(&self) -> bool {
        self.context_turn.requests < MAX_CONTEXT_REQUESTS_PER_TURN
            && self.context_turn.histories < CONTEXT_REQUESTS_SAMPLED_PER_TURN.saturating_mul(self.max_contexts)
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
        let most = self.max_contexts;
        if count == 0 || count > most || count.saturating_mul(history).saturating_mul(width) > MAX_CONTEXT_FLOATS {
            let whose = match most < MAX_CONTEXTS {
                true => "what this cluster's imaginers use (imaginers.envs and a quarter more)",
                false => "the learner's limit",
            };
            return Err(format!(
                "{count} start histories of {history} steps were asked for: between 1 and {most}, {whose}, and at most \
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
        self.context_turn = ContextTurn::default();
        for actor in self.intake.roster.forget_idle(now) {
            tracing::info!(actor, "forgetting an actor silent for {} s; its data stay in D", actors::ACTOR_IDLE_S);
            self.mbpo.replay.retire_actor(&actor);
        }
        if !self.cfg.ingest_only {
            // Step 5: PPO on the fresh rollouts, the world model training beside it.
            if self.mbpo.update_due() {
                let t = Instant::now();
                let version = self.mbpo.counters().policy_version;
                let (update, model_steps) =
                    self.mbpo.update_policy_beside_model_training(self.cfg.max_model_steps_beside_ppo)?;
                if let Some(update) = update {
                    if let Some(line) = self.latest.fig5.imagined(version, update.1.mean_reward) {
                        self.write_fig5(&line);
                    }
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
        if let Some(line) = self.latest.fig5.real(version, &evaluation) {
            self.write_fig5(&line);
        }
        out.push(Out::Evaluated(version, Box::new(evaluation.clone())));
        self.latest.eval = Some((version, evaluation));
        Ok(())
    }

    /// Appends one policy version's imagined and true reward to
    /// `<checkpoints>/imagination_vs_reality.jsonl` (a failed write is logged, not fatal).
    fn write_fig5(&self, line: &serde_json::Value) {
        use std::io::Write as _;
        let path = self.checkpoint_dir.join(IMAGINATION_VS_REALITY);
        let written = std::fs::create_dir_all(&self.checkpoint_dir)
            .and_then(|()| std::fs::OpenOptions::new().create(true).append(true).open(&path))
            .and_then(|mut f| writeln!(f, "{line}"));
        if let Err(e) = written {
            tracing::warn!("cannot append to {}: {e}", path.display());
        }
    }

    /// Writes a checkpoint of the core.
    pub(crate) fn save_checkpoint(&self) -> anyhow::Result<PathBuf> {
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
            "trust": self.trust_summary(),
        }))
    }

    /// What was refused or skipped, by reason, and who holds D (the summary's `trust`).
    pub(crate) fn trust_summary(&self) -> serde_json::Value {
        let t = self.mbpo.trust();
        let r = &self.intake.roster;
        let shares: BTreeMap<&str, usize> =
            self.mbpo.replay().shares().map(|(actor, n)| (actor.unwrap_or("(departed)"), n)).collect();
        serde_json::json!({
            "rollouts_refused": t.rollouts_refused, "updates_skipped": t.updates_skipped,
            "transitions_refused": r.refused, "refused_unnamed_actors": self.intake.refused_unnamed,
            "actors_tracked": r.len(), "actors_forgotten": r.forgotten, "replay_by_actor": shares,
        })
    }

    /// The metrics report at `now`.
    fn metrics(&mut self, now: f64) -> Out {
        let span = (now - self.schedule.last_report).max(1e-3);
        self.schedule.last_report = now;
        let rate = std::mem::take(&mut self.intake.window) as f64 / span;
        let active = self.intake.roster.active(now);
        let c = self.mbpo.counters().clone();
        let b = std::mem::take(&mut self.busy);
        let mut v: Vec<(String, f64)> = [
            (names::STEPS_PER_SECOND, rate),
            (names::INGESTED, self.intake.ingested as f64),
            (names::ACTORS, active as f64),
            (names::BAD_MESSAGES, self.intake.bad as f64),
            (names::REFUSED, (self.intake.refused.values().sum::<u64>() + self.intake.refused_unnamed) as f64),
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
        if let Some((version, imagined, real)) = self.latest.fig5.latest {
            put(names::IMAGINATION_GAP, imagined - real);
            put(names::IMAGINATION_GAP_POLICY_VERSION, version as f64);
        }
        if let Some((version, e)) = &self.latest.eval {
            put(names::EVAL_SCORE, e.score);
            put(names::EVAL_SUCCESS_SCORE, e.success_score);
            put(names::EVAL_POLICY_VERSION, *version as f64);
            put(names::EVAL_FALLS, e.falls as f64);
            put(names::REAL_RETURN, e.mean_return);
            put(names::REAL_REWARD_PER_STEP, e.reward_per_step);
            for m in &e.measures {
                v.push((names::eval_measure(&m.name), m.mean));
            }
        }
        Out::Metrics(c.policy_version, v)
    }
}

// ---------------------------------------------------------------------------------------
// The core: D, p, pi and the steps of Algorithm 1.
//
// 1. real transitions from the actors go into D ([`Mbpo::add_transitions`]);
// 2. p is trained on windows of D with dual-autoregressive training
//    ([`Mbpo::train_world_model`]);
// 3. imaginers ask for start histories sampled from D ([`Mbpo::contexts`]);
// 4. they send back rollouts of pi inside p ([`Mbpo::add_rollout`]): a rollout made with
//    an older policy version than the current one is stale (PPO is on-policy) and
//    dropped, counted;
// 5. once enough fresh rollouts are in, pi is updated with PPO ([`Mbpo::update_policy`])
//    and its version rises.
// ---------------------------------------------------------------------------------------

/// MBPO-PPO settings. Defaults are the demo's: small networks that learn the swing-up
/// tasks in minutes on 2 CPU cores; the paper's values are in the field docs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MbpoConfig {
    /// Replay capacity in transitions (default: 1,000,000).
    pub replay_capacity: usize,
    /// World-model training (M, N, alpha, lr, batch, loss; paper: M 32, N 8, batch 1024, lr 1e-4).
    pub world_model: TrainConfig,
    /// GRU hidden units (paper: 256; default: 64).
    pub(crate) gru_hidden: usize,
    /// GRU layers (paper: 2; default: 1).
    pub(crate) gru_layers: usize,
    /// Head hidden units (paper: 128; default: 64).
    pub(crate) head_hidden: usize,
    /// Observation mean heads on the shared GRU (default: 1; more: RWM-U's bootstrap
    /// ensemble, whose disagreement the imaginers can charge to the reward,
    /// `imaginers.uncertainty_penalty`).
    pub(crate) ensemble: usize,
    /// Initial learnable upper bound of the world model's log sigma, normalized space
    /// (default: 0.5, sigma up to 1.65 data standard deviations). At -2 the suite's
    /// 100-step forecasts stopped drifting on the humanoid (docs/results.md).
    pub max_log_std: f64,
    /// Policy and value hidden layers (paper: 128, 128, 128; default: 64, 64, which
    /// learned the swing-up in 286 s where 128 x 3 needed 329-482 s, PPO being most of
    /// the learner's time on one core).
    pub policy_hidden: Vec<usize>,
    /// Initial policy std (default: 1.0).
    pub policy_init_std: f64,
    /// Factor on the actor's initial output layer (default: 1.0; small values start from
    /// a policy whose mean action is near zero, i.e. near the robot's default pose).
    pub policy_output_gain: f64,
    /// PPO settings (paper values by default).
    pub ppo: PpoConfig,
    /// Real transitions in D before the world model trains (default: 10,000).
    pub min_transitions: usize,
    /// World-model steps before the first policy is published (default: 300).
    pub(crate) warmup_model_steps: u64,
    /// Publish the world model every this many training steps (default: 50).
    pub(crate) publish_model_every: u64,
    /// Fresh rollouts per PPO update (default: 2, one per imaginer of the default pool).
    /// While fewer imaginers are alive ([`Mbpo::set_live_imaginers`]), one per live imaginer.
    pub rollouts_per_update: usize,
    /// Accept rollouts made with a policy up to this many versions older than the
    /// current one (default: 0, strictly on-policy). PPO's ratio uses the log-probabilities
    /// stored with the rollout, so a lag of 1 keeps the imaginers' in-flight work; on the
    /// swing-up it made training collapse in our runs, so it is off by default.
    pub(crate) max_policy_lag: u64,
    /// Recompute the world model's normalization when D has grown this many times since
    /// the last time (default: 2.0; the statistics are otherwise fixed, as in the release).
    pub(crate) renormalize_growth: f64,
    /// Seed of the sampling RNG.
    pub seed: u64,
}

impl MbpoConfig {
    /// Observation mean heads of the world model (more than 1: RWM-U's ensemble).
    pub fn ensemble(&self) -> usize {
        self.ensemble
    }
}

impl Default for MbpoConfig {
    fn default() -> Self {
        MbpoConfig {
            replay_capacity: 1_000_000,
            world_model: TrainConfig::default(),
            gru_hidden: 64,
            gru_layers: 1,
            head_hidden: 64,
            ensemble: 1,
            max_log_std: 0.5,
            policy_hidden: vec![64, 64],
            policy_init_std: 1.0,
            policy_output_gain: 1.0,
            ppo: PpoConfig::default(),
            min_transitions: 10_000,
            warmup_model_steps: 300,
            publish_model_every: 50,
            rollouts_per_update: 2,
            max_policy_lag: 0,
            renormalize_growth: 2.0,
            seed: 0,
        }
    }
}

/// A PPO update (if one was due) and the world-model steps made beside it.
pub(crate) type UpdateBesideModel = (Option<(UpdateStats, RolloutSummary)>, Vec<TrainStats>);

/// What became of a rollout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RolloutVerdict {
    /// Made with the current policy: kept for the next update.
    Accepted,
    /// Made with an older policy version: dropped.
    Stale,
    /// Its shape does not fit the policy: dropped.
    Invalid,
    /// Well-formed but beyond what an honest imaginer sends, or over its share: dropped.
    Refused(RolloutRefusal),
}

/// Counters that survive a restart (the checkpoint manifest).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Counters {
    /// Current policy version (0: none published yet).
    pub policy_version: u64,
    /// Current world-model version (0: none published yet).
    pub model_version: u64,
    /// Real transitions received.
    pub(crate) real_transitions: u64,
    /// Imagined transitions trained on.
    pub(crate) imagined_transitions: u64,
    /// Rollouts dropped as stale.
    pub(crate) stale_rollouts: u64,
    /// PPO updates done.
    pub(crate) policy_updates: u64,
    /// Replay size at the last normalization.
    pub(crate) normalized_at: u64,
}

/// Averages of the rollouts one PPO update trained on.
#[derive(Debug, Clone, Default)]
pub struct RolloutSummary {
    /// Mean imagined reward per step.
    pub(crate) mean_reward: f64,
    /// Imagined transitions.
    #[cfg(test)]
    pub(crate) transitions: usize,
}

/// The learner's state: D, p, pi and their versions.
pub struct Mbpo {
    cfg: MbpoConfig,
    spec: RobotSpec,
    replay: ReplayBuffer,
    trainer: WorldModelTrainer,
    ppo: Ppo,
    /// Rollouts waiting for an update, with the imaginer that sent each.
    pending: Vec<(String, Rollout)>,
    counters: Counters,
    rng: StdRng,
    live_imaginers: Option<usize>,
    /// Model training steps when p was last published.
    published_at_step: u64,
    /// dt x sum_i |w_i| of the cluster's task (`None`: a task this learner cannot build).
    task_reward_scale: Option<f64>,
    /// The largest magnitudes of the real transitions taken in.
    real_scale: RealScale,
    imaginer_limits: Option<ImaginerLimits>,
    /// The policies of the last `max_policy_lag` versions before the current one, to check
    /// the rollouts they made (empty while the lag is 0).
    earlier_policies: VecDeque<EarlierPolicy>,
    trust: TrustCounters,
    /// What the last refused rollout had wrong.
    last_refusal: Option<Refusal>,
}

/// A published policy kept to check the rollouts made with it after a newer one went out.
struct EarlierPolicy {
    version: u64,
    _vs: tch::nn::VarStore,
    policy: ActorCritic,
}

impl Mbpo {
    /// A fresh learner for the cluster's `spec`, its networks on `device`.
    pub fn new(cfg: MbpoConfig, spec: &RobotSpec, device: tch::Device) -> anyhow::Result<Self> {
        let contact_indices: Vec<usize> = spec.contact_indices.iter().map(|&i| i as usize).collect();
        let mut model = WorldModelConfig::new(spec.obs_dim(), spec.act_dim(), spec.priv_dim(), contact_indices);
        model.gru_hidden = cfg.gru_hidden;
        model.gru_layers = cfg.gru_layers;
        model.head_hidden = cfg.head_hidden;
        model.ensemble = cfg.ensemble;
        model.max_log_std_init = cfg.max_log_std;
        let trainer = WorldModelTrainer::new(cfg.world_model.clone(), model, device)?;
        let mut policy = PolicyConfig::new(spec.policy_obs_dim(), spec.act_dim());
        policy.hidden.clone_from(&cfg.policy_hidden);
        policy.init_std = cfg.policy_init_std;
        policy.actor_output_gain = cfg.policy_output_gain;
        let ppo = Ppo::new(&policy, &cfg.ppo, device)?;
        // The scale of one step's reward: every term at magnitude 1 (trust.rs).
        let task_reward_scale = rwm_actors::task_for_spec(spec)
            .ok()
            .map(|task| task.dt() * task.reward_terms().iter().map(|t| f64::from(t.weight.abs())).sum::<f64>());
        Ok(Mbpo {
            replay: ReplayBuffer::new(cfg.replay_capacity),
            rng: StdRng::seed_from_u64(cfg.seed),
            cfg,
            spec: spec.clone(),
            trainer,
            ppo,
            pending: Vec::new(),
            counters: Counters::default(),
            live_imaginers: None,
            published_at_step: 0,
            task_reward_scale,
            real_scale: RealScale::default(),
            imaginer_limits: None,
            earlier_policies: VecDeque::new(),
            trust: TrustCounters::default(),
            last_refusal: None,
        })
    }

    /// What was refused or skipped.
    pub(crate) fn trust(&self) -> &TrustCounters {
        &self.trust
    }

    /// Tells what the cluster's imaginers make: larger rollouts are refused.
    pub(crate) fn limit_imaginers(&mut self, limits: ImaginerLimits) {
        self.imaginer_limits = Some(limits);
    }

    /// The ranges a rollout must keep now (they widen with the real data's).
    pub(crate) fn rollout_bounds(&self) -> RolloutBounds {
        RolloutBounds::new(self.task_reward_scale, &self.real_scale, self.imaginer_limits.as_ref())
    }

    /// The settings.
    pub fn config(&self) -> &MbpoConfig {
        &self.cfg
    }
    /// Versions and counts.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }
    /// The replay buffer D.
    pub(crate) fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }
    /// The PPO learner (policy, optimizer).
    pub fn ppo(&self) -> &Ppo {
        &self.ppo
    }
    /// The world-model trainer.
    pub fn trainer(&self) -> &WorldModelTrainer {
        &self.trainer
    }

    /// Replaces the world model (and its optimizer) with the one saved in `dir` (a
    /// checkpoint's `world_model/` folder), onto the device the policy is on.
    pub fn load_world_model(&mut self, dir: &Path) -> anyhow::Result<()> {
        self.trainer = WorldModelTrainer::load(dir, self.ppo.device())?;
        Ok(())
    }

    /// Step 1: real transitions into D.
    pub fn add_transitions(&mut self, batch: &TransitionBatch) -> anyhow::Result<usize> {
        let n = self.replay.add_batch(batch, self.spec.obs_dim(), self.spec.act_dim(), self.spec.priv_dim())?;
        self.counters.real_transitions += n as u64;
        if batch.all_finite() {
            self.real_scale.observe(batch);
        }
        Ok(n)
    }

    /// Whether D holds enough to train the world model.
    pub fn has_enough_data(&self) -> bool {
        self.replay.transitions() >= self.cfg.min_transitions
            && self.replay.windows_available(self.cfg.world_model.window_len()) > 0
    }

    /// Step 2: one dual-autoregressive training step of p, if D holds enough data.
    pub fn train_world_model(&mut self) -> anyhow::Result<Option<TrainStats>> {
        if !self.prepare_model_training()? {
            return Ok(None);
        }
        let windows =
            self.replay.sample_windows(self.cfg.world_model.batch, self.cfg.world_model.window_len(), &mut self.rng)?;
        Ok(Some(self.trainer.train_step(&windows)?))
    }

    /// Whether p can train now; renormalizes it first when D has grown enough (pretraining
    /// calls it before its first report, so that the untrained model is scored the same way).
    pub fn prepare_model_training(&mut self) -> anyhow::Result<bool> {
        if !self.has_enough_data() {
            return Ok(false);
        }
        let size = self.replay.transitions() as u64;
        if self.counters.normalized_at == 0
            || size as f64 >= self.counters.normalized_at as f64 * self.cfg.renormalize_growth
        {
            self.trainer.set_normalization_from(&self.replay)?;
            self.counters.normalized_at = size;
        }
        Ok(true)
    }

    /// Training steps of p so far.
    pub(crate) fn model_steps(&self) -> u64 {
        self.trainer.steps()
    }

    /// Whether p is due for publication (and the version to publish it under).
    pub(crate) fn model_due(&self) -> bool {
        let s = self.trainer.steps();
        s >= self.cfg.warmup_model_steps.min(self.cfg.publish_model_every)
            && (self.counters.model_version == 0 || s >= self.published_at_step + self.cfg.publish_model_every)
    }

    /// The world-model weights under a new version.
    pub fn publish_model(&mut self) -> anyhow::Result<Weights> {
        self.counters.model_version += 1;
        self.published_at_step = self.trainer.steps();
        self.model_weights()
    }

    /// The current world-model weights message.
    pub(crate) fn model_weights(&self) -> anyhow::Result<Weights> {
        let bytes = self.trainer.weights_bytes()?;
        Ok(self.weights("world_model", self.counters.model_version, self.trainer.config_json(), bytes))
    }

    fn weights(&self, kind: &str, version: u64, architecture_json: String, safetensors: Vec<u8>) -> Weights {
        Weights {
            protocol_version: rwm_protocol::PROTOCOL_VERSION,
            kind: kind.into(),
            version,
            spec_digest: rwm_protocol::spec::spec_digest(&self.spec),
            architecture_json,
            safetensors,
        }
    }

    /// Whether the first policy may go out: p has trained long enough to be worth imagining in.
    pub(crate) fn policy_due(&self) -> bool {
        self.counters.policy_version == 0 && self.trainer.steps() >= self.cfg.warmup_model_steps
    }

    /// The policy weights under a new version (the first one, or after an update).
    pub fn publish_policy(&mut self) -> anyhow::Result<Weights> {
        self.counters.policy_version += 1;
        let oldest = self.counters.policy_version.saturating_sub(self.cfg.max_policy_lag);
        let before = self.pending.len();
        self.pending.retain(|(_, r)| r.policy_version >= oldest);
        self.counters.stale_rollouts += (before - self.pending.len()) as u64;
        let weights = self.policy_weights()?;
        if self.cfg.max_policy_lag > 0 {
            // Rollouts of this version may still come once a newer one is out.
            let cfg = PolicyConfig::from_json(&weights.architecture_json)?;
            let mut vs = tch::nn::VarStore::new(self.ppo.device());
            let policy = ActorCritic::new(&vs.root(), &cfg);
            rwm_nets::weights::load_safetensors(&mut vs, &weights.safetensors)?;
            self.earlier_policies.push_back(EarlierPolicy { version: weights.version, _vs: vs, policy });
            self.earlier_policies.retain(|p| p.version >= oldest);
        }
        Ok(weights)
    }

    /// The policy of `version`, to check its rollouts: the current one, or one kept.
    fn policy_of(&self, version: u64) -> Option<&ActorCritic> {
        match version == self.counters.policy_version {
            true => Some(self.ppo.policy()),
            false => self.earlier_policies.iter().find(|p| p.version == version).map(|p| &p.policy),
        }
    }

    /// The current policy weights message.
    pub(crate) fn policy_weights(&self) -> anyhow::Result<Weights> {
        let bytes = self.ppo.weights_bytes()?;
        Ok(self.weights("policy", self.counters.policy_version, self.ppo.config_json(), bytes))
    }

    /// Step 3: `count` start histories of `history` steps sampled from D.
    pub fn contexts(&mut self, count: usize, history: usize) -> anyhow::Result<Contexts> {
        let mut c = self.replay.sample_contexts(count, history, &mut self.rng)?;
        c.model_version = self.counters.model_version;
        Ok(c)
    }

    /// Step 4: an imagined rollout from the imaginer it names; see [`Self::add_rollout_of`].
    pub fn add_rollout(&mut self, rollout: Rollout) -> RolloutVerdict {
        let imaginer = rollout.imaginer_id.clone();
        self.add_rollout_of(&imaginer, rollout)
    }

    /// Step 4: an imagined rollout from `imaginer` (stale when older than `max_policy_lag`
    /// versions): it must fit the policy, keep the bounds of `runner/trust.rs` and be the
    /// first of its imaginer for its policy version.
    pub fn add_rollout_of(&mut self, imaginer: &str, rollout: Rollout) -> RolloutVerdict {
        let current = self.counters.policy_version;
        // A lagged version this learner does not hold (made before a restart) cannot be
        // checked: it is as stale as an older one.
        if current == 0
            || rollout.policy_version > current
            || rollout.policy_version + self.cfg.max_policy_lag < current
            || self.policy_of(rollout.policy_version).is_none()
        {
            self.counters.stale_rollouts += 1;
            return RolloutVerdict::Stale;
        }
        if !self.fits(&rollout) {
            return RolloutVerdict::Invalid;
        }
        match self.trusted(imaginer, &rollout) {
            Ok(()) => {
                self.pending.push((imaginer.to_owned(), rollout));
                RolloutVerdict::Accepted
            }
            Err(refusal) => {
                let why = refusal.why;
                self.trust.refuse(why);
                self.last_refusal = Some(refusal);
                RolloutVerdict::Refused(why)
            }
        }
    }

    /// What the last refused rollout had wrong, values included.
    pub(crate) fn last_refusal(&self) -> Option<&Refusal> {
        self.last_refusal.as_ref()
    }

    /// The checks of `runner/trust.rs`, cheapest first; the policy's outputs are recomputed last.
    fn trusted(&self, imaginer: &str, r: &Rollout) -> Result<(), Refusal> {
        if !r.imaginer_id.is_empty() && r.imaginer_id != imaginer {
            let detail = format!("the payload names {:?}, the key {imaginer:?}", r.imaginer_id);
            return Err(Refusal::new(RolloutRefusal::ImaginerId, detail));
        }
        if self.pending.iter().any(|(id, p)| id == imaginer && p.policy_version == r.policy_version) {
            let detail = format!("imaginer {imaginer:?} has a rollout of policy {} waiting", r.policy_version);
            return Err(Refusal::new(RolloutRefusal::OverShare, detail));
        }
        if self.pending.len() >= MAX_PENDING_ROLLOUTS {
            let detail = format!("{MAX_PENDING_ROLLOUTS} rollouts wait for an update already");
            return Err(Refusal::new(RolloutRefusal::OverShare, detail));
        }
        self.rollout_bounds().check_ranges(r)?;
        let Some(policy) = self.policy_of(r.policy_version) else {
            let detail = format!("policy version {} is not held", r.policy_version);
            return Err(Refusal::new(RolloutRefusal::Unverified, detail));
        };
        trust::check_against_policy(r, policy)
    }

    /// Whether every column of `r` has its `[T, E, ...]` length, its values are finite, and
    /// its T is that of the rollouts already pending (they are trained on side by side).
    fn fits(&self, r: &Rollout) -> bool {
        let (t, e) = (r.steps as usize, r.envs as usize);
        let (p, a) = (self.spec.policy_obs_dim(), self.spec.act_dim());
        let n = t.saturating_mul(e);
        let lengths = [
            (r.policy_obs.len(), n.saturating_mul(p)),
            (r.action.len(), n.saturating_mul(a)),
            (r.log_prob.len(), n),
            (r.value.len(), n),
            (r.reward.len(), n),
            (r.terminated.len(), n),
            (r.truncated.len(), n),
            (r.timeout_value.len(), n),
            (r.last_policy_obs.len(), e.saturating_mul(p)),
        ];
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        n > 0
            && lengths.iter().all(|(got, want)| got == want)
            && self.pending.first().is_none_or(|(_, first)| first.steps == r.steps)
            && [&r.policy_obs, &r.action, &r.log_prob, &r.value, &r.reward, &r.timeout_value].iter().all(|v| finite(v))
    }

    /// Tells how many imaginers are alive: an update then needs one fresh rollout per live
    /// imaginer, at most [`MbpoConfig::rollouts_per_update`], so that a pool that lost a
    /// worker (each worker makes one rollout per policy version) goes on without waiting.
    /// The rollouts of one update come from as many different imaginers.
    pub fn set_live_imaginers(&mut self, count: usize) {
        self.live_imaginers = Some(count);
    }

    /// Fresh rollouts the next PPO update waits for.
    pub(crate) fn rollouts_needed(&self) -> usize {
        let wanted = self.cfg.rollouts_per_update.max(1);
        self.live_imaginers.map_or(wanted, |live| wanted.min(live.max(1)))
    }

    /// Whether fresh rollouts from enough different imaginers are in for a PPO update.
    pub(crate) fn update_due(&self) -> bool {
        let imaginers: BTreeSet<&str> = self.pending.iter().map(|(id, _)| id.as_str()).collect();
        imaginers.len() >= self.rollouts_needed()
    }

    /// Step 5: PPO on the pending rollouts; the caller publishes [`Self::publish_policy`].
    /// An update that diverges is skipped (`None`), the policy as it was before.
    pub fn update_policy(&mut self) -> anyhow::Result<Option<(UpdateStats, RolloutSummary)>> {
        let Some((batch, summary)) = self.take_due_batch()? else {
            return Ok(None);
        };
        let before = self.ppo.weights_bytes()?;
        let result = self.ppo.update(&batch);
        Ok(self.settle_update(result, &batch, &before)?.map(|stats| (stats, summary)))
    }

    /// The outcome of a PPO update on `batch` that started from the weights `before`: a
    /// finite one is counted; a non-finite loss, or a policy whose outputs are no longer
    /// finite, is skipped and counted, and the policy restored, so that no input makes the
    /// learner stop. Other errors are the learner's own and returned.
    fn settle_update(
        &mut self,
        result: Result<UpdateStats, PpoError>,
        batch: &RolloutBatch,
        before: &[u8],
    ) -> anyhow::Result<Option<UpdateStats>> {
        let why = match result {
            Ok(stats) if self.policy_is_finite(batch) => {
                self.count_update(batch.len());
                return Ok(Some(stats));
            }
            Ok(_) => "the updated policy's outputs are not finite".to_owned(),
            Err(e @ PpoError::NonFinite { .. }) => e.to_string(),
            Err(e) => return Err(e.into()),
        };
        self.trust.updates_skipped += 1;
        self.restore_policy(before).context("restoring the policy after a diverged PPO update")?;
        tracing::warn!(
            "skipped a PPO update ({} so far): {why}; policy version {} stays as it was",
            self.trust.updates_skipped,
            self.counters.policy_version
        );
        Ok(None)
    }

    /// Whether the policy's mean, log-probabilities and values are finite on (the start of)
    /// `batch`: a NaN in any weight shows in every output.
    fn policy_is_finite(&self, batch: &RolloutBatch) -> bool {
        let rows = batch.len().min(1024);
        let device = self.ppo.device();
        let obs =
            Tensor::from_slice(&batch.policy_obs[..rows * batch.obs_dim]).view([rows as i64, batch.obs_dim as i64]);
        let actions =
            Tensor::from_slice(&batch.actions[..rows * batch.act_dim]).view([rows as i64, batch.act_dim as i64]);
        tch::no_grad(|| {
            let e = self.ppo.policy().evaluate(&obs.to(device), &actions.to(device));
            [&e.mean, &e.log_prob, &e.value, &self.ppo.policy().std()]
                .iter()
                .all(|t| t.isfinite().all().to_kind(tch::Kind::Int64).int64_value(&[]) == 1)
        })
    }

    /// Puts the policy weights `bytes` back (the optimizer's moments start from zero, as
    /// after a restart).
    fn restore_policy(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        self.ppo.restore_weights(bytes)?;
        Ok(())
    }

    /// The rollouts of the next update as one PPO batch with their averages, if an update
    /// is due: the first pending rollout of each imaginer, as many as the update needs
    /// (the others wait for the next update, or go stale).
    fn take_due_batch(&mut self) -> anyhow::Result<Option<(RolloutBatch, RolloutSummary)>> {
        if !self.update_due() {
            return Ok(None);
        }
        let needed = self.rollouts_needed();
        let mut imaginers = BTreeSet::new();
        let (mut rollouts, mut rest) = (Vec::new(), Vec::new());
        for (id, r) in std::mem::take(&mut self.pending) {
            if rollouts.len() < needed && imaginers.insert(id.clone()) {
                rollouts.push(r);
            } else {
                rest.push((id, r));
            }
        }
        self.pending = rest;
        let batch = self.to_batch(&rollouts)?;
        let summary = RolloutSummary {
            mean_reward: batch.rewards.iter().map(|&r| r as f64).sum::<f64>() / batch.rewards.len().max(1) as f64,
            #[cfg(test)]
            transitions: batch.len(),
        };
        Ok(Some((batch, summary)))
    }

    /// Counts a finished update on `transitions` imagined transitions.
    fn count_update(&mut self, transitions: usize) {
        self.counters.imagined_transitions += transitions as u64;
        self.counters.policy_updates += 1;
    }

    /// Step 5 with step 2 beside it: the PPO update runs on a second thread while this
    /// one trains p, step after step, until the update is done (at most `max_model_steps`
    /// steps). Between updates the imaginers have the second core; during one they wait
    /// for the new policy, and the world model gets that core instead. The update is the
    /// one [`Self::update_policy`] makes, the model steps those [`Self::train_world_model`]
    /// makes (libtorch's random draws of the two interleave, so a run is not bit-for-bit
    /// repeatable; the tests use the sequential pair).
    pub(crate) fn update_policy_beside_model_training(
        &mut self,
        max_model_steps: usize,
    ) -> anyhow::Result<UpdateBesideModel> {
        let Some((batch, summary)) = self.take_due_batch()? else {
            return Ok((None, Vec::new()));
        };
        let trains = self.prepare_model_training()?;
        let before = self.ppo.weights_bytes()?;
        let Mbpo { ppo, trainer, replay, rng, cfg, .. } = self;
        let (result, model_steps) = std::thread::scope(|scope| -> anyhow::Result<_> {
            let update = scope.spawn(|| ppo.update(&batch));
            let mut steps = Vec::new();
            while trains && steps.len() < max_model_steps && !update.is_finished() {
                let windows = replay.sample_windows(cfg.world_model.batch, cfg.world_model.window_len(), rng)?;
                steps.push(trainer.train_step(&windows)?);
            }
            let result = update.join().map_err(|_| anyhow::anyhow!("the PPO update thread panicked"))?;
            Ok((result, steps))
        })?;
        let update = self.settle_update(result, &batch, &before)?.map(|stats| (stats, summary));
        Ok((update, model_steps))
    }

    /// Rollouts side by side: `[T, E1 + E2 + ..., ...]` (all have the same T).
    fn to_batch(&self, rollouts: &[Rollout]) -> anyhow::Result<RolloutBatch> {
        anyhow::ensure!(!rollouts.is_empty(), "no rollouts to train on");
        let (p, a) = (self.spec.policy_obs_dim(), self.spec.act_dim());
        let steps = rollouts[0].steps as usize;
        anyhow::ensure!(rollouts.iter().all(|r| r.steps as usize == steps), "rollouts of different lengths");
        let envs: usize = rollouts.iter().map(|r| r.envs as usize).sum();
        let mut b = RolloutBatch { steps, envs, obs_dim: p, act_dim: a, ..Default::default() };
        for t in 0..steps {
            for r in rollouts {
                let e = r.envs as usize;
                let row = |w: usize| t * e * w..(t + 1) * e * w;
                b.policy_obs.extend_from_slice(&r.policy_obs[row(p)]);
                b.actions.extend_from_slice(&r.action[row(a)]);
                b.log_probs.extend_from_slice(&r.log_prob[row(1)]);
                b.values.extend_from_slice(&r.value[row(1)]);
                b.rewards.extend_from_slice(&r.reward[row(1)]);
                b.terminated.extend_from_slice(&r.terminated[row(1)]);
                b.truncated.extend_from_slice(&r.truncated[row(1)]);
                b.timeout_values.extend_from_slice(&r.timeout_value[row(1)]);
            }
        }
        // The imaginer puts V(o_T) of every environment into the last row's
        // `timeout_value`: the bootstrap of a time-out there and of an imagined episode
        // that goes on in its next rollout (persistent imagination).
        let last_row = (steps - 1) * envs;
        b.last_values = b.timeout_values[last_row..last_row + envs].to_vec();
        Ok(b)
    }

    /// Writes a checkpoint `dir/ckpt-<policy version>-<model version>/` (world model with
    /// its optimizer, policy, manifest.json with the counters) and returns it.
    pub fn save_checkpoint(&self, dir: &Path) -> anyhow::Result<PathBuf> {
        let c = &self.counters;
        let path = dir.join(format!("ckpt-{:06}-{:06}", c.policy_version, c.model_version));
        let tmp = path.with_extension("partial");
        let _ = std::fs::remove_dir_all(&tmp);
        self.trainer.save(&tmp.join("world_model"))?;
        self.ppo.save(&tmp.join("policy"))?;
        let manifest = serde_json::json!({ "counters": c, "config": self.cfg, "spec_digest": rwm_protocol::spec::spec_digest(&self.spec) });
        std::fs::write(tmp.join("manifest.json"), serde_json::to_string_pretty(&manifest)?)?;
        let _ = std::fs::remove_dir_all(&path);
        std::fs::rename(&tmp, &path).with_context(|| format!("finishing checkpoint {}", path.display()))?;
        Ok(path)
    }

    /// The newest complete checkpoint under `dir`, if any.
    pub fn latest_checkpoint(dir: &Path) -> Option<PathBuf> {
        let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
            .ok()?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("manifest.json").exists() && p.extension().is_none())
            .collect();
        found.sort_by_key(|p| std::fs::metadata(p.join("manifest.json")).and_then(|m| m.modified()).ok());
        found.pop()
    }

    /// Resumes from a checkpoint: networks, optimizers, versions and counters. D starts
    /// empty (the MCAP logs are the dataset; the learner refills from new transitions).
    /// The networks go onto `device`, whichever device wrote the checkpoint.
    pub fn load_checkpoint(path: &Path, spec: &RobotSpec, device: tch::Device) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path.join("manifest.json"))
            .with_context(|| format!("reading {}", path.join("manifest.json").display()))?;
        let manifest: serde_json::Value = serde_json::from_str(&text)?;
        let digest = rwm_protocol::spec::spec_digest(spec);
        anyhow::ensure!(
            manifest["spec_digest"] == digest.as_str(),
            "checkpoint {} was trained for another robot/task spec; start with a fresh --checkpoint-dir",
            path.display()
        );
        let cfg: MbpoConfig = serde_json::from_value(manifest["config"].clone())?;
        let counters: Counters = serde_json::from_value(manifest["counters"].clone())?;
        let mut m = Mbpo::new(cfg, spec, device)?;
        m.load_world_model(&path.join("world_model"))?;
        m.ppo = Ppo::load(&path.join("policy"), device)?;
        m.counters = counters;
        Ok(m)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
