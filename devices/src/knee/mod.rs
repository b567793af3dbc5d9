//! The `knee` device kind: the self-adjusting isostatic knee exoskeleton of
//! seed 002 (Cai, Bidaud, Hayward, Gosselin, Desailly). One actuated
//! flexion/extension axis (40 Nm, two-stage backdrivable 100:1 transmission),
//! five passive joints, a force/torque sensor at the end of the chain.
//!
//! Sign convention (clinical): knee angle in degrees, flexion positive,
//! 0 = full extension; torques positive in the flexion direction; the
//! interaction torque is the torque the orthosis applies to the shank.
//!
//! | file | what it holds |
//! |------|---------------|
//! | `mod.rs` | the device description: modes, parameters, channels, limits, stop |
//! | `controller.rs` | eq. (5) virtual spring driven by speed, zero-torque transparency (Figs. 11–13), Table II flexion assist, protective stop |
//! | `chain.rs` | the passive chain: det J(O) and the distance from singularity |
//! | `body.rs` | the simulated shank and foot, passive joint moment, voluntary effort, sensors |
//! | `carry.rs` | cos/sin and exp of joint angles advanced by the tick's step |

pub mod body;
pub mod carry;
pub mod chain;
pub mod controller;

use crate::canopen::{Axis, SafeEnd, Source, Target};
use thera_engine::device::{DeviceError, DeviceKind, DeviceParts, PlanNote};
use thera_engine::envelope::Envelope;
use thera_engine::patient::PatientProfile;
use thera_engine::spec::*;

/// A smooth sign, x/√(1 + x²): Coulomb friction without the discontinuity
/// at rest (the algebraic sigmoid, cheaper per tick than tanh). The
/// simulated transmission's friction and the controller's feed-forward of
/// it both use it.
pub fn smooth_sign(x: f64) -> f64 {
    x / (1.0 + x * x).sqrt()
}

/// Telemetry channel indexes.
pub mod ch {
    spec_indexes! {
        super::SPEC.channels, name;
        /// Knee angle, deg.
        ANGLE = 0;
        /// Angular velocity, deg/s.
        VELOCITY = 1;
        /// Interaction torque, Nm.
        TORQUE = 2;
        /// Position reference θ_ref, deg.
        REFERENCE = 3;
        /// Torque reference, Nm.
        TAU_REF = 4;
        /// Table II accumulated flexion displacement, deg.
        DISP_FLEX = 5;
        /// Assists triggered.
        ASSISTS = 6;
        /// Passive joint q2, deg.
        Q2 = 7;
        /// Passive slider q4, m.
        Q4 = 8;
        /// Passive joint q5, deg.
        Q5 = 9;
        /// det J(O), m².
        DET_J = 10;
        /// Distance from singularity, 1.
        SING_MARGIN = 11;
    }
}

/// Parameter indexes.
pub mod p {
    spec_indexes! {
        super::SPEC.params, name;
        /// Virtual spring stiffness K of eq. (5), Nm/deg.
        STIFFNESS = 0;
        /// Virtual damping of the speed-driven admittance, Nm·s/deg.
        DAMPING = 1;
        /// Speed limit of the position mode, deg/s.
        MAX_VELOCITY = 2;
        /// Table II threshold_flexion, deg.
        FLEX_THRESHOLD = 3;
        /// Table II ε, deg/s.
        FLEX_EPSILON = 4;
        /// Table II θ_max-flexion, deg.
        FLEX_MAX_ANGLE = 5;
        /// Table II τ_flex (peak of the triangle), Nm.
        FLEX_TORQUE = 6;
        /// Duration of the triangular torque reference, s.
        FLEX_DURATION = 7;
    }
}

/// Limit indexes (into `SPEC.limits`).
pub mod limit {
    spec_indexes! {
        super::SPEC.limits, channel;
        /// Knee angle, deg.
        ANGLE = 0;
        /// Angular velocity, deg/s.
        VELOCITY = 1;
        /// Interaction torque, Nm.
        TORQUE = 2;
    }
}

/// Mode indexes.
pub mod mode {
    spec_indexes! {
        super::SPEC.modes, name;
        /// The limb held where it is, yielding slowly to its own load (the
        /// safe state; the mode at session start).
        HOLD = 0;
        /// Zero interaction torque.
        TRANSPARENT = 1;
        /// Eq. (5) virtual spring to θ_ref.
        POSITION = 2;
        /// Transparent plus the Table II flexion assist.
        ASSIST = 3;
    }
}

