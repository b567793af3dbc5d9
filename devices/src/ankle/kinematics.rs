//! Kinematics of seed 004 (Syrseloudis & Emiris): the 2R foot model and the
//! tripod with an extra yaw axis.
//!
//! **The foot (eq. 1).** Shank → talus → foot as a serial chain with two
//! revolute joints, the upper ankle joint (UAJ: dorsiflexion +/plantarflexion
//! −) and the subtalar joint (STJ: eversion +/inversion −), written with
//! Denavit–Hartenberg transforms T = Rz(θ) Tz(d) Tx(a) Rx(α), P_o = T_1^4 P,
//! with θ2 = θ2° + θ_dp and θ3 = θ3° + θ_ie. The paper does not print its D-H
//! values; we derive them from the axis orientations of the literature it
//! builds on, for a right foot in a shank frame (x anterior, y medial, z up,
//! origin at the UAJ centre between the malleoli):
//! - UAJ through the origin, lateral end lower by 8° (frontal plane) and
//!   posterior by 6° (transverse plane) — Isman & Inman 1969 (≈ 8° ± 4° from
//!   the transverse plane), Dul & Johnson 1985;
//! - STJ 42° up from the horizontal, deviated 23° medially from the foot's
//!   long axis (Isman & Inman: 41° ± 9°, 23° ± 11°), through a point 10 mm
//!   posterior and 25 mm inferior to the UAJ centre (our estimate of Dul &
//!   Johnson's geometry);
//! - the sole point P_f 70 mm below the UAJ centre (Winter 2009: ankle height
//!   ≈ 0.039 × body height).
//!
//! These are patient-profile values (the paper stresses they vary).
//!
//! **The tripod (eqs. 2–5).** Lee & Shah's 3-DOF parallel mechanism — base
//! joints B_i at radius R_b, platform joints A_i at radius r, each leg kept
//! in its radial vertical plane — gives pitch/roll about a horizontal axis
//! k = (cos α, sin α, 0) by φ (eq. 2) and a height z; its centre moves
//! parasitically by x_c, y_c of eqs. (4)–(5). Leg lengths from eq. (3): the
//! paper writes l_i² = ‖R A_i − B_i + O_p‖, which can only be the squared
//! norm — we use l_i² = ‖R A_i − B_i + O_p‖². A yaw axis on the moving
//! platform adds the foot's rotation about its normal.
//!
//! **Solving them every tick.** The controller and the simulated foot each
//! turn leg lengths into a platform pose (Newton, closed-form Jacobian, from
//! the last tick's pose) and a platform orientation into ankle angles (the
//! least-angle fit, reduced to a one-dimensional Newton search); the foot
//! model is evaluated as rotations about its two axis lines, equal to the
//! D-H product. Each is tested against a slower reference run to rounding.

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use thera_engine::math;

/// A Denavit–Hartenberg link: T = Rz(θ) Tz(d) Tx(a) Rx(α).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhLink {
    /// Link length a, m.
    pub a: f64,
    /// Link twist α, rad.
    pub alpha: f64,
    /// Link offset d, m.
    pub d: f64,
    /// Joint angle offset θ°, rad (added to the joint variable).
    pub theta0: f64,
}

impl DhLink {
    /// The homogeneous transform for joint variable `q` (θ = θ° + q).
    pub fn transform(&self, q: f64) -> Matrix4<f64> {
        let (st, ct) = math::sin_cos(self.theta0 + q);
        let (sa, ca) = math::sin_cos(self.alpha);
        Matrix4::new(
            ct,
            -st * ca,
            st * sa,
            self.a * ct, //
            st,
            ct * ca,
            -ct * sa,
            self.a * st, //
            0.0,
            sa,
            ca,
            self.d, //
            0.0,
            0.0,
            0.0,
            1.0,
        )
    }
}

/// A frame: origin and axes (columns x, y, z).
#[derive(Debug, Clone, Copy)]
struct Frame {
    o: Vector3<f64>,
    x: Vector3<f64>,
    z: Vector3<f64>,
}

/// The D-H link from frame `f` (its z is joint i's axis) to the next axis,
/// the line through `p` along `w`; returns the link and the next frame.
fn dh_to_line(f: &Frame, p: Vector3<f64>, w: Vector3<f64>) -> (DhLink, Frame) {
    let w = w.normalize();
    let z = f.z;
    // Closest points of the two lines.
    let r = p - f.o;
    let b = z.dot(&w);
    let denom = 1.0 - b * b;
    let (s, t) = if denom.abs() < 1e-12 {
        (r.dot(&z), 0.0)
    } else {
        let dz = r.dot(&z);
        let dw = r.dot(&w);
        ((dz - b * dw) / denom, (b * dz - dw) / denom)
    };
    let c1 = f.o + z * s;
    let c2 = p + w * t;
    let n = c2 - c1;
    let a = n.norm();
    let x = if a > 1e-12 {
        n / a
    } else {
        let c = z.cross(&w);
        if c.norm() > 1e-12 {
            c.normalize()
        } else {
            f.x
        }
    };
    let theta0 = math::atan2(f.z.dot(&f.x.cross(&x)), f.x.dot(&x));
    let alpha = math::atan2(x.dot(&z.cross(&w)), z.dot(&w));
    (
        DhLink {
            a,
            alpha,
            d: s,
            theta0,
        },
        Frame { o: c2, x, z: w },
    )
}

/// Axis geometry of one foot (shank frame: x anterior, y medial, z up, m, rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootAxes {
    /// UAJ inclination from the transverse plane (lateral end lower), rad.
    pub uaj_incline: f64,
    /// UAJ rotation in the transverse plane (lateral end posterior), rad.
    pub uaj_rotation: f64,
    /// STJ inclination from the horizontal (anterior end higher), rad.
    pub stj_incline: f64,
    /// STJ medial deviation from the foot's long axis, rad.
    pub stj_deviation: f64,
    /// A point of the STJ axis, m.
    pub stj_point: [f64; 3],
    /// Height of the UAJ centre above the sole point P_f, m.
    pub ankle_height: f64,
}

impl Default for FootAxes {
    fn default() -> Self {
        FootAxes {
            uaj_incline: 8f64.to_radians(),
            uaj_rotation: 6f64.to_radians(),
            stj_incline: 42f64.to_radians(),
            stj_deviation: 23f64.to_radians(),
            stj_point: [-0.010, 0.0, -0.025],
            ankle_height: 0.070,
        }
    }
}

impl FootAxes {
    /// UAJ direction, pointing laterally (positive rotation = dorsiflexion).
    pub fn uaj(&self) -> Vector3<f64> {
        Vector3::new(
            -math::tan(self.uaj_rotation),
            -1.0,
            -math::tan(self.uaj_incline),
        )
        .normalize()
    }

    /// STJ direction, pointing posterior-inferior-lateral (positive rotation = eversion).
    pub fn stj(&self) -> Vector3<f64> {
        let (si, ci) = math::sin_cos(self.stj_incline);
        let (sd, cd) = math::sin_cos(self.stj_deviation);
        -Vector3::new(ci * cd, ci * sd, si)
    }
}

/// The Newton step after which the ankle's solvers stop, rad or m: Newton's
/// error after a step is of the order of the step squared, so a step this
/// small leaves an error near 1e-14 and another evaluation would only confirm
/// it (the tests hold the solves to 1e-12 against references run to rounding).
pub const NEWTON_LAST_STEP: f64 = 1e-7;

/// One joint axis as a line: a point on it and the three terms of Rodrigues'
/// formula for its direction w, R(q) = P₀ + cos q·P₁ + sin q·P₂ with
/// P₀ = w wᵀ, P₁ = I − w wᵀ, P₂ = [w]×.
#[derive(Debug, Clone, Copy)]
struct AxisLine {
    point: Vector3<f64>,
    /// The unit direction w.
    dir: Vector3<f64>,
    terms: [Matrix3<f64>; 3],
}

