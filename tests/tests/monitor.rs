//! The live monitor end to end, inside tmux (`.ci/run` installs it): start
//! `thera run` on the simulated knee, wait for the monitor, press Space, and
//! check that the recording ends in a protective stop reached within the
//! device's bound, that `q` leaves, and that the terminal was restored;
//! and `thera replay`, which plays a recording in the same views.

// Waiting on a real process needs the wall clock; unwrap is fine in a test.
#![allow(clippy::unwrap_used, clippy::disallowed_methods)]

use std::process::Command;
use std::time::{Duration, Instant};

use thera_tests::tmux::Tmux;
use thera_tests::{events, manifest, only_session, root, scratch};

thera_tests::binary_helpers!();

/// A detached 100×32 tmux session `name` running `thera run ARGS --no-rt
/// --out OUT` from the workspace root; after thera exits the pane shows its
/// exit code and whether the tty is back in canonical (cooked) mode.
fn start_monitor(name: &str, args: &str, out: &std::path::Path) -> Tmux {
    let script = format!(
        "cd '{}' && '{}' run {args} --no-rt --out '{}'; \
         echo THERA-EXITED:$?; stty -a | tr ' ;' '\\n\\n' | grep -qx icanon && echo TTY-COOKED; sleep 60",
        root().display(),
        thera_bin().display(),
        out.display()
    );
    Tmux::start(name, 100, 32, &script)
}

