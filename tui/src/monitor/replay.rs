//! `thera replay SESSION_DIR`: a recording played back in the monitor's
//! own views — the same header, phase timeline, charts against the
//! envelope in force, live values and event log as during the session —
//! with play and pause, speeds from ×0.5 to ×32, and seeking by time, by
//! phase and by event.
//!
//! A [`Tape`] is the recording made ready to play: its devices, its
//! telemetry rows, its events in order, and the state each device started
//! in (parameters and envelope, from the manifest). A [`Player`] feeds the
//! monitor's model ([`App`]) from the tape up to its place, in recorded
//! order: each event as recorded, each row as the session shown then — the
//! parameters, mode and envelope the events before it had set, the pause
//! and the stop. Seeking forward feeds on; seeking back starts the model
//! afresh and feeds it up to the new place, so that what is shown at a
//! place never depends on the way there. Only the last
//! [`HISTORY_S`] of rows before a place are shown
//! (the charts hold no more); every event before it is.

use std::path::Path;

use anyhow::{bail, Context, Result};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use serde_json::Value;
use thera_engine::record::read::{str_of, Recorded};
use thera_engine::spec::{DeviceSpec, SessionDevices};

use super::app::{App, PlannedPhase, ReplayBar, Shown, ShownDevice, HISTORY_S};

/// The speeds a replay plays at, × real time.
pub const SPEEDS: [f64; 7] = [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0];

/// A step back or forward, s of session time.
pub const STEP_S: f64 = 5.0;

/// Keys of a replay, as the footer and the help show them.
pub const KEYS: &[(&str, &str)] = &[
    ("Space/p", "play / pause"),
    ("+/- Up/Down", "faster / slower (x0.5 to x32)"),
    ("Right/Left", "5 s forward / back"),
    ("n/N", "next / previous phase"),
    ("e/E", "next / previous event"),
    ("Home/End", "start / end of the recording"),
    ("?", "help"),
    ("q/Esc", "quit"),
];

/// What a key asks of a replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Play or pause.
    TogglePlay,
    /// The next speed up.
    Faster,
    /// The next speed down.
    Slower,
    /// [`STEP_S`] forward.
    Forward,
    /// [`STEP_S`] back.
    Back,
    /// To the next phase's start.
    NextPhase,
    /// To the start of the phase under way, or the one before.
    PrevPhase,
    /// To the next event.
    NextEvent,
    /// To the event before.
    PrevEvent,
    /// To the start.
    Start,
    /// To the end.
    End,
    /// Show or hide the help.
    ToggleHelp,
    /// Leave.
    Quit,
}

/// Map a key to a replay's action.
pub fn action_for(key: &KeyEvent) -> Option<Action> {
    if key.kind == KeyEventKind::Release {
        return None;
    }
    match key.code {
        KeyCode::Char(' ') | KeyCode::Char('p') => Some(Action::TogglePlay),
        KeyCode::Char('+') | KeyCode::Char('=') | KeyCode::Up => Some(Action::Faster),
        KeyCode::Char('-') | KeyCode::Down => Some(Action::Slower),
        KeyCode::Right => Some(Action::Forward),
        KeyCode::Left => Some(Action::Back),
        KeyCode::Char('n') | KeyCode::PageDown => Some(Action::NextPhase),
        KeyCode::Char('N') | KeyCode::PageUp => Some(Action::PrevPhase),
        KeyCode::Char('e') => Some(Action::NextEvent),
        KeyCode::Char('E') => Some(Action::PrevEvent),
        KeyCode::Home => Some(Action::Start),
        KeyCode::End => Some(Action::End),
        KeyCode::Char('?') => Some(Action::ToggleHelp),
        KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => Some(Action::Quit),
        KeyCode::Char('q') | KeyCode::Esc => Some(Action::Quit),
        _ => None,
    }
}

