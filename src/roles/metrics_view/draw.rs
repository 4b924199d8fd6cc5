//! Drawing `rwm metrics` from a [`Board`]: the terminal dashboard (ratatui) and the
//! plain-text table printed when stdout is not a terminal.
//!
//! The dashboard, top to bottom: a summary line, the process table (one row per process,
//! the selected one highlighted), then side by side the cluster series as sparklines and
//! every scalar of the selected process with its own history.
use std::fmt::Write as _;

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Cell, Paragraph, Row, Sparkline, Table, TableState};
use ratatui::Frame;

use super::board::{Board, Liveness, ProcessId, RowView, HISTORY, SAMPLE_PERIOD_S, STALE_AFTER_S};

/// Rows of one cluster plot, a label line and a sparkline: at least 3, at most 8, as
/// many as the panel allows.
const PLOT_ROWS: (u16, u16) = (3, 8);

/// What the dashboard remembers between frames.
#[derive(Debug, Clone)]
pub(crate) struct Ui {
    /// Where the view is connected, e.g. `cluster default @ tcp/127.0.0.1:7447`.
    pub(crate) title: String,
    /// The process whose scalars the right panel shows (the first one if `None`).
    pub(crate) selected: Option<ProcessId>,
    table: TableState,
}

impl Ui {
    /// A fresh view state.
    pub(crate) fn new(title: String) -> Self {
        Ui { title, selected: None, table: TableState::new() }
    }

    /// The index of the selected process in the table, defaulting to the first one.
    fn selected_index(&self, board: &Board) -> Option<usize> {
        let found = self.selected.as_ref().and_then(|s| board.process_ids().position(|p| p == s));
        found.or_else(|| board.process_ids().next().map(|_| 0))
    }

    /// Moves the selection `delta` rows (clamped to the table).
    pub(crate) fn move_selection(&mut self, board: &Board, delta: isize) {
        let n = board.process_ids().count();
        if n == 0 {
            return;
        }
        let i = self.selected_index(board).unwrap_or(0) as isize;
        let j = (i + delta).clamp(0, n as isize - 1) as usize;
        self.selected = board.process_ids().nth(j).cloned();
    }
}

/// Draws the whole dashboard.
pub(crate) fn draw(frame: &mut Frame, board: &Board, ui: &mut Ui, now: f64) {
    let area = frame.area();
    let rows = board.rows(now);
    let table_h = (rows.len().max(1) as u16 + 3).clamp(4, (area.height * 45 / 100).max(4));
    let [head, table, bottom] =
        Layout::vertical([Constraint::Length(2), Constraint::Length(table_h), Constraint::Fill(1)]).areas(area);
    draw_header(frame, head, board, ui);
    draw_table(frame, table, board, ui, &rows);
    let [left, right] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(bottom);
    draw_cluster(frame, left, board);
    draw_process(frame, right, board, ui);
}

fn draw_header(frame: &mut Frame, area: Rect, board: &Board, ui: &Ui) {
    let (alive, gone, total) = board.counts();
    let summary = Line::from(vec![
        Span::styled(" rwm metrics ", Style::new().add_modifier(Modifier::BOLD)),
        Span::raw(format!(
            "· {} · {total} processes ({alive} alive, {gone} gone) · {} reports, {} bad",
            ui.title, board.received, board.bad
        )),
    ]);
    let second = match &board.last_error {
        Some(e) => Line::styled(format!(" last bad message: {e}"), Style::new().fg(Color::Red)),
        None => Line::styled(
            format!(
                " ↑/↓ select a process · q, Esc or Ctrl-C quit · cluster series: a point every {SAMPLE_PERIOD_S} s, last {HISTORY}"
            ),
            Style::new().fg(Color::DarkGray),
        ),
    };
    frame.render_widget(Paragraph::new(vec![summary, second]), area);
}

