//! Rig files (`rigs/*.toml`): which plant each session device runs on —
//! `simulated`, or `canopen` (CiA 402 servo drives on a CAN bus) with its
//! bus, the node id of each drive and the scaling from drive units to the
//! device's SI units, and where each of its other sensors comes from.
//!
//! ```toml
//! name = "bench knee"
//! [buses.main]
//! transport = "slcan:/dev/ttyACM0"   # or "loopback", "socketcan:can0"
//! bitrate = 1000000
//! serial_baud = 115200
//! master_node = 127                  # the master's heartbeat id (the default)
//!
//! [devices.knee]
//! backend = "canopen"
//! bus = "main"
//! heartbeat_ms = 100                 # the master's and every node's
//! [devices.knee.drives.motor]
//! node = 2
//! heartbeat_ms = 50                  # this drive's own (optional)
//! counts_per_rev = 4096
//! gear_ratio = 100.0
//! sign = 1
//! rated_torque_nm = 0.4
//! hold = "brake"                     # or "dynamic_braking", "drive", "none"
//! vendor_id = 0x000000FB             # 0x1018, checked at bring-up (optional)
//! product_code = 0x00060000
//! [devices.knee.inputs.torque_nm]
//! node = 2
//! input = 1
//! scale = 0.001
//! ```
//!
//! Everything is checked when the file is read, before anything moves: an
//! unknown key, a kind the registry does not have, a device the protocol
//! uses but the rig does not name, a node id used twice on a bus (or the
//! master's), a bus
//! named but not described, and a scaling that is zero, negative or not
//! finite are each an error that names the key and says what is accepted.
//! Each drive declares how its load is held when no controller runs
//! ([`Hold`]); a gravity-loaded device on a real bus with a drive that
//! declares none is refused where the device is built.
//! Which drives and inputs a kind needs is the kind's own (its CANopen map,
//! checked when the device is built).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use thiserror::Error;

/// The heartbeat consumer times, in producer times: the master gives up on
/// a node, and a drive on the master, after two and a half heartbeat
/// periods without one.
pub const CONSUMER_FACTOR: f64 = 2.5;

/// The longest producer heartbeat time a rig may give, ms: its consumer
/// time ([`CONSUMER_FACTOR`] of it) must fit 0x1016's 16 bits of ms, or it
/// would be cut short (a node watched for less than it was promised).
pub const MAX_HEARTBEAT_MS: i64 = (u16::MAX as f64 / CONSUMER_FACTOR) as i64;

/// A rig file that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{path}: {message}")]
pub struct RigError {
    /// The rig file.
    pub path: String,
    /// What is wrong (the key first), and what is accepted.
    pub message: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    name: Option<String>,
    description: Option<String>,
    #[serde(default)]
    buses: BTreeMap<String, BusFile>,
    #[serde(default)]
    devices: BTreeMap<String, DeviceFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BusFile {
    transport: String,
    bitrate: Option<i64>,
    serial_baud: Option<i64>,
    master_node: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DeviceFile {
    backend: String,
    bus: Option<String>,
    heartbeat_ms: Option<i64>,
    #[serde(default)]
    drives: BTreeMap<String, DriveFile>,
    #[serde(default)]
    inputs: BTreeMap<String, InputFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DriveFile {
    node: i64,
    counts_per_rev: f64,
    gear_ratio: f64,
    sign: i64,
    rated_torque_nm: f64,
    zero_deg: Option<f64>,
    zero_m: Option<f64>,
    heartbeat_ms: Option<i64>,
    hold: Option<String>,
    torque_constant_nm_per_a: Option<f64>,
    terminal_resistance_ohm: Option<f64>,
    vendor_id: Option<i64>,
    product_code: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct InputFile {
    node: i64,
    input: i64,
    scale: f64,
    offset: Option<f64>,
}

/// A rig: the plant of each of its devices.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// The file it was read from.
    pub path: PathBuf,
    /// Its name (the file's stem when it gives none).
    pub name: String,
    /// What it is.
    pub description: String,
    /// Its devices, by kind.
    pub devices: BTreeMap<String, Backend>,
}

/// The plant of one rig device.
#[derive(Debug, Clone, PartialEq)]
pub enum Backend {
    /// The simulated body.
    Simulated,
    /// CiA 402 drives on a CAN bus.
    Canopen(CanopenDevice),
}

impl Backend {
    /// The backend's name in a rig file.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Simulated => "simulated",
            Backend::Canopen(_) => "canopen",
        }
    }
}

/// A device on CANopen.
#[derive(Debug, Clone, PartialEq)]
pub struct CanopenDevice {
    /// Its bus.
    pub bus: Bus,
    /// The producer heartbeat time, ms, of the master and of each node a
    /// drive's section does not give its own (each consumer's time is two
    /// and a half of the producer's).
    pub heartbeat_ms: u16,
    /// Its drives, by the names its kind's map gives them.
    pub drives: BTreeMap<String, Drive>,
    /// Its sensors read from inputs, by sensor name.
    pub inputs: BTreeMap<String, Input>,
}

/// A CAN bus.
#[derive(Debug, Clone, PartialEq)]
pub struct Bus {
    /// Its name in the rig.
    pub name: String,
    /// How it is reached.
    pub transport: Transport,
    /// CAN bit rate, bit/s.
    pub bitrate: u32,
    /// The node id the master's heartbeat goes out with (127 unless the
    /// rig says), which the drives watch: no node of the bus may have it.
    pub master_node: u8,
}

/// The master's node id on a bus whose rig names none.
pub const MASTER_NODE: u8 = 127;

/// How a bus is reached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Transport {
    /// The in-process bus, with simulated drive nodes on it.
    Loopback,
    /// A SocketCAN interface.
    SocketCan(String),
    /// An slcan adapter on a serial port, at a serial rate.
    Slcan {
        /// The port.
        path: PathBuf,
        /// Its serial rate, bit/s.
        serial_baud: u32,
    },
}

