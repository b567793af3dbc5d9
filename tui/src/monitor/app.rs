//! The monitor's model: what the runtime has reported (snapshots, events,
//! the end of the session) and what the operator has selected, plus the
//! mapping of keys to actions. No terminal here, so all of it is tested
//! directly.
//!
//! The model holds the session as shown ([`Shown`]), not the control loop's
//! own snapshot, and takes events as their recorded lines: a live session
//! and a replayed recording ([`super::replay`]) feed the same model, and the
//! same views draw it.

use std::collections::VecDeque;
use thera_engine::math;

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use serde_json::Value;
use thera_engine::control::Snapshot;
use thera_engine::event::Event;
use thera_engine::latency::Live;
use thera_engine::record::read::str_of;
use thera_engine::spec::DeviceSpec;
use thera_engine::spec::SessionDevices;
use thera_engine::supervisor::StopCause;

/// Seconds of history kept per charted channel.
pub const HISTORY_S: f64 = 20.0;
/// Event log lines kept.
pub const EVENT_LINES: usize = 200;

/// A phase as the pre-flight dry-run found it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedPhase {
    /// Name.
    pub name: String,
    /// Start, s (script time).
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
}

/// One device at one moment, as the monitor shows it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ShownDevice {
    /// Telemetry (controller channels, then actuators).
    pub telemetry: Vec<f64>,
    /// Parameter values.
    pub params: Vec<f64>,
    /// Mode index.
    pub mode: usize,
    /// The envelope in force: each limit's (min, max).
    pub limits: Vec<(f64, f64)>,
    /// The plant is simulated (not hardware).
    pub simulated: bool,
}

/// The session at one moment, as the monitor shows it: from the control
/// loop's snapshot during a session, from the recording in a replay.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Shown {
    /// Session time, s.
    pub t: f64,
    /// Script time, s (session time less the time spent paused).
    pub script_t: f64,
    /// The operator has paused the session.
    pub paused: bool,
    /// The session's stop cause, once stopping: its code (`operator`,
    /// `safety`, ...).
    pub stop: Option<String>,
    /// Every device has reached its safe state.
    pub all_safe: bool,
    /// The control loop's wake-up lateness so far (real time only).
    pub lateness: Option<Live>,
    /// Devices, in session order.
    pub devices: Vec<ShownDevice>,
}

impl Shown {
    /// A snapshot of the control loop as shown.
    pub fn of(s: &Snapshot, layout: &SessionDevices) -> Shown {
        let devices = layout
            .devices
            .iter()
            .zip(&s.devices[..s.n])
            .map(|((_, spec), d)| ShownDevice {
                telemetry: d.telemetry[..spec.telemetry_len()].to_vec(),
                params: d.params[..spec.params.len()].to_vec(),
                mode: d.mode,
                limits: (0..d.envelope.n_limits())
                    .map(|k| d.envelope.limit(k))
                    .collect(),
                simulated: d.simulated,
            })
            .collect();
        Shown {
            t: s.t,
            script_t: s.script_t,
            paused: s.paused,
            stop: s.stop.map(|c| c.code().to_string()),
            all_safe: s.all_safe,
            lateness: s.lateness,
            devices,
        }
    }
}

/// What the header says about the session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum State {
    /// Running.
    Running,
    /// Paused by the operator.
    Paused,
    /// The protective stop is under way: its cause's code.
    Stopping(String),
    /// Every device has reached its safe state (or the session has ended).
    Stopped(String),
}

impl State {
    /// Header text.
    pub fn label(&self) -> String {
        match self {
            State::Running => "RUNNING".into(),
            State::Paused => "PAUSED".into(),
            State::Stopping(c) => format!("STOPPING ({c})"),
            State::Stopped(c) => format!("STOPPED ({c})"),
        }
    }
}

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// The protective stop, at once.
    Stop,
    /// Pause or resume.
    TogglePause,
    /// Select the next live parameter.
    NextParam,
    /// Select the previous live parameter.
    PrevParam,
    /// Step the selected parameter up.
    StepUp,
    /// Step the selected parameter down.
    StepDown,
    /// Show or hide the help.
    ToggleHelp,
    /// Leave the monitor (only once stopped).
    Quit,
}

/// Map a key to an action. Space, Esc and Ctrl-C stop; there is no
/// confirmation on purpose.
pub fn action_for(key: &KeyEvent) -> Option<Action> {
    if key.kind == KeyEventKind::Release {
        return None;
    }
    match key.code {
        KeyCode::Char(' ') | KeyCode::Esc => Some(Action::Stop),
        KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => Some(Action::Stop),
        KeyCode::Char('p') => Some(Action::TogglePause),
        KeyCode::Tab | KeyCode::Down => Some(Action::NextParam),
        KeyCode::BackTab | KeyCode::Up => Some(Action::PrevParam),
        KeyCode::Char('+') | KeyCode::Char('=') | KeyCode::Right => Some(Action::StepUp),
        KeyCode::Char('-') | KeyCode::Left => Some(Action::StepDown),
        KeyCode::Char('?') => Some(Action::ToggleHelp),
        KeyCode::Char('q') => Some(Action::Quit),
        _ => None,
    }
}

