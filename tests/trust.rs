//! Bounded trust at the learner, against real processes on loopback. A forged client on
//! the cluster's zenoh network (which any local process is, on a loopback cluster) sends
//! rollouts of huge rewards, batches in another actor's name, a flood of transitions and
//! a flood of context requests. The learner refuses and counts what it must, keeps the
//! other members' share, stays bounded in memory and loop latency, and never exits.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::*;
use rwm_protocol::metrics::names;
use rwm_protocol::spec::spec_digest;
use rwm_protocol::{ContextRequest, Contexts, RobotSpec, Role, Rollout, TransitionBatch, Weights, Wire};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// A learner that only fills D (the world model never trains), with room for 2,000
/// transitions, reporting every 0.5 s; imaginers of 16 environments.
const FILL_ONLY: &str = r#"
[learner]
report_every_s = 0.5

[learner.mbpo]
min_transitions = 100000000
replay_capacity = 2000

[learner.mbpo.world_model]
history = 8
forecast = 4

[evaluation]
every_s = 0.0

[imaginers]
envs = 16
steps = 8
"#;

/// A small learning cluster: the first policy a few seconds after the start, one imaginer
/// of 16 environments x 8 steps.
const LEARNING: &str = r#"
[actors]
count = 1
envs = 16

[learner]
report_every_s = 0.5

[learner.mbpo]
min_transitions = 600
warmup_model_steps = 10
publish_model_every = 5
gru_hidden = 16
head_hidden = 16
policy_hidden = [16, 16]

[learner.mbpo.world_model]
history = 8
forecast = 4
batch = 16

[evaluation]
every_s = 0.0
stop_on_success = false

[imaginers]
count = 1
envs = 16
steps = 8
"#;

