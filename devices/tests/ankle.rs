//! The ankle platform (seed 004) through the engine's control loop with the
//! real controller and simulated foot: position tracking by leg-length
//! control, compliance, and the supervisor requirements of the device — ROM,
//! torque, non-finite sensor — each ending in the protective stop (the
//! reference stopped where the platform is and yielding to the foot) within
//! its bound, decided from the measured state.

mod common;

use common::{assert_stop_within_bound, rig, run_until_stop, set_mode, ticks, NanAfter};
use thera_devices::ankle::body::{AnkleBody, AnkleParams};
use thera_devices::ankle::controller::AnkleController;
use thera_devices::ankle::kinematics::FootAxes;
use thera_devices::ankle::{ch, mode, ANKLE, STROKE};
use thera_engine::control::{Command, ControlLoop};
use thera_engine::device::Activity;
use thera_engine::event::Origin;
use thera_engine::event::{LimitRequest, PrimitiveStart};
use thera_engine::patient::PatientProfile;
use thera_engine::supervisor::{Fault, StopCause};

fn foot() -> AnkleBody {
    let prm = AnkleParams::from_profile(&PatientProfile::default_patient()).expect("params");
    AnkleBody::new(prm, FootAxes::default(), 1)
}

fn ctl() -> Box<AnkleController> {
    Box::new(AnkleController::new(FootAxes::default()))
}

fn run(c: &mut ControlLoop, secs: f64) {
    for _ in 0..ticks(&ANKLE, secs) {
        c.tick();
    }
}

fn move_to(c: &mut ControlLoop, dp: f64, ie: f64, secs: f64) {
    c.apply(
        1,
        Command::Primitive(PrimitiveStart {
            device: 0,
            primitive: 0,
            args: [dp, ie, secs, 0.0],
            n: 3,
        }),
    );
}

fn narrow(c: &mut ControlLoop, limit: usize, min: f64, max: f64) {
    c.apply(
        1,
        Command::Limit(LimitRequest {
            device: 0,
            limit,
            requested: (min, max),
            by: Origin::Script,
        }),
    );
}

fn angles(c: &ControlLoop) -> (f64, f64) {
    let t = c.snapshot().devices[0].telemetry;
    (t[ch::DORSI], t[ch::EVERSION])
}

#[test]
fn move_to_is_tracked_by_leg_length_control() {
    let (mut c, _rx) = rig(&ANKLE, ctl(), Box::new(foot()));
    set_mode(&mut c, mode::POSITION);
    for (dp, ie) in [(15.0, 0.0), (-25.0, 8.0), (5.0, -12.0)] {
        move_to(&mut c, dp, ie, 3.0);
        run(&mut c, 4.0);
        let (a, b) = angles(&c);
        // Within the paper's 1 deg accuracy (the strap adds a little lag under load).
        assert!(
            (a - dp).abs() < 1.0 && (b - ie).abs() < 1.0,
            "{a} {b} for {dp} {ie}"
        );
    }
    assert!(c.stop_cause().is_none());
}

#[test]
fn compliant_mode_follows_the_patients_effort() {
    let (mut c, _rx) = rig(&ANKLE, ctl(), Box::new(foot()));
    c.apply(1, Command::Activity(Activity::Standing));
    set_mode(&mut c, mode::COMPLIANT);
    let mut lo: f64 = 0.0;
    let mut hi: f64 = 0.0;
    for _ in 0..ticks(&ANKLE, 8.0) {
        c.tick();
        let (a, _) = angles(&c);
        lo = lo.min(a);
        hi = hi.max(a);
    }
    // The 0.2 Hz effort moves the foot through a range, the platform follows.
    assert!(hi - lo > 10.0, "{lo} .. {hi}");
    assert!(c.stop_cause().is_none());
}

