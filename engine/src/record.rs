//! Recording (contract 7). One directory per session:
//!
//! - `manifest.json`: protocol source and hash, parameters, devices and their
//!   envelopes, patient, seed, versions, outcome. Written before the first
//!   tick with outcome `unfinished`, rewritten atomically at the end, so a
//!   killed (`kill -9`) or crashed process leaves a manifest that says its
//!   session never finished, distinct from a stop on a signal it caught.
//! - `events.jsonl`: one JSON object per line (phases, logs, marks, parameter
//!   changes, safety events, the stop and its cause).
//! - `telemetry.csv`: `t[s]` then every channel as `device.channel[unit]`.
//!
//! The control path only sends messages; a recorder thread formats and writes
//! them. Telemetry travels in [`RowBlock`]s of at most a quarter of a second
//! of session time, taken from a pre-allocated [`RowPool`] and handed back by
//! the recorder once written, so the control loop neither allocates nor wakes
//! the recorder on every row. The recorder flushes at least every half second
//! of wall time and at once after a safety event (the loop hands over the
//! rows it holds before any such event), so a crash loses less than a second.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crossbeam::channel::{bounded, Receiver, Sender};

use crate::clock::Stopwatch;
use serde_json::{json, Value};

use crate::capacity::{MAX_ARGS, MAX_CHANNELS, MAX_DEVICES};
use crate::device::Notice;
use crate::spec::DeviceSpec;
use crate::supervisor::{Fault, StopCause};

/// Widest telemetry row.
pub const ROW_MAX: usize = MAX_DEVICES * MAX_CHANNELS;
/// Session time one [`RowBlock`] covers at most in real time, s; in virtual
/// time a block is also handed over once it covers this much session time
/// and this much wall time has passed since the last one.
pub const BLOCK_S: f64 = 0.25;
/// Session time one [`RowBlock`] covers at most in virtual time, s: a dry-run
/// passes it in milliseconds, and fewer, larger blocks mean fewer wake-ups
/// of the recorder thread.
pub const VIRTUAL_BLOCK_S: f64 = 10.0;
/// Largest row block, bytes of values (wide rows at the full control rate
/// get blocks shorter than [`VIRTUAL_BLOCK_S`]).
pub const MAX_BLOCK_BYTES: usize = 1 << 20;

/// Consecutive telemetry rows of one session, `width` values per row.
#[derive(Debug, Clone)]
pub struct RowBlock {
    width: usize,
    capacity: usize,
    t: Vec<f64>,
    values: Vec<f64>,
}

impl RowBlock {
    /// An empty block for `capacity` rows of `width` values (allocates).
    pub fn new(width: usize, capacity: usize) -> Box<RowBlock> {
        let capacity = capacity.max(1);
        Box::new(RowBlock {
            width,
            capacity,
            t: Vec::with_capacity(capacity),
            values: Vec::with_capacity(capacity * width),
        })
    }

    /// Append one row made of `parts` laid end to end (one per device),
    /// `width` values in all. Never reallocates: the caller hands the block
    /// over once [`RowBlock::is_full`].
    pub fn push<'a>(&mut self, t: f64, parts: impl IntoIterator<Item = &'a [f64]>) {
        debug_assert!(!self.is_full());
        let start = self.values.len();
        for p in parts {
            self.values.extend_from_slice(p);
        }
        debug_assert_eq!(self.values.len() - start, self.width, "row width");
        self.t.push(t);
    }

    /// Rows held.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// No rows held.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The block holds `capacity` rows.
    pub fn is_full(&self) -> bool {
        self.t.len() >= self.capacity
    }

    /// Time of the first row.
    pub fn first_t(&self) -> Option<f64> {
        self.t.first().copied()
    }

    /// The rows: time and values.
    pub fn rows(&self) -> impl Iterator<Item = (f64, &[f64])> {
        self.t
            .iter()
            .copied()
            .zip(self.values.chunks_exact(self.width.max(1)))
    }

    /// Forget the rows, keep the memory.
    pub fn clear(&mut self) {
        self.t.clear();
        self.values.clear();
    }
}

/// Row blocks allocated when a session starts and recycled by the recorder.
#[derive(Debug)]
pub struct RowPool {
    free_tx: Sender<Box<RowBlock>>,
    free_rx: Receiver<Box<RowBlock>>,
    width: usize,
    rows_per_block: usize,
}

impl RowPool {
    /// `blocks` empty blocks of `rows_per_block` rows of `width` values.
    pub fn new(width: usize, rows_per_block: usize, blocks: usize) -> RowPool {
        let (free_tx, free_rx) = bounded(blocks.max(1));
        for _ in 0..blocks.max(1) {
            let _ = free_tx.try_send(RowBlock::new(width, rows_per_block));
        }
        RowPool {
            free_tx,
            free_rx,
            width,
            rows_per_block,
        }
    }

    /// Rows per block for telemetry at `rows_per_s`, covering `block_s` of
    /// session time ([`BLOCK_S`] in real time, [`VIRTUAL_BLOCK_S`] in virtual time).
    pub fn rows_for(rows_per_s: f64, block_s: f64) -> usize {
        (rows_per_s * block_s).floor().max(1.0) as usize
    }

