//! The session report: what a dry-run prints (text, or JSON with `--json`)
//! and the outcome written to the manifest.

use std::path::PathBuf;

use serde::Serialize;

use crate::device::SummaryItem;
use crate::record::{Event, EventKind, Layout};
use crate::script::ProtocolParam;
use crate::session::{protocol_description, Prepared, SessionOptions};
use crate::supervisor::StopCause;

/// How a session ended, with the process exit code it maps to.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Outcome {
    /// `completed`, `safety_stop`, `aborted`, `script_error`, `script_limit`,
    /// `operator_stop`, `interrupted`, `session_time_limit`, `lost_thread`.
    pub code: &'static str,
    /// In words.
    pub detail: String,
    /// Process exit code (see `thera --help`).
    pub exit_code: i32,
}

/// Exit codes, documented in `thera --help`.
pub mod exit {
    /// The session completed (every device brought to its safe state).
    pub const COMPLETED: i32 = 0;
    /// Usage, file or setup error: nothing ran.
    pub const SETUP: i32 = 1;
    /// The protocol was rejected before any motion (syntax, names, `--set`).
    pub const REJECTED: i32 = 2;
    /// The safety supervisor stopped the session.
    pub const SAFETY_STOP: i32 = 3;
    /// The protocol called `abort()`.
    pub const ABORTED: i32 = 4;
    /// The script failed or exceeded a sandbox limit during the session.
    pub const SCRIPT_ERROR: i32 = 5;
    /// Stopped by the operator or a signal.
    pub const STOPPED: i32 = 6;
    /// The session reached its maximum length.
    pub const TIME_LIMIT: i32 = 7;
    /// A session thread was lost.
    pub const LOST: i32 = 8;
}

impl Outcome {
    /// The outcome for the session's (first) stop cause.
    pub fn from_end(stop: StopCause, layout: &Layout, detail: &str) -> Outcome {
        let text = layout.cause_text(&stop);
        let with = |d: &str| {
            if d.is_empty() {
                text.clone()
            } else {
                format!("{text}: {d}")
            }
        };
        let (code, exit_code, detail) = match stop {
            StopCause::Completed => ("completed", exit::COMPLETED, text.clone()),
            StopCause::Fault { .. } => ("safety_stop", exit::SAFETY_STOP, text.clone()),
            StopCause::ScriptAbort => ("aborted", exit::ABORTED, with(detail)),
            StopCause::ScriptError => ("script_error", exit::SCRIPT_ERROR, with(detail)),
            StopCause::ScriptLimit => ("script_limit", exit::SCRIPT_ERROR, with(detail)),
            StopCause::SessionTimeLimit => ("session_time_limit", exit::TIME_LIMIT, text.clone()),
            StopCause::Operator => ("operator_stop", exit::STOPPED, text.clone()),
            StopCause::Signal(_) => ("interrupted", exit::STOPPED, text.clone()),
            StopCause::MonitorLost | StopCause::ScriptLost => {
                ("lost_thread", exit::LOST, with(detail))
            }
        };
        Outcome {
            code,
            detail,
            exit_code,
        }
    }
}

/// One phase of the protocol as it ran.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PhaseRow {
    /// Name.
    pub name: String,
    /// Start, s.
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// `ok`, `error`, `stopped`, or `unfinished`.
    pub status: String,
}

/// One device's summary.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DeviceReport {
    /// Session name.
    pub name: String,
    /// Kind.
    pub kind: String,
    /// Simulated plant.
    pub simulated: bool,
    /// Summary lines.
    pub summary: Vec<SummaryLine>,
}

/// A summary line (serialisable form of [`SummaryItem`]).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SummaryLine {
    /// What.
    pub label: String,
    /// Value with unit.
    pub value: String,
}

/// A safety-relevant event in words.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SafetyLine {
    /// Session time, s.
    pub t: f64,
    /// Kind (`safety`, `stop_begin`, `stop_reached`, `clamped`, `command_clamp`, `notice`).
    pub kind: String,
    /// In words.
    pub text: String,
}

/// The dry-run report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Protocol file.
    pub protocol: String,
    /// Its description (`//!` lines).
    pub description: String,
    /// Patient name.
    pub patient: String,
    /// Seed.
    pub seed: u64,
    /// Simulated (or real) session length, s.
    pub duration_s: f64,
    /// Wall-clock time the run took, s.
    pub wall_s: f64,
    /// Protocol parameters.
    pub parameters: Vec<ProtocolParam>,
    /// Phases.
    pub phases: Vec<PhaseRow>,
    /// Device summaries.
    pub devices: Vec<DeviceReport>,
    /// Safety events.
    pub safety: Vec<SafetyLine>,
    /// Script log lines and marks, with time.
    pub log: Vec<(f64, String)>,
    /// Outcome.
    pub outcome: Outcome,
    /// The script error that ended the session, if one did: (line, column, message).
    pub script_error: Option<(usize, usize, String)>,
    /// Recording directory.
    pub recording: Option<PathBuf>,
}

