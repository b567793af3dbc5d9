//! The balance controller: XCoM from the measured pelvis position and
//! velocity every tick, the trigger when it leaves the base of support, the
//! feed-forward trapezoid of [`super::uprighting`], the finite state machine
//! of §2.2 (no retrigger before the profile is complete, then a refractory
//! pause), the outcome of each intervention at t = 2T_r + T_c, and the
//! protective stop.
//!
//! The lateral drive closes its own force loop on the force sensor (13 N RMS
//! in the study), so the controller's output is the force set-point: zero in
//! transparent mode and between interventions (zero-force control), the
//! trapezoid during one.

use thera_engine::device::{Controller, Metric, Notice, SummaryItem, TickIo};
use thera_engine::envelope::Envelope;

use super::uprighting::{self, Lipm, Outcome, Plan, Refusal};
use super::{ch, mode, p};

/// Raw sensor indexes (see `walker.rs`).
pub mod sensor {
    /// Lateral pelvis position, m.
    pub const POSITION: usize = 0;
    /// Interaction force, N.
    pub const FORCE: usize = 1;
}

/// Virtual end stops (§2.2: "virtual and mechanical endstops would stop the
/// subject's lateral excursion in case the assistance failed"): braking
/// starts where the pelvis, moving outwards, could no longer stop before the
/// position envelope less [`END_STOP_MARGIN_M`] at the deceleration the
/// drive can give there ([`end_stop_decel`]), at most this, m/s².
const END_STOP_DECEL: f64 = 2.5;
/// The least deceleration the virtual end stops plan with, m/s²: where the
/// drive cannot even hold the walker at the edge, braking starts as early
/// as this predicts. In the protective stop, the only one they plan with:
/// the walker is no longer assisted and may be falling.
const END_STOP_DECEL_MIN: f64 = 0.5;
/// The heaviest walker of the device's design range, kg (our design
/// figure). The virtual end stops plan their braking for a walker at least
/// this heavy, whatever the subject mass set: the mass set is what someone
/// typed, and a walker heavier than it pulls harder at the edge than the
/// model says (eq. 2), so braking planned with it would start too late and
/// leave the walker to the mechanical end stops. The drive stops a walker
/// of this mass short of the edge at `END_STOP_DECEL_MIN` and holds them
/// there.
pub const HEAVIEST_WALKER_KG: f64 = 110.0;
/// Distance kept from the position envelope by the virtual end stops, m.
pub const END_STOP_MARGIN_M: f64 = 0.01;
/// Stiffness of the virtual end stops, N/m of predicted overrun.
const END_STOP_STIFFNESS: f64 = 20000.0;
/// Stiffness of the virtual end stops' hold while running, N/m of how far
/// the pelvis is inside the margin: the heaviest walker's pull at a 0.15 m
/// edge (162 N) is held 4 mm into it.
const END_STOP_HOLD_STIFFNESS: f64 = 40000.0;
/// Damping of the virtual end stops, N per m/s of outward speed.
const END_STOP_DAMPING: f64 = 800.0;

/// Index of the pelvis position in `SPEC.limits`.
const POSITION_LIMIT: usize = 0;
/// Index of the interaction force in `SPEC.limits`.
const FORCE_LIMIT: usize = 2;

/// The protective stop ramps the force set-point to zero over this time, s.
pub const STOP_RAMP_S: f64 = 0.1;

/// Velocity estimate low-pass cut-off, rad/s (30 Hz).
const VELOCITY_CUTOFF_RAD: f64 = std::f64::consts::TAU * 30.0;

/// The state machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// Waiting for the XCoM to leave the base of support.
    Idle,
    /// Applying `plan`, started at `t0`.
    Active {
        /// Start, s.
        t0: f64,
        /// The intervention.
        plan: Plan,
        /// Counted in the evaluation window.
        window: bool,
    },
    /// No trigger before `until`.
    Refractory {
        /// End of the pause, s.
        until: f64,
    },
    /// Ramping the force from `f0` to zero over `ramp_s` after leaving
    /// uprighting mode mid-intervention.
    Fading {
        /// Start, s.
        t0: f64,
        /// Force at the start, N.
        f0: f64,
        /// Ramp duration, s.
        ramp_s: f64,
    },
}

