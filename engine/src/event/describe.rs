//! Events in words and as the fields `events.jsonl` records, from one
//! description of each: the match in [`SessionDevices::describe`] resolves
//! an event's indexes to names once and says both there, side by side.

use serde_json::{json, Map, Value};

use super::{Event, EventKind, LimitRequest, ModeChange, ParamChange, PrimitiveStart};
use crate::spec::SessionDevices;
use crate::supervisor::{Fault, StopCause};

/// One event described: in words, and as the fields recorded after its
/// time and type.
#[derive(Debug, Clone, PartialEq)]
pub struct Description {
    /// The event in one line of text (the monitor's event log, the report).
    pub text: String,
    /// The recorded fields, in the order they are written.
    pub fields: Vec<(&'static str, Value)>,
}

impl SessionDevices {
    /// An event in words and as recorded fields. The words are made from
    /// the fields ([`SessionDevices::recorded_text`]), so that a recording
    /// read back (a replay) shows each event as the session showed it.
    pub fn describe(&self, kind: &EventKind) -> Description {
        let fields = self.fields(kind);
        let mut object = Map::new();
        for (key, value) in &fields {
            object.insert((*key).into(), value.clone());
        }
        Description {
            text: self.text_of(kind.code(), &object),
            fields,
        }
    }

