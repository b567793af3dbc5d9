//! Text for `thera devices` and `thera api`: the device catalogue and the
//! script API reference, generated from the same specs the engine validates
//! against, so the documentation cannot drift from the code.

use serde_json::{json, Value};
use thera_engine::device::{Activity, DeviceKind};
use thera_engine::spec::LimitKind;

/// The device catalogue as text.
pub fn devices_text(kinds: &[&'static dyn DeviceKind]) -> String {
    let mut s = String::new();
    for k in kinds {
        let d = k.spec();
        s += &format!("{} — {}\n", d.kind, d.doc);
        s += &format!("  control rate {} Hz\n", d.control_rate_hz);
        s += "  modes\n";
        for m in d.modes {
            s += &format!("    {:<14} {}\n", m.name, m.doc);
        }
        s += "  parameters (read/write)\n";
        s += &format!(
            "    {:<16} {:<10} {:>8} {:>8} {:>8}  live  description\n",
            "name", "unit", "min", "max", "default"
        );
        for p in d.params {
            s += &format!(
                "    {:<16} {:<10} {:>8} {:>8} {:>8}  {:<4}  {}\n",
                p.name,
                p.unit,
                p.min,
                p.max,
                p.default,
                if p.live { "yes" } else { "no" },
                p.doc
            );
        }
        s += "  telemetry (read-only)\n";
        for c in d.channels {
            s += &format!("    {:<16} {:<8} {}\n", c.name, c.unit, c.doc);
        }
        for a in d.actuators {
            s += &format!(
                "    {:<16} {:<8} actuator command after the supervisor's clamp (±{} {}): {}\n",
                a.name, a.unit, a.max, a.unit, a.doc
            );
        }
        s += "  envelope (hardware; patient profiles and limit() only narrow it)\n";
        for l in d.limits {
            let kind = match l.kind {
                LimitKind::Position => "range of motion",
                LimitKind::Speed => "speed",
                LimitKind::Load => "load",
            };
            s += &format!(
                "    {:<16} {:>8} .. {:<8} {:<16} {}\n",
                l.channel, l.hw_min, l.hw_max, kind, l.doc
            );
        }
        s += "  motion primitives\n";
        for p in d.primitives {
            s += &format!(
                "    {}({})  [modes: {}]  {}\n",
                p.name,
                p.args.join(", "),
                p.modes.join(", "),
                p.doc
            );
        }
        s += &format!("  protective stop: {}\n", d.stop.doc);
        let rest = d
            .stop
            .rest
            .iter()
            .map(|r| {
                let unit = d
                    .channel_index(r.channel)
                    .map_or("", |i| d.telemetry_column(i).1);
                format!("|{}| <= {} {unit}", r.channel, r.max)
            })
            .collect::<Vec<_>>()
            .join(", ");
        s += &format!(
            "    safe state reached when measured: {rest}, held {} s, within {} s of the stop;\n    \
             the recording goes on until then, at most {} s\n",
            d.stop.settle_s,
            d.stop.bound_s,
            d.stop.record_max_s()
        );
        if let Some(p) = d.stop.park {
            s += &format!("  lowered to rest before it is let go: {}\n", p.doc);
        }
        match canopen_map(d.kind) {
            Some(m) => {
                s += &format!(
                    "  CANopen (rig backend \"canopen\"): {}\n    \
                     on CANopen the protective stop is the supervisor's, its commands in the drives' RPDOs; \
                     at the session's end, at rest, the drives are left in the safe state in drive terms: {} \
                     (read back from each statusword and recorded);\n    \
                     without the master (Thera killed, its host hung, the cable pulled): {} (set and read back at bring-up)\n\n",
                    m.doc,
                    m.end.doc(),
                    m.end.without_master_doc()
                );
            }
            None => s += "  CANopen: no CANopen map yet: simulated only\n\n",
        }
    }
    s
}

/// One drive of a rig device, as `thera devices --rig` tells it: (device,
/// drive, node, hold, end state, without the master, refusal).
struct DriveHold {
    device: String,
    drive: String,
    node: u8,
    hold: thera_engine::rig::Hold,
    end: thera_devices::canopen::SafeEnd,
    refused: Option<String>,
}

/// Every CANopen drive of `rig` with its hold.
fn rig_holds(rig: &thera_engine::rig::Rig) -> Vec<DriveHold> {
    use thera_engine::rig::Backend;
    let mut out = Vec::new();
    for (kind, b) in &rig.devices {
        let (Backend::Canopen(dev), Some(map)) = (b, canopen_map(kind)) else {
            continue;
        };
        let refused = thera_devices::canopen::check_holds(map, dev)
            .err()
            .map(|e| e.to_string());
        for (name, d) in &dev.drives {
            out.push(DriveHold {
                device: kind.clone(),
                drive: name.clone(),
                node: d.node,
                hold: d.hold,
                end: map.end.with(d.hold),
                refused: refused.clone(),
            });
        }
    }
    out
}

/// How each drive of `rig` holds its load without Thera, as text.
pub fn rig_holds_text(rig: &thera_engine::rig::Rig) -> String {
    let mut s = format!(
        "{} ({}): how each drive's load is held
",
        rig.name,
        rig.path.display()
    );
    let holds = rig_holds(rig);
    if holds.is_empty() {
        s += "  no CANopen drives: every device is simulated
";
    }
    for h in &holds {
        s += &format!(
            "  {}.{} (node {}): hold = \"{}\": {}\n    at the session's end: {}\n    without the master: {}\n",
            h.device,
            h.drive,
            h.node,
            h.hold.key(),
            h.hold.doc(),
            h.end.doc(),
            h.end.without_master_doc()
        );
        if let Some(r) = &h.refused {
            s += &format!("    REFUSED on a real bus: {r}\n");
        }
    }
    s
}

/// The same as JSON.
pub fn rig_holds_json(rig: &thera_engine::rig::Rig) -> Value {
    Value::Array(
        rig_holds(rig)
            .iter()
            .map(|h| {
                json!({
                    "device": h.device, "drive": h.drive, "node": h.node,
                    "hold": h.hold.key(), "hold_doc": h.hold.doc(),
                    "end_state": h.end.doc(), "without_master": h.end.without_master_doc(),
                    "abort_connection_option": h.end.abort_option().code(),
                    "quick_stop_option": h.end.quick_stop_option().code(),
                    "refused": h.refused,
                })
            })
            .collect(),
    )
}

/// A kind's CANopen map, if it has one.
fn canopen_map(kind: &str) -> Option<&'static thera_devices::canopen::Map> {
    thera_devices::DEVICES
        .iter()
        .find(|(k, _, _)| k.spec().kind == kind)
        .and_then(|(_, _, map)| *map)
}

