//! The knee controller (seed 002, §V): written once, it runs unchanged on the
//! simulated leg and on hardware.
//!
//! - `position`: the proportional virtual spring of eq. (5),
//!   τ_p = −K(θ − θ_ref). As in the paper, the actuator is driven by speed,
//!   not torque: the spring torque minus the measured interaction torque sets
//!   an admittance speed command, ω_cmd = (τ_p − τ_s)/D (Fig. 8: spring torque
//!   plus user torque minus the resistance measured by the F/T sensor), which
//!   an inner PI velocity loop tracks. At rest ω_cmd = 0, i.e. the leg's
//!   resistance equals the spring torque K(θ_ref − θ): the stretch stops
//!   where the spring balances the joint, which is what static progressive
//!   stretch asks for.
//!   The spring acts about the load the orthosis carried when the mode was
//!   entered ([`KneeController`]'s load bias: a seated shank's weight, at
//!   most what the hold carries): eq. (5)'s 0.5 Nm/deg alone would let a
//!   seated shank held near extension sag by some 26 deg before the
//!   protocol moves it. With the bias, entering position mode holds the
//!   limb where it is and the spring answers the change in load, the
//!   joint's resistance (and the change of the limb's weight with angle,
//!   which the tracking error of `move_to` reports).
//! - `transparent`: torque control with zero reference (Fig. 11), a PI loop on
//!   the F/T interaction torque plus friction feed-forward.
//! - `hold` (the mode at session start, and the protective stop): the
//!   inner velocity loop towards a yielding speed ([`yield_speed`]): the
//!   knee is braked to rest, then gives way to the load the limb puts on it,
//!   slowly (at most [`YIELD_SPEED`]) while the load is that of a limb's
//!   weight (up to [`HOLD_TORQUE`]), so a gravity-loaded shank is lowered
//!   under control and never dropped; a patient pushing harder against the
//!   orthosis is given way to at once, not fought.
//! - `assist`: transparent plus Table II. Table II is written with flexion
//!   negative (ω < 0 in flexion, θ > −θ_max); with our flexion-positive
//!   convention every sign of ω and θ is flipped: flexion onset is ω_last < 0
//!   and ω > 0, flexion accumulates while both are positive, and the assist
//!   fires when Disp_flex > threshold, ω > ε and θ < θ_max-flexion. The
//!   reference is a triangle of peak τ_flex (the paper's "triangular signal").

use thera_engine::device::{Controller, Metric, Notice, SummaryItem, TickIo};

use super::carry::CarriedTrig;
use super::chain;
use super::{
    ch, limit, mode, p, HOLD_TORQUE, PARK_ADMITTANCE, PARK_SPEED, VELOCITY_SATURATION, YIELD_SPEED,
};

/// Sensor indexes in the plant's output.
pub mod sensor {
    /// Axis potentiometer, deg.
    pub const ANGLE: usize = 0;
    /// F/T sensor interaction torque about the knee axis, Nm.
    pub const TORQUE: usize = 1;
    /// Passive joint q2 potentiometer, deg.
    pub const Q2: usize = 2;
    /// Passive slider q4, m.
    pub const Q4: usize = 3;
    /// Passive joint q5 potentiometer, deg.
    pub const Q5: usize = 4;
}

/// Velocity estimate low-pass cut-off, Hz.
const VELOCITY_CUTOFF_HZ: f64 = 20.0;
/// The same cut-off in rad/s.
const VELOCITY_CUTOFF_RAD: f64 = std::f64::consts::TAU * VELOCITY_CUTOFF_HZ;
/// Inner velocity loop: proportional gain, Nm per deg/s.
const KV: f64 = 0.25;
/// Inner velocity loop: integral gain, Nm per deg.
const KV_I: f64 = 4.0;
/// Transparency torque loop: proportional gain, 1.
const KT: f64 = 0.5;
/// Transparency torque loop: integral gain, 1/s.
const KT_I: f64 = 40.0;
/// Friction feed-forward: estimated Coulomb friction of the transmission, Nm.
const FRICTION_FF: f64 = 0.5;
/// Soft end stop: speed allowed per degree left to the envelope edge, 1/s.
const END_STOP_GAIN: f64 = 4.0;
/// Virtual end stops of the torque modes: the deceleration they plan with,
/// deg/s² (a shank at 300 deg/s is braked over 30 deg).
const END_DECEL: f64 = 1500.0;
/// Virtual end stops of the torque modes: where they plan to stop, deg
/// inside the angle envelope.
const END_MARGIN_DEG: f64 = 2.0;
/// Virtual end stops of the torque modes: braking torque per degree of
/// predicted overrun, Nm/deg.
const END_BRAKE_STIFFNESS: f64 = 2.0;
/// Virtual end stops of the torque modes: braking torque per deg/s, Nm·s/deg.
const END_BRAKE_DAMPING: f64 = 0.1;
/// Virtual end stops of the torque modes: the share of the interaction
/// torque envelope on the braking side their torque may ask for (as the
/// hold carries at most four fifths of it): the brake loads the shank, and
/// must not breach the limit it protects another.
const END_BRAKE_ENVELOPE_SHARE: f64 = 0.8;
/// Virtual end stops of the torque modes: how fast their torque may change,
/// Nm/s (2 Nm a millisecond: 0 to 16 Nm in 8 ms): a brake that engages is
/// a ramp, never a step (a step of 28 Nm in one tick breached a ±20 Nm
/// envelope). Not slower: the brake must still stop a 300 deg/s shank
/// short of the edge, and follow the knee alike through a bus's quantised
/// torque (the CANopen path's angle stays within 0.1 deg of the simulated
/// one's).
const END_BRAKE_SLEW: f64 = 2000.0;
/// Hold: yielding speed per Nm of interaction torque, deg/s per Nm (the
/// yield saturates at [`YIELD_SPEED`] from 4 Nm of load on).
pub const YIELD_ADMITTANCE: f64 = 0.5;
/// Hold: yielding speed per Nm of interaction torque beyond [`HOLD_TORQUE`],
/// deg/s per Nm: a push of 5 Nm more than a limb's weight is given way to
/// at 50 deg/s.
pub const GIVE_ADMITTANCE: f64 = 10.0;

