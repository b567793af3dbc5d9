//! The guard of behaviour: the recordings (`telemetry.csv` and
//! `events.jsonl`) of every shipped protocol, with the default patient and
//! with every shipped patient that fits it, are byte-identical to those
//! recorded in `tests/golden/recordings.txt`. A refactoring must leave them
//! so; a change that means to alter what a session does updates the file
//! in the same commit, by running this test with `THERA_BLESS=1`, so that
//! the change in behaviour is seen in review. The digests are those of
//! this platform (x86-64 Debian, its glibc `libm`), the one CI runs on.

// Helpers here are not `#[test]` functions: allow unwrap for them too.
#![allow(clippy::unwrap_used)]

use std::fmt::Write as _;
use std::path::Path;

use sha2::{Digest, Sha256};
use thera_tests::*;

thera_tests::binary_helpers!();

const GOLDEN: &str = "tests/golden/recordings.txt";

fn sha256(path: &Path) -> String {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    Sha256::digest(&bytes)
        .iter()
        .fold(String::new(), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}

fn file_name(p: &Path) -> String {
    p.file_name().unwrap().to_string_lossy().into_owned()
}

/// One line per protocol × patient: names and the two digests.
fn record_all() -> Vec<String> {
    let mut lines = Vec::new();
    for proto in protocols() {
        let mut patients: Vec<Option<std::path::PathBuf>> = vec![None];
        patients.extend(patients_fitting(&proto).into_iter().map(Some));
        for patient in patients {
            let mut args = vec![proto.to_str().unwrap().to_string()];
            if let Some(p) = &patient {
                args.extend(["--patient".to_string(), p.to_str().unwrap().to_string()]);
            }
            let a: Vec<&str> = args.iter().map(String::as_str).collect();
            let (o, out) = dry_run("golden", &a);
            assert_eq!(
                o.status.code(),
                Some(0),
                "{a:?}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            let s = only_session(&out);
            lines.push(format!(
                "{} {} {} {}",
                file_name(&proto),
                patient.as_deref().map_or("default".to_string(), file_name),
                sha256(&s.join("telemetry.csv")),
                sha256(&s.join("events.jsonl"))
            ));
        }
    }
    lines
}

fn patients_fitting(proto: &Path) -> Vec<std::path::PathBuf> {
    patients().into_iter().filter(|p| fits(proto, p)).collect()
}

#[test]
fn the_recordings_of_every_shipped_protocol_are_unchanged() {
    let now = record_all();
    let golden_path = root().join(GOLDEN);
    let header = "# protocol, patient, SHA-256 of telemetry.csv, SHA-256 of events.jsonl\n\
                  # (written by `THERA_BLESS=1 cargo test -p thera --test recordings`)\n";
    if std::env::var_os("THERA_BLESS").is_some() {
        std::fs::write(&golden_path, format!("{header}{}\n", now.join("\n"))).unwrap();
        return;
    }
    let text = std::fs::read_to_string(&golden_path)
        .unwrap_or_else(|e| panic!("{}: {e}", golden_path.display()));
    let golden: Vec<&str> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .collect();
    let differ: Vec<String> = now
        .iter()
        .filter(|l| !golden.contains(&l.as_str()))
        .cloned()
        .collect();
    let gone: Vec<&str> = golden
        .iter()
        .filter(|l| !now.iter().any(|n| n == *l))
        .copied()
        .collect();
    assert!(
        differ.is_empty() && gone.is_empty() && now.len() == golden.len(),
        "recordings differ from {GOLDEN}:\nnow:\n{}\nrecorded:\n{}\n\
         A refactoring must not change them; if the change in behaviour is intended, \
         run `THERA_BLESS=1 cargo test -p thera --test recordings` and commit the file.",
        differ.join("\n"),
        gone.join("\n")
    );
}