/// A recording made ready to play.
#[derive(Debug, Clone)]
pub struct Tape {
    /// The session's devices.
    layout: SessionDevices,
    /// Protocol file name.
    protocol: String,
    /// Patient name.
    patient: String,
    /// The recording's directory name.
    source: String,
    /// When the session started (UTC, as recorded).
    started: String,
    /// Each device's telemetry channels as cells of a row (None: not recorded).
    columns: Vec<Vec<Option<usize>>>,
    /// Each row's time, s.
    times: Vec<f64>,
    /// Rows' cells, `width` to a row (the time's among them, first).
    cells: Vec<f64>,
    /// Cells to a row.
    width: usize,
    /// Events, in recorded order.
    events: Vec<Value>,
    /// Each device as it started: parameters, mode 0, envelope in force.
    start: Vec<ShownDevice>,
    /// The phases in script time.
    phases: Vec<PlannedPhase>,
    /// The recording's end, s.
    end_s: f64,
    /// No recorded end (a killed session).
    interrupted: bool,
}

/// `v` as a number, `NaN` when it is not one.
fn number(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

impl Tape {
    /// Read the recording in `dir`; `spec_of` gives a device kind's
    /// description, None for a kind this build does not know.
    pub fn load(dir: &Path, spec_of: &dyn Fn(&str) -> Option<&'static DeviceSpec>) -> Result<Tape> {
        let rec = Recorded::read(dir).map_err(|e| anyhow::anyhow!("{e}"))?;
        let m = &rec.manifest;
        let mut layout = SessionDevices {
            devices: Vec::new(),
        };
        let mut start = Vec::new();
        let Some(devices) = m["devices"].as_array() else {
            bail!(
                "{}: manifest.json names no devices (its key `devices` holds the session's devices)",
                dir.display()
            );
        };
        for d in devices {
            let name = str_of(&d["name"]);
            let kind = str_of(&d["kind"]);
            let Some(spec) = spec_of(&kind) else {
                bail!(
                    "{}: device {name} is of kind `{kind}`, which this build of thera does not know (it knows knee, balance, ankle, moonwalker)",
                    dir.display()
                );
            };
            let by_name = |key: &str, field: &str, wanted: &str| {
                d[key]
                    .as_array()
                    .and_then(|a| a.iter().find(|x| x[field] == wanted))
                    .cloned()
            };
            let params = spec
                .params
                .iter()
                .map(|p| {
                    by_name("parameters_at_start", "name", p.name)
                        .and_then(|v| v["value"].as_f64())
                        .unwrap_or(p.default)
                })
                .collect();
            let limits = spec
                .limits
                .iter()
                .map(|l| {
                    by_name("envelope_at_start", "channel", l.channel)
                        .map(|v| (number(&v["in_force"][0]), number(&v["in_force"][1])))
                        .unwrap_or((l.hw_min, l.hw_max))
                })
                .collect();
            start.push(ShownDevice {
                telemetry: Vec::new(),
                params,
                mode: 0,
                limits,
                simulated: d["simulated"].as_bool().unwrap_or(false),
            });
            layout.devices.push((name, spec));
        }
        let columns = layout
            .devices
            .iter()
            .map(|(name, spec)| {
                (0..spec.telemetry_len())
                    .map(|i| {
                        let want = format!("{name}.{}", spec.telemetry_column(i).0);
                        rec.columns.iter().position(|(c, _)| *c == want)
                    })
                    .collect()
            })
            .collect();
        let width = rec.columns.len().max(1);
        let mut times = Vec::new();
        let mut cells = Vec::new();
        rec.for_each_row(|t, row| {
            times.push(t);
            cells.extend((0..width).map(|i| {
                row.get(i)
                    .and_then(|c| c.parse::<f64>().ok())
                    .unwrap_or(f64::NAN)
            }));
        });
        let end_s = rec.end_s();
        let phases = script_phases(&rec, end_s);
        let protocol = Path::new(&str_of(&m["protocol"]["path"]))
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_else(|| str_of(&m["protocol"]["name"]));
        Ok(Tape {
            protocol,
            patient: str_of(&m["patient"]["name"]),
            source: dir
                .file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default(),
            started: str_of(&m["started_utc"]),
            interrupted: rec.interrupted(),
            layout,
            columns,
            times,
            cells,
            width,
            events: rec.events,
            start,
            phases,
            end_s,
        })
    }

    /// A fresh model of the recorded session, at its start.
    fn app(&self) -> App {
        App::new(
            self.protocol.clone(),
            self.patient.clone(),
            self.start.iter().all(|d| d.simulated),
            self.layout.clone(),
            self.phases.clone(),
            self.phases
                .iter()
                .map(|p| p.start_s + p.duration_s)
                .reduce(f64::max),
        )
    }

    /// The time of event `i`.
    fn event_t(&self, i: usize) -> f64 {
        self.events[i]["t"].as_f64().unwrap_or(0.0)
    }
}

/// The recording's phases, with times in script time (session time less
/// the time paused), as the live monitor's plan has them.
fn script_phases(rec: &Recorded, end_s: f64) -> Vec<PlannedPhase> {
    let pauses = pauses(&rec.events, end_s);
    let script = |t: f64| t - paused_before(&pauses, t);
    rec.phases(end_s)
        .into_iter()
        .map(|(a, b, name, _)| PlannedPhase {
            name,
            start_s: script(a),
            duration_s: script(b) - script(a),
        })
        .collect()
}

/// The pauses of a recording: (from, to), s.
fn pauses(events: &[Value], end_s: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut since = None;
    for e in events {
        let t = e["t"].as_f64().unwrap_or(0.0);
        match e["type"].as_str() {
            Some("pause") => since = since.or(Some(t)),
            Some("resume") => {
                if let Some(a) = since.take() {
                    out.push((a, t));
                }
            }
            _ => {}
        }
    }
    if let Some(a) = since {
        out.push((a, end_s));
    }
    out
}

/// Seconds paused before `t`.
fn paused_before(pauses: &[(f64, f64)], t: f64) -> f64 {
    pauses.iter().map(|(a, b)| (b.min(t) - a).max(0.0)).sum()
}

/// A recording playing in the monitor's model.
#[derive(Debug, Clone)]
pub struct Player {
    tape: Tape,
    /// The model the views draw.
    pub app: App,
    /// The place, s of session time.
    at_s: f64,
    /// Playing (not paused).
    playing: bool,
    /// Index into [`SPEEDS`].
    speed: usize,
    /// What the tape has fed the model so far.
    fed: Fed,
}

/// How far a tape has been fed to the model, and the state its events set.
#[derive(Debug, Clone)]
struct Fed {
    /// The next row and event to feed.
    next_row: usize,
    next_event: usize,
    /// The devices as the events fed so far have set them.
    devices: Vec<ShownDevice>,
    /// Paused since (session time), and seconds paused before then.
    paused_since: Option<f64>,
    paused_total: f64,
    /// The session's stop cause, once one began.
    stop: Option<String>,
    /// Each device has reached its safe state.
    reached: Vec<bool>,
}

impl Fed {
    /// Nothing fed yet: the devices as the session started them.
    fn start(tape: &Tape) -> Fed {
        Fed {
            next_row: 0,
            next_event: 0,
            devices: tape.start.clone(),
            paused_since: None,
            paused_total: 0.0,
            stop: None,
            reached: vec![false; tape.start.len()],
        }
    }
}

impl Player {
    /// A player at the tape's start, playing at `speed` (one of [`SPEEDS`];
    /// the nearest is taken).
    pub fn new(tape: Tape, speed: f64) -> Player {
        let speed = SPEEDS
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - speed).abs().total_cmp(&(b.1 - speed).abs()))
            .map_or(1, |(i, _)| i);
        let mut p = Player {
            app: tape.app(),
            fed: Fed::start(&tape),
            tape,
            at_s: 0.0,
            playing: true,
            speed,
        };
        p.feed_to(0.0);
        p
    }

    /// The place, s of session time.
    #[cfg(test)]
    fn at_s(&self) -> f64 {
        self.at_s
    }

    /// Playing (not paused).
    #[cfg(test)]
    fn playing(&self) -> bool {
        self.playing
    }

    /// The speed, × real time.
    pub fn speed(&self) -> f64 {
        SPEEDS[self.speed]
    }

    /// Play on for `wall_s` seconds of wall time (nothing when paused);
    /// playing stops at the end.
    pub fn advance(&mut self, wall_s: f64) {
        if !self.playing {
            return;
        }
        let to = self.at_s + wall_s * self.speed();
        if to >= self.tape.end_s {
            self.playing = false;
        }
        self.seek(to);
    }

    /// Go to `t` s of session time (within the recording).
    pub fn seek(&mut self, t: f64) {
        let t = t.clamp(0.0, self.tape.end_s);
        if t < self.at_s {
            self.app = self.tape.app();
            self.fed = Fed::start(&self.tape);
        }
        self.feed_to(t);
    }

    /// Carry out a key's action; true when the replay is to end.
    pub fn handle(&mut self, a: Action) -> bool {
        let at = self.at_s;
        match a {
            Action::TogglePlay => {
                if !self.playing && at >= self.tape.end_s {
                    self.seek(0.0);
                }
                self.playing = !self.playing;
            }
            Action::Faster => self.speed = (self.speed + 1).min(SPEEDS.len() - 1),
            Action::Slower => self.speed = self.speed.saturating_sub(1),
            Action::Forward => self.seek(at + STEP_S),
            Action::Back => self.seek(at - STEP_S),
            Action::NextPhase => self.seek_mark(true, true),
            Action::PrevPhase => self.seek_mark(true, false),
            Action::NextEvent => self.seek_mark(false, true),
            Action::PrevEvent => self.seek_mark(false, false),
            Action::Start => self.seek(0.0),
            Action::End => self.seek(self.tape.end_s),
            Action::ToggleHelp => self.app.help = !self.app.help,
            Action::Quit => return true,
        }
        self.show_bar();
        false
    }

    /// Go to the next recorded event after the place (`forward`), or the
    /// last one before it; only phases' starts when `phases`. Nothing there:
    /// the place stays.
    fn seek_mark(&mut self, phases: bool, forward: bool) {
        // A place a seek leaves is not the place a seek back finds again.
        const EPS: f64 = 1e-6;
        let at = self.at_s;
        let mut times = self
            .tape
            .events
            .iter()
            .filter(|e| !phases || e["type"] == "phase_begin")
            .filter_map(|e| e["t"].as_f64());
        let to = if forward {
            times.find(|t| *t > at + EPS)
        } else {
            times.rfind(|t| *t < at - EPS)
        };
        if let Some(t) = to {
            self.seek(t);
        }
    }

    /// Feed the model every event and row up to `t`, in recorded order
    /// (an event before a row of the same time).
    fn feed_to(&mut self, t: f64) {
        loop {
            let te = (self.fed.next_event < self.tape.events.len())
                .then(|| self.tape.event_t(self.fed.next_event))
                .filter(|te| *te <= t);
            let tr = self
                .tape
                .times
                .get(self.fed.next_row)
                .copied()
                .filter(|tr| *tr <= t);
            match (te, tr) {
                (Some(te), Some(tr)) if te <= tr => self.feed_event(),
                (Some(_), None) => self.feed_event(),
                (_, Some(tr)) => {
                    let last = self
                        .tape
                        .times
                        .get(self.fed.next_row + 1)
                        .is_none_or(|next| *next > t);
                    if tr >= t - HISTORY_S || last {
                        self.feed_row(self.fed.next_row);
                    }
                    self.fed.next_row += 1;
                }
                (None, None) => break,
            }
        }
        self.at_s = t;
        self.show_bar();
    }

    /// Feed the next event: the devices' state, then the model.
    fn feed_event(&mut self) {
        let e = &self.tape.events[self.fed.next_event];
        self.fed.next_event += 1;
        let t = e["t"].as_f64().unwrap_or(0.0);
        let device = self
            .tape
            .layout
            .devices
            .iter()
            .position(|(n, _)| *n == str_of(&e["device"]));
        let spec = device.map(|d| self.tape.layout.devices[d].1);
        match (e["type"].as_str().unwrap_or(""), device, spec) {
            ("param", Some(d), Some(spec)) => {
                if let Some(i) = spec.params.iter().position(|p| e["param"] == p.name) {
                    self.fed.devices[d].params[i] = number(&e["new"]);
                }
            }
            ("mode", Some(d), Some(spec)) => {
                if let Some(i) = spec.modes.iter().position(|m| e["mode"] == m.name) {
                    self.fed.devices[d].mode = i;
                }
            }
            ("limit", Some(d), Some(spec)) => {
                if let Some(i) = spec.limits.iter().position(|l| e["channel"] == l.channel) {
                    self.fed.devices[d].limits[i] =
                        (number(&e["applied"][0]), number(&e["applied"][1]));
                }
            }
            ("pause", _, _) => self.fed.paused_since = self.fed.paused_since.or(Some(t)),
            ("resume", _, _) => {
                if let Some(a) = self.fed.paused_since.take() {
                    self.fed.paused_total += t - a;
                }
            }
            ("stop_begin", _, _) if self.fed.stop.is_none() => {
                self.fed.stop = Some(str_of(&e["cause"]));
            }
            ("stop_reached", Some(d), _) => self.fed.reached[d] = true,
            ("session_end", _, _) => self.app.on_end(format!(
                "{} — {}",
                str_of(&e["outcome"]),
                str_of(&e["detail"])
            )),
            _ => {}
        }
        self.app.on_recorded(e);
    }

    /// Show row `i` as the session showed it.
    fn feed_row(&mut self, i: usize) {
        let t = self.tape.times[i];
        let row = &self.tape.cells[i * self.tape.width..(i + 1) * self.tape.width];
        let devices = self
            .fed
            .devices
            .iter()
            .zip(&self.tape.columns)
            .map(|(d, columns)| ShownDevice {
                telemetry: columns
                    .iter()
                    .map(|c| c.map_or(f64::NAN, |c| row[c]))
                    .collect(),
                ..d.clone()
            })
            .collect();
        let paused_now = self.fed.paused_since.map_or(0.0, |a| (t - a).max(0.0));
        self.app.on_shown(Shown {
            t,
            script_t: t - self.fed.paused_total - paused_now,
            paused: self.fed.paused_since.is_some(),
            stop: self.fed.stop.clone(),
            all_safe: !self.fed.reached.is_empty() && self.fed.reached.iter().all(|r| *r),
            lateness: None,
            devices,
        });
    }

    /// Tell the model where the replay is.
    fn show_bar(&mut self) {
        self.app.replay = Some(ReplayBar {
            source: self.tape.source.clone(),
            started: self.tape.started.clone(),
            playing: self.playing,
            speed: self.speed(),
            at_s: self.at_s,
            end_s: self.tape.end_s,
            interrupted: self.tape.interrupted,
        });
    }
}

