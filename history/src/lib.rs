//! The session history: an index of session recordings, so that a patient's
//! course of sessions can be followed — each session's assessments per
//! device (the metrics of its report: ROM reached, torques, interventions
//! and their success, unloading per leg...) from one session to the next.
//!
//! The recordings stay the source of truth: the index is built from them
//! ([`Session::read`]), each session adds its row at its end, [`import`]
//! indexes recordings made before or elsewhere, importing twice changes
//! nothing, and deleting the index loses nothing an import cannot rebuild.
//!
//! | file | what it holds |
//! |------|---------------|
//! | `lib.rs` | the [`Store`] trait, a session as indexed ([`Session`], [`Assessment`]), read from its recording; [`import`] |
//! | `sqlite.rs` | the SQLite store: a versioned schema with migrations, in SQL that PostgreSQL also accepts |

use std::path::{Path, PathBuf};

use serde_json::Value;

pub mod sqlite;

/// Why the history could not be read or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HistoryError {
    /// A directory is not a session recording, or its files do not parse.
    #[error("{0}")]
    Recording(String),
    /// The index could not be opened, read or written.
    #[error("session index {path}: {message}")]
    Store {
        /// The index file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// One number of one device's report in one session (its metric).
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    /// The device's session name (`knee`).
    pub device: String,
    /// Its kind (`knee`).
    pub kind: String,
    /// The metric (`rom_max_deg`).
    pub metric: String,
    /// Its unit.
    pub unit: String,
    /// Its value (NaN: not measured in this session).
    pub value: f64,
}

/// A session as the index holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct Session {
    /// What identifies the recording wherever it lies: its start (UTC) and
    /// its directory's name.
    pub key: String,
    /// Where it was indexed from.
    pub dir: String,
    /// The patient's `id` (from their profile), if it gave one.
    pub patient_id: Option<String>,
    /// The patient's name.
    pub patient: String,
    /// The protocol's name.
    pub protocol: String,
    /// The protocol's SHA-256.
    pub protocol_sha256: String,
    /// Start, UTC (RFC 3339).
    pub started_utc: String,
    /// Session time, s.
    pub duration_s: f64,
    /// The outcome code (`completed`, `safety_stop`, `unfinished`...).
    pub outcome: String,
    /// Every device was simulated (a dry-run, or `run` on simulated devices).
    pub simulated: bool,
    /// The seed.
    pub seed: String,
    /// The protocol parameters in force, `name=value` joined by spaces.
    pub parameters: String,
    /// Each device's metrics (none for a session whose end was not recorded).
    pub assessments: Vec<Assessment>,
}

fn read_json(path: &Path) -> Result<Option<Value>, HistoryError> {
    match std::fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| HistoryError::Recording(format!("{}: not JSON ({e})", path.display()))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(HistoryError::Recording(format!(
            "cannot read {}: {e}",
            path.display()
        ))),
    }
}

fn text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Null => String::new(),
        other => other.to_string(),
    }
}

impl Session {
    /// The session recorded in `dir`: its manifest, and its `report.json`
    /// for the assessments where the session reached its end.
    pub fn read(dir: &Path) -> Result<Session, HistoryError> {
        let m = read_json(&dir.join("manifest.json"))?.ok_or_else(|| {
            HistoryError::Recording(format!(
                "{}: not a session recording (no manifest.json)",
                dir.display()
            ))
        })?;
        let started = m["started_utc"].as_str().ok_or_else(|| {
            HistoryError::Recording(format!("{}/manifest.json: no started_utc", dir.display()))
        })?;
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let devices = m["devices"].as_array().cloned().unwrap_or_default();
        let kind_of = |device: &str| {
            devices
                .iter()
                .find(|d| d["name"] == device)
                .map_or_else(String::new, |d| text(&d["kind"]))
        };
        let mut assessments = Vec::new();
        if let Some(report) = read_json(&dir.join("report.json"))? {
            for d in report["devices"].as_array().into_iter().flatten() {
                let device = text(&d["name"]);
                for metric in d["metrics"].as_array().into_iter().flatten() {
                    assessments.push(Assessment {
                        kind: kind_of(&device),
                        device: device.clone(),
                        metric: text(&metric["name"]),
                        unit: text(&metric["unit"]),
                        value: metric["value"].as_f64().unwrap_or(f64::NAN),
                    });
                }
            }
        }
        let parameters: Vec<String> = m["parameters"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|p| format!("{}={}", text(&p["name"]), text(&p["value"])))
            .collect();
        // The profile's id: the manifest's own field, or the profile it kept
        // (recordings made before the field).
        let patient_id = m["patient"]["id"]
            .as_str()
            .or_else(|| m["patient"]["profile"]["id"].as_str())
            .map(str::to_string);
        Ok(Session {
            key: format!("{started}/{name}"),
            dir: dir.display().to_string(),
            patient_id,
            patient: text(&m["patient"]["name"]),
            protocol: text(&m["protocol"]["name"]),
            protocol_sha256: text(&m["protocol"]["sha256"]),
            started_utc: started.to_string(),
            duration_s: m["stats"]["session_s"].as_f64().unwrap_or(0.0),
            outcome: text(&m["outcome"]["code"]),
            simulated: devices
                .iter()
                .all(|d| d["simulated"].as_bool() != Some(false)),
            seed: text(&m["seed"]),
            parameters: parameters.join(" "),
            assessments,
        })
    }
}

/// Where sessions are indexed: a small trait, so that a clinic that
/// outgrows one machine can put the index on a database server (its SQL,
/// in `sqlite.rs`, is written to run there too).
pub trait Store {
    /// Add `session`; false when its key is indexed already (then nothing changes).
    fn add(&mut self, session: &Session) -> Result<bool, HistoryError>;
    /// The sessions of the patient with `id`, in order of start.
    fn sessions_of(&self, id: &str) -> Result<Vec<Session>, HistoryError>;
    /// Every patient id indexed, with their number of sessions.
    fn patients(&self) -> Result<Vec<(String, u64)>, HistoryError>;
}

/// What an [`import`] did.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Imported {
    /// Sessions added.
    pub added: u64,
    /// Sessions that were indexed already.
    pub known: u64,
    /// Directories with a manifest that could not be read, and why.
    pub skipped: Vec<(PathBuf, String)>,
}

/// Index every recording under `roots` (a recording directory, or any tree
/// of them): each directory holding a `manifest.json` is one, in path order.
pub fn import(store: &mut dyn Store, roots: &[PathBuf]) -> Result<Imported, HistoryError> {
    let mut dirs = Vec::new();
    for root in roots {
        if !root.is_dir() {
            return Err(HistoryError::Recording(format!(
                "{}: not a directory (give recording directories, or directories holding them)",
                root.display()
            )));
        }
        find_recordings(root, &mut dirs);
    }
    dirs.sort();
    let mut done = Imported::default();
    for dir in dirs {
        match Session::read(&dir) {
            Ok(s) => {
                if store.add(&s)? {
                    done.added += 1;
                } else {
                    done.known += 1;
                }
            }
            Err(e) => done.skipped.push((dir, e.to_string())),
        }
    }
    Ok(done)
}

fn find_recordings(dir: &Path, out: &mut Vec<PathBuf>) {
    if dir.join("manifest.json").is_file() {
        out.push(dir.to_path_buf());
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            find_recordings(&p, out);
        }
    }
}
