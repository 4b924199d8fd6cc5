//! Per-actor sequence tracking: every batch exactly once, gaps visible.
//!
//! Actors number their batches 0, 1, 2, ... A batch whose number was already seen
//! is a duplicate (dropped, counted); a jump forward is a gap of that many missing
//! batches (counted; the batch itself is kept).
use std::collections::BTreeMap;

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
}

/// Sequence state of every actor.
#[derive(Debug, Clone, Default)]
pub struct Sequences {
    actors: BTreeMap<String, ActorSequence>,
}

impl Sequences {
    /// Classifies batch `seq` of `actor` carrying `count` transitions, and updates the counts.
    pub fn observe(&mut self, actor: &str, seq: u64, count: u64) -> Verdict {
        let s = self.actors.entry(actor.to_owned()).or_default();
        if seq < s.next {
            s.duplicates += 1;
            return Verdict::Duplicate;
        }
        let missing = seq - s.next;
        s.next = seq + 1;
        s.written += 1;
        s.transitions += count;
        s.missing += missing;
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
    /// Per-actor state.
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
        assert_eq!(s.observe("a", 0, 10), Verdict::InOrder);
        assert_eq!(s.observe("a", 1, 10), Verdict::InOrder);
        assert_eq!(s.observe("b", 0, 5), Verdict::InOrder);
        assert_eq!(s.observe("a", 1, 10), Verdict::Duplicate);
        assert_eq!(s.observe("a", 4, 10), Verdict::Gap { missing: 2 });
        assert_eq!(s.observe("a", 3, 10), Verdict::Duplicate);
        assert_eq!(s.missing(), 2);
        assert_eq!(s.duplicates(), 2);
        assert_eq!(s.transitions(), 35);
        assert_eq!(s.actors()["a"].next, 5);
        assert_eq!(s.actors()["a"].written, 3);
    }
}
