//! `manifest.json`: what a recording is — the protocol and its hash, the
//! patient, the devices and their envelopes at the start, the seed, the
//! versions — and, once the session closes, how it ended. Written before
//! the first tick with the outcome `unfinished`, so a killed process leaves
//! a manifest that says its session never finished.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::clock::{ClockKind, RealtimeReport};
use crate::device::DeviceKind;
use crate::envelope::Envelope;
use crate::outcome::Outcome;
use crate::prepare::{protocol_description, Preflight, Prepared, SessionOptions};
use crate::script::ProtocolParam;

/// The manifest's format, recorded in it.
const FORMAT: &str = "thera-session/1";

/// What the outcome says until the session closes its recording.
const UNFINISHED: &str = "the session never closed its recording: the process was killed (e.g. kill -9) or crashed, and no protective stop was recorded";

/// The recording's data files, as the manifest names them.
const FILES: Files = Files {
    events: "events.jsonl",
    telemetry: "telemetry.csv",
};

/// The whole manifest, in the order its keys are written.
#[derive(Debug, Serialize)]
pub(super) struct Manifest {
    format: &'static str,
    thera_version: String,
    started_utc: String,
    host: String,
    protocol: ProtocolEntry,
    patient: PatientEntry,
    seed: u64,
    clock: &'static str,
    telemetry_rate_hz: f64,
    script_rate_hz: f64,
    max_duration_s: f64,
    sets: BTreeMap<String, f64>,
    devices: Vec<DeviceEntry>,
    /// The rig, when one was given: its file and every device it names,
    /// used or not (the unused are never enabled).
    #[serde(skip_serializing_if = "Option::is_none")]
    rig: Option<RigEntry>,
    files: Files,
    /// `unfinished` until the session closes, then its outcome.
    pub outcome: RecordedOutcome,
    /// How the pre-flight dry-run went (real-time sessions).
    #[serde(skip_serializing_if = "Option::is_none")]
    preflight: Option<Preflight>,
    /// `thera doctor`'s checks of the host, without its probe: the
    /// verdict and each finding (real-time sessions).
    #[serde(skip_serializing_if = "Option::is_none")]
    doctor: Option<DoctorEntry>,
    /// The protocol parameters and the values used (once closed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parameters: Option<Vec<ProtocolParam>>,
    /// What was run and recorded (once closed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stats: Option<Stats>,
    /// What the real-time setup obtained (real-time sessions, once closed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub realtime: Option<RealtimeReport>,
    /// When the session closed, UTC.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finished_utc: Option<String>,
}

/// The host's checks as a real-time session's manifest records them.
#[derive(Debug, Serialize)]
struct DoctorEntry {
    verdict: crate::doctor::Verdict,
    findings: Vec<crate::doctor::Finding>,
}

impl DoctorEntry {
    /// This host, checked now.
    fn now() -> DoctorEntry {
        let findings = crate::doctor::inspect(&crate::doctor::ThisHost);
        DoctorEntry {
            verdict: crate::doctor::verdict(&findings),
            findings,
        }
    }
}

/// The outcome as the manifest records it.
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub(super) enum RecordedOutcome {
    /// The session has not closed its recording (yet).
    Unfinished {
        /// `unfinished`.
        code: &'static str,
        /// Why a manifest may say so for good.
        detail: &'static str,
    },
    /// How the session ended.
    Closed(Outcome),
}

impl RecordedOutcome {
    /// What the manifest says until the session closes its recording.
    pub(super) const UNFINISHED: RecordedOutcome = RecordedOutcome::Unfinished {
        code: "unfinished",
        detail: UNFINISHED,
    };
}

#[derive(Debug, Serialize)]
struct ProtocolEntry {
    path: String,
    name: String,
    description: String,
    sha256: String,
    source: String,
}

#[derive(Debug, Serialize)]
struct PatientEntry {
    /// The profile's `id`, naming the patient across sessions (null without one).
    id: Option<String>,
    name: String,
    description: String,
    path: Option<String>,
    profile: toml::Table,
}

#[derive(Debug, Serialize)]
struct RigEntry {
    path: String,
    name: String,
    devices: Vec<RigDeviceEntry>,
}

#[derive(Debug, Serialize)]
struct RigDeviceEntry {
    kind: String,
    backend: &'static str,
    used: bool,
}

#[derive(Debug, Serialize)]
struct Files {
    events: &'static str,
    telemetry: &'static str,
}

