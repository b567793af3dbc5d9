//! No allocation on a control thread after its start. A counting global
//! allocator counts what the thread running the control loop allocates
//! while it is counting; each device kind — on its simulated backend, and
//! through the CANopen path with its frame log — runs as the real-time
//! backend runs it (operator and script commands taken from their
//! channels, snapshots published on a latest-value channel, rows handed
//! to a recorder that returns the blocks) for thousands of ticks after a
//! warm-up, and must allocate nothing. The simulated drive nodes of the
//! loopback bus stand for hardware: what they allocate is not counted.

#![allow(clippy::unwrap_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use crossbeam::channel::{bounded, Receiver, Sender};
use thera_canopen::frame::Frame;
use thera_canopen::transport::{Transport, TransportError};
use thera_devices::canopen::{CanopenPlant, PlantBus, Scaling, SimulatedBus};
use thera_devices::DEVICES;
use thera_engine::control::{Command, ControlLoop, Slot, Snapshot};
use thera_engine::device::{Activity, Controller, DeviceKind, Plant};
use thera_engine::envelope::Envelope;
use thera_engine::patient::PatientProfile;
use thera_engine::rig::{Backend, Rig};
use thera_engine::rows::{RecordMsg, RowPool};

/// Counts allocations made by a thread while its `COUNTING` is set.
struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    let _ = COUNTING.try_with(|c| {
        if c.get() {
            let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        }
    });
}

// SAFETY: every call is passed on to the system allocator unchanged; the
// counting touches only const-initialised thread-locals, which allocate
// nothing.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's layout, passed on.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: the caller's block and layout, passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations on this thread while `f` runs.
fn allocations_in(f: impl FnOnce()) -> u64 {
    ALLOCATIONS.with(|n| n.set(0));
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.with(|n| n.get())
}

/// The loopback bus, its nodes not counted: they stand for hardware.
struct Uncounted(SimulatedBus);

fn uncounted<T>(f: impl FnOnce() -> T) -> T {
    let was = COUNTING.with(|c| c.replace(false));
    let out = f();
    COUNTING.with(|c| c.set(was));
    out
}

impl Transport for Uncounted {
    fn send(&mut self, f: &Frame) -> Result<(), TransportError> {
        uncounted(|| self.0.send(f))
    }
    fn recv(&mut self, t: Duration) -> Result<Option<Frame>, TransportError> {
        uncounted(|| self.0.recv(t))
    }
}

impl PlantBus for Uncounted {
    fn set_activity(&mut self, activity: Activity) {
        uncounted(|| self.0.set_activity(activity))
    }
    fn is_simulated(&self) -> bool {
        true
    }
}

/// A recorder's stand-in on its own thread: takes what the loop sends,
/// returns the row blocks to their pool.
fn recorder(rx: Receiver<RecordMsg>, recycle: Sender<Box<thera_engine::rows::RowBlock>>) {
    std::thread::spawn(move || {
        while let Ok(m) = rx.recv() {
            match m {
                RecordMsg::Rows(b) => {
                    let _ = recycle.send(b);
                }
                RecordMsg::Event(_) => {}
                RecordMsg::Finish => break,
            }
        }
    });
}

/// The loop of `kind` with `controller` and `plant`, set up as a real-time
/// session sets it up (rows in pooled blocks that never grow, a bounded
/// channel to the recorder, the loop never waiting on it).
fn realtime_loop(
    kind: &'static dyn DeviceKind,
    controller: Box<dyn Controller>,
    plant: Box<dyn Plant>,
) -> ControlLoop {
    let spec = kind.spec();
    let (tx, rx) = bounded::<RecordMsg>(65_536);
    let pool = RowPool::new(
        spec.telemetry_len(),
        RowPool::rows_within(100.0, thera_engine::rows::BLOCK_S, spec.telemetry_len()),
        64,
    );
    recorder(rx, pool.recycler());
    let slot = Slot::new(
        spec.kind.into(),
        kind,
        controller,
        plant,
        Envelope::hardware(spec),
    );
    ControlLoop::new(
        vec![slot],
        spec.control_rate_hz,
        (spec.control_rate_hz / 100.0).round() as u64,
        (tx, pool),
        false,
        3600.0,
    )
}

/// `ticks` ticks as the real-time backend's control thread runs them:
/// pending commands taken, a tick, a snapshot published every ten.
fn run(c: &mut ControlLoop, ticks: u64, channels: &Channels) {
    for n in 1..=ticks {
        c.apply_pending(&channels.cmd_rx);
        c.apply_pending(&channels.op_rx);
        c.tick();
        if n % 10 == 0 {
            let s = c.snapshot();
            if channels.snap_tx.try_send(s).is_err() {
                let _ = channels.snap_rx.try_recv();
                let _ = channels.snap_tx.try_send(s);
            }
        }
    }
}