/// Counts of one set of interventions.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counts {
    /// Started.
    pub interventions: u32,
    /// Judged successful.
    pub success: u32,
    /// Judged too weak.
    pub too_weak: u32,
    /// Judged too strong.
    pub too_strong: u32,
    /// Refused triggers.
    pub refused: u32,
    /// Σ|XCoM after| and Σ|XCoM after|², m and m², over judged interventions.
    pub after_sum: f64,
    /// See `after_sum`.
    pub after_sq: f64,
    /// Time with a force profile applied, s.
    pub assisted_s: f64,
    /// Largest |force reference|, N.
    pub peak_force: f64,
}

impl Counts {
    fn judged(&self) -> u32 {
        self.success + self.too_weak + self.too_strong
    }

    fn record(&mut self, outcome: Outcome, xcom_after: f64) {
        match outcome {
            Outcome::Success => self.success += 1,
            Outcome::TooWeak => self.too_weak += 1,
            Outcome::TooStrong => self.too_strong += 1,
        }
        self.after_sum += xcom_after.abs();
        self.after_sq += xcom_after * xcom_after;
    }

    /// Mean and sample SD of |XCoM after|, m.
    pub fn after_mean_sd(&self) -> Option<(f64, f64)> {
        let n = self.judged() as f64;
        if n < 1.0 {
            return None;
        }
        let mean = self.after_sum / n;
        let var = if n > 1.0 {
            ((self.after_sq - n * mean * mean) / (n - 1.0)).max(0.0)
        } else {
            0.0
        };
        Some((mean, var.sqrt()))
    }
}

/// The balance controller.
#[derive(Debug, Clone)]
pub struct BalanceController {
    mode: usize,
    phase: Phase,
    prev_position: Option<f64>,
    velocity: f64,
    force_ref: f64,
    last_f_c: f64,
    last_t_c: f64,
    xcom_after: f64,
    state_code: f64,
    last_duration: f64,
    xcom: f64,
    /// Every intervention of the session.
    pub all: Counts,
    /// Interventions started while `evaluate` = 1.
    pub window: Counts,
    window_s: f64,
    stop_f0: Option<f64>,
}

impl Default for BalanceController {
    fn default() -> Self {
        Self::new()
    }
}

impl BalanceController {
    /// A controller in transparent mode.
    pub fn new() -> BalanceController {
        BalanceController {
            mode: mode::TRANSPARENT,
            phase: Phase::Idle,
            prev_position: None,
            velocity: 0.0,
            force_ref: 0.0,
            last_f_c: 0.0,
            last_t_c: 0.0,
            xcom_after: 0.0,
            state_code: 0.0,
            last_duration: 0.0,
            xcom: 0.0,
            all: Counts::default(),
            window: Counts::default(),
            window_s: 0.0,
            stop_f0: None,
        }
    }

    /// The state machine's state.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Duration 2T_r + T_c of the last planned intervention, s.
    pub fn last_plan_duration(&self) -> f64 {
        self.last_duration
    }

    /// The XCoM of the last tick, m.
    pub fn last_xcom(&self) -> f64 {
        self.xcom
    }

    fn model(params: &[f64]) -> Lipm {
        Lipm {
            human_mass: params[p::SUBJECT_MASS],
            robot_mass: params[p::ROBOT_MASS],
            length: params[p::PENDULUM_LENGTH],
        }
    }

    /// Velocity and XCoM from the sensors; fills the measurement channels.
    fn estimate(&mut self, io: &mut TickIo<'_>) -> (Lipm, f64) {
        let x = io.sensors[sensor::POSITION];
        let raw = match self.prev_position {
            Some(a) => (x - a) / io.dt,
            None => 0.0,
        };
        self.prev_position = Some(x);
        let alpha = io.dt * VELOCITY_CUTOFF_RAD / (io.dt * VELOCITY_CUTOFF_RAD + 1.0);
        self.velocity += alpha * (raw - self.velocity);
        let model = Self::model(io.params);
        let xcom = model.xcom(x, self.velocity);
        self.xcom = xcom;
        let t = &mut *io.telemetry;
        t[ch::POSITION] = x;
        t[ch::VELOCITY] = self.velocity;
        t[ch::XCOM] = xcom;
        t[ch::FORCE] = io.sensors[sensor::FORCE];
        t[ch::OMEGA] = model.omega();
        (model, xcom)
    }

