//! SDO, the service data object of CiA 301 (§7.2.4): confirmed reads
//! (upload) and writes (download) of one object dictionary entry, from a
//! client (the master, on COB-ID 0x600 + node) to a server (the node,
//! answering on 0x580 + node). Four bytes or fewer travel expedited in one
//! frame each way; more travel segmented, seven bytes a segment, with a
//! toggle bit alternating from 0.
//!
//! [`Client`] and [`Server`] are I/O-free state machines: a request is a
//! frame to send, an answer is a frame fed back, and what comes of it is
//! returned. Timing (the SDO timeout) belongs to whoever drives them.

use thiserror::Error;

use crate::frame::Frame;

/// COB-ID base of server → client (response) frames.
pub const RESPONSE_BASE: u32 = 0x580;
/// COB-ID base of client → server (request) frames.
pub const REQUEST_BASE: u32 = 0x600;

/// An SDO abort code (CiA 301 Table 22), with its meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Error)]
#[error("SDO abort {:#010x}: {}", .0, abort_meaning(*.0))]
pub struct AbortCode(pub u32);

impl AbortCode {
    /// Toggle bit not alternated.
    pub const TOGGLE: AbortCode = AbortCode(0x0503_0000);
    /// SDO protocol timed out.
    pub const TIMEOUT: AbortCode = AbortCode(0x0504_0000);
    /// Client/server command specifier not valid or unknown.
    pub const COMMAND: AbortCode = AbortCode(0x0504_0001);
    /// Unsupported access to an object.
    pub const UNSUPPORTED: AbortCode = AbortCode(0x0601_0000);
    /// Attempt to read a write-only object.
    pub const WRITE_ONLY: AbortCode = AbortCode(0x0601_0001);
    /// Attempt to write a read-only object.
    pub const READ_ONLY: AbortCode = AbortCode(0x0601_0002);
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: AbortCode = AbortCode(0x0602_0000);
    /// Object cannot be mapped to the PDO.
    pub const NOT_MAPPABLE: AbortCode = AbortCode(0x0604_0041);
    /// The number and length of the objects to be mapped would exceed the PDO length.
    pub const PDO_TOO_LONG: AbortCode = AbortCode(0x0604_0042);
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH: AbortCode = AbortCode(0x0607_0010);
    /// Sub-index does not exist.
    pub const NO_SUB: AbortCode = AbortCode(0x0609_0011);
    /// Invalid value for parameter (download only).
    pub const INVALID: AbortCode = AbortCode(0x0609_0030);
    /// Value of parameter written too high.
    pub const TOO_HIGH: AbortCode = AbortCode(0x0609_0031);
    /// Value of parameter written too low.
    pub const TOO_LOW: AbortCode = AbortCode(0x0609_0032);
    /// General error.
    pub const GENERAL: AbortCode = AbortCode(0x0800_0000);
    /// Data cannot be transferred or stored to the application because of
    /// the present device state.
    pub const DEVICE_STATE: AbortCode = AbortCode(0x0800_0022);
}

/// The meaning of an abort code, as CiA 301 words it.
pub fn abort_meaning(code: u32) -> &'static str {
    match code {
        0x0503_0000 => "toggle bit not alternated",
        0x0504_0000 => "SDO protocol timed out",
        0x0504_0001 => "client/server command specifier not valid or unknown",
        0x0504_0002 => "invalid block size",
        0x0504_0003 => "invalid sequence number",
        0x0504_0004 => "CRC error",
        0x0504_0005 => "out of memory",
        0x0601_0000 => "unsupported access to an object",
        0x0601_0001 => "attempt to read a write-only object",
        0x0601_0002 => "attempt to write a read-only object",
        0x0602_0000 => "object does not exist in the object dictionary",
        0x0604_0041 => "object cannot be mapped to the PDO",
        0x0604_0042 => "the number and length of the objects to be mapped would exceed the PDO length",
        0x0604_0043 => "general parameter incompatibility",
        0x0604_0047 => "general internal incompatibility in the device",
        0x0606_0000 => "access failed due to a hardware error",
        0x0607_0010 => "data type does not match, length of service parameter does not match",
        0x0607_0012 => "data type does not match, length of service parameter too high",
        0x0607_0013 => "data type does not match, length of service parameter too low",
        0x0609_0011 => "sub-index does not exist",
        0x0609_0030 => "invalid value for parameter",
        0x0609_0031 => "value of parameter written too high",
        0x0609_0032 => "value of parameter written too low",
        0x0609_0036 => "maximum value is less than minimum value",
        0x060A_0023 => "resource not available: SDO connection",
        0x0800_0000 => "general error",
        0x0800_0020 => "data cannot be transferred or stored to the application",
        0x0800_0021 => "data cannot be transferred or stored to the application because of local control",
        0x0800_0022 => "data cannot be transferred or stored to the application because of the present device state",
        0x0800_0023 => "object dictionary dynamic generation fails or no object dictionary is present",
        0x0800_0024 => "no data available",
        _ => "an abort code CiA 301 does not define (manufacturer specific?)",
    }
}