/// What was run and recorded.
#[derive(Debug, Serialize)]
pub(super) struct Stats {
    /// Session time at the end, s.
    pub session_s: f64,
    /// Control ticks run.
    pub ticks: u64,
    /// Telemetry rows written.
    pub telemetry_rows: u64,
    /// Events written.
    pub events: u64,
    /// Telemetry rows the control loop could not hand over.
    pub dropped_rows: u64,
    /// Events the control loop could not hand over.
    pub dropped_events: u64,
    /// Control ticks that missed their deadline (real time).
    pub deadline_overruns: u64,
    /// The latest a tick started after its deadline, s (real time).
    pub worst_lateness_s: f64,
    /// The control loop's wake-up lateness: quantiles, maximum, overruns
    /// and the histogram's buckets (real time only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wakeup_lateness: Option<crate::latency::Summary>,
}

/// One device as it started.
#[derive(Debug, Serialize)]
pub(super) struct DeviceEntry {
    name: String,
    kind: &'static str,
    /// The rig's backend: `simulated` or `canopen`.
    backend: &'static str,
    /// The plant is simulated (on CANopen: simulated drive nodes).
    simulated: bool,
    control_rate_hz: f64,
    envelope_at_start: Vec<LimitEntry>,
    actuators: Vec<ActuatorEntry>,
    parameters_at_start: Vec<ParamEntry>,
    protective_stop: StopEntry,
    /// Its bus's candump frame log in the recording (a device on CANopen).
    #[serde(skip_serializing_if = "Option::is_none")]
    frame_log: Option<String>,
}

#[derive(Debug, Serialize)]
struct LimitEntry {
    channel: &'static str,
    hardware: [f64; 2],
    in_force: [f64; 2],
}

#[derive(Debug, Serialize)]
struct ActuatorEntry {
    name: &'static str,
    unit: &'static str,
    max: f64,
}

#[derive(Debug, Serialize)]
struct ParamEntry {
    name: &'static str,
    unit: &'static str,
    value: f64,
}

#[derive(Debug, Serialize)]
struct StopEntry {
    safe_state: &'static str,
    bound_s: f64,
    settle_s: f64,
    rest: Vec<RestEntry>,
}

#[derive(Debug, Serialize)]
struct RestEntry {
    channel: &'static str,
    max: f64,
}

impl DeviceEntry {
    /// Device `name` of `kind` at the start: its envelope `env` in force and
    /// the parameters the patient set (`(index, value)`; the rest at their
    /// defaults).
    /// The same, its bus's frame log in the recording named.
    pub(super) fn with_frame_log(mut self, file: Option<String>) -> DeviceEntry {
        self.frame_log = file;
        self
    }

    pub(super) fn new(
        name: &str,
        kind: &dyn DeviceKind,
        backend: &'static str,
        simulated: bool,
        control_rate_hz: f64,
        env: &Envelope,
        from_patient: &[(usize, f64)],
    ) -> DeviceEntry {
        let spec = kind.spec();
        DeviceEntry {
            frame_log: None,
            name: name.to_string(),
            kind: spec.kind,
            backend,
            simulated,
            control_rate_hz,
            envelope_at_start: spec
                .limits
                .iter()
                .enumerate()
                .map(|(k, l)| {
                    let (lo, hi) = env.limit(k);
                    LimitEntry {
                        channel: l.channel,
                        hardware: [l.hw_min, l.hw_max],
                        in_force: [lo, hi],
                    }
                })
                .collect(),
            actuators: spec
                .actuators
                .iter()
                .map(|a| ActuatorEntry {
                    name: a.name,
                    unit: a.unit,
                    max: a.max,
                })
                .collect(),
            parameters_at_start: spec
                .params
                .iter()
                .enumerate()
                .map(|(k, p)| ParamEntry {
                    name: p.name,
                    unit: p.unit,
                    value: from_patient
                        .iter()
                        .find(|(j, _)| *j == k)
                        .map_or(p.default, |(_, v)| *v),
                })
                .collect(),
            protective_stop: StopEntry {
                safe_state: spec.stop.doc,
                bound_s: spec.stop.bound_s,
                settle_s: spec.stop.settle_s,
                rest: spec
                    .stop
                    .rest
                    .iter()
                    .map(|r| RestEntry {
                        channel: r.channel,
                        max: r.max,
                    })
                    .collect(),
            },
        }
    }
}