/// The device catalogue as JSON.
pub fn devices_json(kinds: &[&'static dyn DeviceKind]) -> Value {
    Value::Array(
        kinds
            .iter()
            .map(|k| {
                let d = k.spec();
                json!({
                    "kind": d.kind, "doc": d.doc, "control_rate_hz": d.control_rate_hz,
                    "modes": d.modes.iter().map(|m| json!({"name": m.name, "doc": m.doc})).collect::<Vec<_>>(),
                    "parameters": d.params.iter().map(|p| json!({"name": p.name, "unit": p.unit, "min": p.min, "max": p.max, "default": p.default, "live": p.live, "doc": p.doc})).collect::<Vec<_>>(),
                    "telemetry": (0..d.telemetry_len()).map(|i| { let (n, u, _) = d.telemetry_column(i); json!({"name": n, "unit": u}) }).collect::<Vec<_>>(),
                    "limits": d.limits.iter().map(|l| json!({"channel": l.channel, "min": l.hw_min, "max": l.hw_max})).collect::<Vec<_>>(),
                    "actuators": d.actuators.iter().map(|a| json!({"name": a.name, "unit": a.unit, "max": a.max})).collect::<Vec<_>>(),
                    "primitives": d.primitives.iter().map(|p| json!({"name": p.name, "args": p.args, "modes": p.modes})).collect::<Vec<_>>(),
                    "protective_stop": {"doc": d.stop.doc, "bound_s": d.stop.bound_s, "settle_s": d.stop.settle_s,
                        "rest": d.stop.rest.iter().map(|r| json!({"channel": r.channel, "max": r.max})).collect::<Vec<_>>(),
                        "record_max_s": d.stop.record_max_s(),
                        "park": d.stop.park.map(|p| json!({"doc": p.doc, "bound_s": p.bound_s, "settle_s": p.settle_s,
                            "rest": p.rest.iter().map(|r| json!({"channel": r.channel, "max": r.max})).collect::<Vec<_>>()}))},
                    "canopen": canopen_map(d.kind).map(|m| json!({"doc": m.doc, "end_state": m.end.doc(), "without_master": m.end.without_master_doc(), "abort_connection_option": m.end.abort_option().code()})),
                })
            })
            .collect(),
    )
}

/// What a motion primitive returns, for the API reference.
fn tracking_text(p: &thera_engine::spec::PrimitiveSpec) -> String {
    if p.tracking.is_empty() {
        return String::new();
    }
    let pairs = p
        .tracking
        .iter()
        .map(|(r, m)| format!("|{r} - {m}|"))
        .collect::<Vec<_>>()
        .join(", ");
    format!(
        " -> tracking error at its end (the larger of {pairs}; recorded, and reported when over {})",
        p.tolerance
    )
}

/// The script API reference.
pub fn api_text(kinds: &[&'static dyn DeviceKind]) -> String {
    let mut s = String::from(
        "Thera script API (Rhai). Angles in deg, time in s, force in N, torque in Nm, lengths in m.

  //! text                     leading //! lines: the protocol's description
  device(name) -> Device       the session's device of that name (kinds listed below)
  param(name, default)         a protocol parameter; `--set name=value` overrides it
  param(name, default, #{ min, max, unit, doc })
  phase(name, || { ... })      a named phase; its begin and end are recorded
  wait(secs)                   let session time pass
  wait_until(|| cond, timeout) -> bool   true if the condition held before the timeout;
                               conditions are evaluated at the script rate (100 Hz)
  now() -> float               session time, s
  log(msg)   mark(label)       recorded in events.jsonl (print() logs too)
  abort(reason)                protective stop, outcome `aborted`; cannot be caught
  activity(name)               what the patient is asked to do: ",
    );
    s += &Activity::ALL
        .iter()
        .map(|(_, n)| *n)
        .collect::<Vec<_>>()
        .join(", ");
    s += "
                               (drives the simulated patient; recorded on hardware)

Device handles
  dev.CHANNEL                  telemetry, read-only
  dev.PARAM / dev.PARAM = v    parameters, validated against their range
  dev.mode / dev.mode = \"m\"    the device's modes
  dev.stopped                  true once the protective stop is latched
  dev.limit(channel, min, max) narrow the envelope for this protocol (never widen)
  motion primitives            blocking; a motion returns its tracking error; see below

Sandbox: no imports, no eval, no wall clock, strict variables; bounded call depth,
string, array and map sizes, and operations between two blocking calls. Every way
out of a script (end, abort, error, limit, Ctrl-C) ends in a protective stop.
";
    for k in kinds {
        let d = k.spec();
        s += &format!("\n{} ({})\n", d.kind, d.doc);
        s += &format!(
            "  modes: {}\n",
            d.modes
                .iter()
                .map(|m| m.name)
                .collect::<Vec<_>>()
                .join(", ")
        );
        s += &format!(
            "  parameters: {}\n",
            d.params
                .iter()
                .map(|p| format!("{} [{}]", p.name, p.unit))
                .collect::<Vec<_>>()
                .join(", ")
        );
        s += &format!(
            "  telemetry: {}\n",
            (0..d.telemetry_len())
                .map(|i| {
                    let (n, u, _) = d.telemetry_column(i);
                    format!("{n} [{u}]")
                })
                .collect::<Vec<_>>()
                .join(", ")
        );
        s += &format!(
            "  limit() channels: {}\n",
            d.limits
                .iter()
                .map(|l| l.channel)
                .collect::<Vec<_>>()
                .join(", ")
        );
        for p in d.primitives {
            s += &format!(
                "  {}.{}({}){}: {}\n",
                d.kind,
                p.name,
                p.args.join(", "),
                tracking_text(p),
                p.doc
            );
        }
    }
    s
}
