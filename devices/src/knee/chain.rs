//! The passive kinematic chain of the knee orthosis (seed 002, §IV-A).
//!
//! The chain has six joints: q1 is the actuated flexion axis, q2, q3, q5, q6
//! passive rotations and q4 the passive slider. Written at point O in frame
//! R2, the Jacobian is block-triangular, so
//!
//! det J(O) = det|Jw1| · det|Jv2| = −q4 · C(q2) · (−q4 S(q5) + x_H C(q5) + x_B)
//!
//! and the chain is singular at q4 = 0, q2 = ±π/2, or −q4 S(q5) + x_H C(q5) + x_B = 0.
//! The angular block Jw1 is printed in the paper; we build it with nalgebra and
//! check that its determinant is C(q2), the first factor.

use nalgebra::Matrix3;
use thera_engine::math;

/// Link offset x_H of Fig. 6, m. Not printed in the paper: a value that keeps
/// the third factor's zero at q5 ≈ 36° with q4 = 0.25 m, consistent with the
/// paper's remark that the chain is singular only for large positive q5.
pub const X_H: f64 = 0.06;
/// Link offset x_B of Fig. 6, m (same remark as [`X_H`]).
pub const X_B: f64 = 0.12;
/// Nominal slider length q4, m (shank cuff about 25 cm below the knee).
pub const Q4_NOMINAL: f64 = 0.25;
/// Singularity margin below which a notice is raised.
pub const WARN_MARGIN: f64 = 0.25;

/// The angular block Jw1 of J(O) in R2 (first three columns, upper rows).
pub fn jw1(q2: f64) -> Matrix3<f64> {
    Matrix3::new(
        math::cos(q2),
        0.0,
        0.0, //
        -math::sin(q2),
        0.0,
        -1.0, //
        0.0,
        1.0,
        0.0,
    )
}

/// det J(O) and the distance from singularity, sharing one sine/cosine of
/// each angle.
pub fn evaluate(q2: f64, q4: f64, q5: f64) -> (f64, f64) {
    let (s5, c5) = math::sin_cos(q5);
    evaluate_trig(math::cos(q2), q4, (c5, s5))
}

/// [`evaluate`] from cos q2 and (cos q5, sin q5), which the controller
/// carries from tick to tick ([`super::carry`]).
pub fn evaluate_trig(c2: f64, q4: f64, (c5, s5): (f64, f64)) -> (f64, f64) {
    let third = -q4 * s5 + X_H * c5 + X_B;
    let det = -q4 * c2 * third;
    let f1 = (q4 * (1.0 / Q4_NOMINAL)).abs();
    let f2 = c2.abs();
    let f3 = third * (1.0 / (X_H + X_B));
    (det, f1.min(f2).min(f3.max(0.0)).clamp(0.0, 1.0))
}

/// det J(O) from the paper's closed form (angles in rad, q4 in m), m².
pub fn det_j(q2: f64, q4: f64, q5: f64) -> f64 {
    evaluate(q2, q4, q5).0
}

/// Distance from singularity in [0, 1]: the smallest of the three factors,
/// each normalised by its value in the nominal configuration (1 = nominal,
/// 0 = singular).
pub fn singularity_margin(q2: f64, q4: f64, q5: f64) -> f64 {
    evaluate(q2, q4, q5).1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jw1_determinant_is_cos_q2() {
        for q2 in [-1.2, -0.3, 0.0, 0.4, 1.0] {
            assert!((jw1(q2).determinant() - math::cos(q2)).abs() < 1e-12);
        }
    }

    #[test]
    fn singular_configurations_of_the_paper() {
        // q4 = 0
        assert_eq!(det_j(0.1, 0.0, 0.1), 0.0);
        // q2 = ±π/2
        assert!(det_j(std::f64::consts::FRAC_PI_2, 0.25, 0.0).abs() < 1e-12);
        assert!(det_j(-std::f64::consts::FRAC_PI_2, 0.25, 0.0).abs() < 1e-12);
        // third factor: solve −q4 S(q5) + x_H C(q5) + x_B = 0 for q5 by bisection
        let f = |q5: f64| -Q4_NOMINAL * math::sin(q5) + X_H * math::cos(q5) + X_B;
        let (mut a, mut b) = (0.0_f64, 1.5_f64);
        for _ in 0..80 {
            let m = 0.5 * (a + b);
            if f(a) * f(m) <= 0.0 {
                b = m
            } else {
                a = m
            }
        }
        assert!(det_j(0.0, Q4_NOMINAL, a).abs() < 1e-9);
        assert!(a.to_degrees() > 30.0, "singular only for large positive q5");
        assert!(singularity_margin(0.0, Q4_NOMINAL, a) < 1e-6);
        // nominal configuration
        assert!((singularity_margin(0.0, Q4_NOMINAL, 0.0) - 1.0).abs() < 1e-12);
        assert!((det_j(0.0, Q4_NOMINAL, 0.0) + Q4_NOMINAL * (X_H + X_B)).abs() < 1e-12);
    }
}
