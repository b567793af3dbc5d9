//! Safety requirements of the supervisor (SAFE-001 … SAFE-013, see
//! `thera_engine::supervisor`), each proved against a mock device whose
//! sensors and commands the test controls. Every test names its ID.

// The mock's helpers are not `#[test]` functions; unwrap on its test-only
// mutex is fine there.
#![allow(clippy::unwrap_used)]

use crossbeam::channel::{unbounded, Receiver};
use thera_engine::control::{Command, ControlLoop, Slot};
use thera_engine::device::{
    Activity, Controller, DeviceError, DeviceKind, PlanNote, Plant, PlantFault, SenseStatus,
    SummaryItem, TickIo,
};
use thera_engine::envelope::Envelope;
use thera_engine::event::{
    EventKind, LimitRequest, ModeChange, Origin, ParamChange, PrimitiveStart,
};
use thera_engine::rows::{RecordMsg, RowPool};
use thera_engine::spec::*;
use thera_engine::supervisor::{Fault, StopCause};

const MOCK_SPEC: DeviceSpec = DeviceSpec {
    kind: "mock",
    doc: "test device",
    control_rate_hz: 1000.0,
    modes: &[
        ModeSpec {
            name: "run",
            doc: "",
        },
        ModeSpec {
            name: "other",
            doc: "",
        },
    ],
    params: &[ParamSpec {
        name: "gain",
        unit: "",
        min: 0.0,
        max: 10.0,
        default: 1.0,
        live: true,
        doc: "not read by the mock controller",
    }],
    channels: &[
        ChannelSpec {
            name: "angle",
            unit: "deg",
            decimals: 3,
            doc: "",
        },
        ChannelSpec {
            name: "speed",
            unit: "deg/s",
            decimals: 3,
            doc: "",
        },
        ChannelSpec {
            name: "load",
            unit: "Nm",
            decimals: 3,
            doc: "",
        },
        ChannelSpec {
            name: "effort",
            unit: "1",
            decimals: 3,
            doc: "a computed channel without a limit",
        },
    ],
    limits: &[
        LimitSpec {
            channel: "angle",
            kind: LimitKind::Position,
            hw_min: 0.0,
            hw_max: 90.0,
            doc: "",
        },
        LimitSpec {
            channel: "speed",
            kind: LimitKind::Speed,
            hw_min: -100.0,
            hw_max: 100.0,
            doc: "",
        },
        LimitSpec {
            channel: "load",
            kind: LimitKind::Load,
            hw_min: -20.0,
            hw_max: 20.0,
            doc: "",
        },
    ],
    actuators: &[ActuatorSpec {
        name: "torque",
        unit: "Nm",
        max: 40.0,
        doc: "",
    }],
    primitives: &[PrimitiveSpec {
        name: "go",
        args: &["x"],
        modes: &["run"],
        doc: "",
        tracking: &[],
        tolerance: 0.0,
        speed_param: None,
    }],
    stop: StopSpec {
        doc: "ramp to zero in 50 ms; safe once the speed is at most 1 deg/s and the torque at most 5 Nm for 20 ms",
        bound_s: 0.05,
        settle_s: 0.02,
        rest: &[
            RestSpec {
                channel: "speed",
                max: 1.0,
            },
            RestSpec {
                channel: "torque",
                max: 5.0,
            },
        ],
        park: None,
    },
    monitor: &["angle", "load"],
};

/// The mock's script-side checks; `panics` makes `check_mode` panic, as a
/// bug in a device kind would, on the script thread.
static MOCK: DeviceSpec = MOCK_SPEC;
/// The mock at half the rate, as another kind.
static MOCK_500: DeviceSpec = DeviceSpec {
    kind: "mock500",
    control_rate_hz: 500.0,
    ..MOCK_SPEC
};

struct MockKind {
    panics: bool,
    spec: &'static DeviceSpec,
    /// Its controller panics in `update` from this session time on, s
    /// (a bug on the control thread), and in its stop too if `.1`.
    ctl_panics: Option<(f64, bool)>,
}
impl DeviceKind for MockKind {
    fn spec(&self) -> &'static DeviceSpec {
        self.spec
    }
    fn check_mode(&self, _mode: usize, _telemetry: &[f64]) -> Result<(), DeviceError> {
        assert!(!self.panics, "a bug in a device kind's mode check");
        Ok(())
    }
    fn plan_primitive(
        &self,
        _: usize,
        _: &mut [f64],
        _: &[f64],
        _: &[f64],
        _: &Envelope,
    ) -> Result<Vec<PlanNote>, DeviceError> {
        Ok(vec![])
    }
    fn primitive_duration(&self, _: usize, _: &[f64]) -> f64 {
        0.0
    }
}
static MOCK_KIND: MockKind = MockKind {
    panics: false,
    spec: &MOCK,
    ctl_panics: None,
};
static PANICKY_KIND: MockKind = MockKind {
    panics: true,
    spec: &MOCK,
    ctl_panics: None,
};
static MOCK_500_KIND: MockKind = MockKind {
    panics: false,
    spec: &MOCK_500,
    ctl_panics: None,
};
/// The mock with more limits than the engine's arrays hold.
static MOCK_MANY_LIMITS: DeviceSpec = DeviceSpec {
    kind: "mockwide",
    limits: &[MOCK_SPEC.limits[0]; thera_engine::capacity::MAX_LIMITS + 1],
    ..MOCK_SPEC
};
static MANY_LIMITS_KIND: MockKind = MockKind {
    panics: false,
    spec: &MOCK_MANY_LIMITS,
    ctl_panics: None,
};
/// The mock whose controller panics on the control thread at 0.3 s.
static TICK_PANIC_KIND: MockKind = MockKind {
    panics: false,
    spec: &MOCK,
    ctl_panics: Some((0.3, false)),
};
/// The mock whose controller panics at 0.3 s, and again in its stop.
static STOP_PANIC_KIND: MockKind = MockKind {
    panics: false,
    spec: &MOCK,
    ctl_panics: Some((0.3, true)),
};

/// angle, speed, load, stale, fault
type Readings = (f64, f64, f64, bool, bool);

/// What the test makes the sensors read, shared with the plant.
#[derive(Clone, Default)]
struct Script {
    angle: std::sync::Arc<std::sync::Mutex<Readings>>,
    applied: std::sync::Arc<std::sync::Mutex<Vec<f64>>>,
}

struct MockPlant {
    s: Script,
    seq: u64,
}
impl Plant for MockPlant {
    fn sensor_names(&self) -> &'static [&'static str] {
        &["angle", "speed", "load"]
    }
    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        let (a, v, l, stale, fault) = *self.s.angle.lock().unwrap();
        out[0] = a;
        out[1] = v;
        out[2] = l;
        if !stale {
            self.seq += 1;
        }
        SenseStatus {
            sample_seq: self.seq,
            fault: fault.then_some(PlantFault {
                code: 7,
                what: "driver error",
            }),
        }
    }
    fn actuate(&mut self, c: &[f64], _dt: f64) {
        self.s.applied.lock().unwrap().push(c[0]);
    }
    fn set_activity(&mut self, _: Activity) {}
    fn is_simulated(&self) -> bool {
        true
    }
}