    fn publish(&self, t: &mut [f64]) {
        t[ch::FORCE_REF] = self.force_ref;
        t[ch::STATE] = self.state_code;
        t[ch::F_C] = self.last_f_c;
        t[ch::T_C] = self.last_t_c;
        t[ch::INTERVENTIONS] = self.all.interventions as f64;
        t[ch::SUCCESS] = self.all.success as f64;
        t[ch::TOO_WEAK] = self.all.too_weak as f64;
        t[ch::TOO_STRONG] = self.all.too_strong as f64;
        t[ch::REFUSED] = self.all.refused as f64;
        t[ch::XCOM_AFTER] = self.xcom_after;
    }

    /// One tick of the state machine in uprighting mode; returns the force set-point.
    fn uprighting(&mut self, io: &mut TickIo<'_>, model: &Lipm, xcom: f64) -> f64 {
        let t = io.t;
        let bos = io.params[p::BOS_WIDTH];
        let evaluating = io.params[p::EVALUATE] >= 0.5;
        if let Phase::Refractory { until } = self.phase {
            if t + 1e-9 >= until {
                self.phase = Phase::Idle;
            }
        }
        if self.phase == Phase::Idle && xcom.abs() > bos / 2.0 {
            // The XCoM has left the base of support: plan the trapezoid.
            // The plateau may not exceed the actuator nor the force envelope.
            let (f_lo, f_hi) = io.envelope.limit(FORCE_LIMIT);
            let limit = io.envelope.actuator_max(0).min(f_lo.abs()).min(f_hi.abs());
            match uprighting::plan(
                model,
                xcom,
                io.params[p::PREFERRED_FORCE],
                io.params[p::RAMP_TIME],
                limit,
            ) {
                Ok(plan) => {
                    self.all.interventions += 1;
                    if evaluating {
                        self.window.interventions += 1;
                    }
                    self.last_f_c = plan.f_c;
                    self.last_t_c = plan.t_c;
                    self.last_duration = plan.duration();
                    self.phase = Phase::Active {
                        t0: t,
                        plan,
                        window: evaluating,
                    };
                }
                Err(r) => {
                    self.all.refused += 1;
                    if evaluating {
                        self.window.refused += 1;
                    }
                    let (what, value) = match r {
                        Refusal::NoFall => (
                            "uprighting refused: XCoM = 0, eq. (5) has no solution",
                            xcom,
                        ),
                        Refusal::ForceLimit { needed, .. } => (
                            "uprighting refused: F_min of eq. (7) exceeds the force envelope",
                            needed,
                        ),
                    };
                    io.notices.push(Notice {
                        code: "uprighting_refused",
                        what,
                        value,
                    });
                    self.phase = Phase::Refractory {
                        until: t + io.params[p::REFRACTORY],
                    };
                }
            }
        }
        match self.phase {
            Phase::Active { t0, plan, window } => {
                let since = t - t0;
                if since + 1e-9 >= plan.duration() {
                    // t = 2 T_r + T_c: judge the intervention (section 2.2).
                    let outcome = uprighting::classify(plan.xcom0, xcom, bos);
                    self.xcom_after = xcom;
                    self.all.record(outcome, xcom);
                    if window {
                        self.window.record(outcome, xcom);
                    }
                    self.phase = Phase::Refractory {
                        until: t + io.params[p::REFRACTORY],
                    };
                    self.state_code = 4.0;
                    0.0
                } else {
                    self.state_code = if since < plan.ramp_s {
                        1.0
                    } else if since < plan.ramp_s + plan.t_c {
                        2.0
                    } else {
                        3.0
                    };
                    self.all.assisted_s += io.dt;
                    if window {
                        self.window.assisted_s += io.dt;
                    }
                    plan.applied_force(since)
                }
            }
            Phase::Refractory { .. } => {
                self.state_code = 4.0;
                0.0
            }
            _ => {
                self.state_code = 0.0;
                0.0
            }
        }
    }
}

