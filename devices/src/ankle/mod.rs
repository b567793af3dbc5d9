//! The `ankle` device kind: the tripod with an extra yaw axis of seed 004
//! (Syrseloudis & Emiris), moving the foot about the upper ankle and subtalar
//! joints for range-of-motion exercises and assessment.
//!
//! Sign conventions (the paper's, clinical): dorsiflexion +, plantarflexion
//! −, eversion +, inversion −; torques are those the platform applies to the
//! foot, positive in the dorsiflexion and eversion directions.
//!
//! Pause (the monitor's `p`): the reference stands still (the legs hold).
//!
//! | file | what it holds |
//! |------|---------------|
//! | `mod.rs` | the device description: modes, parameters, channels, limits, `move_to`, stop |
//! | `kinematics.rs` | eq. (1) 2R foot model (D-H), workspace, eqs. (2)–(5) tripod + yaw, pose mapping |
//! | `controller.rs` | references, leg-length control, compliance, estimation, protective stop |
//! | `body.rs` | the simulated foot and the leg actuators |

pub mod body;
pub mod controller;
pub mod kinematics;

use crate::canopen::{Axis, SafeEnd, Source, Target};
use thera_engine::device::{DeviceError, DeviceKind, DeviceParts, PlanNote};
use thera_engine::envelope::Envelope;
use thera_engine::patient::{PatientError, PatientProfile};
use thera_engine::spec::*;

use kinematics::FootAxes;

/// Telemetry channel indexes.
pub mod ch {
    spec_indexes! {
        super::SPEC.channels, name;
        /// Dorsi/plantarflexion θ_dp, deg.
        DORSI = 0;
        /// Inversion/eversion θ_ie, deg.
        EVERSION = 1;
        /// Platform yaw, deg.
        YAW = 2;
        /// Leg lengths, m (three channels).
        LEG1 = 3;
        /// Torque about the UAJ, Nm.
        TORQUE_DP = 6;
        /// Torque about the STJ, Nm.
        TORQUE_IE = 7;
        /// Reference θ_dp, deg.
        REF_DORSI = 8;
        /// Reference θ_ie, deg.
        REF_EVERSION = 9;
        /// Angular velocity about the UAJ, deg/s.
        VEL_DP = 10;
        /// Angular velocity about the STJ, deg/s.
        VEL_IE = 11;
        /// Fastest leg speed this tick, m/s.
        LEG_SPEED = 12;
        /// |det J| of the tripod relative to neutral.
        SINGULARITY = 13;
    }
}

/// Parameter indexes.
pub mod p {
    spec_indexes! {
        super::SPEC.params, name;
        /// Speed limit of references, deg/s.
        MAX_SPEED = 0;
        /// Compliant mode: admittance, deg/s per Nm.
        ADMITTANCE = 1;
    }
}

/// Mode indexes.
pub mod mode {
    spec_indexes! {
        super::SPEC.modes, name;
        /// Track the ankle-angle reference by leg-length control.
        POSITION = 0;
        /// Follow the foot with low impedance.
        COMPLIANT = 1;
    }
}

/// Leg stroke of the simulated tripod, m (our design; the paper sizes none).
pub const STROKE: (f64, f64) = (0.22, 0.42);
/// Leg actuator speed limit, m/s (the hardware's: the controller's rate
/// limit and the simulated legs' alike).
pub const LEG_SPEED: f64 = 0.25;
/// Margin kept inside the angle envelope by `move_to` targets, deg.
pub const TARGET_MARGIN: f64 = 1.0;

