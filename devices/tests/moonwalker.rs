//! MoonWalker (seed 000) through the engine's control loop with the real
//! controller and simulated walker: calibration, the work over a flight of
//! stairs against W = F_b Δh (eq. 7), and the supervisor requirements of the
//! device — actuator force clamp, beam travel, non-finite sensor — each ending
//! in the protective stop (beam centred) within its bound.

mod common;

use common::{assert_stop_within_bound, events, rig, set_mode, NanAfter, Overdrive};
use thera_devices::moonwalker::controller::MoonWalkerController;
use thera_devices::moonwalker::walker::{Walker, WalkerParams};
use thera_devices::moonwalker::{ch, mode, MOONWALKER, SPEC};
use thera_engine::control::{Command, ControlLoop};
use thera_engine::device::{Activity, DeviceError, DeviceKind};
use thera_engine::event::{LimitRequest, PrimitiveStart};
use thera_engine::patient::PatientProfile;
use thera_engine::supervisor::{Fault, StopCause};

fn params() -> WalkerParams {
    WalkerParams::from_profile(&PatientProfile::default_patient()).expect("default walker")
}

fn run(c: &mut ControlLoop, secs: f64) {
    for _ in 0..(secs * 1000.0) as usize {
        c.tick();
    }
}

fn activity(c: &mut ControlLoop, a: Activity) {
    c.apply(1, Command::Activity(a));
}

/// Calibrate for 10 s standing, then switch to support.
fn calibrated_support(c: &mut ControlLoop) {
    set_mode(c, mode::CENTER);
    c.apply(
        1,
        Command::Primitive(PrimitiveStart {
            device: 0,
            primitive: 0,
            args: [10.0, 0.0, 0.0, 0.0],
            n: 1,
        }),
    );
    run(c, 10.1);
    let tel = c.snapshot().devices[0].telemetry;
    assert_eq!(
        tel[ch::CALIBRATED],
        1.0,
        "calibrated after 10 s of weight shifting"
    );
    assert!(MOONWALKER.check_mode(mode::SUPPORT, &tel).is_ok());
    set_mode(c, mode::SUPPORT);
}

#[test]
fn support_is_refused_until_calibrated() {
    let tel = [0.0; 32];
    let e = MOONWALKER.check_mode(mode::SUPPORT, &tel).unwrap_err();
    assert!(matches!(e, DeviceError::Refused(_)), "{e:?}");
    assert!(e.to_string().contains("calibrate(secs)"), "{e}");
    assert!(MOONWALKER.check_mode(mode::CENTER, &tel).is_ok());
}

/// Over a flight of stairs the actuator's net work matches F_b Δh per step
/// (eq. 7) within 15 % (friction and the beam's dynamics add, and the last
/// part of a shift that spills into swing is lifted by the swing leg); on
/// level ground it is friction only, under a quarter of a stair step's.
#[test]
fn stairs_cost_f_b_delta_h_per_step_and_level_ground_almost_nothing() {
    let mut prm = params();
    prm.cadence_spm = 70.0;
    prm.fsr_noise_v = 0.01;
    let (f_b, dh) = (prm.support_n, prm.stair_height_m);
    let w = Walker::new(prm, 3);
    let (mut c, _rx) = rig(
        &MOONWALKER,
        Box::new(MoonWalkerController::new()),
        Box::new(w),
    );
    activity(&mut c, Activity::Standing);
    calibrated_support(&mut c);
    // Level walking.
    activity(&mut c, Activity::Walking);
    let w0 = c.snapshot().devices[0].telemetry[ch::WORK];
    run(&mut c, 20.0);
    let w1 = c.snapshot().devices[0].telemetry[ch::WORK];
    let level_steps = 20.0 * 70.0 / 60.0;
    let per_step_level = (w1 - w0) / level_steps;
    assert!(
        per_step_level.abs() < 0.25 * f_b * dh,
        "level: {per_step_level} J/step"
    );
    // Stairs up.
    activity(&mut c, Activity::StairsUp);
    run(&mut c, 20.0);
    let w2 = c.snapshot().devices[0].telemetry[ch::WORK];
    let steps = 20.0 * 70.0 / 60.0;
    let expected = steps * f_b * dh;
    let ratio = (w2 - w1) / expected;
    assert!(
        (0.85..1.15).contains(&ratio),
        "stairs up: {} J for {expected} J ({ratio})",
        w2 - w1
    );
    // Stairs down: the balancer gives the energy back.
    activity(&mut c, Activity::StairsDown);
    run(&mut c, 20.0);
    let w3 = c.snapshot().devices[0].telemetry[ch::WORK];
    assert!(w3 - w2 < -0.5 * expected, "down: {} J", w3 - w2);
    // A slope: the same law with Δh = grade × step length per step, above
    // the level-ground friction cost (comparable at a 6 % grade).
    activity(&mut c, Activity::SlopeUp);
    run(&mut c, 20.0);
    let w4 = c.snapshot().devices[0].telemetry[ch::WORK];
    let per_step_slope = (w4 - w3) / steps - per_step_level;
    let ratio = per_step_slope / (f_b * 0.06 * 0.6);
    assert!(
        (0.6..1.3).contains(&ratio),
        "slope: {per_step_slope} J/step above level ({ratio})"
    );
    assert!(c.stop_cause().is_none(), "{:?}", c.stop_cause());
}

