//! The safety supervisor (contract 4). It sits between controller and
//! actuator in the control thread, every tick, in real sessions and dry-runs
//! alike. Each requirement has an ID; the tests that prove it name the ID.
//!
//! | ID | requirement |
//! |----|-------------|
//! | SAFE-001 | every actuator command is clamped to the envelope's magnitude limit every tick |
//! | SAFE-002 | a position outside the range-of-motion envelope starts the protective stop in that tick |
//! | SAFE-003 | a speed outside the envelope starts the protective stop in that tick |
//! | SAFE-004 | a measured force/torque outside the envelope starts the protective stop in that tick |
//! | SAFE-005 | a non-finite sensor value starts the protective stop in that tick |
//! | SAFE-006 | a stale sensor (no new sample for [`STALE_S`], counted in the session's ticks) starts the protective stop |
//! | SAFE-007 | a fault reported by the plant starts the protective stop in that tick |
//! | SAFE-008 | a non-finite actuator command is replaced by zero and starts the protective stop |
//! | SAFE-009 | a protective stop is latched for the session: nothing resumes motion |
//! | SAFE-010 | the safe state is decided from the measured state alone — every rest condition of the device (speeds near zero, commands within the safe-state limits) held for its settling interval — and must begin within the device's documented bound; the moment is recorded, an overrun is a recorded fault, after which every command with a safe-state limit is held to it |
//! | SAFE-011 | a script or patient profile can narrow the envelope, never widen it |
//! | SAFE-012 | every way out of a session (completion, script abort or error, limits, signals, operator, lost threads, breaches) ends in a recorded protective stop |
//! | SAFE-013 | a protective stop on one device stops every device of the session |
//!
//! Kept in one file on purpose (about 610 lines before its tests): the
//! requirement table above and the code that meets each requirement are
//! read together in a safety review, and nothing here is used elsewhere
//! except through the supervisor's own types.

use crate::capacity::{MAX_ACTUATORS, MAX_CHANNELS, MAX_LIMITS};
use crate::device::SenseStatus;
use crate::envelope::{Envelope, NarrowError};
use crate::spec::{DeviceSpec, LimitKind, StopSpec};

/// How long a sensor may go without a new sample before it is stale, s:
/// the same promise at every control rate (ten ticks at 1 kHz, five at
/// 500 Hz, twenty at 2 kHz; see [`stale_ticks`]).
pub const STALE_S: f64 = 0.010;

/// Most ticks the stale bound spans, at the fastest control rate a session
/// may run (10 kHz).
pub const MAX_STALE_TICKS: usize = 100;

/// The ticks without a new sample after which a sensor is stale at control
/// period `dt`, s: [`STALE_S`] in whole ticks, rounded up (at least one).
pub fn stale_ticks(dt: f64) -> u32 {
    ((STALE_S / dt - 1e-9).ceil().max(1.0) as u32).min(MAX_STALE_TICKS as u32)
}

/// What the supervisor found wrong. Matched on by kind, never by text.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// A limited channel left its envelope.
    OutOfEnvelope {
        /// Index into `spec.limits`.
        limit: usize,
        /// Kind of the limit.
        kind: LimitKind,
        /// The offending value.
        value: f64,
        /// Envelope minimum in force.
        min: f64,
        /// Envelope maximum in force.
        max: f64,
    },
    /// A sensor read NaN or infinity.
    NonFiniteSensor {
        /// Index into the plant's sensor names.
        sensor: usize,
    },
    /// A telemetry channel computed by the controller is not finite.
    NonFiniteTelemetry {
        /// Channel index.
        channel: usize,
    },
    /// The controller produced a non-finite command.
    NonFiniteCommand {
        /// Actuator index.
        actuator: usize,
    },
    /// No new sensor sample for this many ticks.
    StaleSensor {
        /// Ticks without a new sample.
        ticks: u32,
        /// In real time, the latest the control loop woke up over those
        /// ticks, µs: a stale sample on a loop that woke on time is the
        /// sensor's own; one behind late wake-ups may be the host's timing.
        /// None in virtual time.
        wake_late_max_us: Option<f64>,
    },
    /// The plant reported a fault.
    Plant {
        /// Plant fault code.
        code: u16,
        /// Description.
        what: &'static str,
    },
    /// The safe state was not reached within the documented bound.
    StopBoundExceeded {
        /// The bound, s.
        bound_s: f64,
    },
}

