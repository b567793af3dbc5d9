//! Preparing a session before anything moves: the options, reading the
//! protocol (size, encoding, regular files only), compiling and checking it
//! (devices, names, parameters, `--set` values), and the patient's
//! envelope and parameters for each device.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use crate::capacity::MAX_DEVICES;
use crate::clock::ClockKind;
use crate::device::{DeviceKind, Registry};
use crate::envelope::Envelope;
use crate::error::{script_error, SessionError};
use crate::outcome::Outcome;
use crate::patient::PatientProfile;
use crate::script::{self, ScriptLimits};
use crate::spec::SessionDevices;

/// How to run a session.
#[derive(Debug, Clone)]
pub struct SessionOptions {
    /// The protocol file.
    pub protocol_path: PathBuf,
    /// The patient.
    pub patient: PatientProfile,
    /// `--set name=value` overrides of protocol parameters.
    pub sets: BTreeMap<String, f64>,
    /// Seed of the simulated patient.
    pub seed: u64,
    /// Where session directories go (`sessions/` by default). None: the
    /// recording goes to a scratch directory that is removed afterwards.
    pub out_root: Option<PathBuf>,
    /// Virtual (dry-run) or real time.
    pub clock: ClockKind,
    /// Record telemetry at the full control rate instead of 100 Hz.
    pub full_rate_telemetry: bool,
    /// Record telemetry at all (a trial's patients record their events
    /// only: the report is read from the events and the control loop's
    /// measurements; `telemetry.csv` then holds the first row alone).
    pub record_telemetry: bool,
    /// Maximum session length, s.
    pub max_duration_s: f64,
    /// Script rate, Hz (conditions are evaluated at this rate).
    pub script_rate_hz: f64,
    /// Control rate, Hz, of a protocol that uses no device: a session with
    /// devices runs at their kinds' rate (see `session::session_rate`).
    pub control_rate_hz: f64,
    /// Sandbox limits.
    pub limits: ScriptLimits,
    /// Ask the OS for real-time scheduling (real-time clock only).
    pub realtime_scheduling: bool,
    /// Version string written to the manifest.
    pub version: String,
    /// How the pre-flight dry-run went, for the manifest of a real-time
    /// session (none for a dry-run).
    pub preflight: Option<Preflight>,
    /// The rig: each device's plant (every device simulated without one).
    pub rig: Option<crate::rig::Rig>,
}

/// How the pre-flight dry-run of a real-time session went, as its manifest
/// records it: skipped (and by what), or run to an outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Preflight {
    /// The pre-flight was skipped.
    pub skipped: bool,
    /// What skipped it (the command-line flag), when it was skipped.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub by: Option<&'static str>,
    /// Its outcome, when it ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outcome: Option<Outcome>,
    /// The session time it simulated, s, when it ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
}

impl Preflight {
    /// Skipped by `by` (a command-line flag).
    pub fn skipped(by: &'static str) -> Preflight {
        Preflight {
            skipped: true,
            by: Some(by),
            outcome: None,
            duration_s: None,
        }
    }

    /// Ran to `outcome` over `duration_s` of simulated session time.
    pub fn ran(outcome: Outcome, duration_s: f64) -> Preflight {
        Preflight {
            skipped: false,
            by: None,
            outcome: Some(outcome),
            duration_s: Some(duration_s),
        }
    }
}

impl SessionOptions {
    /// Defaults for a protocol: default patient, seed 1, `sessions/`, virtual time.
    pub fn new(protocol_path: impl Into<PathBuf>) -> SessionOptions {
        SessionOptions {
            protocol_path: protocol_path.into(),
            patient: PatientProfile::default_patient(),
            sets: BTreeMap::new(),
            seed: 1,
            out_root: Some(PathBuf::from("sessions")),
            clock: ClockKind::Virtual,
            full_rate_telemetry: false,
            record_telemetry: true,
            max_duration_s: 4.0 * 3600.0,
            script_rate_hz: 100.0,
            control_rate_hz: 1000.0,
            limits: ScriptLimits::default(),
            realtime_scheduling: true,
            version: String::new(),
            preflight: None,
            rig: None,
        }
    }
}

