//! slcan over a serial line: opening a serial port (or a pseudo-terminal)
//! in raw mode, and the two ends of the protocol on it — [`SlcanHost`], the
//! [`Transport`] of a master talking to a USB–CAN adapter, and
//! [`SlcanAdapter`], the adapter's end that `thera drive-sim` plays on a
//! pseudo-terminal so that a host can reach simulated nodes.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::Path;
use std::time::Duration;

use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use nix::sys::termios::{self, BaudRate, FlushArg, SetArg};

use crate::frame::Frame;
use crate::slcan::{
    bitrate_command, encode_frame, encode_received, AdapterLine, HostLine, Line, LineReader,
};
use crate::transport::{Transport, TransportError};

fn io(e: nix::Error) -> std::io::Error {
    std::io::Error::from(e)
}

/// Put the terminal `fd` in raw mode (no echo, no line editing, no
/// character translation), at `baud` when given.
fn make_raw(fd: &impl AsFd, baud: Option<u32>) -> std::io::Result<()> {
    let mut t = termios::tcgetattr(fd).map_err(io)?;
    termios::cfmakeraw(&mut t);
    if let Some(b) = baud {
        let rate = match b {
            9600 => BaudRate::B9600,
            19200 => BaudRate::B19200,
            38400 => BaudRate::B38400,
            57600 => BaudRate::B57600,
            115_200 => BaudRate::B115200,
            230_400 => BaudRate::B230400,
            460_800 => BaudRate::B460800,
            921_600 => BaudRate::B921600,
            1_000_000 => BaudRate::B1000000,
            2_000_000 => BaudRate::B2000000,
            3_000_000 => BaudRate::B3000000,
            other => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    format!("serial rate {other} bit/s: accepted are 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600, 1000000, 2000000, 3000000"),
                ))
            }
        };
        termios::cfsetspeed(&mut t, rate).map_err(io)?;
    }
    termios::tcsetattr(fd, SetArg::TCSANOW, &t).map_err(io)
}

/// Lines from `port` within `timeout` (none if nothing came).
fn read_lines(
    port: &mut File,
    reader: &mut LineReader,
    timeout: Duration,
) -> Result<Vec<Line>, TransportError> {
    let ms = u16::try_from(timeout.as_millis()).unwrap_or(u16::MAX);
    let mut fds = [PollFd::new(port.as_fd(), PollFlags::POLLIN)];
    let ready = poll(&mut fds, PollTimeout::from(ms)).map_err(io)?;
    if ready == 0 {
        return Ok(Vec::new());
    }
    let revents = fds[0].revents().unwrap_or(PollFlags::empty());
    if revents.intersects(PollFlags::POLLHUP | PollFlags::POLLERR)
        && !revents.contains(PollFlags::POLLIN)
    {
        return Err(TransportError::Closed);
    }
    let mut buf = [0u8; 1024];
    let n = match port.read(&mut buf) {
        Ok(0) => return Err(TransportError::Closed),
        Ok(n) => n,
        // A pseudo-terminal whose other end closed reads EIO.
        Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => return Err(TransportError::Closed),
        // Nothing after all (a port set not to block).
        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(Vec::new()),
        Err(e) => return Err(e.into()),
    };
    Ok(reader.push(&buf[..n]))
}

/// A master's end of slcan: a USB–CAN adapter on a serial port.
#[derive(Debug)]
pub struct SlcanHost {
    port: File,
    reader: LineReader,
    frames: VecDeque<Frame>,
}

impl SlcanHost {
    /// Open the adapter on `path` (serial rate `baud` when it is a real
    /// port; a pseudo-terminal ignores it), set the CAN bit rate and open
    /// the channel. A refused command is an error naming it.
    pub fn open(path: &Path, baud: Option<u32>, bitrate: u32) -> Result<SlcanHost, TransportError> {
        let s = bitrate_command(bitrate).ok_or_else(|| {
            TransportError::Protocol(format!(
                "CAN bit rate {bitrate} bit/s: slcan sets 10000, 20000, 50000, 100000, 125000, 250000, 500000 or 1000000"
            ))
        })?;
        let port = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)?;
        make_raw(&port, baud)?;
        // What the adapter passed to a host before this one (one that died
        // with the channel open) is no part of this session.
        termios::tcflush(&port, FlushArg::TCIFLUSH).map_err(io)?;
        let mut host = SlcanHost {
            port,
            reader: LineReader::new(),
            frames: VecDeque::new(),
        };
        // Closed first (an adapter left open refuses the bit rate), then
        // the rate, then open; each acknowledged.
        host.command("C\r", false)?;
        host.frames.clear();
        host.command(&s, true)?;
        host.command("O\r", true)?;
        Ok(host)
    }

    /// Send a command and wait for its acknowledgement (`\r`), or BEL;
    /// `must` makes a refusal an error.
    fn command(&mut self, text: &str, must: bool) -> Result<(), TransportError> {
        self.port.write_all(text.as_bytes())?;
        for _ in 0..100 {
            for line in read_lines(&mut self.port, &mut self.reader, Duration::from_millis(10))? {
                let Line::Text(t) = line else { continue };
                match AdapterLine::parse(&t) {
                    Ok(AdapterLine::Ok) => return Ok(()),
                    Ok(AdapterLine::Error) if must => {
                        return Err(TransportError::Protocol(format!(
                            "the adapter refused `{}`",
                            text.trim_end()
                        )))
                    }
                    Ok(AdapterLine::Error) => return Ok(()),
                    Ok(AdapterLine::Frame { frame, .. }) => self.frames.push_back(frame),
                    _ => {}
                }
            }
        }
        Err(TransportError::Protocol(format!(
            "the adapter did not answer `{}` within 1 s",
            text.trim_end()
        )))
    }
}

