//! `rwm metrics`: a live view of every process's metrics.
//!
//! Data flow: two zenoh subscribers (the metrics of every process on
//! `rwm/<cluster>/metrics/**`, and the liveliness tokens on `rwm/<cluster>/alive/**`, with
//! history so that processes already running show up at once) turn samples into
//! [`board::Event`]s on a channel. The main thread drains the channel into a pure
//! [`board::Board`] and shows it one of three ways:
//!
//! - a terminal dashboard ([`draw`], ratatui + crossterm) redrawn about four times a
//!   second, when stdout is a terminal;
//! - one JSON object per line (each message as received, plus its `key`) with `--json`;
//! - a plain-text table every two seconds when stdout is not a terminal (`rwm metrics > file`).
//!
//! A message that does not decode is counted and reported on stderr, never fatal.
mod board;
mod draw;
mod tty;

use std::io::{IsTerminal, Write};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use ratatui::crossterm::event::{self as term_event, Event as TermEvent, KeyCode, KeyEventKind, KeyModifiers};
use rwm_protocol::session::{NetConfig, DEFAULT_ENDPOINT};
use rwm_protocol::Keys;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::shell::StopFlag;
use board::{decode_report, Board, Event, HISTORY};

/// Seconds between two plain-text tables when stdout is not a terminal.
const PLAIN_PERIOD_S: f64 = 2.0;
/// Bad messages reported one by one on stderr before only the count is.
const BAD_REPORTED: u64 = 20;

/// `rwm metrics`: watch every process of a cluster.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct MetricsArgs {
    /// Endpoint of the cluster (the launcher's), e.g. tcp/127.0.0.1:7447
    #[arg(long, default_value = DEFAULT_ENDPOINT)]
    pub(crate) connect: String,
    /// Cluster name (the `<cluster>` in `rwm/<cluster>/...`)
    #[arg(long, default_value = "default")]
    pub(crate) cluster: String,
    /// Print one JSON object per line (each metrics message as received, plus a "key" field) instead of the dashboard
    #[arg(long)]
    pub(crate) json: bool,
    /// Stop after this many seconds (default: run until q / Ctrl-C)
    #[arg(long, value_name = "SECONDS")]
    pub(crate) duration: Option<f64>,
    /// Show only processes of this role (actor, learner, recorder, imaginer, launcher, or
    /// any role a client uses); repeat for several (default: all)
    #[arg(long = "role", value_name = "ROLE")]
    pub(crate) roles: Vec<String>,
    /// Milliseconds between two redraws of the dashboard
    #[arg(long, default_value_t = 250, value_name = "MS")]
    pub(crate) refresh_ms: u64,
    /// Seconds to keep trying to reach the cluster before giving up
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS")]
    pub(crate) connect_timeout: f64,
    /// TLS credentials for a quic/HOST:PORT cluster (an observer's: `rwm credentials issue
    /// --role observer`)
    #[arg(long)]
    pub(crate) credentials: Option<std::path::PathBuf>,
}

impl MetricsArgs {
    /// Checks the values clap cannot, naming the bad one.
    fn validate(&self) -> anyhow::Result<()> {
        if let Some(d) = self.duration {
            if !(d.is_finite() && d >= 0.0) {
                bail!("--duration {d} is not a number of seconds >= 0");
            }
        }
        if !(self.connect_timeout.is_finite() && self.connect_timeout > 0.0) {
            bail!("--connect-timeout {} is not a number of seconds > 0", self.connect_timeout);
        }
        if self.refresh_ms == 0 {
            bail!("--refresh-ms 0: give a period in milliseconds, e.g. 250");
        }
        Ok(())
    }
}

/// Runs `rwm metrics` until q / Esc / Ctrl-C, a signal, or `--duration`.
pub(crate) fn run(args: MetricsArgs) -> anyhow::Result<()> {
    args.validate()?;
    let keys = Keys::new(&args.cluster).with_context(|| format!("bad --cluster {:?}", args.cluster))?;
    let stop = StopFlag::install()?;
    eprintln!("rwm metrics: connecting to {} (cluster {:?}) …", args.connect, args.cluster);
    let session = connect(&args.connect, args.credentials.as_deref(), Duration::from_secs_f64(args.connect_timeout))?;
    let (tx, rx) = mpsc::channel();
    let subscriptions = subscribe(&session, &keys, tx)?;
    let start = Instant::now();
    let deadline = args.duration.map(|d| start + Duration::from_secs_f64(d));
    let title = format!("cluster {} @ {}", args.cluster, args.connect);
    let board = Board::new(keys, args.roles.clone(), HISTORY);
    let result = if args.json {
        let stdout = std::io::stdout();
        let stats = stream_json(&rx, &board, &mut stdout.lock(), deadline, &stop)?;
        eprintln!("rwm metrics: {} messages printed, {} malformed", stats.printed, stats.bad);
        Ok(())
    } else if std::io::stdout().is_terminal() {
        dashboard(&rx, board, title, start, deadline, Duration::from_millis(args.refresh_ms), &stop)
    } else {
        eprintln!("rwm metrics: stdout is not a terminal: printing a plain table every {PLAIN_PERIOD_S} s (pass --json for one JSON object per line)");
        plain(&rx, board, &title, start, deadline, &stop)
    };
    drop(subscriptions);
    // Leaving without closing would only delay the peers noticing; never an error.
    let _ = session.close().wait();
    result
}

