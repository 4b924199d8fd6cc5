//! Opening a zenoh session on explicit endpoints.
//!
//! rwm connects processes by explicit endpoints (one process listens, the rest
//! connect) with multicast scouting off, because sandboxes and CI machines often
//! do not route multicast. The process that listens runs as a zenoh *router*, so
//! that clients which only connect to it still reach each other through it; the
//! others run as *clients*. `--multicast` turns scouting back on for a LAN.
use std::time::Duration;

use anyhow::{bail, Context};
use zenoh::Wait;

/// How a process joins the zenoh network.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NetConfig {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` (makes this process a router).
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Turn multicast scouting on (off by default).
    pub multicast: bool,
}

/// The endpoint `rwm launch` listens on when none is given.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

impl NetConfig {
    /// A router listening on `endpoint`.
    pub fn listen(endpoint: &str) -> Self {
        NetConfig { listen: vec![endpoint.to_owned()], ..Default::default() }
    }
    /// A client connecting to `endpoint`.
    pub fn connect(endpoint: &str) -> Self {
        NetConfig { connect: vec![endpoint.to_owned()], ..Default::default() }
    }

    /// Checks the endpoints' form (`proto/host:port`), naming the bad one.
    pub fn validate(&self) -> anyhow::Result<()> {
        for e in self.listen.iter().chain(&self.connect) {
            let ok = e.split_once('/').is_some_and(|(proto, addr)| {
                !proto.is_empty() && addr.rsplit_once(':').is_some_and(|(_, p)| p.parse::<u16>().is_ok())
            });
            if !ok {
                bail!("endpoint {e:?} is not of the form PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447");
            }
        }
        if self.listen.is_empty() && self.connect.is_empty() && !self.multicast {
            bail!("no endpoint to listen on or connect to: pass --connect tcp/HOST:PORT (or --multicast on a LAN)");
        }
        Ok(())
    }

    /// The zenoh configuration.
    pub fn to_zenoh(&self) -> anyhow::Result<zenoh::Config> {
        self.validate()?;
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
        };
        let mode = if self.listen.is_empty() { "client" } else { "router" };
        set(&mut c, "mode", format!("{mode:?}"))?;
        set(&mut c, "scouting/multicast/enabled", self.multicast.to_string())?;
        set(&mut c, "listen/endpoints", serde_json::to_string(&self.listen)?)?;
        set(&mut c, "connect/endpoints", serde_json::to_string(&self.connect)?)?;
        // Clients: keep retrying the router for a while instead of failing at once.
        set(&mut c, "connect/timeout_ms", "{ client: 30000, peer: -1, router: -1 }".to_owned())?;
        set(&mut c, "connect/exit_on_failure", "{ client: true, peer: false, router: false }".to_owned())?;
        // No admin space, no timestamping: rwm needs neither.
        set(&mut c, "adminspace/enabled", "false".to_owned())?;
        Ok(c)
    }
}

/// Opens a session; names the endpoints on failure.
pub fn open(net: &NetConfig) -> anyhow::Result<zenoh::Session> {
    let config = net.to_zenoh()?;
    let session = zenoh::open(config).wait().map_err(anyhow::Error::from_boxed).with_context(|| {
        if net.listen.is_empty() {
            format!("could not reach the cluster at {:?}: is `rwm launch` (or a router) running there?", net.connect)
        } else {
            format!("could not listen on {:?}: is the port already taken?", net.listen)
        }
    })?;
    Ok(session)
}

/// A free TCP port on 127.0.0.1 (bound and released; for tests and `--listen auto`).
pub fn free_local_port() -> std::io::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

/// Waits until `pred` holds or `timeout` passes, polling every 20 ms.
pub fn wait_until(timeout: Duration, mut pred: impl FnMut() -> bool) -> bool {
    let end = std::time::Instant::now() + timeout;
    loop {
        if pred() {
            return true;
        }
        if std::time::Instant::now() >= end {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_endpoints_are_named() {
        let err = NetConfig::connect("127.0.0.1:7447").validate().unwrap_err();
        assert!(err.to_string().contains("\"127.0.0.1:7447\""), "{err}");
        assert!(NetConfig::default().validate().is_err());
        NetConfig::connect("tcp/127.0.0.1:7447").to_zenoh().unwrap();
    }
}