/// The protocol's description: its leading `//!` lines.
pub fn protocol_description(source: &str) -> String {
    source
        .lines()
        .take_while(|l| l.trim_start().starts_with("//!") || l.trim().is_empty())
        .filter_map(|l| l.trim_start().strip_prefix("//!"))
        .map(|l| l.trim())
        .collect::<Vec<_>>()
        .join(" ")
        .trim()
        .to_string()
}

/// A compiled, validated protocol.
pub struct Prepared {
    /// Source text.
    pub source: String,
    /// Compiled script.
    pub ast: rhai::AST,
    /// Devices: name and kind, in order of first use.
    pub devices: Vec<(String, &'static dyn DeviceKind)>,
    /// Parameter names declared with literal `param("…")` calls.
    pub declared_params: Vec<String>,
}

impl Prepared {
    /// The recording's layout: the session's devices, by name, with their specs.
    pub fn layout(&self) -> SessionDevices {
        SessionDevices {
            devices: self
                .devices
                .iter()
                .map(|(n, k)| (n.clone(), k.spec()))
                .collect(),
        }
    }
}

/// Parse and validate a protocol: syntax, device names, `--set` names.
pub fn prepare(opts: &SessionOptions, registry: &dyn Registry) -> Result<Prepared, SessionError> {
    prepare_source(opts, registry, read_protocol(opts)?)
}

/// The protocol's source text.
pub(crate) fn read_protocol(opts: &SessionOptions) -> Result<String, SessionError> {
    use std::io::Read as _;
    let path = &opts.protocol_path;
    let io = |source| SessionError::Io {
        what: format!("cannot read protocol {}", path.display()),
        source,
    };
    // Looked at before it is opened: opening a FIFO would block, and a
    // device (/dev/zero) would be read until memory runs out.
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(SessionError::Setup(format!(
            "protocol {} is not a regular file: a protocol is a .rhai text file",
            path.display()
        )));
    }
    let too_big = || {
        SessionError::Setup(format!(
            "protocol {} is larger than {} KiB: a protocol is a script, not data",
            path.display(),
            MAX_PROTOCOL_BYTES / 1024
        ))
    };
    if meta.len() > MAX_PROTOCOL_BYTES {
        return Err(too_big());
    }
    let mut text = String::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_PROTOCOL_BYTES + 1).read_to_string(&mut text))
        .map_err(io)?;
    // It may have grown since it was looked at.
    if text.len() as u64 > MAX_PROTOCOL_BYTES {
        return Err(too_big());
    }
    Ok(text)
}

/// The largest protocol file accepted, bytes: far above any protocol (the
/// shipped ones are under 4 KiB), far below what would burden the manifest
/// that records the source.
pub const MAX_PROTOCOL_BYTES: u64 = 256 * 1024;