impl AxisLine {
    /// The axis through `point` along `dir`.
    fn new(point: Vector3<f64>, dir: Vector3<f64>) -> AxisLine {
        let w = dir.normalize();
        let p0 = w * w.transpose();
        AxisLine {
            point,
            dir: w,
            terms: [p0, Matrix3::identity() - p0, w.cross_matrix()],
        }
    }

    /// The rotation about the axis by the angle whose sine and cosine are given.
    fn rotation(&self, (s, c): (f64, f64)) -> Matrix3<f64> {
        let [p0, p1, p2] = &self.terms;
        p0 + p1 * c + p2 * s
    }
}

/// The 2R foot model as a D-H chain (eq. 1).
///
/// The chain is built once, in [`Foot::new`], and read off as its two joint
/// axes as lines in the shank frame; every pose the controller and the
/// simulated foot ask for is then a rotation about the UAJ line after one
/// about the STJ line — the same map as the D-H product (a test holds the two
/// equal to 1e-12), with two sines and cosines in place of five and no 4 × 4
/// products. The ankle's dry-run speed depends on it: the platform is solved
/// twice a tick, by the controller and by the simulated foot.
#[derive(Debug, Clone)]
pub struct Foot {
    /// The axes it was built from.
    pub axes: FootAxes,
    /// Shank frame (z vertical through the UAJ centre) to the UAJ frame.
    pub l1: DhLink,
    /// UAJ frame to the STJ frame (joint variable θ_dp).
    pub l2: DhLink,
    /// The sole point P_f in the STJ frame (after the joint variable θ_ie).
    pub p_f: Vector4<f64>,
    /// Fixed transform from the base frame to frame 1.
    base: Matrix4<f64>,
    /// The sole orientation in the neutral posture.
    r0: Matrix3<f64>,
    /// The UAJ (frame 2's z) and the STJ (frame 3's z at θ_dp = 0) as lines.
    uaj: AxisLine,
    stj: AxisLine,
    /// P_f in the shank frame in the neutral posture.
    sole0: Vector3<f64>,
    /// For [`Foot::fit_matrix`]: u · w and p = u × w, u and w the unit
    /// directions of the UAJ and the STJ.
    u_dot_w: f64,
    u_cross_w: Vector3<f64>,
}

impl Foot {
    /// The chain for `axes`.
    pub fn new(axes: FootAxes) -> Foot {
        // Frame 1: the shank axis (vertical) through the UAJ centre, x anterior.
        let f1 = Frame {
            o: Vector3::zeros(),
            x: Vector3::x(),
            z: Vector3::z(),
        };
        let (l1, f2) = dh_to_line(&f1, Vector3::zeros(), axes.uaj());
        let (l2, _) = dh_to_line(&f2, Vector3::from(axes.stj_point), axes.stj());
        let base = Matrix4::identity();
        let t2 = base * l1.transform(0.0);
        let t3 = t2 * l2.transform(0.0);
        let line = |t: &Matrix4<f64>| {
            AxisLine::new(
                t.fixed_view::<3, 1>(0, 3).into_owned(),
                t.fixed_view::<3, 1>(0, 2).into_owned(),
            )
        };
        let (uaj, stj) = (line(&t2), line(&t3));
        let sole0 = Vector3::new(0.0, 0.0, -axes.ankle_height);
        let t3_inv = t3.try_inverse().unwrap_or_else(Matrix4::identity);
        Foot {
            axes,
            l1,
            l2,
            // P_f in frame 3 coordinates at θ_dp = θ_ie = 0.
            p_f: t3_inv * sole0.push(1.0),
            base,
            r0: t3.fixed_view::<3, 3>(0, 0).into_owned(),
            uaj,
            stj,
            sole0,
            u_dot_w: uaj.dir.dot(&stj.dir),
            u_cross_w: uaj.dir.cross(&stj.dir),
        }
    }

    /// T_1^3 at dorsiflexion `dp` (rad), before the STJ rotation.
    fn frame3(&self, dp: f64) -> Matrix4<f64> {
        self.base * self.l1.transform(0.0) * self.l2.transform(dp)
    }

    /// T_1^4 of eq. (1): the STJ rotation by `ie` about frame 3's z.
    pub fn transform(&self, dp: f64, ie: f64) -> Matrix4<f64> {
        let (s, c) = math::sin_cos(ie);
        let rz = Matrix4::new(
            c, -s, 0.0, 0.0, //
            s, c, 0.0, 0.0, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        );
        self.frame3(dp) * rz
    }

    /// The sole point P_f, m, and the sole's rotation from its neutral
    /// orientation at (`dp`, `ie`), rad: eq. (1) as rotations about the two
    /// axis lines (see the type's doc).
    pub fn pose(&self, dp: f64, ie: f64) -> (Vector3<f64>, Matrix3<f64>) {
        let ru = self.uaj.rotation(math::sin_cos(dp));
        let rs = self.stj.rotation(math::sin_cos(ie));
        let (a, b) = (self.uaj.point, self.stj.point);
        let p = a + ru * (b - a + rs * (self.sole0 - b));
        (p, ru * rs)
    }

    /// The sole point P_f, m, in the shank frame (eq. 1).
    pub fn sole_point(&self, dp: f64, ie: f64) -> Vector3<f64> {
        self.pose(dp, ie).0
    }

    /// The sole point P_f in the neutral posture, m.
    pub fn neutral_sole_point(&self) -> Vector3<f64> {
        self.sole0
    }

    /// The sole's rotation from its neutral orientation.
    pub fn sole_rotation(&self, dp: f64, ie: f64) -> Matrix3<f64> {
        self.pose(dp, ie).1
    }

    /// The sole's rotation from its neutral orientation as the D-H product of
    /// eq. (1) itself (the reference [`Foot::pose`] is tested against).
    pub fn sole_rotation_dh(&self, dp: f64, ie: f64) -> Matrix3<f64> {
        self.transform(dp, ie).fixed_view::<3, 3>(0, 0) * self.r0.transpose()
    }

    /// Roll (about x), pitch (about y), yaw (about z) of the sole, rad
    /// (R = Rz(yaw) Ry(pitch) Rx(roll)).
    pub fn sole_rpy(&self, dp: f64, ie: f64) -> (f64, f64, f64) {
        rpy(&self.sole_rotation(dp, ie))
    }

    /// K of [`Foot::angles_for`]: K_ij = ⟨U_i S_j, r⟩ (the Frobenius
    /// product), U_i the Rodrigues terms of the UAJ (U₀ = u uᵀ, U₁ = I − U₀,
    /// U₂ = [u]×) and S_j those of the STJ (of w), so that the sole rotation
    /// is Σ x_i y_j U_i S_j. Read off the terms' structure rather than nine
    /// products of 3 × 3 matrices: with ⟨[x]×, r⟩ = x · ω,
    /// ω = (r₂₁ − r₁₂, r₀₂ − r₂₀, r₁₀ − r₀₁), p = u × w and
    /// [u]×[w]× = w uᵀ − (u · w) I,
    /// K₀₀ = (u · w) uᵀ r w, K₀₁ = uᵀ r u − K₀₀, K₀₂ = uᵀ r p,
    /// K₁₀ = wᵀ r w − K₀₀, K₁₁ = tr r − uᵀ r u − wᵀ r w + K₀₀, K₁₂ = w · ω − K₀₂,
    /// K₂₀ = pᵀ r w, K₂₁ = u · ω − K₂₀, K₂₂ = wᵀ r u − (u · w) tr r
    /// (tested against the nine products to 1e-15).
    fn fit_matrix(&self, r: &Matrix3<f64>) -> Matrix3<f64> {
        let (u, w, p) = (&self.uaj.dir, &self.stj.dir, &self.u_cross_w);
        let rt_u = r.tr_mul(u);
        let (r_w, r_u) = (r * w, r * u);
        let omega = Vector3::new(
            r[(2, 1)] - r[(1, 2)],
            r[(0, 2)] - r[(2, 0)],
            r[(1, 0)] - r[(0, 1)],
        );
        let trace = r.trace();
        let (uru, wrw) = (rt_u.dot(u), w.dot(&r_w));
        let k00 = self.u_dot_w * rt_u.dot(w);
        let k02 = rt_u.dot(p);
        let k20 = p.dot(&r_w);
        Matrix3::new(
            k00,
            uru - k00,
            k02, //
            wrw - k00,
            trace - uru - wrw + k00,
            w.dot(&omega) - k02, //
            k20,
            u.dot(&omega) - k20,
            w.dot(&r_u) - self.u_dot_w * trace,
        )
    }

