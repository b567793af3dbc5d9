//! A simulated CiA 402 servo drive node: the object dictionary a drive of
//! the profile has (the objects Thera uses), its NMT state and heartbeat,
//! its SDO server, its PDOs on SYNC, and the power state machine moved by
//! the controlword (written by SDO or RPDO) and shown in the statusword. A
//! simulated device behind it sets the actual values and reads the targets;
//! the node knows no physics.
//!
//! Its dictionary is the one `canopen/eds/thera-drive-sim.eds` describes,
//! so that standard CANopen tools can talk to it.

use crate::cia402::{self, Command as Cw, State as PowerState};
use crate::frame::Frame;
use crate::nmt::{self, Command as Nmt, State as NmtState};
use crate::od::{Access, DataType, Default, DeviceInfo, Object, ObjectDictionary, Variable};
use crate::pdo::{self, Direction, COB_INVALID};
use crate::sdo::{Address, Server};

/// CiA 402's device type: a servo drive (profile 402, type 0x0002).
pub const DEVICE_TYPE: u32 = 0x0002_0192;
/// Vendor id of the simulated drive (none registered: 0).
pub const VENDOR_ID: u32 = 0;
/// Product code of the simulated drive.
pub const PRODUCT_CODE: u32 = 0x5448_0001;
/// PDOs each way.
pub const PDOS: u16 = 4;
/// CiA 401's device type: a generic I/O module with analogue inputs
/// (profile 401, bit 18 of the additional information).
pub const IO_DEVICE_TYPE: u32 = 0x0004_0191;
/// Product code of the simulated I/O node.
pub const IO_PRODUCT_CODE: u32 = 0x5448_0002;
/// Analogue inputs of the simulated I/O node.
pub const IO_INPUTS: u8 = 8;

/// The objects of the simulated drive that carry its process data.
pub mod obj {
    /// The profile's own objects, named once (in [`crate::cia402`]):
    /// controlword, statusword, error code.
    pub use crate::cia402::{CONTROLWORD, ERROR_CODE, STATUSWORD};
    /// Modes of operation.
    pub const MODES: u16 = crate::cia402::MODES_OF_OPERATION;
    /// Modes of operation display.
    pub const MODES_DISPLAY: u16 = crate::cia402::MODES_OF_OPERATION_DISPLAY;
    /// Position actual value, increments.
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Velocity actual value, increments/s.
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Target torque, per mille of rated torque.
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// Motor rated torque, mNm.
    pub const RATED_TORQUE: u16 = 0x6076;
    /// Torque actual value, per mille of rated torque.
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    /// Target position, increments.
    pub const TARGET_POSITION: u16 = 0x607A;
    /// Target velocity, increments/s.
    pub const TARGET_VELOCITY: u16 = 0x60FF;
    /// Supported drive modes.
    pub const SUPPORTED_MODES: u16 = 0x6502;
    /// Producer heartbeat time, ms.
    pub const HEARTBEAT: u16 = 0x1017;
    /// Consumer heartbeat time: sub 1 the node watched and the time, ms.
    pub const CONSUMER_HEARTBEAT: u16 = crate::nmt::CONSUMER_HEARTBEAT;
    /// Abort connection option code: what the drive does when the
    /// heartbeat it consumes is lost.
    pub const ABORT_CONNECTION: u16 = crate::cia402::ABORT_CONNECTION;
    /// Quick stop option code (0x605A).
    pub const QUICK_STOP_OPTION: u16 = crate::cia402::QUICK_STOP_OPTION;
    /// Shutdown option code.
    pub const SHUTDOWN_OPTION: u16 = crate::cia402::SHUTDOWN_OPTION;
    /// Fault reaction option code.
    pub const FAULT_REACTION_OPTION: u16 = crate::cia402::FAULT_REACTION_OPTION;
    /// Auxiliary inputs (manufacturer specific): sub 1 … 8, raw INTEGER32
    /// values of the sensors wired to the drive (an analog input's ADC
    /// reading, an auxiliary encoder's count).
    pub const AUX_INPUTS: u16 = 0x2100;
    /// CiA 401: read analogue input 16-bit, sub 1 … [`IO_INPUTS`](super::IO_INPUTS).
    pub const ANALOGUE_INPUTS: u16 = 0x6401;
}

fn var(name: &str, t: DataType, a: Access, d: i64) -> Variable {
    Variable::new(name, t, a, Default::Number(d))
}

