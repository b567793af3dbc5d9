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
//! | `plant.rs` | the [`Plant`](thera_engine::device::Plant) over a bus: bring-up, cycle, stale data |
//! | `sim_bus.rs` | the loopback bus: simulated drive nodes with the simulated body behind them |

mod plant;
mod scaling;
mod sim_bus;

use thera_engine::device::{Controller, DeviceError, DeviceKind, DeviceParts, Plant};
use thera_engine::rig::{CanopenDevice, Transport};

pub use plant::{CanopenPlant, PlantBus, PlantBusSend};
pub use scaling::Scaling;
pub use sim_bus::SimulatedBus;

/// Where one of a kind's sensors comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// A drive's position actual value (0x6064), as a joint angle in deg.
    Angle {
        /// The drive's name in the map.
        drive: &'static str,
    },
    /// An input the rig names after the sensor (a drive's auxiliary input,
    /// 0x2100, on the node the rig gives).
    Input,
}

/// Where one of a kind's actuators goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// A drive's target torque (0x6071) in cyclic synchronous torque mode,
    /// from a joint torque in Nm.
    Torque {
        /// The drive's name in the map.
        drive: &'static str,
    },
}

/// A device kind on CANopen.
#[derive(Debug, Clone, Copy)]
pub struct Map {
    /// The drives, by name (each a CiA 402 node).
    pub drives: &'static [&'static str],
    /// Each sensor of the kind's plant, in its order, and where it comes from.
    pub sensors: &'static [(&'static str, Source)],
    /// Each actuator, in its order, and where it goes.
    pub actuators: &'static [(&'static str, Target)],
    /// What the mapping costs in fidelity, for `thera devices`.
    pub doc: &'static str,
}

/// The simulated plant of a kind, for the simulated drive nodes of the
/// loopback bus.
pub type SimulatedPlant = Box<dyn Plant>;

/// Build a device on CANopen: the rig's scaling checked against the
/// kind's map, the bus opened (the loopback bus with `body` behind its
/// simulated nodes), the nodes booted, their PDOs configured and read
/// back, cyclic synchronous torque confirmed, and each drive enabled by
/// its statusword. Every refusal names what was wrong.
pub fn build(
    kind: &'static dyn DeviceKind,
    controller: Box<dyn Controller>,
    map: &'static Map,
    device: &CanopenDevice,
    body: SimulatedPlant,
    control_rate_hz: f64,
) -> Result<DeviceParts, DeviceError> {
    let scaling = Scaling::new(map, device)?;
    let dt = 1.0 / control_rate_hz;
    let plant: Box<dyn Plant> = match &device.bus.transport {
        Transport::Loopback => {
            let names = body.sensor_names();
            let bus = SimulatedBus::new(map, &scaling, body, dt, device.heartbeat_ms, &[])?;
            Box::new(CanopenPlant::start(map, scaling, Box::new(bus), dt, device.heartbeat_ms, names)?)
        }
        other => {
            return Err(DeviceError::Refused(format!(
                "bus {} ({other:?}): only the loopback bus is built so far; real buses come with `thera run --rig`",
                device.bus.name
            )))
        }
    };
    Ok(DeviceParts {
        kind,
        controller,
        plant,
    })
}