    /// The ankle angles (dp, ie) whose sole orientation is closest to `r` —
    /// the least rotation angle θ between the two — searched from `guess`, rad.
    ///
    /// With x = (1, cos dp, sin dp) and y = (1, cos ie, sin ie), tr(R(dp, ie)ᵀ r)
    /// = xᵀ K y with K_ij = ⟨U_i S_j, r⟩ (`Foot::fit_matrix`), and the trace is 1 + 2 cos θ:
    /// the closest orientation maximises it. For a given ie the best dp is
    /// closed-form (v = K y: dp = atan2(v₂, v₁), trace v₀ + |(v₁, v₂)|), which
    /// leaves a one-dimensional Newton search in ie with exact derivatives,
    /// steps at most 0.2 rad, ended by a step below [`NEWTON_LAST_STEP`]
    /// (see [`Tripod::forward_gibbs`]). A fit may keep a residual θ (an
    /// orientation the foot cannot take exactly, as a measured platform with
    /// sensor noise): the maximum is found all the same.
    pub fn angles_for(&self, r: &Matrix3<f64>, guess: (f64, f64)) -> (f64, f64) {
        let k = self.fit_matrix(r);
        let mut ie = guess.1;
        // The last ie evaluated and its v: dp is read off them once, at the end.
        let mut last = None;
        for _ in 0..30 {
            let (s, c) = math::sin_cos(ie);
            let v = k * Vector3::new(1.0, c, s);
            let d1 = k * Vector3::new(0.0, -s, c);
            // K (0, −c, −s) = K e₀ − v.
            let d2 = k.column(0) - v;
            let h = (v.y * v.y + v.z * v.z).sqrt();
            if h.is_nan() || h <= 1e-9 {
                // No best dp for this ie (or non-finite input): keep what we have.
                break;
            }
            last = Some((v, ie));
            // g(ie) = v₀ + h and its first two derivatives.
            let q = v.y * d1.y + v.z * d1.z;
            let g1 = d1.x + q / h;
            let g2 = d2.x + (d1.y * d1.y + d1.z * d1.z + v.y * d2.y + v.z * d2.z) / h
                - q * q / (h * h * h);
            // Newton where g is concave, else uphill by the largest step.
            let step = if g2 < 0.0 {
                -g1 / g2
            } else {
                0.2 * g1.signum()
            };
            let step = step.clamp(-0.2, 0.2);
            if !step.is_finite() {
                break;
            }
            ie += step;
            if step.abs() < NEWTON_LAST_STEP {
                // dp at the new ie, to first order in the step (its error is
                // of the order of the step squared, as ie's): dp = atan2(v₂, v₁)
                // changes by (v₁ v₂′ − v₂ v₁′)/h² per radian of ie.
                let slope = (v.y * d1.z - v.z * d1.y) / (h * h);
                return (math::atan2(v.z, v.y) + slope * step, ie);
            }
        }
        last.map_or(guess, |(v, ie)| (math::atan2(v.z, v.y), ie))
    }
}

/// Roll, pitch, yaw of `r` (R = Rz(yaw) Ry(pitch) Rx(roll)), rad.
pub fn rpy(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let pitch = math::asin((-r[(2, 0)]).clamp(-1.0, 1.0));
    let roll = math::atan2(r[(2, 1)], r[(2, 2)]);
    let yaw = math::atan2(r[(1, 0)], r[(0, 0)]);
    (roll, pitch, yaw)
}

/// Ranges over a grid of the ROM: (min, max) of x, y, z (m) and of roll,
/// pitch, yaw (rad) of the sole.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// P_f x, y, z ranges, m.
    pub translation: [(f64, f64); 3],
    /// Roll, pitch, yaw ranges, rad.
    pub orientation: [(f64, f64); 3],
}

/// The workspace of `foot` over dp ∈ `dp`, ie ∈ `ie` (rad), on an n × n grid.
pub fn workspace(foot: &Foot, dp: (f64, f64), ie: (f64, f64), n: usize) -> Workspace {
    let mut t = [(f64::INFINITY, f64::NEG_INFINITY); 3];
    let mut o = [(f64::INFINITY, f64::NEG_INFINITY); 3];
    for i in 0..n {
        for j in 0..n {
            let a = dp.0 + (dp.1 - dp.0) * i as f64 / (n - 1) as f64;
            let b = ie.0 + (ie.1 - ie.0) * j as f64 / (n - 1) as f64;
            let p = foot.sole_point(a, b) - foot.sole_point(0.0, 0.0);
            let (r, pi, y) = foot.sole_rpy(a, b);
            for (k, v) in [p.x, p.y, p.z].into_iter().enumerate() {
                t[k] = (t[k].0.min(v), t[k].1.max(v));
            }
            for (k, v) in [r, pi, y].into_iter().enumerate() {
                o[k] = (o[k].0.min(v), o[k].1.max(v));
            }
        }
    }
    Workspace {
        translation: t,
        orientation: o,
    }
}

/// The tripod of Lee & Shah with a yaw axis on its moving platform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tripod {
    /// Base joint radius R_b, m.
    pub base_r: f64,
    /// Platform joint radius r, m.
    pub plat_r: f64,
    /// Platform height in the neutral posture, m.
    pub z0: f64,
    /// Leg stroke (shortest, longest), m.
    pub stroke: (f64, f64),
}

impl Default for Tripod {
    fn default() -> Self {
        Tripod {
            base_r: 0.16,
            plat_r: 0.11,
            z0: 0.30,
            stroke: (0.22, 0.42),
        }
    }
}

/// (cos, sin) of the joint angles of the legs around the vertical axis: leg
/// 1 on the x axis, the others at 120° and 240° — the placement for which
/// eqs. (4)–(5) hold (checked in the tests) — written out so that the solvers
/// do not take them again each evaluation.
const LEG_DIRECTIONS: [(f64, f64); 3] = [
    (1.0, 0.0),
    (-0.5, 0.866_025_403_784_438_6),
    (-0.5, -0.866_025_403_784_438_6),
];

/// A tripod pose: tilt axis angle α, tilt φ, height z, platform yaw γ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TripodPose {
    /// α: direction of the horizontal tilt axis k = (cos α, sin α, 0), rad.
    pub alpha: f64,
    /// φ: tilt about k, rad.
    pub phi: f64,
    /// z: platform centre height, m.
    pub z: f64,
    /// γ: rotation of the top platform about the tripod platform's normal, rad.
    pub yaw: f64,
}

/// The leg vectors of eq. (3) at a pose and their lengths (see
/// `Tripod::evaluate`).
struct LegEval {
    vectors: [Vector3<f64>; 3],
    lengths: Vector3<f64>,
}