impl Fault {
    /// Short machine-readable name of the fault kind.
    pub fn code(&self) -> &'static str {
        match self {
            Fault::OutOfEnvelope { kind, .. } => match kind {
                LimitKind::Position => "rom_breach",
                LimitKind::Speed => "speed_breach",
                LimitKind::Load => "load_breach",
            },
            Fault::NonFiniteSensor { .. } => "non_finite_sensor",
            Fault::NonFiniteTelemetry { .. } => "non_finite_telemetry",
            Fault::NonFiniteCommand { .. } => "non_finite_command",
            Fault::StaleSensor { .. } => "stale_sensor",
            Fault::Plant { .. } => "plant_fault",
            Fault::StopBoundExceeded { .. } => "stop_bound_exceeded",
        }
    }

    /// The requirement of the table above that this fault stops by (a
    /// non-finite computed channel: contract 4 itself).
    pub fn requirement(&self) -> &'static str {
        match self {
            Fault::OutOfEnvelope { kind, .. } => match kind {
                LimitKind::Position => "SAFE-002",
                LimitKind::Speed => "SAFE-003",
                LimitKind::Load => "SAFE-004",
            },
            Fault::NonFiniteSensor { .. } => "SAFE-005",
            Fault::StaleSensor { .. } => "SAFE-006",
            Fault::Plant { .. } => "SAFE-007",
            Fault::NonFiniteCommand { .. } => "SAFE-008",
            Fault::StopBoundExceeded { .. } => "SAFE-010",
            Fault::NonFiniteTelemetry { .. } => "contract 4",
        }
    }
}

/// Why a protective stop started. `Copy`, with no text: built on the control path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopCause {
    /// The protocol finished; devices are brought to their safe state.
    Completed,
    /// The supervisor found a fault on device `device`.
    Fault {
        /// Device index in the session.
        device: usize,
        /// The fault.
        fault: Fault,
    },
    /// The script called `abort()`.
    ScriptAbort,
    /// The script raised an error.
    ScriptError,
    /// The script exceeded one of its sandbox limits.
    ScriptLimit,
    /// The session reached its maximum length.
    SessionTimeLimit,
    /// The operator pressed the stop key.
    Operator,
    /// The process received a signal (SIGINT = 2, SIGTERM = 15, SIGHUP = 1, SIGQUIT = 3).
    Signal(i32),
    /// The monitor died or its channel closed.
    MonitorLost,
    /// The script thread died or its channel closed.
    ScriptLost,
    /// The real-time control thread panicked: the stop runs on it once the
    /// panic is caught (or, if it cannot, the drives' own reaction to the
    /// master's loss holds them).
    ControlLost,
    /// The recorder could not write the recording (a full disk, a file
    /// size limit, an I/O error) and ended.
    RecorderLost,
    /// In real time, the recorder fell behind: telemetry or an event could
    /// not be handed over (the disk did not keep up). Nothing is left out
    /// unsaid: the session stops rather than go on unrecorded.
    RecorderBehind,
}

impl StopCause {
    /// Short machine-readable name.
    pub fn code(&self) -> &'static str {
        match self {
            StopCause::Completed => "completed",
            StopCause::Fault { .. } => "safety",
            StopCause::ScriptAbort => "script_abort",
            StopCause::ScriptError => "script_error",
            StopCause::ScriptLimit => "script_limit",
            StopCause::SessionTimeLimit => "session_time_limit",
            StopCause::Operator => "operator",
            StopCause::Signal(_) => "signal",
            StopCause::MonitorLost => "monitor_lost",
            StopCause::ScriptLost => "script_lost",
            StopCause::ControlLost => "control_lost",
            StopCause::RecorderLost => "recorder_lost",
            StopCause::RecorderBehind => "recorder_behind",
        }
    }
}

