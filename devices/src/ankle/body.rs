//! The simulated foot on the ankle platform, and the platform's actuators.
//!
//! - Legs and yaw axis: position servos following their set-points with a
//!   15 ms lag, legs limited to 0.25 m/s, the yaw axis to 200 deg/s.
//! - The platform's orientation follows from the leg lengths (tripod forward
//!   kinematics) and the yaw axis; its ankle angles from the foot model
//!   (`kinematics.rs`), the same models the controller uses.
//! - The foot: two axes (UAJ, STJ) with inertia (about 0.01 and 0.005 kg·m²:
//!   foot and shoe) and damping, strapped to the platform through a
//!   compliant interface (5 Nm/deg, 0.02 Nm·s/deg). Passive moments: the
//!   double-exponential form of Riener & Edrich (1999) for the UAJ, with the
//!   patient's end range; stiff end stops beyond the subtalar range.
//! - Voluntary effort while "standing" (the active-assessment activity): a
//!   slow 0.2 Hz dorsi/plantar effort of the patient's strength, as when the
//!   therapist asks for active motion; seated the foot is relaxed.
//! - The force/torque sensor under the platform reports the interface torque
//!   about both ankle axes, with noise.
//! - The servos and the foot are integrated in steps of at most 1 ms
//!   whatever the control rate (two a tick at the ankle's 500 Hz); the
//!   platform's kinematics is solved once a tick.

use thera_engine::device::{Activity, Plant, SenseStatus};
use thera_engine::math;
use thera_engine::patient::{PatientError, PatientProfile};
use thera_engine::rng::Rng;

use super::kinematics::{top_rotation, Foot, FootAxes, Tripod};
use super::LEG_SPEED;

/// Leg servo lag, s.
const LAG_S: f64 = 0.015;
/// Yaw axis speed limit, deg/s.
const YAW_SPEED: f64 = 200.0;
/// Interface stiffness, Nm/deg.
const K_INTERFACE: f64 = 5.0;
/// Interface damping, Nm·s/deg.
const D_INTERFACE: f64 = 0.02;
/// Longest step the servos and the foot are integrated in, s: the foot on
/// its strap rings at up to about 40 Hz (5 Nm/deg on 0.005 kg·m²), and a
/// millisecond resolves that whatever the control rate.
const STEP_S: f64 = 1e-3;

/// The steps of at most [`STEP_S`] a tick of `dt` is integrated in (one at
/// 1 kHz, two at the ankle's 500 Hz).
fn substeps(dt: f64) -> usize {
    // A hair below an exact multiple (2 ms / 1 ms) counts as that multiple.
    ((dt / STEP_S) * (1.0 - 1e-9)).ceil().max(1.0) as usize
}

/// Patient-specific values (`[ankle.body]`).
#[derive(Debug, Clone)]
pub struct AnkleParams {
    /// End of plantarflexion, deg.
    pub plantar_end_deg: f64,
    /// End of dorsiflexion, deg.
    pub dorsi_end_deg: f64,
    /// End of inversion, deg (negative).
    pub inversion_end_deg: f64,
    /// End of eversion, deg.
    pub eversion_end_deg: f64,
    /// Moment at each end of the UAJ range, Nm.
    pub end_moment_nm: f64,
    /// e-folding width of the UAJ end moment, deg.
    pub end_width_deg: f64,
    /// Subtalar end-stop stiffness, Nm/deg.
    pub stj_stop_nm_per_deg: f64,
    /// Voluntary strength, Nm.
    pub strength_nm: f64,
    /// Torque sensor noise, Nm (1 σ).
    pub torque_noise_nm: f64,
}

/// `[ankle.body]` as written in a profile: every key optional, unknown
/// keys refused (the error names the key and lists these).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct AnkleBodyFile {
    plantar_end_deg: Option<f64>,
    dorsi_end_deg: Option<f64>,
    inversion_end_deg: Option<f64>,
    eversion_end_deg: Option<f64>,
    end_moment_nm: Option<f64>,
    end_width_deg: Option<f64>,
    stj_stop_nm_per_deg: Option<f64>,
    strength_nm: Option<f64>,
    torque_noise_nm: Option<f64>,
}

