//! Faults and hostile input against real processes. Hostile: a forged client on the
//! cluster's zenoh network puts batches and specs in a real actor's name and in names
//! nobody uses. Each is dropped and counted under its reason; the real
//! actor's batches are still recorded, every one, and nothing forged reaches the file.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::time::Duration;

use common::*;
use rwm_protocol::metrics::names;
use rwm_protocol::spec::spec_digest;
use rwm_protocol::{RobotSpec, Role, TransitionBatch, Wire};
use zenoh::Wait;

/// A well-formed batch of `count` transitions of `spec`'s widths, every value `fill`.
fn batch(spec: &RobotSpec, actor: &str, seq: u64, count: usize, fill: f32) -> Vec<u8> {
    let (o, a, c, k) = (spec.obs_dim(), spec.act_dim(), spec.priv_dim(), spec.cmd_dim());
    let mut b = TransitionBatch {
        actor_id: actor.into(),
        seq,
        spec_digest: spec_digest(spec),
        policy_version: 0,
        count: count as u32,
        env: vec![0; count],
        episode: vec![0; count],
        step: (0..count as u32).collect(),
        obs: vec![fill; count * o],
        action: vec![fill.clamp(-1.0, 1.0); count * a],
        reward: vec![0.0; count],
        next_obs: vec![fill; count * o],
        next_privileged: vec![0.0; count * c],
        terminated: vec![false; count],
        truncated: vec![false; count],
        command: vec![0.0; count * k],
        ..Default::default()
    };
    b.to_bytes()
}

/// A pendulum actor paced at real time, 2 environments, 4 steps per batch.
fn pendulum_actor(hub: &Hub, id: &str) -> std::process::Child {
    hub.spawn(&["actor", "--robot", "pendulum", "--id", id, "--envs", "2", "--steps-per-batch", "4", "--realtime"])
}

#[test]
fn forged_batches_and_specs_never_reach_the_recording() {
    let hub = Hub::new("hostile");
    let dir = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let recorder = hub.spawn(&["record", "--id", "rec", "--dir", &dir_s, "--flush-ms", "100"]);
    hub.wait_alive(Role::Recorder, "rec", Duration::from_secs(30));
    let a0 = pendulum_actor(&hub, "a0");
    hub.wait_alive(Role::Actor, "a0", Duration::from_secs(30));
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= 3.0, Duration::from_secs(30));

    // The victim's spec, as any client on the network can ask for it.
    let replies = hub.session.get(hub.keys.actor_spec("a0")).timeout(Duration::from_secs(2)).wait().unwrap();
    let spec = RobotSpec::from_bytes(&replies.recv().unwrap().result().unwrap().payload().to_bytes()).unwrap();
    // Blocking, so that what is tested is the recorder's verdict, not a loaded machine's
    // transport dropping a 15 MB put (put's default congestion control is Drop).
    let put = |key: String, bytes: Vec<u8>| {
        hub.session.put(key, bytes).congestion_control(zenoh::qos::CongestionControl::Block).wait().unwrap()
    };
    let victim = hub.keys.actor_transitions("a0");
    // NaN values in the victim's name.
    put(victim.clone(), batch(&spec, "a0", 1_000, 4, f32::NAN));
    // A sequence number far ahead, which would make every later real batch a "duplicate".
    put(victim.clone(), batch(&spec, "a0", 1_000_000_000_000, 4, 0.5));
    // A batch far above any actor's size.
    put(victim, batch(&spec, "a0", 2_000, 300_000, 0.5));
    // A well-formed batch from an actor that has no spec and answers no query.
    put(hub.keys.actor_transitions("ghost"), batch(&spec, "ghost", 0, 4, 0.5));
    // The victim's spec under another actor's key.
    let mut forged = spec.clone();
    put(hub.keys.actor_spec("forger"), forged.to_bytes());

    hub.wait_metric(Role::Recorder, "rec", names::REFUSED, |v| v >= 4.0, Duration::from_secs(20));
    hub.wait_metric(Role::Recorder, "rec", names::BAD_MESSAGES, |v| v >= 5.0, Duration::from_secs(20));
    // The real actor goes on being recorded after all of it.
    let sent = hub.last_metric(Role::Actor, "a0", names::BATCHES_SENT).unwrap();
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= sent + 3.0, Duration::from_secs(30));

    interrupt(&a0);
    let (ok, out, err) = finish(a0, Duration::from_secs(30));
    assert!(ok, "{err}");
    interrupt(&recorder);
    let (okr, outr, errr) = finish(recorder, Duration::from_secs(30));
    assert!(okr, "{errr}");
    let report = last_json(&out);
    assert_eq!(report["recorder_confirmed"], true, "{report}");
    let rec = last_json(&outr);
    assert_eq!(rec["gaps"], 0, "{rec}");

    let by_actor = count_by_actor(dir.path());
    assert_eq!(by_actor.keys().collect::<Vec<_>>(), vec!["a0"], "only the real actor is in the file");
    let seqs: Vec<u64> = by_actor["a0"].iter().map(|b| b.0).collect();
    assert_eq!(seqs, (0..report["batches_sent"].as_u64().unwrap()).collect::<Vec<_>>(), "every real batch, once");
    let data = rwm_protocol::log::read_dataset(&[dir.path().to_owned()]).unwrap();
    assert!(data.batches.iter().all(TransitionBatch::all_finite), "no NaN reached the file");
    assert!(data.batches.iter().all(|b| b.count <= 8), "no oversized batch reached the file");
}

