//! The `balance` device kind: the actuated lateral pelvis translation of the
//! modified Lokomat used in seed 003 (Vallery, Bögel, O'Brien, Riener),
//! uprighting a walker who loses lateral balance on a beam.
//!
//! Sign convention: lateral positions, velocities and forces positive to the
//! walker's right; 0 = the line the feet are placed on (the centre of the
//! base of support). The interaction force is the force the robot applies to
//! the pelvis.
//!
//! Pause (the monitor's `p`): the uprighting stays armed — it only ever
//! pushes the walker back towards the line, so holding means carrying on.
//!
//! | file | what it holds |
//! |------|---------------|
//! | `mod.rs` | the device description: modes, parameters, channels, limits, stop |
//! | `uprighting.rs` | eqs. (2)–(10): pendulum, XCoM, trapezoid, F_min/F_max, closed-form T_c, outcome classification |
//! | `controller.rs` | XCoM every tick, the trigger and its state machine, counts, protective stop |
//! | `walker.rs` | the simulated walker: pendulum with ankle strategy, sway, noise, perturbations |

pub mod controller;
pub mod uprighting;
pub mod walker;

use crate::canopen::{Axis, SafeEnd, Source, Target};
use thera_engine::device::{DeviceError, DeviceKind, DeviceParts, PlanNote};
use thera_engine::envelope::Envelope;
use thera_engine::patient::PatientProfile;
use thera_engine::spec::*;

/// Telemetry channel indexes.
pub mod ch {
    spec_indexes! {
        super::SPEC.channels, name;
        /// Pelvis lateral position, m.
        POSITION = 0;
        /// Pelvis lateral velocity, m/s.
        VELOCITY = 1;
        /// XCoM, eq. (3), m.
        XCOM = 2;
        /// Measured interaction force, N.
        FORCE = 3;
        /// Force reference (the trapezoid, applied direction), N.
        FORCE_REF = 4;
        /// State machine: 0 idle, 1 ramp up, 2 plateau, 3 ramp down, 4 refractory, 5 fading out.
        STATE = 5;
        /// |F_c| of the current or last intervention, N.
        F_C = 6;
        /// T_c of the current or last intervention, s.
        T_C = 7;
        /// Interventions started.
        INTERVENTIONS = 8;
        /// Interventions judged successful.
        SUCCESS = 9;
        /// Interventions judged too weak.
        TOO_WEAK = 10;
        /// Interventions judged too strong.
        TOO_STRONG = 11;
        /// Triggers refused (no solution within the envelope).
        REFUSED = 12;
        /// XCoM at the end of the last intervention, m.
        XCOM_AFTER = 13;
        /// ω (ω0 of eq. 2, or ω̃0 of eq. 10) in use, 1/s.
        OMEGA = 14;
    }
}

/// Parameter indexes.
pub mod p {
    spec_indexes! {
        super::SPEC.params, name;
        /// Base of support width u, m.
        BOS_WIDTH = 0;
        /// Preferred plateau force F_c, N.
        PREFERRED_FORCE = 1;
        /// Ramp time T_r, s.
        RAMP_TIME = 2;
        /// Pause after an intervention, s.
        REFRACTORY = 3;
        /// Subject mass m_h, kg.
        SUBJECT_MASS = 4;
        /// Pendulum length l, m.
        PENDULUM_LENGTH = 5;
        /// Laterally moving robot mass m_r, kg.
        ROBOT_MASS = 6;
        /// 1 while interventions count towards the evaluation window.
        EVALUATE = 7;
    }
}

/// Mode indexes.
pub mod mode {
    spec_indexes! {
        super::SPEC.modes, name;
        /// Zero-force control.
        TRANSPARENT = 0;
        /// Transparent plus the XCoM-triggered feed-forward uprighting force.
        UPRIGHTING = 1;
    }
}