/// The hold's speed command for the measured interaction torque `tau_s`
/// (the torque the orthosis applies to the shank; the limb pushes the
/// other way), deg/s: the limb's push is given way to, at most
/// [`YIELD_SPEED`] up to `carry` Nm and quickly beyond.
pub fn yield_speed(tau_s: f64, carry: f64) -> f64 {
    let push = -tau_s;
    let slow = (push * YIELD_ADMITTANCE).clamp(-YIELD_SPEED, YIELD_SPEED);
    let beyond = (push.abs() - carry).max(0.0) * GIVE_ADMITTANCE;
    (slow + beyond.copysign(push)).clamp(-VELOCITY_SATURATION, VELOCITY_SATURATION)
}

/// What the hold carries before it gives way, when the orthosis applies
/// `tau_s` to the shank within the torque envelope `(lo, hi)`, Nm: a limb's
/// weight ([`HOLD_TORQUE`]), and never more than four fifths of the
/// envelope on that side (the rest is room for the device's own inertia
/// when the limb moves it).
pub fn carried(tau_s: f64, (lo, hi): (f64, f64)) -> f64 {
    let edge = if tau_s >= 0.0 { hi } else { -lo };
    HOLD_TORQUE.min(0.8 * edge.max(0.0))
}
/// Hold: the share of the torque envelope the motor may use (the rest
/// covers the one tick by which the measured offset of the interaction
/// torque from the motor's lags a push that keeps accelerating the knee).
const HOLD_ENVELOPE_SHARE: f64 = 0.97;
/// Hysteresis of the singularity notice.
const WARN_CLEAR: f64 = 0.3;
/// The knee is held at rest in position mode while its velocity stays
/// below this, deg/s: the spring's torque then balances the joint's
/// resistance (the end-range assessment).
const REST_DEG_S: f64 = 1.0;
/// Holds within this of the largest angle held count as one end of the
/// range, deg (a hold creeps as tissue gives; a step moves it by more).
const END_BAND_DEG: f64 = 0.5;

#[derive(Debug, Clone, Copy, Default)]
struct Ramp {
    from: f64,
    to: f64,
    t0: f64,
    /// 1/duration (0 for a step).
    rate: f64,
}

/// The knee controller.
#[derive(Debug, Clone)]
pub struct KneeController {
    mode: usize,
    prev_angle: Option<f64>,
    velocity: f64,
    /// Interaction torque low-passed at the velocity's cut-off, Nm.
    torque_filtered: f64,
    reference: f64,
    ramp: Option<Ramp>,
    paused: bool,
    /// (dt, 1/dt, low-pass α) of the last tick's period.
    dt_cache: (f64, f64, f64),
    /// (D, 1/D) of the admittance damping parameter last seen.
    damping_cache: (f64, f64),
    pending: Option<(f64, f64)>,
    /// cos/sin of the passive joints q2 and q5, carried from tick to tick.
    q2_trig: CarriedTrig,
    q5_trig: CarriedTrig,
    vel_integral: f64,
    torque_integral: f64,
    omega_last: f64,
    disp_flex: f64,
    trigger_prev: bool,
    assist_t0: Option<f64>,
    assist_release: Option<(f64, f64)>,
    tau_ref: f64,
    assists: u32,
    /// The virtual end stops' torque last tick, Nm (its slew is limited).
    end_brake: f64,
    last_command: f64,
    stopping: bool,
    /// A tick has run: the first one's velocity loop takes over the load
    /// the limb puts on the sensor, so the session starts without a bump.
    started: bool,
    warned: bool,
    hold_here: bool,
    /// Position mode: the interaction torque measured when the mode was
    /// entered (within what the hold carries), Nm; the spring acts about it.
    load_bias: f64,
    // Summary.
    angle_min: f64,
    angle_max: f64,
    peak_torque: f64,
    peak_motor: f64,
    peak_velocity: f64,
    min_margin: f64,
    /// End-range resistance: the largest angle the knee was held at rest
    /// at in position mode, and the spring's torque summed over those
    /// ticks (and their count).
    end_angle: f64,
    end_torque_sum: f64,
    end_ticks: u32,
}

