//! The ankle platform's controller.
//!
//! Every tick it estimates the ankle angles from the measured leg lengths and
//! yaw (tripod forward kinematics, then the foot model), and commands leg
//! lengths and yaw for the reference (foot model → sole orientation →
//! tripod pose of eqs. 2–5 → leg lengths of eq. 3). In `position` mode the
//! reference follows `move_to` ramps; in `compliant` mode it moves with the
//! torque the foot applies (an admittance), so the patient's active motion
//! is followed with low impedance. Leg set-points never move faster than the
//! legs can, nor leave the stroke.

use thera_engine::device::{Controller, Metric, SummaryItem, TickIo};

use super::kinematics::{top_rotation, workspace, Foot, FootAxes, Forward, Tripod};
use super::LEG_SPEED;
use super::{ch, mode, p, STROKE, TARGET_MARGIN};

/// Raw sensor indexes (see `body.rs`).
pub mod sensor {
    /// Leg lengths, m (three).
    pub const LEG: usize = 0;
    /// Yaw, deg.
    pub const YAW: usize = 3;
    /// Torque about the UAJ, Nm.
    pub const TORQUE_DP: usize = 4;
    /// Torque about the STJ, Nm.
    pub const TORQUE_IE: usize = 5;
}

/// Protective stop: reference speed per Nm the foot applies, deg/s per Nm.
const STOP_ADMITTANCE: f64 = 1.0;
/// Protective stop: fastest the reference yields to the foot, deg/s (below
/// the 5 deg/s at which the ankle counts as at rest).
pub const STOP_YIELD_SPEED: f64 = 3.0;
/// Velocity estimate cut-off, rad/s (20 Hz).
const VELOCITY_CUTOFF_RAD: f64 = std::f64::consts::TAU * 20.0;

/// A reference ramp.
#[derive(Debug, Clone, Copy)]
struct Ramp {
    from: [f64; 2],
    to: [f64; 2],
    t0: Option<f64>,
    duration: f64,
}

/// The ankle platform's controller.
#[derive(Debug, Clone)]
pub struct AnkleController {
    foot: Foot,
    tripod: Tripod,
    mode: usize,
    reference: [f64; 2],
    ramp: Option<Ramp>,
    paused: bool,
    /// The tripod's last solved pose and its Jacobian, the next solve's start.
    solved: Forward,
    angles: [f64; 2],
    prev: Option<[f64; 2]>,
    vel: [f64; 2],
    cmd: [f64; 4],
    /// The last reference solved for, with its legs and yaw (`command_for`).
    solved_reference: Option<([f64; 2], [f64; 3], f64)>,
    det0: f64,
    stopping: bool,
    // Summary.
    rom: [(f64, f64); 2],
    peak_torque: [f64; 2],
    peak_leg_speed: f64,
    least_sing: f64,
}

impl AnkleController {
    /// A controller for a foot with `axes`, at neutral.
    pub fn new(axes: FootAxes) -> AnkleController {
        let tripod = Tripod::default();
        let det0 = tripod.singularity_det(0.0, 0.0, tripod.z0).abs().max(1e-12);
        let legs = tripod.legs(0.0, 0.0, tripod.z0);
        AnkleController {
            foot: Foot::new(axes),
            tripod,
            mode: mode::POSITION,
            reference: [0.0; 2],
            ramp: None,
            paused: false,
            solved: Forward {
                pose: [0.0, 0.0, tripod.z0],
                jacobian: tripod.legs_and_jacobian(0.0, 0.0, tripod.z0).1,
            },
            angles: [0.0; 2],
            prev: None,
            vel: [0.0; 2],
            cmd: [legs[0], legs[1], legs[2], 0.0],
            solved_reference: None,
            det0,
            stopping: false,
            rom: [(f64::INFINITY, f64::NEG_INFINITY); 2],
            peak_torque: [0.0; 2],
            peak_leg_speed: 0.0,
            least_sing: f64::INFINITY,
        }
    }

