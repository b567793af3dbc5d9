//! The plant of a device on CANopen: brought up before the session
//! (boot-up, PDOs configured and read back, each drive's cyclic mode
//! confirmed and each drive enabled by its statusword), then one cycle per
//! control tick — the supervised command in each drive's RPDO, SYNC, and
//! the measured state from the TPDOs it triggers. A cycle whose TPDOs do
//! not all arrive leaves the sample unchanged, which the supervisor counts
//! as a stale sensor (SAFE-006); a drive that faults, leaves Operation
//! enabled, sends an emergency or stops its heartbeat is a plant fault
//! (SAFE-007).
//!
//! The PDOs, the same for every kind (so that four drives at 1 kHz fit on
//! a 1 Mbit/s bus):
//!
//! | PDO | of | carries | sent |
//! |-----|----|---------|------|
//! | RPDO1 | drive | target torque 0x6071 (16 bits) or target position 0x607A (32); drives whose targets fit eight bytes together share one frame, each mapping the others' bytes as dummies | every tick, before SYNC |
//! | TPDO1 | drive | position actual 0x6064, and its first auxiliary input 0x2100 (32 each) | on SYNC |
//! | TPDO2, TPDO3 | drive | its next auxiliary inputs, two each | on SYNC |
//! | TPDO4 | drive | statusword 0x6041 | on change, and every 20 ms |
//! | TPDO1 … TPDO4 | I/O node | its analogue inputs 0x6401, four of 16 bits each | on SYNC |
//!
//! The controlword is written by SDO, read back from the statusword, at
//! each transition (enable at bring-up, shut down at the end), so the
//! cyclic frames carry only what changes every tick.
//!
//! The drives watch the master as it watches them: each tick whose
//! heartbeat time is due sends the master's heartbeat (node id
//! `master_node`, NMT operational) before SYNC, and at bring-up each drive
//! is set to consume it (0x1016) and to take the device's safe state on
//! its own when it is lost (0x6007), both read back — so that a Thera that
//! dies, hangs or loses its cable leaves no drive pushing. The session's
//! orderly end turns a drive's watch off once its end state is read back,
//! before the heartbeat stops; a drive not seen in it keeps the watch.

use std::time::Duration;

use thera_canopen::cia402::{self, State as PowerState};
use thera_canopen::drive::obj;
use thera_canopen::frame::Frame;
use thera_canopen::master::{Master, MasterError, Timing};
use thera_canopen::monitor::{Alarm, BusMonitor};
use thera_canopen::nmt::{self, Command as Nmt};
use thera_canopen::pdo::{self, Direction, Entry, Transmission};
use thera_canopen::sdo::Address;
use thera_canopen::transport::Transport;
use thera_engine::device::{Activity, DeviceError, Plant, PlantEnd, PlantFault, SenseStatus};

use super::frame_log::LoggedBus;
use super::scaling::{self, Scaling};
use super::{Map, SafeEnd, Source, Target, CONSUMER_FACTOR};
use thera_engine::rig::CanopenDevice;

/// How long a drive handed over to a hold that keeps its load (a brake,
/// the drive's own) is watched at the session's end, s.
pub const HANDOVER_S: f64 = 0.1;
/// The statusword TPDO's event timer, ms: a lost change is sent again
/// within it.
pub const STATUS_TIMER_MS: u16 = 20;
/// The statusword's TPDO (0-based: TPDO4).
pub const STATUS_TPDO: u16 = 3;
/// Auxiliary inputs a drive's TPDOs carry: one beside the position, two
/// each in TPDO2 and TPDO3.
pub const DRIVE_INPUTS: usize = 5;
/// Analogue inputs an I/O node's four TPDOs carry.
pub const IO_INPUTS: usize = 16;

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

/// What one value of a cyclic TPDO is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Field {
    /// The drive's position actual value.
    Position,
    /// Sensor `sensor`, from an input (16 bits when on an I/O node).
    Input {
        /// The sensor's index.
        sensor: usize,
    },
}