fn write_config(dir: &Path, text: &str) -> String {
    let path = dir.join("cluster.toml");
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

/// Learner `lrn` on `config`, alive.
fn learner(hub: &Hub, dir: &Path, config: &str) -> std::process::Child {
    let ckpt = dir.join("ckpt").display().to_string();
    let child = hub.spawn(&["learner", "--id", "lrn", "--config", config, "--checkpoint-dir", &ckpt]);
    hub.wait_alive(Role::Learner, "lrn", Duration::from_secs(30));
    child
}

/// Pendulum actor `a0`: 2 environments at real time (100 transitions/s), 4 steps a batch,
/// unlogged (no recorder in these clusters).
fn actor_a0(hub: &Hub) -> std::process::Child {
    let args = ["actor", "--id", "a0", "--envs", "2", "--steps-per-batch", "4", "--realtime", "--wait-recorder-s", "0"];
    let mut child = hub.spawn(&args);
    let end = Instant::now() + Duration::from_secs(30);
    while hub.last_metric(Role::Actor, "a0", names::BATCHES_SENT).is_none_or(|v| v < 3.0) {
        if let Some(status) = child.try_wait().unwrap() {
            let (_, out, err) = finish(child, Duration::from_secs(1));
            panic!("actor a0 exited ({status}):\n{out}\n{err}");
        }
        if Instant::now() > end {
            let (_, out, err) = finish(child, Duration::from_secs(0));
            panic!("actor a0 sent no batch in 30 s:\n{out}\n{err}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child
}

fn cluster_spec(session: &zenoh::Session, keys: &rwm_protocol::Keys) -> RobotSpec {
    let replies = session.get(keys.cluster_spec()).timeout(Duration::from_secs(5)).wait().unwrap();
    RobotSpec::from_bytes(&replies.recv().unwrap().result().unwrap().payload().to_bytes()).unwrap()
}

/// A well-formed batch of `count` transitions of `spec` in the name of `actor`, one
/// episode (`episode`) of one environment.
fn batch(spec: &RobotSpec, actor: &str, seq: u64, episode: u64, count: usize) -> Vec<u8> {
    let (o, a, c, k) = (spec.obs_dim(), spec.act_dim(), spec.priv_dim(), spec.cmd_dim());
    let mut b = TransitionBatch {
        actor_id: actor.into(),
        seq,
        spec_digest: spec_digest(spec),
        count: count as u32,
        env: vec![0; count],
        episode: vec![episode; count],
        step: (0..count as u32).collect(),
        obs: vec![0.5; count * o],
        action: vec![0.5; count * a],
        reward: vec![0.0; count],
        next_obs: vec![0.5; count * o],
        next_privileged: vec![0.0; count * c],
        terminated: vec![false; count],
        truncated: vec![false; count],
        command: vec![0.0; count * k],
        ..Default::default()
    };
    b.to_bytes()
}

fn put(session: &zenoh::Session, key: String, bytes: Vec<u8>) {
    session.put(key, bytes).congestion_control(CongestionControl::Block).wait().unwrap();
}

/// Stops `child` with SIGINT and returns its JSON summary.
fn stop(child: std::process::Child) -> serde_json::Value {
    interrupt(&child);
    let (ok, out, err) = finish(child, Duration::from_secs(60));
    assert!(ok, "{err}");
    last_json(&out)
}

/// A shape-valid rollout of `spec`'s policy: 4 environments x 8 steps, every reward
/// `reward`, made with policy `version` by imaginer `evil`.
fn forged_rollout(spec: &RobotSpec, version: u64, reward: f32) -> Vec<u8> {
    let (p, a, n) = (spec.policy_obs_dim(), spec.act_dim(), 4 * 8);
    let mut r = Rollout {
        imaginer_id: "evil".into(),
        policy_version: version,
        envs: 4,
        steps: 8,
        policy_obs: vec![0.1; n * p],
        action: vec![0.0; n * a],
        log_prob: vec![-1.0; n],
        value: vec![0.0; n],
        reward: vec![reward; n],
        terminated: vec![false; n],
        truncated: vec![false; n],
        timeout_value: vec![0.0; n],
        last_policy_obs: vec![0.1; 4 * p],
        ..Default::default()
    };
    r.to_bytes()
}

/// Regression: five shape-valid rollouts of rewards of 1e20 (one per policy version) made
/// the learner exit ("PPO update diverged: loss is inf") five times in 45 s and the
/// launcher stopped the cluster. Under `rwm launch`, one rollout of 1e20 and then one
/// rollout of forged high rewards per policy version, from an imaginer of its own: each
/// is refused and counted, the honest imaginer's updates go on, nothing forged is trained
/// on, and the learner is never restarted.
#[test]
fn rollouts_of_huge_rewards_are_refused_and_the_learner_lives_on() {
    let port = rwm_protocol::session::free_local_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cluster = format!("trust-{port}");
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path(), LEARNING);
    let launch = std::process::Command::new(RWM)
        .args(["launch", "--listen", &endpoint, "--cluster", &cluster, "--config", &config, "--duration", "90"])
        .args(["--run-dir", dir.path().join("run").to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let session = rwm_protocol::session::open(&rwm_protocol::session::NetConfig::connect(&endpoint)).unwrap();
    let keys = rwm_protocol::Keys::new(&cluster).unwrap();
    let (metrics, _sub) = collect_metrics(&session, &keys);
    let version = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let seen = version.clone();
    let _weights = session
        .declare_subscriber(keys.policy_weights())
        .callback(move |s| {
            if let Ok(w) = Weights::from_bytes(&s.payload().to_bytes()) {
                seen.fetch_max(w.version, std::sync::atomic::Ordering::Relaxed);
            }
        })
        .wait()
        .unwrap();
    let current = || version.load(std::sync::atomic::Ordering::Relaxed);
    let learner_metric = |name: &str| {
        let key = keys.metrics(Role::Learner, "learner");
        metrics.lock().unwrap().iter().rev().filter(|(k, _)| *k == key).find_map(|(_, m)| m.scalars.get(name).copied())
    };
    let end = Instant::now() + Duration::from_secs(60);
    while current() == 0 {
        assert!(Instant::now() < end, "no policy within 60 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    let spec = cluster_spec(&session, &keys);
    let evil = keys.imaginer_rollouts("evil");

    let first = current();
    put(&session, evil.clone(), forged_rollout(&spec, first, 1e20));
    let mut sent = 1;
    let mut last = first;
    let end = Instant::now() + Duration::from_secs(40);
    while sent < 6 && Instant::now() < end {
        let v = current();
        if v > last {
            put(&session, evil.clone(), forged_rollout(&spec, v, 1e3));
            (sent, last) = (sent + 1, v);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(sent, 6, "the policy did not move on five times in 40 s");
    // The honest imaginer still moves the policy on.
    let end = Instant::now() + Duration::from_secs(30);
    while current() < last + 2 {
        assert!(Instant::now() < end, "no honest update after the forged rollouts");
        std::thread::sleep(Duration::from_millis(50));
    }
    // The learner's reports (every 0.5 s) count them as bad messages.
    let end = Instant::now() + Duration::from_secs(10);
    while learner_metric(names::BAD_MESSAGES).is_none_or(|bad| bad < 4.0) {
        assert!(Instant::now() < end, "{:?} bad messages counted", learner_metric(names::BAD_MESSAGES));
        std::thread::sleep(Duration::from_millis(50));
    }

    interrupt(&launch);
    let (ok, out, err) = finish(launch, Duration::from_secs(120));
    assert!(ok, "{err}");
    let summary = last_json(&out);
    let restarts = &summary["outcome"]["restarts"]["learner"];
    assert!(restarts.is_null() || restarts == 0, "the learner was restarted: {summary}");
    let learner = &summary["learner"];
    let refused = learner["trust"]["rollouts_refused"]["reward"].as_u64().unwrap_or(0);
    // A forged rollout that arrived after the next update is stale instead.
    assert!(refused >= 4, "{refused} of {sent} refused for their rewards: {learner}");
    assert_eq!(learner["trust"]["updates_skipped"], 0, "{learner}");
    assert!(learner["policy_version"].as_u64().unwrap() >= last + 2, "{learner}");
    // Honest rollouts are 16 x 8 transitions, forged ones 4 x 8: none was trained on.
    let imagined = learner["imagined_transitions"].as_u64().unwrap();
    assert!(imagined > 0 && imagined % (16 * 8) == 0, "{imagined} imagined transitions: {learner}");
}

/// Regression: the learner did not check a payload's actor id against its key's, so any
/// actor could splice rows into another actor's trajectories. Batches on `actor/x` that
/// name a0 are refused and counted; D holds a0's own transitions only.
#[test]
fn a_batch_in_another_actors_name_is_refused_at_the_learner() {
    let hub = Hub::new("splice");
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path(), FILL_ONLY);
    let lrn = learner(&hub, dir.path(), &config);
    let a0 = actor_a0(&hub);
    let spec = cluster_spec(&hub.session, &hub.keys);
    for seq in 0..5 {
        put(&hub.session, hub.keys.actor_transitions("x"), batch(&spec, "a0", 1_000 + seq, 1_000 + seq, 50));
    }
    hub.wait_metric(Role::Learner, "lrn", names::BAD_MESSAGES, |v| v >= 5.0, Duration::from_secs(20));
    let actor = stop(a0);
    std::thread::sleep(Duration::from_millis(500));
    let summary = stop(lrn);
    let trust = &summary["trust"];
    assert_eq!(trust["transitions_refused"]["actor_id"], 5, "{summary}");
    // a0's data, under its name or (once its liveliness went) among the departed actors'.
    let held = trust["replay_by_actor"].as_object().unwrap();
    assert!(held.keys().all(|k| k == "a0" || k == "(departed)"), "{summary}");
    let (ingested, sent) = (summary["transitions"].as_u64().unwrap(), actor["transitions_sent"].as_u64().unwrap());
    assert!(ingested <= sent && ingested + 64 >= sent, "{ingested} ingested, a0 sent {sent}: {summary}");
}

/// A flooding actor fills D with its own data only: with room for 2,000 transitions, an
/// actor that sends 20,000 in a few seconds leaves a0, which sends about 100 a second,
/// every transition it sent (before, eviction took the oldest of anyone's, and a0 kept
/// only what came after the flood).
#[test]
fn a_flooding_actor_keeps_to_its_share_of_the_replay() {
    let hub = Hub::new("flood");
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path(), FILL_ONLY);
    let lrn = learner(&hub, dir.path(), &config);
    let a0 = actor_a0(&hub);
    let spec = cluster_spec(&hub.session, &hub.keys);
    for seq in 0..40 {
        put(&hub.session, hub.keys.actor_transitions("flood"), batch(&spec, "flood", seq, seq, 500));
        std::thread::sleep(Duration::from_millis(100));
    }
    hub.wait_metric(Role::Learner, "lrn", names::INGESTED, |v| v >= 20_000.0, Duration::from_secs(20));
    // The learner first, so that a0 is still one of its actors.
    let summary = stop(lrn);
    let _ = stop(a0);
    let shares = &summary["trust"]["replay_by_actor"];
    let (a0_held, flood_held) = (shares["a0"].as_u64().unwrap_or(0), shares["flood"].as_u64().unwrap_or(0));
    let a0_ingested = summary["transitions"].as_u64().unwrap() - 40 * 500;
    assert!(a0_ingested > 200, "{summary}");
    assert!(a0_held >= a0_ingested.min(900), "a0 holds {a0_held} of its {a0_ingested}: {summary}");
    assert!(flood_held >= 500 && a0_held + flood_held <= 2000, "{summary}");
}

/// The resident set size of process `pid`, in bytes.
fn rss(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb = status.lines().find_map(|l| l.strip_prefix("VmRSS:")).unwrap();
    kb.trim().trim_end_matches("kB").trim().parse::<u64>().unwrap() * 1024
}

/// Asks for `count` start histories; the reply's contexts, or its error text.
fn ask_contexts(hub: &Hub, count: u32) -> Result<Contexts, String> {
    let mut req = ContextRequest { imaginer_id: "probe".into(), count, history: 0, ..Default::default() };
    let replies =
        hub.session.get(hub.keys.replay_contexts()).payload(req.to_bytes()).timeout(Duration::from_secs(5)).wait();
    let reply = replies.unwrap().recv().map_err(|_| "no reply within 5 s".to_owned())?;
    match reply.result() {
        Ok(s) => Ok(Contexts::from_bytes(&s.payload().to_bytes()).unwrap()),
        Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
    }
}

/// Regression: context requests were queued by payload bytes, so empty ones were taken
/// without limit, and each could ask for 64 M floats built in the learner's loop. 10,000
/// empty requests and 50 of the largest size leave the learner's memory and the period of
/// its reports (made once per loop turn) bounded, and a real request is answered after.
#[test]
fn a_flood_of_context_requests_leaves_the_learner_bounded() {
    let hub = Hub::new("contexts");
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path(), FILL_ONLY);
    let lrn = learner(&hub, dir.path(), &config);
    let a0 = actor_a0(&hub);
    hub.wait_metric(Role::Learner, "lrn", names::REPLAY_TRANSITIONS, |v| v >= 200.0, Duration::from_secs(30));
    // 16 imagined environments and a quarter more: 20 histories at most.
    assert_eq!(ask_contexts(&hub, 20).unwrap().count, 20);
    let too_many = ask_contexts(&hub, 65_536).unwrap_err();
    assert!(too_many.contains("between 1 and 20") && too_many.contains("imaginers.envs"), "{too_many}");

    let before = rss(lrn.id());
    let started_ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_millis() as u64;
    let mut largest = ContextRequest { count: 65_536, history: 0, ..Default::default() };
    let largest = largest.to_bytes();
    for i in 0..10_050 {
        let get = hub.session.get(hub.keys.replay_contexts()).timeout(Duration::from_secs(5));
        let get = if i % 200 == 0 { get.payload(largest.clone()) } else { get };
        get.callback(|_| {}).wait().unwrap();
    }
    std::thread::sleep(Duration::from_secs(3));
    let after = rss(lrn.id());
    assert!(after < before + (64 << 20), "RSS {} MiB -> {} MiB", before >> 20, after >> 20);
    assert_eq!(ask_contexts(&hub, 20).unwrap().count, 20, "a real request is answered after the flood");

    // One report per 0.5 s throughout: no loop turn took long.
    let key = hub.keys.metrics(Role::Learner, "lrn");
    let mut times: Vec<u64> = hub
        .metrics
        .lock()
        .unwrap()
        .iter()
        .filter(|(k, m)| *k == key && m.unix_ms + 1_000 >= started_ms)
        .map(|(_, m)| m.unix_ms)
        .collect();
    times.sort_unstable();
    let longest = times.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(u64::MAX);
    assert!(times.len() >= 6 && longest < 2_000, "reports at {times:?}");
    eprintln!(
        "resident memory {:.1} -> {:.1} MB, longest gap between reports {longest} ms",
        before as f64 / 1e6,
        after as f64 / 1e6
    );
    let _ = stop(a0);
    let summary = stop(lrn);
    assert!(summary["bad_messages"].as_u64().is_some(), "{summary}");
}