/// The ankle platform's static description.
pub static SPEC: DeviceSpec = DeviceSpec {
    kind: "ankle",
    doc: "ankle rehabilitation platform: tripod (pitch, roll, z) with a yaw axis (seed 004, Syrseloudis & Emiris)",
    // 500 Hz, a 2 ms cycle (the paper sets no rate). Its four drives share
    // one CAN bus: at 1 kHz their PDOs and SYNC took 66-80 % of 1 Mbit/s
    // (nominal .. with the most stuff bits, `cargo bench --bench canopen`),
    // leaving little room for SDO transfers, EMCY and retransmissions; at
    // 500 Hz they take 34-41 %. The motion it controls is slow (references
    // at most 120 deg/s, the velocity estimate filtered at 20 Hz), and the
    // simulated foot is still integrated in 1 ms steps (`body.rs`).
    control_rate_hz: 500.0,
    modes: &[
        ModeSpec { name: "position", doc: "track the (dorsi, eversion) reference by leg-length control; move_to ramps it" },
        ModeSpec { name: "compliant", doc: "low-impedance following of the foot: the reference moves the way the foot pushes, admittance deg/s per Nm of the foot's effort (active range assessment); a relaxed foot is not moved" },
    ],
    params: &[
        ParamSpec { name: "max_speed", unit: "deg/s", min: 1.0, max: 120.0, default: 20.0, live: true, doc: "speed limit of the references, not of the foot, which follows through the strap's compliance and can briefly pass it; the supervisor's vel_dp and vel_ie envelope is what protects (Table VI: the foot can reach about 10 rad/s)" },
        ParamSpec { name: "admittance", unit: "deg/s/Nm", min: 0.5, max: 20.0, default: 4.0, live: true, doc: "compliant mode: reference speed per Nm the foot applies" },
    ],
    channels: &[
        ChannelSpec { name: "dorsi", unit: "deg", decimals: 2, doc: "dorsiflexion + / plantarflexion -, from the leg lengths through the tripod and foot models" },
        ChannelSpec { name: "eversion", unit: "deg", decimals: 2, doc: "eversion + / inversion -" },
        ChannelSpec { name: "yaw", unit: "deg", decimals: 2, doc: "yaw axis of the moving platform" },
        ChannelSpec { name: "leg1", unit: "m", decimals: 4, doc: "tripod leg 1 length" },
        ChannelSpec { name: "leg2", unit: "m", decimals: 4, doc: "tripod leg 2 length" },
        ChannelSpec { name: "leg3", unit: "m", decimals: 4, doc: "tripod leg 3 length" },
        ChannelSpec { name: "torque_dp", unit: "Nm", decimals: 2, doc: "torque on the foot about the upper ankle joint; dorsiflexion +" },
        ChannelSpec { name: "torque_ie", unit: "Nm", decimals: 2, doc: "torque on the foot about the subtalar joint; eversion +" },
        ChannelSpec { name: "ref_dorsi", unit: "deg", decimals: 2, doc: "dorsi reference" },
        ChannelSpec { name: "ref_eversion", unit: "deg", decimals: 2, doc: "eversion reference" },
        ChannelSpec { name: "vel_dp", unit: "deg/s", decimals: 1, doc: "angular velocity about the UAJ" },
        ChannelSpec { name: "vel_ie", unit: "deg/s", decimals: 1, doc: "angular velocity about the STJ" },
        ChannelSpec { name: "leg_speed", unit: "m/s", decimals: 4, doc: "fastest leg this tick" },
        ChannelSpec { name: "singularity", unit: "1", decimals: 3, doc: "|det J| of the tripod relative to the neutral posture (0 = singular)" },
    ],
    limits: &[
        LimitSpec { channel: "dorsi", kind: LimitKind::Position, hw_min: -40.0, hw_max: 30.0, doc: "common ROM -40..30 deg (Nigg et al., the paper's [19])" },
        LimitSpec { channel: "eversion", kind: LimitKind::Position, hw_min: -20.0, hw_max: 20.0, doc: "common ROM -20..20 deg" },
        LimitSpec { channel: "vel_dp", kind: LimitKind::Speed, hw_min: -480.0, hw_max: 480.0, doc: "Table VI: up to 8.4 rad/s about the pitch axis" },
        LimitSpec { channel: "vel_ie", kind: LimitKind::Speed, hw_min: -530.0, hw_max: 530.0, doc: "Table VI: up to 9.3 rad/s about the roll axis" },
        LimitSpec { channel: "torque_dp", kind: LimitKind::Load, hw_min: -200.0, hw_max: 100.0, doc: "plantarflexors below 200 Nm, dorsiflexors below 100 Nm (section II)" },
        LimitSpec { channel: "torque_ie", kind: LimitKind::Load, hw_min: -100.0, hw_max: 100.0, doc: "invertors and evertors below 100 Nm" },
        LimitSpec { channel: "leg1", kind: LimitKind::Position, hw_min: STROKE.0, hw_max: STROKE.1, doc: "leg stroke" },
        LimitSpec { channel: "leg2", kind: LimitKind::Position, hw_min: STROKE.0, hw_max: STROKE.1, doc: "leg stroke" },
        LimitSpec { channel: "leg3", kind: LimitKind::Position, hw_min: STROKE.0, hw_max: STROKE.1, doc: "leg stroke" },
    ],
    actuators: &[
        ActuatorSpec { name: "leg1_cmd", unit: "m", max: STROKE.1, doc: "leg 1 length set-point (the stroke limit is supervised on the measured length)" },
        ActuatorSpec { name: "leg2_cmd", unit: "m", max: STROKE.1, doc: "leg 2 length set-point" },
        ActuatorSpec { name: "leg3_cmd", unit: "m", max: STROKE.1, doc: "leg 3 length set-point" },
        ActuatorSpec { name: "yaw_cmd", unit: "deg", max: 45.0, doc: "yaw axis set-point" },
    ],
    primitives: &[PrimitiveSpec {
        name: "move_to",
        args: &["dorsi_deg", "eversion_deg", "duration_s"],
        modes: &["position"],
        doc: "ramp the reference to (dorsi, eversion) over duration (slower if max_speed requires), inside the ROM envelope; blocks until done",
        tracking: &[("ref_dorsi", "dorsi"), ("ref_eversion", "eversion")],
        tolerance: 1.0,
        speed_param: Some("max_speed"),
    }],
    stop: StopSpec {
        doc: "the reference stops where the platform is measured, not where the motion was heading, then yields to the foot's own load at most 3 deg/s (1 deg/s per Nm): the load that tripped the stop only decays, and the foot is never pushed further",
        bound_s: 0.3,
        settle_s: 0.2,
        rest: &[
            RestSpec { channel: "vel_dp", max: 5.0 },
            RestSpec { channel: "vel_ie", max: 5.0 },
        ],
        park: None,
    },
    monitor: &["dorsi", "eversion", "torque_dp", "torque_ie"],
};