/// The PDOs of one node: a drive, or a CiA 401 I/O node.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct NodeLayout {
    /// The node.
    pub node: u8,
    /// The drive's index in the scaling (none: an I/O node).
    pub drive: Option<usize>,
    /// The drive's target, and the actuator it comes from.
    pub target: Option<(Target, usize)>,
    /// RPDO1 (empty for an I/O node).
    pub rpdo: Vec<Entry>,
    /// The cyclic TPDOs, each with what its values are.
    pub tpdos: Vec<(Vec<Entry>, Vec<Field>)>,
    /// Sensors read from this node's inputs: (sensor index, input).
    pub inputs: Vec<(usize, u8)>,
}

impl NodeLayout {
    /// The node is an I/O node.
    pub fn is_io(&self) -> bool {
        self.drive.is_none()
    }
}

/// The PDO layout of every node of `scaling` (each drive, then each I/O
/// node its inputs name), checked against `map`.
pub(super) fn layout(map: &Map, scaling: &Scaling) -> Result<Vec<NodeLayout>, DeviceError> {
    let inputs_of = |node: u8| -> Vec<(usize, u8)> {
        let mut v: Vec<(usize, u8)> = scaling
            .inputs
            .iter()
            .filter(|(_, i)| i.node == node)
            .map(|(s, i)| (*s, i.input))
            .collect();
        v.sort_by_key(|(_, i)| *i);
        v
    };
    let mut out = Vec::new();
    for (k, (name, _, d)) in scaling.drives.iter().enumerate() {
        let targets: Vec<(Target, usize)> = map
            .actuators
            .iter()
            .enumerate()
            .filter(|(_, (_, t))| t.drive() == *name)
            .map(|(a, (_, t))| (*t, a))
            .collect();
        if targets.len() != 1 {
            return Err(DeviceError::Refused(format!(
                "the CANopen map gives the drive `{name}` {} targets; each drive takes one",
                targets.len()
            )));
        }
        let target = targets[0];
        let inputs = inputs_of(d.node);
        if inputs.len() > DRIVE_INPUTS {
            return Err(DeviceError::Refused(format!(
                "drives.{name}: {} inputs on node {}; its TPDOs carry at most {DRIVE_INPUTS} beside the position",
                inputs.len(),
                d.node
            )));
        }
        let aux = |(s, i): &(usize, u8)| {
            (
                Entry::new(obj::AUX_INPUTS, *i, 32),
                Field::Input { sensor: *s },
            )
        };
        let mut first = vec![(Entry::new(obj::POSITION_ACTUAL, 0, 32), Field::Position)];
        first.extend(inputs.first().map(aux));
        let mut tpdos = vec![first];
        if inputs.len() > 1 {
            for pair in inputs[1..].chunks(2) {
                tpdos.push(pair.iter().map(aux).collect());
            }
        }
        out.push(NodeLayout {
            node: d.node,
            drive: Some(k),
            target: Some(target),
            rpdo: vec![match target.0 {
                Target::Effort { .. } => Entry::new(obj::TARGET_TORQUE, 0, 16),
                Target::Position { .. } => Entry::new(obj::TARGET_POSITION, 0, 32),
            }],
            tpdos: tpdos.into_iter().map(|t| t.into_iter().unzip()).collect(),
            inputs,
        });
    }
    let mut io_nodes: Vec<u8> = scaling
        .inputs
        .values()
        .map(|i| i.node)
        .filter(|n| !scaling.drive_nodes().any(|d| d == *n))
        .collect();
    io_nodes.sort_unstable();
    io_nodes.dedup();
    for node in io_nodes {
        let inputs = inputs_of(node);
        if inputs.len() > IO_INPUTS {
            return Err(DeviceError::Refused(format!(
                "inputs: {} inputs on I/O node {node}; its four TPDOs carry at most {IO_INPUTS}",
                inputs.len()
            )));
        }
        let tpdos = inputs
            .chunks(4)
            .map(|group| {
                group
                    .iter()
                    .map(|(s, i)| {
                        (
                            Entry::new(obj::ANALOGUE_INPUTS, *i, 16),
                            Field::Input { sensor: *s },
                        )
                    })
                    .unzip()
            })
            .collect();
        out.push(NodeLayout {
            node,
            drive: None,
            target: None,
            rpdo: Vec::new(),
            tpdos,
            inputs,
        });
    }
    Ok(out)
}