    /// The fields recorded of an event, after its time and type.
    fn fields(&self, kind: &EventKind) -> Vec<(&'static str, Value)> {
        match kind {
            EventKind::PhaseBegin { name } => vec![("phase", json!(name))],
            EventKind::PhaseEnd { name, status } => {
                vec![("phase", json!(name)), ("status", json!(status))]
            }
            EventKind::Log { msg } => vec![("message", json!(msg))],
            EventKind::Mark { label } => vec![("label", json!(label))],
            EventKind::Activity { name } => vec![("activity", json!(name))],
            EventKind::ProtocolParam {
                name,
                value,
                source,
            } => vec![
                ("name", json!(name)),
                ("value", json!(value)),
                ("source", json!(source)),
            ],
            EventKind::Param {
                change:
                    ParamChange {
                        device,
                        param,
                        value,
                        by,
                    },
                old,
            } => {
                let (d, s) = self.dev(*device);
                let p = &s.params[*param];
                vec![
                    ("device", json!(d)),
                    ("param", json!(p.name)),
                    ("unit", json!(p.unit)),
                    ("old", json!(old)),
                    ("new", json!(value)),
                    ("by", json!(by.name())),
                ]
            }
            EventKind::Mode(ModeChange { device, mode, by }) => {
                let (d, s) = self.dev(*device);
                vec![
                    ("device", json!(d)),
                    ("mode", json!(s.modes[*mode].name)),
                    ("by", json!(by.name())),
                ]
            }
            EventKind::Limit {
                request:
                    LimitRequest {
                        device,
                        limit,
                        requested,
                        by,
                    },
                applied,
            } => {
                let (d, s) = self.dev(*device);
                vec![
                    ("device", json!(d)),
                    ("channel", json!(s.limits[*limit].channel)),
                    ("requested", json!([requested.0, requested.1])),
                    ("applied", json!([applied.0, applied.1])),
                    ("by", json!(by.name())),
                ]
            }
            EventKind::Primitive(
                start @ PrimitiveStart {
                    device, primitive, ..
                },
            ) => {
                let (d, s) = self.dev(*device);
                vec![
                    ("device", json!(d)),
                    ("primitive", json!(s.primitives[*primitive].name)),
                    ("args", json!(start.args())),
                ]
            }
            EventKind::MotionEnd {
                device,
                primitive,
                error,
            } => {
                let (d, s) = self.dev(*device);
                let p = &s.primitives[*primitive];
                vec![
                    ("device", json!(d)),
                    ("primitive", json!(p.name)),
                    ("tracking_error", json!(round6(*error))),
                    ("tolerance", json!(p.tolerance)),
                    ("on_target", json!(*error <= p.tolerance)),
                ]
            }
            EventKind::Clamped { device, what } => {
                vec![
                    ("device", json!(self.dev(*device).0)),
                    ("what", json!(what)),
                ]
            }
            EventKind::CommandClamp {
                device,
                actuator,
                requested,
                applied,
            } => {
                let (d, s) = self.dev(*device);
                vec![
                    ("device", json!(d)),
                    ("actuator", json!(s.actuators[*actuator].name)),
                    ("requested", json!(round6(*requested))),
                    ("applied", json!(round6(*applied))),
                ]
            }
            EventKind::Notice { device, notice } => vec![
                ("device", json!(self.dev(*device).0)),
                ("code", json!(notice.code)),
                ("message", json!(notice.what)),
                ("value", json!(round6(notice.value))),
            ],
            EventKind::Safety { device, fault } => vec![
                ("device", json!(self.dev(*device).0)),
                ("fault", json!(fault.code())),
                ("message", json!(self.fault_text(*device, fault))),
                ("tripped", self.tripped(*device, fault)),
            ],
            EventKind::StopBegin { device, cause } => vec![
                ("device", json!(self.dev(*device).0)),
                ("cause", json!(cause.code())),
                ("message", json!(self.cause_text(cause))),
            ],
            EventKind::StopReached {
                device,
                after_s,
                bound_s,
                settle_s,
            } => vec![
                ("device", json!(self.dev(*device).0)),
                ("after_s", json!(round6(*after_s))),
                ("bound_s", json!(bound_s)),
                ("settle_s", json!(settle_s)),
            ],
            EventKind::IgnoredAfterStop { device, what } => {
                vec![
                    ("device", json!(self.dev(*device).0)),
                    ("what", json!(what)),
                ]
            }
            EventKind::Pause { by, .. } => vec![("by", json!(by.name()))],
            EventKind::Abort { reason } => vec![("reason", json!(reason))],
            EventKind::ScriptError {
                message,
                line,
                column,
            } => vec![
                ("message", json!(message)),
                ("line", json!(line)),
                ("column", json!(column)),
            ],
            EventKind::ParkBegin { device, why } => {
                vec![("device", json!(self.dev(*device).0)), ("why", json!(why))]
            }
            EventKind::ParkEnd {
                device,
                at_rest,
                after_s,
                bound_s,
            } => vec![
                ("device", json!(self.dev(*device).0)),
                ("at_rest", json!(at_rest)),
                ("after_s", json!(round6(*after_s))),
                ("bound_s", json!(bound_s)),
            ],
            EventKind::PlantEnd {
                device,
                reached,
                what,
            } => vec![
                ("device", json!(self.dev(*device).0)),
                ("reached", json!(reached)),
                ("message", json!(what)),
            ],
            EventKind::SessionEnd { outcome, detail } => {
                vec![("outcome", json!(outcome)), ("detail", json!(detail))]
            }
        }
    }

    /// A recorded event (one line of `events.jsonl`) in the words the
    /// session showed it in: the monitor's event log and the report's
    /// lines are made by this, live and read back alike. A field missing
    /// from the line (a recording cut or edited) shows as nothing, or as
    /// `?` for a number; an unknown type as its fields.
    pub fn recorded_text(&self, event: &Value) -> String {
        let empty = Map::new();
        let object = event.as_object().unwrap_or(&empty);
        self.text_of(event["type"].as_str().unwrap_or(""), object)
    }

