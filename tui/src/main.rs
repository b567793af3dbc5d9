//! `thera`: the command line of the Thera rehabilitation runtime. It wires
//! the engine to the device registry: dry-runs protocols in virtual time,
//! checks them, lists the device kinds and the script API, and runs sessions
//! in real time under the live monitor (`monitor/`), or headless with a
//! status line; Space/Esc in the monitor, Ctrl-C, SIGTERM, SIGHUP or SIGQUIT is a protective
//! stop.

// The argument structs' doc comments are clap's help texts, written as the
// terminal shows them: their brackets are option syntax (`PORT[@SERIAL_RATE]`,
// `[default: ...]`), not links to items.
#![allow(rustdoc::broken_intra_doc_links)]

mod catalog;
mod doctor;
mod drive_sim;
mod fault_reset;
mod history;
mod monitor;
mod starter;
mod trial;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

// Output is best effort: a closed stdout or stderr (a pipe to `head`, a
// terminal gone) must never end a session or a report with a panic, so
// these write and ignore the error where println! and eprintln! would
// panic.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}
macro_rules! say_raw {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($arg)*);
    }};
}
/// One line to stderr, best effort, with control characters escaped (it
/// may carry a script's text: an error message, a source line).
macro_rules! warn {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let text = format!($($arg)*);
        let _ = writeln!(std::io::stderr(), "{}", thera_engine::report::terminal_safe(&text));
    }};
}

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use thera_devices::SimRegistry;
use thera_engine::clock::{ClockKind, Stopwatch};
use thera_engine::control::Snapshot;
use thera_engine::device::Registry;
use thera_engine::error::SessionError;
use thera_engine::outcome::exit;
use thera_engine::patient::PatientProfile;
use thera_engine::prepare::{prepare, Preflight, SessionOptions};
use thera_engine::report::Report;
use thera_engine::rig::Rig;
use thera_engine::session::{run_session, Observer, SessionControls};

const TRIAL_EXIT_CODES: &str = "Exit codes:
  0  the trial ran every patient (whatever their outcomes: they are its result)
  1  usage, file or setup error: a bad population file, or a patient of it the protocol's
     devices refuse (a key they do not have, a value out of range): nothing ran
  2  protocol rejected before any motion (syntax error, unknown device or parameter, bad --set)
  6  stopped by a signal (Ctrl-C, SIGTERM, SIGHUP): the report is of the patients that
     finished, marked partial; for `thera trial merge`, slices that do not cover the trial";

