//! Pure render functions of the monitor: the model in, a frame out.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Clear, Dataset, Gauge, GraphType, Paragraph, Wrap};
use ratatui::Frame;

use super::app::{App, State, HISTORY_S};

/// Smallest area that gets the full monitor.
const FULL_W: u16 = 60;
/// See [`FULL_W`].
const FULL_H: u16 = 18;

/// Keys, as the footer and the help show them.
pub const KEYS: &[(&str, &str)] = &[
    ("Space/Esc", "protective stop (no confirmation)"),
    ("p", "pause / resume"),
    ("Tab/Up/Down", "select a live parameter"),
    ("+/-", "step the selected parameter within its range"),
    ("?", "help"),
    ("q", "quit (once stopped)"),
];

fn state_style(s: &State) -> Style {
    let c = match s {
        State::Running => Color::Green,
        State::Paused => Color::Yellow,
        State::Stopping(_) | State::Stopped(_) => Color::Red,
    };
    Style::default().fg(c).add_modifier(Modifier::BOLD)
}

/// Draw the whole monitor.
pub fn render(f: &mut Frame, app: &App) {
    let area = f.area();
    if area.width < FULL_W || area.height < FULL_H {
        render_compact(f, app, area);
        return;
    }
    let [header, timeline, devices, events, footer] = Layout::vertical([
        Constraint::Length(2),
        Constraint::Length(3),
        Constraint::Min(6),
        Constraint::Length(6),
        Constraint::Length(1),
    ])
    .areas(area);
    let second = if app.replay.is_some() {
        replay_line(app)
    } else {
        timing_line(app)
    };
    f.render_widget(Paragraph::new(vec![header_line(app), second]), header);
    render_timeline(f, app, timeline);
    render_devices(f, app, devices);
    render_events(f, app, events);
    f.render_widget(Paragraph::new(footer_line(app)), footer);
    if app.help {
        render_help(f, app, area);
    }
}

fn header_line(app: &App) -> Line<'static> {
    let state = app.state();
    let t = app.clock();
    let badge = if app.simulated {
        Span::styled(
            " SIMULATED ",
            Style::default().fg(Color::Black).bg(Color::Cyan),
        )
    } else {
        Span::styled(
            " HARDWARE ",
            Style::default().fg(Color::White).bg(Color::Red),
        )
    };
    // One clock, the event log's; the protocol's progress through its
    // plan (which a pause holds still) as a share, not as a second time.
    let clock = if app.expected_s.is_some() {
        format!("  t {t:.1} s  plan {:.0} %", 100.0 * app.progress())
    } else {
        format!("  t {t:.1} s")
    };
    let mut spans = vec![
        Span::styled("THERA ", Style::default().add_modifier(Modifier::BOLD)),
        Span::raw(format!("{} | {} ", app.protocol, app.patient)),
    ];
    if app.replay.is_some() {
        spans.push(Span::styled(
            " REPLAY ",
            Style::default().fg(Color::Black).bg(Color::Magenta),
        ));
        spans.push(Span::raw(" "));
    }
    spans.extend([
        badge,
        Span::raw(" "),
        Span::styled(state.label(), state_style(&state)),
        Span::raw(clock),
    ]);
    Line::from(spans)
}

/// A replay's second header line: playing or paused, the speed, the place
/// in the recording, and which recording it is.
fn replay_line(app: &App) -> Line<'static> {
    let Some(r) = &app.replay else {
        return Line::from("");
    };
    let speed = if r.speed < 1.0 {
        format!("x{}", r.speed)
    } else {
        format!("x{:.0}", r.speed)
    };
    Line::from(vec![
        Span::styled(
            if r.playing { "playing " } else { "paused  " },
            Style::default().add_modifier(Modifier::BOLD),
        ),
        Span::raw(format!(
            "{speed:<4} {:.1} / {:.1} s   {}  recorded {}",
            r.at_s, r.end_s, r.source, r.started
        )),
    ])
}

/// The header's second line: the control loop's timing so far — its
/// wake-ups' p99.9 lateness, the largest, and the deadlines it missed (in
/// yellow once there is one).
fn timing_line(app: &App) -> Line<'static> {
    use thera_engine::latency::duration_text;
    let Some(l) = app.snap.as_ref().and_then(|s| s.lateness) else {
        return Line::from("control loop  timing from its first wake-ups");
    };
    let style = if l.overruns > 0 {
        Style::default().fg(Color::Yellow)
    } else {
        Style::default()
    };
    Line::from(vec![
        Span::raw(format!(
            "control loop  p99.9 {}  max {}  ",
            duration_text(l.p99_9_us),
            duration_text(l.max_us)
        )),
        Span::styled(
            format!("overruns {} of {} wake-ups", l.overruns, l.wakeups),
            style,
        ),
    ])
}

