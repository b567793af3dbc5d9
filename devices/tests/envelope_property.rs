//! The envelope holds for every device, whatever a protocol asks: random
//! sequences of script requests (modes, motion targets far outside the
//! range, narrowed limits, parameters at their extremes, activities) over
//! random patients (for the ankle, its joint axes anywhere a profile may
//! put them too), each planned as the script host plans it and run
//! through the engine's control loop with the real controller and
//! simulated body, checked tick by tick:
//!
//! - before a stop, every limited channel and every reference is within
//!   the envelope in force (a channel may leave it only in the tick its
//!   stop starts);
//! - every actuator command is within its clamp, stopped or not;
//! - after a stop, no reference is taken from the envelope: it starts
//!   where the device is measured and then moves no faster than the stop
//!   documents (the ankle's yield to the foot, 3 deg/s; the MoonWalker's
//!   way to the centre, 0.5 m/s once the beam's own speed is braked away),
//!   whatever window a protocol narrowed;
//! - after a stop, no load the device applies grows beyond what it was at
//!   the stop or the envelope's edge, whichever is larger (within 5 % and
//!   the sensor's noise: a limb heavier than a narrowed torque limit still
//!   weighs what it weighs). One load is not the device's: a walker caught
//!   by the balance device's mechanical end stops while the drive brakes
//!   with all the force its stop may use, which is allowed only where the
//!   protocol narrowed the force envelope below what holds the walker.
//!
//! CI runs a fixed seed and a few cases per device; a longer run is the
//! benchmark-style job of the README:
//! `THERA_PROPTEST_CASES=1000 THERA_PROPTEST_SEED=11 cargo test --release -p thera-devices --test envelope_property`
//!
//! Seeds 11 to 30 of the longer run pass for every device. Seed 15 found a
//! walker heavier than the model's subject mass (94 kg against the default
//! 75 kg) reaching the mechanical end stops while the session ran: the
//! session's virtual end stops now plan for the heaviest walker of the
//! design range, as the stop's do
//! (`a_heavy_walker_falling_in_the_session_is_held_short_of_the_mechanical_end_stops`).

mod common;

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use thera_devices::balance::controller::force_room;
use thera_devices::balance::walker::END_STOPS;
use thera_devices::SimRegistry;
use thera_engine::capacity::MAX_ARGS;
use thera_engine::control::{Command, ControlLoop};
use thera_engine::device::{Activity, DeviceKind, Registry};
use thera_engine::envelope::Envelope;
use thera_engine::event::Origin;
use thera_engine::event::{LimitRequest, ModeChange, ParamChange, PrimitiveStart};
use thera_engine::patient::PatientProfile;
use thera_engine::spec::{DeviceSpec, LimitKind};
use thera_engine::supervisor::StopCause;

/// One request a protocol could make; numbers are fractions mapped onto the
/// device's own ranges when applied.
#[derive(Debug, Clone)]
enum Op {
    Mode(usize),
    Primitive(usize, [f64; MAX_ARGS]),
    Limit(usize, f64, f64),
    Param(usize, f64),
    Activity(usize),
    Wait(f64),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        2 => (0usize..8).prop_map(Op::Mode),
        4 => (0usize..4, prop::array::uniform4(0.0f64..1.0)).prop_map(|(p, a)| Op::Primitive(p, a)),
        2 => (0usize..16, 0.0f64..1.0, 0.0f64..1.0).prop_map(|(l, a, b)| Op::Limit(l, a, b)),
        // Parameters at either extreme half the time.
        3 => (0usize..32, prop_oneof![Just(0.0), Just(1.0), 0.0f64..1.0]).prop_map(|(p, x)| Op::Param(p, x)),
        1 => (0usize..7).prop_map(Op::Activity),
        4 => (0.05f64..2.0).prop_map(Op::Wait),
    ]
}

