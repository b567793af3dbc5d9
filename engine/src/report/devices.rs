//! Each device's part of the report — its summary, how close every limited
//! channel came to its envelope, how it ended — and the verdict read from
//! them.

use serde::Serialize;

use super::SummaryLine;
use crate::control::DeviceEnd;
use crate::event::fmt_num;

/// How close one limited channel came to its envelope.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LimitLine {
    /// Channel.
    pub channel: String,
    /// Unit.
    pub unit: String,
    /// The value closest to an edge.
    pub value: f64,
    /// Envelope in force then.
    pub min: f64,
    /// Envelope in force then.
    pub max: f64,
    /// Distance to the nearer edge (negative beyond it).
    pub margin: f64,
    /// Share of the envelope used, % (100 at an edge).
    pub used_pct: f64,
    /// Decimals the channel is recorded with.
    #[serde(skip)]
    pub decimals: u8,
}

impl LimitLine {
    /// "60.83 deg of 0 .. 80 deg, margin 19.17 deg (76 %)", to the channel's resolution.
    pub(super) fn text(&self) -> String {
        let d = self.decimals as usize;
        let u = &self.unit;
        format!(
            "{:.d$} {u} of {} .. {} {u}, margin {:.d$} {u} ({:.0} %)",
            self.value,
            fmt_num(self.min),
            fmt_num(self.max),
            self.margin,
            self.used_pct
        )
    }
}

/// The report's first line: did the protocol stay within every limit?
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Verdict {
    /// No limit was breached and every stop reached its safe state within
    /// its bound, as measured.
    pub within_limits: bool,
    /// In words.
    pub text: String,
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
    /// The rig's backend: `simulated` or `canopen`.
    pub backend: String,
    /// Summary lines.
    pub summary: Vec<SummaryLine>,
    /// The summary's numbers.
    pub metrics: Vec<crate::device::Metric>,
    /// How close each limited channel came to its envelope while running.
    pub limits: Vec<LimitLine>,
    /// How the device ended: its stop and its last measured state.
    pub final_state: String,
}

impl DeviceReport {
    /// The device's part of the report from what the loop measured.
    pub(super) fn from_end(d: DeviceEnd) -> DeviceReport {
        let spec = d.spec;
        let limits = d
            .approaches
            .iter()
            .map(|(i, a)| {
                let channel = spec.limits[*i].channel;
                let (_, unit, decimals) = spec
                    .channel_index(channel)
                    .map_or(("", "", 3), |c| spec.telemetry_column(c));
                LimitLine {
                    channel: channel.to_string(),
                    unit: unit.to_string(),
                    decimals,
                    value: a.value,
                    min: a.min,
                    max: a.max,
                    margin: a.margin(),
                    used_pct: 100.0 * a.usage(),
                }
            })
            .collect();
        let measured = spec
            .monitor
            .iter()
            .filter_map(|name| {
                let i = spec.channel_index(name)?;
                let (_, unit, decimals) = spec.telemetry_column(i);
                let v = d.telemetry.get(i)?;
                Some(format!(
                    "{name} {v:.prec$} {unit}",
                    prec = decimals as usize
                ))
            })
            .collect::<Vec<_>>()
            .join(", ");
        let stop = match d.stop {
            None => "not stopped".to_string(),
            Some(st) => match st.reached_after {
                Some(after) => format!(
                    "stopped at t={:.3} s, safe state measured {after:.3} s later (bound {} s)",
                    st.t0, spec.stop.bound_s
                ),
                None => format!(
                    "stopped at t={:.3} s, safe state NOT measured (bound {} s)",
                    st.t0, spec.stop.bound_s
                ),
            },
        };
        DeviceReport {
            name: d.name,
            kind: spec.kind.to_string(),
            simulated: d.simulated,
            backend: "simulated".to_string(),
            summary: d
                .summary
                .into_iter()
                .map(|i| SummaryLine {
                    label: i.label,
                    value: i.value,
                })
                .collect(),
            metrics: d.metrics,
            limits,
            final_state: format!("{stop}; last measured {measured}"),
        }
    }
}

impl Verdict {
    /// Within every limit unless a limit was breached (`breach`, the first
    /// one in words) or a stop was not measured safe within its bound
    /// (`late`, see [`late_stop`](crate::outcome::late_stop)), each finding
    /// named; the closest limit is named otherwise.
    pub(super) fn of(
        devices: &[DeviceReport],
        breach: Option<String>,
        late: Option<String>,
    ) -> Verdict {
        let closest = devices
            .iter()
            .flat_map(|d| d.limits.iter().map(move |l| (d, l)))
            .max_by(|a, b| a.1.used_pct.total_cmp(&b.1.used_pct))
            .map(|(d, l)| format!("closest: {}.{} {}", d.name, l.channel, l.text()))
            .unwrap_or_else(|| "no limited channel was measured".into());
        match (breach, late) {
            (None, None) => Verdict {
                within_limits: true,
                text: format!("WITHIN LIMITS for this patient; {closest}"),
            },
            (Some(b), Some(o)) => Verdict {
                within_limits: false,
                text: format!("LIMIT BREACHED: {b}; STOP NOT SAFE IN TIME: {o}"),
            },
            (Some(b), None) => Verdict {
                within_limits: false,
                text: format!("LIMIT BREACHED: {b}"),
            },
            (None, Some(o)) => Verdict {
                within_limits: false,
                text: format!("STOP NOT SAFE IN TIME: {o}; {closest}"),
            },
        }
    }
}