/// Hardware velocity saturation of the actuated axis, deg/s. Fig. 15 shows
/// the orthosis' rotational velocity saturating during assisted walking; the
/// paper gives no figure, so this is our documented estimate for a 100:1
/// transmission behind a brushless motor (about 4,000 rpm at the motor).
pub const VELOCITY_SATURATION: f64 = 150.0;

/// Speed below which the knee counts as at rest in its safe state, deg/s:
/// the hold's yield (2 deg/s) and five standard deviations of the filtered
/// velocity's noise at rest (1.2 deg/s, measured on the simulated
/// potentiometer of 0.01 deg), so that a knee at rest is not missed for noise.
pub const REST_SPEED: f64 = 8.0;

/// Motor torque the safe state (the hold) may use once at rest, Nm: above
/// the gravity moment of a 70 kg adult's shank and foot (4.3 kg at 0.25 m,
/// 10.5 Nm; Winter 2009), well below the 40 Nm motor.
pub const HOLD_TORQUE: f64 = 15.0;

/// Fastest the hold yields to the limb's own load, deg/s.
pub const YIELD_SPEED: f64 = 2.0;

/// The park (the lowering to rest before a plant that cannot hold the
/// shank lets it go): fastest it lowers, deg/s.
pub const PARK_SPEED: f64 = 10.0;

/// The park: lowering speed per Nm of the limb's load, deg/s per Nm (the
/// speed saturates at [`PARK_SPEED`] from 5 Nm of load on, and falls to
/// zero where the load vanishes: where the shank hangs).
pub const PARK_ADMITTANCE: f64 = 2.0;

/// The park's rest: the most the motor may carry, Nm (gravity and the
/// joint hold the rest).
pub const PARK_LOAD: f64 = 1.5;

/// The park's rest: the fastest the knee may move, deg/s (the filtered
/// velocity's noise at rest is 1.2 deg/s).
pub const PARK_REST_SPEED: f64 = 4.0;

/// Margin kept inside the angle envelope by `move_to` targets, deg.
pub const TARGET_MARGIN: f64 = 1.0;

