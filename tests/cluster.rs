//! The data plane end to end: recorder, learner and actors as separate processes
//! over zenoh on loopback; an actor joins mid-run and another is SIGKILLed; the
//! MCAP files must hold exactly what each actor sent, readable with their schemas.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::time::Duration;

use common::*;
use prost_reflect::{DescriptorPool, DynamicMessage};
use rwm_protocol::metrics::names;
use rwm_protocol::Role;
use zenoh::Wait;

const ACTOR: &[&str] = &["actor", "--robot", "pendulum", "--envs", "4", "--steps-per-batch", "4", "--realtime"];

fn actor(hub: &Hub, id: &str, seed: &str) -> std::process::Child {
    let mut args = ACTOR.to_vec();
    args.extend(["--id", id, "--seed", seed]);
    hub.spawn(&args)
}

#[test]
fn transitions_reach_mcap_exactly_once_across_joins_and_kills() {
    let hub = Hub::new("e2e");
    let dir = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let recorder = hub.spawn(&["record", "--id", "rec", "--dir", &dir_s, "--flush-ms", "100"]);
    hub.wait_alive(Role::Recorder, "rec", Duration::from_secs(30));
    let learner = hub.spawn(&["learner", "--id", "lrn", "--robot", "pendulum"]);
    hub.wait_alive(Role::Learner, "lrn", Duration::from_secs(30));

    let a0 = actor(&hub, "a0", "0");
    let a1 = actor(&hub, "a1", "1");
    hub.wait_alive(Role::Actor, "a0", Duration::from_secs(30));
    hub.wait_alive(Role::Actor, "a1", Duration::from_secs(30));
    hub.wait_metric(Role::Recorder, "rec", names::RECORDED, |v| v > 0.0, Duration::from_secs(30));

    // A third actor attaches to the running cluster.
    let a2 = actor(&hub, "a2", "2");
    hub.wait_alive(Role::Actor, "a2", Duration::from_secs(30));
    hub.wait_metric(Role::Actor, "a2", names::BATCHES_SENT, |v| v >= 2.0, Duration::from_secs(30));

    // Bytes that do not decode, on a transition key: counted, not fatal.
    hub.session.put(hub.keys.actor_transitions("bogus"), vec![0xff_u8; 37]).wait().unwrap();
    hub.wait_metric(Role::Recorder, "rec", names::BAD_MESSAGES, |v| v >= 1.0, Duration::from_secs(10));
    hub.wait_metric(Role::Learner, "lrn", names::BAD_MESSAGES, |v| v >= 1.0, Duration::from_secs(10));

    // An actor whose spec does not match the cluster is refused, naming the mismatch.
    let wrong = hub.spawn(&["actor", "--robot", "cartpole", "--id", "wrong", "--envs", "1"]);
    let (ok, _, err) = finish(wrong, Duration::from_secs(60));
    assert!(!ok, "a cartpole actor joined a pendulum cluster");
    assert!(err.contains("refused by cluster") && err.contains("robot") && err.contains("cartpole"), "{err}");

    // One actor dies hard.
    let mut a1 = a1;
    let killed_at = hub.last_metric(Role::Actor, "a1", names::BATCHES_SENT).unwrap_or(0.0);
    a1.kill().unwrap();
    a1.wait().unwrap();
    std::thread::sleep(Duration::from_secs(1));

    // Clean stop, actors first.
    interrupt(&a0);
    interrupt(&a2);
    let (ok0, out0, err0) = finish(a0, Duration::from_secs(30));
    let (ok2, out2, err2) = finish(a2, Duration::from_secs(30));
    assert!(ok0, "{err0}");
    assert!(ok2, "{err2}");
    interrupt(&learner);
    let (okl, outl, errl) = finish(learner, Duration::from_secs(30));
    assert!(okl, "{errl}");
    interrupt(&recorder);
    let (okr, outr, errr) = finish(recorder, Duration::from_secs(30));
    assert!(okr, "{errr}");
    let rec = last_json(&outr);
    assert_eq!(rec["gaps"], 0, "{rec}");
    assert_eq!(rec["duplicates"], 0, "{rec}");
    assert!(rec["bad_messages"].as_u64().unwrap() >= 1, "{rec}");
    assert!(last_json(&outl)["bad_messages"].as_u64().unwrap() >= 1);

    // The files hold exactly what each actor reports having sent.
    let by_actor = count_by_actor(dir.path());
    for (out, id) in [(&out0, "a0"), (&out2, "a2")] {
        let report = last_json(out);
        assert_eq!(report["recorder_confirmed"], true, "{report}");
        let got = &by_actor[id];
        let seqs: Vec<u64> = got.iter().map(|b| b.0).collect();
        assert_eq!(
            seqs,
            (0..report["batches_sent"].as_u64().unwrap()).collect::<Vec<_>>(),
            "{id}: contiguous, no duplicates"
        );
        let n: u64 = got.iter().map(|b| b.1 as u64).sum();
        assert_eq!(n, report["transitions_sent"].as_u64().unwrap(), "{id}");
    }
    // The killed actor: contiguous from 0, at least what it last reported.
    let seqs: Vec<u64> = by_actor["a1"].iter().map(|b| b.0).collect();
    assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>());
    assert!(seqs.len() as f64 >= killed_at, "{} < {killed_at}", seqs.len());

    // Readable by a generic client with the schemas embedded in the files.
    let file = std::fs::read_dir(dir.path()).unwrap().next().unwrap().unwrap().path();
    let bytes = std::fs::read(&file).unwrap();
    let mut decoded = 0;
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let schema = msg.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "protobuf");
        let pool = DescriptorPool::decode(schema.data.as_ref()).unwrap();
        let desc = pool.get_message_by_name(&schema.name).unwrap();
        let dynamic = DynamicMessage::decode(desc, msg.data.as_ref()).unwrap();
        assert_eq!(dynamic.get_field_by_name("protocol_version").unwrap().as_u32(), Some(1));
        decoded += 1;
    }
    assert!(decoded > 0);

    // A separate subscriber (the test's hub) heard metrics from every role.
    let roles = hub.roles_heard();
    for role in ["actor", "learner", "recorder"] {
        assert!(roles.iter().any(|r| r == role), "no metrics from {role}: {roles:?}");
    }
}

