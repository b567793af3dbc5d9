//! The PDO layout of a device on CANopen, computed from its kind's map and
//! the rig's scaling: which value each node's cyclic TPDOs carry, which
//! target each drive's RPDO takes, and how drives share RPDOs (see the
//! table in `plant.rs`).

use thera_canopen::drive::obj;
use thera_canopen::pdo::{self, Direction, Entry};
use thera_engine::device::DeviceError;

use super::scaling::Scaling;
use super::{Map, Target};

/// Auxiliary inputs a drive's TPDOs carry: one beside the position, two
/// each in TPDO2 and TPDO3.
pub const DRIVE_INPUTS: usize = 5;
/// Analogue inputs an I/O node's four TPDOs carry.
pub const IO_INPUTS: usize = 16;

/// What one value of a cyclic TPDO is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Field {
    /// The drive's position actual value.
    Position,
    /// Sensor `sensor`, from an input (16 bits when on an I/O node).
    Input {
        /// The sensor's index.
        sensor: usize,
    },
}

/// The PDOs of one node: a drive, or a CiA 401 I/O node.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct NodeLayout {
    /// The node.
    pub node: u8,
    /// The drive's index in the scaling (none: an I/O node).
    pub drive: Option<usize>,
    /// The drive's target, and the actuator it comes from.
    pub target: Option<(Target, usize)>,
    /// RPDO1 (empty for an I/O node).
    pub rpdo: Vec<Entry>,
    /// The cyclic TPDOs, each with what its values are.
    pub tpdos: Vec<(Vec<Entry>, Vec<Field>)>,
    /// Sensors read from this node's inputs: (sensor index, input).
    pub inputs: Vec<(usize, u8)>,
}

impl NodeLayout {
    /// The node is an I/O node.
    pub fn is_io(&self) -> bool {
        self.drive.is_none()
    }

    /// The node's own producer heartbeat time, ms: its drive's, else the
    /// device's `device_ms`.
    pub fn heartbeat_ms(&self, scaling: &Scaling, device_ms: u16) -> u16 {
        self.drive
            .map_or(device_ms, |k| scaling.drives[k].2.heartbeat_ms)
    }
}

/// The PDO layout of every node of `scaling` (each drive, then each I/O
/// node its inputs name), checked against `map`.
pub(super) fn layout(map: &Map, scaling: &Scaling) -> Result<Vec<NodeLayout>, DeviceError> {
    let inputs_of = |node: u8| -> Vec<(usize, u8)> {
        let mut v: Vec<(usize, u8)> = scaling
            .inputs
            .iter()
            .filter(|(_, i)| i.node == node)
            .map(|(s, i)| (*s, i.input))
            .collect();
        v.sort_by_key(|(_, i)| *i);
        v
    };
    let mut out = Vec::new();
    for (k, (name, _, d)) in scaling.drives.iter().enumerate() {
        let targets: Vec<(Target, usize)> = map
            .actuators
            .iter()
            .enumerate()
            .filter(|(_, (_, t))| t.drive() == *name)
            .map(|(a, (_, t))| (*t, a))
            .collect();
        if targets.len() != 1 {
            return Err(DeviceError::Refused(format!(
                "the CANopen map gives the drive `{name}` {} targets; each drive takes one",
                targets.len()
            )));
        }
        let target = targets[0];
        let inputs = inputs_of(d.node);
        if inputs.len() > DRIVE_INPUTS {
            return Err(DeviceError::Refused(format!(
                "drives.{name}: {} inputs on node {}; its TPDOs carry at most {DRIVE_INPUTS} beside the position",
                inputs.len(),
                d.node
            )));
        }
        let aux = |(s, i): &(usize, u8)| {
            (
                Entry::new(obj::AUX_INPUTS, *i, 32),
                Field::Input { sensor: *s },
            )
        };
        let mut first = vec![(Entry::new(obj::POSITION_ACTUAL, 0, 32), Field::Position)];
        first.extend(inputs.first().map(aux));
        let mut tpdos = vec![first];
        if inputs.len() > 1 {
            for pair in inputs[1..].chunks(2) {
                tpdos.push(pair.iter().map(aux).collect());
            }
        }
        out.push(NodeLayout {
            node: d.node,
            drive: Some(k),
            target: Some(target),
            rpdo: vec![match target.0 {
                Target::Effort { .. } => Entry::new(obj::TARGET_TORQUE, 0, 16),
                Target::Position { .. } => Entry::new(obj::TARGET_POSITION, 0, 32),
            }],
            tpdos: tpdos.into_iter().map(|t| t.into_iter().unzip()).collect(),
            inputs,
        });
    }
    let mut io_nodes: Vec<u8> = scaling
        .inputs
        .values()
        .map(|i| i.node)
        .filter(|n| !scaling.drive_nodes().any(|d| d == *n))
        .collect();
    io_nodes.sort_unstable();
    io_nodes.dedup();
    for node in io_nodes {
        let inputs = inputs_of(node);
        if inputs.len() > IO_INPUTS {
            return Err(DeviceError::Refused(format!(
                "inputs: {} inputs on I/O node {node}; its four TPDOs carry at most {IO_INPUTS}",
                inputs.len()
            )));
        }
        let tpdos = inputs
            .chunks(4)
            .map(|group| {
                group
                    .iter()
                    .map(|(s, i)| {
                        (
                            Entry::new(obj::ANALOGUE_INPUTS, *i, 16),
                            Field::Input { sensor: *s },
                        )
                    })
                    .unzip()
            })
            .collect();
        out.push(NodeLayout {
            node,
            drive: None,
            target: None,
            rpdo: Vec::new(),
            tpdos,
            inputs,
        });
    }
    Ok(out)
}

