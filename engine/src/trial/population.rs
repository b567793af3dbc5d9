//! Populations of simulated patients (`protocols/populations/*.toml`): a
//! base profile (or a weighted choice among whole profiles), a size, a
//! seed, and a distribution for any profile key, with optional
//! correlations between pairs of keys.
//!
//! ```toml
//! name = "stiff knees"
//! description = "arthrofibrosis of varied severity"
//! size = 200
//! seed = 2026
//! base = "../patients/stiff_knee.toml"        # relative to this file
//! # base = [{ profile = "../patients/stiff_knee.toml", weight = 3 },
//! #         { profile = "../patients/healthy_knee.toml", weight = 1 }]
//!
//! [vary]
//! "knee.body.end_moment_nm" = { dist = "lognormal", median = 8.0, sigma = 0.4, min = 2.0, max = 30.0 }
//! "knee.body.flexion_end_deg" = { dist = "uniform", min = 40.0, max = 70.0 }
//! "knee.body.mass_kg" = { dist = "normal", mean = 4.3, sd = 0.5, min = 3.0, max = 6.0 }
//! "knee.body.gait" = { dist = "choice", values = ["stiff_knee", "normal"], weights = [3, 1] }
//! "knee.limits.torque" = { dist = "fixed", value = [-25.0, 25.0] }
//!
//! [[correlate]]
//! keys = ["knee.body.mass_kg", "knee.body.com_m"]
//! rho = 0.5
//! ```
//!
//! Patient k is a function of the population's seed and k alone: its base
//! profile, every varied value and its simulation seed are drawn from
//! streams forked from (seed, k) — one stream per key, so that adding or
//! changing one key's distribution leaves every other key's values as they
//! were. The continuous distributions are sampled by their inverse
//! distribution function restricted to the truncation bounds (exact
//! truncation, no rejection loop), which also makes a correlation a
//! Gaussian copula: the two keys' normal scores are correlated by `rho`.
//! The random source is [`Rng`] rather than a crate's so
//! that the stream, and with it every patient, never changes under a
//! dependency update.

use crate::math;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::patient::PatientProfile;
use crate::rng::Rng;

/// Why a population cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PopulationError {
    /// The file could not be read.
    #[error("cannot read population {path}")]
    Read {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a population: bad TOML, an unknown key or
    /// distribution, a value out of range. The message names the key and
    /// what is accepted.
    #[error("population {path}: {message}")]
    Invalid {
        /// The path.
        path: String,
        /// What is wrong, where, and what is accepted.
        message: String,
    },
}

/// The file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    name: Option<String>,
    #[serde(default)]
    description: String,
    size: u64,
    seed: u64,
    base: Option<Base>,
    #[serde(default)]
    vary: BTreeMap<String, Dist>,
    #[serde(default)]
    correlate: Vec<Correlate>,
}

