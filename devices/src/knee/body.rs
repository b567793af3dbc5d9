//! The simulated leg in the knee orthosis: shank and foot rotating about the
//! knee, coupled rigidly to the orthosis' actuated axis through the cuffs and
//! the force/torque sensor.
//!
//! Dynamics (flexion positive, θ in rad):
//!
//! (J_s + J_d) θ̈ = τ_m − τ_friction(θ̇) + τ_leg,
//!
//! τ_leg = M_pass(θ) + τ_grav(θ) + τ_vol(t, θ, θ̇) − b θ̇, with τ_m the
//! commanded torque limited by the motor's linear torque–speed curve
//! ([`motor_torque`]),
//!
//! and the F/T sensor reads the torque the orthosis applies to the shank,
//! τ_s = J_s θ̈ − τ_leg (from J_s θ̈ = τ_s + τ_leg), with Gaussian noise.
//!
//! The passive joint moment follows the double-exponential structure of
//! Riener & Edrich (1999, J. Biomech. 32:539), written with the end ranges
//! of the patient profile instead of their hip/ankle-dependent coefficients:
//! M_pass = A_e·exp((θ_e − θ)/s_e) − A_f·exp((θ − θ_f)/s_f), i.e. a moment
//! of A at each end of the range growing e-fold every s degrees beyond it.
//!
//! Segment values default to Winter (2009, Biomechanics and Motor Control of
//! Human Movement, Table 4.1) for a 70 kg adult: shank + foot 4.3 kg, centre
//! of mass 0.25 m below the knee. Voluntary effort tracks a gait-like knee
//! angle curve (normal, crouch or stiff-knee, after Perry's gait phases) with
//! a strength-limited PD, so the flexion assist can be exercised.
//!
//! The passive joints follow the knee's spatial motion reported in §II:
//! internal rotation up to 10° over the flexion range (up to 30° in deep
//! flexion), varus/valgus up to 5°, and an antero-posterior shift of up to
//! 2 cm that shortens the slider.

use thera_engine::device::{Activity, Plant, SenseStatus};
use thera_engine::math;
use thera_engine::patient::{PatientError, PatientProfile};
use thera_engine::rng::Rng;

use super::carry::{CarriedExp, CarriedTrig};
use super::smooth_sign;
use crate::end_stop::EndStops;
use crate::G;
/// Reflected inertia of motor and transmission at the knee axis, kg·m²
/// (our estimate for a brushless motor behind 100:1).
const J_DEVICE: f64 = 0.08;
/// Coulomb friction of the transmission at the output, Nm.
const FRICTION: f64 = 0.6;
/// Viscous friction of the transmission, Nm·s/rad.
const VISCOUS: f64 = 0.2;
/// Motor stall torque at the joint, Nm (the 40 Nm of the paper).
const STALL_NM: f64 = 40.0;
/// No-load speed at the joint, rad/s: the linear torque–speed curve of a DC
/// motor reaches zero torque here (our estimate, 200 deg/s, above the
/// 150 deg/s saturation seen in Fig. 15).
const NO_LOAD_RAD_S: f64 = 200.0 * std::f64::consts::PI / 180.0;

/// The orthosis' elastic mechanical end stops, deg: 3 deg beyond the
/// supervised range −5..120 (our design figures, see the knee's limits).
pub const END_STOPS_DEG: (f64, f64) = (-8.0, 123.0);

/// The end stops in rad: bumpers of 20,000 Nm/rad catch a knee arriving at
/// 300 deg/s within about 1.5 deg, damped at about a third of critical.
const END_STOPS: EndStops = EndStops {
    lo: END_STOPS_DEG.0 * std::f64::consts::PI / 180.0,
    hi: END_STOPS_DEG.1 * std::f64::consts::PI / 180.0,
    stiffness: 20_000.0,
    damping: 60.0,
};

/// Time to stand up from seated, or sit down, s: the thigh turns between
/// horizontal and upright over it, and with it the direction of gravity on
/// the shank (not in one tick).
const POSTURE_S: f64 = 1.0;

/// Gait patterns of the voluntary effort.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gait {
    /// Unimpaired gait: ~5° at contact, ~18° loading response, ~60° in swing.
    Normal,
    /// Crouch gait: flexed throughout stance, reduced swing.
    Crouch,
    /// Stiff-knee gait: reduced, delayed swing flexion.
    StiffKnee,
}