    /// The words of an event of type `code` with recorded fields `f`.
    fn text_of(&self, code: &str, f: &Map<String, Value>) -> String {
        let s = |k: &str| f.get(k).and_then(Value::as_str).unwrap_or("");
        let x = |k: &str| f.get(k).and_then(Value::as_f64);
        let num = |k: &str| x(k).map_or("?".into(), fmt_num);
        let pair = |k: &str, i: usize| {
            f.get(k)
                .and_then(|v| v.get(i))
                .and_then(Value::as_f64)
                .map_or("?".into(), |v| v.to_string())
        };
        let fixed =
            |k: &str, decimals: usize| x(k).map_or("?".into(), |v| format!("{v:.decimals$}"));
        let d = s("device");
        match code {
            "phase_begin" => format!("phase {} begins", s("phase")),
            "phase_end" => format!("phase {} ends ({})", s("phase"), s("status")),
            "log" => s("message").to_string(),
            "mark" => format!("mark: {}", s("label")),
            "activity" => format!("patient activity: {}", s("activity")),
            "protocol_param" => format!(
                "protocol parameter {} = {} ({})",
                s("name"),
                num("value"),
                s("source")
            ),
            "param" => format!(
                "{d}.{} {} -> {} {} (by {})",
                s("param"),
                num("old"),
                num("new"),
                s("unit"),
                s("by")
            ),
            "mode" => format!("{d}: mode {} (by {})", s("mode"), s("by")),
            "limit" => format!(
                "{d}: {} limited to {} .. {} (by {})",
                s("channel"),
                pair("applied", 0),
                pair("applied", 1),
                s("by")
            ),
            "primitive" => format!(
                "{d}.{}({})",
                s("primitive"),
                f.get("args")
                    .and_then(Value::as_array)
                    .map(|a| a
                        .iter()
                        .map(|v| v.as_f64().map_or("?".into(), fmt_num))
                        .collect::<Vec<_>>()
                        .join(", "))
                    .unwrap_or_default()
            ),
            "motion_end" => {
                let unit = self.tracking_unit(d, s("primitive"));
                let error = x("tracking_error").unwrap_or(f64::NAN);
                let tolerance = x("tolerance").unwrap_or(f64::NAN);
                if f.get("on_target").and_then(Value::as_bool).unwrap_or(false) {
                    format!("{d}.{} ended on target ({error:.2} {unit})", s("primitive"))
                } else {
                    format!(
                        "{d}.{} ended {} {unit} from its reference, beyond its tolerance of {} {unit}",
                        s("primitive"),
                        fmt_beyond(error, tolerance),
                        fmt_num(tolerance)
                    )
                }
            }
            "clamped" => format!("{d}: {}", s("what")),
            "command_clamp" => format!(
                "{d}: {} command clamped from {} to {}",
                s("actuator"),
                fixed("requested", 2),
                fixed("applied", 2)
            ),
            "notice" => format!("{d}: {} ({})", s("message"), fixed("value", 3)),
            "safety" => format!("{d}: {}", s("message")),
            "stop_begin" => format!("{d}: protective stop begins ({})", s("message")),
            "stop_reached" => format!(
                "{d}: safe state reached after {} s (bound {} s; measured at rest for {} s)",
                fixed("after_s", 3),
                x("bound_s").map_or("?".into(), |v| v.to_string()),
                x("settle_s").map_or("?".into(), |v| v.to_string())
            ),
            "ignored_after_stop" => format!("{d}: {} ignored after the protective stop", s("what")),
            "pause" => format!("session paused (by {})", s("by")),
            "resume" => format!("session resumed (by {})", s("by")),
            "abort" => format!("abort: {}", s("reason")),
            "script_error" => format!(
                "script error at {}:{}: {}",
                x("line").unwrap_or(0.0),
                x("column").unwrap_or(0.0),
                s("message")
            ),
            "park_begin" => format!(
                "{d}: lowered to its rest before it is let go ({})",
                s("why")
            ),
            "park_end" => {
                if f.get("at_rest").and_then(Value::as_bool).unwrap_or(false) {
                    format!(
                        "{d}: at its rest {} s into the lowering",
                        fixed("after_s", 3)
                    )
                } else {
                    format!(
                        "{d}: NOT AT REST within the lowering's {} s: let go where it is",
                        x("bound_s").map_or("?".into(), |v| v.to_string())
                    )
                }
            }
            "plant_end" => format!(
                "{d}: {} {}",
                if f.get("reached").and_then(Value::as_bool).unwrap_or(false) {
                    "drives left in their end state:"
                } else {
                    "END STATE NOT REACHED:"
                },
                s("message")
            ),
            "session_end" => format!("session end: {} — {}", s("outcome"), s("detail")),
            other => format!("{other} {}", Value::Object(f.clone())),
        }
    }

