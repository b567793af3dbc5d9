//! Benchmarks of the CANopen path (`cargo bench -p thera --bench canopen`),
//! measured in one process run:
//!
//! 1. what the CANopen path costs against the simulated backend: the knee
//!    stretch dry-run (stiff knee) through `rigs/sim-canopen.toml` and
//!    without it, in interleaved rounds; medians, their ratio, and the
//!    difference per control tick;
//! 2. the bus load of each device on CANopen at its control rate: frames
//!    per second each way, bits per second (a standard frame is 47 + 8·n
//!    bits for n data bytes, and at most ⌊(34 + 8·n − 1)/4⌋ stuff bits
//!    more), and the share of a 1 Mbit/s bus;
//! 3. the time from SYNC to the last TPDO's return through the simulated
//!    drive nodes (in process: the drive simulator's own cost).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use thera_canopen::frame::Frame;
use thera_canopen::transport::{Transport, TransportError};
// A frame's bits, nominal and with the most stuff bits: the rig check's count.
use thera_devices::canopen::frame_bits;
use thera_devices::canopen::{CanopenPlant, PlantBus, Scaling, SimulatedBus, Source, Target};
use thera_devices::knee::KNEE;
use thera_devices::{SimRegistry, DEVICES};
use thera_engine::clock::Stopwatch;
use thera_engine::device::{DeviceKind, Plant};
use thera_engine::patient::PatientProfile;
use thera_engine::prepare::SessionOptions;
use thera_engine::rig::{Backend, Rig};
use thera_engine::session::{run_session, SessionControls};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn rig() -> Rig {
    Rig::load(&root().join("rigs/sim-canopen.toml")).expect("the shipped rig")
}

/// One dry-run of the knee stretch; (simulated s, wall s).
fn dry_run(with_rig: bool) -> (f64, f64) {
    let mut o = SessionOptions::new(root().join("protocols/knee_progressive_stretch.rhai"));
    o.patient =
        PatientProfile::load(&root().join("protocols/patients/stiff_knee.toml")).expect("patient");
    let out = std::env::temp_dir().join(format!("thera-bench-canopen-{}", std::process::id()));
    o.out_root = Some(out.clone());
    if with_rig {
        o.rig = Some(rig());
    }
    let w = Stopwatch::start();
    let r = run_session(&o, &SimRegistry, &SessionControls::default(), None).expect("session");
    let wall = w.elapsed_s();
    let _ = std::fs::remove_dir_all(out);
    (r.report.duration_s, wall)
}

/// What crossed the bus.
#[derive(Default)]
struct Counts {
    /// Data bytes of each frame the master sent.
    sent: Vec<usize>,
    /// Data bytes of each frame the nodes sent.
    received: Vec<usize>,
    /// Seconds from each SYNC to the last frame it brought back.
    sync_to_last: Vec<f64>,
    since_sync: Option<Stopwatch>,
    /// Seconds from the last SYNC to the newest frame back.
    last_back: Option<f64>,
}

/// The simulated bus, counting every frame each way.
struct Counting {
    bus: SimulatedBus,
    counts: Arc<Mutex<Counts>>,
}

impl Transport for Counting {
    fn send(&mut self, f: &Frame) -> Result<(), TransportError> {
        let mut c = self.counts.lock().expect("counts");
        c.sent.push(f.len());
        if f.id() == 0x080 {
            if let Some(last) = c.last_back.take() {
                c.sync_to_last.push(last);
            }
            c.since_sync = Some(Stopwatch::start());
        }
        drop(c);
        self.bus.send(f)
    }
    fn recv(&mut self, t: Duration) -> Result<Option<Frame>, TransportError> {
        let f = self.bus.recv(t)?;
        let mut c = self.counts.lock().expect("counts");
        if let Some(f) = &f {
            c.received.push(f.len());
            c.last_back = c.since_sync.as_ref().map(Stopwatch::elapsed_s);
        }
        Ok(f)
    }
}

impl PlantBus for Counting {
    fn is_simulated(&self) -> bool {
        true
    }
}