/// A patient profile of `kind` with body values drawn inside the ranges the
/// device is specified for (fractions `f`, one per key); for the ankle, the
/// foot's joint axes too, anywhere in the ranges a profile may give them
/// (fractions `axes`).
fn patient(kind: &str, f: &[f64], axes: &[f64]) -> PatientProfile {
    let keys: &[(&str, f64, f64)] = match kind {
        "knee" => &[
            ("mass_kg", 2.5, 6.0),
            ("com_m", 0.18, 0.32),
            ("damping", 0.0, 2.0),
            ("flexion_end_deg", 50.0, 140.0),
            ("end_moment_nm", 1.0, 10.0),
            ("initial_deg", 0.0, 60.0),
            ("strength_nm", 0.0, 40.0),
        ],
        "balance" => &[
            ("mass_kg", 45.0, 110.0),
            ("cop_range_m", 0.02, 0.1),
            ("perturb_per_min", 0.0, 20.0),
            ("perturb_n", 0.0, 80.0),
            ("gain", 0.0, 0.6),
        ],
        "moonwalker" => &[
            ("mass_kg", 45.0, 110.0),
            ("load_kg", 0.0, 20.0),
            ("support_n", 100.0, 300.0),
            ("cadence_spm", 60.0, 120.0),
        ],
        _ => &[
            ("plantar_end_deg", -45.0, -20.0),
            ("dorsi_end_deg", 10.0, 30.0),
            ("inversion_end_deg", -25.0, -8.0),
            ("eversion_end_deg", 8.0, 25.0),
            ("end_moment_nm", 1.0, 6.0),
            ("strength_nm", 0.0, 15.0),
        ],
    };
    let mut text = format!("name = \"random\"\n[{kind}.body]\n");
    for ((k, lo, hi), x) in keys.iter().zip(f.iter().cycle()) {
        text += &format!("{k} = {}\n", lo + (hi - lo) * x);
    }
    if kind == "ankle" {
        text += "[ankle.axes]\n";
        let keys = [
            ("uaj_incline_deg", 0.0, 25.0),
            ("uaj_rotation_deg", -10.0, 25.0),
            ("stj_incline_deg", 20.0, 68.0),
            ("stj_deviation_deg", 4.0, 47.0),
            ("stj_x_m", -0.05, 0.05),
            ("stj_z_m", -0.06, 0.0),
            ("ankle_height_m", 0.04, 0.12),
        ];
        for ((k, lo, hi), x) in keys.iter().zip(axes.iter().cycle()) {
            text += &format!("{k} = {}\n", lo + (hi - lo) * x);
        }
    }
    PatientProfile::parse(&text, None).expect("a profile inside the accepted ranges")
}

/// The reference channels that must stay inside a position limit:
/// (reference channel, limited channel).
fn references(kind: &str) -> &'static [(&'static str, &'static str)] {
    match kind {
        "knee" => &[("reference", "angle")],
        "ankle" => &[("ref_dorsi", "dorsi"), ("ref_eversion", "eversion")],
        "moonwalker" => &[("x_ref", "x")],
        _ => &[],
    }
}

/// The references a stop moves, with the fastest the stop documents for
/// each, and how far from the measured value a stop's first reference may
/// be (the controller's estimate against the recorded channel, one tick
/// of motion).
fn stop_references(kind: &str) -> &'static [(&'static str, &'static str, f64, f64)] {
    use thera_devices::{ankle, moonwalker};
    const ANKLE: f64 = ankle::controller::STOP_YIELD_SPEED;
    const BEAM: f64 = moonwalker::controller::STOP_SPEED;
    match kind {
        "ankle" => &[
            ("ref_dorsi", "dorsi", ANKLE, 1.0),
            ("ref_eversion", "eversion", ANKLE, 1.0),
        ],
        "moonwalker" => &[("x_ref", "x", BEAM, 0.01)],
        _ => &[],
    }
}

/// The limited loads a device applies to the patient, which a stop must
/// not increase, with what "the same load" allows besides 5 %: three
/// standard deviations of the sensor's noise. The MoonWalker's `f_b` is the
/// passive balancer's pull (the body weight it carries), which no stop
/// changes.
fn driven_loads(kind: &str) -> &'static [(&'static str, f64)] {
    match kind {
        "knee" => &[("torque", 0.3)],
        "ankle" => &[("torque_dp", 0.3), ("torque_ie", 0.3)],
        "balance" => &[("force", 6.0)],
        _ => &[],
    }
}