    /// The unit of the channel primitive `primitive` of device `device`
    /// tracks (`""` when the session has no such device or primitive).
    fn tracking_unit(&self, device: &str, primitive: &str) -> &'static str {
        let Some((_, s)) = self.devices.iter().find(|(n, _)| n == device) else {
            return "";
        };
        s.primitives
            .iter()
            .find(|p| p.name == primitive)
            .and_then(|p| s.channel_index(p.tracking.first().map_or("", |t| t.1)))
            .map_or("", |i| s.telemetry_column(i).1)
    }

    /// An event as one line of text, for the monitor's event log and the
    /// report's safety section.
    pub fn event_text(&self, e: &Event) -> String {
        self.describe(&e.kind).text
    }

    /// An event as the JSON object `events.jsonl` records: its time and
    /// type, then its fields.
    pub fn event_json(&self, e: &Event) -> Value {
        let mut object = Map::new();
        object.insert("t".into(), json!(round6(e.t)));
        object.insert("type".into(), json!(e.kind.code()));
        for (key, value) in self.fields(&e.kind) {
            object.insert(key.into(), value);
        }
        Value::Object(object)
    }

    /// Render a stop cause in words.
    pub fn cause_text(&self, cause: &StopCause) -> String {
        match cause {
            StopCause::Completed => "protocol completed".into(),
            StopCause::Fault { device, fault } => {
                format!(
                    "{}: {}",
                    self.dev(*device).0,
                    self.fault_text(*device, fault)
                )
            }
            StopCause::ScriptAbort => "abort() called by the protocol".into(),
            StopCause::ScriptError => "script error".into(),
            StopCause::ScriptLimit => "script exceeded a sandbox limit".into(),
            StopCause::SessionTimeLimit => "session reached its maximum length".into(),
            StopCause::Operator => "operator pressed stop".into(),
            StopCause::Signal(s) => match s {
                1 => "stopped by SIGHUP (the terminal closed)".to_string(),
                2 => "stopped by SIGINT (Ctrl-C)".to_string(),
                3 => "stopped by SIGQUIT".to_string(),
                15 => "stopped by SIGTERM".to_string(),
                s => format!("stopped by signal {s}"),
            },
            StopCause::MonitorLost => "the monitor stopped responding".into(),
            StopCause::ScriptLost => "the script thread stopped responding".into(),
            StopCause::ControlLost => "a session thread failed".into(),
            StopCause::RecorderLost => "the recording could not be written".into(),
            StopCause::RecorderBehind => {
                "the recording fell behind (the disk did not keep up with the telemetry)".into()
            }
        }
    }

    /// The values that tripped a fault, as recorded fields: the channel,
    /// its value and the limits in force; the stale sample's age in ticks,
    /// in session time and the loop's own lateness meanwhile; the plant's
    /// code.
    fn tripped(&self, device: usize, fault: &Fault) -> Value {
        let (_, spec) = self.dev(device);
        match fault {
            Fault::OutOfEnvelope {
                limit,
                value,
                min,
                max,
                ..
            } => {
                let (channel, unit) = limit_channel(spec, *limit);
                json!({"channel": channel, "value": round6(*value), "min": min, "max": max, "unit": unit})
            }
            Fault::NonFiniteSensor { sensor } => json!({ "sensor": sensor }),
            Fault::NonFiniteTelemetry { channel } => {
                json!({ "channel": spec.telemetry_column(*channel).0 })
            }
            Fault::NonFiniteCommand { actuator } => {
                json!({ "actuator": spec.actuators[*actuator].name })
            }
            Fault::StaleSensor {
                ticks,
                wake_late_max_us,
            } => json!({
                "ticks": ticks,
                "session_s": round6(f64::from(*ticks) / spec.control_rate_hz),
                "wake_late_max_us": wake_late_max_us.map(round6),
            }),
            Fault::Plant { code, what } => json!({ "code": code, "what": what }),
            Fault::StopBoundExceeded { bound_s } => json!({ "bound_s": bound_s }),
        }
    }

