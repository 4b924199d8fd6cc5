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
pub(crate) const MAX_SEQ_JUMP: u64 = 1 << 24;

/// What to do with a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The next batch in order: write it.
    InOrder,
    /// A jump forward: `missing` batches have not arrived (yet); write this one.
    Gap {
        /// How many batches are missing before this one.
        missing: u64,
    },
    /// A batch that was missing and is resent: write it, the hole closes.
    Filled,
    /// Seen before (or older than what was seen): do not write it again.
    Duplicate,
    /// A jump of more than [`MAX_SEQ_JUMP`]: a forged or corrupted number; drop it and
    /// keep expecting the next one.
    Implausible {
        /// How far ahead of the expected number it was.
        jump: u64,
    },
}

/// Sequence state of one actor (or of one epoch of it).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ActorSequence {
    /// One past the highest sequence number seen.
    pub(crate) next: u64,
    /// Batches written.
    pub written: u64,
    /// Transitions written.
    pub transitions: u64,
    /// Batches missing now (holes not filled by a resend and not acknowledged elsewhere).
    pub missing: u64,
    /// Duplicates dropped.
    pub(crate) duplicates: u64,
    /// Two epochs of this actor interleaved: two processes send under one id.
    pub shared: bool,
    /// The batches below this are all written (or acknowledged as on disk elsewhere): the
    /// progress a recorder reports for the actor's newest epoch.
    pub prefix: u64,
    /// Missing ranges `[start, end)` by start.
    holes: BTreeMap<u64, u64>,
}

impl ActorSequence {
    /// Removes `seq` from the holes; true if it was in one.
    fn fill(&mut self, seq: u64) -> bool {
        let Some((&start, &end)) = self.holes.range(..=seq).next_back() else { return false };
        if seq >= end {
            return false;
        }
        self.holes.remove(&start);
        if start < seq {
            self.holes.insert(start, seq);
        }
        if seq + 1 < end {
            self.holes.insert(seq + 1, end);
        }
        true
    }

    /// True if `seq` is in a hole (missing, so a copy of it would be written).
    fn in_hole(&self, seq: u64) -> bool {
        self.holes.range(..=seq).next_back().is_some_and(|(_, &end)| seq < end)
    }

    /// Forgets the holes below `acked` (the sender says they are on disk at some recorder);
    /// returns how many batches that was.
    fn forgive_below(&mut self, acked: u64) -> u64 {
        let mut forgiven = 0;
        while let Some((&start, &end)) = self.holes.iter().next() {
            if start >= acked {
                break;
            }
            self.holes.remove(&start);
            forgiven += end.min(acked) - start;
            if end > acked {
                self.holes.insert(acked, end);
            }
        }
        forgiven
    }

    fn update_prefix(&mut self) {
        self.prefix = self.holes.keys().next().copied().unwrap_or(self.next);
    }
}

/// Sequence state of every actor.
#[derive(Debug, Clone, Default)]
pub struct Sequences {
    /// (actor, epoch) -> its sequence.
    epochs: BTreeMap<(String, u64), ActorSequence>,
    /// Actor -> the sums over its epochs; `next` and `prefix` are its newest epoch's.
    actors: BTreeMap<String, ActorSequence>,
    /// Actor -> its newest epoch.
    newest: BTreeMap<String, u64>,
}

impl Sequences {
    /// Classifies batch `seq` of `actor`'s `epoch` carrying `count` transitions, whose
    /// sender says every batch below `acked` is on disk at some recorder, and updates the
    /// counts.
    pub fn observe(&mut self, actor: &str, epoch: u64, seq: u64, count: u64, acked: u64) -> Verdict {
        let s = self.epochs.entry((actor.to_owned(), epoch)).or_default();
        let a = self.actors.entry(actor.to_owned()).or_default();
        let verdict = if seq < s.next {
            if s.fill(seq) {
                s.missing -= 1;
                a.missing = a.missing.saturating_sub(1);
                Verdict::Filled
            } else {
                s.duplicates += 1;
                a.duplicates += 1;
                return Verdict::Duplicate;
            }
        } else {
            let missing = seq - s.next;
            if missing > MAX_SEQ_JUMP {
                return Verdict::Implausible { jump: missing };
            }
            if missing > 0 {
                s.holes.insert(s.next, seq);
            }
            s.next = seq + 1;
            s.missing += missing;
            a.missing += missing;
            if missing == 0 {
                Verdict::InOrder
            } else {
                Verdict::Gap { missing }
            }
        };
        let forgiven = s.forgive_below(acked);
        s.missing -= forgiven;
        a.missing = a.missing.saturating_sub(forgiven);
        s.written += 1;
        s.transitions += count;
        s.update_prefix();
        a.written += 1;
        a.transitions += count;
        let newest = self.newest.entry(actor.to_owned()).or_insert(epoch);
        if epoch > *newest {
            *newest = epoch;
        } else if epoch < *newest {
            // An older epoch still sending after a newer one started: two processes, one id.
            a.shared = true;
        }
        if epoch == *newest {
            (a.next, a.prefix) = (s.next, s.prefix);
        }
        verdict
    }

