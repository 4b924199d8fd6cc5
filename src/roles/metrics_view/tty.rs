//! Waiting for keys on the controlling terminal, and noticing when it goes away.
//!
//! crossterm's `event::poll` spins at full speed inside its own loop once the terminal
//! hangs up (an SSH or tmux session closed): the hung-up descriptor stays readable and
//! every read returns nothing, so the dashboard never got back to its stop flag and
//! ignored SIGTERM. Waiting on the descriptor here first, with poll(2), tells a hang-up
//! (POLLHUP, POLLERR, POLLNVAL) from a key, so the dashboard ends instead.
use std::fs::File;
use std::io::IsTerminal;
use std::os::fd::{AsRawFd, RawFd};
use std::time::Duration;

/// What the terminal did while [`Tty::wait`] waited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Input {
    /// Bytes to read (a key, a resize report).
    Ready,
    /// Nothing within the timeout.
    Idle,
    /// The terminal hung up or the descriptor is no longer valid.
    Gone,
}

/// The descriptor crossterm reads keys from: stdin when it is a terminal, else /dev/tty.
#[derive(Debug)]
pub(crate) struct Tty {
    fd: RawFd,
    _owned: Option<File>,
}

impl Tty {
    /// The terminal's input descriptor, as crossterm chooses it.
    pub(crate) fn open() -> std::io::Result<Self> {
        if std::io::stdin().is_terminal() {
            return Ok(Tty { fd: std::io::stdin().as_raw_fd(), _owned: None });
        }
        let f = File::open("/dev/tty")?;
        Ok(Tty { fd: f.as_raw_fd(), _owned: Some(f) })
    }

    /// Waits up to `timeout` for input or a hang-up.
    #[allow(unsafe_code)]
    pub(crate) fn wait(&self, timeout: Duration) -> Input {
        let mut pfd = libc::pollfd { fd: self.fd, events: libc::POLLIN, revents: 0 };
        let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
        // SAFETY: one valid pollfd, the count says one.
        let n = unsafe { libc::poll(&mut pfd, 1, ms) };
        if n < 0 {
            // EINTR (a signal): let the caller look at its stop flag.
            return if std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted {
                Input::Idle
            } else {
                Input::Gone
            };
        }
        if n == 0 {
            return Input::Idle;
        }
        if pfd.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0 {
            Input::Gone
        } else {
            Input::Ready
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pipe stands in for the terminal: idle while open, ready with a byte, gone once the
    /// writing end closes (what a pty's slave sees when its master goes away).
    #[test]
    fn idle_ready_and_hang_up_are_told_apart() {
        use std::io::{Read, Write};
        let (mut reader, mut writer) = std::io::pipe().unwrap();
        let tty = Tty { fd: reader.as_raw_fd(), _owned: None };
        assert_eq!(tty.wait(Duration::from_millis(10)), Input::Idle);
        writer.write_all(b"q").unwrap();
        assert_eq!(tty.wait(Duration::from_millis(10)), Input::Ready);
        let mut byte = [0u8; 1];
        reader.read_exact(&mut byte).unwrap();
        drop(writer);
        assert_eq!(tty.wait(Duration::from_millis(1000)), Input::Gone);
    }
}
