//! Elastic mechanical end stops of the simulated bodies: where a device's
//! travel ends in hardware (a bumper), the simulation ends it too, so it
//! never shows a state the real device cannot reach.

/// A pair of elastic end stops at `lo` and `hi` on one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndStops {
    /// Lower end of the travel, in the axis' unit.
    pub lo: f64,
    /// Upper end of the travel.
    pub hi: f64,
    /// Bumper stiffness, force (or torque) per unit of penetration.
    pub stiffness: f64,
    /// Bumper damping, force (or torque) per unit of speed.
    pub damping: f64,
}

impl EndStops {
    /// The force (or torque) the stops apply at position `x` and speed `v`:
    /// a spring and damper beyond a stop, zero inside the travel. A bumper
    /// pushes the axis back, it never pulls it further.
    pub fn force(&self, x: f64, v: f64) -> f64 {
        if x > self.hi {
            (-self.stiffness * (x - self.hi) - self.damping * v).min(0.0)
        } else if x < self.lo {
            (self.stiffness * (self.lo - x) - self.damping * v).max(0.0)
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn end_stops_push_back_only_beyond_the_travel() {
        let s = EndStops {
            lo: -1.0,
            hi: 2.0,
            stiffness: 100.0,
            damping: 10.0,
        };
        assert_eq!(s.force(0.0, 50.0), 0.0);
        assert_eq!(s.force(2.0, 5.0), 0.0);
        assert!((s.force(2.1, 0.0) + 10.0).abs() < 1e-9);
        assert!((s.force(-1.1, 0.0) - 10.0).abs() < 1e-9);
        // Arriving: spring and damper together.
        assert!((s.force(2.1, 1.0) + 20.0).abs() < 1e-9);
        // Leaving fast: the damper would pull; a bumper does not.
        assert_eq!(s.force(2.1, -5.0), 0.0);
        assert_eq!(s.force(-1.1, 5.0), 0.0);
    }
}