    /// [`RowPool::rows_for`], with rows of `width` values kept within
    /// [`MAX_BLOCK_BYTES`].
    pub fn rows_within(rows_per_s: f64, block_s: f64, width: usize) -> usize {
        let most = MAX_BLOCK_BYTES / (8 * (width + 1));
        Self::rows_for(rows_per_s, block_s).min(most.max(1))
    }

    /// Where the recorder hands written blocks back.
    pub fn recycler(&self) -> Sender<Box<RowBlock>> {
        self.free_tx.clone()
    }

    /// A free block. With `may_allocate` (virtual time) a new one is made when
    /// none is free; in real time `None` means the rows must be dropped.
    pub fn take(&self, may_allocate: bool) -> Option<Box<RowBlock>> {
        match self.free_rx.try_recv() {
            Ok(mut b) => {
                b.clear();
                Some(b)
            }
            Err(_) if may_allocate => Some(RowBlock::new(self.width, self.rows_per_block)),
            Err(_) => None,
        }
    }
}

/// Who asked for a change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// The protocol script.
    Script,
    /// The patient profile.
    Patient,
    /// The operator at the monitor.
    Operator,
    /// The engine itself (session start and end).
    Engine,
}

impl Origin {
    /// The name recorded in `by` fields.
    pub fn name(self) -> &'static str {
        match self {
            Origin::Script => "script",
            Origin::Patient => "patient",
            Origin::Operator => "operator",
            Origin::Engine => "engine",
        }
    }
}

/// One recorded event.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Session time, s.
    pub t: f64,
    /// What happened.
    pub kind: EventKind,
}

/// What happened.
#[derive(Debug, Clone, PartialEq)]
pub enum EventKind {
    /// A phase began.
    PhaseBegin {
        /// Phase name.
        name: String,
    },
    /// A phase ended; `status` is `ok` or why not.
    PhaseEnd {
        /// Phase name.
        name: String,
        /// `ok`, `error`, `stopped`.
        status: &'static str,
    },
    /// `log()` from the script.
    Log {
        /// Message.
        msg: String,
    },
    /// `mark()` from the script.
    Mark {
        /// Label.
        label: String,
    },
    /// `activity()` from the script.
    Activity {
        /// Activity name.
        name: &'static str,
    },
    /// A protocol parameter's value for this session.
    ProtocolParam {
        /// Name.
        name: String,
        /// Value used.
        value: f64,
        /// `default` or `--set`.
        source: &'static str,
    },
    /// A device parameter changed.
    Param {
        /// Device index.
        device: usize,
        /// Parameter index.
        param: usize,
        /// Previous value.
        old: f64,
        /// New value.
        new: f64,
        /// Who changed it.
        by: Origin,
    },
    /// A device mode changed.
    Mode {
        /// Device index.
        device: usize,
        /// Mode index.
        mode: usize,
        /// Who changed it.
        by: Origin,
    },
    /// An envelope limit was narrowed.
    Limit {
        /// Device index.
        device: usize,
        /// Limit index.
        limit: usize,
        /// Requested range.
        requested: (f64, f64),
        /// Range in force afterwards.
        applied: (f64, f64),
        /// Who asked.
        by: Origin,
    },
    /// A motion primitive started.
    Primitive {
        /// Device index.
        device: usize,
        /// Primitive index.
        primitive: usize,
        /// Arguments as applied.
        args: [f64; MAX_ARGS],
        /// Number of arguments.
        n: usize,
    },
    /// A motion primitive ended: how far the measured state was from its
    /// reference then (see [`crate::spec::PrimitiveSpec::tracking`]).
    MotionEnd {
        /// Device index.
        device: usize,
        /// Primitive index.
        primitive: usize,
        /// The largest |reference − measured| at the end.
        error: f64,
    },
    /// A primitive's request was clamped into the envelope before it started.
    Clamped {
        /// Device index.
        device: usize,
        /// What was clamped.
        what: String,
    },
    /// The supervisor began clamping an actuator command (SAFE-001).
    CommandClamp {
        /// Device index.
        device: usize,
        /// Actuator index.
        actuator: usize,
        /// Requested.
        requested: f64,
        /// Applied.
        applied: f64,
    },
    /// A controller notice (e.g. near a singularity).
    Notice {
        /// Device index.
        device: usize,
        /// The notice.
        notice: Notice,
    },
    /// The supervisor found a fault.
    Safety {
        /// Device index.
        device: usize,
        /// The fault.
        fault: Fault,
    },
    /// A protective stop began on a device.
    StopBegin {
        /// Device index.
        device: usize,
        /// Why.
        cause: StopCause,
    },
    /// The device reached its safe state.
    StopReached {
        /// Device index.
        device: usize,
        /// Seconds after the stop began at which the measured state came
        /// to rest (and then stayed at rest for `settle_s`).
        after_s: f64,
        /// The documented bound, s.
        bound_s: f64,
        /// The settling interval over which the rest was measured, s.
        settle_s: f64,
    },
    /// A command arrived after the stop and was ignored (SAFE-009).
    IgnoredAfterStop {
        /// Device index.
        device: usize,
        /// What was ignored.
        what: &'static str,
    },
    /// The operator paused or resumed the session.
    Pause {
        /// True when paused, false when resumed.
        paused: bool,
        /// Who asked.
        by: Origin,
    },
    /// The script called `abort(reason)`.
    Abort {
        /// Reason given.
        reason: String,
    },
    /// The script failed.
    ScriptError {
        /// Message.
        message: String,
        /// Line (1-based), 0 if unknown.
        line: usize,
        /// Column (1-based), 0 if unknown.
        column: usize,
    },
    /// The session ended.
    SessionEnd {
        /// Outcome code.
        outcome: String,
        /// Detail.
        detail: String,
    },
}

