//! Functions of slowly changing arguments, carried from tick to tick.
//!
//! A joint angle moves by a small step per control period (0.0026 rad at
//! 150 deg/s and 1 kHz), so cos/sin and exponentials of it can be advanced
//! by the step instead of recomputed: cos/sin by the rotation
//! (c, s) ← (c·cos d − s·sin d, s·cos d + c·sin d), an exponential by
//! e ← e·exp(d), with cos d, sin d and exp d from short series whose first
//! omitted term is below 2e-17 for |d| < [`MAX_STEP`]. Larger steps, and
//! every [`REFRESH_TICKS`] advances, compute the function directly, so the
//! rounding of the products (about one unit in the last place per advance)
//! never accumulates past ~1e-13; tested against the library functions.
//! Cheaper than the library calls on a control tick, which is one long
//! chain of dependent arithmetic.

use thera_engine::math;

/// Largest step, in the function's argument, advanced by series (5 rad/s
/// of a joint angle at 1 kHz).
pub const MAX_STEP: f64 = 0.005;
/// Advances between direct recomputations.
pub const REFRESH_TICKS: u32 = 1024;

/// cos x and sin x of an argument x that changes a little every tick.
#[derive(Debug, Clone, Copy)]
pub struct CarriedTrig {
    x: f64,
    cos: f64,
    sin: f64,
    age: u32,
}

impl CarriedTrig {
    /// Start at `x` (computed directly).
    pub fn new(x: f64) -> CarriedTrig {
        let (sin, cos) = math::sin_cos(x);
        CarriedTrig {
            x,
            cos,
            sin,
            age: 0,
        }
    }

    /// (cos x, sin x) at the new argument `x`.
    #[inline]
    pub fn at(&mut self, x: f64) -> (f64, f64) {
        let d = x - self.x;
        if d == 0.0 {
            return (self.cos, self.sin);
        }
        self.x = x;
        self.age += 1;
        // False for a NaN step too: then the library computes it.
        let small = d.abs() < MAX_STEP;
        if !small || self.age >= REFRESH_TICKS {
            let (sin, cos) = math::sin_cos(x);
            (self.cos, self.sin, self.age) = (cos, sin, 0);
            return (cos, sin);
        }
        // sin d to d⁵ and cos d to d⁴: the first omitted terms, d⁷/7! and
        // d⁶/6!, are below 2e-20 and 2e-17 for |d| < 0.005.
        let d2 = d * d;
        let sd = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)));
        let cd = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0));
        let (c, s) = (self.cos, self.sin);
        (self.cos, self.sin) = (c * cd - s * sd, s * cd + c * sd);
        (self.cos, self.sin)
    }
}

/// exp x of an argument x that changes a little every tick.
#[derive(Debug, Clone, Copy)]
pub struct CarriedExp {
    x: f64,
    exp: f64,
    age: u32,
}

impl CarriedExp {
    /// Start at `x` (computed directly).
    pub fn new(x: f64) -> CarriedExp {
        CarriedExp {
            x,
            exp: math::exp(x),
            age: 0,
        }
    }

    /// exp x at the new argument `x`.
    #[inline]
    pub fn at(&mut self, x: f64) -> f64 {
        let d = x - self.x;
        if d == 0.0 {
            return self.exp;
        }
        self.x = x;
        self.age += 1;
        let small = d.abs() < MAX_STEP;
        if !small || self.age >= REFRESH_TICKS || !self.exp.is_normal() {
            self.exp = math::exp(x);
            self.age = 0;
            return self.exp;
        }
        // exp d to d⁵ (first omitted term, d⁶/6!, below 2e-17 for
        // |d| < 0.005), in the Estrin scheme.
        let d2 = d * d;
        let d4 = d2 * d2;
        let series =
            ((1.0 + d) + d2 * (0.5 + d * (1.0 / 6.0))) + d4 * ((1.0 / 24.0) + d * (1.0 / 120.0));
        self.exp *= series;
        self.exp
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A swinging joint: steps of varying size and sign, some beyond the
    /// series range, over many refresh periods.
    fn steps() -> impl Iterator<Item = f64> {
        (0..50_000)
            .map(|k| 0.019 * math::sin(k as f64 * 0.001) + if k % 9973 == 0 { 0.05 } else { 0.0 })
    }

    #[test]
    fn carried_trig_matches_direct_cos_and_sin() {
        let mut x = 0.3;
        let mut c = CarriedTrig::new(x);
        let mut worst: f64 = 0.0;
        for d in steps() {
            x += d;
            let (cos, sin) = c.at(x);
            worst = worst
                .max((cos - math::cos(x)).abs())
                .max((sin - math::sin(x)).abs());
        }
        assert!(worst < 1e-13, "{worst}");
        // An unchanged argument returns the same values.
        assert_eq!(c.at(x), c.at(x));
    }

    #[test]
    fn carried_exp_matches_direct_exp() {
        // The argument of the passive moment: (θ_e − θ)/s over a knee range.
        let mut x = -2.0;
        let mut e = CarriedExp::new(x);
        let mut worst: f64 = 0.0;
        for d in steps() {
            x += d;
            let direct = math::exp(x);
            worst = worst.max(((e.at(x) - direct) / direct).abs());
        }
        assert!(worst < 1e-13, "{worst}");
    }

    #[test]
    fn non_finite_arguments_fall_back_to_the_library() {
        let mut c = CarriedTrig::new(0.1);
        let (cos, sin) = c.at(f64::NAN);
        assert!(cos.is_nan() && sin.is_nan());
        // And recover at the next finite argument.
        let (cos, sin) = c.at(0.2);
        assert_eq!((cos, sin), (math::cos(0.2f64), math::sin(0.2f64)));
        let mut e = CarriedExp::new(0.0);
        assert!(e.at(f64::NAN).is_nan());
        assert_eq!(e.at(1.0), math::exp(1.0f64));
        // An overflowed value is not carried (infinity times anything stays so).
        let mut e = CarriedExp::new(710.0);
        assert_eq!(e.at(709.99), math::exp(709.99f64));
    }
}
