//! Helpers for the end-to-end tests: locate the `thera` binary built by the
//! same `cargo test --workspace` run, run it, and read session recordings.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// Path of the `thera` binary (built by `cargo test --workspace`).
pub fn thera_bin() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target"));
    let bin = target.join("debug").join("thera");
    assert!(
        bin.exists(),
        "{} not found: run the tests with `cargo test --workspace` (it builds the binary)",
        bin.display()
    );
    bin
}

/// A `thera` command run from the workspace root.
pub fn thera() -> Command {
    let mut c = Command::new(thera_bin());
    c.current_dir(root());
    c
}

/// Run `thera` with `args`.
pub fn run(args: &[&str]) -> Output {
    thera().args(args).output().expect("thera runs")
}

/// A fresh, empty scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("thera-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

/// The single session directory under `out`.
pub fn only_session(out: &Path) -> PathBuf {
    let dirs: Vec<_> = std::fs::read_dir(out)
        .expect("out dir")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(
        dirs.len(),
        1,
        "expected one session in {}: {dirs:?}",
        out.display()
    );
    dirs[0].clone()
}

/// Every event of a recording, parsed.
pub fn events(session: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(session.join("events.jsonl"))
        .expect("events.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("each event line is JSON"))
        .collect()
}

/// The manifest, parsed.
pub fn manifest(session: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(session.join("manifest.json")).expect("manifest"))
        .expect("manifest is JSON")
}

/// The telemetry: header and rows.
pub fn telemetry(session: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(session.join("telemetry.csv")).expect("telemetry.csv");
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().expect("number")).collect())
        .collect();
    (header, rows)
}

/// Index of a telemetry column by its header name.
pub fn column(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

/// Shipped protocols.
pub fn protocols() -> Vec<PathBuf> {
    list(&root().join("protocols"), "rhai")
}

/// Shipped patients.
pub fn patients() -> Vec<PathBuf> {
    list(&root().join("protocols").join("patients"), "toml")
}

/// Files with extension `ext` in `dir`, sorted.
pub fn list(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .collect();
    v.sort();
    v
}

/// `thera dry-run ARGS --out DIR` with DIR a fresh scratch directory named
/// after `name`: the output and DIR (holding the session, if one was recorded).
pub fn dry_run(name: &str, args: &[&str]) -> (Output, PathBuf) {
    let out = scratch(name);
    let mut a = vec!["dry-run"];
    a.extend_from_slice(args);
    let out_s = out.display().to_string();
    a.extend(["--out", out_s.as_str()]);
    (run(&a), out)
}

/// Whether a patient profile fits a protocol: every device kind the
/// profile speaks of is one the protocol uses (`device("KIND")`, the shipped
/// protocols name each device after its kind).
pub fn fits(protocol: &Path, patient: &Path) -> bool {
    let source = std::fs::read_to_string(protocol).unwrap_or_default();
    let text = std::fs::read_to_string(patient).unwrap_or_default();
    let Ok(table) = text.parse::<toml::Table>() else {
        return false;
    };
    table
        .iter()
        .filter(|(_, v)| v.is_table())
        .all(|(kind, _)| source.contains(&format!("device(\"{kind}\")")))
}