/// The channels of a real-time session's control thread.
struct Channels {
    cmd_rx: Receiver<(u64, Command)>,
    op_rx: Receiver<(u64, Command)>,
    snap_tx: Sender<Snapshot>,
    snap_rx: Receiver<Snapshot>,
    _cmd_tx: Sender<(u64, Command)>,
    _op_tx: Sender<(u64, Command)>,
}

fn channels() -> Channels {
    let (cmd_tx, cmd_rx) = bounded(1024);
    let (op_tx, op_rx) = bounded(256);
    let (snap_tx, snap_rx) = bounded(1);
    Channels {
        cmd_rx,
        op_rx,
        snap_tx,
        snap_rx,
        _cmd_tx: cmd_tx,
        _op_tx: op_tx,
    }
}

/// Warm up, then count: no allocation in `ticks` ticks.
fn allocates_nothing(what: &str, mut c: ControlLoop) {
    let ch = channels();
    // The warm-up: the first row blocks taken and returned, every lazy
    // first use behind.
    run(&mut c, 3000, &ch);
    let n = allocations_in(|| run(&mut c, 10_000, &ch));
    assert_eq!(
        n, 0,
        "{what}: {n} allocations in 10,000 ticks on the control thread"
    );
    assert!(c.stop_cause().is_none(), "{what}: {:?}", c.stop_cause());
}

/// The counter counts: an allocation in the window is seen, one outside
/// it is not.
#[test]
fn the_counter_sees_an_allocation_on_its_thread() {
    let outside = vec![0u8; 64];
    let n = allocations_in(|| {
        let v: Vec<u8> = std::hint::black_box(Vec::with_capacity(64));
        drop(v);
    });
    assert_eq!(n, 1);
    drop(outside);
    assert_eq!(allocations_in(|| {}), 0);
}

/// The knee moving through a motion primitive to its end, and holding.
#[test]
fn a_motion_to_its_end_allocates_nothing_on_the_control_thread() {
    use thera_devices::knee::{self, mode};
    use thera_engine::event::{ModeChange, Origin, PrimitiveStart};
    let parts = knee::build_simulated(&PatientProfile::default_patient(), 1).unwrap();
    let mut c = realtime_loop(&knee::KNEE, parts.controller, parts.plant);
    let ch = channels();
    run(&mut c, 3000, &ch);
    c.apply(
        1,
        Command::SetMode(ModeChange {
            device: 0,
            mode: mode::POSITION,
            by: Origin::Script,
        }),
    );
    run(&mut c, 100, &ch);
    let a0 = c.snapshot().devices[0].telemetry[0];
    c.apply(
        2,
        Command::Primitive(PrimitiveStart {
            device: 0,
            primitive: 0,
            args: [a0 + 30.0, 2.0, 0.0, 0.0],
            n: 2,
        }),
    );
    let n = allocations_in(|| run(&mut c, 5000, &ch));
    assert_eq!(n, 0, "{n} allocations while the knee moved");
    let a = c.snapshot().devices[0].telemetry[0];
    assert!(
        a - a0 > 20.0,
        "the knee moved towards its target: {a0} -> {a}"
    );
    assert!(
        !c.snapshot().devices[0].busy,
        "the motion ended in the window"
    );
}

#[test]
fn no_device_allocates_on_its_control_thread_on_the_simulated_backend() {
    for (kind, build, _) in DEVICES {
        let parts = build(&PatientProfile::default_patient(), 1).unwrap();
        let c = realtime_loop(*kind, parts.controller, parts.plant);
        allocates_nothing(&format!("{} simulated", kind.spec().kind), c);
    }
}

#[test]
fn no_device_allocates_on_its_control_thread_through_the_canopen_path() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../rigs/sim-canopen.toml");
    let rig = Rig::load(&path).unwrap();
    let dir = std::env::temp_dir().join(format!("thera-no-alloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (kind, build, map) in DEVICES {
        let name = kind.spec().kind;
        let Backend::Canopen(dev) = &rig.devices[name] else {
            panic!("{name} is on CANopen in the shipped rig")
        };
        let map = map.unwrap();
        let scaling = Scaling::new(map, dev).unwrap();
        let parts = build(&PatientProfile::default_patient(), 1).unwrap();
        let names = parts.plant.sensor_names();
        let dt = 1.0 / kind.spec().control_rate_hz;
        let bus = SimulatedBus::new(map, &scaling, parts.plant, dt, dev.heartbeat_ms, &[]).unwrap();
        let mut plant =
            CanopenPlant::start(map, scaling, Box::new(Uncounted(bus)), dt, dev, names).unwrap();
        plant
            .start_frame_log(&dir.join(format!("{name}.candump.log")), false)
            .unwrap();
        let c = realtime_loop(*kind, parts.controller, Box::new(plant));
        allocates_nothing(&format!("{name} on CANopen"), c);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
