//! Network management (CiA 301 §7.2.8): the master's NMT commands on COB-ID
//! 0x000, each node's heartbeat on 0x700 + node (its boot-up message is a
//! heartbeat with state 0), SYNC on 0x080 and emergencies (EMCY) on 0x080 +
//! node.

use crate::frame::Frame;

/// COB-ID of NMT commands.
pub const NMT_ID: u32 = 0x000;
/// COB-ID of SYNC.
pub const SYNC_ID: u32 = 0x080;
/// COB-ID base of EMCY messages.
pub const EMCY_BASE: u32 = 0x080;
/// COB-ID base of heartbeats.
pub const HEARTBEAT_BASE: u32 = 0x700;
/// Object index of the consumer heartbeat time (CiA 301): sub n is
/// `node << 16 | ms`, the node watched and the time its heartbeat may be
/// missing (0 in either: entry off).
pub const CONSUMER_HEARTBEAT: u16 = 0x1016;

/// Object index of the device type (CiA 301): the low 16 bits the device
/// profile (402 a drive, 401 an I/O module), the high 16 its options.
pub const DEVICE_TYPE: u16 = 0x1000;

/// Object index of the identity object (CiA 301): sub 1 the vendor-ID, 2
/// the product code, 3 the revision number, 4 the serial number.
pub const IDENTITY: u16 = 0x1018;

/// An NMT command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// 0x01: to operational.
    Start,
    /// 0x02: to stopped.
    Stop,
    /// 0x80: to pre-operational.
    EnterPreOperational,
    /// 0x81: reset the application.
    ResetNode,
    /// 0x82: reset communication.
    ResetCommunication,
}

impl Command {
    /// The command specifier.
    pub fn specifier(self) -> u8 {
        match self {
            Command::Start => 0x01,
            Command::Stop => 0x02,
            Command::EnterPreOperational => 0x80,
            Command::ResetNode => 0x81,
            Command::ResetCommunication => 0x82,
        }
    }

    /// The command of a specifier.
    pub fn from_specifier(cs: u8) -> Option<Command> {
        Some(match cs {
            0x01 => Command::Start,
            0x02 => Command::Stop,
            0x80 => Command::EnterPreOperational,
            0x81 => Command::ResetNode,
            0x82 => Command::ResetCommunication,
            _ => return None,
        })
    }

    /// The frame sending this command to `node` (0: every node).
    pub fn frame(self, node: u8) -> Frame {
        Frame::new(NMT_ID, &[self.specifier(), node])
            .unwrap_or_else(|_| unreachable!("the NMT frame is valid"))
    }

    /// The command in `frame` and the node it addresses, if it is one.
    pub fn parse(frame: &Frame) -> Option<(Command, u8)> {
        let d = frame.data();
        if frame.id() != NMT_ID || frame.is_extended() || d.len() != 2 {
            return None;
        }
        Some((Command::from_specifier(d[0])?, d[1]))
    }
}

/// A node's NMT state as its heartbeat reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// 0x00: the boot-up message.
    BootUp,
    /// 0x04.
    Stopped,
    /// 0x05.
    Operational,
    /// 0x7F.
    PreOperational,
}

impl State {
    /// The heartbeat's state byte.
    pub fn byte(self) -> u8 {
        match self {
            State::BootUp => 0x00,
            State::Stopped => 0x04,
            State::Operational => 0x05,
            State::PreOperational => 0x7F,
        }
    }

    /// The state of a heartbeat byte (the toggle bit 7 of node guarding masked).
    pub fn from_byte(b: u8) -> Option<State> {
        Some(match b & 0x7F {
            0x00 => State::BootUp,
            0x04 => State::Stopped,
            0x05 => State::Operational,
            0x7F => State::PreOperational,
            _ => return None,
        })
    }

    /// The heartbeat frame of `node` in this state.
    pub fn heartbeat(self, node: u8) -> Frame {
        Frame::new(HEARTBEAT_BASE + u32::from(node), &[self.byte()])
            .unwrap_or_else(|_| unreachable!("the heartbeat frame is valid"))
    }

    /// The node and state of a heartbeat frame, if it is one.
    pub fn parse_heartbeat(frame: &Frame) -> Option<(u8, State)> {
        let id = frame.id();
        let d = frame.data();
        if frame.is_extended()
            || frame.is_remote()
            || !(0x701..=0x77F).contains(&id)
            || d.len() != 1
        {
            return None;
        }
        Some(((id - HEARTBEAT_BASE) as u8, State::from_byte(d[0])?))
    }
}

/// The SYNC frame (no counter).
pub fn sync() -> Frame {
    Frame::new(SYNC_ID, &[]).unwrap_or_else(|_| unreachable!("the SYNC frame is valid"))
}

/// An emergency message (CiA 301 §7.2.7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Emergency {
    /// The node that sent it.
    pub node: u8,
    /// Emergency error code (0x0000: error reset, or no error).
    pub code: u16,
    /// The error register (0x1001).
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub data: [u8; 5],
}

impl Emergency {
    /// The EMCY frame.
    pub fn frame(&self) -> Frame {
        let c = self.code.to_le_bytes();
        let d = self.data;
        Frame::new(
            EMCY_BASE + u32::from(self.node),
            &[c[0], c[1], self.register, d[0], d[1], d[2], d[3], d[4]],
        )
        .unwrap_or_else(|_| unreachable!("the EMCY frame is valid"))
    }

    /// The emergency in `frame`, if it is one (0x081 … 0x0FF, 8 bytes).
    pub fn parse(frame: &Frame) -> Option<Emergency> {
        let id = frame.id();
        let d = frame.data();
        if frame.is_extended() || !(0x081..=0x0FF).contains(&id) || d.len() != 8 {
            return None;
        }
        Some(Emergency {
            node: (id - EMCY_BASE) as u8,
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            data: [d[3], d[4], d[5], d[6], d[7]],
        })
    }