/// A solved tripod pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Forward {
    /// The pose [g_x, g_y, z]: the tilt's Gibbs vector (see
    /// [`Tilt::from_gibbs`]) and the height, m.
    pub pose: [f64; 3],
    /// d(legs)/d(g_x, g_y, z) of the solve's last Newton step: within
    /// 1e-9 m of the pose, for its singularity margin.
    pub jacobian: Matrix3<f64>,
}

impl Forward {
    /// The determinant of d(legs)/d(u, v, z), (u, v) = φ (cos α, sin α), in
    /// which the singularity margin is measured (see
    /// [`Tripod::singularity_det`]).
    pub fn det_exponential(&self) -> f64 {
        self.jacobian.determinant() * gibbs_per_exponential(self.pose[0], self.pose[1])
    }
}

/// det ∂g/∂(u, v): g = (t/φ)(u, v) with t = |g| = tan(φ/2) is a radial map,
/// whose determinant is (t/φ) dt/dφ = (t/φ)(1 + t²)/2 (½·½ at φ = 0).
fn gibbs_per_exponential(gx: f64, gy: f64) -> f64 {
    let s = gx * gx + gy * gy;
    let t = s.sqrt();
    let ratio = if t > 1e-8 {
        t / (2.0 * math::atan(t))
    } else {
        0.5
    };
    ratio * (1.0 + s) / 2.0
}

/// A tilt of the tripod's platform by φ about the horizontal axis
/// k = (cos α, sin α, 0), held as k and φ's sine and cosine — all that
/// eqs. (2)–(5) use — so that the solvers need one sine and cosine (of φ)
/// an evaluation and none of α.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tilt {
    /// k_x = cos α.
    pub kx: f64,
    /// k_y = sin α.
    pub ky: f64,
    /// sin φ.
    pub sin: f64,
    /// cos φ.
    pub cos: f64,
}

impl Tilt {
    /// The tilt by `phi` about the axis at angle `alpha`, rad.
    pub fn from_angles(alpha: f64, phi: f64) -> Tilt {
        let (ky, kx) = math::sin_cos(alpha);
        let (sin, cos) = math::sin_cos(phi);
        Tilt { kx, ky, sin, cos }
    }

    /// The tilt with Gibbs vector g = tan(φ/2) k = (g_x, g_y, 0), the
    /// forward solver's coordinates: cos φ = (1 − |g|²)/(1 + |g|²) and
    /// sin φ = 2|g|/(1 + |g|²), so that eq. (2) needs no trigonometry; smooth
    /// through φ = 0 (where the axis is taken as x).
    pub fn from_gibbs(gx: f64, gy: f64) -> Tilt {
        let s = gx * gx + gy * gy;
        let t = s.sqrt();
        let (kx, ky) = if t > 1e-12 {
            (gx / t, gy / t)
        } else {
            (1.0, 0.0)
        };
        let d = 1.0 / (1.0 + s);
        Tilt {
            kx,
            ky,
            sin: 2.0 * t * d,
            cos: (1.0 - s) * d,
        }
    }

    /// The Gibbs vector (g_x, g_y) = tan(φ/2) k of this tilt.
    pub fn gibbs(&self) -> [f64; 2] {
        let t = self.sin / (1.0 + self.cos);
        [t * self.kx, t * self.ky]
    }

    /// The least tilt that turns the platform's normal z onto the unit
    /// vector `n`. Eq. (2)'s third column is R z = (k_y sin φ, −k_x sin φ,
    /// cos φ), so k and φ are read off `n` without trigonometry.
    pub fn onto(n: &Vector3<f64>) -> Tilt {
        let sin = (n.x * n.x + n.y * n.y).sqrt();
        let (kx, ky) = if sin > 1e-9 {
            (-n.y / sin, n.x / sin)
        } else {
            (1.0, 0.0)
        };
        Tilt {
            kx,
            ky,
            sin,
            cos: n.z.clamp(-1.0, 1.0),
        }
    }

    /// α, rad.
    pub fn alpha(&self) -> f64 {
        math::atan2(self.ky, self.kx)
    }

    /// φ, rad.
    pub fn phi(&self) -> f64 {
        math::atan2(self.sin, self.cos)
    }

    /// R of eq. (2).
    pub fn rotation(&self) -> Matrix3<f64> {
        let Tilt {
            kx,
            ky,
            sin: s,
            cos: c,
        } = *self;
        Matrix3::new(
            kx * kx + ky * ky * c,
            kx * ky * (1.0 - c),
            ky * s, //
            kx * ky * (1.0 - c),
            ky * ky + kx * kx * c,
            -kx * s, //
            -ky * s,
            kx * s,
            c,
        )
    }

    /// The top platform's orientation: this tilt, then the yaw axis by `yaw` rad.
    pub fn with_yaw(&self, yaw: f64) -> Matrix3<f64> {
        then_yaw(self.rotation(), yaw)
    }
}

/// `r` followed by the yaw axis's rotation by `yaw` rad about its z:
/// r Rz(yaw), whose third column is r's and whose first two turn in their
/// plane (twelve products, not a full 3 × 3 product's 27).
fn then_yaw(r: Matrix3<f64>, yaw: f64) -> Matrix3<f64> {
    let (s, c) = math::sin_cos(yaw);
    let (x, y) = (r.column(0).into_owned(), r.column(1).into_owned());
    Matrix3::from_columns(&[x * c + y * s, y * c - x * s, r.column(2).into_owned()])
}

/// The top platform's orientation at the tilt whose Gibbs vector is
/// (`gx`, `gy`) (see [`Tilt::from_gibbs`]) and the yaw axis at `yaw` rad:
/// eq. (2) in Cayley's form, R = ((1 − |g|²) I + 2 g gᵀ + 2 \[g\]×)/(1 + |g|²),
/// read off g without the tilt's axis and angle (no square root), then the
/// yaw. The same as `Tilt::from_gibbs(gx, gy).with_yaw(yaw)` (tested to
/// 1e-15); the controller and the simulated foot call it every tick.
pub fn top_rotation(gx: f64, gy: f64, yaw: f64) -> Matrix3<f64> {
    let (xx, yy, xy) = (gx * gx, gy * gy, gx * gy);
    let d = 1.0 / (1.0 + xx + yy);
    let r = Matrix3::new(
        (1.0 + xx - yy) * d,
        2.0 * xy * d,
        2.0 * gy * d, //
        2.0 * xy * d,
        (1.0 - xx + yy) * d,
        -2.0 * gx * d, //
        -2.0 * gy * d,
        2.0 * gx * d,
        (1.0 - xx - yy) * d,
    );
    then_yaw(r, yaw)
}

impl Tripod {
    /// R of eq. (2).
    pub fn rotation(alpha: f64, phi: f64) -> Matrix3<f64> {
        Tilt::from_angles(alpha, phi).rotation()
    }

    /// The parasitic centre motion x_c, y_c of eqs. (4)–(5), m.
    pub fn centre(&self, alpha: f64, phi: f64) -> (f64, f64) {
        self.centre_of(&Tilt::from_angles(alpha, phi))
    }

    /// Eqs. (4)–(5) for `tilt`, with cos 2α = k_x² − k_y² and sin 2α = 2 k_x k_y, m.
    pub fn centre_of(&self, tilt: &Tilt) -> (f64, f64) {
        let k = 0.5 * self.plat_r * (1.0 - tilt.cos);
        let (kx, ky) = (tilt.kx, tilt.ky);
        (k * (kx * kx - ky * ky), -k * (2.0 * kx * ky))
    }

    /// Base joint B_i and platform joint A_i (platform frame), m.
    pub fn joints(&self, i: usize) -> (Vector3<f64>, Vector3<f64>) {
        let (c, s) = LEG_DIRECTIONS[i];
        (
            Vector3::new(self.base_r * c, self.base_r * s, 0.0),
            Vector3::new(self.plat_r * c, self.plat_r * s, 0.0),
        )
    }