/// One entry of an object dictionary: index and sub-index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Address {
    /// Index (0x1000 … 0x9FFF in the areas CiA 301 defines).
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
}

impl Address {
    /// Entry `sub` of object `index`.
    pub const fn new(index: u16, sub: u8) -> Address {
        Address { index, sub }
    }
}

impl std::fmt::Display for Address {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#06x}:{:02x}", self.index, self.sub)
    }
}

/// What a transfer came to.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SdoError {
    /// The server aborted the transfer.
    #[error("{address}: the node aborted: {code}")]
    Aborted {
        /// The entry.
        address: Address,
        /// Its abort code.
        code: AbortCode,
    },
    /// The answer was not an answer to this request (the client aborts it
    /// with the code given).
    #[error("{address}: {what} (aborted with {code})")]
    Protocol {
        /// The entry.
        address: Address,
        /// What was wrong with the answer.
        what: String,
        /// The abort code the client sent.
        code: AbortCode,
    },
}

fn mux(frame_data: &[u8]) -> Address {
    Address {
        index: u16::from_le_bytes([frame_data[1], frame_data[2]]),
        sub: frame_data[3],
    }
}

fn with_mux(cmd: u8, a: Address, payload: [u8; 4]) -> [u8; 8] {
    let i = a.index.to_le_bytes();
    [
        cmd, i[0], i[1], a.sub, payload[0], payload[1], payload[2], payload[3],
    ]
}

/// The abort frame for `address` with `code`, from client (`to_server`)
/// or server.
pub fn abort_frame(node: u8, to_server: bool, address: Address, code: AbortCode) -> Frame {
    let base = if to_server {
        REQUEST_BASE
    } else {
        RESPONSE_BASE
    };
    let data = with_mux(0x80, address, code.0.to_le_bytes());
    Frame::new(base + u32::from(node), &data).unwrap_or_else(|_| unreachable_frame())
}

/// A valid frame (never used: every caller's COB-ID and length are in range).
fn unreachable_frame() -> Frame {
    Frame::new(0, &[]).unwrap_or_else(|_| unreachable!("an empty frame with id 0 is valid"))
}

/// What the client does next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Step {
    /// Send this frame and feed the answer back.
    Send(Frame),
    /// The transfer is done: the value read (empty for a write).
    Done(Vec<u8>),
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Transfer {
    Idle,
    /// Waiting for the initiate upload response.
    UploadStart,
    /// Segmented upload: bytes so far, the toggle of the segment asked for,
    /// the size announced (if any).
    Uploading {
        data: Vec<u8>,
        toggle: bool,
        size: Option<usize>,
    },
    /// Waiting for the initiate download response; what remains to send.
    DownloadStart {
        rest: Option<Vec<u8>>,
    },
    /// Segmented download: what remains, the toggle of the segment sent,
    /// whether it was the last.
    Downloading {
        rest: Vec<u8>,
        toggle: bool,
        last: bool,
    },
}

/// The SDO client of one node: one transfer at a time.
#[derive(Debug, Clone)]
pub struct Client {
    node: u8,
    address: Address,
    transfer: Transfer,
}

impl Client {
    /// A client of node `node` (1 … 127).
    pub fn new(node: u8) -> Client {
        Client {
            node,
            address: Address::new(0, 0),
            transfer: Transfer::Idle,
        }
    }

    /// The node this client talks to.
    pub fn node(&self) -> u8 {
        self.node
    }

    /// The COB-ID of the server's answers.
    pub fn response_id(&self) -> u32 {
        RESPONSE_BASE + u32::from(self.node)
    }

    fn frame(&self, data: [u8; 8]) -> Frame {
        Frame::new(REQUEST_BASE + u32::from(self.node), &data)
            .unwrap_or_else(|_| unreachable_frame())
    }

