//! Helpers shared by the device supervisor tests: one device in the engine's
//! control loop, its recorded events, the protective stop's timing.

#![allow(dead_code)]

use crossbeam::channel::{unbounded, Receiver};
use thera_engine::control::{Command, ControlLoop, Slot};
use thera_engine::device::{Controller, DeviceKind, Plant};
use thera_engine::envelope::Envelope;
use thera_engine::event::{EventKind, ModeChange, Origin};
use thera_engine::rows::{RecordMsg, RowPool};

/// One device of `kind` in a virtual-time control loop at its kind's
/// control rate, telemetry rows at 100 Hz.
pub fn rig(
    kind: &'static dyn DeviceKind,
    ctl: Box<dyn Controller>,
    plant: Box<dyn Plant>,
) -> (ControlLoop, Receiver<RecordMsg>) {
    rig_at(kind, ctl, plant, kind.spec().control_rate_hz)
}

/// One device of `kind` in a virtual-time control loop at `rate` Hz
/// (another kind's, in a session shared with it), telemetry rows at 100 Hz.
pub fn rig_at(
    kind: &'static dyn DeviceKind,
    ctl: Box<dyn Controller>,
    plant: Box<dyn Plant>,
    rate: f64,
) -> (ControlLoop, Receiver<RecordMsg>) {
    let spec = kind.spec();
    let (tx, rx) = unbounded();
    let slot = Slot::new(spec.kind.into(), kind, ctl, plant, Envelope::hardware(spec));
    let c = ControlLoop::new(
        vec![slot],
        rate,
        (rate / 100.0).round() as u64,
        (tx, RowPool::new(spec.telemetry_len(), 25, 2)),
        true,
        3600.0,
    );
    (c, rx)
}

/// The ticks `secs` seconds take at `kind`'s control rate.
pub fn ticks(kind: &'static dyn DeviceKind, secs: f64) -> usize {
    (secs * kind.spec().control_rate_hz).round() as usize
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
        Command::SetMode(ModeChange {
            device: 0,
            mode,
            by: Origin::Script,
        }),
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

/// A controller that asks for `factor` times what the wrapped law wants:
/// the supervisor's clamp must hold it to the actuator limit.
pub struct Overdrive<C: Controller> {
    /// The real controller.
    pub inner: C,
    /// Command multiplier.
    pub factor: f64,
}

impl<C: Controller> Controller for Overdrive<C> {
    fn set_mode(&mut self, m: usize, t: &[f64]) {
        self.inner.set_mode(m, t)
    }
    fn start_primitive(&mut self, p: usize, a: &[f64], t: &[f64]) {
        self.inner.start_primitive(p, a, t)
    }
    fn busy(&self) -> bool {
        self.inner.busy()
    }
    fn update(&mut self, io: &mut thera_engine::device::TickIo<'_>) {
        self.inner.update(io);
        for c in io.command.iter_mut() {
            *c *= self.factor;
        }
    }
    fn protective_stop(&mut self, io: &mut thera_engine::device::TickIo<'_>, since: f64) {
        self.inner.protective_stop(io, since)
    }
    fn summary(&self) -> Vec<thera_engine::device::SummaryItem> {
        Vec::new()
    }
    fn metrics(&self) -> Vec<thera_engine::device::Metric> {
        Vec::new()
    }
}

/// A plant whose sensor `sensor` reads NaN from sample `after` on.
pub struct NanAfter<P: Plant> {
    /// The real plant.
    pub inner: P,
    /// The sensor that fails.
    pub sensor: usize,
    /// Samples before it fails.
    pub after: u32,
    n: u32,
}

impl<P: Plant> NanAfter<P> {
    /// `inner` with `sensor` failing after `after` samples.
    pub fn new(inner: P, sensor: usize, after: u32) -> Self {
        NanAfter {
            inner,
            sensor,
            after,
            n: 0,
        }
    }
}

impl<P: Plant> Plant for NanAfter<P> {
    fn sensor_names(&self) -> &'static [&'static str] {
        self.inner.sensor_names()
    }
    fn sense(&mut self, out: &mut [f64]) -> thera_engine::device::SenseStatus {
        let s = self.inner.sense(out);
        self.n += 1;
        if self.n > self.after {
            out[self.sensor] = f64::NAN;
        }
        s
    }
    fn actuate(&mut self, c: &[f64], dt: f64) {
        self.inner.actuate(c, dt)
    }
    fn set_activity(&mut self, a: thera_engine::device::Activity) {
        self.inner.set_activity(a)
    }
    fn is_simulated(&self) -> bool {
        true
    }
}

/// Tick until the session is stopping, at most `max_ticks` ticks.
pub fn run_until_stop(c: &mut ControlLoop, max_ticks: usize) {
    for _ in 0..max_ticks {
        c.tick();
        if c.stop_cause().is_some() {
            break;
        }
    }
}