/// Patient-specific values of the simulated leg (`[knee.body]`).
#[derive(Debug, Clone)]
pub struct KneeBodyParams {
    /// Shank + foot mass, kg.
    pub mass_kg: f64,
    /// Knee-to-centre-of-mass distance, m.
    pub com_m: f64,
    /// Radius of gyration about the centre of mass, m.
    pub gyration_m: f64,
    /// Passive damping, Nm·s/rad.
    pub damping: f64,
    /// End of the extension range θ_e, deg.
    pub extension_end_deg: f64,
    /// End of the flexion range θ_f, deg.
    pub flexion_end_deg: f64,
    /// Moment A at each end of the range, Nm.
    pub end_moment_nm: f64,
    /// e-folding width s of the end-range moment, deg.
    pub end_width_deg: f64,
    /// Knee angle at session start, deg.
    pub initial_deg: f64,
    /// Strongest voluntary knee torque, Nm.
    pub strength_nm: f64,
    /// Gait pattern when walking.
    pub gait: Gait,
    /// Stride period when walking, s.
    pub stride_s: f64,
    /// F/T sensor noise, Nm (1 σ).
    pub torque_noise_nm: f64,
    /// Potentiometer noise, deg (1 σ).
    pub angle_noise_deg: f64,
}

/// `[knee.body]` as written in a profile: every key optional, unknown keys
/// refused (the error names the key and lists these).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct KneeBodyFile {
    mass_kg: Option<f64>,
    com_m: Option<f64>,
    gyration_m: Option<f64>,
    damping: Option<f64>,
    extension_end_deg: Option<f64>,
    flexion_end_deg: Option<f64>,
    end_moment_nm: Option<f64>,
    end_width_deg: Option<f64>,
    initial_deg: Option<f64>,
    strength_nm: Option<f64>,
    gait: Option<Gait>,
    stride_s: Option<f64>,
    torque_noise_nm: Option<f64>,
    angle_noise_deg: Option<f64>,
}

impl KneeBodyParams {
    /// Read `[knee.body]` of a profile, each value with its accepted range.
    pub fn from_profile(p: &PatientProfile) -> Result<KneeBodyParams, PatientError> {
        let f: KneeBodyFile = p.section_as("knee", "body")?;
        let n = |k: &str, v: Option<f64>, d: f64, r: (f64, f64)| {
            p.in_range(("knee", "body", k), v, d, r)
        };
        Ok(KneeBodyParams {
            mass_kg: n("mass_kg", f.mass_kg, 4.3, (1.0, 15.0))?,
            com_m: n("com_m", f.com_m, 0.25, (0.1, 0.5))?,
            gyration_m: n("gyration_m", f.gyration_m, 0.13, (0.05, 0.3))?,
            damping: n("damping", f.damping, 0.4, (0.0, 10.0))?,
            extension_end_deg: n("extension_end_deg", f.extension_end_deg, 0.0, (-15.0, 40.0))?,
            flexion_end_deg: n("flexion_end_deg", f.flexion_end_deg, 130.0, (20.0, 160.0))?,
            end_moment_nm: n("end_moment_nm", f.end_moment_nm, 3.0, (0.5, 50.0))?,
            end_width_deg: n("end_width_deg", f.end_width_deg, 8.0, (1.0, 40.0))?,
            initial_deg: n("initial_deg", f.initial_deg, 10.0, (-5.0, 120.0))?,
            strength_nm: n("strength_nm", f.strength_nm, 40.0, (0.0, 150.0))?,
            gait: f.gait.unwrap_or(Gait::Normal),
            stride_s: n("stride_s", f.stride_s, 1.3, (0.6, 3.0))?,
            torque_noise_nm: n("torque_noise_nm", f.torque_noise_nm, 0.1, (0.0, 5.0))?,
            angle_noise_deg: n("angle_noise_deg", f.angle_noise_deg, 0.01, (0.0, 1.0))?,
        })
    }
}

/// The simulated leg.
#[derive(Debug, Clone)]
pub struct KneeBody {
    prm: KneeBodyParams,
    rng: Rng,
    theta: f64,
    omega: f64,
    t: f64,
    tau_sensor: f64,
    activity: Activity,
    /// How upright the thigh is (0 seated, 1 standing), moving towards the
    /// activity's posture over [`POSTURE_S`].
    upright: f64,
    seq: u64,
    gait_t0: f64,
    /// exp((θ_e − θ_f)/s): turns the flexion-end exponential into a division.
    end_ratio: f64,
    /// Shank + foot inertia J_s and 1/(J_s + J_device), fixed per patient.
    js: f64,
    inv_total_inertia: f64,
    /// 1/s of the end-range moment, 1/deg.
    inv_end_width: f64,
    /// cos θ and sin θ, carried along with θ.
    trig: CarriedTrig,
    /// exp((θ_e − θ)/s) of the passive moment, carried along with θ.
    end_exp: CarriedExp,
}