    /// Start reading `address`: the request to send.
    pub fn upload(&mut self, address: Address) -> Frame {
        self.address = address;
        self.transfer = Transfer::UploadStart;
        self.frame(with_mux(0x40, address, [0; 4]))
    }

    /// Start writing `value` to `address`: the request to send.
    pub fn download(&mut self, address: Address, value: &[u8]) -> Frame {
        self.address = address;
        // One to four bytes travel expedited (the unused count has two bits:
        // an empty value goes segmented, as one empty last segment).
        if !value.is_empty() && value.len() <= 4 {
            let n = 4 - value.len() as u8;
            let mut payload = [0u8; 4];
            payload[..value.len()].copy_from_slice(value);
            self.transfer = Transfer::DownloadStart { rest: None };
            // ccs 1, n bytes unused, expedited, size indicated.
            self.frame(with_mux(0x23 | (n << 2), address, payload))
        } else {
            self.transfer = Transfer::DownloadStart {
                rest: Some(value.to_vec()),
            };
            self.frame(with_mux(0x21, address, (value.len() as u32).to_le_bytes()))
        }
    }

    /// The frame that aborts the transfer under way (a timeout, a shutdown).
    pub fn abort(&mut self, code: AbortCode) -> Frame {
        self.transfer = Transfer::Idle;
        abort_frame(self.node, true, self.address, code)
    }

    fn protocol(
        &mut self,
        what: String,
        code: AbortCode,
    ) -> Result<Step, (SdoError, Option<Frame>)> {
        let frame = self.abort(code);
        Err((
            SdoError::Protocol {
                address: self.address,
                what,
                code,
            },
            Some(frame),
        ))
    }

    /// Feed the server's answer. On an error, the frame to send the server
    /// (the client's abort), if one is due.
    pub fn on_response(&mut self, frame: &Frame) -> Result<Step, (SdoError, Option<Frame>)> {
        let d = frame.data();
        if frame.id() != self.response_id() || d.len() != 8 {
            return self.protocol(
                format!(
                    "a frame {:#x} with {} bytes is not an SDO answer of node {}",
                    frame.id(),
                    d.len(),
                    self.node
                ),
                AbortCode::COMMAND,
            );
        }
        let cmd = d[0];
        if cmd == 0x80 {
            self.transfer = Transfer::Idle;
            let code = AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]]));
            return Err((
                SdoError::Aborted {
                    address: mux(d),
                    code,
                },
                None,
            ));
        }
        let scs = cmd >> 5;
        match std::mem::replace(&mut self.transfer, Transfer::Idle) {
            Transfer::Idle => {
                self.protocol("an answer without a request".into(), AbortCode::COMMAND)
            }
            Transfer::UploadStart => {
                if scs != 2 || mux(d) != self.address {
                    return self.protocol(
                        format!("answer {cmd:#04x} for {} is not the upload's", mux(d)),
                        AbortCode::COMMAND,
                    );
                }
                let expedited = cmd & 0x02 != 0;
                let sized = cmd & 0x01 != 0;
                if expedited {
                    let n = if sized {
                        4 - ((cmd >> 2) & 0x03) as usize
                    } else {
                        4
                    };
                    return Ok(Step::Done(d[4..4 + n].to_vec()));
                }
                let size = sized.then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize);
                self.transfer = Transfer::Uploading {
                    data: Vec::with_capacity(size.unwrap_or(16).min(4096)),
                    toggle: false,
                    size,
                };
                Ok(Step::Send(self.frame([0x60, 0, 0, 0, 0, 0, 0, 0])))
            }
            Transfer::Uploading {
                mut data,
                toggle,
                size,
            } => {
                if scs != 0 {
                    return self.protocol(
                        format!("answer {cmd:#04x} is not an upload segment"),
                        AbortCode::COMMAND,
                    );
                }
                if (cmd & 0x10 != 0) != toggle {
                    return self.protocol(
                        "the segment's toggle bit did not alternate".into(),
                        AbortCode::TOGGLE,
                    );
                }
                let unused = ((cmd >> 1) & 0x07) as usize;
                data.extend_from_slice(&d[1..8 - unused]);
                if cmd & 0x01 != 0 {
                    if let Some(size) = size {
                        if data.len() != size {
                            return self.protocol(
                                format!("{} bytes read, {size} announced", data.len()),
                                AbortCode::LENGTH,
                            );
                        }
                    }
                    return Ok(Step::Done(data));
                }
                let next = !toggle;
                self.transfer = Transfer::Uploading {
                    data,
                    toggle: next,
                    size,
                };
                Ok(Step::Send(self.frame([
                    0x60 | (u8::from(next) << 4),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                ])))
            }
            Transfer::DownloadStart { rest } => {
                if scs != 3 || mux(d) != self.address {
                    return self.protocol(
                        format!("answer {cmd:#04x} for {} is not the download's", mux(d)),
                        AbortCode::COMMAND,
                    );
                }
                match rest {
                    None => Ok(Step::Done(Vec::new())),
                    Some(rest) => Ok(self.next_segment(rest, false)),
                }
            }
            Transfer::Downloading { rest, toggle, last } => {
                if scs != 1 {
                    return self.protocol(
                        format!("answer {cmd:#04x} is not a download segment's"),
                        AbortCode::COMMAND,
                    );
                }
                if (cmd & 0x10 != 0) != toggle {
                    return self.protocol(
                        "the answer's toggle bit did not alternate".into(),
                        AbortCode::TOGGLE,
                    );
                }
                if last {
                    Ok(Step::Done(Vec::new()))
                } else {
                    Ok(self.next_segment(rest, !toggle))
                }
            }
        }
    }

    /// The next download segment of `rest`, with toggle `toggle`.
    fn next_segment(&mut self, mut rest: Vec<u8>, toggle: bool) -> Step {
        let n = rest.len().min(7);
        let chunk: Vec<u8> = rest.drain(..n).collect();
        let last = rest.is_empty();
        let mut data = [0u8; 8];
        data[0] = (u8::from(toggle) << 4) | (((7 - n) as u8) << 1) | u8::from(last);
        data[1..1 + n].copy_from_slice(&chunk);
        self.transfer = Transfer::Downloading { rest, toggle, last };
        Step::Send(self.frame(data))
    }
}

