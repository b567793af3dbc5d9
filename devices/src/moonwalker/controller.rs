//! The MoonWalker controller (Fig. 7): every tick, the six raw FSR signals
//! are normalised with the calibrated extremes (eq. 8) and low-pass filtered
//! (eq. 9); the foot means (eqs. 10–11) give η (eq. 12); ε = f(η) (eq. 14)
//! gives the pinion reference θ_d (eq. 13), tracked by a PID on the beam
//! position. The stick forces (eq. 4) follow from the measured beam position,
//! and the actuator's mechanical work (eq. 6) is integrated, per report
//! segment, to compare with W = F_b Δh (eq. 7).
//!
//! The actuator's command is a force on the beam (current-controlled motor,
//! pinion and rack); the PID closes the position loop on the absolute encoder.

use thera_engine::device::{Controller, Metric, Notice, SummaryItem, TickIo};

use super::model::{self, LowPass};
use super::{ch, mode, p, END_MARGIN_M, HALF_BEAM_M, PINION_M};

/// Raw sensor indexes (see `walker.rs`).
pub mod sensor {
    /// The six FSR voltages, V: left heel, left fore ×2, right heel, right fore ×2.
    pub const FSR: usize = 0;
    /// Beam position (absolute encoder through the pinion), m.
    pub const X: usize = 6;
    /// Beam tilt (inclinometer), rad.
    pub const TILT: usize = 7;
    /// Balancer cable load cell, N.
    pub const F_B: usize = 8;
}

/// A sensor must span at least this much (V) during calibration.
pub const MIN_SPAN_V: f64 = 0.2;
/// Beam velocity filter cut-off, rad/s (40 Hz).
const VELOCITY_CUTOFF_RAD: f64 = std::f64::consts::TAU * 40.0;
/// Fastest beam reference, m/s: the reference slews no faster.
pub const MAX_REF_SPEED: f64 = 1.2;
/// Largest acceleration of the beam reference, m/s².
pub const MAX_REF_ACCEL: f64 = 25.0;
/// Index of the beam position `x` in `SPEC.limits`.
const X_LIMIT: usize = 0;
/// Centre speed of the protective stop, m/s.
pub const STOP_SPEED: f64 = 0.5;

/// Per report segment: what the summary gives.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Segment {
    /// Time in this segment, s.
    pub time_s: f64,
    /// Net actuator work, J.
    pub work_j: f64,
    /// Positive actuator work (motoring), J.
    pub work_pos_j: f64,
    /// Σ stick force on each leg while that leg is in stance, N·s (left, right).
    pub stance_force_ns: [f64; 2],
    /// Stance time per leg, s.
    pub stance_s: [f64; 2],
    /// Σ stick force on the swing leg during single support, N·s.
    pub swing_force_ns: f64,
    /// Single-support time, s.
    pub swing_s: f64,
    /// Largest stick force on a swing leg, N.
    pub swing_peak_n: f64,
    /// Σ (x_ref − x)², m²·s.
    pub track_sq: f64,
}

/// The MoonWalker controller.
#[derive(Debug, Clone)]
pub struct MoonWalkerController {
    mode: usize,
    filters: [LowPass; 6],
    p_min: [f64; 6],
    p_max: [f64; 6],
    calibrated: bool,
    /// Calibration running: end time (set on the first tick) and duration.
    calibrating: Option<(Option<f64>, f64)>,
    eta: f64,
    x_ref: f64,
    v_ref: f64,
    prev_x: Option<f64>,
    v: f64,
    integral: f64,
    last_force: f64,
    work: f64,
    /// Report segments: level, stairs up, stairs down, other.
    pub segments: [Segment; 4],
    stop_from: Option<f64>,
}

impl Default for MoonWalkerController {
    fn default() -> Self {
        Self::new()
    }
}

impl MoonWalkerController {
    /// A controller with the actuator off, uncalibrated.
    pub fn new() -> MoonWalkerController {
        MoonWalkerController {
            mode: mode::CENTER,
            filters: [LowPass::new(); 6],
            p_min: [f64::INFINITY; 6],
            p_max: [f64::NEG_INFINITY; 6],
            calibrated: false,
            calibrating: None,
            eta: 0.0,
            x_ref: 0.0,
            v_ref: 0.0,
            prev_x: None,
            v: 0.0,
            integral: 0.0,
            last_force: 0.0,
            work: 0.0,
            segments: [Segment::default(); 4],
            stop_from: None,
        }
    }

