//! The transcendental functions every model, controller, random draw and
//! report computes with: those of the `libm` crate, pure Rust, in place of
//! `f64::sin` and its kin.
//!
//! The standard library's methods call the host's C library, and which code
//! runs there depends on the library's version and on the processor (glibc
//! picks FMA or SSE2 variants at load time), so two hosts can differ in the
//! last bit of a sine, and a dry-run's telemetry, a trial's patients and a
//! reproduced worst patient then differ from the recorded ones. The `libm`
//! crate is compiled into the binary, pinned by `Cargo.lock`, and uses no
//! instruction whose result depends on the processor (square roots and fused
//! multiply-adds are correctly rounded wherever they run): the same inputs
//! give the same bits on every machine. Clippy's `disallowed-methods`
//! (`clippy.toml`) refuses the standard methods everywhere in the workspace;
//! scripts' math functions and `**` come here too (see `script::api`). It
//! also costs less than the host's on the ankle's kinematics, which call it
//! about ten times a tick: that dry-run took 6 % fewer instructions with it
//! (cachegrind, 716 M against 674 M).
//!
//! `sqrt`, `abs`, `floor`, `round`, `powi` and the arithmetic operators stay
//! the standard ones: they compile to instructions or to code inside the
//! binary, correctly rounded or exact.

/// Sine, radians.
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}

/// Cosine, radians.
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}

/// Sine and cosine together, radians: `(sin x, cos x)`, as `f64::sin_cos`.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

/// Tangent, radians.
#[inline]
pub fn tan(x: f64) -> f64 {
    libm::tan(x)
}

/// Arcsine, radians in [−π/2, π/2].
#[inline]
pub fn asin(x: f64) -> f64 {
    libm::asin(x)
}

/// Arccosine, radians in [0, π].
#[inline]
pub fn acos(x: f64) -> f64 {
    libm::acos(x)
}

/// Arctangent, radians in [−π/2, π/2].
#[inline]
pub fn atan(x: f64) -> f64 {
    libm::atan(x)
}

/// The angle of the point (x, y), radians in [−π, π], as `y.atan2(x)`.
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

/// Hyperbolic sine.
#[inline]
pub fn sinh(x: f64) -> f64 {
    libm::sinh(x)
}

/// Hyperbolic cosine.
#[inline]
pub fn cosh(x: f64) -> f64 {
    libm::cosh(x)
}

/// Hyperbolic tangent.
#[inline]
pub fn tanh(x: f64) -> f64 {
    libm::tanh(x)
}

/// Inverse hyperbolic sine.
#[inline]
pub fn asinh(x: f64) -> f64 {
    libm::asinh(x)
}

/// Inverse hyperbolic cosine.
#[inline]
pub fn acosh(x: f64) -> f64 {
    libm::acosh(x)
}

/// Inverse hyperbolic tangent.
#[inline]
pub fn atanh(x: f64) -> f64 {
    libm::atanh(x)
}

/// eˣ.
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}

/// Natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

/// Logarithm to base 10.
#[inline]
pub fn log10(x: f64) -> f64 {
    libm::log10(x)
}

/// `x` to the power `y`, as `x.powf(y)`.
#[inline]
pub fn powf(x: f64, y: f64) -> f64 {
    libm::pow(x, y)
}

/// √(x² + y²) without undue overflow or underflow, as `x.hypot(y)`.
#[inline]
pub fn hypot(x: f64, y: f64) -> f64 {
    libm::hypot(x, y)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bits of a few values as the pinned `libm` gives them on every
    /// host: a change of implementation (the host's C library back in its
    /// place, or another `libm`) shows here before it shows in a golden
    /// recording. The host's own library agrees to within an ulp.
    #[test]
    #[allow(clippy::disallowed_methods)] // the host's library, as the comparison
    fn the_functions_give_the_pinned_implementations_bits() {
        // Some of them where the C library of the machine this was written
        // on rounds the other way (exp, atan2, ln, powf).
        let cases: [(&str, f64, f64, u64); 8] = [
            ("sin", sin(0.7), 0.7f64.sin(), 0x3fe49d6e694619b8),
            ("cos", cos(0.7), 0.7f64.cos(), 0x3fe87996529f9d93),
            (
                "sin_cos",
                sin_cos(-1.3).1,
                (-1.3f64).sin_cos().1,
                0x3fd11eb3682a4c5f,
            ),
            ("asin", asin(0.25), 0.25f64.asin(), 0x3fd02be9ce0b87cd),
            (
                "exp",
                exp(-1.499267578125),
                (-1.499267578125f64).exp(),
                0x3fcc94e2dc3eb480,
            ),
            (
                "atan2",
                atan2(-1.494873046875, 0.7),
                (-1.494873046875f64).atan2(0.7),
                0xbff2202d45db5652,
            ),
            (
                "ln",
                ln(0.515380859375),
                0.515380859375f64.ln(),
                0xbfe5360f5af77882,
            ),
            (
                "powf",
                powf(0.524169921875, 0.3),
                0.524169921875f64.powf(0.3),
                0x3fea5ce0bfa7697c,
            ),
        ];
        let mut wrong = Vec::new();
        for (name, got, host, bits) in cases {
            if got.to_bits() != bits {
                wrong.push(format!(
                    "{name}: {got:e} = {:#018x}, pinned {bits:#018x}",
                    got.to_bits()
                ));
            }
            assert!(
                got.to_bits().abs_diff(host.to_bits()) <= 1,
                "{name}: {got:e} against the host's {host:e}"
            );
        }
        assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    }
}