    /// The error code in words (CiA 301 Table 21 classes, and the codes of
    /// CiA 402 drives met most).
    pub fn meaning(&self) -> String {
        match known_code(self.code) {
            Some(s) => format!("{:#06x} {s}", self.code),
            None => format!("{:#06x} ({})", self.code, code_class(self.code)),
        }
    }
}

/// The words for an emergency error code CiA 301 or CiA 402 drives use
/// most, if it is one of them.
pub fn known_code(code: u16) -> Option<&'static str> {
    match code {
        0x0000 => Some("error reset or no error"),
        0x2310 => Some("continuous over-current"),
        0x3210 => Some("DC-link over-voltage"),
        0x3220 => Some("DC-link under-voltage"),
        0x4310 => Some("drive over-temperature"),
        0x5530 => Some("data storage (EEPROM) fault"),
        0x7305 => Some("incremental encoder fault"),
        0x8110 => Some("CAN overrun (objects lost)"),
        0x8120 => Some("CAN in error passive mode"),
        0x8130 => Some("life guard or heartbeat error"),
        0x8140 => Some("recovered from bus off"),
        0x8611 => Some("following error"),
        _ => None,
    }
}

/// An emergency error code in words, for a plant fault (static: told
/// from the control thread): its own words where it is a code drives use
/// most ([`known_code`]), else its class — a manufacturer-specific code
/// (0xFF00 to 0xFFFF) said to be one.
pub fn emergency_words(code: u16) -> &'static str {
    if let Some(w) = known_code(code) {
        return w;
    }
    match code >> 12 {
        0x0 => "an emergency of the error reset class (0x0xxx)",
        0x1 => "a generic error (emergency 0x1xxx)",
        0x2 => "a current error (emergency 0x2xxx)",
        0x3 => "a voltage error (emergency 0x3xxx)",
        0x4 => "a temperature error (emergency 0x4xxx)",
        0x5 => "a device hardware error (emergency 0x5xxx)",
        0x6 => "a device software error (emergency 0x6xxx)",
        0x7 => "an additional modules error (emergency 0x7xxx)",
        0x8 => "a monitoring error (emergency 0x8xxx)",
        0x9 => "an external error (emergency 0x9xxx)",
        0xF if code >= 0xFF00 => {
            "a manufacturer-specific emergency (0xFFxx: see the drive's manual)"
        }
        _ => "an additional functions error (emergency 0xFxxx)",
    }
}

/// The class of an emergency error code (CiA 301 Table 21).
pub fn code_class(code: u16) -> &'static str {
    match code >> 12 {
        0x0 => "error reset or no error",
        0x1 => "generic error",
        0x2 => "current",
        0x3 => "voltage",
        0x4 => "temperature",
        0x5 => "device hardware",
        0x6 => "device software",
        0x7 => "additional modules",
        0x8 => "monitoring",
        0x9 => "external error",
        0xF if code >= 0xFF00 => "device specific",
        _ => "additional functions",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An emergency is told by its own words where it is a known code,
    /// else by its CiA 301 class; a manufacturer-specific one as such.
    #[test]
    fn an_emergency_code_is_told_by_its_words_or_its_class() {
        assert_eq!(emergency_words(0x2310), "continuous over-current");
        assert_eq!(
            emergency_words(0x2399),
            "a current error (emergency 0x2xxx)"
        );
        assert_eq!(
            emergency_words(0x5080),
            "a device hardware error (emergency 0x5xxx)"
        );
        assert!(emergency_words(0xFF42).starts_with("a manufacturer-specific emergency"));
        assert_eq!(
            emergency_words(0xF010),
            "an additional functions error (emergency 0xFxxx)"
        );
        for code in (0..=0xFFFFu16).step_by(0x0111) {
            assert!(!emergency_words(code).is_empty(), "{code:#06x}");
        }
    }

    #[test]
    fn nmt_heartbeat_and_emcy_frames() {
        let f = Command::ResetCommunication.frame(0);
        assert_eq!((f.id(), f.data()), (0x000, &[0x82, 0x00][..]));
        assert_eq!(
            Command::parse(&Command::Start.frame(5)),
            Some((Command::Start, 5))
        );
        let hb = State::PreOperational.heartbeat(3);
        assert_eq!((hb.id(), hb.data()), (0x703, &[0x7F][..]));
        assert_eq!(
            State::parse_heartbeat(&hb),
            Some((3, State::PreOperational))
        );
        assert_eq!(
            State::parse_heartbeat(&State::BootUp.heartbeat(127)),
            Some((127, State::BootUp))
        );
        assert_eq!(
            State::from_byte(0x85),
            Some(State::Operational),
            "the toggle bit is masked"
        );
        assert_eq!(State::from_byte(0x03), None);
        let e = Emergency {
            node: 4,
            code: 0x8130,
            register: 0x11,
            data: [0; 5],
        };
        let f = e.frame();
        assert_eq!(
            (f.id(), f.data()),
            (0x084, &[0x30, 0x81, 0x11, 0, 0, 0, 0, 0][..])
        );
        assert_eq!(Emergency::parse(&f), Some(e));
        assert_eq!(e.meaning(), "0x8130 life guard or heartbeat error");
        let e = Emergency { code: 0xFF01, ..e };
        assert_eq!(e.meaning(), "0xff01 (device specific)");
        assert_eq!(sync().id(), 0x080);
        assert_eq!(Emergency::parse(&sync()), None, "SYNC is not an EMCY");
    }
}
