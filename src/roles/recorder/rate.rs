//! The recorder's bound on each actor's rate: a token bucket per actor id.
//!
//! One actor sending flat out would otherwise fill the recorder's disk and queue and
//! crowd out the others. A batch over its actor's bound is refused *unconfirmed*: the
//! actor keeps it (at-least-once delivery) and resends it once its confirmations stall,
//! so nothing is lost and the flooding actor is slowed down to the bound, while every
//! other actor's batches go on being recorded at their own rate. Once a batch of an actor
//! that resends is refused, its later batches are refused too until it comes back (or
//! [`HOLD_FOR`] passes), so that what is on disk of each actor stays a contiguous prefix:
//! no gap is counted for a batch that is only waiting at its actor. An actor that does not
//! resend (its batches never carry `acked`) loses only the batches refused over the bound.
use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};

use anyhow::bail;

/// How long an actor id with no batch is remembered; by then its bucket would be full
/// again, so forgetting it changes nothing for an actor that comes back.
const FORGET_AFTER: Duration = Duration::from_secs(60);

/// The most actor ids whose rate is tracked (forged ids on a loopback cluster are free):
/// beyond it, the id heard from longest ago is forgotten.
const MAX_TRACKED: usize = 1024;

/// The most actor ids whose refusals the summary names; the refusals of ids beyond it
/// are counted together.
const MAX_NAMED: usize = 1024;

/// How long a refused batch holds back its actor's later ones: an actor that resends
/// does so within its resend period (3 s) and a little more; one that never resends
/// (a client without at-least-once delivery) would otherwise be refused forever.
pub(crate) const HOLD_FOR: Duration = Duration::from_secs(10);

/// For how long after its last refused batch an actor is told, in the recorder's
/// progress reply, that it is over the bound (it polls every 200 ms).
const NOTICE_FOR: Duration = Duration::from_secs(10);

/// An actor's bound: `per_s` transitions per second on average, up to `burst` at once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RateBound {
    pub(crate) per_s: f64,
    pub(crate) burst: f64,
}

impl RateBound {
    /// The bound of `per_s` transitions/s with a burst of `burst_s` seconds of it; `None`
    /// for `per_s` 0 (no bound). `rate_name` and `burst_name` name the settings in an error.
    pub(crate) fn new(per_s: u64, burst_s: f64, rate_name: &str, burst_name: &str) -> anyhow::Result<Option<Self>> {
        if per_s == 0 {
            return Ok(None);
        }
        if !(burst_s.is_finite() && burst_s > 0.0) {
            bail!(
                "{burst_name} is {burst_s}: it must be a number of seconds above 0, e.g. 5 (the burst an actor \
                 may send at once is that many seconds of {rate_name}, {per_s} transitions/s)"
            );
        }
        // A batch of up to a whole bucket always fits (see `ActorRates::admit`), so a small
        // burst never locks an actor out.
        Ok(Some(Self { per_s: per_s as f64, burst: (per_s as f64 * burst_s).max(1.0) }))
    }
}

/// What to do with a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Admit {
    /// Within the bound: write it.
    Take,
    /// Over the bound: do not write or confirm it. `first`: the first refusal of this
    /// actor id, to be logged.
    Refuse { first: bool },
}

/// A batch refused earlier that the actor's later batches wait behind.
#[derive(Debug, Clone, Copy)]
struct Hold {
    epoch: u64,
    seq: u64,
    since: Instant,
}

/// One actor's bucket.
#[derive(Debug)]
struct Bucket {
    tokens: f64,
    /// When `tokens` was last brought up to date.
    at: Instant,
    seen: Instant,
    hold: Option<Hold>,
    last_refused: Option<Instant>,
    /// Its batches carry `acked`: it takes up confirmations, so it resends what is refused.
    resends: bool,
}

/// Refusals of one actor id (or of every id beyond [`MAX_NAMED`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Refusals {
    pub(crate) batches: u64,
    pub(crate) transitions: u64,
}

/// The buckets of every actor heard from lately, and the refusals so far.
#[derive(Debug)]
pub(crate) struct ActorRates {
    bound: Option<RateBound>,
    buckets: HashMap<String, Bucket>,
    refused: BTreeMap<String, Refusals>,
    /// Refusals of the ids beyond [`MAX_NAMED`].
    others: Refusals,
    forgotten: u64,
    last_prune: Option<Instant>,
}