const EXIT_CODES: &str = "Exit codes:
  0  completed: the protocol ran to its end and every device reached its safe state
  1  usage, file or setup error (bad option, unreadable file, bad patient profile): nothing ran
  2  protocol rejected before any motion (syntax error, unknown device or parameter, bad --set),
     or `run` refused by its pre-flight dry-run
  3  protective stop by the safety supervisor (envelope breach, sensor fault, ...)
  4  the protocol called abort()
  5  script error or sandbox limit during the session
  6  stopped by the operator or a signal (Ctrl-C, SIGTERM, SIGHUP, SIGQUIT)
  7  the session reached its maximum length (--max-duration)
  8  a session thread was lost: the monitor, the script, the control thread (a panic,
     caught: its protective stop ran on it, the panic is in the manifest), or the recorder
     (it could not write the recording: a full disk, a file size limit; or, in real time,
     fell behind)
  9  stop not safe in time: a device's protective stop did not reach its measured safe
     state within its bound, whatever began the stop (the protocol's end included);
     `check` and the pre-flight of `run` refuse such a protocol";

#[derive(Parser)]
#[command(
    name = "thera",
    version,
    about = "Run rehabilitation-robot protocols written in Rhai, on simulated or real devices",
    after_help = EXIT_CODES
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a session in real time, under the live monitor: on simulated devices, or on the plants a rig file (--rig) gives them.
    #[command(after_help = EXIT_CODES)]
    Run {
        #[command(flatten)]
        common: Common,
        /// Plain status line on stderr instead of the live monitor (for scripts and CI).
        #[arg(long)]
        headless: bool,
        /// Skip the pre-flight dry-run (recorded in the manifest).
        #[arg(long)]
        skip_preflight: bool,
        /// Do not ask the OS for SCHED_FIFO, mlockall and core pinning.
        #[arg(long)]
        no_rt: bool,
        /// Put every CANopen device of the rig on this bus (bring-up and
        /// tests): loopback, socketcan:IFACE, slcan:PORT[@SERIAL_RATE].
        #[arg(long, value_name = "BUS", requires = "rig")]
        bus: Option<String>,
    },
    /// Run in virtual time against simulated devices and patient (through the CANopen path where a loopback rig says so); print the report.
    #[command(name = "dry-run", after_help = EXIT_CODES)]
    DryRun {
        #[command(flatten)]
        common: Common,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Dry-run a protocol across a population of simulated patients, in parallel: outcomes by cause, each device's metrics and margins as distributions, the worst patients with the command that reproduces each, and which patient parameters drive the stops and margins.
    #[command(after_help = TRIAL_EXIT_CODES, args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
    Trial(trial::Args),
    /// Parse, validate names and parameters, and dry-run with the patient (default patient unless --patient).
    #[command(after_help = EXIT_CODES)]
    Check {
        /// Protocol files.
        #[arg(required = true)]
        protocols: Vec<PathBuf>,
        /// Patient profile (TOML).
        #[arg(long)]
        patient: Option<PathBuf>,
        /// Protocol parameter override, name=value (repeatable).
        #[arg(long = "set", value_name = "NAME=VALUE")]
        sets: Vec<String>,
        /// Rig file (TOML): checked against each protocol, which is then
        /// dry-run through it.
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Seed of the simulated patient (0 ..= 18446744073709551615), as
        /// `run` would take it: check judges the session its pre-flight would.
        #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = parse_seed)]
        seed: u64,
        /// Maximum session length, s (a positive number), as `run` would take it.
        #[arg(long, default_value_t = 14_400.0, allow_negative_numbers = true, value_parser = parse_duration)]
        max_duration: f64,
        /// Fail (exit 2) on any lint warning, not only on errors (for CI).
        #[arg(long)]
        deny_warnings: bool,
    },
    /// Serve one device of a rig as simulated CANopen nodes (CiA 402 drives, CiA 401 I/O) on a real transport, with the simulated patient behind them and faults injected, for a `thera run --rig` in another process.
    #[command(name = "drive-sim")]
    DriveSim {
        /// Rig file (TOML) describing the device's nodes.
        #[arg(long)]
        rig: PathBuf,
        /// The device kind of the rig to serve (knee, balance, ankle, moonwalker).
        #[arg(long)]
        device: String,
        /// The bus to serve: slcan:pty opens a pseudo-terminal and prints the path a host opens.
        #[arg(long, value_name = "BUS", default_value = "slcan:pty")]
        bus: String,
        /// Patient profile (TOML) behind the drives; the default patient otherwise.
        #[arg(long)]
        patient: Option<PathBuf>,
        /// Seed of the simulated patient: a session's --seed plus the device's place among its devices (0 for the first).
        #[arg(long, default_value_t = 1, value_parser = parse_seed)]
        seed: u64,
        /// The session's control rate, Hz (its SYNC rate: each SYNC moves the body 1/rate s): the fastest rate of the protocol's devices (`thera devices`); the served kind's own rate when not given.
        #[arg(long, value_name = "HZ", allow_negative_numbers = true, value_parser = parse_rate)]
        rate: Option<f64>,
        /// A fault to inject, NODE:FAULT (repeatable): heartbeat-stop@T, emcy@T:CODE, fault@T[:CODE], freeze-encoder@T, refuse-enable, drop=SHARE (T in s of SYNCs served).
        #[arg(long = "fault", value_name = "NODE:FAULT", value_parser = drive_sim::parse_fault)]
        faults: Vec<(u8, thera_canopen::drive_sim::Fault)>,
        /// Do not ask the OS for SCHED_FIFO, mlockall and core pinning.
        #[arg(long)]
        no_rt: bool,
        /// Serve host after host (a session, `thera fault-reset`, the next session) until Ctrl-C or SIGTERM, instead of ending when the first host closes the channel.
        #[arg(long)]
        until_signal: bool,
    },
    /// Reset the faults of a rig device's drives on their real bus (the operator's explicit action after a drive fault; a session never resets one).
    #[command(name = "fault-reset")]
    FaultReset {
        /// Rig file (TOML).
        #[arg(long)]
        rig: PathBuf,
        /// The device kind of the rig whose drives to reset.
        #[arg(long)]
        device: String,
        /// Reach the drives on this bus instead of the rig's: socketcan:IFACE, slcan:PORT[@SERIAL_RATE].
        #[arg(long, value_name = "BUS")]
        bus: Option<String>,
    },
    /// The device kinds: modes, parameters, telemetry, units, limits.
    Devices {
        /// As JSON.
        #[arg(long)]
        json: bool,
        /// Also how the devices of this rig file are held: per drive its
        /// declared hold, its end state and what it does without the
        /// master, and whether a gravity-loaded device is accepted on a
        /// real bus.
        #[arg(long, value_name = "FILE")]
        rig: Option<PathBuf>,
    },
    /// The script API reference: as text; as Markdown (--markdown); or as Rhai definition files for an editor's language server (--definitions DIR).
    Api {
        /// Write the API as Rhai definition files (`.d.rhai`) into DIR, for the Rhai language server (completion and hover docs).
        #[arg(long, value_name = "DIR", conflicts_with = "markdown")]
        definitions: Option<PathBuf>,
        /// Print the API as Markdown (docs/api.md is this).
        #[arg(long)]
        markdown: bool,
    },
    /// A patient's sessions, from the session index, with each assessment session by session (`thera history PATIENT`); `thera history import DIR...` indexes recordings made before or elsewhere.
    #[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
    History(history::Args),
    /// The session page of a recording: one self-contained HTML file, for a browser or A4 print — the protocol, patient, devices and outcome; the phases; each device's monitor channels plotted against time with the envelope, phases, marks, safety events, clamps and operator changes; the device summaries; the parameters and every change, with who made it.
    Report {
        /// The session's recording directory (under sessions/ by default).
        session: PathBuf,
        /// Where to write the page [default: SESSION/report.html].
        #[arg(long, value_name = "FILE")]
        html: Option<PathBuf>,
    },
    /// Write a starter protocol for a device kind (knee, balance, moonwalker, ankle): a description, parameters with ranges and units, narrowed limits, phases, and comments that explain each line. It passes `thera check` and dry-runs clean with the kind's shipped patients. FILE must not exist.
    New {
        /// The device kind.
        kind: String,
        /// The protocol file to write (never overwritten).
        file: PathBuf,
    },
    /// Replay a recording in the live monitor's views: play and pause, speed x0.5 to x32, seek by time, by phase and by event; the same charts, phases and event log as during the session.
    Replay {
        /// The session's recording directory (under sessions/ by default).
        session: PathBuf,
        /// Speed to start at, x real time: 0.5, 1, 2, 4, 8, 16 or 32.
        #[arg(long, value_name = "X", default_value_t = 1.0, value_parser = parse_speed)]
        speed: f64,
    },
    /// Check what this host gives a real-time control loop (preemption, SCHED_FIFO, locked memory, CPU governor, isolated CPUs, SMT, virtualisation), each with its fix, then probe its wake-up lateness; a verdict.
    Doctor {
        /// Length of the wake-up probe, s (0: no probe).
        #[arg(long, value_name = "SECONDS", default_value_t = 10.0, allow_negative_numbers = true, value_parser = parse_probe_s)]
        probe_s: f64,
        /// The probe's rate, Hz (the control loops' is 1000).
        #[arg(long, value_name = "HZ", default_value_t = 1000.0, allow_negative_numbers = true, value_parser = parse_rate)]
        rate: f64,
        /// As JSON.
        #[arg(long)]
        json: bool,
    },
}

/// `thera api`: the script API as text, as Markdown, or as definition files.
fn api(definitions: Option<&std::path::Path>, markdown: bool) -> Result<ExitCode> {
    use thera_engine::script::reference;
    let kinds = SimRegistry.kinds();
    if let Some(dir) = definitions {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot make {}", dir.display()))?;
        for (name, text) in reference::definitions(&kinds) {
            let path = dir.join(&name);
            std::fs::write(&path, text)
                .with_context(|| format!("cannot write {}", path.display()))?;
            warn!("wrote {}", path.display());
        }
    } else if markdown {
        say_raw!("{}", reference::markdown(&kinds));
    } else {
        say_raw!("{}", catalog::api_text(&kinds));
    }
    Ok(ExitCode::SUCCESS)
}

/// `--speed` of a replay: one of [`monitor::replay::SPEEDS`].
fn parse_speed(s: &str) -> Result<f64, String> {
    let speeds = monitor::replay::SPEEDS;
    let x: f64 = s
        .trim_start_matches('x')
        .parse()
        .map_err(|_| format!("`{s}` is not a number; the speeds are 0.5, 1, 2, 4, 8, 16 and 32"))?;
    if speeds.contains(&x) {
        Ok(x)
    } else {
        Err(format!(
            "{s} is not a replay speed; the speeds are 0.5, 1, 2, 4, 8, 16 and 32"
        ))
    }
}

/// `thera replay`: a recording in the monitor's views, on this terminal.
fn replay(dir: &std::path::Path, speed: f64) -> Result<ExitCode> {
    use std::io::IsTerminal;
    let kinds = SimRegistry.kinds();
    let spec_of = |kind: &str| kinds.iter().map(|k| k.spec()).find(|s| s.kind == kind);
    // Read first: a recording that cannot be played says so on a plain
    // terminal, before the screen is taken over.
    let player = monitor::replay::open(dir, &spec_of, speed)?;
    if !(std::io::stdout().is_terminal() && std::io::stdin().is_terminal()) {
        warn!(
            "error: a replay needs a terminal (stdin and stdout); `thera report {}` writes the session's page instead",
            dir.display()
        );
        return Ok(ExitCode::from(exit::SETUP as u8));
    }
    monitor::play(player)?;
    Ok(ExitCode::SUCCESS)
}

/// `--probe-s`: 0 to 600 s.
fn parse_probe_s(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=600.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}`: a probe of 0 to 600 s is accepted")),
    }
}

/// `--rate` (`doctor`'s probe, `drive-sim`'s SYNC): 10 to 10000 Hz.
fn parse_rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (10.0..=10_000.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}`: a rate of 10 to 10000 Hz is accepted")),
    }
}

