//! The bus load of a device on CANopen at a control rate, computed from
//! its PDO layout before anything is opened: what `thera check --rig`
//! prints per node, and what refuses a rig whose traffic would not leave
//! the bus room for the rest (SDO, emergencies, a frame sent again after
//! an error, and the wait of a low-priority frame behind every higher one).
//!
//! Per control period the master sends SYNC (no data) and each RPDO group
//! (its members' bytes), and its heartbeat once every heartbeat time; each
//! node answers with its cyclic TPDOs, each drive its statusword TPDO at
//! least every [`STATUS_TIMER_MS`](super::plant::STATUS_TIMER_MS) and a
//! heartbeat every heartbeat time. A standard CAN frame of n data bytes is
//! 47 + 8·n bits (with the 3 bits of interframe space), and at most
//! ⌊(34 + 8·n − 1)/4⌋ stuff bits more (ISO 11898-1: one after every five
//! equal bits of the 34 + 8·n bits from the start of frame to the end of
//! the CRC).

use thera_engine::rig::CanopenDevice;

use super::layout::{rpdo_groups, NodeLayout};
use super::plant::STATUS_TIMER_MS;
use super::scaling::Scaling;

/// The share of the bit rate a device's cyclic traffic may take, counted
/// with the most stuff bits its frames can carry: 70 %, the rest kept for
/// SDO, emergencies, error frames and the frames resent after them, and so
/// that the lowest-priority TPDO of a cycle still arrives within it.
pub const MAX_BUS_SHARE: f64 = 0.70;

/// A standard frame with `n` data bytes: its bits (nominal, and with the
/// most stuff bits).
pub fn frame_bits(n: usize) -> (f64, f64) {
    let nominal = 47 + 8 * n;
    let stuff = (34 + 8 * n - 1) / 4;
    (nominal as f64, (nominal + stuff) as f64)
}

/// A device's traffic at one control rate.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLoad {
    /// The control rate, Hz.
    pub rate_hz: f64,
    /// Frames a second, master to nodes and nodes to master.
    pub frames_per_s: (f64, f64),
    /// Bits a second, nominal and with the most stuff bits.
    pub bits_per_s: (f64, f64),
    /// The bus's bit rate.
    pub bitrate: u32,
}

impl BusLoad {
    /// The share of the bit rate, nominal and with the most stuff bits.
    pub fn share(&self) -> (f64, f64) {
        let b = f64::from(self.bitrate);
        (self.bits_per_s.0 / b, self.bits_per_s.1 / b)
    }

    /// In a line.
    pub fn describe(&self) -> String {
        let (lo, hi) = self.share();
        format!(
            "at {} Hz: {:.0} frames/s to the nodes, {:.0} from them; {:.0} kbit/s nominal, {:.0} with the most stuff bits: {:.0} % to {:.0} % of {} kbit/s (at most {:.0} % accepted)",
            self.rate_hz,
            self.frames_per_s.0,
            self.frames_per_s.1,
            self.bits_per_s.0 / 1e3,
            self.bits_per_s.1 / 1e3,
            100.0 * lo,
            100.0 * hi,
            self.bitrate / 1000,
            100.0 * MAX_BUS_SHARE
        )
    }
}

/// The bytes of a PDO's entries.
fn bytes(entries: &[thera_canopen::pdo::Entry]) -> usize {
    entries.iter().map(|e| usize::from(e.bits) / 8).sum()
}

/// The traffic of `layouts` (the nodes of `device`, by `scaling`) at
/// `rate_hz`.
pub(super) fn bus_load(
    layouts: &[NodeLayout],
    scaling: &Scaling,
    device: &CanopenDevice,
    rate_hz: f64,
) -> BusLoad {
    let mut to_nodes = Vec::new(); // (frames per second, data bytes)
    let mut from_nodes = Vec::new();
    to_nodes.push((rate_hz, 0)); // SYNC
    for g in rpdo_groups(layouts) {
        let n: usize = g.members.iter().map(|m| bytes(&layouts[*m].rpdo)).sum();
        to_nodes.push((rate_hz, n));
    }
    to_nodes.push((1000.0 / f64::from(device.heartbeat_ms), 1));
    for l in layouts {
        for (entries, _) in &l.tpdos {
            from_nodes.push((rate_hz, bytes(entries)));
        }
        let heartbeat_ms = l.heartbeat_ms(scaling, device.heartbeat_ms);
        from_nodes.push((1000.0 / f64::from(heartbeat_ms), 1));
        if l.drive.is_some() {
            from_nodes.push((1000.0 / f64::from(STATUS_TIMER_MS), 2));
        }
    }
    let sum = |v: &[(f64, usize)]| -> (f64, f64, f64) {
        v.iter().fold((0.0, 0.0, 0.0), |(f, a, b), (per_s, n)| {
            let (nominal, worst) = frame_bits(*n);
            (f + per_s, a + per_s * nominal, b + per_s * worst)
        })
    };
    let (f_to, a_to, b_to) = sum(&to_nodes);
    let (f_from, a_from, b_from) = sum(&from_nodes);
    BusLoad {
        rate_hz,
        frames_per_s: (f_to, f_from),
        bits_per_s: (a_to + a_from, b_to + b_from),
        bitrate: device.bus.bitrate,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame's bits as the bench counts them: an empty SYNC is 47 bits,
    /// 55 with its stuff bits; eight bytes 111, 135.
    #[test]
    fn a_frame_is_47_bits_and_8_a_byte_with_a_quarter_more_stuffed() {
        assert_eq!(frame_bits(0), (47.0, 55.0));
        assert_eq!(frame_bits(8), (111.0, 135.0));
    }
}