/// The objects of CiA 301 every simulated node has: device type, error
/// register, name, the COB-IDs of SYNC and EMCY, consumer and producer
/// heartbeat times, identity, and four PDOs each way (each TPDO with its
/// event timer).
fn communication(node: u8, device_type: u32, product_code: u32, name: &str) -> ObjectDictionary {
    use Access::*;
    use DataType::*;
    let mut od = ObjectDictionary::new(node);
    od.insert(
        nmt::DEVICE_TYPE,
        Object::Var(var(
            "Device type",
            Unsigned32,
            ReadOnly,
            i64::from(device_type),
        )),
    );
    od.insert(
        0x1001,
        Object::Var(var("Error register", Unsigned8, ReadOnly, 0).mappable()),
    );
    od.insert(
        0x1008,
        Object::Var(Variable::new(
            "Manufacturer device name",
            VisibleString,
            Const,
            Default::Text(name.into()),
        )),
    );
    od.insert(
        0x1005,
        Object::Var(var("COB-ID SYNC", Unsigned32, ReadWrite, 0x80)),
    );
    od.insert(
        0x1014,
        Object::Var(Variable::new(
            "COB-ID EMCY",
            Unsigned32,
            ReadWrite,
            Default::NodeId(0x80),
        )),
    );
    od.insert(
        obj::CONSUMER_HEARTBEAT,
        Object::Array {
            name: "Consumer heartbeat time".into(),
            subs: vec![
                (0, var("Highest sub-index supported", Unsigned8, Const, 1)),
                (
                    1,
                    var("Consumer heartbeat time 1", Unsigned32, ReadWrite, 0),
                ),
            ],
        },
    );
    od.insert(
        obj::HEARTBEAT,
        Object::Var(var("Producer heartbeat time", Unsigned16, ReadWrite, 0)),
    );
    od.insert(
        nmt::IDENTITY,
        Object::Record {
            name: "Identity object".into(),
            subs: vec![
                (0, var("Highest sub-index supported", Unsigned8, Const, 4)),
                (
                    1,
                    var("Vendor-ID", Unsigned32, ReadOnly, i64::from(VENDOR_ID)),
                ),
                (
                    2,
                    var(
                        "Product code",
                        Unsigned32,
                        ReadOnly,
                        i64::from(product_code),
                    ),
                ),
                (3, var("Revision number", Unsigned32, ReadOnly, 1)),
                (
                    4,
                    var("Serial number", Unsigned32, ReadOnly, i64::from(node)),
                ),
            ],
        },
    );
    for d in [Direction::Receive, Direction::Transmit] {
        let (kind, cob) = match d {
            Direction::Receive => ("RPDO", "COB-ID used by RPDO"),
            Direction::Transmit => ("TPDO", "COB-ID used by TPDO"),
        };
        for n in 0..PDOS {
            // The pre-defined connection set, every PDO invalid until configured.
            let cob_default = Default::NodeId(i64::from(d.default_cob_id(n, 0) | COB_INVALID));
            let mut subs = vec![
                (0, var("Highest sub-index supported", Unsigned8, Const, 2)),
                (1, Variable::new(cob, Unsigned32, ReadWrite, cob_default)),
                (
                    2,
                    var(
                        "Transmission type",
                        Unsigned8,
                        ReadWrite,
                        i64::from(pdo::ON_SYNC),
                    ),
                ),
            ];
            if d == Direction::Transmit {
                // Sub 3 (inhibit time) and 4 (reserved) are absent.
                subs[0] = (
                    0,
                    var(
                        "Highest sub-index supported",
                        Unsigned8,
                        Const,
                        i64::from(pdo::EVENT_TIMER_SUB),
                    ),
                );
                subs.push((
                    pdo::EVENT_TIMER_SUB,
                    var("Event timer", Unsigned16, ReadWrite, 0),
                ));
            }
            od.insert(
                d.communication(n),
                Object::Record {
                    name: format!("{kind}{} communication parameter", n + 1),
                    subs,
                },
            );
            let mut subs = vec![(
                0,
                var("Number of mapped objects", Unsigned8, ReadWrite, 0).limited(0, 8),
            )];
            for k in 1..=8u8 {
                subs.push((
                    k,
                    var(&format!("Mapped object {k}"), Unsigned32, ReadWrite, 0),
                ));
            }
            od.insert(
                d.mapping(n),
                Object::Record {
                    name: format!("{kind}{} mapping parameter", n + 1),
                    subs,
                },
            );
        }
    }
    od
}

/// The dictionary of a simulated CiA 401 I/O node with node id `node`: its
/// [`IO_INPUTS`] analogue inputs, 16 bits each (0x6401), besides the
/// communication objects.
pub fn io_dictionary(node: u8) -> ObjectDictionary {
    use Access::*;
    use DataType::*;
    let mut od = communication(node, IO_DEVICE_TYPE, IO_PRODUCT_CODE, "thera io-sim");
    let mut subs = vec![(
        0,
        var(
            "Number of analogue inputs",
            Unsigned8,
            Const,
            i64::from(IO_INPUTS),
        ),
    )];
    for k in 1..=IO_INPUTS {
        subs.push((
            k,
            var(&format!("Analogue input {k}"), Integer16, ReadOnly, 0).mappable(),
        ));
    }
    od.insert(
        obj::ANALOGUE_INPUTS,
        Object::Array {
            name: "Read analogue input 16-bit".into(),
            subs,
        },
    );
    od
}

