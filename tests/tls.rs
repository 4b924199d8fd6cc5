//! TLS and access control against real processes: a cluster started with
//! `rwm launch --tls` records and trains over mutual TLS (QUIC); a client without a certificate,
//! or with one from another CA, cannot join; a client with a valid certificate of another
//! role cannot publish weights, another process's metrics or another actor's transitions.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::*;
use rwm_protocol::metrics::{names, MetricsMessage};
use rwm_protocol::session::{Credentials, NetConfig};
use rwm_protocol::{Keys, Role, TransitionBatch, Wire};
use zenoh::Wait;

/// `rwm credentials <args>`; its stdout's last line (the folder it wrote).
fn credentials(args: &[&str]) -> String {
    let out = std::process::Command::new(RWM).arg("credentials").args(args).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().trim().lines().last().unwrap().to_owned()
}

/// A client session on `endpoint` with these credentials (none: plain), trying for 4 s.
fn client(endpoint: &str, creds: Option<&Path>) -> zenoh::Result<zenoh::Session> {
    let mut net = NetConfig::connect(endpoint);
    net.tls = creds.map(Credentials::in_dir);
    let mut config = net.to_zenoh().unwrap();
    config.insert_json5("connect/timeout_ms", "{ client: 4000, peer: -1, router: -1 }").unwrap();
    zenoh::open(config).wait()
}

/// [`client`], tried again until it gets in or 30 s pass (the cluster may still be starting).
fn client_within_30_s(endpoint: &str, creds: &Path, who: &str) -> zenoh::Session {
    let end = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        match client(endpoint, Some(creds)) {
            Ok(s) => return s,
            Err(e) => assert!(std::time::Instant::now() < end, "the {who} never got in: {e}"),
        }
    }
}

