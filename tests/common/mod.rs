//! Helpers for the end-to-end tests: real `rwm` processes over real zenoh
//! sessions on loopback, each test on its own free port and cluster name.
#![allow(dead_code, missing_docs, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rwm_protocol::metrics::MetricsMessage;
use rwm_protocol::session::{free_local_port, open, NetConfig};
use rwm_protocol::{Keys, Role};
use zenoh::Wait;

pub const RWM: &str = env!("CARGO_BIN_EXE_rwm");

/// A router session owned by the test (the hub the processes connect to), which
/// also collects every metrics message.
pub struct Hub {
    pub endpoint: String,
    pub cluster: String,
    pub keys: Keys,
    pub session: zenoh::Session,
    pub metrics: MetricsLog,
    spawned: Mutex<Vec<u32>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl Drop for Hub {
    /// A failing test must not leave processes behind.
    #[allow(unsafe_code)]
    fn drop(&mut self) {
        // Only after a failure: a passing test has reaped its children itself.
        if !std::thread::panicking() {
            return;
        }
        for &pid in self.spawned.lock().unwrap_or_else(|p| p.into_inner()).iter() {
            // SAFETY: kill(2) on a process this hub spawned; ESRCH once it has exited.
            unsafe {
                libc::kill(pid as i32, libc::SIGKILL);
            }
        }
    }
}

impl Hub {
    pub fn new(name: &str) -> Hub {
        let port = free_local_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let cluster = format!("{name}-{port}");
        let keys = Keys::new(&cluster).unwrap();
        let session = open(&NetConfig::listen(&endpoint)).unwrap();
        let (metrics, sub) = collect_metrics(&session, &keys);
        Hub { endpoint, cluster, keys, session, metrics, spawned: Mutex::new(Vec::new()), _sub: sub }
    }

    /// Starts `rwm <args> --connect ... --cluster ...`, stdout and stderr piped.
    pub fn spawn(&self, args: &[&str]) -> Child {
        self.spawn_via(&self.endpoint, args)
    }

    /// Starts `rwm <args> --connect <endpoint> --cluster ...`: a process that reaches the
    /// hub another way (through a relay the test can cut).
    pub fn spawn_via(&self, endpoint: &str, args: &[&str]) -> Child {
        let child = Command::new(RWM)
            .args(args)
            .args(["--connect", endpoint, "--cluster", &self.cluster])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        self.spawned.lock().unwrap().push(child.id());
        child
    }

    pub fn is_alive(&self, role: Role, id: &str) -> bool {
        let replies = self
            .session
            .liveliness()
            .get(self.keys.alive(role, id))
            .timeout(Duration::from_millis(500))
            .wait()
            .unwrap();
        let mut found = false;
        while let Ok(r) = replies.recv() {
            found |= r.result().is_ok();
        }
        found
    }

    pub fn wait_alive(&self, role: Role, id: &str, timeout: Duration) {
        let end = Instant::now() + timeout;
        while !self.is_alive(role, id) {
            assert!(Instant::now() < end, "{role} {id} did not come alive within {timeout:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The last value of metric `name` reported by `role`/`id`.
    pub fn last_metric(&self, role: Role, id: &str, name: &str) -> Option<f64> {
        let key = self.keys.metrics(role, id);
        self.metrics
            .lock()
            .unwrap()
            .iter()
            .rev()
            .filter(|(k, _)| *k == key)
            .find_map(|(_, m)| m.scalars.get(name).copied())
    }

    /// Whether any process of `role` published metric `name`.
    pub fn heard(&self, role: Role, name: &str) -> bool {
        self.metrics.lock().unwrap().iter().any(|(_, m)| m.role == role.as_str() && m.scalars.contains_key(name))
    }

    /// Roles that published at least one metrics message.
    pub fn roles_heard(&self) -> Vec<String> {
        let mut roles: Vec<String> = self.metrics.lock().unwrap().iter().map(|(_, m)| m.role.clone()).collect();
        roles.sort();
        roles.dedup();
        roles
    }

    pub fn wait_metric(&self, role: Role, id: &str, name: &str, pred: impl Fn(f64) -> bool, timeout: Duration) -> f64 {
        let end = Instant::now() + timeout;
        loop {
            if let Some(v) = self.last_metric(role, id, name) {
                if pred(v) {
                    return v;
                }
            }
            assert!(
                Instant::now() < end,
                "metric {name} of {role} {id} never satisfied the condition (last {:?})",
                self.last_metric(role, id, name)
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// Every metrics message `session` receives from the cluster of `keys`, with its key, for
/// as long as the subscriber lives.
pub type MetricsLog = Arc<Mutex<Vec<(String, MetricsMessage)>>>;

pub fn collect_metrics(session: &zenoh::Session, keys: &Keys) -> (MetricsLog, zenoh::pubsub::Subscriber<()>) {
    let metrics: MetricsLog = Arc::default();
    let sink = metrics.clone();
    let sub = session
        .declare_subscriber(keys.all_metrics())
        .callback(move |s| {
            if let Ok(m) = MetricsMessage::from_bytes(&s.payload().to_bytes()) {
                sink.lock().unwrap().push((s.key_expr().as_str().to_owned(), m));
            }
        })
        .wait()
        .unwrap();
    (metrics, sub)
}

#[allow(unsafe_code)]
pub fn interrupt(child: &Child) {
    // SAFETY: kill(2) on a child we spawned.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
}

/// Waits for a child to exit (killing it after `timeout`) and returns (success, stdout, stderr).
pub fn finish(mut child: Child, timeout: Duration) -> (bool, String, String) {
    let end = Instant::now() + timeout;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > end {
            let _ = child.kill();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    let mut err = String::new();
    child.stdout.take().unwrap().read_to_string(&mut out).unwrap();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    (status.success(), out, err)
}

/// The last JSON object printed on stdout.
pub fn last_json(stdout: &str) -> serde_json::Value {
    stdout
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok().filter(|v| v.is_object()))
        .unwrap_or_else(|| panic!("no JSON summary in stdout:\n{stdout}"))
}

pub fn count_by_actor(dir: &Path) -> BTreeMap<String, Vec<(u64, u32)>> {
    let data = rwm_protocol::log::read_dataset(&[dir.to_owned()]).unwrap();
    let mut m: BTreeMap<String, Vec<(u64, u32)>> = BTreeMap::new();
    for b in &data.batches {
        m.entry(b.actor_id.clone()).or_default().push((b.seq, b.count));
    }
    m
}
