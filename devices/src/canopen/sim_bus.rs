//! The loopback bus of a dry-run on CANopen: simulated drive nodes with the
//! kind's simulated body behind them, served in step with the master — a
//! frame sent is answered at once, so a dry-run through the whole CANopen
//! path stays deterministic in virtual time. On SYNC each enabled drive's
//! target torque moves the body for one control period, and the body's
//! measured state, in drive units, is what the TPDOs then carry.

use std::collections::VecDeque;
use std::time::Duration;

use thera_canopen::cia402::State as PowerState;
use thera_canopen::drive::obj;
use thera_canopen::drive_sim::{DriveSim, Fault};
use thera_canopen::frame::Frame;
use thera_canopen::nmt;
use thera_canopen::sdo::Address;
use thera_canopen::transport::{Transport, TransportError};
use thera_engine::device::{Activity, DeviceError};

use super::plant::{layout, NodeLayout, PlantBus};
use super::scaling::{self, Scaling};
use super::{Map, SimulatedPlant, Source, Target};

/// Simulated drive nodes and the body behind them, on one in-process bus
/// (with the faults injected into each node, by node id).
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
    /// The nodes of `scaling`'s drives with `body` behind them, one SYNC
    /// every `dt` s, each node's heartbeat every `heartbeat_ms`.
    pub fn new(
        map: &'static Map,
        scaling: &Scaling,
        mut body: SimulatedPlant,
        dt: f64,
        heartbeat_ms: u16,
        faults: &[(u8, Fault)],
    ) -> Result<SimulatedBus, DeviceError> {
        let layouts = layout(scaling)?;
        let sims = layouts
            .iter()
            .map(|l| {
                let mine: Vec<Fault> = faults
                    .iter()
                    .filter(|(n, _)| *n == l.node)
                    .map(|(_, f)| *f)
                    .collect();
                let mut sim = DriveSim::new(l.node, dt, heartbeat_ms, &mine, u64::from(l.node));
                sim.set_counts_per_rev(scaling.drives[l.drive].1.counts_per_rev.round() as i32);
                sim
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
            let (name, d) = self.scaling.drives[l.drive];
            let mut counts = None;
            for (s, (_, source)) in self.map.sensors.iter().enumerate() {
                if *source == (Source::Angle { drive: name }) {
                    counts = Some(scaling::counts(&d, self.sensors[s]));
                }
            }
            if let Some(c) = counts {
                if let Some(emcy) = sim.set_actual(c, 0, 0) {
                    self.queue.push_back(emcy);
                }
            }
            for (s, input) in &l.inputs {
                let raw = scaling::input_raw(&self.scaling.inputs[s], self.sensors[*s]);
                sim.node()
                    .dictionary()
                    .set_number(Address::new(obj::AUX_INPUTS, *input), i64::from(raw));
            }
        }
    }

    /// One control period: each enabled drive's target torque applied to
    /// the body, its state measured and published, the nodes' heartbeats.
    fn cycle(&mut self) {
        self.command.iter_mut().for_each(|c| *c = 0.0);
        for (l, sim) in self.layouts.iter().zip(self.sims.iter_mut()) {
            let (name, d) = self.scaling.drives[l.drive];
            let enabled = sim.node().power_state() == PowerState::OperationEnabled;
            let per_mille = sim
                .node()
                .dictionary()
                .get_number(Address::new(obj::TARGET_TORQUE, 0))
                .unwrap_or(0);
            for (a, (_, target)) in self.map.actuators.iter().enumerate() {
                if *target == (Target::Torque { drive: name }) && enabled {
                    self.command[a] = scaling::torque_nm(&d, per_mille as i16);
                }
            }
        }
        self.body.actuate(&self.command, self.dt);
        let status = self.body.sense(&mut self.sensors);
        self.publish();
        if status.fault.is_some() {
            // The body's own fault: the drives fault with a device
            // hardware error, and say so by EMCY.
            for sim in &mut self.sims {
                let f = sim.node().fault(0x5000);
                self.queue.push_back(f);
            }
        }
        for sim in &mut self.sims {
            let frames = sim.tick();
            self.queue.extend(frames);
        }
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
