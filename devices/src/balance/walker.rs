//! The simulated walker on the beam: the lateral inverted pendulum of
//! eq. (2), with the robot's laterally moving mass (eq. 10), driven by a
//! human balance controller and the robot's force.
//!
//! (m_h + m_r) ẍ = m_h g (x − p)/l + F_robot + F_perturbation
//!
//! - Ankle strategy: the walker places the centre of pressure p at its
//!   perceived XCoM plus a proportional correction towards its intended
//!   sway, p = ξ(t − τ) + k (ξ(t − τ) − ξ_sway(t − τ)), limited to the
//!   lateral CoP range under the stance foot. In gait that range is narrower
//!   than the foot (±3 cm by default): the XCoM criterion's base of support
//!   (one foot, 12 cm) is where foot-roll and ankle strategy together can no
//!   longer recover. Placing the CoP at a constant
//!   offset from the XCoM is the control rule of Hof (2008, Hum. Mov. Sci.
//!   27:112, the paper's ref. \[6\]); τ ≈ 200 ms is the latency of lateral
//!   balance responses (Hof, Vermerris & Gjaltema 2010, J. Exp. Biol.
//!   213:2655). With the CoP at its limit the XCoM runs away: balance is lost.
//! - Standing (before and after the walk) the feet are apart and the CoP
//!   range is ±10 cm; only walking puts the feet on the line.
//! - Walking sway: the CoM oscillates laterally once per stride, a few cm
//!   (about ±2 cm; Orendurff et al. 2004, J. Rehabil. Res. Dev. 41:829), at
//!   0.8 strides/s, the cadence of slow treadmill walking near 3 km/h (about
//!   95 steps/min; Öberg, Karsznia & Öberg 1993, J. Rehabil. Res. Dev. 30:210).
//! - Motor noise on the CoP (low-pass filtered Gaussian) and occasional
//!   lateral perturbations (Poisson arrivals, half-sine force pulses of
//!   0.2 s, random side) that make the walker lose balance now and then.
//! - Yielding to the robot: while the walker feels a pelvis force above
//!   `yield_n` (after a 60 ms proprioceptive latency, that of the
//!   short-latency stretch responses), it stops fighting the
//!   fall and lets its CoP return to the middle of the foot, resuming its
//!   ankle strategy one latency after the push has gone, when what it
//!   perceives is no longer older than the push. This is the paper's premise for
//!   the open-loop profile — a passive, falling pendulum while the robot acts
//!   (§2.1: robot and human must not close two loops on the same plant).
//! - A walker whose XCoM passes its step-out distance leaves the line with a
//!   side step: for one step (0.6 s) the CoP may move much further and is
//!   placed beyond the XCoM so as to bring it back towards the line, as a
//!   person stepping off the beam and back would; the robot's end stops
//!   catch anything beyond. A walker being pushed back by the robot keeps its
//!   feet on the line (the study's instruction): a felt push cancels a step.
//! - The force sensor reads the drive's force, which follows its set-point
//!   with a first-order lag (10 ms) and noise; the position encoder has noise.
//!
//! Subject values come from `[balance.body]` of the patient profile: mass,
//! height (the pendulum length defaults to 55 % of it), pendulum length,
//! lateral CoP range, latency, gain, sway, stride rate, noise, perturbation
//! rate and strength. The mass and length default to the model's own values
//! in `[balance.params]`, so one profile describes both.

use crate::end_stop::EndStops;
use thera_engine::device::{Activity, Plant, SenseStatus};
use thera_engine::math;
use thera_engine::patient::{PatientError, PatientProfile};
use thera_engine::rng::Rng;

use super::ROBOT_MASS_KG;
use crate::G;

/// Time constant of the drive's force loop, s.
const FORCE_LAG_S: f64 = 0.010;
/// Duration of one perturbation pulse, s.
const PULSE_S: f64 = 0.2;
/// Duration of a side step off the line, s.
const STEP_S: f64 = 0.6;
/// CoP range standing with the feet apart, m (half width: about half the
/// stance width of a quiet standing adult).
const STANCE_COP_M: f64 = 0.10;
/// Swing time of a side step: the new foot placement takes effect over it, s.
const STEP_SWING_S: f64 = 0.25;
/// CoP gain of a side step (the foot placed beyond the XCoM, back towards the line).
const STEP_GAIN: f64 = 0.4;
/// CoP range during a side step, m (half width).
const STEP_COP_M: f64 = 0.30;

