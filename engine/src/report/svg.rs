//! Plots as inline SVG for the session page (`html.rs`): one channel
//! against time, decimated to one min/max pair a pixel column so that no
//! peak disappears however long the session; the envelope's forbidden side
//! shaded, the phases shaded behind, and events marked where they happened.
//!
//! Written here rather than with `plotters`: the page needs lines,
//! rectangles and a little text, nothing more. `plotters` draws text only
//! through a font backend (system fonts, or `ab_glyph` with a font file we
//! would ship); with its default features off, as a self-contained page
//! needs, its SVG has no text at all. This writer is some two hundred lines,
//! its output is the same byte for byte on every machine, and it adds nothing
//! to the build.

use crate::math;
use std::fmt::Write as _;

/// Width of a plot, px (the page scales it to its column).
pub const WIDTH: f64 = 720.0;
/// Height of a plot, px.
pub const HEIGHT: f64 = 200.0;
/// Left edge of the plotting area (the value axis' labels are left of it), px.
const LEFT: f64 = 64.0;
/// Right edge of the plotting area, px.
const RIGHT: f64 = WIDTH - 12.0;
/// Top of the plotting area (phase labels above it), px.
const TOP: f64 = 22.0;
/// Bottom of the plotting area (the time axis' labels below it), px.
const BOTTOM: f64 = HEIGHT - 24.0;

/// Pixel columns of the plotting area: the decimation's resolution.
pub fn columns() -> usize {
    (RIGHT - LEFT) as usize
}

/// A channel decimated for drawing: per pixel column of the time range, the
/// least and greatest value that fell in it (None: no sample there).
#[derive(Debug, Clone, PartialEq)]
pub struct Decimated {
    /// The time range drawn, s.
    pub t: (f64, f64),
    /// Per column, (min, max).
    pub columns: Vec<Option<(f64, f64)>>,
}

impl Decimated {
    /// An empty channel over `t` with `n` columns.
    pub fn new(t: (f64, f64), n: usize) -> Decimated {
        Decimated {
            t,
            columns: vec![None; n.max(1)],
        }
    }

    /// Take one sample at time `t`. Non-finite values are not drawn (the
    /// recording keeps them; the page's tables say what happened).
    pub fn add(&mut self, t: f64, v: f64) {
        if !v.is_finite() || !t.is_finite() {
            return;
        }
        let n = self.columns.len();
        let span = (self.t.1 - self.t.0).max(1e-9);
        let i = (((t - self.t.0) / span) * n as f64).floor();
        let i = (i.max(0.0) as usize).min(n - 1);
        let c = &mut self.columns[i];
        *c = Some(match *c {
            Some((lo, hi)) => (lo.min(v), hi.max(v)),
            None => (v, v),
        });
    }

    /// The least and greatest value drawn.
    pub fn range(&self) -> Option<(f64, f64)> {
        self.columns.iter().flatten().fold(None, |r, &(lo, hi)| {
            Some(match r {
                Some((a, b)) => (lo.min(a), hi.max(b)),
                None => (lo, hi),
            })
        })
    }
}

/// What a mark on the time axis stands for (its colour and its legend).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkKind {
    /// A script's `mark()`.
    Mark,
    /// A supervisor fault, a protective stop, a stop reached.
    Safety,
    /// A request or command clamped into the envelope.
    Clamp,
    /// An operator's change (parameter, pause).
    Operator,
    /// The normal end of a protocol that completed: its stop, the safe
    /// state reached, the plants' end (not a safety event).
    End,
}

impl MarkKind {
    /// The CSS class of its line.
    pub fn class(self) -> &'static str {
        match self {
            MarkKind::Mark => "m-mark",
            MarkKind::Safety => "m-safety",
            MarkKind::Clamp => "m-clamp",
            MarkKind::Operator => "m-operator",
            MarkKind::End => "m-end",
        }
    }
}