impl Drop for SlcanHost {
    /// Close the channel, as a host does when it lets an adapter go (an
    /// adapter left open keeps passing frames to no one; `thera drive-sim`
    /// takes the close as the end of the session).
    fn drop(&mut self) {
        let _ = self.port.write_all(b"C\r");
    }
}

impl Transport for SlcanHost {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.port.write_all(encode_frame(frame).as_bytes())?;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, TransportError> {
        if let Some(f) = self.frames.pop_front() {
            return Ok(Some(f));
        }
        for line in read_lines(&mut self.port, &mut self.reader, timeout)? {
            match line {
                Line::Text(t) => match AdapterLine::parse(&t) {
                    Ok(AdapterLine::Frame { frame, .. }) => self.frames.push_back(frame),
                    Ok(AdapterLine::Error) => return Err(TransportError::Protocol(
                        "the adapter refused a frame (BEL): is the channel open and the bus up?"
                            .into(),
                    )),
                    Ok(_) => {}
                    Err(e) => return Err(TransportError::Protocol(e.to_string())),
                },
                Line::Garbage(n) => {
                    return Err(TransportError::Protocol(format!(
                        "{n} bytes that are not slcan"
                    )))
                }
            }
        }
        Ok(self.frames.pop_front())
    }
}

/// An adapter's end of slcan on a pseudo-terminal: it answers the host's
/// set-up commands itself and hands over the frames the host transmits.
#[derive(Debug)]
pub struct SlcanAdapter {
    port: File,
    _other_end: OwnedFd,
    path: String,
    reader: LineReader,
    open: bool,
    timestamps: bool,
    dropped: u64,
}

impl SlcanAdapter {
    /// A new pseudo-terminal pair; the host opens [`SlcanAdapter::path`].
    pub fn pty() -> std::io::Result<SlcanAdapter> {
        let pty = nix::pty::openpty(None, None).map_err(io)?;
        make_raw(&pty.slave, None)?;
        // Writes to a host that does not read (one that died with the
        // channel open) must not block the nodes: see `offer`.
        fcntl(&pty.master, FcntlArg::F_SETFL(OFlag::O_NONBLOCK)).map_err(io)?;
        let path = nix::unistd::ttyname(&pty.slave)
            .map_err(io)?
            .display()
            .to_string();
        Ok(SlcanAdapter {
            port: File::from(pty.master),
            _other_end: pty.slave,
            path,
            reader: LineReader::new(),
            open: false,
            timestamps: false,
            dropped: 0,
        })
    }

