//! A trial's report, built from its patients' runs: outcomes by cause,
//! each device's metrics and envelope margins as spreads, the worst
//! patients, the sensitivity table, and the statement of what the
//! evidence is; as text, as JSON, and the per-patient CSV.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use super::stats::{rank_biserial, spearman, Spread};
use super::{PatientRun, TrialOptions};
use crate::event::fmt_num;

/// What a trial's results are evidence of, printed with every report.
pub const CONTEXT_OF_USE: &str = "Context of use: these are simulated results — the protocol run on the device models and simulated patients of this release, under the same engine and safety supervisor as a real session. They are evidence about the protocol and the models, for preparing and adapting a protocol before anyone is strapped in; they are not clinical evidence, and say nothing of a patient the models do not describe.";

/// How many worst patients the report names.
pub const WORST: usize = 5;

/// A cause and how many runs ended by it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CauseCount {
    /// The cause.
    pub cause: String,
    /// Runs.
    pub count: usize,
    /// Share of the runs.
    pub share: f64,
}

/// One metric or margin across the patients.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SpreadLine {
    /// Metric name, or the limited channel.
    pub name: String,
    /// Unit.
    pub unit: String,
    /// Its spread (None: never measured).
    pub spread: Option<Spread>,
}

/// One device across the patients.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DeviceSpreads {
    /// Session name.
    pub name: String,
    /// Each metric.
    pub metrics: Vec<SpreadLine>,
    /// Each limited channel's margin to its envelope (units of the channel).
    pub margins: Vec<SpreadLine>,
}

/// One of the worst patients.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct WorstPatient {
    /// Its index.
    pub index: u64,
    /// Why it is among the worst: its stop, or its smallest margin.
    pub why: String,
    /// The patient profile written for it, when written.
    pub profile: Option<String>,
    /// The command that reproduces its run bit for bit.
    pub command: String,
}

/// One varied parameter's influence.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Sensitivity {
    /// The population key.
    pub key: String,
    /// Rank-biserial correlation between stopped and completed runs
    /// (+1: the stopped runs have the larger values); None without both.
    pub stop_separation: Option<f64>,
    /// The margin it correlates with most (Spearman): device.channel, rho.
    pub strongest_margin: Option<(String, f64)>,
}

/// The trial's report.
#[derive(Debug, Clone, Serialize)]
pub struct TrialReport {
    /// Protocol file.
    pub protocol: String,
    /// Population name.
    pub population: String,
    /// Population file.
    pub population_file: String,
    /// Population seed.
    pub seed: u64,
    /// Patients asked for (of this slice, for a shard).
    pub asked: u64,
    /// The slice of the population run, `K/N`, for a shard.
    pub shard: Option<String>,
    /// Patients run.
    pub runs: usize,
    /// Stopped early (Ctrl-C): the report is of the patients that finished.
    pub partial: bool,
    /// `--set` overrides.
    pub sets: BTreeMap<String, f64>,
    /// Outcomes by cause, most frequent first.
    pub outcomes: Vec<CauseCount>,
    /// Each device.
    pub devices: Vec<DeviceSpreads>,
    /// The worst patients: stopped first, then by the largest share of an
    /// envelope used.
    pub worst: Vec<WorstPatient>,
    /// The varied numeric parameters, the strongest influence first.
    pub sensitivity: Vec<Sensitivity>,
    /// What this evidence is.
    pub context_of_use: String,
}

/// A TOML value as one CSV or report cell.
fn cell(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Float(x) => format!("{x}"),
        other => other.to_string(),
    }
}

/// A number from a varied value (None for text).
fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(x) => Some(*x),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// A CSV field, quoted where it must be (RFC 4180).
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The `thera dry-run` command that reproduces patient `run` from `profile`.
pub fn reproduce_command(opts: &TrialOptions, run: &PatientRun, profile: &str) -> String {
    let mut c = format!(
        "thera dry-run {} --patient {} --seed {}",
        opts.protocol.display(),
        profile,
        run.patient.seed
    );
    for (k, v) in &opts.sets {
        let _ = write!(c, " --set {k}={v}");
    }
    if opts.max_duration_s != crate::prepare::SessionOptions::new("").max_duration_s {
        let _ = write!(c, " --max-duration {}", opts.max_duration_s);
    }
    c
}

