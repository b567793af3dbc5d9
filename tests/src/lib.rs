//! Helpers for the end-to-end tests, which are test targets of the `thera`
//! package (see its `Cargo.toml`) kept here beside their fixtures: run the
//! `thera` binary cargo built for them ([`binary_helpers!`]), and read
//! session recordings; drive a terminal program in tmux ([`tmux::Tmux`]).

use std::path::{Path, PathBuf};

pub mod html;
pub mod tmux;

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// Defines, in the calling test target, the helpers that run the `thera`
/// binary: `thera_bin()`, `thera()`, `run(args)` and `dry_run(name, args)`.
/// They live in the test target, not here, because the binary's path is
/// `env!("CARGO_BIN_EXE_thera")`, which cargo sets only when it builds an
/// integration test of the `thera` package, and only after building that
/// binary from the same sources: the tests never run a stale `thera`.
#[macro_export]
macro_rules! binary_helpers {
    () => {
        /// The `thera` binary cargo built for this test run.
        #[allow(dead_code)]
        pub fn thera_bin() -> std::path::PathBuf {
            std::path::PathBuf::from(env!("CARGO_BIN_EXE_thera"))
        }

        /// A `thera` command run from the workspace root.
        #[allow(dead_code)]
        pub fn thera() -> std::process::Command {
            let mut c = std::process::Command::new(thera_bin());
            c.current_dir($crate::root());
            c
        }

        /// Run `thera` with `args`.
        #[allow(dead_code)]
        pub fn run(args: &[&str]) -> std::process::Output {
            thera().args(args).output().expect("thera runs")
        }

        /// `thera dry-run ARGS --out DIR` with DIR a fresh scratch directory
        /// named after `name`: the output and DIR (holding the session, if
        /// one was recorded).
        #[allow(dead_code)]
        pub fn dry_run(name: &str, args: &[&str]) -> (std::process::Output, std::path::PathBuf) {
            let out = $crate::scratch(name);
            let mut a = vec!["dry-run"];
            a.extend_from_slice(args);
            let out_s = out.display().to_string();
            a.extend(["--out", out_s.as_str()]);
            (run(&a), out)
        }
    };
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

/// The fields of an event that two runs of one protocol must share when
/// their measured values may differ (one on the simulated backend, one
/// through CANopen; one in virtual time, one in real time): its type, what
/// it concerns and how it went.
pub fn event_fields(e: &serde_json::Value) -> Vec<String> {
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

/// A short knee stretch with motion (about 16 s: two steps to 25 deg),
/// for runs through a bus that take real time: the protocol, then its
/// `--set` options.
pub const SHORT_STRETCH: [&str; 9] = [
    "protocols/knee_progressive_stretch.rhai",
    "--set",
    "max_flexion_deg=25",
    "--set",
    "hold_s=5",
    "--set",
    "final_hold_s=2",
    "--set",
    "ramp_s=2",
];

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

/// The directories in `dir`, sorted.
pub fn list_dirs(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    v.sort();
    v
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