/// One plot.
#[derive(Debug, Clone)]
pub struct Plot {
    /// Its channel, as the telemetry names it (`knee.angle`).
    pub channel: String,
    /// The unit.
    pub unit: String,
    /// The samples.
    pub data: Decimated,
    /// The envelope in force over time: (from t, lo, hi), in time order.
    pub envelope: Vec<(f64, f64, f64)>,
    /// The phases: (start, end, name).
    pub phases: Vec<(f64, f64, String)>,
    /// Events: (t, kind, text).
    pub marks: Vec<(f64, MarkKind, String)>,
    /// A time without samples longer than this breaks the line, s (a few
    /// sample periods: shorter gaps are columns between samples).
    pub max_gap_s: f64,
}

/// Text made fit for XML and HTML text and attributes: `&`, `<`, `>`, `"`
/// and `'` escaped; every control character written as a visible `\xNN`,
/// as the text report writes it ([`super::terminal_safe`]), and every
/// noncharacter as `\u{XXXX}` — HTML allows neither, even as a character
/// reference, and a script's texts may hold them (the recording keeps them
/// exactly).
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        let u = c as u32;
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c if c.is_control() => out.push_str(&format!("\\x{u:02x}")),
            _ if (0xFDD0..=0xFDEF).contains(&u) || u & 0xFFFE == 0xFFFE => {
                out.push_str(&format!("\\u{{{u:04x}}}"));
            }
            c => out.push(c),
        }
    }
    out
}

/// A step of 1, 2 or 5 × 10ⁿ giving about `n` intervals over `span`.
fn nice_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(1e-12);
    let mag = math::powf(10f64, math::log10(raw).floor());
    let f = raw / mag;
    let nice = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

/// A tick label: as few decimals as the step needs.
fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-math::log10(step).floor()) as usize
    };
    let v = if v.abs() < step * 1e-6 { 0.0 } else { v };
    format!("{v:.decimals$}")
}

impl Plot {
    /// The value range shown: the data's, widened to an envelope edge within
    /// half the data's span of it (an edge far beyond the data would flatten
    /// it; such an edge is named in the plot's corner instead), padded.
    fn value_range(&self) -> (f64, f64) {
        let (mut lo, mut hi) = self.data.range().unwrap_or((0.0, 1.0));
        let span = (hi - lo).max(1e-9);
        for &(_, elo, ehi) in &self.envelope {
            if elo.is_finite() && elo < lo && lo - elo <= 0.5 * span {
                lo = elo;
            }
            if ehi.is_finite() && ehi > hi && ehi - hi <= 0.5 * span {
                hi = ehi;
            }
        }
        if hi - lo < 1e-9 {
            let c = 0.5 * (hi + lo);
            let pad = c.abs().max(1.0) * 0.05;
            return (c - pad, c + pad);
        }
        let pad = 0.06 * (hi - lo);
        (lo - pad, hi + pad)
    }

