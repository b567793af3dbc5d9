//! SocketCAN, Linux's CAN sockets, as a [`Transport`] (the `socketcan`
//! feature): a raw CAN socket bound to an interface such as `can0` (a
//! USB–CAN adapter with a kernel driver, or `vcan0` for tests). The bit
//! rate is the interface's, set with `ip link` before the session: the
//! socket cannot set it.

use std::io::ErrorKind;
use std::time::Duration;

use socketcan::{CanFrame, CanSocket, EmbeddedFrame, ExtendedId, Id, Socket, StandardId};

use crate::frame::Frame;
use crate::transport::{Transport, TransportError};

/// A raw CAN socket on one interface.
pub struct SocketCan {
    socket: CanSocket,
    interface: String,
}

impl std::fmt::Debug for SocketCan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCan")
            .field("interface", &self.interface)
            .finish()
    }
}

impl SocketCan {
    /// Open a raw CAN socket on `interface`; an interface that does not
    /// exist or is down is an error naming it.
    pub fn open(interface: &str) -> Result<SocketCan, TransportError> {
        let socket = CanSocket::open(interface).map_err(|e| {
            TransportError::Protocol(format!(
                "SocketCAN interface `{interface}` cannot be opened: {e} (is it there and up? `ip link show {interface}`)"
            ))
        })?;
        Ok(SocketCan {
            socket,
            interface: interface.to_string(),
        })
    }
}

fn to_socket(frame: &Frame) -> Option<CanFrame> {
    let id: Id = if frame.is_extended() {
        Id::Extended(ExtendedId::new(frame.id())?)
    } else {
        Id::Standard(StandardId::new(u16::try_from(frame.id()).ok()?)?)
    };
    if frame.is_remote() {
        CanFrame::new_remote(id, frame.len())
    } else {
        CanFrame::new(id, frame.data())
    }
}

fn from_socket(frame: &CanFrame) -> Option<Frame> {
    let (id, extended) = match frame.id() {
        Id::Standard(s) => (u32::from(s.as_raw()), false),
        Id::Extended(e) => (e.as_raw(), true),
    };
    match (extended, frame.is_remote_frame()) {
        (_, true) => Frame::new_remote(id, extended, frame.dlc()).ok(),
        (false, false) => Frame::new(id, frame.data()).ok(),
        (true, false) => Frame::new_extended(id, frame.data()).ok(),
    }
}

impl Transport for SocketCan {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let f = to_socket(frame).ok_or_else(|| {
            TransportError::Protocol(format!("frame {frame:?} cannot be written to SocketCAN"))
        })?;
        self.socket.write_frame(&f)?;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, TransportError> {
        loop {
            match self.socket.read_frame_timeout(timeout) {
                Ok(f) => {
                    // Error frames (a bus-off, a missing ACK) are not
                    // frames of the bus: the master's timeouts see them.
                    if let Some(frame) = from_socket(&f) {
                        return Ok(Some(frame));
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {
                    return Ok(None)
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
}
