//! The plant of a device on CANopen: brought up before the session
//! (boot-up, PDOs configured and read back, cyclic synchronous torque
//! confirmed, each drive enabled by its statusword), then one cycle per
//! control tick — the supervised command in each drive's RPDO, SYNC, and
//! the measured state from the TPDOs it triggers. A cycle whose TPDOs do
//! not all arrive leaves the sample unchanged, which the supervisor counts
//! as a stale sensor (SAFE-006); a drive that faults, leaves Operation
//! enabled, sends an emergency or stops its heartbeat is a plant fault
//! (SAFE-007).

use std::time::Duration;

use thera_canopen::cia402::{self, State as PowerState};
use thera_canopen::frame::Frame;
use thera_canopen::master::{Master, MasterError, Timing};
use thera_canopen::monitor::{Alarm, BusMonitor};
use thera_canopen::nmt::{self, Command as Nmt};
use thera_canopen::pdo::{self, Direction, Entry};
use thera_canopen::sdo::Address;
use thera_canopen::transport::Transport;
use thera_engine::device::{Activity, DeviceError, Plant, PlantFault, SenseStatus};

use super::scaling::{self, Scaling};
use super::{Map, Source, Target};

/// A bus a CANopen plant runs on: a transport, and — for the loopback bus
/// with simulated nodes — the simulated body's activity.
pub trait PlantBus: Transport {
    /// What the patient is doing (the simulated body behind simulated
    /// nodes; nothing on hardware).
    fn set_activity(&mut self, _activity: Activity) {}
    /// The drives' side is simulated.
    fn is_simulated(&self) -> bool;
}

impl<T: PlantBus + ?Sized> PlantBus for Box<T> {
    fn set_activity(&mut self, activity: Activity) {
        (**self).set_activity(activity)
    }
    fn is_simulated(&self) -> bool {
        (**self).is_simulated()
    }
}

/// The PDOs of one drive node.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct NodeLayout {
    /// The node.
    pub node: u8,
    /// The drive's index in the scaling.
    pub drive: usize,
    /// RPDO1: controlword, target torque.
    pub rpdo: Vec<Entry>,
    /// TPDO1: statusword, position actual; then two auxiliary inputs each.
    pub tpdos: Vec<Vec<Entry>>,
    /// Sensors read from this node's auxiliary inputs: (sensor index, input).
    pub inputs: Vec<(usize, u8)>,
}

/// The PDO layout of every drive of `scaling`.
pub(super) fn layout(scaling: &Scaling) -> Result<Vec<NodeLayout>, DeviceError> {
    let mut out = Vec::new();
    for (k, (name, d)) in scaling.drives.iter().enumerate() {
        let mut inputs: Vec<(usize, u8)> = scaling
            .inputs
            .iter()
            .filter(|(_, i)| i.node == d.node)
            .map(|(s, i)| (*s, i.input))
            .collect();
        inputs.sort_by_key(|(_, i)| *i);
        if inputs.len() > 6 {
            return Err(DeviceError::Refused(format!(
                "drives.{name}: {} inputs on node {}; its four TPDOs carry at most six beside the position",
                inputs.len(),
                d.node
            )));
        }
        let mut tpdos = vec![vec![
            Entry::new(cia402::STATUSWORD, 0, 16),
            Entry::new(0x6064, 0, 32),
        ]];
        for pair in inputs.chunks(2) {
            tpdos.push(
                pair.iter()
                    .map(|(_, i)| Entry::new(0x2100, *i, 32))
                    .collect(),
            );
        }
        out.push(NodeLayout {
            node: d.node,
            drive: k,
            rpdo: vec![
                Entry::new(cia402::CONTROLWORD, 0, 16),
                Entry::new(0x6071, 0, 16),
            ],
            tpdos,
            inputs,
        });
    }
    for (s, i) in &scaling.inputs {
        if !out.iter().any(|l| l.node == i.node) {
            return Err(DeviceError::Refused(format!(
                "inputs (sensor {s}): node {} is none of the device's drives; inputs are read from a drive's auxiliary inputs",
                i.node
            )));
        }
    }
    Ok(out)
}

fn refused(e: MasterError) -> DeviceError {
    DeviceError::Refused(format!("CANopen bring-up refused: {e}"))
}

/// A device's plant on CANopen.
pub struct CanopenPlant {
    map: &'static Map,
    scaling: Scaling,
    layouts: Vec<NodeLayout>,
    master: Master<Box<dyn PlantBusSend>>,
    names: &'static [&'static str],
    sensors: Vec<f64>,
    seq: u64,
    tick: u64,
    monitor: BusMonitor,
    fault: Option<PlantFault>,
    simulated: bool,
    /// Where each node's TPDOs start in `got`.
    tpdo_offsets: Vec<usize>,
    /// Which of this cycle's TPDOs have arrived (kept, not reallocated, from
    /// tick to tick).
    got: Vec<bool>,
}

