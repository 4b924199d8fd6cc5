//! At-least-once delivery, the sender's half: the batches no recorder has confirmed yet.
//!
//! An actor keeps every batch it sent, as encoded, until some recorder's progress (the
//! prefix of its sequence that is fsynced to disk) passes it. When confirmations stall (a
//! recorder restarted, a link was cut) it sends the unconfirmed batches again, marked
//! `resent`; the recorder writes the ones it misses and drops the rest as duplicates, so
//! each batch is in the recording exactly once. The buffer is bounded in bytes, in memory
//! and optionally in a spill file beyond it: when both are full the actor stops stepping
//! the robot (and says so) until confirmations free them.
use std::collections::VecDeque;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;

/// `resent = true` (field 21, varint 1) as protobuf bytes: appended to an encoded batch it
/// sets the flag without re-encoding (for a scalar field the last value on the wire wins).
const RESENT_FLAG: [u8; 3] = [0xA8, 0x01, 0x01];

/// Where one unconfirmed batch is kept.
#[derive(Debug)]
enum Held {
    Memory(Vec<u8>),
    /// `len` bytes at `offset` of the spill file.
    Spilled {
        offset: u64,
        len: usize,
    },
}

/// One unconfirmed batch.
#[derive(Debug)]
struct Sent {
    seq: u64,
    held: Held,
    at: Instant,
}

/// The append-only file batches go to once the memory bound is reached; emptied whenever
/// nothing in it is unconfirmed, removed when the buffer is dropped. It bounds memory, it
/// is no store across a crash of the actor (a restarted actor is a new epoch).
#[derive(Debug)]
struct Spill {
    file: File,
    path: PathBuf,
    /// Bytes appended since the file was last emptied (the next offset).
    end: u64,
    /// Bytes of unconfirmed batches in it.
    used: usize,
    limit: usize,
}

/// The unconfirmed batches of one actor epoch.
#[derive(Debug)]
pub struct Unconfirmed {
    batches: VecDeque<Sent>,
    bytes: usize,
    limit: usize,
    spill: Option<Spill>,
    spilled: u64,
    confirmed: u64,
    last_resend: Option<Instant>,
    resent: u64,
}

impl Unconfirmed {
    /// A buffer that holds at most `limit` bytes of batches in memory.
    pub fn new(limit: usize) -> Self {
        Self {
            batches: VecDeque::new(),
            bytes: 0,
            limit,
            spill: None,
            spilled: 0,
            confirmed: 0,
            last_resend: None,
            resent: 0,
        }
    }