impl Manifest {
    /// The manifest of a session about to start: `stem` names the protocol,
    /// `started` is the UTC start, `devices` as they start.
    pub(super) fn at_start(
        opts: &SessionOptions,
        prepared: &Prepared,
        stem: &str,
        started: &str,
        telemetry_rate_hz: f64,
        devices: Vec<DeviceEntry>,
    ) -> Manifest {
        Manifest {
            format: FORMAT,
            thera_version: opts.version.clone(),
            started_utc: started.to_string(),
            host: host_name(),
            protocol: ProtocolEntry {
                path: opts.protocol_path.display().to_string(),
                name: stem.to_string(),
                description: protocol_description(&prepared.source),
                sha256: crate::sha256::hex(prepared.source.as_bytes()),
                source: prepared.source.clone(),
            },
            patient: PatientEntry {
                id: opts.patient.id().map(str::to_string),
                name: opts.patient.name.clone(),
                description: opts.patient.description.clone(),
                path: opts.patient.path.as_ref().map(|p| p.display().to_string()),
                profile: opts.patient.table.clone(),
            },
            seed: opts.seed,
            clock: match opts.clock {
                ClockKind::Virtual => "virtual",
                ClockKind::Realtime => "realtime",
            },
            telemetry_rate_hz,
            script_rate_hz: opts.script_rate_hz,
            max_duration_s: opts.max_duration_s,
            sets: opts.sets.clone(),
            rig: opts.rig.as_ref().map(|r| RigEntry {
                path: r.path.display().to_string(),
                name: r.name.clone(),
                devices: r
                    .devices
                    .iter()
                    .map(|(kind, b)| RigDeviceEntry {
                        kind: kind.clone(),
                        backend: b.name(),
                        used: devices.iter().any(|d| d.kind == kind),
                    })
                    .collect(),
            }),
            devices,
            files: FILES,
            outcome: RecordedOutcome::UNFINISHED,
            preflight: opts.preflight.clone(),
            doctor: (opts.clock == ClockKind::Realtime).then(DoctorEntry::now),
            parameters: None,
            stats: None,
            realtime: None,
            finished_utc: None,
        }
    }
}

/// This machine's name, as the manifest records it.
fn host_name() -> String {
    std::fs::read_to_string("/etc/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The manifest of a session that has not closed: the keys readers
    /// find, in the order written, and an outcome that says `unfinished`
    /// with the reason a manifest can say so for good.
    fn unfinished() -> Manifest {
        Manifest {
            format: FORMAT,
            thera_version: "0".into(),
            started_utc: "2026-12-17T07:00:00Z".into(),
            host: "h".into(),
            protocol: ProtocolEntry {
                path: "p.rhai".into(),
                name: "p".into(),
                description: String::new(),
                sha256: String::new(),
                source: String::new(),
            },
            patient: PatientEntry {
                id: None,
                name: "default".into(),
                description: String::new(),
                path: None,
                profile: toml::Table::new(),
            },
            seed: 1,
            clock: "virtual",
            telemetry_rate_hz: 100.0,
            script_rate_hz: 100.0,
            max_duration_s: 60.0,
            sets: BTreeMap::new(),
            devices: Vec::new(),
            rig: None,
            files: FILES,
            outcome: RecordedOutcome::UNFINISHED,
            preflight: None,
            doctor: None,
            parameters: None,
            stats: None,
            realtime: None,
            finished_utc: None,
        }
    }

    fn keys(v: &serde_json::Value) -> Vec<String> {
        v.as_object().expect("an object").keys().cloned().collect()
    }

    #[test]
    fn an_unfinished_manifest_says_so_and_holds_no_end() {
        let v = serde_json::to_value(unfinished()).unwrap();
        assert_eq!(
            keys(&v),
            [
                "format",
                "thera_version",
                "started_utc",
                "host",
                "protocol",
                "patient",
                "seed",
                "clock",
                "telemetry_rate_hz",
                "script_rate_hz",
                "max_duration_s",
                "sets",
                "devices",
                "files",
                "outcome"
            ]
        );
        assert_eq!(
            v["outcome"],
            serde_json::json!({"code": "unfinished", "detail": UNFINISHED})
        );
        assert_eq!(v["format"], "thera-session/1");
    }

    #[test]
    fn a_closed_manifest_adds_its_end_after_the_outcome() {
        let mut m = unfinished();
        m.outcome = RecordedOutcome::Closed(Outcome {
            code: "completed",
            detail: "protocol completed".into(),
            exit_code: 0,
        });
        m.preflight = Some(Preflight::skipped("--skip-preflight"));
        m.parameters = Some(Vec::new());
        m.stats = Some(Stats {
            session_s: 1.0,
            ticks: 1000,
            telemetry_rows: 100,
            events: 3,
            dropped_rows: 0,
            dropped_events: 0,
            deadline_overruns: 0,
            worst_lateness_s: 0.0,
            wakeup_lateness: None,
        });
        m.finished_utc = Some("2026-12-17T07:00:01Z".into());
        let v = serde_json::to_value(m).unwrap();
        let k = keys(&v);
        assert_eq!(
            k[k.len() - 5..],
            [
                "outcome",
                "preflight",
                "parameters",
                "stats",
                "finished_utc"
            ]
        );
        assert_eq!(
            v["outcome"],
            serde_json::json!({"code": "completed", "detail": "protocol completed", "exit_code": 0})
        );
        assert_eq!(
            v["preflight"],
            serde_json::json!({"skipped": true, "by": "--skip-preflight"})
        );
        assert_eq!(v["stats"]["telemetry_rows"], 100);
    }
}