/// The knee's static description.
pub static SPEC: DeviceSpec = DeviceSpec {
    kind: "knee",
    doc: "knee orthosis, one actuated flexion/extension axis (seed 002, Cai et al.)",
    control_rate_hz: 1000.0,
    modes: &[
        ModeSpec {
            name: "hold",
            doc: "the limb held where it is: a velocity loop brings the knee to rest and then yields to the limb's own load at most 2 deg/s up to 15 Nm, quickly beyond, so a gravity-loaded shank is lowered slowly, never dropped, and a push is given way to; the mode at session start, until the protocol sets another",
        },
        ModeSpec {
            name: "transparent",
            doc: "torque control with zero reference: the interaction torque is minimised (Figs. 11-13)",
        },
        ModeSpec {
            name: "position",
            doc: "virtual spring of eq. (5), tau = -K (theta - theta_ref), driven by speed as in the paper; move_to ramps theta_ref",
        },
        ModeSpec {
            name: "assist",
            doc: "transparent plus the flexion detection and triangular torque reference of Table II",
        },
    ],
    params: &[
        ParamSpec {
            name: "stiffness",
            unit: "Nm/deg",
            min: 0.05,
            max: 2.0,
            default: 0.5,
            live: true,
            doc: "K of eq. (5); the paper used 0.5 Nm/deg",
        },
        ParamSpec {
            name: "damping",
            unit: "Nm*s/deg",
            min: 0.02,
            max: 1.0,
            default: 0.1,
            live: true,
            doc: "virtual damping of the speed-driven spring: speed command = (tau_spring - tau_measured) / damping; 0.1 gives a 0.2 s time constant with K = 0.5",
        },
        ParamSpec {
            name: "max_velocity",
            unit: "deg/s",
            min: 1.0,
            max: VELOCITY_SATURATION,
            default: 30.0,
            live: true,
            doc: "speed limit of position mode: it limits the speed the speed-driven spring commands and the move_to ramp, not the limb, which a load can carry briefly past it (about 20 % under a seated shank's weight); the supervisor's velocity envelope is what protects (hardware saturation 150 deg/s, Fig. 15)",
        },
        ParamSpec {
            name: "flex_threshold",
            unit: "deg",
            min: 0.5,
            max: 60.0,
            default: 5.0,
            live: true,
            doc: "Table II threshold_flexion: flexion displacement before the assist starts",
        },
        ParamSpec {
            name: "flex_epsilon",
            unit: "deg/s",
            min: 0.0,
            max: 100.0,
            default: 20.0,
            live: true,
            doc: "Table II epsilon: minimum flexion speed for the assist",
        },
        ParamSpec {
            name: "flex_max_angle",
            unit: "deg",
            min: 5.0,
            max: 120.0,
            default: 60.0,
            live: true,
            doc: "Table II theta_max-flexion: no assist beyond this flexion",
        },
        ParamSpec {
            name: "flex_torque",
            unit: "Nm",
            min: 0.0,
            max: 20.0,
            default: 6.0,
            live: true,
            doc: "Table II tau_flex: peak of the triangular assist torque",
        },
        ParamSpec {
            name: "flex_duration",
            unit: "s",
            min: 0.05,
            max: 1.0,
            default: 0.25,
            live: true,
            doc: "duration of the triangular torque reference",
        },
    ],
    channels: &[
        ChannelSpec { name: "angle", unit: "deg", decimals: 3, doc: "knee flexion angle from the axis potentiometer; flexion +, 0 = full extension" },
        ChannelSpec { name: "velocity", unit: "deg/s", decimals: 2, doc: "filtered angular velocity (20 Hz low-pass of the differentiated angle); flexion +" },
        ChannelSpec { name: "torque", unit: "Nm", decimals: 3, doc: "interaction torque the orthosis applies to the shank (force/torque sensor); flexion +" },
        ChannelSpec { name: "reference", unit: "deg", decimals: 3, doc: "position reference theta_ref of eq. (5) in position mode; in the other modes, which control torque or speed, the measured angle" },
        ChannelSpec { name: "tau_ref", unit: "Nm", decimals: 3, doc: "torque reference: spring torque of eq. (5) in position mode (at rest, the joint's resistance beyond the load carried when the mode was entered), Table II assist torque in assist mode" },
        ChannelSpec { name: "disp_flex", unit: "deg", decimals: 2, doc: "Table II Disp_flex, flexion accumulated since the last flexion onset" },
        ChannelSpec { name: "assists", unit: "1", decimals: 0, doc: "flexion assists triggered so far" },
        ChannelSpec { name: "q2", unit: "deg", decimals: 2, doc: "passive joint q2 (about the tibia axis)" },
        ChannelSpec { name: "q4", unit: "m", decimals: 4, doc: "passive slider q4" },
        ChannelSpec { name: "q5", unit: "deg", decimals: 2, doc: "passive joint q5" },
        ChannelSpec { name: "det_j", unit: "m2", decimals: 5, doc: "det J(O) = -q4 C(q2) (-q4 S(q5) + x_H C(q5) + x_B), section IV-A" },
        ChannelSpec { name: "sing_margin", unit: "1", decimals: 3, doc: "distance from singularity: 1 nominal, 0 singular" },
    ],
    limits: &[
        LimitSpec { channel: "angle", kind: LimitKind::Position, hw_min: -5.0, hw_max: 120.0, doc: "supervised range of the actuated axis; its elastic mechanical end stops are 3 deg beyond, at -8 and 123 deg (our design figures)" },
        LimitSpec { channel: "velocity", kind: LimitKind::Speed, hw_min: -350.0, hw_max: 350.0, doc: "the leg may backdrive the orthosis beyond its 150 deg/s motor saturation up to swing-phase knee speeds (our design figure)" },
        LimitSpec { channel: "torque", kind: LimitKind::Load, hw_min: -45.0, hw_max: 45.0, doc: "force/torque sensor range, above the 40 Nm motor torque" },
    ],
    actuators: &[ActuatorSpec {
        name: "motor_torque",
        unit: "Nm",
        max: 40.0,
        doc: "joint-side torque: 40 Nm (brushless motor, 100:1 two-stage transmission)",
    }],
    primitives: &[PrimitiveSpec {
        name: "move_to",
        args: &["target_deg", "duration_s"],
        modes: &["position"],
        doc: "ramp theta_ref linearly to target over duration (slower if max_velocity requires); blocks until done",
        tracking: &[("reference", "angle")],
        tolerance: 2.0,
        speed_param: Some("max_velocity"),
    }],
    stop: StopSpec {
        doc: "the hold mode: the velocity loop brakes the knee to rest (up to the motor torque and the torque envelope), then yields to the limb's own load at most 2 deg/s up to 15 Nm (a shank's weight) and gives way quickly beyond (10 deg/s per Nm): a seated shank is lowered slowly towards where it hangs, never dropped, and a patient pushing against the knee is not fought",
        bound_s: 0.3,
        settle_s: 0.2,
        rest: &[
            RestSpec { channel: "velocity", max: REST_SPEED },
            RestSpec { channel: "motor_torque", max: HOLD_TORQUE },
        ],
        park: Some(ParkSpec {
            doc: "where the rig's hold cannot keep the shank (dynamic braking, or none), the knee is lowered to where it hangs before the drive lets it go: the velocity loop yields to the limb's load at 2 deg/s per Nm, at most 10 deg/s, within the angle envelope, until the motor carries at most 1.5 Nm and the knee moves at most 4 deg/s for 0.5 s (seated: about 90 deg of flexion; standing: full extension); within 30 s, or the session ends stop_not_safe",
            bound_s: 30.0,
            settle_s: 0.5,
            rest: &[
                RestSpec { channel: "velocity", max: PARK_REST_SPEED },
                RestSpec { channel: "motor_torque", max: PARK_LOAD },
            ],
        }),
    },
    monitor: &["angle", "torque", "velocity", "motor_torque"],
};

