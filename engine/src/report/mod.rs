//! The session report: what a dry-run prints (text, or JSON with `--json`),
//! and the session page, one HTML file made from a recording.
//!
//! | part | what it holds |
//! |------|---------------|
//! | this module | the [`Report`], built from one [`ReportInput`], and its text |
//! | `devices` | each device's summary and limits, and the [`Verdict`] |
//! | `events` | the events read for the report: safety lines, log, phases, breach |
//! | `html` | the session page from a recording directory ([`html::session_page`]) |
//! | `svg` | its plots: a channel against time, decimated, envelope, phases, events |

use std::path::PathBuf;

use serde::Serialize;

use crate::control::DeviceEnd;
use crate::event::Event;
use crate::outcome::Outcome;
use crate::prepare::{protocol_description, Prepared, SessionOptions};
use crate::script::ProtocolParam;
use crate::spec::SessionDevices;

mod devices;
mod events;
pub mod html;
pub mod svg;

pub use devices::{DeviceReport, LimitLine, Verdict};
use events::EventsRead;
pub use events::FaultLine;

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

/// `text` fit for a terminal: every control character (C0, DEL and C1:
/// escape sequences, carriage returns, line feeds, bells) written as a
/// visible `\xNN` escape, so that text from a script can neither retitle
/// the terminal nor overwrite a line of the report. The recording keeps
/// the exact text; this is for what is shown.
pub fn terminal_safe(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.chars().any(char::is_control) {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 8);
    for c in text.chars() {
        if c.is_control() {
            out.push_str(&format!("\\x{:02x}", c as u32));
        } else {
            out.push(c);
        }
    }
    std::borrow::Cow::Owned(out)
}

/// A summary line (serialisable form of [`SummaryItem`](crate::device::SummaryItem)).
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
    /// Whether the protocol stayed within every limit for this patient.
    pub verdict: Verdict,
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
    /// The session ran in real time (`thera run`), not in virtual time.
    pub realtime: bool,
    /// The control loop's wake-up lateness (real time).
    pub lateness: Option<crate::latency::Summary>,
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
    /// The first fault the supervisor found, if it found one.
    pub first_fault: Option<FaultLine>,
    /// Recording directory.
    pub recording: Option<PathBuf>,
}

/// What a report is built from: the session as prepared, what it recorded,
/// and what the control loop measured of each device at the end.
pub struct ReportInput<'a> {
    /// The session's options.
    pub opts: &'a SessionOptions,
    /// The protocol as prepared.
    pub prepared: &'a Prepared,
    /// The session's devices by name and spec.
    pub layout: &'a SessionDevices,
    /// Every recorded event, in order.
    pub events: &'a [Event],
    /// Each device's end as the control loop measured it.
    pub devices: Vec<DeviceEnd>,
    /// The protocol's parameters as they were used.
    pub parameters: Vec<ProtocolParam>,
    /// How the session ended.
    pub outcome: Outcome,
    /// Session time, s.
    pub duration_s: f64,
    /// Wall time, s.
    pub wall_s: f64,
    /// The session directory (none for a scratch recording).
    pub recording: Option<PathBuf>,
    /// The control loop's wake-up lateness (real time).
    pub lateness: Option<crate::latency::Summary>,
}

impl Report {
    /// Build the report from the recorded events and what the control
    /// loop measured of each device.
    pub fn build(input: ReportInput<'_>) -> Report {
        let ReportInput {
            opts,
            prepared,
            layout,
            events,
            devices,
            parameters,
            outcome,
            duration_s,
            wall_s,
            recording,
            lateness,
        } = input;
        let EventsRead {
            phases,
            safety,
            log,
            script_error,
            breach,
            first_fault,
        } = EventsRead::from(layout, events);
        // The stop's finding from the devices' stops as the supervisor
        // measured them: the very test the outcome is decided by.
        let late = crate::outcome::late_stop(&devices);
        let devices: Vec<DeviceReport> = devices
            .into_iter()
            .map(DeviceReport::from_end)
            .map(|mut d| {
                if let Some(b) = opts.rig.as_ref().and_then(|r| r.devices.get(&d.kind)) {
                    d.backend = b.name().to_string();
                }
                d
            })
            .collect();
        let verdict = Verdict::of(&devices, breach, late);
        Report {
            verdict,
            protocol: opts.protocol_path.display().to_string(),
            description: protocol_description(&prepared.source),
            patient: opts.patient.name.clone(),
            seed: opts.seed,
            duration_s,
            wall_s,
            realtime: opts.clock == crate::clock::ClockKind::Realtime,
            lateness,
            parameters,
            phases,
            devices,
            safety,
            log,
            outcome,
            script_error,
            first_fault,
            recording,
        }
    }