/// What the monitor must do after handling an action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Effect {
    /// Nothing beyond redrawing.
    None,
    /// Request the protective stop.
    Stop,
    /// Pause (true) or resume (false).
    Pause(bool),
    /// Set device `device`'s parameter `param` to `value`.
    SetParam {
        /// Device index.
        device: usize,
        /// Parameter index.
        param: usize,
        /// New value (within the parameter's range).
        value: f64,
    },
    /// Leave the monitor.
    Quit,
}

/// One device as the monitor shows it.
#[derive(Debug, Clone)]
pub struct DeviceView {
    /// Session name.
    pub name: String,
    /// Its description.
    pub spec: &'static DeviceSpec,
    /// Charted channels: telemetry index and history (t, value).
    pub charts: Vec<(usize, VecDeque<(f64, f64)>)>,
}

/// The monitor's model.
#[derive(Debug, Clone)]
pub struct App {
    /// Protocol file name.
    pub protocol: String,
    /// Patient name.
    pub patient: String,
    /// Every device is simulated (as the control loop reports its plants).
    pub simulated: bool,
    /// Phases from the pre-flight dry-run.
    pub phases: Vec<PlannedPhase>,
    /// Expected total, s (pre-flight), if known.
    pub expected_s: Option<f64>,
    /// Devices.
    pub devices: Vec<DeviceView>,
    /// Names to render events.
    pub layout: SessionDevices,
    /// The session as last shown.
    pub snap: Option<Shown>,
    /// Event log lines, newest last.
    pub events: VecDeque<String>,
    /// The phase running now.
    pub phase: Option<String>,
    /// Selected live parameter: (device, parameter).
    pub selected: Option<(usize, usize)>,
    /// Help shown.
    pub help: bool,
    /// A message for the operator (e.g. "stop first").
    pub message: Option<String>,
    /// The session has ended: its outcome line.
    pub ended: Option<String>,
    /// A replay's place and pace, when the model shows a recording.
    pub replay: Option<ReplayBar>,
}

/// Where a replay is and how it plays, for the header and the footer.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBar {
    /// The recording's directory name.
    pub source: String,
    /// When the session started (UTC, as recorded).
    pub started: String,
    /// Playing (not paused).
    pub playing: bool,
    /// Speed, × real time.
    pub speed: f64,
    /// The replay's place, s of session time.
    pub at_s: f64,
    /// The recording's end, s.
    pub end_s: f64,
    /// The recording has no recorded end (a killed session).
    pub interrupted: bool,
}

impl App {
    /// A model for a session on `layout`'s devices.
    pub fn new(
        protocol: String,
        patient: String,
        simulated: bool,
        layout: SessionDevices,
        phases: Vec<PlannedPhase>,
        expected_s: Option<f64>,
    ) -> App {
        let devices = layout
            .devices
            .iter()
            .map(|(name, spec)| DeviceView {
                name: name.clone(),
                spec,
                charts: spec
                    .monitor
                    .iter()
                    .filter_map(|c| spec.channel_index(c))
                    .map(|i| (i, VecDeque::new()))
                    .collect(),
            })
            .collect();
        let mut app = App {
            protocol,
            patient,
            simulated,
            phases,
            expected_s,
            devices,
            layout,
            snap: None,
            events: VecDeque::new(),
            phase: None,
            selected: None,
            help: false,
            message: None,
            ended: None,
            replay: None,
        };
        app.selected = app.live_params().first().copied();
        app
    }

    /// Every live-adjustable parameter: (device, parameter).
    pub fn live_params(&self) -> Vec<(usize, usize)> {
        self.devices
            .iter()
            .enumerate()
            .flat_map(|(d, v)| {
                v.spec
                    .params
                    .iter()
                    .enumerate()
                    .filter(|(_, p)| p.live)
                    .map(move |(i, _)| (d, i))
            })
            .collect()
    }

    /// The session state for the header.
    pub fn state(&self) -> State {
        match &self.snap {
            None => State::Running,
            Some(s) => match &s.stop {
                Some(c) if s.all_safe || self.ended.is_some() => State::Stopped(c.clone()),
                Some(c) => State::Stopping(c.clone()),
                None if self.ended.is_some() => State::Stopped(StopCause::Completed.code().into()),
                None if s.paused => State::Paused,
                None => State::Running,
            },
        }
    }

    /// Whether the operator may leave: the session is stopped or over.
    pub fn may_quit(&self) -> bool {
        self.ended.is_some() || matches!(self.state(), State::Stopped(_))
    }