#[derive(Args, Clone)]
struct Common {
    /// Protocol file (.rhai).
    protocol: PathBuf,
    /// Patient profile (TOML); the built-in default patient otherwise.
    #[arg(long)]
    patient: Option<PathBuf>,
    /// Protocol parameter override, name=value (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    sets: Vec<String>,
    /// Seed of the simulated patient (0 ..= 18446744073709551615).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = parse_seed)]
    seed: u64,
    /// Directory for session recordings.
    #[arg(long, default_value = "sessions")]
    out: PathBuf,
    /// Record telemetry at the full control rate (default 100 Hz).
    #[arg(long)]
    full_rate: bool,
    /// Maximum session length, s (a positive number).
    #[arg(long, default_value_t = 14_400.0, allow_negative_numbers = true, value_parser = parse_duration)]
    max_duration: f64,
    /// Rig file (TOML): each device's plant, simulated or CANopen drives
    /// (every device simulated without one).
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Also write the session page (as `thera report` makes it) to this HTML file.
    #[arg(long, value_name = "FILE")]
    html: Option<PathBuf>,
    /// The session index the session is added to at its end [default: OUT/thera.db].
    #[arg(long, value_name = "FILE")]
    db: Option<PathBuf>,
}

/// `--seed`: a whole number, said so when it is not.
fn parse_seed(s: &str) -> Result<u64, String> {
    s.trim()
        .parse()
        .map_err(|_| format!("expected a whole number from 0 to {}", u64::MAX))
}