/// Patient-specific values of the simulated walker (`[balance.body]`).
#[derive(Debug, Clone)]
pub struct WalkerParams {
    /// Body mass m_h, kg.
    pub mass_kg: f64,
    /// Body height, m.
    pub height_m: f64,
    /// Pendulum length l (CoM height), m.
    pub pendulum_m: f64,
    /// Lateral range of the centre of pressure under the stance foot, m
    /// (full width; the CoP moves within ±half of it).
    pub cop_range_m: f64,
    /// Latency of the balance response τ, s.
    pub latency_s: f64,
    /// Proportional gain k of the CoP placement, 1.
    pub gain: f64,
    /// Lateral sway amplitude while walking, m.
    pub sway_m: f64,
    /// Strides per second.
    pub stride_hz: f64,
    /// CoP motor noise, m (1 σ of the filtered noise).
    pub cop_noise_m: f64,
    /// Perturbations per minute while walking.
    pub perturb_per_min: f64,
    /// Peak force of a perturbation, N.
    pub perturb_n: f64,
    /// XCoM at which the walker steps off the line, m.
    pub step_out_m: f64,
    /// Force sensor noise, N (1 σ).
    pub force_noise_n: f64,
    /// Position encoder noise, m (1 σ).
    pub position_noise_m: f64,
    /// Felt pelvis force above which the walker yields to the robot, N.
    pub yield_n: f64,
}

/// `[balance.body]` as written in a profile: every key optional, unknown
/// keys refused (the error names the key and lists these).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct WalkerFile {
    height_m: Option<f64>,
    mass_kg: Option<f64>,
    pendulum_m: Option<f64>,
    cop_range_m: Option<f64>,
    latency_s: Option<f64>,
    gain: Option<f64>,
    sway_m: Option<f64>,
    stride_hz: Option<f64>,
    cop_noise_m: Option<f64>,
    perturb_per_min: Option<f64>,
    perturb_n: Option<f64>,
    step_out_m: Option<f64>,
    force_noise_n: Option<f64>,
    position_noise_m: Option<f64>,
    yield_n: Option<f64>,
}

impl WalkerParams {
    /// Read `[balance.body]` of a profile, each value with its accepted range.
    pub fn from_profile(p: &PatientProfile) -> Result<WalkerParams, PatientError> {
        // The balance model's own parameters (`[balance.params]`, checked by
        // the session against the device's ranges) are the walker's defaults.
        let params = p.params("balance")?;
        let param = |k: &str| params.iter().find(|(n, _)| n == k).map(|(_, v)| *v);
        let model_mass = p.in_range(
            ("balance", "params", "subject_mass"),
            param("subject_mass"),
            75.0,
            (20.0, 200.0),
        )?;
        let f: WalkerFile = p.section_as("balance", "body")?;
        let n = |k: &str, v: Option<f64>, d: f64, r: (f64, f64)| {
            p.in_range(("balance", "body", k), v, d, r)
        };
        let height_m = n("height_m", f.height_m, 1.73, (1.0, 2.2))?;
        // The whole-body CoM sits at about 55 % of height (Winter 2009,
        // Biomechanics and Motor Control of Human Movement, ch. 4); the model's
        // own length, when the profile gives one, is the better guess.
        let model_len = p.in_range(
            ("balance", "params", "pendulum_length"),
            param("pendulum_length"),
            0.55 * height_m,
            (0.4, 1.4),
        )?;
        Ok(WalkerParams {
            mass_kg: n("mass_kg", f.mass_kg, model_mass, (20.0, 200.0))?,
            height_m,
            pendulum_m: n("pendulum_m", f.pendulum_m, model_len, (0.4, 1.4))?,
            cop_range_m: n("cop_range_m", f.cop_range_m, 0.06, (0.01, 0.4))?,
            latency_s: n("latency_s", f.latency_s, 0.2, (0.0, 0.5))?,
            gain: n("gain", f.gain, 0.3, (0.0, 1.0))?,
            sway_m: n("sway_m", f.sway_m, 0.02, (0.0, 0.06))?,
            stride_hz: n("stride_hz", f.stride_hz, 0.8, (0.3, 1.5))?,
            cop_noise_m: n("cop_noise_m", f.cop_noise_m, 0.004, (0.0, 0.03))?,
            perturb_per_min: n("perturb_per_min", f.perturb_per_min, 1.0, (0.0, 60.0))?,
            perturb_n: n("perturb_n", f.perturb_n, 40.0, (0.0, 200.0))?,
            step_out_m: n("step_out_m", f.step_out_m, 0.15, (0.05, 0.3))?,
            force_noise_n: n("force_noise_n", f.force_noise_n, 2.0, (0.0, 20.0))?,
            position_noise_m: n(
                "position_noise_m",
                f.position_noise_m,
                0.00001,
                (0.0, 0.005),
            )?,
            yield_n: n("yield_n", f.yield_n, 20.0, (1.0, 300.0))?,
        })
    }
}