impl TrialReport {
    /// The report of `runs` (in patient order); `worst_dir`, when given, is
    /// where the worst patients' profiles are written (as
    /// `patient-K.toml`), named in their commands.
    pub fn build(
        opts: &TrialOptions,
        runs: &[PatientRun],
        partial: bool,
        worst_dir: Option<&Path>,
    ) -> std::io::Result<TrialReport> {
        let n = runs.len();
        let mut causes: BTreeMap<&str, usize> = BTreeMap::new();
        for r in runs {
            *causes.entry(&*r.cause).or_default() += 1;
        }
        let mut outcomes: Vec<CauseCount> = causes
            .into_iter()
            .map(|(cause, count)| CauseCount {
                cause: cause.to_string(),
                count,
                share: count as f64 / n.max(1) as f64,
            })
            .collect();
        outcomes.sort_by(|a, b| b.count.cmp(&a.count).then(a.cause.cmp(&b.cause)));

        let devices = match runs.first() {
            None => Vec::new(),
            Some(first) => first
                .devices
                .iter()
                .enumerate()
                .map(|(d, dev)| DeviceSpreads {
                    name: dev.name.to_string(),
                    metrics: dev
                        .metrics
                        .iter()
                        .enumerate()
                        .map(|(i, (name, unit, _))| SpreadLine {
                            name: name.to_string(),
                            unit: unit.to_string(),
                            spread: Spread::of(runs.iter().map(|r| r.devices[d].metrics[i].2)),
                        })
                        .collect(),
                    margins: dev
                        .margins
                        .iter()
                        .enumerate()
                        .map(|(i, (channel, unit, _, _))| SpreadLine {
                            name: channel.to_string(),
                            unit: unit.to_string(),
                            spread: Spread::of(runs.iter().map(|r| r.devices[d].margins[i].2)),
                        })
                        .collect(),
                })
                .collect(),
        };

        // The worst: stopped runs first, then the largest share used.
        let mut order: Vec<&PatientRun> = runs.iter().collect();
        order.sort_by(|a, b| {
            b.stopped()
                .cmp(&a.stopped())
                .then(b.worst_used_pct().total_cmp(&a.worst_used_pct()))
                .then(a.patient.index.cmp(&b.patient.index))
        });
        let mut worst = Vec::new();
        if let Some(dir) = worst_dir {
            if !order.is_empty() {
                std::fs::create_dir_all(dir)?;
            }
        }
        for r in order.into_iter().take(WORST) {
            let why = if r.stopped() {
                format!("{}: {}", r.cause, r.detail)
            } else {
                let closest = r
                    .devices
                    .iter()
                    .flat_map(|d| d.margins.iter().map(move |m| (d, m)))
                    .max_by(|a, b| a.1 .3.total_cmp(&b.1 .3));
                match closest {
                    Some((d, m)) => format!(
                        "completed; closest: {}.{} margin {} {} ({:.0} % of its envelope used)",
                        d.name,
                        m.0,
                        fmt_num(m.2),
                        m.1,
                        m.3
                    ),
                    None => "completed".into(),
                }
            };
            let (profile, shown) = match worst_dir {
                Some(dir) => {
                    let path = dir.join(format!("patient-{}.toml", r.patient.index));
                    // Drawn again: a trial keeps no patient's whole profile.
                    let profile = opts.population.patient(r.patient.index).profile;
                    let text = toml::to_string(&profile.table)
                        .map_err(|e| std::io::Error::other(e.to_string()))?;
                    std::fs::write(&path, text)?;
                    let shown = path.display().to_string();
                    (Some(shown.clone()), shown)
                }
                None => (None, format!("patient-{}.toml", r.patient.index)),
            };
            worst.push(WorstPatient {
                index: r.patient.index,
                why,
                command: reproduce_command(opts, r, &shown),
                profile,
            });
        }

        // Sensitivity of the numeric keys.
        let stopped: Vec<bool> = runs.iter().map(PatientRun::stopped).collect();
        let margin_cols: Vec<(String, Vec<f64>)> = match runs.first() {
            None => Vec::new(),
            Some(first) => first
                .devices
                .iter()
                .enumerate()
                .flat_map(|(d, dev)| {
                    dev.margins.iter().enumerate().map(move |(i, m)| {
                        (
                            format!("{}.{}", dev.name, m.0),
                            runs.iter().map(|r| r.devices[d].margins[i].2).collect(),
                        )
                    })
                })
                .collect(),
        };
        let mut sensitivity = Vec::new();
        for (j, key) in opts.population.vary.keys().enumerate() {
            let xs: Vec<f64> = runs
                .iter()
                .map(|r| number(&r.patient.values[j].1).unwrap_or(f64::NAN))
                .collect();
            if xs.iter().all(|x| !x.is_finite()) {
                continue;
            }
            let strongest = margin_cols
                .iter()
                .filter_map(|(name, ys)| spearman(&xs, ys).map(|rho| (name.clone(), rho)))
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
            sensitivity.push(Sensitivity {
                key: key.clone(),
                stop_separation: rank_biserial(&xs, &stopped),
                strongest_margin: strongest,
            });
        }
        let strength = |s: &Sensitivity| {
            (
                s.stop_separation.map_or(0.0, f64::abs),
                s.strongest_margin.as_ref().map_or(0.0, |m| m.1.abs()),
            )
        };
        sensitivity.sort_by(|a, b| {
            let (sa, ma) = strength(a);
            let (sb, mb) = strength(b);
            sb.total_cmp(&sa)
                .then(mb.total_cmp(&ma))
                .then(a.key.cmp(&b.key))
        });

        Ok(TrialReport {
            protocol: opts.protocol.display().to_string(),
            population: opts.population.name.clone(),
            population_file: opts.population.path.display().to_string(),
            seed: opts.population.seed,
            asked: {
                let r = opts.indices();
                r.end - r.start
            },
            shard: opts.shard.map(|(k, n)| format!("{k}/{n}")),
            runs: n,
            partial,
            sets: opts.sets.clone(),
            outcomes,
            devices,
            worst,
            sensitivity,
            context_of_use: CONTEXT_OF_USE.to_string(),
        })
    }

