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

mod end;

use super::bus::{PlantBus, PlantBusSend};
use super::frame_log::LoggedBus;
use super::layout::{layout, member_mapping, rpdo_groups, Field, NodeLayout, RpdoGroup};
use super::scaling::{self, Scaling};
use super::{Map, SafeEnd, Source, Target, CONSUMER_FACTOR};
use thera_engine::rig::CanopenDevice;

/// The statusword TPDO's event timer, ms: a lost change is sent again
/// within it.
pub const STATUS_TIMER_MS: u16 = 20;
/// The statusword's TPDO (0-based: TPDO4).
pub const STATUS_TPDO: u16 = 3;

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
    /// TPDO samples replaced within their tick by a newer one (a backlog
    /// caught up).
    superseded: u64,
}

/// The consumer time for a producer time of `heartbeat_ms`, ms (the rig
/// refuses a heartbeat time past `MAX_HEARTBEAT_MS`, so the bound never
/// cuts one short).
fn consumer_ms(heartbeat_ms: u16) -> u16 {
    (CONSUMER_FACTOR * f64::from(heartbeat_ms))
        .ceil()
        .min(f64::from(u16::MAX)) as u16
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
        let node_heartbeat_ms = |l: &NodeLayout| l.heartbeat_ms(&scaling, heartbeat_ms);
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
        for l in &layouts {
            identify(&mut master, l, &scaling)?;
        }
        for l in &layouts {
            if let (Some(k), Some((target, _))) = (l.drive, l.target) {
                make_safe(
                    &mut master,
                    l.node,
                    target,
                    map.end.with(scaling.drives[k].2.hold),
                )?;
            }
        }
        let mut sensors = vec![0.0; map.sensors.len()];
        // The drives, in the order they are enabled.
        let mut drives = Vec::new();
        for (li, l) in layouts.iter().enumerate() {
            // The state before the first cycle, read by SDO — first, so
            // that an input the node does not have is refused naming its
            // object and the rig's sensor, before a PDO maps it.
            for (s, input) in &l.inputs {
                let index = if l.is_io() {
                    obj::ANALOGUE_INPUTS
                } else {
                    obj::AUX_INPUTS
                };
                let at = Address::new(index, *input);
                let raw = if l.is_io() {
                    master
                        .read_exact::<2>(l.node, at)
                        .map(|b| i32::from(i16::from_le_bytes(b)))
                } else {
                    master.read_exact::<4>(l.node, at).map(i32::from_le_bytes)
                };
                let raw = raw.map_err(|e| {
                    DeviceError::Refused(format!(
                        "inputs.{} (node {} input {input}, object {at}): {e}",
                        map.sensors[*s].0, l.node
                    ))
                })?;
                sensors[*s] = scaling::input_value(&scaling.inputs[s], raw);
            }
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
            let counts = i32::from_le_bytes(
                master
                    .read_exact(l.node, Address::new(obj::POSITION_ACTUAL, 0))
                    .map_err(refused)?,
            );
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
            superseded: 0,
        })
    }

    /// This cycle's TPDOs, each once, and the heartbeats and emergencies
    /// that came with them; false when the bus is gone.
    ///
    /// Then whatever else already waits is taken too: after a stall the
    /// TPDOs of several cycles queue up, and a tick that stopped at the
    /// first complete set would take the oldest and leave the rest, so
    /// the feedback stayed that many cycles old for the rest of the
    /// session. Taken in the order they came, the newest sample of each
    /// TPDO wins; each older one it replaces is counted (`superseded`).
    fn collect(&mut self) -> bool {
        self.got.fill(false);
        let mut waits = 0;
        while self.got.iter().any(|g| !g) && waits < 2 {
            match self.master.bus().recv(Duration::from_micros(500)) {
                Ok(Some(f)) => self.note(&f),
                Ok(None) => waits += 1,
                Err(_) => return false,
            }
        }
        loop {
            match self.master.bus().recv(Duration::ZERO) {
                Ok(Some(f)) => self.note(&f),
                Ok(None) => break,
                Err(_) => return false,
            }
        }
        for f in self.master.take_pending() {
            self.take(&f);
        }
        true
    }

    /// Take frame `f` of this cycle, marking its TPDO as come (and
    /// counting the sample it replaces, if one came already).
    fn note(&mut self, f: &Frame) {
        if let Some((k, n)) = self.take(f) {
            let got = &mut self.got[self.tpdo_offsets[k] + n];
            if *got {
                self.superseded += 1;
            }
            *got = true;
        }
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
                self.fault(e.code, nmt::emergency_words(e.code));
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

/// Identify node `l` before anything is written to it: its device type
/// (0x1000) must name the profile its place in the rig asks for — CiA 402
/// for a drive, CiA 401 for an I/O node — and, where the rig names them,
/// its vendor and product codes (0x1018 sub 1 and 2) must be the rig's.
/// Another node on that id refuses the start, naming both.
fn identify(
    master: &mut Master<LoggedBus>,
    l: &NodeLayout,
    scaling: &Scaling,
) -> Result<(), DeviceError> {
    let node = l.node;
    let device_type = u32::from_le_bytes(
        master
            .read_exact(node, Address::new(nmt::DEVICE_TYPE, 0))
            .map_err(refused)?,
    );
    let (profile, what) = if l.is_io() {
        (401, "an I/O node (CiA 401)")
    } else {
        (402, "a drive (CiA 402)")
    };
    if device_type & 0xFFFF != profile {
        return Err(DeviceError::Refused(format!(
            "node {node}: device type 0x1000 = {device_type:#010x} (profile {}), where the rig puts {what} on that node id",
            device_type & 0xFFFF
        )));
    }
    let Some(k) = l.drive else {
        return Ok(());
    };
    let (name, _, d) = scaling.drives[k];
    for (sub, key, wanted) in [
        (1u8, "vendor_id", d.vendor_id),
        (2, "product_code", d.product_code),
    ] {
        let Some(wanted) = wanted else { continue };
        let found = u32::from_le_bytes(
            master
                .read_exact(node, Address::new(nmt::IDENTITY, sub))
                .map_err(refused)?,
        );
        if found != wanted {
            return Err(DeviceError::Refused(format!(
                "node {node}: its identity 0x1018:{sub:02x} ({key}) is {found:#010x}, where the rig's drives.{name}.{key} is {wanted:#010x}: another drive is on that node id"
            )));
        }
    }
    Ok(())
}

/// A drive found in Operation enabled at bring-up — left so by a session
/// that crashed, or by another master — is made safe before anything is
/// reconfigured: its target to nothing (zero torque; a positioning drive's
/// target at its measured position), then its end state's controlword
/// (`end`), read back out of Operation enabled. One that cannot be is
/// refused. A drive in any other state is left for the enable, which
/// walks from the state it reads (a fault is refused there, never reset).
fn make_safe(
    master: &mut Master<LoggedBus>,
    node: u8,
    target: Target,
    end: SafeEnd,
) -> Result<(), DeviceError> {
    let (_, state) = master.power_state(node).map_err(refused)?;
    if state != Some(PowerState::OperationEnabled) {
        return Ok(());
    }
    match target {
        Target::Effort { .. } => master.write(
            node,
            Address::new(obj::TARGET_TORQUE, 0),
            &0i16.to_le_bytes(),
        ),
        Target::Position { .. } => master
            .read_exact::<4>(node, Address::new(obj::POSITION_ACTUAL, 0))
            .and_then(|at| master.write(node, Address::new(obj::TARGET_POSITION, 0), &at)),
    }
    .map_err(refused)?;
    master
        .write(
            node,
            Address::new(cia402::CONTROLWORD, 0),
            &end.command().word().to_le_bytes(),
        )
        .map_err(refused)?;
    match master.power_state(node).map_err(refused)? {
        (_, Some(s)) if s != PowerState::OperationEnabled => Ok(()),
        (sw, _) => Err(DeviceError::Refused(format!(
            "node {node} was found in Operation enabled and did not leave it when told to {} (statusword {sw:#06x}): nothing was reconfigured",
            end.state().name()
        ))),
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

impl Drop for CanopenPlant {
    /// A plant the session did not finish (a setup that failed after the
    /// bring-up, a test) is left in its end state all the same.
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.end();
        }
    }
}
