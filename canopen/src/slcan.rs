//! slcan, the Lawicel ASCII protocol of USB–CAN serial adapters (CANable,
//! USBtin, Lawicel CANUSB): every message a line of ASCII ending in `\r`,
//! except the error reply, a lone BEL (`\x07`).
//!
//! | line | meaning |
//! |------|---------|
//! | `tIIILDD…` | a standard data frame: 3 hex digits of id, 1 of length, 2 per byte |
//! | `TIIIIIIIILDD…` | an extended data frame (8 hex digits of id) |
//! | `rIIIL` / `RIIIIIIIIL` | a standard / extended remote frame |
//! | `S0` … `S8` | set the CAN bit rate (10 k … 1 M bit/s; see [`BITRATES`]) |
//! | `O`, `L`, `C` | open the channel, open it listen-only, close it |
//! | `V`, `N`, `F` | ask the version, the serial number, the status flags |
//! | `Z0` / `Z1` | time stamps off / on (4 hex digits of ms after each received frame) |
//! | `\r` / BEL | the adapter's OK / error reply |
//! | `z` / `Z` | some adapters' reply to a transmitted standard / extended frame |
//!
//! The same line means different things in the two directions (`Z1` from a
//! host switches time stamps on; `Z` from an adapter acknowledges a frame),
//! so there is one reader for each: [`HostLine`] for what a host sends an
//! adapter, [`AdapterLine`] for what an adapter sends a host. [`LineReader`]
//! cuts a byte stream into lines.

use thiserror::Error;

use crate::frame::Frame;

/// The bit rates of `S0` … `S8`, bit/s, as Lawicel defines them. `S7` is
/// 800 kbit/s there but 750 kbit/s on CANable-family adapters (and in
/// python-can), so Thera never asks for it; `S9` (83.3 kbit/s) is an
/// extension of some adapters.
pub const BITRATES: [u32; 9] = [
    10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
];

/// The `S` command for a bit rate, if slcan has an unambiguous one (not
/// `S7`, which adapters read differently).
pub fn bitrate_command(bitrate: u32) -> Option<String> {
    BITRATES
        .iter()
        .position(|b| *b == bitrate)
        .filter(|i| *i != 7)
        .map(|i| format!("S{i}\r"))
}

/// A line that is not slcan.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("slcan line `{line}`: {what}")]
pub struct LineError {
    /// The line, without its terminator (control characters escaped).
    pub line: String,
    /// What is wrong, and what is accepted.
    pub what: String,
}

fn bad<T>(line: &str, what: impl Into<String>) -> Result<T, LineError> {
    Err(LineError {
        line: line.escape_default().to_string(),
        what: what.into(),
    })
}

/// What a host sends an adapter.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HostLine {
    /// Transmit this frame.
    Frame(Frame),
    /// `S0` … `S9`: set the bit rate; the digit (see [`BITRATES`]).
    Bitrate(u8),
    /// A bare `\r`: some hosts send one (python-can does, for the data bit
    /// rate a classic adapter does not have); acknowledged.
    Empty,
    /// `O`: open the channel.
    Open,
    /// `L`: open the channel listen-only.
    ListenOnly,
    /// `C`: close the channel.
    Close,
    /// `V` (or `v`): the version, please.
    Version,
    /// `N`: the serial number, please.
    Serial,
    /// `F`: the status flags, please.
    Status,
    /// `Z0` / `Z1`: time stamps off / on.
    Timestamps(bool),
    /// Another set-up command (`s…` bit timing registers, `M`/`m`
    /// acceptance filters, `W`, `X`, `Q`…): acknowledged, otherwise
    /// without effect here. The letter and its arguments.
    Other(String),
}

/// What an adapter sends a host.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AdapterLine {
    /// A frame received from the bus, with the adapter's time stamp in ms
    /// (0 … 59 999) when time stamps are on.
    Frame {
        /// The frame.
        frame: Frame,
        /// Milliseconds, wrapping each minute.
        timestamp_ms: Option<u16>,
    },
    /// `\r`: the last command was done.
    Ok,
    /// BEL: the last command was refused.
    Error,
    /// `z` / `Z`: a standard / extended frame was transmitted.
    Transmitted {
        /// The frame had an extended identifier.
        extended: bool,
    },
    /// `Vhhss` (or `vhhss`): hardware and software version.
    Version(String),
    /// `Nxxxx`: serial number.
    Serial(String),
    /// `Fxx`: status flags.
    Status(u8),
}

