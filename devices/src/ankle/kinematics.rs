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

use nalgebra::{Matrix3, Matrix4, Rotation3, Unit, Vector3, Vector4};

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
        let (st, ct) = (self.theta0 + q).sin_cos();
        let (sa, ca) = self.alpha.sin_cos();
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
    let theta0 = f.z.dot(&f.x.cross(&x)).atan2(f.x.dot(&x));
    let alpha = x.dot(&z.cross(&w)).atan2(z.dot(&w));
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
        Vector3::new(-self.uaj_rotation.tan(), -1.0, -self.uaj_incline.tan()).normalize()
    }

    /// STJ direction, pointing posterior-inferior-lateral (positive rotation = eversion).
    pub fn stj(&self) -> Vector3<f64> {
        let (si, ci) = self.stj_incline.sin_cos();
        let (sd, cd) = self.stj_deviation.sin_cos();
        -Vector3::new(ci * cd, ci * sd, si)
    }
}

/// The 2R foot model as a D-H chain (eq. 1).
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
        let (l2, f3) = dh_to_line(&f2, Vector3::from(axes.stj_point), axes.stj());
        // P_f in frame 3 coordinates at θ_dp = θ_ie = 0.
        let base = Matrix4::identity();
        let mut foot = Foot {
            axes,
            l1,
            l2,
            p_f: Vector4::new(0.0, 0.0, 0.0, 1.0),
            base,
            r0: Matrix3::identity(),
        };
        let t3 = foot.frame3(0.0);
        let t3_inv = t3.try_inverse().unwrap_or_else(Matrix4::identity);
        foot.p_f = t3_inv * Vector4::new(0.0, 0.0, -axes.ankle_height, 1.0);
        foot.r0 = foot.rotation_raw(0.0, 0.0);
        let _ = f3;
        foot
    }

    /// T_1^3 at dorsiflexion `dp` (rad), before the STJ rotation.
    fn frame3(&self, dp: f64) -> Matrix4<f64> {
        self.base * self.l1.transform(0.0) * self.l2.transform(dp)
    }

    /// T_1^4 of eq. (1): the STJ rotation by `ie` about frame 3's z.
    pub fn transform(&self, dp: f64, ie: f64) -> Matrix4<f64> {
        let (s, c) = ie.sin_cos();
        let rz = Matrix4::new(
            c, -s, 0.0, 0.0, //
            s, c, 0.0, 0.0, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        );
        self.frame3(dp) * rz
    }

    fn rotation_raw(&self, dp: f64, ie: f64) -> Matrix3<f64> {
        self.transform(dp, ie).fixed_view::<3, 3>(0, 0).into_owned()
    }

    /// The sole point P_f, m, in the shank frame (eq. 1).
    pub fn sole_point(&self, dp: f64, ie: f64) -> Vector3<f64> {
        let p = self.transform(dp, ie) * self.p_f;
        Vector3::new(p.x, p.y, p.z)
    }

    /// The sole's rotation from its neutral orientation.
    pub fn sole_rotation(&self, dp: f64, ie: f64) -> Matrix3<f64> {
        self.rotation_raw(dp, ie) * self.r0.transpose()
    }

    /// Roll (about x), pitch (about y), yaw (about z) of the sole, rad
    /// (R = Rz(yaw) Ry(pitch) Rx(roll)).
    pub fn sole_rpy(&self, dp: f64, ie: f64) -> (f64, f64, f64) {
        rpy(&self.sole_rotation(dp, ie))
    }

    /// The ankle angles (dp, ie) whose sole orientation is closest to `r`
    /// (Gauss–Newton from `guess`), rad.
    pub fn angles_for(&self, r: &Matrix3<f64>, guess: (f64, f64)) -> (f64, f64) {
        let (mut dp, mut ie) = guess;
        let err = |dp: f64, ie: f64| -> Vector3<f64> {
            let e = self.sole_rotation(dp, ie).transpose() * r;
            Rotation3::from_matrix_unchecked(e).scaled_axis()
        };
        for _ in 0..30 {
            let e0 = err(dp, ie);
            if e0.norm() < 1e-12 {
                break;
            }
            let h = 1e-6;
            let j0 = (err(dp + h, ie) - e0) / h;
            let j1 = (err(dp, ie + h) - e0) / h;
            // Normal equations of the 3×2 least squares.
            let a = [[j0.dot(&j0), j0.dot(&j1)], [j0.dot(&j1), j1.dot(&j1)]];
            let b = [-j0.dot(&e0), -j1.dot(&e0)];
            let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
            if det.abs() < 1e-18 {
                break;
            }
            // Damped: at most 0.2 rad per iteration.
            let sdp = ((b[0] * a[1][1] - b[1] * a[0][1]) / det).clamp(-0.2, 0.2);
            let sie = ((a[0][0] * b[1] - a[1][0] * b[0]) / det).clamp(-0.2, 0.2);
            if !(sdp.is_finite() && sie.is_finite()) {
                break;
            }
            dp += sdp;
            ie += sie;
            // A least-squares fit may keep a residual (an orientation the foot
            // cannot take exactly): stop once the step is negligible.
            if sdp.abs().max(sie.abs()) < 1e-10 {
                break;
            }
        }
        (dp, ie)
    }
}

