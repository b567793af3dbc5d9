//! `thera trial`: a protocol dry-run across a population of simulated
//! patients on J threads, with a progress bar on a terminal, and its
//! report — as text or JSON on stdout, and in a trial directory with the
//! report, the per-patient CSV and the worst patients' profiles. The
//! trial itself is the engine's (`thera_engine::trial`); this is its
//! command line.

use std::io::{IsTerminal as _, Write as _};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{Context, Result};
use thera_devices::SimRegistry;
use thera_engine::clock::Stopwatch;
use thera_engine::outcome::exit;
use thera_engine::trial::{self, patients_csv, Population, TrialOptions, TrialReport};

/// What `thera trial` was asked.
pub struct Request<'a> {
    /// The protocol.
    pub protocol: &'a Path,
    /// The population file.
    pub population: &'a Path,
    /// Patients to run (the population's size when none).
    pub n: Option<u64>,
    /// Worker threads (all cores when none).
    pub jobs: Option<usize>,
    /// `--set` overrides.
    pub sets: std::collections::BTreeMap<String, f64>,
    /// Print the report as JSON.
    pub json: bool,
    /// Where trial directories go.
    pub out: &'a Path,
    /// Maximum session length, s.
    pub max_duration_s: f64,
}

/// A progress line on stderr: count, rate, time left (only on a terminal).
struct Progress {
    watch: Stopwatch,
    on: bool,
}

impl Progress {
    fn show(&self, done: u64, total: u64) {
        if !self.on {
            return;
        }
        let t = self.watch.elapsed_s();
        let rate = if t > 0.0 { done as f64 / t } else { 0.0 };
        let left = if rate > 0.0 {
            format!("{:.0} s left", (total - done) as f64 / rate)
        } else {
            "-".into()
        };
        let width = 30;
        let filled = (width as u64 * done / total.max(1)) as usize;
        let _ = write!(
            std::io::stderr(),
            "\r[{}{}] {done}/{total}  {rate:.1} patients/s  {left}   ",
            "#".repeat(filled),
            " ".repeat(width - filled)
        );
    }
    fn end(&self) {
        if self.on {
            let _ = writeln!(std::io::stderr());
        }
    }
}

/// Run the trial and print its report. Exit 0 for a trial run to its end
/// (whatever its patients' outcomes: they are the result), 6 for one
/// stopped by a signal (its report marked partial), 1 or 2 for one that
/// could not start.
pub fn run(r: &Request<'_>, stop: Arc<AtomicBool>) -> Result<ExitCode> {
    let population = Population::load(r.population)?;
    let count = r.n.unwrap_or(population.size);
    let jobs = r.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let opts = TrialOptions {
        protocol: r.protocol.to_path_buf(),
        population,
        count,
        jobs,
        sets: r.sets.clone(),
        max_duration_s: r.max_duration_s,
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    let progress = Progress {
        watch: Stopwatch::start(),
        on: std::io::stderr().is_terminal(),
    };
    let runs = match trial::run_trial(&opts, &SimRegistry, &stop, &|d, t| progress.show(d, t)) {
        Ok(runs) => runs,
        Err(trial::TrialError::Protocol(e)) => return Err(e.into()),
        Err(e) => {
            progress.end();
            let _ = writeln!(std::io::stderr(), "error: {e}");
            return Ok(ExitCode::from(exit::SETUP as u8));
        }
    };
    progress.end();
    let partial = (runs.len() as u64) < count;
    let dir = trial_dir(r.out, &opts)?;
    let report = TrialReport::build(&opts, &runs, partial, Some(&dir.join("worst")))
        .with_context(|| format!("cannot write the worst patients under {}", dir.display()))?;
    let text = report.to_text();
    let json = serde_json::to_string_pretty(&report)?;
    let write = |name: &str, body: &str| {
        std::fs::write(dir.join(name), body)
            .with_context(|| format!("cannot write {}", dir.join(name).display()))
    };
    write("report.txt", &text)?;
    write("report.json", &json)?;
    write("patients.csv", &patients_csv(&opts, &runs))?;
    let mut out = std::io::stdout().lock();
    let _ = if r.json {
        writeln!(out, "{json}")
    } else {
        write!(out, "{text}")
    };
    let _ = writeln!(std::io::stderr(), "trial      {}", dir.display());
    Ok(if partial {
        ExitCode::from(exit::STOPPED as u8)
    } else {
        ExitCode::SUCCESS
    })
}

/// A new directory for this trial under `out`.
fn trial_dir(out: &Path, opts: &TrialOptions) -> Result<PathBuf> {
    let stem = |p: &Path| {
        p.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let stamp: String = thera_engine::clock::wall_clock_utc()
        .chars()
        .filter(|c| c.is_ascii_digit() || *c == 'T')
        .collect();
    let name = format!("{}-{}", stem(&opts.protocol), stem(&opts.population.path));
    thera_engine::record::create_session_dir(out, &name, &stamp)
        .with_context(|| format!("cannot create a trial directory under {}", out.display()))
}

/// Ctrl-C, SIGTERM, SIGHUP: start no more patients, report what finished.
pub fn stop_on_signals() -> Result<Arc<AtomicBool>> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM, SIGHUP] {
        signal_hook::flag::register(sig, stop.clone())
            .context("cannot install the signal handlers")?;
    }
    Ok(stop)
}
