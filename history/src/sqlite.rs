//! The session index in SQLite (`sessions/thera.db` by default), through
//! `rusqlite` with its bundled library.
//!
//! The schema carries its version (`schema_version`) and is brought up to
//! date by [`MIGRATIONS`] when the file is opened; a file from a newer Thera
//! is refused rather than guessed at. The SQL is kept to what PostgreSQL
//! also accepts — text keys instead of SQLite's row ids, `DOUBLE PRECISION`,
//! `ON CONFLICT … DO NOTHING` rather than `INSERT OR IGNORE` — so that a
//! second [`Store`] on a database server can share it.

use std::path::{Path, PathBuf};

use rusqlite::{params, Connection, OptionalExtension};

use crate::{Assessment, HistoryError, Session, Store};

/// The migrations, in order: applying migration `i` takes the schema from
/// version `i` to `i + 1`. Never edit one that has shipped; add the next.
pub const MIGRATIONS: &[&str] = &[
    // 1: sessions, and each device's assessments in them.
    "CREATE TABLE sessions (
        session_key TEXT PRIMARY KEY,
        dir TEXT NOT NULL,
        patient_id TEXT,
        patient TEXT NOT NULL,
        protocol TEXT NOT NULL,
        protocol_sha256 TEXT NOT NULL,
        started_utc TEXT NOT NULL,
        duration_s DOUBLE PRECISION NOT NULL,
        outcome TEXT NOT NULL,
        simulated INTEGER NOT NULL,
        seed TEXT NOT NULL,
        parameters TEXT NOT NULL
    );
    CREATE INDEX sessions_by_patient ON sessions (patient_id, started_utc);
    CREATE TABLE assessments (
        session_key TEXT NOT NULL REFERENCES sessions (session_key),
        position INTEGER NOT NULL,
        device TEXT NOT NULL,
        kind TEXT NOT NULL,
        metric TEXT NOT NULL,
        unit TEXT NOT NULL,
        value DOUBLE PRECISION,
        PRIMARY KEY (session_key, position)
    );",
];

/// The SQLite session index.
pub struct SqliteStore {
    conn: Connection,
    path: PathBuf,
}

impl SqliteStore {
    /// Open (creating it if need be) the index at `path`, its schema brought
    /// up to [`MIGRATIONS`]' version.
    pub fn open(path: &Path) -> Result<SqliteStore, HistoryError> {
        let conn = Connection::open(path).map_err(|e| err(path, e))?;
        let mut store = SqliteStore {
            conn,
            path: path.to_path_buf(),
        };
        store.migrate()?;
        Ok(store)
    }

    /// The schema version of the open index.
    pub fn version(&self) -> Result<usize, HistoryError> {
        let exists: Option<String> = self
            .conn
            .query_row(
                "SELECT name FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'",
                [],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| self.err(e))?;
        if exists.is_none() {
            return Ok(0);
        }
        let v: i64 = self
            .conn
            .query_row("SELECT version FROM schema_version", [], |r| r.get(0))
            .map_err(|e| self.err(e))?;
        Ok(usize::try_from(v).unwrap_or(usize::MAX))
    }

    fn migrate(&mut self) -> Result<(), HistoryError> {
        let mut v = self.version()?;
        if v > MIGRATIONS.len() {
            return Err(HistoryError::Store {
                path: self.path.display().to_string(),
                message: format!(
                    "schema version {v}, made by a newer Thera (this one knows versions up to {}): use that Thera, or rebuild the index from the recordings with `thera history import`",
                    MIGRATIONS.len()
                ),
            });
        }
        while v < MIGRATIONS.len() {
            let path = self.path.clone();
            let tx = self.conn.transaction().map_err(|e| err(&path, e))?;
            if v == 0 {
                tx.execute_batch("CREATE TABLE schema_version (version INTEGER NOT NULL); INSERT INTO schema_version (version) VALUES (0);")
                    .map_err(|e| err(&path, e))?;
            }
            tx.execute_batch(MIGRATIONS[v]).map_err(|e| err(&path, e))?;
            tx.execute(
                "UPDATE schema_version SET version = ?1",
                params![(v + 1) as i64],
            )
            .map_err(|e| err(&path, e))?;
            tx.commit().map_err(|e| err(&path, e))?;
            v += 1;
        }
        Ok(())
    }

