//! The session page: one self-contained HTML file built from a recording
//! directory — `manifest.json`, `events.jsonl`, `telemetry.csv` and, for a
//! session that reached its end, `report.json` — that needs no network and
//! no other file, opens in any browser and prints on A4.
//!
//! It holds the protocol (name, description, SHA-256), the patient, the
//! devices (simulated or hardware), the date, seed and outcome with its
//! cause; the phase timeline; for each device its declared monitor channels
//! plotted against time ([`super::svg`]) with the envelope in force shaded,
//! the phases behind, and marks, safety events, clamps and operator changes
//! where they happened; the device summaries of the text report; the
//! parameters in force and every change, with who made it. A recording cut
//! short (a killed session) gets a page too, which says so and shows what
//! was recorded.
//!
//! The recording is read as it is written, field by field: the page is a
//! view of the files, and a recording is its own source of truth.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde_json::Value;

use super::svg::{self, escape, Decimated, MarkKind, Plot};
use crate::event::fmt_num;
use crate::record::read::{str_of, ReadError, Recorded, RecordedPhase};
use crate::spec::DeviceSpec;

/// Why a page could not be made.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PageError(pub String);

/// The page's style: screen and A4 print, no external resource.
const STYLE: &str = r#"
@page { size: A4; margin: 14mm 12mm; }
* { box-sizing: border-box; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif; color: #1b1f23; margin: 0 auto; max-width: 186mm; padding: 8mm 4mm; font-size: 10.5pt; line-height: 1.4; }
h1 { font-size: 17pt; margin: 0 0 2mm; }
h2 { font-size: 13pt; margin: 7mm 0 2mm; border-bottom: 1px solid #c8ced6; padding-bottom: 1mm; break-after: avoid; }
h3 { font-size: 11pt; margin: 4mm 0 1mm; break-after: avoid; }
p.lead { margin: 0 0 3mm; color: #444; }
table { border-collapse: collapse; width: 100%; margin: 1mm 0 3mm; font-size: 9.5pt; }
th, td { text-align: left; vertical-align: top; padding: 1.2mm 2mm; border-bottom: 1px solid #e3e7ec; }
th { background: #f3f5f8; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr { break-inside: avoid; }
.outcome { display: inline-block; padding: 0.5mm 2.5mm; border-radius: 2mm; font-weight: 600; }
.ok { background: #e3f4e8; color: #11602d; }
.bad { background: #fde7e7; color: #8a1414; }
.warn { background: #fff3d6; color: #6b4b00; }
.banner { border: 1px solid #d9a300; background: #fff8e1; padding: 2mm 3mm; margin: 2mm 0 4mm; }
figure { margin: 2mm 0 4mm; break-inside: avoid; }
figcaption { font-size: 9pt; color: #444; }
svg.plot, svg.timeline, svg.trend { width: 100%; height: auto; display: block; }
.simulated { fill: #fff; stroke: #1f4e9c; stroke-width: 1.5; }
.hardware { fill: #b23c17; stroke: #b23c17; }
svg text { font-family: inherit; font-size: 10px; fill: #333; }
.frame { fill: none; stroke: #8a939e; stroke-width: 0.8; }
.grid { stroke: #e6e9ed; stroke-width: 0.6; }
.tickmark { stroke: #8a939e; stroke-width: 0.8; }
.phase-0 { fill: #eef3fa; } .phase-1 { fill: #f7f4ec; }
svg.timeline rect { stroke: #8a939e; stroke-width: 0.5; }
.phase-label { font-size: 9px; fill: #4a5563; }
.forbidden { fill: #f3c6c6; fill-opacity: 0.55; }
.edge { stroke: #c0392b; stroke-width: 1; stroke-dasharray: 4 2; }
.data { fill: none; stroke: #1f4e9c; stroke-width: 1.1; stroke-linejoin: round; }
.m-mark { stroke: #2e7d32; stroke-width: 1; stroke-dasharray: 2 2; }
.m-safety { stroke: #c62828; stroke-width: 1.4; }
.m-clamp { stroke: #ef6c00; stroke-width: 1; stroke-dasharray: 3 1; }
.m-end { stroke: #546e7a; stroke-width: 1; stroke-dasharray: 1 2; }
.m-operator { stroke: #6a1b9a; stroke-width: 1.2; stroke-dasharray: 1 1; }
.offscale { font-size: 9px; fill: #c0392b; }
.legend span { display: inline-block; margin-right: 4mm; font-size: 9pt; }
.legend i { display: inline-block; width: 6mm; height: 0; vertical-align: middle; margin-right: 1mm; border-top: 2px solid; }
.k-mark { border-color: #2e7d32 !important; border-top-style: dashed !important; }
.k-safety { border-color: #c62828 !important; }
.k-clamp { border-color: #ef6c00 !important; border-top-style: dashed !important; }
.k-operator { border-color: #6a1b9a !important; border-top-style: dotted !important; }
.k-envelope { border-color: #c0392b !important; border-top-style: dashed !important; }
.small { font-size: 9pt; color: #555; }
code { font-family: ui-monospace, "SFMono-Regular", Menlo, Consolas, monospace; font-size: 9pt; word-break: break-all; }
footer { margin-top: 8mm; font-size: 8.5pt; color: #666; border-top: 1px solid #e3e7ec; padding-top: 2mm; }
"#;

impl From<ReadError> for PageError {
    fn from(e: ReadError) -> PageError {
        PageError(e.0)
    }
}

/// Decimate the telemetry columns `wanted` (indexes into its columns) of
/// `rec` over `t`.
fn decimate(rec: &Recorded, wanted: &[usize], t: (f64, f64)) -> Vec<Decimated> {
    let mut out: Vec<Decimated> = wanted
        .iter()
        .map(|_| Decimated::new(t, svg::columns()))
        .collect();
    rec.for_each_row(|time, cells| {
        for (d, &i) in out.iter_mut().zip(wanted) {
            if let Some(v) = cells.get(i).and_then(|c| c.parse::<f64>().ok()) {
                d.add(time, v);
            }
        }
    });
    out
}

fn num(v: &Value) -> String {
    v.as_f64().map_or_else(|| str_of(v), fmt_num)
}

/// An event that the plots mark: its kind, and the device it belongs to
/// (None: the whole session's), in words. In a session whose stop began
/// at the protocol's end (`normal_end`), the stop, the safe state reached
/// and the plants' end are that end, not safety events; a stop that missed
/// its bound is one still (a `safety` event).
fn marked(e: &Value, normal_end: bool) -> Option<(MarkKind, Option<String>, String)> {
    let device = e["device"].as_str().map(str::to_string);
    let by = e["by"].as_str().unwrap_or("");
    let d = device.clone().unwrap_or_default();
    let stop = if normal_end {
        MarkKind::End
    } else {
        MarkKind::Safety
    };
    let (kind, text) = match e["type"].as_str()? {
        "mark" => (MarkKind::Mark, format!("mark: {}", str_of(&e["label"]))),
        "safety" => (MarkKind::Safety, format!("{d}: {}", str_of(&e["message"]))),
        "stop_begin" => (
            stop,
            format!(
                "{d}: protective stop ({}): {}",
                str_of(&e["cause"]),
                str_of(&e["message"])
            ),
        ),
        "stop_reached" => (
            stop,
            format!(
                "{d}: safe state reached {} s after the stop (bound {} s)",
                num(&e["after_s"]),
                num(&e["bound_s"])
            ),
        ),
        "plant_end" => (stop, format!("{d}: {}", str_of(&e["message"]))),
        "park_begin" => (
            stop,
            format!("{d}: lowered to its rest ({})", str_of(&e["why"])),
        ),
        "park_end" => (
            if e["at_rest"].as_bool() == Some(true) {
                stop
            } else {
                MarkKind::Safety
            },
            if e["at_rest"].as_bool() == Some(true) {
                format!(
                    "{d}: at its rest {} s into the lowering",
                    num(&e["after_s"])
                )
            } else {
                format!(
                    "{d}: not at rest within the lowering's {} s",
                    num(&e["bound_s"])
                )
            },
        ),
        "notice" => (MarkKind::Safety, format!("{d}: {}", str_of(&e["message"]))),
        "abort" => (MarkKind::Safety, format!("abort: {}", str_of(&e["reason"]))),
        "script_error" => (
            MarkKind::Safety,
            format!(
                "script error at {}:{}: {}",
                num(&e["line"]),
                num(&e["column"]),
                str_of(&e["message"])
            ),
        ),
        "clamped" => (MarkKind::Clamp, format!("{d}: {}", str_of(&e["what"]))),
        "command_clamp" => (
            MarkKind::Clamp,
            format!(
                "{d}: command {} clamped from {} to {}",
                str_of(&e["actuator"]),
                num(&e["requested"]),
                num(&e["applied"])
            ),
        ),
        "param" if by == "operator" => (MarkKind::Operator, change_text(e)),
        "mode" if by == "operator" => (MarkKind::Operator, change_text(e)),
        "limit" if by == "operator" => (MarkKind::Operator, change_text(e)),
        "pause" | "resume" => (
            MarkKind::Operator,
            format!("{} by the {by}", str_of(&e["type"])),
        ),
        _ => return None,
    };
    Some((kind, device, text))
}

/// A parameter, mode or limit change in words.
fn change_text(e: &Value) -> String {
    let d = str_of(&e["device"]);
    let by = str_of(&e["by"]);
    match e["type"].as_str().unwrap_or("") {
        "param" => format!(
            "{d}.{} {} → {} {} (by the {by})",
            str_of(&e["param"]),
            num(&e["old"]),
            num(&e["new"]),
            str_of(&e["unit"])
        ),
        "mode" => format!("{d} mode {} (by the {by})", str_of(&e["mode"])),
        "limit" => format!(
            "{d}.{} limited to {} .. {} (asked {} .. {}; by the {by})",
            str_of(&e["channel"]),
            num(&e["applied"][0]),
            num(&e["applied"][1]),
            num(&e["requested"][0]),
            num(&e["requested"][1])
        ),
        other => other.to_string(),
    }
}

/// The outermost phases (those within no other), for shading the plots.
fn outer(phases: &[RecordedPhase]) -> Vec<(f64, f64, String)> {
    let mut out: Vec<(f64, f64, String)> = Vec::new();
    for (a, b, n, _) in phases {
        if out.last().is_some_and(|l| *a < l.1) {
            continue;
        }
        out.push((*a, *b, n.clone()));
    }
    out
}

fn row(s: &mut String, cells: &[String]) {
    s.push_str("<tr>");
    for c in cells {
        let _ = write!(s, "<td>{c}</td>");
    }
    s.push_str("</tr>");
}

fn kv(s: &mut String, key: &str, value: &str) {
    let _ = write!(
        s,
        "<tr><th scope=\"row\">{}</th><td>{value}</td></tr>",
        escape(key)
    );
}

/// The page of the recording in `dir`; `spec_of` gives a device kind's
/// description (its monitor channels and units), None for a kind this
/// build does not know (its plots are then left out, and the page says so).
pub fn session_page(
    dir: &Path,
    spec_of: &dyn Fn(&str) -> Option<&'static DeviceSpec>,
) -> Result<String, PageError> {
    let rec = Recorded::read(dir)?;
    let m = &rec.manifest;
    let end = rec.end_s();
    let interrupted = rec.interrupted();
    let phases = rec.phases(end);
    let protocol = &m["protocol"];
    let title = format!("{} — Thera session", str_of(&protocol["name"]));
    let mut s = String::new();
    let _ = write!(
        s,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        escape(&title)
    );

    // Heading and outcome.
    let code = str_of(&m["outcome"]["code"]);
    let (class, outcome) = if interrupted {
        ("warn", "interrupted".to_string())
    } else {
        (if code == "completed" { "ok" } else { "bad" }, code.clone())
    };
    let _ = writeln!(
        s,
        "<header><h1>{}</h1><p class=\"lead\">{}</p><p><span class=\"outcome {class}\">{}</span> {}</p></header>",
        escape(&str_of(&protocol["name"])),
        escape(&str_of(&protocol["description"])),
        escape(&outcome),
        escape(&str_of(&m["outcome"]["detail"]))
    );
    if interrupted {
        let _ = writeln!(
            s,
            "<div class=\"banner\" role=\"alert\"><strong>This session was interrupted.</strong> Its recording ends at {} s without a recorded end: no outcome, stop or device summary was written. What was recorded up to then is shown below.{}</div>",
            fmt_num(end),
            if rec.events_torn {
                " The event log's last line was cut short and is left out."
            } else {
                ""
            }
        );
    }

    // The session in a table.
    s.push_str("<h2>Session</h2><table class=\"session\">");
    kv(
        &mut s,
        "Protocol",
        &format!(
            "{} <span class=\"small\">({})</span>",
            escape(&str_of(&protocol["name"])),
            escape(&str_of(&protocol["path"]))
        ),
    );
    kv(
        &mut s,
        "Protocol SHA-256",
        &format!("<code>{}</code>", escape(&str_of(&protocol["sha256"]))),
    );
    let patient = &m["patient"];
    kv(
        &mut s,
        "Patient",
        &format!(
            "{}{}{}",
            escape(&str_of(&patient["name"])),
            match patient["description"].as_str() {
                Some(d) if !d.is_empty() => format!(" — {}", escape(d)),
                _ => String::new(),
            },
            match patient["path"].as_str() {
                Some(p) => format!(" <span class=\"small\">({})</span>", escape(p)),
                None => String::new(),
            }
        ),
    );
    let devices: Vec<&Value> = m["devices"]
        .as_array()
        .map(|a| a.iter().collect())
        .unwrap_or_default();
    let dev_text: Vec<String> = devices
        .iter()
        .map(|d| {
            format!(
                "{} ({}, {})",
                escape(&str_of(&d["name"])),
                escape(&str_of(&d["kind"])),
                if d["simulated"].as_bool() == Some(false) {
                    format!("hardware: {}", escape(&str_of(&d["backend"])))
                } else {
                    "simulated".to_string()
                }
            )
        })
        .collect();
    kv(&mut s, "Devices", &dev_text.join("<br>"));
    kv(
        &mut s,
        "Date (UTC)",
        &format!(
            "{}{}",
            escape(&str_of(&m["started_utc"])),
            match m["finished_utc"].as_str() {
                Some(f) => format!(" — {}", escape(f)),
                None => String::new(),
            }
        ),
    );
    kv(&mut s, "Clock", &escape(&str_of(&m["clock"])));
    kv(&mut s, "Seed", &escape(&str_of(&m["seed"])));
    kv(&mut s, "Duration", &format!("{} s", fmt_num(end)));
    let cause = rec
        .report
        .as_ref()
        .and_then(|r| r["first_fault"].as_object())
        .map(|f| {
            format!(
                " — first fault: {} {} on {}",
                str_of(&f["requirement"]),
                str_of(&f["code"]),
                str_of(&f["device"])
            )
        });
    kv(
        &mut s,
        "Outcome",
        &format!(
            "{}: {}{} <span class=\"small\">(exit code {})</span>",
            escape(&outcome),
            escape(&str_of(&m["outcome"]["detail"])),
            escape(&cause.unwrap_or_default()),
            escape(&str_of(&m["outcome"]["exit_code"]))
        ),
    );
    if let Some(v) = rec.report.as_ref().map(|r| &r["verdict"]) {
        if !v.is_null() {
            kv(&mut s, "Verdict", &escape(&str_of(&v["text"])));
        }
    }
    kv(
        &mut s,
        "Recording",
        &format!("<code>{}</code>", escape(&dir.display().to_string())),
    );
    kv(&mut s, "Thera", &escape(&str_of(&m["thera_version"])));
    s.push_str("</table>\n");

    // Phases.
    let outer_phases = outer(&phases);
    s.push_str("<h2>Phases</h2>");
    if phases.is_empty() {
        s.push_str("<p>No phase was recorded.</p>");
    } else {
        s.push_str(&timeline(&outer_phases, end));
        s.push_str("<table class=\"phases\"><thead><tr><th>phase</th><th>start, s</th><th>duration, s</th><th>status</th></tr></thead><tbody>");
        for (a, b, n, st) in &phases {
            row(
                &mut s,
                &[
                    escape(n),
                    format!("{:.2}", a),
                    format!("{:.2}", b - a),
                    escape(st),
                ],
            );
        }
        s.push_str("</tbody></table>\n");
    }

    // Each device: plots, then its summary.
    let normal_end = rec
        .events
        .iter()
        .any(|e| e["type"] == "stop_begin" && e["cause"] == "completed");
    let marks: Vec<(f64, MarkKind, Option<String>, String)> = rec
        .events
        .iter()
        .filter_map(|e| {
            marked(e, normal_end).map(|(k, d, t)| (e["t"].as_f64().unwrap_or(0.0), k, d, t))
        })
        .collect();
    // Each device's monitor channels that the telemetry holds: (column,
    // channel), or None for a kind this build does not know.
    let plotted_of = |d: &Value| -> Option<(&'static DeviceSpec, Vec<(usize, &'static str)>)> {
        let name = str_of(&d["name"]);
        let spec = spec_of(&str_of(&d["kind"]))?;
        let wanted = spec
            .monitor
            .iter()
            .filter_map(|ch| {
                let col = format!("{name}.{ch}");
                rec.columns
                    .iter()
                    .position(|(c, _)| *c == col)
                    .map(|i| (i, *ch))
            })
            .collect();
        Some((spec, wanted))
    };
    // Every plotted column of every device, decimated in one pass over the
    // telemetry.
    let columns: Vec<usize> = devices
        .iter()
        .filter_map(|d| plotted_of(d))
        .flat_map(|(_, wanted)| wanted.into_iter().map(|w| w.0))
        .collect();
    let mut decimated: BTreeMap<usize, Decimated> = columns
        .iter()
        .copied()
        .zip(decimate(&rec, &columns, (0.0, end.max(1e-3))))
        .collect();
    for d in &devices {
        let name = str_of(&d["name"]);
        let kind = str_of(&d["kind"]);
        let _ = write!(
            s,
            "<section class=\"device\"><h2>{} <span class=\"small\">({})</span></h2>",
            escape(&name),
            escape(&kind)
        );
        s.push_str("<p class=\"legend\"><span><i class=\"k-envelope\"></i>envelope in force (beyond it shaded)</span><span><i class=\"k-mark\"></i>mark</span><span><i class=\"k-safety\"></i>safety event</span><span><i class=\"k-clamp\"></i>clamp</span><span><i class=\"k-operator\"></i>operator change</span></p>");
        match plotted_of(d) {
            None => {
                let _ = write!(s, "<p>This build of Thera does not know the device kind <code>{}</code>: its channels are not plotted.</p>", escape(&kind));
            }
            Some((spec, wanted)) => {
                for (i, ch) in &wanted {
                    let Some(data) = decimated.remove(i) else {
                        continue;
                    };
                    let unit = rec.columns[*i].1.clone();
                    let envelope = envelope_of(d, &rec.events, &name, ch);
                    let plot = Plot {
                        channel: format!("{name}.{ch}"),
                        unit: unit.clone(),
                        data,
                        envelope: envelope.clone(),
                        phases: outer_phases.clone(),
                        marks: marks
                            .iter()
                            .filter(|m| m.2.as_deref().is_none_or(|x| x == name))
                            .map(|m| (m.0, m.1, m.3.clone()))
                            .collect(),
                        max_gap_s: 3.0 / m["telemetry_rate_hz"].as_f64().unwrap_or(100.0).max(1e-3),
                    };
                    let doc = spec
                        .channels
                        .iter()
                        .find(|c| c.name == *ch)
                        .map_or("", |c| c.doc);
                    let env_text = match (envelope.first(), envelope.last()) {
                        (Some(a), Some(b)) if envelope.len() > 1 => format!(
                            "; envelope {} .. {} {unit} at the start, {} .. {} at the end",
                            fmt_num(a.1),
                            fmt_num(a.2),
                            fmt_num(b.1),
                            fmt_num(b.2)
                        ),
                        (Some(a), _) => {
                            format!("; envelope {} .. {} {unit}", fmt_num(a.1), fmt_num(a.2))
                        }
                        _ => "; no envelope limit on this channel".into(),
                    };
                    let _ = write!(
                        s,
                        "<figure>{}<figcaption><strong>{}</strong> [{}] — {}{}</figcaption></figure>",
                        plot.to_svg(),
                        escape(&format!("{name}.{ch}")),
                        escape(&unit),
                        escape(doc),
                        escape(&env_text)
                    );
                }
                if wanted.is_empty() {
                    s.push_str(
                        "<p>No telemetry of this device's monitor channels was recorded.</p>",
                    );
                }
            }
        }
        // The summary of the text report.
        let summary = rec
            .report
            .as_ref()
            .and_then(|r| r["devices"].as_array())
            .and_then(|ds| ds.iter().find(|x| x["name"] == d["name"]));
        match summary {
            Some(r) => {
                s.push_str("<h3>Summary</h3><table class=\"summary\"><tbody>");
                for item in r["summary"].as_array().into_iter().flatten() {
                    kv(
                        &mut s,
                        &str_of(&item["label"]),
                        &escape(&str_of(&item["value"])),
                    );
                }
                if let Some(f) = r["final_state"].as_str() {
                    kv(&mut s, "end", &escape(f));
                }
                s.push_str("</tbody></table>");
                if let Some(limits) = r["limits"].as_array().filter(|l| !l.is_empty()) {
                    s.push_str("<h3>Closest approach to each limit</h3><table class=\"limits\"><thead><tr><th>channel</th><th>envelope</th><th>closest value</th><th>margin</th><th>used</th></tr></thead><tbody>");
                    for l in limits {
                        row(
                            &mut s,
                            &[
                                escape(&str_of(&l["channel"])),
                                format!(
                                    "{} .. {} {}",
                                    num(&l["min"]),
                                    num(&l["max"]),
                                    escape(&str_of(&l["unit"]))
                                ),
                                format!("{} {}", num(&l["value"]), escape(&str_of(&l["unit"]))),
                                format!("{} {}", num(&l["margin"]), escape(&str_of(&l["unit"]))),
                                format!("{:.0} %", l["used_pct"].as_f64().unwrap_or(f64::NAN)),
                            ],
                        );
                    }
                    s.push_str("</tbody></table>");
                }
            }
            None => s.push_str(
                "<p class=\"small\">No device summary: the session's end was not recorded.</p>",
            ),
        }
        s.push_str("</section>\n");
    }

    // Parameters and every change.
    s.push_str("<h2>Parameters</h2>");
    if let Some(params) = m["parameters"].as_array().filter(|p| !p.is_empty()) {
        s.push_str("<h3>Protocol parameters</h3><table class=\"parameters\"><thead><tr><th>name</th><th>value</th><th>default</th><th>range</th><th>set by</th><th>what</th></tr></thead><tbody>");
        for p in params {
            row(
                &mut s,
                &[
                    escape(&str_of(&p["name"])),
                    format!("{} {}", num(&p["value"]), escape(&str_of(&p["unit"]))),
                    num(&p["default"]),
                    format!("{} .. {}", num(&p["min"]), num(&p["max"])),
                    escape(&str_of(&p["source"])),
                    escape(&str_of(&p["doc"])),
                ],
            );
        }
        s.push_str("</tbody></table>");
    }
    s.push_str("<h3>Device parameters at the start</h3><table class=\"device-parameters\"><thead><tr><th>device</th><th>parameter</th><th>value</th></tr></thead><tbody>");
    for d in &devices {
        for p in d["parameters_at_start"].as_array().into_iter().flatten() {
            row(
                &mut s,
                &[
                    escape(&str_of(&d["name"])),
                    escape(&str_of(&p["name"])),
                    format!("{} {}", num(&p["value"]), escape(&str_of(&p["unit"]))),
                ],
            );
        }
    }
    s.push_str("</tbody></table>");
    s.push_str("<h3>Changes during the session</h3>");
    let changes: Vec<&Value> = rec
        .events
        .iter()
        .filter(|e| {
            matches!(
                e["type"].as_str(),
                Some("param" | "mode" | "limit" | "pause" | "resume")
            )
        })
        .collect();
    if changes.is_empty() {
        s.push_str("<p>None.</p>");
    } else {
        s.push_str("<table class=\"changes\"><thead><tr><th>t, s</th><th>change</th><th>by</th></tr></thead><tbody>");
        for e in changes {
            let text = match e["type"].as_str() {
                Some("pause" | "resume") => str_of(&e["type"]),
                _ => change_text(e),
            };
            row(
                &mut s,
                &[
                    format!("{:.3}", e["t"].as_f64().unwrap_or(0.0)),
                    escape(&text),
                    escape(&str_of(&e["by"])),
                ],
            );
        }
        s.push_str("</tbody></table>");
    }

    // The events that matter for safety, and the script's own.
    s.push_str("<h2>Events</h2>");
    if marks.is_empty() {
        s.push_str("<p>No mark, safety event, clamp or operator change.</p>");
    } else {
        s.push_str("<table class=\"events\"><thead><tr><th>t, s</th><th>kind</th><th>what</th></tr></thead><tbody>");
        for (t, k, _, text) in &marks {
            let kind = match k {
                MarkKind::Mark => "mark",
                MarkKind::Safety => "safety",
                MarkKind::Clamp => "clamp",
                MarkKind::Operator => "operator",
                MarkKind::End => "end",
            };
            row(&mut s, &[format!("{t:.3}"), kind.to_string(), escape(text)]);
        }
        s.push_str("</tbody></table>");
    }
    let logs: Vec<&Value> = rec.events.iter().filter(|e| e["type"] == "log").collect();
    if !logs.is_empty() {
        s.push_str("<h3>Script log</h3><table class=\"log\"><tbody>");
        for e in logs {
            row(
                &mut s,
                &[
                    format!("{:.3}", e["t"].as_f64().unwrap_or(0.0)),
                    escape(&str_of(&e["message"])),
                ],
            );
        }
        s.push_str("</tbody></table>");
    }

    let _ = write!(
        s,
        "<footer>Made by Thera {} from the recording <code>{}</code> (manifest.json, events.jsonl, telemetry.csv{}). Simulated sessions are evidence about the protocol and the device and patient models, not clinical evidence.</footer>\n</body>\n</html>\n",
        escape(&str_of(&m["thera_version"])),
        escape(&dir.display().to_string()),
        if rec.report.is_some() { ", report.json" } else { "" }
    );
    Ok(s)
}

/// The envelope in force on `device`'s channel `ch` over time: the
/// manifest's at the start, then each recorded narrowing.
fn envelope_of(device: &Value, events: &[Value], name: &str, ch: &str) -> Vec<(f64, f64, f64)> {
    let mut out = Vec::new();
    if let Some(e) = device["envelope_at_start"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|e| e["channel"] == ch)
    {
        if let (Some(lo), Some(hi)) = (e["in_force"][0].as_f64(), e["in_force"][1].as_f64()) {
            out.push((0.0, lo, hi));
        }
    }
    for e in events {
        if e["type"] == "limit" && e["device"] == name && e["channel"] == ch {
            if let (Some(t), Some(lo), Some(hi)) = (
                e["t"].as_f64(),
                e["applied"][0].as_f64(),
                e["applied"][1].as_f64(),
            ) {
                // A change at the very start replaces the start's range.
                match out.last_mut() {
                    Some(last) if last.0 == t => *last = (t, lo, hi),
                    _ => out.push((t, lo, hi)),
                }
            }
        }
    }
    out
}

/// The phases as one bar across the session's time.
fn timeline(phases: &[(f64, f64, String)], end: f64) -> String {
    let (w, h, left, right) = (svg::WIDTH, 34.0, 8.0, svg::WIDTH - 8.0);
    let span = end.max(1e-9);
    let x = |t: f64| left + t / span * (right - left);
    let mut s = format!(
        r#"<svg class="timeline" viewBox="0 0 {w} {h}" xmlns="http://www.w3.org/2000/svg" role="img" aria-label="phase timeline">"#
    );
    for (i, (a, b, n)) in phases.iter().enumerate() {
        let (xa, xb) = (x(*a), x(*b));
        let _ = write!(
            s,
            r#"<rect class="phase-{}" x="{xa:.1}" y="2" width="{:.1}" height="18"><title>{} ({:.2} .. {:.2} s)</title></rect>"#,
            i % 2,
            (xb - xa).max(0.5),
            escape(n),
            a,
            b
        );
        if xb - xa > 30.0 {
            let _ = write!(
                s,
                r#"<text class="phase-label" x="{:.1}" y="14">{}</text>"#,
                xa + 3.0,
                escape(&clip(n, xb - xa - 6.0))
            );
        }
    }
    let _ = write!(
        s,
        r#"<text class="tick" x="{left}" y="31">0 s</text><text class="tick" x="{right}" y="31" text-anchor="end">{} s</text></svg>"#,
        fmt_num(end)
    );
    s
}

fn clip(name: &str, width: f64) -> String {
    let fits = (width / 5.5).floor() as usize;
    if name.chars().count() <= fits {
        name.to_string()
    } else {
        let mut c: String = name.chars().take(fits.saturating_sub(1)).collect();
        c.push('…');
        c
    }
}

/// One session on a patient's history page.
#[derive(Debug, Clone)]
pub struct HistoryRow {
    /// Start, UTC.
    pub started_utc: String,
    /// The protocol's name.
    pub protocol: String,
    /// The outcome code.
    pub outcome: String,
    /// Every device simulated.
    pub simulated: bool,
    /// Session time, s.
    pub duration_s: f64,
    /// The protocol parameters it ran with.
    pub parameters: String,
    /// Where its recording was indexed from.
    pub dir: String,
    /// Its assessments: (`device.metric`, unit, value).
    pub values: Vec<(String, String, f64)>,
}

/// A patient's history page: their sessions as a table, and each
/// assessment's trend over time ([`svg::Trend`]), simulated sessions and sessions
/// on hardware told apart. Self-contained, as the session page is.
pub fn history_page(id: &str, name: &str, rows: &[HistoryRow]) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{} — Thera history</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        escape(id)
    );
    let _ = writeln!(
        s,
        "<header><h1>{}</h1><p class=\"lead\">{} — {} sessions</p></header>",
        escape(id),
        escape(name),
        rows.len()
    );
    s.push_str("<h2>Sessions</h2><table class=\"sessions\"><thead><tr><th>#</th><th>start (UTC)</th><th>protocol</th><th>outcome</th><th>devices</th><th>duration, s</th><th>parameters</th></tr></thead><tbody>");
    for (i, r) in rows.iter().enumerate() {
        row(
            &mut s,
            &[
                (i + 1).to_string(),
                escape(&r.started_utc),
                format!(
                    "{} <span class=\"small\"><code>{}</code></span>",
                    escape(&r.protocol),
                    escape(&r.dir)
                ),
                escape(&r.outcome),
                if r.simulated {
                    "simulated".into()
                } else {
                    "<strong>hardware</strong>".into()
                },
                format!("{:.1}", r.duration_s),
                escape(&r.parameters),
            ],
        );
    }
    s.push_str("</tbody></table>\n<h2>Assessments over time</h2><p class=\"legend\"><span>○ simulated session</span><span>■ session on hardware</span></p>");
    let mut names: Vec<(String, String)> = Vec::new();
    for r in rows {
        for (n, u, _) in &r.values {
            if !names.iter().any(|(m, _)| m == n) {
                names.push((n.clone(), u.clone()));
            }
        }
    }
    for (n, unit) in &names {
        let trend = svg::Trend {
            name: n.clone(),
            unit: unit.clone(),
            points: rows
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    let v = r
                        .values
                        .iter()
                        .find(|(m, _, _)| m == n)
                        .map_or(f64::NAN, |x| x.2);
                    svg::TrendPoint {
                        value: v,
                        hardware: !r.simulated,
                        title: format!(
                            "session {}, {}: {} {unit} ({}, {})",
                            i + 1,
                            r.started_utc,
                            if v.is_finite() {
                                fmt_num(v)
                            } else {
                                "not measured".into()
                            },
                            r.protocol,
                            if r.simulated { "simulated" } else { "hardware" }
                        ),
                        at: crate::clock::parse_utc(&r.started_utc),
                    }
                })
                .collect(),
        };
        let _ = write!(
            s,
            "<figure>{}<figcaption><strong>{}</strong> [{}]</figcaption></figure>",
            trend.to_svg(),
            escape(n),
            escape(unit)
        );
    }
    if names.is_empty() {
        s.push_str(
            "<p>No assessment was recorded (sessions whose end was not recorded have none).</p>",
        );
    }
    s.push_str("<footer>Made by Thera from the session index; the recordings it names are the source of truth. Simulated sessions are evidence about the protocol and the models, not clinical evidence.</footer>\n</body>\n</html>\n");
    s
}

/// Per channel of every device, how many plots the page draws (its tests).
pub fn plotted_channels(page: &str) -> BTreeMap<String, usize> {
    let mut out = BTreeMap::new();
    for part in page.split("data-channel=\"").skip(1) {
        if let Some(end) = part.find('"') {
            *out.entry(part[..end].to_string()).or_default() += 1;
        }
    }
    out
}