impl EventKind {
    /// Events after which the recording is flushed at once (and before which
    /// the control loop hands over the telemetry rows it holds).
    pub fn is_urgent(&self) -> bool {
        matches!(
            self,
            EventKind::Safety { .. }
                | EventKind::StopBegin { .. }
                | EventKind::StopReached { .. }
                | EventKind::SessionEnd { .. }
        )
    }

    /// The event's `type` in `events.jsonl`.
    pub fn code(&self) -> &'static str {
        match self {
            EventKind::PhaseBegin { .. } => "phase_begin",
            EventKind::PhaseEnd { .. } => "phase_end",
            EventKind::Log { .. } => "log",
            EventKind::Mark { .. } => "mark",
            EventKind::Activity { .. } => "activity",
            EventKind::ProtocolParam { .. } => "protocol_param",
            EventKind::Param { .. } => "param",
            EventKind::Mode { .. } => "mode",
            EventKind::Limit { .. } => "limit",
            EventKind::Primitive { .. } => "primitive",
            EventKind::MotionEnd { .. } => "motion_end",
            EventKind::Clamped { .. } => "clamped",
            EventKind::CommandClamp { .. } => "command_clamp",
            EventKind::Notice { .. } => "notice",
            EventKind::Safety { .. } => "safety",
            EventKind::StopBegin { .. } => "stop_begin",
            EventKind::StopReached { .. } => "stop_reached",
            EventKind::IgnoredAfterStop { .. } => "ignored_after_stop",
            EventKind::Pause { paused: true, .. } => "pause",
            EventKind::Pause { paused: false, .. } => "resume",
            EventKind::Abort { .. } => "abort",
            EventKind::ScriptError { .. } => "script_error",
            EventKind::SessionEnd { .. } => "session_end",
        }
    }
}

/// A message to the recorder thread.
#[derive(Debug)]
pub enum RecordMsg {
    /// Telemetry rows, in column order; the block goes back to its pool once written.
    Rows(Box<RowBlock>),
    /// One event.
    Event(Event),
    /// Close the files; the thread returns.
    Finish,
}

