//! The queues between zenoh callbacks and a process's loop, bounded in bytes.
//!
//! A bound in messages bounds nothing when one message may be up to
//! [`rwm_protocol::session::MAX_MESSAGE_BYTES`]: these queues hold at most `limit` bytes
//! (an empty queue takes any one message, so nothing the transport admits is stuck). A
//! full queue blocks the sending callback, which backs pressure up through zenoh to the
//! publishers (actors publish with `CongestionControl::Block`) instead of growing memory.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

struct Shared {
    bytes: Mutex<usize>,
    freed: Condvar,
    limit: usize,
    closed: AtomicBool,
}

/// The sending half (cloneable: one per callback).
pub(crate) struct InboxSender<T> {
    tx: mpsc::Sender<(T, usize)>,
    shared: Arc<Shared>,
}

impl<T> Clone for InboxSender<T> {
    fn clone(&self) -> Self {
        Self { tx: self.tx.clone(), shared: self.shared.clone() }
    }
}

/// The receiving half.
pub(crate) struct InboxReceiver<T> {
    rx: mpsc::Receiver<(T, usize)>,
    shared: Arc<Shared>,
}

/// A queue that holds at most `limit` bytes of messages.
pub(crate) fn inbox<T>(limit: usize) -> (InboxSender<T>, InboxReceiver<T>) {
    let (tx, rx) = mpsc::channel();
    let shared =
        Arc::new(Shared { bytes: Mutex::new(0), freed: Condvar::new(), limit, closed: AtomicBool::new(false) });
    (InboxSender { tx, shared: shared.clone() }, InboxReceiver { rx, shared })
}

impl<T> InboxSender<T> {
    /// Queues `item` of `size` bytes, waiting while that would pass the bound; false if the
    /// receiver is gone.
    pub(crate) fn send(&self, item: T, size: usize) -> bool {
        let s = &self.shared;
        let mut bytes = s.bytes.lock().unwrap_or_else(|p| p.into_inner());
        while *bytes > 0 && *bytes + size > s.limit {
            if s.closed.load(Ordering::Relaxed) {
                return false;
            }
            bytes = s.freed.wait_timeout(bytes, Duration::from_millis(100)).unwrap_or_else(|p| p.into_inner()).0;
        }
        *bytes += size;
        drop(bytes);
        self.tx.send((item, size)).is_ok()
    }

    /// Queues `item` only if it fits now (for requests that are better refused than waited on).
    pub(crate) fn try_send(&self, item: T, size: usize) -> bool {
        let s = &self.shared;
        let mut bytes = s.bytes.lock().unwrap_or_else(|p| p.into_inner());
        if *bytes > 0 && *bytes + size > s.limit {
            return false;
        }
        *bytes += size;
        drop(bytes);
        self.tx.send((item, size)).is_ok()
    }
}

impl<T> InboxReceiver<T> {
    fn took(&self, size: usize) {
        let mut bytes = self.shared.bytes.lock().unwrap_or_else(|p| p.into_inner());
        *bytes -= size;
        self.shared.freed.notify_all();
    }

    /// The next message, waiting at most `timeout`.
    pub(crate) fn recv_timeout(&self, timeout: Duration) -> Result<T, RecvTimeoutError> {
        let (item, size) = self.rx.recv_timeout(timeout)?;
        self.took(size);
        Ok(item)
    }

    /// The next message if one is queued.
    pub(crate) fn try_recv(&self) -> Option<T> {
        let (item, size) = self.rx.try_recv().ok()?;
        self.took(size);
        Some(item)
    }

    /// Bytes queued now.
    #[cfg(test)]
    fn bytes(&self) -> usize {
        *self.shared.bytes.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl<T> Drop for InboxReceiver<T> {
    fn drop(&mut self) {
        self.shared.closed.store(true, Ordering::Relaxed);
        self.shared.freed.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bound_is_in_bytes_and_a_full_queue_waits_for_the_reader() {
        let (tx, rx) = inbox::<u32>(100);
        assert!(tx.send(1, 60));
        assert!(!tx.try_send(2, 60), "60 + 60 > 100");
        assert!(tx.try_send(3, 40));
        assert_eq!(rx.bytes(), 100);
        let t2 = tx.clone();
        let blocked = std::thread::spawn(move || t2.send(4, 50));
        std::thread::sleep(Duration::from_millis(200));
        assert!(!blocked.is_finished(), "a send past the bound waits");
        assert_eq!(rx.recv_timeout(Duration::from_secs(1)).unwrap(), 1);
        assert!(blocked.join().unwrap(), "taken once the reader freed room");
        assert_eq!((rx.try_recv(), rx.try_recv(), rx.bytes()), (Some(3), Some(4), 0));
        let (big_tx, big_rx) = inbox::<u32>(10);
        assert!(big_tx.send(9, 1000), "an empty queue takes any one message");
        assert!(big_rx.try_recv().is_some());
        let stuck = {
            let t = tx.clone();
            assert!(t.send(5, 100));
            std::thread::spawn(move || t.send(6, 100))
        };
        drop(rx);
        assert!(!stuck.join().unwrap(), "a sender waiting on a gone reader gives up");
    }
}
