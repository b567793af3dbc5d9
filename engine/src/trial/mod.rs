//! Virtual trials: one protocol dry-run across a population of simulated
//! patients, in parallel, every patient under the full engine and
//! supervisor exactly as `thera dry-run` runs it, and the report of what
//! happened across them — outcomes by cause, each device's metrics and
//! margins to its envelope as distributions, the worst patients with the
//! command that reproduces each, and which patient parameters drive the
//! stops and the margins.
//!
//! | part | what it holds |
//! |------|---------------|
//! | this module | [`run_trial`]: the population checked, then run on J threads; a [`PatientRun`] per patient |
//! | `population` | population files: distributions, correlations, patient k from (seed, k) |
//! | `stats` | five-number spreads, Spearman and rank-biserial correlations |
//! | `report` | the [`TrialReport`] built from the runs, its text, and the per-patient CSV |
//! | `runs` | a trial directory's `trial.json` and `runs.jsonl`, and the merge of shards |

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crate::device::Registry;
use crate::error::SessionError;
use crate::prepare::SessionOptions;
use crate::session::{check_setup, run_session, SessionControls};

pub mod population;
mod report;
mod runs;
pub mod stats;

pub use population::{Dist, Drawn, Patient, Population, PopulationError};
pub use report::{patients_csv, TrialReport, WorstPatient, CONTEXT_OF_USE};
pub use runs::{merge, write_runs, MergeError};

/// What a trial runs.
#[derive(Debug, Clone)]
pub struct TrialOptions {
    /// The protocol file.
    pub protocol: PathBuf,
    /// The population.
    pub population: Population,
    /// Patients of the trial: 0 .. count (the population's size unless `-n`).
    pub count: u64,
    /// The slice of them to run, K of N (K from 0), or all of them.
    pub shard: Option<(u64, u64)>,
    /// Worker threads.
    pub jobs: usize,
    /// `--set` overrides of protocol parameters, for every patient.
    pub sets: BTreeMap<String, f64>,
    /// Maximum session length, s.
    pub max_duration_s: f64,
    /// Version string (the sessions' manifests).
    pub version: String,
}

/// Why a trial could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrialError {
    /// A patient of the population cannot be set up for this protocol (a
    /// varied key the device does not have, a value out of its range, a
    /// device the protocol does not use): nothing ran.
    #[error("population {population}, patient {index}: {source}")]
    Patient {
        /// The population file.
        population: String,
        /// The patient.
        index: u64,
        /// What the session refused.
        source: SessionError,
    },
    /// The protocol itself was refused (the first patient's check).
    #[error(transparent)]
    Protocol(SessionError),
    /// A dry-run could not start (an I/O error setting it up).
    #[error("patient {index}: {source}")]
    Run {
        /// The patient.
        index: u64,
        /// The error.
        source: SessionError,
    },
}

/// A name every patient's results repeat (a device, metric, unit,
/// channel, varied key, cause): one copy shared through [`Names`].
pub type Name = Arc<str>;

/// One copy of each [`Name`] a trial's results hold, so that a trial's
/// memory grows by a patient's numbers, not by its names and profile: peak
/// memory stays nearly flat in the number of patients.
#[derive(Debug, Default)]
pub struct Names(Mutex<BTreeSet<Name>>);

impl Names {
    /// The shared copy of `s`.
    pub fn get(&self, s: &str) -> Name {
        // A panic elsewhere cannot leave the set half-changed: take it.
        let mut set = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(name) = set.get(s) {
            return name.clone();
        }
        let name: Name = Arc::from(s);
        set.insert(name.clone());
        name
    }
}

/// One device's numbers from one patient's run.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceRun {
    /// Session name.
    pub name: Name,
    /// The controller's metrics: (name, unit, value).
    pub metrics: Vec<(Name, Name, f64)>,
    /// Each limited channel's closest approach: (channel, unit, margin,
    /// share of the envelope used, %).
    pub margins: Vec<(Name, Name, f64, f64)>,
}

