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

impl Description {
    fn new<const N: usize>(text: String, fields: [(&'static str, Value); N]) -> Description {
        Description {
            text,
            fields: fields.into(),
        }
    }
}

impl SessionDevices {
    /// An event in words and as recorded fields.
    pub fn describe(&self, kind: &EventKind) -> Description {
        use Description as D;
        match kind {
            EventKind::PhaseBegin { name } => {
                D::new(format!("phase {name} begins"), [("phase", json!(name))])
            }
            EventKind::PhaseEnd { name, status } => D::new(
                format!("phase {name} ends ({status})"),
                [("phase", json!(name)), ("status", json!(status))],
            ),
            EventKind::Log { msg } => D::new(msg.clone(), [("message", json!(msg))]),
            EventKind::Mark { label } => {
                D::new(format!("mark: {label}"), [("label", json!(label))])
            }
            EventKind::Activity { name } => D::new(
                format!("patient activity: {name}"),
                [("activity", json!(name))],
            ),
            EventKind::ProtocolParam {
                name,
                value,
                source,
            } => D::new(
                format!("protocol parameter {name} = {} ({source})", fmt_num(*value)),
                [
                    ("name", json!(name)),
                    ("value", json!(value)),
                    ("source", json!(source)),
                ],
            ),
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
                D::new(
                    format!(
                        "{d}.{} {} -> {} {} (by {})",
                        p.name,
                        fmt_num(*old),
                        fmt_num(*value),
                        p.unit,
                        by.name()
                    ),
                    [
                        ("device", json!(d)),
                        ("param", json!(p.name)),
                        ("unit", json!(p.unit)),
                        ("old", json!(old)),
                        ("new", json!(value)),
                        ("by", json!(by.name())),
                    ],
                )
            }
            EventKind::Mode(ModeChange { device, mode, by }) => {
                let (d, s) = self.dev(*device);
                let mode = s.modes[*mode].name;
                D::new(
                    format!("{d}: mode {mode} (by {})", by.name()),
                    [
                        ("device", json!(d)),
                        ("mode", json!(mode)),
                        ("by", json!(by.name())),
                    ],
                )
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
                let channel = s.limits[*limit].channel;
                D::new(
                    format!(
                        "{d}: {channel} limited to {} .. {} (by {})",
                        applied.0,
                        applied.1,
                        by.name()
                    ),
                    [
                        ("device", json!(d)),
                        ("channel", json!(channel)),
                        ("requested", json!([requested.0, requested.1])),
                        ("applied", json!([applied.0, applied.1])),
                        ("by", json!(by.name())),
                    ],
                )
            }
            EventKind::Primitive(
                start @ PrimitiveStart {
                    device, primitive, ..
                },
            ) => {
                let (d, s) = self.dev(*device);
                let name = s.primitives[*primitive].name;
                let args = start.args();
                D::new(
                    format!(
                        "{d}.{name}({})",
                        args.iter()
                            .map(|a| fmt_num(*a))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                    [
                        ("device", json!(d)),
                        ("primitive", json!(name)),
                        ("args", json!(args)),
                    ],
                )
            }
            EventKind::MotionEnd {
                device,
                primitive,
                error,
            } => {
                let (d, s) = self.dev(*device);
                let p = &s.primitives[*primitive];
                let unit = s
                    .channel_index(p.tracking.first().map_or("", |t| t.1))
                    .map_or("", |i| s.telemetry_column(i).1);
                let on_target = *error <= p.tolerance;
                let text = if on_target {
                    format!("{d}.{} ended on target ({error:.2} {unit})", p.name)
                } else {
                    format!(
                        "{d}.{} ended {} {unit} from its reference, beyond its tolerance of {} {unit}",
                        p.name,
                        fmt_beyond(*error, p.tolerance),
                        fmt_num(p.tolerance)
                    )
                };
                D::new(
                    text,
                    [
                        ("device", json!(d)),
                        ("primitive", json!(p.name)),
                        ("tracking_error", json!(round6(*error))),
                        ("tolerance", json!(p.tolerance)),
                        ("on_target", json!(on_target)),
                    ],
                )
            }
            EventKind::Clamped { device, what } => {
                let d = self.dev(*device).0;
                D::new(
                    format!("{d}: {what}"),
                    [("device", json!(d)), ("what", json!(what))],
                )
            }
            EventKind::CommandClamp {
                device,
                actuator,
                requested,
                applied,
            } => {
                let (d, s) = self.dev(*device);
                let actuator = s.actuators[*actuator].name;
                D::new(
                    format!("{d}: {actuator} command clamped from {requested:.2} to {applied:.2}"),
                    [
                        ("device", json!(d)),
                        ("actuator", json!(actuator)),
                        ("requested", json!(round6(*requested))),
                        ("applied", json!(round6(*applied))),
                    ],
                )
            }
            EventKind::Notice { device, notice } => {
                let d = self.dev(*device).0;
                D::new(
                    format!("{d}: {} ({:.3})", notice.what, notice.value),
                    [
                        ("device", json!(d)),
                        ("code", json!(notice.code)),
                        ("message", json!(notice.what)),
                        ("value", json!(round6(notice.value))),
                    ],
                )
            }
            EventKind::Safety { device, fault } => {
                let d = self.dev(*device).0;
                let message = self.fault_text(*device, fault);
                D::new(
                    format!("{d}: {message}"),
                    [
                        ("device", json!(d)),
                        ("fault", json!(fault.code())),
                        ("message", json!(message)),
                        ("tripped", self.tripped(*device, fault)),
                    ],
                )
            }
            EventKind::StopBegin { device, cause } => {
                let d = self.dev(*device).0;
                let message = self.cause_text(cause);
                D::new(
                    format!("{d}: protective stop begins ({message})"),
                    [
                        ("device", json!(d)),
                        ("cause", json!(cause.code())),
                        ("message", json!(message)),
                    ],
                )
            }
            EventKind::StopReached {
                device,
                after_s,
                bound_s,
                settle_s,
            } => {
                let d = self.dev(*device).0;
                D::new(
                    format!(
                        "{d}: safe state reached after {after_s:.3} s (bound {bound_s} s; measured at rest for {settle_s} s)"
                    ),
                    [
                        ("device", json!(d)),
                        ("after_s", json!(round6(*after_s))),
                        ("bound_s", json!(bound_s)),
                        ("settle_s", json!(settle_s)),
                    ],
                )
            }
            EventKind::IgnoredAfterStop { device, what } => {
                let d = self.dev(*device).0;
                D::new(
                    format!("{d}: {what} ignored after the protective stop"),
                    [("device", json!(d)), ("what", json!(what))],
                )
            }
            EventKind::Pause { paused, by } => D::new(
                format!(
                    "session {} (by {})",
                    if *paused { "paused" } else { "resumed" },
                    by.name()
                ),
                [("by", json!(by.name()))],
            ),
            EventKind::Abort { reason } => {
                D::new(format!("abort: {reason}"), [("reason", json!(reason))])
            }
            EventKind::ScriptError {
                message,
                line,
                column,
            } => D::new(
                format!("script error at {line}:{column}: {message}"),
                [
                    ("message", json!(message)),
                    ("line", json!(line)),
                    ("column", json!(column)),
                ],
            ),
            EventKind::PlantEnd {
                device,
                reached,
                what,
            } => {
                let d = self.dev(*device).0;
                D::new(
                    format!(
                        "{d}: {} {what}",
                        if *reached {
                            "drives left in their end state:"
                        } else {
                            "END STATE NOT REACHED:"
                        }
                    ),
                    [
                        ("device", json!(d)),
                        ("reached", json!(reached)),
                        ("message", json!(what)),
                    ],
                )
            }
            EventKind::SessionEnd { outcome, detail } => D::new(
                format!("session end: {outcome} — {detail}"),
                [("outcome", json!(outcome)), ("detail", json!(detail))],
            ),
        }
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
        for (key, value) in self.describe(&e.kind).fields {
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