/// `--max-duration`: a positive, finite number of seconds.
pub(crate) fn parse_duration(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err("expected a positive number of seconds, e.g. 600".to_string()),
    }
}

/// The `--set NAME=VALUE` options, each a finite number, each name once. A
/// `--set` that cannot be used rejects the protocol before any motion
/// (exit 2, as a value the protocol itself refuses does).
pub(crate) fn parse_sets(sets: &[String]) -> Result<BTreeMap<String, f64>, SessionError> {
    let mut out = BTreeMap::new();
    for s in sets {
        let (k, v) = s.split_once('=').ok_or_else(|| {
            SessionError::BadSet(format!(
                "--set {s}: expected NAME=VALUE, e.g. --set hold_s=30"
            ))
        })?;
        let x: f64 = v
            .trim()
            .parse()
            .map_err(|_| SessionError::BadSet(format!("--set {s}: `{v}` is not a number")))?;
        if !x.is_finite() {
            return Err(SessionError::BadSet(format!(
                "--set {s}: the value must be finite"
            )));
        }
        if let Some(before) = out.insert(k.trim().to_string(), x) {
            return Err(SessionError::BadSet(format!(
                "--set {}: given twice ({before} and {x}); give each parameter once",
                k.trim()
            )));
        }
    }
    Ok(out)
}

fn options(c: &Common) -> Result<SessionOptions> {
    let mut o = SessionOptions::new(&c.protocol);
    if let Some(p) = &c.patient {
        o.patient = PatientProfile::load(p)?;
    }
    o.sets = parse_sets(&c.sets)?;
    o.seed = c.seed;
    o.out_root = Some(c.out.clone());
    o.full_rate_telemetry = c.full_rate;
    o.max_duration_s = c.max_duration;
    o.version = env!("CARGO_PKG_VERSION").to_string();
    if let Some(r) = &c.rig {
        o.rig = Some(Rig::load(r)?);
    }
    Ok(o)
}

/// Print a pre-motion error the way compilers do: file:line:col, the line, a caret.
fn print_session_error(e: &SessionError) -> u8 {
    match e {
        SessionError::Script {
            path,
            line,
            column,
            message,
            source_line,
        } => {
            warn!("{path}:{line}:{column}: error: {message}");
            print_source_caret(*line, *column, source_line);
            warn!("nothing was moved: the protocol was rejected before the session started");
            exit::REJECTED as u8
        }
        SessionError::BadSet(m) => {
            warn!("error: {m}");
            warn!("nothing was moved: the protocol was rejected before the session started");
            exit::REJECTED as u8
        }
        // Setup, Io, the patient profile, a device that could not be built,
        // and any kind a later engine adds: nothing ran.
        _ => {
            warn!("error: {}", with_sources(e));
            exit::SETUP as u8
        }
    }
}

/// An error and its sources, each said once (a message that already
/// quotes its source does not repeat it).
fn with_sources(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let t = s.to_string();
        if !text.contains(&t) {
            text = format!("{text}: {t}");
        }
        source = s.source();
    }
    text
}

fn print_source_caret(line: usize, column: usize, source_line: &str) {
    if line == 0 || source_line.is_empty() {
        return;
    }
    let w = line.to_string().len();
    warn!("{:w$} |", "");
    warn!("{line} | {source_line}");
    warn!("{:w$} | {}^", "", " ".repeat(column.saturating_sub(1)));
}

/// A runtime script error, shown with its source line.
fn print_runtime_error(report: &Report, protocol: &std::path::Path) {
    if report.outcome.code == "recording_failed" {
        warn!(
            "error: {}; the session was stopped (protective stop) rather than run on unrecorded",
            report.outcome.detail
        );
    }
    if let Some((line, col, msg)) = &report.script_error {
        let src = std::fs::read_to_string(protocol).unwrap_or_default();
        let text = src.lines().nth(line.saturating_sub(1)).unwrap_or("");
        warn!("{}:{line}:{col}: error: {msg}", protocol.display());
        print_source_caret(*line, *col, text);
    }
}