    /// The report as text for a terminal.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        // Every line passes through `terminal_safe`: what a script wrote
        // (logs, marks, abort reasons, docs) never reaches the terminal raw.
        // Only the blank lines the report itself puts before a section
        // (leading line feeds, never script text) stay as they are.
        let line = |s: &mut String, t: &str| {
            let body = t.trim_start_matches('\n');
            s.push_str(&t[..t.len() - body.len()]);
            s.push_str(&terminal_safe(body));
            s.push('\n');
        };
        line(&mut s, &format!("verdict    {}", self.verdict.text));
        line(&mut s, &format!("protocol   {}", self.protocol));
        if !self.description.is_empty() {
            line(&mut s, &format!("           {}", self.description));
        }
        line(&mut s, &format!("patient    {}", self.patient));
        line(&mut s, &format!("seed       {}", self.seed));
        let duration = if self.realtime {
            format!("duration   {:.2} s in real time", self.duration_s)
        } else {
            format!(
                "duration   {:.2} s simulated in {:.2} s wall ({:.0}x)",
                self.duration_s,
                self.wall_s,
                if self.wall_s > 0.0 {
                    self.duration_s / self.wall_s
                } else {
                    0.0
                }
            )
        };
        line(&mut s, &duration);
        if let Some(l) = &self.lateness {
            line(&mut s, &format!("timing     {}", l.line()));
        }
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
                    match (d.backend.as_str(), d.simulated) {
                        ("canopen", true) => "CANopen, simulated drive nodes",
                        ("canopen", false) => "CANopen drives",
                        (_, true) => "simulated",
                        (_, false) => "hardware",
                    }
                ),
            );
            for i in &d.summary {
                line(&mut s, &format!("  {:<34} {}", i.label, i.value));
            }
            if !d.limits.is_empty() {
                line(&mut s, "  limits: closest approach while running");
                for l in &d.limits {
                    line(&mut s, &format!("    {:<16} {}", l.channel, l.text()));
                }
            }
            line(&mut s, &format!("  final state: {}", d.final_state));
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::event::{EventKind, Origin};
    use crate::spec::{ActuatorSpec, ChannelSpec, DeviceSpec, LimitKind, LimitSpec, StopSpec};
    use crate::supervisor::StopCause;
    use crate::supervisor::{Approach, Fault};

    static ARM: DeviceSpec = DeviceSpec {
        kind: "arm",
        doc: "",
        control_rate_hz: 1000.0,
        modes: &[],
        params: &[],
        channels: &[ChannelSpec {
            name: "torque",
            unit: "Nm",
            decimals: 2,
            doc: "",
        }],
        limits: &[LimitSpec {
            channel: "torque",
            kind: LimitKind::Load,
            hw_min: -25.0,
            hw_max: 25.0,
            doc: "",
        }],
        actuators: &[ActuatorSpec {
            name: "motor",
            unit: "Nm",
            max: 40.0,
            doc: "",
        }],
        primitives: &[],
        stop: StopSpec {
            doc: "",
            bound_s: 0.3,
            settle_s: 0.2,
            rest: &[],
            park: None,
        },
        monitor: &["torque"],
    };

    fn layout() -> SessionDevices {
        SessionDevices {
            devices: vec![("arm".into(), &ARM)],
        }
    }

    fn ev(t: f64, kind: EventKind) -> Event {
        Event { t, kind }
    }

    fn clamp(t: f64, requested: f64) -> Event {
        ev(
            t,
            EventKind::CommandClamp {
                device: 0,
                actuator: 0,
                requested,
                applied: 40.0,
            },
        )
    }

    #[test]
    fn repeated_clamps_are_one_line_with_count_first_and_worst() {
        let events = [clamp(1.0, 45.0), clamp(2.0, 61.5), clamp(3.0, 50.0)];
        let r = EventsRead::from(&layout(), &events);
        assert_eq!(r.safety.len(), 1, "{:?}", r.safety);
        let l = &r.safety[0];
        assert_eq!(l.t, 1.0);
        assert!(
            l.text.starts_with("3 times, first at t=1.000 s"),
            "{}",
            l.text
        );
        assert!(
            l.text.contains("from 61.50 to 40.00"),
            "the worst: {}",
            l.text
        );
        // A single clamp keeps its own text.
        let r = EventsRead::from(&layout(), &events[..1]);
        assert!(
            r.safety[0].text.contains("from 45.00 to 40.00"),
            "{}",
            r.safety[0].text
        );
    }

    #[test]
    fn a_completed_protocol_s_stop_and_pauses_are_not_safety_events() {
        let events = [
            ev(
                1.0,
                EventKind::Pause {
                    paused: true,
                    by: Origin::Operator,
                },
            ),
            ev(
                5.0,
                EventKind::StopBegin {
                    device: 0,
                    cause: StopCause::Completed,
                },
            ),
            ev(
                5.1,
                EventKind::StopReached {
                    device: 0,
                    after_s: 0.1,
                    bound_s: 0.3,
                    settle_s: 0.2,
                },
            ),
        ];
        let r = EventsRead::from(&layout(), &events);
        assert!(r.safety.is_empty(), "{:?}", r.safety);
        assert_eq!(r.log.len(), 1, "the pause is in the log: {:?}", r.log);
        assert_eq!(r.breach, None);
        // An operator's stop is one.
        let events = [ev(
            5.0,
            EventKind::StopBegin {
                device: 0,
                cause: StopCause::Operator,
            },
        )];
        assert_eq!(EventsRead::from(&layout(), &events).safety.len(), 1);
    }

    fn arm_end(value: f64, stop_reached: Option<f64>) -> DeviceReport {
        DeviceReport::from_end(DeviceEnd {
            name: "arm".into(),
            spec: &ARM,
            summary: vec![],
            metrics: vec![],
            simulated: true,
            plant_end: None,
            park: crate::control::ParkState::None,
            approaches: vec![(
                0,
                Approach {
                    value,
                    min: -25.0,
                    max: 25.0,
                },
            )],
            stop: Some(crate::supervisor::StopState {
                cause: StopCause::Completed,
                t0: 10.0,
                reached_after: stop_reached,
                resting_since: None,
                bound_exceeded: stop_reached.is_none(),
            }),
            telemetry: vec![1.234, 0.0],
        })
    }

    #[test]
    fn the_verdict_names_the_closest_limit_or_the_breach() {
        let d = arm_end(17.98, Some(0.05));
        assert_eq!(d.limits[0].used_pct.round(), 72.0);
        let v = Verdict::of(std::slice::from_ref(&d), None, None);
        assert!(v.within_limits);
        assert_eq!(
            v.text,
            "WITHIN LIMITS for this patient; closest: arm.torque 17.98 Nm of -25 .. 25 Nm, margin 7.02 Nm (72 %)"
        );
        assert!(
            d.final_state.contains("safe state measured 0.050 s later"),
            "{}",
            d.final_state
        );
        assert!(
            d.final_state.contains("torque 1.23 Nm"),
            "{}",
            d.final_state
        );
        let v = Verdict::of(&[d], Some("arm: torque left its envelope".into()), None);
        assert!(!v.within_limits);
        assert_eq!(v.text, "LIMIT BREACHED: arm: torque left its envelope");
        let d = arm_end(3.0, None);
        assert!(
            d.final_state.contains("safe state NOT measured"),
            "{}",
            d.final_state
        );
        let v = Verdict::of(
            std::slice::from_ref(&d),
            None,
            Some("arm: not safe in time".into()),
        );
        assert!(!v.within_limits && v.text.starts_with("STOP NOT SAFE IN TIME"));
        // Both findings are named, the breach first.
        let v = Verdict::of(
            &[d],
            Some("arm: torque left its envelope".into()),
            Some("arm: not safe in time".into()),
        );
        assert_eq!(
            v.text,
            "LIMIT BREACHED: arm: torque left its envelope; STOP NOT SAFE IN TIME: arm: not safe in time"
        );
        // A fault recorded is a breach.
        let events = [ev(
            2.0,
            EventKind::Safety {
                device: 0,
                fault: Fault::NonFiniteSensor { sensor: 0 },
            },
        )];
        assert!(EventsRead::from(&layout(), &events).breach.is_some());
    }

    #[test]
    fn script_text_reaches_the_terminal_escaped() {
        assert_eq!(
            terminal_safe("plain text, 12.5 deg"),
            "plain text, 12.5 deg"
        );
        assert_eq!(terminal_safe("\x1b]0;pwned\x07"), "\\x1b]0;pwned\\x07");
        assert_eq!(terminal_safe("a\rb\nc"), "a\\x0db\\x0ac");
        assert_eq!(terminal_safe("\u{9b}31m"), "\\x9b31m");
        assert_eq!(terminal_safe("été"), "été");
    }
}