    fn err(&self, e: rusqlite::Error) -> HistoryError {
        err(&self.path, e)
    }

    fn assessments(&self, key: &str) -> Result<Vec<Assessment>, HistoryError> {
        let mut q = self
            .conn
            .prepare(
                "SELECT device, kind, metric, unit, value FROM assessments WHERE session_key = ?1 ORDER BY position",
            )
            .map_err(|e| self.err(e))?;
        let rows = q
            .query_map(params![key], |r| {
                Ok(Assessment {
                    device: r.get(0)?,
                    kind: r.get(1)?,
                    metric: r.get(2)?,
                    unit: r.get(3)?,
                    value: r.get::<_, Option<f64>>(4)?.unwrap_or(f64::NAN),
                })
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<Vec<_>, _>>().map_err(|e| self.err(e))
    }
}

fn err(path: &Path, e: rusqlite::Error) -> HistoryError {
    HistoryError::Store {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

impl Store for SqliteStore {
    fn add(&mut self, s: &Session) -> Result<bool, HistoryError> {
        let path = self.path.clone();
        let tx = self.conn.transaction().map_err(|e| err(&path, e))?;
        let added = tx
            .execute(
                "INSERT INTO sessions (session_key, dir, patient_id, patient, protocol, protocol_sha256, started_utc, duration_s, outcome, simulated, seed, parameters)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)
                 ON CONFLICT (session_key) DO NOTHING",
                params![
                    s.key,
                    s.dir,
                    s.patient_id,
                    s.patient,
                    s.protocol,
                    s.protocol_sha256,
                    s.started_utc,
                    s.duration_s,
                    s.outcome,
                    i64::from(s.simulated),
                    s.seed,
                    s.parameters
                ],
            )
            .map_err(|e| err(&path, e))?;
        if added == 1 {
            for (i, a) in s.assessments.iter().enumerate() {
                tx.execute(
                    "INSERT INTO assessments (session_key, position, device, kind, metric, unit, value) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                    params![
                        s.key,
                        i as i64,
                        a.device,
                        a.kind,
                        a.metric,
                        a.unit,
                        a.value.is_finite().then_some(a.value)
                    ],
                )
                .map_err(|e| err(&path, e))?;
            }
        }
        tx.commit().map_err(|e| err(&path, e))?;
        Ok(added == 1)
    }

    fn sessions_of(&self, id: &str) -> Result<Vec<Session>, HistoryError> {
        let mut q = self
            .conn
            .prepare(
                "SELECT session_key, dir, patient_id, patient, protocol, protocol_sha256, started_utc, duration_s, outcome, simulated, seed, parameters
                 FROM sessions WHERE patient_id = ?1 ORDER BY started_utc, session_key",
            )
            .map_err(|e| self.err(e))?;
        let rows = q
            .query_map(params![id], |r| {
                Ok(Session {
                    key: r.get(0)?,
                    dir: r.get(1)?,
                    patient_id: r.get(2)?,
                    patient: r.get(3)?,
                    protocol: r.get(4)?,
                    protocol_sha256: r.get(5)?,
                    started_utc: r.get(6)?,
                    duration_s: r.get(7)?,
                    outcome: r.get(8)?,
                    simulated: r.get::<_, i64>(9)? != 0,
                    seed: r.get(10)?,
                    parameters: r.get(11)?,
                    assessments: Vec::new(),
                })
            })
            .map_err(|e| self.err(e))?;
        let mut out = rows
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.err(e))?;
        for s in &mut out {
            s.assessments = self.assessments(&s.key)?;
        }
        Ok(out)
    }

    fn patients(&self) -> Result<Vec<(String, u64)>, HistoryError> {
        let mut q = self
            .conn
            .prepare(
                "SELECT patient_id, COUNT(*) FROM sessions WHERE patient_id IS NOT NULL GROUP BY patient_id ORDER BY patient_id",
            )
            .map_err(|e| self.err(e))?;
        let rows = q
            .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))
            .map_err(|e| self.err(e))?;
        rows.map(|r| r.map(|(id, n)| (id, u64::try_from(n).unwrap_or(0))))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.err(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(key: &str, id: Option<&str>, rom: f64) -> Session {
        Session {
            key: key.into(),
            dir: format!("/recordings/{key}"),
            patient_id: id.map(str::to_string),
            patient: "stiff knee".into(),
            protocol: "knee_progressive_stretch".into(),
            protocol_sha256: "ab".repeat(32),
            started_utc: key.split('/').next().unwrap_or_default().into(),
            duration_s: 412.37,
            outcome: "completed".into(),
            simulated: true,
            seed: "1".into(),
            parameters: "target_deg=60".into(),
            assessments: vec![
                Assessment {
                    device: "knee".into(),
                    kind: "knee".into(),
                    metric: "rom_max_deg".into(),
                    unit: "deg".into(),
                    value: rom,
                },
                Assessment {
                    device: "knee".into(),
                    kind: "knee".into(),
                    metric: "assists".into(),
                    unit: "1".into(),
                    value: f64::NAN,
                },
            ],
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let p =
            std::env::temp_dir().join(format!("thera-history-{}-{name}.db", std::process::id()));
        let _ = std::fs::remove_file(&p);
        p
    }

    #[test]
    fn sessions_round_trip_once_each_in_order_of_start() {
        let path = scratch("round-trip");
        let mut db = SqliteStore::open(&path).expect("open");
        assert_eq!(db.version().expect("version"), MIGRATIONS.len());
        let a = session("2026-12-02T10:00:00Z/a", Some("p-1"), 52.5);
        let b = session("2026-12-01T10:00:00Z/b", Some("p-1"), 48.0);
        assert!(db.add(&a).expect("add"));
        assert!(db.add(&b).expect("add"));
        assert!(!db.add(&a).expect("again"), "the same recording twice");
        assert!(db
            .add(&session("2026-12-03T10:00:00Z/c", None, 1.0))
            .expect("add"));
        let got = db.sessions_of("p-1").expect("read");
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].key, b.key, "in order of start");
        assert_eq!(got[1].assessments[0], a.assessments[0]);
        assert!(
            got[1].assessments[1].value.is_nan(),
            "not measured stays so"
        );
        assert_eq!(
            db.patients().expect("patients"),
            vec![("p-1".to_string(), 2)]
        );
        // Opened again: the schema is up to date, nothing changes.
        drop(db);
        let db = SqliteStore::open(&path).expect("reopen");
        assert_eq!(db.sessions_of("p-1").expect("read").len(), 2);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn an_index_from_a_newer_thera_is_refused_and_left_alone() {
        let path = scratch("newer");
        drop(SqliteStore::open(&path).expect("open"));
        let conn = Connection::open(&path).expect("raw");
        conn.execute("UPDATE schema_version SET version = 99", [])
            .expect("bump");
        drop(conn);
        let e = SqliteStore::open(&path).err().expect("refused").to_string();
        assert!(
            e.contains(
                "schema version 99, made by a newer Thera (this one knows versions up to 1)"
            ),
            "{e}"
        );
        let conn = Connection::open(&path).expect("raw");
        let v: i64 = conn
            .query_row("SELECT version FROM schema_version", [], |r| r.get(0))
            .expect("read");
        assert_eq!(v, 99);
        let _ = std::fs::remove_file(&path);
    }
}
