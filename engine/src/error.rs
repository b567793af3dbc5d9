//! The errors a session can end in before anything moves: a protocol
//! wrong at a position, a refused `--set`, a patient profile or device that
//! cannot be used, a file that cannot be read. `thera` chooses its exit
//! code by the variant.

use std::path::Path;

use rhai::Position;

/// A problem found before any motion: nothing was commanded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SessionError {
    /// The protocol is wrong at a position.
    #[error("{path}:{line}:{column}: {message}")]
    Script {
        /// Protocol file.
        path: String,
        /// Line, 1-based (0 if unknown).
        line: usize,
        /// Column, 1-based (0 if unknown).
        column: usize,
        /// What is wrong and what is accepted.
        message: String,
        /// The offending source line.
        source_line: String,
    },
    /// The setup is wrong (options, patient, devices).
    #[error("{0}")]
    Setup(String),
    /// A `--set` the protocol refuses (an undeclared name, a fraction for a
    /// whole-number parameter, a value out of range): the protocol is
    /// rejected before anything moves.
    #[error("{0}")]
    BadSet(String),
    /// The patient profile cannot be used for this protocol (its cause
    /// kept as the error's source).
    #[error(transparent)]
    Patient(#[from] crate::patient::PatientError),
    /// The rig file cannot be used (its cause kept as the error's source).
    #[error(transparent)]
    Rig(#[from] crate::rig::RigError),
    /// A device could not be built for the session.
    #[error("{source}")]
    Device {
        /// The device's name in the protocol.
        device: String,
        /// Why.
        source: crate::device::DeviceError,
    },
    /// A file could not be read or written.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The error.
        source: std::io::Error,
    },
}

pub(crate) fn script_error(
    path: &Path,
    source: &str,
    pos: Position,
    message: String,
) -> SessionError {
    let line = pos.line().unwrap_or(0);
    let column = pos.position().unwrap_or(0);
    SessionError::Script {
        path: path.display().to_string(),
        line,
        column,
        message,
        source_line: source_line(source, line),
    }
}

pub(crate) fn source_line(source: &str, line: usize) -> String {
    if line == 0 {
        return String::new();
    }
    source.lines().nth(line - 1).unwrap_or("").to_string()
}