    /// The calibrated extremes (p_min, p_max) of each sensor.
    pub fn calibration(&self) -> ([f64; 6], [f64; 6], bool) {
        (self.p_min, self.p_max, self.calibrated)
    }

    /// The pinion angle range of eq. (13): ε = ±1 at the travel less its margin.
    pub fn theta_range() -> (f64, f64) {
        let t = (HALF_BEAM_M - END_MARGIN_M) / PINION_M;
        (-t, t)
    }

    /// Sensor chain, eqs. (8)–(12), and the measured beam state.
    fn sense(&mut self, io: &mut TickIo<'_>) -> (f64, f64) {
        let raw = &io.sensors[sensor::FSR..sensor::FSR + 6];
        if let Some((end, duration)) = &mut self.calibrating {
            let end_t = *end.get_or_insert(io.t + *duration);
            for (i, r) in raw.iter().enumerate() {
                self.p_min[i] = self.p_min[i].min(*r);
                self.p_max[i] = self.p_max[i].max(*r);
            }
            if io.t + 1e-9 >= end_t {
                self.calibrating = None;
                self.calibrated = (0..6).all(|i| self.p_max[i] - self.p_min[i] >= MIN_SPAN_V);
                if !self.calibrated {
                    io.notices.push(Notice {
                        code: "calibration_failed",
                        what: "calibration failed: a pressure sensor barely changed (shift the weight from foot to foot during calibrate, check the sensor)",
                        value: (0..6)
                            .map(|i| self.p_max[i] - self.p_min[i])
                            .fold(f64::INFINITY, f64::min),
                    });
                }
            }
        }
        let f0 = io.params[p::CUTOFF];
        let mut filtered = [0.0; 6];
        for (i, r) in raw.iter().enumerate() {
            let n = if self.calibrated {
                model::normalise(*r, self.p_min[i], self.p_max[i])
            } else {
                0.0
            };
            filtered[i] = self.filters[i].step(n, f0, io.dt);
        }
        let pl = model::foot(&filtered[..3]);
        let pr = model::foot(&filtered[3..]);
        if let Some(e) = model::eta(pl, pr) {
            self.eta = e;
        }
        let x = io.sensors[sensor::X];
        let raw_v = self.prev_x.map_or(0.0, |a| (x - a) / io.dt);
        self.prev_x = Some(x);
        let alpha = io.dt * VELOCITY_CUTOFF_RAD / (io.dt * VELOCITY_CUTOFF_RAD + 1.0);
        self.v += alpha * (raw_v - self.v);
        let f_b = io.sensors[sensor::F_B];
        let tilt = io.sensors[sensor::TILT];
        let eps_meas = (x / (HALF_BEAM_M - END_MARGIN_M)).clamp(-1.0, 1.0);
        let (fl, fr) = model::stick_forces(eps_meas, f_b);
        let t = &mut *io.telemetry;
        t[ch::P1..ch::P1 + 6].copy_from_slice(&filtered);
        t[ch::P_LEFT] = pl;
        t[ch::P_RIGHT] = pr;
        t[ch::ETA] = self.eta;
        t[ch::X] = x;
        t[ch::V] = self.v;
        t[ch::TILT] = tilt.to_degrees();
        t[ch::F_LEFT] = fl;
        t[ch::F_RIGHT] = fr;
        t[ch::F_B] = f_b;
        // |F_a| = F_b |sin θ|, eq. (4); its sign depends on the direction of
        // u. With x and the tilt both positive to the right, holding the cart
        // takes +F_b sin θ (towards the higher end), the opposite of F_a.
        t[ch::F_A] = -model::actuator_force(f_b, tilt);
        t[ch::CALIBRATED] = if self.calibrated { 1.0 } else { 0.0 };
        (pl, pr)
    }