/// A recorder that starts after the actor missed the spec it put: it asks the actor's
/// queryable on the first batch, so its file can be read alone. Regression: a file
/// written by a restarted recorder held no robot specs.
#[test]
fn a_recorder_started_after_its_actor_still_logs_the_spec() {
    let hub = Hub::new("late");
    let (first, second) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let dir_s = first.path().display().to_string();
    let r1 = hub.spawn(&["record", "--id", "r1", "--dir", &dir_s, "--flush-ms", "100"]);
    hub.wait_alive(Role::Recorder, "r1", Duration::from_secs(30));
    let a0 = pendulum_actor(&hub, "a0");
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= 2.0, Duration::from_secs(30));
    interrupt(&r1);
    assert!(finish(r1, Duration::from_secs(30)).0);

    let dir_s = second.path().display().to_string();
    let r2 = hub.spawn(&["record", "--id", "r2", "--dir", &dir_s, "--flush-ms", "100"]);
    hub.wait_metric(Role::Recorder, "r2", names::RECORDED, |v| v > 0.0, Duration::from_secs(30));
    interrupt(&a0);
    assert!(finish(a0, Duration::from_secs(30)).0);
    interrupt(&r2);
    let (ok, out, err) = finish(r2, Duration::from_secs(30));
    assert!(ok, "{err}");
    assert_eq!(last_json(&out)["bad_messages"], 0, "{out}");
    let data = rwm_protocol::log::read_dataset(&[second.path().to_owned()]).unwrap();
    assert!(!data.batches.is_empty());
    assert_eq!(data.specs.get("a0").map(|s| s.robot.as_str()), Some("pendulum"), "the second file holds the spec");
}