/// Drives that receive one RPDO together: its COB-ID (the first
/// member's RPDO1), and the members' layouts in the order of their bytes.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RpdoGroup {
    /// The COB-ID the members receive.
    pub cob: u32,
    /// Layout indexes, in byte order.
    pub members: Vec<usize>,
}

/// The drives' targets packed into as few RPDOs as eight bytes allow, in
/// the drives' order.
pub(super) fn rpdo_groups(layouts: &[NodeLayout]) -> Vec<RpdoGroup> {
    let mut groups: Vec<(u32, RpdoGroup)> = Vec::new();
    for (k, l) in layouts.iter().enumerate() {
        if l.is_io() {
            continue;
        }
        let bits = pdo::bits(&l.rpdo);
        match groups.last_mut() {
            Some((used, g)) if *used + bits <= 64 => {
                *used += bits;
                g.members.push(k);
            }
            _ => groups.push((
                bits,
                RpdoGroup {
                    cob: Direction::Receive.default_cob_id(0, l.node),
                    members: vec![k],
                },
            )),
        }
    }
    groups.into_iter().map(|(_, g)| g).collect()
}

/// Member `k`'s mapping of its group's RPDO: its own target, the others'
/// bytes as dummies.
fn member_mapping(g: &RpdoGroup, layouts: &[NodeLayout], k: usize) -> Vec<Entry> {
    g.members
        .iter()
        .flat_map(|m| {
            layouts[*m].rpdo.iter().map(move |e| {
                if *m == k {
                    *e
                } else {
                    Entry::dummy(e.bits).unwrap_or(*e)
                }
            })
        })
        .collect()
}

fn refused(e: MasterError) -> DeviceError {
    DeviceError::Refused(format!("CANopen bring-up refused: {e}"))
}

/// A device's plant on CANopen.
pub struct CanopenPlant {
    map: &'static Map,
    scaling: Scaling,
    layouts: Vec<NodeLayout>,
    groups: Vec<RpdoGroup>,
    master: Master<LoggedBus>,
    /// The control period, µs (the frame log's stamps).
    dt_us: f64,
    /// The last command applied (kept in place from tick to tick).
    last_command: Vec<f64>,
    /// The drives were left in their end state.
    finished: bool,
    names: &'static [&'static str],
    sensors: Vec<f64>,
    seq: u64,
    tick: u64,
    monitor: BusMonitor,
    fault: Option<PlantFault>,
    simulated: bool,
    /// Where each node's cyclic TPDOs start in `got`.
    tpdo_offsets: Vec<usize>,
    /// Which of this cycle's TPDOs have arrived (kept, not reallocated, from
    /// tick to tick).
    got: Vec<bool>,
    /// The master's heartbeat: its node id, and its period in ticks.
    master_node: u8,
    heartbeat_ticks: u64,
}

/// The consumer time for a producer time of `heartbeat_ms`, ms (the rig
/// refuses a heartbeat time past `MAX_HEARTBEAT_MS`, so the bound never
/// cuts one short).
fn consumer_ms(heartbeat_ms: u16) -> u16 {
    (CONSUMER_FACTOR * f64::from(heartbeat_ms))
        .ceil()
        .min(f64::from(u16::MAX)) as u16
}

/// A plant bus that can move to the control thread.
pub trait PlantBusSend: PlantBus + Send {}
impl<T: PlantBus + Send + ?Sized> PlantBusSend for T {}

fn four(b: &[u8]) -> [u8; 4] {
    let mut a = [0u8; 4];
    for (x, y) in a.iter_mut().zip(b) {
        *x = *y;
    }
    a
}