impl BalanceController {
    /// End the intervention or fade in progress at once, because the
    /// virtual end stops brake against it: an intervention is judged now,
    /// as at its planned end, and the refractory pause follows.
    fn cut_short(&mut self, io: &mut TickIo<'_>, xcom: f64) {
        if let Phase::Active { plan, window, .. } = self.phase {
            let outcome = uprighting::classify(plan.xcom0, xcom, io.params[p::BOS_WIDTH]);
            self.xcom_after = xcom;
            self.all.record(outcome, xcom);
            if window {
                self.window.record(outcome, xcom);
            }
            io.notices.push(Notice {
                code: "uprighting_cut_short",
                what: "uprighting ended early: the virtual end stop brakes the walker it pushed towards the edge",
                value: xcom,
            });
            self.phase = Phase::Refractory {
                until: io.t + io.params[p::REFRACTORY],
            };
            self.state_code = 4.0;
        } else {
            self.phase = Phase::Idle;
            self.state_code = 0.0;
        }
    }
}

/// The force the protective stop may apply on each side, N: the force
/// envelope less a tenth for the force loop's tracking error, with zero
/// always inside (an envelope without it leaves no room on that side).
pub fn force_room(envelope: &Envelope) -> (f64, f64) {
    let (lo, hi) = envelope.limit(FORCE_LIMIT);
    (0.9 * lo.min(0.0), 0.9 * hi.max(0.0))
}

/// The range a command may take, N: the force room within the drive's
/// limit, so that what is commanded is what is applied (the supervisor's
/// clamp is the guard, not the plan).
fn command_room(envelope: &Envelope) -> (f64, f64) {
    let (lo, hi) = force_room(envelope);
    let m = envelope.actuator_max(0);
    (lo.max(-m), hi.min(m))
}

/// The virtual end stops' force, N (0 away from them): where the pelvis,
/// moving outwards, is predicted to overrun the envelope less its margin
/// (x + v²/(2a)), a spring on the predicted overrun plus a damper on the
/// outward speed, towards the centre, limited by the actuator and the force
/// room. Away from the edge nothing pushes a pelvis that is not moving
/// outwards, so the stops neither bounce it back nor fight an
/// intervention that brings it back; while running, inside the margin a
/// spring holds it there (the protective stop releases it).
/// The deceleration the drive's `limit` N gives a walker of `model` at the
/// edge `edge` m from the line, where the inverted pendulum pulls outwards
/// with m_h g |x| / l (eq. 2), within [`END_STOP_DECEL_MIN`] ..
/// [`END_STOP_DECEL`], m/s².
fn end_stop_decel(model: &Lipm, limit: f64, edge: f64) -> f64 {
    let pull = model.human_mass * crate::G * edge.abs() / model.length;
    ((limit - pull) / (model.human_mass + model.robot_mass))
        .clamp(END_STOP_DECEL_MIN, END_STOP_DECEL)
}