/// Proprioceptive latency of the yielding response, s.
const YIELD_LATENCY_S: f64 = 0.06;

/// Most ticks of latency kept (0.5 s at 1 kHz).
const HISTORY: usize = 512;

/// The lateral translation's elastic mechanical end stops, 2 cm beyond the
/// supervised ±0.2 m (our design figures, see the balance limits):
/// 200 kN/m bumpers catch a falling walker within about 1.5 cm,
/// damped at about a third of critical for 80 kg.
pub const END_STOPS: EndStops = EndStops {
    lo: -0.22,
    hi: 0.22,
    stiffness: 200_000.0,
    damping: 2_400.0,
};

/// The simulated walker.
#[derive(Debug, Clone)]
pub struct Walker {
    prm: WalkerParams,
    rng: Rng,
    x: f64,
    v: f64,
    t: f64,
    /// Perceived XCoM minus intended sway, one per tick, ring buffer.
    history: [f64; HISTORY],
    head: usize,
    filled: usize,
    cop_noise: f64,
    force: f64,
    /// Force of the end stops on the pelvis, through the force sensor, N.
    stop_force: f64,
    /// Felt force, one per tick, ring buffer (same head as `history`).
    felt: [f64; HISTORY],
    /// Last time a push above `yield_n` was felt, s.
    felt_until: f64,
    activity: Activity,
    walk_t0: f64,
    pulse: Option<(f64, f64)>,
    step_until: f64,
    seq: u64,
    /// Side steps off the line so far.
    pub step_outs: u32,
    /// Perturbations so far.
    pub perturbations: u32,
}

impl Walker {
    /// The walker for `profile`, seeded.
    pub fn from_profile(profile: &PatientProfile, seed: u64) -> Result<Walker, PatientError> {
        Ok(Self::new(WalkerParams::from_profile(profile)?, seed))
    }

    /// The walker from explicit values.
    pub fn new(prm: WalkerParams, seed: u64) -> Walker {
        Walker {
            prm,
            rng: Rng::fork(seed, 3),
            x: 0.0,
            v: 0.0,
            t: 0.0,
            history: [0.0; HISTORY],
            head: 0,
            filled: 0,
            cop_noise: 0.0,
            force: 0.0,
            stop_force: 0.0,
            felt: [0.0; HISTORY],
            felt_until: f64::NEG_INFINITY,
            activity: Activity::Standing,
            walk_t0: 0.0,
            pulse: None,
            step_until: -1.0,
            seq: 0,
            step_outs: 0,
            perturbations: 0,
        }
    }

    /// ω̃0 of the true body with the robot's moving mass, 1/s.
    pub fn omega(&self) -> f64 {
        (G * self.prm.mass_kg / ((self.prm.mass_kg + ROBOT_MASS_KG) * self.prm.pendulum_m)).sqrt()
    }

    /// True XCoM, m.
    pub fn xcom(&self) -> f64 {
        self.x + self.v / self.omega()
    }

