//! The park of one device: after its protective stop has reached its safe
//! state, a device whose plant will let it go with nothing holding its
//! load (a gravity-loaded joint on drives whose declared hold does not keep
//! it) is lowered to its rest before the plant's end ([`ParkSpec`]). At
//! rest is decided here from the measured state alone, as the safe state
//! is by the supervisor: every rest condition holds without a break for
//! the settling interval, within the park's bound.

use crate::capacity::MAX_CHANNELS;
use crate::spec::{DeviceSpec, ParkSpec};

/// Where a device's park stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParkState {
    /// No park: the device has none, its plant holds it, or its stop has
    /// not reached its safe state.
    None,
    /// Being lowered, since `t0` (session time, s); at rest without a
    /// break since `resting_since` s after `t0`, if it is.
    Lowering {
        /// Session time the park began, s.
        t0: f64,
        /// Seconds after `t0` since which the rest conditions have held.
        resting_since: Option<f64>,
    },
    /// At rest, `after_s` seconds after the park began (the start of the
    /// settling interval).
    AtRest {
        /// Seconds after the park's start.
        after_s: f64,
    },
    /// Not at rest within the park's bound.
    NotAtRest,
}

/// What one tick of the park found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParkProgress {
    /// Still lowering (or no park, or over).
    Lowering,
    /// At rest now, this many seconds after the park began.
    AtRestNow(f64),
    /// The bound passed without rest, now.
    NotAtRestNow,
}

/// A device's park: its spec's rest conditions resolved to telemetry
/// columns, and its state.
#[derive(Debug, Clone, Copy)]
pub struct Park {
    spec: Option<ParkSpec>,
    rest: [(usize, f64); MAX_CHANNELS],
    n_rest: usize,
    /// Where it stands.
    pub state: ParkState,
}

impl Park {
    /// The park of a device of `spec` (none begun).
    pub fn new(spec: &DeviceSpec) -> Park {
        let mut rest = [(0, 0.0); MAX_CHANNELS];
        let mut n_rest = 0;
        if let Some(p) = spec.stop.park {
            for r in p.rest.iter().take(MAX_CHANNELS) {
                if let Some(ch) = spec.channel_index(r.channel) {
                    rest[n_rest] = (ch, r.max);
                    n_rest += 1;
                }
            }
        }
        Park {
            spec: spec.stop.park,
            rest,
            n_rest,
            state: ParkState::None,
        }
    }

    /// The device has a park to run.
    pub fn exists(&self) -> bool {
        self.spec.is_some()
    }

    /// Begin lowering at session time `t` (a device with a park only).
    pub fn begin(&mut self, t: f64) {
        if self.spec.is_some() && self.state == ParkState::None {
            self.state = ParkState::Lowering {
                t0: t,
                resting_since: None,
            };
        }
    }

    /// Under way: begun and neither at rest nor past its bound.
    pub fn lowering(&self) -> bool {
        matches!(self.state, ParkState::Lowering { .. })
    }

    /// Seconds since the park began (0 before).
    pub fn since(&self, t: f64) -> f64 {
        match self.state {
            ParkState::Lowering { t0, .. } => t - t0,
            _ => 0.0,
        }
    }

    /// Account for one tick of the park at session time `t`, from this
    /// tick's telemetry (measured channels and the commands applied), `dt`
    /// the control period.
    pub fn progress(&mut self, t: f64, dt: f64, telemetry: &[f64]) -> ParkProgress {
        let (Some(spec), ParkState::Lowering { t0, resting_since }) = (self.spec, self.state)
        else {
            return ParkProgress::Lowering;
        };
        let at_rest = self.rest[..self.n_rest]
            .iter()
            .all(|&(ch, max)| telemetry[ch].abs() <= max);
        let since = t - t0;
        let resting_since = if at_rest {
            let start = resting_since.unwrap_or(since);
            // Half a control period of tolerance for the tick quantisation.
            if since - start + 0.5 * dt >= spec.settle_s {
                self.state = ParkState::AtRest { after_s: start };
                return ParkProgress::AtRestNow(start);
            }
            Some(start)
        } else {
            None
        };
        if resting_since.unwrap_or(since) > spec.bound_s + 1.5 * dt {
            self.state = ParkState::NotAtRest;
            return ParkProgress::NotAtRestNow;
        }
        self.state = ParkState::Lowering { t0, resting_since };
        ParkProgress::Lowering
    }

    /// Its bound, s (0 without a park).
    pub fn bound_s(&self) -> f64 {
        self.spec.map_or(0.0, |p| p.bound_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{RestSpec, StopSpec, EMPTY_SPEC};

    static SPEC: DeviceSpec = DeviceSpec {
        stop: StopSpec {
            park: Some(ParkSpec {
                doc: "",
                bound_s: 1.0,
                settle_s: 0.1,
                rest: &[RestSpec {
                    channel: "speed",
                    max: 1.0,
                }],
            }),
            ..EMPTY_SPEC.stop
        },
        channels: &[crate::spec::ChannelSpec {
            name: "speed",
            unit: "m/s",
            decimals: 2,
            doc: "",
        }],
        ..EMPTY_SPEC
    };

    /// At rest once the measured state has held its rest conditions for
    /// the settling interval without a break (a break starts it again),
    /// at the interval's start; not at rest once the bound has passed
    /// without such an interval; nothing before the park begins.
    #[test]
    fn at_rest_is_decided_from_the_measured_state_within_the_bound() {
        let dt = 0.01;
        let mut p = Park::new(&SPEC);
        assert!(p.exists());
        assert_eq!(p.progress(0.0, dt, &[0.0]), ParkProgress::Lowering);
        assert_eq!(p.state, ParkState::None, "not begun");
        p.begin(1.0);
        let mut speeds = [0.5; 15];
        speeds[0] = 5.0;
        speeds[3] = 3.0;
        let mut out = Vec::new();
        for (k, v) in speeds.iter().enumerate() {
            out.push(p.progress(1.0 + k as f64 * dt, dt, &[*v]));
        }
        // Resting from 0.04 s on (after the break at 0.03 s), 0.1 s later.
        assert!(
            matches!(out[14], ParkProgress::AtRestNow(a) if (a - 0.04).abs() < 1e-9),
            "{out:?}"
        );
        assert!(
            out[..14].iter().all(|o| *o == ParkProgress::Lowering),
            "{out:?}"
        );
        assert!(!p.lowering());
        // Never at rest: past the bound.
        let mut q = Park::new(&SPEC);
        q.begin(0.0);
        let mut t = 0.0;
        let mut last = ParkProgress::Lowering;
        while last == ParkProgress::Lowering {
            t += dt;
            last = q.progress(t, dt, &[2.0]);
        }
        assert_eq!(last, ParkProgress::NotAtRestNow);
        assert!(t > 1.0 && t < 1.0 + 3.0 * dt, "{t}");
        assert_eq!(q.state, ParkState::NotAtRest);
        // A kind without a park never begins one.
        let mut none = Park::new(&EMPTY_SPEC);
        none.begin(0.0);
        assert!(!none.lowering());
    }
}
