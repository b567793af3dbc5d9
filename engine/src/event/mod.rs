//! The event model: what a session records happening — phases, logs,
//! parameter and mode changes, narrowed limits, motion primitives, safety
//! faults, stops — as plain values with device, parameter and limit
//! indexes. The control loop emits them; the recorder writes them; the
//! report and the monitor read them. The requests the script and the
//! operator send the loop ([`crate::control::Command`]) share their
//! payloads ([`ParamChange`], [`ModeChange`], [`LimitRequest`],
//! [`PrimitiveStart`]) with the events that record them.
//!
//! `describe` turns an event into words and into the fields `events.jsonl`
//! records, from one description of each.

use crate::capacity::MAX_ARGS;
use crate::device::Notice;
use crate::supervisor::{Fault, StopCause};

mod describe;

pub use describe::{fmt_beyond, fmt_num, Description};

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

/// A device parameter set to a value (already range-checked): a request
/// to the control loop, and once applied, part of its event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamChange {
    /// Device index.
    pub device: usize,
    /// Parameter index.
    pub param: usize,
    /// The new value.
    pub value: f64,
    /// Who asked.
    pub by: Origin,
}

/// A device switched to a mode (already validated): the request and its event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModeChange {
    /// Device index.
    pub device: usize,
    /// Mode index.
    pub mode: usize,
    /// Who asked.
    pub by: Origin,
}

/// An envelope limit to narrow to a range: a request to the control loop,
/// and once applied, part of its event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitRequest {
    /// Device index.
    pub device: usize,
    /// Limit index.
    pub limit: usize,
    /// Requested range, (min, max).
    pub requested: (f64, f64),
    /// Who asked.
    pub by: Origin,
}

/// A motion primitive to start (arguments validated and clamped): the
/// request and its event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrimitiveStart {
    /// Device index.
    pub device: usize,
    /// Primitive index.
    pub primitive: usize,
    /// Arguments as applied.
    pub args: [f64; MAX_ARGS],
    /// Number of arguments.
    pub n: usize,
}

impl PrimitiveStart {
    /// The arguments given.
    pub fn args(&self) -> &[f64] {
        &self.args[..self.n]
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
    /// A device parameter changed: what was asked, and the value before.
    Param {
        /// The change as requested.
        change: ParamChange,
        /// Previous value.
        old: f64,
    },
    /// A device mode changed.
    Mode(ModeChange),
    /// An envelope limit was narrowed: what was asked, and the range in force afterwards.
    Limit {
        /// The request.
        request: LimitRequest,
        /// Range in force afterwards.
        applied: (f64, f64),
    },
    /// A motion primitive started.
    Primitive(PrimitiveStart),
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
    /// The device's park began: after its stop reached its safe state, it
    /// is lowered to its rest, its plant having nothing to hold it once let
    /// go.
    ParkBegin {
        /// Device index.
        device: usize,
        /// What gravity would do to its load, let go (the plant's words).
        why: &'static str,
    },
    /// The device's park ended: at rest as measured, or not within its
    /// bound.
    ParkEnd {
        /// Device index.
        device: usize,
        /// At rest, as measured.
        at_rest: bool,
        /// Seconds after the park's start at which the rest began (or the
        /// bound, when not at rest).
        after_s: f64,
        /// The park's bound, s.
        bound_s: f64,
    },
    /// A plant's actuators were left in their end state (a device on a
    /// bus: its drives' safe state, read back).
    PlantEnd {
        /// Device index.
        device: usize,
        /// The end state was reached, as measured.
        reached: bool,
        /// What was asked and measured.
        what: String,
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
            EventKind::Mode(_) => "mode",
            EventKind::Limit { .. } => "limit",
            EventKind::Primitive(_) => "primitive",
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
            EventKind::ParkBegin { .. } => "park_begin",
            EventKind::ParkEnd { .. } => "park_end",
            EventKind::PlantEnd { .. } => "plant_end",
            EventKind::SessionEnd { .. } => "session_end",
        }
    }
}