impl Default for KneeController {
    fn default() -> Self {
        Self::new()
    }
}

impl KneeController {
    /// A controller in transparent mode.
    pub fn new() -> KneeController {
        KneeController {
            mode: mode::HOLD,
            prev_angle: None,
            velocity: 0.0,
            torque_filtered: 0.0,
            reference: 0.0,
            ramp: None,
            paused: false,
            dt_cache: (0.0, 0.0, 0.0),
            damping_cache: (0.0, 0.0),
            pending: None,
            q2_trig: CarriedTrig::new(0.0),
            q5_trig: CarriedTrig::new(0.0),
            vel_integral: 0.0,
            torque_integral: 0.0,
            end_brake: 0.0,
            omega_last: 0.0,
            disp_flex: 0.0,
            trigger_prev: false,
            assist_t0: None,
            assist_release: None,
            tau_ref: 0.0,
            assists: 0,
            last_command: 0.0,
            stopping: false,
            started: false,
            warned: false,
            hold_here: true,
            load_bias: 0.0,
            angle_min: f64::INFINITY,
            angle_max: f64::NEG_INFINITY,
            peak_torque: 0.0,
            peak_motor: 0.0,
            peak_velocity: 0.0,
            min_margin: 1.0,
            end_angle: f64::NEG_INFINITY,
            end_torque_sum: 0.0,
            end_ticks: 0,
        }
    }

    /// Shared per-tick estimation: velocity, passive chain, summary.
    fn estimate(&mut self, io: &mut TickIo<'_>) {
        let angle = io.sensors[sensor::ANGLE];
        if io.dt != self.dt_cache.0 {
            // First-order low-pass, α = dt/(dt + 1/(2π f_c)); 1/dt for the difference.
            let alpha = io.dt * VELOCITY_CUTOFF_RAD / (io.dt * VELOCITY_CUTOFF_RAD + 1.0);
            self.dt_cache = (io.dt, 1.0 / io.dt, alpha);
        }
        let (_, inv_dt, alpha) = self.dt_cache;
        let raw = match self.prev_angle {
            Some(a) => (angle - a) * inv_dt,
            None => 0.0,
        };
        self.prev_angle = Some(angle);
        self.velocity += alpha * (raw - self.velocity);
        // The admittance's torque, low-passed like the velocity: the F/T
        // sensor reads the motor's torque in the same tick (through the
        // shank's inertia), and unfiltered that feedthrough makes the
        // speed-driven spring's loop gain about 2 at the Nyquist frequency,
        // a limit cycle of ±7 Nm alternating every tick.
        let measured = io.sensors[sensor::TORQUE];
        if self.started {
            self.torque_filtered += alpha * (measured - self.torque_filtered);
        } else {
            self.torque_filtered = measured;
        }

        let q2 = io.sensors[sensor::Q2];
        let q4 = io.sensors[sensor::Q4];
        let q5 = io.sensors[sensor::Q5];
        let c2 = self.q2_trig.at(q2.to_radians()).0;
        let (det, margin) = chain::evaluate_trig(c2, q4, self.q5_trig.at(q5.to_radians()));
        if margin < chain::WARN_MARGIN && !self.warned {
            self.warned = true;
            io.notices.push(Notice {
                code: "near_singularity",
                what: "passive chain near a singular configuration (q4 -> 0, q2 -> +-90 deg or large q5): check the fitting",
                value: margin,
            });
        } else if margin > WARN_CLEAR {
            self.warned = false;
        }

        let t = &mut *io.telemetry;
        t[ch::ANGLE] = angle;
        t[ch::VELOCITY] = self.velocity;
        t[ch::TORQUE] = io.sensors[sensor::TORQUE];
        t[ch::Q2] = q2;
        t[ch::Q4] = q4;
        t[ch::Q5] = q5;
        t[ch::DET_J] = det;
        t[ch::SING_MARGIN] = margin;

        self.angle_min = self.angle_min.min(angle);
        self.angle_max = self.angle_max.max(angle);
        self.peak_torque = self.peak_torque.max(io.sensors[sensor::TORQUE].abs());
        self.peak_velocity = self.peak_velocity.max(self.velocity.abs());
        self.min_margin = self.min_margin.min(margin);
    }

    /// Virtual end stops of the torque modes (transparent, assist): a
    /// torque against the motion once the knee, moving towards an edge of
    /// the angle envelope, could no longer stop [`END_MARGIN_DEG`] short of
    /// it at [`END_DECEL`], within ±`limit` Nm. Without them a limb left
    /// free runs into the supervisor's range at full speed, and on to the
    /// mechanical end stops before any stop can brake it. Shaped: within
    /// [`END_BRAKE_ENVELOPE_SHARE`] of the interaction torque envelope on
    /// the side it brakes, and changing by at most [`END_BRAKE_SLEW`].
    fn end_stop_brake(&mut self, io: &TickIo<'_>, limit: f64) -> f64 {
        let wanted = self.end_stop_torque(io, limit);
        let (lo, hi) = io.envelope.limit(limit::TORQUE);
        let wanted = wanted.clamp(
            END_BRAKE_ENVELOPE_SHARE * lo.min(0.0),
            END_BRAKE_ENVELOPE_SHARE * hi.max(0.0),
        );
        let step = END_BRAKE_SLEW * io.dt;
        self.end_brake = wanted.clamp(self.end_brake - step, self.end_brake + step);
        self.end_brake
    }