/// A plant bus that can move to the control thread.
pub trait PlantBusSend: PlantBus + Send {}
impl<T: PlantBus + Send + ?Sized> PlantBusSend for T {}

impl CanopenPlant {
    /// Bring the device's drives up on `bus` and read their state once.
    pub fn start(
        map: &'static Map,
        scaling: Scaling,
        bus: Box<dyn PlantBusSend>,
        dt: f64,
        heartbeat_ms: u16,
        names: &'static [&'static str],
    ) -> Result<CanopenPlant, DeviceError> {
        if names.len() != map.sensors.len()
            || names.iter().zip(map.sensors).any(|(a, (b, _))| a != b)
        {
            return Err(DeviceError::Refused(format!(
                "the CANopen map's sensors ({}) are not the plant's ({})",
                map.sensors
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
                names.join(", ")
            )));
        }
        let layouts = layout(&scaling)?;
        let simulated = bus.is_simulated();
        let mut master = Master::new(bus, Timing::default());
        let nodes: Vec<u8> = layouts.iter().map(|l| l.node).collect();
        master.boot(&nodes).map_err(refused)?;
        for l in &layouts {
            for n in 0..4u16 {
                let entries = l.tpdos.get(n as usize).map(Vec::as_slice).unwrap_or(&[]);
                if entries.is_empty() {
                    continue;
                }
                let cob = Direction::Transmit.default_cob_id(n, l.node);
                master
                    .configure_pdo(l.node, Direction::Transmit, n, cob, pdo::ON_SYNC, entries)
                    .map_err(refused)?;
            }
            let cob = Direction::Receive.default_cob_id(0, l.node);
            master
                .configure_pdo(l.node, Direction::Receive, 0, cob, pdo::ON_SYNC, &l.rpdo)
                .map_err(refused)?;
            master
                .write(l.node, Address::new(0x1017, 0), &heartbeat_ms.to_le_bytes())
                .map_err(refused)?;
            master
                .set_mode(l.node, cia402::Mode::CyclicTorque)
                .map_err(refused)?;
            master.enable(l.node).map_err(refused)?;
        }
        // The state before the first cycle, read by SDO.
        let mut sensors = vec![0.0; map.sensors.len()];
        for l in &layouts {
            let d = scaling.drives[l.drive].1;
            let raw = master
                .read(l.node, Address::new(0x6064, 0))
                .map_err(refused)?;
            let counts = i32::from_le_bytes(four(&raw));
            for (s, (_, source)) in map.sensors.iter().enumerate() {
                if *source
                    == (Source::Angle {
                        drive: scaling.drives[l.drive].0,
                    })
                {
                    sensors[s] = scaling::angle_deg(&d, counts);
                }
            }
            for (s, input) in &l.inputs {
                let raw = master
                    .read(l.node, Address::new(0x2100, *input))
                    .map_err(refused)?;
                sensors[*s] =
                    scaling::input_value(&scaling.inputs[s], i32::from_le_bytes(four(&raw)));
            }
        }
        for l in &layouts {
            master.nmt(Nmt::Start, l.node).map_err(refused)?;
        }
        let mut monitor = BusMonitor::new();
        let timeout_ticks = ((2.5 * f64::from(heartbeat_ms) / 1000.0) / dt).ceil() as u64;
        for l in &layouts {
            monitor.watch(l.node, timeout_ticks, 0);
        }
        let tpdo_offsets: Vec<usize> = layouts
            .iter()
            .scan(0, |acc, l| {
                let o = *acc;
                *acc += l.tpdos.len();
                Some(o)
            })
            .collect();
        let got = vec![false; layouts.iter().map(|l| l.tpdos.len()).sum()];
        Ok(CanopenPlant {
            map,
            tpdo_offsets,
            got,
            scaling,
            layouts,
            master,
            names,
            sensors,
            seq: 1,
            tick: 0,
            monitor,
            fault: None,
            simulated,
        })
    }

    fn fault(&mut self, code: u16, what: &'static str) {
        self.fault.get_or_insert(PlantFault { code, what });
    }

    /// Take one frame of this cycle: TPDOs decoded into the sensors,
    /// heartbeats and emergencies to the monitor. Returns which TPDO it
    /// was, as (node layout, PDO number).
    fn take(&mut self, f: &Frame) -> Option<(usize, usize)> {
        match self.monitor.on_frame(f, self.tick) {
            Some(Alarm::Emergency(e)) => {
                self.fault(
                    e.code,
                    nmt::known_code(e.code).unwrap_or("a drive sent an emergency (EMCY)"),
                );
                return None;
            }
            Some(Alarm::LeftOperational { .. }) => {
                self.fault(0x8130, "a drive left NMT operational");
                return None;
            }
            _ => {}
        }
        let (k, n) = self.layouts.iter().enumerate().find_map(|(k, l)| {
            (0..l.tpdos.len())
                .find(|n| f.id() == Direction::Transmit.default_cob_id(*n as u16, l.node))
                .map(|n| (k, n))
        })?;
        let l = &self.layouts[k];
        let values = pdo::unpack(&l.tpdos[n], f.data())?;
        let (name, d) = self.scaling.drives[l.drive];
        if n == 0 {
            let sw = values[0] as u16;
            let counts = values[1] as u32 as i32;
            for (s, (_, source)) in self.map.sensors.iter().enumerate() {
                if *source == (Source::Angle { drive: name }) {
                    self.sensors[s] = scaling::angle_deg(&d, counts);
                }
            }
            if PowerState::from_statusword(sw) != Some(PowerState::OperationEnabled) {
                if sw & cia402::SW_FAULT != 0 {
                    self.fault(0x1000, "a drive is in Fault (statusword bit 3)");
                } else {
                    self.fault(0x0001, "a drive left Operation enabled");
                }
            }
        } else {
            let inputs = &l.inputs[2 * (n - 1)..(2 * n).min(l.inputs.len())];
            for ((s, _), v) in inputs.iter().zip(values) {
                self.sensors[*s] = scaling::input_value(&self.scaling.inputs[s], v as u32 as i32);
            }
        }
        Some((k, n))
    }
}