/// Per-device supervisor state.
#[derive(Debug, Clone)]
pub struct Supervisor {
    spec: &'static DeviceSpec,
    /// (limit index, telemetry channel) of every limit whose channel the
    /// device publishes, resolved once (not per tick); the first `n_checked`.
    checked: [(usize, usize); MAX_LIMITS],
    n_checked: usize,
    /// The envelope in force.
    pub envelope: Envelope,
    last_seq: Option<u64>,
    same_seq: u32,
    /// The control period, s, and the stale bound in its ticks
    /// ([`Supervisor::set_period`]; 1 kHz until told).
    period: f64,
    stale_after: u32,
    clamping: [bool; MAX_ACTUATORS],
    stop: Option<StopState>,
    /// (telemetry column, largest magnitude) of every rest condition of the
    /// safe state whose column the device publishes; the first `n_rest`.
    rest: [(usize, f64); MAX_CHANNELS],
    n_rest: usize,
    /// Per limit: the least and greatest value seen while running, since
    /// the limit's envelope last changed.
    seen: [(f64, f64); MAX_LIMITS],
    /// Per limit: the closest approach to its envelope in earlier spans of
    /// the session (each judged against the envelope then in force).
    closest: [Option<Approach>; MAX_LIMITS],
}

/// The closest a limited channel came to the edge of its envelope while
/// its device ran (before any stop), judged against the envelope in force
/// at the time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approach {
    /// The value, in the channel's unit.
    pub value: f64,
    /// Envelope minimum in force then.
    pub min: f64,
    /// Envelope maximum in force then.
    pub max: f64,
}

impl Approach {
    /// Where the envelope's use is counted from: zero when the envelope
    /// holds it (a torque, a speed, an angle from full extension), else
    /// the envelope's centre (a leg's stroke).
    fn neutral(&self) -> f64 {
        if self.min <= 0.0 && 0.0 <= self.max {
            0.0
        } else {
            0.5 * (self.min + self.max)
        }
    }

    /// How far the value is from the edge on its side of the neutral
    /// point, in the channel's unit (negative beyond it).
    pub fn margin(&self) -> f64 {
        if self.value >= self.neutral() {
            self.max - self.value
        } else {
            self.value - self.min
        }
    }

    /// How much of the envelope the value used on its side of the neutral
    /// point: 0 there, 1 at the edge, above 1 beyond it (17.98 Nm against
    /// ±25 Nm is 0.72; 60 deg in 0 .. 80 deg is 0.75). An edge at the
    /// neutral point is used only by a value beyond it.
    pub fn usage(&self) -> f64 {
        let n = self.neutral();
        let (reach, room) = if self.value >= n {
            (self.value - n, self.max - n)
        } else {
            (n - self.value, n - self.min)
        };
        if room > 0.0 {
            reach / room
        } else if reach > 0.0 {
            f64::INFINITY
        } else {
            0.0
        }
    }

    /// The closer of the two extremes `seen` of a span, judged against
    /// `(min, max)`; none if nothing was seen (or the envelope is unbounded).
    fn of_span(seen: (f64, f64), (min, max): (f64, f64)) -> Option<Approach> {
        if !(seen.0 <= seen.1 && min.is_finite() && max.is_finite()) {
            return None;
        }
        let lo = Approach {
            value: seen.0,
            min,
            max,
        };
        let hi = Approach {
            value: seen.1,
            min,
            max,
        };
        Some(if lo.usage() > hi.usage() { lo } else { hi })
    }

