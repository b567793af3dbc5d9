//! The CANopen path against the simulated backend: every shipped protocol
//! that uses the knee, with the default patient and every shipped patient
//! that fits it, dry-run through `rigs/sim-canopen.toml` — the master, the
//! frames and the simulated CiA 402 drive on the loopback bus — ends as it
//! does on the simulated backend, with the same events in the same order,
//! and telemetry within the tolerance the drive adds:
//!
//! - quantisation: 0.04 Nm of joint torque a per mille of rated torque,
//!   0.0009 deg a count, the inputs' scale;
//! - one SYNC of delay where a threshold the controller tests is crossed a
//!   tick apart under that quantisation: such a tick makes a one-tick
//!   difference (an assist counted a tick later, a one-tick torque spike in
//!   one run and not the other).
//!
//! So: the measured angle and its reference within 0.1 deg at every row;
//! every other channel within its tolerance at 99.5 % of the rows; each
//! event's time within 10 ms.

#![allow(clippy::unwrap_used)]

use std::path::Path;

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
        "m" => 0.001,
        "m2" => 1e-4,
        _ => 1.0,
    }
}

fn record(
    proto: &Path,
    patient: Option<&Path>,
    rig: bool,
    name: &str,
) -> (i32, std::path::PathBuf) {
    let mut args = vec![proto.to_str().unwrap().to_string()];
    if let Some(p) = patient {
        args.extend(["--patient".into(), p.to_str().unwrap().into()]);
    }
    if rig {
        args.extend(["--rig".into(), RIG.into()]);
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

/// The fields of an event that must be the same on both backends (its
/// measured values may differ by the drive's quantisation).
fn categorical(e: &serde_json::Value) -> Vec<String> {
    [
        "type",
        "device",
        "phase",
        "status",
        "param",
        "mode",
        "primitive",
        "channel",
        "cause",
        "fault",
        "code",
        "by",
        "on_target",
    ]
    .iter()
    .map(|k| e.get(*k).map(|v| v.to_string()).unwrap_or_default())
    .collect()
}

#[test]
fn knee_protocols_end_the_same_through_the_canopen_path() {
    let knee_protocols: Vec<_> = protocols()
        .into_iter()
        .filter(|p| {
            std::fs::read_to_string(p)
                .unwrap()
                .contains("device(\"knee\")")
        })
        .collect();
    assert!(knee_protocols.len() >= 2, "{knee_protocols:?}");
    let mut pairs = 0;
    for proto in &knee_protocols {
        let mut pts: Vec<Option<std::path::PathBuf>> = vec![None];
        pts.extend(patients().into_iter().filter(|p| fits(proto, p)).map(Some));
        for patient in pts {
            let what = format!("{} with {:?}", proto.display(), patient);
            let (code_sim, sim) = record(proto, patient.as_deref(), false, "canopen-sim");
            let (code_can, can) = record(proto, patient.as_deref(), true, "canopen-can");
            assert_eq!(code_sim, code_can, "{what}: the exit code");
            // The manifest says which backend ran.
            let m = manifest(&can);
            assert_eq!(m["devices"][0]["backend"], "canopen", "{what}");
            assert_eq!(
                m["devices"][0]["simulated"], true,
                "simulated drive nodes: {what}"
            );
            assert!(
                m["rig"]["devices"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|d| d["kind"] == "balance" && d["used"] == false),
                "the rig's unused devices are named: {}",
                m["rig"]
            );
            // Events: the same, in the same order, at (nearly) the same time.
            let (ea, eb) = (events(&sim), events(&can));
            assert_eq!(ea.len(), eb.len(), "{what}: events\n{ea:#?}\n{eb:#?}");
            for (a, b) in ea.iter().zip(&eb) {
                assert_eq!(categorical(a), categorical(b), "{what}: {a} vs {b}");
                let dt = (a["t"].as_f64().unwrap() - b["t"].as_f64().unwrap()).abs();
                assert!(dt <= 0.010 + 1e-9, "{what}: {a} vs {b}");
            }
            // Telemetry.
            let (ha, ra) = telemetry(&sim);
            let (hb, rb) = telemetry(&can);
            assert_eq!(ha, hb, "{what}: the columns");
            assert_eq!(ra.len(), rb.len(), "{what}: the rows");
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
                        beyond as f64 <= 0.005 * ra.len() as f64,
                        "{what}: {name} beyond {tol} at {beyond} of {} rows (worst {worst})",
                        ra.len()
                    );
                }
            }
            pairs += 1;
        }
    }
    assert!(pairs >= 4, "{pairs} pairs compared");
}

#[test]
fn a_rig_that_does_not_fit_is_refused_before_anything_moves() {
    let dir = scratch("bad-rigs");
    let good = std::fs::read_to_string(root().join(RIG)).unwrap();
    for (change, says) in [
        (
            ("[devices.knee.drives.motor]", "[devices.knee.drives.elbow]"),
            "drives.motor: the rig does not describe the drive `motor`",
        ),
        (
            (
                "[devices.knee.inputs.q5_deg]",
                "[devices.knee.inputs.q6_deg]",
            ),
            "inputs.q5_deg: the rig does not say where the sensor `q5_deg` is read",
        ),
        (
            ("gear_ratio = 100.0", "gear_ratio = 0.0"),
            "devices.knee.drives.motor.gear_ratio = 0: a positive finite number is accepted",
        ),
        (
            (
                "[devices.balance]",
                "[devices.wrist]\nbackend = \"simulated\"\n\n[devices.balance]",
            ),
            "devices.wrist: no device kind `wrist`",
        ),
        (
            (
                "transport = \"loopback\"",
                "transport = \"slcan:/dev/null\"\nserial_baud = 115200",
            ),
            "only the loopback bus is built so far",
        ),
        (
            (
                "[devices.balance]\nbackend = \"simulated\"",
                "[devices.balance]\nbackend = \"canopen\"\nbus = \"sim\"",
            ),
            "",
        ),
    ] {
        let text = good.replacen(change.0, change.1, 1);
        assert_ne!(text, good, "{change:?}");
        let path = dir.join("rig.toml");
        std::fs::write(&path, &text).unwrap();
        let protocol = if says.is_empty() {
            "protocols/balance_beam_walking.rhai"
        } else {
            "protocols/knee_progressive_stretch.rhai"
        };
        let says = if says.is_empty() {
            "the balance has no CANopen map yet"
        } else {
            says
        };
        let (o, out) = dry_run("bad-rig", &[protocol, "--rig", path.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{change:?}: {err}");
        assert!(err.contains(says), "{change:?}: {err}");
        assert!(
            std::fs::read_dir(&out).unwrap().next().is_none(),
            "nothing recorded: {change:?}"
        );
    }
    // A device the protocol uses and the rig does not name.
    let path = dir.join("rig.toml");
    std::fs::write(
        &path,
        good.replace("[devices.ankle]\nbackend = \"simulated\"\n", ""),
    )
    .unwrap();
    let (o, _) = dry_run(
        "bad-rig",
        &[
            "protocols/ankle_range.rhai",
            "--rig",
            path.to_str().unwrap(),
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("devices.ankle: the protocol uses the ankle, which the rig does not name"),
        "{err}"
    );
}