/// Apply `op` as the script host would: modes through `check_mode`,
/// primitives through `plan_primitive` (refusals are skipped, as a script
/// error would end the protocol there), parameters inside their ranges.
fn apply(c: &mut ControlLoop, kind: &'static dyn DeviceKind, op: &Op) -> f64 {
    let spec = kind.spec();
    let snap = c.snapshot();
    let d = &snap.devices[0];
    let tel = &d.telemetry[..spec.telemetry_len()];
    match *op {
        Op::Mode(m) => {
            let m = m % spec.modes.len();
            if kind.check_mode(m, tel).is_ok() {
                c.apply(
                    1,
                    Command::SetMode(ModeChange {
                        device: 0,
                        mode: m,
                        by: Origin::Script,
                    }),
                );
            }
            0.0
        }
        Op::Primitive(p, fr) => {
            let p = p % spec.primitives.len().max(1);
            let Some(prim) = spec.primitives.get(p) else {
                return 0.0;
            };
            if !prim.modes.contains(&spec.modes[d.mode].name) {
                return 0.0;
            }
            let mut args = [0.0; MAX_ARGS];
            for (k, name) in prim.args.iter().enumerate() {
                // Durations up to 3 s; anything else anywhere in ±150 (far
                // outside every envelope: the planning must clamp it).
                args[k] = if name.ends_with("_s") {
                    3.0 * fr[k]
                } else {
                    -150.0 + 300.0 * fr[k]
                };
            }
            let n = prim.args.len();
            match kind.plan_primitive(p, &mut args[..n], &d.params, tel, &d.envelope) {
                Ok(_) => {
                    c.apply(
                        1,
                        Command::Primitive(PrimitiveStart {
                            device: 0,
                            primitive: p,
                            args,
                            n,
                        }),
                    );
                    kind.primitive_duration(p, &args[..n])
                }
                Err(_) => 0.0,
            }
        }
        Op::Limit(l, a, b) => {
            let l = l % spec.limits.len();
            let (lo, hi) = d.envelope.limit(l);
            let (a, b) = (a.min(b), a.max(b));
            let (min, max) = if spec.limits[l].kind == LimitKind::Load {
                // A load envelope keeps the unloaded state inside it (one
                // that does not is a protocol stopped at its first tick):
                // each edge at least a fifth of the way out.
                (lo * (0.2 + 0.8 * (1.0 - a)), hi * (0.2 + 0.8 * b))
            } else {
                (lo + (hi - lo) * a * 0.5, hi - (hi - lo) * (1.0 - b) * 0.5)
            };
            c.apply(
                1,
                Command::Limit(LimitRequest {
                    device: 0,
                    limit: l,
                    requested: (min, max),
                    by: Origin::Script,
                }),
            );
            0.0
        }
        Op::Param(i, x) => {
            if spec.params.is_empty() {
                return 0.0;
            }
            let i = i % spec.params.len();
            let ps = &spec.params[i];
            c.apply(
                1,
                Command::SetParam(ParamChange {
                    device: 0,
                    param: i,
                    value: ps.min + (ps.max - ps.min) * x,
                    by: Origin::Script,
                }),
            );
            0.0
        }
        Op::Activity(a) => {
            c.apply(
                1,
                Command::Activity(Activity::ALL[a % Activity::ALL.len()].0),
            );
            0.0
        }
        Op::Wait(s) => s,
    }
}

/// A walker whom the drive could not stop, caught by the balance device's
/// mechanical end stops: the pelvis on a bumper while the drive brakes it
/// towards the centre with all the force its stop may use within the
/// envelope. The force sensor then carries the bumper's force, which no
/// command applies; everywhere else the drive's load is checked.
fn caught_by_bumpers(spec: &DeviceSpec, tel: &[f64], envelope: &Envelope) -> bool {
    if spec.kind != "balance" {
        return false;
    }
    let (x, v) = (tel[0], tel[1]);
    let cmd = tel[spec.channels.len()];
    let (room_lo, room_hi) = force_room(envelope);
    let m = envelope.actuator_max(0);
    // Never pushing outwards; braking with all it may while the walker
    // still moves outwards (on the rebound the bumper pushes alone).
    if x >= END_STOPS.hi {
        cmd <= 0.0 && (v <= 0.0 || cmd <= room_lo.max(-m) + 1e-6)
    } else if x <= END_STOPS.lo {
        cmd >= 0.0 && (v >= 0.0 || cmd >= room_hi.min(m) - 1e-6)
    } else {
        false
    }
}

/// Tolerance for comparing a recorded value with its bound.
const EPS: f64 = 1e-9;