/// The torque the motor delivers for command `tau` at joint speed `omega`
/// (rad/s): up to the stall torque when braking, up to the linear
/// torque–speed curve when driving along the motion.
pub fn motor_torque(tau: f64, omega: f64) -> f64 {
    let tau = tau.clamp(-STALL_NM, STALL_NM);
    if tau * omega > 0.0 {
        let avail = STALL_NM * (1.0 - omega.abs() * (1.0 / NO_LOAD_RAD_S)).max(0.0);
        tau.clamp(-avail, avail)
    } else {
        tau
    }
}

/// Smooth bump centred at `c` of width `w` on the gait cycle phase, and its
/// slope per unit phase.
fn bump(phase: f64, c: f64, w: f64) -> (f64, f64) {
    // Wrap the phase distance so the curve is periodic.
    let mut d = phase - c;
    d -= d.round();
    let b = math::exp(-(d * d) / (2.0 * w * w));
    (b, -b * d / (w * w))
}

impl KneeBody {
    /// The leg for `profile`, seeded.
    pub fn from_profile(profile: &PatientProfile, seed: u64) -> Result<KneeBody, PatientError> {
        Ok(Self::new(KneeBodyParams::from_profile(profile)?, seed))
    }

    /// The leg from explicit values.
    pub fn new(prm: KneeBodyParams, seed: u64) -> KneeBody {
        let theta = prm.initial_deg.to_radians();
        let end_ratio =
            math::exp((prm.extension_end_deg - prm.flexion_end_deg) / prm.end_width_deg);
        let js = prm.mass_kg * (prm.com_m.powi(2) + prm.gyration_m.powi(2));
        let mut body = KneeBody {
            end_ratio,
            js,
            inv_total_inertia: 1.0 / (js + J_DEVICE),
            inv_end_width: 1.0 / prm.end_width_deg,
            trig: CarriedTrig::new(theta),
            end_exp: CarriedExp::new(0.0),
            prm,
            rng: Rng::fork(seed, 2),
            theta,
            omega: 0.0,
            t: 0.0,
            tau_sensor: 0.0,
            activity: Activity::Seated,
            upright: 0.0,
            seq: 0,
            gait_t0: 0.0,
        };
        body.end_exp = CarriedExp::new(body.end_exponent(body.theta.to_degrees()));
        // The limb strapped in at rest: the sensor carries its load.
        body.tau_sensor = -body.leg_at_rest();
        body
    }

    /// The limb's moment at the current angle while it does not move
    /// (passive, gravity and voluntary effort of the current activity), Nm.
    fn leg_at_rest(&self) -> f64 {
        let gravity = self.gravity_moment(self.theta);
        self.passive_moment(self.theta.to_degrees()) + gravity + self.voluntary(gravity)
    }

    /// Shank + foot inertia about the knee, kg·m².
    pub fn inertia(&self) -> f64 {
        self.js
    }

    /// Passive joint moment, Nm (Riener & Edrich structure, see module docs).
    /// With e = exp((θ_e − θ)/s), the flexion-end term exp((θ − θ_f)/s) is
    /// exp((θ_e − θ_f)/s)/e: one exponential per call.
    pub fn passive_moment(&self, theta_deg: f64) -> f64 {
        self.passive_from_exp(math::exp(self.end_exponent(theta_deg)))
    }

    /// (θ_e − θ)/s, bounded so that its exponential stays finite, for θ in deg.
    fn end_exponent(&self, theta_deg: f64) -> f64 {
        ((self.prm.extension_end_deg - theta_deg) * self.inv_end_width).clamp(-700.0, 700.0)
    }

    /// The passive moment from e = exp((θ_e − θ)/s).
    fn passive_from_exp(&self, e: f64) -> f64 {
        let a = self.prm.end_moment_nm;
        (a * e - a * self.end_ratio / e).clamp(-500.0, 500.0)
    }

    /// Gravity moment about the knee, Nm: seated with the thigh horizontal the
    /// shank hangs at 90° of flexion; standing, it hangs at full extension;
    /// between the two while the patient stands up or sits down.
    pub fn gravity_moment(&self, theta: f64) -> f64 {
        self.gravity_of(math::cos(theta), math::sin(theta))
    }

