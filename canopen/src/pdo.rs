//! Process data objects (CiA 301 §7.2.2): up to 64 bits of mapped object
//! values in one frame, sent on SYNC (transmission type 1 … 240) or on
//! change (254, 255) without any answer. What a PDO carries is its mapping:
//! each entry `index << 16 | sub << 8 | bits` (0x1600… receive, 0x1A00…
//! transmit); where it travels is its communication parameter (0x1400…,
//! 0x1800…): COB-ID in sub 1, with bit 31 set while the PDO is invalid, and
//! the transmission type in sub 2.

use crate::sdo::Address;

/// Bit 31 of a PDO COB-ID: the PDO does not exist (is invalid).
pub const COB_INVALID: u32 = 1 << 31;
/// Transmission type: on every SYNC.
pub const ON_SYNC: u8 = 1;
/// Transmission type: event-driven, as the device profile defines its
/// events (CiA 402: a change of the mapped values, the statusword's among
/// them).
pub const EVENT_DRIVEN: u8 = 0xFF;
/// Sub-index of a TPDO's event timer (ms; 0: none) in its communication
/// parameter.
pub const EVENT_TIMER_SUB: u8 = 5;

/// When a PDO travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transmission {
    /// On every SYNC (transmission type 1).
    OnSync,
    /// When its values change, and at least every `timer_ms` (transmission
    /// type 255 with the event timer, sub 5; a TPDO only).
    OnChange {
        /// The event timer, ms (0: on change only).
        timer_ms: u16,
    },
}

impl Transmission {
    /// The transmission type (sub 2).
    pub fn code(self) -> u8 {
        match self {
            Transmission::OnSync => ON_SYNC,
            Transmission::OnChange { .. } => EVENT_DRIVEN,
        }
    }
}

/// Which way a PDO goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Received by the node (master → node): RPDO.
    Receive,
    /// Transmitted by the node (node → master): TPDO.
    Transmit,
}

impl Direction {
    /// Index of PDO `n`'s (0-based) communication parameter.
    pub fn communication(self, n: u16) -> u16 {
        match self {
            Direction::Receive => 0x1400 + n,
            Direction::Transmit => 0x1800 + n,
        }
    }

    /// Index of PDO `n`'s mapping parameter.
    pub fn mapping(self, n: u16) -> u16 {
        match self {
            Direction::Receive => 0x1600 + n,
            Direction::Transmit => 0x1A00 + n,
        }
    }

    /// The pre-defined COB-ID of PDO `n` (0 … 3) of `node`.
    pub fn default_cob_id(self, n: u16, node: u8) -> u32 {
        let base = match self {
            Direction::Transmit => 0x180,
            Direction::Receive => 0x200,
        };
        base + 0x100 * u32::from(n) + u32::from(node)
    }

    /// The direction and number of a PDO parameter index (communication
    /// or mapping), if it is one of 512 each way.
    pub fn of_index(index: u16) -> Option<(Direction, bool, u16)> {
        match index {
            0x1400..=0x15FF => Some((Direction::Receive, false, index - 0x1400)),
            0x1600..=0x17FF => Some((Direction::Receive, true, index - 0x1600)),
            0x1800..=0x19FF => Some((Direction::Transmit, false, index - 0x1800)),
            0x1A00..=0x1BFF => Some((Direction::Transmit, true, index - 0x1A00)),
            _ => None,
        }
    }
}

/// One mapped object: where it is and how many bits it takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Entry {
    /// The object.
    pub address: Address,
    /// Its length, bits (8, 16, 32 for the objects Thera maps).
    pub bits: u8,
}

impl Entry {
    /// A dummy entry of `bits` (8, 16 or 32): the bytes of an RPDO a node
    /// skips, because they are another node's in a PDO several nodes
    /// receive (CiA 301 §7.4.7.1: the index of the data type, UNSIGNED8
    /// 0x0005, UNSIGNED16 0x0006, UNSIGNED32 0x0007, sub 0).
    pub const fn dummy(bits: u8) -> Option<Entry> {
        let index = match bits {
            8 => 0x0005,
            16 => 0x0006,
            32 => 0x0007,
            _ => return None,
        };
        Some(Entry::new(index, 0, bits))
    }

    /// The entry is a dummy (it maps a data type, 0x0001 … 0x0007, not an
    /// object).
    pub const fn is_dummy(self) -> bool {
        self.address.index >= 0x0001 && self.address.index <= 0x0007
    }

    /// `bits` of entry `sub` of object `index`.
    pub const fn new(index: u16, sub: u8, bits: u8) -> Entry {
        Entry {
            address: Address::new(index, sub),
            bits,
        }
    }

    /// The mapping entry as written to the mapping parameter.
    pub fn encode(self) -> u32 {
        (u32::from(self.address.index) << 16)
            | (u32::from(self.address.sub) << 8)
            | u32::from(self.bits)
    }

    /// The entry a mapping parameter value stands for.
    pub fn decode(value: u32) -> Entry {
        Entry {
            address: Address {
                index: (value >> 16) as u16,
                sub: (value >> 8) as u8,
            },
            bits: value as u8,
        }
    }
}