    /// Leg lengths of eq. (3) (with the squared norm), m.
    pub fn legs(&self, alpha: f64, phi: f64, z: f64) -> [f64; 3] {
        self.legs_of(&Tilt::from_angles(alpha, phi), z)
    }

    /// The leg vectors R A_i − B_i + O_p of eq. (3) for `tilt` at height `z`, m.
    fn leg_vectors(&self, tilt: &Tilt, z: f64) -> [Vector3<f64>; 3] {
        let r = tilt.rotation();
        let (xc, yc) = self.centre_of(tilt);
        let o = Vector3::new(xc, yc, z);
        std::array::from_fn(|i| {
            let (b, a) = self.joints(i);
            r * a - b + o
        })
    }

    /// Leg lengths of eq. (3) for `tilt` at height `z`, m.
    pub fn legs_of(&self, tilt: &Tilt, z: f64) -> [f64; 3] {
        self.leg_vectors(tilt, z).map(|l| l.norm())
    }

    /// Leg lengths of eq. (3) at the tilt whose Gibbs vector is (g_x, g_y)
    /// and height `z`, m (as [`Tripod::legs_of`], by `Tripod::evaluate`).
    pub fn legs_at(&self, gx: f64, gy: f64, z: f64) -> [f64; 3] {
        self.evaluate(gx, gy, z).lengths.into()
    }

    /// Leg lengths of eq. (3) and their derivatives by (g_x, g_y, z), g
    /// the tilt's Gibbs vector, in closed form (derived at
    /// `Tripod::jacobian_of`).
    pub fn legs_and_jacobian(&self, gx: f64, gy: f64, z: f64) -> (Vector3<f64>, Matrix3<f64>) {
        let e = self.evaluate(gx, gy, z);
        (e.lengths, self.jacobian_of(gx, gy, z, &e))
    }

    /// The leg vectors L_i = R A_i − B_i + O_p of eq. (3) and their lengths
    /// at the Gibbs vector (g_x, g_y) and height `z`, with R in Cayley's form
    /// (see `Tripod::jacobian_of`) read off g directly: no square root, no
    /// division but one, and only the two columns of R that the platform
    /// joints, in its plane, meet. The same map as [`Tripod::legs_of`] of
    /// [`Tilt::from_gibbs`] (tested to 1e-15), which the solvers call two to
    /// four times a tick.
    fn evaluate(&self, gx: f64, gy: f64, z: f64) -> LegEval {
        let (xx, yy, xy) = (gx * gx, gy * gy, gx * gy);
        let d = 1.0 / (1.0 + xx + yy);
        // r R e_x and r R e_y.
        let rd = self.plat_r * d;
        let c0 = Vector3::new(rd * (1.0 + xx - yy), rd * 2.0 * xy, -rd * 2.0 * gy);
        let c1 = Vector3::new(rd * 2.0 * xy, rd * (1.0 - xx + yy), rd * 2.0 * gx);
        // Eqs. (4)-(5): x_c = r (g_x² − g_y²)/(1 + |g|²), y_c = −2 r g_x g_y/(1 + |g|²).
        let o = Vector3::new(rd * (xx - yy), -rd * 2.0 * xy, z);
        let vectors = std::array::from_fn(|i| {
            let (c, s) = LEG_DIRECTIONS[i];
            c0 * c + c1 * s - Vector3::new(self.base_r * c, self.base_r * s, 0.0) + o
        });
        LegEval {
            lengths: Vector3::from(vectors.map(|l: Vector3<f64>| l.norm())),
            vectors,
        }
    }

    /// The derivatives of the leg lengths by (g_x, g_y, z) at the Gibbs
    /// vector g, given the leg vectors L_i = R A_i − B_i + O_p there and
    /// their lengths.
    ///
    /// With the Gibbs vector, R = ((1 − |g|²) I + 2 g gᵀ + 2 [g]×)/(1 + |g|²)
    /// (eq. 2 in Cayley's form), and ∂R/∂g_k = [ω_k]× R with
    /// ω_k = 2 (e_k + g × e_k)/(1 + |g|²): so ∂(R A_i)/∂g_k · L_i =
    /// ω_k · (R A_i × L_i). Eqs. (4)–(5) become x_c = r (g_x² − g_y²)/(1 + |g|²),
    /// y_c = −2 r g_x g_y/(1 + |g|²), differentiated directly. Each leg's row
    /// is (those terms)/l_i, and ∂l_i/∂z = L_iz/l_i. Rational throughout: no
    /// trigonometry, no series near φ = 0.
    fn jacobian_of(&self, gx: f64, gy: f64, z: f64, e: &LegEval) -> Matrix3<f64> {
        let s = gx * gx + gy * gy;
        let d = 1.0 / (1.0 + s);
        let omega = [
            Vector3::new(2.0 * d, 0.0, -2.0 * gy * d),
            Vector3::new(0.0, 2.0 * d, 2.0 * gx * d),
        ];
        let r2 = 2.0 * self.plat_r * d * d;
        let dxc = [
            r2 * gx * (1.0 + 2.0 * gy * gy),
            -r2 * gy * (1.0 + 2.0 * gx * gx),
        ];
        let dyc = [
            -r2 * gy * (1.0 - gx * gx + gy * gy),
            -r2 * gx * (1.0 + gx * gx - gy * gy),
        ];
        let (xc, yc) = (
            self.plat_r * (gx * gx - gy * gy) * d,
            -2.0 * self.plat_r * gx * gy * d,
        );
        let mut j = Matrix3::zeros();
        for (i, l) in e.vectors.iter().enumerate() {
            let (b, _) = self.joints(i);
            // R A_i = L_i + B_i − O_p.
            let ra = Vector3::new(l.x + b.x - xc, l.y + b.y - yc, l.z - z);
            let c = ra.cross(l);
            let per_length = 1.0 / e.lengths[i];
            for k in 0..2 {
                j[(i, k)] = (omega[k].dot(&c) + l.x * dxc[k] + l.y * dyc[k]) * per_length;
            }
            j[(i, 2)] = l.z * per_length;
        }
        j
    }

    /// Tripod pose (α, φ, z) from leg lengths, from `guess` (see
    /// [`Tripod::forward_gibbs`]).
    pub fn forward(&self, legs: [f64; 3], guess: (f64, f64, f64)) -> Option<(f64, f64, f64)> {
        let (a, p, z) = guess;
        let [g0, g1] = Tilt::from_angles(a, p).gibbs();
        let [gx, gy, z] = self.forward_gibbs(legs, [g0, g1, z])?.pose;
        let tilt = Tilt::from_gibbs(gx, gy);
        Some((tilt.alpha(), tilt.phi(), z))
    }

    /// Tripod pose [g_x, g_y, z] (the tilt's Gibbs vector, see
    /// [`Tilt::from_gibbs`], and the height) from leg lengths: Newton's
    /// method from `guess` with the closed-form Jacobian of
    /// [`Tripod::legs_and_jacobian`]. It ends when the legs are within
    /// 1e-12 m, or after a step below [`NEWTON_LAST_STEP`]: Newton's error
    /// after a step is of the order of the step squared, so that step leaves
    /// the legs within 1e-12 m as well (the tests hold every solve there, and
    /// within 1e-11 of a solve run to rounding). None where it does not
    /// converge (legs within 1e-9 m after 40 steps) or meets a singular
    /// Jacobian.
    pub fn forward_gibbs(&self, legs: [f64; 3], guess: [f64; 3]) -> Option<Forward> {
        self.solve(legs, guess, None)
    }

