//! Helpers shared by the device supervisor tests: one device in the engine's
//! control loop, its recorded events, the protective stop's timing.

#![allow(dead_code)]

use crossbeam::channel::{unbounded, Receiver};
use thera_engine::control::{Command, ControlLoop, Slot};
use thera_engine::device::{Controller, DeviceKind, Plant};
use thera_engine::record::{EventKind, Origin, RecordMsg, RowPool};
use thera_engine::supervisor::Envelope;

/// One device of `kind` in a virtual-time control loop at 1 kHz.
pub fn rig(
    kind: &'static dyn DeviceKind,
    ctl: Box<dyn Controller>,
    plant: Box<dyn Plant>,
) -> (ControlLoop, Receiver<RecordMsg>) {
    let spec = kind.spec();
    let (tx, rx) = unbounded();
    let slot = Slot::new(spec.kind.into(), kind, ctl, plant, Envelope::hardware(spec));
    let c = ControlLoop::new(
        vec![slot],
        1000.0,
        10,
        (tx, RowPool::new(spec.telemetry_len(), 25, 2)),
        true,
        3600.0,
    );
    (c, rx)
}

/// The events recorded so far.
pub fn events(rx: &Receiver<RecordMsg>) -> Vec<EventKind> {
    rx.try_iter()
        .filter_map(|m| match m {
            RecordMsg::Event(e) => Some(e.kind),
            _ => None,
        })
        .collect()
}

/// Switch the device's mode as a script would.
pub fn set_mode(c: &mut ControlLoop, mode: usize) {
    c.apply(
        1,
        Command::SetMode {
            device: 0,
            mode,
            by: Origin::Script,
        },
    );
}

/// Run `ticks` more ticks; the stop must have reached its safe state within
/// its bound. Returns the recorded events.
pub fn assert_stop_within_bound(
    c: &mut ControlLoop,
    rx: &Receiver<RecordMsg>,
    ticks: usize,
) -> Vec<EventKind> {
    for _ in 0..ticks {
        c.tick();
    }
    assert!(c.all_safe(), "safe state reached");
    let ev = events(rx);
    let (after, bound) = ev
        .iter()
        .find_map(|e| match e {
            EventKind::StopReached {
                after_s, bound_s, ..
            } => Some((*after_s, *bound_s)),
            _ => None,
        })
        .expect("stop reached");
    assert!(after <= bound + 1e-9, "{after} > {bound}");
    ev
}
