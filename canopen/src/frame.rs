//! Classic CAN data and remote frames (ISO 11898-1): an 11-bit standard or
//! 29-bit extended identifier and up to eight data bytes. Every frame is
//! checked when it is made, so a frame in hand is one a bus can carry.

use thiserror::Error;

/// The largest standard (11-bit) identifier.
pub const MAX_STANDARD_ID: u32 = 0x7FF;
/// The largest extended (29-bit) identifier.
pub const MAX_EXTENDED_ID: u32 = 0x1FFF_FFFF;

/// A frame that cannot be made.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    /// The identifier does not fit its format.
    #[error("identifier {id:#x} does not fit {}", if *.extended { "a 29-bit extended identifier (at most 0x1fffffff)" } else { "an 11-bit standard identifier (at most 0x7ff)" })]
    Id {
        /// The identifier given.
        id: u32,
        /// It was meant as an extended identifier.
        extended: bool,
    },
    /// More than eight data bytes.
    #[error("{0} data bytes: a classic CAN frame carries 0 to 8")]
    Length(usize),
}

/// One CAN frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: u32,
    extended: bool,
    remote: bool,
    len: u8,
    data: [u8; 8],
}

impl Frame {
    /// A data frame with a standard identifier.
    pub fn new(id: u32, data: &[u8]) -> Result<Frame, FrameError> {
        Frame::build(id, false, false, data.len(), data)
    }

    /// A data frame with an extended identifier.
    pub fn new_extended(id: u32, data: &[u8]) -> Result<Frame, FrameError> {
        Frame::build(id, true, false, data.len(), data)
    }

    /// A remote frame asking for `len` bytes.
    pub fn new_remote(id: u32, extended: bool, len: usize) -> Result<Frame, FrameError> {
        Frame::build(id, extended, true, len, &[])
    }

    fn build(
        id: u32,
        extended: bool,
        remote: bool,
        len: usize,
        data: &[u8],
    ) -> Result<Frame, FrameError> {
        let max = if extended {
            MAX_EXTENDED_ID
        } else {
            MAX_STANDARD_ID
        };
        if id > max {
            return Err(FrameError::Id { id, extended });
        }
        if len > 8 {
            return Err(FrameError::Length(len));
        }
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        Ok(Frame {
            id,
            extended,
            remote,
            len: len as u8,
            data: bytes,
        })
    }

    /// The identifier.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// An extended (29-bit) identifier.
    pub fn is_extended(&self) -> bool {
        self.extended
    }

    /// A remote (RTR) frame.
    pub fn is_remote(&self) -> bool {
        self.remote
    }

    /// The data length code: bytes carried (or asked for, in a remote frame).
    pub fn len(&self) -> usize {
        self.len as usize
    }

    /// No data bytes.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The data bytes (none in a remote frame).
    pub fn data(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..self.len as usize]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_checked_when_made() {
        let f = Frame::new(0x601, &[0x40, 0x00, 0x10, 0x00]).unwrap();
        assert_eq!(
            (f.id(), f.len(), f.data()),
            (0x601, 4, &[0x40, 0, 0x10, 0][..])
        );
        assert_eq!(
            Frame::new(0x800, &[]),
            Err(FrameError::Id {
                id: 0x800,
                extended: false
            })
        );
        assert!(Frame::new_extended(0x1FFF_FFFF, &[]).is_ok());
        assert!(Frame::new_extended(0x2000_0000, &[]).is_err());
        assert_eq!(Frame::new(1, &[0; 9]), Err(FrameError::Length(9)));
        let r = Frame::new_remote(0x701, false, 1).unwrap();
        assert!(r.is_remote() && r.data().is_empty() && r.len() == 1);
        assert_eq!(
            FrameError::Id {
                id: 0x800,
                extended: false
            }
            .to_string(),
            "identifier 0x800 does not fit an 11-bit standard identifier (at most 0x7ff)"
        );
    }
}