/// Opens a client session on `endpoint`, trying for at most `timeout`; the error names
/// the endpoint and what to do.
fn connect(endpoint: &str, credentials: Option<&std::path::Path>, timeout: Duration) -> anyhow::Result<zenoh::Session> {
    let mut net = NetConfig::connect(endpoint);
    net.tls = credentials.map(rwm_protocol::session::Credentials::in_dir);
    let mut config = net.to_zenoh().with_context(|| format!("bad --connect {endpoint:?}"))?;
    let ms = timeout.as_millis().max(1);
    config
        .insert_json5("connect/timeout_ms", &format!("{{ client: {ms}, peer: -1, router: -1 }}"))
        .map_err(|e| anyhow::anyhow!("zenoh config connect/timeout_ms: {e}"))?;
    zenoh::open(config).wait().map_err(anyhow::Error::from_boxed).with_context(|| {
        format!(
            "could not reach the cluster at {endpoint} within {} s: is `rwm launch` (or a zenoh router) running \
             there? Start it, or pass --connect with the endpoint it listens on",
            timeout.as_secs_f64()
        )
    })
}

/// The two subscribers; dropping them undeclares them.
struct Subscriptions {
    _metrics: zenoh::pubsub::Subscriber<()>,
    _alive: zenoh::pubsub::Subscriber<()>,
}

/// Subscribes to every metrics key and every liveliness token of the cluster, sending
/// each sample to `tx` as an [`Event`].
fn subscribe(session: &zenoh::Session, keys: &Keys, tx: mpsc::Sender<Event>) -> anyhow::Result<Subscriptions> {
    let metrics_tx = tx.clone();
    let metrics = session
        .declare_subscriber(keys.all_metrics())
        .callback(move |sample| {
            let event = Event::Metrics {
                key: sample.key_expr().as_str().to_owned(),
                payload: sample.payload().to_bytes().into_owned(),
            };
            // The receiver is gone only while shutting down.
            let _ = metrics_tx.send(event);
        })
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscribing to {}", keys.all_metrics()))?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys.all_alive())
        .history(true)
        .callback(move |sample| {
            let alive = sample.kind() == SampleKind::Put;
            let _ = tx.send(Event::Liveliness { key: sample.key_expr().as_str().to_owned(), alive });
        })
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscribing to liveliness {}", keys.all_alive()))?;
    Ok(Subscriptions { _metrics: metrics, _alive: alive })
}

/// Whether the run should end: a signal, or the deadline passed.
fn should_stop(stop: &StopFlag, deadline: Option<Instant>) -> bool {
    stop.is_set() || deadline.is_some_and(|d| Instant::now() >= d)
}

/// How long to wait for the next event: `tick`, cut short by the deadline.
fn wait_for(tick: Duration, deadline: Option<Instant>) -> Duration {
    deadline.map_or(tick, |d| tick.min(d.saturating_duration_since(Instant::now())))
}

/// What `--json` did.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
struct JsonStats {
    printed: u64,
    bad: u64,
}