/// The dictionary of a simulated drive with node id `node`.
pub fn dictionary(node: u8) -> ObjectDictionary {
    use Access::*;
    use DataType::*;
    let mut od = communication(node, DEVICE_TYPE, PRODUCT_CODE, "thera drive-sim");
    let mut aux = vec![(0, var("Highest sub-index supported", Unsigned8, Const, 8))];
    for k in 1..=8u8 {
        aux.push((
            k,
            var(&format!("Auxiliary input {k}"), Integer32, ReadOnly, 0).mappable(),
        ));
    }
    od.insert(
        obj::AUX_INPUTS,
        Object::Record {
            name: "Auxiliary inputs".into(),
            subs: aux,
        },
    );
    od.insert(
        obj::ERROR_CODE,
        Object::Var(var("Error code", Unsigned16, ReadOnly, 0).mappable()),
    );
    // Manufacturers' usual defaults, 0 for both: shut down or faulted,
    // the drive function off at once (the motor free).
    od.insert(
        obj::SHUTDOWN_OPTION,
        Object::Var(var("Shutdown option code", Integer16, ReadWrite, 0).limited(0, 1)),
    );
    od.insert(
        obj::FAULT_REACTION_OPTION,
        Object::Var(var("Fault reaction option code", Integer16, ReadWrite, 0).limited(0, 4)),
    );
    // The profile's default, 2: after a quick stop, Switch on disabled.
    od.insert(
        obj::QUICK_STOP_OPTION,
        Object::Var(
            var(
                "Quick stop option code",
                Integer16,
                ReadWrite,
                i64::from(cia402::QuickStopOption::RampThenRelease.code()),
            )
            .limited(0, 8),
        ),
    );
    // The profile's default: a lost connection is a fault.
    od.insert(
        obj::ABORT_CONNECTION,
        Object::Var(
            var(
                "Abort connection option code",
                Integer16,
                ReadWrite,
                i64::from(cia402::AbortOption::Fault.code()),
            )
            .limited(0, 3),
        ),
    );
    od.insert(
        obj::CONTROLWORD,
        Object::Var(var("Controlword", Unsigned16, ReadWrite, 0).mappable()),
    );
    od.insert(
        obj::STATUSWORD,
        Object::Var(var("Statusword", Unsigned16, ReadOnly, 0).mappable()),
    );
    od.insert(
        obj::MODES,
        Object::Var(
            var("Modes of operation", Integer8, ReadWrite, 0)
                .mappable()
                .limited(0, 10),
        ),
    );
    od.insert(
        obj::MODES_DISPLAY,
        Object::Var(var("Modes of operation display", Integer8, ReadOnly, 0).mappable()),
    );
    od.insert(
        obj::POSITION_ACTUAL,
        Object::Var(var("Position actual value", Integer32, ReadOnly, 0).mappable()),
    );
    od.insert(
        obj::VELOCITY_ACTUAL,
        Object::Var(var("Velocity actual value", Integer32, ReadOnly, 0).mappable()),
    );
    od.insert(
        obj::TARGET_TORQUE,
        Object::Var(var("Target torque", Integer16, ReadWrite, 0).mappable()),
    );
    od.insert(
        obj::RATED_TORQUE,
        Object::Var(var("Motor rated torque", Unsigned32, ReadWrite, 1000)),
    );
    od.insert(
        obj::TORQUE_ACTUAL,
        Object::Var(var("Torque actual value", Integer16, ReadOnly, 0).mappable()),
    );
    od.insert(
        obj::TARGET_POSITION,
        Object::Var(var("Target position", Integer32, ReadWrite, 0).mappable()),
    );
    od.insert(
        obj::TARGET_VELOCITY,
        Object::Var(var("Target velocity", Integer32, ReadWrite, 0).mappable()),
    );
    let modes = [
        cia402::Mode::CyclicPosition,
        cia402::Mode::CyclicVelocity,
        cia402::Mode::CyclicTorque,
    ]
    .iter()
    .fold(0, |m, k| m | k.supported_bit());
    od.insert(
        obj::SUPPORTED_MODES,
        Object::Var(var(
            "Supported drive modes",
            Unsigned32,
            ReadOnly,
            i64::from(modes),
        )),
    );
    od
}

/// What the EDS says of the simulated drive besides its objects.
pub fn device_info() -> DeviceInfo {
    DeviceInfo {
        file_name: "thera-drive-sim.eds".into(),
        description: "Thera's simulated CiA 402 servo drive (thera drive-sim)".into(),
        vendor_name: "Thera".into(),
        vendor_number: VENDOR_ID,
        product_name: "thera drive-sim".into(),
        product_number: PRODUCT_CODE,
        revision_number: 1,
        bitrates_kbit: vec![125, 250, 500, 1000],
    }
}

/// What the EDS says of the simulated I/O node besides its objects.
pub fn io_device_info() -> DeviceInfo {
    DeviceInfo {
        file_name: "thera-io-sim.eds".into(),
        description: "Thera's simulated CiA 401 analogue input module (thera drive-sim)".into(),
        vendor_name: "Thera".into(),
        vendor_number: VENDOR_ID,
        product_name: "thera io-sim".into(),
        product_number: IO_PRODUCT_CODE,
        revision_number: 1,
        bitrates_kbit: vec![125, 250, 500, 1000],
    }
}

/// Which profile a simulated node follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// A CiA 402 servo drive.
    Drive,
    /// A CiA 401 I/O module (analogue inputs; no power state machine).
    Io,
}

/// The heartbeat consumer (0x1016 sub 1): the entry as configured, and the
/// time since the watched node's last heartbeat — none until the first,
/// since monitoring starts with it (CiA 301) — and whether it was lost.
#[derive(Debug, Clone, Copy, Default)]
struct Consumer {
    entry: u32,
    since_us: Option<u64>,
    lost: bool,
}

impl Consumer {
    /// The node watched and the time, µs (none when the entry is off).
    fn watched(&self) -> Option<(u8, u64)> {
        let node = (self.entry >> 16) as u8;
        let ms = u64::from(self.entry & 0xFFFF);
        (node != 0 && ms != 0).then_some((node, 1000 * ms))
    }
}

/// An event-driven TPDO's bookkeeping: what it last sent, and the time
/// since, µs.
#[derive(Debug, Clone, Copy, Default)]
struct EventTpdo {
    last: Option<pdo::Payload>,
    since_us: u64,
}

/// A simulated node: a CiA 402 drive, or (built with [`DriveNode::io`]) a
/// CiA 401 I/O node, which has the same communication and no drive.
#[derive(Debug, Clone)]
pub struct DriveNode {
    od: ObjectDictionary,
    sdo: Server,
    nmt: NmtState,
    power: PowerState,
    profile: Profile,
    /// The last controlword obeyed (a fault reset acts on bit 7's rising edge).
    last_controlword: u16,
    /// Injected fault: Enable operation is not obeyed.
    refuse_enable: bool,
    /// The event-driven TPDOs, by number.
    events: [EventTpdo; PDOS as usize],
    /// The PDOs as the dictionary configures them, read again after every
    /// SDO transfer and reset (not on every frame).
    rx: [Option<Pdo>; PDOS as usize],
    tx: [Option<Pdo>; PDOS as usize],
    /// The heartbeat it consumes (the master's).
    consumer: Consumer,
    /// Time since its own heartbeat went out, µs.
    produced_us: u64,
}