#[test]
fn a_missing_or_malformed_urdf_names_the_file_and_the_problem() {
    let hub = Hub::new("urdf");
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.urdf");
    let (ok, _, err) = finish(
        hub.spawn(&["actor", "--robot", missing.to_str().unwrap(), "--wait-recorder-s", "0"]),
        Duration::from_secs(30),
    );
    assert!(!ok);
    assert!(err.contains("nope.urdf"), "{err}");
    let bad = dir.path().join("bad.urdf");
    std::fs::write(&bad, "<robot name=\"x\"><link name=\"a\"></robot>").unwrap();
    let (ok, _, err) = finish(
        hub.spawn(&["actor", "--robot", bad.to_str().unwrap(), "--wait-recorder-s", "0"]),
        Duration::from_secs(30),
    );
    assert!(!ok);
    assert!(err.contains("bad.urdf"), "{err}");
}

#[test]
fn launch_runs_a_cluster_and_stops_it_leaving_finished_files() {
    let port = rwm_protocol::session::free_local_port().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(RWM)
        .args(["launch", "--listen", &format!("tcp/127.0.0.1:{port}"), "--cluster", &format!("launch-{port}")])
        .args(["--actors", "2", "--duration", "4", "--run-dir", dir.path().to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let mcap = dir.path().join("mcap");
    let data = rwm_protocol::log::read_dataset(&[mcap]).unwrap();
    assert!(data.transitions() > 0, "{err}");
    assert!(data.files.iter().all(|f| f.truncated.is_none()), "{:?}", data.files);
    assert_eq!(data.specs.len(), 2);
    assert!(err.contains("recorded"), "{err}");
}

/// A robot never runs a broken policy: forged weights on the policy key reach a running
/// actor. NaN weights are refused (it keeps its data policy, version 0); finite weights so
/// large that the actions overflow are taken, then dropped at their first non-finite
/// action, and the robot holds its default pose (action 0) until a newer version arrives;
/// a sound newer policy is taken up. Every action recorded in MCAP is finite.
#[test]
fn forged_and_broken_policies_never_reach_the_motors() {
    let hub = Hub::new("forged");
    let dir = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let recorder = hub.spawn(&["record", "--id", "rec", "--dir", &dir_s, "--flush-ms", "100"]);
    hub.wait_alive(Role::Recorder, "rec", Duration::from_secs(30));
    let a0 = actor(&hub, "a0", "0");
    hub.wait_alive(Role::Actor, "a0", Duration::from_secs(30));
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= 2.0, Duration::from_secs(30));

    let robot = rwm_actors::robot_by_name("pendulum", None, 1, 0).unwrap();
    let spec = rwm_actors::spec_of(&robot, "a0");
    let cfg = rwm_nets::policy::PolicyConfig::new(spec.policy_obs_dim(), spec.act_dim());
    let publish = |version: u64, scale: Option<f64>| {
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let _ac = rwm_nets::policy::ActorCritic::new(&vs.root(), &cfg);
        if let Some(x) = scale {
            tch::no_grad(|| {
                for (name, t) in vs.variables() {
                    if name.starts_with("actor") {
                        let _ = t.shallow_clone().fill_(x);
                    }
                }
            });
        }
        let mut w = rwm_protocol::Weights {
            protocol_version: rwm_protocol::PROTOCOL_VERSION,
            kind: "policy".into(),
            version,
            spec_digest: rwm_protocol::spec::spec_digest(&spec),
            architecture_json: cfg.to_json(),
            safetensors: rwm_nets::weights::to_safetensors(&vs).unwrap(),
        };
        hub.session.put(hub.keys.policy_weights(), rwm_protocol::Wire::to_bytes(&mut w)).wait().unwrap();
    };
    let version = || hub.last_metric(Role::Actor, "a0", names::POLICY_VERSION).unwrap_or(-1.0);

    publish(5, Some(f64::NAN));
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(version(), 0.0, "NaN weights were taken");
    // Finite weights whose actions overflow f32 to infinity (1e37 per weight, 3 layers).
    publish(6, Some(1e37));
    hub.wait_metric(Role::Actor, "a0", names::POLICY_VERSION, |v| v == 6.0, Duration::from_secs(20));
    std::thread::sleep(Duration::from_secs(1));
    publish(7, None);
    hub.wait_metric(Role::Actor, "a0", names::POLICY_VERSION, |v| v == 7.0, Duration::from_secs(20));
    hub.wait_metric(Role::Actor, "a0", names::BATCHES_SENT, |v| v >= 40.0, Duration::from_secs(30));

    interrupt(&a0);
    let (ok, out, err) = finish(a0, Duration::from_secs(30));
    assert!(ok, "{err}");
    let summary = last_json(&out);
    assert!(summary["policy_safe_holds"].as_u64().unwrap() >= 1, "{summary}");
    interrupt(&recorder);
    assert!(finish(recorder, Duration::from_secs(30)).0);

    let data = rwm_protocol::log::read_dataset(&[dir.path().to_owned()]).unwrap();
    let by_version = |v: u64| data.batches.iter().filter(move |b| b.policy_version == v);
    assert!(data.batches.iter().all(|b| b.action.iter().all(|a| a.is_finite())), "a non-finite action was sent");
    // Under version 6 the robot held its default pose: zero actions, after the first step.
    let held: Vec<f32> = by_version(6).flat_map(|b| b.action.iter().copied()).collect();
    assert!(!held.is_empty() && held.iter().filter(|a| **a == 0.0).count() + 4 >= held.len(), "{held:?}");
    assert!(by_version(7).flat_map(|b| &b.action).any(|a| *a != 0.0), "the sound policy never acted");
}
