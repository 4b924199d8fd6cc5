//! The robot/task spec: its digest, and the check that an actor fits a cluster.
//!
//! Two actors of one cluster may differ in their id and in how many environments
//! they step; everything else (robot, task, URDF, dt, vector layouts) must agree,
//! or their transitions cannot train one world model.
use sha2::{Digest, Sha256};

use crate::messages::{RobotSpec, VectorLayout};

/// SHA-256 (hex) of the parts of a spec that must agree across a cluster.
pub fn spec_digest(spec: &RobotSpec) -> String {
    let mut canonical = spec.clone();
    canonical.protocol_version = 0;
    canonical.actor_id.clear();
    canonical.num_envs = 0;
    let bytes = prost::Message::encode_to_vec(&canonical);
    hex(&Sha256::digest(bytes))
}

/// SHA-256 of arbitrary bytes as 64 lower-case hex characters (a URDF text's digest).
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The first difference between the cluster's spec and an actor's, as a sentence
/// naming the field and both values; `None` when the actor fits.
pub fn mismatch(cluster: &RobotSpec, actor: &RobotSpec) -> Option<String> {
    let differ = |what: &str, c: &dyn std::fmt::Debug, a: &dyn std::fmt::Debug| {
        Some(format!("{what}: the cluster runs {c:?}, actor {:?} has {a:?}", actor.actor_id))
    };
    if cluster.robot != actor.robot {
        return differ("robot", &cluster.robot, &actor.robot);
    }
    if cluster.task != actor.task {
        return differ("task", &cluster.task, &actor.task);
    }
    if cluster.urdf_digest != actor.urdf_digest {
        return differ("URDF digest (the robot's URDF file differs)", &cluster.urdf_digest, &actor.urdf_digest);
    }
    if cluster.dt != actor.dt {
        return differ("control dt [s]", &cluster.dt, &actor.dt);
    }
    if cluster.substeps != actor.substeps {
        return differ("physics substeps", &cluster.substeps, &actor.substeps);
    }
    if cluster.episode_steps != actor.episode_steps {
        return differ("episode length [steps]", &cluster.episode_steps, &actor.episode_steps);
    }
    for (what, c, a) in [
        ("observation layout", &cluster.observation, &actor.observation),
        ("action layout", &cluster.action, &actor.action),
        ("privileged layout", &cluster.privileged, &actor.privileged),
        ("policy observation layout", &cluster.policy_observation, &actor.policy_observation),
        ("command layout", &cluster.command, &actor.command),
    ] {
        if c != a {
            return differ(what, &describe(c.as_ref()), &describe(a.as_ref()));
        }
    }
    if cluster.contact_indices != actor.contact_indices {
        return differ("contact indices", &cluster.contact_indices, &actor.contact_indices);
    }
    if spec_digest(cluster) != spec_digest(actor) {
        return Some("the specs differ in a field this build does not name".to_owned());
    }
    None
}

fn describe(layout: Option<&VectorLayout>) -> String {
    match layout {
        None => "none".to_owned(),
        Some(l) => {
            let fields: Vec<String> = l.fields.iter().map(|f| format!("{}[{}]", f.name, f.size)).collect();
            format!("{} = {}", l.dim, fields.join(" "))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::VectorLayout;

    fn spec(id: &str, envs: u32) -> RobotSpec {
        RobotSpec {
            actor_id: id.into(),
            robot: "pendulum".into(),
            task: "pendulum_swingup".into(),
            dt: 0.02,
            num_envs: envs,
            observation: Some(VectorLayout::from_fields(&[("q", 1, "rad")])),
            ..Default::default()
        }
    }

    #[test]
    fn id_and_env_count_do_not_change_the_digest() {
        assert_eq!(spec_digest(&spec("a", 1)), spec_digest(&spec("b", 64)));
        assert_eq!(mismatch(&spec("a", 1), &spec("b", 64)), None);
    }

    #[test]
    fn a_mismatch_names_the_field_and_both_values() {
        let mut other = spec("b", 1);
        other.task = "cartpole_swingup".into();
        let msg = mismatch(&spec("a", 1), &other).unwrap();
        assert!(msg.contains("task") && msg.contains("pendulum_swingup") && msg.contains("cartpole_swingup"), "{msg}");
        assert_ne!(spec_digest(&spec("a", 1)), spec_digest(&other));

        let mut other = spec("b", 1);
        other.observation = Some(VectorLayout::from_fields(&[("q", 2, "rad")]));
        let msg = mismatch(&spec("a", 1), &other).unwrap();
        assert!(msg.contains("observation layout") && msg.contains("q[2]"), "{msg}");
    }
}
