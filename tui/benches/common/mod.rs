//! What the real-time benches share: the knee's control loop set up as a
//! real-time session sets it up.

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
