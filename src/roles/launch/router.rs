//! The launcher's router: the zenoh session every process of the cluster connects to.
//!
//! With TLS its access control lists the certificates issued in the cluster's TLS folder.
//! zenoh reads access control only when a session opens, so a certificate issued after the
//! launch is admitted by opening the router again with the new list ([`Router::admit_new`],
//! polled by [`watch`]). Its clients reconnect within seconds and declare again what they
//! had declared; at-least-once delivery resends the batches sent in the gap.
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use rwm_protocol::session::{self, NetConfig};
use rwm_protocol::Keys;
use zenoh::Wait;

use crate::roles::credentials::members;
use crate::shell::StopFlag;

/// How often the TLS folder is looked at for new certificates.
const POLL: Duration = Duration::from_secs(2);

/// How long reopening waits for the old listener's port to be free again.
const REOPEN_WITHIN: Duration = Duration::from_secs(10);

/// The open router and what it was opened with.
pub(crate) struct Router {
    net: NetConfig,
    session: Option<zenoh::Session>,
    tls: Option<Admitted>,
}

/// With TLS: the cluster's keys, its TLS folder, and the members admitted.
struct Admitted {
    keys: Keys,
    dir: PathBuf,
    members: Vec<(String, String)>,
}

impl Router {
    /// Opens the router on `net`; with `tls_dir`, its access control admits every
    /// certificate issued there.
    pub(crate) fn open(mut net: NetConfig, keys: &Keys, tls_dir: Option<PathBuf>) -> anyhow::Result<Router> {
        let tls = match tls_dir {
            Some(dir) => {
                let m = members(&dir)?;
                net.access_control = Some(rwm_protocol::access::access_control(keys, &m));
                Some(Admitted { keys: keys.clone(), dir, members: m })
            }
            None => None,
        };
        let session = Some(session::open(&net)?);
        Ok(Router { net, session, tls })
    }

    /// Opens the router again if certificates were issued in the TLS folder since it
    /// opened; returns the members admitted (none without TLS or without news).
    pub(crate) fn admit_new(&mut self) -> anyhow::Result<Vec<(String, String)>> {
        let Some(tls) = &mut self.tls else { return Ok(Vec::new()) };
        let now = members(&tls.dir)?;
        let new: Vec<(String, String)> = now.iter().filter(|m| !tls.members.contains(m)).cloned().collect();
        if new.is_empty() {
            return Ok(new);
        }
        self.net.access_control = Some(rwm_protocol::access::access_control(&tls.keys, &now));
        if let Some(old) = self.session.take() {
            old.close().wait().map_err(|e| anyhow::anyhow!("closing the router to reload its access control: {e}"))?;
        }
        // The old listener's socket may take a moment to be released.
        let start = Instant::now();
        let session = loop {
            match session::open(&self.net) {
                Ok(s) => break s,
                Err(e) if start.elapsed() > REOPEN_WITHIN => {
                    return Err(e).context("reopening the router with the new access control")
                }
                Err(_) => std::thread::sleep(Duration::from_millis(100)),
            }
        };
        self.session = Some(session);
        tls.members = now;
        Ok(new)
    }

    /// Closes the router.
    pub(crate) fn close(&mut self) {
        if let Some(s) = self.session.take() {
            let _ = s.close().wait();
        }
    }
}

/// Polls the TLS folder until `done`, admitting new certificates as they appear and saying
/// so on stderr; a reopening that fails sets `stop`, which stops the cluster (its clients
/// would have no router).
pub(crate) fn watch(router: Arc<Mutex<Router>>, done: StopFlag, stop: StopFlag) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while !done.sleep(POLL) && !stop.is_set() {
            let result = router.lock().unwrap_or_else(|p| p.into_inner()).admit_new();
            match result {
                Ok(new) if new.is_empty() => {}
                Ok(new) => {
                    let names: Vec<String> = new.iter().map(|(r, i)| format!("{r}/{i}")).collect();
                    eprintln!(
                        "rwm: admitted {} (certificates issued after the launch); the router reopened with the new access control",
                        names.join(", ")
                    );
                }
                Err(e) => {
                    eprintln!("rwm: {e:#}; stopping the cluster");
                    stop.set();
                    return;
                }
            }
        }
    })
}