    /// Render a fault in words.
    pub fn fault_text(&self, device: usize, fault: &Fault) -> String {
        let (_, spec) = self.dev(device);
        match fault {
            Fault::OutOfEnvelope {
                limit,
                value,
                min,
                max,
                ..
            } => {
                let (channel, unit) = limit_channel(spec, *limit);
                format!("{channel} = {value:.3} {unit} left the envelope {min} .. {max} {unit}")
            }
            Fault::NonFiniteSensor { sensor } => {
                format!("sensor #{sensor} read a non-finite value")
            }
            Fault::NonFiniteTelemetry { channel } => format!(
                "channel {} is not finite",
                spec.telemetry_column(*channel).0
            ),
            Fault::NonFiniteCommand { actuator } => format!(
                "the controller commanded a non-finite {}",
                spec.actuators[*actuator].name
            ),
            Fault::StaleSensor {
                ticks,
                wake_late_max_us,
            } => {
                let period_ms = 1000.0 / spec.control_rate_hz;
                let mut s = format!(
                    "no new sensor sample for {ticks} ticks ({:.0} ms of session time)",
                    f64::from(*ticks) * period_ms
                );
                if let Some(late) = wake_late_max_us {
                    let late_ms = late / 1000.0;
                    s += &if late_ms >= period_ms {
                        format!("; the control loop woke up to {late_ms:.1} ms late meanwhile: the host's timing, not only the sensor")
                    } else {
                        format!("; the control loop woke on time meanwhile (at most {late_ms:.3} ms late): the sensor's own silence")
                    };
                }
                s
            }
            Fault::Plant { code, what } => format!("plant fault {code}: {what}"),
            Fault::StopBoundExceeded { bound_s } => {
                format!("safe state not measured within {bound_s} s; commands held to their safe-state limits")
            }
        }
    }
}