/// A node's RPDO1: `controlword`, and `torque` per mille of rated torque.
fn rpdo(l: &NodeLayout, controlword: cia402::Command, torque: i16) -> Option<Frame> {
    let data = pdo::pack(
        &l.rpdo,
        &[u64::from(controlword.word()), torque as u16 as u64],
    );
    Frame::new(
        Direction::Receive.default_cob_id(0, l.node),
        data.as_slice(),
    )
    .ok()
}

fn four(b: &[u8]) -> [u8; 4] {
    let mut a = [0u8; 4];
    for (x, y) in a.iter_mut().zip(b) {
        *x = *y;
    }
    a
}

impl Plant for CanopenPlant {
    fn sensor_names(&self) -> &'static [&'static str] {
        self.names
    }

    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        out[..self.sensors.len()].copy_from_slice(&self.sensors);
        SenseStatus {
            sample_seq: self.seq,
            fault: self.fault,
        }
    }

    fn actuate(&mut self, command: &[f64], _dt: f64) {
        self.tick += 1;
        for l in &self.layouts {
            let (name, d) = self.scaling.drives[l.drive];
            let torque = self
                .map
                .actuators
                .iter()
                .zip(command)
                .find(|((_, t), _)| *t == Target::Torque { drive: name })
                .map_or(0, |(_, c)| scaling::per_mille(&d, *c));
            if let Some(f) = rpdo(l, cia402::Command::EnableOperation, torque) {
                if self.master.bus().send(&f).is_err() {
                    self.fault(0x8140, "the CAN bus is gone");
                    return;
                }
            }
        }
        if self.master.sync().is_err() {
            self.fault(0x8140, "the CAN bus is gone");
            return;
        }
        // This cycle's TPDOs, each once.
        self.got.fill(false);
        let mut waits = 0;
        while self.got.iter().any(|g| !g) && waits < 2 {
            match self.master.bus().recv(Duration::from_micros(500)) {
                Ok(Some(f)) => {
                    if let Some((k, n)) = self.take(&f) {
                        self.got[self.tpdo_offsets[k] + n] = true;
                    }
                }
                Ok(None) => waits += 1,
                Err(_) => {
                    self.fault(0x8140, "the CAN bus is gone");
                    return;
                }
            }
        }
        // Heartbeats and emergencies that came with them.
        for f in self.master.take_pending() {
            self.take(&f);
        }
        if self.got.iter().all(|g| *g) {
            self.seq += 1;
        }
        if let Some(Alarm::HeartbeatLost { .. }) = self.monitor.check(self.tick) {
            self.fault(0x8130, "a drive's heartbeat was lost");
        }
    }

    fn set_activity(&mut self, activity: Activity) {
        self.master.bus().set_activity(activity);
    }

    fn is_simulated(&self) -> bool {
        self.simulated
    }
}

impl Drop for CanopenPlant {
    /// At the end of the session: no torque, the drives shut down and
    /// their nodes stopped.
    fn drop(&mut self) {
        for l in &self.layouts {
            if let Some(f) = rpdo(l, cia402::Command::Shutdown, 0) {
                let _ = self.master.bus().send(&f);
            }
        }
        let _ = self.master.sync();
        for l in &self.layouts {
            let _ = self.master.nmt(Nmt::Stop, l.node);
        }
    }
}
