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
use thera_engine::event::EventKind;
use thera_engine::patient::PatientProfile;
use thera_engine::rows::RecordMsg;
use thera_engine::supervisor::{Fault, StopCause};

mod common;

use common::{assert_stop_within_bound, events, rig, set_mode, NanAfter, Overdrive};

fn walker() -> Walker {
    Walker::from_profile(&PatientProfile::default_patient(), 1).expect("walker")
}

fn uprighting(c: &mut ControlLoop) {
    set_mode(c, mode::UPRIGHTING);
}

/// A walker of `mass_kg` with no balance reactions of their own (no CoP
/// control, the narrowest CoP range, no perturbations).
fn helpless_walker(mass_kg: f64) -> Walker {
    let text = format!(
        "name = \"helpless\"\n[balance.body]\nmass_kg = {mass_kg}\ncop_range_m = 0.02\nperturb_per_min = 0.0\ngain = 0.0\n"
    );
    let profile = PatientProfile::parse(&text, None).expect("profile");
    Walker::from_profile(&profile, 1).expect("walker")
}

/// The force sensor's range (the hardware force envelope), N.
fn force_sensor_range() -> (f64, f64) {
    let force = SPEC.limit_index("force").expect("force limit");
    (SPEC.limits[force].hw_min, SPEC.limits[force].hw_max)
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
    let ev = events(&rx);
    assert!(ev.iter().any(|e| matches!(
        e,
        EventKind::Safety {
            fault: Fault::StopBoundExceeded { .. },
            ..
        }
    )));
    // The stop commands within the drive's limit: what it asks is what is
    // applied, never cut by the supervisor's clamp.
    let begun = ev
        .iter()
        .position(|e| matches!(e, EventKind::StopBegin { .. }))
        .expect("the stop began");
    assert!(
        !ev[begun..]
            .iter()
            .any(|e| matches!(e, EventKind::CommandClamp { .. })),
        "{ev:?}"
    );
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

/// A light walker with no balance reactions of their own, under the
/// default 75 kg model: the full-force intervention that uprights them
/// pushes them over towards the other edge. The virtual end stops brake the
/// fall there, and the intervention gives way to them (it ends, judged, with
/// a notice) rather than cancel the brake; so the walker is caught within
/// the force sensor's range instead of on the mechanical end stops, in the
/// session and in the stop that the excursion starts.
#[test]
fn an_intervention_that_pushes_the_walker_over_gives_way_to_the_end_stops() {
    let mut w = helpless_walker(45.0);
    // Falling left, the XCoM far outside the base of support (about 15 cm
    // out), close enough to the line that the end stops do not brake the
    // fall before the intervention reverses it.
    w.set_state(-0.05, -0.3);
    let (mut c, rx) = rig(&BALANCE, Box::new(BalanceController::new()), Box::new(w));
    uprighting(&mut c);
    let (lo, hi) = force_sensor_range();
    let mut crossed = false;
    for _ in 0..4000 {
        c.tick();
        let t = c.snapshot().devices[0].telemetry;
        crossed |= t[0] > 0.1;
        assert!(
            t[3] >= lo && t[3] <= hi,
            "t = {}: {} N on the pelvis at {} m",
            c.snapshot().t,
            t[3],
            t[0]
        );
    }
    assert!(crossed, "the intervention did push the walker over");
    assert!(events(&rx).iter().any(|e| matches!(
        e,
        EventKind::Notice { notice, .. } if notice.code == "uprighting_cut_short"
    )));
}

/// A heavy walker (106 kg, against the model's default 75 kg) without
/// balance reactions, falling sideways when the session stops: the virtual
/// end stops of the stop, planning for the heaviest walker rather than the
/// model's mass, brake the fall early enough to hold them short of the
/// mechanical end stops, within the force sensor's range (planning with
/// the model's mass, they reach the bumper at about 0.5 s).
#[test]
fn a_heavy_walker_falling_in_the_stop_is_held_short_of_the_mechanical_end_stops() {
    let mut w = helpless_walker(106.0);
    // 12 cm out, falling outwards at 0.28 m/s.
    w.set_state(-0.12, -0.28);
    let (mut c, _rx) = rig(&BALANCE, Box::new(BalanceController::new()), Box::new(w));
    c.latch_all(StopCause::Operator);
    let (lo, hi) = force_sensor_range();
    let mut furthest: f64 = 0.0;
    for _ in 0..4000 {
        c.tick();
        let t = c.snapshot().devices[0].telemetry;
        furthest = furthest.min(t[0]);
        assert!(
            t[0] > END_STOPS.lo,
            "t = {}: the pelvis reached the mechanical end stop ({} m, {} N)",
            c.snapshot().t,
            t[0],
            t[3]
        );
        assert!(t[3] >= lo && t[3] <= hi, "{} N on the pelvis", t[3]);
    }
    assert!(furthest < -0.15, "the walker did fall: {furthest} m");
}

/// The same heavy walker falling while the session runs, in either mode:
/// the session's virtual end stops plan their braking for the heaviest
/// walker of the design range too, not for the model's 75 kg, so the walker
/// is held short of the mechanical end stops (planning with the model's
/// mass, the braking starts too late and the pelvis reaches the bumper).
#[test]
fn a_heavy_walker_falling_in_the_session_is_held_short_of_the_mechanical_end_stops() {
    for m in [mode::TRANSPARENT, mode::UPRIGHTING] {
        let mut w = helpless_walker(106.0);
        w.set_state(-0.12, -0.28);
        let (mut c, _rx) = rig(&BALANCE, Box::new(BalanceController::new()), Box::new(w));
        set_mode(&mut c, m);
        let mut furthest: f64 = 0.0;
        for _ in 0..2000 {
            c.tick();
            let t = c.snapshot().devices[0].telemetry;
            furthest = furthest.min(t[0]);
            assert!(
                t[0] > END_STOPS.lo,
                "mode {m}, t = {}: the pelvis reached the mechanical end stop ({} m, {} N)",
                c.snapshot().t,
                t[0],
                t[3]
            );
        }
        assert!(
            furthest < -0.15,
            "mode {m}: the walker did fall: {furthest} m"
        );
    }
}

/// The virtual end stops act against the envelope in force, narrowed or
/// not, and hold a walker who leans at its edge: with the position window
/// narrowed to ±0.15 m, the default walker walking in transparent mode
/// drifts to the window's edge and is held inside it for 20 s. Before the
/// stops held inside their margin (they braked only while the pelvis moved
/// outwards, and the noisy speed kept turning), the walker crept into the
/// edge and the session stopped at 4.2 s.
#[test]
fn a_walker_leaning_at_a_narrowed_edge_is_held_inside_it() {
    let (mut c, rx) = rig(
        &BALANCE,
        Box::new(BalanceController::new()),
        Box::new(walker()),
    );
    let position = SPEC.limit_index("position").expect("position limit");
    c.apply(
        1,
        thera_engine::control::Command::Limit(thera_engine::event::LimitRequest {
            device: 0,
            limit: position,
            requested: (-0.15, 0.15),
            by: thera_engine::event::Origin::Script,
        }),
    );
    c.apply(
        2,
        thera_engine::control::Command::Activity(thera_engine::device::Activity::Walking),
    );
    set_mode(&mut c, mode::TRANSPARENT);
    let mut furthest: f64 = 0.0;
    for _ in 0..20_000 {
        c.tick();
        let x = c.snapshot().devices[0].telemetry[0];
        if x.abs() > furthest.abs() {
            furthest = x;
        }
        assert!(
            c.stop_cause().is_none(),
            "t = {}: {:?} ({:?})",
            c.snapshot().t,
            c.stop_cause(),
            events(&rx)
        );
    }
    assert!(
        furthest.abs() > 0.14,
        "the walker did lean to the edge: {furthest} m"
    );
}