/// Roll, pitch, yaw of `r` (R = Rz(yaw) Ry(pitch) Rx(roll)), rad.
pub fn rpy(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let pitch = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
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

/// Joint angles of leg i around the vertical axis, rad: leg 1 on the x axis,
/// the others at 120° and 240° — the placement for which eqs. (4)–(5) hold
/// (checked in the tests).
fn leg_angle(i: usize) -> f64 {
    i as f64 * std::f64::consts::TAU / 3.0
}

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

impl Tripod {
    /// R of eq. (2).
    pub fn rotation(alpha: f64, phi: f64) -> Matrix3<f64> {
        let (kx, ky) = (alpha.cos(), alpha.sin());
        let (s, c) = phi.sin_cos();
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

    /// The parasitic centre motion x_c, y_c of eqs. (4)–(5), m.
    pub fn centre(&self, alpha: f64, phi: f64) -> (f64, f64) {
        let k = 0.5 * self.plat_r * (1.0 - phi.cos());
        (k * (2.0 * alpha).cos(), -k * (2.0 * alpha).sin())
    }

    /// Base joint B_i and platform joint A_i (platform frame), m.
    pub fn joints(&self, i: usize) -> (Vector3<f64>, Vector3<f64>) {
        let (s, c) = leg_angle(i).sin_cos();
        (
            Vector3::new(self.base_r * c, self.base_r * s, 0.0),
            Vector3::new(self.plat_r * c, self.plat_r * s, 0.0),
        )
    }

    /// Leg lengths of eq. (3) (with the squared norm), m.
    pub fn legs(&self, alpha: f64, phi: f64, z: f64) -> [f64; 3] {
        let r = Self::rotation(alpha, phi);
        let (xc, yc) = self.centre(alpha, phi);
        let o = Vector3::new(xc, yc, z);
        let mut out = [0.0; 3];
        for (i, l) in out.iter_mut().enumerate() {
            let (b, a) = self.joints(i);
            let l2 = (r * a - b + o).norm_squared();
            *l = l2.sqrt();
        }
        out
    }

    /// Tripod pose (α, φ, z) from leg lengths, by Newton from `guess`.
    pub fn forward(&self, legs: [f64; 3], guess: (f64, f64, f64)) -> Option<(f64, f64, f64)> {
        // Work in (u, v) = φ (cos α, sin α): smooth through φ = 0.
        let (mut u, mut v, mut z) = (guess.1 * guess.0.cos(), guess.1 * guess.0.sin(), guess.2);
        let to_pose = |u: f64, v: f64| -> (f64, f64) {
            let phi = (u * u + v * v).sqrt();
            let alpha = if phi > 1e-12 { v.atan2(u) } else { 0.0 };
            (alpha, phi)
        };
        let f = |u: f64, v: f64, z: f64| -> Vector3<f64> {
            let (a, p) = to_pose(u, v);
            let l = self.legs(a, p, z);
            Vector3::new(l[0] - legs[0], l[1] - legs[1], l[2] - legs[2])
        };
        for _ in 0..40 {
            let r = f(u, v, z);
            if r.norm() < 1e-12 {
                break;
            }
            let h = 1e-7;
            let j = Matrix3::from_columns(&[
                (f(u + h, v, z) - r) / h,
                (f(u, v + h, z) - r) / h,
                (f(u, v, z + h) - r) / h,
            ]);
            let step = j.try_inverse()? * r;
            u -= step.x;
            v -= step.y;
            z -= step.z;
            if step.norm() < 1e-12 {
                break;
            }
        }
        let (a, p) = to_pose(u, v);
        (f(u, v, z).norm() < 1e-9).then_some((a, p, z))
    }

    /// d(legs)/d(u, v, z) with (u, v) = φ(cos α, sin α); its determinant
    /// vanishes at singular configurations.
    pub fn jacobian(&self, alpha: f64, phi: f64, z: f64) -> Matrix3<f64> {
        let (u, v) = (phi * alpha.cos(), phi * alpha.sin());
        let legs = |u: f64, v: f64, z: f64| -> Vector3<f64> {
            let phi = (u * u + v * v).sqrt();
            let alpha = if phi > 1e-12 { v.atan2(u) } else { 0.0 };
            Vector3::from(self.legs(alpha, phi, z))
        };
        let h = 1e-7;
        let l0 = legs(u, v, z);
        Matrix3::from_columns(&[
            (legs(u + h, v, z) - l0) / h,
            (legs(u, v + h, z) - l0) / h,
            (legs(u, v, z + h) - l0) / h,
        ])
    }

    /// The tripod pose that gives the sole orientation `r` at height `z`:
    /// the tilt brings the platform normal onto the sole's, the yaw axis adds
    /// the rest.
    pub fn pose_for(r: &Matrix3<f64>, z: f64) -> TripodPose {
        let n = r * Vector3::z();
        let phi = n.z.clamp(-1.0, 1.0).acos();
        let alpha = if phi > 1e-9 { n.x.atan2(-n.y) } else { 0.0 };
        let rt = Self::rotation(alpha, phi);
        let m = rt.transpose() * r;
        TripodPose {
            alpha,
            phi,
            z,
            yaw: m[(1, 0)].atan2(m[(0, 0)]),
        }
    }

    /// The orientation a tripod pose gives the top platform.
    pub fn orientation(p: &TripodPose) -> Matrix3<f64> {
        let rz = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::z()), p.yaw);
        Self::rotation(p.alpha, p.phi) * rz.matrix()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deg(x: f64) -> f64 {
        x.to_radians()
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
                    let (s, c) = leg_angle(i).sin_cos();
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
                assert!(t.jacobian(pose.alpha, pose.phi, pose.z).determinant().abs() > 1e-4);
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
                    let k = Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0));
                    let rot = Rotation3::from_axis_angle(&k, phi);
                    let (xc, yc) = t.centre(a, phi);
                    let legs = t.legs(a, phi, z);
                    for (i, l) in legs.iter().enumerate() {
                        let ang = i as f64 * std::f64::consts::TAU / 3.0;
                        let b = Vector3::new(t.base_r * ang.cos(), t.base_r * ang.sin(), 0.0);
                        let ai = Vector3::new(t.plat_r * ang.cos(), t.plat_r * ang.sin(), 0.0);
                        let world = rot * ai + Vector3::new(xc, yc, z);
                        assert!(((world - b).norm() - l).abs() < 1e-12);
                    }
                }
            }
        }
    }
}
