//! Key expressions, all under `rwm/<cluster>/` (protocol/PROTOCOL.md, section 2).
//! Publishers and queryables use the concrete builders; subscribers use the `all_*`
//! wildcards.
use crate::error::KeyError;

/// The role of a process, the `<role>` in `alive/<role>/<id>` and `metrics/<role>/<id>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// Steps a robot (simulated or real) and publishes transitions.
    Actor,
    /// Replay, world model, PPO.
    Learner,
    /// Rolls the policy out inside the world model.
    Imaginer,
    /// Writes every transition to MCAP.
    Recorder,
    /// `rwm launch`: starts and supervises a local cluster.
    Launcher,
}

impl Role {
    /// Every role, in display order.
    pub const ALL: [Role; 5] = [Role::Launcher, Role::Learner, Role::Recorder, Role::Actor, Role::Imaginer];

    /// The name used in keys.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Actor => "actor",
            Role::Learner => "learner",
            Role::Imaginer => "imaginer",
            Role::Recorder => "recorder",
            Role::Launcher => "launcher",
        }
    }

    /// Parses a role name as used in keys.
    pub(crate) fn parse(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Checks that `value` can stand as one chunk of a key expression.
pub fn check_chunk(what: &'static str, value: &str) -> Result<(), KeyError> {
    let ok = !value.is_empty()
        && value.len() <= 64
        && value.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(KeyError { what, value: value.to_owned() })
    }
}