    /// What [`Sequences::observe`] would say of batch `seq` of `actor`'s `epoch`, counting
    /// nothing: a recorder that may refuse the batch for another reason (its actor's rate)
    /// asks first, so that a refused batch is not taken as seen and its resend is written.
    pub fn peek(&self, actor: &str, epoch: u64, seq: u64) -> Verdict {
        let (next, hole) = match self.epochs.get(&(actor.to_owned(), epoch)) {
            Some(s) => (s.next, s.in_hole(seq)),
            None => (0, false),
        };
        if seq < next {
            return if hole { Verdict::Filled } else { Verdict::Duplicate };
        }
        match seq - next {
            0 => Verdict::InOrder,
            jump if jump > MAX_SEQ_JUMP => Verdict::Implausible { jump },
            missing => Verdict::Gap { missing },
        }
    }

    /// Batches missing now over all actors.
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

    /// Per-actor state, summed over its epochs (`next`, `prefix`: its newest epoch's).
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
        assert_eq!(s.observe("a", 0, 0, 10, 0), Verdict::InOrder);
        assert_eq!(s.observe("a", 0, 1, 10, 0), Verdict::InOrder);
        assert_eq!(s.observe("b", 0, 0, 5, 0), Verdict::InOrder);
        assert_eq!(s.observe("a", 0, 1, 10, 0), Verdict::Duplicate);
        assert_eq!(s.observe("a", 0, 4, 10, 0), Verdict::Gap { missing: 2 });
        assert_eq!(s.observe("a", 0, 3, 10, 0), Verdict::Filled, "a resent missing batch closes its hole");
        assert_eq!(s.observe("a", 0, 3, 10, 0), Verdict::Duplicate);
        assert_eq!(s.missing(), 1);
        assert_eq!(s.duplicates(), 2);
        assert_eq!(s.transitions(), 45);
        assert_eq!(s.actors()["a"].next, 5);
        assert_eq!(s.actors()["a"].written, 4);
        assert_eq!(s.actors()["a"].prefix, 2, "batch 2 is still missing");
        assert_eq!(s.observe("a", 0, 2, 10, 0), Verdict::Filled);
        assert_eq!((s.actors()["a"].prefix, s.missing()), (5, 0));
    }

    /// A recorder that starts late sees holes below the first batch; the sender's `acked`
    /// (on disk at another recorder) closes them without counting them lost.
    #[test]
    fn acknowledged_batches_are_not_missing() {
        let mut s = Sequences::default();
        assert_eq!(s.observe("a", 7, 500, 1, 490), Verdict::Gap { missing: 500 });
        assert_eq!((s.actors()["a"].prefix, s.missing()), (490, 10));
        for seq in 490..500 {
            assert_eq!(s.observe("a", 7, seq, 1, 490), Verdict::Filled, "{seq}");
        }
        assert_eq!((s.actors()["a"].prefix, s.missing()), (501, 0));
        assert_eq!(s.observe("a", 7, 501, 1, 501), Verdict::InOrder);
        assert_eq!(s.actors()["a"].prefix, 502);
    }

    /// `peek` says what `observe` then says, and changes nothing.
    #[test]
    fn peek_tells_the_verdict_without_counting() {
        let mut s = Sequences::default();
        let cases = [(0, 0), (0, 1), (0, 1), (0, 4), (0, 3), (0, 3), (9, 0), (0, MAX_SEQ_JUMP + 10), (0, 2)];
        for (epoch, seq) in cases {
            let before = (s.missing(), s.duplicates(), s.transitions());
            let peeked = s.peek("a", epoch, seq);
            assert_eq!(before, (s.missing(), s.duplicates(), s.transitions()), "peek counts nothing");
            assert_eq!(peeked, s.observe("a", epoch, seq, 1, 0), "epoch {epoch} seq {seq}");
        }
        assert_eq!(s.peek("new", 0, 0), Verdict::InOrder);
        assert_eq!(s.peek("new", 0, 5), Verdict::Gap { missing: 5 });
    }

    /// A forged far-ahead number is dropped, and the actor's real batches go on in order.
    #[test]
    fn an_implausible_jump_does_not_swallow_the_batches_after_it() {
        let mut s = Sequences::default();
        assert_eq!(s.observe("a", 0, 0, 1, 0), Verdict::InOrder);
        assert_eq!(s.observe("a", 0, 1_000_000_000_000, 1, 0), Verdict::Implausible { jump: 1_000_000_000_000 - 1 });
        assert_eq!(s.observe("a", 0, 1, 1, 0), Verdict::InOrder);
        assert!(
            matches!(s.observe("b", 0, u64::MAX, 1, 0), Verdict::Implausible { .. }),
            "nor as an actor's first batch"
        );
        assert_eq!(s.observe("b", 0, 0, 1, 0), Verdict::InOrder);
        assert_eq!(
            s.observe("c", 0, MAX_SEQ_JUMP, 1, 0),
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
            assert_eq!(s.observe("a", 100, seq, 1, 0), Verdict::InOrder);
        }
        assert_eq!(s.observe("a", 200, 0, 1, 0), Verdict::InOrder, "the restart's first batch is no duplicate");
        assert_eq!(s.observe("a", 200, 1, 1, 0), Verdict::InOrder);
        assert_eq!((s.actors()["a"].next, s.actors()["a"].written, s.actors()["a"].shared), (2, 5, false));
        assert_eq!(s.observe("a", 100, 3, 1, 0), Verdict::InOrder, "both processes are kept");
        assert!(s.actors()["a"].shared);
        assert_eq!(s.actors()["a"].next, 2, "progress follows the newest epoch");
        assert_eq!(s.observe("a", 200, 1, 1, 0), Verdict::Duplicate);
    }
}
