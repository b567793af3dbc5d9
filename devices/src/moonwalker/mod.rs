//! The `moonwalker` device kind: the quasi-passive lower-limb exoskeleton of
//! seed 000 (Krut, Benoit, Dombre, Pierrot). A passive spring balancer pulls
//! the pelvis up with a constant force F_b; a beam actuated left and right
//! shares that force between two sticks running along the legs, following the
//! walker's foot pressures, so that the stance leg is unloaded and the swing
//! leg is free.
//!
//! Sign conventions: beam position x and ε positive to the right (ε = +1:
//! all of F_b on the right stick); η positive when the right foot carries
//! more; forces in N; the beam tilt positive when the right stick stands
//! higher.
//!
//! Pause (the monitor's `p`): the beam keeps following the feet — holding it
//! still could load a swing leg.
//!
//! | file | what it holds |
//! |------|---------------|
//! | `mod.rs` | the device description: modes, parameters, channels, limits, `calibrate`, stop |
//! | `model.rs` | eqs. (1)–(14): stick forces, actuator force and work, normalisation, filter, η, f(η), θ_d |
//! | `controller.rs` | the sensor chain every tick, calibration, the beam PID, energy, the protective stop |
//! | `walker.rs` | the simulated walker: gait cycle, heel and forefoot loads, FSR non-idealities, stairs |

pub mod controller;
pub mod model;
pub mod walker;

use crate::canopen::{Axis, SafeEnd, Source, Target};
use thera_engine::device::{DeviceError, DeviceKind, DeviceParts, PlanNote};
use thera_engine::envelope::Envelope;
use thera_engine::patient::PatientProfile;
use thera_engine::spec::*;

/// Half the beam length l, m (2l = 300 mm, §IV).
pub const HALF_BEAM_M: f64 = 0.15;
/// Margin kept from the beam's end stops by ε = ±1, m: eq. (13) maps ε = ±1
/// to θ_min/θ_max, which we place this far inside the mechanical travel.
pub const END_MARGIN_M: f64 = 0.003;
/// Radius of the pinion driving the rack, m (our estimate; the paper names
/// the Maxon EC-powermax 30 + GP 42C but not the pinion).
pub const PINION_M: f64 = 0.02;
/// The balancer's largest force, N: an 8 kgF spring balancer behind a ×4 hoist (§IV).
pub const BALANCER_MAX_N: f64 = 320.0;

/// Telemetry channel indexes.
pub mod ch {
    spec_indexes! {
        super::SPEC.channels, name;
        /// Filtered normalised pressures p̃̂_1..6 (left heel, left fore ×2, right heel, right fore ×2).
        P1 = 0;
        /// p_left, eq. (10).
        P_LEFT = 6;
        /// p_right, eq. (11).
        P_RIGHT = 7;
        /// η, eq. (12).
        ETA = 8;
        /// ε commanded.
        EPSILON = 9;
        /// θ_d, eq. (13), rad of the pinion.
        THETA_D = 10;
        /// Beam position reference, m.
        X_REF = 11;
        /// Beam position, m.
        X = 12;
        /// Beam velocity, m/s.
        V = 13;
        /// Beam tilt θ, deg.
        TILT = 14;
        /// Left stick force, N, eq. (4).
        F_LEFT = 15;
        /// Right stick force, N, eq. (4).
        F_RIGHT = 16;
        /// Balancer force F_b (load cell), N.
        F_B = 17;
        /// Static actuator force −F_b sin θ, eq. (4), N.
        F_A = 18;
        /// 1 once calibrated.
        CALIBRATED = 19;
        /// Net mechanical work of the actuator so far, J.
        WORK = 20;
    }
}

/// Parameter indexes.
pub mod p {
    spec_indexes! {
        super::SPEC.params, name;
        /// Step width τ of f(η), eq. (14).
        TAU = 0;
        /// Cut-off f0 of eq. (9), Hz.
        CUTOFF = 1;
        /// Beam PID proportional gain, N/m.
        KP = 2;
        /// Beam PID integral gain, N/(m·s).
        KI = 3;
        /// Beam PID derivative gain, N·s/m.
        KD = 4;
        /// Normalised foot pressure below which a foot counts as in swing.
        SWING_THRESHOLD = 5;
        /// Report segment: 0 level, 1 stairs up, 2 stairs down, 3 other.
        SEGMENT = 6;
    }
}

/// Mode indexes.
pub mod mode {
    spec_indexes! {
        super::SPEC.modes, name;
        /// Beam held at the centre: both sticks share F_b equally (the safe
        /// state, and the mode at session start).
        CENTER = 0;
        /// Actuator off.
        OFF = 1;
        /// Beam follows ε = f(η).
        SUPPORT = 2;
    }
}