#[test]
fn space_in_the_monitor_stops_the_session_safely_and_restores_the_terminal() {
    let out = scratch("monitor");
    let name = format!("thera-e2e-{}", std::process::id());
    let tmux = start_monitor(
        &name,
        "protocols/knee_progressive_stretch.rhai --patient protocols/patients/stiff_knee.toml",
        &out,
    );

    // The pre-flight dry-run first, then the monitor with the knee moving.
    let screen = tmux.wait_for("mode position", 180);
    assert!(screen.contains("SIMULATED"), "{screen}");
    assert!(screen.contains("RUNNING"), "{screen}");
    assert!(screen.contains("approach"), "phase timeline:\n{screen}");
    // The header's second line: the loop's timing, live.
    let first = wakeups(&tmux.wait_for("wake-ups", 10));
    let mut later = first;
    let t0 = Instant::now();
    while later <= first && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(200));
        later = wakeups(&tmux.screen());
    }
    assert!(
        later > first,
        "the timing line counts on: {first} then {later}"
    );
    // q while running does not leave.
    tmux.keys("q");
    tmux.wait_for("stop it first", 10);
    // Pause and resume; a live parameter stepped by the operator.
    tmux.keys("p");
    tmux.wait_for("PAUSED", 10);
    tmux.keys("+");
    tmux.wait_for("Nm/deg (by operator)", 10);
    tmux.keys("p");
    tmux.wait_for("session resumed", 10);
    // One key, no confirmation.
    tmux.keys("Space");
    tmux.wait_for("STOPPED (operator)", 20);
    // The event comes on its own channel, a moment after the state.
    tmux.wait_for("safe state reached", 10);
    tmux.keys("q");
    let screen = tmux.wait_for("THERA-EXITED:", 30);
    assert!(
        screen.contains("THERA-EXITED:6"),
        "exit code 6 (stopped):\n{screen}"
    );
    tmux.wait_for("TTY-COOKED", 10);
    // Off the alternate screen: the report is on the normal screen.
    assert!(screen.contains("outcome    operator_stop"), "{screen}");
    let report = tmux.history();
    assert!(
        report.contains("timing     "),
        "the report's timing line:\n{report}"
    );
    assert_eq!(
        tmux.cmd(&[
            "display-message",
            "-p",
            "-t",
            tmux.name(),
            "#{alternate_on}"
        ])
        .trim(),
        "0"
    );

    // The recording ends in the operator's protective stop, within the bound.
    let s = only_session(&out);
    let ev = events(&s);
    let begin = ev
        .iter()
        .find(|e| e["type"] == "stop_begin")
        .expect("stop_begin");
    assert_eq!(begin["cause"], "operator");
    let reached = ev
        .iter()
        .find(|e| e["type"] == "stop_reached")
        .expect("stop_reached");
    assert!(reached["after_s"].as_f64().unwrap() <= reached["bound_s"].as_f64().unwrap() + 1e-9);
    let last = ev.last().unwrap();
    assert_eq!(last["type"], "session_end");
    assert_eq!(last["outcome"], "operator_stop");
    // The operator's changes are in the recording, with who and when.
    assert!(ev
        .iter()
        .any(|e| e["type"] == "pause" && e["by"] == "operator"));
    assert!(ev.iter().any(|e| e["type"] == "resume"));
    let step = ev
        .iter()
        .find(|e| e["type"] == "param" && e["by"] == "operator")
        .expect("the parameter step");
    assert_eq!(step["param"], "stiffness");
    assert!(step["new"].as_f64().unwrap() > step["old"].as_f64().unwrap());
    assert_eq!(manifest(&s)["outcome"]["code"], "operator_stop");

    // The session page marks the operator's changes where they happened,
    // and lists them with who made them.
    let o = Command::new(thera_bin())
        .args(["report", &s.display().to_string()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let page = std::fs::read_to_string(s.join("report.html")).unwrap();
    let t = step["t"].as_f64().unwrap();
    assert!(
        page.contains(&format!(
            r#"<title>{t:.3} s: knee.stiffness {} → {} Nm/deg (by the operator)</title>"#,
            thera_engine::event::fmt_num(step["old"].as_f64().unwrap()),
            thera_engine::event::fmt_num(step["new"].as_f64().unwrap())
        )),
        "the operator's step on the plots"
    );
    assert!(page.contains(r#"class="m-operator""#));
    assert!(
        page.contains("<td>pause</td><td>operator</td>"),
        "the pause in the changes"
    );
}

/// The wake-ups counted on the monitor's timing line, `control loop  p99.9
/// … overruns N of M wake-ups`, checked for its form on the way.
fn wakeups(screen: &str) -> u64 {
    let line = screen
        .lines()
        .find(|l| l.contains("control loop  p99.9 "))
        .unwrap_or_else(|| panic!("no timing line on the monitor:\n{screen}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    let at = |w: &str| {
        words
            .iter()
            .position(|x| *x == w)
            .unwrap_or_else(|| panic!("`{w}` in `{line}`"))
    };
    assert_eq!(words[at("p99.9") + 3], "max", "{line}");
    let of = at("of");
    assert_eq!(words[of - 2], "overruns", "{line}");
    assert!(words[of - 1].parse::<u64>().is_ok(), "{line}");
    assert_eq!(words[of + 2], "wake-ups", "{line}");
    words[of + 1]
        .parse()
        .unwrap_or_else(|_| panic!("a count in `{line}`"))
}

/// The session `s` ends in a protective stop for a signal: its stop
/// began with that cause, reached the safe state, and the session's end
/// is the last event.
fn assert_signal_stop_recorded(s: &std::path::Path) {
    let ev = events(s);
    let begin = ev.iter().find(|e| e["type"] == "stop_begin").expect("stop");
    assert_eq!(begin["cause"], "signal");
    assert!(ev.iter().any(|e| e["type"] == "stop_reached"));
    assert_eq!(ev.last().unwrap()["type"], "session_end");
}

/// The pid of the `thera` process running with `--out OUT` (this test's own
/// session: its --out directory is unique), if one runs.
fn thera_pid_of(out: &std::path::Path) -> Option<String> {
    let o = Command::new("pgrep")
        .args(["-f", "--", &format!("--out {}", out.display())])
        .output()
        .unwrap();
    let pids = String::from_utf8_lossy(&o.stdout).into_owned();
    pids.lines()
        .map(str::trim)
        .find(|p| {
            std::fs::read_to_string(format!("/proc/{p}/comm")).is_ok_and(|c| c.trim() == "thera")
        })
        .map(str::to_string)
}

/// The same, which must be running.
fn thera_pid(out: &std::path::Path) -> String {
    thera_pid_of(out).expect("a thera process for this test")
}

/// Closing the terminal under the monitor (its tmux session killed: the
/// pty hangs up, SIGHUP): the session stops with that cause, records its
/// protective stop, and the process ends — it does not spin on a terminal
/// that is gone.
#[test]
fn closing_the_terminal_under_the_monitor_stops_the_session_and_ends_the_process() {
    let out = scratch("monitor-hup");
    let name = format!("thera-e2e-hup-{}", std::process::id());
    let tmux = start_monitor(&name, "tests/fixtures/good/long_hold.rhai", &out);
    tmux.wait_for("RUNNING", 180);
    let pid = thera_pid(&out);
    drop(tmux);
    let t0 = Instant::now();
    while thera_pid_of(&out).is_some() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "thera (pid {pid}) still runs a minute after its terminal closed"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let s = only_session(&out);
    assert_eq!(manifest(&s)["outcome"]["code"], "signal_stop");
    assert_signal_stop_recorded(&s);
}

/// SIGTERM while the monitor is up: the session stops, the monitor leaves by
/// itself once it has, and the terminal is restored.
#[test]
fn sigterm_under_the_monitor_stops_the_session_and_restores_the_terminal() {
    let out = scratch("monitor-term");
    let name = format!("thera-e2e-term-{}", std::process::id());
    let tmux = start_monitor(&name, "tests/fixtures/good/long_hold.rhai", &out);
    tmux.wait_for("RUNNING", 180);
    let pid = thera_pid(&out);
    let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(killed.success());
    let screen = tmux.wait_for("THERA-EXITED:", 30);
    assert!(screen.contains("THERA-EXITED:6"), "{screen}");
    tmux.wait_for("TTY-COOKED", 10);
    let s = only_session(&out);
    assert_signal_stop_recorded(&s);
}

/// `thera replay` plays a dry-run's recording in the monitor's views to
/// its end: the place advances, the phases and the event log follow, and
/// the end shows the recorded outcome; q leaves with the terminal restored.
#[test]
fn a_replay_plays_a_recording_to_its_end_in_the_monitor_s_views() {
    let (o, out) = dry_run(
        "replay-e2e",
        &[
            "protocols/ankle_range.rhai",
            "--patient",
            "protocols/patients/healthy_ankle.toml",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = only_session(&out);
    let name = format!("thera-replay-{}", std::process::id());
    let script = format!(
        "cd '{}' && '{}' replay '{}' --speed 32; \
         echo THERA-EXITED:$?; stty -a | tr ' ;' '\\n\\n' | grep -qx icanon && echo TTY-COOKED; sleep 60",
        root().display(),
        thera_bin().display(),
        s.display()
    );
    let tmux = Tmux::start(&name, 100, 32, &script);
    let first = tmux.wait_for("playing x32", 30);
    assert!(first.contains("REPLAY"), "{first}");
    assert!(
        first.contains("ankle_range.rhai | healthy ankle"),
        "{first}"
    );
    assert!(first.contains("dorsi/plantar"), "the phases:\n{first}");
    let place = |screen: &str| -> f64 {
        let line = screen
            .lines()
            .find(|l| l.contains("playing x32"))
            .unwrap_or("");
        line.split_whitespace()
            .nth(2)
            .and_then(|t| t.parse().ok())
            .unwrap_or(-1.0)
    };
    let a = place(&first);
    let screen = tmux.wait_for("end of the recording", 60);
    assert!(
        screen.contains("end of the recording: completed — protocol completed"),
        "{screen}"
    );
    assert!(screen.contains("STOPPED (completed)"), "{screen}");
    assert!(
        screen.contains("session end: completed"),
        "the event log:\n{screen}"
    );
    let end: f64 = manifest(&s)["stats"]["session_s"].as_f64().unwrap();
    assert!(
        screen.contains(&format!("{end:.1} / {end:.1} s")),
        "at the end ({end} s):\n{screen}"
    );
    assert!(a >= 0.0 && a < end, "it started before its end: {a}");
    tmux.keys("q");
    let screen = tmux.wait_for("THERA-EXITED:", 10);
    assert!(screen.contains("THERA-EXITED:0"), "{screen}");
    tmux.wait_for("TTY-COOKED", 10);

    // Not on a terminal: refused, saying what writes the page instead; a
    // directory that holds no recording: refused, saying what one holds.
    let o = run(&["replay", &s.display().to_string()]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("a replay needs a terminal") && err.contains("thera report"),
        "{err}"
    );
    let o = run(&["replay", &out.display().to_string()]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("not a session recording"), "{err}");
    let o = run(&["replay", &s.display().to_string(), "--speed", "3"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("the speeds are 0.5, 1, 2, 4, 8, 16 and 32"),
        "{err}"
    );
}