    /// True lateral position and velocity.
    pub fn state(&self) -> (f64, f64) {
        (self.x, self.v)
    }

    /// Start from a given lateral state (tests).
    pub fn set_state(&mut self, x: f64, v: f64) {
        self.x = x;
        self.v = v;
    }

    /// The intended sway's XCoM at `t`, m.
    fn sway_xcom(&self, t: f64) -> f64 {
        if !self.activity.is_walking() || self.prm.sway_m == 0.0 {
            return 0.0;
        }
        let w = std::f64::consts::TAU * self.prm.stride_hz;
        let (s, c) = math::sin_cos(w * (t - self.walk_t0));
        self.prm.sway_m * (s + c * w / self.omega())
    }

    /// The walker's CoP, m: Hof's rule on the delayed XCoM error.
    fn cop(&mut self, delay_ticks: usize, dt: f64) -> f64 {
        let lag = delay_ticks.min(self.filled.saturating_sub(1));
        let idx = (self.head + HISTORY - 1 - lag) % HISTORY;
        let err = self.history[idx];
        let perceived = err + self.sway_xcom(self.t - lag as f64 * dt);
        let felt_lag = ((YIELD_LATENCY_S / dt).round() as usize).min(self.filled.saturating_sub(1));
        let felt = self.felt[(self.head + HISTORY - 1 - felt_lag) % HISTORY];
        // Yield while the push is felt, and for one latency after it, until
        // what the walker perceives postdates the push.
        let yielding =
            felt.abs() > self.prm.yield_n || self.t < self.felt_until + self.prm.latency_s;
        if felt.abs() > self.prm.yield_n {
            self.felt_until = self.t;
            // Pushed back towards the line, the walker keeps its feet on it.
            self.step_until = self.step_until.min(self.t);
        }
        let stepping = self.t < self.step_until;
        // A side step aims the XCoM back at the line, firmly.
        let gain = if stepping { STEP_GAIN } else { self.prm.gain };
        let p = if yielding {
            self.cop_noise
        } else {
            perceived + gain * err + self.cop_noise
        };
        // Standing, the feet are apart (the beam is only walked on).
        let foot = if self.activity.is_walking() {
            self.prm.cop_range_m / 2.0
        } else {
            STANCE_COP_M
        };
        let half = if stepping {
            // The swing foot lands STEP_SWING_S after the step starts; the
            // CoP range widens as it does.
            let landed = ((self.t - (self.step_until - STEP_S)) / STEP_SWING_S).clamp(0.0, 1.0);
            foot + (STEP_COP_M - foot).max(0.0) * landed
        } else {
            foot
        };
        p.clamp(-half, half)
    }
}

