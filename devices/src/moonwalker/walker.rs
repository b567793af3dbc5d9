//! The simulated MoonWalker user and the beam mechanism.
//!
//! - Gait: each foot is in stance 60 % of the cycle, the two stances offset
//!   by half a cycle, which leaves two double-support periods of 10 % each
//!   (Perry & Burnfield, Gait Analysis, 2010: stance ≈ 60 %, double support
//!   ≈ 10–12 % twice). Cadence from the profile (95 steps/min by default,
//!   slow walking). In double support the load passes linearly from the
//!   trailing to the leading foot; in single support the stance foot carries
//!   the body weight with the two-hump vertical force (±10 %).
//! - Within a foot's stance the load moves from the heel (loading response)
//!   to the forefoot (push-off); the two forefoot sensors share the forefoot
//!   load unequally (60/40).
//! - A weak leg (profile) has a shorter stance, the strong leg a longer one.
//! - Standing, the walker shifts its weight from foot to foot (±45 % at
//!   0.25 Hz) — what calibration needs; seated, the feet carry nothing.
//! - Stairs (up or down) are climbed step over step, Δh per step; slopes
//!   likewise with Δh = grade × step length (6 % and 0.6 m by default); the
//!   swing foot clears by 5 cm. The sticks stand on the shoes, so the beam tilts by
//!   the feet's height difference: sin θ = (z_r − z_l)/2l.
//! - What the user's feet feel is their share of the weight less the stick
//!   force on that side (eq. 4, from the beam position); a stick pushing
//!   more than its leg's share lifts that leg: the residual force on a swing
//!   leg.
//! - FSR non-idealities: per-sensor gain (±30 %) and offset, a saturating
//!   response (1 − e^{−F/300 N}), noise — why the paper normalises and filters.
//! - The beam: the actuator moves the cart along the beam (x, the cart's
//!   place from the beam's centre, right +; x = +l puts all of F_b on the
//!   right stick, as ε = x/l in eq. 4). 2 kg reflected mass, viscous and
//!   Coulomb friction; the balancer pushes the cart towards the lower end with
//!   F_b sin θ; mechanical end stops at ±152 mm.

use thera_engine::device::{Activity, Plant, SenseStatus};
use thera_engine::math;
use thera_engine::patient::{PatientError, PatientProfile};
use thera_engine::rng::Rng;

use super::{END_MARGIN_M, HALF_BEAM_M};

use crate::G;
/// Reflected mass of the beam, rack and motor at the rack, kg (our estimate).
const BEAM_MASS: f64 = 2.0;
/// Viscous friction of the beam guide, N·s/m (our estimate).
const BEAM_VISCOUS: f64 = 20.0;
/// Coulomb friction of the beam guide, N (our estimate).
const BEAM_COULOMB: f64 = 5.0;
/// Mechanical end stops, m.
const END_STOP: f64 = 0.152;
/// FSR saturation force, N.
const FSR_SAT_N: f64 = 300.0;
/// FSR full-scale voltage, V.
const FSR_FULL_V: f64 = 4.0;
/// Swing foot clearance, m.
const CLEARANCE: f64 = 0.05;

/// Which leg is weak.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// Neither.
    None,
    /// The left leg.
    Left,
    /// The right leg.
    Right,
}

/// Patient-specific values (`[moonwalker.body]`).
#[derive(Debug, Clone)]
pub struct WalkerParams {
    /// Body mass, kg.
    pub mass_kg: f64,
    /// Load carried, kg.
    pub load_kg: f64,
    /// Balancer force set for this user, N (≤ 320 N).
    pub support_n: f64,
    /// Steps per minute.
    pub cadence_spm: f64,
    /// The weak leg.
    pub weak: Side,
    /// Stance fraction of the weak leg (the other gets 1.2 − this).
    pub weak_stance: f64,
    /// Step height of stairs, m.
    pub stair_height_m: f64,
    /// Grade of slopes (rise over run).
    pub slope_grade: f64,
    /// Step length, m.
    pub step_length_m: f64,
    /// FSR noise, V (1 σ).
    pub fsr_noise_v: f64,
}

