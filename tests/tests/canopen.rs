//! The CANopen path against the simulated backend: every shipped protocol,
//! with the default patient and every shipped patient that fits it,
//! dry-run through `rigs/sim-canopen.toml` — the master, the frames, the
//! simulated CiA 402 drives (and the MoonWalker's CiA 401 input module) on
//! loopback buses — ends as it does on the simulated backend, with the same
//! phases and events in the same order, and telemetry within the tolerance
//! the drives add:
//!
//! - quantisation: a per mille of rated torque (0.04 Nm at the knee, 0.25 N
//!   on the pelvis, 0.40 N on the beam), a count of each encoder (0.0009 deg
//!   at the knee, 2.4 um, 0.5 um and 3 um on the linear axes), the inputs'
//!   scale (16 bits of 0.3 mV on the FSRs);
//! - one SYNC of delay where a threshold the controller tests is crossed a
//!   tick apart under that quantisation: such a tick makes a one-tick
//!   difference (an assist counted a tick later, a one-tick torque spike in
//!   one run and not the other).
//!
//! So: each event's time within 10 ms; the knee's measured angle and its
//! reference within 0.1 deg at every row; every channel within its
//! tolerance at 99 % of the rows (MoonWalker's reference, eq. (14), bends
//! sharply in eta: where a phase's new parameters meet an eta near a bend,
//! a difference in its last digit moves the beam differently for a few
//! tenths of a second before the two runs meet again — 0.9 % of the rows
//! of its protocol).
//!
//! The balance walker is the exception the models make: its sway is
//! chaotic (another seed turns 58 interventions of the beam-walking session
//! into 95). Any difference in the last digit — the force's 0.25 N, but
//! equally a drive a hundred times finer — sooner or later lets a trigger
//! threshold be crossed a tick apart, and from that intervention on the
//! two walkers walk differently. So for the balance: every row within its
//! tolerance and every event the same until the first intervention that
//! starts a tick apart (which must come after at least one intervention
//! that did not); after it, the same outcome, the same protocol events
//! (phases, parameters, modes, activities, stops) and the share of
//! successful interventions within 5 points, while what follows from the
//! walker's own path (a command clamped at the end stops) may differ.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use thera_canopen::candump::{parse_line, LogLine};
use thera_tests::*;

thera_tests::binary_helpers!();

const RIG: &str = "rigs/sim-canopen.toml";

/// The tolerance of a channel, by its unit.
fn tolerance(column: &str) -> f64 {
    let unit = column
        .rsplit('[')
        .next()
        .unwrap_or("")
        .trim_end_matches(']');
    match unit {
        "deg" => 0.1,
        "deg/s" => 1.0,
        "Nm" => 0.2,
        "N" => 1.0,
        "m" => 0.001,
        "m/s" => 0.01,
        "m2" => 1e-4,
        "V" => 0.005,
        // The beam pinion's angle reference, eq. (13): 0.05 rad is 1 mm of
        // beam on its pinion, the tolerance of the beam's position.
        "rad" => 0.05,
        "J" => 2.0,
        _ => 1.0,
    }
}

fn record(proto: &Path, patient: Option<&Path>, rig: Option<&Path>, name: &str) -> (i32, PathBuf) {
    let mut args = vec![proto.to_str().unwrap().to_string()];
    if let Some(p) = patient {
        args.extend(["--patient".into(), p.to_str().unwrap().into()]);
    }
    if let Some(r) = rig {
        args.extend(["--rig".into(), r.to_str().unwrap().into()]);
    }
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let (o, out) = dry_run(name, &a);
    assert!(
        o.status.code().is_some(),
        "{a:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.code().unwrap(), only_session(&out))
}

/// The device kind a protocol uses.
fn kind_of(proto: &Path) -> &'static str {
    let text = std::fs::read_to_string(proto).unwrap();
    ["knee", "balance", "ankle", "moonwalker"]
        .into_iter()
        .find(|k| text.contains(&format!("device(\"{k}\")")))
        .unwrap_or_else(|| panic!("{}: no device", proto.display()))
}