impl CanopenPlant {
    /// Bring the nodes of `device` (its heartbeat times and its bus's
    /// master id; the frame log names its bus) up on `bus` and read their
    /// state once.
    pub fn start(
        map: &'static Map,
        scaling: Scaling,
        bus: Box<dyn PlantBusSend>,
        dt: f64,
        device: &CanopenDevice,
        names: &'static [&'static str],
    ) -> Result<CanopenPlant, DeviceError> {
        let heartbeat_ms = device.heartbeat_ms;
        let master_node = device.bus.master_node;
        // Each node's own producer time: its drive's, else the device's.
        let node_heartbeat_ms = |l: &NodeLayout| {
            l.drive
                .map_or(heartbeat_ms, |k| scaling.drives[k].2.heartbeat_ms)
        };
        let interface = device.bus.name.as_str();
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
        let layouts = layout(map, &scaling)?;
        let groups = rpdo_groups(&layouts);
        let simulated = bus.is_simulated();
        let mut master = Master::new(LoggedBus::new(bus, interface), Timing::default());
        let nodes: Vec<u8> = layouts.iter().map(|l| l.node).collect();
        master.boot(&nodes).map_err(refused)?;
        let mut sensors = vec![0.0; map.sensors.len()];
        // The drives, in the order they are enabled.
        let mut drives = Vec::new();
        for (li, l) in layouts.iter().enumerate() {
            for (n, (entries, _)) in l.tpdos.iter().enumerate() {
                let n = n as u16;
                let cob = Direction::Transmit.default_cob_id(n, l.node);
                master
                    .configure_pdo(
                        l.node,
                        Direction::Transmit,
                        n,
                        cob,
                        Transmission::OnSync,
                        entries,
                    )
                    .map_err(refused)?;
            }
            master
                .write(
                    l.node,
                    Address::new(obj::HEARTBEAT, 0),
                    &node_heartbeat_ms(l).to_le_bytes(),
                )
                .map_err(refused)?;
            // The state before the first cycle, read by SDO.
            for (s, input) in &l.inputs {
                let index = if l.is_io() {
                    obj::ANALOGUE_INPUTS
                } else {
                    obj::AUX_INPUTS
                };
                let raw = master
                    .read(l.node, Address::new(index, *input))
                    .map_err(refused)?;
                let raw = if l.is_io() {
                    i32::from(i16::from_le_bytes([
                        raw.first().copied().unwrap_or(0),
                        raw.get(1).copied().unwrap_or(0),
                    ]))
                } else {
                    i32::from_le_bytes(four(&raw))
                };
                sensors[*s] = scaling::input_value(&scaling.inputs[s], raw);
            }
            let (Some(k), Some((target, _))) = (l.drive, l.target) else {
                continue;
            };
            // Without the master, the device's safe state all the same, as
            // the drive's declared hold gives it.
            let (name, axis, d) = scaling.drives[k];
            let end = map.end.with(d.hold);
            master
                .watch_master(
                    l.node,
                    master_node,
                    consumer_ms(heartbeat_ms),
                    Some((end.quick_stop_option(), end.abort_option())),
                )
                .map_err(refused)?;
            let status = [Entry::new(cia402::STATUSWORD, 0, 16)];
            let cob = Direction::Transmit.default_cob_id(STATUS_TPDO, l.node);
            master
                .configure_pdo(
                    l.node,
                    Direction::Transmit,
                    STATUS_TPDO,
                    cob,
                    Transmission::OnChange {
                        timer_ms: STATUS_TIMER_MS,
                    },
                    &status,
                )
                .map_err(refused)?;
            if let Some(g) = groups.iter().find(|g| g.members.contains(&li)) {
                let mapping = member_mapping(g, &layouts, li);
                master
                    .configure_pdo(
                        l.node,
                        Direction::Receive,
                        0,
                        g.cob,
                        Transmission::OnSync,
                        &mapping,
                    )
                    .map_err(refused)?;
            }
            let raw = master
                .read(l.node, Address::new(obj::POSITION_ACTUAL, 0))
                .map_err(refused)?;
            let counts = i32::from_le_bytes(four(&raw));
            for (s, (_, source)) in map.sensors.iter().enumerate() {
                if *source == (Source::Position { drive: name }) {
                    sensors[s] = scaling::position(&d, axis, counts);
                }
            }
            let mode = match target {
                Target::Effort { .. } => {
                    // No torque until the first command.
                    master
                        .write(
                            l.node,
                            Address::new(obj::TARGET_TORQUE, 0),
                            &0i16.to_le_bytes(),
                        )
                        .map_err(refused)?;
                    cia402::Mode::CyclicTorque
                }
                Target::Position { .. } => {
                    // Hold where it is: the target is the measured position
                    // before the power stage comes on.
                    master
                        .write(
                            l.node,
                            Address::new(obj::TARGET_POSITION, 0),
                            &counts.to_le_bytes(),
                        )
                        .map_err(refused)?;
                    cia402::Mode::CyclicPosition
                }
            };
            master.set_mode(l.node, mode).map_err(refused)?;
            drives.push((l.node, end));
        }
        // Each drive enabled once every node is configured, one transition
        // at a time read back from its statusword. A drive that will not
        // come up refuses the session, and the drives enabled before it
        // are left in the device's end state: no session runs to do it.
        for (k, (node, _)) in drives.iter().enumerate() {
            if let Err(e) = master.enable(*node) {
                leave(&mut master, &drives[..=k]);
                return Err(refused(e));
            }
        }
        for l in &layouts {
            if let Err(e) = master.nmt(Nmt::Start, l.node) {
                leave(&mut master, &drives);
                return Err(refused(e));
            }
        }
        let mut monitor = BusMonitor::new();
        for l in &layouts {
            let ms = f64::from(consumer_ms(node_heartbeat_ms(l)));
            monitor.watch(l.node, (ms / 1000.0 / dt).ceil() as u64, 0);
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
            groups,
            master,
            dt_us: dt * 1e6,
            last_command: vec![0.0; map.actuators.len()],
            finished: false,
            names,
            sensors,
            seq: 1,
            tick: 0,
            monitor,
            fault: None,
            simulated,
            master_node,
            heartbeat_ticks: ((f64::from(heartbeat_ms) / 1000.0 / dt).round() as u64).max(1),
        })
    }

    /// This cycle's TPDOs, each once, and the heartbeats and emergencies
    /// that came with them; false when the bus is gone.
    fn collect(&mut self) -> bool {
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
                Err(_) => return false,
            }
        }
        for f in self.master.take_pending() {
            self.take(&f);
        }
        true
    }

    fn fault(&mut self, code: u16, what: &'static str) {
        self.fault.get_or_insert(PlantFault { code, what });
    }

    /// Take one frame of this cycle: TPDOs decoded into the sensors, a
    /// statusword checked, heartbeats and emergencies to the monitor.
    /// Returns which cyclic TPDO it was, as (node layout, PDO number).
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
        for l in &self.layouts {
            if !l.is_io() && f.id() == Direction::Transmit.default_cob_id(STATUS_TPDO, l.node) {
                let sw = f.data().first().copied().map_or(0, u16::from)
                    | f.data().get(1).copied().map_or(0, u16::from) << 8;
                if PowerState::from_statusword(sw) != Some(PowerState::OperationEnabled) {
                    if sw & cia402::SW_FAULT != 0 {
                        self.fault(0x1000, "a drive is in Fault (statusword bit 3)");
                    } else {
                        self.fault(0x0001, "a drive left Operation enabled");
                    }
                }
                return None;
            }
        }
        let (k, n) = self.layouts.iter().enumerate().find_map(|(k, l)| {
            (0..l.tpdos.len())
                .find(|n| f.id() == Direction::Transmit.default_cob_id(*n as u16, l.node))
                .map(|n| (k, n))
        })?;
        let l = &self.layouts[k];
        let (entries, fields) = &l.tpdos[n];
        let values = pdo::unpack(entries, f.data())?;
        for (field, v) in fields.iter().zip(values) {
            match *field {
                Field::Position => {
                    let Some(d) = l.drive else { continue };
                    let (name, axis, drive) = self.scaling.drives[d];
                    let counts = v as u32 as i32;
                    for (s, (_, source)) in self.map.sensors.iter().enumerate() {
                        if *source == (Source::Position { drive: name }) {
                            self.sensors[s] = scaling::position(&drive, axis, counts);
                        }
                    }
                }
                Field::Input { sensor } => {
                    let raw = if l.is_io() {
                        i32::from(v as u16 as i16)
                    } else {
                        v as u32 as i32
                    };
                    self.sensors[sensor] = scaling::input_value(&self.scaling.inputs[&sensor], raw);
                }
            }
        }
        Some((k, n))
    }
}

