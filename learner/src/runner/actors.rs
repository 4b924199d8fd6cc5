//! Per-actor checks at the learner (step 1 of Algorithm 1): which actor a batch is from,
//! and how many actors the learner keeps state for.
//!
//! A batch is the key's actor's: the access control of a TLS cluster lets an actor put
//! only on `actor/<its id>/transitions`, so the key names the sender and a payload that
//! names another actor is refused (it would splice rows into that actor's trajectories
//! in D). The learner keeps per-actor state (when each was last heard from, its open
//! episodes and share of D) for at most [`MAX_ACTORS`] ids at once; an actor is
//! forgotten when its liveliness token goes or after [`ACTOR_IDLE_S`] seconds of
//! silence, and its data stays in D among the departed actors'. Ids beyond the cap are
//! refused until one is forgotten, so forged ids cannot grow the learner's maps.
use std::collections::BTreeMap;

use serde::Serialize;

/// Most actor ids the learner keeps state for at once.
pub(crate) const MAX_ACTORS: usize = 256;
/// An actor silent this long (s) is forgotten (its data stays in D).
pub(crate) const ACTOR_IDLE_S: f64 = 60.0;
/// An actor heard from within this many seconds counts as active (`learner/actors`).
pub(crate) const ACTIVE_WINDOW_S: f64 = 5.0;

/// The `<id>` of an `.../actor/<id>/transitions` key; `None` for another key (a recorded
/// batch refilling D has none).
pub(crate) fn actor_of_key(key: &str) -> Option<&str> {
    let rest = key.strip_suffix("/transitions")?;
    let (before, id) = rest.rsplit_once('/')?;
    (before.ends_with("/actor") || before == "actor").then_some(id)
}

/// The `<id>` of an `.../imaginer/<id>/rollouts` key; any other key is its own id (a
/// caller that hands rollouts in directly names the imaginer).
pub(crate) fn imaginer_of_key(key: &str) -> &str {
    key.strip_suffix("/rollouts")
        .and_then(|rest| rest.rsplit_once('/'))
        .filter(|(before, _)| before.ends_with("/imaginer") || *before == "imaginer")
        .map_or(key, |(_, id)| id)
}

/// Why a transition batch was refused before its contents were looked at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum ActorRefusal {
    /// The payload's `actor_id` is not the key's actor.
    ActorId,
    /// A new actor while [`MAX_ACTORS`] are known.
    TooManyActors,
}

impl std::fmt::Display for ActorRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ActorRefusal::ActorId => "a transition batch whose actor_id is not its key's actor",
            ActorRefusal::TooManyActors => {
                "a transition batch from a new actor while the learner tracks its most actors"
            }
        })
    }
}

/// The actors the learner keeps state for, and when each was last heard from.
#[derive(Debug, Default)]
pub(crate) struct Roster {
    heard: BTreeMap<String, f64>,
    /// Batches refused, by reason (the learner's summary, `trust`).
    pub(crate) refused: BTreeMap<ActorRefusal, u64>,
    /// Actors forgotten (left or idle).
    pub(crate) forgotten: u64,
}

impl Roster {
    /// Whether a batch from `actor` may come in: a known actor, or room for a new one.
    pub(crate) fn check(&self, actor: &str) -> Result<(), ActorRefusal> {
        match self.heard.contains_key(actor) || self.heard.len() < MAX_ACTORS {
            true => Ok(()),
            false => Err(ActorRefusal::TooManyActors),
        }
    }

    /// `actor`'s batch came in at `now` (after [`Roster::check`]).
    pub(crate) fn hear(&mut self, actor: &str, now: f64) {
        match self.heard.get_mut(actor) {
            Some(t) => *t = t.max(now),
            None => {
                self.heard.insert(actor.to_owned(), now);
            }
        }
    }

    /// Counts a refusal.
    pub(crate) fn refuse(&mut self, why: ActorRefusal) {
        *self.refused.entry(why).or_default() += 1;
    }

    /// Forgets `actor`; whether it was known.
    pub(crate) fn forget(&mut self, actor: &str) -> bool {
        let known = self.heard.remove(actor).is_some();
        self.forgotten += u64::from(known);
        known
    }

    /// Forgets the actors silent for [`ACTOR_IDLE_S`] at `now` and returns them.
    pub(crate) fn forget_idle(&mut self, now: f64) -> Vec<String> {
        let idle: Vec<String> =
            self.heard.iter().filter(|(_, &t)| now - t > ACTOR_IDLE_S).map(|(a, _)| a.clone()).collect();
        for a in &idle {
            self.forget(a);
        }
        idle
    }

    /// Actors heard from within [`ACTIVE_WINDOW_S`] of `now`.
    pub(crate) fn active(&self, now: f64) -> usize {
        self.heard.values().filter(|&&t| now - t < ACTIVE_WINDOW_S).count()
    }

    /// Actors known now.
    pub(crate) fn len(&self) -> usize {
        self.heard.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_name_their_sender() {
        assert_eq!(actor_of_key("rwm/lab/actor/a0/transitions"), Some("a0"));
        assert_eq!(actor_of_key("rwm/lab/actor/a0/spec"), None);
        assert_eq!(actor_of_key("replay refill"), None);
        assert_eq!(imaginer_of_key("rwm/lab/imaginer/i3/rollouts"), "i3");
        assert_eq!(imaginer_of_key("i0"), "i0");
    }

    #[test]
    fn the_roster_is_capped_and_forgets_the_silent() {
        let mut r = Roster::default();
        for i in 0..MAX_ACTORS {
            r.check(&format!("a{i}")).unwrap();
            r.hear(&format!("a{i}"), 0.0);
        }
        assert_eq!(r.check("one-more"), Err(ActorRefusal::TooManyActors));
        assert!(r.check("a0").is_ok(), "a known actor is always heard");
        r.hear("a0", 100.0);
        r.hear("a1", 50.0);
        // At 100 s, the actors last heard more than 60 s before are forgotten.
        let idle = r.forget_idle(100.0);
        assert_eq!(idle.len(), MAX_ACTORS - 2);
        assert!(!idle.contains(&"a0".to_owned()) && !idle.contains(&"a1".to_owned()));
        assert_eq!(r.len(), 2);
        assert!(r.check("one-more").is_ok(), "room again");
        r.hear("one-more", 100.0);
        assert_eq!(r.active(100.0), 2);
        assert!(r.forget("one-more") && !r.forget("one-more"));
        assert_eq!(r.forgotten, MAX_ACTORS as u64 - 1);
    }
}
