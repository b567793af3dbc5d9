//! A recording read back: the manifest, the events line by line, the
//! telemetry's columns, and `report.json` where the session wrote one.
//! The session page and the replay both read recordings through this, as
//! they are written (JSON values, CSV cells): a recording is its own source
//! of truth, and one cut short (a killed session) reads as far as it goes.

use std::io::BufRead as _;
use std::path::{Path, PathBuf};

use serde_json::Value;

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ReadError(pub String);

/// A phase as recorded: (start, end, name, status), in session time.
pub type RecordedPhase = (f64, f64, String, String);

/// A recording directory as read.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// The directory.
    pub dir: PathBuf,
    /// `manifest.json`.
    pub manifest: Value,
    /// `events.jsonl`, one value a line.
    pub events: Vec<Value>,
    /// The last line of `events.jsonl` was cut (the process died writing it).
    pub events_torn: bool,
    /// `report.json`, if the session wrote one.
    pub report: Option<Value>,
    /// Telemetry columns (`knee.angle`) and units, in file order.
    pub columns: Vec<(String, String)>,
    /// Time of the last telemetry row, s.
    pub telemetry_end: Option<f64>,
}

/// Read and parse a JSON file; None when there is no such file.
pub fn read_json(path: &Path) -> Result<Option<Value>, ReadError> {
    match std::fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| ReadError(format!("{}: not JSON ({e})", path.display()))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(ReadError(format!("cannot read {}: {e}", path.display()))),
    }
}

/// A telemetry header cell `ankle.dorsi[deg]` as (`ankle.dorsi`, `deg`).
fn column_of(cell: &str) -> (String, String) {
    match cell.split_once('[') {
        Some((name, unit)) => (name.to_string(), unit.trim_end_matches(']').to_string()),
        None => (cell.to_string(), String::new()),
    }
}

/// A recorded string field, `""` when absent or not a string.
pub fn str_of(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Null => String::new(),
        other => other.to_string(),
    }
}

impl Recorded {
    /// Read the recording in `dir`.
    pub fn read(dir: &Path) -> Result<Recorded, ReadError> {
        let manifest = read_json(&dir.join("manifest.json"))?.ok_or_else(|| {
            ReadError(format!(
                "{}: not a session recording (no manifest.json; a recording holds manifest.json, events.jsonl and telemetry.csv)",
                dir.display()
            ))
        })?;
        let mut events = Vec::new();
        let mut events_torn = false;
        if let Ok(text) = std::fs::read_to_string(dir.join("events.jsonl")) {
            let lines: Vec<&str> = text.lines().collect();
            for (i, line) in lines.iter().enumerate() {
                match serde_json::from_str::<Value>(line) {
                    Ok(v) => events.push(v),
                    // Only the last line can be cut short by a killed writer.
                    Err(_) if i + 1 == lines.len() => events_torn = true,
                    Err(e) => {
                        return Err(ReadError(format!(
                            "{}/events.jsonl:{}: not an event ({e})",
                            dir.display(),
                            i + 1
                        )))
                    }
                }
            }
        }
        let report = read_json(&dir.join("report.json"))?;
        let mut rec = Recorded {
            dir: dir.to_path_buf(),
            manifest,
            events,
            events_torn,
            report,
            columns: Vec::new(),
            telemetry_end: None,
        };
        if let Ok(f) = std::fs::File::open(dir.join("telemetry.csv")) {
            let mut lines = std::io::BufReader::new(f).lines();
            if let Some(Ok(head)) = lines.next() {
                rec.columns = head.split(',').map(column_of).collect();
            }
        }
        let mut end = None;
        rec.for_each_row(|t, _| end = Some(t));
        rec.telemetry_end = end;
        Ok(rec)
    }

    /// Every telemetry row in order: its time and its cells (the time's
    /// among them, first). A row whose time does not parse (a line cut
    /// short by a killed writer) is left out.
    pub fn for_each_row(&self, mut f: impl FnMut(f64, &[&str])) {
        let Ok(file) = std::fs::File::open(self.dir.join("telemetry.csv")) else {
            return;
        };
        for line in std::io::BufReader::new(file)
            .lines()
            .skip(1)
            .map_while(Result::ok)
        {
            let cells: Vec<&str> = line.split(',').collect();
            if let Some(t) = cells.first().and_then(|c| c.parse::<f64>().ok()) {
                f(t, &cells);
            }
        }
    }

    /// The session's end: its recorded end, else the last thing recorded.
    pub fn end_s(&self) -> f64 {
        let stats = self.manifest["stats"]["session_s"].as_f64();
        let last_event = self
            .events
            .iter()
            .filter_map(|e| e["t"].as_f64())
            .fold(0.0, f64::max);
        stats
            .unwrap_or(0.0)
            .max(last_event)
            .max(self.telemetry_end.unwrap_or(0.0))
    }

    /// The session did not record its end (killed, or the power went).
    pub fn interrupted(&self) -> bool {
        self.manifest["outcome"]["code"].as_str() == Some("unfinished")
            || !self.events.iter().any(|e| e["type"] == "session_end")
    }

    /// The phases, nested ones in order of start; a phase the recording
    /// does not see end ends at `end` with status `not ended (the
    /// recording stops)`.
    pub fn phases(&self, end: f64) -> Vec<RecordedPhase> {
        let mut open: Vec<(f64, String)> = Vec::new();
        let mut out = Vec::new();
        for e in &self.events {
            let t = e["t"].as_f64().unwrap_or(0.0);
            match e["type"].as_str() {
                Some("phase_begin") => open.push((t, str_of(&e["phase"]))),
                Some("phase_end") => {
                    let name = str_of(&e["phase"]);
                    if let Some(i) = open.iter().rposition(|(_, n)| *n == name) {
                        let (t0, n) = open.remove(i);
                        out.push((t0, t, n, str_of(&e["status"])));
                    }
                }
                _ => {}
            }
        }
        for (t0, n) in open {
            out.push((t0, end, n, "not ended (the recording stops)".into()));
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
        out
    }
}
