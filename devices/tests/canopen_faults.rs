//! The knee through the CANopen path with a fault injected into its
//! simulated drive: each becomes a protective stop of the right cause,
//! decided from what the bus delivered, within its detection time, and
//! the stop is then measured like any other (reached within its bound, or
//! a recorded overrun when a faulted drive cannot hold the limb). A drive
//! that will not enable refuses the session before it starts.

mod common;

use common::{events, rig, set_mode};
use thera_canopen::drive_sim::Fault as Injected;
use thera_canopen::frame::Frame;
use thera_canopen::transport::{Transport, TransportError};
use thera_devices::canopen::{CanopenPlant, PlantBusSend, Scaling, SimulatedBus};
use thera_devices::knee::{self, body::KneeBody, controller::KneeController, mode, KNEE};
use thera_engine::control::{Command, ControlLoop};
use thera_engine::device::{DeviceError, Plant};
use thera_engine::event::{EventKind, PrimitiveStart};
use thera_engine::patient::PatientProfile;
use thera_engine::rig::{Backend, Rig};
use thera_engine::rows::RecordMsg;
use thera_engine::supervisor::{Fault, StopCause};

/// The knee's drive on the loopback bus of `rigs/sim-canopen.toml`, with
/// `faults` injected into it (node 2): its scaling, the bus, the body's
/// sensor names and the heartbeat time.
fn knee_bus(
    faults: &[Injected],
) -> Result<(Scaling, SimulatedBus, &'static [&'static str], u16), DeviceError> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../rigs/sim-canopen.toml");
    let rig_file = Rig::load(&path).expect("the shipped rig");
    let Backend::Canopen(dev) = &rig_file.devices["knee"] else {
        panic!("the knee is on CANopen in the shipped rig")
    };
    let scaling = Scaling::new(&knee::CANOPEN, dev)?;
    let body = KneeBody::from_profile(&PatientProfile::default_patient(), 1).expect("body");
    let names = body.sensor_names();
    let faults: Vec<(u8, Injected)> = faults.iter().map(|f| (2, *f)).collect();
    let bus = SimulatedBus::new(
        &knee::CANOPEN,
        &scaling,
        Box::new(body),
        0.001,
        dev.heartbeat_ms,
        &faults,
    )?;
    Ok((scaling, bus, names, dev.heartbeat_ms))
}

/// The knee on CANopen in a control loop, `faults` injected.
fn knee_on_canopen(
    faults: &[Injected],
) -> Result<(ControlLoop, crossbeam::channel::Receiver<RecordMsg>), DeviceError> {
    knee_through(faults, |bus| Box::new(bus))
}

/// The same with the loopback bus wrapped by `wrap` (a bus that loses
/// frames on the way).
fn knee_through(
    faults: &[Injected],
    wrap: impl FnOnce(SimulatedBus) -> Box<dyn PlantBusSend>,
) -> Result<(ControlLoop, crossbeam::channel::Receiver<RecordMsg>), DeviceError> {
    let (scaling, bus, names, heartbeat_ms) = knee_bus(faults)?;
    let plant = CanopenPlant::start(
        &knee::CANOPEN,
        scaling,
        wrap(bus),
        0.001,
        heartbeat_ms,
        names,
        "knee",
    )?;
    Ok(rig(&KNEE, Box::new(KneeController::new()), Box::new(plant)))
}

/// Run to `t_end` s with the knee moving; the stop's cause, when it began,
/// and every event.
fn run(
    c: &mut ControlLoop,
    rx: &crossbeam::channel::Receiver<RecordMsg>,
    t_end: f64,
) -> (Option<StopCause>, Option<f64>, Vec<EventKind>) {
    set_mode(c, mode::POSITION);
    c.tick();
    let a0 = c.snapshot().devices[0].telemetry[0];
    c.apply(
        1,
        Command::Primitive(PrimitiveStart {
            device: 0,
            primitive: 0,
            args: [a0 + 40.0, 2.0, 0.0, 0.0],
            n: 2,
        }),
    );
    let mut began = None;
    while c.t() < t_end {
        c.tick();
        if began.is_none() && c.stop_cause().is_some() {
            began = Some(c.t());
        }
    }
    (c.stop_cause(), began, events(rx))
}

fn plant_fault(cause: Option<StopCause>) -> Option<u16> {
    match cause {
        Some(StopCause::Fault {
            fault: Fault::Plant { code, .. },
            ..
        }) => Some(code),
        _ => None,
    }
}

