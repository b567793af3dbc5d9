//! Two processes over a pseudo-terminal with slcan: `thera drive-sim` plays
//! the USB–CAN adapter with the knee's simulated drive behind it, and
//! `thera run --headless --rig … --bus slcan:PTY` drives it in real time as
//! it would drive hardware. A target of its own, so that no other test
//! shares the two cores with its real-time pair. (Its timeouts read the
//! wall clock: they bound child processes, not the session.)

#![allow(clippy::unwrap_used, clippy::disallowed_methods)]

use thera_tests::*;

thera_tests::binary_helpers!();

const RIG: &str = "rigs/sim-canopen.toml";

/// The tests of this target run one after the other: each is a real-time
/// pair of processes, and two pairs would share the two cores.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Kill a child process when dropped (a test that fails leaves none behind).
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `thera drive-sim` serving the knee of the rig on a pseudo-terminal,
/// with `extra` options: the process and the path of its pty.
fn drive_sim(extra: &[&str]) -> (Reaped, String) {
    drive_sim_of(RIG, extra)
}

/// The same for the knee of the rig file `rig`.
fn drive_sim_of(rig: &str, extra: &[&str]) -> (Reaped, String) {
    use std::io::BufRead;
    use std::process::Stdio;
    let mut sim = Reaped(
        thera()
            .args([
                "drive-sim",
                "--rig",
                rig,
                "--device",
                "knee",
                "--bus",
                "slcan:pty",
            ])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut first = String::new();
    std::io::BufReader::new(sim.0.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let pty = first
        .strip_prefix("slcan ")
        .unwrap_or_else(|| panic!("drive-sim printed {first:?}"))
        .trim()
        .to_string();
    assert!(pty.starts_with("/dev/"), "{pty}");
    (sim, pty)
}

/// `thera run --headless` of the short stretch on the adapter at `pty`,
/// recording into `out`.
fn run_command(pty: &str, out: &std::path::Path) -> std::process::Command {
    run_command_of(RIG, pty, out)
}

/// The same on the rig file `rig`.
fn run_command_of(rig: &str, pty: &str, out: &std::path::Path) -> std::process::Command {
    run_protocol_of(rig, pty, out, &SHORT_STRETCH)
}

/// The same with the protocol (and its options) `protocol`.
fn run_protocol_of(
    rig: &str,
    pty: &str,
    out: &std::path::Path,
    protocol: &[&str],
) -> std::process::Command {
    let bus = format!("slcan:{pty}");
    let mut c = thera();
    c.args(["run", "--headless", "--rig", rig, "--bus", bus.as_str()])
        .args(["--out", out.to_str().unwrap()])
        .args(protocol);
    c
}

/// One attempt: drive-sim and the run; the run's exit code and recording.
fn attempt(k: usize) -> (Option<i32>, std::path::PathBuf, String) {
    use std::process::Stdio;
    use std::time::{Duration, Instant};
    let (mut sim, pty) = drive_sim(&[]);
    let out = scratch(&format!("slcan-run-{k}"));
    let mut run = Reaped(
        run_command(&pty, &out)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let t0 = Instant::now();
    while run.0.try_wait().unwrap().is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(180),
            "the run did not end"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut so = String::new();
    let mut se = String::new();
    std::io::Read::read_to_string(&mut run.0.stdout.take().unwrap(), &mut so).unwrap();
    std::io::Read::read_to_string(&mut run.0.stderr.take().unwrap(), &mut se).unwrap();
    let code = run.0.wait().unwrap().code();
    // The drive simulator saw the host close the channel.
    let t1 = Instant::now();
    while sim.0.try_wait().unwrap().is_none() {
        assert!(t1.elapsed() < Duration::from_secs(10), "drive-sim went on");
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut sim_err = String::new();
    std::io::Read::read_to_string(&mut sim.0.stderr.take().unwrap(), &mut sim_err).unwrap();
    assert!(sim_err.contains("the host closed the channel"), "{sim_err}");
    (code, out, format!("{so}\n{se}"))
}

/// The knee over slcan in another process, through 16 s of a stretch with
/// motion. Its recording is the loopback dry-run's within what real time
/// adds: the
/// script's commands reach the loop a few ticks later than in virtual time
/// (the script thread runs beside the loop), so times are compared after
/// aligning both on the first motion's start; a TPDO the pty brings back
/// after the tick's wait counts for the next tick (a sample one SYNC
/// older). So: the same outcome and the same events in the same order, each
/// within 50 ms once aligned (the stop's end within its bound: it is
/// decided by the measured rest); the angle and its reference within
/// 1.5 deg at 99 % of the aligned rows up to the stop at the end.
#[test]
fn a_knee_run_over_slcan_on_a_pty_in_another_process_matches_the_loopback_run() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // This shared machine's host sometimes leaves a process unscheduled
    // for more than 10 ms (the real-time loop's own worst wake-up here is
    // 8 to 16 ms): the simulated drive then answers no SYNC for ten ticks,
    // and the run must end, as it does, in a stale-sensor protective stop.
    // Such a run is tried again, up to five times; anything else fails at
    // once, and the test passes only on a run that completed.
    let mut out = None;
    for k in 0..5 {
        let (code, dir, text) = attempt(k);
        if code == Some(0) {
            out = Some(dir);
            break;
        }
        let e = events(&only_session(&dir));
        let stale = e
            .iter()
            .any(|x| x["type"] == "safety" && x["fault"] == "stale_sensor");
        assert!(code == Some(3) && stale, "attempt {k}: {code:?}\n{text}");
        eprintln!("attempt {k}: the host left the simulated drive silent for ten ticks: a stale-sensor stop, as it must be; again");
    }
    let out = out.expect("no run completed in five attempts");
    let can = only_session(&out);
    let m = manifest(&can);
    assert_eq!(m["devices"][0]["backend"], "canopen", "{m}");
    // Memory locked as it is touched: the script thread's stack reserve
    // is not made resident.
    assert_eq!(
        m["realtime"]["mlockall"], "locked as touched (MCL_ONFAULT)",
        "{m}"
    );
    assert_eq!(
        m["devices"][0]["simulated"], false,
        "over slcan the master cannot tell the nodes from hardware"
    );
    // Its frame log, beside the telemetry, from the bring-up on.
    let log = std::fs::read_to_string(can.join("knee.candump.log")).unwrap();
    assert!(
        log.starts_with("(0.000000) knee 000#8202"),
        "{}",
        &log[..80.min(log.len())]
    );
    let syncs = log.lines().filter(|l| l.contains(" 080#")).count() as u64;
    // One a tick, the last one, and 0.1 s of them watching the brake hold.
    assert_eq!(syncs, m["stats"]["ticks"].as_u64().unwrap() + 1 + 100);
    // The loopback dry-run of the same protocol.
    let mut dargs = SHORT_STRETCH.to_vec();
    dargs.extend(["--rig", RIG]);
    let (o, dry) = dry_run("slcan-loopback", &dargs);
    assert_eq!(o.status.code(), Some(0));
    let dry = only_session(&dry);
    let ea = events(&dry);
    let eb = events(&can);
    let first_motion = |e: &[serde_json::Value]| {
        e.iter()
            .find(|x| x["type"] == "primitive")
            .map(|x| x["t"].as_f64().unwrap())
            .unwrap()
    };
    let shift = first_motion(&eb) - first_motion(&ea);
    assert!((0.0..0.5).contains(&shift), "the script's lag: {shift} s");
    assert_eq!(ea.len(), eb.len(), "events\n{ea:#?}\n{eb:#?}");
    for (a, b) in ea.iter().zip(&eb) {
        assert_eq!(event_fields(a), event_fields(b), "{a} vs {b}");
        let dt = b["t"].as_f64().unwrap() - shift - a["t"].as_f64().unwrap();
        let bound = if ["stop_reached", "plant_end", "session_end"]
            .contains(&a["type"].as_str().unwrap_or(""))
        {
            0.3
        } else {
            0.050
        };
        // The script's first commands land a tick or more apart.
        let early = a["t"].as_f64().unwrap() <= 0.0;
        assert!(early || dt.abs() <= bound + 1e-9, "{a} vs {b}");
    }
    // Up to the protective stop at the protocol's end: how the stop goes
    // is decided by the measured rest, checked by its events above.
    let stop_at = ea
        .iter()
        .find(|x| x["type"] == "stop_begin")
        .map(|x| x["t"].as_f64().unwrap())
        .unwrap();
    let (ha, ra) = telemetry(&dry);
    let (hb, rb) = telemetry(&can);
    assert_eq!(ha, hb);
    for name in ["knee.angle[deg]", "knee.reference[deg]"] {
        let c = ha.iter().position(|h| h == name).unwrap();
        let mut compared = 0;
        let mut beyond = 0;
        for r in ra.iter().filter(|r| r[0] < stop_at) {
            let t = r[0] + shift;
            if let Some(s) = rb.iter().find(|s| (s[0] - t).abs() < 0.006) {
                compared += 1;
                if (r[c] - s[c]).abs() > 1.5 {
                    beyond += 1;
                }
            }
        }
        let before = ra.iter().filter(|r| r[0] < stop_at).count();
        assert!(
            compared as f64 >= 0.95 * before as f64,
            "{compared} rows aligned"
        );
        assert!(
            beyond as f64 <= 0.01 * compared as f64,
            "{name}: {beyond} of {compared} rows beyond 1.5 deg"
        );
    }
}

/// `thera run` on `pty` (the short stretch): exit code and output.
fn run_on(pty: &str, name: &str) -> (Option<i32>, std::path::PathBuf, String) {
    let out = scratch(name);
    let o = run_command(pty, &out).output().unwrap();
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.code(), out, text)
}

/// A drive fault stops the session; the next session is refused at
/// bring-up with the fault's code, since a session never resets a fault;
/// `thera fault-reset`, the operator's explicit action, resets it and reads
/// the drive back out of Fault; the session after that enables the drive
/// again, the leg where the rig's brake held it, and completes.
#[test]
fn a_drive_fault_is_reset_only_by_the_operator_s_command() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (mut sim, pty) = drive_sim(&["--until-signal", "--fault", "2:fault@0.5:0x4310"]);
    // 1. The fault stops the session, by its code. (On a host that stalls
    //    the simulated drive first, the stop is a stale sensor's, and the
    //    fault, which fires on the drive's own count of SYNCs, comes in the
    //    next try.)
    let mut faulted = false;
    for k in 0..5 {
        let (code, out, text) = run_on(&pty, &format!("fault-1-{k}"));
        assert!(matches!(code, Some(3 | 9)), "{text}");
        let ev = events(&only_session(&out));
        assert!(
            ev.iter().any(|e| e["type"] == "safety"),
            "a safety stop: {text}"
        );
        if text.contains("plant fault 17168: drive over-temperature") {
            // The faulted drive's power stage is off and the rig's brake
            // closed: the end reads the drive in Fault (power stage off, as
            // a release asks) and measures the brake holding. (Whether the
            // rest is measured within the 0.3 s bound depends here on how
            // late the TPDOs come back over the pty — 0.03 s on the
            // loopback bus, up to 0.44 s seen on this shared host — so a
            // late one is accepted as long as the verdict says so.)
            assert!(
                code == Some(3)
                    || (code == Some(9)
                        && text.contains("STOP NOT SAFE IN TIME: knee: safe state measured")),
                "{text}"
            );
            assert!(
                text.contains("LIMIT BREACHED: knee: plant fault 17168"),
                "{text}"
            );
            let end = ev
                .iter()
                .find(|e| e["type"] == "plant_end")
                .unwrap_or_else(|| panic!("a plant end: {text}"));
            let what = end["message"].as_str().unwrap();
            assert!(
                what.starts_with("node 2 in Fault (statusword 0x0208): power stage off, released, motor held by its brake: moved "),
                "{what}"
            );
            faulted = true;
            break;
        }
        assert!(text.contains("no new sensor sample"), "{text}");
    }
    assert!(faulted, "the drive's fault never stopped a session");
    // 2. Refused: the drive is still in Fault.
    let (code, _, text) = run_on(&pty, "fault-2");
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains(
            "the drive is in Fault (error code 0x4310); a fault reset is an operator's action"
        ),
        "{text}"
    );
    // 3. The operator resets it.
    let o = thera()
        .args(["fault-reset", "--rig", RIG, "--device", "knee"])
        .args(["--bus", &format!("slcan:{pty}")])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{said}");
    assert!(
        said.contains(
            "node 2: fault 0x4310 (drive over-temperature) reset; now Switch on disabled"
        ),
        "{said}"
    );
    // 4. The drive enables again, the leg where the brake held it when the
    //    fault switched the power stage off: the session runs and completes.
    let (code, _, text) = run_on(&pty, "fault-3");
    assert!(!text.contains("bring-up refused"), "{text}");
    assert_eq!(code, Some(0), "{text}");
    // drive-sim serves until it is told to stop.
    assert!(
        sim.0.try_wait().unwrap().is_none(),
        "drive-sim went on serving"
    );
    #[allow(unsafe_code)]
    // SAFETY: kill(2) with a child's pid and a signal number.
    unsafe {
        libc::kill(sim.0.id() as i32, libc::SIGTERM);
    }
    let status = sim.0.wait().unwrap();
    assert_eq!(status.code(), Some(0), "drive-sim ended cleanly on SIGTERM");
}