#[test]
fn a_tls_cluster_runs_and_keeps_strangers_and_impostors_out() {
    let port = rwm_protocol::session::free_local_port().unwrap();
    let cluster = format!("tls-{port}");
    let keys = Keys::new(&cluster).unwrap();
    let ca = tempfile::tempdir().unwrap();
    let ca_s = ca.path().display().to_string();
    credentials(&["init", "--dir", &ca_s, "--cluster", &cluster]);
    let mallory = credentials(&["issue", "--dir", &ca_s, "--role", "actor", "--id", "mallory"]);
    let watcher = credentials(&["issue", "--dir", &ca_s, "--role", "observer", "--id", "watcher"]);
    let run = tempfile::tempdir().unwrap();
    let launch = std::process::Command::new(RWM)
        .args(["launch", "--tls", "--tls-dir", &ca_s, "--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--cluster", &cluster, "--actors", "1", "--ingest-only", "--imaginers", "0", "--duration", "30"])
        .args(["--run-dir", run.path().to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let endpoint = format!("quic/127.0.0.1:{port}");

    // An observer with its certificate sees the cluster's metrics and every weight put.
    let observer = client_within_30_s(&endpoint, Path::new(&watcher), "observer");
    let (metrics, _m) = collect_metrics(&observer, &keys);
    let weights_seen = Arc::new(Mutex::new(0usize));
    let w = weights_seen.clone();
    let _w = observer
        .declare_subscriber(format!("{}/weights/**", keys.prefix()))
        .callback(move |_| *w.lock().unwrap() += 1)
        .wait()
        .unwrap();
    let actor_metric = |name: &str| {
        let key = keys.metrics(Role::Actor, "actor-0");
        metrics.lock().unwrap().iter().rev().filter(|(k, _)| *k == key).find_map(|(_, m)| m.scalars.get(name).copied())
    };
    let end = std::time::Instant::now() + Duration::from_secs(40);
    while actor_metric(names::BATCHES_SENT).is_none_or(|v| v < 5.0) {
        assert!(std::time::Instant::now() < end, "no actor metrics over TLS");
        std::thread::sleep(Duration::from_millis(100));
    }

    // Nobody without a certificate of this cluster's CA gets in: neither a client that trusts
    // the CA but shows no certificate, nor one whose certificate another CA signed.
    let bare = {
        let mut config = NetConfig::connect(&format!("tcp/127.0.0.1:{port}")).to_zenoh().unwrap();
        let set = |c: &mut zenoh::Config, k: &str, v: String| c.insert_json5(k, &v).unwrap();
        set(&mut config, "connect/endpoints", format!("[\"{endpoint}\"]"));
        set(&mut config, "connect/timeout_ms", "{ client: 4000, peer: -1, router: -1 }".into());
        set(
            &mut config,
            "transport/link/tls/root_ca_certificate",
            format!("\"{}\"", ca.path().join("ca.pem").display()),
        );
        zenoh::open(config).wait()
    };
    assert!(bare.is_err(), "a client without a certificate joined");
    let other_ca = tempfile::tempdir().unwrap();
    let other_s = other_ca.path().display().to_string();
    credentials(&["init", "--dir", &other_s, "--cluster", &cluster]);
    let impostor = credentials(&["issue", "--dir", &other_s, "--role", "learner", "--id", "learner"]);
    assert!(client(&endpoint, Some(Path::new(&impostor))).is_err(), "a certificate of another CA was taken");

    // A valid actor certificate gives an actor's rights, not the learner's or another actor's.
    let m = client(&endpoint, Some(Path::new(&mallory))).unwrap();
    let robot = rwm_actors::robot_by_name("pendulum", None, 1, 0).unwrap();
    let spec = rwm_actors::spec_of(&robot, "actor-0");
    let cfg = rwm_nets::policy::PolicyConfig::new(spec.policy_obs_dim(), spec.act_dim());
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _ac = rwm_nets::policy::ActorCritic::new(&vs.root(), &cfg);
    let mut forged = rwm_protocol::Weights {
        protocol_version: rwm_protocol::PROTOCOL_VERSION,
        kind: "policy".into(),
        version: 7,
        spec_digest: rwm_protocol::spec::spec_digest(&spec),
        architecture_json: cfg.to_json(),
        safetensors: rwm_nets::weights::to_safetensors(&vs).unwrap(),
    };
    let fake_metrics = MetricsMessage::now("learner", "learner", 1, [("forged".to_owned(), 1.0)].into());
    let (o, a) = (spec.obs_dim(), spec.act_dim());
    let mut batch = TransitionBatch {
        actor_id: "actor-0".into(),
        seq: 3,
        spec_digest: rwm_protocol::spec::spec_digest(&spec),
        count: 1,
        env: vec![0],
        episode: vec![0],
        step: vec![0],
        obs: vec![777.0; o],
        action: vec![0.0; a],
        reward: vec![0.0],
        next_obs: vec![777.0; o],
        next_privileged: vec![0.0; spec.priv_dim()],
        terminated: vec![false],
        truncated: vec![false],
        command: vec![0.0; spec.cmd_dim()],
        ..Default::default()
    };
    for _ in 0..5 {
        m.put(keys.policy_weights(), forged.to_bytes()).wait().unwrap();
        m.put(keys.metrics(Role::Learner, "learner"), fake_metrics.to_bytes()).wait().unwrap();
        m.put(keys.actor_transitions("actor-0"), batch.to_bytes()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(300));
    }
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(*weights_seen.lock().unwrap(), 0, "a forged policy got past the router");
    assert_eq!(actor_metric(names::POLICY_VERSION), Some(0.0), "the actor took a policy nobody trained");
    assert!(
        !metrics.lock().unwrap().iter().any(|(_, m)| m.scalars.contains_key("forged")),
        "forged learner metrics got past the router"
    );
    drop(m);

    let (ok, out, err) = finish(launch, Duration::from_secs(120));
    assert!(ok, "{err}");
    assert_eq!(last_json(&out)["outcome"]["reason"], "time budget reached", "{out}");
    let data = rwm_protocol::log::read_dataset(&[run.path().join("mcap")]).unwrap();
    let ours: Vec<&TransitionBatch> = data.batches.iter().filter(|b| b.actor_id == "actor-0").collect();
    assert!(ours.len() >= 5, "the TLS cluster recorded the actor: {} batches", ours.len());
    assert!(ours.iter().all(|b| b.obs.iter().all(|&x| x != 777.0)), "another actor's forged batch was recorded");
}

/// Runs `cmd` and asserts it succeeded.
fn sh(cmd: &[&str]) {
    let out = std::process::Command::new(cmd[0]).args(&cmd[1..]).output().unwrap();
    assert!(out.status.success(), "{cmd:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Two network namespaces joined by a veth pair, removed when dropped: two machines.
struct TwoHosts {
    a: String,
    b: String,
}

impl TwoHosts {
    /// `None` when this process may not make namespaces (not root, or no `ip`).
    fn new(tag: &str) -> Option<TwoHosts> {
        // SAFETY: geteuid(2) has no preconditions.
        #[allow(unsafe_code)]
        let root = unsafe { libc::geteuid() } == 0;
        let has_ip = std::process::Command::new("ip").arg("-V").output().is_ok_and(|o| o.status.success());
        if !root || !has_ip {
            return None;
        }
        let hosts = TwoHosts { a: format!("rwm-{tag}-a"), b: format!("rwm-{tag}-b") };
        let (a, b) = (hosts.a.as_str(), hosts.b.as_str());
        let (va, vb) = (format!("v{tag}a"), format!("v{tag}b"));
        sh(&["ip", "netns", "add", a]);
        sh(&["ip", "netns", "add", b]);
        sh(&["ip", "link", "add", &va, "type", "veth", "peer", "name", &vb]);
        sh(&["ip", "link", "set", &va, "netns", a]);
        sh(&["ip", "link", "set", &vb, "netns", b]);
        sh(&["ip", "-n", a, "addr", "add", "10.77.0.1/24", "dev", &va]);
        sh(&["ip", "-n", b, "addr", "add", "10.77.0.2/24", "dev", &vb]);
        for (ns, dev) in [(a, va.as_str()), (b, vb.as_str())] {
            sh(&["ip", "-n", ns, "link", "set", dev, "up"]);
            sh(&["ip", "-n", ns, "link", "set", "lo", "up"]);
        }
        Some(hosts)
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for ns in [&self.a, &self.b] {
            let _ = std::process::Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// The two-machine set-up of docs/security.md, step by step, on two network namespaces: the CA and an
/// actor's credentials made on machine A, `rwm launch --tls` there on its own address; on
/// machine B an actor with its credentials joins and is recorded. Without TLS the launcher
/// refuses that address. Needs root for the namespaces.
#[test]
fn an_actor_on_a_second_machine_joins_over_tls() {
    let tag = format!("{}", std::process::id() % 10_000);
    let Some(hosts) = TwoHosts::new(&tag) else {
        eprintln!("skipped: making network namespaces needs root and iproute2");
        return;
    };
    let ca = tempfile::tempdir().unwrap();
    let ca_s = ca.path().display().to_string();
    credentials(&["init", "--dir", &ca_s, "--cluster", "lab"]);
    let robot_b = credentials(&["issue", "--dir", &ca_s, "--role", "actor", "--id", "robot-b"]);
    let run = tempfile::tempdir().unwrap();
    let in_ns = |ns: &str| {
        let mut c = std::process::Command::new("ip");
        c.args(["netns", "exec", ns, RWM]);
        c
    };
    let plain = in_ns(&hosts.a)
        .args(["launch", "--listen", "tcp/10.77.0.1:7447", "--cluster", "lab", "--duration", "1"])
        .output()
        .unwrap();
    assert!(!plain.status.success(), "listening off loopback without TLS was allowed");
    assert!(String::from_utf8_lossy(&plain.stderr).contains("--insecure"));
    let launch = in_ns(&hosts.a)
        .args(["launch", "--tls", "--tls-dir", &ca_s, "--listen", "tcp/10.77.0.1:7447", "--tls-host", "10.77.0.1"])
        .args(["--cluster", "lab", "--actors", "0", "--ingest-only", "--imaginers", "0", "--duration", "25"])
        .args(["--run-dir", run.path().to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let actor = in_ns(&hosts.b)
        .args(["actor", "--connect", "quic/10.77.0.1:7447", "--cluster", "lab", "--credentials", &robot_b])
        .args(["--id", "robot-b", "--robot", "pendulum", "--envs", "2", "--realtime", "--max-steps", "300"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (ok, out, err) = finish(actor, Duration::from_secs(60));
    assert!(ok, "{err}");
    assert_eq!(last_json(&out)["recorder_confirmed"], true, "{out}");
    let (ok, _out, err) = finish(launch, Duration::from_secs(90));
    assert!(ok, "{err}");
    let data = rwm_protocol::log::read_dataset(&[run.path().join("mcap")]).unwrap();
    let steps: u32 = data.batches.iter().filter(|b| b.actor_id == "robot-b").map(|b| b.count).sum();
    assert_eq!(steps, 600, "300 steps x 2 environments from the second machine, all recorded");
}

/// A stolen child key cannot pose as the launcher: a router listening with an actor's
/// certificate (signed by the cluster's CA, so the handshake's chain is sound) is refused by
/// every client, because a child's certificate names no host and is for client
/// authentication only; a router with the launcher's certificate on the same CA is reached.
#[test]
fn a_child_certificate_posing_as_the_router_is_refused() {
    let ca = tempfile::tempdir().unwrap();
    let ca_s = ca.path().display().to_string();
    credentials(&["init", "--dir", &ca_s, "--cluster", "pose"]);
    let stolen = credentials(&["issue", "--dir", &ca_s, "--role", "actor", "--id", "stolen"]);
    let robot = credentials(&["issue", "--dir", &ca_s, "--role", "actor", "--id", "robot"]);
    let launcher = credentials(&["issue", "--dir", &ca_s, "--role", "launcher", "--id", "launcher"]);
    let router = |creds: &str| {
        let port = rwm_protocol::session::free_local_port().unwrap();
        let endpoint = format!("quic/127.0.0.1:{port}");
        let mut net = NetConfig::listen(&endpoint);
        net.tls = Some(Credentials::in_dir(Path::new(creds)));
        (rwm_protocol::session::open(&net).unwrap(), endpoint)
    };
    let (_impostor, at) = router(&stolen);
    assert!(client(&at, Some(Path::new(&robot))).is_err(), "a client took an actor's certificate as its router's");
    let (_real, at) = router(&launcher);
    client(&at, Some(Path::new(&robot))).expect("the launcher's certificate is a router's");
}

/// A certificate issued while the cluster runs joins it: the launcher sees it in its TLS
/// folder, opens its router again with the new access control, and the new actor's
/// transitions are recorded; the actor that was there before goes on being recorded.
#[test]
fn a_certificate_issued_after_launch_joins() {
    let port = rwm_protocol::session::free_local_port().unwrap();
    let cluster = format!("late-{port}");
    let keys = Keys::new(&cluster).unwrap();
    let ca = tempfile::tempdir().unwrap();
    let ca_s = ca.path().display().to_string();
    credentials(&["init", "--dir", &ca_s, "--cluster", &cluster]);
    let watcher = credentials(&["issue", "--dir", &ca_s, "--role", "observer", "--id", "watcher"]);
    let run = tempfile::tempdir().unwrap();
    let launch = std::process::Command::new(RWM)
        .args(["launch", "--tls", "--tls-dir", &ca_s, "--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--cluster", &cluster, "--actors", "1", "--ingest-only", "--imaginers", "0", "--duration", "45"])
        .args(["--run-dir", run.path().to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let endpoint = format!("quic/127.0.0.1:{port}");
    let observer = client_within_30_s(&endpoint, Path::new(&watcher), "observer");
    let (metrics, _m) = collect_metrics(&observer, &keys);
    let metric = |id: &str, name: &str| {
        let key = keys.metrics(Role::Actor, id);
        metrics.lock().unwrap().iter().rev().filter(|(k, _)| *k == key).find_map(|(_, m)| m.scalars.get(name).copied())
    };
    let end = std::time::Instant::now() + Duration::from_secs(40);
    while metric("actor-0", names::BATCHES_SENT).is_none_or(|v| v < 3.0) {
        assert!(std::time::Instant::now() < end, "no actor metrics over TLS");
        std::thread::sleep(Duration::from_millis(100));
    }

    let late = credentials(&["issue", "--dir", &ca_s, "--role", "actor", "--id", "late"]);
    let actor = std::process::Command::new(RWM)
        .args(["actor", "--connect", &endpoint, "--cluster", &cluster, "--credentials", &late])
        .args(["--id", "late", "--robot", "pendulum", "--envs", "2", "--realtime", "--max-steps", "200"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (ok, out, err) = finish(actor, Duration::from_secs(60));
    assert!(ok, "{err}");
    assert_eq!(last_json(&out)["recorder_confirmed"], true, "{out}\n{err}");
    let (ok, out, err) = finish(launch, Duration::from_secs(90));
    assert!(ok, "{err}");
    assert!(err.contains("admitted actor/late"), "{err}");
    assert_eq!(last_json(&out)["outcome"]["reason"], "time budget reached", "{out}");
    let data = rwm_protocol::log::read_dataset(&[run.path().join("mcap")]).unwrap();
    let steps: u32 = data.batches.iter().filter(|b| b.actor_id == "late").map(|b| b.count).sum();
    assert_eq!(steps, 400, "200 steps x 2 environments from the certificate issued after launch");
    let last = |id: &str| data.batches.iter().filter(|b| b.actor_id == id).map(|b| b.sent_unix_ns).max().unwrap();
    assert!(last("actor-0") > last("late"), "the first actor was not recorded after the router reopened");
}