/// An actor restarted under its id is a new epoch, numbered from 0 again: every batch of
/// both processes is recorded (before epochs, the restart's first batches were dropped as
/// duplicates). Two processes sending under one id at once are both recorded, and the
/// recorder says that the id is shared.
#[test]
fn a_restarted_actor_and_a_shared_id_lose_nothing() {
    let hub = Hub::new("epochs");
    let dir = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let rec = hub.spawn(&["record", "--id", "rec", "--dir", &dir_s, "--flush-ms", "100"]);
    hub.wait_alive(Role::Recorder, "rec", Duration::from_secs(30));
    let args = ["actor", "--robot", "pendulum", "--id", "a0", "--envs", "2", "--steps-per-batch", "2"];
    let mut sent = Vec::new();
    let first = hub.spawn(&[&args[..], &["--max-steps", "40"]].concat());
    let (ok, out, err) = finish(first, Duration::from_secs(60));
    assert!(ok, "{err}");
    sent.push(last_json(&out)["batches_sent"].as_u64().unwrap());
    // The same id again, twice at once.
    let (b, c) = (
        hub.spawn(&[&args[..], &["--max-steps", "400"]].concat()),
        hub.spawn(&[&args[..], &["--max-steps", "400"]].concat()),
    );
    for p in [b, c] {
        let (ok, out, err) = finish(p, Duration::from_secs(60));
        assert!(ok, "{err}");
        sent.push(last_json(&out)["batches_sent"].as_u64().unwrap());
    }
    interrupt(&rec);
    let (ok, out, err) = finish(rec, Duration::from_secs(30));
    assert!(ok, "{err}");
    let summary = last_json(&out);
    assert_eq!(summary["duplicates"], 0, "{summary}");
    assert_eq!(summary["actors"]["a0"]["shared_id"], true, "{summary}");

    let data = rwm_protocol::log::read_dataset(&[dir.path().to_owned()]).unwrap();
    let mut epochs: std::collections::BTreeMap<u64, Vec<u64>> = Default::default();
    for b in data.batches.iter().filter(|b| b.actor_id == "a0") {
        epochs.entry(b.epoch).or_default().push(b.seq);
    }
    assert_eq!(epochs.len(), 3, "three processes, three epochs");
    let mut got: Vec<u64> = epochs.values().map(|seqs| seqs.len() as u64).collect();
    for seqs in epochs.values() {
        assert_eq!(seqs, &(0..seqs.len() as u64).collect::<Vec<_>>(), "each epoch contiguous from 0");
    }
    got.sort_unstable();
    sent.sort_unstable();
    assert_eq!(got, sent, "every batch of every process");
}

/// The pid of the `rwm` child started as `rwm <role> --id <id> ... --cluster <cluster>`.
fn child_pid(role: &str, id: &str, cluster: &str) -> Option<i32> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let args: Vec<String> = cmd.split(|b| *b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
        let has = |w: &[&str]| args.windows(w.len()).any(|x| x.iter().zip(w).all(|(a, b)| a == b));
        if has(&[role, "--id", id]) && has(&["--cluster", cluster]) {
            return Some(pid);
        }
    }
    None
}

#[allow(unsafe_code)]
fn kill_hard(pid: i32) {
    // SAFETY: kill(2) on a child process of the launcher this test started.
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
}

/// Actor `a0`: a pendulum of `envs` environments at real time, `steps` steps per batch,
/// with `extra` flags.
fn actor_a0(hub: &Hub, envs: &str, steps: &str, extra: &[&str]) -> std::process::Child {
    let base = ["actor", "--robot", "pendulum", "--id", "a0", "--envs", envs, "--steps-per-batch", steps, "--realtime"];
    hub.spawn(&[&base[..], extra].concat())
}

/// Recorder `id` writing into `dir`, flushing every 200 ms, once it is alive.
fn recorder(hub: &Hub, id: &str, dir: &str) -> std::process::Child {
    let child = hub.spawn(&["record", "--id", id, "--dir", dir, "--flush-ms", "200"]);
    hub.wait_alive(Role::Recorder, id, Duration::from_secs(30));
    child
}