impl ActorRates {
    /// The buckets of `bound`; `None` admits everything.
    pub(crate) fn new(bound: Option<RateBound>) -> Self {
        Self {
            bound,
            buckets: HashMap::new(),
            refused: BTreeMap::new(),
            others: Refusals::default(),
            forgotten: 0,
            last_prune: None,
        }
    }

    /// The bound, if any.
    pub(crate) fn bound(&self) -> Option<RateBound> {
        self.bound
    }

    /// Whether batch `seq` of `actor`'s `epoch`, `count` transitions, whose sender says
    /// every batch below `acked` is on disk somewhere (0: it says nothing, and may not
    /// resend), fits the bound at `now`; a batch taken spends its transitions. Only batches that would be written are to be asked
    /// about (not duplicates), so a resent copy of a written batch costs nothing.
    pub(crate) fn admit(&mut self, actor: &str, epoch: u64, seq: u64, count: u64, acked: u64, now: Instant) -> Admit {
        let Some(bound) = self.bound else { return Admit::Take };
        self.prune(now);
        if !self.buckets.contains_key(actor) && self.buckets.len() >= MAX_TRACKED {
            if let Some(oldest) = self.buckets.iter().min_by_key(|(_, b)| b.seen).map(|(id, _)| id.clone()) {
                self.buckets.remove(&oldest);
                self.forgotten += 1;
            }
        }
        let b = self.buckets.entry(actor.to_owned()).or_insert_with(|| Bucket {
            tokens: bound.burst,
            at: now,
            seen: now,
            hold: None,
            last_refused: None,
            resends: false,
        });
        b.seen = now;
        b.resends |= acked > 0;
        b.tokens = (b.tokens + bound.per_s * now.saturating_duration_since(b.at).as_secs_f64()).min(bound.burst);
        b.at = now;
        // The held batch is on disk at another recorder, or its actor does not resend.
        if b.hold
            .is_some_and(|h| (h.epoch == epoch && acked > h.seq) || now.saturating_duration_since(h.since) >= HOLD_FOR)
        {
            b.hold = None;
        }
        let behind = b.hold.is_some_and(|h| h.epoch == epoch && seq > h.seq);
        // A batch larger than the whole bucket goes in once the bucket is full, and the
        // bucket then refills from below 0: the average stays within the bound.
        if !behind && b.tokens >= (count as f64).min(bound.burst) {
            b.tokens -= count as f64;
            if b.hold.is_some_and(|h| h.epoch == epoch && h.seq == seq) {
                b.hold = None;
            }
            return Admit::Take;
        }
        b.last_refused = Some(now);
        match &mut b.hold {
            // Its later batches would be lost with this one: take them as they fit.
            _ if !b.resends => {}
            // The held batch itself, resent and refused again: its actor does resend.
            Some(h) if h.epoch == epoch && h.seq == seq => h.since = now,
            Some(h) if h.epoch == epoch && h.seq < seq => {}
            hold => *hold = Some(Hold { epoch, seq, since: now }),
        }
        let first = !self.refused.contains_key(actor) && self.refused.len() < MAX_NAMED;
        let r = match self.refused.get_mut(actor) {
            Some(r) => r,
            None if first => self.refused.entry(actor.to_owned()).or_default(),
            None => &mut self.others,
        };
        r.batches += 1;
        r.transitions += count;
        Admit::Refuse { first }
    }

    /// Forgets the buckets of actors not heard from for [`FORGET_AFTER`], at most once a second.
    fn prune(&mut self, now: Instant) {
        if self.last_prune.is_some_and(|t| now.saturating_duration_since(t) < Duration::from_secs(1)) {
            return;
        }
        self.last_prune = Some(now);
        let before = self.buckets.len();
        self.buckets.retain(|_, b| now.saturating_duration_since(b.seen) < FORGET_AFTER);
        self.forgotten += (before - self.buckets.len()) as u64;
    }

    /// The actors refused within the last [`NOTICE_FOR`]: those to be told they are over the bound.
    pub(crate) fn over_bound(&self, now: Instant) -> impl Iterator<Item = &str> {
        self.buckets
            .iter()
            .filter(move |(_, b)| b.last_refused.is_some_and(|t| now.saturating_duration_since(t) < NOTICE_FOR))
            .map(|(id, _)| id.as_str())
    }