fn stop_flag_on_signals(controls: &SessionControls) -> Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGQUIT, SIGTERM};
    // A closed terminal (SIGHUP) and Ctrl-\ (SIGQUIT) stop the session like
    // Ctrl-C and SIGTERM: a protective stop, recorded with the signal.
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP, SIGQUIT])
        .context("cannot install the SIGINT/SIGTERM/SIGHUP/SIGQUIT handlers")?;
    let c = controls.clone();
    std::thread::Builder::new()
        .name("thera-signals".into())
        .spawn(move || {
            for sig in signals.forever() {
                c.request_stop(sig);
            }
        })
        .context("cannot start the signal thread")?;
    Ok(())
}

/// Write the session page of the recording `dir` to `file`, and say where.
fn write_page(dir: &std::path::Path, file: &std::path::Path) -> Result<()> {
    let kinds = SimRegistry.kinds();
    let spec_of = |kind: &str| kinds.iter().map(|k| k.spec()).find(|s| s.kind == kind);
    let page = thera_engine::report::html::session_page(dir, &spec_of)?;
    std::fs::write(file, page)
        .with_context(|| format!("cannot write the session page {}", file.display()))?;
    warn!("page       {}", file.display());
    Ok(())
}

/// After a session: say what could not be written, add it to the session
/// index, and write its page if `--html` asked for one. None of these can
/// change how the session ended or its exit code: a failure is a warning.
fn after_session(r: &thera_engine::session::SessionResult, common: &Common) {
    for w in &r.warnings {
        warn!("warning: {w}");
    }
    // The session index: the recording is complete without it, and an
    // import adds what could not be added now.
    if let Some(dir) = &r.report.recording {
        let db = common
            .db
            .clone()
            .unwrap_or_else(|| common.out.join("thera.db"));
        if let Err(e) = history::add_session(&db, dir) {
            warn!(
                "warning: the session was not added to the index {} ({e:#}); `thera history import {}` adds it",
                db.display(),
                dir.display()
            );
        }
    }
    if let Some(file) = &common.html {
        match &r.report.recording {
            Some(dir) => {
                if let Err(e) = write_page(dir, file) {
                    warn!(
                        "warning: no session page was written ({e:#}); `thera report {}` makes it from the recording",
                        dir.display()
                    );
                }
            }
            None => warn!(
                "warning: no recording was kept, so no page was written to {}",
                file.display()
            ),
        }
    }
}

fn dry_run(common: &Common, json: bool) -> Result<ExitCode> {
    let opts = options(common)?;
    let controls = SessionControls::default();
    stop_flag_on_signals(&controls)?;
    let r = match run_session(&opts, &SimRegistry, &controls, None) {
        Ok(r) => r,
        Err(e) => return Ok(ExitCode::from(print_session_error(&e))),
    };
    if json {
        say!("{}", serde_json::to_string_pretty(&r.report)?);
    } else {
        say_raw!("{}", r.report.to_text());
    }
    print_runtime_error(&r.report, &opts.protocol_path);
    after_session(&r, common);
    Ok(ExitCode::from(r.report.outcome.exit_code as u8))
}

fn check(
    protocols: &[PathBuf],
    patient: &Option<PathBuf>,
    sets: &[String],
    rig: &Option<PathBuf>,
    (seed, max_duration_s): (u64, f64),
    deny_warnings: bool,
) -> Result<ExitCode> {
    let sets = parse_sets(sets)?;
    let patient = match patient {
        Some(p) => PatientProfile::load(p)?,
        None => PatientProfile::default_patient(),
    };
    let rig = match rig {
        Some(r) => Some(Rig::load(r)?),
        None => None,
    };
    // Each protocol is prepared first, so that a `--set` no protocol
    // declares is refused before any of them is dry-run.
    let mut worst = 0;
    let mut prepared = Vec::new();
    for p in protocols {
        let mut o = SessionOptions::new(p);
        o.patient = patient.clone();
        o.rig = rig.clone();
        o.seed = seed;
        o.max_duration_s = max_duration_s;
        match prepare(&o, &SimRegistry) {
            Ok(prep) => prepared.push((o, prep)),
            Err(e) => worst = worst.max(print_session_error(&e)),
        }
    }
    if worst == 0 {
        if let Some(name) = sets
            .keys()
            .find(|k| !prepared.iter().any(|(_, d)| d.declared_params.contains(k)))
        {
            let declared: std::collections::BTreeSet<&String> = prepared
                .iter()
                .flat_map(|(_, d)| d.declared_params.iter())
                .collect();
            let declared: Vec<&str> = declared.into_iter().map(String::as_str).collect();
            let e = SessionError::BadSet(format!(
                "--set {name}: no protocol checked declares a parameter `{name}`; they declare: {}",
                if declared.is_empty() {
                    "none".to_string()
                } else {
                    declared.join(", ")
                }
            ));
            return Ok(ExitCode::from(print_session_error(&e)));
        }
    }
    for (mut o, prep) in prepared {
        let p = o.protocol_path.clone();
        let p = &p;
        // Only the parameters a protocol declares apply to it.
        o.sets = sets
            .iter()
            .filter(|(k, _)| prep.declared_params.contains(k))
            .map(|(k, v)| (k.clone(), *v))
            .collect();
        o.out_root = None;
        o.version = env!("CARGO_PKG_VERSION").to_string();
        let run = run_session(&o, &SimRegistry, &SessionControls::default(), None);
        if let Some(rig) = &o.rig {
            print_rig_layout(rig, &prep);
        }
        let duration = run.as_ref().ok().map(|r| r.report.duration_s);
        let (errors, warnings) = print_lints(&o, &prep, duration);
        if errors > 0 || (deny_warnings && warnings > 0) {
            worst = worst.max(exit::REJECTED as u8);
        }
        if errors + warnings > 0 {
            warn!(
                "{}: {errors} lint error(s), {warnings} warning(s){}",
                p.display(),
                if deny_warnings && warnings > 0 {
                    " (warnings denied by --deny-warnings)"
                } else {
                    ""
                }
            );
        }
        match run {
            Ok(r) => {
                let out = &r.report.outcome;
                let safety = r
                    .report
                    .safety
                    .iter()
                    .filter(|s| s.kind == "safety" || s.kind == "clamped")
                    .count();
                say!(
                    "{}: {} ({:.1} s simulated, {} phases, {} safety/clamp events) — {}",
                    p.display(),
                    if out.exit_code == 0 { "ok" } else { "FAILED" },
                    r.report.duration_s,
                    r.report.phases.len(),
                    safety,
                    out.detail
                );
                for ph in &r.report.phases {
                    say!(
                        "  phase {:<24} {:>8.1} s  {:>8.1} s  {}",
                        ph.name,
                        ph.start_s,
                        ph.duration_s,
                        ph.status
                    );
                }
                print_runtime_error(&r.report, p);
                worst = worst.max(out.exit_code as u8);
            }
            Err(e) => worst = worst.max(print_session_error(&e)),
        }
    }
    Ok(ExitCode::from(worst))
}

