//! Drive units and the device's SI units, from the rig's numbers. With
//! `per_turn` = 360 deg for a rotary axis and 1 m for a linear one (whose
//! gear ratio is motor revolutions per metre):
//!
//! - position = zero + sign · per_turn · counts / (counts per rev · gear ratio);
//! - effort = sign · gear ratio · rated torque · per mille / 1000 for a
//!   joint torque, Nm, and the same times 2π for a force, N (an ideal
//!   transmission: F = 2π · τ · revolutions per metre); 0x6071 and 0x6077
//!   are per mille of the motor's rated torque, 0x6076;
//! - an input's value = offset + scale · raw.
//!
//! Going the other way rounds to the drive's resolution and saturates at
//! its range: that rounding is what the CANopen path adds to a session.

use std::collections::BTreeMap;

use thera_engine::device::DeviceError;
use thera_engine::rig::{CanopenDevice, Drive, Input};

use super::{Axis, Map, Source};

/// The scaling of one device's drives and inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct Scaling {
    /// The drives, in the map's order, with their axes.
    pub drives: Vec<(&'static str, Axis, Drive)>,
    /// The inputs, by sensor index.
    pub inputs: BTreeMap<usize, Input>,
}

impl Scaling {
    /// The rig's numbers for `map`: every drive and every input the map
    /// needs, and nothing it does not.
    pub fn new(map: &Map, device: &CanopenDevice) -> Result<Scaling, DeviceError> {
        let names: Vec<&str> = map.drives.iter().map(|(n, _)| *n).collect();
        let mut drives = Vec::new();
        for (d, axis) in map.drives {
            let Some(drive) = device.drives.get(*d) else {
                return Err(DeviceError::Refused(format!(
                    "drives.{d}: the rig does not describe the drive `{d}` (its drives: {})",
                    names.join(", ")
                )));
            };
            let wanted = match axis {
                Axis::Rotary => "zero_deg",
                Axis::Linear => "zero_m",
            };
            if let Some(key) = drive.zero_key.filter(|k| *k != wanted) {
                return Err(DeviceError::Refused(format!(
                    "drives.{d}.{key}: `{d}` is a {} axis, in {}; its zero is {wanted}",
                    match axis {
                        Axis::Rotary => "rotary",
                        Axis::Linear => "linear",
                    },
                    axis.unit()
                )));
            }
            drives.push((*d, *axis, *drive));
        }
        if let Some(extra) = device.drives.keys().find(|k| !names.contains(&k.as_str())) {
            return Err(DeviceError::Refused(format!(
                "drives.{extra}: no such drive; the device's drives are {}",
                names.join(", ")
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

    /// The drive named `name`, with its axis.
    pub fn drive(&self, name: &str) -> Option<(Axis, &Drive)> {
        self.drives
            .iter()
            .find(|(n, _, _)| *n == name)
            .map(|(_, a, d)| (*a, d))
    }

    /// The node of each drive.
    pub fn drive_nodes(&self) -> impl Iterator<Item = u8> + '_ {
        self.drives.iter().map(|(_, _, d)| d.node)
    }
}

/// Position units per motor-side turn of the output: 360 deg, or 1 m.
fn per_turn(axis: Axis) -> f64 {
    match axis {
        Axis::Rotary => 360.0,
        Axis::Linear => 1.0,
    }
}

/// Counts per unit of position (deg, or m) of `d`.
fn counts_per_unit(d: &Drive, axis: Axis) -> f64 {
    d.counts_per_rev * d.gear_ratio / per_turn(axis)
}

/// Effort (Nm, or N) per unit of per mille.
fn effort_per_mille(d: &Drive, axis: Axis) -> f64 {
    let transmission = match axis {
        Axis::Rotary => 1.0,
        Axis::Linear => std::f64::consts::TAU,
    };
    d.gear_ratio * transmission * d.rated_torque_nm / 1000.0
}

/// The axis's position (deg, or m) at `counts`.
pub fn position(d: &Drive, axis: Axis, counts: i32) -> f64 {
    d.zero + d.sign * f64::from(counts) / counts_per_unit(d, axis)
}

/// The counts at position `p` (rounded, saturated).
pub fn counts(d: &Drive, axis: Axis, p: f64) -> i32 {
    round_to_i32((p - d.zero) * d.sign * counts_per_unit(d, axis))
}

/// The damping at the axis (Nm per deg/s, or N per m/s) of a damping of
/// `motor_nms` Nm·s/rad at the motor (dynamic braking's kt²/R): the motor
/// turns `gear_ratio × 2π / per turn` rad per unit of the axis, and its
/// torque reaches the axis times the gear ratio (a joint) or times `2π ×`
/// the gear ratio (a linear axis, in revolutions per metre).
pub fn damping(d: &Drive, axis: Axis, motor_nms: f64) -> f64 {
    let motor_rad_per_unit = d.gear_ratio * std::f64::consts::TAU / per_turn(axis);
    let effort_per_motor_nm = match axis {
        Axis::Rotary => d.gear_ratio,
        Axis::Linear => std::f64::consts::TAU * d.gear_ratio,
    };
    motor_nms * motor_rad_per_unit * effort_per_motor_nm
}

/// The most effort the motor's rated torque gives at the axis (Nm, or N).
pub fn rated_effort(d: &Drive, axis: Axis) -> f64 {
    effort_per_mille(d, axis) * 1000.0
}

/// The axis's effort (Nm, or N) of `per_mille` of the motor's rated torque.
pub fn effort(d: &Drive, axis: Axis, per_mille: i16) -> f64 {
    d.sign * effort_per_mille(d, axis) * f64::from(per_mille)
}

/// Per mille of rated torque for effort `e` (rounded, saturated).
pub fn per_mille(d: &Drive, axis: Axis, e: f64) -> i16 {
    let v = (e * d.sign / effort_per_mille(d, axis)).round();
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

/// An input's raw reading for `value` (rounded, saturated at 32 bits, or
/// at 16 for an analogue input of an I/O node).
pub fn input_raw(i: &Input, value: f64, bits16: bool) -> i32 {
    let raw = round_to_i32((value - i.offset) / i.scale);
    if bits16 {
        raw.clamp(i32::from(i16::MIN), i32::from(i16::MAX))
    } else {
        raw
    }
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
            zero_key: Some("zero_deg"),
            heartbeat_ms: 100,
            hold: thera_engine::rig::Hold::None,
            vendor_id: None,
            product_code: None,
        }
    }

    #[test]
    fn a_motor_s_damping_reaches_the_axis_through_the_gear_twice() {
        // 0.003 Nm·s/rad at the motor through 100:1: 30 Nm·s/rad at the
        // joint, 0.5236 Nm per deg/s.
        let d = drive();
        let want = 0.003 * 100.0 * 100.0 * std::f64::consts::PI / 180.0;
        assert!((damping(&d, Axis::Rotary, 0.003) - want).abs() < 1e-12);
        // 100 revolutions a metre: 628 rad/m at the motor, 628 N per Nm.
        let lin = 0.003 * (std::f64::consts::TAU * 100.0).powi(2);
        assert!((damping(&d, Axis::Linear, 0.003) - lin).abs() < 1e-9);
        assert!((rated_effort(&d, Axis::Rotary) - 40.0).abs() < 1e-12);
    }

    #[test]
    fn units_go_both_ways_to_the_drive_s_resolution() {
        let d = drive();
        let r = Axis::Rotary;
        for deg in [-5.0, 0.0, 10.0, 37.25, 120.0] {
            let c = counts(&d, r, deg);
            assert!(
                (position(&d, r, c) - deg).abs() <= 0.5 / counts_per_unit(&d, r) + 1e-12,
                "{deg}"
            );
        }
        assert_eq!(counts(&d, r, 10.0), 0, "the zero");
        assert!(counts(&d, r, 11.0) < 0, "the sign");
        // 1 per mille is 0.04 Nm at the joint.
        assert_eq!(per_mille(&d, r, -0.04), 1);
        assert!((effort(&d, r, 1) + 0.04).abs() < 1e-12);
        assert_eq!(per_mille(&d, r, 1e9), i16::MIN, "saturated");
        assert_eq!(per_mille(&d, r, f64::NAN), 0);
        let i = Input {
            node: 2,
            input: 1,
            scale: 0.001,
            offset: -1.0,
        };
        assert_eq!(input_raw(&i, 2.5, false), 3500);
        assert!((input_value(&i, 3500) - 2.5).abs() < 1e-12);
        assert_eq!(
            input_raw(&i, 1e6, true),
            i32::from(i16::MAX),
            "16 bits saturate"
        );
    }

    #[test]
    fn a_linear_axis_is_in_metres_and_newtons() {
        // A ball screw of 10 mm lead (100 revolutions a metre), a 4096-count
        // encoder and a 0.3 Nm motor: 409,600 counts a metre, and 1000 per
        // mille is 2π · 100 · 0.3 = 188.5 N.
        let d = Drive {
            gear_ratio: 100.0,
            rated_torque_nm: 0.3,
            sign: 1.0,
            zero: 0.0,
            ..drive()
        };
        let l = Axis::Linear;
        assert_eq!(counts(&d, l, 0.01), 4096);
        assert!((position(&d, l, 409_600) - 1.0).abs() < 1e-12);
        assert!((effort(&d, l, 1000) - 188.495_559_215_387_6).abs() < 1e-9);
        assert_eq!(per_mille(&d, l, 188.5), 1000);
    }
}