/// The share of successful interventions at the end of a balance session.
fn success_share(rows: &[Vec<f64>], header: &[String]) -> f64 {
    let col = |n: &str| header.iter().position(|h| h == n).unwrap();
    let last = rows.last().unwrap();
    let (n, ok) = (
        last[col("balance.interventions[1]")],
        last[col("balance.success[1]")],
    );
    if n > 0.0 {
        ok / n
    } else {
        1.0
    }
}

/// Events that follow from the path a walker takes rather than from the
/// protocol.
const PATH_EVENTS: &[&str] = &["command_clamp", "clamped"];

/// The time of the first row at which the balance's interventions part (a
/// trigger crossed a tick apart), if they do.
fn parting(ha: &[String], ra: &[Vec<f64>], rb: &[Vec<f64>]) -> Option<(usize, f64)> {
    let cols: Vec<usize> = [
        "balance.state[1]",
        "balance.t_c[s]",
        "balance.interventions[1]",
    ]
    .iter()
    .map(|n| ha.iter().position(|h| h == n).unwrap())
    .collect();
    ra.iter()
        .zip(rb)
        .position(|(a, b)| cols.iter().any(|c| a[*c] != b[*c]))
        .map(|i| (i, ra[i][0]))
}

/// The CANopen run's frame log, beside its telemetry: every line a candump
/// line; the bring-up first (NMT reset communication, then each node's
/// boot-up); one SYNC for every control tick, and one more as the plant
/// shuts the drives down; stamps in session time, never going back.
/// Returns its lines.
fn frame_log(what: &str, session: &Path, m: &serde_json::Value) -> Vec<LogLine> {
    let name = m["devices"][0]["name"].as_str().unwrap();
    assert_eq!(
        m["devices"][0]["frame_log"],
        format!("{name}.candump.log"),
        "{what}: the manifest names the frame log"
    );
    let text = std::fs::read_to_string(session.join(format!("{name}.candump.log"))).unwrap();
    let lines: Vec<LogLine> = text
        .lines()
        .enumerate()
        .map(|(k, l)| parse_line(l).unwrap_or_else(|e| panic!("{what}: line {}: {e}: {l}", k + 1)))
        .collect();
    assert_eq!(lines[0].frame.id(), 0x000, "{what}: NMT first");
    assert_eq!(
        lines[0].frame.data()[0],
        0x82,
        "{what}: reset communication"
    );
    assert!(
        lines
            .iter()
            .any(|l| l.frame.id() >= 0x701 && l.frame.data() == [0]),
        "{what}: a boot-up message"
    );
    assert!(
        lines.windows(2).all(|w| w[0].stamp <= w[1].stamp),
        "{what}: stamps in order"
    );
    let syncs = lines.iter().filter(|l| l.frame.id() == 0x080).count() as u64;
    let ticks = m["stats"]["ticks"].as_u64().unwrap();
    assert_eq!(
        syncs,
        ticks + 1 + handover_syncs(m),
        "{what}: one SYNC a tick, the last one, and those of the hold's handover"
    );
    lines
}

/// The SYNCs of a session's end that watch the drives handed over to a
/// hold that keeps their load (in the shipped rig, the knee's brake and the
/// ankle's drive-side holds): 0.1 s of the device's rate.
pub fn handover_syncs(m: &serde_json::Value) -> u64 {
    let d = &m["devices"][0];
    match d["kind"].as_str() {
        Some("knee" | "ankle") => (0.1 * d["control_rate_hz"].as_f64().unwrap()).ceil() as u64,
        _ => 0,
    }
}

