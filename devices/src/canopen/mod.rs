//! The CANopen backend of the device kinds: a kind's CANopen map (which of
//! its sensors come from which drive object or input, which actuator goes
//! to which drive's target), the plant that runs it over a bus — one SYNC
//! per control tick, the supervised command in an RPDO, the measured state
//! from the TPDOs — and, on the loopback bus, the simulated drive nodes
//! with the kind's simulated body behind them.
//!
//! | file | what it holds |
//! |------|---------------|
//! | `mod.rs` | a kind's map, and building a device on CANopen from a rig |
//! | `scaling.rs` | drive units ↔ the device's SI units, from the rig's numbers |
//! | `bus.rs` | [`PlantBus`]: the transport a plant runs on |
//! | `layout.rs` | the PDO layout of each node, from the map and the scaling |
//! | `load.rs` | the bus load of that layout at a control rate |
//! | `frame_log.rs` | the candump log of a device's bus traffic, written off the control thread |
//! | `plant.rs` | the [`Plant`] over a bus: bring-up, cycle, stale data (`plant/end.rs`: its end) |
//! | `sim_bus.rs` | the loopback bus: simulated drive nodes with the simulated body behind them |

mod bus;
mod frame_log;
mod layout;
mod load;
mod plant;
mod scaling;
mod sim_bus;

use thera_canopen::cia402::{AbortOption, QuickStopOption};
use thera_canopen::serial::SlcanHost;
use thera_engine::device::{Controller, DeviceError, DeviceKind, DeviceParts, Plant};
use thera_engine::rig::{CanopenDevice, Hold, Transport};

pub use bus::{PlantBus, PlantBusSend};
pub use load::{frame_bits, BusLoad, MAX_BUS_SHARE};
pub use plant::CanopenPlant;
pub use scaling::Scaling;
pub use sim_bus::{Motion, SimulatedBus};

/// What a drive's axis moves: a joint (its position in deg, its effort a
/// torque in Nm) or a carriage (in m, a force in N).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// A rotary joint: deg and Nm; the rig's gear ratio is motor
    /// revolutions per joint revolution.
    Rotary,
    /// A linear axis (screw, belt, rack and pinion): m and N; the rig's
    /// gear ratio is motor revolutions per metre travelled.
    Linear,
}

impl Axis {
    /// The unit of its position.
    pub fn unit(self) -> &'static str {
        match self {
            Axis::Rotary => "deg",
            Axis::Linear => "m",
        }
    }

    /// The most an axis handed over to a hold that keeps its load (a
    /// brake, the drive's own) may move while it is watched at the end, in
    /// its unit: 2 deg, 2 mm.
    pub fn held_within(self) -> f64 {
        match self {
            Axis::Rotary => 2.0,
            Axis::Linear => 0.002,
        }
    }
}

/// Where one of a kind's sensors comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// A drive's position actual value (0x6064), in its axis's unit.
    Position {
        /// The drive's name in the map.
        drive: &'static str,
    },
    /// An input the rig names after the sensor: a drive's auxiliary input
    /// (0x2100, 32 bits) when the rig's node is one of the device's
    /// drives, else an analogue input (0x6401, 16 bits) of a CiA 401 I/O
    /// node.
    Input,
}

/// Where one of a kind's actuators goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// A drive's target torque (0x6071) in cyclic synchronous torque mode,
    /// from the axis's effort (a joint torque in Nm, a force in N).
    Effort {
        /// The drive's name in the map.
        drive: &'static str,
    },
    /// A drive's target position (0x607A) in cyclic synchronous position
    /// mode, from a position in its axis's unit.
    Position {
        /// The drive's name in the map.
        drive: &'static str,
    },
}

impl Target {
    /// The drive it goes to.
    pub fn drive(self) -> &'static str {
        match self {
            Target::Effort { drive } | Target::Position { drive } => drive,
        }
    }
}

/// The state a kind's drives are left in at the session's end, once the
/// supervisor's protective stop has brought the device to rest: the
/// device's safe state in drive terms (CiA 402), read back from each
/// drive's statusword.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafeEnd {
    /// Targets to zero effort, then Shutdown (controlword 0x0006, to Ready
    /// to switch on): the power stage off, the axis free — for a device
    /// whose safe state is to neither push nor hold.
    Released,
    /// The last command held (a positioning drive's target where its axis
    /// was last measured), then Quick stop
    /// (0x0002, to Quick stop active): each drive stops on its own ramp and
    /// holds — for a device whose safe state is held.
    Held,
}