    /// Take a new snapshot of the control loop.
    pub fn on_snapshot(&mut self, s: Snapshot) {
        let shown = Shown::of(&s, &self.layout);
        self.on_shown(shown);
    }

    /// Take the session as it is now: update the charts' histories.
    pub fn on_shown(&mut self, s: Shown) {
        for (view, dev) in self.devices.iter_mut().zip(&s.devices) {
            for (ch, hist) in &mut view.charts {
                hist.push_back((s.t, dev.telemetry.get(*ch).copied().unwrap_or(f64::NAN)));
                while hist.front().is_some_and(|(t, _)| *t < s.t - HISTORY_S) {
                    hist.pop_front();
                }
            }
        }
        self.simulated = s.devices.iter().all(|d| d.simulated);
        self.snap = Some(s);
    }

    /// Take an event of the session: as recorded, so that a live event
    /// and one read back from a recording take the same path.
    pub fn on_event(&mut self, e: &Event) {
        let line = self.layout.event_json(e);
        self.on_recorded(&line);
    }

    /// Take an event as recorded (a line of `events.jsonl`): the log line
    /// and the current phase.
    pub fn on_recorded(&mut self, e: &Value) {
        match e["type"].as_str() {
            Some("phase_begin") => self.phase = Some(str_of(&e["phase"])),
            Some("phase_end") => self.phase = None,
            _ => {}
        }
        self.events.push_back(format!(
            "{:>8.2}  {}",
            e["t"].as_f64().unwrap_or(f64::NAN),
            thera_engine::report::terminal_safe(&self.layout.recorded_text(e))
        ));
        while self.events.len() > EVENT_LINES {
            self.events.pop_front();
        }
    }

    /// The session is over.
    pub fn on_end(&mut self, outcome: String) {
        self.ended = Some(outcome);
    }

    /// Step size of a parameter: a fiftieth of its range, rounded to one
    /// significant digit.
    pub fn step(min: f64, max: f64) -> f64 {
        let raw = (max - min) / 50.0;
        if raw <= 0.0 || !raw.is_finite() {
            return 0.0;
        }
        let mag = math::powf(10f64, math::log10(raw).floor());
        (raw / mag).round().max(1.0) * mag
    }

    /// Handle an action; returns what the monitor must do.
    pub fn handle(&mut self, a: Action) -> Effect {
        self.message = None;
        match a {
            Action::Stop => {
                if self.state() == State::Running || self.state() == State::Paused {
                    Effect::Stop
                } else {
                    Effect::None
                }
            }
            Action::TogglePause => match self.state() {
                State::Running => Effect::Pause(true),
                State::Paused => Effect::Pause(false),
                _ => Effect::None,
            },
            Action::NextParam | Action::PrevParam => {
                let all = self.live_params();
                if all.is_empty() {
                    return Effect::None;
                }
                let i = self
                    .selected
                    .and_then(|s| all.iter().position(|x| *x == s))
                    .unwrap_or(0);
                let n = all.len();
                let j = if a == Action::NextParam {
                    (i + 1) % n
                } else {
                    (i + n - 1) % n
                };
                self.selected = Some(all[j]);
                Effect::None
            }
            Action::StepUp | Action::StepDown => {
                let (Some((d, p)), Some(s)) = (self.selected, &self.snap) else {
                    return Effect::None;
                };
                if !matches!(self.state(), State::Running | State::Paused) {
                    self.message = Some("the session is stopped: parameters are fixed".into());
                    return Effect::None;
                }
                let spec = &self.devices[d].spec.params[p];
                let Some(cur) = s.devices.get(d).and_then(|v| v.params.get(p).copied()) else {
                    return Effect::None;
                };
                let step = Self::step(spec.min, spec.max);
                let want = if a == Action::StepUp {
                    cur + step
                } else {
                    cur - step
                };
                let value = want.clamp(spec.min, spec.max);
                if value == cur {
                    self.message = Some(format!(
                        "{} stays within {} .. {} {}",
                        spec.name, spec.min, spec.max, spec.unit
                    ));
                    return Effect::None;
                }
                Effect::SetParam {
                    device: d,
                    param: p,
                    value,
                }
            }
            Action::ToggleHelp => {
                self.help = !self.help;
                Effect::None
            }
            Action::Quit => {
                if self.may_quit() {
                    Effect::Quit
                } else {
                    self.message =
                        Some("the session is running: stop it first (Space), then q".into());
                    Effect::None
                }
            }
        }
    }

    /// The session clock, for the header: the time the event log is
    /// written in (pauses included), so the two always agree.
    pub fn clock(&self) -> f64 {
        self.snap.as_ref().map_or(0.0, |s| s.t)
    }

    /// Progress through the planned phases, 0..1.
    pub fn progress(&self) -> f64 {
        match (&self.snap, self.expected_s) {
            (Some(s), Some(e)) if e > 0.0 => (s.script_t / e).clamp(0.0, 1.0),
            _ => 0.0,
        }
    }
}