/// One drive and the scaling from its units to the device's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drive {
    /// Node id (1 … 127).
    pub node: u8,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: f64,
    /// Motor revolutions per joint revolution (or per metre travelled for a
    /// linear axis, as its kind says).
    pub gear_ratio: f64,
    /// +1, or −1 where the drive counts the other way.
    pub sign: f64,
    /// Motor rated torque (0x6076), Nm: the unit of target and actual torque
    /// (per mille of it).
    pub rated_torque_nm: f64,
    /// The axis's reading at zero counts (deg, or m), once homed.
    pub zero: f64,
    /// The key that gave it (`zero_deg` or `zero_m`), checked against the
    /// axis the kind's map says the drive moves.
    pub zero_key: Option<&'static str>,
    /// Its producer heartbeat time, ms (the device's unless the drive's
    /// section gives its own).
    pub heartbeat_ms: u16,
    /// How its load is held when no controller runs (`hold`).
    pub hold: Hold,
    /// The drive's identity as the rig names it (0x1018 sub 1 and 2,
    /// `vendor_id` and `product_code`): a node that answers with another
    /// refuses the start. None: not checked.
    pub vendor_id: Option<u32>,
    /// See `vendor_id`.
    pub product_code: Option<u32>,
}

/// How a drive's load is held when no controller runs — the session
/// ended, or the master lost (Thera killed, its host hung, the cable
/// pulled) — as the rig declares it per drive (`hold = "…"`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Hold {
    /// `brake`: a holding brake that the drive's brake control closes
    /// whenever its power stage is off (Shutdown, Disable voltage, a
    /// fault): the axis holds where it was.
    Brake,
    /// `dynamic_braking`: with the power stage off the drive shorts the
    /// motor's windings — a damping torque −k·ω, k = kt²/R at the motor
    /// (`torque_constant_nm_per_a`, `terminal_resistance_ohm`): the load
    /// moves, but no faster than its weight against that damping.
    DynamicBraking {
        /// k at the motor, Nm·s/rad.
        motor_damping_nms: f64,
    },
    /// `drive`: the drive holds on its own — a quick stop to standstill
    /// that stays in Quick stop active (0x605A = 6), taken on the master's
    /// loss too (0x6007 = 3).
    Drive,
    /// `none` (also when the rig says nothing): nothing holds the load
    /// without a controller.
    None,
}