    /// Leg lengths and yaw (deg) that put the sole at `angles` (deg).
    pub fn command_for(&self, angles: [f64; 2]) -> ([f64; 3], f64) {
        let (dp, ie) = (angles[0].to_radians(), angles[1].to_radians());
        let (sole, r) = self.foot.pose(dp, ie);
        let z = self.tripod.z0 + sole.z - self.foot.neutral_sole_point().z;
        let (tilt, yaw) = Tripod::tilt_for(&r);
        let [gx, gy] = tilt.gibbs();
        (self.tripod.legs_at(gx, gy, z), yaw.to_degrees())
    }

    /// Estimate the ankle angles from the sensors; fill the measurement channels.
    fn estimate(&mut self, io: &mut TickIo<'_>) {
        let legs = [
            io.sensors[sensor::LEG],
            io.sensors[sensor::LEG + 1],
            io.sensors[sensor::LEG + 2],
        ];
        let yaw = io.sensors[sensor::YAW];
        if legs.iter().all(|l| l.is_finite()) {
            if let Some(solved) = self.tripod.forward_from(legs, &self.solved) {
                self.solved = solved;
            }
        }
        let [gx, gy, _] = self.solved.pose;
        let r = top_rotation(gx, gy, yaw.to_radians());
        let guess = (self.angles[0].to_radians(), self.angles[1].to_radians());
        let (dp, ie) = self.foot.angles_for(&r, guess);
        // Non-finite sensors make non-finite angles: the supervisor sees them.
        let finite = legs.iter().all(|l| l.is_finite()) && yaw.is_finite();
        self.angles = if finite {
            [dp.to_degrees(), ie.to_degrees()]
        } else {
            [f64::NAN; 2]
        };
        let alpha = io.dt * VELOCITY_CUTOFF_RAD / (io.dt * VELOCITY_CUTOFF_RAD + 1.0);
        if let Some(prev) = self.prev {
            for ((v, now), before) in self.vel.iter_mut().zip(self.angles).zip(prev) {
                *v += alpha * ((now - before) / io.dt - *v);
            }
        }
        self.prev = Some(self.angles);
        let sing = self.solved.det_exponential().abs() / self.det0;
        let t = &mut *io.telemetry;
        t[ch::DORSI] = self.angles[0];
        t[ch::EVERSION] = self.angles[1];
        t[ch::YAW] = yaw;
        t[ch::LEG1..ch::LEG1 + 3].copy_from_slice(&legs);
        t[ch::TORQUE_DP] = io.sensors[sensor::TORQUE_DP];
        t[ch::TORQUE_IE] = io.sensors[sensor::TORQUE_IE];
        t[ch::VEL_DP] = self.vel[0];
        t[ch::VEL_IE] = self.vel[1];
        t[ch::SINGULARITY] = sing;
        if finite {
            for a in 0..2 {
                self.rom[a] = (
                    self.rom[a].0.min(self.angles[a]),
                    self.rom[a].1.max(self.angles[a]),
                );
            }
            self.least_sing = self.least_sing.min(sing);
        }
        self.peak_torque[0] = self.peak_torque[0].max(t[ch::TORQUE_DP].abs());
        self.peak_torque[1] = self.peak_torque[1].max(t[ch::TORQUE_IE].abs());
    }

    /// Move the reference with the foot's own effort, an admittance of `k`
    /// deg/s per Nm within ±`vmax` deg/s. The sensor reads the torque the
    /// platform applies to the foot; the foot pushes the platform with the
    /// opposite torque, and the reference moves that way: a foot pushing
    /// into dorsiflexion meets a platform that gives way into dorsiflexion,
    /// and a relaxed foot is never driven further into the resistance it
    /// offers (that would be positive feedback).
    fn yield_to_foot(&mut self, io: &TickIo<'_>, k: f64, vmax: f64) {
        let effort = [
            -io.sensors[sensor::TORQUE_DP],
            -io.sensors[sensor::TORQUE_IE],
        ];
        for (r, e) in self.reference.iter_mut().zip(effort) {
            let v = (k * e).clamp(-vmax, vmax);
            if v.is_finite() {
                *r += v * io.dt;
            }
        }
    }

