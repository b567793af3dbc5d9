//! The script host (contracts 5 and 6): runs a protocol written in Rhai on
//! its own thread, against the script API of DESIGN.md, in a sandbox.
//!
//! The script never runs inside a control tick. Between blocking calls it
//! runs in zero session time; a blocking call (`wait`, `wait_until`, motion
//! primitives) steps session time one script period (10 ms by default) at a
//! time through a [`Backend`], checking the stop flags every period. Property
//! reads come from the latest [`Snapshot`]; writes become [`Command`]s.
//!
//! Sandbox: no modules or file access (dummy resolver), no `eval`, no wall
//! clock (`no_time`), strict variables, bounded call depth, expression depth,
//! string, array and map sizes, and a bounded number of operations between two
//! blocking calls, so an endless loop ends in a protective stop.
//!
//! | part | what it holds |
//! |------|---------------|
//! | this module | the sandbox's limits, the [`Backend`] a host steps, halts and errors |
//! | `host` | [`Host`]: the state the script functions share and the checks on each request |
//! | `api` | the sandboxed engine and the script API registered on it |
//! | `scan` | the static scan of a protocol for literal devices and parameters |
//! | [`reference`](mod@reference) | the API read off its registration: editor definitions and the Markdown reference |
//! | [`lint`] | the lints of `thera check` (W001…, E001…) on a protocol's AST |

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use rhai::{Dynamic, EvalAltResult, Position};

use crate::control::{Command, Snapshot};
use crate::supervisor::StopCause;

mod api;
mod host;
pub mod lint;
pub mod reference;
mod scan;

pub use api::{build_engine, register_api, sandboxed_engine};
pub use host::Host;
pub use scan::{scan, ParamLiteral, Scan};

/// Sandbox limits of a script.
#[derive(Debug, Clone, Copy)]
pub struct ScriptLimits {
    /// Operations allowed between two blocking calls.
    pub max_ops_between_waits: u64,
    /// Function call depth.
    pub max_call_levels: usize,
    /// Expression nesting depth (global, inside functions).
    pub max_expr_depth: (usize, usize),
    /// Longest string, bytes.
    pub max_string: usize,
    /// Longest array.
    pub max_array: usize,
    /// Largest map.
    pub max_map: usize,
}

impl Default for ScriptLimits {
    fn default() -> Self {
        ScriptLimits {
            max_ops_between_waits: 2_000_000,
            max_call_levels: 48,
            max_expr_depth: (64, 48),
            max_string: 64 * 1024,
            max_array: 100_000,
            max_map: 10_000,
        }
    }
}

/// The longest text one `log`, `mark` or `print` may record, bytes.
pub const MAX_TEXT_EVENT: usize = 4 * 1024;
/// The most text a session's script may record in all, bytes: the event
/// log stays readable and the disk is never filled by a loop of marks.
pub const MAX_TEXT_SESSION: usize = 1024 * 1024;

/// Stack for the script thread: ample for `max_call_levels`.
pub const SCRIPT_STACK_BYTES: usize = 256 * 1024 * 1024;

/// The control loop is out of reach (its thread stopped responding): the
/// script cannot go on. Says what was lost.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ControlLost(pub String);

/// How the script side reaches the control loop.
pub trait Backend {
    /// Hand a request over (virtual time: applied at once).
    fn send(&mut self, seq: u64, cmd: Command);
    /// Let one script period of session time pass and write the new state to `out`.
    fn step(&mut self, period: f64, out: &mut Snapshot) -> Result<(), ControlLost>;
    /// The newest state without letting time pass.
    fn refresh(&mut self) -> Snapshot;
}

/// Why a script stopped before its end.
#[derive(Debug, Clone, PartialEq)]
pub enum Halt {
    /// The session is stopping (supervisor, operator, signal, time limit).
    Stopping(StopCause),
    /// `abort(reason)`.
    Aborted(String),
    /// A sandbox limit.
    Limit(String),
    /// The control side is gone.
    ControlLost(String),
}

/// A handle to one of the session's devices, as scripts see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceHandle {
    index: usize,
}

/// A protocol parameter declared with `param()`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProtocolParam {
    /// Name.
    pub name: String,
    /// Value used in this session.
    pub value: f64,
    /// Declared default.
    pub default: f64,
    /// `default` or `--set`.
    pub source: &'static str,
    /// Unit, if declared.
    pub unit: String,
    /// Accepted minimum, if declared.
    pub min: Option<f64>,
    /// Accepted maximum, if declared.
    pub max: Option<f64>,
    /// Description, if declared.
    pub doc: String,
}

/// A stop requested from outside the script — the operator or a signal:
/// the flag every blocking call and `on_progress` read, and why it was set.
#[derive(Clone)]
pub struct ExternalStop {
    /// Set when the stop is requested.
    pub flag: Arc<AtomicBool>,
    /// The cause of the request (read once the flag is set).
    pub cause: Arc<dyn Fn() -> StopCause + Send + Sync>,
}

pub(crate) type RResult<T> = Result<T, Box<EvalAltResult>>;

pub(crate) fn err<T>(msg: impl Into<String>) -> RResult<T> {
    Err(Box::new(EvalAltResult::ErrorRuntime(
        Dynamic::from(msg.into()),
        Position::NONE,
    )))
}

pub(crate) fn number(v: &Dynamic) -> Option<f64> {
    if let Some(f) = v.clone().try_cast::<f64>() {
        Some(f)
    } else {
        v.as_int().ok().map(|i| i as f64)
    }
}

/// The innermost error of a chain of function-call errors.
pub fn innermost(e: &EvalAltResult) -> &EvalAltResult {
    match e {
        EvalAltResult::ErrorInFunctionCall(_, _, inner, _) => innermost(inner),
        other => other,
    }
}

/// Why the script ended with `e`, if a stop ended it rather than an error of
/// its own: the halt the host recorded, else the stop the control loop
/// latched, else a stop requested from outside (which the loop may not have
/// latched yet — `on_progress` terminates the script on the request alone).
pub fn halt_of<B: Backend>(h: &Host<B>, e: &EvalAltResult) -> Option<Halt> {
    if !matches!(innermost(e), EvalAltResult::ErrorTerminated(..)) {
        return None;
    }
    if let Some(halt) = &h.halt {
        return Some(halt.clone());
    }
    h.snapshot()
        .stop
        .or_else(|| h.external_request())
        .map(Halt::Stopping)
}

/// The best source position for an error: the innermost known one.
pub fn error_position(e: &EvalAltResult) -> Position {
    match e {
        EvalAltResult::ErrorInFunctionCall(_, _, inner, pos) => {
            let p = error_position(inner);
            if p.is_none() {
                *pos
            } else {
                p
            }
        }
        other => other.position(),
    }
}

/// The message of an error without Rhai's position suffix.
pub fn error_message(e: &EvalAltResult) -> String {
    match innermost(e) {
        EvalAltResult::ErrorRuntime(v, _) => v.to_string(),
        EvalAltResult::ErrorTerminated(v, _) => v.to_string(),
        EvalAltResult::ErrorTooManyOperations(_) => "too many operations".into(),
        EvalAltResult::ErrorStackOverflow(_) => {
            "call depth limit reached (recursion too deep)".into()
        }
        other => {
            let mut s = other.to_string();
            if let Some(i) = s.rfind(" (line ") {
                s.truncate(i);
            }
            s
        }
    }
}