    /// Gravity moment at the current angle, from the carried cos θ / sin θ.
    fn gravity_now(&mut self) -> f64 {
        let (cos, sin) = self.trig.at(self.theta);
        self.gravity_of(cos, sin)
    }

    /// The gravity moment for cos θ and sin θ in the current posture.
    fn gravity_of(&self, cos: f64, sin: f64) -> f64 {
        let mgc = self.prm.mass_kg * G * self.prm.com_m;
        let w = self.upright;
        mgc * ((1.0 - w) * cos - w * sin)
    }

    /// How upright the thigh is: 0 seated (horizontal), 1 standing.
    fn upright_target(&self) -> f64 {
        if self.activity == Activity::Seated {
            0.0
        } else {
            1.0
        }
    }

    /// Desired knee angle of the gait pattern at time `t`, deg, and its rate.
    pub fn gait_target(&self, t: f64) -> (f64, f64) {
        let phase = ((t - self.gait_t0) / self.prm.stride_s).rem_euclid(1.0);
        // Base angle and (amplitude, centre, width) of the loading-response
        // and swing bumps.
        let (base, bumps) = match self.prm.gait {
            Gait::Normal => (5.0, [(13.0, 0.15, 0.06), (57.0, 0.72, 0.10)]),
            Gait::Crouch => (30.0, [(8.0, 0.15, 0.06), (25.0, 0.74, 0.10)]),
            Gait::StiffKnee => (10.0, [(4.0, 0.15, 0.06), (25.0, 0.78, 0.08)]),
        };
        let (mut angle, mut slope) = (base, 0.0);
        for (a, c, w) in bumps {
            let (b, db) = bump(phase, c, w);
            angle += a * b;
            slope += a * db;
        }
        (angle, slope / self.prm.stride_s)
    }

    /// Voluntary knee torque, Nm, given the gravity moment at the current angle.
    fn voluntary(&self, gravity: f64) -> f64 {
        let (target, rate) = match self.activity {
            Activity::Seated => return 0.0,
            Activity::Standing => (5.0, 0.0),
            _ => self.gait_target(self.t),
        };
        // A PD on the intended angle, rates in deg/s, limited by strength.
        let tau = 1.2 * (target - self.theta.to_degrees())
            + 0.15 * (rate - self.omega.to_degrees())
            - gravity * 0.8;
        tau.clamp(-self.prm.strength_nm, self.prm.strength_nm)
    }

    /// Knee angle, deg (true, without sensor noise).
    pub fn angle_deg(&self) -> f64 {
        self.theta.to_degrees()
    }
}