/// The session's devices, by name and spec: what the recorder, the report
/// and the monitor need to turn indexes into names, columns and text.
#[derive(Debug, Clone)]
pub struct SessionDevices {
    /// Session devices: name and spec.
    pub devices: Vec<(String, &'static DeviceSpec)>,
}

/// A number for text meant to be read: at most four decimals, without
/// trailing zeros (`0.12`, not `0.12000000000000001`; `-6.6667`, not
/// `-6.666666666666667`). The recording's JSON keeps the full value.
pub fn fmt_num(x: f64) -> String {
    let s = format!("{x:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// `x`, known to exceed `bound`, with as many decimals as it takes for
/// the text to show that it does (`2.004` beyond `2`, not `2.00`), and at
/// least two; at most nine, past which the two are the same to a reader.
pub fn fmt_beyond(x: f64, bound: f64) -> String {
    let mut decimals = 2;
    loop {
        let s = format!("{x:.decimals$}");
        let shown: f64 = s.parse().unwrap_or(x);
        if shown > bound || decimals >= 9 {
            return s;
        }
        decimals += 1;
    }
}

impl SessionDevices {
    /// Total telemetry columns after `t`.
    pub fn width(&self) -> usize {
        self.devices.iter().map(|(_, s)| s.telemetry_len()).sum()
    }

    /// The CSV header line.
    pub fn header(&self) -> String {
        let mut h = String::from("t[s]");
        for (name, spec) in &self.devices {
            for i in 0..spec.telemetry_len() {
                let (c, u, _) = spec.telemetry_column(i);
                h.push_str(&format!(",{name}.{c}[{u}]"));
            }
        }
        h
    }

    fn dev(&self, i: usize) -> (&str, &'static DeviceSpec) {
        let (n, s) = &self.devices[i];
        (n.as_str(), s)
    }

    /// Render a stop cause in words.
    pub fn cause_text(&self, cause: &StopCause) -> String {
        match cause {
            StopCause::Completed => "protocol completed".into(),
            StopCause::Fault { device, fault } => {
                format!(
                    "{}: {}",
                    self.dev(*device).0,
                    self.fault_text(*device, fault)
                )
            }
            StopCause::ScriptAbort => "abort() called by the protocol".into(),
            StopCause::ScriptError => "script error".into(),
            StopCause::ScriptLimit => "script exceeded a sandbox limit".into(),
            StopCause::SessionTimeLimit => "session reached its maximum length".into(),
            StopCause::Operator => "operator pressed stop".into(),
            StopCause::Signal(s) => match s {
                1 => "stopped by SIGHUP (the terminal closed)".to_string(),
                2 => "stopped by SIGINT (Ctrl-C)".to_string(),
                3 => "stopped by SIGQUIT".to_string(),
                15 => "stopped by SIGTERM".to_string(),
                s => format!("stopped by signal {s}"),
            },
            StopCause::MonitorLost => "the monitor stopped responding".into(),
            StopCause::ScriptLost => "the script thread stopped responding".into(),
            StopCause::RecorderLost => "the recording could not be written".into(),
        }
    }

    /// Render a fault in words.
    pub fn fault_text(&self, device: usize, fault: &Fault) -> String {
        let (_, spec) = self.dev(device);
        match fault {
            Fault::OutOfEnvelope {
                limit,
                value,
                min,
                max,
                ..
            } => {
                let l = &spec.limits[*limit];
                let unit = spec
                    .channel_index(l.channel)
                    .map(|c| spec.telemetry_column(c).1)
                    .unwrap_or("");
                format!(
                    "{} = {value:.3} {unit} left the envelope {min} .. {max} {unit}",
                    l.channel
                )
            }
            Fault::NonFiniteSensor { sensor } => {
                format!("sensor #{sensor} read a non-finite value")
            }
            Fault::NonFiniteTelemetry { channel } => format!(
                "channel {} is not finite",
                spec.telemetry_column(*channel).0
            ),
            Fault::NonFiniteCommand { actuator } => format!(
                "the controller commanded a non-finite {}",
                spec.actuators[*actuator].name
            ),
            Fault::StaleSensor { ticks } => format!("no new sensor sample for {ticks} ticks"),
            Fault::Plant { code, what } => format!("plant fault {code}: {what}"),
            Fault::StopBoundExceeded { bound_s } => {
                format!("safe state not measured within {bound_s} s; commands held to their safe-state limits")
            }
        }
    }

    /// An event as one line of text, for the monitor's event log and the
    /// report's safety section.
    pub fn event_text(&self, e: &Event) -> String {
        let dev = |d: &usize| self.dev(*d).0;
        match &e.kind {
            EventKind::PhaseBegin { name } => format!("phase {name} begins"),
            EventKind::PhaseEnd { name, status } => format!("phase {name} ends ({status})"),
            EventKind::Log { msg } => msg.clone(),
            EventKind::Mark { label } => format!("mark: {label}"),
            EventKind::Activity { name } => format!("patient activity: {name}"),
            EventKind::ProtocolParam {
                name,
                value,
                source,
            } => format!(
                "protocol parameter {name} = {} ({source})",
                fmt_num(*value)
            ),
            EventKind::Param {
                device,
                param,
                old,
                new,
                by,
            } => {
                let p = &self.dev(*device).1.params[*param];
                format!(
                    "{}.{} {} -> {} {} (by {})",
                    dev(device),
                    p.name,
                    fmt_num(*old),
                    fmt_num(*new),
                    p.unit,
                    by.name()
                )
            }
            EventKind::Mode { device, mode, by } => format!(
                "{}: mode {} (by {})",
                dev(device),
                self.dev(*device).1.modes[*mode].name,
                by.name()
            ),
            EventKind::Limit {
                device,
                limit,
                applied,
                by,
                ..
            } => {
                let l = &self.dev(*device).1.limits[*limit];
                format!(
                    "{}: {} limited to {} .. {} (by {})",
                    dev(device),
                    l.channel,
                    applied.0,
                    applied.1,
                    by.name()
                )
            }
            EventKind::Primitive {
                device,
                primitive,
                args,
                n,
            } => format!(
                "{}.{}({})",
                dev(device),
                self.dev(*device).1.primitives[*primitive].name,
                args[..*n]
                    .iter()
                    .map(|a| fmt_num(*a))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            EventKind::MotionEnd {
                device,
                primitive,
                error,
            } => {
                let p = &self.dev(*device).1.primitives[*primitive];
                let unit = self.dev(*device).1.channel_index(p.tracking.first().map_or("", |t| t.1))
                    .map_or("", |i| self.dev(*device).1.telemetry_column(i).1);
                if *error > p.tolerance {
                    format!(
                        "{}.{} ended {} {unit} from its reference, beyond its tolerance of {} {unit}",
                        dev(device),
                        p.name,
                        fmt_beyond(*error, p.tolerance),
                        fmt_num(p.tolerance)
                    )
                } else {
                    format!("{}.{} ended on target ({error:.2} {unit})", dev(device), p.name)
                }
            }
            EventKind::Clamped { device, what } => format!("{}: {what}", dev(device)),
            EventKind::CommandClamp {
                device,
                actuator,
                requested,
                applied,
            } => format!(
                "{}: {} command clamped from {requested:.2} to {applied:.2}",
                dev(device),
                self.dev(*device).1.actuators[*actuator].name
            ),
            EventKind::Notice { device, notice } => {
                format!("{}: {} ({:.3})", dev(device), notice.what, notice.value)
            }
            EventKind::Safety { device, fault } => {
                format!("{}: {}", dev(device), self.fault_text(*device, fault))
            }
            EventKind::StopBegin { device, cause } => format!(
                "{}: protective stop begins ({})",
                dev(device),
                self.cause_text(cause)
            ),
            EventKind::StopReached {
                device,
                after_s,
                bound_s,
                settle_s,
            } => format!(
                "{}: safe state reached after {after_s:.3} s (bound {bound_s} s; measured at rest for {settle_s} s)",
                dev(device)
            ),
            EventKind::IgnoredAfterStop { device, what } => {
                format!("{}: {what} ignored after the protective stop", dev(device))
            }
            EventKind::Pause { paused, by } => format!(
                "session {} (by {})",
                if *paused { "paused" } else { "resumed" },
                by.name()
            ),
            EventKind::Abort { reason } => format!("abort: {reason}"),
            EventKind::ScriptError {
                message,
                line,
                column,
            } => format!("script error at {line}:{column}: {message}"),
            EventKind::SessionEnd { outcome, detail } => {
                format!("session end: {outcome} — {detail}")
            }
        }
    }

    /// An event as a JSON object.
    pub fn event_json(&self, e: &Event) -> Value {
        let t = round6(e.t);
        let ty = e.kind.code();
        match &e.kind {
            EventKind::PhaseBegin { name } => json!({"t": t, "type": ty, "phase": name}),
            EventKind::PhaseEnd { name, status } => {
                json!({"t": t, "type": ty, "phase": name, "status": status})
            }
            EventKind::Log { msg } => json!({"t": t, "type": ty, "message": msg}),
            EventKind::Mark { label } => json!({"t": t, "type": ty, "label": label}),
            EventKind::Activity { name } => json!({"t": t, "type": ty, "activity": name}),
            EventKind::ProtocolParam {
                name,
                value,
                source,
            } => {
                json!({"t": t, "type": ty, "name": name, "value": value, "source": source})
            }
            EventKind::Param {
                device,
                param,
                old,
                new,
                by,
            } => {
                let (d, s) = self.dev(*device);
                let p = &s.params[*param];
                json!({"t": t, "type": ty, "device": d, "param": p.name, "unit": p.unit,
                       "old": old, "new": new, "by": by.name()})
            }
            EventKind::Mode { device, mode, by } => {
                let (d, s) = self.dev(*device);
                json!({"t": t, "type": ty, "device": d, "mode": s.modes[*mode].name, "by": by.name()})
            }
            EventKind::Limit {
                device,
                limit,
                requested,
                applied,
                by,
            } => {
                let (d, s) = self.dev(*device);
                json!({"t": t, "type": ty, "device": d, "channel": s.limits[*limit].channel,
                       "requested": [requested.0, requested.1], "applied": [applied.0, applied.1],
                       "by": by.name()})
            }
            EventKind::Primitive {
                device,
                primitive,
                args,
                n,
            } => {
                let (d, s) = self.dev(*device);
                json!({"t": t, "type": ty, "device": d, "primitive": s.primitives[*primitive].name,
                       "args": &args[..*n]})
            }
            EventKind::MotionEnd {
                device,
                primitive,
                error,
            } => {
                let (d, s) = self.dev(*device);
                let p = &s.primitives[*primitive];
                json!({"t": t, "type": ty, "device": d, "primitive": p.name,
                       "tracking_error": round6(*error), "tolerance": p.tolerance,
                       "on_target": *error <= p.tolerance})
            }
            EventKind::Clamped { device, what } => {
                json!({"t": t, "type": ty, "device": self.dev(*device).0, "what": what})
            }
            EventKind::CommandClamp {
                device,
                actuator,
                requested,
                applied,
            } => {
                let (d, s) = self.dev(*device);
                json!({"t": t, "type": ty, "device": d, "actuator": s.actuators[*actuator].name,
                       "requested": round6(*requested), "applied": round6(*applied)})
            }
            EventKind::Notice { device, notice } => {
                json!({"t": t, "type": ty, "device": self.dev(*device).0, "code": notice.code,
                       "message": notice.what, "value": round6(notice.value)})
            }
            EventKind::Safety { device, fault } => {
                json!({"t": t, "type": ty, "device": self.dev(*device).0, "fault": fault.code(),
                       "message": self.fault_text(*device, fault)})
            }
            EventKind::StopBegin { device, cause } => {
                json!({"t": t, "type": ty, "device": self.dev(*device).0, "cause": cause.code(),
                       "message": self.cause_text(cause)})
            }
            EventKind::StopReached {
                device,
                after_s,
                bound_s,
                settle_s,
            } => json!({"t": t, "type": ty, "device": self.dev(*device).0,
                        "after_s": round6(*after_s), "bound_s": bound_s, "settle_s": settle_s}),
            EventKind::IgnoredAfterStop { device, what } => {
                json!({"t": t, "type": ty, "device": self.dev(*device).0, "what": what})
            }
            EventKind::Pause { by, .. } => json!({"t": t, "type": ty, "by": by.name()}),
            EventKind::Abort { reason } => json!({"t": t, "type": ty, "reason": reason}),
            EventKind::ScriptError {
                message,
                line,
                column,
            } => {
                json!({"t": t, "type": ty, "message": message, "line": line, "column": column})
            }
            EventKind::SessionEnd { outcome, detail } => {
                json!({"t": t, "type": ty, "outcome": outcome, "detail": detail})
            }
        }
    }
}

/// Round to microsecond-level precision for the event log (stable text).
fn round6(x: f64) -> f64 {
    if x.is_finite() {
        (x * 1e6).round() / 1e6
    } else {
        x
    }
}

/// "00" to "99": two digits at a time.
const DIGIT_PAIRS: &[u8; 200] = b"\
0001020304050607080910111213141516171819\
2021222324252627282930313233343536373839\
4041424344454647484950515253545556575859\
6061626364656667686970717273747576777879\
8081828384858687888990919293949596979899";

/// Append `v` with `decimals` fixed decimals (at most 6), rounded half away
/// from zero like [`f64::round`], quickly and deterministically: the digits
/// are written by hand, two at a time, because this runs for every
/// telemetry value. A value too large for that (or not finite) is written
/// as Rust formats it.
pub fn push_fixed(out: &mut Vec<u8>, v: f64, decimals: u8) {
    const P: [f64; 7] = [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6];
    let d = decimals.min(6) as usize;
    let scaled = v * P[d];
    let a = scaled.abs();
    if a.is_nan() || a >= 9.0e15 {
        use std::io::Write as _;
        let _ = write!(out, "{v}");
        return;
    }
    // Below 2^53 the integer part and the remainder are exact, so this is
    // `scaled.round()` without the library call.
    let whole = a as u64;
    let n = whole + u64::from(a - whole as f64 >= 0.5);
    if scaled < 0.0 && n != 0 {
        out.push(b'-');
    }
    // Digits from the right, at least d + 1 of them.
    let mut buf = [b'0'; 24];
    let mut at = buf.len();
    let mut rest = n;
    while rest >= 100 {
        let pair = (rest % 100) as usize * 2;
        rest /= 100;
        at -= 2;
        buf[at..at + 2].copy_from_slice(&DIGIT_PAIRS[pair..pair + 2]);
    }
    if rest >= 10 {
        let pair = rest as usize * 2;
        at -= 2;
        buf[at..at + 2].copy_from_slice(&DIGIT_PAIRS[pair..pair + 2]);
    } else {
        at -= 1;
        buf[at] = b'0' + rest as u8;
    }
    // Leading zeros up to d + 1 digits (the buffer is zero-filled).
    at = at.min(buf.len() - (d + 1));
    let (int, frac) = buf[at..].split_at(buf.len() - at - d);
    out.extend_from_slice(int);
    if d > 0 {
        out.push(b'.');
        out.extend_from_slice(frac);
    }
}

/// What the recorder wrote.
#[derive(Debug, Clone, Default)]
pub struct RecorderStats {
    /// Telemetry rows written.
    pub rows: u64,
    /// Events written.
    pub events: u64,
    /// Every event, in order, for the report.
    pub event_log: Vec<Event>,
}

/// Create a new, never-existing session directory under `root`.
pub fn create_session_dir(root: &Path, stem: &str, stamp: &str) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(root)?;
    let base = format!("{stamp}-{stem}");
    for n in 1..10_000 {
        let name = if n == 1 {
            base.clone()
        } else {
            format!("{base}-{n}")
        };
        let dir = root.join(name);
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    Err(std::io::Error::other("no free session directory name"))
}

/// Write the manifest of a session's start (outcome "unfinished") as
/// pretty JSON to `dir/manifest.json`, atomically (a temporary file renamed
/// over it), without waiting for the disk: [`run_recorder`] syncs it as its
/// first step. The final manifest is written in two steps instead
/// ([`write_manifest_draft`] while the recorder syncs its files,
/// [`commit_manifest`] once they are on disk).
pub fn write_manifest(dir: &Path, value: &impl serde::Serialize) -> std::io::Result<()> {
    write_draft(dir, value, false)?;
    std::fs::rename(dir.join(MANIFEST_DRAFT), dir.join("manifest.json"))
}

/// The temporary name a manifest is written under before it replaces `manifest.json`.
const MANIFEST_DRAFT: &str = "manifest.json.tmp";

/// Write `value` to `dir/manifest.json.tmp` and force it to disk. The
/// manifest in force is untouched until [`commit_manifest`]: a crash in
/// between leaves the recording as it was (unfinished).
pub fn write_manifest_draft(dir: &Path, value: &impl serde::Serialize) -> std::io::Result<()> {
    write_draft(dir, value, true)
}

/// Put the draft written by [`write_manifest_draft`] in force: renamed over
/// `manifest.json`, and the directory forced to disk (the rename itself, and
/// the entries of the recording's other files).
pub fn commit_manifest(dir: &Path) -> std::io::Result<()> {
    std::fs::rename(dir.join(MANIFEST_DRAFT), dir.join("manifest.json"))?;
    sync_dir(dir)
}

fn write_draft(dir: &Path, value: &impl serde::Serialize, sync: bool) -> std::io::Result<()> {
    let mut f = File::create(dir.join(MANIFEST_DRAFT))?;
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    f.write_all(text.as_bytes())?;
    f.write_all(b"\n")?;
    if sync {
        f.sync_all()?;
    }
    Ok(())
}

fn sync_dir(dir: &Path) -> std::io::Result<()> {
    File::open(dir)?.sync_all()
}

/// Longest wall time between two flushes, s.
pub const FLUSH_EVERY_S: f64 = 0.5;
/// Telemetry written between two syncs to disk, bytes (about half a minute
/// of a knee session at 100 Hz; a dry-run writes it in milliseconds).
pub const SYNC_EVERY_BYTES: usize = 256 * 1024;

/// The recorder: runs on its own thread until `Finish` or the channel closes,
/// then forces its files to disk. Written row blocks go back through
/// `recycle` when given; every written event is copied to `tap` when given
/// (a full tap drops the copy).
pub fn run_recorder(
    dir: &Path,
    layout: SessionDevices,
    rx: Receiver<RecordMsg>,
    recycle: Option<Sender<Box<RowBlock>>>,
    tap: Option<Sender<Event>>,
) -> std::io::Result<RecorderStats> {
    let mut stats = RecorderStats::default();
    record(dir, layout, rx, recycle, tap, &mut stats)?.sync()?;
    Ok(stats)
}

/// The recording's data files, written and flushed to the end of the
/// session but not yet forced to disk.
#[derive(Debug)]
pub struct WrittenFiles {
    telemetry: File,
    events: File,
    syncer: TelemetrySyncer,
}

impl WrittenFiles {
    /// Force both files to disk; the two run side by side (the telemetry
    /// after any sync still under way).
    pub fn sync(self) -> std::io::Result<()> {
        let WrittenFiles {
            telemetry,
            events,
            syncer,
        } = self;
        std::thread::scope(|scope| {
            let ev = scope.spawn(move || events.sync_all());
            let tel = syncer.finish().and_then(|()| telemetry.sync_all());
            let ev = ev
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("the events sync panicked")));
            tel.and(ev)
        })
    }
}

/// Syncs of the telemetry file to disk during the session, on a thread of
/// their own: a sync takes about a millisecond, and the recorder must not
/// wait for one — least of all at the end of a session, when the last rows
/// are still to be written. One request waits while a sync is under way;
/// more are merged into it.
#[derive(Debug)]
struct TelemetrySyncer {
    requests: Option<Sender<()>>,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl TelemetrySyncer {
    fn start(file: &File) -> std::io::Result<TelemetrySyncer> {
        let file = file.try_clone()?;
        let (tx, rx) = crossbeam::channel::bounded::<()>(1);
        let thread = std::thread::Builder::new()
            .name("thera-sync".into())
            .spawn(move || {
                while rx.recv().is_ok() {
                    file.sync_data()?;
                }
                Ok(())
            })?;
        Ok(TelemetrySyncer {
            requests: Some(tx),
            thread: Some(thread),
        })
    }

    /// Ask for a sync of everything written so far (merged into one already
    /// waiting).
    fn request(&self) {
        if let Some(tx) = &self.requests {
            let _ = tx.try_send(());
        }
    }

    /// Wait for the syncs asked for; the first error of any of them.
    fn finish(mut self) -> std::io::Result<()> {
        self.requests = None;
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(std::io::Error::other("the telemetry sync thread panicked")),
            None => Ok(()),
        }
    }
}

impl Drop for TelemetrySyncer {
    /// A recorder that fails still lets its sync thread end.
    fn drop(&mut self) {
        self.requests = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The recorder's work up to the end of the session, as [`run_recorder`],
/// without the final sync to disk: returns the files. `stats` counts what
/// was written, also when a write fails (the error ends the recorder, and
/// the account says what the recording holds).
pub fn record(
    dir: &Path,
    layout: SessionDevices,
    rx: Receiver<RecordMsg>,
    recycle: Option<Sender<Box<RowBlock>>>,
    tap: Option<Sender<Event>>,
    stats: &mut RecorderStats,
) -> std::io::Result<WrittenFiles> {
    // The manifest written at the start (outcome "unfinished") reaches the
    // disk from here, off the session's critical path.
    if let Ok(m) = File::open(dir.join("manifest.json")) {
        m.sync_all()?;
    }
    let mut tel = BufWriter::with_capacity(1 << 16, File::create(dir.join("telemetry.csv"))?);
    let syncer = TelemetrySyncer::start(tel.get_ref())?;
    let mut ev = BufWriter::new(File::create(dir.join("events.jsonl"))?);
    writeln!(tel, "{}", layout.header())?;
    tel.flush()?;
    let decimals: Vec<u8> = layout
        .devices
        .iter()
        .flat_map(|(_, s)| (0..s.telemetry_len()).map(|i| s.telemetry_column(i).2))
        .collect();
    let mut since_flush = Stopwatch::start();
    let mut line: Vec<u8> = Vec::with_capacity(1 << 14);
    let mut dirty = false;
    // Telemetry bytes written since the last sync to disk.
    let mut unsynced = 0usize;
    loop {
        let msg = match rx.recv_timeout(std::time::Duration::from_secs_f64(FLUSH_EVERY_S / 2.0)) {
            Ok(m) => Some(m),
            Err(crossbeam::channel::RecvTimeoutError::Timeout) => None,
            Err(crossbeam::channel::RecvTimeoutError::Disconnected) => break,
        };
        let mut urgent = false;
        match msg {
            None => {}
            Some(RecordMsg::Rows(block)) => {
                line.clear();
                for (t, values) in block.rows() {
                    push_fixed(&mut line, t, 3);
                    for (v, d) in values.iter().zip(&decimals) {
                        line.push(b',');
                        push_fixed(&mut line, *v, *d);
                    }
                    line.push(b'\n');
                }
                tel.write_all(&line)?;
                unsynced += line.len();
                stats.rows += block.len() as u64;
                dirty = true;
                if let Some(r) = &recycle {
                    // A full pool (or a finished loop) simply drops the block.
                    let _ = r.try_send(block);
                }
            }
            Some(RecordMsg::Event(e)) => {
                let v = layout.event_json(&e);
                serde_json::to_writer(&mut ev, &v).map_err(std::io::Error::other)?;
                ev.write_all(b"\n")?;
                stats.events += 1;
                dirty = true;
                urgent = e.kind.is_urgent();
                if let Some(tap) = &tap {
                    let _ = tap.try_send(e.clone());
                }
                stats.event_log.push(e);
            }
            Some(RecordMsg::Finish) => break,
        }
        if dirty && (urgent || since_flush.elapsed_s() >= FLUSH_EVERY_S) {
            tel.flush()?;
            ev.flush()?;
            dirty = false;
            since_flush = Stopwatch::start();
        }
        if unsynced >= SYNC_EVERY_BYTES {
            // Onto the disk as the session goes, not all at its end: less to
            // lose to a power failure, and less to wait for when it finishes.
            tel.flush()?;
            syncer.request();
            unsynced = 0;
        }
    }
    let telemetry = tel.into_inner().map_err(|e| e.into_error())?;
    let events = ev.into_inner().map_err(|e| e.into_error())?;
    Ok(WrittenFiles {
        telemetry,
        events,
        syncer,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_blocks_cover_their_time_within_a_byte_bound() {
        // The knee at 100 Hz: 10 s of rows.
        assert_eq!(RowPool::rows_within(100.0, VIRTUAL_BLOCK_S, 13), 1000);
        // Four wide devices at 1 kHz: the byte bound, about 1 s.
        let rows = RowPool::rows_within(1000.0, VIRTUAL_BLOCK_S, 128);
        assert_eq!(rows, MAX_BLOCK_BYTES / (8 * 129));
        assert!(rows * 8 * 129 <= MAX_BLOCK_BYTES);
        // Real time: a quarter of a second.
        assert_eq!(RowPool::rows_within(100.0, BLOCK_S, 13), 25);
    }

    #[test]
    fn a_value_beyond_its_bound_is_shown_beyond_it() {
        assert_eq!(fmt_beyond(2.004, 2.0), "2.004");
        assert_eq!(fmt_beyond(2.5, 2.0), "2.50");
        assert_eq!(fmt_beyond(2.000_03, 2.0), "2.00003");
        assert_eq!(fmt_beyond(-1.5, -2.0), "-1.50");
    }

    #[test]
    fn numbers_in_text_are_shown_to_four_decimals_at_most() {
        assert_eq!(fmt_num(0.12000000000000001), "0.12");
        assert_eq!(fmt_num(-6.666666666666667), "-6.6667");
        assert_eq!(fmt_num(0.888888888888889), "0.8889");
        assert_eq!(fmt_num(30.0), "30");
        assert_eq!(fmt_num(-0.00001), "0");
        assert_eq!(fmt_num(2.5), "2.5");
    }

    #[test]
    fn fixed_formatting() {
        let mut s = Vec::new();
        for (v, d, want) in [
            (1.23456, 3, "1.235"),
            (-0.0004, 3, "0.000"),
            (-2.5, 1, "-2.5"),
            (12.0, 0, "12"),
            (0.05, 2, "0.05"),
            (-7.125, 4, "-7.1250"),
            (2.5, 0, "3"),
            (-2.5, 0, "-3"),
            (0.0, 0, "0"),
            (99.995, 2, "100.00"),
            (123456789.0, 6, "123456789.000000"),
            (f64::NAN, 2, "NaN"),
            (f64::NEG_INFINITY, 2, "-inf"),
        ] {
            s.clear();
            push_fixed(&mut s, v, d);
            assert_eq!(String::from_utf8_lossy(&s), want, "{v} with {d} decimals");
        }
    }

    /// The same digits as rounding with `f64::round` and formatting the integer.
    #[test]
    fn fixed_formatting_matches_round_then_format() {
        fn reference(v: f64, d: usize) -> String {
            let n = (v * 10f64.powi(d as i32)).round();
            let digits = format!("{:0w$}", n.abs() as u64, w = d + 1);
            let (int, frac) = digits.split_at(digits.len() - d);
            let sign = if n < 0.0 { "-" } else { "" };
            if d == 0 {
                format!("{sign}{int}")
            } else {
                format!("{sign}{int}.{frac}")
            }
        }
        let mut rng = crate::rng::Rng::new(7);
        let mut s = Vec::new();
        for k in 0..200_000 {
            let d = k % 7;
            let mag = 10f64.powi((k % 13) as i32 - 4);
            let mut v = rng.gauss() * mag;
            if k % 5 == 0 {
                // Exact halves of the last decimal.
                v = ((v * 10f64.powi(d as i32)).trunc() + 0.5) / 10f64.powi(d as i32);
            }
            s.clear();
            push_fixed(&mut s, v, d as u8);
            assert_eq!(
                String::from_utf8_lossy(&s),
                reference(v, d),
                "{v:e} with {d} decimals"
            );
        }
    }
}