/// `[ankle.axes]` as written in a profile: every key optional, unknown keys
/// refused (the error names the key and lists these).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct AxesFile {
    uaj_incline_deg: Option<f64>,
    uaj_rotation_deg: Option<f64>,
    stj_incline_deg: Option<f64>,
    stj_deviation_deg: Option<f64>,
    stj_x_m: Option<f64>,
    stj_z_m: Option<f64>,
    ankle_height_m: Option<f64>,
}

/// Read the foot's axes from `[ankle.axes]` (degrees and metres).
pub fn axes_from_profile(p: &PatientProfile) -> Result<FootAxes, PatientError> {
    let d = FootAxes::default();
    let f: AxesFile = p.section_as("ankle", "axes")?;
    let n =
        |k: &str, v: Option<f64>, d: f64, r: (f64, f64)| p.in_range(("ankle", "axes", k), v, d, r);
    let deg = |k: &str, v: Option<f64>, d: f64, r: (f64, f64)| {
        n(k, v, d.to_degrees(), r).map(f64::to_radians)
    };
    Ok(FootAxes {
        uaj_incline: deg(
            "uaj_incline_deg",
            f.uaj_incline_deg,
            d.uaj_incline,
            (0.0, 25.0),
        )?,
        uaj_rotation: deg(
            "uaj_rotation_deg",
            f.uaj_rotation_deg,
            d.uaj_rotation,
            (-10.0, 25.0),
        )?,
        stj_incline: deg(
            "stj_incline_deg",
            f.stj_incline_deg,
            d.stj_incline,
            (20.0, 68.0),
        )?,
        stj_deviation: deg(
            "stj_deviation_deg",
            f.stj_deviation_deg,
            d.stj_deviation,
            (4.0, 47.0),
        )?,
        stj_point: [
            n("stj_x_m", f.stj_x_m, d.stj_point[0], (-0.05, 0.05))?,
            0.0,
            n("stj_z_m", f.stj_z_m, d.stj_point[2], (-0.06, 0.0))?,
        ],
        ankle_height: n(
            "ankle_height_m",
            f.ankle_height_m,
            d.ankle_height,
            (0.04, 0.12),
        )?,
    })
}