/// Commands `want` torque; its stop ramps linearly to zero over 50 ms (or
/// never, if `stubborn`). Its computed `effort` channel (no limit on it)
/// turns NaN from `nan_effort_at` s on, while every sensor stays finite.
struct MockCtl {
    want: f64,
    stubborn: bool,
    at_stop: Option<f64>,
    nan_effort_at: Option<f64>,
    panics: Option<(f64, bool)>,
}
impl Controller for MockCtl {
    fn set_mode(&mut self, _: usize, _: &[f64]) {}
    fn start_primitive(&mut self, _: usize, _: &[f64], _: &[f64]) {}
    fn busy(&self) -> bool {
        false
    }
    fn update(&mut self, io: &mut TickIo<'_>) {
        if let Some((at, _)) = self.panics {
            assert!(io.t < at, "a bug in the controller's update");
        }
        io.telemetry[..3].copy_from_slice(&io.sensors[..3]);
        io.telemetry[3] = match self.nan_effort_at {
            Some(at) if io.t >= at => f64::NAN,
            _ => 0.5,
        };
        io.command[0] = self.want;
    }
    fn protective_stop(&mut self, io: &mut TickIo<'_>, since: f64) {
        if let Some((_, in_stop)) = self.panics {
            assert!(!in_stop, "a bug in the controller's stop");
        }
        io.telemetry[..3].copy_from_slice(&io.sensors[..3]);
        io.telemetry[3] = 0.0;
        if self.stubborn {
            io.command[0] = 10.0;
            return;
        }
        let t0 = *self.at_stop.get_or_insert(self.want);
        io.command[0] = t0 * (1.0 - since / 0.05).max(0.0);
    }
    fn summary(&self) -> Vec<SummaryItem> {
        vec![]
    }
    fn metrics(&self) -> Vec<thera_engine::device::Metric> {
        vec![]
    }
}

fn rig(n: usize, want: f64, stubborn: bool) -> (ControlLoop, Vec<Script>, Receiver<RecordMsg>) {
    let (tx, rx) = unbounded();
    let mut scripts = Vec::new();
    let mut slots = Vec::new();
    for i in 0..n {
        let s = Script::default();
        *s.angle.lock().unwrap() = (45.0, 0.0, 0.0, false, false);
        slots.push(Slot::new(
            format!("mock{i}"),
            &MOCK_KIND,
            Box::new(MockCtl {
                want,
                stubborn,
                at_stop: None,
                nan_effort_at: None,
                panics: None,
            }),
            Box::new(MockPlant {
                s: s.clone(),
                seq: 0,
            }),
            Envelope::hardware(&MOCK),
        ));
        scripts.push(s);
    }
    (
        ControlLoop::new(
            slots,
            1000.0,
            10,
            (tx, RowPool::new(n * MOCK.telemetry_len(), 25, 2)),
            true,
            3600.0,
        ),
        scripts,
        rx,
    )
}

/// One mock device with controller `ctl` at 45 deg, in a virtual-time loop
/// that stops the session after `max_s` seconds.
fn one_mock(ctl: MockCtl, max_s: f64) -> (ControlLoop, Receiver<RecordMsg>) {
    let (tx, rx) = unbounded();
    let st = Script::default();
    *st.angle.lock().unwrap() = (45.0, 0.0, 0.0, false, false);
    let slot = Slot::new(
        "m".into(),
        &MOCK_KIND,
        Box::new(ctl),
        Box::new(MockPlant { s: st, seq: 0 }),
        Envelope::hardware(&MOCK),
    );
    let c = ControlLoop::new(
        vec![slot],
        1000.0,
        10,
        (tx, RowPool::new(MOCK.telemetry_len(), 25, 2)),
        true,
        max_s,
    );
    (c, rx)
}

fn events(rx: &Receiver<RecordMsg>) -> Vec<EventKind> {
    rx.try_iter()
        .filter_map(|m| match m {
            RecordMsg::Event(e) => Some(e.kind),
            _ => None,
        })
        .collect()
}

fn stop_fault(c: &ControlLoop) -> Option<Fault> {
    match c.stop_cause() {
        Some(StopCause::Fault { fault, .. }) => Some(fault),
        _ => None,
    }
}

#[test]
fn safe_001_commands_are_clamped_to_the_envelope() {
    let (mut c, s, rx) = rig(1, 100.0, false);
    c.tick();
    assert_eq!(*s[0].applied.lock().unwrap().last().unwrap(), 40.0);
    let ev = events(&rx);
    assert!(ev.iter().any(|e| matches!(e, EventKind::CommandClamp { requested, applied, .. } if *requested == 100.0 && *applied == 40.0)));
    assert!(c.stop_cause().is_none(), "clamping alone is not a breach");
}

#[test]
fn safe_002_position_outside_rom_stops_in_the_same_tick() {
    let (mut c, s, rx) = rig(1, 30.0, false);
    c.tick();
    s[0].angle.lock().unwrap().0 = 91.0;
    c.tick();
    assert!(matches!(
        stop_fault(&c),
        Some(Fault::OutOfEnvelope { limit: 0, .. })
    ));
    // The command of the breach tick is already the stop's (ramp starts at 30 → 30·(1-0)).
    let ev = events(&rx);
    assert!(ev.iter().any(|e| matches!(e, EventKind::StopBegin { .. })));
}

#[test]
fn safe_003_speed_outside_envelope_stops() {
    let (mut c, s, _rx) = rig(1, 0.0, false);
    s[0].angle.lock().unwrap().1 = -150.0;
    c.tick();
    assert!(matches!(
        stop_fault(&c),
        Some(Fault::OutOfEnvelope {
            limit: 1,
            kind: LimitKind::Speed,
            ..
        })
    ));
}

#[test]
fn safe_004_load_outside_envelope_stops() {
    let (mut c, s, _rx) = rig(1, 0.0, false);
    s[0].angle.lock().unwrap().2 = 25.0;
    c.tick();
    assert!(matches!(
        stop_fault(&c),
        Some(Fault::OutOfEnvelope {
            limit: 2,
            kind: LimitKind::Load,
            ..
        })
    ));
}

#[test]
fn safe_005_non_finite_sensor_stops_within_one_tick() {
    let (mut c, s, _rx) = rig(1, 20.0, false);
    c.tick();
    s[0].angle.lock().unwrap().0 = f64::NAN;
    c.tick();
    assert!(matches!(
        stop_fault(&c),
        Some(Fault::NonFiniteSensor { sensor: 0 })
    ));
}

