//! An object dictionary (CiA 301 §7.4): typed entries with their access,
//! their PDO mappability and their limits, the values they hold, the rules
//! CiA 301 sets for writing the PDO parameters, and the EDS (CiA 306) that
//! describes the dictionary to standard CANopen tools.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::pdo::{self, Direction, COB_INVALID};
use crate::sdo::{AbortCode, Address, Dictionary};

/// A CiA 301 data type (its code in the dictionary's 0x0001 … range).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DataType {
    /// BOOLEAN (0x0001).
    Boolean,
    /// INTEGER8 (0x0002).
    Integer8,
    /// INTEGER16 (0x0003).
    Integer16,
    /// INTEGER32 (0x0004).
    Integer32,
    /// UNSIGNED8 (0x0005).
    Unsigned8,
    /// UNSIGNED16 (0x0006).
    Unsigned16,
    /// UNSIGNED32 (0x0007).
    Unsigned32,
    /// VISIBLE_STRING (0x0009).
    VisibleString,
}

impl DataType {
    /// The type's code.
    pub fn code(self) -> u16 {
        match self {
            DataType::Boolean => 0x0001,
            DataType::Integer8 => 0x0002,
            DataType::Integer16 => 0x0003,
            DataType::Integer32 => 0x0004,
            DataType::Unsigned8 => 0x0005,
            DataType::Unsigned16 => 0x0006,
            DataType::Unsigned32 => 0x0007,
            DataType::VisibleString => 0x0009,
        }
    }

    /// Bytes a value takes (none for a string: its own length).
    pub fn size(self) -> Option<usize> {
        match self {
            DataType::Boolean | DataType::Integer8 | DataType::Unsigned8 => Some(1),
            DataType::Integer16 | DataType::Unsigned16 => Some(2),
            DataType::Integer32 | DataType::Unsigned32 => Some(4),
            DataType::VisibleString => None,
        }
    }

    fn signed(self) -> bool {
        matches!(
            self,
            DataType::Integer8 | DataType::Integer16 | DataType::Integer32
        )
    }
}

/// Who may read and write an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Access {
    /// Read only (the node may change it).
    ReadOnly,
    /// Write only.
    WriteOnly,
    /// Read and write.
    ReadWrite,
    /// A constant.
    Const,
}

impl Access {
    /// The EDS keyword.
    pub fn eds(self) -> &'static str {
        match self {
            Access::ReadOnly => "ro",
            Access::WriteOnly => "wo",
            Access::ReadWrite => "rw",
            Access::Const => "const",
        }
    }
}

/// An entry's default value.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Default {
    /// A number.
    Number(i64),
    /// A number plus the node id (`$NODEID+…` in the EDS).
    NodeId(i64),
    /// A string.
    Text(String),
}

/// The data types a dictionary accepts as dummy entries of an RPDO's
/// mapping, with their sizes in bits: INTEGER8 … UNSIGNED32 (BOOLEAN, a
/// single bit, is not: a PDO maps whole bytes here).
pub const DUMMY_TYPES: [(u16, u8); 6] = [
    (0x0002, 8),
    (0x0003, 16),
    (0x0004, 32),
    (0x0005, 8),
    (0x0006, 16),
    (0x0007, 32),
];

/// One variable of the dictionary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Variable {
    /// Its name (`ParameterName`).
    pub name: String,
    /// Its type.
    pub data_type: DataType,
    /// Its access.
    pub access: Access,
    /// It may be mapped to a PDO.
    pub mappable: bool,
    /// Its value at boot.
    pub default: Default,
    /// The least and the greatest value a write may give it.
    pub limits: Option<(i64, i64)>,
}

impl Variable {
    /// A variable with no limits, not mappable.
    pub fn new(name: &str, data_type: DataType, access: Access, default: Default) -> Variable {
        Variable {
            name: name.to_string(),
            data_type,
            access,
            mappable: false,
            default,
            limits: None,
        }
    }

    /// The same, mappable to a PDO.
    pub fn mappable(mut self) -> Variable {
        self.mappable = true;
        self
    }

    /// The same, writes limited to `lo ..= hi`.
    pub fn limited(mut self, lo: i64, hi: i64) -> Variable {
        self.limits = Some((lo, hi));
        self
    }

