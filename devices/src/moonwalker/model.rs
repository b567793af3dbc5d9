//! The equations of seed 000 (Krut, Benoit, Dombre, Pierrot, MoonWalker) as
//! pure functions: the force-sharing beam, eqs. (1)–(7), and the foot
//! pressure chain, eqs. (8)–(14).

use thera_engine::math;

/// Normalised pressure p̂ = (p − p_min)/(p_max − p_min), eq. (8), limited to
/// [0, 1] (a reading outside the calibrated range is clipped). A sensor whose
/// calibrated range is empty reads 0.
pub fn normalise(p: f64, p_min: f64, p_max: f64) -> f64 {
    let span = p_max - p_min;
    if span.is_finite() && span > 0.0 {
        ((p - p_min) / span).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// The first-order low-pass of eq. (9): G(s) = ω0/(s + ω0) discretised as
/// y\[k\] = a (ω0 T_e x\[k\] + y\[k−1\]), a = 1/(1 + ω0 T_e).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPass {
    y: f64,
}

impl LowPass {
    /// A filter at rest.
    pub fn new() -> LowPass {
        LowPass { y: 0.0 }
    }

    /// One sample `x` at period `te` with cut-off `f0` Hz; returns y\[k\].
    pub fn step(&mut self, x: f64, f0: f64, te: f64) -> f64 {
        let w0te = std::f64::consts::TAU * f0 * te;
        let a = 1.0 / (1.0 + w0te);
        self.y = a * (w0te * x + self.y);
        self.y
    }

    /// The last output.
    pub fn value(&self) -> f64 {
        self.y
    }
}

impl Default for LowPass {
    fn default() -> Self {
        Self::new()
    }
}

/// The pressure of one foot: the mean of its three sensors, eq. (10)/(11).
pub fn foot(p: &[f64]) -> f64 {
    p.iter().sum::<f64>() / p.len().max(1) as f64
}

/// Below this total normalised pressure, eq. (12) is not evaluated (both
/// feet read nothing: the walker is off the ground or the sensors are off).
pub const ETA_GUARD: f64 = 0.02;

/// η = (p_right − p_left)/(p_right + p_left), eq. (12); `None` when both feet
/// read (almost) nothing.
pub fn eta(p_left: f64, p_right: f64) -> Option<f64> {
    let sum = p_left + p_right;
    if !(sum.is_finite() && sum > ETA_GUARD) {
        return None;
    }
    Some(((p_right - p_left) / sum).clamp(-1.0, 1.0))
}

/// ε = f(η), eq. (14): −1 up to −1 + τ, 1 from 1 − τ, and between them the
/// cubic −η³/(2(1−τ)³) + 3η/(2(1−τ)), which meets both steps with zero slope.
pub fn shape(eta: f64, tau: f64) -> f64 {
    let k = 1.0 - tau;
    if eta <= -k {
        -1.0
    } else if eta >= k {
        1.0
    } else {
        -eta * eta * eta / (2.0 * k * k * k) + 3.0 * eta / (2.0 * k)
    }
}

/// θ_d = θ_min + (1 + ε)/2 (θ_max − θ_min), eq. (13).
pub fn theta_d(eps: f64, theta_min: f64, theta_max: f64) -> f64 {
    theta_min + (1.0 + eps) / 2.0 * (theta_max - theta_min)
}

/// Stick forces F_l = (1 − ε)/2 F_b and F_r = (1 + ε)/2 F_b, eq. (4) (they
/// do not depend on the beam's tilt).
pub fn stick_forces(eps: f64, f_b: f64) -> (f64, f64) {
    ((1.0 - eps) / 2.0 * f_b, (1.0 + eps) / 2.0 * f_b)
}

/// The actuator force for static equilibrium, F_a = −F_b sin θ, eq. (4),
/// with θ the beam's tilt.
pub fn actuator_force(f_b: f64, tilt: f64) -> f64 {
    -f_b * math::sin(tilt)
}

/// Mechanical work of a full shift across a beam tilted by θ: W = F_b Δh
/// with Δh = 2l sin θ, eq. (7).
pub fn shift_work(f_b: f64, half_length: f64, tilt: f64) -> f64 {
    f_b * 2.0 * half_length * math::sin(tilt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq_8_to_12_against_hand_computed_values() {
        // eq. (8): 2.1 V in a calibrated 0.5 .. 4.5 V range is 0.4.
        assert!((normalise(2.1, 0.5, 4.5) - 0.4).abs() < 1e-12);
        assert_eq!(normalise(5.0, 0.5, 4.5), 1.0);
        assert_eq!(normalise(0.2, 0.5, 4.5), 0.0);
        assert_eq!(normalise(1.0, 1.0, 1.0), 0.0, "empty range");
        // eq. (9): f0 = 5 Hz, T_e = 1 ms: ω0 T_e = 0.0314159…, a = 0.969539…
        let w = std::f64::consts::TAU * 5.0 * 1e-3;
        let a = 1.0 / (1.0 + w);
        let mut f = LowPass::new();
        let y1 = f.step(1.0, 5.0, 1e-3);
        assert!((y1 - a * w).abs() < 1e-15);
        let y2 = f.step(1.0, 5.0, 1e-3);
        assert!((y2 - a * (w + a * w)).abs() < 1e-15);
        assert!((y1 - 0.030_459_2).abs() < 1e-6, "{y1}");
        // Steady state of a constant input is the input.
        for _ in 0..10_000 {
            f.step(0.7, 5.0, 1e-3);
        }
        assert!((f.value() - 0.7).abs() < 1e-9);
        // eq. (10): the mean of a foot's three sensors.
        assert!((foot(&[0.2, 0.4, 0.9]) - 0.5).abs() < 1e-12);
        // eq. (12).
        assert!((eta(0.2, 0.6).unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(eta(0.0, 0.8), Some(1.0));
        assert_eq!(eta(0.8, 0.0), Some(-1.0));
        assert_eq!(eta(0.0, 0.0), None, "both feet read nothing");
        assert_eq!(eta(f64::NAN, 0.5), None);
    }

    #[test]
    fn f_of_eta_is_c1_with_the_right_plateaus() {
        for tau in [0.05, 0.1, 0.2, 0.4] {
            let k = 1.0 - tau;
            // Plateaus.
            for e in [-1.0, -k - 1e-9, -k - 0.01] {
                assert_eq!(shape(e, tau), -1.0);
            }
            for e in [1.0, k + 1e-9, k + 0.01] {
                assert_eq!(shape(e, tau), 1.0);
            }
            // Continuity of value and slope at ±(1 − τ).
            let h = 1e-7;
            for edge in [k, -k] {
                let inside = edge - edge.signum() * h;
                assert!(
                    (shape(inside, tau) - shape(edge, tau)).abs() < 1e-6,
                    "value at {edge}"
                );
                let slope = (shape(inside, tau) - shape(inside - edge.signum() * h, tau)) / h;
                assert!(slope.abs() < 1e-5, "slope at {edge}: {slope}");
            }
            // Odd and monotonic in between.
            let mut prev = -1.0;
            for i in 0..=200 {
                let e = -1.0 + 2.0 * i as f64 / 200.0;
                let v = shape(e, tau);
                assert!(v >= prev - 1e-12, "monotonic");
                assert!((shape(-e, tau) + v).abs() < 1e-12, "odd");
                prev = v;
            }
            assert_eq!(shape(0.0, tau), 0.0);
        }
    }

    #[test]
    fn stick_forces_always_sum_to_the_balancer_force() {
        for i in 0..=40 {
            let eps = -1.0 + i as f64 / 20.0;
            for f_b in [0.0, 100.0, 320.0] {
                let (l, r) = stick_forces(eps, f_b);
                assert!((l + r - f_b).abs() < 1e-9);
                assert!(l >= -1e-12 && r >= -1e-12);
            }
        }
        assert_eq!(stick_forces(-1.0, 200.0), (200.0, 0.0));
        assert_eq!(stick_forces(1.0, 200.0), (0.0, 200.0));
        // eq. (13) maps the ends and the centre.
        assert_eq!(theta_d(-1.0, -7.0, 7.0), -7.0);
        assert_eq!(theta_d(1.0, -7.0, 7.0), 7.0);
        assert_eq!(theta_d(0.0, -7.0, 7.0), 0.0);
        // eq. (7): a 0.3 m beam tilted to bridge a 17 cm step: W = F_b × 0.17 m.
        let tilt = math::asin(0.17_f64 / 0.3);
        assert!((shift_work(200.0, 0.15, tilt) - 34.0).abs() < 1e-9);
        assert!((actuator_force(200.0, tilt) + 200.0 * 0.17 / 0.3).abs() < 1e-9);
    }
}
