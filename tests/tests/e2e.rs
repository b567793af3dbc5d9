//! End-to-end tests over the built `thera` binary: every shipped protocol with
//! every shipped patient, determinism, the bad-script fixtures, envelope
//! clamping and stops, and signals during a real-time session.

// Helpers here are not `#[test]` functions, so allow unwrap for them too; and
// waiting for a child process is test-harness time, not session time.
#![allow(clippy::unwrap_used, clippy::disallowed_methods)]

use std::path::Path;
use std::time::{Duration, Instant};

use thera_tests::*;

thera_tests::binary_helpers!();

fn out_str(o: &std::process::Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The largest |value| of a telemetry column.
fn peak(session: &Path, name: &str) -> f64 {
    let (h, rows) = telemetry(session);
    let c = column(&h, name);
    rows.iter().map(|r| r[c].abs()).fold(0.0, f64::max)
}

/// The range of a telemetry column while the session ran (before its stop:
/// after it the orthosis is transparent and the leg moves on its own).
fn range(session: &Path, name: &str) -> (f64, f64) {
    let (h, rows) = telemetry(session);
    let c = column(&h, name);
    let t_stop = events(session)
        .iter()
        .find(|e| e["type"] == "stop_begin")
        .and_then(|e| e["t"].as_f64())
        .unwrap_or(f64::MAX);
    rows.iter()
        .filter(|r| r[0] <= t_stop)
        .fold((f64::MAX, f64::MIN), |(lo, hi), r| {
            (lo.min(r[c]), hi.max(r[c]))
        })
}

/// Every shipped protocol with every shipped patient that fits it runs
/// clean; a profile for a device the protocol does not use is refused
/// before anything moves, saying so.
#[test]
fn every_protocol_dry_runs_clean_with_every_fitting_patient() {
    let protocols = protocols();
    let patients = patients();
    assert!(protocols.len() >= 2 && patients.len() >= 2);
    let mut fitting = 0;
    for proto in &protocols {
        for patient in &patients {
            if !fits(proto, patient) {
                let (o, out) = dry_run(
                    "misfit",
                    &[
                        proto.to_str().unwrap(),
                        "--patient",
                        patient.to_str().unwrap(),
                    ],
                );
                let (_, se) = out_str(&o);
                assert_eq!(o.status.code(), Some(1), "{proto:?} × {patient:?}: {se}");
                assert!(
                    se.contains("is for a device kind the protocol does not use"),
                    "{se}"
                );
                let nothing = std::fs::read_dir(&out).map_or(true, |mut d| d.next().is_none());
                assert!(nothing, "no session was recorded");
                continue;
            }
            fitting += 1;
            let (o, out) = dry_run(
                "matrix",
                &[
                    proto.to_str().unwrap(),
                    "--patient",
                    patient.to_str().unwrap(),
                ],
            );
            let (so, se) = out_str(&o);
            assert_eq!(
                o.status.code(),
                Some(0),
                "{proto:?} × {patient:?}\n{so}\n{se}"
            );
            assert!(so.contains("outcome    completed"), "{so}");
            let s = only_session(&out);
            let ev = events(&s);
            let last = ev.last().unwrap();
            assert_eq!(last["type"], "session_end");
            assert_eq!(last["outcome"], "completed");
            assert!(
                ev.iter().any(|e| e["type"] == "stop_reached"),
                "ends in a stop"
            );
            assert!(
                !ev.iter().any(|e| e["type"] == "safety"),
                "{proto:?} × {patient:?}: {ev:?}"
            );
            assert_actuators_within_hardware(&s);
            assert_eq!(manifest(&s)["outcome"]["code"], "completed");
        }
    }
    // Two knee protocols with two knee profiles each, and one protocol with
    // two profiles for each of the other kinds.
    assert_eq!(fitting, 10, "protocol × fitting patient pairs");
}

#[test]
fn check_accepts_every_shipped_protocol() {
    let mut args = vec!["check".to_string()];
    args.extend(protocols().iter().map(|p| p.display().to_string()));
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = run(&a);
    let (so, se) = out_str(&o);
    assert_eq!(o.status.code(), Some(0), "{so}{se}");
    assert_eq!(so.matches(": ok (").count(), protocols().len(), "{so}");
}

#[test]
fn two_dry_runs_give_byte_identical_recordings() {
    let args = |seed: &'static str| {
        [
            "protocols/knee_flexion_assist.rhai",
            "--patient",
            "protocols/patients/stiff_knee.toml",
            "--seed",
            seed,
            "--set",
            "assist_s=10",
        ]
    };
    let mut dirs = Vec::new();
    for i in 0..2 {
        let (o, out) = dry_run(&format!("det{i}"), &args("7"));
        assert_eq!(o.status.code(), Some(0));
        dirs.push(only_session(&out));
    }
    for f in ["events.jsonl", "telemetry.csv"] {
        let a = std::fs::read(dirs[0].join(f)).unwrap();
        let b = std::fs::read(dirs[1].join(f)).unwrap();
        assert!(a.len() > 1000, "{f} has content");
        assert!(a == b, "{f} differs between two identical dry-runs");
    }
    let strip = |mut m: serde_json::Value| {
        for k in ["started_utc", "finished_utc", "host"] {
            m.as_object_mut().unwrap().remove(k);
        }
        m
    };
    assert_eq!(strip(manifest(&dirs[0])), strip(manifest(&dirs[1])));
    // A different seed gives a different (noisy) recording.
    let (_, out) = dry_run("det-seed", &args("8"));
    let c = std::fs::read(only_session(&out).join("telemetry.csv")).unwrap();
    assert!(c != std::fs::read(dirs[0].join("telemetry.csv")).unwrap());
}