    fn bytes(&self, node: u8) -> Vec<u8> {
        let n = match &self.default {
            Default::Text(t) => return t.as_bytes().to_vec(),
            Default::Number(n) => *n,
            Default::NodeId(n) => n + i64::from(node),
        };
        let size = self.data_type.size().unwrap_or(0);
        n.to_le_bytes()[..size].to_vec()
    }
}

/// An object: a variable, or a record of sub-indexed variables (sub 0 the
/// highest sub-index).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Object {
    /// A variable at sub-index 0.
    Var(Variable),
    /// A record (ObjectType 0x9).
    Record {
        /// Its name.
        name: String,
        /// Its variables, by sub-index.
        subs: Vec<(u8, Variable)>,
    },
    /// An array (ObjectType 0x8): sub 0 the number of entries, then
    /// entries of one type (CiA 401's analogue inputs, 0x6401).
    Array {
        /// Its name.
        name: String,
        /// Its variables, by sub-index.
        subs: Vec<(u8, Variable)>,
    },
}

/// The value of `bytes` as a number of type `t`.
fn number(t: DataType, bytes: &[u8]) -> i64 {
    let mut b = [0u8; 8];
    b[..bytes.len().min(8)].copy_from_slice(&bytes[..bytes.len().min(8)]);
    let u = u64::from_le_bytes(b);
    if t.signed() {
        let shift = 64 - 8 * bytes.len() as u32;
        ((u << shift) as i64) >> shift
    } else {
        u as i64
    }
}

/// An object dictionary with its values, for node `node`.
#[derive(Debug, Clone)]
pub struct ObjectDictionary {
    node: u8,
    objects: BTreeMap<u16, Object>,
    values: BTreeMap<Address, Vec<u8>>,
}

impl ObjectDictionary {
    /// An empty dictionary for node `node`.
    pub fn new(node: u8) -> ObjectDictionary {
        ObjectDictionary {
            node,
            objects: BTreeMap::new(),
            values: BTreeMap::new(),
        }
    }

    /// The node this dictionary belongs to.
    pub fn node(&self) -> u8 {
        self.node
    }

    /// Add `object` at `index`, its values at their defaults.
    pub fn insert(&mut self, index: u16, object: Object) {
        match &object {
            Object::Var(v) => {
                self.values
                    .insert(Address { index, sub: 0 }, v.bytes(self.node));
            }
            Object::Record { subs, .. } | Object::Array { subs, .. } => {
                for (sub, v) in subs {
                    self.values
                        .insert(Address { index, sub: *sub }, v.bytes(self.node));
                }
            }
        }
        self.objects.insert(index, object);
    }

    /// Every value of the communication area (0x1000 … 0x1FFF) back at its
    /// default, the rest kept: what NMT reset communication does.
    pub fn reset_communication(&mut self) {
        let node = self.node;
        for (index, object) in self.objects.range(0x1000..0x2000) {
            match object {
                Object::Var(v) => {
                    self.values.insert(Address::new(*index, 0), v.bytes(node));
                }
                Object::Record { subs, .. } | Object::Array { subs, .. } => {
                    for (sub, v) in subs {
                        self.values
                            .insert(Address::new(*index, *sub), v.bytes(node));
                    }
                }
            }
        }
    }

    /// The variable at `address`.
    pub fn variable(&self, address: Address) -> Option<&Variable> {
        match self.objects.get(&address.index)? {
            Object::Var(v) if address.sub == 0 => Some(v),
            Object::Var(_) => None,
            Object::Record { subs, .. } | Object::Array { subs, .. } => {
                subs.iter().find(|(s, _)| *s == address.sub).map(|(_, v)| v)
            }
        }
    }

    /// The objects, by index.
    pub fn objects(&self) -> impl Iterator<Item = (u16, &Object)> {
        self.objects.iter().map(|(i, o)| (*i, o))
    }

    /// The value at `address`, as its bytes (whatever its access: the
    /// node's own view).
    pub fn get(&self, address: Address) -> Option<&[u8]> {
        self.values.get(&address).map(Vec::as_slice)
    }

    /// The value at `address` as a number.
    pub fn get_number(&self, address: Address) -> Option<i64> {
        let v = self.variable(address)?;
        Some(number(v.data_type, self.get(address)?))
    }