/// Compare a simulated run and a CANopen run of one protocol and patient
/// (the balance's up to where its walkers part, then by its summary).
fn compare(what: &str, kind: &str, sim: &Path, can: &Path) {
    // The manifest says which backend ran.
    let m = manifest(can);
    assert_eq!(m["devices"][0]["backend"], "canopen", "{what}");
    assert_eq!(
        m["devices"][0]["simulated"], true,
        "simulated drive nodes: {what}"
    );
    let rig_devices = m["rig"]["devices"].as_array().unwrap();
    assert!(
        rig_devices
            .iter()
            .any(|d| d["kind"] != kind && d["used"] == false),
        "the rig's unused devices are named: {}",
        m["rig"]
    );
    frame_log(what, can, &m);
    let (ha, mut ra) = telemetry(sim);
    let (hb, mut rb) = telemetry(can);
    assert_eq!(ha, hb, "{what}: the columns");
    assert_eq!(ra.len(), rb.len(), "{what}: the rows");
    let parted = if kind == "balance" {
        parting(&ha, &ra, &rb)
    } else {
        None
    };
    // Events (phases among them): the same, in the same order, at (nearly)
    // the same time — after the walkers part, those of the protocol.
    let keep = |e: &serde_json::Value| match parted {
        Some((_, t)) if e["t"].as_f64().unwrap() >= t - 0.010 => {
            !PATH_EVENTS.contains(&e["type"].as_str().unwrap_or(""))
        }
        _ => true,
    };
    // The CANopen run leaves its drives in the kind's end state, read back
    // from their statuswords: an event the simulated body has no cause for.
    let all_b = events(can);
    let ends: Vec<_> = all_b.iter().filter(|e| e["type"] == "plant_end").collect();
    assert_eq!(ends.len(), 1, "{what}: {ends:?}");
    assert_eq!(ends[0]["reached"], true, "{what}: {}", ends[0]);
    let wanted = match kind {
        "knee" | "balance" => "Ready to switch on",
        _ => "Quick stop active",
    };
    assert!(
        ends[0]["message"].as_str().unwrap().contains(wanted),
        "{what}: {}",
        ends[0]
    );
    let ea: Vec<_> = events(sim).into_iter().filter(keep).collect();
    let eb: Vec<_> = all_b
        .into_iter()
        .filter(|e| e["type"] != "plant_end")
        .filter(keep)
        .collect();
    assert_eq!(ea.len(), eb.len(), "{what}: events\n{ea:#?}\n{eb:#?}");
    for (a, b) in ea.iter().zip(&eb) {
        assert_eq!(event_fields(a), event_fields(b), "{what}: {a} vs {b}");
        let dt = (a["t"].as_f64().unwrap() - b["t"].as_f64().unwrap()).abs();
        assert!(dt <= 0.010 + 1e-9, "{what}: {a} vs {b}");
    }
    assert!(
        ea.iter().any(|e| e["type"] == "phase_begin"),
        "{what}: phases compared"
    );
    if let Some((row, t)) = parted {
        let (a, b) = (success_share(&ra, &ha), success_share(&rb, &hb));
        assert!(
            (a - b).abs() <= 0.05,
            "{what}: successful interventions {a} vs {b}"
        );
        let n = ha
            .iter()
            .position(|h| h == "balance.interventions[1]")
            .unwrap();
        assert!(
            ra[row][n] >= 1.0,
            "{what}: the walkers part at {t} s, before any intervention held"
        );
        ra.truncate(row);
        rb.truncate(row);
    }
    // Telemetry, row by row.
    for (c, name) in ha.iter().enumerate().skip(1) {
        let tol = tolerance(name);
        let beyond = ra
            .iter()
            .zip(&rb)
            .filter(|(a, b)| (a[c] - b[c]).abs() > tol)
            .count();
        let worst = ra
            .iter()
            .zip(&rb)
            .map(|(a, b)| (a[c] - b[c]).abs())
            .fold(0.0, f64::max);
        if name.ends_with(".angle[deg]") || name.ends_with(".reference[deg]") {
            assert_eq!(
                beyond, 0,
                "{what}: {name} differs by up to {worst} (tolerance {tol})"
            );
        } else {
            assert!(
                beyond as f64 <= 0.01 * ra.len() as f64,
                "{what}: {name} beyond {tol} at {beyond} of {} rows (worst {worst})",
                ra.len()
            );
        }
    }
}