/// A valid PDO as configured: its COB-ID, transmission type, event timer
/// (ms) and mapping.
#[derive(Debug, Clone, PartialEq)]
struct Pdo {
    cob: u32,
    transmission: u8,
    timer_ms: u64,
    entries: Vec<pdo::Entry>,
}

impl DriveNode {
    /// Drive node `node`, just powered: its boot-up message is the first
    /// frame [`DriveNode::boot`] returns.
    pub fn new(node: u8) -> DriveNode {
        DriveNode::with(node, Profile::Drive)
    }

    /// I/O node `node`, just powered.
    pub fn io(node: u8) -> DriveNode {
        DriveNode::with(node, Profile::Io)
    }

    fn with(node: u8, profile: Profile) -> DriveNode {
        let mut d = DriveNode {
            od: match profile {
                Profile::Drive => dictionary(node),
                Profile::Io => io_dictionary(node),
            },
            sdo: Server::new(node),
            nmt: NmtState::BootUp,
            power: PowerState::SwitchOnDisabled,
            profile,
            last_controlword: 0,
            refuse_enable: false,
            events: [EventTpdo::default(); PDOS as usize],
            rx: [None, None, None, None],
            tx: [None, None, None, None],
            consumer: Consumer::default(),
            produced_us: 0,
        };
        d.show_state();
        d.read_pdos();
        d
    }

    /// Its profile.
    pub fn profile(&self) -> Profile {
        self.profile
    }

    /// The node id.
    pub fn node(&self) -> u8 {
        self.od.node()
    }

    /// Its dictionary (the simulation reads targets and writes actual values
    /// here; PDOs are configured by SDO, after which the node reads their
    /// configuration again).
    pub fn dictionary(&mut self) -> &mut ObjectDictionary {
        &mut self.od
    }

    /// Its NMT state.
    pub fn nmt_state(&self) -> NmtState {
        self.nmt
    }

    /// Its power state.
    pub fn power_state(&self) -> PowerState {
        self.power
    }

    /// Boot (or reset communication): to pre-operational, with the boot-up
    /// message to send.
    pub fn boot(&mut self) -> Frame {
        self.nmt = NmtState::PreOperational;
        NmtState::BootUp.heartbeat(self.node())
    }

    /// The heartbeat frame to send now.
    pub fn heartbeat(&self) -> Frame {
        self.nmt.heartbeat(self.node())
    }

    /// Raise a fault with error code `code` (an injected fault, or a
    /// simulated device's): the drive goes to Fault and sends its EMCY.
    pub fn fault(&mut self, code: u16) -> Frame {
        self.power = PowerState::Fault;
        self.od
            .set_number(Address::new(obj::ERROR_CODE, 0), i64::from(code));
        self.od.set_number(Address::new(0x1001, 0), 0x01);
        self.show_state();
        nmt::Emergency {
            node: self.node(),
            code,
            register: 0x01,
            data: [0; 5],
        }
        .frame()
    }

    /// Injected fault: refuse (or again obey) Enable operation, as a drive
    /// whose power stage will not come up.
    pub fn refuse_enable(&mut self, refuse: bool) {
        self.refuse_enable = refuse;
    }

    /// Quick stop active lasts as 0x605A says: codes 5 to 8 stay in it,
    /// holding; the others end the quick stop (at once here: the simulated
    /// drive's ramps take no time) in Switch on disabled, the power stage
    /// off.
    fn end_quick_stop(&mut self) {
        if self.power != PowerState::QuickStopActive {
            return;
        }
        let code = self
            .od
            .get_number(Address::new(obj::QUICK_STOP_OPTION, 0))
            .unwrap_or(i64::from(cia402::QuickStopOption::RampThenRelease.code()));
        if !cia402::QuickStopOption::stays(code as i16) {
            self.power = PowerState::SwitchOnDisabled;
        }
    }

    fn show_state(&mut self) {
        if self.profile != Profile::Drive {
            return;
        }
        // Every transition is shown through here: a quick stop goes on as
        // 0x605A says before its state is published.
        self.end_quick_stop();
        let sw = self.power.statusword() | cia402::SW_REMOTE;
        self.od
            .set_number(Address::new(obj::STATUSWORD, 0), i64::from(sw));
    }

    /// Obey the controlword in the dictionary, if it changed.
    fn obey_controlword(&mut self) {
        let cw = self
            .od
            .get_number(Address::new(obj::CONTROLWORD, 0))
            .unwrap_or(0) as u16;
        if cw == self.last_controlword {
            return;
        }
        let rising_reset = cw & 0x80 != 0 && self.last_controlword & 0x80 == 0;
        self.last_controlword = cw;
        if let Some(cmd) = Cw::from_word(cw) {
            let refused = self.refuse_enable && cmd == Cw::EnableOperation;
            if !refused && (cmd != Cw::FaultReset || rising_reset) {
                self.power = cia402::transition(self.power, cmd);
                if cmd == Cw::FaultReset {
                    self.od.set_number(Address::new(obj::ERROR_CODE, 0), 0);
                    self.od.set_number(Address::new(0x1001, 0), 0);
                }
            }
        }
        self.show_state();
    }

    /// Follow the mode of operation written (the display shows it; a mode
    /// the drive does not support leaves the display where it was).
    fn follow_mode(&mut self) {
        let m = self.od.get_number(Address::new(obj::MODES, 0)).unwrap_or(0);
        let supported = self
            .od
            .get_number(Address::new(obj::SUPPORTED_MODES, 0))
            .unwrap_or(0) as u32;
        if cia402::Mode::from_code(m as i8)
            .is_some_and(|mode| supported & mode.supported_bit() != 0)
        {
            self.od.set_number(Address::new(obj::MODES_DISPLAY, 0), m);
        }
    }