#[test]
fn ankle_rom_breach_stops_and_holds() {
    let (mut c, rx) = rig(&ANKLE, ctl(), Box::new(foot()));
    set_mode(&mut c, mode::POSITION);
    move_to(&mut c, 10.0, 0.0, 1.0);
    run(&mut c, 1.5);
    // The therapist narrows dorsiflexion below where the foot is.
    narrow(&mut c, 0, -40.0, 5.0);
    run(&mut c, 0.01);
    assert!(matches!(
        c.stop_cause(),
        Some(StopCause::Fault {
            fault: Fault::OutOfEnvelope { limit: 0, .. },
            ..
        })
    ));
    assert_stop_within_bound(&mut c, &rx, 500);
}

#[test]
fn ankle_torque_breach_stops() {
    let (mut c, rx) = rig(&ANKLE, ctl(), Box::new(foot()));
    set_mode(&mut c, mode::POSITION);
    narrow(&mut c, 4, -3.0, 3.0);
    // Into the dorsiflexion end range: the passive moment grows past 3 Nm.
    move_to(&mut c, 29.0, 0.0, 3.0);
    run_until_stop(&mut c, 5000);
    assert!(
        matches!(
            c.stop_cause(),
            Some(StopCause::Fault {
                fault: Fault::OutOfEnvelope { limit: 4, .. },
                ..
            })
        ),
        "{:?}",
        c.stop_cause()
    );
    assert_stop_within_bound(&mut c, &rx, 500);
}

#[test]
fn ankle_non_finite_leg_sensor_stops() {
    // Leg 2's encoder turns NaN after 0.3 s.
    let plant = NanAfter::new(foot(), 1, ticks(&ANKLE, 0.3) as u32);
    let (mut c, rx) = rig(&ANKLE, ctl(), Box::new(plant));
    set_mode(&mut c, mode::POSITION);
    move_to(&mut c, 10.0, 0.0, 2.0);
    run(&mut c, 0.301);
    assert!(matches!(
        c.stop_cause(),
        Some(StopCause::Fault {
            fault: Fault::NonFiniteSensor { sensor: 1 },
            ..
        })
    ));
    // With a leg unmeasured the ankle's speed is unknown: the safe state is
    // never claimed, the missed bound is recorded, and the legs hold finite
    // set-points inside their stroke.
    run(&mut c, 1.0);
    assert!(!c.all_safe(), "no safe state claimed without a measurement");
    let ev = common::events(&rx);
    assert!(!ev
        .iter()
        .any(|e| matches!(e, thera_engine::event::EventKind::StopReached { .. })));
    assert!(ev.iter().any(|e| matches!(
        e,
        thera_engine::event::EventKind::Safety {
            fault: Fault::StopBoundExceeded { .. },
            ..
        }
    )));
    let tel = c.snapshot().devices[0].telemetry;
    let n = thera_devices::ankle::SPEC.channels.len();
    for leg in &tel[n..n + 3] {
        assert!(
            leg.is_finite() && (STROKE.0..=STROKE.1).contains(leg),
            "{leg}"
        );
    }
}

#[test]
fn ankle_angular_velocity_breach_stops() {
    let (mut c, rx) = rig(&ANKLE, ctl(), Box::new(foot()));
    set_mode(&mut c, mode::POSITION);
    narrow(&mut c, 2, -5.0, 5.0);
    // 20 deg in 1 s: about 20 deg/s, past the narrowed 5 deg/s.
    move_to(&mut c, 20.0, 0.0, 1.0);
    run_until_stop(&mut c, 2000);
    assert!(
        matches!(
            c.stop_cause(),
            Some(StopCause::Fault {
                fault: Fault::OutOfEnvelope { limit: 2, .. },
                ..
            })
        ),
        "{:?}",
        c.stop_cause()
    );
    assert_stop_within_bound(&mut c, &rx, 500);
}