/// Contract 4 beyond the listed breaches: a non-finite value in any
/// telemetry channel, limited or not, starts the protective stop in that
/// tick, recorded with the channel.
#[test]
fn non_finite_telemetry_in_an_unlimited_channel_stops_in_that_tick() {
    let (mut c, rx) = one_mock(
        MockCtl {
            want: 1.0,
            stubborn: false,
            at_stop: None,
            nan_effort_at: Some(0.0105),
            panics: None,
        },
        10.0,
    );
    for _ in 0..11 {
        c.tick();
    }
    assert!(c.stop_cause().is_none(), "finite until 10.5 ms");
    c.tick();
    assert_eq!(
        stop_fault(&c),
        Some(Fault::NonFiniteTelemetry { channel: 3 }),
        "stopped in the tick the channel turned NaN"
    );
    // The stop began in that tick (tick 11, 11 ms).
    let stop = c.snapshot().devices[0].stop.expect("stop state");
    assert!((stop.t0 - 0.011).abs() < 1e-12, "{}", stop.t0);
    assert!(events(&rx).iter().any(|e| matches!(
        e,
        EventKind::Safety {
            fault: Fault::NonFiniteTelemetry { channel: 3 },
            ..
        }
    )));
}

#[test]
fn safe_006_stale_sensor_stops() {
    let (mut c, s, _rx) = rig(1, 0.0, false);
    c.tick();
    s[0].angle.lock().unwrap().3 = true;
    for _ in 0..thera_engine::supervisor::stale_ticks(1e-3) - 1 {
        c.tick();
        assert!(c.stop_cause().is_none());
    }
    c.tick();
    assert!(matches!(stop_fault(&c), Some(Fault::StaleSensor { .. })));
}

/// The first safety event recorded, in words and as its `tripped` field.
fn safety_description(
    rx: &Receiver<RecordMsg>,
) -> (thera_engine::event::Description, serde_json::Value) {
    let devices = thera_engine::spec::SessionDevices {
        devices: vec![("mock0".into(), &MOCK)],
    };
    let ev = events(rx);
    let safety = ev
        .iter()
        .find(|e| matches!(e, EventKind::Safety { .. }))
        .expect("a safety event");
    let d = devices.describe(safety);
    let tripped = d
        .fields
        .iter()
        .find(|(k, _)| *k == "tripped")
        .expect("what tripped it")
        .1
        .clone();
    (d, tripped)
}

/// A stale sample explains itself: its age in ticks and in session time,
/// and in real time how late the loop woke meanwhile — on time, it is the
/// sensor's silence; late, the host's timing — recorded in the event.
#[test]
fn safe_006_a_stale_sensor_says_how_late_the_loop_woke_meanwhile() {
    for (late_ns, late_us, says) in [
        (None, None, None),
        (
            Some(20_000),
            Some(20.0),
            Some("woke on time meanwhile (at most 0.020 ms late): the sensor's own silence"),
        ),
        (
            Some(4_500_000),
            Some(4500.0),
            Some("woke up to 4.5 ms late meanwhile: the host's timing"),
        ),
    ] {
        let (mut c, s, rx) = rig(1, 0.0, false);
        c.tick();
        s[0].angle.lock().unwrap().3 = true;
        for k in 0..thera_engine::supervisor::stale_ticks(1e-3) {
            if let Some(ns) = late_ns {
                // One late wake-up among on-time ones.
                c.note_wake_lateness(if k == 4 { ns } else { 1_000 });
            }
            c.tick();
        }
        let f = stop_fault(&c).unwrap();
        assert_eq!(
            f,
            Fault::StaleSensor {
                ticks: thera_engine::supervisor::stale_ticks(1e-3),
                wake_late_max_us: late_us,
            }
        );
        let (d, tripped) = safety_description(&rx);
        assert_eq!(tripped["ticks"], 10, "{tripped}");
        assert_eq!(tripped["session_s"], 0.01, "{tripped}");
        assert_eq!(tripped["wake_late_max_us"].as_f64(), late_us, "{tripped}");
        assert!(
            d.text
                .contains("no new sensor sample for 10 ticks (10 ms of session time)"),
            "{}",
            d.text
        );
        match says {
            Some(w) => assert!(d.text.contains(w), "{}", d.text),
            None => assert!(!d.text.contains("woke"), "{}", d.text),
        }
    }
}

/// A breach records the channel, its value and the limits in force.
#[test]
fn a_breach_records_the_channel_its_value_and_the_limits() {
    let (mut c, s, rx) = rig(1, 0.0, false);
    c.tick();
    s[0].angle.lock().unwrap().0 = 500.0;
    c.tick();
    let (_, tripped) = safety_description(&rx);
    assert_eq!(tripped["value"], 500.0, "{tripped}");
    assert!(tripped["channel"].is_string(), "{tripped}");
    assert!(
        tripped["min"].as_f64().unwrap() < tripped["max"].as_f64().unwrap(),
        "{tripped}"
    );
}

#[test]
fn safe_007_plant_fault_stops() {
    let (mut c, s, _rx) = rig(1, 0.0, false);
    s[0].angle.lock().unwrap().4 = true;
    c.tick();
    assert!(matches!(stop_fault(&c), Some(Fault::Plant { code: 7, .. })));
}

#[test]
fn safe_008_non_finite_command_is_zeroed_and_stops() {
    let (mut c, s, _rx) = rig(1, f64::NAN, false);
    c.tick();
    assert_eq!(*s[0].applied.lock().unwrap().last().unwrap(), 0.0);
    assert!(matches!(
        stop_fault(&c),
        Some(Fault::NonFiniteCommand { actuator: 0 })
    ));
}

#[test]
fn safe_009_stop_is_latched_and_later_requests_are_ignored() {
    let (mut c, s, rx) = rig(1, 10.0, false);
    c.apply(1, Command::Stop(StopCause::Operator));
    for _ in 0..200 {
        c.tick();
    }
    c.apply(
        2,
        Command::SetMode(ModeChange {
            device: 0,
            mode: 1,
            by: Origin::Script,
        }),
    );
    c.apply(
        3,
        Command::Primitive(PrimitiveStart {
            device: 0,
            primitive: 0,
            args: [1.0; 4],
            n: 1,
        }),
    );
    c.apply(4, Command::Stop(StopCause::Completed));
    c.tick();
    assert_eq!(
        c.stop_cause(),
        Some(StopCause::Operator),
        "the first cause stays"
    );
    assert_eq!(
        c.snapshot().devices[0].mode,
        0,
        "mode unchanged after the stop"
    );
    assert_eq!(*s[0].applied.lock().unwrap().last().unwrap(), 0.0);
    let ev = events(&rx);
    assert_eq!(
        ev.iter()
            .filter(|e| matches!(e, EventKind::IgnoredAfterStop { .. }))
            .count(),
        2
    );
}

/// The recorded `stop_reached` (after, bound), if any.
fn stop_reached(ev: &[EventKind]) -> Option<(f64, f64)> {
    ev.iter().find_map(|e| match e {
        EventKind::StopReached {
            after_s, bound_s, ..
        } => Some((*after_s, *bound_s)),
        _ => None,
    })
}

