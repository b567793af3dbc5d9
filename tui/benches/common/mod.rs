//! What the benches share: the knee's control loop set up as a real-time
//! session sets it up, a setting read from the environment, and a
//! process's memory read from `/proc`.

// Each bench uses some of these, not all.
#![allow(dead_code)]

use crossbeam::channel::bounded;
use thera_devices::knee::{self, KNEE};
use thera_engine::control::{ControlLoop, Slot};
use thera_engine::device::DeviceKind;
use thera_engine::envelope::Envelope;
use thera_engine::patient::PatientProfile;
use thera_engine::rows::{RecordMsg, RowPool};

/// A knee loop set up as a real-time session's, with a recorder stand-in.
pub fn knee_loop() -> ControlLoop {
    let spec = KNEE.spec();
    let (tx, rx) = bounded::<RecordMsg>(65_536);
    let pool = RowPool::new(spec.telemetry_len(), 25, 64);
    let recycle = pool.recycler();
    std::thread::spawn(move || {
        while let Ok(m) = rx.recv() {
            if let RecordMsg::Rows(b) = m {
                let _ = recycle.send(b);
            }
        }
    });
    let parts = knee::build_simulated(&PatientProfile::default_patient(), 1).expect("the knee");
    let slot = Slot::new(
        "knee".into(),
        &KNEE,
        parts.controller,
        parts.plant,
        Envelope::hardware(spec),
    );
    ControlLoop::new(vec![slot], 1000.0, 10, (tx, pool), false, 3600.0)
}

/// The environment variable `name` parsed as a `T` (`what` says what is
/// accepted, in the panic for a value that is not one), or `default`.
pub fn env_or<T: std::str::FromStr>(name: &str, default: T, what: &str) -> T {
    match std::env::var(name) {
        Ok(v) => v
            .parse()
            .unwrap_or_else(|_| panic!("{name}={v}: expected {what}")),
        Err(_) => default,
    }
}

/// A field of `/proc/PID/status` in kB (`VmRSS`, `VmHWM`; `pid` may be
/// `self`), if the process lives.
pub fn status_kb(pid: &str, field: &str) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}
