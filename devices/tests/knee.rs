//! The knee (seed 002) through the engine's control loop with the real
//! controller and simulated leg: the session starts holding the limb where
//! it is, and every protective stop — mid-motion or on a falling shank, for
//! every knee patient, seated and standing — brakes the knee to rest within
//! its bound, decided from the measured state, and never lets the limb drop.

mod common;

use common::{events, rig, set_mode};
use thera_devices::knee::body::{KneeBody, END_STOPS_DEG};
use thera_devices::knee::controller::KneeController;
use thera_devices::knee::{ch, mode, HOLD_TORQUE, KNEE, REST_SPEED, SPEC, YIELD_SPEED};
use thera_engine::control::{Command, ControlLoop};
use thera_engine::device::Activity;
use thera_engine::event::EventKind;
use thera_engine::event::{LimitRequest, PrimitiveStart};
use thera_engine::patient::PatientProfile;
use thera_engine::supervisor::StopCause;

/// The default patient and the shipped knee profiles.
fn patients() -> Vec<(String, PatientProfile)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../protocols/patients");
    let mut out = vec![("default".to_string(), PatientProfile::default_patient())];
    for name in ["healthy_knee.toml", "stiff_knee.toml"] {
        let p = PatientProfile::load(&dir.join(name)).expect("knee profile");
        out.push((name.to_string(), p));
    }
    out
}

fn knee(
    patient: &PatientProfile,
    posture: Activity,
) -> (
    ControlLoop,
    crossbeam::channel::Receiver<thera_engine::rows::RecordMsg>,
) {
    let body = KneeBody::from_profile(patient, 1).expect("knee body");
    let (mut c, rx) = rig(&KNEE, Box::new(KneeController::new()), Box::new(body));
    c.apply(1, Command::Activity(posture));
    (c, rx)
}

fn tel(c: &ControlLoop) -> [f64; 32] {
    c.snapshot().devices[0].telemetry
}

/// The applied motor torque (the actuator column after the channels).
fn motor(c: &ControlLoop) -> f64 {
    tel(c)[SPEC.channels.len()]
}

/// After a stop: the safe state is measured within the bound; from then on
/// for 3 s the knee never moves faster than the rest speed, the motor stays
/// within the hold torque, the angle moves no more than the yield allows
/// (no drop), and the knee never passes its mechanical end stops.
fn assert_stop_holds_the_limb(
    c: &mut ControlLoop,
    rx: &crossbeam::channel::Receiver<thera_engine::rows::RecordMsg>,
    what: &str,
) {
    let mut reached = None;
    for _ in 0..1000 {
        c.tick();
        let t = tel(c);
        assert!(
            t[ch::ANGLE] > END_STOPS_DEG.0 - 1.0 && t[ch::ANGLE] < END_STOPS_DEG.1 + 1.0,
            "{what}: {}",
            t[ch::ANGLE]
        );
        if let Some(EventKind::StopReached {
            after_s, bound_s, ..
        }) = events(rx)
            .into_iter()
            .find(|e| matches!(e, EventKind::StopReached { .. }))
        {
            reached = Some((after_s, bound_s));
            break;
        }
    }
    let (after, bound) = reached.unwrap_or_else(|| panic!("{what}: safe state not measured"));
    assert!(after <= bound + 1e-9, "{what}: reached after {after} s");
    assert!(c.all_safe());
    let a0 = tel(c)[ch::ANGLE];
    for k in 0..3000 {
        c.tick();
        let t = tel(c);
        assert!(
            t[ch::VELOCITY].abs() <= REST_SPEED,
            "{what}: {} deg/s at {k} ms after the safe state",
            t[ch::VELOCITY]
        );
        assert!(
            motor(c).abs() <= HOLD_TORQUE + 1e-9,
            "{what}: {} Nm",
            motor(c)
        );
    }
    let moved = (tel(c)[ch::ANGLE] - a0).abs();
    assert!(
        moved <= 3.0 * YIELD_SPEED + 1.0,
        "{what}: the limb moved {moved} deg in 3 s"
    );
}