/// The stop was measured: reached within its bound, or its overrun recorded.
fn stop_measured(ev: &[EventKind]) -> bool {
    ev.iter()
        .any(|e| matches!(e, EventKind::StopReached { after_s, bound_s, .. } if after_s <= bound_s))
        || ev.iter().any(|e| {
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
fn without_a_fault_the_knee_moves_through_the_bus() {
    let (mut c, rx) = knee_on_canopen(&[]).unwrap();
    let (cause, _, _) = run(&mut c, &rx, 3.0);
    assert_eq!(cause, None);
    let a = c.snapshot().devices[0].telemetry[0];
    assert!(a > 30.0, "the knee moved to its target: {a} deg");
    // At the end the drive is shut down, as its statusword says.
    c.finish_plants();
    let end = plant_end(&events(&rx));
    assert_eq!(
        end,
        Some((true, "node 2 Ready to switch on; nodes stopped".into()))
    );
}

/// The end state the session's end recorded: (reached, what).
fn plant_end(ev: &[EventKind]) -> Option<(bool, String)> {
    ev.iter().find_map(|e| match e {
        EventKind::PlantEnd { reached, what, .. } => Some((*reached, what.clone())),
        _ => None,
    })
}

#[test]
fn a_lost_heartbeat_an_emergency_and_the_fault_bit_each_stop_the_session() {
    for (fault, code, by_s) in [
        // 2.5 heartbeat periods of silence.
        (Injected::HeartbeatStop { at_s: 0.5 }, 0x8130, 0.5 + 0.26),
        (
            Injected::Emergency {
                at_s: 0.5,
                code: 0x2310,
            },
            0x2310,
            0.502,
        ),
        (
            Injected::FaultBit {
                at_s: 0.5,
                code: 0x4310,
            },
            0x4310,
            0.502,
        ),
    ] {
        let (mut c, rx) = knee_on_canopen(&[fault]).unwrap();
        let (cause, began, ev) = run(&mut c, &rx, 3.0);
        assert_eq!(plant_fault(cause), Some(code), "{fault:?}: {cause:?}");
        let began = began.unwrap();
        assert!(
            began >= 0.5 && began <= by_s,
            "{fault:?}: the stop began at {began} s"
        );
        assert!(
            ev.iter().any(|e| matches!(e, EventKind::StopBegin { .. })),
            "{fault:?}: recorded"
        );
        assert!(stop_measured(&ev), "{fault:?}: the stop was measured");
        // A drive in Fault does not take the end state, and the session's
        // end says so from its statusword rather than assuming it.
        if let Injected::FaultBit { .. } = fault {
            c.finish_plants();
            let (reached, what) = plant_end(&events(&rx)).unwrap();
            assert!(!reached, "{what}");
            assert!(what.contains("node 2 Fault"), "{what}");
        }
    }
}

#[test]
fn a_frozen_encoder_is_caught_by_the_drive_and_stops_the_session() {
    let (mut c, rx) = knee_on_canopen(&[Injected::FreezeEncoder { at_s: 0.5 }]).unwrap();
    let (cause, began, ev) = run(&mut c, &rx, 3.0);
    assert_eq!(plant_fault(cause), Some(0x7305), "{cause:?}");
    // A sixth of a motor revolution at 100:1 is 0.6 deg of knee: a few
    // ticks of the motion.
    let began = began.unwrap();
    assert!(began > 0.5 && began < 0.6, "the stop began at {began} s");
    assert!(stop_measured(&ev));
}

/// The loopback bus with the frames it brings back filtered: `keep` sees
/// how many SYNCs have been sent and each frame, and says whether it
/// arrives (a bus that goes dead, loses frames, loses its emergencies).
struct Filtered<K: FnMut(u64, &Frame) -> bool + Send> {
    bus: SimulatedBus,
    syncs: u64,
    keep: K,
}

impl<K: FnMut(u64, &Frame) -> bool + Send> Transport for Filtered<K> {
    fn send(&mut self, f: &Frame) -> Result<(), TransportError> {
        if f.id() == 0x080 {
            self.syncs += 1;
        }
        self.bus.send(f)
    }
    fn recv(&mut self, t: std::time::Duration) -> Result<Option<Frame>, TransportError> {
        loop {
            match self.bus.recv(t)? {
                Some(f) if !(self.keep)(self.syncs, &f) => continue,
                other => return Ok(other),
            }
        }
    }
}

impl<K: FnMut(u64, &Frame) -> bool + Send> thera_devices::canopen::PlantBus for Filtered<K> {
    fn is_simulated(&self) -> bool {
        true
    }
}

/// The knee on the loopback bus filtered by `keep`, `faults` injected.
fn knee_filtered(
    faults: &[Injected],
    keep: impl FnMut(u64, &Frame) -> bool + Send + 'static,
) -> (ControlLoop, crossbeam::channel::Receiver<RecordMsg>) {
    knee_through(faults, |bus| {
        Box::new(Filtered {
            bus,
            syncs: 0,
            keep,
        })
    })
    .expect("the knee comes up on the loopback bus")
}

#[test]
fn a_bus_that_goes_silent_is_a_stale_sensor_within_ten_ticks() {
    // Silent from the 500th cycle on (bring-up sends none).
    let (mut c, rx) = knee_filtered(&[], |syncs, _| syncs <= 500);
    let (cause, began, _) = run(&mut c, &rx, 1.0);
    assert!(
        matches!(
            cause,
            Some(StopCause::Fault {
                fault: Fault::StaleSensor { .. },
                ..
            })
        ),
        "{cause:?}"
    );
    let began = began.unwrap();
    assert!(
        began > 0.5 && began <= 0.5 + 0.012,
        "the stop began at {began} s"
    );
}

#[test]
fn a_bus_that_loses_every_frame_refuses_the_session_at_bring_up() {
    let Err(e) = knee_on_canopen(&[Injected::DropFrames { fraction: 1.0 }]) else {
        panic!("the session started on a dead bus")
    };
    assert!(e.to_string().contains("boot-up message"), "{e}");
}

#[test]
fn a_drive_that_will_not_enable_refuses_the_session() {
    let Err(e) = knee_on_canopen(&[Injected::RefuseEnable]) else {
        panic!("the session started with a drive that is not enabled")
    };
    let text = e.to_string();
    assert!(
        text.contains("commanded towards Operation enabled but the drive stayed in Switched on"),
        "{text}"
    );
}

#[test]
fn a_drive_fault_whose_emergency_is_lost_is_seen_in_the_statusword() {
    let fault = Injected::FaultBit {
        at_s: 0.5,
        code: 0x4310,
    };
    let (mut c, rx) = knee_filtered(&[fault], |_, f| !(0x081..=0x0FF).contains(&f.id()));
    let (cause, began, ev) = run(&mut c, &rx, 3.0);
    // Without its EMCY the fault comes from the event-driven statusword
    // TPDO, sent as it changed: the stop begins within a tick or two.
    assert_eq!(plant_fault(cause), Some(0x1000), "{cause:?}");
    let began = began.unwrap();
    assert!(
        (0.5..=0.503).contains(&began),
        "the stop began at {began} s"
    );
    assert!(stop_measured(&ev));
}

/// Frames lost at bring-up: an SDO transfer or a boot-up that gets no
/// answer refuses the session before anything moves.
#[test]
fn a_bus_that_loses_frames_at_bring_up_refuses_the_session() {
    for share in [0.02, 0.3] {
        let Err(e) = knee_on_canopen(&[Injected::DropFrames { fraction: share }]) else {
            panic!("{share}: the session started")
        };
        assert!(
            e.to_string().contains("CANopen bring-up refused"),
            "{share}: {e}"
        );
    }
}

/// Frames lost during the session: a TPDO lost now and then leaves the
/// sample one tick older and the session goes on (2 %); a bus that loses
/// a third of them cannot carry the loop, and ten ticks without a full
/// sample are a stale sensor: a protective stop, measured (30 %). Neither
/// commands the knee out of its envelope.
#[test]
fn a_bus_that_loses_frames_in_the_session_goes_on_or_stops_as_stale() {
    for (share, stops) in [(0.02, false), (0.3, true)] {
        // Which frames are lost: a fixed sequence, the same on every run.
        let mut state = 7u64;
        let (mut c, rx) = knee_filtered(&[], move |syncs, _| {
            if syncs < 500 {
                return true;
            }
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            ((state >> 11) as f64 / (1u64 << 53) as f64) >= share
        });
        let (cause, _, ev) = run(&mut c, &rx, 3.0);
        if stops {
            assert!(
                matches!(
                    cause,
                    Some(StopCause::Fault {
                        fault: Fault::StaleSensor { .. },
                        ..
                    })
                ),
                "{share}: {cause:?}"
            );
            assert!(stop_measured(&ev), "{share}");
        } else {
            assert_eq!(cause, None, "{share}");
            let a = c.snapshot().devices[0].telemetry[0];
            assert!(a > 30.0, "{share}: the knee moved to its target: {a} deg");
        }
        let a = c.snapshot().devices[0].telemetry[0];
        assert!((0.0..=120.0).contains(&a), "{share}: the knee at {a} deg");
    }
}