fn bound_exceeded(ev: &[EventKind]) -> bool {
    ev.iter().any(|e| {
        matches!(
            e,
            EventKind::Safety {
                fault: Fault::StopBoundExceeded { .. },
                ..
            }
        )
    })
}

#[test]
fn safe_010_safe_state_within_bound_is_recorded() {
    let (mut c, s, rx) = rig(1, 30.0, false);
    c.tick();
    c.latch_all(StopCause::Operator);
    for _ in 0..100 {
        c.tick();
    }
    let applied = s[0].applied.lock().unwrap().clone();
    assert_eq!(*applied.last().unwrap(), 0.0);
    let ev = events(&rx);
    let (after, bound) = stop_reached(&ev).expect("stop_reached recorded");
    // The command (30 Nm ramped to zero over 50 ms) is within the 5 Nm of
    // the safe state from 41.7 ms on, the speed reads 0 throughout.
    assert!((after - 0.042).abs() < 1.5e-3, "{after}");
    assert!(after <= bound + 1e-9, "{after}");
    assert!(!bound_exceeded(&ev));
    assert!(c.all_safe());
}

#[test]
fn safe_010_the_safe_state_is_decided_from_the_measured_state() {
    // The controller brings its command to zero within 50 ms, but the
    // device is measured moving at 74 deg/s: the safe state is not reached,
    // whatever time has passed, and missing the bound is recorded.
    let (mut c, s, rx) = rig(1, 30.0, false);
    s[0].angle.lock().unwrap().1 = 74.0;
    c.tick();
    c.latch_all(StopCause::Operator);
    for _ in 0..300 {
        c.tick();
    }
    let ev = events(&rx);
    assert_eq!(stop_reached(&ev), None, "not at rest: not safe");
    assert!(!c.all_safe());
    assert!(bound_exceeded(&ev), "the missed bound is a recorded fault");
    // Once the measured speed comes to rest, the safe state is reached then
    // (late), after the settling interval.
    s[0].angle.lock().unwrap().1 = 0.0;
    for _ in 0..10 {
        c.tick();
    }
    assert_eq!(stop_reached(&events(&rx)), None, "still settling");
    for _ in 0..15 {
        c.tick();
    }
    let (after, _) = stop_reached(&events(&rx)).expect("reached once at rest");
    assert!((after - 0.301).abs() < 1.5e-3, "{after}");
    assert!(c.all_safe());
}

#[test]
fn safe_010_the_rest_must_hold_for_the_settling_interval() {
    // At rest for 10 ms, a movement, then at rest: the safe state is
    // reached at the start of the interval that lasted, not the first one.
    let (mut c, s, rx) = rig(1, 0.0, false);
    c.tick();
    c.latch_all(StopCause::Operator);
    for _ in 0..10 {
        c.tick();
    }
    s[0].angle.lock().unwrap().1 = 3.0;
    c.tick();
    s[0].angle.lock().unwrap().1 = 0.0;
    for _ in 0..40 {
        c.tick();
    }
    let (after, _) = stop_reached(&events(&rx)).expect("reached");
    assert!((after - 0.011).abs() < 1e-6, "{after}");
    // A non-finite speed is never at rest.
    let (mut c, s, rx) = rig(1, 0.0, false);
    c.latch_all(StopCause::Operator);
    s[0].angle.lock().unwrap().1 = f64::NAN;
    for _ in 0..100 {
        c.tick();
    }
    assert_eq!(stop_reached(&events(&rx)), None);
}

#[test]
fn safe_010_bound_overrun_is_a_fault_and_holds_commands_to_the_safe_limit() {
    // A stubborn stop keeps commanding 10 Nm, above the 5 Nm of the safe
    // state: the bound is missed, recorded, and from then on the command is
    // held to 5 Nm by the clamp (recorded too).
    let (mut c, s, rx) = rig(1, 30.0, true);
    c.latch_all(StopCause::Operator);
    for _ in 0..100 {
        c.tick();
    }
    let applied = s[0].applied.lock().unwrap().clone();
    assert_eq!(
        applied[10], 10.0,
        "within the bound: the stop's own command"
    );
    assert_eq!(*applied.last().unwrap(), 5.0);
    let ev = events(&rx);
    assert!(bound_exceeded(&ev));
    assert!(ev.iter().any(|e| matches!(
        e,
        EventKind::CommandClamp {
            requested, applied, ..
        } if *requested == 10.0 && *applied == 5.0
    )));
    // Held at 5 Nm with the speed at rest, the state is then safe.
    let (after, bound) = stop_reached(&ev).expect("reached under the held limit");
    assert!(after > bound, "{after}");
}

#[test]
fn safe_011_envelope_only_narrows() {
    let mut e = Envelope::hardware(&MOCK);
    assert_eq!(e.narrow(0, -50.0, 60.0).unwrap(), (0.0, 60.0));
    assert_eq!(e.narrow(0, 10.0, 200.0).unwrap(), (10.0, 60.0));
    assert!(
        e.narrow(0, 70.0, 80.0).is_err(),
        "disjoint ranges are refused"
    );
    assert!(e.narrow(0, f64::NAN, 80.0).is_err());
    assert!(e.narrow(0, 50.0, 40.0).is_err());
    assert_eq!(
        e.limit(0),
        (10.0, 60.0),
        "refusals leave the envelope as it was"
    );
    // Through the control loop: a script's wider request does not widen.
    let (mut c, s, _rx) = rig(1, 0.0, false);
    c.apply(
        1,
        Command::Limit(LimitRequest {
            device: 0,
            limit: 0,
            requested: (0.0, 50.0),
            by: Origin::Script,
        }),
    );
    c.apply(
        2,
        Command::Limit(LimitRequest {
            device: 0,
            limit: 0,
            requested: (-10.0, 80.0),
            by: Origin::Script,
        }),
    );
    s[0].angle.lock().unwrap().0 = 55.0;
    c.tick();
    assert!(
        matches!(stop_fault(&c), Some(Fault::OutOfEnvelope { limit: 0, max, .. }) if max == 50.0)
    );
}

/// A snapshot refilled from its loop shows every change of parameters and
/// envelope (they are copied only when they changed), and one refilled
/// from another loop shows that loop's.
#[test]
fn a_refilled_snapshot_shows_every_setting_change() {
    let (mut c, _s, _rx) = rig(1, 0.0, false);
    let mut snap = c.snapshot();
    assert_eq!(snap.devices[0].params[0], 1.0);
    c.run_until(0.01);
    c.snapshot_into(&mut snap);
    assert_eq!(snap.devices[0].params[0], 1.0);
    c.apply(
        1,
        Command::SetParam(ParamChange {
            device: 0,
            param: 0,
            value: 2.5,
            by: Origin::Script,
        }),
    );
    c.run_until(0.02);
    c.snapshot_into(&mut snap);
    assert_eq!(snap.devices[0].params[0], 2.5);
    c.apply(
        2,
        Command::Limit(LimitRequest {
            device: 0,
            limit: 0,
            requested: (10.0, 50.0),
            by: Origin::Script,
        }),
    );
    c.snapshot_into(&mut snap);
    assert_eq!(snap.devices[0].envelope.limit(0), (10.0, 50.0));
    assert_eq!(snap.devices[0].params[0], 2.5);
    // Another loop, with the defaults, refilling the same snapshot.
    let (other, _s2, _rx2) = rig(1, 0.0, false);
    other.snapshot_into(&mut snap);
    assert_eq!(snap.devices[0].params[0], 1.0);
    assert_eq!(snap.devices[0].envelope.limit(0), (0.0, 90.0));
    // And back: the first loop's settings again, though its own have not changed.
    c.snapshot_into(&mut snap);
    assert_eq!(snap.devices[0].params[0], 2.5);
    assert_eq!(snap.devices[0].envelope.limit(0), (10.0, 50.0));
}