    /// Set the value at `address` from the node's side (a measured value,
    /// a statusword), whatever its access; `false` if there is no such
    /// entry.
    pub fn set_number(&mut self, address: Address, value: i64) -> bool {
        let Some(size) = self.variable(address).and_then(|v| v.data_type.size()) else {
            return false;
        };
        self.values
            .insert(address, value.to_le_bytes()[..size].to_vec());
        true
    }

    fn check_pdo_write(&self, address: Address, value: i64) -> Result<(), AbortCode> {
        let Some((direction, is_mapping, n)) = Direction::of_index(address.index) else {
            return Ok(());
        };
        let comm = Address {
            index: direction.communication(n),
            sub: 1,
        };
        let valid = self
            .get_number(comm)
            .is_some_and(|c| (c as u32) & COB_INVALID == 0);
        if is_mapping {
            // Mapping is changed only while the PDO is invalid, entries only
            // while sub 0 is 0; sub 0 > 0 checks every entry it enables.
            if valid {
                return Err(AbortCode::DEVICE_STATE);
            }
            let count = self.get_number(Address::new(address.index, 0)).unwrap_or(0);
            if address.sub > 0 {
                return if count == 0 {
                    Ok(())
                } else {
                    Err(AbortCode::DEVICE_STATE)
                };
            }
            let mut entries = Vec::new();
            for k in 1..=value.clamp(0, 64) as u8 {
                let raw = self
                    .get_number(Address::new(address.index, k))
                    .ok_or(AbortCode::INVALID)?;
                let e = pdo::Entry::decode(raw as u32);
                if e.is_dummy() {
                    // Dummies skip bytes of a received PDO; their size is
                    // their type's (DUMMY_TYPES).
                    let fits = DUMMY_TYPES
                        .iter()
                        .any(|(i, bits)| *i == e.address.index && *bits == e.bits);
                    if direction != Direction::Receive || e.address.sub != 0 || !fits {
                        return Err(AbortCode::NOT_MAPPABLE);
                    }
                    entries.push(e);
                    continue;
                }
                let target = self.variable(e.address).ok_or(AbortCode::NO_OBJECT)?;
                let size = target.data_type.size().ok_or(AbortCode::NOT_MAPPABLE)?;
                if !target.mappable || usize::from(e.bits) != 8 * size {
                    return Err(AbortCode::NOT_MAPPABLE);
                }
                entries.push(e);
            }
            if pdo::bits(&entries) > 64 {
                return Err(AbortCode::PDO_TOO_LONG);
            }
        } else if address.sub == 1 && valid && (value as u32) & COB_INVALID == 0 {
            // The COB-ID of a valid PDO changes only through invalid.
            let old = self.get_number(comm).unwrap_or(0) as u32;
            if old != value as u32 {
                return Err(AbortCode::INVALID);
            }
        } else if address.sub == 2 && valid {
            return Err(AbortCode::DEVICE_STATE);
        }
        Ok(())
    }