/// Laterally moving mass of the pelvis module, kg: our estimate for the
/// Lokomat's lateral carriage and pelvis orthosis (the paper gives none).
pub const ROBOT_MASS_KG: f64 = 8.0;

/// The balance device's static description.
pub static SPEC: DeviceSpec = DeviceSpec {
    kind: "balance",
    doc: "lateral pelvis translation with XCoM-triggered feed-forward uprighting (seed 003, Vallery et al.)",
    control_rate_hz: 1000.0,
    modes: &[
        ModeSpec {
            name: "transparent",
            doc: "zero-force control: the lateral actuator follows the pelvis with minimal interference",
        },
        ModeSpec {
            name: "uprighting",
            doc: "transparent until the XCoM leaves the base of support, then the open-loop trapezoid of eq. (4) towards the centre, T_c from eq. (9)",
        },
    ],
    params: &[
        ParamSpec { name: "bos_width", unit: "m", min: 0.04, max: 0.40, default: 0.12, live: true, doc: "base of support width u; one foot on a line is about 0.12 m (section 2.2)" },
        ParamSpec { name: "preferred_force", unit: "N", min: 10.0, max: 250.0, default: 100.0, live: true, doc: "preferred plateau force F_c (100 N in the study), adjusted into [F_min, F_max] of eqs. (6)-(8) when needed" },
        ParamSpec { name: "ramp_time", unit: "s", min: 0.02, max: 0.5, default: 0.15, live: true, doc: "ramp time T_r of eq. (4) (not printed in the paper; our default)" },
        ParamSpec { name: "refractory", unit: "s", min: 0.0, max: 2.0, default: 0.2, live: true, doc: "pause after an intervention before the next may start (at least 0.2 s in the study)" },
        ParamSpec { name: "subject_mass", unit: "kg", min: 20.0, max: 200.0, default: 75.0, live: true, doc: "subject mass m_h of the pendulum model (patient profile [balance.params])" },
        ParamSpec { name: "pendulum_length", unit: "m", min: 0.4, max: 1.4, default: 0.95, live: true, doc: "pendulum length l (CoM height) of the model (patient profile [balance.params])" },
        ParamSpec { name: "robot_mass", unit: "kg", min: 0.0, max: 50.0, default: ROBOT_MASS_KG, live: true, doc: "laterally moving robot mass m_r of eq. (10); 0 uses omega_0 of eq. (2)" },
        ParamSpec { name: "evaluate", unit: "1", min: 0.0, max: 1.0, default: 0.0, live: true, doc: "1 while interventions count towards the evaluation window of the report (the study evaluated the last 30 s)" },
    ],
    channels: &[
        ChannelSpec { name: "position", unit: "m", decimals: 4, doc: "pelvis lateral position; right +, 0 = the line" },
        ChannelSpec { name: "velocity", unit: "m/s", decimals: 4, doc: "pelvis lateral velocity (30 Hz low-pass of the differentiated position)" },
        ChannelSpec { name: "xcom", unit: "m", decimals: 4, doc: "extrapolated centre of mass x + v/omega, eq. (3)" },
        ChannelSpec { name: "force", unit: "N", decimals: 2, doc: "measured interaction force on the pelvis; right +" },
        ChannelSpec { name: "force_ref", unit: "N", decimals: 2, doc: "force reference: the trapezoid of eq. (4) towards the centre, 0 when transparent" },
        ChannelSpec { name: "state", unit: "1", decimals: 0, doc: "0 idle, 1 ramp up, 2 plateau, 3 ramp down, 4 refractory, 5 fading out after a mode change" },
        ChannelSpec { name: "f_c", unit: "N", decimals: 2, doc: "plateau force |F_c| of the current or last intervention" },
        ChannelSpec { name: "t_c", unit: "s", decimals: 4, doc: "plateau duration T_c of eq. (9) of the current or last intervention" },
        ChannelSpec { name: "interventions", unit: "1", decimals: 0, doc: "interventions started" },
        ChannelSpec { name: "success", unit: "1", decimals: 0, doc: "interventions with the XCoM inside the BoS at t = 2 T_r + T_c" },
        ChannelSpec { name: "too_weak", unit: "1", decimals: 0, doc: "interventions with the XCoM outside again on the same side" },
        ChannelSpec { name: "too_strong", unit: "1", decimals: 0, doc: "interventions with the XCoM outside on the opposite side" },
        ChannelSpec { name: "refused", unit: "1", decimals: 0, doc: "triggers refused: no F_c in [F_min, F_max] within the force envelope, or eq. (5) not met" },
        ChannelSpec { name: "xcom_after", unit: "m", decimals: 4, doc: "XCoM at the end of the last intervention" },
        ChannelSpec { name: "omega", unit: "1/s", decimals: 4, doc: "omega_0 of eq. (2), or omega~_0 of eq. (10) with the robot mass" },
    ],
    limits: &[
        LimitSpec { channel: "position", kind: LimitKind::Position, hw_min: -0.20, hw_max: 0.20, doc: "supervised range of the lateral translation; the virtual end stops brake an outward motion 1 cm short of it in every mode, planned for the heaviest walker of the design range (110 kg) whatever the subject mass set; its elastic mechanical end stops are 2 cm beyond, at -0.22 and 0.22 m (our design figures)" },
        LimitSpec { channel: "velocity", kind: LimitKind::Speed, hw_min: -1.0, hw_max: 1.0, doc: "lateral pelvis speed (walking sway stays below 0.3 m/s; our design figure)" },
        LimitSpec { channel: "force", kind: LimitKind::Load, hw_min: -300.0, hw_max: 300.0, doc: "force sensor range between actuator and pelvis orthosis" },
    ],
    actuators: &[ActuatorSpec {
        name: "lateral_force",
        unit: "N",
        max: 250.0,
        doc: "force set-point of the lateral drive, which closes its force loop on the sensor (13 N RMS tracking error in the study); 250 N is our design figure",
    }],
    primitives: &[],
    stop: StopSpec {
        doc: "force set-point ramped linearly to zero within 100 ms, then zero force: the device neither pushes nor holds the pelvis, so the walker keeps their own balance as without the device (it carries no weight); the virtual end stops stay active, planning their braking for the heaviest walker of the device's design range (110 kg, our design figure) whatever the subject mass set, so a walker who falls is braked before the position envelope's edge (section 2.2)",
        bound_s: 0.3,
        settle_s: 0.2,
        // The measured interaction force alone: a walker caught by the
        // virtual end stops is not at rest, and the end stops' force must
        // not be narrowed away if the bound is missed.
        rest: &[RestSpec { channel: "force", max: 20.0 }],
        park: None,
    },
    monitor: &["xcom", "position", "force", "lateral_force"],
};

