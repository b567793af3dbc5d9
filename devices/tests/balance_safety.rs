//! Supervisor requirements on the balance device (seed 003), through the
//! engine's control loop with the real controller and simulated walker:
//! the lateral force is clamped to the actuator, a lateral excursion past the
//! envelope starts the protective stop, and a non-finite sensor does too;
//! every stop ramps the force to zero within the device's bound.

use crossbeam::channel::Receiver;
use thera_devices::balance::controller::BalanceController;
use thera_devices::balance::walker::Walker;
use thera_devices::balance::{mode, BALANCE, SPEC};
use thera_engine::control::ControlLoop;
use thera_engine::device::{Activity, Controller, Plant, SenseStatus, SummaryItem, TickIo};
use thera_engine::patient::PatientProfile;
use thera_engine::record::{EventKind, RecordMsg};
use thera_engine::spec::DeviceSpec;
use thera_engine::supervisor::{Fault, StopCause};

mod common;

use common::{assert_stop_within_bound, events, rig, set_mode};

fn walker() -> Walker {
    Walker::from_profile(&PatientProfile::default_patient(), 1).expect("walker")
}

fn uprighting(c: &mut ControlLoop) {
    set_mode(c, mode::UPRIGHTING);
}

/// The stop reached its safe state within the bound, with zero force.
fn assert_safe_stop(c: &mut ControlLoop, rx: &Receiver<RecordMsg>) {
    assert_stop_within_bound(c, rx, 200);
    let f = c.snapshot().devices[0].telemetry[SPEC.channels.len()];
    assert_eq!(f, 0.0, "force after the stop");
}

/// A controller that asks for three times what the balance law wants.
struct Overdrive(BalanceController);
impl Controller for Overdrive {
    fn spec(&self) -> &'static DeviceSpec {
        self.0.spec()
    }
    fn set_mode(&mut self, m: usize, t: &[f64]) {
        self.0.set_mode(m, t)
    }
    fn start_primitive(&mut self, p: usize, a: &[f64], t: &[f64]) {
        self.0.start_primitive(p, a, t)
    }
    fn busy(&self) -> bool {
        false
    }
    fn update(&mut self, io: &mut TickIo<'_>) {
        self.0.update(io);
        io.command[0] *= 3.0;
    }
    fn protective_stop(&mut self, io: &mut TickIo<'_>, since: f64) -> bool {
        self.0.protective_stop(io, since)
    }
    fn summary(&self) -> Vec<SummaryItem> {
        vec![]
    }
}

#[test]
fn balance_force_commands_are_clamped_to_the_actuator_limit() {
    let mut w = walker();
    w.set_state(0.0, 0.25); // falling right: XCoM ≈ 0.08 m, outside the BoS
    let (mut c, rx) = rig(
        &BALANCE,
        Box::new(Overdrive(BalanceController::new())),
        Box::new(w),
    );
    uprighting(&mut c);
    let mut peak: f64 = 0.0;
    for _ in 0..400 {
        c.tick();
        let applied = c.snapshot().devices[0].telemetry[SPEC.channels.len()];
        peak = peak.max(applied.abs());
    }
    let max = SPEC.actuators[0].max;
    assert!(peak <= max + 1e-9, "{peak} N applied");
    assert!(peak > max - 1e-6, "the overdrive did reach the clamp");
    assert!(events(&rx)
        .iter()
        .any(|e| matches!(e, EventKind::CommandClamp { .. })));
}

/// The walker pushed hard to one side, assistance off: the lateral excursion
/// (or its speed) leaves the envelope and the stop starts.
#[test]
fn balance_excursion_past_the_envelope_stops_safely() {
    let mut w = walker();
    w.set_state(0.12, 0.9);
    let (mut c, rx) = rig(&BALANCE, Box::new(BalanceController::new()), Box::new(w));
    for _ in 0..300 {
        c.tick();
        if c.stop_cause().is_some() {
            break;
        }
    }
    match c.stop_cause() {
        Some(StopCause::Fault {
            fault: Fault::OutOfEnvelope { .. },
            ..
        }) => {}
        other => panic!("expected an envelope breach, got {other:?}"),
    }
    assert_safe_stop(&mut c, &rx);
}

/// The walker's position sensor turns NaN after 0.2 s.
struct Broken {
    inner: Walker,
    n: u32,
}
impl Plant for Broken {
    fn sensor_names(&self) -> &'static [&'static str] {
        self.inner.sensor_names()
    }
    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        let s = self.inner.sense(out);
        self.n += 1;
        if self.n > 200 {
            out[0] = f64::NAN;
        }
        s
    }
    fn actuate(&mut self, c: &[f64], dt: f64) {
        self.inner.actuate(c, dt)
    }
    fn set_activity(&mut self, a: Activity) {
        self.inner.set_activity(a)
    }
    fn is_simulated(&self) -> bool {
        true
    }
}

#[test]
fn balance_non_finite_position_stops_safely() {
    let mut w = walker();
    w.set_state(0.0, 0.25);
    let plant = Broken { inner: w, n: 0 };
    let (mut c, rx) = rig(
        &BALANCE,
        Box::new(BalanceController::new()),
        Box::new(plant),
    );
    uprighting(&mut c);
    for _ in 0..201 {
        c.tick();
    }
    assert!(matches!(
        c.stop_cause(),
        Some(StopCause::Fault {
            fault: Fault::NonFiniteSensor { .. },
            ..
        })
    ));
    assert_safe_stop(&mut c, &rx);
}