/// Two seconds from the first tick, nothing asked: how far the knee moved,
/// deg, and the fastest it went, deg/s.
fn two_seconds(c: &mut ControlLoop) -> (f64, f64) {
    c.tick();
    let a0 = tel(c)[ch::ANGLE];
    let mut fastest: f64 = 0.0;
    for _ in 0..2000 {
        c.tick();
        fastest = fastest.max(tel(c)[ch::VELOCITY].abs());
    }
    ((tel(c)[ch::ANGLE] - a0).abs(), fastest)
}

#[test]
fn a_session_starts_holding_the_limb_where_it_is() {
    for (name, p) in patients() {
        for posture in [Activity::Seated, Activity::Standing] {
            let (mut c, _rx) = knee(&p, posture);
            let (moved, fastest) = two_seconds(&mut c);
            assert_eq!(c.snapshot().devices[0].mode, mode::HOLD);
            assert!(
                moved <= 2.0 * YIELD_SPEED + 1.0,
                "{name} {posture:?}: moved {moved} deg in 2 s"
            );
            assert!(fastest <= REST_SPEED, "{name} {posture:?}: {fastest} deg/s");
            assert_eq!(c.stop_cause(), None);
        }
    }
}

/// The stiff-knee stretch's start: position mode with the paper's soft
/// spring (0.5 Nm/deg), set before the first tick, no motion asked. The
/// spring acts about the load carried at entry, so the seated shank stays
/// where it is instead of sagging until the spring balances its weight
/// (some 26 deg at 30 deg/s without the load bias).
#[test]
fn entering_position_mode_holds_the_limb_where_it_is() {
    for (name, p) in patients() {
        for posture in [Activity::Seated, Activity::Standing] {
            let (mut c, _rx) = knee(&p, posture);
            set_mode(&mut c, mode::POSITION);
            let (moved, fastest) = two_seconds(&mut c);
            assert!(moved <= 2.0, "{name} {posture:?}: moved {moved} deg in 2 s");
            assert!(fastest <= REST_SPEED, "{name} {posture:?}: {fastest} deg/s");
            assert_eq!(c.stop_cause(), None);
        }
    }
}

#[test]
fn a_stop_mid_motion_brakes_and_holds_every_knee_patient() {
    for (name, p) in patients() {
        for posture in [Activity::Seated, Activity::Standing] {
            let (mut c, rx) = knee(&p, posture);
            set_mode(&mut c, mode::POSITION);
            let a0 = {
                c.tick();
                tel(&c)[ch::ANGLE]
            };
            c.apply(
                1,
                Command::Primitive(PrimitiveStart {
                    device: 0,
                    primitive: 0,
                    args: [a0 + 40.0, 1.5, 0.0, 0.0],
                    n: 2,
                }),
            );
            for _ in 0..800 {
                c.tick();
            }
            assert_eq!(
                c.stop_cause(),
                None,
                "{name} {posture:?}: no breach before the stop"
            );
            c.latch_all(StopCause::Operator);
            assert_stop_holds_the_limb(&mut c, &rx, &format!("{name} {posture:?} mid-motion"));
        }
    }
}

#[test]
fn a_stop_on_a_falling_shank_brakes_it_and_never_drops_it() {
    // Transparent, a relaxed seated shank falls like a pendulum; the stop
    // comes at 150 ms, when it moves at about 100 deg/s.
    for (name, p) in patients() {
        let (mut c, rx) = knee(&p, Activity::Seated);
        set_mode(&mut c, mode::TRANSPARENT);
        for _ in 0..150 {
            c.tick();
        }
        let v = tel(&c)[ch::VELOCITY];
        assert!(v > 40.0, "{name}: falling at {v} deg/s");
        c.latch_all(StopCause::Operator);
        assert_stop_holds_the_limb(&mut c, &rx, &format!("{name} falling"));
    }
}