impl SafeEnd {
    /// What it is, for `thera devices`.
    pub fn doc(self) -> &'static str {
        match self {
            SafeEnd::Released => "zero effort, then Shutdown (controlword 0x0006): Ready to switch on, power stage off, each axis left to its declared hold (a brake closes; with none it is free)",
            SafeEnd::Held => "the last command held (a positioning drive's target at its measured position), then Quick stop (controlword 0x0002): Quick stop active, each drive holding on its own ramp",
        }
    }

    /// The controlword command that leaves a drive in it.
    pub fn command(self) -> thera_canopen::cia402::Command {
        match self {
            SafeEnd::Released => thera_canopen::cia402::Command::Shutdown,
            SafeEnd::Held => thera_canopen::cia402::Command::QuickStop,
        }
    }

    /// The power state it leaves a drive in.
    pub fn state(self) -> thera_canopen::cia402::State {
        match self {
            SafeEnd::Released => thera_canopen::cia402::State::ReadyToSwitchOn,
            SafeEnd::Held => thera_canopen::cia402::State::QuickStopActive,
        }
    }

    /// What each drive is set to do on its own (0x6007) when the master's
    /// heartbeat is lost — Thera killed, its host hung, the cable pulled:
    /// the same safe state without the master, the power stage off for a
    /// released device, a quick stop for a held one.
    pub fn abort_option(self) -> AbortOption {
        match self {
            SafeEnd::Released => AbortOption::DisableVoltage,
            SafeEnd::Held => AbortOption::QuickStop,
        }
    }

    /// What a quick stop does on each drive (0x605A), written and read
    /// back at bring-up: a held device's drives stay in Quick stop active,
    /// holding, whatever their own default (CiA 402's is 2: the power
    /// stage off after the ramp); a released device's end in Switch on
    /// disabled.
    pub fn quick_stop_option(self) -> QuickStopOption {
        match self {
            SafeEnd::Released => QuickStopOption::RampThenRelease,
            SafeEnd::Held => QuickStopOption::RampThenHold,
        }
    }

    /// The end of a drive whose rig declares `hold`: a brake holds with
    /// the power stage off, so the drive is released onto it (Shutdown; and
    /// without the master, Disable voltage); a drive-side hold is a quick
    /// stop that stays; with dynamic braking or none the device's own end.
    pub fn with(self, hold: Hold) -> SafeEnd {
        match hold {
            Hold::Brake => SafeEnd::Released,
            Hold::Drive => SafeEnd::Held,
            Hold::DynamicBraking { .. } | Hold::None => self,
        }
    }

    /// What a drive does when the master is lost, for `thera devices`.
    pub fn without_master_doc(self) -> String {
        format!(
            "each drive watches the master's heartbeat (0x1016: the bus's master_node, every heartbeat_ms) and, \
             {CONSUMER_FACTOR} heartbeat times without it, does on its own what 0x6007 = {} says: {}, \
             a quick stop being what 0x605A = {} says ({}) — {}; a Shutdown disables the drive function at once \
             (0x605B = 0: it comes only at rest), a fault first slows the axis on the quick stop ramp (0x605E = 2)",
            self.abort_option().code(),
            self.abort_option().name(),
            self.quick_stop_option().code(),
            self.quick_stop_option().name(),
            match self {
                SafeEnd::Released => "Switch on disabled, power stage off, each axis left to its declared hold",
                SafeEnd::Held => "Quick stop active, each drive holding on its own ramp",
            }
        )
    }
}

/// The heartbeat consumer times, in producer times (the rig's, which
/// refuses a heartbeat time whose consumer time would not fit 16 bits).
pub use thera_engine::rig::CONSUMER_FACTOR;