    /// The same, and up to `spill_limit` bytes more in a new file in folder `dir`.
    pub fn with_spill(limit: usize, dir: &Path, name: &str, spill_limit: usize) -> anyhow::Result<Self> {
        use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
        // Private: the batches are the robot's data. A folder made here is this user's alone.
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(dir)
            .with_context(|| format!("cannot create the spill folder {}", dir.display()))?;
        let path = dir.join(format!("{name}.unconfirmed"));
        // A file left by an earlier run keeps its old mode when opened, so it goes first.
        let _ = std::fs::remove_file(&path);
        let file = File::options()
            .read(true)
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&path)
            .with_context(|| format!("cannot create the spill file {}", path.display()))?;
        let mut u = Self::new(limit);
        u.spill = Some(Spill { file, path, end: 0, used: 0, limit: spill_limit });
        Ok(u)
    }

    /// Keeps batch `seq`, as sent: in memory below the memory bound, else in the spill
    /// file while it has room (a spill that fails keeps the batch in memory).
    pub fn push(&mut self, seq: u64, bytes: Vec<u8>, now: Instant) {
        let spilled = match self.spill.as_mut() {
            Some(s) if self.bytes >= self.limit && s.used + bytes.len() <= s.limit => {
                let offset = s.end;
                match s.file.write_all_at(&bytes, offset) {
                    Ok(()) => {
                        s.end += bytes.len() as u64;
                        s.used += bytes.len();
                        Some(Held::Spilled { offset, len: bytes.len() })
                    }
                    Err(_) => None,
                }
            }
            _ => None,
        };
        let held = match spilled {
            Some(h) => {
                self.spilled += 1;
                h
            }
            None => {
                self.bytes += bytes.len();
                Held::Memory(bytes)
            }
        };
        self.batches.push_back(Sent { seq, held, at: now });
    }

    /// Some recorder has every batch below `prefix` on disk: forget them.
    pub fn confirm(&mut self, prefix: u64) {
        self.confirmed = self.confirmed.max(prefix);
        while self.batches.front().is_some_and(|b| b.seq < self.confirmed) {
            match self.batches.pop_front().map(|b| b.held) {
                Some(Held::Memory(bytes)) => self.bytes -= bytes.len(),
                Some(Held::Spilled { len, .. }) => {
                    if let Some(s) = self.spill.as_mut() {
                        s.used -= len;
                    }
                }
                None => {}
            }
        }
        if let Some(s) = self.spill.as_mut().filter(|s| s.used == 0 && s.end > 0) {
            // Nothing unconfirmed is in the file: give its space back.
            if s.file.set_len(0).is_ok() {
                s.end = 0;
            }
        }
    }

    /// The highest confirmation so far (what batches carry as `acked`).
    pub fn confirmed(&self) -> u64 {
        self.confirmed
    }

    /// Bytes held in memory.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// Bytes held in the spill file.
    pub fn spilled_bytes(&self) -> usize {
        self.spill.as_ref().map_or(0, |s| s.used)
    }

    /// Batches that went to the spill file so far.
    pub fn spilled(&self) -> u64 {
        self.spilled
    }

    /// Batches held.
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.batches.len()
    }

    /// True when nothing is held.
    #[cfg(test)]
    pub(crate) fn is_empty(&self) -> bool {
        self.batches.is_empty()
    }

    /// True when the bound is reached (memory full, and the spill file too or there is
    /// none): the sender must stop producing.
    pub fn is_full(&self) -> bool {
        self.bytes >= self.limit && self.spill.as_ref().is_none_or(|s| s.used >= s.limit)
    }

    /// Batches sent again so far.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    /// Sends again, one by one and marked `resent`, every batch held, once the oldest has
    /// waited `after` without a confirmation and no resend happened within `after`;
    /// returns how many. Spilled batches are read back one at a time, so a resend never
    /// holds more than one of them in memory.
    pub fn resend_due(
        &mut self,
        now: Instant,
        after: Duration,
        send: impl FnMut(Vec<u8>) -> anyhow::Result<()>,
    ) -> anyhow::Result<usize> {
        self.resend_due_at_most(now, after, usize::MAX, send)
    }

    /// The same, sending at most the oldest `most` batches (at least one): a recorder that
    /// bounds this sender's rate takes only so much per resend period, and the rest would
    /// only load the network and the recorder; it goes in a later period.
    pub fn resend_due_at_most(
        &mut self,
        now: Instant,
        after: Duration,
        most: usize,
        mut send: impl FnMut(Vec<u8>) -> anyhow::Result<()>,
    ) -> anyhow::Result<usize> {
        let stalled = self.batches.front().is_some_and(|b| now.duration_since(b.at) >= after);
        let quiet = self.last_resend.is_none_or(|t| now.duration_since(t) >= after);
        if !(stalled && quiet) {
            return Ok(0);
        }
        self.last_resend = Some(now);
        let most = most.max(1);
        for b in self.batches.iter().take(most) {
            let mut bytes = match &b.held {
                Held::Memory(bytes) => bytes.clone(),
                Held::Spilled { offset, len } => {
                    let s = self.spill.as_ref().context("a spilled batch without a spill file")?;
                    let mut bytes = vec![0; *len];
                    s.file
                        .read_exact_at(&mut bytes, *offset)
                        .with_context(|| format!("reading batch {} back from {}", b.seq, s.path.display()))?;
                    bytes
                }
            };
            bytes.extend_from_slice(&RESENT_FLAG);
            send(bytes)?;
            self.resent += 1;
        }
        Ok(self.batches.len().min(most))
    }
}