#[test]
fn moonwalker_actuator_force_is_clamped_to_400_n() {
    let w = Walker::new(params(), 1);
    let (mut c, rx) = rig(
        &MOONWALKER,
        Box::new(Overdrive {
            inner: MoonWalkerController::new(),
            factor: 3.0,
        }),
        Box::new(w),
    );
    // Walking with the actuator off, a raised swing foot tilts the beam and
    // the balancer pushes the cart down the slope; then the overdriven PID
    // brings it back to the centre.
    activity(&mut c, Activity::Walking);
    set_mode(&mut c, mode::OFF);
    let mut k = 0;
    while c.snapshot().devices[0].telemetry[ch::X].abs() < 0.05 {
        c.tick();
        k += 1;
        assert!(k < 5000, "the beam never moved off centre");
    }
    set_mode(&mut c, mode::CENTER);
    let mut peak: f64 = 0.0;
    for _ in 0..500 {
        c.tick();
        peak = peak.max(c.snapshot().devices[0].telemetry[SPEC.channels.len()].abs());
    }
    assert!(peak <= 400.0 + 1e-9, "{peak} N applied");
    assert!(
        peak > 400.0 - 1e-6,
        "the overdrive reached the clamp: {peak}"
    );
    assert!(events(&rx)
        .iter()
        .any(|e| matches!(e, thera_engine::event::EventKind::CommandClamp { .. })));
}

/// The protocol narrows the beam's travel to ±2 cm and support then drives
/// the beam towards the stance side: the travel limit starts the stop, which
/// centres the beam within its bound.
#[test]
fn moonwalker_beam_travel_past_the_envelope_stops_safely() {
    let w = Walker::new(params(), 1);
    let (mut c, rx) = rig(
        &MOONWALKER,
        Box::new(MoonWalkerController::new()),
        Box::new(w),
    );
    activity(&mut c, Activity::Standing);
    c.apply(
        1,
        Command::Limit(LimitRequest {
            device: 0,
            limit: 0,
            requested: (-0.02, 0.02),
            by: thera_engine::event::Origin::Script,
        }),
    );
    calibrated_support(&mut c);
    activity(&mut c, Activity::Walking);
    for _ in 0..5000 {
        c.tick();
        if c.stop_cause().is_some() {
            break;
        }
    }
    assert!(
        matches!(
            c.stop_cause(),
            Some(StopCause::Fault {
                fault: Fault::OutOfEnvelope { limit: 0, .. },
                ..
            })
        ),
        "{:?}",
        c.stop_cause()
    );
    assert_stop_within_bound(&mut c, &rx, 1000);
    let x = c.snapshot().devices[0].telemetry[ch::X];
    assert!(x.abs() < 0.005, "beam centred: {x}");
}

#[test]
fn moonwalker_non_finite_pressure_sensor_stops_safely() {
    // The left heel sensor turns NaN after 0.5 s.
    let plant = NanAfter::new(Walker::new(params(), 1), 0, 500);
    let (mut c, rx) = rig(
        &MOONWALKER,
        Box::new(MoonWalkerController::new()),
        Box::new(plant),
    );
    set_mode(&mut c, mode::CENTER);
    run(&mut c, 0.501);
    assert!(matches!(
        c.stop_cause(),
        Some(StopCause::Fault {
            fault: Fault::NonFiniteSensor { sensor: 0 },
            ..
        })
    ));
    assert_stop_within_bound(&mut c, &rx, 1000);
}

/// No stop takes its reference from the envelope: with the beam's window
/// narrowed to 50 .. 100 mm while it is at the centre (a window a script's
/// `limit()` now refuses, made here directly), the stop goes to the centre
/// as documented and holds it there — where the stop's target, clamped
/// into the window, drove the beam 50 mm off centre at 1 m/s and held it.
#[test]
fn a_stop_never_drives_the_beam_into_a_window() {
    let w = Walker::new(params(), 1);
    let (mut c, _rx) = rig(
        &MOONWALKER,
        Box::new(MoonWalkerController::new()),
        Box::new(w),
    );
    set_mode(&mut c, mode::CENTER);
    run(&mut c, 1.0);
    let x = SPEC.limit_index("x").expect("x limit");
    c.apply(
        2,
        Command::Limit(LimitRequest {
            device: 0,
            limit: x,
            requested: (0.05, 0.1),
            by: thera_engine::event::Origin::Script,
        }),
    );
    let mut furthest: f64 = 0.0;
    for _ in 0..2000 {
        c.tick();
        furthest = furthest.max(c.snapshot().devices[0].telemetry[ch::X].abs());
    }
    assert!(c.stop_cause().is_some(), "stopped");
    assert!(
        furthest < 0.01,
        "the beam went {furthest} m off centre in the stop"
    );
}