/// One patient's run, as the report and the CSV use it.
#[derive(Debug, Clone)]
pub struct PatientRun {
    /// The patient (its profile is drawn again where it is written out).
    pub patient: Drawn,
    /// The outcome code (`completed`, `safety_stop`, ...).
    pub outcome: Name,
    /// The cause it is counted under: `completed`; `supervisor stop
    /// SAFE-004 (load_breach)`; `aborted`; `script error`; `time limit`.
    pub cause: Name,
    /// The outcome in words.
    pub detail: Name,
    /// No limit breached and every stop safe in time, as measured.
    pub within_limits: bool,
    /// Session time, s.
    pub duration_s: f64,
    /// Each device's numbers.
    pub devices: Vec<DeviceRun>,
}

impl TrialOptions {
    /// The patients this run takes: the K-th of N contiguous slices of
    /// 0 .. count (slice K: from ⌊K·count/N⌋ up to ⌊(K+1)·count/N⌋), or all.
    pub fn indices(&self) -> std::ops::Range<u64> {
        match self.shard {
            None => 0..self.count,
            Some((k, n)) => {
                let at = |i: u64| (u128::from(i) * u128::from(self.count) / u128::from(n)) as u64;
                at(k)..at(k + 1)
            }
        }
    }
}

impl PatientRun {
    /// The largest share of an envelope any limited channel used, % (100
    /// at an edge).
    pub fn worst_used_pct(&self) -> f64 {
        self.devices
            .iter()
            .flat_map(|d| d.margins.iter().map(|m| m.3))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Stopped before the protocol's end: anything but completed.
    pub fn stopped(&self) -> bool {
        &*self.outcome != "completed"
    }
}

/// The dry-run of one patient, as `thera dry-run --patient P --seed S` runs it.
pub fn session_options(opts: &TrialOptions, p: &Patient) -> SessionOptions {
    let mut o = SessionOptions::new(&opts.protocol);
    o.patient = p.profile.clone();
    o.seed = p.seed;
    o.sets = opts.sets.clone();
    o.max_duration_s = opts.max_duration_s;
    o.out_root = None;
    o.version = opts.version.clone();
    // The trial reads events and measurements, never the telemetry.
    o.record_telemetry = false;
    o
}

/// The cause a run is counted under.
fn cause_of(report: &crate::report::Report) -> String {
    match report.outcome.code {
        "safety_stop" => match &report.first_fault {
            Some(f) => format!("supervisor stop {} ({})", f.requirement, f.code),
            None => "supervisor stop".into(),
        },
        "script_error" | "script_limit" => "script error".into(),
        "session_time_limit" => "time limit".into(),
        other => other.to_string(),
    }
}

/// Check every patient of [`TrialOptions::indices`] against the protocol,
/// then dry-run each on `opts.jobs` threads. `progress` is told each patient
/// done (done, total); a raised `stop` lets the runs under way finish and
/// starts no more (the result then holds what finished). The runs come
/// back in patient order, whatever the threads' timing.
pub fn run_trial(
    opts: &TrialOptions,
    registry: &dyn Registry,
    stop: &AtomicBool,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Vec<PatientRun>, TrialError> {
    let population = opts.population.path.display().to_string();
    let range = opts.indices();
    let indices: Vec<u64> = range.clone().collect();
    // Checked on every thread, each patient's result kept, so that the
    // error reported is the first patient's in order, whatever the timing.
    let never = AtomicBool::new(false);
    let checks = parallel(&indices, opts.jobs, &never, &|_, _| {}, |k| {
        let p = opts.population.patient(k);
        Ok(check_setup(&session_options(opts, &p), registry))
    })?;
    for (k, check) in indices.iter().zip(checks) {
        if let Some(Err(source)) = check {
            return Err(match source {
                e @ (SessionError::Script { .. } | SessionError::BadSet(_))
                    if *k == range.start =>
                {
                    TrialError::Protocol(e)
                }
                source => TrialError::Patient {
                    population: population.clone(),
                    index: *k,
                    source,
                },
            });
        }
    }
    let names = Names::default();
    let runs = parallel(&indices, opts.jobs, stop, progress, |k| {
        run_patient(opts, registry, k, &names)
    })?;
    Ok(runs.into_iter().flatten().collect())
}

/// Dry-run patients `indices` again, each recorded in full under `root` as
/// `thera dry-run --out ROOT` records it: the same runs as the trial's
/// (a dry-run is deterministic), kept (`--keep`). Returns each patient's
/// session directory.
pub fn record_patients(
    opts: &TrialOptions,
    registry: &dyn Registry,
    indices: &[u64],
    root: &std::path::Path,
    stop: &AtomicBool,
) -> Result<Vec<(u64, PathBuf)>, TrialError> {
    let dirs = parallel(indices, opts.jobs, stop, &|_, _| {}, |k| {
        let mut so = session_options(opts, &opts.population.patient(k));
        so.out_root = Some(root.join(format!("patient-{k}")));
        so.record_telemetry = true;
        let r = run_session(&so, registry, &SessionControls::default(), None)
            .map_err(|source| TrialError::Run { index: k, source })?;
        Ok((k, r.recording.unwrap_or_default()))
    })?;
    Ok(dirs.into_iter().flatten().collect())
}

/// `work` for each of `items` on `jobs` threads, the results in the
/// items' order (None for an item not reached: `stop` was raised). The
/// first error stops the rest and is returned.
fn parallel<T: Send>(
    items: &[u64],
    jobs: usize,
    stop: &AtomicBool,
    progress: &(dyn Fn(u64, u64) + Sync),
    work: impl Fn(u64) -> Result<T, TrialError> + Sync,
) -> Result<Vec<Option<T>>, TrialError> {
    let total = items.len() as u64;
    let next = AtomicU64::new(0);
    let done = AtomicU64::new(0);
    let out: Mutex<Vec<Option<T>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    let failure: Mutex<Option<TrialError>> = Mutex::new(None);
    // Set on the first error: the other threads take no more items (the
    // caller's `stop` stays as the caller left it).
    let failed = AtomicBool::new(false);
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| loop {
                if stop.load(Ordering::SeqCst) || failed.load(Ordering::SeqCst) {
                    return;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(&k) = items.get(i as usize) else {
                    return;
                };
                match work(k) {
                    Ok(t) => out.lock().unwrap_or_else(|p| p.into_inner())[i as usize] = Some(t),
                    Err(e) => {
                        failure
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .get_or_insert(e);
                        failed.store(true, Ordering::SeqCst);
                        return;
                    }
                }
                progress(done.fetch_add(1, Ordering::SeqCst) + 1, total);
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    Ok(out.into_inner().unwrap_or_else(|p| p.into_inner()))
}

/// Patient `k`'s dry-run.
fn run_patient(
    opts: &TrialOptions,
    registry: &dyn Registry,
    k: u64,
    names: &Names,
) -> Result<PatientRun, TrialError> {
    let patient = opts.population.patient(k);
    let so = session_options(opts, &patient);
    let r = run_session(&so, registry, &SessionControls::default(), None)
        .map_err(|source| TrialError::Run { index: k, source })?;
    let report = r.report;
    let devices = report
        .devices
        .iter()
        .map(|d| DeviceRun {
            name: names.get(&d.name),
            metrics: d
                .metrics
                .iter()
                .map(|m| (names.get(m.name), names.get(m.unit), m.value))
                .collect(),
            margins: d
                .limits
                .iter()
                .map(|l| {
                    (
                        names.get(&l.channel),
                        names.get(&l.unit),
                        l.margin,
                        l.used_pct,
                    )
                })
                .collect(),
        })
        .collect();
    Ok(PatientRun {
        cause: names.get(&cause_of(&report)),
        outcome: names.get(report.outcome.code),
        detail: names.get(&report.outcome.detail),
        within_limits: report.verdict.within_limits,
        duration_s: report.duration_s,
        devices,
        patient: patient.drawn(names),
    })
}