#[test]
fn the_mechanical_end_stops_hold_a_shank_that_nothing_stops() {
    // The plant alone, no supervisor: a relaxed shank driven into flexion
    // by 30 Nm is caught by the end stop at 123 deg and shown no further
    // than the bumper gives.
    use thera_engine::device::Plant;
    let p = PatientProfile::default_patient();
    let mut prm = thera_devices::knee::body::KneeBodyParams::from_profile(&p).expect("params");
    prm.flexion_end_deg = 160.0;
    prm.initial_deg = 110.0;
    prm.strength_nm = 0.0;
    let mut body = KneeBody::new(prm, 1);
    let mut peak: f64 = 0.0;
    for _ in 0..3000 {
        // 30 Nm into flexion, without any supervisor.
        body.actuate(&[30.0], 1e-3);
        peak = peak.max(body.angle_deg());
    }
    assert!(peak > END_STOPS_DEG.1, "it reached the stop: {peak}");
    assert!(peak < END_STOPS_DEG.1 + 2.0, "caught by the bumper: {peak}");
    assert!(
        (body.angle_deg() - END_STOPS_DEG.1).abs() < 1.0,
        "{}",
        body.angle_deg()
    );
}

#[test]
fn a_torque_envelope_without_zero_stops_at_once_and_the_hold_stays_within_the_motor() {
    // A protocol narrowing the torque to 41 .. 45 Nm (beyond the 40 Nm
    // motor, and without the unloaded state): the supervisor stops at
    // once, and the hold neither fails nor commands past the motor.
    let (mut c, _rx) = knee(&PatientProfile::default_patient(), Activity::Seated);
    c.apply(
        1,
        Command::Limit(LimitRequest {
            device: 0,
            limit: thera_devices::knee::limit::TORQUE,
            requested: (41.0, 45.0),
            by: thera_engine::event::Origin::Script,
        }),
    );
    for _ in 0..1000 {
        c.tick();
        assert!(motor(&c).abs() <= 40.0 + 1e-9, "{}", motor(&c));
    }
    assert!(c.stop_cause().is_some());
}

/// A patient walking in the orthosis when it stops, with the torque
/// envelope narrowed below what their swing can put through it: the hold
/// gives way rather than load the shank past the envelope, although the
/// push accelerates the orthosis's own inertia as well as the motor's
/// brake (the interaction torque would exceed the motor's by that part).
/// Stopped at twenty instants of a stride, for every knee patient.
#[test]
fn a_walker_pushing_through_the_stopped_knee_is_not_loaded_past_the_torque_envelope() {
    let (lo, hi) = (-12.0, 12.0);
    for (name, patient) in patients() {
        for k in 0..20 {
            let (mut c, _rx) = knee(&patient, Activity::Walking);
            set_mode(&mut c, mode::TRANSPARENT);
            c.apply(
                1,
                Command::Limit(LimitRequest {
                    device: 0,
                    limit: thera_devices::knee::limit::TORQUE,
                    requested: (lo, hi),
                    by: thera_engine::event::Origin::Script,
                }),
            );
            for _ in 0..(2000 + 65 * k) {
                c.tick();
            }
            if c.stop_cause().is_none() {
                c.latch_all(StopCause::Operator);
            }
            for _ in 0..3000 {
                c.tick();
                let tau = tel(&c)[ch::TORQUE];
                // Three standard deviations of the sensor's noise.
                let over = (lo - 0.3 - tau).max(tau - hi - 0.3);
                assert!(
                    over <= 0.0,
                    "{name}, stopped at {} s: {tau} Nm on the shank, envelope {lo} .. {hi}",
                    2.0 + 0.065 * k as f64
                );
            }
        }
    }
}