/// Under `rwm launch`, a SIGKILLed recorder and a SIGKILLed learner are restarted (after
/// a backoff) and the cluster goes on: the run ends by its time budget, not by the crash,
/// the new recorder's file holds the actor's spec, and the summary counts the restarts.
#[test]
fn the_launcher_restarts_a_killed_recorder_and_learner() {
    let port = rwm_protocol::session::free_local_port().unwrap();
    let cluster = format!("supervise-{port}");
    let dir = tempfile::tempdir().unwrap();
    let launch = std::process::Command::new(RWM)
        .args(["launch", "--listen", &format!("tcp/127.0.0.1:{port}"), "--cluster", &cluster])
        .args(["--actors", "1", "--ingest-only", "--imaginers", "0", "--duration", "25"])
        .args(["--run-dir", dir.path().to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let found = |role: &str, id: &str, old: Option<i32>| {
        let end = std::time::Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(pid) = child_pid(role, id, &cluster).filter(|p| Some(*p) != old) {
                return pid;
            }
            assert!(std::time::Instant::now() < end, "no {role} {id} process");
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    // Once the actor runs, the cluster is up.
    found("actor", "actor-0", None);
    std::thread::sleep(Duration::from_secs(3));
    let recorder = found("record", "recorder", None);
    kill_hard(recorder);
    let again = found("record", "recorder", Some(recorder));
    assert_ne!(again, recorder);
    let learner = found("learner", "learner", None);
    kill_hard(learner);
    found("learner", "learner", Some(learner));
    let (ok, out, err) = finish(launch, Duration::from_secs(120));
    assert!(ok, "{err}");
    let summary = last_json(&out);
    assert_eq!(summary["outcome"]["reason"], "time budget reached", "{summary}");
    assert_eq!(summary["outcome"]["restarts"]["recorder"], 1, "{summary}");
    assert_eq!(summary["outcome"]["restarts"]["learner"], 1, "{summary}");
    assert!(err.contains("restarting it in"), "{err}");
    let data = rwm_protocol::log::read_dataset(&[dir.path().join("mcap")]).unwrap();
    assert!(data.files.len() >= 2, "the new recorder wrote its own file: {:?}", data.files);
    for f in &data.files {
        let one = rwm_protocol::log::read_dataset(std::slice::from_ref(&f.path)).unwrap();
        assert!(one.specs.contains_key("actor-0"), "{} lacks the actor's spec", f.path.display());
    }
}

/// At-least-once delivery: the recorder is SIGKILLed mid-run and another starts 3 s later.
/// The actor keeps what no recorder confirmed, resends it, and its exit confirmation holds:
/// every batch it sent is in the recording (the killed recorder's file up to its last
/// chunk, the new one's after), none lost (before: 16 % were missing after such a restart).
#[test]
fn a_killed_recorder_loses_no_batch() {
    let hub = Hub::new("resend");
    let dir = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let mut r1 = recorder(&hub, "r1", &dir_s);
    let a0 = actor_a0(&hub, "2", "2", &[]);
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= 20.0, Duration::from_secs(30));
    r1.kill().unwrap();
    r1.wait().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let r2 = recorder(&hub, "r2", &dir_s);
    let sent = hub.last_metric(Role::Actor, "a0", names::BATCHES_SENT).unwrap();
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= sent + 40.0, Duration::from_secs(30));
    interrupt(&a0);
    let (ok, out, err) = finish(a0, Duration::from_secs(30));
    assert!(ok, "{err}");
    interrupt(&r2);
    let (okr, outr, errr) = finish(r2, Duration::from_secs(30));
    assert!(okr, "{errr}");
    let report = last_json(&out);
    assert_eq!(report["recorder_confirmed"], true, "{report}");
    assert_eq!(last_json(&outr)["gaps"], 0, "the new recorder has no hole left: {outr}");

    let data = rwm_protocol::log::read_dataset(&[dir.path().to_owned()]).unwrap();
    let mut seqs: Vec<u64> = data.batches.iter().filter(|b| b.actor_id == "a0").map(|b| b.seq).collect();
    seqs.sort_unstable();
    seqs.dedup();
    let batches = report["batches_sent"].as_u64().unwrap();
    assert_eq!(seqs, (0..batches).collect::<Vec<_>>(), "every batch sent is in the recording");
}

/// A small tmpfs mounted for one test (needs root), unmounted when dropped.
struct Tmpfs(tempfile::TempDir);

impl Tmpfs {
    /// `None` when this process may not mount (not root).
    fn mount(kib: u64) -> Option<Tmpfs> {
        // SAFETY: geteuid(2) has no preconditions.
        #[allow(unsafe_code)]
        if unsafe { libc::geteuid() } != 0 {
            return None;
        }
        let dir = tempfile::tempdir().unwrap();
        let status = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(dir.path())
            .status()
            .unwrap();
        assert!(status.success(), "mount -t tmpfs failed as root");
        Some(Tmpfs(dir))
    }

    fn free_bytes(&self) -> u64 {
        let path = std::ffi::CString::new(self.0.path().as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: statvfs(3) on a NUL-terminated path into a zeroed struct it fills.
        #[allow(unsafe_code)]
        unsafe {
            let mut s: libc::statvfs = std::mem::zeroed();
            assert_eq!(libc::statvfs(path.as_ptr(), &mut s), 0);
            s.f_bavail as u64 * s.f_frsize as u64
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(self.0.path()).status();
    }
}

/// Disk full under the recorder: it says so and holds instead of exiting, confirms nothing
/// it could not sync, and writes again once space is back; the actor keeps and resends
/// what was not confirmed, so the folder holds every batch the actor sent (before: the
/// recorder exited and 64 % of the batches were lost). Needs root for the tmpfs.
#[test]
fn a_full_disk_holds_the_batches_until_space_is_back() {
    let Some(disk) = Tmpfs::mount(1024) else {
        eprintln!("skipped: mounting a tmpfs needs root");
        return;
    };
    // Leave about 48 KiB: a few seconds of the actor's batches.
    let filler = disk.0.path().join("filler");
    std::fs::write(&filler, vec![0u8; (disk.free_bytes() - 48 * 1024) as usize]).unwrap();
    let hub = Hub::new("diskfull");
    let dir = disk.0.path().join("mcap");
    let dir_s = dir.display().to_string();
    let mut rec = recorder(&hub, "r1", &dir_s);
    let a0 = actor_a0(&hub, "16", "4", &[]);
    hub.wait_metric(Role::Recorder, "r1", names::HOLDING, |v| v == 1.0, Duration::from_secs(60));
    // The actor goes on while the recorder holds; then space comes back.
    let sent = hub.last_metric(Role::Actor, "a0", names::BATCHES_SENT).unwrap();
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= sent + 20.0, Duration::from_secs(30));
    assert!(rec.try_wait().unwrap().is_none(), "the recorder holds, it does not exit");
    std::fs::remove_file(&filler).unwrap();
    hub.wait_metric(Role::Recorder, "r1", names::HOLDING, |v| v == 0.0, Duration::from_secs(30));
    let sent = hub.last_metric(Role::Actor, "a0", names::BATCHES_SENT).unwrap();
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= sent + 20.0, Duration::from_secs(30));
    let seen = assert_every_batch_recorded(a0, rec, &dir);
    let (outr, errr) = (&seen.recorder_out, &seen.recorder_err);
    assert!(errr.contains("cannot write the recording") && errr.contains("holding"), "it says so: {errr}");
    assert!(last_json(outr)["write_failures"].as_u64().unwrap() >= 1, "{outr}");
    let data = rwm_protocol::log::read_dataset(std::slice::from_ref(&dir)).unwrap();
    assert!(data.files.len() >= 2, "the held file and the one after: {:?}", data.files);
    // Every file reads to its end with a plain MCAP reader (no partial chunk, no empty
    // file), and holds each batch once over the folder, not only once after rwm's dedupe.
    let mut raw = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        let listing: Vec<(String, u64)> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap())
            .map(|e| (e.file_name().to_string_lossy().into_owned(), e.metadata().unwrap().len()))
            .collect();
        assert!(!bytes.is_empty(), "{} is empty: {listing:?}\n{errr}", path.display());
        for message in mcap::MessageStream::new(&bytes).unwrap() {
            let message = message.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            if message.channel.topic.ends_with("/transitions") {
                raw.push(message.sequence);
            }
        }
    }
    raw.sort_unstable();
    let batches = seen.report["batches_sent"].as_u64().unwrap();
    assert_eq!(raw, (0..batches as u32).collect::<Vec<_>>(), "each batch once in the folder");
    // The recorder's summary counts across the hold.
    let transitions: u64 = data.batches.iter().map(|b| u64::from(b.count)).sum();
    assert_eq!(last_json(outr)["transitions"].as_u64(), Some(transitions), "{outr}");
}