    /// Frames dropped because the host did not read them in time.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Write `line` to the host. A line that finds no room at all is
    /// dropped and counted, as an adapter's receive buffer overflows when
    /// its host stops reading; one begun is finished within 100 ms, else
    /// cut (the next host flushes what it finds on opening).
    fn offer(&mut self, line: &[u8]) -> Result<(), TransportError> {
        let mut done = 0;
        let mut waits = 0;
        while done < line.len() {
            match self.port.write(&line[done..]) {
                Ok(n) => done += n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if done == 0 || waits == 10 {
                        self.dropped += 1;
                        return Ok(());
                    }
                    waits += 1;
                    let mut fds = [PollFd::new(self.port.as_fd(), PollFlags::POLLOUT)];
                    poll(&mut fds, PollTimeout::from(10u16)).map_err(io)?;
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }

    /// The path of the end a host opens.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The channel is open (the host sent `O`).
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Serve the host for at most `timeout`: answer its commands, and
    /// return the frames it transmitted (while the channel is open; a
    /// frame on a closed channel is refused with BEL, as adapters do).
    pub fn serve(&mut self, timeout: Duration) -> Result<Vec<Frame>, TransportError> {
        let mut frames = Vec::new();
        for line in read_lines(&mut self.port, &mut self.reader, timeout)? {
            let reply: &str = match line {
                Line::Garbage(_) => "\x07",
                Line::Text(t) => match HostLine::parse(&t) {
                    Err(_) => "\x07",
                    Ok(HostLine::Frame(f)) if self.open => {
                        frames.push(f);
                        if f.is_extended() {
                            "Z\r"
                        } else {
                            "z\r"
                        }
                    }
                    Ok(HostLine::Frame(_)) => "\x07",
                    Ok(HostLine::Open | HostLine::ListenOnly) => {
                        self.open = true;
                        "\r"
                    }
                    Ok(HostLine::Close) => {
                        self.open = false;
                        "\r"
                    }
                    Ok(HostLine::Bitrate(_)) if self.open => "\x07",
                    Ok(HostLine::Timestamps(on)) => {
                        self.timestamps = on;
                        "\r"
                    }
                    Ok(HostLine::Version) => "V1010\r",
                    Ok(HostLine::Serial) => "NTHRA\r",
                    Ok(HostLine::Status) => "F00\r",
                    Ok(HostLine::Bitrate(_) | HostLine::Empty | HostLine::Other(_)) => "\r",
                },
            };
            self.offer(reply.as_bytes())?;
        }
        Ok(frames)
    }

    /// Pass `frame` to the host as received from the bus (dropped while the
    /// channel is closed, as on an adapter); `stamp_ms` is written when the
    /// host asked for time stamps.
    pub fn deliver(&mut self, frame: &Frame, stamp_ms: u16) -> Result<(), TransportError> {
        if self.open {
            let ts = self.timestamps.then_some(stamp_ms);
            self.offer(encode_received(frame, ts).as_bytes())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::DriveNode;
    use crate::master::{Master, Timing};
    use crate::sdo::Address;

    /// This crate's master, over its slcan host, through a pseudo-terminal
    /// to its slcan adapter serving a simulated drive on another thread.
    #[test]
    fn the_master_reaches_a_drive_through_slcan_on_a_pty() {
        let mut adapter = SlcanAdapter::pty().unwrap();
        let path = adapter.path().to_string();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop2 = stop.clone();
        let server = std::thread::spawn(move || {
            let mut drive = DriveNode::new(7);
            while !stop2.load(std::sync::atomic::Ordering::SeqCst) {
                let Ok(frames) = adapter.serve(Duration::from_millis(10)) else {
                    break;
                };
                for f in frames {
                    for answer in drive.on_frame(&f) {
                        adapter.deliver(&answer, 0).unwrap();
                    }
                }
            }
            drive
        });
        let host = SlcanHost::open(Path::new(&path), Some(115_200), 1_000_000).unwrap();
        let mut m = Master::new(
            host,
            Timing {
                poll: Duration::from_millis(5),
                ..Timing::default()
            },
        );
        m.boot(&[7]).unwrap();
        assert_eq!(
            m.read(7, Address::new(0x1008, 0)).unwrap(),
            b"thera drive-sim"
        );
        m.enable(7).unwrap();
        stop.store(true, std::sync::atomic::Ordering::SeqCst);
        let drive = server.join().unwrap();
        assert_eq!(drive.power_state(), crate::cia402::State::OperationEnabled);
        let e = SlcanHost::open(Path::new(&path), None, 800_000).unwrap_err();
        assert!(
            e.to_string().contains("slcan sets"),
            "S7 is never asked for: {e}"
        );
    }

    /// A host that died with the channel open: the adapter's frames for it
    /// are dropped, not blocked on, and the next host to open the port
    /// finds none of them.
    #[test]
    fn a_host_that_stops_reading_blocks_no_one_and_the_next_finds_a_clean_port() {
        let mut adapter = SlcanAdapter::pty().unwrap();
        let path = adapter.path().to_string();
        {
            // The first host opens the channel, then reads no more.
            let mut first = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .open(&path)
                .unwrap();
            make_raw(&first, None).unwrap();
            first.write_all(b"O\r").unwrap();
            while !adapter.is_open() {
                adapter.serve(Duration::from_millis(10)).unwrap();
            }
            let f = Frame::new(0x702, &[0x05]).unwrap();
            // Far more than a pseudo-terminal holds.
            for _ in 0..100_000 {
                adapter.deliver(&f, 0).unwrap();
            }
            assert!(adapter.dropped() > 0, "the frames no one read");
        }
        // The next host: its bring-up sees none of the old frames.
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop2 = stop.clone();
        let server = std::thread::spawn(move || {
            while !stop2.load(std::sync::atomic::Ordering::SeqCst) {
                if adapter.serve(Duration::from_millis(10)).is_err() {
                    break;
                }
            }
        });
        let mut host = SlcanHost::open(Path::new(&path), None, 1_000_000).unwrap();
        assert_eq!(host.recv(Duration::from_millis(50)).unwrap(), None);
        stop.store(true, std::sync::atomic::Ordering::SeqCst);
        server.join().unwrap();
    }
}