#[test]
fn safe_013_a_fault_on_one_device_stops_every_device() {
    let (mut c, s, _rx) = rig(2, 10.0, false);
    c.tick();
    s[1].angle.lock().unwrap().2 = f64::INFINITY;
    c.tick();
    let snap = c.snapshot();
    assert!(snap.devices[0].stop.is_some() && snap.devices[1].stop.is_some());
    for _ in 0..60 {
        c.tick();
    }
    assert_eq!(*s[0].applied.lock().unwrap().last().unwrap(), 0.0);
}

#[test]
fn session_time_limit_starts_the_stop() {
    let (mut c, _rx) = one_mock(
        MockCtl {
            want: 1.0,
            stubborn: false,
            at_stop: None,
            nan_effort_at: None,
            panics: None,
        },
        0.5,
    );
    c.run_until(0.6);
    assert_eq!(c.stop_cause(), Some(StopCause::SessionTimeLimit));
}

/// Contract 7 with batched telemetry: every row up to a safety event is handed
/// to the recorder before the event (which makes the recorder flush), and the
/// rows still held when the loop ends are handed over too.
#[test]
fn rows_held_by_the_loop_reach_the_recorder_before_a_safety_event() {
    let (mut c, s, rx) = rig(1, 0.0, false);
    // 37 ticks: rows at ticks 0, 10, 20, 30 — fewer than a block holds (25).
    for _ in 0..37 {
        c.tick();
    }
    assert_eq!(rx.try_iter().count(), 0, "nothing handed over yet");
    s[0].angle.lock().unwrap().0 = 95.0;
    c.tick();
    let msgs: Vec<RecordMsg> = rx.try_iter().collect();
    let rows_at = msgs
        .iter()
        .position(|m| matches!(m, RecordMsg::Rows(b) if b.len() == 4))
        .expect("the held rows were handed over");
    let safety_at = msgs
        .iter()
        .position(
            |m| matches!(m, RecordMsg::Event(e) if matches!(e.kind, EventKind::Safety { .. })),
        )
        .expect("the safety event");
    assert!(rows_at < safety_at, "rows come before the safety event");
    // Rows after the event are held until the loop is dropped.
    for _ in 0..20 {
        c.tick();
    }
    drop(c);
    let rest: usize = rx
        .try_iter()
        .map(|m| match m {
            RecordMsg::Rows(b) => b.len(),
            _ => 0,
        })
        .sum();
    assert_eq!(rest, 2, "rows at ticks 40 and 50 arrive when the loop ends");
}

/// The operator's pause: session time runs on (devices are still controlled
/// every tick), script time stands still, and both changes are recorded.
/// A plant that takes `ms` of wall time per reading (a slow simulation).
struct SlowPlant {
    inner: MockPlant,
    ms: u64,
}
impl Plant for SlowPlant {
    fn sensor_names(&self) -> &'static [&'static str] {
        self.inner.sensor_names()
    }
    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        std::thread::sleep(std::time::Duration::from_millis(self.ms));
        self.inner.sense(out)
    }
    fn actuate(&mut self, c: &[f64], dt: f64) {
        self.inner.actuate(c, dt)
    }
    fn set_activity(&mut self, _: Activity) {}
    fn is_simulated(&self) -> bool {
        true
    }
}

/// Contract 7 in virtual time: row blocks are large (10 s of session time),
/// but a simulation slower than real time still hands its rows to the
/// recorder once they cover 0.25 s of session time and 0.25 s of wall time
/// has passed — not only when a block is full.
#[test]
fn a_slow_dry_run_hands_rows_over_within_the_flush_period() {
    let rows_in = |ms: u64| -> Vec<usize> {
        // Rows handed over during 300 ticks of a plant taking `ms` per reading.
        let (tx, rx) = unbounded();
        let s = Script::default();
        *s.angle.lock().unwrap() = (45.0, 0.0, 0.0, false, false);
        let slot = Slot::new(
            "m".into(),
            &MOCK_KIND,
            Box::new(MockCtl {
                want: 1.0,
                stubborn: false,
                at_stop: None,
                nan_effort_at: None,
                panics: None,
            }),
            Box::new(SlowPlant {
                inner: MockPlant { s, seq: 0 },
                ms,
            }),
            Envelope::hardware(&MOCK),
        );
        // A row every tick at 1 kHz, blocks of 10 s (10,000 rows).
        let mut c = ControlLoop::new(
            vec![slot],
            1000.0,
            1,
            (tx, RowPool::new(MOCK.telemetry_len(), 10_000, 2)),
            true,
            3600.0,
        );
        for _ in 0..300 {
            c.tick();
        }
        let sizes = rx
            .try_iter()
            .filter_map(|m| match m {
                RecordMsg::Rows(b) => Some(b.len()),
                _ => None,
            })
            .collect();
        drop(c);
        sizes
    };
    // 2 ms per tick: 250 rows (0.25 s of session time) take 0.5 s of wall time.
    assert_eq!(rows_in(2), vec![250], "handed over at 250 rows");
}

/// The first stop request's cause is the one kept, and it is in place by
/// the time the flag is seen.
#[test]
fn the_first_stop_request_keeps_its_cause() {
    use std::sync::atomic::Ordering;
    use thera_engine::session::{SessionControls, EXTERNAL_OPERATOR};
    let c = SessionControls::default();
    assert!(!c.stop.load(Ordering::SeqCst));
    c.request_stop(15);
    c.request_stop(EXTERNAL_OPERATOR);
    assert!(c.stop.load(Ordering::SeqCst));
    assert_eq!(c.cause.load(Ordering::SeqCst), 15);
}

/// A backend whose control side has not latched anything yet: its state
/// never shows a stop, however long the script waits.
struct NotYetLatched {
    snap: thera_engine::control::Snapshot,
    /// Raise this flag once the script has waited this long.
    raise_at: Option<(f64, std::sync::Arc<std::sync::atomic::AtomicBool>)>,
}
impl thera_engine::script::Backend for NotYetLatched {
    fn send(&mut self, _: u64, _: Command) {}
    fn step(
        &mut self,
        period: f64,
        out: &mut thera_engine::control::Snapshot,
    ) -> Result<(), thera_engine::script::ControlLost> {
        self.snap.t += period;
        self.snap.script_t += period;
        if let Some((at, flag)) = &self.raise_at {
            if self.snap.script_t >= *at {
                flag.store(true, std::sync::atomic::Ordering::SeqCst);
            }
        }
        *out = self.snap;
        Ok(())
    }
    fn refresh(&mut self) -> thera_engine::control::Snapshot {
        self.snap
    }
}