    /// The PID on the beam position towards `target`, N. The reference moves
    /// with bounded speed and acceleration (it brakes in time to stop at the
    /// target, never overshooting it), and the PID acts on the error to that
    /// reference, with the holding force of eq. (4) fed forward.
    fn pid(&mut self, io: &TickIo<'_>, target: f64, max_speed: f64, window: bool) -> f64 {
        // Running (`window`): never aim outside the beam's position
        // envelope in force, nor keep a reference that a narrowed envelope
        // has left behind. The protective stop takes nothing from the
        // envelope: it goes to the centre, as documented, wherever a window
        // lies (one away from the centre drove the beam 50 mm off it at
        // 1 m/s and held it there).
        let target = if window {
            let (lo, hi) = io.envelope.limit(X_LIMIT);
            self.x_ref = self.x_ref.clamp(lo, hi);
            target.clamp(lo, hi)
        } else {
            target
        };
        let e_target = target - self.x_ref;
        let brake = (2.0 * MAX_REF_ACCEL * e_target.abs()).sqrt();
        let want = e_target.signum() * max_speed.min(brake);
        let dv = MAX_REF_ACCEL * io.dt;
        self.v_ref += (want - self.v_ref).clamp(-dv, dv);
        let mut next = self.x_ref + self.v_ref * io.dt;
        if (target - next) * e_target <= 0.0 {
            // Arrived (or would pass): stop exactly at the target.
            next = target;
            self.v_ref = 0.0;
        }
        self.x_ref = next;
        let x = io.telemetry[ch::X];
        let e = self.x_ref - x;
        let limit = io.envelope.actuator_max(0);
        self.integral = (self.integral + io.params[p::KI] * e * io.dt).clamp(-limit, limit);
        // Feed-forward of eq. (4): the force that holds the cart on the tilted beam.
        let hold = io.telemetry[ch::F_A];
        (hold + io.params[p::KP] * e + self.integral + io.params[p::KD] * (self.v_ref - self.v))
            .clamp(-limit, limit)
    }

    /// Report bookkeeping: energy, unloading, swing residual, tracking.
    fn account(&mut self, io: &TickIo<'_>, force: f64, pl: f64, pr: f64) {
        let dt = io.dt;
        let dw = force * self.v * dt;
        self.work += dw;
        let seg = &mut self.segments[(io.params[p::SEGMENT].round() as usize).min(3)];
        seg.time_s += dt;
        seg.work_j += dw;
        seg.work_pos_j += dw.max(0.0);
        let thr = io.params[p::SWING_THRESHOLD];
        let (fl, fr) = (io.telemetry[ch::F_LEFT], io.telemetry[ch::F_RIGHT]);
        let stance = [pl >= thr, pr >= thr];
        for (k, f) in [fl, fr].into_iter().enumerate() {
            if stance[k] {
                seg.stance_force_ns[k] += f * dt;
                seg.stance_s[k] += dt;
            }
        }
        if stance[0] != stance[1] {
            let swing_force = if stance[0] { fr } else { fl };
            seg.swing_force_ns += swing_force * dt;
            seg.swing_s += dt;
            seg.swing_peak_n = seg.swing_peak_n.max(swing_force);
        }
        let e = self.x_ref - io.telemetry[ch::X];
        seg.track_sq += e * e * dt;
    }
}

impl Controller for MoonWalkerController {
    fn set_mode(&mut self, mode: usize, telemetry: &[f64]) {
        if self.mode != mode {
            // Start the new mode from where the beam is, without a jump.
            self.x_ref = telemetry[ch::X];
            self.v_ref = 0.0;
            self.integral = 0.0;
        }
        self.mode = mode;
    }

    fn start_primitive(&mut self, _primitive: usize, args: &[f64], _telemetry: &[f64]) {
        // calibrate(duration_s): the extremes are recorded afresh.
        self.p_min = [f64::INFINITY; 6];
        self.p_max = [f64::NEG_INFINITY; 6];
        self.calibrated = false;
        self.calibrating = Some((None, args[0]));
    }

    fn busy(&self) -> bool {
        self.calibrating.is_some()
    }

    fn update(&mut self, io: &mut TickIo<'_>) {
        let (pl, pr) = self.sense(io);
        let (tmin, tmax) = Self::theta_range();
        let eps = match self.mode {
            mode::SUPPORT if self.calibrated => model::shape(self.eta, io.params[p::TAU]),
            _ => 0.0,
        };
        let theta_d = model::theta_d(eps, tmin, tmax);
        let force = if self.mode == mode::OFF {
            self.x_ref = io.telemetry[ch::X];
            self.v_ref = 0.0;
            self.integral = 0.0;
            0.0
        } else {
            self.pid(io, PINION_M * theta_d, MAX_REF_SPEED, true)
        };
        io.command[0] = force;
        self.last_force = force;
        self.account(io, force, pl, pr);
        let t = &mut *io.telemetry;
        t[ch::EPSILON] = eps;
        t[ch::THETA_D] = theta_d;
        t[ch::X_REF] = self.x_ref;
        t[ch::WORK] = self.work;
    }