impl Plant for Walker {
    fn sensor_names(&self) -> &'static [&'static str] {
        &["position_m", "force_n"]
    }

    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        out[0] = self.x + self.prm.position_noise_m * self.rng.gauss();
        // The sensor sits between the carriage and the pelvis orthosis: it
        // reads the drive's force and, at an end stop, the bumper's.
        out[1] = self.force + self.stop_force + self.prm.force_noise_n * self.rng.gauss();
        self.seq += 1;
        SenseStatus {
            sample_seq: self.seq,
            fault: None,
        }
    }

    fn actuate(&mut self, command: &[f64], dt: f64) {
        // The drive's force loop.
        self.force += (command[0] - self.force) * (dt / (FORCE_LAG_S + dt));
        // What the walker perceives, kept for the latency.
        let xi = self.xcom();
        let err = xi - self.sway_xcom(self.t);
        self.history[self.head] = err;
        self.felt[self.head] = self.force;
        self.head = (self.head + 1) % HISTORY;
        self.filled = (self.filled + 1).min(HISTORY);
        // Motor noise: first-order filtered (2 Hz) white noise of unit variance scaled.
        let a = dt * std::f64::consts::TAU * 2.0;
        let target = self.prm.cop_noise_m * self.rng.gauss() * (2.0 / a).sqrt();
        self.cop_noise += a * (target - self.cop_noise);
        // Perturbations while walking (Poisson arrivals).
        let mut f_pert = 0.0;
        if self.activity.is_walking() && self.prm.perturb_per_min > 0.0 {
            if self.pulse.is_none() && self.rng.uniform() < self.prm.perturb_per_min / 60.0 * dt {
                let side = if self.rng.uniform() < 0.5 { -1.0 } else { 1.0 };
                let amp = self.prm.perturb_n * (0.7 + 0.6 * self.rng.uniform());
                self.pulse = Some((self.t, side * amp));
                self.perturbations += 1;
            }
            if let Some((t0, amp)) = self.pulse {
                let s = self.t - t0;
                if s < PULSE_S {
                    f_pert = amp * math::sin(std::f64::consts::PI * s / PULSE_S);
                } else {
                    self.pulse = None;
                }
            }
        }
        // Stepping off the line when the XCoM is out of reach.
        let assisted = self.t < self.felt_until + self.prm.latency_s;
        if xi.abs() > self.prm.step_out_m && self.t >= self.step_until && !assisted {
            self.step_until = self.t + STEP_S;
            self.step_outs += 1;
        }
        let delay_ticks = (self.prm.latency_s / dt).round() as usize;
        let p = self.cop(delay_ticks, dt);
        let m = self.prm.mass_kg;
        self.stop_force = END_STOPS.force(self.x, self.v);
        let acc =
            (m * G * (self.x - p) / self.prm.pendulum_m + self.force + self.stop_force + f_pert)
                / (m + ROBOT_MASS_KG);
        // Semi-implicit Euler.
        self.v += acc * dt;
        self.x += self.v * dt;
        self.t += dt;
    }

    fn set_activity(&mut self, activity: Activity) {
        if activity.is_walking() && !self.activity.is_walking() {
            self.walk_t0 = self.t;
        }
        self.activity = activity;
    }

    fn is_simulated(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> WalkerParams {
        WalkerParams::from_profile(&PatientProfile::default_patient()).unwrap()
    }

    fn simulate(w: &mut Walker, secs: f64) -> f64 {
        let mut s = [0.0; 2];
        let mut peak: f64 = 0.0;
        for _ in 0..(secs / 1e-3) as usize {
            w.sense(&mut s);
            w.actuate(&[0.0], 1e-3);
            peak = peak.max(w.state().0.abs());
        }
        peak
    }

    #[test]
    fn the_default_walker_stands_and_sways_on_the_line_without_help() {
        let mut w = Walker::new(params(), 3);
        assert!(
            simulate(&mut w, 20.0) < 0.03,
            "quiet standing stays near the line"
        );
        w.set_activity(Activity::Walking);
        let peak = simulate(&mut w, 60.0);
        assert!((0.005..0.15).contains(&peak), "sway of a few cm: {peak}");
    }

    #[test]
    fn the_end_stops_catch_a_falling_walker() {
        // Walking on the line, pushed off at 0.8 m/s with nothing holding
        // the pelvis back: the lateral translation ends at its bumper, and
        // the sensor reads the bumper's push.
        let mut w = Walker::new(params(), 3);
        w.set_activity(Activity::Walking);
        w.set_state(0.15, 0.8);
        let mut peak: f64 = 0.0;
        let mut push: f64 = 0.0;
        let mut out = [0.0; 2];
        for _ in 0..2000 {
            w.actuate(&[0.0], 1e-3);
            w.sense(&mut out);
            peak = peak.max(w.x);
            push = push.min(out[1]);
        }
        assert!(peak > END_STOPS.hi, "it reached the stop: {peak}");
        assert!(peak < END_STOPS.hi + 0.02, "caught within 2 cm: {peak}");
        assert!(push < -100.0, "the bumper's force is measured: {push}");
    }

    #[test]
    fn perturbations_arrive_at_the_profile_rate() {
        let mut prm = params();
        prm.perturb_per_min = 30.0;
        prm.perturb_n = 1.0; // tiny: count arrivals, not their effect
        let mut w = Walker::new(prm, 5);
        w.set_activity(Activity::Walking);
        simulate(&mut w, 60.0);
        // Poisson with mean 30 (less the pulse dead time): within ±4 σ.
        assert!((8..=52).contains(&w.perturbations), "{}", w.perturbations);
    }
}
