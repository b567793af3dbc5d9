//! The session page end to end: every shipped protocol's page parses as
//! HTML by html5lib's strict parser (the WHATWG parsing algorithm, a parser
//! no one here wrote; `.ci/run` installs it), names no external resource,
//! and holds one plot per declared monitor channel with its envelope and the
//! phases; a killed session's recording gets a page that says it was
//! interrupted; headless Chromium renders pages to PNG without a console
//! error (`.ci/run` installs Chromium).

// Waiting on a real process needs the wall clock; unwrap is fine in a test.
#![allow(clippy::unwrap_used, clippy::disallowed_methods)]

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use thera_devices::SimRegistry;
use thera_engine::device::Registry;
use thera_tests::html::{assert_parses, assert_self_contained, chromium};
use thera_tests::*;

thera_tests::binary_helpers!();

/// Each plot of the page: its channel and its SVG.
fn plots(page: &str) -> Vec<(String, String)> {
    page.split(r#"<svg class="plot""#)
        .skip(1)
        .map(|rest| {
            let svg = &rest[..rest.find("</svg>").unwrap()];
            let at = svg.find(r#"data-channel=""#).unwrap() + 14;
            let channel = svg[at..at + svg[at..].find('"').unwrap()].to_string();
            (channel, svg.to_string())
        })
        .collect()
}

/// The page holds one plot per monitor channel of each recorded device,
/// each with the phases behind it and, on a limited channel, its envelope.
fn assert_plots(page: &str, session: &Path) {
    let m = manifest(session);
    let found = plots(page);
    let kinds = SimRegistry.kinds();
    let mut expected = 0;
    for d in m["devices"].as_array().unwrap() {
        let (name, kind) = (d["name"].as_str().unwrap(), d["kind"].as_str().unwrap());
        let spec = kinds
            .iter()
            .map(|k| k.spec())
            .find(|s| s.kind == kind)
            .unwrap();
        for ch in spec.monitor {
            expected += 1;
            let channel = format!("{name}.{ch}");
            let mine: Vec<&(String, String)> = found.iter().filter(|p| p.0 == channel).collect();
            assert_eq!(mine.len(), 1, "one plot of {channel}");
            let svg = &mine[0].1;
            assert!(
                svg.contains(r#"<path class="data" d="M"#),
                "{channel}: no data"
            );
            assert!(svg.contains(r#"class="phase""#), "{channel}: no phases");
            if spec.limits.iter().any(|l| l.channel == *ch) {
                assert!(
                    svg.contains(r#"class="edge""#) || svg.contains("off scale"),
                    "{channel}: no envelope"
                );
            }
        }
    }
    assert_eq!(found.len(), expected, "no other plot");
}

#[test]
fn every_shipped_protocol_gets_a_self_contained_page_with_a_plot_per_monitor_channel() {
    let mut pages = 0;
    for protocol in protocols() {
        let rel = protocol.strip_prefix(root()).unwrap().display().to_string();
        let mut runs: Vec<Vec<String>> = vec![vec![]];
        for patient in patients().into_iter().filter(|p| fits(&protocol, p)) {
            runs.push(vec!["--patient".into(), patient.display().to_string()]);
        }
        for extra in runs {
            let name = format!("page-{pages}");
            let page = scratch(&name).join("page.html");
            let page_s = page.display().to_string();
            let mut args = vec![rel.as_str(), "--html", page_s.as_str()];
            args.extend(extra.iter().map(String::as_str));
            let (o, out) = dry_run(&format!("{name}-rec"), &args);
            let stderr = String::from_utf8_lossy(&o.stderr);
            assert!(o.status.code().is_some_and(|c| c < 8), "{args:?}: {stderr}");
            assert!(stderr.contains(&format!("page       {page_s}")), "{stderr}");
            let session = only_session(&out);
            let text = std::fs::read_to_string(&page).unwrap();
            assert_parses(&page);
            assert_self_contained(&text);
            assert_plots(&text, &session);
            // What the page says of the session, from its files.
            let m = manifest(&session);
            assert!(text.contains(m["protocol"]["sha256"].as_str().unwrap()));
            assert!(text.contains("<h2>Phases</h2>") && text.contains("class=\"timeline\""));
            assert!(text.contains("Closest approach to each limit"), "{args:?}");
            assert!(!text.contains("This session was interrupted"));
            // `thera report` makes the same page from the recording alone.
            let again = session.join("report.html");
            let o = run(&["report", &session.display().to_string()]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            assert_eq!(std::fs::read_to_string(&again).unwrap(), text);
            pages += 1;
        }
    }
    assert!(pages >= 12, "{pages} pages");
}

/// The recording of a session that stopped on a breach: its page marks the
/// supervisor's stop where it happened and says what tripped it.
#[test]
fn a_stopped_session_s_page_marks_its_safety_events() {
    let page = scratch("page-stop").join("page.html");
    let page_s = page.display().to_string();
    let (o, out) = dry_run(
        "page-stop-rec",
        &["tests/fixtures/good/leg_drop.rhai", "--html", &page_s],
    );
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let session = only_session(&out);
    let text = std::fs::read_to_string(&page).unwrap();
    assert_parses(&page);
    let ev = events(&session);
    let stop = ev.iter().find(|e| e["type"] == "stop_begin").unwrap();
    let t = stop["t"].as_f64().unwrap();
    // In every plot of the device, and in the events table.
    let device = stop["device"].as_str().unwrap();
    for (channel, svg) in plots(&text) {
        if channel.starts_with(&format!("{device}.")) {
            assert!(
                svg.contains(r#"class="m-safety""#)
                    && svg.contains(&format!("<title>{t:.3} s: {device}: protective stop")),
                "{channel}"
            );
        }
    }
    assert!(text.contains(r#"<span class="outcome bad">safety_stop</span>"#));
    assert!(text.contains("first fault: SAFE-"), "the cause");
}

/// A protocol that completed ends in its stop: the page lists that stop,
/// the safe state reached and the plant's end as the session's end, not as
/// safety events, and marks them so in the plots.
#[test]
fn a_completed_session_s_page_lists_its_end_as_the_end_not_as_safety() {
    let page = scratch("page-end").join("page.html");
    let page_s = page.display().to_string();
    let (o, out) = dry_run(
        "page-end-rec",
        &["tests/fixtures/good/short_hold.rhai", "--html", &page_s],
    );
    assert_eq!(o.status.code(), Some(0));
    let session = only_session(&out);
    let text = std::fs::read_to_string(&page).unwrap();
    assert_parses(&page);
    let ev = events(&session);
    let stop = ev.iter().find(|e| e["type"] == "stop_begin").unwrap();
    assert_eq!(stop["cause"], "completed");
    let t = stop["t"].as_f64().unwrap();
    let end_row = format!("<tr><td>{t:.3}</td><td>end</td><td>knee: protective stop (completed)");
    assert!(text.contains(&end_row), "{end_row} in the events table");
    assert!(text.contains("<td>end</td><td>knee: safe state reached"));
    assert!(!text.contains("<td>safety</td>"), "no safety event");
    let (_, svg) = plots(&text).into_iter().next().unwrap();
    assert!(svg.contains(r#"class="m-end""#) && !svg.contains(r#"class="m-safety""#));
}

/// A script's texts with terminal control characters: the page shows them
/// escaped as the text report does, and stays valid HTML (HTML allows no
/// control character, not even as a reference).
#[test]
fn a_script_s_control_characters_are_shown_escaped_on_the_page() {
    let page = scratch("page-control").join("page.html");
    let page_s = page.display().to_string();
    let (o, _) = dry_run(
        "page-control-rec",
        &[
            "tests/fixtures/good/control_characters.rhai",
            "--html",
            &page_s,
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_parses(&page);
    let text = std::fs::read_to_string(&page).unwrap();
    assert!(text.contains(r"\x1b]0;pwned\x07"), "the log line, escaped");
    assert!(
        text.contains(r"line one\x0dOVERWRITTEN"),
        "the mark, escaped"
    );
    assert!(!text.chars().any(|c| c.is_control() && c != '\n'));
}

/// The newest session directory under `out`, once its telemetry holds more
/// than `rows` rows.
fn wait_for_rows(out: &Path, rows: usize, child: &mut std::process::Child) -> PathBuf {
    let t0 = Instant::now();
    loop {
        if let Some(Ok(e)) = std::fs::read_dir(out).ok().and_then(|mut d| d.next()) {
            let s = e.path();
            let n =
                std::fs::read_to_string(s.join("telemetry.csv")).map_or(0, |t| t.lines().count());
            if n > rows {
                return s;
            }
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!("thera ended before the test killed it: {status}");
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no telemetry");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_killed_session_gets_a_page_that_says_it_was_interrupted() {
    let out = scratch("page-kill");
    let mut child = thera()
        .args([
            "run",
            "tests/fixtures/good/long_hold.rhai",
            "--headless",
            "--no-rt",
        ])
        .args(["--skip-preflight", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let session = wait_for_rows(&out, 150, &mut child);
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(manifest(&session)["outcome"]["code"], "unfinished");
    assert!(!session.join("report.json").exists());
    let page = session.join("report.html");
    let o = run(&["report", &session.display().to_string()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&page).unwrap();
    assert_parses(&page);
    assert_self_contained(&text);
    assert!(text.contains("This session was interrupted."), "the banner");
    assert!(text.contains(r#"<span class="outcome warn">interrupted</span>"#));
    assert!(text.contains("No device summary: the session's end was not recorded."));
    // What was recorded is drawn: the hold phase, not ended, and the data.
    assert!(text.contains("not ended (the recording stops)"));
    assert_plots(&text, &session);
}

/// A page that cannot be written is a warning: the session's own outcome
/// and exit code stand.
#[test]
fn a_page_that_cannot_be_written_leaves_the_session_s_exit_code() {
    let dir = scratch("page-unwritable");
    let page = dir.join("no-such-dir/page.html").display().to_string();
    let (o, out) = dry_run(
        "page-unwritable-rec",
        &["tests/fixtures/good/leg_drop.rhai", "--html", &page],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "the safety stop's code: {stderr}");
    assert!(
        stderr.contains("warning: no session page was written"),
        "{stderr}"
    );
    assert!(only_session(&out).join("report.json").exists());
}

#[test]
fn thera_report_refuses_a_directory_that_is_not_a_recording() {
    let dir = scratch("page-not-a-recording");
    let o = run(&["report", &dir.display().to_string()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("not a session recording (no manifest.json"),
        "{stderr}"
    );
    assert!(!dir.join("report.html").exists());
}

#[test]
fn chromium_renders_pages_without_console_errors() {
    let dir = scratch("page-chromium");
    // The check can fail: a page with a script error is caught.
    let bad = dir.join("bad.html");
    std::fs::write(
        &bad,
        "<!DOCTYPE html><html><head><title>bad</title></head><body><script>console.error('broken page'); nosuch();</script></body></html>",
    )
    .unwrap();
    let caught = chromium(&bad, &dir.join("bad.png"));
    assert!(!caught.is_empty(), "a console error is seen");
    for (protocol, patient) in [
        (
            "protocols/knee_progressive_stretch.rhai",
            "protocols/patients/stiff_knee.toml",
        ),
        (
            "protocols/moonwalker_supported_walking.rhai",
            "protocols/patients/weak_leg_walker.toml",
        ),
    ] {
        let page = dir.join(format!(
            "{}.html",
            Path::new(protocol).file_stem().unwrap().to_string_lossy()
        ));
        let page_s = page.display().to_string();
        let (o, _) = dry_run(
            "page-chromium-rec",
            &[protocol, "--patient", patient, "--html", &page_s],
        );
        assert!(o.status.code().is_some_and(|c| c < 8));
        let png = page.with_extension("png");
        let console = chromium(&page, &png);
        assert!(console.is_empty(), "{}: {console:?}", page.display());
        let bytes = std::fs::read(&png).unwrap();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "a PNG");
        assert!(
            bytes.len() > 50_000,
            "a drawn page, not a blank one: {} bytes",
            bytes.len()
        );
    }
}
