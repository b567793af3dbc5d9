//! The capacities of the fixed-size arrays the control path works in (no
//! allocation per tick): how many devices a session, and how many channels,
//! parameters, actuators, sensors, limits, notices and primitive arguments a
//! device may have. Every `MAX_*` of that kind lives here; the device
//! contract, the envelope, the supervisor and the recorder use them.

/// Most telemetry columns one device may publish (controller channels plus actuators).
pub const MAX_CHANNELS: usize = 32;
/// Most parameters one device may declare.
pub const MAX_PARAMS: usize = 24;
/// Most actuator outputs one device may have.
pub const MAX_ACTUATORS: usize = 4;
/// Most raw sensor values one plant may report.
pub const MAX_SENSORS: usize = 16;
/// Most arguments of a motion primitive.
pub const MAX_ARGS: usize = 4;
/// Most envelope limits one device may declare.
pub const MAX_LIMITS: usize = 12;
/// Most notices a controller may raise in one tick.
pub const MAX_NOTICES: usize = 4;
/// Most devices in one session.
pub const MAX_DEVICES: usize = 4;

use crate::spec::DeviceSpec;

/// Whether device kind `spec`, with a plant of `sensors` raw sensor values
/// (None: not built yet), fits the engine's arrays; otherwise which of its
/// counts is over which capacity. Checked when a session is prepared and
/// when its plants are built, before anything moves: a device is refused
/// with the numbers, never cut short on the control path (a limit the
/// supervisor would not check, a rest condition it would not wait for).
pub fn check_device(spec: &DeviceSpec, sensors: Option<usize>) -> Result<(), String> {
    let longest_primitive = spec.primitives.iter().map(|p| p.args.len()).max();
    let counts = [
        (
            "telemetry columns (channels and actuators)",
            spec.telemetry_len(),
            MAX_CHANNELS,
            "MAX_CHANNELS",
        ),
        ("parameters", spec.params.len(), MAX_PARAMS, "MAX_PARAMS"),
        (
            "actuators",
            spec.actuators.len(),
            MAX_ACTUATORS,
            "MAX_ACTUATORS",
        ),
        ("limits", spec.limits.len(), MAX_LIMITS, "MAX_LIMITS"),
        (
            "rest conditions of its stop",
            spec.stop.rest.len(),
            MAX_CHANNELS,
            "MAX_CHANNELS",
        ),
        (
            "arguments of a motion primitive",
            longest_primitive.unwrap_or(0),
            MAX_ARGS,
            "MAX_ARGS",
        ),
        (
            "sensor values of its plant",
            sensors.unwrap_or(0),
            MAX_SENSORS,
            "MAX_SENSORS",
        ),
    ];
    let over: Vec<String> = counts
        .iter()
        .filter(|(_, n, max, _)| n > max)
        .map(|(what, n, max, name)| format!("{n} {what}, where the engine holds {max} ({name})"))
        .collect();
    if over.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "device kind `{}` does not fit the engine: {}",
            spec.kind,
            over.join("; ")
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{ActuatorSpec, EMPTY_SPEC};

    #[test]
    fn a_device_over_a_capacity_is_refused_with_the_numbers() {
        assert_eq!(check_device(&EMPTY_SPEC, Some(MAX_SENSORS)), Ok(()));
        let a = ActuatorSpec {
            name: "a",
            unit: "N",
            max: 1.0,
            doc: "",
        };
        let five: &'static [ActuatorSpec] = Box::leak(Box::new([a; 5]));
        let spec = DeviceSpec {
            actuators: five,
            ..EMPTY_SPEC
        };
        let e = check_device(&spec, Some(MAX_SENSORS + 1)).unwrap_err();
        assert!(
            e.contains("5 actuators, where the engine holds 4 (MAX_ACTUATORS)")
                && e.contains(
                    "17 sensor values of its plant, where the engine holds 16 (MAX_SENSORS)"
                ),
            "{e}"
        );
    }
}
