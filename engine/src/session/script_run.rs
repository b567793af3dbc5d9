//! The script side of a session, the same on either clock: compile the
//! protocol on the script thread, run it against a [`Host`] to its end, and
//! bring the session to its safe state — the stop is sent here if nothing
//! stopped it before — then say how the script ended.

use std::cell::RefCell;
use std::rc::Rc;

use rhai::{Engine, EvalAltResult, AST};

use crate::control::Command;
use crate::device::DeviceKind;
use crate::event::EventKind;
use crate::script::{self, Backend, Halt, Host, ProtocolParam, ScriptLimits};
use crate::supervisor::StopCause;

/// How the script ended.
pub(super) enum ScriptEnd {
    /// It ran to its last statement.
    Completed,
    /// A stop, `abort()`, a sandbox limit or a lost control loop cut it short.
    Halted(Halt),
    /// It failed with an error of its own.
    Error {
        /// The error, without Rhai's position suffix.
        message: String,
        /// Line (1-based), 0 if unknown.
        line: usize,
        /// Column (1-based), 0 if unknown.
        column: usize,
        /// The error is a sandbox limit (operations, depth, sizes).
        limit: bool,
    },
}

impl ScriptEnd {
    /// What the outcome says about the script's end, beyond its cause.
    pub(super) fn detail(&self) -> String {
        match self {
            ScriptEnd::Completed | ScriptEnd::Halted(Halt::Stopping(_)) => String::new(),
            ScriptEnd::Halted(Halt::Aborted(r))
            | ScriptEnd::Halted(Halt::Limit(r))
            | ScriptEnd::Halted(Halt::ControlLost(r)) => r.clone(),
            ScriptEnd::Error {
                message,
                line,
                column,
                ..
            } => format!("{line}:{column}: {message}"),
        }
    }
}

/// What the script side hands back at the end.
pub(super) struct ScriptOutput {
    /// How the script ended.
    pub end: ScriptEnd,
    /// The protocol parameters it declared, with the values used.
    pub params: Vec<ProtocolParam>,
}

impl ScriptOutput {
    /// The output of a script thread that panicked.
    pub(super) fn panicked() -> ScriptOutput {
        ScriptOutput {
            end: ScriptEnd::Halted(Halt::ControlLost("the script thread panicked".into())),
            params: Vec::new(),
        }
    }
}

/// The protocol compiled on the script thread, with the engine that runs
/// it. The AST is not `Send`: each script thread compiles its own (the
/// source was already validated by `prepare`).
pub(super) struct Compiled {
    engine: Engine,
    ast: Result<AST, rhai::ParseError>,
}

/// Compile `source` in the sandbox (the API is registered later, on the host).
pub(super) fn compile_protocol(source: &str, limits: ScriptLimits) -> Compiled {
    let engine = script::sandboxed_engine(limits);
    let ast = engine.compile(source);
    Compiled { engine, ast }
}

/// Run the script to its end on the current thread, then bring the session to
/// its safe state (the stop is sent here if nothing stopped it before).
pub(super) fn run_script<B: Backend + 'static>(
    compiled: Compiled,
    host: Rc<RefCell<Host<B>>>,
    kinds: &[&'static dyn DeviceKind],
    stop_settle_s: f64,
) -> ScriptOutput {
    let Compiled { mut engine, ast } = compiled;
    script::register_api(&mut engine, host.clone(), kinds);
    let result: Result<(), Box<EvalAltResult>> = match ast {
        Ok(ast) => {
            host.borrow_mut().compile_conditions(&ast);
            engine.run_ast(&ast)
        }
        Err(e) => Err(e.into()),
    };
    drop(engine);
    let mut h = host.borrow_mut();
    let end = match result {
        Ok(()) => ScriptEnd::Completed,
        Err(e) => match script::halt_of(&h, &e) {
            Some(halt) => ScriptEnd::Halted(halt),
            None => {
                let pos = script::error_position(&e);
                let limit = matches!(
                    script::innermost(&e),
                    EvalAltResult::ErrorTerminated(..)
                        | EvalAltResult::ErrorStackOverflow(..)
                        | EvalAltResult::ErrorDataTooLarge(..)
                        | EvalAltResult::ErrorTooManyOperations(..)
                );
                ScriptEnd::Error {
                    message: script::error_message(&e),
                    line: pos.line().unwrap_or(0),
                    column: pos.position().unwrap_or(0),
                    limit,
                }
            }
        },
    };
    match &end {
        ScriptEnd::Completed => {
            h.send(Command::Stop(StopCause::Completed));
        }
        ScriptEnd::Error {
            message,
            line,
            column,
            limit,
        } => {
            h.send(Command::Event(EventKind::ScriptError {
                message: message.clone(),
                line: *line,
                column: *column,
            }));
            h.send(Command::Stop(if *limit {
                StopCause::ScriptLimit
            } else {
                StopCause::ScriptError
            }));
        }
        ScriptEnd::Halted(halt) => {
            // Already stopping; make sure of it (idempotent: the first cause
            // wins), with the halt's own cause if the loop has not latched one.
            let c = h.snapshot().stop.unwrap_or(match halt {
                Halt::Stopping(c) => *c,
                Halt::Aborted(_) => StopCause::ScriptAbort,
                Halt::Limit(_) => StopCause::ScriptLimit,
                Halt::ControlLost(_) => StopCause::ScriptLost,
            });
            h.send(Command::Stop(c));
        }
    }
    let _ = h.settle(stop_settle_s);
    ScriptOutput {
        end,
        params: h.params.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The outcome's detail says what ended the script in its own words, a
    /// script error with its position; a stop or a completion adds nothing
    /// to the stop's own words.
    #[test]
    fn the_detail_of_a_script_end() {
        assert_eq!(ScriptEnd::Completed.detail(), "");
        assert_eq!(
            ScriptEnd::Halted(Halt::Stopping(StopCause::Operator)).detail(),
            ""
        );
        assert_eq!(
            ScriptEnd::Halted(Halt::Aborted("pain reported".into())).detail(),
            "pain reported"
        );
        assert_eq!(
            ScriptEnd::Halted(Halt::Limit("too many operations".into())).detail(),
            "too many operations"
        );
        assert_eq!(
            ScriptOutput::panicked().end.detail(),
            "the script thread panicked"
        );
        let e = ScriptEnd::Error {
            message: "unknown property `angel`".into(),
            line: 4,
            column: 9,
            limit: false,
        };
        assert_eq!(e.detail(), "4:9: unknown property `angel`");
    }
}