/// Load the recording in `dir` for a replay.
pub fn open(
    dir: &Path,
    spec_of: &dyn Fn(&str) -> Option<&'static DeviceSpec>,
    speed: f64,
) -> Result<Player> {
    let tape =
        Tape::load(dir, spec_of).with_context(|| format!("cannot replay {}", dir.display()))?;
    Ok(Player::new(tape, speed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::monitor::view;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;
    use serde_json::json;
    use thera_devices::knee;
    use thera_engine::event::{Event, EventKind, LimitRequest, Origin, ParamChange};
    use thera_engine::supervisor::StopCause;

    fn spec_of(kind: &str) -> Option<&'static DeviceSpec> {
        (kind == "knee").then_some(&knee::SPEC)
    }

    /// A knee session recorded as a session records it: a phase `warm`
    /// (0–4 s, a mark at 2 s, the operator's stiffness step at 3 s), a
    /// phase `hold` from 4 s, paused from 5 s to 7 s, the operator's stop
    /// at 8 s reached at 8.2 s; the angle is 10 deg a second throughout.
    /// `ended`: the session's end is recorded (else it was killed at 8.3 s).
    fn recording(name: &str, ended: bool) -> std::path::PathBuf {
        let dir = thera_tests::scratch(name);
        let s = &knee::SPEC;
        let layout = SessionDevices {
            devices: vec![("knee".into(), s)],
        };
        let param = s.params.iter().position(|p| p.name == "stiffness").unwrap();
        let limit = s.limits.iter().position(|l| l.channel == "angle").unwrap();
        let ev = |t: f64, kind: EventKind| Event { t, kind };
        let mut events = vec![
            ev(
                0.0,
                EventKind::Limit {
                    request: LimitRequest {
                        device: 0,
                        limit,
                        requested: (-2.0, 100.0),
                        by: Origin::Script,
                    },
                    applied: (-2.0, 100.0),
                },
            ),
            ev(
                0.0,
                EventKind::PhaseBegin {
                    name: "warm".into(),
                },
            ),
            ev(
                2.0,
                EventKind::Mark {
                    label: "two".into(),
                },
            ),
            ev(
                3.0,
                EventKind::Param {
                    change: ParamChange {
                        device: 0,
                        param,
                        value: 0.8,
                        by: Origin::Operator,
                    },
                    old: 0.5,
                },
            ),
            ev(
                4.0,
                EventKind::PhaseEnd {
                    name: "warm".into(),
                    status: "ok",
                },
            ),
            ev(
                4.0,
                EventKind::PhaseBegin {
                    name: "hold".into(),
                },
            ),
            ev(
                5.0,
                EventKind::Pause {
                    paused: true,
                    by: Origin::Operator,
                },
            ),
            ev(
                7.0,
                EventKind::Pause {
                    paused: false,
                    by: Origin::Operator,
                },
            ),
            ev(
                8.0,
                EventKind::StopBegin {
                    device: 0,
                    cause: StopCause::Operator,
                },
            ),
            ev(
                8.2,
                EventKind::StopReached {
                    device: 0,
                    after_s: 0.2,
                    bound_s: 0.3,
                    settle_s: 0.2,
                },
            ),
        ];
        if ended {
            events.push(ev(
                8.2,
                EventKind::PhaseEnd {
                    name: "hold".into(),
                    status: "stopped",
                },
            ));
            events.push(ev(
                8.3,
                EventKind::SessionEnd {
                    outcome: "operator_stop".into(),
                    detail: "operator pressed stop".into(),
                },
            ));
        }
        let lines: Vec<String> = events
            .iter()
            .map(|e| layout.event_json(e).to_string())
            .collect();
        std::fs::write(dir.join("events.jsonl"), lines.join("\n") + "\n").unwrap();
        let angle = s.channel_index("angle").unwrap();
        let mut csv = layout.header() + "\n";
        for i in 0..=830 {
            let t = f64::from(i) / 100.0;
            let row: Vec<String> = (0..s.telemetry_len())
                .map(|c| {
                    if c == angle {
                        format!("{:.3}", 10.0 * t)
                    } else {
                        "0".into()
                    }
                })
                .collect();
            csv += &format!("{t:.3},{}\n", row.join(","));
        }
        std::fs::write(dir.join("telemetry.csv"), csv).unwrap();
        let manifest = json!({
            "protocol": {"path": "/p/knee_test.rhai", "name": "knee_test"},
            "patient": {"name": "test knee"},
            "started_utc": "2026-12-17T10:00:00Z",
            "devices": [{
                "name": "knee", "kind": "knee", "simulated": true,
                "envelope_at_start": [{"channel": "angle", "hardware": [-5.0, 120.0], "in_force": [-2.0, 120.0]}],
                "parameters_at_start": [{"name": "stiffness", "unit": "Nm/deg", "value": 0.5}],
            }],
            "outcome": if ended { json!({"code": "operator_stop"}) } else { json!({"code": "unfinished"}) },
            "stats": if ended { json!({"session_s": 8.3}) } else { json!(null) },
        });
        std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();
        dir
    }

    fn player(name: &str, ended: bool) -> Player {
        open(&recording(name, ended), &spec_of, 1.0).unwrap()
    }

    fn screen(p: &Player) -> String {
        let mut t = Terminal::new(TestBackend::new(100, 32)).unwrap();
        t.draw(|f| view::render(f, &p.app)).unwrap();
        crate::monitor::tests::text(&t)
    }

    #[test]
    fn seeking_by_phase_and_by_event_shows_the_recording_as_it_was_there() {
        let mut p = player("replay-seek", true);
        let s = screen(&p);
        assert!(s.contains("REPLAY"), "{s}");
        assert!(s.contains("knee_test.rhai | test knee"), "{s}");
        assert!(s.contains("warm > hold"), "the recorded phases:\n{s}");
        // The next phase: hold, at 4 s.
        p.handle(Action::NextPhase);
        assert_eq!(p.at_s(), 4.0);
        let s = screen(&p);
        assert!(s.contains("angle 40.00 deg"), "{s}");
        assert!(s.contains("phase hold begins"), "{s}");
        assert!(s.contains("mark: two"), "{s}");
        assert!(!s.contains("session paused"), "not yet:\n{s}");
        assert!(
            s.contains("stiffness         0.800"),
            "the operator's step:\n{s}"
        );
        assert!(s.contains("RUNNING"), "{s}");
        // Back to the start of the phase before: all of it undone.
        p.handle(Action::PrevPhase);
        assert_eq!(p.at_s(), 0.0);
        let s = screen(&p);
        assert!(!s.contains("mark: two"), "{s}");
        assert!(s.contains("stiffness         0.500"), "{s}");
        // Event by event: the mark, the step, the phase's end.
        p.handle(Action::NextEvent);
        assert_eq!(p.at_s(), 2.0);
        assert!(screen(&p).contains("mark: two"));
        p.handle(Action::NextEvent);
        assert_eq!(p.at_s(), 3.0);
        p.handle(Action::PrevEvent);
        assert_eq!(p.at_s(), 2.0);
        // The envelope narrowed by the script is the one shown (the
        // chart's upper bound), not the patient's.
        let s = screen(&p);
        assert!(s.contains("100.0"), "{s}");
        assert!(!s.contains("120.0"), "{s}");
    }

    #[test]
    fn speed_steps_from_half_to_32_times_and_plays_at_it() {
        let mut p = player("replay-speed", true);
        assert!(p.playing());
        assert_eq!(p.speed(), 1.0);
        p.advance(1.0);
        assert!((p.at_s() - 1.0).abs() < 1e-9);
        p.handle(Action::Faster);
        assert_eq!(p.speed(), 2.0);
        p.advance(0.5);
        assert!((p.at_s() - 2.0).abs() < 1e-9);
        for _ in 0..10 {
            p.handle(Action::Faster);
        }
        assert_eq!(p.speed(), 32.0);
        assert!(screen(&p).contains("x32"));
        for _ in 0..10 {
            p.handle(Action::Slower);
        }
        assert_eq!(p.speed(), 0.5);
        assert!(screen(&p).contains("x0.5"));
        p.advance(2.0);
        assert!((p.at_s() - 3.0).abs() < 1e-9);
        // Paused, it stays.
        p.handle(Action::TogglePlay);
        assert!(screen(&p).contains("paused"));
        p.advance(10.0);
        assert!((p.at_s() - 3.0).abs() < 1e-9);
        // Steps of 5 s, within the recording.
        p.handle(Action::Forward);
        assert!((p.at_s() - 8.0).abs() < 1e-9);
        p.handle(Action::Forward);
        assert_eq!(p.at_s(), 8.3);
        p.handle(Action::Back);
        assert!((p.at_s() - 3.3).abs() < 1e-9);
        // The nearest speed is taken from the command line.
        assert_eq!(Player::new(p.tape.clone(), 3.0).speed(), 2.0);
    }

    #[test]
    fn the_recorded_pause_holds_the_plan_and_the_stop_shows_as_it_came() {
        let mut p = player("replay-pause", true);
        p.seek(6.0);
        assert!(screen(&p).contains("PAUSED"), "{}", screen(&p));
        p.seek(7.5);
        let shown = p.app.snap.clone().unwrap();
        assert!((shown.t - 7.5).abs() < 1e-9);
        assert!((shown.script_t - 5.5).abs() < 1e-9, "{}", shown.script_t);
        // The plan is in script time: hold from 4 s, 2.2 s long.
        let hold = &p.app.phases[1];
        assert_eq!(hold.name, "hold");
        assert!((hold.start_s - 4.0).abs() < 1e-9 && (hold.duration_s - 2.2).abs() < 1e-9);
        p.seek(8.1);
        assert!(screen(&p).contains("STOPPING (operator)"));
        p.seek(8.25);
        assert!(screen(&p).contains("STOPPED (operator)"));
    }

    #[test]
    fn playing_to_the_end_stops_there_with_the_outcome_and_plays_again() {
        let mut p = player("replay-end", true);
        p.advance(100.0);
        assert!(!p.playing());
        assert_eq!(p.at_s(), 8.3);
        let s = screen(&p);
        assert!(
            s.contains("end of the recording: operator_stop — operator pressed stop"),
            "{s}"
        );
        assert!(s.contains("session end: operator_stop"), "{s}");
        p.handle(Action::TogglePlay);
        assert!(p.playing());
        assert_eq!(p.at_s(), 0.0);
        assert!(!screen(&p).contains("session end"));
    }

    /// What a place shows does not depend on the way there: played
    /// forward frame by frame, or reached by a seek back from the end.
    #[test]
    fn a_place_reached_by_seeking_back_shows_what_playing_forward_showed() {
        let mut forward = player("replay-forward", true);
        for _ in 0..150 {
            forward.advance(0.04);
        }
        let mut back = player("replay-back", true);
        back.handle(Action::End);
        back.seek(forward.at_s());
        // The replay bar differs only by the source's name.
        let strip = |s: String| s.lines().skip(2).collect::<Vec<_>>().join("\n");
        assert_eq!(strip(screen(&forward)), strip(screen(&back)));
        assert_eq!(forward.app.snap, back.app.snap);
        // All of the model, not only what the screen has room for: every
        // event line, the charts' histories, the phase, the end.
        assert_eq!(forward.app.events, back.app.events);
        assert!(back.app.events.iter().all(|l| !l.contains("stop")));
        let charts = |p: &Player| p.app.devices[0].charts.clone();
        assert_eq!(charts(&forward), charts(&back));
        assert_eq!(forward.app.phase, back.app.phase);
        assert_eq!(back.app.ended, None);
    }

    #[test]
    fn a_killed_session_replays_as_far_as_it_was_recorded() {
        let mut p = player("replay-killed", false);
        p.handle(Action::End);
        let s = screen(&p);
        assert!(s.contains("interrupted, no recorded end"), "{s}");
        assert!(s.contains("safe state reached"), "{s}");
    }

    #[test]
    fn a_recording_of_an_unknown_device_kind_is_refused_with_what_is_known() {
        let dir = recording("replay-unknown", true);
        let e = open(&dir, &|_| None, 1.0).unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains("device knee is of kind `knee`"), "{msg}");
        assert!(msg.contains("knee, balance, ankle, moonwalker"), "{msg}");
        let e = open(&thera_tests::scratch("replay-none"), &spec_of, 1.0).unwrap_err();
        assert!(
            format!("{e:#}").contains("not a session recording"),
            "{e:#}"
        );
    }

    #[test]
    fn keys_map_to_replay_actions() {
        let k = |c| KeyEvent::new(c, KeyModifiers::NONE);
        assert_eq!(action_for(&k(KeyCode::Char(' '))), Some(Action::TogglePlay));
        assert_eq!(action_for(&k(KeyCode::Char('+'))), Some(Action::Faster));
        assert_eq!(action_for(&k(KeyCode::Char('-'))), Some(Action::Slower));
        assert_eq!(action_for(&k(KeyCode::Char('n'))), Some(Action::NextPhase));
        assert_eq!(action_for(&k(KeyCode::Char('N'))), Some(Action::PrevPhase));
        assert_eq!(action_for(&k(KeyCode::Char('e'))), Some(Action::NextEvent));
        assert_eq!(action_for(&k(KeyCode::Char('E'))), Some(Action::PrevEvent));
        assert_eq!(action_for(&k(KeyCode::End)), Some(Action::End));
        assert_eq!(action_for(&k(KeyCode::Esc)), Some(Action::Quit));
        assert_eq!(
            action_for(&KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL)),
            Some(Action::Quit)
        );
        assert_eq!(action_for(&k(KeyCode::Char('x'))), None);
    }
}
