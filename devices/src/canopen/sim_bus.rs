//! The loopback bus of a dry-run on CANopen: simulated drive nodes with the
//! kind's simulated body behind them, served in step with the master — a
//! frame sent is answered at once, so a dry-run through the whole CANopen
//! path stays deterministic in virtual time. On SYNC each enabled drive's
//! target torque moves the body for one control period, and the body's
//! measured state, in drive units, is what the TPDOs then carry.

use std::collections::VecDeque;
use std::time::Duration;

use thera_canopen::cia402::State as PowerState;
use thera_canopen::drive::{obj, DriveNode};
use thera_canopen::drive_sim::{DriveSim, Fault};
use thera_canopen::frame::Frame;
use thera_canopen::nmt;
use thera_canopen::sdo::Address;
use thera_canopen::transport::{Transport, TransportError};
use thera_engine::device::{Activity, DeviceError};

use super::plant::{layout, NodeLayout, PlantBus};
use super::scaling::{self, Scaling};
use super::{Map, SimulatedPlant, Source, Target};

/// Simulated drive and I/O nodes and the body behind them, on one
/// in-process bus (with the faults injected into each node, by node id).
pub struct SimulatedBus {
    map: &'static Map,
    scaling: Scaling,
    layouts: Vec<NodeLayout>,
    sims: Vec<DriveSim>,
    body: SimulatedPlant,
    dt: f64,
    sensors: Vec<f64>,
    command: Vec<f64>,
    queue: VecDeque<Frame>,
}

impl SimulatedBus {
    /// The nodes of `scaling`'s drives and inputs with `body` behind them,
    /// one SYNC every `dt` s, each node's heartbeat every `heartbeat_ms`.
    pub fn new(
        map: &'static Map,
        scaling: &Scaling,
        mut body: SimulatedPlant,
        dt: f64,
        heartbeat_ms: u16,
        faults: &[(u8, Fault)],
    ) -> Result<SimulatedBus, DeviceError> {
        let layouts = layout(map, scaling)?;
        let sims = layouts
            .iter()
            .map(|l| {
                let mine: Vec<Fault> = faults
                    .iter()
                    .filter(|(n, _)| *n == l.node)
                    .map(|(_, f)| *f)
                    .collect();
                let seed = u64::from(l.node);
                match l.drive {
                    Some(k) => {
                        let mut sim = DriveSim::new(l.node, dt, heartbeat_ms, &mine, seed);
                        sim.set_counts_per_rev(scaling.drives[k].2.counts_per_rev.round() as i32);
                        sim
                    }
                    None => DriveSim::io(l.node, dt, heartbeat_ms, &mine, seed),
                }
            })
            .collect();
        let mut sensors = vec![0.0; map.sensors.len()];
        // The state the session starts from.
        body.sense(&mut sensors);
        let mut bus = SimulatedBus {
            map,
            scaling: scaling.clone(),
            layouts,
            sims,
            body,
            dt,
            sensors,
            command: vec![0.0; map.actuators.len()],
            queue: VecDeque::new(),
        };
        bus.publish();
        Ok(bus)
    }

    /// The body's measured state into the nodes' dictionaries.
    fn publish(&mut self) {
        for (l, sim) in self.layouts.iter().zip(self.sims.iter_mut()) {
            if let Some(k) = l.drive {
                let (name, axis, d) = self.scaling.drives[k];
                let counts = self
                    .map
                    .sensors
                    .iter()
                    .position(|(_, s)| *s == (Source::Position { drive: name }))
                    .map(|s| scaling::counts(&d, axis, self.sensors[s]));
                if let Some(c) = counts {
                    if let Some(emcy) = sim.set_actual(c, 0, 0) {
                        self.queue.push_back(emcy);
                    }
                }
            }
            let index = if l.is_io() {
                obj::ANALOGUE_INPUTS
            } else {
                obj::AUX_INPUTS
            };
            for (s, input) in &l.inputs {
                let raw = scaling::input_raw(&self.scaling.inputs[s], self.sensors[*s], l.is_io());
                sim.node()
                    .dictionary()
                    .set_number(Address::new(index, *input), i64::from(raw));
            }
        }
    }

    /// One control period: each enabled drive's target applied to the
    /// body (a disabled drive gives no torque, and a disabled positioning
    /// axis stays where it is), its state measured and published, the
    /// nodes' heartbeats and events.
    fn cycle(&mut self) {
        for (l, sim) in self.layouts.iter().zip(self.sims.iter_mut()) {
            let (Some(k), Some((target, a))) = (l.drive, l.target) else {
                continue;
            };
            let (name, axis, d) = self.scaling.drives[k];
            let enabled = sim.node().power_state() == PowerState::OperationEnabled;
            let od = sim.node().dictionary();
            self.command[a] = match target {
                Target::Effort { .. } if enabled => {
                    let pm = od
                        .get_number(Address::new(obj::TARGET_TORQUE, 0))
                        .unwrap_or(0);
                    scaling::effort(&d, axis, pm as i16)
                }
                Target::Effort { .. } => 0.0,
                Target::Position { .. } if enabled => {
                    let c = od
                        .get_number(Address::new(obj::TARGET_POSITION, 0))
                        .unwrap_or(0);
                    scaling::position(&d, axis, c as i32)
                }
                Target::Position { .. } => self
                    .map
                    .sensors
                    .iter()
                    .position(|(_, s)| *s == (Source::Position { drive: name }))
                    .map_or(0.0, |s| self.sensors[s]),
            };
        }
        self.body.actuate(&self.command, self.dt);
        let status = self.body.sense(&mut self.sensors);
        self.publish();
        if status.fault.is_some() {
            // The body's own fault: the drives fault with a device
            // hardware error, and say so by EMCY.
            for (l, sim) in self.layouts.iter().zip(self.sims.iter_mut()) {
                if !l.is_io() {
                    let f = sim.node().fault(0x5000);
                    self.queue.push_back(f);
                }
            }
        }
        for sim in &mut self.sims {
            let frames = sim.tick();
            self.queue.extend(frames);
        }
    }
}

impl SimulatedBus {
    /// `elapsed` of the wall clock with no SYNC (`thera drive-sim` between
    /// a master's frames, or after it is gone): each node's timers run —
    /// a drive watching the master's heartbeat takes its abort connection
    /// option once that has been silent too long — and the frames they give
    /// are queued; the body waits for the next SYNC.
    pub fn idle(&mut self, elapsed: Duration) {
        let us = u64::try_from(elapsed.as_micros()).unwrap_or(u64::MAX);
        for sim in &mut self.sims {
            let frames = sim.idle(us);
            self.queue.extend(frames);
        }
    }

    /// The simulated nodes, drives first, as the device's layout orders
    /// them.
    pub fn nodes(&mut self) -> impl Iterator<Item = &mut DriveNode> {
        self.sims.iter_mut().map(DriveSim::node)
    }
}

impl Transport for SimulatedBus {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        if frame.id() == nmt::SYNC_ID && !frame.is_remote() {
            self.cycle();
        }
        for sim in &mut self.sims {
            let answers = sim.on_frame(frame);
            self.queue.extend(answers);
        }
        Ok(())
    }

    fn recv(&mut self, _timeout: Duration) -> Result<Option<Frame>, TransportError> {
        Ok(self.queue.pop_front())
    }
}

impl PlantBus for SimulatedBus {
    fn set_activity(&mut self, activity: Activity) {
        self.body.set_activity(activity);
    }
    fn is_simulated(&self) -> bool {
        true
    }
}
