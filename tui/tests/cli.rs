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