    /// The plot as an `<svg>` element.
    pub fn to_svg(&self) -> String {
        let (t0, t1) = self.data.t;
        let tspan = (t1 - t0).max(1e-9);
        let (v0, v1) = self.value_range();
        let x = |t: f64| LEFT + (t - t0) / tspan * (RIGHT - LEFT);
        let y = |v: f64| BOTTOM - (v - v0) / (v1 - v0) * (BOTTOM - TOP);
        let clamp_y = |v: f64| y(v).clamp(TOP, BOTTOM);
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg class="plot" viewBox="0 0 {WIDTH} {HEIGHT}" xmlns="http://www.w3.org/2000/svg" role="img" data-channel="{}" aria-label="{} [{}] against time">"#,
            escape(&self.channel),
            escape(&self.channel),
            escape(&self.unit)
        );
        // Phases, shaded behind, named above.
        for (i, (a, b, name)) in self.phases.iter().enumerate() {
            let (xa, xb) = (x(a.max(t0)), x(b.min(t1)));
            if xb <= xa {
                continue;
            }
            let _ = write!(
                s,
                r#"<g class="phase"><rect class="phase-{}" x="{xa:.1}" y="{TOP}" width="{:.1}" height="{:.1}"><title>phase {} ({:.2} .. {:.2} s)</title></rect>"#,
                i % 2,
                xb - xa,
                BOTTOM - TOP,
                escape(name),
                a,
                b
            );
            let _ = write!(
                s,
                r#"<text class="phase-label" x="{:.1}" y="{:.1}">{}</text></g>"#,
                xa + 2.0,
                TOP - 6.0,
                escape(&clip_label(name, xb - xa))
            );
        }
        // The envelope: its forbidden side shaded, each edge a line.
        let mut offscale = Vec::new();
        for (i, &(from, lo, hi)) in self.envelope.iter().enumerate() {
            let until = self.envelope.get(i + 1).map_or(t1, |e| e.0);
            let (xa, xb) = (x(from.max(t0)), x(until.min(t1)));
            if xb <= xa {
                continue;
            }
            let _ = write!(s, r#"<g class="envelope">"#);
            for (edge, outside) in [(hi, true), (lo, false)] {
                if !edge.is_finite() {
                    continue;
                }
                let ye = y(edge);
                if !(TOP..=BOTTOM).contains(&ye) {
                    offscale.push(edge);
                    continue;
                }
                let (ya, h) = if outside {
                    (TOP, ye - TOP)
                } else {
                    (ye, BOTTOM - ye)
                };
                let _ = write!(
                    s,
                    r#"<rect class="forbidden" x="{xa:.1}" y="{ya:.1}" width="{:.1}" height="{h:.1}"/><line class="edge" x1="{xa:.1}" y1="{ye:.1}" x2="{xb:.1}" y2="{ye:.1}"><title>envelope {} {} {}</title></line>"#,
                    xb - xa,
                    if outside { "max" } else { "min" },
                    crate::event::fmt_num(edge),
                    escape(&self.unit)
                );
            }
            let _ = write!(s, "</g>");
        }
        // Axes and ticks.
        frame_and_value_axis(&mut s, (v0, v1), &y);
        let tstep = nice_step(tspan, 6.0);
        let mut t = (t0 / tstep).ceil() * tstep;
        while t <= t1 + 1e-12 * tstep {
            let xt = x(t);
            let _ = write!(
                s,
                r#"<line class="tickmark" x1="{xt:.1}" y1="{BOTTOM}" x2="{xt:.1}" y2="{:.1}"/><text class="tick" x="{xt:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                BOTTOM + 4.0,
                BOTTOM + 15.0,
                tick_label(t, tstep)
            );
            t += tstep;
        }
        axis_names(&mut s, "s", &self.unit);
        // The data: per column a stroke from its least to its greatest value,
        // joined to the next column's; columns without samples are bridged
        // (a short session has fewer samples than columns) unless they span
        // more than `max_gap_s`.
        let mut path = String::new();
        let n = self.data.columns.len();
        let gap = (self.max_gap_s / tspan * n as f64).ceil() as usize + 1;
        let mut last: Option<usize> = None;
        for (i, c) in self.data.columns.iter().enumerate() {
            if let Some((lo, hi)) = c {
                let xc = LEFT + (i as f64 + 0.5) / n as f64 * (RIGHT - LEFT);
                let joined = last.is_some_and(|l| i - l <= gap);
                let _ = write!(
                    path,
                    "{}{xc:.1},{:.1}L{xc:.1},{:.1}",
                    if joined { "L" } else { "M" },
                    clamp_y(*lo),
                    clamp_y(*hi)
                );
                last = Some(i);
            }
        }
        if !path.is_empty() {
            let _ = write!(s, r#"<path class="data" d="{path}"/>"#);
        }
        // Events, where they happened.
        for (t, kind, text) in &self.marks {
            if *t < t0 || *t > t1 {
                continue;
            }
            let xt = x(*t);
            let _ = write!(
                s,
                r#"<line class="{}" x1="{xt:.1}" y1="{TOP}" x2="{xt:.1}" y2="{BOTTOM}"><title>{:.3} s: {}</title></line>"#,
                kind.class(),
                t,
                escape(text)
            );
        }
        if !offscale.is_empty() {
            offscale.sort_by(f64::total_cmp);
            offscale.dedup();
            let edges: Vec<String> = offscale.iter().map(|e| crate::event::fmt_num(*e)).collect();
            let _ = write!(
                s,
                r#"<text class="offscale" x="{:.1}" y="{:.1}" text-anchor="end">envelope {} {} off scale</text>"#,
                RIGHT - 4.0,
                TOP + 12.0,
                edges.join(", "),
                escape(&self.unit)
            );
        }
        s.push_str("</svg>");
        s
    }
}

/// One assessment across a patient's sessions: a point a session, in
/// order, a line through them; simulated sessions as open circles, sessions
/// on hardware as filled squares. Against the calendar when every session
/// has its date (a gap of weeks between two sessions shows as one), else
/// session by session.
#[derive(Debug, Clone)]
pub struct Trend {
    /// The assessment (`knee.rom_max_deg`).
    pub name: String,
    /// Its unit.
    pub unit: String,
    /// Per session, in order.
    pub points: Vec<TrendPoint>,
}

/// One session's point of a [`Trend`].
#[derive(Debug, Clone)]
pub struct TrendPoint {
    /// The value (NaN: not measured).
    pub value: f64,
    /// The session ran on hardware.
    pub hardware: bool,
    /// What the point says on hover.
    pub title: String,
    /// When the session started, s since the Unix epoch (UTC), if known.
    pub at: Option<i64>,
}

/// Steps of a time axis, s: seconds to a year; the first that gives at
/// most [`TIME_TICKS`] ticks is taken.
const TIME_STEPS: [i64; 25] = [
    1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 10_800, 21_600, 43_200, 86_400,
    172_800, 604_800, 1_209_600, 2_419_200, 7_862_400, 15_724_800, 31_536_000,
];

/// A trend is drawn against the calendar when its sessions span this at
/// least, s (two days).
const CALENDAR_MIN_S: i64 = 2 * 86_400;

/// At most this many ticks on a time axis.
const TIME_TICKS: i64 = 6;

/// A time axis over `(a, b)` s since the epoch: its step and each tick's
/// time and label (`Dec 17` for days and weeks, `Dec 17 2026` beyond, `15:20`
/// within a day, `15:20:05` within minutes), and the axis's name.
fn time_axis((a, b): (i64, i64)) -> (Vec<(i64, String)>, String) {
    let step = TIME_STEPS
        .into_iter()
        .find(|s| (b - a) / s < TIME_TICKS)
        .unwrap_or_else(|| (b - a) / (TIME_TICKS - 1) + 1);
    let when = |t: i64| time::OffsetDateTime::from_unix_timestamp(t).ok();
    let label = |t: i64| {
        let Some(d) = when(t) else {
            return String::new();
        };
        if step >= 2_419_200 {
            format!("{} {} {}", short_month(d.month()), d.day(), d.year())
        } else if step >= 86_400 {
            format!("{} {}", short_month(d.month()), d.day())
        } else if step >= 60 {
            format!("{:02}:{:02}", d.hour(), d.minute())
        } else {
            format!("{:02}:{:02}:{:02}", d.hour(), d.minute(), d.second())
        }
    };
    // Weeks begin on Mondays (the epoch was a Thursday); days at midnight.
    let origin = if step >= 604_800 { 4 * 86_400 } else { 0 };
    let mut ticks = Vec::new();
    let mut t = (a - origin).div_euclid(step) * step + origin;
    while t <= b {
        if t >= a {
            ticks.push((t, label(t)));
        }
        t += step;
    }
    let name = if step >= 86_400 {
        "date (UTC)".to_string()
    } else {
        when(a).map_or("time (UTC)".into(), |d| {
            format!(
                "time (UTC) on {} {} {}",
                short_month(d.month()),
                d.day(),
                d.year()
            )
        })
    };
    (ticks, name)
}

/// `Jan` … `Dec`.
fn short_month(m: time::Month) -> &'static str {
    const NAMES: [&str; 12] = [
        "Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec",
    ];
    NAMES[usize::from(u8::from(m)).saturating_sub(1).min(11)]
}

