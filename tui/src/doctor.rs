//! `thera doctor`: the host's checks for a real-time loop, each with its
//! fix, then the wake-up probe's histogram — the floor this host gives any
//! loop — and the verdict; as text, or as JSON with `--json`. The checks
//! and the probe are the engine's (`thera_engine::doctor`); this is their
//! command line.

use std::io::Write as _;
use std::process::ExitCode;

use anyhow::Result;
use serde_json::json;
use thera_engine::doctor::{self, Finding, ThisHost};

/// Check the host, probe it for `probe_s` seconds at `rate_hz` (none when
/// 0), and print what was found. Exits 0 whatever the verdict: it is the
/// output, not a failure of the command.
pub fn run(probe_s: f64, rate_hz: f64, json: bool) -> Result<ExitCode> {
    let mut findings = doctor::inspect(&ThisHost);
    let mut out = std::io::stdout().lock();
    if !json {
        let _ = writeln!(
            out,
            "thera doctor: what this host gives a real-time control loop\n"
        );
        for f in &findings {
            let _ = write!(out, "{}", finding_text(f));
        }
        if probe_s > 0.0 {
            let _ = writeln!(
                out,
                "\nwake-up probe: {probe_s} s at {rate_hz:.0} Hz on absolute deadlines, set up as the control loop ...",
            );
            let _ = out.flush();
        }
    }
    let probe = (probe_s > 0.0).then(|| doctor::probe(probe_s, rate_hz));
    if let Some(p) = &probe {
        findings.push(doctor::probe_finding(p));
    }
    let verdict = doctor::verdict(&findings);
    if json {
        let v = json!({
            "verdict": verdict,
            "findings": findings,
            "probe": probe,
        });
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&v).unwrap_or_default()
        );
    } else {
        if let (Some(p), Some(f)) = (&probe, findings.last()) {
            let _ = write!(out, "{}", doctor::histogram_text(&p.lateness));
            let _ = write!(out, "{}", finding_text(f));
        }
        let _ = writeln!(out, "\nverdict {}: {}", verdict.level.word(), verdict.text);
    }
    Ok(ExitCode::SUCCESS)
}

/// A finding in two lines: level, check and what was found; then its fix.
fn finding_text(f: &Finding) -> String {
    let mut s = format!("  {:<5} {:<23} {}\n", f.level.word(), f.check, f.found);
    if let Some(fix) = &f.fix {
        s += &format!("        {:<23} fix: {fix}\n", "");
    }
    s
}