/// Print the lints of a prepared protocol, each with its place, source
/// line and caret, and how to fix it; (errors, warnings).
fn print_lints(
    o: &SessionOptions,
    prep: &thera_engine::prepare::Prepared,
    duration_s: Option<f64>,
) -> (usize, usize) {
    use thera_engine::script::lint;
    let mut patient_limits = Vec::new();
    for (_, k) in &prep.devices {
        let kind = k.spec().kind;
        for (ch, lo, hi) in o.patient.limits(kind).unwrap_or_default() {
            patient_limits.push((kind.to_string(), ch, lo, hi));
        }
    }
    let findings = lint::lint(&lint::LintInput {
        source: &prep.source,
        ast: &prep.ast,
        devices: &prep.devices,
        patient_limits: &patient_limits,
        sets: &o.sets,
        duration_s,
    });
    let lines: Vec<&str> = prep.source.lines().collect();
    let mut counts = (0, 0);
    for f in &findings {
        warn!(
            "{}:{}:{}: {}[{}]: {}",
            o.protocol_path.display(),
            f.line,
            f.column,
            if f.error { "error" } else { "warning" },
            f.code,
            thera_engine::report::terminal_safe(&f.message)
        );
        let source_line = f.line.checked_sub(1).and_then(|i| lines.get(i)).copied();
        print_source_caret(
            f.line,
            f.column,
            &thera_engine::report::terminal_safe(source_line.unwrap_or("")),
        );
        warn!(
            "  = help: {} (or `// thera: allow({})` on the line above)",
            f.help, f.code
        );
        if f.error {
            counts.0 += 1;
        } else {
            counts.1 += 1;
        }
    }
    counts
}

fn status_line(s: &Snapshot, registry: &SimRegistry, names: &[(String, String)]) -> String {
    let mut line = format!("t={:>8.2} s", s.t);
    for (i, (name, kind)) in names.iter().enumerate().take(s.n) {
        let Some(k) = registry.kind(kind) else {
            continue;
        };
        let spec = k.spec();
        let d = &s.devices[i];
        line += &format!("  {name} [{}]", spec.modes[d.mode].name);
        for c in spec.channels.iter().take(3) {
            if let Some(ci) = spec.channel_index(c.name) {
                line += &format!(" {}={:.2} {}", c.name, d.telemetry[ci], c.unit);
            }
        }
    }
    if let Some(c) = s.stop {
        line += &format!("  STOPPING ({})", c.code());
    }
    line
}

