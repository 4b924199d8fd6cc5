//! MOPO-PPO: a policy learned inside a fixed world model from recorded data alone, the
//! offline setting of RWM-U (Li, Krause, Hutter, arXiv 2504.16680, section IV; MOPO, Yu et
//! al. 2020). It is paper Algorithm 1's steps 3-5 without step 1: no robot runs the policy
//! while it learns, and p, trained on the recording beforehand, stays as it is.
//!
//! Each iteration: start histories from the recording (D), one imagined rollout of pi in p
//! (`rwm_imaginer::Imagination`, reward r - lambda u with u the ensemble's disagreement,
//! optionally only above u's level on the data, episodes stopped where u leaves the data's
//! range), one PPO update. The caller sees every iteration and may stop the loop; the
//! true simulator plays no part here.
use std::ops::ControlFlow;
use std::time::Instant;

use anyhow::Context;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rwm_actors::Task;
use rwm_imaginer::{Imagination, ImaginationConfig, ImaginationStats};

use crate::ppo::UpdateStats;
use crate::runner::Mbpo;

/// Settings of the policy stage.
#[derive(Debug, Clone)]
pub struct OfflineConfig {
    /// Imagined environments per rollout.
    pub envs: usize,
    /// How each rollout is imagined (steps T, horizon, penalty, early stop).
    pub imagination: ImaginationConfig,
    /// PPO updates at most.
    pub iterations: u64,
    /// Wall-time budget in seconds (the loop stops at the first of this and `iterations`).
    pub budget_s: f64,
    /// Seed of the choice of start histories.
    pub seed: u64,
    /// Imagined episodes go on from one rollout to the next (false: every rollout starts
    /// afresh from real histories).
    pub persistent: bool,
}

/// One iteration of the policy stage, as the caller sees it.
#[derive(Debug, Clone)]
pub struct OfflineIteration {
    /// 1-based.
    pub iteration: u64,
    /// Seconds since the stage started.
    pub wall_s: f64,
    /// Imagined transitions so far.
    pub imagined_transitions: u64,
    /// The rollout of this iteration.
    pub imagination: ImaginationStats,
    /// The PPO update it made.
    pub update: UpdateStats,
    /// Rollouts so far that the learner's checks refused (and that made no update).
    pub refused_rollouts: u64,
}

/// Refused rollouts in a row after which the stage stops: the policy or p has diverged.
const MAX_REFUSED_IN_A_ROW: u64 = 20;