/// SAFE-012: a stop requested from outside (here SIGTERM) ends the script
/// as a stop with the request's own cause, even before the control loop has
/// latched it and its state says why — not as a script error, nor with a
/// guessed cause. Both ways the request cuts a script short: `on_progress`
/// between operations, and the check in every blocking call.
#[test]
fn safe_012_an_external_stop_halts_the_script_with_its_own_cause() {
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;
    use thera_engine::script::{build_engine, halt_of, ExternalStop, Halt, Host, ScriptLimits};
    let (c, _s, _rx) = rig(1, 0.0, false);
    let kind: &'static dyn DeviceKind = &MOCK_KIND;
    // The request arrives while the script runs a long computation, or while
    // it waits (after 0.5 s of it).
    for src in ["let x = 0; while true { x += 1; }", "wait(1.0);"] {
        let flag = Arc::new(AtomicBool::new(false));
        let f2 = flag.clone();
        let backend = NotYetLatched {
            snap: c.snapshot(),
            raise_at: Some((0.5, f2)),
        };
        let external = ExternalStop {
            flag: flag.clone(),
            cause: Arc::new(|| StopCause::Signal(15)),
        };
        let host = std::rc::Rc::new(std::cell::RefCell::new(Host::new(
            backend,
            vec![("m".into(), kind)],
            0.01,
            external,
            Default::default(),
            ScriptLimits::default(),
        )));
        let engine = build_engine(host.clone(), &[kind]);
        if src.starts_with("let") {
            flag.store(true, std::sync::atomic::Ordering::SeqCst);
        }
        let err = engine.run(src).expect_err("the script is cut short");
        assert_eq!(
            halt_of(&host.borrow(), &err),
            Some(Halt::Stopping(StopCause::Signal(15))),
            "{src}"
        );
    }
}

#[test]
fn pause_stops_script_time_and_is_recorded() {
    let (mut c, _s, rx) = rig(1, 0.0, false);
    for _ in 0..100 {
        c.tick();
    }
    c.apply(0, thera_engine::control::Command::Pause(true));
    for _ in 0..500 {
        c.tick();
    }
    let s = c.snapshot();
    assert!(s.paused);
    assert!((s.t - 0.6).abs() < 1e-9, "{}", s.t);
    assert!(
        (s.script_t - 0.1).abs() < 1e-9,
        "script time frozen: {}",
        s.script_t
    );
    c.apply(0, thera_engine::control::Command::Pause(false));
    for _ in 0..100 {
        c.tick();
    }
    let s = c.snapshot();
    assert!(!s.paused);
    assert!((s.script_t - 0.2).abs() < 1e-9, "{}", s.script_t);
    let ev = events(&rx);
    assert!(ev.iter().any(|e| matches!(
        e,
        EventKind::Pause {
            paused: true,
            by: Origin::Operator
        }
    )));
    assert!(ev
        .iter()
        .any(|e| matches!(e, EventKind::Pause { paused: false, .. })));
    // No pausing a stopped session.
    c.latch_all(StopCause::Operator);
    c.apply(0, thera_engine::control::Command::Pause(true));
    assert!(!c.snapshot().paused);
}

/// A registry of mock kinds (`PANICKY_KIND` makes its mode check panic;
/// `MOCK_500_KIND` is the mock at 500 Hz, as another kind). Each device is
/// built with its plant at 45 deg.
struct MockRegistry<'a>(&'a [&'static MockKind]);
impl thera_engine::device::Registry for MockRegistry<'_> {
    fn kinds(&self) -> Vec<&'static dyn DeviceKind> {
        self.0
            .iter()
            .map(|&k| k as &'static dyn DeviceKind)
            .collect()
    }
    fn build_simulated(
        &self,
        kind: &str,
        _patient: &thera_engine::patient::PatientProfile,
        _seed: u64,
    ) -> Result<thera_engine::device::DeviceParts, DeviceError> {
        let kind = *self
            .0
            .iter()
            .find(|k| k.spec.kind == kind)
            .ok_or_else(|| DeviceError::Refused(format!("no mock kind {kind}")))?;
        let s = Script::default();
        *s.angle.lock().unwrap() = (45.0, 0.0, 0.0, false, false);
        Ok(thera_engine::device::DeviceParts {
            kind,
            controller: Box::new(MockCtl {
                want: 5.0,
                stubborn: false,
                at_stop: None,
                nan_effort_at: None,
                panics: kind.ctl_panics,
            }),
            plant: Box::new(MockPlant { s, seq: 0 }),
        })
    }
}