/// The balance device's script-side checks.
#[derive(Debug)]
pub struct BalanceKind;

/// The registered balance kind.
pub static BALANCE: BalanceKind = BalanceKind;

impl DeviceKind for BalanceKind {
    fn spec(&self) -> &'static DeviceSpec {
        &SPEC
    }

    fn plan_primitive(
        &self,
        primitive: usize,
        _args: &mut [f64],
        _params: &[f64],
        _telemetry: &[f64],
        _envelope: &Envelope,
    ) -> Result<Vec<PlanNote>, DeviceError> {
        Err(DeviceError::Refused(format!(
            "the balance device has no motion primitive #{primitive}"
        )))
    }

    fn primitive_duration(&self, _primitive: usize, _args: &[f64]) -> f64 {
        0.0
    }
}

/// The balance device on CANopen (the doc is what `thera devices` shows).
pub static CANOPEN: crate::canopen::Map = crate::canopen::Map {
    drives: &[("lateral", Axis::Linear)],
    sensors: &[
        ("position_m", Source::Position { drive: "lateral" }),
        ("force_n", Source::Input),
    ],
    actuators: &[("lateral_force", Target::Effort { drive: "lateral" })],
    end: SafeEnd::Released,
    gravity_load: None,
    doc: "one CiA 402 drive on the lateral translation in cyclic synchronous torque. RPDO1: target torque 0x6071, the force set-point of lateral_force (the rig's gear ratio is motor revolutions per metre: with the shipped 10 mm screw, 100 rev/m and 0.4 Nm rated, 1 per mille is 0.25 N). TPDO1: position actual 0x6064 as position_m (2.4 um a count) and auxiliary input 1, the force sensor between carriage and pelvis orthosis (10 mN a count), which the controller's force loop closes on; the drive's torque estimate 0x6077 would miss the carriage's friction and inertia, which the sensor sees. The CANopen path adds the 0.25 N of the torque's resolution",
};

