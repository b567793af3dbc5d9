//! candump log lines, the frame log format of Linux can-utils (`candump -l`,
//! read by `canplayer`, python-can's log readers and SavvyCAN):
//!
//! ```text
//! (1765800000.123456) can0 601#4000100000000000
//! (1765800000.123500) can0 12345678#0102
//! (1765800000.124000) can0 701#R
//! ```
//!
//! The timestamp is seconds and microseconds (six digits), the interface a
//! name without spaces, the identifier three hex digits (standard) or eight
//! (extended), then `#` and the data as hex pairs, or `R` for a remote
//! frame (optionally followed by its length digit). A reader also takes the
//! direction flag some writers add after the frame (` R` received, ` T`
//! transmitted: python-can's log writer does). Only classic CAN frames are
//! written and read; a CAN FD line (`##`) is refused by name.
//!
//! Time is kept as whole microseconds so that a log is written and read back
//! without rounding.

use std::fmt::Write as _;

use thiserror::Error;

use crate::frame::{Frame, FrameError};

/// A candump timestamp, in microseconds since the Unix epoch (or since the
/// start of a session, for a session's own log).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Stamp(pub u64);

impl Stamp {
    /// Seconds, as a float (for display).
    pub fn seconds(self) -> f64 {
        self.0 as f64 / 1e6
    }
}

/// One line of a candump log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// When the frame was seen.
    pub stamp: Stamp,
    /// The interface name (`can0`, `slcan0`, `loopback`).
    pub interface: String,
    /// The frame.
    pub frame: Frame,
    /// The direction flag, when the line has one: received (`R`) or not (`T`).
    pub received: Option<bool>,
}

/// A line that is not a candump log line: what is wrong and at which column.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("column {column}: {what}")]
pub struct ParseError {
    /// 1-based column of the first character in error.
    pub column: usize,
    /// What was wrong, and what is accepted.
    pub what: String,
}

/// The line for `frame`, without a line end.
pub fn format_line(stamp: Stamp, interface: &str, frame: &Frame) -> String {
    let mut s = String::with_capacity(48);
    let _ = write!(
        s,
        "({}.{:06}) {interface} ",
        stamp.0 / 1_000_000,
        stamp.0 % 1_000_000
    );
    if frame.is_extended() {
        let _ = write!(s, "{:08X}#", frame.id());
    } else {
        let _ = write!(s, "{:03X}#", frame.id());
    }
    if frame.is_remote() {
        s.push('R');
        if !frame.is_empty() {
            let _ = write!(s, "{}", frame.len());
        }
    } else {
        for b in frame.data() {
            let _ = write!(s, "{b:02X}");
        }
    }
    s
}

fn err<T>(column: usize, what: impl Into<String>) -> Result<T, ParseError> {
    Err(ParseError {
        column,
        what: what.into(),
    })
}

fn hex_value(text: &str, column: usize, what: &str) -> Result<u32, ParseError> {
    if text.is_empty() || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return err(column, format!("{what} `{text}` is not hexadecimal"));
    }
    u32::from_str_radix(text, 16).or_else(|_| err(column, format!("{what} `{text}` is too long")))
}

