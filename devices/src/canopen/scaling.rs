//! Drive units and the device's SI units, from the rig's numbers:
//!
//! - joint angle, deg = zero + sign · 360 · counts / (counts per rev · gear ratio);
//! - joint torque, Nm = sign · gear ratio · rated torque · per mille / 1000
//!   (0x6071 and 0x6077 are per mille of the motor's rated torque, 0x6076);
//! - an input's value = offset + scale · raw.
//!
//! Going the other way rounds to the drive's resolution and saturates at
//! its range: that rounding is what the CANopen path adds to a session.

use std::collections::BTreeMap;

use thera_engine::device::DeviceError;
use thera_engine::rig::{CanopenDevice, Drive, Input};

use super::{Map, Source};

/// The scaling of one device's drives and inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct Scaling {
    /// The drives, in the map's order.
    pub drives: Vec<(&'static str, Drive)>,
    /// The inputs, by sensor index.
    pub inputs: BTreeMap<usize, Input>,
}

impl Scaling {
    /// The rig's numbers for `map`: every drive and every input the map
    /// needs, and nothing it does not.
    pub fn new(map: &Map, device: &CanopenDevice) -> Result<Scaling, DeviceError> {
        let mut drives = Vec::new();
        for d in map.drives {
            let Some(drive) = device.drives.get(*d) else {
                return Err(DeviceError::Refused(format!(
                    "drives.{d}: the rig does not describe the drive `{d}` (its drives: {})",
                    map.drives.join(", ")
                )));
            };
            drives.push((*d, *drive));
        }
        if let Some(extra) = device
            .drives
            .keys()
            .find(|k| !map.drives.contains(&k.as_str()))
        {
            return Err(DeviceError::Refused(format!(
                "drives.{extra}: no such drive; the device's drives are {}",
                map.drives.join(", ")
            )));
        }
        let mut inputs = BTreeMap::new();
        let wanted: Vec<&str> = map
            .sensors
            .iter()
            .filter(|(_, s)| *s == Source::Input)
            .map(|(n, _)| *n)
            .collect();
        for (i, (name, source)) in map.sensors.iter().enumerate() {
            if *source == Source::Input {
                let Some(input) = device.inputs.get(*name) else {
                    return Err(DeviceError::Refused(format!(
                        "inputs.{name}: the rig does not say where the sensor `{name}` is read (its inputs: {})",
                        wanted.join(", ")
                    )));
                };
                inputs.insert(i, *input);
            }
        }
        if let Some(extra) = device.inputs.keys().find(|k| !wanted.contains(&k.as_str())) {
            return Err(DeviceError::Refused(format!(
                "inputs.{extra}: no such input; the device reads {} from inputs",
                wanted.join(", ")
            )));
        }
        let mut seen = BTreeMap::new();
        for (i, input) in &inputs {
            if let Some(other) = seen.insert((input.node, input.input), *i) {
                return Err(DeviceError::Refused(format!(
                    "inputs.{}: node {} input {} is already inputs.{}",
                    map.sensors[*i].0, input.node, input.input, map.sensors[other].0
                )));
            }
        }
        Ok(Scaling { drives, inputs })
    }

    /// The drive named `name`.
    pub fn drive(&self, name: &str) -> Option<&Drive> {
        self.drives.iter().find(|(n, _)| *n == name).map(|(_, d)| d)
    }
}

/// Counts per joint degree of `d`.
fn counts_per_deg(d: &Drive) -> f64 {
    d.counts_per_rev * d.gear_ratio / 360.0
}

/// The joint angle, deg, at `counts`.
pub fn angle_deg(d: &Drive, counts: i32) -> f64 {
    d.zero + d.sign * f64::from(counts) / counts_per_deg(d)
}

/// The counts at joint angle `deg` (rounded, saturated).
pub fn counts(d: &Drive, deg: f64) -> i32 {
    round_to_i32((deg - d.zero) * d.sign * counts_per_deg(d))
}

/// Joint torque, Nm, of `per_mille` of the motor's rated torque.
pub fn torque_nm(d: &Drive, per_mille: i16) -> f64 {
    d.sign * d.gear_ratio * d.rated_torque_nm * f64::from(per_mille) / 1000.0
}

/// Per mille of rated torque for joint torque `nm` (rounded, saturated).
pub fn per_mille(d: &Drive, nm: f64) -> i16 {
    let v = (nm * d.sign / (d.gear_ratio * d.rated_torque_nm) * 1000.0).round();
    if v.is_nan() {
        0
    } else {
        v.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }
}

/// An input's value from its raw reading.
pub fn input_value(i: &Input, raw: i32) -> f64 {
    i.offset + i.scale * f64::from(raw)
}

/// An input's raw reading for `value` (rounded, saturated).
pub fn input_raw(i: &Input, value: f64) -> i32 {
    round_to_i32((value - i.offset) / i.scale)
}

fn round_to_i32(v: f64) -> i32 {
    let r = v.round();
    if r.is_nan() {
        0
    } else {
        r.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive() -> Drive {
        Drive {
            node: 2,
            counts_per_rev: 4096.0,
            gear_ratio: 100.0,
            sign: -1.0,
            rated_torque_nm: 0.4,
            zero: 10.0,
        }
    }

    #[test]
    fn units_go_both_ways_to_the_drive_s_resolution() {
        let d = drive();
        for deg in [-5.0, 0.0, 10.0, 37.25, 120.0] {
            let c = counts(&d, deg);
            assert!(
                (angle_deg(&d, c) - deg).abs() <= 0.5 / counts_per_deg(&d) + 1e-12,
                "{deg}"
            );
        }
        assert_eq!(counts(&d, 10.0), 0, "the zero");
        assert!(counts(&d, 11.0) < 0, "the sign");
        // 1 per mille is 0.04 Nm at the joint.
        assert_eq!(per_mille(&d, -0.04), 1);
        assert!((torque_nm(&d, 1) + 0.04).abs() < 1e-12);
        assert_eq!(per_mille(&d, 1e9), i16::MIN, "saturated");
        assert_eq!(per_mille(&d, f64::NAN), 0);
        let i = Input {
            node: 2,
            input: 1,
            scale: 0.001,
            offset: -1.0,
        };
        assert_eq!(input_raw(&i, 2.5), 3500);
        assert!((input_value(&i, 3500) - 2.5).abs() < 1e-12);
    }
}
