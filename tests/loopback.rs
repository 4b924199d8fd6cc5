//! A cluster on loopback without TLS takes only processes that prove its launch's secret:
//! another local user's process, or a container sharing the network, cannot open a session
//! to it, so it cannot put a policy. Processes of the launching user find the secret and
//! join as before.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::os::unix::fs::PermissionsExt;
use std::time::{Duration, Instant};

use common::*;
use rwm_protocol::session::{NetConfig, Secret};
use rwm_protocol::Role;
use zenoh::Wait;

/// Opens a client session with `secret`, trying for 3 s.
fn try_open(endpoint: &str, secret: Secret) -> Result<zenoh::Session, String> {
    let mut net = NetConfig::connect(endpoint);
    net.secret = secret;
    let mut c = net.to_zenoh().unwrap();
    c.insert_json5("connect/timeout_ms", "{ client: 3000, peer: -1, router: -1 }").unwrap();
    zenoh::open(c).wait().map_err(|e| e.to_string())
}

fn alive(session: &zenoh::Session, key: String) -> bool {
    let replies = session.liveliness().get(key).timeout(Duration::from_millis(500)).wait().unwrap();
    let mut found = false;
    while let Ok(r) = replies.recv() {
        found |= r.result().is_ok();
    }
    found
}

/// `rwm launch` on loopback: the secret file is private while it runs and gone after; a
/// session without the secret, or with another, is refused at the handshake, so it can put
/// nothing (no policy either); the test's own session and an actor attached later find the
/// secret and join.
#[test]
fn a_process_without_the_launchs_secret_cannot_put_a_policy() {
    let port = rwm_protocol::session::free_local_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cluster = format!("secret-{port}");
    let dir = tempfile::tempdir().unwrap();
    let launch = std::process::Command::new(RWM)
        .args(["launch", "--listen", &endpoint, "--cluster", &cluster, "--duration", "60"])
        .args(["--run-dir", dir.path().join("run").to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let keys = rwm_protocol::Keys::new(&cluster).unwrap();
    // Ours: the same user as the launcher, so it finds the secret, even while the launch starts.
    let ours = rwm_protocol::session::open(&NetConfig::connect(&endpoint)).unwrap();
    let end = Instant::now() + Duration::from_secs(60);
    while !alive(&ours, keys.alive(Role::Actor, "actor-0")) {
        assert!(Instant::now() < end, "the launched actor did not come alive");
        std::thread::sleep(Duration::from_millis(100));
    }
    let file = rwm_protocol::secret::path_for(&endpoint).unwrap();
    let mode = std::fs::metadata(&file).unwrap().permissions().mode();
    assert_eq!(mode & 0o077, 0, "{} is readable by others: {mode:o}", file.display());
    let folder = std::fs::metadata(file.parent().unwrap()).unwrap().permissions().mode();
    assert_eq!(folder & 0o077, 0, "the secrets folder is open to others: {folder:o}");

    let none = try_open(&endpoint, Secret::None);
    assert!(none.is_err(), "a session without the secret was let in");
    let wrong = try_open(&endpoint, Secret::Given("0".repeat(64)));
    assert!(wrong.is_err(), "a session with another secret was let in");

    // A robot attached later, by the launching user, joins without being given anything.
    let late = std::process::Command::new(RWM)
        .args(["actor", "--id", "late", "--connect", &endpoint, "--cluster", &cluster, "--envs", "2"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let end = Instant::now() + Duration::from_secs(30);
    while !alive(&ours, keys.alive(Role::Actor, "late")) {
        assert!(Instant::now() < end, "an actor of the launching user could not attach");
        std::thread::sleep(Duration::from_millis(100));
    }
    interrupt(&late);
    let (ok, _, err) = finish(late, Duration::from_secs(30));
    assert!(ok, "{err}");

    drop(ours);
    interrupt(&launch);
    let (ok, _, err) = finish(launch, Duration::from_secs(120));
    assert!(ok, "{err}");
    assert!(!file.exists(), "the secret outlived its launch");
}

/// A secret left by a launch that was killed does not keep a client out of a router that
/// asks for none (a test's hub, or a later process on the same port).
#[test]
fn a_stale_secret_does_not_keep_a_client_from_a_router_without_one() {
    let port = rwm_protocol::session::free_local_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let stale = rwm_protocol::secret::LaunchSecret::create(&endpoint).unwrap();
    let _router = rwm_protocol::session::open(&NetConfig::listen(&endpoint)).unwrap();
    assert_eq!(rwm_protocol::secret::find(&endpoint).as_deref(), Some(stale.secret.as_str()));
    rwm_protocol::session::open(&NetConfig::connect(&endpoint)).expect("the stale secret kept the client out");
}
