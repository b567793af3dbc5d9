//! thera-devices: the device kinds Thera runs, one folder per kind, each with
//! its controller (the paper's control law), its kinematics and its simulated
//! body, plus the [`SimRegistry`] that the command line hands to the engine.
//!
//! | folder | kind | paper (shared/seeds) |
//! |--------|------|----------------------|
//! | `knee/` | `knee` | 002 — Cai, Bidaud, Hayward et al., self-adjusting isostatic knee exoskeleton |
//! | `moonwalker/` | `moonwalker` | 000 — Krut, Benoit, Dombre, Pierrot, MoonWalker bodyweight support |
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

/// The registry of every device kind, with simulated plants.
#[derive(Debug, Default, Clone, Copy)]
pub struct SimRegistry;

impl Registry for SimRegistry {
    fn kinds(&self) -> Vec<&'static dyn DeviceKind> {
        vec![
            &knee::KNEE,
            &balance::BALANCE,
            &moonwalker::MOONWALKER,
            &ankle::ANKLE,
        ]
    }

    fn build_simulated(
        &self,
        kind: &str,
        patient: &PatientProfile,
        seed: u64,
    ) -> Result<DeviceParts, DeviceError> {
        match kind {
            "knee" => knee::build_simulated(patient, seed),
            "balance" => balance::build_simulated(patient, seed),
            "moonwalker" => moonwalker::build_simulated(patient, seed),
            "ankle" => ankle::build_simulated(patient, seed),
            other => Err(DeviceError::UnknownKind {
                kind: other.to_string(),
                known: self
                    .kinds()
                    .iter()
                    .map(|k| k.spec().kind)
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }
}
