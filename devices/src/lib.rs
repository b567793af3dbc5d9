//! thera-devices: the device kinds Thera runs, one folder per kind, each with
//! its controller (the paper's control law), its kinematics and its simulated
//! body, plus the [`SimRegistry`] that the command line hands to the engine,
//! over [`DEVICES`], the one list of kinds (a new kind is one line there).
//!
//! | folder | kind | paper (shared/seeds) |
//! |--------|------|----------------------|
//! | `knee/` | `knee` | 002 — Cai, Bidaud, Hayward et al., self-adjusting isostatic knee exoskeleton |
//! | `moonwalker/` | `moonwalker` | 000 — Krut, Benoit, Dombre, Pierrot, MoonWalker bodyweight support |
//! | `canopen/` | — | the CANopen backend: a kind's map, the plant over a bus, the simulated drive nodes of the loopback bus |
//! | `end_stop.rs` | — | elastic mechanical end stops of the simulated bodies |
//! | `plan.rs` | — | helpers of `plan_primitive`: targets kept in the envelope, motions slowed to a limit |
//! | `ankle/` | `ankle` | 004 — Syrseloudis & Emiris, tripod with a yaw axis for the ankle |
//! | `balance/` | `balance` | 003 — Vallery, Bögel, O'Brien, Riener, feed-forward uprighting during gait |

/// Index constants into one list of a device's spec (channels, parameters,
/// modes, limits), each checked against the entry at its index when the
/// crate compiles: `ANGLE = 0` must index the entry named `angle`. A
/// constant out of step with its spec is a build error, not a controller
/// reading the wrong channel.
macro_rules! spec_indexes {
    ($list:expr, $field:ident; $( $(#[$doc:meta])* $name:ident = $idx:literal; )*) => {
        $( $(#[$doc])* pub const $name: usize = $idx; )*
        const _: () = {
            $( assert!(
                $crate::names_entry($list[$name].$field, stringify!($name)),
                concat!("index constant ", stringify!($name), " does not index the spec entry of its name"),
            ); )*
        };
    };
}

pub mod ankle;
pub mod balance;
pub mod canopen;
pub mod end_stop;
pub mod knee;
pub mod moonwalker;
pub mod plan;

/// Whether the spec entry `name` (lower case) is the one the index constant
/// `ident` (upper case) names: the same letters in the other case. For
/// `spec_indexes!`, in constant evaluation.
pub const fn names_entry(name: &str, ident: &str) -> bool {
    let (a, b) = (name.as_bytes(), ident.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i].to_ascii_lowercase() {
            return false;
        }
        i += 1;
    }
    true
}

/// Standard gravity, m/s² (every device model's one value).
pub const G: f64 = 9.81;

use thera_engine::device::{DeviceError, DeviceKind, DeviceParts, Registry};
use thera_engine::patient::PatientProfile;

/// Builds a device kind's simulated plant and controller for a patient and a seed.
pub type BuildSimulated = fn(&PatientProfile, u64) -> Result<DeviceParts, DeviceError>;

/// Every device kind, in the order `thera` lists them, with the builder of
/// its simulated plant and its CANopen map where it has one: a new device
/// kind adds its folder, its `pub mod` above and one line here.
pub const DEVICES: &[(&dyn DeviceKind, BuildSimulated, Option<&canopen::Map>)] = &[
    (&knee::KNEE, knee::build_simulated, Some(&knee::CANOPEN)),
    (
        &balance::BALANCE,
        balance::build_simulated,
        Some(&balance::CANOPEN),
    ),
    (
        &moonwalker::MOONWALKER,
        moonwalker::build_simulated,
        Some(&moonwalker::CANOPEN),
    ),
    (&ankle::ANKLE, ankle::build_simulated, Some(&ankle::CANOPEN)),
];

fn unknown(kind: &str) -> DeviceError {
    DeviceError::UnknownKind {
        kind: kind.to_string(),
        known: DEVICES
            .iter()
            .map(|(k, _, _)| k.spec().kind)
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// The registry of every device kind of [`DEVICES`], with simulated plants.
#[derive(Debug, Default, Clone, Copy)]
pub struct SimRegistry;

impl Registry for SimRegistry {
    fn kinds(&self) -> Vec<&'static dyn DeviceKind> {
        DEVICES.iter().map(|(kind, _, _)| *kind).collect()
    }

    fn build_simulated(
        &self,
        kind: &str,
        patient: &PatientProfile,
        seed: u64,
    ) -> Result<DeviceParts, DeviceError> {
        match DEVICES.iter().find(|(k, _, _)| k.spec().kind == kind) {
            Some((_, build, _)) => build(patient, seed),
            None => Err(unknown(kind)),
        }
    }

    fn build_canopen(
        &self,
        kind: &str,
        device: &thera_engine::rig::CanopenDevice,
        patient: &PatientProfile,
        seed: u64,
        control_rate_hz: f64,
    ) -> Result<DeviceParts, DeviceError> {
        let map = map_of(kind)?;
        let Some((_, build, _)) = DEVICES.iter().find(|(k, _, _)| k.spec().kind == kind) else {
            return Err(unknown(kind));
        };
        // The simulated body behind the simulated drive nodes (on a real
        // bus it is not used).
        let parts = build(patient, seed)?;
        canopen::build(
            parts.kind,
            parts.controller,
            map,
            device,
            parts.plant,
            control_rate_hz,
        )
    }

    fn check_canopen(
        &self,
        kind: &str,
        device: &thera_engine::rig::CanopenDevice,
        control_rate_hz: f64,
    ) -> Result<Option<&'static str>, DeviceError> {
        let map = map_of(kind)?;
        canopen::check(map, device, control_rate_hz)?;
        Ok(canopen::park_reason(
            map,
            device.drives.values().map(|d| d.hold),
        ))
    }
}

fn map_of(kind: &str) -> Result<&'static canopen::Map, DeviceError> {
    match DEVICES.iter().find(|(k, _, _)| k.spec().kind == kind) {
        Some((_, _, Some(map))) => Ok(map),
        Some((_, _, None)) => Err(DeviceError::Refused(format!(
            "the {kind} has no CANopen map yet: give it backend = \"simulated\" in the rig"
        ))),
        None => Err(unknown(kind)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The registry builds every kind it lists, by its own name, and names
    /// the kinds it has when asked for one it has not.
    #[test]
    fn the_registry_builds_every_kind_it_lists_and_refuses_others() {
        let patient = PatientProfile::default_patient();
        let kinds = SimRegistry.kinds();
        assert_eq!(kinds.len(), DEVICES.len());
        for (i, kind) in kinds.iter().enumerate() {
            let name = kind.spec().kind;
            assert!(
                kinds[..i].iter().all(|k| k.spec().kind != name),
                "{name} is listed once"
            );
            let parts = SimRegistry
                .build_simulated(name, &patient, 1)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(parts.plant.is_simulated(), "{name}");
        }
        match SimRegistry.build_simulated("wrist", &patient, 1) {
            Err(DeviceError::UnknownKind { kind, known }) => {
                assert_eq!(kind, "wrist");
                assert_eq!(known, "knee, balance, moonwalker, ankle");
            }
            other => panic!("expected UnknownKind, got {:?}", other.err()),
        }
    }
}