impl AnkleParams {
    /// Read `[ankle.body]`, each value with its accepted range.
    pub fn from_profile(p: &PatientProfile) -> Result<AnkleParams, PatientError> {
        let f: AnkleBodyFile = p.section_as("ankle", "body")?;
        let n = |k: &str, v: Option<f64>, d: f64, r: (f64, f64)| {
            p.in_range(("ankle", "body", k), v, d, r)
        };
        Ok(AnkleParams {
            plantar_end_deg: n("plantar_end_deg", f.plantar_end_deg, -40.0, (-60.0, -5.0))?,
            dorsi_end_deg: n("dorsi_end_deg", f.dorsi_end_deg, 25.0, (0.0, 40.0))?,
            inversion_end_deg: n(
                "inversion_end_deg",
                f.inversion_end_deg,
                -20.0,
                (-35.0, -2.0),
            )?,
            eversion_end_deg: n("eversion_end_deg", f.eversion_end_deg, 15.0, (2.0, 30.0))?,
            end_moment_nm: n("end_moment_nm", f.end_moment_nm, 2.0, (0.2, 30.0))?,
            end_width_deg: n("end_width_deg", f.end_width_deg, 4.0, (1.0, 20.0))?,
            stj_stop_nm_per_deg: n(
                "stj_stop_nm_per_deg",
                f.stj_stop_nm_per_deg,
                1.5,
                (0.1, 20.0),
            )?,
            strength_nm: n("strength_nm", f.strength_nm, 8.0, (0.0, 100.0))?,
            torque_noise_nm: n("torque_noise_nm", f.torque_noise_nm, 0.1, (0.0, 5.0))?,
        })
    }
}

/// The simulated foot and platform actuators.
#[derive(Debug, Clone)]
pub struct AnkleBody {
    prm: AnkleParams,
    foot: Foot,
    tripod: Tripod,
    rng: Rng,
    /// Actual leg lengths, m, and yaw, deg.
    legs: [f64; 3],
    yaw: f64,
    /// Platform pose [g_x, g_y, z] (see `Tripod::forward_gibbs`), the next
    /// solve's start, and the platform's ankle angles, deg.
    pose: [f64; 3],
    pose_prev: [f64; 3],
    plat: [f64; 2],
    plat_prev: [f64; 2],
    /// The foot's ankle angles, deg, and velocities, deg/s.
    theta: [f64; 2],
    omega: [f64; 2],
    torque: [f64; 2],
    activity: Activity,
    t: f64,
    seq: u64,
}

impl AnkleBody {
    /// The foot for `profile` with the given axes, seeded.
    pub fn from_profile(
        profile: &PatientProfile,
        axes: FootAxes,
        seed: u64,
    ) -> Result<AnkleBody, PatientError> {
        Ok(Self::new(AnkleParams::from_profile(profile)?, axes, seed))
    }

    /// The foot from explicit values, at neutral.
    pub fn new(prm: AnkleParams, axes: FootAxes, seed: u64) -> AnkleBody {
        let tripod = Tripod::default();
        let legs = tripod.legs(0.0, 0.0, tripod.z0);
        AnkleBody {
            prm,
            foot: Foot::new(axes),
            tripod,
            rng: Rng::fork(seed, 5),
            legs,
            yaw: 0.0,
            pose: [0.0, 0.0, tripod.z0],
            pose_prev: [0.0, 0.0, tripod.z0],
            plat: [0.0; 2],
            plat_prev: [0.0; 2],
            theta: [0.0; 2],
            omega: [0.0; 2],
            torque: [0.0; 2],
            activity: Activity::Seated,
            t: 0.0,
            seq: 0,
        }
    }

    /// The foot's true ankle angles, deg.
    pub fn angles(&self) -> [f64; 2] {
        self.theta
    }

