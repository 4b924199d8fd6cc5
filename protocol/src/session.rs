//! Opening a zenoh session on explicit endpoints.
//!
//! rwm connects processes by explicit endpoints (one process listens, the rest
//! connect) with multicast scouting off, because sandboxes and CI machines often
//! do not route multicast. The process that listens runs as a zenoh *router*, so
//! that clients which only connect to it still reach each other through it; the
//! others run as *clients*. `--multicast` turns scouting back on for a LAN.
//!
//! Off loopback every link is mutual TLS (`quic/HOST:PORT` endpoints): each process holds a
//! certificate signed by the cluster's CA ([`Credentials`], made by `rwm credentials`), the
//! router takes only peers with such a certificate, and clients check the router's. A
//! router listening on another address than loopback without TLS is refused unless
//! [`NetConfig::insecure`] says so.
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use zenoh::Wait;

/// One process's TLS credentials: its certificate and key, and the cluster CA's
/// certificate that every peer's must be signed by.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Credentials {
    /// The cluster CA's certificate (PEM).
    pub ca: PathBuf,
    /// This process's certificate (PEM), signed by the CA.
    pub cert: PathBuf,
    /// This process's private key (PEM).
    pub key: PathBuf,
}

impl Credentials {
    /// The files `ca.pem`, `cert.pem` and `key.pem` of a folder `rwm credentials` wrote.
    pub fn in_dir(dir: &Path) -> Self {
        Credentials { ca: dir.join("ca.pem"), cert: dir.join("cert.pem"), key: dir.join("key.pem") }
    }

    /// Checks that every file is there, naming the missing one.
    pub fn check(&self) -> anyhow::Result<()> {
        for (what, p) in [("CA certificate", &self.ca), ("certificate", &self.cert), ("private key", &self.key)] {
            if !p.is_file() {
                bail!("the TLS {what} {} is missing (`rwm credentials issue` writes it)", p.display());
            }
        }
        Ok(())
    }
}

/// How a process joins the zenoh network.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NetConfig {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` (makes this process a router).
    pub(crate) listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub(crate) connect: Vec<String>,
    /// Turn multicast scouting on (off by default).
    pub multicast: bool,
    /// Mutual TLS with these credentials (needed by `quic/` endpoints).
    pub tls: Option<Credentials>,
    /// Listen without TLS on an address other than loopback (refused otherwise).
    pub insecure: bool,
    /// A router's access control ([`crate::access::access_control`]), applied to its TLS
    /// peers by their certificates.
    pub access_control: Option<serde_json::Value>,
    /// The launch's secret this process proves on a link that is not TLS ([`crate::secret`]).
    pub secret: Secret,
    /// A router's user/password dictionary: it then takes only sessions that prove the
    /// secret in it ([`crate::secret::LaunchSecret`]).
    pub secret_dictionary: Option<PathBuf>,
}

/// Which secret a process proves on a link that is not TLS.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum Secret {
    /// None (a router of its own, or a TLS link).
    #[default]
    None,
    /// This one (`--secret-file`).
    Given(String),
    /// The one a launch on this machine wrote for the port dialed ([`crate::secret::find`]),
    /// looked up again at each try while the cluster is starting.
    Find,
}

/// How long one try to reach the router lasts when the secret is looked up, so that a
/// cluster whose secret appears while a client waits is joined soon after.
const SECRET_TRY: Duration = Duration::from_secs(2);

/// How long a client keeps trying to reach its router.
const CONNECT_WITHIN: Duration = Duration::from_secs(30);

/// The host of endpoint `e` (`proto/host:port`, IPv6 hosts in brackets), brackets removed.
pub fn endpoint_host(e: &str) -> &str {
    let addr = e.split_once('/').map_or(e, |(_, a)| a);
    addr.rsplit_once(':').map_or(addr, |(h, _)| h).trim_start_matches('[').trim_end_matches(']')
}