    /// The closer of two approaches.
    fn closer(a: Option<Approach>, b: Option<Approach>) -> Option<Approach> {
        match (a, b) {
            (Some(a), Some(b)) => Some(if b.usage() > a.usage() { b } else { a }),
            (a, b) => a.or(b),
        }
    }
}

/// The latched protective stop of one device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopState {
    /// Why it stopped.
    pub cause: StopCause,
    /// Session time the stop began, s.
    pub t0: f64,
    /// Seconds after `t0` at which the safe state was reached: the start of
    /// the settling interval over which the measured state stayed at rest.
    pub reached_after: Option<f64>,
    /// Seconds after `t0` since which the measured state has been at rest
    /// without a break (while it is, and until the safe state is reached).
    pub resting_since: Option<f64>,
    /// Whether the bound was exceeded.
    pub bound_exceeded: bool,
}

/// Index of the first NaN or infinity in `v`.
pub fn first_non_finite(v: &[f64]) -> Option<usize> {
    v.iter().position(|x| !x.is_finite())
}

/// Whether every value of `v` is finite (no NaN, no infinity).
#[inline]
pub fn all_finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// A clamp that began this tick (recorded once per episode).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClampEvent {
    /// Actuator index.
    pub actuator: usize,
    /// Requested command.
    pub requested: f64,
    /// Applied command.
    pub applied: f64,
}

impl Supervisor {
    /// A supervisor for `spec` with `envelope` in force.
    pub fn new(spec: &'static DeviceSpec, envelope: Envelope) -> Supervisor {
        let mut checked = [(0, 0); MAX_LIMITS];
        let mut n_checked = 0;
        for (i, l) in spec.limits.iter().take(MAX_LIMITS).enumerate() {
            if let Some(ch) = spec.channel_index(l.channel) {
                checked[n_checked] = (i, ch);
                n_checked += 1;
            }
        }
        let mut rest = [(0, 0.0); MAX_CHANNELS];
        let mut n_rest = 0;
        for r in spec.stop.rest.iter().take(MAX_CHANNELS) {
            if let Some(ch) = spec.channel_index(r.channel) {
                rest[n_rest] = (ch, r.max);
                n_rest += 1;
            }
        }
        Supervisor {
            spec,
            checked,
            n_checked,
            envelope,
            last_seq: None,
            same_seq: 0,
            period: 1e-3,
            stale_after: stale_ticks(1e-3),
            clamping: [false; MAX_ACTUATORS],
            stop: None,
            rest,
            n_rest,
            seen: [(f64::INFINITY, f64::NEG_INFINITY); MAX_LIMITS],
            closest: [None; MAX_LIMITS],
        }
    }

    /// The session's control period, s: the stale bound and the stop's
    /// tolerances for the tick quantisation are derived from it, so that
    /// they promise the same in seconds at every rate.
    pub fn set_period(&mut self, dt: f64) {
        self.period = dt;
        self.stale_after = stale_ticks(dt);
    }

    /// Narrow limit `i` of the envelope in force (SAFE-011, see
    /// [`Envelope::narrow`]); the closest approach so far is kept against
    /// the envelope it was made under.
    pub fn narrow(&mut self, i: usize, min: f64, max: f64) -> Result<(f64, f64), NarrowError> {
        let before = self.envelope.limit(i);
        let applied = self.envelope.narrow(i, min, max)?;
        let span = Approach::of_span(self.seen[i], before);
        self.closest[i] = Approach::closer(self.closest[i], span);
        self.seen[i] = (f64::INFINITY, f64::NEG_INFINITY);
        Ok(applied)
    }

    /// The closest approach of every limit whose channel the device
    /// publishes and that was seen: (limit index, approach).
    pub fn approaches(&self) -> Vec<(usize, Approach)> {
        self.checked[..self.n_checked]
            .iter()
            .filter_map(|&(i, _)| {
                let span = Approach::of_span(self.seen[i], self.envelope.limit(i));
                Approach::closer(self.closest[i], span).map(|a| (i, a))
            })
            .collect()
    }

