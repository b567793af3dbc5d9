//! How a session ended: its outcome code, the words for it and the
//! process exit code it maps to (documented in `thera --help`).
//!
//! The outcome is one answer (contract 9): the stop's cause, unless a
//! device's protective stop did not reach its measured safe state within
//! its bound — then the session is `stop_not_safe` (exit 9) whatever began
//! the stop, decided from each device's latched stop as the supervisor
//! measured it, never from the time the session waited.

use serde::Serialize;

use crate::control::{DeviceEnd, ParkState};
use crate::spec::SessionDevices;
use crate::supervisor::StopCause;

/// How a session ended, with the process exit code it maps to.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Outcome {
    /// `completed`, `safety_stop`, `aborted`, `script_error`, `script_limit`,
    /// `operator_stop`, `signal_stop`, `session_time_limit`, `lost_thread`,
    /// `recording_failed`, `stop_not_safe`.
    pub code: &'static str,
    /// In words.
    pub detail: String,
    /// Process exit code (see `thera --help`).
    pub exit_code: i32,
}

/// Exit codes, documented in `thera --help`.
pub mod exit {
    /// The session completed (every device brought to its safe state).
    pub const COMPLETED: i32 = 0;
    /// Usage, file or setup error: nothing ran.
    pub const SETUP: i32 = 1;
    /// The protocol was rejected before any motion (syntax, names, `--set`).
    pub const REJECTED: i32 = 2;
    /// The safety supervisor stopped the session.
    pub const SAFETY_STOP: i32 = 3;
    /// The protocol called `abort()`.
    pub const ABORTED: i32 = 4;
    /// The script failed or exceeded a sandbox limit during the session.
    pub const SCRIPT_ERROR: i32 = 5;
    /// Stopped by the operator or a signal.
    pub const STOPPED: i32 = 6;
    /// The session reached its maximum length.
    pub const TIME_LIMIT: i32 = 7;
    /// A session thread was lost (the monitor, the script, or the recorder,
    /// which ends when it cannot write).
    pub const LOST: i32 = 8;
    /// A device's protective stop did not reach its measured safe state
    /// within its bound, whatever began the stop (the protocol's end too).
    pub const STOP_NOT_SAFE: i32 = 9;
}

/// The first device whose protective stop did not reach a measured safe
/// state within its bound, in words; none when every device's did. A device
/// with no stop latched at the end has not been brought to its safe state
/// either (every way out latches one on every device). Nor has a device
/// whose plant did not leave its actuators in their end state as measured
/// (a drive not read back in it, a brake that did not hold), nor one whose
/// park did not bring it to rest within its bound before it was let go.
pub fn late_stop(devices: &[DeviceEnd]) -> Option<String> {
    devices.iter().find_map(|d| {
        let bound = d.spec.stop.bound_s;
        match d.stop {
            None => Some(format!("{}: no protective stop was made", d.name)),
            Some(st) => match st.reached_after {
                None => Some(format!(
                    "{}: safe state not measured within {bound} s of the stop",
                    d.name
                )),
                Some(after) if st.bound_exceeded => Some(format!(
                    "{}: safe state measured {after:.3} s after the stop, past its {bound} s bound",
                    d.name
                )),
                Some(_) => match (&d.plant_end, d.park) {
                    (_, ParkState::NotAtRest) => Some(format!(
                        "{}: not lowered to its rest within {} s before it was let go",
                        d.name,
                        d.spec.stop.park.map_or(0.0, |p| p.bound_s)
                    )),
                    (Some(end), _) if !end.reached => Some(format!(
                        "{}: its drives' end state not as asked: {}",
                        d.name, end.what
                    )),
                    _ => None,
                },
            },
        }
    })
}

impl Outcome {
    /// The outcome of a session whose (first) stop cause was `stop` and
    /// whose devices ended as `devices` measured them: `stop_not_safe` when
    /// one of them was not measured safe in time ([`late_stop`]), the
    /// stop's cause in its detail; the cause's own outcome otherwise.
    pub fn of_session(
        stop: StopCause,
        layout: &SessionDevices,
        detail: &str,
        devices: &[DeviceEnd],
    ) -> Outcome {
        let by_cause = Outcome::from_end(stop, layout, detail);
        match late_stop(devices) {
            None => by_cause,
            Some(late) => Outcome {
                code: "stop_not_safe",
                detail: format!("{late}; the stop began: {}", by_cause.detail),
                exit_code: exit::STOP_NOT_SAFE,
            },
        }
    }

    /// The outcome for the session's (first) stop cause alone.
    pub fn from_end(stop: StopCause, layout: &SessionDevices, detail: &str) -> Outcome {
        let text = layout.cause_text(&stop);
        let with = |d: &str| {
            if d.is_empty() {
                text.clone()
            } else {
                format!("{text}: {d}")
            }
        };
        let (code, exit_code, detail) = match stop {
            StopCause::Completed => ("completed", exit::COMPLETED, text.clone()),
            StopCause::Fault { .. } => ("safety_stop", exit::SAFETY_STOP, text.clone()),
            StopCause::ScriptAbort => ("aborted", exit::ABORTED, with(detail)),
            StopCause::ScriptError => ("script_error", exit::SCRIPT_ERROR, with(detail)),
            StopCause::ScriptLimit => ("script_limit", exit::SCRIPT_ERROR, with(detail)),
            StopCause::SessionTimeLimit => ("session_time_limit", exit::TIME_LIMIT, text.clone()),
            StopCause::Operator => ("operator_stop", exit::STOPPED, text.clone()),
            StopCause::Signal(_) => ("signal_stop", exit::STOPPED, text.clone()),
            StopCause::MonitorLost | StopCause::ScriptLost | StopCause::ControlLost => {
                ("lost_thread", exit::LOST, with(detail))
            }
            StopCause::RecorderLost | StopCause::RecorderBehind => {
                ("recording_failed", exit::LOST, with(detail))
            }
        };
        Outcome {
            code,
            detail,
            exit_code,
        }
    }
}
