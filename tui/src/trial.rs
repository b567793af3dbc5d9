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

/// `thera trial`'s options.
#[derive(clap::Args, Clone)]
pub struct Args {
    #[command(subcommand)]
    merge: Option<Sub>,
    /// Protocol file (.rhai).
    #[arg(required = true)]
    protocol: Option<PathBuf>,
    /// Population file (TOML): a base profile, a size, a seed, and distributions of profile keys.
    #[arg(long, required = true)]
    population: Option<PathBuf>,
    /// Run patients 0 .. N instead of the population's size.
    #[arg(short = 'n', value_name = "N", value_parser = parse_count)]
    n: Option<u64>,
    /// Worker threads (default: every core).
    #[arg(long, value_name = "J", value_parser = parse_jobs)]
    jobs: Option<usize>,
    /// Protocol parameter override for every patient, name=value (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    sets: Vec<String>,
    /// Run the K-th of N contiguous slices of the patients (K from 0, as a Kubernetes Indexed Job's JOB_COMPLETION_INDEX); `thera trial merge` joins the slices' directories.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    shard: Option<(u64, u64)>,
    /// Keep full recordings (telemetry and events) of these patients, under the trial directory's recordings/.
    #[arg(long, value_enum)]
    keep: Option<Keep>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Directory for trial directories (report.txt, report.json, patients.csv, trial.json, runs.jsonl, worst/).
    #[arg(long, default_value = "trials")]
    out: PathBuf,
    /// Maximum session length of each patient's dry-run, s.
    #[arg(long, default_value_t = 14_400.0, allow_negative_numbers = true, value_parser = crate::parse_duration)]
    max_duration: f64,
}

#[derive(clap::Subcommand, Clone)]
enum Sub {
    /// Merge the directories of a trial's shards (`--shard K/N`) into the report a single run would have given.
    Merge {
        /// The shards' trial directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Directory for the merged trial's directory.
        #[arg(long, default_value = "trials")]
        out: PathBuf,
    },
}

/// Which patients' full recordings `--keep` keeps.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Keep {
    /// The worst patients the report names.
    Worst,
    /// Every patient whose session did not complete.
    Stopped,
    /// Every patient.
    All,
}

/// `-n`: a whole number of patients, 1 or more.
fn parse_count(s: &str) -> Result<u64, String> {
    match s.trim().parse::<u64>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "`{s}`: a whole number of patients, 1 or more, is accepted"
        )),
    }
}

/// `--jobs`: 1 to 1024 threads.
fn parse_jobs(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if (1..=1024).contains(&n) => Ok(n),
        _ => Err(format!("`{s}`: 1 to 1024 threads are accepted")),
    }
}

/// `--shard K/N`: 0 ≤ K < N.
fn parse_shard(s: &str) -> Result<(u64, u64), String> {
    let bad = || format!("`{s}`: K/N with 0 <= K < N is accepted, e.g. 0/4 .. 3/4");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (u64, u64) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || k >= n {
        return Err(bad());
    }
    Ok((k, n))
}