/// The MoonWalker's static description.
pub static SPEC: DeviceSpec = DeviceSpec {
    kind: "moonwalker",
    doc: "bodyweight support by a force-sharing beam driven from foot pressure (seed 000, Krut et al.)",
    control_rate_hz: 1000.0,
    modes: &[
        ModeSpec { name: "center", doc: "beam held at the centre: each stick carries F_b/2 (the safe state; the mode at session start, until the protocol sets another)" },
        ModeSpec { name: "off", doc: "beam actuator off (the balancer still pulls; the beam is free)" },
        ModeSpec { name: "support", doc: "beam follows epsilon = f(eta) of eq. (14), theta_d of eq. (13), PID; needs calibrate() first" },
    ],
    params: &[
        ParamSpec { name: "tau", unit: "1", min: 0.0, max: 0.5, default: 0.15, live: true, doc: "width of the steps of f(eta) at both ends, eq. (14)" },
        ParamSpec { name: "cutoff", unit: "Hz", min: 0.5, max: 50.0, default: 8.0, live: true, doc: "cut-off f0 of the pressure low-pass, eq. (9)" },
        ParamSpec { name: "kp", unit: "N/m", min: 0.0, max: 20000.0, default: 6000.0, live: true, doc: "beam position PID: proportional gain" },
        ParamSpec { name: "ki", unit: "N/(m*s)", min: 0.0, max: 100000.0, default: 20000.0, live: true, doc: "beam position PID: integral gain" },
        ParamSpec { name: "kd", unit: "N*s/m", min: 0.0, max: 2000.0, default: 250.0, live: true, doc: "beam position PID: derivative gain" },
        ParamSpec { name: "swing_threshold", unit: "1", min: 0.01, max: 0.5, default: 0.08, live: true, doc: "a foot whose normalised pressure is below this is in swing (for the report)" },
        ParamSpec { name: "segment", unit: "1", min: 0.0, max: 3.0, default: 0.0, live: true, doc: "report bin for energy and unloading: 0 level, 1 stairs up, 2 stairs down, 3 other" },
    ],
    channels: &[
        ChannelSpec { name: "p1", unit: "1", decimals: 3, doc: "left heel, normalised (eq. 8) and filtered (eq. 9)" },
        ChannelSpec { name: "p2", unit: "1", decimals: 3, doc: "left forefoot (medial), normalised and filtered" },
        ChannelSpec { name: "p3", unit: "1", decimals: 3, doc: "left forefoot (lateral), normalised and filtered" },
        ChannelSpec { name: "p4", unit: "1", decimals: 3, doc: "right heel, normalised and filtered" },
        ChannelSpec { name: "p5", unit: "1", decimals: 3, doc: "right forefoot (medial), normalised and filtered" },
        ChannelSpec { name: "p6", unit: "1", decimals: 3, doc: "right forefoot (lateral), normalised and filtered" },
        ChannelSpec { name: "p_left", unit: "1", decimals: 3, doc: "left foot pressure, eq. (10)" },
        ChannelSpec { name: "p_right", unit: "1", decimals: 3, doc: "right foot pressure, eq. (11)" },
        ChannelSpec { name: "eta", unit: "1", decimals: 3, doc: "force repartition eta, eq. (12); held when both feet read nothing" },
        ChannelSpec { name: "epsilon", unit: "1", decimals: 3, doc: "normalised beam position commanded: f(eta) in support, 0 in center" },
        ChannelSpec { name: "theta_d", unit: "rad", decimals: 4, doc: "pinion angle reference, eq. (13)" },
        ChannelSpec { name: "x_ref", unit: "m", decimals: 4, doc: "beam position reference (pinion radius x theta_d)" },
        ChannelSpec { name: "x", unit: "m", decimals: 4, doc: "cart position on the beam from its centre (absolute encoder); right + (x = +l: all of F_b on the right stick)" },
        ChannelSpec { name: "v", unit: "m/s", decimals: 4, doc: "beam velocity (filtered differentiated position)" },
        ChannelSpec { name: "tilt", unit: "deg", decimals: 2, doc: "beam tilt theta; right stick higher +" },
        ChannelSpec { name: "f_left", unit: "N", decimals: 1, doc: "left stick force (1 - eps)/2 F_b, eq. (4), from the measured beam position" },
        ChannelSpec { name: "f_right", unit: "N", decimals: 1, doc: "right stick force (1 + eps)/2 F_b, eq. (4)" },
        ChannelSpec { name: "f_b", unit: "N", decimals: 1, doc: "balancer force (cable load cell)" },
        ChannelSpec { name: "f_a", unit: "N", decimals: 1, doc: "actuator force that holds the cart, F_b sin(theta) towards the higher end (magnitude of eq. 4)" },
        ChannelSpec { name: "calibrated", unit: "1", decimals: 0, doc: "1 once calibrate() has recorded every sensor's range" },
        ChannelSpec { name: "work", unit: "J", decimals: 2, doc: "net mechanical work of the beam actuator so far (integral of force x beam velocity, eq. 6)" },
    ],
    limits: &[
        LimitSpec { channel: "x", kind: LimitKind::Position, hw_min: -0.152, hw_max: 0.152, doc: "beam travel: 2l = 300 mm, end stops 2 mm beyond" },
        LimitSpec { channel: "v", kind: LimitKind::Speed, hw_min: -1.6, hw_max: 1.6, doc: "beam speed (our design figure for the rack and pinion; the reference moves at up to 1.2 m/s)" },
        LimitSpec { channel: "f_b", kind: LimitKind::Load, hw_min: -20.0, hw_max: BALANCER_MAX_N, doc: "balancer force: 8 kgF spring balancer x 4 hoist = 320 N (below -20 N the load cell is broken)" },
    ],
    actuators: &[ActuatorSpec {
        name: "beam_force",
        unit: "N",
        max: 400.0,
        doc: "beam actuator force: up to 400 N, above the balancer's 320 N (section IV)",
    }],
    primitives: &[PrimitiveSpec {
        name: "calibrate",
        args: &["duration_s"],
        modes: &["off", "center"],
        doc: "record each pressure sensor's minimum and maximum for duration_s while the walker shifts weight (eq. 8); blocks until done",
        tracking: &[],
        tolerance: 0.0,
        speed_param: None,
    }],
    stop: StopSpec {
        doc: "beam driven to the centre (each stick carries F_b/2, as for standing) and held there; the passive balancer keeps carrying the body weight throughout, so nothing drops. Actuator off if the beam position is not known (the safe state is then never confirmed)",
        bound_s: 0.6,
        settle_s: 0.2,
        rest: &[
            RestSpec { channel: "x", max: 0.005 },
            RestSpec { channel: "v", max: 0.05 },
        ],
        park: None,
    },
    monitor: &["eta", "x", "f_left", "beam_force"],
};