impl Trend {
    /// The trend as an `<svg>` element.
    pub fn to_svg(&self) -> String {
        let n = self.points.len().max(1);
        let finite: Vec<f64> = self
            .points
            .iter()
            .map(|p| p.value)
            .filter(|v| v.is_finite())
            .collect();
        let (lo, hi) = finite
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let (v0, v1) = if !lo.is_finite() {
            (0.0, 1.0)
        } else if hi - lo < 1e-9 {
            let pad = lo.abs().max(1.0) * 0.05;
            (lo - pad, hi + pad)
        } else {
            let pad = 0.08 * (hi - lo);
            (lo - pad, hi + pad)
        };
        // The calendar when every session has its time and they span
        // [`CALENDAR_MIN_S`] at least (within a day, session order says as
        // much and keeps sessions minutes apart from sitting on one another);
        // padded by a twentieth of the span so that no point sits on the frame.
        let times: Option<Vec<i64>> = self.points.iter().map(|p| p.at).collect();
        let span = times.as_ref().and_then(|t| {
            let (lo, hi) = (t.iter().min().copied()?, t.iter().max().copied()?);
            let pad = (hi - lo) / 20;
            (hi - lo >= CALENDAR_MIN_S).then_some((lo - pad, hi + pad))
        });
        let x = |i: usize| match (&times, span) {
            (Some(t), Some((a, b))) => LEFT + (t[i] - a) as f64 / (b - a) as f64 * (RIGHT - LEFT),
            _ if n == 1 => 0.5 * (LEFT + RIGHT),
            _ => LEFT + 12.0 + i as f64 / (n - 1) as f64 * (RIGHT - LEFT - 24.0),
        };
        let y = |v: f64| BOTTOM - (v - v0) / (v1 - v0) * (BOTTOM - TOP);
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg class="trend" viewBox="0 0 {WIDTH} {HEIGHT}" xmlns="http://www.w3.org/2000/svg" role="img" data-assessment="{}" aria-label="{} [{}] {}">"#,
            escape(&self.name),
            escape(&self.name),
            escape(&self.unit),
            if span.is_some() {
                "over time"
            } else {
                "session by session"
            }
        );
        frame_and_value_axis(&mut s, (v0, v1), &y);
        let tick = |s: &mut String, x: f64, text: &str| {
            let _ = write!(
                s,
                r#"<text class="tick" x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                BOTTOM + 15.0,
                escape(text)
            );
        };
        if let Some((a, b)) = span {
            let (ticks, name) = time_axis((a, b));
            // Labels clear of the axis's name at the bottom right (about 6 px
            // a character).
            let name_left = RIGHT - 6.0 * name.chars().count() as f64 - 6.0;
            for (t, label) in ticks {
                let xt = LEFT + (t - a) as f64 / (b - a) as f64 * (RIGHT - LEFT);
                let _ = write!(
                    s,
                    r#"<line class="grid" x1="{xt:.1}" y1="{TOP}" x2="{xt:.1}" y2="{BOTTOM}"/>"#
                );
                if xt + 3.0 * label.chars().count() as f64 <= name_left {
                    tick(&mut s, xt, &label);
                }
            }
            axis_names(&mut s, &name, &self.unit);
        } else {
            for i in 0..self.points.len() {
                tick(&mut s, x(i), &(i + 1).to_string());
            }
            axis_names(&mut s, "session", &self.unit);
        }
        let mut path = String::new();
        for (i, p) in self.points.iter().enumerate() {
            let v = &p.value;
            if v.is_finite() {
                let _ = write!(
                    path,
                    "{}{:.1},{:.1}",
                    if path.is_empty() { "M" } else { "L" },
                    x(i),
                    y(*v)
                );
            }
        }
        if !path.is_empty() {
            let _ = write!(s, r#"<path class="data" d="{path}"/>"#);
        }
        for (i, p) in self.points.iter().enumerate() {
            let (v, title) = (p.value, &p.title);
            if !v.is_finite() {
                continue;
            }
            let (xi, yi) = (x(i), y(v));
            if p.hardware {
                let _ = write!(
                    s,
                    r#"<rect class="hardware" x="{:.1}" y="{:.1}" width="7" height="7"><title>{}</title></rect>"#,
                    xi - 3.5,
                    yi - 3.5,
                    escape(title)
                );
            } else {
                let _ = write!(
                    s,
                    r#"<circle class="simulated" cx="{xi:.1}" cy="{yi:.1}" r="3.5"><title>{}</title></circle>"#,
                    escape(title)
                );
            }
        }
        s.push_str("</svg>");
        s
    }
}