/// A balance device on a simulated walker for `patient`.
pub fn build_simulated(patient: &PatientProfile, seed: u64) -> Result<DeviceParts, DeviceError> {
    let walker = walker::Walker::from_profile(patient, seed)?;
    Ok(DeviceParts {
        kind: &BALANCE,
        controller: Box::new(controller::BalanceController::new()),
        plant: Box::new(walker),
    })
}

#[cfg(test)]
mod tests {
    use super::controller::BalanceController;
    use super::walker::{Walker, WalkerParams};
    use super::*;
    use thera_engine::device::{Controller, Notices, Plant, TickIo};
    use thera_engine::patient::PatientProfile;

    /// Step controller and walker together from a falling state; returns the
    /// controller and the XCoM trace.
    fn run(
        walker: &mut Walker,
        ctl: &mut BalanceController,
        params: &[f64],
        secs: f64,
    ) -> Vec<f64> {
        let env = Envelope::hardware(&SPEC);
        let mut sensors = [0.0; 2];
        let mut tel = [0.0; 16];
        let mut cmd = [0.0; 1];
        let mut notices = Notices::default();
        let dt = 1e-3;
        let mut trace = Vec::new();
        for k in 0..(secs / dt) as usize {
            walker.sense(&mut sensors);
            let mut io = TickIo {
                t: k as f64 * dt,
                dt,
                sensors: &sensors,
                params,
                mode: mode::UPRIGHTING,
                envelope: &env,
                telemetry: &mut tel[..SPEC.channels.len()],
                command: &mut cmd,
                notices: &mut notices,
            };
            ctl.update(&mut io);
            for _ in notices.drain() {}
            walker.actuate(&cmd, dt);
            trace.push(walker.xcom());
        }
        trace
    }

    fn quiet_walker() -> Walker {
        let mut prm = WalkerParams::from_profile(&PatientProfile::default_patient()).unwrap();
        prm.cop_noise_m = 0.0;
        prm.perturb_per_min = 0.0;
        prm.force_noise_n = 0.0;
        prm.position_noise_m = 0.0;
        prm.sway_m = 0.0;
        prm.cop_range_m = 0.04;
        let mut w = Walker::new(prm, 1);
        w.set_activity(thera_engine::device::Activity::Walking);
        w
    }

    #[test]
    fn a_falling_walker_is_uprighted() {
        let params: Vec<f64> = SPEC.params.iter().map(|p| p.default).collect();
        for x0 in [-0.03, 0.03] {
            let mut w = quiet_walker();
            w.set_state(x0, 0.0);
            let mut c = BalanceController::new();
            c.set_mode(mode::UPRIGHTING, &[0.0; 16]);
            let trace = run(&mut w, &mut c, &params, 3.0);
            assert!(c.all.interventions >= 1);
            assert!(c.all.success >= 1, "{:?}", c.all);
            assert_eq!(c.all.too_weak + c.all.too_strong, 0, "{:?}", c.all);
            let (mean, _) = c.all.after_mean_sd().expect("judged");
            assert!(mean < 0.03, "XCoM after {mean} m");
            assert!(
                trace.iter().all(|x| x.abs() < 0.1),
                "the walker never got away"
            );
        }
    }