fn render_timeline(f: &mut Frame, app: &App, area: Rect) {
    let t = app.snap.as_ref().map_or(0.0, |s| s.script_t);
    let mut spans = Vec::new();
    for (i, p) in app.phases.iter().enumerate() {
        if i > 0 {
            spans.push(Span::raw(" > "));
        }
        let current = app.phase.as_deref() == Some(p.name.as_str())
            && t >= p.start_s - 1e-6
            && t <= p.start_s + p.duration_s + 1.0;
        let done = t > p.start_s + p.duration_s;
        let style = if current {
            Style::default()
                .fg(Color::Black)
                .bg(Color::Yellow)
                .add_modifier(Modifier::BOLD)
        } else if done {
            Style::default().fg(Color::DarkGray)
        } else {
            Style::default()
        };
        spans.push(Span::styled(p.name.clone(), style));
    }
    if app.phases.is_empty() {
        spans.push(Span::raw(
            app.phase
                .clone()
                .unwrap_or_else(|| "(no phase plan)".into()),
        ));
    }
    let [names, bar] = Layout::vertical([Constraint::Length(2), Constraint::Length(1)]).areas(area);
    f.render_widget(
        Paragraph::new(Line::from(spans)).wrap(Wrap { trim: true }),
        names,
    );
    let ratio = app.progress();
    f.render_widget(
        Gauge::default()
            .ratio(ratio)
            .label(format!("{:.0} %", ratio * 100.0))
            .gauge_style(Style::default().fg(Color::Blue)),
        bar,
    );
}

fn render_devices(f: &mut Frame, app: &App, area: Rect) {
    if app.devices.is_empty() {
        return;
    }
    let rows = Layout::vertical(vec![
        Constraint::Ratio(1, app.devices.len() as u32);
        app.devices.len()
    ])
    .split(area);
    for (d, rect) in rows.iter().enumerate() {
        render_device(f, app, d, *rect);
    }
}

fn render_device(f: &mut Frame, app: &App, d: usize, area: Rect) {
    let view = &app.devices[d];
    let spec = view.spec;
    let snap = app.snap.as_ref().filter(|s| d < s.devices.len());
    let mode = snap
        .and_then(|s| spec.modes.get(s.devices[d].mode))
        .map_or("-", |m| m.name);
    let block = Block::bordered().title(format!(" {} ({}) — mode {mode} ", view.name, spec.kind));
    let inner = block.inner(area);
    f.render_widget(block, area);
    let [charts, side] =
        Layout::horizontal([Constraint::Percentage(62), Constraint::Percentage(38)]).areas(inner);
    // Charts of the declared channels against their envelope.
    let shown: Vec<_> = view
        .charts
        .iter()
        .take((charts.height / 4).max(1) as usize)
        .collect();
    if !shown.is_empty() {
        let cells = Layout::vertical(vec![Constraint::Ratio(1, shown.len() as u32); shown.len()])
            .split(charts);
        for ((ch, hist), cell) in shown.into_iter().zip(cells.iter()) {
            let (name, unit, _) = spec.telemetry_column(*ch);
            let t_now = snap.map_or(0.0, |s| s.t);
            let data: Vec<(f64, f64)> = hist.iter().copied().collect();
            let limit = spec
                .limit_index(name)
                .and_then(|k| snap.and_then(|s| s.devices[d].limits.get(k).copied()));
            let (mut lo, mut hi) = data
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, v)| {
                    (a.min(*v), b.max(*v))
                });
            if let Some((a, b)) = limit {
                lo = lo.min(a);
                hi = hi.max(b);
            }
            if !(lo.is_finite() && hi.is_finite()) || hi - lo < 1e-9 {
                lo = if lo.is_finite() { lo - 1.0 } else { -1.0 };
                hi = lo + 2.0;
            }
            let x0 = t_now - HISTORY_S;
            let lines: Vec<[(f64, f64); 2]> = limit
                .map(|(a, b)| vec![[(x0, a), (t_now, a)], [(x0, b), (t_now, b)]])
                .unwrap_or_default();
            let mut sets = vec![Dataset::default()
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(Color::Cyan))
                .data(&data)];
            for l in &lines {
                sets.push(
                    Dataset::default()
                        .marker(Marker::Dot)
                        .graph_type(GraphType::Line)
                        .style(Style::default().fg(Color::Red))
                        .data(l),
                );
            }
            let now = data.last().map_or("-".into(), |(_, v)| format!("{v:.2}"));
            let chart = Chart::new(sets)
                .block(Block::default().title(format!("{name} {now} {unit}")))
                .x_axis(Axis::default().bounds([x0, t_now.max(x0 + 1e-6)]))
                .y_axis(
                    Axis::default()
                        .bounds([lo, hi])
                        .labels(vec![format!("{lo:.1}"), format!("{hi:.1}")]),
                );
            f.render_widget(chart, *cell);
        }
    }
    // Current values and live parameters.
    let mut lines = Vec::new();
    if let Some(s) = snap {
        let dev = &s.devices[d];
        for i in 0..spec.telemetry_len().min(8) {
            let (name, unit, dec) = spec.telemetry_column(i);
            lines.push(Line::from(format!(
                "{name:<14}{:>10.*} {unit}",
                dec.min(3) as usize,
                dev.telemetry.get(i).copied().unwrap_or(f64::NAN)
            )));
        }
        lines.push(Line::from(Span::styled(
            "live parameters",
            Style::default().add_modifier(Modifier::UNDERLINED),
        )));
        for (p, ps) in spec.params.iter().enumerate().filter(|(_, p)| p.live) {
            let sel = app.selected == Some((d, p));
            let style = if sel {
                Style::default().fg(Color::Black).bg(Color::White)
            } else {
                Style::default()
            };
            lines.push(Line::from(Span::styled(
                format!(
                    "{}{:<14}{:>9.3} {}",
                    if sel { ">" } else { " " },
                    ps.name,
                    dev.params.get(p).copied().unwrap_or(f64::NAN),
                    ps.unit
                ),
                style,
            )));
        }
    } else {
        lines.push(Line::from("waiting for the control loop ..."));
    }
    f.render_widget(Paragraph::new(lines), side);
}