    /// The EDS (CiA 306) describing this dictionary: its device
    /// information, then every object in the areas CiA 306 sorts them into
    /// (mandatory 0x1000, 0x1001, 0x1018; optional; manufacturer 0x2000 …
    /// 0x5FFF). Default values that depend on the node id are written as
    /// `$NODEID+…`.
    pub fn to_eds(&self, info: &DeviceInfo) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "[FileInfo]");
        let _ = writeln!(s, "FileName={}", info.file_name);
        let _ = writeln!(s, "FileVersion=1\nFileRevision=0\nEDSVersion=4.0");
        let _ = writeln!(s, "Description={}", info.description);
        let _ = writeln!(s, "CreatedBy=Thera\n");
        let _ = writeln!(s, "[DeviceInfo]");
        let _ = writeln!(s, "VendorName={}", info.vendor_name);
        let _ = writeln!(s, "VendorNumber={:#x}", info.vendor_number);
        let _ = writeln!(s, "ProductName={}", info.product_name);
        let _ = writeln!(s, "ProductNumber={:#x}", info.product_number);
        let _ = writeln!(s, "RevisionNumber={:#x}", info.revision_number);
        let _ = writeln!(s, "OrderCode=");
        for rate in [10, 20, 50, 125, 250, 500, 800, 1000] {
            let _ = writeln!(
                s,
                "BaudRate_{rate}={}",
                u8::from(info.bitrates_kbit.contains(&rate))
            );
        }
        let count = |d: Direction| {
            (0..512)
                .filter(|n| self.objects.contains_key(&d.communication(*n)))
                .count()
        };
        let _ = writeln!(s, "SimpleBootUpMaster=0\nSimpleBootUpSlave=1\nGranularity=8\nDynamicChannelsSupported=0\nCompactPDO=0\nGroupMessaging=0");
        let _ = writeln!(
            s,
            "NrOfRXPDO={}\nNrOfTXPDO={}\nLSS_Supported=0\n",
            count(Direction::Receive),
            count(Direction::Transmit)
        );
        let _ = writeln!(s, "[DummyUsage]");
        for k in 1..=7u16 {
            let used = DUMMY_TYPES.iter().any(|(i, _)| *i == k);
            let _ = writeln!(s, "Dummy{k:04}={}", u8::from(used));
        }
        let _ = writeln!(s, "\n[Comments]\nLines=0\n");
        let mandatory: Vec<u16> = [0x1000, 0x1001, 0x1018]
            .into_iter()
            .filter(|i| self.objects.contains_key(i))
            .collect();
        let optional: Vec<u16> = self
            .objects
            .keys()
            .copied()
            .filter(|i| !mandatory.contains(i) && !(0x2000..0x6000).contains(i))
            .collect();
        let manufacturer: Vec<u16> = self
            .objects
            .keys()
            .copied()
            .filter(|i| (0x2000..0x6000).contains(i))
            .collect();
        for (section, list) in [
            ("MandatoryObjects", &mandatory),
            ("OptionalObjects", &optional),
            ("ManufacturerObjects", &manufacturer),
        ] {
            let _ = writeln!(s, "[{section}]\nSupportedObjects={}", list.len());
            for (k, i) in list.iter().enumerate() {
                let _ = writeln!(s, "{}={i:#06X}", k + 1);
            }
            let _ = writeln!(s);
            for i in list.iter() {
                self.eds_object(&mut s, *i);
            }
        }
        s
    }

    fn eds_object(&self, s: &mut String, index: u16) {
        let Some(object) = self.objects.get(&index) else {
            return;
        };
        match object {
            Object::Var(v) => {
                let _ = writeln!(s, "[{index:04X}]");
                eds_variable(s, v);
            }
            Object::Record { name, subs } | Object::Array { name, subs } => {
                let object_type = if matches!(object, Object::Array { .. }) {
                    8
                } else {
                    9
                };
                let _ = writeln!(
                    s,
                    "[{index:04X}]\nParameterName={name}\nObjectType={object_type:#x}\nSubNumber={:#x}\n",
                    subs.len()
                );
                for (sub, v) in subs {
                    let _ = writeln!(s, "[{index:04X}sub{sub:X}]");
                    eds_variable(s, v);
                }
            }
        }
    }
}

fn eds_variable(s: &mut String, v: &Variable) {
    let _ = writeln!(s, "ParameterName={}", v.name);
    let _ = writeln!(s, "ObjectType=0x7");
    let _ = writeln!(s, "DataType={:#06X}", v.data_type.code());
    let _ = writeln!(s, "AccessType={}", v.access.eds());
    let default = match &v.default {
        Default::Number(n) if *n < 0 => n.to_string(),
        Default::Number(n) => format!("{n:#x}"),
        Default::NodeId(n) => format!("$NODEID+{n:#x}"),
        Default::Text(t) => t.clone(),
    };
    let _ = writeln!(s, "DefaultValue={default}");
    if let Some((lo, hi)) = v.limits {
        let _ = writeln!(s, "LowLimit={lo}\nHighLimit={hi}");
    }
    let _ = writeln!(s, "PDOMapping={}\n", u8::from(v.mappable));
}

/// What an EDS says about the device besides its objects.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    /// The EDS file's name.
    pub file_name: String,
    /// What the device is.
    pub description: String,
    /// Vendor.
    pub vendor_name: String,
    /// Vendor id (0x1018 sub 1).
    pub vendor_number: u32,
    /// Product.
    pub product_name: String,
    /// Product code (0x1018 sub 2).
    pub product_number: u32,
    /// Revision (0x1018 sub 3).
    pub revision_number: u32,
    /// Bit rates supported, kbit/s.
    pub bitrates_kbit: Vec<u32>,
}

