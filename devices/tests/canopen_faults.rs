//! The knee through the CANopen path with a fault injected into its
//! simulated drive: each becomes a protective stop of the right cause,
//! decided from what the bus delivered, within its detection time, and
//! the stop is then measured like any other (reached within its bound, or
//! a recorded overrun when a faulted drive cannot hold the limb). A drive
//! that will not enable refuses the session before it starts.

mod common;

use common::{events, rig, set_mode};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use thera_canopen::cia402::{AbortOption, State as PowerState};
use thera_canopen::drive::Profile;
use thera_canopen::drive_sim::Fault as Injected;
use thera_canopen::frame::Frame;
use thera_canopen::sdo::Address;
use thera_canopen::transport::{Transport, TransportError};
use thera_devices::canopen::{CanopenPlant, Map, PlantBusSend, Scaling, SimulatedBus};
use thera_devices::knee::{self, body::KneeBody, controller::KneeController, mode, KNEE};
use thera_devices::DEVICES;
use thera_engine::control::{Command, ControlLoop};
use thera_engine::device::{DeviceError, DeviceKind, Plant};
use thera_engine::event::{EventKind, PrimitiveStart};
use thera_engine::patient::PatientProfile;
use thera_engine::rig::{Backend, CanopenDevice, Rig};
use thera_engine::rows::RecordMsg;
use thera_engine::supervisor::{Fault, StopCause};

/// The knee's drive on the loopback bus of `rigs/sim-canopen.toml`, with
/// `faults` injected into it (node 2): its scaling, the bus, the body's
/// sensor names and the rig's description of the device.
fn knee_bus(
    faults: &[Injected],
) -> Result<
    (
        Scaling,
        SimulatedBus,
        &'static [&'static str],
        CanopenDevice,
    ),
    DeviceError,
> {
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
    Ok((scaling, bus, names, dev.clone()))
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
    let (scaling, bus, names, dev) = knee_bus(faults)?;
    let plant = CanopenPlant::start(&knee::CANOPEN, scaling, wrap(bus), 0.001, &dev, names)?;
    Ok(rig(&KNEE, Box::new(KneeController::new()), Box::new(plant)))
}

/// Start the knee in position mode on a 2 s ramp 40 deg into flexion.
fn move_into_flexion(c: &mut ControlLoop) {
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
}

/// Run to `t_end` s with the knee moving; the stop's cause, when it began,
/// and every event.
fn run(
    c: &mut ControlLoop,
    rx: &crossbeam::channel::Receiver<RecordMsg>,
    t_end: f64,
) -> (Option<StopCause>, Option<f64>, Vec<EventKind>) {
    move_into_flexion(c);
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
    // At the end the drive is shut down, as its statusword says, onto its
    // brake, which holds the shank as measured.
    c.finish_plants();
    let (reached, what) = plant_end(&events(&rx)).unwrap();
    assert!(reached, "{what}");
    assert!(
        what.starts_with("node 2 Ready to switch on, motor held by its brake: moved 0.")
            && what.ends_with(" deg in 0.1 s; nodes stopped"),
        "{what}"
    );
}

