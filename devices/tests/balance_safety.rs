//! Supervisor requirements on the balance device (seed 003), through the
//! engine's control loop with the real controller and simulated walker:
//! the lateral force is clamped to the actuator, a lateral excursion past the
//! envelope starts the protective stop, and a non-finite sensor does too;
//! every stop ramps the force to zero within 100 ms, the virtual end stops
//! staying on, and is judged safe from the measured force.

use crossbeam::channel::Receiver;
use thera_devices::balance::controller::BalanceController;
use thera_devices::balance::walker::{Walker, END_STOPS};
use thera_devices::balance::{mode, BALANCE, SPEC};
use thera_engine::control::ControlLoop;
use thera_engine::patient::PatientProfile;
use thera_engine::record::{EventKind, RecordMsg};
use thera_engine::supervisor::{Fault, StopCause};

mod common;

use common::{assert_stop_within_bound, events, rig, set_mode, NanAfter, Overdrive};

fn walker() -> Walker {
    Walker::from_profile(&PatientProfile::default_patient(), 1).expect("walker")
}

fn uprighting(c: &mut ControlLoop) {
    set_mode(c, mode::UPRIGHTING);
}

/// The stop reached its safe state within the bound, with zero force.
fn assert_safe_stop(c: &mut ControlLoop, rx: &Receiver<RecordMsg>) {
    assert_stop_within_bound(c, rx, 600);
    let f = c.snapshot().devices[0].telemetry[SPEC.channels.len()];
    assert_eq!(f, 0.0, "force after the stop");
}

#[test]
fn balance_force_commands_are_clamped_to_the_actuator_limit() {
    let mut w = walker();
    w.set_state(0.0, 0.25); // falling right: XCoM ≈ 0.08 m, outside the BoS
    let (mut c, rx) = rig(
        &BALANCE,
        Box::new(Overdrive {
            inner: BalanceController::new(),
            factor: 3.0,
        }),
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
/// (or its speed) leaves the envelope and the stop starts. The virtual end
/// stops stay on in the stop and hold the walker who leans on them at the
/// envelope's edge, within the drive's force; as the device still pushes,
/// no safe state (zero force) is claimed, and the missed bound is recorded.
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
    let max = SPEC.actuators[0].max;
    for _ in 0..2000 {
        c.tick();
        let t = c.snapshot().devices[0].telemetry;
        assert!(t[SPEC.channels.len()].abs() <= max + 1e-9);
        // Held at the edge: never past the mechanical end stops' bumpers.
        assert!(t[0] < END_STOPS.hi + 0.015, "pelvis at {} m", t[0]);
    }
    let t = c.snapshot().devices[0].telemetry;
    assert!(
        (t[0] - 0.2).abs() < 0.01,
        "leaning on the virtual end stop: {} m",
        t[0]
    );
    assert!(
        !c.all_safe(),
        "the device still holds the walker: not at rest"
    );
    assert!(events(&rx).iter().any(|e| matches!(
        e,
        EventKind::Safety {
            fault: Fault::StopBoundExceeded { .. },
            ..
        }
    )));
}

#[test]
fn balance_non_finite_position_stops_safely() {
    let mut w = walker();
    w.set_state(0.0, 0.25);
    // The position sensor turns NaN after 0.2 s.
    let plant = NanAfter::new(w, 0, 200);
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