    /// Keep the reference inside the angle envelope (less the margin).
    fn clamp_reference(&mut self, io: &TickIo<'_>) {
        for a in 0..2 {
            let (lo, hi) = io.envelope.limit(a);
            let (x, y) = (lo + TARGET_MARGIN, hi - TARGET_MARGIN);
            self.reference[a] = self.reference[a].clamp(x.min(y), y.max(x));
        }
    }

    /// Leg and yaw set-points for the reference, rate- and stroke-limited.
    fn actuate(&mut self, io: &mut TickIo<'_>) {
        // A reference held still (a hold, a wait, a pause) asks for the same
        // legs: the inverse kinematics is solved again only when it moves.
        let (legs, yaw) = match self.solved_reference {
            Some((r, legs, yaw)) if r == self.reference => (legs, yaw),
            _ => {
                let (legs, yaw) = self.command_for(self.reference);
                self.solved_reference = Some((self.reference, legs, yaw));
                (legs, yaw)
            }
        };
        let step = LEG_SPEED * io.dt;
        let mut fastest: f64 = 0.0;
        for (k, l) in legs.iter().enumerate() {
            let next = (self.cmd[k] + (l - self.cmd[k]).clamp(-step, step))
                .clamp(STROKE.0 + 0.002, STROKE.1 - 0.002);
            fastest = fastest.max((next - self.cmd[k]).abs() / io.dt);
            self.cmd[k] = next;
        }
        self.cmd[3] = yaw.clamp(-44.0, 44.0);
        io.command[..4].copy_from_slice(&self.cmd);
        self.peak_leg_speed = self.peak_leg_speed.max(fastest);
        let t = &mut *io.telemetry;
        t[ch::REF_DORSI] = self.reference[0];
        t[ch::REF_EVERSION] = self.reference[1];
        t[ch::LEG_SPEED] = fastest;
    }
}

impl Controller for AnkleController {
    fn set_mode(&mut self, mode: usize, telemetry: &[f64]) {
        if mode != self.mode {
            self.ramp = None;
            // Start from where the foot is.
            if telemetry[ch::DORSI].is_finite() && telemetry[ch::EVERSION].is_finite() {
                self.reference = [telemetry[ch::DORSI], telemetry[ch::EVERSION]];
            }
        }
        self.mode = mode;
    }

    fn start_primitive(&mut self, _primitive: usize, args: &[f64], _telemetry: &[f64]) {
        self.ramp = Some(Ramp {
            from: self.reference,
            to: [args[0], args[1]],
            t0: None,
            duration: args[2],
        });
    }

    fn busy(&self) -> bool {
        self.ramp.is_some()
    }

    fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
    }

    fn update(&mut self, io: &mut TickIo<'_>) {
        self.estimate(io);
        match self.mode {
            mode::COMPLIANT => {
                if !self.paused {
                    self.yield_to_foot(io, io.params[p::ADMITTANCE], io.params[p::MAX_SPEED]);
                }
            }
            _ => {
                if let Some(r) = &mut self.ramp {
                    if self.paused {
                        if let Some(t0) = &mut r.t0 {
                            *t0 += io.dt;
                        }
                    }
                    let t0 = *r.t0.get_or_insert(io.t);
                    let s = if r.duration > 0.0 {
                        ((io.t - t0) / r.duration).clamp(0.0, 1.0)
                    } else {
                        1.0
                    };
                    for a in 0..2 {
                        self.reference[a] = r.from[a] + (r.to[a] - r.from[a]) * s;
                    }
                    if s >= 1.0 {
                        self.ramp = None;
                    }
                }
            }
        }
        self.clamp_reference(io);
        self.actuate(io);
    }

    /// The protective stop: the reference stops where the platform is
    /// measured (not where the ramp had got to), then yields to the load
    /// the foot puts on it (see `AnkleController::yield_to_foot`), so the
    /// load that tripped the stop can only decay.
    fn protective_stop(&mut self, io: &mut TickIo<'_>, _since: f64) {
        self.estimate(io);
        self.ramp = None;
        if !self.stopping {
            self.stopping = true;
            if self.angles.iter().all(|a| a.is_finite()) {
                self.reference = self.angles;
            }
        }
        // The reference is never taken from the envelope in the stop: a
        // window the platform is outside of would pull it there (a foot
        // moved 11 deg at up to 136 deg/s into a narrowed dorsiflexion
        // window). It only yields to the foot.
        self.yield_to_foot(io, STOP_ADMITTANCE, STOP_YIELD_SPEED);
        self.actuate(io);
    }

    fn metrics(&self) -> Vec<Metric> {
        let end = |r: (f64, f64), x: f64| if r.0.is_finite() { x } else { f64::NAN };
        let [dp, ie] = self.rom;
        vec![
            Metric::new("rom_dp_min_deg", "deg", end(dp, dp.0)),
            Metric::new("rom_dp_max_deg", "deg", end(dp, dp.1)),
            Metric::new("rom_dp_deg", "deg", end(dp, dp.1 - dp.0)),
            Metric::new("rom_ie_min_deg", "deg", end(ie, ie.0)),
            Metric::new("rom_ie_max_deg", "deg", end(ie, ie.1)),
            Metric::new("rom_ie_deg", "deg", end(ie, ie.1 - ie.0)),
            Metric::new("peak_torque_uaj_nm", "Nm", self.peak_torque[0]),
            Metric::new("peak_torque_stj_nm", "Nm", self.peak_torque[1]),
            Metric::new("peak_leg_speed_m_s", "m/s", self.peak_leg_speed),
            Metric::new(
                "least_singularity_margin",
                "1",
                if self.least_sing.is_finite() {
                    self.least_sing
                } else {
                    1.0
                },
            ),
        ]
    }

    fn summary(&self) -> Vec<SummaryItem> {
        let item = |label: &str, value: String| SummaryItem {
            label: label.to_string(),
            value,
        };
        let rom = |r: (f64, f64)| {
            if r.0.is_finite() {
                format!("{:.1} .. {:.1} deg ({:.1} deg)", r.0, r.1, r.1 - r.0)
            } else {
                "-".into()
            }
        };
        let w = workspace(
            &self.foot,
            ((-40f64).to_radians(), 30f64.to_radians()),
            ((-20f64).to_radians(), 20f64.to_radians()),
            21,
        );
        let span = |r: (f64, f64)| r.1 - r.0;
        vec![
            item("ROM reached, dorsi/plantar", rom(self.rom[0])),
            item("ROM reached, eversion/inversion", rom(self.rom[1])),
            item(
                "peak torques measured",
                format!(
                    "{:.1} Nm about the UAJ, {:.1} Nm about the STJ",
                    self.peak_torque[0], self.peak_torque[1]
                ),
            ),
            item("max leg speed commanded", format!("{:.3} m/s", self.peak_leg_speed)),
            item(
                "least singularity margin",
                format!("{:.3}", if self.least_sing.is_finite() { self.least_sing } else { 1.0 }),
            ),
            item(
                "foot model workspace (ROM -40..30, -20..20 deg)",
                format!(
                    "dX {:.1} / dY {:.1} / dZ {:.1} mm (Table I: 56 / 41.7 / 17.3); roll {:.1} / pitch {:.1} / yaw {:.1} deg (Table II: 30.6 / 76.6 / 62.5)",
                    span(w.translation[0]) * 1000.0,
                    span(w.translation[1]) * 1000.0,
                    span(w.translation[2]) * 1000.0,
                    span(w.orientation[0]).to_degrees(),
                    span(w.orientation[1]).to_degrees(),
                    span(w.orientation[2]).to_degrees()
                ),
            ),
        ]
    }
}