/// `--json`: writes each metrics message (of the wanted roles) to `out` as one JSON
/// object per line, as received plus a `"key"` field, flushing each line. Malformed
/// messages are counted and reported on stderr. A closed pipe ends the run quietly.
fn stream_json(
    rx: &mpsc::Receiver<Event>,
    board: &Board,
    out: &mut impl Write,
    deadline: Option<Instant>,
    stop: &StopFlag,
) -> anyhow::Result<JsonStats> {
    let mut stats = JsonStats::default();
    while !should_stop(stop, deadline) {
        let event = match rx.recv_timeout(wait_for(Duration::from_millis(100), deadline)) {
            Ok(e) => e,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let Event::Metrics { key, payload } = event else { continue };
        let line = match json_line(board, &key, &payload) {
            Ok(Some(line)) => line,
            Ok(None) => continue,
            Err(e) => {
                stats.bad += 1;
                if stats.bad <= BAD_REPORTED {
                    eprintln!("rwm metrics: {e} (counted, {} so far)", stats.bad);
                }
                continue;
            }
        };
        match writeln!(out, "{line}").and_then(|()| out.flush()) {
            Ok(()) => stats.printed += 1,
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => break,
            Err(e) => return Err(e).context("writing to stdout"),
        }
    }
    Ok(stats)
}

/// The `--json` line of one sample: `None` when its role is filtered out, an error when
/// it does not decode.
fn json_line(board: &Board, key: &str, payload: &[u8]) -> Result<Option<String>, String> {
    let report = decode_report(board.keys(), key, payload)?;
    if !board.wants(&report.role) {
        return Ok(None);
    }
    // Print what was received (fields rwm does not know included), not our re-encoding.
    let mut value: serde_json::Value =
        serde_json::from_slice(payload).map_err(|e| format!("bad metrics message on {key}: {e}"))?;
    let Some(object) = value.as_object_mut() else {
        return Err(format!("bad metrics message on {key}: not a JSON object"));
    };
    object.insert("key".to_owned(), serde_json::Value::String(key.to_owned()));
    Ok(Some(value.to_string()))
}

/// Applies every waiting event to the board; bad messages are counted in it.
fn drain(rx: &mpsc::Receiver<Event>, board: &mut Board, now: f64) {
    while let Ok(event) = rx.try_recv() {
        let _ = board.apply(&event, now);
    }
}

/// Puts the terminal back (raw mode off, main screen) when dropped, on error paths too;
/// `ratatui::try_init` also installs a panic hook that does the same.
struct RestoreTerminal;

impl Drop for RestoreTerminal {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

/// What a key asks of the dashboard.
enum KeyAction {
    Quit,
    Redraw,
    Ignore,
}

fn on_key(key: ratatui::crossterm::event::KeyEvent, board: &Board, ui: &mut draw::Ui) -> KeyAction {
    if key.kind == KeyEventKind::Release {
        return KeyAction::Ignore;
    }
    match key.code {
        KeyCode::Char('q') | KeyCode::Esc => return KeyAction::Quit,
        KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => return KeyAction::Quit,
        KeyCode::Up | KeyCode::Char('k') => ui.move_selection(board, -1),
        KeyCode::Down | KeyCode::Char('j') => ui.move_selection(board, 1),
        KeyCode::PageUp => ui.move_selection(board, -10),
        KeyCode::PageDown => ui.move_selection(board, 10),
        KeyCode::Home => ui.move_selection(board, isize::MIN / 2),
        KeyCode::End => ui.move_selection(board, isize::MAX / 2),
        _ => return KeyAction::Ignore,
    }
    // Show the new selection at once.
    KeyAction::Redraw
}

/// The terminal dashboard.
fn dashboard(
    rx: &mpsc::Receiver<Event>,
    mut board: Board,
    title: String,
    start: Instant,
    deadline: Option<Instant>,
    refresh: Duration,
    stop: &StopFlag,
) -> anyhow::Result<()> {
    let _restore = RestoreTerminal;
    let mut terminal = ratatui::try_init().context("setting up the terminal (raw mode, alternate screen)")?;
    let input = tty::Tty::open().context("opening the terminal for keys")?;
    let mut ui = draw::Ui::new(title);
    while !should_stop(stop, deadline) {
        let now = start.elapsed().as_secs_f64();
        drain(rx, &mut board, now);
        board.tick(now);
        terminal.draw(|f| draw::draw(f, &board, &mut ui, now)).context("drawing the dashboard")?;
        let next = Instant::now() + refresh;
        // Keys until the next redraw: first those crossterm has already read (it may read
        // several at once), then wait on the terminal itself, which also tells a hang-up.
        'keys: loop {
            while term_event::poll(Duration::ZERO).context("reading the terminal")? {
                let TermEvent::Key(key) = term_event::read().context("reading the terminal")? else { continue };
                match on_key(key, &board, &mut ui) {
                    KeyAction::Quit => return Ok(()),
                    KeyAction::Redraw => break 'keys,
                    KeyAction::Ignore => {}
                }
            }
            let left = wait_for(next.saturating_duration_since(Instant::now()), deadline);
            if left.is_zero() || stop.is_set() {
                break;
            }
            match input.wait(left) {
                tty::Input::Gone => {
                    tracing::warn!("the terminal went away; rwm metrics stops");
                    return Ok(());
                }
                tty::Input::Idle => break,
                tty::Input::Ready => {}
            }
        }
    }
    Ok(())
}

/// Stdout is not a terminal: a plain-text table every [`PLAIN_PERIOD_S`].
fn plain(
    rx: &mpsc::Receiver<Event>,
    mut board: Board,
    title: &str,
    start: Instant,
    deadline: Option<Instant>,
    stop: &StopFlag,
) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut next_print = PLAIN_PERIOD_S;
    let mut bad_reported = 0;
    loop {
        let finished = should_stop(stop, deadline);
        let now = start.elapsed().as_secs_f64();
        drain(rx, &mut board, now);
        board.tick(now);
        while bad_reported < board.bad.min(BAD_REPORTED) {
            bad_reported += 1;
            if let Some(e) = &board.last_error {
                eprintln!("rwm metrics: {e} ({} malformed so far)", board.bad);
            }
        }
        if now >= next_print || finished {
            next_print = now + PLAIN_PERIOD_S;
            let text = draw::plain_table(&board, title, now);
            match writeln!(out, "{text}").and_then(|()| out.flush()) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
                Err(e) => return Err(e).context("writing to stdout"),
            }
        }
        if finished {
            return Ok(());
        }
        std::thread::sleep(wait_for(Duration::from_millis(100), deadline));
    }
}