/// Leave `drives` each in its end state by their controlwords, as well as
/// each takes it (a bring-up that failed after enabling some).
fn leave(master: &mut Master<LoggedBus>, drives: &[(u8, SafeEnd)]) {
    for (node, end) in drives {
        let _ = master.write(
            *node,
            Address::new(cia402::CONTROLWORD, 0),
            &end.command().word().to_le_bytes(),
        );
    }
}

/// A drive's target for `command` (the actuators' values), in drive
/// units, as its RPDO carries it.
fn target_raw(l: &NodeLayout, scaling: &Scaling, command: &[f64]) -> u64 {
    let (Some(k), Some((target, a))) = (l.drive, l.target) else {
        return 0;
    };
    let (_, axis, d) = scaling.drives[k];
    let c = command.get(a).copied().unwrap_or(0.0);
    match target {
        Target::Effort { .. } => scaling::per_mille(&d, axis, c) as u16 as u64,
        Target::Position { .. } => scaling::counts(&d, axis, c) as u32 as u64,
    }
}

/// The RPDO of group `g` for `command`: each member's target in its bytes
/// (nothing is allocated: this runs every tick).
fn rpdo(
    g: &RpdoGroup,
    layouts: &[NodeLayout],
    scaling: &Scaling,
    command: &[f64],
) -> Option<Frame> {
    let mut entries = [Entry::new(0, 0, 0); pdo::MAX_ENTRIES];
    let mut values = [0u64; pdo::MAX_ENTRIES];
    let mut n = 0;
    for m in &g.members {
        let l = &layouts[*m];
        if let (Some(e), Some(slot)) = (l.rpdo.first(), entries.get_mut(n)) {
            *slot = *e;
            values[n] = target_raw(l, scaling, command);
            n += 1;
        }
    }
    let data = pdo::pack(&entries[..n], &values[..n]);
    Frame::new(g.cob, data.as_slice()).ok()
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
        // This cycle's frames are stamped with the tick's session time.
        let now_us = (self.tick as f64 * self.dt_us).round() as u64;
        self.master.bus().set_now(now_us);
        // The master's heartbeat, from the first cycle on (the drives start
        // watching with it).
        if self.tick % self.heartbeat_ticks == 0 && self.master.heartbeat(self.master_node).is_err()
        {
            self.fault(0x8140, "the CAN bus is gone");
            return;
        }
        self.tick += 1;
        for (kept, c) in self.last_command.iter_mut().zip(command) {
            *kept = *c;
        }
        for g in &self.groups {
            if let Some(f) = rpdo(g, &self.layouts, &self.scaling, command) {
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
        if !self.collect() {
            self.fault(0x8140, "the CAN bus is gone");
            return;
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

    fn start_frame_log(&mut self, path: &std::path::Path, wait: bool) -> std::io::Result<()> {
        self.master.bus().start(path, wait)
    }

    /// A gravity-loaded device whose drive will be released with a hold
    /// that does not keep the load (dynamic braking, or none) is lowered to
    /// its rest first — unless a drive has faulted, which no park could
    /// move.
    fn park_before_end(&self) -> Option<&'static str> {
        let why = super::park_reason(self.map, self.scaling.drives.iter().map(|d| d.2.hold));
        why.filter(|_| self.fault.is_none())
    }

    fn finish(&mut self) -> Option<PlantEnd> {
        Some(self.end())
    }
}

impl CanopenPlant {
    /// The end state of drive `k` of the scaling: the map's, as the
    /// drive's declared hold gives it.
    fn end_of(&self, k: usize) -> SafeEnd {
        self.map.end.with(self.scaling.drives[k].2.hold)
    }

    /// Leave each drive in its end state: the targets for it (zero effort
    /// when released; the last command, and a positioning drive's measured
    /// position, when held), a last SYNC, then each drive's controlword by
    /// SDO and its statusword read back; a drive handed over to a hold
    /// that keeps its load (a brake, the drive's own) is then watched for
    /// [`HANDOVER_S`] of SYNCs, its measured position within its axis's
    /// [`Axis::held_within`]; every node then stopped. Whether each drive
    /// reached the state is what it reported and what was measured.
    fn end(&mut self) -> PlantEnd {
        self.finished = true;
        let hold: Vec<f64> = self
            .map
            .actuators
            .iter()
            .zip(&self.last_command)
            .map(|((_, t), last)| match t {
                Target::Effort { drive } => {
                    let k = self.scaling.drives.iter().position(|(n, _, _)| n == drive);
                    if k.map(|k| self.end_of(k)) == Some(SafeEnd::Released) {
                        0.0
                    } else {
                        *last
                    }
                }
                Target::Position { drive } => self
                    .map
                    .sensors
                    .iter()
                    .position(|(_, s)| *s == Source::Position { drive })
                    .map_or(*last, |s| self.sensors[s]),
            })
            .collect();
        for g in &self.groups {
            if let Some(f) = rpdo(g, &self.layouts, &self.scaling, &hold) {
                let _ = self.master.bus().send(&f);
            }
        }
        let _ = self.master.sync();
        let mut reached = true;
        let mut said = Vec::new();
        // The drives handed to a hold that keeps the load: (drive, position
        // at the handover).
        let mut held = Vec::new();
        for li in 0..self.layouts.len() {
            let (node, Some(k)) = (self.layouts[li].node, self.layouts[li].drive) else {
                continue;
            };
            let end = self.end_of(k);
            let (command, wanted) = (end.command(), end.state());
            let wrote = self.master.write(
                node,
                Address::new(cia402::CONTROLWORD, 0),
                &command.word().to_le_bytes(),
            );
            let state = wrote.and_then(|()| self.master.power_state(node));
            match state {
                Ok((_, Some(s))) if s == wanted => {
                    said.push(format!("node {node} {}", s.name()));
                    // The end state is the drive's own now: its watch on
                    // the master's heartbeat, which stops with the session,
                    // is turned off. A drive not seen in it keeps the watch,
                    // and takes its abort option once the heartbeat stops.
                    let _ = self.master.unwatch_master(node);
                    if self.scaling.drives[k].2.hold.holds() {
                        held.push((k, self.position_of(k)));
                    }
                }
                // A released drive found in Fault has its power stage off
                // as asked: released all the same (a brake, if any, closed
                // and watched below); it keeps its watch on the master.
                Ok((sw, Some(PowerState::Fault))) if end == SafeEnd::Released => {
                    said.push(format!(
                        "node {node} in Fault (statusword {sw:#06x}): power stage off, released"
                    ));
                    if self.scaling.drives[k].2.hold.holds() {
                        held.push((k, self.position_of(k)));
                    }
                }
                Ok((sw, s)) => {
                    reached = false;
                    said.push(format!(
                        "node {node} {} (statusword {sw:#06x}) where {} was asked",
                        s.map_or("in no state of the profile", PowerState::name),
                        wanted.name()
                    ));
                }
                Err(e) => {
                    reached = false;
                    said.push(format!("node {node} not read back: {e}"));
                }
            }
        }
        if !held.is_empty() {
            let cycles = (HANDOVER_S * 1e6 / self.dt_us).ceil() as usize;
            let mut moved = vec![0.0f64; held.len()];
            for _ in 0..cycles {
                self.tick += 1;
                let now_us = (self.tick as f64 * self.dt_us).round() as u64;
                self.master.bus().set_now(now_us);
                if self.master.sync().is_err() {
                    break;
                }
                self.collect();
                for ((k, at), m) in held.iter().zip(moved.iter_mut()) {
                    if let (Some(p), Some(at)) = (self.position_of(*k), at) {
                        *m = m.max((p - at).abs());
                    }
                }
            }
            for ((k, at), m) in held.iter().zip(&moved) {
                let (name, axis, d) = self.scaling.drives[*k];
                let within = axis.held_within();
                let unit = axis.unit();
                if at.is_none() {
                    continue;
                }
                if *m > within {
                    reached = false;
                    said.push(format!(
                        "{name} (node {}) not held by its {}: moved {m:.3} {unit} within {HANDOVER_S} s of the handover (at most {within} {unit})",
                        d.node,
                        d.hold.key()
                    ));
                } else {
                    said.push(format!(
                        "{name} held by its {}: moved {m:.3} {unit} in {HANDOVER_S} s",
                        d.hold.key()
                    ));
                }
            }
        }
        for l in &self.layouts {
            let _ = self.master.nmt(Nmt::Stop, l.node);
        }
        PlantEnd {
            reached,
            what: format!("{}; nodes stopped", said.join(", ")),
        }
    }

    /// The measured position of drive `k` (none when no sensor is its
    /// position).
    fn position_of(&self, k: usize) -> Option<f64> {
        let name = self.scaling.drives[k].0;
        self.map
            .sensors
            .iter()
            .position(|(_, s)| *s == Source::Position { drive: name })
            .map(|s| self.sensors[s])
    }
}

impl Drop for CanopenPlant {
    /// A plant the session did not finish (a setup that failed after the
    /// bring-up, a test) is left in its end state all the same.
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.end();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive(node: u8, bits: u8) -> NodeLayout {
        let index = if bits == 16 {
            obj::TARGET_TORQUE
        } else {
            obj::TARGET_POSITION
        };
        NodeLayout {
            node,
            drive: Some(0),
            target: None,
            rpdo: vec![Entry::new(index, 0, bits)],
            tpdos: Vec::new(),
            inputs: Vec::new(),
        }
    }

    #[test]
    fn targets_share_rpdos_up_to_eight_bytes_each_node_skipping_the_others() {
        // The ankle's four positions: two frames of two.
        let ankle: Vec<NodeLayout> = (4..8).map(|n| drive(n, 32)).collect();
        let g = rpdo_groups(&ankle);
        assert_eq!(g.len(), 2);
        assert_eq!((g[0].cob, g[0].members.clone()), (0x204, vec![0, 1]));
        assert_eq!((g[1].cob, g[1].members.clone()), (0x206, vec![2, 3]));
        assert_eq!(
            member_mapping(&g[0], &ankle, 1),
            vec![Entry::dummy(32).unwrap(), Entry::new(0x607A, 0, 32)]
        );
        // Torques and a position fill one frame; an I/O node takes none.
        let mut mixed = vec![drive(2, 16), drive(3, 32), drive(5, 16)];
        mixed.push(NodeLayout {
            drive: None,
            rpdo: Vec::new(),
            ..drive(9, 16)
        });
        let g = rpdo_groups(&mixed);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].members, vec![0, 1, 2]);
        assert_eq!(
            member_mapping(&g[0], &mixed, 2),
            vec![
                Entry::dummy(16).unwrap(),
                Entry::dummy(32).unwrap(),
                Entry::new(0x6071, 0, 16)
            ]
        );
    }
}