/// Builds every key of one cluster.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    /// Keys of cluster `cluster` (validated: letters, digits, '-', '_').
    pub fn new(cluster: &str) -> Result<Self, KeyError> {
        check_chunk("cluster", cluster)?;
        Ok(Keys { prefix: format!("rwm/{cluster}") })
    }

    /// `rwm/<cluster>`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// `actor/<id>/transitions`: an actor's transition batches.
    pub fn actor_transitions(&self, actor: &str) -> String {
        format!("{}/actor/{actor}/transitions", self.prefix)
    }
    /// Wildcard over every actor's transitions.
    pub fn all_actor_transitions(&self) -> String {
        format!("{}/actor/*/transitions", self.prefix)
    }
    /// `actor/<id>/spec`: an actor's robot and task spec (put once, and queryable).
    pub fn actor_spec(&self, actor: &str) -> String {
        format!("{}/actor/{actor}/spec", self.prefix)
    }
    /// Wildcard over every actor's spec.
    pub fn all_actor_specs(&self) -> String {
        format!("{}/actor/*/spec", self.prefix)
    }
    /// `cluster/spec`: the spec the cluster trains on, answered by the learner.
    pub fn cluster_spec(&self) -> String {
        format!("{}/cluster/spec", self.prefix)
    }
    /// `alive/<role>/<id>`: a process's liveliness token.
    pub fn alive(&self, role: Role, id: &str) -> String {
        format!("{}/alive/{role}/{id}", self.prefix)
    }
    /// Wildcard over every liveliness token.
    pub fn all_alive(&self) -> String {
        format!("{}/alive/**", self.prefix)
    }
    /// Wildcard over the liveliness tokens of one role.
    pub fn alive_of(&self, role: Role) -> String {
        format!("{}/alive/{role}/*", self.prefix)
    }
    /// `weights/policy`: versioned policy weights.
    pub fn policy_weights(&self) -> String {
        format!("{}/weights/policy", self.prefix)
    }
    /// `weights/world_model`: versioned world-model weights.
    pub fn world_model_weights(&self) -> String {
        format!("{}/weights/world_model", self.prefix)
    }
    /// `replay/contexts`: start histories for imagination (learner queryable).
    pub fn replay_contexts(&self) -> String {
        format!("{}/replay/contexts", self.prefix)
    }
    /// `imaginer/<id>/rollouts`: imagined trajectories.
    pub fn imaginer_rollouts(&self, imaginer: &str) -> String {
        format!("{}/imaginer/{imaginer}/rollouts", self.prefix)
    }
    /// Wildcard over every imaginer's rollouts.
    pub fn all_imaginer_rollouts(&self) -> String {
        format!("{}/imaginer/*/rollouts", self.prefix)
    }
    /// `recorder/<id>/progress`: queryable; JSON map actor id -> the prefix of its newest
    /// epoch's batches that is written and fsynced (every seq below it is on disk), so an
    /// actor can forget what is safe, resend what is not, and confirm before it exits.
    pub fn recorder_progress(&self, recorder: &str) -> String {
        format!("{}/recorder/{recorder}/progress", self.prefix)
    }
    /// Wildcard over every recorder's progress queryable.
    pub fn all_recorder_progress(&self) -> String {
        format!("{}/recorder/*/progress", self.prefix)
    }
    /// The entry `<actor>/rate_bound` of a recorder's progress map, there while that
    /// actor's batches are refused over the recorder's per-actor rate bound; its value is
    /// the bound in transitions/s. An actor id holds no `/`, so no actor is taken for it,
    /// and a reader that looks up only its own id is not disturbed by it.
    pub fn progress_rate_bound(actor: &str) -> String {
        format!("{actor}/rate_bound")
    }
    /// `metrics/<role>/<id>`: JSON scalars.
    pub fn metrics(&self, role: Role, id: &str) -> String {
        format!("{}/metrics/{role}/{id}", self.prefix)
    }
    /// Wildcard over every process's metrics.
    pub fn all_metrics(&self) -> String {
        format!("{}/metrics/**", self.prefix)
    }

    /// The `<id>` of `actor/<id>/...` keys, `None` for any other key.
    pub fn actor_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key.strip_prefix(self.prefix.as_str())?.strip_prefix("/actor/")?;
        rest.split('/').next()
    }
    /// `(role, id)` of an `alive/<role>/<id>` or `metrics/<role>/<id>` key.
    pub fn role_and_id<'k>(&self, key: &'k str) -> Option<(Role, &'k str)> {
        let rest = key.strip_prefix(self.prefix.as_str())?.strip_prefix('/')?;
        let mut parts = rest.split('/');
        let _kind = parts.next().filter(|k| *k == "alive" || *k == "metrics")?;
        let role = Role::parse(parts.next()?)?;
        let id = parts.next()?;
        parts.next().is_none().then_some((role, id))
    }
    /// The `<id>` of an `imaginer/<id>/rollouts` key.
    #[cfg(test)]
    pub(crate) fn imaginer_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key.strip_prefix(self.prefix.as_str())?.strip_prefix("/imaginer/")?;
        rest.split('/').next()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_through_their_parsers() {
        let k = Keys::new("lab-1").unwrap();
        assert_eq!(k.actor_transitions("a0"), "rwm/lab-1/actor/a0/transitions");
        assert_eq!(k.actor_of(&k.actor_transitions("a0")), Some("a0"));
        assert_eq!(k.actor_of(&k.actor_spec("x_1")), Some("x_1"));
        assert_eq!(k.role_and_id(&k.alive(Role::Recorder, "r")), Some((Role::Recorder, "r")));
        assert_eq!(k.role_and_id(&k.metrics(Role::Imaginer, "i3")), Some((Role::Imaginer, "i3")));
        assert_eq!(k.imaginer_of(&k.imaginer_rollouts("i3")), Some("i3"));
        assert_eq!(k.role_and_id("rwm/other/alive/actor/a"), None);
        assert_eq!(k.actor_of("rwm/lab-1/weights/policy"), None);
    }

    #[test]
    fn bad_names_are_refused_with_the_value() {
        for bad in ["", "a/b", "a*", "has space", "$x", &"x".repeat(65)] {
            let err = Keys::new(bad).unwrap_err();
            assert_eq!(err.value, bad);
            assert!(err.to_string().contains("cannot be part of a zenoh key"));
        }
    }
}