/// One profile, or a weighted choice among profiles.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum Base {
    One(PathBuf),
    Choice(Vec<Weighted>),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Weighted {
    profile: PathBuf,
    weight: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Correlate {
    keys: [String; 2],
    rho: f64,
}

/// The distribution of one profile key.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(tag = "dist", rename_all = "lowercase", deny_unknown_fields)]
pub enum Dist {
    /// Always `value` (any TOML value the key accepts).
    Fixed {
        /// The value.
        value: toml::Value,
    },
    /// Uniform on [min, max].
    Uniform {
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// Normal, truncated to [min, max] where given.
    Normal {
        /// Mean.
        mean: f64,
        /// Standard deviation (> 0).
        sd: f64,
        /// Lower truncation bound.
        min: Option<f64>,
        /// Upper truncation bound.
        max: Option<f64>,
    },
    /// Lognormal (ln x normal with mean ln median, standard deviation
    /// sigma), truncated to [min, max] where given.
    Lognormal {
        /// Median (> 0).
        median: f64,
        /// Standard deviation of ln x (> 0).
        sigma: f64,
        /// Lower truncation bound.
        min: Option<f64>,
        /// Upper truncation bound.
        max: Option<f64>,
    },
    /// One of `values`, with `weights` (equal when none are given).
    Choice {
        /// The values.
        values: Vec<toml::Value>,
        /// Their weights (non-negative, not all zero).
        weights: Option<Vec<f64>>,
    },
}

impl Dist {
    /// A continuous distribution (uniform, normal, lognormal).
    fn continuous(&self) -> bool {
        matches!(
            self,
            Dist::Uniform { .. } | Dist::Normal { .. } | Dist::Lognormal { .. }
        )
    }

    /// Refuse a parameter out of its range, saying what is accepted.
    fn check(&self) -> Result<(), String> {
        let finite = |x: f64, what: &str| {
            if x.is_finite() {
                Ok(())
            } else {
                Err(format!("{what} must be a finite number"))
            }
        };
        let bounds = |min: Option<f64>, max: Option<f64>| -> Result<(), String> {
            if let Some(a) = min {
                finite(a, "min")?;
            }
            if let Some(b) = max {
                finite(b, "max")?;
            }
            match (min, max) {
                (Some(a), Some(b)) if a >= b => Err(format!(
                    "the bounds are inverted or empty: min {a} is not below max {b}"
                )),
                _ => Ok(()),
            }
        };
        match self {
            Dist::Fixed { .. } => Ok(()),
            Dist::Uniform { min, max } => {
                finite(*min, "min")?;
                finite(*max, "max")?;
                bounds(Some(*min), Some(*max))
            }
            Dist::Normal { mean, sd, min, max } => {
                finite(*mean, "mean")?;
                if !(sd.is_finite() && *sd > 0.0) {
                    return Err(format!(
                        "sd = {sd}: a positive standard deviation is accepted"
                    ));
                }
                bounds(*min, *max)?;
                self.mass_within()
            }
            Dist::Lognormal {
                median,
                sigma,
                min,
                max,
            } => {
                if !(median.is_finite() && *median > 0.0) {
                    return Err(format!("median = {median}: a positive median is accepted"));
                }
                if !(sigma.is_finite() && *sigma > 0.0) {
                    return Err(format!(
                        "sigma = {sigma}: a positive standard deviation of ln x is accepted"
                    ));
                }
                if let Some(a) = min {
                    if *a < 0.0 {
                        return Err(format!(
                            "min = {a}: a lognormal value is positive; a bound of 0 or more is accepted"
                        ));
                    }
                }
                bounds(*min, *max)?;
                self.mass_within()
            }
            Dist::Choice { values, weights } => {
                if values.is_empty() {
                    return Err("a choice needs at least one value".into());
                }
                if let Some(w) = weights {
                    if w.len() != values.len() {
                        return Err(format!(
                            "{} weights for {} values: give one weight per value",
                            w.len(),
                            values.len()
                        ));
                    }
                    if w.iter().any(|x| !(x.is_finite() && *x >= 0.0))
                        || w.iter().sum::<f64>() <= 0.0
                    {
                        return Err(
                            "the weights must be finite, zero or more, and not all zero".into()
                        );
                    }
                }
                Ok(())
            }
        }
    }

    /// The standard normal scores of the truncation bounds and of the
    /// distribution's centre and scale: (lo, hi) in the unit scale.
    fn normal_window(&self) -> Option<(f64, f64, f64, f64)> {
        let z =
            |x: Option<f64>, mu: f64, s: f64, f: &dyn Fn(f64) -> f64| x.map(|v| (f(v) - mu) / s);
        match self {
            Dist::Normal { mean, sd, min, max } => {
                let id = |v: f64| v;
                Some((
                    z(*min, *mean, *sd, &id).unwrap_or(f64::NEG_INFINITY),
                    z(*max, *mean, *sd, &id).unwrap_or(f64::INFINITY),
                    *mean,
                    *sd,
                ))
            }
            Dist::Lognormal {
                median,
                sigma,
                min,
                max,
            } => {
                let ln = |v: f64| {
                    if v > 0.0 {
                        math::ln(v)
                    } else {
                        f64::NEG_INFINITY
                    }
                };
                let mu = math::ln(*median);
                Some((
                    z(*min, mu, *sigma, &ln).unwrap_or(f64::NEG_INFINITY),
                    z(*max, mu, *sigma, &ln).unwrap_or(f64::INFINITY),
                    mu,
                    *sigma,
                ))
            }
            _ => None,
        }
    }

    /// Refuse truncation bounds that hold (almost) none of the distribution:
    /// at least one in a million of its draws must fall within them.
    fn mass_within(&self) -> Result<(), String> {
        if let Some((lo, hi, _, _)) = self.normal_window() {
            let mass = normal_cdf(hi) - normal_cdf(lo);
            if mass < 1e-6 {
                return Err(format!(
                    "the bounds hold {mass:.1e} of the distribution: bounds around its bulk are accepted (at least 1e-6 of it)"
                ));
            }
        }
        Ok(())
    }

    /// The value at `u` in (0, 1) of the distribution restricted to its
    /// bounds (inverse transform); `u` from a uniform draw, or Φ of a
    /// correlated normal score.
    fn quantile(&self, u: f64) -> f64 {
        match self {
            Dist::Uniform { min, max } => min + u * (max - min),
            _ => {
                let Some((lo, hi, mu, s)) = self.normal_window() else {
                    return f64::NAN;
                };
                let (a, b) = (normal_cdf(lo), normal_cdf(hi));
                let z = normal_quantile((a + u * (b - a)).clamp(1e-300, 1.0 - 1e-16));
                // Rounding at the far end of a tail stays inside the bounds.
                let z = z.clamp(lo, hi);
                match self {
                    Dist::Lognormal { .. } => math::exp(mu + s * z),
                    _ => mu + s * z,
                }
            }
        }
    }
}

/// A loaded population.
#[derive(Debug, Clone)]
pub struct Population {
    /// Display name.
    pub name: String,
    /// Free text.
    pub description: String,
    /// Patients in it.
    pub size: u64,
    /// The seed every patient derives from.
    pub seed: u64,
    /// Where it was read from.
    pub path: PathBuf,
    /// The base profiles and their weights (one, weight 1, for a single base).
    pub bases: Vec<(PatientProfile, f64)>,
    /// The varied keys, `KIND.SECTION.KEY`, in sorted order.
    pub vary: BTreeMap<String, Dist>,
    /// Correlated pairs (each key in at most one), with their rho.
    pub correlate: Vec<([String; 2], f64)>,
}

/// One patient of a population.
#[derive(Debug, Clone)]
pub struct Patient {
    /// Its index in the population, from 0.
    pub index: u64,
    /// The seed of its simulated body and sensors.
    pub seed: u64,
    /// Its profile: the base with every varied key set.
    pub profile: PatientProfile,
    /// The name of the base profile it was drawn on.
    pub base: String,
    /// Every varied key's value, in key order.
    pub values: Vec<(String, toml::Value)>,
}

/// A patient as a trial's results keep it: what the CSV, the report and
/// the sensitivity table name. Its whole profile is drawn again from the
/// population (`Population::patient`) where a worst patient's file is
/// written, rather than kept for every patient.
#[derive(Debug, Clone, PartialEq)]
pub struct Drawn {
    /// Its index in the population, from 0.
    pub index: u64,
    /// The seed of its simulated body and sensors.
    pub seed: u64,
    /// The name of the base profile it was drawn on.
    pub base: super::Name,
    /// Every varied key's value, in key order.
    pub values: Vec<(super::Name, toml::Value)>,
}

impl Patient {
    /// What a trial's results keep of this patient, its names shared.
    pub fn drawn(self, names: &super::Names) -> Drawn {
        Drawn {
            index: self.index,
            seed: self.seed,
            base: names.get(&self.base),
            values: self
                .values
                .into_iter()
                .map(|(k, v)| (names.get(&k), v))
                .collect(),
        }
    }
}

/// A key's stream: FNV-1a of its name (stable across builds and platforms,
/// which std's hasher is not).
fn key_stream(key: &str) -> u64 {
    key.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A uniform draw in (0, 1), never 0 (the inverse transforms need it open).
fn open_uniform(r: &mut Rng) -> f64 {
    ((r.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

impl Population {
    /// Read, parse and check a population file; base profiles are read
    /// relative to it.
    pub fn load(path: &Path) -> Result<Population, PopulationError> {
        let text = std::fs::read_to_string(path).map_err(|source| PopulationError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parse and check population text read from `path`.
    pub fn parse(text: &str, path: &Path) -> Result<Population, PopulationError> {
        let invalid = |message: String| PopulationError::Invalid {
            path: path.display().to_string(),
            message,
        };
        let f: File =
            toml::from_str(text).map_err(|e| invalid(crate::patient::toml_error(text, &e)))?;
        if f.size == 0 {
            return Err(invalid(
                "size = 0: a population of 1 patient or more is accepted".into(),
            ));
        }
        let dir = path.parent().unwrap_or(Path::new("."));
        let load = |p: &Path| {
            PatientProfile::load(&dir.join(p)).map_err(|e| invalid(format!("base: {e}")))
        };
        let bases = match &f.base {
            None => vec![(PatientProfile::default_patient(), 1.0)],
            Some(Base::One(p)) => vec![(load(p)?, 1.0)],
            Some(Base::Choice(list)) => {
                if list.is_empty() {
                    return Err(invalid(
                        "base = []: one profile, or a list of { profile, weight }, is accepted"
                            .into(),
                    ));
                }
                let mut out = Vec::new();
                for w in list {
                    if !(w.weight.is_finite() && w.weight > 0.0) {
                        return Err(invalid(format!(
                            "base {}: weight = {}: a positive weight is accepted",
                            w.profile.display(),
                            w.weight
                        )));
                    }
                    out.push((load(&w.profile)?, w.weight));
                }
                out
            }
        };
        for (key, d) in &f.vary {
            let parts: Vec<&str> = key.split('.').collect();
            if parts.len() != 3 || parts.iter().any(|p| p.is_empty()) {
                return Err(invalid(format!(
                    "vary \"{key}\": a key is KIND.SECTION.KEY of a patient profile, e.g. \"knee.body.mass_kg\""
                )));
            }
            d.check()
                .map_err(|m| invalid(format!("vary \"{key}\": {m}")))?;
        }
        let mut correlated: Vec<&str> = Vec::new();
        let mut correlate = Vec::new();
        for c in &f.correlate {
            let [a, b] = &c.keys;
            for k in [a, b] {
                match f.vary.get(k) {
                    None => {
                        return Err(invalid(format!(
                            "correlate \"{k}\": not a varied key; correlate two keys of [vary]"
                        )))
                    }
                    Some(d) if !d.continuous() => {
                        return Err(invalid(format!(
                            "correlate \"{k}\": a correlation joins two continuous distributions (uniform, normal, lognormal)"
                        )))
                    }
                    _ => {}
                }
                if correlated.contains(&k.as_str()) {
                    return Err(invalid(format!(
                        "correlate \"{k}\": a key is in one correlation at most"
                    )));
                }
                correlated.push(k);
            }
            if a == b {
                return Err(invalid(format!(
                    "correlate \"{a}\" with itself: two different keys are accepted"
                )));
            }
            if !(c.rho.is_finite() && c.rho > -1.0 && c.rho < 1.0) {
                return Err(invalid(format!(
                    "correlate {a} and {b}: rho = {}: a correlation strictly between -1 and 1 is accepted",
                    c.rho
                )));
            }
            correlate.push((c.keys.clone(), c.rho));
        }
        let name = f.name.unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "population".into())
        });
        Ok(Population {
            name,
            description: f.description,
            size: f.size,
            seed: f.seed,
            path: path.to_path_buf(),
            bases,
            vary: f.vary,
            correlate,
        })
    }

    /// Patient `k`: a function of the seed and `k` alone.
    pub fn patient(&self, k: u64) -> Patient {
        let root = Rng::fork(self.seed, k).next_u64();
        let stream = |name: &str| Rng::fork(root, key_stream(name));
        // The base profile.
        let total: f64 = self.bases.iter().map(|b| b.1).sum();
        let mut pick = open_uniform(&mut stream("base")) * total;
        let mut base = &self.bases[self.bases.len() - 1].0;
        for (p, w) in &self.bases {
            if pick < *w {
                base = p;
                break;
            }
            pick -= w;
        }
        // Each key's unit draw; a correlated pair's from normal scores.
        let mut u: BTreeMap<&str, f64> = self
            .vary
            .keys()
            .map(|k| (k.as_str(), open_uniform(&mut stream(k))))
            .collect();
        for ([a, b], rho) in &self.correlate {
            let za = stream(a).gauss();
            let zb = rho * za + (1.0 - rho * rho).sqrt() * stream(b).gauss();
            u.insert(a, normal_cdf(za).clamp(1e-300, 1.0 - 1e-16));
            u.insert(b, normal_cdf(zb).clamp(1e-300, 1.0 - 1e-16));
        }
        let mut table = base.table.clone();
        let mut values = Vec::new();
        for (key, d) in &self.vary {
            let draw = u[key.as_str()];
            let value = match d {
                Dist::Fixed { value } => value.clone(),
                Dist::Choice { values, weights } => {
                    let w: Vec<f64> = weights.clone().unwrap_or_else(|| vec![1.0; values.len()]);
                    let mut at = draw * w.iter().sum::<f64>();
                    let mut chosen = &values[values.len() - 1];
                    for (v, wi) in values.iter().zip(&w) {
                        if at < *wi {
                            chosen = v;
                            break;
                        }
                        at -= wi;
                    }
                    chosen.clone()
                }
                _ => toml::Value::Float(d.quantile(draw)),
            };
            set_key(&mut table, key, value.clone());
            values.push((key.clone(), value));
        }
        table.insert(
            "name".into(),
            toml::Value::String(format!("{} #{k}", self.name)),
        );
        table.insert(
            "description".into(),
            toml::Value::String(format!(
                "patient {k} of population {} (seed {}), drawn on {}",
                self.name, self.seed, base.name
            )),
        );
        let profile = PatientProfile {
            name: format!("{} #{k}", self.name),
            description: format!("patient {k} of {}", self.path.display()),
            path: None,
            table,
        };
        Patient {
            index: k,
            seed: Rng::fork(root, key_stream("seed")).next_u64(),
            profile,
            base: base.name.clone(),
            values,
        }
    }
}

/// Set `KIND.SECTION.KEY` in a profile table, making the tables on the way.
fn set_key(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts = key.split('.');
    let (Some(kind), Some(section), Some(name)) = (parts.next(), parts.next(), parts.next()) else {
        return;
    };
    let t = table
        .entry(kind)
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let Some(t) = t.as_table_mut() else { return };
    let s = t
        .entry(section)
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let Some(s) = s.as_table_mut() {
        s.insert(name.to_string(), value);
    }
}

/// Φ, the standard normal distribution function, through erfc:
/// Φ(x) = erfc(−x/√2)/2.
pub fn normal_cdf(x: f64) -> f64 {
    if x == f64::INFINITY {
        return 1.0;
    }
    if x == f64::NEG_INFINITY {
        return 0.0;
    }
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

/// erfc by its Chebyshev fit (Press et al., Numerical Recipes, 2nd ed.,
/// §6.2, `erfcc`): fractional error below 1.2e-7 everywhere.
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * math::exp(poly);
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Φ⁻¹, by P. J. Acklam's rational approximation (relative error below
/// 1.15e-9), for p in (0, 1).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const LOW: f64 = 0.024_25;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < LOW {
        tail((-2.0 * math::ln(p)).sqrt())
    } else if p <= 1.0 - LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * math::ln(1.0 - p)).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trial::stats::spearman;

    fn parse(text: &str) -> Result<Population, PopulationError> {
        Population::parse(text, Path::new("test.toml"))
    }

    fn message(text: &str) -> String {
        match parse(text) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("accepted:\n{text}"),
        }
    }

    const VARIED: &str = r#"
size = 10
seed = 3
[vary]
"knee.body.flexion_end_deg" = { dist = "uniform", min = 40.0, max = 70.0 }
"knee.body.mass_kg" = { dist = "normal", mean = 4.3, sd = 0.6, min = 3.0, max = 6.0 }
"knee.body.end_moment_nm" = { dist = "lognormal", median = 8.0, sigma = 0.5, min = 2.0, max = 40.0 }
"knee.body.gait" = { dist = "choice", values = ["normal", "crouch", "stiff_knee"], weights = [2.0, 1.0, 1.0] }
"knee.body.damping" = { dist = "fixed", value = 0.5 }
"knee.body.com_m" = { dist = "uniform", min = 0.2, max = 0.3 }
[[correlate]]
keys = ["knee.body.mass_kg", "knee.body.com_m"]
rho = 0.5
"#;

    fn float(p: &Patient, key: &str) -> f64 {
        p.values
            .iter()
            .find(|(k, _)| k == key)
            .and_then(|(_, v)| v.as_float())
            .unwrap()
    }

    #[test]
    fn the_normal_functions_match_their_tables() {
        assert!((normal_cdf(1.96) - 0.975_002_104_851_780).abs() < 2e-7);
        assert!((normal_cdf(-1.0) - 0.158_655_253_931_457).abs() < 2e-7);
        assert!((normal_cdf(0.0) - 0.5).abs() < 1e-7);
        assert!((normal_quantile(0.975) - 1.959_963_984_540_054).abs() < 1e-8);
        assert!((normal_quantile(0.001) + 3.090_232_306_167_813).abs() < 1e-8);
        assert!((normal_quantile(0.5)).abs() < 1e-12);
    }

    #[test]
    fn patient_k_depends_on_the_seed_and_k_alone() {
        let a = parse(VARIED).unwrap();
        let bigger = parse(&VARIED.replace("size = 10", "size = 5000")).unwrap();
        for k in [0, 7, 4999] {
            let (x, y) = (a.patient(k), bigger.patient(k));
            assert_eq!(x.values, y.values, "patient {k}");
            assert_eq!(x.seed, y.seed);
            assert_eq!(x.profile.table, y.profile.table);
        }
        assert_ne!(a.patient(1).values, a.patient(2).values);
        assert_ne!(a.patient(1).seed, a.patient(2).seed);
        let other = parse(&VARIED.replace("seed = 3", "seed = 4")).unwrap();
        assert_ne!(a.patient(1).values, other.patient(1).values);
        // One key's stream is its own: a change to another key leaves it be.
        let changed = parse(&VARIED.replace("max = 70.0", "max = 90.0")).unwrap();
        assert_eq!(
            float(&a.patient(5), "knee.body.end_moment_nm"),
            float(&changed.patient(5), "knee.body.end_moment_nm")
        );
        // The values land in the profile, under their sections.
        let p = a.patient(3);
        let body = p.profile.section("knee", "body").unwrap();
        assert_eq!(
            body["flexion_end_deg"].as_float(),
            Some(float(&p, "knee.body.flexion_end_deg"))
        );
        assert_eq!(body["damping"].as_float(), Some(0.5));
    }

    #[test]
    fn draws_follow_their_distributions_bounds_weights_and_correlation() {
        let pop = parse(VARIED).unwrap();
        let n = 4000;
        let ps: Vec<Patient> = (0..n).map(|k| pop.patient(k)).collect();
        let col = |key: &str| ps.iter().map(|p| float(p, key)).collect::<Vec<f64>>();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let flex = col("knee.body.flexion_end_deg");
        assert!(flex.iter().all(|x| (40.0..=70.0).contains(x)));
        assert!((mean(&flex) - 55.0).abs() < 0.6, "{}", mean(&flex));
        let mass = col("knee.body.mass_kg");
        assert!(mass.iter().all(|x| (3.0..=6.0).contains(x)));
        assert!((mean(&mass) - 4.3).abs() < 0.05, "{}", mean(&mass));
        let end = col("knee.body.end_moment_nm");
        assert!(end.iter().all(|x| (2.0..=40.0).contains(x)));
        let mut sorted = end.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        assert!((median - 8.0).abs() < 0.4, "median {median}");
        let normal = ps
            .iter()
            .filter(|p| p.values.iter().any(|(_, v)| v.as_str() == Some("normal")))
            .count();
        assert!((normal as f64 / n as f64 - 0.5).abs() < 0.03, "{normal}");
        // A Gaussian copula of rho: Spearman's rho is (6/π)·asin(rho/2).
        let rs = spearman(&mass, &col("knee.body.com_m")).unwrap();
        let expected = 6.0 / std::f64::consts::PI * math::asin(0.25f64);
        assert!((rs - expected).abs() < 0.04, "{rs} against {expected}");
    }

    #[test]
    fn bad_populations_are_refused_naming_the_key_and_what_is_accepted() {
        let base = "size = 10\nseed = 1\n";
        let cases: &[(&str, &str)] = &[
            ("size = 0\nseed = 1\n", "size = 0: a population of 1 patient or more"),
            ("size = 10\nseed = 1\ncolour = 3\n", "unknown field `colour`"),
            (
                "[vary]\n\"knee.body.mass_kg\" = { dist = \"gauss\", mean = 1.0, sd = 1.0 }\n",
                "unknown variant `gauss`",
            ),
            (
                "[vary]\n\"knee.body.mass_kg\" = { dist = \"uniform\", min = 5.0, max = 3.0 }\n",
                "vary \"knee.body.mass_kg\": the bounds are inverted or empty: min 5 is not below max 3",
            ),
            (
                "[vary]\n\"knee.body.mass_kg\" = { dist = \"normal\", mean = 4.0, sd = 0.0 }\n",
                "sd = 0: a positive standard deviation",
            ),
            (
                "[vary]\n\"knee.body.mass_kg\" = { dist = \"normal\", mean = 4.0, sd = 0.1, min = 9.0, max = 10.0 }\n",
                "the bounds hold",
            ),
            (
                "[vary]\n\"knee.body.mass_kg\" = { dist = \"uniform\", min = 1.0, max = 2.0, mean = 1.5 }\n",
                "unknown field `mean`",
            ),
            (
                "[vary]\n\"mass_kg\" = { dist = \"fixed\", value = 1.0 }\n",
                "vary \"mass_kg\": a key is KIND.SECTION.KEY",
            ),
            (
                "[vary]\n\"knee.body.gait\" = { dist = \"choice\", values = [\"normal\"], weights = [1.0, 2.0] }\n",
                "2 weights for 1 values",
            ),
            (
                "[vary]\n\"knee.body.mass_kg\" = { dist = \"uniform\", min = 1.0, max = 2.0 }\n[[correlate]]\nkeys = [\"knee.body.mass_kg\", \"knee.body.com_m\"]\nrho = 0.5\n",
                "correlate \"knee.body.com_m\": not a varied key",
            ),
            (
                "[vary]\n\"knee.body.mass_kg\" = { dist = \"uniform\", min = 1.0, max = 2.0 }\n\"knee.body.com_m\" = { dist = \"uniform\", min = 0.1, max = 0.2 }\n[[correlate]]\nkeys = [\"knee.body.mass_kg\", \"knee.body.com_m\"]\nrho = 1.0\n",
                "rho = 1: a correlation strictly between -1 and 1",
            ),
        ];
        for (text, want) in cases {
            let text = if text.starts_with("size") {
                text.to_string()
            } else {
                format!("{base}{text}")
            };
            let m = message(&text);
            assert!(m.contains(want), "{m}\n  should say: {want}");
            assert!(m.starts_with("population test.toml: "), "{m}");
        }
        // A base that is not there names it.
        let m = message(&format!("{base}base = \"nowhere.toml\"\n"));
        assert!(
            m.contains("base: cannot read patient profile nowhere.toml"),
            "{m}"
        );
    }
}