/// Configure PDO `n` of a node: the SDO writes, in the order CiA 301
/// prescribes — invalidate (COB-ID bit 31), clear the mapping (sub 0 := 0),
/// write the entries, set their number, set the transmission type (and an
/// event-driven TPDO's event timer), then validate with the COB-ID. Each is
/// (object, value, little-endian bytes).
pub fn configuration(
    direction: Direction,
    n: u16,
    cob_id: u32,
    transmission: Transmission,
    entries: &[Entry],
) -> Vec<(Address, Vec<u8>)> {
    let comm = direction.communication(n);
    let map = direction.mapping(n);
    let mut w = vec![
        (
            Address::new(comm, 1),
            (cob_id | COB_INVALID).to_le_bytes().to_vec(),
        ),
        (Address::new(map, 0), vec![0]),
    ];
    for (k, e) in entries.iter().enumerate() {
        w.push((
            Address::new(map, k as u8 + 1),
            e.encode().to_le_bytes().to_vec(),
        ));
    }
    w.push((Address::new(map, 0), vec![entries.len() as u8]));
    w.push((Address::new(comm, 2), vec![transmission.code()]));
    if let (Direction::Transmit, Transmission::OnChange { timer_ms }) = (direction, transmission) {
        w.push((
            Address::new(comm, EVENT_TIMER_SUB),
            timer_ms.to_le_bytes().to_vec(),
        ));
    }
    w.push((
        Address::new(comm, 1),
        (cob_id & !COB_INVALID).to_le_bytes().to_vec(),
    ));
    w
}

/// The most entries a PDO carries (each at least a byte, in eight bytes).
pub const MAX_ENTRIES: usize = 8;

/// A PDO's bytes: at most eight, in place (nothing is allocated: this runs
/// every control tick).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Payload {
    bytes: [u8; 8],
    len: usize,
}

impl Payload {
    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

/// The bytes of a PDO from the values of its entries (each little-endian,
/// laid end to end; every entry a whole number of bytes; what would pass
/// eight bytes is left out).
pub fn pack(entries: &[Entry], values: &[u64]) -> Payload {
    let mut p = Payload {
        bytes: [0; 8],
        len: 0,
    };
    for (e, v) in entries.iter().zip(values) {
        let n = usize::from(e.bits / 8);
        if p.len + n > 8 {
            break;
        }
        p.bytes[p.len..p.len + n].copy_from_slice(&v.to_le_bytes()[..n]);
        p.len += n;
    }
    p
}

/// The values of a PDO's entries from its bytes, in the entries' order (the
/// rest zero), if it carries them all and they are at most
/// [`MAX_ENTRIES`].
pub fn unpack(entries: &[Entry], data: &[u8]) -> Option<[u64; MAX_ENTRIES]> {
    if entries.len() > MAX_ENTRIES {
        return None;
    }
    let mut at = 0;
    let mut out = [0u64; MAX_ENTRIES];
    for (e, o) in entries.iter().zip(out.iter_mut()) {
        let n = usize::from(e.bits / 8);
        let bytes = data.get(at..at + n)?;
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(bytes);
        *o = u64::from_le_bytes(b);
        at += n;
    }
    Some(out)
}

/// The total length of `entries`, bits.
pub fn bits(entries: &[Entry]) -> u32 {
    entries.iter().map(|e| u32::from(e.bits)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mapping_entries_are_the_documented_words() {
        let sw = Entry::new(0x6041, 0, 16);
        assert_eq!(sw.encode(), 0x6041_0010);
        let pos = Entry::new(0x6064, 0, 32);
        assert_eq!(pos.encode(), 0x6064_0020);
        assert_eq!(Entry::decode(0x6064_0020), pos);
        assert_eq!(Direction::Transmit.default_cob_id(0, 5), 0x185);
        assert_eq!(Direction::Receive.default_cob_id(1, 5), 0x305);
        assert_eq!(
            Direction::of_index(0x1A01),
            Some((Direction::Transmit, true, 1))
        );
        assert_eq!(Direction::of_index(0x2000), None);
    }

    #[test]
    fn configuration_follows_the_order_of_cia_301() {
        let entries = [Entry::new(0x6041, 0, 16), Entry::new(0x6064, 0, 32)];
        let w = configuration(
            Direction::Transmit,
            0,
            0x185,
            Transmission::OnSync,
            &entries,
        );
        let steps: Vec<(u16, u8, Vec<u8>)> =
            w.into_iter().map(|(a, v)| (a.index, a.sub, v)).collect();
        assert_eq!(
            steps,
            [
                (0x1800, 1, vec![0x85, 0x01, 0x00, 0x80]),
                (0x1A00, 0, vec![0]),
                (0x1A00, 1, vec![0x10, 0x00, 0x41, 0x60]),
                (0x1A00, 2, vec![0x20, 0x00, 0x64, 0x60]),
                (0x1A00, 0, vec![2]),
                (0x1800, 2, vec![1]),
                (0x1800, 1, vec![0x85, 0x01, 0x00, 0x00]),
            ]
        );
    }

    #[test]
    fn values_pack_and_unpack() {
        let entries = [
            Entry::new(0x6041, 0, 16),
            Entry::new(0x6064, 0, 32),
            Entry::new(0x6061, 0, 8),
        ];
        let data = pack(&entries, &[0x0237, (-5i32) as u32 as u64, 10]);
        assert_eq!(data.as_slice(), [0x37, 0x02, 0xFB, 0xFF, 0xFF, 0xFF, 0x0A]);
        let v = unpack(&entries, data.as_slice()).unwrap();
        assert_eq!(v[..3], [0x0237, 0xFFFF_FFFB, 10]);
        assert_eq!(
            unpack(&entries, &data.as_slice()[..6]),
            None,
            "a short PDO carries not every entry"
        );
        assert_eq!(bits(&entries), 56);
    }
}
