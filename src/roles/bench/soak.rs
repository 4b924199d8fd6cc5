//! `rwm bench soak`: memory over time of a cluster left running: `rwm launch`
//! with many actors for minutes, the resident memory of every process of it sampled from
//! /proc, so that a queue or per-actor state that grows without bound shows as a slope.
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

/// Settings of `rwm bench soak`.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct SoakArgs {
    /// Actor processes.
    #[arg(long, default_value_t = 8)]
    pub(crate) actors: usize,
    /// Environments per actor.
    #[arg(long, default_value_t = 16)]
    pub(crate) envs: usize,
    /// Minutes the cluster runs.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) minutes: f64,
    /// Seconds between two samples.
    #[arg(long, default_value_t = 30.0)]
    pub(crate) every_s: f64,
    /// Actors flat out instead of at real time (more data per second, less like robots).
    #[arg(long)]
    pub(crate) flat_out: bool,
    /// Robot (a built-in name).
    #[arg(long, default_value = "pendulum")]
    pub(crate) robot: String,
}

/// The process ids under `root` (itself included) with their command's role word.
fn tree(root: u32) -> BTreeMap<u32, String> {
    let mut children: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
    let mut names = BTreeMap::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else { continue };
        // The parent pid is the 2nd field after the ")" that ends the command name.
        let Some(ppid) = stat.rsplit_once(')').and_then(|(_, r)| r.split_whitespace().nth(1)?.parse::<u32>().ok())
        else {
            continue;
        };
        children.entry(ppid).or_default().push(pid);
        let cmd = std::fs::read(entry.path().join("cmdline")).unwrap_or_default();
        let args: Vec<String> = cmd.split(|b| *b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
        let role = args.get(1).cloned().unwrap_or_default();
        let id = args.windows(2).find(|w| w[0] == "--id").map(|w| w[1].clone());
        names.insert(pid, id.map_or(role.clone(), |id| format!("{role} {id}")));
    }
    let mut out = BTreeMap::new();
    let mut todo = vec![root];
    while let Some(p) = todo.pop() {
        out.insert(p, names.get(&p).cloned().unwrap_or_default());
        todo.extend(children.get(&p).into_iter().flatten());
    }
    out
}

/// Resident memory of `pid` in MiB.
fn rss_mib(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(Path::new("/proc").join(pid.to_string()).join("status")).ok()?;
    let kb: f64 = status.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Runs the soak and prints one row per sample and the growth of each process.
pub(crate) fn run(a: &SoakArgs) -> anyhow::Result<()> {
    if !(a.minutes.is_finite() && a.minutes > 0.0 && a.every_s.is_finite() && a.every_s > 0.0) {
        bail!("--minutes {} and --every-s {} must be numbers > 0", a.minutes, a.every_s);
    }
    let port = rwm_protocol::session::free_local_port()?;
    let run_dir = std::env::temp_dir().join(format!("rwm-soak-{port}"));
    let seconds = a.minutes * 60.0;
    std::fs::create_dir_all(&run_dir)?;
    let config = run_dir.join("soak.toml");
    // Flat out, an actor may pass the recorder's rate bound, which is not what is measured.
    std::fs::write(&config, format!("[actors]\nenvs = {}\n\n[recorder]\nmax_actor_rate = 0\n", a.envs))?;
    let mut launch = Command::new(std::env::current_exe()?)
        .args(["launch", "--config", &config.display().to_string(), "--robot", &a.robot])
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--cluster", &format!("soak-{port}"), "--actors", &a.actors.to_string(), "--ingest-only"])
        .args(["--imaginers", "0", "--duration", &seconds.to_string(), "--realtime", &(!a.flat_out).to_string()])
        .args(["--run-dir", &run_dir.display().to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .context("starting rwm launch")?;
    println!(
        "rwm bench soak: {} actor(s) x {} envs of {}, {} min, {}; resident memory (MiB) every {} s",
        a.actors,
        a.envs,
        a.robot,
        a.minutes,
        if a.flat_out { "flat out" } else { "real time" },
        a.every_s
    );
    let started = Instant::now();
    let mut first: BTreeMap<String, f64> = BTreeMap::new();
    let mut last: BTreeMap<String, f64> = BTreeMap::new();
    while launch.try_wait()?.is_none() {
        std::thread::sleep(Duration::from_secs_f64(a.every_s.min(seconds)));
        let procs = tree(launch.id());
        let mut row: BTreeMap<String, f64> = BTreeMap::new();
        for (pid, name) in &procs {
            if let Some(m) = rss_mib(*pid) {
                // Actors summed: their count is the load, not a process to watch alone.
                let key = if name.starts_with("actor") { "actors (sum)".to_owned() } else { name.clone() };
                *row.entry(key).or_default() += m;
            }
        }
        if row.is_empty() {
            continue;
        }
        let cells: Vec<String> = row.iter().map(|(k, v)| format!("{k} {v:.0}")).collect();
        println!("  {:>6.0} s  {}", started.elapsed().as_secs_f64(), cells.join(" | "));
        for (k, v) in row {
            first.entry(k.clone()).or_insert(v);
            last.insert(k, v);
        }
    }
    let out = launch.wait_with_output()?;
    let summary = super::last_json(&String::from_utf8_lossy(&out.stdout));
    println!("growth from the first sample to the last (MiB):");
    for (k, v) in &last {
        println!("  {k:<20} {:>8.0} -> {v:>8.0}  ({:+.0})", first[k], v - first[k]);
    }
    if let Some(s) = summary {
        println!("recorded {} transitions, gaps {}", s["recorder"]["transitions"], s["recorder"]["gaps"]);
    }
    let _ = std::fs::remove_dir_all(&run_dir);
    Ok(())
}