    /// The virtual end stops' torque before it is shaped, Nm.
    fn end_stop_torque(&self, io: &TickIo<'_>, limit: f64) -> f64 {
        let angle = io.sensors[sensor::ANGLE];
        let v = self.velocity;
        let (lo, hi) = io.envelope.limit(limit::ANGLE);
        let run_out = v * v.abs() / (2.0 * END_DECEL);
        let over = if v > 0.0 {
            (angle + run_out - (hi - END_MARGIN_DEG)).max(0.0)
        } else {
            (angle + run_out - (lo + END_MARGIN_DEG)).min(0.0)
        };
        if over == 0.0 {
            return 0.0;
        }
        (-END_BRAKE_STIFFNESS * over - END_BRAKE_DAMPING * v).clamp(-limit, limit)
    }

    /// Torque loop towards `tau_ref` on the measured interaction torque.
    fn torque_loop(&mut self, tau_ref: f64, measured: f64, dt: f64, limit: f64) -> f64 {
        let e = tau_ref - measured;
        self.torque_integral = (self.torque_integral + KT_I * e * dt).clamp(-limit, limit);
        let ff = FRICTION_FF * super::smooth_sign(self.velocity * 0.5);
        tau_ref + KT * e + self.torque_integral + ff
    }

    /// The end of every tick, running or stopping: the command out, what it
    /// was (within the motor's limit) for the next tick's bumpless
    /// transfers, and the controller's telemetry.
    fn finish_tick(&mut self, io: &mut TickIo<'_>, cmd: f64) {
        let limit = io.envelope.actuator_max(0);
        io.command[0] = cmd;
        self.last_command = cmd.clamp(-limit, limit);
        self.peak_motor = self.peak_motor.max(self.last_command.abs());
        self.started = true;
        let t = &mut *io.telemetry;
        t[ch::REFERENCE] = self.reference;
        t[ch::TAU_REF] = self.tau_ref;
        t[ch::DISP_FLEX] = self.disp_flex;
        t[ch::ASSISTS] = self.assists as f64;
    }

    /// The inner velocity loop towards `w_cmd`, deg/s, within `lo ..= hi`
    /// Nm. The integral stands still while the output is saturated in the
    /// direction of the error (no wind-up while braking hard).
    fn velocity_loop(&mut self, w_cmd: f64, dt: f64, (lo, hi): (f64, f64)) -> f64 {
        let e = w_cmd - self.velocity;
        let u = KV * e + self.vel_integral;
        if (lo < u && u < hi) || u * e < 0.0 {
            self.vel_integral = (self.vel_integral + KV_I * e * dt).clamp(lo, hi);
        }
        (KV * e + self.vel_integral).clamp(lo, hi)
    }

    /// The hold (mode `hold` and the protective stop): brake to rest, then
    /// yield to the limb's own load (see the module docs).
    fn hold(&mut self, io: &TickIo<'_>) -> f64 {
        let measured = io.sensors[sensor::TORQUE];
        let (lo, hi) = io.envelope.limit(limit::TORQUE);
        let w_cmd = yield_speed(measured, carried(measured, (lo, hi)));
        self.tau_ref = 0.0;
        self.reference = io.sensors[sensor::ANGLE];
        // Within the interaction-torque envelope too: at rest the motor's
        // torque is the torque applied to the shank, and braking must not
        // load the limb past what the patient and protocol allow. Zero
        // stays inside (an envelope without it has stopped the session).
        //
        // The shank feels the motor's torque less what the orthosis's own
        // inertia and friction take: a patient who pushes the knee through
        // the hold accelerates the orthosis too, and the interaction torque
        // then exceeds the motor's. That part, measured last tick as the
        // interaction torque less the command that produced it, narrows the
        // motor's range on its side, so that the measured load stays within
        // the envelope (it never widens it: the motor stays within the
        // envelope as well).
        let range = self.hold_range(io);
        self.velocity_loop(w_cmd, io.dt, range)
    }

    /// The motor's torque range in the hold (and the park): within the
    /// interaction-torque envelope, narrowed by what the orthosis's own
    /// inertia and friction took last tick (see [`Self::hold`]).
    fn hold_range(&self, io: &TickIo<'_>) -> (f64, f64) {
        let measured = io.sensors[sensor::TORQUE];
        let (lo, hi) = io.envelope.limit(limit::TORQUE);
        let m = io.envelope.actuator_max(0);
        // A torque sensor gone non-finite (a fault, which stops the session
        // anyway) narrows nothing and must not widen the range either.
        let offset = measured - self.last_command;
        let offset = if offset.is_finite() { offset } else { 0.0 };
        (
            (HOLD_ENVELOPE_SHARE * lo - offset.min(0.0))
                .max(-m)
                .min(0.0),
            (HOLD_ENVELOPE_SHARE * hi - offset.max(0.0)).min(m).max(0.0),
        )
    }