    /// The latched stop, if any.
    pub fn stop_state(&self) -> Option<&StopState> {
        self.stop.as_ref()
    }

    /// Latch the protective stop (SAFE-009: the first cause wins; a stop is never undone).
    /// Returns true when this call started it.
    pub fn latch(&mut self, cause: StopCause, t: f64) -> bool {
        if self.stop.is_some() {
            return false;
        }
        self.stop = Some(StopState {
            cause,
            t0: t,
            reached_after: None,
            resting_since: None,
            bound_exceeded: false,
        });
        true
    }

    /// SAFE-005, SAFE-006, SAFE-007: check raw sensor values and plant status.
    #[inline]
    pub fn check_sensors(&mut self, sensors: &[f64], status: SenseStatus) -> Option<Fault> {
        // The common case — no plant fault, a new sample, every value
        // finite — in one test; anything else is sorted out of line.
        let fresh = self.last_seq != Some(status.sample_seq);
        if status.fault.is_none() & fresh & all_finite(sensors) {
            self.same_seq = 0;
            self.last_seq = Some(status.sample_seq);
            return None;
        }
        self.sensor_fault(sensors, status)
    }

    /// The plant's fault, else the first non-finite value, else the count
    /// of ticks without a new sample (a fault once they span [`STALE_S`]).
    #[cold]
    fn sensor_fault(&mut self, sensors: &[f64], status: SenseStatus) -> Option<Fault> {
        if let Some(f) = status.fault {
            return Some(Fault::Plant {
                code: f.code,
                what: f.what,
            });
        }
        if !all_finite(sensors) {
            return first_non_finite(sensors).map(|i| Fault::NonFiniteSensor { sensor: i });
        }
        if self.last_seq == Some(status.sample_seq) {
            self.same_seq += 1;
            if self.same_seq >= self.stale_after {
                return Some(Fault::StaleSensor {
                    ticks: self.same_seq,
                    wake_late_max_us: None,
                });
            }
        } else {
            self.same_seq = 0;
        }
        self.last_seq = Some(status.sample_seq);
        None
    }

    /// SAFE-002, SAFE-003, SAFE-004: check the limited telemetry channels
    /// (and that every channel is finite), keeping the extremes each
    /// reached for the report. The common case — all finite, all inside —
    /// is one pass without a branch per value; a breach is then looked for
    /// in full, out of line.
    #[inline]
    pub fn check_telemetry(&mut self, telemetry: &[f64]) -> Option<Fault> {
        let mut inside = all_finite(telemetry);
        for &(i, ch) in &self.checked[..self.n_checked] {
            let v = telemetry[ch];
            let (min, max) = self.envelope.limits[i];
            inside &= (v >= min) & (v <= max);
            let seen = &mut self.seen[i];
            *seen = (seen.0.min(v), seen.1.max(v));
        }
        if inside {
            None
        } else {
            self.telemetry_fault(telemetry)
        }
    }

    /// The first non-finite channel, else the first limit breached.
    #[cold]
    fn telemetry_fault(&self, telemetry: &[f64]) -> Option<Fault> {
        if let Some(i) = first_non_finite(telemetry) {
            return Some(Fault::NonFiniteTelemetry { channel: i });
        }
        for &(i, ch) in &self.checked[..self.n_checked] {
            let v = telemetry[ch];
            let (min, max) = self.envelope.limit(i);
            if v < min || v > max {
                return Some(Fault::OutOfEnvelope {
                    limit: i,
                    kind: self.spec.limits[i].kind,
                    value: v,
                    min,
                    max,
                });
            }
        }
        None
    }