/// `stopping`: the protective stop's end stops, which plan with
/// [`END_STOP_DECEL_MIN`] whatever the model; the session's plan with the
/// drive's deceleration for the model's walker made [`HEAVIEST_WALKER_KG`]
/// heavy, if it is lighter.
fn end_stop_force(io: &TickIo<'_>, stopping: bool) -> f64 {
    let x = io.telemetry[ch::POSITION];
    let v = io.telemetry[ch::VELOCITY];
    let (lo, hi) = io.envelope.limit(POSITION_LIMIT);
    // The drive's limit, and the force room on each side: braking a walker
    // moving right pushes left (a negative force), and the reverse.
    let (f_lo, f_hi) = force_room(io.envelope);
    let m = io.envelope.actuator_max(0);
    let model = BalanceController::model(io.params);
    let planned = Lipm {
        human_mass: model.human_mass.max(HEAVIEST_WALKER_KG),
        ..model
    };
    let brake = |x: f64, v_out: f64, edge: f64, limit: f64| -> f64 {
        let decel = if stopping {
            END_STOP_DECEL_MIN
        } else {
            end_stop_decel(&planned, limit, edge)
        };
        // While running, a pelvis inside the margin is held there by a
        // spring on how far into it it is, whichever way it moves: a
        // walker leaning at the edge is pulled outwards by its own weight
        // (eq. 2), and a brake that let go whenever the noisy speed turned
        // inwards let it creep into a narrowed envelope's edge.
        let inside = x - (edge - END_STOP_MARGIN_M);
        let hold = if stopping || inside <= 0.0 {
            0.0
        } else {
            END_STOP_HOLD_STIFFNESS * inside
        };
        // Braking only moving outwards. Wherever the pelvis is: a walker
        // falling fast from the middle (pushed over by a too-strong
        // intervention) must be braked from there, or it reaches the edge.
        if v_out <= 0.0 {
            return hold.min(limit);
        }
        let over = x + v_out * v_out / (2.0 * decel) - (edge - END_STOP_MARGIN_M);
        if over <= 0.0 {
            return hold.min(limit);
        }
        (END_STOP_STIFFNESS * over + END_STOP_DAMPING * v_out)
            .max(hold)
            .min(limit)
    };
    // Distances measured outwards from the centre on each side.
    let right = brake(x, v, hi, m.min(-f_lo));
    let left = brake(-x, -v, -lo, m.min(f_hi));
    left - right
}

impl Controller for BalanceController {
    fn set_mode(&mut self, mode: usize, _telemetry: &[f64]) {
        if self.mode == mode::UPRIGHTING && mode != mode::UPRIGHTING {
            if let Phase::Active { plan, .. } = self.phase {
                // Leaving uprighting mid-intervention: no jolt, fade out.
                self.phase = Phase::Fading {
                    // Set at the next tick, which knows the session time.
                    t0: f64::NAN,
                    f0: self.force_ref,
                    ramp_s: plan.ramp_s,
                };
            } else {
                self.phase = Phase::Idle;
            }
        }
        self.mode = mode;
    }

    fn start_primitive(&mut self, _primitive: usize, _args: &[f64], _telemetry: &[f64]) {}

    fn busy(&self) -> bool {
        false
    }

    fn update(&mut self, io: &mut TickIo<'_>) {
        let (model, xcom) = self.estimate(io);
        let force = match (self.mode, self.phase) {
            (_, Phase::Fading { t0, f0, ramp_s }) => {
                let t0 = if t0.is_nan() { io.t } else { t0 };
                let k = 1.0 - (io.t - t0) / ramp_s;
                if k <= 0.0 {
                    self.phase = Phase::Idle;
                    self.state_code = 0.0;
                    0.0
                } else {
                    self.phase = Phase::Fading { t0, f0, ramp_s };
                    self.state_code = 5.0;
                    f0 * k
                }
            }
            (mode::UPRIGHTING, _) => self.uprighting(io, &model, xcom),
            _ => {
                self.state_code = 0.0;
                0.0
            }
        };
        // The virtual end stops take precedence: where they brake a walker
        // that the intervention (or its fade) pushes the other way, towards
        // the edge, the intervention has failed by being too strong, and
        // it ends here rather than cancel the brake.
        let brake = end_stop_force(io, false);
        let force = if brake * force < 0.0 {
            self.cut_short(io, xcom);
            0.0
        } else {
            force
        };
        // Together within the command's room, as the protective stop's:
        // the peak force reported is a force the drive was asked for.
        let (lo, hi) = command_room(io.envelope);
        let force = (force + brake).clamp(lo, hi);
        self.force_ref = force;
        self.all.peak_force = self.all.peak_force.max(force.abs());
        if io.params[p::EVALUATE] >= 0.5 {
            self.window.peak_force = self.window.peak_force.max(force.abs());
            self.window_s += io.dt;
        }
        io.command[0] = force;
        self.publish(io.telemetry);
    }