/// What a server's object dictionary answers.
pub trait Dictionary {
    /// The value of `address`, as its bytes (little-endian for numbers).
    fn read(&mut self, address: Address) -> Result<Vec<u8>, AbortCode>;
    /// Write `value` to `address`.
    fn write(&mut self, address: Address, value: &[u8]) -> Result<(), AbortCode>;
}

/// The SDO server of one node: answers one client.
#[derive(Debug, Clone)]
pub struct Server {
    node: u8,
    state: ServerState,
}

#[derive(Debug, Clone)]
enum ServerState {
    Idle,
    Uploading {
        address: Address,
        data: Vec<u8>,
        at: usize,
        toggle: bool,
    },
    Downloading {
        address: Address,
        data: Vec<u8>,
        size: Option<usize>,
        toggle: bool,
    },
}

impl Server {
    /// The server of node `node`.
    pub fn new(node: u8) -> Server {
        Server {
            node,
            state: ServerState::Idle,
        }
    }

    fn answer(&self, data: [u8; 8]) -> Frame {
        Frame::new(RESPONSE_BASE + u32::from(self.node), &data)
            .unwrap_or_else(|_| unreachable_frame())
    }

    fn abort(&mut self, address: Address, code: AbortCode) -> Option<Frame> {
        self.state = ServerState::Idle;
        Some(abort_frame(self.node, false, address, code))
    }