fn draw_table(frame: &mut Frame, area: Rect, board: &Board, ui: &mut Ui, rows: &[RowView]) {
    let block = Block::bordered().title(" processes ");
    if rows.is_empty() {
        let wait = format!(
            "waiting for metrics on {}/metrics/** and liveliness on {}/alive/** …",
            board.keys().prefix(),
            board.keys().prefix()
        );
        frame.render_widget(Paragraph::new(wait).block(block), area);
        return;
    }
    let id_w = rows.iter().map(|r| r.pid.id.chars().count()).max().unwrap_or(2).clamp(2, 24) as u16;
    let header =
        Row::new(["role", "id", "state", "age", "step", "metrics"]).style(Style::new().add_modifier(Modifier::BOLD));
    let body = rows.iter().map(|r| {
        let state_style = match r.liveness {
            Liveness::Alive => Style::new().fg(Color::Green),
            Liveness::Gone => Style::new().fg(Color::Red),
            Liveness::Unknown => Style::new().fg(Color::Yellow),
        };
        let age_style =
            if r.age_s.is_some_and(|a| a > STALE_AFTER_S) { Style::new().fg(Color::Yellow) } else { Style::new() };
        Row::new(vec![
            Cell::from(r.pid.role.clone()),
            Cell::from(r.pid.id.clone()),
            Cell::from(r.liveness.as_str()).style(state_style),
            Cell::from(r.age_s.map_or("-".to_owned(), fmt_age)).style(age_style),
            Cell::from(r.step.map_or("-".to_owned(), |s| s.to_string())),
            Cell::from(main_text(r, "  ")),
        ])
    });
    let widths = [
        Constraint::Length(8),
        Constraint::Length(id_w),
        Constraint::Length(5),
        Constraint::Length(6),
        Constraint::Length(10),
        Constraint::Fill(1),
    ];
    let table = Table::new(body, widths)
        .header(header)
        .block(block)
        .row_highlight_style(Style::new().add_modifier(Modifier::REVERSED));
    ui.table.select(ui.selected_index(board));
    frame.render_stateful_widget(table, area, &mut ui.table);
}