/// Contract 5 in a dry-run: a panic on the script thread (here a device
/// kind's check) still ends in a protective stop, reached and recorded.
#[test]
fn a_panic_on_the_dry_run_script_thread_ends_in_a_recorded_stop() {
    let dir = std::env::temp_dir().join(format!("thera-panic-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("panics.rhai");
    std::fs::write(
        &path,
        "let m = device(\"mock\");\nwait(0.5);\nm.mode = \"other\";\nwait(5.0);\n",
    )
    .unwrap();
    let mut o = thera_engine::prepare::SessionOptions::new(&path);
    o.out_root = Some(dir.join("sessions"));
    let r = thera_engine::session::run_session(
        &o,
        &MockRegistry(&[&PANICKY_KIND]),
        &thera_engine::session::SessionControls::default(),
        None,
    )
    .expect("the session ends with an outcome, not an error");
    // The exit-code table's row 8: a session thread was lost.
    assert_eq!(
        r.report.outcome.exit_code,
        thera_engine::outcome::exit::LOST
    );
    assert_eq!(r.report.outcome.code, "lost_thread");
    let rec = r.recording.expect("recorded");
    let text = std::fs::read_to_string(rec.join("events.jsonl")).unwrap();
    let ev: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let begin = ev
        .iter()
        .find(|e| e["type"] == "stop_begin")
        .expect("a stop began");
    assert_eq!(begin["cause"], "script_lost");
    assert!(
        ev.iter().any(|e| e["type"] == "stop_reached"),
        "and was reached"
    );
    assert_eq!(ev.last().unwrap()["type"], "session_end");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["outcome"]["code"], "lost_thread");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A monitor that fails or panics requests the stop as a lost thread
/// (exit 8, `monitor_lost` in the recording), never as an operator's stop.
#[test]
fn a_lost_monitor_stops_the_session_as_a_lost_thread() {
    let dir = std::env::temp_dir().join(format!("thera-monitor-lost-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("hold.rhai");
    std::fs::write(&path, "let m = device(\"mock\");\nwait(5.0);\n").unwrap();
    let mut o = thera_engine::prepare::SessionOptions::new(&path);
    o.out_root = Some(dir.join("sessions"));
    let controls = thera_engine::session::SessionControls::default();
    controls.request_stop(thera_engine::session::EXTERNAL_MONITOR_LOST);
    let r = thera_engine::session::run_session(&o, &MockRegistry(&[&MOCK_KIND]), &controls, None)
        .unwrap();
    assert_eq!(r.report.outcome.code, "lost_thread");
    assert_eq!(
        r.report.outcome.exit_code,
        thera_engine::outcome::exit::LOST
    );
    let text = std::fs::read_to_string(r.recording.unwrap().join("events.jsonl")).unwrap();
    assert!(text.contains("\"cause\":\"monitor_lost\""), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recorded session of `src` on the mock kind `kind`, in virtual time or
/// (`realtime`) on the wall clock without real-time scheduling, in a fresh
/// scratch directory named after `name`: the result, and of its recording
/// the report, the events and the manifest (the directory removed after).
fn mock_session(
    kind: &'static MockKind,
    name: &str,
    src: &str,
    realtime: bool,
) -> Result<
    (
        thera_engine::report::Report,
        Vec<serde_json::Value>,
        serde_json::Value,
    ),
    thera_engine::error::SessionError,
> {
    let dir = std::env::temp_dir().join(format!("thera-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{name}.rhai"));
    std::fs::write(&path, src).unwrap();
    let mut o = thera_engine::prepare::SessionOptions::new(&path);
    o.out_root = Some(dir.join("sessions"));
    if realtime {
        o.clock = thera_engine::clock::ClockKind::Realtime;
        o.realtime_scheduling = false;
    }
    let run = thera_engine::session::run_session(
        &o,
        &MockRegistry(&[kind]),
        &thera_engine::session::SessionControls::default(),
        None,
    );
    let out = run.map(|r| {
        let rec = r.recording.clone().expect("recorded");
        let text = std::fs::read_to_string(rec.join("events.jsonl")).unwrap();
        let ev = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let m = serde_json::from_str(&std::fs::read_to_string(rec.join("manifest.json")).unwrap())
            .unwrap();
        (r.report, ev, m)
    });
    if out.is_err() {
        assert!(!dir.join("sessions").exists(), "nothing recorded");
    }
    let _ = std::fs::remove_dir_all(&dir);
    out
}

/// Holds for 2 s (the mock's controllers panic at 0.3 s).
const HOLD_2S: &str = "let m = device(\"mock\");\nwait(2.0);\n";

/// Contract 5 in real time: a panic on the control thread (a controller's
/// bug) is caught at its tick, and the thread, alive, runs every device's
/// protective stop, reached and recorded; the outcome is a lost thread
/// (exit 8) with the panic in the manifest — not "nothing ran".
#[test]
fn a_panic_on_the_control_thread_ends_in_a_recorded_stop_as_a_lost_thread() {
    let (r, ev, m) = mock_session(&TICK_PANIC_KIND, "control-panic", HOLD_2S, true)
        .expect("the session ends with an outcome, not a set-up error");
    assert_eq!(r.outcome.code, "lost_thread");
    assert_eq!(r.outcome.exit_code, thera_engine::outcome::exit::LOST);
    let detail = m["outcome"]["detail"].as_str().unwrap();
    assert!(
        detail.contains("the control thread panicked: a bug in the controller's update"),
        "{detail}"
    );
    let begin = ev
        .iter()
        .find(|e| e["type"] == "stop_begin")
        .expect("a stop");
    assert_eq!(begin["cause"], "control_lost");
    assert!(begin["t"].as_f64().unwrap() >= 0.3 - 1e-9);
    assert!(ev.iter().any(|e| e["type"] == "stop_reached"), "reached");
    assert_eq!(ev.last().unwrap()["type"], "session_end");
}

/// A stop that panics too cannot run on the control thread: the plants are
/// left to their own reaction to the master's loss, and the outcome says
/// the stop was not measured safe, with both panics — never a completion.
#[test]
fn a_stop_that_panics_too_is_a_stop_not_safe_with_both_panics() {
    let (r, _ev, m) = mock_session(&STOP_PANIC_KIND, "stop-panic", HOLD_2S, true)
        .expect("the session ends with an outcome, not a set-up error");
    assert_eq!(r.outcome.code, "stop_not_safe");
    assert_eq!(
        r.outcome.exit_code,
        thera_engine::outcome::exit::STOP_NOT_SAFE
    );
    let detail = m["outcome"]["detail"].as_str().unwrap();
    assert!(
        detail.contains("a bug in the controller's update")
            && detail.contains("the protective stop failed too (a bug in the controller's stop)")
            && detail.contains("their own reaction to the master's loss"),
        "{detail}"
    );
    assert!(
        r.verdict.text.contains("STOP NOT SAFE IN TIME"),
        "{}",
        r.verdict.text
    );
}

/// A device kind over one of the engine's capacities is refused before
/// anything moves, with the numbers — not cut short on the control path,
/// where the supervisor would check only the limits that fit.
#[test]
fn a_device_over_a_capacity_is_refused_before_anything_moves() {
    let src = "let m = device(\"mockwide\");\nwait(1.0);\n";
    let Err(e) = mock_session(&MANY_LIMITS_KIND, "capacity", src, false) else {
        panic!("refused, nothing recorded");
    };
    assert!(
        e.to_string()
            .contains("device kind `mockwide` does not fit the engine: 13 limits, where the engine holds 12 (MAX_LIMITS)"),
        "{e}"
    );
}

/// In a dry-run the loop runs on the script thread: a stop that panics too
/// leaves a recording whose outcome says the stop was not measured safe and
/// why — never "nothing ran" with the manifest left unfinished.
#[test]
fn a_dry_run_whose_stop_panics_too_is_recorded_as_a_stop_not_safe() {
    let (r, _ev, m) = mock_session(&STOP_PANIC_KIND, "stop-panic-dry", HOLD_2S, false)
        .expect("an outcome, not a set-up error");
    assert_eq!(r.outcome.code, "stop_not_safe");
    assert_eq!(m["outcome"]["code"], "stop_not_safe");
    let detail = m["outcome"]["detail"].as_str().unwrap();
    assert!(
        detail.contains("the protective stop panicked too"),
        "{detail}"
    );
}

/// Dry-run `src` on the mock; returns the report and the events.
fn dry_run_mock(name: &str, src: &str) -> (thera_engine::report::Report, Vec<serde_json::Value>) {
    let (r, ev, _) = mock_session(&MOCK_KIND, name, src, false).unwrap();
    (r, ev)
}

/// Conditions evaluated natively (`|| m.angle > lim`) and by Rhai (the same
/// test in a block, which is not compiled) agree on the verdict and on when
/// it came; a value the native form does not expect falls back to Rhai.
#[test]
fn native_and_rhai_conditions_agree() {
    let body = |cond: &str| {
        format!(
            "let m = device(\"mock\");\nlet lim = 44.0;\nlet a = wait_until({cond}, 0.5);\nlog(`a ${{a}} ${{now()}}`);\nlim = 50;\nlet b = wait_until({cond}, 0.5);\nlog(`b ${{b}} ${{now()}}`);\n"
        )
    };
    let logs = |ev: &[serde_json::Value]| -> Vec<String> {
        ev.iter()
            .filter(|e| e["type"] == "log")
            .map(|e| e["message"].as_str().unwrap().to_string())
            .collect()
    };
    let (_, native) = dry_run_mock("native", &body("|| m.angle > lim"));
    let (_, rhai) = dry_run_mock("rhai", &body("|| { let x = m.angle; x > lim }"));
    assert_eq!(logs(&native), logs(&rhai));
    assert_eq!(logs(&native), vec!["a true 0.01", "b false 0.51"]);
    // A captured string: the native form declines and Rhai decides (it
    // compares a number with a string as false).
    let bad = |cond: &str| {
        format!("let m = device(\"mock\");\nlet lim = \"x\";\nlet c = wait_until({cond}, 0.5);\nlog(`c ${{c}} ${{now()}}`);\n")
    };
    let (_, n) = dry_run_mock("bad-native", &bad("|| m.angle > lim"));
    let (_, r) = dry_run_mock("bad-rhai", &bad("|| { let x = m.angle; x > lim }"));
    assert_eq!(logs(&n), logs(&r));
    assert_eq!(logs(&n), vec!["c false 0.5"]);
}

/// The report's margins come from every tick's measured value, each judged
/// against the envelope in force when it was measured: narrowing a limit
/// later does not make an earlier approach look closer or farther.
#[test]
fn the_closest_approach_is_measured_every_tick_against_the_envelope_then() {
    let (mut c, s, _rx) = rig(1, 0.0, false);
    *s[0].angle.lock().unwrap() = (45.0, 0.0, 15.0, false, false);
    c.tick();
    *s[0].angle.lock().unwrap() = (45.0, 0.0, 5.0, false, false);
    for _ in 0..10 {
        c.tick();
    }
    c.apply(
        1,
        Command::Limit(LimitRequest {
            device: 0,
            limit: 2,
            requested: (-16.0, 16.0),
            by: Origin::Script,
        }),
    );
    *s[0].angle.lock().unwrap() = (45.0, 0.0, -10.0, false, false);
    c.tick();
    let end = c.slots()[0].end();
    let (i, a) = end.approaches[2];
    assert_eq!(i, 2);
    // 15 Nm of ±20 (75 %) is closer than −10 Nm of ±16 (62.5 %).
    assert_eq!((a.value, a.min, a.max), (15.0, -20.0, 20.0));
    assert!((a.usage() - 0.75).abs() < 1e-12);
    // The angle: 45 deg of 0 .. 90.
    assert_eq!(end.approaches[0].1.value, 45.0);
}

/// In real time the loop never waits for the recorder; one that falls
/// behind (its channel full, or every row block still with it) stops the
/// session at the next tick, with that cause recorded — rows are never
/// dropped while the session goes on as if nothing happened.
#[test]
fn a_recorder_that_falls_behind_in_real_time_stops_the_session() {
    for (channel, blocks) in [(2usize, 64usize), (65_536, 1)] {
        let (tx, rx) = crossbeam::channel::bounded(channel);
        let st = Script::default();
        *st.angle.lock().unwrap() = (45.0, 0.0, 0.0, false, false);
        let slot = Slot::new(
            "m".into(),
            &MOCK_KIND,
            Box::new(MockCtl {
                want: 0.0,
                stubborn: false,
                at_stop: None,
                nan_effort_at: None,
                panics: None,
            }),
            Box::new(MockPlant { s: st, seq: 0 }),
            Envelope::hardware(&MOCK),
        );
        // Real time (no waiting on the recorder), which reads nothing.
        let mut c = ControlLoop::new(
            vec![slot],
            1000.0,
            10,
            (tx, RowPool::new(MOCK.telemetry_len(), 25, blocks)),
            false,
            3600.0,
        );
        let mut stopped_at = None;
        for _ in 0..2000 {
            c.tick();
            if stopped_at.is_none() && c.stop_cause().is_some() {
                stopped_at = Some(c.t());
            }
        }
        assert_eq!(
            c.stop_cause(),
            Some(StopCause::RecorderBehind),
            "channel {channel}, blocks {blocks}"
        );
        assert!(c.stats().dropped_rows > 0);
        // The first block of 25 rows (0.25 s at 100 Hz) is where the
        // channel of two, or the pool of one, runs out.
        let at = stopped_at.unwrap();
        assert!(
            at < 1.0,
            "channel {channel}, blocks {blocks}: stopped at {at} s"
        );
        drop(rx);
    }
}

/// Contract 2: a session runs its devices at their kind's control rate,
/// one loop at the fastest of them; the manifest, the tick count and the
/// telemetry rows (100 Hz either way) say so.
#[test]
fn a_session_ticks_at_its_devices_control_rate() {
    let dir = std::env::temp_dir().join(format!("thera-rates-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let run = |name: &str, src: &str| {
        let path = dir.join(format!("{name}.rhai"));
        std::fs::write(&path, src).unwrap();
        let mut o = thera_engine::prepare::SessionOptions::new(&path);
        o.out_root = Some(dir.join(name));
        let r = thera_engine::session::run_session(
            &o,
            &MockRegistry(&[&MOCK_KIND, &MOCK_500_KIND]),
            &thera_engine::session::SessionControls::default(),
            None,
        )
        .unwrap();
        assert_eq!(r.report.outcome.code, "completed", "{name}");
        let rec = r.recording.unwrap();
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(rec.join("manifest.json")).unwrap())
                .unwrap();
        let rows = std::fs::read_to_string(rec.join("telemetry.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .filter(|l| {
                l.split(',')
                    .next()
                    .and_then(|t| t.parse::<f64>().ok())
                    .is_some_and(|t| t < 2.0)
            })
            .count();
        (m, rows)
    };
    let (m, rows) = run("slow", "let m = device(\"mock500\");\nwait(2.0);\n");
    assert_eq!(m["devices"][0]["control_rate_hz"], 500.0, "{m}");
    let ticks = m["stats"]["ticks"].as_u64().unwrap();
    assert!(
        (1000..1100).contains(&ticks),
        "2 s (and the stop's settling) at 500 Hz: {ticks} ticks"
    );
    assert_eq!(rows, 200, "100 Hz rows over the first 2 s");
    let (m, rows) = run(
        "both",
        "let a = device(\"mock500\");\nlet b = device(\"mock\");\nwait(2.0);\n",
    );
    for d in 0..2 {
        assert_eq!(m["devices"][d]["control_rate_hz"], 1000.0, "{m}");
    }
    let ticks = m["stats"]["ticks"].as_u64().unwrap();
    assert!(
        (2000..2200).contains(&ticks),
        "the faster rate: {ticks} ticks"
    );
    assert_eq!(rows, 200);
    let _ = std::fs::remove_dir_all(&dir);
}