/// Whether endpoint `e` is on a loopback address.
fn is_loopback(e: &str) -> bool {
    let host = endpoint_host(e);
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// The largest message a process takes from zenoh (zenoh's own default is 1 GiB): the
/// largest real ones are transition batches at the recorder's limit of 262,144
/// transitions and the paper configuration's rollouts (4,096 x 100 steps), each about
/// 100-150 MiB. Every queue behind it is bounded in bytes too.
pub(crate) const MAX_MESSAGE_BYTES: usize = 256 << 20;

/// The endpoint `rwm launch` listens on when none is given.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

impl NetConfig {
    /// A router listening on `endpoint`.
    pub fn listen(endpoint: &str) -> Self {
        NetConfig { listen: vec![endpoint.to_owned()], ..Default::default() }
    }
    /// A client connecting to `endpoint`, with the secret of the launch listening there if
    /// this machine has one ([`Secret::Find`]; none on TLS).
    pub fn connect(endpoint: &str) -> Self {
        let secret = if endpoint.starts_with("quic/") { Secret::None } else { Secret::Find };
        NetConfig { connect: vec![endpoint.to_owned()], secret, ..Default::default() }
    }

    /// Checks the endpoints' form, that TLS endpoints have credentials (and only they), and
    /// that nothing listens off loopback without TLS unless [`Self::insecure`]; names the
    /// bad endpoint or file.
    pub fn validate(&self) -> anyhow::Result<()> {
        self.validate_endpoints()?;
        for e in self.listen.iter().chain(&self.connect) {
            let tls = e.starts_with("quic/");
            if tls && self.tls.is_none() {
                bail!("endpoint {e:?} is TLS but no credentials were given: pass --credentials DIR (`rwm credentials issue` writes one)");
            }
            if !tls && self.tls.is_some() {
                bail!("endpoint {e:?} is not TLS but credentials were given: use quic/HOST:PORT");
            }
        }
        if let Some(e) = self.listen.iter().find(|e| !e.starts_with("quic/") && !is_loopback(e)) {
            if !self.insecure {
                bail!(
                    "listening on {e:?} without TLS would let anyone on that network read and write the cluster: \
                     use quic/HOST:PORT with credentials (`rwm launch --tls`), or pass --insecure to do it anyway"
                );
            }
        }
        if let Some(c) = &self.tls {
            c.check()?;
        }
        Ok(())
    }

    /// Checks the endpoints' form (`proto/host:port`), naming the bad one.
    pub fn validate_endpoints(&self) -> anyhow::Result<()> {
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

    /// The zenoh configuration, trying to connect for `CONNECT_WITHIN`.
    pub fn to_zenoh(&self) -> anyhow::Result<zenoh::Config> {
        self.to_zenoh_trying(CONNECT_WITHIN)
    }

    /// The secret to prove now, if any.
    fn current_secret(&self) -> Option<String> {
        match &self.secret {
            Secret::None => None,
            Secret::Given(s) => Some(s.clone()),
            Secret::Find => self.connect.first().and_then(|e| crate::secret::find(e)),
        }
    }

    /// The zenoh configuration; a client tries to reach its router for `within`.
    fn to_zenoh_trying(&self, within: Duration) -> anyhow::Result<zenoh::Config> {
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
        set(&mut c, "connect/timeout_ms", format!("{{ client: {}, peer: -1, router: -1 }}", within.as_millis()))?;
        set(&mut c, "connect/exit_on_failure", "{ client: true, peer: false, router: false }".to_owned())?;
        if let Some(t) = &self.tls {
            let path = |p: &Path| serde_json::to_string(&p.display().to_string());
            set(&mut c, "transport/link/tls/root_ca_certificate", path(&t.ca)?)?;
            // Mutual: the router takes only peers whose certificate the cluster CA signed.
            set(&mut c, "transport/link/tls/enable_mtls", "true".to_owned())?;
            set(&mut c, "transport/link/tls/listen_certificate", path(&t.cert)?)?;
            set(&mut c, "transport/link/tls/listen_private_key", path(&t.key)?)?;
            set(&mut c, "transport/link/tls/connect_certificate", path(&t.cert)?)?;
            set(&mut c, "transport/link/tls/connect_private_key", path(&t.key)?)?;
        }
        if let Some(secret) = &self.current_secret() {
            set(&mut c, "transport/auth/usrpwd/user", serde_json::to_string(crate::secret::USER)?)?;
            set(&mut c, "transport/auth/usrpwd/password", serde_json::to_string(secret)?)?;
        }
        if let Some(d) = &self.secret_dictionary {
            set(&mut c, "transport/auth/usrpwd/dictionary_file", serde_json::to_string(&d.display().to_string())?)?;
        }
        set(&mut c, "transport/link/rx/max_message_size", MAX_MESSAGE_BYTES.to_string())?;
        if let Some(acl) = &self.access_control {
            set(&mut c, "access_control", acl.to_string())?;
        }
        // No admin space, no timestamping: rwm needs neither.
        set(&mut c, "adminspace/enabled", "false".to_owned())?;
        Ok(c)
    }
}

/// Opens a session; names the endpoints on failure. A client that looks its secret up
/// ([`Secret::Find`]) tries in short rounds, each with the secret as it is on disk then
/// (so that it joins a launch that is still writing it), and every other round without one
/// (a file left by a killed launch must not keep it from a router that asks for none: zenoh
/// refuses a session whose user/password handshake the other side does not answer).
pub fn open(net: &NetConfig) -> anyhow::Result<zenoh::Session> {
    let start = std::time::Instant::now();
    let rounds = net.listen.is_empty() && net.secret == Secret::Find;
    let mut round = 0;
    let result = loop {
        let within = if rounds { SECRET_TRY } else { CONNECT_WITHIN };
        let mut this = net.clone();
        if rounds && (round % 2 == 1 || this.current_secret().is_none()) {
            this.secret = Secret::None;
        }
        let r = zenoh::open(this.to_zenoh_trying(within)?).wait().map_err(anyhow::Error::from_boxed);
        if r.is_ok() || !rounds || start.elapsed() + SECRET_TRY > CONNECT_WITHIN {
            break r;
        }
        round += 1;
    };
    let session = result.with_context(|| {
        if net.listen.is_empty() {
            let secret = match (&net.tls, net.current_secret()) {
                (Some(_), _) => "",
                (None, Some(_)) => " (if it was launched again since, its secret changed: reconnect)",
                (None, None) => " (a cluster `rwm launch` started takes only processes with its secret: from another user or machine pass --secret-file)",
            };
            format!("could not reach the cluster at {:?}: is `rwm launch` (or a router) running there?{secret}", net.connect)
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

    #[test]
    fn listening_off_loopback_needs_tls_or_insecure() {
        for e in ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447"] {
            NetConfig::listen(e).validate().unwrap();
        }
        let err = NetConfig::listen("tcp/0.0.0.0:7447").validate().unwrap_err();
        assert!(err.to_string().contains("--insecure") && err.to_string().contains("quic/"), "{err}");
        NetConfig { insecure: true, ..NetConfig::listen("tcp/0.0.0.0:7447") }.validate().unwrap();
        let err = NetConfig::connect("quic/10.0.0.2:7447").validate().unwrap_err();
        assert!(err.to_string().contains("--credentials"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        let tls = Some(Credentials::in_dir(dir.path()));
        let err = NetConfig { tls: tls.clone(), ..NetConfig::connect("tcp/10.0.0.2:7447") }.validate().unwrap_err();
        assert!(err.to_string().contains("use quic/"), "{err}");
        let err = NetConfig { tls, ..NetConfig::listen("quic/0.0.0.0:7447") }.validate().unwrap_err();
        assert!(err.to_string().contains("ca.pem"), "a missing file is named: {err}");
    }
}