/// A number for text meant to be read: at most four decimals, without
/// trailing zeros (`0.12`, not `0.12000000000000001`; `-6.6667`, not
/// `-6.666666666666667`). The recording's JSON keeps the full value.
pub fn fmt_num(x: f64) -> String {
    let s = format!("{x:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// `x`, known to exceed `bound`, with as many decimals as it takes for
/// the text to show that it does (`2.004` beyond `2`, not `2.00`), and at
/// least two; at most nine, past which the two are the same to a reader.
pub fn fmt_beyond(x: f64, bound: f64) -> String {
    let mut decimals = 2;
    loop {
        let s = format!("{x:.decimals$}");
        let shown: f64 = s.parse().unwrap_or(x);
        if shown > bound || decimals >= 9 {
            return s;
        }
        decimals += 1;
    }
}

/// Round to microsecond-level precision for the event log (stable text).
fn round6(x: f64) -> f64 {
    if x.is_finite() {
        (x * 1e6).round() / 1e6
    } else {
        x
    }
}

/// The channel limit `limit` of `spec` bounds, and its unit.
fn limit_channel(spec: &crate::spec::DeviceSpec, limit: usize) -> (&'static str, &'static str) {
    let l = &spec.limits[limit];
    let unit = spec
        .channel_index(l.channel)
        .map(|c| spec.telemetry_column(c).1)
        .unwrap_or("");
    (l.channel, unit)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::Notice;
    use crate::event::{Origin, MAX_ARGS};
    use crate::spec::{
        ActuatorSpec, ChannelSpec, DeviceSpec, LimitKind, LimitSpec, ModeSpec, ParamSpec,
        PrimitiveSpec, StopSpec,
    };
    use crate::supervisor::{Fault, StopCause};

    static ARM: DeviceSpec = DeviceSpec {
        kind: "arm",
        doc: "",
        control_rate_hz: 1000.0,
        modes: &[ModeSpec {
            name: "position",
            doc: "",
        }],
        params: &[ParamSpec {
            name: "gain",
            unit: "Nm/deg",
            min: 0.0,
            max: 2.0,
            default: 0.5,
            live: true,
            doc: "",
        }],
        channels: &[ChannelSpec {
            name: "angle",
            unit: "deg",
            decimals: 2,
            doc: "",
        }],
        limits: &[LimitSpec {
            channel: "angle",
            kind: LimitKind::Position,
            hw_min: -5.0,
            hw_max: 120.0,
            doc: "",
        }],
        actuators: &[ActuatorSpec {
            name: "motor",
            unit: "Nm",
            max: 40.0,
            doc: "",
        }],
        primitives: &[PrimitiveSpec {
            name: "move_to",
            args: &["angle", "duration"],
            modes: &["position"],
            doc: "",
            tracking: &[("reference", "angle")],
            tolerance: 2.0,
            speed_param: None,
        }],
        stop: StopSpec {
            doc: "",
            bound_s: 0.3,
            settle_s: 0.2,
            rest: &[],
            park: None,
        },
        monitor: &["angle"],
    };

    /// Every kind of event, and the words the session shows it in.
    fn every_kind() -> Vec<(EventKind, &'static str)> {
        let mut args = [0.0; MAX_ARGS];
        args[0] = 20.0 / 3.0;
        args[1] = 2.5;
        let fault = Fault::OutOfEnvelope {
            limit: 0,
            kind: LimitKind::Position,
            value: 121.23456,
            min: -2.0,
            max: 120.0,
        };
        vec![
            (EventKind::PhaseBegin { name: "hold".into() }, "phase hold begins"),
            (
                EventKind::PhaseEnd {
                    name: "hold".into(),
                    status: "stopped",
                },
                "phase hold ends (stopped)",
            ),
            (EventKind::Log { msg: "hello".into() }, "hello"),
            (EventKind::Mark { label: "peak".into() }, "mark: peak"),
            (EventKind::Activity { name: "spasm" }, "patient activity: spasm"),
            (
                EventKind::ProtocolParam {
                    name: "step_deg".into(),
                    value: 0.1 + 0.2,
                    source: "--set",
                },
                "protocol parameter step_deg = 0.3 (--set)",
            ),
            (
                EventKind::Param {
                    change: ParamChange {
                        device: 0,
                        param: 0,
                        value: 0.55,
                        by: Origin::Operator,
                    },
                    old: 0.5,
                },
                "arm.gain 0.5 -> 0.55 Nm/deg (by operator)",
            ),
            (
                EventKind::Mode(ModeChange {
                    device: 0,
                    mode: 0,
                    by: Origin::Script,
                }),
                "arm: mode position (by script)",
            ),
            (
                EventKind::Limit {
                    request: LimitRequest {
                        device: 0,
                        limit: 0,
                        requested: (-10.0, 100.5),
                        by: Origin::Patient,
                    },
                    applied: (-5.0, 100.5),
                },
                "arm: angle limited to -5 .. 100.5 (by patient)",
            ),
            (
                EventKind::Primitive(PrimitiveStart {
                    device: 0,
                    primitive: 0,
                    args,
                    n: 2,
                }),
                "arm.move_to(6.6667, 2.5)",
            ),
            (
                EventKind::MotionEnd {
                    device: 0,
                    primitive: 0,
                    error: 0.123,
                },
                "arm.move_to ended on target (0.12 deg)",
            ),
            (
                EventKind::MotionEnd {
                    device: 0,
                    primitive: 0,
                    error: 2.004,
                },
                "arm.move_to ended 2.004 deg from its reference, beyond its tolerance of 2 deg",
            ),
            (
                EventKind::Clamped {
                    device: 0,
                    what: "move_to clamped".into(),
                },
                "arm: move_to clamped",
            ),
            (
                EventKind::CommandClamp {
                    device: 0,
                    actuator: 0,
                    requested: 61.5,
                    applied: 40.0,
                },
                "arm: motor command clamped from 61.50 to 40.00",
            ),
            (
                EventKind::Notice {
                    device: 0,
                    notice: Notice {
                        code: "near_singularity",
                        what: "near a singularity",
                        value: 0.0421,
                    },
                },
                "arm: near a singularity (0.042)",
            ),
            (
                EventKind::Safety { device: 0, fault },
                "arm: angle = 121.235 deg left the envelope -2 .. 120 deg",
            ),
            (
                EventKind::StopBegin {
                    device: 0,
                    cause: StopCause::Fault { device: 0, fault },
                },
                "arm: protective stop begins (arm: angle = 121.235 deg left the envelope -2 .. 120 deg)",
            ),
            (
                EventKind::StopReached {
                    device: 0,
                    after_s: 0.1234,
                    bound_s: 0.3,
                    settle_s: 0.2,
                },
                "arm: safe state reached after 0.123 s (bound 0.3 s; measured at rest for 0.2 s)",
            ),
            (
                EventKind::IgnoredAfterStop {
                    device: 0,
                    what: "move_to",
                },
                "arm: move_to ignored after the protective stop",
            ),
            (
                EventKind::Pause {
                    paused: true,
                    by: Origin::Operator,
                },
                "session paused (by operator)",
            ),
            (
                EventKind::Pause {
                    paused: false,
                    by: Origin::Operator,
                },
                "session resumed (by operator)",
            ),
            (EventKind::Abort { reason: "pain".into() }, "abort: pain"),
            (
                EventKind::ScriptError {
                    message: "oops".into(),
                    line: 12,
                    column: 3,
                },
                "script error at 12:3: oops",
            ),
            (
                EventKind::PlantEnd {
                    device: 0,
                    reached: true,
                    what: "disabled".into(),
                },
                "arm: drives left in their end state: disabled",
            ),
            (
                EventKind::PlantEnd {
                    device: 0,
                    reached: false,
                    what: "still enabled".into(),
                },
                "arm: END STATE NOT REACHED: still enabled",
            ),
            (
                EventKind::SessionEnd {
                    outcome: "completed".into(),
                    detail: "protocol completed".into(),
                },
                "session end: completed — protocol completed",
            ),
        ]
    }

    /// A recording read back shows every event in the session's own words:
    /// the text is made from the recorded line, and the line written to
    /// `events.jsonl` and parsed again gives the same text.
    #[test]
    fn every_event_reads_back_from_its_recorded_line_in_the_session_s_words() {
        let layout = SessionDevices {
            devices: vec![("arm".into(), &ARM)],
        };
        for (kind, words) in every_kind() {
            let e = Event { t: 1.5, kind };
            assert_eq!(layout.event_text(&e), words, "{:?}", e.kind);
            let line = layout.event_json(&e).to_string();
            let read: Value = serde_json::from_str(&line).unwrap();
            assert_eq!(layout.recorded_text(&read), words, "{line}");
        }
    }

    /// A line that lacks its fields, or has an unknown type, still reads
    /// as something, never as a panic.
    #[test]
    fn a_damaged_line_reads_as_what_it_holds() {
        let layout = SessionDevices {
            devices: vec![("arm".into(), &ARM)],
        };
        let v: Value = serde_json::from_str(r#"{"t":1,"type":"param","device":"arm"}"#).unwrap();
        assert_eq!(layout.recorded_text(&v), "arm. ? -> ?  (by )");
        let v: Value = serde_json::from_str(r#"{"t":1,"type":"later","x":2}"#).unwrap();
        assert!(layout.recorded_text(&v).starts_with("later {"));
        assert_eq!(layout.recorded_text(&json!([1, 2])), " {}");
    }

    #[test]
    fn a_value_beyond_its_bound_is_shown_beyond_it() {
        assert_eq!(fmt_beyond(2.004, 2.0), "2.004");
        assert_eq!(fmt_beyond(2.5, 2.0), "2.50");
        assert_eq!(fmt_beyond(2.000_03, 2.0), "2.00003");
        assert_eq!(fmt_beyond(-1.5, -2.0), "-1.50");
    }

    #[test]
    fn numbers_in_text_are_shown_to_four_decimals_at_most() {
        assert_eq!(fmt_num(0.12000000000000001), "0.12");
        assert_eq!(fmt_num(-6.666666666666667), "-6.6667");
        assert_eq!(fmt_num(0.888888888888889), "0.8889");
        assert_eq!(fmt_num(30.0), "30");
        assert_eq!(fmt_num(-0.00001), "0");
        assert_eq!(fmt_num(2.5), "2.5");
    }
}