/// A brake is claimed from what was measured after the handover, not from
/// the rig's word: a rig that declares a brake the drive does not have (the
/// simulated drive modelling none) ends with its shank falling, and the
/// end says the brake did not hold, with how far the knee moved.
#[test]
fn a_brake_that_does_not_hold_at_the_end_is_told_from_what_was_measured() {
    let (_, _, names, dev) = knee_bus(&[]).unwrap();
    let mut bare = dev.clone();
    bare.drives.get_mut("motor").unwrap().hold = thera_engine::rig::Hold::None;
    let body = KneeBody::from_profile(&PatientProfile::default_patient(), 1).unwrap();
    let bus = SimulatedBus::new(
        &knee::CANOPEN,
        &Scaling::new(&knee::CANOPEN, &bare).unwrap(),
        Box::new(body),
        0.001,
        dev.heartbeat_ms,
        &[],
    )
    .unwrap();
    let scaling = Scaling::new(&knee::CANOPEN, &dev).unwrap();
    let plant =
        CanopenPlant::start(&knee::CANOPEN, scaling, Box::new(bus), 0.001, &dev, names).unwrap();
    let (mut c, rx) = rig(&KNEE, Box::new(KneeController::new()), Box::new(plant));
    let (cause, _, _) = run(&mut c, &rx, 3.0);
    assert_eq!(cause, None);
    c.finish_plants();
    let (reached, what) = plant_end(&events(&rx)).unwrap();
    assert!(!reached, "{what}");
    assert!(
        what.contains("motor (node 2) not held by its brake: moved ")
            && what.contains(" deg within 0.1 s of the handover (at most 2 deg)"),
        "{what}"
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
        // A drive in Fault cannot take Ready to switch on: the session's
        // end says so from its statusword rather than assuming it — its
        // power stage off, as released, and the brake measured holding.
        if let Injected::FaultBit { .. } = fault {
            c.finish_plants();
            let (reached, what) = plant_end(&events(&rx)).unwrap();
            assert!(reached, "{what}");
            assert!(
                what.starts_with("node 2 in Fault (statusword 0x0208): power stage off, released, motor held by its brake"),
                "{what}"
            );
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

/// The loopback bus, shared with the test: it can cut the master off (every
/// frame the master sends from then on is lost, and it hears nothing — a
/// Thera killed, hung, or unplugged) and then look at the nodes.
#[derive(Clone)]
struct Shared {
    bus: Arc<Mutex<SimulatedBus>>,
    dead: Arc<AtomicBool>,
    /// SYNCs the master has sent.
    syncs: Arc<std::sync::atomic::AtomicU64>,
}

impl Shared {
    fn new(bus: SimulatedBus) -> Shared {
        Shared {
            bus: Arc::new(Mutex::new(bus)),
            dead: Arc::new(AtomicBool::new(false)),
            syncs: Arc::new(std::sync::atomic::AtomicU64::new(0)),
        }
    }

    /// Each drive's power state, as its statusword shows it.
    fn drive_states(&self) -> Vec<(u8, PowerState)> {
        let mut bus = self.bus.lock().expect("the shared bus");
        bus.nodes()
            .filter(|n| n.profile() == Profile::Drive)
            .map(|n| {
                let sw = n
                    .dictionary()
                    .get_number(Address::new(0x6041, 0))
                    .expect("a drive has a statusword") as u16;
                (
                    n.node(),
                    PowerState::from_statusword(sw).expect("a state of the profile"),
                )
            })
            .collect()
    }
}

impl Transport for Shared {
    fn send(&mut self, f: &Frame) -> Result<(), TransportError> {
        if self.dead.load(Ordering::SeqCst) {
            return Ok(());
        }
        if f.id() == thera_canopen::nmt::SYNC_ID {
            self.syncs.fetch_add(1, Ordering::SeqCst);
        }
        self.bus.lock().expect("the shared bus").send(f)
    }
    fn recv(&mut self, t: std::time::Duration) -> Result<Option<Frame>, TransportError> {
        if self.dead.load(Ordering::SeqCst) {
            return Ok(None);
        }
        self.bus.lock().expect("the shared bus").recv(t)
    }
}

impl thera_devices::canopen::PlantBus for Shared {
    fn is_simulated(&self) -> bool {
        true
    }
}

/// A control loop with its recording's receiving end.
type Loop = (ControlLoop, crossbeam::channel::Receiver<RecordMsg>);

/// Kind `kind` of the shipped rig on a shared loopback bus, `faults`
/// injected: the bus, the plant's bring-up, and the kind's map.
fn on_shared(
    kind: &str,
    faults: &[(u8, Injected)],
) -> (Shared, Result<Loop, DeviceError>, &'static Map) {
    on_shared_with(kind, faults, |_| {})
}

/// The same with the rig's description of the device changed by `edit`.
fn on_shared_with(
    kind: &str,
    faults: &[(u8, Injected)],
    edit: impl FnOnce(&mut CanopenDevice),
) -> (Shared, Result<Loop, DeviceError>, &'static Map) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../rigs/sim-canopen.toml");
    let rig_file = Rig::load(&path).expect("the shipped rig");
    let Backend::Canopen(dev) = &rig_file.devices[kind] else {
        panic!("the {kind} is on CANopen in the shipped rig")
    };
    let mut dev = dev.clone();
    edit(&mut dev);
    let dev = &dev;
    let (k, build, map) = DEVICES
        .iter()
        .find(|(k, _, _)| k.spec().kind == kind)
        .expect("a shipped kind");
    let map = map.expect("a CANopen map");
    let scaling = Scaling::new(map, dev).expect("the shipped rig builds the device");
    let parts =
        build(&PatientProfile::default_patient(), 1).expect("the shipped rig builds the device");
    let names = parts.plant.sensor_names();
    let dt = 1.0 / k.spec().control_rate_hz;
    let bus = SimulatedBus::new(map, &scaling, parts.plant, dt, dev.heartbeat_ms, faults)
        .expect("the shipped rig builds the device");
    let shared = Shared::new(bus);
    let started = CanopenPlant::start(map, scaling, Box::new(shared.clone()), dt, dev, names)
        .map(|plant| rig(*k, parts.controller, Box::new(plant)));
    (shared, started, map)
}

/// Thera dies mid-session (its frames stop, its orderly end never reaches
/// the bus): each drive, watching the master's heartbeat as bring-up set it
/// to, takes the device's safe state on its own 2.5 heartbeat times after
/// the last one — the power stage off for a released device, a quick stop
/// for a held one — as its statusword shows, and says so by EMCY 0x8130.
/// Without the watch the drives would stay enabled, pushing or holding.
#[test]
fn a_master_that_dies_leaves_every_drive_taking_its_safe_state_on_its_own() {
    for kind in ["knee", "balance", "ankle", "moonwalker"] {
        let (shared, started, map) = on_shared(kind, &[]);
        let (mut c, _rx) = started.unwrap_or_else(|e| panic!("{kind}: {e}"));
        // 0.5 s of session: heartbeats at ticks 0, 100, … 400.
        for _ in 0..500 {
            c.tick();
        }
        let enabled = shared.drive_states();
        assert!(
            enabled
                .iter()
                .all(|(_, s)| *s == PowerState::OperationEnabled),
            "{kind}: {enabled:?}"
        );
        shared.dead.store(true, Ordering::SeqCst);
        drop(c);
        let mut bus = shared.bus.lock().unwrap();
        // 100 ms of silence so far; 240 ms after 140 more: not yet.
        bus.idle(std::time::Duration::from_millis(140));
        drop(bus);
        assert_eq!(shared.drive_states(), enabled, "{kind}: too soon");
        let mut bus = shared.bus.lock().unwrap();
        bus.idle(std::time::Duration::from_millis(20));
        let mut emcy = Vec::new();
        while let Some(f) = bus.recv(std::time::Duration::ZERO).unwrap() {
            if let Some(e) = thera_canopen::nmt::Emergency::parse(&f) {
                emcy.push((e.node, e.code));
            }
        }
        drop(bus);
        let after = shared.drive_states();
        let wanted = match map.end.abort_option() {
            AbortOption::DisableVoltage => PowerState::SwitchOnDisabled,
            AbortOption::QuickStop => PowerState::QuickStopActive,
            o => panic!("{kind}: {o:?}"),
        };
        for (node, state) in &after {
            assert_eq!(*state, wanted, "{kind}: node {node}: {after:?}");
            assert!(emcy.contains(&(*node, 0x8130)), "{kind}: {emcy:?}");
        }
    }
}

/// A drive that will not enable refuses the session; the drives enabled
/// before it do not stay enabled with no session to watch them: they are
/// left in the device's end state (the ankle's: Quick stop).
#[test]
fn a_bring_up_that_fails_halfway_leaves_no_drive_enabled() {
    let (shared, started, map) = on_shared("ankle", &[(5, Injected::RefuseEnable)]);
    let Err(e) = started else {
        panic!("the ankle started with a drive that will not enable")
    };
    assert!(e.to_string().contains("node 5"), "{e}");
    let states = shared.drive_states();
    assert!(
        states
            .iter()
            .all(|(_, s)| *s != PowerState::OperationEnabled),
        "{states:?}"
    );
    assert_eq!(states[0], (4, map.end.state()), "{states:?}");
}

/// A drive's own heartbeat time (its section's `heartbeat_ms`) is the one
/// set and watched: at 40 ms, a heartbeat that stops is a protective stop
/// within 2.5 × 40 ms of the last one (at the device's 100 ms it could
/// take 250).
#[test]
fn a_drive_s_own_heartbeat_time_is_set_and_watched() {
    let (_, bus, names, mut dev) = knee_bus(&[Injected::HeartbeatStop { at_s: 0.5 }]).unwrap();
    dev.drives.get_mut("motor").unwrap().heartbeat_ms = 40;
    let scaling = Scaling::new(&knee::CANOPEN, &dev).unwrap();
    let plant =
        CanopenPlant::start(&knee::CANOPEN, scaling, Box::new(bus), 0.001, &dev, names).unwrap();
    let (mut c, rx) = rig(&KNEE, Box::new(KneeController::new()), Box::new(plant));
    let (cause, began, _) = run(&mut c, &rx, 1.0);
    assert_eq!(plant_fault(cause), Some(0x8130), "{cause:?}");
    let began = began.unwrap();
    assert!(
        began > 0.5 && began <= 0.5 + 0.1 + 0.002,
        "the stop began at {began} s"
    );
}

/// The orderly end turns off a drive's watch on the master only once the
/// drive is read back in its end state: a drive in Fault at the end keeps
/// it, so that it still acts by itself when the heartbeat stops (its power
/// stage is off, as a released end asks: the end is reached, the brake
/// watched holding).
#[test]
fn the_orderly_end_turns_off_the_watch_only_of_a_drive_seen_in_its_end_state() {
    let watching = |shared: &Shared| -> Vec<Option<u8>> {
        let mut bus = shared.bus.lock().unwrap();
        bus.nodes().map(|n| n.watching()).collect()
    };
    let fault = Injected::FaultBit {
        at_s: 0.2,
        code: 0x4310,
    };
    for (faults, after) in [(vec![], None), (vec![(2, fault)], Some(127))] {
        let (shared, started, _) = on_shared("knee", &faults);
        let (mut c, rx) = started.unwrap();
        for _ in 0..500 {
            c.tick();
        }
        assert_eq!(watching(&shared), vec![Some(127)], "{faults:?}");
        c.finish_plants();
        let (reached, what) = plant_end(&events(&rx)).unwrap();
        // Released either way (a drive in Fault has its power stage off),
        // its brake measured holding.
        assert!(reached, "{what}");
        assert!(what.contains("motor held by its brake"), "{what}");
        assert_eq!(watching(&shared), vec![after], "{faults:?}: {what}");
    }
}

/// Thera dies mid-motion (the knee ramping 40 deg in 2 s): once the drive
/// notices the master's loss and takes its abort option, the simulated
/// body's motion is measured against what the rig's hold promises — a
/// brake keeps the shank within 2 deg, dynamic braking (kt = 0.06 Nm/A,
/// R = 1.2 ohm: 30 Nm·s/rad at the joint) lets it sink no faster than 30
/// deg/s once the speed it had when the drive let go is damped away (in
/// 0.2 s), and with none it falls. Without the simulated holds every case
/// would fall alike; without the body moving while no SYNC comes, none
/// would move at all.
#[test]
fn a_master_lost_mid_motion_leaves_the_knee_as_its_hold_promises() {
    use thera_engine::rig::Hold;
    let dynamic = Hold::DynamicBraking {
        motor_damping_nms: 0.06 * 0.06 / 1.2,
    };
    let mut seen = Vec::new();
    for hold in [Hold::Brake, dynamic, Hold::None] {
        let (shared, started, _) = on_shared_with("knee", &[], |d| {
            d.drives.get_mut("motor").unwrap().hold = hold;
        });
        let (mut c, _rx) = started.unwrap_or_else(|e| panic!("{hold:?}: {e}"));
        move_into_flexion(&mut c);
        for _ in 0..1000 {
            c.tick();
        }
        let speed = c.snapshot().devices[0].telemetry[1];
        assert!(speed > 10.0, "{hold:?}: mid-motion at {speed} deg/s");
        assert!(c.stop_cause().is_none(), "{hold:?}");
        shared.dead.store(true, Ordering::SeqCst);
        drop(c);
        let mut bus = shared.bus.lock().unwrap();
        let mut waited = 0;
        while bus.nodes().next().unwrap().heartbeat_lost().is_none() {
            bus.idle(std::time::Duration::from_millis(1));
            waited += 1;
            assert!(waited < 400, "{hold:?}: the drive never noticed");
        }
        bus.mark();
        for _ in 0..1000 {
            bus.idle(std::time::Duration::from_millis(1));
        }
        let m = bus.motion().unwrap().clone();
        let (_, _, moved, _) = m.drives[0];
        // The speed it had when the drive let go damped away, how fast it
        // then sinks.
        bus.mark();
        for _ in 0..800 {
            bus.idle(std::time::Duration::from_millis(1));
        }
        let later = bus.motion().unwrap().clone();
        let fastest = later.drives[0].3;
        seen.push(format!("{hold:?}: {}", m.describe()));
        match hold {
            Hold::Brake => assert!(moved < 2.0, "{}", m.describe()),
            Hold::DynamicBraking { .. } => {
                assert!(fastest < 30.0, "{}", later.describe());
                assert!(moved > 2.0, "damped, not held: {}", m.describe());
            }
            _ => assert!(moved > 20.0 && m.drives[0].3 > 60.0, "{}", m.describe()),
        }
    }
    eprintln!("{}", seen.join("\n"));
}

/// The knee of the shipped rig on the shared loopback bus with its drive's
/// hold set to `hold`, moved 40 deg into flexion (seated, the shank then
/// held up against its weight), the angle envelope narrowed to `window`
/// (none: the hardware's), then ended as a completed protocol ends: the
/// loop run until its stop is over (the park with it), the plant's end,
/// then a second of the simulated body after it, nothing holding it but
/// the hold. The events, how far and how fast the shank moved in that
/// second, and where it was at the end.
fn ended_with(
    hold: thera_engine::rig::Hold,
    window: Option<(f64, f64)>,
) -> (
    Vec<EventKind>,
    thera_devices::canopen::Motion,
    f64,
    Option<String>,
) {
    let (shared, started, _) = on_shared_with("knee", &[], |d| {
        d.drives.get_mut("motor").expect("the knee's drive").hold = hold;
    });
    let (mut c, rx) = started.unwrap_or_else(|e| panic!("{hold:?}: {e}"));
    move_into_flexion(&mut c);
    for _ in 0..3000 {
        c.tick();
    }
    if let Some(w) = window {
        c.apply(
            2,
            Command::Limit(thera_engine::event::LimitRequest {
                device: 0,
                limit: 0,
                requested: w,
                by: thera_engine::event::Origin::Script,
            }),
        );
    }
    c.tick();
    assert!(c.stop_cause().is_none(), "{hold:?}");
    c.latch_all(StopCause::Completed);
    let mut n = 0;
    while !c.stop_over(KNEE.spec().stop.record_max_s()) {
        c.tick();
        n += 1;
        assert!(n < 60_000, "{hold:?}: the stop never ended");
    }
    c.finish_plants();
    let ev = events(&rx);
    let ends: Vec<_> = c.slots().iter().map(|s| s.end()).collect();
    let late = thera_engine::outcome::late_stop(&ends);
    let at = c.snapshot().devices[0].telemetry[0];
    drop(c);
    let mut bus = shared.bus.lock().expect("the shared bus");
    bus.mark();
    for _ in 0..1000 {
        bus.idle(std::time::Duration::from_millis(1));
    }
    let m = bus.motion().expect("marked").clone();
    (ev, m, at, late)
}

/// A seated shank held 40 deg into flexion on a drive whose declared hold
/// cannot keep it (dynamic braking, or none) is lowered under control to
/// where it hangs before the drive is released — measured at rest (at most
/// 4 deg/s, the motor carrying at most 1.5 Nm) — so that once let go it
/// stays there: within 2 deg over the next second. With a brake nothing is
/// lowered (the brake holds it where it is). Without the park the released
/// shank falls tens of degrees (the loopback test above measures 92 deg).
#[test]
fn the_orderly_end_lowers_a_shank_the_hold_cannot_keep_before_it_lets_go() {
    use thera_engine::rig::Hold;
    let dynamic = Hold::DynamicBraking {
        motor_damping_nms: 0.06 * 0.06 / 1.2,
    };
    for hold in [Hold::None, dynamic] {
        let (ev, moved, at, late) = ended_with(hold, None);
        let begun = ev
            .iter()
            .any(|e| matches!(e, EventKind::ParkBegin { device: 0, .. }));
        let rested = ev.iter().find_map(|e| match e {
            EventKind::ParkEnd {
                at_rest, after_s, ..
            } => Some((*at_rest, *after_s)),
            _ => None,
        });
        assert!(begun, "{hold:?}: {ev:?}");
        let (at_rest, after_s) = rested.unwrap_or_else(|| panic!("{hold:?}: {ev:?}"));
        assert!(at_rest, "{hold:?}: not at rest after {after_s} s");
        assert_eq!(late, None, "{hold:?}");
        let (_, _, deg, _) = moved.drives[0];
        assert!(deg < 2.0, "{hold:?}: {}", moved.describe());
        assert!(
            (75.0..=100.0).contains(&at),
            "{hold:?}: the shank hangs seated near 90 deg: {at}"
        );
        eprintln!(
            "{hold:?}: at rest at {at:.1} deg {after_s:.2} s into the lowering; then {}",
            moved.describe()
        );
    }
    let (ev, moved, _, late) = ended_with(Hold::Brake, None);
    assert!(
        !ev.iter().any(|e| matches!(e, EventKind::ParkBegin { .. })),
        "a brake holds: {ev:?}"
    );
    assert_eq!(late, None);
    assert!(moved.drives[0].2 < 2.0, "{}", moved.describe());
}

/// A park never leaves the envelope in force: with the angle window
/// narrowed short of where the shank hangs, the knee is lowered to the
/// window's edge and no further, is not at rest within the park's 30 s
/// (the motor still carrying the shank), and the session says so — not
/// lowered to its rest before it was let go: stop_not_safe.
#[test]
fn a_park_stays_in_the_envelope_and_says_when_it_cannot_reach_rest() {
    let (ev, _, at, late) = ended_with(thera_engine::rig::Hold::None, Some((0.0, 70.0)));
    let rested = ev.iter().find_map(|e| match e {
        EventKind::ParkEnd { at_rest, .. } => Some(*at_rest),
        _ => None,
    });
    assert_eq!(rested, Some(false), "{ev:?}");
    assert!(at <= 70.0 + 0.5, "within the window: {at}");
    let late = late.expect("not safe");
    assert!(
        late.contains("knee: not lowered to its rest within 30 s before it was let go"),
        "{late}"
    );
}

/// After a protective stop on the CANopen path the drives reach their safe
/// state within the knee's 0.3 s bound, and the bus goes quiet: the master
/// sends SYNCs only until the safe state is measured (its settling time
/// on), then those of the end's 0.1 s watch on the brake, and none after
/// its end. Measured for a drive's emergency, its fault bit and its lost
/// heartbeat: before the drives modelled the rig's brake, a faulted
/// drive's shank fell and the SYNCs went on for the whole 2.5 s the stop
/// is recorded.
#[test]
fn after_a_stop_the_drives_are_safe_within_the_bound_and_the_bus_goes_quiet() {
    let faults = [
        Injected::Emergency {
            at_s: 0.5,
            code: 0x2310,
        },
        Injected::FaultBit {
            at_s: 0.5,
            code: 0x4310,
        },
        Injected::HeartbeatStop { at_s: 0.5 },
    ];
    let stop = KNEE.spec().stop;
    for fault in faults {
        let (shared, started, _) = on_shared("knee", &[(2, fault)]);
        let (mut c, rx) = started.unwrap();
        move_into_flexion(&mut c);
        while c.stop_cause().is_none() {
            c.tick();
            assert!(c.t() < 2.0, "{fault:?}: no stop");
        }
        let at_stop = shared.syncs.load(Ordering::SeqCst);
        while !c.stop_over(stop.record_max_s()) {
            c.tick();
        }
        c.finish_plants();
        let ended = shared.syncs.load(Ordering::SeqCst);
        let ev = events(&rx);
        let after_s = ev
            .iter()
            .find_map(|e| match e {
                EventKind::StopReached { after_s, .. } => Some(*after_s),
                _ => None,
            })
            .unwrap_or_else(|| panic!("{fault:?}: no safe state: {ev:?}"));
        assert!(after_s <= stop.bound_s, "{fault:?}: safe after {after_s} s");
        let (reached, what) = plant_end(&ev).unwrap();
        assert!(reached, "{fault:?}: {what}");
        // The stop's SYNCs: to the safe state and its settling time (a
        // tick of each's quantisation), and the brake's watch.
        let most = ((after_s + stop.settle_s) * 1000.0).ceil() as u64 + 2 + 100;
        assert!(
            ended - at_stop <= most,
            "{fault:?}: {} SYNCs after the stop (at most {most})",
            ended - at_stop
        );
        drop(c);
        let quiet = shared.syncs.load(Ordering::SeqCst);
        assert_eq!(quiet, ended, "{fault:?}: nothing after the end");
        eprintln!(
            "{fault:?}: safe {after_s:.3} s after the stop; {} SYNCs from the stop to the end",
            ended - at_stop
        );
    }
}

/// A drive that lacks an input object the rig names is refused at
/// bring-up naming that object and the rig's sensor — not the PDO mapping
/// entry that would have carried it (the message blamed 0x1a00:02) — before
/// any PDO is configured or any drive enabled.
#[test]
fn a_drive_without_the_rig_s_input_object_is_refused_naming_it() {
    let (_, mut bus, names, dev) = knee_bus(&[]).unwrap();
    let drive = bus.nodes().next().unwrap();
    drive.dictionary().insert(
        0x2100,
        thera_canopen::od::Object::Record {
            name: "Nothing wired".into(),
            subs: Vec::new(),
        },
    );
    let scaling = Scaling::new(&knee::CANOPEN, &dev).unwrap();
    let Err(e) = CanopenPlant::start(&knee::CANOPEN, scaling, Box::new(bus), 0.001, &dev, names)
    else {
        panic!("started without the input object")
    };
    let said = e.to_string();
    assert!(
        said.contains("inputs.torque_nm (node 2 input 1, object 0x2100:01): node 2: "),
        "{said}"
    );
    assert!(!said.contains("0x1a00"), "{said}");
}

/// The frames a master sends through the shared bus, in order.
#[derive(Clone)]
struct Recording {
    bus: Shared,
    sent: Arc<Mutex<Vec<Frame>>>,
    /// Frames the master has received.
    received: Arc<std::sync::atomic::AtomicU64>,
}

impl Transport for Recording {
    fn send(&mut self, f: &Frame) -> Result<(), TransportError> {
        self.sent.lock().expect("the log").push(*f);
        self.bus.send(f)
    }
    fn recv(&mut self, t: std::time::Duration) -> Result<Option<Frame>, TransportError> {
        let f = self.bus.recv(t)?;
        if f.is_some() {
            self.received.fetch_add(1, Ordering::SeqCst);
        }
        Ok(f)
    }
}

impl thera_devices::canopen::PlantBus for Recording {
    fn is_simulated(&self) -> bool {
        true
    }
}

/// A drive found in Operation enabled with a torque target (left so by a
/// session that crashed: 200 per mille, 8 Nm at the knee) is made safe
/// before anything is reconfigured: the first SDO writes after the boot
/// are its target to zero and then Shutdown, read back, before any PDO's
/// parameter is written — where the drive went on pushing through the
/// whole PDO set-up until its target was zeroed.
#[test]
fn a_drive_left_enabled_is_made_safe_before_anything_is_reconfigured() {
    use thera_canopen::master::{Master, Timing};
    let (_, bus, names, dev) = knee_bus(&[]).unwrap();
    let shared = Shared::new(bus);
    {
        let mut left = Master::new(shared.clone(), Timing::default());
        left.boot(&[2]).unwrap();
        left.set_mode(2, thera_canopen::cia402::Mode::CyclicTorque)
            .unwrap();
        left.write(2, Address::new(0x6071, 0), &200i16.to_le_bytes())
            .unwrap();
        left.enable(2).unwrap();
    }
    assert_eq!(
        shared.drive_states(),
        vec![(2, PowerState::OperationEnabled)],
        "left enabled"
    );
    let rec = Recording {
        bus: shared.clone(),
        sent: Arc::new(Mutex::new(Vec::new())),
        received: Default::default(),
    };
    let scaling = Scaling::new(&knee::CANOPEN, &dev).unwrap();
    let plant = CanopenPlant::start(
        &knee::CANOPEN,
        scaling,
        Box::new(rec.clone()),
        0.001,
        &dev,
        names,
    )
    .unwrap();
    drop(plant);
    // The expedited SDO downloads to node 2 after the boot: (index, value).
    let sent = rec.sent.lock().unwrap();
    let writes: Vec<(u16, u32)> = sent
        .iter()
        .filter(|f| f.id() == 0x602 && f.data().len() == 8 && f.data()[0] & 0xE3 == 0x23)
        .map(|f| {
            let d = f.data();
            (
                u16::from_le_bytes([d[1], d[2]]),
                u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
            )
        })
        .collect();
    assert_eq!(writes[0], (0x6071, 0), "target zeroed first: {writes:x?}");
    assert_eq!(writes[1], (0x6040, 0x0006), "then Shutdown: {writes:x?}");
    let first_pdo = writes
        .iter()
        .position(|(i, _)| (0x1400..0x1C00).contains(i))
        .expect("PDOs configured");
    assert!(first_pdo > 1, "{writes:x?}");
}

/// Bring-up writes what a drive does on its own, and reads it back, on
/// every drive of every kind: 0x6007 and 0x605A as its hold gives them,
/// 0x605B = 0 (Shutdown comes only at rest, the hold takes the load) and
/// 0x605E = 2 (a fault slows the axis on the quick stop ramp first, where
/// the simulated drive's default, as many drives', lets it run free).
#[test]
fn every_drive_is_left_with_its_option_codes_read_back() {
    use thera_canopen::cia402;
    for kind in ["knee", "balance", "ankle", "moonwalker"] {
        let (shared, started, map) = on_shared(kind, &[]);
        let (_c, _rx) = started.unwrap_or_else(|e| panic!("{kind}: {e}"));
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../rigs/sim-canopen.toml");
        let Backend::Canopen(dev) = &Rig::load(&path).unwrap().devices[kind] else {
            panic!("{kind} on CANopen")
        };
        let mut bus = shared.bus.lock().unwrap();
        for n in bus.nodes().filter(|n| n.profile() == Profile::Drive) {
            let node = n.node();
            let hold = dev.drives.values().find(|d| d.node == node).unwrap().hold;
            let end = map.end.with(hold);
            let od = n.dictionary();
            let get = |i: u16| od.get_number(Address::new(i, 0)).unwrap();
            assert_eq!(
                get(cia402::ABORT_CONNECTION),
                i64::from(end.abort_option().code()),
                "{kind} {node}"
            );
            assert_eq!(
                get(cia402::QUICK_STOP_OPTION),
                i64::from(end.quick_stop_option().code()),
                "{kind} {node}"
            );
            assert_eq!(get(cia402::SHUTDOWN_OPTION), 0, "{kind} {node}");
            assert_eq!(get(cia402::FAULT_REACTION_OPTION), 2, "{kind} {node}");
        }
    }
}

/// The loopback bus with the nodes' answers held back for the SYNCs in
/// `stall` (as a drive that stalls, or a host that does not read its
/// adapter in time): they all come at once after it.
struct Stalling {
    inner: SimulatedBus,
    held: std::collections::VecDeque<Frame>,
    stall: std::ops::Range<u64>,
    syncs: Arc<std::sync::atomic::AtomicU64>,
    /// Frames still waiting after each SYNC's tick: (sync, waiting).
    waiting: Arc<Mutex<Vec<(u64, usize)>>>,
}

impl Transport for Stalling {
    fn send(&mut self, f: &Frame) -> Result<(), TransportError> {
        if f.id() == thera_canopen::nmt::SYNC_ID {
            let n = self.syncs.load(Ordering::SeqCst);
            // What waits after the last tick, before this one's SYNC.
            while let Some(x) = self.inner.recv(std::time::Duration::ZERO)? {
                self.held.push_back(x);
            }
            self.waiting.lock().expect("log").push((n, self.held.len()));
            self.syncs.fetch_add(1, Ordering::SeqCst);
        }
        self.inner.send(f)
    }
    fn recv(&mut self, t: std::time::Duration) -> Result<Option<Frame>, TransportError> {
        let n = self.syncs.load(Ordering::SeqCst);
        while let Some(x) = self.inner.recv(std::time::Duration::ZERO)? {
            self.held.push_back(x);
        }
        if self.stall.contains(&n) {
            let _ = t;
            return Ok(None);
        }
        Ok(self.held.pop_front())
    }
}

impl thera_devices::canopen::PlantBus for Stalling {
    fn is_simulated(&self) -> bool {
        true
    }
}

/// Feedback is fresh after a stall: with the drive's answers held back
/// for 8 SYNCs and then delivered all at once, the next tick takes every
/// waiting sample (the newest of each TPDO wins, the older ones counted),
/// and nothing is left waiting from then on. Before, each tick took the
/// oldest complete set and stopped: 8 cycles of TPDOs stayed queued for
/// the rest of the session, the knee's feedback 8 ticks old with no stop.
/// (8 silent ticks are within the 10 ms stale bound: no stale stop.)
#[test]
fn feedback_late_after_a_stall_is_caught_up_at_once() {
    let (_, bus, names, dev) = knee_bus(&[]).unwrap();
    let syncs = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let waiting = Arc::new(Mutex::new(Vec::new()));
    let stalling = Stalling {
        inner: bus,
        held: Default::default(),
        stall: 500..508,
        syncs: syncs.clone(),
        waiting: waiting.clone(),
    };
    let scaling = Scaling::new(&knee::CANOPEN, &dev).unwrap();
    let plant = CanopenPlant::start(
        &knee::CANOPEN,
        scaling,
        Box::new(stalling),
        0.001,
        &dev,
        names,
    )
    .unwrap();
    let (mut c, rx) = rig(&KNEE, Box::new(KneeController::new()), Box::new(plant));
    move_into_flexion(&mut c);
    for _ in 0..1000 {
        c.tick();
    }
    assert_eq!(c.stop_cause(), None, "{:?}", events(&rx));
    let waiting = waiting.lock().unwrap().clone();
    let during: usize = waiting
        .iter()
        .filter(|(n, _)| (500..508).contains(n))
        .map(|(_, w)| *w)
        .max()
        .unwrap();
    assert!(during > 10, "the stall held frames back: {during}");
    let after: Vec<_> = waiting
        .iter()
        .filter(|(n, w)| *n >= 510 && *w > 0)
        .collect();
    assert!(
        after.is_empty(),
        "frames still waiting after the stall: {:?}",
        &after[..after.len().min(5)]
    );
    c.finish_plants();
    let (_, what) = plant_end(&events(&rx)).unwrap();
    assert!(
        what.contains("late TPDO samples were superseded by newer ones"),
        "{what}"
    );
}

/// The bus load computed from a device's PDO layout is what its session
/// puts on the bus: for each shipped kind at its rate, the frames each way
/// counted over 2 s of a session on the loopback bus are the computed
/// frames a second within 1 %, and the shares are the benchmark's (knee
/// 42-50 %, balance 23-27 %, MoonWalker 49-60 %, ankle at 500 Hz 34-41 %).
/// The ankle at 1 kHz (66-80 %) is refused, past the 70 % a rig may use.
#[test]
fn the_bus_load_computed_from_the_layout_is_what_the_session_sends() {
    use thera_devices::canopen::check;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../rigs/sim-canopen.toml");
    let rig_file = Rig::load(&path).unwrap();
    for (kind, share) in [
        ("knee", (0.42, 0.50)),
        ("balance", (0.23, 0.27)),
        ("moonwalker", (0.49, 0.60)),
        ("ankle", (0.34, 0.41)),
    ] {
        let Backend::Canopen(dev) = &rig_file.devices[kind] else {
            panic!("{kind}")
        };
        let (k, build, map) = DEVICES
            .iter()
            .find(|(k, _, _)| k.spec().kind == kind)
            .unwrap();
        let map = map.unwrap();
        let rate = k.spec().control_rate_hz;
        let load = check(map, dev, rate).unwrap_or_else(|e| panic!("{kind}: {e}"));
        let (lo, hi) = load.share();
        assert!(
            (lo - share.0).abs() < 0.01 && (hi - share.1).abs() < 0.01,
            "{kind}: {}",
            load.describe()
        );
        // Counted in a session.
        let scaling = Scaling::new(map, dev).unwrap();
        let parts = build(&PatientProfile::default_patient(), 1).unwrap();
        let names = parts.plant.sensor_names();
        let bus = SimulatedBus::new(
            map,
            &scaling,
            parts.plant,
            1.0 / rate,
            dev.heartbeat_ms,
            &[],
        )
        .unwrap();
        let rec = Recording {
            bus: Shared::new(bus),
            sent: Arc::new(Mutex::new(Vec::new())),
            received: Default::default(),
        };
        let plant =
            CanopenPlant::start(map, scaling, Box::new(rec.clone()), 1.0 / rate, dev, names)
                .unwrap();
        let (mut c, _rx) = rig(*k, parts.controller, Box::new(plant));
        // From the first tick on: the bring-up's SDO is not cyclic.
        let (sent0, recv0) = (
            rec.sent.lock().unwrap().len() as f64,
            rec.received.load(Ordering::SeqCst) as f64,
        );
        let ticks = (2.0 * rate) as usize;
        for _ in 0..ticks {
            c.tick();
        }
        let sent = rec.sent.lock().unwrap().len() as f64 - sent0;
        let received = rec.received.load(Ordering::SeqCst) as f64 - recv0;
        let (to, from) = load.frames_per_s;
        assert!(
            (sent / 2.0 - to).abs() <= 0.01 * to,
            "{kind}: sent {sent} in 2 s, computed {to}/s"
        );
        assert!(
            (received / 2.0 - from).abs() <= 0.01 * from,
            "{kind}: received {received} in 2 s, computed {from}/s"
        );
    }
    let Backend::Canopen(ankle) = &rig_file.devices["ankle"] else {
        panic!("ankle")
    };
    let map = &thera_devices::ankle::CANOPEN;
    let e = check(map, ankle, 1000.0).unwrap_err().to_string();
    assert!(
        e.contains("at 1000 Hz") && e.contains("past what a rig may use"),
        "{e}"
    );
}

/// Bring-up identifies each node before it writes anything: a drive whose
/// product code is not the one the rig names is refused, naming both
/// (the simulated drive's is 0x54480001); the right one starts; a node
/// whose device type is not a CiA 402 drive's, where the rig puts a drive,
/// is refused with its profile.
#[test]
fn a_node_that_is_not_the_rig_s_drive_is_refused_before_anything_is_written() {
    let (_, bus, names, mut dev) = knee_bus(&[]).unwrap();
    dev.drives.get_mut("motor").unwrap().product_code = Some(0x0006_0000);
    let scaling = Scaling::new(&knee::CANOPEN, &dev).unwrap();
    let Err(e) = CanopenPlant::start(&knee::CANOPEN, scaling, Box::new(bus), 0.001, &dev, names)
    else {
        panic!("started another drive")
    };
    assert!(
        e.to_string().contains(
            "node 2: its identity 0x1018:02 (product_code) is 0x54480001, where the rig's drives.motor.product_code is 0x00060000"
        ),
        "{e}"
    );
    let (_, bus, names, mut dev) = knee_bus(&[]).unwrap();
    dev.drives.get_mut("motor").unwrap().product_code = Some(thera_canopen::drive::PRODUCT_CODE);
    dev.drives.get_mut("motor").unwrap().vendor_id = Some(thera_canopen::drive::VENDOR_ID);
    let scaling = Scaling::new(&knee::CANOPEN, &dev).unwrap();
    CanopenPlant::start(&knee::CANOPEN, scaling, Box::new(bus), 0.001, &dev, names)
        .expect("the rig's drive starts");
    let (_, mut bus, names, dev) = knee_bus(&[]).unwrap();
    {
        use thera_canopen::od::{Access, DataType, Default, Object, Variable};
        // An I/O module's device type, kept through the boot's reset.
        bus.nodes().next().unwrap().dictionary().insert(
            0x1000,
            Object::Var(Variable::new(
                "Device type",
                DataType::Unsigned32,
                Access::ReadOnly,
                Default::Number(i64::from(thera_canopen::drive::IO_DEVICE_TYPE)),
            )),
        );
    }
    let scaling = Scaling::new(&knee::CANOPEN, &dev).unwrap();
    let Err(e) = CanopenPlant::start(&knee::CANOPEN, scaling, Box::new(bus), 0.001, &dev, names)
    else {
        panic!("started an I/O node as a drive")
    };
    assert!(
        e.to_string()
            .contains("node 2: device type 0x1000 = 0x00040191 (profile 401), where the rig puts a drive (CiA 402) on that node id"),
        "{e}"
    );
}