/// A device kind on CANopen.
#[derive(Debug, Clone, Copy)]
pub struct Map {
    /// The drives, by name (each a CiA 402 node), and what each moves.
    pub drives: &'static [(&'static str, Axis)],
    /// Each sensor of the kind's plant, in its order, and where it comes from.
    pub sensors: &'static [(&'static str, Source)],
    /// Each actuator, in its order, and where it goes (one per drive).
    pub actuators: &'static [(&'static str, Target)],
    /// The drives' state at the session's end (per drive as its rig's
    /// hold gives it: [`SafeEnd::with`]).
    pub end: SafeEnd,
    /// What gravity does to the device's load when nothing holds it (none:
    /// nothing falls). A gravity-loaded device on a real bus needs a hold
    /// declared for each drive, and one whose hold does not keep the load
    /// where it is is lowered to its rest before it is released.
    pub gravity_load: Option<&'static str>,
    /// The objects, PDOs and units of the mapping, and what they cost in
    /// fidelity, for `thera devices`.
    pub doc: &'static str,
}

impl Map {
    /// The index of the sensor that is drive `drive`'s position, if one is.
    pub fn position_sensor(&self, drive: &str) -> Option<usize> {
        self.sensors
            .iter()
            .position(|(_, s)| matches!(s, Source::Position { drive: d } if *d == drive))
    }
}

/// The simulated plant of a kind, for the simulated drive nodes of the
/// loopback bus.
pub type SimulatedPlant = Box<dyn Plant>;

/// Check a rig's description of a device on CANopen against the kind's
/// `map` without opening its bus: its drives, inputs, scaling and PDOs.
pub fn check(
    map: &'static Map,
    device: &CanopenDevice,
    rate_hz: f64,
) -> Result<BusLoad, DeviceError> {
    checked(map, device, rate_hz).map(|(_, load)| load)
}

/// [`check`], and the layout it checked.
fn checked(
    map: &'static Map,
    device: &CanopenDevice,
    rate_hz: f64,
) -> Result<(Vec<layout::NodeLayout>, BusLoad), DeviceError> {
    let scaling = Scaling::new(map, device)?;
    check_holds(map, device)?;
    let layouts = layout::layout(map, &scaling)?;
    let load = load::bus_load(&layouts, &scaling, device, rate_hz);
    if load.share().1 > MAX_BUS_SHARE {
        return Err(DeviceError::Refused(format!(
            "bus {}: the device's PDOs {} — past what a rig may use, which leaves room for SDO, emergencies and frames resent after an error; run the session at a lower rate, or give the device a bus of its own or a faster bit rate",
            device.bus.name,
            load.describe()
        )));
    }
    Ok((layouts, load))
}

/// The PDO layout of a device on CANopen, node by node, and its bus load
/// at `rate_hz`, for `thera check --rig` (checked as [`check`] checks it).
pub fn describe(
    map: &'static Map,
    device: &CanopenDevice,
    rate_hz: f64,
) -> Result<String, DeviceError> {
    let (layouts, load) = checked(map, device, rate_hz)?;
    let entries = |v: &[thera_canopen::pdo::Entry]| {
        v.iter()
            .map(|e| format!("{}/{}", e.address, e.bits))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut s = String::new();
    for l in &layouts {
        s += &format!(
            "    node {} ({}):",
            l.node,
            if l.is_io() { "I/O" } else { "drive" }
        );
        if !l.rpdo.is_empty() {
            s += &format!(" RPDO1 {};", entries(&l.rpdo));
        }
        for (n, (e, _)) in l.tpdos.iter().enumerate() {
            s += &format!(" TPDO{} {};", n + 1, entries(e));
        }
        if !l.is_io() {
            s += " TPDO4 0x6041:00/16 on change;";
        }
        s.pop();
        s += "\n";
    }
    s += &format!("    bus {} {}\n", device.bus.name, load.describe());
    Ok(s)
}

/// What gravity does to a device of `map` whose drives hold as `holds`
/// say, when one of them will be released with a hold that does not keep
/// the load (dynamic braking, or none): the device is lowered to its rest
/// before (the park, [`thera_engine::device::Plant::park_before_end`]).
/// None when nothing needs it: no gravity load, or every drive held.
pub fn park_reason(map: &Map, holds: impl IntoIterator<Item = Hold>) -> Option<&'static str> {
    let load = map.gravity_load?;
    holds
        .into_iter()
        .any(|h| map.end.with(h) == SafeEnd::Released && !h.holds())
        .then_some(load)
}

