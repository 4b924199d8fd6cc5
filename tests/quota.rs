//! The recorder's per-actor rate bound against real processes: an actor sending flat out
//! beside an honest one is slowed to the bound and told so, loses nothing of what it was
//! confirmed, and the honest actor is recorded in full.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::collections::BTreeMap;
use std::time::Duration;

use common::*;
use rwm_protocol::metrics::names;
use rwm_protocol::{Role, TransitionBatch, Wire};

/// The bound in the test, transitions/s, and its burst in seconds of it: the flooder steps
/// pendulums flat out (over 10,000 transitions/s on 2 cores), the honest actor sends 100/s.
const RATE: f64 = 2000.0;
const BURST_S: f64 = 3.0;

/// Every transition batch in the MCAP files of `dir`, as written (no copy dropped): its
/// log time (arrival at the recorder, ns) and the batch.
fn raw_batches(dir: &std::path::Path) -> Vec<(u64, TransitionBatch)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        for message in mcap::MessageStream::new(&bytes).unwrap() {
            let message = message.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            if message.channel.topic.ends_with("/transitions") {
                out.push((message.log_time, TransitionBatch::from_bytes(&message.data).unwrap()));
            }
        }
    }
    out
}

/// A flooder (8 pendulums flat out, 64 transitions a batch, 2 MiB kept unconfirmed) beside
/// an honest actor (2 pendulums at real time) under a bound of 2,000 transitions/s with a
/// 3 s burst: the flooder's recorded transitions in any 3 s stay within the burst and the
/// rate, it logs the recorder's warning naming the bound, the setting and its own rate,
/// every batch it was confirmed is in the folder once (contiguous from 0), and the honest
/// actor's batches are all recorded, with no gap and no refusal.
#[test]
fn a_flooding_actor_is_held_to_its_rate_and_told() {
    let hub = Hub::new("quota");
    let dir = tempfile::tempdir().unwrap();
    let dir_s = dir.path().display().to_string();
    let (rate_s, burst_s) = (RATE.to_string(), BURST_S.to_string());
    let rec = hub.spawn(&[
        "record",
        "--id",
        "rec",
        "--dir",
        &dir_s,
        "--flush-ms",
        "100",
        "--max-actor-rate",
        &rate_s,
        "--actor-burst-s",
        &burst_s,
    ]);
    hub.wait_alive(Role::Recorder, "rec", Duration::from_secs(30));
    let honest = hub.spawn(&["actor", "--robot", "pendulum", "--id", "a0", "--envs", "2", "--steps-per-batch", "4"]);
    let flood = hub.spawn(&[
        "actor",
        "--robot",
        "pendulum",
        "--id",
        "flood",
        "--envs",
        "8",
        "--steps-per-batch",
        "8",
        "--realtime",
        "false",
        "--unconfirmed-mb",
        "2",
    ]);
    hub.wait_metric(Role::Recorder, "rec", names::REFUSED_OVER_RATE, |v| v > 0.0, Duration::from_secs(30));
    hub.wait_alive(Role::Actor, "a0", Duration::from_secs(30));
    // Long enough for several of the flooder's resend periods (3 s each).
    std::thread::sleep(Duration::from_secs(10));
    interrupt(&flood);
    interrupt(&honest);
    let (ok, out_h, err_h) = finish(honest, Duration::from_secs(30));
    assert!(ok, "{err_h}");
    let (ok, out_f, err_f) = finish(flood, Duration::from_secs(30));
    assert!(ok, "{err_f}");
    interrupt(&rec);
    let (ok, out_r, err_r) = finish(rec, Duration::from_secs(30));
    assert!(ok, "{err_r}");
    let (honest, flooder, summary) = (last_json(&out_h), last_json(&out_f), last_json(&out_r));

    // The flooder was told: the bound, the setting that raises it, its own rate.
    assert!(
        err_f.contains("records at most 2000 transitions/s")
            && err_f.contains("--max-actor-rate")
            && err_f.contains("recorder.max_actor_rate")
            && err_f.contains("this one sends"),
        "{err_f}"
    );
    assert_eq!(flooder["recorder_rate_bound"], 2000, "{flooder}");
    // The recorder counted its refusals, said so once, and refused nothing of the honest actor.
    let bound = &summary["rate_bound"];
    assert!(bound["refused"]["flood"]["batches"].as_u64().unwrap() > 0, "{summary}");
    assert!(bound["refused"].get("a0").is_none(), "{summary}");
    assert_eq!(err_r.matches("sends more than the bound").count(), 1, "{err_r}");
    assert_eq!(summary["gaps"], 0, "{summary}");

    let batches = raw_batches(dir.path());
    let mut by_actor: BTreeMap<&str, Vec<(u64, u64, u32)>> = BTreeMap::new();
    for (at, b) in &batches {
        by_actor.entry(b.actor_id.as_str()).or_default().push((*at, b.seq, b.count));
    }
    // The honest actor: every batch it sent, once, and it was confirmed at exit.
    assert_eq!(honest["recorder_confirmed"], true, "{honest}");
    let mut seqs: Vec<u64> = by_actor["a0"].iter().map(|b| b.1).collect();
    seqs.sort_unstable();
    assert_eq!(seqs, (0..honest["batches_sent"].as_u64().unwrap()).collect::<Vec<_>>(), "{honest}");

    // The flooder: what it was confirmed is in the folder, each batch once, from 0 on.
    let flood = &by_actor["flood"];
    let mut seqs: Vec<u64> = flood.iter().map(|b| b.1).collect();
    seqs.sort_unstable();
    assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>(), "contiguous, each once");
    let confirmed = flooder["batches_confirmed"].as_u64().unwrap();
    assert!(confirmed > 0 && seqs.len() as u64 >= confirmed, "{} recorded, {confirmed} confirmed", seqs.len());
    // (Whether its robot also stood still depends on how fast this machine lets it send:
    // only once its 2 MiB of unconfirmed batches are full. The bound below holds either way.)

    // Within the bound: in any 3 s of arrivals, at most the burst and the rate over 3 s,
    // with 1 s for the queue between arrival and the bucket and one batch more.
    let mut times: Vec<(u64, u64)> = flood.iter().map(|b| (b.0, u64::from(b.2))).collect();
    times.sort_unstable();
    let window_s = 3.0;
    let most = RATE * BURST_S + RATE * (window_s + 1.0) + 64.0;
    for (i, &(start, _)) in times.iter().enumerate() {
        let end = start + (window_s * 1e9) as u64;
        let sum: u64 = times[i..].iter().take_while(|t| t.0 < end).map(|t| t.1).sum();
        assert!((sum as f64) <= most, "{sum} transitions in {window_s} s from {start}, the bound allows {most}");
    }
    let total: u64 = times.iter().map(|t| t.1).sum();
    let span_s = (times.last().unwrap().0 - times[0].0) as f64 / 1e9;
    assert!(total as f64 <= RATE * BURST_S + RATE * (span_s + 1.0), "{total} transitions in {span_s} s");
    eprintln!("flooder: {total} transitions recorded in {span_s:.1} s, {flooder}");
    // Slowed, not stopped: a good part of the bound is used.
    assert!(total as f64 >= 0.25 * RATE * span_s, "{total} transitions in {span_s} s");
}