    /// The protective stop: the force set-point ramped to zero within
    /// [`STOP_RAMP_S`], then zero force; the virtual end stops stay active
    /// throughout (§2.2), so a walker who falls once the force is gone is
    /// braked before the envelope's edge, not left to the mechanical stops.
    fn protective_stop(&mut self, io: &mut TickIo<'_>, since: f64) {
        self.estimate(io);
        let f0 = *self.stop_f0.get_or_insert(self.force_ref);
        let ramp = if since < STOP_RAMP_S - 1e-9 {
            f0 * (1.0 - since / STOP_RAMP_S)
        } else {
            0.0
        };
        self.phase = Phase::Idle;
        self.state_code = 0.0;
        self.force_ref = ramp;
        // The fading force and the end stops' together stay within the
        // command's room.
        let (lo, hi) = command_room(io.envelope);
        io.command[0] = (ramp + end_stop_force(io, true)).clamp(lo, hi);
        self.publish(io.telemetry);
    }

    fn metrics(&self) -> Vec<Metric> {
        // The whole session's counts (the report's right-hand column).
        let c = &self.all;
        let share = |k: u32| {
            if c.judged() == 0 {
                f64::NAN
            } else {
                f64::from(k) / f64::from(c.judged())
            }
        };
        let after = c.after_mean_sd().map_or(f64::NAN, |(m, _)| m * 100.0);
        vec![
            Metric::new("interventions", "1", f64::from(c.interventions)),
            Metric::new("successful_share", "1", share(c.success)),
            Metric::new("too_weak_share", "1", share(c.too_weak)),
            Metric::new("too_strong_share", "1", share(c.too_strong)),
            Metric::new("xcom_after_cm", "cm", after),
            Metric::new("refused", "1", f64::from(c.refused)),
            Metric::new("peak_force_n", "N", c.peak_force),
            Metric::new("time_assisted_s", "s", c.assisted_s),
        ]
    }

    fn summary(&self) -> Vec<SummaryItem> {
        // The study's table (section 3.2): interventions, % successful / too
        // weak / too strong, XCoM after intervention; for the evaluation
        // window and for the whole session side by side.
        let item = |label: &str, value: String| SummaryItem {
            label: label.to_string(),
            value,
        };
        let pct = |c: &Counts, k: u32| -> String {
            let n = c.judged();
            if n == 0 {
                "-".into()
            } else {
                format!("{:.0} % ({k} of {n})", 100.0 * k as f64 / n as f64)
            }
        };
        let after = |c: &Counts| match c.after_mean_sd() {
            Some((m, sd)) => format!("{:.1} +- {:.1} cm", m * 100.0, sd * 100.0),
            None => "-".into(),
        };
        let windowed = self.window_s > 0.0;
        let row = |f: &dyn Fn(&Counts) -> String| -> String {
            if windowed {
                format!("{:<18} | {}", f(&self.window), f(&self.all))
            } else {
                f(&self.all)
            }
        };
        let mut out = Vec::new();
        out.push(item(
            "",
            if windowed {
                format!(
                    "{:<18} | whole session",
                    format!("last {:.0} s", self.window_s)
                )
            } else {
                "whole session".into()
            },
        ));
        out.push(item("interventions", row(&|c| c.interventions.to_string())));
        out.push(item("successful", row(&|c| pct(c, c.success))));
        out.push(item("too weak", row(&|c| pct(c, c.too_weak))));
        out.push(item("too strong", row(&|c| pct(c, c.too_strong))));
        out.push(item("XCoM after (|mean| +- SD)", row(&after)));
        out.push(item("refused", row(&|c| c.refused.to_string())));
        out.push(item(
            "peak force commanded",
            row(&|c| format!("{:.1} N", c.peak_force)),
        ));
        out.push(item(
            "time assisted",
            row(&|c| format!("{:.2} s", c.assisted_s)),
        ));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::balance::SPEC;

    #[test]
    fn limit_indexes_name_their_channels() {
        assert_eq!(SPEC.limits[POSITION_LIMIT].channel, "position");
        assert_eq!(SPEC.limits[FORCE_LIMIT].channel, "force");
    }
}