    fn position(&mut self, io: &mut TickIo<'_>) -> f64 {
        if self.paused {
            // Hold: the ramp stands still where it is.
            if let Some(r) = &mut self.ramp {
                r.t0 += io.dt;
            }
        }
        if self.hold_here {
            self.hold_here = false;
            self.reference = io.sensors[sensor::ANGLE];
            let tau = self.torque_filtered;
            let carry = carried(tau, io.envelope.limit(limit::TORQUE));
            self.load_bias = tau.clamp(-carry, carry);
        }
        // The reference ramp (move_to).
        if let Some((to, duration)) = self.pending.take() {
            let vmax = io.params[p::MAX_VELOCITY];
            let dist = (to - self.reference).abs();
            let duration = duration.max(dist / vmax);
            self.ramp = Some(Ramp {
                from: self.reference,
                to,
                t0: io.t,
                rate: if duration > 0.0 { 1.0 / duration } else { 0.0 },
            });
        }
        if let Some(r) = self.ramp {
            let s = if r.rate > 0.0 {
                ((io.t - r.t0) * r.rate).clamp(0.0, 1.0)
            } else {
                1.0
            };
            self.reference = r.from + (r.to - r.from) * s;
            if s >= 1.0 {
                self.ramp = None;
            }
        }
        // Never aim outside the envelope.
        let (lo, hi) = io.envelope.limit(limit::ANGLE);
        self.reference = self.reference.clamp(lo, hi);

        let k = io.params[p::STIFFNESS];
        let d = io.params[p::DAMPING];
        if d != self.damping_cache.0 {
            self.damping_cache = (d, 1.0 / d);
        }
        let angle = io.sensors[sensor::ANGLE];
        let measured = self.torque_filtered - self.load_bias;
        // eq. (5): the proportional virtual spring.
        let tau_p = -k * (angle - self.reference);
        // Driven by speed (§V): admittance speed command, saturated.
        let vmax = io.params[p::MAX_VELOCITY].min(VELOCITY_SATURATION);
        let mut w_cmd = ((tau_p - measured) * self.damping_cache.1).clamp(-vmax, vmax);
        // Soft end stops inside the envelope.
        w_cmd = w_cmd
            .min(END_STOP_GAIN * (hi - 0.5 - angle))
            .max(END_STOP_GAIN * (lo + 0.5 - angle));
        self.tau_ref = tau_p;
        self.assess_end(angle, tau_p);
        let m = io.envelope.actuator_max(0);
        self.velocity_loop(w_cmd, io.dt, (-m, m))
    }

    /// The resistance at the end of the range reached: at rest in position
    /// mode the admittance's speed command is zero, so the eq. (5) spring's
    /// torque equals the interaction torque less the load the mode took
    /// over (the shank's weight then): the joint's own resistance. Averaged
    /// over the holds at the largest angle held; a hold beyond it by more
    /// than [`END_BAND_DEG`] starts a new end.
    fn assess_end(&mut self, angle: f64, tau_p: f64) {
        if self.velocity.abs() >= REST_DEG_S || self.stopping || self.ramp.is_some() {
            return;
        }
        if angle > self.end_angle + END_BAND_DEG {
            self.end_angle = angle;
            self.end_torque_sum = 0.0;
            self.end_ticks = 0;
        }
        if angle >= self.end_angle - END_BAND_DEG {
            self.end_angle = self.end_angle.max(angle);
            self.end_torque_sum += tau_p;
            self.end_ticks += 1;
        }
    }

    /// The mean resistance torque held at the end of the range, Nm, and
    /// that end's angle, deg; NaN when the knee was never held at rest in
    /// position mode.
    fn end_resistance(&self) -> (f64, f64) {
        if self.end_ticks == 0 {
            return (f64::NAN, f64::NAN);
        }
        (
            self.end_torque_sum / f64::from(self.end_ticks),
            self.end_angle,
        )
    }

    fn assist_reference(&mut self, io: &TickIo<'_>) -> f64 {
        let w = self.velocity;
        let angle = io.sensors[sensor::ANGLE];
        // Table II, flexion positive (see the module docs).
        if self.omega_last < 0.0 && w > 0.0 {
            self.disp_flex = 0.0;
        }
        if self.omega_last > 0.0 && w > 0.0 {
            self.disp_flex += w * io.dt;
        }
        self.omega_last = w;
        let trigger = !self.paused
            && self.disp_flex > io.params[p::FLEX_THRESHOLD]
            && w > io.params[p::FLEX_EPSILON]
            && angle < io.params[p::FLEX_MAX_ANGLE];
        let peak = io.params[p::FLEX_TORQUE];
        let dur = io.params[p::FLEX_DURATION];
        if trigger && !self.trigger_prev {
            self.assists += 1;
            self.assist_t0 = Some(io.t);
            self.assist_release = None;
        }
        self.trigger_prev = trigger;
        let mut tau = 0.0;
        if let Some(t0) = self.assist_t0 {
            let s = (io.t - t0) / dur;
            if s >= 1.0 {
                self.assist_t0 = None;
            } else if !trigger {
                // Detection lost: come down smoothly at the triangle's slope.
                let now = peak * (1.0 - (2.0 * s - 1.0).abs());
                self.assist_t0 = None;
                self.assist_release = Some((io.t, now));
            } else {
                tau = peak * (1.0 - (2.0 * s - 1.0).abs());
            }
        }
        if let Some((t1, v)) = self.assist_release {
            let slope = 2.0 * peak / dur;
            let r = v - slope * (io.t - t1);
            if r <= 0.0 {
                self.assist_release = None;
            } else {
                tau = r;
            }
        }
        tau
    }
}