/// The line for sending `frame`, with its `\r`.
pub fn encode_frame(frame: &Frame) -> String {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(27);
    let letter = match (frame.is_extended(), frame.is_remote()) {
        (false, false) => 't',
        (true, false) => 'T',
        (false, true) => 'r',
        (true, true) => 'R',
    };
    s.push(letter);
    if frame.is_extended() {
        let _ = write!(s, "{:08X}", frame.id());
    } else {
        let _ = write!(s, "{:03X}", frame.id());
    }
    let _ = write!(s, "{}", frame.len());
    for b in frame.data() {
        let _ = write!(s, "{b:02X}");
    }
    s.push('\r');
    s
}

/// The line of a received frame as an adapter sends it, with its time
/// stamp when given, and its `\r`.
pub fn encode_received(frame: &Frame, timestamp_ms: Option<u16>) -> String {
    let mut s = encode_frame(frame);
    if let Some(ms) = timestamp_ms {
        s.pop();
        s.push_str(&format!("{:04X}\r", ms % 60_000));
    }
    s
}

fn hex(line: &str, text: &str, what: &str) -> Result<u32, LineError> {
    if text.is_empty() || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return bad(line, format!("{what} `{text}` is not hexadecimal"));
    }
    u32::from_str_radix(text, 16).or_else(|_| bad(line, format!("{what} `{text}` is too long")))
}

/// A frame line (`t`, `T`, `r`, `R`); `rest` is what follows the data: a
/// time stamp of four hex digits may, nothing else.
fn parse_frame(line: &str) -> Result<(Frame, &str), LineError> {
    let letter = line.as_bytes()[0];
    let extended = letter == b'T' || letter == b'R';
    let remote = letter == b'r' || letter == b'R';
    let id_len = if extended { 8 } else { 3 };
    if line.len() < 1 + id_len + 1 {
        return bad(
            line,
            format!(
                "a frame line is `{}` then {id_len} hex digits of identifier and one of length",
                letter as char
            ),
        );
    }
    let id = hex(line, &line[1..1 + id_len], "identifier")?;
    let len = hex(line, &line[1 + id_len..2 + id_len], "length")? as usize;
    if len > 8 {
        return bad(
            line,
            format!("length {len}: a classic CAN frame carries 0 to 8 bytes"),
        );
    }
    let body = &line[2 + id_len..];
    let made = |r: Result<Frame, crate::frame::FrameError>| -> Result<Frame, LineError> {
        r.or_else(|e| bad(line, e.to_string()))
    };
    if remote {
        return Ok((made(Frame::new_remote(id, extended, len))?, body));
    }
    if body.len() < 2 * len {
        return bad(
            line,
            format!(
                "length {len} announces {len} data bytes, {} hex digits follow",
                body.len()
            ),
        );
    }
    let mut data = [0u8; 8];
    for (k, d) in data.iter_mut().enumerate().take(len) {
        *d = hex(line, &body[2 * k..2 * k + 2], "data byte")? as u8;
    }
    let frame = if extended {
        made(Frame::new_extended(id, &data[..len]))?
    } else {
        made(Frame::new(id, &data[..len]))?
    };
    Ok((frame, &body[2 * len..]))
}

impl HostLine {
    /// Read one line a host sent (without its `\r`).
    pub fn parse(line: &str) -> Result<HostLine, LineError> {
        let Some(first) = line.chars().next() else {
            return Ok(HostLine::Empty);
        };
        if !line.is_ascii() {
            return bad(line, "slcan is ASCII");
        }
        Ok(match first {
            't' | 'T' | 'r' | 'R' => {
                let (frame, rest) = parse_frame(line)?;
                if !rest.is_empty() {
                    return bad(line, format!("`{rest}` after the frame's data"));
                }
                HostLine::Frame(frame)
            }
            'S' => match line.as_bytes() {
                [_, d @ b'0'..=b'9'] => HostLine::Bitrate(d - b'0'),
                _ => {
                    return bad(
                        line,
                        "a bit rate command is S0 to S8 (10 kbit/s to 1 Mbit/s), or S9",
                    )
                }
            },
            'O' if line.len() == 1 => HostLine::Open,
            'L' if line.len() == 1 => HostLine::ListenOnly,
            'C' if line.len() == 1 => HostLine::Close,
            'V' | 'v' if line.len() == 1 => HostLine::Version,
            'N' if line.len() == 1 => HostLine::Serial,
            'F' if line.len() == 1 => HostLine::Status,
            'Z' => match &line[1..] {
                "0" => HostLine::Timestamps(false),
                "1" => HostLine::Timestamps(true),
                _ => return bad(line, "time stamps are Z0 (off) or Z1 (on)"),
            },
            's' | 'M' | 'm' | 'W' | 'X' | 'Q' | 'U' | 'P' | 'A' | 'E' => {
                HostLine::Other(line.to_string())
            }
            _ => {
                return bad(
                    line,
                    "not an slcan command (t T r R S O L C V N F Z s M m …)",
                )
            }
        })
    }
}