fn draw_cluster(frame: &mut Frame, area: Rect, board: &Board) {
    let block = Block::bordered().title(" cluster ");
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let series = board.plotted_series();
    if series.is_empty() {
        frame.render_widget(Paragraph::new("no cluster series yet"), inner);
        return;
    }
    let plot_rows = (inner.height / series.len().max(1) as u16).clamp(PLOT_ROWS.0, PLOT_ROWS.1);
    let fit = (inner.height / plot_rows) as usize;
    for (k, s) in series.iter().take(fit).enumerate() {
        let y = inner.y + k as u16 * plot_rows;
        let label_area = Rect { y, height: 1, ..inner };
        let plot_area = Rect { y: y + 1, height: plot_rows - 1, ..inner };
        let range =
            s.ring.min_max().map_or(String::new(), |(lo, hi)| format!("  [{} … {}]", fmt_value(lo), fmt_value(hi)));
        let label = Line::from(vec![
            Span::styled(s.label(), Style::new().fg(Color::Cyan)),
            Span::styled(
                format!("  {}", s.ring.last().map_or("-".to_owned(), fmt_value)),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            Span::styled(range, Style::new().fg(Color::DarkGray)),
        ]);
        frame.render_widget(Paragraph::new(label), label_area);
        let values: Vec<f64> = s.ring.values().collect();
        // Eight levels a row: the lowest value still shows as the lowest tick.
        let levels = 8 * u64::from(plot_area.height);
        let bars = sparkline_bars(&values, plot_area.width as usize, levels);
        frame.render_widget(Sparkline::default().data(bars).max(levels).style(Style::new().fg(Color::Cyan)), plot_area);
    }
    if series.len() > fit {
        let more = Rect { y: inner.y + inner.height.saturating_sub(1), height: 1, ..inner };
        let text = format!("… {} more series (enlarge the terminal)", series.len() - fit);
        frame.render_widget(Paragraph::new(text).style(Style::new().fg(Color::DarkGray)).right_aligned(), more);
    }
}

fn draw_process(frame: &mut Frame, area: Rect, board: &Board, ui: &Ui) {
    let pid = ui.selected_index(board).and_then(|i| board.process_ids().nth(i));
    let Some((pid, p)) = pid.and_then(|pid| board.process(pid).map(|p| (pid, p))) else {
        frame.render_widget(Paragraph::new("").block(Block::bordered().title(" selected process ")), area);
        return;
    };
    let title =
        format!(" {} {} · step {} · {} reports · {} scalars ", pid.role, pid.id, p.step, p.reports, p.scalars.len());
    let block = Block::bordered().title(title);
    let inner = block.inner(area);
    let name_w = p.scalars.keys().map(|n| n.chars().count()).max().unwrap_or(4).clamp(4, 32) as u16;
    let value_w = 10u16;
    let spark_w = inner.width.saturating_sub(name_w + value_w + 2) as usize;
    let rows = p.scalars.iter().map(|(name, v)| {
        let values: Vec<f64> = p.history.get(name).map(|r| r.values().collect()).unwrap_or_default();
        Row::new(vec![
            Cell::from(name.clone()).style(Style::new().fg(Color::Cyan)),
            Cell::from(Line::from(fmt_value(*v)).right_aligned()),
            Cell::from(spark_text(&values, spark_w)),
        ])
    });
    let widths = [Constraint::Length(name_w), Constraint::Length(value_w), Constraint::Fill(1)];
    frame.render_widget(Table::new(rows, widths).block(block), area);
}

/// The main scalars of a row as `short value` pairs joined by `sep`.
fn main_text(r: &RowView, sep: &str) -> String {
    r.main.iter().map(|(n, v)| format!("{} {}", short_name(n), fmt_value(*v))).collect::<Vec<_>>().join(sep)
}

/// A metric name short enough for the table: `charts/steps_per_second` -> `steps/s`,
/// `losses/policy` -> `loss_policy`, `recorder/gaps` -> `gaps`.
pub(crate) fn short_name(name: &str) -> String {
    let (prefix, rest) = name.rsplit_once('/').unwrap_or(("", name));
    let rest = rest.replace("_per_second", "/s");
    match prefix {
        "losses" => format!("loss_{rest}"),
        "errors" => format!("err_{rest}"),
        _ => rest,
    }
}

/// Seconds as `0.4s`, `12s`, `3m05s`.
pub(crate) fn fmt_age(s: f64) -> String {
    if s < 10.0 {
        format!("{s:.1}s")
    } else if s < 600.0 {
        format!("{s:.0}s")
    } else {
        let m = (s / 60.0).floor();
        format!("{m:.0}m{:02.0}s", (s - m * 60.0).floor())
    }
}

/// A value in at most about 7 characters: integers as such up to 10^6, then `1.23M`;
/// other values with four significant digits, tiny ones in exponent form.
pub(crate) fn fmt_value(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a >= 1e6 {
        let (d, unit) = if a >= 1e12 {
            (1e12, "T")
        } else if a >= 1e9 {
            (1e9, "G")
        } else {
            (1e6, "M")
        };
        return format!("{:.2}{unit}", v / d);
    }
    if v == 0.0 {
        // Not "-0".
        return "0".to_owned();
    }
    if v.fract() == 0.0 {
        return format!("{v:.0}");
    }
    if a < 1e-3 {
        return format!("{v:.2e}");
    }
    let decimals = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let text = format!("{v:.decimals$}");
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        text
    }
}

/// Sparkline bars for the last `width` values, scaled to `1..=levels` between their min
/// and max (so a constant series is a flat line, and negative values work); non-finite
/// values leave a gap.
pub(crate) fn sparkline_bars(values: &[f64], width: usize, levels: u64) -> Vec<Option<u64>> {
    let top = levels.max(1) - 1;
    let tail = &values[values.len().saturating_sub(width)..];
    let (lo, hi) = tail
        .iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    tail.iter()
        .map(|&v| {
            if !v.is_finite() {
                None
            } else if hi > lo {
                Some(1 + ((v - lo) / (hi - lo) * top as f64).round() as u64)
            } else {
                Some(1)
            }
        })
        .collect()
}