/// [`prepare`] with the source already read.
pub(crate) fn prepare_source(
    opts: &SessionOptions,
    registry: &dyn Registry,
    source: String,
) -> Result<Prepared, SessionError> {
    let path = &opts.protocol_path;
    let mut engine = rhai::Engine::new_raw();
    engine.disable_symbol("eval");
    engine.set_max_expr_depths(opts.limits.max_expr_depth.0, opts.limits.max_expr_depth.1);
    let ast = engine.compile(&source).map_err(|e| {
        let pos = e.position();
        script_error(
            path,
            &source,
            pos,
            format!("syntax error: {}", e.err_type()),
        )
    })?;
    let scan = script::scan(&ast);
    let mut devices: Vec<(String, &'static dyn DeviceKind)> = Vec::new();
    for (name, pos) in &scan.devices {
        if devices.iter().any(|(n, _)| n == name) {
            continue;
        }
        match registry.kind(name) {
            Some(k) => devices.push((name.clone(), k)),
            None => {
                let kinds: Vec<_> = registry.kinds().iter().map(|k| k.spec().kind).collect();
                return Err(script_error(
                    path,
                    &source,
                    *pos,
                    format!(
                        "unknown device \"{name}\": the simulated session has the device kinds {}",
                        kinds.join(", ")
                    ),
                ));
            }
        }
    }
    for (_, k) in &devices {
        crate::capacity::check_device(k.spec(), None).map_err(SessionError::Setup)?;
    }
    if devices.len() > MAX_DEVICES {
        return Err(SessionError::Setup(format!(
            "the protocol uses {} devices; a session holds at most {MAX_DEVICES}",
            devices.len()
        )));
    }
    // The patient profile speaks of these devices and nothing else.
    let kinds = registry.kinds();
    let known: Vec<(&str, &[&str])> = kinds
        .iter()
        .map(|k| (k.spec().kind, k.profile_sections()))
        .collect();
    let used: Vec<&str> = devices.iter().map(|(_, k)| k.spec().kind).collect();
    opts.patient.check_kinds(&known, &used)?;
    if let Some(rig) = &opts.rig {
        let names: Vec<&str> = known.iter().map(|(k, _)| *k).collect();
        rig.check(&names, &used)?;
    }
    let declared: Vec<String> = scan.params.iter().map(|(n, _)| n.clone()).collect();
    for (name, value) in &opts.sets {
        for lit in scan.param_literals.iter().filter(|l| &l.name == name) {
            if let Some(why) = lit.refuse(*value) {
                return Err(SessionError::BadSet(format!(
                    "{why} (declared at {}:{}:{})",
                    path.display(),
                    lit.pos.line().unwrap_or(0),
                    lit.pos.position().unwrap_or(0)
                )));
            }
        }
    }
    for name in opts.sets.keys() {
        if !declared.contains(name) {
            return Err(SessionError::BadSet(format!(
                "--set {name}: {} declares no parameter `{name}`; it declares: {}",
                path.display(),
                if declared.is_empty() {
                    "none".to_string()
                } else {
                    declared.join(", ")
                }
            )));
        }
    }
    Ok(Prepared {
        source,
        ast,
        devices,
        declared_params: declared,
    })
}

/// One limit the patient profile narrowed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatientNarrowing {
    /// Index into the device's `SPEC.limits`.
    pub limit: usize,
    /// What the profile asked for, (min, max).
    pub requested: (f64, f64),
    /// What is in force: the request within the hardware's range.
    pub applied: (f64, f64),
}

/// Hardware envelope narrowed by the patient's `[KIND.limits]` (SAFE-011).
pub fn patient_envelope(
    kind: &dyn DeviceKind,
    patient: &PatientProfile,
) -> Result<(Envelope, Vec<PatientNarrowing>), SessionError> {
    let spec = kind.spec();
    let mut env = Envelope::hardware(spec);
    let mut applied = Vec::new();
    let lims = patient.limits(spec.kind)?;
    for (ch, lo, hi) in lims {
        let Some(i) = spec.limit_index(&ch) else {
            return Err(SessionError::Setup(format!(
                "patient profile {}: [{}.limits] {ch}: no such limit; accepted: {}",
                patient.origin(),
                spec.kind,
                crate::spec::DeviceSpec::names(spec.limits, |l| l.channel)
            )));
        };
        let refused = |why: String| {
            SessionError::Setup(format!(
                "patient profile {}: [{}.limits] {ch}: {why}",
                patient.origin(),
                spec.kind
            ))
        };
        let a = env.narrow(i, lo, hi).map_err(|e| refused(e.to_string()))?;
        if let Some(why) = spec.window_excludes_safe_state(i, a.0, a.1) {
            return Err(refused(why));
        }
        applied.push(PatientNarrowing {
            limit: i,
            requested: (lo, hi),
            applied: a,
        });
    }
    Ok((env, applied))
}

/// Parameter values a patient profile sets (`[KIND.params]`), checked
/// against the device kind: (index, value).
pub fn patient_params(
    kind: &dyn DeviceKind,
    patient: &PatientProfile,
) -> Result<Vec<(usize, f64)>, SessionError> {
    let spec = kind.spec();
    let mut out = Vec::new();
    let entries = patient.params(spec.kind)?;
    for (name, v) in entries {
        let Some(i) = spec.param_index(&name) else {
            return Err(SessionError::Setup(format!(
                "patient profile {}: [{}.params] {name}: no such parameter; accepted: {}",
                patient.origin(),
                spec.kind,
                crate::spec::DeviceSpec::names(spec.params, |p| p.name)
            )));
        };
        let p = &spec.params[i];
        if !(v.is_finite() && v >= p.min && v <= p.max) {
            return Err(SessionError::Setup(format!(
                "patient profile {}: [{}.params] {name} = {v} is out of range: accepts {} to {} {}",
                patient.origin(),
                spec.kind,
                p.min,
                p.max,
                p.unit
            )));
        }
        out.push((i, v));
    }
    Ok(out)
}