/// The MoonWalker's script-side checks.
#[derive(Debug)]
pub struct MoonWalkerKind;

/// The registered kind.
pub static MOONWALKER: MoonWalkerKind = MoonWalkerKind;

impl DeviceKind for MoonWalkerKind {
    fn spec(&self) -> &'static DeviceSpec {
        &SPEC
    }

    fn check_mode(&self, mode: usize, telemetry: &[f64]) -> Result<(), DeviceError> {
        if mode == mode::SUPPORT && telemetry[ch::CALIBRATED] < 0.5 {
            return Err(DeviceError::Refused(
                "support follows the foot pressures, which must be calibrated first: call calibrate(secs) (for example 10 s of weight shifting) in mode off or center, then switch to support".into(),
            ));
        }
        Ok(())
    }

    fn plan_primitive(
        &self,
        _primitive: usize,
        args: &mut [f64],
        _params: &[f64],
        _telemetry: &[f64],
        _envelope: &Envelope,
    ) -> Result<Vec<PlanNote>, DeviceError> {
        if !(2.0..=120.0).contains(&args[0]) {
            return Err(DeviceError::Refused(format!(
                "calibrate(duration_s): between 2 and 120 s, got {}",
                args[0]
            )));
        }
        Ok(Vec::new())
    }

    fn primitive_duration(&self, _primitive: usize, args: &[f64]) -> f64 {
        args[0]
    }
}

/// MoonWalker on CANopen (the doc is what `thera devices` shows).
pub static CANOPEN: crate::canopen::Map = crate::canopen::Map {
    drives: &[("beam", Axis::Linear)],
    sensors: &[
        ("fsr1_v", Source::Input),
        ("fsr2_v", Source::Input),
        ("fsr3_v", Source::Input),
        ("fsr4_v", Source::Input),
        ("fsr5_v", Source::Input),
        ("fsr6_v", Source::Input),
        ("beam_m", Source::Position { drive: "beam" }),
        ("tilt_rad", Source::Input),
        ("balancer_n", Source::Input),
    ],
    actuators: &[("beam_force", Target::Effort { drive: "beam" })],
    end: SafeEnd::Held,
    gravity_load: None,
    doc: "the beam's CiA 402 drive (rack and pinion) in cyclic synchronous torque, and a CiA 401 analogue input module for the six foot-pressure sensors. RPDO1: target torque 0x6071 from beam_force (gear ratio in motor revolutions per metre of beam: with the shipped 80 rev/m and 0.8 Nm rated, 1 per mille is 0.40 N). Drive TPDO1: position actual 0x6064 as beam_m (3 um a count) and auxiliary input 1, the tilt sensor (10 urad a count); TPDO2: input 2, the balancer's load cell (10 mN a count). I/O node TPDO1-2: analogue inputs 0x6401 1-6 (16 bits, 0.3 mV a count over +-9.8 V), the six FSRs, heel and two forefoot zones of each foot. The CANopen path adds the 0.40 N of the force's resolution and the FSRs' 0.3 mV",
};

/// A MoonWalker on a simulated walker for `patient`.
pub fn build_simulated(patient: &PatientProfile, seed: u64) -> Result<DeviceParts, DeviceError> {
    let w = walker::Walker::from_profile(patient, seed)?;
    Ok(DeviceParts {
        kind: &MOONWALKER,
        controller: Box::new(controller::MoonWalkerController::new()),
        plant: Box::new(w),
    })
}