/// Thera killed mid-session (SIGKILL: no orderly end, no last frame): the
/// simulated drive, watching the master's heartbeat as bring-up set it to,
/// notices the silence and takes the knee's safe state on its own — Disable
/// voltage, the power stage off (0x6007 = 2) — and from then on the
/// simulated shank does what the rig's declared hold makes it do, measured
/// by drive-sim: with the shipped rig's brake it moves less than 2 deg;
/// with dynamic braking (kt = 0.06 Nm/A, R = 1.2 ohm) it sinks no faster
/// than 30 deg/s; with none the run is refused before anything moves. With
/// the brake, a new host, opening the port the dead one left open, reads
/// the drive back in Switch on disabled by SDO. (A run the host's stalls
/// ended before the kill, by a stale sensor's protective stop, is tried
/// again.)
#[test]
fn a_killed_session_leaves_the_drive_to_take_its_safe_state_on_its_own() {
    use std::process::Stdio;
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("slcan-holds");
    let shipped = std::fs::read_to_string(root().join(RIG)).unwrap();
    let rig_with = |name: &str, hold: &str| {
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, shipped.replacen("hold = \"brake\"\n", hold, 1)).unwrap();
        path.to_str().unwrap().to_string()
    };
    let (lost, moved) = killed_mid_session(RIG, true, &SHORT_STRETCH);
    assert!(
        lost.contains(
            "node 2: the master's heartbeat (node 127) lost: EMCY 0x8130, abort connection option 2 (Disable voltage); Operation enabled -> Switch on disabled"
        ),
        "{lost}"
    );
    let (deg, _) = motion(&moved);
    eprintln!("brake: {moved}");
    assert!(deg < 2.0, "held by the brake: {moved}");
    let damped = rig_with(
        "dynamic",
        "hold = \"dynamic_braking\"\ntorque_constant_nm_per_a = 0.06\nterminal_resistance_ohm = 1.2\n",
    );
    // The stretch's 0 .. 30 deg window keeps a released shank from where
    // it hangs, so on this rig its pre-flight refuses it (the knee could
    // not be lowered to its rest at the end); a move to 60 deg, which can.
    let moving = dir.join("move.rhai");
    std::fs::write(
        &moving,
        "// A slow move into flexion.\nlet knee = device(\"knee\");\nknee.mode = \"position\";\nknee.move_to(60.0, 6.0);\nwait(2.0);\n",
    )
    .unwrap();
    let (lost, moved) = killed_mid_session(&damped, false, &[moving.to_str().unwrap()]);
    assert!(
        lost.contains("abort connection option 2 (Disable voltage)"),
        "{lost}"
    );
    let (_, speed) = motion(&moved);
    eprintln!("dynamic braking: {moved}");
    assert!(speed < 30.0, "damped: {moved}");
    // With no hold, the run is refused on the real bus: nothing moves.
    let bare = rig_with("none", "");
    let (_sim, pty) = drive_sim_of(&bare, &[]);
    let out = scratch("slcan-killed-none");
    let o = run_command_of(&bare, &pty, &out)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("drives.motor.hold = \"none\" on bus knee (a real bus)"),
        "{err}"
    );
}