impl Drop for Unconfirmed {
    fn drop(&mut self) {
        if let Some(s) = self.spill.take() {
            drop(s.file);
            let _ = std::fs::remove_file(&s.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{TransitionBatch, Wire};

    fn encoded(seq: u64) -> Vec<u8> {
        TransitionBatch { seq, actor_id: "a".into(), ..Default::default() }.to_bytes()
    }

    /// What a resend at `now` sends.
    fn resend(u: &mut Unconfirmed, now: Instant, after: Duration) -> Vec<Vec<u8>> {
        let mut sent = Vec::new();
        let n = u
            .resend_due(now, after, |b| {
                sent.push(b);
                Ok(())
            })
            .unwrap();
        assert_eq!(n, sent.len());
        sent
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
        assert!(resend(&mut u, t0 + Duration::from_secs(1), after).is_empty(), "not stalled yet");
        let again = resend(&mut u, t0 + Duration::from_secs(4), after);
        assert_eq!(again.len(), 3);
        let b = TransitionBatch::from_bytes(&again[0]).unwrap();
        assert!(b.resent && b.seq == 2, "the flag decodes, the rest is the batch as sent");
        assert!(resend(&mut u, t0 + Duration::from_secs(5), after).is_empty(), "one resend per period");
        u.confirm(1);
        assert_eq!(u.confirmed(), 2, "confirmations never go back");
        u.confirm(5);
        assert!(u.is_empty() && u.bytes() == 0);
    }

    /// A resend bounded to the oldest batches sends those, and the rest a period later.
    #[test]
    fn a_bounded_resend_sends_the_oldest_first() {
        let t0 = Instant::now();
        let mut u = Unconfirmed::new(1 << 20);
        for seq in 0..5 {
            u.push(seq, encoded(seq), t0);
        }
        let after = Duration::from_secs(3);
        let mut sent = Vec::new();
        let n = u
            .resend_due_at_most(t0 + after, after, 2, |b| {
                sent.push(TransitionBatch::from_bytes(&b).unwrap().seq);
                Ok(())
            })
            .unwrap();
        assert_eq!((n, sent, u.resent()), (2, vec![0, 1], 2));
        u.confirm(2);
        assert_eq!(resend(&mut u, t0 + after * 2, after).len(), 3, "the rest in the next period");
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

    /// Beyond the memory bound batches go to the spill file; they are resent from it as
    /// they were sent, the bound is memory plus file, and the file is emptied once nothing
    /// in it is unconfirmed and removed with the buffer.
    #[test]
    fn batches_beyond_memory_spill_to_disk_and_come_back_as_sent() {
        let dir = tempfile::tempdir().unwrap();
        let t0 = Instant::now();
        // Seqs 1..=5: one varint byte each, so every batch has the same length.
        let batch = |seq: u64| {
            TransitionBatch { seq, actor_id: "a".into(), sent_unix_ns: 7 + seq, ..Default::default() }.to_bytes()
        };
        let one = batch(1).len();
        let spill = dir.path().join("spill");
        let mut u = Unconfirmed::with_spill(2 * one, &spill, "a-1", 3 * one).unwrap();
        let mode =
            |p: &std::path::Path| std::os::unix::fs::PermissionsExt::mode(&std::fs::metadata(p).unwrap().permissions());
        assert_eq!(mode(&spill) & 0o077, 0, "the folder it made is private");
        for seq in 1..=5 {
            assert!(!u.is_full(), "room for batch {seq}");
            u.push(seq, batch(seq), t0);
        }
        assert!(u.is_full(), "2 in memory and 3 in the file fill both bounds");
        assert_eq!((u.bytes(), u.spilled_bytes(), u.spilled()), (2 * one, 3 * one, 3));
        let path = spill.join("a-1.unconfirmed");
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 3 * one as u64);
        assert_eq!(mode(&path) & 0o077, 0, "the file is private");
        let again = resend(&mut u, t0 + Duration::from_secs(4), Duration::from_secs(3));
        assert_eq!(again.len(), 5);
        for (i, bytes) in again.iter().enumerate() {
            let b = TransitionBatch::from_bytes(bytes).unwrap();
            let seq = i as u64 + 1;
            assert_eq!((b.seq, b.sent_unix_ns, b.resent), (seq, 7 + seq, true), "batch {seq} as sent");
        }
        u.confirm(4);
        assert!(!u.is_full());
        assert_eq!((u.bytes(), u.spilled_bytes()), (0, 2 * one));
        u.confirm(6);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 0, "emptied once all of it is confirmed");
        drop(u);
        assert!(!path.exists(), "removed with the buffer");
    }
}