    /// Passive joint moments (UAJ, STJ), Nm.
    pub fn passive(&self, th: [f64; 2]) -> [f64; 2] {
        let p = &self.prm;
        let a = p.end_moment_nm;
        let s = p.end_width_deg;
        // Riener & Edrich structure: resists beyond each end, e-fold every s deg.
        let uaj = a * math::exp(((p.plantar_end_deg - th[0]) / s).clamp(-50.0, 50.0))
            - a * math::exp(((th[0] - p.dorsi_end_deg) / s).clamp(-50.0, 50.0));
        let k = p.stj_stop_nm_per_deg;
        let stj = if th[1] < p.inversion_end_deg {
            k * (p.inversion_end_deg - th[1])
        } else if th[1] > p.eversion_end_deg {
            -k * (th[1] - p.eversion_end_deg)
        } else {
            0.0
        } - 0.05 * th[1];
        [uaj.clamp(-300.0, 300.0), stj]
    }
}

impl Plant for AnkleBody {
    fn sensor_names(&self) -> &'static [&'static str] {
        &[
            "leg1_m",
            "leg2_m",
            "leg3_m",
            "yaw_deg",
            "torque_dp_nm",
            "torque_ie_nm",
        ]
    }

    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        for (k, l) in self.legs.iter().enumerate() {
            out[k] = l + 1e-5 * self.rng.gauss();
        }
        out[3] = self.yaw + 0.01 * self.rng.gauss();
        out[4] = self.torque[0] + self.prm.torque_noise_nm * self.rng.gauss();
        out[5] = self.torque[1] + self.prm.torque_noise_nm * self.rng.gauss();
        self.seq += 1;
        SenseStatus {
            sample_seq: self.seq,
            fault: None,
        }
    }

    fn actuate(&mut self, command: &[f64], dt: f64) {
        // The servos and the foot move in steps of at most `STEP_S`,
        // whatever the control rate; the platform's kinematics is solved once
        // a tick, its angles taken linearly between the tick's two poses.
        let n = substeps(dt);
        let h = dt / n as f64;
        // Leg and yaw servos.
        let k = h / (LAG_S + h);
        for _ in 0..n {
            for (l, c) in self.legs.iter_mut().zip(&command[..3]) {
                let step = (k * (c - *l)).clamp(-LEG_SPEED * h, LEG_SPEED * h);
                *l += step;
            }
            let ystep = (k * (command[3] - self.yaw)).clamp(-YAW_SPEED * h, YAW_SPEED * h);
            self.yaw += ystep;
        }
        // The platform's ankle angles.
        // The legs move smoothly: start from the pose extrapolated a tick.
        let guess = std::array::from_fn(|k| 2.0 * self.pose[k] - self.pose_prev[k]);
        self.pose_prev = self.pose;
        if let Some(solved) = self.tripod.forward_gibbs(self.legs, guess) {
            self.pose = solved.pose;
        }
        let r = top_rotation(self.pose[0], self.pose[1], self.yaw.to_radians());
        let guess = (
            (2.0 * self.plat[0] - self.plat_prev[0]).to_radians(),
            (2.0 * self.plat[1] - self.plat_prev[1]).to_radians(),
        );
        let (dp, ie) = self.foot.angles_for(&r, guess);
        self.plat_prev = self.plat;
        self.plat = [dp.to_degrees(), ie.to_degrees()];
        // The foot, strapped to the platform.
        let inertia = [0.01, 0.005];
        let wp = [0, 1].map(|a| (self.plat[a] - self.plat_prev[a]) / dt);
        for j in 1..=n {
            let plat: [f64; 2] = if j == n {
                self.plat
            } else {
                let s = j as f64 / n as f64;
                [0, 1].map(|a| self.plat_prev[a] + (self.plat[a] - self.plat_prev[a]) * s)
            };
            let pass = self.passive(self.theta);
            let vol = if self.activity == Activity::Standing {
                self.prm.strength_nm * math::sin(std::f64::consts::TAU * 0.2 * self.t)
            } else {
                0.0
            };
            for a in 0..2 {
                let tau =
                    K_INTERFACE * (plat[a] - self.theta[a]) + D_INTERFACE * (wp[a] - self.omega[a]);
                self.torque[a] = tau;
                let drive = tau + pass[a] - 0.02 * self.omega[a] + if a == 0 { vol } else { 0.0 };
                // Angles in deg: θ̈ [deg/s²] = τ / J × 180/π.
                let acc = drive / inertia[a] * (180.0 / std::f64::consts::PI);
                self.omega[a] += acc * h;
                self.theta[a] += self.omega[a] * h;
            }
            self.t += h;
        }
    }

    fn set_activity(&mut self, activity: Activity) {
        self.activity = activity;
    }

    fn is_simulated(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ankle::controller::AnkleController;

    /// The foot driven by the legs and yaw for `target` (deg) for `secs`,
    /// ticks of `dt`: its angle and the sensed torque about the UAJ every
    /// 2 ms.
    fn trajectory(target: [f64; 2], dt: f64, secs: f64) -> Vec<(f64, f64)> {
        let axes = FootAxes::default();
        let prm = AnkleParams {
            torque_noise_nm: 0.0,
            ..AnkleParams::from_profile(&PatientProfile::default_patient()).unwrap()
        };
        let mut b = AnkleBody::new(prm, axes, 1);
        let (legs, yaw) = AnkleController::new(axes).command_for(target);
        let cmd = [legs[0], legs[1], legs[2], yaw];
        let every = (2e-3 / dt).round() as usize;
        (0..(secs / dt).round() as usize)
            .filter_map(|k| {
                b.actuate(&cmd, dt);
                ((k + 1) % every == 0).then(|| (b.angles()[0], b.torque[0]))
            })
            .collect()
    }

    #[test]
    fn at_500_hz_the_foot_moves_as_it_does_integrated_at_1_khz() {
        // The servos and the foot are integrated in 1 ms steps whatever the
        // control rate: ticks of 2 ms give the foot its 1 ms motion, the
        // strap's ringing included, with the platform's kinematics solved
        // once a tick. Here, over a fast move into the dorsiflexion end:
        // within 0.001 deg and 0.07 Nm of the 1 kHz run; integrated in 2 ms
        // steps instead, 0.13 deg and 0.28 Nm.
        assert_eq!(
            (substeps(1e-3), substeps(2e-3), substeps(2.5e-3)),
            (1, 2, 3)
        );
        let fine = trajectory([25.0, 10.0], 1e-3, 0.5);
        let coarse = trajectory([25.0, 10.0], 2e-3, 0.5);
        assert_eq!(fine.len(), coarse.len());
        let (mut angle, mut torque): (f64, f64) = (0.0, 0.0);
        for ((a1, t1), (a2, t2)) in fine.iter().zip(&coarse) {
            angle = angle.max((a1 - a2).abs());
            torque = torque.max((t1 - t2).abs());
        }
        assert!(angle < 0.01 && torque < 0.15, "{angle} deg, {torque} Nm");
    }

    #[test]
    fn platform_follows_leg_commands_and_carries_the_foot() {
        let axes = FootAxes::default();
        let prm = AnkleParams::from_profile(&PatientProfile::default_patient()).unwrap();
        let mut b = AnkleBody::new(prm, axes, 1);
        let c = AnkleController::new(axes);
        let (legs, yaw) = c.command_for([10.0, 5.0]);
        let cmd = [legs[0], legs[1], legs[2], yaw];
        let mut s = [0.0; 6];
        for k in 0..2000 {
            b.sense(&mut s);
            assert!(
                s.iter().all(|v| v.is_finite()),
                "tick {k}: {s:?} plat {:?}",
                b.plat
            );
            b.actuate(&cmd, 1e-3);
        }
        assert!(
            (b.plat[0] - 10.0).abs() < 0.05 && (b.plat[1] - 5.0).abs() < 0.05,
            "{:?}",
            b.plat
        );
        let a = b.angles();
        assert!(
            (a[0] - 10.0).abs() < 1.0 && (a[1] - 5.0).abs() < 1.0,
            "{a:?}"
        );
    }
}