/// Drives that receive one RPDO together: its COB-ID (the first
/// member's RPDO1), and the members' layouts in the order of their bytes.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RpdoGroup {
    /// The COB-ID the members receive.
    pub cob: u32,
    /// Layout indexes, in byte order.
    pub members: Vec<usize>,
}

/// The drives' targets packed into as few RPDOs as eight bytes allow, in
/// the drives' order.
pub(super) fn rpdo_groups(layouts: &[NodeLayout]) -> Vec<RpdoGroup> {
    let mut groups: Vec<(u32, RpdoGroup)> = Vec::new();
    for (k, l) in layouts.iter().enumerate() {
        if l.is_io() {
            continue;
        }
        let bits = pdo::bits(&l.rpdo);
        match groups.last_mut() {
            Some((used, g)) if *used + bits <= 64 => {
                *used += bits;
                g.members.push(k);
            }
            _ => groups.push((
                bits,
                RpdoGroup {
                    cob: Direction::Receive.default_cob_id(0, l.node),
                    members: vec![k],
                },
            )),
        }
    }
    groups.into_iter().map(|(_, g)| g).collect()
}

/// Member `k`'s mapping of its group's RPDO: its own target, the others'
/// bytes as dummies.
pub(super) fn member_mapping(g: &RpdoGroup, layouts: &[NodeLayout], k: usize) -> Vec<Entry> {
    g.members
        .iter()
        .flat_map(|m| {
            layouts[*m].rpdo.iter().map(move |e| {
                if *m == k {
                    *e
                } else {
                    Entry::dummy(e.bits).unwrap_or(*e)
                }
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive(node: u8, bits: u8) -> NodeLayout {
        let index = if bits == 16 {
            obj::TARGET_TORQUE
        } else {
            obj::TARGET_POSITION
        };
        NodeLayout {
            node,
            drive: Some(0),
            target: None,
            rpdo: vec![Entry::new(index, 0, bits)],
            tpdos: Vec::new(),
            inputs: Vec::new(),
        }
    }

    #[test]
    fn targets_share_rpdos_up_to_eight_bytes_each_node_skipping_the_others() {
        // The ankle's four positions: two frames of two.
        let ankle: Vec<NodeLayout> = (4..8).map(|n| drive(n, 32)).collect();
        let g = rpdo_groups(&ankle);
        assert_eq!(g.len(), 2);
        assert_eq!((g[0].cob, g[0].members.clone()), (0x204, vec![0, 1]));
        assert_eq!((g[1].cob, g[1].members.clone()), (0x206, vec![2, 3]));
        assert_eq!(
            member_mapping(&g[0], &ankle, 1),
            vec![Entry::dummy(32).unwrap(), Entry::new(0x607A, 0, 32)]
        );
        // Torques and a position fill one frame; an I/O node takes none.
        let mut mixed = vec![drive(2, 16), drive(3, 32), drive(5, 16)];
        mixed.push(NodeLayout {
            drive: None,
            rpdo: Vec::new(),
            ..drive(9, 16)
        });
        let g = rpdo_groups(&mixed);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].members, vec![0, 1, 2]);
        assert_eq!(
            member_mapping(&g[0], &mixed, 2),
            vec![
                Entry::dummy(16).unwrap(),
                Entry::dummy(32).unwrap(),
                Entry::new(0x6071, 0, 16)
            ]
        );
    }
}