/// `[moonwalker.body]` as written in a profile: every key optional, unknown
/// keys refused (the error names the key and lists these).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct WalkerFile {
    mass_kg: Option<f64>,
    load_kg: Option<f64>,
    support_n: Option<f64>,
    cadence_spm: Option<f64>,
    weak_leg: Option<Side>,
    weak_stance: Option<f64>,
    stair_height_m: Option<f64>,
    slope_grade: Option<f64>,
    step_length_m: Option<f64>,
    fsr_noise_v: Option<f64>,
}

impl WalkerParams {
    /// Read `[moonwalker.body]`, each value with its accepted range.
    pub fn from_profile(p: &PatientProfile) -> Result<WalkerParams, PatientError> {
        let f: WalkerFile = p.section_as("moonwalker", "body")?;
        let n = |k: &str, v: Option<f64>, d: f64, r: (f64, f64)| {
            p.in_range(("moonwalker", "body", k), v, d, r)
        };
        Ok(WalkerParams {
            mass_kg: n("mass_kg", f.mass_kg, 75.0, (30.0, 150.0))?,
            load_kg: n("load_kg", f.load_kg, 0.0, (0.0, 60.0))?,
            support_n: n(
                "support_n",
                f.support_n,
                200.0,
                (0.0, super::BALANCER_MAX_N),
            )?,
            cadence_spm: n("cadence_spm", f.cadence_spm, 95.0, (40.0, 130.0))?,
            weak: f.weak_leg.unwrap_or(Side::None),
            weak_stance: n("weak_stance", f.weak_stance, 0.6, (0.5, 0.6))?,
            stair_height_m: n("stair_height_m", f.stair_height_m, 0.17, (0.05, 0.22))?,
            slope_grade: n("slope_grade", f.slope_grade, 0.06, (0.0, 0.15))?,
            step_length_m: n("step_length_m", f.step_length_m, 0.6, (0.3, 0.9))?,
            fsr_noise_v: n("fsr_noise_v", f.fsr_noise_v, 0.02, (0.0, 0.3))?,
        })
    }
}

/// The simulated user and mechanism.
#[derive(Debug, Clone)]
pub struct Walker {
    prm: WalkerParams,
    rng: Rng,
    gain: [f64; 6],
    offset: [f64; 6],
    t: f64,
    activity: Activity,
    walk_t0: f64,
    /// Ground height under each foot's current placement, m (left, right).
    ground: [f64; 2],
    /// Height the swinging foot started from and is going to.
    swing_from: [f64; 2],
    swing_to: [f64; 2],
    was_stance: [bool; 2],
    x: f64,
    v: f64,
    seq: u64,
    /// Steps taken on stairs (placements).
    pub stair_steps: u32,
    /// Last foot heights (left, right), m.
    pub feet: [f64; 2],
    /// The gait at time `.0` (sensing and actuation ask for it in the same
    /// tick; `set_activity` forgets it).
    gait_at: Option<(f64, Gait)>,
}

/// Per foot: Some(phase within its stance, 0..1) or None in swing; the
/// weight shares; the swing progress.
type Gait = ([Option<f64>; 2], [f64; 2], [f64; 2]);