/// The plotting area's frame, and the value axis over `(v0, v1)` with its
/// grid lines and labels (`y` maps a value to its pixel row).
fn frame_and_value_axis(s: &mut String, (v0, v1): (f64, f64), y: &dyn Fn(f64) -> f64) {
    let _ = write!(
        s,
        r#"<rect class="frame" x="{LEFT}" y="{TOP}" width="{:.1}" height="{:.1}"/>"#,
        RIGHT - LEFT,
        BOTTOM - TOP
    );
    let vstep = nice_step(v1 - v0, 4.0);
    let mut v = (v0 / vstep).ceil() * vstep;
    while v <= v1 + 1e-12 * vstep {
        let yv = y(v);
        let _ = write!(
            s,
            r#"<line class="grid" x1="{LEFT}" y1="{yv:.1}" x2="{RIGHT}" y2="{yv:.1}"/><text class="tick" x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            LEFT - 4.0,
            yv + 3.5,
            tick_label(v, vstep)
        );
        v += vstep;
    }
}

/// The axes' names: `x` at the right end of the horizontal axis, the
/// value's `unit` above the vertical one.
fn axis_names(s: &mut String, x: &str, unit: &str) {
    let _ = write!(
        s,
        r#"<text class="axis" x="{RIGHT}" y="{:.1}" text-anchor="end">{}</text><text class="axis" x="4" y="{:.1}">{}</text>"#,
        HEIGHT - 2.0,
        escape(x),
        TOP - 6.0,
        escape(unit)
    );
}