impl Dictionary for ObjectDictionary {
    fn read(&mut self, address: Address) -> Result<Vec<u8>, AbortCode> {
        if !self.objects.contains_key(&address.index) {
            return Err(AbortCode::NO_OBJECT);
        }
        let v = self.variable(address).ok_or(AbortCode::NO_SUB)?;
        if v.access == Access::WriteOnly {
            return Err(AbortCode::WRITE_ONLY);
        }
        Ok(self.values.get(&address).cloned().unwrap_or_default())
    }

    fn write(&mut self, address: Address, value: &[u8]) -> Result<(), AbortCode> {
        if !self.objects.contains_key(&address.index) {
            return Err(AbortCode::NO_OBJECT);
        }
        let v = self.variable(address).ok_or(AbortCode::NO_SUB)?;
        if matches!(v.access, Access::ReadOnly | Access::Const) {
            return Err(AbortCode::READ_ONLY);
        }
        if let Some(size) = v.data_type.size() {
            if value.len() != size {
                return Err(AbortCode::LENGTH);
            }
            let n = number(v.data_type, value);
            if let Some((lo, hi)) = v.limits {
                if n < lo {
                    return Err(AbortCode::TOO_LOW);
                }
                if n > hi {
                    return Err(AbortCode::TOO_HIGH);
                }
            }
            self.check_pdo_write(address, n)?;
        }
        self.values.insert(address, value.to_vec());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pdo::Entry;

    fn dictionary() -> ObjectDictionary {
        use Access::*;
        use DataType::*;
        let mut od = ObjectDictionary::new(5);
        od.insert(
            0x1000,
            Object::Var(Variable::new(
                "Device type",
                Unsigned32,
                ReadOnly,
                Default::Number(0x0002_0192),
            )),
        );
        od.insert(
            0x6041,
            Object::Var(
                Variable::new("Statusword", Unsigned16, ReadOnly, Default::Number(0)).mappable(),
            ),
        );
        od.insert(
            0x6064,
            Object::Var(
                Variable::new(
                    "Position actual value",
                    Integer32,
                    ReadOnly,
                    Default::Number(0),
                )
                .mappable(),
            ),
        );
        od.insert(
            0x6060,
            Object::Var(
                Variable::new(
                    "Modes of operation",
                    Integer8,
                    ReadWrite,
                    Default::Number(0),
                )
                .limited(-1, 10),
            ),
        );
        od.insert(
            0x1800,
            Object::Record {
                name: "TPDO1 communication parameter".into(),
                subs: vec![
                    (
                        0,
                        Variable::new(
                            "Highest sub-index supported",
                            Unsigned8,
                            Const,
                            Default::Number(2),
                        ),
                    ),
                    (
                        1,
                        Variable::new(
                            "COB-ID used by TPDO",
                            Unsigned32,
                            ReadWrite,
                            Default::NodeId(0x180),
                        ),
                    ),
                    (
                        2,
                        Variable::new(
                            "Transmission type",
                            Unsigned8,
                            ReadWrite,
                            Default::Number(1),
                        ),
                    ),
                ],
            },
        );
        let mut subs = vec![(
            0,
            Variable::new(
                "Number of mapped objects",
                Unsigned8,
                ReadWrite,
                Default::Number(0),
            )
            .limited(0, 8),
        )];
        for k in 1..=8u8 {
            subs.push((
                k,
                Variable::new(
                    &format!("Mapped object {k}"),
                    Unsigned32,
                    ReadWrite,
                    Default::Number(0),
                ),
            ));
        }
        od.insert(
            0x1A00,
            Object::Record {
                name: "TPDO1 mapping parameter".into(),
                subs,
            },
        );
        od
    }

    #[test]
    fn reads_and_writes_keep_to_access_types_and_limits() {
        let mut od = dictionary();
        assert_eq!(
            od.read(Address::new(0x1000, 0)),
            Ok(vec![0x92, 0x01, 0x02, 0x00])
        );
        assert_eq!(od.read(Address::new(0x2000, 0)), Err(AbortCode::NO_OBJECT));
        assert_eq!(od.read(Address::new(0x1800, 7)), Err(AbortCode::NO_SUB));
        assert_eq!(
            od.write(Address::new(0x1000, 0), &[0, 0, 0, 0]),
            Err(AbortCode::READ_ONLY)
        );
        assert_eq!(od.write(Address::new(0x6060, 0), &[10]), Ok(()));
        assert_eq!(
            od.write(Address::new(0x6060, 0), &[11]),
            Err(AbortCode::TOO_HIGH)
        );
        assert_eq!(
            od.write(Address::new(0x6060, 0), &[0xFE]),
            Err(AbortCode::TOO_LOW),
            "-2 is below -1"
        );
        assert_eq!(
            od.write(Address::new(0x6060, 0), &[1, 0]),
            Err(AbortCode::LENGTH)
        );
        assert_eq!(
            od.get_number(Address::new(0x1800, 1)),
            Some(0x185),
            "$NODEID+0x180 for node 5"
        );
        assert!(od.set_number(Address::new(0x6064, 0), -1000));
        assert_eq!(od.get_number(Address::new(0x6064, 0)), Some(-1000));
    }

    #[test]
    fn pdo_parameters_change_only_as_cia_301_allows() {
        let mut od = dictionary();
        let put =
            |od: &mut ObjectDictionary, a, v: u32, n: usize| od.write(a, &v.to_le_bytes()[..n]);
        // Valid: the mapping is locked.
        assert_eq!(
            put(&mut od, Address::new(0x1A00, 0), 0, 1),
            Err(AbortCode::DEVICE_STATE)
        );
        assert_eq!(
            put(&mut od, Address::new(0x1800, 1), 0x186, 4),
            Err(AbortCode::INVALID),
            "a valid PDO's COB-ID does not move"
        );
        // The standard's order goes through.
        let entries = [Entry::new(0x6041, 0, 16), Entry::new(0x6064, 0, 32)];
        for (a, v) in pdo::configuration(
            Direction::Transmit,
            0,
            0x185,
            pdo::Transmission::OnSync,
            &entries,
        ) {
            assert_eq!(od.write(a, &v), Ok(()), "{a}");
        }
        assert_eq!(od.get_number(Address::new(0x1A00, 0)), Some(2));
        // Unmappable, unknown, too long.
        put(&mut od, Address::new(0x1800, 1), 0x8000_0185, 4).unwrap();
        put(&mut od, Address::new(0x1A00, 0), 0, 1).unwrap();
        put(&mut od, Address::new(0x1A00, 1), 0x6060_0008, 4).unwrap();
        assert_eq!(
            put(&mut od, Address::new(0x1A00, 0), 1, 1),
            Err(AbortCode::NOT_MAPPABLE)
        );
        put(&mut od, Address::new(0x1A00, 1), 0x2222_0010, 4).unwrap();
        assert_eq!(
            put(&mut od, Address::new(0x1A00, 0), 1, 1),
            Err(AbortCode::NO_OBJECT)
        );
        for k in 1..=3u8 {
            put(&mut od, Address::new(0x1A00, k), 0x6064_0020, 4).unwrap();
        }
        assert_eq!(
            put(&mut od, Address::new(0x1A00, 0), 3, 1),
            Err(AbortCode::PDO_TOO_LONG)
        );
        assert_eq!(
            put(&mut od, Address::new(0x1A00, 1), 0x6064_0010, 4),
            Ok(())
        );
        assert_eq!(
            put(&mut od, Address::new(0x1A00, 0), 1, 1),
            Err(AbortCode::NOT_MAPPABLE),
            "16 bits of a 32-bit object"
        );
    }

    #[test]
    fn the_eds_lists_every_object_in_its_area() {
        let od = dictionary();
        let eds = od.to_eds(&DeviceInfo {
            file_name: "t.eds".into(),
            description: "test".into(),
            vendor_name: "Thera".into(),
            vendor_number: 0,
            product_name: "test".into(),
            product_number: 1,
            revision_number: 1,
            bitrates_kbit: vec![1000],
        });
        assert!(
            eds.contains("[MandatoryObjects]\nSupportedObjects=1\n1=0x1000\n"),
            "{eds}"
        );
        assert!(
            eds.contains(
                "[OptionalObjects]\nSupportedObjects=5\n1=0x1800\n2=0x1A00\n3=0x6041\n4=0x6060\n5=0x6064\n"
            ),
            "{eds}"
        );
        assert!(eds.contains("[1800sub1]\nParameterName=COB-ID used by TPDO\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nDefaultValue=$NODEID+0x180\n"), "{eds}");
        assert!(eds.contains("NrOfTXPDO=1\n"), "{eds}");
    }
}