/// Read one candump log line (trailing white space and line ends ignored).
pub fn parse_line(line: &str) -> Result<LogLine, ParseError> {
    let line = line.trim_end();
    let Some(rest) = line.strip_prefix('(') else {
        return err(1, "a candump line starts with `(` and its timestamp, as in `(1765800000.123456) can0 601#40`");
    };
    let Some(close) = rest.find(')') else {
        return err(2, "the timestamp has no closing `)`");
    };
    let stamp_text = &rest[..close];
    let Some((secs, micros)) = stamp_text.split_once('.') else {
        return err(
            2,
            format!("timestamp `{stamp_text}`: seconds, a point and six digits of microseconds"),
        );
    };
    let digits = |t: &str| !t.is_empty() && t.bytes().all(|b| b.is_ascii_digit());
    if !digits(secs) || !digits(micros) || micros.len() != 6 {
        return err(
            2,
            format!("timestamp `{stamp_text}`: seconds, a point and six digits of microseconds"),
        );
    }
    let secs: u64 = secs
        .parse()
        .or_else(|_| err(2, format!("timestamp `{stamp_text}` is out of range")))?;
    let micros: u64 = micros.parse().unwrap_or(0);
    let Some(stamp) = secs
        .checked_mul(1_000_000)
        .and_then(|s| s.checked_add(micros))
    else {
        return err(2, format!("timestamp `{stamp_text}` is out of range"));
    };
    // After ") ": the interface, one space, the frame.
    let after = &rest[close + 1..];
    let base = close + 3; // 1-based column of the character after ')'
    let Some(after) = after.strip_prefix(' ') else {
        return err(base, "a space follows the timestamp");
    };
    let Some((interface, frame_text)) = after.split_once(' ') else {
        return err(
            base + 1,
            "the interface name and the frame, separated by a space",
        );
    };
    if interface.is_empty() {
        return err(base + 1, "the interface name is empty");
    }
    let fcol = base + 1 + interface.len() + 1;
    let (frame_text, received) = match frame_text.split_once(' ') {
        None => (frame_text, None),
        Some((f, "R")) => (f, Some(true)),
        Some((f, "T")) => (f, Some(false)),
        Some((f, flag)) => {
            return err(
                fcol + f.len() + 1,
                format!("`{flag}` after the frame: only a direction flag, R or T, may follow it"),
            )
        }
    };
    let Some((id_text, data_text)) = frame_text.split_once('#') else {
        return err(fcol, format!("frame `{frame_text}`: an identifier, `#` and the data, as in `601#4000100000000000`"));
    };
    if data_text.starts_with('#') {
        return err(
            fcol + id_text.len(),
            "a CAN FD frame (`##`): only classic CAN frames are read",
        );
    }
    let extended = match id_text.len() {
        3 => false,
        8 => true,
        _ => {
            return err(
                fcol,
                format!("identifier `{id_text}`: three hex digits (standard) or eight (extended)"),
            )
        }
    };
    let id = hex_value(id_text, fcol, "identifier")?;
    let dcol = fcol + id_text.len() + 1;
    let made = |r: Result<Frame, FrameError>| r.or_else(|e| err(fcol, e.to_string()));
    let frame = if let Some(len) = data_text.strip_prefix('R') {
        let len = match len {
            "" => 0,
            d if d.len() == 1 && d.as_bytes()[0].is_ascii_digit() => {
                usize::from(d.as_bytes()[0] - b'0')
            }
            _ => {
                return err(
                    dcol + 1,
                    format!("remote frame length `{len}`: one digit, 0 to 8"),
                )
            }
        };
        made(Frame::new_remote(id, extended, len))?
    } else {
        if data_text.len() % 2 != 0 {
            return err(
                dcol,
                format!("data `{data_text}`: whole bytes, two hex digits each"),
            );
        }
        if data_text.len() > 16 {
            return err(dcol, format!("data `{data_text}`: at most eight bytes"));
        }
        let mut bytes = Vec::with_capacity(8);
        for (k, pair) in data_text.as_bytes().chunks(2).enumerate() {
            let pair = std::str::from_utf8(pair).unwrap_or("");
            bytes.push(hex_value(pair, dcol + 2 * k, "data byte")? as u8);
        }
        if extended {
            made(Frame::new_extended(id, &bytes))?
        } else {
            made(Frame::new(id, &bytes))?
        }
    };
    Ok(LogLine {
        stamp: Stamp(stamp),
        interface: interface.to_string(),
        frame,
        received,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_line_reads_and_writes_back() {
        let line = "(1765800000.123456) can0 601#4000100000000000";
        let l = parse_line(line).unwrap();
        assert_eq!(l.stamp, Stamp(1_765_800_000_123_456));
        assert_eq!(l.interface, "can0");
        assert_eq!(l.frame.id(), 0x601);
        assert_eq!(l.frame.data(), &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]);
        assert_eq!(format_line(l.stamp, &l.interface, &l.frame), line);
    }

    #[test]
    fn extended_remote_and_empty_frames() {
        for line in [
            "(0.000001) vcan0 12345678#0102",
            "(12.500000) can0 701#R",
            "(12.500000) can0 701#R1",
            "(3.000000) loopback 080#",
        ] {
            let l = parse_line(line).unwrap();
            assert_eq!(format_line(l.stamp, &l.interface, &l.frame), line);
        }
        let l = parse_line("(0.000001) vcan0 12345678#0102").unwrap();
        assert!(l.frame.is_extended());
        assert_eq!(l.frame.id(), 0x1234_5678);
        assert!(
            parse_line("(1.0) can0 701#R").is_err(),
            "six digits of microseconds"
        );
    }

    #[test]
    fn a_bad_line_says_what_and_where() {
        for (line, column, says) in [
            ("1765800000.123456 can0 601#40", 1, "starts with `(`"),
            ("(17.12) can0 601#40", 2, "six digits"),
            ("(1.000000) can0 6012#40", 17, "three hex digits"),
            ("(1.000000) can0 60G#40", 17, "not hexadecimal"),
            ("(1.000000) can0 601#4", 21, "whole bytes"),
            ("(1.000000) can0 601#4Z", 21, "not hexadecimal"),
            (
                "(1.000000) can0 601#000000000000000000",
                21,
                "at most eight",
            ),
            ("(1.000000) can0 601##40", 20, "CAN FD"),
            ("(1.000000) can0 801#40", 17, "11-bit"),
            ("(1.000000) can0", 12, "interface name and the frame"),
            ("(1.000000) can0 601#40 X", 24, "direction flag"),
        ] {
            let e = parse_line(line).expect_err(line);
            assert_eq!(e.column, column, "{line}: {e}");
            assert!(e.what.contains(says), "{line}: {e}");
        }
    }
}

/// A frame log: candump lines written as frames pass, each stamped with the
/// time the caller gives (session time in a dry-run, so that its log is
/// deterministic like its other files).
#[derive(Debug)]
pub struct LogWriter<W: std::io::Write> {
    out: W,
    interface: String,
    frames: u64,
}

impl<W: std::io::Write> LogWriter<W> {
    /// A log of the frames of `interface`, written to `out`.
    pub fn new(out: W, interface: &str) -> LogWriter<W> {
        LogWriter {
            out,
            interface: interface.to_string(),
            frames: 0,
        }
    }

    /// Log `frame` at `stamp`.
    pub fn log(&mut self, stamp: Stamp, frame: &Frame) -> std::io::Result<()> {
        self.frames += 1;
        writeln!(self.out, "{}", format_line(stamp, &self.interface, frame))
    }

    /// Frames logged.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The writer back (flushed).
    pub fn into_inner(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod log_tests {
    use super::*;

    #[test]
    fn a_log_is_lines_that_read_back() {
        let mut log = LogWriter::new(Vec::new(), "loopback");
        let frames = [
            Frame::new(0x080, &[]).unwrap(),
            Frame::new(0x182, &[0x37, 0x02]).unwrap(),
        ];
        for (k, f) in frames.iter().enumerate() {
            log.log(Stamp(1_000 * k as u64), f).unwrap();
        }
        assert_eq!(log.frames(), 2);
        let text = String::from_utf8(log.into_inner().unwrap()).unwrap();
        assert_eq!(
            text,
            "(0.000000) loopback 080#\n(0.001000) loopback 182#3702\n"
        );
        let back: Vec<Frame> = text.lines().map(|l| parse_line(l).unwrap().frame).collect();
        assert_eq!(back, frames);
    }
}