#[test]
fn ankle_leg_stroke_breach_stops() {
    let (mut c, rx) = rig(&ANKLE, ctl(), Box::new(foot()));
    set_mode(&mut c, mode::POSITION);
    run(&mut c, 0.05);
    let l1 = c.snapshot().devices[0].telemetry[ch::LEG1];
    // A stroke narrowed to ±5 mm around where leg 1 is, then a large motion.
    narrow(&mut c, 6, l1 - 0.005, l1 + 0.005);
    move_to(&mut c, -30.0, 10.0, 3.0);
    run_until_stop(&mut c, 4000);
    assert!(
        matches!(
            c.stop_cause(),
            Some(StopCause::Fault {
                fault: Fault::OutOfEnvelope { limit: 6, .. },
                ..
            })
        ),
        "{:?}",
        c.stop_cause()
    );
    assert_stop_within_bound(&mut c, &rx, 500);
}

/// move_to targets outside the ROM envelope are clamped inside it, with a note.
#[test]
fn targets_outside_the_patient_rom_are_clamped_and_noted() {
    use thera_engine::device::DeviceKind;
    use thera_engine::envelope::Envelope;
    let mut env = Envelope::hardware(&thera_devices::ankle::SPEC);
    env.narrow(1, -12.0, 20.0).expect("narrow");
    let params: Vec<f64> = thera_devices::ankle::SPEC
        .params
        .iter()
        .map(|p| p.default)
        .collect();
    let mut args = [0.0, -18.0, 2.0];
    let notes = ANKLE
        .plan_primitive(0, &mut args, &params, &[0.0; 32], &env)
        .expect("planned");
    assert_eq!(args[1], -11.0, "1 deg inside the narrowed inversion limit");
    assert!(
        notes.iter().any(|n| n.what.contains("clamped")),
        "{notes:?}"
    );
}

fn sprained_foot() -> AnkleBody {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../protocols/patients/sprained_ankle.toml");
    let p = PatientProfile::load(&path).expect("sprained ankle profile");
    AnkleBody::from_profile(&p, FootAxes::default(), 1).expect("foot")
}

/// The largest |torque_dp| over `secs` more seconds, and the last one.
fn peak_load(c: &mut ControlLoop, secs: f64) -> (f64, f64) {
    let mut peak: f64 = 0.0;
    let mut last = 0.0;
    for _ in 0..ticks(&ANKLE, secs) {
        c.tick();
        last = c.snapshot().devices[0].telemetry[ch::TORQUE_DP];
        peak = peak.max(last.abs());
    }
    (peak, last.abs())
}

#[test]
fn a_stop_never_pushes_on_into_the_load_that_tripped_it() {
    // The sprained ankle's dorsiflexion end is at 20 deg; a move towards
    // 29 deg trips a ±5 Nm limit on the way. The stop must not carry the
    // foot on: after the trip the load stays within the limit's reach and
    // decays, and the reference stays where the platform was.
    let (mut c, rx) = rig(&ANKLE, ctl(), Box::new(sprained_foot()));
    set_mode(&mut c, mode::POSITION);
    narrow(&mut c, 4, -5.0, 5.0);
    move_to(&mut c, 29.0, 0.0, 0.3);
    run_until_stop(&mut c, 3000);
    assert!(matches!(
        c.stop_cause(),
        Some(StopCause::Fault {
            fault: Fault::OutOfEnvelope { limit: 4, .. },
            ..
        })
    ));
    let at_trip = angles(&c).0;
    let (peak, last) = peak_load(&mut c, 3.0);
    assert!(
        peak < 6.0,
        "load after the stop: {peak} Nm against a 5 Nm limit"
    );
    assert!(last < 2.0, "the load decays: {last} Nm after 3 s");
    let (dp, _) = angles(&c);
    assert!(dp <= at_trip + 0.5, "not carried on: {at_trip} -> {dp} deg");
    let ev = common::events(&rx);
    assert!(ev
        .iter()
        .any(|e| matches!(e, thera_engine::event::EventKind::StopReached { .. })));
}