/// The last `width` values as a one-line text sparkline (`▁▂▃▄▅▆▇█`).
pub(crate) fn spark_text(values: &[f64], width: usize) -> String {
    const TICKS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];
    sparkline_bars(values, width, TICKS.len() as u64)
        .into_iter()
        .map(|b| b.map_or(' ', |b| TICKS[(b as usize).clamp(1, TICKS.len()) - 1]))
        .collect()
}

/// The plain-text table printed every few seconds when stdout is not a terminal.
pub(crate) fn plain_table(board: &Board, title: &str, now: f64) -> String {
    let (alive, gone, total) = board.counts();
    let mut out = format!(
        "rwm metrics · {title} · t={now:.0}s · {total} processes ({alive} alive, {gone} gone) · {} reports, {} bad\n",
        board.received, board.bad
    );
    let rows: Vec<[String; 6]> = board
        .rows(now)
        .iter()
        .map(|r| {
            [
                r.pid.role.clone(),
                r.pid.id.clone(),
                r.liveness.as_str().to_owned(),
                r.age_s.map_or("-".to_owned(), fmt_age),
                r.step.map_or("-".to_owned(), |s| s.to_string()),
                r.main
                    .iter()
                    .map(|(n, v)| format!("{}={}", short_name(n), fmt_value(*v)))
                    .collect::<Vec<_>>()
                    .join(" "),
            ]
        })
        .collect();
    let head = ["role", "id", "state", "age", "step", "metrics"].map(str::to_owned);
    let mut widths = [0usize; 6];
    for r in std::iter::once(&head).chain(&rows) {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    for r in std::iter::once(&head).chain(&rows) {
        let mut line = String::new();
        for (k, (w, c)) in widths.iter().zip(r).enumerate() {
            if k + 1 == r.len() {
                line.push_str(c);
            } else {
                let _ = write!(line, "{c:<w$}  ");
            }
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    let series: Vec<String> = board
        .plotted_series()
        .iter()
        .filter_map(|s| s.ring.last().map(|v| format!("{}={}", s.label(), fmt_value(v))))
        .collect();
    if !series.is_empty() {
        let _ = writeln!(out, "cluster: {}", series.join(" · "));
    }
    if let Some(e) = &board.last_error {
        let _ = writeln!(out, "last bad message: {e}");
    }
    out
}

#[cfg(test)]
mod tests {
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;
    use rwm_protocol::metrics::names;
    use rwm_protocol::{Keys, Role};

    use super::super::board::tests::report;
    use super::super::board::Event;
    use super::*;

    fn filled_board() -> Board {
        let keys = Keys::new("t").unwrap();
        let mut b = Board::new(keys.clone(), vec![], HISTORY);
        for i in 0..20u32 {
            let t = f64::from(i);
            b.apply(
                &report(
                    &keys,
                    Role::Actor,
                    "a0",
                    u64::from(i) * 100,
                    &[(names::STEPS_PER_SECOND, 100.0 + t), (names::EPISODES, t)],
                ),
                t,
            )
            .unwrap();
            b.apply(
                &report(&keys, Role::Learner, "learner-0", u64::from(i), &[(names::LOSS_WORLD_MODEL, 1.0 / (1.0 + t))]),
                t,
            )
            .unwrap();
            b.apply(&report(&keys, Role::Recorder, "rec", 0, &[(names::RECORDED, 64.0 * t), (names::GAPS, 0.0)]), t)
                .unwrap();
            b.tick(t);
        }
        b.apply(&Event::Liveliness { key: keys.alive(Role::Actor, "a0"), alive: true }, 19.0).unwrap();
        b.apply(&Event::Liveliness { key: keys.alive(Role::Imaginer, "im-gone"), alive: false }, 19.0).unwrap();
        b
    }

    fn screen(terminal: &Terminal<TestBackend>) -> String {
        let buf = terminal.backend().buffer();
        let w = buf.area.width as usize;
        buf.content().chunks(w).map(|row| row.iter().map(|c| c.symbol()).collect::<String>() + "\n").collect()
    }

    #[test]
    fn dashboard_renders_processes_series_and_the_selected_scalars() {
        let board = filled_board();
        let mut ui = Ui::new("cluster t @ tcp/127.0.0.1:7447".into());
        let mut terminal = Terminal::new(TestBackend::new(140, 40)).unwrap();
        terminal.draw(|f| draw(f, &board, &mut ui, 19.5)).unwrap();
        let text = screen(&terminal);
        for want in [
            "a0",
            "learner-0",
            "rec",
            "im-gone",
            "gone",
            "alive",
            "charts/steps_per_second (Σ actor)",
            "losses/world_model",
            "steps/s 119",
        ] {
            assert!(text.contains(want), "{want:?} missing from\n{text}");
        }
        // The first row (learner) is selected: its scalars show on the right.
        assert!(text.contains("learner learner-0 · step 19"), "{text}");
        ui.move_selection(&board, 1);
        ui.move_selection(&board, 1);
        terminal.draw(|f| draw(f, &board, &mut ui, 19.5)).unwrap();
        let text = screen(&terminal);
        assert!(text.contains("actor a0 · step 1900"), "{text}");
        assert!(text.contains("actors/episodes"), "{text}");
    }

    #[test]
    fn dashboard_survives_an_empty_board_and_a_tiny_terminal() {
        let board = Board::new(Keys::new("t").unwrap(), vec![], HISTORY);
        let mut ui = Ui::new("x".into());
        let mut terminal = Terminal::new(TestBackend::new(100, 12)).unwrap();
        terminal.draw(|f| draw(f, &board, &mut ui, 0.0)).unwrap();
        assert!(screen(&terminal).contains("waiting for metrics on rwm/t/metrics/**"));
        let board = filled_board();
        for (w, h) in [(10, 3), (1, 1), (200, 5)] {
            let mut terminal = Terminal::new(TestBackend::new(w, h)).unwrap();
            terminal.draw(|f| draw(f, &board, &mut ui, 1.0)).unwrap();
        }
    }

    #[test]
    fn plain_table_lists_every_process() {
        let text = plain_table(&filled_board(), "cluster t", 19.5);
        assert!(text.contains("learner-0"), "{text}");
        assert!(
            text.lines().any(|l| l.starts_with("actor") && l.contains("alive") && l.contains("steps/s=119")),
            "{text}"
        );
        assert!(text.contains("cluster: charts/steps_per_second (Σ actor)=119"), "{text}");
    }

    #[test]
    fn values_and_sparklines_are_compact() {
        assert_eq!(fmt_value(12.0), "12");
        assert_eq!(fmt_value(-0.0), "0");
        assert_eq!(fmt_value(1234.5678), "1235");
        assert_eq!(fmt_value(0.123456), "0.1235");
        assert_eq!(fmt_value(-2.5), "-2.5");
        assert_eq!(fmt_value(0.05), "0.05");
        assert_eq!(fmt_value(99.99999), "100");
        assert_eq!(fmt_value(3.2e7), "32.00M");
        assert_eq!(fmt_value(1.5e-5), "1.50e-5");
        assert_eq!(fmt_age(3.21), "3.2s");
        assert_eq!(fmt_age(754.0), "12m34s");
        assert_eq!(short_name(names::STEPS_PER_SECOND), "steps/s");
        assert_eq!(short_name("losses/policy"), "loss_policy");
        assert_eq!(spark_text(&[0.0, 1.0, 2.0, f64::NAN], 3), "▁█ ");
        assert_eq!(spark_text(&[-1.0, 1.0], 10), "▁█");
        assert_eq!(sparkline_bars(&[5.0, 5.0], 4, 16), [Some(1), Some(1)]);
        assert_eq!(sparkline_bars(&[0.0, 0.5, 1.0], 4, 16), [Some(1), Some(9), Some(16)]);
    }
}
