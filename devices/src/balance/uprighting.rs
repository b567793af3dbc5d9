//! The feed-forward uprighting law of seed 003 (Vallery, Bögel, O'Brien,
//! Riener), §2.1, as pure functions.
//!
//! The walker is a linear inverted pendulum, eq. (2):
//! m_h ẍ = ω0² m_h x − F_ext, ω0 = √(g/l), with x the lateral CoM
//! displacement and F_ext the external force, positive towards −x. The
//! extrapolated centre of mass is XCoM = x + ẋ/ω0, eq. (3). Once XCoM leaves
//! the base of support, the trapezoid of eq. (4) — ramp T_r, plateau F_c for
//! T_c, ramp T_r — is applied open-loop; T_c comes from the closed form,
//! eq. (9), which exists for XCoM ≠ 0, eq. (5), and F_min ≤ |F_c| ≤ F_max,
//! eqs. (6)–(8).
//!
//! Robot mass (eq. 10). With a laterally moving robot mass m_r that adds
//! inertia but no weight, eq. (2) becomes (m_h + m_r) ẍ = m_h g x / l − F_ext,
//! i.e. ẍ = ω̃0² x − F_ext/(m_h + m_r) with ω̃0 of eq. (10). The paper says to
//! use ω̃0 in eqs. (6)–(9); carried through the derivation, the mass in those
//! equations must then be the moving mass m_h + m_r as well (with m_h alone,
//! F_min, F_max and the m_h T_r ω0³/F_c term of eq. (9) come out too small by
//! the factor m_h/(m_h + m_r), and the XCoM is not brought to zero). We use
//! [`Lipm::moving_mass`] there; with m_r = 0 it is the paper's m_h exactly.
//!
//! Derivation (checked in the tests against a numerical integration): with
//! ξ = XCoM, ξ̇ = ω ξ − F_ext/(M ω), so ξ(T) = 0 at T = 2T_r + T_c requires
//! ∫₀ᵀ e^{−ωt} F_ext dt = M ω ξ0, and for the trapezoid that integral is
//! F_c (1 − a)(1 − a b)/(T_r ω²) with a = e^{−ωT_r}, b = e^{−ωT_c}, which
//! gives eq. (9); b ∈ (0, 1] is eqs. (6)–(8).

use crate::G;
use thera_engine::math;

/// The pendulum model the controller uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lipm {
    /// Human mass m_h, kg.
    pub human_mass: f64,
    /// Laterally moving robot mass m_r, kg (eq. 10; 0 for none).
    pub robot_mass: f64,
    /// Pendulum length l, m.
    pub length: f64,
}

impl Lipm {
    /// ω0 = √(g/l) (eq. 2), or ω̃0 = √(g m_h / ((m_h + m_r) l)) (eq. 10) when m_r > 0, 1/s.
    pub fn omega(&self) -> f64 {
        (G * self.human_mass / ((self.human_mass + self.robot_mass) * self.length)).sqrt()
    }

    /// The mass that moves laterally, m_h + m_r, kg (see the module docs).
    pub fn moving_mass(&self) -> f64 {
        self.human_mass + self.robot_mass
    }

    /// XCoM = x + ẋ/ω, eq. (3), m.
    pub fn xcom(&self, x: f64, v: f64) -> f64 {
        x + v / self.omega()
    }

    /// T_r m ω³ |XCoM|, the numerator shared by eqs. (7)–(9), N.
    fn k_force(&self, xcom: f64, ramp_s: f64) -> f64 {
        let w = self.omega();
        ramp_s * self.moving_mass() * w * w * w * xcom.abs()
    }

    /// F_min of eq. (7), N.
    pub fn f_min(&self, xcom: f64, ramp_s: f64) -> f64 {
        let a = math::exp(-self.omega() * ramp_s);
        self.k_force(xcom, ramp_s) / (1.0 - a)
    }

    /// F_max of eq. (8), N.
    pub fn f_max(&self, xcom: f64, ramp_s: f64) -> f64 {
        let a = math::exp(-self.omega() * ramp_s);
        self.k_force(xcom, ramp_s) / (a * a - 2.0 * a + 1.0)
    }

    /// T_c of eq. (9) for a plateau of magnitude `f_c`, s. `None` where the
    /// logarithm has no real value (|F_c| ≤ F_min).
    pub fn t_c(&self, xcom: f64, ramp_s: f64, f_c: f64) -> Option<f64> {
        let w = self.omega();
        let a = math::exp(-w * ramp_s);
        let den = 1.0 - a - self.k_force(xcom, ramp_s) / f_c.abs();
        if den <= 0.0 {
            return None;
        }
        let t = math::ln((a - a * a) / den) / w;
        t.is_finite().then_some(t)
    }
}