/// The degrees and degrees a second of drive-sim's line on the motion
/// since the master's loss ("… moved at most X deg, at most Y deg/s, …").
fn motion(line: &str) -> (f64, f64) {
    let number_before = |unit: &str| -> f64 {
        let at = line
            .find(unit)
            .unwrap_or_else(|| panic!("{unit} in {line}"));
        line[..at]
            .rsplit(' ')
            .next()
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("a number before {unit} in {line}"))
    };
    (number_before(" deg,"), number_before(" deg/s"))
}

/// Kill (SIGKILL) a knee session of `protocol` on `rig` mid-way through
/// its motion,
/// against drive-sim; once the drive has taken its abort option, wait a
/// second of its own; `fault_reset`: then read it back with `thera
/// fault-reset`. Drive-sim's line on the master's loss, and its line on the
/// motion since.
fn killed_mid_session(rig: &str, fault_reset: bool, protocol: &[&str]) -> (String, String) {
    use std::io::BufRead;
    use std::process::Stdio;
    use std::time::{Duration, Instant};
    let (mut sim, pty) = drive_sim_of(rig, &["--until-signal"]);
    let (tx, lines) = std::sync::mpsc::channel::<String>();
    let stderr = sim.0.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    // Lines drive-sim writes within `wait`, until one has `what`.
    let until = |what: &str, wait: Duration| -> Option<String> {
        let t0 = Instant::now();
        while let Some(left) = wait.checked_sub(t0.elapsed()) {
            match lines.recv_timeout(left) {
                Ok(l) if l.contains(what) => return Some(l),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
        None
    };
    let bus = format!("slcan:{pty}");
    let mut lost = None;
    for k in 0..5 {
        let out = scratch(&format!("slcan-killed-{k}"));
        let mut run = Reaped(
            run_protocol_of(rig, &pty, &out, protocol)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
        until("-> Operation enabled", Duration::from_secs(30))
            .expect("the session enabled the drive");
        std::thread::sleep(Duration::from_secs(2));
        if run.0.try_wait().unwrap().is_some() {
            eprintln!("attempt {k}: the run ended before it was killed; again");
            continue;
        }
        run.0.kill().unwrap();
        run.0.wait().unwrap();
        let line = until("heartbeat", Duration::from_secs(5));
        if line.is_none() {
            eprintln!("attempt {k}: the run ended in an orderly way as it was killed; again");
            continue;
        }
        lost = line;
        break;
    }
    let lost = lost.expect("no session was killed mid-way in five attempts");
    // A second without a master: the body moves as the hold lets it.
    std::thread::sleep(Duration::from_secs(1));
    if fault_reset {
        // The next host finds the port clean and the drive where it put itself.
        let o = thera()
            .args([
                "fault-reset",
                "--rig",
                rig,
                "--device",
                "knee",
                "--bus",
                &bus,
            ])
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&o.stdout);
        assert_eq!(o.status.code(), Some(0), "{said}");
        assert!(
            said.contains("node 2: not in Fault (Switch on disabled)"),
            "{said}"
        );
    }
    #[allow(unsafe_code)]
    // SAFETY: kill(2) with a child's pid and a signal number.
    unsafe {
        libc::kill(sim.0.id() as i32, libc::SIGTERM);
    }
    let moved = until("since the master's loss", Duration::from_secs(5))
        .expect("drive-sim told the motion since the master's loss");
    assert_eq!(sim.0.wait().unwrap().code(), Some(0));
    (lost, moved)
}
