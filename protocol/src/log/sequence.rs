//! Per-actor sequence tracking: every batch exactly once, gaps visible.
//!
//! A batch is identified by (actor, epoch, seq): an actor process numbers its batches
//! 0, 1, 2, ... within its epoch (its start time), so a restarted actor with the same id
//! is a new sequence, not a stream of duplicates. Two epochs of one actor that interleave
//! are two processes using one id: both are kept, and the actor is flagged
//! ([`ActorSequence::shared`]). Within an epoch, actors number their batches 0, 1, 2, ... A batch whose number was already seen
//! is a duplicate (dropped, counted); a jump forward is a gap of that many missing
//! batches (counted; the batch itself is kept). A jump beyond [`MAX_SEQ_JUMP`] is not
//! believed: one forged batch numbered 10^12 would otherwise make every later batch of that
//! actor look like a duplicate.
use std::collections::BTreeMap;

/// The largest forward jump of an actor's sequence number that is taken as a gap (2^24
/// batches: 4.6 hours of an actor sending 1,000 batches/s, also as the first number a
/// recorder sees of an actor that started long before it).
pub const MAX_SEQ_JUMP: u64 = 1 << 24;

/// What to do with a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The next batch in order: write it.
    InOrder,
    /// A jump forward: `missing` batches never arrived; write this one.
    Gap {
        /// How many batches are missing before this one.
        missing: u64,
    },
    /// Seen before (or older than what was seen): do not write it again.
    Duplicate,
    /// A jump of more than [`MAX_SEQ_JUMP`]: a forged or corrupted number; drop it and
    /// keep expecting the next one.
    Implausible {
        /// How far ahead of the expected number it was.
        jump: u64,
    },
}

/// Sequence state of one actor.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ActorSequence {
    /// The sequence number expected next (= batches accounted for).
    pub next: u64,
    /// Batches written.
    pub written: u64,
    /// Transitions written.
    pub transitions: u64,
    /// Batches missing so far.
    pub missing: u64,
    /// Duplicates dropped.
    pub duplicates: u64,
    /// Two epochs of this actor interleaved: two processes send under one id.
    pub shared: bool,
}

/// Sequence state of every actor.
#[derive(Debug, Clone, Default)]
pub struct Sequences {
    /// (actor, epoch) -> its sequence.
    epochs: BTreeMap<(String, u64), ActorSequence>,
    /// Actor -> the sums over its epochs; `next` is its newest epoch's.
    actors: BTreeMap<String, ActorSequence>,
    /// Actor -> its newest epoch.
    newest: BTreeMap<String, u64>,
}

impl Sequences {
    /// Classifies batch `seq` of `actor`'s `epoch` carrying `count` transitions, and
    /// updates the counts.
    pub fn observe(&mut self, actor: &str, epoch: u64, seq: u64, count: u64) -> Verdict {
        let s = self.epochs.entry((actor.to_owned(), epoch)).or_default();
        if seq < s.next {
            s.duplicates += 1;
            self.actors.entry(actor.to_owned()).or_default().duplicates += 1;
            return Verdict::Duplicate;
        }
        let missing = seq - s.next;
        if missing > MAX_SEQ_JUMP {
            return Verdict::Implausible { jump: missing };
        }
        s.next = seq + 1;
        s.written += 1;
        s.transitions += count;
        s.missing += missing;
        let next = s.next;
        let newest = self.newest.entry(actor.to_owned()).or_insert(epoch);
        let a = self.actors.entry(actor.to_owned()).or_default();
        if epoch > *newest {
            *newest = epoch;
        } else if epoch < *newest {
            // An older epoch still sending after a newer one started: two processes, one id.
            a.shared = true;
        }
        if epoch == *newest {
            a.next = next;
        }
        a.written += 1;
        a.transitions += count;
        a.missing += missing;
        if missing == 0 {
            Verdict::InOrder
        } else {
            Verdict::Gap { missing }
        }
    }

    /// Total missing batches over all actors.
    pub fn missing(&self) -> u64 {
        self.actors.values().map(|s| s.missing).sum()
    }

    /// Total duplicates over all actors.
    pub fn duplicates(&self) -> u64 {
        self.actors.values().map(|s| s.duplicates).sum()
    }

    /// Total transitions written.
    pub fn transitions(&self) -> u64 {
        self.actors.values().map(|s| s.transitions).sum()
    }

    /// Per-actor state, summed over its epochs (`next`: its newest epoch's).
    pub fn actors(&self) -> &BTreeMap<String, ActorSequence> {
        &self.actors
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_order_gap_and_duplicate_are_told_apart() {
        let mut s = Sequences::default();
        assert_eq!(s.observe("a", 0, 0, 10), Verdict::InOrder);
        assert_eq!(s.observe("a", 0, 1, 10), Verdict::InOrder);
        assert_eq!(s.observe("b", 0, 0, 5), Verdict::InOrder);
        assert_eq!(s.observe("a", 0, 1, 10), Verdict::Duplicate);
        assert_eq!(s.observe("a", 0, 4, 10), Verdict::Gap { missing: 2 });
        assert_eq!(s.observe("a", 0, 3, 10), Verdict::Duplicate);
        assert_eq!(s.missing(), 2);
        assert_eq!(s.duplicates(), 2);
        assert_eq!(s.transitions(), 35);
        assert_eq!(s.actors()["a"].next, 5);
        assert_eq!(s.actors()["a"].written, 3);
    }

    /// A forged far-ahead number is dropped, and the actor's real batches go on in order.
    #[test]
    fn an_implausible_jump_does_not_swallow_the_batches_after_it() {
        let mut s = Sequences::default();
        assert_eq!(s.observe("a", 0, 0, 1), Verdict::InOrder);
        assert_eq!(s.observe("a", 0, 1_000_000_000_000, 1), Verdict::Implausible { jump: 1_000_000_000_000 - 1 });
        assert_eq!(s.observe("a", 0, 1, 1), Verdict::InOrder);
        assert!(matches!(s.observe("b", 0, u64::MAX, 1), Verdict::Implausible { .. }), "nor as an actor's first batch");
        assert_eq!(s.observe("b", 0, 0, 1), Verdict::InOrder);
        assert_eq!(
            s.observe("c", 0, MAX_SEQ_JUMP, 1),
            Verdict::Gap { missing: MAX_SEQ_JUMP },
            "a late joiner's first batch"
        );
    }

    /// A restarted actor (a new epoch) numbers from 0 again and is kept; an old epoch that
    /// goes on sending after it flags the id as shared.
    #[test]
    fn a_new_epoch_starts_a_new_sequence() {
        let mut s = Sequences::default();
        for seq in 0..3 {
            assert_eq!(s.observe("a", 100, seq, 1), Verdict::InOrder);
        }
        assert_eq!(s.observe("a", 200, 0, 1), Verdict::InOrder, "the restart's first batch is no duplicate");
        assert_eq!(s.observe("a", 200, 1, 1), Verdict::InOrder);
        assert_eq!((s.actors()["a"].next, s.actors()["a"].written, s.actors()["a"].shared), (2, 5, false));
        assert_eq!(s.observe("a", 100, 3, 1), Verdict::InOrder, "both processes are kept");
        assert!(s.actors()["a"].shared);
        assert_eq!(s.actors()["a"].next, 2, "progress follows the newest epoch");
        assert_eq!(s.observe("a", 200, 1, 1), Verdict::Duplicate);
    }
}