/// The end-range assessment: a seated knee stretched in position mode and
/// held reads, at rest, the joint's resistance at the angle held: the
/// body's passive moment and the shank's weight there, beyond what they
/// were where the mode began (the load it took over). Only holds count
/// (not the ramps), and only at the largest angle held: a step back leaves
/// the assessment where it was.
#[test]
fn the_end_range_resistance_is_the_body_s_moment_at_the_angle_held() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../protocols/patients");
    let p = PatientProfile::load(&dir.join("stiff_knee.toml")).expect("knee profile");
    let model = KneeBody::from_profile(&p, 1).expect("knee body");
    let (mut c, _rx) = knee(&p, Activity::Seated);
    set_mode(&mut c, mode::POSITION);
    c.tick();
    let a0 = tel(&c)[ch::ANGLE];
    let metric = |c: &ControlLoop, name: &str| {
        c.slots()[0]
            .end()
            .metrics
            .iter()
            .find(|m| m.name == name)
            .map(|m| m.value)
            .expect("knee metric")
    };
    // Held where the mode began: no resistance beyond the load taken over.
    assert!(metric(&c, "end_resistance_nm").abs() < 0.05);
    let go = |c: &mut ControlLoop, to: f64| {
        c.apply(
            2,
            Command::Primitive(PrimitiveStart {
                device: 0,
                primitive: 0,
                args: [to, 4.0, 0.0, 0.0],
                n: 2,
            }),
        );
        c.run_until(c.t() + 20.0);
    };
    // The body's moment on the sensor: passive and gravity, relative to
    // the start (the sensor reads the reaction, hence the sign).
    let moment = |deg: f64| model.passive_moment(deg) + model.gravity_moment(deg.to_radians());
    let mut last = (f64::NAN, f64::NAN);
    for target in [40.0, 55.0] {
        go(&mut c, target);
        let held = tel(&c)[ch::ANGLE];
        let r = metric(&c, "end_resistance_nm");
        let angle = metric(&c, "end_resistance_angle_deg");
        let want = moment(a0) - moment(held);
        assert!(
            (r - want).abs() <= 0.03 * want.abs() + 0.05,
            "held at {held:.2} deg towards {target}: {r:.3} Nm, the body's {want:.3} Nm"
        );
        assert!((angle - held).abs() < END_BAND, "{angle} vs {held}");
        assert!(
            r > last.0 || last.0.is_nan(),
            "further, more: {r} after {}",
            last.0
        );
        last = (r, angle);
    }
    // A step back: the end of the range stays the one reached.
    go(&mut c, 45.0);
    assert!(tel(&c)[ch::ANGLE] < last.1 - 1.0, "it stepped back");
    assert_eq!(metric(&c, "end_resistance_nm"), last.0);
    assert_eq!(metric(&c, "end_resistance_angle_deg"), last.1);
}

/// The band of angles that count as one end of the range, deg (the
/// controller's own, by its documentation).
const END_BAND: f64 = 0.5;

/// The virtual end stops of the torque modes are shaped: a healthy knee
/// walking in assist mode under a protocol's ±20 Nm torque window swings
/// its shank into extension at about 300 deg/s, and the brake that catches
/// it ramps (2 Nm a millisecond) within four fifths of the window — where
/// it stepped the motor from −17 to +30 Nm in one tick and the interaction
/// torque breached the window (24.7 Nm) a second into the walk.
#[test]
fn the_end_stop_brake_ramps_within_the_torque_window() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../protocols/patients");
    let patient = PatientProfile::load(&dir.join("healthy_knee.toml")).expect("knee profile");
    let (mut c, rx) = knee(&patient, Activity::Walking);
    let torque = SPEC.limit_index("torque").expect("torque limit");
    c.apply(
        2,
        Command::Limit(LimitRequest {
            device: 0,
            limit: torque,
            requested: (-20.0, 20.0),
            by: thera_engine::event::Origin::Script,
        }),
    );
    set_mode(&mut c, mode::ASSIST);
    let mut fastest: f64 = 0.0;
    for _ in 0..common::ticks(&KNEE, 20.0) {
        c.tick();
        fastest = fastest.max(tel(&c)[ch::VELOCITY].abs());
        assert!(c.stop_cause().is_none(), "t = {}: {:?}", c.t(), events(&rx));
    }
    assert!(fastest > 250.0, "the shank swung fast: {fastest} deg/s");
}