fn render_events(f: &mut Frame, app: &App, area: Rect) {
    let block = Block::bordered().title(" events ");
    let inner = block.inner(area);
    let n = inner.height as usize;
    let lines: Vec<Line> = app
        .events
        .iter()
        .skip(app.events.len().saturating_sub(n))
        .map(|l| {
            let style = if l.contains("protective stop") || l.contains("left the envelope") {
                Style::default().fg(Color::Red)
            } else {
                Style::default()
            };
            Line::from(Span::styled(l.clone(), style))
        })
        .collect();
    f.render_widget(Paragraph::new(lines).block(block), area);
}

fn footer_line(app: &App) -> Line<'static> {
    if let Some(r) = &app.replay {
        if r.at_s < r.end_s {
            return Line::from(
                "Space play/pause  +/- speed  Left/Right 5 s  n/N phase  e/E event  ? help  q quit",
            );
        }
        return Line::from(match (&app.ended, r.interrupted) {
            (Some(o), false) => format!("end of the recording: {o}. Space plays again, q quits"),
            _ => "end of the recording: interrupted, no recorded end. Space plays again, q quits"
                .to_string(),
        });
    }
    if let Some(m) = &app.message {
        return Line::from(Span::styled(
            m.clone(),
            Style::default()
                .fg(Color::Yellow)
                .add_modifier(Modifier::BOLD),
        ));
    }
    if let Some(o) = &app.ended {
        return Line::from(format!("session ended: {o} — q to quit"));
    }
    Line::from("Space/Esc stop  p pause  Tab select  +/- step  ? help  q quit")
}

fn render_help(f: &mut Frame, app: &App, area: Rect) {
    let keys = if app.replay.is_some() {
        super::replay::KEYS
    } else {
        KEYS
    };
    let w = area.width.min(64);
    let h = (keys.len() as u16 + 4).min(area.height);
    let popup = Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    };
    let mut lines: Vec<Line> = keys
        .iter()
        .map(|(k, v)| Line::from(format!("{k:<13} {v}")))
        .collect();
    lines.push(Line::from(""));
    lines.push(Line::from(if app.replay.is_some() {
        "A replay shows the recording; nothing moves."
    } else {
        "Every change is recorded with who and when."
    }));
    f.render_widget(Clear, popup);
    f.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" keys ")),
        popup,
    );
}

fn render_compact(f: &mut Frame, app: &App, area: Rect) {
    let state = app.state();
    let t = app.clock();
    let lines = vec![
        Line::from(vec![
            Span::styled("THERA ", Style::default().add_modifier(Modifier::BOLD)),
            Span::styled(state.label(), state_style(&state)),
        ]),
        Line::from(format!("t {t:.1} s")),
        Line::from(if app.replay.is_some() {
            "REPLAY  q: quit"
        } else {
            "Space: STOP"
        }),
        Line::from("(enlarge the terminal for the full monitor)"),
    ];
    f.render_widget(Paragraph::new(lines).wrap(Wrap { trim: true }), area);
}