/// A gravity-loaded device on a real bus (anything but the loopback bus's
/// simulation) is refused when one of its drives declares no hold: with
/// Thera gone — killed, its host hung, the cable pulled — nothing would
/// keep the load from falling. The refusal names the key.
pub fn check_holds(map: &Map, device: &CanopenDevice) -> Result<(), DeviceError> {
    let (Some(load), false) = (
        map.gravity_load,
        device.bus.transport == Transport::Loopback,
    ) else {
        return Ok(());
    };
    for (name, _) in map.drives {
        if let Some(d) = device.drives.get(*name) {
            if d.hold == Hold::None {
                return Err(DeviceError::Refused(format!(
                    "drives.{name}.hold = \"none\" on bus {} (a real bus): {load}; \
                     declare how the drive holds its load without Thera: \"brake\", \"dynamic_braking\" or \"drive\"",
                    device.bus.name
                )));
            }
        }
    }
    Ok(())
}

/// Open a real bus of a rig (`slcan:` or `socketcan:`); the loopback bus
/// has no nodes outside a session's own simulation and is refused.
pub fn open_bus(device: &CanopenDevice) -> Result<Box<dyn PlantBusSend>, DeviceError> {
    match &device.bus.transport {
        Transport::Loopback => Err(DeviceError::Refused(format!(
            "bus {}: the loopback bus has no nodes outside a session (its drives are the session's simulation)",
            device.bus.name
        ))),
        Transport::Slcan { path, serial_baud } => {
            SlcanHost::open(path, Some(*serial_baud), device.bus.bitrate)
                .map(|h| Box::new(h) as Box<dyn PlantBusSend>)
                .map_err(|e| {
                    DeviceError::Refused(format!(
                        "bus {} (slcan on {}): {e}",
                        device.bus.name,
                        path.display()
                    ))
                })
        }
        Transport::SocketCan(interface) => socketcan_bus(interface).map_err(|e| {
            DeviceError::Refused(format!(
                "bus {} (SocketCAN {interface}): {e}",
                device.bus.name
            ))
        }),
    }
}

/// Build a device on CANopen: the rig's scaling checked against the
/// kind's map, the bus opened (the loopback bus with `body` behind its
/// simulated nodes), the nodes booted, their PDOs configured and read
/// back, each drive's cyclic mode confirmed, and each drive enabled by its
/// statusword. Every refusal names what was wrong.
pub fn build(
    kind: &'static dyn DeviceKind,
    controller: Box<dyn Controller>,
    map: &'static Map,
    device: &CanopenDevice,
    body: SimulatedPlant,
    control_rate_hz: f64,
) -> Result<DeviceParts, DeviceError> {
    check(map, device, control_rate_hz)?;
    let scaling = Scaling::new(map, device)?;
    let dt = 1.0 / control_rate_hz;
    let names = body.sensor_names();
    let bus: Box<dyn PlantBusSend> = match &device.bus.transport {
        Transport::Loopback => Box::new(SimulatedBus::new(
            map,
            &scaling,
            body,
            dt,
            device.heartbeat_ms,
            &[],
        )?),
        _ => open_bus(device)?,
    };
    let plant = CanopenPlant::start(map, scaling, bus, dt, device, names)?;
    Ok(DeviceParts {
        kind,
        controller,
        plant: Box::new(plant),
    })
}

/// An slcan adapter is hardware as far as the master can tell.
impl PlantBus for SlcanHost {
    fn is_simulated(&self) -> bool {
        false
    }
}

/// A SocketCAN interface (with the `socketcan` feature).
#[cfg(all(feature = "socketcan", target_os = "linux"))]
fn socketcan_bus(interface: &str) -> Result<Box<dyn PlantBusSend>, String> {
    thera_canopen::socketcan::SocketCan::open(interface)
        .map(|b| Box::new(b) as Box<dyn PlantBusSend>)
        .map_err(|e| e.to_string())
}

/// Without the `socketcan` feature, no SocketCAN bus is opened.
#[cfg(not(all(feature = "socketcan", target_os = "linux")))]
fn socketcan_bus(_interface: &str) -> Result<Box<dyn PlantBusSend>, String> {
    Err(
        "this thera was built without SocketCAN (build with `--features socketcan`, Linux only)"
            .into(),
    )
}

/// A SocketCAN interface is hardware as far as the master can tell.
#[cfg(all(feature = "socketcan", target_os = "linux"))]
impl PlantBus for thera_canopen::socketcan::SocketCan {
    fn is_simulated(&self) -> bool {
        false
    }
}