impl AdapterLine {
    /// Read one line an adapter sent (without its `\r`; a BEL is passed
    /// as the line `"\x07"`).
    pub fn parse(line: &str) -> Result<AdapterLine, LineError> {
        if line.is_empty() {
            return Ok(AdapterLine::Ok);
        }
        if line == "\x07" {
            return Ok(AdapterLine::Error);
        }
        if !line.is_ascii() {
            return bad(line, "slcan is ASCII");
        }
        let first = line.as_bytes()[0];
        Ok(match first {
            b't' | b'T' | b'r' | b'R' => {
                let (frame, rest) = parse_frame(line)?;
                let timestamp_ms = match rest.len() {
                    0 => None,
                    4 => Some(hex(line, rest, "time stamp")? as u16),
                    _ => {
                        return bad(
                            line,
                            format!(
                                "`{rest}` after the frame's data: a time stamp is four hex digits"
                            ),
                        )
                    }
                };
                AdapterLine::Frame {
                    frame,
                    timestamp_ms,
                }
            }
            b'z' if line.len() == 1 => AdapterLine::Transmitted { extended: false },
            b'Z' if line.len() == 1 => AdapterLine::Transmitted { extended: true },
            b'V' | b'v' => AdapterLine::Version(line[1..].to_string()),
            b'N' => AdapterLine::Serial(line[1..].to_string()),
            b'F' if line.len() == 3 => AdapterLine::Status(hex(line, &line[1..], "status")? as u8),
            _ => {
                return bad(
                    line,
                    "not an slcan reply (a frame, \\r, BEL, z, Z, V, N or F)",
                )
            }
        })
    }
}

/// Cuts a stream of bytes into slcan lines: each ends at `\r` (also `\n`,
/// which some hosts send after it, ignored when empty), and a BEL is a line
/// of its own. A line longer than any slcan line is dropped and reported.
#[derive(Debug, Default)]
pub struct LineReader {
    buf: Vec<u8>,
    overflow: bool,
}

/// The longest slcan line: `T`, 8 + 1 + 16 + 4 hex digits.
const MAX_LINE: usize = 30;

/// One item from a [`LineReader`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line {
    /// A complete line, without its terminator (`"\x07"` for a BEL).
    Text(String),
    /// Bytes that were not a line (too long or not ASCII), dropped.
    Garbage(usize),
}

impl LineReader {
    /// A reader with nothing buffered.
    pub fn new() -> LineReader {
        LineReader::default()
    }