struct Checker {
    spec: &'static DeviceSpec,
    loads: &'static [(&'static str, f64)],
    refs: Vec<(usize, usize)>,
    /// Per Load limit, once stopped: the largest load allowed from now on
    /// on either side (negative, positive).
    load_cap: Vec<Option<(f64, f64)>>,
    /// The actuators' clamps in force when this tick's commands were
    /// applied (the envelope before the tick: a change made during a tick
    /// holds from the next one).
    clamps: Vec<f64>,
    /// Per stop reference (column, measured column, documented speed,
    /// first tolerance): its value last tick once stopped, and the fastest
    /// it may move (the documented speed, or the device's own speed at the
    /// stop, if faster, for a reference that brakes it).
    stop_refs: Vec<(usize, usize, f64, f64)>,
    stop_ref_last: Vec<Option<(f64, f64)>>,
}

impl Checker {
    fn new(kind: &'static str, spec: &'static DeviceSpec) -> Checker {
        let refs = references(kind)
            .iter()
            .map(|(r, l)| {
                (
                    spec.channel_index(r).expect("reference channel"),
                    spec.limit_index(l).expect("limited channel"),
                )
            })
            .collect();
        Checker {
            spec,
            loads: driven_loads(kind),
            refs,
            load_cap: vec![None; spec.limits.len()],
            clamps: spec.actuators.iter().map(|a| a.max).collect(),
            stop_refs: stop_references(kind)
                .iter()
                .map(|(r, m, v, tol)| {
                    (
                        spec.channel_index(r).expect("reference channel"),
                        spec.channel_index(m).expect("measured channel"),
                        *v,
                        *tol,
                    )
                })
                .collect(),
            stop_ref_last: vec![None; stop_references(kind).len()],
        }
    }

    /// Check the tick just run.
    fn tick(&mut self, c: &ControlLoop) -> Result<(), TestCaseError> {
        let snap = c.snapshot();
        let d = &snap.devices[0];
        let spec = self.spec;
        let tel = &d.telemetry;
        let stopped = d.stop.is_some();
        let t = snap.t;
        for (i, a) in spec.actuators.iter().enumerate() {
            let cmd = tel[spec.channels.len() + i];
            let max = self.clamps[i];
            prop_assert!(
                cmd.is_finite() && cmd.abs() <= max + EPS,
                "t={t}: {} = {cmd} past its clamp {max}",
                a.name
            );
            self.clamps[i] = d.envelope.actuator_max(i);
        }
        if !stopped {
            for (i, l) in spec.limits.iter().enumerate() {
                let Some(ch) = spec.channel_index(l.channel) else {
                    continue;
                };
                let (lo, hi) = d.envelope.limit(i);
                let v = tel[ch];
                prop_assert!(
                    v >= lo - EPS && v <= hi + EPS,
                    "t={t}: {} = {v} outside {lo} .. {hi} without a stop",
                    l.channel
                );
            }
            for &(r, l) in &self.refs {
                let (lo, hi) = d.envelope.limit(l);
                let v = tel[r];
                prop_assert!(
                    v >= lo - EPS && v <= hi + EPS,
                    "t={t}: reference {} = {v} outside {lo} .. {hi}",
                    spec.telemetry_column(r).0
                );
            }
        } else {
            let dt = c.dt();
            for (k, &(r, m, speed, tol)) in self.stop_refs.iter().enumerate() {
                let (v, x) = (tel[r], tel[m]);
                match self.stop_ref_last[k] {
                    None => {
                        prop_assert!(
                            (v - x).abs() <= tol,
                            "t={t}: the stop's first {} = {v}, where {} is {x}",
                            spec.telemetry_column(r).0,
                            spec.telemetry_column(m).0
                        );
                        // Braking the device's own speed down to the stop's.
                        let own = spec
                            .channel_index("v")
                            .filter(|_| spec.kind == "moonwalker")
                            .map_or(0.0, |c| tel[c].abs());
                        self.stop_ref_last[k] = Some((v, speed.max(own)));
                    }
                    Some((last, fastest)) => {
                        prop_assert!(
                            (v - last).abs() <= fastest * dt * 1.05 + EPS,
                            "t={t}: {} moved {} in a tick after the stop (at most {fastest}/s)",
                            spec.telemetry_column(r).0,
                            v - last
                        );
                        self.stop_ref_last[k] = Some((v, fastest));
                    }
                }
            }
            for (i, l) in spec.limits.iter().enumerate() {
                let Some(&(_, noise)) = self.loads.iter().find(|(c, _)| *c == l.channel) else {
                    continue;
                };
                let Some(ch) = spec.channel_index(l.channel) else {
                    continue;
                };
                let v = tel[ch];
                let (lo, hi) = d.envelope.limit(i);
                // On each side: the load at the stop, or the envelope's
                // edge, whichever is further out.
                let (cap_lo, cap_hi) = *self.load_cap[i]
                    .get_or_insert((v.min(lo) * 1.05 - noise, v.max(hi) * 1.05 + noise));
                if caught_by_bumpers(spec, tel, &d.envelope) {
                    // Only where a protocol narrowed the force below what
                    // holds the walker: with the drive's full range the
                    // virtual end stops stop every walker first.
                    prop_assert!(
                        (lo, hi) != (l.hw_min, l.hw_max),
                        "t={t}: the walker reached the mechanical end stops ({} N) with the full force envelope",
                        v
                    );
                    continue;
                }
                prop_assert!(
                    v >= cap_lo && v <= cap_hi,
                    "t={t}: {} grew to {v} after the stop (allowed {cap_lo} .. {cap_hi})",
                    l.channel
                );
            }
        }
        Ok(())
    }
}

