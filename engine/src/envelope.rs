//! The envelope in force for one device: the hardware's limits, narrowed by
//! the patient profile and the protocol, never widened (SAFE-011); the
//! actuators' magnitude limits; and why a narrowing is refused.

use crate::capacity::{MAX_ACTUATORS, MAX_LIMITS};
use crate::spec::DeviceSpec;

/// The envelope in force for one device: hardware ∩ patient ∩ protocol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    /// Per limit, (min, max) in force (the supervisor checks against it).
    pub(crate) limits: [(f64, f64); MAX_LIMITS],
    /// Per actuator, the magnitude limit in force.
    pub(crate) actuator_max: [f64; MAX_ACTUATORS],
    n_limits: usize,
    n_actuators: usize,
}

/// Why a narrowing request was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NarrowError {
    /// min is not below max, or a bound is not finite.
    #[error("limits must be finite numbers with min < max (got {min} .. {max})")]
    Invalid {
        /// Requested minimum.
        min: f64,
        /// Requested maximum.
        max: f64,
    },
    /// The request does not overlap the envelope in force.
    #[error("{min} .. {max} does not overlap the envelope in force, {cur_min} .. {cur_max}")]
    Disjoint {
        /// Requested minimum.
        min: f64,
        /// Requested maximum.
        max: f64,
        /// Current minimum.
        cur_min: f64,
        /// Current maximum.
        cur_max: f64,
    },
}

impl Envelope {
    /// The hardware envelope of a device kind.
    pub fn hardware(spec: &DeviceSpec) -> Envelope {
        let mut e = Envelope {
            limits: [(f64::NEG_INFINITY, f64::INFINITY); MAX_LIMITS],
            actuator_max: [0.0; MAX_ACTUATORS],
            n_limits: spec.limits.len().min(MAX_LIMITS),
            n_actuators: spec.actuators.len().min(MAX_ACTUATORS),
        };
        for (i, l) in spec.limits.iter().take(MAX_LIMITS).enumerate() {
            e.limits[i] = (l.hw_min, l.hw_max);
        }
        for (i, a) in spec.actuators.iter().take(MAX_ACTUATORS).enumerate() {
            e.actuator_max[i] = a.max;
        }
        e
    }

    /// The range of limit `i`.
    pub fn limit(&self, i: usize) -> (f64, f64) {
        self.limits[i]
    }

    /// Magnitude limit of actuator `i`.
    pub fn actuator_max(&self, i: usize) -> f64 {
        self.actuator_max[i]
    }

    /// Number of limits.
    pub fn n_limits(&self) -> usize {
        self.n_limits
    }

    /// Narrow limit `i` to its intersection with `[min, max]` (SAFE-011: never
    /// widens). Returns the range now in force.
    pub fn narrow(&mut self, i: usize, min: f64, max: f64) -> Result<(f64, f64), NarrowError> {
        if !(min.is_finite() && max.is_finite() && min < max) {
            return Err(NarrowError::Invalid { min, max });
        }
        let (cur_min, cur_max) = self.limits[i];
        let lo = cur_min.max(min);
        let hi = cur_max.min(max);
        if lo >= hi {
            return Err(NarrowError::Disjoint {
                min,
                max,
                cur_min,
                cur_max,
            });
        }
        self.limits[i] = (lo, hi);
        Ok((lo, hi))
    }

    /// Narrow actuator `i`'s magnitude limit (never widens). Returns the limit in force.
    pub fn narrow_actuator(&mut self, i: usize, max: f64) -> f64 {
        if max.is_finite() && max >= 0.0 {
            self.actuator_max[i] = self.actuator_max[i].min(max);
        }
        self.actuator_max[i]
    }
}