#[allow(unsafe_code)]
fn signal(child: &std::process::Child, sig: i32) {
    // SAFETY: kill(2) on a child this test spawned.
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
}

/// What [`assert_every_batch_recorded`] saw.
struct Stopped {
    /// The actor's exit report.
    report: serde_json::Value,
    actor_err: String,
    recorder_out: String,
    recorder_err: String,
}

/// Stops both: the actor's exit report says every batch is on disk, and the folder holds
/// each of them once.
fn assert_every_batch_recorded(
    actor: std::process::Child,
    recorder: std::process::Child,
    dir: &std::path::Path,
) -> Stopped {
    interrupt(&actor);
    let (ok, out, err) = finish(actor, Duration::from_secs(30));
    assert!(ok, "{err}");
    interrupt(&recorder);
    let (okr, outr, errr) = finish(recorder, Duration::from_secs(30));
    assert!(okr, "{errr}");
    let report = last_json(&out);
    assert_eq!(report["recorder_confirmed"], true, "{report}");
    let data = rwm_protocol::log::read_dataset(&[dir.to_owned()]).unwrap();
    let mut seqs: Vec<u64> = data.batches.iter().filter(|b| b.actor_id == "a0").map(|b| b.seq).collect();
    seqs.sort_unstable();
    let batches = report["batches_sent"].as_u64().unwrap();
    assert_eq!(seqs, (0..batches).collect::<Vec<_>>(), "every batch sent is in the recording, once");
    assert!(data.specs.contains_key("a0"), "the recording holds the actor's spec");
    Stopped { report, actor_err: err, recorder_out: outr, recorder_err: errr }
}