/// Each fixture states what it expects in `// expect-…:` header lines.
#[test]
fn bad_scripts_fail_with_their_expected_errors_and_no_motion_beyond_the_envelope() {
    let fixtures = list(&root().join("tests/fixtures/bad"), "rhai");
    assert!(fixtures.len() >= 13);
    for f in fixtures {
        let text = std::fs::read_to_string(&f).unwrap();
        let header = |key: &str| -> Vec<String> {
            text.lines()
                .filter_map(|l| l.strip_prefix(&format!("// {key}: ")))
                .map(str::to_string)
                .collect()
        };
        let exit: i32 = header("expect-exit")[0].parse().unwrap();
        let rel = f.strip_prefix(root()).unwrap().display().to_string();
        let mut args = vec![rel.clone()];
        for a in header("expect-args") {
            args.extend(a.split_whitespace().map(str::to_string));
        }
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let (o, out) = dry_run("bad", &a);
        let (so, se) = out_str(&o);
        assert_eq!(
            o.status.code(),
            Some(exit),
            "{rel}\nstdout:\n{so}\nstderr:\n{se}"
        );
        assert!(!se.contains("panicked"), "{rel}: {se}");
        for want in header("expect-stderr") {
            assert!(se.contains(&want), "{rel}: stderr lacks {want:?}\n{se}");
        }
        for want in header("expect-stdout") {
            assert!(so.contains(&want), "{rel}: stdout lacks {want:?}\n{so}");
        }
        let sessions: Vec<_> = std::fs::read_dir(&out).unwrap().collect();
        if exit == 2 {
            assert!(
                sessions.is_empty(),
                "{rel}: rejected before any motion, nothing recorded"
            );
            continue;
        }
        // It ran: the recording ends in a protective stop, within the envelope.
        let s = only_session(&out);
        let ev = events(&s);
        assert!(ev.iter().any(|e| e["type"] == "stop_reached"), "{rel}");
        assert_eq!(ev.last().unwrap()["type"], "session_end");
        assert_actuators_within_hardware(&s);
        let (header, _) = telemetry(&s);
        if header.iter().any(|h| h == "knee.angle[deg]") {
            let (lo, hi) = range(&s, "knee.angle[deg]");
            assert!(lo >= -5.0 && hi <= 120.0, "{rel}: {lo} .. {hi}");
        }
    }
}

#[test]
fn a_target_past_the_protocols_own_limit_is_clamped_and_recorded() {
    let (o, out) = dry_run("own-limit", &["tests/fixtures/good/past_own_limit.rhai"]);
    assert_eq!(o.status.code(), Some(0), "{:?}", out_str(&o));
    let s = only_session(&out);
    let ev = events(&s);
    let clamp = ev
        .iter()
        .find(|e| e["type"] == "clamped")
        .expect("a clamped event");
    assert!(
        clamp["what"]
            .as_str()
            .unwrap()
            .contains("clamped to 39.00 deg"),
        "{clamp}"
    );
    let (_, hi) = range(&s, "knee.angle[deg]");
    assert!(hi <= 40.0, "angle stayed inside the protocol's limit: {hi}");
}

#[test]
fn a_target_past_the_patients_rom_is_clamped_and_recorded() {
    let (o, out) = dry_run(
        "rom",
        &[
            "tests/fixtures/good/past_patient_rom.rhai",
            "--patient",
            "protocols/patients/stiff_knee.toml",
        ],
    );
    let s = only_session(&out);
    let ev = events(&s);
    assert!(
        ev.iter().any(|e| e["type"] == "clamped"
            && e["what"]
                .as_str()
                .unwrap()
                .contains("angle envelope -3 .. 80 deg")),
        "{ev:?}"
    );
    // Clamped, or stopped by the supervisor: either way never past the ROM, and said so.
    let (_, hi) = range(&s, "knee.angle[deg]");
    assert!(hi <= 80.0, "{hi}");
    assert!(matches!(o.status.code(), Some(0) | Some(3)));
}

