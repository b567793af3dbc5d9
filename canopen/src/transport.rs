//! The transport under the CANopen cores: send a frame, receive one with a
//! timeout. [`Loopback`] is the in-process bus: every frame one endpoint
//! sends reaches every other endpoint, in order, as on a CAN bus (a sender
//! does not receive its own frames).

use std::time::Duration;

use crossbeam::channel::{unbounded, Receiver, RecvTimeoutError, Sender};
use thiserror::Error;

use crate::frame::Frame;

/// A bus that failed.
#[derive(Debug, Error)]
pub enum TransportError {
    /// Nobody is left on the bus (every other endpoint is gone).
    #[error("the bus is closed: no other node is connected")]
    Closed,
    /// The interface failed.
    #[error("the CAN interface failed: {0}")]
    Io(#[from] std::io::Error),
    /// The adapter sent something that is not its protocol.
    #[error("the CAN adapter: {0}")]
    Protocol(String),
}

/// Sends and receives CAN frames.
pub trait Transport: Send {
    /// Put `frame` on the bus.
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError>;
    /// The next frame from the bus, waiting at most `timeout` (`None`: none came).
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, TransportError>;
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        (**self).send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, TransportError> {
        (**self).recv(timeout)
    }
}

/// One node's connection to an in-process loopback bus.
#[derive(Debug)]
pub struct Loopback {
    peers: Vec<Sender<Frame>>,
    rx: Receiver<Frame>,
}

impl Loopback {
    /// A bus with `n` endpoints.
    pub fn bus(n: usize) -> Vec<Loopback> {
        let channels: Vec<(Sender<Frame>, Receiver<Frame>)> = (0..n).map(|_| unbounded()).collect();
        (0..n)
            .map(|i| Loopback {
                peers: channels
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != i)
                    .map(|(_, (tx, _))| tx.clone())
                    .collect(),
                rx: channels[i].1.clone(),
            })
            .collect()
    }

    /// The next frame already received, without waiting.
    pub fn try_recv(&mut self) -> Option<Frame> {
        self.rx.try_recv().ok()
    }
}

impl Transport for Loopback {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let mut delivered = false;
        for p in &self.peers {
            delivered |= p.send(*frame).is_ok();
        }
        if delivered || self.peers.is_empty() {
            Ok(())
        } else {
            Err(TransportError::Closed)
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, TransportError> {
        match self.rx.recv_timeout(timeout) {
            Ok(f) => Ok(Some(f)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(TransportError::Closed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_reaches_every_other_node_in_order() {
        let mut bus = Loopback::bus(3);
        let a = Frame::new(0x601, &[0x40, 0, 0x10, 0, 0, 0, 0, 0]).unwrap();
        let b = Frame::new(0x080, &[]).unwrap();
        bus[0].send(&a).unwrap();
        bus[0].send(&b).unwrap();
        for k in [1, 2] {
            assert_eq!(bus[k].recv(Duration::ZERO).unwrap(), Some(a));
            assert_eq!(bus[k].recv(Duration::ZERO).unwrap(), Some(b));
        }
        assert_eq!(bus[0].try_recv(), None, "no echo of one's own frames");
        let mut last = bus.pop().unwrap();
        drop(bus);
        assert!(matches!(last.send(&a), Err(TransportError::Closed)));
        assert!(matches!(
            last.recv(Duration::ZERO),
            Err(TransportError::Closed)
        ));
    }
}