/// Trains `mbpo`'s policy in its world model on start histories from its replay buffer
/// (the recording), rewarded by `task`, calling `on_iteration` after each PPO update;
/// returns the iterations made. `mbpo` needs a trained world model and enough data for a
/// start history.
pub fn train_policy_in_model(
    mbpo: &mut Mbpo,
    task: &dyn Task,
    cfg: &OfflineConfig,
    on_iteration: &mut dyn FnMut(&Mbpo, &OfflineIteration) -> anyhow::Result<ControlFlow<()>>,
) -> anyhow::Result<u64> {
    anyhow::ensure!(cfg.envs > 0, "the policy stage needs at least one imagined environment");
    anyhow::ensure!(cfg.imagination.steps > 0, "an imagined rollout needs at least one step");
    let history = mbpo.config().world_model.history;
    // One imagination, as the learner's own: every update waits for its rollout.
    mbpo.set_live_imaginers(1);
    let _ = mbpo.publish_policy()?;
    let mut imagination = Imagination::new(cfg.envs);
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let started = Instant::now();
    let (mut iteration, mut imagined, mut refused, mut in_a_row) = (0u64, 0u64, 0u64, 0u64);
    while iteration < cfg.iterations && started.elapsed().as_secs_f64() < cfg.budget_s {
        if !cfg.persistent {
            imagination.reset();
        }
        let contexts = mbpo.contexts(imagination.histories_wanted(), history)?;
        let (mut rollout, stats) = imagination.rollout(
            mbpo.trainer().model(),
            mbpo.ppo().policy(),
            task,
            &contexts,
            &cfg.imagination,
            &mut rng,
        )?;
        rollout.policy_version = mbpo.counters().policy_version;
        imagined += stats.steps as u64;
        // The learner's checks of an imaginer's rollout hold here too: one whose values the
        // critic does not bound (an imagined state far off the data) makes no update.
        let verdict = mbpo.add_rollout(rollout);
        if !matches!(verdict, crate::runner::RolloutVerdict::Accepted) {
            (refused, in_a_row) = (refused + 1, in_a_row + 1);
            tracing::warn!(?verdict, detail = ?mbpo.last_refusal(), refused, "an imagined rollout refused; imagining the next");
            anyhow::ensure!(
                in_a_row < MAX_REFUSED_IN_A_ROW,
                "{in_a_row} imagined rollouts in a row refused (last: {verdict:?}): the policy or the world model diverged"
            );
            continue;
        }
        in_a_row = 0;
        let Some((update, _)) = mbpo.update_policy()? else {
            anyhow::bail!("no PPO update after a rollout of the current policy");
        };
        let _ = mbpo.publish_policy()?;
        iteration += 1;
        let report = OfflineIteration {
            iteration,
            wall_s: started.elapsed().as_secs_f64(),
            imagined_transitions: imagined,
            imagination: stats,
            update,
            refused_rollouts: refused,
        };
        if on_iteration(mbpo, &report).context("after a policy update")?.is_break() {
            break;
        }
    }
    Ok(iteration)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use rwm_actors::{robot_by_name, Robot, StepBatch};
    use rwm_protocol::spec::spec_digest;
    use rwm_protocol::TransitionBatch;

    use super::*;
    use crate::runner::MbpoConfig;
    use crate::world_model_training::TrainConfig;

    /// A small core with p trained a few steps on swinging pendulum transitions.
    fn trained_core() -> (Mbpo, Box<dyn Task>) {
        tch::manual_seed(0);
        let mut env = robot_by_name("pendulum", None, 8, 0).unwrap();
        let spec = rwm_actors::spec_of(&env, "rec");
        let cfg = MbpoConfig {
            world_model: TrainConfig { history: 8, forecast: 4, batch: 16, lr: 1e-3, ..TrainConfig::default() },
            gru_hidden: 16,
            head_hidden: 16,
            policy_hidden: vec![16, 16],
            min_transitions: 600,
            ensemble: 3,
            ..MbpoConfig::default()
        };
        let mut mbpo = Mbpo::new(cfg, &spec, tch::Device::Cpu).unwrap();
        let mut batch = TransitionBatch {
            protocol_version: rwm_protocol::PROTOCOL_VERSION,
            actor_id: "rec".into(),
            spec_digest: spec_digest(&spec),
            ..Default::default()
        };
        let mut rows = StepBatch::new(&env.info().layouts);
        for t in 0..120 {
            let actions: Vec<f32> = (0..8).map(|e| ((t as f32) * 0.1 + e as f32).sin()).collect();
            rows.clear();
            env.step(&actions, &mut rows).unwrap();
            rows.append_to(&mut batch);
        }
        mbpo.add_transitions(&batch).unwrap();
        mbpo.prepare_model_training().unwrap();
        for _ in 0..5 {
            mbpo.train_world_model().unwrap().unwrap();
        }
        mbpo.publish_model().unwrap();
        (mbpo, rwm_actors::task_by_name("pendulum_swingup").unwrap())
    }

    #[test]
    fn each_iteration_is_one_imagined_rollout_and_one_update_and_the_caller_may_stop() {
        tch::set_num_threads(1);
        let (mut mbpo, task) = trained_core();
        let imagination =
            ImaginationConfig { steps: 6, uncertainty_penalty: 1.0, uncertainty_relative: true, ..Default::default() };
        let cfg = OfflineConfig { envs: 8, imagination, iterations: 4, budget_s: 600.0, seed: 1, persistent: true };
        let mut seen = Vec::new();
        let made = train_policy_in_model(&mut mbpo, task.as_ref(), &cfg, &mut |core, it| {
            seen.push((it.iteration, it.imagined_transitions, core.counters().policy_version));
            assert!(it.imagination.mean_uncertainty > 0.0, "3 heads disagree somewhere");
            Ok(ControlFlow::Continue(()))
        })
        .unwrap();
        assert_eq!(made, 4);
        // 8 environments x 6 steps per rollout; each update publishes a new policy version.
        let versions: Vec<u64> = seen.iter().map(|s| s.2).collect();
        assert_eq!(seen.iter().map(|s| (s.0, s.1)).collect::<Vec<_>>(), vec![(1, 48), (2, 96), (3, 144), (4, 192)]);
        assert!(versions.windows(2).all(|w| w[1] == w[0] + 1), "{versions:?}");

        let stop = OfflineConfig { iterations: 100, ..cfg };
        let made = train_policy_in_model(&mut mbpo, task.as_ref(), &stop, &mut |_, it| {
            Ok(if it.iteration == 2 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) })
        })
        .unwrap();
        assert_eq!(made, 2);
    }
}