impl Controller for KneeController {
    fn set_mode(&mut self, mode: usize, telemetry: &[f64]) {
        if mode == self.mode {
            return;
        }
        self.mode = mode;
        self.vel_integral = self.last_command;
        self.torque_integral = 0.0;
        self.ramp = None;
        self.pending = None;
        self.assist_t0 = None;
        self.assist_release = None;
        // Entering position mode holds the current angle: no jump. The angle is
        // taken from the sensor at the next tick (telemetry may predate it).
        let _ = telemetry;
        self.hold_here = true;
    }

    fn start_primitive(&mut self, _primitive: usize, args: &[f64], _telemetry: &[f64]) {
        self.pending = Some((args[0], args[1]));
    }

    fn busy(&self) -> bool {
        self.pending.is_some() || self.ramp.is_some()
    }

    fn update(&mut self, io: &mut TickIo<'_>) {
        self.estimate(io);
        let limit = io.envelope.actuator_max(0);
        let measured = io.sensors[sensor::TORQUE];
        if !self.started {
            // At rest the motor carries what the sensor reads.
            self.vel_integral = measured;
        }
        if !matches!(self.mode, mode::ASSIST | mode::TRANSPARENT) {
            // The end stops act in the torque modes only: one entered
            // later ramps its brake from nothing, not from a stale torque.
            self.end_brake = 0.0;
        }
        let cmd = match self.mode {
            mode::HOLD => self.hold(io),
            mode::POSITION => self.position(io),
            mode::ASSIST => {
                let r = self.assist_reference(io);
                self.tau_ref = r;
                // Torque-controlled: no position reference, the angle.
                self.reference = io.sensors[sensor::ANGLE];
                let brake = self.end_stop_brake(io, limit);
                self.torque_loop(r + brake, measured, io.dt, limit)
            }
            _ => {
                self.tau_ref = 0.0;
                self.reference = io.sensors[sensor::ANGLE];
                let brake = self.end_stop_brake(io, limit);
                self.torque_loop(brake, measured, io.dt, limit)
            }
        };
        self.finish_tick(io, cmd);
    }