/// The magnitude of the trapezoid of eq. (4) at `t` after its start, N
/// (F_c t/T_r, then F_c, then F_c (2T_r + T_c − t)/T_r, then 0).
pub fn trapezoid(t: f64, f_c: f64, ramp_s: f64, t_c: f64) -> f64 {
    if t < 0.0 {
        0.0
    } else if t < ramp_s {
        f_c * t / ramp_s
    } else if t < ramp_s + t_c {
        f_c
    } else if t < 2.0 * ramp_s + t_c {
        f_c * (2.0 * ramp_s + t_c - t) / ramp_s
    } else {
        0.0
    }
}

/// Lower bound used when the preferred force is below F_min: F_min itself
/// makes T_c infinite, so the plateau is set this fraction above it. Close to
/// F_min the plateau grows long and the open-loop profile fragile (a force
/// error is amplified by e^{ω(2T_r + T_c)} by the time it ends): 25 % above
/// F_min keeps T_c = ln(a(1 + δ)/δ)/ω near 0.4 s for a typical walker.
pub const F_MIN_MARGIN: f64 = 0.25;

/// The least margin above F_min accepted when the force envelope, not the
/// preference, sets F_c (T_c stays finite).
pub const F_MIN_SLIVER: f64 = 0.01;

/// A planned intervention.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    /// XCoM at the trigger, m (its sign gives the side).
    pub xcom0: f64,
    /// Plateau magnitude |F_c|, N.
    pub f_c: f64,
    /// Plateau duration T_c, s.
    pub t_c: f64,
    /// Ramp time T_r, s.
    pub ramp_s: f64,
    /// F_min and F_max of eqs. (7)–(8) at the trigger, N.
    pub bounds: (f64, f64),
    /// The preferred force was changed to satisfy eq. (6).
    pub adjusted: bool,
}

impl Plan {
    /// Total duration 2T_r + T_c, s.
    pub fn duration(&self) -> f64 {
        2.0 * self.ramp_s + self.t_c
    }

    /// The force to apply to the pelvis `t` after the trigger, N, in the
    /// device convention (positive towards +x): F_ext of eq. (4) pushes
    /// towards −x for a fall towards +x, so the applied force is −sign(ξ0)·F_ext.
    pub fn applied_force(&self, t: f64) -> f64 {
        -self.xcom0.signum() * trapezoid(t, self.f_c, self.ramp_s, self.t_c)
    }
}

/// Why no intervention was planned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Refusal {
    /// XCoM = 0: eq. (5) fails, the pendulum returns upright by itself.
    NoFall,
    /// F_min exceeds the force the envelope allows.
    ForceLimit {
        /// F_min of eq. (7) (with its margin), N.
        needed: f64,
        /// The force limit in force, N.
        limit: f64,
    },
}

/// Plan an intervention from XCoM `xcom0`: the preferred plateau force is
/// adjusted into [F_min, F_max] when it violates eq. (6) and capped at the
/// envelope's `force_limit`; T_c from eq. (9).
pub fn plan(
    model: &Lipm,
    xcom0: f64,
    preferred: f64,
    ramp_s: f64,
    force_limit: f64,
) -> Result<Plan, Refusal> {
    if xcom0 == 0.0 || !xcom0.is_finite() {
        return Err(Refusal::NoFall);
    }
    let lo = model.f_min(xcom0, ramp_s);
    let hi = model.f_max(xcom0, ramp_s);
    let floor = lo * (1.0 + F_MIN_MARGIN);
    let mut f_c = preferred.abs();
    let mut adjusted = false;
    if f_c > hi {
        f_c = hi;
        adjusted = true;
    } else if f_c < floor {
        f_c = floor.min(hi);
        adjusted = true;
    }
    if f_c > force_limit {
        // The limit still solves eq. (9) if it lies above F_min (with a
        // sliver of margin for a finite T_c); below that there is no solution.
        let least = lo * (1.0 + F_MIN_SLIVER);
        if least > force_limit {
            return Err(Refusal::ForceLimit {
                needed: least,
                limit: force_limit,
            });
        }
        f_c = force_limit;
        adjusted = true;
    }
    // f_c > F_min here, so eq. (9) has a value; F_c = F_max gives T_c = 0
    // up to rounding.
    let t_c = model
        .t_c(xcom0, ramp_s, f_c)
        .ok_or(Refusal::NoFall)?
        .max(0.0);
    Ok(Plan {
        xcom0,
        f_c,
        t_c,
        ramp_s,
        bounds: (lo, hi),
        adjusted,
    })
}