    /// Feed the controller a scripted XCoM (position only, zero velocity:
    /// XCoM = position once the velocity filter has settled).
    fn step(c: &mut BalanceController, t: f64, x: f64, params: &[f64]) -> f64 {
        let env = Envelope::hardware(&SPEC);
        let sensors = [x, 0.0];
        let mut tel = [0.0; 16];
        let mut cmd = [0.0; 1];
        let mut notices = Notices::default();
        let mut io = TickIo {
            t,
            dt: 1e-3,
            sensors: &sensors,
            params,
            mode: mode::UPRIGHTING,
            envelope: &env,
            telemetry: &mut tel[..SPEC.channels.len()],
            command: &mut cmd,
            notices: &mut notices,
        };
        c.update(&mut io);
        cmd[0]
    }

    #[test]
    fn trigger_fires_on_the_tick_the_xcom_crosses_the_edge_and_never_during_a_profile() {
        let params: Vec<f64> = SPEC.params.iter().map(|p| p.default).collect();
        let bos = params[p::BOS_WIDTH];
        let mut c = BalanceController::new();
        c.set_mode(mode::UPRIGHTING, &[0.0; 16]);
        // Hold still inside, then step the position just past the edge.
        let mut k = 0;
        let t = |k: usize| k as f64 * 1e-3;
        for _ in 0..200 {
            step(&mut c, t(k), bos / 2.0 - 1e-4, &params);
            k += 1;
        }
        assert_eq!(c.all.interventions, 0, "inside the BoS: no trigger");
        // The velocity filter sees the jump; keep the XCoM moving slowly out
        // so that it crosses exactly at tick `cross`.
        let mut cross = None;
        let mut x = bos / 2.0 - 1e-4;
        let mut started_at = None;
        for _ in 0..5000 {
            x += 2e-7;
            step(&mut c, t(k), x, &params);
            let xcom = c.last_xcom();
            if cross.is_none() && xcom.abs() > bos / 2.0 {
                cross = Some(k);
            }
            if started_at.is_none() && c.all.interventions == 1 {
                started_at = Some(k);
            }
            k += 1;
        }
        assert_eq!(started_at, cross, "fires on the crossing tick");
        // The XCoM stays outside the whole time: exactly one intervention per
        // profile plus refractory pause.
        let plan_total = c.last_plan_duration() + params[p::REFRACTORY];
        let elapsed = (k - started_at.unwrap()) as f64 * 1e-3;
        let most = (elapsed / plan_total).ceil() as u32;
        assert!(
            c.all.interventions <= most,
            "{} > {most}",
            c.all.interventions
        );
    }

    #[test]
    fn no_retrigger_before_the_profile_and_the_refractory_pause_are_over() {
        let params: Vec<f64> = SPEC.params.iter().map(|p| p.default).collect();
        let mut c = BalanceController::new();
        c.set_mode(mode::UPRIGHTING, &[0.0; 16]);
        let mut starts = Vec::new();
        let mut last = 0;
        // Far outside the whole time.
        for k in 0..4000 {
            step(&mut c, k as f64 * 1e-3, 0.09, &params);
            if c.all.interventions != last {
                last = c.all.interventions;
                starts.push(k as f64 * 1e-3);
            }
        }
        assert!(starts.len() >= 2, "{starts:?}");
        let gap = c.last_plan_duration() + params[p::REFRACTORY];
        for w in starts.windows(2) {
            assert!(
                w[1] - w[0] + 1e-9 >= gap,
                "retriggered after {} s < {gap} s",
                w[1] - w[0]
            );
        }
        // Each profile ended too weak (the XCoM never came back), counted once.
        assert_eq!(
            c.all.too_weak as usize,
            starts.len() - usize::from(matches!(c.phase(), controller::Phase::Active { .. }))
        );
    }
}