/// `thera trial` and `thera trial merge`.
pub fn main(a: &Args) -> Result<ExitCode> {
    let stop = stop_on_signals()?;
    if let Some(Sub::Merge { dirs, json, out }) = &a.merge {
        return merge(dirs, *json, out);
    }
    let (Some(protocol), Some(population)) = (&a.protocol, &a.population) else {
        anyhow::bail!("a protocol and --population are needed");
    };
    let population = Population::load(population)?;
    let count = a.n.unwrap_or(population.size);
    let jobs = a.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let opts = TrialOptions {
        protocol: protocol.clone(),
        population,
        count,
        shard: a.shard,
        jobs,
        sets: crate::parse_sets(&a.sets)?,
        max_duration_s: a.max_duration,
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    let progress = Progress {
        watch: Stopwatch::start(),
        on: std::io::stderr().is_terminal(),
    };
    // The directory first: a trial whose results could not be written is
    // refused before it runs, not after.
    let dir = trial_dir(&a.out, &opts)?;
    let runs = match trial::run_trial(&opts, &SimRegistry, &stop, &|d, t| progress.show(d, t)) {
        Ok(runs) => runs,
        Err(e) => {
            progress.end();
            // Nothing ran: the directory is still empty.
            let _ = std::fs::remove_dir(&dir);
            if let trial::TrialError::Protocol(e) = e {
                return Err(e.into());
            }
            let _ = writeln!(std::io::stderr(), "error: {e}");
            return Ok(ExitCode::from(exit::SETUP as u8));
        }
    };
    progress.end();
    let range = opts.indices();
    let partial = (runs.len() as u64) < range.end - range.start;
    trial::write_runs(&dir, &opts, &runs, partial)?;
    let report = write_report(&dir, &opts, &runs, partial, a.json)?;
    if let Some(keep) = a.keep {
        let indices: Vec<u64> = match keep {
            Keep::Worst => report.worst.iter().map(|w| w.index).collect(),
            Keep::Stopped => runs
                .iter()
                .filter(|r| r.stopped())
                .map(|r| r.patient.index)
                .collect(),
            Keep::All => runs.iter().map(|r| r.patient.index).collect(),
        };
        let root = dir.join("recordings");
        let kept = trial::record_patients(&opts, &SimRegistry, &indices, &root, &stop)
            .with_context(|| format!("cannot keep the recordings under {}", root.display()))?;
        let _ = writeln!(
            std::io::stderr(),
            "kept       {} recordings under {}",
            kept.len(),
            root.display()
        );
    }
    Ok(exit_code(partial))
}

/// 0 for a trial of every patient asked for, 6 for a partial one.
fn exit_code(partial: bool) -> ExitCode {
    if partial {
        ExitCode::from(exit::STOPPED as u8)
    } else {
        ExitCode::SUCCESS
    }
}

/// `thera trial merge DIRS`.
fn merge(dirs: &[PathBuf], json: bool, out: &Path) -> Result<ExitCode> {
    let (opts, runs, partial) = trial::merge(dirs)?;
    let dir = trial_dir(out, &opts)?;
    trial::write_runs(&dir, &opts, &runs, partial)?;
    write_report(&dir, &opts, &runs, partial, json)?;
    Ok(exit_code(partial))
}

/// Build the report, write it with the CSV into `dir`, print it.
fn write_report(
    dir: &Path,
    opts: &TrialOptions,
    runs: &[trial::PatientRun],
    partial: bool,
    json_out: bool,
) -> Result<TrialReport> {
    let report = TrialReport::build(opts, runs, partial, Some(&dir.join("worst")))
        .with_context(|| format!("cannot write the worst patients under {}", dir.display()))?;
    let text = report.to_text();
    let json = serde_json::to_string_pretty(&report)?;
    let write = |name: &str, body: &str| {
        std::fs::write(dir.join(name), body)
            .with_context(|| format!("cannot write {}", dir.join(name).display()))
    };
    write("report.txt", &text)?;
    write("report.json", &json)?;
    write("patients.csv", &patients_csv(opts, runs))?;
    let mut out = std::io::stdout().lock();
    let _ = if json_out {
        writeln!(out, "{json}")
    } else {
        write!(out, "{text}")
    };
    let _ = out.flush();
    let _ = writeln!(std::io::stderr(), "trial      {}", dir.display());
    Ok(report)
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
        // One locked write a line: the workers report side by side.
        let _ = write!(
            std::io::stderr().lock(),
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

/// A new directory for this trial under `out`.
fn trial_dir(out: &Path, opts: &TrialOptions) -> Result<PathBuf> {
    let stem = |p: &Path| {
        p.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let stamp = thera_engine::clock::dir_stamp(&thera_engine::clock::wall_clock_utc());
    let mut name = format!("{}-{}", stem(&opts.protocol), stem(&opts.population.path));
    // A shard says which it is (`thera trial merge results/*-shard*of8`).
    if let Some((k, n)) = opts.shard {
        name.push_str(&format!("-shard{k}of{n}"));
    }
    thera_engine::record::create_session_dir(out, &name, &stamp)
        .with_context(|| format!("cannot create a trial directory under {}", out.display()))
}

/// Ctrl-C, SIGTERM, SIGHUP: start no more patients, report what finished.
fn stop_on_signals() -> Result<Arc<AtomicBool>> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM, SIGHUP] {
        signal_hook::flag::register(sig, stop.clone())
            .context("cannot install the signal handlers")?;
    }
    Ok(stop)
}