#[cfg(test)]
mod tests {
    use rwm_protocol::metrics::{names, MetricsMessage};
    use rwm_protocol::session::{free_local_port, open, wait_until};
    use rwm_protocol::Role;

    use super::board::Liveness;
    use super::*;

    fn actor_message(step: u64) -> MetricsMessage {
        MetricsMessage::now("actor", "a0", step, [(names::STEPS_PER_SECOND.to_owned(), 250.0)].into())
    }

    #[test]
    fn json_lines_are_the_message_plus_its_key() {
        let keys = Keys::new("t").unwrap();
        let board = Board::new(keys.clone(), vec![], HISTORY);
        let key = keys.metrics(Role::Actor, "a0");
        let line = json_line(&board, &key, &actor_message(3).to_bytes()).unwrap().unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["key"], "rwm/t/metrics/actor/a0");
        assert_eq!(v["step"], 3);
        assert_eq!(v["scalars"][names::STEPS_PER_SECOND], 250.0);
        assert!(json_line(&board, &key, b"[1,2]").unwrap_err().contains(&key));
        let learners = Board::new(keys, vec!["learner".into()], HISTORY);
        assert_eq!(json_line(&learners, &key, &actor_message(3).to_bytes()), Ok(None));
    }

    #[test]
    fn an_unreachable_cluster_is_named_with_what_to_do() {
        let port = free_local_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let err = connect(&endpoint, None, Duration::from_millis(500)).unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains(&endpoint) && msg.contains("rwm launch"), "{msg}");
        let err = connect("127.0.0.1:7447", None, Duration::from_millis(500)).unwrap_err();
        assert!(format!("{err:#}").contains("--connect \"127.0.0.1:7447\""), "{err:#}");
    }

    /// A real router, a real client: metrics and liveliness reach the board, and `--json`
    /// prints the message.
    #[test]
    fn live_metrics_and_liveliness_reach_the_board_through_zenoh() {
        let endpoint = format!("tcp/127.0.0.1:{}", free_local_port().unwrap());
        let router = open(&NetConfig::listen(&endpoint)).unwrap();
        let keys = Keys::new("live").unwrap();
        let client = connect(&endpoint, None, Duration::from_secs(5)).unwrap();
        let (tx, rx) = mpsc::channel();
        let _subs = subscribe(&client, &keys, tx).unwrap();
        let token = router.liveliness().declare_token(keys.alive(Role::Actor, "a0")).wait().unwrap();
        let mut board = Board::new(keys.clone(), vec![], HISTORY);
        let key = keys.metrics(Role::Actor, "a0");
        let mut step = 0;
        let got = wait_until(Duration::from_secs(10), || {
            step += 1;
            router.put(&key, actor_message(step).to_bytes()).wait().unwrap();
            std::thread::sleep(Duration::from_millis(50));
            drain(&rx, &mut board, 1.0);
            board.rows(1.0).first().is_some_and(|r| r.liveness == Liveness::Alive && r.step.is_some())
        });
        assert!(got, "rows: {:?}", board.rows(1.0));
        let row = &board.rows(1.0)[0];
        assert_eq!((row.pid.role.as_str(), row.pid.id.as_str()), ("actor", "a0"));
        assert_eq!(row.main, [(names::STEPS_PER_SECOND.to_owned(), 250.0)]);

        token.undeclare().wait().unwrap();
        assert!(wait_until(Duration::from_secs(10), || {
            drain(&rx, &mut board, 2.0);
            board.rows(2.0)[0].liveness == Liveness::Gone
        }));

        // --json through the same subscription, with a malformed message in between.
        router.put(&key, b"not json".to_vec()).wait().unwrap();
        router.put(&key, actor_message(1000).to_bytes()).wait().unwrap();
        let mut out = Vec::new();
        let deadline = Some(Instant::now() + Duration::from_secs(2));
        let stats = stream_json(&rx, &board, &mut out, deadline, &StopFlag::manual()).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert!(
            text.lines().any(|l| l.contains("\"step\":1000") && l.contains("\"key\":\"rwm/live/metrics/actor/a0\"")),
            "{text}"
        );
        assert_eq!(stats.bad, 1);
    }
}