    /// [`Tripod::forward_gibbs`] from the pose of an earlier solve, whose
    /// Jacobian (at that pose) serves the first step: a sensor read a tick
    /// later asks for one evaluation of the Jacobian, not two.
    pub fn forward_from(&self, legs: [f64; 3], start: &Forward) -> Option<Forward> {
        self.solve(legs, start.pose, Some(start.jacobian))
    }

    /// Newton's method for [`Tripod::forward_gibbs`]; `first`, the Jacobian
    /// at `guess` if the caller has it.
    fn solve(
        &self,
        legs: [f64; 3],
        guess: [f64; 3],
        mut first: Option<Matrix3<f64>>,
    ) -> Option<Forward> {
        let target = Vector3::from(legs);
        let mut q = Vector3::from(guess);
        // The last Jacobian evaluated here (the one returned).
        let mut last = None;
        for _ in 0..40 {
            let e = self.evaluate(q.x, q.y, q.z);
            let r = e.lengths - target;
            if r.norm() < 1e-12 {
                let jacobian = last.unwrap_or_else(|| self.jacobian_of(q.x, q.y, q.z, &e));
                return Some(Forward {
                    pose: q.into(),
                    jacobian,
                });
            }
            let j = match first.take() {
                Some(j) => j,
                None => {
                    let j = self.jacobian_of(q.x, q.y, q.z, &e);
                    last = Some(j);
                    j
                }
            };
            let step = j.try_inverse()? * r;
            q -= step;
            let size = step.norm();
            if size < NEWTON_LAST_STEP {
                if let Some(jacobian) = last {
                    return Some(Forward {
                        pose: q.into(),
                        jacobian,
                    });
                }
            }
            if !size.is_finite() {
                return None;
            }
        }
        let l = self.evaluate(q.x, q.y, q.z).lengths;
        ((l - target).norm() < 1e-9).then(|| Forward {
            pose: q.into(),
            jacobian: last.unwrap_or_else(|| self.legs_and_jacobian(q.x, q.y, q.z).1),
        })
    }

    /// det d(legs)/d(u, v, z) with (u, v) = φ(cos α, sin α), the exponential
    /// coordinates of the tilt; it vanishes at singular configurations.
    pub fn singularity_det(&self, alpha: f64, phi: f64, z: f64) -> f64 {
        let [gx, gy] = Tilt::from_angles(alpha, phi).gibbs();
        self.legs_and_jacobian(gx, gy, z).1.determinant() * gibbs_per_exponential(gx, gy)
    }

    /// The tilt and yaw (rad) that give the top platform the orientation `r`:
    /// the tilt brings the platform normal onto the sole's, the yaw axis adds
    /// the rest.
    pub fn tilt_for(r: &Matrix3<f64>) -> (Tilt, f64) {
        let tilt = Tilt::onto(&r.column(2).into_owned());
        // The yaw is that of m = R_tiltᵀ r; only its first column is needed.
        let rt = tilt.rotation();
        let (m00, m10) = (
            rt.column(0).dot(&r.column(0)),
            rt.column(1).dot(&r.column(0)),
        );
        (tilt, math::atan2(m10, m00))
    }

    /// The tripod pose that gives the sole orientation `r` at height `z`
    /// (see [`Tripod::tilt_for`]).
    pub fn pose_for(r: &Matrix3<f64>, z: f64) -> TripodPose {
        let (tilt, yaw) = Self::tilt_for(r);
        TripodPose {
            alpha: tilt.alpha(),
            phi: tilt.phi(),
            z,
            yaw,
        }
    }

