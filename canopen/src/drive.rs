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

/// The objects of the simulated drive that carry its process data.
pub mod obj {
    /// Controlword.
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword.
    pub const STATUSWORD: u16 = 0x6041;
    /// Modes of operation.
    pub const MODES: u16 = 0x6060;
    /// Modes of operation display.
    pub const MODES_DISPLAY: u16 = 0x6061;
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
    /// Error code (the last fault's).
    pub const ERROR_CODE: u16 = 0x603F;
    /// Producer heartbeat time, ms.
    pub const HEARTBEAT: u16 = 0x1017;
    /// Auxiliary inputs (manufacturer specific): sub 1 … 8, raw INTEGER32
    /// values of the sensors wired to the drive (an analog input's ADC
    /// reading, an auxiliary encoder's count).
    pub const AUX_INPUTS: u16 = 0x2100;
}

fn var(name: &str, t: DataType, a: Access, d: i64) -> Variable {
    Variable::new(name, t, a, Default::Number(d))
}

/// The dictionary of a simulated drive with node id `node`.
pub fn dictionary(node: u8) -> ObjectDictionary {
    use Access::*;
    use DataType::*;
    let mut od = ObjectDictionary::new(node);
    od.insert(
        0x1000,
        Object::Var(var(
            "Device type",
            Unsigned32,
            ReadOnly,
            i64::from(DEVICE_TYPE),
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
            Default::Text("thera drive-sim".into()),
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
        obj::HEARTBEAT,
        Object::Var(var("Producer heartbeat time", Unsigned16, ReadWrite, 0)),
    );
    od.insert(
        0x1018,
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
                        i64::from(PRODUCT_CODE),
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
            od.insert(
                d.communication(n),
                Object::Record {
                    name: format!("{kind}{} communication parameter", n + 1),
                    subs: vec![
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
                    ],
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

/// A simulated drive node.
#[derive(Debug, Clone)]
pub struct DriveNode {
    od: ObjectDictionary,
    sdo: Server,
    nmt: NmtState,
    power: PowerState,
    /// The last controlword obeyed (a fault reset acts on bit 7's rising edge).
    last_controlword: u16,
    /// Injected fault: Enable operation is not obeyed.
    refuse_enable: bool,
}

impl DriveNode {
    /// Node `node`, just powered: its boot-up message is the first frame
    /// [`DriveNode::boot`] returns.
    pub fn new(node: u8) -> DriveNode {
        let mut d = DriveNode {
            od: dictionary(node),
            sdo: Server::new(node),
            nmt: NmtState::BootUp,
            power: PowerState::SwitchOnDisabled,
            last_controlword: 0,
            refuse_enable: false,
        };
        d.show_state();
        d
    }

    /// The node id.
    pub fn node(&self) -> u8 {
        self.od.node()
    }

    /// Its dictionary (the simulation reads targets and writes actual values here).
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

    fn show_state(&mut self) {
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

    fn pdo_entries(&self, d: Direction, n: u16) -> Option<(u32, u8, Vec<pdo::Entry>)> {
        let cob = self.od.get_number(Address {
            index: d.communication(n),
            sub: 1,
        })? as u32;
        if cob & COB_INVALID != 0 {
            return None;
        }
        let tt = self.od.get_number(Address {
            index: d.communication(n),
            sub: 2,
        })? as u8;
        let count = self.od.get_number(Address {
            index: d.mapping(n),
            sub: 0,
        })?;
        let entries = (1..=count as u8)
            .filter_map(|k| {
                self.od.get_number(Address {
                    index: d.mapping(n),
                    sub: k,
                })
            })
            .map(|raw| pdo::Entry::decode(raw as u32))
            .collect();
        Some((cob & 0x7FF, tt, entries))
    }

    /// Take one frame from the bus; the frames the node answers with.
    pub fn on_frame(&mut self, frame: &Frame) -> Vec<Frame> {
        let mut out = Vec::new();
        if let Some((cmd, node)) = Nmt::parse(frame) {
            if node == 0 || node == self.node() {
                match cmd {
                    Nmt::Start => self.nmt = NmtState::Operational,
                    Nmt::Stop => self.nmt = NmtState::Stopped,
                    Nmt::EnterPreOperational => self.nmt = NmtState::PreOperational,
                    // The application too: a drive just powered.
                    Nmt::ResetNode => {
                        *self = DriveNode::new(self.node());
                        out.push(self.boot());
                    }
                    // The communication area only: the drive keeps its
                    // power state, its fault and its error code.
                    Nmt::ResetCommunication => {
                        self.od.reset_communication();
                        self.sdo = Server::new(self.node());
                        out.push(self.boot());
                    }
                }
            }
            return out;
        }
        // SDO in pre-operational and operational.
        if matches!(self.nmt, NmtState::PreOperational | NmtState::Operational) {
            if let Some(answer) = self.sdo.on_request(frame, &mut self.od) {
                out.push(answer);
                self.obey_controlword();
                self.follow_mode();
                return out;
            }
        }
        if self.nmt != NmtState::Operational {
            return out;
        }
        // RPDOs: written to the dictionary (applied at once).
        for n in 0..PDOS {
            if let Some((cob, _, entries)) = self.pdo_entries(Direction::Receive, n) {
                if frame.id() == cob && !frame.is_remote() {
                    if let Some(values) = pdo::unpack(&entries, frame.data()) {
                        for (e, v) in entries.iter().zip(values) {
                            let size = usize::from(e.bits / 8);
                            let signed = sign_extend(v, size);
                            self.od.set_number(e.address, signed);
                        }
                        self.obey_controlword();
                        self.follow_mode();
                    }
                }
            }
        }
        // SYNC: every synchronous TPDO with the values now.
        if frame.id() == nmt::SYNC_ID && !frame.is_remote() {
            for n in 0..PDOS {
                if let Some((cob, tt, entries)) = self.pdo_entries(Direction::Transmit, n) {
                    if (1..=240).contains(&tt) {
                        let values: Vec<u64> = entries
                            .iter()
                            .map(|e| self.od.get_number(e.address).unwrap_or(0) as u64)
                            .collect();
                        if let Ok(f) = Frame::new(cob, pdo::pack(&entries, &values).as_slice()) {
                            out.push(f);
                        }
                    }
                }
            }
        }
        out
    }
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
        for (a, v) in pdo::configuration(Direction::Transmit, 0, 0x183, pdo::ON_SYNC, &tx) {
            sdo_write(&mut d, a, &v);
        }
        let rx = [
            pdo::Entry::new(0x6040, 0, 16),
            pdo::Entry::new(0x6071, 0, 16),
        ];
        for (a, v) in pdo::configuration(Direction::Receive, 0, 0x203, pdo::ON_SYNC, &rx) {
            sdo_write(&mut d, a, &v);
        }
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
}
