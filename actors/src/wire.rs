//! What a simulated robot puts on the wire: its [`RobotSpec`] (layouts, rates, URDF
//! digest) and its control steps as [`TransitionBatch`] columns. Every producer of
//! transitions (the actor process, `rwm collect`, the learner's tests) builds them here.
use rwm_protocol::{RobotSpec, TransitionBatch, VectorField, VectorLayout};

use crate::{Robot, StepBatch};

/// The spec an actor publishes for its robot.
pub fn spec_of(robot: &dyn Robot, actor_id: &str) -> RobotSpec {
    let info = robot.info();
    let layout = |l: &crate::task::Layout| VectorLayout {
        fields: l
            .fields
            .iter()
            .map(|f| VectorField {
                name: f.name.clone(),
                offset: f.offset as u32,
                size: f.size as u32,
                unit: f.unit.clone(),
            })
            .collect(),
        dim: l.dim as u32,
    };
    let ls = &info.layouts;
    RobotSpec {
        protocol_version: rwm_protocol::PROTOCOL_VERSION,
        actor_id: actor_id.to_owned(),
        robot: info.robot.clone(),
        task: info.task.clone(),
        urdf_digest: info.urdf_digest.clone(),
        dt: info.dt,
        substeps: info.substeps as u32,
        observation: Some(layout(&ls.observation)),
        action: Some(layout(&ls.action)),
        privileged: Some(layout(&ls.privileged)),
        policy_observation: Some(layout(&ls.policy_observation)),
        num_envs: info.num_envs as u32,
        episode_steps: info.episode_steps as u32,
        contact_indices: ls.contact_indices.iter().map(|&i| i as u32).collect(),
        command: Some(layout(&ls.command)),
    }
}

/// Appends one control step's columns to a batch under construction.
pub fn append_step(batch: &mut TransitionBatch, step: &StepBatch) {
    batch.count += step.len() as u32;
    batch.env.extend_from_slice(&step.env);
    batch.episode.extend_from_slice(&step.episode);
    batch.step.extend_from_slice(&step.step);
    batch.obs.extend_from_slice(&step.obs);
    batch.action.extend_from_slice(&step.action);
    batch.reward.extend_from_slice(&step.reward);
    batch.next_obs.extend_from_slice(&step.next_obs);
    batch.next_privileged.extend_from_slice(&step.next_privileged);
    batch.terminated.extend_from_slice(&step.terminated);
    batch.truncated.extend_from_slice(&step.truncated);
    batch.command.extend_from_slice(&step.command);
}