impl Report {
    /// Build the report from the recorded events and the controllers' summaries.
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        opts: &SessionOptions,
        prepared: &Prepared,
        layout: &Layout,
        events: &[Event],
        summaries: Vec<(String, &'static str, Vec<SummaryItem>, bool)>,
        parameters: Vec<ProtocolParam>,
        outcome: Outcome,
        duration_s: f64,
        wall_s: f64,
        recording: Option<PathBuf>,
    ) -> Report {
        let mut phases: Vec<PhaseRow> = Vec::new();
        let mut open: Vec<usize> = Vec::new();
        let mut safety = Vec::new();
        let mut log = Vec::new();
        let mut script_error = None;
        for e in events {
            match &e.kind {
                EventKind::PhaseBegin { name } => {
                    open.push(phases.len());
                    phases.push(PhaseRow {
                        name: name.clone(),
                        start_s: e.t,
                        duration_s: 0.0,
                        status: "unfinished".into(),
                    });
                }
                EventKind::PhaseEnd { status, .. } => {
                    if let Some(i) = open.pop() {
                        phases[i].duration_s = e.t - phases[i].start_s;
                        phases[i].status = status.to_string();
                    }
                }
                EventKind::Log { msg } => log.push((e.t, msg.clone())),
                EventKind::Mark { label } => log.push((e.t, format!("mark: {label}"))),
                EventKind::Abort { reason } => log.push((e.t, format!("abort: {reason}"))),
                EventKind::ScriptError {
                    message,
                    line,
                    column,
                } => {
                    script_error = Some((*line, *column, message.clone()));
                    log.push((e.t, format!("script error at {line}:{column}: {message}")))
                }
                _ => {}
            }
            let kind = e.kind.code().to_string();
            let text = matches!(
                e.kind,
                EventKind::Safety { .. }
                    | EventKind::StopBegin { .. }
                    | EventKind::StopReached { .. }
                    | EventKind::Clamped { .. }
                    | EventKind::CommandClamp { .. }
                    | EventKind::Notice { .. }
                    | EventKind::IgnoredAfterStop { .. }
                    | EventKind::Pause { .. }
            )
            .then(|| layout.event_text(e));
            if let Some(text) = text {
                safety.push(SafetyLine { t: e.t, kind, text });
            }
        }
        Report {
            protocol: opts.protocol_path.display().to_string(),
            description: protocol_description(&prepared.source),
            patient: opts.patient.name.clone(),
            seed: opts.seed,
            duration_s,
            wall_s,
            parameters,
            phases,
            devices: summaries
                .into_iter()
                .map(|(name, kind, items, simulated)| DeviceReport {
                    name,
                    kind: kind.to_string(),
                    simulated,
                    summary: items
                        .into_iter()
                        .map(|i| SummaryLine {
                            label: i.label,
                            value: i.value,
                        })
                        .collect(),
                })
                .collect(),
            safety,
            log,
            outcome,
            script_error,
            recording,
        }
    }

    /// The report as text for a terminal.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let line = |s: &mut String, t: &str| {
            s.push_str(t);
            s.push('\n');
        };
        line(&mut s, &format!("protocol   {}", self.protocol));
        if !self.description.is_empty() {
            line(&mut s, &format!("           {}", self.description));
        }
        line(&mut s, &format!("patient    {}", self.patient));
        line(&mut s, &format!("seed       {}", self.seed));
        line(
            &mut s,
            &format!(
                "duration   {:.2} s simulated in {:.2} s wall ({:.0}x)",
                self.duration_s,
                self.wall_s,
                if self.wall_s > 0.0 {
                    self.duration_s / self.wall_s
                } else {
                    0.0
                }
            ),
        );
        if !self.parameters.is_empty() {
            line(&mut s, "\nparameters");
            for p in &self.parameters {
                line(
                    &mut s,
                    &format!(
                        "  {:<22} {:>10} {:<6} ({})",
                        p.name, p.value, p.unit, p.source
                    ),
                );
            }
        }
        line(&mut s, "\nphases");
        if self.phases.is_empty() {
            line(&mut s, "  (none)");
        } else {
            line(
                &mut s,
                &format!(
                    "  {:<28} {:>10} {:>12}  status",
                    "name", "start [s]", "duration [s]"
                ),
            );
            for p in &self.phases {
                line(
                    &mut s,
                    &format!(
                        "  {:<28} {:>10.2} {:>12.2}  {}",
                        p.name, p.start_s, p.duration_s, p.status
                    ),
                );
            }
        }
        for d in &self.devices {
            line(
                &mut s,
                &format!(
                    "\ndevice {} ({}, {})",
                    d.name,
                    d.kind,
                    if d.simulated { "simulated" } else { "hardware" }
                ),
            );
            for i in &d.summary {
                line(&mut s, &format!("  {:<34} {}", i.label, i.value));
            }
        }
        line(&mut s, "\nsafety events");
        if self.safety.is_empty() {
            line(&mut s, "  (none)");
        }
        for e in &self.safety {
            line(&mut s, &format!("  t={:>9.3} s  {}", e.t, e.text));
        }
        if !self.log.is_empty() {
            line(&mut s, "\nlog");
            for (t, m) in &self.log {
                line(&mut s, &format!("  t={t:>9.3} s  {m}"));
            }
        }
        line(
            &mut s,
            &format!(
                "\noutcome    {} — {}",
                self.outcome.code, self.outcome.detail
            ),
        );
        if let Some(r) = &self.recording {
            line(&mut s, &format!("recording  {}", r.display()));
        }
        s
    }
}