fn run_case(
    kind: &'static dyn DeviceKind,
    (body, axes): (&[f64], &[f64]),
    seed: u64,
    ops: &[Op],
) -> Result<(), TestCaseError> {
    let spec = kind.spec();
    let p = patient(spec.kind, body, axes);
    let parts = SimRegistry
        .build_simulated(spec.kind, &p, seed)
        .expect("a simulated device");
    let (mut c, _rx) = common::rig(kind, parts.controller, parts.plant);
    let mut check = Checker::new(spec.kind, spec);
    let mut run = |c: &mut ControlLoop, secs: f64| -> Result<(), TestCaseError> {
        for _ in 0..(secs * 1000.0).round() as usize {
            c.tick();
            check.tick(c)?;
        }
        Ok(())
    };
    for op in ops {
        let busy = apply(&mut c, kind, op);
        // A blocking primitive runs to its end (as `move_to` blocks), then
        // a little more.
        run(&mut c, busy.min(4.0) + 0.02)?;
    }
    if c.stop_cause().is_none() {
        c.latch_all(StopCause::Operator);
    }
    run(&mut c, spec.stop.record_max_s())
}

fn runner(salt: u8) -> TestRunner {
    let cases = std::env::var("THERA_PROPTEST_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(48);
    let seed: u8 = std::env::var("THERA_PROPTEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let config = Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    };
    let mut key = [seed; 32];
    key[0] = salt;
    TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &key))
}

fn envelope_holds(kind: &'static dyn DeviceKind, salt: u8) {
    // The ankle's axes are drawn last, and only for the ankle: the other
    // devices' cases stay those of their seed.
    let fractions = || prop::collection::vec(0.0f64..1.0, 7);
    let cases = (fractions(), 0u64..1000, prop::collection::vec(op(), 1..10));
    let strategy = if kind.spec().kind == "ankle" {
        (cases, fractions())
            .prop_map(|((body, seed, ops), axes)| (body, seed, ops, axes))
            .boxed()
    } else {
        cases
            .prop_map(|(body, seed, ops)| (body, seed, ops, Vec::new()))
            .boxed()
    };
    let result = runner(salt).run(&strategy, |(body, seed, ops, axes)| {
        run_case(kind, (&body, &axes), seed, &ops)
    });
    if let Err(e) = result {
        panic!("{}: {e}", kind.spec().kind);
    }
}

#[test]
fn the_knee_envelope_holds_whatever_the_protocol_asks() {
    envelope_holds(&thera_devices::knee::KNEE, 1);
}

#[test]
fn the_balance_envelope_holds_whatever_the_protocol_asks() {
    envelope_holds(&thera_devices::balance::BALANCE, 2);
}

#[test]
fn the_moonwalker_envelope_holds_whatever_the_protocol_asks() {
    envelope_holds(&thera_devices::moonwalker::MOONWALKER, 3);
}

#[test]
fn the_ankle_envelope_holds_whatever_the_protocol_asks() {
    envelope_holds(&thera_devices::ankle::ANKLE, 4);
}
