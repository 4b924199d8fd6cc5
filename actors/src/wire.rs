//! A robot's [`RobotSpec`] (layouts, rates, URDF digest) as it goes on the wire: every
//! producer of transitions (the actor process, `rwm collect`, the learner's tests) and the
//! learner's cluster spec build it here. (The steps themselves go out through
//! [`crate::StepBatch::append_to`].)
use rwm_protocol::{RobotSpec, VectorField, VectorLayout};

use crate::Robot;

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