impl Plant for KneeBody {
    fn sensor_names(&self) -> &'static [&'static str] {
        &["angle_deg", "torque_nm", "q2_deg", "q4_m", "q5_deg"]
    }

    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        let deg = self.theta.to_degrees();
        out[0] = deg + self.prm.angle_noise_deg * self.rng.gauss();
        out[1] = self.tau_sensor + self.prm.torque_noise_nm * self.rng.gauss();
        // Passive joints, §II: internal rotation, varus/valgus, AP shift.
        let flex = deg.max(0.0);
        let q2 = if flex <= 90.0 {
            flex * (10.0 / 90.0)
        } else {
            10.0 + 20.0 * ((flex - 90.0) * (1.0 / 50.0)).min(1.0)
        };
        out[2] = q2;
        out[3] = super::chain::Q4_NOMINAL - 0.02 * (flex * (1.0 / 120.0)).min(1.2);
        // Varus/valgus: a parabolic arc peaking at 5° mid-range (70°).
        let u = (flex * (1.0 / 140.0)).min(1.0);
        out[4] = 20.0 * u * (1.0 - u);
        self.seq += 1;
        SenseStatus {
            sample_seq: self.seq,
            fault: None,
        }
    }

    fn actuate(&mut self, command: &[f64], dt: f64) {
        let js = self.js;
        let step = dt / POSTURE_S;
        self.upright += (self.upright_target() - self.upright).clamp(-step, step);
        let gravity = self.gravity_now();
        let x = self.end_exponent(self.theta.to_degrees());
        let e = self.end_exp.at(x);
        let leg = self.passive_from_exp(e) + gravity + self.voluntary(gravity)
            - self.prm.damping * self.omega;
        // The motor's torque–speed curve: driving along the motion, the
        // available torque falls linearly to zero at the no-load speed.
        let motor = motor_torque(command[0], self.omega);
        let dev = motor - FRICTION * smooth_sign(self.omega * (1.0 / 0.02)) - VISCOUS * self.omega
            + END_STOPS.force(self.theta, self.omega);
        let acc = (dev + leg) * self.inv_total_inertia;
        self.tau_sensor = js * acc - leg;
        // Semi-implicit Euler.
        self.omega += acc * dt;
        self.theta += self.omega * dt;
        self.t += dt;
    }

    fn set_activity(&mut self, activity: Activity) {
        if activity.is_walking() && !self.activity.is_walking() {
            self.gait_t0 = self.t;
        }
        self.activity = activity;
        if self.t == 0.0 {
            // Strapped in before the session: the sensor carries the load
            // of the posture the session starts in.
            self.upright = self.upright_target();
            self.tau_sensor = -self.leg_at_rest();
        }
    }

    fn is_simulated(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> KneeBodyParams {
        KneeBodyParams::from_profile(&PatientProfile::default_patient()).unwrap()
    }

    #[test]
    fn passive_moment_grows_beyond_the_flexion_end() {
        let b = KneeBody::new(params(), 1);
        let at_end = b.passive_moment(130.0);
        let beyond = b.passive_moment(138.0);
        assert!((at_end + 3.0).abs() < 0.01, "{at_end}");
        // e-fold every end_width_deg (8 deg)
        assert!((beyond / at_end - std::f64::consts::E).abs() < 0.01);
        // extension end resists hyperextension
        assert!(b.passive_moment(-8.0) > 7.0);
        // mid-range is nearly free
        assert!(b.passive_moment(60.0).abs() < 0.1);
    }

    #[test]
    fn relaxed_seated_leg_hangs_near_ninety_degrees() {
        let mut b = KneeBody::new(params(), 1);
        for _ in 0..20_000 {
            b.actuate(&[0.0], 1e-3);
        }
        assert!((b.angle_deg() - 90.0).abs() < 3.0, "{}", b.angle_deg());
    }

    #[test]
    fn normal_gait_curve_spans_a_walking_knee_range() {
        let b = KneeBody::new(params(), 1);
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for i in 0..1100 {
            let (a, _) = b.gait_target(i as f64 * 1e-3);
            lo = lo.min(a);
            hi = hi.max(a);
        }
        assert!((4.0..8.0).contains(&lo), "{lo}");
        assert!((58.0..66.0).contains(&hi), "{hi}");
    }

    #[test]
    fn gait_rate_is_the_derivative_of_the_gait_angle() {
        for gait in [Gait::Normal, Gait::Crouch, Gait::StiffKnee] {
            let mut prm = params();
            prm.gait = gait;
            let b = KneeBody::new(prm, 1);
            for i in 0..260 {
                let t = i as f64 * 5e-3;
                let h = 1e-6;
                let fd = (b.gait_target(t + h).0 - b.gait_target(t - h).0) / (2.0 * h);
                let (_, rate) = b.gait_target(t);
                assert!(
                    (rate - fd).abs() < 1e-3 * (1.0 + fd.abs()),
                    "{gait:?} t={t}: {rate} vs {fd}"
                );
            }
        }
    }

    #[test]
    fn one_exponential_passive_moment_matches_the_two_exponential_form() {
        let b = KneeBody::new(params(), 1);
        let p = params();
        for i in -20..=160 {
            let th = i as f64;
            let two = p.end_moment_nm * math::exp((p.extension_end_deg - th) / p.end_width_deg)
                - p.end_moment_nm * math::exp((th - p.flexion_end_deg) / p.end_width_deg);
            let want = two.clamp(-500.0, 500.0);
            assert!(
                (b.passive_moment(th) - want).abs() < 1e-9 * (1.0 + want.abs()),
                "{th}"
            );
        }
    }

    #[test]
    fn motor_torque_follows_the_torque_speed_curve() {
        // At rest: the full command, up to stall.
        assert_eq!(motor_torque(30.0, 0.0), 30.0);
        assert_eq!(motor_torque(60.0, 0.0), 40.0);
        // Driving along the motion at half the no-load speed: half the stall torque.
        let half = NO_LOAD_RAD_S / 2.0;
        assert!((motor_torque(40.0, half) - 20.0).abs() < 1e-9);
        assert!((motor_torque(-40.0, -half) + 20.0).abs() < 1e-9);
        // At and beyond no-load speed: nothing along the motion.
        assert_eq!(motor_torque(40.0, NO_LOAD_RAD_S * 1.2), 0.0);
        // Braking (against the motion) is not limited by the curve.
        assert_eq!(motor_torque(-35.0, half), -35.0);
    }
}
