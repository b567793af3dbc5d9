//! `thera history`: a patient's sessions from the session index, and each
//! assessment's values from session to session; `thera history import`
//! indexes recordings made before or elsewhere. Every `dry-run` and `run`
//! adds its session at its end (see `add_session`).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use thera_engine::report::html::{history_page, HistoryRow};
use thera_history::sqlite::SqliteStore;
use thera_history::{import, Session, Store};

/// `thera history`'s options.
#[derive(clap::Args, Clone)]
pub struct Args {
    #[command(subcommand)]
    import: Option<Sub>,
    /// The patient's id (the `id` of their profile).
    #[arg(required = true)]
    patient: Option<String>,
    /// The session index.
    #[arg(long, value_name = "FILE", default_value = "sessions/thera.db")]
    db: PathBuf,
    /// Also write the history page (the sessions, each assessment's trend) to this HTML file.
    #[arg(long, value_name = "FILE")]
    html: Option<PathBuf>,
}

#[derive(clap::Subcommand, Clone)]
enum Sub {
    /// Index the recordings under these directories (made before, or elsewhere); importing a recording twice changes nothing, and the index can be deleted and rebuilt so.
    Import {
        /// Recording directories, or directories holding them.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// The session index.
        #[arg(long, value_name = "FILE", default_value = "sessions/thera.db")]
        db: PathBuf,
    },
}

fn open(db: &Path) -> Result<SqliteStore> {
    if let Some(dir) = db.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create {} for the session index", dir.display()))?;
    }
    Ok(SqliteStore::open(db)?)
}

/// Add the session recorded in `dir` to the index `db` (at a session's end).
pub fn add_session(db: &Path, dir: &Path) -> Result<()> {
    let session = Session::read(dir)?;
    open(db)?.add(&session)?;
    Ok(())
}

/// `thera history ...`.
pub fn main(a: &Args) -> Result<ExitCode> {
    if let Some(Sub::Import { dirs, db }) = &a.import {
        let mut store = open(db)?;
        let done = import(&mut store, dirs)?;
        let mut err = std::io::stderr().lock();
        for (dir, why) in &done.skipped {
            let _ = writeln!(err, "skipped    {}: {why}", dir.display());
        }
        let _ = writeln!(
            err,
            "imported   {} new, {} already indexed, {} skipped, into {}",
            done.added,
            done.known,
            done.skipped.len(),
            db.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let id = a.patient.as_deref().unwrap_or_default();
    // Reading makes no index where there is none.
    if !a.db.is_file() {
        anyhow::bail!(
            "no session index at {} (every dry-run and run adds its session to OUT/thera.db; `thera history import DIR` builds one from recordings)",
            a.db.display()
        );
    }
    let store = open(&a.db)?;
    let sessions = store.sessions_of(id)?;
    let mut out = std::io::stdout().lock();
    if sessions.is_empty() {
        let known = store.patients()?;
        let ids: Vec<String> = known.iter().map(|(p, n)| format!("{p} ({n})")).collect();
        anyhow::bail!(
            "no session of patient `{id}` in {}; indexed patients: {} (a profile's `id` names its patient; `thera history import DIR` indexes older recordings)",
            a.db.display(),
            if ids.is_empty() { "none".to_string() } else { ids.join(", ") }
        );
    }
    let _ = writeln!(
        out,
        "patient    {id} ({}), {} sessions in {}",
        sessions[0].patient,
        sessions.len(),
        a.db.display()
    );
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "  #  start (UTC)           protocol                            outcome          devices     duration  parameters"
    );
    for (i, s) in sessions.iter().enumerate() {
        let _ = writeln!(
            out,
            "{:>3}  {:<20}  {:<34}  {:<15}  {:<10}  {:>8.1} s  {}",
            i + 1,
            s.started_utc,
            s.protocol,
            s.outcome,
            if s.simulated { "simulated" } else { "hardware" },
            s.duration_s,
            s.parameters
        );
    }
    // Each assessment across the sessions, in the order they first appear.
    let mut names: Vec<(String, String)> = Vec::new();
    for s in &sessions {
        for x in &s.assessments {
            let name = format!("{}.{}", x.device, x.metric);
            if !names.iter().any(|(n, _)| *n == name) {
                names.push((name, x.unit.clone()));
            }
        }
    }
    if !names.is_empty() {
        let _ = writeln!(out);
        let _ = writeln!(
            out,
            "assessments, session by session (- where not measured)"
        );
        for (name, unit) in names {
            let values: Vec<String> = sessions
                .iter()
                .map(|s| {
                    s.assessments
                        .iter()
                        .find(|x| format!("{}.{}", x.device, x.metric) == name)
                        .filter(|x| x.value.is_finite())
                        .map_or_else(
                            || "-".to_string(),
                            |x| thera_engine::event::fmt_num(x.value),
                        )
                })
                .collect();
            let _ = writeln!(
                out,
                "  {:<40} {}",
                format!("{name} [{unit}]"),
                values.join("  ")
            );
        }
    }
    if let Some(file) = &a.html {
        let rows: Vec<HistoryRow> = sessions
            .iter()
            .map(|s| HistoryRow {
                started_utc: s.started_utc.clone(),
                protocol: s.protocol.clone(),
                outcome: s.outcome.clone(),
                simulated: s.simulated,
                duration_s: s.duration_s,
                parameters: s.parameters.clone(),
                dir: s.dir.clone(),
                values: s
                    .assessments
                    .iter()
                    .map(|x| {
                        (
                            format!("{}.{}", x.device, x.metric),
                            x.unit.clone(),
                            x.value,
                        )
                    })
                    .collect(),
            })
            .collect();
        std::fs::write(file, history_page(id, &sessions[0].patient, &rows))
            .with_context(|| format!("cannot write the history page {}", file.display()))?;
        let _ = writeln!(std::io::stderr(), "page       {}", file.display());
    }
    Ok(ExitCode::SUCCESS)
}