    /// The report as text for a terminal.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "trial      {} across {} ({}, seed {})",
            self.protocol, self.population, self.population_file, self.seed
        );
        let _ = writeln!(
            s,
            "patients   {} of {}{}",
            self.runs,
            self.asked,
            if self.partial {
                " — PARTIAL: stopped before every patient was run"
            } else {
                ""
            }
        );
        if let Some(sh) = &self.shard {
            let _ = writeln!(
                s,
                "shard      {sh} of the population (merge the shards with `thera trial merge`)"
            );
        }
        for (k, v) in &self.sets {
            let _ = writeln!(s, "set        {k} = {v}");
        }
        let _ = writeln!(s, "\noutcomes");
        for o in &self.outcomes {
            let _ = writeln!(
                s,
                "  {:<44} {:>6}  {:>5.1} %",
                o.cause,
                o.count,
                100.0 * o.share
            );
        }
        let row = |s: &mut String, l: &SpreadLine| {
            let label = format!("{} [{}]", l.name, l.unit);
            match &l.spread {
                Some(p) => {
                    let _ = writeln!(
                        s,
                        "    {label:<34} {:>10} {:>10} {:>10} {:>10} {:>10}",
                        fmt_num(p.min),
                        fmt_num(p.p5),
                        fmt_num(p.median),
                        fmt_num(p.p95),
                        fmt_num(p.max)
                    );
                }
                None => {
                    let _ = writeln!(s, "    {label:<34} never measured");
                }
            }
        };
        for d in &self.devices {
            let _ = writeln!(
                s,
                "\ndevice {}  {:>44} {:>10} {:>10} {:>10} {:>10}",
                d.name, "min", "p5", "median", "p95", "max"
            );
            for m in &d.metrics {
                row(&mut s, m);
            }
            let _ = writeln!(s, "  margin to the envelope");
            for m in &d.margins {
                row(&mut s, m);
            }
        }
        let _ = writeln!(
            s,
            "\nworst patients (stopped first, then the smallest margin)"
        );
        for w in &self.worst {
            let _ = writeln!(s, "  #{:<6} {}", w.index, w.why);
            let _ = writeln!(s, "          {}", w.command);
        }
        let _ = writeln!(
            s,
            "\nsensitivity (rank-biserial: stopped vs completed; Spearman: strongest margin)"
        );
        for x in &self.sensitivity {
            let sep = x
                .stop_separation
                .map_or("-".to_string(), |r| format!("{r:+.2}"));
            let m = x
                .strongest_margin
                .as_ref()
                .map_or("-".to_string(), |(n, r)| format!("{r:+.2} {n}"));
            let _ = writeln!(s, "  {:<40} {:>6}   {}", x.key, sep, m);
        }
        let _ = writeln!(s, "\n{}", self.context_of_use);
        s
    }
}

/// The per-patient CSV: index, seed, base profile, each varied key, the
/// outcome, then each device's metrics and margins. Wall-clock time is
/// left out: the file is the same whatever the threads and the machine.
pub fn patients_csv(opts: &TrialOptions, runs: &[PatientRun]) -> String {
    let mut head: Vec<String> = ["patient", "seed", "base"].map(String::from).to_vec();
    head.extend(opts.population.vary.keys().cloned());
    head.extend(
        ["outcome", "cause", "within_limits", "duration_s"]
            .map(String::from)
            .to_vec(),
    );
    if let Some(first) = runs.first() {
        for d in &first.devices {
            head.extend(d.metrics.iter().map(|m| format!("{}.{}", d.name, m.0)));
            head.extend(
                d.margins
                    .iter()
                    .map(|m| format!("{}.margin.{}", d.name, m.0)),
            );
        }
    }
    let mut out = String::new();
    let line = |out: &mut String, cells: Vec<String>| {
        let cells: Vec<String> = cells.iter().map(|c| csv_field(c)).collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    };
    line(&mut out, head);
    for r in runs {
        let mut c = vec![
            r.patient.index.to_string(),
            r.patient.seed.to_string(),
            r.patient.base.to_string(),
        ];
        c.extend(r.patient.values.iter().map(|(_, v)| cell(v)));
        c.push(r.outcome.to_string());
        c.push(r.cause.to_string());
        c.push(r.within_limits.to_string());
        c.push(format!("{}", r.duration_s));
        for d in &r.devices {
            c.extend(d.metrics.iter().map(|m| format!("{}", m.2)));
            c.extend(d.margins.iter().map(|m| format!("{}", m.2)));
        }
        line(&mut out, c);
    }
    out
}