#[test]
fn a_breach_stops_the_session_and_the_recording_says_why() {
    let (o, out) = dry_run("drop", &["tests/fixtures/good/leg_drop.rhai"]);
    let (so, _) = out_str(&o);
    assert_eq!(o.status.code(), Some(3), "{so}");
    assert!(so.contains("outcome    safety_stop"), "{so}");
    let s = only_session(&out);
    let ev = events(&s);
    let safety = ev
        .iter()
        .find(|e| e["type"] == "safety")
        .expect("safety event");
    assert_eq!(safety["fault"], "speed_breach");
    let stop = ev.iter().find(|e| e["type"] == "stop_begin").unwrap();
    assert_eq!(stop["cause"], "safety");
    let reached = ev.iter().find(|e| e["type"] == "stop_reached").unwrap();
    assert!(reached["after_s"].as_f64().unwrap() <= reached["bound_s"].as_f64().unwrap() + 1e-9);
    assert_eq!(manifest(&s)["outcome"]["code"], "safety_stop");
}

/// Start `thera run --headless` on the one-minute hold and return once its
/// real-time session is recording.
// The child is returned to the caller, which waits on it (or kills it on timeout here).
#[allow(clippy::zombie_processes)]
fn start_realtime_session(out: &Path) -> std::process::Child {
    let mut child = thera()
        .args([
            "run",
            "--headless",
            "--no-rt",
            "tests/fixtures/good/long_hold.rhai",
            "--out",
        ])
        .arg(out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        let running = std::fs::read_dir(out)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .any(|e| e.path().join("telemetry.csv").exists())
            })
            .unwrap_or(false);
        if running {
            return child;
        }
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("session never started");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn interrupt(signal: i32) {
    let out = scratch(&format!("sig{signal}"));
    let child = start_realtime_session(&out);
    std::thread::sleep(Duration::from_millis(1500));
    #[allow(unsafe_code)]
    // SAFETY: kill(2) on our own child's pid with a standard signal.
    unsafe {
        libc::kill(child.id() as i32, signal);
    }
    let o = child.wait_with_output().unwrap();
    let (so, se) = out_str(&o);
    assert_eq!(o.status.code(), Some(6), "{so}\n{se}");
    let s = only_session(&out);
    // A real-time report does not call its duration simulated.
    assert!(so.contains(" s in real time"), "{so}");
    assert!(!so.contains("simulated in"), "{so}");
    let ev = events(&s);
    let stop = ev
        .iter()
        .find(|e| e["type"] == "stop_begin")
        .expect("stop recorded");
    assert_eq!(stop["cause"], "signal");
    let reached = ev
        .iter()
        .find(|e| e["type"] == "stop_reached")
        .expect("safe state");
    assert!(reached["after_s"].as_f64().unwrap() <= reached["bound_s"].as_f64().unwrap() + 1e-9);
    let last = ev.last().unwrap();
    assert_eq!(last["type"], "session_end");
    assert_eq!(last["outcome"], "signal_stop");
    let t_stop = stop["t"].as_f64().unwrap();
    assert!(
        t_stop > 1.0 && t_stop < 30.0,
        "stopped mid-session at {t_stop}"
    );
    let m = manifest(&s);
    assert_eq!(m["outcome"]["code"], "signal_stop");
    assert_eq!(m["outcome"]["exit_code"], 6);
    // One answer (as tests/tests/verdicts.rs checks for the dry-run's
    // outcomes): the stop was measured safe in time, so the verdict is
    // about the limits alone; the outcome line, the report and the page's
    // badge say signal_stop.
    assert!(so.starts_with("verdict    WITHIN LIMITS"), "{so}");
    assert!(so.contains("outcome    signal_stop — "), "{so}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["outcome"]["code"], "signal_stop");
    let o = run(&["report", &s.display().to_string()]);
    assert!(o.status.success(), "{:?}", out_str(&o));
    let page = std::fs::read_to_string(s.join("report.html")).unwrap();
    assert!(page.contains(r#"<span class="outcome bad">signal_stop</span>"#));
    // Every wake-up of the control loop is in its lateness histogram (one
    // fewer than its ticks: it does not wait after the last), which the
    // report sums up in a line.
    let st = &m["stats"];
    let late = &st["wakeup_lateness"];
    let wakeups = late["wakeups"].as_u64().unwrap();
    assert_eq!(wakeups + 1, st["ticks"].as_u64().unwrap(), "{st}");
    assert_eq!(bucket_counts(late), wakeups, "{late}");
    assert_eq!(late["overruns"], st["deadline_overruns"], "{st}");
    let q = |k: &str| late[k].as_f64().unwrap();
    assert!(
        q("p50_us") <= q("p99_us") && q("p99_us") <= q("p99_9_us") && q("p99_9_us") <= q("max_us"),
        "{late}"
    );
    assert!(
        (q("max_us") * 1e-6 - st["worst_lateness_s"].as_f64().unwrap()).abs() < 1e-9,
        "{st}"
    );
    assert!(so.contains("timing     wake-up lateness p50 "), "{so}");
    // The host's checks, as `thera doctor` makes them (without its probe).
    let d = thera()
        .args(["doctor", "--probe-s", "0", "--json"])
        .output()
        .unwrap();
    let d: serde_json::Value = serde_json::from_slice(&d.stdout).unwrap();
    let checks = |v: &serde_json::Value| -> Vec<(String, String)> {
        v["findings"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| (f["check"].to_string(), f["level"].to_string()))
            .collect()
    };
    assert_eq!(checks(&m["doctor"]), checks(&d), "{}", m["doctor"]);
    assert_eq!(m["doctor"]["verdict"], d["verdict"]);
    // The pre-flight that let the session start is in its manifest.
    assert_eq!(m["preflight"]["skipped"], false, "{m}");
    assert_eq!(m["preflight"]["outcome"]["code"], "completed", "{m}");
    assert!(m["preflight"]["duration_s"].as_f64().unwrap() > 50.0, "{m}");
    let name = match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGHUP => "SIGHUP",
        _ => "SIGQUIT",
    };
    let detail = m["outcome"]["detail"].as_str().unwrap();
    assert!(detail.contains(name), "{detail}");
}

#[test]
fn run_stops_safely_on_sigint() {
    interrupt(libc::SIGINT);
}

#[test]
fn run_stops_safely_on_sigterm() {
    interrupt(libc::SIGTERM);
}

/// A closed terminal (SIGHUP) is a protective stop like Ctrl-C.
#[test]
fn run_stops_safely_on_sighup() {
    interrupt(libc::SIGHUP);
}

#[test]
fn run_stops_safely_on_sigquit() {
    interrupt(libc::SIGQUIT);
}

/// Whether `pid` has a handler installed for `signal` (its `SigCgt` mask
/// in /proc), so that a test signals it only once it listens.
fn catches(pid: u32, signal: i32) -> bool {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("SigCgt:"))
        .and_then(|m| u64::from_str_radix(m.trim(), 16).ok())
        .is_some_and(|m| m & (1 << (signal - 1)) != 0)
}

/// SIGTERM while `run` is still in its pre-flight dry-run stops it like a
/// signal during the session (exit 6, said why), and the session never
/// starts: nothing moved, nothing recorded under `--out`.
#[test]
fn sigterm_during_the_preflight_stops_it_and_the_session_never_starts() {
    let out = scratch("preflight-sigterm");
    // A pre-flight of hours of virtual time: far longer than the test.
    let protocol = out.join("long.rhai");
    std::fs::write(
        &protocol,
        "let knee = device(\"knee\");\nknee.mode = \"position\";\nwait(36000.0);\n",
    )
    .unwrap();
    let sessions = out.join("sessions");
    let mut child = thera()
        .args(["run", "--headless", "--no-rt", "--max-duration", "40000"])
        .arg(&protocol)
        .arg("--out")
        .arg(&sessions)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !catches(child.id(), libc::SIGTERM) {
        if t0.elapsed() > Duration::from_secs(60) || child.try_wait().unwrap().is_some() {
            let _ = child.kill();
            panic!("thera never installed its SIGTERM handler");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    #[allow(unsafe_code)]
    // SAFETY: kill(2) on our own child's pid with a standard signal.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let o = child.wait_with_output().unwrap();
    let (so, se) = out_str(&o);
    assert_eq!(o.status.code(), Some(6), "{so}\n{se}");
    assert!(
        se.contains("pre-flight dry-run stopped by SIGTERM: the session did not start"),
        "{se}"
    );
    let recorded = std::fs::read_dir(&sessions).map_or(0, |d| d.count());
    assert_eq!(recorded, 0, "no session may be recorded: {se}");
}

/// The headless status line goes to stderr; a reader that goes away must
/// not end the session with a panic: it goes on, and stops on SIGTERM as
/// any session does, recorded.
#[test]
fn a_closed_stderr_never_kills_a_session() {
    let out = scratch("closed-stderr");
    let mut child = start_realtime_session(&out);
    // Close our end of the status line's pipe.
    drop(child.stderr.take());
    std::thread::sleep(Duration::from_millis(1500));
    assert!(child.try_wait().unwrap().is_none(), "still running");
    #[allow(unsafe_code)]
    // SAFETY: kill(2) on our own child's pid with a standard signal.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(6), "not a panic (101)");
    let ev = events(&only_session(&out));
    assert!(ev
        .iter()
        .any(|e| e["type"] == "stop_begin" && e["cause"] == "signal"));
}

/// `thera dry-run … | head -1`: the report's reader goes away after one
/// line; the dry-run still ends with its own outcome, not a panic.
#[test]
fn a_closed_stdout_never_turns_a_report_into_a_panic() {
    let out = scratch("closed-stdout");
    let mut child = thera()
        .args(["dry-run", "tests/fixtures/good/leg_drop.rhai", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let (_, se) = out_str(&o);
    assert_eq!(
        o.status.code(),
        Some(3),
        "the session's own exit code: {se}"
    );
    assert!(!se.contains("panicked"), "{se}");
}

/// A profile that cannot be read says why once.
#[test]
fn an_unreadable_profile_gives_its_os_error_once() {
    let o = run(&[
        "dry-run",
        "protocols/knee_progressive_stretch.rhai",
        "--patient",
        "no-such-profile.toml",
    ]);
    let (_, se) = out_str(&o);
    assert_eq!(o.status.code(), Some(1), "{se}");
    assert!(
        se.contains("cannot read patient profile no-such-profile.toml"),
        "{se}"
    );
    assert_eq!(se.matches("os error 2").count(), 1, "{se}");
}

#[test]
fn a_killed_process_leaves_a_recording_that_parses_and_says_unfinished() {
    let out = scratch("kill");
    let mut child = start_realtime_session(&out);
    std::thread::sleep(Duration::from_millis(2500));
    child.kill().unwrap();
    child.wait().unwrap();
    let s = only_session(&out);
    // Not a signal stop: no protective stop was recorded.
    assert_eq!(manifest(&s)["outcome"]["code"], "unfinished");
    // Everything flushed parses; at most a torn last line is lost.
    let text = std::fs::read_to_string(s.join("events.jsonl")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    for l in &lines[..lines.len().saturating_sub(1)] {
        serde_json::from_str::<serde_json::Value>(l).unwrap();
    }
    let tel = std::fs::read_to_string(s.join("telemetry.csv")).unwrap();
    let rows: Vec<&str> = tel.lines().collect();
    assert!(rows[0].starts_with("t[s],knee.angle[deg]"));
    assert!(
        rows.len() > 50,
        "at least the flushed second of telemetry: {}",
        rows.len()
    );
}

#[test]
fn devices_and_api_describe_the_knee() {
    let o = run(&["devices"]);
    let (so, _) = out_str(&o);
    assert!(so.contains("knee") && so.contains("stiffness") && so.contains("Nm/deg"));
    assert!(
        so.contains("protective stop: the hold mode: the velocity loop brakes the knee to rest")
    );
    assert!(so.contains(
        "safe state reached when measured: |velocity| <= 8 deg/s, |motor_torque| <= 15 Nm, held 0.2 s, within 0.3 s of the stop"
    ));
    let o = run(&["devices", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v[0]["kind"], "knee");
    let o = run(&["api"]);
    let (so, _) = out_str(&o);
    assert!(so.contains("wait_until") && so.contains("knee.move_to(target_deg, duration_s)"));
}

/// Seed 003: the unsteady walker loses balance on the beam, gets uprighting
/// interventions, and most of them succeed; the steady walker needs few.
#[test]
fn beam_walking_uprights_the_unsteady_walker() {
    let mut counts = Vec::new();
    for patient in ["steady_walker", "unsteady_walker"] {
        let (o, out) = dry_run(
            &format!("beam-{patient}"),
            &[
                "protocols/balance_beam_walking.rhai",
                "--patient",
                &format!("protocols/patients/{patient}.toml"),
            ],
        );
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let (header, rows) = telemetry(&only_session(&out));
        let last = rows.last().expect("rows");
        let get = |c: &str| last[column(&header, &format!("balance.{c}[1]"))];
        counts.push((
            get("interventions"),
            get("success"),
            get("too_weak"),
            get("too_strong"),
        ));
    }
    let (steady, unsteady) = (counts[0], counts[1]);
    assert!(unsteady.0 >= 20.0, "unsteady walker: {unsteady:?}");
    assert!(unsteady.0 > 3.0 * steady.0, "{steady:?} vs {unsteady:?}");
    let judged = unsteady.1 + unsteady.2 + unsteady.3;
    assert!(unsteady.1 / judged > 0.8, "most succeed: {unsteady:?}");
}

/// Every actuator of the session stayed within its hardware limit.
fn assert_actuators_within_hardware(s: &Path) {
    let (header, _) = telemetry(s);
    for (col, max) in [
        ("knee.motor_torque[Nm]", 40.0),
        ("balance.lateral_force[N]", 250.0),
        ("moonwalker.beam_force[N]", 400.0),
        ("ankle.leg1_cmd[m]", 0.42),
        ("ankle.leg2_cmd[m]", 0.42),
        ("ankle.leg3_cmd[m]", 0.42),
    ] {
        if header.iter().any(|h| h == col) {
            assert!(peak(s, col) <= max, "{col} in {}", s.display());
        }
    }
}

/// Seed 004: a move_to past the patient's inversion range is clamped inside
/// it, and the recording says so; the foot never goes past the limit.
#[test]
fn ankle_target_past_the_patients_rom_is_clamped_and_recorded() {
    let (o, out) = dry_run(
        "ankle-rom",
        &[
            "tests/fixtures/good/ankle_past_rom.rhai",
            "--patient",
            "protocols/patients/sprained_ankle.toml",
        ],
    );
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let s = only_session(&out);
    let ev = events(&s);
    assert!(
        ev.iter().any(
            |e| e["type"] == "clamped" && e["what"].as_str().unwrap_or("").contains("eversion")
        ),
        "{ev:?}"
    );
    let (lo, _) = range(&s, "ankle.eversion[deg]");
    assert!(
        lo >= -12.0,
        "inversion stayed inside the profile's -12 deg: {lo}"
    );
}

/// Issue: a motion that cannot reach its target says so. `move_to` returns
/// its tracking error, the recording has it, and the report names the miss.
#[test]
fn a_motion_that_cannot_reach_its_target_says_so() {
    let (o, out) = dry_run("tracking", &["tests/fixtures/good/tracking_error.rhai"]);
    let (so, _) = out_str(&o);
    assert_eq!(o.status.code(), Some(0), "{so}");
    let s = only_session(&out);
    let ev = events(&s);
    let end = ev
        .iter()
        .find(|e| e["type"] == "motion_end")
        .expect("motion_end recorded");
    let err = end["tracking_error"].as_f64().unwrap();
    assert!(err > 2.0 && end["on_target"] == false, "{end}");
    // What the script was given is what was recorded.
    let logged = ev
        .iter()
        .find(|e| e["type"] == "log")
        .and_then(|e| e["message"].as_str())
        .unwrap()
        .to_string();
    assert!(
        logged.starts_with(&format!("off {err:.3} deg")),
        "{logged} vs {err}"
    );
    assert!(
        so.contains("1 of 1 motions ended off their reference")
            && so.contains("from its reference, beyond its tolerance of 2 deg"),
        "{so}"
    );
}

/// Patient profiles are strict: each fixture in `fixtures/bad_profiles/`
/// is refused before anything moves, with the error its header expects.
#[test]
fn bad_patient_profiles_are_refused_with_what_was_wrong() {
    let fixtures = list(&root().join("tests/fixtures/bad_profiles"), "toml");
    assert!(fixtures.len() >= 9, "{fixtures:?}");
    for f in fixtures {
        let text = std::fs::read_to_string(&f).unwrap();
        let want = text
            .lines()
            .find_map(|l| l.strip_prefix("# expect-stderr: "))
            .unwrap_or_else(|| panic!("{f:?} has no expect-stderr header"));
        let (o, out) = dry_run(
            "badprofile",
            &[
                "protocols/knee_progressive_stretch.rhai",
                "--patient",
                f.to_str().unwrap(),
            ],
        );
        let (_, se) = out_str(&o);
        assert_eq!(o.status.code(), Some(1), "{f:?}: {se}");
        assert!(se.contains(want), "{f:?}: stderr lacks {want:?}:\n{se}");
        let nothing = std::fs::read_dir(&out).map_or(true, |mut d| d.next().is_none());
        assert!(nothing, "{f:?}: no session was recorded");
    }
}

/// A protocol is a regular text file of bounded size: a FIFO (which would
/// block), a device (read until memory runs out) and an oversized file are
/// refused at once, saying why.
#[test]
fn only_regular_protocol_files_of_bounded_size_are_read() {
    let dir = scratch("protocol-files");
    let fifo = dir.join("fifo.rhai");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    let big = dir.join("big.rhai");
    std::fs::write(&big, " ".repeat(300 * 1024)).unwrap();
    for (path, want) in [
        (fifo.to_str().unwrap(), "is not a regular file"),
        ("/dev/zero", "is not a regular file"),
        (big.to_str().unwrap(), "is larger than 256 KiB"),
    ] {
        let o = run(&["dry-run", path, "--out", dir.join("out").to_str().unwrap()]);
        let (_, se) = out_str(&o);
        assert_eq!(o.status.code(), Some(1), "{path}: {se}");
        assert!(se.contains(want), "{path}: {se}");
    }
}

/// Script text never reaches the terminal raw: control characters from
/// `log` and `mark` are escaped in the report; the recording keeps them.
#[test]
fn script_text_reaches_the_terminal_escaped_and_the_recording_exact() {
    let (o, out) = dry_run("ctl", &["tests/fixtures/good/control_characters.rhai"]);
    assert_eq!(o.status.code(), Some(0));
    let raw = &o.stdout;
    for bad in [0x1bu8, 0x07, b'\r'] {
        assert!(!raw.contains(&bad), "byte {bad:#x} reached the terminal");
    }
    let (so, _) = out_str(&o);
    // The report's own blank lines between sections stay blank lines.
    assert!(
        so.contains("\n\noutcome    ") && !so.contains("\\x0a"),
        "{so}"
    );
    assert!(so.contains("\\x1b]0;pwned\\x07"), "{so}");
    assert!(so.contains("mark: line one\\x0dOVERWRITTEN"), "{so}");
    let ev = events(&only_session(&out));
    assert!(
        ev.iter().any(|e| e["message"] == "\u{1b}]0;pwned\u{7}"),
        "{ev:?}"
    );
    assert!(
        ev.iter().any(|e| e["label"] == "line one\rOVERWRITTEN"),
        "{ev:?}"
    );
}

/// A motion inside a `wait_until` condition is refused before it starts:
/// no motion primitive reaches the device.
#[test]
fn a_motion_inside_a_condition_never_starts() {
    let (o, out) = dry_run(
        "cond-motion",
        &["tests/fixtures/bad/motion_in_condition.rhai"],
    );
    assert_eq!(o.status.code(), Some(5));
    let ev = events(&only_session(&out));
    assert!(!ev.iter().any(|e| e["type"] == "primitive"), "{ev:?}");
}

/// Every row of the exit-code table in `thera --help` is the code the
/// command really exits with. Rows 6 (a signal stop) and 8 (a lost session
/// thread) need a live session or a panicking thread: they are tested by
/// `run_stops_safely_on_sig*` here and by
/// `a_panic_on_the_dry_run_script_thread_ends_in_a_recorded_stop` in the
/// engine's safety tests; this test checks that the table lists them.
#[test]
fn every_row_of_the_exit_code_table_is_the_code_exited_with() {
    let help = out_str(&run(&["--help"])).0;
    let rows: Vec<i32> = help
        .lines()
        .skip_while(|l| !l.starts_with("Exit codes:"))
        .skip(1)
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect();
    assert_eq!(rows, (0..=9).collect::<Vec<_>>(), "{help}");
    let stretch = "protocols/knee_progressive_stretch.rhai";
    let cases: &[(i32, &[&str], &str)] = &[
        (
            0,
            &["dry-run", "tests/fixtures/good/past_own_limit.rhai"],
            "completed",
        ),
        // Bad usage: 1, whatever part of the command line is wrong.
        (1, &["dry-runn", stretch], "unrecognized subcommand"),
        (
            1,
            &["dry-run", stretch, "--seed", "-1"],
            "expected a whole number",
        ),
        (
            1,
            &["dry-run", stretch, "--seed", "1.5"],
            "expected a whole number",
        ),
        (
            1,
            &["dry-run", stretch, "--max-duration", "abc"],
            "expected a positive number of seconds",
        ),
        (
            1,
            &["dry-run", stretch, "--max-duration", "-1"],
            "expected a positive number of seconds",
        ),
        (
            1,
            &["dry-run", stretch, "--max-duration", "inf"],
            "expected a positive number of seconds",
        ),
        (
            1,
            &["dry-run", "no-such-protocol.rhai"],
            "no-such-protocol.rhai",
        ),
        (
            1,
            &["dry-run", stretch, "--no-such-option"],
            "unexpected argument",
        ),
        (1, &[], "Usage"),
        (
            1,
            &[
                "drive-sim",
                "--rig",
                "rigs/sim-canopen.toml",
                "--device",
                "ankle",
                "--rate",
                "0",
            ],
            "a rate of 10 to 10000 Hz is accepted",
        ),
        (
            1,
            &["check", "no-such-protocol.rhai"],
            "no-such-protocol.rhai",
        ),
        // A protocol or --set refused before any motion: 2.
        (
            2,
            &["dry-run", stretch, "--set", "hold_s=abc"],
            "is not a number",
        ),
        (
            2,
            &["dry-run", stretch, "--set", "hold_s"],
            "expected NAME=VALUE",
        ),
        (2, &["dry-run", stretch, "--set", "hold_s=1"], "hold_s"),
        (
            2,
            &["check", stretch, "--set", "no_such_parameter=1"],
            "declares a parameter `no_such_parameter`",
        ),
        (2, &["check", stretch, "--set", "hold_s=1"], "out of range"),
        (
            2,
            &["dry-run", "tests/fixtures/bad/syntax_error.rhai"],
            "syntax_error.rhai:",
        ),
        (
            3,
            &["dry-run", "tests/fixtures/good/leg_drop.rhai"],
            "safety_stop",
        ),
        (
            4,
            &["dry-run", "tests/fixtures/bad/abort_in_try.rhai"],
            "aborted",
        ),
        (
            5,
            &["dry-run", "tests/fixtures/bad/wrong_type.rhai"],
            "script_error",
        ),
        (
            7,
            &[
                "dry-run",
                "tests/fixtures/bad/endless_wait.rhai",
                "--max-duration",
                "30",
            ],
            "session_time_limit",
        ),
        (
            9,
            &[
                "dry-run",
                "tests/fixtures/good/beam_end_mid_walk.rhai",
                "--patient",
                "protocols/patients/unsteady_walker.toml",
            ],
            "stop_not_safe",
        ),
    ];
    let out = scratch("exit-table");
    let out_s = out.display().to_string();
    for (code, args, says) in cases {
        let mut a = args.to_vec();
        if a.first() == Some(&"dry-run") {
            a.extend(["--out", out_s.as_str()]);
        }
        let o = run(&a);
        let (so, se) = out_str(&o);
        assert_eq!(o.status.code(), Some(*code), "{a:?}\n{so}\n{se}");
        assert!(
            so.contains(says) || se.contains(says),
            "{a:?}: neither stdout nor stderr says {says:?}\n{so}\n{se}"
        );
        assert!(!se.contains("panicked"), "{a:?}: {se}");
    }
    assert_eq!(out_str(&run(&["--help"])).1, "", "help is not an error");
    assert_eq!(run(&["--help"]).status.code(), Some(0));
    assert_eq!(run(&["--version"]).status.code(), Some(0));
}

/// The disk fills up during `run` (a file size limit, `ulimit -f`, makes the
/// recorder's write fail as ENOSPC would): the session stops at once with a
/// protective stop, instead of moving on unrecorded; the cause is printed
/// and written where it still can be (the manifest), and the exit code is
/// the lost thread's, not "nothing ran".
#[test]
fn a_full_disk_during_run_stops_the_session_at_once_and_says_why() {
    use std::os::unix::process::CommandExt;
    let out = scratch("disk-full");
    let mut cmd = thera();
    cmd.args([
        "run",
        "--headless",
        "--no-rt",
        "--full-rate",
        // The pre-flight's own scratch recording would meet the limit first
        // (and refuse the session, exit 2): the session itself is tested.
        "--skip-preflight",
        "tests/fixtures/good/long_hold.rhai",
        "--out",
    ])
    .arg(&out)
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::piped());
    #[allow(unsafe_code)]
    // SAFETY: setrlimit(2) only, between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            // 48 KiB per file: the manifest fits, the 1 kHz telemetry not for
            // a second.
            let lim = libc::rlimit {
                rlim_cur: 48 * 1024,
                rlim_max: 48 * 1024,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("the session went on after its recording failed");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = child.wait_with_output().unwrap();
    let (so, se) = out_str(&o);
    assert_eq!(o.status.code(), Some(8), "{so}\n{se}");
    assert!(se.contains("the recording could not be written"), "{se}");
    assert!(se.contains("File too large"), "the OS error: {se}");
    assert!(so.contains("outcome    recording_failed"), "{so}");
    let s = only_session(&out);
    let m = manifest(&s);
    assert_eq!(m["outcome"]["code"], "recording_failed", "{m}");
    assert_eq!(
        m["preflight"],
        serde_json::json!({"skipped": true, "by": "--skip-preflight"}),
        "a skipped pre-flight is recorded as such"
    );
    // Stopped within moments of the failure: the recording holds about a
    // second of 1 kHz rows, the session (60 s of holding) ended soon after.
    let session_s = m["stats"]["session_s"].as_f64().unwrap();
    assert!(session_s < 10.0, "the session ran on to {session_s} s");
    // The stop was a real one, decided from the measured state.
    assert!(so.contains("safe state measured"), "{so}");
}

/// The wake-ups a lateness summary's buckets hold.
fn bucket_counts(late: &serde_json::Value) -> u64 {
    late["buckets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["count"].as_u64().unwrap())
        .sum()
}

/// `thera doctor`: every check with its level, the probe's histogram of
/// exactly the wake-ups asked for, and a verdict; as JSON and as text.
#[test]
fn doctor_checks_the_host_and_probes_its_wake_ups() {
    let o = thera()
        .args(["doctor", "--probe-s", "0.5", "--json"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let findings = v["findings"].as_array().unwrap();
    let names: Vec<&str> = findings
        .iter()
        .map(|f| f["check"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "kernel preemption",
            "SCHED_FIFO",
            "locked memory",
            "CPU frequency governor",
            "isolated CPUs",
            "SMT",
            "virtual machine",
            "wake-up probe"
        ]
    );
    for f in findings {
        let level = f["level"].as_str().unwrap();
        assert!(["ok", "info", "warn", "bad"].contains(&level), "{f}");
        // Whatever falls short says how to mend it.
        if level == "warn" || level == "bad" {
            assert!(f["fix"].as_str().is_some_and(|x| !x.is_empty()), "{f}");
        }
    }
    let late = &v["probe"]["lateness"];
    assert_eq!(late["wakeups"], 500, "{late}");
    assert_eq!(bucket_counts(late), 500);
    let worst = findings
        .iter()
        .map(|f| match f["level"].as_str().unwrap() {
            "ok" => 0,
            "info" => 1,
            "warn" => 2,
            _ => 3,
        })
        .max()
        .unwrap();
    let level = ["ok", "info", "warn", "bad"][worst];
    assert_eq!(v["verdict"]["level"], level, "{}", v["verdict"]);
    let o = thera()
        .args(["doctor", "--probe-s", "0.2"])
        .output()
        .unwrap();
    let (so, _) = out_str(&o);
    assert!(so.contains("wake-up probe: 0.2 s at 1000 Hz"), "{so}");
    assert!(so.contains("\nverdict "), "{so}");
    let o = thera()
        .args(["doctor", "--probe-s", "-1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(out_str(&o).1.contains("a probe of 0 to 600 s is accepted"));
}