    fn read_pdo(&self, d: Direction, n: u16) -> Option<Pdo> {
        let comm = d.communication(n);
        let cob = self.od.get_number(Address::new(comm, 1))? as u32;
        if cob & COB_INVALID != 0 {
            return None;
        }
        let transmission = self.od.get_number(Address::new(comm, 2))? as u8;
        let timer_ms = self
            .od
            .get_number(Address::new(comm, pdo::EVENT_TIMER_SUB))
            .unwrap_or(0) as u64;
        let count = self.od.get_number(Address::new(d.mapping(n), 0))?;
        let entries = (1..=count as u8)
            .filter_map(|k| self.od.get_number(Address::new(d.mapping(n), k)))
            .map(|raw| pdo::Entry::decode(raw as u32))
            .collect();
        Some(Pdo {
            cob: cob & 0x7FF,
            transmission,
            timer_ms,
            entries,
        })
    }

    /// Read every PDO's configuration, and the heartbeat consumer's, from
    /// the dictionary again (a consumer entry changed starts afresh).
    fn read_pdos(&mut self) {
        for n in 0..PDOS {
            self.rx[usize::from(n)] = self.read_pdo(Direction::Receive, n);
            self.tx[usize::from(n)] = self.read_pdo(Direction::Transmit, n);
        }
        let entry = self
            .od
            .get_number(Address::new(obj::CONSUMER_HEARTBEAT, 1))
            .unwrap_or(0) as u32;
        if entry != self.consumer.entry {
            self.consumer = Consumer {
                entry,
                ..Consumer::default()
            };
        }
    }

    /// The node whose heartbeat it watches (0x1016 sub 1), if any.
    pub fn watching(&self) -> Option<u8> {
        self.consumer.watched().map(|(n, _)| n)
    }

    /// The heartbeat it consumes was lost: the node whose it was, if so.
    pub fn heartbeat_lost(&self) -> Option<u8> {
        self.consumer
            .watched()
            .filter(|_| self.consumer.lost)
            .map(|(n, _)| n)
    }

    /// The heartbeat event (CiA 301): the watched node's heartbeat missed
    /// for longer than its consumer time. The error register's
    /// communication bit, an EMCY 0x8130 naming the node in its first
    /// manufacturer byte, and for a drive what 0x6007 says (CiA 402): a
    /// fault, Disable voltage, Quick stop, or nothing.
    fn heartbeat_event(&mut self, watched: u8, out: &mut Vec<Frame>) {
        self.consumer.lost = true;
        let register = 0x11;
        self.od.set_number(Address::new(0x1001, 0), register);
        out.push(
            nmt::Emergency {
                node: self.node(),
                code: 0x8130,
                register: register as u8,
                data: [watched, 0, 0, 0, 0],
            }
            .frame(),
        );
        if self.profile != Profile::Drive {
            return;
        }
        let option = self
            .od
            .get_number(Address::new(obj::ABORT_CONNECTION, 0))
            .and_then(|c| cia402::AbortOption::from_code(c as i16));
        match option {
            Some(cia402::AbortOption::Fault) => {
                self.power = PowerState::Fault;
                self.od.set_number(Address::new(obj::ERROR_CODE, 0), 0x8130);
            }
            Some(cia402::AbortOption::DisableVoltage) => {
                self.power = cia402::transition(self.power, Cw::DisableVoltage);
            }
            Some(cia402::AbortOption::QuickStop) => {
                self.power = cia402::transition(self.power, Cw::QuickStop);
            }
            Some(cia402::AbortOption::NoAction) | None => {}
        }
        self.show_state();
    }

    /// Take one frame from the bus; the frames the node answers with.
    pub fn on_frame(&mut self, frame: &Frame) -> Vec<Frame> {
        let mut out = Vec::new();
        if let (Some((watched, _)), Some((from, _))) =
            (self.consumer.watched(), NmtState::parse_heartbeat(frame))
        {
            if from == watched && self.nmt != NmtState::BootUp {
                // Monitoring starts, or goes on: a heartbeat that comes
                // back after a loss clears the communication error.
                if self.consumer.lost {
                    self.consumer.lost = false;
                    self.od.set_number(Address::new(0x1001, 0), 0);
                }
                self.consumer.since_us = Some(0);
                return out;
            }
        }
        if let Some((cmd, node)) = Nmt::parse(frame) {
            if node == 0 || node == self.node() {
                match cmd {
                    Nmt::Start => self.nmt = NmtState::Operational,
                    Nmt::Stop => self.nmt = NmtState::Stopped,
                    Nmt::EnterPreOperational => self.nmt = NmtState::PreOperational,
                    // The application too: a drive just powered.
                    Nmt::ResetNode => {
                        *self = DriveNode::with(self.node(), self.profile);
                        out.push(self.boot());
                    }
                    // The communication area only: the drive keeps its
                    // power state, its fault and its error code.
                    Nmt::ResetCommunication => {
                        self.od.reset_communication();
                        self.sdo = Server::new(self.node());
                        self.events = [EventTpdo::default(); PDOS as usize];
                        self.produced_us = 0;
                        self.read_pdos();
                        out.push(self.boot());
                    }
                }
            }
            // Going operational sends each event-driven TPDO once.
            self.changed(&mut out);
            return out;
        }
        // SDO in pre-operational and operational.
        if matches!(self.nmt, NmtState::PreOperational | NmtState::Operational) {
            if let Some(answer) = self.sdo.on_request(frame, &mut self.od) {
                out.push(answer);
                self.read_pdos();
                self.obey_controlword();
                self.follow_mode();
                self.changed(&mut out);
                return out;
            }
        }
        if self.nmt != NmtState::Operational {
            return out;
        }
        // RPDOs: written to the dictionary (applied at once).
        let hit = self
            .rx
            .iter()
            .position(|p| p.as_ref().is_some_and(|p| p.cob == frame.id()));
        if let (Some(n), false) = (hit, frame.is_remote()) {
            if let Some(p) = self.rx[n].take() {
                if let Some(values) = pdo::unpack(&p.entries, frame.data()) {
                    for (e, v) in p.entries.iter().zip(values) {
                        if e.is_dummy() {
                            // Another node's bytes.
                            continue;
                        }
                        let size = usize::from(e.bits / 8);
                        self.od.set_number(e.address, sign_extend(v, size));
                    }
                }
                self.rx[n] = Some(p);
                self.obey_controlword();
                self.follow_mode();
            }
        }
        // SYNC: every synchronous TPDO with the values now.
        if frame.id() == nmt::SYNC_ID && !frame.is_remote() {
            for p in self.tx.iter().flatten() {
                if (1..=240).contains(&p.transmission) {
                    if let Ok(f) = Frame::new(p.cob, payload(&self.od, &p.entries).as_slice()) {
                        out.push(f);
                    }
                }
            }
        }
        self.changed(&mut out);
        out
    }