impl Hold {
    /// Its spelling in a rig file.
    pub fn key(self) -> &'static str {
        match self {
            Hold::Brake => "brake",
            Hold::DynamicBraking { .. } => "dynamic_braking",
            Hold::Drive => "drive",
            Hold::None => "none",
        }
    }

    /// It keeps a load where it is without a controller (a brake, or the
    /// drive's own hold); dynamic braking only slows it, none lets it go.
    pub fn holds(self) -> bool {
        matches!(self, Hold::Brake | Hold::Drive)
    }

    /// What it does, for `thera devices --rig`.
    pub fn doc(self) -> String {
        match self {
            Hold::Brake => "holding brake: closed by the drive whenever its power stage is off".into(),
            Hold::DynamicBraking { motor_damping_nms } => format!(
                "dynamic braking: windings shorted with the power stage off, a damping torque of {motor_damping_nms:.4} Nm·s/rad at the motor (kt²/R); the load is slowed, not held"
            ),
            Hold::Drive => "drive-side hold: a quick stop to standstill that stays in Quick stop active (0x605A = 6), taken on the master's loss too (0x6007 = 3)".into(),
            Hold::None => "none: nothing holds the load without a controller".into(),
        }
    }
}

/// The holds a rig accepts, as spelled.
const HOLDS: &str = "\"brake\", \"dynamic_braking\" (with torque_constant_nm_per_a and terminal_resistance_ohm), \"drive\" and \"none\"";

fn parse_hold(k: &str, f: &DriveFile) -> Result<Hold, String> {
    let motor = (f.torque_constant_nm_per_a, f.terminal_resistance_ohm);
    let hold = match f.hold.as_deref() {
        None | Some("none") => Hold::None,
        Some("brake") => Hold::Brake,
        Some("drive") => Hold::Drive,
        Some("dynamic_braking") => {
            let (Some(kt), Some(r)) = motor else {
                return Err(format!(
                    "{k}.hold = \"dynamic_braking\": the damping is the motor's, kt²/R: give torque_constant_nm_per_a and terminal_resistance_ohm"
                ));
            };
            let kt = positive(&format!("{k}.torque_constant_nm_per_a"), kt)?;
            let r = positive(&format!("{k}.terminal_resistance_ohm"), r)?;
            return Ok(Hold::DynamicBraking {
                motor_damping_nms: kt * kt / r,
            });
        }
        Some(h) => return Err(format!("{k}.hold = \"{h}\": accepted are {HOLDS}")),
    };
    if motor.0.is_some() || motor.1.is_some() {
        return Err(format!(
            "{k}: torque_constant_nm_per_a and terminal_resistance_ohm give a dynamic braking's damping; this drive's hold is \"{}\"",
            hold.key()
        ));
    }
    Ok(hold)
}

/// A sensor read from an input of a node: SI value = scale × raw + offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Input {
    /// Node id.
    pub node: u8,
    /// Input number (1 … 8).
    pub input: u8,
    /// SI units per raw unit.
    pub scale: f64,
    /// SI value at raw 0.
    pub offset: f64,
}

fn positive(key: &str, v: f64) -> Result<f64, String> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{key} = {v}: a positive finite number is accepted"))
    }
}

/// An identity value of 0x1018 (32 bits; the rig may write it in hex).
fn identity(key: &str, v: Option<i64>) -> Result<Option<u32>, String> {
    v.map(|v| {
        u32::try_from(v).map_err(|_| {
            format!("{key} = {v}: a 32-bit unsigned value (0 to 0xFFFFFFFF) is accepted")
        })
    })
    .transpose()
}

fn node_id(key: &str, v: i64) -> Result<u8, String> {
    u8::try_from(v)
        .ok()
        .filter(|n| (1..=127).contains(n))
        .ok_or_else(|| format!("{key} = {v}: a node id is 1 to 127"))
}

/// A bus's transport as a rig (or `--bus`) writes it: `loopback`,
/// `socketcan:INTERFACE` or `slcan:PORT` (with its serial rate).
fn parse_transport(key: &str, t: &str, serial_baud: Option<i64>) -> Result<Transport, String> {
    Ok(match t {
        "loopback" => Transport::Loopback,
        t if t.starts_with("socketcan:") && t.len() > 10 => Transport::SocketCan(t[10..].to_string()),
        t if t.starts_with("slcan:") && t.len() > 6 => Transport::Slcan {
            path: PathBuf::from(&t[6..]),
            serial_baud: match serial_baud {
                Some(v) if (9600..=4_000_000).contains(&v) => v as u32,
                Some(v) => return Err(format!("{key}.serial_baud = {v}: a serial rate of 9600 to 4000000 bit/s is accepted")),
                None => return Err(format!("{key}.serial_baud: an slcan bus needs its serial rate (for example 115200)")),
            },
        },
        t => {
            return Err(format!(
                "{key}.transport = \"{t}\": accepted are \"loopback\", \"socketcan:INTERFACE\" and \"slcan:PORT\""
            ))
        }
    })
}

const BITRATES: [u32; 8] = [
    10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 1_000_000,
];