    fn protective_stop(&mut self, io: &mut TickIo<'_>, since: f64) {
        self.calibrating = None;
        let (pl, pr) = self.sense(io);
        let x = io.telemetry[ch::X];
        let force = if !x.is_finite() || !self.v.is_finite() {
            // Position unknown: the actuator is switched off.
            self.integral = 0.0;
            0.0
        } else {
            if self.stop_from.is_none() {
                self.stop_from = Some(since);
                self.x_ref = x;
                self.v_ref = self.v;
            }
            self.pid(io, 0.0, STOP_SPEED, false)
        };
        io.command[0] = force;
        self.last_force = force;
        if x.is_finite() {
            self.account(io, force, pl, pr);
        }
        let t = &mut *io.telemetry;
        t[ch::EPSILON] = 0.0;
        t[ch::THETA_D] = 0.0;
        t[ch::X_REF] = self.x_ref;
        t[ch::WORK] = self.work;
    }

    fn metrics(&self) -> Vec<Metric> {
        // Over every segment walked.
        let all = self.segments.iter();
        let sum = |f: &dyn Fn(&Segment) -> f64| all.clone().map(f).sum::<f64>();
        let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
        let time = sum(&|s| s.time_s);
        vec![
            Metric::new("calibrated", "1", if self.calibrated { 1.0 } else { 0.0 }),
            Metric::new("walking_s", "s", time),
            Metric::new(
                "unloading_left_n",
                "N",
                ratio(sum(&|s| s.stance_force_ns[0]), sum(&|s| s.stance_s[0])),
            ),
            Metric::new(
                "unloading_right_n",
                "N",
                ratio(sum(&|s| s.stance_force_ns[1]), sum(&|s| s.stance_s[1])),
            ),
            Metric::new(
                "swing_force_mean_n",
                "N",
                ratio(sum(&|s| s.swing_force_ns), sum(&|s| s.swing_s)),
            ),
            Metric::new(
                "swing_force_peak_n",
                "N",
                all.clone().map(|s| s.swing_peak_n).fold(0.0, f64::max),
            ),
            Metric::new("work_j", "J", sum(&|s| s.work_j)),
            Metric::new("work_motoring_j", "J", sum(&|s| s.work_pos_j)),
            Metric::new(
                "tracking_rms_mm",
                "mm",
                ratio(sum(&|s| s.track_sq), time).sqrt() * 1000.0,
            ),
        ]
    }

    fn summary(&self) -> Vec<SummaryItem> {
        let item = |label: &str, value: String| SummaryItem {
            label: label.to_string(),
            value,
        };
        let names = ["level", "stairs up", "stairs down", "other"];
        let mut out = vec![item(
            "calibrated",
            if self.calibrated { "yes" } else { "no" }.to_string(),
        )];
        for (i, s) in self.segments.iter().enumerate() {
            if s.time_s <= 0.0 {
                continue;
            }
            let mean = |ns: f64, t: f64| if t > 0.0 { ns / t } else { 0.0 };
            out.push(item(
                &format!("{} ({:.0} s)", names[i], s.time_s),
                format!(
                    "unloading L {:.0} N / R {:.0} N; swing leg {:.1} N mean, {:.0} N peak; actuator {:.1} J net ({:.1} J motoring); tracking {:.1} mm RMS",
                    mean(s.stance_force_ns[0], s.stance_s[0]),
                    mean(s.stance_force_ns[1], s.stance_s[1]),
                    mean(s.swing_force_ns, s.swing_s),
                    s.swing_peak_n,
                    s.work_j,
                    s.work_pos_j,
                    (s.track_sq / s.time_s).sqrt() * 1000.0
                ),
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::moonwalker::SPEC;

    #[test]
    fn the_position_limit_index_names_the_beam_position() {
        assert_eq!(SPEC.limits[X_LIMIT].channel, "x");
    }
}
