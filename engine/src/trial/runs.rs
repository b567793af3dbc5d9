//! A trial directory's record of what it ran: `trial.json` (the protocol,
//! the population and the slice of it, with their SHA-256) and
//! `runs.jsonl` (one patient's run per line). `thera trial merge` reads
//! the shards' records back and gives the report a single run would have
//! given: the patients are drawn again from the population (patient k
//! depends on the seed and k alone), their runs are read.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{DeviceRun, Names, PatientRun, Population, TrialOptions};

/// `trial.json`'s format tag.
const FORMAT: &str = "thera-trial/1";

/// A number as a run file holds it: finite numbers as JSON numbers, the
/// others (a metric never measured) as "NaN", "inf" or "-inf", so that a
/// merged CSV reads exactly as a single run's.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Num(f64);

impl Serialize for Num {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() {
            s.serialize_f64(self.0)
        } else {
            s.serialize_str(&format!("{}", self.0))
        }
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Num, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Number(f64),
            Text(String),
        }
        match Raw::deserialize(d)? {
            Raw::Number(x) => Ok(Num(x)),
            Raw::Text(t) => t
                .parse::<f64>()
                .map(Num)
                .map_err(|_| serde::de::Error::custom(format!("`{t}` is not a number"))),
        }
    }
}

/// What a trial directory ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrialFile {
    format: String,
    protocol: PathBuf,
    protocol_sha256: String,
    population: PathBuf,
    population_sha256: String,
    seed: u64,
    /// Patients of the whole trial.
    count: u64,
    /// The slice this directory ran, K of N (none: the whole).
    shard: Option<(u64, u64)>,
    sets: BTreeMap<String, f64>,
    max_duration_s: f64,
    partial: bool,
    version: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DeviceLine {
    name: String,
    metrics: Vec<(String, String, Num)>,
    margins: Vec<(String, String, Num, Num)>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunLine {
    patient: u64,
    outcome: String,
    cause: String,
    detail: String,
    within_limits: bool,
    duration_s: Num,
    devices: Vec<DeviceLine>,
}

/// Why shards cannot be merged.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct MergeError(pub String);

fn sha256_of(path: &Path) -> Result<String, MergeError> {
    let bytes = std::fs::read(path)
        .map_err(|e| MergeError(format!("cannot read {}: {e}", path.display())))?;
    Ok(crate::sha256::hex(&bytes))
}

/// Write `trial.json` and `runs.jsonl` of `runs` into `dir`.
pub fn write_runs(
    dir: &Path,
    opts: &TrialOptions,
    runs: &[PatientRun],
    partial: bool,
) -> Result<(), MergeError> {
    let file = TrialFile {
        format: FORMAT.into(),
        protocol: opts.protocol.clone(),
        protocol_sha256: sha256_of(&opts.protocol)?,
        population: opts.population.path.clone(),
        population_sha256: sha256_of(&opts.population.path)?,
        seed: opts.population.seed,
        count: opts.count,
        shard: opts.shard,
        sets: opts.sets.clone(),
        max_duration_s: opts.max_duration_s,
        partial,
        version: opts.version.clone(),
    };
    let io = |e: std::io::Error| MergeError(format!("cannot write under {}: {e}", dir.display()));
    let json = |e: serde_json::Error| MergeError(e.to_string());
    std::fs::write(
        dir.join("trial.json"),
        serde_json::to_string_pretty(&file).map_err(json)? + "\n",
    )
    .map_err(io)?;
    let mut lines = String::new();
    for r in runs {
        let line = RunLine {
            patient: r.patient.index,
            outcome: r.outcome.to_string(),
            cause: r.cause.to_string(),
            detail: r.detail.to_string(),
            within_limits: r.within_limits,
            duration_s: Num(r.duration_s),
            devices: r
                .devices
                .iter()
                .map(|d| DeviceLine {
                    name: d.name.to_string(),
                    metrics: d
                        .metrics
                        .iter()
                        .map(|(n, u, v)| (n.to_string(), u.to_string(), Num(*v)))
                        .collect(),
                    margins: d
                        .margins
                        .iter()
                        .map(|(c, u, m, p)| (c.to_string(), u.to_string(), Num(*m), Num(*p)))
                        .collect(),
                })
                .collect(),
        };
        let _ = writeln!(lines, "{}", serde_json::to_string(&line).map_err(json)?);
    }
    std::fs::write(dir.join("runs.jsonl"), lines).map_err(io)
}

/// Read the trial directories `dirs` (the shards of one trial, or any
/// set of its slices) back into the options and runs of the whole trial,
/// in patient order, and whether any slice, or the whole, is incomplete.
/// Refused, saying which: directories of different trials, a protocol or
/// population changed since, a patient run twice.
pub fn merge(dirs: &[PathBuf]) -> Result<(TrialOptions, Vec<PatientRun>, bool), MergeError> {
    let mut first: Option<(PathBuf, TrialFile)> = None;
    let mut lines: BTreeMap<u64, (PathBuf, RunLine)> = BTreeMap::new();
    let mut partial = false;
    for dir in dirs {
        let read = |name: &str| {
            std::fs::read_to_string(dir.join(name)).map_err(|e| {
                MergeError(format!(
                    "{}: cannot read {name} ({e}): a trial directory holds trial.json and runs.jsonl",
                    dir.display()
                ))
            })
        };
        let file: TrialFile = serde_json::from_str(&read("trial.json")?)
            .map_err(|e| MergeError(format!("{}/trial.json: {e}", dir.display())))?;
        if file.format != FORMAT {
            return Err(MergeError(format!(
                "{}/trial.json: format `{}`; this thera reads `{FORMAT}`",
                dir.display(),
                file.format
            )));
        }
        match &first {
            None => first = Some((dir.clone(), file.clone())),
            Some((d0, f0)) => {
                let same = |a: &TrialFile, b: &TrialFile| {
                    (
                        &a.protocol_sha256,
                        &a.population_sha256,
                        a.seed,
                        a.count,
                        &a.sets,
                        a.max_duration_s.to_bits(),
                    ) == (
                        &b.protocol_sha256,
                        &b.population_sha256,
                        b.seed,
                        b.count,
                        &b.sets,
                        b.max_duration_s.to_bits(),
                    )
                };
                if !same(f0, &file) {
                    return Err(MergeError(format!(
                        "{} and {} are not slices of one trial: their protocol, population, seed, size, --set or --max-duration differ",
                        d0.display(),
                        dir.display()
                    )));
                }
            }
        }
        partial |= file.partial;
        for (n, text) in read("runs.jsonl")?.lines().enumerate() {
            let line: RunLine = serde_json::from_str(text)
                .map_err(|e| MergeError(format!("{}/runs.jsonl:{}: {e}", dir.display(), n + 1)))?;
            if let Some((other, _)) = lines.get(&line.patient) {
                return Err(MergeError(format!(
                    "patient {} is in {} and in {}: give each slice once",
                    line.patient,
                    other.display(),
                    dir.display()
                )));
            }
            lines.insert(line.patient, (dir.clone(), line));
        }
    }
    let Some((_, file)) = first else {
        return Err(MergeError("no trial directory given".into()));
    };
    for (path, sha, what) in [
        (&file.protocol, &file.protocol_sha256, "protocol"),
        (&file.population, &file.population_sha256, "population"),
    ] {
        if &sha256_of(path)? != sha {
            return Err(MergeError(format!(
                "the {what} {} has changed since the trial ran (its SHA-256 differs): merge with the files the shards ran",
                path.display()
            )));
        }
    }
    let population = Population::load(&file.population).map_err(|e| MergeError(e.to_string()))?;
    if (lines.len() as u64) < file.count {
        partial = true;
    }
    let names = Names::default();
    let runs = lines
        .into_values()
        .map(|(_, l)| PatientRun {
            patient: population.patient(l.patient).drawn(&names),
            outcome: names.get(&l.outcome),
            cause: names.get(&l.cause),
            detail: names.get(&l.detail),
            within_limits: l.within_limits,
            duration_s: l.duration_s.0,
            devices: l
                .devices
                .into_iter()
                .map(|d| DeviceRun {
                    name: names.get(&d.name),
                    metrics: d
                        .metrics
                        .into_iter()
                        .map(|(n, u, v)| (names.get(&n), names.get(&u), v.0))
                        .collect(),
                    margins: d
                        .margins
                        .into_iter()
                        .map(|(c, u, m, p)| (names.get(&c), names.get(&u), m.0, p.0))
                        .collect(),
                })
                .collect(),
        })
        .collect();
    let opts = TrialOptions {
        protocol: file.protocol,
        population,
        count: file.count,
        shard: None,
        jobs: 1,
        sets: file.sets,
        max_duration_s: file.max_duration_s,
        version: file.version,
    };
    Ok((opts, runs, partial))
}