    /// Batches refused so far, over all actors.
    pub(crate) fn refused_batches(&self) -> u64 {
        self.refused.values().map(|r| r.batches).sum::<u64>() + self.others.batches
    }

    /// The bound and what it refused, for the recorder's summary (`null` without a bound).
    pub(crate) fn summary(&self) -> serde_json::Value {
        let Some(bound) = self.bound else { return serde_json::Value::Null };
        let refused: serde_json::Map<_, _> = self
            .refused
            .iter()
            .map(|(id, r)| (id.clone(), serde_json::json!({"batches": r.batches, "transitions": r.transitions})))
            .collect();
        serde_json::json!({
            "transitions_per_s": bound.per_s,
            "burst": bound.burst,
            "refused_batches": self.refused_batches(),
            "refused": refused,
            "refused_other_actors": {"batches": self.others.batches, "transitions": self.others.transitions},
            "actors_tracked": self.buckets.len(),
            "actors_forgotten": self.forgotten,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn rates(per_s: u64, burst_s: f64) -> ActorRates {
        ActorRates::new(RateBound::new(per_s, burst_s, "--max-actor-rate", "--actor-burst-s").unwrap())
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    /// The burst goes in at once, then the bucket refills at the rate; other actors have
    /// their own buckets.
    #[test]
    fn the_burst_then_the_rate() {
        let t0 = Instant::now();
        let mut r = rates(100, 2.0);
        for seq in 0..20 {
            assert_eq!(r.admit("a", 1, seq, 10, 0, t0), Admit::Take, "seq {seq}: within the burst of 200");
        }
        assert_eq!(r.admit("a", 1, 20, 10, 0, t0), Admit::Refuse { first: true });
        assert_eq!(r.admit("b", 1, 0, 10, 0, t0), Admit::Take, "another actor is not bounded by a's rate");
        // 100 ms later there are 10 tokens again: batch 20 comes back and is taken.
        assert_eq!(r.admit("a", 1, 20, 10, 0, ms(t0, 100)), Admit::Take);
        assert_eq!(r.admit("a", 1, 21, 10, 0, ms(t0, 100)), Admit::Refuse { first: false }, "logged once");
        assert_eq!(r.refused_batches(), 2);
        assert_eq!(r.over_bound(ms(t0, 100)).collect::<Vec<_>>(), vec!["a"]);
        assert_eq!(r.over_bound(ms(t0, 100) + NOTICE_FOR).count(), 0, "told only while refused");
    }

    /// Over a long run the transitions taken are at most the burst plus the rate times the time.
    #[test]
    fn the_average_stays_within_the_bound() {
        let t0 = Instant::now();
        let mut r = rates(1000, 1.0);
        let (mut taken, mut seq) = (0u64, 0u64);
        // A flooder offering 64 transitions every ms (64,000/s) for 10 s, resending as it is refused.
        for t in 0..10_000 {
            if r.admit("f", 1, seq, 64, 0, ms(t0, t)) == Admit::Take {
                taken += 64;
                seq += 1;
            }
        }
        assert!(taken <= 1000 + 1000 * 10, "{taken}");
        assert!(taken >= 1000 * 10 - 64, "refused only above the bound: {taken}");
    }

    /// After a refusal the actor's later batches wait behind the refused one, so its
    /// recording stays contiguous; the hold ends when that batch is taken, when the actor
    /// says it is on disk elsewhere, or after HOLD_FOR (an actor that never resends).
    #[test]
    fn later_batches_wait_behind_a_refused_one() {
        let t0 = Instant::now();
        let mut r = rates(100, 1.0);
        assert_eq!(r.admit("a", 1, 0, 100, 1, t0), Admit::Take);
        assert_eq!(r.admit("a", 1, 1, 50, 1, t0), Admit::Refuse { first: true });
        assert!(matches!(r.admit("a", 1, 2, 1, 1, ms(t0, 900)), Admit::Refuse { .. }), "behind batch 1");
        assert_eq!(r.admit("a", 2, 0, 1, 1, ms(t0, 900)), Admit::Take, "another epoch (process) is not held");
        assert_eq!(r.admit("a", 1, 1, 50, 1, ms(t0, 900)), Admit::Take, "batch 1 resent");
        assert_eq!(r.admit("a", 1, 2, 1, 1, ms(t0, 900)), Admit::Take, "then the next");

        // Confirmed by another recorder: `acked` passes the held batch.
        let mut r = rates(100, 1.0);
        assert_eq!(r.admit("a", 1, 0, 100, 1, t0), Admit::Take);
        assert!(matches!(r.admit("a", 1, 1, 50, 1, t0), Admit::Refuse { .. }));
        assert_eq!(r.admit("a", 1, 2, 50, 2, ms(t0, 600)), Admit::Take);

        // Never resent.
        let mut r = rates(100, 1.0);
        assert_eq!(r.admit("a", 1, 0, 100, 1, t0), Admit::Take);
        assert!(matches!(r.admit("a", 1, 1, 50, 1, t0), Admit::Refuse { .. }));
        assert!(matches!(r.admit("a", 1, 5, 50, 1, ms(t0, 5000)), Admit::Refuse { .. }));
        assert_eq!(r.admit("a", 1, 6, 50, 1, t0 + HOLD_FOR), Admit::Take);

        // A sender that takes up no confirmations (acked 0) would lose every batch behind
        // the hold: only the refused one is lost, the next is taken once it fits.
        let mut r = rates(100, 1.0);
        assert_eq!(r.admit("a", 1, 0, 100, 0, t0), Admit::Take);
        assert!(matches!(r.admit("a", 1, 1, 50, 0, t0), Admit::Refuse { .. }));
        assert_eq!(r.admit("a", 1, 2, 50, 0, ms(t0, 600)), Admit::Take);
    }

    /// A batch larger than the whole burst is taken once the bucket is full, not refused forever.
    #[test]
    fn a_batch_above_the_burst_still_goes_in() {
        let t0 = Instant::now();
        let mut r = rates(10, 1.0);
        assert_eq!(r.admit("a", 1, 0, 500, 0, t0), Admit::Take);
        assert!(matches!(r.admit("a", 1, 1, 500, 0, ms(t0, 10_000)), Admit::Refuse { .. }), "500 tokens owed");
        assert_eq!(r.admit("a", 1, 1, 500, 0, ms(t0, 51_000)), Admit::Take);
    }

    /// No bound admits everything; a bad burst is refused naming the setting.
    #[test]
    fn zero_is_no_bound_and_a_bad_burst_is_named() {
        let mut r = ActorRates::new(None);
        assert_eq!(r.admit("a", 1, 0, u64::from(u32::MAX), 0, Instant::now()), Admit::Take);
        assert!(r.summary().is_null());
        let e = RateBound::new(100, 0.0, "`recorder.max_actor_rate`", "`recorder.actor_burst_s`").unwrap_err();
        assert!(e.to_string().contains("`recorder.actor_burst_s` is 0"), "{e}");
        assert!(RateBound::new(100, f64::NAN, "r", "b").is_err());
    }

    /// Ids are forgotten when silent, and at most MAX_TRACKED are tracked at once; refusals
    /// are named for MAX_NAMED ids and counted together beyond.
    #[test]
    fn the_state_is_bounded() {
        let t0 = Instant::now();
        let mut r = rates(1, 1.0);
        for i in 0..(MAX_TRACKED + 10) {
            let id = format!("a{i}");
            assert_eq!(r.admit(&id, 1, 0, 1, 0, ms(t0, i as u64)), Admit::Take);
            assert!(matches!(r.admit(&id, 1, 1, 1, 0, ms(t0, i as u64)), Admit::Refuse { .. }));
        }
        assert_eq!(r.buckets.len(), MAX_TRACKED);
        assert!(!r.buckets.contains_key("a0"), "the one heard from longest ago went first");
        assert_eq!(r.refused.len(), MAX_NAMED);
        assert_eq!(r.others.batches, 10);
        assert_eq!(r.refused_batches(), (MAX_TRACKED + 10) as u64);
        let later = ms(t0, 2000) + FORGET_AFTER;
        assert_eq!(r.admit("late", 1, 0, 1, 0, later), Admit::Take);
        assert_eq!(r.buckets.len(), 1, "the silent ones are forgotten");
        assert_eq!(r.summary()["actors_forgotten"], (MAX_TRACKED + 10) as u64);
    }
}