fn run(
    common: &Common,
    headless: bool,
    skip_preflight: bool,
    no_rt: bool,
    bus: Option<&str>,
) -> Result<ExitCode> {
    use std::io::IsTerminal;
    let tty = std::io::stdout().is_terminal() && std::io::stdin().is_terminal();
    if !headless && !tty {
        warn!(
            "error: the live monitor needs a terminal (stdin and stdout); use `thera run --headless` for scripts and CI"
        );
        return Ok(ExitCode::from(exit::SETUP as u8));
    }
    let mut opts = options(common)?;
    if let (Some(spec), Some(rig)) = (bus, opts.rig.as_mut()) {
        rig.override_bus(spec)?;
    }
    let prepared = match prepare(&opts, &SimRegistry) {
        Ok(p) => p,
        Err(e) => return Ok(ExitCode::from(print_session_error(&e))),
    };
    // The signal handlers are in place before the pre-flight: a signal
    // during it stops it (exit 6), and the session does not start.
    let controls = SessionControls::default();
    stop_flag_on_signals(&controls)?;
    // Pre-flight: the same protocol, patient and parameters in virtual time.
    let mut plan = Vec::new();
    let mut expected_s = None;
    if skip_preflight {
        warn!("warning: pre-flight dry-run skipped (--skip-preflight); recorded in the manifest");
        opts.preflight = Some(Preflight::skipped("--skip-preflight"));
    } else {
        let mut pre = opts.clone();
        pre.out_root = None;
        match run_session(&pre, &SimRegistry, &controls, None) {
            Ok(r) if controls.stop.load(std::sync::atomic::Ordering::SeqCst) => {
                warn!(
                    "pre-flight dry-run {}: the session did not start, nothing was moved",
                    r.report.outcome.detail
                );
                return Ok(ExitCode::from(exit::STOPPED as u8));
            }
            Ok(r) if r.report.outcome.exit_code == 0 => {
                plan = r
                    .report
                    .phases
                    .iter()
                    .map(|p| monitor::app::PlannedPhase {
                        name: p.name.clone(),
                        start_s: p.start_s,
                        duration_s: p.duration_s,
                    })
                    .collect();
                expected_s = Some(r.report.duration_s);
                warn!(
                    "pre-flight dry-run: ok ({:.1} s simulated)",
                    r.report.duration_s
                );
                opts.preflight = Some(Preflight::ran(
                    r.report.outcome.clone(),
                    r.report.duration_s,
                ));
            }
            Ok(r) => {
                warn!(
                    "pre-flight dry-run refused the session: {} — {}",
                    r.report.outcome.code, r.report.outcome.detail
                );
                print_runtime_error(&r.report, &opts.protocol_path);
                return Ok(ExitCode::from(exit::REJECTED as u8));
            }
            Err(e) => return Ok(ExitCode::from(print_session_error(&e))),
        }
    }
    opts.clock = ClockKind::Realtime;
    opts.realtime_scheduling = !no_rt;
    let names: Vec<(String, String)> = prepared
        .devices
        .iter()
        .map(|(n, k)| (n.clone(), k.spec().kind.to_string()))
        .collect();
    let (otx, orx) = crossbeam::channel::bounded::<Snapshot>(1);
    let (etx, erx) = crossbeam::channel::bounded(4096);
    let (end_tx, end_rx) = crossbeam::channel::bounded::<String>(1);
    let observer = Observer {
        snapshots: (otx, orx.clone()),
        events: if headless { None } else { Some(etx) },
    };
    let session = {
        let opts = opts.clone();
        let controls = controls.clone();
        std::thread::Builder::new()
            .name("thera-session".into())
            .spawn(move || {
                let r = run_session(&opts, &SimRegistry, &controls, Some(observer));
                let line = match &r {
                    Ok(r) => format!("{} — {}", r.report.outcome.code, r.report.outcome.detail),
                    Err(e) => format!("not started: {e}"),
                };
                let _ = end_tx.send(line);
                r
            })
            .context("cannot start the session thread")?
    };
    if headless {
        let watch = Stopwatch::start();
        let mut next = 0.0;
        while !session.is_finished() {
            if let Ok(s) = orx.recv_timeout(Duration::from_millis(100)) {
                if watch.elapsed_s() >= next {
                    next = watch.elapsed_s() + 1.0;
                    warn!("{}", status_line(&s, &SimRegistry, &names));
                }
            }
        }
    } else {
        let layout = prepared.layout();
        let app = monitor::app::App::new(
            opts.protocol_path
                .file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default(),
            opts.patient.name.clone(),
            // Until the first snapshot says otherwise: the registry builds simulated plants.
            true,
            layout,
            plan,
            expected_s,
        );
        let feeds = monitor::Feeds {
            snapshots: orx,
            events: erx,
            ended: end_rx,
        };
        // A failing or panicking monitor stops the session (and has restored
        // the terminal); the session is then waited for as on any other way out.
        let watched = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            monitor::run(app, &controls, &feeds)
        }));
        match watched {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                controls.request_stop(thera_engine::session::EXTERNAL_MONITOR_LOST);
                warn!("error: the monitor failed ({e:#}); the session was stopped")
            }
            Err(_) => {
                controls.request_stop(thera_engine::session::EXTERNAL_MONITOR_LOST);
                warn!("error: the monitor panicked; the session was stopped");
            }
        }
        // Quitting is only possible once stopped; any other way out stopped it.
    }
    let result = session
        .join()
        .map_err(|_| anyhow::anyhow!("the session thread panicked"))?;
    let r = match result {
        Ok(r) => r,
        Err(e) => return Ok(ExitCode::from(print_session_error(&e))),
    };
    say_raw!("{}", r.report.to_text());
    print_runtime_error(&r.report, &opts.protocol_path);
    after_session(&r, common);
    Ok(ExitCode::from(r.report.outcome.exit_code as u8))
}