    /// Hold state of the knee: in position mode the `move_to` ramp stands
    /// still (the spring holds the reference reached); in assist mode no new
    /// assist starts (transparent). Resuming continues the ramp.
    fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
    }

    /// The protective stop is the hold (see the module docs): braked to
    /// rest, then yielding slowly to the limb's own load.
    fn protective_stop(&mut self, io: &mut TickIo<'_>, _since: f64) {
        self.estimate(io);
        self.ramp = None;
        self.pending = None;
        self.assist_t0 = None;
        self.assist_release = None;
        if !self.stopping {
            // Take over from the last command without a bump.
            self.stopping = true;
            self.vel_integral = self.last_command;
        }
        self.end_brake = 0.0;
        let cmd = self.hold(io);
        self.finish_tick(io, cmd);
    }

    /// The park: the hold's velocity loop, yielding to the limb's load at
    /// [`PARK_ADMITTANCE`] up to [`PARK_SPEED`] (so the shank is lowered
    /// to where its load vanishes, and stops there), never out of the
    /// angle envelope (the soft end stops of position mode), within the
    /// hold's torque range.
    fn park(&mut self, io: &mut TickIo<'_>, _since: f64) {
        self.estimate(io);
        self.ramp = None;
        self.pending = None;
        self.end_brake = 0.0;
        let measured = io.sensors[sensor::TORQUE];
        let angle = io.sensors[sensor::ANGLE];
        let (lo, hi) = io.envelope.limit(limit::ANGLE);
        let w_cmd = (-measured * PARK_ADMITTANCE)
            .clamp(-PARK_SPEED, PARK_SPEED)
            .min(END_STOP_GAIN * (hi - 0.5 - angle))
            .max(END_STOP_GAIN * (lo + 0.5 - angle));
        self.tau_ref = 0.0;
        self.reference = angle;
        let range = self.hold_range(io);
        let cmd = self.velocity_loop(w_cmd, io.dt, range);
        self.finish_tick(io, cmd);
    }

    fn metrics(&self) -> Vec<Metric> {
        let seen = |x: f64| {
            if self.angle_min.is_finite() {
                x
            } else {
                f64::NAN
            }
        };
        vec![
            Metric::new("rom_min_deg", "deg", seen(self.angle_min)),
            Metric::new("rom_max_deg", "deg", seen(self.angle_max)),
            Metric::new("rom_deg", "deg", seen(self.angle_max - self.angle_min)),
            Metric::new("peak_torque_nm", "Nm", self.peak_torque),
            Metric::new("peak_motor_torque_nm", "Nm", self.peak_motor),
            Metric::new("peak_velocity_deg_s", "deg/s", self.peak_velocity),
            Metric::new("assists", "1", f64::from(self.assists)),
            Metric::new("least_singularity_margin", "1", self.min_margin),
            Metric::new("end_resistance_nm", "Nm", self.end_resistance().0),
            Metric::new("end_resistance_angle_deg", "deg", self.end_resistance().1),
        ]
    }

    fn summary(&self) -> Vec<SummaryItem> {
        let item = |label: &str, value: String| SummaryItem {
            label: label.to_string(),
            value,
        };
        let rom = if self.angle_min.is_finite() {
            format!(
                "{:.1} .. {:.1} deg ({:.1} deg)",
                self.angle_min,
                self.angle_max,
                self.angle_max - self.angle_min
            )
        } else {
            "-".into()
        };
        vec![
            item("ROM reached", rom),
            item(
                "peak interaction torque measured",
                format!("{:.2} Nm", self.peak_torque),
            ),
            item(
                "peak motor torque commanded",
                format!("{:.2} Nm", self.peak_motor),
            ),
            item(
                "peak velocity measured",
                format!("{:.1} deg/s", self.peak_velocity),
            ),
            item("flexion assists triggered", format!("{}", self.assists)),
            item(
                "least singularity margin",
                format!("{:.3}", self.min_margin),
            ),
            item(
                "resistance at the end of range",
                match self.end_resistance() {
                    (tau, angle) if tau.is_finite() => {
                        format!("{tau:.2} Nm held at {angle:.1} deg")
                    }
                    _ => "- (never held at rest in position mode)".into(),
                },
            ),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::knee::SPEC;
    use thera_engine::device::Notices;
    use thera_engine::envelope::Envelope;
    use thera_engine::math;

    fn tick(c: &mut KneeController, t: f64, sensors: &[f64; 5], stop: Option<f64>) -> f64 {
        tick_tel(c, t, sensors, stop).0
    }

    /// One tick at default parameters and the hardware envelope (the stop's
    /// tick with `stop`): the command and the telemetry.
    fn tick_tel(
        c: &mut KneeController,
        t: f64,
        sensors: &[f64; 5],
        stop: Option<f64>,
    ) -> (f64, [f64; 12]) {
        let params: Vec<f64> = SPEC.params.iter().map(|p| p.default).collect();
        let env = Envelope::hardware(&SPEC);
        let mut tel = [0.0; 12];
        let mut cmd = [0.0];
        let mut notices = Notices::default();
        let mut io = TickIo {
            t,
            dt: 1e-3,
            sensors,
            params: &params,
            mode: c.mode,
            envelope: &env,
            telemetry: &mut tel,
            command: &mut cmd,
            notices: &mut notices,
        };
        match stop {
            None => c.update(&mut io),
            Some(since) => {
                c.protective_stop(&mut io, since);
            }
        }
        (cmd[0], tel)
    }

    /// The protective stop takes over the last command without a bump,
    /// brakes a moving knee with a torque against the motion, and yields
    /// to the load at most YIELD_SPEED.
    #[test]
    fn protective_stop_brakes_and_then_yields_without_a_bump() {
        let mut c = KneeController::new();
        c.set_mode(mode::POSITION, &[0.0; 12]);
        // The leg is held 30 deg away from the reference: the spring pulls hard.
        let s = [10.0, 0.0, 0.0, 0.25, 0.0];
        tick(&mut c, 0.0, &s, None);
        c.reference = 50.0;
        let mut last = 0.0;
        for k in 1..200 {
            last = tick(&mut c, k as f64 * 1e-3, &s, None);
        }
        assert!(last.abs() > 10.0, "a large torque before the stop: {last}");
        let first = tick(&mut c, 0.2, &s, Some(0.0));
        assert!((first - last).abs() < 0.5, "no bump: {last} -> {first}");
        // The knee measured moving into flexion at 100 deg/s: braked, the
        // command opposes the motion, up to the motor's limit.
        let mut brake = 0.0;
        for k in 1..60 {
            let angle = 10.0 + 0.1 * k as f64;
            brake = tick(
                &mut c,
                0.2 + k as f64 * 1e-3,
                &[angle, 0.0, 0.0, 0.25, 0.0],
                Some(k as f64 * 1e-3),
            );
            assert!(brake.abs() <= 40.0 + 1e-9, "{brake}");
        }
        assert!(brake < -10.0, "braking against the flexion: {brake}");
        // At rest under a 6 Nm load pushing the knee into flexion, the
        // reference speed is the yield, the telemetry says so.
        assert!(c.velocity > 50.0);
        let (_, tel) = tick_tel(&mut c, 0.3, &[16.0, -6.0, 0.0, 0.25, 0.0], Some(0.1));
        assert_eq!(tel[ch::REFERENCE], 16.0);
        assert_eq!(tel[ch::TAU_REF], 0.0);
    }

    /// The hold gives way slowly to a limb's weight and quickly to a push.
    #[test]
    fn the_hold_yields_slowly_to_weight_and_quickly_to_a_push() {
        assert_eq!(yield_speed(0.0, HOLD_TORQUE), 0.0);
        // Holding a seated shank (the orthosis pushes it into extension,
        // tau_s < 0): the shank is lowered into flexion, slowly.
        assert!((yield_speed(-1.0, HOLD_TORQUE) - 0.5).abs() < 1e-12);
        assert_eq!(yield_speed(-10.0, HOLD_TORQUE), YIELD_SPEED);
        assert_eq!(yield_speed(10.0, HOLD_TORQUE), -YIELD_SPEED);
        assert_eq!(yield_speed(-HOLD_TORQUE, HOLD_TORQUE), YIELD_SPEED);
        // A push 5 Nm beyond a limb's weight: 52 deg/s the way it pushes.
        assert!((yield_speed(-(HOLD_TORQUE + 5.0), HOLD_TORQUE) - 52.0).abs() < 1e-9);
        assert!((yield_speed(HOLD_TORQUE + 5.0, HOLD_TORQUE) + 52.0).abs() < 1e-9);
        assert_eq!(yield_speed(-1000.0, HOLD_TORQUE), VELOCITY_SATURATION);
        // A narrowed torque envelope: the hold gives way before its edge.
        assert_eq!(carried(5.0, (-45.0, 9.0)), 0.8 * 9.0);
        assert_eq!(carried(-5.0, (-45.0, 9.0)), HOLD_TORQUE);
        assert_eq!(carried(5.0, (-45.0, 45.0)), HOLD_TORQUE);
    }

    /// Table II with flexion positive: an assist fires once per flexion
    /// movement that exceeds the threshold, not during extension.
    #[test]
    fn flexion_assist_triggers_on_flexion_only() {
        let mut c = KneeController::new();
        c.set_mode(mode::ASSIST, &[0.0; 12]);
        let mut t = 0.0;
        let mut angle = 10.0;
        // 1.5 s of ±40 deg flexion/extension at 1 Hz: flexion during
        // 0-0.25 s and 0.75-1.25 s, extension in between and after.
        let mut peak = 0.0_f64;
        for _ in 0..1500 {
            let w = 40.0 * std::f64::consts::TAU * math::cos(std::f64::consts::TAU * t);
            angle += w * 1e-3;
            let s = [angle, 0.0, 0.0, 0.25, 0.0];
            tick(&mut c, t, &s, None);
            if w < -50.0 {
                assert_eq!(c.tau_ref, 0.0, "no assist while extending");
            }
            peak = peak.max(c.tau_ref);
            t += 1e-3;
        }
        assert_eq!(c.assists, 2, "one assist per flexion");
        assert!(
            (peak - 6.0).abs() < 0.1,
            "triangle peaks at flex_torque: {peak}"
        );
    }

    /// det J(O) and the singularity margin published every tick (from cos/sin
    /// of q2, q5 carried between ticks) equal the closed form evaluated
    /// directly, through a sweep of the passive joints.
    #[test]
    fn published_det_j_matches_the_closed_form() {
        let mut c = KneeController::new();
        for k in 0..5000 {
            let x = k as f64 * 1e-3;
            // q2 and q5 swept slowly (series steps) with a few jumps (direct).
            let q2 = 25.0 * math::sin(0.7 * x) + if k % 1000 == 0 { 3.0 } else { 0.0 };
            let q5 = 30.0 * math::sin(0.3 * x);
            let q4 = 0.25 - 0.01 * math::sin(x);
            let (_, tel) = tick_tel(&mut c, x, &[10.0, 0.0, q2, q4, q5], None);
            let (q2r, q5r) = (q2.to_radians(), q5.to_radians());
            let det = chain::det_j(q2r, q4, q5r);
            let margin = chain::singularity_margin(q2r, q4, q5r);
            assert!(
                (tel[ch::DET_J] - det).abs() < 1e-14,
                "{k}: {} vs {det}",
                tel[ch::DET_J]
            );
            assert!((tel[ch::SING_MARGIN] - margin).abs() < 1e-13, "{k}");
        }
    }

    /// Paused, the move_to ramp holds where it is; resumed, it carries on.
    #[test]
    fn pause_holds_the_ramp() {
        use thera_engine::device::Controller;
        let mut c = KneeController::new();
        c.set_mode(mode::POSITION, &[0.0; 16]);
        c.start_primitive(0, &[40.0, 2.0], &[0.0; 16]);
        let reference = |c: &mut KneeController, t0: usize, n: usize| -> f64 {
            let sensors = [0.0, 0.0, 0.0, 0.25, 0.0];
            let mut tel = [0.0; 12];
            for k in t0..t0 + n {
                tel = tick_tel(c, k as f64 * 1e-3, &sensors, None).1;
            }
            tel[ch::REFERENCE]
        };
        let r1 = reference(&mut c, 0, 500);
        assert!(r1 > 1.0, "{r1}");
        c.set_paused(true);
        let r2 = reference(&mut c, 500, 1000);
        assert!((r2 - r1).abs() < 0.05, "held: {r1} -> {r2}");
        c.set_paused(false);
        let r3 = reference(&mut c, 1500, 500);
        assert!(r3 > r2 + 1.0, "resumed: {r2} -> {r3}");
    }
}