    /// Answer a request addressed to this node (other frames are ignored:
    /// `None`); the dictionary is read or written as the request says.
    pub fn on_request(&mut self, frame: &Frame, od: &mut dyn Dictionary) -> Option<Frame> {
        if frame.id() != REQUEST_BASE + u32::from(self.node) || frame.is_remote() {
            return None;
        }
        let d = frame.data();
        if d.len() != 8 {
            return self.abort(Address::new(0, 0), AbortCode::COMMAND);
        }
        let cmd = d[0];
        let ccs = cmd >> 5;
        match (ccs, std::mem::replace(&mut self.state, ServerState::Idle)) {
            (4, _) => None, // the client aborted: nothing is answered
            (2, _) => {
                let address = mux(d);
                match od.read(address) {
                    Err(code) => self.abort(address, code),
                    Ok(value) if !value.is_empty() && value.len() <= 4 => {
                        let n = 4 - value.len() as u8;
                        let mut payload = [0u8; 4];
                        payload[..value.len()].copy_from_slice(&value);
                        Some(self.answer(with_mux(0x43 | (n << 2), address, payload)))
                    }
                    Ok(value) => {
                        let size = (value.len() as u32).to_le_bytes();
                        self.state = ServerState::Uploading {
                            address,
                            data: value,
                            at: 0,
                            toggle: false,
                        };
                        Some(self.answer(with_mux(0x41, address, size)))
                    }
                }
            }
            (
                3,
                ServerState::Uploading {
                    address,
                    data,
                    at,
                    toggle,
                },
            ) => {
                if (cmd & 0x10 != 0) != toggle {
                    return self.abort(address, AbortCode::TOGGLE);
                }
                let n = (data.len() - at).min(7);
                let last = at + n == data.len();
                let mut out = [0u8; 8];
                out[0] = (u8::from(toggle) << 4) | (((7 - n) as u8) << 1) | u8::from(last);
                out[1..1 + n].copy_from_slice(&data[at..at + n]);
                if !last {
                    self.state = ServerState::Uploading {
                        address,
                        data,
                        at: at + n,
                        toggle: !toggle,
                    };
                }
                Some(self.answer(out))
            }
            (1, _) => {
                let address = mux(d);
                let expedited = cmd & 0x02 != 0;
                let sized = cmd & 0x01 != 0;
                if expedited {
                    let n = if sized {
                        4 - ((cmd >> 2) & 0x03) as usize
                    } else {
                        4
                    };
                    match od.write(address, &d[4..4 + n]) {
                        Ok(()) => Some(self.answer(with_mux(0x60, address, [0; 4]))),
                        Err(code) => self.abort(address, code),
                    }
                } else {
                    let size = sized.then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize);
                    self.state = ServerState::Downloading {
                        address,
                        data: Vec::new(),
                        size,
                        toggle: false,
                    };
                    Some(self.answer(with_mux(0x60, address, [0; 4])))
                }
            }
            (
                0,
                ServerState::Downloading {
                    address,
                    mut data,
                    size,
                    toggle,
                },
            ) => {
                if (cmd & 0x10 != 0) != toggle {
                    return self.abort(address, AbortCode::TOGGLE);
                }
                let unused = ((cmd >> 1) & 0x07) as usize;
                data.extend_from_slice(&d[1..8 - unused]);
                let ack = self.answer([0x20 | (u8::from(toggle) << 4), 0, 0, 0, 0, 0, 0, 0]);
                if cmd & 0x01 == 0 {
                    self.state = ServerState::Downloading {
                        address,
                        data,
                        size,
                        toggle: !toggle,
                    };
                    return Some(ack);
                }
                if size.is_some_and(|s| s != data.len()) {
                    return self.abort(address, AbortCode::LENGTH);
                }
                match od.write(address, &data) {
                    Ok(()) => Some(ack),
                    Err(code) => self.abort(address, code),
                }
            }
            (_, _) => self.abort(mux(d), AbortCode::COMMAND),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    struct Od(BTreeMap<Address, (Vec<u8>, bool)>);

    impl Dictionary for Od {
        fn read(&mut self, a: Address) -> Result<Vec<u8>, AbortCode> {
            self.0
                .get(&a)
                .map(|(v, _)| v.clone())
                .ok_or(AbortCode::NO_OBJECT)
        }
        fn write(&mut self, a: Address, v: &[u8]) -> Result<(), AbortCode> {
            match self.0.get_mut(&a) {
                None => Err(AbortCode::NO_OBJECT),
                Some((_, false)) => Err(AbortCode::READ_ONLY),
                Some((old, true)) => {
                    *old = v.to_vec();
                    Ok(())
                }
            }
        }
    }

    fn od() -> Od {
        let mut m = BTreeMap::new();
        m.insert(
            Address::new(0x1000, 0),
            (0x0002_0192u32.to_le_bytes().to_vec(), false),
        );
        m.insert(
            Address::new(0x1008, 0),
            (b"thera drive-sim".to_vec(), false),
        );
        m.insert(Address::new(0x6040, 0), (vec![0, 0], true));
        m.insert(Address::new(0x1010, 1), (Vec::new(), true));
        Od(m)
    }

    /// Run a transfer between a client and a server to its end.
    fn run(client: &mut Client, first: Frame, od: &mut Od) -> Result<Vec<u8>, SdoError> {
        let mut server = Server::new(client.node());
        let mut out = first;
        for _ in 0..100 {
            let answer = server.on_request(&out, od).expect("an answer");
            match client.on_response(&answer) {
                Ok(Step::Send(f)) => out = f,
                Ok(Step::Done(v)) => return Ok(v),
                Err((e, _)) => return Err(e),
            }
        }
        panic!("no end");
    }

    #[test]
    fn an_expedited_upload_is_the_frames_of_the_standard() {
        let mut c = Client::new(1);
        let req = c.upload(Address::new(0x1000, 0));
        assert_eq!(req.id(), 0x601);
        assert_eq!(req.data(), &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]);
        let mut s = Server::new(1);
        let ans = s.on_request(&req, &mut od()).unwrap();
        assert_eq!(ans.id(), 0x581);
        assert_eq!(
            ans.data(),
            &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]
        );
        assert_eq!(
            c.on_response(&ans),
            Ok(Step::Done(vec![0x92, 0x01, 0x02, 0x00]))
        );
    }

    #[test]
    fn expedited_downloads_carry_their_size() {
        let mut c = Client::new(5);
        let req = c.download(Address::new(0x6040, 0), &0x000Fu16.to_le_bytes());
        assert_eq!(req.id(), 0x605);
        assert_eq!(req.data(), &[0x2B, 0x40, 0x60, 0x00, 0x0F, 0x00, 0, 0]);
        let req = c.download(Address::new(0x6060, 0), &[10]);
        assert_eq!(req.data()[0], 0x2F);
        let req = c.download(Address::new(0x1017, 0), &[0xE8, 0x03, 0, 0]);
        assert_eq!(req.data()[0], 0x23);
        let mut o = od();
        let req = c.download(Address::new(0x6040, 0), &0x000Fu16.to_le_bytes());
        assert_eq!(run(&mut c, req, &mut o), Ok(Vec::new()));
        assert_eq!(o.0[&Address::new(0x6040, 0)].0, vec![0x0F, 0x00]);
    }

    #[test]
    fn segmented_transfers_both_ways() {
        let mut o = od();
        let mut c = Client::new(3);
        let req = c.upload(Address::new(0x1008, 0));
        assert_eq!(run(&mut c, req, &mut o), Ok(b"thera drive-sim".to_vec()));
        // Lengths about the segment boundaries.
        for n in [0, 5, 7, 8, 14, 15, 100] {
            let value: Vec<u8> = (0..n as u8).collect();
            let req = c.download(Address::new(0x1010, 1), &value);
            assert_eq!(req.data()[0], 0x21);
            assert_eq!(run(&mut c, req, &mut o), Ok(Vec::new()), "{n} bytes");
            assert_eq!(o.0[&Address::new(0x1010, 1)].0, value);
            let req = c.upload(Address::new(0x1010, 1));
            assert_eq!(run(&mut c, req, &mut o), Ok(value), "{n} bytes back");
        }
    }

    #[test]
    fn aborts_are_decoded_and_answered() {
        let mut o = od();
        let mut c = Client::new(2);
        let req = c.upload(Address::new(0x2000, 0));
        let e = run(&mut c, req, &mut o).unwrap_err();
        assert_eq!(
            e.to_string(),
            "0x2000:00: the node aborted: SDO abort 0x06020000: object does not exist in the object dictionary"
        );
        let req = c.download(Address::new(0x1000, 0), &[1, 2, 3, 4]);
        assert!(matches!(
            run(&mut c, req, &mut o),
            Err(SdoError::Aborted {
                code: AbortCode::READ_ONLY,
                ..
            })
        ));
        // A segment with the wrong toggle bit: the client aborts.
        let mut c = Client::new(2);
        c.upload(Address::new(0x1008, 0));
        let start = Frame::new(0x582, &[0x41, 0x08, 0x10, 0, 15, 0, 0, 0]).unwrap();
        assert!(matches!(c.on_response(&start), Ok(Step::Send(_))));
        let bad = Frame::new(0x582, &[0x10, 1, 2, 3, 4, 5, 6, 7]).unwrap();
        let (e, abort) = c.on_response(&bad).unwrap_err();
        assert!(matches!(
            e,
            SdoError::Protocol {
                code: AbortCode::TOGGLE,
                ..
            }
        ));
        assert_eq!(
            abort.unwrap().data(),
            &[0x80, 0x08, 0x10, 0, 0, 0, 0x03, 0x05]
        );
        assert_eq!(
            abort_meaning(0x1234_5678),
            "an abort code CiA 301 does not define (manufacturer specific?)"
        );
    }
}