    /// SAFE-001, SAFE-008: clamp every actuator command in place. Returns
    /// whether there is anything to record: then the clamps that began this
    /// tick are in `began` (which must come in empty; the caller takes them
    /// out) and a non-finite command, replaced by zero, is in the fault.
    /// The common case — every command finite, inside its limit, no clamp
    /// under way — is one pass without a branch per actuator.
    #[inline]
    pub fn clamp(
        &mut self,
        command: &mut [f64],
        began: &mut [Option<ClampEvent>; MAX_ACTUATORS],
    ) -> ClampOutcome {
        let n = command.len().min(MAX_ACTUATORS);
        let mut quiet = true;
        for ((c, m), clamping) in command[..n]
            .iter()
            .zip(&self.envelope.actuator_max)
            .zip(&self.clamping)
        {
            // False for a NaN command too.
            quiet &= (c.abs() <= *m) & !*clamping;
        }
        if quiet {
            ClampOutcome::Quiet
        } else {
            self.clamp_slow(&mut command[..n], began)
        }
    }

    #[cold]
    fn clamp_slow(
        &mut self,
        command: &mut [f64],
        began: &mut [Option<ClampEvent>; MAX_ACTUATORS],
    ) -> ClampOutcome {
        let mut fault = None;
        for (i, c) in command.iter_mut().enumerate() {
            let m = self.envelope.actuator_max[i];
            if !c.is_finite() {
                *c = 0.0;
                fault = Some(Fault::NonFiniteCommand { actuator: i });
                continue;
            }
            let applied = c.clamp(-m, m);
            let clamped = applied != *c;
            if clamped && !self.clamping[i] {
                began[i] = Some(ClampEvent {
                    actuator: i,
                    requested: *c,
                    applied,
                });
            }
            self.clamping[i] = clamped;
            *c = applied;
        }
        ClampOutcome::Record(fault)
    }

    /// Whether the measured state meets every rest condition of the safe
    /// state (false for a non-finite value).
    pub fn at_rest(&self, telemetry: &[f64]) -> bool {
        self.rest[..self.n_rest]
            .iter()
            .all(|&(ch, max)| telemetry[ch].abs() <= max)
    }

    /// SAFE-010: account for one tick of the protective stop, from this
    /// tick's telemetry (the measured channels and the commands applied).
    /// The safe state is reached once the measured state has been at rest
    /// for the settling interval without a break; it is reached at the
    /// start of that interval. The bound is missed when no such interval
    /// has begun by then, or one that had begun breaks off after it.
    pub fn stop_progress(&mut self, t: f64, telemetry: &[f64]) -> StopProgress {
        let StopSpec {
            bound_s, settle_s, ..
        } = self.spec.stop;
        let at_rest = self.at_rest(telemetry);
        let dt = self.period;
        let Some(s) = self.stop.as_mut() else {
            return StopProgress::NotStopped;
        };
        if s.reached_after.is_some() {
            return StopProgress::Safe;
        }
        let since = t - s.t0;
        if at_rest {
            let start = *s.resting_since.get_or_insert(since);
            // Half a control period of tolerance for the tick quantisation.
            if since - start + 0.5 * dt >= settle_s {
                s.reached_after = Some(start);
                s.resting_since = None;
                return StopProgress::ReachedNow(start);
            }
        } else {
            s.resting_since = None;
        }
        // One control period and a half of tolerance for the quantisation.
        let late = s.resting_since.unwrap_or(since) > bound_s + 1.5 * dt;
        if late && !s.bound_exceeded {
            s.bound_exceeded = true;
            return StopProgress::BoundExceededNow;
        }
        if s.bound_exceeded {
            StopProgress::BoundExceeded
        } else {
            StopProgress::Stopping
        }
    }

    /// Once the bound is missed: hold every actuator command that has a
    /// rest condition to that limit from now on, by narrowing the envelope
    /// (so the clamp enforces it and records it).
    pub fn hold_to_rest_limits(&mut self) {
        let nc = self.spec.channels.len();
        for &(ch, max) in &self.rest[..self.n_rest] {
            if let Some(a) = ch.checked_sub(nc) {
                self.envelope.narrow_actuator(a, max);
            }
        }
    }
}

