//! Command-line surface of `thera` (this file also makes `cargo test
//! --workspace` build the binary that the end-to-end tests in `tests/` drive).

use std::process::Command;

fn thera(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_thera"))
        .args(args)
        .output()
        .expect("thera runs")
}

#[test]
fn help_documents_every_exit_code() {
    let o = thera(&["--help"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    for code in 0..=8 {
        assert!(
            text.contains(&format!("\n  {code}  ")),
            "exit code {code} in --help:\n{text}"
        );
    }
}

#[test]
fn bad_set_syntax_rejects_the_protocol_and_says_what_is_accepted() {
    // `thera --help`: 2, rejected before any motion (bad --set).
    let o = thera(&["dry-run", "x.rhai", "--set", "hold_s"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("expected NAME=VALUE"), "{err}");
}

#[test]
fn missing_protocol_file_is_a_setup_error() {
    let o = thera(&[
        "dry-run",
        "no/such/protocol.rhai",
        "--out",
        "/nonexistent-never-written",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("cannot read protocol no/such/protocol.rhai"),
        "{err}"
    );
}

/// `thera devices --rig` tells each drive's declared hold, its end state
/// and what it does without the master, and marks a gravity-loaded device
/// whose drive declares no hold as refused on a real bus.
#[test]
fn devices_rig_tells_each_drive_s_hold_and_what_a_real_bus_refuses() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let rig = root.join("rigs/sim-canopen.toml");
    let o = thera(&["devices", "--rig", rig.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("knee.motor (node 2): hold = \"brake\": holding brake"),
        "{text}"
    );
    assert!(text.contains("0x6007 = 2 says: Disable voltage"), "{text}");
    assert!(!text.contains("REFUSED"), "{text}");
    let bare = std::env::temp_dir().join(format!("thera-cli-rig-{}.toml", std::process::id()));
    let shipped = std::fs::read_to_string(&rig).unwrap();
    std::fs::write(
        &bare,
        shipped.replacen("hold = \"brake\"\n", "", 1).replacen(
            "transport = \"loopback\"",
            "transport = \"slcan:/dev/null\"\nserial_baud = 115200",
            1,
        ),
    )
    .unwrap();
    let o = thera(&["devices", "--rig", bare.to_str().unwrap(), "--json"]);
    let _ = std::fs::remove_file(&bare);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let knee = v
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["device"] == "knee")
        .unwrap();
    assert_eq!(knee["hold"], "none");
    assert!(
        knee["refused"]
            .as_str()
            .is_some_and(|r| r.contains("drives.motor.hold = \"none\" on bus knee (a real bus)")),
        "{knee}"
    );
}