fn main() {
    // 1.
    let rounds = 5;
    let (mut sim, mut can, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    let mut simulated_s = 0.0;
    for _ in 0..rounds {
        let (s, a) = dry_run(false);
        let (_, b) = dry_run(true);
        simulated_s = s;
        sim.push(a);
        can.push(b);
        ratio.push(b / a);
    }
    let (ms, mc) = (median(sim), median(can));
    let ticks = simulated_s * KNEE.spec().control_rate_hz;
    println!(
        "knee stretch dry-run ({simulated_s:.1} s simulated): simulated backend median {ms:.3} s wall ({:.0}x real time), \
         CANopen path median {mc:.3} s ({:.0}x); CANopen/simulated = {:.1} (median of {rounds} rounds); \
         the CANopen path adds {:.2} us a control tick",
        simulated_s / ms,
        simulated_s / mc,
        median(ratio),
        (mc - ms) / ticks * 1e6
    );
    // 2 and 3: ten seconds of each device under a steady command (a small
    // effort; a positioning axis held where it is), every frame after the
    // bring-up counted.
    let r = rig();
    for (kind, b) in &r.devices {
        let Backend::Canopen(dev) = b else {
            println!("{kind}: simulated in the shipped rig: no bus load");
            continue;
        };
        let Some((device, build, Some(map))) = DEVICES
            .iter()
            .find(|(k, _, _)| k.spec().kind == kind.as_str())
        else {
            panic!("{kind}: no CANopen map")
        };
        let rate = device.spec().control_rate_hz;
        let dt = 1.0 / rate;
        let scaling = Scaling::new(map, dev).expect("scaling");
        let mut body = build(&PatientProfile::default_patient(), 1)
            .expect("body")
            .plant;
        let names = body.sensor_names();
        let mut sensors = vec![0.0; names.len()];
        body.sense(&mut sensors);
        let command: Vec<f64> = map
            .actuators
            .iter()
            .map(|(_, t)| match t {
                Target::Effort { .. } => 0.5,
                Target::Position { drive } => map
                    .sensors
                    .iter()
                    .position(|(_, s)| *s == Source::Position { drive })
                    .map_or(0.0, |s| sensors[s]),
            })
            .collect();
        let counts = Arc::new(Mutex::new(Counts::default()));
        let bus = Counting {
            bus: SimulatedBus::new(map, &scaling, body, dt, dev.heartbeat_ms, &[]).expect("bus"),
            counts: counts.clone(),
        };
        let mut plant =
            CanopenPlant::start(map, scaling, Box::new(bus), dt, dev, names).expect("bring-up");
        *counts.lock().expect("counts") = Counts::default();
        let seconds = 10.0;
        for _ in 0..(seconds * rate) as usize {
            plant.sense(&mut sensors);
            plant.actuate(&command, dt);
        }
        drop(plant);
        let c = counts.lock().expect("counts");
        let bits = |v: &[usize]| -> (f64, f64) {
            v.iter()
                .map(|n| frame_bits(*n))
                .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
        };
        let (sent_bits, sent_worst) = bits(&c.sent);
        let (recv_bits, recv_worst) = bits(&c.received);
        let per_s = |x: f64| x / seconds;
        println!(
            "{kind} at {rate:.0} Hz: master → nodes {:.0} frames/s, nodes → master {:.0} frames/s; \
             {:.0} kbit/s nominal, {:.0} kbit/s with the most stuff bits: {:.0} % to {:.0} % of a 1 Mbit/s bus",
            per_s(c.sent.len() as f64),
            per_s(c.received.len() as f64),
            per_s(sent_bits + recv_bits) / 1e3,
            per_s(sent_worst + recv_worst) / 1e3,
            per_s(sent_bits + recv_bits) / 1e4,
            per_s(sent_worst + recv_worst) / 1e4,
        );
        println!(
            "{kind}: SYNC to the last TPDO back through the simulated drive node: median {:.2} us (in process)",
            median(c.sync_to_last.clone()) * 1e6
        );
    }
}