#[test]
fn every_protocol_ends_the_same_through_the_canopen_path() {
    let rig = root().join(RIG);
    let mut kinds = std::collections::BTreeSet::new();
    let mut pairs = 0;
    for proto in protocols() {
        let kind = kind_of(&proto);
        kinds.insert(kind);
        let mut pts: Vec<Option<PathBuf>> = vec![None];
        pts.extend(patients().into_iter().filter(|p| fits(&proto, p)).map(Some));
        for patient in pts {
            let what = format!("{} with {:?}", proto.display(), patient);
            let (code_sim, sim) = record(&proto, patient.as_deref(), None, "canopen-sim");
            let (code_can, can) = record(&proto, patient.as_deref(), Some(&rig), "canopen-can");
            assert_eq!(code_sim, code_can, "{what}: the exit code");
            compare(&what, kind, &sim, &can);
            pairs += 1;
        }
    }
    assert_eq!(kinds.len(), 4, "every kind: {kinds:?}");
    assert!(pairs >= 10, "{pairs} pairs compared");
}

#[test]
fn a_rig_that_does_not_fit_is_refused_before_anything_moves() {
    let dir = scratch("bad-rigs");
    let good = std::fs::read_to_string(root().join(RIG)).unwrap();
    const KNEE: &str = "protocols/knee_progressive_stretch.rhai";
    const ANKLE: &str = "protocols/ankle_range.rhai";
    // The knee's protocol on the rig without the knee's brake.
    const KNEE_NO_HOLD: &str = "knee without its hold";
    for (change, says, protocol) in [
        (
            ("[devices.knee.drives.motor]", "[devices.knee.drives.elbow]"),
            "drives.motor: the rig does not describe the drive `motor`",
            KNEE,
        ),
        (
            (
                "[devices.knee.inputs.q5_deg]",
                "[devices.knee.inputs.q6_deg]",
            ),
            "inputs.q5_deg: the rig does not say where the sensor `q5_deg` is read",
            KNEE,
        ),
        (
            ("gear_ratio = 100.0", "gear_ratio = 0.0"),
            "devices.knee.drives.motor.gear_ratio = 0: a positive finite number is accepted",
            KNEE,
        ),
        (
            (
                "[devices.balance]",
                "[devices.wrist]\nbackend = \"simulated\"\n\n[devices.balance]",
            ),
            "devices.wrist: no device kind `wrist`",
            KNEE,
        ),
        (
            (
                "transport = \"loopback\"\nbitrate = 1000000\n",
                "transport = \"slcan:/dev/null\"\nserial_baud = 115200\n\n[devices.knee.inputs.q9_deg]\nnode = 2\ninput = 5\nscale = 1.0\n",
            ),
            "inputs.q9_deg: no such input",
            KNEE,
        ),
        // A gravity-loaded device on a real bus whose drive declares no
        // hold: with Thera gone nothing would keep the shank from falling.
        (
            (
                "transport = \"loopback\"\nbitrate = 1000000\n",
                "transport = \"slcan:/dev/null\"\nserial_baud = 115200\n",
            ),
            "drives.motor.hold = \"none\" on bus knee (a real bus): the shank and foot hang on the knee's drive",
            KNEE_NO_HOLD,
        ),
        (
            ("zero_m = 0.22", "zero_deg = 0.22"),
            "drives.leg1.zero_deg: `leg1` is a linear axis, in m; its zero is zero_m",
            ANKLE,
        ),
        (
            ("node = 5\ninput = 1", "node = 4\ninput = 1"),
            "inputs.torque_ie_nm: node 4 input 1 is already inputs.torque_dp_nm",
            ANKLE,
        ),
    ] {
        let (protocol, base) = if protocol == KNEE_NO_HOLD {
            (KNEE, good.replacen("hold = \"brake\"\n", "", 1))
        } else {
            (protocol, good.clone())
        };
        let text = base.replacen(change.0, change.1, 1);
        assert_ne!(text, base, "{change:?}");
        let path = dir.join("rig.toml");
        std::fs::write(&path, &text).unwrap();
        let (o, out) = dry_run("bad-rig", &[protocol, "--rig", path.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{change:?}: {err}");
        assert!(err.contains(says), "{change:?}: {err}");
        assert!(
            std::fs::read_dir(&out).unwrap().next().is_none(),
            "nothing recorded: {change:?}"
        );
    }
    // On a real bus a dry-run checks the mapping and runs the device
    // simulated: the port is never opened.
    let path = dir.join("rig.toml");
    std::fs::write(
        &path,
        good.replacen(
            "transport = \"loopback\"",
            "transport = \"slcan:/dev/thera-no-such-port\"\nserial_baud = 115200",
            1,
        ),
    )
    .unwrap();
    let (o, out) = dry_run("real-bus-rig", &[KNEE, "--rig", path.to_str().unwrap()]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let m = manifest(&only_session(&out));
    assert_eq!(m["devices"][0]["backend"], "simulated", "{m}");
    // A device the protocol uses and the rig does not name.
    let path = dir.join("rig.toml");
    let (from, to) = (
        good.find("# --- Ankle").unwrap(),
        good.find("# --- MoonWalker").unwrap(),
    );
    std::fs::write(&path, format!("{}{}", &good[..from], &good[to..])).unwrap();
    let (o, _) = dry_run("bad-rig", &[ANKLE, "--rig", path.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("devices.ankle: the protocol uses the ankle, which the rig does not name"),
        "{err}"
    );
}

/// python-can, a CAN implementation no one here wrote, reads a session's
/// frame log as candump lines: the same frames, in the same order, at the
/// same times.
#[test]
fn python_can_reads_a_session_s_frame_log() {
    let mut args = SHORT_STRETCH.to_vec();
    args.extend(["--rig", RIG]);
    let (o, out) = dry_run("frame-log", &args);
    assert_eq!(o.status.code(), Some(0));
    let session = only_session(&out);
    let ours = frame_log("frame log", &session, &manifest(&session));
    let peer = root().join("canopen/tests/peer/candump_peer.py");
    let py = std::process::Command::new("python3")
        .arg(&peer)
        .arg("read")
        .arg(session.join("knee.candump.log"))
        .output()
        .unwrap_or_else(|e| panic!("python3 is needed for this test: {e}"));
    assert!(
        py.status.success(),
        "python-can is needed for this test (.ci/run installs it): {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let theirs: Vec<serde_json::Value> = String::from_utf8_lossy(&py.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(theirs.len(), ours.len(), "every line read");
    for (a, b) in ours.iter().zip(&theirs) {
        assert_eq!(b["id"], a.frame.id(), "{b}");
        assert_eq!(b["channel"], "knee", "{b}");
        let data: String = a.frame.data().iter().map(|x| format!("{x:02x}")).collect();
        assert_eq!(b["data"], data, "{b}");
        assert!(
            (b["t"].as_f64().unwrap() - a.stamp.seconds()).abs() < 1e-6,
            "{b}"
        );
    }
}

/// A dry-run of a knee protocol on a rig whose knee is on a real bus (its
/// bus checked, the knee run simulated) parks the knee as the session on
/// the hardware will, where the rig's hold cannot keep the shank: with
/// dynamic braking the released knee is first lowered to its rest (the
/// events say so, measured at rest), and the protocol completes; with a
/// brake nothing is lowered. A protocol whose window keeps the knee from
/// its rest is refused by `check` on that rig (stop_not_safe, exit 9), and
/// passes on the braked one — so the pre-flight of `run` refuses it before
/// a person is strapped in.
#[test]
fn a_dry_run_on_a_real_bus_parks_the_knee_as_the_hardware_will() {
    let dir = scratch("park-rigs");
    let good = std::fs::read_to_string(root().join(RIG)).unwrap();
    let real = good.replacen(
        "transport = \"loopback\"",
        "transport = \"slcan:/dev/thera-no-such-port\"\nserial_baud = 115200",
        1,
    );
    let braked = dir.join("braked.toml");
    std::fs::write(&braked, &real).unwrap();
    let damped = dir.join("damped.toml");
    std::fs::write(
        &damped,
        real.replacen(
            "hold = \"brake\"\n",
            "hold = \"dynamic_braking\"\ntorque_constant_nm_per_a = 0.06\nterminal_resistance_ohm = 1.2\n",
            1,
        ),
    )
    .unwrap();
    let proto = dir.join("window.rhai");
    std::fs::write(
        &proto,
        "// Two seconds held, the knee kept between 0 and 40 deg.\nlet knee = device(\"knee\");\nknee.mode = \"position\";\nknee.limit(\"angle\", 0.0, 40.0);\nwait(2.0);\n",
    )
    .unwrap();
    let short = dir.join("short.rhai");
    std::fs::write(
        &short,
        "// Two seconds held.\nlet knee = device(\"knee\");\nknee.mode = \"position\";\nwait(2.0);\n",
    )
    .unwrap();
    for (rig, parks) in [(&damped, true), (&braked, false)] {
        let (o, out) = dry_run(
            "park-dry-run",
            &[short.to_str().unwrap(), "--rig", rig.to_str().unwrap()],
        );
        let text = String::from_utf8_lossy(&o.stdout);
        assert_eq!(o.status.code(), Some(0), "{rig:?}: {text}");
        let ev = events(&only_session(&out));
        let begun = ev.iter().any(|e| e["type"] == "park_begin");
        assert_eq!(begun, parks, "{rig:?}");
        if parks {
            let end = ev
                .iter()
                .find(|e| e["type"] == "park_end")
                .expect("the park ended");
            assert_eq!(end["at_rest"], true, "{end}");
            assert!(
                text.contains("knee: at its rest ") && text.contains(" s into the lowering"),
                "{text}"
            );
        }
    }
    let check = |rig: &std::path::Path| {
        thera()
            .args([
                "check",
                proto.to_str().unwrap(),
                "--rig",
                rig.to_str().unwrap(),
            ])
            .output()
            .unwrap()
    };
    let o = check(&damped);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(o.status.code(), Some(9), "{said}");
    assert!(
        said.contains("knee: not lowered to its rest within 30 s before it was let go"),
        "{said}"
    );
    let o = check(&braked);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `thera check --rig` prints each CANopen device's PDO layout, node by
/// node, and its bus load at the session's rate; a rig whose load would
/// pass 70 % of its bit rate is refused with it (the ankle's four drives
/// at 1 kHz on a 500 kbit/s bus).
#[test]
fn check_with_a_rig_prints_the_layout_and_refuses_a_bus_too_full() {
    let o = thera()
        .args([
            "check",
            "protocols/knee_progressive_stretch.rhai",
            "--rig",
            RIG,
        ])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{out}");
    assert!(
        out.contains("node 2 (drive): RPDO1 0x6071:00/16; TPDO1 0x6064:00/32 0x2100:01/32;"),
        "{out}"
    );
    assert!(
        out.contains("bus knee at 1000 Hz: 2010 frames/s to the nodes, 3060 from them;")
            && out.contains(": 42 % to 50 % of 1000 kbit/s (at most 70 % accepted)"),
        "{out}"
    );
    let dir = scratch("slow-bus");
    let rig = dir.join("rig.toml");
    let good = std::fs::read_to_string(root().join(RIG)).unwrap();
    std::fs::write(
        &rig,
        good.replacen(
            "[buses.ankle]\ntransport = \"loopback\"\nbitrate = 1000000",
            "[buses.ankle]\ntransport = \"loopback\"\nbitrate = 500000",
            1,
        ),
    )
    .unwrap();
    let o = thera()
        .args([
            "check",
            "protocols/ankle_range.rhai",
            "--rig",
            rig.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(o.status.code(), Some(1), "{said}");
    assert!(
        said.contains("bus ankle: the device's PDOs at 500 Hz:")
            && said.contains("of 500 kbit/s (at most 70 % accepted) — past what a rig may use"),
        "{said}"
    );
}