/// Smoothstep on [0, 1].
fn smooth(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

impl Walker {
    /// The walker for `profile`, seeded.
    pub fn from_profile(profile: &PatientProfile, seed: u64) -> Result<Walker, PatientError> {
        Ok(Self::new(WalkerParams::from_profile(profile)?, seed))
    }

    /// The walker from explicit values.
    pub fn new(prm: WalkerParams, seed: u64) -> Walker {
        let mut rng = Rng::fork(seed, 4);
        let mut gain = [0.0; 6];
        let mut offset = [0.0; 6];
        for i in 0..6 {
            gain[i] = 0.7 + 0.6 * rng.uniform();
            offset[i] = 0.05 + 0.35 * rng.uniform();
        }
        Walker {
            prm,
            rng,
            gain,
            offset,
            t: 0.0,
            activity: Activity::Standing,
            walk_t0: 0.0,
            ground: [0.0; 2],
            swing_from: [0.0; 2],
            swing_to: [0.0; 2],
            was_stance: [true; 2],
            x: 0.0,
            v: 0.0,
            seq: 0,
            stair_steps: 0,
            feet: [0.0; 2],
            gait_at: None,
        }
    }

    /// Total weight on the feet and sticks, N.
    pub fn weight(&self) -> f64 {
        (self.prm.mass_kg + self.prm.load_kg) * G
    }

    /// The balancer force, N.
    pub fn balancer(&self) -> f64 {
        self.prm.support_n
    }

    /// Beam position and velocity.
    pub fn beam(&self) -> (f64, f64) {
        (self.x, self.v)
    }

    fn stance_fraction(&self, side: usize) -> f64 {
        let weak_side = match self.prm.weak {
            Side::Left => Some(0),
            Side::Right => Some(1),
            Side::None => None,
        };
        match weak_side {
            Some(w) if w == side => self.prm.weak_stance,
            Some(_) => 1.2 - self.prm.weak_stance,
            None => 0.6,
        }
    }

    /// Gait state: per foot, Some(phase within its stance, 0..1) or None in
    /// swing with the swing progress; and the weight shares.
    fn gait(&self) -> Gait {
        if self.activity == Activity::Seated {
            return ([Some(0.5); 2], [0.0; 2], [0.0; 2]);
        }
        if !self.activity.is_walking() {
            let shift = 0.45 * math::sin(std::f64::consts::TAU * 0.25 * self.t);
            return ([Some(0.5); 2], [0.5 - shift, 0.5 + shift], [0.0; 2]);
        }
        let cycle = 120.0 / self.prm.cadence_spm;
        let ph = ((self.t - self.walk_t0) / cycle).rem_euclid(1.0);
        let mut stance = [None; 2];
        let mut swing = [0.0; 2];
        for side in 0..2 {
            let start = if side == 0 { 0.0 } else { 0.5 };
            let len = self.stance_fraction(side);
            let local = (ph - start).rem_euclid(1.0);
            if local < len {
                stance[side] = Some(local / len);
            } else {
                swing[side] = (local - len) / (1.0 - len);
            }
        }
        let mut share = [0.0; 2];
        match (stance[0], stance[1]) {
            (Some(_), Some(_)) => {
                // Double support: the leading foot is the one whose stance began last.
                let cycle_l = (ph).rem_euclid(1.0);
                let cycle_r = (ph - 0.5).rem_euclid(1.0);
                let (lead, since) = if cycle_l < cycle_r {
                    (0, cycle_l)
                } else {
                    (1, cycle_r)
                };
                let ds = (self.stance_fraction(1 - lead) - 0.5).max(0.02);
                let k = smooth(since / ds);
                share[lead] = k;
                share[1 - lead] = 1.0 - k;
            }
            (Some(s), None) => share[0] = 1.0 + 0.1 * math::cos(std::f64::consts::TAU * s),
            (None, Some(s)) => share[1] = 1.0 + 0.1 * math::cos(std::f64::consts::TAU * s),
            (None, None) => {}
        }
        (stance, share, swing)
    }

    /// The gait now, computed once a tick.
    fn gait_now(&mut self) -> Gait {
        match self.gait_at {
            Some((t, g)) if t == self.t => g,
            _ => {
                let g = self.gait();
                self.gait_at = Some((self.t, g));
                g
            }
        }
    }

    /// Heel share of a foot's load at `s` through its stance.
    fn heel(s: f64) -> f64 {
        1.0 / (1.0 + math::exp((s - 0.35) / 0.06))
    }
}

impl Plant for Walker {
    fn sensor_names(&self) -> &'static [&'static str] {
        &[
            "fsr1_v",
            "fsr2_v",
            "fsr3_v",
            "fsr4_v",
            "fsr5_v",
            "fsr6_v",
            "beam_m",
            "tilt_rad",
            "balancer_n",
        ]
    }

    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        let (stance, share, _) = self.gait_now();
        let eps = (self.x / (HALF_BEAM_M - END_MARGIN_M)).clamp(-1.0, 1.0);
        let (fl, fr) = super::model::stick_forces(eps, self.prm.support_n);
        let w = self.weight();
        let legs = [(w * share[0] - fl).max(0.0), (w * share[1] - fr).max(0.0)];
        for side in 0..2 {
            let (heel, fore) = match stance[side] {
                Some(s) => {
                    let heel = Self::heel(s);
                    (heel, 1.0 - heel)
                }
                None => (0.0, 0.0),
            };
            let zones = [heel, 0.6 * fore, 0.4 * fore];
            for (k, z) in zones.iter().enumerate() {
                let i = side * 3 + k;
                let f = legs[side] * z;
                // An unloaded sensor (a foot in swing) reads its offset: the
                // saturating response is 0 there, without its exponential.
                let response = if f > 0.0 {
                    1.0 - math::exp(-f / FSR_SAT_N)
                } else {
                    0.0
                };
                out[i] = self.offset[i]
                    + self.gain[i] * FSR_FULL_V * response
                    + self.prm.fsr_noise_v * self.rng.gauss();
            }
        }
        let tilt =
            math::asin(((self.feet[1] - self.feet[0]) / (2.0 * HALF_BEAM_M)).clamp(-0.9, 0.9));
        out[6] = self.x + 1e-5 * self.rng.gauss();
        out[7] = tilt + 0.002 * self.rng.gauss();
        out[8] = self.prm.support_n + 1.0 * self.rng.gauss();
        self.seq += 1;
        SenseStatus {
            sample_seq: self.seq,
            fault: None,
        }
    }

    fn actuate(&mut self, command: &[f64], dt: f64) {
        // Feet: placements and swing heights.
        let (stance, _, swing) = self.gait_now();
        let rise = match self.activity {
            Activity::StairsUp => self.prm.stair_height_m,
            Activity::StairsDown => -self.prm.stair_height_m,
            Activity::SlopeUp => self.prm.slope_grade * self.prm.step_length_m,
            Activity::SlopeDown => -self.prm.slope_grade * self.prm.step_length_m,
            _ => 0.0,
        };
        for side in 0..2 {
            let in_stance = stance[side].is_some();
            if self.was_stance[side] && !in_stance {
                // Lift-off: the next placement, step over step.
                self.swing_from[side] = self.ground[side];
                self.swing_to[side] = if rise == 0.0 {
                    self.ground[side]
                } else {
                    self.ground[1 - side] + rise
                };
            }
            if !self.was_stance[side] && in_stance {
                self.ground[side] = self.swing_to[side];
                if rise != 0.0 {
                    self.stair_steps += 1;
                }
            }
            self.was_stance[side] = in_stance;
            self.feet[side] = if in_stance {
                self.ground[side]
            } else {
                let u = swing[side];
                let from = self.swing_from[side];
                let to = self.swing_to[side];
                from + (to - from) * smooth(u) + CLEARANCE * math::sin(std::f64::consts::PI * u)
            };
        }
        // The beam.
        let sin_tilt = ((self.feet[1] - self.feet[0]) / (2.0 * HALF_BEAM_M)).clamp(-0.9, 0.9);
        // The balancer pushes the cart down, i.e. towards the lower end of
        // the tilted beam (x is the cart's place on the beam, right +).
        let along = -self.prm.support_n * sin_tilt;
        let friction = BEAM_VISCOUS * self.v + BEAM_COULOMB * (self.v / 0.005).clamp(-1.0, 1.0);
        let acc = (command[0] + along - friction) / BEAM_MASS;
        self.v += acc * dt;
        self.x += self.v * dt;
        if self.x.abs() > END_STOP {
            self.x = self.x.clamp(-END_STOP, END_STOP);
            self.v = 0.0;
        }
        self.t += dt;
    }

    fn set_activity(&mut self, activity: Activity) {
        if activity.is_walking() && !self.activity.is_walking() {
            self.walk_t0 = self.t;
        }
        self.activity = activity;
        self.gait_at = None;
    }

    fn is_simulated(&self) -> bool {
        true
    }
}