    /// The orientation a tripod pose gives the top platform.
    pub fn orientation(p: &TripodPose) -> Matrix3<f64> {
        Tilt::from_angles(p.alpha, p.phi).with_yaw(p.yaw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    fn deg(x: f64) -> f64 {
        x.to_radians()
    }

    /// Joint angle of leg i around the vertical axis, rad.
    fn leg_angle(i: usize) -> f64 {
        i as f64 * std::f64::consts::TAU / 3.0
    }

    #[test]
    fn the_written_out_leg_directions_are_those_of_0_120_and_240_degrees() {
        for (i, (c, s)) in LEG_DIRECTIONS.iter().enumerate() {
            let (si, ci) = math::sin_cos(leg_angle(i));
            assert!((c - ci).abs() < 1e-15 && (s - si).abs() < 1e-15, "leg {i}");
        }
    }

    /// An independent model: rotate the sole point about the two axis lines
    /// (Rodrigues), STJ first, then the UAJ (which carries the STJ with it).
    fn direct(axes: &FootAxes, dp: f64, ie: f64) -> (Vector3<f64>, Matrix3<f64>) {
        let uaj = Rotation3::from_axis_angle(&Unit::new_normalize(axes.uaj()), dp);
        let stj = Rotation3::from_axis_angle(&Unit::new_normalize(axes.stj()), ie);
        let c = Vector3::from(axes.stj_point);
        let p = Vector3::new(0.0, 0.0, -axes.ankle_height);
        let p = c + stj * (p - c);
        let p = uaj * p;
        (p, (uaj * stj).into_inner())
    }

    #[test]
    fn dh_chain_equals_rotations_about_the_axis_lines() {
        let axes = FootAxes::default();
        let foot = Foot::new(axes);
        for dp in [-40.0, -10.0, 0.0, 15.0, 30.0] {
            for ie in [-20.0, -5.0, 0.0, 10.0, 20.0] {
                let (p, r) = direct(&axes, deg(dp), deg(ie));
                assert!((foot.sole_point(deg(dp), deg(ie)) - p).norm() < 1e-12);
                assert!((foot.sole_rotation(deg(dp), deg(ie)) - r).norm() < 1e-12);
            }
        }
        // Sign conventions: dorsiflexion lifts the toes, eversion the lateral border.
        let toe = |dp: f64, ie: f64| foot.sole_rotation(dp, ie) * Vector3::new(0.1, 0.0, 0.0);
        assert!(toe(deg(10.0), 0.0).z > 0.0);
        let lateral = foot.sole_rotation(0.0, deg(10.0)) * Vector3::new(0.0, -0.05, 0.0);
        assert!(lateral.z > 0.0);
    }

    #[test]
    fn workspace_shape_against_tables_i_and_ii() {
        let foot = Foot::new(FootAxes::default());
        let w = workspace(&foot, (deg(-40.0), deg(30.0)), (deg(-20.0), deg(20.0)), 41);
        let span = |r: (f64, f64)| r.1 - r.0;
        // Table II: Δα = 30.6°, Δβ = 76.6°, Δγ = 62.5° (roll, pitch, yaw).
        let (roll, pitch, yaw) = (
            span(w.orientation[0]).to_degrees(),
            span(w.orientation[1]).to_degrees(),
            span(w.orientation[2]).to_degrees(),
        );
        // Pitch follows the UAJ almost alone (70° of dp); roll and yaw come
        // from the STJ. Same ordering and magnitudes as Table II.
        assert!((60.0..85.0).contains(&pitch), "pitch span {pitch}");
        assert!(roll > 15.0 && roll < pitch, "roll span {roll}");
        assert!(yaw > 10.0 && yaw < pitch, "yaw span {yaw}");
        // Table I: ΔX = 56 mm > ΔY = 41.7 mm > ΔZ = 17.3 mm.
        let (dx, dy, dz) = (
            span(w.translation[0]) * 1000.0,
            span(w.translation[1]) * 1000.0,
            span(w.translation[2]) * 1000.0,
        );
        eprintln!(
            "workspace: dX {dx:.1} mm, dY {dy:.1} mm, dZ {dz:.1} mm; roll {roll:.1}, pitch {pitch:.1}, yaw {yaw:.1} deg"
        );
        assert!(dx > dz && dy > dz, "{dx} {dy} {dz}");
        assert!((20.0..120.0).contains(&dx), "dx {dx}");
    }

    #[test]
    fn eqs_4_5_keep_every_leg_in_its_radial_plane() {
        let t = Tripod::default();
        for a in [0.0, 0.4, 1.3, 2.5, -1.0] {
            for phi in [0.05, 0.3, 0.6] {
                let r = Tripod::rotation(a, phi);
                let (xc, yc) = t.centre(a, phi);
                let o = Vector3::new(xc, yc, t.z0);
                for i in 0..3 {
                    let (s, c) = math::sin_cos(leg_angle(i));
                    let tangent = Vector3::new(-s, c, 0.0);
                    let (_, ai) = t.joints(i);
                    assert!(((r * ai + o).dot(&tangent)).abs() < 1e-12, "leg {i}");
                }
            }
        }
    }

    #[test]
    fn round_trip_foot_pose_tripod_legs_and_back_within_1_mm_and_1_deg() {
        let foot = Foot::new(FootAxes::default());
        let t = Tripod::default();
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..=14 {
            for j in 0..=8 {
                let dp = deg(-40.0 + 5.0 * i as f64);
                let ie = deg(-20.0 + 5.0 * j as f64);
                let r = foot.sole_rotation(dp, ie);
                let z = t.z0 + foot.sole_point(dp, ie).z - foot.sole_point(0.0, 0.0).z;
                let pose = Tripod::pose_for(&r, z);
                // The tripod reaches the sole's orientation exactly.
                assert!((Tripod::orientation(&pose) - r).norm() < 1e-9);
                let legs = t.legs(pose.alpha, pose.phi, pose.z);
                for l in legs {
                    assert!(l > t.stroke.0 && l < t.stroke.1, "stroke {l}");
                }
                let (a, p, z2) = t
                    .forward(legs, (0.0, 0.0, t.z0))
                    .expect("forward kinematics");
                let back = TripodPose {
                    alpha: a,
                    phi: p,
                    z: z2,
                    yaw: pose.yaw,
                };
                let (dp2, ie2) = foot.angles_for(&Tripod::orientation(&back), (0.0, 0.0));
                let ang = (dp2 - dp).abs().max((ie2 - ie).abs()).to_degrees();
                let pos = (z2 - z).abs() * 1000.0;
                worst = (worst.0.max(ang), worst.1.max(pos));
                // Away from singular configurations.
                assert!(t.singularity_det(pose.alpha, pose.phi, pose.z).abs() > 1e-4);
            }
        }
        assert!(worst.0 < 1.0 && worst.1 < 1.0, "{worst:?}");
    }

    #[test]
    fn eq_3_leg_lengths_agree_with_an_explicit_construction() {
        // Build the mechanism directly: rotate each platform joint about the
        // tilt axis with nalgebra's axis-angle rotation, place the platform
        // at its centre, measure the distance to the base joint.
        let t = Tripod::default();
        for a in [0.0_f64, 0.7, 2.0, -2.4] {
            for phi in [0.0, 0.2, 0.5] {
                for z in [0.26, 0.30, 0.34] {
                    let k = Unit::new_normalize(Vector3::new(math::cos(a), math::sin(a), 0.0));
                    let rot = Rotation3::from_axis_angle(&k, phi);
                    let (xc, yc) = t.centre(a, phi);
                    let legs = t.legs(a, phi, z);
                    for (i, l) in legs.iter().enumerate() {
                        let ang = i as f64 * std::f64::consts::TAU / 3.0;
                        let b =
                            Vector3::new(t.base_r * math::cos(ang), t.base_r * math::sin(ang), 0.0);
                        let ai =
                            Vector3::new(t.plat_r * math::cos(ang), t.plat_r * math::sin(ang), 0.0);
                        let world = rot * ai + Vector3::new(xc, yc, z);
                        assert!(((world - b).norm() - l).abs() < 1e-12);
                    }
                }
            }
        }
    }

    #[test]
    fn the_axis_form_of_eq_1_equals_the_dh_product() {
        for axes in [
            FootAxes::default(),
            FootAxes {
                uaj_incline: deg(15.0),
                uaj_rotation: deg(-4.0),
                stj_incline: deg(30.0),
                stj_deviation: deg(35.0),
                stj_point: [0.02, 0.0, -0.04],
                ankle_height: 0.09,
            },
        ] {
            let foot = Foot::new(axes);
            for dp in [-40.0, -12.5, 0.0, 7.0, 30.0] {
                for ie in [-20.0, -3.0, 0.0, 11.0, 20.0] {
                    let (p, r) = foot.pose(deg(dp), deg(ie));
                    let t = foot.transform(deg(dp), deg(ie)) * foot.p_f;
                    assert!((p - Vector3::new(t.x, t.y, t.z)).norm() < 1e-12);
                    assert!((r - foot.sole_rotation_dh(deg(dp), deg(ie))).norm() < 1e-12);
                }
            }
            assert!((foot.neutral_sole_point() - foot.sole_point(0.0, 0.0)).norm() < 1e-15);
        }
    }

    #[test]
    fn the_cayley_form_of_the_top_platform_is_the_tilt_then_the_yaw() {
        for phi in [0.0, 1e-9, 0.01, 0.3, 0.7] {
            for alpha in [0.0, 0.4, 1.9, -2.6] {
                for yaw in [0.0, 0.2, -0.7] {
                    let tilt = Tilt::from_angles(alpha, phi);
                    let [gx, gy] = tilt.gibbs();
                    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
                    let full = tilt.rotation() * rz.matrix();
                    assert!((top_rotation(gx, gy, yaw) - full).norm() < 1e-15);
                    assert!((tilt.with_yaw(yaw) - full).norm() < 1e-15);
                }
            }
        }
    }

    #[test]
    fn the_fit_matrix_is_the_frobenius_products_of_the_rodrigues_terms() {
        let mut rng = thera_engine::rng::Rng::new(9);
        for axes in [
            FootAxes::default(),
            FootAxes {
                stj_incline: 0.5,
                uaj_rotation: 0.3,
                ..FootAxes::default()
            },
        ] {
            let foot = Foot::new(axes);
            for _ in 0..50 {
                let axis = Unit::new_normalize(Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()));
                let r = Rotation3::from_axis_angle(&axis, 2.0 * rng.uniform()).into_inner();
                let products =
                    Matrix3::from_fn(|i, j| (foot.uaj.terms[i] * foot.stj.terms[j]).dot(&r));
                assert!((foot.fit_matrix(&r) - products).norm() < 1e-15);
            }
        }
    }

    /// Leg lengths at the tilt (α, φ) as eq. (2) writes it, with sines and cosines.
    fn legs_by_angles(t: &Tripod, u: f64, v: f64, z: f64) -> Vector3<f64> {
        Vector3::from(t.legs(math::atan2(v, u), math::hypot(u, v), z))
    }

    #[test]
    fn the_gibbs_form_of_eq_2_and_its_closed_form_jacobian_match_the_angles_and_central_differences(
    ) {
        let t = Tripod::default();
        let h = 1e-6;
        let legs =
            |gx: f64, gy: f64, z: f64| Vector3::from(t.legs_of(&Tilt::from_gibbs(gx, gy), z));
        for phi in [0.0, 1e-5, 0.004, 0.05, 0.3, 0.6] {
            for alpha in [0.0, 0.5, 2.0, -2.7] {
                for z in [0.27, 0.30, 0.33] {
                    let tilt = Tilt::from_angles(alpha, phi);
                    let [gx, gy] = tilt.gibbs();
                    let back = Tilt::from_gibbs(gx, gy);
                    assert!((back.rotation() - tilt.rotation()).norm() < 1e-15);
                    let (l, j) = t.legs_and_jacobian(gx, gy, z);
                    let (u, v) = (phi * math::cos(alpha), phi * math::sin(alpha));
                    assert!((l - legs_by_angles(&t, u, v, z)).norm() < 1e-15);
                    assert_eq!(Vector3::from(t.legs_at(gx, gy, z)), l);
                    let fd = Matrix3::from_columns(&[
                        (legs(gx + h, gy, z) - legs(gx - h, gy, z)) / (2.0 * h),
                        (legs(gx, gy + h, z) - legs(gx, gy - h, z)) / (2.0 * h),
                        (legs(gx, gy, z + h) - legs(gx, gy, z - h)) / (2.0 * h),
                    ]);
                    assert!(
                        (j - fd).norm() < 1e-8,
                        "phi {phi} alpha {alpha} z {z}: {}",
                        (j - fd).norm()
                    );
                    // The singularity margin's determinant is that of the
                    // legs by (u, v, z), here by central differences.
                    let fd_uv = Matrix3::from_columns(&[
                        (legs_by_angles(&t, u + h, v, z) - legs_by_angles(&t, u - h, v, z))
                            / (2.0 * h),
                        (legs_by_angles(&t, u, v + h, z) - legs_by_angles(&t, u, v - h, z))
                            / (2.0 * h),
                        (legs_by_angles(&t, u, v, z + h) - legs_by_angles(&t, u, v, z - h))
                            / (2.0 * h),
                    ]);
                    if phi > 1e-3 || phi == 0.0 {
                        let det = t.singularity_det(alpha, phi, z);
                        assert!(
                            (det - fd_uv.determinant()).abs() < 1e-8,
                            "phi {phi} alpha {alpha}: {det} {}",
                            fd_uv.determinant()
                        );
                    }
                }
            }
        }
    }

    /// Newton with central-difference Jacobians, run until the step stops
    /// shrinking: the reference the solver's early end is held to.
    fn forward_to_rounding(t: &Tripod, legs: [f64; 3], guess: [f64; 3]) -> Vector3<f64> {
        let target = Vector3::from(legs);
        let f =
            |q: &Vector3<f64>| Vector3::from(t.legs_of(&Tilt::from_gibbs(q.x, q.y), q.z)) - target;
        let mut q = Vector3::from(guess);
        for _ in 0..60 {
            let h = 1e-7;
            let col = |k: usize| {
                let mut e = Vector3::zeros();
                e[k] = h;
                (f(&(q + e)) - f(&(q - e))) / (2.0 * h)
            };
            let j = Matrix3::from_columns(&[col(0), col(1), col(2)]);
            let step = j.try_inverse().expect("regular") * f(&q);
            q -= step;
            if step.norm() < 1e-16 {
                break;
            }
        }
        q
    }

    #[test]
    fn forward_solves_end_with_the_legs_within_1e_12_m_like_solves_run_to_rounding() {
        let t = Tripod::default();
        let mut rng = thera_engine::rng::Rng::new(4);
        let mut worst: f64 = 0.0;
        for _ in 0..400 {
            let phi = 0.6 * rng.uniform();
            let alpha = std::f64::consts::TAU * rng.uniform();
            let z = 0.26 + 0.08 * rng.uniform();
            let [gx, gy] = Tilt::from_angles(alpha, phi).gibbs();
            let truth = [gx, gy, z];
            let legs = t.legs_of(&Tilt::from_gibbs(gx, gy), z);
            // Starts as a tick gives them (a leg move of up to 0.25 mm) and
            // farther (up to 5 mm or 0.05 rad).
            for spread in [1e-7, 2.5e-4, 5e-3] {
                let guess: [f64; 3] =
                    std::array::from_fn(|k| truth[k] + spread * (2.0 * rng.uniform() - 1.0));
                let solved = t.forward_gibbs(legs, guess).expect("converges");
                let reference = forward_to_rounding(&t, legs, guess);
                // Legs within 1e-12 m are a pose within about ten times
                // that (|J⁻¹| is of order 10 here).
                let err = (Vector3::from(solved.pose) - reference).norm();
                worst = worst.max(err);
                assert!(err < 1e-11, "{truth:?} from {guess:?}: {err:e}");
                let legs_at = t.legs_of(
                    &Tilt::from_gibbs(solved.pose[0], solved.pose[1]),
                    solved.pose[2],
                );
                let miss = (Vector3::from(legs_at) - Vector3::from(legs)).norm();
                assert!(
                    miss < 1e-12,
                    "{truth:?} from {guess:?}: legs off by {miss:e}"
                );
                // From an earlier solve's pose and Jacobian: the same result.
                let start = Forward {
                    pose: guess,
                    jacobian: t.legs_and_jacobian(guess[0], guess[1], guess[2]).1,
                };
                let again = t.forward_from(legs, &start).expect("converges");
                let err = (Vector3::from(again.pose) - reference).norm();
                assert!(
                    err < 1e-11,
                    "{truth:?} from {guess:?} with its Jacobian: {err:e}"
                );
                // The Jacobian returned is the pose's own (to the last step).
                let own = t
                    .legs_and_jacobian(again.pose[0], again.pose[1], again.pose[2])
                    .1;
                assert!((again.jacobian - own).norm() < 1e-6 * own.norm());
            }
        }
        eprintln!("forward: largest distance to the solve run to rounding {worst:e}");
    }

    /// The least rotation angle between `r` and the sole at (dp, ie).
    fn misfit(foot: &Foot, r: &Matrix3<f64>, dp: f64, ie: f64) -> f64 {
        let e = foot.sole_rotation(dp, ie).transpose() * r;
        Rotation3::from_matrix_unchecked(e).angle()
    }

    #[test]
    fn angles_for_finds_the_closest_foot_orientation_with_and_without_a_residual() {
        let foot = Foot::new(FootAxes::default());
        let mut rng = thera_engine::rng::Rng::new(9);
        for _ in 0..300 {
            let dp = deg(-40.0 + 70.0 * rng.uniform());
            let ie = deg(-20.0 + 40.0 * rng.uniform());
            // Exactly reachable: recovered to rounding, from a tick's start
            // and from neutral.
            let r = foot.sole_rotation(dp, ie);
            for guess in [(dp + 3e-4, ie - 3e-4), (0.0, 0.0)] {
                let (a, b) = foot.angles_for(&r, guess);
                assert!(
                    (a - dp).abs() < 1e-12 && (b - ie).abs() < 1e-12,
                    "{dp} {ie}: {a} {b}"
                );
            }
            // With a residual (a measured platform, sensor noise of 0.01 to
            // 1 deg): the result is the least-angle fit — no nearby pair of
            // angles brings the sole closer.
            for noise in [2e-4, 2e-2] {
                let w = Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * noise;
                let r = r * Rotation3::new(w).into_inner();
                let (a, b) = foot.angles_for(&r, (dp, ie));
                let best = misfit(&foot, &r, a, b);
                for (da, db) in [(1e-6, 0.0), (-1e-6, 0.0), (0.0, 1e-6), (0.0, -1e-6)] {
                    assert!(
                        misfit(&foot, &r, a + da, b + db) >= best,
                        "{dp} {ie} noise {noise}"
                    );
                }
                // Gradient of cos θ zero to rounding (a stationary point).
                let c = |a: f64, b: f64| (foot.sole_rotation(a, b).transpose() * r).trace();
                let h = 1e-5;
                let ga = (c(a + h, b) - c(a - h, b)) / (2.0 * h);
                let gb = (c(a, b + h) - c(a, b - h)) / (2.0 * h);
                assert!(ga.abs() < 1e-9 && gb.abs() < 1e-9, "gradient {ga:e} {gb:e}");
            }
        }
    }
}