#[test]
fn compliant_mode_leaves_a_relaxed_foot_where_it_is() {
    // Seated and relaxed where its passive moment vanishes (its resting
    // angle): the platform follows the foot's own (nil) effort and nothing
    // moves.
    let foot = sprained_foot();
    let (mut lo, mut hi) = (-30.0, 20.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        // The passive moment pushes back towards rest: positive below it.
        if foot.passive([mid, 0.0])[0] > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let rest = 0.5 * (lo + hi);
    let (mut c, _rx) = rig(&ANKLE, ctl(), Box::new(foot));
    set_mode(&mut c, mode::POSITION);
    move_to(&mut c, rest, 0.0, 1.0);
    run(&mut c, 2.0);
    let before = angles(&c);
    set_mode(&mut c, mode::COMPLIANT);
    run(&mut c, 10.0);
    let after = angles(&c);
    assert!(
        (after.0 - before.0).abs() < 0.5 && (after.1 - before.1).abs() < 0.5,
        "rest {rest}: {before:?} -> {after:?}"
    );
    assert!(c.stop_cause().is_none());
}

#[test]
fn compliant_mode_near_an_end_range_backs_away_from_it() {
    // Left near each end of the sprained foot's range, the platform gives
    // way to the passive moment that pushes the foot out of the end range:
    // it never runs on into it (which positive feedback did).
    for (start, end) in [(19.0, 20.0), (-29.0, -30.0)] {
        let (mut c, _rx) = rig(&ANKLE, ctl(), Box::new(sprained_foot()));
        set_mode(&mut c, mode::POSITION);
        move_to(&mut c, start, 0.0, 2.0);
        run(&mut c, 3.0);
        set_mode(&mut c, mode::COMPLIANT);
        let (mut peak, _) = peak_load(&mut c, 0.0);
        let mut deepest: f64 = 0.0;
        for _ in 0..ticks(&ANKLE, 5.0) {
            c.tick();
            let (dp, _) = angles(&c);
            deepest = if end > 0.0 {
                deepest.max(dp)
            } else {
                deepest.min(dp)
            };
            peak = peak.max(c.snapshot().devices[0].telemetry[ch::TORQUE_DP].abs());
        }
        let (dp, _) = angles(&c);
        assert!(
            (dp - start).abs() < 1.0 || (dp - end).abs() > (start - end).abs(),
            "from {start}: ended at {dp} deg"
        );
        assert!(
            deepest.abs() <= start.abs() + 0.5,
            "from {start}: ran to {deepest} deg"
        );
        assert!(peak < 5.0, "from {start}: {peak} Nm");
        assert!(c.stop_cause().is_none());
    }
}

#[test]
fn compliant_mode_moves_the_way_the_foot_pushes() {
    // Standing, the foot's voluntary effort is a 0.2 Hz dorsi/plantar
    // torque starting into dorsiflexion: the platform goes that way first.
    let (mut c, _rx) = rig(&ANKLE, ctl(), Box::new(foot()));
    c.apply(1, Command::Activity(Activity::Standing));
    set_mode(&mut c, mode::COMPLIANT);
    run(&mut c, 1.0);
    let (dp, _) = angles(&c);
    assert!(dp > 2.0, "pushed into dorsiflexion, went to {dp} deg");
}

/// No stop takes its reference from the envelope: with the dorsiflexion
/// window narrowed to 10 .. 25 deg while the foot is at 0 (a window a
/// script's `limit()` now refuses, made here directly), the stop begins at
/// once and the platform stays where it is measured — where the stop's
/// reference, clamped into the window, moved the foot 11 deg at up to
/// 136 deg/s into it.
#[test]
fn a_stop_never_drives_the_foot_into_a_window() {
    let (mut c, _rx) = rig(&ANKLE, ctl(), Box::new(foot()));
    set_mode(&mut c, mode::POSITION);
    run(&mut c, 0.5);
    let (before, _) = angles(&c);
    narrow(&mut c, 0, 10.0, 25.0);
    run(&mut c, 2.0);
    assert!(c.stop_cause().is_some(), "stopped");
    let (after, _) = angles(&c);
    assert!(
        (after - before).abs() < 1.0,
        "the foot moved from {before} to {after} deg in the stop"
    );
}