    /// `elapsed_us` more µs: its own heartbeat when its producer time
    /// (0x1017) is up, the heartbeat consumer's time (its heartbeat event
    /// when the watched node has been silent too long), then the
    /// event-driven TPDOs due — those whose values changed since they were
    /// last sent, and those whose event timer ran out (a lost event is so
    /// sent again; none outside operational).
    pub fn elapse(&mut self, elapsed_us: u64) -> Vec<Frame> {
        for e in &mut self.events {
            e.since_us = e.since_us.saturating_add(elapsed_us);
        }
        let mut out = Vec::new();
        let producer_ms = self
            .od
            .get_number(Address::new(obj::HEARTBEAT, 0))
            .unwrap_or(0) as u64;
        if producer_ms > 0 && self.nmt != NmtState::BootUp {
            self.produced_us = self.produced_us.saturating_add(elapsed_us);
            if self.produced_us >= 1000 * producer_ms {
                out.push(self.heartbeat());
                self.produced_us = 0;
            }
        }
        if let (Some((watched, time_us)), Some(since)) =
            (self.consumer.watched(), self.consumer.since_us)
        {
            let since = since.saturating_add(elapsed_us);
            self.consumer.since_us = Some(since);
            if since > time_us && !self.consumer.lost {
                self.heartbeat_event(watched, &mut out);
            }
        }
        self.changed(&mut out);
        out
    }

    /// Append the event-driven TPDOs due now to `out`.
    fn changed(&mut self, out: &mut Vec<Frame>) {
        if self.nmt != NmtState::Operational {
            return;
        }
        for (p, e) in self.tx.iter().zip(self.events.iter_mut()) {
            let Some(p) = p else { continue };
            if p.transmission < 254 {
                continue;
            }
            let payload = payload(&self.od, &p.entries);
            let due =
                e.last != Some(payload) || (p.timer_ms > 0 && e.since_us >= 1000 * p.timer_ms);
            if due {
                if let Ok(f) = Frame::new(p.cob, payload.as_slice()) {
                    out.push(f);
                }
                e.last = Some(payload);
                e.since_us = 0;
            }
        }
    }
}

/// The values of `entries` in `od` now, as a PDO carries them.
fn payload(od: &ObjectDictionary, entries: &[pdo::Entry]) -> pdo::Payload {
    let mut values = [0u64; pdo::MAX_ENTRIES];
    for (v, e) in values.iter_mut().zip(entries) {
        *v = od.get_number(e.address).unwrap_or(0) as u64;
    }
    pdo::pack(entries, &values[..entries.len().min(pdo::MAX_ENTRIES)])
}