/// How an intervention ended (§2.2), judged at t = 2T_r + T_c.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// XCoM inside the base of support.
    Success,
    /// XCoM outside again on the side it left before.
    TooWeak,
    /// XCoM outside on the opposite side.
    TooStrong,
}

/// Classify the XCoM `xcom_end` at the end of an intervention that started
/// with `xcom0`, for a base of support of width `bos` centred on 0.
pub fn classify(xcom0: f64, xcom_end: f64, bos: f64) -> Outcome {
    if xcom_end.abs() <= bos / 2.0 {
        Outcome::Success
    } else if xcom_end.signum() == xcom0.signum() {
        Outcome::TooWeak
    } else {
        Outcome::TooStrong
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Integrate (m_h + m_r) ẍ = m_h g x / l − F_ext with classical RK4 and a
    /// fine step, independently of the closed form; returns (x, ẋ) at `t_end`.
    fn integrate(model: &Lipm, x0: f64, v0: f64, plan: &Plan, t_end: f64) -> (f64, f64) {
        let m = model.moving_mass();
        let k = model.human_mass * G / model.length;
        let f = |t: f64, x: f64| -> f64 {
            // F_ext of eq. (4), pushing towards −sign(ξ0).
            let fe = xcom_sign(plan) * trapezoid(t, plan.f_c, plan.ramp_s, plan.t_c);
            (k * x - fe) / m
        };
        let n = 50_000;
        let h = t_end / n as f64;
        let (mut x, mut v) = (x0, v0);
        for i in 0..n {
            let t = i as f64 * h;
            let (k1x, k1v) = (v, f(t, x));
            let (k2x, k2v) = (v + 0.5 * h * k1v, f(t + 0.5 * h, x + 0.5 * h * k1x));
            let (k3x, k3v) = (v + 0.5 * h * k2v, f(t + 0.5 * h, x + 0.5 * h * k2x));
            let (k4x, k4v) = (v + h * k3v, f(t + h, x + h * k3x));
            x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
            v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        }
        (x, v)
    }

    fn xcom_sign(p: &Plan) -> f64 {
        p.xcom0.signum()
    }

    #[test]
    fn closed_form_t_c_brings_xcom_to_zero_over_a_grid() {
        let mut worst: f64 = 0.0;
        let mut cases = 0;
        for robot_mass in [0.0, 8.0] {
            let model = Lipm {
                human_mass: 75.0,
                robot_mass,
                length: 0.95,
            };
            let w = model.omega();
            for x0 in [-0.05, -0.02, 0.0, 0.03, 0.06] {
                for v0 in [-0.3, -0.1, 0.1, 0.25] {
                    let xi = x0 + v0 / w;
                    if xi.abs() < 0.04 {
                        continue;
                    }
                    for ramp in [0.05, 0.15, 0.3] {
                        let lo = model.f_min(xi, ramp);
                        let hi = model.f_max(xi, ramp);
                        // Preferred forces inside [F_min, F_max] only: the
                        // plan must keep them unchanged.
                        for frac in [0.0, 0.1, 0.5, 0.9, 0.999] {
                            let floor = lo * (1.0 + F_MIN_MARGIN) * 1.001;
                            let fc = floor + frac * (hi - floor);
                            let p = plan(&model, xi, fc, ramp, 1e6).expect("plan");
                            assert!(!p.adjusted);
                            assert!((p.f_c - fc).abs() < 1e-9);
                            let (x, v) = integrate(&model, x0, v0, &p, p.duration());
                            let r = model.xcom(x, v).abs();
                            worst = worst.max(r);
                            cases += 1;
                        }
                    }
                }
            }
        }
        assert!(cases > 100, "{cases}");
        assert!(
            worst < 1e-4,
            "residual XCoM {worst} m (must be well below 1 mm)"
        );
    }

    #[test]
    fn paper_substitution_with_human_mass_only_misses_with_robot_mass() {
        // Documents the module-level note: eq. (9) with ω̃0 but m_h alone
        // leaves XCoM clearly off zero when m_r > 0.
        let model = Lipm {
            human_mass: 75.0,
            robot_mass: 15.0,
            length: 0.95,
        };
        let paper = Lipm {
            human_mass: 75.0 * 75.0 / 90.0,
            robot_mass: 15.0 * 75.0 / 90.0,
            length: 0.95,
        };
        // `paper` has the same ω̃0 and a moving mass of m_h: its T_c is the
        // paper's literal formula.
        assert!((paper.omega() - model.omega()).abs() < 1e-12);
        assert!((paper.moving_mass() - 75.0).abs() < 1e-9);
        let xi = 0.07;
        let p = plan(&paper, xi, 100.0, 0.15, 1e6).expect("plan");
        let (x, v) = integrate(&model, xi, 0.0, &p, p.duration());
        assert!(model.xcom(x, v).abs() > 1e-3);
    }

    #[test]
    fn force_outside_the_bounds_is_adjusted_or_refused() {
        let model = Lipm {
            human_mass: 75.0,
            robot_mass: 0.0,
            length: 0.95,
        };
        let xi = 0.08;
        let ramp = 0.15;
        let (lo, hi) = (model.f_min(xi, ramp), model.f_max(xi, ramp));
        assert!(lo < hi);
        // Above F_max: F_max, T_c = 0 (a triangle).
        let p = plan(&model, xi, hi * 2.0, ramp, 1e6).expect("plan");
        assert!(p.adjusted);
        assert!((p.f_c - hi).abs() < 1e-9);
        assert!(p.t_c.abs() < 1e-9, "{}", p.t_c);
        // Below F_min: just above it, with a finite T_c.
        let p = plan(&model, xi, lo * 0.5, ramp, 1e6).expect("plan");
        assert!(p.adjusted);
        assert!((p.f_c - lo * (1.0 + F_MIN_MARGIN)).abs() < 1e-9);
        assert!(p.t_c.is_finite() && p.t_c > 0.0);
        // At or below F_min eq. (9) has no value.
        assert!(model.t_c(xi, ramp, lo * 0.999).is_none());
        // The envelope's force limit below F_min: refused.
        assert!(matches!(
            plan(&model, xi, 100.0, ramp, lo),
            Err(Refusal::ForceLimit { .. })
        ));
        // The limit between F_min and the preferred floor: F_c = the limit.
        let p = plan(&model, xi, 10.0, ramp, lo * 1.1).expect("plan");
        assert!((p.f_c - lo * 1.1).abs() < 1e-9 && p.t_c.is_finite());
        // The limit inside [F_min, F_max]: capped there, still a solution.
        let cap = lo * 1.5;
        let p = plan(&model, xi, hi, ramp, cap).expect("plan");
        assert!((p.f_c - cap).abs() < 1e-9);
        // Eq. (5): no solution for XCoM = 0.
        assert_eq!(plan(&model, 0.0, 100.0, ramp, 1e6), Err(Refusal::NoFall));
    }

    #[test]
    fn preferred_100_n_is_inside_the_bounds_for_a_typical_walker() {
        // One foot of BoS (0.12 m): triggered at XCoM = 0.06 m, 75 kg, l = 0.95 m.
        let model = Lipm {
            human_mass: 75.0,
            robot_mass: 0.0,
            length: 0.95,
        };
        let (lo, hi) = (model.f_min(0.06, 0.15), model.f_max(0.06, 0.15));
        assert!(lo < 100.0 && 100.0 < hi, "{lo} .. {hi}");
    }

    #[test]
    fn outcome_classification() {
        let bos = 0.12;
        assert_eq!(classify(0.07, 0.02, bos), Outcome::Success);
        assert_eq!(classify(0.07, -0.06, bos), Outcome::Success);
        assert_eq!(classify(0.07, 0.065, bos), Outcome::TooWeak);
        assert_eq!(classify(-0.07, -0.1, bos), Outcome::TooWeak);
        assert_eq!(classify(0.07, -0.061, bos), Outcome::TooStrong);
        assert_eq!(classify(-0.07, 0.2, bos), Outcome::TooStrong);
    }

    #[test]
    fn trapezoid_of_eq_4() {
        let (fc, tr, tc) = (100.0, 0.2, 0.3);
        assert_eq!(trapezoid(-0.1, fc, tr, tc), 0.0);
        assert!((trapezoid(0.1, fc, tr, tc) - 50.0).abs() < 1e-12);
        assert_eq!(trapezoid(0.35, fc, tr, tc), 100.0);
        assert!((trapezoid(0.6, fc, tr, tc) - 50.0).abs() < 1e-9);
        assert_eq!(trapezoid(0.7, fc, tr, tc), 0.0);
    }
}