/// What [`Supervisor::clamp`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClampOutcome {
    /// Every command inside its limit and no clamp under way: nothing to record.
    Quiet,
    /// Clamps may have begun (see `began`), with the non-finite-command fault if any.
    Record(Option<Fault>),
}

/// Progress of a protective stop, tick by tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopProgress {
    /// No stop latched.
    NotStopped,
    /// Stopping, within the bound.
    Stopping,
    /// The safe state was reached this tick, this many seconds after the stop began.
    ReachedNow(f64),
    /// The safe state was reached earlier.
    Safe,
    /// The bound was passed this tick without the safe state.
    BoundExceededNow,
    /// The bound was passed earlier.
    BoundExceeded,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_finite_finds_every_kind_of_non_finite_value() {
        assert!(all_finite(&[]));
        assert!(all_finite(&[
            0.0,
            -0.0,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            1e-320
        ]));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for at in 0..3 {
                let mut v = [1.0, f64::MAX, -2.5];
                v[at] = bad;
                assert!(!all_finite(&v), "{bad} at {at}");
                assert_eq!(first_non_finite(&v), Some(at));
            }
        }
        // Opposite infinities do not cancel.
        assert!(!all_finite(&[f64::INFINITY, f64::NEG_INFINITY]));
        // Finite values whose sum would overflow are still finite.
        assert!(all_finite(&[f64::MAX, f64::MAX, 1.0]));
        assert!(all_finite(&[f64::MIN, -1e308, 0.0]));
        assert!(!all_finite(&[f64::MAX, f64::MAX, f64::NAN]));
        // Every NaN, whatever its sign and payload, and the values on either
        // side of the exponent boundary.
        for bits in [
            0x7ff0_0000_0000_0001u64,
            0x7ff8_0000_0000_0000,
            0xfff8_0000_0000_0001,
            0x7fff_ffff_ffff_ffff,
            0xffff_ffff_ffff_ffff,
            0x7fef_ffff_ffff_ffff,
            0xffef_ffff_ffff_ffff,
            0x0000_0000_0000_0001,
            0x8000_0000_0000_0000,
        ] {
            let x = f64::from_bits(bits);
            assert_eq!(all_finite(&[1.0, x]), x.is_finite(), "{bits:#x}");
        }
        // Agrees with `is_finite` over spread bit patterns, exponents of all
        // ones included.
        let mut rng = crate::rng::Rng::new(7);
        for _ in 0..100_000 {
            let mut v = [0.0; 5];
            for x in &mut v {
                let mut bits = rng.next_u64();
                if bits % 10 == 0 {
                    bits |= 0x7ff0_0000_0000_0000;
                }
                *x = f64::from_bits(bits);
            }
            assert_eq!(all_finite(&v), v.iter().all(|x| x.is_finite()), "{v:?}");
        }
    }

    #[test]
    fn usage_is_counted_from_zero_or_the_centre() {
        let a = |value, min, max| Approach { value, min, max };
        // A torque limit: from zero, on either side.
        assert!((a(17.98, -25.0, 25.0).usage() - 0.7192).abs() < 1e-9);
        assert!((a(-12.5, -25.0, 25.0).usage() - 0.5).abs() < 1e-9);
        assert!((a(17.98, -25.0, 25.0).margin() - 7.02).abs() < 1e-9);
        // An angle range starting at full extension: from zero; the edge
        // at zero is used only beyond it.
        assert!((a(60.0, 0.0, 80.0).usage() - 0.75).abs() < 1e-9);
        assert_eq!(a(0.0, 0.0, 80.0).usage(), 0.0);
        assert_eq!(a(-0.5, 0.0, 80.0).usage(), f64::INFINITY);
        assert!((a(-0.5, 0.0, 80.0).margin() + 0.5).abs() < 1e-9);
        // A stroke away from zero: from its centre.
        assert!((a(0.19, 0.1, 0.2).usage() - 0.8).abs() < 1e-9);
        assert!((a(0.19, 0.1, 0.2).margin() - 0.01).abs() < 1e-9);
    }
}