/// The knee's script-side checks.
#[derive(Debug)]
pub struct KneeKind;

/// The registered knee kind.
pub static KNEE: KneeKind = KneeKind;

impl DeviceKind for KneeKind {
    fn spec(&self) -> &'static DeviceSpec {
        &SPEC
    }

    fn plan_primitive(
        &self,
        _primitive: usize,
        args: &mut [f64],
        params: &[f64],
        telemetry: &[f64],
        envelope: &Envelope,
    ) -> Result<Vec<PlanNote>, DeviceError> {
        let mut notes = Vec::new();
        if args[1] < 0.0 {
            return Err(DeviceError::Refused(format!(
                "duration_s must be >= 0, got {}",
                args[1]
            )));
        }
        crate::plan::clamp_target(
            envelope,
            0,
            TARGET_MARGIN,
            &mut args[0],
            ("target", "angle", "deg"),
            &mut notes,
        );
        let dist = (args[0] - telemetry[ch::REFERENCE]).abs();
        crate::plan::limit_speed(
            dist,
            &mut args[1],
            params[p::MAX_VELOCITY],
            ("max_velocity", "deg/s"),
            &mut notes,
        );
        Ok(notes)
    }

    fn primitive_duration(&self, _primitive: usize, args: &[f64]) -> f64 {
        args[1]
    }
}

/// The knee on CANopen: one drive (`motor`, cyclic synchronous torque)
/// whose position gives the knee angle; the interaction torque sensor and
/// the three passive-joint encoders are read by that drive's auxiliary
/// inputs and travel in its TPDOs.
pub static CANOPEN: crate::canopen::Map = crate::canopen::Map {
    drives: &[("motor", Axis::Rotary)],
    sensors: &[
        ("angle_deg", Source::Position { drive: "motor" }),
        ("torque_nm", Source::Input),
        ("q2_deg", Source::Input),
        ("q4_m", Source::Input),
        ("q5_deg", Source::Input),
    ],
    actuators: &[("motor_torque", Target::Effort { drive: "motor" })],
    end: SafeEnd::Released,
    gravity_load: Some("the shank and foot hang on the knee's drive: released mid-range, a seated shank falls towards 90 deg of flexion"),
    doc: "one CiA 402 drive in cyclic synchronous torque. RPDO1: target torque 0x6071 from motor_torque (1 per mille of rated torque times the gear ratio: 0.04 Nm at the joint with the shipped rig). TPDO1: position actual 0x6064 as the knee angle (0.0009 deg a count with 4096 counts and 100:1) and auxiliary input 1, the interaction torque from the strain-gauge amplifier, chosen over the drive's torque estimate 0x6077, which holds the motor's torque and not the leg's (it misses the friction and inertia of the harmonic drive and the limb's own torque); TPDO2-3: inputs 2-4, the passive joints' encoders (q2, q4, q5). Each SYNC applies the last command and samples what it did, as the simulated backend does, so the CANopen path adds only the drive's quantisation",
};

/// A knee orthosis on a simulated leg for `patient`.
pub fn build_simulated(patient: &PatientProfile, seed: u64) -> Result<DeviceParts, DeviceError> {
    let body = body::KneeBody::from_profile(patient, seed)?;
    Ok(DeviceParts {
        kind: &KNEE,
        controller: Box::new(controller::KneeController::new()),
        plant: Box::new(body),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limit_indexes_name_their_channels() {
        assert_eq!(SPEC.limits[limit::ANGLE].channel, "angle");
        assert_eq!(SPEC.limits[limit::VELOCITY].channel, "velocity");
        assert_eq!(SPEC.limits[limit::TORQUE].channel, "torque");
    }
}