/// A phase name cut to what fits `width` px (about 6 px a character).
fn clip_label(name: &str, width: f64) -> String {
    let fits = (width / 6.0).floor() as usize;
    if name.chars().count() <= fits {
        name.to_string()
    } else if fits >= 2 {
        let mut s: String = name.chars().take(fits - 1).collect();
        s.push('…');
        s
    } else {
        String::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_every_peak_of_a_long_series() {
        // An hour at 100 Hz with one-sample spikes: each survives in its column.
        let mut d = Decimated::new((0.0, 3600.0), columns());
        for k in 0..360_000 {
            let t = k as f64 * 0.01;
            let v = if k % 50_000 == 25_000 {
                99.0
            } else {
                math::sin(t * 0.1)
            };
            d.add(t, v);
        }
        let peaks = d
            .columns
            .iter()
            .flatten()
            .filter(|(_, hi)| *hi == 99.0)
            .count();
        assert_eq!(peaks, 7);
        let (lo, hi) = d.range().unwrap();
        assert!((lo + 1.0).abs() < 1e-6 && hi == 99.0, "{lo} {hi}");
        assert!(d.columns.iter().all(Option::is_some));
    }

    #[test]
    fn a_plot_names_its_channel_shades_its_envelope_and_marks_its_events() {
        let mut d = Decimated::new((0.0, 10.0), columns());
        for k in 0..=1000 {
            d.add(k as f64 * 0.01, 50.0 + 40.0 * math::sin(k as f64 * 0.01));
        }
        let p = Plot {
            channel: "knee.angle".into(),
            unit: "deg".into(),
            data: d,
            envelope: vec![(0.0, 0.0, 120.0), (5.0, 10.0, 95.0)],
            phases: vec![
                (0.0, 4.0, "warm <up>".into()),
                (4.0, 10.0, "stretch".into()),
            ],
            marks: vec![(6.0, MarkKind::Safety, "stop & hold".into())],
            max_gap_s: 0.03,
        };
        let svg = p.to_svg();
        assert!(svg.starts_with("<svg ") && svg.ends_with("</svg>"));
        assert!(svg.contains(r#"data-channel="knee.angle""#));
        // Both edges of both stretches of the envelope, each with its shade.
        assert_eq!(svg.matches(r#"class="forbidden""#).count(), 4);
        assert_eq!(svg.matches(r#"class="edge""#).count(), 4);
        assert!(svg.contains("envelope max 120 deg") && svg.contains("envelope min 10 deg"));
        assert!(svg.contains("warm &lt;up&gt;") && !svg.contains("<up>"));
        assert!(svg.contains(r#"class="m-safety""#) && svg.contains("stop &amp; hold"));
        // One line: samples in every column, no gap.
        let path = svg.split(r#"<path class="data" d=""#).nth(1).unwrap();
        assert_eq!(path.split('"').next().unwrap().matches('M').count(), 1);
    }

    #[test]
    fn a_short_session_s_samples_are_joined_and_a_long_gap_breaks_the_line() {
        // 0.5 s at 100 Hz over 644 columns: a sample every 13 columns.
        let mut d = Decimated::new((0.0, 0.5), columns());
        for k in 0..50 {
            d.add(k as f64 * 0.01, k as f64);
        }
        let plot = |d: Decimated| Plot {
            channel: "x".into(),
            unit: "1".into(),
            data: d,
            envelope: vec![],
            phases: vec![],
            marks: vec![],
            max_gap_s: 0.03,
        };
        let path = |svg: &str| {
            svg.split(r#"class="data" d=""#)
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap()
                .to_string()
        };
        let joined = path(&plot(d.clone()).to_svg());
        assert_eq!(joined.matches('M').count(), 1, "{joined}");
        // Samples missing for 0.2 s: two lines.
        let mut g = Decimated::new((0.0, 0.5), columns());
        for k in (0..50).filter(|k| !(20..40).contains(k)) {
            g.add(k as f64 * 0.01, k as f64);
        }
        assert_eq!(path(&plot(g).to_svg()).matches('M').count(), 2);
    }

    #[test]
    fn escaped_text_holds_no_markup_control_character_or_noncharacter() {
        assert_eq!(
            escape("a<b & 'c' \"d\">"),
            "a&lt;b &amp; &#39;c&#39; &quot;d&quot;&gt;"
        );
        assert_eq!(
            escape("\u{1b}]0;x\u{7}\r\n\u{85}"),
            "\\x1b]0;x\\x07\\x0d\\x0a\\x85"
        );
        assert_eq!(
            escape("\u{fdd0}\u{fffe}\u{1ffff}ok é"),
            "\\u{fdd0}\\u{fffe}\\u{1ffff}ok é"
        );
        // As the text report shows controls.
        assert_eq!(
            escape("\u{1b}[2J"),
            super::super::terminal_safe("\u{1b}[2J")
        );
    }

    fn point(value: f64, hardware: bool, title: &str, at: Option<i64>) -> TrendPoint {
        TrendPoint {
            value,
            hardware,
            title: title.into(),
            at,
        }
    }

    #[test]
    fn a_trend_draws_a_point_a_session_and_tells_hardware_from_simulation() {
        let t = Trend {
            name: "knee.rom_max_deg".into(),
            unit: "deg".into(),
            points: vec![
                point(32.0, false, "session 1", None),
                point(f64::NAN, false, "session 2: not measured", None),
                point(47.7, true, "session 3 <hw>", None),
                point(53.4, false, "session 4", None),
            ],
        };
        let svg = t.to_svg();
        assert!(svg.contains(">session</text>"), "by session without dates");
        assert_eq!(svg.matches(r#"<circle class="simulated""#).count(), 2);
        assert_eq!(svg.matches(r#"<rect class="hardware""#).count(), 1);
        assert!(svg.contains("session 3 &lt;hw&gt;"));
        let path = svg.split(r#"<path class="data" d=""#).nth(1).unwrap();
        assert_eq!(
            path.split('"').next().unwrap().matches('L').count(),
            2,
            "three points joined"
        );
    }

    /// The x positions of a trend's points, in order.
    fn xs(svg: &str) -> Vec<f64> {
        svg.split(r#"<circle class="simulated" cx=""#)
            .skip(1)
            .map(|p| p.split('"').next().unwrap().parse().unwrap())
            .collect()
    }

    /// Sessions over weeks sit on the calendar: a three-week break is three
    /// times as wide as a week, and the axis is dated.
    #[test]
    fn a_trend_over_weeks_is_drawn_against_the_calendar() {
        let day = 86_400;
        let monday = crate::clock::parse_utc("2026-11-02T09:00:00Z").unwrap();
        let at = [monday, monday + 7 * day, monday + 28 * day];
        let t = Trend {
            name: "knee.rom_max_deg".into(),
            unit: "deg".into(),
            points: at
                .iter()
                .enumerate()
                .map(|(i, a)| point(40.0 + i as f64, false, "s", Some(*a)))
                .collect(),
        };
        let svg = t.to_svg();
        let x = xs(&svg);
        let (week, break3) = (x[1] - x[0], x[2] - x[1]);
        assert!((break3 / week - 3.0).abs() < 0.01, "{x:?}");
        assert!(svg.contains(">date (UTC)</text>"), "{svg}");
        assert!(
            svg.contains(">Nov 9</text>"),
            "a week's tick on its Monday: {svg}"
        );
        // Within a day (hours or seconds apart): session by session.
        let t = Trend {
            points: (0..3)
                .map(|i| point(1.0, false, "s", Some(monday + i * 3600)))
                .collect(),
            ..t
        };
        let svg = t.to_svg();
        assert!(svg.contains(">session</text>"), "{svg}");
        let x = xs(&svg);
        assert!(
            x[1] - x[0] > 100.0 && (x[2] - x[1] - (x[1] - x[0])).abs() < 0.2,
            "{x:?}"
        );
        // A session without its date: session by session for all.
        let mut t = t;
        t.points[1].at = Some(monday + 30 * day);
        assert!(!t.to_svg().contains(">session</text>"));
        t.points[1].at = None;
        assert!(t.to_svg().contains(">session</text>"));
    }

    #[test]
    fn time_axes_take_at_most_six_ticks_of_a_round_step() {
        for span in [
            1,
            59,
            3_600,
            86_400,
            30 * 86_400,
            400 * 86_400,
            40 * 365 * 86_400,
        ] {
            let (ticks, _) = time_axis((1_797_520_800, 1_797_520_800 + span));
            assert!(ticks.len() <= 6, "{span}: {ticks:?}");
            assert!(!ticks.is_empty() || span < 2, "{span}");
        }
        let (ticks, name) = time_axis((1_797_520_800, 1_797_520_800 + 3 * 3600));
        assert_eq!(name, "time (UTC) on Dec 17 2026");
        assert_eq!(ticks[0].1, "16:00", "on the hour");
        let (ticks, _) = time_axis((1_797_520_800, 1_797_520_800 + 300 * 86_400));
        assert_eq!(ticks[0].1, "Jan 25 2027", "a Monday, dated: {ticks:?}");
    }

    #[test]
    fn nice_steps_and_labels() {
        assert_eq!(nice_step(100.0, 4.0), 50.0);
        assert_eq!(nice_step(7.0, 6.0), 2.0);
        assert_eq!(nice_step(0.3, 4.0), 0.1);
        assert_eq!(tick_label(0.30000000000000004, 0.1), "0.3");
        assert_eq!(tick_label(-1e-17, 0.1), "0.0");
        assert_eq!(tick_label(250.0, 50.0), "250");
    }
}