/// A recorder stopped (SIGSTOP) for 12 s, longer than zenoh's 5 s wait on a blocked link
/// and its 10 s lease, while the actor sends 3,200 transitions/s: the router closes the
/// stopped recorder's session and the batches of those seconds reach nobody; once it runs
/// again it reconnects, the actor resends what it never confirmed, and nothing is missing
/// (before: 37.6 % of the batches were lost).
#[test]
fn a_stopped_recorder_loses_no_batch() {
    let hub = Hub::new("sigstop");
    let dir = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let rec = recorder(&hub, "r1", &dir_s);
    let a0 = actor_a0(&hub, "64", "1", &[]);
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= 50.0, Duration::from_secs(30));
    signal(&rec, libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(12));
    signal(&rec, libc::SIGCONT);
    hub.wait_alive(Role::Recorder, "r1", Duration::from_secs(30));
    let sent = hub.last_metric(Role::Actor, "a0", names::BATCHES_SENT).unwrap();
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= sent + 200.0, Duration::from_secs(30));
    assert_every_batch_recorded(a0, rec, dir.path());
}

/// A TCP relay between a process and the hub that the test can cut: every connection
/// through it is shut down and new ones are refused until it is restored.
struct Relay {
    endpoint: String,
    cut: std::sync::Arc<std::sync::atomic::AtomicBool>,
    open: std::sync::Arc<std::sync::Mutex<Vec<std::net::TcpStream>>>,
}

