//! The session's events read for the report: the safety lines (recurring
//! clamps and notes summarised as one line each), the script's log, the
//! phases, the first breach and the first stop that missed its bound.

use serde::Serialize;

use super::{PhaseRow, SafetyLine};
use crate::event::{Event, EventKind};
use crate::spec::SessionDevices;
use crate::supervisor::{Fault, StopCause};

/// Recurring events of one key (a device's actuator, a plan note, a
/// device's primitive), summarised: how many, the first, the worst.
struct Run<K> {
    key: K,
    first: f64,
    count: usize,
    /// How many came above the caller's threshold.
    over: usize,
    /// The worst value, when, and that event in words.
    worst: f64,
    worst_t: f64,
    text: String,
}

/// Count event `e` of `key` with `value` (the worst is the largest; ties
/// keep the first) into `runs`; `over` says whether it passed a threshold.
fn tally<K: PartialEq>(
    runs: &mut Vec<Run<K>>,
    key: K,
    e: &Event,
    value: f64,
    over: bool,
    layout: &SessionDevices,
) {
    let run = match runs.iter().position(|r| r.key == key) {
        Some(i) => &mut runs[i],
        None => {
            runs.push(Run {
                key,
                first: e.t,
                count: 0,
                over: 0,
                worst: f64::NEG_INFINITY,
                worst_t: e.t,
                text: String::new(),
            });
            let last = runs.len() - 1;
            &mut runs[last]
        }
    };
    run.count += 1;
    run.over += usize::from(over);
    if value > run.worst {
        run.worst = value;
        run.worst_t = e.t;
        run.text = layout.event_text(e);
    }
}

impl<K> Run<K> {
    /// A clamp's line: its own text once, else how many, the first and the worst.
    fn clamp_line(&self, kind: &str) -> SafetyLine {
        let text = if self.count == 1 {
            self.text.clone()
        } else {
            format!(
                "{} times, first at t={:.3} s; worst: {}",
                self.count, self.first, self.text
            )
        };
        SafetyLine {
            t: self.first,
            kind: kind.to_string(),
            text,
        }
    }
}

/// What the report reads from the recorded events.
/// The first fault the supervisor found, as a trial counts it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultLine {
    /// Session time, s.
    pub t: f64,
    /// The device it was found on.
    pub device: String,
    /// The fault's code (`rom_breach`, `load_breach`, `stale_sensor`, ...).
    pub code: &'static str,
    /// The requirement it stops by (`SAFE-004`, ...).
    pub requirement: &'static str,
}

pub(super) struct EventsRead {
    pub(super) phases: Vec<PhaseRow>,
    /// Safety-relevant events in time order, repeated clamps summarised,
    /// the normal end of a completed protocol left out.
    pub(super) safety: Vec<SafetyLine>,
    pub(super) log: Vec<(f64, String)>,
    pub(super) script_error: Option<(usize, usize, String)>,
    /// The first limit breach (or other fault) in words.
    pub(super) breach: Option<String>,
    /// The first fault the supervisor found.
    pub(super) first_fault: Option<FaultLine>,
}

impl EventsRead {
    pub(super) fn from(layout: &SessionDevices, events: &[Event]) -> EventsRead {
        let mut phases: Vec<PhaseRow> = Vec::new();
        let mut open: Vec<usize> = Vec::new();
        let mut safety = Vec::new();
        let mut log = Vec::new();
        let mut script_error = None;
        let mut first_fault = None;
        // Repeated clamps: by (device, actuator) for commands, by text for plans.
        let mut command_clamps: Vec<Run<(usize, usize)>> = Vec::new();
        let mut plan_clamps: Vec<Run<String>> = Vec::new();
        let mut breach = None;
        let mut motions: Vec<Run<(usize, usize)>> = Vec::new();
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
                EventKind::Pause { .. } => log.push((e.t, layout.event_text(e))),
                EventKind::MotionEnd {
                    device,
                    primitive,
                    error,
                } => {
                    let off = *error > layout.devices[*device].1.primitives[*primitive].tolerance;
                    tally(&mut motions, (*device, *primitive), e, *error, off, layout);
                }
                EventKind::ScriptError {
                    message,
                    line,
                    column,
                } => {
                    script_error = Some((*line, *column, message.clone()));
                    log.push((e.t, format!("script error at {line}:{column}: {message}")))
                }
                EventKind::CommandClamp {
                    device,
                    actuator,
                    requested,
                    applied,
                } => {
                    let excess = (requested - applied).abs();
                    tally(
                        &mut command_clamps,
                        (*device, *actuator),
                        e,
                        excess,
                        true,
                        layout,
                    );
                }
                EventKind::Clamped { .. } => {
                    tally(&mut plan_clamps, layout.event_text(e), e, 0.0, true, layout);
                }
                EventKind::Safety { fault, device } => {
                    let text = layout.event_text(e);
                    first_fault.get_or_insert_with(|| FaultLine {
                        t: e.t,
                        device: layout.dev(*device).0.to_string(),
                        code: fault.code(),
                        requirement: fault.requirement(),
                    });
                    // A stop that missed its bound is the verdict's other
                    // finding, decided from the devices' measured stops.
                    if !matches!(fault, Fault::StopBoundExceeded { .. }) {
                        breach.get_or_insert(text.clone());
                    }
                    safety.push(SafetyLine {
                        t: e.t,
                        kind: e.kind.code().to_string(),
                        text,
                    });
                }
                // A protocol that completed ends in its stop: that is the
                // session's end, told with each device's final state, not a
                // safety event; so is every safe state reached.
                EventKind::StopBegin {
                    cause: StopCause::Completed,
                    ..
                }
                | EventKind::StopReached { .. } => {}
                // The lowering to rest before a drive lets go is part of
                // the end, told in the log; one that found no rest in time
                // is a safety finding.
                EventKind::ParkBegin { .. } | EventKind::ParkEnd { at_rest: true, .. } => {
                    log.push((e.t, layout.event_text(e)))
                }
                EventKind::StopBegin { .. }
                | EventKind::ParkEnd { .. }
                | EventKind::Notice { .. }
                | EventKind::IgnoredAfterStop { .. } => safety.push(SafetyLine {
                    t: e.t,
                    kind: e.kind.code().to_string(),
                    text: layout.event_text(e),
                }),
                _ => {}
            }
        }
        for m in motions.iter().filter(|m| m.over > 0) {
            log.push((
                m.worst_t,
                format!(
                    "{} of {} motions ended off their reference; the worst: {}",
                    m.over, m.count, m.text
                ),
            ));
        }
        log.sort_by(|a, b| a.0.total_cmp(&b.0));
        safety.extend(command_clamps.iter().map(|r| r.clamp_line("command_clamp")));
        safety.extend(plan_clamps.iter().map(|r| r.clamp_line("clamped")));
        // Stable: events of one instant keep their recorded order.
        safety.sort_by(|a, b| a.t.total_cmp(&b.t));
        EventsRead {
            phases,
            safety,
            log,
            script_error,
            breach,
            first_fault,
        }
    }
}