/// `v`'s low `size` bytes as a signed number where the top bit is set
/// (the dictionary stores each value at its own width, so the extension
/// is undone there for unsigned entries).
fn sign_extend(v: u64, size: usize) -> i64 {
    if size == 0 || size >= 8 {
        return v as i64;
    }
    let shift = 64 - 8 * size as u32;
    ((v << shift) as i64) >> shift
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdo::{Client, Step};

    /// Write by SDO through the node.
    fn sdo_write(node: &mut DriveNode, a: Address, v: &[u8]) {
        let mut c = Client::new(node.node());
        let mut f = c.download(a, v);
        loop {
            let answers = node.on_frame(&f);
            match c.on_response(&answers[0]) {
                Ok(Step::Send(next)) => f = next,
                Ok(Step::Done(_)) => return,
                Err((e, _)) => panic!("{e}"),
            }
        }
    }

    /// Configure PDO `n` of `node` by SDO, in the order CiA 301 prescribes.
    fn configure(
        node: &mut DriveNode,
        d: Direction,
        n: u16,
        cob: u32,
        t: pdo::Transmission,
        entries: &[pdo::Entry],
    ) {
        for (a, v) in pdo::configuration(d, n, cob, t, entries) {
            sdo_write(node, a, &v);
        }
    }

    #[test]
    fn the_drive_boots_is_configured_and_enabled_by_the_book() {
        let mut d = DriveNode::new(3);
        assert_eq!(d.boot(), NmtState::BootUp.heartbeat(3));
        assert_eq!(d.nmt_state(), NmtState::PreOperational);
        assert_eq!(
            d.dictionary().get_number(Address::new(0x1000, 0)),
            Some(0x0002_0192)
        );
        // TPDO1: statusword and position on every SYNC; RPDO1: controlword and target torque.
        let tx = [
            pdo::Entry::new(0x6041, 0, 16),
            pdo::Entry::new(0x6064, 0, 32),
        ];
        configure(
            &mut d,
            Direction::Transmit,
            0,
            0x183,
            pdo::Transmission::OnSync,
            &tx,
        );
        let rx = [
            pdo::Entry::new(0x6040, 0, 16),
            pdo::Entry::new(0x6071, 0, 16),
        ];
        configure(
            &mut d,
            Direction::Receive,
            0,
            0x203,
            pdo::Transmission::OnSync,
            &rx,
        );
        sdo_write(&mut d, Address::new(0x6060, 0), &[10]);
        assert_eq!(
            d.dictionary().get_number(Address::new(0x6061, 0)),
            Some(10),
            "the mode is shown once taken"
        );
        assert!(
            d.on_frame(&nmt::sync()).is_empty(),
            "no PDOs before operational"
        );
        d.on_frame(&Nmt::Start.frame(0));
        assert_eq!(d.nmt_state(), NmtState::Operational);
        d.dictionary().set_number(Address::new(0x6064, 0), -2);
        let tpdo = d.on_frame(&nmt::sync());
        assert_eq!(tpdo.len(), 1);
        assert_eq!(
            (tpdo[0].id(), tpdo[0].data()),
            (0x183, &[0x40, 0x02, 0xFE, 0xFF, 0xFF, 0xFF][..])
        );
        // Enable through RPDO1, one transition per controlword, read back each time.
        for (cw, state) in [
            (0x06u16, PowerState::ReadyToSwitchOn),
            (0x07, PowerState::SwitchedOn),
            (0x0F, PowerState::OperationEnabled),
        ] {
            let mut data = cw.to_le_bytes().to_vec();
            data.extend_from_slice(&(-300i16).to_le_bytes());
            d.on_frame(&Frame::new(0x203, &data).unwrap());
            assert_eq!(d.power_state(), state);
            let sw = d.on_frame(&nmt::sync())[0].data()[0] as u16;
            assert_eq!(PowerState::from_statusword(sw), Some(state));
        }
        assert_eq!(
            d.dictionary().get_number(Address::new(0x6071, 0)),
            Some(-300)
        );
        // A fault: EMCY, Fault shown; enable refused until a reset's rising edge.
        let emcy = d.fault(0x2310);
        assert_eq!(nmt::Emergency::parse(&emcy).map(|e| e.code), Some(0x2310));
        assert_eq!(d.power_state(), PowerState::Fault);
        d.on_frame(&Frame::new(0x203, &[0x0F, 0, 0, 0]).unwrap());
        assert_eq!(d.power_state(), PowerState::Fault);
        d.on_frame(&Frame::new(0x203, &[0x80, 0, 0, 0]).unwrap());
        assert_eq!(d.power_state(), PowerState::SwitchOnDisabled);
        assert_eq!(d.dictionary().get_number(Address::new(0x603F, 0)), Some(0));
    }

    /// A drive enabled by SDO, operational.
    fn enabled(node: u8) -> DriveNode {
        let mut d = DriveNode::new(node);
        d.boot();
        d.on_frame(&Nmt::Start.frame(node));
        for cw in [0x06u16, 0x07, 0x0F] {
            sdo_write(&mut d, Address::new(obj::CONTROLWORD, 0), &cw.to_le_bytes());
        }
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
        d
    }

    #[test]
    fn a_drive_that_watches_the_master_stops_on_its_own_when_its_heartbeat_is_lost() {
        let master = NmtState::Operational.heartbeat(127);
        // A quick stop ends as 0x605A says: the profile's default (2)
        // releases the axis, 6 holds it.
        let (release, hold) = (
            cia402::QuickStopOption::RampThenRelease,
            cia402::QuickStopOption::RampThenHold,
        );
        for (option, quick_stop, after) in [
            (
                cia402::AbortOption::DisableVoltage,
                hold,
                PowerState::SwitchOnDisabled,
            ),
            (
                cia402::AbortOption::QuickStop,
                hold,
                PowerState::QuickStopActive,
            ),
            (
                cia402::AbortOption::QuickStop,
                release,
                PowerState::SwitchOnDisabled,
            ),
            (cia402::AbortOption::Fault, hold, PowerState::Fault),
            (
                cia402::AbortOption::NoAction,
                hold,
                PowerState::OperationEnabled,
            ),
        ] {
            let mut d = enabled(5);
            sdo_write(
                &mut d,
                Address::new(obj::QUICK_STOP_OPTION, 0),
                &quick_stop.code().to_le_bytes(),
            );
            // Not watched: the master's silence changes nothing.
            assert!(d.elapse(1_000_000).is_empty());
            sdo_write(
                &mut d,
                Address::new(obj::CONSUMER_HEARTBEAT, 1),
                &(127u32 << 16 | 250).to_le_bytes(),
            );
            sdo_write(
                &mut d,
                Address::new(obj::ABORT_CONNECTION, 0),
                &option.code().to_le_bytes(),
            );
            // Monitoring starts with the first heartbeat, not before.
            assert!(d.elapse(1_000_000).is_empty(), "{option:?}");
            assert!(d.on_frame(&master).is_empty());
            // Heartbeats in time keep it going.
            for _ in 0..10 {
                assert!(d.elapse(100_000).is_empty(), "{option:?}");
                d.on_frame(&master);
            }
            assert_eq!(d.power_state(), PowerState::OperationEnabled);
            assert!(d.elapse(250_000).is_empty(), "250 ms is not yet too late");
            assert_eq!(d.heartbeat_lost(), None);
            let out = d.elapse(1_000);
            let e = nmt::Emergency::parse(&out[0]).expect("an EMCY first");
            assert_eq!((e.code, e.register, e.data[0]), (0x8130, 0x11, 127));
            assert_eq!(d.power_state(), after, "{option:?}");
            assert_eq!(d.heartbeat_lost(), Some(127));
            // Once: the event is not raised again while the silence lasts.
            assert!(d.elapse(1_000_000).is_empty(), "{option:?}");
            // The master back: the error clears, the drive stays where the
            // option left it (enabling again is the master's to do).
            d.on_frame(&master);
            assert_eq!(d.heartbeat_lost(), None);
            assert_eq!(d.power_state(), after, "{option:?}");
            assert_eq!(d.dictionary().get_number(Address::new(0x1001, 0)), Some(0));
        }
        // An option the simulated drive does not have is refused.
        let mut d = enabled(5);
        let mut c = Client::new(5);
        let f = c.download(
            Address::new(obj::ABORT_CONNECTION, 0),
            &(-1i16).to_le_bytes(),
        );
        let answer = d.on_frame(&f);
        assert!(c.on_response(&answer[0]).is_err(), "-1 accepted");
        // Reset communication turns the consumer off with the rest of the
        // communication objects.
        sdo_write(
            &mut d,
            Address::new(obj::CONSUMER_HEARTBEAT, 1),
            &(127u32 << 16 | 250).to_le_bytes(),
        );
        d.on_frame(&master);
        d.on_frame(&Nmt::ResetCommunication.frame(5));
        assert!(d
            .elapse(1_000_000)
            .iter()
            .all(|f| nmt::Emergency::parse(f).is_none()));
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
    }

    #[test]
    fn an_event_driven_tpdo_goes_on_change_and_again_when_its_timer_runs_out() {
        let mut d = DriveNode::new(4);
        d.boot();
        let sw = [pdo::Entry::new(0x6041, 0, 16)];
        let on_change = pdo::Transmission::OnChange { timer_ms: 10 };
        configure(&mut d, Direction::Transmit, 3, 0x484, on_change, &sw);
        assert!(d.elapse(1000).is_empty(), "nothing before operational");
        let start = d.on_frame(&Nmt::Start.frame(4));
        assert_eq!(start.len(), 1, "sent once on going operational");
        assert_eq!((start[0].id(), start[0].data()), (0x484, &[0x40, 0x02][..]));
        assert!(d.elapse(9_000).is_empty(), "unchanged, timer not run out");
        assert_eq!(d.elapse(1_000).len(), 1, "the event timer: 10 ms");
        assert!(d.on_frame(&nmt::sync()).is_empty(), "not on SYNC");
        d.fault(0x2310);
        let ev = d.elapse(0);
        assert_eq!(ev.len(), 1, "sent on change");
        let word = u16::from_le_bytes([ev[0].data()[0], ev[0].data()[1]]);
        assert_eq!(PowerState::from_statusword(word), Some(PowerState::Fault));
        assert!(d.elapse(0).is_empty());
    }

    #[test]
    fn an_io_node_sends_its_analogue_inputs_on_sync_and_has_no_drive() {
        let mut d = DriveNode::io(5);
        assert_eq!(d.profile(), Profile::Io);
        d.boot();
        assert_eq!(
            d.dictionary().get_number(Address::new(0x1000, 0)),
            Some(i64::from(IO_DEVICE_TYPE))
        );
        assert_eq!(d.dictionary().get_number(Address::new(0x6041, 0)), None);
        let tx = [
            pdo::Entry::new(0x6401, 1, 16),
            pdo::Entry::new(0x6401, 6, 16),
        ];
        configure(
            &mut d,
            Direction::Transmit,
            0,
            0x185,
            pdo::Transmission::OnSync,
            &tx,
        );
        d.on_frame(&Nmt::Start.frame(0));
        d.dictionary().set_number(Address::new(0x6401, 1), -2);
        d.dictionary().set_number(Address::new(0x6401, 6), 300);
        let tpdo = d.on_frame(&nmt::sync());
        assert_eq!(tpdo.len(), 1);
        assert_eq!(tpdo[0].data(), &[0xFE, 0xFF, 0x2C, 0x01][..]);
    }

    #[test]
    fn two_drives_take_their_own_halves_of_one_rpdo_by_dummy_mapping() {
        let target = pdo::Entry::new(0x607A, 0, 32);
        let skip = pdo::Entry::dummy(32).unwrap();
        let mut a = DriveNode::new(4);
        let mut b = DriveNode::new(5);
        for (d, map) in [(&mut a, [target, skip]), (&mut b, [skip, target])] {
            d.boot();
            configure(
                d,
                Direction::Receive,
                0,
                0x204,
                pdo::Transmission::OnSync,
                &map,
            );
            d.on_frame(&Nmt::Start.frame(0));
        }
        let mut data = 1000i32.to_le_bytes().to_vec();
        data.extend_from_slice(&(-7i32).to_le_bytes());
        let f = Frame::new(0x204, &data).unwrap();
        a.on_frame(&f);
        b.on_frame(&f);
        assert_eq!(
            a.dictionary().get_number(Address::new(0x607A, 0)),
            Some(1000)
        );
        assert_eq!(b.dictionary().get_number(Address::new(0x607A, 0)), Some(-7));
        // A dummy in a TPDO, or of a size its type has not, is refused.
        let mut c = DriveNode::new(6);
        c.boot();
        let bad = pdo::Entry::new(0x0007, 0, 16);
        for (dir, entry) in [(Direction::Transmit, skip), (Direction::Receive, bad)] {
            let writes = pdo::configuration(dir, 1, 0x300, pdo::Transmission::OnSync, &[entry]);
            let refused = writes.iter().any(|(at, v)| {
                let mut client = Client::new(6);
                let answers = c.on_frame(&client.download(*at, v));
                client.on_response(&answers[0]).is_err()
            });
            assert!(refused, "{dir:?} {entry:?}");
        }
    }
}
