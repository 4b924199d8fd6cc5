//! At-least-once delivery, the sender's half: the batches no recorder has confirmed yet.
//!
//! An actor keeps every batch it sent, as encoded, until some recorder's progress (the
//! prefix of its sequence that is fsynced to disk) passes it. When confirmations stall (a
//! recorder restarted, a link was cut) it sends the unconfirmed batches again, marked
//! `resent`; the recorder writes the ones it misses and drops the rest as duplicates, so
//! each batch is in the recording exactly once. The buffer is bounded in bytes: when it is
//! full the actor stops stepping the robot (and says so) until confirmations free it.
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// `resent = true` (field 21, varint 1) as protobuf bytes: appended to an encoded batch it
/// sets the flag without re-encoding (for a scalar field the last value on the wire wins).
const RESENT_FLAG: [u8; 3] = [0xA8, 0x01, 0x01];

/// One unconfirmed batch.
#[derive(Debug)]
struct Sent {
    seq: u64,
    bytes: Vec<u8>,
    at: Instant,
}

/// The unconfirmed batches of one actor epoch.
#[derive(Debug)]
pub struct Unconfirmed {
    batches: VecDeque<Sent>,
    bytes: usize,
    limit: usize,
    confirmed: u64,
    last_resend: Option<Instant>,
    resent: u64,
}

impl Unconfirmed {
    /// A buffer that holds at most `limit` bytes of batches.
    pub fn new(limit: usize) -> Self {
        Self { batches: VecDeque::new(), bytes: 0, limit, confirmed: 0, last_resend: None, resent: 0 }
    }

    /// Keeps batch `seq`, as sent.
    pub fn push(&mut self, seq: u64, bytes: Vec<u8>, now: Instant) {
        self.bytes += bytes.len();
        self.batches.push_back(Sent { seq, bytes, at: now });
    }

    /// Some recorder has every batch below `prefix` on disk: forget them.
    pub fn confirm(&mut self, prefix: u64) {
        self.confirmed = self.confirmed.max(prefix);
        while self.batches.front().is_some_and(|b| b.seq < self.confirmed) {
            if let Some(b) = self.batches.pop_front() {
                self.bytes -= b.bytes.len();
            }
        }
    }

    /// The highest confirmation so far (what batches carry as `acked`).
    pub fn confirmed(&self) -> u64 {
        self.confirmed
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// Batches held.
    pub fn len(&self) -> usize {
        self.batches.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.batches.is_empty()
    }

    /// True when the bound is reached: the sender must stop producing.
    pub fn is_full(&self) -> bool {
        self.bytes >= self.limit
    }

    /// Batches sent again so far.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    /// The batches to send again now, marked `resent`: all that are held, once the oldest
    /// has waited `after` without a confirmation and no resend happened within `after`.
    pub fn due_for_resend(&mut self, now: Instant, after: Duration) -> Vec<Vec<u8>> {
        let stalled = self.batches.front().is_some_and(|b| now.duration_since(b.at) >= after);
        let quiet = self.last_resend.is_none_or(|t| now.duration_since(t) >= after);
        if !(stalled && quiet) {
            return Vec::new();
        }
        self.last_resend = Some(now);
        self.resent += self.batches.len() as u64;
        self.batches
            .iter()
            .map(|b| {
                let mut bytes = b.bytes.clone();
                bytes.extend_from_slice(&RESENT_FLAG);
                bytes
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{TransitionBatch, Wire};

    fn encoded(seq: u64) -> Vec<u8> {
        TransitionBatch { seq, actor_id: "a".into(), ..Default::default() }.to_bytes()
    }

    #[test]
    fn confirmed_batches_are_forgotten_and_stalled_ones_resent_marked() {
        let t0 = Instant::now();
        let mut u = Unconfirmed::new(1 << 20);
        for seq in 0..5 {
            u.push(seq, encoded(seq), t0);
        }
        u.confirm(2);
        assert_eq!((u.len(), u.confirmed()), (3, 2));
        let after = Duration::from_secs(3);
        assert!(u.due_for_resend(t0 + Duration::from_secs(1), after).is_empty(), "not stalled yet");
        let again = u.due_for_resend(t0 + Duration::from_secs(4), after);
        assert_eq!(again.len(), 3);
        let b = TransitionBatch::from_bytes(&again[0]).unwrap();
        assert!(b.resent && b.seq == 2, "the flag decodes, the rest is the batch as sent");
        assert!(u.due_for_resend(t0 + Duration::from_secs(5), after).is_empty(), "one resend per period");
        u.confirm(1);
        assert_eq!(u.confirmed(), 2, "confirmations never go back");
        u.confirm(5);
        assert!(u.is_empty() && u.bytes() == 0);
    }

    #[test]
    fn the_bound_is_in_bytes() {
        let mut u = Unconfirmed::new(100);
        let now = Instant::now();
        while !u.is_full() {
            u.push(u.len() as u64, vec![0; 30], now);
        }
        assert_eq!((u.len(), u.bytes()), (4, 120));
        u.confirm(2);
        assert!(!u.is_full());
    }
}