impl Relay {
    fn to(upstream: &str) -> Relay {
        use std::sync::atomic::Ordering;
        let upstream = upstream.trim_start_matches("tcp/").to_owned();
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let endpoint = format!("tcp/{}", listener.local_addr().unwrap());
        let cut = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let open: std::sync::Arc<std::sync::Mutex<Vec<std::net::TcpStream>>> = Default::default();
        let (c, o) = (cut.clone(), open.clone());
        std::thread::spawn(move || {
            for down in listener.incoming() {
                let Ok(down) = down else { continue };
                if c.load(Ordering::SeqCst) {
                    let _ = down.shutdown(std::net::Shutdown::Both);
                    continue;
                }
                let Ok(up) = std::net::TcpStream::connect(&upstream) else { continue };
                let pipe = |mut from: std::net::TcpStream, mut to: std::net::TcpStream| {
                    std::thread::spawn(move || {
                        let _ = std::io::copy(&mut from, &mut to);
                        let _ = to.shutdown(std::net::Shutdown::Both);
                    });
                };
                {
                    let mut o = o.lock().unwrap();
                    o.push(down.try_clone().unwrap());
                    o.push(up.try_clone().unwrap());
                }
                pipe(down.try_clone().unwrap(), up.try_clone().unwrap());
                pipe(up, down);
            }
        });
        Relay { endpoint, cut, open }
    }

    fn cut(&self) {
        self.cut.store(true, std::sync::atomic::Ordering::SeqCst);
        for s in self.open.lock().unwrap().drain(..) {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
    }

    fn restore(&self) {
        self.cut.store(false, std::sync::atomic::Ordering::SeqCst);
    }
}

/// The link between the actor and the cluster cut for 8 s: the actor's batches of those
/// seconds reach nobody; it reconnects, resends what no recorder confirmed, and the
/// recording holds every batch once (before: 37.6 % lost after a 15 s cut, no resend).
#[test]
fn a_cut_link_loses_no_batch() {
    let hub = Hub::new("linkcut");
    let relay = Relay::to(&hub.endpoint);
    let dir = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let rec = recorder(&hub, "r1", &dir_s);
    let a0 = hub.spawn_via(
        &relay.endpoint,
        &["actor", "--robot", "pendulum", "--id", "a0", "--envs", "2", "--steps-per-batch", "2", "--realtime"],
    );
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= 20.0, Duration::from_secs(30));
    relay.cut();
    std::thread::sleep(Duration::from_secs(2));
    assert!(!hub.is_alive(Role::Actor, "a0"), "the cut separates the actor from the cluster");
    std::thread::sleep(Duration::from_secs(6));
    relay.restore();
    hub.wait_alive(Role::Actor, "a0", Duration::from_secs(30));
    let sent = hub.last_metric(Role::Actor, "a0", names::BATCHES_SENT).unwrap();
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= sent + 40.0, Duration::from_secs(30));
    assert_every_batch_recorded(a0, rec, dir.path());
}

/// An actor whose memory bound (1 MiB) is smaller than what piles up while no recorder
/// runs (10 s at 3,200 transitions/s): the rest goes to its spill file, is resent from
/// there to the next recorder, and every batch is in the recording; the robot never
/// stopped for want of room, and the file is gone when the actor exits.
#[test]
fn batches_beyond_the_memory_bound_spill_to_disk_and_are_recorded() {
    let hub = Hub::new("spill");
    let dir = tempfile::tempdir().unwrap();
    let spill = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let mut r1 = recorder(&hub, "r1", &dir_s);
    let spill_s = spill.path().display().to_string();
    let a0 = actor_a0(&hub, "64", "1", &["--unconfirmed-mb", "1", "--spill-mb", "64", "--spill-dir", &spill_s]);
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= 20.0, Duration::from_secs(30));
    r1.kill().unwrap();
    r1.wait().unwrap();
    std::thread::sleep(Duration::from_secs(10));
    let r2 = recorder(&hub, "r2", &dir_s);
    let sent = hub.last_metric(Role::Actor, "a0", names::BATCHES_SENT).unwrap();
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= sent + 100.0, Duration::from_secs(30));
    let seen = assert_every_batch_recorded(a0, r2, dir.path());
    assert!(seen.report["spilled_batches"].as_u64().unwrap() > 0, "{}", seen.report);
    assert!(!seen.actor_err.contains("the robot stops"), "the spill file had room: {}", seen.actor_err);
    assert_eq!(std::fs::read_dir(spill.path()).unwrap().count(), 0, "the spill file is removed at exit");
}