    /// Add `bytes` and return every line they complete.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Line> {
        let mut out = Vec::new();
        for &b in bytes {
            match b {
                b'\r' | b'\n' => {
                    let dropped = self.overflow;
                    self.overflow = false;
                    let line = std::mem::take(&mut self.buf);
                    if dropped {
                        out.push(Line::Garbage(line.len()));
                    } else if b == b'\r' || !line.is_empty() {
                        out.push(Line::Text(String::from_utf8_lossy(&line).into_owned()));
                    }
                }
                0x07 => {
                    if !self.buf.is_empty() {
                        out.push(Line::Garbage(self.buf.len()));
                        self.buf.clear();
                    }
                    self.overflow = false;
                    out.push(Line::Text("\x07".into()));
                }
                _ if self.buf.len() >= MAX_LINE || !b.is_ascii() => {
                    self.overflow = true;
                    self.buf.push(b);
                }
                _ => self.buf.push(b),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_encode_as_the_protocol_writes_them() {
        let f = Frame::new(0x601, &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]).unwrap();
        assert_eq!(encode_frame(&f), "t60184000100000000000\r");
        let e = Frame::new_extended(0x1234_5678, &[0xAB]).unwrap();
        assert_eq!(encode_frame(&e), "T123456781AB\r");
        let r = Frame::new_remote(0x701, false, 1).unwrap();
        assert_eq!(encode_frame(&r), "r7011\r");
        assert_eq!(encode_frame(&Frame::new(0x80, &[]).unwrap()), "t0800\r");
        assert_eq!(encode_received(&e, Some(0x1A2B)), "T123456781AB1A2B\r");
        assert_eq!(bitrate_command(1_000_000).as_deref(), Some("S8\r"));
        assert_eq!(bitrate_command(125_000).as_deref(), Some("S4\r"));
        assert_eq!(bitrate_command(83_333), None);
    }

    #[test]
    fn every_frame_line_reads_back_in_both_directions() {
        for f in [
            Frame::new(0x601, &[0x40, 0x00, 0x10, 0x00]).unwrap(),
            Frame::new(0x7FF, &[]).unwrap(),
            Frame::new_extended(0x1FFF_FFFF, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
            Frame::new_remote(0x123, false, 8).unwrap(),
            Frame::new_remote(0x123, true, 0).unwrap(),
        ] {
            let line = encode_frame(&f);
            let line = line.trim_end_matches('\r');
            assert_eq!(HostLine::parse(line).unwrap(), HostLine::Frame(f));
            assert_eq!(
                AdapterLine::parse(line).unwrap(),
                AdapterLine::Frame {
                    frame: f,
                    timestamp_ms: None
                }
            );
        }
    }

    #[test]
    fn set_up_commands_and_replies() {
        assert_eq!(HostLine::parse("S8").unwrap(), HostLine::Bitrate(8));
        assert_eq!(HostLine::parse("S0").unwrap(), HostLine::Bitrate(0));
        assert_eq!(HostLine::parse("").unwrap(), HostLine::Empty);
        assert_eq!(bitrate_command(800_000), None, "S7 is read two ways");
        assert_eq!(HostLine::parse("O").unwrap(), HostLine::Open);
        assert_eq!(HostLine::parse("C").unwrap(), HostLine::Close);
        assert_eq!(HostLine::parse("Z1").unwrap(), HostLine::Timestamps(true));
        assert_eq!(HostLine::parse("V").unwrap(), HostLine::Version);
        assert_eq!(
            HostLine::parse("s031C").unwrap(),
            HostLine::Other("s031C".into())
        );
        assert!(HostLine::parse("S10")
            .unwrap_err()
            .what
            .contains("S0 to S8"));
        assert!(HostLine::parse("Y").is_err());
        assert_eq!(AdapterLine::parse("").unwrap(), AdapterLine::Ok);
        assert_eq!(AdapterLine::parse("\x07").unwrap(), AdapterLine::Error);
        assert_eq!(
            AdapterLine::parse("z").unwrap(),
            AdapterLine::Transmitted { extended: false }
        );
        assert_eq!(
            AdapterLine::parse("Z").unwrap(),
            AdapterLine::Transmitted { extended: true }
        );
        assert_eq!(
            AdapterLine::parse("V1013").unwrap(),
            AdapterLine::Version("1013".into())
        );
        assert_eq!(AdapterLine::parse("F00").unwrap(), AdapterLine::Status(0));
        assert_eq!(
            AdapterLine::parse("t18120102EA5F").unwrap(),
            AdapterLine::Frame {
                frame: Frame::new(0x181, &[1, 2]).unwrap(),
                timestamp_ms: Some(0xEA5F)
            }
        );
    }

    #[test]
    fn bad_frame_lines_say_what_is_wrong() {
        for (line, says) in [
            ("t60", "3 hex digits"),
            ("t6019", "0 to 8"),
            ("t601201", "2 data bytes, 2 hex digits"),
            ("t60G0", "not hexadecimal"),
            ("t801101", "11-bit"),
            ("t6011010", "after the frame"),
        ] {
            let e = HostLine::parse(line).expect_err(line);
            assert!(e.what.contains(says), "{line}: {e}");
        }
    }

    #[test]
    fn the_line_reader_cuts_lines_and_drops_garbage() {
        let mut r = LineReader::new();
        assert_eq!(r.push(b"S8\rO"), vec![Line::Text("S8".into())]);
        assert_eq!(
            r.push(b"\r\nt0800\r\x07\r"),
            vec![
                Line::Text("O".into()),
                Line::Text("t0800".into()),
                Line::Text("\x07".into()),
                Line::Text(String::new()),
            ]
        );
        let long = [b'x'; 40];
        assert_eq!(r.push(&long), vec![]);
        assert_eq!(
            r.push(b"\rC\r"),
            vec![Line::Garbage(40), Line::Text("C".into())]
        );
    }
}