/// For `thera check --rig`: the PDO layout of each CANopen device the
/// protocol uses, node by node, and its bus load at the session's rate
/// (the fastest of its devices'). A device the rig refuses prints why (the
/// session's own check refuses it the same way).
fn print_rig_layout(rig: &Rig, prep: &thera_engine::prepare::Prepared) {
    use thera_engine::rig::Backend;
    let rate = thera_engine::session::session_rate(&prep.devices, 1000.0);
    for (name, kind) in &prep.devices {
        let kind_name = kind.spec().kind;
        let (Some(Backend::Canopen(dev)), Some(map)) = (
            rig.devices.get(kind_name),
            thera_devices::DEVICES
                .iter()
                .find(|(k, _, _)| k.spec().kind == kind_name)
                .and_then(|(_, _, m)| *m),
        ) else {
            continue;
        };
        match thera_devices::canopen::describe(map, dev, rate) {
            Ok(text) => say_raw!("  {name} on CANopen ({}):\n{text}", rig.path.display()),
            Err(e) => say!("  {name} on CANopen ({}): refused: {e}", rig.path.display()),
        }
    }
}

/// `thera devices`: the catalogue, or how a rig's drives hold their loads.
fn devices(json: bool, rig: Option<&std::path::Path>) -> anyhow::Result<ExitCode> {
    if let Some(path) = rig {
        let rig = Rig::load(path)?;
        if json {
            say!(
                "{}",
                serde_json::to_string_pretty(&catalog::rig_holds_json(&rig)).unwrap_or_default()
            );
        } else {
            say_raw!("{}", catalog::rig_holds_text(&rig));
        }
        return Ok(ExitCode::SUCCESS);
    }
    let kinds = SimRegistry.kinds();
    if json {
        say!(
            "{}",
            serde_json::to_string_pretty(&catalog::devices_json(&kinds)).unwrap_or_default()
        );
    } else {
        say_raw!("{}", catalog::devices_text(&kinds));
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    // A file size limit (ulimit -f) must make a write fail with EFBIG, as a
    // full disk fails it with ENOSPC, instead of killing the process with
    // SIGXFSZ before it could stop the session: with a handler installed
    // the recorder sees the error, and the error stops the session.
    let _ = signal_hook::flag::register(
        signal_hook::consts::SIGXFSZ,
        std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)),
    );
    // Bad usage exits 1, as the table in --help says (clap's own default is 2,
    // the code this table gives a rejected protocol); help and version exit 0.
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            let _ = e.print();
            return match e.kind() {
                ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => ExitCode::SUCCESS,
                _ => ExitCode::from(exit::SETUP as u8),
            };
        }
    };
    let result = match &cli.command {
        Cmd::Run {
            common,
            headless,
            skip_preflight,
            no_rt,
            bus,
        } => run(common, *headless, *skip_preflight, *no_rt, bus.as_deref()),
        Cmd::DriveSim {
            rig,
            device,
            bus,
            patient,
            seed,
            rate,
            faults,
            no_rt,
            until_signal,
        } => drive_sim::run(&drive_sim::Request {
            rig,
            device,
            bus,
            patient: patient.as_deref(),
            seed: *seed,
            rate: *rate,
            faults,
            no_rt: *no_rt,
            until_signal: *until_signal,
        }),
        Cmd::DryRun { common, json } => dry_run(common, *json),
        Cmd::Trial(args) => trial::main(args),
        Cmd::Check {
            protocols,
            patient,
            sets,
            rig,
            seed,
            max_duration,
            deny_warnings,
        } => check(
            protocols,
            patient,
            sets,
            rig,
            (*seed, *max_duration),
            *deny_warnings,
        ),
        Cmd::FaultReset { rig, device, bus } => fault_reset::run(rig, device, bus.as_deref()),
        Cmd::Devices { json, rig } => devices(*json, rig.as_deref()),
        Cmd::Api {
            definitions,
            markdown,
        } => api(definitions.as_deref(), *markdown),
        Cmd::History(args) => history::main(args),
        Cmd::Report { session, html } => {
            let file = html.clone().unwrap_or_else(|| session.join("report.html"));
            write_page(session, &file).map(|()| ExitCode::SUCCESS)
        }
        Cmd::Replay { session, speed } => replay(session, *speed),
        Cmd::New { kind, file } => starter::write(kind, file).map(|()| {
            warn!(
                "wrote {f}: a starter protocol for the {kind}; `thera check {f}` checks it, `thera dry-run {f}` runs it on the simulated {kind}",
                f = file.display()
            );
            ExitCode::SUCCESS
        }),
        Cmd::Doctor {
            probe_s,
            rate,
            json,
        } => doctor::run(*probe_s, *rate, *json),
    };
    match result {
        Ok(c) => c,
        Err(e) => {
            // The code follows the error's type: a refused protocol or
            // `--set` is 2, anything else that stopped the setup is 1.
            if let Some(se) = e.downcast_ref::<SessionError>() {
                ExitCode::from(print_session_error(se))
            } else {
                warn!("error: {e:#}");
                ExitCode::from(exit::SETUP as u8)
            }
        }
    }
}