/// The ankle's script-side checks.
#[derive(Debug)]
pub struct AnkleKind;

/// The registered ankle kind.
pub static ANKLE: AnkleKind = AnkleKind;

impl DeviceKind for AnkleKind {
    fn spec(&self) -> &'static DeviceSpec {
        &SPEC
    }

    fn profile_sections(&self) -> &'static [&'static str] {
        &["body", "axes"]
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
        if args[2] < 0.0 {
            return Err(DeviceError::Refused(format!(
                "duration_s must be >= 0, got {}",
                args[2]
            )));
        }
        for (k, name) in [(0, "dorsi"), (1, "eversion")] {
            crate::plan::clamp_target(
                envelope,
                k,
                TARGET_MARGIN,
                &mut args[k],
                (name, name, "deg"),
                &mut notes,
            );
        }
        let dist = (args[0] - telemetry[ch::REF_DORSI])
            .abs()
            .max((args[1] - telemetry[ch::REF_EVERSION]).abs());
        crate::plan::limit_speed(
            dist,
            &mut args[2],
            params[p::MAX_SPEED],
            ("max_speed", "deg/s"),
            &mut notes,
        );
        Ok(notes)
    }

    fn primitive_duration(&self, _primitive: usize, args: &[f64]) -> f64 {
        args[2]
    }
}

/// The ankle platform on CANopen (the doc is what `thera devices` shows).
pub static CANOPEN: crate::canopen::Map = crate::canopen::Map {
    drives: &[
        ("leg1", Axis::Linear),
        ("leg2", Axis::Linear),
        ("leg3", Axis::Linear),
        ("yaw", Axis::Rotary),
    ],
    sensors: &[
        ("leg1_m", Source::Position { drive: "leg1" }),
        ("leg2_m", Source::Position { drive: "leg2" }),
        ("leg3_m", Source::Position { drive: "leg3" }),
        ("yaw_deg", Source::Position { drive: "yaw" }),
        ("torque_dp_nm", Source::Input),
        ("torque_ie_nm", Source::Input),
    ],
    actuators: &[
        ("leg1_cmd", Target::Position { drive: "leg1" }),
        ("leg2_cmd", Target::Position { drive: "leg2" }),
        ("leg3_cmd", Target::Position { drive: "leg3" }),
        ("yaw_cmd", Target::Position { drive: "yaw" }),
    ],
    end: SafeEnd::Held,
    gravity_load: Some("the foot and the platform rest on the three legs' screws: released, the platform sinks under the leg's weight"),
    doc: "four CiA 402 drives in cyclic synchronous position: the three legs (ball screws; gear ratio in motor revolutions per metre, zero_m the leg's length at zero counts: with the shipped 2 mm lead and 4096 counts, 0.5 um a count) and the yaw axis (4096 counts through 50:1, 0.0018 deg a count). RPDO1 of each: target position 0x607A from its set-point, the drive's own position loop following it. TPDO1 of each: position actual 0x6064 as the leg length or yaw; the six-axis force sensor's two ankle torques on auxiliary input 1 of leg 1 (dorsi/plantar) and leg 2 (inversion/eversion), each beside its drive's position in TPDO1 (1 mNm a count), so that the four drives need nine frames a cycle. The CANopen path adds the drives' quantisation",
};

/// An ankle platform on a simulated foot for `patient`.
pub fn build_simulated(patient: &PatientProfile, seed: u64) -> Result<DeviceParts, DeviceError> {
    let axes = axes_from_profile(patient)?;
    let foot = body::AnkleBody::from_profile(patient, axes, seed)?;
    Ok(DeviceParts {
        kind: &ANKLE,
        controller: Box::new(controller::AnkleController::new(axes)),
        plant: Box::new(foot),
    })
}