impl Rig {
    /// Read the rig file at `path`.
    pub fn load(path: &Path) -> Result<Rig, RigError> {
        let text = std::fs::read_to_string(path).map_err(|e| RigError {
            path: path.display().to_string(),
            message: format!("cannot be read: {e}"),
        })?;
        Rig::parse(&text, path)
    }

    /// Read a rig from `text` (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Rig, RigError> {
        let err = |message: String| RigError {
            path: path.display().to_string(),
            message,
        };
        let file: RigFile =
            toml::from_str(text).map_err(|e| err(crate::patient::toml_error(text, &e)))?;
        let mut buses = BTreeMap::new();
        for (name, b) in &file.buses {
            let key = format!("buses.{name}");
            let transport = parse_transport(&key, &b.transport, b.serial_baud).map_err(err)?;
            if b.serial_baud.is_some() && !matches!(transport, Transport::Slcan { .. }) {
                return Err(err(format!(
                    "{key}.serial_baud: only an slcan bus has a serial rate"
                )));
            }
            let bitrate = match b.bitrate {
                None => 1_000_000,
                Some(v) if u32::try_from(v).is_ok_and(|b| BITRATES.contains(&b)) => v as u32,
                Some(v) => {
                    return Err(err(format!(
                        "{key}.bitrate = {v}: accepted are {}",
                        BITRATES.map(|b| b.to_string()).join(", ")
                    )))
                }
            };
            let master_node = match b.master_node {
                None => MASTER_NODE,
                Some(v) => node_id(&format!("{key}.master_node"), v).map_err(err)?,
            };
            buses.insert(
                name.clone(),
                Bus {
                    name: name.clone(),
                    transport,
                    bitrate,
                    master_node,
                },
            );
        }
        let mut devices = BTreeMap::new();
        // (bus, node) -> who drives it.
        let mut drive_nodes: BTreeMap<(String, u8), String> = BTreeMap::new();
        for (kind, d) in &file.devices {
            let key = format!("devices.{kind}");
            let backend = match d.backend.as_str() {
                "simulated" => {
                    for (k, present) in [
                        ("bus", d.bus.is_some()),
                        ("heartbeat_ms", d.heartbeat_ms.is_some()),
                        ("drives", !d.drives.is_empty()),
                        ("inputs", !d.inputs.is_empty()),
                    ] {
                        if present {
                            return Err(err(format!("{key}.{k}: a simulated device has no {k}")));
                        }
                    }
                    Backend::Simulated
                }
                "canopen" => {
                    let Some(bus_name) = &d.bus else {
                        return Err(err(format!(
                            "{key}.bus: a CANopen device names its bus (one of [buses])"
                        )));
                    };
                    let Some(bus) = buses.get(bus_name) else {
                        let known: Vec<&str> = buses.keys().map(String::as_str).collect();
                        return Err(err(format!(
                            "{key}.bus = \"{bus_name}\": no such bus; the rig describes {}",
                            if known.is_empty() {
                                "none".to_string()
                            } else {
                                known.join(", ")
                            }
                        )));
                    };
                    let heartbeat = |key: &str, v: i64| {
                        match v {
                        1..=MAX_HEARTBEAT_MS => Ok(v as u16),
                        v => Err(format!(
                            "{key}.heartbeat_ms = {v}: 1 to {MAX_HEARTBEAT_MS} ms is accepted (each node is watched for {CONSUMER_FACTOR} heartbeat times, which a consumer heartbeat time, 0x1016, holds in 16 bits of ms)"
                        )),
                    }
                    };
                    let heartbeat_ms =
                        heartbeat(&key, d.heartbeat_ms.unwrap_or(100)).map_err(err)?;
                    let mut drives = BTreeMap::new();
                    for (name, f) in &d.drives {
                        let k = format!("{key}.drives.{name}");
                        let drive = (|| -> Result<Drive, String> {
                            Ok(Drive {
                                node: node_id(&format!("{k}.node"), f.node)?,
                                counts_per_rev: positive(
                                    &format!("{k}.counts_per_rev"),
                                    f.counts_per_rev,
                                )?,
                                gear_ratio: positive(&format!("{k}.gear_ratio"), f.gear_ratio)?,
                                sign: match f.sign {
                                    1 => 1.0,
                                    -1 => -1.0,
                                    s => {
                                        return Err(format!("{k}.sign = {s}: 1 or -1 is accepted"))
                                    }
                                },
                                rated_torque_nm: positive(
                                    &format!("{k}.rated_torque_nm"),
                                    f.rated_torque_nm,
                                )?,
                                zero: match (f.zero_deg, f.zero_m) {
                                    (None, None) => 0.0,
                                    (Some(_), Some(_)) => {
                                        return Err(format!(
                                            "{k}: zero_deg and zero_m both given; a rotary axis takes zero_deg, a linear one zero_m"
                                        ))
                                    }
                                    (Some(z), None) | (None, Some(z)) if z.is_finite() => z,
                                    (Some(z), None) | (None, Some(z)) => {
                                        return Err(format!(
                                            "{k}.{} = {z}: a finite number is accepted",
                                            if f.zero_deg.is_some() { "zero_deg" } else { "zero_m" }
                                        ))
                                    }
                                },
                                zero_key: match (f.zero_deg, f.zero_m) {
                                    (Some(_), _) => Some("zero_deg"),
                                    (_, Some(_)) => Some("zero_m"),
                                    _ => None,
                                },
                                heartbeat_ms: match f.heartbeat_ms {
                                    None => heartbeat_ms,
                                    Some(v) => heartbeat(&k, v)?,
                                },
                                hold: parse_hold(&k, f)?,
                                vendor_id: identity(&format!("{k}.vendor_id"), f.vendor_id)?,
                                product_code: identity(
                                    &format!("{k}.product_code"),
                                    f.product_code,
                                )?,
                            })
                        })()
                        .map_err(err)?;
                        if drive.node == bus.master_node {
                            return Err(err(format!(
                                "{k}.node = {}: node {} is the master's on bus {bus_name} (buses.{bus_name}.master_node); give the drive another id, or the master another",
                                drive.node, drive.node
                            )));
                        }
                        if let Some(other) =
                            drive_nodes.insert((bus_name.clone(), drive.node), k.clone())
                        {
                            return Err(err(format!(
                                "{k}.node = {}: node {} on bus {bus_name} is already {other}",
                                drive.node, drive.node
                            )));
                        }
                        drives.insert(name.clone(), drive);
                    }
                    let mut inputs = BTreeMap::new();
                    for (name, f) in &d.inputs {
                        let k = format!("{key}.inputs.{name}");
                        let input = (|| -> Result<Input, String> {
                            let scale = f.scale;
                            if !(scale.is_finite() && scale != 0.0) {
                                return Err(format!(
                                    "{k}.scale = {scale}: a finite number other than 0 is accepted"
                                ));
                            }
                            Ok(Input {
                                node: node_id(&format!("{k}.node"), f.node)?,
                                input: u8::try_from(f.input)
                                    .ok()
                                    .filter(|i| (1..=8).contains(i))
                                    .ok_or_else(|| {
                                    format!("{k}.input = {}: inputs 1 to 8 are accepted", f.input)
                                })?,
                                scale,
                                offset: match f.offset {
                                    None => 0.0,
                                    Some(o) if o.is_finite() => o,
                                    Some(o) => {
                                        return Err(format!(
                                            "{k}.offset = {o}: a finite number is accepted"
                                        ))
                                    }
                                },
                            })
                        })()
                        .map_err(err)?;
                        if input.node == bus.master_node {
                            return Err(err(format!(
                                "{k}.node = {}: node {} is the master's on bus {bus_name} (buses.{bus_name}.master_node); give the node another id, or the master another",
                                input.node, input.node
                            )));
                        }
                        inputs.insert(name.clone(), input);
                    }
                    Backend::Canopen(CanopenDevice {
                        bus: bus.clone(),
                        heartbeat_ms,
                        drives,
                        inputs,
                    })
                }
                b => {
                    return Err(err(format!(
                        "{key}.backend = \"{b}\": \"simulated\" or \"canopen\" is accepted"
                    )))
                }
            };
            devices.insert(kind.clone(), backend);
        }
        // An input on a node no drive of this rig has is an I/O node: it
        // must not be another device's drive either.
        for (kind, b) in &devices {
            if let Backend::Canopen(c) = b {
                for (name, i) in &c.inputs {
                    if let Some(owner) = drive_nodes.get(&(c.bus.name.clone(), i.node)) {
                        if !owner.starts_with(&format!("devices.{kind}.")) {
                            return Err(err(format!(
                                "devices.{kind}.inputs.{name}.node = {}: node {} on bus {} is {owner}",
                                i.node, i.node, c.bus.name
                            )));
                        }
                    }
                }
            }
        }
        Ok(Rig {
            path: path.to_path_buf(),
            name: file.name.unwrap_or_else(|| {
                path.file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
            }),
            description: file.description.unwrap_or_default(),
            devices,
        })
    }

    /// Put every CANopen device of the rig on the bus `spec` (`--bus` for
    /// bring-up and tests): `loopback`, `socketcan:INTERFACE`, or
    /// `slcan:PORT` with an optional `@SERIAL_RATE` (115200 when not
    /// given; a pseudo-terminal ignores it). Each device keeps its bus's
    /// name and bit rate.
    pub fn override_bus(&mut self, spec: &str) -> Result<(), RigError> {
        let err = |message: String| RigError {
            path: self.path.display().to_string(),
            message,
        };
        let (t, baud) = match spec.strip_prefix("slcan:").and_then(|r| r.rsplit_once('@')) {
            Some((port, rate)) => (
                format!("slcan:{port}"),
                Some(rate.parse::<i64>().map_err(|_| {
                    err(format!(
                        "--bus {spec}: `{rate}` is not a serial rate in bit/s"
                    ))
                })?),
            ),
            None => (
                spec.to_string(),
                spec.starts_with("slcan:").then_some(115_200),
            ),
        };
        let transport = parse_transport("--bus", &t, baud).map_err(|m| {
            err(m.replacen("--bus.transport = ", "--bus ", 1).replacen(
                "--bus.serial_baud",
                "--bus",
                1,
            ))
        })?;
        let mut any = false;
        for b in self.devices.values_mut() {
            if let Backend::Canopen(c) = b {
                c.bus.transport = transport.clone();
                any = true;
            }
        }
        if any {
            Ok(())
        } else {
            Err(err(format!(
                "--bus {spec}: the rig has no CANopen device whose bus it could replace"
            )))
        }
    }

    /// Check the rig against the registry's kinds and the protocol's
    /// devices: every device of the rig is a known kind, and every device
    /// the protocol uses is in the rig.
    pub fn check(&self, known: &[&str], used: &[&str]) -> Result<(), RigError> {
        let err = |message: String| RigError {
            path: self.path.display().to_string(),
            message,
        };
        for kind in self.devices.keys() {
            if !known.contains(&kind.as_str()) {
                return Err(err(format!(
                    "devices.{kind}: no device kind `{kind}`; kinds: {}",
                    known.join(", ")
                )));
            }
        }
        for u in used {
            if !self.devices.contains_key(*u) {
                return Err(err(format!(
                    "devices.{u}: the protocol uses the {u}, which the rig does not name (add [devices.{u}] with its backend)"
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "bench"
[buses.main]
transport = "slcan:/dev/ttyACM0"
serial_baud = 115200
[devices.knee]
backend = "canopen"
bus = "main"
[devices.knee.drives.motor]
node = 2
counts_per_rev = 4096
gear_ratio = 100.0
sign = -1
rated_torque_nm = 0.4
[devices.knee.inputs.torque_nm]
node = 2
input = 1
scale = 0.001
[devices.balance]
backend = "simulated"
"#;

    fn parse(text: &str) -> Result<Rig, RigError> {
        Rig::parse(text, Path::new("rigs/t.toml"))
    }

    #[test]
    fn bus_puts_every_canopen_device_on_one_bus() {
        let mut r = parse(GOOD).unwrap();
        r.override_bus("slcan:/dev/pts/7").unwrap();
        let Backend::Canopen(k) = &r.devices["knee"] else {
            panic!("canopen")
        };
        assert_eq!(
            k.bus.transport,
            Transport::Slcan {
                path: PathBuf::from("/dev/pts/7"),
                serial_baud: 115_200
            }
        );
        assert_eq!(
            r.devices["balance"],
            Backend::Simulated,
            "a simulated device stays"
        );
        r.override_bus("slcan:/dev/ttyACM0@921600").unwrap();
        let Backend::Canopen(k) = &r.devices["knee"] else {
            panic!("canopen")
        };
        assert!(matches!(
            k.bus.transport,
            Transport::Slcan {
                serial_baud: 921_600,
                ..
            }
        ));
        r.override_bus("loopback").unwrap();
        for (spec, says) in [
            ("can0", "--bus \"can0\": accepted are"),
            ("slcan:/dev/x@fast", "`fast` is not a serial rate"),
            (
                "slcan:/dev/x@12",
                "--bus = 12: a serial rate of 9600 to 4000000",
            ),
        ] {
            let e = r.override_bus(spec).unwrap_err();
            assert!(e.message.contains(says), "{spec}: {e}");
        }
        let mut sim = parse("[devices.knee]\nbackend = \"simulated\"\n").unwrap();
        assert!(sim
            .override_bus("loopback")
            .unwrap_err()
            .message
            .contains("no CANopen device"));
    }

    #[test]
    fn a_good_rig_reads_with_its_defaults() {
        let r = parse(GOOD).unwrap();
        assert_eq!(r.name, "bench");
        let Backend::Canopen(k) = &r.devices["knee"] else {
            panic!("canopen")
        };
        assert_eq!(k.bus.bitrate, 1_000_000);
        assert_eq!(k.heartbeat_ms, 100);
        assert_eq!(k.bus.master_node, MASTER_NODE);
        assert_eq!(k.drives["motor"].heartbeat_ms, 100, "the device's");
        let own = parse(&GOOD.replacen("sign = -1", "sign = -1\nheartbeat_ms = 40", 1)).unwrap();
        let Backend::Canopen(k2) = &own.devices["knee"] else {
            panic!("canopen")
        };
        assert_eq!(k2.drives["motor"].heartbeat_ms, 40);
        assert_eq!(k.drives["motor"].hold, Hold::None, "unless the rig says");
        let braked = parse(&GOOD.replacen(
            "sign = -1",
            "sign = -1\nhold = \"dynamic_braking\"\ntorque_constant_nm_per_a = 0.06\nterminal_resistance_ohm = 1.2",
            1,
        ))
        .unwrap();
        let Backend::Canopen(k3) = &braked.devices["knee"] else {
            panic!("canopen")
        };
        let Hold::DynamicBraking { motor_damping_nms } = k3.drives["motor"].hold else {
            panic!("{:?}", k3.drives["motor"].hold)
        };
        assert!((motor_damping_nms - 0.003).abs() < 1e-12, "kt²/R");
        assert_eq!(
            k.bus.transport,
            Transport::Slcan {
                path: "/dev/ttyACM0".into(),
                serial_baud: 115_200
            }
        );
        assert_eq!(k.drives["motor"].sign, -1.0);
        assert_eq!(k.inputs["torque_nm"].scale, 0.001);
        assert_eq!(r.devices["balance"], Backend::Simulated);
        r.check(&["knee", "balance"], &["knee"]).unwrap();
        let e = r.check(&["knee", "balance"], &["ankle"]).unwrap_err();
        assert!(
            e.message
                .contains("devices.ankle: the protocol uses the ankle"),
            "{e}"
        );
        let e = r.check(&["knee"], &["knee"]).unwrap_err();
        assert!(e.message.contains("no device kind `balance`"), "{e}");
    }

    /// A file that is not TOML is told on one line, with its place: the
    /// parser's snippet spanned several, which the terminal showed as
    /// `\x0a` escapes.
    #[test]
    fn a_rig_that_is_not_toml_is_told_on_one_line_with_its_place() {
        let e = parse(&GOOD.replacen("sign = -1", "sign = ", 1)).unwrap_err();
        assert!(!e.message.contains('\n'), "{}", e.message);
        assert!(
            e.message.starts_with("line 13, column 8: ")
                && e.message.contains("string values must be quoted"),
            "{}",
            e.message
        );
    }

    #[test]
    fn every_kind_of_bad_rig_is_refused_with_its_key() {
        for (change, says) in [
            (
                ("gear_ratio = 100.0", "gear_ratio = 0"),
                "devices.knee.drives.motor.gear_ratio = 0: a positive finite number",
            ),
            (
                ("gear_ratio = 100.0", "gear_ratio = -3.0"),
                "gear_ratio = -3: a positive",
            ),
            (
                ("gear_ratio = 100.0", "gear_ratio = nan"),
                "gear_ratio = NaN: a positive",
            ),
            (
                ("rated_torque_nm = 0.4", "rated_torque_nm = inf"),
                "rated_torque_nm = inf",
            ),
            (("sign = -1", "sign = 2"), "sign = 2: 1 or -1"),
            (
                ("node = 2\ncounts", "node = 200\ncounts"),
                "node = 200: a node id is 1 to 127",
            ),
            (
                ("serial_baud = 115200", "serial_baud = 115200\nmaster_node = 0"),
                "buses.main.master_node = 0: a node id is 1 to 127",
            ),
            (
                ("serial_baud = 115200", "serial_baud = 115200\nmaster_node = 2"),
                "devices.knee.drives.motor.node = 2: node 2 is the master's on bus main (buses.main.master_node)",
            ),
            (
                ("sign = -1", "sign = -1\nheartbeat_ms = 0"),
                "devices.knee.drives.motor.heartbeat_ms = 0: 1 to 26214 ms",
            ),
            // Its consumer time, 2.5 times it, would not fit 16 bits: it
            // was cut to 65535 ms, the node watched for less than promised.
            (
                ("sign = -1", "sign = -1\nheartbeat_ms = 30000"),
                "devices.knee.drives.motor.heartbeat_ms = 30000: 1 to 26214 ms is accepted (each node is watched for 2.5 heartbeat times",
            ),
            // 2^32 + 1 Mbit/s wrapped to 1 Mbit/s in 32 bits, and ran.
            (
                ("serial_baud = 115200", "serial_baud = 115200\nbitrate = 4295967296"),
                "buses.main.bitrate = 4295967296: accepted are",
            ),
            (
                ("sign = -1", "sign = -1\nhold = \"clamp\""),
                "devices.knee.drives.motor.hold = \"clamp\": accepted are \"brake\", \"dynamic_braking\"",
            ),
            (
                ("sign = -1", "sign = -1\nhold = \"dynamic_braking\""),
                "devices.knee.drives.motor.hold = \"dynamic_braking\": the damping is the motor's, kt²/R: give torque_constant_nm_per_a and terminal_resistance_ohm",
            ),
            (
                ("sign = -1", "sign = -1\nhold = \"dynamic_braking\"\ntorque_constant_nm_per_a = 0.05\nterminal_resistance_ohm = 0"),
                "devices.knee.drives.motor.terminal_resistance_ohm = 0: a positive finite number",
            ),
            (
                ("sign = -1", "sign = -1\nhold = \"brake\"\ntorque_constant_nm_per_a = 0.05"),
                "devices.knee.drives.motor: torque_constant_nm_per_a and terminal_resistance_ohm give a dynamic braking's damping; this drive's hold is \"brake\"",
            ),
            (
                ("sign = -1", "sign = -1\nproduct_code = -1"),
                "devices.knee.drives.motor.product_code = -1: a 32-bit unsigned value",
            ),
            (
                ("scale = 0.001", "scale = 0"),
                "scale = 0: a finite number other than 0",
            ),
            (("input = 1", "input = 9"), "input = 9: inputs 1 to 8"),
            (
                ("backend = \"canopen\"", "backend = \"ethercat\""),
                "backend = \"ethercat\": \"simulated\" or \"canopen\"",
            ),
            (
                ("bus = \"main\"", "bus = \"side\""),
                "bus = \"side\": no such bus; the rig describes main",
            ),
            (
                ("serial_baud = 115200", "serial_baud = 12"),
                "serial_baud = 12",
            ),
            (
                ("transport = \"slcan:/dev/ttyACM0\"", "transport = \"usb\""),
                "transport = \"usb\": accepted are",
            ),
            (
                ("gear_ratio = 100.0", "gear_ratio = 100.0\ngearing = 3"),
                "unknown field `gearing`",
            ),
            (
                (
                    "[devices.balance]\nbackend = \"simulated\"",
                    "[devices.balance]\nbackend = \"simulated\"\nbus = \"main\"",
                ),
                "devices.balance.bus: a simulated device has no bus",
            ),
        ] {
            let text = GOOD.replacen(change.0, change.1, 1);
            assert_ne!(text, GOOD, "{change:?}");
            let e = parse(&text).expect_err(change.1);
            assert!(e.to_string().contains(says), "{change:?}: {e}");
            assert!(e.to_string().starts_with("rigs/t.toml: "), "{e}");
        }
        // A node id used twice on a bus.
        let twice = format!("{GOOD}\n[devices.ankle]\nbackend = \"canopen\"\nbus = \"main\"\n[devices.ankle.drives.leg1]\nnode = 2\ncounts_per_rev = 4096\ngear_ratio = 1.0\nsign = 1\nrated_torque_nm = 1.0\n");
        let e = parse(&twice).unwrap_err();
        assert!(
            e.message
                .contains("devices.knee.drives.motor.node = 2: node 2 on bus main is already devices.ankle.drives.leg1"),
            "{e}"
        );
        // A malformed file says where.
        let e = parse("[devices.knee\n").unwrap_err();
        assert!(e.message.contains("line 1"), "{e}");
    }
}
